"""The source paper's experiments on the paper scene (the default pass and conditions, the
built-in satellite's wings edge-on: see :data:`PAPER_SCENE`), each averaged over several seeds,
the measurements that test its claims, and the headline condition on the current default scene.

    python bench/paper.py [--quick] [--seeds S] [--device SEL] [--results-dir DIR]

Every run goes through :func:`clisar.pipeline.run` (or :func:`clisar.pipeline.simulate` and
:func:`clisar.imaging.reconstruct` with the scene's own settings), so the numbers are those a
user gets from ``clisar run``; the condition and λ experiments are :func:`clisar.sweep` sweeps
(Dask workers; ``--workers``, ``--sweep-dir`` to keep and resume them). The seed changes the
pulse-dropout mask, the noise and the surface sampling; the spread is the standard deviation
over seeds. Conditions: 60 / 70 / 80 % of the pulses missing at SNR −10 dB and 60 % at +10 and
−30 dB, Middleton Class A noise (A = 0.1, Γ = 0.01).

Experiments:

1. ``conditions``: entropy, contrast, NMSE (gain-corrected magnitudes against the same method on
   the full-aperture noise-free echo, and against the scatterer truth map), TBR, iterations and
   run time of rd, omp, admm, iadmm and the robust iadmm_lad / iadmm_huber, with the default
   λ rule, in each condition.
2. ``lambda``: NMSE against the truth map and entropy of iadmm (ℓ2) and iadmm_lad over a λ grid
   (relative to λ_max) in each condition: where the noise rule (``lam="auto"``) lands against the
   best λ of the grid, and what the minimum-entropy rule would pick.
3. ``penalty``: iterations of fixed-δ admm (δ = 1), the adaptive iadmm and classic residual
   balancing to Boyd's rule (tol 1e-4) at λ/λ_max = 0.3, 0.1, 0.05 in each condition, with the
   NMSE difference; identical iteration counts when y and λ are scaled by 1e±3 and when the
   problem is stated with the unnormalised DFT; relative error against iteration at 60 % / −10 dB.
4. ``paper_mode``: the paper's problem as written (unnormalised DFT matrices, absolute
   λ = 3000, δ = 1): fixed δ = 1 against the improved ADMM, and the same problem in the unitary
   convention (60 % missing, −10 dB).
5. ``runtime``: average run time of omp, admm, iadmm and the robust variants over the first 1, 5
   and 20 trials (different seeds), the methods interleaved on each trial after one warm-up.
6. ``robust_cost``: robust iadmm's run time over ℓ2 iadmm's on the same device at 128² (the
   paper scene) and 1024² (on-grid point targets, 60 % missing, Class A at −10 dB).
7. ``pass``: the target imaged at several CPIs from rise to set (aspect and rotation change).
8. ``default_scene``: the headline condition on the default scene (the demo's pose, wings in the
   image plane), every method.

Also Pareto plots of error against run time, read from the echo and imaging benchmarks'
result files (``bench/results/echo-*.json``, ``imaging-*.json``) rather than re-run.

Timings are wall-clock seconds on a shared machine: noisy. ``--quick`` runs a 64 × 64 scene
with two seeds and short grids (a smoke run).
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
from clisar import metrics, orbit  # noqa: E402
from clisar.data import DEFAULT_SEARCH_START_UTC, DEFAULT_SITE, ISS_TLE  # noqa: E402
from clisar.imaging import reconstruct  # noqa: E402
from clisar.pipeline import run, simulate  # noqa: E402
from clisar.scene import DEFAULT_SCENE  # noqa: E402
from clisar.sweeps import SweepSpec, sweep  # noqa: E402

METHODS = ("rd", "omp", "admm", "iadmm", "iadmm_lad", "iadmm_huber", "sbl")
METRICS = ("entropy", "contrast", "nmse_db", "nmse_truth_db", "tbr_db", "runtime_s", "iterations", "lam", "lam_rel")
#: (missing fraction, SNR dB); the first is the paper's headline condition
CONDITIONS = ((0.6, -10.0), (0.7, -10.0), (0.8, -10.0), (0.6, 10.0), (0.6, -30.0))
LAMBDA_GRID = tuple(float(v) for v in np.geomspace(0.02, 0.9, 10))
LAMBDA_METHODS = ("iadmm", "iadmm_lad")
PENALTY_LAMS = (0.3, 0.1, 0.05)
PENALTY_RULES = {"admm": dict(method="admm", rho=1.0), "iadmm": dict(method="iadmm"),
                 "residual_balancing": dict(method="iadmm", penalty="residual_balancing")}
PAPER_LAM = 3000.0
RUNTIME_METHODS = ("omp", "admm", "iadmm", "iadmm_lad", "iadmm_huber", "sbl")
RUNTIME_COUNTS = (1, 5, 20)
PASS_METHODS = ("rd", "iadmm", "iadmm_lad")

#: The scene of the paper experiments: the default pass and conditions with a 500 MHz band at
#: 40 Hz (0.30 m cells, Δθ = 0.05 rad) and the built-in satellite flying its wings along the orbit
#: normal ([0, 0, 0]), edge-on to this pass: the image is the bus and the dish, a compact scene
#: like the paper's. (The default scene turns the wings into the image plane, for the demo.)
PAPER_SCENE = DEFAULT_SCENE.replace(**{"radar.bandwidth_hz": 0.5e9, "radar.prf_hz": 40.0,
                                       "target.orientation_deg": [0.0, 0.0, 0.0]})
#: the paper scene at a quarter of the samples (same pass; resolution cells twice as large)
QUICK_SCENE = PAPER_SCENE.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.25e9,
                                     "radar.prf_hz": 20.0})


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


def _cond(base, missing, snr, seed=None):
    changes = {"aperture.missing_fraction": missing, "noise.snr_db": snr}
    if seed is not None:
        changes["seed"] = seed
    return base.replace(**changes)


def _nmse_truth(image, truth) -> float:
    return metrics.nmse(image, truth, db=True, magnitude=True, gain_correct=True)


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


def exp_conditions(base, conditions, seeds, sweep_args, log):
    """Experiment 1 as one sweep of explicit cases × seeds: one row per (condition, seed, method)."""
    cases = [{"aperture.missing_fraction": m, "noise.snr_db": s} for m, s in conditions]
    t0 = time.perf_counter()
    _, res = _sweep("conditions", base.replace(**{"imaging.methods": list(METHODS)}), seeds, sweep_args, cases=cases)
    rows = []
    for case in res.cases:
        rec = res.records[case.case_id]
        for name, m in rec["metrics"].items():
            rows.append({"experiment": "conditions", "missing": case.params["aperture.missing_fraction"],
                         "snr_db": case.params["noise.snr_db"], "seed": case.seed, "method": name,
                         **{k: _clean(m[k]) for k in METRICS}, "converged": bool(m["converged"])})
    log(f"  conditions: {len(res.cases)} cases ({res.ran} run, {res.skipped} reused) in {time.perf_counter() - t0:.1f} s")
    return rows


def exp_default_scene(seeds, sweep_args, log, *, quick=False):
    """The headline condition on the current default scene (the demo: the wings in the image
    plane), every method: how the findings carry over to a larger, less sparse target."""
    base = DEFAULT_SCENE.replace(**{"imaging.methods": list(METHODS)})
    if quick:
        base = base.replace(**{"radar.n_freqs": 64, "radar.n_pulses": 64, "radar.bandwidth_hz": 0.2e9, "radar.prf_hz": 25.0})
    t0 = time.perf_counter()
    _, res = _sweep("default-scene", base, seeds, sweep_args)
    rows = []
    for case in res.cases:
        for name, m in res.records[case.case_id]["metrics"].items():
            rows.append({"experiment": "default_scene", "missing": base.aperture.missing_fraction,
                         "snr_db": base.noise.snr_db, "seed": case.seed, "method": name,
                         **{k: _clean(m[k]) for k in METRICS}, "converged": bool(m["converged"])})
    log(f"  default scene: {len(res.cases)} cases in {time.perf_counter() - t0:.1f} s")
    return rows


def exp_lambda(base, conditions, seeds, sweep_args, grid, log):
    """Experiment 2: iadmm (ℓ2) and iadmm_lad over λ/λ_max × condition × seed, as one sweep (on
    two workers unless the run asked for none: no timing is read from it)."""
    t0 = time.perf_counter()
    cases = [{"aperture.missing_fraction": m, "noise.snr_db": s} for m, s in conditions]
    scene = base.replace(**{"imaging.methods": list(LAMBDA_METHODS)})
    args = dict(sweep_args, workers=(2 if sweep_args["workers"] else 0))
    _, res = _sweep("lambda", scene, seeds, args, cases=cases, axes={"imaging.lam": list(grid)})
    rows = []
    for case in res.cases:
        for name, m in res.records[case.case_id]["metrics"].items():
            rows.append({"experiment": "lambda", "missing": case.params["aperture.missing_fraction"],
                         "snr_db": case.params["noise.snr_db"], "seed": case.seed, "method": name,
                         "lam_rel": case.params["imaging.lam"], "entropy": _clean(m["entropy"]),
                         "nmse_truth_db": _clean(m["nmse_truth_db"]), "iterations": m["iterations"]})
    log(f"  λ grid: {len(res.cases)} cases ({res.ran} run, {res.skipped} reused) in {time.perf_counter() - t0:.1f} s")
    return rows


def _stack_masks(masks) -> np.ndarray:
    """Per-problem masks stacked for :meth:`clisar.ImagingPlan.solve`: (B, M, N), or pulse masks as
    (B, 1, N) (never (B, N), which reads as one shared (M, N) mask when B = M)."""
    m = np.stack([np.asarray(k) for k in masks])
    return m[:, None, :] if m.ndim == 2 else m


def _solve(data, masks, *, truth=None, lams=None, dev=None, **options):
    """Solve the problems ``data`` (a list of (M, N) arrays, one dtype) with one batched
    :class:`clisar.ImagingPlan` of ``options`` (the keywords of :func:`reconstruct`, its default
    precision: from the data's dtype) and per-problem ``lams`` (None: the options' ``lam``): the
    results of one ``reconstruct`` call per problem (the same iterations, images, objective, λ
    and history)."""
    if not data:
        return []
    y = np.stack(data)
    plan = clisar.ImagingPlan(y.shape[1:], device=dev, precision=None, **options)
    return list(plan.solve(y, _stack_masks(masks), truth=None if truth is None else np.stack(truth), lam=lams))


def exp_penalty(base, conditions, seeds, dev, lams, log, *, invariance_seeds=3, max_iter=5000):
    """Experiment 3: iterations of each penalty rule to Boyd's rule at each λ, NMSE against the
    truth map; scale and convention invariance of iadmm; histories at 60 % / −10 dB.

    Every (condition, seed, λ) problem of a rule is solved in one batch (per-problem λ), the
    tracked ones (the first condition at the first and last λ, with their full-aperture
    noise-free reference as the truth, itself one batch) in a batch of their own; the results
    are those of one ``reconstruct`` call per problem."""
    rows, inv, histories = [], [], {}
    t0 = time.perf_counter()
    sims = {}
    for missing, snr in conditions:
        for seed in seeds:
            sim = simulate(_cond(base, missing, snr, seed), device=dev)
            sims[(missing, snr), seed] = (sim, sim.noisy.astype(np.complex64))
    log(f"  penalty rules: {len(sims)} simulations ({time.perf_counter() - t0:.0f} s)")
    problems = [(c, seed, lam) for c in conditions for seed in seeds for lam in lams]
    tracked = [p for p in problems if p[0] == conditions[0] and p[2] in (lams[0], lams[-1])]
    untracked = [p for p in problems if p not in tracked]
    res = {}  # (condition, seed, λ, rule) -> result
    for rule, kw in PENALTY_RULES.items():
        opts = dict(dev=dev, max_iter=max_iter, **kw)
        # relative error against the same method's full-aperture noise-free image
        refs = _solve([sims[c, s][0].clean for c, s, _ in tracked],
                      [np.ones(sims[c, s][0].mask.shape, bool) for c, s, _ in tracked],
                      lams=[lam for _, _, lam in tracked], **opts)
        for group, truth in ((tracked, [r.image for r in refs]), (untracked, None)):
            out = _solve([sims[c, s][1] for c, s, _ in group], [sims[c, s][0].mask for c, s, _ in group],
                         truth=truth, lams=[lam for _, _, lam in group], **opts)
            res.update({(c, s, lam, rule): r for (c, s, lam), r in zip(group, out)})
        log(f"  penalty rule {rule}: {2 * len(tracked) + len(untracked)} problems ({time.perf_counter() - t0:.0f} s)")
    # invariance of iadmm: y and λ scaled by 1e±3, the problem stated with the unnormalised DFT
    checks = [(c, s, lam) for c, s, lam in problems if s in seeds[:invariance_seeds]]
    changes = {}
    for dft, scaled in (("unitary", (("y, λ × 1e3", 1e3), ("y, λ × 1e-3", 1e-3))), ("unnormalised", None)):
        group = []
        for c, s, lam in checks:
            y, ref = sims[c, s][1], res[c, s, lam, "iadmm"]
            if scaled is None:
                group.append(((c, s, lam, "unnormalised DFT"), y, ref.lam * math.sqrt(y.size)))
            else:
                group += [((c, s, lam, label), y * np.float32(f), ref.lam * f) for label, f in scaled]
        out = _solve([g[1] for g in group], [sims[g[0][:2]][0].mask for g in group], lams=[g[2] for g in group],
                     dev=dev, method="iadmm", lam_scale="absolute", dft=dft, max_iter=max_iter)
        changes.update({g[0]: r for g, r in zip(group, out)})
    for missing, snr in conditions:
        c = (missing, snr)
        for seed in seeds:
            sim = sims[c, seed][0]
            for lam in lams:
                for rule in PENALTY_RULES:
                    r = res[c, seed, lam, rule]
                    rows.append({"experiment": "penalty", "missing": missing, "snr_db": snr, "seed": seed, "lam_rel": lam,
                                 "rule": rule, "iterations": r.iterations, "converged": r.converged,
                                 "objective": r.objective, "nmse_truth_db": _nmse_truth(r.image, sim.truth)})
                    if (c, seed, lam) in tracked:
                        histories.setdefault((lam, rule), []).append(np.asarray(r.history.nmse, float))
                if seed in seeds[:invariance_seeds]:
                    ref = res[c, seed, lam, "iadmm"]
                    for label in ("y, λ × 1e3", "y, λ × 1e-3", "unnormalised DFT"):
                        r = changes[c, seed, lam, label]
                        inv.append({"experiment": "invariance", "missing": missing, "snr_db": snr, "seed": seed,
                                    "lam_rel": lam, "change": label, "iterations": r.iterations,
                                    "reference_iterations": ref.iterations, "identical": r.iterations == ref.iterations})
    log(f"  penalty rules: {len(conditions)} conditions done ({time.perf_counter() - t0:.0f} s)")
    return rows, inv, histories


def exp_paper_mode(base, seeds, dev, log, *, max_iter):
    """Experiment 4: the paper's δ = 1, λ = 3000 (absolute, unnormalised DFT) as written, against
    the improved ADMM, and the same problem in the unitary convention (λ = 3000/(R·C)). Each
    (convention, rule) solves every seed in one batch (the results of one ``reconstruct`` call
    per seed)."""
    t0 = time.perf_counter()
    rows, curves = [], {}
    sims = [simulate(_cond(base, *CONDITIONS[0], seed), device=dev) for seed in seeds]
    ys = [sim.noisy.astype(np.complex64) for sim in sims]
    masks = [sim.mask for sim in sims]
    rules = (("admm δ = 1", dict(method="admm", rho=1.0)),
             ("residual balancing from δ = 1", dict(method="iadmm", penalty="residual_balancing", rho=1.0)),
             ("iadmm (adaptive)", dict(method="iadmm")))
    out = {}
    for dft in ("unnormalised", "unitary"):
        g2 = float(ys[0].size)
        lam = PAPER_LAM if dft == "unnormalised" else PAPER_LAM / g2 * math.sqrt(g2)
        # the minimiser, to measure each run's objective gap against (a tight adaptive solve)
        out[dft, None] = _solve(ys, masks, lam=lam, dev=dev, method="iadmm", lam_scale="absolute", dft=dft, tol=1e-7,
                                max_iter=max_iter)
        for rule, kw in rules:
            out[dft, rule] = _solve(ys, masks, lam=lam, dev=dev, lam_scale="absolute", dft=dft, max_iter=max_iter, **kw)
    for i, (seed, sim, y) in enumerate(zip(seeds, sims, ys)):
        g2 = float(y.size)
        for dft, lam in (("unnormalised", PAPER_LAM), ("unitary", PAPER_LAM / g2 * math.sqrt(g2))):
            best = out[dft, None][i]
            for rule, _ in rules:
                r = out[dft, rule][i]
                gap = (np.asarray(r.history.objective) - best.objective) / abs(best.objective)
                curves.setdefault((dft, rule), []).append(gap)
                rows.append({"experiment": "paper_mode", "dft": dft, "lam": lam, "lam_rel": r.lam_rel, "seed": seed,
                             "rule": rule, "iterations": r.iterations, "converged": r.converged, "max_iter": max_iter,
                             "objective_gap": float((r.objective - best.objective) / abs(best.objective)),
                             "nmse_truth_db": _nmse_truth(r.image, sim.truth)})
    log(f"  paper mode: done ({time.perf_counter() - t0:.0f} s)")
    return rows, curves


def exp_runtime(base, n_trials, dev, log):
    """Per-trial run times, methods interleaved (same data for every method on each trial).

    Single ``reconstruct`` calls on purpose, not a batched :class:`clisar.ImagingPlan` solve: what
    this measures is the run time of one call, as a user's ``clisar run`` makes it."""
    t_all = time.perf_counter()
    sims = [simulate(base.replace(seed=s), device=dev) for s in range(1, n_trials + 1)]
    for name in RUNTIME_METHODS:  # warm-up: plans and kernels
        reconstruct(sims[0].noisy, sims[0].mask, device=dev, **base.imaging.settings(name))
    rows = []
    for i, sim in enumerate(sims):
        for name in RUNTIME_METHODS:
            t0 = time.perf_counter()
            res = reconstruct(sim.noisy, sim.mask, device=dev, **base.imaging.settings(name))
            rows.append({"experiment": "runtime", "trial": i + 1, "method": name, "wall_s": time.perf_counter() - t0,
                         "setup_s": res.setup_s, "iterations": res.iterations + res.pilot_iterations})
    log(f"  run times over {n_trials} trials: done ({time.perf_counter() - t_all:.0f} s)")
    return rows


def synthetic_class_a(size, *, k, seed, missing=0.6, snr_db=-10.0, dev=None):
    """(data, pulse mask, truth) on a size² grid: k on-grid point targets, Class A noise."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((size, size), np.complex128)
    cells = rng.choice(size * size, k, replace=False)
    truth.ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
    clean = np.fft.fft2(np.fft.ifftshift(truth), norm="ortho").astype(np.complex64)
    mask = clisar.pulse_dropout_mask((size, size), missing, seed=seed)
    noisy = clisar.add_noise(np.where(mask, clean, 0), snr_db, mask=mask, model="class_a", A=0.1, gamma=0.01, seed=seed,
                             device=dev).echo
    return noisy.astype(np.complex64), mask, truth


def exp_robust_cost(sizes, dev, log, *, repeats=2):
    """Experiment 6 at the larger sizes: ℓ2 and robust iadmm to their stopping rules (warm).

    Single ``reconstruct`` calls on purpose (one problem per size, timed): the measure is one
    call's wall time and time per iteration, which a batched solve would not give."""
    t_all = time.perf_counter()
    rows = []
    for size in sizes:
        data, mask, truth = synthetic_class_a(size, k=max(8, size * size // 2500), seed=1, dev=dev)
        for label, kw in (("iadmm", dict()), ("iadmm_lad", dict(loss="lad")), ("iadmm_huber", dict(loss="huber"))):
            reconstruct(data, mask, method="iadmm", device=dev, max_iter=2, **kw)  # warm-up: plans, kernels
            best = None
            for _ in range(repeats):
                t0 = time.perf_counter()
                r = reconstruct(data, mask, method="iadmm", device=dev, **kw)
                wall = time.perf_counter() - t0
                best = (wall, r) if best is None or wall < best[0] else best
            wall, r = best
            its = r.iterations + r.pilot_iterations
            rows.append({"experiment": "robust_cost", "size": size, "method": label, "wall_s": wall,
                         "iterations": r.iterations, "pilot_iterations": r.pilot_iterations,
                         "ms_per_iteration": 1e3 * wall / max(its, 1), "converged": r.converged,
                         "nmse_truth_db": _nmse_truth(r.image, truth)})
        log(f"  robust cost at {size}²: done ({time.perf_counter() - t_all:.0f} s)")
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
            res = run(base.replace(**{"interval.start_utc": iso, "imaging.methods": list(PASS_METHODS)}), device=dev)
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
def aggregate_conditions(rows, conditions):
    table = []
    for missing, snr in conditions:
        for m in METHODS:
            sel = [r for r in rows if r["missing"] == missing and r["snr_db"] == snr and r["method"] == m]
            if not sel:
                continue
            entry = {"missing": missing, "snr_db": snr, "method": m, "n": len(sel)}
            for k in METRICS:
                entry[k], entry[k + "_std"] = _stats([r[k] for r in sel])
            table.append(entry)
    return table


def aggregate_lambda(rows, cond_table, conditions):
    """Per (condition, method): the NMSE curve over the grid, the best grid λ, the auto rule's
    NMSE (from the conditions experiment) and the minimum-entropy λ."""
    out = []
    for missing, snr in conditions:
        for m in LAMBDA_METHODS:
            sel = [r for r in rows if r["missing"] == missing and r["snr_db"] == snr and r["method"] == m]
            if not sel:
                continue
            grid = sorted({r["lam_rel"] for r in sel})
            nm = [_stats([r["nmse_truth_db"] for r in sel if r["lam_rel"] == g]) for g in grid]
            ent = [_stats([r["entropy"] for r in sel if r["lam_rel"] == g])[0] for g in grid]
            ib = int(np.nanargmin([v[0] for v in nm]))
            ie = int(np.nanargmin(ent)) if np.isfinite(ent).any() else 0
            auto = next((e for e in cond_table if e["missing"] == missing and e["snr_db"] == snr and e["method"] == m), None)
            out.append({"missing": missing, "snr_db": snr, "method": m, "grid": grid,
                        "nmse_truth_db": [v[0] for v in nm], "nmse_truth_db_std": [v[1] for v in nm], "entropy": ent,
                        "best_lam_rel": grid[ib], "best_nmse_truth_db": nm[ib][0],
                        "min_entropy_lam_rel": grid[ie], "min_entropy_nmse_truth_db": nm[ie][0],
                        "auto_lam_rel": auto["lam_rel"] if auto else math.nan,
                        "auto_nmse_truth_db": auto["nmse_truth_db"] if auto else math.nan})
    return out


def aggregate_penalty(rows, inv, conditions, lams):
    """Per (condition, λ): mean iterations of each rule and the iadmm / admm ratio; overall the
    geometric mean and worst ratio over every (condition, λ, seed) and the NMSE agreement."""
    table, ratios, worst_nmse = [], [], 0.0
    for missing, snr in conditions:
        for lam in lams:
            sel = [r for r in rows if r["missing"] == missing and r["snr_db"] == snr and r["lam_rel"] == lam]
            if not sel:
                continue
            by = {rule: sorted((r for r in sel if r["rule"] == rule), key=lambda r: r["seed"]) for rule in PENALTY_RULES}
            ratio = [b["iterations"] / a["iterations"] for a, b in zip(by["admm"], by["iadmm"])]
            ratios += ratio
            dn = [abs(a["nmse_truth_db"] - b["nmse_truth_db"]) for a, b in zip(by["admm"], by["iadmm"])]
            worst_nmse = max([worst_nmse] + dn)
            entry = {"missing": missing, "snr_db": snr, "lam_rel": lam, "n": len(ratio),
                     "ratio_mean": float(np.mean(ratio)), "ratio_max": float(np.max(ratio)),
                     "nmse_diff_max_db": float(np.max(dn)),
                     "nmse_truth_db": _stats([r["nmse_truth_db"] for r in by["iadmm"]])[0]}
            for rule, rs in by.items():
                entry[f"{rule}_iterations"], entry[f"{rule}_iterations_std"] = _stats([r["iterations"] for r in rs])
                entry[f"{rule}_converged"] = sum(r["converged"] for r in rs)
            table.append(entry)
    r = np.asarray(ratios, float)
    summary = {"cases": int(r.size), "geo_mean_ratio": float(np.exp(np.log(r).mean())) if r.size else math.nan,
               "worst_ratio": float(r.max()) if r.size else math.nan, "worst_nmse_diff_db": worst_nmse,
               "invariance_checks": len(inv), "invariance_identical": sum(1 for x in inv if x["identical"])}
    return table, summary


def _pad(histories):
    """Stack histories of unequal length, holding each at its last value after it stopped."""
    n = max((h.size for h in histories), default=0)
    out = np.full((len(histories), n), np.nan)
    for i, h in enumerate(histories):
        if h.size:
            out[i, :h.size] = h
            out[i, h.size:] = h[-1]
    return out


def aggregate_curves(curves: dict, key_names) -> list:
    out = []
    for key, hs in curves.items():
        stack = _pad(hs)
        with np.errstate(divide="ignore", invalid="ignore"):
            curve_db = 10 * np.log10(np.abs(stack))
        entry = dict(zip(key_names, key))
        entry.update({"iterations": [int(h.size) for h in hs],
                      "curve_db_mean": [_clean(v) for v in np.nanmean(curve_db, axis=0)],
                      "curve_db_std": [_clean(v) for v in np.nanstd(curve_db, axis=0)]})
        out.append(entry)
    return out


def aggregate_paper_mode(rows):
    out = []
    for dft in ("unnormalised", "unitary"):
        for rule in dict.fromkeys(r["rule"] for r in rows):
            sel = [r for r in rows if r["dft"] == dft and r["rule"] == rule]
            if sel:
                it, its = _stats([r["iterations"] for r in sel])
                out.append({"dft": dft, "rule": rule, "n": len(sel), "lam": sel[0]["lam"], "lam_rel": _stats([r["lam_rel"] for r in sel])[0],
                            "iterations": it, "iterations_std": its, "converged": sum(r["converged"] for r in sel),
                            "max_iter": sel[0]["max_iter"], "objective_gap": _stats([r["objective_gap"] for r in sel])[0],
                            "nmse_truth_db": _stats([r["nmse_truth_db"] for r in sel])[0]})
    return out


def aggregate_runtime(rows, counts):
    out = []
    for name in RUNTIME_METHODS:
        walls = [r["wall_s"] for r in rows if r["method"] == name]
        its = [r["iterations"] for r in rows if r["method"] == name]
        for n in counts:
            if n <= len(walls):
                out.append({"method": name, "runs": n, "mean_s": float(np.mean(walls[:n])),
                            "std_s": float(np.std(walls[:n], ddof=1)) if n > 1 else 0.0,
                            "iterations_mean": float(np.mean(its[:n]))})
    return out


# ---------------------------------------------------------------------------------------------
# plots
# ---------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_conditions(table, conditions, path, title_suffix):
    plt = _plt()
    panels = [("nmse_truth_db", "NMSE vs truth map (dB)"), ("nmse_db", "NMSE vs full aperture (dB)"),
              ("entropy", "entropy (nats), lower = sharper"), ("runtime_s", "run time (s)")]
    labels = [f"{m:.0%}\n{s:+.0f} dB" for m, s in conditions]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4))
    width = 0.8 / len(METHODS)
    for ax, (k, label) in zip(axes, panels):
        for i, m in enumerate(METHODS):
            vals = [next((e for e in table if e["method"] == m and (e["missing"], e["snr_db"]) == c), None) for c in conditions]
            x = np.arange(len(conditions)) + (i - (len(METHODS) - 1) / 2) * width
            ax.bar(x, [v[k] if v else np.nan for v in vals], width, yerr=[v[k + "_std"] if v else 0 for v in vals],
                   label=m, capsize=2, color=f"C{i}")
        ax.set_xticks(np.arange(len(conditions)), labels, fontsize=8)
        ax.set_ylabel(label)
        if k == "runtime_s":
            ax.set_yscale("log")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Image quality per condition (missing pulses, SNR), mean ± std over seeds{title_suffix}")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_lambda(lam_table, path):
    plt = _plt()
    conds = list(dict.fromkeys((e["missing"], e["snr_db"]) for e in lam_table))
    fig, axes = plt.subplots(1, len(conds), figsize=(3.6 * len(conds), 3.8), squeeze=False)
    for ax, c in zip(axes[0], conds):
        for i, e in enumerate(e for e in lam_table if (e["missing"], e["snr_db"]) == c):
            col = f"C{METHODS.index(e['method'])}"
            ax.errorbar(e["grid"], e["nmse_truth_db"], yerr=e["nmse_truth_db_std"], marker="o", ms=3, capsize=2, color=col,
                        label=e["method"])
            if math.isfinite(e["auto_lam_rel"]):
                ax.plot([e["auto_lam_rel"]], [e["auto_nmse_truth_db"]], "*", ms=14, color=col, mec="k",
                        label=f"{e['method']}: λ = auto")
            ax.axvline(e["min_entropy_lam_rel"], color=col, ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_xlabel("λ / λ_max")
        ax.set_title(f"{c[0]:.0%} missing, {c[1]:+.0f} dB", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("NMSE vs truth map (dB)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("λ: NMSE over a grid (mean ± std over seeds); ★ the noise rule lam='auto'; dotted: the minimum-entropy choice",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _curve_axes(ax, entries, label_key):
    for e in entries:
        mean = np.array([np.nan if v is None else v for v in e["curve_db_mean"]])
        std = np.array([np.nan if v is None else v for v in e["curve_db_std"]])
        k = np.arange(1, mean.size + 1)
        its = e["iterations"]
        ax.plot(k, mean, label=f"{e[label_key]} ({np.mean(its):.0f} ± {np.std(its):.0f} it.)")
        ax.fill_between(k, mean - std, mean + std, alpha=0.2)
    ax.set_xscale("log")
    ax.set_xlabel("iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def plot_convergence(conv, path):
    plt = _plt()
    lams = sorted({c["lam_rel"] for c in conv}, reverse=True)
    fig, axes = plt.subplots(1, len(lams), figsize=(5.5 * len(lams), 4), squeeze=False)
    for ax, lam in zip(axes[0], lams):
        _curve_axes(ax, [c for c in conv if c["lam_rel"] == lam], "rule")
        ax.set_ylabel("relative error ‖Z−X_ref‖²/‖X_ref‖² (dB)")
        ax.set_title(f"λ = {lam}·λ_max (60 % missing, −10 dB)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_paper_mode(curves, path):
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, dft in zip(axes, ("unnormalised", "unitary")):
        _curve_axes(ax, [c for c in curves if c["dft"] == dft], "rule")
        ax.set_ylabel("objective gap (F_k − F*)/F* (dB)")
        ax.set_title(f"{dft} DFT" + (" (the paper's matrices, λ = 3000)" if dft == "unnormalised" else " (the same problem)"),
                     fontsize=9)
    fig.suptitle("The paper's Figure 2 claim: fixed δ = 1 against the adaptive penalty (60 % missing, −10 dB)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_pass(intervals, info, path):
    plt = _plt()
    n = len(intervals)
    rows = list(PASS_METHODS)
    fig, axes = plt.subplots(len(rows), n, figsize=(3.2 * n, 3.2 * len(rows)), squeeze=False)
    half = min(min(np.abs(iv["_axes"][1]).max() for iv in intervals), 0.5 * float(np.ptp(intervals[0]["_axes"][0])))
    for j, iv in enumerate(intervals):
        r_ax, x_ax = iv["_axes"]
        for i, name in enumerate(rows):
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
    """The suite's full-run results of this machine (this run's, then the committed ones), else
    another machine's; never a partial run's (``<name>-<sections>-<machine>``)."""
    committed = Path(__file__).resolve().parent / "results"
    for folder in (_common.RESULTS, committed):
        exact = folder / f"{name}-{tag}.json"
        if exact.is_file():
            return exact
    found = sorted(p for p in committed.glob(f"{name}-cpu-*.json")) or sorted(committed.glob(f"{name}-*.json"))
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
    if not rows:
        return None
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


def _holds(ok: bool) -> str:
    return "holds" if ok else "**does not hold**"


def _c(missing, snr) -> str:
    return f"{missing:.0%} / {snr:+.0f} dB"


def findings(table, lam_table, pen_table, pen_summary, paper, rt, cost, intervals, conditions) -> list:
    out = []
    get = {(e["missing"], e["snr_db"], e["method"]): e for e in table}
    # robust losses against the truth map
    for missing, snr in conditions:
        row = {m: get.get((missing, snr, m)) for m in METHODS}
        if not all(row.values()):
            continue
        nm = {m: e["nmse_truth_db"] for m, e in row.items()}
        best = _ties(nm, 0.05)
        out.append(f"- {_c(missing, snr)}: NMSE vs truth map {', '.join(f'{m} {nm[m]:.2f}' for m in METHODS)} dB "
                   f"(best: {' = '.join(best)}); entropy iadmm {row['iadmm']['entropy']:.2f}, iadmm_lad "
                   f"{row['iadmm_lad']['entropy']:.2f}.")
        if "sbl" in row:  # the literature's reference method against the adaptive-penalty lasso
            sb, ia = row["sbl"], row["iadmm"]
            out.append(f"- Sparse Bayesian learning at {_c(missing, snr)}: {sb['nmse_truth_db']:.2f} dB against iadmm "
                       f"{ia['nmse_truth_db']:.2f} and iadmm_lad {row['iadmm_lad']['nmse_truth_db']:.2f}, in "
                       f"{sb['iterations']:.0f} iterations ({ia['iterations']:.0f} for iadmm), "
                       f"{1e3 * sb['runtime_s']:.0f} ms ({1e3 * ia['runtime_s']:.0f}).")
    targets = {(0.6, -10.0): -4.3, (0.6, -30.0): -1.0, (0.8, -10.0): -3.4}
    for (missing, snr), want in targets.items():
        e = get.get((missing, snr, "iadmm_lad"))
        if e:
            out.append(f"- Robust iadmm (LAD) at {_c(missing, snr)}: {e['nmse_truth_db']:.2f} dB against the target "
                       f"≤ {want} dB: {_holds(e['nmse_truth_db'] <= want)}.")
    hi, l2 = get.get((0.6, 10.0, "iadmm_lad")), get.get((0.6, 10.0, "iadmm"))
    if hi and l2:
        d = hi["nmse_truth_db"] - l2["nmse_truth_db"]
        out.append(f"- At +10 dB (nearly Gaussian, weak noise) LAD costs {d:+.2f} dB against ℓ2 (target ≤ +0.3): {_holds(d <= 0.3)}.")
    # λ rule
    if lam_table:
        worst = max(e["auto_nmse_truth_db"] - e["best_nmse_truth_db"] for e in lam_table)
        out.append(f"- λ = auto against the best λ of the grid (NMSE vs truth, per condition and loss): at most "
                   f"{worst:+.2f} dB worse (target ≤ 0.5; negative: better than every grid point): {_holds(worst <= 0.5)}. "
                   + "; ".join(f"{e['method']} {_c(e['missing'], e['snr_db'])}: auto {e['auto_nmse_truth_db']:.2f} at "
                               f"{e['auto_lam_rel']:.3f}, best {e['best_nmse_truth_db']:.2f} at {e['best_lam_rel']:.3f}"
                               for e in lam_table) + ".")
        top = max(LAMBDA_GRID)
        picks = [e for e in lam_table if e["min_entropy_lam_rel"] >= max(e["grid"]) - 1e-12]
        out.append(f"- The minimum-entropy rule picks the largest λ of the grid in {len(picks)} of {len(lam_table)} "
                   f"(condition, loss) pairs, costing up to "
                   f"{max(e['min_entropy_nmse_truth_db'] - e['best_nmse_truth_db'] for e in lam_table):.2f} dB against the "
                   f"best λ: entropy rewards over-sparse images, so it stays available as lam='min_entropy' only "
                   f"(grid top {top:.2f}).")
    # penalty
    if pen_table:
        head = next((e for e in pen_table if (e["missing"], e["snr_db"]) == conditions[0] and e["lam_rel"] == 0.3), None)
        small = [e for e in pen_table if (e["missing"], e["snr_db"]) == conditions[0] and e["lam_rel"] <= 0.1]
        if head:
            out.append(f"- iadmm ÷ admm(δ = 1) iterations at {_c(*conditions[0])}, λ = 0.3: {head['ratio_mean']:.2f} "
                       f"({head['iadmm_iterations']:.0f} against {head['admm_iterations']:.0f}; target ≤ 0.8): "
                       f"{_holds(head['ratio_mean'] <= 0.8)}.")
        if small:
            out.append("- At λ ≤ 0.1 there: " + ", ".join(f"λ = {e['lam_rel']}: {e['ratio_mean']:.2f} "
                                                          f"({e['iadmm_iterations']:.0f} against {e['admm_iterations']:.0f})"
                                                          for e in small)
                       + f" (target ≤ 0.35): {_holds(all(e['ratio_mean'] <= 0.35 for e in small))}.")
        s = pen_summary
        out.append(f"- Over {len({(e['missing'], e['snr_db']) for e in pen_table})} conditions × {len(PENALTY_LAMS)} λ × seeds "
                   f"({s['cases']} cases): geometric-mean ratio {s['geo_mean_ratio']:.3f} (target ≤ 0.35), worst "
                   f"{s['worst_ratio']:.2f} (≤ 1.1): {_holds(s['geo_mean_ratio'] <= 0.35 and s['worst_ratio'] <= 1.1)}; NMSE "
                   f"within {s['worst_nmse_diff_db']:.4f} dB of admm (≤ 0.02): {_holds(s['worst_nmse_diff_db'] <= 0.02)}. "
                   f"Classic residual balancing: geometric-mean ratio "
                   f"{np.exp(np.mean([math.log(e['residual_balancing_iterations'] / e['admm_iterations']) for e in pen_table])):.2f}.")
        out.append(f"- Invariance: {s['invariance_identical']} of {s['invariance_checks']} iadmm runs with y and λ scaled by "
                   f"1e±3 or the problem stated with the unnormalised DFT give the identical iteration count: "
                   f"{_holds(s['invariance_identical'] == s['invariance_checks'])}.")
    # paper mode
    pm = {(e["dft"], e["rule"]): e for e in paper}
    a, b = pm.get(("unnormalised", "admm δ = 1")), pm.get(("unnormalised", "iadmm (adaptive)"))
    if a and b:
        capped = a["converged"] < a["n"]
        ratio = a["iterations"] / b["iterations"]
        out.append(f"- Paper mode (unnormalised DFT, λ = {PAPER_LAM:g} absolute = {a['lam_rel']:.3f}·λ_max, δ = 1): fixed "
                   f"δ = 1 {'stops at the cap of ' + str(a['max_iter']) + ' iterations in ' + str(a['n'] - a['converged']) + ' of ' + str(a['n']) + ' seeds' if capped else 'converges in ' + format(a['iterations'], '.0f') + ' iterations'} "
                   f"(objective gap {a['objective_gap']:.2g}), the adaptive iadmm converges in {b['iterations']:.0f}: "
                   f"{'≥ ' if capped else ''}{ratio:.0f}× (target ≥ 10×): {_holds(ratio >= 10)} — the paper's Figure 2 claim, "
                   "reproduced: with unnormalised matrices δ = 1 is effectively a penalty of 1/(R·C) on the unitary problem.")
        rb = pm.get(("unnormalised", "residual balancing from δ = 1"))
        if rb:
            out.append(f"- The paper's scheme as described (residual balancing from δ = 1) recovers too: {rb['iterations']:.0f} "
                       f"iterations ({rb['converged']} of {rb['n']} converged).")
    a, b = pm.get(("unitary", "admm δ = 1")), pm.get(("unitary", "iadmm (adaptive)"))
    rb = pm.get(("unitary", "residual balancing from δ = 1"))
    if a and b and rb:
        out.append(f"- The same problem in the unitary convention (λ = {a['lam_rel']:.3f}·λ_max): δ = 1 needs "
                   f"{a['iterations']:.0f} iterations, residual balancing from δ = 1 {rb['iterations']:.0f}, iadmm "
                   f"{b['iterations']:.0f} ({b['iterations'] / a['iterations']:.2f}× δ = 1).")
    head = next((e for e in pen_table if (e["missing"], e["snr_db"]) == conditions[0] and e["lam_rel"] == 0.3), None)
    if head:
        out.append(f"- Where the paper's claim does not hold as literally stated: on the unitary problem at λ = 0.3·λ_max, "
                   f"δ = 1 is close to a good penalty ({head['admm_iterations']:.0f} iterations) and classic residual "
                   f"balancing from δ = 1 is slower ({head['residual_balancing_iterations']:.0f}); the claim rests on the "
                   f"unnormalised operator's scale. The adaptive rule, invariant to that scale, wins in both conventions "
                   f"({head['iadmm_iterations']:.0f} there).")
    # run time and robust cost
    if rt:
        n = max(e["runs"] for e in rt)
        t = {e["method"]: e for e in rt if e["runs"] == n}
        out.append(f"- Run time (mean of {n} trials, paper scene): " + ", ".join(f"{m} {1e3 * t[m]['mean_s']:.1f} ms"
                                                                                  for m in RUNTIME_METHODS if m in t)
                   + f"; iadmm/admm = {t['iadmm']['mean_s'] / t['admm']['mean_s']:.2f}, iadmm_lad/iadmm = "
                   f"{t['iadmm_lad']['mean_s'] / t['iadmm']['mean_s']:.1f}.")
    by = {(r["size"], r["method"]): r for r in cost}
    for size in sorted({r["size"] for r in cost}):
        l2, lad = by.get((size, "iadmm")), by.get((size, "iadmm_lad"))
        if l2 and lad:
            ratio = lad["wall_s"] / l2["wall_s"]
            hub = by.get((size, "iadmm_huber"))
            out.append(f"- Robust cost at {size}² (on-grid point targets, 60 % missing, Class A −10 dB): iadmm "
                       f"{1e3 * l2['wall_s']:.0f} ms ({l2['iterations']} it., {l2['ms_per_iteration']:.2f} ms/it), iadmm_lad "
                       f"{1e3 * lad['wall_s']:.0f} ms ({lad['iterations']} it., {lad['ms_per_iteration']:.2f} ms/it): "
                       f"{ratio:.1f}× (target ≤ 8×): {_holds(ratio <= 8)}"
                       + (f"; iadmm_huber {1e3 * hub['wall_s']:.0f} ms ({hub['pilot_iterations']} pilot + {hub['iterations']} it.)"
                          if hub else "") + f"; NMSE vs truth {l2['nmse_truth_db']:.1f} / {lad['nmse_truth_db']:.1f} dB.")
    if intervals:
        el = [iv["elevation_deg"] for iv in intervals]
        dt = [iv["rotation_angle_deg"] for iv in intervals]
        res = [iv["cross_range_resolution_m"] for iv in intervals]
        out.append(f"- Along the pass ({len(intervals)} CPIs): elevation {min(el):.1f}–{max(el):.1f}°, rotation angle per CPI "
                   f"{min(dt):.3f}–{max(dt):.3f}°, so the cross-range cell runs from {min(res):.2f} m (culmination) to "
                   f"{max(res):.2f} m (rise / set); NMSE vs truth iadmm "
                   + ", ".join(f"{iv['metrics']['iadmm']['nmse_truth_db']:.1f}" for iv in intervals) + " dB, iadmm_lad "
                   + ", ".join(f"{iv['metrics']['iadmm_lad']['nmse_truth_db']:.1f}" for iv in intervals) + " dB.")
    return out


def _workers(n) -> str:
    return "in process" if n == 0 else f"{n} Dask worker{'s' * (n != 1)}"


def markdown(meta, table, lam_table, pen_table, pen_summary, conv, inv, paper, paper_curves, rt, cost, intervals,
             pass_info, pareto, plots, wall_s, args, conditions, default_table=()) -> str:
    md = ["# Paper experiments\n",
          *_common.provenance_lines(meta, f"wall time of this run {wall_s:.0f} s"),
          f"- scene: {meta['case']['scene']}; seeds {meta['case']['seeds']}; mean ± std (sample std) over seeds. "
          "NMSE: gain-corrected magnitudes against the same method on the full-aperture noise-free echo; "
          "NMSE (truth): the same against the scatterer truth map. λ: the default noise rule (`lam=\"auto\"`) unless "
          "stated. Timings on a shared 2-core machine are noisy. "
          f"The condition and λ experiments ran as `clisar.sweep` sweeps ({_workers(args.workers)}).\n",
          "## Findings\n", *findings(table, lam_table, pen_table, pen_summary, paper, rt, cost, intervals, conditions), "",
          "## Image quality per condition\n", f"![conditions]({plots['conditions']})\n",
          "| missing | SNR dB | method | NMSE (truth) dB | NMSE dB | entropy | contrast | TBR dB | λ / λ_max | iterations | run time ms |",
          "|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for e in table:
        md.append(f"| {e['missing']:.0%} | {e['snr_db']:+.0f} | {e['method']} | {_pm(e['nmse_truth_db'], e['nmse_truth_db_std'])} | "
                  f"{_pm(e['nmse_db'], e['nmse_db_std'])} | {_pm(e['entropy'], e['entropy_std'])} | "
                  f"{_pm(e['contrast'], e['contrast_std'])} | {_pm(e['tbr_db'], e['tbr_db_std'], '{:.1f}')} | "
                  f"{_pm(e['lam_rel'], e['lam_rel_std'], '{:.3f}') if e['method'] != 'rd' else '–'} | "
                  f"{_pm(e['iterations'], e['iterations_std'], '{:.0f}')} | {_pm(1e3 * e['runtime_s'], 1e3 * e['runtime_s_std'], '{:.0f}')} |")
    if default_table:
        d = DEFAULT_SCENE.radar
        md += ["", "## The same condition on the default scene (the demo)\n",
               f"The default scene turns the built-in satellite's wings into the image plane (13.6 m of target in a "
               f"{d.n_freqs * 299792458.0 / (2 * d.bandwidth_hz):.0f} m window, {d.bandwidth_hz / 1e9:g} GHz, {d.prf_hz:g} Hz): "
               "more, weaker scatterers than the paper scene. 60 % missing, −10 dB, λ = auto.\n",
               "| method | NMSE (truth) dB | NMSE dB | entropy | TBR dB | iterations | run time ms |", "|---|---:|---:|---:|---:|---:|---:|"]
        for e in default_table:
            md.append(f"| {e['method']} | {_pm(e['nmse_truth_db'], e['nmse_truth_db_std'])} | {_pm(e['nmse_db'], e['nmse_db_std'])} | "
                      f"{_pm(e['entropy'], e['entropy_std'])} | {_pm(e['tbr_db'], e['tbr_db_std'], '{:.1f}')} | "
                      f"{_pm(e['iterations'], e['iterations_std'], '{:.0f}')} | {_pm(1e3 * e['runtime_s'], 1e3 * e['runtime_s_std'], '{:.0f}')} |")
    md += ["", "## λ: the noise rule against a grid and against minimum entropy\n", f"![lambda]({plots['lambda']})\n",
           "| missing | SNR dB | method | auto λ/λ_max | auto NMSE dB | best grid λ | best NMSE dB | min-entropy λ | its NMSE dB |",
           "|---:|---:|---|---:|---:|---:|---:|---:|---:|"]
    for e in lam_table:
        md.append(f"| {e['missing']:.0%} | {e['snr_db']:+.0f} | {e['method']} | {e['auto_lam_rel']:.3f} | {e['auto_nmse_truth_db']:.2f} | "
                  f"{e['best_lam_rel']:.3f} | {e['best_nmse_truth_db']:.2f} | {e['min_entropy_lam_rel']:.3f} | "
                  f"{e['min_entropy_nmse_truth_db']:.2f} |")
    md += ["", "## Penalty rules: iterations to Boyd's rule (tol 1e-4)\n",
           "admm: fixed δ = 1; iadmm: the adaptive rule (start 2·λ/λ_max, over-relaxation 1.6, support floor at "
           "iteration 10, relative-residual guard μ = 100, frozen after 100); residual balancing: the classic rule "
           "from δ = 1 (absolute residuals, μ = 10). Ratio: iadmm ÷ admm per seed.\n",
           f"![convergence]({plots['convergence']})\n",
           "| missing | SNR dB | λ/λ_max | admm | iadmm | residual balancing | ratio mean | ratio max | NMSE diff max dB |",
           "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for e in pen_table:
        md.append(f"| {e['missing']:.0%} | {e['snr_db']:+.0f} | {e['lam_rel']} | {_pm(e['admm_iterations'], e['admm_iterations_std'], '{:.0f}')} | "
                  f"{_pm(e['iadmm_iterations'], e['iadmm_iterations_std'], '{:.0f}')} | "
                  f"{_pm(e['residual_balancing_iterations'], e['residual_balancing_iterations_std'], '{:.0f}')} | "
                  f"{e['ratio_mean']:.3f} | {e['ratio_max']:.3f} | {e['nmse_diff_max_db']:.4f} |")
    s = pen_summary
    md += ["", f"Geometric mean of the ratio over {s['cases']} cases {s['geo_mean_ratio']:.3f}, worst {s['worst_ratio']:.3f}; "
           f"invariance: {s['invariance_identical']} of {s['invariance_checks']} identical iteration counts "
           "(y and λ × 1e3, × 1e-3, unnormalised DFT).", ""]
    bad = [x for x in inv if not x["identical"]]
    if bad:
        md += ["Invariance mismatches:", ""] + [f"- {_c(x['missing'], x['snr_db'])} λ {x['lam_rel']} seed {x['seed']} {x['change']}: "
                                                 f"{x['iterations']} vs {x['reference_iterations']}" for x in bad] + [""]
    md += ["## Paper mode: the paper's problem as written (60 % missing, −10 dB)\n",
           f"Unnormalised DFT matrices (‖A‖² = R·C), absolute λ = {PAPER_LAM:g}, δ = 1; the right panel states the same "
           "problem with the unitary DFT (λ = 3000/√(R·C)). Objective gap against a tight solve.\n",
           f"![paper mode]({plots['paper_mode']})\n",
           "| DFT | rule | λ/λ_max | iterations | converged | objective gap | NMSE (truth) dB |", "|---|---|---:|---:|---:|---:|---:|"]
    for e in paper:
        md.append(f"| {e['dft']} | {e['rule']} | {e['lam_rel']:.3f} | {_pm(e['iterations'], e['iterations_std'], '{:.0f}')} | "
                  f"{e['converged']}/{e['n']} (cap {e['max_iter']}) | {e['objective_gap']:.2g} | {e['nmse_truth_db']:.2f} |")
    md += ["", "## Average run time over 1, 5 and 20 trials (60 % missing, −10 dB)\n",
           "Trial i uses seed i; on each trial the methods run back to back on the same data after one warm-up of each "
           "(plans, kernels). Wall time of `reconstruct` (setup included, no truth history); iterations include the "
           "Huber LAD pilot.\n",
           "| method | trials | mean ms | std ms | iterations (mean) |", "|---|---:|---:|---:|---:|"]
    for e in rt:
        md.append(f"| {e['method']} | {e['runs']} | {1e3 * e['mean_s']:.1f} | {1e3 * e['std_s']:.1f} | {e['iterations_mean']:.0f} |")
    md += ["", "## Robust cost at larger grids\n",
           "On-grid point targets (one per 2500 cells), 60 % of the pulses missing, Class A noise at −10 dB, λ = auto, "
           "to each method's stopping rule; warm, minimum of 2 runs. ℓ2 iadmm runs the separable form (1-D FFTs over "
           "pulses), the robust losses the 2-D form.\n",
           "| grid | method | wall ms | iterations | pilot | ms / iteration | converged | NMSE (truth) dB |",
           "|---:|---|---:|---:|---:|---:|---|---:|"]
    for r in cost:
        md.append(f"| {r['size']}² | {r['method']} | {1e3 * r['wall_s']:.0f} | {r['iterations']} | {r['pilot_iterations']} | "
                  f"{r['ms_per_iteration']:.2f} | {r['converged']} | {r['nmse_truth_db']:.2f} |")
    md += ["", f"## Along the pass ({pass_info['rise']} – {pass_info['set']}, max elevation {pass_info['max_elevation_deg']:.1f}°)\n",
           f"![pass]({plots['pass']})\n",
           "| CPI start (UTC) | elevation ° | azimuth ° | rotation Δθ ° | cross-range res. m | rd entropy | iadmm NMSE (truth) dB | iadmm_lad NMSE (truth) dB | warnings |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for iv in intervals:
        m = iv["metrics"]
        md.append(f"| {iv['start_utc']} | {iv['elevation_deg']:.1f} | {iv['azimuth_deg']:.1f} | {iv['rotation_angle_deg']:.3f} | "
                  f"{iv['cross_range_resolution_m']:.3f} | {m['rd']['entropy']:.2f} | {m['iadmm']['nmse_truth_db']:.2f} | "
                  f"{m['iadmm_lad']['nmse_truth_db']:.2f} | {len(iv['warnings'])} |")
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
    base = QUICK_SCENE if args.quick else PAPER_SCENE
    conditions = CONDITIONS[:2] if args.quick else CONDITIONS
    grid = LAMBDA_GRID[1::3] if args.quick else LAMBDA_GRID
    counts = (1, 2, 3) if args.quick else RUNTIME_COUNTS
    intervals_n = 5 if args.quick else args.intervals
    cost_sizes = (256,) if args.quick else (1024,)
    paper_iter = 600 if args.quick else 3000
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    r = base.radar
    meta["case"] = {"scene": f"the paper scene (default ISS pass, wings edge-on), {r.n_freqs} freqs × {r.n_pulses} pulses, "
                             f"{r.bandwidth_hz / 1e9:g} GHz, "
                             f"PRF {r.prf_hz:g} Hz, {base.target.scatterers} scatterers, {base.noise.model} noise "
                             f"(A = {base.noise.A:g}, Γ = {base.noise.gamma:g}), λ = {base.imaging.lam}"
                             + (" (quick: reduced size)" if args.quick else ""),
                    "seeds": seeds, "conditions": [list(c) for c in conditions], "lambda_grid": list(grid),
                    "runtime_counts": list(counts), "quick": args.quick}
    tag = _common.machine_tag(dev)
    stem = "paper-quick" if args.quick else "paper"
    log = lambda s: print(s, flush=True)  # noqa: E731
    log(f"device: {dev.info.describe()}; seeds {seeds}")
    t0 = time.perf_counter()
    tmp = tempfile.TemporaryDirectory() if args.sweep_dir is None else None
    sweep_args = {"dir": args.sweep_dir or tmp.name, "workers": args.workers, "device": args.device}
    rows = exp_conditions(base, conditions, seeds, sweep_args, log)
    table = aggregate_conditions(rows, conditions)
    lam_rows = exp_lambda(base, conditions, seeds, sweep_args, grid, log)
    default_rows = exp_default_scene(seeds, sweep_args, log, quick=args.quick)
    default_table = aggregate_conditions(default_rows, [CONDITIONS[0]])
    if tmp is not None:
        tmp.cleanup()
    lam_table = aggregate_lambda(lam_rows, table, conditions)
    pen_rows, inv_rows, hist = exp_penalty(base, conditions, seeds, dev, PENALTY_LAMS, log,
                                           invariance_seeds=(1 if args.quick else 3))
    pen_table, pen_summary = aggregate_penalty(pen_rows, inv_rows, conditions, PENALTY_LAMS)
    conv = aggregate_curves(hist, ("lam_rel", "rule"))
    paper_rows, paper_hist = exp_paper_mode(base, seeds, dev, log, max_iter=paper_iter)
    paper = aggregate_paper_mode(paper_rows)
    paper_curves = aggregate_curves(paper_hist, ("dft", "rule"))
    rt_rows = exp_runtime(base, max(counts), dev, log)
    rt = aggregate_runtime(rt_rows, counts)
    cost_rows = exp_robust_cost(cost_sizes, dev, log)
    intervals, pass_info = exp_pass(base, intervals_n, dev, log)
    wall = time.perf_counter() - t0

    _common.RESULTS.mkdir(parents=True, exist_ok=True)
    plots = {k: f"{stem}-{k.replace('_', '-')}-{tag}.png"
             for k in ("conditions", "convergence", "lambda", "paper_mode", "pass", "pareto_echo", "pareto_imaging")}
    plot_conditions(table, conditions, _common.RESULTS / plots["conditions"], " (quick)" if args.quick else "")
    plot_convergence(conv, _common.RESULTS / plots["convergence"])
    plot_lambda(lam_table, _common.RESULTS / plots["lambda"])
    plot_paper_mode(paper_curves, _common.RESULTS / plots["paper_mode"])
    plot_pass(intervals, pass_info, _common.RESULTS / plots["pass"])
    pareto = {"echo": pareto_echo(tag, _common.RESULTS / plots["pareto_echo"]),
              "imaging": pareto_imaging(tag, _common.RESULTS / plots["pareto_imaging"])}
    md = markdown(meta, table, lam_table, pen_table, pen_summary, conv, inv_rows, paper, paper_curves, rt, cost_rows,
                  intervals, pass_info, pareto, plots, wall, args, conditions, default_table)
    meta["wall_s"] = wall
    public_intervals = [{k: v for k, v in iv.items() if not k.startswith("_")} for iv in intervals]
    out_rows = ([{"kind": "per_seed", **r} for r in rows] + [{"kind": "conditions", **e} for e in table]
                + [{"kind": "default_scene_per_seed", **r} for r in default_rows]
                + [{"kind": "default_scene", **e} for e in default_table]
                + [{"kind": "lambda_per_seed", **r} for r in lam_rows] + [{"kind": "lambda", **e} for e in lam_table]
                + [{"kind": "penalty_per_seed", **r} for r in pen_rows] + [{"kind": "penalty", **e} for e in pen_table]
                + [{"kind": "penalty_summary", **pen_summary}] + [{"kind": "invariance", **r} for r in inv_rows]
                + [{"kind": "convergence", **c} for c in conv] + [{"kind": "paper_mode_per_seed", **r} for r in paper_rows]
                + [{"kind": "paper_mode", **e} for e in paper] + [{"kind": "paper_mode_curve", **c} for c in paper_curves]
                + [{"kind": "runtime_trial", **r} for r in rt_rows] + [{"kind": "runtime", **e} for e in rt]
                + [{"kind": "robust_cost", **r} for r in cost_rows]
                + [{"kind": "pass", **iv} for iv in public_intervals]
                + [{"kind": "pass_info", **pass_info}] + [{"kind": "pareto", "suite": k, **v} for k, v in pareto.items() if v])
    js, mdp = _common.write(stem, dev, _common.jsonable(meta), _common.jsonable(out_rows), md)
    print(md)
    print(f"wrote {js} and {mdp} ({wall:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
