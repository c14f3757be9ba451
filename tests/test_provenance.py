"""Every published benchmark figure has a source: each bold figure in the README's Performance
section (the peers table included) occurs in a results file under ``bench/results/`` (in a table,
in the files its row names, or its table's introduction where the row names none), and every
table there names results files that exist. Reads files only (no device, no benchmark run)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results"

#: a decimal number, optionally signed and in e-notation (after − is read as -)
NUMBER = re.compile(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\d])", re.IGNORECASE)
#: a bench/results path named in the text: a markdown link target or a code span
RESULT_PATH = re.compile(r"bench/results/[\w.*\-/]+\.(?:md|json|png)")


def performance_section(text: str) -> str:
    """The README's ``## Performance`` section, up to the next level-2 heading."""
    m = re.search(r"^## Performance.*?(?=^## (?!#))", text, re.MULTILINE | re.DOTALL)
    assert m, "README has no '## Performance' section"
    return m.group(0)


def _canonical(token: str) -> str:
    """One spelling per number: − as -, e-notation with its exponent as an integer (1.4e-06 and
    1.4e-6 alike); trailing zeros of a plain decimal are kept (a quoted precision is part of it)."""
    token = token.replace("\u2212", "-")
    if "e" in token.lower():
        mant, exp = re.split(r"[eE]", token)
        return f"{mant}e{int(exp)}"
    return token


def numbers(text: str) -> list:
    """The numbers of a text, canonical: a range a–b gives a and b; − is the minus sign."""
    text = text.replace("\u2212", "-").replace("\u2013", " ").replace("\u2014", " ")
    return [_canonical(t) for t in NUMBER.findall(text)]


def bold_figures(section: str) -> list:
    """(bold text, its numbers) for every ``**...**`` holding a number."""
    out = []
    for b in re.findall(r"\*\*(.+?)\*\*", section):
        nums = numbers(b)
        if nums:
            out.append((b, nums))
    return out


def file_numbers(path: Path) -> set:
    return set(numbers(path.read_text(errors="replace")))


def result_numbers(results_dir: Path = RESULTS) -> set:
    found = set()
    for path in list(results_dir.rglob("*.md")) + list(results_dir.rglob("*.json")):
        found.update(file_numbers(path))
    return found


def named_numbers(text: str) -> set | None:
    """The numbers of the results files a text names (globs expanded), with each .md file's
    .json twin; None where it names none."""
    paths = set()
    for name in RESULT_PATH.findall(text):
        for path in ROOT.glob(name):
            paths.update({path, path.with_suffix(".json"), path.with_suffix(".md")})
    if not paths:
        return None
    found = set()
    for path in paths:
        if path.is_file() and path.suffix in (".md", ".json"):
            found.update(file_numbers(path))
    return found


def tables(section: str) -> list:
    """(text before the table since the previous table or heading, table text) per table."""
    out, before, table = [], [], []
    for line in section.splitlines() + [""]:
        if line.startswith("|"):
            table.append(line)
            continue
        if table:
            out.append(("\n".join(before), "\n".join(table)))
            before, table = [], []
        if line.startswith("#"):
            before = []
        before.append(line)
    return out


def missing_figures(readme: str, found: set) -> list:
    """(bold text, number) of every bold figure whose number no results file holds: in a table
    row, the files the row names (or its table's introduction, where the row names none); outside
    tables, any file under bench/results/ (``found``)."""
    section = performance_section(readme)
    missing, in_tables = [], set()
    for before, table in tables(section):
        intro = named_numbers(before)
        for row in table.splitlines():
            in_tables.add(row)
            pool = named_numbers(row)
            pool = pool if pool is not None else (intro if intro is not None else found)
            missing += [(b, n) for b, nums in bold_figures(row) for n in nums if n not in pool]
    rest = "\n".join(line for line in section.splitlines() if line not in in_tables)
    missing += [(b, n) for b, nums in bold_figures(rest) for n in nums if n not in found]
    return missing


@pytest.fixture(scope="module")
def readme():
    return (ROOT / "README.md").read_text()


def test_every_bold_figure_is_in_a_results_file(readme):
    figures = bold_figures(performance_section(readme))
    assert len(figures) >= 5, figures  # the section publishes figures
    missing = missing_figures(readme, result_numbers())
    assert not missing, f"bold figures in README's Performance section found in no file under bench/results/: {missing}"


def test_every_table_names_existing_results_files(readme):
    section = performance_section(readme)
    found_tables = tables(section)
    assert len(found_tables) >= 2, "the Performance section and its peers table"
    for before, table in found_tables:
        named = RESULT_PATH.findall(before + "\n" + table)
        assert named, f"a table names no results file:\n{table[:300]}"
    for path in set(RESULT_PATH.findall(section)):
        assert list(ROOT.glob(path)), f"README names {path}, which does not exist"


def test_the_check_catches_a_figure_no_results_file_holds(readme):
    """A bold figure changed to one no results file holds is reported."""
    found = result_numbers()
    bold = bold_figures(performance_section(readme))[0][0]
    changed = re.sub(r"\d+(?:\.\d+)?", "9999999.123", bold, count=1)
    assert "9999999.123" not in found
    broken = readme.replace(f"**{bold}**", f"**{changed}**", 1)
    assert any(b == changed for b, _ in missing_figures(broken, found))
    assert not any(b == bold for b, _ in missing_figures(readme, found))


def test_numbers_are_read_like_the_results_files():
    assert numbers("**−4.64 dB**") == ["-4.64"]
    assert numbers("0.082–0.093 rad") == ["0.082", "0.093"]
    assert numbers("3.5× / 4.3×, 1.4e-06") == ["3.5", "4.3", "1.4e-6"]
    assert "3.0" not in numbers("3.05 13.0")
