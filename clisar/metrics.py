"""Image quality metrics (docs/numerics.md §4). Inputs are complex or real images of any shape;
all sums run in float64.

* :func:`entropy` ``E = −Σ p·ln p`` with ``p = |X|²/Σ|X|²`` over p > 0 (0·ln 0 = 0); nats;
  lower is better focused. Depends on the grid: compare images on identical grids.
* :func:`contrast` ``C = std(I)/mean(I)`` with ``I = |X|²`` (population std); higher is better.
* :func:`tbr` target-to-background ratio in dB, ``20·log10(target / max(background, floor))``
  of amplitudes ``|X|``; the target region comes from a truth map or a reference mask, never
  from the image being scored.
* :func:`nmse` ``‖X̂ − X_ref‖²/‖X_ref‖²``, linear or dB, optionally on magnitudes and/or after
  the least-squares gain correction (ℓ1 shrinkage biases amplitudes low).

An all-zero image has no defined entropy or contrast: both return NaN (documented, tested).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .errors import ClisarTypeError, ClisarValueError

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = ["entropy", "contrast", "tbr", "nmse", "target_mask"]


def _image(name: str, value) -> np.ndarray:
    a = np.asarray(value)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.number):
        raise ClisarTypeError(f"{name}: expected a numeric (complex or real) image, got dtype {a.dtype}")
    if a.size == 0:
        raise ClisarValueError(f"{name}: expected a non-empty image, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ClisarValueError(f"{name}: expected finite values; the image contains NaN or inf")
    return a


def _power(a: np.ndarray) -> np.ndarray:
    """|X|² relative to the peak's, so tiny or huge amplitudes neither underflow nor overflow
    (entropy and contrast are scale-invariant)."""
    mag = np.abs(a.astype(np.complex128 if np.iscomplexobj(a) else np.float64, copy=False))
    peak = mag.max()
    if not peak > 0:
        return np.zeros(mag.shape)
    mag = mag / peak
    return mag * mag


def entropy(image: npt.ArrayLike) -> float:
    """Image entropy in nats (NaN for an all-zero image)."""
    p = _power(_image("image", image)).ravel()
    total = p.sum()
    if not total > 0:
        return math.nan
    p = p / total
    nz = p[p > 0]
    return float(-(nz * np.log(nz)).sum())


def contrast(image: npt.ArrayLike) -> float:
    """std(|X|²)/mean(|X|²) (NaN for an all-zero image)."""
    i = _power(_image("image", image)).ravel()
    mean = i.mean()
    if not mean > 0:
        return math.nan
    return float(i.std() / mean)


def target_mask(truth: npt.ArrayLike, *, guard: int = 1, rel_threshold: float = 0.0) -> np.ndarray:
    """Boolean target region: cells where ``|truth| > rel_threshold·max|truth|`` grown by
    ``guard`` cells in each direction (a square neighbourhood)."""
    t = np.abs(_image("truth", truth))
    if isinstance(guard, bool) or not isinstance(guard, (int, np.integer)) or guard < 0:
        raise ClisarValueError(f"guard: expected a non-negative integer number of cells, got {guard!r}")
    if not (0 <= rel_threshold < 1):
        raise ClisarValueError(f"rel_threshold: expected a value in [0, 1), got {rel_threshold!r}")
    peak = t.max()
    if not peak > 0:
        raise ClisarValueError("truth: all zero; it defines no target region")
    core = t > rel_threshold * peak
    if guard == 0:
        return core
    from scipy.ndimage import binary_dilation

    return binary_dilation(core, structure=np.ones((3,) * core.ndim, bool), iterations=int(guard))


def tbr(image: npt.ArrayLike, *, truth: npt.ArrayLike | None = None, target: npt.ArrayLike | None = None,
        guard: int = 1, mode: str = "mean", floor_rel: float = 1e-6) -> float:
    """Target-to-background ratio in dB.

    The target region is ``target`` (boolean, the image's shape) or :func:`target_mask` of
    ``truth`` with ``guard`` cells around each scatterer. ``mode``: ``"mean"`` (mean target
    amplitude) or ``"peak"`` (largest target amplitude), over the mean background amplitude.
    The background mean is clipped at ``floor_rel·max|X|`` so a zeroed background (sparse
    solvers) gives a finite ratio, at most ``−20·log10(floor_rel)`` dB (120 dB by default):
    report it together with NMSE. An all-zero image gives −inf (nothing on the target).
    """
    a = np.abs(_image("image", image)).astype(np.float64)
    if (truth is None) == (target is None):
        raise ClisarValueError("truth, target: pass exactly one (a truth map, or a boolean target mask)")
    if target is not None:
        region = np.asarray(target)
        if region.dtype != np.bool_:
            raise ClisarTypeError(f"target: expected a boolean mask, got dtype {region.dtype}")
    else:
        region = target_mask(truth, guard=guard)
    if region.shape != a.shape:
        raise ClisarValueError(f"{'target' if target is not None else 'truth'}: expected the image's shape {a.shape}, got {region.shape}")
    if not region.any():
        raise ClisarValueError("target: the target region is empty")
    if region.all():
        raise ClisarValueError("target: the target region covers the whole image; no background is left")
    if mode not in ("mean", "peak"):
        raise ClisarValueError(f"mode: expected 'mean' or 'peak', got {mode!r}")
    if not (0 < floor_rel < 1):
        raise ClisarValueError(f"floor_rel: expected a value in (0, 1), got {floor_rel!r}")
    tgt = a[region].mean() if mode == "mean" else a[region].max()
    peak = a.max()
    if not peak > 0:
        return -math.inf
    bg = max(a[~region].mean(), floor_rel * peak)
    if not tgt > 0:
        return -math.inf
    return float(20.0 * math.log10(tgt / bg))


def nmse(estimate: npt.ArrayLike, reference: npt.ArrayLike, *, db: bool = False, magnitude: bool = False,
         gain_correct: bool = False) -> float:
    """Normalised mean square error ``‖X̂ − X_ref‖²/‖X_ref‖²``.

    ``magnitude``: compare ``|X̂|`` with ``|X_ref|`` (ignores phase). ``gain_correct``: first
    scale X̂ by the least-squares gain ``g = ⟨X̂, X_ref⟩/‖X̂‖²`` (complex; real for magnitudes),
    so a uniformly shrunk image scores 0. ``db``: return ``10·log10`` of the ratio (−inf for
    a perfect match). An all-zero estimate scores 1 (0 dB).
    """
    e = _image("estimate", estimate)
    r = _image("reference", reference)
    if e.shape != r.shape:
        raise ClisarValueError(f"estimate: expected the reference's shape {r.shape}, got {e.shape}")
    e = e.astype(np.complex128)
    r = r.astype(np.complex128)
    if magnitude:
        e, r = np.abs(e).astype(np.complex128), np.abs(r).astype(np.complex128)
    ref2 = float(np.vdot(r, r).real)
    if not ref2 > 0:
        raise ClisarValueError("reference: all zero; NMSE is undefined")
    if gain_correct:
        e2 = float(np.vdot(e, e).real)
        if e2 > 0:
            g = np.vdot(e, r) / e2
            e = e * (g.real if magnitude else g)
    diff = e - r
    val = float(np.vdot(diff, diff).real) / ref2
    if db:
        return -math.inf if val == 0 else 10.0 * math.log10(val)
    return val
