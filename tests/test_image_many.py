"""pipeline.image_many: the solves of several simulations (and channels) batched through imaging
plans give exactly what the per-call pipeline gives, every metric and every image."""

import math

import numpy as np
import pytest

from clisar import pipeline
from clisar.imaging import reconstruct
from clisar.pipeline import (MethodResult, _imaged_channels, _impulse_means, _phase_error, _scored_image, _scores,
                             detection_measures, image, image_many, impulse_measures, point_targets, simulate)
from clisar.scene import DEFAULT_SCENE

# the built-in satellite on a turntable at 32 × 32: quick, every batched family and a looped method
TURNTABLE = DEFAULT_SCENE.replace(**{
    "target.orbit": "turntable", "radar.n_freqs": 32, "radar.n_pulses": 32, "radar.bandwidth_hz": 0.25e9,
    "imaging.methods": ["rd", "omp", "admm", "iadmm", "iadmm_lad", "iadmm_huber", "fista"],
    "imaging.omp.max_iter": 20, "imaging.max_iter": 60})
#: what differs between the per-call and the batched runs: wall times only
TIMES = ("runtime_s", "setup_s")


def image_per_call(sim, device=None):
    """The pipeline's imaging as it was before imaging plans: one reconstruct call per solve."""
    scene = sim.scene
    labels = list(scene.imaging.methods)
    dev = device if device is not None else (scene.device or None)
    full = np.ones(sim.mask.shape, bool)
    axes = dict(geometry=sim.geometry)
    out, refs = {}, {}
    jobs = []
    for ch in _imaged_channels(sim):
        if sim.channels_noisy is None or ch == "hh":
            jobs += [(label, label, ch, sim.noisy, sim.clean, sim.truth) for label in labels]
        else:
            jobs += [(f"{label}_{ch}", label, ch, sim.channels_noisy[ch], sim.channels_clean[ch],
                      sim.channels_truth[ch]) for label in labels]
    targets = point_targets(sim) if jobs else []
    for name, label, _, _, clean, _ in jobs:
        plain = {k: v for k, v in scene.imaging.settings(label).items() if k not in ("autofocus", "range_alignment")}
        refs[name] = reconstruct(clean, full, device=dev, **plain, **axes)
    for name, label, channel, echo, _, truth in jobs:
        settings = scene.imaging.settings(label)
        plain = {k: v for k, v in settings.items() if k not in ("autofocus", "range_alignment")}
        ref = refs[name]
        res = reconstruct(echo, sim.mask, device=dev, truth=(ref.image if np.any(ref.image) else None), **settings,
                          **axes)
        estimating = len(plain) != len(settings)
        img = _scored_image(res, ref, estimating)
        scores = _scores(res, ref, truth, img)
        scores.update(detection_measures(img, truth, scene.imaging))
        responses = impulse_measures(img, sim.geometry, targets)
        scores.update(_impulse_means(responses))
        if estimating:
            unc = reconstruct(echo, sim.mask, device=dev, **plain, **axes)
            raw = _scores(unc, ref, truth, _scored_image(unc, ref, True))
            scores.update({f"{k}_uncorrected": raw[k] for k in ("entropy", "contrast", "nmse_db", "nmse_truth_db")})
            scores["phase_error_rms_rad"] = _phase_error(res, sim)
        out[name] = MethodResult(name=name, result=res, reference=ref, metrics=scores, impulse_response=responses,
                                 channel=channel)
    return out


def _same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def assert_identical(got: dict, want: dict):
    assert list(got) == list(want)
    for name, w in want.items():
        g = got[name]
        assert g.channel == w.channel
        assert g.metrics.keys() == w.metrics.keys()
        for k, v in w.metrics.items():
            if k not in TIMES:
                assert _same_value(g.metrics[k], v), (name, k, g.metrics[k], v)
        for which in ("result", "reference"):
            a, b = getattr(g, which), getattr(w, which)
            np.testing.assert_array_equal(a.image, b.image, err_msg=f"{name} {which}")
            assert a.iterations == b.iterations and a.converged == b.converged and a.lam == b.lam
            for field in ("objective", "primal_residual", "dual_residual", "penalty", "nmse"):
                np.testing.assert_array_equal(getattr(a.history, field), getattr(b.history, field),
                                              err_msg=f"{name} {which} {field}")
        assert len(g.impulse_response) == len(w.impulse_response)
        for e, f in zip(g.impulse_response, w.impulse_response):
            assert all(_same_value(e[k], f[k]) for k in f), (name, e, f)


@pytest.fixture(scope="module")
def sims(device):
    scenes = [TURNTABLE.replace(seed=1), TURNTABLE.replace(seed=2),
              TURNTABLE.replace(**{"seed": 3, "noise.snr_db": 5.0, "aperture.missing_fraction": 0.5})]
    return [simulate(s, device=device) for s in scenes]


def test_image_many_is_the_per_call_pipeline(sims, device):
    want = [image_per_call(sim, device=device) for sim in sims]
    got = image_many(sims, device=device)
    assert len(got) == len(sims)
    for g, w in zip(got, want):
        assert_identical(g, w)
    # and one simulation alone: image(sim)
    assert_identical(image(sims[1], device=device), want[1])


def test_image_many_batches_the_solves(sims, device, monkeypatch):
    """One plan.solve per method for the references and one for the main solves, the batch of
    every simulation (the looped methods too: the plan loops them)."""
    from clisar.imaging import plan as plan_mod

    calls = []
    solve = plan_mod.ImagingPlan.solve

    def counting(self, data, mask, **kw):
        calls.append((self.method, np.ndim(data), np.shape(data)[0]))
        return solve(self, data, mask, **kw)

    monkeypatch.setattr(plan_mod.ImagingPlan, "solve", counting)
    image_many(sims, device=device)
    n_methods = len(TURNTABLE.imaging.methods)
    assert len(calls) == 2 * n_methods, calls
    assert all(ndim == 3 and b == len(sims) for _, ndim, b in calls), calls


def test_image_many_keeps_different_axes_apart(sims, device):
    """Simulations whose geometries give other axes are solved apart, each with its own axes."""
    other = simulate(TURNTABLE.replace(**{"seed": 4, "radar.bandwidth_hz": 0.5e9}), device=device)
    got = image_many([sims[0], other], device=device)
    assert_identical(got[1], image_per_call(other, device=device))
    np.testing.assert_array_equal(got[1]["admm"].result.range_axis_m, other.geometry.range_axis_m)
    assert_identical(got[0], image_per_call(sims[0], device=device))


def test_image_many_with_motion_estimation_and_channels(tmp_path, device):
    """Autofocus (its own solves per simulation, the uncorrected one too) and the channels of a
    full-polarisation scene (stacked where their settings agree)."""
    est = TURNTABLE.replace(**{"imaging.methods": ["rd", "iadmm"], "motion.quadratic_phase_rad": 3.0,
                               "imaging.autofocus": "pga"})
    a, b = simulate(est.replace(seed=5), device=device), simulate(est.replace(seed=6), device=device)
    got = image_many([a, b], device=device)
    for g, sim in zip(got, (a, b)):
        assert "nmse_db_uncorrected" in g["iadmm"].metrics
        assert_identical(g, image_per_call(sim, device=device))

    from test_sbr_scene import scene_for

    pol = scene_for(tmp_path / "d.stl", **{"radar.polarization": "full", "radar.n_pulses": 32,
                                           "imaging.channels": ["hh", "hv", "vv"], "imaging.methods": ["rd", "iadmm"]})
    sim = simulate(pol, device=device)
    assert_identical(image(sim, device=device), image_per_call(sim, device=device))
