"""The checked :func:`clisar.reconstruct` call and the stages of one reconstruction.

:func:`_checked` validates every keyword once (each error names its argument) into a
:class:`_Call`; :func:`form_rd` images on the range-Doppler model in three steps that an
imaging plan (:mod:`.plan`) also runs apart for a batch — :func:`rd_stage` (prepare the
problem, its workspace, Huber's δ and λ), the solve, and :func:`rd_result` (the
:class:`ImagingResult` in the caller's units); :func:`_form_model` images on the polar and exact
models and :func:`estimated` runs motion estimation before either.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import numpy as np

from .. import _checks, metrics
from ..errors import ClisarTypeError, ClisarValueError
from . import builtin as _builtin  # noqa: F401 (registers the built-in methods)
from . import methods as _methods
from . import rd as _rd
from . import rules as _rules
from .bpforms import Backprojection
from .estimation import MotionEstimate, estimate_motion  # noqa: F401 (re-exported)
from .fastbp import AUTO_MAX_ERROR
from .methods import Method, MethodProblem, register_method  # noqa: F401 (re-exported)
from .problem import DFTS, History, ImagingResult, Problem, Recorder, objective, prepare  # noqa: F401 (re-exported)
from .settings import AUTOFOCUS, RANGE_ALIGNMENTS, EstimationSettings, PenaltySettings  # noqa: F401 (re-exported)

#: the built-in methods (plug-ins: :func:`clisar.imaging.methods.method_names`)
METHODS = _methods.method_names(plugins=False)
FORMATIONS = ("rd", "polar", "backprojection", "auto")
ENGINES = ("opencl", "numpy")
WINDOWS = _rd.WINDOWS
LOSSES = _methods.ALL_LOSSES
PENALTIES = ("fixed", "adaptive", "residual_balancing")
LAM_RULES = ("auto", "min_entropy")
LAM_SCALES = ("max", "noise", "absolute")
#: λ / λ_max values tried by ``lam="min_entropy"``.
DEFAULT_LAM_SWEEP = tuple(float(v) for v in np.geomspace(0.01, 0.3, 7))
#: the LAD pilot that sets Huber's δ needs only its residuals' median, not a tight minimiser
_PILOT_TOL = 1e-3
#: Huber's δ in units of the robust residual scale σ̂ (95 % efficiency for Gaussian residuals)
HUBER_DELTA_FACTOR = 1.5
#: the method whose LAD solve is the Huber loss's pilot
_PILOT_METHOD = "iadmm"


def _names(methods) -> str:
    """'a, b and c'."""
    names = [m.name for m in methods]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _with(predicate) -> list:
    return [m for m in _methods.registered().values() if predicate(m)]


@dataclasses.dataclass(frozen=True)
class _Call:
    """A checked :func:`reconstruct` call: every argument validated, defaults resolved and the
    formation resolved once."""

    spec: Method
    loss: str
    lam: float | str
    lam_scale: str
    sweep: np.ndarray | None
    max_iter: int
    tol: float
    engine: str
    fft: str
    window: str
    dft: str
    precision: str | None
    upsample: int
    separable: bool | None
    formation: str
    geometry: Any
    grid_m: tuple | None
    truth: Any
    device: Any
    callback: Any
    huber_delta: float | None
    penalty: PenaltySettings
    rule: str
    estimation: EstimationSettings
    range_axis_m: Any
    cross_range_axis_m: Any
    doppler_axis_hz: Any
    options: dict
    backprojection: Backprojection

    @property
    def method(self) -> str:
        return self.spec.name




def checked_call(*, method: str = "iadmm", loss: str = "l2", lam="auto", max_iter=None, tol=None, truth=None,
                  device=None, fft="auto", callback=None, engine=None, upsample=1, window="none", lam_scale="max",
                  lam_sweep=None, penalty=None, rho=None, alpha=None, mu=None, tau=None, adapt_every=1,
                  freeze_after=100, balance=None, huber_delta=None, dft="unitary", precision=None, range_axis_m=None,
                  cross_range_axis_m=None, geometry=None, separable=None, formation="rd", grid_m=None,
                  autofocus="none", range_alignment="none", entropy_order="auto", penalty_settings=None,
                  estimation=None, options=None, backprojection="auto", backprojection_oversample=8,
                  backprojection_kernel="cubic") -> _Call:
    """The checked :class:`_Call` of :func:`reconstruct`'s keywords (an imaging plan's setup)."""
    est = _grouped("estimation", estimation, EstimationSettings,
                   dict(autofocus=autofocus, range_alignment=range_alignment, entropy_order=entropy_order))
    pen = _grouped("penalty_settings", penalty_settings, PenaltySettings,
                   dict(penalty=penalty, rho=rho, alpha=alpha, mu=mu, tau=tau, adapt_every=adapt_every,
                        freeze_after=freeze_after, balance=balance))
    return _checked(method=method, loss=loss, lam=lam, max_iter=max_iter, tol=tol, truth=truth, device=device, fft=fft,
                    callback=callback, engine=engine, upsample=upsample, window=window, lam_scale=lam_scale,
                    lam_sweep=lam_sweep, huber_delta=huber_delta, dft=dft, precision=precision,
                    range_axis_m=range_axis_m, cross_range_axis_m=cross_range_axis_m, geometry=geometry,
                    separable=separable, formation=formation, grid_m=grid_m, penalty=pen, estimation=est,
                    options=options, backprojection=backprojection, backprojection_oversample=backprojection_oversample,
                    backprojection_kernel=backprojection_kernel)


def _grouped(name: str, given, cls, flat: dict):
    """The grouped options ``given``, or the flat keywords' values as ``cls``; both at once is an error."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    changed = [k for k, v in flat.items() if v is not defaults[k] and v != defaults[k]]
    if given is None:
        return cls(**flat)
    if not isinstance(given, cls):
        raise ClisarTypeError(f"{name}: expected a {cls.__name__} or None, got {type(given).__name__}")
    if changed:
        raise ClisarValueError(f"{name}: given together with {changed[0]}={flat[changed[0]]!r}; pass the setting in "
                               f"{name} or as a keyword, not both")
    return given


def _checked(*, method, loss, lam, max_iter, tol, truth, device, fft, callback, engine, upsample, window, lam_scale,
             lam_sweep, huber_delta, dft, precision, range_axis_m, cross_range_axis_m, geometry, separable, formation,
             grid_m, penalty: PenaltySettings, estimation: EstimationSettings, options, backprojection="auto",
             backprojection_oversample=8, backprojection_kernel="cubic") -> _Call:
    """Every argument of :func:`reconstruct` checked (each error names its argument), before any work."""
    spec = _methods.get_method(method)
    if estimation.autofocus == "joint" and not spec.joint:
        raise ClisarValueError(f"autofocus: 'joint' estimates the phase with a sparse solver "
                               f"({', '.join(m.name for m in _with(lambda m: m.joint))}); method {spec.name!r} takes "
                               f"'pga' or 'entropy'")
    if estimation.autofocus == "joint" and formation not in ("rd", "auto"):
        raise ClisarValueError(f"autofocus: 'joint' runs on the range-Doppler model (formation='rd'), got "
                               f"formation={formation!r}; use 'pga' or 'entropy' with it")
    if estimation.active:
        _check_model_geometry(formation, geometry)  # before the estimation's work
    if engine is None:  # the device where the method runs there, else its own engine
        engine = "opencl" if "opencl" in spec.engines else spec.engines[0]
    engine = _checks.choice("engine", engine, ENGINES)
    lam_scale = _checks.choice("lam_scale", lam_scale, LAM_SCALES)
    window = _checks.choice("window", window, WINDOWS)
    loss = _checks.choice("loss", loss, LOSSES)
    dft = _checks.choice("dft", dft, DFTS)
    from ..fft import FFT_PROVIDERS

    fft = _checks.choice("fft", fft, FFT_PROVIDERS)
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
    if lam == "min_entropy" and spec.lam != "none" and not spec.lam_sweep:
        noise = " (its noise threshold)" if spec.lam == "threshold" else ""
        raise ClisarValueError(f"lam: 'min_entropy' sweeps λ for {_names(_with(lambda m: m.lam_sweep))}; {spec.name} "
                               f"takes 'auto'{noise} or a number")
    _check_loss(spec, loss)
    huber_delta = _checks.finite("huber_delta", huber_delta, positive=True, allow_none=True)
    if huber_delta is not None and loss != "huber":
        raise ClisarValueError(f"huber_delta: applies to loss='huber', got loss={loss!r}")
    if penalty.penalty is not None and penalty.penalty not in spec.penalties:
        allowed = spec.penalties
        raise ClisarValueError(f"penalty: expected {' or '.join(repr(a) for a in allowed) or 'None'} for method "
                               f"{spec.name!r} (admm keeps δ fixed; iadmm adapts it), got {penalty.penalty!r}")
    if loss != "l2" and separable:
        raise ClisarValueError(f"separable: True needs the l2 loss (the {loss!r} loss is not invariant under the range "
                               "transform); pass None or False")
    max_iter = spec.max_iter if max_iter is None else _checks.positive_int("max_iter", max_iter)
    tol = spec.tol if tol is None else tol
    if isinstance(tol, bool) or not isinstance(tol, (int, float, np.integer, np.floating)) or not math.isfinite(tol) or tol < 0:
        raise ClisarValueError(f"tol: expected a finite number >= 0, got {tol!r}")
    rule = (penalty.penalty or spec.penalties[0]) if spec.penalties else ""
    if loss == "lad" and penalty.balance == "absolute" and rule in ("adaptive", "residual_balancing"):
        raise ClisarValueError("balance: 'absolute' compares the primal residual (data units) with the dual one "
                               "(no units, since ρ carries 1/data) for the lad loss; use 'relative' or None")
    options = _check_options(spec, options)
    if not spec.builtin and dft != "unitary":
        raise ClisarValueError(f"dft: method {spec.name!r}{spec._from()} is stated with the unitary DFT, got {dft!r}")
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
    formation = _checks.choice("formation", formation, FORMATIONS)
    if estimation.autofocus == "joint":
        formation = "rd"  # its phase fit is the range-Doppler model's: "auto" images there
    formation = resolve_formation(formation, spec, loss, geometry, lam=lam, lam_scale=lam_scale, dft=dft,
                                  engine=engine, upsample=upsample)
    if formation == "rd":
        if grid_m is not None:
            raise ClisarValueError("grid_m: sets the grid of formation='polar' or 'backprojection'; the range-Doppler grid "
                                   "is the data's own (use upsample= to refine it)")
        spec.check(loss=loss, formation=formation, engine=engine)
    else:
        _check_model(spec, formation, geometry, upsample, engine, loss, dft, lam, lam_scale)
    if precision is not None and precision not in ("single", "double"):
        raise ClisarValueError(f"precision: expected 'single', 'double' or None (from the data's dtype), got {precision!r}")
    bp = Backprojection(backprojection, backprojection_oversample, backprojection_kernel)
    if formation == "backprojection":
        bp.resolve(geometry)  # a fast form on non-uniform frequencies: refused now
        if spec.lam != "none" and not bp.fast_enough(geometry):
            raise ClisarValueError(f"backprojection: the sparse solvers on the exact model take a form within "
                                   f"{AUTO_MAX_ERROR:g} of exact as their adjoint ('auto', 'exact' or "
                                   f"'interpolated'); {backprojection!r} is stated to {bp.error(geometry):.2g}, which "
                                   f"would bias every iteration, got method={spec.name!r}")
    elif bp != Backprojection():
        raise ClisarValueError(f"backprojection: sets the form of formation='backprojection', got "
                               f"formation={formation!r}")
    return _Call(spec=spec, loss=loss, lam=lam, lam_scale=lam_scale, sweep=sweep, max_iter=max_iter, tol=float(tol),
                 engine=engine, fft=fft, window=window, dft=dft, precision=precision, upsample=upsample,
                 separable=separable, formation=formation, geometry=geometry, grid_m=grid_m, truth=truth,
                 device=device, callback=callback, huber_delta=huber_delta, penalty=penalty, rule=rule,
                 estimation=estimation, range_axis_m=range_axis_m, cross_range_axis_m=cross_range_axis_m,
                 doppler_axis_hz=doppler, options=options, backprojection=bp)


def _check_loss(spec: Method, loss: str) -> None:
    if loss in spec.losses:
        return
    if spec.losses == ("l2",):
        robust = _with(lambda m: loss in m.losses)
        raise ClisarValueError(f"loss: {loss!r} is a data term of {_names(robust)}; method {spec.name!r} takes only 'l2'")
    if loss == "lad" and "huber" in spec.losses:
        raise ClisarValueError(f"loss: 'lad' is not smooth, so {spec.label} does not apply; use method='admm' or "
                               f"'iadmm' (or loss='huber' with {spec.name})")
    spec.check(loss=loss, formation=spec.formations[0], engine=spec.engines[0])


def _check_options(spec: Method, options) -> dict:
    if options is None:
        return {}
    if not isinstance(options, dict):
        raise ClisarTypeError(f"options: expected a dict of {spec.name}'s options or None, got {type(options).__name__}")
    bad = [k for k in options if k not in spec.options or k in _BUILTIN_KEYWORDS]
    if bad:
        takes = ", ".join(o for o in spec.options if o not in _BUILTIN_KEYWORDS) or "none"
        raise ClisarValueError(f"options: method {spec.name!r} takes the options {takes}, got {bad[0]!r}")
    return dict(options)


#: options of the built-in methods that are reconstruct's own keywords
_BUILTIN_KEYWORDS = ("window", "rho", "alpha", "balance", "penalty", "mu", "tau", "adapt_every", "freeze_after")


def resolve_formation(formation: str, spec: Method | str, loss: str, geometry: Any, *, lam, lam_scale, dft, engine,
                      upsample) -> str:
    """``formation="auto"``: polar when the geometry predicts migration beyond one cell (the
    migration warning) and the polar model takes the method and its settings, else rd; any
    other formation is returned as given."""
    if formation != "auto":
        return formation
    if isinstance(spec, str):
        spec = _methods.get_method(spec)
    mig = getattr(geometry, "migration", None)
    if mig is None or not mig.exceeds_one_cell or "polar" not in spec.formations or upsample != 1:
        return "rd"
    if spec.lam != "none" and spec.builtin and (
            loss != "l2" or dft != "unitary" or engine != "opencl" or lam == "min_entropy"
            or (lam != "auto" and lam_scale != "max")):
        return "rd"
    if loss not in spec.losses or (not spec.builtin and dft != "unitary"):
        return "rd"
    return "polar"


def _check_model_geometry(formation: str, geometry: Any) -> None:
    if formation in ("polar", "backprojection") and geometry is None:
        raise ClisarValueError(f"formation: {formation!r} needs geometry= (the CPIGeometry the data were simulated or "
                               f"measured with: its poses give each sample's position in k-space)")


_MODEL_NAMES = {"polar": "the polar model", "backprojection": "the exact geometry"}


def _check_model(spec: Method, formation, geometry, upsample, engine, loss, dft, lam, lam_scale) -> None:
    """formation "polar" | "backprojection": the methods and settings those models take."""
    name = _MODEL_NAMES[formation]
    if formation not in spec.formations:
        takes = _with(lambda m: formation in m.formations and m.lam != "none")
        raise ClisarValueError(f"formation: {formation!r} images with method 'rd' or the sparse solvers {_names(takes)} "
                               f"(on {name}); method {spec.name!r} uses the range-Doppler model, use formation='rd'")
    _check_model_geometry(formation, geometry)
    if upsample != 1:
        raise ClisarValueError(f"upsample: refines the range-Doppler grid; formation {formation!r} takes its grid from "
                               f"grid_m, got upsample={upsample!r}")
    if spec.lam == "none":
        return
    checks = (("loss", loss, "l2"), ("dft", dft, "unitary")) if not spec.builtin else \
        (("engine", engine, "opencl"), ("loss", loss, "l2"), ("dft", dft, "unitary"))
    for key, value, allowed in checks:
        if value != allowed:
            raise ClisarValueError(f"{key}: {spec.name} on {name} takes {key}={allowed!r}, got {value!r}")
    if lam == "min_entropy" or (lam != "auto" and lam_scale != "max"):
        raise ClisarValueError(f"lam: {spec.name} on {name} takes 'auto' or a number relative to λ_max "
                               f"(lam_scale='max'), got lam={lam!r}, lam_scale={lam_scale!r}")


def form_image(call: _Call, data, mask, t_start: float) -> ImagingResult:
    if call.formation == "rd":
        return form_rd(call, data, mask, t_start)
    return _form_model(call, data, mask, t_start)


def estimated(call: _Call, data, mask, t_start: float) -> ImagingResult:
    """Estimate the motion (once), then image the corrected data."""
    def solve(corrected):
        return form_image(call, corrected, mask, time.perf_counter())

    stage = estimate_motion(data, mask, call.estimation, formation=call.formation, engine=call.engine,
                            device=call.device, precision=call.precision, fft=call.fft, geometry=call.geometry,
                            grid_m=call.grid_m, solve=solve)
    res = stage.result if stage.result is not None else solve(stage.data)
    est = stage.estimate
    if est.range_estimate_m is not None:  # bins → metres, where the image's axes are metric
        cell = None
        rax = res.range_axis_m if res.axis_unit == "m" else None
        if call.geometry is not None:
            cell = float(call.geometry.range_pixel_m)
        elif rax is not None and rax.size > 1:
            cell = float(rax[1] - rax[0])
        if cell is not None:
            est = dataclasses.replace(est, range_estimate_m=est.range_estimate_m * cell)
    elapsed = time.perf_counter() - t_start
    # the history of the (last) reconstruction, moved onto this call's clock: after the estimation
    history = dataclasses.replace(res.history, wall_s=res.history.wall_s + (elapsed - res.runtime_s))
    return dataclasses.replace(res, runtime_s=elapsed, history=history, motion=est)


def _device_name(engine, device) -> str:
    if engine == "numpy":
        return "numpy"
    from ..device import get_device

    return get_device(device).info.describe()


def _form_model(call: _Call, data, mask, t_start: float) -> ImagingResult:
    """``formation="polar" | "backprojection"``: the image (method rd: polar format or
    back-projection) or a sparse solve on that model (:class:`~.polar.PolarOperator` or
    :class:`~.exact.ExactOperator`)."""
    from . import backprojection as _bp
    from . import linear as _linear
    from . import polar as _polar

    spec, formation, geometry = call.spec, call.formation, call.geometry
    a = np.asarray(data)
    if a.ndim != 2 or not np.iscomplexobj(a):
        raise ClisarTypeError(f"data: expected a complex (M frequencies, N pulses) array, got {a.dtype} {a.shape}")
    precision = call.precision or ("double" if a.dtype == np.complex128 else "single")
    grid = (_polar.polar_grid if formation == "polar" else _bp.image_grid)(geometry, call.grid_m)
    t = None if call.truth is None else np.asarray(call.truth, np.complex128)
    if t is not None and t.shape != (grid[0].size, grid[1].size):
        raise ClisarValueError(f"truth: expected the image grid's shape {(grid[0].size, grid[1].size)}, got {t.shape}")
    dev_name = _device_name(call.engine, call.device)
    out_dtype = np.complex128 if precision == "double" else np.complex64
    common = dict(range_axis=grid[0], cross_range_axis=grid[1], axis_unit="m", engine=call.engine, device=dev_name,
                  doppler_axis_hz=(geometry.doppler_axis_hz if call.grid_m is None else None), formation=formation,
                  backprojection=(call.backprojection.resolve(geometry) if formation == "backprojection" else ""))
    shape = (grid[0].size, grid[1].size)
    if spec.lam == "none":  # the matched-filter image of the model
        weights = None
        if call.window != "none":
            weights = np.outer(_rd.window(call.window, a.shape[0]), _rd.window(call.window, a.shape[1]))
        t_solve = time.perf_counter()
        problem = MethodProblem(method=spec, shape=shape, data=a, mask=mask, engine=call.engine, formation=formation,
                                max_iter=call.max_iter, tol=call.tol, truth=t, options=call.options,
                                recorder=Recorder(call.callback, t0=t_start), window=call.window,
                                context=dict(data=a, mask=mask, geometry=geometry, grid=grid, weights=weights,
                                             backprojection=call.backprojection,
                                             device=call.device, precision=precision, fft=call.fft))
        out = _methods.run_solve(spec, problem)
        img = out["image"]
        return ImagingResult(
            image=img.astype(out_dtype), method=spec.name, fft="none", lam=0.0, lam_rel=0.0,
            iterations=int(out["iterations"]), converged=bool(out["converged"]),
            runtime_s=time.perf_counter() - t_start, setup_s=t_solve - t_start, objective=math.nan,
            nmse=(metrics.nmse(img, t) if t is not None else math.nan), history=problem.recorder.history(),
            lam_rule="given", **common)
    if formation == "polar":
        op = _polar.PolarOperator(a.shape, mask, geometry, grid, device=call.device, precision=precision, fft=call.fft)
    else:
        from . import exact as _exact

        op = _exact.ExactOperator(a.shape, mask, geometry, grid, device=call.device, precision=precision,
                                  form=call.backprojection, fft=call.fft)
    y = np.where(op.d, a.astype(np.complex128), 0)
    aty = op.adjoint(y)
    lam_abs, lmax, sigma = _linear.lam_for(aty, call.lam)
    setup = time.perf_counter() - t_start
    rec = Recorder(call.callback, t0=t_start)
    overrides = {k: v for k, v in call.penalty.overrides().items()
                 if k not in ("adapt_every", "freeze_after") or k in spec.options} if spec.penalties else {}
    problem = MethodProblem(method=spec, shape=shape, data=y, mask=op.d, engine=call.engine, loss=call.loss,
                            formation=formation, lam=lam_abs, lam_max=lmax, noise_scale=sigma, max_iter=call.max_iter,
                            tol=call.tol, truth=t, options=call.options, recorder=rec, lipschitz=op.norm2(),
                            forward=op.forward, adjoint=op.adjoint, operator=op,
                            context=dict(aty=aty, y2=float(np.sum(np.abs(y) ** 2)), rule=call.rule,
                                         overrides=overrides))
    out = _methods.run_solve(spec, problem)
    img = out["image"]
    obj = out.get("objective")
    if obj is None:
        obj = problem.objective(img)
    return ImagingResult(
        image=img.astype(out_dtype), method=spec.name, fft=getattr(op, "fft_provider", "none"), lam=float(lam_abs),
        lam_rel=float(lam_abs / lmax) if lmax > 0 else 0.0, iterations=int(out["iterations"]),
        converged=bool(out["converged"]), runtime_s=time.perf_counter() - t_start, setup_s=setup,
        objective=float(obj), nmse=(metrics.nmse(img, t) if t is not None else math.nan), history=rec.history(),
        lam_rule=("auto" if call.lam == "auto" else "given"), noise_scale=sigma, penalty=call.rule, **common)


def _kernel_set(spec: Method, loss: str, huber_delta) -> tuple:
    """The device kernels one reconstruction launches (compiled and warmed in its setup)."""
    names = spec.kernel_set(loss)
    if loss == "huber" and huber_delta is None:  # δ comes from a LAD pilot (the robust ADMM)
        names += tuple(k for k in _methods.get_method(_PILOT_METHOD).kernel_set("lad") if k not in names)
    return names


@dataclasses.dataclass
class RdStage:
    """One range-Doppler problem prepared up to its final solve: the problem, its workspace, δ,
    λ and the penalty options of that solve (:func:`rd_stage`)."""

    job: Any
    prob: Problem
    ops: Any
    setup_s: float
    lam_u: float
    lam_rule: str
    lam_unit: float
    units: dict
    delta_u: float | None
    sigma: float
    lmax: float
    pilot_its: int
    opts: Any
    tries: list | None
    out: dict | None  # the final solve when the λ sweep already made it


def form_rd(call: _Call, data, mask, t_start: float, workspace=None) -> ImagingResult:
    """The range-Doppler model: prepare, λ from its rule, solve, the result in caller units."""
    st = rd_stage(call, data, mask, t_start, workspace)
    out = st.out
    if out is None:
        out = st.job.solve(st.lam_u, st.delta_u, st.opts, recorder=Recorder(call.callback, st.units, t0=t_start))
    return rd_result(call, st, out, t_start)


def rd_stage(call: _Call, data, mask, t_start: float, workspace=None) -> RdStage:
    """Prepare the problem, its device workspace (from ``workspace(shape, dtype, ndim, kernels)``
    when given, e.g. a plan's cache), Huber's δ and λ by the call's rules."""
    spec, loss, lam = call.spec, call.loss, call.lam
    prob = prepare(data, mask, upsample=call.upsample, truth=call.truth, precision=call.precision,
                   range_axis_m=call.range_axis_m, cross_range_axis_m=call.cross_range_axis_m,
                   separable=(False if loss != "l2" or not spec.separable else call.separable), dft=call.dft,
                   doppler_axis_hz=call.doppler_axis_hz)
    if "window" in spec.options and prob.scale > 0:
        w = _rd.weights(prob.d, prob.data_shape, call.window)
        if not w.sum() > 0:
            raise ClisarValueError(f"window: {call.window!r} gives zero weight to every observed sample (they sit on the "
                                   f"window's edges); use window='none'")
    ops = None
    if call.engine == "opencl":
        from .problem import DeviceOps

        # the iterative methods use the separable form when it applies
        ndim = 1 if (prob.separable and spec.separable and spec.lam != "none") else 2
        kernels = _kernel_set(spec, loss, call.huber_delta)
        ops = (workspace(prob.image_shape, prob.dtype, ndim, kernels) if workspace is not None else
               DeviceOps(call.device, prob.image_shape, prob.dtype, call.fft, ndim=ndim, kernels=kernels))
    setup_s = time.perf_counter() - t_start

    g = prob.gain
    lam_unit = g if loss == "lad" else g * g  # stated λ = λ of the unitary form × lam_unit
    units = {"objective": lam_unit, "penalty": (g * g if loss == "l2" else 1.0)}
    job = _Job(call, prob, ops, t_start)

    # Huber's δ (and the residual scale its λ rule needs): given, or from a LAD pilot
    delta_u, sigma_r, pilot_its = None, math.nan, 0
    if loss == "huber":
        if call.huber_delta is not None:
            delta_u = call.huber_delta / g
            sigma_r = delta_u / HUBER_DELTA_FACTOR
        elif prob.scale > 0:
            pilot_spec = _methods.get_method(_PILOT_METHOD)
            lam_lad = _rules.auto_lam(_rules.noise_scale(prob.y, prob.d, "lad"), prob.d.size)
            pilot = job.solve(lam_lad, None, _penalty_options(pilot_spec.penalties[0], "lad", prob, 0.0, None, {}),
                              spec=pilot_spec, loss="lad", tol=_PILOT_TOL, max_iter=pilot_spec.max_iter)
            pilot_its = pilot["iterations"]
            res = (np.fft.fft2(pilot["image"], norm="ortho") - prob.y)[prob.d]
            sigma_r = max(_rules.residual_scale(res), 1e-30 * prob.scale)
            delta_u = HUBER_DELTA_FACTOR * sigma_r
        else:
            delta_u = sigma_r = 1.0  # all-zero data: the zero image, whatever δ
    lmax = prob.scale if spec.lam != "lasso" or loss == "l2" else _rules.lam_max(prob.y, prob.d, loss, delta_u)
    job.lmax = lmax
    needs_noise = lam == "auto" or (not isinstance(lam, str) and call.lam_scale == "noise")
    sigma = _rules.noise_scale(prob.y, prob.d, loss, sigma_r, aty_abs=prob.aty_abs) \
        if needs_noise and spec.lam != "none" else math.nan

    overrides = call.penalty.overrides()
    tries = None
    if spec.lam == "none":
        lam_u, lam_rule = 0.0, "given"
    elif lam == "min_entropy" and spec.lam_sweep:
        tries, best, solved = [], None, {}
        for lr in call.sweep:
            t0 = time.perf_counter()
            la = float(lr) * lmax
            res = job.solve(la, delta_u, _penalty_options(call.rule, loss, prob, la / lmax if lmax > 0 else 0.0, delta_u,
                                                         overrides))
            solved[float(lr)] = res
            ent = metrics.entropy(res["image"]) if np.any(res["image"] != 0) else math.nan
            tries.append({"lam_rel": float(lr), "lam": la * lam_unit, "entropy": ent, "iterations": res["iterations"],
                          "converged": res["converged"], "runtime_s": time.perf_counter() - t0})
            if not math.isnan(ent) and (best is None or ent < best[0]):
                best = (ent, float(lr))
        chosen = best[1] if best is not None else float(call.sweep[0])
        lam_u, lam_rule = chosen * lmax, "min_entropy"
    elif lam in LAM_RULES:  # "auto" (and "min_entropy" for a method without a λ sweep)
        factor = _rules.OMP_FACTOR if spec.lam == "threshold" else _rules.AUTO_FACTOR
        lam_u = max(_rules.auto_lam(sigma, prob.d.size, factor), _rules.AUTO_FLOOR * lmax)
        lam_rule = "auto"
    else:
        lam_u = float(lam) * {"max": lmax, "noise": sigma, "absolute": 1.0 / lam_unit}[call.lam_scale]
        lam_rule = "given"
    if prob.scale == 0:
        lam_u = 0.0
    opts = _penalty_options(call.rule, loss, prob, (lam_u / lmax if lmax > 0 else 0.0), delta_u, overrides) \
        if spec.penalties else None
    out = solved[chosen] if tries is not None and call.callback is None else None  # re-run it for a callback
    return RdStage(job=job, prob=prob, ops=ops, setup_s=setup_s, lam_u=lam_u, lam_rule=lam_rule, lam_unit=lam_unit,
                    units=units, delta_u=delta_u, sigma=sigma, lmax=lmax, pilot_its=pilot_its, opts=opts, tries=tries,
                    out=out)


def rd_result(call: _Call, st: RdStage, out: dict, t_start: float, runtime_s: float | None = None) -> ImagingResult:
    """The :class:`ImagingResult` of a range-Doppler solve ``out`` (image unshifted, caller units)."""
    spec, loss, prob, ops = call.spec, call.loss, st.prob, st.ops
    lam_u, lam_unit, lmax, delta_u, sigma = st.lam_u, st.lam_unit, st.lmax, st.delta_u, st.sigma
    g = prob.gain
    out["sweep"] = st.tries
    img_u = out["image"]
    image = np.fft.fftshift(img_u).astype(prob.dtype)
    final_nmse = math.nan
    if prob.truth is not None:
        final_nmse = metrics.nmse(img_u, prob.truth)
    obj = math.nan
    if spec.lam != "none":
        obj = objective(prob, out["image"], lam_u if spec.lam == "lasso" else 0.0, loss, delta_u) * lam_unit
    return ImagingResult(
        image=image, range_axis=prob.range_axis, cross_range_axis=prob.cross_range_axis, axis_unit=prob.axis_unit,
        method=spec.name, engine=call.engine, fft=("none" if ops is None else ops.plan.provider),
        lam=float(lam_u * lam_unit), lam_rel=(float(lam_u / lmax) if lmax > 0 else 0.0),
        iterations=int(out["iterations"]), converged=bool(out["converged"]),
        runtime_s=(time.perf_counter() - t_start) if runtime_s is None else runtime_s,
        setup_s=st.setup_s, objective=obj, nmse=final_nmse, history=out["history"], support=out.get("support"),
        sweep=out["sweep"], device=("numpy" if ops is None else ops.dev.info.describe()), loss=loss,
        lam_rule=st.lam_rule, noise_scale=float(sigma * lam_unit) if math.isfinite(sigma) else math.nan,
        huber_delta=(float(delta_u * g) if delta_u is not None else math.nan), pilot_iterations=int(st.pilot_its),
        penalty=call.rule, dft=call.dft, doppler_axis_hz=prob.doppler_axis,
    )


def _penalty_options(rule, loss, prob: Problem, lam_rel, delta_u, overrides):
    """The :class:`AdmmOptions` of one solve in the unitary form's units (module docs of
    :mod:`.admm`, :mod:`.robust` and :mod:`.rules`) for penalty ``rule`` ("" for a method
    without one: None); ``overrides`` are the caller's values."""
    if not rule:
        return None
    from .admm import AdmmOptions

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
    return AdmmOptions(rho=rho_u, adapt_every=overrides.get("adapt_every", 1),
                       freeze_after=overrides.get("freeze_after", 100), rho_min=min(1e-9, rho_u * 1e-9),
                       rho_max=max(1e9, rho_u * 1e9), **base)


class _Job:
    """One prepared problem on one engine: runs a method at a given λ (unitary form)."""

    def __init__(self, call: _Call, prob: Problem, ops, t0: float):
        self.call, self.prob, self.ops = call, prob, ops
        self.t0 = t0  # the call's start: every history is on the clock of runtime_s
        self.lmax = None  # λ_max of the call's loss, once δ is known

    def solve(self, lam_abs, delta_u, opts, *, recorder=None, spec=None, loss=None, tol=None, max_iter=None) -> dict:
        """Run ``spec`` (the call's method) at absolute λ; the image is returned unshifted in caller units."""
        call, prob = self.call, self.prob
        spec = spec or call.spec
        loss = loss or call.loss
        rec = recorder or Recorder(t0=self.t0)
        shape = prob.image_shape
        zero = {"image": np.zeros(shape, np.complex128), "iterations": 0, "converged": True,
                "support": np.zeros((0, 2), np.int64) if spec.lam == "threshold" else None}
        if prob.scale == 0.0:
            return dict(zero, history=rec.history())
        if spec.lam == "lasso" and spec.builtin:
            lmax = self.lmax if loss == call.loss and self.lmax is not None else None
            if lmax is None:
                lmax = prob.scale if loss == "l2" else _rules.lam_max(prob.y, prob.d, loss, delta_u)
            if lam_abs >= lmax:
                # λ ≥ λ_max: X = 0 satisfies the optimality condition exactly
                return dict(zero, support=None, history=rec.history())
        problem = self.problem(spec, loss, lam_abs, delta_u, opts, rec, tol, max_iter)
        out = _methods.run_solve(spec, problem)
        out["history"] = rec.history()
        return out

    def problem(self, spec, loss, lam_abs, delta_u, opts, rec, tol, max_iter) -> MethodProblem:
        call, prob = self.call, self.prob
        tol = call.tol if tol is None else tol
        max_iter = max_iter or call.max_iter
        lmax = self.lmax if self.lmax is not None else prob.scale
        common = dict(method=spec, shape=prob.image_shape, mask=prob.d, engine=call.engine, loss=loss,
                      lam=lam_abs, lam_max=lmax, delta=delta_u, max_iter=max_iter, tol=tol, options=call.options,
                      recorder=rec, ops=self.ops, prepared=prob, penalty=opts, window=call.window)
        if spec.builtin:
            return MethodProblem(data=prob.y, truth=prob.truth, **common)
        # a plug-in states the problem in the unitary form: the data it sees are P·F(X) + noise
        if call.engine == "numpy":
            fwd, adj = _methods.numpy_operators(prob.y, prob.d)
            data, truth = np.where(prob.d, prob.y, 0).astype(np.complex128), prob.truth
        else:
            fwd, adj = _methods.device_operators(self.ops, prob.d)
            data = self.ops.to_device(np.where(prob.d, prob.y, 0).astype(self.ops.dtype))
            truth = prob.truth
        sigma = _rules.noise_scale(prob.y, prob.d, loss, None if delta_u is None else delta_u / HUBER_DELTA_FACTOR) \
            if spec.lam != "none" else math.nan
        return MethodProblem(data=data, truth=None if truth is None else np.asarray(truth, np.complex128),
                             noise_scale=sigma, forward=fwd, adjoint=adj, lipschitz=1.0, **common)
