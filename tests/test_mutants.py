"""The mutation check (scripts/mutants.py) follows the code: every mutant still applies, names the
test files that exist, and the runner tells a caught mutant from a survivor."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _mutants():
    spec = importlib.util.spec_from_file_location("mutants", ROOT / "scripts" / "mutants.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("mutants", mod)  # its dataclass looks its module up by name
    spec.loader.exec_module(mod)
    return mod


def test_every_mutant_applies_once_and_names_existing_tests():
    mod = _mutants()
    names = [m.name for m in mod.MUTANTS]
    assert len(names) == len(set(names)), "mutant names repeat"
    assert len(mod.MUTANTS) >= 21
    for m in mod.MUTANTS:
        text = (ROOT / m.path).read_text()
        assert text.count(m.old) == 1, f"{m.name}: its text occurs {text.count(m.old)} times in {m.path}"
        assert m.old != m.new and text.replace(m.old, m.new, 1) != text, m.name
        for t in m.tests:
            assert (ROOT / t.split("::")[0]).is_file(), f"{m.name}: no test file {t}"


def test_the_runner_calls_a_failing_test_caught_and_a_passing_one_survived(tmp_path):
    mod = _mutants()
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_a.py").write_text("def test_ok():\n    assert True\n")
    (tmp_path / "tests" / "test_b.py").write_text("def test_broken():\n    assert 1 == 2\n")
    assert mod._pytest(tmp_path, ("tests/test_a.py",), 120)[0] == "passed"
    outcome, first, _ = mod._pytest(tmp_path, ("tests/test_b.py",), 120)
    assert outcome == "failed" and first == "tests/test_b.py::test_broken"
    # a file that cannot be collected is neither caught nor survived
    (tmp_path / "tests" / "test_c.py").write_text("import no_such_module_anywhere\n")
    assert mod._pytest(tmp_path, ("tests/test_c.py",), 120)[0] == "error"


@pytest.mark.parametrize("only", ["no-such-mutant"])
def test_an_unknown_mutant_is_refused_by_name(only, capsys):
    with pytest.raises(SystemExit):
        _mutants().main(["--only", only, "--list"])
    assert "no-such-mutant" in capsys.readouterr().err
