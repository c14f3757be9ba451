"""Sparse imaging on the exact geometry: FISTA with the echo engine as the forward operator and
back-projection as its adjoint.

The range-Doppler model behind omp/admm/iadmm/fista (a 2-D DFT) assumes no migration. On the
exact model a pixel p of the image grid is a point scatterer at ``r·û_r + x·û_x`` in the body
frame (docs/numerics.md §7), and

    A·X = (1/√(M·N)) · mask ⊙ echo_from_poses(pixels, X, ...)        (the echo engine)
    Aᴴ·S = (1/√(M·N)) · Σ_{observed} S·exp(+j·4π·f_m·ΔR_n(p)/c)         (back-projection)

so ``min_X ½‖A·X − y‖² + λ‖X‖₁`` is the sparse problem on every pixel's true range history. The
1/√(M·N) makes A the unitary masked DFT where the range-Doppler model holds, so λ, the noise
rule and the images keep their range-Doppler meaning. The step is 1/L with L an upper estimate
of ‖A‖² from power iterations (1 for the DFT; larger where migration correlates the pixels'
responses: 2.2 on a 2° turntable of 48 × 40 samples).

One iteration costs one echo (K = pixels; the NUFFT method for uniform frequencies) and one
back-projection (O(M·N) per pixel): far more than a range-Doppler FISTA iteration (two FFTs), the
price of an exact model.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from . import backprojection as _bp
from . import rules as _rules

if TYPE_CHECKING:
    from ..geometry import CPIGeometry

__all__ = ["ExactOperator", "fista"]


class ExactOperator:
    """A and Aᴴ of the module docstring for one (data shape, mask, geometry, grid, device)."""

    def __init__(self, shape: tuple, mask: np.ndarray, geometry: CPIGeometry, grid_m: tuple | None, *,
                 device: Any = None, precision: str = "single"):
        m, n = shape
        self.d = _bp.observed(shape, mask, geometry)
        self.geometry, self.device, self.precision = geometry, device, precision
        self.rax, self.xax = _bp.image_grid(geometry, grid_m)
        self.offsets_m = _bp.pixel_offsets_m(geometry, self.rax, self.xax)
        self.pulses = self.d.any(axis=0)
        self.count = int(np.count_nonzero(self.d))
        self.scale = 1.0 / math.sqrt(m * n)
        self.image_shape = (self.rax.size, self.xax.size)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """(M, N) complex128: A·x for pixel amplitudes x (R, C)."""
        from ..echo import echo_from_poses

        g = self.geometry
        s = echo_from_poses(self.offsets_m, np.asarray(x, np.complex128).ravel(), g.freqs_hz, g.los_m, g.rotations,
                            compensate=True, pulse_mask=self.pulses, precision=self.precision, device=self.device)
        return self.scale * np.where(self.d, s.astype(np.complex128), 0)

    def adjoint(self, s: np.ndarray) -> np.ndarray:
        """(R, C) complex128: Aᴴ·s (back-projection, un-normalised)."""
        img = _bp.backproject_device(s, self.d, self.geometry, (self.rax, self.xax), device=self.device,
                                     precision=self.precision)
        return self.scale * self.count * img

    def norm2(self, iterations: int = 20, seed: int = 0) -> float:
        """An upper estimate of ‖A‖²: power iteration on AᴴA from a random start, plus 10 %
        (the iteration approaches the top eigenvalue from below; FISTA needs a step ≤ 1/‖A‖²)."""
        rng = np.random.default_rng(seed)
        v = rng.standard_normal(self.image_shape) + 1j * rng.standard_normal(self.image_shape)
        lam = 0.0
        for _ in range(iterations):
            v /= np.linalg.norm(v)
            w = self.adjoint(self.forward(v))
            lam = float(np.vdot(v, w).real)
            v = w
        return 1.1 * max(lam, 1e-30)


def fista(op: ExactOperator, y: np.ndarray, lam: float | str, *, max_iter: int, tol: float, truth=None,
          recorder=None) -> dict:
    """FISTA on the exact model. ``lam``: "auto" (the range-Doppler noise rule on Aᴴy) or
    λ/λ_max. Returns {image (R, C) complex128, iterations, converged, lam, lam_rel, objective}."""
    y = np.where(op.d, np.asarray(y, np.complex128), 0)
    aty = op.adjoint(y)
    lmax = float(np.abs(aty).max())
    if lmax == 0.0:
        return {"image": np.zeros(op.image_shape, np.complex128), "iterations": 0, "converged": True, "lam": 0.0,
                "lam_rel": 0.0, "objective": 0.0}
    if lam == "auto":
        sigma = float(np.median(np.abs(aty))) / math.sqrt(math.log(2.0))
        lam_abs = max(_rules.auto_lam(sigma, aty.size, _rules.AUTO_FACTOR), _rules.AUTO_FLOOR * lmax)
    else:
        lam_abs = float(lam) * lmax
    step = 1.0 / op.norm2()
    x = np.zeros(op.image_shape, np.complex128)
    v = x.copy()
    t = 1.0
    tnorm2 = None if truth is None else float(np.sum(np.abs(truth) ** 2))
    converged, k = False, 0
    for k in range(1, max_iter + 1):
        r = op.forward(v) - y
        g = v - step * op.adjoint(r)
        mag = np.abs(g)
        thr = step * lam_abs
        with np.errstate(divide="ignore", invalid="ignore"):
            x_new = np.where(mag > thr, g * (1 - thr / mag), 0)
        t_new = 0.5 * (1 + math.sqrt(1 + 4 * t * t))
        v = x_new + ((t - 1) / t_new) * (x_new - x)
        change = float(np.linalg.norm(x_new - x))
        x, t = x_new, t_new
        if recorder is not None:
            nm = math.nan if tnorm2 is None else float(np.sum(np.abs(x - truth) ** 2) / tnorm2)
            obj_v = 0.5 * float(np.sum(np.abs(r) ** 2)) + lam_abs * float(np.abs(v).sum())
            if recorder.add(k, objective=obj_v, primal_residual=change, penalty=step, nmse=nm):
                break
        if change <= tol * float(np.linalg.norm(x)) + 1e-3 * tol * lmax:
            converged = True
            break
    res = op.forward(x) - y
    objective = 0.5 * float(np.sum(np.abs(res) ** 2)) + lam_abs * float(np.abs(x).sum())
    return {"image": x, "iterations": k, "converged": converged, "lam": lam_abs, "lam_rel": lam_abs / lmax,
            "objective": objective}
