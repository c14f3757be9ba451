"""Factorized back-projection: the device kernels against their NumPy twin, both against the exact
back-projection sum (full, sparse and per-sample apertures, odd sizes, GEO range), a point
scatterer's peak, and the refusals."""

import dataclasses

import numpy as np
import pytest

from clisar.constants import C_M_S
from clisar.errors import ClisarValueError
from clisar.imaging import ffbp
from clisar.imaging.backprojection import backproject_device, backproject_numpy, image_grid
from clisar.imaging.ffbp import factorized_device, factorized_numpy

from synthetic import rel, turntable

#: the accuracy the defaults promise against the exact sum (NMSE, dB)
BOUND_DB = -30.0


def nmse_db(a, b):
    return 10.0 * np.log10(np.sum(np.abs(a - b) ** 2) / np.sum(np.abs(b) ** 2))


def points(k, extent_m, seed):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-extent_m, extent_m, k), rng.uniform(-extent_m, extent_m, k),
                            rng.uniform(-0.3, 0.3, k)])


def scene(m=64, n=96, *, range_m=1e6, seed=0):
    """10 GHz, 1 GHz in m steps, 0.1 rad over n pulses (cells ≈ 0.15 m, ~3 cells of migration at
    the edges), 20 points within ±4 m; the geometry's own grid."""
    return turntable(m, n, points(20, 4.0, seed), f0_hz=10e9, bandwidth_hz=1e9 * m / 64, prf_hz=50.0,
                     rate_rad_s=0.1 / (n / 50.0), range_m=range_m)


@pytest.fixture(scope="module")
def tt():
    geom, echo = scene()
    return geom, echo, backproject_numpy(echo, np.ones(echo.shape[1], bool), geom)


def test_the_tree_has_merges_and_covers_the_image(tt):
    """The default plan of the fixture factorizes (leaves, merges, a last level of two nodes) and
    every level's sub-image grid holds the whole image in its own coordinates."""
    geom, echo, _ = tt
    rax, xax = image_grid(geom)
    k2 = 2.0 * geom.freqs_hz / C_M_S
    plan = ffbp._plan(geom, k2, rax, xax, ffbp.DEFAULT_UPSAMPLE, ffbp.DEFAULT_TAPS, None, echo.shape[1])
    assert len(plan.levels) >= 3 and plan.levels[-1].nodes.shape[0] == 2
    counts = [lev.nodes.shape[0] for lev in plan.levels]
    assert counts == [2 * c for c in counts[1:]] + [2]
    rr, xx = np.meshgrid(rax, xax, indexing="ij")
    for lev in plan.levels:
        assert lev.bounds[0, 0] == 0 and lev.bounds[-1, 1] == echo.shape[1]
        assert np.array_equal(lev.bounds[1:, 0], lev.bounds[:-1, 1])
        rho, xi = ffbp._forward(lev.nodes[:, None, :], rr.ravel()[None], xx.ravel()[None])
        u = (rho - lev.nodes[:, 7:8]) / lev.d_rho
        v = (xi - lev.nodes[:, 8:9]) / lev.d_xi
        assert u.min() >= 0 and u.max() <= lev.n_rho - 1 and v.min() >= 0 and v.max() <= lev.n_xi - 1
    # the inverse of the node coordinates is exact
    node = plan.levels[0].nodes[3]
    rho, xi = ffbp._forward(node, rr.ravel(), xx.ravel())
    r, x = ffbp._inverse(node, rho, xi)
    assert np.abs(r - rr.ravel()).max() < 1e-9 and np.abs(x - xx.ravel()).max() < 1e-9


@pytest.mark.parametrize("precision, bound", [("single", 1e-5), ("double", 1e-10)])
def test_device_matches_the_numpy_twin(tt, device, precision, bound):
    """Full aperture, a pulse mask, a per-sample mask with a taper: the kernels compute the
    twin's image to their precision."""
    geom, echo, _ = tt
    rng = np.random.default_rng(3)
    taper = np.outer(np.hanning(echo.shape[0] + 2)[1:-1], np.hanning(echo.shape[1] + 2)[1:-1])
    cases = [(np.ones(echo.shape[1], bool), None), (rng.random(echo.shape[1]) > 0.5, None),
             (rng.random(echo.shape) > 0.3, taper)]
    for mask, weights in cases:
        want = factorized_numpy(echo, mask, geom, weights=weights)
        got = factorized_device(echo, mask, geom, device=device, precision=precision, weights=weights)
        assert rel(got, want) < bound


def test_both_match_exact_backprojection(tt, device):
    """Defaults: the factorized image is within −30 dB (NMSE) of the exact sum, twin and device;
    more taps or a finer sampling bring it closer (the error is the interpolation's)."""
    geom, echo, ref = tt
    full = np.ones(echo.shape[1], bool)
    twin = factorized_numpy(echo, full, geom)
    dev = factorized_device(echo, full, geom, device=device)
    assert nmse_db(twin, ref) < BOUND_DB and nmse_db(dev, ref) < BOUND_DB
    finer = factorized_device(echo, full, geom, device=device, precision="double", upsample=2.5)
    assert nmse_db(finer, ref) < nmse_db(dev, ref) - 10.0
    coarse = factorized_device(echo, full, geom, device=device, taps=4)
    assert nmse_db(coarse, ref) > nmse_db(dev, ref) + 5.0


@pytest.mark.parametrize("leaf", [1, 4, 16, 200])
def test_any_leaf_size(tt, device, leaf):
    """From one pulse per leaf (the most merges) to a single leaf holding every pulse (no merge):
    the same image within the bound."""
    geom, echo, ref = tt
    img = factorized_device(echo, np.ones(echo.shape[1], bool), geom, device=device, leaf=leaf)
    assert nmse_db(img, ref) < BOUND_DB + (3.0 if leaf == 1 else 0.0)


def test_sparse_and_per_sample_apertures(tt, device):
    """Missing pulses are zero profiles: 40 % of the pulses (an empty leaf among them) and a
    per-sample mask with weights are within the bound of the exact sum, normalised by the
    observed samples; nothing observed gives zeros."""
    geom, echo, _ = tt
    n = echo.shape[1]
    mask = np.random.default_rng(7).random(n) > 0.6
    mask[8:24] = False  # at least one leaf without any pulse
    ref = backproject_device(echo, mask, geom, device=device, precision="double")
    assert nmse_db(factorized_device(echo, mask, geom, device=device), ref) < BOUND_DB
    assert nmse_db(factorized_numpy(echo, mask, geom), ref) < BOUND_DB
    per_sample = np.random.default_rng(8).random(echo.shape) > 0.5
    w = np.random.default_rng(9).uniform(0.5, 1.5, echo.shape)
    ref = backproject_device(echo, per_sample, geom, device=device, precision="double", weights=w)
    assert nmse_db(factorized_device(echo, per_sample, geom, device=device, weights=w), ref) < BOUND_DB
    none = factorized_device(echo, np.zeros(n, bool), geom, device=device)
    assert none.shape == ref.shape and not none.any()


def test_an_off_centre_point_peaks_on_its_pixel_with_amplitude_one(device):
    """A unit point 3 m off the centre in range and cross-range (and 0.4 m off the plane), imaged
    on a grid of half cells around it: the peak is on the point, |peak| ≈ 1."""
    pt = np.array([[2.6, -3.1, 0.4]])
    geom, echo = turntable(64, 96, pt, f0_hz=10e9, bandwidth_hz=1e9, prf_hz=50.0, rate_rad_s=0.1 / (96 / 50.0))
    r0, x0 = geom.scatterer_range_m[0], geom.scatterer_cross_range_m[0]
    assert abs(r0) > 2.0 and abs(x0) > 2.0
    grid = (r0 + geom.range_pixel_m * np.arange(-6, 7) / 2, x0 + geom.cross_range_pixel_m * np.arange(-6, 7) / 2)
    full = np.ones(96, bool)
    for img in (factorized_device(echo, full, geom, grid, device=device), factorized_numpy(echo, full, geom, grid)):
        i, j = np.unravel_index(np.argmax(np.abs(img)), img.shape)
        assert (i, j) == (6, 6)
        assert abs(abs(img[6, 6]) - 1.0) < 0.01
        assert abs(np.angle(img[6, 6])) < 0.02


@pytest.mark.parametrize("m, n, range_m", [(63, 77, 1e6), (64, 96, 3.6e7)])
def test_odd_sizes_and_geo_range(device, m, n, range_m):
    """An odd number of frequencies and of pulses (uneven leaves), and a target at GEO range
    (|c| ≈ 3.6e7 m: the coordinates stay exact): within the bound of the exact sum."""
    geom, echo = scene(m, n, range_m=range_m, seed=1)
    full = np.ones(n, bool)
    ref = backproject_device(echo, full, geom, device=device, precision="double")
    assert nmse_db(factorized_device(echo, full, geom, device=device), ref) < BOUND_DB
    assert nmse_db(factorized_device(echo, full, geom, device=device, precision="double"), ref) < BOUND_DB


def test_refusals(tt, device):
    geom, echo, _ = tt
    full = np.ones(echo.shape[1], bool)
    jitter = np.random.default_rng(4).uniform(0, 1e5, echo.shape[0])
    jittered = dataclasses.replace(geom, freqs_hz=geom.freqs_hz + jitter)
    for fn in (factorized_numpy, lambda *a: factorized_device(*a, device=device)):
        with pytest.raises(ClisarValueError, match=r'freqs: .*uniformly spaced.*backprojection="exact"'):
            fn(echo, full, jittered)
    with pytest.raises(ClisarValueError, match="taps: expected 2, 4 or 8"):
        factorized_numpy(echo, full, geom, taps=6)
    with pytest.raises(ClisarValueError, match="upsample: expected"):
        factorized_numpy(echo, full, geom, upsample=0.9)
    with pytest.raises(ClisarValueError, match="oversample: expected an integer"):
        factorized_numpy(echo, full, geom, oversample=1)
    with pytest.raises(ClisarValueError, match="leaf: expected a positive"):
        factorized_numpy(echo, full, geom, leaf=0)
    with pytest.raises(ClisarValueError, match="precision: expected 'single' or 'double'"):
        factorized_device(echo, full, geom, device=device, precision="half")


def test_program_variants_build(device):
    """The programs the kernel pre-build registers: one per precision, built here."""
    variants = ffbp._program_variants(device)
    assert len(variants) == (2 if device.fp64 else 0)
    for source, defines in variants:
        for name in ("ffbp_leaves", "ffbp_merge", "ffbp_output"):
            device.kernel(source, name, defines)


def test_reconstruct_with_the_factorized_form(tt, device):
    """``reconstruct(..., formation="backprojection", backprojection="factorized")``: method rd's
    image is the factorized one (named in the result) within the bound of the exact form; the
    sparse solvers refuse it as their adjoint (its −30 dB would bias every iteration), and the
    settings it cannot take are refused by name before any work."""
    import clisar

    geom, echo, ref = tt
    full = np.ones(echo.shape[1], bool)
    kw = dict(formation="backprojection", geometry=geom, device=device)
    res = clisar.reconstruct(echo, full, method="rd", backprojection="factorized", **kw)
    assert res.backprojection == "factorized"
    np.testing.assert_allclose(res.image, factorized_device(echo, full, geom, device=device).astype(res.image.dtype),
                               rtol=0, atol=1e-6 * np.abs(res.image).max())
    assert nmse_db(res.image, ref) < BOUND_DB
    with pytest.raises(ClisarValueError, match=r"backprojection: the sparse solvers .* 'factorized' is stated to "
                                               r"0\.032.*method='fista'"):
        clisar.reconstruct(echo, full, method="fista", backprojection="factorized", **kw)
    with pytest.raises(ClisarValueError, match="backprojection_kernel: the factorized form .* got 'sinc'"):
        clisar.reconstruct(echo, full, method="rd", backprojection="factorized", backprojection_kernel="sinc", **kw)
    with pytest.raises(ClisarValueError, match="backprojection_oversample: the factorized form takes a whole"):
        clisar.reconstruct(echo, full, method="rd", backprojection="factorized", backprojection_oversample=6.5, **kw)


def test_a_scene_refuses_what_the_factorized_form_cannot_do():
    """Scene validation, before any simulation: the factorized form for a sparse solver, with the
    sinc kernel or a fractional oversampling, each named by its key; rd alone is accepted."""
    from clisar.scene import Scene, SceneError

    base = {"imaging.formation": "backprojection", "imaging.backprojection": "factorized"}
    assert Scene().replace(**base, **{"imaging.methods": ["rd"]}).imaging.settings("rd")["backprojection"] == \
        "factorized"
    with pytest.raises(SceneError, match=r"imaging.backprojection: the sparse solvers .* imaging.methods has 'fista'"):
        Scene().replace(**base, **{"imaging.methods": ["rd", "fista"]})
    with pytest.raises(SceneError, match="imaging.backprojection_kernel: the factorized form .* got 'sinc'"):
        Scene().replace(**base, **{"imaging.methods": ["rd"], "imaging.backprojection_kernel": "sinc"})
    with pytest.raises(SceneError, match="imaging.backprojection_oversample: the factorized form takes a whole"):
        Scene().replace(**base, **{"imaging.methods": ["rd"], "imaging.backprojection_oversample": 4.5})
