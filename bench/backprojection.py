"""Back-projection benchmark: the exact, interpolated (range-compressed) and factorized forms,
their rates in pixel·pulses per second and their error against the exact form; the presets on the
ISS pass imaged end to end; and FISTA on the exact model with each adjoint.

    python bench/backprojection.py [--device SEL] [--size N] [--repeats R] [--cases LIST]

Cases (``--cases``, comma-separated; default all):

* ``turntable``: 200 random point scatterers (±10 m), X band (2 GHz around 10 GHz), N × N
  samples, 60 % of the pulses kept, imaged on the geometry's own N × N grid. The NumPy twin of the
  exact form once (after a warm-up on a small grid), then every device form (first call apart:
  program builds and FFT plans): min and median of ``--repeats``; errors against the exact form
  in double precision.
* ``presets``: the built-in satellite on the default ISS pass with the ku (256²) and w (1024²)
  presets, full aperture, noise-free, method rd by ``clisar.reconstruct`` (end to end: checks,
  range compression, kernels, read-back). The W-band exact image takes ~10 min here, so its
  error is measured on every 16th row and column (the exact form on that 64 × 64 grid).
* ``fista``: the ku preset at 60 % missing pulses with the scene's Class A noise (−10 dB), FISTA
  on the exact model with the exact and the interpolated adjoint (the forward operator is the
  echo engine's NUFFT in both): time, iterations, and NMSE against the full-aperture exact image.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.imaging import bpforms  # noqa: E402
from clisar.imaging.backprojection import backproject_numpy  # noqa: E402

CASES = ("turntable", "presets", "fista")
#: (form, kernel, oversample) of the turntable's device rows
FORMS = (("exact", "cubic", 8), ("interpolated", "cubic", 8), ("interpolated", "cubic", 4),
         ("interpolated", "sinc", 8), ("factorized", "cubic", 8))


def _rel_db(a, b) -> float:
    return float(20 * np.log10(max(np.linalg.norm(a - b) / np.linalg.norm(b), 1e-300)))


def _nmse_db(img, ref) -> float:
    return float(clisar.nmse(img, ref, db=True, magnitude=True, gain_correct=True))


def turntable(dev, n, repeats) -> list:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-10, 10, 200), rng.uniform(-10, 10, 200), np.zeros(200)])
    freqs = 9e9 + 2e9 * np.arange(n) / n
    prf = 100.0
    geom = clisar.turntable_poses(freqs, prf_hz=prf, n_pulses=n, rotation_rate_rad_s=0.2 / (n / prf), offsets_m=pts,
                                  warn_migration=False)
    echo = clisar.echo_from_poses(pts, np.ones(200), freqs, geom.los_m, geom.rotations, precision="double")
    mask = clisar.pulse_dropout_mask((n, n), 0.4, seed=1)[0]
    pp = n * n * int(mask.sum())  # pixels × observed pulses
    backproject_numpy(echo, mask, geom, (geom.range_axis_m[:4], geom.cross_range_axis_m[:4]))  # warm-up
    t0 = time.perf_counter()
    twin = backproject_numpy(echo, mask, geom)
    t_np = time.perf_counter() - t0
    rows = [{"case": "turntable", "size": n, "form": "exact", "engine": "numpy", "precision": "double", "min_s": t_np,
             "pixel_pulses_per_s": pp / t_np, "terms_per_s": pp * n / t_np, "error_db": None}]
    print(f"  exact, numpy twin          {t_np:8.3f} s  {pp / t_np:.3g} pixel·pulses/s", flush=True)
    ref = bpforms.backproject(echo, mask, geom, form=bpforms.Backprojection("exact"), device=dev, precision="double")
    for form, kernel, os_ in FORMS:
        bp = bpforms.Backprojection(form, os_, kernel)
        for precision in ("single", "double"):
            first, tmin, tmed, img = _common.timed(
                lambda: bpforms.backproject(echo, mask, geom, form=bp, device=dev, precision=precision), repeats)
            err = _rel_db(img, ref) if not (form == "exact" and precision == "double") else None
            rows.append({"case": "turntable", "size": n, "form": form, "kernel": kernel, "oversample": os_,
                         "engine": "opencl", "precision": precision, "first_s": first, "min_s": tmin,
                         "median_s": tmed, "pixel_pulses_per_s": pp / tmin, "x_numpy": t_np / tmin, "error_db": err,
                         "stated_error_db": float(20 * np.log10(bp.error(geom))) if bp.error(geom) > 0 else None})
            what = form if form == "exact" else f"{form} {kernel} ×{os_:g}"
            print(f"  {what:<26} {precision:<6} {tmin:8.3f} s  {pp / tmin:.3g} pixel·pulses/s  "
                  f"error {err if err is None else round(err, 1)} dB", flush=True)
    return rows


def _preset(name, missing=0.0):
    from clisar.pipeline import simulate
    from clisar.scene import preset_scene

    scene = preset_scene(name).replace(**{"aperture.missing_fraction": missing})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", clisar.MigrationWarning)
        return simulate(scene)


def presets(dev) -> list:
    rows = []
    for name in ("ku", "w"):
        sim = _preset(name)
        g = sim.geometry
        full = np.ones(sim.mask.shape, bool)
        stride = 16 if name == "w" else 1
        sub = (g.range_axis_m[::stride], g.cross_range_axis_m[::stride])
        t0 = time.perf_counter()
        ref = clisar.reconstruct(sim.clean, full, method="rd", formation="backprojection", geometry=g, device=dev,
                                 grid_m=sub, backprojection="exact").image
        t_ref = time.perf_counter() - t0
        npulses = g.los_m.shape[0]
        rows.append({"case": "preset", "preset": name, "form": "exact", "grid": [sub[0].size, sub[1].size],
                     "s": t_ref, "pixel_pulses_per_s": sub[0].size * sub[1].size * npulses / t_ref,
                     "nmse_vs_exact_db": None})
        print(f"  preset {name} exact on {sub[0].size}² {t_ref:8.2f} s", flush=True)
        for form in ("interpolated", "factorized"):
            fn = lambda: clisar.reconstruct(sim.clean, full, method="rd", formation="backprojection", geometry=g,  # noqa: E731
                                            device=dev, backprojection=form).image
            fn()  # first call: programs, plans
            t0 = time.perf_counter()
            img = fn()
            sec = time.perf_counter() - t0
            nm = _nmse_db(img[::stride, ::stride], ref)
            err = _rel_db(img[::stride, ::stride], ref)
            rows.append({"case": "preset", "preset": name, "form": form, "grid": list(img.shape), "s": sec,
                         "pixel_pulses_per_s": img.size * npulses / sec, "nmse_vs_exact_db": nm, "error_db": err})
            print(f"  preset {name} {form:<13} {img.shape[0]}² {sec:8.2f} s  {img.size * npulses / sec:.3g} "
                  f"pixel·pulses/s  NMSE vs exact {nm:.1f} dB (complex {err:.1f} dB)", flush=True)
    return rows


def fista(dev) -> list:
    sim = _preset("ku", missing=0.6)
    g = sim.geometry
    ref = clisar.reconstruct(sim.clean, np.ones(sim.mask.shape, bool), method="rd", formation="backprojection",
                             geometry=g, device=dev, backprojection="exact").image
    rows = []
    for form in ("interpolated", "exact"):
        t0 = time.perf_counter()
        res = clisar.reconstruct(sim.noisy, sim.mask, method="fista", formation="backprojection", geometry=g,
                                 device=dev, backprojection=form)
        sec = time.perf_counter() - t0
        nm = _nmse_db(res.image, ref)
        rows.append({"case": "fista", "preset": "ku", "form": form, "s": sec, "setup_s": res.setup_s,
                     "iterations": res.iterations, "converged": res.converged, "nmse_vs_full_exact_db": nm})
        print(f"  fista ku, {form:<13} adjoint {sec:8.2f} s  {res.iterations} its  NMSE vs full-aperture exact "
              f"{nm:.2f} dB", flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args(argv)
    cases = [c for c in args.cases.split(",") if c]
    bad = [c for c in cases if c not in CASES]
    if bad:
        ap.error(f"--cases: unknown {bad[0]!r} (expected some of {', '.join(CASES)})")
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    meta["case"] = {"size": args.size, "repeats": args.repeats, "cases": cases}
    rows = []
    if "turntable" in cases:
        rows += turntable(dev, args.size, args.repeats)
    if "presets" in cases:
        rows += presets(dev)
    if "fista" in cases:
        rows += fista(dev)
    text = _markdown(meta, rows, args)
    js, mdp = _common.write("backprojection", dev, _common.jsonable(meta), _common.jsonable(rows), text)
    print(text)
    print(f"wrote {js} and {mdp}")
    return 0


def _f(v, fmt):
    return "–" if v is None else format(v, fmt)


def _markdown(meta, rows, args) -> str:
    md = ["# Back-projection benchmark: exact, interpolated and factorized forms\n",
          f"- device: {meta['device']} [{meta['device_type']}], {meta['platform']} ({meta['platform_version']})",
          f"- machine: {meta['machine']}; commit {meta['git_commit']}, {meta['date_utc']}",
          "- rates in pixel·pulses/s (observed pulses); errors: ‖image − exact‖/‖exact‖ in dB (complex), against "
          "the exact form in double precision; stated: the form's stated bound. Shared, noisy machine.\n"]
    tt = [r for r in rows if r["case"] == "turntable"]
    if tt:
        md += [f"## Turntable, {args.size}² grid, {args.size} frequencies, 60 % of the pulses "
               f"(device: min of {args.repeats} after a first call)\n",
               "| form | kernel × oversampling | engine | precision | min s | pixel·pulses/s | × NumPy exact | "
               "error dB | stated dB |", "|---|---|---|---|---:|---:|---:|---:|---:|"]
        for r in tt:
            kern = "–" if r["form"] == "exact" else f"{r['kernel']} ×{r['oversample']:g}"
            md.append(f"| {r['form']} | {kern} | {r['engine']} | {r['precision']} | {r['min_s']:.3f} | "
                      f"{r['pixel_pulses_per_s']:.3g} | {r.get('x_numpy', 1.0):.1f} | {_f(r['error_db'], '.1f')} | "
                      f"{_f(r.get('stated_error_db'), '.1f')} |")
    pr = [r for r in rows if r["case"] == "preset"]
    if pr:
        md += ["\n## Presets on the ISS pass, full aperture, noise-free, end to end (`clisar.reconstruct`, method rd)\n",
               "W band: the exact form on every 16th row and column (64²), the fast forms compared there.\n",
               "| preset | form | grid | s | pixel·pulses/s | NMSE vs exact dB | error dB |", "|---|---|---|---:|---:|---:|---:|"]
        md += [f"| {r['preset']} | {r['form']} | {r['grid'][0]}² | {r['s']:.2f} | {r['pixel_pulses_per_s']:.3g} | "
               f"{_f(r['nmse_vs_exact_db'], '.1f')} | {_f(r.get('error_db'), '.1f')} |" for r in pr]
    fr = [r for r in rows if r["case"] == "fista"]
    if fr:
        md += ["\n## FISTA on the exact model, ku preset, 60 % missing pulses, Class A −10 dB\n",
               "| adjoint | s | setup s | iterations | converged | NMSE vs full-aperture exact dB |",
               "|---|---:|---:|---:|---|---:|"]
        md += [f"| {r['form']} | {r['s']:.1f} | {r['setup_s']:.1f} | {r['iterations']} | {r['converged']} | "
               f"{r['nmse_vs_full_exact_db']:.2f} |" for r in fr]
        by = {r["form"]: r for r in fr}
        if len(by) == 2:
            md.append(f"\nSpeed-up of the interpolated adjoint: {by['exact']['s'] / by['interpolated']['s']:.1f}×, "
                      f"NMSE {by['interpolated']['nmse_vs_full_exact_db'] - by['exact']['nmse_vs_full_exact_db']:+.2f} dB.")
    return "\n".join(md) + "\n"


if __name__ == "__main__":
    sys.exit(main())
