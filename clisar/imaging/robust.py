"""ADMM with a robust data term: least absolute deviations (``loss="lad"``) and Huber
(``loss="huber"``), for data hit by impulsive noise (Middleton Class A).

Problems (complex modulus throughout):

* LAD:   ``min_X ‖P·F(X) − y‖₁ + λ‖X‖₁``
* Huber: ``min_X Σ h_δ(P·F(X) − y) + λ‖X‖₁`` with ``h_δ(r) = ½|r|²`` for ``|r| ≤ δ`` and
  ``δ(|r| − δ/2)`` beyond. It equals ``min_e ½‖P·F(X) + e − y‖² + δ‖e‖₁``: an explicit sparse
  outlier component e with weight δ, so δ → ∞ gives the ℓ2 lasso.

The squared loss fits an impulse as if it were signal; these losses grow only linearly in the
residual, so the rare, strong impulses of Class A noise stop driving the image.

Splitting R = P·F(X) − y (data residual, on the observed samples) and Z = X, with scaled duals
U₁ (data block) and U₂ (image block) and one penalty ρ, one iteration is

    F(X) ← (P⊙(R + y − U₁) + F(Z − U₂)) / (P + 1)       closed form in the Fourier domain
    R ← prox_{ℓ/ρ}(α·P·F(X) + (1 − α)(R + y) − y + U₁),   U₁ ← (that argument) − R
    Z ← soft(αX + (1 − α)Z + U₂, λ/ρ),                    U₂ ← (that argument) − Z

with ``prox`` the soft threshold at 1/ρ (LAD) or the Huber proximal map (shrink by ρ/(1 + ρ)
inside ``|v| ≤ δ(1 + ρ)/ρ``, by δ/ρ in modulus outside). Two FFTs and two fused kernels per
iteration, as for the ℓ2 loss, but always in the 2-D form: the loss is not invariant under the
range transform that the separable ℓ2 form relies on.

Stopping on the stacked constraint ``[P·F; I]·X − [R; Z] = [y; 0]`` (Boyd §3.3.1):
``r = ‖(P·F(X) − y − R, X − Z)‖ ≤ tol·max(‖(P·F(X), X)‖, ‖(R, Z)‖, ‖y‖) + a`` and
``s = ρ‖(R − R_prev, Z − Z_prev)‖ ≤ ρ·(tol·‖(U₁, U₂)‖ + a)``, ``a = 1e-3·tol·‖A^H y‖``: the dual
test is ``‖(ΔR, ΔZ)‖ ≤ tol·‖(U₁, U₂)‖ + a`` in the data's units, so it holds for the LAD loss,
whose ρ carries the inverse data unit, as for Huber. (It uses the stacked duals, not
‖A^H U₁ + U₂‖, which tends to zero here and would drive an adaptive ρ to zero.) The three-case
guard compares the relative residuals for LAD (absolute ones have different units there). Penalty rules as for the ℓ2 loss (:class:`~clisar.imaging.admm.AdmmOptions`):
the adaptive rule starts at ρ₀ = 2/median|y_obs| (LAD; the loss grows like |r|, so ρ carries
the inverse unit of the data) or ρ₀ = δ/median|y_obs| (Huber), uses α = 1.6 and the relative
three-case guard with μ = 10, frozen after 100 iterations; the scaled duals are rescaled on a
change.

:func:`solve_numpy` is the complex128 reference written from these formulas; :func:`solve_device`
runs it with the FFT provider and the ``robust_update`` / ``admm_shrink`` kernels.
"""

from __future__ import annotations

import math

import numpy as np

from .admm import AdmmOptions, reference_rule

__all__ = ["LOSSES", "huber", "prox", "solve_numpy", "solve_device"]

LOSSES = ("l2", "lad", "huber")


def huber(mag: np.ndarray, delta: float) -> np.ndarray:
    """h_δ of residual moduli ``mag`` (float64)."""
    return np.where(mag <= delta, 0.5 * mag * mag, delta * (mag - 0.5 * delta))


def prox(v: np.ndarray, rho: float, delta: float | None) -> np.ndarray:
    """argmin_r loss(r) + (ρ/2)|r − v|², elementwise; ``delta=None``: the LAD loss |r|."""
    mag = np.abs(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        if delta is None:
            return np.where(mag > 1.0 / rho, v * (1 - 1.0 / (rho * mag)), 0)
        return np.where(mag <= delta * (1 + rho) / rho, v * (rho / (1 + rho)), v * (1 - delta / (rho * mag)))


def _loss_sum(res: np.ndarray, delta: float | None) -> float:
    mag = np.abs(res)
    return float(mag.sum() if delta is None else huber(mag, delta).sum())


def solve_numpy(y, d, lam, opts: AdmmOptions, *, delta=None, max_iter, tol, truth=None, recorder=None):
    """Reference robust ADMM on the unshifted grid, complex128, in the caller's units.

    ``y`` (R, C) data on the DFT grid, ``d`` (R, C) bool, ``lam`` absolute λ, ``delta`` the
    Huber threshold (None: LAD). Returns (Z, iterations, converged).
    """
    y = np.where(d, y, 0).astype(np.complex128)
    dm = d.astype(np.float64)
    a = opts.alpha
    x = np.zeros_like(y)
    z = np.zeros_like(y)
    u2 = np.zeros_like(y)
    rr = np.zeros_like(y)
    u1 = np.zeros_like(y)
    floor = 1e-3 * tol * np.linalg.norm(np.fft.ifft2(y, norm="ortho"))
    ynorm = np.linalg.norm(y)
    tnorm2 = None if truth is None else float(np.sum(np.abs(truth) ** 2))
    rho = float(opts.rho)
    converged = False
    k = 0
    for k in range(1, max_iter + 1):
        fx = (dm * (rr + y - u1) + np.fft.fft2(z - u2, norm="ortho")) / (dm + 1)
        x = np.fft.ifft2(fx, norm="ortho")
        v1 = dm * (a * fx + (1 - a) * (rr + y) - y + u1)
        r_new = dm * prox(v1, rho, delta)
        u1 = v1 - r_new
        v2 = a * x + (1 - a) * z + u2
        mag = np.abs(v2)
        thr = lam / rho
        with np.errstate(divide="ignore", invalid="ignore"):
            z_new = np.where(mag > thr, v2 * (1 - thr / mag), 0)
        u2 = v2 - z_new
        misfit = dm * (fx - y)
        r = math.hypot(np.linalg.norm(misfit - r_new), np.linalg.norm(x - z_new))
        s = rho * math.hypot(np.linalg.norm(r_new - rr), np.linalg.norm(z_new - z))
        rr, z = r_new, z_new
        r_scale = max(math.hypot(np.linalg.norm(dm * fx), np.linalg.norm(x)), math.hypot(np.linalg.norm(rr), np.linalg.norm(z)),
                      ynorm)
        s_scale = rho * math.hypot(np.linalg.norm(u1), np.linalg.norm(u2))
        if recorder is not None:
            obj = _loss_sum(misfit, delta) + lam * np.abs(x).sum()
            nm = math.nan if tnorm2 is None else float(np.sum(np.abs(z - truth) ** 2) / tnorm2)
            stop = recorder.add(k, objective=obj, primal_residual=r, dual_residual=s, penalty=rho, nmse=nm)
        else:
            stop = False
        if r <= tol * r_scale + floor and s <= rho * (tol * math.hypot(np.linalg.norm(u1), np.linalg.norm(u2)) + floor):
            converged = True
            break
        if stop:
            break
        new = reference_rule(opts, k, rho, r, s, r_scale, s_scale)
        if new != rho:
            u1 = u1 * (rho / new)
            u2 = u2 * (rho / new)
            rho = new
    return z, k, converged


def prox_params(rho: float, delta_n: float | None) -> tuple:
    """(p1, p2, p3, hd) of the ``robust_update`` kernel for penalty ρ (normalised units)."""
    if delta_n is None:
        return 1.0 / rho, 1.0 / rho, 0.0, -1.0
    return delta_n / rho, delta_n * (1 + rho) / rho, rho / (1 + rho), delta_n


def solve_device(ops, y_n, d, lam_n, opts: AdmmOptions, *, delta_n=None, max_iter, tol, floor_n, truth_n=None,
                 recorder=None, scale=1.0, loss_unit=1.0, penalty_unit=1.0):
    """Robust ADMM on the device with data normalised by ``scale`` (``y_n = y/scale``).

    ``lam_n``, ``delta_n`` and the penalties of ``opts`` are in those normalised units
    (LAD: λ unchanged and ρ·scale; Huber: λ/scale, δ/scale, ρ unchanged). ``loss_unit``
    converts the normalised objective to the caller's units (scale for LAD, scale² for Huber),
    ``penalty_unit`` the penalty (1/scale for LAD, 1 for Huber).
    Returns (Z_n, iterations, converged), Z_n on the host in normalised units.
    """
    Y = ops.to_device(y_n.astype(ops.dtype))
    D = ops.to_device(d.astype(np.uint8))
    T = None if truth_n is None else ops.to_device(truth_n.astype(ops.dtype))
    tnorm2 = None if truth_n is None else float(np.sum(np.abs(truth_n.astype(np.complex128)) ** 2))
    W, Z, U2, R, U1 = ops.zeros(), ops.zeros(), ops.zeros(), ops.zeros(), ops.zeros()
    rho = float(opts.rho)
    a = float(opts.alpha)
    converged = False
    k = 0
    for k in range(1, max_iter + 1):
        ops.plan.forward(W)  # F(Z - U2)
        ops.robust_update(W, Y, D, R, U1, a, *prox_params(rho, delta_n), slot=0)
        ops.plan.inverse(W)  # X
        ops.admm_shrink(W, Z, U2, T, lam_n / rho, a, slot=1)
        fs, ss = ops.sums(0, 1)
        r = math.sqrt(fs[0] + ss[0])
        s = rho * math.sqrt(fs[1] + ss[1])
        r_scale = max(math.sqrt(fs[2] + ss[2]), math.sqrt(fs[3] + ss[3]), math.sqrt(fs[6]))
        s_scale = rho * math.sqrt(fs[4] + ss[4])
        if recorder is not None:
            nm = math.nan if tnorm2 is None else ss[6] / tnorm2
            # s = ρ‖Δ‖: ρ·scale·(Δ/scale) for LAD is already in the caller's units, ρ·(Δ/scale) for Huber
            stop = recorder.add(k, objective=(fs[5] + lam_n * ss[5]) * loss_unit, primal_residual=r * scale,
                                dual_residual=s * scale * penalty_unit, penalty=rho * penalty_unit, nmse=nm)
        else:
            stop = False
        if r <= tol * r_scale + floor_n and s <= tol * s_scale + rho * floor_n:
            converged = True
            break
        if stop:
            break
        new = opts.next_rho(k, rho, r, s, r_scale, s_scale)
        if new != rho:
            ops.admm_rescale(W, U2, rho / new)  # W = Z - U2 follows the rescaled U2
            ops.scale(U1, rho / new)
            rho = new
    return ops.get(Z), k, converged
