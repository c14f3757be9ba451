"""Range-compressed back-projection: one inverse FFT per pulse, then each pixel interpolates its
pulse's range profile at its exact range.

For uniformly spaced frequencies, k2_m = k2_0 + m·dk (k2 = 2f/c, cycles per metre of range), a
pulse's sum over frequencies in the exact back-projection (:mod:`.backprojection`) factors as

    Σ_m S[n, m]·exp(+j2π·k2_m·ΔR) = exp(+j2π·k2_c·ΔR) · Q_n(ΔR),
    Q_n(u) = Σ_m S[n, m]·exp(+j2π·(m − m_c)·dk·u),        m_c = M // 2, k2_c = k2_0 + m_c·dk,

where Q_n is the pulse's range profile at baseband: periodic in u with the unambiguous range
1/dk = c/(2Δf), and band-limited to |ν| ≤ M/2 cycles per period. One zero-padded inverse FFT of
length K ≥ ``oversample``·M samples it at u_l = l/(K·dk); each pixel p then takes

    I(p) = (1/n_obs) · Σ_observed pulses exp(+j2π·k2_c·ΔR_n(p)) · Q̃_n(ΔR_n(p)),

Q̃_n the profile interpolated at t = ΔR_n(p)·K·dk samples, ΔR_n(p) formed in float64 without
cancellation and the carrier phase reduced to a fraction of a cycle in float64 before the
trigonometry, exactly as the exact form does. O(pixels × pulses) instead of O(pixels × pulses ×
frequencies), plus one FFT of length K per pulse.

Interpolation kernels (``kernel``):

* ``"cubic"``: 4-tap Lagrange interpolation (taps ⌊t⌋−1 … ⌊t⌋+2), exact on cubics;
* ``"sinc"``: 8-tap windowed sinc (taps ⌊t⌋−3 … ⌊t⌋+4), the window exp(β(√(1 − (x/4)²) − 1))
  with β = 0.9·π·4·(1 − 1/oversample): the window's smearing of the sinc's cut-off at half the
  sample rate then stays clear of the profile's band (|ν| ≤ 1/(2·oversample) of the sample rate).

The transpose, :func:`project_interpolated_device` (and its twin), adds every pixel's
x_p·exp(−j2π·k2_c·ΔR_n(p)) into pulse n's oversampled profile with the same taps, then takes one
FFT per pulse: the pixels' echo to the same stated error, and the exact adjoint of the
interpolated back-projection, which makes the pair the sparse solvers' operator on the exact
model (:mod:`.exact`). The device kernels expand each pixel's range about its block's exact one
(``kernels/fastbp.cl``; docs/numerics.md §7.1.1).

The error against exact back-projection is that of the interpolation of a band-limited signal:
:func:`interpolation_error` states it (the worst over the band of the rms relative error of
interpolating exp(j2πνt) over all fractional positions) and the tests check images against it.
Measured NMSE against exact (turntable, 200 points, 128 frequencies and pulses, 60 % of the
pulses): cubic −31 dB at oversample 2, −54 dB at 4, −78 dB at 8, −101 dB at 16; sinc −64 dB at 2,
−102 dB at 8. ``backprojection="auto"`` in :func:`clisar.reconstruct` takes this form when the
stated error is below :data:`AUTO_MAX_ERROR` and the frequencies are uniform, the exact form
otherwise.
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from ..constants import C_M_S
from ..errors import ClisarValueError
from . import backprojection as _bp

if TYPE_CHECKING:
    from ..geometry import CPIGeometry

__all__ = ["KERNELS", "DEFAULT_OVERSAMPLE", "DEFAULT_KERNEL", "AUTO_MAX_ERROR", "interpolation_error",
           "uniform_step", "profile_length", "range_profiles", "backproject_interpolated_numpy",
           "backproject_interpolated_device", "project_interpolated_numpy", "project_interpolated_device", "check_options",
           "tap_weights", "taylor_ok"]

#: interpolation kernels: name → taps
KERNELS = {"cubic": 4, "sinc": 8}
DEFAULT_OVERSAMPLE = 8
DEFAULT_KERNEL = "cubic"
#: the stated error below which ``backprojection="auto"`` takes the interpolated form
AUTO_MAX_ERROR = 1e-3
#: a device work-item's block: _NB vectors of 8 pixels along an image row
_NB = 2
_BLOCK = 8 * _NB
#: work-items per work-group
_GROUP = 64
#: the largest third-order term of the kernel's Taylor form along a block, in cycles
_TAYLOR_MAX_CYCLES = 1e-6
#: pixels per NumPy chunk (the twin's working arrays are (taps, pulses, chunk))
_NUMPY_CHUNK = 2048


def check_options(oversample: Any, kernel: Any) -> tuple[float, str]:
    """(oversample, kernel) checked: oversample a number in [2, 64], kernel one of :data:`KERNELS`."""
    if isinstance(oversample, bool) or not isinstance(oversample, (int, float, np.integer, np.floating)) or \
            not (2 <= float(oversample) <= 64):
        raise ClisarValueError(f"oversample: expected the range profiles' oversampling factor, a number from 2 to 64, "
                               f"got {oversample!r}")
    if kernel not in KERNELS:
        raise ClisarValueError(f"kernel: expected one of {', '.join(repr(k) for k in KERNELS)} (the range profiles' "
                               f"interpolation), got {kernel!r}")
    return float(oversample), kernel


def _beta(oversample: float) -> float:
    return 0.9 * math.pi * 4 * (1.0 - 1.0 / oversample)


def tap_weights(frac: np.ndarray, kernel: str, oversample: float) -> tuple[np.ndarray, int]:
    """(weights (taps, ...) for fractional positions ``frac`` in [0, 1), the first tap's offset
    from ⌊t⌋): the interpolated value is Σ_j w_j·q[⌊t⌋ + offset + j]."""
    f = np.asarray(frac, np.float64)
    if kernel == "cubic":
        return np.stack([-f * (f - 1) * (f - 2) / 6, (f + 1) * (f - 1) * (f - 2) / 2,
                         -(f + 1) * f * (f - 2) / 2, (f + 1) * f * (f - 1) / 6]), -1
    x = np.arange(-3, 5).reshape((8,) + (1,) * f.ndim) - f
    win = np.exp(_beta(oversample) * (np.sqrt(np.clip(1.0 - (x / 4.0) ** 2, 0.0, None)) - 1.0))
    return np.sinc(x) * win, -3


@functools.lru_cache(maxsize=64)
def interpolation_error(oversample: float = DEFAULT_OVERSAMPLE, kernel: str = DEFAULT_KERNEL) -> float:
    """The stated relative error of the interpolated form: the worst, over the profile's band
    |ν| ≤ 1/(2·oversample) cycles per sample, of the rms over fractional positions of
    |interpolated exp(j2πνt) / exp(j2πνt) − 1|."""
    oversample, kernel = check_options(oversample, kernel)
    f = (np.arange(256) + 0.5) / 256
    w, first = tap_weights(f, kernel, oversample)
    offs = (first + np.arange(w.shape[0]))[:, None] - f[None, :]  # tap position − t
    nu = np.linspace(-0.5 / oversample, 0.5 / oversample, 65)
    resp = np.einsum("jf,vjf->vf", w, np.exp(2j * np.pi * nu[:, None, None] * offs[None]))
    return float(np.sqrt(np.mean(np.abs(resp - 1.0) ** 2, axis=1)).max())


def uniform_step(k2: np.ndarray) -> float | None:
    """dk when the spatial frequencies k2 (M,) are uniformly spaced (to 1e-12 of the largest),
    else None."""
    dk = np.diff(np.asarray(k2, np.float64))
    if dk.size == 0 or not np.all(np.abs(dk - dk[0]) <= 1e-12 * np.abs(k2).max()):
        return None
    return float(dk[0])


def profile_length(m: int, oversample: float) -> int:
    """K: the FFT length of the range profiles, ≥ oversample·M and 5-smooth (a fast size)."""
    import scipy.fft

    return int(scipy.fft.next_fast_len(int(math.ceil(oversample * m)), real=False))


def _uniform(geometry: CPIGeometry, k2: np.ndarray) -> float:
    dk = uniform_step(k2)
    if dk is None:
        raise ClisarValueError(f"backprojection: the interpolated form needs uniformly spaced frequencies (its range "
                               f"profiles are FFTs), and geometry.freqs_hz has {k2.size} that are not; use "
                               f"backprojection='exact'")
    return dk


def _spectrum(obs: np.ndarray, k: int) -> np.ndarray:
    """(NP, K) the observed pulses' samples at baseband FFT bins (m − m_c) mod K, zero elsewhere."""
    m = obs.shape[1]
    spec = np.zeros((obs.shape[0], k), obs.dtype)
    spec[:, (np.arange(m) - m // 2) % k] = obs
    return spec


def range_profiles(obs: np.ndarray, k: int) -> np.ndarray:
    """(NP, K) complex128: Q_n(u_l) = Σ_m S[n, m]·exp(+j2π(m − m_c)·l/K) of every pulse's
    samples ``obs`` (NP, M) (the module docstring's profile, by NumPy's inverse FFT)."""
    return np.fft.ifft(_spectrum(np.asarray(obs, np.complex128), k), axis=1) * k


def backproject_interpolated_numpy(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                                   weights: np.ndarray | None = None, oversample: float = DEFAULT_OVERSAMPLE,
                                   kernel: str = DEFAULT_KERNEL) -> np.ndarray:
    """The NumPy twin of :func:`backproject_interpolated_device`: (R, C) complex128 on
    :func:`~.backprojection.image_grid`, the ranges from :meth:`CPIGeometry.range_offsets_m`."""
    oversample, kernel = check_options(oversample, kernel)
    rax, xax = _bp.image_grid(geometry, grid_m)
    obs, pulses, _, k2, count = _bp.pulse_inputs(data, mask, geometry, weights)
    dk = _uniform(geometry, k2)
    out = np.zeros(rax.size * xax.size, np.complex128)
    if count == 0:
        return out.reshape(rax.size, xax.size)
    k = profile_length(k2.size, oversample)
    q = range_profiles(obs, k)
    rows = np.arange(q.shape[0])[:, None]
    for sl, idx, w, carrier in _chunks(geometry, rax, xax, pulses, k2, dk, k, oversample, kernel):
        val = sum(w[j] * q[rows, idx[j]] for j in range(w.shape[0]))
        out[sl] = np.sum(val * carrier, axis=0)
    return (out / count).reshape(rax.size, xax.size)


def _chunks(geometry, rax, xax, pulses, k2, dk, k, oversample, kernel):
    """For chunks of the grid's pixels (row-major): (slice of the pixels, tap indices (taps, NP,
    P) into the profiles, weights (taps, NP, P), carriers exp(+j2π·k2_c·ΔR) (NP, P)), the ranges
    from :meth:`CPIGeometry.range_offsets_m`."""
    k2c = k2[k2.size // 2]
    pix = _bp.pixel_offsets_m(geometry, rax, xax)
    for p0 in range(0, pix.shape[0], _NUMPY_CHUNK):
        dr = geometry.range_offsets_m(pix[p0:p0 + _NUMPY_CHUNK], pulses)  # (NP, P)
        t = dr * (k * dk)
        i0 = np.floor(t)
        w, first = tap_weights(t - i0, kernel, oversample)
        base = i0.astype(np.int64) + first
        cyc = k2c * dr
        cyc -= np.rint(cyc)
        idx = (base[None] + np.arange(w.shape[0]).reshape(-1, 1, 1)) % k
        yield slice(p0, p0 + dr.shape[1]), idx, w, np.exp(2j * np.pi * cyc)


def _projection_inputs(geometry, grid_m, pulses, oversample, kernel):
    """The projection's checked settings, grid, k2 (M,) and its step, zero echo (M, N) and
    observed pulse indices."""
    oversample, kernel = check_options(oversample, kernel)
    rax, xax = _bp.image_grid(geometry, grid_m)
    k2 = 2.0 * np.asarray(geometry.freqs_hz, np.float64) / C_M_S
    dk = _uniform(geometry, k2)
    out = np.zeros((k2.size, np.asarray(geometry.los_m).shape[0]), np.complex128)
    return oversample, kernel, rax, xax, k2, dk, out, np.flatnonzero(pulses)


def project_interpolated_numpy(image: np.ndarray, geometry: CPIGeometry, grid_m: tuple | None, pulses: np.ndarray, *,
                               oversample: float = DEFAULT_OVERSAMPLE, kernel: str = DEFAULT_KERNEL) -> np.ndarray:
    """The exact transpose of :func:`backproject_interpolated_numpy` before its 1/n_obs: the
    pixels' echo (M, N) complex128 through the interpolated profiles, S[m, n] = Σ_p x_p·
    exp(−j2π·k2_c·ΔR_n(p))·Σ_taps w·exp(−j2π(m − m_c)·l/K) for the ``pulses`` (N,) bool, zero
    elsewhere: the echo engine's sum to the stated error, and the adjoint of the interpolated
    back-projection exactly."""
    oversample, kernel, rax, xax, k2, dk, out, idx_p = _projection_inputs(geometry, grid_m, pulses, oversample, kernel)
    m = k2.size
    if idx_p.size == 0:
        return out
    k = profile_length(m, oversample)
    x = np.asarray(image, np.complex128).ravel()
    prof = np.zeros((idx_p.size, k), np.complex128)
    rows = np.broadcast_to(np.arange(idx_p.size)[:, None], (idx_p.size, min(_NUMPY_CHUNK, x.size)))
    for sl, idx, w, carrier in _chunks(geometry, rax, xax, idx_p, k2, dk, k, oversample, kernel):
        c = x[sl][None, :] * np.conj(carrier)
        for j in range(w.shape[0]):
            np.add.at(prof, (rows[:, :c.shape[1]], idx[j]), w[j] * c)
    spec = np.fft.fft(prof, axis=1)  # Σ_l P[l]·exp(−j2π·q·l/K)
    out[:, idx_p] = spec[:, (np.arange(m) - m // 2) % k].T
    return out


def _defines(dev, double: bool, kernel: str, oversample: float, taylor: bool) -> dict:
    return {**_bp.lane_defines(dev, double), "TAPS": KERNELS[kernel], "BETA": repr(_beta(oversample)), "NB": _NB,
            "TAYLOR": int(taylor)}


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the interpolated back-projection programs ``dev`` builds (it needs
    fp64 for the ranges): each precision and kernel at the default oversampling, and the exact
    per-pixel ranges of short-range scenes with the default kernel."""
    if not dev.fp64:
        return []
    return [("fastbp.cl", _defines(dev, double, kernel, DEFAULT_OVERSAMPLE, taylor))
            for double in (False, True) for kernel, taylor in (("cubic", True), ("sinc", True), ("cubic", False))]


def _blocks(rax: np.ndarray, xax: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The work-items' blocks of ``_BLOCK`` pixels along image rows: reference pixels (rref,
    xref) (NWI,) at each block's centre, every pixel's cross-range offset from it dx
    (NWI·_BLOCK,), and the padded row length (rows padded to whole blocks by repeating their last
    pixel; the caller drops the padding)."""
    nbk = -(-xax.size // _BLOCK)
    xpad = np.concatenate([xax, np.full(nbk * _BLOCK - xax.size, xax[-1])]).reshape(nbk, _BLOCK)
    centre = 0.5 * (xpad[:, 0] + xpad[:, -1])
    dx = (xpad - centre[:, None]).ravel()
    return np.repeat(rax, nbk), np.tile(centre, rax.size), np.tile(dx, rax.size), nbk * _BLOCK


def taylor_ok(pose: np.ndarray, k2: np.ndarray, rax: np.ndarray, xax: np.ndarray) -> bool:
    """Whether the device kernel's Taylor form along a block holds: its third-order term,
    ≤ |dx|³/(2·ρ²) (ρ the range to the block, at least min|l| less the grid's radius), is below
    ``_TAYLOR_MAX_CYCLES`` cycles of the highest frequency."""
    span = float(np.max(np.diff(xax))) * (_BLOCK - 1) if xax.size > 1 else 0.0
    radius = math.hypot(np.abs(rax).max(), np.abs(xax).max())
    rho = float(pose[:, 9].min()) - radius
    return rho > 0 and float(np.abs(k2).max()) * (0.5 * span) ** 3 / (2 * rho ** 2) <= _TAYLOR_MAX_CYCLES


def backproject_interpolated_device(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                                    device: Any = None, precision: str = "single", weights: np.ndarray | None = None,
                                    oversample: float = DEFAULT_OVERSAMPLE, kernel: str = DEFAULT_KERNEL,
                                    fft: str = "auto") -> np.ndarray:
    """Range-compressed back-projection on the OpenCL device: (R, C) complex128 on
    :func:`~.backprojection.image_grid`, normalised like
    :func:`~.backprojection.backproject_device` (a unit scatterer on a pixel images to 1).

    ``precision``: "single" (profiles, weights and trigonometry in float32; ranges, the phase
    reduction and the sum over pulses in float64) or "double". ``oversample``, ``kernel``: the
    module docstring's; ``fft``: the provider of the profiles' FFTs (:mod:`clisar.fft`)."""
    import pyopencl.array as cla

    from ..fft import fft_plan

    oversample, kernel = check_options(oversample, kernel)
    dev = _bp.fp64_device(device, precision, "backprojection: forming the ranges to each pixel exactly")
    rax, xax = _bp.image_grid(geometry, grid_m)
    obs, _, pose, k2, count = _bp.pulse_inputs(data, mask, geometry, weights)
    dk = _uniform(geometry, k2)
    nr, nc = rax.size, xax.size
    if count == 0:
        return np.zeros((nr, nc), np.complex128)
    double = precision == "double"
    cplx = np.complex128 if double else np.complex64
    q = dev.queue
    k = profile_length(k2.size, oversample)
    prof = cla.to_device(q, _spectrum(obs.astype(cplx), k))
    fft_plan(dev, prof.shape, cplx, fft, ndim=1).inverse(prof)  # unitary: Q_n / √K
    taylor = taylor_ok(pose, k2, rax, xax)
    rref, xref, dx, row = _blocks(rax, xax)
    args = [cla.to_device(q, np.ascontiguousarray(v, dt)) for v, dt in
            ((pose, np.float64), (rref, np.float64), (xref, np.float64), (dx, np.float64 if double else np.float32))]
    npix = dx.size
    out = cla.empty(q, 2 * npix, np.float64)
    kern = dev.kernel("fastbp.cl", "backproject_interpolated", _defines(dev, double, kernel, oversample, taylor))
    kern.set_scalar_arg_dtypes([None, None, None, None, None, np.int32, np.int32, np.int32, np.float64, np.float64,
                                None])
    local = int(min(_GROUP, dev.cl_device.max_work_group_size))
    kern(q, (-(-rref.size // local) * local,), (local,), prof.data, *(a.data for a in args), rref.size, obs.shape[0],
         k, k * dk, float(k2[k2.size // 2]), out.data)
    res = out.get(queue=q)
    img = (res[:npix] + 1j * res[npix:]).reshape(nr, row)[:, :nc]
    return img * (math.sqrt(k) / count)


def project_interpolated_device(image: np.ndarray, geometry: CPIGeometry, grid_m: tuple | None, pulses: np.ndarray, *,
                                device: Any = None, precision: str = "single", oversample: float = DEFAULT_OVERSAMPLE,
                                kernel: str = DEFAULT_KERNEL, fft: str = "auto") -> np.ndarray:
    """:func:`project_interpolated_numpy` on the OpenCL device (``kernels/fastbp.cl``,
    ``project_interpolated``: a work-item per pulse adds every pixel into its profile, then one
    FFT per pulse): (M, N) complex128."""
    import pyopencl.array as cla

    from ..fft import fft_plan

    oversample, kernel, rax, xax, k2, dk, out, idx_p = _projection_inputs(geometry, grid_m, pulses, oversample, kernel)
    m = k2.size
    dev = _bp.fp64_device(device, precision, "the interpolated projection: forming the ranges to each pixel exactly")
    if idx_p.size == 0:
        return out
    double = precision == "double"
    real, cplx = (np.float64, np.complex128) if double else (np.float32, np.complex64)
    q = dev.queue
    k = profile_length(m, oversample)
    pose = _bp.pulse_poses(geometry, idx_p)
    taylor = taylor_ok(pose, k2, rax, xax)
    rref, xref, dx, row = _blocks(rax, xax)
    x = np.zeros((rax.size, row), np.complex128)
    x[:, :xax.size] = np.asarray(image).reshape(rax.size, xax.size)
    args = [cla.to_device(q, np.ascontiguousarray(v, dt)) for v, dt in
            ((np.concatenate([x.real.ravel(), x.imag.ravel()]), real), (pose, np.float64), (rref, np.float64),
             (xref, np.float64), (dx, real))]
    prof = cla.zeros(q, (idx_p.size, k), cplx)
    kern = dev.kernel("fastbp.cl", "project_interpolated", _defines(dev, double, kernel, oversample, taylor))
    kern.set_scalar_arg_dtypes([None, None, None, None, None, np.int32, np.int32, np.int32, np.float64, np.float64,
                                None])
    kern(q, (idx_p.size,), (1,), *(a.data for a in args), rref.size, idx_p.size, k, k * dk,
         float(k2[m // 2]), prof.data)
    fft_plan(dev, prof.shape, cplx, fft, ndim=1).forward(prof)  # unitary: the sum / √K
    spec = prof.get(queue=q)
    out[:, idx_p] = spec[:, (np.arange(m) - m // 2) % k].T * math.sqrt(k)
    return out
