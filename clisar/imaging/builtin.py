"""The built-in imaging methods, registered in :mod:`.methods`: range-Doppler, 2-D OMP, ADMM,
adaptive-penalty ADMM and FISTA (each solver in its own module), run on the range-Doppler model
or, where declared, on the polar and exact models (:mod:`.linear`).

A built-in solve receives the :class:`~.methods.MethodProblem` with the internal problem
(``prepared``: :class:`~.problem.Problem` on the range-Doppler model, the image unshifted and in
the unitary form's units), the device workspace (``ops``), the model operator (``operator``)
and the resolved ADMM penalty options (``penalty``), and returns {image, iterations, converged,
support}; the image is unshifted, in caller units.
"""

from __future__ import annotations

import numpy as np

from . import admm as _admm
from . import fista as _fista
from . import linear as _linear
from . import omp as _omp
from . import rd as _rd
from . import robust as _robust
from . import sbl as _sbl
from .methods import MethodProblem, register_method
from .problem import KERNEL_SETS

__all__ = ["solve_rd", "solve_omp", "solve_admm", "solve_fista", "solve_sbl", "sbl_noise_var", "SBL_NOISE",
           "device_problem"]

_LASSO_LOSSES = ("l2", "lad", "huber")
_ADMM_OPTIONS = ("rho", "alpha")
_IADMM_OPTIONS = _ADMM_OPTIONS + ("mu", "tau", "balance", "penalty", "adapt_every", "freeze_after")


def _floor(problem: MethodProblem) -> float:
    return 1e-3 * problem.tol * problem.prepared.aty_norm


def _device_data(problem: MethodProblem) -> np.ndarray:
    """The data of the device form: range-compressed for the separable (1-D) workspace."""
    prob, ops = problem.prepared, problem.ops
    return prob.y_rc if ops.plan.ndim == 1 else prob.y


def _truth_n(problem: MethodProblem):
    prob = problem.prepared
    return None if prob.truth is None else prob.truth / prob.scale


@register_method("rd", label="range-Doppler", losses=("l2",), formations=("rd", "polar", "backprojection"),
                 engines=("opencl", "numpy"), max_iter=1, tol=0.0, lam="none", kernels=KERNEL_SETS["rd"],
                 options=("window",), builtin=True, iterative=False)
def solve_rd(problem: MethodProblem) -> dict:
    """Range-Doppler: the windowed, zero-filled inverse DFT (polar format or back-projection on
    the model formations: the matched-filter image)."""
    if problem.formation != "rd":
        return _matched_filter(problem)
    prob = problem.prepared
    if problem.engine == "numpy":
        img = _rd.solve_numpy(prob.y, prob.d, prob.data_shape, problem.window)
    else:
        img = _rd.solve_device(problem.ops, prob.y, prob.d, prob.data_shape, problem.window)
    if prob.gain != 1.0:
        img = img / prob.gain  # the RD image's gain is for unit-modulus samples of the unitary model
    return {"image": img, "iterations": 0, "converged": True}


def _matched_filter(problem: MethodProblem) -> dict:
    from . import bpforms as _bpforms
    from . import polar as _polar

    c = problem.context
    a, mask, geometry, grid, weights = c["data"], c["mask"], c["geometry"], c["grid"], c["weights"]
    numpy = problem.engine == "numpy"
    if problem.formation == "polar":
        img = (_polar.polar_numpy(a, mask, geometry, grid, weights=weights) if numpy else
               _polar.polar_device(a, mask, geometry, grid, device=c["device"], precision=c["precision"],
                                   weights=weights, fft=c["fft"]))
    else:
        img = _bpforms.backproject(a, mask, geometry, grid, form=c["backprojection"], engine=problem.engine,
                                   device=c["device"], precision=c["precision"], weights=weights, fft=c["fft"])
    return {"image": img, "iterations": 0, "converged": True}


@register_method("omp", label="OMP", losses=("l2",), formations=("rd",), engines=("opencl", "numpy"), max_iter=500,
                 tol=1e-3, lam="threshold", kernels=KERNEL_SETS["omp"], builtin=True, separable=True)
def solve_omp(problem: MethodProblem) -> dict:
    """2-D orthogonal matching pursuit, stopped at the noise threshold λ on max|Aᴴr|."""
    prob, rec = problem.prepared, problem.recorder
    lam = problem.lam
    if problem.engine == "numpy":
        x, k, conv, sup = _omp.solve_numpy(prob.y, prob.d, max_atoms=problem.max_iter, tol=problem.tol, recorder=rec,
                                           threshold=lam)
    else:
        s = prob.scale
        xn, k, conv, sup = _omp.solve_device(problem.ops, _device_data(problem) / s, prob.d,
                                             max_atoms=problem.max_iter, tol=problem.tol, recorder=rec, scale=s,
                                             threshold_n=lam / s)
        x = xn * s
    # support as (row, col) on the returned fftshifted grid
    rr, cc = problem.shape
    pr, pc = np.divmod(sup, cc)
    support = np.stack([(pr + rr // 2) % rr, (pc + cc // 2) % cc], axis=1) if sup.size else np.zeros((0, 2), np.int64)
    return {"image": x, "iterations": k, "converged": conv, "support": support}


def _admm_kernels() -> dict:
    return {"l2": KERNEL_SETS["admm"], "lad": KERNEL_SETS["robust"], "huber": KERNEL_SETS["robust"]}


def solve_admm(problem: MethodProblem) -> dict:
    """ADMM on the lasso (ℓ2) or a robust loss, with the penalty rule of ``problem.penalty``."""
    if problem.formation != "rd":
        c = problem.context
        opts = _linear.admm_options(c["rule"], problem.lam / problem.lam_max if problem.lam_max > 0 else 0.0,
                                    problem.lipschitz, c["overrides"])
        return _linear.admm(problem.operator, c["aty"], c["y2"], problem.lam, problem.lam_max, opts,
                            max_iter=problem.max_iter, tol=problem.tol, truth=problem.truth, recorder=problem.recorder)
    prob, rec, opts, lam = problem.prepared, problem.recorder, problem.penalty, problem.lam
    max_iter, tol = problem.max_iter, problem.tol
    s = prob.scale
    if problem.loss != "l2":
        delta = problem.delta
        if problem.engine == "numpy":
            z, k, conv = _robust.solve_numpy(prob.y, prob.d, lam, opts, delta=delta, max_iter=max_iter, tol=tol,
                                             truth=prob.truth, recorder=rec)
            return {"image": z, "iterations": k, "converged": conv}
        _, b = device_problem(problem)
        zn, k, conv = _robust.solve_device(
            problem.ops, b.y_n, b.d, b.lam_n, b.opts, delta_n=b.delta_n, max_iter=max_iter, tol=tol, floor_n=b.floor_n,
            truth_n=b.truth_n, recorder=rec, scale=s, loss_unit=b.loss_unit, penalty_unit=b.penalty_unit)
        return {"image": zn.astype(np.complex128) * s, "iterations": k, "converged": conv}
    if problem.engine == "numpy":
        z, k, conv = _admm.solve_numpy(prob.y, prob.d, lam, opts, max_iter=max_iter, tol=tol, truth=prob.truth,
                                       recorder=rec)
        return {"image": z, "iterations": k, "converged": conv}
    _, b = device_problem(problem)
    zn, k, conv = _admm.solve_device(problem.ops, b.y_n, b.d, b.lam_n, b.opts, max_iter=max_iter, tol=tol,
                                     floor_n=b.floor_n, truth_n=b.truth_n, recorder=rec, scale=s)
    return {"image": zn.astype(np.complex128) * s, "iterations": k, "converged": conv}


def device_problem(problem: MethodProblem):
    """(family, :class:`~.batch.BatchProblem`) of a built-in ADMM or FISTA solve on the
    range-Doppler model: the normalised data, λ, δ, penalty options and floors that the single
    device solvers and the batched ones (:mod:`.batch`) take."""
    from .batch import BatchProblem

    prob, s = problem.prepared, problem.prepared.scale
    common = dict(d=prob.d, floor_n=_floor(problem) / s, scale=s, truth_n=_truth_n(problem))
    if problem.method.name == "fista":
        delta = problem.delta
        return "fista", BatchProblem(y_n=_device_data(problem) / s, lam_n=problem.lam / s,
                                     delta_n=None if delta is None else delta / s, **common)
    if problem.loss == "l2":
        return "admm", BatchProblem(y_n=_device_data(problem) / s, lam_n=problem.lam / s, opts=problem.penalty,
                                    **common)
    lad = problem.loss == "lad"
    return "robust", BatchProblem(y_n=prob.y / s, lam_n=problem.lam if lad else problem.lam / s,
                                  opts=problem.penalty.scaled(s) if lad else problem.penalty,
                                  delta_n=None if lad else problem.delta / s, loss_unit=(s if lad else s * s),
                                  penalty_unit=(1.0 / s if lad else 1.0), **common)


register_method("admm", label="ADMM", losses=_LASSO_LOSSES, formations=("rd", "polar", "backprojection"),
                engines=("opencl", "numpy"), max_iter=300, tol=1e-4, lam="lasso", kernels=_admm_kernels(),
                options=_ADMM_OPTIONS, builtin=True, penalties=("fixed",), lam_sweep=True, joint=True,
                separable=True)(solve_admm)
register_method("iadmm", label="iADMM", losses=_LASSO_LOSSES, formations=("rd", "polar", "backprojection"),
                engines=("opencl", "numpy"), max_iter=300, tol=1e-4, lam="lasso", kernels=_admm_kernels(),
                options=_IADMM_OPTIONS, builtin=True, penalties=("adaptive", "residual_balancing"), lam_sweep=True,
                joint=True, separable=True)(solve_admm)


@register_method("fista", label="FISTA", losses=("l2", "huber"), formations=("rd", "polar", "backprojection"),
                 engines=("opencl", "numpy"), max_iter=500, tol=1e-5, lam="lasso",
                 kernels={"l2": tuple(k for k in KERNEL_SETS["fista"] if k != "huber_gradient"),
                          "huber": KERNEL_SETS["fista"]},
                 builtin=True, lam_sweep=True, joint=True, separable=True)
def solve_fista(problem: MethodProblem) -> dict:
    """FISTA on the lasso or the Huber loss (the LAD loss is not smooth)."""
    if problem.formation != "rd":
        c = problem.context
        return _linear.fista(problem.operator, c["aty"], c["y2"], problem.lam, problem.lam_max,
                             max_iter=problem.max_iter, tol=problem.tol, truth=problem.truth,
                             recorder=problem.recorder)
    prob, rec, lam, delta = problem.prepared, problem.recorder, problem.lam, problem.delta
    if problem.engine == "numpy":
        x, k, conv = _fista.solve_numpy(prob.y, prob.d, lam, max_iter=problem.max_iter, tol=problem.tol,
                                        truth=prob.truth, recorder=rec, delta=delta)
        return {"image": x, "iterations": k, "converged": conv}
    s = prob.scale
    _, b = device_problem(problem)
    xn, k, conv = _fista.solve_device(problem.ops, b.y_n, b.d, b.lam_n, max_iter=problem.max_iter, tol=problem.tol,
                                      floor_n=b.floor_n, truth_n=b.truth_n, recorder=rec, scale=s, delta_n=b.delta_n)
    return {"image": xn.astype(np.complex128) * s, "iterations": k, "converged": conv}


#: sbl's noise variance: from the noise rule of the λ solvers (the default), estimated by its own
#: update, or a number (the variance per complex sample, E|noise|², in the data's units)
SBL_NOISE = ("rule", "estimate")


@register_method("sbl", label="SBL", losses=("l2",), formations=("rd",), engines=("opencl", "numpy"),
                 max_iter=_sbl.DEFAULT_MAX_ITER, tol=_sbl.DEFAULT_TOL, lam="none", kernels=KERNEL_SETS["sbl"],
                 options=("noise_var",), builtin=True)
def solve_sbl(problem: MethodProblem) -> dict:
    """Sparse Bayesian learning (inverse-free, per-pixel variances; λ-free)."""
    prob, rec = problem.prepared, problem.recorder
    noise_var = sbl_noise_var(problem)
    if problem.engine == "numpy":
        x, k, conv = _sbl.solve_numpy(prob.y, prob.d, max_iter=problem.max_iter, tol=problem.tol, truth=prob.truth,
                                      recorder=rec, noise_var=noise_var)
        return {"image": x, "iterations": k, "converged": conv}
    s = prob.scale
    xn, k, conv = _sbl.solve_device(problem.ops, prob.y / s, prob.d, max_iter=problem.max_iter, tol=problem.tol,
                                    floor_n=_floor(problem) / s, truth_n=_truth_n(problem), recorder=rec, scale=s,
                                    noise_var_n=None if noise_var is None else noise_var / (s * s))
    return {"image": xn.astype(np.complex128) * s, "iterations": k, "converged": conv}


def sbl_noise_var(problem: MethodProblem) -> float | None:
    """σ² for sbl: ``options["noise_var"]`` "rule" (default): σ_ψ²·N/n_obs with σ_ψ the robust
    noise scale of the back-projected data (:func:`.rules.noise_scale`: one pixel of Aᴴ·noise has
    variance σ²·n_obs/N for the unitary A); "estimate": None (its own update); or a number."""
    from ..errors import ClisarValueError
    from . import rules as _rules

    value = problem.options.get("noise_var", "rule")
    if value == "estimate":
        return None
    if value == "rule":
        prob = problem.prepared
        n_obs = int(prob.d.sum())
        sigma = _rules.noise_scale(prob.y, prob.d, "l2", aty_abs=prob.aty_abs)
        return max(sigma * sigma * prob.d.size / max(n_obs, 1), 1e-30 * prob.scale ** 2)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or not value > 0 \
            or not np.isfinite(value):
        raise ClisarValueError(f"options: sbl's noise_var expected 'rule', 'estimate' or a variance > 0, got {value!r}")
    return float(value)
