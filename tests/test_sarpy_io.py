"""CPHD and SICD through sarpy: every written file is read back with sarpy and compared with the
in-memory run; the validity checks sarpy ships pass without findings; ``clisar reconstruct`` on the
CPHD file reproduces the run's images; unsupported CPHD features are refused by name."""

import dataclasses
import json
import logging

import numpy as np
import pytest

pytest.importorskip("sarpy")
# sarpy 2 announces that its CPHD and SICD classes will give way to sarkit's
pytestmark = pytest.mark.filterwarnings("ignore:Call to deprecated class:DeprecationWarning")

from clisar import cli, reconstruct  # noqa: E402
from clisar.constants import C_M_S  # noqa: E402
from clisar.formats import cphd, sicd  # noqa: E402
from clisar.orbit import Site  # noqa: E402
from clisar.pipeline import run  # noqa: E402
from clisar.report import _arrays, report_dict  # noqa: E402
from clisar.scene import DEFAULT_SCENE  # noqa: E402

# the default pass at a quarter of the samples, 60 % of the pulses observed, two methods
SCENE = DEFAULT_SCENE.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.25e9,
                                 "radar.prf_hz": 20.0, "aperture.missing_fraction": 0.4,
                                 "imaging.methods": ["rd", "iadmm_lad"]})


def _rel(a, b) -> float:
    a, b = (np.asarray(v).astype(np.complex128) for v in (a, b))
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def written(device, tmp_path_factory):
    r = run(SCENE, device=device)
    arrays, report = _arrays(r), report_dict(r)
    folder = tmp_path_factory.mktemp("sarpy")
    files = {**cphd.run_files(r, arrays, report), **sicd.run_files(r, arrays, report)}
    for name, data in files.items():
        (folder / name).write_bytes(data)
    return r, folder, sorted(files)


def _pvps(path):
    from sarpy.io.phase_history.converter import open_phase_history

    reader = open_phase_history(str(path))
    return reader, reader.read_pvp_array(0)


def test_file_names(written):
    r, _, names = written
    assert names == ["data.cphd", "image_iadmm_lad.sicd", "image_rd.sicd"]


def test_cphd_reads_back(written):
    r, folder, _ = written
    sim, g = r.simulation, r.simulation.geometry
    reader, pvp = _pvps(folder / "data.cphd")
    meta = reader.cphd_meta
    assert (meta.Global.DomainType, meta.Global.SGN, meta.CollectionID.CollectType) == ("FX", -1, "MONOSTATIC")
    signal = reader.read_signal_block()[cphd.CHANNEL]
    np.testing.assert_array_equal(signal, sim.noisy.T)  # complex64 both: exact
    np.testing.assert_array_equal(pvp["SIGNAL"], sim.mask.any(axis=0).astype(int))
    np.testing.assert_array_equal(reader.read_support_array("clisar.truth"), sim.truth)
    # frequencies: samples at SC0 + m·SCSS, the band a cell wider than the samples
    f = sim.freqs_hz
    step = (f[-1] - f[0]) / (f.size - 1)
    np.testing.assert_allclose(pvp["SC0"] + np.arange(f.size)[:, None] * pvp["SCSS"], np.tile(f[:, None], g.n_pulses),
                               rtol=1e-14)
    np.testing.assert_allclose(pvp["FX2"] - pvp["FX1"], f.size * step, rtol=1e-12)
    # times: seconds from CollectionStart; the receive time of the SRP echo
    np.testing.assert_allclose(pvp["TxTime"], g.slow_time_s - g.slow_time_s[0], atol=1e-12)
    rng = np.linalg.norm(g.los_m, axis=1)
    np.testing.assert_allclose(pvp["RcvTime"] - pvp["TxTime"], 2 * rng / C_M_S, rtol=1e-12)
    # positions: the antenna at SRP + M(−R_nᵀ l_n), M the file's body → ECF rotation (orthonormal)
    own = json.loads(meta.ProductInfo.Parameters.to_dict()["clisar.geometry"])
    m = np.asarray(own["body_to_ecf"])
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-14)
    assert np.linalg.det(m) == pytest.approx(1.0, abs=1e-14)  # a rotation: the image is not mirrored
    srp = pvp["SRPPos"]
    np.testing.assert_allclose((pvp["TxPos"] - srp) @ m, -np.einsum("nji,nj->ni", g.rotations, g.los_m), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(pvp["RcvPos"] - srp, axis=1), rng, rtol=1e-13)
    assert np.ptp(srp, axis=0).max() == 0
    # the true geometry: the site, and the target at |l_n| from it
    s = SCENE.site
    site = Site(s.latitude_deg, s.longitude_deg, s.height_m).position_itrs_m
    np.testing.assert_allclose(pvp["RadarPosECF"], np.tile(site, (g.n_pulses, 1)), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(pvp["TargetPosECF"] - site, axis=1), rng, rtol=1e-12)
    np.testing.assert_allclose(pvp["TargetPosECF"][g.n_pulses // 2], srp[0], atol=1e-6)
    # the stationary scene's Doppler: aFDOP = −2/c · d|ARP − SRP|/dt, the range rate of l_n
    rate = np.gradient(rng, g.slow_time_s)[1:-1]  # second order inside
    np.testing.assert_allclose(pvp["aFDOP"][1:-1] * -C_M_S / 2, rate, atol=1e-3 * np.abs(rate).max())
    reader.close()


def test_cphd_consistency_checker_finds_nothing(written):
    from sarpy.consistency.cphd_consistency import CphdConsistency

    checker = CphdConsistency.from_file(str(written[1] / "data.cphd"), check_signal_data=True)
    checker.check()
    assert checker.failures() == {}


def test_sicd_reads_back_valid(written, caplog):
    from sarpy.consistency.sicd_consistency import check_file
    from sarpy.io.complex.converter import open_complex

    r, folder, _ = written
    g = r.simulation.geometry
    for label, m in r.methods.items():
        path = str(folder / f"image_{label}.sicd")
        with caplog.at_level(logging.INFO):
            reader = open_complex(path)
            meta = reader.sicd_meta
            assert meta.is_valid(recursive=True)
            assert check_file(path)
        assert [rec.getMessage() for rec in caplog.records if rec.levelno >= logging.INFO] == []
        reversed_ = meta.CollectionInfo.Parameters.to_dict()["clisar.columns_reversed"] == "true"
        image = m.result.image[:, ::-1] if reversed_ else m.result.image
        np.testing.assert_array_equal(reader[:, :], image)
        grid = meta.Grid
        assert grid.Row.SS == pytest.approx(g.range_pixel_m, rel=1e-12)
        assert grid.Col.SS == pytest.approx(g.cross_range_pixel_m, rel=1e-12)
        assert 1 / grid.Row.ImpRespBW == pytest.approx(g.range_resolution_m, rel=1e-12)
        assert 1 / grid.Col.ImpRespBW == pytest.approx(g.cross_range_resolution_m, rel=1e-12)
        row, col = grid.Row.UVectECF.get_array(), grid.Col.UVectECF.get_array()
        assert abs(row @ col) < 1e-12
        own = json.loads(_cphd_meta(folder).ProductInfo.Parameters.to_dict()["clisar.geometry"])
        rot = np.asarray(own["body_to_ecf"])
        np.testing.assert_allclose(row, rot @ g.range_unit_body, atol=1e-12)
        np.testing.assert_allclose(col, (-1 if reversed_ else 1) * rot @ g.cross_range_unit_body, atol=1e-12)
        start = g.reference_time_utc + np.timedelta64(int(round(g.slow_time_s[0] * 1e9)), "ns")
        assert abs((meta.Timeline.CollectStart - start) / np.timedelta64(1, "ns")) < 1e3
        assert tuple(meta.ImageData.SCPPixel.get_array()) == (g.range_axis_m.size // 2, g.cross_range_axis_m.size // 2)
        caplog.clear()


def _cphd_meta(folder):
    reader, _ = _pvps(folder / "data.cphd")
    meta = reader.cphd_meta
    reader.close()
    return meta


@pytest.mark.parametrize("method, loss", [("iadmm", "lad"), ("rd", "l2")])
def test_reconstruct_cphd_reproduces_the_run(written, device, method, loss, tmp_path):
    r, folder, _ = written
    out = tmp_path / "out.npz"
    args = ["reconstruct", str(folder / "data.cphd"), "--method", method, "--loss", loss, "-o", str(out),
            "--device", device.info.index]
    assert cli.main(args) == 0
    with np.load(out) as f:
        name = method if loss == "l2" else f"{method}_{loss}"
        assert _rel(f["image"], r.methods[name].result.image) <= 1e-5
        np.testing.assert_array_equal(f["range_axis"], r.simulation.geometry.range_axis_m)
        np.testing.assert_array_equal(f["cross_range_axis"], r.simulation.geometry.cross_range_axis_m)
        assert np.isfinite(json.loads(str(f["metrics"]))["nmse_truth_db"])  # the truth came along


def test_backprojection_from_cphd_geometry(written, device):
    r, folder, _ = written
    sim = r.simulation
    data, mask, truth, axes, arrays = cphd.read_aperture(folder / "data.cphd")
    geom = cphd.read_geometry(folder / "data.cphd")
    assert geom.migration is not None and geom.migration.range_cells == sim.geometry.migration.range_cells
    np.testing.assert_allclose(geom.cross_range_axis_m, sim.geometry.cross_range_axis_m, rtol=0)
    want = reconstruct(sim.noisy, sim.mask, method="rd", formation="backprojection", geometry=sim.geometry,
                       device=device)
    got = reconstruct(data, mask, method="rd", formation="backprojection", geometry=geom, device=device)
    assert _rel(got.image, want.image) <= 1e-5
    np.testing.assert_array_equal(got.range_axis, want.range_axis)


def test_npz_formation_rebuilds_the_geometry(written, device, tmp_path):
    r, _, _ = written
    sim = r.simulation
    src = tmp_path / "data.npz"
    np.savez(src, **_arrays(r))
    out = tmp_path / "bp.npz"
    assert cli.main(["reconstruct", str(src), "--method", "rd", "--formation", "backprojection", "-o", str(out),
                     "--device", device.info.index]) == 0
    want = reconstruct(sim.noisy, sim.mask, method="rd", formation="backprojection", geometry=sim.geometry,
                       device=device)
    with np.load(out) as f:
        assert _rel(f["image"], want.image) <= 1e-6


def _rewrite(src, dst, change_meta=None, change_pvp=None):
    """A copy of the CPHD file ``src`` with its metadata and vectors changed."""
    from sarpy.io.phase_history.cphd import CPHDWriter1

    reader, pvp = _pvps(src)
    meta = reader.cphd_meta
    signal = reader.read_signal_block()
    support = reader.read_support_block()
    pvp = pvp.copy()
    if change_meta:
        change_meta(meta)
    if change_pvp:
        change_pvp(pvp)
    with CPHDWriter1(str(dst), meta) as writer:
        writer.write_file({cphd.CHANNEL: pvp.astype(meta.PVP.get_vector_dtype())}, signal, support)
    reader.close()
    return dst


def test_foreign_file_forms_its_own_image_plane(written, tmp_path):
    r, folder, _ = written
    g = r.simulation.geometry

    def strip(meta):
        meta.ProductInfo = None

    path = _rewrite(folder / "data.cphd", tmp_path / "foreign.cphd", strip)
    geom = cphd.read_geometry(path)
    assert geom.frame == "ECF" and geom.migration is None
    np.testing.assert_allclose(geom.range_axis_m, g.range_axis_m, rtol=1e-12)
    np.testing.assert_allclose(geom.cross_range_axis_m, g.cross_range_axis_m, rtol=1e-3)


@pytest.mark.parametrize("what, change_meta, change_pvp, match", [
    ("toa", lambda m: setattr(m.Global, "DomainType", "TOA"), None, "DomainType TOA: clisar images FX-domain"),
    ("bistatic", lambda m: setattr(m.CollectionID, "CollectType", "BISTATIC"), None,
     "CollectType BISTATIC: expected MONOSTATIC"),
    ("frequencies", None, lambda p: p["SC0"].__setitem__(3, p["SC0"][3] + 1e6), "frequencies vary"),
])
def test_unsupported_cphd_refused_by_name(written, tmp_path, what, change_meta, change_pvp, match):
    from clisar.errors import ClisarValueError

    path = _rewrite(written[1] / "data.cphd", tmp_path / f"{what}.cphd", change_meta, change_pvp)
    with pytest.raises(ClisarValueError, match=match):
        cphd.read_aperture(path)
    with pytest.raises(ClisarValueError, match=match):
        cphd.read_geometry(path)


def test_bad_inputs_refused(written, tmp_path, capsys):
    from clisar.errors import ClisarValueError

    junk = tmp_path / "junk.cphd"
    junk.write_bytes(b"not a CPHD file")
    with pytest.raises(ClisarValueError, match="junk.cphd.*cannot be read as CPHD"):
        cphd.read_aperture(junk)
    assert cli.main(["reconstruct", str(junk)]) == 2
    assert "cannot be read as CPHD" in capsys.readouterr().err
    plain = tmp_path / "plain.npz"
    np.savez(plain, data=np.ones((8, 8), np.complex64))
    assert cli.main(["reconstruct", str(plain), "--formation", "polar"]) == 2
    assert "--formation polar: needs the imaging geometry" in capsys.readouterr().err
    r = written[0]
    mask = r.simulation.mask.copy()
    mask[0, np.flatnonzero(mask.any(axis=0))[0]] = False  # one sample of an observed pulse
    partial = dataclasses.replace(r, simulation=dataclasses.replace(r.simulation, mask=mask))
    with pytest.raises(ClisarValueError, match="mask: CPHD marks whole vectors"):
        cphd.run_files(partial, {}, {})


def test_turntable_scene_placed_on_the_earth(device, tmp_path):
    """A turntable has no Earth positions: its files stand at the documented place, valid, and
    back-projection on the file's geometry is the run's."""
    from sarpy.consistency.cphd_consistency import CphdConsistency
    from sarpy.io.complex.converter import open_complex

    scene = SCENE.replace(**{"target.orbit": "turntable", "target.turntable_rate_deg_s": 2.0, "radar.prf_hz": 40.0,
                             "imaging.methods": ["rd"]})
    r = run(scene, device=device)
    files = {**cphd.run_files(r, _arrays(r), report_dict(r)), **sicd.run_files(r, _arrays(r), report_dict(r))}
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    checker = CphdConsistency.from_file(str(tmp_path / "data.cphd"), check_signal_data=True)
    checker.check()
    assert checker.failures() == {}
    assert open_complex(str(tmp_path / "image_rd.sicd")).sicd_meta.is_valid(recursive=True)
    _, pvp = _pvps(tmp_path / "data.cphd")
    site = Site(*cphd.TURNTABLE_ORIGIN).position_itrs_m
    np.testing.assert_allclose(pvp["RadarPosECF"][0], site, atol=1e-6)
    sim = r.simulation
    data, mask, _, _, _ = cphd.read_aperture(tmp_path / "data.cphd")
    want = reconstruct(sim.noisy, sim.mask, method="rd", formation="backprojection", geometry=sim.geometry,
                       device=device)
    got = reconstruct(data, mask, method="rd", formation="backprojection",
                      geometry=cphd.read_geometry(tmp_path / "data.cphd"), device=device)
    assert _rel(got.image, want.image) <= 1e-5
