"""Imaging geometry: target attitude, per-pulse poses for a coherent processing interval (CPI),
effective rotation, image plane, resolutions, axes, truth-map projections, migration, turntable.

Everything is computed in one inertial frame, TEME (its drift against GCRS, precession and
nutation, is ~1e-11 rad/s, negligible over a CPI), with the radar site's motion included, in
float64. Poses are exactly what :func:`clisar.echo_from_poses` takes:

* ``los_m`` (N, 3): vector from the radar to the target reference point (body origin) at pulse n;
* ``rotations`` (N, 3, 3): body → TEME, so scatterer k is at ``los_m[n] + rotations[n] @ offset[k]``
  seen from the radar.

Pulses are instantaneous (start-stop approximation: the target does not move during the round
trip; geometric positions, no light time). Stepped-frequency bursts are instantaneous too
unless ``subpulse_interval_s`` is given (see :func:`cpi_poses`): exact poses at every step.
For the echo engine's stepped timing (``step_interval_s`` of :func:`clisar.echo_from_poses`),
:meth:`CPIGeometry.pose_rates` gives the poses' time derivatives at the pulse times, and
:func:`range_motion` a range and its derivatives from any series of lines of sight (a predicted
orbit's).

Sign conventions (shared with the turntable model): with ``l`` the LOS unit vector and
``Ω_eff`` the target's rotation relative to the LOS, perpendicular to it, the cross-range unit
vector is ``c = l × Ω_eff/|Ω_eff|``. A scatterer at body offset ``p`` (rotated to the frame) has
range coordinate ``l·p`` (positive away from the radar) and cross-range coordinate ``c·p``; its
range changes at ``dR/dt = |Ω_eff|·(c·p)`` and, with ``exp(-j·4π·f·R/c)``, its Doppler is
``f_D = −2·|Ω_eff|·(c·p)/λ``. The turntable ``R = R0 + x·sin(Ωt) + y·cos(Ωt)`` is the case
``l = ŷ``, ``Ω_eff = Ω·ẑ``: y is range and x cross-range.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import TYPE_CHECKING, Callable

import numpy as np

from . import _checks
from .constants import C_M_S
from .errors import ClisarTypeError, ClisarValueError
from .orbit import (
    EpochWarning,
    NotVisibleError,
    Satellite,
    Site,
    datetimes_from_jd,
    find_passes,
    julian_dates,
    next_pass,
)
from .orbit.frames import as_earth_orientation
from .orbit.times import iso_utc, utc_to_ns

if TYPE_CHECKING:
    import numpy.typing as npt

    from .orbit import EarthOrientation
    from .orbit.times import UtcTime, UtcTimes

__all__ = [
    "Attitude",
    "CPIGeometry",
    "Migration",
    "MigrationWarning",
    "NoRotationError",
    "PoseRates",
    "cpi_poses",
    "range_motion",
    "time_derivatives",
    "turntable_poses",
    "turntable_ranges_m",
    "lvlh_rotations",
]

_ORTHO_TOL = 1e-9
_STENCIL_S = 1e-3  # half-width of the central difference for the reference-time rotation rate
_NS_PER_S = 1_000_000_000


class NoRotationError(ClisarValueError):
    """The target barely rotates relative to the line of sight: no cross-range resolution."""


class MigrationWarning(UserWarning):
    """Scatterers migrate through more than one resolution cell during the CPI."""


# ---------------------------------------------------------------------------------------------
# attitude
# ---------------------------------------------------------------------------------------------
def lvlh_rotations(position_m: npt.ArrayLike, velocity_m_s: npt.ArrayLike) -> np.ndarray:
    """Nadir-pointing (LVLH) body → frame rotations (N, 3, 3).

    Body z points to nadir (−r̂), body y against the orbit normal (−(r × v)/|r × v|), body x
    completes the right-handed triad (≈ along the velocity for a circular orbit).
    """
    r = np.asarray(position_m, dtype=np.float64)
    v = np.asarray(velocity_m_s, dtype=np.float64)
    z = -r / np.linalg.norm(r, axis=-1, keepdims=True)
    h = np.cross(r, v)
    y = -h / np.linalg.norm(h, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def _axis_rotations(axis: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Right-handed rotations by ``angles`` (N,) about the unit ``axis`` (3,) (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    s, c = np.sin(angles)[:, None, None], np.cos(angles)[:, None, None]
    return np.eye(3) + s * kx + (1.0 - c) * (kx @ kx)


def _check_rotations(name: str, rot, n: int) -> np.ndarray:
    a = np.asarray(rot)
    if a.shape != (n, 3, 3):
        raise ClisarValueError(f"{name}: expected body-to-TEME rotations of shape ({n}, 3, 3), got shape {a.shape}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ClisarValueError(f"{name}: expected finite rotation matrices")
    err = np.abs(np.einsum("nki,nkj->nij", a, a) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(a)
    bad = np.flatnonzero((err > _ORTHO_TOL) | (det < 0))
    if bad.size:
        i = int(bad[0])
        raise ClisarValueError(f"{name}: expected proper orthonormal matrices (|R^T R - I| <= 1e-9, det +1), but matrix {i} has |R^T R - I| = {err[i]:.3g}, det = {det[i]:.6f}")
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Attitude:
    """How the target body is oriented in TEME over time (body → TEME rotations).

    Build with :meth:`lvlh` (nadir pointing, the default), :meth:`inertial` (fixed in inertial
    space), :meth:`spin` (constant rate about a body axis), :meth:`from_function` or
    :meth:`from_quaternions`. ``cpi_poses`` also accepts the strings ``"lvlh"`` and ``"inertial"``
    and a bare callable.
    """

    kind: str
    rotation: np.ndarray | None = None
    axis_body: np.ndarray | None = None
    rate_rad_s: float = 0.0
    function: Callable | None = None
    table_ns: np.ndarray | None = None
    table_quat_xyzw: np.ndarray | None = None

    @classmethod
    def lvlh(cls) -> "Attitude":
        """Nadir pointing, rotating once per orbit (see :func:`lvlh_rotations`)."""
        return cls("lvlh")

    @classmethod
    def inertial(cls, rotation: npt.ArrayLike | None = None) -> "Attitude":
        """Fixed in inertial space: ``rotation`` (3, 3) body → TEME, or None for the LVLH
        orientation at the CPI reference time."""
        if rotation is not None:
            rotation = _check_rotations("rotation", np.asarray(rotation, dtype=np.float64)[None], 1)[0]
        return cls("inertial", rotation=rotation)

    @classmethod
    def spin(cls, rate_rad_s: float, axis_body: npt.ArrayLike = (0.0, 0.0, 1.0),
             initial: npt.ArrayLike | None = None) -> "Attitude":
        """Spinning at ``rate_rad_s`` (right-handed) about the body axis ``axis_body``:
        ``R(t) = R0 · Rot(axis_body, rate·(t − t_ref))`` with ``R0 = initial`` (3, 3) body → TEME, or
        the LVLH orientation at the CPI reference time when None."""
        rate = _checks.finite("rate_rad_s", rate_rad_s)
        axis = np.asarray(axis_body, dtype=np.float64)
        if axis.shape != (3,) or not np.all(np.isfinite(axis)) or not np.linalg.norm(axis) > 0:
            raise ClisarValueError(f"axis_body: expected a finite non-zero 3-vector, got {axis_body!r}")
        if initial is not None:
            initial = _check_rotations("initial", np.asarray(initial, dtype=np.float64)[None], 1)[0]
        return cls("spin", rotation=initial, axis_body=axis / np.linalg.norm(axis), rate_rad_s=rate)

    @classmethod
    def from_function(cls, function: Callable) -> "Attitude":
        """``function(times_utc, position_teme_m, velocity_teme_m_s) -> (N, 3, 3)`` body → TEME,
        with times_utc (N,) datetime64[ns] and the target's TEME states (N, 3)."""
        if not callable(function):
            raise ClisarTypeError(f"function: expected a callable, got {type(function).__name__}")
        return cls("function", function=function)

    @classmethod
    def from_quaternions(cls, times_utc: UtcTimes, quaternions: npt.ArrayLike, *, scalar_first: bool) -> "Attitude":
        """A table of body → TEME unit quaternions (K, 4) at increasing UTC times (K ≥ 2),
        interpolated by SLERP. ``scalar_first`` says whether rows are (w, x, y, z) or (x, y, z, w);
        it has no default because the two orders are easily confused."""
        if not isinstance(scalar_first, bool):
            raise ClisarTypeError(f"scalar_first: expected True (w, x, y, z) or False (x, y, z, w), got {scalar_first!r}")
        ns = utc_to_ns(times_utc, "times_utc").ravel()
        q = np.asarray(quaternions, dtype=np.float64)
        if q.shape != (ns.size, 4):
            raise ClisarValueError(f"quaternions: expected shape ({ns.size}, 4), one per time, got {q.shape}")
        if ns.size < 2 or np.any(np.diff(ns) <= 0):
            raise ClisarValueError("times_utc: expected at least 2 strictly increasing times for the quaternion table")
        norms = np.linalg.norm(q, axis=1)
        if not np.all(np.isfinite(q)) or np.any(np.abs(norms - 1.0) > 1e-6):
            i = int(np.argmax(np.where(np.isfinite(norms), np.abs(norms - 1.0), np.inf)))
            raise ClisarValueError(f"quaternions: expected unit quaternions (|q| = 1 within 1e-6), row {i} has |q| = {float(norms[i])!r}")
        xyzw = q[:, [1, 2, 3, 0]] if scalar_first else q
        return cls("table", table_ns=ns, table_quat_xyzw=xyzw / norms[:, None])

    def describe(self) -> str:
        if self.kind == "spin":
            return f"spin {self.rate_rad_s:g} rad/s about body {np.round(self.axis_body, 6).tolist()}"
        return self.kind

    def rotations_at(self, ns: np.ndarray, t_rel_s: np.ndarray, r_m, v_m_s, ref_index: int) -> np.ndarray:
        """(N, 3, 3) body → TEME rotations at UTC times ``ns`` (int64 ns), ``t_rel_s`` seconds from
        the CPI reference time, for the target's TEME states ``r_m``, ``v_m_s`` (N, 3); row
        ``ref_index`` is the state at the reference time (the LVLH orientation there, when the
        attitude starts from it)."""
        n = ns.size
        if self.kind == "lvlh":
            return lvlh_rotations(r_m, v_m_s)
        if self.kind in ("inertial", "spin"):
            r0 = self.rotation if self.rotation is not None else lvlh_rotations(r_m[ref_index], v_m_s[ref_index])
            if self.kind == "inertial":
                return np.broadcast_to(r0, (n, 3, 3)).copy()
            return r0 @ _axis_rotations(self.axis_body, self.rate_rad_s * t_rel_s)
        if self.kind == "function":
            try:
                out = self.function(ns.astype("datetime64[ns]"), r_m.copy(), v_m_s.copy())
            except ClisarValueError:
                raise
            except Exception as exc:
                raise ClisarValueError(f"attitude: the attitude function raised {type(exc).__name__}: {exc}") from exc
            return _check_rotations("attitude (function output)", out, n)
        if self.kind == "table":
            from scipy.spatial.transform import Rotation, Slerp

            lo, hi = self.table_ns[0], self.table_ns[-1]
            if ns.min() < lo or ns.max() > hi:
                raise ClisarValueError(
                    f"attitude: the quaternion table covers {iso_utc(np.datetime64(int(lo), 'ns'))} to {iso_utc(np.datetime64(int(hi), 'ns'))}, "
                    f"but the CPI needs {iso_utc(np.datetime64(int(ns.min()), 'ns'))} to {iso_utc(np.datetime64(int(ns.max()), 'ns'))}")
            slerp = Slerp((self.table_ns - lo) * 1e-9, Rotation.from_quat(self.table_quat_xyzw))
            return slerp((ns - lo) * 1e-9).as_matrix()
        raise ClisarValueError(f"attitude: unknown kind {self.kind!r}")  # pragma: no cover


def _attitude(value) -> Attitude:
    if isinstance(value, Attitude):
        return value
    if isinstance(value, str):
        if value == "lvlh":
            return Attitude.lvlh()
        if value == "inertial":
            return Attitude.inertial()
        hint = "; for a spinning target use clisar.Attitude.spin(rate_rad_s, axis_body)" if value == "spin" else ""
        raise ClisarValueError(f"attitude: expected 'lvlh', 'inertial', a clisar.Attitude or a callable, got {value!r}{hint}")
    if callable(value):
        return Attitude.from_function(value)
    raise ClisarTypeError(f"attitude: expected 'lvlh', 'inertial', a clisar.Attitude or a callable, got {type(value).__name__}")


# ---------------------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Migration:
    """Predicted migration through resolution cells during the CPI, per scatterer (K,).

    range_m: peak-to-peak change of the range coordinate ``l·p`` (≈ |x|·Δθ); cross_range_m:
    peak-to-peak change of the Doppler-derived cross-range coordinate (≈ |y|·Δθ, plus any change
    of |Ω_eff|). The ``*_cells`` values are the largest over scatterers, in resolution cells;
    rotation_angle_rad: the CPI's Δθ.

    Range-Doppler imaging and the Fourier sparse model assume less than one cell; polar format
    and back-projection (``formation="polar"``, ``"backprojection"``) follow the migration.
    """

    range_m: np.ndarray
    cross_range_m: np.ndarray
    range_cells: float
    cross_range_cells: float
    rotation_angle_rad: float = math.nan

    @property
    def exceeds_one_cell(self) -> bool:
        return bool(self.range_cells > 1.0 or self.cross_range_cells > 1.0)

    def describe(self) -> str:
        """The largest migration in cells and metres, as the migration warning states it."""
        return (f"scatterers migrate through up to {self.range_cells:.2f} range cells ({self.range_m.max():.3g} m) and "
                f"{self.cross_range_cells:.2f} cross-range cells ({self.cross_range_m.max():.3g} m) during the CPI "
                f"(Δθ = {self.rotation_angle_rad:.4g} rad)")


@dataclasses.dataclass(frozen=True, eq=False)
class PoseRates:
    """Time derivatives of a CPI's poses at its pulse times (:meth:`CPIGeometry.pose_rates`).

    los_rate_m_s, los_accel_m_s2 (N, 3): dρ/dt, d²ρ/dt² of ``los_m``; rotation_rates_per_s,
    rotation_accels_per_s2 (N, 3, 3): dQ/dt, d²Q/dt² of ``rotations``; ref_range_rate_m_s,
    ref_range_accel_m_s2 (N,): d|ρ|/dt and d²|ρ|/dt² of the reference point's range, from the
    same derivatives (the positions', not SGP4's velocities: phases follow the positions).
    """

    los_rate_m_s: np.ndarray
    los_accel_m_s2: np.ndarray
    rotation_rates_per_s: np.ndarray
    rotation_accels_per_s2: np.ndarray
    ref_range_rate_m_s: np.ndarray
    ref_range_accel_m_s2: np.ndarray

    def echo_kwargs(self) -> dict:
        """The pose derivatives as :func:`clisar.echo_from_poses` takes them (with ``step_interval_s``)."""
        return dict(los_rate_m_s=self.los_rate_m_s, los_accel_m_s2=self.los_accel_m_s2,
                    rotation_rates_per_s=self.rotation_rates_per_s, rotation_accels_per_s2=self.rotation_accels_per_s2)


def _fornberg(x: np.ndarray, order: int) -> np.ndarray:
    """Weights (len(x), order + 1) of the derivatives 0..order at 0 from samples at x (Fornberg)."""
    n = x.size
    c = np.zeros((n, order + 1))
    c[0, 0] = 1.0
    c1, c4 = 1.0, x[0]
    for i in range(1, n):
        mn = min(i, order)
        c2, c5, c4 = 1.0, c4, x[i]
        for j in range(i):
            c3 = x[i] - x[j]
            c2 *= c3
            if j == i - 1:
                for k in range(mn, 0, -1):
                    c[i, k] = c1 * (k * c[i - 1, k - 1] - c5 * c[i - 1, k]) / c2
                c[i, 0] = -c1 * c5 * c[i - 1, 0] / c2
            for k in range(mn, 0, -1):
                c[j, k] = (c4 * c[j, k] - k * c[j, k - 1]) / c3
            c[j, 0] = c4 * c[j, 0] / c3
        c1 = c2
    return c


def time_derivatives(values: npt.ArrayLike, slow_time_s: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """First and second time derivatives of samples ``values`` (N, ...) at increasing times
    ``slow_time_s`` (N,), each of the shape of ``values``.

    Finite differences on the 5 nearest samples (all of them when N < 5; one-sided at the ends),
    weights by Fornberg's algorithm for any spacing: exact for polynomials of degree 4. For
    uniform spacing h the truncation error is ≈ h⁴·|f⁽⁵⁾|/30 (first derivative, centred) and the
    rounding ≈ 1.5·ulp(f)/h (first) and 5·ulp(f)/h² (second): for a LEO line of sight (~1e6 m)
    at 50 Hz, ~1e-12 m/s of truncation and ~1e-8 m/s of rounding in its rate; ~1e-14 s⁻¹ for
    rotation matrices.
    """
    v = np.asarray(values, dtype=np.float64)
    t = np.asarray(slow_time_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ClisarValueError(f"slow_time_s: expected at least 2 finite, strictly increasing times, got shape {t.shape}")
    if v.shape[:1] != t.shape or not np.all(np.isfinite(v)):
        raise ClisarValueError(f"values: expected finite samples of shape ({t.size}, ...), one per time, got {v.shape}")
    n = t.size
    w = min(5, n)
    flat = v.reshape(n, -1)
    d1, d2 = np.empty_like(flat), np.empty_like(flat)
    for i in range(n):
        lo = min(max(i - w // 2, 0), n - w)
        c = _fornberg(t[lo:lo + w] - t[i], 2)
        block = flat[lo:lo + w] - flat[i]  # the weights sum to zero: differences keep the rounding small
        d1[i] = c[:, 1] @ block
        d2[i] = c[:, 2] @ block
    return d1.reshape(v.shape), d2.reshape(v.shape)


def _norm_motion(rho: np.ndarray, rate: np.ndarray, accel: np.ndarray):
    """|ρ| and its first two time derivatives from ρ, dρ/dt, d²ρ/dt² (N, 3)."""
    r = np.linalg.norm(rho, axis=1)
    rd = np.einsum("ni,ni->n", rho, rate) / r
    rdd = (np.einsum("ni,ni->n", rate, rate) + np.einsum("ni,ni->n", rho, accel) - rd * rd) / r
    return r, rd, rdd


def range_motion(los_m: npt.ArrayLike, slow_time_s: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(range_m, range_rate_m_s, range_accel_m_s2), each (N,): |ρ| of lines of sight ``los_m``
    (N, 3) at the pulse times ``slow_time_s`` and its derivatives, from :func:`time_derivatives`
    of ρ. For a predicted orbit (``clisar.motion.state_perturbation_los_m``,
    ``predicted_tle_los_m``) this is the range tracker's prediction over each burst, what
    ``ref_range_rate_m_s`` and ``ref_range_accel_m_s2`` of :func:`clisar.echo_from_poses` take."""
    rho = np.asarray(los_m, dtype=np.float64)
    if rho.ndim != 2 or rho.shape[1] != 3:
        raise ClisarValueError(f"los_m: expected shape (N, 3), got {rho.shape}")
    rate, accel = time_derivatives(rho, slow_time_s)
    return _norm_motion(rho, rate, accel)


@dataclasses.dataclass(frozen=True, eq=False)
class CPIGeometry:
    """Per-pulse poses and the imaging geometry of one CPI (N pulses, M frequencies).

    Pose arrays (frame: ``frame``, "TEME" or "turntable"):
      los_m (N, 3), rotations (N, 3, 3) body → frame, ref_range_m (N,) = |los_m|,
      range_rate_m_s (N,) of the reference point (from SGP4's velocities, which differ from the
      derivative of its positions by up to ~1 cm/s; phases follow the positions).
    Times: slow_time_s (N,) seconds from the reference time (the CPI midpoint); times_utc, jd, fr
      (N,) and reference_time_utc for orbital geometry (None for the turntable).
    Rotation: omega_eff_rad_s (N, 3) effective rotation vector (frame, ⟂ LOS) at each pulse,
      omega_eff_ref_rad_s (3,) at the reference time; rotation_angle_rad Δθ = ∫|Ω_eff|dt between
      the first and last pulse.
    Image plane at the reference time: range_unit, cross_range_unit (3,) in the frame and
      range_unit_body, cross_range_unit_body (3,) in body coordinates.
    Resolution: range_resolution_m = c/(2B) with B = M·Δf; cross_range_resolution_m = λc/(2Δθ)
      (the nominal resolutions); range_pixel_m, cross_range_pixel_m: the spacing of the axes below
      (cross-range: λc·PRF/(2N·Ω̄) = (N−1)/N of the nominal resolution, Ω̄ = Δθ over the CPI).
    Axes of every image clisar forms (``clisar.reconstruct``: an inverse DFT over frequency and an
      inverse DFT over pulses, both fftshifted), one per row and column, ascending:
      range_axis_m (M,) = (m − M//2)·c/(2B), positive away from the radar; cross_range_axis_m (N,)
      = λc·d_k/(2Ω̄) with d = fftshift(fftfreq(N, 1/PRF)), positive along l × Ω̂_eff (the receding
      side); doppler_axis_hz (N,) = −d, the Doppler of each column's scatterers
      (f_D = −2Ω̄x/λ with the echo convention exp(−j4πfR/c)), so it runs from + to −.
    Scatterers (when offsets were given): scatterer_range_m, scatterer_cross_range_m (K,) at the
      reference time (truth map), migration (:class:`Migration`).
    Intra-burst motion (when subpulse_interval_s was given): subpulse_los_m (N, M, 3),
      subpulse_rotations (N, M, 3, 3), the pose when frequency m of burst n is sent at
      ``t_n + m·subpulse_interval_s``.
    """

    frame: str
    attitude: str
    slow_time_s: np.ndarray
    times_utc: np.ndarray | None
    jd: np.ndarray | None
    fr: np.ndarray | None
    reference_time_utc: np.datetime64 | None
    los_m: np.ndarray
    rotations: np.ndarray
    ref_range_m: np.ndarray
    range_rate_m_s: np.ndarray
    azimuth_deg: np.ndarray | None
    elevation_deg: np.ndarray | None
    freqs_hz: np.ndarray
    prf_hz: float
    center_freq_hz: float
    wavelength_m: float
    bandwidth_hz: float
    omega_eff_rad_s: np.ndarray
    omega_eff_ref_rad_s: np.ndarray
    rotation_angle_rad: float
    range_unit: np.ndarray
    cross_range_unit: np.ndarray
    range_unit_body: np.ndarray
    cross_range_unit_body: np.ndarray
    range_resolution_m: float
    cross_range_resolution_m: float
    range_axis_m: np.ndarray
    doppler_axis_hz: np.ndarray
    cross_range_axis_m: np.ndarray
    scatterer_range_m: np.ndarray | None = None
    scatterer_cross_range_m: np.ndarray | None = None
    migration: Migration | None = None
    subpulse_interval_s: float | None = None
    subpulse_los_m: np.ndarray | None = None
    subpulse_rotations: np.ndarray | None = None
    _u_body: np.ndarray = dataclasses.field(default=None, repr=False)
    _omega_body: np.ndarray = dataclasses.field(default=None, repr=False)

    @classmethod
    def from_arrays(cls, arrays: dict, *, prf_hz: float | None = None, frame: str = "stored",
                    attitude: str = "stored poses") -> "CPIGeometry":
        """The geometry of stored poses, named as in the data files (docs/outputs.md): ``freqs_hz``,
        ``slow_time_s``, ``los_m`` and ``rotations`` are needed; ``range_unit_body``,
        ``cross_range_unit_body``, ``range_unit``, ``cross_range_unit``, ``omega_eff_ref_rad_s``,
        ``range_axis_m``, ``cross_range_axis_m`` and ``doppler_axis_hz`` are taken as stored where
        given, else formed as :func:`cpi_poses` forms them with the pulse N//2 as the reference;
        ``scatterer_offsets_m`` (optional) gives the truth projections and the migration. The
        effective rotation per pulse is recomputed from the poses. ``prf_hz`` defaults to the pulse
        rate of ``slow_time_s``. No UTC times (times_utc, jd, fr, reference_time_utc are None)."""
        def get(name, shape, default=None):
            if name not in arrays or arrays[name] is None:
                if default is not None:
                    return default
                raise ClisarValueError(f"arrays: a stored geometry needs {name!r}; found {sorted(arrays)}")
            a = np.asarray(arrays[name], dtype=np.float64)
            fits = a.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, a.shape))
            if not fits or not np.all(np.isfinite(a)):
                raise ClisarValueError(f"arrays[{name!r}]: expected finite values of shape {shape} (None: any), "
                                       f"got {a.shape}")
            return a

        t = get("slow_time_s", (None,))
        n = t.size
        los, rot = get("los_m", (n, 3)), get("rotations", (n, 3, 3))
        if n < 2 or not np.all(np.diff(t) > 0):
            raise ClisarValueError(f"arrays['slow_time_s']: expected N >= 2 increasing pulse times, got {t.size}")
        prf = (n - 1) / (t[-1] - t[0]) if prf_hz is None else prf_hz
        freqs, prf, fc, wavelength, bandwidth = _radar(get("freqs_hz", (None,)), prf)
        u = np.einsum("nji,nj->ni", rot, _unit(los))  # the LOS in body axes
        w_body = _sample_rates(u, t)
        w_frame = np.einsum("nij,nj->ni", rot, w_body)
        ref = n // 2
        w_ref = get("omega_eff_ref_rad_s", (3,), w_frame[ref])
        l_ref = get("range_unit", (3,), _unit(los[ref]))
        omega = float(np.linalg.norm(w_ref))
        c_ref = np.cross(l_ref, w_ref / omega if omega > 0 else np.array([0.0, 0.0, 1.0]))
        c_ref = get("cross_range_unit", (3,), c_ref / np.linalg.norm(c_ref))
        dtheta = _arc_length(u)
        duration = float(t[-1] - t[0])
        w_mean = dtheta / duration
        dop = np.fft.fftshift(np.fft.fftfreq(n, 1.0 / prf))
        range_res = C_M_S / (2.0 * bandwidth)
        geom = cls(frame=frame, attitude=attitude, slow_time_s=t, times_utc=None, jd=None, fr=None,
                   reference_time_utc=None, los_m=los, rotations=rot, ref_range_m=np.linalg.norm(los, axis=1),
                   range_rate_m_s=range_motion(los, t)[1] if n > 2 else np.zeros(n), azimuth_deg=None,
                   elevation_deg=None, freqs_hz=freqs, prf_hz=prf, center_freq_hz=fc, wavelength_m=wavelength,
                   bandwidth_hz=bandwidth, omega_eff_rad_s=w_frame, omega_eff_ref_rad_s=w_ref,
                   rotation_angle_rad=dtheta, range_unit=l_ref, cross_range_unit=c_ref,
                   range_unit_body=get("range_unit_body", (3,), rot[ref].T @ l_ref),
                   cross_range_unit_body=get("cross_range_unit_body", (3,), rot[ref].T @ c_ref),
                   range_resolution_m=range_res,
                   cross_range_resolution_m=wavelength / (2.0 * dtheta) if dtheta > 0 else math.inf,
                   range_axis_m=get("range_axis_m", (freqs.size,),
                                    (np.arange(freqs.size) - freqs.size // 2) * range_res),
                   doppler_axis_hz=get("doppler_axis_hz", (n,), -dop),
                   cross_range_axis_m=get("cross_range_axis_m", (n,), wavelength * dop / (2.0 * w_mean) if w_mean > 0
                                          else np.full(n, np.nan)),
                   _u_body=u, _omega_body=w_body)
        if arrays.get("scatterer_offsets_m") is not None and np.size(arrays["scatterer_offsets_m"]):
            offsets = _offsets(np.asarray(arrays["scatterer_offsets_m"], dtype=np.float64))
            rng, cross = geom.project(offsets)
            geom = dataclasses.replace(geom, scatterer_range_m=rng, scatterer_cross_range_m=cross,
                                       migration=geom.predict_migration(offsets, warn=False))
        return geom

    @property
    def n_pulses(self) -> int:
        return int(self.los_m.shape[0])

    @property
    def range_pixel_m(self) -> float:
        """Spacing of ``range_axis_m`` (equal to the range resolution c/(2B))."""
        return float(self.range_axis_m[1] - self.range_axis_m[0]) if self.range_axis_m.size > 1 else self.range_resolution_m

    @property
    def cross_range_pixel_m(self) -> float:
        """Spacing of ``cross_range_axis_m``: (N−1)/N of the nominal cross-range resolution."""
        a = self.cross_range_axis_m
        return float(a[1] - a[0]) if a.size > 1 else self.cross_range_resolution_m

    @property
    def duration_s(self) -> float:
        return float(self.slow_time_s[-1] - self.slow_time_s[0])

    def project(self, offsets_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(range_m, cross_range_m), each (K,): body offsets (K, 3) projected on the image plane
        at the reference time (far-field, linear in the offsets)."""
        o = _offsets(offsets_m)
        return o @ self.range_unit_body, o @ self.cross_range_unit_body

    def predict_migration(self, offsets_m: np.ndarray, *, warn: bool = True, _stacklevel: int = 2) -> Migration:
        """Migration of each scatterer through range and cross-range cells over the CPI; warns
        (:class:`MigrationWarning`) when it exceeds one cell and ``warn``."""
        o = _offsets(offsets_m)
        n = self.n_pulses
        idx = np.unique(np.linspace(0, n - 1, min(n, 9)).round().astype(int))
        u = self._u_body[idx]
        w = self._omega_body[idx]
        wn = np.linalg.norm(w, axis=1)
        c = np.cross(u, w / np.where(wn > 0, wn, 1.0)[:, None])
        w_mean = self.rotation_angle_rad / self.duration_s if self.duration_s > 0 else 0.0
        scale = wn / w_mean if w_mean > 0 else np.ones_like(wn)
        rng = o @ u.T  # (K, samples)
        cross = (o @ c.T) * scale
        mig = Migration(range_m=np.ptp(rng, axis=1), cross_range_m=np.ptp(cross, axis=1),
                        range_cells=float(np.ptp(rng, axis=1).max() / self.range_resolution_m),
                        cross_range_cells=float(np.ptp(cross, axis=1).max() / self.cross_range_resolution_m),
                        rotation_angle_rad=float(self.rotation_angle_rad))
        if warn and mig.exceeds_one_cell:
            warnings.warn(
                f"{mig.describe()}; range-Doppler imaging and the Fourier sparse model assume "
                f"less than one cell: image on the true k-space samples (imaging.formation = \"polar\" or \"auto\"; "
                f"formation=\"polar\" in clisar.reconstruct) or on the exact geometry (\"backprojection\"), or "
                f"shorten the CPI or lower the bandwidth",
                MigrationWarning, stacklevel=_stacklevel)
        return mig

    def subpulse_ranges_m(self, offsets_m: np.ndarray, m: int) -> np.ndarray:
        """Ranges (N, K) of the scatterers when frequency ``m`` of each burst is sent (needs
        ``subpulse_interval_s``). Row m of an echo with intra-burst motion, compensated on the
        reference point at the burst time, is ``phase_sum(geom.subpulse_ranges_m(offsets, m),
        amplitudes, freqs_hz[m:m+1], ref_range_m=geom.ref_range_m)``."""
        if self.subpulse_los_m is None:
            raise ClisarValueError("subpulse_ranges_m: this geometry has no sub-pulse poses; pass subpulse_interval_s to cpi_poses")
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or not 0 <= m < self.freqs_hz.size:
            raise ClisarValueError(f"m: expected a frequency index in [0, {self.freqs_hz.size}), got {m!r}")
        rho = self.subpulse_los_m[:, m]
        return np.linalg.norm(rho, axis=1)[:, None] + _range_offsets(rho, self.subpulse_rotations[:, m], _offsets(offsets_m))

    def pose_rates(self) -> PoseRates:
        """The poses' first and second time derivatives at the pulse times, by
        :func:`time_derivatives` of ``los_m`` and ``rotations`` over the pulses, and the reference
        range's (d|ρ|/dt, d²|ρ|/dt²) from them: the motion over a stepped-frequency burst, for
        ``clisar.echo_from_poses(..., step_interval_s=T, **geometry.pose_rates().echo_kwargs())``.
        On a LEO pass at 50 Hz the range rates are good to ~1e-8 m/s (rounding), ~2e-10 m over a
        20 ms burst."""
        t = self.slow_time_s
        lr, la = time_derivatives(self.los_m, t)
        qr, qa = time_derivatives(self.rotations, t)
        _, rr, ra = _norm_motion(self.los_m, lr, la)
        return PoseRates(los_rate_m_s=lr, los_accel_m_s2=la, rotation_rates_per_s=qr, rotation_accels_per_s2=qa,
                         ref_range_rate_m_s=rr, ref_range_accel_m_s2=ra)

    def scatterer_range_motion(self, offsets_m: np.ndarray, rates: PoseRates | None = None, *, relative: bool = False
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ranges_m, range_rates_m_s, range_accels_m_s2), each (N, K): every scatterer's range
        |ρ + Q·p| at the pulse times and its first two time derivatives under the pose motion
        ``rates`` (default :meth:`pose_rates`), for ``clisar.phase_sum(..., step_interval_s=T,
        range_rates_m_s=..., range_accels_m_s2=...)``. The parts relative to the reference point
        (ΔR = |ρ + Q·p| − |ρ| and its derivatives, what ``relative`` returns instead) are formed
        without cancellation, ~1e-15 m at any range. Memory: 3·N·K·8 bytes."""
        o = _offsets(offsets_m)
        pr = self.pose_rates() if rates is None else rates
        rho, rhod, rhodd = self.los_m[:, None, :], pr.los_rate_m_s[:, None, :], pr.los_accel_m_s2[:, None, :]
        q = np.einsum("nij,kj->nki", self.rotations, o)
        qd = np.einsum("nij,kj->nki", pr.rotation_rates_per_s, o)
        qdd = np.einsum("nij,kj->nki", pr.rotation_accels_per_s2, o)
        r, rd0, rdd0 = _norm_motion(self.los_m, pr.los_rate_m_s, pr.los_accel_m_s2)

        def dot(a, b):
            return np.einsum("nki,nki->nk", *np.broadcast_arrays(a, b))

        nv = np.linalg.norm(rho + q, axis=2)
        # ΔR' = (v·v' − ρ·ρ' − |ρ|'·ΔR)/|v| and ΔR'' likewise, v = ρ + q: no difference of large terms
        dr = (2.0 * dot(rho, q) + dot(q, q)) / (nv + r[:, None])
        drd = (dot(rho, qd) + dot(q, rhod) + dot(q, qd) - rd0[:, None] * dr) / nv
        cb = 2.0 * dot(rhod, qd) + dot(qd, qd) + dot(rho, qdd) + dot(q, rhodd) + dot(q, qdd)
        ddr = (cb - drd * (2.0 * rd0[:, None] + drd) - rdd0[:, None] * dr) / nv
        if relative:
            return dr, drd, ddr
        return r[:, None] + dr, rd0[:, None] + drd, rdd0[:, None] + ddr

    def range_offsets_m(self, offsets_m: np.ndarray, pulses: npt.ArrayLike | None = None) -> np.ndarray:
        """ΔR[n, k] = |los[n] + rot[n] @ offset[k]| − |los[n]| (N, K), formed without cancellation
        as ``(2ρ·q + q·q)/(|ρ + q| + |ρ|)``: exact to ~1e-15 m at any range, GEO included."""
        o = _offsets(offsets_m)
        sel = slice(None) if pulses is None else np.asarray(pulses)
        return _range_offsets(self.los_m[sel], self.rotations[sel], o)


def _range_offsets(rho: np.ndarray, rot: np.ndarray, o: np.ndarray) -> np.ndarray:
    """|ρ + R·o| − |ρ| (N, K) as (2ρ·q + q·q)/(|ρ + q| + |ρ|), q = R·o: no cancellation."""
    q = np.einsum("nij,kj->nki", rot, o)
    num = 2.0 * np.einsum("ni,nki->nk", rho, q) + np.einsum("nki,nki->nk", q, q)
    den = np.linalg.norm(rho[:, None, :] + q, axis=2) + np.linalg.norm(rho, axis=1)[:, None]
    return num / den


def _offsets(offsets_m) -> np.ndarray:
    o = np.asarray(offsets_m)
    if o.dtype != np.float64:
        raise ClisarTypeError(f"offsets_m: expected a float64 array of body offsets in metres, got dtype {o.dtype}")
    if o.ndim != 2 or o.shape[1] != 3 or o.shape[0] == 0:
        raise ClisarValueError(f"offsets_m: expected shape (K, 3) with K >= 1, got {o.shape}")
    if not np.all(np.isfinite(o)):
        raise ClisarValueError("offsets_m: expected finite offsets")
    return o


# ---------------------------------------------------------------------------------------------
# shared assembly
# ---------------------------------------------------------------------------------------------
def _radar(freqs_hz, prf_hz):
    f = np.asarray(freqs_hz)
    if f.dtype != np.float64:
        raise ClisarTypeError(f"freqs_hz: expected a float64 array, got dtype {f.dtype}")
    if f.ndim != 1 or f.size < 2:
        raise ClisarValueError(f"freqs_hz: expected shape (M,) with M >= 2 frequencies, got {f.shape}")
    if not np.all(np.isfinite(f)) or not np.all(f > 0):
        raise ClisarValueError("freqs_hz: expected finite positive frequencies in Hz")
    step = (f.max() - f.min()) / (f.size - 1)
    if not step > 0:
        raise ClisarValueError("freqs_hz: expected frequencies spanning a band (all are equal)")
    prf = _checks.finite("prf_hz", prf_hz)
    if not prf > 0:
        raise ClisarValueError(f"prf_hz: expected a positive pulse repetition frequency in Hz, got {prf!r}")
    fc = float(f.mean())
    return f, prf, fc, C_M_S / fc, f.size * step


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _arc_length(u: np.ndarray) -> float:
    """Σ angle(u_n, u_{n+1}) for unit vectors (N, 3): ∫|du/dt| dt."""
    a, b = u[:-1], u[1:]
    return float(np.sum(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.einsum("ni,ni->n", a, b))))


def _interval_rates(u: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rotation vector (N−1, 3) that turns u_i into u_{i+1} in t_{i+1} − t_i, divided by the step.

    ``Ω = du/dt × u`` for a unit vector moving on the sphere; the chord form is exact for a
    constant rotation, however large the step.
    """
    a, b = u[:-1], u[1:]
    axis = np.cross(b, a)
    s = np.linalg.norm(axis, axis=1)
    angle = np.arctan2(s, np.einsum("ni,ni->n", a, b))
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(s > 0, angle / np.where(s > 0, s, 1.0), 0.0) / np.diff(t)
    return axis * scale[:, None]


def _sample_rates(u: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Ω_eff (body axes) at every sample (N, 3): mean of the neighbouring interval rates inside,
    linear extrapolation of them at the ends (second order; exact for a constant rotation)."""
    w = _interval_rates(u, t)
    if w.shape[0] == 1:
        return np.repeat(w, 2, axis=0)
    mid = 0.5 * (t[:-1] + t[1:])
    out = np.empty((t.size, 3))
    f = ((t[1:-1] - mid[:-1]) / (mid[1:] - mid[:-1]))[:, None]
    out[1:-1] = (1.0 - f) * w[:-1] + f * w[1:]
    out[0] = w[0] + (w[1] - w[0]) * ((t[0] - mid[0]) / (mid[1] - mid[0]))
    out[-1] = w[-1] + (w[-1] - w[-2]) * ((t[-1] - mid[-1]) / (mid[-1] - mid[-2]))
    return out


def _no_rotation_message(dtheta, omega, duration_s, wavelength_m, range_res_m, prf, limit_m, what):
    res = wavelength_m / (2.0 * dtheta) if dtheta > 0 else math.inf
    head = (f"{what}: the line of sight rotates by only {dtheta:.3g} rad relative to the target over the "
            f"{duration_s:.4g} s CPI (|Ω_eff| = {omega:.3g} rad/s), so the cross-range resolution λc/(2Δθ) would be "
            f"{res:.3g} m (limit max_cross_range_resolution_m = {limit_m:g}): no cross-range image can be formed.")
    if omega > 0 and math.isfinite(omega):
        need = wavelength_m / (2.0 * range_res_m * omega)
        need_lim = wavelength_m / (2.0 * limit_m * omega)
        return (f"{head} At this rate a {range_res_m:.3g} m cross-range resolution (square cells) needs a CPI of "
                f"{need:.4g} s ({need * prf:.4g} pulses at {prf:g} Hz), and even {limit_m:g} m needs {need_lim:.4g} s; "
                f"use a longer CPI, a spinning or differently pointed attitude, or a target in a lower orbit.")
    return f"{head} The target does not rotate relative to the line of sight at all, so no CPI length gives an aperture."


def _assemble(*, frame, attitude_desc, t_s, los, rot, v_rel, t_ref_u, ref_los, ref_rot, stencil_u, freqs, prf, fc,
              wavelength, bandwidth, offsets, warn_migration, max_cr_res, times=None, jd=None, fr=None, ref_time=None,
              az=None, el=None, subpulse=None):
    n = t_s.size
    l_hat = _unit(los)
    u = np.einsum("nji,nj->ni", rot, l_hat)  # LOS in body coordinates
    # In body axes the LOS moves as du/dt = −Ω_rel × u, hence Ω_eff = du/dt × u.
    w_body = _sample_rates(u, t_s)
    w_frame = np.einsum("nij,nj->ni", rot, w_body)
    w_ref_body = _sample_rates(np.stack(stencil_u), np.array([-t_ref_u, 0.0, t_ref_u]))[1]
    w_ref = ref_rot @ w_ref_body
    dtheta = _arc_length(u)
    duration = float(t_s[-1] - t_s[0])
    range_res = C_M_S / (2.0 * bandwidth)
    omega = float(np.linalg.norm(w_ref))
    cr_res = wavelength / (2.0 * dtheta) if dtheta > 0 else math.inf
    if max_cr_res is not None and not cr_res <= max_cr_res:
        raise NoRotationError(_no_rotation_message(dtheta, max(omega, dtheta / duration if duration > 0 else 0.0), duration,
                                                   wavelength, range_res, prf, max_cr_res, "cross-range resolution"))
    l_ref = ref_los / np.linalg.norm(ref_los)
    w_hat = w_ref / omega if omega > 0 else np.array([0.0, 0.0, 1.0])
    c_ref = np.cross(l_ref, w_hat)
    c_ref /= np.linalg.norm(c_ref)
    m = freqs.size
    dop = np.fft.fftshift(np.fft.fftfreq(n, 1.0 / prf))
    w_mean = dtheta / duration if duration > 0 else omega
    geom = CPIGeometry(
        frame=frame, attitude=attitude_desc, slow_time_s=t_s, times_utc=times, jd=jd, fr=fr, reference_time_utc=ref_time,
        los_m=np.ascontiguousarray(los), rotations=np.ascontiguousarray(rot), ref_range_m=np.linalg.norm(los, axis=1),
        range_rate_m_s=np.einsum("ni,ni->n", l_hat, v_rel), azimuth_deg=az, elevation_deg=el,
        freqs_hz=freqs, prf_hz=prf, center_freq_hz=fc, wavelength_m=wavelength, bandwidth_hz=bandwidth,
        omega_eff_rad_s=w_frame, omega_eff_ref_rad_s=w_ref, rotation_angle_rad=dtheta,
        range_unit=l_ref, cross_range_unit=c_ref, range_unit_body=ref_rot.T @ l_ref, cross_range_unit_body=ref_rot.T @ c_ref,
        range_resolution_m=range_res, cross_range_resolution_m=cr_res,
        range_axis_m=(np.arange(m) - m // 2) * range_res,
        doppler_axis_hz=-dop, cross_range_axis_m=wavelength * dop / (2.0 * w_mean) if w_mean > 0 else np.full(n, np.nan),
        subpulse_interval_s=None if subpulse is None else subpulse[0],
        subpulse_los_m=None if subpulse is None else subpulse[1],
        subpulse_rotations=None if subpulse is None else subpulse[2],
        _u_body=u, _omega_body=w_body)
    if offsets is not None:
        rng, cross = geom.project(offsets)
        mig = geom.predict_migration(offsets, warn=warn_migration, _stacklevel=4)
        geom = dataclasses.replace(geom, scatterer_range_m=rng, scatterer_cross_range_m=cross, migration=mig)
    return geom


# ---------------------------------------------------------------------------------------------
# orbital CPI
# ---------------------------------------------------------------------------------------------
class _Scene:
    """Target and site states relative to a reference UTC time, in TEME, metres."""

    def __init__(self, satellite, site, jd0, fr0, eop, attitude):
        self.sat, self.site, self.jd0, self.fr0, self.eop, self.att = satellite, site, jd0, fr0, eop, attitude

    def states(self, t_s, *, check_epoch=False):
        t = np.asarray(t_s, dtype=np.float64)
        jd = np.full(t.shape, self.jd0)
        fr = self.fr0 + t / 86400.0
        st = self.sat.propagate_jd(jd, fr, check_epoch=check_epoch)
        r_sat, v_sat = st.position_km * 1e3, st.velocity_km_s * 1e3
        r_site, v_site = self.site.states_teme_m(jd, fr, eop=self.eop)
        return st, r_sat, v_sat, r_site, v_site

    def ns(self, t_s):
        base = datetimes_from_jd(self.jd0, self.fr0).astype(np.int64)
        return base + np.rint(np.asarray(t_s) * _NS_PER_S).astype(np.int64)

    def body_los(self, t_s, t_ref_s):
        """Unit LOS in body axes at times t_s, attitude referenced to t_ref_s."""
        t = np.append(np.asarray(t_s, dtype=np.float64), t_ref_s)
        _, r, v, rs, _ = self.states(t)
        rot = self.att.rotations_at(self.ns(t), t - t_ref_s, r, v, t.size - 1)
        return np.einsum("nji,nj->ni", rot[:-1], _unit(r - rs)[:-1])


def _pulse_count(n_pulses):
    if isinstance(n_pulses, bool) or not isinstance(n_pulses, (int, np.integer)):
        raise ClisarTypeError(f"n_pulses: expected an int >= 2, got {type(n_pulses).__name__} {n_pulses!r}")
    if n_pulses < 2:
        raise ClisarValueError(f"n_pulses: expected at least 2 pulses, got {n_pulses}")
    return int(n_pulses)


def _pass_around(sat, site, t_ns, eop, mask):
    """The pass containing UTC time t_ns (int ns), searched ±1 orbit (≤ 1 day), or None."""
    half = np.timedelta64(int(min(sat.period_s, 86400.0) * _NS_PER_S), "ns")
    t = np.datetime64(int(t_ns), "ns")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EpochWarning)
        passes = find_passes(sat, site, t - half, t + half, eop=eop, min_elevation_deg=mask)
    for p in passes:
        lo = p.rise if p.rise is not None else t - half
        hi = p.set if p.set is not None else t + half
        if lo <= t <= hi:
            return p
    return None


def _next_pass_text(sat, site, after, eop, mask):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EpochWarning)
        p = next_pass(sat, site, after, within_days=7.0, min_elevation_deg=mask, eop=eop)
    if p is None:
        return None, (f"no pass above {mask:g} deg within 7 days after {iso_utc(after)} or within "
                      f"{sat.max_epoch_days:g} days of the TLE epoch (max_epoch_days; interval.max_epoch_days in a scene)")
    return p, f"next pass: {p.describe()}"


def cpi_poses(satellite: Satellite, site: Site, freqs_hz: npt.ArrayLike, *, prf_hz: float, n_pulses: int | None = None,
              cross_range_resolution_m: float | None = None, start_utc: UtcTime | None = None,
              center_utc: UtcTime | None = None, search_from_utc: UtcTime | None = None, search_days: float = 7.0,
              attitude: str | Attitude | Callable = "lvlh", offsets_m: np.ndarray | None = None,
              subpulse_interval_s: float | None = None, eop: EarthOrientation | None = None,
              max_cross_range_resolution_m: float | None = 100.0, warn_migration: bool = True) -> CPIGeometry:
    """Per-pulse poses of a satellite seen from a site over one CPI, with its imaging geometry.

    Timing — exactly one of:
      ``start_utc``: the first pulse; ``center_utc``: the CPI midpoint; ``search_from_utc``: the
      CPI is centred on the culmination of the first pass found within ``search_days`` after it.
    Length — exactly one of:
      ``n_pulses`` at ``prf_hz``; or ``cross_range_resolution_m``: the CPI is made just long
      enough that λc/(2Δθ) reaches it (around the centre, or from the start).

    attitude: "lvlh" (default), "inertial", a :class:`Attitude`, or a callable (see
    :meth:`Attitude.from_function`). offsets_m (K, 3): body scatterer offsets for the truth map
    and the migration prediction (warns beyond one cell unless ``warn_migration`` is False).
    subpulse_interval_s: if given, also evaluate the pose at every stepped-frequency sub-pulse
    time ``t_n + m·T`` (intra-burst motion; off by default, bursts are instantaneous): see
    ``CPIGeometry.subpulse_los_m`` and :meth:`CPIGeometry.subpulse_ranges_m`, which gives row m
    of the echo through ``phase_sum`` compensated on the burst's reference range. At LEO the
    reference point moves up to ~0.7 m per 100 µs sub-pulse step. eop:
    :class:`clisar.EarthOrientation` (default zeros).

    Raises :class:`NotVisibleError` (with the next pass) when any pulse has the target below the
    site's mask or behind the Earth, :class:`NoRotationError` when the cross-range resolution
    would exceed ``max_cross_range_resolution_m`` (None disables the check), and
    :class:`PropagationError` / :class:`EpochWarning` as :meth:`Satellite.propagate_jd` does.
    """
    if not isinstance(satellite, Satellite):
        raise ClisarTypeError(f"satellite: expected a clisar.Satellite, got {type(satellite).__name__}")
    if not isinstance(site, Site):
        raise ClisarTypeError(f"site: expected a clisar.Site, got {type(site).__name__}")
    freqs, prf, fc, wavelength, bandwidth = _radar(freqs_hz, prf_hz)
    att = _attitude(attitude)
    eop = as_earth_orientation(eop)
    offsets = None if offsets_m is None else _offsets(offsets_m)
    if max_cross_range_resolution_m is not None:
        max_cross_range_resolution_m = _checks.finite("max_cross_range_resolution_m", max_cross_range_resolution_m)
    modes = [k for k, v in (("start_utc", start_utc), ("center_utc", center_utc), ("search_from_utc", search_from_utc)) if v is not None]
    if len(modes) != 1:
        raise ClisarValueError(f"start_utc, center_utc, search_from_utc: expected exactly one, got {modes or 'none'}")
    if (n_pulses is None) == (cross_range_resolution_m is None):
        raise ClisarValueError("n_pulses, cross_range_resolution_m: expected exactly one (a pulse count, or a cross-range "
                               f"resolution to choose the CPI length), got {'both' if n_pulses is not None else 'neither'}")
    n = None if n_pulses is None else _pulse_count(n_pulses)
    mask = site.min_elevation_deg
    mode = modes[0]
    the_pass = None
    if mode == "search_from_utc":
        (jd_s,), (fr_s,) = julian_dates([search_from_utc], "search_from_utc")
        days = _checks.finite("search_days", search_days)
        if not days > 0:
            raise ClisarValueError(f"search_days: expected a positive number of days, got {days!r}")
        t0 = datetimes_from_jd(jd_s, fr_s)[()]
        # never past the TLE's max_epoch_days, where propagation is refused: a margin of the
        # report's sky track (±20 min about the pass) and a CPI, so that what a found pass needs
        # lies inside too, and the day fractions' rounding never lands past the limit
        margin_days = 21.0 / 1440.0
        limit = min(days, satellite.max_epoch_days - margin_days - float(satellite.days_from_epoch(jd_s, fr_s)))
        t1 = datetimes_from_jd(jd_s, fr_s + max(limit, 0.0))[()]
        passes, lo = [], 0.0
        while not passes and lo < limit:  # a day at a time: stop at the first pass, propagate no further
            hi = min(limit, lo + 1.0)
            c0, c1 = datetimes_from_jd(jd_s, fr_s + lo)[()], datetimes_from_jd(jd_s, fr_s + hi)[()]
            # the highest point must lie inside the chunk: a pass setting at its start, or still
            # rising at its end, is found (whole) in the neighbouring chunk
            with warnings.catch_warnings():  # the CPI's own times are checked against the epoch below
                warnings.simplefilter("ignore", EpochWarning)
                found = find_passes(satellite, site, c0, c1, eop=eop)
            passes = [p for p in found if c0 < p.culmination < c1]
            lo = hi
        if not passes and limit < days:
            raise NotVisibleError(f"search_from_utc: {satellite.name} never rises above the {mask:g} deg mask of the site "
                                  f"between {iso_utc(t0)} and {iso_utc(t1)}, where the search stops: "
                                  f"{satellite.max_epoch_days:g} days from the TLE epoch {iso_utc(satellite.epoch_utc)} "
                                  f"(max_epoch_days; interval.max_epoch_days in a scene); use a TLE from closer to that "
                                  f"time, an earlier start, or raise max_epoch_days", None)
        if not passes:
            nxt, text = _next_pass_text(satellite, site, t1, eop, mask)
            raise NotVisibleError(f"search_from_utc: {satellite.name} never rises above the {mask:g} deg mask of the site "
                                  f"between {iso_utc(t0)} and {iso_utc(t1)}; {text}", nxt)
        the_pass = passes[0]
        ref = the_pass.culmination
        centred = True
    else:
        ref = datetimes_from_jd(*julian_dates([start_utc if mode == "start_utc" else center_utc], mode))[0]
        centred = mode == "center_utc"
    (jd0,), (fr0,) = julian_dates([ref], mode)
    scene = _Scene(satellite, site, jd0, fr0, eop, att)
    with warnings.catch_warnings():  # refuse early if too far; the CPI's end times warn below
        warnings.simplefilter("ignore", EpochWarning)
        satellite.check_epoch(np.array([jd0]), np.array([fr0]))

    if n is None:
        req = _checks.finite("cross_range_resolution_m", cross_range_resolution_m)
        if not req > 0:
            raise ClisarValueError(f"cross_range_resolution_m: expected a positive resolution in metres, got {req!r}")
        duration = _duration_for_resolution(scene, satellite, site, ref, centred, req, wavelength, bandwidth, prf, eop, mask,
                                            the_pass, max_cross_range_resolution_m)
        n = max(2, int(math.ceil(duration * prf)) + 1)
    k = np.arange(n, dtype=np.float64)
    t_s = (k - 0.5 * (n - 1)) / prf if centred else k / prf
    t_mid = 0.5 * (t_s[0] + t_s[-1])
    t_all = np.concatenate([t_s, [t_mid - _STENCIL_S, t_mid, t_mid + _STENCIL_S]])
    satellite.check_epoch(np.full(2, jd0), fr0 + t_s[[0, -1]] / 86400.0)
    st, r_sat, v_sat, r_site, v_site = scene.states(t_all)
    az, el, _, _, vis = site.look_angles(st, eop)
    if not vis[:n].all():
        bad = np.flatnonzero(~vis[:n])
        t_bad = scene.ns(t_s[bad[[0, -1]]])
        first = np.datetime64(int(scene.ns(t_s[:1])[0]), "ns")
        nxt, text = _next_pass_text(satellite, site, first, eop, mask)
        raise NotVisibleError(
            f"{mode}: {satellite.name} is below the site's {mask:g} deg elevation mask or behind the Earth for "
            f"{bad.size} of {n} pulses ({iso_utc(np.datetime64(int(t_bad[0]), 'ns'))} to {iso_utc(np.datetime64(int(t_bad[1]), 'ns'))}; "
            f"elevation {el[:n].min():.2f} to {el[:n].max():.2f} deg over the CPI); {text}", nxt)
    rot_all = att.rotations_at(scene.ns(t_all), t_all - t_mid, r_sat, v_sat, n + 1)
    rot_all = _check_rotations("attitude", rot_all, t_all.size)
    los_all = r_sat - r_site
    u_all = np.einsum("nji,nj->ni", rot_all, _unit(los_all))
    subpulse = None
    if subpulse_interval_s is not None:
        subpulse = _subpulses(scene, att, t_s, t_mid, freqs.size, subpulse_interval_s)
    times_ns = scene.ns(t_s)
    jd_p = np.full(n, jd0)
    fr_p = fr0 + t_s / 86400.0
    return _assemble(
        frame="TEME", attitude_desc=att.describe(), t_s=t_s - t_mid, los=los_all[:n], rot=rot_all[:n],
        v_rel=(v_sat - v_site)[:n], t_ref_u=_STENCIL_S, ref_los=los_all[n + 1], ref_rot=rot_all[n + 1],
        stencil_u=(u_all[n], u_all[n + 1], u_all[n + 2]), freqs=freqs, prf=prf, fc=fc, wavelength=wavelength,
        bandwidth=bandwidth, offsets=offsets, warn_migration=warn_migration, max_cr_res=max_cross_range_resolution_m,
        times=times_ns.astype("datetime64[ns]"), jd=jd_p, fr=fr_p,
        ref_time=np.datetime64(int(scene.ns(np.array([t_mid]))[0]), "ns"), az=az[:n], el=el[:n], subpulse=subpulse)


def _subpulses(scene, att, t_s, t_mid, m, interval):
    dt = _checks.finite("subpulse_interval_s", interval)
    if not dt > 0:
        raise ClisarValueError(f"subpulse_interval_s: expected a positive sub-pulse spacing in seconds, got {dt!r}")
    t = (t_s[:, None] + dt * np.arange(m)[None, :]).ravel()
    t_all = np.append(t, t_mid)
    _, r, v, rs, _ = scene.states(t_all)
    rot = att.rotations_at(scene.ns(t_all), t_all - t_mid, r, v, t_all.size - 1)
    n = t_s.size
    return dt, (r - rs)[:-1].reshape(n, m, 3), rot[:-1].reshape(n, m, 3, 3)


def _duration_for_resolution(scene, sat, site, ref, centred, req, wavelength, bandwidth, prf, eop, mask, the_pass, limit):
    """Shortest CPI (s) whose rotation angle gives cross-range resolution ``req``."""
    from scipy.optimize import brentq

    target = wavelength / (2.0 * req)
    ref_ns = int(np.datetime64(ref, "ns").astype(np.int64))
    p = the_pass if the_pass is not None else _pass_around(sat, site, ref_ns, eop, mask)
    if p is None:
        nxt, text = _next_pass_text(sat, site, np.datetime64(ref_ns, "ns"), eop, mask)
        raise NotVisibleError(f"{'center_utc' if centred else 'start_utc'}: {sat.name} is below the site's {mask:g} deg mask at "
                              f"{iso_utc(np.datetime64(ref_ns, 'ns'))}; {text}", nxt)
    day = 86400.0 * _NS_PER_S
    after = (int(p.set.astype(np.int64)) - ref_ns) / _NS_PER_S if p.set is not None else day / _NS_PER_S
    before = (ref_ns - int(p.rise.astype(np.int64))) / _NS_PER_S if p.rise is not None else day / _NS_PER_S
    t_max = 2.0 * min(after, before) if centred else after
    t_max *= 1.0 - 1e-9  # stay strictly inside the pass

    def angle(duration):
        s = np.linspace(-0.5 * duration, 0.5 * duration, 257) if centred else np.linspace(0.0, duration, 257)
        return _arc_length(scene.body_los(s, 0.5 * (s[0] + s[-1])))

    best = angle(t_max)
    if best < target:
        best_res = wavelength / (2.0 * best) if best > 0 else math.inf
        msg = (f"cross_range_resolution_m: {req:g} m needs Δθ = {target:.4g} rad, but the whole visible part of the pass "
               f"{'centred on' if centred else 'from'} {iso_utc(np.datetime64(ref_ns, 'ns'))} ({t_max:.1f} s) gives only "
               f"{best:.4g} rad, i.e. {best_res:.4g} m at best")
        if limit is not None and best_res > limit:
            raise NoRotationError(msg + "; " + _no_rotation_message(best, best / t_max if t_max > 0 else 0.0, t_max, wavelength,
                                                                    C_M_S / (2.0 * bandwidth), prf, limit, "cross-range resolution"))
        raise ClisarValueError(msg + "; ask for a coarser resolution or a higher frequency")
    return brentq(lambda d: angle(d) - target, 0.0, t_max, xtol=1e-6, rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# turntable
# ---------------------------------------------------------------------------------------------
def turntable_ranges_m(offsets_m: np.ndarray, slow_time_s: npt.ArrayLike, *, range_m: float,
                       rotation_rate_rad_s: float) -> np.ndarray:
    """Closed-form turntable ranges ``R[n, k] = R0 + x_k·sin(Ω t_n) + y_k·cos(Ω t_n)`` (N, K).

    The far-field (plane-wave) model: y is range and x cross-range at t = 0; z does not enter.
    Feed the result to :func:`clisar.phase_sum`. Memory: N·K·8 bytes.
    """
    o = _offsets(offsets_m)
    t = np.asarray(slow_time_s, dtype=np.float64)
    if t.ndim != 1 or not np.all(np.isfinite(t)):
        raise ClisarValueError(f"slow_time_s: expected a finite 1-D array of seconds, got shape {t.shape}")
    r0 = _checks.finite("range_m", range_m)
    w = _checks.finite("rotation_rate_rad_s", rotation_rate_rad_s)
    a = w * t
    return r0 + np.sin(a)[:, None] * o[None, :, 0] + np.cos(a)[:, None] * o[None, :, 1]


def turntable_poses(freqs_hz: npt.ArrayLike, *, prf_hz: float, n_pulses: int, rotation_rate_rad_s: float,
                    range_m: float = 1.0e6, offsets_m: np.ndarray | None = None,
                    max_cross_range_resolution_m: float | None = 100.0,
                    warn_migration: bool = True) -> CPIGeometry:
    """Poses of a target rotating on a turntable, for algorithm studies and physics tests.

    Frame "turntable": radar at the origin, target reference point at ``(0, range_m, 0)``, body
    rotating about z at ``rotation_rate_rad_s`` (right-handed); pulses at
    ``t_n = (n − (N−1)/2)/PRF``, so the CPI is centred on t = 0 where body axes equal frame axes.
    ``rotations[n] = Rz(Ω t_n)``, hence ``|los + R o| → R0 + x sin Ωt + y cos Ωt`` in the far field
    (:func:`turntable_ranges_m`), the exact ranges exceeding it by ≈ (x'² + z²)/(2R) with
    x' = x cos Ωt − y sin Ωt. Same outputs as :func:`cpi_poses`.
    """
    freqs, prf, fc, wavelength, bandwidth = _radar(freqs_hz, prf_hz)
    n = _pulse_count(n_pulses)
    w = _checks.finite("rotation_rate_rad_s", rotation_rate_rad_s)
    r0 = _checks.finite("range_m", range_m)
    if not r0 > 0:
        raise ClisarValueError(f"range_m: expected a positive range in metres, got {r0!r}")
    offsets = None if offsets_m is None else _offsets(offsets_m)
    if max_cross_range_resolution_m is not None:
        max_cross_range_resolution_m = _checks.finite("max_cross_range_resolution_m", max_cross_range_resolution_m)
    t_s = (np.arange(n, dtype=np.float64) - 0.5 * (n - 1)) / prf
    axis = np.array([0.0, 0.0, 1.0])
    rot = _axis_rotations(axis, w * t_s)
    los = np.tile([0.0, r0, 0.0], (n, 1))
    l_hat = np.array([0.0, 1.0, 0.0])
    stencil = _axis_rotations(axis, w * np.array([-_STENCIL_S, 0.0, _STENCIL_S]))
    su = np.einsum("nji,j->ni", stencil, l_hat)
    return _assemble(
        frame="turntable", attitude_desc=f"turntable {w:g} rad/s about z", t_s=t_s, los=los, rot=rot,
        v_rel=np.zeros((n, 3)), t_ref_u=_STENCIL_S, ref_los=np.array([0.0, r0, 0.0]), ref_rot=np.eye(3),
        stencil_u=(su[0], su[1], su[2]), freqs=freqs, prf=prf, fc=fc, wavelength=wavelength, bandwidth=bandwidth,
        offsets=offsets, warn_migration=warn_migration, max_cr_res=max_cross_range_resolution_m)
