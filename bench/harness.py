"""One benchmark harness over every suite: ``python -m bench [--suite S[,S...]] [--quick]``.

Suites (each a list of :class:`Case`; every case runs in its own Python process, so one case's
program caches, threads and memory never colour another's timings):

* ``echo``, ``noise``, ``imaging``, ``geometry``, ``target``, ``optics``: the per-stage benchmarks
  (``bench/<suite>.py``, run through their ``main(argv)`` with the case's flags). Each times
  after a warm-up, reports program / plan creation apart, the minimum and median of its
  repeats, and the error of every timed output; peers (NumPy references, finufft, pyproximal,
  pylops, skyfield where installed) run interleaved in the same process.
* ``e2e``: :func:`clisar.pipeline.run` on the default scene, stage by stage (first call and
  min / median of the repeats), single against double precision.
* ``backprojection``: the exact, interpolated and factorized back-projection forms in
  pixel·pulses per second with their error against exact, the presets end to end, and FISTA on
  the exact model with each adjoint (``bench/backprojection.py``).
* ``autofocus``: orbit-prediction and phase errors on the ISS pass, what range alignment, PGA,
  minimum-entropy and joint sparse estimation recover, and their cost (``bench/autofocus.py``);
  and the cost case alone in 5 runs, each its own process (``autofocus-cost-runs-<machine>.md``).
* ``polar``: error against run time of range-Doppler, polar format and back-projection on a
  wide-angle turntable and the radar presets, sparse imaging on each model, and the crossover
  (``bench/polar.py``).
* ``startup``: ``import clisar``, ``clisar --help`` and the first demo on emptied caches against
  a warm one, each in a fresh process (``bench/startup.py``).
* ``paper``: the source paper's experiments (``bench/paper.py``).

Every result line records device, platform version, package versions, git commit and machine.
Outputs, under ``bench/results/`` (``bench/results/quick/`` with ``--quick``, so a smoke run
never overwrites a full one):

* each suite's own ``<suite>-<machine>.{json,md}`` (and PNGs),
* ``harness-<machine>.jsonl``: one JSON object per result row of this run (suite, case, mode,
  the row, provenance),
* ``harness-<machine>.md``: the run's summary (wall time per suite, headline ratios, links)
  and ``harness-*-<machine>.png`` Pareto plots (error against time) of this run's echo and
  imaging rows.

``--quick`` (a smoke run: small sizes, one or two repeats) writes under ``bench/results/quick/``,
which git ignores, so smoke output never stands beside published results. The full mode took
4244 s on a shared 2-core AMD EPYC with PoCL (imaging 774 s, polar 753 s, paper 531 s, autofocus
337 s + 247 s for the cost runs, echo 303 s, sweep 241 s, the rest under 50 s each; target was
stopped after 932 s: without embreex its exact occlusion reference took hours, which
``bench/target.py`` now skips). Each summary states its own wall time.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT))
import _common  # noqa: E402

SUITES = ("echo", "noise", "imaging", "backprojection", "polar", "autofocus", "geometry", "target", "optics", "e2e", "sweep", "startup",
          "paper")


@dataclasses.dataclass(frozen=True)
class Case:
    """One benchmark process: ``script`` (``bench/<script>.py``, or ``e2e`` for the pipeline
    case below) with ``full`` or ``quick`` arguments; ``device``: whether it takes ``--device``."""

    suite: str
    name: str
    script: str
    full: tuple = ()
    quick: tuple = ()
    device: bool = True
    timeout_s: float = 3600.0

    def argv(self, quick: bool, device: str | None) -> list:
        out = list(self.quick if quick else self.full)
        if device and self.device:
            out += ["--device", device]
        return out


CASES = {
    "echo": [Case("echo", "echo", "echo", full=(),
                  quick=("--pulses", "32", "--freqs", "64", "--scatterers", "512", "--repeats", "1"))],
    "noise": [Case("noise", "noise", "noise", full=(), quick=("--repeats", "1", "--sizes", "65536"))],
    "imaging": [Case("imaging", "imaging", "imaging", full=(),
                     quick=("--quick", "--sizes", "128", "--error-sizes", "64", "--omp-sizes", "64"))],
    "backprojection": [Case("backprojection", "backprojection", "backprojection", full=(),
                            quick=("--size", "32", "--repeats", "1", "--cases", "turntable"))],
    "polar": [Case("polar", "polar", "polar", full=(), quick=("--quick",))],
    "autofocus": [Case("autofocus", "autofocus", "autofocus", full=(), quick=("--quick",)),
                  Case("autofocus", "cost-runs", "autofocus", full=("--cost-runs", "5"),
                       quick=("--cost-runs", "2", "--cost-repeats", "1", "--cost-repeats-polar", "1"))],
    "geometry": [Case("geometry", "geometry", "geometry", full=(), quick=("--repeats", "1", "--pulses", "512"))],
    "target": [Case("target", "target", "target", full=(), quick=("--quick", "--repeats", "1"), device=False)],
    "optics": [Case("optics", "optics", "optics", full=(), quick=("--quick", "--repeats", "1"))],
    "e2e": [Case("e2e", "pipeline", "e2e", full=("--repeats", "5"), quick=("--quick", "--repeats", "2"))],
    "sweep": [Case("sweep", "sweep", "sweep", full=(), quick=("--quick",))],
    "startup": [Case("startup", "startup", "startup", full=(), quick=("--repeats", "2", "--cold", "1"))],
    "paper": [Case("paper", "paper", "paper", full=(), quick=("--quick",))],
}


# ---------------------------------------------------------------------------------------------
# end-to-end case (runs in a child process like every other case)
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class PipelineCase:
    """The default scene with dotted-key ``changes`` (see :meth:`clisar.scene.Scene.replace`)."""

    name: str
    changes: tuple = ()


PIPELINE_CASES = (PipelineCase("single precision"), PipelineCase("double precision", (("radar.precision", "double"),)))


def e2e_main(argv=None) -> int:
    """Time :func:`clisar.pipeline.run` stage by stage; error next to every time (echo: against
    the double-precision echo of the same scene; imaging: NMSE against the full aperture)."""
    import numpy as np

    import clisar
    from clisar.pipeline import run
    from clisar.scene import DEFAULT_SCENE

    ap = argparse.ArgumentParser(description=e2e_main.__doc__)
    ap.add_argument("--device", default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        from paper import QUICK_SCENE as base
    else:
        base = DEFAULT_SCENE
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    r = base.radar
    meta["case"] = {"scene": f"default scene, {r.n_freqs} × {r.n_pulses}", "repeats": args.repeats, "quick": args.quick}
    rows, echoes = [], {}
    for case in PIPELINE_CASES:
        scene = base.replace(**dict(case.changes))
        t0 = time.perf_counter()
        first = run(scene, device=dev)  # warm-up: kernel builds, FFT plans, mesh loading
        first_total = time.perf_counter() - t0
        runs = [run(scene, device=dev) for _ in range(max(1, args.repeats))]
        echoes[case.name] = runs[-1].simulation.clean
        stages = {k: [x.simulation.timings_s[k] for x in runs] for k in first.simulation.timings_s}
        for name in first.methods:
            stages[f"image {name}"] = [x.methods[name].metrics["runtime_s"] for x in runs]
        stages["total"] = [x.timings_s["total"] for x in runs]
        for stage, times in stages.items():
            f = (first.simulation.timings_s.get(stage) if stage in first.simulation.timings_s else
                 first.methods[stage[6:]].metrics["runtime_s"] if stage.startswith("image ") else first_total)
            row = {"case": case.name, "stage": stage, "first_s": f, "min_s": float(np.min(times)),
                   "median_s": float(np.median(times))}
            if stage.startswith("image "):
                row["nmse_db"] = runs[-1].methods[stage[6:]].metrics["nmse_db"]
                row["iterations"] = runs[-1].methods[stage[6:]].metrics["iterations"]
            rows.append(row)
        print(f"  {case.name}: total min {rows[-1]['min_s']:.3f} s (first {first_total:.2f} s)", flush=True)
    ref = echoes.get("double precision")
    if ref is not None:
        for row in rows:
            if row["stage"] == "echo":
                e = echoes[row["case"]]
                row["echo_rel_error_vs_double"] = float(np.linalg.norm(e - ref) / np.linalg.norm(ref))
    md = ["# End-to-end pipeline benchmark\n",
          f"- device: {meta['device']} [{meta['device_type']}], {meta['platform']} ({meta['platform_version']})",
          f"- machine: {meta['machine']}; commit {meta['git_commit']}, {meta['date_utc']}",
          f"- {meta['case']['scene']}; first call (builds, plans) and min / median of {args.repeats} runs. Error: echo "
          "against the double-precision echo; imaging NMSE (dB) against the same method on the full aperture. Noisy "
          "shared machine.\n",
          "| case | stage | first s | min ms | median ms | error |", "|---|---|---:|---:|---:|---|"]
    for row in rows:
        err = (f"{row['echo_rel_error_vs_double']:.2g} rel." if "echo_rel_error_vs_double" in row else
               f"NMSE {row['nmse_db']:.2f} dB, {row['iterations']} it." if "nmse_db" in row else "")
        md.append(f"| {row['case']} | {row['stage']} | {row['first_s']:.3f} | {1e3 * row['min_s']:.1f} | "
                  f"{1e3 * row['median_s']:.1f} | {err} |")
    text = "\n".join(md) + "\n"
    js, mdp = _common.write("e2e", dev, _common.jsonable(meta), _common.jsonable(rows), text)
    print(text)
    print(f"wrote {js} and {mdp}")
    return 0


# ---------------------------------------------------------------------------------------------
# child process: run one script's main(argv), capture what it writes
# ---------------------------------------------------------------------------------------------
def _child(script: str, results_dir: str, capture: str, argv: list) -> int:
    _common.RESULTS = Path(results_dir)
    captured = {}
    original_write = _common.write

    def write(name, device, meta, rows, markdown):
        captured.update(name=name, meta=meta, rows=rows, markdown=None)
        paths = original_write(name, device, meta, rows, markdown)
        captured["files"] = [str(p) for p in paths]
        return paths

    _common.write = write
    if script == "e2e":
        rc = e2e_main(argv)
    else:
        spec = importlib.util.spec_from_file_location(f"bench_{script}", HERE / f"{script}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        # scripts that skip writing in their smoke mode still render a report: keep its rows
        if hasattr(mod, "markdown"):
            inner = mod.markdown

            def markdown(meta, rows, *rest):
                text = inner(meta, rows, *rest)
                captured.setdefault("meta", meta)
                captured.setdefault("rows", rows)
                captured.setdefault("markdown", text)
                return text

            mod.markdown = markdown
        rc = mod.main(argv)
        if "files" not in captured and captured.get("rows") is not None and os.environ.get("CLISAR_BENCH_TAG"):
            # the smoke mode of a script that does not write: keep its report beside the others
            stem = _common.RESULTS / f"{script}-{os.environ['CLISAR_BENCH_TAG']}"
            files = []
            for ext, text in ((".json", json.dumps(_common.jsonable({"meta": captured["meta"], "rows": captured["rows"]}), indent=2,
                                                   allow_nan=False) + "\n"), (".md", captured["markdown"])):
                stem.with_suffix(ext).write_text(text)
                files.append(str(stem.with_suffix(ext)))
            captured["files"] = files
    captured.pop("markdown", None)
    Path(capture).write_text(json.dumps(_common.jsonable({"rc": rc, **captured}), allow_nan=False))
    return int(rc or 0)


# ---------------------------------------------------------------------------------------------
# summaries
# ---------------------------------------------------------------------------------------------
def _fmt(v, spec=".3g"):
    return "–" if v is None else format(v, spec)


def headline(suite: str, rows: list) -> list:
    """A few ratios per suite (from rows of the same run)."""
    out = []
    try:
        if suite == "echo":
            for r in (r for r in rows if r.get("section") == "ratios"):
                out.append(f"{r['kind']}: {r['what']}: {r['ratio']:.1f}× ({1e3 * r['clisar_s']:.1f} vs {1e3 * r['peer_s']:.1f} ms; "
                           f"errors {r['clisar_error']:.2g} vs {r['peer_error']:.2g})")
        elif suite == "noise":
            for r in rows:
                if r.get("method") == "device" and r.get("x_numpy"):
                    out.append(f"{r['model']} A={r['A']} Γ={r['gamma']} {r['samples']} samples {r['precision']}: "
                               f"{r['x_numpy']:.1f}× the NumPy twin, power error {r['power_rel_error']:+.2g} (1σ {r['power_sigma']:.1g})")
            out = out[:4]
        elif suite == "imaging":
            for r in (r for r in rows if r.get("section") == "ratios" and r["dtype"] == "complex64"
                      and r["kind"] in ("like for like", "end to end") and r["peer"].startswith("numpy")):
                out.append(f"ADMM {r['size']}² {r['mask']} mask, {r['kind']}: {r['ratio']:.2f}× {r['peer']} "
                           f"(NMSE {r['clisar_nmse']:.3g} vs {r['peer_nmse']:.3g})")
            et = [r for r in rows if r.get("section") == "error_time" and r.get("engine") == "opencl"]
            np_ = {(r["size"], r["method"]): r for r in rows if r.get("section") == "error_time" and r.get("engine") == "numpy"}
            for r in et:
                peer = np_.get((r["size"], r["method"]))
                if peer and r["method"] in ("admm", "iadmm", "omp"):
                    out.append(f"{r['size']}² {r['method']}: {1e3 * r['wall_s']:.1f} ms, {peer['wall_s'] / r['wall_s']:.1f}× the NumPy "
                               f"reference, NMSE {r['nmse']:.2g} (reference {peer['nmse']:.2g})")
            br = [r for r in rows if r.get("section") == "batch_ratios"]
            for key in dict.fromkeys((r["grid"], r["loss"]) for r in br):  # the largest batch of each grid and loss
                r = max((q for q in br if (q["grid"], q["loss"]) == key), key=lambda q: q["batch"])
                ext = " (loops extrapolated)" if r.get("loops_extrapolated") else ""
                if "d_over_a" in r:
                    out.append(f"batched iadmm {r['loss']} {r['grid']}², B = {r['batch']}: ImagingPlan {r['d_pps']:.3g} problems/s, "
                               f"{r['d_over_a']:.2f}× the loop of reconstruct, {r['d_over_b']:.2f}× the SciPy batch, "
                               f"{r['d_over_best_scipy']:.2f}× the fastest SciPy ({r['best_scipy']}){ext}")
                else:
                    out.append(f"batched iadmm {r['loss']} {r['grid']}², B = {r['batch']}: SciPy batch {r['b_pps']:.3g} problems/s, "
                               f"{r['b_over_c']:.2f}× its B = 1 loop, loop of reconstruct {r['a_pps']:.3g}/s{ext} (no ImagingPlan)")
        elif suite == "geometry":
            for r in rows:
                if r.get("min_s") is not None:
                    out.append(f"{r['case']} ({r['size']}): min {1e3 * r['min_s']:.2f} ms, error {r['error']:.3g} {r['error_kind']}")
        elif suite == "target":
            for r in rows:
                if r.get("kind") != "occlusion":
                    continue
                if r.get("rays") is None:
                    out.append(f"occlusion {r['mesh']}, K {r['K']}: exact per-pulse reference ({r['backend']}) {r['first_s']:.3g} s")
                elif r.get("step_deg") == 1.0:
                    out.append(f"occlusion {r['mesh']} {r['backend']} at 1° aspect steps: {r['min_s']:.3g} s, {r['rays']} rays, "
                               f"mismatch {r['mismatch']:.2g}")
        elif suite == "e2e":
            for r in rows:
                if r["stage"] in ("total", "echo", "image iadmm"):
                    err = r.get("echo_rel_error_vs_double")
                    out.append(f"{r['case']} {r['stage']}: min {1e3 * r['min_s']:.1f} ms (first {r['first_s']:.2f} s)"
                               + (f", echo rel. error vs double {err:.2g}" if err is not None else ""))
        elif suite == "sweep":
            for r in rows:
                if r["save"] == "metrics" and r["mode"] in ("in process", "dask"):
                    where = f"{r['workers']} worker(s)" if r["workers"] else "in process"
                    out.append(f"sweep, {r['size']} cases, {where}: {r['cases_per_min']:.0f} cases/min, overhead "
                               f"{1e3 * r['overhead_s']:.1f} ms/case, max metric difference vs in process "
                               f"{r['max_metric_diff']:.2g}")
        elif suite == "backprojection":
            for r in rows:
                if r["case"] == "turntable" and r["engine"] == "opencl":
                    err = "" if r["error_db"] is None else f", error vs exact {r['error_db']:.1f} dB"
                    out.append(f"back-projection {r['form']} {r['precision']}: {r['pixel_pulses_per_s']:.3g} "
                               f"pixel·pulses/s{err}")
                elif r["case"] == "preset" and r["form"] != "exact":
                    out.append(f"back-projection {r['preset']} {r['form']}: {r['s']:.3g} s, NMSE vs exact "
                               f"{r['nmse_vs_exact_db']:.1f} dB")
                elif r["case"] == "fista":
                    out.append(f"fista exact model, {r['form']} adjoint: {r['s']:.3g} s, NMSE vs full-aperture "
                               f"exact {r['nmse_vs_full_exact_db']:.2f} dB")
        elif suite == "autofocus":
            for r in rows:
                if r["case"] == "full" and r["autofocus"] == "entropy" and r["seed"] == 1:
                    out.append(f"{r['errors']} errors, full aperture: entropy {r['entropy_uncorrected']:.3f} → "
                               f"{r['entropy']:.3f} (error-free {r['entropy_free']:.3f}), NMSE {r['nmse_db']:.2f} dB "
                               f"(error-free {r['nmse_free_db']:.2f})")
                elif r["case"] == "cost":
                    out.append(f"{r['size']} {r['what']}: {r['s']:.3g} s, {r['x_iadmm']:.2f}× one iadmm solve")
            spans = {}
            for r in rows:
                if r["case"] == "cost-runs":
                    spans.setdefault((r["size"], r["what"]), []).append(r["x_iadmm"])
            for (size, what), xs in spans.items():
                if what not in ("iadmm", "admm"):
                    out.append(f"{size} {what}: {min(xs):.2f}–{max(xs):.2f}× one iadmm solve over {len(xs)} runs")
        elif suite == "polar":
            for r in rows:
                if r["case"] == "preset" and r["formation"] != "backprojection":
                    nm = r["nmse_vs_bp_db"]
                    out.append(f"preset {r['preset']} {r['formation']}: {r['s']:.3g} s, entropy {r['entropy']:.4f}"
                               + (f", NMSE vs BP {nm:.1f} dB" if nm is not None else ""))
                elif r["case"] == "sparse":
                    nm = r["nmse_vs_bp_db"]
                    out.append(f"sparse {r['preset']} iadmm on {r['formation']}: {r['s']:.3g} s"
                               + (f", NMSE vs full-aperture BP {nm:.2f} dB" if nm is not None else ""))
        elif suite == "startup":
            for r in rows:
                if "ratio" in r:
                    out.append(f"first demo on a cold machine {r['ratio']:.2f}× a warm one")
                elif r["what"] in ("import clisar", "clisar --help") or r["what"].startswith("clisar demo"):
                    out.append(f"{r['what']}: median {r['median_s']:.2f} s")
        elif suite == "paper":
            rt = {(r["method"], r["runs"]): r for r in rows if r.get("kind") == "runtime"}
            n = max((k[1] for k in rt), default=0)
            if n:
                out.append(f"run time over {n} trials: omp {1e3 * rt['omp', n]['mean_s']:.1f} ms, admm "
                           f"{1e3 * rt['admm', n]['mean_s']:.1f} ms, iadmm {1e3 * rt['iadmm', n]['mean_s']:.1f} ms "
                           f"(iadmm/admm {rt['iadmm', n]['mean_s'] / rt['admm', n]['mean_s']:.2f})")
            for c in (r for r in rows if r.get("kind") == "penalty_summary"):
                out.append(f"iadmm ÷ admm(δ = 1) iterations over {c['cases']} cases: geometric mean "
                           f"{_fmt(c['geo_mean_ratio'], '.3f')}, worst {_fmt(c['worst_ratio'], '.2f')}")
            for c in (r for r in rows if r.get("kind") == "conditions" and r["method"] in ("iadmm", "iadmm_lad")
                      and (r["missing"], r["snr_db"]) == (0.6, -10.0)):
                out.append(f"{c['method']} at 60 % / −10 dB: NMSE vs truth {_fmt(c['nmse_truth_db'], '.2f')} dB")
    except (StopIteration, KeyError, TypeError, ZeroDivisionError) as exc:
        out.append(f"(no headline: {type(exc).__name__} {exc})")
    return out


def _plots(results: dict, out_dir: Path, tag: str) -> dict:
    import paper

    plots = {}
    if results.get("echo", {}).get("rows"):
        p = out_dir / f"harness-pareto-echo-{tag}.png"
        if paper.pareto_echo_from({"meta": results["echo"]["meta"], "rows": results["echo"]["rows"]}, p, "this run"):
            plots["echo"] = p.name
    if results.get("imaging", {}).get("rows"):
        p = out_dir / f"harness-pareto-imaging-{tag}.png"
        if paper.pareto_imaging_from({"meta": results["imaging"]["meta"], "rows": results["imaging"]["rows"]}, p, "this run"):
            plots["imaging"] = p.name
    return plots


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="all", help=f"comma-separated suites: {', '.join(SUITES)}, or all (default)")
    ap.add_argument("--quick", action="store_true", help="small sizes and few repeats (a smoke run, a few minutes)")
    ap.add_argument("--device", default=None, help="OpenCL device selection passed to every suite that takes one")
    ap.add_argument("--results-dir", default=None, help="output folder (default bench/results, or bench/results/quick with --quick)")
    ap.add_argument("--_child", nargs=3, metavar=("SCRIPT", "RESULTS", "CAPTURE"), help=argparse.SUPPRESS)
    args, rest = ap.parse_known_args(argv)
    if args._child:
        return _child(*args._child, [a for a in rest if a != "--"])
    if rest:
        ap.error(f"unrecognised arguments: {' '.join(rest)}")
    names = list(SUITES) if args.suite == "all" else [s.strip() for s in args.suite.split(",") if s.strip()]
    bad = [s for s in names if s not in SUITES]
    if bad or not names:
        ap.error(f"--suite: expected a comma-separated list of {', '.join(SUITES)} or 'all', got {args.suite!r}")
    out_dir = Path(args.results_dir).resolve() if args.results_dir else (_common.RESULTS / "quick" if args.quick else _common.RESULTS)
    logs = out_dir / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    mode = "quick" if args.quick else "full"

    import clisar

    dev = clisar.get_device(args.device)
    prov = _common.provenance(dev)
    tag = _common.machine_tag(dev)
    results, summary, records = {}, [], []
    t_all = time.perf_counter()
    for suite in names:
        for case in CASES[suite]:
            capture = logs / f"{case.suite}-{case.name}.capture.json"
            capture.unlink(missing_ok=True)
            cmd = [sys.executable, str(Path(__file__).resolve()), "--_child", case.script, str(out_dir), str(capture), "--",
                   *case.argv(args.quick, args.device)]
            log_path = logs / f"{case.suite}-{case.name}.log"
            print(f"[{suite}/{case.name}] {' '.join(cmd[3:])}", flush=True)
            t0 = time.perf_counter()
            with open(log_path, "w") as fh:
                try:
                    rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT, timeout=case.timeout_s,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1", **({"CLISAR_BENCH_TAG": tag} if args.quick else {})}).returncode
                except subprocess.TimeoutExpired:
                    rc = 124
            wall = time.perf_counter() - t0
            got = json.loads(capture.read_text()) if capture.is_file() else {}
            rows = got.get("rows") or []
            results[suite] = got
            meta = got.get("meta") or prov
            keep = ("date_utc", "host", "machine", "device", "device_type", "platform", "platform_version", "driver_version",
                    "fp64", "python", "packages", "git_commit")
            case_prov = {k: meta.get(k, prov.get(k)) for k in keep}
            for i, row in enumerate(rows):
                records.append({"suite": suite, "case": case.name, "mode": mode, "index": i, "result": row, **case_prov})
            summary.append({"suite": suite, "case": case.name, "rc": rc, "wall_s": wall, "rows": len(rows),
                            "files": [Path(f).name for f in got.get("files", [])], "headline": headline(suite, rows),
                            "log": str(log_path.relative_to(out_dir))})
            print(f"[{suite}/{case.name}] rc {rc}, {wall:.1f} s, {len(rows)} rows", flush=True)
    total = time.perf_counter() - t_all

    jsonl = _common.write_jsonl(out_dir / f"harness-{tag}.jsonl", records)
    plots = _plots(results, out_dir, tag)
    md = [f"# Benchmark harness run ({mode})\n",
          f"- device: {prov['device']} [{prov['device_type']}], {prov['platform']} ({prov['platform_version']})",
          f"- machine: {prov['machine']}; python {prov['python']}; " + ", ".join(f"{p} {v}" for p, v in prov["packages"].items() if v),
          f"- commit {prov['git_commit']}, {prov['date_utc']}; command `python -m bench --suite {args.suite}"
          + (" --quick" if args.quick else "") + f"`; total wall time {total:.0f} s",
          f"- result rows: `{jsonl.name}` (one JSON object per row, with provenance). The machine is shared: timings are noisy.\n",
          "| suite | case | status | wall s | rows | report |", "|---|---|---|---:|---:|---|"]
    for s in summary:
        report = ", ".join(f"[{f}]({f})" for f in s["files"] if f.endswith(".md")) or f"log: `{s['log']}`"
        md.append(f"| {s['suite']} | {s['case']} | {'ok' if s['rc'] == 0 else 'FAILED rc ' + str(s['rc'])} | {s['wall_s']:.1f} | "
                  f"{s['rows']} | {report} |")
    md.append("")
    for s in summary:
        if s["headline"]:
            md += [f"## {s['suite']}\n", *[f"- {h}" for h in s["headline"]], ""]
    for key, name in plots.items():
        md += [f"![{key} error against time]({name})", ""]
    md_path = out_dir / f"harness-{tag}.md"
    tmp = md_path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(md) + "\n")
    os.replace(tmp, md_path)
    print("\n".join(md))
    print(f"wrote {jsonl} and {md_path}")
    return 0 if all(s["rc"] == 0 for s in summary) else 1


if __name__ == "__main__":
    sys.exit(main())
