"""Point detection on an image: a 2-D cell-averaging CFAR, its detections clustered, and the
detection measures against a truth map (docs/methods.md, "Detection").

* :func:`cfar_detect` the square-law cell-averaging CFAR: for every cell the noise power is the
  mean of ``P = |X|²`` over a square training ring (the ``(2(guard + train) + 1)²`` window less
  the ``(2·guard + 1)²`` guard window around the cell under test), the threshold is
  ``α·mean`` with ``α = n·(pfa^(−1/n) − 1)``, n the ring's cell count, and a cell is detected
  where ``P > α·mean``. That α gives exactly ``pfa`` on independent exponential (complex
  Gaussian) noise, for any n. Adjacent detected cells (8-connected) form one detection, placed
  at its brightest cell (:class:`Detections`).
* :func:`detection_scores` ``pd`` (the fraction of the truth map's scatterers a detection lies
  within ``radius_cells`` of) and ``false_alarms`` (detections off the target) per image
  (:class:`DetectionScores`).

Everything runs on the host in float64, vectorised (separable box sums of ``scipy.ndimage``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from .errors import ClisarTypeError, ClisarValueError

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = ["cfar_detect", "cfar_alpha", "Detections", "detection_scores", "DetectionScores", "truth_targets",
           "DEFAULT_PFA", "DEFAULT_GUARD", "DEFAULT_TRAIN", "ASSOCIATION_RADIUS_CELLS", "CFAR_EDGES"]

#: the false-alarm probability per cell of :func:`cfar_detect` by default
DEFAULT_PFA = 1e-4
#: guard cells on each side of the cell under test: an image sampled at its resolution (every
#: clisar image) spreads an off-grid point over two cells and puts its first sidelobes (−13 dB
#: unweighted) 1.4 cells out; two guard cells keep both out of the noise estimate
DEFAULT_GUARD = 2
#: training cells on each side, beyond the guard: a 13 × 13 window, 144 training cells, whose
#: threshold factor (9.51 at pfa = 1e-4) is 0.14 dB above a known noise level's −ln pfa, and small
#: enough that an ISAR window of 64–128 cells, much of it target, keeps noise-only rings around it
DEFAULT_TRAIN = 4
#: a truth scatterer is detected by a detection whose peak lies within this many cells of the
#: scatterer's truth-map cell in range and in cross-range: the scatterer lies within half a cell of
#: that cell's centre, and an off-grid point's image peaks within half a cell of the scatterer
ASSOCIATION_RADIUS_CELLS = 1
#: how the training ring meets the image's edges: "truncate" (the ring's cells inside the image,
#: α from their count) or "wrap" (the image is periodic, as every DFT image is)
CFAR_EDGES = ("truncate", "wrap")


@dataclasses.dataclass(frozen=True)
class Detections:
    """What :func:`cfar_detect` found on an image (R, C).

    ``mask`` (R, C) bool: the detected cells; ``threshold`` (R, C): the power threshold
    ``α·mean`` of each cell (inf where a cell has no training cell and is not tested);
    ``n_train`` (R, C) int: each cell's training cells; ``labels`` (R, C) int: the detection
    each detected cell belongs to (1..K, 0 elsewhere; 8-connected clusters); ``peaks`` (K, 2)
    int: the (row, column) of each detection's brightest cell, the brightest detection first;
    ``peak_power`` (K,): |X|² there. ``pfa``, ``guard``, ``train``, ``edges``: the settings.
    """

    mask: np.ndarray
    threshold: np.ndarray
    n_train: np.ndarray
    labels: np.ndarray
    peaks: np.ndarray
    peak_power: np.ndarray
    pfa: float
    guard: int
    train: int
    edges: str

    @property
    def count(self) -> int:
        """The number of detections (clusters of adjacent detected cells)."""
        return int(self.peaks.shape[0])

    @property
    def cells(self) -> np.ndarray:
        """(D, 2) int: the (row, column) of every detected cell, in row-major order."""
        return np.argwhere(self.mask)

    def __repr__(self) -> str:
        r, c = self.mask.shape
        return (f"<Detections {self.count} detections ({int(self.mask.sum())} cells) on {r}×{c}, CA-CFAR pfa "
                f"{self.pfa:g}, guard {self.guard}, train {self.train}, edges {self.edges}>")


def cfar_alpha(pfa: float, n_train: npt.ArrayLike) -> np.ndarray:
    """The CA-CFAR threshold factor ``α = n·(pfa^(−1/n) − 1)`` for n training cells (exact for
    exponential noise power; it tends to ``−ln pfa`` as n grows). NaN where n < 1."""
    n = np.asarray(n_train, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        alpha = n * np.expm1(-math.log(pfa) / n)
    return np.where(n >= 1, alpha, np.nan)


def _count(name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ClisarValueError(f"{name}: expected an integer number of cells >= {lo}, got {value!r}")
    return int(value)


def _pfa(value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ClisarTypeError(f"pfa: expected a probability in (0, 1), got {value!r}")
    if not (0 < float(value) < 1):
        raise ClisarValueError(f"pfa: expected a false-alarm probability in (0, 1), got {value!r}")
    return float(value)


def _power_image(image) -> np.ndarray:
    a = np.asarray(image)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.number):
        raise ClisarTypeError(f"image: expected a numeric (complex or real) image, got dtype {a.dtype}")
    if a.ndim != 2 or a.size == 0:
        raise ClisarValueError(f"image: expected a non-empty 2-D image (rows range, columns cross-range), got shape "
                               f"{a.shape}")
    if not np.all(np.isfinite(a)):
        raise ClisarValueError("image: expected finite values; the image contains NaN or inf")
    mag = np.abs(a.astype(np.complex128 if np.iscomplexobj(a) else np.float64, copy=False))
    return mag * mag


def _ring_sum(p: np.ndarray, guard: int, train: int, mode: str) -> np.ndarray:
    """Σ of ``p`` over each cell's training ring, as two disjoint separable boxes (the rows beyond
    the guard across the whole window, and the guard rows beside the guard columns), so that
    every sum adds non-negative terms only: no cancellation, however bright the cell under test."""
    from scipy.ndimage import correlate1d

    outer = 2 * (guard + train) + 1
    full = np.ones(outer)
    holed = full.copy()
    holed[train:train + 2 * guard + 1] = 0.0  # the window's centre 2·guard + 1 cells
    inner = np.ones(2 * guard + 1)
    kw = dict(mode=mode, cval=0.0) if mode == "constant" else dict(mode=mode)
    bands = correlate1d(correlate1d(p, full, axis=1, **kw), holed, axis=0, **kw)
    sides = correlate1d(correlate1d(p, holed, axis=1, **kw), inner, axis=0, **kw)
    return bands + sides


def cfar_detect(image: npt.ArrayLike, pfa: float = DEFAULT_PFA, *, guard: int = DEFAULT_GUARD,
                train: int = DEFAULT_TRAIN, edges: str = "truncate") -> Detections:
    """2-D cell-averaging CFAR on the square-law power ``|image|²`` of an image (R, C).

    Each cell's noise power is the mean power over its training ring, the cells within
    ``guard + train`` of it in range and cross-range but not within ``guard`` (the cell itself
    included in the guard window); it is detected where its power exceeds ``α·mean``,
    ``α = n·(pfa^(−1/n) − 1)`` (:func:`cfar_alpha`), n the ring's cell count, which makes the
    false-alarm probability exactly ``pfa`` on independent complex Gaussian noise.

    ``edges``: near the image's edges the ring is cut to its cells inside the image and α follows
    from their count (``"truncate"``, the default: the false-alarm rate holds there too, at a
    slightly higher threshold), or the image is taken as periodic (``"wrap"``: every DFT image
    is; the ring is whole everywhere). A cell without any training cell (an image smaller than
    the guard window) is not tested. A ring of zeros (a sparse solver's zeroed background)
    gives a zero threshold: every non-zero cell there is detected.
    """
    p = _power_image(image)
    pfa = _pfa(pfa)
    guard = _count("guard", guard, 0)
    train = _count("train", train, 1)
    if edges not in CFAR_EDGES:
        raise ClisarValueError(f"edges: expected one of {', '.join(repr(e) for e in CFAR_EDGES)}, got {edges!r}")
    mode = "wrap" if edges == "wrap" else "constant"
    outer = 2 * (guard + train) + 1
    if mode == "wrap" and min(p.shape) < outer:
        raise ClisarValueError(f"edges: \"wrap\" needs an image at least the {outer} × {outer} window (2·(guard + "
                               f"train) + 1) on each side, got shape {p.shape}; use edges=\"truncate\"")
    ring = _ring_sum(p, guard, train, mode)
    n = np.rint(_ring_sum(np.ones(p.shape), guard, train, mode)).astype(np.int64)
    tested = n >= 1
    with np.errstate(divide="ignore", invalid="ignore"):
        threshold = np.where(tested, cfar_alpha(pfa, n) * ring / np.maximum(n, 1), np.inf)
    mask = tested & (p > threshold)
    labels, peaks, peak_power = _clusters(mask, p)
    return Detections(mask=mask, threshold=threshold, n_train=n, labels=labels, peaks=peaks, peak_power=peak_power,
                      pfa=pfa, guard=guard, train=train, edges=edges)


def _clusters(mask: np.ndarray, power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """8-connected clusters of ``mask``: (labels, peaks (K, 2) brightest first, their powers)."""
    from scipy.ndimage import label, maximum_position

    labels, k = label(mask, structure=np.ones((3, 3), bool))
    if k == 0:
        return labels, np.zeros((0, 2), np.int64), np.zeros(0)
    peaks = np.array(maximum_position(power, labels, index=np.arange(1, k + 1)), dtype=np.int64).reshape(k, 2)
    peak_power = power[peaks[:, 0], peaks[:, 1]]
    order = np.argsort(-peak_power, kind="stable")
    # relabel so that detection i + 1 is peaks[i]
    relabel = np.zeros(k + 1, labels.dtype)
    relabel[order + 1] = np.arange(1, k + 1)
    return relabel[labels], peaks[order], peak_power[order]


@dataclasses.dataclass(frozen=True)
class DetectionScores:
    """Detections scored against a truth map (see :func:`detection_scores`).

    ``pd``: the fraction of ``targets`` found (NaN without any); ``false_alarms``: detections
    whose peak is off the target; ``targets`` (T, 2) int: the truth scatterers' cells (row,
    column); ``found`` (T,) bool; ``on_target`` (K,) bool, per detection (in the order of
    :attr:`Detections.peaks`); ``radius_cells``: the association radius."""

    pd: float
    false_alarms: int
    targets: np.ndarray
    found: np.ndarray
    on_target: np.ndarray
    radius_cells: int

    @property
    def n_targets(self) -> int:
        return int(self.targets.shape[0])


def truth_targets(truth: npt.ArrayLike) -> np.ndarray:
    """(T, 2) int: the cells (row, column) of a truth map's scatterers, its local maxima: the
    non-zero cells whose |truth| no 8-neighbour exceeds. An isolated scatterer is its own cell;
    scatterers in adjacent cells, which the image cannot resolve, count once at the strongest
    (twice where equal); along an extended target's contour, each local peak counts."""
    from scipy.ndimage import maximum_filter

    t = np.abs(np.asarray(truth, dtype=np.complex128 if np.iscomplexobj(truth) else np.float64))
    if t.ndim != 2:
        raise ClisarValueError(f"truth: expected a 2-D truth map, got shape {t.shape}")
    peak = maximum_filter(t, size=3, mode="constant", cval=0.0)
    return np.argwhere((t > 0) & (t >= peak))


def detection_scores(detections: Detections, truth: npt.ArrayLike, *,
                     radius_cells: int = ASSOCIATION_RADIUS_CELLS) -> DetectionScores:
    """``pd`` and ``false_alarms`` of ``detections`` against a truth map (the image's shape).

    The truth scatterers are :func:`truth_targets` (the truth map's local maxima). One is found
    when some detection's peak lies within ``radius_cells`` of its cell in range and in
    cross-range (|Δrow| <= radius and |Δcolumn| <= radius); ``pd`` is the fraction found. A
    detection whose peak lies within ``radius_cells`` of no non-zero truth cell is a false alarm
    (a detection on the target's body that is not near a local maximum is neither). Distances do
    not wrap around the image's edges.
    """
    if not isinstance(detections, Detections):
        raise ClisarTypeError(f"detections: expected a Detections (from cfar_detect), got {type(detections).__name__}")
    radius = _count("radius_cells", radius_cells, 0)
    t = np.asarray(truth)
    if t.shape != detections.mask.shape:
        raise ClisarValueError(f"truth: expected the image's shape {detections.mask.shape}, got {t.shape}")
    targets = truth_targets(t)
    peaks = detections.peaks
    if targets.size and peaks.size:
        d = np.abs(targets[:, None, :] - peaks[None, :, :]).max(axis=2)  # (T, K) Chebyshev distance, cells
        found = (d <= radius).any(axis=1)
    else:
        found = np.zeros(targets.shape[0], bool)
    occupied = np.abs(t) > 0
    if radius:
        from scipy.ndimage import maximum_filter

        occupied = maximum_filter(occupied, size=2 * radius + 1, mode="constant", cval=False)
    on_target = occupied[peaks[:, 0], peaks[:, 1]] if peaks.size else np.zeros(0, bool)
    pd = float(found.mean()) if targets.shape[0] else math.nan
    return DetectionScores(pd=pd, false_alarms=int(np.count_nonzero(~on_target)), targets=targets, found=found,
                           on_target=on_target, radius_cells=radius)
