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
