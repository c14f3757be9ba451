"""Range-compressed (interpolated) back-projection: the device kernel against its NumPy twin, both
against exact back-projection within the stated error, the unit response at a scatterer, GEO and
short ranges (the kernel's Taylor form and its exact fallback), the "auto" choice, the argument
checks, and the sparse solvers on the exact model with the fast adjoint."""

import dataclasses

import numpy as np
import pytest

import clisar
from clisar.errors import ClisarValueError
from clisar.imaging import fastbp
from clisar.imaging.backprojection import backproject_numpy, pulse_inputs
from clisar.imaging.bpforms import Backprojection

from synthetic import migrating_scene, turntable

# scatterers spread over the grid (negative range offsets take the profile's wrap-around)
POINTS = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.5], [-4.4, 3.9, 0.0]])


def _rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def small():
    return turntable(48, 40, POINTS, f0_hz=10e9, bandwidth_hz=0.4e9, prf_hz=20.0, rate_rad_s=np.deg2rad(2.0))


@pytest.fixture(scope="module")
def mask(small):
    return np.random.default_rng(3).random(small[1].shape[1]) > 0.4


@pytest.mark.parametrize("kernel", ["cubic", "sinc"])
@pytest.mark.parametrize("precision, bound", [("single", 1e-5), ("double", 1e-11)])
def test_device_matches_the_numpy_twin(small, mask, device, kernel, precision, bound):
    """Pulse and per-sample masks and a taper: the kernel is the twin's sum to its precision."""
    geom, echo = small
    per_sample = np.random.default_rng(4).random(echo.shape) > 0.5
    taper = np.outer(np.hanning(echo.shape[0]), np.hanning(echo.shape[1]))
    for msk, w in ((mask, None), (per_sample, None), (mask, taper)):
        want = fastbp.backproject_interpolated_numpy(echo, msk, geom, weights=w, kernel=kernel)
        got = fastbp.backproject_interpolated_device(echo, msk, geom, device=device, precision=precision, weights=w,
                                                     kernel=kernel)
        assert _rel(got, want) < bound, (msk.shape, w is None)


@pytest.mark.parametrize("kernel, oversample", [("cubic", 2), ("cubic", 4), ("cubic", 8), ("sinc", 2), ("sinc", 8)])
def test_the_error_against_exact_back_projection_is_within_the_stated_one(small, mask, kernel, oversample):
    """The image's relative error against the direct sum is at most the stated worst-case
    interpolation error, and within 20 dB of it (the statement is not vacuous)."""
    geom, echo = small
    exact = backproject_numpy(echo, mask, geom)
    got = fastbp.backproject_interpolated_numpy(echo, mask, geom, oversample=oversample, kernel=kernel)
    stated = fastbp.interpolation_error(oversample, kernel)
    err = _rel(got, exact)
    assert err <= stated, (err, stated)
    assert err >= 0.1 * stated, (err, stated)


def test_the_stated_error_falls_with_oversampling_and_auto_takes_the_fast_form_below_1e_3():
    errs = [fastbp.interpolation_error(os_, "cubic") for os_ in (2, 4, 8, 16)]
    assert all(b < a / 10 for a, b in zip(errs, errs[1:])), errs
    assert fastbp.interpolation_error(8, "sinc") < fastbp.interpolation_error(8, "cubic")
    # cubic at 8: 3.9e-4 (measured −77 dB NMSE on a turntable); at 4: 6e-3
    assert fastbp.interpolation_error(8, "cubic") < fastbp.AUTO_MAX_ERROR < fastbp.interpolation_error(4, "cubic")


def test_a_unit_scatterer_images_to_one_at_its_position(small, device):
    """At each scatterer (a 1-pixel grid), the image is 1 plus the others' sidelobes, as the
    exact form gives it, to the stated error."""
    geom, echo = small
    full = np.ones(echo.shape[1], bool)
    for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
        grid = (np.array([r0]), np.array([x0]))
        v = fastbp.backproject_interpolated_device(echo, full, geom, grid, device=device, precision="double")[0, 0]
        exact = backproject_numpy(echo, full, geom, grid)[0, 0]
        assert abs(abs(v) - 1.0) < 0.05 and abs(v - exact) < 1e-3, (r0, x0, v, exact)


@pytest.mark.parametrize("range_m, taylor", [(3.6e7, True), (150.0, False)])
def test_geo_and_short_ranges(device, range_m, taylor):
    """At GEO (36 000 km) the kernel's Taylor form along each block holds; at 150 m it would not,
    and the kernel takes every pixel's exact range: both stay within the stated error of the
    exact image, and the device equals its twin."""
    geom, echo = turntable(48, 40, POINTS, f0_hz=10e9, bandwidth_hz=0.4e9, prf_hz=20.0,
                           rate_rad_s=np.deg2rad(2.0), range_m=range_m)
    full = np.ones(echo.shape[1], bool)
    _, _, pose, k2, _ = pulse_inputs(echo, full, geom)
    assert fastbp.taylor_ok(pose, k2, geom.range_axis_m, geom.cross_range_axis_m) is taylor
    exact = backproject_numpy(echo, full, geom)
    twin = fastbp.backproject_interpolated_numpy(echo, full, geom)
    got = fastbp.backproject_interpolated_device(echo, full, geom, device=device, precision="single")
    assert _rel(twin, exact) <= fastbp.interpolation_error()
    assert _rel(got, twin) < 1e-5


def test_reconstruct_takes_the_interpolated_form_by_default(small, mask, device):
    """formation="backprojection": "auto" is the interpolated form on uniform frequencies (within
    its stated error of "exact"), the exact form on any other frequency list; the result names
    the form taken."""
    geom, echo = small
    res = {f: clisar.reconstruct(echo, mask, method="rd", formation="backprojection", geometry=geom, device=device,
                                 backprojection=f) for f in ("auto", "exact", "interpolated")}
    assert res["auto"].backprojection == "interpolated" and res["exact"].backprojection == "exact"
    np.testing.assert_array_equal(res["auto"].image, res["interpolated"].image)
    assert _rel(res["auto"].image, res["exact"].image) <= fastbp.interpolation_error()
    sinc = clisar.reconstruct(echo, mask, method="rd", formation="backprojection", geometry=geom, device=device,
                              backprojection="interpolated", backprojection_kernel="sinc",
                              backprojection_oversample=4)
    assert _rel(sinc.image, res["exact"].image) <= fastbp.interpolation_error(4, "sinc")
    jittered = dataclasses.replace(geom, freqs_hz=geom.freqs_hz + np.random.default_rng(4).uniform(0, 1e5, echo.shape[0]))
    auto = clisar.reconstruct(echo, mask, method="rd", formation="backprojection", geometry=jittered, device=device)
    assert auto.backprojection == "exact"
    assert Backprojection("auto", 4).resolve(geom) == "exact"  # stated error 6e-3: above the 1e-3 bound


def test_bad_arguments_name_themselves(small, mask):
    geom, echo = small
    kw = dict(method="rd", formation="backprojection", geometry=geom)
    with pytest.raises(ClisarValueError, match="backprojection: expected one of 'auto', 'exact', 'interpolated', "
                                               "'factorized', got 'fast'"):
        clisar.reconstruct(echo, mask, backprojection="fast", **kw)
    with pytest.raises(ClisarValueError, match="backprojection_oversample: expected .* from 2 to 64, got 1"):
        clisar.reconstruct(echo, mask, backprojection_oversample=1, **kw)
    with pytest.raises(ClisarValueError, match="backprojection_kernel: expected one of 'cubic', 'sinc'"):
        clisar.reconstruct(echo, mask, backprojection_kernel="linear", **kw)
    with pytest.raises(ClisarValueError, match="backprojection: sets the form of formation='backprojection', got "
                                               "formation='polar'"):
        clisar.reconstruct(echo, mask, method="rd", formation="polar", geometry=geom, backprojection="exact")
    jittered = dataclasses.replace(geom, freqs_hz=geom.freqs_hz + np.random.default_rng(4).uniform(0, 1e5, echo.shape[0]))
    with pytest.raises(ClisarValueError, match="backprojection: the interpolated form needs uniformly spaced "
                                               "frequencies .* use backprojection='exact'"):
        clisar.reconstruct(echo, mask, method="rd", formation="backprojection", geometry=jittered,
                           backprojection="interpolated")


@pytest.mark.parametrize("kernel", ["cubic", "sinc"])
def test_the_projection_is_the_transpose_and_the_echo(small, device, kernel):
    """project_interpolated is the exact transpose of the interpolated back-projection (before
    its 1/n_obs): <F x, s> = <x, Fᴴ s> to rounding; it equals the echo engine's direct sum of the
    pixels to the stated error; the device equals its twin."""
    geom, _ = small
    rng = np.random.default_rng(8)
    m, n = geom.freqs_hz.size, geom.los_m.shape[0]
    pulses = rng.random(n) > 0.4
    shape = (geom.range_axis_m.size, geom.cross_range_axis_m.size)
    x = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    s = np.where(pulses, rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n)), 0)
    fx = fastbp.project_interpolated_numpy(x, geom, None, pulses, kernel=kernel)
    fhs = fastbp.backproject_interpolated_numpy(s, pulses, geom, kernel=kernel) * (m * pulses.sum())
    assert abs(np.vdot(fx, s) - np.vdot(x, fhs)) <= 1e-12 * abs(np.vdot(fx, s))
    pix = clisar.imaging.backprojection.pixel_offsets_m(geom, geom.range_axis_m, geom.cross_range_axis_m)
    echo = clisar.echo_from_poses(pix, x.ravel(), geom.freqs_hz, geom.los_m, geom.rotations, compensate=True,
                                  precision="double", method="direct")
    assert _rel(fx, np.where(pulses, echo, 0)) <= fastbp.interpolation_error(8, kernel)
    assert np.all(fx[:, ~pulses] == 0)
    for precision, bound in (("single", 3e-6), ("double", 1e-10)):
        got = fastbp.project_interpolated_device(x, geom, None, pulses, device=device, precision=precision,
                                                 kernel=kernel)
        assert _rel(got, fx) < bound, precision


def test_the_fast_pair_against_the_explicit_matrix(small, device):
    """The exact operator with the interpolated form: A·x and Aᴴ·s against A written out from the
    formula, to the stated error, and <A x, s> = <x, Aᴴ s> (a true adjoint pair)."""
    from clisar.imaging.exact import ExactOperator

    geom, echo = small
    m, n = echo.shape
    msk = np.random.default_rng(6).random(n) > 0.3
    op = ExactOperator((m, n), msk, geom, None, device=device, precision="single", form=Backprojection("interpolated"))
    q = np.einsum("nij,pj->npi", geom.rotations, op.offsets_m)
    dr = np.linalg.norm(geom.los_m[:, None, :] + q, axis=2) - np.linalg.norm(geom.los_m, axis=1)[:, None]
    a = np.exp(-4j * np.pi * geom.freqs_hz[:, None, None] * dr[None] / clisar.C_M_S) / np.sqrt(m * n)
    a = (a * op.d[:, :, None]).reshape(m * n, -1)
    rng = np.random.default_rng(5)
    s = np.where(op.d, rng.standard_normal((m, n)) + 1j * rng.standard_normal((m, n)), 0)
    x = rng.standard_normal(op.image_shape) + 1j * rng.standard_normal(op.image_shape)
    back, y = op.adjoint(s), op.forward(x)
    assert _rel(back.ravel(), a.conj().T @ s.ravel()) <= fastbp.interpolation_error()
    assert _rel(y.ravel(), a @ x.ravel()) <= fastbp.interpolation_error()
    assert abs(np.vdot(y, s) - np.vdot(x, back)) <= 1e-5 * abs(np.vdot(y, s))


def test_sparse_imaging_on_the_exact_model_with_the_fast_adjoint(device):
    """FISTA on the exact model with the interpolated adjoint lands on the image of the exact
    adjoint: the same NMSE against the truth map to 0.1 dB, the images −30 dB apart."""
    geom, noisy, mask, truth = migrating_scene()
    out = {}
    for form in ("exact", "interpolated"):
        res = clisar.reconstruct(noisy, mask, method="fista", formation="backprojection", geometry=geom, device=device,
                                 backprojection=form, max_iter=60)
        assert res.backprojection == form
        out[form] = res
    nm = {f: clisar.nmse(r.image, truth, db=True, magnitude=True, gain_correct=True) for f, r in out.items()}
    assert abs(nm["interpolated"] - nm["exact"]) <= 0.1, nm
    assert clisar.nmse(out["interpolated"].image, out["exact"].image, db=True) <= -30


def test_a_scene_passes_the_form_to_reconstruct():
    from clisar.scene import Scene

    scene = Scene().replace(**{"imaging.formation": "backprojection", "imaging.methods": ["rd", "fista"],
                                       "imaging.backprojection": "exact", "imaging.backprojection_oversample": 16,
                                       "imaging.backprojection_kernel": "sinc"})
    for label in ("rd", "fista"):
        s = scene.imaging.settings(label)
        assert (s["backprojection"], s["backprojection_oversample"], s["backprojection_kernel"]) == ("exact", 16.0, "sinc")
    assert "backprojection" not in Scene().imaging.settings("rd")
