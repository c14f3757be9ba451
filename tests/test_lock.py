"""requirements.lock against pyproject.toml: every dependency the demo, the tests and the
benchmarks use is pinned exactly with its hashes, within pyproject's range, and (outside
`make test-latest`) the running environment holds exactly the locked versions."""

import os
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
#: the extras scripts/setup.sh installs from the lock (all = gpu + sweep + plot)
LOCKED_EXTRAS = ("gpu", "sweep", "plot", "test", "bench")


def _lock() -> tuple[dict, str]:
    """({canonical name: (version, hashes)}, the lock's Python) from requirements.lock."""
    text = (ROOT / "requirements.lock").read_text()
    python = re.search(r"^# lock-python: *(\S+)", text, re.M).group(1)
    pins = {}
    for block in re.split(r"\n(?=[A-Za-z0-9])", text):
        m = re.match(r"([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", block)
        if m:
            pins[canonicalize_name(m.group(1))] = (m.group(2), re.findall(r"--hash=sha256:([0-9a-f]{64})", block))
    return pins, python


def _requirements() -> list:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in LOCKED_EXTRAS:
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    return [r for r in reqs if canonicalize_name(r.name) != "clisar"]


def test_the_lock_pins_every_dependency_with_hashes_within_the_ranges():
    pins, python = _lock()
    assert re.fullmatch(r"3\.\d+", python)
    assert pins and all(hashes for _, hashes in pins.values()), [n for n, (_, h) in pins.items() if not h]
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in pins, f"{req.name} (pyproject.toml) is not in requirements.lock: run make lock"
        assert req.specifier.contains(Version(pins[name][0]), prereleases=True), (
            f"requirements.lock pins {req.name}=={pins[name][0]}, outside pyproject's {req.specifier}")


@pytest.mark.skipif(os.environ.get("CLISAR_DEPS") == "latest", reason="make test-latest: the newest releases")
def test_the_environment_holds_the_locked_versions():
    pins, python = _lock()
    if f"{sys.version_info[0]}.{sys.version_info[1]}" != python:
        pytest.skip(f"the lock is for Python {python}")
    wrong = {}
    for name, (version, _) in pins.items():
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = None
        if have is None or Version(have) != Version(version):
            wrong[name] = (version, have)
    assert not wrong, f"installed versions differ from requirements.lock (locked, installed): {wrong}; run make setup"
