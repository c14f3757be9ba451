"""Physical-optics benchmark: facet amplitudes per second on the device and with the NumPy twin,
each next to its error, and the RCS of canonical shapes against their closed forms.

    python bench/optics.py [--device SEL] [--repeats R] [--quick]

Amplitudes: the built-in satellite's facets (every one, lit or not) × N pulses over a 2° turn seen
from 30° elevation, at the 10 GHz band centre; the error is the relative L2 difference from the
complex128 NumPy twin. One amplitude per (pulse, facet) serves every frequency of a burst, so
facets × pulses per second is also facets × pulses × frequencies / M per second.

RCS (NumPy twin, one frequency): a 1 m² square plate at normal incidence (4πA²/λ², and its first
sidelobe's angle against the sinc² position), a sphere of radius 1 m of 20 480 facets (πa²,
mean over 50 random directions) and a 0.2 m × 1 m cylinder broadside (2πaL²/λ).

SBR (clisar.sbr): rays per second of the device tracer on the built-in satellite (one aspect, rays
of the silhouette grid at 2 GHz and 10 rays per wavelength, 1 GHz and 5 with ``--quick`` — the
10 GHz grid is 2·10⁷ rays — up to 3 bounces, and first hits only), of its brute-force NumPy twin
on a coarse grid, and first hits per second of trimesh's ray casters on the same rays (Embree
where embreex is installed, else "not installed"; rtree's triangle caster on 20 000 of them);
then a plate, a dihedral and both trihedrals at boresight at 10 GHz against their closed forms.
``--sbr-only`` runs this section alone (written as ``optics-sbr-*``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.optics import facet_amplitudes, physical_optics_rcs  # noqa: E402
from clisar.sbr import sbr_rcs, trace_rays  # noqa: E402

C = 299792458.0
F_HZ = 1.0e10
LAM = C / F_HZ


def _los(n: int) -> np.ndarray:
    az = np.radians(20.0 + np.linspace(0.0, 2.0, n))
    el = np.radians(30.0)
    return -np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full(n, np.sin(el))])


def amplitude_rows(dev, pulses, repeats):
    body = clisar.Target.builtin()
    k = len(body.mesh.faces)
    rows = []
    for n in pulses:
        los = _los(n)
        ref = facet_amplitudes(body, None, los, LAM, method="numpy")
        first, t_min, t_med, _ = _common.timed(lambda: facet_amplitudes(body, None, los, LAM, method="numpy"), repeats)
        rows.append(dict(kind="amplitudes", engine="numpy", precision="double", facets=k, pulses=n, first_s=first,
                         min_s=t_min, median_s=t_med, rate=k * n / t_min, rel_error=0.0))
        for precision in ("single", "double"):
            if precision == "double" and not dev.fp64:
                continue
            run = lambda: facet_amplitudes(body, None, los, LAM, device=dev, precision=precision)  # noqa: E731
            first, t_min, t_med, out = _common.timed(run, repeats)
            err = float(np.linalg.norm(out - ref) / np.linalg.norm(ref))
            rows.append(dict(kind="amplitudes", engine="device", precision=precision, facets=k, pulses=n, first_s=first,
                             min_s=t_min, median_s=t_med, rate=k * n / t_min, rel_error=err))
    return rows


def _timed_rcs(target, dirs):
    t0 = time.perf_counter()
    rcs = physical_optics_rcs(target, np.array([F_HZ]), dirs)[0]
    return rcs, time.perf_counter() - t0


def rcs_rows(quick):
    rows = []
    plate = clisar.Target.from_mesh(trimesh.Trimesh(vertices=[[-.5, -.5, 0], [.5, -.5, 0], [.5, .5, 0], [-.5, .5, 0]],
                                                    faces=[[0, 1, 2], [0, 2, 3]]), origin="file")
    rcs, t = _timed_rcs(plate, np.array([[0.0, 0.0, 1.0]]))
    want = 4 * math.pi / LAM ** 2
    rows.append(dict(kind="rcs", shape="plate 1 m², normal incidence", facets=2, value_dbsm=10 * math.log10(rcs[0]),
                     theory_dbsm=10 * math.log10(want), error_db=10 * math.log10(rcs[0] / want), time_s=t))
    th = np.radians(np.linspace(0.0, 3.0, 601 if quick else 3001))
    r, t = _timed_rcs(plate, np.stack([np.sin(th), 0 * th, np.cos(th)], axis=1))
    db = 10 * np.log10(r / r[0])
    peaks = np.flatnonzero((db[1:-1] > db[:-2]) & (db[1:-1] > db[2:])) + 1
    side = float(np.degrees(th[peaks[0]]))
    theory = float(np.degrees(np.arcsin(1.4303 * LAM / 2.0)))
    rows.append(dict(kind="rcs", shape="plate, first sidelobe", facets=2, value_deg=side, theory_deg=theory,
                     error_deg=side - theory, level_db=float(db[peaks[0]]), time_s=t))
    sphere = clisar.Target.from_mesh(trimesh.creation.icosphere(subdivisions=4 if quick else 5, radius=1.0), origin="file")
    dirs = np.random.default_rng(0).standard_normal((10 if quick else 50, 3))
    r, t = _timed_rcs(sphere, dirs)
    rows.append(dict(kind="rcs", shape="sphere a = 1 m", facets=len(sphere.mesh.faces), value_dbsm=10 * math.log10(r.mean()),
                     theory_dbsm=10 * math.log10(math.pi), error_db=10 * math.log10(r.mean() / math.pi),
                     spread_db=float(np.ptp(10 * np.log10(r))), time_s=t))
    cyl = clisar.Target.from_mesh(trimesh.creation.cylinder(radius=0.2, height=1.0, sections=256), origin="file")
    r, t = _timed_rcs(cyl, np.array([[1.0, 0.0, 0.0]]))
    want = 2 * math.pi * 0.2 / LAM
    rows.append(dict(kind="rcs", shape="cylinder 0.2 m × 1 m broadside", facets=len(cyl.mesh.faces),
                     value_dbsm=10 * math.log10(r[0]), theory_dbsm=10 * math.log10(want),
                     error_db=10 * math.log10(r[0] / want), time_s=t))
    return rows


def _sheets(quads=(), tris=()):
    """Open PEC sheets: quads as two triangles each, triangles as one."""
    v, f = [], []
    for q in quads:
        f += [[len(v), len(v) + 1, len(v) + 2], [len(v), len(v) + 2, len(v) + 3]]
        v += list(q)
    for t in tris:
        f.append([len(v), len(v) + 1, len(v) + 2])
        v += list(t)
    return clisar.Target.from_mesh(trimesh.Trimesh(np.array(v, float), f, process=False), origin="file")


def _first_hits_peer(mesh, grid, backend, rays):
    """Seconds trimesh's ``backend`` caster takes for the first hits of ``grid``'s rays ``rays``
    (None: not installed)."""
    if backend == "embree":
        try:
            from trimesh.ray.ray_pyembree import RayMeshIntersector
        except ImportError:
            return None
    else:
        from trimesh.ray.ray_triangle import RayMeshIntersector
    origins = grid.origins(rays)
    dirs = np.tile(-grid.direction, (rays.size, 1))
    caster = RayMeshIntersector(mesh)
    t0 = time.perf_counter()
    caster.intersects_first(origins, dirs)
    return time.perf_counter() - t0


def _reflectors(a=0.3, b=0.45):
    """(name, target, boresight direction, closed-form RCS m²) of the canonical reflectors."""
    o = [0, 0, 0]
    return [
        ("plate 15 λ", _sheets([[o, [b, 0, 0], [b, b, 0], [0, b, 0]]]), [0, 0, 1.0], 4 * math.pi * b ** 4 / LAM ** 2),
        ("dihedral 10 λ × 15 λ", _sheets([[o, [a, 0, 0], [a, 0, b], [0, 0, b]], [o, [0, a, 0], [0, a, b], [0, 0, b]]]),
         [1, 1, 0.0], 8 * math.pi * a ** 2 * b ** 2 / LAM ** 2),
        ("square trihedral 10 λ", _sheets([[o, [a, 0, 0], [a, a, 0], [0, a, 0]], [o, [0, a, 0], [0, a, a], [0, 0, a]],
                                           [o, [0, 0, a], [a, 0, a], [a, 0, 0]]]),
         [1, 1, 1.0], 12 * math.pi * a ** 4 / LAM ** 2),
        ("triangular trihedral 15 λ", _sheets(tris=[[o, [b, 0, 0], [0, b, 0]], [o, [0, b, 0], [0, 0, b]],
                                                    [o, [0, 0, b], [b, 0, 0]]]),
         [1, 1, 1.0], 4 * math.pi * b ** 4 / (3 * LAM ** 2)),
    ]


def sbr_rows(dev, quick, repeats):
    rows = []
    sat = clisar.Target.builtin()
    d = np.array([0.3, -0.5, 0.8])
    spacing = C / 1e9 / 5 if quick else C / 2e9 / 10
    for bounces in (3, 1):
        first, t_min, _, paths = _common.timed(lambda: trace_rays(sat, d, spacing, max_bounces=bounces, device=dev),
                                               repeats)
        n = paths.grid.n_rays
        rows.append(dict(kind="sbr", engine="device", what=f"trace ≤ {bounces} bounce(s)", rays=n, hits=paths.ray.size,
                         first_s=first, min_s=t_min, rate=n / t_min))
    grid = paths.grid
    t0 = time.perf_counter()
    twin = trace_rays(sat, d, 0.15 if quick else 0.08, max_bounces=3, method="numpy")
    t = time.perf_counter() - t0
    rows.append(dict(kind="sbr", engine="numpy", what="trace ≤ 3 bounces (brute force)", rays=twin.grid.n_rays,
                     hits=twin.ray.size, first_s=t, min_s=t, rate=twin.grid.n_rays / t))
    every = np.arange(grid.n_rays)
    sample = np.sort(np.random.default_rng(0).choice(grid.n_rays, min(grid.n_rays, 20000), replace=False))
    for backend, rays in (("embree", every), ("triangle", sample)):  # rtree's caster: a sample of the rays
        t = _first_hits_peer(sat.mesh, grid, backend, rays)
        rows.append(dict(kind="sbr", engine=f"trimesh {backend}", what="first hits", rays=rays.size, hits=None,
                         first_s=t, min_s=t, rate=None if t is None else rays.size / t))
    for name, tgt, direction, want in _reflectors():
        for rpw in (5, 10):
            t0 = time.perf_counter()
            s = sbr_rcs(tgt, np.array([F_HZ]), np.array([direction]), polarization="full", rays_per_wavelength=rpw,
                        device=dev)[0, 0]
            t = time.perf_counter() - t0
            co = 10 * math.log10(abs(s[0, 0]) ** 2)
            rows.append(dict(kind="sbr-rcs", shape=name, rays_per_wavelength=rpw, value_dbsm=co,
                             theory_dbsm=10 * math.log10(want), error_db=co - 10 * math.log10(want),
                             hh_vv_deg=float(np.degrees(np.angle(s[0, 0] / s[1, 1]))),
                             cross_db=10 * math.log10(max(abs(s[1, 0]) ** 2, 1e-300)) - co, time_s=t))
    return rows


def sbr_markdown(rows) -> list:
    lines = ["", "## Shooting and bouncing rays: tracer throughput (built-in satellite, one aspect)", "",
             "| engine | what | rays | hits | first s | min s | rays/s |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        if r["kind"] != "sbr":
            continue
        if r["rate"] is None:
            lines.append(f"| {r['engine']} | {r['what']} | {r['rays']} | | | | not installed |")
            continue
        hits = "" if r["hits"] is None else r["hits"]
        lines.append(f"| {r['engine']} | {r['what']} | {r['rays']} | {hits} | {r['first_s']:.3f} | {r['min_s']:.3f} | "
                     f"{r['rate']:.3g} |")
    lines += ["", "## Shooting and bouncing rays against closed forms (10 GHz, boresight, co-polarised)", "",
              "| shape | rays/λ | SBR | theory | error | ∠HH/VV | cross − co | time s |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if r["kind"] == "sbr-rcs":
            lines.append(f"| {r['shape']} | {r['rays_per_wavelength']} | {r['value_dbsm']:.2f} dBsm | "
                         f"{r['theory_dbsm']:.2f} dBsm | {r['error_db']:+.3f} dB | {r['hh_vv_deg']:+.1f}° | "
                         f"{r['cross_db']:.0f} dB | {r['time_s']:.2f} |")
    return lines


def markdown(meta, rows) -> str:
    head = ["# Physical-optics benchmark", "", *_common.provenance_lines(meta)]
    lines = ["- amplitudes: the built-in satellite's facets × N pulses at 10 GHz; error = relative L2 against the "
             "complex128 NumPy twin; min of repeats after a first call (which includes the kernel build)", "",
             "## Facet amplitudes", "", "| engine | precision | facets | pulses | first s | min s | facets·pulses/s | rel. error |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if r["kind"] == "amplitudes":
            lines.append(f"| {r['engine']} | {r['precision']} | {r['facets']} | {r['pulses']} | {r['first_s']:.3f} | "
                         f"{r['min_s']:.4f} | {r['rate']:.3g} | {r['rel_error']:.2g} |")
    lines += ["", "## RCS against closed forms (10 GHz)", "", "| shape | facets | PO | theory | error | time s |",
              "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        if r["kind"] != "rcs":
            continue
        if "value_deg" in r:
            lines.append(f"| {r['shape']} ({r['level_db']:.2f} dB) | {r['facets']} | {r['value_deg']:.3f}° | "
                         f"{r['theory_deg']:.3f}° | {r['error_deg']:+.3f}° | {r['time_s']:.2f} |")
        else:
            extra = f" (spread {r['spread_db']:.2f} dB)" if "spread_db" in r else ""
            lines.append(f"| {r['shape']}{extra} | {r['facets']} | {r['value_dbsm']:.2f} dBsm | {r['theory_dbsm']:.2f} dBsm | "
                         f"{r['error_db']:+.2f} dB | {r['time_s']:.2f} |")
    if not any(r["kind"] in ("amplitudes", "rcs") for r in rows):  # --sbr-only
        lines = []
    if any(r["kind"].startswith("sbr") for r in rows):
        lines += sbr_markdown(rows)
    return "\n".join(head + lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer pulses and directions (a smoke run)")
    ap.add_argument("--sbr-only", action="store_true", help="only the shooting-and-bouncing-rays section")
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    meta["case"] = {"frequency_hz": F_HZ, "quick": args.quick}
    rows = []
    if not args.sbr_only:
        rows += amplitude_rows(dev, (64,) if args.quick else (256, 1024), args.repeats)
        rows += rcs_rows(args.quick)
    rows += sbr_rows(dev, args.quick, args.repeats)
    name = "optics-sbr" if args.sbr_only else "optics"
    return _common.publish(name, dev, _common.jsonable(meta), _common.jsonable(rows), markdown(meta, rows))


if __name__ == "__main__":
    sys.exit(main())
