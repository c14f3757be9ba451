"""A run's images as SICD 1.x (the NGA Sensor Independent Complex Data standard, NITF), written with
sarpy (``pip install 'clisar[sarpy]'``); docs/formats.md, "CPHD and SICD".

One file per imaged method, ``image_<method label>.sicd``. The geometry is the CPHD file's
(:mod:`clisar.formats.cphd`): the target's body frame frozen at the reference pulse and placed in
ECF, so the scene is stationary and the radar moves around it. The image is clisar's (M range × N
cross-range, complex64): rows are range (``Grid.Row``, increasing away from the radar), columns
cross-range (``Grid.Col``); SICD derives the column direction from the radar's motion
(``ImageFormAlgo`` RGAZCOMP, ``Grid.Type`` RGAZIM, slant plane), and where that is clisar's
``−cross_range_unit`` the columns are written in reverse order (``clisar.columns_reversed``
in ``CollectionInfo/Parameter``). The scene centre pixel (``SCPPixel``) is the zero-range,
zero-cross-range cell (M//2, N//2), its ECF position the target's centre.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import tempfile

import numpy as np

from ..constants import C_M_S
from ._nga import ascii_text, collection_start, quiet, require_sarpy, stationary_vectors

__all__ = ["run_files", "sicd_bytes", "ARP_POLY_ORDER"]

#: order of the polynomial fitted to the antenna's positions over the CPI (Position/ARPPoly)
ARP_POLY_ORDER = 5
_UNIFORM_IRW = 0.886  # 3 dB width of an unweighted sinc, in resolution cells


def run_files(run, arrays: dict, report: dict) -> dict[str, bytes]:
    """{f"image_{label}.sicd": bytes} for every imaged method of the run."""
    return {f"image_{label}.sicd": sicd_bytes(run, label, report) for label in run.methods}


def _column_sign(arp, vel, srp, col) -> float:
    """+1 where SICD's RGAZCOMP column direction (from the radar's velocity and side of track)
    is ``col``, −1 where it is ``−col``."""
    u_rg = (srp - arp) / np.linalg.norm(srp - arp)
    left = np.cross(arp / np.linalg.norm(arp), vel / np.linalg.norm(vel))
    look = np.sign(np.dot(left, u_rg))
    spn = -look * np.cross(u_rg, vel)
    derived = np.cross(spn / np.linalg.norm(spn), u_rg)
    return 1.0 if np.dot(derived, col) >= 0 else -1.0


def _meta(run, label: str, report: dict):
    from sarpy.io.complex.sicd_elements.blocks import Poly1DType, Poly2DType, XYZPolyType, XYZType
    from sarpy.io.complex.sicd_elements.CollectionInfo import CollectionInfoType, RadarModeType
    from sarpy.io.complex.sicd_elements.GeoData import GeoDataType, SCPType
    from sarpy.io.complex.sicd_elements.Grid import DirParamType, GridType, WgtTypeType
    from sarpy.io.complex.sicd_elements.ImageCreation import ImageCreationType
    from sarpy.io.complex.sicd_elements.ImageData import ImageDataType
    from sarpy.io.complex.sicd_elements.ImageFormation import (ImageFormationType, ProcessingType,
                                                               RcvChanProcType, TxFrequencyProcType)
    from sarpy.io.complex.sicd_elements.Position import PositionType
    from sarpy.io.complex.sicd_elements.RadarCollection import (AreaType, ChanParametersType, RadarCollectionType,
                                                                TxFrequencyType, WaveformParametersType)
    from sarpy.io.complex.sicd_elements.Radiometric import NoiseLevelType_, RadiometricType
    from sarpy.io.complex.sicd_elements.SICD import SICDType
    from sarpy.io.complex.sicd_elements.Timeline import IPPSetType, TimelineType

    from .. import __version__

    sim = run.simulation
    g = sim.geometry
    res = run.methods[label].result
    m, n = res.image.shape
    pvp, info = stationary_vectors(run)
    m_rot, srp = info["m"], info["srp"]
    t = pvp["TxTime"]
    duration = g.n_pulses / g.prf_hz  # N pulse intervals: IPPPoly(TEnd) − 1 is the last pulse's index
    t_coa = float(-g.slow_time_s[0])  # the CPI midpoint, clisar's reference time, from CollectStart
    order = min(ARP_POLY_ORDER, t.size - 1)
    scale = max(duration, 1e-300)
    coefs = [np.polynomial.polynomial.polyfit(t / scale, pvp["TxPos"][:, i], order) / scale ** np.arange(order + 1)
             for i in range(3)]
    arp_poly = XYZPolyType(X=Poly1DType(Coefs=coefs[0]), Y=Poly1DType(Coefs=coefs[1]), Z=Poly1DType(Coefs=coefs[2]))
    arp, vel = arp_poly(t_coa), arp_poly.derivative_eval(t_coa, der_order=1)
    row = m_rot @ g.range_unit_body
    col_sign = _column_sign(arp, vel, srp, m_rot @ g.cross_range_unit_body)
    col = col_sign * (m_rot @ g.cross_range_unit_body)
    bandwidth = info["fx2"] - info["fx1"]
    row_bw = 2.0 * bandwidth / C_M_S  # cycles per metre
    col_bw = 1.0 / g.cross_range_resolution_m
    fc = 0.5 * (info["fx1"] + info["fx2"])
    zero = Poly2DType(Coefs=[[0.0]])
    grid = GridType(
        ImagePlane="SLANT", Type="RGAZIM", TimeCOAPoly=Poly2DType(Coefs=[[t_coa]]),
        Row=DirParamType(UVectECF=XYZType.from_array(row), SS=g.range_pixel_m, ImpRespWid=_UNIFORM_IRW / row_bw,
                         Sgn=-1, ImpRespBW=row_bw, KCtr=2.0 * fc / C_M_S, DeltaK1=-0.5 * row_bw, DeltaK2=0.5 * row_bw,
                         DeltaKCOAPoly=zero, WgtType=WgtTypeType(WindowName="UNIFORM")),
        Col=DirParamType(UVectECF=XYZType.from_array(col), SS=g.cross_range_pixel_m, ImpRespWid=_UNIFORM_IRW / col_bw,
                         Sgn=-1, ImpRespBW=col_bw, KCtr=0.0, DeltaK1=-0.5 * col_bw, DeltaK2=0.5 * col_bw,
                         DeltaKCOAPoly=zero, WgtType=WgtTypeType(WindowName="UNIFORM")))
    rules = report.get("methods", {}).get(label, {})
    params = {"clisar.method": label, "clisar.formation": str(rules.get("formation", res.formation)),
              "clisar.loss": str(res.loss), "clisar.columns_reversed": "true" if col_sign < 0 else "false",
              "clisar.frame": g.frame, "clisar.metrics": json.dumps({k: v for k, v in rules.items()
                                                                     if isinstance(v, (int, float, str))})}
    n_obs = int(sim.mask.sum())
    noise = sim.noise_power * m * n / max(n_obs, 1)  # per pixel of the range-Doppler image
    radiometric = RadiometricType(RCSSFPoly=Poly2DType(Coefs=[[1.0 / (m * n)]]),
                                  NoiseLevel=(NoiseLevelType_(NoiseLevelType="ABSOLUTE",
                                                              NoisePoly=Poly2DType(Coefs=[[10 * math.log10(noise)]]))
                                              if noise > 0 else None))
    autofocus = "GLOBAL" if getattr(res, "autofocus", "none") not in ("none", "", None) else "NO"
    sicd = SICDType(
        CollectionInfo=CollectionInfoType(CollectorName="clisar simulated radar",
                                          CoreName=ascii_text(sim.scene.name or "clisar"), CollectType="MONOSTATIC",
                                          RadarMode=RadarModeType(ModeType="SPOTLIGHT"), Classification="UNCLASSIFIED",
                                          Parameters=params),
        ImageCreation=ImageCreationType(Application=f"clisar {__version__}",
                                        DateTime=np.datetime64(datetime.datetime.now(datetime.timezone.utc)
                                                               .replace(tzinfo=None), "us"),
                                        Profile="clisar"),
        ImageData=ImageDataType(PixelType="RE32F_IM32F", NumRows=m, NumCols=n, FirstRow=0, FirstCol=0,
                                FullImage=(m, n), SCPPixel=(m // 2, n // 2)),
        GeoData=GeoDataType(EarthModel="WGS_84", SCP=SCPType(ECF=srp)),
        Grid=grid,
        Timeline=TimelineType(CollectStart=np.datetime64(collection_start(g).rstrip("Z"), "us"),
                              CollectDuration=duration,
                              IPP=[IPPSetType(TStart=0.0, TEnd=duration, IPPStart=0, IPPEnd=n - 1,
                                              IPPPoly=Poly1DType(Coefs=[0.0, g.prf_hz]), index=1)]),
        Position=PositionType(ARPPoly=arp_poly),
        RadarCollection=RadarCollectionType(
            TxFrequency=TxFrequencyType(Min=info["fx1"], Max=info["fx2"]),
            Waveform=[WaveformParametersType(TxRFBandwidth=bandwidth, TxFreqStart=info["fx1"], index=1)],
            TxPolarization="UNKNOWN", RcvChannels=[ChanParametersType(TxRcvPolarization="UNKNOWN", index=1)]),
        ImageFormation=ImageFormationType(
            RcvChanProc=RcvChanProcType(NumChanProc=1, ChanIndices=[1]), TxRcvPolarizationProc="UNKNOWN",
            TStartProc=0.0, TEndProc=duration, TxFrequencyProc=TxFrequencyProcType(MinProc=info["fx1"],
                                                                                   MaxProc=info["fx2"]),
            ImageFormAlgo="PFA", STBeamComp="NO", ImageBeamComp="NO", AzAutofocus=autofocus, RgAutofocus="NO",
            Processings=[ProcessingType(Type=f"clisar {res.method}", Applied=True,
                                        Parameters={"loss": str(res.loss), "formation": str(res.formation),
                                                    "lam": repr(float(res.lam))})]),
        Radiometric=radiometric)
    sicd.derive()
    sicd.Radiometric._derive_parameters(sicd.Grid, sicd.SCPCOA)
    # the whole image is valid; the collected area is the image's footprint at the SCP's height
    sicd.ImageData.ValidData = [[0, 0], [0, n - 1], [m - 1, n - 1], [m - 1, 0]]
    sicd.define_geo_valid_data()
    hae = float(sicd.GeoData.SCP.LLH.HAE)
    sicd.RadarCollection.Area = AreaType(Corner=[[c.Lat, c.Lon, hae] for c in sicd.GeoData.ImageCorners])
    return sicd, col_sign


def sicd_bytes(run, label: str, report: dict) -> bytes:
    """The SICD file of method ``label``'s image (see the module's docstring) as bytes."""
    require_sarpy()
    from sarpy.io.complex.sicd import SICDWriter

    sicd, col_sign = _meta(run, label, report)
    image = np.asarray(run.methods[label].result.image, np.complex64)
    if col_sign < 0:
        image = image[:, ::-1]
    with tempfile.TemporaryDirectory(prefix="clisar-sicd-") as tmp:
        path = os.path.join(tmp, f"image_{label}.sicd")
        with quiet(), SICDWriter(path, sicd) as writer:
            writer.write_chip(np.ascontiguousarray(image), start_indices=(0, 0))
        with open(path, "rb") as fh:
            return fh.read()
