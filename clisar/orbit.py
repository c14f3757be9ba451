"""Where a satellite is and how a ground radar sees it: TLEs, SGP4, frames, look angles, passes.

Pipeline: TLE → :class:`Satellite` (python-sgp4, WGS72 constants as the TLE theory requires) →
TEME position and velocity at split Julian dates ``(jd, fr)`` → ITRS by GMST 1982 and optional
polar motion → topocentric azimuth, elevation, range and range rate at a WGS84 :class:`Site`.

Times are UTC. They enter as numpy ``datetime64`` (taken as UTC), timezone-aware ``datetime``
objects, or ISO 8601 strings (UTC unless they carry an offset), and are held internally as
split Julian dates: ``jd`` a whole-plus-half day number and ``fr`` the fraction, so the time
resolution is ~10 ps rather than the ~20 µs of a single float JD. Leap seconds are not
represented (POSIX time, as in numpy and in the TLE epochs themselves).

Error budget of the frame chain, beyond the SGP4 model itself (~1 km at epoch, growing by
1–3 km per day, hence the epoch-distance checks):

* GMST 1982 is the angle SGP4's TEME is defined against; using apparent sidereal time instead
  would misplace a LEO target by ~0.5 km.
* UT1−UTC (``EarthOrientation.ut1_utc_s``, default 0) is at most 0.9 s: ignoring it rotates the
  Earth by up to 0.9 s × 7.29e-5 rad/s, i.e. ≤ 0.45 km at LEO and ~3 km at GEO. For sub-metre
  geometry pass the IERS value (Bulletin A) for the date.
* Polar motion (``xp_arcsec``, ``yp_arcsec``, default 0) is below 0.6″: ≤ ~20 m at the
  surface. The TIO locator s′ (< 0.1 mas) and the change of length of day (< 1e-5 m/s in
  velocity) are neglected.
* Positions are geometric (instantaneous, no light-time correction: ~10 m at LEO), the same for
  the target and the site, which is what relative imaging geometry needs.

Relative geometry (range differences across a target, rotation of the line of sight) is far more
accurate than absolute position: every step is smooth in time and computed in float64.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import functools
import json
import math
import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from sgp4.api import SGP4_ERRORS, Satrec

from .errors import ClisarTypeError, ClisarValueError

if TYPE_CHECKING:
    from collections.abc import Sequence

    import numpy.typing as npt

    # one UTC time: numpy datetime64 (taken as UTC), a timezone-aware datetime or an ISO 8601 string
    _UtcTime = np.datetime64 | _dt.datetime | str
    # UTC times: one, a sequence (nested: an array of the sequence's shape) or a datetime64 array
    _UtcTimes = _UtcTime | Sequence | np.ndarray

__all__ = [
    "WGS84_A_M",
    "WGS84_INV_F",
    "OMEGA_EARTH_RAD_S",
    "TLEError",
    "PropagationError",
    "NotVisibleError",
    "EpochWarning",
    "EarthOrientation",
    "TemeStates",
    "Satellite",
    "load_tles",
    "Site",
    "Observation",
    "Pass",
    "julian_dates",
    "datetimes_from_jd",
    "gmst82_rad",
    "teme_to_itrs",
    "itrs_to_teme",
    "earth_occludes",
    "find_passes",
    "next_pass",
    "default_satellite",
    "default_site",
    "add_cli",
]

WGS84_A_M = 6378137.0
WGS84_INV_F = 298.257223563
_F = 1.0 / WGS84_INV_F
_E2 = _F * (2.0 - _F)
_B_M = WGS84_A_M * (1.0 - _F)
#: Earth rotation rate used for TEME/PEF velocities (Vallado et al. 2006), rad/s.
OMEGA_EARTH_RAD_S = 7.292115146706979e-5
_NS_PER_DAY = 86_400_000_000_000
_JD_UNIX_EPOCH = 2440587.5
_ARCSEC = math.pi / (180.0 * 3600.0)


class TLEError(ClisarValueError):
    """A two-line element set is malformed or describes an orbit SGP4 rejects."""


class PropagationError(ClisarValueError):
    """SGP4 reported an error (including code 6, decayed, whose positions are still finite)."""


class NotVisibleError(ClisarValueError):
    """The target is not above the site's mask when it is needed; ``next_pass`` holds the next
    :class:`Pass` found (or None)."""

    def __init__(self, message: str, next_pass: "Pass | None" = None):
        super().__init__(message)
        self.next_pass = next_pass


class EpochWarning(UserWarning):
    """Propagation far from the TLE epoch, where SGP4 errors reach kilometres."""


# ---------------------------------------------------------------------------------------------
# time
# ---------------------------------------------------------------------------------------------
def _to_ns(value, name: str) -> np.ndarray:
    """UTC times → int64 nanoseconds since 1970 (array of the input's shape)."""
    if isinstance(value, np.ndarray) and np.issubdtype(value.dtype, np.datetime64):
        arr = value
    elif isinstance(value, np.datetime64):
        arr = np.asarray(value)
    elif isinstance(value, (_dt.datetime, str)):
        arr = np.asarray(_one_datetime64(value, name, None))
    elif isinstance(value, (list, tuple, np.ndarray)):
        items = np.asarray(value, dtype=object)
        if items.size == 0:
            raise ClisarValueError(f"{name}: expected at least one time, got an empty sequence")
        flat = [_one_datetime64(v, name, i) for i, v in enumerate(items.ravel())]
        arr = np.array(flat, dtype="datetime64[ns]").reshape(items.shape)
    elif isinstance(value, _dt.date):
        raise ClisarTypeError(f"{name}: got a date ({value!r}) without a time of day; expected a timezone-aware datetime, numpy datetime64 or ISO 8601 string")
    else:
        raise ClisarTypeError(f"{name}: expected UTC times as numpy datetime64, timezone-aware datetime or ISO 8601 string (or sequences of them), got {type(value).__name__} {value!r:.80}")
    if arr.size == 0:
        raise ClisarValueError(f"{name}: expected at least one time, got an empty array")
    if np.isnat(arr).any():
        bad = np.unravel_index(int(np.flatnonzero(np.isnat(arr).ravel())[0]), arr.shape)
        raise ClisarValueError(f"{name}: got NaT (not a time) at index {tuple(int(i) for i in bad)}; expected valid UTC times")
    day = arr.astype("datetime64[D]")
    if (day < np.datetime64("1900-01-01")).any() or (day > np.datetime64("2200-01-01")).any():
        bad = arr.ravel()[np.flatnonzero(((day < np.datetime64("1900-01-01")) | (day > np.datetime64("2200-01-01"))).ravel())[0]]
        raise ClisarValueError(f"{name}: got {bad}, expected a UTC time between 1900 and 2200")
    return arr.astype("datetime64[ns]").astype(np.int64)


def _one_datetime64(v, name: str, index):
    where = "" if index is None else f" at index {index}"
    if isinstance(v, np.datetime64):
        return v.astype("datetime64[ns]")
    if isinstance(v, _dt.datetime):
        off = v.utcoffset()
        if off is None:
            raise ClisarValueError(
                f"{name}: got a naive datetime {v.isoformat()}{where}; expected a timezone-aware datetime "
                f"(e.g. datetime(..., tzinfo=timezone.utc)) or a numpy datetime64, which is taken as UTC")
        utc = (v - off).replace(tzinfo=None)
        return np.datetime64(utc, "us").astype("datetime64[ns]")
    if isinstance(v, str):
        s = v.strip()
        try:
            parsed = _dt.datetime.fromisoformat(s[:-1] + "+00:00" if s.endswith(("Z", "z")) else s)
        except ValueError:
            raise ClisarValueError(f"{name}: cannot parse {v!r}{where} as an ISO 8601 time; expected e.g. '2025-01-28T11:40:00Z'") from None
        if parsed.utcoffset() is None or (s.endswith(("Z", "z")) and parsed.utcoffset() == _dt.timedelta(0)):
            # UTC text ('Z' or no offset, as in numpy): let numpy keep nanoseconds
            try:
                return np.datetime64(s.rstrip("Zz"), "ns")
            except ValueError:
                return np.datetime64(parsed.replace(tzinfo=None), "us").astype("datetime64[ns]")
        return np.datetime64((parsed - parsed.utcoffset()).replace(tzinfo=None), "us").astype("datetime64[ns]")
    raise ClisarTypeError(f"{name}: expected a datetime64, timezone-aware datetime or ISO 8601 string{where}, got {type(v).__name__} {v!r:.80}")


def julian_dates(times_utc: _UtcTimes, name: str = "times_utc") -> tuple[np.ndarray, np.ndarray]:
    """Split UTC Julian dates ``(jd, fr)`` of UTC times (arrays of the input's shape).

    ``jd`` is the Julian day number at the preceding 0h UTC (ends in .5) and ``fr`` the fraction
    of the day in [0, 1), exact to the nanosecond of the input.
    """
    ns = _to_ns(times_utc, name)
    days = np.floor_divide(ns, _NS_PER_DAY)
    rem = ns - days * _NS_PER_DAY
    return _JD_UNIX_EPOCH + days.astype(np.float64), rem.astype(np.float64) / _NS_PER_DAY


def datetimes_from_jd(jd: npt.ArrayLike, fr: npt.ArrayLike) -> np.ndarray:
    """``datetime64[ns]`` UTC times from split Julian dates (rounded to the nanosecond)."""
    jd = np.asarray(jd, dtype=np.float64)
    fr = np.asarray(fr, dtype=np.float64)
    d = jd - _JD_UNIX_EPOCH
    whole = np.floor(d)
    f = (d - whole) + fr
    k = np.floor(f)
    ns = (whole + k).astype(np.int64) * _NS_PER_DAY + np.rint((f - k) * _NS_PER_DAY).astype(np.int64)
    return ns.astype("datetime64[ns]")


def _iso(t) -> str | None:
    if t is None:
        return None
    return np.datetime_as_string(np.datetime64(t, "ms"), unit="ms") + "Z"


# ---------------------------------------------------------------------------------------------
# Earth orientation and frames
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class EarthOrientation:
    """Earth orientation parameters: scalars, or arrays with one value per time.

    ut1_utc_s : UT1 − UTC in seconds (|value| ≤ 0.9 by the leap-second rule).
    xp_arcsec, yp_arcsec : pole coordinates in arcseconds (IERS Bulletin A), |value| < 1.
    """

    ut1_utc_s: float | np.ndarray = 0.0
    xp_arcsec: float | np.ndarray = 0.0
    yp_arcsec: float | np.ndarray = 0.0

    def __post_init__(self):
        for name, limit, hint in (("ut1_utc_s", 1.0, " (UT1−UTC, not TAI−UTC or TT−UT1)"),
                                  ("xp_arcsec", 2.0, " (arcseconds, not radians or milliarcseconds)"),
                                  ("yp_arcsec", 2.0, " (arcseconds, not radians or milliarcseconds)")):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float, np.floating, np.integer, np.ndarray, list, tuple))):
                raise ClisarTypeError(f"EarthOrientation.{name}: expected a number or an array of numbers, got {type(v).__name__}")
            a = np.asarray(v, dtype=np.float64)
            if not np.all(np.isfinite(a)):
                raise ClisarValueError(f"EarthOrientation.{name}: expected finite values, got {v!r}")
            if np.any(np.abs(a) > limit):
                raise ClisarValueError(f"EarthOrientation.{name}: expected |value| <= {limit}{hint}, got {float(a.ravel()[np.argmax(np.abs(a.ravel()))])!r}")
            object.__setattr__(self, name, a if a.ndim else float(a))

    def _arrays(self, n: int):
        out = []
        for name in ("ut1_utc_s", "xp_arcsec", "yp_arcsec"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.ndim and a.shape != (n,):
                raise ClisarValueError(f"EarthOrientation.{name}: expected a scalar or shape ({n},) (one value per time), got shape {a.shape}")
            out.append(a)
        return out


_NO_EOP = EarthOrientation()


def _eop(eop) -> EarthOrientation:
    if eop is None:
        return _NO_EOP
    if not isinstance(eop, EarthOrientation):
        raise ClisarTypeError(f"eop: expected a clisar.EarthOrientation or None, got {type(eop).__name__}")
    return eop


def gmst82_rad(jd_ut1: npt.ArrayLike, fr_ut1: npt.ArrayLike) -> np.ndarray:
    """Greenwich mean sidereal time, IAU 1982 (the angle SGP4's TEME is tied to), radians in [0, 2π).

    The 876600 h·T term equals 86400 s per day, so only the fraction of the day is kept: the
    angle stays exact to ~1e-11 rad for any date.
    """
    jd_ut1 = np.asarray(jd_ut1, dtype=np.float64)
    fr_ut1 = np.asarray(fr_ut1, dtype=np.float64)
    d0 = jd_ut1 - 2451545.0
    t = (d0 + fr_ut1) / 36525.0
    frac = np.mod(np.mod(d0, 1.0) + fr_ut1, 1.0)
    seconds = 67310.54841 + 86400.0 * frac + (8640184.812866 + (0.093104 - 6.2e-6 * t) * t) * t
    return np.mod(seconds, 86400.0) * (2.0 * math.pi / 86400.0)


def _earth_rotation(jd, fr, eop: EarthOrientation):
    """(R3(GMST), PM or None), each (N, 3, 3): r_pef = R3 @ r_teme, r_itrs = PM @ r_pef."""
    n = jd.size
    dut1, xp, yp = eop._arrays(n)
    theta = gmst82_rad(jd, fr + dut1 / 86400.0)
    c, s = np.cos(theta), np.sin(theta)
    r3 = np.zeros((n, 3, 3))
    r3[:, 0, 0], r3[:, 0, 1] = c, s
    r3[:, 1, 0], r3[:, 1, 1] = -s, c
    r3[:, 2, 2] = 1.0
    if not (np.any(xp) or np.any(yp)):
        return r3, None
    # ITRS = R1(-yp)·R2(-xp)·PEF: the transpose of the IERS W = R3(-s')·R2(xp)·R1(yp) with s'
    # neglected (passive rotations).
    cx, sx = np.broadcast_to(np.cos(xp * _ARCSEC), (n,)), np.broadcast_to(np.sin(xp * _ARCSEC), (n,))
    cy, sy = np.broadcast_to(np.cos(yp * _ARCSEC), (n,)), np.broadcast_to(np.sin(yp * _ARCSEC), (n,))
    pm = np.zeros((n, 3, 3))
    pm[:, 0, 0], pm[:, 0, 2] = cx, sx
    pm[:, 1, 0], pm[:, 1, 1], pm[:, 1, 2] = sy * sx, cy, -sy * cx
    pm[:, 2, 0], pm[:, 2, 1], pm[:, 2, 2] = -cy * sx, sy, cy * cx
    return r3, pm


def _apply(m, v):
    return v if m is None else np.einsum("nij,nj->ni", m, v)


def _apply_t(m, v):
    return v if m is None else np.einsum("nji,nj->ni", m, v)


def _vec3(name: str, value, n: int) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (3,):
        a = np.broadcast_to(a, (n, 3))
    if a.shape != (n, 3):
        raise ClisarValueError(f"{name}: expected shape (3,) or ({n}, 3), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ClisarValueError(f"{name}: expected finite values")
    return a


def _split(jd, fr, name="jd, fr"):
    jd = np.atleast_1d(np.asarray(jd, dtype=np.float64))
    fr = np.atleast_1d(np.asarray(fr, dtype=np.float64))
    jd, fr = np.broadcast_arrays(jd, fr)
    if jd.ndim != 1:
        raise ClisarValueError(f"{name}: expected 1-D arrays of split Julian dates, got shape {jd.shape}")
    if not (np.all(np.isfinite(jd)) and np.all(np.isfinite(fr))):
        bad = int(np.flatnonzero(~(np.isfinite(jd) & np.isfinite(fr)))[0])
        raise ClisarValueError(f"{name}: expected finite split Julian dates, got jd={float(jd[bad])!r}, fr={float(fr[bad])!r} at index {bad}")
    return np.ascontiguousarray(jd), np.ascontiguousarray(fr)


def teme_to_itrs(jd: npt.ArrayLike, fr: npt.ArrayLike, position_teme: npt.ArrayLike,
                 velocity_teme: npt.ArrayLike | None = None, *,
                 eop: EarthOrientation | None = None) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Rotate TEME states to ITRS (Earth-fixed) at UTC split Julian dates.

    Units are whatever the input uses (km or m; velocity per second). Velocity is relative to
    the rotating Earth: ``v_itrs = PM·(R3(θ)·v_teme − ω⊕ × r_pef)``. Returns ``r`` or ``(r, v)``,
    each (N, 3).
    """
    jd, fr = _split(jd, fr)
    n = jd.size
    r = _vec3("position_teme", position_teme, n)
    r3, pm = _earth_rotation(jd, fr, _eop(eop))
    r_pef = _apply(r3, r)
    if velocity_teme is None:
        return _apply(pm, r_pef)
    v_pef = _apply(r3, _vec3("velocity_teme", velocity_teme, n))
    v_pef[:, 0] += OMEGA_EARTH_RAD_S * r_pef[:, 1]
    v_pef[:, 1] -= OMEGA_EARTH_RAD_S * r_pef[:, 0]
    return _apply(pm, r_pef), _apply(pm, v_pef)


def itrs_to_teme(jd: npt.ArrayLike, fr: npt.ArrayLike, position_itrs: npt.ArrayLike,
                 velocity_itrs: npt.ArrayLike | None = None, *,
                 eop: EarthOrientation | None = None) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`teme_to_itrs`. Returns ``r`` or ``(r, v)``; with ``velocity_itrs`` given
    (zeros for a fixed site) ``v`` is the inertial velocity, ``ω⊕ × r`` included."""
    jd, fr = _split(jd, fr)
    n = jd.size
    r3, pm = _earth_rotation(jd, fr, _eop(eop))
    r_pef = _apply_t(pm, _vec3("position_itrs", position_itrs, n))
    r_teme = _apply_t(r3, r_pef)
    if velocity_itrs is None:
        return r_teme
    v_pef = _apply_t(pm, _vec3("velocity_itrs", velocity_itrs, n)).copy()
    v_pef[:, 0] -= OMEGA_EARTH_RAD_S * r_pef[:, 1]  # + ω⊕ ẑ × r (PEF and TEME share the z axis)
    v_pef[:, 1] += OMEGA_EARTH_RAD_S * r_pef[:, 0]
    return r_teme, _apply_t(r3, v_pef)


# ---------------------------------------------------------------------------------------------
# TLE parsing and validation
# ---------------------------------------------------------------------------------------------
_TEMPLATE = {
    1: "1 NNNNNC NNNNNAAA NNNNN.NNNNNNNN +.NNNNNNNN +NNNNN-N +NNNNN-N N NNNNN",
    2: "2 NNNNN NNN.NNNN NNN.NNNN NNNNNNN NNN.NNNN NNN.NNNN NN.NNNNNNNNNNNNNN",
}
_ALPHA5 = "ABCDEFGHJKLMNPQRSTUVWXYZ"  # Alpha-5 catalogue numbers skip I and O
# Fields that must hold a number: (line, first column, last column, 1-based inclusive, name).
_NUMERIC_FIELDS = (
    (1, 19, 32, "epoch (YYDDD.DDDDDDDD)"),
    (2, 9, 16, "inclination (deg)"),
    (2, 18, 25, "right ascension of the ascending node (deg)"),
    (2, 27, 33, "eccentricity (decimal point assumed)"),
    (2, 35, 42, "argument of perigee (deg)"),
    (2, 44, 51, "mean anomaly (deg)"),
    (2, 53, 63, "mean motion (rev/day)"),
)


def _tle_error(what: str, where: str, line_no: int, line: str, column: int | None) -> TLEError:
    template = _TEMPLATE.get(line_no, "")
    msg = [f"{where}: {what}", f"  template: {template}", f"  given:    {line}"]
    if column is not None:
        msg.append("            " + " " * (column - 1) + "^ column " + str(column))
    return TLEError("\n".join(msg))


def _check_tle_line(line: str, line_no: int, where: str, checksum: bool) -> None:
    for i, ch in enumerate(line):
        if not (32 <= ord(ch) < 127):
            raise _tle_error(f"column {i + 1}: expected printable ASCII, got {ch!r}", where, line_no, line.encode("ascii", "replace").decode(), i + 1)
    if len(line) != 69:
        raise _tle_error(f"expected 69 characters, got {len(line)}", where, line_no, line, min(len(line) + 1, 70))
    template = _TEMPLATE[line_no]
    for i, (t, ch) in enumerate(zip(template, line)):
        col = i + 1
        if col == 69 or (line_no in (1, 2) and 3 <= col <= 7):
            continue  # checksum and catalogue number are checked below
        if t in "12":
            ok, want = ch == t, f"{t!r} (the line number)"
        elif t == " ":
            ok, want = ch == " ", "a space"
        elif t == ".":
            ok, want = ch == ".", "a decimal point '.'"
        elif t == "N":
            ok, want = ch.isdigit() or ch == " ", "a digit"
        elif t == "C":
            ok, want = ch in "UCS ", "a classification U, C or S"
        elif t == "A":
            ok, want = ch.isalnum() or ch == " ", "a letter or digit (launch piece)"
        elif t in "+-":
            ok, want = ch in "+- ", "a sign '+', '-' or a space"
        else:  # pragma: no cover - template alphabet is fixed
            ok, want = True, ""
        if not ok:
            raise _tle_error(f"column {col}: expected {want} ('{t}' in the template), got {ch!r}", where, line_no, line, col)
    satnum = line[2:7]
    body = satnum.lstrip(" ")
    if not body:
        raise _tle_error("columns 3-7: expected a catalogue number, got blanks", where, line_no, line, 3)
    head_ok = body[0].isdigit() or body[0] in _ALPHA5
    if not head_ok or not body[1:].isdigit() and body[1:] != "":
        col = 3 + (5 - len(body)) + (0 if not head_ok else 1 + next(i for i, c in enumerate(body[1:]) if not c.isdigit()))
        raise _tle_error(f"column {col}: expected a catalogue number (digits, or Alpha-5: a letter other than I/O then 4 digits), got {satnum!r}", where, line_no, line, col)
    if line[68] == " " and checksum:
        raise _tle_error("column 69: expected a checksum digit, got a space", where, line_no, line, 69)
    if checksum:
        expected = sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in line[:68]) % 10
        if line[68] != str(expected):
            raise _tle_error(f"column 69: checksum mismatch, expected {expected} (sum of digits plus 1 per '-' over columns 1-68, mod 10), got {line[68]!r}", where, line_no, line, 69)


def _check_fields(line1: str, line2: str, where1: str, where2: str) -> None:
    lines = {1: (line1, where1), 2: (line2, where2)}
    for ln, c0, c1, name in _NUMERIC_FIELDS:
        text, where = lines[ln]
        field = text[c0 - 1:c1]
        value = ("0." + field.strip()) if name.startswith("eccentricity") else field.strip()
        try:
            if not field.strip() or " " in field.strip():
                raise ValueError
            float(value)
        except ValueError:
            raise _tle_error(f"columns {c0}-{c1}: expected a number for the {name}, got {field!r}", where, ln, text, c0) from None
    if line1[2:7] != line2[2:7]:
        raise _tle_error(f"columns 3-7: catalogue number {line2[2:7].strip()!r} differs from line 1's {line1[2:7].strip()!r}", where2, 2, line2, 3)
    for c0, c1, name in ((34, 43, "first derivative of mean motion"), (45, 52, "second derivative of mean motion"), (54, 61, "B* drag term")):
        field = line1[c0 - 1:c1]
        mant = field[:-2] if c0 != 34 else field
        if c0 != 34 and not mant.strip(" +-"):
            raise _tle_error(f"columns {c0}-{c1}: expected the {name} (mantissa and exponent, e.g. ' 12345-3'), got {field!r}", where1, 1, line1, c0)


def _parse_text(text: str, source: str, checksum: bool, **kwargs) -> list["Satellite"]:
    if not isinstance(text, str):
        raise ClisarTypeError(f"{source}: expected TLE text as str, got {type(text).__name__}")
    raw = text.splitlines()
    lines = [(i + 1, ln.rstrip()) for i, ln in enumerate(raw)]
    lines = [(i, ln) for i, ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    sats = []
    k = 0
    while k < len(lines):
        i, ln = lines[k]
        name = ""
        if not ln.startswith("1 "):
            name = ln.strip()
            if name.startswith("0 "):  # Space-Track 3LE name lines
                name = name[2:].strip()
            k += 1
            if k >= len(lines) or not lines[k][1].startswith("1 "):
                got = "the end of the text" if k >= len(lines) else f"{lines[k][1]!r}"
                at = f"input line {lines[k][0]}" if k < len(lines) else "end of input"
                raise TLEError(f"{source}, {at}: expected line 1 of a TLE (starting '1 ') after the name line {name!r} (input line {i}), got {got}\n  template: {_TEMPLATE[1]}")
            i, ln = lines[k]
        if k + 1 >= len(lines) or not lines[k + 1][1].startswith("2 "):
            got = "the end of the text" if k + 1 >= len(lines) else f"{lines[k + 1][1]!r}"
            at = f"input line {lines[k + 1][0]}" if k + 1 < len(lines) else "end of input"
            raise TLEError(f"{source}, {at}: expected line 2 of a TLE (starting '2 ') after line 1 at input line {i}, got {got}\n  template: {_TEMPLATE[2]}")
        j, ln2 = lines[k + 1]
        w1, w2 = f"{source}, TLE line 1 (input line {i})", f"{source}, TLE line 2 (input line {j})"
        _check_tle_line(ln, 1, w1, checksum)
        _check_tle_line(ln2, 2, w2, checksum)
        _check_fields(ln, ln2, w1, w2)
        sats.append(Satellite._from_lines(name, ln, ln2, w1, **kwargs))
        k += 2
    if not sats:
        raise TLEError(f"{source}: no TLE found (expected 2-line or 3-line element sets)\n  template: {_TEMPLATE[1]}\n            {_TEMPLATE[2]}")
    return sats


# ---------------------------------------------------------------------------------------------
# satellites and propagation
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TemeStates:
    """SGP4 output: TEME position (N, 3) km and velocity (N, 3) km/s at split UTC Julian dates."""

    jd: np.ndarray
    fr: np.ndarray
    position_km: np.ndarray
    velocity_km_s: np.ndarray

    @property
    def times_utc(self) -> np.ndarray:
        return datetimes_from_jd(self.jd, self.fr)


@dataclasses.dataclass(frozen=True, eq=False)
class Satellite:
    """A satellite from a TLE, propagated with SGP4 (python-sgp4, WGS72 as the TLE theory needs).

    Build with :meth:`from_tle` or :meth:`from_tle_file`. ``warn_epoch_days`` and
    ``max_epoch_days`` bound the distance between a requested time and the TLE epoch (warn,
    refuse); change them with ``dataclasses.replace`` or the constructors' keywords.
    """

    name: str
    catalog_number: str
    line1: str
    line2: str
    satrec: Satrec = dataclasses.field(repr=False)
    warn_epoch_days: float = 3.0
    max_epoch_days: float = 30.0

    def __post_init__(self):
        for k in ("warn_epoch_days", "max_epoch_days"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not v > 0:
                raise ClisarValueError(f"{k}: expected a positive number of days (math.inf to disable), got {v!r}")

    # -- constructors ---------------------------------------------------------------------------
    @classmethod
    def from_tle(cls, text: str, *, checksum: bool = True, warn_epoch_days: float = 3.0,
                 max_epoch_days: float = 30.0) -> "Satellite":
        """One satellite from TLE text: 2 lines, or 3 with a name line first ('0 ' prefix allowed).

        ``checksum=False`` skips the column-69 checksums (for hand-edited sets).
        """
        sats = _parse_text(text, "TLE text", checksum, warn_epoch_days=warn_epoch_days, max_epoch_days=max_epoch_days)
        if len(sats) != 1:
            raise TLEError(f"TLE text: expected one TLE, got {len(sats)} ({_names(sats)}); use clisar.load_tles() for several")
        return sats[0]

    @classmethod
    def from_tle_file(cls, path: os.PathLike | str, *, select: str | int | None = None, checksum: bool = True,
                      warn_epoch_days: float = 3.0, max_epoch_days: float = 30.0) -> "Satellite":
        """One satellite from a TLE file; with several in the file, ``select`` picks one by name
        (case-insensitive) or catalogue number."""
        sats = load_tles(path, checksum=checksum, warn_epoch_days=warn_epoch_days, max_epoch_days=max_epoch_days)
        if select is None:
            if len(sats) > 1:
                raise TLEError(f"{path}: holds {len(sats)} TLEs ({_names(sats)}); pass select=<name or catalogue number> to choose one")
            return sats[0]
        key = str(select).strip()
        hits = [s for s in sats if s.name.casefold() == key.casefold() or s.catalog_number.lstrip("0") == key.lstrip("0")]
        if not hits:
            raise TLEError(f"select: no TLE named or numbered {select!r} in {path}; it holds {_names(sats)}")
        return hits[0]

    @classmethod
    def _from_lines(cls, name, line1, line2, where, *, warn_epoch_days, max_epoch_days):
        try:
            satrec = Satrec.twoline2rv(line1, line2)
        except Exception as exc:  # pragma: no cover - validated fields make sgp4 accept the lines
            raise TLEError(f"{where}: sgp4 rejected the element set: {exc}") from None
        if satrec.error:
            raise TLEError(f"{where}: SGP4 cannot initialise these elements (error {satrec.error}: "
                           f"{SGP4_ERRORS.get(satrec.error, 'unknown')})\n  given:    {line1}\n            {line2}")
        return cls(name=name or line1[2:7].strip(), catalog_number=line1[2:7].strip(), line1=line1, line2=line2,
                   satrec=satrec, warn_epoch_days=warn_epoch_days, max_epoch_days=max_epoch_days)

    # -- properties -----------------------------------------------------------------------------
    @property
    def epoch_jd(self) -> tuple[float, float]:
        return float(self.satrec.jdsatepoch), float(self.satrec.jdsatepochF)

    @property
    def epoch_utc(self) -> np.datetime64:
        return datetimes_from_jd(*self.epoch_jd)[()]

    @property
    def period_s(self) -> float:
        """Mean orbital period from the Kozai mean motion, seconds."""
        return 2.0 * math.pi / self.satrec.no_kozai * 60.0

    # -- propagation ----------------------------------------------------------------------------
    def propagate(self, times_utc: _UtcTimes) -> TemeStates:
        """TEME states at UTC times (see :func:`julian_dates` for accepted forms)."""
        jd, fr = julian_dates(times_utc)
        return self.propagate_jd(jd.ravel(), fr.ravel())

    def propagate_jd(self, jd: npt.ArrayLike, fr: npt.ArrayLike, *, check_epoch: bool = True) -> TemeStates:
        """TEME states at split UTC Julian dates ``(jd, fr)`` (1-D, broadcast together).

        Raises :class:`PropagationError` on any SGP4 error code, including 6 (decayed) whose
        positions are finite; warns (:class:`EpochWarning`) beyond ``warn_epoch_days`` from the
        epoch and refuses beyond ``max_epoch_days``.
        """
        jd, fr = _split(jd, fr)
        if check_epoch:
            self._check_epoch(jd, fr)
        err, r, v = self.satrec.sgp4_array(jd, fr)
        if np.any(err):
            i = int(np.flatnonzero(err)[0])
            t = datetimes_from_jd(jd[i], fr[i])
            code = int(err[i])
            raise PropagationError(
                f"SGP4 failed for {self.name} at {_iso(t)} ({self._days(jd[i], fr[i]):+.4f} days from epoch; "
                f"{int(np.count_nonzero(err))} of {err.size} times affected): error {code}, {SGP4_ERRORS.get(code, 'unknown error')}")
        return TemeStates(jd=jd, fr=fr, position_km=r, velocity_km_s=v)

    def _days(self, jd, fr):
        e0, e1 = self.epoch_jd
        return (jd - e0) + (fr - e1)

    def _check_epoch(self, jd, fr) -> None:
        d = np.abs(self._days(jd, fr))
        worst = int(np.argmax(d))
        if d[worst] > self.max_epoch_days:
            raise PropagationError(
                f"times_utc: {_iso(datetimes_from_jd(jd[worst], fr[worst]))} is {d[worst]:.2f} days from the epoch "
                f"{_iso(self.epoch_utc)} of the {self.name} TLE (max_epoch_days={self.max_epoch_days:g}); SGP4 errors "
                f"grow by 1-3 km per day: use a TLE from closer to that time, or raise max_epoch_days (of the "
                f"Satellite: from_tle(..., max_epoch_days=) or dataclasses.replace; interval.max_epoch_days in a "
                f"scene, --max-epoch-days of clisar passes)")
        if d[worst] > self.warn_epoch_days:
            warnings.warn(f"{self.name}: propagating {d[worst]:.2f} days from the TLE epoch {_iso(self.epoch_utc)} "
                          f"(warn_epoch_days={self.warn_epoch_days:g}); expect position errors of several km",
                          EpochWarning, stacklevel=3)


def _names(sats) -> str:
    shown = ", ".join(f"{s.name!r} ({s.catalog_number})" for s in sats[:8])
    return shown + (f", ... ({len(sats) - 8} more)" if len(sats) > 8 else "")


def load_tles(source: os.PathLike | str, *, checksum: bool = True, warn_epoch_days: float = 3.0,
              max_epoch_days: float = 30.0) -> list[Satellite]:
    """Every TLE in a file (path) or text (str containing newlines), 2- or 3-line, in order."""
    if isinstance(source, str) and "\n" in source:
        return _parse_text(source, "TLE text", checksum, warn_epoch_days=warn_epoch_days, max_epoch_days=max_epoch_days)
    if not isinstance(source, (str, os.PathLike)):
        raise ClisarTypeError(f"source: expected a path or TLE text, got {type(source).__name__}")
    path = Path(source)
    try:
        text = path.read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise ClisarValueError(f"TLE file {str(path)!r}: cannot read it ({exc.strerror or exc})") from None
    return _parse_text(text, str(path), checksum, warn_epoch_days=warn_epoch_days, max_epoch_days=max_epoch_days)


def default_satellite() -> Satellite:
    """The embedded ISS TLE (clisar.data.ISS_TLE)."""
    from .data import ISS_TLE

    return Satellite.from_tle(ISS_TLE)


# ---------------------------------------------------------------------------------------------
# radar site, look angles
# ---------------------------------------------------------------------------------------------
def _real(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ClisarTypeError(f"{name}: expected a real number, got {type(v).__name__} {v!r:.60}")
    v = float(v)
    if not math.isfinite(v):
        raise ClisarValueError(f"{name}: expected a finite number, got {v!r}")
    return v


@dataclasses.dataclass(frozen=True)
class Observation:
    """Topocentric look angles at each time (arrays of the times' shape).

    azimuth_deg from north through east in [0, 360); elevation_deg above the local horizontal
    (geodetic normal); range_m from the site to the satellite; range_rate_m_s > 0 receding (from
    SGP4's velocity, which differs from the derivative of its position by up to ~1 cm/s);
    visible: elevation at or above the site's mask and the line of sight clear of the Earth.
    """

    times_utc: np.ndarray
    azimuth_deg: np.ndarray
    elevation_deg: np.ndarray
    range_m: np.ndarray
    range_rate_m_s: np.ndarray
    visible: np.ndarray


@dataclasses.dataclass(frozen=True)
class Site:
    """A ground radar on the WGS84 ellipsoid.

    latitude_deg : geodetic latitude in [-90, 90]; longitude_deg : east longitude in [-180, 360];
    height_m : height above the ellipsoid in [-1000 m, 100 km]; min_elevation_deg : elevation
    mask in [0, 90) degrees.
    """

    latitude_deg: float
    longitude_deg: float
    height_m: float
    min_elevation_deg: float = 0.0
    name: str = ""

    def __post_init__(self):
        lat = _real("latitude_deg", self.latitude_deg)
        lon = _real("longitude_deg", self.longitude_deg)
        h = _real("height_m", self.height_m)
        mask = _real("min_elevation_deg", self.min_elevation_deg)
        if not -90.0 <= lat <= 90.0:
            hint = " (latitude and longitude swapped?)" if -90.0 <= lon <= 90.0 else ""
            raise ClisarValueError(f"latitude_deg: expected a geodetic latitude in [-90, 90] degrees, got {lat!r}{hint}")
        if not -180.0 <= lon <= 360.0:
            raise ClisarValueError(f"longitude_deg: expected an east longitude in [-180, 360] degrees, got {lon!r}")
        if not -1000.0 <= h <= 1.0e5:
            raise ClisarValueError(f"height_m: expected a height above the WGS84 ellipsoid in [-1000, 100000] m (a ground or airborne site), got {h!r}; for an observer in orbit use clisar.earth_occludes() with its position")
        if not 0.0 <= mask < 90.0:
            raise ClisarValueError(f"min_elevation_deg: expected an elevation mask in [0, 90) degrees, got {mask!r}")
        if not isinstance(self.name, str):
            raise ClisarTypeError(f"name: expected a str, got {type(self.name).__name__}")
        for k, v in (("latitude_deg", lat), ("longitude_deg", lon), ("height_m", h), ("min_elevation_deg", mask)):
            object.__setattr__(self, k, v)

    @functools.cached_property
    def position_itrs_m(self) -> np.ndarray:
        """Earth-fixed (ITRS/WGS84) position, metres, shape (3,)."""
        phi, lam = math.radians(self.latitude_deg), math.radians(self.longitude_deg)
        sp, cp = math.sin(phi), math.cos(phi)
        n = WGS84_A_M / math.sqrt(1.0 - _E2 * sp * sp)
        return np.array([(n + self.height_m) * cp * math.cos(lam), (n + self.height_m) * cp * math.sin(lam),
                         (n * (1.0 - _E2) + self.height_m) * sp])

    @functools.cached_property
    def enu_matrix(self) -> np.ndarray:
        """Rows: east, north, up unit vectors in ITRS (so ``enu = M @ v_itrs``)."""
        phi, lam = math.radians(self.latitude_deg), math.radians(self.longitude_deg)
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        return np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])

    def states_teme_m(self, jd: npt.ArrayLike, fr: npt.ArrayLike, *,
                      eop: EarthOrientation | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Inertial (TEME) position (N, 3) m and velocity (N, 3) m/s of the site at split UTC dates."""
        jd, fr = _split(jd, fr)
        return itrs_to_teme(jd, fr, self.position_itrs_m, np.zeros(3), eop=eop)

    def observe(self, satellite: Satellite, times_utc: _UtcTimes, *,
                eop: EarthOrientation | None = None) -> Observation:
        """Azimuth, elevation, range and range rate of ``satellite`` at ``times_utc``."""
        if not isinstance(satellite, Satellite):
            raise ClisarTypeError(f"satellite: expected a clisar.Satellite, got {type(satellite).__name__}")
        jd, fr = julian_dates(times_utc)
        shape = jd.shape
        states = satellite.propagate_jd(jd.ravel(), fr.ravel())
        az, el, rng, rr, vis = self._look(states, eop)
        return Observation(times_utc=datetimes_from_jd(jd, fr), azimuth_deg=az.reshape(shape),
                           elevation_deg=el.reshape(shape), range_m=rng.reshape(shape),
                           range_rate_m_s=rr.reshape(shape), visible=vis.reshape(shape))

    def _look(self, states: TemeStates, eop, *, need_visible=True):
        r_itrs, v_itrs = teme_to_itrs(states.jd, states.fr, states.position_km * 1e3, states.velocity_km_s * 1e3, eop=eop)
        rho = r_itrs - self.position_itrs_m
        enu = rho @ self.enu_matrix.T
        rng = np.sqrt(np.einsum("ni,ni->n", rho, rho))
        az = np.mod(np.degrees(np.arctan2(enu[:, 0], enu[:, 1])), 360.0)
        el = np.degrees(np.arctan2(enu[:, 2], np.hypot(enu[:, 0], enu[:, 1])))
        rr = np.einsum("ni,ni->n", rho, v_itrs) / rng
        vis = None
        if need_visible:
            vis = (el >= self.min_elevation_deg) & ~earth_occludes(self.position_itrs_m, r_itrs)
        return az, el, rng, rr, vis


def default_site(min_elevation_deg: float = 0.0) -> Site:
    """The embedded default radar site (clisar.data.DEFAULT_SITE)."""
    from .data import DEFAULT_SITE

    return Site(*DEFAULT_SITE, min_elevation_deg=min_elevation_deg, name="default")


def earth_occludes(observer_m: npt.ArrayLike, target_m: npt.ArrayLike) -> np.ndarray:
    """True where the WGS84 ellipsoid blocks the straight line from observer to target.

    Both in metres in an Earth-centred frame whose z axis is the rotation axis (ITRS, or TEME:
    the ellipsoid is symmetric about z). Shapes (..., 3), broadcast together; returns bool (...).
    Segment–ellipsoid test: scale z by a/b to a unit sphere and minimise ``|P + tD|² − 1`` over
    t in [t0, 1], with t0 one metre from the observer so that a station on the surface does not
    occlude itself. An observer inside the ellipsoid is treated as standing on a concentric
    scaled ellipsoid through its position.
    """
    o = np.asarray(observer_m, dtype=np.float64)
    t = np.asarray(target_m, dtype=np.float64)
    if o.shape[-1:] != (3,) or t.shape[-1:] != (3,):
        raise ClisarValueError(f"observer_m, target_m: expected shapes (..., 3), got {o.shape} and {t.shape}")
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(t))):
        raise ClisarValueError("observer_m, target_m: expected finite positions")
    scale = np.array([1.0 / WGS84_A_M, 1.0 / WGS84_A_M, 1.0 / _B_M])
    p = o * scale
    d = (t - o) * scale
    pp = np.sum(p * p, axis=-1)
    dd = np.sum(d * d, axis=-1)
    pd = np.sum(p * d, axis=-1)
    r2 = np.minimum(pp, 1.0)
    length_m = np.sqrt(np.sum((t - o) ** 2, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = np.where(length_m > 1.0, 1.0 / np.where(length_m > 0, length_m, 1.0), 1.0)
        tstar = np.clip(np.where(dd > 0, -pd / np.where(dd > 0, dd, 1.0), 1.0), t0, 1.0)
    g = (pp - r2) + tstar * (2.0 * pd + tstar * dd)
    return g < 0.0


# ---------------------------------------------------------------------------------------------
# passes
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Pass:
    """One interval above the elevation mask (UTC ``datetime64[ns]``).

    ``rise`` is None when the target is already above the mask at the start of the search
    window, ``set`` None when it is still above at its end; ``culmination`` is then the highest
    point inside the window (possibly one of its ends). Times are refined to ~1 µs (rise, set)
    and ~0.1 ms (culmination, where elevation is flat).
    """

    rise: np.datetime64 | None
    culmination: np.datetime64
    set: np.datetime64 | None
    max_elevation_deg: float
    min_elevation_deg: float

    @property
    def duration_s(self) -> float | None:
        if self.rise is None or self.set is None:
            return None
        return float((self.set - self.rise) / np.timedelta64(1, "ns")) * 1e-9

    def to_dict(self) -> dict:
        """``rise``, ``culmination``, ``set`` as ISO 8601 UTC (ms, 'Z'; None if open) and
        ``max_elevation_deg``."""
        return {"rise": _iso(self.rise), "culmination": _iso(self.culmination), "set": _iso(self.set),
                "max_elevation_deg": round(float(self.max_elevation_deg), 4)}

    def describe(self) -> str:
        rise = _iso(self.rise) if self.rise is not None else "(already up)"
        set_ = _iso(self.set) if self.set is not None else "(still up)"
        return f"rise {rise}, culmination {_iso(self.culmination)} at {self.max_elevation_deg:.2f} deg, set {set_}"


class _Elevation:
    """Elevation (deg) as a function of seconds from a reference time, without epoch checks."""

    def __init__(self, satellite, site, jd0, fr0, eop):
        self.sat, self.site, self.jd0, self.fr0, self.eop = satellite, site, jd0, fr0, eop

    def __call__(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        st = self.sat.propagate_jd(np.full(t.shape, self.jd0), self.fr0 + t / 86400.0, check_epoch=False)
        return self.site._look(st, self.eop, need_visible=False)[1]

    def scalar(self, t_s) -> float:
        return float(self(np.array([t_s]))[0])

    def time(self, t_s) -> np.datetime64:
        return datetimes_from_jd(self.jd0, self.fr0 + t_s / 86400.0)[()]


def _grid_step_s(satellite: Satellite) -> float:
    # ~100 samples per orbit resolve every extremum of the elevation curve of a LEO pass
    # (grazing passes included); high orbits move slowly and need no more than one per 5 min.
    return float(np.clip(satellite.period_s / 100.0, 10.0, 300.0))


def find_passes(satellite: Satellite, site: Site, start_utc: _UtcTime, end_utc: _UtcTime, *,
                min_elevation_deg: float | None = None, eop: EarthOrientation | None = None,
                step_s: float | None = None) -> list[Pass]:
    """Intervals with the satellite above the elevation mask between two UTC times.

    The mask is ``site.min_elevation_deg`` unless ``min_elevation_deg`` is given. Elevation is
    sampled every ``step_s`` (default: period/100, 10–300 s); every sampled extremum is refined
    by Brent's method (to 0.1 ms) and every mask crossing by bracketed root finding (to 1 µs),
    so short grazing passes are kept. For a site at or above the ellipsoid and a mask ≥ 0°,
    elevation above the mask also means a line of sight clear of the Earth.
    """
    from scipy.optimize import brentq, minimize_scalar

    if not isinstance(satellite, Satellite):
        raise ClisarTypeError(f"satellite: expected a clisar.Satellite, got {type(satellite).__name__}")
    if not isinstance(site, Site):
        raise ClisarTypeError(f"site: expected a clisar.Site, got {type(site).__name__}")
    mask = site.min_elevation_deg if min_elevation_deg is None else _real("min_elevation_deg", min_elevation_deg)
    if not -90.0 < mask < 90.0:
        raise ClisarValueError(f"min_elevation_deg: expected a mask in (-90, 90) degrees, got {mask!r}")
    (jd0,), (fr0,) = julian_dates([start_utc], "start_utc")
    (jd1,), (fr1,) = julian_dates([end_utc], "end_utc")
    span_s = ((jd1 - jd0) + (fr1 - fr0)) * 86400.0
    if not span_s > 0:
        raise ClisarValueError(f"end_utc: expected a time after start_utc ({_iso(datetimes_from_jd(jd0, fr0)[()])}), got {_iso(datetimes_from_jd(jd1, fr1)[()])}")
    satellite._check_epoch(np.array([jd0, jd1]), np.array([fr0, fr1]))
    step = _grid_step_s(satellite) if step_s is None else _real("step_s", step_s)
    if not step > 0:
        raise ClisarValueError(f"step_s: expected a positive step in seconds, got {step!r}")
    elev = _Elevation(satellite, site, jd0, fr0, _eop(eop))
    n = max(3, int(math.ceil(span_s / step)) + 1)
    t = np.linspace(0.0, span_s, n)
    e = elev(t)

    # Refine sampled extrema; they become knots between which elevation is monotonic.
    knots_t, knots_e = [t], [e]
    inner = np.arange(1, n - 1)
    is_max = (e[inner] > e[inner - 1]) & (e[inner] >= e[inner + 1])
    is_min = (e[inner] < e[inner - 1]) & (e[inner] <= e[inner + 1])
    for i, sign in [(i, -1.0) for i in inner[is_max]] + [(i, 1.0) for i in inner[is_min & (e[inner] >= mask)]]:
        res = minimize_scalar(lambda x: sign * elev.scalar(x), bounds=(t[i - 1], t[i + 1]), method="bounded",
                              options={"xatol": 1e-4})
        knots_t.append(np.array([res.x]))
        knots_e.append(np.array([sign * res.fun]))
    kt = np.concatenate(knots_t)
    ke = np.concatenate(knots_e)
    order = np.argsort(kt, kind="stable")
    kt, ke = kt[order], ke[order]
    above = ke >= mask

    passes = []
    k = 0
    while k < kt.size:
        if not above[k]:
            k += 1
            continue
        j = k
        while j + 1 < kt.size and above[j + 1]:
            j += 1
        rise = None
        if k > 0:
            rise = brentq(lambda x: elev.scalar(x) - mask, kt[k - 1], kt[k], xtol=1e-6)
        set_ = None
        if j + 1 < kt.size:
            set_ = brentq(lambda x: elev.scalar(x) - mask, kt[j], kt[j + 1], xtol=1e-6)
        top = k + int(np.argmax(ke[k:j + 1]))
        passes.append(Pass(rise=None if rise is None else elev.time(rise), culmination=elev.time(kt[top]),
                           set=None if set_ is None else elev.time(set_), max_elevation_deg=float(ke[top]),
                           min_elevation_deg=float(mask)))
        k = j + 1
    return passes


def next_pass(satellite: Satellite, site: Site, after_utc: _UtcTime, *, within_days: float = 7.0,
              min_elevation_deg: float | None = None, eop: EarthOrientation | None = None) -> Pass | None:
    """The first pass that rises after ``after_utc`` (or is in progress then), searching up to
    ``within_days`` ahead but never beyond the TLE's ``max_epoch_days``; None if there is none."""
    (jd0,), (fr0,) = julian_dates([after_utc], "after_utc")
    days_to_limit = satellite.max_epoch_days - satellite._days(jd0, fr0)
    span = min(float(within_days), days_to_limit)
    if span <= 0:
        return None
    start = datetimes_from_jd(jd0, fr0)[()]
    end = datetimes_from_jd(jd0, fr0 + span)[()]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", EpochWarning)
        passes = find_passes(satellite, site, start, end, min_elevation_deg=min_elevation_deg, eop=eop)
    return passes[0] if passes else None


# ---------------------------------------------------------------------------------------------
# command line: clisar passes
# ---------------------------------------------------------------------------------------------
def _parse_site(text: str, mask: float) -> Site:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        lat, lon, h = (float(p) for p in parts)
    except ValueError:
        raise ClisarValueError(f"--site: expected LAT,LON,HEIGHT_M (degrees, degrees, metres), e.g. 40.39,116.69,100; got {text!r}") from None
    return Site(lat, lon, h, min_elevation_deg=mask)


def _cmd_passes(args) -> int:
    from .data import DEFAULT_SITE, ISS_TLE

    mask = 0.0 if args.min_elevation is None else args.min_elevation
    site = _parse_site(args.site, mask) if args.site else Site(*DEFAULT_SITE, min_elevation_deg=mask)
    days = args.max_epoch_days
    if not (days > 0 and math.isfinite(days)):
        raise ClisarValueError(f"--max-epoch-days: expected a positive number of days, got {days!r}")
    sat = (Satellite.from_tle(ISS_TLE, max_epoch_days=days) if args.tle is None else
           Satellite.from_tle_file(args.tle, select=args.name, max_epoch_days=days))
    start = _one_datetime64(args.start, "--start", None)
    if not (args.hours > 0 and math.isfinite(args.hours)):
        raise ClisarValueError(f"--hours: expected a positive number of hours, got {args.hours!r}")
    end = start + np.timedelta64(int(round(args.hours * 3.6e12)), "ns")
    (jd, fr) = julian_dates([start, end], "--start")
    far = float(np.abs(sat._days(jd, fr)).max())
    if far > days:  # refused here, by the options that set it, not by the propagator's arguments
        raise ClisarValueError(f"--start: the window {_iso(start)} + {args.hours:g} h reaches {far:.2f} days from the "
                               f"epoch {_iso(sat.epoch_utc)} of the {sat.name} TLE (--max-epoch-days {days:g}): SGP4 "
                               f"errors grow by 1-3 km per day; use a TLE from closer to that time (--tle) or raise "
                               f"--max-epoch-days to accept the larger errors")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EpochWarning)
        passes = find_passes(sat, site, start, end)
    snr = _culmination_snr(args, sat, site, passes)
    if args.json:
        print(json.dumps([p.to_dict() | ({"snr_db_culmination": s} if snr else {}) for p, s in zip(passes, snr or passes)],
                         indent=2))
    else:
        for w in caught[:1]:
            print(f"warning: {w.message}")
        print(f"passes of {sat.name} ({sat.catalog_number}) above {mask:g} deg at {site.latitude_deg:g}, "
              f"{site.longitude_deg:g}, {site.height_m:g} m, {_iso(start)} + {args.hours:g} h:")
        if not passes:
            nxt = next_pass(sat, site, end)
            print("  none" + (f"; next pass: {nxt.describe()}" if nxt else "; none within 7 days after the window either"))
        if snr:
            print(f"  (SNR: single sample, at culmination, for a {args.rcs:g} m² target with the [radar] link of "
                  f"{args.link})")
        for i, p in enumerate(passes):
            print(f"  rise {_iso(p.rise) or '(already up)':<25} culmination {_iso(p.culmination):<25} "
                  f"set {_iso(p.set) or '(still up)':<25} max elevation {p.max_elevation_deg:6.2f} deg"
                  + (f"  SNR {snr[i]:6.2f} dB" if snr else ""))
    return 0


def _culmination_snr(args, sat, site, passes) -> list:
    """Single-sample SNR at each culmination from a scene file's link budget (``--link``)."""
    if not args.link:
        return []
    from .link import LinkBudget
    from .scene import load_scene

    if not (args.rcs > 0 and math.isfinite(args.rcs)):
        raise ClisarValueError(f"--rcs: expected a target RCS > 0 in m², got {args.rcs!r}")
    radar = load_scene(args.link).radar
    if not radar.peak_power_w > 0 or not (radar.antenna_gain_db > 0 or radar.antenna_diameter_m > 0):
        raise ClisarValueError(f"--link: {args.link!r} gives no link budget: set radar.peak_power_w and "
                               "radar.antenna_gain_db (or radar.antenna_diameter_m)")
    budget = LinkBudget.from_radar(radar)
    return [float(budget.snr_db(site.observe(sat, p.culmination).range_m, args.rcs)) for p in passes]


def add_cli(subparsers, command=None) -> None:
    """Register ``clisar passes`` on an argparse subparsers object; ``command(name, **kw)``, when
    given, makes the subparser (the CLI's, with its shared options)."""
    p = (command or subparsers.add_parser)("passes", help="list passes of a satellite over a radar site")
    p.add_argument("--tle", metavar="FILE", default=None, help="TLE file (2- or 3-line sets; default: the embedded ISS TLE)")
    p.add_argument("--name", default=None, help="satellite name or catalogue number, when the file holds several")
    p.add_argument("--site", metavar="LAT,LON,HEIGHT_M", default=None, help="geodetic latitude, longitude (deg) and height (m), e.g. --site -33.9,18.4,10; default: 40.39,116.69,100")
    p.add_argument("--start", metavar="ISO", required=True, help="start of the window, ISO 8601 (UTC unless an offset is given), e.g. 2025-01-28T00:00Z")
    p.add_argument("--hours", metavar="H", type=float, default=24.0, help="length of the window in hours (default 24)")
    p.add_argument("--min-elevation", metavar="DEG", type=float, default=None, help="elevation mask in degrees (default 0)")
    p.add_argument("--max-epoch-days", metavar="DAYS", type=float, default=30.0, help="refuse a window further than this "
                   "from the TLE epoch, days (default 30: SGP4's errors grow by 1-3 km per day)")
    p.add_argument("--json", action="store_true", help="print a JSON list of {rise, culmination, set, max_elevation_deg}")
    p.add_argument("--link", metavar="SCENE", default=None, help="print the single-sample SNR at each culmination "
                   "from this scene file's [radar] link budget (peak_power_w, antenna gain, ...)")
    p.add_argument("--rcs", metavar="M2", type=float, default=1.0, help="target RCS for --link, m² (default 1)")
    p.set_defaults(func=_cmd_passes)
