"""Back-projection benchmark: pixel·pulse·frequency terms per second on the device against the
vectorised NumPy twin on the same grid, with the device's error against the twin.

    python bench/backprojection.py [--device SEL] [--size N] [--repeats R]

Case: a turntable target of 200 random point scatterers (±10 m), X band (2 GHz around 10 GHz),
N × N samples, 60 % of the pulses kept, imaged on the geometry's own N × N grid. The device runs
single and double precision (first call apart: program build), the NumPy twin once after a
warm-up on a small grid (it is deterministic and much slower).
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
from clisar.imaging.backprojection import backproject_device, backproject_numpy  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    n = args.size
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-10, 10, 200), rng.uniform(-10, 10, 200), np.zeros(200)])
    freqs = 9e9 + 2e9 * np.arange(n) / n
    prf = 100.0
    geom = clisar.turntable_poses(freqs, prf_hz=prf, n_pulses=n, rotation_rate_rad_s=0.2 / (n / prf), offsets_m=pts,
                                  warn_migration=False)
    echo = clisar.echo_from_poses(pts, np.ones(200), freqs, geom.los_m, geom.rotations, precision="double")
    mask = clisar.pulse_dropout_mask((n, n), 0.4, seed=1)[0]
    terms = n * n * int(mask.sum()) * n  # pixels × observed pulses × frequencies
    meta["case"] = {"size": n, "terms": terms, "repeats": args.repeats}
    backproject_numpy(echo, mask, geom, (geom.range_axis_m[:4], geom.cross_range_axis_m[:4]))  # warm-up
    t0 = time.perf_counter()
    ref = backproject_numpy(echo, mask, geom)
    t_np = time.perf_counter() - t0
    rows = [{"engine": "numpy", "precision": "double", "min_s": t_np, "terms_per_s": terms / t_np, "error": 0.0}]
    print(f"  numpy twin           {t_np:8.3f} s  {terms / t_np:.3g} terms/s", flush=True)
    for precision in ("single", "double"):
        first, tmin, tmed, img = _common.timed(
            lambda: backproject_device(echo, mask, geom, device=dev, precision=precision), args.repeats)
        err = float(np.linalg.norm(img - ref) / np.linalg.norm(ref))
        rows.append({"engine": "opencl", "precision": precision, "first_s": first, "min_s": tmin, "median_s": tmed,
                     "terms_per_s": terms / tmin, "error": err, "x_numpy": t_np / tmin})
        print(f"  device {precision:<8}      {tmin:8.3f} s  {terms / tmin:.3g} terms/s  {t_np / tmin:5.1f}× numpy  "
              f"error {err:.2g}", flush=True)
    md = ["# Back-projection benchmark\n",
          f"- device: {meta['device']} [{meta['device_type']}], {meta['platform']} ({meta['platform_version']})",
          f"- machine: {meta['machine']}; commit {meta['git_commit']}, {meta['date_utc']}",
          f"- {n} × {n} grid, {n} frequencies × {int(mask.sum())} observed pulses: {terms:.3g} pixel·pulse·frequency "
          f"terms; device: min / median of {args.repeats} after a first call (program build); error against the "
          "NumPy twin. Shared, noisy machine.\n",
          "| engine | precision | min s | terms/s | × NumPy twin | error |", "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['engine']} | {r['precision']} | {r['min_s']:.3f} | {r['terms_per_s']:.3g} | "
                  f"{r.get('x_numpy', 1.0):.1f} | {r['error']:.2g} |")
    text = "\n".join(md) + "\n"
    js, mdp = _common.write("backprojection", dev, _common.jsonable(meta), _common.jsonable(rows), text)
    print(text)
    print(f"wrote {js} and {mdp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
