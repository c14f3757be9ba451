"""Sparse-aperture ISAR imaging: one entry point, :func:`reconstruct`, for every method.

Methods (one module each; the forward model, grid and orientation are shared, see
:mod:`clisar.imaging.problem`):

* ``"rd"`` range-Doppler (:mod:`.rd`), * ``"omp"`` 2-D OMP (:mod:`.omp`),
* ``"admm"`` fixed-penalty and ``"iadmm"`` adaptive-penalty ADMM (:mod:`.admm`, robust losses
  in :mod:`.robust`), * ``"fista"`` (:mod:`.fista`).

Data terms (``loss``): ``"l2"`` (the lasso), ``"lad"`` (least absolute deviations) and ``"huber"``
for impulsive noise. λ rules and default penalties: :mod:`.rules`.

Engines: ``"opencl"`` (FFTs through the provider of :mod:`clisar.fft`, elementwise work in the
fused kernels of ``kernels/imaging.cl``, only residual scalars read back per iteration) and
``"numpy"`` (the independent references, complex128, for tests and comparisons).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import metrics
from ..errors import ClisarTypeError, ClisarValueError
from . import admm as _admm
from . import autofocus as _autofocus
from . import fista as _fista
from . import omp as _omp
from . import polar as _polar
from . import rd as _rd
from . import robust as _robust
from . import rules as _rules
from .problem import DFTS, History, ImagingResult, Problem, _Recorder, objective, prepare

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy.typing as npt

    from ..geometry import CPIGeometry

__all__ = ["reconstruct", "ImagingResult", "History", "METHODS", "FORMATIONS", "AUTOFOCUS", "RANGE_ALIGNMENTS", "ENGINES", "WINDOWS", "LOSSES", "PENALTIES",
           "LAM_RULES", "LAM_SCALES", "DFTS", "DEFAULT_LAM_SWEEP"]

METHODS = ("rd", "omp", "admm", "iadmm", "fista")
FORMATIONS = ("rd", "polar", "backprojection", "auto")
ENGINES = ("opencl", "numpy")
AUTOFOCUS = _autofocus.AUTOFOCUS
RANGE_ALIGNMENTS = _autofocus.RANGE_ALIGNMENT
WINDOWS = _rd.WINDOWS
LOSSES = _robust.LOSSES
PENALTIES = _admm.PENALTIES
LAM_RULES = ("auto", "min_entropy")
LAM_SCALES = ("max", "noise", "absolute")
#: λ / λ_max values tried by ``lam="min_entropy"``.
DEFAULT_LAM_SWEEP = tuple(float(v) for v in np.geomspace(0.01, 0.3, 7))
_DEFAULT_MAX_ITER = {"admm": 300, "iadmm": 300, "fista": 500, "omp": 500}
_DEFAULT_TOL = {"admm": 1e-4, "iadmm": 1e-4, "fista": 1e-5, "omp": 1e-3}
#: the LAD pilot that sets Huber's δ needs only its residuals' median, not a tight minimiser
_PILOT_TOL = 1e-3
#: Huber's δ in units of the robust residual scale σ̂ (95 % efficiency for Gaussian residuals)
HUBER_DELTA_FACTOR = 1.5
_LASSO = ("admm", "iadmm", "fista")


def _positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ClisarValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def _check_choice(name, value, options):
    if not isinstance(value, str) or value not in options:
        raise ClisarValueError(f"{name}: expected one of {', '.join(repr(o) for o in options)}, got {value!r}")
    return value


def _finite(name, value, *, positive=False, allow_none=False):
    if value is None and allow_none:
        return None
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating)) and math.isfinite(value)
    if not ok or value < 0 or (positive and value == 0):
        raise ClisarValueError(f"{name}: expected a finite number {'> 0' if positive else '>= 0'}"
                               f"{' or None' if allow_none else ''}, got {value!r}")
    return float(value)


def reconstruct(data: npt.ArrayLike, mask: npt.ArrayLike, *, method: str = "iadmm", loss: str = "l2",
                lam: float | str = "auto", max_iter: int | None = None, tol: float | None = None,
                truth: npt.ArrayLike | None = None, device: Any = None, fft: str = "auto",
                callback: Callable[[dict], bool | None] | None = None, engine: str = "opencl", upsample: int = 1,
                window: str = "none", lam_scale: str = "max", lam_sweep: npt.ArrayLike | None = None,
                penalty: str | None = None, rho: float | None = None, alpha: float | None = None,
                mu: float | None = None, tau: float | None = None, adapt_every: int = 1, freeze_after: int = 100,
                balance: str | None = None, huber_delta: float | None = None, dft: str = "unitary",
                precision: str | None = None, range_axis_m: npt.ArrayLike | None = None,
                cross_range_axis_m: npt.ArrayLike | None = None, geometry: CPIGeometry | None = None,
                separable: bool | None = None, formation: str = "rd",
                grid_m: tuple | None = None, autofocus: str = "none", range_alignment: str = "none",
                entropy_order: float | str = "auto") -> ImagingResult:
    """Image a sparse aperture.

    Parameters
    ----------
    data : (M, N) complex
        Echo samples, M frequencies × N pulses (as :func:`clisar.phase_sum` returns them);
        complex64 runs in single precision, complex128 in double (needs cl_khr_fp64).
    mask : (M, N) or (N,) bool
        True where a sample (or a whole pulse) was observed; unobserved data are ignored.
    method : "rd" | "omp" | "admm" | "iadmm" | "fista"
    loss : "l2" | "lad" | "huber"
        Data term of admm, iadmm (all three) and fista (l2, huber): ½‖r‖² (the lasso), ‖r‖₁
        (least absolute deviations) or the Huber function h_δ (quadratic up to δ, linear
        beyond), r = P·F(X) − y. The robust losses resist the impulses of Class A noise
        (:mod:`clisar.imaging.robust`); they always run the 2-D form.
    lam : float ≥ 0, "auto" or "min_entropy"
        Sparsity weight. ``"auto"`` (default): the noise rule of :mod:`clisar.imaging.rules`,
        λ = 0.8·√(ln N)·σ_ψ with σ_ψ the noise scale of the back-projected residual map of the
        loss (a robust estimate for l2 and huber, pivotal √(n_obs/N) for lad); for OMP the
        stopping threshold √(ln N)·σ_ψ on the residual's largest correlation. ``"min_entropy"``:
        solve for each value of ``lam_sweep`` (default :data:`DEFAULT_LAM_SWEEP`, relative to
        λ_max) and keep the image of minimum entropy — the classic rule, biased to over-sparse
        images (it picks the largest λ offered on the default scene); ``sweep`` lists every try.
        A number is read through ``lam_scale``. Unused by rd.
    lam_scale : "max" | "noise" | "absolute"
        A numeric lam is relative to λ_max, the smallest λ whose minimiser is the zero image
        (l2: max|A^H y|; lam ≥ 1 gives the zero image exactly), relative to σ_ψ ("noise"), or λ
        itself in the data's units under the ``dft`` convention ("absolute", e.g. the paper's
        λ = 3000). For OMP, λ is the threshold on max|A^H r| (λ_max = max|A^H y|).
    max_iter : int
        Iterations (ADMM/FISTA; default 300/500) or the cap on atoms (OMP; default 500).
    tol : float ≥ 0
        ADMM: relative primal/dual tolerance (Boyd's rule, default 1e-4; robust losses on the
        stacked constraint); FISTA: relative step (1e-5); OMP: stop when ‖residual‖ ≤ tol·‖y‖
        (1e-3), besides the noise threshold.
    truth : (R, C) complex or None
        Truth image on the output grid (fftshifted, rows = range); enables the NMSE history.
    device, fft
        OpenCL device (see :func:`clisar.get_device`) and FFT provider ("auto", "vkfft", "host", "mkl"; see :mod:`clisar.fft`).
    callback : callable(record: dict) -> bool or None
        Called after every iteration with the history row (keys iteration, objective,
        primal_residual, dual_residual, penalty, wall_s, nmse); returning True stops.
    engine : "opencl" | "numpy"
    upsample : int
        Image grid R × C = upsample·M × upsample·N (2: the super-resolution grid).
    window : "none" | "hann" | "hamming" | "taylor"
        RD window (unused by the sparse methods).
    penalty : None | "adaptive" | "residual_balancing"
        iadmm's penalty rule (:mod:`clisar.imaging.admm`): None or "adaptive" is the
        scale-invariant start with over-relaxation and a relative-residual guard, frozen after
        ``freeze_after`` iterations; "residual_balancing" the classic rule from ρ = 1 (robust
        losses: from their scale-invariant start, since their ρ carries a data unit; on relative
        residuals for lad). admm keeps its penalty fixed ("fixed").
    rho, alpha, mu, tau, adapt_every, freeze_after, balance
        Overrides of the rule's settings: the (starting) penalty δ, the over-relaxation α in
        (0, 2), the residual ratio μ and factor τ, the adaptation period, the iterations after
        which ρ is frozen, and "absolute" or "relative" residuals. ``rho`` is stated in the
        ``dft`` convention for the l2 loss (admm default 1, the paper's δ = 1); robust losses
        take it in the unitary form's units.
    huber_delta : float > 0 or None
        Huber's δ in the data's units; None: 1.5·σ̂ with σ̂ = median|y − A·X_LAD|/√ln 2 from a
        LAD pilot solve (its iterations are in ``pilot_iterations``).
    dft : "unitary" | "unnormalised"
        The DFT the problem is stated with: unitary (‖A‖ = 1, the default) or the unnormalised
        matrices of the paper's formulation (‖A‖² = R·C), for which λ, ρ, the objective and the
        image are read in that convention (:mod:`clisar.imaging.problem`).
    precision : None | "single" | "double"
        Overrides the precision implied by the data's dtype.
    range_axis_m, cross_range_axis_m : 1-D float or None
        Axes in metres of the native (length M, N) or the image grid, ascending (the images' row
        and column order; a mirrored axis is refused); default: bins.
    geometry : CPIGeometry or None
        Takes the axes from the geometry the data were simulated with (``range_axis_m``,
        ``cross_range_axis_m``, ``doppler_axis_hz``); instead of the two axes above.
    separable : None | bool
        Device engine: use the exactly equivalent range-compressed form with 1-D FFTs over the
        pulses (see :mod:`clisar.imaging.problem`) when the mask is per pulse, upsample = 1 and
        the loss is l2 (None: whenever it applies; False: always the 2-D form).
    formation : "rd" | "polar" | "backprojection" | "auto"
        How the image is formed from the data. "rd": the range-Doppler model (a 2-D DFT; every
        method). "polar" (needs ``geometry``): the far-field model on each sample's true
        spatial frequency (:mod:`clisar.imaging.polar`, a 2-D NUFFT; no migration or
        small-angle assumption). "backprojection" (needs ``geometry``): the exact geometry,
        each pixel's true range at each pulse (:mod:`clisar.imaging.backprojection`, O(M·N) per
        pixel). On both, method "rd" is the matched-filter image and admm, iadmm and fista
        solve the sparse problem on that model (:mod:`clisar.imaging.linear`; l2 loss, ``lam``
        "auto" or relative to λ_max). "auto": "polar" when ``geometry`` predicts migration
        beyond one cell (its migration warning) and the method runs there, else "rd".
    autofocus : "none" | "pga" | "entropy" | "joint"
        Estimate and remove a residual per-pulse phase before imaging
        (:mod:`clisar.imaging.autofocus`): phase gradient autofocus, minimum-entropy autofocus
        (started from PGA), or, for admm, iadmm and fista on the range-Doppler model, sparse
        imaging alternating with a closed-form per-pulse phase update (started from the
        minimum-entropy estimate). Missing pulses are not estimated. The estimate is
        ``phase_estimate_rad``.
    entropy_order : "auto" or float in [0.5, 1]
        The order α of the entropy that minimum-entropy autofocus minimises (also the start of
        "joint"): 1 the Shannon entropy; below, the Rényi entropy ln(Σp^α)/(1 − α). Below 1 it
        weighs an extended target's many cells more against its glints and is less biased there
        (the ISS at +10 dB: 0.08–0.09 rad RMS at 0.75 against 0.11–0.12 at 1), but where pulses
        are missing those cells are the gaps' sidelobes, and it lands further from the truth.
        "auto": 0.75 where every pulse is observed and the search runs on the range-Doppler
        image, else 1 (on the polar-format image, started from PGA on migrating profiles, the
        lower order more often stops in a local minimum); the order used is ``entropy_order``
        of the result. Below 0.5 the entropy's derivative is unbounded at dark pixels.
    range_alignment : "none" | "correlation" | "entropy"
        Align the pulses' range profiles first (envelope correlation per pulse, or the linear walk
        of minimum entropy of the average profile); the estimate is ``range_estimate_m``.
    grid_m : (range_axis_m, cross_range_axis_m) or None
        The polar or back-projection image grid (uniform for polar) in metres in the image plane of the geometry's reference
        time (ascending axes, any spacing); None: the geometry's range-Doppler grid.

    Returns
    -------
    :class:`ImagingResult` with the (R, C) image (rows = range, columns = cross-range,
    fftshifted), its axes, iterations, converged flag, timings, the λ and rules used and the
    per-iteration history. All-zero data give the zero image (iterations 0, converged).
    """
    call = dict(locals())  # the arguments, for the motion-estimation wrapper
    t_start = time.perf_counter()
    autofocus = _check_choice("autofocus", autofocus, _autofocus.AUTOFOCUS)
    range_alignment = _check_choice("range_alignment", range_alignment, _autofocus.RANGE_ALIGNMENT)
    if not isinstance(_autofocus.check_order_name(entropy_order), str):
        entropy_order = _finite("entropy_order", entropy_order, positive=True)
        if not 0.5 <= entropy_order <= 1.0:  # below 0.5 the entropy's derivative is unbounded at dark pixels
            raise ClisarValueError(f"entropy_order: expected a number in [0.5, 1] (1: the Shannon entropy; below, "
                                   f"the Rényi entropy of that order) or 'auto', got {entropy_order!r}")
    if autofocus == "joint" and method not in _LASSO:
        raise ClisarValueError(f"autofocus: 'joint' estimates the phase with a sparse solver (admm, iadmm, fista); "
                               f"method {method!r} takes 'pga' or 'entropy'")
    if autofocus == "joint" and formation not in ("rd", "auto"):
        raise ClisarValueError(f"autofocus: 'joint' runs on the range-Doppler model (formation='rd'), got "
                               f"formation={formation!r}; use 'pga' or 'entropy' with it")
    if autofocus != "none" or range_alignment != "none":
        _check_model_geometry(formation, geometry)  # before the estimation's work
        return _with_motion_estimation(call, autofocus, range_alignment, entropy_order, t_start)
    method = _check_choice("method", method, METHODS)
    engine = _check_choice("engine", engine, ENGINES)
    lam_scale = _check_choice("lam_scale", lam_scale, LAM_SCALES)
    window = _check_choice("window", window, WINDOWS)
    loss = _check_choice("loss", loss, LOSSES)
    dft = _check_choice("dft", dft, DFTS)
    from ..fft import FFT_PROVIDERS

    fft = _check_choice("fft", fft, FFT_PROVIDERS)
    if callback is not None and not callable(callback):
        raise ClisarValueError(f"callback: expected a callable(record) or None, got {type(callback).__name__}")
    if isinstance(lam, str):
        if lam not in LAM_RULES:
            raise ClisarValueError(f"lam: expected a number >= 0, 'auto' or 'min_entropy', got {lam!r}")
    elif isinstance(lam, bool) or not isinstance(lam, (int, float, np.integer, np.floating)) or not math.isfinite(lam) or lam < 0:
        raise ClisarValueError(f"lam: expected a finite number >= 0 (read through lam_scale), 'auto' or 'min_entropy', got {lam!r}")
    sweep = None
    if lam == "min_entropy":
        sweep = np.asarray(DEFAULT_LAM_SWEEP if lam_sweep is None else lam_sweep, dtype=np.float64)
        if sweep.ndim != 1 or sweep.size == 0 or not np.all(np.isfinite(sweep)) or np.any(sweep < 0):
            raise ClisarValueError(f"lam_sweep: expected a non-empty 1-D sequence of values >= 0, got {lam_sweep!r}")
    if lam == "min_entropy" and method == "omp":
        raise ClisarValueError("lam: 'min_entropy' sweeps λ for admm, iadmm and fista; omp takes 'auto' (its noise "
                               "threshold) or a number")
    if loss != "l2" and method not in _LASSO:
        raise ClisarValueError(f"loss: {loss!r} is a data term of admm, iadmm and fista; method {method!r} takes only 'l2'")
    if loss == "lad" and method == "fista":
        raise ClisarValueError("loss: 'lad' is not smooth, so FISTA does not apply; use method='admm' or 'iadmm' "
                               "(or loss='huber' with fista)")
    huber_delta = _finite("huber_delta", huber_delta, positive=True, allow_none=True)
    if huber_delta is not None and loss != "huber":
        raise ClisarValueError(f"huber_delta: applies to loss='huber', got loss={loss!r}")
    if penalty is not None:
        allowed = ("fixed",) if method == "admm" else ("adaptive", "residual_balancing") if method == "iadmm" else ()
        if penalty not in allowed:
            raise ClisarValueError(f"penalty: expected {' or '.join(repr(a) for a in allowed) or 'None'} for method "
                                   f"{method!r} (admm keeps δ fixed; iadmm adapts it), got {penalty!r}")
    if loss != "l2" and separable:
        raise ClisarValueError(f"separable: True needs the l2 loss (the {loss!r} loss is not invariant under the range "
                               "transform); pass None or False")
    max_iter = _DEFAULT_MAX_ITER.get(method, 1) if max_iter is None else _positive_int("max_iter", max_iter)
    tol = _DEFAULT_TOL.get(method, 0.0) if tol is None else tol
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)) or not math.isfinite(tol) or tol < 0:
        raise ClisarValueError(f"tol: expected a finite number >= 0, got {tol!r}")
    rule = _rule_name(method, penalty)
    _check_penalty_overrides(rho, alpha, mu, tau, adapt_every, freeze_after, balance)
    if loss == "lad" and balance == "absolute" and method == "iadmm":
        raise ClisarValueError("balance: 'absolute' compares the primal residual (data units) with the dual one "
                               "(no units, since ρ carries 1/data) for the lad loss; use 'relative' or None")
    doppler = None
    if geometry is not None:
        if range_axis_m is not None or cross_range_axis_m is not None:
            raise ClisarValueError("geometry: gives the axes itself; pass geometry= or range_axis_m and cross_range_axis_m, "
                                   "not both")
        try:
            range_axis_m, cross_range_axis_m = geometry.range_axis_m, geometry.cross_range_axis_m
            doppler = geometry.doppler_axis_hz
        except AttributeError:
            raise ClisarValueError(f"geometry: expected a CPIGeometry (with range_axis_m, cross_range_axis_m, "
                                   f"doppler_axis_hz), got {type(geometry).__name__}") from None
    formation = _resolve_formation(_check_choice("formation", formation, FORMATIONS), method, loss, geometry, lam=lam,
                                   lam_scale=lam_scale, dft=dft, engine=engine, upsample=upsample)
    if formation != "rd":
        overrides = dict(rho=rho, alpha=alpha, mu=mu, tau=tau, balance=balance)
        if method == "iadmm":
            overrides.update(adapt_every=adapt_every, freeze_after=freeze_after)
        return _model_formation(formation, data, mask, method, geometry, grid_m, engine, window, truth, precision,
                                device, upsample, fft, t_start, lam=lam, lam_scale=lam_scale, loss=loss,
                                max_iter=max_iter, tol=tol, callback=callback, dft=dft, overrides=overrides,
                                penalty=penalty)
    if grid_m is not None:
        raise ClisarValueError("grid_m: sets the grid of formation='polar' or 'backprojection'; the range-Doppler grid is the "
                               "data's own (use upsample= to refine it)")
    prob = prepare(data, mask, upsample=upsample, truth=truth, precision=precision, range_axis_m=range_axis_m,
                   cross_range_axis_m=cross_range_axis_m, separable=(False if loss != "l2" else separable), dft=dft,
                   doppler_axis_hz=doppler)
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
        ops = DeviceOps(device, prob.image_shape, prob.dtype, fft, ndim=ndim, kernels=_kernel_set(method, loss, huber_delta))
    setup_s = time.perf_counter() - t_start

    g = prob.gain
    lam_unit = g if loss == "lad" else g * g  # stated λ = λ of the unitary form × lam_unit
    units = {"objective": lam_unit, "penalty": (g * g if loss == "l2" else 1.0)}
    job = _Job(prob, method, engine, ops, loss, max_iter, tol, window, t0=t_start)

    # Huber's δ (and the residual scale its λ rule needs): given, or from a LAD pilot
    delta_u, sigma_r, pilot_its = None, math.nan, 0
    if loss == "huber":
        if huber_delta is not None:
            delta_u = huber_delta / g
            sigma_r = delta_u / HUBER_DELTA_FACTOR
        elif prob.scale > 0:
            lam_lad = _rules.auto_lam(_rules.noise_scale(prob.y, prob.d, "lad"), prob.d.size)
            pilot = job.solve(lam_lad, None, _penalty_options("iadmm", "lad", None, prob, 0.0, None, {}), tol=_PILOT_TOL,
                              method="iadmm", loss="lad", max_iter=_DEFAULT_MAX_ITER["iadmm"])
            pilot_its = pilot["iterations"]
            res = (np.fft.fft2(pilot["image"], norm="ortho") - prob.y)[prob.d]
            sigma_r = max(_rules.residual_scale(res), 1e-30 * prob.scale)
            delta_u = HUBER_DELTA_FACTOR * sigma_r
        else:
            delta_u = sigma_r = 1.0  # all-zero data: the zero image, whatever δ
    lmax = prob.scale if method in ("rd", "omp") or loss == "l2" else _rules.lam_max(prob.y, prob.d, loss, delta_u)
    job.lmax = lmax
    needs_noise = lam == "auto" or (not isinstance(lam, str) and lam_scale == "noise")
    sigma = _rules.noise_scale(prob.y, prob.d, loss, sigma_r) if needs_noise and method != "rd" else math.nan

    overrides = dict(rho=rho, alpha=alpha, mu=mu, tau=tau, adapt_every=adapt_every, freeze_after=freeze_after, balance=balance)
    tries = None
    if method == "rd":
        lam_u, lam_rule = 0.0, "given"
    elif lam == "min_entropy" and method in _LASSO:
        tries, best, solved = [], None, {}
        for lr in sweep:
            t0 = time.perf_counter()
            la = float(lr) * lmax
            res = job.solve(la, delta_u, _penalty_options(method, loss, penalty, prob, la / lmax if lmax > 0 else 0.0,
                                                         delta_u, overrides))
            solved[float(lr)] = res
            ent = metrics.entropy(res["image"]) if np.any(res["image"] != 0) else math.nan
            tries.append({"lam_rel": float(lr), "lam": la * lam_unit, "entropy": ent, "iterations": res["iterations"],
                          "converged": res["converged"], "runtime_s": time.perf_counter() - t0})
            if not math.isnan(ent) and (best is None or ent < best[0]):
                best = (ent, float(lr))
        chosen = best[1] if best is not None else float(sweep[0])
        lam_u, lam_rule = chosen * lmax, "min_entropy"
    elif lam in LAM_RULES:  # "auto" (and "min_entropy" for OMP, which has no λ sweep)
        lam_u = max(_rules.auto_lam(sigma, prob.d.size, _rules.OMP_FACTOR if method == "omp" else _rules.AUTO_FACTOR),
                    _rules.AUTO_FLOOR * lmax)
        lam_rule = "auto"
    else:
        lam_u = float(lam) * {"max": lmax, "noise": sigma, "absolute": 1.0 / lam_unit}[lam_scale]
        lam_rule = "given"
    if prob.scale == 0:
        lam_u = 0.0
    opts = _penalty_options(method, loss, penalty, prob, (lam_u / lmax if lmax > 0 else 0.0), delta_u, overrides) \
        if method in ("admm", "iadmm") else None
    if tries is not None and callback is None:
        out = solved[chosen]  # re-run the chosen λ only when a callback must watch it
    else:
        out = job.solve(lam_u, delta_u, opts, recorder=_Recorder(callback, units, t0=t_start))
    out["sweep"] = tries

    img_u = out["image"]
    if method == "rd" and g != 1.0:
        img_u = img_u / g  # the RD image's gain is for unit-modulus samples of the unitary model
    image = np.fft.fftshift(img_u).astype(prob.dtype)
    final_nmse = math.nan
    if prob.truth is not None:
        final_nmse = metrics.nmse(img_u, prob.truth)
    obj = math.nan
    if method != "rd":
        obj = objective(prob, out["image"], lam_u if method != "omp" else 0.0, loss, delta_u) * lam_unit
    return ImagingResult(
        image=image, range_axis=prob.range_axis, cross_range_axis=prob.cross_range_axis, axis_unit=prob.axis_unit,
        method=method, engine=engine, fft=("none" if ops is None else ops.plan.provider), lam=float(lam_u * lam_unit),
        lam_rel=(float(lam_u / lmax) if lmax > 0 else 0.0), iterations=int(out["iterations"]),
        converged=bool(out["converged"]), runtime_s=time.perf_counter() - t_start, setup_s=setup_s,
        objective=obj, nmse=final_nmse, history=out["history"], support=out.get("support"), sweep=out["sweep"],
        device=("numpy" if ops is None else ops.dev.info.describe()), loss=loss, lam_rule=lam_rule,
        noise_scale=float(sigma * lam_unit) if math.isfinite(sigma) else math.nan,
        huber_delta=(float(delta_u * g) if delta_u is not None else math.nan), pilot_iterations=int(pilot_its),
        penalty=(rule if method in ("admm", "iadmm") else ""), dft=dft, doppler_axis_hz=prob.doppler_axis,
    )


def _rule_name(method, penalty) -> str:
    if method == "admm":
        return "fixed"
    return penalty or "adaptive"


def _check_penalty_overrides(rho, alpha, mu, tau, adapt_every, freeze_after, balance) -> None:
    """Check the user's penalty overrides up front (the full options are built per solve)."""
    _admm.AdmmOptions(rho=1.0 if rho is None else rho, alpha=1.0 if alpha is None else alpha,
                      mu=10.0 if mu is None else mu, tau=2.0 if tau is None else tau, adapt_every=adapt_every,
                      freeze_after=freeze_after, balance="absolute" if balance is None else balance)


def _penalty_options(method, loss, penalty, prob: Problem, lam_rel, delta_u, overrides) -> _admm.AdmmOptions | None:
    """The :class:`AdmmOptions` of one solve in the unitary form's units (module docs of
    :mod:`.admm`, :mod:`.robust` and :mod:`.rules`); ``overrides`` are the caller's values."""
    if method not in ("admm", "iadmm"):
        return None
    rule = _rule_name(method, penalty)
    g2 = prob.gain ** 2
    rho = overrides.get("rho")
    if rho is not None:
        rho_u = float(rho) / g2 if loss == "l2" else float(rho)
    elif loss == "l2":
        rho_u = (1.0 / g2) if rule != "adaptive" else _rules.initial_rho("l2", prob.y, prob.d, lam_rel=lam_rel)
    else:
        rho_u = _rules.initial_rho(loss, prob.y, prob.d, delta=delta_u)
    if rule == "fixed":
        base = dict(adaptive=False, alpha=1.0, mu=10.0, tau=2.0, balance="absolute")
    elif loss == "lad":  # the classic rule on relative residuals: absolute ones have different units here
        base = dict(adaptive=True, alpha=(1.6 if rule == "adaptive" else 1.0), mu=10.0, tau=2.0, balance="relative")
    elif rule == "adaptive":
        base = dict(adaptive=True, alpha=1.6, mu=(100.0 if loss == "l2" else 10.0), tau=2.0, balance="relative",
                    support_floor_at=(10 if loss == "l2" else 0))
    else:
        base = dict(adaptive=True, alpha=1.0, mu=10.0, tau=2.0, balance="absolute")
    for key in ("alpha", "mu", "tau", "balance"):
        if overrides.get(key) is not None:
            base[key] = overrides[key]
    # the clip range follows the penalty's unit (1/g² for the unnormalised l2 form, 1/data for LAD)
    return _admm.AdmmOptions(rho=rho_u, adapt_every=overrides.get("adapt_every", 1),
                             freeze_after=overrides.get("freeze_after", 100), rho_min=min(1e-9, rho_u * 1e-9),
                             rho_max=max(1e9, rho_u * 1e9), **base)


def _with_motion_estimation(call: dict, autofocus: str, range_alignment: str, order: float | str,
                            t_start: float) -> ImagingResult:
    """``reconstruct`` with range alignment and/or autofocus: estimate, correct, image."""
    import dataclasses

    data = np.asarray(call["data"])
    if data.ndim != 2 or not np.iscomplexobj(data):
        raise ClisarTypeError(f"data: expected a complex (M frequencies, N pulses) array, got {data.dtype} {data.shape}")
    mask = call["mask"]
    obs = _autofocus.pulse_mask(mask, data.shape)  # checks the mask's shape up front
    from ..aperture import bool_mask

    seen = bool_mask(mask)  # the estimates see no sample the mask leaves out, whatever it holds
    data = np.where(seen if seen.ndim == 2 else seen[None, :], data, 0).astype(data.dtype)
    call = dict(call, autofocus="none", range_alignment="none", entropy_order=1.0)
    if autofocus == "joint":  # its phase fit is the range-Doppler model's: "auto" images there
        call["formation"] = "rd"
    a, shifts, phi, its = data, None, None, 0
    if call["engine"] == "numpy":
        align, pga, entropy = _autofocus.range_align_numpy, _autofocus.pga_numpy, _autofocus.entropy_autofocus_numpy
        on = {}
    else:
        align, pga, entropy = _autofocus.range_align_device, _autofocus.pga_device, _autofocus.entropy_autofocus_device
        prec = call["precision"] or ("double" if data.dtype == np.complex128 else "single")
        on = dict(device=call["device"], precision=prec, fft=call["fft"])
    if range_alignment != "none":
        a, shifts = align(a, mask, range_alignment, **on)
    me = autofocus in ("entropy", "joint")  # minimum entropy, or joint's start
    searched = ("polar" if _autofocus_on_polar(call) else "rd") if me else ""
    order = _autofocus.entropy_order_for(order, obs, searched)
    if autofocus == "pga":
        a_pga, phi, its = pga(a, mask, **on)
    elif searched == "polar":  # from PGA's estimate, and from zero where pulses are missing (as on rd)
        _, start, k0 = pga(a, mask, **on)
        start = _autofocus.pga_starts(start, obs)
        op = _autofocus_operator(call, data.shape, on.get("precision", "double"))
        a_me, phi, its, _ = _autofocus.entropy_autofocus_model(a, mask, op, start=start, order=order)
        its += k0
    elif me:  # from PGA's estimate on the same profiles
        a_me, phi, its, _ = entropy(a, mask, start="pga", order=order, **on)
    cost = time.perf_counter() - t_start
    if autofocus == "joint":
        def solve(corrected):
            return reconstruct(**dict(call, data=corrected))

        res, raw, rounds = _autofocus.joint(a, mask, solve, start=phi)
        phi = _autofocus.detrend_phase(np.unwrap(np.nan_to_num(raw)), _autofocus.pulse_mask(mask, data.shape))
        its = rounds
        cost = time.perf_counter() - t_start - res.runtime_s
    else:
        res = reconstruct(**dict(call, data=(a_me if autofocus == "entropy" else a_pga if autofocus == "pga" else a)))
    cell = None
    rax = res.range_axis_m if res.axis_unit == "m" else None
    if call.get("geometry") is not None:
        cell = float(call["geometry"].range_pixel_m)
    elif rax is not None and rax.size > 1:
        cell = float(rax[1] - rax[0])
    rng = None if shifts is None else (shifts * cell if cell is not None else shifts)
    elapsed = time.perf_counter() - t_start
    # the history of the (last) reconstruction, moved onto this call's clock: after the estimation
    history = dataclasses.replace(res.history, wall_s=res.history.wall_s + (elapsed - res.runtime_s))
    return dataclasses.replace(res, runtime_s=elapsed, history=history, range_alignment=range_alignment,
                               autofocus=autofocus, range_estimate_m=rng, phase_estimate_rad=phi,
                               autofocus_s=cost, autofocus_iterations=int(its),
                               entropy_order=(order if me else 1.0), autofocus_image=searched)


#: the NUFFT accuracy of the polar model the minimum-entropy search images with: the search needs the
#: image's intensities, not 1e-6 (at 1e-3 the Ku preset's estimate moved by 1e-4 rad, at 1.5× the speed)
_AUTOFOCUS_EPS = 1e-3


def _autofocus_on_polar(call: dict) -> bool:
    """Whether minimum-entropy autofocus runs on the polar-format image: where the image is formed
    on the polar or exact model (a formation that follows migration, which the range-Doppler
    image would blur and the search then partly "focus")."""
    formation = _resolve_formation(call["formation"], call["method"], call["loss"], call["geometry"],
                                   lam=call["lam"], lam_scale=call["lam_scale"], dft=call["dft"],
                                   engine=call["engine"], upsample=call["upsample"])
    return formation in ("polar", "backprojection")


def _autofocus_operator(call: dict, shape: tuple, precision: str):
    """The polar model of the search, on the samples of the mask and the image's grid (the
    geometry's under back-projection, whose grids need not be uniform): on the device in
    ``precision``, or its direct-sum twin for engine="numpy"."""
    grid = call["grid_m"] if call["formation"] == "polar" else None
    if call["engine"] == "numpy":
        return _polar.DirectPolarOperator(shape, call["mask"], call["geometry"], grid)
    return _polar.PolarOperator(shape, call["mask"], call["geometry"], grid, device=call["device"],
                                precision=precision, eps=_AUTOFOCUS_EPS, fft=call["fft"])


#: methods each model formation runs (the others need the range-Doppler model)
MODEL_METHODS = ("rd", "admm", "iadmm", "fista")


def _resolve_formation(formation, method, loss, geometry, *, lam, lam_scale, dft, engine, upsample) -> str:
    """``formation="auto"``: polar when the geometry predicts migration beyond one cell (the
    migration warning) and the polar model takes the method and its settings, else rd."""
    if formation != "auto":
        return formation
    mig = getattr(geometry, "migration", None)
    if mig is None or not mig.exceeds_one_cell or method not in MODEL_METHODS or upsample != 1:
        return "rd"
    if method != "rd" and (loss != "l2" or dft != "unitary" or engine != "opencl" or lam == "min_entropy"
                           or (lam != "auto" and lam_scale != "max")):
        return "rd"
    return "polar"


def _check_model_geometry(formation: str, geometry: Any) -> None:
    if formation in ("polar", "backprojection") and geometry is None:
        raise ClisarValueError(f"formation: {formation!r} needs geometry= (the CPIGeometry the data were simulated or "
                               f"measured with: its poses give each sample's position in k-space)")


def _model_formation(formation, data, mask, method, geometry, grid_m, engine, window, truth, precision, device,
                     upsample, fft, t_start, *, lam, lam_scale, loss, max_iter, tol, callback, dft,
                     overrides, penalty) -> ImagingResult:
    """``reconstruct(..., formation="polar" | "backprojection")``: checks, then the image
    (method rd: polar format or back-projection) or a sparse solve on that model
    (:mod:`.linear` with :class:`~.polar.PolarOperator` or :class:`~.exact.ExactOperator`)."""
    from . import backprojection as _bp
    from . import linear as _linear

    name = {"polar": "the polar model", "backprojection": "the exact geometry"}[formation]
    if method not in MODEL_METHODS:
        raise ClisarValueError(f"formation: {formation!r} images with method 'rd' or the sparse solvers admm, iadmm "
                               f"and fista (on {name}); method {method!r} uses the range-Doppler model, use "
                               f"formation='rd'")
    _check_model_geometry(formation, geometry)
    if upsample != 1:
        raise ClisarValueError(f"upsample: refines the range-Doppler grid; formation {formation!r} takes its grid from "
                               f"grid_m, got upsample={upsample!r}")
    a = np.asarray(data)
    if a.ndim != 2 or not np.iscomplexobj(a):
        raise ClisarTypeError(f"data: expected a complex (M frequencies, N pulses) array, got {a.dtype} {a.shape}")
    if precision is None:
        precision = "double" if a.dtype == np.complex128 else "single"
    elif precision not in ("single", "double"):
        raise ClisarValueError(f"precision: expected 'single', 'double' or None, got {precision!r}")
    if method != "rd":
        for key, value, allowed in (("engine", engine, "opencl"), ("loss", loss, "l2"), ("dft", dft, "unitary")):
            if value != allowed:
                raise ClisarValueError(f"{key}: {method} on {name} takes {key}={allowed!r}, got {value!r}")
        if lam == "min_entropy" or (lam != "auto" and lam_scale != "max"):
            raise ClisarValueError(f"lam: {method} on {name} takes 'auto' or a number relative to λ_max "
                                   f"(lam_scale='max'), got lam={lam!r}, lam_scale={lam_scale!r}")
    grid = (_polar.polar_grid if formation == "polar" else _bp.image_grid)(geometry, grid_m)
    t = None if truth is None else np.asarray(truth, np.complex128)
    if t is not None and t.shape != (grid[0].size, grid[1].size):
        raise ClisarValueError(f"truth: expected the image grid's shape {(grid[0].size, grid[1].size)}, got {t.shape}")
    dev_name = "numpy"
    if engine != "numpy":
        from ..device import get_device

        dev_name = get_device(device).info.describe()
    out_dtype = np.complex128 if precision == "double" else np.complex64
    common = dict(range_axis=grid[0], cross_range_axis=grid[1], axis_unit="m", engine=engine, device=dev_name,
                  doppler_axis_hz=(geometry.doppler_axis_hz if grid_m is None else None), formation=formation)
    if method == "rd":
        weights = None
        if window != "none":
            weights = np.outer(_rd.window(window, a.shape[0]), _rd.window(window, a.shape[1]))
        t_solve = time.perf_counter()
        if formation == "polar":
            img = (_polar.polar_numpy(a, mask, geometry, grid, weights=weights) if engine == "numpy" else
                   _polar.polar_device(a, mask, geometry, grid, device=device, precision=precision, weights=weights,
                                       fft=fft))
        else:
            img = (_bp.backproject_numpy(a, mask, geometry, grid, weights=weights) if engine == "numpy" else
                   _bp.backproject_device(a, mask, geometry, grid, device=device, precision=precision, weights=weights))
        return ImagingResult(
            image=img.astype(out_dtype), method="rd", fft="none", lam=0.0, lam_rel=0.0, iterations=0, converged=True,
            runtime_s=time.perf_counter() - t_start, setup_s=t_solve - t_start, objective=math.nan,
            nmse=(metrics.nmse(img, t) if t is not None else math.nan), history=_Recorder().history(),
            lam_rule="given", **common)
    if formation == "polar":
        op = _polar.PolarOperator(a.shape, mask, geometry, grid, device=device, precision=precision, fft=fft)
    else:
        from . import exact as _exact

        op = _exact.ExactOperator(a.shape, mask, geometry, grid, device=device, precision=precision)
    y = np.where(op.d, a.astype(np.complex128), 0)
    aty = op.adjoint(y)
    lam_abs, lmax, sigma = _linear.lam_for(aty, lam)
    setup = time.perf_counter() - t_start
    rec = _Recorder(callback, t0=t_start)
    solve = dict(max_iter=max_iter, tol=tol, truth=t, recorder=rec)
    y2 = float(np.sum(np.abs(y) ** 2))
    if method == "fista":
        out = _linear.fista(op, aty, y2, lam_abs, lmax, **solve)
        rule = ""
    else:
        opts = _linear.admm_options(method, lam_abs / lmax if lmax > 0 else 0.0, op.norm2(), overrides, penalty)
        out = _linear.admm(op, aty, y2, lam_abs, lmax, opts, **solve)
        rule = _rule_name(method, penalty)
    img = out["image"]
    return ImagingResult(
        image=img.astype(out_dtype), method=method, fft=getattr(op, "fft_provider", "none"), lam=float(out["lam"]),
        lam_rel=float(out["lam_rel"]), iterations=int(out["iterations"]), converged=bool(out["converged"]),
        runtime_s=time.perf_counter() - t_start, setup_s=setup, objective=float(out["objective"]),
        nmse=(metrics.nmse(img, t) if t is not None else math.nan), history=rec.history(),
        lam_rule=("auto" if lam == "auto" else "given"), noise_scale=sigma, penalty=rule, **common)


def _kernel_set(method, loss, huber_delta) -> tuple:
    """The device kernels one reconstruction launches (compiled and warmed in its setup)."""
    from .problem import KERNEL_SETS

    if method in ("admm", "iadmm"):
        names = KERNEL_SETS["robust" if loss != "l2" else "admm"]
    else:
        names = tuple(k for k in KERNEL_SETS[method] if loss == "huber" or k != "huber_gradient")
    if loss == "huber" and huber_delta is None:  # δ comes from a LAD pilot (the robust ADMM)
        names += tuple(k for k in KERNEL_SETS["robust"] if k not in names)
    return names


class _Job:
    """One problem on one engine: runs a method at a given λ (unitary form, caller units)."""

    def __init__(self, prob: Problem, method, engine, ops, loss, max_iter, tol, window, t0=None):
        self.prob, self.method, self.engine, self.ops, self.loss = prob, method, engine, ops, loss
        self.max_iter, self.tol, self.window = max_iter, tol, window
        self.t0 = t0  # the call's start: every history is on the clock of runtime_s
        self.lmax = None  # λ_max of the job's loss, once δ is known

    def solve(self, lam_abs, delta_u, opts, *, recorder=None, tol=None, method=None, loss=None, max_iter=None) -> dict:
        loss = loss or self.loss
        lmax = self.lmax if loss == self.loss and self.lmax is not None else None
        return _solve(self.prob, method or self.method, self.engine, self.ops, loss, lam_abs, delta_u,
                      max_iter or self.max_iter, self.tol if tol is None else tol, opts, self.window,
                      recorder or _Recorder(t0=self.t0), lmax)


def _solve(prob: Problem, method, engine, ops, loss, lam_abs, delta_u, max_iter, tol, opts, window, rec, lmax=None) -> dict:
    """Run one method at absolute λ (unitary form); the image is returned unshifted in caller units.
    ``lmax``: λ_max of the loss when already known."""
    shape = prob.image_shape
    if prob.scale == 0.0:
        return {"image": np.zeros(shape, np.complex128), "iterations": 0, "converged": True, "history": rec.history(),
                "support": np.zeros((0, 2), np.int64) if method == "omp" else None}
    if method in _LASSO:
        if lmax is None:
            lmax = prob.scale if loss == "l2" else _rules.lam_max(prob.y, prob.d, loss, delta_u)
        if lam_abs >= lmax:
            # λ ≥ λ_max: X = 0 satisfies the optimality condition exactly
            return {"image": np.zeros(shape, np.complex128), "iterations": 0, "converged": True, "history": rec.history()}
    if method == "rd":
        img = (_rd.solve_numpy(prob.y, prob.d, prob.data_shape, window) if engine == "numpy"
               else _rd.solve_device(ops, prob.y, prob.d, prob.data_shape, window))
        return {"image": img, "iterations": 0, "converged": True, "history": rec.history()}
    s = prob.scale
    truth_n = None if prob.truth is None else prob.truth / s
    y_dev = prob.y_rc if (ops is not None and ops.plan.ndim == 1) else prob.y  # data of the device form
    floor = 1e-3 * tol * prob.aty_norm
    if method in ("admm", "iadmm") and loss != "l2":
        if engine == "numpy":
            z, k, conv = _robust.solve_numpy(prob.y, prob.d, lam_abs, opts, delta=delta_u, max_iter=max_iter, tol=tol,
                                             truth=prob.truth, recorder=rec)
        else:
            lad = loss == "lad"
            zn, k, conv = _robust.solve_device(
                ops, prob.y / s, prob.d, lam_abs if lad else lam_abs / s, opts.scaled(s) if lad else opts,
                delta_n=None if lad else delta_u / s, max_iter=max_iter, tol=tol, floor_n=floor / s, truth_n=truth_n,
                recorder=rec, scale=s, loss_unit=(s if lad else s * s), penalty_unit=(1.0 / s if lad else 1.0))
            z = zn.astype(np.complex128) * s
        return {"image": z, "iterations": k, "converged": conv, "history": rec.history()}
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
                                            recorder=rec, delta=delta_u)
        else:
            xn, k, conv = _fista.solve_device(ops, y_dev / s, prob.d, lam_abs / s, max_iter=max_iter, tol=tol,
                                              floor_n=floor / s, truth_n=truth_n, recorder=rec, scale=s,
                                              delta_n=None if delta_u is None else delta_u / s)
            x = xn.astype(np.complex128) * s
        return {"image": x, "iterations": k, "converged": conv, "history": rec.history()}
    # omp: λ is the noise threshold on max|A^H r|
    if engine == "numpy":
        x, k, conv, sup = _omp.solve_numpy(prob.y, prob.d, max_atoms=max_iter, tol=tol, recorder=rec, threshold=lam_abs)
    else:
        xn, k, conv, sup = _omp.solve_device(ops, y_dev / s, prob.d, max_atoms=max_iter, tol=tol, recorder=rec, scale=s,
                                             threshold_n=lam_abs / s)
        x = xn * s
    # support as (row, col) on the returned fftshifted grid
    rr, cc = shape
    pr, pc = np.divmod(sup, cc)
    support = np.stack([(pr + rr // 2) % rr, (pc + cc // 2) % cc], axis=1) if sup.size else np.zeros((0, 2), np.int64)
    return {"image": x, "iterations": k, "converged": conv, "history": rec.history(), "support": support}
