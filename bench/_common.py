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
    for pkg in ("clisar", "numpy", "scipy", "pyopencl", "pyvkfft", "sgp4", "trimesh", "distributed"):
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


def provenance_lines(meta: dict, run_note: str = "") -> list:
    """The device / machine / commit lines every result file starts with (markdown bullets)."""
    return [f"- device: {meta['device']} [{meta['device_type']}], {meta['platform']} ({meta['platform_version']})",
            f"- machine: {meta['machine']}; python {meta['python']}; "
            + ", ".join(f"{p} {v}" for p, v in meta["packages"].items() if v),
            f"- commit {meta['git_commit']}, {meta['date_utc']}" + (f"; {run_note}" if run_note else "")]


def publish(name: str, device, meta: dict, rows: list, markdown: str) -> int:
    """Write the result files (see :func:`write`), print the table and where it went; 0."""
    json_path, md_path = write(name, device, meta, rows, markdown)
    print(markdown)
    print(f"written {json_path} and {md_path}")
    return 0


def jsonable(obj):
    """A copy of nested dicts / lists / NumPy values that ``json`` writes as strict JSON (NaN and
    infinities become None)."""
    import math

    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (str, type(None))):
        return obj
    return str(obj)


def write_jsonl(path: Path, records) -> Path:
    """Write one strict-JSON object per line, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text("".join(json.dumps(jsonable(r), allow_nan=False) + "\n" for r in records))
    os.replace(tmp, path)
    return path


def pareto_front(points) -> list:
    """Indices of the (time, error) points no other point beats in both (lower is better),
    sorted by time."""
    pts = [(float(t), float(e)) for t, e in points]
    order = sorted(range(len(pts)), key=lambda i: (pts[i][0], pts[i][1]))
    front, best = [], float("inf")
    for i in order:
        t, e = pts[i]
        if e < best and t == t and e == e:
            front.append(i)
            best = e
    return front


def pareto_plot(panels, path: Path, *, xlabel: str, ylabel: str, title: str, traces=None) -> Path:
    """Log-log scatter of (label, time, error) points per panel with the Pareto front drawn;
    ``traces``: per panel, (label, [[time, error], ...]) curves (error along the iterations)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(6.5 * len(panels), 5), squeeze=False)
    for j, (ptitle, pts) in enumerate(panels):
        ax = axes[0, j]
        floor = min([e for _, _, e in pts if e > 0] or [1e-16]) / 10
        xy = [(t, e if e > 0 else floor) for _, t, e in pts]
        if traces and j < len(traces):
            for label, tr in traces[j]:
                tr = [(t, e) for t, e in tr if t is not None and e is not None and t > 0 and e > 0]
                if len(tr) > 1:
                    ax.plot(*zip(*tr), lw=0.8, alpha=0.5)
        for (label, _, e), (t, y) in zip(pts, xy):
            ax.scatter([t], [y], s=25, marker="o" if e > 0 else "*")
            ax.annotate(label + ("" if e > 0 else " (exact)"), (t, y), fontsize=7, xytext=(3, 3), textcoords="offset points")
        front = pareto_front(xy)
        if front:
            ax.step([xy[i][0] for i in front], [xy[i][1] for i in front], where="post", color="k", lw=1, alpha=0.6,
                    label="Pareto front")
            ax.legend(fontsize=8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(ptitle, fontsize=9)
        ax.grid(alpha=0.3, which="both")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
