"""Sparse solves on the polar and exact (back-projection) models, checked like the range-Doppler
ones: the objective the solvers report (final and per iteration) against ½‖A·X − y‖² + λ‖X‖₁
evaluated here with A written out from the formulas of docs/numerics.md §7 (not the package's
operators), the optimality conditions and the duality gap at the returned image to a tolerance
derived from the solver's own stopping quantities, the λ rules of §3.4 / §7.3, and one minimiser
for fista, admm and iadmm.

Tiny problems (20 frequencies × 16 pulses, 5 pulses and ~10 % of the other samples missing, an
18 × 15 grid off the centred one, so A is a dense 320 × 270 matrix), double precision throughout."""

import math

import numpy as np
import pytest

import clisar
from clisar.errors import ClisarValueError

from synthetic import rel, turntable

M, N = 20, 16
POINTS = np.array([[0.0, 0.0, 0.0], [2.5, 2.0, 0.0], [-2.0, 2.6, 0.0], [1.8, -2.4, 0.3], [-0.6, -1.2, 0.0]])
FORMATIONS = ["polar", "backprojection"]
METHODS = ["fista", "admm", "iadmm"]
LAM_REL = 0.1
TOL = 1e-12
# what tol = 1e-12 takes here: fista 437, admm 320, iadmm 64 iterations (a broken solver stops
# here, unconverged, instead of running on)
MAX_ITER = 1500
# relative accuracy (largest entry) of the package's products Aᴴy and AᴴA·x against the matrix's,
# in double, on this problem: the polar model's NUFFT at eps 1e-10 (measured 1.2e-10 and 4.6e-11),
# back-projection and the echo engine (7e-13 and 1.6e-11)
MODEL_EPS = {"polar": 5e-10, "backprojection": 1e-10}
# iadmm's over-relaxation (docs/numerics.md §3.2); admm and fista take none
ALPHA = {"admm": 1.0, "iadmm": 1.6}


@pytest.fixture(scope="module")
def case():
    """(geometry, noisy data (M, N) complex128 zero where unobserved, (M, N) mask, grid_m).
    The grid is uniform (the polar model needs it), 18 × 15 pixels, and off the geometry's
    centred one by a fraction of a cell on each axis, so that no pixel sits at the origin."""
    geom, echo = turntable(M, N, POINTS, f0_hz=10e9, bandwidth_hz=0.5e9, prf_hz=20.0,
                           rate_rad_s=np.deg2rad(3.0) * 20.0 / N)
    rng = np.random.default_rng(11)
    mask = rng.random((M, N)) > 0.1
    mask[:, rng.choice(N, 5, replace=False)] = False
    noise = 0.05 * (rng.standard_normal((M, N)) + 1j * rng.standard_normal((M, N)))
    grid = (geom.range_axis_m[1:19] + 0.4 * geom.range_pixel_m,
            geom.cross_range_axis_m[:15] - 0.3 * geom.cross_range_pixel_m)
    return geom, np.where(mask, echo + noise, 0).astype(np.complex128), mask, grid


def dense_operator(formation, geom, mask, grid):
    """A (M·N, R·C) on ``grid``, written out from docs/numerics.md §7.2 / §7.3: the
    pixel p = r·û_r + x·û_x responds at sample (m, n) with exp(−j·4π·f_m·ΔR_n(p)/c)/√(M·N),
    ΔR_n(p) = l̂_n·R_n·p on the polar (far-field) model and |l_n + R_n·p| − |l_n| on the exact
    one; zero rows where unobserved. Pixels row-major (range rows), samples row-major."""
    rr, xx = np.meshgrid(grid[0], grid[1], indexing="ij")
    p = (rr.ravel()[:, None] * np.asarray(geom.range_unit_body)[None, :]
         + xx.ravel()[:, None] * np.asarray(geom.cross_range_unit_body)[None, :])
    los = np.asarray(geom.los_m, np.float64)
    q = np.einsum("nij,pj->npi", np.asarray(geom.rotations, np.float64), p)  # (N, pixels, 3)
    if formation == "polar":
        dr = np.einsum("ni,npi->np", los / np.linalg.norm(los, axis=1)[:, None], q)
    else:  # |l + q| − |l| without cancellation
        l = los[:, None, :]
        dr = (2 * np.sum(l * q, axis=2) + np.sum(q * q, axis=2)) / (
            np.linalg.norm(l + q, axis=2) + np.linalg.norm(los, axis=1)[:, None])
    cyc = 2.0 * np.asarray(geom.freqs_hz)[:, None, None] * dr[None] / clisar.C_M_S
    a = np.exp(-2j * np.pi * (cyc - np.rint(cyc))) / math.sqrt(M * N)
    return (a * mask[:, :, None]).reshape(M * N, -1)


class Dense:
    """The matrix A with its products written as sums (np.einsum, no BLAS or LAPACK: a threaded
    BLAS spinning beside the OpenCL CPU device's threads slowed this file five-fold) and ‖A‖²,
    by 1000 power iterations on AᴴA (the top two eigenvalues are 0.5 % apart here, so the
    Rayleigh quotient is 1.4e-7 below it: the uses below need 1 %)."""

    def __init__(self, mat):
        self.mat, self.mat_h = mat, np.ascontiguousarray(mat.conj().T)
        gram = np.einsum("ki,kj->ij", self.mat_h.T, mat)  # AᴴA (conj(A)ᵀ·A)
        rng = np.random.default_rng(0)
        v = rng.standard_normal(mat.shape[1]) + 1j * rng.standard_normal(mat.shape[1])
        for _ in range(1000):
            v = np.einsum("ij,j->i", gram, v / np.linalg.norm(v))
        w = v / np.linalg.norm(v)
        self.top = float(np.vdot(w, np.einsum("ij,j->i", gram, w)).real)

    def fwd(self, x):
        return np.einsum("ij,j->i", self.mat, np.ravel(x))

    def adj(self, r):
        return np.einsum("ij,j->i", self.mat_h, np.ravel(r))


@pytest.fixture(scope="module")
def dense(case):
    geom, _, mask, grid = case
    return {f: Dense(dense_operator(f, geom, mask, grid)) for f in FORMATIONS}


def objective(a, y, x, lam):
    r = a.fwd(x) - np.ravel(y)
    return 0.5 * float(np.vdot(r, r).real) + lam * float(np.abs(x).sum())


def kkt_violation(a, y, x, lam):
    """Largest error in the lasso's optimality conditions, absolute: on the support
    Aᴴ(y − Ax) = λ·x/|x|, elsewhere |Aᴴ(y − Ax)| ≤ λ."""
    xv = np.ravel(x)
    g = a.adj(np.ravel(y) - a.fwd(xv))
    on = np.abs(xv) > 0
    err_on = float(np.abs(g[on] - lam * xv[on] / np.abs(xv[on])).max()) if on.any() else 0.0
    err_off = max(0.0, float(np.abs(g[~on]).max()) - lam) if (~on).any() else 0.0
    return max(err_on, err_off)


def dual_bound(a, y, x, lam):
    """A lower bound of the lasso's minimum (complex ℓ1): the dual max Re⟨y, ν⟩ − ½‖ν‖² over
    ‖Aᴴν‖∞ ≤ λ, at ν the residual y − Ax scaled into the feasible set."""
    r = np.ravel(y) - a.fwd(x)
    nu = r * min(1.0, lam / float(np.abs(a.adj(r)).max()))
    return float(np.vdot(np.ravel(y), nu).real) - 0.5 * float(np.vdot(nu, nu).real)


def soft(v, t):
    mag = np.abs(v)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(mag > t, v * (1 - t / mag), 0)


def solve(case, formation, method, **kw):
    geom, y, mask, grid = case
    opts = dict(lam=LAM_REL, tol=TOL, max_iter=MAX_ITER)
    if formation == "backprojection":  # the dense matrices are the exact pair (tests/test_fastbp.py: the fast adjoint)
        opts["backprojection"] = "exact"
    opts.update(kw)
    return clisar.reconstruct(y, mask, method=method, formation=formation, geometry=geom, grid_m=grid,
                              precision="double", **opts)


class _Solves(dict):
    def __init__(self, case, device):
        super().__init__()
        self.case, self.device = case, device

    def __missing__(self, key):
        self[key] = res = solve(self.case, *key, device=self.device)
        return res


@pytest.fixture(scope="module")
def solved(case, fp64_device):
    """(formation, method) → its solve at tol = 1e-12 on the test device, each made once, when
    a test first asks for it."""
    return _Solves(case, fp64_device)


# ---------------------------------------------------------------------------------------------
# the reported objective
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("formation", FORMATIONS)
@pytest.mark.parametrize("method", METHODS)
def test_reported_objective_is_the_lasso_objective_of_the_image(case, dense, solved, fp64_device, formation,
                                                                method):
    """The final objective is ½‖A·X − y‖² + λ‖X‖₁ of the returned image, for the converged
    image and for the images after 1, 2 and 5 iterations (far from the minimiser, where every
    term weighs); the last history entry is it to within what the last step leaves."""
    y = case[1]
    a = dense[formation]
    res = solved[formation, method]
    assert res.formation == formation and res.converged and res.iterations > 2
    assert res.image.dtype == np.complex128 and res.image.shape == (18, 15)
    np.testing.assert_array_equal(res.range_axis_m, case[3][0])
    eps = MODEL_EPS[formation]
    want = objective(a, y, res.image, res.lam)
    assert res.objective == pytest.approx(want, rel=eps), (res.objective, want)
    for k in (1, 2, 5):
        early = solve(case, formation, method, max_iter=k, device=fp64_device)
        assert early.iterations == k and not early.converged
        assert early.objective == pytest.approx(objective(a, y, early.image, early.lam), rel=eps), k
    # the history's last row is at FISTA's extrapolated point V or ADMM's X, a step ‖·‖ = d from
    # the image: |F(·) − F(image)| ≤ (‖Aᴴ(A·image − y)‖ + λ√(R·C) + ½‖A‖²·d)·d
    h = res.history
    assert len(h.objective) == res.iterations and np.all(np.isfinite(h.objective))
    d = h.primal_residual[-1] + (h.primal_residual[-2] if method == "fista" else 0.0)
    grad = np.linalg.norm(a.adj(a.fwd(res.image) - y.ravel()))
    top = a.top
    slack = (grad + res.lam * math.sqrt(res.image.size) + 0.5 * top * d) * d + eps * want
    assert abs(h.objective[-1] - want) <= slack, (h.objective[-1], want, slack)
    # no iterate lies below the minimum, bounded below by the dual
    assert np.all(h.objective >= dual_bound(a, y, res.image, res.lam) - eps * want)


@pytest.mark.parametrize("formation", FORMATIONS)
def test_fista_history_is_an_independent_fista(case, dense, solved, formation):
    """The whole FISTA history (objective at the extrapolated point, step length, step size)
    is that of FISTA on the matrix, run here with the reported step; the step is at most
    1/‖A‖² and within the power estimate's 10 % margin of it."""
    y = case[1]
    a = dense[formation]
    res = solved[formation, "fista"]
    h = res.history
    step = h.penalty[0]
    np.testing.assert_array_equal(h.penalty, step)
    top = a.top
    assert 1.0 / (1.15 * top) <= step <= 1.0 / top, (step, top)
    lam, yv = res.lam, y.ravel()
    aty = a.adj(yv)
    x = np.zeros(a.mat.shape[1], np.complex128)
    v, t = x.copy(), 1.0
    objs, changes = [], []
    for _ in range(res.iterations):
        av = a.fwd(v)
        objs.append(0.5 * float(np.vdot(av - yv, av - yv).real) + lam * float(np.abs(v).sum()))
        x_new = soft(v - step * (a.adj(av) - aty), step * lam)
        t_new = 0.5 * (1 + math.sqrt(1 + 4 * t * t))
        changes.append(float(np.linalg.norm(x_new - x)))
        v = x_new + ((t - 1) / t_new) * (x_new - x)
        x, t = x_new, t_new
    assert h.objective[0] == pytest.approx(0.5 * float(np.vdot(yv, yv).real), rel=1e-12)
    eps = MODEL_EPS[formation]
    np.testing.assert_allclose(h.objective, objs, rtol=10 * eps)
    # the step lengths shrink to ~1e-9 of the first: compare them against the first
    np.testing.assert_allclose(h.primal_residual, changes, rtol=0, atol=100 * eps * changes[0])
    assert rel(res.image.ravel(), x) < 100 * eps


# ---------------------------------------------------------------------------------------------
# optimality at the returned image
# ---------------------------------------------------------------------------------------------
def _kkt_bound(res, method, a):
    """What the solver's stopping quantities leave of the optimality conditions (absolute).

    FISTA returns X⁺ = soft(V − s∇f(V), sλ), so (V − X⁺)/s − ∇f(V) is a subgradient of λ‖·‖₁ at
    X⁺ and the conditions at X⁺ miss by (AᴴA − I/s)(V − X⁺), at most ‖V − X⁺‖/s with
    ‖V − X⁺‖ ≤ the last two step lengths. ADMM returns Z with ρU a subgradient at Z; the X-update
    holds to the CG residual (kept to 10 % of the previous primal residual), so the conditions
    miss by ‖AᴴA(X − Z) + ρ(1 − α)(X − Z) + ρ(2 − α)(Z − Z_prev)‖ + CG residual
    ≤ (‖A‖² + ρ|1 − α|)·r + |2 − α|·s + 0.1ρ·r_prev (r = ‖X − Z‖, s = ρ‖Z − Z_prev‖, r_prev the
    previous iteration's r)."""
    h = res.history
    if method == "fista":
        return (h.primal_residual[-1] + h.primal_residual[-2]) / h.penalty[-1]
    rho, alpha = h.penalty[-1], ALPHA[method]
    top = a.top
    r, r_prev, s = h.primal_residual[-1], h.primal_residual[-2], h.dual_residual[-1]
    return (top + rho * abs(1 - alpha)) * r + abs(2 - alpha) * s + 0.1 * rho * r_prev


@pytest.mark.parametrize("formation", FORMATIONS)
@pytest.mark.parametrize("method", METHODS)
def test_returned_image_satisfies_the_optimality_conditions(case, dense, solved, formation, method):
    """At the returned image Aᴴ(y − AX) = λ·X/|X| on the support and |Aᴴ(y − AX)| ≤ λ off it, to
    the bound the stopping quantities give (plus the operator's accuracy); the duality gap is
    as small. Measured (of λ): violations 2.2e-10 (exact) and 1.3e-9 (polar), what the products'
    accuracy leaves (their floors 1.9e-9 and 9.5e-9); the stopping terms 1e-11 to 1.5e-10;
    duality gaps 1e-10 and 6e-10 of the objective."""
    y = case[1]
    a = dense[formation]
    res = solved[formation, method]
    assert 0 < np.count_nonzero(res.image) < res.image.size // 4  # sparse, not empty
    x = res.image.ravel()
    floor = MODEL_EPS[formation] * (np.abs(a.adj(y)).max() + np.abs(a.adj(a.fwd(x))).max())
    bound = _kkt_bound(res, method, a) + floor
    viol = kkt_violation(a, y, res.image, res.lam)
    assert viol <= bound, (viol, bound)
    assert bound <= 3e-8 * res.lam, bound / res.lam  # and the bound itself is small
    f = objective(a, y, res.image, res.lam)
    gap = f - dual_bound(a, y, res.image, res.lam)
    assert -1e-12 * f <= gap <= 1e-8 * f, gap / f


@pytest.mark.parametrize("formation", FORMATIONS)
def test_fista_admm_iadmm_reach_one_minimiser(dense, case, solved, formation):
    """The three solvers on one model reach the same image (measured 7e-11 apart at tol 1e-12)
    and the same objective on the matrix (second order in that distance)."""
    y = case[1]
    a = dense[formation]
    base = solved[formation, "fista"]
    f0 = objective(a, y, base.image, base.lam)
    for method in ("admm", "iadmm"):
        res = solved[formation, method]
        assert res.lam == pytest.approx(base.lam, rel=1e-14)
        assert rel(res.image, base.image) < 1e-9, method
        assert set(np.flatnonzero(res.image)) == set(np.flatnonzero(base.image)), method
        assert objective(a, y, res.image, res.lam) == pytest.approx(f0, rel=1e-12), method


# ---------------------------------------------------------------------------------------------
# the λ rules
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("formation", FORMATIONS)
def test_lam_rules_on_the_model(case, dense, fp64_device, formation):
    """λ_max = max|Aᴴy| on the model; a number is relative to it; "auto" is
    max(0.8·√(ln N_px)·σ, 1e-3·λ_max) with σ = median|Aᴴy|/√ln 2 (docs/numerics.md §3.4, §7.3);
    lam = 1 is the zero image at once; just below it the minimiser is the single atom at
    argmax|Aᴴy|, in closed form; a λ on the noise or absolute scale is refused."""
    geom, y, mask, grid = case
    a = dense[formation]
    aty = a.adj(y)
    lmax = float(np.abs(aty).max())
    n_px = aty.size
    eps = MODEL_EPS[formation]
    sigma = float(np.median(np.abs(aty))) / math.sqrt(math.log(2.0))
    want = max(0.8 * math.sqrt(math.log(n_px)) * sigma, 1e-3 * lmax)
    auto = solve(case, formation, "iadmm", lam="auto", tol=1e-4, max_iter=3, device=fp64_device)
    assert auto.lam_rule == "auto"
    assert auto.lam == pytest.approx(want, rel=10 * eps), (auto.lam, want)
    assert auto.noise_scale == pytest.approx(sigma, rel=10 * eps)  # the σ the rule used, reported
    assert auto.lam_rel == pytest.approx(want / lmax, rel=10 * eps)
    assert 0.05 < auto.lam_rel < 0.5  # the noise rule, not the floor, sets it here
    for method in METHODS:
        given = solve(case, formation, method, lam=0.3, max_iter=2, device=fp64_device)
        assert given.lam_rule == "given" and given.lam_rel == pytest.approx(0.3, rel=1e-12)
        assert math.isnan(given.noise_scale)  # a given λ needs no noise scale
        assert given.lam == pytest.approx(0.3 * lmax, rel=10 * eps), method
        zero = solve(case, formation, method, lam=1.0, device=fp64_device)
        assert zero.iterations == 0 and zero.converged and not np.any(zero.image), method
    # λ = 0.9995·λ_max (the second largest |Aᴴy| is 0.80·λ_max): X = (c − λ·c/|c|)/‖a_p‖² at
    # p = argmax|c|, c = Aᴴy, if the others stay below λ (checked on the matrix before use)
    lam = 0.9995 * lmax
    p = int(np.argmax(np.abs(aty)))
    col2 = float(np.vdot(a.mat[:, p], a.mat[:, p]).real)
    one = np.zeros(n_px, np.complex128)
    one[p] = (aty[p] - lam * aty[p] / abs(aty[p])) / col2
    assert kkt_violation(a, y, one, lam) <= 1e-12 * lam
    res = solve(case, formation, "fista", lam=0.9995, tol=1e-12, device=fp64_device)
    assert res.converged and np.flatnonzero(res.image).tolist() == [p]
    # (the product's error, eps·λ_max, over ‖a_p‖²; X_p itself is 5e-4·λ_max/‖a_p‖²)
    assert abs(res.image.ravel()[p] - one[p]) <= 10 * eps * lmax / col2, (res.image.ravel()[p], one[p])
    name = "the polar model" if formation == "polar" else "the exact geometry"
    for scale in ("noise", "absolute"):
        with pytest.raises(ClisarValueError, match=rf"lam: iadmm on {name} takes 'auto' or a number relative to "
                                                   rf"λ_max \(lam_scale='max'\), got lam=2.0, lam_scale='{scale}'"):
            clisar.reconstruct(y, mask, method="iadmm", lam=2.0, lam_scale=scale, formation=formation, geometry=geom,
                               grid_m=grid, device=fp64_device)
