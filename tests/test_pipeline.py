"""End to end: the default scene at reduced size, outputs, CLI, and point targets on the cells
the geometry predicts."""

import json
import math

import numpy as np
import pytest
import scipy.io
import trimesh

import clisar
from clisar import cli
from clisar.noise import class_a_noise
from clisar.pipeline import image, run, simulate
from clisar.report import write_outputs
from clisar.scene import DEFAULT_SCENE

# the default scene with a quarter of the samples: same pass, resolution cells twice as large
SMALL = DEFAULT_SCENE.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.25e9,
                                 "radar.prf_hz": 20.0, "imaging.omp.max_iter": 60})


@pytest.fixture(scope="module")
def small_run(device):
    return run(SMALL, device=device)


def test_simulation_stages(small_run, device):
    sim = small_run.simulation
    m, n = 64, 64
    assert sim.clean.shape == sim.mask.shape == sim.noisy.shape == sim.truth.shape == (m, n)
    observed = sim.mask.any(axis=0)
    assert observed.sum() == round(0.4 * n)  # 60 % of pulses missing, exactly
    assert np.all(sim.noisy[:, ~observed] == 0)  # noise only on observed samples
    # the noise: Class A of the power the SNR sets, drawn from the scene's seed (exactly)
    nz = SMALL.noise
    ps = np.mean(np.abs(sim.clean[sim.mask].astype(np.complex128)) ** 2)
    assert sim.noise_power == pytest.approx(ps / 10 ** (nz.snr_db / 10), rel=1e-12)
    noise = class_a_noise((m, n), nz.A, nz.gamma, sim.noise_power, seed=SMALL.seed, device=device)
    np.testing.assert_array_equal(sim.noisy[sim.mask], (sim.clean + noise)[sim.mask])
    assert sim.truth.sum() > 0 and sim.scatterers.offsets_m.shape[0] > 100
    assert sim.geometry.elevation_deg.min() > 60  # the culminating ISS pass
    assert sim.pass_track is not None and sim.pass_track[1].max() >= sim.geometry.elevation_deg.max() - 0.1


def _gain_corrected_nmse_db(image, ref):
    a, b = (np.abs(np.asarray(v).astype(np.complex128)).ravel() for v in (image, ref))
    g = a @ b / (a @ a)
    return 10 * math.log10(np.sum((g * a - b) ** 2) / np.sum(b**2))


def test_every_method_scored(small_run):
    assert list(small_run.methods) == ["rd", "omp", "admm", "iadmm", "iadmm_lad"]
    truth = small_run.simulation.truth
    for name, m in small_run.methods.items():
        x = m.metrics
        for key in ("entropy", "contrast", "nmse_db", "tbr_db", "runtime_s", "setup_s", "iterations", "lam"):
            assert key in x and np.isfinite(x[key]), (name, key)
        # setup (builds, first launches, plans) is part of both reconstructions' wall time
        assert 0 <= x["setup_s"] <= x["runtime_s"] + m.reference.runtime_s
        assert m.result.image.shape == (64, 64)
        # the scores are the documented quantities, recomputed here in float64
        i = np.abs(m.result.image.astype(np.complex128)) ** 2
        p = i[i > 0] / i.sum()
        assert x["entropy"] == pytest.approx(-np.sum(p * np.log(p)), rel=1e-12), name
        assert x["contrast"] == pytest.approx(i.std() / i.mean(), rel=1e-12), name
        assert x["nmse_db"] == pytest.approx(_gain_corrected_nmse_db(m.result.image, m.reference.image), abs=1e-12), name
        assert x["nmse_truth_db"] == pytest.approx(_gain_corrected_nmse_db(m.result.image, truth), abs=1e-12), name
        assert x["iterations"] == m.result.iterations and x["lam"] == m.result.lam, name
        # detection: the scene's CFAR on the image, scored against the truth map
        assert 0 <= x["pd"] <= 1 and type(x["false_alarms"]) is int and x["false_alarms"] >= 0, name
        im = SMALL.imaging
        found = clisar.cfar_detect(m.result.image, im.cfar_pfa, guard=im.cfar_guard, train=im.cfar_train)
        want = clisar.detection_scores(found, truth)
        assert (x["pd"], x["false_alarms"]) == (want.pd, want.false_alarms), name
        # the extended satellite has no isolated scatterer: no impulse response, NaN means
        assert m.impulse_response == [] and all(math.isnan(x[k]) for k in ("irw_range_m", "pslr_db", "islr_db")), name
    assert small_run.methods["iadmm_lad"].result.loss == "lad" and small_run.methods["iadmm"].result.loss == "l2"
    assert small_run.methods["iadmm"].result.lam_rule == "auto" and small_run.methods["omp"].result.lam_rule == "auto"


def test_outputs_present_and_loadable(small_run, tmp_path, device):
    files = write_outputs(small_run, tmp_path / "out", device_description=device.info.describe())
    out = tmp_path / "out"
    for name in ("report.json", "report.md", "scene.toml", "data.npz", "data.mat", "comparison.png",
                 "image_iadmm.png", "range_profiles.png", "convergence.png", "sky_track.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    report = json.loads((out / "report.json").read_text())
    for name in ("rd", "omp", "admm", "iadmm", "iadmm_lad"):
        assert {"entropy", "contrast", "nmse_db", "tbr_db", "runtime_s", "iterations"} <= set(report["methods"][name])
    assert report["methods"]["iadmm_lad"]["loss"] == "lad" and report["methods"]["iadmm"]["lam_rule"] == "auto"
    assert "iadmm_lad" in (out / "report.md").read_text() and (out / "image_iadmm_lad.png").is_file()
    # pd and false alarms in every row, the CFAR's settings once, and the same in report.md's table
    assert report["detection"] | {"truth_targets": 0} == {
        "detector": "cell-averaging CFAR on |X|^2 (square law)", "pfa": 1e-4, "guard_cells": 2, "train_cells": 4,
        "edges": "truncate", "association_radius_cells": 1, "truth_targets": 0}
    assert report["detection"]["truth_targets"] == len(clisar.truth_targets(small_run.simulation.truth)) > 0
    assert report["point_targets"]["targets"] == []
    md = (out / "report.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| method | loss |"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    assert "Pd" in cols and "false alarms" in cols
    for name, row in report["methods"].items():
        assert isinstance(row["pd"], float) and math.isfinite(row["pd"]) and isinstance(row["false_alarms"], int), name
        assert row["impulse_response"] == [] and row["irw_range_m"] == "nan", name
        cells = [c.strip() for c in next(line for line in md.splitlines() if line.startswith(f"| {name} |")).strip("|").split("|")]
        assert cells[cols.index("Pd")] == f"{row['pd']:.2f}" and cells[cols.index("false alarms")] == str(row["false_alarms"])
    assert "no truth scatterer is isolated" in md
    with np.load(out / "data.npz", allow_pickle=False) as data:
        assert data["echo_noisy"].shape == (64, 64) and data["image_iadmm"].shape == (64, 64)
        np.testing.assert_array_equal(data["mask"], small_run.simulation.mask)
    mat = scipy.io.loadmat(out / "data.mat")
    assert mat["echo_clean"].shape == (64, 64) and "metadata" in mat
    # the resolved scene reproduces the run
    from clisar.scene import load_scene

    assert load_scene(out / "scene.toml") == SMALL
    # an existing non-empty folder is not overwritten without force
    with pytest.raises(Exception, match="not empty"):
        write_outputs(small_run, out)
    assert len(files) >= 10


def test_cli_run_and_errors(tmp_path, capsys, device):
    scene_path = tmp_path / "scene.toml"
    assert cli.main(["scene", "init", str(scene_path)]) == 0
    text = scene_path.read_text().replace("n_freqs = 128", "n_freqs = 32").replace("n_pulses = 128", "n_pulses = 32")
    assert 'methods = ["rd", "omp", "admm", "iadmm", "iadmm_lad"]' in text
    text = text.replace('methods = ["rd", "omp", "admm", "iadmm", "iadmm_lad"]', 'methods = ["rd", "iadmm"]')
    scene_path.write_text(text)
    out = tmp_path / "run"
    assert cli.main(["run", str(scene_path), "--out", str(out), "--device", device.info.index, "--quiet"]) == 0
    assert (out / "report.json").is_file()
    assert cli.main(["run", str(scene_path), "--out", str(out), "--quiet"]) == 2  # not empty, no --force
    assert "not empty" in capsys.readouterr().err
    scene_path.write_text("[radar]\nn_freq = 3\n")
    assert cli.main(["run", str(scene_path), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "radar.n_freq: unknown key; did you mean 'n_freqs'?" in err and "Traceback" not in err
    assert cli.main(["scene", "init", str(tmp_path / "run" / "report.json")]) == 2  # exists, no --force


POINTS = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.0], [-3.6, 2.4, 0.0],
                   [1.2, -0.9, 0.0]])


def _turntable_scene(path):
    trimesh.PointCloud(POINTS).export(path)
    return DEFAULT_SCENE.replace(**{
        "target.orbit": "turntable", "target.model": str(path), "target.origin": "file", "target.scatterers": "vertices",
        "target.visibility": "none", "target.turntable_rate_deg_s": 2.0, "radar.n_freqs": 64, "radar.n_pulses": 64,
        "radar.prf_hz": 40.0, "aperture.pattern": "none", "noise.model": "none", "imaging.methods": ["rd"]})


def _peaks_match(image, range_axis, cross_axis, want_range, want_cross, cell_r, cell_x):
    """Each expected (range, cross-range) has a local maximum within half a cell of it."""
    img = np.abs(image)
    for r0, x0 in zip(want_range, want_cross):
        i = int(np.argmin(np.abs(range_axis - r0)))
        j = int(np.argmin(np.abs(cross_axis - x0)))
        window = img[max(i - 2, 0):i + 3, max(j - 2, 0):j + 3]
        ii, jj = np.unravel_index(np.argmax(window), window.shape)
        pi, pj = max(i - 2, 0) + ii, max(j - 2, 0) + jj
        assert abs(range_axis[pi] - r0) <= 0.5 * cell_r + 1e-9, (r0, range_axis[pi])
        assert abs(cross_axis[pj] - x0) <= 0.5 * cell_x + 1e-9, (x0, cross_axis[pj])
        assert img[pi, pj] > 0.3 * img.max()


#: the isolated points of POINTS on the turntable scene's image (no other within 8 cells)
ISOLATED = [3, 4]


def _check_point_targets(sim, m):
    """Every point is detected and nothing else; the isolated points' impulse responses are those
    of an unweighted, noise-free image, in range along the rows and in cross-range along the
    columns (0.886 of each axis' own cell: 0.375 m and 0.268 m, so a swap shows), and what
    clisar.impulse_response reads there."""
    g = sim.geometry
    assert m.metrics["pd"] == 1.0 and m.metrics["false_alarms"] == 0
    assert [e["scatterer"] for e in m.impulse_response] == ISOLATED
    for e in m.impulse_response:
        k = e["scatterer"]
        assert (e["range_m"], e["cross_range_m"]) == (g.scatterer_range_m[k], g.scatterer_cross_range_m[k])
        assert 0.87 <= e["irw_range_m"] / g.range_pixel_m <= 0.93, e
        assert 0.87 <= e["irw_cross_range_m"] / g.cross_range_pixel_m <= 0.93, e
        assert e["irw_range_ratio"] == pytest.approx(e["irw_range_m"] / g.range_resolution_m, rel=1e-12)
        assert e["irw_cross_range_ratio"] == pytest.approx(e["irw_cross_range_m"] / g.cross_range_resolution_m, rel=1e-12)
        for key in ("pslr_range_db", "pslr_cross_range_db", "pslr_2d_db"):
            assert -14.5 <= e[key] <= -12.5, (key, e)  # −13.26 dB unweighted
        ir = clisar.impulse_response(m.result.image, g.range_axis_m, g.cross_range_axis_m,
                                     (g.scatterer_range_m[k], g.scatterer_cross_range_m[k]), extent_cells=4)
        assert (e["irw_range_m"], e["irw_cross_range_m"], e["islr_range_db"], e["islr_cross_range_db"], e["islr_2d_db"],
                e["position_error_range_m"], e["position_error_cross_range_m"]) == (
            ir.irw_range_m, ir.irw_cross_range_m, ir.islr_range_db, ir.islr_cross_range_db, ir.islr_2d_db,
            *ir.position_error_m)
        assert abs(e["position_error_range_m"]) < 0.2 * g.range_pixel_m
        assert abs(e["position_error_cross_range_m"]) < 0.2 * g.cross_range_pixel_m
    x = m.metrics
    assert x["irw_range_m"] == pytest.approx(np.mean([e["irw_range_m"] for e in m.impulse_response]), rel=1e-12)
    assert x["irw_cross_range_m"] == pytest.approx(np.mean([e["irw_cross_range_m"] for e in m.impulse_response]), rel=1e-12)
    assert x["pslr_db"] == pytest.approx(np.mean([e["pslr_2d_db"] for e in m.impulse_response]), rel=1e-12)
    assert x["islr_db"] == pytest.approx(np.mean([e["islr_2d_db"] for e in m.impulse_response]), rel=1e-12)


def _check_point_target_report(out):
    """report.json lists the measured scatterers once and each method's responses; report.md
    names them."""
    report = json.loads((out / "report.json").read_text())
    pt = report["point_targets"]
    assert [t["scatterer"] for t in pt["targets"]] == ISOLATED and pt["isolation_cells"] == 8
    rows = report["methods"]["rd"]["impulse_response"]
    assert [e["scatterer"] for e in rows] == ISOLATED
    assert report["methods"]["rd"]["irw_range_m"] == pytest.approx(np.mean([e["irw_range_m"] for e in rows]))
    md = (out / "report.md").read_text()
    assert "## Point targets: impulse response" in md
    assert all(f"scatterer {k} at range" in md for k in ISOLATED)
    assert sum(line.startswith("| rd | ") for line in md.splitlines()) == 1 + len(ISOLATED)


def test_turntable_point_targets_land_on_predicted_cells(device, tmp_path):
    """Six points on a turntable, both signs on both image axes: every peak, read off the
    image's own axes (ImagingResult, the geometry, the pipeline, data.mat — one convention), is
    within half a cell of the point's projection."""
    scene = _turntable_scene(tmp_path / "points.ply")
    sim = simulate(scene, device=device)
    g = sim.geometry
    r_want, x_want = g.scatterer_range_m, g.scatterer_cross_range_m
    assert (r_want > 1).any() and (r_want < -1).any() and (x_want > 1).any() and (x_want < -1).any()
    rd = image(sim, ["rd"], device=device)["rd"]
    res = rd.result
    assert res.axis_unit == "m"
    np.testing.assert_array_equal(res.range_axis_m, g.range_axis_m)
    np.testing.assert_array_equal(res.cross_range_axis_m, g.cross_range_axis_m)
    np.testing.assert_array_equal(res.doppler_axis_hz, g.doppler_axis_hz)
    np.testing.assert_array_equal(sim.cross_range_axis_m, g.cross_range_axis_m)
    _peaks_match(res.image, res.range_axis_m, res.cross_range_axis_m, r_want, x_want, g.range_pixel_m, g.cross_range_pixel_m)
    # against the truth map (gain-corrected magnitudes): -3.74 dB measured, what the sidelobes of
    # the off-grid points leave (no noise, nothing missing: only rounding could move it); every
    # point one cell off gives -0.1 to -0.2 dB, a mirrored axis 0 dB
    assert _gain_corrected_nmse_db(res.image, sim.truth) <= -3.5
    x0, x1, r0, r1 = res.extent_m
    assert x0 < g.cross_range_axis_m[0] < g.cross_range_axis_m[-1] < x1 and r0 < g.range_axis_m[0]
    # the truth map's cells are the same cells
    cells = np.argwhere(sim.truth > 0)
    assert len(cells) == len(POINTS)
    _check_point_targets(sim, rd)
    # through the command line and data.mat
    path = tmp_path / "scene.toml"
    from clisar.scene import scene_to_toml

    path.write_text(scene_to_toml(scene))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "run"), "--quiet", "--device", device.info.index]) == 0
    _check_point_target_report(tmp_path / "run")
    mat = scipy.io.loadmat(tmp_path / "run" / "data.mat")
    _peaks_match(mat["image_rd"], mat["range_axis_m"].ravel(), mat["cross_range_axis_m"].ravel(),
                 mat["scatterer_range_m"].ravel(), mat["scatterer_cross_range_m"].ravel(), g.range_pixel_m,
                 g.cross_range_pixel_m)
    # a mirrored axis (what a forward DFT over pulses would need) is refused, not silently accepted
    with pytest.raises(Exception, match="cross_range_axis_m: expected an axis ascending"):
        from clisar import reconstruct

        reconstruct(sim.noisy, sim.mask, method="rd", range_axis_m=g.range_axis_m,
                    cross_range_axis_m=-g.cross_range_axis_m, device=device)


def test_the_default_scene_shows_the_whole_satellite():
    """The demo's pose puts the wings in the image plane: the truth map spans more than 10 m, and
    nothing falls outside the window (no warning)."""
    sim = simulate(DEFAULT_SCENE)
    rows, cols = np.nonzero(sim.truth)
    g = sim.geometry
    spans = (np.ptp(g.range_axis_m[rows]), np.ptp(g.cross_range_axis_m[cols]))
    assert max(spans) >= 10.0, spans
    assert sim.truth_dropped == 0 and not any("window" in w for w in sim.warnings)
    assert not sim.warnings, sim.warnings


def test_scatterers_outside_the_window_warn(device):
    """A 48-cell range window (7.2 m) and a few pulses per second: the 13.6 m satellite wraps in
    both range and cross-range; the warning counts the scatterers and names the keys."""
    scene = SMALL.replace(**{"radar.n_freqs": 48, "radar.bandwidth_hz": 1.0e9, "radar.prf_hz": 8.0,
                             "radar.n_pulses": 32, "target.orientation_deg": [90.0, 0.0, 90.0],
                             "imaging.methods": ["rd"]})
    sim = simulate(scene, device=device)
    text = " ".join(sim.warnings)
    assert "outside the unambiguous range window" in text and "radar.n_freqs" in text
    assert sim.truth_dropped > 0 and f"{sim.truth_dropped}" in text or "scatterers lie outside" in text


#: the scene of the paper experiments (bench/paper.py): the default pass and conditions, 500 MHz at
#: 40 Hz, the built-in satellite's wings along the orbit normal (edge-on)
PAPER = DEFAULT_SCENE.replace(**{"radar.bandwidth_hz": 0.5e9, "radar.prf_hz": 40.0, "target.orientation_deg": [0.0, 0.0, 0.0]})


@pytest.mark.parametrize("which", ["default", "paper"])
def test_iadmm_beats_admm_on_the_default_scene(device, which):
    """The paper's claim under its conditions (60 % missing, Class A at -10 dB), with the default
    λ rule: the adaptive penalty reaches admm's minimiser (same NMSE) in fewer iterations, and
    the LAD loss, which the impulses cannot pull, beats both against the truth map and rd — on the
    default scene (wings in the image plane) and on the paper scene (the bus and dish only)."""
    scene = DEFAULT_SCENE if which == "default" else PAPER
    result = run(scene.replace(**{"imaging.methods": ["rd", "admm", "iadmm", "iadmm_lad"]}), device=device)
    m = {k: v.metrics for k, v in result.methods.items()}
    assert m["admm"]["converged"] and m["iadmm"]["converged"] and m["iadmm_lad"]["converged"]
    assert abs(m["iadmm"]["nmse_db"] - m["admm"]["nmse_db"]) <= 0.02
    assert m["iadmm"]["nmse_db"] <= m["rd"]["nmse_db"]
    assert m["iadmm"]["iterations"] <= 0.8 * m["admm"]["iterations"]
    gain, floor = (1.5, -3.3) if which == "default" else (2.0, -4.0)
    assert m["iadmm_lad"]["nmse_truth_db"] <= m["iadmm"]["nmse_truth_db"] - gain
    assert m["iadmm_lad"]["nmse_truth_db"] <= floor


@pytest.mark.large
def test_full_size_demo(tmp_path, device):
    assert cli.main(["demo", "--out", str(tmp_path / "demo"), "--device", device.info.index, "--quiet"]) == 0
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert set(report["methods"]) == {"rd", "omp", "admm", "iadmm", "iadmm_lad"}


def test_a_copied_output_folder_reruns_anywhere(device, tmp_path, monkeypatch):
    """The run's scene.toml names its mesh relative to itself (a copy with its SHA-256 beside
    it): the folder, copied elsewhere after the original mesh is gone and read from another
    working directory, re-runs to the same image; an edited mesh copy is refused by its key."""
    import shutil

    from clisar.scene import SceneError, load_scene

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    scene = _turntable_scene(work / "points.ply").replace(**{"target.model": "points.ply"})  # relative to the cwd
    first = run(scene, device=device)
    files = write_outputs(first, tmp_path / "out", figures=False)
    assert "points.ply" in files
    shutil.copytree(tmp_path / "out", tmp_path / "copy")
    shutil.rmtree(work)
    monkeypatch.chdir(tmp_path)
    again = load_scene(tmp_path / "copy" / "scene.toml")
    assert again.target.model == str(tmp_path / "copy" / "points.ply") and len(again.target.model_sha256) == 64
    second = run(again, device=device)
    np.testing.assert_array_equal(second.methods["rd"].result.image, first.methods["rd"].result.image)
    with open(tmp_path / "copy" / "points.ply", "ab") as fh:
        fh.write(b"\n")
    with pytest.raises(SceneError, match=r"target.model_sha256: .*points.ply.* \(the mesh changed"):
        load_scene(tmp_path / "copy" / "scene.toml")


def test_results_print_compactly(small_run):
    """A result at the prompt is one readable line (shapes and scores), not its arrays."""
    text = repr(small_run)
    assert len(text) < 400 and "rd, omp, admm, iadmm, iadmm_lad" in text and "64 frequencies × 64 pulses" in text
    m = small_run.methods["iadmm"]
    assert repr(m).startswith("<MethodResult iadmm: entropy ") and len(repr(m)) < 200
    res = repr(m.result)
    assert res.startswith("<ImagingResult iadmm (l2) complex64[64×64]") and len(res) < 300
    with pytest.warns(DeprecationWarning, match="runtime_s"):
        assert m.result.elapsed_s == m.result.runtime_s
