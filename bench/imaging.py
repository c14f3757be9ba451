"""Imaging benchmark: ADMM against its peers like for like, error against run time, OMP.

    python bench/imaging.py [--device SEL] [--sizes 256,512,1024,2048] [--quick]
                            [--batch-grids 128,256] [--batch-sizes 1,8,64,256] [--sections ...]

Scene (``peers.masked_scene``): K on-grid point targets on an S × S grid through the unitary
2-D DFT, 30 % observed (70 % missing) either per pulse (whole columns, "pulse" mask) or per
sample ("sample" mask), complex white noise 30 dB below a unit target; λ = 0.05·max|A^H y|.

Sections (one process, so ratios compare like with like on the same machine):

1. Host FFT providers: the time of a forward + inverse pair (1-D along rows, as the separable
   solvers use, and 2-D) for SciPy's pocketfft, MKL (``mkl_fft``), FFTW (``pyFFTW``, planned
   with FFTW_MEASURE) where installed, and VkFFT through clisar's plan.
2. ADMM iterations (fixed count, tol = 0; the peers of ``bench/peers.py``): clisar's
   ``method="admm"`` with each FFT provider, in the form its mask allows (separable for the
   pulse mask, 2-D for the sample mask) and, for the pulse mask, in the 2-D form too; the same
   algorithm in NumPy/SciPy (SciPy's own FFT, and on clisar's FFT library through
   ``scipy.fft.set_backend``), the straightforward 2-D SciPy ADMM, and pyproximal's ADMM with the
   closed-form prox. Every implementation is warmed up and timed the same way: the minimum over
   3 runs of the median time per iteration (the first iteration, which allocates, excluded);
   NMSE against the truth of every one, and an equal-accuracy check (NMSE within 0.1 % of
   clisar's). Ratios in two columns: like for like (same algorithm and form, same accuracy)
   and end to end (clisar as a user calls it, shortcuts included, against the plain 2-D peer).
3. Error against run time: every method and engine at 128² and 256², run to its stopping
   rule, with NMSE (plain and gain-corrected), entropy, contrast and TBR.
4. OMP against pylops' OMP at equal NMSE (pylops' inner iterations chosen to reach clisar's).
5. Batched throughput: problems per second for batches of B ∈ {1, 8, 64, 256} independent
   problems at 128² and 256² (``--batch-grids``, ``--batch-sizes``; ``--quick``: 64², B ∈ {1, 4}),
   iadmm with the ℓ2 and the LAD loss, each problem to its stopping rule, on the acceptance scene
   (``batch_peers.batch_scene``: a different random 60 % missing-pulse mask and Class A noise at
   −10 dB SNR per problem). Against (a) a loop of ``reconstruct``, (b) the same algorithm
   vectorised over the batch in NumPy/SciPy (``batch_peers.scipy_iadmm_batch``: per-problem λ, ρ
   and stopping; each problem's λ and starting penalty by clisar's rules, computed vectorised over
   the batch in the timed call, ``batch_peers.scipy_parameters_batch``), (b') the same in
   cache-sized chunks (about 1 MiB per array: on a CPU the whole batch's working set falls out of
   cache and (b) slows down), (c) that SciPy solve with B = 1 in a loop, and (d) clisar's batched
   ``ImagingPlan`` where this clisar has it (skipped with a note otherwise). Mean NMSE and
   iterations of each, the images' agreement with the loop of reconstruct, the FFT share of (b)
   (measured) and (d) (estimated), and the ratios (d)/(a), (d)/(b), (d)/(the fastest SciPy),
   (b)/(c). The loops run at most ``--batch-loop-cap`` (16) problems and extrapolate their
   per-problem time beyond.

``--sections`` runs some sections only (e.g. ``--sections batch``); such a run writes
``imaging-<sections>-<machine>.{json,md}``, never over the full run's files.

Plan creation (VkFFT kernel compilation, host FFT warm-up, kernel builds) is timed apart in
the first call of each configuration. Timings on a shared machine are noisy: the table reports
the minimum of the repeats.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import importlib.util
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("KMP_BLOCKTIME", "0")  # before anything loads MKL (pylops imports mkl_fft when present)

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import _common  # noqa: E402
import batch_peers  # noqa: E402
import peers  # noqa: E402

import clisar  # noqa: E402
from clisar import fft as cfft  # noqa: E402
from clisar import metrics  # noqa: E402
from clisar.imaging import reconstruct  # noqa: E402
from clisar.imaging.methods import registered  # noqa: E402

WORKERS = peers.WORKERS
LAM = 0.05
EQUAL_NMSE = 1e-3  # relative NMSE difference under which two implementations count as equally accurate


def _min_time(fn, repeats):
    best = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        el = time.perf_counter() - t0
        best = el if best is None else min(best, el)
    return best


def section_fft(dev, sizes, dtypes):
    """Forward + inverse pair times of every host FFT library installed and of VkFFT."""
    import pyopencl.array as cla
    import scipy.fft as sfft

    rows = []
    for size in sizes:
        for dt in dtypes:
            x = (np.random.default_rng(0).standard_normal((size, size)) * (1 + 1j)).astype(dt)
            reps = max(3, int(2e7 / (size * size)))
            for axes in ((-1,), (-2, -1)):
                ndim = len(axes)
                libs = {"pocketfft (scipy.fft)": lambda a=x.copy(): (sfft.fftn(a, axes=axes, norm="ortho", overwrite_x=True, workers=WORKERS),
                                                                       sfft.ifftn(a, axes=axes, norm="ortho", overwrite_x=True, workers=WORKERS))}
                if cfft.mkl_available():
                    import mkl_fft

                    if ndim == 1:
                        libs["MKL (mkl_fft)"] = lambda a=x.copy(): (mkl_fft.fft(a, axis=-1, norm="ortho", out=a), mkl_fft.ifft(a, axis=-1, norm="ortho", out=a))
                    else:
                        libs["MKL (mkl_fft)"] = lambda a=x.copy(): (mkl_fft.fftn(a, axes=axes, norm="ortho", out=a), mkl_fft.ifftn(a, axes=axes, norm="ortho", out=a))
                if importlib.util.find_spec("pyfftw") is not None:
                    import pyfftw

                    buf = pyfftw.empty_aligned(x.shape, dt)
                    fw = pyfftw.FFTW(buf, buf, axes=axes, direction="FFTW_FORWARD", flags=("FFTW_MEASURE",), threads=WORKERS, ortho=True, normalise_idft=False)
                    bw = pyfftw.FFTW(buf, buf, axes=axes, direction="FFTW_BACKWARD", flags=("FFTW_MEASURE",), threads=WORKERS, ortho=True, normalise_idft=False)
                    buf[...] = x  # planning overwrote it
                    libs["FFTW (pyFFTW, MEASURE)"] = lambda: (fw(), bw())
                for prov in ("host", "mkl", "vkfft"):
                    if prov == "mkl" and not cfft.mkl_available():
                        continue
                    if prov == "vkfft" and dt == np.complex128 and not dev.fp64:
                        continue
                    plan = cfft.fft_plan(dev, x.shape, dt, prov, ndim=ndim)
                    d = cla.to_device(dev.queue, x)
                    libs[f"clisar plan '{prov}' (device buffer)"] = lambda plan=plan, d=d: (plan.forward(d), plan.inverse(d), dev.queue.finish())
                for name, fn in libs.items():
                    fn()  # warm
                    el = _min_time(fn, reps)
                    rows.append(dict(section="fft", size=size, dtype=np.dtype(dt).name, axes="rows (1-D)" if ndim == 1 else "2-D",
                                     library=name, pair_ms=1e3 * el))
                    print(f"FFT {size}² {np.dtype(dt).name:10s} {'1-D' if ndim == 1 else '2-D'} {name:36s} {1e3 * el:8.2f} ms/pair", flush=True)
    return rows


def _steady_clisar(data, mask, iters, dev, fft, separable, repeats=3):
    """(ms per iteration, result, first-call s) for clisar admm: warmed, min over repeats of the
    median per-iteration time (as the peers are timed)."""
    t0 = time.perf_counter()
    reconstruct(data, mask, method="admm", lam=LAM, max_iter=2, tol=0.0, device=dev, fft=fft, separable=separable)
    first = time.perf_counter() - t0
    best = None
    for _ in range(repeats):
        r = reconstruct(data, mask, method="admm", lam=LAM, max_iter=iters, tol=0.0, device=dev, fft=fft, separable=separable)
        per = peers.steady_per_iteration(r.history.wall_s)
        if best is None or per < best[0]:
            best = (per, r)
    return 1e3 * best[0], best[1], first


def _steady_peer(fn, repeats=3):
    """(ms per iteration, image) for a peer ``fn(iters) -> (image, stamps)``: one short warm-up
    run, then the minimum over repeats of the median per-iteration time."""
    fn(2)
    best = None
    for _ in range(repeats):
        img, stamps = fn(None)
        per = peers.steady_per_iteration(stamps)
        if best is None or per < best[0]:
            best = (per, img)
    return 1e3 * best[0], best[1]


def _fft_pair_ms(dev, shape, dtype, provider, ndim):
    import pyopencl.array as cla

    plan = cfft.fft_plan(dev, shape, dtype, provider, ndim=ndim)
    d = cla.zeros(dev.queue, shape, dtype)
    fn = lambda: (plan.forward(d), plan.inverse(d), dev.queue.finish())  # noqa: E731
    fn()
    # the iterations' rule: minimum over 3 repeats of the median of 5
    return 1e3 * min(float(np.median([_min_time(fn, 1) for _ in range(5)])) for _ in range(3))


def section_iterations(dev, sizes, quick, providers=None):
    """ADMM rows and their ratio rows; ``providers``: clisar's FFT providers to time (default:
    host, mkl where installed, vkfft)."""
    rows = []
    providers = providers or ["host"] + (["mkl"] if cfft.mkl_available() else []) + ["vkfft"]
    auto = cfft.resolve_provider(dev, "auto")
    for size in sizes:
        px = size * size
        iters = int(np.clip(3e7 / px, 8, 100)) if not quick else 5
        for dt in (np.complex64, np.complex128):
            if dt == np.complex128 and not dev.fp64:
                continue
            dtn = np.dtype(dt).name
            for mk in ("pulse", "sample"):
                data, mask, truth = peers.masked_scene(size, max(8, px // 2000), mask=mk, dtype=dt)
                sep = mk == "pulse"
                form = "separable" if sep else "2-D"

                def add(impl, form_, fft, ms, img, **extra):
                    nmse = metrics.nmse(img, truth)
                    rows.append(dict(section="iterations", size=size, dtype=dtn, mask=mk, impl=impl, form=form_, fft=fft,
                                     iterations=iters, ms_per_iter=ms, nmse=nmse, **extra))
                    share = extra.get("fft_share")
                    print(f"{size}² {dtn:10s} {mk:6s} {impl:34s} {form_:9s} {fft:6s} {ms:9.2f} ms/it  NMSE {nmse:.4e}"
                          + (f"  FFT {100 * share:.0f} %" if share else ""), flush=True)

                # clisar: each provider in the mask's form; the pulse mask also in the 2-D form
                configs = [(p, None) for p in dict.fromkeys(providers + [auto])] + ([(auto, False)] if sep else [])
                for prov, sep_arg in configs:
                    if prov == "vkfft" and size > 1024 and quick:
                        continue
                    f_ = form if sep_arg is None else "2-D"
                    ms, r, first = _steady_clisar(data, mask, iters, dev, prov, sep_arg)
                    pair = _fft_pair_ms(dev, data.shape, dt, prov, 1 if f_ == "separable" else 2)
                    add("clisar admm", f_, prov, ms, r.image, fft_share=min(1.0, pair / ms), fft_pair_ms=pair,
                        first_call_s=first, default=(prov == auto and sep_arg is None))
                # the same algorithm in SciPy: SciPy's FFT, and clisar's FFT library
                run = lambda n, sep_=sep, lib="scipy": peers.scipy_admm(data, mask, LAM, n or iters, separable=sep_, fft_lib=lib)  # noqa: E731
                ms, img = _steady_peer(run)
                add("numpy/scipy admm (same algorithm)", form, "scipy", ms, img)
                if auto == "mkl":
                    ms, img = _steady_peer(lambda n: run(n, lib="mkl"))
                    add("numpy/scipy admm (same algorithm)", form, "mkl", ms, img)
                if sep:  # the plain 2-D ADMM a user writes without the separable shortcut
                    ms, img = _steady_peer(lambda n: run(n, sep_=False))
                    add("numpy/scipy admm (plain 2-D)", "2-D", "scipy", ms, img)
                if size <= 1024 and not quick:
                    out = peers.pyproximal_admm(data, mask, LAM, 2)
                    if out is not None:
                        ms, img = _steady_peer(lambda n: peers.pyproximal_admm(data, mask, LAM, n or iters))
                        add("pyproximal admm (closed-form prox)", "2-D", "scipy", ms, img)
                rows += _ratios(rows, size, dtn, mk, auto)
    return rows


def _ratios(rows, size, dtn, mk, auto):
    """Like-for-like and end-to-end ratios of one (size, dtype, mask) block."""
    blk = [r for r in rows if r["section"] == "iterations" and (r["size"], r["dtype"], r["mask"]) == (size, dtn, mk)]

    def pick(impl, form, fft):
        return next((r for r in blk if r["impl"] == impl and r["form"] == form and r["fft"] == fft), None)

    form = "separable" if mk == "pulse" else "2-D"
    mine = pick("clisar admm", form, auto)
    mine_2d = pick("clisar admm", "2-D", auto)
    out = []

    def ratio(kind, peer, ref):
        if peer is None or ref is None:
            return
        equal = abs(peer["nmse"] / ref["nmse"] - 1) < EQUAL_NMSE
        out.append(dict(section="ratios", size=size, dtype=dtn, mask=mk, kind=kind, peer=f"{peer['impl']} [{peer['form']}, {peer['fft']}]",
                        clisar=f"clisar admm [{ref['form']}, {ref['fft']}]", ratio=peer["ms_per_iter"] / ref["ms_per_iter"],
                        peer_ms=peer["ms_per_iter"], clisar_ms=ref["ms_per_iter"], peer_nmse=peer["nmse"],
                        clisar_nmse=ref["nmse"], equal_accuracy=bool(equal)))

    ratio("like for like", pick("numpy/scipy admm (same algorithm)", form, "scipy"), mine)
    ratio("like for like, same FFT library", pick("numpy/scipy admm (same algorithm)", form, auto), mine)
    ratio("like for like (2-D form)", pick("pyproximal admm (closed-form prox)", "2-D", "scipy"), mine_2d)
    plain = pick("numpy/scipy admm (plain 2-D)", "2-D", "scipy") or pick("numpy/scipy admm (same algorithm)", "2-D", "scipy")
    ratio("end to end", plain, mine)
    ratio("end to end", pick("pyproximal admm (closed-form prox)", "2-D", "scipy"), mine)
    for r in out:
        print(f"  {r['kind']:32s} {r['peer']:55s} / {r['clisar']:32s} {r['ratio']:6.2f}×  equal NMSE: {r['equal_accuracy']}")
    return out


def section_error_time(dev, sizes):
    rows = []
    for size in sizes:
        k = max(8, size * size // 2000)
        data, mask, truth = peers.masked_scene(size, k, seed=1)
        tmask = metrics.target_mask(truth, guard=1)
        for method, spec in registered().items():  # every built-in method of the registry
            if not spec.builtin:
                continue
            for engine in spec.engines:
                kw = dict(method=method, truth=truth, engine=engine, device=dev)
                if spec.lam != "none":
                    kw.update(lam=0.05)
                if spec.lam == "threshold":  # a greedy method: atoms, not iterations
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
    """clisar OMP (single, double) and pylops' OMP at equal NMSE: both warmed up, minimum of 2
    runs; pylops' inner least-squares iterations are the fewest that reach clisar's NMSE."""
    rows = []
    for size in sizes:
        k = max(8, size * size // 400)
        data, mask, truth = peers.masked_scene(size, k, seed=2, dtype=np.complex128, snr_db=40)
        best_nmse = None
        for dt in (np.complex64, np.complex128):
            kw = dict(method="omp", max_iter=k, tol=0.0, truth=truth, device=dev)
            reconstruct(data.astype(dt), mask, **{**kw, "max_iter": 2})
            r = None
            el = None
            for _ in range(2):
                t0 = time.perf_counter()
                r = reconstruct(data.astype(dt), mask, **kw)
                t = time.perf_counter() - t0
                el = t if el is None else min(el, t)
            rows.append(dict(section="omp", size=size, atoms=k, impl="clisar omp", dtype=np.dtype(dt).name, wall_s=el,
                             nmse=r.nmse, iterations=r.iterations))
            best_nmse = r.nmse if best_nmse is None else max(best_nmse, r.nmse)
            print(f"{size}² OMP clisar {np.dtype(dt).name:10s} {el * 1e3:9.1f} ms  atoms {r.iterations}  NMSE {r.nmse:.4e}", flush=True)
        if size <= 128:  # the explicit-atom reference costs O(|Ω|·s²) per atom plus a rank check
            t0 = time.perf_counter()
            r = reconstruct(data, mask, method="omp", max_iter=k, tol=0.0, truth=truth, engine="numpy")
            el = time.perf_counter() - t0
            rows.append(dict(section="omp", size=size, atoms=k, impl="clisar omp numpy reference", dtype="complex128",
                             wall_s=el, nmse=r.nmse, iterations=r.iterations))
            print(f"{size}² OMP numpy reference  {el * 1e3:9.1f} ms  NMSE {r.nmse:.4e}", flush=True)
        out = peers.pylops_omp(data, mask, k, truth, target_nmse=best_nmse)
        if out is not None:
            rows.append(dict(section="omp", size=size, atoms=k, impl=f"pylops omp (niter_inner={out['niter_inner']})",
                             dtype="complex128", wall_s=out["min_s"], nmse=out["nmse"], iterations=k,
                             equal_accuracy=out["reached"], tried=out["tried"]))
            print(f"{size}² OMP pylops inner {out['niter_inner']:3d}  {out['min_s'] * 1e3:9.1f} ms  NMSE {out['nmse']:.4e} "
                  f"(target {best_nmse:.4e}: {'reached' if out['reached'] else 'NOT reached'}; tried {out['tried']})", flush=True)
    return rows


BATCH_LOOP_CAP = 16  # problems the loop baselines run; larger batches extrapolate their per-problem time
BATCH_EQUAL_IMAGE = 1e-3  # mean relative image difference to the loop of reconstruct under which images agree
BATCH_EQUAL_ITERS = 3  # iteration counts within this of the loop's agree
BATCH_SEED = 11
BATCH_SETTLE_S = 0.3  # warm-up time of each SciPy implementation (see _settle)


def _agreement(images, iters, ref_images, ref_iters):
    """(mean ‖x − x_ref‖/‖x_ref‖, max |Δiterations|) over the problems both ran."""
    n = min(len(ref_images), len(images))
    rel = [float(np.linalg.norm(images[b] - ref_images[b]) / max(np.linalg.norm(ref_images[b]), 1e-300)) for b in range(n)]
    dits = [abs(int(iters[b]) - int(ref_iters[b])) for b in range(n)]
    return float(np.mean(rel)), int(max(dits)), n


def _db_mean(nmses) -> float:
    return float(np.mean([10 * math.log10(max(float(e), 1e-300)) for e in nmses]))


def _batch_fft_pair_ms(dev, batch, shape, loss, provider):
    """(ms per forward + inverse pair over the whole batch, how it was measured). ℓ2 runs the
    separable form (1-D FFTs along the pulses): a (B, M, N) batch of them is the (B·M, N) 1-D
    plan of the current API exactly. LAD runs 2-D FFTs: a (B, M, N) plan where clisar.fft
    takes a batch, else SciPy over the (B, M, N) array (every core, in place)."""
    import inspect

    import pyopencl.array as cla
    import scipy.fft as sfft

    m, n = shape
    ndim = 1 if loss == "l2" else 2
    dt = np.complex64
    plan, how = None, ""
    buf_shape = (batch, m, n)
    try:
        if "batch" in inspect.signature(cfft.fft_plan).parameters:
            plan = cfft.fft_plan(dev, (m, n), dt, provider, ndim=ndim, batch=batch)
        else:
            plan = cfft.fft_plan(dev, (batch, m, n), dt, provider, ndim=ndim)
        how = f"clisar plan '{provider}' ({batch}, {m}, {n}) {ndim}-D"
    except Exception:  # noqa: BLE001 — this tree's fft_plan takes (rows, cols) only
        if ndim == 1:
            plan = cfft.fft_plan(dev, (batch * m, n), dt, provider, ndim=1)
            how = f"clisar plan '{provider}' ({batch}·{m}, {n}) 1-D (the same transforms; fft_plan takes no batch here)"
            buf_shape = (batch * m, n)
    if plan is not None:
        d = cla.zeros(dev.queue, buf_shape, dt)
        fn = lambda: (plan.forward(d), plan.inverse(d), dev.queue.finish())  # noqa: E731
    else:
        a = np.zeros((batch, m, n), dt)
        how = f"scipy.fft over ({batch}, {m}, {n}) 2-D (clisar.fft.fft_plan takes no batch here)"

        def fn():
            sfft.fftn(a, axes=(-2, -1), norm="ortho", overwrite_x=True, workers=WORKERS)
            sfft.ifftn(a, axes=(-2, -1), norm="ortho", overwrite_x=True, workers=WORKERS)
    fn()
    return 1e3 * min(float(np.median([_min_time(fn, 1) for _ in range(3)])) for _ in range(2)), how


def _loop_reconstruct(dev, data, masks, truths, loss, count, tol, max_iter, repeats):
    """Loop (a): one ``reconstruct`` per problem for the first ``count`` problems; the first call
    (kernel builds, plans) timed apart on problem 0. Returns per-problem minimum times, the
    results of the last repeat and the first call's time."""
    kw = dict(method="iadmm", loss=loss, tol=tol, max_iter=max_iter, device=dev)
    t0 = time.perf_counter()
    reconstruct(data[0], masks[0], truth=truths[0], **kw)
    first = time.perf_counter() - t0
    times, results = [], []
    for b in range(count):
        best, res = None, None
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = reconstruct(data[b], masks[b], truth=truths[b], **kw)
            el = time.perf_counter() - t0
            best = el if best is None else min(best, el)
        times.append(best)
        results.append(res)
    return times, results, first


def _settle(fn, min_s=BATCH_SETTLE_S):
    """Run ``fn`` (a warm-up) repeatedly for at least ``min_s`` seconds. Host code timed right
    after clisar calls runs up to 2-3× slower for about 0.1-0.2 s on PoCL's CPU device (its
    worker threads are still busy), so every SciPy implementation warms up this long first."""
    t0 = time.perf_counter()
    fn()
    while time.perf_counter() - t0 < min_s:
        fn()


def _loop_scipy(data, masks, params, loss, count, tol, max_iter, repeats):
    """Loop (c): the SciPy solve with B = 1, problem by problem (warmed up by :func:`_settle`)."""
    _settle(lambda: batch_peers.scipy_iadmm_batch(data[:1], masks[:1], None, loss=loss, tol=tol, max_iter=max_iter))
    times, images, iters = [], [], []
    for b in range(count):
        best, out = None, None
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = batch_peers.scipy_iadmm_batch(data[b:b + 1], masks[b:b + 1], None, loss=loss, tol=tol,
                                                max_iter=max_iter)
            el = time.perf_counter() - t0
            best = el if best is None else min(best, el)
        times.append(best)
        images.append(out[0][0])
        iters.append(int(out[1][0]))
    return times, images, iters


def _batch_chunk(grid) -> int:
    """Problems per chunk of the chunked SciPy batch: about 1 MiB per complex64 array (the
    fastest chunk on the 2-core machine: 8 at 128², 2-4 at 256²)."""
    return max(1, (1 << 20) // (grid * grid * 8))


def _loop_seconds(times, batch):
    """Seconds for ``batch`` problems from per-problem times: their sum when every problem was
    run, else the mean per problem × batch (extrapolated)."""
    if batch <= len(times):
        return float(sum(times[:batch])), False
    return float(np.mean(times)) * batch, True


def section_batch(dev, grids, batches, quick, *, repeats=2, loop_cap=BATCH_LOOP_CAP, losses=("l2", "lad")):
    """Batched throughput: problems per second for batches of B independent iadmm problems
    (ℓ2 and LAD) on the acceptance scene (``batch_peers.batch_scene``): (a) a loop of
    ``reconstruct``, (b) the same algorithm vectorised over the batch in NumPy/SciPy, (c) that
    SciPy solve with B = 1 in a loop, (d) clisar's batched ``ImagingPlan`` where this clisar
    has it; (b') (b) in chunks of about 1 MiB per array where that is smaller than the batch.
    Every implementation runs to its stopping rule (iadmm's defaults). ``quick`` is accepted for
    symmetry with the other sections: the caller picks the small grids and batches."""
    spec = registered()["iadmm"]
    tol, max_iter = spec.tol, spec.max_iter
    plan_cls = getattr(clisar, "ImagingPlan", None)
    if plan_cls is None:
        print("batch: clisar.ImagingPlan is absent in this clisar: (d) the batched plan is skipped", flush=True)
    provider = cfft.resolve_provider(dev, "auto")
    rows = []
    bmax = max(batches)
    for grid in grids:
        t0 = time.perf_counter()
        data, masks, truths = batch_peers.batch_scene(grid, bmax, seed=BATCH_SEED, device=dev)
        print(f"batch {grid}²: scene of {bmax} problems in {time.perf_counter() - t0:.1f} s", flush=True)
        for loss in losses:
            params = [batch_peers.clisar_parameters(data[b], masks[b], loss, tol=tol) for b in range(bmax)]
            count = min(bmax, loop_cap)
            ta, res_a, first_a = _loop_reconstruct(dev, data, masks, truths, loss, count, tol, max_iter, repeats)
            img_a = [r.image for r in res_a]
            its_a = [r.iterations for r in res_a]
            lam_ok = max(abs(r.lam / params[b]["lam"] - 1) for b, r in enumerate(res_a))
            tc, img_c, its_c = _loop_scipy(data, masks, params, loss, count, tol, max_iter, repeats)
            for batch in batches:
                n_loop = min(batch, count)
                common = dict(section="batch", grid=grid, batch=batch, loss=loss, tol=tol, max_iter=max_iter)

                def add(impl, seconds, nmses, iters, conv, *, extrapolated=False, timed=None, images=None, **extra):
                    row = dict(common, impl=impl, wall_s=float(seconds), problems_per_s=float(batch / seconds),
                               ms_per_problem=float(1e3 * seconds / batch), problems_timed=int(timed or batch),
                               extrapolated=bool(extrapolated), mean_nmse_db=_db_mean(nmses),
                               mean_iterations=float(np.mean(iters)), max_iterations=int(max(iters)),
                               converged=float(np.mean(conv)), **extra)
                    if images is not None:
                        rel, dits, n = _agreement(images, iters, img_a, its_a)
                        row.update(vs_loop_rel_diff=rel, vs_loop_max_diter=dits, vs_loop_problems=n,
                                   agrees=bool(rel < BATCH_EQUAL_IMAGE and dits <= BATCH_EQUAL_ITERS))
                    rows.append(row)
                    share = row.get("fft_share")
                    agree = (f"  vs loop: image diff {row['vs_loop_rel_diff']:.1e}, Δit ≤ {row['vs_loop_max_diter']}"
                             if "vs_loop_rel_diff" in row else "")
                    print(f"batch {grid}² {loss:3s} B={batch:<4d} {impl:34s} {row['problems_per_s']:9.2f} problems/s "
                          f"({row['ms_per_problem']:8.2f} ms each{', extrapolated' if extrapolated else ''})  it "
                          f"{row['mean_iterations']:6.1f}  NMSE {row['mean_nmse_db']:6.2f} dB"
                          + (f"  FFT {100 * share:.0f} %" if share is not None else "") + agree, flush=True)
                    return row

                # (a) the loop of reconstruct
                sec, ext = _loop_seconds(ta, batch)
                ra = add("clisar loop of reconstruct", sec, [r.nmse for r in res_a[:n_loop]], its_a[:n_loop],
                         [r.converged for r in res_a[:n_loop]], extrapolated=ext, timed=n_loop, first_call_s=first_a,
                         lam_rel_diff_vs_scipy_params=float(lam_ok))
                # (b) the SciPy batch: a short warm-up (FFT plans, allocation, see _settle), then the minimum of the repeats
                _settle(lambda: batch_peers.scipy_iadmm_batch(data[:batch], masks[:batch], None, loss=loss, tol=tol,
                                                              max_iter=2))
                best = None
                for _ in range(repeats):
                    timer = batch_peers._Timer()
                    t0 = time.perf_counter()
                    out = batch_peers.scipy_iadmm_batch(data[:batch], masks[:batch], None, loss=loss, tol=tol,
                                                        max_iter=max_iter, timer=timer)
                    el = time.perf_counter() - t0
                    if best is None or el < best[0]:
                        best = (el, out, timer.fft_s)
                el, (img_b, its_b, conv_b, _), fft_b = best
                rb = add("numpy/scipy batched (same algorithm)", el,
                         [metrics.nmse(img_b[b], truths[b]) for b in range(batch)], its_b, conv_b, images=img_b,
                         fft_share=float(fft_b / el), fft_s=float(fft_b))
                # (b') the SciPy batch in cache-sized chunks (about 1 MiB per array), where that is not the whole batch
                chunk = _batch_chunk(grid)
                rbc = None
                if chunk < batch:
                    best = None
                    for _ in range(repeats):
                        timer = batch_peers._Timer()
                        t0 = time.perf_counter()
                        out = batch_peers.scipy_iadmm_chunked(data[:batch], masks[:batch], None, chunk, loss=loss,
                                                              tol=tol, max_iter=max_iter, timer=timer)
                        el = time.perf_counter() - t0
                        if best is None or el < best[0]:
                            best = (el, out, timer.fft_s)
                    el, (img_bc, its_bc, conv_bc, _), fft_bc = best
                    rbc = add(f"numpy/scipy batched, chunks of {chunk}", el,
                              [metrics.nmse(img_bc[b], truths[b]) for b in range(batch)], its_bc, conv_bc, images=img_bc,
                              fft_share=float(fft_bc / el), fft_s=float(fft_bc), chunk=chunk)
                # (c) the SciPy solve one problem at a time
                sec, ext = _loop_seconds(tc, batch)
                rc = add("numpy/scipy loop of B = 1 solves", sec, [metrics.nmse(img_c[b], truths[b]) for b in range(n_loop)],
                         its_c[:n_loop], [True] * n_loop, extrapolated=ext, timed=n_loop, images=img_c[:n_loop])
                # (d) clisar's batched plan
                rd = None
                if plan_cls is not None:
                    rd = _batch_plan_row(dev, plan_cls, data, masks, truths, batch, grid, loss, tol, max_iter, repeats,
                                         provider, add)
                ratio = dict(section="batch_ratios", grid=grid, batch=batch, loss=loss,
                             b_over_c=rb["problems_per_s"] / rc["problems_per_s"],
                             b_vs_a_rel_diff=rb.get("vs_loop_rel_diff"), b_vs_a_max_diter=rb.get("vs_loop_max_diter"),
                             a_pps=ra["problems_per_s"], b_pps=rb["problems_per_s"], c_pps=rc["problems_per_s"],
                             loops_extrapolated=bool(ra["extrapolated"]))
                scipy_best = max((q for q in (rb, rbc, rc) if q is not None), key=lambda q: q["problems_per_s"])
                ratio.update(best_scipy=scipy_best["impl"], best_scipy_pps=scipy_best["problems_per_s"])
                if rbc is not None:
                    ratio.update(chunked_over_c=rbc["problems_per_s"] / rc["problems_per_s"], chunk=rbc["chunk"])
                if rd is not None:
                    ratio.update(d_over_best_scipy=rd["problems_per_s"] / scipy_best["problems_per_s"])
                    ratio.update(d_over_a=rd["problems_per_s"] / ra["problems_per_s"],
                                 d_over_b=rd["problems_per_s"] / rb["problems_per_s"], d_pps=rd["problems_per_s"],
                                 d_vs_a_rel_diff=rd.get("vs_loop_rel_diff"), d_vs_a_max_diter=rd.get("vs_loop_max_diter"))
                rows.append(ratio)
                print(f"  ratios {grid}² {loss} B={batch}: (b)/(c) {ratio['b_over_c']:.2f}×"
                      + (f", (d)/(a) {ratio['d_over_a']:.2f}×, (d)/(b) {ratio['d_over_b']:.2f}×, (d)/best SciPy "
                         f"{ratio['d_over_best_scipy']:.2f}×" if rd is not None else ", (d) skipped"), flush=True)
        del data, masks, truths
    return rows


def _batch_plan_row(dev, plan_cls, data, masks, truths, batch, grid, loss, tol, max_iter, repeats, provider, add):
    """(d): ``ImagingPlan((M, N), method="iadmm", loss=loss, tol=tol, max_iter=max_iter)`` and
    ``plan.solve(data, masks, truth=truths)`` on the batch; plan creation and the first solve
    timed apart, then the minimum of the repeats. None (with a printed traceback) if it fails."""
    import inspect
    import traceback

    m, n = data.shape[1:]
    try:
        kw = dict(method="iadmm", loss=loss, tol=tol, max_iter=max_iter)
        if "device" in inspect.signature(plan_cls).parameters:
            kw["device"] = dev
        t0 = time.perf_counter()
        plan = plan_cls((m, n), **kw)
        plan_s = time.perf_counter() - t0
        d, mk, tr = data[:batch], masks[:batch], truths[:batch]
        t0 = time.perf_counter()
        plan.solve(d, mk, truth=tr)
        first = time.perf_counter() - t0
        best = None
        for _ in range(repeats):
            t0 = time.perf_counter()
            res = list(plan.solve(d, mk, truth=tr))
            el = time.perf_counter() - t0
            if best is None or el < best[0]:
                best = (el, res)
        el, res = best
        its = [int(r.iterations) for r in res]
        prov = getattr(res[0], "fft", provider) or provider
        pair_ms, how = _batch_fft_pair_ms(dev, batch, (m, n), loss, prov if prov in ("host", "mkl", "vkfft") else provider)
        mean_it = float(np.mean(its))
        return add("clisar ImagingPlan batched", el, [r.nmse for r in res], its, [r.converged for r in res],
                   images=[r.image for r in res], plan_s=plan_s, first_call_s=first,
                   fft_share=min(1.0, 1e-3 * pair_ms * mean_it / el), fft_share_max_iterations=min(1.0, 1e-3 * pair_ms * max(its) / el),
                   fft_pair_ms=pair_ms, fft_pair_how=how)
    except Exception:  # noqa: BLE001 — the plan is new: report and keep the section's other rows
        traceback.print_exc()
        print(f"batch {grid}² {loss} B={batch}: (d) ImagingPlan failed (traceback above); skipped", flush=True)
        return None


def markdown(meta, rows) -> str:
    out = [f"# Imaging benchmark ({meta['device']}, {meta['platform_version']})", "",
           f"Machine: {meta['machine']}; date {meta['date_utc']}; packages: "
           + ", ".join(f"{k} {v}" for k, v in meta["packages"].items() if v) + ".",
           "Timings on a shared machine are noisy. Every implementation is warmed up and timed by the same rule: "
           "ADMM the minimum over 3 runs of the median time per iteration (the first excluded), error against time and OMP the minimum of "
           "2 runs. Error next to every time (NMSE against the truth map).", ""]
    ff = [r for r in rows if r["section"] == "fft"]
    if ff:
        out += ["## FFT libraries: forward + inverse pair, in place, unitary", "",
                "Host libraries on host arrays; clisar's plans on a device buffer (the host ones map it, zero-copy on "
                "a CPU device). The fastest host library is clisar's `fft=\"auto\"` on CPU devices when installed.", "",
                "| size | dtype | transform | library | ms per pair |", "|---|---|---|---|---:|"]
        for r in ff:
            out.append(f"| {r['size']}² | {r['dtype']} | {r['axes']} | {r['library']} | {r['pair_ms']:.2f} |")
        out.append("")
    rt = [r for r in rows if r["section"] == "ratios"]
    if rt:
        out += ["## ADMM ratios (time per iteration of the peer ÷ clisar's)", "",
                "Like for like: the same algorithm in the same form (separable for the pulse mask, 2-D for the sample "
                "mask) at the same accuracy; \"same FFT library\" gives the SciPy peer clisar's FFT library too, so "
                "only clisar's fused kernels differ. End to end: clisar as called by default (its FFT provider and "
                "the separable shortcut where the mask allows) against the plain 2-D peer. Equal accuracy: NMSE "
                f"within {100 * EQUAL_NMSE:.1f} % of clisar's.", "",
                "| size | dtype | mask | kind | peer | clisar | peer ms/it (NMSE) | clisar ms/it (NMSE) | ratio | equal accuracy |",
                "|---|---|---|---|---|---|---:|---:|---:|---|"]
        for r in rt:
            out.append(f"| {r['size']}² | {r['dtype']} | {r['mask']} | {r['kind']} | {r['peer']} | {r['clisar']} | "
                       f"{r['peer_ms']:.2f} ({r['peer_nmse']:.4e}) | {r['clisar_ms']:.2f} ({r['clisar_nmse']:.4e}) | "
                       f"**{r['ratio']:.2f}×** | {'yes' if r['equal_accuracy'] else 'NO'} |")
        out.append("")
    it = [r for r in rows if r["section"] == "iterations"]
    if it:
        out += ["## ADMM iterations (fixed count, tol = 0)", "",
                "FFT share: the provider's forward + inverse pair time over the iteration's (clisar rows).", "",
                "| size | dtype | mask | implementation | form | FFT | iterations | ms/iter | FFT share | NMSE |",
                "|---|---|---|---|---|---|---|---:|---:|---|"]
        for r in it:
            share = f"{100 * r['fft_share']:.0f} %" if r.get("fft_share") else ""
            out.append(f"| {r['size']}² | {r['dtype']} | {r['mask']} | {r['impl']}{' (default)' if r.get('default') else ''} | "
                       f"{r['form']} | {r['fft']} | {r['iterations']} | {r['ms_per_iter']:.2f} | {share} | {r['nmse']:.4e} |")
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
        out += ["## OMP against pylops at equal NMSE", "",
                "pylops' `niter_inner` is the fewest of 5, 10, 20, ... that reaches the larger of clisar's single and "
                "double NMSE within 1 %.", "",
                "| size | atoms | implementation | dtype | wall ms | NMSE | pylops / this | equal accuracy |",
                "|---|---|---|---|---:|---|---:|---|"]
        for r in om:
            ref = [q for q in om if q["size"] == r["size"] and q["impl"].startswith("pylops")]
            ratio = f"{ref[0]['wall_s'] / r['wall_s']:.1f}×" if ref and r["impl"] == "clisar omp" else ""
            eq = {True: "yes", False: "NO"}.get(r.get("equal_accuracy"), "")
            out.append(f"| {r['size']}² | {r['atoms']} | {r['impl']} | {r['dtype']} | {1e3 * r['wall_s']:.1f} | {r['nmse']:.4e} | {ratio} | {eq} |")
        out.append("")
    out += _batch_markdown(rows)
    return "\n".join(out) + "\n"


def _batch_markdown(rows) -> list:
    bt = [r for r in rows if r["section"] == "batch"]
    if not bt:
        return []
    out = ["## Batched throughput (iadmm, each problem to its stopping rule)", "",
           f"B independent problems (`batch_peers.batch_scene`): K on-grid point targets, a different random 60 % "
           f"missing-pulse mask per problem, Class A noise (A = 0.1, Γ = 0.01) at −10 dB SNR, complex64; iadmm's "
           f"defaults (tol {bt[0]['tol']:g}, max_iter {bt[0]['max_iter']}), ℓ2 in the separable form, LAD in the 2-D "
           "form. (a) a loop of `reconstruct`; (b) the same algorithm vectorised over the batch in NumPy/SciPy "
           "(`batch_peers.scipy_iadmm_batch`: per-problem λ, ρ and stopping, scipy.fft on every core, in place; each "
           "problem's λ and starting penalty by clisar's rules, computed vectorised over the batch within the timed "
           "call, `scipy_parameters_batch`, as (a) and (d) compute theirs); (b') the "
           "same in consecutive chunks of about 1 MiB per array (`scipy_iadmm_chunked`), where that is not the whole "
           "batch; (c) that "
           "SciPy solve with B = 1 in a loop; (d) `clisar.ImagingPlan(...).solve` on the batch. Warmed up (first "
           "call, plan creation timed apart), minimum of the repeats; problems/s = B / time. The loops run the first "
           f"{BATCH_LOOP_CAP} problems at most: for larger B their time is the mean per problem × B (\"extrap.\"), "
           "their NMSE and iterations those of the problems run. NMSE: mean over the problems of the NMSE in dB "
           "against the truth. vs (a): mean relative image difference to the loop of reconstruct and the largest "
           "iteration-count difference, over the problems both ran. FFT share: (b) measured around its FFT calls; (d) "
           "estimated as the batch's FFT pair time × mean iterations ÷ solve time (assumes the plan transforms only "
           "the problems still running; how the pair was timed is in the JSON rows).", "",
           "| grid | loss | B | implementation | problems/s | ms/problem | mean it. | NMSE dB | FFT share | vs (a): image diff, Δit | agrees |",
           "|---|---|---:|---|---:|---:|---:|---:|---:|---|---|"]
    for r in bt:
        share = f"{100 * r['fft_share']:.0f} %" if r.get("fft_share") is not None else ""
        vs = f"{r['vs_loop_rel_diff']:.1e}, {r['vs_loop_max_diter']}" if "vs_loop_rel_diff" in r else ""
        ag = {True: "yes", False: "NO"}.get(r.get("agrees"), "")
        ext = f" (extrap. from {r['problems_timed']})" if r["extrapolated"] else ""
        out.append(f"| {r['grid']}² | {r['loss']} | {r['batch']} | {r['impl']} | {r['problems_per_s']:.2f}{ext} | "
                   f"{r['ms_per_problem']:.2f} | {r['mean_iterations']:.1f} | {r['mean_nmse_db']:.2f} | {share} | {vs} | {ag} |")
    out.append("")
    rt = [r for r in rows if r["section"] == "batch_ratios"]
    if rt:
        out += ["Ratios of problems per second: (d)/(a) the batched plan against the loop of reconstruct, (d)/(b) "
                "against the SciPy batch, (d)/best SciPy against the fastest of (b), (b') (the SciPy batch in chunks of "
                "about 1 MiB per array, which keeps the working set in cache) and (c); (b)/(c) and (b')/(c) what "
                "batching gives SciPy.", "",
                "| grid | loss | B | (d)/(a) | (d)/(b) | (d)/best SciPy | (b)/(c) | (b')/(c) |",
                "|---|---|---:|---:|---:|---:|---:|---:|"]
        for r in rt:
            d_a = f"**{r['d_over_a']:.2f}×**" if "d_over_a" in r else "– (no ImagingPlan)"
            d_b = f"**{r['d_over_b']:.2f}×**" if "d_over_b" in r else "–"
            d_s = f"**{r['d_over_best_scipy']:.2f}×** ({r['best_scipy']})" if "d_over_best_scipy" in r else "–"
            ext = " (loops extrap.)" if r["loops_extrapolated"] else ""
            bc = f"{r['chunked_over_c']:.2f}× (chunks of {r['chunk']})" if "chunked_over_c" in r else "–"
            out.append(f"| {r['grid']}² | {r['loss']} | {r['batch']} | {d_a} | {d_b} | {d_s} | {r['b_over_c']:.2f}×{ext} | {bc} |")
        out.append("")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default=None)
    ap.add_argument("--sizes", default="256,512,1024,2048", help="grid sizes of the iteration section")
    ap.add_argument("--error-sizes", default="128,256")
    ap.add_argument("--omp-sizes", default="128,256")
    ap.add_argument("--quick", action="store_true", help="few iterations, no pyproximal (a smoke run)")
    ap.add_argument("--batch-grids", default=None, help="grid sizes of the batched section (default 128,256; --quick: 64)")
    ap.add_argument("--batch-sizes", default=None, help="batch sizes B of the batched section (default 1,8,64,256; --quick: 1,4)")
    ap.add_argument("--batch-losses", default="l2,lad", help="iadmm losses of the batched section")
    ap.add_argument("--batch-repeats", type=int, default=2, help="timed repeats of the batched section (minimum reported)")
    ap.add_argument("--batch-loop-cap", type=int, default=BATCH_LOOP_CAP,
                    help="problems the loop baselines of the batched section run (larger batches extrapolate)")
    ap.add_argument("--sections", default="fft,iterations,error,omp,batch",
                    help="sections to run (comma-separated: fft, iterations, error, omp, batch)")
    args = ap.parse_args(argv)
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    unknown = sections - {"fft", "iterations", "error", "omp", "batch"}
    if unknown:
        ap.error(f"--sections: unknown section(s) {', '.join(sorted(unknown))}")
    dev = clisar.get_device(args.device)
    meta = _common.provenance(dev)
    for pkg in ("pylops", "pyproximal", "mkl_fft", "pyFFTW"):
        try:
            meta["packages"][pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            meta["packages"][pkg] = None
    print(f"device: {dev.info.describe()}", flush=True)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    rows = []
    if "fft" in sections:
        rows += section_fft(dev, [s for s in sizes if s >= 512] or sizes[-1:], (np.complex64,))
    if "iterations" in sections:
        rows += section_iterations(dev, sizes, args.quick)
    if "error" in sections:
        rows += section_error_time(dev, [int(s) for s in args.error_sizes.split(",") if s])
    if "omp" in sections:
        rows += section_omp(dev, [int(s) for s in args.omp_sizes.split(",") if s])
    if "batch" in sections:
        grids = args.batch_grids or ("64" if args.quick else "128,256")
        batches = args.batch_sizes or ("1,4" if args.quick else "1,8,64,256")
        rows += section_batch(dev, [int(s) for s in grids.split(",") if s], [int(s) for s in batches.split(",") if s],
                              args.quick, repeats=args.batch_repeats, loop_cap=args.batch_loop_cap,
                              losses=tuple(s.strip() for s in args.batch_losses.split(",") if s.strip()))
    md = markdown(meta, rows)
    print(md)
    if not args.quick:
        # a run of some sections only must not overwrite the full result files
        name = "imaging" if sections == {"fft", "iterations", "error", "omp", "batch"} else "imaging-" + "-".join(sorted(sections))
        js, mdp = _common.write(name, dev, meta, rows, md)
        print(f"wrote {js} and {mdp}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
