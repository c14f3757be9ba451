"""The benchmark harness runs and writes valid results (smoke test; timings are never asserted)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "bench"))

import _common  # noqa: E402


def _run(tmp_path, *args, timeout=240):
    cmd = [sys.executable, "-m", "bench", "--quick", "--results-dir", str(tmp_path), *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def _strict(path: Path):
    return json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"{path.name}: non-JSON constant {c}"))


def test_pareto_front():
    pts = [(1.0, 1e-3), (2.0, 1e-6), (0.5, 1e-1), (3.0, 1e-5), (2.0, 1e-2), (4.0, 1e-9)]
    assert _common.pareto_front(pts) == [2, 0, 1, 5]
    assert _common.pareto_front([]) == []


def test_jsonable_is_strict():
    import numpy as np

    out = _common.jsonable({"a": np.float32(1.5), "b": [math.nan, np.inf, np.int64(3)], "c": np.arange(2), 4: True})
    assert out == {"a": 1.5, "b": [None, None, 3], "c": [0, 1], "4": True}
    json.dumps(out, allow_nan=False)


def test_harness_e2e_and_paper_quick(tmp_path):
    proc = _run(tmp_path, "--suite", "e2e,paper")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (jsonl,) = tmp_path.glob("harness-*.jsonl")
    lines = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert {line["suite"] for line in lines} == {"e2e", "paper"}
    for line in lines:
        for key in ("device", "platform_version", "packages", "git_commit", "machine"):
            assert key in line
    (paper,) = tmp_path.glob("paper-quick-*.json")
    data = _strict(paper)
    kinds = {r["kind"] for r in data["rows"]}
    assert {"conditions", "convergence", "lambda", "runtime", "pass"} <= kinds
    assert len([r for r in data["rows"] if r["kind"] == "pass"]) >= 4
    (e2e,) = tmp_path.glob("e2e-*.json")
    _strict(e2e)
    assert list(tmp_path.glob("paper-quick-pass-*.png")) and list(tmp_path.glob("harness-*.md"))


def test_harness_rejects_unknown_suite(tmp_path):
    proc = _run(tmp_path, "--suite", "echo,nope", timeout=60)
    assert proc.returncode == 2 and "--suite" in proc.stderr and "nope" in proc.stderr


@pytest.mark.large
def test_harness_all_quick(tmp_path):
    proc = _run(tmp_path, "--suite", "all", timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    (jsonl,) = tmp_path.glob("harness-*.jsonl")
    suites = {json.loads(line)["suite"] for line in jsonl.read_text().splitlines()}
    # every suite of the harness writes rows, none is left out of a quick run
    import harness

    assert suites == set(harness.SUITES)


def _looped_penalty(paper, base, conditions, seeds, lams, *, invariance_seeds, max_iter):
    """Experiment 3 as one ``reconstruct`` call per problem (the reference of the batched one)."""
    from clisar.imaging import reconstruct
    from clisar.pipeline import simulate

    import numpy as np

    rows, inv, histories = [], [], {}
    for missing, snr in conditions:
        for seed in seeds:
            sim = simulate(paper._cond(base, missing, snr, seed))
            y = sim.noisy.astype(np.complex64)
            full = np.ones(sim.mask.shape, bool)
            for lam in lams:
                out = {}
                for rule, kw in paper.PENALTY_RULES.items():
                    track = (missing, snr) == conditions[0] and lam in (lams[0], lams[-1])
                    truth = reconstruct(sim.clean, full, lam=lam, max_iter=max_iter, **kw).image if track else None
                    r = reconstruct(y, sim.mask, lam=lam, max_iter=max_iter, truth=truth, **kw)
                    out[rule] = r
                    rows.append({"experiment": "penalty", "missing": missing, "snr_db": snr, "seed": seed,
                                 "lam_rel": lam, "rule": rule, "iterations": r.iterations, "converged": r.converged,
                                 "objective": r.objective, "nmse_truth_db": paper._nmse_truth(r.image, sim.truth)})
                    if track:
                        histories.setdefault((lam, rule), []).append(np.asarray(r.history.nmse, float))
                if seed in seeds[:invariance_seeds]:
                    ref = out["iadmm"]
                    g = math.sqrt(y.size)
                    for label, data, lam_abs, dft in (("y, λ × 1e3", y * np.float32(1e3), ref.lam * 1e3, "unitary"),
                                                      ("y, λ × 1e-3", y * np.float32(1e-3), ref.lam * 1e-3, "unitary"),
                                                      ("unnormalised DFT", y, ref.lam * g, "unnormalised")):
                        r = reconstruct(data, sim.mask, method="iadmm", lam=lam_abs, lam_scale="absolute", dft=dft,
                                        max_iter=max_iter)
                        inv.append({"experiment": "invariance", "missing": missing, "snr_db": snr, "seed": seed,
                                    "lam_rel": lam, "change": label, "iterations": r.iterations,
                                    "reference_iterations": ref.iterations, "identical": r.iterations == ref.iterations})
    return rows, inv, histories


def _looped_paper_mode(paper, base, seeds, *, max_iter):
    """Experiment 4 as one ``reconstruct`` call per problem."""
    from clisar.imaging import reconstruct
    from clisar.pipeline import simulate

    import numpy as np

    rows, curves = [], {}
    for seed in seeds:
        sim = simulate(paper._cond(base, *paper.CONDITIONS[0], seed))
        y = sim.noisy.astype(np.complex64)
        g2 = float(y.size)
        for dft, lam in (("unnormalised", paper.PAPER_LAM), ("unitary", paper.PAPER_LAM / g2 * math.sqrt(g2))):
            best = reconstruct(y, sim.mask, method="iadmm", lam=lam, lam_scale="absolute", dft=dft, tol=1e-7,
                               max_iter=max_iter)
            for rule, kw in (("admm δ = 1", dict(method="admm", rho=1.0)),
                             ("residual balancing from δ = 1", dict(method="iadmm", penalty="residual_balancing",
                                                                    rho=1.0)),
                             ("iadmm (adaptive)", dict(method="iadmm"))):
                r = reconstruct(y, sim.mask, lam=lam, lam_scale="absolute", dft=dft, max_iter=max_iter, **kw)
                gap = (np.asarray(r.history.objective) - best.objective) / abs(best.objective)
                curves.setdefault((dft, rule), []).append(gap)
                rows.append({"experiment": "paper_mode", "dft": dft, "lam": lam, "lam_rel": r.lam_rel, "seed": seed,
                             "rule": rule, "iterations": r.iterations, "converged": r.converged, "max_iter": max_iter,
                             "objective_gap": float((r.objective - best.objective) / abs(best.objective)),
                             "nmse_truth_db": paper._nmse_truth(r.image, sim.truth)})
    return rows, curves


def _same_curves(a: dict, b: dict, tol: float = 0.0) -> bool:
    import numpy as np

    def same(x, y):
        if tol == 0:
            return np.array_equal(x, y, equal_nan=True)
        return x.shape == y.shape and np.allclose(x, y, rtol=tol, atol=tol, equal_nan=True)

    return list(a) == list(b) and all(len(a[k]) == len(b[k]) and all(same(x, y) for x, y in zip(a[k], b[k]))
                                      for k in a)


def test_paper_batched_rows_equal_looped():
    """The paper bench's batched penalty and paper-mode experiments give the rows, invariance
    checks and curves of one reconstruct call per problem, exactly."""
    import paper

    base = paper.QUICK_SCENE.replace(**{"radar.n_freqs": 32, "radar.n_pulses": 32})
    conditions, seeds, lams = paper.CONDITIONS[:2], [1, 2], (0.3, 0.1, 0.05)
    got = paper.exp_penalty(base, conditions, seeds, None, lams, lambda s: None, invariance_seeds=1, max_iter=400)
    want = _looped_penalty(paper, base, conditions, seeds, lams, invariance_seeds=1, max_iter=400)
    assert got[0] == want[0]
    assert got[1] == want[1]
    assert _same_curves(got[2], want[2])
    got = paper.exp_paper_mode(base, seeds, None, lambda s: None, max_iter=200)
    want = _looped_paper_mode(paper, base, seeds, max_iter=200)
    assert got[0] == want[0]
    assert _same_curves(got[1], want[1], tol=0.0)
