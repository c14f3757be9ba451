"""The method registry is the one source of what each method accepts: reconstruct, scene
validation and reports read it; motion estimation runs once, before the solver; grouped options
equal the flat keywords."""

import ast
from pathlib import Path

import numpy as np
import pytest

import clisar
from clisar import imaging as im
from clisar.errors import ClisarValueError
from clisar.imaging import calls as calls_mod
from clisar.imaging import estimation, methods
from clisar.scene import DEFAULT_SCENE, SceneError

ROOT = Path(__file__).resolve().parents[1]
BUILTIN = ("rd", "omp", "admm", "iadmm", "fista", "sbl")


def _problem(seed=0, shape=(32, 32), missing=0.4):
    rng = np.random.default_rng(seed)
    r, c = shape
    x = np.zeros(shape, complex)
    x[rng.integers(0, r, 5), rng.integers(0, c, 5)] = 3 + rng.standard_normal(5)
    y = np.fft.fft2(x, norm="ortho") + 0.05 * (rng.standard_normal(shape) + 1j * rng.standard_normal(shape))
    return y.astype(np.complex64), rng.random(c) >= missing, np.fft.fftshift(x)


def test_every_builtin_method_is_registered_with_its_declaration():
    reg = methods.registered()
    assert tuple(n for n in reg if reg[n].builtin) == BUILTIN == im.METHODS
    assert reg["fista"].losses == ("l2", "huber") and reg["iadmm"].losses == ("l2", "lad", "huber")
    assert reg["omp"].lam == "threshold" and reg["rd"].lam == reg["sbl"].lam == "none"
    assert reg["iadmm"].penalties == ("adaptive", "residual_balancing") and reg["admm"].penalties == ("fixed",)
    assert reg["sbl"].formations == ("rd",) and "polar" in reg["iadmm"].formations
    assert methods.labels(plugins=False) == ("rd", "omp", "admm", "admm_lad", "admm_huber", "iadmm", "iadmm_lad",
                                             "iadmm_huber", "fista", "fista_huber", "sbl")
    # the defaults a call without max_iter/tol gets are the declared ones
    y, mask, _ = _problem()
    for name in ("admm", "fista", "sbl"):
        res = im.reconstruct(y, mask, method=name, engine="numpy", max_iter=None)
        assert res.iterations <= reg[name].max_iter


def _method_name_tests(path: Path) -> list:
    """Comparisons of an expression that mentions "method" with a built-in method's name."""
    tree = ast.parse(path.read_text())
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Compare):
            continue
        names = []
        for c in node.comparators:
            if isinstance(c, ast.Constant) and isinstance(c.value, str):
                names.append(c.value)
            elif isinstance(c, (ast.Tuple, ast.List, ast.Set)):
                names += [e.value for e in c.elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
        if "method" in ast.unparse(node.left) and set(names) & set(BUILTIN):
            where = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path.name
            found.append(f"{where}:{node.lineno}: {ast.unparse(node)}")
    return found


def test_no_module_outside_the_registry_tests_method_names():
    owners = {ROOT / "clisar" / "imaging" / "methods.py", ROOT / "clisar" / "imaging" / "builtin.py"}
    hits = [h for p in sorted((ROOT / "clisar").rglob("*.py")) if p not in owners for h in _method_name_tests(p)]
    assert not hits, "\n".join(hits)


def test_the_name_test_finder_finds_a_planted_one(tmp_path):
    planted = tmp_path / "x.py"
    planted.write_text('def f(res):\n    return res.method in ("admm", "fista")\n')
    assert _method_name_tests(planted) == ["x.py:2: res.method in ('admm', 'fista')"]


def test_motion_estimation_runs_once_before_the_solver(monkeypatch):
    y, mask, _ = _problem(1)
    calls = []
    real = estimation.estimate_motion

    def counting(*args, **kw):
        calls.append(kw["formation"])
        return real(*args, **kw)

    monkeypatch.setattr(calls_mod, "estimate_motion", counting)
    res = im.reconstruct(y, mask, method="iadmm", autofocus="pga", engine="numpy")
    assert calls == ["rd"] and res.motion is not None and res.motion.autofocus == "pga"
    assert res.autofocus == "pga" and res.phase_estimate_rad is res.motion.phase_estimate_rad
    assert res.autofocus_s == res.motion.runtime_s > 0 and res.runtime_s > res.autofocus_s
    # every argument is checked before the estimation's work
    calls.clear()
    with pytest.raises(ClisarValueError, match="tol: expected a finite number >= 0"):
        im.reconstruct(y, mask, method="iadmm", autofocus="pga", tol=-1.0)
    with pytest.raises(ClisarValueError, match="penalty: expected 'fixed' for method 'admm'"):
        im.reconstruct(y, mask, method="admm", range_alignment="correlation", penalty="adaptive")
    assert calls == []
    # without estimation: no stage, no motion result
    assert im.reconstruct(y, mask, method="iadmm", engine="numpy").motion is None and calls == []


def test_joint_estimation_solves_through_the_stage(monkeypatch):
    y, mask, _ = _problem(2, missing=0.0)
    res = im.reconstruct(y, mask, method="fista", autofocus="joint", engine="numpy", max_iter=50)
    assert res.motion.autofocus == "joint" and res.motion.iterations >= 1 and res.formation == "rd"
    assert res.motion.searched_on == "rd" and res.motion.phase_estimate_rad.shape == (32,)


def test_grouped_options_equal_the_flat_keywords():
    y, mask, truth = _problem(3)
    flat = im.reconstruct(y, mask, method="iadmm", rho=0.5, mu=20.0, tau=3.0, autofocus="pga", engine="numpy")
    grouped = im.reconstruct(y, mask, method="iadmm", engine="numpy",
                             penalty_settings=clisar.PenaltySettings(rho=0.5, mu=20.0, tau=3.0),
                             estimation=clisar.EstimationSettings(autofocus="pga"))
    np.testing.assert_array_equal(flat.image, grouped.image)
    assert flat.iterations == grouped.iterations
    np.testing.assert_array_equal(flat.motion.phase_estimate_rad, grouped.motion.phase_estimate_rad)
    with pytest.raises(ClisarValueError, match="estimation: given together with autofocus='pga'"):
        im.reconstruct(y, mask, autofocus="pga", estimation=clisar.EstimationSettings(autofocus="entropy"))
    with pytest.raises(ClisarValueError, match="penalty_settings: given together with rho=2.0"):
        im.reconstruct(y, mask, rho=2.0, penalty_settings=clisar.PenaltySettings())
    with pytest.raises(ClisarValueError, match="alpha: expected an over-relaxation factor in \\(0, 2\\)"):
        clisar.PenaltySettings(alpha=2.5)
    with pytest.raises(ClisarValueError, match="range_alignment: expected one of 'none', 'correlation', 'entropy'"):
        clisar.EstimationSettings(range_alignment="xcorr")


def test_sbl_through_reconstruct_and_a_scene():
    y, mask, truth = _problem(4)
    dev = im.reconstruct(y, mask, method="sbl", truth=truth)
    ref = im.reconstruct(y.astype(np.complex128), mask, method="sbl", truth=truth, engine="numpy")
    rd = im.reconstruct(y, mask, method="rd", truth=truth)
    assert dev.method == "sbl" and dev.iterations == ref.iterations and dev.converged
    assert np.linalg.norm(dev.image - ref.image) <= 1e-4 * np.linalg.norm(ref.image)
    assert dev.nmse < 0.2 * rd.nmse  # sparse Bayesian learning beats the zero-filled image
    assert dev.lam == 0.0 and len(dev.history) == dev.iterations
    estimated = im.reconstruct(y, mask, method="sbl", engine="numpy", options={"noise_var": "estimate"})
    assert estimated.iterations != ref.iterations
    with pytest.raises(ClisarValueError, match="options: sbl's noise_var expected 'rule', 'estimate' or a variance"):
        im.reconstruct(y, mask, method="sbl", options={"noise_var": -1.0})
    with pytest.raises(ClisarValueError, match="loss: 'lad' is a data term of admm and iadmm; method 'sbl'"):
        im.reconstruct(y, mask, method="sbl", loss="lad")
    im_spec = DEFAULT_SCENE.replace(**{"imaging.methods": ["sbl", "iadmm"], "imaging.sbl.max_iter": 40}).imaging
    s = im_spec.settings("sbl")
    assert s["method"] == "sbl" and s["max_iter"] == 40 and "lam" not in s and "loss" not in s
    with pytest.raises(SceneError, match="imaging.methods: 'sbl_lad' asks 'sbl' for the 'lad' loss"):
        DEFAULT_SCENE.replace(**{"imaging.methods": ["sbl_lad"]})
    with pytest.raises(SceneError, match=r"imaging.formation: 'polar' images with rd and the sparse solvers .* 'sbl'"):
        DEFAULT_SCENE.replace(**{"imaging.methods": ["sbl"], "imaging.formation": "polar"})


def test_a_device_engine_plugin_gets_device_arrays_and_the_same_operator():
    """A method declaring the "opencl" engine receives pyopencl arrays: its forward and adjoint
    are the masked unitary DFT on the device, equal to the NumPy ones."""
    import pyopencl.array as cla

    seen = {}

    def ista_device(problem):
        x = problem.zeros()
        assert isinstance(x, cla.Array) and isinstance(problem.data, cla.Array) and problem.queue is not None
        # the operators on arbitrary arrays, against the masked unitary DFT written here
        rng = np.random.default_rng(9)
        z = (rng.standard_normal(problem.shape) + 1j * rng.standard_normal(problem.shape)).astype(x.dtype)
        zd = cla.to_device(problem.queue, z)
        seen["forward"] = (problem.forward(zd).get(), np.where(problem.mask, np.fft.fft2(z, norm="ortho"), 0))
        seen["adjoint"] = (problem.adjoint(zd).get(), np.fft.ifft2(np.where(problem.mask, z, 0), norm="ortho"))
        for k in range(problem.max_iter):
            v = x - problem.adjoint(problem.forward(x) - problem.data)
            mag = abs(v).get(queue=problem.queue)
            shrink = np.maximum(1 - problem.lam / np.maximum(mag, 1e-30), 0).astype(v.dtype)
            x = v * cla.to_device(problem.queue, shrink)
            if problem.record(k, x):
                break
        return x

    def ista_host(problem):
        x = problem.zeros()
        for k in range(problem.max_iter):
            v = x - problem.adjoint(problem.forward(x) - problem.data)
            x = v * np.maximum(1 - problem.lam / np.maximum(abs(v), 1e-30), 0)
            if problem.record(k, x):
                break
        return x

    clisar.register_method("probe_device", engines=("opencl",), max_iter=60, tol=0.0)(ista_device)
    clisar.register_method("probe_host", max_iter=60, tol=0.0)(ista_host)
    try:
        y, mask, truth = _problem(5)
        dev = im.reconstruct(y, mask, method="probe_device", truth=truth)
        host = im.reconstruct(y, mask, method="probe_host", truth=truth)
        for name, (got, want) in seen.items():
            assert np.linalg.norm(got - want) <= 1e-5 * np.linalg.norm(want), name
        assert dev.engine == "opencl" and host.engine == "numpy" and dev.iterations == host.iterations == 60
        assert np.linalg.norm(dev.image - host.image) <= 1e-5 * np.linalg.norm(host.image)
        np.testing.assert_allclose(dev.history.objective, host.history.objective, rtol=1e-5)
        assert dev.lam == pytest.approx(host.lam, rel=1e-12) and dev.nmse < 0.5
        with pytest.raises(ClisarValueError, match="engine: method 'probe_device' .* takes 'opencl', got 'numpy'"):
            im.reconstruct(y, mask, method="probe_device", engine="numpy")
    finally:
        methods._REGISTRY.pop("probe_device", None)
        methods._REGISTRY.pop("probe_host", None)


def test_sbl_takes_the_noise_variance_of_the_noise_rule():
    """sbl's default σ² is σ_ψ²·N/n_obs: one pixel of Aᴴ·noise has variance σ²·n_obs/N, so on a
    sparse scene with known noise it lands on that noise's variance (the history's penalty
    column records it)."""
    rng = np.random.default_rng(6)
    r = c = 64
    x = np.zeros((r, c), complex)
    x[rng.integers(0, r, 6), rng.integers(0, c, 6)] = 5.0
    sigma2 = 0.04  # E|n|² per complex sample
    noise = np.sqrt(sigma2 / 2) * (rng.standard_normal((r, c)) + 1j * rng.standard_normal((r, c)))
    mask = rng.random(c) < 0.5
    res = im.reconstruct(np.fft.fft2(x, norm="ortho") + noise, mask, method="sbl", engine="numpy")
    assert res.history.penalty[0] == pytest.approx(sigma2, rel=0.15)
    assert np.all(res.history.penalty == res.history.penalty[0])  # fixed: not re-estimated
    given = im.reconstruct(np.fft.fft2(x, norm="ortho") + noise, mask, method="sbl", engine="numpy",
                           options={"noise_var": 0.5})
    assert np.all(given.history.penalty == 0.5)
