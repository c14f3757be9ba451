"""Polar-format imaging: the device NUFFT against its NumPy twin and finufft, the polar operator
against its explicit matrix, focusing where the range-Doppler model smears, agreement with
back-projection in the far field, sparse imaging on the polar model, and argument checks."""

import dataclasses

import numpy as np
import pytest

import clisar
from clisar.errors import ClisarValueError
from clisar.imaging.backprojection import backproject_device
from clisar.imaging.polar import (DirectPolarOperator, Nufft2D, PolarOperator, kspace_cycles_per_m, polar_device,
                                  polar_numpy)

from synthetic import formation_scene_runs, migrating_scene, turntable

POINTS = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.5]])
CORNERS = np.array([[0.0, 0.0, 0.0], [12.0, 12.0, 0.0], [-12.0, 12.0, 0.0], [12.0, -12.0, 0.0], [-12.0, -12.0, 0.0]])


@pytest.fixture(scope="module")
def small():
    return turntable(48, 40, POINTS, f0_hz=10e9, bandwidth_hz=0.4e9, prf_hz=20.0, rate_rad_s=np.deg2rad(2.0))


@pytest.mark.parametrize("precision, bound", [("single", 3e-6), ("double", 1e-9)])
def test_device_matches_the_numpy_twin(small, device, precision, bound):
    """Pulse mask, per-sample mask, a window and a jittered frequency list (the NUFFT takes any
    sample positions): the device image is the twin's direct sum to the NUFFT's eps."""
    geom, echo = small
    rng = np.random.default_rng(3)
    masks = [np.ones(echo.shape[1], bool), rng.random(echo.shape[1]) > 0.4, rng.random(echo.shape) > 0.5]
    taper = np.outer(np.hanning(echo.shape[0]), np.hanning(echo.shape[1]))
    jittered = dataclasses.replace(geom, freqs_hz=geom.freqs_hz + rng.uniform(0, 1e5, echo.shape[0]))
    cases = [(m, geom, None) for m in masks] + [(masks[1], jittered, None), (masks[1], geom, taper)]
    for mask, g, w in cases:
        want = polar_numpy(echo, mask, g, weights=w)
        got = polar_device(echo, mask, g, device=device, precision=precision, weights=w)
        assert np.linalg.norm(got - want) / np.linalg.norm(want) < bound


def test_nufft_against_finufft(device):
    """Type 1 and type 2 on random points and an odd × even mode grid, against finufft at
    1e-12 (a peer written independently; same sign and mode conventions)."""
    finufft = pytest.importorskip("finufft")
    rng = np.random.default_rng(7)
    k, modes = 3000, (37, 24)
    tr, tx = rng.uniform(-np.pi, np.pi, k), rng.uniform(-np.pi, np.pi, k)
    c = rng.standard_normal(k) + 1j * rng.standard_normal(k)
    f = rng.standard_normal(modes) + 1j * rng.standard_normal(modes)
    for precision, bound in (("single", 5e-6), ("double", 1e-9)):
        nu = Nufft2D(tr, tx, modes, device=device, precision=precision)
        got1 = nu.type1(c).get()
        want1 = finufft.nufft2d1(tr, tx, c, modes, eps=1e-12, isign=1, modeord=0)
        assert np.linalg.norm(got1 - want1) / np.linalg.norm(want1) < bound
        got2 = nu.type2(f).get()
        want2 = finufft.nufft2d2(tr, tx, f, eps=1e-12, isign=-1, modeord=0)
        assert np.linalg.norm(got2 - want2) / np.linalg.norm(want2) < bound


def test_the_polar_operator_against_its_explicit_matrix(small, device):
    """A from the formula (each sample's plane wave over the pixels): A·x, <A x, s> = <x, Aᴴ s>,
    the Toeplitz normal operator against Aᴴ(A x), and ‖A‖² bounded within 15 %."""
    geom, echo = small
    m, n = echo.shape
    mask = np.random.default_rng(6).random((m, n)) > 0.3
    op = PolarOperator((m, n), mask, geom, device=device, precision="double")
    kr, kx = kspace_cycles_per_m(geom)
    rr, xx = np.meshgrid(geom.range_axis_m, geom.cross_range_axis_m, indexing="ij")
    a = np.exp(-2j * np.pi * (np.multiply.outer(kr, rr.ravel()) + np.multiply.outer(kx, xx.ravel()))) / np.sqrt(m * n)
    a = (a * mask[:, :, None]).reshape(m * n, -1)
    rng = np.random.default_rng(5)
    x = rng.standard_normal(op.image_shape) + 1j * rng.standard_normal(op.image_shape)
    s = np.where(mask, rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n)), 0)
    y = op.forward(x)
    assert np.linalg.norm(y.ravel() - a @ x.ravel()) <= 1e-9 * np.linalg.norm(y)
    back = op.adjoint(s)
    assert np.linalg.norm(back.ravel() - a.conj().T @ s.ravel()) <= 1e-9 * np.linalg.norm(back)
    normal = op.normal(x)
    assert np.linalg.norm(normal.ravel() - a.conj().T @ (a @ x.ravel())) <= 1e-9 * np.linalg.norm(normal)
    top = np.linalg.svd(a, compute_uv=False)[0] ** 2
    assert top <= op.norm2() <= 1.15 * top
    direct = DirectPolarOperator((m, n), mask, geom)  # the NumPy twin the autofocus uses
    assert np.linalg.norm(direct.forward(x).ravel() - a @ x.ravel()) <= 1e-12 * np.linalg.norm(y)
    assert np.linalg.norm(direct.adjoint(s).ravel() - a.conj().T @ s.ravel()) <= 1e-12 * np.linalg.norm(back)


def _corner_scene(range_m=1e6):
    m = n = 384
    prf = 100.0
    return turntable(m, n, CORNERS, f0_hz=10e9, bandwidth_hz=2e9, prf_hz=prf, rate_rad_s=0.2 / (n / prf),
                      range_m=range_m)


def test_wide_angle_corners_focus_in_polar_format(device):
    """10 GHz, 2 GHz, 0.2 rad, points at the centre and at (±12 m, ±12 m): the polar image keeps
    every corner's peak within 1 dB of the centre's, on its true position, with 3 dB widths
    within 1.2× the ideal c/2B (range) and λ/2Δθ (cross-range); range-Doppler loses ≥ 6 dB."""
    geom, echo = _corner_scene()
    full = np.ones(echo.shape[1], bool)
    rd = np.abs(clisar.reconstruct(echo, full, method="rd", geometry=geom, device=device).image)
    step = 8  # a fine grid around each point: 1/8 of a cell
    cell_r, cell_x = geom.range_pixel_m, geom.cross_range_pixel_m
    ideal_r = clisar.C_M_S / (2 * geom.bandwidth_hz)
    ideal_x = geom.wavelength_m / (2 * geom.rotation_angle_rad)
    peaks, rd_peaks = [], []
    for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
        off = np.arange(-2 * step, 2 * step + 1) / step
        res = clisar.reconstruct(echo, full, method="rd", formation="polar", geometry=geom, device=device,
                                 grid_m=(r0 + cell_r * off, x0 + cell_x * off))
        assert res.formation == "polar"
        img = np.abs(res.image)
        i, j = np.unravel_index(np.argmax(img), img.shape)
        assert abs(i - 2 * step) <= 1 and abs(j - 2 * step) <= 1, (r0, x0, i, j)
        peaks.append(img.max())
        for profile, ideal, cell in ((img[:, j], ideal_r, cell_r), (img[i, :], ideal_x, cell_x)):
            width = np.count_nonzero(profile >= profile.max() / np.sqrt(2)) * cell / step
            assert width <= 1.2 * ideal, (r0, x0, width, ideal)
        ri = int(np.argmin(np.abs(geom.range_axis_m - r0)))
        xi = int(np.argmin(np.abs(geom.cross_range_axis_m - x0)))
        rd_peaks.append(rd[max(ri - 3, 0):ri + 4, max(xi - 3, 0):xi + 4].max())
    polar_db = 20 * np.log10(np.array(peaks) / peaks[0])
    rd_db = 20 * np.log10(np.array(rd_peaks) / rd_peaks[0])
    assert np.all(np.abs(polar_db[1:]) <= 1.0), polar_db
    assert np.all(rd_db[1:] <= -6.0), rd_db


def test_polar_agrees_with_back_projection_in_the_far_field(device):
    """The corner scene at 1e9 m, where the wavefront curvature the polar model drops is 1e-4
    rad: on the same grid the polar image is the back-projection image to ≤ 1e-3 relative; at
    1000 km the difference is that curvature, a few per cent at the corners."""
    rel = {}
    for range_m in (1e9, 1e6):
        geom, echo = _corner_scene(range_m)
        full = np.ones(echo.shape[1], bool)
        grid = (geom.range_axis_m[::2], geom.cross_range_axis_m[::2])
        pol = polar_device(echo, full, geom, grid, device=device, precision="double")
        bp = backproject_device(echo, full, geom, grid, device=device, precision="double")
        rel[range_m] = np.linalg.norm(pol - bp) / np.linalg.norm(bp)
    assert rel[1e9] <= 1e-3, rel
    assert 1e-3 < rel[1e6] < 0.2, rel


@pytest.mark.parametrize("method", ["iadmm", "admm", "fista"])
def test_sparse_imaging_on_the_polar_model_beats_the_range_doppler_model(device, method):
    """Each sparse solver on the polar model focuses the migrating points that the same solver
    on the range-Doppler model smears: ≥ 2 dB better NMSE against the truth map; the solve
    converges and records its history."""
    geom, noisy, mask, truth = migrating_scene()
    nm = {}
    for formation in ("rd", "polar"):
        res = clisar.reconstruct(noisy, mask, method=method, formation=formation, geometry=geom, device=device)
        assert res.formation == formation and res.iterations > 0 and res.converged, (formation, res)
        if formation == "polar":
            assert len(res.history.objective) == res.iterations and np.all(np.isfinite(res.history.objective))
        nm[formation] = clisar.nmse(res.image, truth, db=True, magnitude=True, gain_correct=True)
    assert nm["polar"] <= nm["rd"] - 2.0, nm


def test_auto_picks_polar_where_the_geometry_predicts_migration(device):
    geom, noisy, mask, _ = migrating_scene()
    mig = clisar.turntable_poses(geom.freqs_hz, prf_hz=50.0, n_pulses=96, rotation_rate_rad_s=0.1 / (96 / 50.0),
                                 offsets_m=np.array([[5.5, 5.0, 0.0]]), warn_migration=False)
    assert mig.migration.exceeds_one_cell
    assert clisar.reconstruct(noisy, mask, method="rd", formation="auto", geometry=mig, device=device).formation == "polar"
    # OMP has no polar form: it stays on the range-Doppler model
    assert clisar.reconstruct(noisy, mask, method="omp", formation="auto", geometry=mig, device=device).formation == "rd"
    still = dataclasses.replace(mig, migration=mig.predict_migration(np.zeros((1, 3)), warn=False))
    assert not still.migration.exceeds_one_cell
    assert clisar.reconstruct(noisy, mask, method="rd", formation="auto", geometry=still,
                              device=device).formation == "rd"


def test_bad_polar_arguments(small):
    geom, echo = small
    full = np.ones(echo.shape[1], bool)
    with pytest.raises(ClisarValueError, match="formation: 'polar' needs geometry="):
        clisar.reconstruct(echo, full, method="rd", formation="polar")
    with pytest.raises(ClisarValueError, match="formation: 'polar' images with method 'rd' or the sparse solvers"):
        clisar.reconstruct(echo, full, method="omp", formation="polar", geometry=geom)
    with pytest.raises(ClisarValueError, match="grid_m: polar-format imaging needs a uniformly spaced range_axis_m"):
        clisar.reconstruct(echo, full, method="rd", formation="polar", geometry=geom,
                           grid_m=(np.array([0.0, 1.0, 3.0]), np.array([0.0])))
    with pytest.raises(ClisarValueError, match="loss: iadmm on the polar model takes loss='l2', got 'lad'"):
        clisar.reconstruct(echo, full, method="iadmm", loss="lad", formation="polar", geometry=geom)
    with pytest.raises(ClisarValueError, match="lam: fista on the polar model takes 'auto' or a number"):
        clisar.reconstruct(echo, full, method="fista", lam="min_entropy", formation="polar", geometry=geom)
    with pytest.raises(ClisarValueError, match="upsample: refines the range-Doppler grid"):
        clisar.reconstruct(echo, full, method="rd", formation="polar", geometry=geom, upsample=2)


def test_a_scene_images_in_polar_format(device):
    """imaging.formation = "polar" reaches the pipeline (rd and a sparse solver, on the
    geometry's grid); "auto" on the Ku preset, whose wing tips migrate through ~12 range cells,
    images rd in polar format and keeps omp on the range-Doppler model; omp with "polar" and a
    robust loss are refused by their keys."""
    import warnings

    from clisar.pipeline import image, simulate
    from clisar.scene import SceneError, preset_scene

    scene = formation_scene_runs(device, "polar", ["rd", "iadmm"])
    with pytest.raises(SceneError, match=r"imaging.formation: 'polar' images with rd and the sparse solvers .* 'omp'"):
        scene.replace(**{"imaging.methods": ["rd", "omp"]})
    with pytest.raises(SceneError, match=r"imaging.formation: iadmm on the polar model takes the l2 loss"):
        scene.replace(**{"imaging.methods": ["iadmm_lad"]})
    ku = preset_scene("ku").replace(**{"imaging.methods": ["rd", "omp"], "imaging.formation": "auto"})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", clisar.MigrationWarning)
        sim = simulate(ku, device=device)
    out = image(sim, device=device)
    assert out["rd"].result.formation == "polar" and out["omp"].result.formation == "rd"
