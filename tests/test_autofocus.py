"""Range alignment and phase autofocus: the device against the NumPy twins, recovery of known
errors, focus regained on the built-in satellite, joint sparse estimation on a sparse aperture,
the result's fields and the argument checks."""

import math

import numpy as np
import pytest

import clisar
from clisar import motion as M
from clisar.errors import ClisarValueError
from clisar.imaging import autofocus as AF

POINTS = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.0], [-3.6, 2.4, 0.0],
                   [1.2, -4.5, 0.0]])


def _points(err):
    m = n = 64
    freqs = 10e9 - 0.2e9 + 0.4e9 * np.arange(m) / m
    geom = clisar.turntable_poses(freqs, prf_hz=20.0, n_pulses=n, rotation_rate_rad_s=np.deg2rad(1.0),
                                  offsets_m=POINTS, warn_migration=False)
    echo = clisar.echo_from_poses(POINTS, np.ones(len(POINTS)), freqs, geom.los_m, geom.rotations, precision="double")
    hist = M.motion_history(geom, err, seed=5)
    bad = M.apply_motion_errors(echo, freqs, hist.residual_range_m, hist.phase_rad)
    return geom, echo, bad, hist


@pytest.fixture(scope="module")
def points():
    """Point targets on a slow turntable (no migration), with 1 rad of white phase noise plus a
    2π quadratic phase."""
    return _points(M.MotionErrors(phase_noise_rms_rad=1.0, quadratic_phase_rad=2 * np.pi))


@pytest.fixture(scope="module")
def walking():
    """The same with a 12 m linear walk (32 cells, wrapping round the 23 m window) and 2 cm of
    range jitter."""
    return _points(M.MotionErrors(phase_noise_rms_rad=1.0, quadratic_phase_rad=2 * np.pi, range_drift_m=(6.0,),
                                  range_jitter_m=0.02))


def _detrended_error(estimate, truth, obs):
    e = AF.phase_difference(estimate, truth)
    return float(np.sqrt(np.mean(e[obs] ** 2)))


@pytest.mark.parametrize("precision, bound", [("single", 1e-4), ("double", 1e-9)])
def test_device_matches_the_numpy_twins(walking, device, precision, bound):
    geom, _, bad, _ = walking
    mask = np.random.default_rng(2).random(bad.shape[1]) > 0.3
    for method in ("correlation", "entropy"):
        a1, s1 = AF.range_align_numpy(bad, mask, method)
        a2, s2 = AF.range_align_device(bad, mask, method, device=device, precision=precision)
        ok = np.isfinite(s1)
        assert np.array_equal(ok, np.isfinite(s2)) and np.abs(s1[ok] - s2[ok]).max() < 1e-3
    aligned = a1
    _, p1, k1 = AF.pga_numpy(aligned, mask)
    ok = np.isfinite(p1)
    for fused in (True, False):
        _, p2, k2 = AF.pga_device(aligned, mask, device=device, precision=precision, fused=fused)
        assert k1 == k2 and np.abs(np.angle(np.exp(1j * (p1[ok] - p2[ok])))).max() < 100 * bound, fused
    for order in (1.0, 0.75):  # the Shannon and a Rényi entropy
        _, q1, _, h1 = AF.entropy_autofocus_numpy(aligned, mask, start=p1, iterations=20, tol_rad=0.0, order=order)
        for fused in (True, False):  # an evaluation in one kernel (CPU), or through the FFT provider
            _, q2, _, h2 = AF.entropy_autofocus_device(aligned, mask, start=p1, iterations=20, tol_rad=0.0,
                                                       order=order, device=device, precision=precision, fused=fused)
            assert abs(h1[-1] - h2[-1]) <= bound * 10 * h1[-1], (order, fused)
            if precision == "double":  # the same steps: in single, rounding may take a line search elsewhere
                assert np.abs(np.angle(np.exp(1j * (q1[ok] - q2[ok])))).max() < 1e-6, (order, fused)


def test_range_alignment_recovers_a_walk_that_wraps_round_the_window(walking):
    """The 6 m·τ drift (a 12 m walk, 32 cells in a 64-cell window) plus 2 cm of jitter: per-pulse
    correlation follows it to 0.15 cell RMS, the entropy method (a linear walk) to 0.1 cell plus
    the jitter it does not model."""
    geom, _, bad, hist = walking
    truth = hist.residual_range_m / geom.range_pixel_m
    cells = {}
    for method in ("correlation", "entropy"):
        _, s = AF.range_align_numpy(bad, np.ones(bad.shape[1], bool), method)
        e = s - truth
        cells[method] = float(np.std(e - e.mean()))
    assert cells["correlation"] < 0.15 and cells["entropy"] < 0.1 + 0.02 / geom.range_pixel_m, cells


def test_autofocus_recovers_the_phase_and_the_focus(points, device):
    """PGA and minimum entropy (from PGA) recover the phase history up to a constant and a linear
    term, and the entropy of the error-free image; each minimum-entropy step lowers the
    entropy."""
    geom, echo, bad, hist = points
    full = np.ones(bad.shape[1], bool)
    e0 = clisar.entropy(clisar.reconstruct(echo, full, method="rd", geometry=geom, device=device).image)
    raw = clisar.entropy(clisar.reconstruct(bad, full, method="rd", geometry=geom, device=device).image)
    assert raw > 1.2 * e0
    out = {}
    for af in ("pga", "entropy"):
        res = clisar.reconstruct(bad, full, method="rd", geometry=geom, device=device, autofocus=af)
        out[af] = (clisar.entropy(res.image) / e0 - 1, _detrended_error(res.phase_estimate_rad, hist.phase_rad, full))
        assert res.autofocus == af and res.range_alignment == "none" and res.autofocus_s > 0
        assert res.phase_estimate_rad.shape == (bad.shape[1],) and res.range_estimate_m is None
    # (measured: minimum entropy 3.5 % below the error-free entropy — it trades the points' sidelobes
    # for focus — at 0.05 rad; PGA 5 % above at 0.15 rad)
    assert abs(out["entropy"][0]) < 0.05 and out["entropy"][1] < 0.1, out
    assert out["pga"][0] < 0.08 and out["pga"][1] < 0.3, out
    _, _, _, hist_e = AF.entropy_autofocus_numpy(bad, full, iterations=30)
    assert np.all(np.diff(hist_e) <= 1e-12)


@pytest.mark.parametrize("order", [1.0, 0.75, 0.5])
def test_the_entropy_gradient_matches_finite_differences(points, order):
    """The search's gradient −2·s·Im(v·conj z) is the derivative of the entropy it reports (of
    renyi_entropy on the image, image_entropy at order 1), pulse by pulse."""
    _, _, bad, _ = points
    full = np.ones(bad.shape[1], bool)
    g = AF._profiles(bad, full)
    g = g / np.sqrt((np.abs(g) ** 2).sum())
    phi = np.random.default_rng(3).uniform(-1, 1, bad.shape[1])
    h, scale, z = AF._evaluate_numpy(g, np.exp(-1j * phi), order)
    image = np.abs(np.fft.ifft(g * np.exp(-1j * phi)[None, :], axis=1, norm="ortho")) ** 2
    assert h == pytest.approx(AF.renyi_entropy(image, order), rel=1e-12)
    grad = AF._entropy_gradient(np.exp(-1j * phi), scale, z)
    eps = 1e-6
    for n in (0, 7, 31, 63):
        d = np.zeros_like(phi)
        d[n] = eps
        num = (AF._evaluate_numpy(g, np.exp(-1j * (phi + d)), order)[0]
               - AF._evaluate_numpy(g, np.exp(-1j * (phi - d)), order)[0]) / (2 * eps)
        assert num == pytest.approx(grad[n], rel=1e-5, abs=1e-9), (n, num, grad[n])


@pytest.mark.parametrize("precision, bound", [("single", 2e-4), ("double", 1e-10)])
def test_the_device_evaluates_the_entropy_and_its_gradient_as_the_twin(walking, device, precision, bound):
    """At a fixed correction, the device's entropy and gradient against _evaluate_numpy's, for
    orders down to 0.5 and within rounding of 1 (where the Rényi sums keep their precision), fused
    and through the FFT provider."""
    _, _, bad, _ = walking
    full = np.ones(bad.shape[1], bool)
    g = AF._profiles(bad, full)
    g = g / np.sqrt((np.abs(g) ** 2).sum())
    v = np.exp(-1j * np.random.default_rng(8).uniform(-2, 2, bad.shape[1]))
    for order in (1.0, 1 - 1e-7, 0.999, 0.75, 0.5):
        h1, s1, z1 = AF._evaluate_numpy(g, v, order)
        want = AF._entropy_gradient(v, s1, z1)
        for fused in (True, False):
            h2, s2, z2 = AF._DeviceEntropy(g, order, AF._Engine(device, g.shape, precision, "auto", fused))(v)
            got = AF._entropy_gradient(v, s2, z2)
            assert h2 == pytest.approx(h1, rel=bound), (order, fused)
            assert np.linalg.norm(got - want) <= 10 * bound * np.linalg.norm(want), (order, fused)


def test_renyi_entropy_tends_to_the_shannon_entropy(points):
    image = np.abs(clisar.reconstruct(points[2], np.ones(64, bool), method="rd").image) ** 2
    e1 = AF.image_entropy(image)
    assert AF.renyi_entropy(image, 1.0) == e1
    assert abs(AF.renyi_entropy(image, 1 - 1e-6) - e1) < 1e-4 and abs(AF.renyi_entropy(image, 1 + 1e-6) - e1) < 1e-4
    assert AF.renyi_entropy(image, 0.5) > AF.renyi_entropy(image, 0.75) > e1  # non-increasing in the order


def test_a_renyi_order_recovers_the_phase(points, device):
    """entropy_order below 1 reaches the phase as the Shannon entropy does on point targets, every
    iteration lowering the entropy it minimises."""
    geom, echo, bad, hist = points
    full = np.ones(bad.shape[1], bool)
    res = clisar.reconstruct(bad, full, method="rd", geometry=geom, device=device, autofocus="entropy",
                             entropy_order=0.75)
    assert res.entropy_order == 0.75 and res.autofocus_image == "rd"
    assert _detrended_error(res.phase_estimate_rad, hist.phase_rad, full) < 0.1
    _, _, _, h = AF.entropy_autofocus_numpy(bad, full, start="pga", order=0.75)
    assert h.size > 2 and np.all(np.diff(h) <= 1e-12)


def _dense_migrating_disc(n_points, radius_m, m, rotation_rad, bandwidth_hz):
    """Many unit points on a disc on a turntable that migrates through range cells, with 1 rad
    of white phase noise plus a 2π quadratic phase: (geometry, data, true phase)."""
    from synthetic import turntable

    rng = np.random.default_rng(4)
    ang, rad = rng.uniform(0, 2 * np.pi, n_points), radius_m * np.sqrt(rng.uniform(0, 1, n_points))
    pts = np.column_stack([rad * np.cos(ang), rad * np.sin(ang), np.zeros(n_points)])
    geom, echo = turntable(m, m, pts, f0_hz=10e9, bandwidth_hz=bandwidth_hz, prf_hz=50.0,
                           rate_rad_s=rotation_rad / (m / 50.0))
    hist = M.motion_history(geom, M.MotionErrors(phase_noise_rms_rad=1.0, quadratic_phase_rad=2 * np.pi), seed=5)
    return geom, M.apply_motion_errors(echo, geom.freqs_hz, hist.residual_range_m, hist.phase_rad), hist.phase_rad


def test_the_automatic_order_is_renyis_on_a_full_aperture_and_shannons_with_gaps(points, device):
    """entropy_order="auto" (the default) minimises the Rényi entropy of order 0.75 where every
    pulse is observed and the search runs on the range-Doppler image, and the Shannon entropy
    where any pulse is missing or on the polar-format image; a number is used as given, and
    "joint" starts the same way."""
    _, _, bad, _ = points
    n = bad.shape[1]
    full = np.ones(n, bool)
    gaps = full.copy()
    gaps[::7] = False
    kw = dict(method="rd", autofocus="entropy", device=device)
    a = clisar.reconstruct(bad, full, **kw)
    assert a.entropy_order == 0.75
    assert clisar.reconstruct(bad, gaps, **kw).entropy_order == 1.0
    assert clisar.reconstruct(bad, full, entropy_order=1.0, **kw).entropy_order == 1.0
    for mask, order in ((gaps, 1.0), (full, 0.75)):
        assert clisar.reconstruct(bad, mask, method="iadmm", autofocus="joint", device=device).entropy_order == order
    geom = points[0]
    polar = clisar.reconstruct(bad, full, formation="polar", geometry=geom, **kw)
    assert polar.autofocus_image == "polar" and polar.entropy_order == 1.0
    b = clisar.reconstruct(bad, full, entropy_order=0.75, **kw)
    np.testing.assert_array_equal(a.phase_estimate_rad, b.phase_estimate_rad)
    with pytest.raises(ClisarValueError, match="entropy_order: expected 'auto'"):
        AF.entropy_order_for("renyi", full)
    with pytest.raises(ClisarValueError, match="entropy_order: expected 'auto' or a number in \\[0.5, 1\\], got 'renyi'"):
        clisar.reconstruct(bad, full, entropy_order="renyi", **kw)


def test_minimum_entropy_on_the_polar_image_where_a_dense_target_migrates(device):
    """150 points on an 8 m disc migrate through 12 range cells: the range-Doppler image's own
    blur then takes the phase estimate (measured 2.5 rad RMS from the truth with the Shannon
    entropy, 2.0 at the order 0.75), the polar-format image's does not (0.24 and 0.27 rad);
    formation='polar' runs the search there."""
    geom, bad, phase = _dense_migrating_disc(150, 8.0, 64, 0.25, 1e9)
    full = np.ones(bad.shape[1], bool)
    for order in (1.0, 0.75):
        errors = {}
        for formation in ("rd", "polar"):
            res = clisar.reconstruct(bad, full, method="rd", formation=formation, geometry=geom, device=device,
                                     autofocus="entropy", entropy_order=order)
            assert res.formation == res.autofocus_image == formation
            assert res.entropy_order == order
            errors[formation] = _detrended_error(res.phase_estimate_rad, phase, full)
        assert errors["polar"] < 0.35 and errors["rd"] > max(1.0, 5 * errors["polar"]), (order, errors)


def test_the_polar_search_matches_its_numpy_twin(device):
    """The same iterations on the device's polar model (double) and on its direct-sum twin, and
    the gradient the search follows is the derivative of the polar image's entropy."""
    from clisar.imaging.polar import DirectPolarOperator, PolarOperator

    geom, bad, _ = _dense_migrating_disc(40, 6.0, 32, 0.25, 1e9)
    full = np.ones(bad.shape[1], bool)
    start = AF.pga_numpy(bad, full)[1]
    ops = [DirectPolarOperator(bad.shape, full, geom),
           PolarOperator(bad.shape, full, geom, device=device, precision="double")]
    for order in (1.0, 0.75):
        (_, q1, k1, h1), (_, q2, k2, h2) = [AF.entropy_autofocus_model(bad, full, op, start=start, iterations=8,
                                                                        tol_rad=0.0, order=order) for op in ops]
        assert k1 == k2 == 8 and np.all(np.diff(h1) <= 1e-12)
        assert np.abs(np.angle(np.exp(1j * (q1 - q2)))).max() < 1e-6 and h1[-1] == pytest.approx(h2[-1], rel=1e-9)
        s = bad / np.linalg.norm(bad)
        phi = np.nan_to_num(start)
        h, scale, z = AF._evaluate_model(ops[0], s, np.exp(-1j * phi), order)
        assert h == pytest.approx(AF.renyi_entropy(np.abs(ops[0].adjoint(s * np.exp(-1j * phi))) ** 2, order))
        grad = AF._entropy_gradient(np.exp(-1j * phi), scale, z)
        for n in (3, 17):
            d = np.zeros_like(phi)
            d[n] = 1e-6
            num = (AF._evaluate_model(ops[0], s, np.exp(-1j * (phi + d)), order)[0]
                   - AF._evaluate_model(ops[0], s, np.exp(-1j * (phi - d)), order)[0]) / 2e-6
            assert num == pytest.approx(grad[n], rel=1e-5, abs=1e-9), (order, n)


def test_the_polar_search_in_reconstruct_follows_the_engine_and_the_sample_mask(device):
    """engine="numpy" searches on the direct-sum twin and the device on its NUFFT at 1e-3 (the same
    estimate to a few mrad), and samples a 2-D mask leaves out never enter the search, whatever
    they hold."""
    geom, bad, _ = _dense_migrating_disc(40, 6.0, 32, 0.25, 1e9)
    full = np.ones(bad.shape[1], bool)
    kw = dict(method="rd", formation="polar", geometry=geom, autofocus="entropy")
    a = clisar.reconstruct(bad, full, engine="numpy", **kw)
    b = clisar.reconstruct(bad, full, device=device, precision="double", **kw)
    assert a.autofocus_image == b.autofocus_image == "polar"
    # both stop where a step moves the phases by < 1 mrad RMS, a few mrad short of their minima
    diff = np.angle(np.exp(1j * (a.phase_estimate_rad - b.phase_estimate_rad)))
    assert np.sqrt(np.mean(diff ** 2)) < 5e-3 and np.abs(diff).max() < 1.5e-2
    mask = np.random.default_rng(9).random(bad.shape) > 0.2
    junk = np.where(mask, bad, 1e3 * (1 + 1j))
    c = clisar.reconstruct(junk, mask, device=device, **kw)
    d = clisar.reconstruct(np.where(mask, bad, 0), mask, device=device, **kw)
    assert np.abs(np.angle(np.exp(1j * (c.phase_estimate_rad - d.phase_estimate_rad)))).max() < 1e-6


def test_missing_pulses_are_not_estimated(walking, device):
    geom, _, bad, _ = walking
    mask = np.random.default_rng(3).random(bad.shape[1]) > 0.5
    res = clisar.reconstruct(bad, mask, method="rd", geometry=geom, device=device, autofocus="entropy",
                             range_alignment="entropy")
    assert np.all(np.isnan(res.phase_estimate_rad[~mask])) and np.all(np.isfinite(res.phase_estimate_rad[mask]))
    assert np.all(np.isnan(res.range_estimate_m[~mask])) and np.all(np.isfinite(res.range_estimate_m[mask]))


def test_joint_estimation_on_a_sparse_aperture_with_impulsive_noise(device):
    """The default scene (60 % of pulses missing, Class A at −10 dB) with 1 rad of phase noise and
    a 2π quadratic: iadmm with joint phase estimation comes within 2 dB (NMSE against the
    full-aperture error-free image, every image registered) of iadmm on error-free data, and at
    least 1 dB better than iadmm without it."""
    from clisar.pipeline import run
    from clisar.scene import DEFAULT_SCENE

    from clisar.pipeline import score

    base = DEFAULT_SCENE.replace(**{"imaging.methods": ["iadmm"]})
    f = run(base, device=device).methods["iadmm"]
    # scored by the one rule: registered like the estimated and uncorrected images
    free = score(f.result.image, reference=f.reference.image, registered=True)["nmse_db"]
    scene = base.replace(**{"motion.phase_noise_rms_rad": 1.0, "motion.quadratic_phase_rad": 2 * np.pi,
                            "imaging.autofocus": "joint"})
    m = run(scene, device=device).methods["iadmm"]
    assert m.result.autofocus == "joint" and m.result.autofocus_iterations >= 1
    assert m.metrics["nmse_db"] <= free + 2.0, (m.metrics, free)
    assert m.metrics["nmse_db_uncorrected"] > m.metrics["nmse_db"] + 1.0, (m.metrics, free)


def test_registration_undoes_a_linear_phase(points):
    geom, echo, _, _ = points
    full = np.ones(echo.shape[1], bool)
    ref = clisar.reconstruct(echo, full, method="rd", geometry=geom).image
    shifted = clisar.reconstruct(echo * np.exp(1j * 2 * np.pi * 5.3 * np.arange(echo.shape[1]) / echo.shape[1])[None, :],
                                 full, method="rd", geometry=geom).image
    assert clisar.nmse(shifted, ref) > 0.5
    assert clisar.nmse(AF.register(shifted, ref), ref) < 1e-3


def test_bad_autofocus_arguments(points):
    geom, echo, _, _ = points
    full = np.ones(echo.shape[1], bool)
    with pytest.raises(ClisarValueError, match="autofocus: expected one of 'none', 'pga', 'entropy', 'joint', got 'pgaa'"):
        clisar.reconstruct(echo, full, autofocus="pgaa")
    with pytest.raises(ClisarValueError, match="range_alignment: expected one of 'none', 'correlation', 'entropy'"):
        clisar.reconstruct(echo, full, range_alignment="xcorr")
    with pytest.raises(ClisarValueError, match="autofocus: 'joint' estimates the phase with a sparse solver"):
        clisar.reconstruct(echo, full, method="rd", autofocus="joint")
    with pytest.raises(ClisarValueError, match="autofocus: 'joint' runs on the range-Doppler model"):
        clisar.reconstruct(echo, full, method="iadmm", autofocus="joint", formation="polar", geometry=geom)
    with pytest.raises(ClisarValueError, match=r"mask: expected shape \(64, 64\) or \(64,\)"):
        clisar.reconstruct(echo, full[:10], autofocus="pga")
    with pytest.raises(ClisarValueError, match="entropy_order: expected 'auto' or a number in"):
        clisar.reconstruct(echo, full, method="rd", autofocus="entropy", entropy_order="0.75")
    for bad_order in (0, -0.5, float("nan"), True):
        with pytest.raises(ClisarValueError, match="entropy_order: expected a finite number > 0"):
            clisar.reconstruct(echo, full, method="rd", autofocus="entropy", entropy_order=bad_order)
    for bad_order in (0.4, 1.5):
        with pytest.raises(ClisarValueError, match=r"entropy_order: expected a number in \[0.5, 1\]"):
            clisar.reconstruct(echo, full, method="rd", autofocus="entropy", entropy_order=bad_order)
    holed = echo.copy()
    holed[5, 3] = np.nan
    with pytest.raises(ClisarValueError, match="data: expected finite samples, got 1 NaN or infinite"):
        clisar.reconstruct(holed, full, method="rd", autofocus="pga")
    with pytest.raises(ClisarValueError, match="fused: transforms inside the kernels need a power-of-two pulse count"):
        AF.entropy_autofocus_device(echo[:, :48], full[:48], fused=True)


def _shift_cells(image, ref):
    """The whole-cell circular shift that best maps |ref| onto |image| (magnitude correlation)."""
    c = np.fft.ifft2(np.fft.fft2(np.abs(image)) * np.conj(np.fft.fft2(np.abs(ref)))).real
    i, j = np.unravel_index(int(np.argmax(c)), c.shape)
    return (i + c.shape[0] // 2) % c.shape[0] - c.shape[0] // 2, (j + c.shape[1] // 2) % c.shape[1] - c.shape[1] // 2


@pytest.mark.parametrize("engine", ["numpy", "device"])
def test_a_correction_focuses_without_moving_the_image(points, device, engine):
    """Entropy does not see a circular shift, so a minimum-entropy estimate may drift a linear
    phase (here it starts with 40 cells of one): the correction drops it and the focused image
    lands where the error-free one is instead of wrapped round the window."""
    geom, echo, bad, hist = points
    n = bad.shape[1]
    full = np.ones(n, bool)
    ref = clisar.reconstruct(echo, full, method="rd", geometry=geom).image
    start = AF.pga_numpy(bad, full)[1] + 2 * np.pi * 40 * np.arange(n) / n
    if engine == "numpy":
        corrected, phase, _, _ = AF.entropy_autofocus_numpy(bad, full, start=start)
    else:
        corrected, phase, _, _ = AF.entropy_autofocus_device(bad, full, start=start, device=device)
    image = clisar.reconstruct(corrected, full, method="rd", geometry=geom).image
    di, dj = _shift_cells(image, ref)
    assert di == 0 and abs(dj) <= 1, (di, dj)
    assert _detrended_error(phase, hist.phase_rad, full) < 0.1


def test_the_phase_error_survives_a_steep_linear_term():
    """An estimate off by a linear phase of nearly π per pulse (a 60-cell shift of 128) and 0.05
    rad of noise: its error is the noise, not the unwrapping's slips."""
    rng = np.random.default_rng(4)
    n = 128
    truth = rng.standard_normal(n)
    noise = 0.05 * rng.standard_normal(n)
    estimate = truth + 2 * np.pi * 60 * np.arange(n) / n + 0.3 + noise
    e = AF.phase_difference(estimate, truth)
    assert np.sqrt(np.mean(e ** 2)) < 1.2 * np.std(noise)


def test_the_running_median_is_scipys_median_filter():
    from scipy.ndimage import median_filter

    a = np.abs(np.random.default_rng(4).standard_normal((7, 30)))
    for k in (3, 4, 8, 9, 30):
        np.testing.assert_array_equal(AF._running_median(a, k), median_filter(a, size=(1, k), mode="nearest"))


def _assert_descends(hist):
    """f never rises, and falls strictly at every iteration that starts more than rounding (64 ulp
    of the final f, or 1e-14 near zero) above the final value: ties only at convergence."""
    f = np.asarray(hist)
    step = np.diff(f)
    assert np.all(step <= 0), f"f rose at iterations {np.flatnonzero(step > 0)}"
    rounding = 64 * np.finfo(float).eps * max(abs(f[-1]), 1.5e-4)
    far = f[:-1] - f[-1] > rounding
    assert np.all(step[far] < 0), f"f unchanged away from convergence at iterations {np.flatnonzero(far & (step == 0))}"


def test_descent_check_allows_ties_only_at_convergence():
    _assert_descends([3.0, 2.0, 1.0, 1.0 - 1e-16, 1.0 - 1e-16, 1.0 - 2e-16])
    with pytest.raises(AssertionError, match="rose"):
        _assert_descends([3.0, 2.0, 2.5, 1.0])
    with pytest.raises(AssertionError, match="unchanged"):
        _assert_descends([3.0, 2.0, 2.0, 1.0])


def test_the_searchs_lbfgs_finds_scipys_minima():
    """The search's L-BFGS reaches the minima scipy's L-BFGS-B finds, on a badly scaled quadratic
    (its solution known) and on Rosenbrock's valley, lowering f at every iteration until f is
    within rounding of its minimum (where a step may leave f unchanged)."""
    from scipy.optimize import minimize, rosen, rosen_der

    rng = np.random.default_rng(5)
    q, _ = np.linalg.qr(rng.standard_normal((20, 20)))
    hess = q @ np.diag(np.logspace(0, 3, 20)) @ q.T
    b = rng.standard_normal(20)

    def quad(x):
        return 0.5 * x @ hess @ x - b @ x, hess @ x - b

    def rosenbrock(x):
        return rosen(x), rosen_der(x)

    for fg, x0 in ((quad, np.zeros(20)), (rosenbrock, np.full(8, -1.2))):
        x, hist = AF._lbfgs(fg, x0, 2000, 1e-10)
        ref = minimize(fg, x0, jac=True, method="L-BFGS-B", options={"gtol": 1e-12, "ftol": 0.0, "maxiter": 5000}).x
        np.testing.assert_allclose(x, ref, atol=1e-5)
        _assert_descends(hist)
        assert len(hist) < 2000
    # A line search on f's values cannot tell points apart whose f differ by less than its
    # rounding: x is known to about sqrt(64·ε·|f*| / λ_min) = 1.2e-7 here (|f*| = 1.08, λ_min = 1).
    x_star = np.linalg.solve(hess, b)
    np.testing.assert_allclose(AF._lbfgs(quad, np.zeros(20), 2000, 1e-10)[0], x_star, atol=2e-7)
    x, hist = AF._lbfgs(quad, np.zeros(20), 3, 1e-10)  # the iteration cap
    assert len(hist) == 4
    x, hist = AF._lbfgs(quad, np.ones(20), 0, 1e-3)
    assert hist == [quad(np.ones(20))[0]] and np.all(x == 1)
    calls = []

    def uphill(x):  # a gradient of the wrong sign: no step along it decreases f
        calls.append(1)
        f, g = quad(x)
        return f, -g

    x, hist = AF._lbfgs(uphill, np.ones(20), 50, 0.0)
    assert hist == [quad(np.ones(20))[0]] and np.all(x == 1) and len(calls) <= 1 + AF._LBFGS_BACKTRACKS

    def undefined(x):
        return math.nan, np.full(x.shape, math.nan)

    x, hist = AF._lbfgs(undefined, np.ones(3), 50, 0.0)  # ends, where the old search backtracked forever
    assert len(hist) == 1 and np.all(x == 1)


def test_the_robust_phase_fit_resists_impulses():
    """Per pulse, the least-absolute-deviations fit (reweighted steps) of a known phase through
    samples with a tenth replaced by large impulses: within 0.02 rad where least squares is off by
    more, and more steps lower the sum of absolute residuals."""
    rng = np.random.default_rng(5)
    m, n = 64, 32
    model = rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n))
    phi = rng.uniform(-np.pi, np.pi, n)
    data = np.exp(1j * phi)[None, :] * model + 0.05 * (rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n)))
    hit = rng.random((m, n)) < 0.1
    data[hit] += 30 * np.exp(2j * np.pi * rng.random(hit.sum()))
    d = np.ones((m, n), bool)
    l2 = AF.pulse_phase_update(data, model, d)
    fits = {k: AF.pulse_phase_update(data, model, d, robust_from=l2, iterations=k) for k in (1, 5)}

    def err(p):
        return float(np.sqrt(np.mean(np.angle(np.exp(1j * (p - phi))) ** 2)))

    def l1(p):
        return float(np.abs(data - np.exp(1j * p)[None, :] * model).sum())

    assert err(fits[5]) < 0.02 < err(l2), (err(fits[5]), err(l2))
    assert l1(fits[5]) < l1(fits[1]) < l1(l2)


def test_minimum_entropy_started_by_pga_in_one_call(walking, device):
    """start="pga" is PGA then minimum entropy on the same profiles: the same estimate as the two
    calls, the iterations of both counted; where pulses are missing, the search from zero runs
    too, and the lower minimum is kept."""
    _, _, bad, _ = walking
    full = np.ones(bad.shape[1], bool)
    _, p, kp = AF.pga_numpy(bad, full)
    _, q1, k1, _ = AF.entropy_autofocus_numpy(bad, full, start=p)
    _, q2, k2, _ = AF.entropy_autofocus_numpy(bad, full, start="pga")
    assert k2 == kp + k1 and np.abs(q1 - q2).max() < 1e-12
    mask = np.random.default_rng(2).random(bad.shape[1]) > 0.3
    _, p, kp = AF.pga_numpy(bad, mask)
    _, q1, k1, h1 = AF.entropy_autofocus_numpy(bad, mask, start=p)
    _, q0, k0, h0 = AF.entropy_autofocus_numpy(bad, mask, start=None)
    _, q2, k2, h2 = AF.entropy_autofocus_numpy(bad, mask, start="pga")
    ok = np.isfinite(q1)
    assert k2 == kp + k1 + k0 and h2[-1] == min(h1[-1], h0[-1])
    assert np.abs((q1 if h1[-1] <= h0[-1] else q0)[ok] - q2[ok]).max() < 1e-12
    _, q3, k3, _ = AF.entropy_autofocus_device(bad, mask, start="pga", device=device, precision="double")
    # L-BFGS amplifies the engines' 1e-15 differences along this flat valley: 2e-12 rad after 20
    # iterations, 1e-6 after the 84 this search takes
    assert k3 >= kp and np.abs(np.angle(np.exp(1j * (q2[ok] - q3[ok])))).max() < 1e-5
    with pytest.raises(ClisarValueError, match="start: expected a phase"):
        AF.entropy_autofocus_numpy(bad, mask, start="pgaa")
