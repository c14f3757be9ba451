"""A run's phase history as CPHD 1.x (the NGA Compensated Phase History Data standard), written
and read with sarpy (``pip install 'clisar[sarpy]'``); docs/formats.md, "CPHD and SICD".

What is written: one channel, FX domain, monostatic. Vector n is pulse n, sample m frequency
``freqs_hz[m]`` (``SC0 = freqs_hz[0]``, ``SCSS`` the step); the signal is the run's ``echo_noisy``
(complex64), zero on missing pulses, and the ``SIGNAL`` PVP is 1 on observed pulses, 0 on missing
ones. ``SGN = -1``: clisar's phase ``exp(-j·4π·f·ΔR/c)`` is CPHD's ``exp(SGN·j·2π·f·ΔTOA)``.

The scene is stationary in CPHD, so the positions are written in the target's body frame, frozen at
the reference pulse ``n0 = N//2`` and placed on the Earth: the scene reference point (SRP) is the
target's centre and the antenna of pulse n sits at ``SRP + M·(−R_nᵀ·l_n)``, with ``l_n``, ``R_n``
clisar's line of sight and body rotation and ``M`` the body → ECF rotation at n0. A
stationary-scene processor thus sees the target's rotation as the radar's motion, and the ranges
``|ARP_n − SRP|`` are clisar's ``|l_n|``. For a TLE scene, ``M = F·Q_ITRS←TEME(t_n0)·R_n0`` and
the SRP is the target's ECF position at n0; a turntable scene is placed at latitude 0, longitude 0
(``TURNTABLE_ORIGIN``): the radar at the ellipsoid, the line of sight rising to the north at
``TURNTABLE_ELEVATION_DEG``, the turntable's x axis east. ``F`` turns the arrangement by 180° about
the horizontal axis at the SRP perpendicular to the line of sight when the radar is below the SRP's
horizon (a ground radar looking up): the antenna then looks down at the target from beyond it
(``2·SRP − site`` at n0), its grazing angle the true elevation, as SICD's and CPHD's angles
require. The true geometry is kept as added PVPs: ``TargetPosECF`` (the target's centre in ECF,
per pulse) and ``RadarPosECF`` (the site).

clisar's own metadata ride in ``ProductInfo/Parameter``: ``clisar.geometry`` (JSON: the image
plane, axes, rotation M and the scalars the image rules need), ``clisar.scene`` (the resolved
scene, TOML) and the truth map as the added support array ``clisar.truth``.
"""

from __future__ import annotations

import datetime
import json
import os
import tempfile

import numpy as np

from ..errors import ClisarValueError
from ._nga import (FX_OVERSAMPLING, TURNTABLE_ELEVATION_DEG, TURNTABLE_ORIGIN, ascii_text, collection_start,
                   lat_lon_h, quiet, require_sarpy, stationary_vectors)

__all__ = ["run_files", "read_aperture", "read_geometry", "cphd_bytes", "TURNTABLE_ORIGIN",
           "TURNTABLE_ELEVATION_DEG", "CHANNEL", "FX_OVERSAMPLING"]

#: the channel's identifier
CHANNEL = "clisar"
_NS = "http://api.nsgreg.nga.mil/schema/cphd/1.0.1"
_TRUTH = "clisar.truth"


def run_files(run, arrays: dict, report: dict) -> dict[str, bytes]:
    """{"data.cphd": bytes}: the run's noisy phase history as CPHD (see the module's docstring)."""
    return {"data.cphd": cphd_bytes(run, arrays, report)}


# ---------------------------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------------------------
def _el(parent, tag: str, text=None, **attrib):
    from lxml import etree

    e = etree.SubElement(parent, f"{{{_NS}}}{tag}", {k: str(v) for k, v in attrib.items()})
    if text is not None:
        e.text = text if isinstance(text, str) else repr(float(text)) if isinstance(text, float) else str(text)
    return e


def _xyz(parent, tag, v):
    e = _el(parent, tag)
    for k, x in zip("XYZ", v):
        _el(e, k, float(x))
    return e


def _poly2d(parent, tag, value):
    p = _el(parent, tag, order1=0, order2=0)
    _el(p, "Coef", float(value), exponent1=0, exponent2=0)


#: (name, words, format) of every PVP written, in order
_PVPS = (("TxTime", 1, "F8"), ("TxPos", 3, "X=F8;Y=F8;Z=F8;"), ("TxVel", 3, "X=F8;Y=F8;Z=F8;"),
         ("RcvTime", 1, "F8"), ("RcvPos", 3, "X=F8;Y=F8;Z=F8;"), ("RcvVel", 3, "X=F8;Y=F8;Z=F8;"),
         ("SRPPos", 3, "X=F8;Y=F8;Z=F8;"), ("aFDOP", 1, "F8"), ("aFRR1", 1, "F8"), ("aFRR2", 1, "F8"),
         ("FX1", 1, "F8"), ("FX2", 1, "F8"), ("TOA1", 1, "F8"), ("TOA2", 1, "F8"), ("TDTropoSRP", 1, "F8"),
         ("SC0", 1, "F8"), ("SCSS", 1, "F8"), ("SIGNAL", 1, "I8"))
_ADDED = (("TargetPosECF", 3, "X=F8;Y=F8;Z=F8;"), ("RadarPosECF", 3, "X=F8;Y=F8;Z=F8;"))


def _metadata(run, arrays: dict, m_rot: np.ndarray) -> dict:
    """What clisar needs beyond the CPHD's vectors: the image plane and axes, as the run had them."""
    g = run.simulation.geometry
    mig = g.migration
    return {"version": 1, "frame": g.frame, "attitude": g.attitude, "body_to_ecf": m_rot.tolist(),
            "slow_time_start_s": float(g.slow_time_s[0]), "prf_hz": float(g.prf_hz),
            "range_unit_body": g.range_unit_body.tolist(), "cross_range_unit_body": g.cross_range_unit_body.tolist(),
            "omega_eff_ref_body_rad_s": (g.rotations[g.n_pulses // 2].T @ g.omega_eff_ref_rad_s).tolist(),
            "range_axis_m": g.range_axis_m.tolist(), "cross_range_axis_m": g.cross_range_axis_m.tolist(),
            "doppler_axis_hz": g.doppler_axis_hz.tolist(),
            "migration_range_cells": None if mig is None else float(mig.range_cells),
            "migration_cross_range_cells": None if mig is None else float(mig.cross_range_cells),
            "reference_time_utc": None if g.reference_time_utc is None else str(g.reference_time_utc) + "Z"}


def _xml(run, arrays: dict, report: dict, pvp: dict, info: dict, refgeom: dict | None) -> bytes:
    from lxml import etree

    from ..report import CONVENTIONS
    from ..scene import portable_scene, scene_to_toml

    sim = run.simulation
    g = sim.geometry
    m, n = sim.freqs_hz.size, g.n_pulses
    root = etree.Element(f"{{{_NS}}}CPHD", nsmap={None: _NS})
    cid = _el(root, "CollectionID")
    _el(cid, "CollectorName", "clisar simulated radar")
    _el(cid, "CoreName", ascii_text(sim.scene.name or "clisar"))
    _el(cid, "CollectType", "MONOSTATIC")
    _el(_el(cid, "RadarMode"), "ModeType", "SPOTLIGHT")
    _el(cid, "Classification", "UNCLASSIFIED")
    _el(cid, "ReleaseInfo", "UNRESTRICTED")
    glob = _el(root, "Global")
    _el(glob, "DomainType", "FX")
    _el(glob, "SGN", "-1")
    tl = _el(glob, "Timeline")
    _el(tl, "CollectionStart", collection_start(g))
    _el(tl, "TxTime1", float(pvp["TxTime"][0]))
    _el(tl, "TxTime2", float(pvp["TxTime"][-1]))
    band = _el(glob, "FxBand")
    _el(band, "FxMin", info["fx1"])
    _el(band, "FxMax", info["fx2"])
    swath = _el(glob, "TOASwath")
    _el(swath, "TOAMin", -info["toa"])
    _el(swath, "TOAMax", info["toa"])

    srp = info["srp"]
    lat, lon, h = lat_lon_h(srp)
    sc = _el(root, "SceneCoordinates")
    _el(sc, "EarthModel", "WGS_84")
    iarp = _el(sc, "IARP")
    _xyz(iarp, "ECF", srp)
    llh = _el(iarp, "LLH")
    _el(llh, "Lat", lat)
    _el(llh, "Lon", lon)
    _el(llh, "HAE", h)
    from ..orbit import Site

    east, north, _ = Site(lat, lon, 0.0).enu_matrix
    planar = _el(_el(sc, "ReferenceSurface"), "Planar")
    _xyz(planar, "uIAX", east)
    _xyz(planar, "uIAY", north)
    half = 0.5 * max(g.range_pixel_m * m, g.cross_range_pixel_m * n)  # a square holding the image window
    area = _el(sc, "ImageArea")
    for tag, s in (("X1Y1", -1.0), ("X2Y2", 1.0)):
        xy = _el(area, tag)
        _el(xy, "X", s * half)
        _el(xy, "Y", s * half)
    corners = _el(sc, "ImageAreaCornerPoints")
    for i, (x, y) in enumerate(((half, half), (half, -half), (-half, -half), (-half, half)), start=1):
        c_lat, c_lon, _ = lat_lon_h(srp + x * east + y * north)  # clockwise seen from above
        p = _el(corners, "IACP", index=i)
        _el(p, "Lat", c_lat)
        _el(p, "Lon", c_lon)
    grid = _el(sc, "ImageGrid")
    loc = _el(grid, "IARPLocation")
    _el(loc, "Line", float(m // 2))
    _el(loc, "Sample", float(n // 2))
    ax = _el(grid, "IAXExtent")
    _el(ax, "LineSpacing", 2.0 * half / m)
    _el(ax, "FirstLine", -(m // 2))
    _el(ax, "NumLines", m)
    ay = _el(grid, "IAYExtent")
    _el(ay, "SampleSpacing", 2.0 * half / n)
    _el(ay, "FirstSample", -(n // 2))
    _el(ay, "NumSamples", n)

    data = _el(root, "Data")
    _el(data, "SignalArrayFormat", "CF8")
    _el(data, "NumBytesPVP", 8 * sum(w for _, w, _ in _PVPS + _ADDED))
    _el(data, "NumCPHDChannels", 1)
    ch = _el(data, "Channel")
    for tag, v in (("Identifier", CHANNEL), ("NumVectors", n), ("NumSamples", m), ("SignalArrayByteOffset", 0),
                   ("PVPArrayByteOffset", 0)):
        _el(ch, tag, v)
    _el(data, "NumSupportArrays", 1)
    sa = _el(data, "SupportArray")
    for tag, v in (("Identifier", _TRUTH), ("NumRows", m), ("NumCols", n), ("BytesPerElement", 8),
                   ("ArrayByteOffset", 0)):
        _el(sa, tag, v)

    chan = _el(root, "Channel")
    _el(chan, "RefChId", CHANNEL)
    for tag in ("FXFixedCPHD", "TOAFixedCPHD", "SRPFixedCPHD"):
        _el(chan, tag, "true")
    par = _el(chan, "Parameters")
    _el(par, "Identifier", CHANNEL)
    _el(par, "RefVectorIndex", n // 2)
    for tag in ("FXFixed", "TOAFixed", "SRPFixed"):
        _el(par, tag, "true")
    _el(par, "SignalNormal", "true" if info["observed"].all() else "false")
    pol = _el(par, "Polarization")
    _el(pol, "TxPol", "UNSPECIFIED")
    _el(pol, "RcvPol", "UNSPECIFIED")
    _el(par, "FxC", 0.5 * (info["fx1"] + info["fx2"]))
    _el(par, "FxBW", info["fx2"] - info["fx1"])
    _el(par, "TOASaved", 2.0 * info["toa"])
    dw = _el(par, "DwellTimes")
    _el(dw, "CODId", "cod")
    _el(dw, "DwellId", "dwell")

    pv = _el(root, "PVP")
    offset = 0
    for name, words, fmt in _PVPS:
        e = _el(pv, name)
        _el(e, "Offset", offset)
        _el(e, "Size", words)
        _el(e, "Format", fmt)
        offset += words
    for name, words, fmt in _ADDED:
        e = _el(pv, "AddedPVP")
        _el(e, "Name", name)
        _el(e, "Offset", offset)
        _el(e, "Size", words)
        _el(e, "Format", fmt)
        offset += words

    sup = _el(_el(root, "SupportArray"), "AddedSupportArray")
    rax, xax = g.range_axis_m, g.cross_range_axis_m
    for tag, v in (("Identifier", _TRUTH), ("ElementFormat", "F8"), ("X0", float(rax[0])), ("Y0", float(xax[0])),
                   ("XSS", g.range_pixel_m), ("YSS", g.cross_range_pixel_m), ("XUnits", "m (range)"),
                   ("YUnits", "m (cross-range)"), ("ZUnits", "amplitude")):
        _el(sup, tag, v)

    dwell = _el(root, "Dwell")
    _el(dwell, "NumCODTimes", 1)
    cod = _el(dwell, "CODTime")
    _el(cod, "Identifier", "cod")
    tref = 0.5 * (pvp["TxTime"][[0, -1]] + pvp["RcvTime"][[0, -1]])  # CPHD 6.5.1 (5): the SRP's reference times
    _poly2d(cod, "CODTimePoly", float(0.5 * (tref[0] + tref[1])))
    _el(dwell, "NumDwellTimes", 1)
    dt = _el(dwell, "DwellTime")
    _el(dt, "Identifier", "dwell")
    _poly2d(dt, "DwellTimePoly", float(tref[1] - tref[0]))

    rg = _el(root, "ReferenceGeometry")
    ref = refgeom or {}
    srp_el = _el(rg, "SRP")
    _xyz(srp_el, "ECF", srp)
    _xyz(srp_el, "IAC", ref.get("SRP/IAC", np.zeros(3)))
    for tag in ("ReferenceTime", "SRPCODTime", "SRPDwellTime"):
        _el(rg, tag, float(ref.get(tag, 0.0)))
    mono = _el(rg, "Monostatic")
    mono_ref = ref.get("monostatic", {})
    for tag in ("ARPPos", "ARPVel"):
        _xyz(mono, tag, mono_ref.get(tag, np.zeros(3)))
    _el(mono, "SideOfTrack", mono_ref.get("SideOfTrack", "L"))
    for tag in ("SlantRange", "GroundRange", "DopplerConeAngle", "GrazeAngle", "IncidenceAngle", "AzimuthAngle",
                "TwistAngle", "SlopeAngle", "LayoverAngle"):
        value = float(mono_ref.get(tag, 1.0))
        # an angle of 360 − ε, taken modulo 360, may round to 360.0, which the schema excludes
        _el(mono, tag, min(value, float(np.nextafter(360.0, 0.0))) if tag.endswith("Angle") else value)

    prod = _el(root, "ProductInfo")
    from .. import __version__

    created = _el(prod, "CreationInfo")
    _el(created, "Application", f"clisar {__version__}")
    _el(created, "DateTime", datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"))
    scene, _ = portable_scene(sim.scene)
    for name, text in (("clisar.geometry", json.dumps(_metadata(run, arrays, info["m"]))),
                       ("clisar.scene", ascii_text(scene_to_toml(scene, comments=False))),
                       ("clisar.conventions", CONVENTIONS)):
        _el(prod, "Parameter", text, name=name)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8")


def _reference_geometry(xml: bytes, pvp_array: np.ndarray) -> dict:
    """CPHD 1.0.1 §6.5's reference geometry of the vectors (sarpy's implementation of it)."""
    from lxml import etree
    from sarpy.consistency.cphd_consistency import calc_refgeom_parameters, strip_namespace

    calc = calc_refgeom_parameters(strip_namespace(etree.fromstring(xml)), {CHANNEL: pvp_array})
    return {**calc.refgeom, "monostatic": calc.monostat}


def cphd_bytes(run, arrays: dict, report: dict) -> bytes:
    """The run's CPHD file (see the module's docstring) as bytes."""
    require_sarpy()
    from sarpy.io.phase_history.cphd import CPHDWriter1
    from sarpy.io.phase_history.cphd1_elements.CPHD import CPHDType

    sim = run.simulation
    mask = np.asarray(sim.mask, bool)
    if not np.array_equal(mask, np.broadcast_to(mask.any(axis=0), mask.shape)):
        raise ClisarValueError("mask: CPHD marks whole vectors (pulses) as missing (the SIGNAL PVP); this run's mask "
                               "leaves single samples out, which a CPHD file cannot state")
    pvp, info = stationary_vectors(run)
    xml = _xml(run, arrays, report, pvp, info, None)
    meta = CPHDType.from_xml_string(xml)
    dtype = meta.PVP.get_vector_dtype()
    vectors = np.zeros(sim.geometry.n_pulses, dtype)
    for name in dtype.names:
        vectors[name] = pvp[name]
    xml = _xml(run, arrays, report, pvp, info, _reference_geometry(xml, vectors))
    meta = CPHDType.from_xml_string(xml)
    with tempfile.TemporaryDirectory(prefix="clisar-cphd-") as tmp:
        path = os.path.join(tmp, "data.cphd")
        with quiet(), CPHDWriter1(path, meta) as writer:
            writer.write_file({CHANNEL: vectors}, {CHANNEL: np.ascontiguousarray(sim.noisy.T, np.complex64)},
                              {_TRUTH: np.asarray(sim.truth, np.float64)})
        with open(path, "rb") as fh:
            return fh.read()


# ---------------------------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------------------------
def _bad(path, message: str) -> ClisarValueError:
    return ClisarValueError(f"input: {str(path)!r}: {message}")


def _open(path):
    """(reader, meta) of a CPHD file clisar can image, or an error naming what it cannot."""
    require_sarpy()
    from sarpy.io.phase_history.converter import open_phase_history

    if not os.path.isfile(path):
        raise _bad(path, "is not a file")
    try:
        with quiet():
            reader = open_phase_history(os.fspath(path))
    except Exception as exc:  # sarpy reports unreadable files with assorted exceptions
        raise _bad(path, f"cannot be read as CPHD ({type(exc).__name__}: {exc})") from None
    meta = reader.cphd_meta
    version = getattr(reader, "cphd_version", "1")
    if not str(version).startswith("1"):
        raise _bad(path, f"CPHD version {version}: expected CPHD 1.x")
    if meta.Global.DomainType != "FX":
        raise _bad(path, f"Global/DomainType {meta.Global.DomainType}: clisar images FX-domain vectors (samples at "
                   "frequencies), not TOA-domain (range-compressed) ones")
    if meta.CollectionID.CollectType != "MONOSTATIC":
        raise _bad(path, f"CollectionID/CollectType {meta.CollectionID.CollectType}: expected MONOSTATIC "
                   "(bistatic collections are not supported)")
    channels = meta.Data.Channels
    if len(channels) != 1:
        raise _bad(path, f"{len(channels)} channels ({', '.join(c.Identifier for c in channels)}): expected one "
                   "(several channels or polarisations are not supported)")
    if meta.Data.SignalCompressionID is not None:
        raise _bad(path, f"Data/SignalCompressionID {meta.Data.SignalCompressionID}: compressed signal arrays "
                   "are not supported")
    return reader, meta


def _product_parameters(meta) -> dict:
    """ProductInfo/Parameter as {name: text} (empty without any)."""
    params = getattr(meta.ProductInfo, "Parameters", None) if meta.ProductInfo is not None else None
    return {} if params is None else dict(params.to_dict())


def _clisar_metadata(path, meta) -> dict | None:
    text = _product_parameters(meta).get("clisar.geometry")
    if text is None:
        return None
    try:
        own = json.loads(text)
    except ValueError as exc:
        raise _bad(path, f"ProductInfo/Parameter clisar.geometry is not JSON ({exc})") from None
    if own.get("version") != 1:
        raise _bad(path, f"ProductInfo/Parameter clisar.geometry: version {own.get('version')!r}, expected 1 "
                   "(written by a newer clisar?)")
    return own


def _frequencies(path, pvp) -> np.ndarray:
    sc0, scss = np.asarray(pvp["SC0"], np.float64), np.asarray(pvp["SCSS"], np.float64)
    if np.ptp(sc0) > 1e-9 * abs(sc0[0]) or np.ptp(scss) > 1e-9 * abs(scss[0]):
        raise _bad(path, "the vectors' frequencies vary (SC0 or SCSS differ between vectors): clisar images on one "
                   "frequency grid for all pulses")
    if not scss[0] > 0:
        raise _bad(path, f"SCSS {scss[0]!r}: expected ascending frequencies (SCSS > 0)")
    return sc0


def read_aperture(path) -> tuple:
    """(data, mask, truth, axes, arrays) of a CPHD file, as ``clisar reconstruct`` reads an .npz:
    data (M frequencies × N pulses, complex64, conjugated where the file's SGN is +1), mask (N,)
    (the SIGNAL PVP: 1 observed; all observed without it), truth (the ``clisar.truth`` support
    array, else None), axes (``range_axis_m``, ``cross_range_axis_m``: as the run stated them, else
    the axes of :func:`read_geometry`), arrays (``freqs_hz``, ``slow_time_s``, ``los_m``,
    ``rotations`` and the image plane of :func:`read_geometry`'s geometry, in the body frame).
    Refuses what clisar cannot image (see :func:`_open`)."""
    reader, meta = _open(path)
    pvp = reader.read_pvp_array(0)
    _frequencies(path, pvp)
    signal = np.asarray(reader.read_signal_block()[meta.Data.Channels[0].Identifier])
    data = np.ascontiguousarray(signal.T.astype(np.complex64))
    if meta.Global.SGN == 1:
        data = np.conj(data)
    names = pvp.dtype.names
    mask = (np.asarray(pvp["SIGNAL"]) == 1) if "SIGNAL" in names else np.ones(data.shape[1], bool)
    truth = None
    if meta.Data.SupportArrays:
        ids = [s.Identifier for s in meta.Data.SupportArrays]
        if _TRUTH in ids:
            t = np.asarray(reader.read_support_array(_TRUTH), np.float64)
            truth = t if t.shape == data.shape else None
    geom = _geometry(path, meta, pvp, data.shape)
    arrays = {"freqs_hz": geom.freqs_hz, "slow_time_s": geom.slow_time_s, "los_m": geom.los_m,
              "rotations": geom.rotations, "range_unit": geom.range_unit, "cross_range_unit": geom.cross_range_unit,
              "range_unit_body": geom.range_unit_body, "cross_range_unit_body": geom.cross_range_unit_body,
              "omega_eff_rad_s": geom.omega_eff_rad_s, "omega_eff_ref_rad_s": geom.omega_eff_ref_rad_s,
              "range_axis_m": geom.range_axis_m, "cross_range_axis_m": geom.cross_range_axis_m,
              "doppler_axis_hz": geom.doppler_axis_hz, "echo_noisy": data, "mask": mask}
    if truth is not None:
        arrays["truth"] = truth
    reader.close()
    axes = dict(range_axis_m=geom.range_axis_m, cross_range_axis_m=geom.cross_range_axis_m)
    return data, mask, truth, axes, arrays


def _geometry(path, meta, pvp, shape):
    import dataclasses

    from ..geometry import CPIGeometry, Migration

    m, n = shape
    sc0 = _frequencies(path, pvp)
    freqs = sc0[0] + np.arange(m) * float(pvp["SCSS"][0])
    arp = 0.5 * (np.asarray(pvp["TxPos"], np.float64) + np.asarray(pvp["RcvPos"], np.float64))
    srp = np.asarray(pvp["SRPPos"], np.float64)
    t = np.asarray(pvp["TxTime"], np.float64)
    own = _clisar_metadata(path, meta)
    if own is None:  # any FX-domain monostatic file: the scene frame is ECF, the image plane formed here
        stored = {"freqs_hz": freqs, "slow_time_s": t - t[n // 2], "los_m": srp - arp,
                  "rotations": np.broadcast_to(np.eye(3), (n, 3, 3))}
        return CPIGeometry.from_arrays(stored, frame="ECF", attitude="stationary scene (CPHD)")
    rot = np.asarray(own["body_to_ecf"], np.float64)
    stored = {"freqs_hz": freqs, "slow_time_s": t + own["slow_time_start_s"], "los_m": (srp - arp) @ rot,
              "rotations": np.broadcast_to(np.eye(3), (n, 3, 3)), "range_unit": own["range_unit_body"],
              "cross_range_unit": own["cross_range_unit_body"], "range_unit_body": own["range_unit_body"],
              "cross_range_unit_body": own["cross_range_unit_body"],
              "omega_eff_ref_rad_s": own["omega_eff_ref_body_rad_s"], "range_axis_m": own["range_axis_m"],
              "cross_range_axis_m": own["cross_range_axis_m"], "doppler_axis_hz": own["doppler_axis_hz"]}
    geom = CPIGeometry.from_arrays(stored, prf_hz=own["prf_hz"], frame="body",
                                   attitude=f"stationary scene (CPHD) of {own['frame']}: {own['attitude']}")
    if own.get("migration_range_cells") is not None:
        geom = dataclasses.replace(geom, migration=Migration(
            range_m=np.zeros(0), cross_range_m=np.zeros(0), range_cells=own["migration_range_cells"],
            cross_range_cells=own["migration_cross_range_cells"], rotation_angle_rad=geom.rotation_angle_rad))
    return geom


def read_geometry(path):
    """The :class:`~clisar.CPIGeometry` of a CPHD file, for ``formation="polar"`` or
    ``"backprojection"``. clisar's own files: the body frame (rotations the identity, ``los_m`` the
    SRP minus the antenna turned back by the stored body → ECF rotation), with the run's image
    plane, axes and migration. Any other FX-domain monostatic file: the ECF frame, the line of
    sight to the SRP of each vector, the image plane and axes formed at the vector N//2 as
    :func:`clisar.cpi_poses` forms them."""
    reader, meta = _open(path)
    pvp = reader.read_pvp_array(0)
    ch = meta.Data.Channels[0]
    geom = _geometry(path, meta, pvp, (ch.NumSamples, ch.NumVectors))
    reader.close()
    return geom
