"""Sparse-aperture ISAR imaging: one entry point, :func:`reconstruct`, for every method.

Methods are registered objects (:mod:`.methods`; the built-ins in :mod:`.builtin`, one solver
module each; plug-ins through :func:`register_method` and the entry-point group
``clisar.methods``): ``"rd"`` range-Doppler (:mod:`.rd`), ``"omp"`` 2-D OMP (:mod:`.omp`),
``"admm"`` fixed-penalty and ``"iadmm"`` adaptive-penalty ADMM (:mod:`.admm`, robust losses in
:mod:`.robust`), ``"fista"`` (:mod:`.fista`) and ``"sbl"`` sparse Bayesian learning
(:mod:`.sbl`). The forward model, grid and orientation are shared (:mod:`.problem`).

Data terms (``loss``): ``"l2"`` (the lasso), ``"lad"`` (least absolute deviations) and ``"huber"``
for impulsive noise. λ rules and default penalties: :mod:`.rules`.

Engines: ``"opencl"`` (FFTs through the provider of :mod:`clisar.fft`, elementwise work in the
fused kernels of ``kernels/imaging.cl``, only residual scalars read back per iteration) and
``"numpy"`` (the independent references, complex128, for tests and comparisons).

One call: :func:`reconstruct` is an :class:`ImagingPlan` (:mod:`.plan`, cached per thread)
solving one problem. The arguments are checked and the formation resolved once when the plan is
made (:mod:`.calls`); motion estimation, when asked for, runs once before the solver
(:mod:`.estimation`); the method then solves the prepared problem (on the range-Doppler model,
or on the polar and exact models). A plan also solves a batch (B, M, N) with per-problem λ and
stopping, batched on the device (:mod:`.batch`) and in NumPy (:mod:`.batch_numpy`).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ClisarValueError
from . import builtin as _builtin  # noqa: F401 (registers the built-in methods)
from .calls import (AUTOFOCUS,  # noqa: F401 (HUBER_DELTA_FACTOR: public)
                     DEFAULT_LAM_SWEEP, DFTS, ENGINES, FORMATIONS, HUBER_DELTA_FACTOR, LAM_RULES, LAM_SCALES,
                    LOSSES, METHODS, PENALTIES, RANGE_ALIGNMENTS, WINDOWS, EstimationSettings, History, ImagingResult,
                    Method, MethodProblem, MotionEstimate, PenaltySettings, Problem, Recorder, objective, prepare,
                    register_method, resolve_formation)
from .plan import ImagingPlan, ImagingResults, cached_plan

if TYPE_CHECKING:
    from collections.abc import Callable

    import numpy.typing as npt

    from ..geometry import CPIGeometry


__all__ = ["reconstruct", "ImagingPlan", "ImagingResults", "ImagingResult", "History", "METHODS", "FORMATIONS", "AUTOFOCUS", "RANGE_ALIGNMENTS",
           "ENGINES", "WINDOWS", "LOSSES", "PENALTIES", "LAM_RULES", "LAM_SCALES", "DFTS", "DEFAULT_LAM_SWEEP",
           "register_method", "Method", "MethodProblem", "MotionEstimate", "PenaltySettings", "EstimationSettings",
           "resolve_formation"]


def reconstruct(data: npt.ArrayLike, mask: npt.ArrayLike, *, method: str = "iadmm", loss: str = "l2",
                lam: float | str = "auto", max_iter: int | None = None, tol: float | None = None,
                truth: npt.ArrayLike | None = None, device: Any = None, fft: str = "auto",
                callback: Callable[[dict], bool | None] | None = None, engine: str | None = None, upsample: int = 1,
                window: str = "none", lam_scale: str = "max", lam_sweep: npt.ArrayLike | None = None,
                penalty: str | None = None, rho: float | None = None, alpha: float | None = None,
                mu: float | None = None, tau: float | None = None, adapt_every: int = 1, freeze_after: int = 100,
                balance: str | None = None, huber_delta: float | None = None, dft: str = "unitary",
                precision: str | None = None, range_axis_m: npt.ArrayLike | None = None,
                cross_range_axis_m: npt.ArrayLike | None = None, geometry: CPIGeometry | None = None,
                separable: bool | None = None, formation: str = "rd",
                grid_m: tuple | None = None, autofocus: str = "none", range_alignment: str = "none",
                entropy_order: float | str = "auto", penalty_settings: PenaltySettings | None = None,
                estimation: EstimationSettings | None = None, options: dict | None = None,
                backprojection: str = "auto", backprojection_oversample: float = 8,
                backprojection_kernel: str = "cubic") -> ImagingResult:
    """Image a sparse aperture.

    Parameters
    ----------
    data : (M, N) complex
        Echo samples, M frequencies × N pulses (as :func:`clisar.phase_sum` returns them);
        complex64 runs in single precision, complex128 in double (needs cl_khr_fp64).
    mask : (M, N) or (N,) bool
        True where a sample (or a whole pulse) was observed; unobserved data are ignored.
    method : str
        A registered method (:mod:`clisar.imaging.methods`): "rd" range-Doppler, "omp", "admm",
        "iadmm", "fista", "sbl" (sparse Bayesian learning), or a plug-in's name.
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
    engine : None | "opencl" | "numpy"
        None (default): "opencl" where the method runs on the device, else its own engine (a
        NumPy-only plug-in runs in NumPy).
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
    penalty_settings : PenaltySettings or None
        The ADMM family's penalty options as one object (instead of penalty, rho, ... below).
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
    estimation : EstimationSettings or None
        The motion-estimation settings as one object (instead of autofocus, range_alignment and
        entropy_order); the stage runs once, before the solver (:mod:`clisar.imaging.estimation`).
    autofocus : "none" | "pga" | "entropy" | "joint"
        Estimate and remove a residual per-pulse phase before imaging
        (:mod:`clisar.imaging.autofocus`): phase gradient autofocus, minimum-entropy autofocus
        (started from PGA), or, for admm, iadmm and fista on the range-Doppler model, sparse
        imaging alternating with a closed-form per-pulse phase update (started from the
        minimum-entropy estimate). Missing pulses are not estimated. The estimate is
        ``motion.phase_estimate_rad``.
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
        of minimum entropy of the average profile); the estimate is ``motion.range_estimate_m``.
    options : dict or None
        A plug-in method's declared extra options (:attr:`MethodProblem.options`).
    grid_m : (range_axis_m, cross_range_axis_m) or None
        The polar or back-projection image grid (uniform for polar) in metres in the image plane of the geometry's reference
        time (ascending axes, any spacing); None: the geometry's range-Doppler grid.
    backprojection : "auto" | "exact" | "interpolated" | "factorized"
        The form of back-projection of ``formation="backprojection"`` (the image of method rd, and
        the adjoint of the sparse solvers on the exact model; :mod:`clisar.imaging.bpforms`):
        the direct sum over frequencies, the range-compressed form (one FFT per pulse and an
        interpolated profile per pixel, :mod:`clisar.imaging.fastbp`), or sub-apertures merged in
        log₂ stages (:mod:`clisar.imaging.ffbp`, ≤ −30 dB from exact: for method rd only, the
        sparse solvers refuse it as their adjoint). "auto": interpolated where its stated error
        is below 1e-3 and the frequencies are uniform, else exact.
    backprojection_oversample, backprojection_kernel : float in [2, 64], "cubic" | "sinc"
        The fast forms' range-profile oversampling (default 8; whole for the factorized form) and
        interpolation kernel (4-tap Lagrange cubic, or an 8-tap windowed sinc; the factorized form
        takes cubic).

    Returns
    -------
    :class:`ImagingResult` with the (R, C) image (rows = range, columns = cross-range,
    fftshifted), its axes, iterations, converged flag, timings, the λ and rules used and the
    per-iteration history, and the motion estimate (``motion``, None without estimation). All-zero
    data give the zero image (iterations 0, converged).
    """
    t_start = time.perf_counter()
    if np.ndim(data) == 3:
        raise ClisarValueError(f"data: reconstruct images one (M frequencies, N pulses) array, got shape "
                               f"{np.shape(data)}; solve a batch with clisar.ImagingPlan(shape, ...).solve(data, mask)")
    plan = cached_plan(dict(
        method=method, loss=loss, lam=lam, max_iter=max_iter, tol=tol, device=device, fft=fft, engine=engine,
        upsample=upsample, window=window, lam_scale=lam_scale, lam_sweep=lam_sweep, penalty=penalty, rho=rho,
        alpha=alpha, mu=mu, tau=tau, adapt_every=adapt_every, freeze_after=freeze_after, balance=balance,
        huber_delta=huber_delta, dft=dft, precision=precision, range_axis_m=range_axis_m,
        cross_range_axis_m=cross_range_axis_m, geometry=geometry, separable=separable, formation=formation,
        grid_m=grid_m, autofocus=autofocus, range_alignment=range_alignment, entropy_order=entropy_order,
        penalty_settings=penalty_settings, estimation=estimation, options=options, backprojection=backprojection,
        backprojection_oversample=backprojection_oversample, backprojection_kernel=backprojection_kernel))
    return plan._solve(data, mask, truth, callback, t_start)
