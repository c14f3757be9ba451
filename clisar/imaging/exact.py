"""Sparse imaging on the exact geometry: the echo engine as the forward operator and
back-projection as its adjoint (the solvers, FISTA and ADMM, are :mod:`.linear`'s).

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

The back-projection takes the form ``form`` resolves to (:mod:`.bpforms`). With the exact form,
one product AᴴA·x costs one echo (K = pixels; the NUFFT method for uniform frequencies) and one
direct back-projection (O(M·N) per pixel). With the interpolated form (the default where it is
within 1e-3), Aᴴ is the range-compressed back-projection and A its exact transpose, the pixels
added into each pulse's oversampled profile with the same taps and carrier, then one FFT per
pulse (:func:`~.fastbp.project_interpolated_device`). The pair is then adjoint to rounding, A
equals the echo engine's sum to the form's stated error, and a product costs O(pixels × pulses).
With the factorized form, A stays the echo engine. Either way it costs more than the
range-Doppler model (two FFTs) or the polar one (two FFTs of twice the grid, :mod:`.polar`): the
price of the exact model.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from . import backprojection as _bp
from . import fastbp as _fast
from .bpforms import Backprojection, backproject

if TYPE_CHECKING:
    from ..geometry import CPIGeometry

__all__ = ["ExactOperator"]


class ExactOperator:
    """A and Aᴴ of the module docstring for one (data shape, mask, geometry, grid, device)."""

    def __init__(self, shape: tuple, mask: np.ndarray, geometry: CPIGeometry, grid_m: tuple | None, *,
                 device: Any = None, precision: str = "single", form: Backprojection | None = None,
                 fft: str = "auto"):
        m, n = shape
        self.form, self.fft = form or Backprojection(), fft
        self.which = self.form.resolve(geometry)
        self.d = _bp.observed(shape, mask, geometry)
        self.geometry, self.device, self.precision = geometry, device, precision
        self.rax, self.xax = _bp.image_grid(geometry, grid_m)
        self.offsets_m = _bp.pixel_offsets_m(geometry, self.rax, self.xax)
        self.pulses = self.d.any(axis=0)
        self.count = int(np.count_nonzero(self.d))
        self.n_samples = m * n
        self.scale = 1.0 / math.sqrt(m * n)
        self.image_shape = (self.rax.size, self.xax.size)
        self._norm2: dict = {}

    def forward(self, x: np.ndarray) -> np.ndarray:
        """(M, N) complex128: A·x for pixel amplitudes x (R, C): the echo engine, or with the
        interpolated adjoint its exact transpose (:func:`~.fastbp.project_interpolated_device`)."""
        from ..echo import echo_from_poses

        g = self.geometry
        if self.which == "interpolated":
            s = _fast.project_interpolated_device(x, g, (self.rax, self.xax), self.pulses, device=self.device,
                                                  precision=self.precision, oversample=self.form.oversample,
                                                  kernel=self.form.kernel, fft=self.fft)
            return self.scale * np.where(self.d, s, 0)
        s = echo_from_poses(self.offsets_m, np.asarray(x, np.complex128).ravel(), g.freqs_hz, g.los_m, g.rotations,
                            compensate=True, pulse_mask=self.pulses, precision=self.precision, device=self.device)
        return self.scale * np.where(self.d, s.astype(np.complex128), 0)

    def adjoint(self, s: np.ndarray) -> np.ndarray:
        """(R, C) complex128: Aᴴ·s (back-projection, un-normalised)."""
        img = backproject(s, self.d, self.geometry, (self.rax, self.xax), form=self.form, device=self.device,
                          precision=self.precision, fft=self.fft)
        return self.scale * self.count * img

    def normal(self, x: np.ndarray) -> np.ndarray:
        """(R, C) complex128: AᴴA·x (an echo, then a back-projection)."""
        return self.adjoint(self.forward(x))

    def norm2(self, iterations: int = 20, seed: int = 0) -> float:
        """An upper estimate of ‖A‖² (:func:`~.linear.power_norm2` on AᴴA), computed once per
        (iterations, seed): the problem and the solver both ask for it, and each estimate costs
        ``iterations`` products AᴴA·x."""
        key = (iterations, seed)
        if key not in self._norm2:
            from .linear import power_norm2

            self._norm2[key] = power_norm2(self.normal, self.image_shape, iterations, seed)
        return self._norm2[key]
