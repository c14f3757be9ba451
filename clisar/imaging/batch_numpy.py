"""NumPy reference of the batched sparse-imaging solves: B independent problems on one R × C
grid, solved together.

This module is the independent complex128 reference of the batched device solvers in
:mod:`clisar.imaging.batch`. Each function runs, vectorised over the batch, the iteration of the
single-problem reference it is named after, written directly from the formulas:

* :func:`admm_batch` — the ℓ2 ADMM of :func:`clisar.imaging.admm.solve_numpy`;
* :func:`robust_batch` — the LAD / Huber ADMM of :func:`clisar.imaging.robust.solve_numpy`;
* :func:`fista_batch` — the ℓ2 / Huber FISTA of :func:`clisar.imaging.fista.solve_numpy`.

Shapes: data ``y`` (B, R, C) complex on the unshifted DFT grid (zero where unobserved), mask
``d`` (B, R, C) bool, λ (B,) in the data's units, images (B, R, C) complex128; the FFTs are the
unitary 2-D DFT over the last two axes. Each problem keeps its own λ, penalty ρ
(:class:`~clisar.imaging.admm.AdmmOptions`), Huber δ, stopping test, history and callback. A
problem that has converged, reached ``max_iter`` or been stopped by its callback is frozen: its
iterate no longer changes and its iteration count is the one a single solve reports, while the
others go on. Every iteration computes only on the still-active problems, so problem b's
iterates, stopping iteration and history rows are those of the single solve on problem b (up to
the rounding of the batched reductions, ~1e-15 relative).

Every function returns ``(z, iterations, converged)``: z (B, R, C) complex128 (ADMM: Z, the
exactly sparse split variable; FISTA: X), iterations (B,) int, converged (B,) bool.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ClisarValueError
from .admm import AdmmOptions, reference_rule

__all__ = ["admm_batch", "robust_batch", "fista_batch"]

_AXES = (-2, -1)


def _fft(a: np.ndarray) -> np.ndarray:
    return np.fft.fft2(a, axes=_AXES, norm="ortho")


def _ifft(a: np.ndarray) -> np.ndarray:
    return np.fft.ifft2(a, axes=_AXES, norm="ortho")


def _norms(a: np.ndarray) -> np.ndarray:
    """(n,) Euclidean norm of each (R, C) slice of ``a`` (n, R, C)."""
    return np.linalg.norm(a.reshape(len(a), -1), axis=1)


def _col(v: np.ndarray) -> np.ndarray:
    """(n,) per-problem scalars as (n, 1, 1), to broadcast against (n, R, C) arrays."""
    return v[:, None, None]


def _soft(v: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """Complex soft threshold of (n, R, C) ``v`` at the per-problem threshold ``thr`` (n, 1, 1)."""
    mag = np.abs(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mag > thr, v * (1 - thr / mag), 0)


def _inputs(y, d, lam, truth, recorders):
    """Validate and normalise the shared arguments; returns (y, d, lam, truths, tnorm2, recorders)
    with y (B, R, C) complex128 zeroed where unobserved, d (B, R, C) bool, lam (B,) float64,
    truths a list of B arrays or None, tnorm2 (B,) ‖truth‖² (NaN where none), recorders a list
    of B recorders or None."""
    d = np.asarray(d, dtype=bool)
    y = np.asarray(y)
    if y.ndim != 3 or d.shape != y.shape:
        raise ClisarValueError(f"y, d: expected two (B, R, C) arrays of one shape, got {y.shape} and {d.shape}")
    b = y.shape[0]
    y = np.where(d, y, 0).astype(np.complex128)
    lam = np.asarray(lam, dtype=np.float64)
    if lam.shape != (b,):
        raise ClisarValueError(f"lam: expected one λ per problem, shape ({b},), got {lam.shape}")
    if truth is None:
        truths = [None] * b
    elif len(truth) != b:
        raise ClisarValueError(f"truth: expected None or one (R, C) image (or None) per problem, {b} in all, got {len(truth)}")
    else:
        truths = [None if t is None else np.asarray(t) for t in truth]
    # ‖truth‖² as the single solve computes it, one problem at a time
    tnorm2 = np.array([math.nan if t is None else float(np.sum(np.abs(t) ** 2)) for t in truths])
    if recorders is None:
        recorders = [None] * b
    elif len(recorders) != b:
        raise ClisarValueError(f"recorders: expected None or one Recorder (or None) per problem, {b} in all, "
                               f"got {len(recorders)}")
    return y, d, lam, truths, tnorm2, list(recorders)


def _options(opts, b: int) -> list:
    opts = list(opts)
    if len(opts) != b or not all(isinstance(o, AdmmOptions) for o in opts):
        raise ClisarValueError(f"opts: expected one AdmmOptions per problem, {b} in all")
    return opts


def _deltas(delta, b: int):
    """None (every problem without a Huber threshold) or (B,) float64 δ, each > 0."""
    if delta is None:
        return None
    delta = np.asarray(delta, dtype=np.float64)
    if delta.shape != (b,) or not np.all(delta > 0):
        raise ClisarValueError(f"delta: expected None or one Huber threshold > 0 per problem, shape ({b},), got {delta!r}")
    return delta


def _nmse(z: np.ndarray, truth, tnorm2: float) -> float:
    """‖z − truth‖²/‖truth‖² of one (R, C) image, NaN without a truth."""
    return math.nan if truth is None else float(np.sum(np.abs(z - truth) ** 2) / tnorm2)


# ---------------------------------------------------------------------------------------------
# ℓ2 ADMM
# ---------------------------------------------------------------------------------------------
def admm_batch(y, d, lam, opts, *, max_iter, tol, truth=None, recorders=None):
    """B independent ℓ2 ADMM solves (:func:`clisar.imaging.admm.solve_numpy` each), complex128.

    ``y`` (B, R, C) complex, ``d`` (B, R, C) bool, ``lam`` (B,) absolute λ, ``opts`` B
    :class:`AdmmOptions` (each problem its own penalty rule), ``truth`` None or B images (R, C)
    (or None entries), ``recorders`` None or B :class:`~clisar.imaging.problem.Recorder` (or
    None entries). Returns (Z (B, R, C) complex128, iterations (B,) int, converged (B,) bool).
    """
    y, d, lam, truths, tnorm2, recorders = _inputs(y, d, lam, truth, recorders)
    b, nrow, ncol = y.shape
    opts = _options(opts, b)
    dm = d.astype(np.float64)
    x = np.zeros_like(y)
    z = np.zeros_like(y)
    u = np.zeros_like(y)
    floor = 1e-3 * tol * _norms(_ifft(y))
    rho = np.array([float(o.rho) for o in opts])
    alpha = np.array([float(o.alpha) for o in opts])
    n_obs = [int(d[i].sum()) for i in range(b)]
    active = np.ones(b, bool)
    iterations = np.zeros(b, np.int64)
    converged = np.zeros(b, bool)
    for k in range(1, max_iter + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        rk, ak, dk, yk, zk = _col(rho[idx]), _col(alpha[idx]), dm[idx], y[idx], z[idx]
        xk = _ifft((dk * yk + rk * _fft(zk - u[idx])) / (dk + rk))
        v = ak * xk + (1 - ak) * zk + u[idx]
        z_new = _soft(v, _col(lam[idx] / rho[idx]))
        uk = v - z_new
        r = _norms(xk - z_new)
        s = rho[idx] * _norms(z_new - zk)
        x[idx], z[idx], u[idx] = xk, z_new, uk
        nx, nz, nu = _norms(xk), _norms(z_new), _norms(uk)

        stop = np.zeros(idx.size, bool)
        if any(recorders[i] is not None for i in idx):
            # the history's objective is at X, its NMSE at Z (as in the single solve)
            misfit = np.where(d[idx], _fft(xk) - yk, 0)
            obj = 0.5 * np.sum(np.abs(misfit) ** 2, axis=_AXES) + lam[idx] * np.abs(xk).sum(axis=_AXES)
            for j, i in enumerate(idx):
                if recorders[i] is not None:
                    stop[j] = recorders[i].add(k, objective=obj[j], primal_residual=r[j], dual_residual=s[j],
                                               penalty=rho[i], nmse=_nmse(z[i], truths[i], tnorm2[i]))
        eps_pri = tol * np.maximum(nx, nz) + floor[idx]
        eps_dual = tol * rho[idx] * nu + floor[idx]
        conv = (r <= eps_pri) & (s <= eps_dual)

        # the convergence test comes before the callback's stop: both end the problem at k
        iterations[idx] = k
        converged[idx[conv]] = True
        active[idx[conv | stop]] = False

        # penalty rule of the problems that go on; the scaled dual follows every change of ρ
        for j in np.flatnonzero(~(conv | stop)):
            i, o = idx[j], opts[idx[j]]
            if o.adaptive and k == o.support_floor_at and k <= o.freeze_after:
                nnz = int(np.count_nonzero(z[i]))
                new = min(max(rho[i], n_obs[i] / (nrow * ncol) * max(1 - nnz / n_obs[i], 0.02)), o.rho_max)
            else:
                new = reference_rule(o, k, rho[i], r[j], s[j], max(nx[j], nz[j]), rho[i] * nu[j])
            if new != rho[i]:
                u[i] = u[i] * (rho[i] / new)
                rho[i] = new
    return z, iterations, converged


# ---------------------------------------------------------------------------------------------
# robust ADMM (LAD, Huber)
# ---------------------------------------------------------------------------------------------
def _prox(v: np.ndarray, rho: np.ndarray, delta) -> np.ndarray:
    """argmin_r loss(r) + (ρ/2)|r − v|² elementwise on (n, R, C) ``v`` with per-problem ρ
    (n, 1, 1): the soft threshold at 1/ρ (LAD, ``delta`` None) or the Huber proximal map with δ
    (n, 1, 1): shrink by ρ/(1 + ρ) inside |v| ≤ δ(1 + ρ)/ρ, by δ/ρ in modulus outside."""
    mag = np.abs(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        if delta is None:
            return np.where(mag > 1.0 / rho, v * (1 - 1.0 / (rho * mag)), 0)
        return np.where(mag <= delta * (1 + rho) / rho, v * (rho / (1 + rho)), v * (1 - delta / (rho * mag)))


def _loss_sums(res: np.ndarray, delta) -> np.ndarray:
    """(n,) data term of each problem: Σ|r| (LAD, ``delta`` None) or Σ h_δ(r) with δ (n, 1, 1)."""
    mag = np.abs(res)
    if delta is not None:
        mag = np.where(mag <= delta, 0.5 * mag * mag, delta * (mag - 0.5 * delta))
    return mag.sum(axis=_AXES)


def robust_batch(y, d, lam, opts, *, delta=None, max_iter, tol, truth=None, recorders=None):
    """B independent robust ADMM solves (:func:`clisar.imaging.robust.solve_numpy` each), complex128.

    Arguments as :func:`admm_batch`; ``delta`` None (LAD for every problem) or (B,) Huber
    thresholds in the data's units. Returns (Z (B, R, C) complex128, iterations (B,) int,
    converged (B,) bool).
    """
    y, d, lam, truths, tnorm2, recorders = _inputs(y, d, lam, truth, recorders)
    b = y.shape[0]
    opts = _options(opts, b)
    delta = _deltas(delta, b)
    dm = d.astype(np.float64)
    x = np.zeros_like(y)
    z = np.zeros_like(y)
    u2 = np.zeros_like(y)
    rr = np.zeros_like(y)
    u1 = np.zeros_like(y)
    floor = 1e-3 * tol * _norms(_ifft(y))
    ynorm = _norms(y)
    rho = np.array([float(o.rho) for o in opts])
    alpha = np.array([float(o.alpha) for o in opts])
    active = np.ones(b, bool)
    iterations = np.zeros(b, np.int64)
    converged = np.zeros(b, bool)
    for k in range(1, max_iter + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        rk, ak, dk, yk, zk, rrk = _col(rho[idx]), _col(alpha[idx]), dm[idx], y[idx], z[idx], rr[idx]
        dlt = None if delta is None else _col(delta[idx])
        fx = (dk * (rrk + yk - u1[idx]) + _fft(zk - u2[idx])) / (dk + 1)
        xk = _ifft(fx)
        v1 = dk * (ak * fx + (1 - ak) * (rrk + yk) - yk + u1[idx])
        r_new = dk * _prox(v1, rk, dlt)
        u1k = v1 - r_new
        v2 = ak * xk + (1 - ak) * zk + u2[idx]
        z_new = _soft(v2, _col(lam[idx] / rho[idx]))
        u2k = v2 - z_new
        misfit = dk * (fx - yk)
        # residuals of the stacked constraint [P·F; I]·X − [R; Z] = [y; 0]
        r = np.hypot(_norms(misfit - r_new), _norms(xk - z_new))
        s = rho[idx] * np.hypot(_norms(r_new - rrk), _norms(z_new - zk))
        x[idx], z[idx], rr[idx], u1[idx], u2[idx] = xk, z_new, r_new, u1k, u2k
        r_scale = np.maximum(np.maximum(np.hypot(_norms(dk * fx), _norms(xk)), np.hypot(_norms(r_new), _norms(z_new))),
                             ynorm[idx])
        nu = np.hypot(_norms(u1k), _norms(u2k))
        s_scale = rho[idx] * nu

        stop = np.zeros(idx.size, bool)
        if any(recorders[i] is not None for i in idx):
            obj = _loss_sums(misfit, dlt) + lam[idx] * np.abs(xk).sum(axis=_AXES)
            for j, i in enumerate(idx):
                if recorders[i] is not None:
                    stop[j] = recorders[i].add(k, objective=obj[j], primal_residual=r[j], dual_residual=s[j],
                                               penalty=rho[i], nmse=_nmse(z[i], truths[i], tnorm2[i]))
        # the dual test in the data's units: ‖(ΔR, ΔZ)‖ ≤ tol·‖(U₁, U₂)‖ + a, times ρ
        conv = (r <= tol * r_scale + floor[idx]) & (s <= rho[idx] * (tol * nu + floor[idx]))

        iterations[idx] = k
        converged[idx[conv]] = True
        active[idx[conv | stop]] = False

        # penalty rule of the problems that go on; both scaled duals follow every change of ρ
        for j in np.flatnonzero(~(conv | stop)):
            i = idx[j]
            new = reference_rule(opts[i], k, rho[i], r[j], s[j], r_scale[j], s_scale[j])
            if new != rho[i]:
                u1[i] = u1[i] * (rho[i] / new)
                u2[i] = u2[i] * (rho[i] / new)
                rho[i] = new
    return z, iterations, converged


# ---------------------------------------------------------------------------------------------
# FISTA (ℓ2, Huber)
# ---------------------------------------------------------------------------------------------
def fista_batch(y, d, lam, *, max_iter, tol, truth=None, recorders=None, delta=None):
    """B independent FISTA solves (:func:`clisar.imaging.fista.solve_numpy` each), complex128.

    Arguments as :func:`admm_batch` without ``opts`` (the step is 1: ‖A‖ = 1); ``delta`` None
    (ℓ2 for every problem) or (B,) Huber thresholds. Returns (X (B, R, C) complex128,
    iterations (B,) int, converged (B,) bool).
    """
    y, d, lam, truths, tnorm2, recorders = _inputs(y, d, lam, truth, recorders)
    b = y.shape[0]
    delta = _deltas(delta, b)
    x = np.zeros_like(y)
    v = np.zeros_like(y)
    # the momentum sequence t_k depends on k alone, and every active problem is at the same k
    t = 1.0
    floor = 1e-3 * tol * _norms(_ifft(y))
    active = np.ones(b, bool)
    iterations = np.zeros(b, np.int64)
    converged = np.zeros(b, bool)
    for k in range(1, max_iter + 1):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        vk, xk, lk = v[idx], x[idx], _col(lam[idx])
        misfit = np.where(d[idx], _fft(vk) - y[idx], 0)
        mm = np.abs(misfit)
        if delta is None:
            obj_v = 0.5 * np.sum(mm ** 2, axis=_AXES) + lam[idx] * np.abs(vk).sum(axis=_AXES)
            psi = misfit
        else:
            dlt = _col(delta[idx])
            obj_v = (np.sum(np.where(mm <= dlt, 0.5 * mm ** 2, dlt * (mm - 0.5 * dlt)), axis=_AXES)
                     + lam[idx] * np.abs(vk).sum(axis=_AXES))
            psi = misfit * np.minimum(1.0, dlt / np.maximum(mm, 1e-300))
        x_new = _soft(vk - _ifft(psi), lk)
        t_new = 0.5 * (1 + math.sqrt(1 + 4 * t * t))
        v[idx] = x_new + ((t - 1) / t_new) * (x_new - xk)
        step = _norms(x_new - xk)
        x[idx] = x_new
        t = t_new

        stop = np.zeros(idx.size, bool)
        for j, i in enumerate(idx):
            if recorders[i] is not None:
                stop[j] = recorders[i].add(k, objective=obj_v[j], primal_residual=step[j], penalty=1.0,
                                           nmse=_nmse(x[i], truths[i], tnorm2[i]))
        conv = step <= tol * _norms(x_new) + floor[idx]

        iterations[idx] = k
        converged[idx[conv]] = True
        active[idx[conv | stop]] = False
    return x, iterations, converged
