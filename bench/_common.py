"""Shared benchmark plumbing: provenance, timing, result files."""

from __future__ import annotations

import datetime
import importlib.metadata
import json
import os
import platform
import socket
import subprocess
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def provenance(device) -> dict:
    """Machine, device, platform and package versions, git commit."""
    versions = {}
    for pkg in ("clisar", "numpy", "scipy", "pyopencl", "pyvkfft", "sgp4", "trimesh"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, check=False).stdout.strip() or None
    except OSError:
        commit = None
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    info = device.info
    return {
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "machine": f"{cpu}, {os.cpu_count()} logical cores",
        "device": info.name,
        "device_type": info.type,
        "platform": info.platform,
        "platform_version": info.platform_version,
        "driver_version": info.driver_version,
        "fp64": info.fp64,
        "python": platform.python_version(),
        "packages": versions,
        "git_commit": commit,
    }


def timed(fn, repeats: int):
    """(first_call_s, min_s, median_s, result): the first call includes program builds."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return first, float(np.min(times)), float(np.median(times)), out


def machine_tag(device) -> str:
    kind = "gpu" if device.info.type == "GPU" else "cpu"
    name = "".join(c if c.isalnum() else "-" for c in device.info.name.lower()).strip("-")
    return f"{kind}-{name[:40]}-{os.cpu_count()}cores"


def write(name: str, device, meta: dict, rows: list, markdown: str) -> tuple[Path, Path]:
    """Write bench/results/<name>-<machine>.json and .md atomically."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    stem = RESULTS / f"{name}-{machine_tag(device)}"
    out = {}
    for ext, text in ((".json", json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n"), (".md", markdown)):
        path = stem.with_suffix(ext)
        tmp = path.with_suffix(ext + ".tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
        out[ext] = path
    return out[".json"], out[".md"]
