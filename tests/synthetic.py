"""Synthetic imaging data shared by the imaging test modules: on-grid point targets through the
unitary 2-D DFT (no echo engine), point targets on a turntable through the echo engine, and the
error norms the tests compare with."""

import math

import numpy as np


def scene(r, c, k, *, seed=0, frac=0.5, noise=0.0, dtype=np.complex128):
    """(data (r, c), per-pulse mask (c,), truth (r, c) fftshifted) for k on-grid targets."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((r, c), np.complex128)
    cells = rng.choice(r * c, k, replace=False)
    truth.ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
    data = np.fft.fft2(np.fft.ifftshift(truth), norm="ortho")
    if noise:
        data = data + noise * (rng.standard_normal(data.shape) + 1j * rng.standard_normal(data.shape)) / math.sqrt(2)
    mask = np.zeros(c, bool)
    mask[rng.choice(c, max(1, int(round(frac * c))), replace=False)] = True
    return data.astype(dtype), mask, truth


def rel(a, b):
    """Relative L2 difference ‖a − b‖/‖b‖."""
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(np.asarray(b)), 1e-300)


def dtypes_for(device):
    return [np.complex64] + ([np.complex128] if device.fp64 else [])


def turntable(m, n, points, *, f0_hz, bandwidth_hz, prf_hz, rate_rad_s, range_m=1e6):
    """(geometry, exact double-precision echo (m, n)) of unit point targets on a turntable."""
    import clisar

    freqs = f0_hz - 0.5 * bandwidth_hz + bandwidth_hz * np.arange(m) / m
    geom = clisar.turntable_poses(freqs, prf_hz=prf_hz, n_pulses=n, rotation_rate_rad_s=rate_rad_s, offsets_m=points,
                                  warn_migration=False, range_m=range_m)
    echo = clisar.echo_from_poses(points, np.ones(len(points)), freqs, geom.los_m, geom.rotations, precision="double")
    return geom, echo


def migrating_scene():
    """1 GHz, 0.1 rad: points 7 m from the centre migrate through ~4 range cells; half the
    pulses dropped, complex Gaussian noise. (geometry, noisy echo, mask, truth map)."""
    import clisar

    pts = np.array([[0, 0, 0], [5.5, 5.0, 0], [-5.0, 5.5, 0], [5.0, -5.5, 0], [-5.5, -5.0, 0], [2.0, -1.0, 0]], float)
    m = n = 96
    geom, echo = turntable(m, n, pts, f0_hz=10e9, bandwidth_hz=1e9, prf_hz=50.0, rate_rad_s=0.1 / (n / 50.0))
    mask = clisar.pulse_dropout_mask((m, n), 0.5, seed=2)[0]
    rng = np.random.default_rng(1)
    noisy = np.where(mask, echo + 0.3 * (rng.standard_normal(echo.shape) + 1j * rng.standard_normal(echo.shape)), 0)
    truth = np.zeros((m, n))
    for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
        truth[np.argmin(abs(geom.range_axis_m - r0)), np.argmin(abs(geom.cross_range_axis_m - x0))] += 1
    return geom, noisy, mask, truth


def formation_scene_runs(device, formation, methods):
    """A small turntable scene imaged by the pipeline with ``imaging.formation = formation``:
    every method in ``methods`` reports that formation, images on the geometry's grid and axes
    and scores a finite NMSE against the truth. Returns the scene (for the refusals a caller
    checks next)."""
    from clisar.pipeline import run
    from clisar.scene import DEFAULT_SCENE

    scene = DEFAULT_SCENE.replace(**{
        "target.orbit": "turntable", "radar.n_freqs": 32, "radar.n_pulses": 32, "radar.bandwidth_hz": 0.25e9,
        "radar.prf_hz": 10.0, "imaging.methods": list(methods), "imaging.formation": formation})
    result = run(scene, device=device)
    geom = result.simulation.geometry
    for name in methods:
        res = result.methods[name].result
        assert res.formation == formation and res.image.shape == (32, 32)
        np.testing.assert_array_equal(res.range_axis_m, geom.range_axis_m)
        assert np.isfinite(result.methods[name].metrics["nmse_truth_db"])
    return scene
