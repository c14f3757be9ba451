"""Target benchmark: scatterer extraction and occlusion (ray casting) time, each next to its error.

    python bench/target.py [--pulses N] [--sweep-deg D] [--repeats R] [--quick]

Meshes: the built-in satellite (~3k faces), a UV sphere of ~100k faces (convex: occlusion
equals the back-face test, so every ray is wasted work) and a torus of 100k faces (self-shadowing).

Extraction: every mode at the default spacing (0.075 m, half of 0.15 m range resolution), with
silhouettes from three aspects for the smooth meshes (they have no sharp edge). The error column
is the check each mode must meet: the represented area against the mesh area (vertices, facets,
surface) or the largest sample gap over the spacing (edges, ≤ 1).

Occlusion: N pulses over a D° turn about the body z axis seen from 30° elevation. The reference
is the exact per-pulse answer (``aspect_step_deg=0``) from the fastest backend; each row gives
the time, the rays cast and the fraction of the N × K visibilities that differ from the
reference (and that fraction among the scatterers the reference shadows). BVH / r-tree builds
are timed separately (first call on a fresh target). Ray casting runs on the host CPU.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar.target import (  # noqa: E402
    Target,
    aspect_groups,
    available_ray_backends,
    backface_visible,
    extract_scatterers,
    occlusion_visible,
    radar_directions_body,
)


def meshes(quick: bool):
    yield "builtin satellite", Target.builtin(), "edges", {}
    c = 80 if quick else 160
    yield "uv sphere r=5 m", Target.from_mesh(trimesh.creation.uv_sphere(radius=5.0, count=[c, c]), name="sphere"), "surface", {"density_per_m2": 16.0}
    maj, mnr = (100, 50) if quick else (400, 125)
    yield "torus R=5 m r=1.5 m", Target.from_mesh(trimesh.creation.torus(major_radius=5.0, minor_radius=1.5, major_sections=maj,
                                                                          minor_sections=mnr), name="torus"), "surface", {"density_per_m2": 40.0}


def poses(n: int, sweep_deg: float):
    az = np.radians(20.0 + np.linspace(0.0, sweep_deg, n))
    el = np.radians(30.0)
    u = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.full(n, np.sin(el))])
    rot = np.tile(np.eye(3), (n, 1, 1))
    return -8.0e5 * u, rot


def rays_cast(s, los, rot, step):
    """Rays occlusion_visible casts: per aspect, the scatterers some pulse of it sees face-on."""
    anchors, assign = aspect_groups(los, rot, step)
    if s.normal_kind != "face":
        return anchors.size, anchors.size * len(s)
    bf = backface_visible(s.offsets_m, s.normals, los, rot)
    total = sum(int(bf[assign == a].any(axis=0).sum()) for a in range(anchors.size))
    return anchors.size, total


def best(fn, repeats):
    times, out = [], None
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.min(times)), float(np.median(times)), out


def extraction_rows(name, target, repeats):
    rows = []
    dirs = radar_directions_body(*poses(3, 90.0))
    area = float(target.mesh.area)
    for mode in ("vertices", "edges", "surface", "facets"):
        kw = {"silhouette_dirs": dirs} if mode == "edges" else {}
        t_min, t_med, s = best(lambda: extract_scatterers(target, mode, amplitude="area", **kw), repeats)
        if mode == "edges":
            err, what = float((s.area_m2 / s.spacing_m).max() / s.spacing_m), "max gap / spacing"
        else:
            err, what = abs(float(s.area_m2.sum()) - area) / area, "abs(Σ area − A) / A"
        rows.append(dict(kind="extract", mesh=name, faces=len(target.mesh.faces), mode=mode, K=len(s), min_s=t_min,
                         median_s=t_med, error=err, error_kind=what))
    return rows


#: rays × faces above which the triangle backend (no embree) does not compute the exact reference:
#: the built-in satellite (~1.5e9, about a minute) runs, the 100k-face meshes (~1e11, hours) do not
TRIANGLE_REFERENCE_MAX = 1e10


def occlusion_rows(name, target, mode, kw, n, sweep, repeats, steps):
    los, rot = poses(n, sweep)
    s = extract_scatterers(target, mode, **kw)
    backends = available_ray_backends()
    ref_backend = backends[0]
    if ref_backend == "triangle" and len(s) * n * len(target.mesh.faces) > TRIANGLE_REFERENCE_MAX:
        # without embree the exact reference alone would take hours here (~1e3 rays/s on 100k faces)
        print(f"  {name}: occlusion skipped (no embree; the triangle backend's exact reference casts {len(s) * n} rays "
              f"on {len(target.mesh.faces)} faces)", flush=True)
        return [dict(kind="occlusion_skipped", mesh=name, faces=len(target.mesh.faces), K=len(s), backend=ref_backend,
                     reference_rays=len(s) * n)]
    fresh = Target.from_mesh(target.mesh, origin="file", name="fresh")
    t0 = time.perf_counter()
    ref = occlusion_visible(fresh, s, los, rot, aspect_step_deg=0.0, backend=ref_backend)
    t_ref = time.perf_counter() - t0
    shadowed = ~ref
    rows = [dict(kind="occlusion", mesh=name, faces=len(target.mesh.faces), mode=mode, K=len(s), backend=ref_backend,
                 step_deg=0.0, aspects=n, rays=None, first_s=t_ref, min_s=None, median_s=None, mismatch=0.0,
                 mismatch_shadowed=0.0, note="reference (first call, includes the BVH build)")]
    for backend in backends:
        fresh = Target.from_mesh(target.mesh, origin="file", name="fresh")
        one = Target.from_mesh(trimesh.creation.box(), name="tiny")
        t0 = time.perf_counter()
        occlusion_visible(fresh, extract_scatterers(one, "facets"), los[:1], rot[:1], aspect_step_deg=0.0, backend=backend)
        build = time.perf_counter() - t0
        for step in steps:
            if backend == "triangle" and step < 0.5 and len(s) * n > 2e5:
                continue  # minutes on 2 cores; the trend is clear from the larger steps
            reps = repeats if backend == "embree" else 1
            t_min, t_med, m = best(lambda: occlusion_visible(fresh, s, los, rot, aspect_step_deg=step, backend=backend), reps)
            n_aspects, n_rays = rays_cast(s, los, rot, step)
            diff = m != ref
            rows.append(dict(kind="occlusion", mesh=name, faces=len(target.mesh.faces), mode=mode, K=len(s), backend=backend,
                             step_deg=step, aspects=int(n_aspects), rays=int(n_rays), first_s=None,
                             build_s=build, min_s=t_min, median_s=t_med, mismatch=float(diff.mean()),
                             mismatch_shadowed=float(diff[shadowed].mean()) if shadowed.any() else 0.0,
                             shadowed_fraction=float(shadowed.mean())))
    return rows


def markdown(meta, rows, args) -> str:
    pk = meta["packages"]
    lines = ["# Target benchmark: scatterer extraction and occlusion", "",
             f"- machine: {meta['machine']}; python {meta['python']}; " + ", ".join(f"{k} {v}" for k, v in pk.items() if v),
             f"- OpenCL device present (not used: extraction and ray casting run on the host): {meta['device']} ({meta['platform_version']})",
             f"- commit {meta['git_commit']}, {meta['date_utc']}",
             f"- occlusion case: N = {args.pulses} pulses over {args.sweep_deg}° of azimuth at 30° elevation; reference = exact "
             f"per-pulse occlusion (step 0) from the first backend listed; mismatch = fraction of N × K visibilities that differ",
             "- the machine is shared with other jobs: times are noisy (min of repeats shown)", "",
             "## Extraction", "",
             "| mesh | faces | mode | K | min ms | median ms | error | error is |", "|---|---:|---|---:|---:|---:|---:|---|"]
    for r in rows:
        if r["kind"] == "extract":
            lines.append(f"| {r['mesh']} | {r['faces']} | {r['mode']} | {r['K']} | {1e3 * r['min_s']:.1f} | {1e3 * r['median_s']:.1f} | "
                         f"{r['error']:.2g} | {r['error_kind']} |")
    lines += ["", "## Occlusion", "",
              "| mesh | faces | K | backend | step ° | aspects | rays | build s | min s | rays/s | mismatch | mismatch among shadowed |",
              "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if r["kind"] == "occlusion_skipped":
            lines.append(f"| {r['mesh']} | {r['faces']} | {r['K']} | {r['backend']} | skipped: no embree, the exact reference "
                         f"({r['reference_rays']} rays) would take hours | | | | | | | |")
        if r["kind"] != "occlusion":
            continue
        if r["min_s"] is None:
            lines.append(f"| {r['mesh']} | {r['faces']} | {r['K']} | {r['backend']} | 0 (ref) | {r['aspects']} | – | – | "
                         f"{r['first_s']:.3f} | – | 0 | 0 |")
            continue
        rps = r["rays"] / r["min_s"] if r["min_s"] > 0 else float("nan")
        lines.append(f"| {r['mesh']} | {r['faces']} | {r['K']} | {r['backend']} | {r['step_deg']:g} | {r['aspects']} | {r['rays']} | "
                     f"{r['build_s']:.3f} | {r['min_s']:.3f} | {rps:.3g} | {r['mismatch']:.2e} | {r['mismatch_shadowed']:.2e} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pulses", type=int, default=256)
    ap.add_argument("--sweep-deg", type=float, default=4.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="small meshes and few pulses (a smoke run; results not written)")
    args = ap.parse_args(argv)
    if args.quick:
        args.pulses = min(args.pulses, 32)
    if not available_ray_backends():
        print("no ray backend: install rtree (and optionally embreex)")
        return 1
    dev = clisar.get_device()
    meta = _common.provenance(dev)
    for pkg in ("rtree", "embreex"):
        try:
            meta["packages"][pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            meta["packages"][pkg] = None
    meta["case"] = dict(pulses=args.pulses, sweep_deg=args.sweep_deg, repeats=args.repeats, backends=list(available_ray_backends()))
    steps = (0.0, 0.25, 0.5, 1.0, 2.0)
    rows = []
    for name, target, mode, kw in meshes(args.quick):
        print(f"{name}: {len(target.mesh.faces)} faces", flush=True)
        rows += extraction_rows(name, target, args.repeats)
        rows += occlusion_rows(name, target, mode, kw, args.pulses, args.sweep_deg, args.repeats, steps)
    md = markdown(meta, rows, args)
    print(md)
    if not args.quick:
        js, mdp = _common.write("target", dev, meta, rows, md)
        print(f"wrote {js} and {mdp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
