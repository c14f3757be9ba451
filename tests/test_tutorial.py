"""docs/tutorial.md runs top to bottom as one script: its ```python blocks, pasted in order into
one file, run in a fresh folder (Dask workers included), write the files the text names, and
run again in the same folder (outputs replaced with force=True, the sweep resumed)."""

import ast
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

TUTORIAL = Path(__file__).resolve().parent.parent / "docs" / "tutorial.md"

#: seconds one run of the script may take; it takes about 30 s on a 2-core machine with PoCL
TIMEOUT_S = 300

RUN_FILES = ["report.md", "report.json", "data.npz", "data.mat", "scene.toml", "clisar-outputs.json",
             "comparison.png", "image_iadmm_lad.png"]
SWEEP_FILES = ["results.csv", "summary.md", "summary.csv", "sweep.toml"]


def tutorial_script() -> str:
    """The tutorial's ```python blocks, in order, as one script."""
    blocks = re.findall(r"^```python[ \t]*\n(.*?)^```[ \t]*$", TUTORIAL.read_text(encoding="utf-8"), re.S | re.M)
    assert blocks, f"no ```python blocks in {TUTORIAL}"
    return "\n".join(blocks)


def _run(script: Path, cwd: Path) -> tuple[int, str]:
    """Run ``script`` in ``cwd`` in its own process group; returns (exit status, output). On a
    timeout (or Ctrl-C) the whole group, the script and the Dask workers it started, is killed
    while the script is still unreaped (so its id cannot name another group), then reaped."""
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONUNBUFFERED="1")
    # a busy machine can take long to start the Dask workers: allow it (unless the user set it)
    env.setdefault("DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT", "120s")
    proc = subprocess.Popen([sys.executable, str(script)], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=30)
        raise AssertionError(f"the tutorial script ran past {TIMEOUT_S} s; its output:\n{out[-6000:]}") from None
    finally:
        if proc.poll() is None:  # interrupted (Ctrl-C) while waiting: leave no process behind
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate(timeout=30)
    return proc.returncode, out


def test_tutorial_blocks_form_one_valid_script():
    tree = ast.parse(tutorial_script(), filename="tutorial.py")
    # work that a Dask worker would repeat on import sits under the main guard: at the top level
    # only imports, definitions, constants and the guard itself
    for node in tree.body:
        if isinstance(node, ast.If):
            assert ast.unparse(node.test) == "__name__ == '__main__'", ast.unparse(node.test)
        else:
            assert isinstance(node, (ast.Import, ast.ImportFrom, ast.Assign)), ast.unparse(node)[:200]


def test_tutorial_runs_as_one_script_twice(tmp_path):
    script = tmp_path / "tutorial.py"
    script.write_text(tutorial_script(), encoding="utf-8")

    rc, out = _run(script, tmp_path)
    assert rc == 0, out[-6000:]
    assert (tmp_path / "image.png").stat().st_size > 0
    for name in RUN_FILES:
        assert (tmp_path / "out" / "run1" / name).stat().st_size > 0, name
    for name in SWEEP_FILES:
        assert (tmp_path / "out" / "sweep1" / name).stat().st_size > 0, name
    assert len(list((tmp_path / "out" / "sweep1" / "cases").glob("*.json"))) == 12
    assert "12 cases run, 0 already finished, 0 failed" in out, out[-6000:]

    # the same script again in the same folder: outputs replaced, every sweep case reused
    rc, out = _run(script, tmp_path)
    assert rc == 0, out[-6000:]
    assert "0 cases run, 12 already finished, 0 failed" in out, out[-6000:]
    for name in RUN_FILES:
        assert (tmp_path / "out" / "run1" / name).stat().st_size > 0, name
