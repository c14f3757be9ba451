"""Batched solves on the device: B problems of one grid iterated together, one launch per step.

The iterations are those of the single solvers (:mod:`.admm`, :mod:`.robust`, :mod:`.fista`),
run on (B, R, C) buffers: a batched FFT plan (:func:`clisar.fft.fft_plan` with ``batch=B``) and
the ``batch_*`` kernels of ``kernels/imaging.cl``, whose bodies are the single kernels' with
problem p's scalars read from a device array. The host work of a single solve between two
launches (adding the partial sums, the stopping test, the history row, the penalty rule and
the next iteration's scalars) runs in one control kernel, one work-item per problem, in
float64 where the device has it (as the host adds them for a single solve), so a batched
problem takes the same iterations to the same image as its single solve. A problem that has
converged (or reached ``max_iter``, or whose callback asked to stop) is marked inactive on the
device: every kernel returns at once for it and its image stops changing while the others go
on; the host FFT skips it from the next state read on.

Read-backs: the host reads the (B, 4) state array every ``check_every`` iterations (default
:data:`CHECK_EVERY`) and stops when no problem is active, so at most ``check_every − 1``
iterations of launches run after the last problem stops. They change nothing (every kernel
returns at once), so the results are those of checking every iteration. With a host FFT
(pocketfft or MKL on the mapped buffers, the fast path on a CPU device) the queue drains at
every transform anyway, so the state is read after every iteration and the transforms skip
the stopped problems; with a callback too (the callback sees each row as it comes).

Histories: each problem's rows are written on the device (objective, primal and dual
residuals, penalty, NMSE, in the single solvers' units) and read once at the end; ``wall_s``
of row k is the host clock when the batch's iteration k had been enqueued.

Memory: :func:`batch_bytes` is the device memory of a batch (grid buffers, masks, truths,
partial sums, histories); :func:`split` cuts a batch into chunks within a budget.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..errors import ClisarValueError
from .problem import NSUM, work_split

__all__ = ["FAMILIES", "CHECK_EVERY", "BatchProblem", "BatchOps", "batch_bytes", "split", "solve"]

#: the solver families that run batched: ADMM on the ℓ2 loss, the robust ADMM (LAD, Huber), FISTA
FAMILIES = ("admm", "robust", "fista")
#: iterations between two reads of the device's state array
CHECK_EVERY = 8
NKP, NSTATE, NCTL, NHIST = 12, 4, 32, 5
KP = dict(A=0, B=1, T=2, ALPHA=3, KAPPA=4, P1=5, P2=6, P3=7, HD=8, BETA=9)
C = dict(RHO=0, LAM=1, TOL=2, FLOOR=3, SCALE=4, TNORM2=5, MU=6, TAU=7, RHO_MIN=8, RHO_MAX=9, ADAPTIVE=10,
         FREEZE=11, FLOOR_AT=12, EVERY=13, RELATIVE=14, NOBS=15, NALL=16, ALPHA=17, DELTA=18, LOSS_UNIT=19,
         PEN_UNIT=20, FT=21, VL1=22, MAXIT=23)
#: complex grid buffers per problem of each family (besides the data Y and the truth T)
_GRIDS = {"admm": ("W", "Z", "U"), "robust": ("W", "Z", "U", "R", "U1"), "fista": ("W", "X")}
# argument types of the batched kernels (None: a buffer, "i": an int)
_ARGS = {
    "batch_fourier_update": (None, None, None, "i", None, None, "i", "i", "i", "i", "i", None),
    "batch_admm_shrink": (None, None, None, None, "i", None, None, "i", "i", "i", "i", "i", None),
    "batch_robust_update": (None, None, None, "i", None, None, None, None, "i", "i", "i", "i", "i", None),
    "batch_huber_gradient": (None, None, None, "i", None, None, "i", "i", "i", "i", "i", None),
    "batch_fista_shrink": (None, None, None, "i", None, None, "i", "i", "i", "i", "i", None),
    "batch_rescale": (None, None, None, "i", None, None, "i", "i", "i", "i"),
    "batch_admm_control": (None, None, "i", None, None, None, None, "i"),
    "batch_robust_control": (None, None, "i", None, None, None, None, "i"),
    "batch_fista_control": (None, None, "i", None, None, None, None, "i"),
}


@dataclasses.dataclass
class BatchProblem:
    """One problem of a batch, in the normalised units of the single device solvers.

    ``y_n`` (R, C) data of the device form (range-compressed for the separable form) divided by
    ``scale``; ``d`` (R, C) bool mask; ``truth_n`` (R, C) or None; ``lam_n``, ``floor_n``,
    ``delta_n`` (None: ℓ2 or LAD) as the single solver takes them; ``opts`` the
    :class:`~.admm.AdmmOptions` in those units (None for FISTA); ``loss_unit``/``penalty_unit``
    convert the robust ADMM's history to the caller's units.
    """

    y_n: np.ndarray
    d: np.ndarray
    lam_n: float
    floor_n: float
    scale: float
    truth_n: np.ndarray | None = None
    opts: object = None
    delta_n: float | None = None
    loss_unit: float = 1.0
    penalty_unit: float = 1.0


def batch_bytes(shape: tuple, dtype, family: str, batch: int, *, truth: bool = True, max_iter: int = 300,
                groups: int = 64) -> int:
    """Device memory (bytes) of a batch of ``batch`` problems on an (R, C) grid of ``dtype``."""
    n = int(shape[0]) * int(shape[1])
    item = np.dtype(dtype).itemsize
    grids = len(_GRIDS[family]) + 1 + int(truth)  # the family's buffers, the data and the truth
    per = grids * n * item + n  # + the uint8 mask
    per += 2 * groups * NSUM * (item // 2) + NKP * (item // 2) + NCTL * 8 + NSTATE * 4 + max_iter * NHIST * 8
    return int(batch) * per


def split(batch: int, per_problem_bytes: int, budget_bytes: int) -> list[tuple[int, int]]:
    """(start, stop) chunks of a batch whose memory stays within ``budget_bytes`` (at least one
    problem per chunk: a batch is split, never refused)."""
    size = max(1, int(budget_bytes // max(per_problem_bytes, 1)))
    return [(s, min(s + size, batch)) for s in range(0, batch, size)]


class BatchOps:
    """Kernels, the batched FFT plan and the buffers of up to ``batch`` problems on one grid."""

    def __init__(self, device, shape: tuple, dtype, fft: str, ndim: int, batch: int, family: str):
        import pyopencl as cl
        import pyopencl.array as cla

        from .. import fft as _fft
        from ..device import get_device
        from .problem import ops_defines

        if family not in FAMILIES:
            raise ClisarValueError(f"family: expected one of {FAMILIES}, got {family!r}")
        self.cl, self.cla = cl, cla
        dev = get_device(device)
        self.dev, self.queue = dev, dev.queue
        self.dtype = np.dtype(dtype)
        self.double = self.dtype == np.complex128
        self.real = np.dtype(np.float64 if self.double else np.float32)
        self.acc = np.dtype(np.float64 if dev.fp64 else np.float32)  # the control kernels' sums
        self.shape, self.batch, self.family, self.ndim = tuple(shape), int(batch), family, int(ndim)
        t0 = time.perf_counter()
        self.plan = _fft.fft_plan(dev, self.shape, self.dtype, fft, ndim=ndim, batch=self.batch)
        self.layout = "cpu" if dev.is_cpu else "gpu"
        self.n = self.shape[0] * self.shape[1]
        self.groups, self.wg, self.gsize, self._args = work_split(dev, self.n, self.layout)
        self._defines = ops_defines(dev, self.double, self.wg)
        n2 = 2 * self.n  # batch_rescale's split of the 2n reals of a grid, like the reducing kernels'
        if self.layout == "cpu":
            chunk = -(-n2 // self.gsize)
            self._rescale_args = (np.int32(n2), np.int32(chunk), np.int32(chunk), np.int32(1))
        else:
            self._rescale_args = (np.int32(n2), np.int32(1), np.int32(n2), np.int32(self.gsize))
        q, b = self.queue, self.batch
        full = (b,) + self.shape
        self.grid = {name: cla.zeros(q, full, self.dtype) for name in _GRIDS[family] + ("Y",)}
        self.partial = [cla.zeros(q, b * self.groups * NSUM, self.real) for _ in range(2)]
        self.kp = cla.zeros(q, b * NKP, self.real)
        self.ctl = cla.zeros(q, b * NCTL, self.acc)
        self.state = cla.zeros(q, b * NSTATE, np.int32)
        self.k: dict = {}
        self.setup_s = time.perf_counter() - t0

    def kernel(self, name: str):
        kern = self.k.get(name)
        if kern is None:
            kern = self.dev.kernel("imaging.cl", name, self._defines)
            kern.set_scalar_arg_dtypes([None if t is None else np.int32 for t in _ARGS[name]])
            self.k[name] = kern
        return kern

    def run(self, name: str, nb: int, *args) -> None:
        """Enqueue batched kernel ``name`` over the first ``nb`` problems."""
        if name.endswith("_control"):
            glob, loc = (nb,), (1,)
        else:
            glob, loc = (self.gsize, nb), (self.wg, 1)
        self.kernel(name)(self.queue, glob, loc, *args)


def _runs(active: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) ranges of the True entries of ``active``."""
    idx = np.flatnonzero(active)
    if idx.size == 0:
        return []
    cuts = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[cuts + 1]])
    stops = np.concatenate([idx[cuts], [idx[-1]]]) + 1
    return [(int(a), int(b)) for a, b in zip(starts, stops)]


def _control_rows(ops: BatchOps, problems: list[BatchProblem], max_iter: int, tol: float) -> tuple:
    """The control array (B, NCTL) and the first iteration's kernel scalars (B, NKP)."""
    from .robust import prox_params

    b = len(problems)
    ctl = np.zeros((b, NCTL), np.float64)
    kp = np.zeros((b, NKP), np.float64)
    for i, pr in enumerate(problems):
        c = ctl[i]
        c[C["LAM"]], c[C["TOL"]], c[C["FLOOR"]], c[C["SCALE"]] = pr.lam_n, tol, pr.floor_n, pr.scale
        c[C["TNORM2"]] = -1.0 if pr.truth_n is None else float(np.sum(np.abs(pr.truth_n.astype(np.complex128)) ** 2))
        c[C["NOBS"]], c[C["NALL"]] = int(pr.d.sum()), pr.d.size
        c[C["DELTA"]] = -1.0 if pr.delta_n is None else pr.delta_n
        c[C["LOSS_UNIT"]], c[C["PEN_UNIT"]], c[C["MAXIT"]] = pr.loss_unit, pr.penalty_unit, max_iter
        kp[i, KP["KAPPA"]] = 1.0
        o = pr.opts
        if ops.family == "fista":
            t1 = 0.5 * (1 + math.sqrt(1 + 4.0))  # t after the first update from t = 1
            c[C["FT"]] = t1
            kp[i, KP["A"]], kp[i, KP["B"]], kp[i, KP["T"]] = 1.0, 0.0, pr.lam_n
            kp[i, KP["BETA"]] = 0.0  # (t − 1)/t' with t = 1
            kp[i, KP["HD"]] = -1.0 if pr.delta_n is None else pr.delta_n
            continue
        rho = float(o.rho)
        c[C["RHO"]], c[C["MU"]], c[C["TAU"]] = rho, o.mu, o.tau
        c[C["RHO_MIN"]], c[C["RHO_MAX"]], c[C["ADAPTIVE"]] = o.rho_min, o.rho_max, float(o.adaptive)
        c[C["FREEZE"]], c[C["FLOOR_AT"]], c[C["EVERY"]] = o.freeze_after, o.support_floor_at, o.adapt_every
        c[C["RELATIVE"]], c[C["ALPHA"]] = float(o.balance == "relative"), o.alpha
        kp[i, KP["ALPHA"]] = o.alpha
        kp[i, KP["T"]] = pr.lam_n / rho
        if ops.family == "admm":
            kp[i, KP["A"]], kp[i, KP["B"]] = 1.0 / (1.0 + rho), rho / (1.0 + rho)
        else:
            p1, p2, p3, hd = prox_params(rho, pr.delta_n)
            kp[i, KP["P1"]], kp[i, KP["P2"]], kp[i, KP["P3"]], kp[i, KP["HD"]] = p1, p2, p3, hd
    return ctl, kp


def solve(ops: BatchOps, problems: list[BatchProblem], *, max_iter: int, tol: float, check_every: int = CHECK_EVERY,
          callback=None, t0: float | None = None) -> list[dict]:
    """Solve ``problems`` (at most ``ops.batch``, one grid) together on the device.

    Returns one dict per problem: ``image_n`` (R, C) in normalised units (host, the device form's
    grid), ``iterations``, ``converged``, ``rows`` (iterations, 5) history in the solver's units
    (objective, primal, dual, penalty, nmse) and ``wall_s`` (iterations,). ``callback(p, k, row)``
    (optional) is called with problem p's history row of iteration k; True stops problem p.
    """
    cl, q = ops.cl, ops.queue
    b = len(problems)
    if not 1 <= b <= ops.batch:
        raise ClisarValueError(f"problems: expected 1 to {ops.batch} problems for this workspace, got {b}")
    t0 = time.perf_counter() if t0 is None else t0
    fam, g = ops.family, ops.grid
    full = (ops.batch,) + ops.shape
    # uploads: data, one mask per problem (or one for all), truths where given
    y = np.zeros(full, ops.dtype)
    for i, pr in enumerate(problems):
        y[i] = pr.y_n
    g["Y"].set(y, queue=q)
    masks = [pr.d for pr in problems]
    shared = all(m is masks[0] or np.array_equal(m, masks[0]) for m in masks[1:])
    dmask = ops.cla.to_device(q, np.ascontiguousarray(masks[0] if shared else np.stack(masks), np.uint8))
    dstride = np.int32(0 if shared else ops.n)
    has_truth = any(pr.truth_n is not None for pr in problems)
    truth = g["Y"]  # unread without a truth
    if has_truth:
        t = np.zeros((b,) + ops.shape, ops.dtype)
        for i, pr in enumerate(problems):
            if pr.truth_n is not None:
                t[i] = pr.truth_n
        truth = ops.cla.to_device(q, t)
    for name in _GRIDS[fam]:
        g[name].fill(0, queue=q)
    ctl, kp = _control_rows(ops, problems, max_iter, tol)
    ops.ctl[: b * NCTL].set(ctl.ravel().astype(ops.acc), queue=q)
    ops.kp[: b * NKP].set(kp.ravel().astype(ops.real), queue=q)
    state = np.zeros((b, NSTATE), np.int32)
    state[:, 0] = 1
    ops.state[: b * NSTATE].set(state.ravel(), queue=q)
    hist = ops.cla.zeros(q, b * max_iter * NHIST, ops.acc)
    nb = np.int32(b)
    W = g["W"]
    a = ops._args
    ht = np.int32(has_truth)
    p0, p1 = ops.partial[0].data, ops.partial[1].data
    groups = np.int32(ops.groups)
    control = f"batch_{fam}_control"
    ra = ops._rescale_args
    runs = [(0, b)] if b < ops.batch else None
    stamps = []
    k = 0
    # a host FFT maps the buffers (the queue drains at every transform anyway): reading the
    # state each iteration then costs nothing and lets the transforms skip stopped problems
    host_fft = ops.plan.provider != "vkfft"
    every = 1 if callback is not None or host_fft else max(1, int(check_every))
    for k in range(1, max_iter + 1):
        if fam == "admm":
            ops.run("batch_fourier_update", b, W.data, g["Y"].data, dmask.data, dstride, ops.kp.data, ops.state.data,
                    *a, p0)
            ops.plan.inverse(W, runs)
            ops.run("batch_admm_shrink", b, W.data, g["Z"].data, g["U"].data, truth.data, ht, ops.kp.data,
                    ops.state.data, *a, p1)
            ops.run(control, b, p0, p1, groups, ops.ctl.data, ops.kp.data, ops.state.data, hist.data, nb)
            ops.run("batch_rescale", b, W.data, g["U"].data, g["U"].data, np.int32(0), ops.kp.data, ops.state.data,
                    *ra)
            ops.plan.forward(W, runs)
        elif fam == "robust":
            ops.plan.forward(W, runs)
            ops.run("batch_robust_update", b, W.data, g["Y"].data, dmask.data, dstride, g["R"].data, g["U1"].data,
                    ops.kp.data, ops.state.data, *a, p0)
            ops.plan.inverse(W, runs)
            ops.run("batch_admm_shrink", b, W.data, g["Z"].data, g["U"].data, truth.data, ht, ops.kp.data,
                    ops.state.data, *a, p1)
            ops.run(control, b, p0, p1, groups, ops.ctl.data, ops.kp.data, ops.state.data, hist.data, nb)
            ops.run("batch_rescale", b, W.data, g["U"].data, g["U1"].data, np.int32(1), ops.kp.data, ops.state.data,
                    *ra)
        else:
            ops.plan.forward(W, runs)
            if problems[0].delta_n is None:
                ops.run("batch_fourier_update", b, W.data, g["Y"].data, dmask.data, dstride, ops.kp.data,
                        ops.state.data, *a, p0)
            else:
                ops.run("batch_huber_gradient", b, W.data, g["Y"].data, dmask.data, dstride, ops.kp.data,
                        ops.state.data, *a, p0)
            ops.plan.inverse(W, runs)
            ops.run("batch_fista_shrink", b, W.data, g["X"].data, truth.data, ht, ops.kp.data, ops.state.data, *a, p1)
            ops.run(control, b, p0, p1, groups, ops.ctl.data, ops.kp.data, ops.state.data, hist.data, nb)
        stamps.append(time.perf_counter() - t0)
        if k % every and k < max_iter:
            continue
        cl.enqueue_copy(q, state, ops.state.data, is_blocking=True)
        if callback is not None:
            _callbacks(ops, hist, state, k, b, max_iter, callback)
        active = state[:, 0] != 0
        if not active.any():
            break
        runs = _runs(active)
    out = ops.grid["X" if fam == "fista" else "Z"].get(queue=q)[:b]
    rows = hist.get(queue=q).reshape(b, max_iter, NHIST).astype(np.float64)
    stamps = np.asarray(stamps)
    res = []
    for i in range(b):
        its = int(state[i, 1])
        res.append({"image_n": out[i], "iterations": its, "converged": bool(state[i, 2]), "rows": rows[i, :its],
                    "wall_s": stamps[:its]})
    return res


def _callbacks(ops: BatchOps, hist, state: np.ndarray, k: int, b: int, max_iter: int, callback) -> None:
    """Hand iteration k's rows to ``callback``; a True return stops that problem (on the device)."""
    rows = hist.get(queue=ops.queue).reshape(b, max_iter, NHIST)
    stop = False
    for i in range(b):
        if state[i, 1] == k and callback(i, k, rows[i, k - 1].astype(np.float64)) and state[i, 0]:
            state[i, 0] = 0
            stop = True
    if stop:
        ops.state[: b * NSTATE].set(state.ravel(), queue=ops.queue)
