"""Range alignment and phase autofocus: estimating the residual motion a compensated echo carries.

Data are (M frequencies, N pulses), as everywhere in clisar; the range profile of pulse n is
``ifft(S[:, n])`` (bin k at range k·c/(2B), cyclic over the window), and the range-Doppler image
is the inverse DFT over pulses of the profiles. A residual range Δr_n shifts pulse n's profile by
Δr_n/cell bins and a residual phase φ_n multiplies it by exp(+jφ_n) (:mod:`clisar.motion`).
Missing pulses (the mask) are zero and are never estimated (NaN in the estimates).

Range alignment (estimates δ_n, then re-compensates with exp(+j4π·f_m·δ_n/c)):

* ``"correlation"``: each observed pulse's profile magnitude is cross-correlated (circularly, by
  FFT) with the average of the profiles aligned so far, taken from the centre of the CPI outwards;
  the peak is refined to a fraction of a bin by a parabola through its three samples, and the
  cyclic estimates are unwrapped along the pulses.
* ``"entropy"``: the same start, then the linear walk s_n = s_0 + c·τ_n (Brent's method on c)
  minimising the entropy of the summed intensity profile, the contrast measure of a well-aligned
  profile stack.

Phase autofocus (estimates φ_n up to a constant and a linear term, which only shift the image,
and returns data multiplied by exp(−jφ̂_n), the estimate less its own linear phase: a correction
that focuses without moving the image):

* ``"pga"``: phase gradient autofocus (Wahl, Eichel, Ghiglia & Jakowatz, 1994): per range bin the
  brightest cross-range cell is circularly shifted to the centre, a window (none at the first
  iteration, then the −10 dB extent of the averaged intensity, halved every iteration) keeps its
  blur, and the maximum-likelihood phase difference
  between consecutive observed pulses, arg Σ_r G[r, n]·conj(G[r, n']), is integrated.
* ``"entropy"``: minimum-entropy autofocus, from the PGA estimate (and, where pulses are missing,
  from zero as well, keeping the lower minimum): L-BFGS on the phases of the
  observed pulses, minimising the entropy H of the image X = Fᴴ(g·v) (v_n = exp(−jφ̂_n), Fᴴ the
  unitary inverse DFT over pulses, p = |X|² with the profiles scaled to unit energy): the Shannon
  entropy −Σ p·ln p (``order`` 1) or the Rényi entropy ln(Σ p^α)/(1 − α) of order α. With
  ∂H/∂p = −s·w (:func:`_entropy_terms`), its gradient is ∂H/∂φ̂_n = −2·s·Im(v_n·conj z_n),
  z_n = Σ_r conj(g[r, n])·F(w·X)[r, n] (F, the forward DFT, is Fᴴ's adjoint): one image and one
  transform back an evaluation.

``numpy`` functions are the references; the ``device`` functions run the same iterations on the
OpenCL device (``kernels/autofocus.cl``): the FFTs through the provider or, on a CPU device, inside
the kernels; the reductions in kernels; the decisions on the host.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..errors import ClisarTypeError, ClisarValueError

__all__ = ["AUTOFOCUS", "RANGE_ALIGNMENT", "range_align_numpy", "pga_numpy", "entropy_autofocus_numpy",
           "apply_range_correction", "apply_phase_correction", "pulse_mask", "image_entropy", "model_data",
           "pulse_phase_update", "joint", "register", "entropy_autofocus_device", "entropy_autofocus_model",
           "pga_device", "range_align_device", "detrend_phase", "phase_difference", "renyi_entropy",
           "entropy_order_for", "check_order_name", "pga_starts", "ENTROPY_ORDER_FULL"]

AUTOFOCUS = ("none", "pga", "entropy", "joint")
RANGE_ALIGNMENT = ("none", "correlation", "entropy")
_PGA_ITER = 12
#: the phase estimates use the range bins holding this fraction of the profiles' energy
_ROW_ENERGY = 0.95
_ENTROPY_ITER = 200
#: the entropy order "auto" takes on the range-Doppler image of a full aperture (else 1, Shannon's)
ENTROPY_ORDER_FULL = 0.75
#: the minimum-entropy search stops when an iteration moves the phases by less than this RMS (rad):
#: at 3 mrad one search of 12 on the default pass stopped in a slow stretch 0.40 rad from the truth
#: (0.12 at 1 mrad), for 10–20 % fewer images
_ENTROPY_TOL = 1e-3


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the autofocus programs ``dev`` builds (fused row transforms on CPUs)."""
    return [("autofocus.cl", {"REAL_DOUBLE": int(double), "AF_FUSED": fused})
            for double in ((False, True) if dev.fp64 else (False,)) for fused in ((0, 1) if dev.is_cpu else (0,))]


def pulse_mask(mask: Any, shape: tuple) -> np.ndarray:
    """(N,) bool: the pulses with at least one observed sample."""
    from ..aperture import bool_mask

    d = bool_mask(mask)
    m, n = shape
    if d.shape == (n,):
        return d.copy()
    if d.shape == (m, n):
        return d.any(axis=0)
    raise ClisarValueError(f"mask: expected shape ({m}, {n}) or ({n},) (per pulse), got {d.shape}")


#: a sample beyond this many times the median magnitude of its frequency over the neighbouring
#: observed pulses is taken for an impulse (Class A noise) and left out of the estimates (not out
#: of the corrected data); the target's own samples change slowly from pulse to pulse
_SPIKE = 6.0
_SPIKE_PULSES = 9


def _running_median(a: np.ndarray, k: int) -> np.ndarray:
    """The median of each row's k nearest values (the edges repeated): scipy.ndimage's
    median_filter(a, size=(1, k), mode="nearest"), by a partition of a sliding window, which
    takes 2.5× less time here."""
    h = k // 2
    w = np.lib.stride_tricks.sliding_window_view(np.pad(a, ((0, 0), (h, k - 1 - h)), mode="edge"), k, axis=1)
    return np.partition(w, h, axis=2)[..., h]


def despiked(data: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Complex128 copy of the observed pulses with impulsive samples and missing pulses set to
    zero: the estimates then follow the target, not the impulses (a Class A impulse in one sample
    spreads over every range bin of its pulse). A sample is impulsive when its magnitude exceeds
    6× the median of its frequency over the 9 nearest observed pulses."""
    z = np.where(obs[None, :], data, 0).astype(np.complex128)
    idx = np.flatnonzero(obs)
    if idx.size >= 3:
        mag = np.abs(z[:, idx])
        local = _running_median(mag, min(_SPIKE_PULSES, idx.size))
        floor = 1e-3 * float(np.median(mag))  # rows of zeros: no division into impulses
        sub = z[:, idx]
        sub[mag > _SPIKE * np.maximum(local, floor)] = 0
        z[:, idx] = sub
    return z


def _data(data) -> np.ndarray:
    a = np.asarray(data)
    if a.ndim != 2 or not np.iscomplexobj(a):
        raise ClisarTypeError(f"data: expected a complex (M frequencies, N pulses) array, got {a.dtype} {a.shape}")
    if not np.isfinite(a).all():
        raise ClisarValueError(f"data: expected finite samples, got {int((~np.isfinite(a)).sum())} NaN or infinite")
    return a


def image_entropy(intensity: np.ndarray) -> float:
    """Entropy −Σ p·ln p of an intensity map normalised to sum 1."""
    s = float(intensity.sum())
    if not s > 0:
        return 0.0
    p = intensity[intensity > 0] / s
    return float(-(p * np.log(p)).sum())


def renyi_entropy(intensity: np.ndarray, order: float = 1.0) -> float:
    """Rényi entropy ln(Σ p^α)/(1 − α) of order α = ``order`` of an intensity map normalised to
    sum 1; order 1 is :func:`image_entropy` (its limit)."""
    if order == 1.0:
        return image_entropy(intensity)
    s = float(intensity.sum())
    if not s > 0:
        return 0.0
    p = intensity[intensity > 0] / s
    return float(np.log((p ** order).sum()) / (1.0 - order))


# ---------------------------------------------------------------------------------------------
# range alignment
# ---------------------------------------------------------------------------------------------
#: range profiles are oversampled this many times for alignment (magnitudes of critically
#: sampled profiles change shape under fractional shifts, which biases their correlation)
_OVERSAMPLE = 8


def entropy_order_for(order: float | str, obs: np.ndarray, image: str = "rd") -> float:
    """The entropy order to minimise: ``order`` itself, or for "auto" ENTROPY_ORDER_FULL where
    every pulse of ``obs`` (N,) is observed and the search runs on the range-Doppler ``image``,
    else 1. The Rényi order weighs the image's faint cells more than the Shannon entropy does:
    on a full aperture those are the extended target's, which the glints would otherwise
    outweigh; with missing pulses they are mostly the gaps' sidelobes. On the polar-format
    image (``image`` "polar") its start, PGA on migrating profiles, is far enough off that the
    lower order's search more often stops in a local minimum. A pulse counts as observed when
    any of its samples is (:func:`pulse_mask`)."""
    if isinstance(check_order_name(order), str):
        return ENTROPY_ORDER_FULL if image == "rd" and bool(np.all(obs)) else 1.0
    return float(order)


def check_order_name(order):
    """``order`` itself, when it is a number or "auto"; any other string is refused."""
    if isinstance(order, str) and order != "auto":
        raise ClisarValueError(f"entropy_order: expected 'auto' or a number in [0.5, 1], got {order!r}")
    return order


def _order(obs: np.ndarray) -> np.ndarray:
    """Observed pulse indices from the centre of the CPI outwards (alternating sides)."""
    idx = np.flatnonzero(obs)
    c = (obs.size - 1) / 2
    return idx[np.argsort(np.abs(idx - c), kind="stable")]


def _subbin(c: np.ndarray, k: int) -> float:
    """Parabolic refinement of the peak of cyclic c at k."""
    m = c.size
    a, b, d = c[(k - 1) % m], c[k], c[(k + 1) % m]
    den = a - 2 * b + d
    return float(k + (0.5 * (a - d) / den if den < 0 else 0.0))


def _ramp(m: int, shifts_bins: np.ndarray) -> np.ndarray:
    """(M, n) exp(+j2π·m·s/M): moves each pulse's profile s bins toward lower range (data indexed
    m = 0..M−1 from the lowest frequency)."""
    return np.exp(2j * np.pi * np.multiply.outer(np.arange(m), shifts_bins) / m)


def _magnitudes(data: np.ndarray) -> np.ndarray:
    """(U·M, n) magnitudes of the profiles, oversampled U times (zero-padded spectra)."""
    m = data.shape[0]
    return np.abs(np.fft.ifft(data, n=_OVERSAMPLE * m, axis=0))


def _lag(c: np.ndarray, k: int) -> float:
    """The sub-sample lag at peak k of a cyclic correlation, in [−L/2, L/2)."""
    s = _subbin(c, k)
    return (s + c.size / 2) % c.size - c.size / 2


def _correlation_shifts(data: np.ndarray, obs: np.ndarray, mag: np.ndarray) -> np.ndarray:
    """(N,) bins: each observed profile's shift against the running sum of the aligned ones
    (from the CPI centre outwards), then against the sum of all of them (two passes: no drift).
    ``mag``: :func:`_magnitudes` of the observed pulses, in pulse order. The correlations run on
    the real spectra of the magnitudes; the running sum is kept there (a whole-sample roll is a
    linear phase). Pulses are rows here (contiguous transforms: the serial loop took 3× longer
    on columns)."""
    m, n = data.shape
    u = _OVERSAMPLE
    shifts = np.full(n, np.nan)
    order = _order(obs)
    if order.size == 0:
        return shifts
    big = mag.shape[0]
    spec = np.fft.rfft(mag.T[np.searchsorted(np.flatnonzero(obs), order)], axis=1)  # from the CPI centre outwards
    roll = (2j * np.pi / big) * np.arange(spec.shape[1])  # a roll by −k samples: exp(k·roll)
    ref = spec[0].copy()
    est = np.zeros(order.size)
    for col in range(1, order.size):
        c = np.fft.irfft(spec[col] * np.conj(ref), n=big)
        est[col] = _lag(c, int(np.argmax(c))) / u
        ref += spec[col] * np.exp(roll * round(est[col] * u))
    shifts[order] = est
    shifts = _unwrap(shifts, m)
    idx = np.flatnonzero(obs)
    rows = np.ascontiguousarray(data[:, idx].T)
    for _ in range(2):
        aligned = np.fft.rfft(np.abs(np.fft.ifft(rows * _ramp(m, shifts[idx]).T, n=big, axis=1)), axis=1)
        c = np.fft.irfft(aligned * np.conj(aligned.sum(axis=0)), n=big, axis=1)
        peaks = np.argmax(c, axis=1)
        for col, j in enumerate(idx):
            shifts[j] += _lag(c[col], int(peaks[col])) / u
        shifts[idx] -= np.median(shifts[idx])
    return shifts


def _unwrap(shifts: np.ndarray, m: int) -> np.ndarray:
    """Unwrap cyclic bin estimates along the observed pulses (period M)."""
    out = shifts.copy()
    ok = np.isfinite(out)
    if ok.sum() > 1:
        out[ok] = np.unwrap(out[ok], period=m)
        out[ok] -= m * np.round(np.median(out[ok]) / m)
    return out


def _entropy_walk(data: np.ndarray, obs: np.ndarray, shifts: np.ndarray, objective=None) -> np.ndarray:
    """Shifts s(τ) = s_0 + c·τ (τ the pulse index normalised to [−1, 1]) minimising the entropy
    of the summed intensity profile (oversampled): the linear range walk, from a least-squares fit
    to ``shifts``, by Brent's method on c. ``objective``: that entropy as a function of the
    observed pulses' shifts (None: NumPy's)."""
    from scipy.optimize import minimize_scalar

    m, n = data.shape
    idx = np.flatnonzero(obs)
    tau = (idx - (n - 1) / 2) / max((n - 1) / 2, 1)
    base = np.median(shifts[idx])
    start = float(np.polyfit(tau, shifts[idx] - base, 1)[0]) if idx.size > 1 else 0.0
    sub = data[:, idx]

    def f(c):
        if objective is not None:  # the device's: the entropy of the shifted observed profiles' sum
            return objective(base + c * tau)
        return image_entropy((_magnitudes(sub * _ramp(m, base + c * tau)) ** 2).sum(axis=1))

    # a relative 1e-4 of the walk (5e-3 bins on the default pass's 50) leaves the estimate's error
    # at its 0.07–0.09 bins RMS; 1e-5 cost 1–6 more evaluations
    res = minimize_scalar(f, bracket=(start - 0.25, start + 0.25), method="brent", options={"xtol": 1e-4})
    c = float(res.x) if res.success and res.fun <= f(start) else start
    out = np.full(n, np.nan)
    out[idx] = base + c * tau
    return out


def range_align_numpy(data: np.ndarray, mask: Any, method: str = "correlation") -> tuple[np.ndarray, np.ndarray]:
    """(aligned data (M, N), estimated profile shift (N,) in range bins, NaN for missing pulses,
    relative to the observed pulse nearest the CPI centre). The correction moves each profile
    back by its shift, exp(+j2π·m·s_n/M): the envelope only (the carrier phase a residual range
    also carries is the phase autofocus's to estimate)."""
    return _range_align(data, mask, method)


def _range_align(data, mask, method: str, objective=None) -> tuple[np.ndarray, np.ndarray]:
    """Both engines' range alignment: the checks, the impulses left out, the envelope
    correlation, and for "entropy" the linear walk minimising ``objective(z, obs, mag)`` (a
    factory of the entropy as a function of the observed pulses' shifts; None: NumPy's)."""
    a = _data(data)
    if method not in RANGE_ALIGNMENT or method == "none":
        raise ClisarValueError(f"range_alignment: expected 'correlation' or 'entropy', got {method!r}")
    obs = pulse_mask(mask, a.shape)
    z = despiked(a, obs)
    mag = _magnitudes(z[:, obs])  # the observed pulses' oversampled profiles, computed once
    shifts = _correlation_shifts(z, obs, mag)
    if method == "entropy":
        shifts = _entropy_walk(z, obs, shifts, objective=None if objective is None else objective(z, obs, mag))
    return _aligned(a, shifts)


def _aligned(data: np.ndarray, shifts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(data aligned by ``shifts`` counted from the observed pulse nearest the CPI centre, those
    shifts)."""
    ok = np.isfinite(shifts)
    if ok.any():
        idx = np.flatnonzero(ok)
        shifts = shifts - shifts[idx[np.argmin(np.abs(idx - (shifts.size - 1) / 2))]]
    return apply_range_correction(data, shifts), shifts


def apply_range_correction(data: np.ndarray, shift_bins: np.ndarray) -> np.ndarray:
    """``data`` times exp(+j2π·m·s_n/M): moves pulse n's profile s_n bins toward lower range
    (NaN: left alone)."""
    a = np.asarray(data)
    s = np.nan_to_num(np.asarray(shift_bins, np.float64))
    return (a * _ramp(a.shape[0], s)).astype(a.dtype)


# ---------------------------------------------------------------------------------------------
# phase autofocus
# ---------------------------------------------------------------------------------------------
def _mean_slope(v: np.ndarray) -> float:
    """The linear phase (rad per pulse) that best matches the phasors ``v`` (N,), zero where
    missing: the peak of their DFT, oversampled 8 times and refined by a parabola — the image
    shift a phase history carries, however wrapped its samples are."""
    n = v.size
    big = 8 * max(n, 1)
    c = np.abs(np.fft.fft(v, n=big)) ** 2
    return 2 * np.pi * _lag(c, int(np.argmax(c))) / big


def _without_shift(v: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Phasors ``v`` (N,) without their linear phase and constant (:func:`_mean_slope`): a
    correction that focuses without moving the image. Entropy and sharpness do not see a shift,
    so an estimate's linear term is arbitrary; left in, it can wrap the target across the
    image's edge."""
    w = np.where(obs, v, 0)
    b = _mean_slope(w)
    ramp = np.exp(-1j * b * np.arange(v.size))
    c = np.sum(w * ramp)
    return np.where(obs, v * ramp * (np.conj(c) / abs(c) if abs(c) > 0 else 1.0), v)


def phase_difference(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N,) estimate − truth over the estimated pulses (NaN elsewhere), without its constant and
    linear terms: the error of a phase known up to those. The difference is taken per pulse
    modulo 2π, its linear phase (:func:`_mean_slope`) removed, then unwrapped along the pulses
    and detrended (least squares), so a steep linear term cannot defeat the unwrapping."""
    ok = np.isfinite(estimate)
    d = np.full(estimate.size, np.nan)
    if not ok.any():
        return d
    e = np.where(ok, np.exp(1j * (np.nan_to_num(estimate) - np.nan_to_num(truth))), 0)
    e = e * np.exp(-1j * _mean_slope(e) * np.arange(e.size))
    d[ok] = np.unwrap(np.angle(e[ok]))
    return detrend_phase(np.nan_to_num(d), ok)


def _raw_and_detrended(v: np.ndarray, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the phase −arg v that corrects the data, NaN where missing; it without constant and
    linear terms)."""
    raw = -np.angle(v)
    raw[~obs] = np.nan
    return raw, detrend_phase(np.unwrap(np.nan_to_num(raw)), obs)


def _pga_width(avg: np.ndarray, width: int, k: int) -> int:
    """PGA's window for iteration k: the whole aperture first, then the −10 dB extent of the
    averaged centred intensity ``avg`` (N,), at most the previous ``width``, at least 5 cells."""
    n = avg.size
    if k == 1:
        return n
    above = np.flatnonzero(avg >= avg.max() * 10 ** (-1.0))
    est = int(2 * max(abs(above - n // 2).max(), 2) + 1)
    return max(min(width, est), 5)


def _pga_rows(m: int) -> int:
    """How many of m range bins PGA keeps: those at or above the 80th percentile of the bins'
    peak intensities (as many as ``np.quantile(·, 0.8)`` keeps of distinct values)."""
    return max(m - math.ceil(0.8 * (m - 1)), 1)


def _pga_increment(dphi: np.ndarray, idx: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """(N,) the integrated phase differences between consecutive observed pulses ``idx``,
    without constant and linear terms (0 at missing pulses)."""
    inc = np.zeros(obs.size)
    inc[idx[1:]] = np.cumsum(dphi)
    return np.nan_to_num(detrend_phase(inc, obs))


def apply_phase_correction(data: np.ndarray, phase_rad: np.ndarray) -> np.ndarray:
    """``data`` times exp(−jφ_n) (NaN: left alone)."""
    a = np.asarray(data)
    p = np.nan_to_num(np.asarray(phase_rad, np.float64))
    return (a * np.exp(-1j * p)[None, :]).astype(a.dtype)


def detrend_phase(phase: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """(N,) ``phase`` without its constant and linear terms (least squares over the observed
    pulses ``obs``; NaN elsewhere): the part of a phase history that focuses."""
    out = np.full(phase.size, np.nan)
    idx = np.flatnonzero(obs)
    if idx.size == 0:
        return out
    if idx.size == 1:
        out[idx] = 0.0
        return out
    t = idx - idx.mean()  # the least-squares line in closed form (polyfit's lstsq costs 10× more here)
    y = phase[idx]
    out[idx] = y - y.mean() - t * (float(t @ y) / float(t @ t))
    return out


def pga_numpy(data: np.ndarray, mask: Any, *, iterations: int = _PGA_ITER, tol_rad: float = 1e-3
              ) -> tuple[np.ndarray, np.ndarray, int]:
    """(corrected data, φ̂ (N,) rad, NaN where missing, iterations) by PGA. The data are corrected
    with the estimate itself; φ̂ is returned without its constant and linear terms (least squares
    over the observed pulses), the part that focuses."""
    a = _data(data)
    obs = pulse_mask(mask, a.shape)
    return _pga_numpy(a, obs, _profiles(a, obs), iterations, tol_rad)


def _pga_numpy(a: np.ndarray, obs: np.ndarray, g: np.ndarray, iterations: int, tol_rad: float):
    """:func:`pga_numpy` on the range profiles g (rows holding the target, N) of ``a``."""
    m, n = g.shape
    idx = np.flatnonzero(obs)
    total = np.zeros(n)
    width = n
    k = 0
    for k in range(1, iterations + 1):
        x = np.fft.ifft(g * np.exp(-1j * total)[None, :], axis=1)  # (range, cross-range)
        power = np.abs(x) ** 2
        peak = np.argmax(power, axis=1)
        strength = power[np.arange(m), peak]
        rows = np.sort(np.argsort(-strength, kind="stable")[:_pga_rows(m)])  # the brightest fifth of the range bins
        xs = np.stack([np.roll(x[r], n // 2 - peak[r]) for r in rows])
        width = _pga_width((np.abs(xs) ** 2).sum(axis=0), width, k)
        win = np.zeros(n)
        win[n // 2 - width // 2:n // 2 + width // 2 + 1] = 1.0
        gg = np.fft.fft(xs * win[None, :], axis=1)  # back to pulses
        inc = _pga_increment(np.angle((gg[:, idx[1:]] * np.conj(gg[:, idx[:-1]])).sum(axis=0)), idx, obs)
        total += inc
        width = max(width // 2, 5)
        if float(np.sqrt(np.mean(inc[idx] ** 2))) < tol_rad:
            break
    raw, phase = _raw_and_detrended(_without_shift(np.exp(-1j * total), obs), obs)
    return apply_phase_correction(a, raw), phase, k


def _entropy_start(a, obs, g, start, pga):
    """(the starts of the search (S, N), PGA's iterations): ``start`` as given, or "pga":
    ``pga(a, obs, g)`` and, where pulses are missing, zero besides. Across the gaps PGA's phase
    differences are between pulses the target has turned between, so its estimate is poor there
    (1.6–1.8 rad RMS on two seeds of the default pass at +10 dB, 0.4–0.5 on a full aperture), and
    the search from it can stop in a local minimum that the one from zero avoids, or the reverse."""
    if isinstance(_check_start(start), str):  # "pga"
        _, phi, k0 = pga(a, obs, g)
        return pga_starts(phi, obs), k0
    return _start_phase(start, a.shape[1])[None, :], 0


def pga_starts(phi: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """(S, N) the starts of a search from PGA's estimate ``phi`` (N,, NaN where missing): that
    estimate, and zero besides where any pulse of ``obs`` is missing (:func:`_entropy_start`)."""
    first = np.nan_to_num(np.asarray(phi, np.float64))
    return first[None, :] if obs.all() else np.stack([first, np.zeros(first.size)])


def _check_start(start):
    if isinstance(start, str) and start != "pga":
        raise ClisarValueError(f"start: expected a phase (N,), None or 'pga', got {start!r}")
    return start


def _start_phase(start, n: int) -> np.ndarray:
    return np.zeros(n) if start is None else np.nan_to_num(np.asarray(start, np.float64))


def _entropy_terms(inten: np.ndarray, order: float, fixed_energy: bool = False) -> tuple[float, float, np.ndarray]:
    """(H, s, w) of an image's intensities I: its entropy of order ``order`` (p = I/S, S = ΣI) and
    the weights with ∂H/∂I = −s·w. Shannon: s = 1/S, w = ln p + H. Rényi (order α in [0.5, 1)):
    with e = I^(α−1) − 1 and E = ΣI·e (so ΣI^α = S + E, kept apart for its precision as α → 1),
    H = ln S + ln(1 + E/S)/(1 − α), s = α/(S + E), w = (E/S − e)/(1 − α). w = 0 where I = 0
    (no amplitude to weight). ``fixed_energy``: S is the same for every correction (the
    range-Doppler image of unit-energy profiles), where a constant added to w changes no gradient:
    then w = 1 + ln I or e/(α − 1), as ``af_entropy_pass`` computes them."""
    pos = inten > 0
    total = float(inten.sum())
    if not total > 0:
        return 0.0, 0.0, np.zeros(inten.shape)
    ln_i = np.log(np.where(pos, inten, 1.0))
    if order == 1.0:
        h, scale = _entropy_of_sums(total, float((inten * ln_i).sum()), order)
        w = 1.0 + ln_i if fixed_energy else ln_i - math.log(total) + h
    else:
        e = np.expm1((order - 1.0) * ln_i)
        dev = float((inten * e).sum())
        h, scale = _entropy_of_sums(total, dev, order)
        w = e / (order - 1.0) if fixed_energy else (dev / total - e) / (1.0 - order)
    return h, scale, np.where(pos, w, 0.0)


def _evaluate_numpy(g: np.ndarray, v: np.ndarray, order: float) -> tuple[float, float, np.ndarray]:
    """(H, s, z) of :func:`_minimise_entropy` for unit-energy profiles g (R, N) and phasors v (N,)."""
    x = np.fft.ifft(g * v[None, :], axis=1, norm="ortho")
    h, scale, w = _entropy_terms(np.abs(x) ** 2, order, fixed_energy=True)
    return h, scale, (np.conj(g) * np.fft.fft(w * x, axis=1, norm="ortho")).sum(axis=0)


def _entropy_gradient(v: np.ndarray, scale: float, z: np.ndarray) -> np.ndarray:
    """∂H/∂φ̂_n = −2·s·Im(v_n·conj z_n) (N,) from an evaluation's (s, z) (:func:`_minimise_entropy`)."""
    return -2.0 * scale * np.imag(v * np.conj(z))


def _minimise_entropy(evaluate, starts: np.ndarray, obs: np.ndarray, iterations: int,
                      tol_rad: float) -> tuple[np.ndarray, int, np.ndarray]:
    """The search both engines share: L-BFGS (:func:`_lbfgs`) on the observed pulses' phases,
    from each φ̂ of ``starts`` (S, N) in turn, until an iteration changes them by less than
    ``tol_rad`` RMS; the search that ends at the lowest entropy is kept. ``evaluate(v)``
    images the unit-energy profiles corrected by the phasors v = exp(−jφ̂) (N,) and returns the
    entropy H, the gradient's scale s and z (N,), z_n = Σ_r conj(g[r, n])·Fᴴ(w·X)[r, n] with the
    weights w and s of :func:`_entropy_terms` (the model's Aᴴ and A in place of F and Fᴴ for
    :func:`entropy_autofocus_model`): ∂H/∂φ̂_n = −2·s·Im(v_n·conj z_n). Returns (v, iterations
    of all the searches, entropy per iteration of the one kept)."""
    idx = np.flatnonzero(obs)
    n = starts.shape[1]

    def phasors(p):
        phi = np.zeros(n)
        phi[idx] = p
        v = np.exp(-1j * phi)
        v[~obs] = 1.0
        return v

    def f(p):
        v = phasors(p)
        h, scale, z = evaluate(v)
        return h, _entropy_gradient(v, scale, z)[idx]

    if not idx.size:
        return phasors(idx.astype(np.float64)), 0, np.zeros(1)
    best, total = None, 0
    for phi0 in starts if iterations > 0 else starts[:1]:  # without a search, the first start as it is
        p, hist = _lbfgs(f, phi0[idx].astype(np.float64), iterations, tol_rad)
        total += len(hist) - 1
        if best is None or hist[-1] < best[1][-1]:
            best = p, hist
    return phasors(best[0]), total, np.asarray(best[1])


#: the corrections L-BFGS keeps: 20 saved 5–10 % of the evaluations of a search, not their time
_LBFGS_MEMORY = 10
#: rejected steps before L-BFGS drops its memory (scipy's L-BFGS-B allows 20)
_LBFGS_BACKTRACKS = 20


def _lbfgs(fg, x0: np.ndarray, iterations: int, tol: float) -> tuple[np.ndarray, list]:
    """(x, f per iteration): L-BFGS (Nocedal & Wright, Algorithm 7.4, two-loop recursion with the
    scaling γ = sᵀy/yᵀy) from x0 for f with gradient, ``fg(x) = (f, ∇f)``, until a step moves x
    by less than ``tol`` RMS or after ``iterations``. The step length backtracks (halving at
    worst, by the quadratic through f, f' and the rejected value) until it decreases f
    sufficiently (Armijo, 1e-4), so no iteration raises f; after _LBFGS_BACKTRACKS rejected
    steps, or a direction that does not descend, the memory is dropped and the next iteration
    takes the gradient's direction (the search ends where even that fails). A pair with
    sᵀy ≤ 1e-12·yᵀy (a non-convex stretch) is not kept. The first step moves x by unit length,
    as scipy's L-BFGS-B does. Written out because the searches here are a few dozen iterations
    of a 0.3 ms evaluation, against which scipy's per-iteration bookkeeping (0.2 ms on the
    2-core CPU) is not small."""
    x = x0.copy()
    f, g = fg(x)
    hist = [float(f)]
    pairs: list = []  # (s, y, 1/sᵀy), oldest first
    for _ in range(iterations):
        q = g.copy()
        alphas = []
        for s, y, rho in reversed(pairs):
            a = rho * float(s @ q)
            q -= a * y
            alphas.append(a)
        if pairs:
            s, y, _ = pairs[-1]
            q *= float(s @ y) / float(y @ y)
        else:
            gn = float(np.linalg.norm(g))
            q *= 1.0 / gn if gn > 0 else 0.0
        for (s, y, rho), a in zip(pairs, reversed(alphas)):
            q += s * (a - rho * float(y @ q))
        d = -q
        slope = float(g @ d)
        t, accepted = 1.0, False
        for _ in range(_LBFGS_BACKTRACKS if slope < 0 else 0):
            x_new = x + t * d
            f_new, g_new = fg(x_new)
            if f_new <= f + 1e-4 * t * slope:
                accepted = True
                break
            curv = f_new - f - slope * t
            t = max(0.5 * t if not curv > 0 else -slope * t * t / (2.0 * curv), 0.1 * t)
        if not accepted:
            if not pairs:  # not even the gradient's direction decreases f
                return x, hist
            pairs.clear()
            continue
        s, y = x_new - x, g_new - g
        sy = float(s @ y)
        if sy > 1e-12 * float(y @ y):
            pairs.append((s, y, 1.0 / sy))
            if len(pairs) > _LBFGS_MEMORY:
                pairs.pop(0)
        x, f, g = x_new, f_new, g_new
        hist.append(float(f))
        if float(np.sqrt(np.mean(s * s))) < tol:
            break
    return x, hist


def entropy_autofocus_numpy(data: np.ndarray, mask: Any, *, start: np.ndarray | str | None = None,
                            iterations: int = _ENTROPY_ITER, tol_rad: float = _ENTROPY_TOL, order: float = 1.0
                            ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """(corrected data, φ̂ (N,) detrended like :func:`pga_numpy`'s, iterations, entropy per
    iteration of the search kept): the phases that minimise the entropy of order ``order`` (1:
    Shannon; the Rényi entropy otherwise, :func:`renyi_entropy`) of the image of the target's
    range bins, by L-BFGS with its analytic gradient (module docstring), from ``start`` (φ̂;
    None: zero; "pga": PGA's estimate on the same profiles and, where pulses are missing, zero
    as well, the lower of the two minima kept; the iterations count PGA's and both searches').
    No iteration raises the entropy (the line search's sufficient decrease)."""
    a = _data(data)
    obs = pulse_mask(mask, a.shape)
    g = _profiles(a, obs)
    starts, k0 = _entropy_start(a, obs, g, start, lambda a, obs, g: _pga_numpy(a, obs, g, _PGA_ITER, 1e-3))
    return _entropy_search(a, obs, g, starts, k0, lambda g: (lambda v: _evaluate_numpy(g, v, order)),
                           iterations, tol_rad)


def _entropy_search(a, obs, g, starts, k0, evaluator, iterations: int, tol_rad: float):
    """Minimum-entropy autofocus after the start, for both engines and models: the search's
    input g (the range profiles (R, N), or a model's samples (M, N)) scaled to unit energy,
    ``evaluator(g)`` (the evaluation of :func:`_minimise_entropy` on it) searched from
    ``starts``, and the data ``a`` corrected; the return of :func:`entropy_autofocus_numpy`
    (``k0``: the start's iterations). An input without energy leaves the data as they are."""
    energy = float((np.abs(g) ** 2).sum())
    if energy > 0:
        v, k, hist = _minimise_entropy(evaluator(g / math.sqrt(energy)), starts, obs, iterations, tol_rad)
    else:
        v, k, hist = np.ones(a.shape[1], np.complex128), 0, np.zeros(1)
    raw, phase = _raw_and_detrended(_without_shift(v, obs), obs)
    return apply_phase_correction(a, raw), phase, k0 + k, hist


def _evaluate_model(op: Any, s: np.ndarray, v: np.ndarray, order: float) -> tuple[float, float, np.ndarray]:
    """(H, s, z) of :func:`_minimise_entropy` on the image op.adjoint(S·v) of data S (M, N)."""
    x = op.adjoint(s * v[None, :])
    h, scale, w = _entropy_terms(np.abs(x) ** 2, order)
    return h, scale, (np.conj(s) * op.forward(w * x)).sum(axis=0)


def entropy_autofocus_model(data: np.ndarray, mask: Any, op: Any, *, start: np.ndarray | None = None,
                            iterations: int = _ENTROPY_ITER, tol_rad: float = _ENTROPY_TOL, order: float = 1.0
                            ) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """:func:`entropy_autofocus_numpy`'s search on the image of another imaging model: X =
    ``op.adjoint`` of the corrected data (the polar-format image of
    :class:`~clisar.imaging.polar.PolarOperator`, on the device, or of its NumPy twin
    :class:`~clisar.imaging.polar.DirectPolarOperator`), its gradient through ``op.forward``,
    z_n = Σ_m conj(S[m, n])·A(w·X)[m, n]. Where the target migrates through range cells the
    range-Doppler image blurs by the migration itself, which a per-pulse phase then partly
    "focuses"; the polar-format image does not. The image's energy is not the same for every
    correction here, so the weights keep their constants (:func:`_entropy_terms`). ``start``: a
    phase (N,) such as PGA's on the range-Doppler profiles, several (S, N) (the search from each,
    the lowest minimum kept), or None (zero)."""
    a = _data(data)
    obs = pulse_mask(mask, a.shape)
    s = np.where(op.d, despiked(a, obs), 0).astype(np.complex128)
    return _entropy_search(a, obs, s, np.atleast_2d(_start_phase(start, a.shape[1])), 0,
                           lambda s: (lambda v: _evaluate_model(op, s, v, order)), iterations, tol_rad)


# ---------------------------------------------------------------------------------------------
# sparse imaging with joint phase estimation, and registration
# ---------------------------------------------------------------------------------------------
def model_data(image: np.ndarray) -> np.ndarray:
    """The range-Doppler model's data of an fftshifted (M, N) image: fft2(ifftshift(X)), unitary."""
    return np.fft.fft2(np.fft.ifftshift(np.asarray(image, np.complex128)), norm="ortho")


def pulse_phase_update(data: np.ndarray, model: np.ndarray, d: np.ndarray, *, robust_from: np.ndarray | None = None,
                       iterations: int = 5) -> np.ndarray:
    """(N,) φ_n = arg Σ_m w·conj(model[m, n])·data[m, n] over the observed samples: the per-pulse
    phase that best fits ``data`` = exp(jφ_n)·``model`` in least squares (w = 1), or, from the
    current phase ``robust_from``, the least-absolute-deviations fit of the robust losses by
    ``iterations`` reweighted steps (w = 1/|r|, r the residual at the previous step; each lowers
    Σ|r|) (NaN where a pulse has no observed sample or no model energy)."""
    y = np.where(d, data, 0)
    if robust_from is None:
        z = (np.conj(model) * y).sum(axis=0)
    else:
        phi = np.nan_to_num(robust_from)
        for _ in range(max(int(iterations), 1)):
            r = np.abs(data - np.exp(1j * phi)[None, :] * model)
            w = 1.0 / np.maximum(r, 1e-6 * max(float(np.median(r[d])) if d.any() else 1.0, 1e-300))
            z = (w * np.conj(model) * y).sum(axis=0)
            phi = np.where(np.abs(z) > 0, np.angle(z), phi)
    out = np.angle(z)
    out[np.abs(z) == 0] = np.nan
    return out


def joint(data: np.ndarray, mask: Any, solve, *, start: np.ndarray | None = None, rounds: int = 30,
          tol_rad: float = 1e-3) -> tuple[Any, np.ndarray, int]:
    """Sparse imaging alternating with the per-pulse phase: ``solve(corrected data)`` returns an
    :class:`~clisar.imaging.ImagingResult` on the range-Doppler model; each round corrects the data
    with the current φ̂, solves, and sets φ̂ to :func:`pulse_phase_update` of the data against the
    solution's model data, while the solve's objective decreases. Returns (the best round's
    result, its φ̂ (N,) raw, rounds)."""
    a = _data(data)
    m, n = a.shape
    from ..aperture import bool_mask

    d = bool_mask(mask)
    d = np.broadcast_to(d[None, :], (m, n)) if d.shape == (n,) else d
    obs = d.any(axis=0)
    phi = np.zeros(n) if start is None else np.nan_to_num(np.asarray(start, np.float64)).copy()
    clean = despiked(a, obs)  # the fit follows the target, not the impulses
    best, best_phi, k = None, phi, 0
    for k in range(1, rounds + 1):
        res = solve(apply_phase_correction(a, phi))
        # the objective is comparable across rounds (the correction is unitary per pulse): a round
        # that does not lower it ends the alternation, keeping the best one
        if best is not None and not res.objective < best.objective:
            break
        best, best_phi = res, phi
        if not np.any(res.image):
            break
        new = pulse_phase_update(clean, model_data(res.image), d & (clean != 0),
                                 robust_from=(phi if getattr(res, "loss", "l2") != "l2" else None))
        new = np.where(np.isfinite(new), new, phi)
        change = float(np.sqrt(np.mean(np.angle(np.exp(1j * (new - phi)))[obs] ** 2))) if obs.any() else 0.0
        phi = new
        if change < tol_rad:
            break
    phi = np.asarray(best_phi, np.float64).copy()
    phi[~obs] = np.nan
    return best, phi, k


def _shift(image: np.ndarray, di: float, dj: float) -> np.ndarray:
    """An fftshifted image with its content moved by (di, dj) cells, as linear phases on its data
    (fft2 of the ifftshifted image, indices 0..M−1, 0..N−1): the exact inverse of such phases."""
    m, n = image.shape
    data = np.fft.fft2(np.fft.ifftshift(image))
    ramp = np.exp(-2j * np.pi * (np.arange(m)[:, None] * di / m + np.arange(n)[None, :] * dj / n))
    return np.fft.fftshift(np.fft.ifft2(data * ramp))


def register(image: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``image`` moved (to a fraction of a cell, by linear phases on its data) to where its
    magnitude best matches ``reference``'s: an image focused with a phase known up to a linear
    term lands shifted, and an error against a reference is read after this. The whole-cell
    shift comes from the magnitudes' circular cross-correlation, the fraction from maximising
    that correlation along each axis (golden section, twice)."""
    a = np.asarray(image, np.complex128)
    r = np.abs(np.asarray(reference))
    c = np.fft.ifft2(np.fft.fft2(r) * np.conj(np.fft.fft2(np.abs(a)))).real
    i, j = np.unravel_index(int(np.argmax(c)), c.shape)
    d = [float((i + c.shape[0] / 2) % c.shape[0] - c.shape[0] / 2), float((j + c.shape[1] / 2) % c.shape[1] - c.shape[1] / 2)]

    def score(di, dj):
        return -float((np.abs(_shift(a, di, dj)) * r).sum())

    gr = (math.sqrt(5) - 1) / 2
    for _ in range(2):
        for axis in (0, 1):
            lo, hi = d[axis] - 1.0, d[axis] + 1.0

            def f(x):
                return score(x, d[1]) if axis == 0 else score(d[0], x)

            x1, x2 = hi - gr * (hi - lo), lo + gr * (hi - lo)
            f1, f2 = f(x1), f(x2)
            for _ in range(20):
                if f1 < f2:
                    hi, x2, f2 = x2, x1, f1
                    x1 = hi - gr * (hi - lo)
                    f1 = f(x1)
                else:
                    lo, x1, f1 = x1, x2, f2
                    x2 = lo + gr * (hi - lo)
                    f2 = f(x2)
            d[axis] = 0.5 * (lo + hi)
    return _shift(a, d[0], d[1])


# ---------------------------------------------------------------------------------------------
# device engine: the same iterations, FFTs through the provider, reductions in kernels
# ---------------------------------------------------------------------------------------------
#: a CPU device runs the transforms along pulses inside the autofocus kernels up to this many
#: pulses (a power of two): there a launch or a mapped host FFT costs more than the arithmetic
_FUSED_MAX_PULSES = 2048


class _Engine:
    """Buffers, a 1-D (along rows) FFT plan and the kernels of ``kernels/autofocus.cl`` for one
    (rows, columns) shape on one device."""

    def __init__(self, device: Any, shape: tuple, precision: str, fft: str, fused: bool | None = False):
        from ..device import get_device
        from ..fft import fft_plan

        if precision not in ("single", "double"):
            raise ClisarValueError(f"precision: expected 'single' or 'double', got {precision!r}")
        self.dev = get_device(device)
        self.q = self.dev.queue
        self.double = precision == "double"
        self.real = np.float64 if self.double else np.float32
        self.cplx = np.complex128 if self.double else np.complex64
        self.shape = tuple(int(v) for v in shape)
        n = self.shape[1]
        ok = n >= 2 and n & (n - 1) == 0 and n <= _FUSED_MAX_PULSES
        if fused and not ok:
            raise ClisarValueError(f"fused: transforms inside the kernels need a power-of-two pulse count up to "
                                   f"{_FUSED_MAX_PULSES}, got {n}")
        if fused and not self.dev.is_cpu:  # each work-item holds a whole row in private memory
            raise ClisarValueError(f"fused: transforms inside the kernels are a CPU device's path; "
                                   f"{self.dev.info.describe()} uses the FFT provider (fused=None or False)")
        #: whether the kernels transform the rows themselves (None: on a CPU device when n allows it)
        self.fused = bool(self.dev.is_cpu and ok) if fused is None else bool(fused)
        self.plan = fft_plan(self.dev, self.shape, self.cplx, fft, ndim=1)
        names = ["af_scale_columns", "af_entropy_pass", "af_me_z", "af_row_peak", "af_pga_keep",
                 "af_centred_power", "af_pga_width", "af_center_window", "af_column_lag", "af_profile_spectrum"]
        if self.fused:  # built only where used: their private rows are large for a GPU
            names += ["af_me_rows", "af_pga_image_rows", "af_pga_back_rows"]
        defines = {"REAL_DOUBLE": int(self.double), "AF_FUSED": int(self.fused)}
        self.k = {nm: self.dev.kernel("autofocus.cl", nm, defines) for nm in names}
        # the rows' twiddles exp(−2πjk/n), k < n/2, formed in float64
        self.tw = self.array(np.exp(-2j * np.pi * np.arange(n // 2) / n).astype(self.cplx)) if self.fused else None

    def array(self, host=None, shape=None, dtype=None):
        import pyopencl.array as cla

        if host is not None:
            return cla.to_device(self.q, np.ascontiguousarray(host))
        return cla.empty(self.q, shape, dtype)

    def run(self, name: str, items: int, *args) -> None:
        """Launch kernel ``name`` over ``items`` independent items (its grid-stride loop): on a
        CPU a few work-items, one per core's share (each work-item has a fixed cost there), on
        other devices one item per work-item."""
        if self.dev.is_cpu:
            size = max(1, min(int(items), 8 * max(1, self.dev.info.compute_units)))
            self.k[name](self.q, (size,), (1,), *args)
        else:
            self.k[name](self.q, (max(-(-int(items) // 64), 1) * 64,), (64,), *args)

    def scale_columns(self, g, v, out):
        """out = g·v column-wise, v (N,) phasors."""
        r, n = self.shape
        self.run("af_scale_columns", r, np.int32(r), np.int32(n), g.data, v.data, out.data)

    def read(self, *arrays) -> list:
        """Host copies of device arrays, with one wait for all."""
        import pyopencl as cl

        hosts = [np.empty(a.shape, a.dtype) for a in arrays]
        events = [cl.enqueue_copy(self.q, h, a.data, is_blocking=False) for h, a in zip(hosts, arrays)]
        events[-1].wait()
        return hosts


def _entropy_of_sums(total: float, t: float, order: float) -> tuple[float, float]:
    """(H, the gradient's scale s) of an image from S = ΣI and t = ΣI·ln I (order 1) or, Rényi,
    t = ΣI·(I^(α−1) − 1) (:func:`_entropy_terms`)."""
    if not total > 0:
        return 0.0, 0.0
    if order == 1.0:
        return math.log(total) - t / total, 1.0 / total
    return math.log(total) + math.log1p(t / total) / (1.0 - order), order / (total + t)


def _entropy_from_sums(sums: np.ndarray, order: float) -> tuple[float, float]:
    """(H, s) from the per-row sums of ``af_entropy_pass`` (S and t per row), added in double."""
    total, t = sums.astype(np.float64).reshape(-1, 2).sum(axis=0)
    return _entropy_of_sums(float(total), float(t), order)


def _profiles(data: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """The range profiles of the despiked observed pulses (the input of the phase estimates), in
    the range bins that hold the target: the strongest, which together hold _ROW_ENERGY of the
    energy (at least 8 bins). Bins of noise alone carry no phase information and only cost time."""
    g = np.fft.ifft(despiked(data, obs), axis=0)
    e = (np.abs(g) ** 2).sum(axis=1)
    order = np.argsort(e)[::-1]
    c = np.cumsum(e[order])
    count = int(np.searchsorted(c, _ROW_ENERGY * c[-1]) + 1) if c[-1] > 0 else e.size
    rows = np.sort(order[:min(max(count, 8), e.size)])
    return np.ascontiguousarray(g[rows])


class _DeviceEntropy:
    """The device twin of :func:`_evaluate_numpy` for unit-energy profiles g (R, N): calling it
    with phasors v (N,) images them (one FFT along the rows), runs ``af_entropy_pass`` (the
    entropy sums and the weighted image), transforms the weighted image back and reduces it with
    ``af_me_z``, then reads the sums and z once. ``fused``: image, sums and weights in one kernel
    (``af_me_rows``, its own radix-2 transforms per row; :class:`_Engine`)."""

    def __init__(self, g: np.ndarray, order: float, eng: _Engine):
        m, n = g.shape
        self.eng = eng
        # the order as the kernels hold it (Shannon where it is 1 in the working precision): the
        # host's sums must divide by the same 1 − α the kernels' terms were formed with
        self.order = float(eng.real(order))
        self.shape = (m, n)
        self.G = eng.array(g.astype(eng.cplx))
        self.X = None if eng.fused else eng.array(shape=(m, n), dtype=eng.cplx)
        self.B = eng.array(shape=(m, n), dtype=eng.cplx)
        self.V = eng.array(shape=(n,), dtype=eng.cplx)
        self.Z = eng.array(shape=(n,), dtype=eng.cplx)
        self.SUMS = eng.array(shape=(2 * m,), dtype=eng.real)
        self.args = (np.int32(m), np.int32(n), np.int32(self.order != 1.0), eng.real(order))

    def __call__(self, v: np.ndarray) -> tuple[float, float, np.ndarray]:
        eng, (m, n) = self.eng, self.shape
        vh = v.astype(eng.cplx)  # alive until the read below, which waits for the copy
        self.V.set(vh, queue=eng.q, async_=True)
        if eng.fused:
            eng.run("af_me_rows", m, *self.args, self.G.data, self.V.data, eng.tw.data, self.SUMS.data, self.B.data)
        else:
            eng.scale_columns(self.G, self.V, self.X)
            eng.plan.inverse(self.X)
            eng.run("af_entropy_pass", m, *self.args, self.X.data, self.SUMS.data, self.B.data)
            eng.plan.forward(self.B)
        eng.run("af_me_z", n, np.int32(m), np.int32(n), self.G.data, self.B.data, self.Z.data)
        sums, z = eng.read(self.SUMS, self.Z)
        h, scale = _entropy_from_sums(sums, self.order)
        return h, scale, z.astype(np.complex128)


def entropy_autofocus_device(data: np.ndarray, mask: Any, *, start: np.ndarray | str | None = None,
                             iterations: int = _ENTROPY_ITER, tol_rad: float = _ENTROPY_TOL, order: float = 1.0,
                             device: Any = None, precision: str = "single", fft: str = "auto",
                             fused: bool | None = None) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
    """:func:`entropy_autofocus_numpy` on the device: the same search, each evaluation on the
    device (:class:`_DeviceEntropy`). The profiles are scaled to unit energy, which every image
    keeps (the correction is unitary), so the weights need no sum. ``fused`` (None: on a CPU device
    when the pulse count is a power of two up to 2048): an evaluation in one kernel instead of
    three launches and two provider FFTs, which cost more there than these small transforms."""
    a = _data(data)
    obs = pulse_mask(mask, a.shape)
    g = _profiles(a, obs)
    _check_start(start)  # before the kernels' build
    eng = _Engine(device, g.shape, precision, fft, fused)  # PGA's and the search's
    starts, k0 = _entropy_start(a, obs, g, start, lambda a, obs, g: _pga_device(a, obs, g, _PGA_ITER, 1e-3, eng))
    return _entropy_search(a, obs, g, starts, k0, lambda g: _DeviceEntropy(g, order, eng), iterations, tol_rad)


def pga_device(data: np.ndarray, mask: Any, *, iterations: int = _PGA_ITER, tol_rad: float = 1e-3,
               device: Any = None, precision: str = "single", fft: str = "auto", fused: bool | None = None
               ) -> tuple[np.ndarray, np.ndarray, int]:
    """:func:`pga_numpy` on the device: images, row peaks, the rows kept, the window, centring
    and windowing, the transform back and the phase differences there (one read an iteration);
    the integration on the host. ``fused`` as in :func:`entropy_autofocus_device`: imaging and
    peak finding in one kernel, centring, windowing and the transform back in another."""
    a = _data(data)
    obs = pulse_mask(mask, a.shape)
    g = _profiles(a, obs)
    return _pga_device(a, obs, g, iterations, tol_rad, _Engine(device, g.shape, precision, fft, fused))


def _pga_device(a: np.ndarray, obs: np.ndarray, g: np.ndarray, iterations: int, tol_rad: float, eng: _Engine):
    """:func:`pga_device` on the range profiles g (R, N) of ``a``, with the engine of that shape."""
    m, n = g.shape
    idx = np.flatnonzero(obs)
    fused, TW = eng.fused, eng.tw
    G = eng.array(g.astype(eng.cplx))
    X = eng.array(shape=(m, n), dtype=eng.cplx)
    Y = eng.array(shape=(m, n), dtype=eng.cplx)
    V = eng.array(shape=(n,), dtype=eng.cplx)
    peak = eng.array(shape=(m,), dtype=np.int32)
    strength = eng.array(shape=(m,), dtype=eng.real)
    keep = eng.array(shape=(m,), dtype=np.int32)
    col = eng.array(shape=(n,), dtype=eng.real)
    width = eng.array(np.array([n, n], np.int32))
    IDX = eng.array(idx.astype(np.int32)) if idx.size > 1 else None
    lag = eng.array(shape=(max(idx.size - 1, 1),), dtype=eng.cplx)
    total = np.zeros(n)
    k = 0
    for k in range(1, iterations + 1):
        if IDX is None:
            break
        vh = np.exp(-1j * total).astype(eng.cplx)  # kept alive until the read below
        V.set(vh, queue=eng.q, async_=True)
        if fused:
            eng.run("af_pga_image_rows", m, np.int32(m), np.int32(n), G.data, V.data, TW.data, X.data, peak.data,
                    strength.data)
        else:
            eng.scale_columns(G, V, X)
            eng.plan.inverse(X)
            eng.run("af_row_peak", m, np.int32(m), np.int32(n), X.data, peak.data, strength.data)
        eng.run("af_pga_keep", m, np.int32(m), np.int32(_pga_rows(m)), strength.data, keep.data)
        eng.run("af_centred_power", n, np.int32(m), np.int32(n), X.data, peak.data, keep.data, col.data)
        eng.k["af_pga_width"](eng.q, (1,), (1,), np.int32(n), np.int32(k), col.data, width.data)
        if fused:
            eng.run("af_pga_back_rows", m, np.int32(m), np.int32(n), width.data, X.data, peak.data, keep.data,
                    TW.data, Y.data)
        else:
            eng.run("af_center_window", m, np.int32(m), np.int32(n), width.data, X.data, peak.data, keep.data, Y.data)
            eng.plan.forward(Y)
        eng.run("af_column_lag", idx.size - 1, np.int32(m), np.int32(n), np.int32(idx.size - 1), IDX.data, Y.data,
                lag.data)
        (lags,) = eng.read(lag)
        inc = _pga_increment(np.angle(lags.astype(np.complex128)), idx, obs)
        total += inc
        if float(np.sqrt(np.mean(inc[idx] ** 2))) < tol_rad:
            break
    raw, phase = _raw_and_detrended(_without_shift(np.exp(-1j * total), obs), obs)
    return apply_phase_correction(a, raw), phase, k


def range_align_device(data: np.ndarray, mask: Any, method: str = "correlation", *, device: Any = None,
                       precision: str = "single", fft: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """:func:`range_align_numpy` with the minimum-entropy objective on the device; the envelope
    correlation, serial along the pulses, on the host. The objective needs no transform of every
    pulse: a shift multiplies the spectrum of a pulse's intensity profile by a linear phase, so
    the summed profile is one inverse FFT of Σ_p A_p(ν)·exp(+j2πν·s_p/M), A_p the pulses'
    intensity autocorrelations (lags |ν| < M, computed once)."""

    def objective(z, obs, mag):
        m = z.shape[0]
        p, big = int(obs.sum()), mag.shape[0]
        eng = _Engine(device, (1, big), precision, fft)
        LAGS = eng.array(np.fft.fft(mag ** 2, axis=0)[:m].T.astype(eng.cplx))  # (P, M lags)
        S = eng.array(shape=(p,), dtype=eng.real)
        SPEC = eng.array(shape=(1, big), dtype=eng.cplx)

        def profile_entropy(s_bins):
            S.set(np.asarray(s_bins, eng.real), queue=eng.q)
            eng.run("af_profile_spectrum", max(-(-m // 32), big - 2 * m + 1), np.int32(m), np.int32(p),
                    np.int32(big), LAGS.data, S.data, SPEC.data)
            eng.plan.inverse(SPEC)
            (prof,) = eng.read(SPEC)
            return image_entropy(np.maximum(prof.real.astype(np.float64), 0.0))

        return profile_entropy

    return _range_align(data, mask, method, objective)
