"""The source paper's experiments on clisar's default scene, each averaged over several seeds.

    python bench/paper.py [--quick] [--seeds S] [--device SEL] [--results-dir DIR]

Every run goes through :func:`clisar.pipeline.run` (or :func:`clisar.pipeline.simulate` and
:func:`clisar.imaging.reconstruct` with the scene's own settings), so the numbers are those a
user gets from ``clisar run``; the condition and λ experiments are :func:`clisar.sweep` sweeps
(Dask workers; ``--workers``, ``--sweep-dir`` to keep and resume them). The seed changes the pulse-dropout mask, the noise and the
surface sampling; the spread is the standard deviation over seeds.

Experiments:

1. ``missing``: entropy, contrast, NMSE (gain-corrected magnitudes against the same method on the
   full-aperture noise-free echo) and TBR of rd, omp, admm, iadmm at 60 / 70 / 80 % missing
   pulses, SNR −10 dB.
2. ``snr``: the same at SNR +10 / −10 / −30 dB with 60 % missing.
3. ``lambda``: iadmm image entropy (and NMSE against the truth map) against λ at four SNRs.
4. ``convergence``: relative error ‖Z_k − X_ref‖²/‖X_ref‖² per iteration (``history.nmse``) of
   admm and iadmm at 60 % missing, −10 dB: at the default λ = 0.3 and at λ = 0.05.
5. ``runtime``: average run time of omp, admm and iadmm over the first 1, 5 and 20 trials
   (different seeds), the methods interleaved on each trial after one warm-up.
6. ``pass``: the target imaged at several CPIs from rise to set (aspect and rotation change),
   a figure grid with each interval's elevation and rotation angle.

Also Pareto plots of error against run time, read from the echo and imaging benchmarks'
result files (``bench/results/echo-*.json``, ``imaging-*.json``) rather than re-run.

Timings are wall-clock seconds on a shared machine: noisy. ``--quick`` runs a 64 × 64 scene
with two seeds (a smoke run).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar import orbit  # noqa: E402
from clisar.data import DEFAULT_SEARCH_START_UTC, DEFAULT_SITE, ISS_TLE  # noqa: E402
from clisar.imaging import reconstruct  # noqa: E402
from clisar.pipeline import run, simulate  # noqa: E402
from clisar.scene import DEFAULT_SCENE  # noqa: E402
from clisar.sweeps import SweepSpec, sweep  # noqa: E402

METHODS = ("rd", "omp", "admm", "iadmm")
METRICS = ("entropy", "contrast", "nmse_db", "nmse_truth_db", "tbr_db", "runtime_s", "iterations")
MISSING = (0.6, 0.7, 0.8)
SNRS_DB = (10.0, -10.0, -30.0)
LAMBDA_SNRS_DB = (10.0, 0.0, -10.0, -30.0)
LAMBDAS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.7)
RUNTIME_COUNTS = (1, 5, 20)
CONVERGENCE_LAMS = (0.3, 0.05)

#: the default scene at a quarter of the samples (same pass; resolution cells twice as large)
QUICK_SCENE = DEFAULT_SCENE.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.25e9,
                                       "radar.prf_hz": 20.0, "imaging.omp.max_iter": 60})


def _clean(v):
    """JSON-safe float (NaN and inf become None)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def _stats(values) -> tuple[float, float]:
    a = np.array([np.nan if v is None else v for v in values], float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


# ---------------------------------------------------------------------------------------------
# experiments
# ---------------------------------------------------------------------------------------------
def _sweep(name, base, seeds, sweep_args, *, axes=None, cases=None, save=("metrics",)):
    """Run one experiment as a clisar sweep; (spec, result) with every case finished."""
    spec = SweepSpec(base=base, axes=axes or {}, cases=cases or [{}], seeds=list(seeds), save=list(save), name=name)
    out = Path(sweep_args["dir"]) / name
    res = sweep(spec, out, workers=sweep_args["workers"], device=sweep_args["device"])
    if res.failed:
        err = res.records[res.failed[0].case_id]["error"]
        raise RuntimeError(f"{name}: {len(res.failed)} cases failed, first: {err['type']}: {err['message']}")
    return spec, res


def exp_conditions(base, seeds, sweep_args, log):
    """Experiments 1 and 2 (the (60 %, −10 dB) condition is shared), as one sweep of explicit
    cases × seeds; per-seed rows and the admm / iadmm histories of that shared condition."""
    conditions = [(m, -10.0) for m in MISSING] + [(0.6, s) for s in SNRS_DB if s != -10.0]
    cases = [{"aperture.missing_fraction": m, "noise.snr_db": s} for m, s in conditions]
    t0 = time.perf_counter()
    spec, res = _sweep("conditions", base, seeds, sweep_args, cases=cases, save=("history",))
    rows, histories = [], {"admm": [], "iadmm": []}
    for case in res.cases:
        missing, snr = case.params["aperture.missing_fraction"], case.params["noise.snr_db"]
        rec = res.records[case.case_id]
        for name, m in rec["metrics"].items():
            rows.append({"experiment": "conditions", "missing": missing, "snr_db": snr, "seed": case.seed, "method": name,
                         **{k: _clean(m[k]) for k in METRICS}, "converged": bool(m["converged"])})
        if (missing, snr) == (0.6, -10.0):
            with np.load(res.out / rec["data_file"]) as f:
                for name in histories:
                    histories[name].append(np.asarray(f[f"history_{name}_nmse"], float))
    log(f"  conditions: {len(res.cases)} cases ({res.ran} run, {res.skipped} reused) in {time.perf_counter() - t0:.1f} s")
    return rows, histories


def exp_convergence_extra(base, seeds, dev, lam, log):
    """admm / iadmm histories at another λ (60 % missing, −10 dB), truth = full-aperture image."""
    out = {"admm": [], "iadmm": []}
    for seed in seeds:
        scene = base.replace(**{"seed": seed, "imaging.lam": lam})
        sim = simulate(scene, device=dev)
        full = np.ones(sim.mask.shape, bool)
        for name in out:
            settings = scene.imaging.settings(name)
            ref = reconstruct(sim.clean, full, device=dev, **settings)
            res = reconstruct(sim.noisy, sim.mask, device=dev, truth=ref.image, **settings)
            out[name].append(np.asarray(res.history.nmse, float))
    log(f"  convergence at λ = {lam}: done")
    return out


def exp_lambda(base, seeds, sweep_args, lambdas, log):
    """iadmm entropy and NMSE against the truth map over λ × SNR × seeds, as one sweep."""
    t0 = time.perf_counter()
    scene = base.replace(**{"imaging.methods": ["iadmm"]})
    spec, res = _sweep("lambda", scene, seeds, sweep_args,
                       axes={"noise.snr_db": list(LAMBDA_SNRS_DB), "imaging.lam": list(lambdas)})
    rows = []
    for case in res.cases:
        m = res.records[case.case_id]["metrics"]["iadmm"]
        rows.append({"experiment": "lambda", "snr_db": case.params["noise.snr_db"], "seed": case.seed,
                     "lam": case.params["imaging.lam"], "entropy": _clean(m["entropy"]),
                     "nmse_truth_db": _clean(m["nmse_truth_db"]), "iterations": m["iterations"],
                     "runtime_s": m["runtime_s"]})
    log(f"  λ sweep: {len(res.cases)} cases ({res.ran} run, {res.skipped} reused) in {time.perf_counter() - t0:.1f} s")
    return rows


def exp_runtime(base, n_trials, dev, log):
    """Per-trial run times, methods interleaved (same data for all three on each trial)."""
    names = ("omp", "admm", "iadmm")
    sims = [simulate(base.replace(seed=s), device=dev) for s in range(1, n_trials + 1)]
    for name in names:  # warm-up: plans and kernels
        reconstruct(sims[0].noisy, sims[0].mask, device=dev, **base.imaging.settings(name))
    rows = []
    for i, sim in enumerate(sims):
        for name in names:
            t0 = time.perf_counter()
            res = reconstruct(sim.noisy, sim.mask, device=dev, **base.imaging.settings(name))
            rows.append({"experiment": "runtime", "trial": i + 1, "method": name, "wall_s": time.perf_counter() - t0,
                         "setup_s": res.setup_s, "iterations": res.iterations})
    log(f"  run times over {n_trials} trials: done")
    return rows


def pass_times(n_intervals: int, cpi_s: float):
    """Start times (datetime64[ns]) of ``n_intervals`` CPIs spread from rise to set of the default
    pass, and the pass."""
    sat = orbit.Satellite.from_tle(ISS_TLE)
    site = orbit.Site(*DEFAULT_SITE, min_elevation_deg=DEFAULT_SCENE.site.min_elevation_deg)
    t0 = np.datetime64(DEFAULT_SEARCH_START_UTC.rstrip("Z"), "ns")
    passes = [p for p in orbit.find_passes(sat, site, t0, t0 + np.timedelta64(1, "D")) if p.rise is not None and p.set is not None]
    p = passes[0]
    cpi = np.timedelta64(int(cpi_s * 1e9), "ns")
    span = (p.set - cpi) - p.rise
    # keep every CPI inside the pass: from just after rise to just before set
    # an odd count includes the culmination
    fracs = np.linspace(0.02, 0.98, n_intervals)
    return [p.rise + np.timedelta64(int(f * span / np.timedelta64(1, "ns")), "ns") for f in fracs], p


def exp_pass(base, n_intervals, dev, log):
    cpi_s = base.radar.n_pulses / base.radar.prf_hz
    starts, p = pass_times(n_intervals, cpi_s)
    out = []
    for t in starts:
        iso = np.datetime_as_string(t, unit="ms") + "Z"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = run(base.replace(**{"interval.start_utc": iso, "imaging.methods": ["rd", "iadmm"]}), device=dev)
        sim = res.simulation
        g = sim.geometry
        out.append({"start_utc": iso, "elevation_deg": float(np.mean(g.elevation_deg)),
                    "azimuth_deg": float(np.mean(g.azimuth_deg)),
                    "rotation_angle_deg": float(np.rad2deg(g.rotation_angle_rad)),
                    "cross_range_resolution_m": float(g.cross_range_resolution_m), "warnings": list(sim.warnings),
                    "metrics": {n: {k: _clean(v) for k, v in mr.metrics.items()} for n, mr in res.methods.items()},
                    "_images": {n: mr.result.image for n, mr in res.methods.items()},
                    "_axes": (sim.range_axis_m, sim.cross_range_axis_m)})
        log(f"  pass {iso}: elevation {out[-1]['elevation_deg']:.1f}°, Δθ {out[-1]['rotation_angle_deg']:.3f}°")
    info = {"rise": np.datetime_as_string(p.rise, unit="s") + "Z", "set": np.datetime_as_string(p.set, unit="s") + "Z",
            "max_elevation_deg": p.max_elevation_deg}
    return out, info


# ---------------------------------------------------------------------------------------------
# aggregation
# ---------------------------------------------------------------------------------------------
def aggregate_conditions(rows):
    table = []
    keys = sorted({(r["missing"], r["snr_db"]) for r in rows}, key=lambda k: (k[0], -k[1]))
    for missing, snr in keys:
        for m in METHODS:
            sel = [r for r in rows if r["missing"] == missing and r["snr_db"] == snr and r["method"] == m]
            if not sel:
                continue
            entry = {"missing": missing, "snr_db": snr, "method": m, "n": len(sel)}
            for k in METRICS:
                entry[k], entry[k + "_std"] = _stats([r[k] for r in sel])
            table.append(entry)
    return table


def _pad(histories):
    """Stack histories of unequal length, holding each at its last value after it stopped."""
    n = max((h.size for h in histories), default=0)
    out = np.full((len(histories), n), np.nan)
    for i, h in enumerate(histories):
        if h.size:
            out[i, :h.size] = h
            out[i, h.size:] = h[-1]
    return out


def aggregate_convergence(histories: dict, lam: float):
    out = []
    for name, hs in histories.items():
        its = [h.size for h in hs]
        final = [10 * math.log10(h[-1]) for h in hs if h.size and h[-1] > 0]
        stack = _pad(hs)
        with np.errstate(divide="ignore", invalid="ignore"):
            curve_db = 10 * np.log10(stack)
        out.append({"lam": lam, "method": name, "iterations_mean": float(np.mean(its)), "iterations_std": float(np.std(its, ddof=1)) if len(its) > 1 else 0.0,
                    "iterations": its, "final_rel_error_db_mean": _stats(final)[0], "final_rel_error_db_std": _stats(final)[1],
                    "curve_db_mean": [_clean(v) for v in np.nanmean(curve_db, axis=0)],
                    "curve_db_std": [_clean(v) for v in np.nanstd(curve_db, axis=0)]})
    return out


def aggregate_runtime(rows, counts):
    out = []
    for name in ("omp", "admm", "iadmm"):
        walls = [r["wall_s"] for r in rows if r["method"] == name]
        its = [r["iterations"] for r in rows if r["method"] == name]
        for n in counts:
            if n <= len(walls):
                out.append({"method": name, "runs": n, "mean_s": float(np.mean(walls[:n])),
                            "std_s": float(np.std(walls[:n], ddof=1)) if n > 1 else 0.0,
                            "iterations_mean": float(np.mean(its[:n]))})
    return out


def aggregate_lambda(rows):
    out = []
    for snr in LAMBDA_SNRS_DB:
        for lam in sorted({r["lam"] for r in rows}):
            sel = [r for r in rows if r["snr_db"] == snr and r["lam"] == lam]
            if sel:
                e, es = _stats([r["entropy"] for r in sel])
                t, ts = _stats([r["nmse_truth_db"] for r in sel])
                it, _ = _stats([r["iterations"] for r in sel])
                out.append({"snr_db": snr, "lam": lam, "entropy": e, "entropy_std": es, "nmse_truth_db": t,
                            "nmse_truth_db_std": ts, "iterations": it, "n": len(sel)})
    return out


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_conditions(table, path, title_suffix):
    plt = _plt()
    fig, axes = plt.subplots(2, 4, figsize=(16, 7))
    panels = [("entropy", "entropy (nats), lower = sharper"), ("contrast", "contrast"), ("nmse_db", "NMSE vs full aperture (dB)"),
              ("tbr_db", "TBR (dB)")]
    for row, (xkey, fixed, xs, xlabel) in enumerate((("missing", ("snr_db", -10.0), MISSING, "missing pulses"),
                                                      ("snr_db", ("missing", 0.6), SNRS_DB, "SNR (dB)"))):
        for col, (k, label) in enumerate(panels):
            ax = axes[row, col]
            for m in METHODS:
                sel = sorted([e for e in table if e["method"] == m and e[fixed[0]] == fixed[1] and e[xkey] in xs], key=lambda e: e[xkey])
                if sel:
                    ax.errorbar([e[xkey] for e in sel], [e[k] for e in sel], yerr=[e[k + "_std"] for e in sel], marker="o",
                                capsize=3, label=m)
            ax.set_xlabel(xlabel + (" (SNR −10 dB)" if xkey == "missing" else " (60 % missing)"))
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.suptitle(f"Image quality, mean ± std over seeds{title_suffix}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_lambda(table, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for snr in LAMBDA_SNRS_DB:
        sel = [e for e in table if e["snr_db"] == snr]
        lam = [e["lam"] for e in sel]
        axes[0].errorbar(lam, [e["entropy"] for e in sel], yerr=[e["entropy_std"] for e in sel], marker="o", capsize=3, label=f"{snr:+.0f} dB")
        axes[1].errorbar(lam, [e["nmse_truth_db"] for e in sel], yerr=[e["nmse_truth_db_std"] for e in sel], marker="o", capsize=3,
                         label=f"{snr:+.0f} dB")
    for ax, lab in zip(axes, ("image entropy (nats)", "NMSE vs truth map (dB)")):
        ax.set_xscale("log")
        ax.set_xlabel("λ / max|Aᴴy|")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        ax.legend(title="SNR")
    fig.suptitle("iadmm, 60 % missing: λ selection (mean ± std over seeds)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_convergence(conv, path):
    plt = _plt()
    lams = sorted({c["lam"] for c in conv}, reverse=True)
    fig, axes = plt.subplots(1, len(lams), figsize=(5.5 * len(lams), 4), squeeze=False)
    for ax, lam in zip(axes[0], lams):
        for c in (c for c in conv if c["lam"] == lam):
            mean = np.array([np.nan if v is None else v for v in c["curve_db_mean"]])
            std = np.array([np.nan if v is None else v for v in c["curve_db_std"]])
            k = np.arange(1, mean.size + 1)
            ax.plot(k, mean, label=f"{c['method']} (stops at {c['iterations_mean']:.0f} ± {c['iterations_std']:.0f})")
            ax.fill_between(k, mean - std, mean + std, alpha=0.25)
        ax.set_xscale("log")
        ax.set_xlabel("iteration")
        ax.set_ylabel("relative error ‖Z−X_ref‖²/‖X_ref‖² (dB)")
        ax.set_title(f"λ = {lam} (60 % missing, −10 dB)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_pass(intervals, info, path):
    plt = _plt()
    n = len(intervals)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 6.4), squeeze=False)
    half = min(min(np.abs(iv["_axes"][1]).max() for iv in intervals), 0.5 * float(np.ptp(intervals[0]["_axes"][0])))
    for j, iv in enumerate(intervals):
        r_ax, x_ax = iv["_axes"]
        for i, name in enumerate(("rd", "iadmm")):
            ax = axes[i, j]
            img = np.abs(iv["_images"][name])
            peak = img.max()
            db = 20 * np.log10(np.maximum(img / peak, 1e-3)) if peak > 0 else np.full(img.shape, -60.0)
            ax.imshow(db, origin="lower", aspect="auto", cmap="gray", vmin=-40, vmax=0,
                      extent=(x_ax[0], x_ax[-1], r_ax[0], r_ax[-1]))
            if i == 0:
                ax.set_title(f"{iv['start_utc'][11:19]} UTC\nel {iv['elevation_deg']:.1f}°, Δθ {iv['rotation_angle_deg']:.2f}°",
                             fontsize=9)
            # one cross-range window for every CPI (the narrowest unambiguous one), so the aspect change shows
            ax.set_xlim(-half, half)
            ax.set_ylim(-half, half)
            ax.set_xlabel("cross-range (m)", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"{name}\nrange (m)", fontsize=9)
            ax.tick_params(labelsize=7)
    fig.suptitle(f"Default target along the pass {info['rise'][11:19]}–{info['set'][11:19]} UTC "
                 f"(max elevation {info['max_elevation_deg']:.1f}°), 60 % missing, −10 dB; 40 dB span; "
                 "equal windows (cells are coarse near rise and set)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _result_file(name: str, tag: str) -> Path | None:
    exact = _common.RESULTS / f"{name}-{tag}.json"
    if exact.is_file():
        return exact
    found = sorted((Path(__file__).resolve().parent / "results").glob(f"{name}-*.json"))
    return found[0] if found else None


def pareto_echo(tag: str, path: Path):
    """Error against time of every echo method and precision from the echo benchmark's file."""
    src = _result_file("echo", tag)
    if src is None:
        return None
    return pareto_echo_from(json.loads(src.read_text()), path, src.name)


def pareto_echo_from(data: dict, path: Path, source: str):
    """The echo Pareto plot and fronts from the echo benchmark's {"meta", "rows"}."""
    main_pts, sweep_pts = [], []
    for r in data["rows"]:
        if "entry" in r and r.get("entry") == "echo_from_poses":
            main_pts.append((f"{r['method']} {r['precision']}", r["min_s"], r["rel_error"]))
        elif "case" in r and "eps" in r:
            eps = f" eps {r['eps']:g}" if r.get("eps") else ""
            sweep_pts.append((f"{r['method']} {r['precision']}{eps}", r["min_s"], r["rel_error"]))
        elif r.get("entry") == "phase_sum" and r["method"].startswith("numpy"):
            main_pts.append((r["method"], r["min_s"], r["rel_error"]))
    case = data["meta"].get("case", {})
    panels = [(f"echo_from_poses, M={case.get('freqs')} N={case.get('pulses')} K={case.get('scatterers')}", main_pts)]
    if sweep_pts:
        sweep_case = next(r["case"] for r in data["rows"] if "case" in r and "eps" in r)
        panels.append((f"NUFFT eps sweep with finufft, {sweep_case}", sweep_pts))
    panels = [p for p in panels if p[1]]
    if not panels:
        return None
    fronts = [(title, _common.pareto_front([(t, max(e, 1e-17)) for _, t, e in pts])) for title, pts in panels]
    _common.pareto_plot(panels, path, xlabel="time (s, min of repeats)", ylabel="relative error vs exact reference",
                        title=f"Echo: error against time ({data['meta'].get('device')}, commit {data['meta'].get('git_commit')})")
    return {"source": source, "panels": [{"title": t, "points": [{"label": l, "time_s": a, "rel_error": e} for l, a, e in pts],
                                            "front": f} for (t, pts), (_, f) in zip(panels, fronts)]}


def pareto_imaging(tag: str, path: Path):
    """Error against time of every imaging method (to its stopping rule, and along its iterations)."""
    src = _result_file("imaging", tag)
    if src is None:
        return None
    return pareto_imaging_from(json.loads(src.read_text()), path, src.name)


def pareto_imaging_from(data: dict, path: Path, source: str):
    """The imaging Pareto plot and fronts from the imaging benchmark's {"meta", "rows"}."""
    rows = [r for r in data["rows"] if r.get("section") == "error_time"]
    sizes = sorted({r["size"] for r in rows})
    panels, traces = [], []
    for s in sizes:
        sel = [r for r in rows if r["size"] == s]
        panels.append((f"{s}² grid (synthetic point targets)", [(f"{r['method']} {r['engine']}", r["wall_s"], r["nmse"]) for r in sel]))
        traces.append([(f"{r['method']} {r['engine']}", r.get("trace") or []) for r in sel if r["engine"] == "opencl"])
    _common.pareto_plot(panels, path, xlabel="wall time (s)", ylabel="NMSE vs truth", traces=traces,
                        title=f"Imaging: error against time, iterations as the budget ({data['meta'].get('device')})")
    if not rows:
        return None
    return {"source": source, "panels": [{"title": t, "points": [{"label": l, "time_s": a, "nmse": e} for l, a, e in pts],
                                            "front": _common.pareto_front([(a, e) for _, a, e in pts])} for t, pts in panels]}


# ---------------------------------------------------------------------------------------------
# report
# ---------------------------------------------------------------------------------------------
def _pm(v, s, fmt="{:.2f}"):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return (fmt + " ± " + fmt).format(v, s)


def _ties(values: dict, within: float) -> list:
    """Names whose value is within ``within`` of the smallest (ties shown together)."""
    ok = {k: v for k, v in values.items() if not math.isnan(v)}
    best = min(ok.values())
    return [k for k, v in ok.items() if v <= best + within]


def findings(table, conv, rt, lam_table, intervals) -> list[str]:
    """Plain statements computed from the numbers (nothing asserted without them)."""
    out = []

    def get(missing, snr, m, k):
        e = next((e for e in table if e["missing"] == missing and e["snr_db"] == snr and e["method"] == m), None)
        return (e[k], e[k + "_std"]) if e else (math.nan, math.nan)

    conds = sorted({(e["missing"], e["snr_db"]) for e in table}, key=lambda k: (k[0], -k[1]))
    for missing, snr in conds:
        ents = {m: get(missing, snr, m, "entropy")[0] for m in METHODS}
        nm = {m: get(missing, snr, m, "nmse_db")[0] for m in METHODS}
        best_e = _ties(ents, 0.005)
        best_n = _ties(nm, 0.005)
        ia, ad = get(missing, snr, "iadmm", "iterations"), get(missing, snr, "admm", "iterations")
        out.append(f"- {missing:.0%} missing, {snr:+.0f} dB: lowest entropy {' = '.join(best_e)} ({ents[best_e[0]]:.2f}), "
                   f"lowest NMSE {' = '.join(best_n)} ({nm[best_n[0]]:.2f} dB); admm − iadmm NMSE {nm['admm'] - nm['iadmm']:+.3f} dB, entropy "
                   f"{ents['admm'] - ents['iadmm']:+.3f}; iterations admm {ad[0]:.0f} ± {ad[1]:.0f}, iadmm {ia[0]:.0f} ± {ia[1]:.0f}.")
    fewer = [(e["missing"], e["snr_db"]) for e in table if e["method"] == "admm"
             and e["iterations"] < get(e["missing"], e["snr_db"], "iadmm", "iterations")[0]]
    out.append(f"- Fixed-penalty admm needs fewer iterations than iadmm in {len(fewer)} of {len(conds)} conditions "
               f"at the default λ = {DEFAULT_SCENE.imaging.lam}; NMSE and entropy of the two agree to the differences above, "
               "as expected: both solve the same convex problem, so only the path (iterations, time) can differ.")
    for lam in sorted({c["lam"] for c in conv}, reverse=True):
        a = next(c for c in conv if c["lam"] == lam and c["method"] == "admm")
        b = next(c for c in conv if c["lam"] == lam and c["method"] == "iadmm")
        winner = "iadmm" if b["iterations_mean"] < a["iterations_mean"] else "admm"
        out.append(f"- Convergence at λ = {lam}: admm stops after {a['iterations_mean']:.0f} ± {a['iterations_std']:.0f} "
                   f"iterations, iadmm after {b['iterations_mean']:.0f} ± {b['iterations_std']:.0f} ({winner} faster); final "
                   f"relative error {a['final_rel_error_db_mean']:.2f} vs {b['final_rel_error_db_mean']:.2f} dB.")
    for c in conv:
        curve = np.array([np.nan if v is None else v for v in c["curve_db_mean"]])
        if curve.size > 1 and np.isfinite(curve).any():
            k = int(np.nanargmin(curve))
            if k < curve.size - 1 and curve[k] < curve[-1] - 0.1:
                out.append(f"- {c['method']} at λ = {c['lam']}: the relative error to the full-aperture image is not monotone: lowest "
                           f"({curve[k]:.2f} dB) at iteration {k + 1}, then it rises to {curve[-1]:.2f} dB at convergence (the "
                           "minimiser of the noisy problem fits part of the noise).")
    if rt:
        n = max(e["runs"] for e in rt)
        t = {e["method"]: e for e in rt if e["runs"] == n}
        out.append(f"- Run time (mean of {n} trials): omp {1e3 * t['omp']['mean_s']:.1f} ms, admm {1e3 * t['admm']['mean_s']:.1f} ms, "
                   f"iadmm {1e3 * t['iadmm']['mean_s']:.1f} ms; iadmm/admm = {t['iadmm']['mean_s'] / t['admm']['mean_s']:.2f}, "
                   f"omp/iadmm = {t['omp']['mean_s'] / t['iadmm']['mean_s']:.2f}.")
    for snr in LAMBDA_SNRS_DB:
        sel = [e for e in lam_table if e["snr_db"] == snr and not math.isnan(e["entropy"])]
        if sel:
            best = min(sel, key=lambda e: e["entropy"])
            bt = min((e for e in sel if not math.isnan(e["nmse_truth_db"])), key=lambda e: e["nmse_truth_db"])
            out.append(f"- λ at SNR {snr:+.0f} dB: minimum entropy at λ = {best['lam']} ({best['entropy']:.2f}); "
                       f"lowest NMSE vs truth at λ = {bt['lam']} ({bt['nmse_truth_db']:.2f} dB).")
    mono = []
    for snr in LAMBDA_SNRS_DB:
        ent = [e["entropy"] for e in sorted((e for e in lam_table if e["snr_db"] == snr), key=lambda e: e["lam"])]
        if len(ent) > 1 and all(b < a for a, b in zip(ent, ent[1:])):
            mono.append(f"{snr:+.0f}")
    if mono:
        out.append(f"- Entropy falls monotonically with λ at SNR {', '.join(mono)} dB over the whole sweep "
                   f"({min(e['lam'] for e in lam_table)}–{max(e['lam'] for e in lam_table)}): the minimum-entropy rule picks the "
                   "largest λ offered (sparser is always 'sharper'), so the sweep's upper end decides it; the NMSE against the "
                   "truth map has an interior optimum instead.")
    if intervals:
        el = [iv["elevation_deg"] for iv in intervals]
        dt = [iv["rotation_angle_deg"] for iv in intervals]
        res = [iv["cross_range_resolution_m"] for iv in intervals]
        ent = [iv["metrics"]["iadmm"]["entropy"] for iv in intervals]
        out.append(f"- Along the pass ({len(intervals)} CPIs): elevation {min(el):.1f}–{max(el):.1f}°, rotation angle per CPI "
                   f"{min(dt):.3f}–{max(dt):.3f}°, so the cross-range cell runs from {min(res):.2f} m (culmination) to "
                   f"{max(res):.2f} m (rise / set); iadmm entropy {min(e for e in ent if e is not None):.2f}–"
                   f"{max(e for e in ent if e is not None):.2f}, not comparable across CPIs because the grid spacing changes "
                   "(near rise and set the whole target falls in a few cross-range cells).")
    return out


def _workers(n) -> str:
    return "in process" if n == 0 else f"{n} Dask worker{'s' * (n != 1)}"


def markdown(meta, table, conv, rt, lam_table, intervals, pass_info, pareto, plots, wall_s, args) -> str:
    md = ["# Paper experiments on the default scene\n",
          *_common.provenance_lines(meta, f"wall time of this run {wall_s:.0f} s"),
          f"- scene: {meta['case']['scene']}; seeds {meta['case']['seeds']}; mean ± std (sample std) over seeds. "
          "NMSE: gain-corrected magnitudes against the same method on the full-aperture noise-free echo; "
          "NMSE (truth): the same against the scatterer truth map. Timings on a shared 2-core machine are noisy. "
          f"The condition and λ experiments ran as `clisar.sweep` sweeps ({_workers(args.workers)}).\n",
          "## Findings\n", *findings(table, conv, rt, lam_table, intervals), "",
          "## Image quality against missing pulses (SNR −10 dB) and SNR (60 % missing)\n",
          f"![conditions]({plots['conditions']})\n",
          "| missing | SNR dB | method | entropy | contrast | NMSE dB | NMSE (truth) dB | TBR dB | iterations | run time ms |",
          "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for e in table:
        md.append(f"| {e['missing']:.0%} | {e['snr_db']:+.0f} | {e['method']} | {_pm(e['entropy'], e['entropy_std'])} | "
                  f"{_pm(e['contrast'], e['contrast_std'])} | {_pm(e['nmse_db'], e['nmse_db_std'])} | "
                  f"{_pm(e['nmse_truth_db'], e['nmse_truth_db_std'])} | {_pm(e['tbr_db'], e['tbr_db_std'], '{:.1f}')} | "
                  f"{_pm(e['iterations'], e['iterations_std'], '{:.0f}')} | {_pm(1e3 * e['runtime_s'], 1e3 * e['runtime_s_std'], '{:.0f}')} |")
    md += ["", "## Convergence: relative error against iteration (60 % missing, −10 dB)\n",
           "history.nmse = ‖Z_k − X_ref‖²/‖X_ref‖², X_ref the same method on the full-aperture noise-free echo "
           "(no gain correction, so the floor stays near or above 0 dB at −10 dB SNR: noise and the missing pulses "
           "bias the estimate). Each method stops at its own rule (tol 1e-4).\n",
           f"![convergence]({plots['convergence']})\n",
           "| λ | method | iterations (mean ± std) | per seed | final relative error dB |", "|---:|---|---:|---|---:|"]
    for c in conv:
        md.append(f"| {c['lam']} | {c['method']} | {c['iterations_mean']:.0f} ± {c['iterations_std']:.0f} | "
                  f"{', '.join(str(i) for i in c['iterations'])} | {_pm(c['final_rel_error_db_mean'], c['final_rel_error_db_std'])} |")
    md += ["", "## Average run time over 1, 5 and 20 trials (60 % missing, −10 dB)\n",
           "Trial i uses seed i; on each trial omp, admm and iadmm run back to back on the same data after one "
           "warm-up of each (plans, kernels). Wall time of `reconstruct` (setup included, no truth history).\n",
           "| method | trials | mean ms | std ms | iterations (mean) |", "|---|---:|---:|---:|---:|"]
    for e in rt:
        md.append(f"| {e['method']} | {e['runs']} | {1e3 * e['mean_s']:.1f} | {1e3 * e['std_s']:.1f} | {e['iterations_mean']:.0f} |")
    md += ["", "## Image entropy against λ at four noise levels (iadmm, 60 % missing)\n", f"![lambda]({plots['lambda']})\n",
           "| SNR dB | λ | entropy | NMSE (truth) dB | iterations |", "|---:|---:|---:|---:|---:|"]
    for e in lam_table:
        md.append(f"| {e['snr_db']:+.0f} | {e['lam']} | {_pm(e['entropy'], e['entropy_std'])} | "
                  f"{_pm(e['nmse_truth_db'], e['nmse_truth_db_std'])} | {e['iterations']:.0f} |")
    md += ["", f"## Along the pass ({pass_info['rise']} – {pass_info['set']}, max elevation {pass_info['max_elevation_deg']:.1f}°)\n",
           f"![pass]({plots['pass']})\n",
           "| CPI start (UTC) | elevation ° | azimuth ° | rotation Δθ ° | cross-range res. m | rd entropy | iadmm entropy | iadmm TBR dB | warnings |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for iv in intervals:
        m = iv["metrics"]
        md.append(f"| {iv['start_utc']} | {iv['elevation_deg']:.1f} | {iv['azimuth_deg']:.1f} | {iv['rotation_angle_deg']:.3f} | "
                  f"{iv['cross_range_resolution_m']:.3f} | {m['rd']['entropy']:.2f} | {m['iadmm']['entropy']:.2f} | "
                  f"{m['iadmm']['tbr_db']:.1f} | {len(iv['warnings'])} |")
    for key, title in (("echo", "Echo engine"), ("imaging", "Imaging")):
        p = pareto.get(key)
        md += ["", f"## {title}: error against time (read from {p['source'] if p else 'no result file'})\n"]
        if p:
            md.append(f"![pareto {key}]({plots['pareto_' + key]})\n")
            for panel in p["panels"]:
                pts = panel["points"]
                front = ", ".join(pts[i]["label"] for i in panel["front"])
                md.append(f"- {panel['title']}: Pareto front (fastest for its error): {front}")
    return "\n".join(md) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--seeds", type=int, default=None, help="seeds per condition (default 10; --quick: 2)")
    ap.add_argument("--quick", action="store_true", help="64 × 64 scene, two seeds, short sweeps (a smoke run)")
    ap.add_argument("--intervals", type=int, default=7, help="CPIs along the pass (>= 4; odd includes the culmination)")
    ap.add_argument("--results-dir", default=None, help="where to write (default bench/results)")
    ap.add_argument("--workers", type=int, default=1, help="Dask workers of the experiments' sweeps (default 1, "
                    "so each method's run time in the tables is measured with no other case beside it; 0: in "
                    "this process)")
    ap.add_argument("--sweep-dir", default=None, help="keep the sweeps' result folders here; a re-run resumes "
                    "(default: a temporary folder)")
    args = ap.parse_args(argv)
    if args.results_dir:
        _common.RESULTS = Path(args.results_dir).resolve()
    if args.intervals < 4:
        ap.error(f"--intervals: expected at least 4 CPIs along the pass, got {args.intervals}")
    n_seeds = args.seeds or (2 if args.quick else 10)
    if n_seeds < 1:
        ap.error(f"--seeds: expected a positive number of seeds, got {n_seeds}")
    seeds = list(range(1, n_seeds + 1))
    base = QUICK_SCENE if args.quick else DEFAULT_SCENE
    lambdas = (0.02, 0.1, 0.3, 0.7) if args.quick else LAMBDAS
    counts = (1, 2, 3) if args.quick else RUNTIME_COUNTS
    intervals_n = 5 if args.quick else args.intervals
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    r = base.radar
    meta["case"] = {"scene": f"default ISS pass, {r.n_freqs} freqs × {r.n_pulses} pulses, {r.bandwidth_hz / 1e9:g} GHz, "
                             f"PRF {r.prf_hz:g} Hz, {base.target.scatterers} scatterers, {base.noise.model} noise, "
                             f"λ = {base.imaging.lam}" + (" (quick: reduced size)" if args.quick else ""),
                    "seeds": seeds, "lambdas": list(lambdas), "runtime_counts": list(counts), "quick": args.quick}
    tag = _common.machine_tag(dev)
    stem = "paper-quick" if args.quick else "paper"
    log = lambda s: print(s, flush=True)  # noqa: E731
    log(f"device: {dev.info.describe()}; seeds {seeds}")
    t0 = time.perf_counter()
    tmp = tempfile.TemporaryDirectory() if args.sweep_dir is None else None
    sweep_args = {"dir": args.sweep_dir or tmp.name, "workers": args.workers, "device": args.device}
    rows, hist = exp_conditions(base, seeds, sweep_args, log)
    table = aggregate_conditions(rows)
    conv = aggregate_convergence(hist, base.imaging.lam)
    for lam in CONVERGENCE_LAMS:
        if lam != base.imaging.lam:
            conv += aggregate_convergence(exp_convergence_extra(base, seeds, dev, lam, log), lam)
    lam_rows = exp_lambda(base, seeds, sweep_args, lambdas, log)
    if tmp is not None:
        tmp.cleanup()
    lam_table = aggregate_lambda(lam_rows)
    rt_rows = exp_runtime(base, max(counts), dev, log)
    rt = aggregate_runtime(rt_rows, counts)
    intervals, pass_info = exp_pass(base, intervals_n, dev, log)
    wall = time.perf_counter() - t0

    _common.RESULTS.mkdir(parents=True, exist_ok=True)
    plots = {k: f"{stem}-{k}-{tag}.png" for k in ("conditions", "convergence", "lambda", "pass", "pareto_echo", "pareto_imaging")}
    plot_conditions(table, _common.RESULTS / plots["conditions"], " (quick)" if args.quick else "")
    plot_convergence(conv, _common.RESULTS / plots["convergence"])
    plot_lambda(lam_table, _common.RESULTS / plots["lambda"])
    plot_pass(intervals, pass_info, _common.RESULTS / plots["pass"])
    pareto = {"echo": pareto_echo(tag, _common.RESULTS / plots["pareto_echo"]),
              "imaging": pareto_imaging(tag, _common.RESULTS / plots["pareto_imaging"])}
    md = markdown(meta, table, conv, rt, lam_table, intervals, pass_info, pareto, plots, wall, args)
    meta["wall_s"] = wall
    public_intervals = [{k: v for k, v in iv.items() if not k.startswith("_")} for iv in intervals]
    out_rows = ([{"kind": "per_seed", **r} for r in rows] + [{"kind": "conditions", **e} for e in table]
                + [{"kind": "convergence", **c} for c in conv] + [{"kind": "lambda_per_seed", **r} for r in lam_rows]
                + [{"kind": "lambda", **e} for e in lam_table] + [{"kind": "runtime_trial", **r} for r in rt_rows]
                + [{"kind": "runtime", **e} for e in rt] + [{"kind": "pass", **iv} for iv in public_intervals]
                + [{"kind": "pass_info", **pass_info}] + [{"kind": "pareto", "suite": k, **v} for k, v in pareto.items() if v])
    js, mdp = _common.write(stem, dev, _common.jsonable(meta), _common.jsonable(out_rows), md)
    print(md)
    print(f"wrote {js} and {mdp} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
