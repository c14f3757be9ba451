"""Noise generator benchmark: complex samples per second, device vs NumPy twin, with the error of
each run's output next to its time.

    python bench/noise.py [--device SEL] [--repeats R] [--sizes 65536,4194304]

Cases: AWGN and Middleton Class A at (A, Γ) = (0.01, 0.01) and (1, 0.1), for each size, on the
OpenCL device (single precision; double too where the device has fp64) and with the NumPy twin
(PCG64 + ziggurat + NumPy's Poisson). The error columns are statistics of the timed output
against theory: the relative error of the mean power (with its 1-sigma statistical error,
sqrt(Var|n|²/n)/P, so a value within a few sigma is a correct generator) and the measured
excess kurtosis of Re(n) against 3/(A(1+Γ)²). ``add_noise`` on a 256 × 256 echo with 70 % of
the pulses dropped is timed as the end-to-end use. Program builds are timed separately (first
call); the table shows the minimum and median of the repeats.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.aperture import pulse_dropout_mask  # noqa: E402
from clisar.noise import add_noise, awgn, class_a_noise  # noqa: E402

MODELS = [("awgn", None, None), ("class_a", 0.01, 0.01), ("class_a", 1.0, 0.1)]


def errors(x: np.ndarray, a, g) -> dict:
    """Power and kurtosis of a draw against theory (unit power)."""
    z = x.astype(np.complex128)
    n = z.size
    v = 1.0 if a is None else 1 + 2 / (a * (1 + g) ** 2)  # Var|n|²/P²
    r = z.real
    kurt = float(np.mean(r**4) / np.mean(r**2) ** 2 - 3)
    return dict(power_rel_error=float(np.mean(np.abs(z) ** 2) - 1), power_sigma=math.sqrt(v / n),
                kurtosis=kurt, kurtosis_theory=0.0 if a is None else 3 / (a * (1 + g) ** 2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--sizes", default=f"{256 * 256},{2048 * 2048}")
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"device: {dev.info.describe()}")

    rows = []
    variants = [("device", "single"), ("numpy", "single")]
    if dev.fp64:
        variants.insert(1, ("device", "double"))
    for n in sizes:
        for model, a, g in MODELS:
            for method, precision in variants:
                seed = iter(range(10**6))

                def fn():
                    kw = dict(seed=next(seed), device=dev, precision=precision, method=method)
                    return awgn(n, **kw) if model == "awgn" else class_a_noise(n, a, g, **kw)

                first, tmin, tmed, out = _common.timed(fn, args.repeats)
                row = dict(model=model, A=a, gamma=g, samples=n, method=method, precision=precision,
                           build_s=max(first - tmin, 0.0), min_s=tmin, median_s=tmed, samples_per_s=n / tmin)
                row |= errors(out, a, g)
                rows.append(row)
                print(f"  n={n:<9}{model:<8}A={a!s:<5} G={g!s:<5} {method:<7}{precision:<7}{tmin * 1e3:9.2f} ms "
                      f"{n / tmin:10.3g} samples/s  power err {row['power_rel_error']:+.2g} (1σ {row['power_sigma']:.1g})")
        for r in rows:
            if r["samples"] == n:
                peer = next(p for p in rows if p["samples"] == n and p["model"] == r["model"] and p["A"] == r["A"]
                            and p["method"] == "numpy")
                r["x_numpy"] = r["samples_per_s"] / peer["samples_per_s"]

    # end to end: 256 × 256 echo, 70 % pulse dropout, Class A at 10 dB
    rng = np.random.default_rng(0)
    echo = (rng.standard_normal((256, 256)) + 1j * rng.standard_normal((256, 256))).astype(np.complex64)
    mask = pulse_dropout_mask(echo.shape, 0.7, seed=1)
    for method in ("device", "numpy"):
        seed = iter(range(10**6))
        fn = lambda: add_noise(echo, 10.0, mask=mask, model="class_a", A=0.01, gamma=0.01, seed=next(seed),  # noqa: E731
                               device=dev, method=method)
        first, tmin, tmed, res = _common.timed(fn, args.repeats)
        d = (res.echo - echo)[mask]
        rows.append(dict(model="add_noise class_a 256x256, 70 % dropped", A=0.01, gamma=0.01, samples=echo.size,
                         method=method, precision="single", build_s=max(first - tmin, 0.0), min_s=tmin, median_s=tmed,
                         samples_per_s=echo.size / tmin,
                         power_rel_error=float(np.mean(np.abs(d.astype(np.complex128)) ** 2) / res.noise_power - 1),
                         power_sigma=math.sqrt((1 + 2 / (0.01 * 1.01**2)) / d.size), kurtosis=float("nan"),
                         kurtosis_theory=float("nan")))
    rows[-2]["x_numpy"] = rows[-2]["samples_per_s"] / rows[-1]["samples_per_s"]
    rows[-1]["x_numpy"] = 1.0

    meta = _common.provenance(dev) | {"case": dict(sizes=sizes, repeats=args.repeats, models=MODELS)}
    md = ["# Noise generator benchmark\n",
          *_common.provenance_lines(meta),
          "- complex samples per second (output array included: allocation and read-back); min/median of "
          f"{args.repeats} runs; build = first call minus min. Errors are statistics of the timed output: "
          "relative power error with its 1σ statistical error, and the excess kurtosis of Re(n) with theory. "
          "On a shared 2-core machine timings are noisy.\n",
          "| model | A | Γ | samples | method | precision | min ms | median ms | build s | samples/s | × numpy "
          "| power err | 1σ | kurtosis | theory |",
          "|---|---:|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        md.append(f"| {r['model']} | {r['A'] if r['A'] is not None else '–'} | {r['gamma'] if r['gamma'] is not None else '–'} "
                  f"| {r['samples']} | {r['method']} | {r['precision']} | {r['min_s'] * 1e3:.2f} | {r['median_s'] * 1e3:.2f} "
                  f"| {r['build_s']:.2f} | {r['samples_per_s']:.3g} | {r.get('x_numpy', float('nan')):.2f} "
                  f"| {r['power_rel_error']:+.2g} | {r['power_sigma']:.1g} | {r['kurtosis']:.3g} | {r['kurtosis_theory']:.3g} |")
    text = "\n".join(md) + "\n"
    return _common.publish("noise", dev, meta, rows, text)


if __name__ == "__main__":
    sys.exit(main())
