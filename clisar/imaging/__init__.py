"""Sparse-aperture ISAR imaging: one entry point, :func:`reconstruct`, for every method.

Methods (one module each; the forward model, grid and orientation are shared, see
:mod:`clisar.imaging.problem`):

* ``"rd"`` range-Doppler (:mod:`.rd`), * ``"omp"`` 2-D OMP (:mod:`.omp`),
* ``"admm"`` fixed-penalty and ``"iadmm"`` adaptive-penalty ADMM (:mod:`.admm`),
* ``"fista"`` (:mod:`.fista`).

Engines: ``"opencl"`` (FFTs through the provider of :mod:`clisar.fft`, elementwise work in the
fused kernels of ``kernels/imaging.cl``, only residual scalars read back per iteration) and
``"numpy"`` (the independent references, complex128, for tests and comparisons).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import metrics
from ..errors import ClisarValueError
from . import admm as _admm
from . import fista as _fista
from . import omp as _omp
from . import rd as _rd
from .problem import History, ImagingResult, Problem, objective, prepare, _Recorder

__all__ = ["reconstruct", "ImagingResult", "History", "METHODS", "ENGINES", "WINDOWS", "LAM_SCALES", "DEFAULT_LAM_SWEEP"]

METHODS = ("rd", "omp", "admm", "iadmm", "fista")
ENGINES = ("opencl", "numpy")
WINDOWS = _rd.WINDOWS
LAM_SCALES = ("max", "noise")
#: λ / max|A^H y| values tried by ``lam="auto"``.
DEFAULT_LAM_SWEEP = tuple(float(v) for v in np.geomspace(0.01, 0.3, 7))
_DEFAULT_MAX_ITER = {"admm": 300, "iadmm": 300, "fista": 500, "omp": 200}
_DEFAULT_TOL = {"admm": 1e-4, "iadmm": 1e-4, "fista": 1e-5, "omp": 1e-3}


def _positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ClisarValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def _check_choice(name, value, options):
    if not isinstance(value, str) or value not in options:
        raise ClisarValueError(f"{name}: expected one of {', '.join(repr(o) for o in options)}, got {value!r}")
    return value


def reconstruct(data, mask, *, method="iadmm", lam=0.1, max_iter=None, tol=None, truth=None, device=None,
                fft="auto", callback=None, engine="opencl", upsample=1, window="none", lam_scale="max",
                lam_sweep=None, rho=1.0, mu=10.0, tau=2.0, adapt_every=1, freeze_after=100, balance="absolute",
                precision=None,
                range_axis_m=None, cross_range_axis_m=None, separable=None) -> ImagingResult:
    """Image a sparse aperture.

    Parameters
    ----------
    data : (M, N) complex
        Echo samples, M frequencies × N pulses (as :func:`clisar.phase_sum` returns them);
        complex64 runs in single precision, complex128 in double (needs cl_khr_fp64).
    mask : (M, N) or (N,) bool
        True where a sample (or a whole pulse) was observed; unobserved data are ignored.
    method : "rd" | "omp" | "admm" | "iadmm" | "fista"
    lam : float ≥ 0 or "auto"
        Sparsity weight relative to the data: λ = lam·max|A^H y| (``lam_scale="max"``; lam ≥ 1
        gives the zero image, the exact minimiser) or λ = lam·σ̂ with the robust background
        scale σ̂ = median|A^H y|/√ln 2 (``lam_scale="noise"``). ``"auto"``: solve for each
        value of ``lam_sweep`` (default :data:`DEFAULT_LAM_SWEEP`, relative to max|A^H y|) and
        keep the image of minimum entropy (the usual rule; it favours sparser images, so the
        sweep's upper end bounds it); the result's ``sweep`` lists every try. lam = 0 gives the
        least-squares image nearest zero (zero-filled spectrum). Unused by rd and omp.
    max_iter : int
        Iterations (ADMM/FISTA; default 300/500) or atoms, the sparsity level (OMP; default 200).
    tol : float ≥ 0
        ADMM: relative primal/dual tolerance (Boyd's rule, default 1e-4); FISTA: relative step
        (1e-5); OMP: stop when ‖residual‖ ≤ tol·‖y‖ (1e-3).
    truth : (R, C) complex or None
        Truth image on the output grid (fftshifted, rows = range); enables the NMSE history.
    device, fft
        OpenCL device (see :func:`clisar.get_device`) and FFT provider ("auto", "vkfft", "host").
    callback : callable(record: dict) -> bool or None
        Called after every iteration with the history row (keys iteration, objective,
        primal_residual, dual_residual, penalty, wall_s, nmse); returning True stops.
    engine : "opencl" | "numpy"
    upsample : int
        Image grid R × C = upsample·M × upsample·N (2: the super-resolution grid).
    window : "none" | "hann" | "hamming" | "taylor"
        RD window (unused by the sparse methods).
    rho, mu, tau, adapt_every, freeze_after, balance
        ADMM penalty (δ, fixed for "admm", the start for "iadmm") and the adaptive rule of
        :mod:`clisar.imaging.admm` (μ, τ, period, iterations after which ρ is frozen, and
        "absolute" or "relative" residual balancing).
    precision : None | "single" | "double"
        Overrides the precision implied by the data's dtype.
    range_axis_m, cross_range_axis_m : 1-D float or None
        Axes in metres of the native (length M, N) or the image grid; default: bins.
    separable : None | bool
        Device engine: use the exactly equivalent range-compressed form with 1-D FFTs over the
        pulses (see :mod:`clisar.imaging.problem`) when the mask is per pulse and upsample = 1
        (None: whenever it applies; False: always the 2-D form).

    Returns
    -------
    :class:`ImagingResult` with the (R, C) image (rows = range, columns = cross-range,
    fftshifted), its axes, iterations, converged flag, timings and per-iteration history.
    All-zero data give the zero image (iterations 0, converged).
    """
    t_start = time.perf_counter()
    method = _check_choice("method", method, METHODS)
    engine = _check_choice("engine", engine, ENGINES)
    lam_scale = _check_choice("lam_scale", lam_scale, LAM_SCALES)
    window = _check_choice("window", window, WINDOWS)
    from ..fft import FFT_PROVIDERS

    fft = _check_choice("fft", fft, FFT_PROVIDERS)
    if callback is not None and not callable(callback):
        raise ClisarValueError(f"callback: expected a callable(record) or None, got {type(callback).__name__}")
    auto = isinstance(lam, str)
    if auto:
        if lam != "auto":
            raise ClisarValueError(f"lam: expected a number >= 0 or 'auto', got {lam!r}")
        sweep = DEFAULT_LAM_SWEEP if lam_sweep is None else lam_sweep
        sweep = np.asarray(sweep, dtype=np.float64)
        if sweep.ndim != 1 or sweep.size == 0 or not np.all(np.isfinite(sweep)) or np.any(sweep < 0):
            raise ClisarValueError(f"lam_sweep: expected a non-empty 1-D sequence of values >= 0, got {lam_sweep!r}")
    else:
        if isinstance(lam, bool) or not isinstance(lam, (int, float, np.integer, np.floating)) or not math.isfinite(lam) or lam < 0:
            raise ClisarValueError(f"lam: expected a finite number >= 0 (relative to max|A^H y|) or 'auto', got {lam!r}")
    max_iter = _DEFAULT_MAX_ITER.get(method, 1) if max_iter is None else _positive_int("max_iter", max_iter)
    tol = _DEFAULT_TOL.get(method, 0.0) if tol is None else tol
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)) or not math.isfinite(tol) or tol < 0:
        raise ClisarValueError(f"tol: expected a finite number >= 0, got {tol!r}")
    opts = _admm.AdmmOptions(rho=rho, adaptive=(method == "iadmm"), mu=mu, tau=tau, adapt_every=adapt_every,
                             freeze_after=freeze_after, balance=balance)
    prob = prepare(data, mask, upsample=upsample, truth=truth, precision=precision, range_axis_m=range_axis_m,
                   cross_range_axis_m=cross_range_axis_m, separable=separable)
    if method == "rd" and prob.scale > 0:
        w = _rd._weights(prob.d, prob.data_shape, window)
        if not w.sum() > 0:
            raise ClisarValueError(f"window: {window!r} gives zero weight to every observed sample (they sit on the window's edges); use window='none'")

    ops = None
    if engine == "opencl":
        from .problem import DeviceOps

        # RD is one 2-D inverse transform of the windowed data; the iterative methods use the
        # separable form when it applies
        ndim = 1 if (prob.separable and method != "rd") else 2
        ops = DeviceOps(device, prob.image_shape, prob.dtype, fft, ndim=ndim)
    setup_s = time.perf_counter() - t_start

    if auto and method in ("admm", "iadmm", "fista"):
        tries = []
        best = None
        solved = {}
        for lr in sweep:
            t0 = time.perf_counter()
            res = _solve(prob, method, engine, ops, float(lr) * prob.scale, max_iter, tol, opts, window, None)
            solved[float(lr)] = res
            ent = metrics.entropy(res["image"]) if np.any(res["image"] != 0) else math.nan
            tries.append({"lam_rel": float(lr), "lam": float(lr) * prob.scale, "entropy": ent,
                          "iterations": res["iterations"], "converged": res["converged"],
                          "elapsed_s": time.perf_counter() - t0})
            if not math.isnan(ent) and (best is None or ent < best[0]):
                best = (ent, float(lr))
        chosen = best[1] if best is not None else float(sweep[0])
        lam_abs = chosen * prob.scale
        # re-run the chosen λ only when a callback must watch it
        out = solved[chosen] if callback is None else _solve(prob, method, engine, ops, lam_abs, max_iter, tol, opts,
                                                              window, callback)
        out["sweep"] = tries
    else:
        if auto:
            lam_abs = 0.0
        elif lam_scale == "noise":
            lam_abs = float(lam) * float(np.median(np.abs(prob.adjoint()))) / math.sqrt(math.log(2.0))
        else:
            lam_abs = float(lam) * prob.scale
        if method in ("rd", "omp"):
            lam_abs = 0.0  # no ℓ1 term: the result reports λ = 0 and OMP's objective is ½‖r‖²
        out = _solve(prob, method, engine, ops, lam_abs, max_iter, tol, opts, window, callback)
        out["sweep"] = None

    img_u = out["image"]
    image = np.fft.fftshift(img_u).astype(prob.dtype)
    final_nmse = math.nan
    if prob.truth is not None:
        final_nmse = metrics.nmse(img_u, prob.truth)
    return ImagingResult(
        image=image, range_axis=prob.range_axis, cross_range_axis=prob.cross_range_axis, axis_unit=prob.axis_unit,
        method=method, engine=engine, fft=("none" if ops is None else ops.plan.provider), lam=float(lam_abs),
        lam_rel=(float(lam_abs / prob.scale) if prob.scale > 0 else 0.0), iterations=int(out["iterations"]),
        converged=bool(out["converged"]), elapsed_s=time.perf_counter() - t_start, setup_s=setup_s,
        objective=objective(prob, img_u, lam_abs) if method != "rd" else math.nan, nmse=final_nmse,
        history=out["history"], support=out.get("support"), sweep=out["sweep"],
        device=("numpy" if ops is None else ops.dev.info.describe()),
    )


def _solve(prob: Problem, method, engine, ops, lam_abs, max_iter, tol, opts, window, callback) -> dict:
    """Run one method at absolute λ; the image is returned unshifted in caller units."""
    rec = _Recorder(callback)
    shape = prob.image_shape
    if prob.scale == 0.0 or (method in ("admm", "iadmm", "fista") and lam_abs >= prob.scale):
        # all-zero data, or λ ≥ max|A^H y|: X = 0 satisfies the optimality condition exactly
        return {"image": np.zeros(shape, np.complex128), "iterations": 0, "converged": True, "history": rec.history(),
                "support": np.zeros((0, 2), np.int64) if method == "omp" else None}
    if method == "rd":
        img = (_rd.solve_numpy(prob.y, prob.d, prob.data_shape, window) if engine == "numpy"
               else _rd.solve_device(ops, prob.y, prob.d, prob.data_shape, window))
        return {"image": img, "iterations": 0, "converged": True, "history": rec.history()}
    s = prob.scale
    truth_n = None if prob.truth is None else prob.truth / s
    y_dev = prob.y_rc if (ops is not None and ops.plan.ndim == 1) else prob.y  # data of the device form
    floor = 1e-3 * tol * prob.aty_norm
    if method in ("admm", "iadmm"):
        if engine == "numpy":
            z, k, conv = _admm.solve_numpy(prob.y, prob.d, lam_abs, opts, max_iter=max_iter, tol=tol,
                                           truth=prob.truth, recorder=rec)
        else:
            zn, k, conv = _admm.solve_device(ops, y_dev / s, prob.d, lam_abs / s, opts, max_iter=max_iter, tol=tol,
                                             floor_n=floor / s, truth_n=truth_n, recorder=rec, scale=s)
            z = zn.astype(np.complex128) * s
        return {"image": z, "iterations": k, "converged": conv, "history": rec.history()}
    if method == "fista":
        if engine == "numpy":
            x, k, conv = _fista.solve_numpy(prob.y, prob.d, lam_abs, max_iter=max_iter, tol=tol, truth=prob.truth,
                                            recorder=rec)
        else:
            xn, k, conv = _fista.solve_device(ops, y_dev / s, prob.d, lam_abs / s, max_iter=max_iter, tol=tol,
                                              floor_n=floor / s, truth_n=truth_n, recorder=rec, scale=s)
            x = xn.astype(np.complex128) * s
        return {"image": x, "iterations": k, "converged": conv, "history": rec.history()}
    # omp
    if engine == "numpy":
        x, k, conv, sup = _omp.solve_numpy(prob.y, prob.d, max_atoms=max_iter, tol=tol, recorder=rec)
    else:
        xn, k, conv, sup = _omp.solve_device(ops, y_dev / s, prob.d, max_atoms=max_iter, tol=tol, recorder=rec, scale=s)
        x = xn * s
    # support as (row, col) on the returned fftshifted grid
    rr, cc = shape
    pr, pc = np.divmod(sup, cc)
    support = np.stack([(pr + rr // 2) % rr, (pc + cc // 2) % cc], axis=1) if sup.size else np.zeros((0, 2), np.int64)
    return {"image": x, "iterations": k, "converged": conv, "history": rec.history(), "support": support}


# ---------------------------------------------------------------------------------------------
# command line (wired into ``clisar`` by the CLI layer; the handler is the only code here that prints)
# ---------------------------------------------------------------------------------------------
def add_cli(subparsers) -> None:
    """Register ``clisar reconstruct INPUT.npz``: image the arrays ``data`` (M × N complex),
    ``mask`` (optional: (M, N) or (N,) bool, default all observed) and ``truth`` (optional) of
    an .npz file and write the image, axes and history to ``--output``."""
    p = subparsers.add_parser("reconstruct", help="image a sparse aperture stored in an .npz file",
                              description=add_cli.__doc__)
    p.add_argument("input", help=".npz with arrays data, and optionally mask and truth")
    p.add_argument("--method", default="iadmm", choices=METHODS)
    p.add_argument("--lam", default="0.1", help="λ relative to max|A^H y|, or 'auto'")
    p.add_argument("--max-iter", type=int, default=None)
    p.add_argument("--tol", type=float, default=None)
    p.add_argument("--upsample", type=int, default=1)
    p.add_argument("--window", default="none", choices=WINDOWS)
    p.add_argument("--engine", default="opencl", choices=ENGINES)
    p.add_argument("--fft", default="auto", choices=("auto", "vkfft", "host"))
    p.add_argument("--device", default=None)
    p.add_argument("--output", default=None, help="output .npz (default: INPUT with suffix .<method>.npz)")
    p.set_defaults(func=_cli_reconstruct)


def _cli_reconstruct(args) -> int:
    import os
    import tempfile
    from pathlib import Path

    src = Path(args.input)
    try:
        with np.load(src) as f:
            if "data" not in f:
                print(f"{src}: expected an array named 'data' (M frequencies x N pulses); found {sorted(f.files)}")
                return 2
            data = f["data"]
            mask = f["mask"] if "mask" in f else np.ones(data.shape[-1], bool)
            truth = f["truth"] if "truth" in f else None
    except (OSError, ValueError) as exc:
        print(f"{src}: cannot read as .npz ({exc})")
        return 2
    from ..errors import ClisarError

    try:
        lam = args.lam if args.lam == "auto" else float(args.lam)
    except ValueError:
        print(f"--lam: expected a number >= 0 or 'auto', got {args.lam!r}")
        return 2
    try:
        res = reconstruct(data, mask, method=args.method, lam=lam, max_iter=args.max_iter, tol=args.tol, truth=truth,
                          device=args.device, fft=args.fft, engine=args.engine, upsample=args.upsample,
                          window=args.window)
    except ClisarError as exc:
        print(f"{src}: {exc}")
        return 2
    out = Path(args.output) if args.output else src.with_suffix(f".{args.method}.npz")
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".npz.tmp")
    os.close(fd)
    with open(tmp, "wb") as fh:
        np.savez(fh, image=res.image, range_axis=res.range_axis, cross_range_axis=res.cross_range_axis,
                 **{f"history_{k}": getattr(res.history, k) for k in _Recorder.FIELDS})
    os.replace(tmp, out)
    nm = "" if math.isnan(res.nmse) else f", NMSE {res.nmse:.3e} ({10 * math.log10(max(res.nmse, 1e-300)):.1f} dB)"
    lam_txt = f", λ = {res.lam_rel:.3g}·max|A^H y|" if res.method in ("admm", "iadmm", "fista") else ""
    print(f"{res.method} on {res.device} (fft {res.fft}): {res.iterations} iterations, "
          f"{'converged' if res.converged else 'not converged'}, {res.elapsed_s:.3f} s{nm}{lam_txt}")
    if np.any(res.image):
        print(f"entropy {metrics.entropy(res.image):.3f}, contrast {metrics.contrast(res.image):.3f}; wrote {out}")
    else:
        print(f"zero image; wrote {out}")
    return 0
