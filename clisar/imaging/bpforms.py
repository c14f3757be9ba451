"""Back-projection's forms behind one call: ``"exact"`` (the direct sum over frequencies,
:mod:`.backprojection`, O(pixels × pulses × frequencies)), ``"interpolated"`` (range-compressed,
:mod:`.fastbp`, O(pixels × pulses)) and ``"factorized"`` (sub-apertures merged in log₂ stages,
:mod:`.ffbp`), with ``"auto"``: the interpolated form where its stated error
(:func:`~.fastbp.interpolation_error`) is below :data:`~.fastbp.AUTO_MAX_ERROR` and the frequencies
are uniform, else the exact one.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any

import numpy as np

from ..constants import C_M_S
from ..errors import ClisarValueError
from . import backprojection as _bp
from . import fastbp as _fast

if TYPE_CHECKING:
    from ..geometry import CPIGeometry

__all__ = ["FORMS", "Backprojection", "backproject"]

FORMS = ("auto", "exact", "interpolated", "factorized")


@dataclasses.dataclass(frozen=True)
class Backprojection:
    """A back-projection form and its settings: ``form`` one of :data:`FORMS`; ``oversample``
    and ``kernel`` the range profiles' oversampling and interpolation kernel (interpolated and
    factorized forms; :mod:`.fastbp`)."""

    form: str = "auto"
    oversample: float = _fast.DEFAULT_OVERSAMPLE
    kernel: str = _fast.DEFAULT_KERNEL

    def __post_init__(self):
        if self.form not in FORMS:
            raise ClisarValueError(f"backprojection: expected one of {', '.join(repr(f) for f in FORMS)}, got "
                                   f"{self.form!r}")
        try:
            _fast.check_options(self.oversample, self.kernel)
        except ClisarValueError as e:
            raise ClisarValueError(f"backprojection_{e}") from None
        if self.form == "factorized":
            if float(self.oversample) != int(self.oversample):
                raise ClisarValueError(f"backprojection_oversample: the factorized form takes a whole oversampling "
                                       f"factor (its profiles are FFTs of oversample·M points), got {self.oversample!r}")
            if self.kernel != "cubic":
                raise ClisarValueError(f"backprojection_kernel: the factorized form interpolates its range profiles "
                                       f"with the cubic kernel (its sub-images with their own least-squares "
                                       f"interpolator), got {self.kernel!r}")

    def resolve(self, geometry: CPIGeometry) -> str:
        """The concrete form for ``geometry``'s frequencies: "exact", "interpolated" or
        "factorized" (the fast forms need uniform frequencies: refused by name otherwise)."""
        uniform = _fast.uniform_step(2.0 * np.asarray(geometry.freqs_hz, np.float64) / C_M_S) is not None
        if self.form == "auto":
            ok = uniform and _fast.interpolation_error(self.oversample, self.kernel) <= _fast.AUTO_MAX_ERROR
            return "interpolated" if ok else "exact"
        if self.form != "exact" and not uniform:
            raise ClisarValueError(f"backprojection: the {self.form} form needs uniformly spaced frequencies (its range "
                                   f"profiles are FFTs), and geometry.freqs_hz are not; use backprojection='exact'")
        return self.form

    def error(self, geometry: CPIGeometry) -> float:
        """The resolved form's stated relative error against exact back-projection (0 for exact;
        the interpolation's for the interpolated form; the factorized form's stated bound)."""
        form = self.resolve(geometry)
        if form == "exact":
            return 0.0
        if form == "interpolated":
            return _fast.interpolation_error(self.oversample, self.kernel)
        from . import ffbp as _ff

        return float(_ff.STATED_ERROR)

    def fast_enough(self, geometry: CPIGeometry) -> bool:
        """Whether the resolved form is accurate enough to serve as a sparse solver's adjoint:
        its stated error at most :data:`~.fastbp.AUTO_MAX_ERROR` (exact and the default
        interpolated form are; the factorized form, −30 dB, is not)."""
        return self.error(geometry) <= _fast.AUTO_MAX_ERROR


def backproject(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                form: Backprojection | None = None, engine: str = "opencl", device: Any = None,
                precision: str = "single", weights: np.ndarray | None = None, fft: str = "auto") -> np.ndarray:
    """The back-projection image (R, C) complex128 of ``data`` by ``form`` (default: "auto"), on
    the OpenCL device (``engine="opencl"``) or by the NumPy twin of that form."""
    bp = form or Backprojection()
    which = bp.resolve(geometry)
    numpy = engine == "numpy"
    if which == "exact":
        if numpy:
            return _bp.backproject_numpy(data, mask, geometry, grid_m, weights=weights)
        return _bp.backproject_device(data, mask, geometry, grid_m, device=device, precision=precision, weights=weights)
    opts = dict(weights=weights, oversample=bp.oversample, kernel=bp.kernel)
    if which == "interpolated":
        if numpy:
            return _fast.backproject_interpolated_numpy(data, mask, geometry, grid_m, **opts)
        return _fast.backproject_interpolated_device(data, mask, geometry, grid_m, device=device, precision=precision,
                                                     fft=fft, **opts)
    from . import ffbp as _ff

    opts = dict(weights=weights, oversample=int(bp.oversample))
    if numpy:
        return _ff.factorized_numpy(data, mask, geometry, grid_m, **opts)
    return _ff.factorized_device(data, mask, geometry, grid_m, device=device, precision=precision, **opts)
