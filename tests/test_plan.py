"""Imaging plans and batched solves: a batch gives, problem by problem, what single solves give.

The scene is the acceptance's in miniature: point targets through the unitary DFT, per-sample
Middleton Class A noise, and a different missing-pulse (or per-sample) mask per problem, so
the problems stop at different iterations and the freezing of converged ones is exercised.
"""

from __future__ import annotations

import numpy as np
import pytest

import clisar
from clisar.errors import ClisarValueError
from clisar.imaging import batch as _batch
from clisar.imaging import plan as _plan

M, N, B = 48, 40, 5


def _scene(seed=0, b=B, m=M, n=N, per_sample=False, dtype=np.complex64):
    rng = np.random.default_rng(seed)
    data, masks, truths = [], [], []
    for i in range(b):
        x = np.zeros((m, n), complex)
        x[rng.integers(0, m, 8), rng.integers(0, n, 8)] = rng.uniform(0.5, 1.0, 8) * np.exp(2j * np.pi * rng.random(8))
        y = np.fft.fft2(x, norm="ortho")
        p = float(np.mean(np.abs(y) ** 2))
        y = y + clisar.class_a_noise((m, n), A=0.1, gamma=0.1, power=p * (0.2 + 0.3 * i), seed=seed * 100 + i,
                                     method="numpy")
        data.append(y.astype(dtype))
        masks.append(rng.random((m, n)) < 0.5 if per_sample else rng.random(n) < 0.4)
        truths.append(np.fft.fftshift(x))
    return np.stack(data), np.stack(masks), np.stack(truths)


CASES = [("iadmm", "l2"), ("admm", "l2"), ("iadmm", "lad"), ("admm", "lad"), ("iadmm", "huber"), ("fista", "l2"),
         ("fista", "huber")]


def _same(batched, singles, rel=1e-5):
    assert len(batched) == len(singles)
    for r, s in zip(batched, singles):
        assert r.iterations == s.iterations
        assert r.converged == s.converged
        assert r.lam == pytest.approx(s.lam, rel=1e-12)
        assert r.penalty == s.penalty and r.lam_rule == s.lam_rule
        scale = max(float(np.linalg.norm(s.image)), 1e-30)
        assert float(np.linalg.norm(r.image - s.image)) <= rel * scale
        assert len(r.history) == len(s.history)
        for field in ("objective", "primal_residual", "dual_residual", "penalty", "nmse"):
            np.testing.assert_allclose(getattr(r.history, field), getattr(s.history, field), rtol=1e-12, atol=0)
        assert r.nmse == pytest.approx(s.nmse, rel=1e-5)


@pytest.mark.parametrize("method,loss", CASES)
def test_batch_equals_single_solves(method, loss):
    data, masks, truths = _scene(1)
    plan = clisar.ImagingPlan((M, N), method=method, loss=loss)
    res = plan.solve(data, masks, truth=truths)
    assert isinstance(res, clisar.ImagingResults) and len(res) == B
    singles = [clisar.reconstruct(data[i], masks[i], method=method, loss=loss, truth=truths[i]) for i in range(B)]
    _same(res, singles)
    its = [r.iterations for r in res]
    assert len(set(its)) > 1, its  # the problems stop at different iterations
    assert len(res.chunks) == 1  # one batch


@pytest.mark.parametrize("method,loss", [("iadmm", "l2"), ("iadmm", "lad"), ("fista", "l2")])
def test_numpy_twin_batch_equals_numpy_single(method, loss):
    data, masks, truths = _scene(2, b=3, m=32, n=24)
    res = clisar.ImagingPlan((32, 24), method=method, loss=loss, engine="numpy").solve(data, masks, truth=truths)
    singles = [clisar.reconstruct(data[i], masks[i], method=method, loss=loss, truth=truths[i], engine="numpy")
               for i in range(3)]
    _same(res, singles, rel=1e-10)


@pytest.mark.parametrize("method,loss", [("iadmm", "l2"), ("iadmm", "lad")])
def test_device_batch_agrees_with_numpy_twin(method, loss):
    data, masks, truths = _scene(3, b=4)
    dev = clisar.ImagingPlan((M, N), method=method, loss=loss).solve(data, masks, truth=truths)
    ref = clisar.ImagingPlan((M, N), method=method, loss=loss, engine="numpy").solve(data, masks, truth=truths)
    for d, r in zip(dev, ref):
        assert abs(d.iterations - r.iterations) <= max(2, r.iterations // 10)
        assert np.linalg.norm(d.image - r.image) <= 2e-3 * np.linalg.norm(r.image)


def test_per_sample_masks_and_mixed_forms():
    """Per-sample masks run the 2-D form, per-pulse ones the separable form: one batch each."""
    d1, m1, t1 = _scene(4, b=3)
    d2, m2, t2 = _scene(5, b=3, per_sample=True)
    data = np.concatenate([d1, d2])
    masks = np.concatenate([np.broadcast_to(m1[:, None, :], (3, M, N)), m2])
    truths = np.concatenate([t1, t2])
    res = clisar.ImagingPlan((M, N), method="iadmm").solve(data, masks, truth=truths)
    singles = [clisar.reconstruct(data[i], masks[i], truth=truths[i]) for i in range(6)]
    _same(res, singles)
    assert sorted(len(c) for c in res.chunks) == [3, 3]


@pytest.mark.parametrize("shape", ["shared2d", "shared1d", "pulse", "pulse3d"])
def test_mask_shapes(shape):
    data, masks, _ = _scene(6, b=3)
    given = {"shared2d": np.broadcast_to(masks[0], (M, N)), "shared1d": masks[0], "pulse": masks,
             "pulse3d": masks[:, None, :]}[shape]
    res = clisar.ImagingPlan((M, N)).solve(data, given)
    for i, r in enumerate(res):
        mk = masks[0] if shape.startswith("shared") else masks[i]
        s = clisar.reconstruct(data[i], mk)
        assert r.iterations == s.iterations
        np.testing.assert_allclose(r.image, s.image, rtol=0, atol=1e-6 * np.abs(s.image).max())


def test_zero_problem_and_lam_above_max_in_a_batch():
    """A problem that a single solve does not iterate (all-zero data, λ ≥ λ_max) is the zero
    image in a batch too, beside problems that iterate."""
    data, masks, _ = _scene(7, b=3)
    data[1] = 0
    res = clisar.ImagingPlan((M, N), method="iadmm").solve(data, masks)
    assert res[1].iterations == 0 and not np.any(res[1].image)
    assert res[0].iterations > 0 and res[2].iterations > 0
    hi = clisar.ImagingPlan((M, N), method="fista", lam=1.5).solve(data, masks)
    assert all(r.iterations == 0 and not np.any(r.image) for r in hi)


def test_callback_stops_one_problem():
    data, masks, truths = _scene(8, b=3)
    seen = []

    def stop_second(rec):
        seen.append((rec["problem"], rec["iteration"]))
        return rec["problem"] == 1 and rec["iteration"] == 3

    res = clisar.ImagingPlan((M, N), method="iadmm", loss="lad").solve(data, masks, callback=stop_second)
    assert res[1].iterations == 3 and not res[1].converged
    single = clisar.reconstruct(data[1], masks[1], loss="lad", callback=lambda r: r["iteration"] == 3)
    np.testing.assert_array_equal(res[1].image, single.image)
    assert res[0].iterations > 3 and res[2].iterations > 3
    assert (0, res[0].iterations) in seen


def test_check_every_gives_identical_results():
    """The device-side stopping test read back every k iterations (the GPU path) gives the same
    results as reading it every iteration."""
    pytest.importorskip("pyvkfft")
    data, masks, truths = _scene(9, b=4)
    one = clisar.ImagingPlan((M, N), loss="lad", fft="vkfft", check_every=1).solve(data, masks, truth=truths)
    many = clisar.ImagingPlan((M, N), loss="lad", fft="vkfft", check_every=16).solve(data, masks, truth=truths)
    for a, b in zip(one, many):
        assert a.iterations == b.iterations
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.history.objective, b.history.objective)


def test_memory_budget_splits_never_refuses():
    data, masks, truths = _scene(10, b=5)
    plan = clisar.ImagingPlan((M, N), memory_budget_bytes=1)
    res = plan.solve(data, masks, truth=truths)
    assert [len(c) for c in res.chunks] == [1] * 5  # one problem per chunk, all solved
    per = plan.memory_bytes(1)
    plan2 = clisar.ImagingPlan((M, N), memory_budget_bytes=2 * per)
    res2 = plan2.solve(data, masks, truth=truths)
    assert [len(c) for c in res2.chunks] == [2, 2, 1]
    assert plan2.batch_size() == 2
    for a, b in zip(res, res2):
        assert a.iterations == b.iterations
        np.testing.assert_array_equal(a.image, b.image)
    assert plan.memory_bytes(64) == 64 * per
    assert per > 4 * M * N * 8  # at least the grid buffers of one problem


def test_problem_by_problem_methods_through_the_plan():
    data, masks, truths = _scene(11, b=3)
    for method in ("rd", "omp", "sbl"):
        res = clisar.ImagingPlan((M, N), method=method).solve(data, masks, truth=truths)
        assert len(res.chunks) == 3
        for i, r in enumerate(res):
            s = clisar.reconstruct(data[i], masks[i], method=method, truth=truths[i])
            assert r.iterations == s.iterations
            np.testing.assert_allclose(r.image, s.image, rtol=0, atol=1e-6 * max(np.abs(s.image).max(), 1e-30))


def test_plan_reuse_and_single_solve():
    data, masks, truths = _scene(12, b=2)
    plan = clisar.ImagingPlan((M, N), method="iadmm", loss="lad")
    a = plan.solve(data[0], masks[0], truth=truths[0])
    b = plan.solve(data[0], masks[0], truth=truths[0])
    assert isinstance(a, clisar.ImagingResult)
    np.testing.assert_array_equal(a.image, b.image)
    assert b.setup_s < a.setup_s + 1.0
    s = clisar.reconstruct(data[0], masks[0], loss="lad", truth=truths[0])
    np.testing.assert_array_equal(a.image, s.image)


def test_reconstruct_is_a_cached_plan():
    data, masks, _ = _scene(13, b=1)
    clisar.reconstruct(data[0], masks[0], method="admm", max_iter=7)
    before = dict(_plan._CACHE.plans)
    clisar.reconstruct(data[0], masks[0], method="admm", max_iter=7)
    assert dict(_plan._CACHE.plans).keys() == before.keys()
    key = [k for k in before if ("max_iter", 7) in k and ("method", "admm") in k]
    assert len(key) == 1


def test_bad_inputs_name_the_argument():
    data, masks, _ = _scene(14, b=2)
    with pytest.raises(ClisarValueError, match="shape"):
        clisar.ImagingPlan((M,))
    with pytest.raises(ClisarValueError, match="loss"):
        clisar.ImagingPlan((M, N), method="omp", loss="lad")
    with pytest.raises(ClisarValueError, match="memory_budget_bytes"):
        clisar.ImagingPlan((M, N), memory_budget_bytes=-1)
    with pytest.raises(ClisarValueError, match="check_every"):
        clisar.ImagingPlan((M, N), check_every=0)
    plan = clisar.ImagingPlan((M, N))
    with pytest.raises(ClisarValueError, match=r"data: this plan images \(48, 40\)"):
        plan.solve(data[:, :, :10], masks)
    with pytest.raises(ClisarValueError, match="mask: expected shape"):
        plan.solve(data, masks[:, :5])
    with pytest.raises(ClisarValueError, match="truth"):
        plan.solve(data, masks, truth=np.ones((3, M, N)))
    with pytest.raises(ClisarValueError, match="ImagingPlan"):
        clisar.reconstruct(data, masks)


def test_runs_of_active_problems():
    assert _batch._runs(np.array([True, True, False, True, False, False, True])) == [(0, 2), (3, 4), (6, 7)]
    assert _batch._runs(np.zeros(3, bool)) == []
    assert _batch.split(5, 10, 25) == [(0, 2), (2, 4), (4, 5)]
    assert _batch.split(3, 10, 1) == [(0, 1), (1, 2), (2, 3)]


def test_per_problem_lam_grid_in_one_batch():
    data, masks, truths = _scene(15, b=2)
    grid = [0.02, 0.05, 0.1]
    stacked = np.repeat(data, 3, axis=0)
    res = clisar.ImagingPlan((M, N), method="iadmm").solve(stacked, np.repeat(masks, 3, axis=0),
                                                          lam=np.tile(grid, 2))
    assert len(res.chunks) == 1
    for i, r in enumerate(res):
        s = clisar.reconstruct(data[i // 3], masks[i // 3], lam=grid[i % 3])
        assert r.lam_rel == pytest.approx(grid[i % 3]) and r.iterations == s.iterations
        np.testing.assert_array_equal(r.image, s.image)
    with pytest.raises(ClisarValueError, match="lam: expected one number or one per problem"):
        clisar.ImagingPlan((M, N)).solve(stacked, np.repeat(masks, 3, axis=0), lam=[0.1, 0.2])
    with pytest.raises(ClisarValueError, match="lam: method 'rd' takes no sparsity weight"):
        clisar.ImagingPlan((M, N), method="rd").solve(data, masks, lam=0.1)
