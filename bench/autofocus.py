"""Motion-error benchmark: what orbit-prediction and phase errors do to the images of the default
ISS pass, and what range alignment, autofocus and joint sparse estimation recover, against
their cost.

    python bench/autofocus.py [--device SEL] [--seeds S] [--quick]
    python bench/autofocus.py --cost-runs 5   # the cost case alone, 5 runs: autofocus-cost-runs-<machine>.md

Errors (the [motion] table): ``orbit`` a predicted state 1 km along track (a ~42 m range walk over
the CPI), ``phase`` 1 rad RMS of white phase noise plus a 2π quadratic term, ``both``.

* ``full``: full aperture, Class A noise at +10 dB; rd uncorrected, with range alignment (entropy;
  for the errors that have a range part) + PGA, and + minimum-entropy autofocus (the Shannon
  entropy, and the Rényi entropy of order 0.75, ``imaging.entropy_order``): entropy and NMSE
  (against the full-aperture noise-free image, registered) next to the error-free run's, the phase
  error against the truth, the estimation's time.
* ``sparse``: 60 % of pulses missing, Class A at −10 dB; iadmm (l2 and LAD) error-free,
  uncorrected, autofocus (minimum entropy, both orders) then iadmm, and iadmm with joint phase
  estimation (started from either).
* ``points``: the same phase errors on isotropic point targets (a turntable, 128 × 128, X band,
  Class A at +10 dB): the phase estimate's accuracy where the scene is what minimum entropy
  assumes; and the criterion's own offset on the ISS — minimum entropy on the error-free,
  noise-free pass returns a phase that is not zero (its glints focus better with one).
* ``orders``: which entropy order where (the default, ``"auto"``, takes 0.75 on a full aperture and
  1 with missing pulses): iadmm with minimum-entropy autofocus and with joint estimation, both
  orders, on a full aperture at 0 and −10 dB and with 60 % of the pulses missing at +10 and 0 dB
  (the phase errors), against iadmm on error-free data.
* ``migrating``: the Ku preset (12 range cells of migration) with the phase errors: minimum
  entropy on the range-Doppler image and on the polar-format image (``imaging.formation``).
* ``cost``: the estimation's time against one iadmm and one admm (fixed penalty) solve of the same
  data on the same device and model, at 128² (default scene) and 256² (the Ku preset, range-Doppler
  and polar models), with the phase errors (the Ku preset's 8 s CPI would walk a 1 km along-track
  error out of its 18 m window, which is refused). ``--cost-runs N`` runs this case alone N times,
  each run in a fresh process, and writes each run's medians and the ratios' range over the runs
  (``autofocus-cost-runs-<machine>.{json,md}``; the harness's full mode runs it with N = 5).
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.pipeline import run  # noqa: E402
from clisar.scene import DEFAULT_SCENE, preset_scene  # noqa: E402

#: the solves the cost table times whole (the other calls: their estimation's time)
SOLVES = ("iadmm", "admm")
#: timed rounds of the cost table (after one that builds kernels and plans); fewer on the polar
#: model, whose rounds take seconds
REPEATS = 9
REPEATS_POLAR = 4
#: the entropy orders compared: Shannon's, and the Rényi order that is less biased by glints
ORDERS = (1.0, 0.75)

ERRORS = {
    "orbit": {"motion.along_track_error_m": 1000.0},
    "phase": {"motion.phase_noise_rms_rad": 1.0, "motion.quadratic_phase_rad": 2 * math.pi},
    "both": {"motion.along_track_error_m": 1000.0, "motion.phase_noise_rms_rad": 1.0,
             "motion.quadratic_phase_rad": 2 * math.pi},
}


def _run(scene, dev):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(scene, device=dev)


def _label(autofocus: str, order: float) -> str:
    return autofocus if autofocus == "pga" or order == 1.0 else f"{autofocus} α={order:g}"


def _registered(m, truth=None) -> dict:
    """An error-free run's scores read like a corrected one's, by the pipeline's one rule
    (:func:`clisar.pipeline.score` with ``registered=True``; its fractional-cell search also
    nudges an image that is already in place)."""
    from clisar.pipeline import score

    return score(m.result.image, reference=m.reference.image, truth=truth, registered=True)


def _registered_nmse(m) -> float:
    return float(_registered(m)["nmse_db"])


def full_aperture(dev, seeds) -> list:
    rows = []
    base = DEFAULT_SCENE.replace(**{"aperture.pattern": "none", "noise.snr_db": 10.0, "imaging.methods": ["rd"]})
    for seed in seeds:
        run = _run(base.replace(seed=seed), dev)
        free_run = run.methods["rd"]
        free = dict(free_run.metrics, **_registered(free_run, run.simulation.truth))
        for err, changes in ERRORS.items():
            align = "entropy" if "motion.along_track_error_m" in changes else "none"
            for af, order in [("pga", 1.0)] + [("entropy", o) for o in ORDERS]:
                m = _run(base.replace(seed=seed, **changes, **{"imaging.autofocus": af, "imaging.entropy_order": order,
                                                               "imaging.range_alignment": align}), dev).methods["rd"]
                x = m.metrics
                af = _label(af, order)
                rows.append({"case": "full", "seed": seed, "errors": err, "range_alignment": align, "autofocus": af,
                             "entropy_free": free["entropy"], "entropy_uncorrected": x["entropy_uncorrected"],
                             "entropy": x["entropy"], "nmse_free_db": free["nmse_db"],
                             "nmse_uncorrected_db": x["nmse_db_uncorrected"], "nmse_db": x["nmse_db"],
                             "nmse_truth_free_db": free["nmse_truth_db"], "nmse_truth_db": x["nmse_truth_db"],
                             "phase_error_rms_rad": x["phase_error_rms_rad"], "estimation_s": m.result.autofocus_s})
                print(f"  full seed {seed} {err:<6} {align:>7} + {af:<7} entropy {x['entropy_uncorrected']:.3f} → "
                      f"{x['entropy']:.3f} (error-free {free['entropy']:.3f}), NMSE {x['nmse_db']:.2f} dB "
                      f"(error-free {free['nmse_db']:.2f}), phase error {x['phase_error_rms_rad']:.3f} rad, "
                      f"{m.result.autofocus_s:.3f} s", flush=True)
    return rows


def sparse(dev, seeds) -> list:
    rows = []
    base = DEFAULT_SCENE.replace(**{"imaging.methods": ["iadmm", "iadmm_lad"]})
    for seed in seeds:
        free = _run(base.replace(seed=seed), dev).methods
        for err, changes in ERRORS.items():
            align = "entropy" if "motion.along_track_error_m" in changes else "none"
            for af, order in [(a, o) for o in ORDERS for a in ("entropy", "joint")]:
                res = _run(base.replace(seed=seed, **changes, **{"imaging.autofocus": af, "imaging.entropy_order": order,
                                                                  "imaging.range_alignment": align}), dev).methods
                af = _label(af, order)
                for name, m in res.items():
                    x = m.metrics
                    rows.append({"case": "sparse", "seed": seed, "errors": err, "method": name, "autofocus": af,
                                 "range_alignment": align, "nmse_free_db": _registered_nmse(free[name]),
                                 "nmse_uncorrected_db": x["nmse_db_uncorrected"], "nmse_db": x["nmse_db"],
                                 "runtime_s": m.result.runtime_s, "estimation_s": m.result.autofocus_s,
                                 "rounds_or_iterations": m.result.autofocus_iterations})
                    print(f"  sparse seed {seed} {err:<6} {name:<9} {af:<7} NMSE {x['nmse_db_uncorrected']:.2f} → "
                          f"{x['nmse_db']:.2f} dB (error-free {_registered_nmse(free[name]):.2f}), "
                          f"{m.result.runtime_s:.2f} s", flush=True)
    return rows


def points(dev, seeds) -> list:
    """Phase accuracy of minimum entropy (from PGA) on isotropic point targets with the phase
    errors, and the offset of the criterion on the error-free ISS pass."""
    from clisar.imaging.autofocus import detrend_phase, phase_difference
    from clisar.motion import phase_noise_rad
    from clisar.pipeline import simulate

    rows = []
    m = n = 128
    freqs = 10e9 - 0.5e9 + 1e9 * np.arange(m) / m
    tau = (np.arange(n) - (n - 1) / 2) / ((n - 1) / 2)
    full = np.ones(n, bool)
    for seed in seeds:
        rng = np.random.default_rng([seed, 7])
        pts = np.column_stack([rng.uniform(-5, 5, 16), rng.uniform(-5, 5, 16), np.zeros(16)])
        geom = clisar.turntable_poses(freqs, prf_hz=100.0, n_pulses=n, rotation_rate_rad_s=0.03 / (n / 100.0),
                                      offsets_m=pts, warn_migration=False)
        echo = clisar.echo_from_poses(pts, rng.uniform(0.5, 1.5, 16), freqs, geom.los_m, geom.rotations)
        phase = phase_noise_rad(n, 1.0, 0.0, rng) + 2 * math.pi * tau ** 2
        noisy = clisar.add_noise(echo * np.exp(1j * phase)[None, :].astype(echo.dtype), 10.0, model="class_a",
                                 A=0.1, gamma=0.01, seed=seed, device=dev).echo
        r = clisar.reconstruct(noisy, full, method="rd", autofocus="entropy", device=dev)
        e = phase_difference(r.phase_estimate_rad, detrend_phase(phase, full))
        rows.append({"case": "points", "seed": seed, "what": "16 point targets, phase errors, +10 dB",
                     "phase_error_rms_rad": float(np.sqrt(np.mean(e ** 2))), "estimation_s": r.autofocus_s})
        print(f"  points seed {seed}: phase error {rows[-1]['phase_error_rms_rad']:.3f} rad", flush=True)
    sim = simulate(DEFAULT_SCENE.replace(**{"aperture.pattern": "none", "noise.model": "none"}), device=dev)
    for order in ORDERS:
        r = clisar.reconstruct(sim.clean, np.ones(sim.clean.shape[1], bool), method="rd", autofocus="entropy",
                               entropy_order=order, device=dev)
        e = phase_difference(r.phase_estimate_rad, np.zeros(sim.clean.shape[1]))
        rows.append({"case": "points", "seed": None, "what": "ISS pass, no errors, no noise", "order": order,
                     "phase_error_rms_rad": float(np.sqrt(np.mean(e ** 2))), "estimation_s": r.autofocus_s})
        print(f"  ISS error-free, noise-free, order {order:g}: the criterion's phase "
              f"{rows[-1]['phase_error_rms_rad']:.3f} rad", flush=True)
    return rows


def cost(dev, repeats=REPEATS, repeats_polar=REPEATS_POLAR) -> list:
    """The estimation's time against one iadmm solve on the same (error-carrying) data."""
    from clisar.pipeline import simulate

    rows = []
    # phase errors: the Ku preset's 8 s CPI would walk 1 km of along-track error out of its 18 m window
    # (refused), and the alignment is timed on the same data (its cost hardly depends on the walk)
    rd_calls = {"iadmm": {}, "admm": {"method": "admm"},
                "alignment (entropy)": {"method": "rd", "range_alignment": "entropy"},
                "pga": {"method": "rd", "autofocus": "pga"},
                **{f"{_label('entropy', o)} (from pga)": {"method": "rd", "autofocus": "entropy", "entropy_order": o}
                   for o in ORDERS}}
    polar_calls = {"iadmm": {"formation": "polar"}, "admm": {"method": "admm", "formation": "polar"},
                   **{f"{_label('entropy', o)} on the polar image (from pga)": {
                       "method": "rd", "formation": "polar", "autofocus": "entropy", "entropy_order": o} for o in ORDERS}}
    for label, scene, calls, rounds in (("default 128²", DEFAULT_SCENE, rd_calls, repeats),
                                         ("ku preset 256²", preset_scene("ku"), rd_calls, repeats),
                                         ("ku preset 256², polar model", preset_scene("ku"), polar_calls, repeats_polar)):
        sc = scene.replace(**ERRORS["phase"], **{"aperture.pattern": "none", "noise.snr_db": 10.0})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = simulate(sc, device=dev)
        full = np.ones(sim.mask.shape, bool)
        times = {what: [] for what in calls}
        for _ in range(rounds + 1):  # the first round builds kernels and plans; rounds interleave
            for what, kw in calls.items():  # the calls, so a busy spell hits them all alike
                r = clisar.reconstruct(sim.noisy, full, geometry=sim.geometry, device=dev, **{"method": "iadmm", **kw})
                times[what].append(r.runtime_s if what in SOLVES else r.autofocus_s)
        out = {what: statistics.median(t[1:]) for what, t in times.items()}
        best = {what: min(t[1:]) for what, t in times.items()}  # the least disturbed round of each
        for what, t in out.items():
            rows.append({"case": "cost", "size": label, "what": what, "s": t, "x_iadmm": t / out["iadmm"],
                         "x_admm": t / out["admm"], "s_min": best[what], "x_iadmm_min": best[what] / best["iadmm"],
                         "repeats": rounds})
            print(f"  cost {label:<28} {what:<44} {t:.4f} s  {t / out['iadmm']:.2f}× one iadmm solve "
                  f"(fastest rounds: {best[what] / best['iadmm']:.2f}×), {t / out['admm']:.2f}× one admm solve",
                  flush=True)
    return rows


def _cost_cell(s: float, x: float, x_min: float) -> str:
    t = f"{1e3 * s:.1f} ms" if s < 1.0 else f"{s:.2f} s"
    return f"{t}, {x:.2f}× ({x_min:.2f}×)"


def _span(values, spec=".2f") -> str:
    lo, hi = format(min(values), spec), format(max(values), spec)
    return lo if lo == hi else f"{lo}–{hi}"


def cost_runs(dev, runs: int, repeats: int, repeats_polar: int, device_sel) -> tuple[list, str]:
    """The cost table ``runs`` times, each run in a fresh process (its own kernel builds, plans
    and caches, as separate benchmark runs have); rows and the markdown table with each run's
    medians and the range of the ratios over the runs."""
    import json
    import subprocess
    import tempfile

    per_run = []
    for i in range(runs):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "cost.json"
            cmd = [sys.executable, str(Path(__file__).resolve()), "--_cost-json", str(out), "--cost-repeats", str(repeats),
                   "--cost-repeats-polar", str(repeats_polar)] + (["--device", device_sel] if device_sel else [])
            print(f"  cost run {i + 1} of {runs}", flush=True)
            subprocess.run(cmd, check=True)
            per_run.append(json.loads(out.read_text()))
    rows = []
    for i, got in enumerate(per_run, 1):
        rows += [dict(r, case="cost-runs", run=i, run_date_utc=got["date_utc"]) for r in got["rows"]]
    keys = list(dict.fromkeys((r["size"], r["what"]) for r in rows))
    md = ["| data | what | " + " | ".join(f"run {i}" for i in range(1, runs + 1))
          + " | × iadmm over runs | × admm over runs | × iadmm, fastest rounds, over runs |",
          "|---|---|" + "---|" * runs + "---:|---:|---:|"]
    for k in keys:
        sel = [r for r in rows if (r["size"], r["what"]) == k]
        md.append(f"| {k[0]} | {k[1]} | " + " | ".join(_cost_cell(r["s"], r["x_iadmm"], r["x_iadmm_min"]) for r in sel)
                  + f" | {_span([r['x_iadmm'] for r in sel])} | {_span([r['x_admm'] for r in sel])} | "
                  f"{_span([r['x_iadmm_min'] for r in sel])} |")
    return rows, "\n".join(md)


#: the conditions of the ``orders`` case (the full and sparse cases cover +10 dB full and −10 dB sparse)
ORDER_CONDITIONS = {"full aperture, 0 dB": {"aperture.pattern": "none", "noise.snr_db": 0.0},
                    "full aperture, −10 dB": {"aperture.pattern": "none", "noise.snr_db": -10.0},
                    "60 % missing, +10 dB": {"noise.snr_db": 10.0},
                    "60 % missing, 0 dB": {"noise.snr_db": 0.0}}


def orders(dev, seeds) -> list:
    """iadmm after minimum-entropy autofocus and with joint estimation, at both orders, against
    iadmm on error-free data, with and without missing pulses at other noise levels."""
    rows = []
    for cond, changes in ORDER_CONDITIONS.items():
        base = DEFAULT_SCENE.replace(**{"imaging.methods": ["iadmm"]}, **changes)
        for seed in seeds:
            free = _registered_nmse(_run(base.replace(seed=seed), dev).methods["iadmm"])
            for af, order in [(a, o) for o in ORDERS for a in ("entropy", "joint")]:
                m = _run(base.replace(seed=seed, **ERRORS["phase"], **{"imaging.autofocus": af,
                                                                       "imaging.entropy_order": order}), dev).methods["iadmm"]
                rows.append({"case": "orders", "condition": cond, "seed": seed, "autofocus": af, "order": order,
                             "gap_db": m.metrics["nmse_db"] - free, "phase_error_rms_rad": m.metrics["phase_error_rms_rad"]})
                print(f"  orders {cond:<22} seed {seed} {af:<7} α={order:g}: gap {rows[-1]['gap_db']:+.2f} dB, phase "
                      f"error {m.metrics['phase_error_rms_rad']:.3f} rad", flush=True)
    return rows


def migrating(dev, seeds) -> list:
    """The Ku preset (12 range cells of migration over its 8 s CPI) with the phase errors, full
    aperture, Class A +10 dB: minimum entropy on the range-Doppler image and on the polar-format
    image (imaging.formation = "polar"), each image's entropy against the error-free image of the
    same formation."""
    from clisar.imaging.autofocus import detrend_phase, phase_difference
    from clisar.pipeline import simulate

    rows = []
    for seed in seeds:
        base = preset_scene("ku").replace(seed=seed, **{"aperture.pattern": "none", "noise.snr_db": 10.0})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = simulate(base.replace(**ERRORS["phase"]), device=dev)
            error_free = simulate(base, device=dev).noisy  # the same noise
        full = np.ones(sim.noisy.shape[1], bool)
        truth = detrend_phase(np.unwrap(sim.motion.phase_rad), full)
        for formation in ("rd", "polar"):
            kw = dict(method="rd", formation=formation, geometry=sim.geometry, device=dev)
            free = clisar.entropy(clisar.reconstruct(error_free, full, **kw).image)
            raw = clisar.entropy(clisar.reconstruct(sim.noisy, full, **kw).image)
            for order in ORDERS:
                r = clisar.reconstruct(sim.noisy, full, autofocus="entropy", entropy_order=order, **kw)
                e = phase_difference(r.phase_estimate_rad, truth)
                rows.append({"case": "migrating", "seed": seed, "formation": formation,
                             "autofocus": _label("entropy", order), "entropy_free": free, "entropy_uncorrected": raw,
                             "entropy": clisar.entropy(r.image), "phase_error_rms_rad": float(np.sqrt(np.mean(e ** 2))),
                             "estimation_s": r.autofocus_s})
                x = rows[-1]
                print(f"  ku seed {seed} {formation:<5} {x['autofocus']:<11} entropy {raw:.3f} → {x['entropy']:.3f} "
                      f"(error-free {free:.3f}), phase error {x['phase_error_rms_rad']:.3f} rad, "
                      f"{r.autofocus_s:.2f} s", flush=True)
    return rows


def _mean(rows, key):
    v = [r[key] for r in rows if r[key] is not None and math.isfinite(r[key])]
    return statistics.fmean(v) if v else math.nan


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one seed, no cost table")
    ap.add_argument("--cost-runs", type=int, default=0, metavar="N",
                    help="only the cost table, N runs, each in its own process: autofocus-cost-runs-<machine>.{json,md}")
    ap.add_argument("--cost-repeats", type=int, default=REPEATS, help=f"timed rounds of the cost table (default {REPEATS})")
    ap.add_argument("--cost-repeats-polar", type=int, default=REPEATS_POLAR,
                    help=f"timed rounds on the polar model (default {REPEATS_POLAR})")
    ap.add_argument("--_cost-json", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    if args._cost_json:  # one run of --cost-runs: rows to a file, nothing published
        import json

        rows = cost(dev, args.cost_repeats, args.cost_repeats_polar)
        Path(args._cost_json).write_text(json.dumps(_common.jsonable({"date_utc": meta["date_utc"], "rows": rows})))
        return 0
    if args.cost_runs:
        t0 = time.perf_counter()
        rows, table = cost_runs(dev, args.cost_runs, args.cost_repeats, args.cost_repeats_polar, args.device)
        meta["wall_s"] = time.perf_counter() - t0
        meta["case"] = {"runs": args.cost_runs, "repeats": args.cost_repeats, "repeats_polar": args.cost_repeats_polar}
        md = [f"# Motion-estimation cost: {args.cost_runs} runs of the cost table of `bench/autofocus.py`\n",
              *_common.provenance_lines(meta, f"`python bench/autofocus.py --cost-runs {args.cost_runs}` "
                                              "(`python -m bench --suite autofocus`, case cost-runs)"),
              f"- each run a fresh process; each cell: the median of {args.cost_repeats} interleaved rounds after a first "
              f"({args.cost_repeats_polar} on the polar model), its ratio to one iadmm solve of the same data and model "
              "and, in brackets, the ratio of the fastest rounds; the last columns: the range of the ratios over the "
              f"runs. Phase errors (1 rad RMS white + 2π quadratic), full aperture, Class A +10 dB. Shared, noisy "
              f"machine; the runs differ by its load. Wall time {meta['wall_s']:.0f} s.\n",
              table]
        return _common.publish("autofocus-cost-runs", dev, _common.jsonable(meta), _common.jsonable(rows), "\n".join(md) + "\n")
    seeds = list(range(1, 2 if args.quick else args.seeds + 1))
    t0 = time.perf_counter()
    rows = full_aperture(dev, seeds) + sparse(dev, seeds) + points(dev, seeds) + orders(dev, seeds)
    rows += migrating(dev, seeds)
    rows += [] if args.quick else cost(dev, args.cost_repeats, args.cost_repeats_polar)
    meta["wall_s"] = time.perf_counter() - t0
    md = ["# Motion errors: range alignment, autofocus and joint sparse estimation\n",
          *_common.provenance_lines(meta),
          f"- the default ISS pass (128 × 128 samples, X band); means over seeds {seeds}; NMSE: gain-corrected "
          "magnitudes against the full-aperture noise-free image of the same method, after registering the image (a "
          "phase known up to a linear term only shifts it; the error-free images are registered the same way); phase error: RMS of estimate − truth, constant and linear "
          "terms removed. The default order (\"auto\") is 0.75 in the full-aperture rows and 1 (Shannon) in the "
          "sparse ones. Shared, noisy machine.\n",
          "## Full aperture, Class A +10 dB, rd\n",
          "| errors | alignment | autofocus | entropy uncorrected | entropy | error-free | Δ entropy | NMSE uncorrected dB "
          "| NMSE dB | error-free dB | phase error rad | estimation s |",
          "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    keys = sorted({(r["errors"], r["range_alignment"], r["autofocus"]) for r in rows if r["case"] == "full"},
                  key=lambda k: (list(ERRORS).index(k[0]), k[2]))
    for k in keys:
        sel = [r for r in rows if r["case"] == "full" and (r["errors"], r["range_alignment"], r["autofocus"]) == k]
        e, ef = _mean(sel, "entropy"), _mean(sel, "entropy_free")
        md.append(f"| {k[0]} | {k[1]} | {k[2]} | {_mean(sel, 'entropy_uncorrected'):.3f} | {e:.3f} | {ef:.3f} | "
                  f"{100 * (e / ef - 1):+.1f} % | {_mean(sel, 'nmse_uncorrected_db'):.2f} | {_mean(sel, 'nmse_db'):.2f} | "
                  f"{_mean(sel, 'nmse_free_db'):.2f} | {_mean(sel, 'phase_error_rms_rad'):.3f} | "
                  f"{_mean(sel, 'estimation_s'):.3f} |")
    md += ["\n## 60 % of pulses missing, Class A −10 dB\n",
           "| errors | method | autofocus | NMSE uncorrected dB | NMSE dB | error-free dB | gap dB | run time s |",
           "|---|---|---|---:|---:|---:|---:|---:|"]
    keys = sorted({(r["errors"], r["method"], r["autofocus"]) for r in rows if r["case"] == "sparse"},
                  key=lambda k: (list(ERRORS).index(k[0]), k[1], k[2]))
    for k in keys:
        sel = [r for r in rows if r["case"] == "sparse" and (r["errors"], r["method"], r["autofocus"]) == k]
        nm, nf = _mean(sel, "nmse_db"), _mean(sel, "nmse_free_db")
        md.append(f"| {k[0]} | {k[1]} | {k[2]} | {_mean(sel, 'nmse_uncorrected_db'):.2f} | {nm:.2f} | {nf:.2f} | "
                  f"{nm - nf:+.2f} | {_mean(sel, 'runtime_s'):.2f} |")
    pts = [r for r in rows if r["case"] == "points" and r["seed"] is not None]
    floor = [r for r in rows if r["case"] == "points" and r["seed"] is None]
    md += ["\n## Phase accuracy: point targets, and the criterion's offset on the ISS\n",
           "| data | phase error rad (RMS, constant and linear removed) |", "|---|---:|",
           f"| 16 isotropic point targets (turntable), 1 rad white + 2π quadratic, Class A +10 dB | "
           f"{_mean(pts, 'phase_error_rms_rad'):.3f} |",
           *[f"| ISS pass without errors or noise: the phase minimum entropy (order {r['order']:g}) returns | "
             f"{r['phase_error_rms_rad']:.3f} |" for r in floor]]
    md += ["\n## Which order where: iadmm, phase errors (gap: NMSE against iadmm on error-free data)\n",
           "| condition | autofocus | order | gap dB (seeds) | mean gap dB | phase error rad (seeds) |",
           "|---|---|---:|---|---:|---|"]
    for cond in ORDER_CONDITIONS:
        for af, order in [(a, o) for a in ("entropy", "joint") for o in ORDERS]:
            sel = [r for r in rows if r["case"] == "orders" and (r["condition"], r["autofocus"], r["order"]) == (cond, af, order)]
            if sel:
                gaps = " ".join(f"{r['gap_db']:+.2f}" for r in sel)
                phases = " ".join(f"{r['phase_error_rms_rad']:.3f}" for r in sel)
                md.append(f"| {cond} | {af} | {order:g} | {gaps} | {_mean(sel, 'gap_db'):+.2f} | {phases} |")
    md += ["\n## Migration: the Ku preset (12 range cells), phase errors, Class A +10 dB\n",
           "| image | autofocus | entropy uncorrected | entropy | error-free | Δ entropy | phase error rad | estimation s |",
           "|---|---|---:|---:|---:|---:|---:|---:|"]
    keys = sorted({(r["formation"], r["autofocus"]) for r in rows if r["case"] == "migrating"})
    for k in keys:
        sel = [r for r in rows if r["case"] == "migrating" and (r["formation"], r["autofocus"]) == k]
        e, ef = _mean(sel, "entropy"), _mean(sel, "entropy_free")
        md.append(f"| {'range-Doppler' if k[0] == 'rd' else 'polar format'} | {k[1]} | "
                  f"{_mean(sel, 'entropy_uncorrected'):.3f} | {e:.3f} | {ef:.3f} | {100 * (e / ef - 1):+.1f} % | "
                  f"{_mean(sel, 'phase_error_rms_rad'):.3f} | {_mean(sel, 'estimation_s'):.2f} |")
    if any(r["case"] == "cost" for r in rows):
        md += [f"\n## Cost against one iadmm and one admm solve on the same data and model (medians of {args.cost_repeats} "
               f"interleaved rounds after a first; {args.cost_repeats_polar} on the polar model; repeated runs: "
               "`autofocus-cost-runs-*.md`)\n",
               "| data | what | s | × iadmm | × admm | fastest round s | × iadmm, fastest rounds |",
               "|---|---|---:|---:|---:|---:|---:|"]
        md += [f"| {r['size']} | {r['what']} | {r['s']:.4f} | {r['x_iadmm']:.2f} | {r['x_admm']:.2f} | "
               f"{r['s_min']:.4f} | {r['x_iadmm_min']:.2f} |" for r in rows if r["case"] == "cost"]
    return _common.publish("autofocus", dev, _common.jsonable(meta), _common.jsonable(rows), "\n".join(md) + "\n")


if __name__ == "__main__":
    sys.exit(main())
