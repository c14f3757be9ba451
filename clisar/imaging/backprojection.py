"""Back-projection image formation: the matched filter of the exact geometry.

The image of a point ``p = r·û_r + x·û_x`` of the image plane (body frame, through the body
origin, at the geometry's reference time; ``û_r``, ``û_x`` = ``geometry.range_unit_body``,
``cross_range_unit_body``) is

    I(p) = (1/n_obs) · Σ_{observed (m, n)} S[m, n] · exp(+j·4π·f_m·ΔR_n(p)/c),
    ΔR_n(p) = |l_n + R_n·p| − |l_n|,

the conjugate of the phase the echo engine gives a scatterer at ``p`` (docs/numerics.md §7), so a
unit scatterer on a pixel images to 1 there, wherever it is: no far-field, small-angle or
no-migration assumption, any frequency list, any mask. It costs O(M·N) per pixel (the device
kernel: 8 pixels per work-item in vector lanes, ``kernels/backprojection.cl``); ``backproject_numpy`` is the
independent NumPy twin, vectorised over pixels and frequencies.

Grid: ``grid_m = (range_axis_m, cross_range_axis_m)``, ascending 1-D axes in metres (any
spacing); None takes the geometry's range-Doppler grid, so a BP image and an RD image of the
same data are compared cell by cell. Images are (R, C): rows range, columns cross-range, like
every clisar image.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ..constants import C_M_S
from ..errors import ClisarTypeError, ClisarValueError, PrecisionError

if TYPE_CHECKING:
    from ..geometry import CPIGeometry

__all__ = ["image_grid", "pixel_offsets_m", "observed", "pulse_inputs", "pulse_poses", "lane_defines", "lane_pixels", "lane_launch",
           "backproject_numpy", "backproject_device"]

#: pixels per NumPy chunk (the twin's working arrays are (M, chunk) complex128)
_NUMPY_CHUNK = 4096
#: work-items per work-group of the device kernel, and pixels per work-item (vector lanes)
_GROUP = 64
_LANES = 8
#: uniform frequencies: an exact phase seed every _SEED frequencies, phasor steps in between
#: (float32 steps drift ~_SEED·1e-7 rad before the next seed)
_SEED = 32


def image_grid(geometry: CPIGeometry, grid_m: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(range_axis_m (R,), cross_range_axis_m (C,)) of a back-projection image: ``grid_m``
    checked (two ascending, finite 1-D axes in metres), or the geometry's RD grid."""
    if grid_m is None:
        return (np.asarray(geometry.range_axis_m, np.float64), np.asarray(geometry.cross_range_axis_m, np.float64))
    try:
        rax, xax = grid_m
    except (TypeError, ValueError):
        raise ClisarValueError(f"grid_m: expected (range_axis_m, cross_range_axis_m), two 1-D axes in metres, got "
                               f"{type(grid_m).__name__}") from None
    out = []
    for name, axis in (("range_axis_m", rax), ("cross_range_axis_m", xax)):
        a = np.asarray(axis, dtype=np.float64)
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)):
            raise ClisarValueError(f"grid_m: {name} must be a non-empty 1-D axis of finite metres, got shape {a.shape}")
        if a.size > 1 and not np.all(np.diff(a) > 0):
            raise ClisarValueError(f"grid_m: {name} must be strictly ascending (rows and columns in image order)")
        out.append(a)
    if out[0].size * out[1].size >= 2**31:
        raise ClisarValueError(f"grid_m: {out[0].size} × {out[1].size} pixels exceed the kernel's 2^31 limit")
    return out[0], out[1]


def pixel_offsets_m(geometry: CPIGeometry, range_axis_m: np.ndarray, cross_range_axis_m: np.ndarray) -> np.ndarray:
    """(R·C, 3) body-frame positions r·û_r + x·û_x of the grid's pixels, row-major (range rows)."""
    rr, xx = np.meshgrid(range_axis_m, cross_range_axis_m, indexing="ij")
    ur = np.asarray(geometry.range_unit_body, np.float64)
    ux = np.asarray(geometry.cross_range_unit_body, np.float64)
    return rr.ravel()[:, None] * ur[None, :] + xx.ravel()[:, None] * ux[None, :]


def observed(shape: tuple, mask: Any, geometry: CPIGeometry) -> np.ndarray:
    """The (M, N) bool mask of data of ``shape``, after checking that data, mask and geometry
    describe the same frequencies and pulses (a per-pulse (N,) mask is broadcast)."""
    from ..aperture import bool_mask

    m_, n_ = shape
    freqs, los = np.asarray(geometry.freqs_hz), np.asarray(geometry.los_m)
    if freqs.shape != (m_,) or los.shape != (n_, 3):
        raise ClisarValueError(f"geometry: made for {freqs.size} frequencies × {los.shape[0]} pulses, but data is "
                               f"{m_} × {n_}")
    d = bool_mask(mask)
    if d.shape == (n_,):
        d = np.broadcast_to(d[None, :], (m_, n_))
    if d.shape != (m_, n_):
        raise ClisarValueError(f"mask: expected shape ({m_}, {n_}) or ({n_},) (per pulse), got {d.shape}")
    return d


def pulse_inputs(data, mask, geometry, weights=None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """Observed pulses' weighted data (NP, M) zero where unobserved, their indices (NP,), their
    poses (NP, 10), k2 (M,) and the sum of the observed samples' weights (their number without
    weights)."""
    s = np.asarray(data)
    if s.ndim != 2 or not np.iscomplexobj(s):
        raise ClisarTypeError(f"data: expected a complex (M frequencies, N pulses) array, got {s.dtype} {s.shape}")
    d = observed(s.shape, mask, geometry)
    pulses = np.flatnonzero(d.any(axis=0))
    w = np.where(d, 1.0 if weights is None else np.asarray(weights, np.float64), 0.0)
    obs = (s * w)[:, pulses].T  # (NP, M), pulse-major
    k2 = 2.0 * np.asarray(geometry.freqs_hz, np.float64) / C_M_S
    return obs, pulses, pulse_poses(geometry, pulses), k2, float(w.sum())


def pulse_poses(geometry: CPIGeometry, pulses: np.ndarray) -> np.ndarray:
    """(NP, 10) float64 poses of the kernels for the pulses (indices): l (3), the image plane's
    range and cross-range axes rotated to the pulse a = R û_r, b = R û_x (3 each), |l|."""
    rot = np.asarray(geometry.rotations, np.float64)[pulses]
    a = rot @ np.asarray(geometry.range_unit_body, np.float64)
    b = rot @ np.asarray(geometry.cross_range_unit_body, np.float64)
    l = np.asarray(geometry.los_m, np.float64)[pulses]
    return np.ascontiguousarray(np.concatenate([l, a, b, np.linalg.norm(l, axis=1)[:, None]], axis=1))


def backproject_numpy(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                      weights: np.ndarray | None = None) -> np.ndarray:
    """The NumPy twin of :func:`backproject_device`: (R, C) complex128 on :func:`image_grid`,
    the ranges from :meth:`CPIGeometry.range_offsets_m`."""
    rax, xax = image_grid(geometry, grid_m)
    obs, pulses, _, k2, count = pulse_inputs(data, mask, geometry, weights)
    pix = pixel_offsets_m(geometry, rax, xax)
    out = np.zeros(pix.shape[0], np.complex128)
    if count == 0:
        return out.reshape(rax.size, xax.size)
    s = obs.astype(np.complex128)
    for p0 in range(0, pix.shape[0], _NUMPY_CHUNK):
        dr = geometry.range_offsets_m(pix[p0:p0 + _NUMPY_CHUNK], pulses)  # (NP, P)
        acc = np.zeros(dr.shape[1], np.complex128)
        for n in range(dr.shape[0]):
            cyc = np.multiply.outer(k2, dr[n])  # (M, P) cycles
            cyc -= np.rint(cyc)
            acc += s[n] @ np.exp(2j * np.pi * cyc)
        out[p0:p0 + dr.shape[1]] = acc
    return (out / count).reshape(rax.size, xax.size)


def lane_defines(dev, double: bool) -> dict:
    """The defines of kernels that image 8 pixels per work-item (``kernels/dvec.h``): the working
    precision, and DL, the double vectors' lanes per builtin call (the device's native width)."""
    defines = {"REAL_DOUBLE": int(double), "DL": dev.vector_lanes("double", choices=(4, 8))}
    if dev.info.platform == "Oclgrind":  # the simulator's uninitialised-value check aborts on sincos into private
        defines["SPLIT_SINCOS"] = 1   # memory, and crashes on vectors built from scalar loads (fastbp.cl's gather)
        defines["LANE_GATHER"] = 1
    return defines


def lane_pixels(range_axis_m: np.ndarray, cross_range_axis_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rpix, xpix): every pixel's range and cross-range, row-major, padded to whole vectors of
    ``_LANES`` pixels (the padding repeats the first pixel; the kernels skip nothing, the caller
    drops it)."""
    rr, xx = np.meshgrid(range_axis_m, cross_range_axis_m, indexing="ij")
    npix = -(-rr.size // _LANES) * _LANES
    rpix = np.full(npix, range_axis_m[0])
    xpix = np.full(npix, cross_range_axis_m[0])
    rpix[:rr.size], xpix[:rr.size] = rr.ravel(), xx.ravel()
    return rpix, xpix


def fp64_device(device: Any, precision: str, what: str):
    """The device for a back-projection kernel: ``precision`` checked ("single" or "double"), and
    cl_khr_fp64 required (every form keeps its ranges and phases in float64); ``what`` names
    the need in the error."""
    from ..device import get_device

    if precision not in ("single", "double"):
        raise ClisarValueError(f"precision: expected 'single' or 'double', got {precision!r}")
    dev = get_device(device)
    if not dev.fp64:
        raise PrecisionError(f"{what} needs cl_khr_fp64, which {dev.info.describe()} lacks; use engine='numpy'")
    return dev


def lane_launch(dev, npix: int) -> tuple[tuple[int], tuple[int]]:
    """(global, local) sizes for ``npix`` (a multiple of ``_LANES``) pixels, one work-group size
    whatever the grid: drivers that compile per launch geometry (PoCL) then compile once."""
    local = int(min(_GROUP, dev.cl_device.max_work_group_size))
    return (-(-(npix // _LANES) // local) * local,), (local,)


def _defines(dev, double: bool, uniform: bool) -> dict:
    """backprojection.cl's defines."""
    return {**lane_defines(dev, double), "UNIFORM": int(uniform), "SEED": _SEED}


def _program_variants(dev) -> list[tuple[str, dict]]:
    """(source, defines) of the back-projection programs ``dev`` builds (it needs fp64)."""
    if not dev.fp64:
        return []
    return [("backprojection.cl", _defines(dev, double, uniform)) for double in (False, True) for uniform in (False, True)]


def backproject_device(data: np.ndarray, mask: Any, geometry: CPIGeometry, grid_m: tuple | None = None, *,
                       device: Any = None, precision: str = "single", weights: np.ndarray | None = None) -> np.ndarray:
    """Back-projection on the OpenCL device: (R, C) complex128 on :func:`image_grid`.

    ``precision``: "single" (trig and each pulse's sum in float32, the phase reduced in float64;
    relative error ~1e-6) or "double". Either needs cl_khr_fp64 for the ranges. ``weights``:
    (M, N) taper of the samples (a window); the image is normalised by their sum over the
    observed samples, so a unit scatterer on a pixel images to 1 either way."""
    import pyopencl.array as cla

    dev = fp64_device(device, precision, "backprojection: forming the ranges to each pixel exactly")
    rax, xax = image_grid(geometry, grid_m)
    obs, _, pose, k2, count = pulse_inputs(data, mask, geometry, weights)
    nr, nc = rax.size, xax.size
    if count == 0:
        return np.zeros((nr, nc), np.complex128)
    double = precision == "double"
    q = dev.queue
    dk = np.diff(k2)
    uniform = bool(k2.size > 1 and np.all(np.abs(dk - dk[0]) <= 1e-12 * np.abs(k2).max()))
    if uniform:  # whole blocks of _SEED frequencies (a fixed inner trip count): zero data beyond M
        pad = -k2.size % _SEED
        k2 = np.concatenate([k2, k2[-1] + dk[0] * np.arange(1, pad + 1)])
        obs = np.pad(obs, ((0, 0), (0, pad)))
    rpix, xpix = lane_pixels(rax, xax)
    npix = rpix.size
    s_dev = cla.to_device(q, np.ascontiguousarray(obs.astype(np.complex128 if double else np.complex64)))
    args = [cla.to_device(q, np.ascontiguousarray(v)) for v in (pose, k2, rpix, xpix)]
    out = cla.empty(q, 2 * npix, np.float64)
    kern = dev.kernel("backprojection.cl", "backproject", _defines(dev, double, uniform))
    kern.set_scalar_arg_dtypes([None, None, None, None, None, np.int32, np.int32, np.int32, np.float64, None])
    kern(q, *lane_launch(dev, npix), s_dev.data, *(a.data for a in args), npix, obs.shape[0], obs.shape[1],
         float(dk[0]) if uniform else 0.0, out.data)
    res = out.get(queue=q)
    img = res[:nr * nc] + 1j * res[npix:npix + nr * nc]
    return (img / count).reshape(nr, nc)
