"""The benchmark peers reach the accuracy they are compared at (accuracy only, never speed).

Each ratio in ``bench/`` is published next to the accuracy of both sides and an equal-accuracy
check; these tests run the same bench code at small sizes and require every check to pass, and
compare each peer with clisar or the exact reference directly."""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import peers  # noqa: E402

from clisar import fft as cfft  # noqa: E402
from clisar import metrics  # noqa: E402
from clisar.echo import example_poses  # noqa: E402
from clisar.imaging import reconstruct  # noqa: E402
from clisar.reference import echo_from_poses_reference  # noqa: E402

HOST_LIBS = ["scipy"] + (["mkl"] if cfft.mkl_available() else [])


def _rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.mark.parametrize("lib", HOST_LIBS)
@pytest.mark.parametrize("mask", ["pulse", "sample"])
def test_scipy_admm_is_clisars_iteration(device, mask, lib):
    """Same algorithm: after the same iterations the SciPy ADMM's image is clisar's to float32
    rounding (observed ~2e-7 relative), in the form clisar uses for that mask."""
    data, m, truth = peers.masked_scene(64, 10, mask=mask, seed=4)
    r = reconstruct(data, m, method="admm", lam=0.05, max_iter=25, tol=0.0, device=device)
    img, stamps = peers.scipy_admm(data, m, 0.05, 25, separable=(mask == "pulse"), fft_lib=lib)
    assert len(stamps) == 25
    assert _rel(img, r.image) < 2e-5
    assert abs(metrics.nmse(img, truth) / metrics.nmse(r.image, truth) - 1) < 1e-4


def test_separable_peer_refuses_a_sample_mask():
    data, m, _ = peers.masked_scene(16, 3, mask="sample")
    with pytest.raises(ValueError, match="separable"):
        peers.scipy_admm(data, m, 0.05, 2, separable=True)


def test_pyproximal_admm_with_the_closed_form_prox_is_the_same_iteration(device):
    pytest.importorskip("pyproximal")
    data, m, truth = peers.masked_scene(64, 10, mask="sample", seed=5)
    r = reconstruct(data, m, method="admm", lam=0.05, max_iter=20, tol=0.0, device=device, separable=False)
    img, stamps = peers.pyproximal_admm(data, m, 0.05, 20)
    assert len(stamps) == 20
    assert _rel(img, r.image) < 2e-5
    assert abs(metrics.nmse(img, truth) / metrics.nmse(r.image, truth) - 1) < 1e-4


def test_pylops_omp_reaches_clisars_nmse(device):
    pytest.importorskip("pylops")
    data, m, truth = peers.masked_scene(48, 12, mask="pulse", seed=2, snr_db=40, dtype=np.complex128)
    r = reconstruct(data, m, method="omp", max_iter=12, tol=0.0, truth=truth, device=device)
    out = peers.pylops_omp(data, m, 12, truth, target_nmse=r.nmse, repeats=1)
    assert out["reached"] and out["nmse"] <= r.nmse * 1.01
    assert out["tried"][-1][0] == out["niter_inner"]


def test_numpy_recurrence_echo_is_exact_to_float64():
    offsets, amps, freqs, los, rots = example_poses(6, 40, 300)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots)
    got = peers.numpy_recurrence_echo(offsets, amps, freqs, los, rots, chunk=4)
    assert _rel(got, exact) < 1e-11  # observed ~3e-13: 40 steps of float64 phasor products


@pytest.mark.parametrize("eps", [1e-3, 1e-6, 1e-9])
def test_finufft_plan_peer_meets_its_eps(eps):
    pytest.importorskip("finufft")
    offsets, amps, freqs, los, rots = example_poses(6, 64, 500)
    exact = echo_from_poses_reference(offsets, amps, freqs, los, rots)
    pts, strengths = peers.finufft_plan_inputs(offsets, amps, freqs, los, rots)
    plan = peers.finufft_make_plan(freqs.size, eps)
    got = peers.finufft_echo(pts, strengths, freqs.size, eps, plan=plan)
    again = peers.finufft_echo(pts, strengths, freqs.size, eps, plan=plan)  # the reused plan: same result
    assert _rel(got, exact) <= 3 * eps
    np.testing.assert_array_equal(got, again)


def test_finufft_plan_at_floor_asks_the_smallest_accepted_tolerance():
    """In single precision at 1e-6 (below finufft ≥ 2.6's rounding floor for the size) the
    plan's tolerance is the first step that finufft accepts: the step below it is refused,
    and the plan works at it."""
    pytest.importorskip("finufft")
    offsets, amps, freqs, los, rots = example_poses(4, 64, 300)
    pts, strengths = peers.finufft_plan_inputs(offsets, amps, freqs, los, rots)
    pts32 = pts.astype(np.float32)
    for eps, up in ((1e-6, 2.0), (1e-3, 1.25)):
        plan, used = peers.finufft_plan_at_floor(freqs.size, eps, pts32, upsampfac=up, dtype="complex64")
        assert plan is not None and used >= eps
        again = peers.finufft_make_plan(freqs.size, used, upsampfac=up, dtype="complex64")  # accepted as stated
        got = peers.finufft_echo(pts32, strengths.astype(np.complex64), freqs.size, used, plan=again)
        assert np.all(np.isfinite(got))
        if used > eps:  # the step below was refused
            below = peers.finufft_make_plan(freqs.size, used / peers.FLOOR_STEPS[1], upsampfac=up, dtype="complex64")
            with pytest.raises(RuntimeError, match="tolerance too small"):
                below.setpts(pts32[0])


def test_imaging_bench_peers_pass_their_equal_accuracy_checks(device):
    """The imaging bench's ADMM and OMP sections at a small size: every ratio row's peer has
    clisar's NMSE (within 0.1 %), pylops' OMP reaches clisar's."""
    pytest.importorskip("pyproximal")
    import imaging

    rows = imaging.section_iterations(device, [64], quick=False, providers=["host"])
    ratios = [r for r in rows if r["section"] == "ratios"]
    kinds = {r["kind"] for r in ratios}
    assert {"like for like", "end to end", "like for like (2-D form)"} <= kinds
    for r in ratios:
        assert r["equal_accuracy"], r
    omp = imaging.section_omp(device, [48])
    (pl,) = [r for r in omp if r["impl"].startswith("pylops")]
    assert pl["equal_accuracy"], pl


def test_echo_bench_finufft_reaches_clisars_accuracy(device):
    """The echo bench's NUFFT sweep at a small size: for every eps some finufft setting is as
    accurate as clisar's NUFFT (error within a factor of 2), so each ratio is like for like."""
    pytest.importorskip("finufft")
    import echo

    pulses = np.array([0, 3, 7])
    scene, exact = echo._scene_exact(8, 64, 2048, pulses)
    rows = echo._sweep_case(device, "small", scene, exact, pulses, [1e-3, 1e-6], 1)
    nufft = [r for r in rows if r["method"] == "nufft"]
    assert nufft and all(r.get("equal_accuracy") for r in nufft), [(r["precision"], r["eps"], r.get("peer")) for r in nufft]
