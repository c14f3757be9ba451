"""Choosing λ and the ADMM penalty from the data: the rules behind ``lam="auto"`` and the
default penalties of :func:`clisar.reconstruct`.

All quantities are for the unitary forward model ``A = P·F`` on the problem's data (after the
``dft`` convention is mapped to it, see :mod:`clisar.imaging.problem`), with N = R·C unknowns
and n_obs observed samples.

**λ_max** — the smallest λ whose minimiser is the zero image: ``max|A^H ψ(y)|`` with the loss's
residual map ψ (ℓ2: ψ(r) = r; LAD: r/|r|; Huber: r·min(1, δ/|r|)). ``lam_scale="max"`` gives λ
relative to it, so ``lam ≥ 1`` is the zero image for every loss.

**Noise scale σ_ψ** — the standard deviation of one pixel of ``A^H ψ(noise)``, the quantity the
ℓ1 term must hold below λ for noise not to enter the image:

* ℓ2: ``median|A^H y|/√ln 2`` — the robust (Rayleigh) scale of the back-projected data, which
  is noise at almost every pixel of a sparse scene; it sees the *total* noise power, impulses
  included, because back-projection sums many samples;
* LAD: ``√(n_obs/N)`` — pivotal: ψ has unit modulus whatever the noise, so no estimate is needed;
* Huber: ``σ̂·√(n_obs/N)``, σ̂ the robust residual scale (from a LAD pilot, or δ/1.5).

**The default λ** (``lam="auto"``) is ``0.8·√(ln N)·σ_ψ``: √(ln N)·σ_ψ is the universal threshold
(the largest modulus of N complex Gaussians of that scale), and 0.8 of it keeps weak scatterers
while noise-only pixels stay near zero. Measured on the default scene over 60-80 % missing pulses
and -30 to +10 dB Class A noise, it is within 0.5 dB (NMSE against the truth map) of the best
λ of a grid for each loss. OMP stops once no atom correlates above the noise: threshold
``√(ln N)·σ_ψ`` on ``max|A^H r|`` (the greedy counterpart of the lasso's optimality condition
``‖A^H(y − AX)‖_∞ ≤ λ``). ``lam="min_entropy"`` keeps the classic rule (solve over a λ sweep,
keep the sharpest image); entropy rewards over-sparse images, so it picks the largest λ offered.

**Penalty starts** — ℓ2, adaptive: ``ρ₀ = 2·λ/λ_max`` (floored at 0.01): the penalty that
balances the soft threshold λ/ρ against the data's scale, invariant to scaling y and λ together
and to the operator's scale. LAD: ``ρ₀ = 2/median|y_obs|`` (ρ carries the inverse data unit).
Huber: ``ρ₀ = δ/median|y_obs|`` (dimensionless, between the two).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["AUTO_FACTOR", "OMP_FACTOR", "AUTO_FLOOR", "lam_max", "noise_scale", "auto_lam", "initial_rho", "residual_scale"]

#: λ = AUTO_FACTOR·√(ln N)·σ_ψ for the lasso family (every loss).
AUTO_FACTOR = 0.8
#: OMP's stopping threshold on max|A^H r|, in units of √(ln N)·σ_ψ.
OMP_FACTOR = 1.0
#: the automatic λ never goes below this fraction of λ_max (noise-free data, whose σ_ψ can be
#: zero when most pixels of A^H y are: λ = 0 would give the least-squares image, not a sparse one)
AUTO_FLOOR = 1e-3
#: the lower end of the adaptive ℓ2 start, in units of λ/λ_max (λ = 0 has no scale of its own)
_MIN_LAM_REL = 0.005


def _adjoint(y, d) -> np.ndarray:
    return np.fft.ifft2(np.where(d, y, 0).astype(np.complex128), norm="ortho")


def psi(res: np.ndarray, loss: str, delta: float | None = None) -> np.ndarray:
    """The loss's residual map ψ (the gradient of the loss, a subgradient for LAD)."""
    if loss == "l2":
        return res
    mag = np.abs(res)
    with np.errstate(divide="ignore", invalid="ignore"):
        if loss == "lad":
            return np.where(mag > 0, res / mag, 0)
        return res * np.minimum(1.0, delta / np.maximum(mag, 1e-300))


def lam_max(y, d, loss: str, delta: float | None = None) -> float:
    """max|A^H ψ(y)|: the zero image minimises the problem for every λ at or above it."""
    return float(np.abs(_adjoint(psi(np.where(d, y, 0), loss, delta), d)).max())


def residual_scale(res_obs: np.ndarray) -> float:
    """Robust scale of complex residuals: median|r|/√ln 2 (σ of a circular Gaussian, where the
    impulses of Class A noise, a minority of the samples, do not move the median)."""
    return float(np.median(np.abs(res_obs))) / math.sqrt(math.log(2.0))


def noise_scale(y, d, loss: str, sigma_r: float | None = None, *, aty_abs: np.ndarray | None = None) -> float:
    """σ_ψ of the module docstring; ``sigma_r``: the residual scale for Huber; ``aty_abs``:
    |A^H y| when the caller has it (the l2 rule reads its median)."""
    n, n_obs = d.size, int(d.sum())
    if loss == "l2":
        mag = np.abs(_adjoint(y, d)) if aty_abs is None else aty_abs
        return float(np.median(mag)) / math.sqrt(math.log(2.0))
    unit = math.sqrt(n_obs / n)
    return unit if loss == "lad" else float(sigma_r) * unit


def auto_lam(scale_psi: float, n: int, factor: float = AUTO_FACTOR) -> float:
    """factor·√(ln N)·σ_ψ."""
    return factor * math.sqrt(math.log(max(n, 2))) * scale_psi


def initial_rho(loss: str, y, d, *, lam_rel: float = 0.0, delta: float | None = None) -> float:
    """The adaptive rule's starting penalty (module docstring), in the data's units."""
    if loss == "l2":
        return 2.0 * max(lam_rel, _MIN_LAM_REL)
    med = float(np.median(np.abs(y[d])))
    if not med > 0:  # more than half the observed samples are exactly zero
        med = float(np.abs(y[d]).mean()) or 1.0
    return 2.0 / med if loss == "lad" else float(delta) / med
