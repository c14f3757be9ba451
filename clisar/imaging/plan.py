"""Imaging plans: the setup of a reconstruction built once and solved many times, one problem or
a batch.

``ImagingPlan(shape, method=..., loss=..., device=..., precision=..., **options)`` checks every
option once (the keywords of :func:`clisar.reconstruct`) and holds the device state of that
(shape, method, loss, precision, device): the workspaces with their compiled kernels, FFT plans
and buffers, reused by every solve. ``plan.solve(data, mask)`` returns what
:func:`clisar.reconstruct` returns; ``reconstruct`` itself is this plan, cached per thread.

Batches. Data of shape (B, M, N) are B problems; the mask is (B, M, N), (B, N) per pulse,
(M, N) or (N,) shared (a 2-D mask of shape (M, N) is shared when B = M too; per-problem pulse
masks can always be given as (B, 1, N)), the truth (B, R, C) or (R, C). Every problem gets its
own λ (from its own noise estimate), penalty, stopping test and history, exactly as its single
solve: the result is a sequence of B :class:`ImagingResult`. The ADMM family (every loss) and
FISTA on the range-Doppler model run batched, on the device (:mod:`.batch`: batched kernels and
FFT plans, the stopping test on the device) and in NumPy (:mod:`.batch_numpy`); the problems
are grouped by form (separable or 2-D) and cut into chunks within ``memory_budget_bytes``. What
does not run batched is solved problem by problem through the same plan, with the same result:
rd (one inverse FFT), omp (its support grows per problem), sbl, plug-in methods, the polar and
exact models, motion estimation, ``lam="min_entropy"`` and Huber's LAD pilot (when δ is not
given, each problem's pilot is a single solve, its main solve batched). ``runtime_s`` of a
batched problem is its share of the batch's wall time (its own setup plus the batch's solve
time divided by the problems in the chunk).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import ClisarValueError
from .problem import History, ImagingResult

__all__ = ["ImagingPlan", "ImagingResults", "PLAN_OPTIONS", "DEFAULT_MEMORY_FRACTION"]

#: keywords of the plan itself (besides reconstruct's)
PLAN_OPTIONS = ("memory_budget_bytes", "check_every")
#: default memory budget of one batch: this fraction of the device's global memory
DEFAULT_MEMORY_FRACTION = 0.25
_BATCHED = {"admm", "iadmm", "fista"}


class ImagingResults(Sequence):
    """The per-problem results of a batched solve (a sequence of :class:`ImagingResult`), with
    ``runtime_s`` (the whole solve) and ``chunks`` (the (start, stop) problem ranges solved
    together; one per problem when the method ran problem by problem)."""

    def __init__(self, results: list, runtime_s: float, chunks: list):
        self._results = list(results)
        self.runtime_s = float(runtime_s)
        self.chunks = list(chunks)

    def __len__(self) -> int:
        return len(self._results)

    def __getitem__(self, i):
        return self._results[i]

    def __repr__(self) -> str:
        return f"<ImagingResults {len(self)} problems in {len(self.chunks)} chunks, {self.runtime_s:.3f} s>"


class ImagingPlan:
    """A reconstruction set up once for data of ``shape`` = (M, N) and solved many times.

    ``method``, ``loss``, ``device``, ``precision`` ("single", "double" or None: from the data's
    dtype) and ``options`` (any keyword of :func:`clisar.reconstruct`) are checked here, before
    any data arrive; ``memory_budget_bytes`` bounds one batched chunk's device memory (default
    a quarter of the device's global memory) and ``check_every`` the iterations between two
    reads of the device's stopping state (default :data:`clisar.imaging.batch.CHECK_EVERY`).
    """

    def __init__(self, shape, *, method: str = "iadmm", loss: str = "l2", device: Any = None,
                 precision: str | None = "single", **options):
        from .calls import checked_call

        if (not isinstance(shape, (tuple, list)) or len(shape) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1 for v in shape)):
            raise ClisarValueError(f"shape: expected (M frequencies, N pulses), two positive integers, got {shape!r}")
        budget = options.pop("memory_budget_bytes", None)
        if budget is not None and (isinstance(budget, bool) or not isinstance(budget, (int, float, np.integer))
                                   or not budget > 0):
            raise ClisarValueError(f"memory_budget_bytes: expected a positive number of bytes or None, got {budget!r}")
        every = options.pop("check_every", None)
        if every is not None and (isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1):
            raise ClisarValueError(f"check_every: expected a positive integer (iterations) or None, got {every!r}")
        call = checked_call(method=method, loss=loss, device=device, precision=precision, **options)
        self._setup(call, (int(shape[0]), int(shape[1])), budget, every)

    @classmethod
    def _from_call(cls, call) -> ImagingPlan:
        """The plan of a checked :func:`clisar.reconstruct` call, for data of any shape."""
        plan = cls.__new__(cls)
        plan._setup(call, None, None, None)
        return plan

    def _setup(self, call, shape, budget, every) -> None:
        from .batch import CHECK_EVERY

        self.shape = shape
        self._call = call
        self._budget = budget
        self.check_every = CHECK_EVERY if every is None else int(every)
        self.method, self.loss, self.precision, self.device = call.method, call.loss, call.precision, call.device
        self._workspaces: dict = {}
        self._batch_ops: dict = {}

    # -- workspaces ------------------------------------------------------------------------
    def _workspace(self, shape, dtype, ndim, kernels):
        """The single-problem device workspace of (grid, dtype, form), built once per plan."""
        from .problem import DeviceOps

        key = (tuple(shape), np.dtype(dtype).str, ndim, kernels)
        ops = self._workspaces.get(key)
        if ops is None:
            ops = DeviceOps(self._call.device, shape, dtype, self._call.fft, ndim=ndim, kernels=kernels)
            self._workspaces[key] = ops
        else:
            ops.setup_s = 0.0
        return ops

    def _batch_workspace(self, shape, dtype, ndim, family, size):
        from .batch import BatchOps

        key = (tuple(shape), np.dtype(dtype).str, ndim, family)
        ops = self._batch_ops.get(key)
        if ops is None or ops.batch < size:
            ops = BatchOps(self._call.device, shape, dtype, self._call.fft, ndim, size, family)
            self._batch_ops[key] = ops
        return ops

    def __repr__(self) -> str:
        shape = "any shape" if self.shape is None else f"{self.shape[0]}×{self.shape[1]}"
        return (f"<ImagingPlan {self.method} loss={self.loss} {shape} precision={self.precision or 'from data'} "
                f"engine={self._call.engine}>")

    def memory_bytes(self, batch: int = 1, *, truth: bool = True, shape: tuple | None = None) -> int:
        """Device memory (bytes) of a batch of ``batch`` problems of this plan (its buffers,
        masks, truths, partial sums and histories; a single solve: ``batch=1``); ``shape``: the
        data's (M, N) for a plan made for any shape."""
        from .batch import batch_bytes

        call = self._call
        m, n = shape or self.shape or (128, 128)
        grid = (call.upsample * m, call.upsample * n)
        dtype = np.complex128 if self.precision == "double" else np.complex64
        family = _family(call) or "robust"
        return batch_bytes(grid, dtype, family, batch, truth=truth, max_iter=call.max_iter)

    def budget_bytes(self) -> int:
        """The memory budget of one batched chunk (bytes)."""
        if self._budget is not None:
            return int(self._budget)
        if self._call.engine == "numpy":
            return 2 << 30
        from ..device import get_device

        mem = int(get_device(self._call.device).cl_device.global_mem_size)
        return int(DEFAULT_MEMORY_FRACTION * mem)

    def batch_size(self) -> int:
        """The most problems solved together within the memory budget."""
        return max(1, self.budget_bytes() // max(self.memory_bytes(1), 1))

    # -- solving ---------------------------------------------------------------------------
    def solve(self, data, mask, *, truth=None, callback=None, lam=None):
        """Solve one problem ((M, N) data: an :class:`ImagingResult`) or a batch ((B, M, N):
        :class:`ImagingResults`); ``truth`` and ``callback`` as :func:`clisar.reconstruct`'s
        (a batch's callback receives each row with its ``problem`` index). ``lam``: None (the
        plan's), or numbers (one, or (B,) per problem: a λ grid in one batch) read through the
        plan's ``lam_scale``."""
        return self._solve(data, mask, truth, callback, time.perf_counter(), lam)

    def _solve(self, data, mask, truth, callback, t_start, lam=None):
        if callback is not None and not callable(callback):
            raise ClisarValueError(f"callback: expected a callable(record) or None, got {type(callback).__name__}")
        a = data if isinstance(data, np.ndarray) else np.asarray(data)
        lams = _lams(lam, a.shape[0] if a.ndim == 3 else None, self._call)
        if a.ndim != 3:
            if a.ndim == 2 and self.shape is not None:
                self._check_shape(a.shape, a.shape)
            call = self._call if lams is None else dataclasses.replace(self._call, lam=lams[0])
            return self._single(a, mask, truth, callback, t_start, call)
        if self.shape is not None:
            self._check_shape(a.shape[1:], a.shape)
        if a.shape[0] == 0:
            raise ClisarValueError(f"data: expected at least one problem, got a batch of shape {a.shape}")
        b = a.shape[0]
        return self._batch(a, _batch_masks(mask, b, a.shape[1:]), _batch_truths(truth, b), callback, t_start, lams)

    def _check_shape(self, got, full):
        if tuple(got) != self.shape:
            raise ClisarValueError(f"data: this plan images ({self.shape[0]}, {self.shape[1]}) data (or a batch "
                                   f"(B, {self.shape[0]}, {self.shape[1]})), got shape {tuple(full)}")

    def _single(self, data, mask, truth, callback, t_start, call=None):
        from .calls import estimated, form_image, form_rd

        call = self._call if call is None else call
        if truth is not None or callback is not None:
            call = dataclasses.replace(call, truth=call.truth if truth is None else truth,
                                       callback=call.callback if callback is None else callback)
        if call.estimation.active:
            return estimated(call, data, mask, t_start)
        if call.formation == "rd":
            ws = self._workspace if call.engine == "opencl" else None
            return form_rd(call, data, mask, t_start, workspace=ws)
        return form_image(call, data, mask, t_start)

    def _batch(self, data, masks, truths, callback, t_start, lams=None):
        call = self._call
        family = _family(call)
        calls = [call if lams is None else dataclasses.replace(call, lam=lams[i]) for i in range(data.shape[0])]
        if family is None:  # problem by problem, through this plan
            res = []
            for i in range(data.shape[0]):
                cb = None if callback is None else _indexed(callback, i)
                res.append(self._single(data[i], masks[i], truths[i], cb, time.perf_counter(), calls[i]))
            return ImagingResults(res, time.perf_counter() - t_start, [(i, i + 1) for i in range(len(res))])
        return self._batched(family, data, masks, truths, callback, t_start, calls)

    def _batched(self, family, data, masks, truths, callback, t_start, calls):
        from .calls import rd_result, rd_stage

        call = self._call
        b = data.shape[0]
        results: list = [None] * b
        stages = []
        ws = self._workspace if call.engine == "opencl" else None
        for i in range(b):
            t_i = time.perf_counter()
            ci = dataclasses.replace(calls[i], truth=call.truth if truths[i] is None else truths[i], callback=None)
            st = rd_stage(ci, data[i], masks[i], t_i, workspace=ws)
            stages.append((i, ci, st, t_i))
        # the problems a single solve would not iterate: the zero image, as _Job.solve returns it
        todo = []
        for i, ci, st, t_i in stages:
            if st.out is None and st.prob.scale > 0 and st.lam_u < st.lmax:
                todo.append((i, ci, st, t_i))
            else:
                out = st.out if st.out is not None else st.job.solve(st.lam_u, st.delta_u, st.opts)
                results[i] = rd_result(ci, st, out, t_i)
        chunks = []
        # one batch per form (separable or 2-D: a single solve takes the form its mask allows)
        forms: dict = {}
        for item in todo:
            ndim = 2 if item[2].ops is None else item[2].ops.plan.ndim
            forms.setdefault(ndim, []).append(item)
        per = self.memory_bytes(1, truth=any(t is not None for t in truths) or call.truth is not None,
                                shape=data.shape[1:])
        from .batch import split

        for ndim, items in forms.items():
            for lo, hi in split(len(items), per, self.budget_bytes()):
                chunk = items[lo:hi]
                chunks.append(tuple(it[0] for it in chunk))
                self._solve_chunk(family, ndim, chunk, callback, results)
        return ImagingResults(results, time.perf_counter() - t_start, chunks)

    def _solve_chunk(self, family, ndim, chunk, callback, results):
        from .calls import rd_result
        from .builtin import device_problem

        call = self._call
        t0 = time.perf_counter()
        problems = [st.job.problem(call.spec, call.loss, st.lam_u, st.delta_u, st.opts, None, None, None)
                    for _, _, st, _ in chunk]
        cb = None
        if callback is not None:
            index = [it[0] for it in chunk]
            units = [it[2].units for it in chunk]
            names = ("objective", "primal_residual", "dual_residual", "penalty", "nmse")

            def cb(p, k, row):
                rec = {"iteration": k, "problem": index[p]}
                rec.update({f: float(v) * units[p].get(f, 1.0) for f, v in zip(names, row)})
                rec["wall_s"] = time.perf_counter() - t0
                return bool(callback(rec))
        if call.engine == "numpy":
            outs = _numpy_chunk(family, problems, call, cb)
        else:
            st0 = chunk[0][2]
            ops = self._batch_workspace(st0.prob.image_shape, st0.prob.dtype, ndim, family, len(chunk))
            from . import batch as _batch

            bps = [device_problem(p)[1] for p in problems]
            raw = _batch.solve(ops, bps, max_iter=call.max_iter, tol=call.tol, check_every=self.check_every,
                               callback=cb, t0=t0)
            outs = []
            for r, bp in zip(raw, bps):
                outs.append({"image": r["image_n"].astype(np.complex128) * bp.scale, "iterations": r["iterations"],
                             "converged": r["converged"], "rows": r["rows"], "wall_s": r["wall_s"]})
        elapsed = time.perf_counter() - t0
        share = elapsed / len(chunk)
        for (i, ci, st, t_i), out in zip(chunk, outs):
            out["history"] = _history(out.pop("rows"), out.pop("wall_s"), st.units, t0 - t_i)
            out["support"] = None
            results[i] = rd_result(ci, st, out, t_i, runtime_s=st.setup_s + share)


def _family(call) -> str | None:
    """The batched solver family of a checked call, or None where it runs problem by problem."""
    spec = call.spec
    if (spec.name not in _BATCHED or not spec.builtin or call.formation != "rd" or call.estimation.active
            or call.lam == "min_entropy"):
        return None
    if spec.name == "fista":
        return "fista"
    return "admm" if call.loss == "l2" else "robust"


def _lams(lam, b, call) -> list | None:
    """Per-problem λ values of a solve (None: the plan's), checked like reconstruct's ``lam``."""
    if lam is None:
        return None
    if call.spec.lam == "none":
        raise ClisarValueError(f"lam: method {call.method!r} takes no sparsity weight, got lam={lam!r}")
    arr = np.atleast_1d(np.asarray(lam, dtype=object))
    if arr.ndim != 1 or (b is None and arr.size != 1) or (b is not None and arr.size not in (1, b)):
        raise ClisarValueError(f"lam: expected one number or one per problem ({b if b is not None else 1}), got "
                               f"{np.shape(lam)}")
    out = []
    for v in arr:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) \
                or v < 0:
            raise ClisarValueError(f"lam: expected finite numbers >= 0 (read through lam_scale), got {v!r}")
        out.append(float(v))
    return out * (b if b is not None and len(out) == 1 else 1)


def _history(rows: np.ndarray, wall: np.ndarray, units: dict, offset: float) -> History:
    """A :class:`History` from the solver's rows (objective, primal, dual, penalty, nmse), in the
    caller's units, ``wall_s`` on the problem's own clock."""
    names = ("objective", "primal_residual", "dual_residual", "penalty", "nmse")
    cols = {f: rows[:, j] * units.get(f, 1.0) for j, f in enumerate(names)}
    return History(wall_s=np.asarray(wall, np.float64) + offset, **cols)


def _indexed(callback, i):
    def cb(record):
        return callback({**record, "problem": i})
    return cb


def _batch_masks(mask, b: int, shape: tuple) -> list:
    """Per-problem masks of a batch from (B, M, N), (B, N), (M, N), (N,) or any array that
    broadcasts to (B, M, N)."""
    from ..aperture import bool_mask

    m, n = shape
    mk = bool_mask(mask)
    if mk.shape in ((m, n), (n,)):
        return [mk] * b
    if mk.shape == (b, n):
        return [mk[i] for i in range(b)]
    if mk.ndim == 3:
        try:
            full = np.broadcast_to(mk, (b, m, n))
        except ValueError:
            pass
        else:
            if mk.shape[1] == 1:  # per-pulse masks given as (B, 1, N)
                return [full[i][0] for i in range(b)] if mk.shape[0] == b else [mk[0, 0]] * b
            return [full[i] for i in range(b)]
    raise ClisarValueError(f"mask: expected shape ({b}, {m}, {n}), ({b}, {n}) per pulse, or ({m}, {n}) or ({n},) "
                           f"shared by the batch of {b}, got shape {mk.shape}")


def _batch_truths(truth, b: int) -> list:
    if truth is None:
        return [None] * b
    t = np.asarray(truth)
    if t.ndim == 2:
        return [t] * b
    if t.ndim == 3 and t.shape[0] == b:
        return [t[i] for i in range(b)]
    raise ClisarValueError(f"truth: expected the image grid (R, C) for every problem or ({b}, R, C), got shape "
                           f"{t.shape}")


def _numpy_chunk(family, problems, call, cb) -> list:
    """The NumPy twin of a batched chunk (:mod:`.batch_numpy`), complex128, caller units."""
    from . import batch_numpy as _bn

    rows = [_Rows() for _ in problems]
    recorders = [_ChunkRecorder(r, None if cb is None else (lambda k, row, p=p: cb(p, k, row)))
                 for p, r in enumerate(rows)]
    y = np.stack([p.prepared.y for p in problems])
    d = np.stack([p.prepared.d for p in problems])
    truth = [p.prepared.truth for p in problems]
    lam = np.array([p.lam for p in problems])
    kw = dict(max_iter=call.max_iter, tol=call.tol, truth=truth, recorders=recorders)
    if family == "admm":
        z, its, conv = _bn.admm_batch(y, d, lam, [p.penalty for p in problems], **kw)
    elif family == "robust":
        delta = None if call.loss == "lad" else np.array([p.delta for p in problems])
        z, its, conv = _bn.robust_batch(y, d, lam, [p.penalty for p in problems], delta=delta, **kw)
    else:
        delta = None if problems[0].delta is None else np.array([p.delta for p in problems])
        z, its, conv = _bn.fista_batch(y, d, lam, delta=delta, **kw)
    return [{"image": z[i], "iterations": int(its[i]), "converged": bool(conv[i]), "rows": rows[i].array(),
             "wall_s": np.asarray(rows[i].wall)} for i in range(len(problems))]


class _Rows:
    def __init__(self):
        self.rows, self.wall = [], []

    def array(self) -> np.ndarray:
        return np.asarray(self.rows, np.float64).reshape(-1, 5)


class _ChunkRecorder:
    """A :class:`~.problem.Recorder` stand-in for the NumPy twin: raw rows, the callback per row."""

    def __init__(self, rows: _Rows, callback):
        self._rows, self._cb, self._t0 = rows, callback, time.perf_counter()

    def add(self, iteration: int, **values) -> bool:
        row = [float(values.get(f, math.nan)) for f in ("objective", "primal_residual", "dual_residual", "penalty",
                                                         "nmse")]
        self._rows.rows.append(row)
        self._rows.wall.append(time.perf_counter() - self._t0)
        return bool(self._cb(iteration, np.asarray(row))) if self._cb is not None else False


# -- the plans behind reconstruct ----------------------------------------------------------
_CACHE = threading.local()
_CACHE_SIZE = 8


def cached_plan(kwargs: dict) -> ImagingPlan:
    """The plan of a :func:`clisar.reconstruct` call (its keywords less ``truth`` and
    ``callback``, which are the solve's): cached per thread when every keyword is hashable
    (arrays and geometries make a fresh plan, whose kernels and FFT plans are cached all the
    same)."""
    from .calls import checked_call

    try:
        key = tuple(sorted(kwargs.items()))
        hash(key)
    except TypeError:
        return ImagingPlan._from_call(checked_call(**kwargs))
    cache = getattr(_CACHE, "plans", None)
    if cache is None:
        cache = _CACHE.plans = OrderedDict()
    plan = cache.get(key)
    if plan is None:
        plan = ImagingPlan._from_call(checked_call(**kwargs))
        cache[key] = plan
        while len(cache) > _CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return plan
