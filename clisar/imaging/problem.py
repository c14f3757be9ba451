"""The shared forward model, the result type and the device workspace of every imaging method.

Forward model (docs/numerics.md §3). The image X is an R × C grid (R = upsample·M range bins,
C = upsample·N cross-range bins). The data are the samples of its unitary 2-D DFT
``F(X) = numpy.fft.fft2(X, norm="ortho")`` at rows 0..M-1 and columns 0..N-1 where ``mask`` is
true: ``y = P·F(X)``. ``A = P·F`` has ``‖A‖ = 1`` and ``A^H A = F^H diag(P) F``.

Orientation of every returned image: **rows = range bins, columns = cross-range (Doppler)
bins**, ``fftshift``-ed, so row ``i`` is range bin ``i − R//2`` and column ``j`` cross-range bin
``j − C//2`` (bin 0 at index R//2, C//2; for odd sizes too). A point target whose echo is
``exp(-j·2π·(m·p/R + n·q/C))`` (range delay growing with p, per-pulse phase step ``-2π·q/C``)
lands on bin (p, q). With the echo convention ``exp(-j·4π·f·ΔR/c)`` positive p is a larger
range; on the native grid one range bin is ``c/(2B)`` and one cross-range bin is
``λc·PRF/(2N|Ω_eff|)``, halved on the ``upsample=2`` grid.

Separable form. When every range row is observed on every observed pulse (a per-pulse mask on
the native range grid), ``P = 1 ⊗ p`` and ``A^H A = I ⊗ (F_c^H diag(p) F_c)``: the range
transform cancels out of every solver iteration. The device solvers then work on the
range-compressed data ``ỹ = F_r^H y`` (one 1-D inverse FFT over frequency, once) with 1-D FFTs
over the pulses only, which halves the FFT work and is exactly the same iteration.

DFT convention. ``dft="unnormalised"`` states the problem with the unnormalised DFT of the
paper's formulation, ``F_u = g·F`` with ``g = √(R·C)`` (so ‖A‖² = R·C): ``y = P·F_u(X)``. It is
the same family of problems in the same image variable X, ``½‖P·F_u(X) − y‖² + λ‖X‖₁ =
g²·(½‖P·F(X) − y/g‖² + (λ/g²)‖X‖₁)``, so the solvers always run the unitary form on ``y/g``
(``Problem.y``) and the caller's λ and ρ are mapped (λ/g², ρ/g² for the ℓ2 loss); images,
objectives and penalties are reported back in the stated convention.

Internally the solvers work on the unshifted grid (bin 0 at index 0) and on data divided by
``scale = max|A^H y|``, so every quantity is O(1) whatever the data's units (the scaled ADMM,
FISTA and OMP iterations are invariant under this scaling); images and histories are reported
in the caller's units.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ClisarTypeError, ClisarValueError, PrecisionError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.image import AxesImage

    from .estimation import MotionEstimate

__all__ = ["Problem", "History", "ImagingResult", "Recorder", "prepare", "DeviceOps", "DFTS", "KERNEL_SETS"]


# ---------------------------------------------------------------------------------------------
# problem preparation
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Problem:
    """A validated imaging problem on the unshifted R × C grid.

    ``y``: (R, C) data placed on the DFT grid (zero where unobserved), working dtype.
    ``d``: (R, C) bool, observed samples. ``scale``: ``max|A^H y|`` (0 for all-zero data).
    ``truth``: (R, C) unshifted truth image in the working dtype, or None.
    ``separable``: the mask is per pulse on the native range grid; ``y_rc = F_r^H y`` (the
    range-compressed data, along axis 0) is then the data of the 1-D-over-pulses form.
    ``gain``: g of the DFT convention (1 unitary, √(R·C) unnormalised); ``y`` holds the data
    divided by it, so every solver sees the unitary problem.
    """

    y: np.ndarray
    d: np.ndarray
    data_shape: tuple
    image_shape: tuple
    dtype: np.dtype
    scale: float
    aty_norm: float
    truth: np.ndarray | None
    range_axis: np.ndarray
    cross_range_axis: np.ndarray
    axis_unit: str
    separable: bool = False
    gain: float = 1.0
    doppler_axis: np.ndarray | None = None
    #: |A^H y| (R, C) float64, kept for the noise rule (which reads its median)
    aty_abs: np.ndarray | None = None

    @property
    def y_rc(self) -> np.ndarray:
        return np.fft.ifft(self.y.astype(np.complex128), axis=0, norm="ortho").astype(self.dtype)

    @property
    def observed(self) -> int:
        return int(self.d.sum())

    def adjoint(self, y=None) -> np.ndarray:
        """A^H y on the unshifted grid, complex128 (NumPy)."""
        y = self.y if y is None else y
        return np.fft.ifft2(np.where(self.d, y, 0).astype(np.complex128), norm="ortho")


def sq_norm(a: np.ndarray) -> float:
    """‖a‖² as an elementwise sum: BLAS reductions (``np.linalg.norm``, ``np.vdot``) wake a
    thread pool that, on a busy machine or beside the OpenCL runtime's threads, costs
    milliseconds per call on arrays this small."""
    v = np.ascontiguousarray(a)
    if np.iscomplexobj(v):
        v = v.view(v.real.dtype)
    return float(np.sum(v * v, dtype=np.float64))


def _as_complex(name: str, value, dtype=None, check_finite=True) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.number)):
        raise ClisarTypeError(f"{name}: expected a complex (or real) numeric array, got dtype {a.dtype}")
    if dtype is None:
        dtype = np.complex64 if a.dtype in (np.complex64, np.float32, np.float16) else np.complex128
    a = a.astype(dtype, copy=False)
    if check_finite and not np.all(np.isfinite(a)):
        bad = np.unravel_index(int(np.flatnonzero(~np.isfinite(a).ravel())[0]), a.shape)
        raise ClisarValueError(f"{name}: expected finite values, got {a[bad]!r} at index {tuple(int(i) for i in bad)}")
    return a


def _axis(name: str, value, native: int, size: int, *, ascending: bool = True, unit: str = "m") -> np.ndarray:
    """Axis on the image grid from one given for the native (length ``native``) or the image
    (length ``size``) grid, uniformly spaced and fftshift-ordered, in the images' column (row)
    order: ascending for range and cross-range, descending for Doppler (``ascending=False``)."""
    a = np.asarray(value, dtype=np.float64)
    if a.ndim != 1 or a.size not in (native, size):
        raise ClisarValueError(f"{name}: expected a 1-D axis of length {native} (native grid) or {size} (image grid), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ClisarValueError(f"{name}: expected finite values in {unit}")
    if a.size == 1:
        if a.size == size:
            return a
        raise ClisarValueError(f"{name}: a 1-sample axis cannot be refined to {size} image bins; pass the image-grid axis (length {size})")
    step = (a[-1] - a[0]) / (a.size - 1)
    if not np.allclose(np.diff(a), step, rtol=1e-6, atol=1e-12 * max(1.0, abs(step))):
        raise ClisarValueError(f"{name}: expected a uniformly spaced axis, got steps from {np.diff(a).min():.6g} to {np.diff(a).max():.6g} {unit}")
    if (step > 0) != ascending:
        raise ClisarValueError(
            f"{name}: expected an axis {'ascending' if ascending else 'descending'} along the image's "
            f"{'rows' if name.startswith('range') else 'columns'}, got one that runs the other way (the mirror of the "
            "image: images come from inverse DFTs; use CPIGeometry's axes, or pass geometry=)")
    if a.size == size:
        return a
    centre = a[native // 2]  # bin 0 of an fftshift-ordered axis
    return centre + (np.arange(size) - size // 2) * (step * native / size)


DFTS = ("unitary", "unnormalised")


def prepare(data, mask, *, upsample=1, truth=None, precision=None, range_axis_m=None,
            cross_range_axis_m=None, separable=None, dft="unitary", doppler_axis_hz=None) -> Problem:
    """Validate the inputs of :func:`clisar.reconstruct` and build the :class:`Problem`."""
    if not isinstance(dft, str) or dft not in DFTS:
        raise ClisarValueError(f"dft: expected one of {', '.join(repr(o) for o in DFTS)}, got {dft!r}")
    if precision is not None and precision not in ("single", "double"):
        raise ClisarValueError(f"precision: expected 'single', 'double' or None (from the data's dtype), got {precision!r}")
    dtype = None if precision is None else (np.complex64 if precision == "single" else np.complex128)
    y = _as_complex("data", data, dtype, check_finite=False)
    if y.ndim != 2 or y.size == 0:
        raise ClisarValueError(f"data: expected a non-empty 2-D array (M frequencies x N pulses), got shape {y.shape}")
    m, n = y.shape
    from ..aperture import bool_mask

    mk = bool_mask(mask)
    if mk.shape == (n,):
        mk = np.broadcast_to(mk[None, :], (m, n))
    elif mk.shape != (m, n):
        raise ClisarValueError(f"mask: expected shape ({m}, {n}) like data, or ({n},) per pulse, got shape {mk.shape}")
    if not mk.any():
        raise ClisarValueError("mask: no observed samples (every entry is False); expected at least one True")
    bad = mk & ~np.isfinite(y)  # unobserved samples are ignored, whatever they hold
    if bad.any():
        at = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), y.shape)
        raise ClisarValueError(f"data: expected finite values on the observed samples, got {y[at]!r} at index "
                               f"{tuple(int(i) for i in at)}")
    if isinstance(upsample, bool) or not isinstance(upsample, (int, np.integer)) or upsample < 1:
        raise ClisarValueError(f"upsample: expected a positive integer (1: native grid, 2: super-resolution grid), got {upsample!r}")
    up = int(upsample)
    r, c = up * m, up * n
    gain = math.sqrt(r * c) if dft == "unnormalised" else 1.0
    yy = np.zeros((r, c), y.dtype)
    dd = np.zeros((r, c), bool)
    yy[:m, :n] = np.where(mk, y / gain if gain != 1.0 else y, 0)
    dd[:m, :n] = mk
    aty = np.fft.ifft2(yy.astype(np.complex128), norm="ortho")
    aty_abs = np.abs(aty)
    scale = float(aty_abs.max())
    t = None
    if truth is not None:
        tt = _as_complex("truth", truth, y.dtype)
        if tt.shape != (r, c):
            raise ClisarValueError(f"truth: expected the image grid's shape ({r}, {c}) (rows = range, columns = cross-range, fftshifted), got {tt.shape}")
        if not np.any(tt != 0):
            raise ClisarValueError("truth: all zero; NMSE against it is undefined (pass truth=None)")
        t = np.ascontiguousarray(np.fft.ifftshift(tt))
    if (range_axis_m is None) != (cross_range_axis_m is None):
        raise ClisarValueError("range_axis_m, cross_range_axis_m: pass both axes in metres, or neither (axes in bins)")
    if range_axis_m is None:
        ra = (np.arange(r) - r // 2) / up
        ca = (np.arange(c) - c // 2) / up
        unit = "bins"
    else:
        ra = _axis("range_axis_m", range_axis_m, m, r)
        ca = _axis("cross_range_axis_m", cross_range_axis_m, n, c)
        unit = "m"
    da = None if doppler_axis_hz is None else _axis("doppler_axis_hz", doppler_axis_hz, n, c, ascending=False, unit="Hz")
    can_separate = up == 1 and bool(np.all(mk == mk[:1]))
    if separable is None:
        separable = can_separate
    elif not isinstance(separable, (bool, np.bool_)):
        raise ClisarValueError(f"separable: expected None (automatic), True or False, got {separable!r}")
    elif separable and not can_separate:
        raise ClisarValueError("separable: True needs a per-pulse mask (every range row observed on each observed pulse) "
                               f"and upsample=1; got upsample={up} and a mask that varies along range; pass None or False")
    return Problem(y=yy, d=dd, data_shape=(m, n), image_shape=(r, c), dtype=np.dtype(y.dtype), scale=scale,
                   aty_norm=math.sqrt(sq_norm(aty)), truth=t, range_axis=ra, cross_range_axis=ca, axis_unit=unit,
                   separable=bool(separable), gain=gain, doppler_axis=da, aty_abs=aty_abs)


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class History:
    """Per-iteration record, one entry per iteration (arrays of equal length).

    ``objective``: ½‖A·X − y‖² + λ‖X‖₁ at the method's primary iterate (ADMM: X; FISTA: the
    extrapolated point V; OMP: ½‖residual‖², no λ term). ``primal_residual``: ADMM ‖X − Z‖,
    FISTA ‖X_k − X_{k−1}‖, OMP ‖residual‖. ``dual_residual``: ADMM ρ‖Z_k − Z_{k−1}‖, NaN
    elsewhere. ``penalty``: ADMM ρ (δ), FISTA the step (1), NaN for OMP. ``wall_s``: seconds
    from the start of the :func:`clisar.reconstruct` call to the end of each iteration, the clock
    of ``runtime_s`` (so the first entry includes the setup and the λ rule). ``nmse``:
    ‖X − truth‖²/‖truth‖² of the returned iterate (Z for ADMM) when a truth was given, else NaN.
    Units are the caller's data units.
    """

    objective: np.ndarray
    primal_residual: np.ndarray
    dual_residual: np.ndarray
    penalty: np.ndarray
    wall_s: np.ndarray
    nmse: np.ndarray

    def __len__(self) -> int:
        return int(self.objective.size)


class Recorder:
    """Collects history rows and drives the user's callback. ``units`` multiplies fields as
    they arrive (the solvers report the unitary form; a stated DFT convention rescales the
    objective and the penalty). ``t0``: the ``time.perf_counter()`` that ``wall_s`` counts from
    (default: now)."""

    FIELDS = ("objective", "primal_residual", "dual_residual", "penalty", "wall_s", "nmse")

    def __init__(self, callback=None, units=None, t0=None):
        self.rows = {f: [] for f in self.FIELDS}
        self.callback = callback
        self.units = units or {}
        self.t0 = time.perf_counter() if t0 is None else t0

    def add(self, iteration: int, **values) -> bool:
        """Record one iteration; True when the callback asks to stop."""
        values["wall_s"] = time.perf_counter() - self.t0
        for f in self.FIELDS:
            self.rows[f].append(float(values.get(f, math.nan)) * self.units.get(f, 1.0))
        if self.callback is not None:
            record = {"iteration": iteration, **{f: self.rows[f][-1] for f in self.FIELDS}}
            return bool(self.callback(record))
        return False

    def history(self) -> History:
        return History(**{f: np.asarray(self.rows[f], dtype=np.float64) for f in self.FIELDS})


@dataclasses.dataclass
class ImagingResult:
    """What :func:`clisar.reconstruct` returns, for every method.

    ``image``: (R, C) complex, rows = range, columns = cross-range, fftshifted (see
    :mod:`clisar.imaging.problem`). ``range_axis`` (R,), ``cross_range_axis`` (C,) in
    ``axis_unit`` ("m" when the caller passed metric axes, else "bins", fractional on an
    upsampled grid). ``lam``: the absolute λ used; ``lam_rel``: λ / max|A^H y|.
    ``objective``: the final ½‖A·image − y‖² + λ‖image‖₁, evaluated exactly on the host (NaN
    for rd; ½‖residual‖² for omp, whose λ is 0). ``nmse``: final ‖image − truth‖²/‖truth‖²
    (NaN without truth). ``runtime_s``: wall time of the whole call (``elapsed_s``, its former
    name, is a deprecated alias); ``setup_s``: the part spent on validation, plans, kernel
    builds, first-launch compiles and buffers. ``support``: OMP's atoms in the order
    chosen, as (row, column) of ``image`` (K, 2); None for the other methods. ``fft``: the
    provider used ("none" for the NumPy engine); ``device``: the device's description or "numpy".
    ``sweep``: for ``lam="min_entropy"``, one dict per λ tried (lam_rel, lam, entropy,
    iterations, converged, runtime_s), else None.

    How the result was made: ``loss`` ("l2", "lad", "huber"); ``lam_rule`` ("auto": the noise
    rule of :mod:`clisar.imaging.rules`, "min_entropy", or "given"); ``noise_scale``: σ_ψ, the
    noise scale the λ rule used (NaN when none was needed); ``huber_delta``: δ (NaN unless
    Huber); ``pilot_iterations``: iterations of the LAD pilot that set δ (0 without one);
    ``penalty``: the ADMM penalty rule ("fixed", "adaptive", "residual_balancing"; "" for
    other methods); ``dft``: the convention λ, ρ, objective and image are stated in;
    ``formation``: the image formation ("rd", "polar", or "backprojection" on the exact geometry);
    ``backprojection``: the form back-projection took there ("exact", "interpolated",
    "factorized"; "" for the other formations).
    ``motion``: the estimate of the motion-estimation stage (:class:`~.estimation.MotionEstimate`,
    None without one): the methods used, the residual range (N,) per pulse (metres when the axes
    are, else bins; relative to the CPI centre) and phase (N,) without its constant and linear
    terms (NaN for missing pulses), the stage's cost (within ``runtime_s``) and iterations, the
    entropy order and the image minimum entropy searched on. Its fields also read flat:
    ``range_alignment``, ``autofocus``, ``range_estimate_m``, ``phase_estimate_rad``,
    ``autofocus_s`` (``motion.runtime_s``), ``autofocus_iterations``, ``entropy_order`` and
    ``autofocus_image`` (``motion.searched_on``). For OMP,
    ``lam`` is the noise threshold on max|A^H r| and ``lam_rel`` it relative to max|A^H y|.
    """

    image: np.ndarray
    range_axis: np.ndarray
    cross_range_axis: np.ndarray
    axis_unit: str
    method: str
    engine: str
    fft: str
    lam: float
    lam_rel: float
    iterations: int
    converged: bool
    runtime_s: float
    setup_s: float
    objective: float
    nmse: float
    history: History
    support: np.ndarray | None = None
    sweep: list | None = None
    device: str = ""
    loss: str = "l2"
    lam_rule: str = "given"
    noise_scale: float = math.nan
    huber_delta: float = math.nan
    pilot_iterations: int = 0
    penalty: str = ""
    dft: str = "unitary"
    doppler_axis_hz: np.ndarray | None = None
    formation: str = "rd"
    motion: MotionEstimate | None = None
    backprojection: str = ""

    # the motion estimate's fields, read flat (as before they were grouped in ``motion``)
    @property
    def range_alignment(self) -> str:
        return "none" if self.motion is None else self.motion.range_alignment

    @property
    def autofocus(self) -> str:
        return "none" if self.motion is None else self.motion.autofocus

    @property
    def range_estimate_m(self) -> np.ndarray | None:
        return None if self.motion is None else self.motion.range_estimate_m

    @property
    def phase_estimate_rad(self) -> np.ndarray | None:
        return None if self.motion is None else self.motion.phase_estimate_rad

    @property
    def autofocus_s(self) -> float:
        return 0.0 if self.motion is None else self.motion.runtime_s

    @property
    def autofocus_iterations(self) -> int:
        return 0 if self.motion is None else self.motion.iterations

    @property
    def entropy_order(self) -> float:
        return 1.0 if self.motion is None else self.motion.entropy_order

    @property
    def autofocus_image(self) -> str:
        return "" if self.motion is None else self.motion.searched_on

    def __repr__(self) -> str:
        nmse = f", NMSE {self.nmse:.3g}" if math.isfinite(self.nmse) else ""
        from .methods import describe

        spec = describe(self.method)
        lam = f", λ {self.lam:.3g} ({self.lam_rule})" if spec is None or spec.lam != "none" else ""
        how = f"{self.method} ({self.loss})" + ("" if self.formation == "rd" else f" by {self.formation}")
        its = "" if spec is not None and not spec.iterative else (
            f"{self.iterations} iterations, {'converged' if self.converged else 'not converged'}, ")
        return (f"<ImagingResult {how} {self.image.dtype}[{'×'.join(map(str, self.image.shape))}] "
                f"on {(self.device or self.engine).split(' on ')[0]}: {its}{self.runtime_s:.3g} s "
                f"(setup {self.setup_s:.3g} s){lam}{nmse}>")

    def to_xarray(self, name: str | None = None):
        """The result as an ``xarray.Dataset``: ``image`` on labelled ``range`` and ``cross_range``
        axes with units, the history, and how it was made as attributes
        (:func:`clisar.formats.labelled.result_dataset`; needs ``clisar[netcdf]``)."""
        from ..formats.labelled import result_dataset

        return result_dataset(self, name=name)

    @property
    def elapsed_s(self) -> float:
        """Deprecated alias of :attr:`runtime_s` (removed in the next release)."""
        import warnings

        warnings.warn("ImagingResult.elapsed_s is deprecated; use runtime_s", DeprecationWarning, stacklevel=2)
        return self.runtime_s

    @property
    def range_axis_m(self) -> np.ndarray | None:
        """Row axis in metres (positive away from the radar), or None when only bins are known."""
        return self.range_axis if self.axis_unit == "m" else None

    @property
    def cross_range_axis_m(self) -> np.ndarray | None:
        """Column axis in metres (positive along l × Ω̂_eff, the receding side), or None."""
        return self.cross_range_axis if self.axis_unit == "m" else None

    @property
    def extent(self) -> tuple:
        """(left, right, bottom, top) of the image for ``imshow(..., origin="lower")`` in
        ``axis_unit``: columns (cross-range) left to right, rows (range) bottom to top."""
        return _extent(self.cross_range_axis) + _extent(self.range_axis)

    @property
    def extent_m(self) -> tuple:
        """:attr:`extent` in metres; raises when the axes are bins (pass ``geometry=``)."""
        if self.axis_unit != "m":
            raise ClisarValueError("extent_m: this image has axes in bins; reconstruct with geometry= (or range_axis_m and "
                                   "cross_range_axis_m) for metres")
        return self.extent

    def plot(self, ax: Axes | None = None, dynamic_range_db: float = 40.0, *, title: str | None = None,
             colorbar: bool = True, limits: tuple[tuple[float, float], tuple[float, float]] | None = None) -> AxesImage:
        """Draw |image| in dB below its peak over ``dynamic_range_db`` (needs matplotlib), range
        up (away from the radar), cross-range to the right, titled with the method, its loss and
        formation unless ``title`` is given; ``limits``: ((x0, x1), (r0, r1)) to crop the view, in
        the axes' unit (:func:`clisar.plotting.target_limits` gives the target's). Returns the
        matplotlib image."""
        from ..plotting import require

        require("ImagingResult.plot")
        import matplotlib.pyplot as plt

        ax = ax if ax is not None else plt.gca()
        mag = np.abs(self.image).astype(np.float64)
        peak = mag.max()
        floor = 10 ** (-dynamic_range_db / 20)
        db = 20 * np.log10(np.maximum(mag / peak, floor)) if peak > 0 else np.full(mag.shape, -dynamic_range_db)
        im = ax.imshow(db, cmap="gray", vmin=-dynamic_range_db, vmax=0, extent=self.extent, origin="lower",
                       aspect="equal", interpolation="nearest")
        u = "m" if self.axis_unit == "m" else "bins"
        ax.set_xlabel(f"cross-range ({u}), + receding side")
        ax.set_ylabel(f"range ({u})\n+ away from the radar")  # two lines: fits a flat, cropped image
        if limits is not None:
            ax.set_xlim(*limits[0])
            ax.set_ylim(*limits[1])
        if title is None:
            robust = self.loss != "l2"
            title = self.method + (f" ({'LAD' if self.loss == 'lad' else 'Huber'} loss)" if robust else "")
            title += {"polar": " in polar format", "backprojection": " by back-projection"}.get(self.formation, "")
        ax.set_title(title, fontsize=9)
        if colorbar:  # as tall as the image, whatever its aspect
            from mpl_toolkits.axes_grid1 import make_axes_locatable

            cax = make_axes_locatable(ax).append_axes("right", size="4%", pad=0.08)
            ax.figure.colorbar(im, cax=cax, label="dB")
        return im


def _extent(axis: np.ndarray) -> tuple:
    step = float(axis[1] - axis[0]) if axis.size > 1 else 1.0
    return (float(axis[0]) - step / 2, float(axis[-1]) + step / 2)


def objective(prob: Problem, image_unshifted: np.ndarray, lam: float, loss: str = "l2", delta: float | None = None) -> float:
    """loss(P·F(X) − y) + λ‖X‖₁ of the unitary form, in complex128 on the host; the loss is
    ½‖r‖² (l2), ‖r‖₁ (lad) or Σ h_δ(r) (huber)."""
    x = image_unshifted.astype(np.complex128)
    r = np.where(prob.d, np.fft.fft2(x, norm="ortho") - prob.y, 0)
    mag = np.abs(r)
    if loss == "l2":
        data = 0.5 * sq_norm(r)
    elif loss == "lad":
        data = float(mag.sum())
    else:
        data = float(np.where(mag <= delta, 0.5 * mag * mag, delta * (mag - 0.5 * delta)).sum())
    return data + lam * float(np.abs(x).sum())


# ---------------------------------------------------------------------------------------------
# device workspace
# ---------------------------------------------------------------------------------------------
NSUM = 8

# The kernels of kernels/imaging.cl with their argument types (None: a buffer, "r": a real
# scalar, "i": an int), and the subset each solver launches: a workspace compiles (on drivers
# that compile at the first launch) and warms only the kernels of the method it serves.
_ARG_TYPES = {
    "fourier_update": (None, None, None, "r", "r", "r", "i", "i", "i", "i", "i", None),
    "admm_shrink": (None, None, None, None, "r", "r", "i", "i", "i", "i", "i", "i", None),
    "admm_rescale": (None, None, "r", "i"),
    "scale_buffer": (None, "r", "i"),
    "robust_update": (None, None, None, None, None, "r", "r", "r", "r", "r", "i", "i", "i", "i", "i", None),
    "huber_gradient": (None, None, None, "r", "i", "i", "i", "i", "i", None),
    "fista_shrink": (None, None, None, "r", "r", "i", "i", "i", "i", "i", "i", None),
    "omp_argmax_clear": (None, "i", "i", "i", "i", "i", None, None),
    "omp_scatter": (None, None, None, "i"),
    "sbl_update": (None, None, None, None, "r", "r", "r", "i", "i", "i", "i", "i", "i", None),
}
KERNEL_NAMES = tuple(_ARG_TYPES)
KERNEL_SETS = {
    "rd": (),
    "omp": ("omp_argmax_clear", "omp_scatter", "fourier_update"),
    "admm": ("fourier_update", "admm_shrink", "admm_rescale"),
    "fista": ("fourier_update", "fista_shrink", "huber_gradient"),
    "robust": ("robust_update", "admm_shrink", "admm_rescale", "scale_buffer"),
    "sbl": ("fourier_update", "sbl_update"),
}
_SCATTER_ITEMS = 64  # work-items of omp_scatter, whatever the support size (see the kernel)


def ops_defines(dev, double: bool, wg: int) -> dict:
    """imaging.cl's defines: precision, work-group size WG, and VL lanes per vector load or store
    (the device's native width in that precision)."""
    return {"REAL_DOUBLE": int(double), "WG": wg, "VL": dev.vector_lanes("double" if double else "float", choices=(4, 8))}


def _gpu_group(dev) -> int:
    """Work-group size of the "gpu" layout: the largest power of two up to 256 the device allows."""
    wg = int(min(256, dev.cl_device.max_work_group_size))
    return 1 << (wg.bit_length() - 1)


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the imaging programs ``dev`` builds: both layouts, each precision."""
    return [("imaging.cl", ops_defines(dev, double, wg)) for double in ((False, True) if dev.fp64 else (False,))
            for wg in (1, _gpu_group(dev))]


def work_split(dev, n: int, layout: str) -> tuple:
    """(groups, wg, gsize, (n, nq, qa, ql, qs)) of imaging.cl's reducing kernels over ``n``
    complex elements (see the kernel file's work split): "cpu" contiguous chunks, one
    work-item per group; "gpu" interleaved work-items in groups of the device's size."""
    if n >= 2**30:  # the kernels index interleaved pairs with 32-bit ints
        raise ClisarValueError(f"data: an image grid of {n} pixels exceeds the device kernels' limit of 2^30 pixels")
    nq = n // 4
    cu = max(1, dev.info.compute_units)
    if layout == "cpu":
        wg = 1
        groups = max(1, min(8 * cu, -(-nq // 64)))
        chunk = max(1, -(-nq // groups))
        groups = max(1, -(-nq // chunk))
        qa, ql, qs = chunk, chunk, 1
        gsize = groups
    else:
        wg = _gpu_group(dev)
        groups = max(1, min(-(-max(nq, 1) // wg), 16 * cu))
        gsize = groups * wg
        qa, ql, qs = 1, nq, gsize
    return groups, wg, gsize, (np.int32(n), np.int32(nq), np.int32(qa), np.int32(ql), np.int32(qs))


class DeviceOps:
    """Device buffers, fused kernels and the FFT plan of one (device, grid, dtype).

    Each kernel call enqueues one pass; ``sums(k)`` blocks and returns the kernel's NSUM
    reductions, added in float64. ``layout`` ("cpu" contiguous chunks or "gpu" interleaved
    work-items) defaults to the device type. ``ndim``: 2 for the 2-D FFT, 1 for the separable
    form (FFTs along each row only). ``kernels``: the kernels to compile and warm up now (a
    :data:`KERNEL_SETS` entry; None: all); any other is fetched at its first call.
    """

    def __init__(self, device, shape: tuple, dtype, fft: str = "auto", layout: str | None = None, ndim: int = 2,
                 kernels: tuple | None = None):
        import pyopencl as cl
        import pyopencl.array as cla

        from .. import fft as _fft
        from ..device import get_device

        self.cl, self.cla = cl, cla
        dev = get_device(device)
        self.dtype = np.dtype(dtype)
        self.double = self.dtype == np.complex128
        if self.double and not dev.fp64:
            raise PrecisionError(
                f"data: complex128 (precision 'double') needs cl_khr_fp64, which {dev.info.describe()} lacks; "
                f"pass complex64 data or precision='single'"
            )
        self.dev, self.queue = dev, dev.queue
        self.real = np.dtype(np.float64 if self.double else np.float32)
        self.shape = tuple(shape)
        t0 = time.perf_counter()
        self.plan = _fft.fft_plan(dev, self.shape, self.dtype, fft, ndim=ndim)
        layout = layout or ("cpu" if dev.is_cpu else "gpu")
        if layout not in ("cpu", "gpu"):
            raise ClisarValueError(f"layout: expected 'cpu' or 'gpu', got {layout!r}")
        n = self.shape[0] * self.shape[1]
        self.layout = layout
        self.groups, self.wg, self.gsize, self._args = work_split(dev, n, layout)
        self.n = n
        self._defines = ops_defines(dev, self.double, self.wg)
        self.k: dict = {}
        self._partial = [cla.zeros(self.queue, self.groups * NSUM, self.real) for _ in range(2)]
        self._host_partial = [np.empty(self.groups * NSUM, self.real) for _ in range(2)]
        self._best_val = cla.zeros(self.queue, self.groups, self.real)
        self._best_idx = cla.zeros(self.queue, self.groups, np.int32)
        for name in (KERNEL_NAMES if kernels is None else kernels):
            self._warm(name)
        self.setup_s = time.perf_counter() - t0

    def _kernel(self, name: str):
        """The kernel ``name`` of this workspace's program, fetched (and typed) on first use."""
        kern = self.k.get(name)
        if kern is None:
            kern = self.dev.kernel("imaging.cl", name, self._defines)
            kern.set_scalar_arg_dtypes([None if t is None else (self.real.type if t == "r" else np.int32)
                                        for t in _ARG_TYPES[name]])
            self.k[name] = kern
        return kern

    def _geometry(self, name: str) -> tuple:
        """(global, local) launch sizes of kernel ``name`` in this workspace (fixed per workspace)."""
        if name in ("admm_rescale", "scale_buffer"):
            return (2 * self.n,), None
        if name == "omp_scatter":
            return (_SCATTER_ITEMS,), None
        return (self.gsize,), (self.wg,)

    def _warm(self, name: str) -> None:
        """Launch ``name`` once on no data with its real launch sizes, so that the compilation a
        driver does at the first launch (PoCL builds a work-group function per kernel and launch
        geometry) is paid here, in :attr:`setup_s`, and not inside a solve."""
        glob, loc = self._geometry(name)
        if not self.dev.first_time(("imaging.cl", name, tuple(sorted(self._defines.items())), glob, loc)):
            self._kernel(name)  # fetched and typed all the same
            return
        scratch = self._partial[0].data  # holds every write a kernel makes with n = 0 (its group sums)
        args = [scratch if t is None else (self.real.type(0) if t == "r" else np.int32(0)) for t in _ARG_TYPES[name]]
        self._run(name, *args)
        self.queue.finish()

    # -- buffers ---------------------------------------------------------------------------
    def to_device(self, host: np.ndarray):
        return self.cla.to_device(self.queue, np.ascontiguousarray(host))

    def zeros(self):
        return self.cla.zeros(self.queue, self.shape, self.dtype)

    def get(self, a) -> np.ndarray:
        return a.get(queue=self.queue)

    # -- kernels ---------------------------------------------------------------------------
    def _run(self, name, *args):
        """Enqueue kernel ``name`` at this workspace's launch sizes for it (:meth:`_geometry`)."""
        glob, loc = self._geometry(name)
        self._kernel(name)(self.queue, glob, loc, *args)

    def fourier_update(self, W, Y, D, a, b, e, slot=0):
        self._run("fourier_update", W.data, Y.data, D.data, a, b, e, *self._args, self._partial[slot].data)

    def admm_shrink(self, W, Z, U, T, t, alpha=1.0, slot=1):
        has = T is not None
        self._run("admm_shrink", W.data, Z.data, U.data, (T if has else W).data, t, alpha, np.int32(has), *self._args,
                  self._partial[slot].data)

    def admm_rescale(self, W, U, kappa):
        n2 = 2 * self.n
        self._run("admm_rescale", W.data, U.data, kappa, np.int32(n2))

    def scale(self, U, kappa):
        n2 = 2 * self.n
        self._run("scale_buffer", U.data, kappa, np.int32(n2))

    def robust_update(self, W, Y, D, R, U1, alpha, p1, p2, p3, hd, slot=0):
        """The robust ADMM's x-update and data block (see ``kernels/imaging.cl``); ``hd`` < 0: LAD."""
        self._run("robust_update", W.data, Y.data, D.data, R.data, U1.data, alpha, p1, p2, p3, hd, *self._args,
                  self._partial[slot].data)

    def huber_gradient(self, W, Y, D, hd, slot=0):
        self._run("huber_gradient", W.data, Y.data, D.data, hd, *self._args, self._partial[slot].data)

    def fista_shrink(self, W, X, T, t, beta, slot=1):
        has = T is not None
        self._run("fista_shrink", W.data, X.data, (T if has else W).data, t, beta, np.int32(has), *self._args,
                  self._partial[slot].data)

    def sbl_update(self, W, X, Alpha, T, beta, a1, b, slot=1):
        """The SBL posterior and prior-precision update after the gradient step in W (see
        ``kernels/imaging.cl``); ``Alpha``: a real buffer of the grid's shape."""
        has = T is not None
        self._run("sbl_update", W.data, X.data, Alpha.data, (T if has else W).data, beta, a1, b, np.int32(has),
                  *self._args, self._partial[slot].data)

    def argmax_clear(self, W) -> tuple[int, float]:
        """Index (flat, unshifted) and value of max |W|²; W is zeroed."""
        self._run("omp_argmax_clear", W.data, *self._args, self._best_val.data, self._best_idx.data)
        vals = np.empty(self.groups, self.real)
        idx = np.empty(self.groups, np.int32)
        # two non-blocking reads and one wait: every blocking call is a queue round trip
        self.cl.enqueue_copy(self.queue, vals, self._best_val.data, is_blocking=False)
        self.cl.enqueue_copy(self.queue, idx, self._best_idx.data, is_blocking=False)
        self.queue.finish()
        ok = idx >= 0
        vals, idx = vals[ok], idx[ok]
        best = np.flatnonzero(vals == vals.max())
        j = int(idx[best].min())
        return j, float(vals[best[0]])

    def scatter(self, W, idx_dev, vals_dev, idx: np.ndarray, vals: np.ndarray, s: int):
        """W[idx[k]] = vals[k] for k < s; the host arrays must stay alive until the queue drains
        (the uploads are not blocking)."""
        self.cl.enqueue_copy(self.queue, idx_dev.data, idx, is_blocking=False)
        self.cl.enqueue_copy(self.queue, vals_dev.data, vals, is_blocking=False)
        self._run("omp_scatter", W.data, idx_dev.data, vals_dev.data, np.int32(s))

    def sums(self, *slots) -> list[np.ndarray]:
        """Blocking read of the partial sums of the given slots, each reduced to NSUM float64."""
        for s in slots:
            self.cl.enqueue_copy(self.queue, self._host_partial[s], self._partial[s].data, is_blocking=False)
        self.queue.finish()
        return [self._host_partial[s].reshape(self.groups, NSUM).astype(np.float64).sum(axis=0) for s in slots]
