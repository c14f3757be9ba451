"""Sweep throughput: cases per minute on 1 and 2 Dask workers, and the sweep machinery's cost.

    python bench/sweep.py [--quick] [--device SEL] [--cases N]
    python bench/sweep.py --batch [--cases N] [--device SEL]

Two case sizes: ``small`` (the built-in satellite on a turntable, 32 × 32 samples, rd and admm:
~0.1 s of work, so the machinery shows) and ``pass`` (the default ISS pass at 64 × 64, rd, omp,
admm, iadmm: the paper's quick scene). Each runs the same cases (one axis of seeds) in this
process without Dask (``workers=0``), then on a ``LocalCluster`` of 1 and of 2 worker processes.
Each cluster is started and warmed up (one case per worker: kernel builds, FFT plans) before the
timed sweep, and its start is reported apart. Per case:

* ``case s``: the worker's own time for the case (scene → report, measured on the worker);
* ``overhead s``: workers × wall / cases − case s, the time per case a worker is not running a
  case (scheduling, transfer of the record and arrays, storing, waiting);
* error: the largest difference of any metric (times excluded: run time, setup) between this mode and the
  in-process run of the same cases. 0 means identical results.

``--batch``: groups of cases (``batch_cases``) against one case per task, on a LocalCluster
of 2 workers started and warmed up once: the paper's quick scene at 128 × 128 (``batch128``,
rd, omp, admm, iadmm, iadmm_lad), ``--cases`` seeds (default 200), the ungrouped sweep first,
then the grouped one; error is the largest metric difference between the two (times excluded).

The machine is a shared 2-core CPU where an OpenCL CPU device already uses both cores: two
workers compete for them, so their throughput shows the cost of that contention, not a gain.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.sweeps import SweepSpec, sweep  # noqa: E402
from clisar.sweeps.worker import WorkerSetup  # noqa: E402
from paper import QUICK_SCENE  # noqa: E402

SMALL = clisar.Scene().replace(**{"target.orbit": "turntable", "radar.n_freqs": 32, "radar.n_pulses": 32,
                                  "radar.bandwidth_hz": 0.25e9, "imaging.methods": ["rd", "admm"]})
SIZES = {"small": SMALL, "pass": QUICK_SCENE}
#: --batch: the quick scene at 128 pulses × 128 frequencies
BATCH128 = QUICK_SCENE.replace(**{"radar.n_freqs": 128, "radar.n_pulses": 128})


def _spec(base, seeds, save=("metrics",)) -> SweepSpec:
    return SweepSpec(base=base, axes={}, seeds=list(seeds), save=list(save), name="bench")


def _metric_diff(a: dict, b: dict) -> float:
    worst = 0.0
    for cid, rec in a.items():
        for method, m in rec.get("metrics", {}).items():
            for k, v in m.items():
                if k.endswith("_s"):  # times (run time, setup): they differ by process, not by result
                    continue
                w = b[cid]["metrics"][method][k]
                if isinstance(v, float) and np.isnan(v) and np.isnan(w):
                    continue
                worst = max(worst, abs(float(v) - float(w)))
    return worst


def _row(size, mode, workers, res, reference, start_s=float("nan"), warm_s=float("nan"), save="metrics"):
    case_s = np.array([r["case_s"] for r in res.records.values()])
    n = len(res.records)
    w = max(workers, 1)
    return dict(size=size, mode=mode, workers=workers, save=save, cases=n, start_s=start_s, warmup_s=warm_s,
                wall_s=res.wall_s, cases_per_min=60.0 * n / res.wall_s, case_s=float(case_s.mean()),
                overhead_s=w * res.wall_s / n - float(case_s.mean()),
                max_metric_diff=_metric_diff(res.records, reference) if reference is not None else 0.0,
                failed=len(res.failed))


def _cluster(workers: int):
    """(cluster, client, start seconds) of a LocalCluster of ``workers`` processes, one thread
    each, with the workers' set-up plugin."""
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    client.register_plugin(WorkerSetup(ignore_interrupt=True))
    return cluster, client, time.perf_counter() - t0


def bench_size(size: str, base, n_cases: int, device, log) -> list:
    rows = []
    seeds = range(1, n_cases + 1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # in process, after a warm-up case with the same shapes (kernel builds, plans)
        sweep(_spec(base, [10_000]), workers=0, device=device)
        serial = sweep(_spec(base, seeds), tmp / "serial", workers=0, device=device)
        rows.append(_row(size, "in process", 0, serial, None))
        log(f"  {size}: in process {rows[-1]['cases_per_min']:.0f} cases/min")
        for workers in (1, 2):
            cluster, client, start_s = _cluster(workers)
            try:
                t0 = time.perf_counter()
                sweep(_spec(base, range(20_000, 20_000 + workers)), client=client, device=device)  # warm-up
                warm_s = time.perf_counter() - t0
                res = sweep(_spec(base, seeds), tmp / f"dask{workers}", client=client, device=device)
                rows.append(_row(size, "dask", workers, res, serial.records, start_s, warm_s))
                log(f"  {size}: {workers} worker(s) {rows[-1]['cases_per_min']:.0f} cases/min")
                if workers == 2:
                    res = sweep(_spec(base, seeds, ("images", "echo")), tmp / "dask-arrays", client=client,
                                device=device)
                    rows.append(_row(size, "dask", workers, res, serial.records, start_s, warm_s,
                                     save="metrics+images+echo"))
            finally:
                client.close()
                cluster.close()
        # what `clisar sweep --workers 2` costs end to end: cluster start, warm-up and all
        t0 = time.perf_counter()
        cold = sweep(_spec(base, seeds), tmp / "cold", workers=2, device=device)
        rows.append(_row(size, "dask, cold start", 2, cold, serial.records) | {"wall_s": time.perf_counter() - t0})
        rows[-1]["cases_per_min"] = 60.0 * rows[-1]["cases"] / rows[-1]["wall_s"]
    return rows


def bench_batch(base, n_cases: int, device, log, workers: int = 2) -> list:
    """One case per task against groups of cases, the same seeds, on one warm LocalCluster."""
    rows = []
    seeds = range(1, n_cases + 1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cluster, client, start_s = _cluster(workers)
        try:
            t0 = time.perf_counter()
            warm = range(30_000, 30_000 + 2 * workers)  # one group per worker and single cases
            sweep(_spec(base, warm), client=client, device=device, batch_cases=False)
            sweep(_spec(base, warm), client=client, device=device)
            warm_s = time.perf_counter() - t0
            single = sweep(_spec(base, seeds), tmp / "single", client=client, device=device, batch_cases=False)
            rows.append(_row("batch128", "one case per task", workers, single, None, start_s, warm_s))
            log(f"  one case per task: {rows[-1]['cases_per_min']:.2f} cases/min")
            grouped = sweep(_spec(base, seeds), tmp / "grouped", client=client, device=device)
            groups = sorted({r["group_cases"] for r in grouped.records.values()})
            rows.append(_row("batch128", f"groups ({'/'.join(map(str, groups))} cases)", workers, grouped,
                             single.records, start_s, warm_s))
            log(f"  groups: {rows[-1]['cases_per_min']:.2f} cases/min, max metric difference "
                f"{rows[-1]['max_metric_diff']:.3g}")
        finally:
            client.close()
            cluster.close()
    return rows


def markdown(meta, rows, wall_s) -> str:
    md = ["# Sweep throughput\n",
          *_common.provenance_lines(meta, f"this run {wall_s:.0f} s"),
          "- sizes: `small` = built-in satellite on a turntable, 32 × 32, rd + admm; `pass` = the default ISS pass at "
          "64 × 64, rd + omp + admm + iadmm. Cases differ by seed. `case s`: the worker's own time per case; "
          "`overhead s` = workers × wall / cases − case s; `start s`: LocalCluster start; `warm-up s`: one case per "
          "worker (kernel builds, plans); `cold start`: the whole `sweep(..., workers=2)` call as the CLI runs it. "
          "`max Δ metric`: largest difference of any metric (times excluded: run time, setup) against the in-process run: 0 is "
          "bit-identical. Shared 2-core machine: noisy; one OpenCL CPU device already uses both cores.\n",
          "| size | mode | workers | save | cases | start s | warm-up s | wall s | cases/min | case s | overhead s "
          "| max Δ metric | failed |",
          "|---|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['size']} | {r['mode']} | {r['workers']} | {r['save']} | {r['cases']} | {r['start_s']:.2f} "
                  f"| {r['warmup_s']:.2f} | {r['wall_s']:.2f} | {r['cases_per_min']:.0f} | {r['case_s']:.3f} "
                  f"| {r['overhead_s']:.3f} | {r['max_metric_diff']:.2g} | {r['failed']} |")
    return "\n".join(md) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--device", default=None)
    ap.add_argument("--cases", type=int, default=None, help="cases per size (default 48 small, 16 pass; quick 8, 4)")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--batch", action="store_true", help="groups of cases against one case per task, 128 x 128")
    ap.add_argument("--formation", default=None, help="--batch: imaging.formation of the cases (default the "
                    "scene's, auto: at 128 x 128 admm and iadmm image on the polar model there, case by case)")
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    t0 = time.perf_counter()
    if args.batch:
        n = args.cases or 200
        base = BATCH128 if args.formation is None else BATCH128.replace(**{"imaging.formation": args.formation})
        rows = bench_batch(base, n, args.device, print)
        meta = _common.provenance(dev) | {"case": dict(cases=n, size="128 x 128", batch=True,
                                                       formation=base.imaging.formation)}
        text = markdown(meta, rows, time.perf_counter() - t0)
        text = text.replace("# Sweep throughput\n", "# Sweep throughput: groups of cases against one case per task\n", 1)
        name = "sweep-batch" if args.formation is None else f"sweep-batch-{args.formation}"
        return _common.publish(name, dev, meta, rows, text)
    counts = {"small": 8, "pass": 4} if args.quick else {"small": 48, "pass": 16}
    rows = []
    for size, base in SIZES.items():
        rows += bench_size(size, base, args.cases or counts[size], args.device, print)
    meta = _common.provenance(dev) | {"case": dict(counts=counts, quick=args.quick)}
    text = markdown(meta, rows, time.perf_counter() - t0)
    return _common.publish("sweep", dev, meta, rows, text)


if __name__ == "__main__":
    sys.exit(main())
