"""What the CPHD and SICD writers share (:mod:`clisar.formats.cphd`, :mod:`clisar.formats.sicd`):
the run as a stationary scene in ECF, its vectors, and the sarpy helpers."""

from __future__ import annotations

import contextlib
import math
import warnings

import numpy as np

from ..constants import C_M_S
from ..errors import ClisarError

#: (latitude_deg, longitude_deg, height_m) of the radar of a turntable scene written as CPHD
TURNTABLE_ORIGIN = (0.0, 0.0, 0.0)
#: elevation of a turntable scene's line of sight (rising to the north), degrees
TURNTABLE_ELEVATION_DEG = 45.0
#: 1/(SCSS·(TOA2 − TOA1)): the saved TOA swath is the central 1/1.25 of the unambiguous window
FX_OVERSAMPLING = 1.25
TURNTABLE_EPOCH = "2000-01-01T12:00:00.000000Z"  # CollectionStart of a turntable scene (no UTC)


def require_sarpy():
    try:
        import sarpy.io.phase_history.cphd  # noqa: F401 (the module the functions below use)
    except ImportError as exc:
        raise ClisarError(f"CPHD and SICD files need the optional package sarpy ({exc}); "
                          f"pip install 'clisar[sarpy]'") from None


@contextlib.contextmanager
def quiet():
    """sarpy 2 announces that its CPHD and SICD classes are deprecated in favour of sarkit: a
    notice about sarpy's future, not about the files; not shown."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"Call to deprecated class", category=DeprecationWarning)
        yield



def ascii_text(text: str) -> str:
    """``text`` with every non-ASCII character as a backslash-u escape of four hex digits (``é`` →
    ``\\u00e9``; TOML and JSON read it back in their strings): sarpy sizes the XML block by
    characters, not by bytes."""
    return text.encode("ascii", "backslashreplace").decode("ascii")



def collection_start(g) -> str:
    if g.reference_time_utc is None:
        return TURNTABLE_EPOCH
    start = g.reference_time_utc + np.timedelta64(int(round(g.slow_time_s[0] * 1e9)), "ns")
    return str(start.astype("datetime64[us]")) + "Z"



def lat_lon_h(ecf) -> tuple[float, float, float]:
    from sarpy.geometry.geocoords import ecf_to_geodetic

    lat, lon, h = ecf_to_geodetic(np.asarray(ecf, np.float64))
    return float(lat), float(lon), float(h)



def body_to_ecf(run) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(M, SRP, radar, targets) for the run: the body → ECF rotation of the stationary scene, the
    target's centre at the reference pulse (ECF, m), the radar's true ECF position (3,) and the
    target's true ECF positions (N, 3). Where the radar at the reference pulse is below the SRP's
    horizon (a ground radar looking up at a satellite), the arrangement is turned by 180° about the
    horizontal axis at the SRP perpendicular to the line of sight: the radar then looks down at
    the target from beyond it, at the true elevation as its grazing angle."""
    from ..orbit import Site
    from ..orbit.frames import teme_to_itrs

    g = run.simulation.geometry
    n0 = g.n_pulses // 2
    if g.frame == "turntable":
        lat, lon, h = TURNTABLE_ORIGIN
        site = Site(lat, lon, h)
        e = math.radians(TURNTABLE_ELEVATION_DEG)
        east, north, up = site.enu_matrix
        # turntable x → east, y (the line of sight) → rising north at e, z (the spin axis) ⟂ both
        frame_to_ecf = np.column_stack([east, math.cos(e) * north + math.sin(e) * up,
                                        -math.sin(e) * north + math.cos(e) * up])
        targets = site.position_itrs_m + g.los_m @ frame_to_ecf.T
    else:
        s = run.simulation.scene.site
        site = Site(s.latitude_deg, s.longitude_deg, s.height_m)
        jd, fr = np.full(3, g.jd[n0]), np.full(3, g.fr[n0])
        frame_to_ecf = teme_to_itrs(jd, fr, np.eye(3)).T  # columns: the TEME axes in ITRS at n0
        targets = site.position_itrs_m + teme_to_itrs(g.jd, g.fr, g.los_m)
    radar = site.position_itrs_m
    m = frame_to_ecf @ g.rotations[n0]
    srp = radar + frame_to_ecf @ g.los_m[n0]
    lat, lon, _ = lat_lon_h(srp)
    up = Site(lat, lon, 0.0).enu_matrix[2]
    los = (srp - radar) / np.linalg.norm(srp - radar)
    if np.dot(radar - srp, up) < 0:
        axis = np.cross(up, los)
        axis /= np.linalg.norm(axis)
        m = (2.0 * np.outer(axis, axis) - np.eye(3)) @ m  # the rotation by 180° about the axis
    return m, srp, radar, targets



def stationary_vectors(run) -> tuple[dict, dict]:
    """(the PVP values by name, the scalars the XML states)."""
    from ..geometry import time_derivatives

    sim = run.simulation
    g = sim.geometry
    m_rot, srp, radar, targets = body_to_ecf(run)
    n = g.n_pulses
    body_los = np.einsum("nji,nj->ni", g.rotations, g.los_m)  # R_nᵀ l_n
    arp = srp - body_los @ m_rot.T
    vel = time_derivatives(arp, g.slow_time_s)[0]
    rng = np.linalg.norm(g.los_m, axis=1)
    t = g.slow_time_s - g.slow_time_s[0]
    freqs = np.asarray(sim.freqs_hz, np.float64)
    step = (freqs[-1] - freqs[0]) / (freqs.size - 1)
    radar_spec = sim.scene.radar
    step_s = radar_spec.step_interval_s or 1.0 / (g.prf_hz * freqs.size)
    u = (arp - srp) / rng[:, None]
    fx1, fx2 = freqs[0] - 0.5 * step, freqs[-1] + 0.5 * step
    # aFRR2 = 2/(c·γ), γ the stepped burst's frequency rate Δf/T_step; aFRR1 = f_c·aFRR2 (CPHD 6.3)
    a_frr2 = 2.0 / (C_M_S * step / step_s)
    toa = 0.5 / (FX_OVERSAMPLING * step)
    observed = sim.mask.any(axis=0)
    pvp = {"TxTime": t, "TxPos": arp, "TxVel": vel, "RcvTime": t + 2.0 * rng / C_M_S, "RcvPos": arp, "RcvVel": vel,
           "SRPPos": np.tile(srp, (n, 1)), "aFDOP": -2.0 / C_M_S * np.einsum("ni,ni->n", vel, u),
           "aFRR1": np.full(n, 0.5 * (fx1 + fx2) * a_frr2), "aFRR2": np.full(n, a_frr2),
           "FX1": np.full(n, fx1), "FX2": np.full(n, fx2), "TOA1": np.full(n, -toa), "TOA2": np.full(n, toa),
           "TDTropoSRP": np.zeros(n), "SC0": np.full(n, freqs[0]), "SCSS": np.full(n, step),
           "SIGNAL": observed.astype(np.int64),
           "TargetPosECF": targets, "RadarPosECF": np.tile(radar, (n, 1))}
    return pvp, {"m": m_rot, "srp": srp, "fx1": fx1, "fx2": fx2, "toa": toa, "observed": observed}
