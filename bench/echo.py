"""Echo engine benchmark: terms/s next to relative error for every method and precision.

    python bench/echo.py [--device SEL] [--pulses N] [--freqs M] [--scatterers K] [--repeats R] [--large]

Case: a target of K scatterers (±7.5 m) at 800 km, X band (9.5–10.5 GHz), N pulses over 2.3° of
rotation. Each method runs through both entry points (phase_sum with precomputed ranges, and
echo_from_poses forming ranges on the device), single, double and single without fp64
(float-float path), against the exact double-double NumPy reference computed in the same run.
A plain float64 NumPy ``exp`` sum (not exact) is timed as a second peer. Program builds are
timed separately (first call); the table shows the minimum and median of the repeats.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
import clisar.reference  # noqa: E402
from clisar.cli import _demo_scene  # noqa: E402


def naive_numpy(ranges, amps, freqs, ref):
    """Plain vectorised float64 sum, pulse by pulse: the obvious NumPy code (not exact)."""
    out = np.empty((freqs.size, ranges.shape[0]), np.complex128)
    for n in range(ranges.shape[0]):
        out[:, n] = np.exp(-4j * np.pi * np.outer(freqs, ranges[n] - ref[n]) / clisar.C_M_S) @ amps
    return out


def finufft_echo(points, strengths, m, eps):
    """finufft peer: one type-1 transform per pulse (modes -M//2 .. ), same sign convention."""
    import finufft

    out = np.empty((m, points.shape[0]), np.complex128)
    for n in range(points.shape[0]):
        out[:, n] = finufft.nufft1d1(points[n], strengths[n], m, eps=eps, isign=-1, modeord=0, nthreads=2)
    return out


def finufft_inputs(offsets, amps, freqs, los, rots, chunk=8):
    """Points 2π·frac(Δf·x) and strengths a·exp(-j 2π frac(f_c x)) per pulse, formed exactly,
    a few pulses at a time so K = 1e6 stays within memory."""
    from clisar._exact import cycles_frac

    n, k = los.shape[0], offsets.shape[0]
    df = freqs[1] - freqs[0]
    fc = freqs[freqs.size // 2]
    points = np.empty((n, k))
    strengths = np.empty((n, k), np.complex128)
    for p0 in range(0, n, chunk):
        p1 = min(n, p0 + chunk)
        q = np.einsum("nij,kj->nki", rots[p0:p1], offsets)
        rho = los[p0:p1, None, :]
        v = rho + q
        dr = (2 * np.einsum("nki,nki->nk", np.broadcast_to(rho, q.shape), q) + np.einsum("nki,nki->nk", q, q)) / (
            np.linalg.norm(v, axis=2) + np.linalg.norm(los[p0:p1], axis=1)[:, None])
        # cycles_frac gives frac(2 f d / c): the delay x = 2 dR / c is folded in
        points[p0:p1] = 2 * np.pi * cycles_frac(df, dr)
        strengths[p0:p1] = amps[None, :] * np.exp(-2j * np.pi * cycles_frac(fc, dr))
    return points, strengths


def _scene_exact(n, m, k, pulses):
    offsets, amps, freqs, los, rots = _demo_scene(n, m, k)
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
        try:
            import finufft  # noqa: F401
        except ImportError:
            print("  (finufft not installed: pip install finufft, or the bench extra)")
            return rows
        pts, strengths = finufft_inputs(offsets, amps, freqs, los, rots)
        for eps in eps_list:
            add("finufft", "double", eps, lambda: finufft_echo(pts, strengths, m, eps), 1)
    return rows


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
            offsets, amps, freqs, los, rots = _demo_scene(64, m, k)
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
    offsets, amps, freqs, los, rots = _demo_scene(n, m, k)
    ranges = np.linalg.norm(los[:, None, :] + np.einsum("nij,kj->nki", rots, offsets), axis=2)
    ref = np.linalg.norm(los, axis=1)
    terms = n * m * k
    print(f"device: {dev.info.describe()}\ncase: N={n} pulses, M={m} freqs, K={k} scatterers ({terms:.3g} terms)")

    rows = []
    t0 = time.perf_counter()
    exact_ps = clisar.phase_sum(ranges, amps, freqs, ref_range_m=ref, method="numpy", precision="double")
    t_ref = time.perf_counter() - t0
    exact_poses = clisar.echo_from_poses(offsets, amps, freqs, los, rots, method="numpy", precision="double")
    rows.append(dict(entry="phase_sum", method="numpy (exact reference)", precision="double-double", build_s=0.0,
                     min_s=t_ref, median_s=t_ref, terms_per_s=terms / t_ref, rel_error=0.0))
    _, t_naive, t_naive_med, naive = _common.timed(lambda: naive_numpy(ranges, amps, freqs, ref), 1)
    rows.append(dict(entry="phase_sum", method="numpy exp (float64, naive)", precision="double", build_s=0.0,
                     min_s=t_naive, median_s=t_naive_med, terms_per_s=terms / t_naive,
                     rel_error=float(np.linalg.norm(naive - exact_ps) / np.linalg.norm(exact_ps))))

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

    ref_rate = rows[0]["terms_per_s"]
    naive_rate = rows[1]["terms_per_s"]
    for r in rows:
        r["x_reference"] = r["terms_per_s"] / ref_rate
        r["x_naive_numpy"] = r["terms_per_s"] / naive_rate
    meta = _common.provenance(dev) | {"case": dict(pulses=n, freqs=m, scatterers=k, repeats=args.repeats,
                                                    scene="K scatterers ±7.5 m at 800 km, 9.5-10.5 GHz, 2.3° rotation")}
    md = ["# Echo engine benchmark\n",
          *_common.provenance_lines(meta),
          f"- case: M = {m} frequencies × N = {n} pulses × K = {k} scatterers = {terms:.3g} terms; "
          f"error = relative Frobenius error against the exact reference; min/median of {args.repeats} runs; "
          f"build = first call minus min (program compilation)\n",
          "| entry | method | precision | min ms | median ms | build s | terms/s | × exact ref | × naive numpy | rel. error |",
          "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['entry']} | {r['method']} | {r['precision']} | {r['min_s'] * 1e3:.1f} | {r['median_s'] * 1e3:.1f} | "
                  f"{r['build_s']:.2f} | {r['terms_per_s']:.3g} | {r['x_reference']:.0f} | {r['x_naive_numpy']:.0f} | {r['rel_error']:.2g} |")
    md += ["", "## NUFFT: error against eps and time, with finufft in the same run", "",
           "Per-pulse type-1 NUFFT; finufft gets the same points and strengths (formed exactly on the host, "
           "not timed) and is called pulse by pulse (2 threads). Errors are relative to the exact reference "
           "on spot-checked pulses.", "",
           "| case | method | precision | eps | time s | terms/s | rel. error |", "|---|---|---|---:|---:|---:|---:|"]
    for r in sweep:
        md.append(f"| {r['case']} | {r['method']} | {r['precision']} | {r['eps'] if r['eps'] else '-'} | "
                  f"{r['min_s']:.3f} | {r['terms_per_s']:.3g} | {r['rel_error']:.2g} |")
    md += ["", "## Recurrence against NUFFT (single, echo_from_poses, N = 64 pulses): where auto switches", "",
           "| K | M | recurrence ms | nufft ms | faster |", "|---:|---:|---:|---:|---|"]
    for r in cross:
        md.append(f"| {r['K']} | {r['M']} | {r['recurrence_s'] * 1e3:.1f} | {r['nufft_s'] * 1e3:.1f} | {r['faster']} |")
    text = "\n".join(md) + "\n"
    return _common.publish("echo", dev, meta, rows + sweep + cross, text)


if __name__ == "__main__":
    sys.exit(main())
