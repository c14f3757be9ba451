"""Imaging benchmark: time per iteration, achieved GB/s and error against run time.

    python bench/imaging.py [--device SEL] [--sizes 256,512,1024,2048] [--quick]

Scene: K on-grid point targets (unit-ish amplitudes, random phases) on an S × S grid through the
unitary 2-D DFT, 30 % of the pulses observed (70 % missing), complex white noise at 30 dB per
target; λ = 0.05·max|A^H y|.

Sections (all in one run, so ratios compare like with like on the same machine):

1. ADMM / iADMM iterations at each size, complex64 and complex128, with each FFT provider, for a
   fixed number of iterations (tol = 0): ms per iteration, GB/s at the nominal fused traffic of
   152 (complex64) or 304 (complex128) bytes per pixel per iteration, NMSE reached. Peers on
   the same problem: a vectorised NumPy/SciPy ADMM (scipy.fft, all cores, same dtype) and
   pyproximal's ADMM (L2 prox with the masked FFT operator, L1 prox) where installed, both in
   the plain 2-D form. clisar is timed in the separable form this per-pulse mask allows (1-D
   FFTs over the pulses, the same iterates) and, for reference, in the 2-D form.
2. Error against run time: every method and engine at 128² and 256², run to its stopping
   rule, with NMSE (plain and gain-corrected), entropy, contrast and TBR.
3. OMP against pylops' OMP (Restriction·FFT2D operator) at equal sparsity level.

Plan creation (VkFFT kernel compilation, host FFT warm-up, kernel builds) is timed apart in
the first call of each configuration. Timings on a shared machine are noisy: treat single
numbers with care; the table reports the minimum of the repeats.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import scipy.fft as sfft

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import _common  # noqa: E402

import clisar  # noqa: E402
from clisar import metrics  # noqa: E402
from clisar.imaging import reconstruct  # noqa: E402

BYTES_PER_PIXEL = {np.complex64: 152, np.complex128: 304}
WORKERS = max(1, len(os.sched_getaffinity(0)))


def scene(size, k, *, seed=0, frac=0.3, snr_db=30.0, dtype=np.complex64):
    rng = np.random.default_rng(seed)
    truth = np.zeros((size, size), np.complex128)
    cells = rng.choice(size * size, k, replace=False)
    truth.ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
    data = np.fft.fft2(np.fft.ifftshift(truth), norm="ortho")
    # per-sample noise so that a unit target's image-domain peak is snr_db above the noise
    sigma = 10 ** (-snr_db / 20)
    data += sigma * (rng.standard_normal(data.shape) + 1j * rng.standard_normal(data.shape)) / math.sqrt(2)
    mask = np.zeros(size, bool)
    mask[rng.choice(size, max(1, int(round(frac * size))), replace=False)] = True
    return data.astype(dtype), mask, truth


def scipy_admm(data, mask, lam_rel, iters, rho=1.0):
    """A straightforward vectorised NumPy/SciPy ADMM in the data's dtype (the peer a user would
    write): two scipy.fft transforms (all cores) and NumPy elementwise passes per iteration."""
    d = np.broadcast_to(mask[None, :], data.shape)
    y = np.where(d, data, 0)
    real = np.float32 if data.dtype == np.complex64 else np.float64
    lam = lam_rel * np.abs(sfft.ifft2(y, norm="ortho", workers=WORKERS)).max()
    dy = (y / (1 + rho)).astype(data.dtype)
    scale = np.where(d, rho / (1 + rho), 1.0).astype(real)
    z = np.zeros_like(y)
    u = np.zeros_like(y)
    t = real(lam / rho)
    tiny = real(np.finfo(real).tiny)
    t0 = time.perf_counter()
    for _ in range(iters):
        w = sfft.fft2(z - u, norm="ortho", workers=WORKERS, overwrite_x=True)
        w *= scale  # rho/(1+rho) on observed samples, 1 elsewhere
        w += dy  # y/(1+rho) on observed samples, 0 elsewhere
        x = sfft.ifft2(w, norm="ortho", workers=WORKERS, overwrite_x=True)
        v = x + u
        mag = np.abs(v)
        f = np.maximum(1 - t / np.maximum(mag, tiny), 0).astype(real)
        z_new = v * f
        u = v - z_new
        r = np.linalg.norm(x - z_new)
        s = rho * np.linalg.norm(z_new - z)
        z = z_new
    el = time.perf_counter() - t0
    del r, s
    return np.fft.fftshift(z), el


def _masked_fft_operator(m, n, idx, dtype):
    """pylops operator x (flat, m·n) -> observed samples of fft2(x, norm="ortho") (scipy, all cores)."""
    import pylops

    fft = pylops.signalprocessing.FFT2D(dims=(m, n), norm="ortho", engine="scipy", dtype=dtype, workers=WORKERS)
    fft = pylops.LinearOperator(fft, forceflat=True)  # flat vectors in and out, as the solvers expect
    return pylops.Restriction(m * n, idx, dtype=dtype, forceflat=True) * fft


def pyproximal_admm(data, mask, lam_rel, iters, rho=1.0):
    """pyproximal's ADMM on the same problem: f = ½‖R·F x − y‖² (prox by its inner solver),
    g = λ‖x‖₁. Returns (image, seconds) or None when pyproximal is missing."""
    try:
        import pylops
        import pyproximal
    except ImportError:
        return None
    m, n = data.shape
    d = np.broadcast_to(mask[None, :], data.shape)
    idx = np.flatnonzero(d.ravel())
    dt = data.dtype
    A = _masked_fft_operator(m, n, idx, dt)
    y = data.ravel()[idx]
    lam = lam_rel * np.abs(A.H @ y).max()
    f = pyproximal.L2(Op=A, b=y)
    g = pyproximal.L1(sigma=lam)
    t0 = time.perf_counter()
    x, z = pyproximal.optimization.primal.ADMM(f, g, x0=np.zeros(m * n, dt), tau=1.0 / rho, niter=iters)
    el = time.perf_counter() - t0
    return np.fft.fftshift(z.reshape(m, n)), el


def section_iterations(dev, sizes, quick):
    rows = []
    for size in sizes:
        px = size * size
        iters = int(np.clip(3e7 / px, 8, 100)) if not quick else 5
        for dt in (np.complex64, np.complex128):
            if dt == np.complex128 and not dev.fp64:
                continue
            k = max(8, px // 2000)
            data, mask, truth = scene(size, k, dtype=dt)
            # (provider, form): the separable form (1-D FFTs over pulses) applies to this per-pulse
            # mask; the 2-D form is what any other mask uses, timed for comparison
            for provider, sep in (("host", None), ("vkfft", None), ("host", False)):
                t0 = time.perf_counter()
                reconstruct(data, mask, method="admm", lam=0.05, max_iter=2, tol=0.0, device=dev, fft=provider,
                            separable=sep)
                setup = time.perf_counter() - t0
                form = "separable" if sep is None else "2-D"
                for method in (("admm", "iadmm") if sep is None else ("admm",)):
                    best = None
                    for _ in range(3):
                        r = reconstruct(data, mask, method=method, lam=0.05, max_iter=iters, tol=0.0, device=dev,
                                        fft=provider, truth=truth, separable=sep)
                        per = r.history.wall_s[-1] / r.iterations
                        if best is None or per < best[0]:
                            best = (per, r)
                    per, r = best
                    rows.append(dict(section="iterations", size=size, dtype=np.dtype(dt).name, impl=f"clisar {method}",
                                     form=form, fft=provider, iterations=iters, ms_per_iter=1e3 * per,
                                     gb_s=BYTES_PER_PIXEL[dt] * px / per / 1e9, nmse=r.nmse,
                                     first_call_s=setup))
                    print(f"{size}² {np.dtype(dt).name:10s} {method:6s} {provider:5s} {form:9s} {1e3 * per:9.2f} ms/it "
                          f"{BYTES_PER_PIXEL[dt] * px / per / 1e9:6.2f} GB/s  NMSE {r.nmse:.2e}  (first call {setup:.2f} s)",
                          flush=True)
            # peers on the same problem and iteration count (one short warm-up run first)
            scipy_admm(data, mask, 0.05, 2)
            best = None
            for _ in range(3):
                img, el = scipy_admm(data, mask, 0.05, iters)
                if best is None or el < best[0]:
                    best = (el, img)
            el, img = best
            rows.append(dict(section="iterations", size=size, dtype=np.dtype(dt).name, impl="numpy/scipy admm", form="2-D", fft="scipy",
                             iterations=iters, ms_per_iter=1e3 * el / iters, gb_s=None,
                             nmse=metrics.nmse(img, truth)))
            print(f"{size}² {np.dtype(dt).name:10s} scipy ADMM       {1e3 * el / iters:9.2f} ms/it  NMSE {rows[-1]['nmse']:.2e}", flush=True)
            if size <= 1024 and not quick:
                pit = max(3, iters // 5)
                out = pyproximal_admm(data, mask, 0.05, pit)
                if out is not None:
                    img, el = out
                    rows.append(dict(section="iterations", size=size, dtype=np.dtype(dt).name, impl="pyproximal admm",
                                     form="2-D", fft="scipy", iterations=pit, ms_per_iter=1e3 * el / pit, gb_s=None,
                                     nmse=metrics.nmse(img, truth)))
                    print(f"{size}² {np.dtype(dt).name:10s} pyproximal ADMM  {1e3 * el / pit:9.2f} ms/it  NMSE {rows[-1]['nmse']:.2e} ({pit} it)", flush=True)
    return rows


def section_error_time(dev, sizes):
    rows = []
    for size in sizes:
        k = max(8, size * size // 2000)
        data, mask, truth = scene(size, k, seed=1)
        tmask = metrics.target_mask(truth, guard=1)
        for method in ("rd", "omp", "admm", "iadmm", "fista"):
            for engine in ("opencl", "numpy"):
                kw = dict(method=method, lam=0.05, truth=truth, engine=engine, device=dev)
                if method == "omp":
                    kw.update(max_iter=3 * k, tol=0.03)
                reconstruct(data, mask, **{**kw, "max_iter": 2})  # warm: plans and kernels
                best = None
                for _ in range(2):
                    t0 = time.perf_counter()
                    r = reconstruct(data, mask, **kw)
                    el = time.perf_counter() - t0
                    if best is None or el < best[0]:
                        best = (el, r)
                el, r = best
                row = dict(section="error_time", size=size, method=method, engine=engine,
                           dtype=("complex128 (reference)" if engine == "numpy" else "complex64"), fft=r.fft,
                           wall_s=el, iterations=r.iterations, converged=r.converged, nmse=r.nmse,
                           nmse_db=10 * math.log10(r.nmse), nmse_gain_corrected=metrics.nmse(r.image, truth, gain_correct=True),
                           entropy=metrics.entropy(r.image), contrast=metrics.contrast(r.image),
                           tbr_db=metrics.tbr(r.image, target=tmask),
                           trace=[[float(t), float(e)] for t, e in zip(r.history.wall_s, r.history.nmse)][:: max(1, r.iterations // 50)])
                rows.append(row)
                print(f"{size}² {method:6s} {engine:6s} {el * 1e3:9.1f} ms  it {r.iterations:4d}  NMSE {r.nmse:.2e} "
                      f"({row['nmse_db']:.1f} dB), gain-corr {row['nmse_gain_corrected']:.2e}, entropy {row['entropy']:.2f}", flush=True)
    return rows


def section_omp(dev, sizes):
    rows = []
    try:
        import pylops
        from pylops.optimization.sparsity import omp as pylops_omp
    except ImportError:
        pylops = None
    for size in sizes:
        k = max(8, size * size // 400)
        data, mask, truth = scene(size, k, seed=2, dtype=np.complex128, snr_db=40)
        for dt in (np.complex64, np.complex128):
            kw = dict(method="omp", max_iter=k, tol=0.0, truth=truth, device=dev)
            reconstruct(data.astype(dt), mask, **{**kw, "max_iter": 2})
            t0 = time.perf_counter()
            r = reconstruct(data.astype(dt), mask, **kw)
            el = time.perf_counter() - t0
            rows.append(dict(section="omp", size=size, atoms=k, impl="clisar omp", dtype=np.dtype(dt).name, wall_s=el,
                             nmse=r.nmse, iterations=r.iterations))
            print(f"{size}² OMP clisar {np.dtype(dt).name:10s} {el * 1e3:9.1f} ms  atoms {r.iterations}  NMSE {r.nmse:.2e}", flush=True)
        if size <= 128:  # the explicit-atom reference costs O(|Ω|·s²) per atom plus a rank check
            t0 = time.perf_counter()
            r = reconstruct(data, mask, method="omp", max_iter=k, tol=0.0, truth=truth, engine="numpy")
            el = time.perf_counter() - t0
            rows.append(dict(section="omp", size=size, atoms=k, impl="clisar omp numpy reference", dtype="complex128",
                             wall_s=el, nmse=r.nmse, iterations=r.iterations))
            print(f"{size}² OMP numpy reference  {el * 1e3:9.1f} ms  NMSE {r.nmse:.2e}", flush=True)
        if pylops is not None:
            d = np.broadcast_to(mask[None, :], data.shape)
            idx = np.flatnonzero(d.ravel())
            A = _masked_fft_operator(size, size, idx, np.complex128)
            y = np.fft.ifftshift(np.fft.fftshift(data)).ravel()[idx]
            for inner in (40, 200):
                t0 = time.perf_counter()
                x = pylops_omp(A, y, niter_outer=k, niter_inner=inner, sigma=0.0)[0]
                el = time.perf_counter() - t0
                img = np.fft.fftshift(x.reshape(size, size))
                rows.append(dict(section="omp", size=size, atoms=k, impl=f"pylops omp (niter_inner={inner})",
                                 dtype="complex128", wall_s=el, nmse=metrics.nmse(img, truth), iterations=k))
                print(f"{size}² OMP pylops inner {inner:3d}  {el * 1e3:9.1f} ms  NMSE {rows[-1]['nmse']:.2e}", flush=True)
    return rows


def markdown(meta, rows) -> str:
    out = [f"# Imaging benchmark ({meta['device']}, {meta['platform_version']})", "",
           f"Machine: {meta['machine']}; date {meta['date_utc']}; packages: "
           + ", ".join(f"{k} {v}" for k, v in meta["packages"].items() if v) + ".",
           "Timings on a shared machine are noisy; minimum of 3 runs (iterations) or 2 runs (error against time). Error next to every time (NMSE against the truth map).", ""]
    it = [r for r in rows if r["section"] == "iterations"]
    if it:
        out += ["## ADMM iterations (fixed count, tol = 0)", "",
                "GB/s (nominal) = 152 (complex64) or 304 (complex128) bytes per pixel per iteration, the traffic of "
                "the fused 2-D form, divided by the time; the separable form moves less (its FFTs run over one axis).", "",
                "| size | dtype | implementation | form | FFT | iterations | ms/iter | GB/s (nominal) | NMSE | peer ratio |",
                "|---|---|---|---|---|---|---|---|---|---|"]
        for r in it:
            peer = ""
            if r["impl"].startswith("clisar"):
                ref = [q for q in it if q["size"] == r["size"] and q["dtype"] == r["dtype"] and q["impl"] == "numpy/scipy admm"]
                pp = [q for q in it if q["size"] == r["size"] and q["dtype"] == r["dtype"] and q["impl"] == "pyproximal admm"]
                if ref:
                    peer = f"{ref[0]['ms_per_iter'] / r['ms_per_iter']:.2f}× scipy"
                if pp:
                    peer += f", {pp[0]['ms_per_iter'] / r['ms_per_iter']:.1f}× pyproximal"
            gb = "" if r["gb_s"] is None else f"{r['gb_s']:.2f}"
            out.append(f"| {r['size']}² | {r['dtype']} | {r['impl']} | {r['form']} | {r['fft']} | {r['iterations']} | "
                       f"{r['ms_per_iter']:.2f} | {gb} | {r['nmse']:.2e} | {peer} |")
        out.append("")
    et = [r for r in rows if r["section"] == "error_time"]
    if et:
        out += ["## Error against run time (each method to its stopping rule)", "",
                "| size | method | engine | wall ms | iterations | NMSE (dB) | NMSE gain-corr. | entropy | contrast | TBR dB | numpy/opencl time |",
                "|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in et:
            ratio = ""
            if r["engine"] == "opencl":
                ref = [q for q in et if q["size"] == r["size"] and q["method"] == r["method"] and q["engine"] == "numpy"]
                if ref:
                    ratio = f"{ref[0]['wall_s'] / r['wall_s']:.2f}×"
            out.append(f"| {r['size']}² | {r['method']} | {r['engine']} | {1e3 * r['wall_s']:.1f} | {r['iterations']} | "
                       f"{r['nmse']:.2e} ({r['nmse_db']:.1f}) | {r['nmse_gain_corrected']:.2e} | {r['entropy']:.2f} | "
                       f"{r['contrast']:.1f} | {r['tbr_db']:.1f} | {ratio} |")
        out.append("")
    om = [r for r in rows if r["section"] == "omp"]
    if om:
        out += ["## OMP against pylops", "", "| size | atoms | implementation | dtype | wall ms | NMSE | pylops(inner 40)/this |",
                "|---|---|---|---|---|---|---|"]
        for r in om:
            ref = [q for q in om if q["size"] == r["size"] and q["impl"] == "pylops omp (niter_inner=40)"]
            ratio = f"{ref[0]['wall_s'] / r['wall_s']:.1f}×" if ref and r["impl"].startswith("clisar omp") and "numpy" not in r["impl"] else ""
            out.append(f"| {r['size']}² | {r['atoms']} | {r['impl']} | {r['dtype']} | {1e3 * r['wall_s']:.1f} | {r['nmse']:.2e} | {ratio} |")
        out.append("")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--sizes", default="256,512,1024,2048", help="grid sizes of the iteration section")
    ap.add_argument("--error-sizes", default="128,256")
    ap.add_argument("--omp-sizes", default="128,256")
    ap.add_argument("--quick", action="store_true", help="few iterations, no pyproximal (a smoke run)")
    args = ap.parse_args(argv)
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    for pkg in ("pylops", "pyproximal"):
        try:
            meta["packages"][pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            meta["packages"][pkg] = None
    print(f"device: {dev.info.describe()}", flush=True)
    rows = []
    rows += section_iterations(dev, [int(s) for s in args.sizes.split(",") if s], args.quick)
    rows += section_error_time(dev, [int(s) for s in args.error_sizes.split(",") if s])
    rows += section_omp(dev, [int(s) for s in args.omp_sizes.split(",") if s])
    md = markdown(meta, rows)
    print(md)
    if not args.quick:
        js, mdp = _common.write("imaging", dev, meta, rows, md)
        print(f"wrote {js} and {mdp}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
