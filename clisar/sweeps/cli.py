"""``clisar sweep SPEC.toml --out DIR [--scheduler ADDRESS | --workers N]``: the console driver."""

from __future__ import annotations

import sys
import time


def add_cli(subparsers, command=None) -> None:
    """Register ``clisar sweep``; ``command(name, **kw)``, when given, makes the subparser (the
    CLI's, with its shared options: --device, --quiet, ...)."""
    p = (command or subparsers.add_parser)(
        "sweep", help="run a parameter sweep (a scene file plus a [sweep] table) as Dask tasks; re-running resumes",
        description="Run every case of a sweep file on a dask.distributed cluster (default: a local cluster, one "
                    "worker per GPU, or two CPU workers) and write one row per case to DIR/results.csv, each "
                    "case's record to DIR/cases/, arrays on request to DIR/data/, and summary.md with plots. "
                    "Re-running the same command skips the finished cases.")
    p.add_argument("spec", nargs="?", help="sweep TOML file (print an example with --example)")
    p.add_argument("-o", "--out", default=None, help="results folder (default: sweep-out/<sweep name>)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="address of a running Dask scheduler, e.g. tcp://head:8786")
    where.add_argument("--workers", type=int, default=None, metavar="N",
                       help="local cluster size (default: one per GPU, else 2); 0 runs in this process without Dask")
    p.add_argument("--dashboard", default=None, metavar="HOST:PORT", help="where a local cluster serves Dask's "
                   "dashboard and metrics (default 127.0.0.1 on a free port: this machine only)")
    p.add_argument("--seeds", type=int, default=None, help="override sweep.seeds with a count")
    p.add_argument("--save", default=None, help="override sweep.save, comma separated: metrics,images,echo,history")
    p.add_argument("--no-retry", action="store_true", help="keep cases recorded as failed instead of re-running them")
    p.add_argument("--force", action="store_true", help="add this sweep's cases to a folder that holds another "
                   "sweep (other name or base scene); the old spec is kept under DIR/history/")
    p.add_argument("--no-batch", action="store_true", help="run one case per task instead of groups of cases "
                   "imaged together (same results; see docs/sweep.md, \"Groups of cases\")")
    p.add_argument("--dry-run", action="store_true", help="list the cases (and which are finished), the groups "
                   "and their imaging plans' memory, and stop")
    p.add_argument("--example", action="store_true", help="print an example sweep file and stop")
    p.set_defaults(func=_cmd_sweep)


class _Console:
    """Progress on stderr: a tqdm bar on a terminal (when tqdm is installed; failed cases are
    written above it), else one line per finished case with the rate and the time left."""

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self.started = 0
        self.bar = None
        self.failed = 0

    def _say(self, text: str) -> None:
        if self.bar is not None:
            self.bar.write(text, file=sys.stderr)
        else:
            print(text, file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def __call__(self, event: dict) -> None:
        if self.quiet:
            return
        if event["kind"] == "start":
            self.t0 = time.perf_counter()
            self.started = event["total"] - event["todo"]
            where = event["scheduler"]
            if event.get("workers") is not None:
                where += f", {event['workers']} worker{'s' * (event['workers'] != 1)}"
            self._say(f"{event['total']} cases: {event['skipped']} already finished, {event['todo']} to run ({where})")
            if event.get("dashboard"):
                self._say(f"Dask dashboard: {event['dashboard']}")
            if sys.stderr.isatty() and event["todo"]:
                try:
                    from tqdm import tqdm
                except ImportError:
                    tqdm = None
                if tqdm is not None:
                    self.bar = tqdm(total=event["todo"], file=sys.stderr, unit="case", dynamic_ncols=True)
            return
        rec, case = event["record"], event["case"]
        done, total = event["done"], event["total"]
        elapsed = time.perf_counter() - self.t0
        rate = (done - self.started) / elapsed if elapsed > 0 else 0.0
        left = (total - done) / rate if rate > 0 else float("nan")
        width = len(str(total))
        status = "ok" if rec["status"] == "ok" else "FAILED"
        line = f"[{done:>{width}}/{total}] {status:<6} {rec.get('case_s', float('nan')):6.2f} s  {case.label}"
        if rec.get("worker") is not None:
            line += f"  (worker {rec['worker']})"
        if rec["status"] != "ok":
            err = rec.get("error", {})
            line += f"\n      {err.get('type', '')}: {err.get('message', '')}"
        if total - done and rate > 0:
            line += f"  · {60 * rate:.0f} cases/min, {left:.0f} s left"
        if self.bar is None:
            self._say(line)
            return
        self.failed += rec["status"] != "ok"
        if rec["status"] != "ok":
            self._say(line)
        self.bar.set_postfix_str(f"{self.failed} failed" if self.failed else "all ok")
        self.bar.update(1)


def _cmd_sweep(args) -> int:
    from pathlib import Path

    from ..errors import ClisarValueError
    from .runner import sweep
    from .spec import EXAMPLE, load_sweep
    from .store import SweepStore

    if args.example:
        print(EXAMPLE, end="")
        return 0
    if args.seed is not None:
        raise ClisarValueError("--seed: a sweep's seeds come from sweep.seeds or --seeds (a count from the base "
                               "scene's scene.seed); set scene.seed in the sweep file")
    if not args.spec:
        raise ClisarValueError("spec: expected a sweep TOML file (clisar sweep --example prints one)")
    from ..imaging.methods import load_plugins

    load_plugins()  # every method of the group clisar.methods, before the sweep's scenes are checked
    spec = load_sweep(args.spec)
    if args.seeds is not None:
        spec.seeds = args.seeds  # a count from the base scene's seed; validated below
    if args.save is not None:
        spec.save = [s.strip() for s in args.save.split(",") if s.strip()]
    spec.__post_init__()  # re-validate the overrides
    out = Path(args.out) if args.out else Path("sweep-out") / spec.name
    say = print  # -q drops progress only, never results
    if args.dry_run:
        cases = spec.expand()
        store = SweepStore(out)
        for c in cases:
            done = store.finished(c, spec.save) is not None if out.is_dir() else False
            say(f"{c.index:>5}  {c.case_id}  {'finished' if done else 'to run  '}  {c.label}")
        say(f"{len(cases)} cases; results would go to {out}/")
        for line in _group_lines(cases, args):
            say(line)
        return 0
    console = _Console(args.quiet)
    workers = args.workers
    try:
        try:
            result = sweep(spec, out, client=args.scheduler, workers=workers, device=args.device,
                           retry_failed=not args.no_retry, progress=console, force=args.force, summary=True,
                           dashboard=args.dashboard, batch_cases=not args.no_batch)
        finally:
            console.close()
    except KeyboardInterrupt:
        print(f"clisar: interrupted; finished cases are kept in {out}/: run the same command again to resume",
              file=sys.stderr)
        return 130
    files = result.files
    n_ok, n_err = len(result.ok), len(result.failed)
    say(f"\n{len(result.cases)} cases: {n_ok} ok, {n_err} failed ({result.ran} ran now in {result.wall_s:.1f} s, "
        f"{result.skipped} were already finished)")
    say(f"wrote {out}/results.csv, {out}/summary.md and {len([f for f in files if f.suffix == '.png'])} plots")
    return 0 if n_err == 0 else 3


def _group_lines(cases, args) -> list:
    """The dry run's account of the groups (:func:`clisar.sweeps.runner.case_groups`) a sweep
    would run, with each kind of group's imaging-plan memory per method."""
    from ..pipeline import imaging_plan_lines
    from .runner import CPU_WORKERS, case_groups

    if args.no_batch:
        return ["one case per task (--no-batch)"]
    workers = args.workers if args.workers is not None else (1 if args.scheduler is None else 2)
    if args.workers is None and args.scheduler is None:
        from ..device import devices

        workers = sum(1 for i in devices() if i.type.upper() == "GPU") or CPU_WORKERS
    groups = case_groups(cases, max(1, workers))
    sizes = sorted({len(g) for g in groups}, reverse=True)
    out = [f"{len(groups)} groups of cases imaged together on {max(1, workers)} worker"
           f"{'s' * (max(1, workers) != 1)} (sizes {', '.join(map(str, sizes))}; --no-batch: one case per task)"]
    seen = set()
    for g in groups:
        scene = cases[g[0]].scene
        key = (scene.radar.n_freqs, scene.radar.n_pulses, tuple(scene.imaging.methods), len(g))
        if key in seen:
            continue
        seen.add(key)
        out += imaging_plan_lines(scene, len(g), what=f"a group of {len(g)} cases, {scene.radar.n_freqs} × "
                                                      f"{scene.radar.n_pulses}")
    return out
