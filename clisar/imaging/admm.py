"""ADMM with a fixed penalty (``"admm"``) and with an adaptive penalty (``"iadmm"``), ℓ2 loss.

Problem: ``min_X ½‖P·F(X) − y‖² + λ‖X‖₁`` (complex modulus), split as X = Z with the scaled
dual U (docs/methods.md). One iteration, penalty ρ (the papers' δ), over-relaxation α:

    X ← F^H[(P⊙y + ρ·F(Z − U)) / (P + ρ)]      closed form: A^H A is diagonal in Fourier
    H ← αX + (1 − α)Z                            over-relaxation (α = 1: plain ADMM)
    Z ← soft(H + U, λ/ρ)                         complex soft threshold
    U ← U + H − Z

Stopping (Boyd et al. 2011, §3.3.1): primal ``r = ‖X − Z‖``, dual ``s = ρ‖Z − Z_prev‖``;
stop when ``r ≤ tol·max(‖X‖, ‖Z‖) + a`` and ``s ≤ tol·ρ‖U‖ + a`` with the absolute floor
``a = 1e-3·tol·‖A^H y‖``. The returned image is Z (exactly sparse).

Penalty rules (:class:`AdmmOptions`; the starting penalty is resolved by the caller):

* ``"fixed"`` (``admm``): ρ = δ throughout, α = 1 — the textbook method.
* ``"adaptive"`` (``iadmm``, the default): a scale-invariant start ρ₀ = 2·λ/max|A^H y| (for the
  unitary operator; 2·L·λ/max|A^H y| with L = ‖A‖² in general), over-relaxation α = 1.6, and
  a three-case guard on the *relative* residuals ``r/max(‖X‖, ‖Z‖)`` and ``s/(ρ‖U‖)`` (the two
  halves of the stopping rule): ρ ← τρ when the first exceeds μ = 100 times the second, ρ ← ρ/τ
  in the opposite case, else unchanged, for the first 100 iterations, then frozen. Once, at
  iteration 10, ρ is raised to at least ``f·(1 − |S|/n_obs)`` (f the observed fraction, |S| the
  support of Z so far): for a sparse, well-separated support the restricted problem's best
  fixed penalty, which a small λ would otherwise start far below.
* ``"residual_balancing"``: the classic rule (He, Yang & Wang 2000; Boyd §3.4.1): ρ₀ = 1,
  α = 1, the same three cases on the absolute residuals with μ = 10, τ = 2.

On every change the scaled dual is rescaled ``U ← U·ρ_old/ρ_new``; freezing after finitely many
iterations makes the scheme an ordinary fixed-penalty ADMM from then on, so it converges.
Scaled ADMM with a quadratic loss is invariant to scaling y and λ together, and the adaptive
start makes the iterates invariant to the operator's scale too (the unnormalised DFT of the
paper's formulation has L = R·C).

Both engines run the same iteration: :func:`solve_numpy` (complex128, NumPy FFTs, written
directly from the formulas above) and :func:`solve_device` (two FFTs through the provider and
two fused kernels per iteration; one extra pass only on iterations where ρ changes).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import ClisarValueError

__all__ = ["PENALTIES", "AdmmOptions", "solve_numpy", "solve_device"]


PENALTIES = ("fixed", "adaptive", "residual_balancing")


@dataclasses.dataclass(frozen=True)
class AdmmOptions:
    """Penalty settings of one solve, in the solver's units. ``adaptive=False`` keeps ρ = ``rho``."""

    rho: float = 1.0
    adaptive: bool = False
    mu: float = 10.0
    tau: float = 2.0
    adapt_every: int = 1
    freeze_after: int = 100
    rho_min: float = 1e-9
    rho_max: float = 1e9
    balance: str = "absolute"
    alpha: float = 1.0
    support_floor_at: int = 0

    def __post_init__(self):
        for name in ("rho", "rho_min", "rho_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v > 0):
                raise ClisarValueError(f"{name}: expected a finite penalty > 0, got {v!r}")
        if not (math.isfinite(self.mu) and self.mu >= 1):
            raise ClisarValueError(f"mu: expected a residual ratio >= 1, got {self.mu!r}")
        if not (math.isfinite(self.tau) and self.tau > 1):
            raise ClisarValueError(f"tau: expected a penalty factor > 1, got {self.tau!r}")
        if isinstance(self.adapt_every, bool) or not isinstance(self.adapt_every, (int, np.integer)) or self.adapt_every < 1:
            raise ClisarValueError(f"adapt_every: expected a positive integer (iterations between penalty updates), got {self.adapt_every!r}")
        if isinstance(self.freeze_after, bool) or not isinstance(self.freeze_after, (int, np.integer)) or self.freeze_after < 0:
            raise ClisarValueError(f"freeze_after: expected a non-negative integer (iterations), got {self.freeze_after!r}")
        if self.balance not in ("absolute", "relative"):
            raise ClisarValueError(f"balance: expected 'absolute' or 'relative', got {self.balance!r}")
        if isinstance(self.support_floor_at, bool) or not isinstance(self.support_floor_at, (int, np.integer)) or self.support_floor_at < 0:
            raise ClisarValueError(f"support_floor_at: expected a non-negative integer (iteration; 0: never), got {self.support_floor_at!r}")
        if isinstance(self.alpha, bool) or not (isinstance(self.alpha, (int, float, np.floating, np.integer)) and 0 < self.alpha < 2):
            raise ClisarValueError(f"alpha: expected an over-relaxation factor in (0, 2) (1: none), got {self.alpha!r}")

    def next_rho(self, k: int, rho: float, r: float, s: float, r_scale: float = 1.0, s_scale: float = 1.0,
                 floor: float = 0.0) -> float:
        """Penalty for iteration k+1 after iteration k (1-based) with residuals r, s; the
        relative form divides them by ``r_scale`` (the primal test's scale, e.g. max(‖X‖, ‖Z‖))
        and ``s_scale`` (the dual test's, ρ‖U‖). At iteration ``support_floor_at`` the penalty is
        raised to at least ``floor`` instead (the support's curvature, see :func:`support_floor`)."""
        if not self.adaptive or k > self.freeze_after:
            return rho
        if k == self.support_floor_at:
            return min(max(rho, floor), self.rho_max)
        if k % self.adapt_every:
            return rho
        if self.balance == "relative":
            r = r / max(r_scale, 1e-300)
            s = s / max(s_scale, 1e-300)
        if r > self.mu * s:
            return min(rho * self.tau, self.rho_max)
        if s > self.mu * r:
            return max(rho / self.tau, self.rho_min)
        return rho

    @staticmethod
    def support_floor(nnz: float, n_obs: int, n: int) -> float:
        """``f·(1 − |S|/n_obs)`` with f = n_obs/N the observed fraction and |S| = nnz(Z): about
        the geometric mean of the extreme eigenvalues of A_S^H A_S for an incoherent support S —
        the best fixed penalty of the problem restricted to S — floored at 2 % of f."""
        return (n_obs / n) * max(1.0 - nnz / max(n_obs, 1), 0.02)

    def scaled(self, factor: float) -> "AdmmOptions":
        """The same rule for a problem whose penalty unit is ``factor`` times smaller (ρ·factor)."""
        return dataclasses.replace(self, rho=self.rho * factor, rho_min=self.rho_min * factor, rho_max=self.rho_max * factor)


# ---------------------------------------------------------------------------------------------
# NumPy reference
# ---------------------------------------------------------------------------------------------
def reference_rule(opts: AdmmOptions, k, rho, r, s, r_scale, s_scale) -> float:
    """The three-case rule of the NumPy references (ℓ2 and robust), written out here
    independently of :meth:`AdmmOptions.next_rho`, which the device solvers use."""
    if not opts.adaptive or k > opts.freeze_after or k % opts.adapt_every:
        return rho
    if opts.balance == "relative":
        r, s = r / max(r_scale, 1e-300), s / max(s_scale, 1e-300)
    if r > opts.mu * s:
        return min(rho * opts.tau, opts.rho_max)
    if s > opts.mu * r:
        return max(rho / opts.tau, opts.rho_min)
    return rho


def solve_numpy(y, d, lam, opts: AdmmOptions, *, max_iter, tol, truth=None, recorder=None):
    """Reference ADMM on the unshifted grid, complex128.

    ``y`` (R, C) data on the DFT grid, ``d`` (R, C) bool mask, ``lam`` absolute λ.
    Returns (Z, iterations, converged).
    """
    y = np.where(d, y, 0).astype(np.complex128)
    dm = d.astype(np.float64)
    x = np.zeros_like(y)
    z = np.zeros_like(y)
    u = np.zeros_like(y)
    floor = 1e-3 * tol * np.linalg.norm(np.fft.ifft2(y, norm="ortho"))
    tnorm2 = None if truth is None else float(np.sum(np.abs(truth) ** 2))
    rho = float(opts.rho)
    converged = False
    k = 0
    for k in range(1, max_iter + 1):
        x = np.fft.ifft2((dm * y + rho * np.fft.fft2(z - u, norm="ortho")) / (dm + rho), norm="ortho")
        v = opts.alpha * x + (1 - opts.alpha) * z + u
        mag = np.abs(v)
        thr = lam / rho
        with np.errstate(divide="ignore", invalid="ignore"):
            z_new = np.where(mag > thr, v * (1 - thr / mag), 0)
        u = v - z_new
        r = np.linalg.norm(x - z_new)
        s = rho * np.linalg.norm(z_new - z)
        z = z_new
        if recorder is not None:
            fx = np.fft.fft2(x, norm="ortho")
            obj = 0.5 * np.sum(np.abs(np.where(d, fx - y, 0)) ** 2) + lam * np.abs(x).sum()
            nm = math.nan if tnorm2 is None else float(np.sum(np.abs(z - truth) ** 2) / tnorm2)
            stop = recorder.add(k, objective=obj, primal_residual=r, dual_residual=s, penalty=rho, nmse=nm)
        else:
            stop = False
        eps_pri = tol * max(np.linalg.norm(x), np.linalg.norm(z)) + floor
        eps_dual = tol * rho * np.linalg.norm(u) + floor
        if r <= eps_pri and s <= eps_dual:
            converged = True
            break
        if stop:
            break
        if opts.adaptive and k == opts.support_floor_at and k <= opts.freeze_after:
            n_obs = int(d.sum())
            new = min(max(rho, n_obs / d.size * max(1 - np.count_nonzero(z) / n_obs, 0.02)), opts.rho_max)
        else:
            new = reference_rule(opts, k, rho, r, s, max(np.linalg.norm(x), np.linalg.norm(z)), rho * np.linalg.norm(u))
        if new != rho:
            u = u * (rho / new)
            rho = new
    return z, k, converged


# ---------------------------------------------------------------------------------------------
# device
# ---------------------------------------------------------------------------------------------
def solve_device(ops, y_n, d, lam_n, opts: AdmmOptions, *, max_iter, tol, floor_n, truth_n=None,
                 recorder=None, scale=1.0):
    """ADMM on the device with data normalised by ``scale`` (``y_n = y/scale``, ``lam_n = λ/scale``).

    ``ops``: a :class:`~clisar.imaging.problem.DeviceOps`. Histories are recorded in the caller's
    units. Returns (Z_n, iterations, converged) with Z_n in normalised units (host array).
    """
    Y = ops.to_device(y_n.astype(ops.dtype))
    D = ops.to_device(d.astype(np.uint8))
    T = None if truth_n is None else ops.to_device(truth_n.astype(ops.dtype))
    tnorm2 = None if truth_n is None else float(np.sum(np.abs(truth_n.astype(np.complex128)) ** 2))
    W, Z, U = ops.zeros(), ops.zeros(), ops.zeros()
    n_obs, n_all = int(d.sum()), int(d.size)
    rho = float(opts.rho)
    converged = False
    k = 0
    s2 = scale * scale
    for k in range(1, max_iter + 1):
        c1 = 1.0 / (1.0 + rho)
        c2 = rho / (1.0 + rho)
        ops.fourier_update(W, Y, D, c1, c2, 1.0, slot=0)
        ops.plan.inverse(W)
        ops.admm_shrink(W, Z, U, T, lam_n / rho, opts.alpha, slot=1)
        fs, ss = ops.sums(0, 1)
        r = math.sqrt(ss[0])
        s = rho * math.sqrt(ss[1])
        nx, nz, nu = math.sqrt(ss[2]), math.sqrt(ss[3]), math.sqrt(ss[4])
        if recorder is not None:
            obj = 0.5 * c2 * c2 * fs[0] + lam_n * ss[5]
            nm = math.nan if tnorm2 is None else ss[6] / tnorm2
            stop = recorder.add(k, objective=obj * s2, primal_residual=r * scale, dual_residual=s * scale,
                                penalty=rho, nmse=nm)
        else:
            stop = False
        if r <= tol * max(nx, nz) + floor_n and s <= tol * rho * nu + floor_n:
            converged = True
            break
        if stop:
            break
        new = opts.next_rho(k, rho, r, s, max(nx, nz), rho * nu, opts.support_floor(ss[7], n_obs, n_all))
        if new != rho:
            ops.admm_rescale(W, U, rho / new)
            rho = new
        ops.plan.forward(W)
    return ops.get(Z), k, converged
