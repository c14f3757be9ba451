"""Back-projection: the device kernel against its NumPy twin, focusing where the range-Doppler
model smears (migration through many cells), and its argument checks."""

import dataclasses

import numpy as np
import pytest

import clisar
from clisar.errors import ClisarValueError
from clisar.imaging.backprojection import backproject_device, backproject_numpy
from clisar.imaging.bpforms import Backprojection

from synthetic import formation_scene_runs, migrating_scene, turntable

POINTS = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.5]])


@pytest.fixture(scope="module")
def small():
    return turntable(48, 40, POINTS, f0_hz=10e9, bandwidth_hz=0.4e9, prf_hz=20.0, rate_rad_s=np.deg2rad(2.0))


# single: float32 phasors after a float64 phase reduction; both: phasor steps between exact
# seeds every 32 frequencies (measured 1e-6 and 1.3e-12)
@pytest.mark.parametrize("precision, bound", [("single", 3e-6), ("double", 1e-11)])
def test_device_matches_the_numpy_twin(small, device, precision, bound):
    """Pulse mask, per-sample mask and a window: the kernel is the twin's sum to its precision.
    Uniform frequencies take the phasor-step path; a jittered frequency list the direct one."""
    geom, echo = small
    rng = np.random.default_rng(3)
    masks = [np.ones(echo.shape[1], bool), rng.random(echo.shape[1]) > 0.4, rng.random(echo.shape) > 0.5]
    for mask in masks:
        want = backproject_numpy(echo, mask, geom)
        got = backproject_device(echo, mask, geom, device=device, precision=precision)
        assert np.linalg.norm(got - want) / np.linalg.norm(want) < bound
    jittered = dataclasses.replace(geom, freqs_hz=geom.freqs_hz + np.random.default_rng(4).uniform(0, 1e5, echo.shape[0]))
    want = backproject_numpy(echo, masks[1], jittered)
    got = backproject_device(echo, masks[1], jittered, device=device, precision=precision)
    assert np.linalg.norm(got - want) / np.linalg.norm(want) < bound
    taper = np.outer(np.hanning(echo.shape[0]), np.hanning(echo.shape[1]))
    want = backproject_numpy(echo, masks[1], geom, weights=taper)
    got = backproject_device(echo, masks[1], geom, device=device, precision=precision, weights=taper)
    assert np.linalg.norm(got - want) / np.linalg.norm(want) < bound


def test_a_unit_scatterer_images_to_one_at_its_position(small, device):
    """Evaluated exactly at each scatterer (a 1-pixel grid), the image is 1 plus the others'
    sidelobes there (a few per cent at these separations), off-plane height included."""
    geom, echo = small
    for (r0, x0) in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
        v = backproject_device(echo, np.ones(echo.shape[1], bool), geom,
                               (np.array([r0]), np.array([x0])), device=device, precision="double")
        assert abs(abs(v[0, 0]) - 1.0) < 0.05, (r0, x0, v)


def test_wide_angle_corners_focus_where_range_doppler_smears(device):
    """10 GHz, 2 GHz bandwidth, 0.2 rad of rotation, points at the centre and at (±12 m, ±12 m):
    the corners migrate through ~30 range cells. Back-projection keeps every corner's peak
    within 1 dB of the centre's, on its true position; the range-Doppler image loses more than
    6 dB there."""
    pts = np.array([[0.0, 0.0, 0.0], [12.0, 12.0, 0.0], [-12.0, 12.0, 0.0], [12.0, -12.0, 0.0], [-12.0, -12.0, 0.0]])
    m = n = 384
    prf = 100.0
    geom, echo = turntable(m, n, pts, f0_hz=10e9, bandwidth_hz=2e9, prf_hz=prf, rate_rad_s=0.2 / (n / prf))
    rd = clisar.reconstruct(echo, np.ones(n, bool), method="rd", geometry=geom, device=device)
    rd_abs = np.abs(rd.image)
    cell_r, cell_x = geom.range_pixel_m, geom.cross_range_pixel_m

    def rd_peak(r0, x0):  # the RD image's largest value within 3 cells of the true position
        i = int(np.argmin(np.abs(rd.range_axis_m - r0)))
        j = int(np.argmin(np.abs(rd.cross_range_axis_m - x0)))
        return rd_abs[max(i - 3, 0):i + 4, max(j - 3, 0):j + 4].max()

    bp_peaks, rd_peaks = [], []
    for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
        rax = r0 + cell_r * np.arange(-4, 5) / 2
        xax = x0 + cell_x * np.arange(-4, 5) / 2
        res = clisar.reconstruct(echo, np.ones(n, bool), method="rd", formation="backprojection", geometry=geom,
                                 grid_m=(rax, xax), device=device)
        img = np.abs(res.image)
        i, j = np.unravel_index(np.argmax(img), img.shape)
        assert (i, j) == (4, 4), (r0, x0, i, j)  # the peak is on the scatterer
        bp_peaks.append(img.max())
        rd_peaks.append(rd_peak(r0, x0))
    bp_db = 20 * np.log10(np.array(bp_peaks) / bp_peaks[0])
    rd_db = 20 * np.log10(np.array(rd_peaks) / rd_peaks[0])
    assert np.all(np.abs(bp_db[1:]) <= 1.0), bp_db
    assert np.all(rd_db[1:] <= -6.0), rd_db


def test_bad_backprojection_arguments(small):
    geom, echo = small
    full = np.ones(echo.shape[1], bool)
    with pytest.raises(ClisarValueError, match="formation: 'backprojection' needs geometry="):
        clisar.reconstruct(echo, full, method="rd", formation="backprojection")
    with pytest.raises(ClisarValueError, match="formation: 'backprojection' images with method 'rd' or the sparse"):
        clisar.reconstruct(echo, full, method="omp", formation="backprojection", geometry=geom)
    with pytest.raises(ClisarValueError, match="formation: expected one of 'rd', 'polar', 'backprojection', 'auto', "
                                               "got 'polar2'"):
        clisar.reconstruct(echo, full, method="rd", formation="polar2", geometry=geom)
    with pytest.raises(ClisarValueError, match="grid_m: range_axis_m must be strictly ascending"):
        clisar.reconstruct(echo, full, method="rd", formation="backprojection", geometry=geom,
                           grid_m=(np.array([1.0, 0.0]), np.array([0.0])))
    with pytest.raises(ClisarValueError, match="grid_m: sets the grid of formation='polar' or 'backprojection'"):
        clisar.reconstruct(echo, full, method="rd", geometry=geom, grid_m=(np.array([0.0]), np.array([0.0])))
    with pytest.raises(ClisarValueError, match=r"geometry: made for 48 frequencies × 40 pulses, but data is 48 × 39"):
        clisar.reconstruct(echo[:, :39], full[:39], method="rd", formation="backprojection", geometry=geom)


def test_the_exact_operator_against_its_explicit_matrix(small, device):
    """The echo engine as A and back-projection as Aᴴ, against A written out from the formula
    (every pixel's exact range history): A·x, <A x, s> = <x, Aᴴ s>, and the step's ‖A‖² against
    the largest singular value (2.2 here, not the DFT's 1: migration correlates the pixel
    responses)."""
    from clisar.imaging.exact import ExactOperator

    geom, echo = small
    m, n = echo.shape
    mask = np.random.default_rng(6).random(n) > 0.3
    op = ExactOperator((m, n), mask, geom, None, device=device, precision="single", form=Backprojection("exact"))
    q = np.einsum("nij,pj->npi", geom.rotations, op.offsets_m)
    dr = np.linalg.norm(geom.los_m[:, None, :] + q, axis=2) - np.linalg.norm(geom.los_m, axis=1)[:, None]
    a = np.exp(-4j * np.pi * geom.freqs_hz[:, None, None] * dr[None] / clisar.C_M_S) / np.sqrt(m * n)
    a = (a * op.d[:, :, None]).reshape(m * n, -1)
    rng = np.random.default_rng(5)
    x = rng.standard_normal(op.image_shape) + 1j * rng.standard_normal(op.image_shape)
    s = np.where(op.d, rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n)), 0)
    y = op.forward(x)
    assert np.linalg.norm(y.ravel() - a @ x.ravel()) <= 1e-5 * np.linalg.norm(y)
    back = op.adjoint(s)
    assert np.linalg.norm(back.ravel() - a.conj().T @ s.ravel()) <= 1e-5 * np.linalg.norm(back)
    lhs, rhs = np.vdot(y, s), np.vdot(x, back)
    assert abs(lhs - rhs) <= 1e-5 * abs(lhs)
    top = np.linalg.svd(a, compute_uv=False)[0] ** 2
    assert top <= op.norm2() <= 1.15 * top  # an upper bound, within the 10 % margin and the estimate's


def test_sparse_imaging_on_the_exact_model_beats_the_range_doppler_model(device):
    """FISTA with the echo engine and back-projection as its operator focuses the migrating
    corners that FISTA on the range-Doppler model smears: ≥ 2 dB better NMSE against the truth
    map, and the corners ≥ 4 dB stronger (relative to the centre)."""
    geom, noisy, mask, truth = migrating_scene()
    out = {}
    for formation in ("rd", "backprojection"):
        res = clisar.reconstruct(noisy, mask, method="fista", formation=formation, geometry=geom, device=device)
        assert res.formation == formation and res.iterations > 0 and res.converged
        a = np.abs(res.image)
        peaks = []
        for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
            i, j = np.argmin(abs(res.range_axis_m - r0)), np.argmin(abs(res.cross_range_axis_m - x0))
            peaks.append(a[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].max())
        corners_db = 20 * np.log10(np.array(peaks[1:5]) / peaks[0])
        out[formation] = (clisar.nmse(res.image, truth, db=True, magnitude=True, gain_correct=True), corners_db)
    assert out["backprojection"][0] <= out["rd"][0] - 2.0, out
    assert np.all(out["backprojection"][1] >= out["rd"][1] + 4.0), out


def test_a_scene_images_by_back_projection(device):
    """imaging.formation = "backprojection" reaches the pipeline: rd back-projects and fista
    solves on the exact model, on the geometry's grid and axes; a method without an exact-model
    form is refused by the key."""
    from clisar.scene import SceneError

    scene = formation_scene_runs(device, "backprojection", ["rd", "fista"])
    with pytest.raises(SceneError, match=r"imaging.formation: 'backprojection' images with rd .* has 'omp'"):
        scene.replace(**{"imaging.methods": ["rd", "omp"]})
