"""Start-up benchmark: what a user waits for before any science happens.

    python bench/startup.py [--device SEL] [--repeats R] [--cold C]

Each measurement runs in a fresh Python process, as a user's command would:

* ``import clisar`` and ``clisar --help`` (median and minimum of R runs; the interpreter's own
  start, measured with ``python -c pass``, is listed so it can be subtracted);
* ``clisar demo`` on a **cold** machine: every cache the first run fills is emptied first (PoCL's
  kernel cache through ``POCL_CACHE_DIR``, pyopencl's binary cache, matplotlib's font cache and
  clisar's own build marks through ``XDG_CACHE_HOME`` in a new temporary folder), then the
  **warm** run right after with the same, now filled, caches. C pairs; the ratio cold / warm
  is the figure of merit (the first demo should cost at most 2.5× a warm one).

The demo's own report gives the split: stage times and the ``setup`` timing (program builds,
first-launch compiles, FFT plans) read from its report.json.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402


def _wall(cmd: list, env: dict | None = None, timeout_s: float = 600.0) -> float:
    """Wall time of one process, which must succeed."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s, check=False)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr[-2000:]}")
    return dt


def _stats(times: list) -> dict:
    return {"min_s": float(min(times)), "median_s": float(statistics.median(times)), "runs": len(times)}


def demo_pair(device: str | None, workdir: Path) -> dict:
    """One cold demo (empty caches) and the warm demo after it; times and the reports' setup."""
    caches = workdir / "caches"
    env = dict(os.environ, XDG_CACHE_HOME=str(caches / "xdg"), POCL_CACHE_DIR=str(caches / "pocl"))
    env.pop("MPLCONFIGDIR", None)  # matplotlib's font cache then lives under XDG_CACHE_HOME too
    cmd = [sys.executable, "-m", "clisar", "demo", "-q", "--force"] + (["--device", device] if device else [])
    out = {}
    for name in ("cold", "warm"):
        folder = workdir / name
        out[f"{name}_s"] = _wall(cmd + ["--out", str(folder)], env)
        report = json.loads((folder / "report.json").read_text())
        out[f"{name}_setup_s"] = float(report["timings_s"].get("setup", float("nan")))
        out[f"{name}_pipeline_s"] = float(report["timings_s"]["total"])
    out["ratio"] = out["cold_s"] / out["warm_s"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--repeats", type=int, default=7, help="runs of each start-up command (default 7)")
    ap.add_argument("--cold", type=int, default=2, help="cold/warm demo pairs (default 2)")
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    meta["case"] = {"repeats": args.repeats, "cold_pairs": args.cold}
    py = sys.executable
    commands = {
        "python -c pass": [py, "-c", "pass"],
        "import clisar": [py, "-c", "import clisar"],
        "clisar --help": [py, "-m", "clisar", "--help"],
        "clisar demo --help": [py, "-m", "clisar", "demo", "--help"],
    }
    rows = []
    for name, cmd in commands.items():
        _wall(cmd)  # the operating system's file cache, as for any second command
        row = {"what": name} | _stats([_wall(cmd) for _ in range(args.repeats)])
        rows.append(row)
        print(f"  {name:<22} median {row['median_s']:.3f} s  min {row['min_s']:.3f} s", flush=True)
    pairs = []
    for i in range(args.cold):
        with tempfile.TemporaryDirectory(prefix="clisar-startup-") as tmp:
            pair = demo_pair(args.device, Path(tmp))
        pairs.append(pair)
        print(f"  demo pair {i + 1}: cold {pair['cold_s']:.2f} s (setup {pair['cold_setup_s']:.2f}), warm "
              f"{pair['warm_s']:.2f} s (setup {pair['warm_setup_s']:.2f}): {pair['ratio']:.2f}×", flush=True)
    for kind in ("cold", "warm"):
        rows.append({"what": f"clisar demo, {kind}"} | _stats([p[f"{kind}_s"] for p in pairs])
                    | {"setup_s": statistics.median(p[f"{kind}_setup_s"] for p in pairs),
                       "pipeline_s": statistics.median(p[f"{kind}_pipeline_s"] for p in pairs)})
    ratio = statistics.median(p["ratio"] for p in pairs)
    rows.append({"what": "demo cold / warm", "ratio": ratio})
    md = ["# Start-up benchmark\n",
          f"- device: {meta['device']} [{meta['device_type']}], {meta['platform']} ({meta['platform_version']})",
          f"- machine: {meta['machine']}; python {meta['python']}; commit {meta['git_commit']}, {meta['date_utc']}",
          f"- each figure is a fresh process; start-up commands: median and min of {args.repeats} runs after one "
          f"untimed run; demo: {args.cold} cold/warm pairs, cold = every cache emptied (PoCL, pyopencl, "
          "matplotlib, clisar's build marks), warm = the run right after. Shared, noisy machine.\n",
          "| what | median s | min s | pipeline s | setup s |", "|---|---:|---:|---:|---:|"]
    for r in rows:
        if "ratio" in r:
            continue
        extra = (f"{r['pipeline_s']:.2f} | {r['setup_s']:.2f}" if "setup_s" in r else "– | –")
        md.append(f"| {r['what']} | {r['median_s']:.3f} | {r['min_s']:.3f} | {extra} |")
    md += ["", f"First demo on a cold machine: **{ratio:.2f}×** a warm one (median of {args.cold} pairs). "
           "pipeline s: the run's own total (no interpreter start, imports or file writing); setup s: the part of "
           "it spent building OpenCL programs, compiling kernels at their first launch and planning FFTs."]
    text = "\n".join(md) + "\n"
    js, mdp = _common.write("startup", dev, _common.jsonable(meta), _common.jsonable(rows), text)
    print(text)
    print(f"wrote {js} and {mdp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
