"""Scenes with target.amplitude = "sbr" (clisar.sbr_scene and the pipeline): a dihedral on a
turntable images its fold where the single-bounce truth has nothing, the aspect grid's
interpolation against the direct computation, HH against VV, the scene's H/V basis independent
of how the mesh sits in its body frame, the keys' checks, the dry run's ray estimate and the
report's multi-bounce returns."""

import dataclasses
import importlib.util
import json
import math

import numpy as np
import pytest
import trimesh

import clisar
from clisar import cli, pipeline
from clisar.scene import DEFAULT_SCENE, SceneError, scene_to_toml
from clisar.sbr_scene import aspect_grid, aspect_step_rad, ray_estimate, sbr_centres

C = 299792458.0
SEAM = np.array([1.0, 0.5, 0.0])  # the dihedral's fold, body frame


def dihedral_mesh(seam=SEAM, a=0.3, b=0.3):
    """A 90° dihedral of two a × b plates, fold along z through ``seam``, opening towards −y
    (the turntable's radar at t = 0)."""
    u1, u2 = np.array([math.sqrt(0.5), -math.sqrt(0.5), 0]), np.array([-math.sqrt(0.5), -math.sqrt(0.5), 0])
    z = np.array([0, 0, b])
    v = np.array([seam, seam + a * u1, seam + a * u1 + z, seam + z, seam + a * u2, seam + a * u2 + z])
    return trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3], [0, 4, 5], [0, 5, 3]], process=False)


def scene_for(path, **changes):
    dihedral_mesh().export(path)
    return DEFAULT_SCENE.replace(**{
        "target.orbit": "turntable", "target.model": str(path), "target.origin": "file", "target.amplitude": "sbr",
        "target.turntable_rate_deg_s": 10.0, "radar.n_freqs": 32, "radar.bandwidth_hz": 1.5e9, "radar.n_pulses": 64,
        "radar.prf_hz": 40.0, "aperture.pattern": "none", "noise.model": "none", "imaging.methods": ["rd"],
        **changes})


@pytest.fixture(scope="module")
def dihedral_run(tmp_path_factory, device):
    sc = scene_for(tmp_path_factory.mktemp("sbr") / "dihedral.stl")
    return pipeline.run(sc, device=device)


def test_the_fold_images_where_the_single_bounce_truth_has_nothing(dihedral_run):
    sim = dihedral_run.simulation
    g = sim.geometry
    want_r, want_x = (v[0] for v in g.project(SEAM[None]))
    i, j = np.unravel_index(np.argmax(sim.truth), sim.truth.shape)
    assert abs(g.range_axis_m[i] - want_r) <= 0.5 * g.range_pixel_m
    assert abs(g.cross_range_axis_m[j] - want_x) <= 0.5 * g.cross_range_pixel_m
    # the plates seen at 45° return little on their own; the fold's two-bounce return dominates
    assert sim.truth_single_bounce[i, j] < 0.01 * sim.truth[i, j]
    assert sim.truth_single_bounce.max() < 0.05 * sim.truth.max()
    strongest = int(np.argmax(np.abs(sim.sbr.amplitudes).mean(axis=0)))
    assert sim.sbr.bounces[strongest] == 2
    img = np.abs(dihedral_run.methods["rd"].result.image)
    assert np.unravel_index(np.argmax(img), img.shape) == (i, j)
    assert sim.sbr.nodes.size >= 3 and sim.sbr.nodes[-1] == g.los_m.shape[0] - 1


def test_report_lists_the_multi_bounce_returns(dihedral_run):
    from clisar.report import report_dict, report_markdown

    rep = json.loads(json.dumps(report_dict(dihedral_run)))
    sbr = rep["sbr"]
    top = sbr["multi_bounce_returns"][0]
    g = dihedral_run.simulation.geometry
    want_r, want_x = (v[0] for v in g.project(SEAM[None]))
    assert top["bounces"] == 2
    assert abs(top["range_m"] - want_r) <= g.range_pixel_m
    assert abs(top["cross_range_m"] - want_x) <= g.cross_range_pixel_m
    assert sbr["aspects"] == dihedral_run.simulation.sbr.nodes.size and sbr["polarization"] == "HH"
    assert all(e["bounces"] >= 2 for e in sbr["multi_bounce_returns"])
    text = report_markdown(rep)
    assert "multiple bounces" in text and "2 bounces" in text
    from clisar import plotting

    if plotting.available():
        from clisar.report import figures

        figs = figures(dihedral_run)
        assert "truth_sbr.png" in figs
        marked = figs["truth_sbr.png"].axes[1].collections  # the × of the two-bounce returns
        assert marked and marked[0].get_offsets().shape[0] == len(sbr["multi_bounce_returns"])
        plotting.pyplot().close("all")


def _band_total(centres, directions, freq_hz):
    """(N,) the return at ``freq_hz``: Σ_k a_nk e^{j2k d̂_n·o_k}."""
    k2 = 4 * math.pi * freq_hz / C
    return np.sum(centres.amplitudes * np.exp(1j * k2 * (directions @ centres.offsets_m.T)), axis=1)


def test_interpolation_between_grid_aspects_is_within_one_percent(device):
    """Every pulse between the grid's aspects against the same centres traced at that pulse."""
    body = clisar.Target.from_mesh(dihedral_mesh(), origin="file")
    ang = np.deg2rad(np.linspace(-4, 4, 81))
    d = np.stack([np.sin(ang), -np.cos(ang), 0.08 + 0 * ang], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    h = np.cross([0, 0, 1.0], d)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    f, cell = 10e9, C / (8 * 1.5e9)
    step = aspect_step_rad(C / f, cell)
    assert step == pytest.approx(0.1039 * 1.5e9 / f, rel=1e-3)
    kw = dict(polarization="HH", cell_m=cell, device=device, rays_per_wavelength=10)
    grid = sbr_centres(body, d, h, f, step_rad=step, **kw)
    direct = sbr_centres(body, d, h, f, step_rad=1e-9, **kw)  # every pulse a grid aspect
    assert direct.nodes.size == d.shape[0] and 2 < grid.nodes.size <= d.shape[0] // 4
    between = np.setdiff1d(np.arange(d.shape[0]), grid.nodes)
    a, b = _band_total(grid, d, f)[between], _band_total(direct, d, f)[between]
    assert np.max(np.abs(a - b) / np.abs(b)) < 0.01
    # the grid aspects themselves are the direct computation
    np.testing.assert_allclose(_band_total(grid, d, f)[grid.nodes], _band_total(direct, d, f)[grid.nodes], rtol=1e-9)


def test_aspect_grid_steps_and_weights():
    ang = np.deg2rad(np.linspace(0, 3, 31))  # 0.1° a pulse
    d = np.stack([np.cos(ang), np.sin(ang), 0 * ang], axis=1)
    nodes, seg, w = aspect_grid(d, np.deg2rad(1.0))
    assert nodes.tolist() == [0, 10, 20, 30]
    assert seg[15] == 1 and w[15] == pytest.approx(0.5)
    assert seg[30] == 2 and w[30] == pytest.approx(1.0)
    nodes, _, _ = aspect_grid(d, np.deg2rad(0.01))  # wider than the step: every pulse
    assert nodes.size == 31


def test_dihedral_hh_and_vv_are_180_degrees_apart(tmp_path, device):
    """The fold across H (horizontal: across the vertical seam) returns +, along V −."""
    out = {}
    for pol in ("HH", "VV", "HV"):
        sc = scene_for(tmp_path / "d.stl", **{"radar.polarization": pol, "radar.n_pulses": 16})
        sim = pipeline.simulate(sc, device=device)
        two = sim.sbr.bounces == 2
        out[pol] = sim.sbr.amplitudes[:, two].sum(axis=1)
    ratio = out["VV"] / out["HH"]
    np.testing.assert_allclose(ratio, -1, atol=0.05)
    assert np.max(np.abs(out["HV"])) < 0.02 * np.min(np.abs(out["HH"]))


def test_the_scene_basis_does_not_depend_on_the_body_frame(device):
    """The same physical dihedral (fold tilted 30° about the line of sight, so HV is strong)
    expressed in two body frames gives the same HV and HH: the tracer's basis (body θ̂/φ̂)
    differs between them, and the rotation Qᵀ S Q undoes it."""
    mesh = dihedral_mesh(seam=np.zeros(3))
    tilt = trimesh.transformations.rotation_matrix(math.radians(30), [0, 1, 0])
    mesh.apply_transform(tilt)
    other = trimesh.transformations.rotation_matrix(math.radians(50), [1, 0.3, 0])
    mesh2 = mesh.copy()
    mesh2.apply_transform(other)
    r0 = other[:3, :3]
    ang = np.deg2rad(np.linspace(-1, 1, 3))
    d = np.stack([np.sin(ang), -np.cos(ang), 0 * ang], axis=1)
    h = np.cross([0, 0, 1.0], d)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    f = 10e9
    got = {}
    for pol in ("HV", "HH"):
        kw = dict(polarization=pol, cell_m=0.05, step_rad=1e-9, device=device, rays_per_wavelength=12)
        one = sbr_centres(clisar.Target.from_mesh(mesh, origin="file"), d, h, f, **kw)
        two = sbr_centres(clisar.Target.from_mesh(mesh2, origin="file"), d @ r0.T, h @ r0.T, f, **kw)
        got[pol] = _band_total(one, d, f), _band_total(two, d @ r0.T, f)
    hv, hh = got["HV"], got["HH"]
    assert np.min(np.abs(hv[0])) > 0.5 * np.max(np.abs(hh[0]))  # sin 60° against cos 60°
    np.testing.assert_allclose(hv[1], hv[0], rtol=0.03)
    np.testing.assert_allclose(hh[1], hh[0], rtol=0.03, atol=0.03 * np.max(np.abs(hv[0])))


@pytest.mark.parametrize("changes, match", [
    ({"radar.polarization": "full"}, "radar.polarization: \"full\" \\(the four channels\\) needs target.amplitude = "
     "\"sbr\".*'uniform'"),
    ({"radar.polarization": "full", "target.amplitude": "physical_optics", "target.scatterers": "facets"},
     "radar.polarization: \"full\".*'physical_optics'"),
    ({"radar.polarization": "HV", "target.amplitude": "uniform"}, "radar.polarization: HV is a cross-polarised"),
    ({"target.rays_per_wavelength": 0}, "target.rays_per_wavelength"),
    ({"target.max_bounces": 0}, "target.max_bounces"),
    ({"target.sbr_aspect_step_deg": -1}, "target.sbr_aspect_step_deg"),
    ({"target.amplitude": "rays"}, "target.amplitude: expected one of .*'sbr'"),
])
def test_bad_keys_are_refused_by_name(changes, match):
    with pytest.raises(SceneError, match=match):
        DEFAULT_SCENE.replace(**changes)


def test_dry_run_estimates_the_rays(tmp_path, capsys):
    sc = scene_for(tmp_path / "d.stl", **{"target.rays_per_wavelength": 200 / 3})
    path = tmp_path / "scene.toml"
    path.write_text(scene_to_toml(sc))
    assert cli.main(["run", str(path), "--dry-run", "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "rays per aspect" in out and "SBR rays traced at once" in out and "fits this machine" in out
    rays = float(out.split("about ")[1].split(" rays per aspect")[0])
    body = clisar.Target.from_mesh(dihedral_mesh(), origin="file")
    assert rays == pytest.approx(ray_estimate(body, C / 10e9, 200 / 3), rel=1e-3)
    assert rays >= 0.3 * 0.3 * math.sqrt(2) / (C / 10e9 / (200 / 3)) ** 2  # at least the face-on silhouette


def test_demo_accepts_amplitude_sbr(tmp_path, capsys):
    assert cli.main(["demo", "--amplitude", "sbr", "--dry-run", "-o", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    assert "rays per aspect" in out and "polarization HH" in out


def test_scene_h_is_horizontal_at_the_site_and_across_the_line_of_sight():
    """H of a TLE scene, taken back to the site's east-north-up axes by the other frame rotation
    (TEME → ITRS), is (cos az, −sin az, 0): horizontal, ⟂ the line of sight."""
    from clisar.orbit import Site, teme_to_itrs

    sc = DEFAULT_SCENE.replace(**{"radar.n_pulses": 8, "noise.model": "none", "imaging.methods": ["rd"]})
    geom = pipeline.simulate(sc).geometry
    h_frame = np.einsum("nij,nj->ni", geom.rotations, pipeline.scene_horizontal_body(sc, geom))
    s = sc.site
    enu = teme_to_itrs(geom.jd, geom.fr, h_frame) @ Site(s.latitude_deg, s.longitude_deg, s.height_m).enu_matrix.T
    az = np.deg2rad(geom.azimuth_deg)
    np.testing.assert_allclose(enu, np.stack([np.cos(az), -np.sin(az), 0 * az], axis=1), atol=1e-6)


def test_rays_beyond_the_budget_are_split_into_bands_not_refused(device, tmp_path):
    from clisar import resources

    body = clisar.Target.from_mesh(dihedral_mesh(), origin="file")
    d = np.array([[0.1, -1.0, 0.05]])
    h = np.cross([0, 0, 1.0], d)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    # (a cube that does not divide the fold's coordinates: a ray exactly on a cube's face may
    # fall on either side when its position is rounded differently)
    kw = dict(polarization="HH", cell_m=0.047, step_rad=0.01, device=device)
    whole = sbr_centres(body, d, h, 10e9, **kw)
    split = sbr_centres(body, d, h, 10e9, band_rays=1000, **kw)
    assert whole.bands == 1 and split.bands > 10 and split.rays[0] == whole.rays[0]
    np.testing.assert_array_equal(split.offsets_m, whole.offsets_m)
    np.testing.assert_allclose(split.amplitudes, whole.amplitudes, rtol=1e-12, atol=1e-15)
    # the plan counts one band, however many rays an aspect has
    sc = scene_for(tmp_path / "d.stl")
    res = resources.estimate(sc, 10, sbr_rays=10 ** 12, sbr_centres=100)
    assert res.parts["SBR rays traced at once (one band)"][0] == 320 * resources.sbr_band_rays()
    resources.check(res)


def test_a_point_cloud_is_refused_for_sbr_by_its_key(tmp_path):
    trimesh.PointCloud(np.random.default_rng(1).normal(size=(20, 3))).export(tmp_path / "p.ply")
    sc = scene_for(tmp_path / "d.stl", **{"target.model": str(tmp_path / "p.ply")})
    with pytest.raises(SceneError, match="target.model: target.amplitude = sbr traces rays on a mesh with faces"):
        pipeline.plan(sc)


@pytest.fixture(scope="module")
def full_runs(tmp_path_factory, device):
    """A dihedral scene with radar.polarization = "full" and AWGN, and the four single-channel
    runs of the same scene (same seed)."""
    path = tmp_path_factory.mktemp("full") / "d.stl"
    runs = {}
    for pol in ("full", "HH", "HV", "VH", "VV"):
        sc = scene_for(path, **{"radar.polarization": pol, "radar.n_pulses": 16, "noise.model": "awgn",
                                "noise.snr_db": 10.0})
        runs[pol] = pipeline.simulate(sc, device=device)
    return runs


def test_full_polarization_simulates_the_four_channels(full_runs):
    sim = full_runs["full"]
    clean, noisy = sim.channels_clean, sim.channels_noisy
    assert list(clean) == list(noisy) == ["hh", "hv", "vh", "vv"]
    # the primary echo is HH: the same as the HH run, noise and all
    assert clean["hh"] is sim.clean and noisy["hh"] is sim.noisy
    np.testing.assert_array_equal(sim.noisy, full_runs["HH"].noisy)
    for ch in ("HH", "HV", "VH", "VV"):  # one trace, every channel exactly the single-channel run's
        one = full_runs[ch]
        np.testing.assert_array_equal(sim.sbr.channels[ch], one.sbr.amplitudes)
        np.testing.assert_array_equal(clean[ch.lower()], one.clean)
        assert noisy[ch.lower()].shape == one.clean.shape and noisy[ch.lower()].dtype == one.clean.dtype
    # the fold: VV is HH turned by 180° (the two-bounce centres and the whole echo)
    two = sim.sbr.bounces == 2
    hh, vv = (sim.sbr.channels[c][:, two].sum(axis=1) for c in ("HH", "VV"))
    np.testing.assert_allclose(vv / hh, -1, atol=0.05)
    corr = np.vdot(clean["hh"], clean["vv"]) / np.vdot(clean["hh"], clean["hh"])
    assert abs(corr + 1) < 0.05
    # seam angle 0°: HV and VH are small, and equal (reciprocity)
    peak = np.abs(clean["hh"]).max()
    assert np.abs(clean["hv"]).max() < 0.02 * peak and np.abs(clean["vh"]).max() < 0.02 * peak
    np.testing.assert_allclose(clean["hv"], clean["vh"], atol=1e-3 * peak)
    # each channel's noise: HH's power, from its own seed (independent of the others')
    n = {c: noisy[c] - clean[c] for c in noisy}
    p_hh = np.mean(np.abs(n["hh"]) ** 2)
    assert p_hh == pytest.approx(sim.noise_power, rel=0.15)
    for a in ("hv", "vh", "vv"):
        assert np.mean(np.abs(n[a]) ** 2) == pytest.approx(p_hh, rel=0.2)
        for b in ("hh", "hv", "vh", "vv"):
            if a != b:
                assert abs(np.vdot(n[a], n[b])) < 0.2 * p_hh * n[a].size
    seeds = [pipeline.channel_seed(sim.scene.seed, c) for c in ("HH", "HV", "VH", "VV")]
    assert seeds[0] == sim.scene.seed and len(set(seeds)) == 4
    assert "channels" in sim.timings_s


def test_full_polarization_writes_the_four_channels(full_runs, tmp_path, device):
    from clisar.report import report_dict, report_markdown, write_outputs

    sim = full_runs["full"]
    res = pipeline.RunResult(simulation=sim, methods=pipeline.image(sim, device=device), timings_s={})
    write_outputs(res, tmp_path / "run", figures=False)
    with np.load(tmp_path / "run" / "data.npz", allow_pickle=False) as f:
        for ch in ("hh", "hv", "vh", "vv"):
            np.testing.assert_array_equal(f[f"echo_{ch}"], sim.channels_noisy[ch])
            np.testing.assert_array_equal(f[f"echo_{ch}_clean"], sim.channels_clean[ch])
        np.testing.assert_array_equal(f["echo_noisy"], f["echo_hh"])
    import scipy.io

    mat = scipy.io.loadmat(tmp_path / "run" / "data.mat")
    np.testing.assert_array_equal(mat["echo_vh"], sim.channels_noisy["vh"])
    if importlib.util.find_spec("xarray") is not None:  # data.nc's variables
        ds = sim.to_xarray()
        assert ds["echo_hv"].dims == ("frequency", "pulse") and "HV channel" in ds["echo_hv"].attrs["long_name"]
        np.testing.assert_array_equal(ds["echo_vv_clean"].values, sim.channels_clean["vv"])
    assert "full: the four channels" in report_markdown(json.loads(json.dumps(report_dict(res))))
    single = full_runs["VV"].arrays()
    assert not any(k.startswith(("echo_hh", "echo_vv")) for k in single)


def test_full_polarization_of_a_tilted_dihedral_is_reciprocal(device):
    """The fold tilted 30° about the line of sight: HV is strong, and HV = VH; one trace of
    "full" gives each channel of the single-channel traces."""
    mesh = dihedral_mesh(seam=np.zeros(3))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(math.radians(30), [0, 1, 0]))
    body = clisar.Target.from_mesh(mesh, origin="file")
    ang = np.deg2rad(np.linspace(-1, 1, 3))
    d = np.stack([np.sin(ang), -np.cos(ang), 0 * ang], axis=1)
    h = np.cross([0, 0, 1.0], d)
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    kw = dict(cell_m=0.05, step_rad=1e-9, device=device, rays_per_wavelength=12)
    full = sbr_centres(body, d, h, 10e9, polarization="full", **kw)
    assert list(full.channels) == ["HH", "HV", "VH", "VV"] and full.amplitudes is full.channels["HH"]
    hv, vh = (_band_total(dataclasses.replace(full, amplitudes=full.channels[c]), d, 10e9) for c in ("HV", "VH"))
    hh = _band_total(full, d, 10e9)
    assert np.min(np.abs(hv)) > 0.5 * np.max(np.abs(hh))
    np.testing.assert_allclose(vh, hv, rtol=0.01)  # (the tracer's discretisation: 6·10⁻⁴ measured)
    one = sbr_centres(body, d, h, 10e9, polarization="VH", **kw)
    np.testing.assert_array_equal(full.channels["VH"], one.amplitudes)
    assert one.channels is None


@pytest.fixture(scope="module")
def channels_run(tmp_path_factory, device):
    """The full-polarisation dihedral imaged on HH and VV by rd and omp."""
    sc = scene_for(tmp_path_factory.mktemp("channels") / "d.stl", **{
        "radar.polarization": "full", "radar.n_pulses": 32, "imaging.channels": ["hh", "vv"],
        "imaging.methods": ["rd", "omp"]})
    return pipeline.run(sc, device=device)


def test_full_polarization_images_each_channel_asked_for(channels_run, device):
    res, sim = channels_run, channels_run.simulation
    assert list(res.methods) == ["rd", "omp", "rd_vv", "omp_vv"]
    assert [m.channel for m in res.methods.values()] == ["hh", "hh", "vv", "vv"]
    for label in ("rd", "omp"):
        hh, vv = np.abs(res.methods[label].result.image), np.abs(res.methods[f"{label}_vv"].result.image)
        # the fold: VV is HH turned by 180°, the same peak in the same cell
        assert np.unravel_index(np.argmax(vv), vv.shape) == np.unravel_index(np.argmax(hh), hh.shape)
        assert vv.max() == pytest.approx(hh.max(), rel=0.1)
        # the VV result is the method on echo_vv (its reference on echo_vv_clean), scored against it
        settings = sim.scene.imaging.settings(label)
        alone = clisar.reconstruct(sim.channels_noisy["vv"], sim.mask, geometry=sim.geometry, device=device, **settings)
        np.testing.assert_array_equal(res.methods[f"{label}_vv"].result.image, alone.image)
        full = np.ones(sim.mask.shape, bool)
        ref = clisar.reconstruct(sim.channels_clean["vv"], full, geometry=sim.geometry, device=device, **settings)
        np.testing.assert_array_equal(res.methods[f"{label}_vv"].reference.image, ref.image)
        m = res.methods[f"{label}_vv"].metrics
        assert m["nmse_db"] == pytest.approx(pipeline.score(alone.image, reference=ref.image)["nmse_db"])
        truth = sim.channels_truth["vv"]
        assert m["nmse_truth_db"] == pytest.approx(pipeline.score(alone.image, truth=truth)["nmse_truth_db"])
    # VV's truth map: the same cells as HH's (|VV| = |HH| at the fold)
    np.testing.assert_allclose(sim.channels_truth["vv"], sim.truth, rtol=0.1, atol=0.1 * sim.truth.max())


def test_each_channel_is_named_in_the_report_and_the_data_files(channels_run, tmp_path):
    from clisar.report import report_dict, report_markdown, write_outputs

    write_outputs(channels_run, tmp_path / "run", figures=False)
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert {n: m["channel"] for n, m in report["methods"].items()} == {
        "rd": "hh", "omp": "hh", "rd_vv": "vv", "omp_vv": "vv"}
    assert "| rd_vv |" in report_markdown(json.loads(json.dumps(report_dict(channels_run))))
    with np.load(tmp_path / "run" / "data.npz", allow_pickle=False) as f:
        for name, m in channels_run.methods.items():
            np.testing.assert_array_equal(f[f"image_{name}"], m.result.image)
            np.testing.assert_array_equal(f[f"reference_{name}"], m.reference.image)


@pytest.mark.parametrize("changes, match", [
    ({"imaging.channels": ["vv"]}, "imaging.channels: radar.polarization = 'HH' makes the one channel 'hh'; 'vv'"),
    ({"radar.polarization": "VV", "imaging.channels": ["hh", "vv"]}, "imaging.channels: .*'hh' needs"),
    ({"radar.polarization": "full", "imaging.channels": ["hh", "xx"]}, "imaging.channels: expected one of"),
    ({"radar.polarization": "full", "imaging.channels": []}, "imaging.channels: expected at least one"),
    ({"radar.polarization": "full", "imaging.channels": ["vv", "vv"]}, "imaging.channels: each channel at most once"),
])
def test_bad_channels_are_refused_by_name(tmp_path, changes, match):
    with pytest.raises(SceneError, match=match):
        scene_for(tmp_path / "d.stl", **changes)
