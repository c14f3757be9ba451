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
from clisar.cli import _demo_scene  # noqa: E402


def naive_numpy(ranges, amps, freqs, ref):
    """Plain vectorised float64 sum, pulse by pulse: the obvious NumPy code (not exact)."""
    out = np.empty((freqs.size, ranges.shape[0]), np.complex128)
    for n in range(ranges.shape[0]):
        out[:, n] = np.exp(-4j * np.pi * np.outer(freqs, ranges[n] - ref[n]) / clisar.C_M_S) @ amps
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--pulses", type=int, default=256)
    ap.add_argument("--freqs", type=int, default=256)
    ap.add_argument("--scatterers", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--large", action="store_true", help="also time K = 1e6, M = N = 512 (minutes on 2 cores)")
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
        for method in ("recurrence", "direct"):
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

    if args.large:
        rng = np.random.default_rng(1)
        kl, nl, ml = 1_000_000, 512, 512
        off_l, amp_l, f_l, los_l, rot_l = _demo_scene(nl, ml, kl)
        first, tmin, tmed, out = _common.timed(lambda: clisar.echo_from_poses(off_l, amp_l, f_l, los_l, rot_l, device=dev), 1)
        pulses = rng.choice(nl, 3, replace=False)
        exact_l = clisar.reference.echo_from_poses_reference(off_l, amp_l, f_l, los_l, rot_l, pulses=pulses)
        err = float(np.linalg.norm(out[:, pulses] - exact_l) / np.linalg.norm(exact_l))
        rows.append(dict(entry="echo_from_poses (K=1e6, M=N=512)", method="auto", precision="single", build_s=first - tmin,
                         min_s=tmin, median_s=tmed, terms_per_s=kl * nl * ml / tmin, rel_error=err))

    ref_rate = rows[0]["terms_per_s"]
    naive_rate = rows[1]["terms_per_s"]
    for r in rows:
        r["x_reference"] = r["terms_per_s"] / ref_rate
        r["x_naive_numpy"] = r["terms_per_s"] / naive_rate
    meta = _common.provenance(dev) | {"case": dict(pulses=n, freqs=m, scatterers=k, repeats=args.repeats,
                                                    scene="K scatterers ±7.5 m at 800 km, 9.5-10.5 GHz, 2.3° rotation")}
    md = [f"# Echo engine benchmark\n",
          f"- device: {meta['device']} [{meta['device_type']}], {meta['platform']} ({meta['platform_version']})",
          f"- machine: {meta['machine']}; python {meta['python']}; " + ", ".join(f"{p} {v}" for p, v in meta["packages"].items() if v),
          f"- commit {meta['git_commit']}, {meta['date_utc']}",
          f"- case: M = {m} frequencies × N = {n} pulses × K = {k} scatterers = {terms:.3g} terms; "
          f"error = relative Frobenius error against the exact reference; min/median of {args.repeats} runs; "
          f"build = first call minus min (program compilation)\n",
          "| entry | method | precision | min ms | median ms | build s | terms/s | × exact ref | × naive numpy | rel. error |",
          "|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['entry']} | {r['method']} | {r['precision']} | {r['min_s'] * 1e3:.1f} | {r['median_s'] * 1e3:.1f} | "
                  f"{r['build_s']:.2f} | {r['terms_per_s']:.3g} | {r['x_reference']:.0f} | {r['x_naive_numpy']:.0f} | {r['rel_error']:.2g} |")
    text = "\n".join(md) + "\n"
    json_path, md_path = _common.write("echo", dev, meta, rows, text)
    print(text)
    print(f"written {json_path} and {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
