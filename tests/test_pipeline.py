"""End to end: the default scene at reduced size, outputs, CLI, and point targets on the cells
the geometry predicts."""

import json

import numpy as np
import pytest
import scipy.io
import trimesh

from clisar import cli
from clisar.pipeline import image, run, simulate
from clisar.report import write_outputs
from clisar.scene import DEFAULT_SCENE

# the default scene with a quarter of the samples: same pass, resolution cells twice as large
SMALL = DEFAULT_SCENE.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.25e9,
                                 "radar.prf_hz": 20.0, "imaging.omp.max_iter": 60})


@pytest.fixture(scope="module")
def small_run(device):
    return run(SMALL, device=device)


def test_simulation_stages(small_run):
    sim = small_run.simulation
    m, n = 64, 64
    assert sim.clean.shape == sim.mask.shape == sim.noisy.shape == sim.truth.shape == (m, n)
    observed = sim.mask.any(axis=0)
    assert observed.sum() == round(0.4 * n)  # 60 % of pulses missing, exactly
    assert np.all(sim.noisy[:, ~observed] == 0)  # noise only on observed samples
    assert np.all(np.isfinite(sim.noisy))
    assert sim.truth.sum() > 0 and sim.scatterers.offsets_m.shape[0] > 100
    assert sim.geometry.elevation_deg.min() > 60  # the culminating ISS pass
    assert sim.pass_track is not None and sim.pass_track[1].max() >= sim.geometry.elevation_deg.max() - 0.1


def test_every_method_scored(small_run):
    assert list(small_run.methods) == ["rd", "omp", "admm", "iadmm", "iadmm_lad"]
    for name, m in small_run.methods.items():
        x = m.metrics
        for key in ("entropy", "contrast", "nmse_db", "tbr_db", "runtime_s", "iterations", "lam"):
            assert key in x and np.isfinite(x[key]), (name, key)
        assert m.result.image.shape == (64, 64)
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


def test_turntable_point_targets_land_on_predicted_cells(device, tmp_path):
    """Three points on a turntable: each range-Doppler peak is on the cell the geometry predicts."""
    points = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0]])
    path = tmp_path / "points.ply"
    trimesh.PointCloud(points).export(path)
    scene = DEFAULT_SCENE.replace(**{
        "target.orbit": "turntable", "target.model": str(path), "target.origin": "file", "target.scatterers": "vertices",
        "target.visibility": "none", "target.turntable_rate_deg_s": 2.0, "radar.n_freqs": 64, "radar.n_pulses": 64,
        "radar.prf_hz": 40.0, "aperture.pattern": "none", "noise.model": "none", "imaging.methods": ["rd"]})
    sim = simulate(scene, device=device)
    img = np.abs(image(sim, ["rd"], device=device)["rd"].result.image)
    truth_cells = np.argwhere(sim.truth > 0)
    assert len(truth_cells) == 3
    for r, c in truth_cells:
        window = img[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3]
        # the local maximum is the predicted cell, and it is a real peak of the image
        assert img[r, c] == window.max()
        assert img[r, c] > 0.5 * img.max()


def test_iadmm_beats_admm_on_the_default_scene(device):
    """The paper's claim on the default scene (60 % missing, Class A at -10 dB), with the default
    λ rule: the adaptive penalty reaches admm's minimiser (same NMSE) in fewer iterations, and
    the LAD loss, which the impulses cannot pull, beats both against the truth map and rd."""
    result = run(DEFAULT_SCENE.replace(**{"imaging.methods": ["rd", "admm", "iadmm", "iadmm_lad"]}), device=device)
    m = {k: v.metrics for k, v in result.methods.items()}
    assert m["admm"]["converged"] and m["iadmm"]["converged"] and m["iadmm_lad"]["converged"]
    assert abs(m["iadmm"]["nmse_db"] - m["admm"]["nmse_db"]) <= 0.02
    assert m["iadmm"]["nmse_db"] <= m["rd"]["nmse_db"]
    assert m["iadmm"]["iterations"] <= 0.8 * m["admm"]["iterations"]
    assert m["iadmm_lad"]["nmse_truth_db"] <= m["iadmm"]["nmse_truth_db"] - 2.0
    assert m["iadmm_lad"]["nmse_truth_db"] <= -4.0


@pytest.mark.large
def test_full_size_demo(tmp_path, device):
    assert cli.main(["demo", "--out", str(tmp_path / "demo"), "--device", device.info.index, "--quiet"]) == 0
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert set(report["methods"]) == {"rd", "omp", "admm", "iadmm", "iadmm_lad"}
