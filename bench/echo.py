"""Echo engine benchmark: terms/s next to relative error for every method and precision.

    python bench/echo.py [--device SEL] [--pulses N] [--freqs M] [--scatterers K] [--repeats R] [--large]

Case: a target of K scatterers (±7.5 m) at 800 km, X band (9.5–10.5 GHz), N pulses over 2.3° of
rotation. Each method runs through both entry points (phase_sum with precomputed ranges, and
echo_from_poses forming ranges on the device), single, double and single without fp64
(float-float path). Errors are against the exact double-double NumPy reference computed in the
same run; that reference is an accuracy oracle, not a speed peer.

Peers (``bench/peers.py``, set up as an expert would, warmed up and timed by the same rule as
clisar: the first call apart, then the minimum and median of the repeats):

* the phasor recurrence in float64 NumPy (one ``exp`` per scatterer and pulse for f_0 and one
  for the step, then a complex multiply per frequency), vectorised over pulses and scatterers;
* finufft (type 1 per pulse) through one reused ``Plan`` with ``setpts`` per pulse, in double
  and, for eps ≥ 1e-6, in single, with ``upsampfac`` 1.25 and 2.0; its inputs (points and
  strengths, formed exactly on the host) are not timed.

Ratios come in two kinds: like for like (the same algorithm at the same accuracy: clisar's
recurrence in double against the NumPy recurrence; clisar's NUFFT against finufft at the same
eps, errors within a factor of 2) and end to end (clisar's default method against the NumPy
recurrence, the errors of both shown).
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402
import peers  # noqa: E402

import clisar  # noqa: E402
import clisar.reference  # noqa: E402
from clisar.echo import example_poses  # noqa: E402


def _pair(rows, key, peer):
    """clisar_s, peer_s, ratio and errors of the row ``key`` = (entry, method, precision) against ``peer``."""
    r = next(q for q in rows if (q["entry"], q["method"], q["precision"]) == key)
    return dict(clisar_s=r["min_s"], peer_s=peer["min_s"], ratio=peer["min_s"] / r["min_s"], clisar_error=r["rel_error"],
                peer_error=peer["rel_error"], equal_accuracy=bool(max(r["rel_error"], peer["rel_error"])
                                                                <= 10 * min(r["rel_error"], peer["rel_error"])))


def _scene_exact(n, m, k, pulses):
    offsets, amps, freqs, los, rots = example_poses(n, m, k)
    exact = clisar.reference.echo_from_poses_reference(offsets, amps, freqs, los, rots, pulses=pulses)
    return (offsets, amps, freqs, los, rots), exact


def _sweep_case(dev, label, scene, exact, pulses, eps_list, repeats, with_finufft=True):
    offsets, amps, freqs, los, rots = scene
    n, m, k = los.shape[0], freqs.size, offsets.shape[0]
    terms = n * m * k
    rows = []

    def add(method, precision, eps, fn, reps):
        first, tmin, tmed, out = _common.timed(fn, reps)
        err = float(np.linalg.norm(out[:, pulses] - exact) / np.linalg.norm(exact))
        rows.append(dict(case=label, method=method, precision=precision, eps=eps, min_s=tmin, median_s=tmed,
                         build_s=first - tmin, terms_per_s=terms / tmin, rel_error=err))
        print(f"  {label:<28}{method:<11}{precision:<8}{eps or '-':<8}{tmin:8.3f} s  err {err:.2g}")

    for precision, epsl in (("single", [e for e in eps_list if e >= 1e-6]), ("double", eps_list)):
        if precision == "double" and not dev.fp64:
            continue
        for eps in epsl:
            add("nufft", precision, eps, lambda: clisar.echo_from_poses(offsets, amps, freqs, los, rots, method="nufft", eps=eps, precision=precision, device=dev), repeats)
    add("recurrence", "single", None, lambda: clisar.echo_from_poses(offsets, amps, freqs, los, rots, method="recurrence", device=dev), max(1, repeats // 2))
    if with_finufft:
        if importlib.util.find_spec("finufft") is None:
            print("  (finufft not installed: pip install finufft, or the bench extra)")
            return rows
        pts, strengths = peers.finufft_plan_inputs(offsets, amps, freqs, los, rots)
        pts32, str32 = pts.astype(np.float32), strengths.astype(np.complex64)
        for eps in eps_list:
            for up in (1.25, 2.0):
                if up == 1.25 and eps < 1e-9:
                    continue  # finufft: upsampfac 1.25 supports eps down to about 1e-9
                for precision, p, s, dtype in (("double", pts, strengths, "complex128"),
                                               ("single", pts32, str32, "complex64")):
                    if precision == "single" and eps < 1e-6:
                        continue
                    plan, used = peers.finufft_plan_at_floor(m, eps, p, upsampfac=up, dtype=dtype)
                    if plan is None:
                        print(f"  {label:<28}finufft σ={up} {precision}: no tolerance up to 100·{eps:g} accepted")
                        continue
                    add(f"finufft σ={up}", precision, eps, lambda: peers.finufft_echo(p, s, m, used, plan=plan), repeats)
                    rows[-1]["finufft_eps"] = used  # the tolerance asked of finufft: eps, or its floor above it
    _nufft_ratios(rows)
    return rows


def _nufft_ratios(rows):
    """Like-for-like rows: for each clisar NUFFT row the fastest finufft setting (either
    precision, any upsampfac) at the same eps whose error is at most twice clisar's, as an expert
    would pick for that accuracy; when none reaches it, the most accurate one, marked unequal."""
    for r in [q for q in rows if q["method"] == "nufft"]:
        fi = [q for q in rows if q["method"].startswith("finufft") and q["eps"] == r["eps"]]
        if not fi:
            continue
        ok = [q for q in fi if q["rel_error"] <= 2 * r["rel_error"]]
        best = min(ok, key=lambda q: q["min_s"]) if ok else min(fi, key=lambda q: q["rel_error"])
        r["peer"] = f"{best['method']} {best['precision']}"
        r["x_peer"] = best["min_s"] / r["min_s"]
        r["equal_accuracy"] = bool(ok)


def eps_sweep(dev, repeats):
    n, m, k = 64, 512, 65536
    pulses = np.array([0, 21, 42, 63])
    scene, exact = _scene_exact(n, m, k, pulses)
    return _sweep_case(dev, f"K={k}, M={m}, N={n}", scene, exact, pulses, [1e-3, 1e-6, 1e-9], repeats)


def large_case(dev):
    n, m, k = 512, 512, 1_000_000
    pulses = np.array([0, 255, 511])
    scene, exact = _scene_exact(n, m, k, pulses)
    return _sweep_case(dev, f"K={k}, M={m}, N={n}", scene, exact, pulses, [1e-6], 1)


def crossover(dev):
    rows = []
    for k in (512, 2048, 8192, 32768):
        for m in (16, 64, 256, 1024):
            offsets, amps, freqs, los, rots = example_poses(64, m, k)
            t = {}
            for method in ("recurrence", "nufft"):
                _, tmin, _, _ = _common.timed(lambda: clisar.echo_from_poses(offsets, amps, freqs, los, rots, method=method, device=dev), 3)
                t[method] = tmin
            rows.append(dict(K=k, M=m, recurrence_s=t["recurrence"], nufft_s=t["nufft"],
                             faster="nufft" if t["nufft"] < t["recurrence"] else "recurrence"))
            print(f"  crossover K={k:<6} M={m:<5} recurrence {t['recurrence'] * 1e3:8.1f} ms  nufft {t['nufft'] * 1e3:8.1f} ms")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--pulses", type=int, default=256)
    ap.add_argument("--freqs", type=int, default=256)
    ap.add_argument("--scatterers", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--large", action="store_true", help="also time K = 1e6, M = N = 512 with finufft (about a minute on 2 cores)")
    args = ap.parse_args(argv)

    dev = clisar.get_device(args.device)
    n, m, k = args.pulses, args.freqs, args.scatterers
    offsets, amps, freqs, los, rots = example_poses(n, m, k)
    ranges = np.linalg.norm(los[:, None, :] + np.einsum("nij,kj->nki", rots, offsets), axis=2)
    ref = np.linalg.norm(los, axis=1)
    terms = n * m * k
    print(f"device: {dev.info.describe()}\ncase: N={n} pulses, M={m} freqs, K={k} scatterers ({terms:.3g} terms)")

    rows = []
    t0 = time.perf_counter()
    exact_ps = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, method="numpy", precision="double")
    t_ref = time.perf_counter() - t0
    exact_poses = clisar.echo_from_poses(offsets, amps, freqs, los, rots, method="numpy", precision="double")
    rows.append(dict(entry="phase_sum", method="numpy exact reference (oracle, not a speed peer)", precision="double-double",
                     build_s=0.0, min_s=t_ref, median_s=t_ref, terms_per_s=terms / t_ref, rel_error=0.0))
    first, t_rec, t_rec_med, rec = _common.timed(lambda: peers.numpy_recurrence_echo(offsets, amps, freqs, los, rots), args.repeats)
    rows.append(dict(entry="echo_from_poses", method="numpy phasor recurrence (peer)", precision="double", build_s=first - t_rec,
                     min_s=t_rec, median_s=t_rec_med, terms_per_s=terms / t_rec,
                     rel_error=float(np.linalg.norm(rec - exact_poses) / np.linalg.norm(exact_poses))))

    variants = [("single", dev), ("single, no fp64", dev.emulate(fp64=False))]
    if dev.fp64:
        variants.append(("double", dev))
    for entry in ("phase_sum", "echo_from_poses"):
        exact = exact_ps if entry == "phase_sum" else exact_poses
        for method in ("recurrence", "direct", "nufft"):
            for label, d in variants:
                precision = "double" if label == "double" else "single"
                if entry == "phase_sum":
                    fn = lambda: clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, method=method, precision=precision, device=d)  # noqa: E731
                else:
                    fn = lambda: clisar.echo_from_poses(offsets, amps, freqs, los, rots, method=method, precision=precision, device=d)  # noqa: E731
                first, tmin, tmed, out = _common.timed(fn, args.repeats)
                err = float(np.linalg.norm(out - exact) / np.linalg.norm(exact))
                rows.append(dict(entry=entry, method=method, precision=label, build_s=first - tmin, min_s=tmin,
                                 median_s=tmed, terms_per_s=terms / tmin, rel_error=err))
                print(f"  {entry:<16}{method:<12}{label:<17}{tmin * 1e3:9.1f} ms {terms / tmin:10.3g} terms/s  err {err:.2g}")

    sweep = eps_sweep(dev, args.repeats)
    cross = crossover(dev)
    if args.large:
        sweep += large_case(dev)

    peer_rate = rows[1]["terms_per_s"]  # the NumPy recurrence
    for r in rows[2:]:
        r["x_numpy_recurrence"] = r["terms_per_s"] / peer_rate
    first, t_auto, t_auto_med, auto = _common.timed(lambda: clisar.echo_from_poses(offsets, amps, freqs, los, rots, device=dev), args.repeats)
    summary = [
        dict(kind="like for like", what="recurrence, double (clisar) vs the NumPy phasor recurrence (float64)",
             **_pair(rows, ("echo_from_poses", "recurrence", "double"), rows[1])),
        dict(kind="end to end", what="echo_from_poses defaults (clisar) vs the NumPy phasor recurrence (float64)",
             clisar_s=t_auto, peer_s=t_rec, ratio=t_rec / t_auto,
             clisar_error=float(np.linalg.norm(auto - exact_poses) / np.linalg.norm(exact_poses)), peer_error=rows[1]["rel_error"]),
    ]
    for r in sweep:
        if r.get("x_peer") is not None:
            summary.append(dict(kind="like for like", what=f"{r['case']}: nufft {r['precision']} eps {r['eps']} (clisar) vs {r['peer']}",
                                clisar_s=r["min_s"], peer_s=r["min_s"] * r["x_peer"], ratio=r["x_peer"], clisar_error=r["rel_error"],
                                peer_error=next(q["rel_error"] for q in sweep if f"{q['method']} {q['precision']}" == r["peer"]
                                                and q["eps"] == r["eps"] and q["case"] == r["case"]),
                                equal_accuracy=r["equal_accuracy"]))
    meta = _common.provenance(dev) | {"case": dict(pulses=n, freqs=m, scatterers=k, repeats=args.repeats,
                                                    scene="K scatterers ±7.5 m at 800 km, 9.5-10.5 GHz, 2.3° rotation")}
    md = ["# Echo engine benchmark\n",
          *_common.provenance_lines(meta),
          f"- case: M = {m} frequencies × N = {n} pulses × K = {k} scatterers = {terms:.3g} terms; "
          f"error = relative Frobenius error against the exact reference; min/median of {args.repeats} runs; "
          f"build = first call minus min (program compilation)\n",
          "## Ratios", "",
          "| kind | comparison | clisar ms (error) | peer ms (error) | ratio | equal accuracy |", "|---|---|---:|---:|---:|---|"]
    for r in summary:
        eq = r.get("equal_accuracy")
        md.append(f"| {r['kind']} | {r['what']} | {1e3 * r['clisar_s']:.1f} ({r['clisar_error']:.2g}) | {1e3 * r['peer_s']:.1f} "
                  f"({r['peer_error']:.2g}) | **{r['ratio']:.1f}×** | {'' if eq is None else ('yes' if eq else 'NO')} |")
    md += ["", "## Every method and entry point", "",
           "| entry | method | precision | min ms | median ms | build s | terms/s | × NumPy recurrence | rel. error |",
           "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        x = r.get("x_numpy_recurrence")
        md.append(f"| {r['entry']} | {r['method']} | {r['precision']} | {r['min_s'] * 1e3:.1f} | {r['median_s'] * 1e3:.1f} | "
                  f"{r['build_s']:.2f} | {r['terms_per_s']:.3g} | {'' if x is None else f'{x:.1f}'} | {r['rel_error']:.2g} |")
    md += ["", "## NUFFT: error against eps and time, with finufft in the same run", "",
           "Per-pulse type-1 NUFFT; finufft gets the same points and strengths (formed exactly on the host, "
           "not timed) through one reused Plan (setpts per pulse, every core), upsampfac σ = 1.25 and 2.0, "
           "double and (eps ≥ 1e-6) single. Errors are relative to the exact reference on spot-checked "
           "pulses. Ratio: the fastest finufft setting of the same eps (either precision) whose error is at most "
           "twice clisar's, over clisar's NUFFT. finufft is asked the row's eps, or where it refuses "
           "that as below its rounding floor the smallest tolerance it accepts, shown as eps → used.", "",
           "| case | method | precision | eps | min s | terms/s | rel. error | fastest finufft / this | equal accuracy |",
           "|---|---|---|---:|---:|---:|---:|---:|---|"]
    for r in sweep:
        x = r.get("x_peer")
        eq = r.get("equal_accuracy")
        used = r.get("finufft_eps")
        eps = f"{r['eps']:g} → {used:.2g}" if used and used != r["eps"] else (r["eps"] or "-")
        md.append(f"| {r['case']} | {r['method']} | {r['precision']} | {eps} | "
                  f"{r['min_s']:.3f} | {r['terms_per_s']:.3g} | {r['rel_error']:.2g} | {'' if x is None else f'{x:.1f}×'} | "
                  f"{'' if eq is None else ('yes' if eq else 'NO')} |")
    md += ["", "## Recurrence against NUFFT (single, echo_from_poses, N = 64 pulses): where auto switches", "",
           "| K | M | recurrence ms | nufft ms | faster |", "|---:|---:|---:|---:|---|"]
    for r in cross:
        md.append(f"| {r['K']} | {r['M']} | {r['recurrence_s'] * 1e3:.1f} | {r['nufft_s'] * 1e3:.1f} | {r['faster']} |")
    text = "\n".join(md) + "\n"
    return _common.publish("echo", dev, meta, rows + sweep + cross + [dict(section="ratios", **r) for r in summary], text)


if __name__ == "__main__":
    sys.exit(main())
