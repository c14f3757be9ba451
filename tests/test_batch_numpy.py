"""The batched NumPy solvers (clisar.imaging.batch_numpy) against the single-problem references
they batch: admm.solve_numpy, robust.solve_numpy (LAD, Huber) and fista.solve_numpy, problem by
problem — iteration counts, convergence flags, images and history rows, with problems that stop
at different iterations (so the freezing of finished problems is exercised), a callback that
stops one problem, and a batch of one. Synthetic data: on-grid point targets through the unitary
2-D DFT, complex Gaussian noise, one problem with impulsive outliers."""

import math

import numpy as np
import pytest

from clisar.errors import ClisarValueError
from clisar.imaging import admm, fista, robust
from clisar.imaging.admm import AdmmOptions
from clisar.imaging.batch_numpy import admm_batch, fista_batch, robust_batch
from clisar.imaging.problem import Recorder

B = 5
TOL = 1e-6
MAX_ITER = 300
SHAPES = [(32, 32), (24, 40)]
HISTORY_FIELDS = ("objective", "primal_residual", "dual_residual", "penalty", "nmse")

# (mask kind, observed fraction, targets, noise σ, impulses) of the five problems of a batch
PROBLEMS = [("pulse", 0.5, 3, 0.02, False), ("sample", 0.4, 5, 0.05, False), ("pulse", 0.7, 4, 0.01, False),
            ("sample", 0.6, 3, 0.03, True), ("pulse", 0.35, 6, 0.05, False)]


def make_batch(shape, seed=0):
    """B problems on one (R, C) grid, unshifted: data y (B, R, C) zero where unobserved, masks d
    (B, R, C), truth (B, R, C), λ (B,) = 0.05·max|A^H y| and each problem's noise σ (B,)."""
    r, c = shape
    rng = np.random.default_rng(seed)
    y = np.zeros((B, r, c), np.complex128)
    d = np.zeros((B, r, c), bool)
    truth = np.zeros((B, r, c), np.complex128)
    sigma = np.zeros(B)
    for i, (kind, frac, k, noise, impulses) in enumerate(PROBLEMS):
        cells = rng.choice(r * c, k, replace=False)
        truth[i].ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
        data = np.fft.fft2(truth[i], norm="ortho")
        data += noise * (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)) / math.sqrt(2)
        if impulses:  # a few samples 25 dB above the data's rms power, random phases
            hit = rng.random(shape) < 0.03
            amp = 10 ** (25 / 20) * np.sqrt(np.mean(np.abs(data) ** 2))
            data += hit * amp * np.exp(2j * np.pi * rng.random(shape))
        if kind == "pulse":  # one flag per pulse (column), broadcast over range
            d[i] = np.broadcast_to((rng.random(c) < frac)[None, :], shape)
        else:
            d[i] = rng.random(shape) < frac
        y[i] = np.where(d[i], data, 0)
        sigma[i] = noise
    lam = np.array([0.05 * np.abs(np.fft.ifft2(y[i], norm="ortho")).max() for i in range(B)])
    return y, d, truth, lam, sigma


def median_obs(y, d, i):
    return float(np.median(np.abs(y[i][d[i]])))


def l2_opts():
    """Adaptive ℓ2 rules with different starts, and one fixed penalty."""
    opts = [AdmmOptions(rho=2 * 0.05 * f, adaptive=True, alpha=1.6, mu=100, tau=2, balance="relative", support_floor_at=10)
            for f in (1.0, 0.3, 3.0, 1.0)]
    return opts + [AdmmOptions(rho=0.5)]


def lad_opts(y, d):
    """The adaptive LAD rule, a fixed-penalty LAD problem last."""
    opts = [AdmmOptions(rho=2 / median_obs(y, d, i), adaptive=True, alpha=1.6, mu=10, tau=2, balance="relative")
            for i in range(B - 1)]
    return opts + [AdmmOptions(rho=2 / median_obs(y, d, B - 1))]


def huber_deltas(sigma):
    return 1.5 * sigma


def huber_opts(y, d, delta):
    """The adaptive Huber rule from ρ₀ = δ/median|y_obs| and from starts far off it (which the
    rule then moves)."""
    return [AdmmOptions(rho=f * delta[i] / median_obs(y, d, i), adaptive=True, alpha=1.6, mu=10, tau=2, balance="relative")
            for i, f in enumerate((1.0, 0.05, 20.0, 1.0, 0.2))]


# each solver: (batched call, single call on problem i); both take the recorders / recorder
def solvers(y, d, truth, lam, sigma):
    lo, ro, delta = l2_opts(), lad_opts(y, d), huber_deltas(sigma)
    ho = huber_opts(y, d, delta)
    kw = dict(max_iter=MAX_ITER, tol=TOL)
    return {
        "admm": (lambda recs: admm_batch(y, d, lam, lo, truth=truth, recorders=recs, **kw),
                 lambda i, rec: admm.solve_numpy(y[i], d[i], lam[i], lo[i], truth=truth[i], recorder=rec, **kw)),
        "lad": (lambda recs: robust_batch(y, d, lam, ro, truth=truth, recorders=recs, **kw),
                lambda i, rec: robust.solve_numpy(y[i], d[i], lam[i], ro[i], truth=truth[i], recorder=rec, **kw)),
        "huber": (lambda recs: robust_batch(y, d, lam, ho, delta=delta, truth=truth, recorders=recs, **kw),
                  lambda i, rec: robust.solve_numpy(y[i], d[i], lam[i], ho[i], delta=delta[i], truth=truth[i],
                                                    recorder=rec, **kw)),
        "fista": (lambda recs: fista_batch(y, d, lam, truth=truth, recorders=recs, **kw),
                  lambda i, rec: fista.solve_numpy(y[i], d[i], lam[i], truth=truth[i], recorder=rec, **kw)),
        "fista-huber": (lambda recs: fista_batch(y, d, lam, delta=delta, truth=truth, recorders=recs, **kw),
                        lambda i, rec: fista.solve_numpy(y[i], d[i], lam[i], delta=delta[i], truth=truth[i],
                                                         recorder=rec, **kw)),
    }


SOLVERS = ("admm", "lad", "huber", "fista", "fista-huber")


def assert_same_history(hb, hs):
    assert len(hb) == len(hs)
    for f in HISTORY_FIELDS:
        a, b = getattr(hb, f), getattr(hs, f)
        scale = np.nanmax(np.abs(b)) if np.any(np.isfinite(b)) else 1.0
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13 * scale, equal_nan=True, err_msg=f)


def assert_same_solve(batch_out, singles, i):
    z, iters, conv = batch_out
    zs, ks, cs = singles
    assert iters[i] == ks, f"problem {i}: {iters[i]} iterations, the single solve {ks}"
    assert conv[i] == cs, f"problem {i}: converged {conv[i]}, the single solve {cs}"
    assert np.linalg.norm(z[i] - zs) <= 1e-10 * np.linalg.norm(zs), f"problem {i}: images differ"


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: f"{s[0]}x{s[1]}")
@pytest.mark.parametrize("solver", SOLVERS)
def test_batch_matches_single_solves(solver, shape):
    """Every problem of the batch: the single solve's iteration count, flag, image and history;
    the problems stop at different iterations, so finished ones are frozen while others run."""
    batch, single = solvers(*make_batch(shape))[solver]
    recs = [Recorder() for _ in range(B)]
    out = batch(recs)
    for i in range(B):
        rec = Recorder()
        assert_same_solve(out, single(i, rec), i)
        assert_same_history(recs[i].history(), rec.history())
    assert len(set(out[1].tolist())) > 1, f"every problem stopped at iteration {out[1][0]}: nothing was frozen"
    assert out[2].any()
    if not solver.startswith("fista"):  # the adaptive rules (and the ℓ2 support floor) move ρ somewhere
        assert any(np.unique(rec.history().penalty).size > 1 for rec in recs)


@pytest.mark.parametrize("solver", SOLVERS)
def test_callback_stops_only_its_problem(solver):
    """A callback asking to stop at iteration 7 ends that problem there, as in a single solve
    with the same callback; the others run on to their own ends."""
    batch, single = solvers(*make_batch((24, 40), seed=3))[solver]
    stop_at = 7

    def stop(record):
        return record["iteration"] == stop_at

    recs = [Recorder(callback=stop) if i == 2 else Recorder() for i in range(B)]
    out = batch(recs)
    assert out[1][2] == stop_at and not out[2][2]
    for i in range(B):
        rec = Recorder(callback=stop) if i == 2 else Recorder()
        assert_same_solve(out, single(i, rec), i)
        assert_same_history(recs[i].history(), rec.history())
    assert all(out[1][i] > stop_at for i in range(B) if i != 2)


@pytest.mark.parametrize("solver", SOLVERS)
def test_batch_of_one_equals_single_solve(solver):
    """B = 1, with the recorder and without: the single solve's result."""
    y, d, truth, lam, sigma = make_batch((32, 32), seed=5)
    # the problem with impulses, alone in its batch
    y1, d1, t1, l1 = y[3:4], d[3:4], truth[3:4], lam[3:4]
    delta = huber_deltas(sigma)[3:4]
    opts = {"admm": l2_opts()[3], "lad": lad_opts(y, d)[3], "huber": huber_opts(y, d, huber_deltas(sigma))[3]}
    kw = dict(max_iter=MAX_ITER, tol=TOL)
    for rec_b, rec_s in ((None, None), (Recorder(), Recorder())):
        recs = None if rec_b is None else [rec_b]
        if solver == "admm":
            out = admm_batch(y1, d1, l1, [opts["admm"]], truth=t1, recorders=recs, **kw)
            ref = admm.solve_numpy(y1[0], d1[0], l1[0], opts["admm"], truth=t1[0], recorder=rec_s, **kw)
        elif solver in ("lad", "huber"):
            dl = None if solver == "lad" else delta
            out = robust_batch(y1, d1, l1, [opts[solver]], delta=dl, truth=t1, recorders=recs, **kw)
            ref = robust.solve_numpy(y1[0], d1[0], l1[0], opts[solver], delta=None if dl is None else dl[0], truth=t1[0],
                                     recorder=rec_s, **kw)
        else:
            dl = None if solver == "fista" else delta
            out = fista_batch(y1, d1, l1, delta=dl, truth=t1, recorders=recs, **kw)
            ref = fista.solve_numpy(y1[0], d1[0], l1[0], delta=None if dl is None else dl[0], truth=t1[0],
                                    recorder=rec_s, **kw)
        assert out[0].shape == (1,) + y1.shape[1:] and out[0].dtype == np.complex128
        assert_same_solve(out, ref, 0)
        if rec_b is not None:
            assert_same_history(rec_b.history(), rec_s.history())


def test_truth_list_with_missing_entries_and_no_recorders():
    """``truth`` as a list with None entries and recorders for some problems only: the NMSE is
    NaN where no truth was given, and the iterates do not depend on what is recorded."""
    y, d, truth, lam, _ = make_batch((24, 40), seed=7)
    opts = l2_opts()
    plain = admm_batch(y, d, lam, opts, max_iter=60, tol=TOL)
    truths = [truth[i] if i % 2 else None for i in range(B)]
    recs = [Recorder() if i < 3 else None for i in range(B)]
    out = admm_batch(y, d, lam, opts, max_iter=60, tol=TOL, truth=truths, recorders=recs)
    np.testing.assert_array_equal(out[0], plain[0])
    np.testing.assert_array_equal(out[1], plain[1])
    assert np.all(np.isnan(recs[0].history().nmse)) and np.all(np.isfinite(recs[1].history().nmse))


def test_inputs_checked_per_problem():
    """One λ, one AdmmOptions, one δ and one recorder per problem, or an error naming the argument."""
    y, d, truth, lam, sigma = make_batch((24, 40))
    opts = l2_opts()
    with pytest.raises(ClisarValueError, match="lam"):
        admm_batch(y, d, lam[:-1], opts, max_iter=5, tol=TOL)
    with pytest.raises(ClisarValueError, match="opts"):
        admm_batch(y, d, lam, opts[:-1], max_iter=5, tol=TOL)
    with pytest.raises(ClisarValueError, match="delta"):
        robust_batch(y, d, lam, lad_opts(y, d), delta=sigma[:-1], max_iter=5, tol=TOL)
    with pytest.raises(ClisarValueError, match="recorders"):
        fista_batch(y, d, lam, recorders=[Recorder()], max_iter=5, tol=TOL)
    with pytest.raises(ClisarValueError, match="y, d"):
        fista_batch(y, d[:, :, :-1], lam, max_iter=5, tol=TOL)
