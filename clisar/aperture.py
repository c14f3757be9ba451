"""Sparse-aperture masks: which (frequency, pulse) samples of an (M, N) echo are observed.

A mask is a C-contiguous boolean array shaped like the echo, ``True`` = observed; rows are the M
frequencies, columns the N pulses. Generators:

* :func:`pulse_dropout_mask` — a seeded random set of exactly ``round(f·N)`` missing pulses;
* :func:`gap_mask` — ``n_gaps`` contiguous gaps of ``gap_length`` pulses at random, separated
  positions;
* :func:`beam_switching_mask` — periodic dwells (``dwell_on`` pulses observed, ``dwell_off``
  not) whose start times jitter by up to ``jitter`` pulses;
* :func:`frequency_dropout_mask` — exactly ``round(f·M)`` missing frequencies (rows), as for a
  frequency-agile radar;
* :func:`as_mask` — checks a user-supplied (M, N) or (N,) mask.

Masks combine with ``&``. Intended use: pulses that are never observed need not be simulated::

    mask = pulse_dropout_mask((M, N), 0.7, seed=1)
    echo = clisar.echo_from_poses(..., pulse_mask=pulse_mask(mask))  # dropped columns are exactly 0
    noisy, noise_power = clisar.add_noise(echo, snr_db=10, mask=mask, seed=2)

:func:`pulse_mask` gives the (N,) pulses that have at least one observed sample and
:func:`observed_pulses` their indices.
"""

from __future__ import annotations

import numbers
from typing import TYPE_CHECKING

import numpy as np

from .errors import ClisarTypeError, ClisarValueError

if TYPE_CHECKING:
    import numpy.typing as npt

__all__ = [
    "pulse_dropout_mask",
    "frequency_dropout_mask",
    "gap_mask",
    "beam_switching_mask",
    "as_mask",
    "pulse_mask",
    "observed_pulses",
]


# ---------------------------------------------------------------------------------------------
# argument checks
# ---------------------------------------------------------------------------------------------
def _int(name: str, value, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise ClisarTypeError(f"{name}: expected an integer >= {minimum}, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ClisarValueError(f"{name}: expected an integer >= {minimum}, got {value}")
    return int(value)


def _shape(shape) -> tuple[int, int]:
    try:
        m, n = shape
    except (TypeError, ValueError):
        raise ClisarValueError(f"shape: expected (M, N) = (frequencies, pulses), got {shape!r}") from None
    return _int("shape[0] (M frequencies)", m, 1), _int("shape[1] (N pulses)", n, 1)


def _fraction(name: str, value) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ClisarTypeError(f"{name}: expected a real number in [0, 1), got {value!r} ({type(value).__name__})")
    f = float(value)
    if not (0.0 <= f < 1.0):  # also rejects NaN
        raise ClisarValueError(f"{name}: expected a fraction in [0, 1), got {value!r}")
    return f


def _rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is not None and (isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral) or seed < 0):
        raise ClisarValueError(f"seed: expected None, an integer >= 0 or a numpy Generator, got {seed!r}")
    return np.random.default_rng(seed)


def _count(name: str, f: float, total: int, what: str) -> int:
    """Number of dropped items for fraction f of total: round half up, at least one kept."""
    k = int(np.floor(f * total + 0.5))
    if k >= total:
        raise ClisarValueError(
            f"{name}: {f!r} of {total} {what} drops all of them (round({f!r}·{total}) = {k}); "
            f"expected at least one observed {what[:-1]}: lower the fraction or use more {what}"
        )
    return k


def _columns(shape: tuple[int, int], observed: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(observed[None, :], shape))


# ---------------------------------------------------------------------------------------------
# generators
# ---------------------------------------------------------------------------------------------
def pulse_dropout_mask(shape: tuple[int, int], missing_fraction: float,
                       seed: int | np.random.Generator | None = None) -> np.ndarray:
    """Random pulse dropout: exactly ``round(missing_fraction·N)`` pulses (columns) missing.

    The missing set is uniform over all subsets of that size (``seed``: None, int >= 0 or a
    numpy Generator). The realised fraction equals ``missing_fraction`` whenever
    ``missing_fraction·N`` is an integer (e.g. 0.6, 0.7, 0.8 of N = 10·k pulses).
    Returns an (M, N) bool mask, every row identical.
    """
    m, n = _shape(shape)
    f = _fraction("missing_fraction", missing_fraction)
    k = _count("missing_fraction", f, n, "pulses")
    observed = np.ones(n, bool)
    observed[_rng(seed).choice(n, size=k, replace=False)] = False
    return _columns((m, n), observed)


def frequency_dropout_mask(shape: tuple[int, int], missing_fraction: float,
                           seed: int | np.random.Generator | None = None) -> np.ndarray:
    """Random frequency (row) dropout: exactly ``round(missing_fraction·M)`` rows missing.

    Models a frequency-agile radar that skips sub-bands; every pulse keeps the same rows.
    Returns an (M, N) bool mask, every column identical.
    """
    m, n = _shape(shape)
    f = _fraction("missing_fraction", missing_fraction)
    k = _count("missing_fraction", f, m, "frequencies")
    observed = np.ones(m, bool)
    observed[_rng(seed).choice(m, size=k, replace=False)] = False
    return np.ascontiguousarray(np.broadcast_to(observed[:, None], (m, n)))


def gap_mask(shape: tuple[int, int], n_gaps: int, gap_length: int,
             seed: int | np.random.Generator | None = None) -> np.ndarray:
    """``n_gaps`` contiguous gaps of exactly ``gap_length`` missing pulses each.

    Gaps are separated by at least one observed pulse (so they stay distinct) and may touch
    either end of the aperture; their placement is uniform over all such arrangements. Needs
    ``n_gaps·gap_length + n_gaps − 1 <= N`` and at least one observed pulse.
    Returns an (M, N) bool mask, every row identical.
    """
    m, n = _shape(shape)
    g = _int("n_gaps", n_gaps, 0)
    length = _int("gap_length", gap_length, 1)
    kept = n - g * length
    if g and (kept < g - 1 or kept < 1):
        raise ClisarValueError(
            f"n_gaps, gap_length: {g} gaps of {length} pulses need {g * length + max(g - 1, 1)} pulses "
            f"(gaps plus separating or remaining observed pulses), but N = {n}"
        )
    observed = np.ones(n, bool)
    if g:
        # Stars and bars: the kept pulses fall into g + 1 runs, the g - 1 interior runs >= 1.
        free = kept - (g - 1)
        bars = np.sort(_rng(seed).choice(free + g, size=g, replace=False))
        runs = np.diff(np.concatenate([[-1], bars, [free + g]])) - 1
        runs[1:-1] += 1
        pos = 0
        for i in range(g):
            pos += int(runs[i])
            observed[pos:pos + length] = False
            pos += length
    return _columns((m, n), observed)


def beam_switching_mask(shape: tuple[int, int], dwell_on: int, dwell_off: int, *, jitter: int = 0, phase: int = 0,
                        seed: int | np.random.Generator | None = None) -> np.ndarray:
    """Periodic beam switching: dwells of ``dwell_on`` observed pulses, period ``dwell_on + dwell_off``.

    Dwell k nominally starts at pulse ``phase + k·(dwell_on + dwell_off)``; with ``jitter > 0``
    each start moves by an independent uniform integer in ``[−jitter, jitter]`` (scheduler
    timing jitter). Every dwell keeps its length (clipped at the ends of the aperture), and
    ``2·jitter < dwell_off`` keeps consecutive dwells apart. With ``jitter = 0`` the pattern is
    exactly ``((n − phase) mod period) < dwell_on``.
    Returns an (M, N) bool mask, every row identical.
    """
    m, n = _shape(shape)
    on = _int("dwell_on", dwell_on, 1)
    off = _int("dwell_off", dwell_off, 1)
    j = _int("jitter", jitter, 0)
    ph = _int("phase", phase, 0)
    period = on + off
    if ph >= period:
        raise ClisarValueError(f"phase: expected 0 <= phase < dwell_on + dwell_off = {period}, got {ph}")
    if 2 * j >= off:
        raise ClisarValueError(
            f"jitter: expected 2·jitter < dwell_off = {off} so that dwells never merge, got jitter = {j}"
        )
    k = np.arange(-1, (n - ph) // period + 2)  # every dwell that can touch [0, N)
    starts = ph + k * period
    if j:
        starts = starts + _rng(seed).integers(-j, j + 1, size=starts.size)
    observed = np.zeros(n, bool)
    for s in starts:
        observed[max(int(s), 0):max(int(s) + on, 0)] = True
    if not observed.any():
        raise ClisarValueError(
            f"dwell_on, dwell_off, phase: no dwell falls inside the N = {n} pulses (phase {ph}); "
            f"lower phase or use more pulses"
        )
    return _columns((m, n), observed)


# ---------------------------------------------------------------------------------------------
# user masks and queries
# ---------------------------------------------------------------------------------------------
def bool_mask(mask, name: str = "mask") -> np.ndarray:
    """``mask`` as a bool array: bool as it is, a real numeric array holding only 0 and 1
    converted; anything else (other values, NaN, complex, strings) is refused naming ``name``."""
    a = np.asarray(mask)
    if a.dtype == np.bool_:
        return a
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ClisarTypeError(f"{name}: expected a bool array (True = observed) or 0/1 numbers, got dtype {a.dtype}")
    ok = (a == 0) | (a == 1)
    if not ok.all():
        bad = a[~ok].flat[0].item()
        raise ClisarTypeError(f"{name}: expected a bool array (True = observed) or 0/1 numbers, got the value {bad!r} "
                              f"(dtype {a.dtype})")
    return a.astype(bool)


def as_mask(mask: npt.ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    """A user-supplied mask checked and expanded to a C-contiguous (M, N) bool array.

    ``mask`` may be (M, N) or an (N,) pulse mask (broadcast over frequencies); bool, or any
    real numeric dtype holding only 0 and 1 (MATLAB logicals and doubles read back from files).
    At least one sample must be observed.
    """
    m, n = _shape(shape)
    a = bool_mask(mask)
    if a.shape == (n,):
        a = np.broadcast_to(a[None, :], (m, n))
    elif a.shape != (m, n):
        raise ClisarValueError(f"mask: expected shape (M, N) = ({m}, {n}) or (N,) = ({n},) to match the echo, got {a.shape}")
    if not a.any():
        raise ClisarValueError("mask: no sample is observed (all entries False); expected at least one True")
    return np.ascontiguousarray(a)


def _mask2d(mask) -> np.ndarray:
    a = np.asarray(mask)
    if a.dtype != np.bool_ or a.ndim != 2:
        raise ClisarTypeError(f"mask: expected a 2-D bool array (M, N), got shape {a.shape} dtype {a.dtype}")
    return a


def pulse_mask(mask: np.ndarray) -> np.ndarray:
    """(N,) bool: pulses with at least one observed sample — the ``pulse_mask=`` of the echo engine."""
    return _mask2d(mask).any(axis=0)


def observed_pulses(mask: np.ndarray) -> np.ndarray:
    """Indices (int64, ascending) of the pulses with at least one observed sample."""
    return np.flatnonzero(pulse_mask(mask))
