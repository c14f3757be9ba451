"""Image formation benchmark: error against run time for range-Doppler, polar format and
back-projection (the reference), on a wide-angle turntable, the radar presets on the ISS pass,
sparse imaging on each model, and the crossover where polar beats range-Doppler.

    python bench/polar.py [--device SEL] [--quick] [--skip-w-bp]

Cases:

* ``corners``: turntable, 10 GHz, 2 GHz, 0.2 rad, 384 × 384 samples, points at the centre and at
  (±12 m, ±12 m): each formation's time, worst corner peak against the centre's, and error
  against back-projection.
* ``preset``: the built-in satellite on the default ISS pass with the x, ku and w presets, full
  aperture, noise-free: time, entropy and the magnitude NMSE against the back-projection image
  (gain-corrected). W-band back-projection is ~1e12 terms (minutes; ``--skip-w-bp`` leaves it
  out and the W rows then compare with nothing).
* ``sparse``: the same presets at 60 % missing pulses with the scene's Class A noise (−10 dB):
  iadmm on the range-Doppler model against iadmm on the polar model, NMSE against the full
  aperture back-projection image, iterations and time.
* ``exact``: sparse imaging on the three models (96² turntable, 1 GHz, 0.1 rad, ~4 range cells of
  migration, half the pulses, noise): fista and iadmm on the DFT and polar models, fista on the
  exact model; NMSE against the truth map, corners against the centre, time.
* ``farfield``: polar format against back-projection on the corner turntable at 1e9 m and
  1000 km, and the device polar image against its NumPy twin (single, double).
* ``crossover``: turntable, 10 GHz, 200 random points within ±7 m, square cells, bandwidth
  0.1–1.6 GHz (migration 0.3–6 cells): the NMSE of the RD and polar images against
  back-projection against migration.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402


def _nmse_db(img, ref) -> float:
    return float(clisar.nmse(img, ref, db=True, magnitude=True, gain_correct=True))


def _timed(fn):
    fn()  # warm: kernel builds, FFT plans
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def _turntable(points, m, *, f0_hz, bandwidth_hz, angle_rad, prf_hz=100.0, n=None, range_m=1e6):
    n = m if n is None else n
    freqs = f0_hz - 0.5 * bandwidth_hz + bandwidth_hz * np.arange(m) / m
    geom = clisar.turntable_poses(freqs, prf_hz=prf_hz, n_pulses=n, rotation_rate_rad_s=angle_rad / (n / prf_hz),
                                  offsets_m=points, warn_migration=False, range_m=range_m)
    echo = clisar.echo_from_poses(points, np.ones(len(points)), freqs, geom.los_m, geom.rotations, precision="double")
    return geom, echo


def _formations(echo, mask, geom, dev, skip_bp=False):
    """{formation: (seconds, image)} for rd, polar and back-projection (method rd)."""
    out = {}
    for form in ("rd", "polar") + (() if skip_bp else ("backprojection",)):
        fn = lambda: clisar.reconstruct(echo, mask, method="rd", formation=form, geometry=geom, device=dev).image  # noqa: E731
        out[form] = _timed(fn) if form != "backprojection" else _once(fn)
    return out


def _once(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


CORNERS = np.array([[0.0, 0.0, 0.0], [12.0, 12.0, 0.0], [-12.0, 12.0, 0.0], [12.0, -12.0, 0.0], [-12.0, -12.0, 0.0]])


def corners(dev) -> list:
    geom, echo = _turntable(CORNERS, 384, f0_hz=10e9, bandwidth_hz=2e9, angle_rad=0.2)
    full = np.ones(echo.shape[1], bool)
    res = _formations(echo, full, geom, dev)
    ref = res["backprojection"][1]
    rows = []
    for form, (sec, img) in res.items():
        a = np.abs(img)
        peaks = []
        for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
            i = int(np.argmin(np.abs(geom.range_axis_m - r0)))
            j = int(np.argmin(np.abs(geom.cross_range_axis_m - x0)))
            peaks.append(a[max(i - 3, 0):i + 4, max(j - 3, 0):j + 4].max())
        worst = float(20 * np.log10(min(peaks[1:]) / peaks[0]))
        rows.append({"case": "corners", "formation": form, "s": sec, "worst_corner_db": worst,
                     "nmse_vs_bp_db": _nmse_db(img, ref) if form != "backprojection" else -math.inf})
        print(f"  corners {form:<15} {sec:8.3f} s  worst corner {worst:6.2f} dB", flush=True)
    return rows


def farfield(dev) -> list:
    """Polar format against back-projection on the corner turntable at 1e9 m (the plane wave
    holds: what is left is the NUFFT's error) and at 1000 km (the wavefront curvature polar format
    drops), both in double on every second pixel; and the device polar image against its NumPy
    twin (the direct sum) on a small turntable, single and double, full aperture and 60 % of the
    pulses kept."""
    from clisar.imaging.backprojection import backproject_device
    from clisar.imaging.polar import polar_device, polar_numpy

    rows = []
    for range_m in (1e9, 1e6):
        geom, echo = _turntable(CORNERS, 384, f0_hz=10e9, bandwidth_hz=2e9, angle_rad=0.2, range_m=range_m)
        full = np.ones(echo.shape[1], bool)
        grid = (geom.range_axis_m[::2], geom.cross_range_axis_m[::2])
        pol = polar_device(echo, full, geom, grid, device=dev, precision="double")
        bp = backproject_device(echo, full, geom, grid, device=dev, precision="double")
        rel = float(np.linalg.norm(pol - bp) / np.linalg.norm(bp))
        rows.append({"case": "farfield", "what": "polar vs back-projection", "range_m": range_m, "precision": "double",
                     "grid": [len(grid[0]), len(grid[1])], "rel_error": rel})
        print(f"  far field {range_m:.0e} m: polar vs back-projection {rel:.2g} relative", flush=True)
    pts = np.array([[0.0, 0.0, 0.0], [3.0, 1.5, 0.0], [-2.1, -2.7, 0.0], [4.2, -3.3, 0.5]])
    geom, echo = _turntable(pts, 48, n=40, f0_hz=10e9, bandwidth_hz=0.4e9, angle_rad=np.deg2rad(2.0) * 2.0, prf_hz=20.0)
    masks = {"full aperture": np.ones(echo.shape[1], bool),
             "60 % of pulses": np.random.default_rng(3).random(echo.shape[1]) > 0.4}
    for label, mask in masks.items():
        want = polar_numpy(echo, mask, geom)
        for precision in ("single", "double"):
            got = polar_device(echo, mask, geom, device=dev, precision=precision)
            rel = float(np.linalg.norm(got - want) / np.linalg.norm(want))
            rows.append({"case": "farfield", "what": f"device vs NumPy twin, {label}", "range_m": 1e6,
                         "precision": precision, "grid": list(got.shape), "rel_error": rel})
            print(f"  polar device vs NumPy twin, {label}, {precision}: {rel:.2g} relative", flush=True)
    return rows


def exact(dev) -> list:
    """Sparse imaging on the three models: a 96² turntable at 10 GHz, 1 GHz, 0.1 rad, points 7 m
    from the centre (~4 range cells of migration), half the pulses dropped, complex Gaussian
    noise; fista and iadmm on the DFT (rd) and polar models, fista on the exact model (echo
    engine and back-projection): NMSE against the truth map, the corners' peaks against the
    centre's, iterations and time."""
    pts = np.array([[0, 0, 0], [5.5, 5.0, 0], [-5.0, 5.5, 0], [5.0, -5.5, 0], [-5.5, -5.0, 0], [2.0, -1.0, 0]], float)
    m = 96
    geom, echo = _turntable(pts, m, f0_hz=10e9, bandwidth_hz=1e9, angle_rad=0.1, prf_hz=50.0)
    mask = clisar.pulse_dropout_mask((m, m), 0.5, seed=2)[0]
    rng = np.random.default_rng(1)
    noisy = np.where(mask, echo + 0.3 * (rng.standard_normal(echo.shape) + 1j * rng.standard_normal(echo.shape)), 0)
    truth = np.zeros((m, m))
    for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
        truth[np.argmin(abs(geom.range_axis_m - r0)), np.argmin(abs(geom.cross_range_axis_m - x0))] += 1
    rows = []
    for method, form in (("fista", "rd"), ("fista", "polar"), ("fista", "backprojection"), ("iadmm", "rd"),
                         ("iadmm", "polar")):
        fn = lambda: clisar.reconstruct(noisy, mask, method=method, formation=form, geometry=geom, device=dev)  # noqa: E731
        sec, res = _timed(fn)
        a = np.abs(res.image)
        peaks = []
        for r0, x0 in zip(geom.scatterer_range_m, geom.scatterer_cross_range_m):
            i, j = np.argmin(abs(res.range_axis_m - r0)), np.argmin(abs(res.cross_range_axis_m - x0))
            peaks.append(a[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2].max())
        cdb = 20 * np.log10(np.array(peaks[1:5]) / peaks[0])
        nm = float(clisar.nmse(res.image, truth, db=True, magnitude=True, gain_correct=True))
        rows.append({"case": "exact", "method": method, "formation": form, "s": sec, "iterations": res.iterations,
                     "converged": res.converged, "nmse_truth_db": nm, "corners_min_db": float(cdb.min()),
                     "corners_max_db": float(cdb.max())})
        print(f"  exact {method} on {form:<15} {sec:8.2f} s  {res.iterations} its  NMSE vs truth {nm:.2f} dB  "
              f"corners {cdb.min():.1f} … {cdb.max():.1f} dB", flush=True)
    return rows


def _preset(name, dev, missing=0.0):
    from clisar.pipeline import simulate
    from clisar.scene import preset_scene

    scene = preset_scene(name).replace(**{"aperture.missing_fraction": missing})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", clisar.MigrationWarning)
        return simulate(scene, device=dev)


def presets(dev, names, skip_w_bp) -> tuple[list, dict]:
    rows, refs = [], {}
    for name in names:
        sim = _preset(name, dev, missing=0.6)
        g = sim.geometry
        full = np.ones(sim.mask.shape, bool)
        res = _formations(sim.clean, full, g, dev, skip_bp=(name == "w" and skip_w_bp))
        ref = res.get("backprojection", (None, None))[1]
        refs[name] = (sim, ref)
        for form, (sec, img) in res.items():
            nm = _nmse_db(img, ref) if ref is not None and form != "backprojection" else None
            rows.append({"case": "preset", "preset": name, "formation": form, "shape": list(img.shape), "s": sec,
                         "entropy": float(clisar.entropy(img)), "nmse_vs_bp_db": nm,
                         "migration_range_cells": g.migration.range_cells})
            print(f"  preset {name:<3} {form:<15} {sec:8.3f} s  entropy {clisar.entropy(img):.4f}  "
                  f"nmse vs bp {nm if nm is None else round(nm, 2)}", flush=True)
    return rows, refs


def sparse(dev, refs) -> list:
    rows = []
    for name, (sim, ref) in refs.items():
        for form in ("rd", "polar"):
            t0 = time.perf_counter()
            res = clisar.reconstruct(sim.noisy, sim.mask, method="iadmm", formation=form, geometry=sim.geometry,
                                     device=dev)
            sec = time.perf_counter() - t0
            nm = _nmse_db(res.image, ref) if ref is not None else None
            rows.append({"case": "sparse", "preset": name, "formation": form, "method": "iadmm", "s": sec,
                         "setup_s": res.setup_s, "iterations": res.iterations, "converged": res.converged,
                         "nmse_vs_bp_db": nm, "entropy": float(clisar.entropy(res.image))})
            print(f"  sparse {name:<3} iadmm on {form:<6} {sec:8.2f} s  {res.iterations} its  nmse vs bp "
                  f"{nm if nm is None else round(nm, 2)}", flush=True)
    return rows


def crossover(dev, bandwidths) -> list:
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-7, 7, 200), rng.uniform(-7, 7, 200), np.zeros(200)])
    rows = []
    for bw in bandwidths:
        cell = clisar.C_M_S / (2 * bw)
        m = max(32, int(2 ** math.ceil(math.log2(20.0 / cell))))  # a window of at least 20 m
        lam = clisar.C_M_S / 10e9
        geom, echo = _turntable(pts, m, f0_hz=10e9, bandwidth_hz=bw, angle_rad=lam / (2 * cell))
        mig = geom.predict_migration(pts, warn=False).range_cells
        res = _formations(echo, np.ones(m, bool), geom, dev)
        ref = res["backprojection"][1]
        row = {"case": "crossover", "bandwidth_hz": bw, "size": m, "migration_range_cells": mig}
        for form in ("rd", "polar", "backprojection"):
            row[f"{form}_s"] = res[form][0]
        row["rd_nmse_vs_bp_db"] = _nmse_db(res["rd"][1], ref)
        row["polar_nmse_vs_bp_db"] = _nmse_db(res["polar"][1], ref)
        rows.append(row)
        print(f"  crossover {bw / 1e9:4.2f} GHz  {m}²  migration {mig:5.2f} cells  rd {row['rd_nmse_vs_bp_db']:7.2f} dB  "
              f"polar {row['polar_nmse_vs_bp_db']:7.2f} dB", flush=True)
    return rows


def _fmt(v, nd=2):
    return "–" if v is None else (f"{v:.{nd}f}" if math.isfinite(v) else "ref")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--quick", action="store_true", help="the x and ku presets and three bandwidths only")
    ap.add_argument("--skip-w-bp", action="store_true", help="no W-band back-projection reference (minutes)")
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    names = ("x", "ku") if args.quick else ("x", "ku", "w")
    bands = (0.1e9, 0.4e9, 1.6e9) if args.quick else (0.1e9, 0.2e9, 0.4e9, 0.8e9, 1.6e9)
    rows = corners(dev)
    prow, refs = presets(dev, names, args.skip_w_bp)
    rows += prow
    rows += sparse(dev, refs)
    rows += exact(dev)
    rows += farfield(dev)
    rows += crossover(dev, bands)
    md = ["# Image formation benchmark: range-Doppler, polar format, back-projection\n",
          *_common.provenance_lines(meta),
          "- times: the second call (the first builds kernels and FFT plans), back-projection once; NMSE: "
          "magnitude, gain-corrected, against the back-projection image of the same data (the exact model). "
          "Shared, noisy machine.\n",
          "## Wide-angle turntable (10 GHz, 2 GHz, 0.2 rad, 384², corners at ±12 m)\n",
          "| formation | s | worst corner vs centre dB | NMSE vs BP dB |", "|---|---:|---:|---:|"]
    md += [f"| {r['formation']} | {r['s']:.3f} | {r['worst_corner_db']:.2f} | {_fmt(r['nmse_vs_bp_db'])} |"
           for r in rows if r["case"] == "corners"]
    md += ["\n## Presets on the ISS pass, full aperture, noise-free\n",
           "| preset | grid | migration (range cells) | formation | s | entropy | NMSE vs BP dB |",
           "|---|---|---:|---|---:|---:|---:|"]
    md += [f"| {r['preset']} | {r['shape'][0]}² | {r['migration_range_cells']:.1f} | {r['formation']} | {r['s']:.3f} | "
           f"{r['entropy']:.4f} | {_fmt(r['nmse_vs_bp_db'] if r['formation'] != 'backprojection' else -math.inf)} |"
           for r in rows if r["case"] == "preset"]
    md += ["\n## Sparse imaging at 60 % missing pulses, Class A −10 dB (iadmm, l2)\n",
           "| preset | model | s | setup s | iterations | NMSE vs full-aperture BP dB |", "|---|---|---:|---:|---:|---:|"]
    md += [f"| {r['preset']} | {r['formation']} | {r['s']:.2f} | {r['setup_s']:.2f} | {r['iterations']} | "
           f"{_fmt(r['nmse_vs_bp_db'])} |" for r in rows if r["case"] == "sparse"]
    md += ["\n## Sparse imaging on the DFT, polar and exact models: 96² turntable, 10 GHz, 1 GHz, 0.1 rad, "
           "points 7 m out (~4 range cells), half the pulses, noise\n",
           "| method | model | s | iterations | NMSE vs truth dB | corners vs centre dB |", "|---|---|---:|---:|---:|---|"]
    md += [f"| {r['method']} | {r['formation']} | {r['s']:.2f} | {r['iterations']} | {r['nmse_truth_db']:.2f} | "
           f"{r['corners_min_db']:.1f} to {r['corners_max_db']:.1f} |" for r in rows if r["case"] == "exact"]
    md += ["\n## Polar format against back-projection (corner turntable, every second pixel, double) and its NumPy twin\n",
           "| comparison | range m | precision | grid | relative error |", "|---|---:|---|---|---:|"]
    md += [f"| {r['what']} | {r['range_m']:.0e} | {r['precision']} | {r['grid'][0]} × {r['grid'][1]} | {r['rel_error']:.2g} |"
           for r in rows if r["case"] == "farfield"]
    md += ["\n## Crossover: 200 points within ±7 m, 10 GHz, square cells\n",
           "| bandwidth GHz | grid | migration (range cells) | RD NMSE vs BP dB | polar NMSE vs BP dB | RD s | polar s | BP s |",
           "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    md += [f"| {r['bandwidth_hz'] / 1e9:.1f} | {r['size']}² | {r['migration_range_cells']:.2f} | "
           f"{r['rd_nmse_vs_bp_db']:.2f} | {r['polar_nmse_vs_bp_db']:.2f} | {r['rd_s']:.4f} | {r['polar_s']:.4f} | "
           f"{r['backprojection_s']:.3f} |" for r in rows if r["case"] == "crossover"]
    return _common.publish("polar", dev, _common.jsonable(meta), _common.jsonable(rows), "\n".join(md) + "\n")


if __name__ == "__main__":
    sys.exit(main())
