"""Shooting-and-bouncing-rays returns over a CPI: the equivalent scattering centres of
:mod:`clisar.sbr` on a fixed set of body cells, their amplitudes traced on an aspect grid and
interpolated to every pulse, turned from the tracer's body basis into the scene's H and V.

Centres. A ray's equivalent position (:class:`clisar.sbr.ScatteringCentres`: along d̂ half its
path length, across d̂ the midpoint of its first and last hits) falls in a cube of side
``cell_m`` of the body frame; the rays of one cube and one bounce count form one centre at the
cube's centre c, whose amplitude is their sum at ``freq_hz`` re-referred to c (each ray times
e^{−j2k d̂·c}). The cubes are fixed in the body, so the set of offsets is the same at every pulse
(the union over the grid's aspects; a centre absent at an aspect has amplitude 0 there) and the
echo engine adds each centre's exact phase; what is left in the amplitude is the residual phase
2k d̂·(r − c) of its rays about c, which varies slowly with aspect.

Aspect grid. The CPI's directions d̂_n (body frame, towards the radar) are measured by their
accumulated angle θ_n along the CPI; grid aspects are pulses at most ``aspect_step_rad`` apart
in θ (every pulse where consecutive pulses are farther apart), and a pulse between two grid
aspects takes the linear interpolation in θ of their complex amplitudes. A ray at distance ρ
from its cube's centre has a residual phase changing at 2kρ per radian; the linear interpolation
of e^{jφ} over a step Δ errs by at most 1 − cos(kρΔ) ≈ (2kρΔ)²/8, so ρ ≤ √3·cell/2 (half the cube's
diagonal) and an error ε per ray need Δ ≤ √(8ε)·λ/(2π·√3·cell) (:func:`aspect_step_rad`). The
per-ray bound leaves out rays that change cubes and the tube grid moving with the aspect, and
rays of one centre may cancel; so the default is ε = 0.25 %, which measured (tests/test_sbr_scene.py:
a dihedral at 10 rays per wavelength, every pulse between grid aspects against the same centres
traced at that pulse) at most 1 % of the total return (ε = 1 % measured 1.6 %). With the scene's
cell c/(8B) this is Δ = 0.104·B/f_c rad = 5.96°·B/f_c (0.24° for 400 MHz at 10 GHz). This bounds
the interpolation only: on a large target the direct answer itself jitters from pulse to pulse
(rays assigned whole to cubes while the tube grid slides; ~10 % on the built-in satellite at 10
rays per wavelength, docs/radar.md).

H and V of the scene. The tracer's basis is the body's (ĥ_b = φ̂, v̂_b = θ̂ of the body axes,
:func:`clisar.sbr.hv_basis`). A scene gives its own horizontal ĥ_s (unit, ⟂ d̂) per pulse and
v̂_s = ĥ_s × d̂, so (d̂, v̂_s, ĥ_s) is right-handed like the tracer's. With
ψ = atan2(ĥ_s·v̂_b, ĥ_s·ĥ_b), ĥ_s = cos ψ ĥ_b + sin ψ v̂_b and v̂_s = −sin ψ ĥ_b + cos ψ v̂_b, a Jones
vector e_s of the scene's basis is e_b = Q e_s in the body's, Q = [[cos ψ, −sin ψ], [sin ψ, cos ψ]],
and the scattering matrix [receive, transmit] of the scene is S_s = Qᵀ S_b Q.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from . import sbr
from .constants import C_M_S
from .errors import ClisarValueError

if TYPE_CHECKING:
    from .target import Target

__all__ = ["FULL_CHANNELS", "SbrCentres", "aspect_grid", "aspect_step_rad", "basis_rotation", "sbr_centres",
           "ray_estimate", "RAY_BYTES", "DEFAULT_BAND_RAYS"]

#: host bytes per traced ray while a band of rays is summed into centres (exit data, amplitudes, keys)
RAY_BYTES = 320
#: rays traced and summed at once unless the caller's memory budget says otherwise
DEFAULT_BAND_RAYS = 1 << 22
#: the channels of polarization "full", in the order of their arrays echo_hh, echo_hv, echo_vh, echo_vv
FULL_CHANNELS = ("HH", "HV", "VH", "VV")
_BITS = 18  # bits per cell index in a centre's key (±131 072 cells per axis)


def aspect_step_rad(wavelength_m: float, cell_m: float, tolerance: float = 0.0025) -> float:
    """The grid step Δ = √(8ε)·λ/(2π·√3·cell) that keeps the linear interpolation of each ray's
    amplitude within ``tolerance`` ε of its value (module docstring: the default 0.25 % holds the
    total return within 1 %)."""
    return math.sqrt(8 * tolerance) * wavelength_m / (2 * math.pi * math.sqrt(3) * cell_m)


def aspect_grid(directions_body: np.ndarray, step_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(nodes (A,) pulse indices, segment (N,), weight (N,)): the grid aspects at most ``step_rad``
    apart in accumulated angle, and for each pulse the grid interval it lies in and its linear
    weight on the interval's second aspect."""
    d = np.asarray(directions_body, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    step_ang = np.arctan2(np.linalg.norm(np.cross(d[1:], d[:-1]), axis=1), np.einsum("ni,ni->n", d[1:], d[:-1]))
    theta = np.concatenate([[0.0], np.cumsum(step_ang)])
    n = theta.size
    if n == 1 or theta[-1] == 0:
        return np.array([0]), np.zeros(n, np.int64), np.zeros(n)
    nodes = [0]
    while nodes[-1] < n - 1:
        i = nodes[-1]
        j = int(np.searchsorted(theta, theta[i] + step_rad * (1 + 1e-12), side="right")) - 1
        nodes.append(min(n - 1, max(j, i + 1)))
    nodes = np.array(nodes)
    th = theta[nodes]
    seg = np.clip(np.searchsorted(th, theta, side="right") - 1, 0, nodes.size - 2)
    span = th[seg + 1] - th[seg]
    weight = np.where(span > 0, (theta - th[seg]) / np.where(span > 0, span, 1.0), 0.0)
    return nodes, seg, np.clip(weight, 0.0, 1.0)


def basis_rotation(directions_body: np.ndarray, h_body: np.ndarray) -> np.ndarray:
    """(N, 2, 2) Q of the module docstring: the scene's H/V (``h_body`` (N, 3), ⟂ the
    directions) in the tracer's body basis, e_body = Q @ e_scene."""
    hb, vb = sbr.hv_basis(directions_body)
    psi = np.arctan2(np.einsum("ni,ni->n", h_body, vb), np.einsum("ni,ni->n", h_body, hb))
    c, s = np.cos(psi), np.sin(psi)
    return np.stack([np.stack([c, -s], axis=1), np.stack([s, c], axis=1)], axis=1)


@dataclasses.dataclass(frozen=True)
class SbrCentres:
    """The SBR return of a CPI as K fixed centres.

    ``offsets_m`` (K, 3) body cube centres; ``bounces`` (K,); ``amplitudes`` (N, K) complex128,
    the scene's channel at every pulse (√m², referred to the offset); ``grid_amplitudes``
    (A, K, 2, 2) [receive, transmit] in the tracer's body basis at the grid aspects ``nodes``
    (pulse indices); ``cell_m``, ``step_rad`` (the grid's largest allowed step); ``rays`` (A,)
    rays traced per aspect, ``hits`` (A,) those that hit; ``bands`` the ray bands traced (a band
    holds at most ``band_rays`` rays); ``trace_s`` the time spent tracing and summing; ``channels``
    with polarization "full", every channel's (N, K) amplitudes by name."""

    offsets_m: np.ndarray
    bounces: np.ndarray
    amplitudes: np.ndarray
    grid_amplitudes: np.ndarray
    nodes: np.ndarray
    cell_m: float
    step_rad: float
    rays: np.ndarray
    hits: np.ndarray
    bands: int
    band_rays: int
    trace_s: float
    #: polarization "full": {"HH", "HV", "VH", "VV": (N, K)} every channel at every pulse (``amplitudes`` is HH)
    channels: dict | None = None


def _band_grids(grid: sbr.RayGrid, band_rays: int):
    """The row bands of ``grid`` of at most ``band_rays`` rays (at least one row each)."""
    rows = max(1, band_rays // grid.nx)
    for j0 in range(0, grid.ny, rows):
        yield dataclasses.replace(grid, y0_m=grid.y0_m + j0 * grid.dy_m, ny=min(rows, grid.ny - j0))


def _aspect_centres(target, direction, freq_hz, cell_m, spacing_m, band_rays, trace):
    """(keys (U,), amplitudes (U, 2, 2), rays, hits, bands) of one aspect, band by band."""
    verts = np.asarray(target.mesh.vertices, dtype=np.float64)
    grid = sbr.ray_grid(verts, direction, spacing_m)
    k2 = 4 * math.pi * freq_hz / C_M_S
    keys, amps, hits, bands = [], [], 0, 0
    half = 1 << (_BITS - 1)
    for sub in _band_grids(grid, band_rays):
        bands += 1
        paths = trace(sub)
        if paths.ray.size == 0:
            continue
        hits += paths.ray.size
        mid = 0.5 * (paths.first_hit_m + paths.last_hit_m)
        pos = mid - (mid @ direction + 0.5 * paths.path_m)[:, None] * direction
        idx = np.floor(pos / cell_m).astype(np.int64)
        if np.any(np.abs(idx) >= half):
            raise ClisarValueError(f"target: the ray paths reach {np.abs(pos).max():.3g} m from the body origin, "
                                   f"beyond the {half} cells of {cell_m:.3g} m a centre's key holds")
        key = ((((idx[:, 0] + half) << _BITS) + idx[:, 1] + half) << _BITS) + idx[:, 2] + half
        key = (key << 5) + paths.bounces
        centre = (idx + 0.5) * cell_m
        amp = paths.amplitudes(np.array([freq_hz]))[:, 0] * np.exp(-1j * k2 * (centre @ direction))[:, None, None]
        u, total = _summed(key, amp)
        keys.append(u)
        amps.append(total)
    if not keys:
        return np.zeros(0, np.int64), np.zeros((0, 2, 2), np.complex128), grid.n_rays, 0, bands
    u, total = _summed(np.concatenate(keys), np.concatenate(amps))
    return u, total, grid.n_rays, hits, bands


def _summed(key: np.ndarray, amp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unique keys (U,), the sums (U, 2, 2) of ``amp`` (R, 2, 2) per key)."""
    u, inv = np.unique(key, return_inverse=True)
    inv = inv.ravel()
    flat = amp.reshape(-1, 4)
    total = np.empty((u.size, 4), np.complex128)
    for c in range(4):
        total[:, c] = (np.bincount(inv, flat[:, c].real, minlength=u.size)
                       + 1j * np.bincount(inv, flat[:, c].imag, minlength=u.size))
    return u, total.reshape(-1, 2, 2)


def _decode(keys: np.ndarray, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    half = 1 << (_BITS - 1)
    mask = (1 << _BITS) - 1
    bounces = keys & 31
    rest = keys >> 5
    idx = np.stack([(rest >> (2 * _BITS)) & mask, (rest >> _BITS) & mask, rest & mask], axis=1) - half
    return (idx + 0.5) * cell_m, bounces


def sbr_centres(target: Target, directions_body: np.ndarray, h_body: np.ndarray, freq_hz: float, *,
                polarization: str, cell_m: float, step_rad: float, max_bounces: int = 3,
                rays_per_wavelength: float = 10, band_rays: int = DEFAULT_BAND_RAYS, device: Any = None,
                method: str = "device", precision: str = "double") -> SbrCentres:
    """The :class:`SbrCentres` of ``target`` seen along ``directions_body`` (N, 3) (towards the
    radar, body frame) with the scene's horizontal ``h_body`` (N, 3) at each pulse, at the
    frequency ``freq_hz`` (the tubes of λ/``rays_per_wavelength``), in one channel
    ``polarization`` ("HH", "VV", "HV", "VH" of the scene's basis, module docstring; "full": all
    four from the same trace, in ``channels``, with ``amplitudes`` the HH channel). Rays are
    traced ``band_rays`` at a time (the memory of one band is about :data:`RAY_BYTES` per ray)."""
    if polarization not in ("HH", "VV", "HV", "VH", "full"):
        raise ClisarValueError(f"polarization: expected one of HH, VV, HV, VH, full, got {polarization!r}")
    d = np.asarray(directions_body, dtype=np.float64)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    if getattr(target, "mesh", None) is None:
        raise ClisarValueError("target: SBR needs a mesh with faces; this target is a point cloud")
    if not 1 <= int(max_bounces) < 32:
        raise ClisarValueError(f"max_bounces: expected 1 to 31 (a centre's key holds 5 bits), got {max_bounces!r}")
    t0 = time.perf_counter()
    spacing = C_M_S / freq_hz / rays_per_wavelength
    nodes, seg, weight = aspect_grid(d, step_rad)

    def trace(grid):
        return sbr.trace_grid(target, grid, max_bounces=max_bounces, method=method, device=device, precision=precision)

    per = [_aspect_centres(target, d[i], freq_hz, cell_m, spacing, band_rays, trace) for i in nodes]
    keys = np.unique(np.concatenate([p[0] for p in per]))
    grid_amp = np.zeros((nodes.size, keys.size, 2, 2), np.complex128)
    for a, p in enumerate(per):
        grid_amp[a, np.searchsorted(keys, p[0])] = p[1]
    offsets, bounces = _decode(keys, cell_m)
    q = basis_rotation(d, h_body)
    if nodes.size == 1:
        lo, hi, w = np.zeros(d.shape[0], np.int64), np.zeros(d.shape[0], np.int64), np.zeros(d.shape[0])
    else:
        lo, hi, w = seg, seg + 1, weight

    def channel(name):
        r, t = sbr.CHANNELS[name]
        amps = np.zeros((d.shape[0], keys.size), np.complex128)
        for i in range(2):
            for j in range(2):
                coef = q[:, i, r] * q[:, j, t]  # S_s[r, t] = Σ_ij Q[i, r] S_b[i, j] Q[j, t]
                amps += coef[:, None] * ((1 - w)[:, None] * grid_amp[lo, :, i, j] + w[:, None] * grid_amp[hi, :, i, j])
        return amps

    channels = {name: channel(name) for name in FULL_CHANNELS} if polarization == "full" else None
    amps = channels["HH"] if channels is not None else channel(polarization)
    return SbrCentres(offsets_m=offsets, bounces=bounces, amplitudes=amps, grid_amplitudes=grid_amp, nodes=nodes,
                      cell_m=float(cell_m), step_rad=float(step_rad), rays=np.array([p[2] for p in per]),
                      hits=np.array([p[3] for p in per]), bands=int(sum(p[4] for p in per)), band_rays=int(band_rays),
                      trace_s=time.perf_counter() - t0, channels=channels)


def ray_estimate(target: Target, wavelength_m: float, rays_per_wavelength: float) -> int:
    """The most rays one aspect traces, over the body axes, the diagonals of the faces and of the
    cube (the silhouette's bounding rectangle at spacing λ/``rays_per_wavelength``), for a plan
    made before the geometry (an estimate: another aspect may need somewhat more)."""
    verts = np.asarray(target.mesh.vertices, dtype=np.float64)
    spacing = wavelength_m / rays_per_wavelength
    dirs = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1), (0, 1, 1), (0, 1, -1),
            (1, 1, 1), (1, 1, -1), (1, -1, 1), (-1, 1, 1)]
    return max(sbr.ray_grid(verts, np.array(v, float), spacing).n_rays for v in dirs)
