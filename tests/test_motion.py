"""Imperfect motion knowledge: the error models against independent constructions, their
statistics, the [motion] table's checks, and what a scene without errors keeps."""

import dataclasses

import numpy as np
import pytest

import clisar
from clisar import motion as M
from clisar.scene import DEFAULT_SCENE, SceneError


def test_the_residual_range_is_compensation_with_the_predicted_range():
    """S·exp(−j4πfΔr/c) is the echo compensated with R_ref − Δr instead of R_ref (phase_sum with
    another reference range), at W band and LEO ranges."""
    rng = np.random.default_rng(0)
    n, k = 16, 5
    ref = 5e5 + 10.0 * np.arange(n)
    ranges = ref[:, None] + rng.uniform(-5, 5, (n, k))
    freqs = 92e9 + 8e9 * np.arange(64) / 64
    amps = rng.uniform(0.5, 1.5, k)
    dr = rng.uniform(-3, 3, n)
    true = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, precision="double")
    want = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref - dr, precision="double")
    got = M.apply_motion_errors(true, freqs, dr, np.zeros(n))
    assert np.abs(got - want).max() <= 1e-6 * np.abs(want).max()
    phase = rng.uniform(-3, 3, n)
    both = M.apply_motion_errors(true, freqs, dr, phase)
    np.testing.assert_allclose(both, want * np.exp(1j * phase)[None, :], atol=1e-6 * np.abs(want).max())


def test_jitter_and_phase_noise_have_the_stated_statistics():
    rng = np.random.default_rng(1)
    prf, tau = 100.0, 0.05
    x = M.range_jitter_m(200_000, prf, 0.3, tau, rng)
    assert abs(x.std() - 0.3) < 0.01
    rho = np.corrcoef(x[1:], x[:-1])[0, 1]
    assert abs(rho - np.exp(-1 / (prf * tau))) < 0.01
    white = M.range_jitter_m(200_000, prf, 0.3, 0.0, rng)
    assert abs(np.corrcoef(white[1:], white[:-1])[0, 1]) < 0.01
    for exponent in (0.0, 2.0):
        p = M.phase_noise_rad(4096, 1.0, exponent, np.random.default_rng(2))
        assert np.sqrt(np.mean(p ** 2)) == pytest.approx(1.0) and abs(p.mean()) < 1e-12
        f = np.fft.rfftfreq(p.size)[1:]
        psd = np.abs(np.fft.rfft(p))[1:] ** 2
        slope = np.polyfit(np.log(f), np.log(psd), 1)[0]
        assert abs(slope + exponent) < 0.3, (exponent, slope)


@pytest.fixture(scope="module")
def iss():
    from clisar.pipeline import _satellite, simulate

    sim = simulate(DEFAULT_SCENE.replace(**{"noise.model": "none", "aperture.pattern": "none"}))
    sat = _satellite(DEFAULT_SCENE)
    return sim, sat


def test_an_along_track_error_is_a_timing_error_of_the_pass(iss):
    """1 km along track: the residual range matches compensating with the orbit propagated 1 km
    of flight later (SGP4 at t + δt, δt = 1 km / |v|) to 1 % of its swing; a predicted TLE
    identical to the true one leaves no residual."""
    sim, sat = iss
    g = sim.geometry
    st = sat.propagate_jd(g.jd, g.fr)
    pos, vel = st.position_km * 1e3, st.velocity_km_s * 1e3
    err = M.MotionErrors(along_track_error_m=1000.0)
    h = M.motion_history(g, err, predicted_los_m=M.state_perturbation_los_m(g, pos, vel, err))
    c = int(np.argmin(np.abs(g.slow_time_s)))
    dt = 1000.0 / np.linalg.norm(vel[c])
    later = sat.propagate_jd(g.jd, g.fr + dt / 86400.0).position_km * 1e3
    site = pos - g.los_m
    d = np.linalg.norm(g.los_m, axis=1) - np.linalg.norm(later - site, axis=1)
    d -= d[c]
    assert np.ptp(h.prediction_range_m) > 10.0  # tens of metres of walk over the CPI
    assert np.abs(h.prediction_range_m - d).max() <= 0.01 * np.ptp(d)
    same = M.predicted_tle_los_m(g, pos, sat)
    assert np.abs(M.motion_history(g, M.MotionErrors(), predicted_los_m=same).residual_range_m).max() < 1e-6


def test_histories_are_reproducible_by_seed(iss):
    sim, _ = iss
    err = M.MotionErrors(range_jitter_m=0.05, range_jitter_correlation_s=0.1, phase_noise_rms_rad=0.5,
                         quadratic_phase_rad=2.0, cubic_phase_rad=-1.0, range_drift_m=(0.1, 0.02))
    a = M.motion_history(sim.geometry, err, seed=3)
    b = M.motion_history(sim.geometry, err, seed=3)
    c = M.motion_history(sim.geometry, err, seed=4)
    np.testing.assert_array_equal(a.residual_range_m, b.residual_range_m)
    np.testing.assert_array_equal(a.phase_rad, b.phase_rad)
    assert not np.array_equal(a.jitter_range_m, c.jitter_range_m)
    tau = sim.geometry.slow_time_s / (0.5 * np.ptp(sim.geometry.slow_time_s))
    np.testing.assert_allclose(a.drift_range_m, 0.1 * tau + 0.02 * tau ** 2)
    assert a.phase_rad[-1] - a.phase_rad[0] != 0


def test_a_scene_without_errors_is_untouched_and_one_with_them_carries_them():
    """All-zero [motion]: the same noisy echo as no table, no history. With errors: the noisy echo
    is the error-free one times the residual, and clean stays the error-free reference."""
    from clisar.pipeline import simulate

    base = DEFAULT_SCENE.replace(**{"radar.n_freqs": 32, "radar.n_pulses": 32, "radar.bandwidth_hz": 0.1e9})
    a = simulate(base)
    b = simulate(base.replace(**{"motion.quadratic_phase_rad": 0.0}))
    assert a.motion is None and b.motion is None
    np.testing.assert_array_equal(a.noisy, b.noisy)
    c = simulate(base.replace(**{"noise.model": "none", "motion.quadratic_phase_rad": 3.0,
                                 "motion.range_jitter_m": 0.01}))
    assert c.motion is not None and np.abs(c.motion.phase_rad).max() == pytest.approx(3.0, rel=1e-6)
    np.testing.assert_array_equal(c.clean, a.clean)
    want = np.where(c.mask, M.apply_motion_errors(a.clean, c.freqs_hz, c.motion.residual_range_m, c.motion.phase_rad), 0)
    np.testing.assert_allclose(c.noisy, want, atol=1e-5 * np.abs(want).max())


OTHER_TLE = """HST
1 20580U 90037B   25028.50000000  .00001000  00000-0  50000-4 0  9993
2 20580  28.4700 100.0000 0002500 300.0000  60.0000 15.09000000    05"""


def test_bad_motion_inputs_are_refused_by_key(tmp_path):
    from clisar.pipeline import simulate

    with pytest.raises(SceneError, match=r"motion.predicted_tle: a TLE of satellite 20580 \(HST\), but the target is 25544"):
        DEFAULT_SCENE.replace(**{"motion.predicted_tle": _fix_checksums(OTHER_TLE)})
    with pytest.raises(SceneError, match=r"motion.velocity_error_m_s: expected 3 values"):
        DEFAULT_SCENE.replace(**{"motion.velocity_error_m_s": [1.0, 2.0]})
    with pytest.raises(SceneError, match=r"motion.along_track_error_m: orbit-prediction errors need an orbit"):
        DEFAULT_SCENE.replace(**{"target.orbit": "turntable", "motion.along_track_error_m": 10.0})
    with pytest.raises(SceneError, match=r"motion.predicted_tle: the predicted orbit is either a second TLE or state errors"):
        DEFAULT_SCENE.replace(**{"motion.predicted_tle": DEFAULT_SCENE.target.tle, "motion.radial_error_m": 5.0})
    with pytest.raises(SceneError, match=r"motion.predicted_tle_file: '.*nope.tle' is not a readable file"):
        DEFAULT_SCENE.replace(**{"motion.predicted_tle_file": str(tmp_path / "nope.tle")})
    far = DEFAULT_SCENE.replace(**{"motion.along_track_error_m": 20000.0})
    with pytest.raises(SceneError, match=r"motion.along_track_error_m .*: the residual range reaches .* leaves the range window"):
        simulate(far)
    with pytest.raises(SceneError, match=r"motion.range_drift_m: the residual range reaches"):
        simulate(DEFAULT_SCENE.replace(**{"motion.range_drift_m": [100.0]}))


def _fix_checksums(text: str) -> str:
    lines = text.strip().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        body = line[:68]
        s = sum(int(ch) if ch.isdigit() else (1 if ch == "-" else 0) for ch in body) % 10
        out.append(body + str(s))
    return "\n".join(out)


def test_the_motion_table_round_trips_and_the_errors_match(tmp_path):
    from clisar.scene import load_scene, scene_to_toml

    s = DEFAULT_SCENE.replace(**{"motion.along_track_error_m": 100.0, "motion.velocity_error_m_s": [0.1, 0.0, -0.2],
                                 "motion.phase_noise_rms_rad": 0.5, "motion.phase_noise_exponent": 2.0,
                                 "imaging.autofocus": "entropy", "imaging.range_alignment": "correlation"})
    path = tmp_path / "s.toml"
    path.write_text(scene_to_toml(s))
    back = load_scene(path)
    assert back.motion == s.motion and back.imaging.autofocus == "entropy"
    e = back.motion.errors()
    assert dataclasses.asdict(e)["velocity_error_m_s"] == (0.1, 0.0, -0.2) and e.active
    assert back.imaging.settings("iadmm")["autofocus"] == "entropy"
    joint = s.replace(**{"imaging.autofocus": "joint"}).imaging
    assert joint.settings("iadmm")["autofocus"] == "joint" and joint.settings("rd")["autofocus"] == "entropy"
    assert joint.entropy_order == "auto" and "entropy_order" not in joint.settings("iadmm")  # reconstruct's own
    renyi = s.replace(**{"imaging.entropy_order": 0.75}).imaging
    assert renyi.settings("rd")["entropy_order"] == 0.75
    assert s.replace(**{"imaging.entropy_order": 1}).imaging.settings("rd")["entropy_order"] == 1.0
    with pytest.raises(SceneError, match="imaging.entropy_order.*'shannon'"):
        s.replace(**{"imaging.entropy_order": "shannon"})
    assert "entropy_order" not in s.replace(**{"imaging.entropy_order": 0.75, "imaging.autofocus": "pga"}).imaging.settings("rd")
    with pytest.raises(SceneError, match="imaging.entropy_order"):
        s.replace(**{"imaging.entropy_order": 0.0})


def test_a_run_with_errors_and_autofocus_writes_the_estimates_and_their_scores(tmp_path, device):
    """A scene with phase errors and minimum-entropy autofocus on a full aperture, where the
    order "auto" is the Rényi order 0.75: the outputs carry the true residual and the estimate,
    the report scores both with and without the estimation and names the order, and the
    phase-history figure is drawn."""
    import json

    from clisar.pipeline import run
    from clisar.report import write_outputs

    scene = DEFAULT_SCENE.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.25e9,
                                     "radar.prf_hz": 20.0, "aperture.pattern": "none", "noise.snr_db": 10.0,
                                     "imaging.methods": ["rd"], "motion.phase_noise_rms_rad": 0.5,
                                     "motion.quadratic_phase_rad": 3.0, "imaging.autofocus": "entropy"})
    result = run(scene, device=device)
    write_outputs(result, tmp_path / "out", figures=True)
    out = tmp_path / "out"
    m = json.loads((out / "report.json").read_text())["methods"]["rd"]
    assert m["autofocus"] == "entropy" and m["entropy_order"] == 0.75 and m["autofocus_image"] == "rd"
    assert m["entropy"] < m["entropy_uncorrected"] and m["phase_error_rms_rad"] < 0.3
    assert "entropy (α = 0.75)" in (out / "report.md").read_text()
    assert (out / "phase_history.png").stat().st_size > 0
    with np.load(out / "data.npz", allow_pickle=False) as data:
        assert data["motion_phase_rad"].shape == data["phase_estimate_rd"].shape == (64,)
