"""Peers of the benchmarks, each set up the way an expert in that library would set it up.

A ratio against a peer means something only when the peer runs the same algorithm to the same
accuracy, warmed up, timed by the same rule as clisar. Each function here documents how it is
configured and why; ``tests/test_peers.py`` checks at small sizes that every peer reaches the
accuracy it is compared at (never its speed).

Imaging (the problem of :func:`clisar.reconstruct`: ``½‖P·F(X) − y‖² + λ‖X‖₁``, unitary DFT):

* :func:`scipy_admm` — the ADMM iteration of ``method="admm"`` (fixed ρ = 1, no
  over-relaxation, the same stopping residuals) in NumPy/SciPy: ``scipy.fft`` on every core, in
  place, the data's dtype, NumPy ``out=`` passes and BLAS dot products; the separable form
  (1-D FFTs over pulses on range-compressed data) for per-pulse masks, the 2-D form otherwise,
  exactly as clisar chooses. ``fft_lib="mkl"`` runs it on MKL's FFT (``mkl_fft``, in place
  through ``out=``), the library clisar's ``fft="mkl"`` uses, for a same-FFT-library comparison.
* :func:`pyproximal_admm` — pyproximal's ADMM with the masked-FFT data term's closed-form
  proximal operator (a custom ``ProxOperator``: ``F^H[(F v + τ P y)/(1 + τ P)]``), not the
  generic ``L2(Op=...)`` prox, which runs an inner iterative solver for something with a
  closed form; pyproximal's own ``L1``.
* :func:`pylops_omp` — pylops' OMP on ``Restriction · FFT2D`` (scipy engine, every core), with
  the inner least-squares iterations chosen as the fewest of a ladder that reaches a target
  NMSE (clisar's), so the two are compared at equal accuracy.

Echo (``Σ_k a_k exp(−j4π f_m ΔR_k(t_n)/c)``):

* :func:`numpy_recurrence_echo` — the phasor recurrence in NumPy: one ``exp`` per scatterer
  and pulse for the first frequency and one for the frequency step, then a complex multiply
  per frequency, vectorised over pulses and scatterers, ranges taken relative to a reference
  range so the float64 phases stay small.
* :func:`finufft_echo` — one type-1 NUFFT per pulse through a reused ``finufft.Plan`` (points
  set per pulse with ``setpts``), ``upsampfac`` chosen for the accuracy (1.25 for eps ≥ 1e-9,
  the faster spreading width) as finufft's documentation recommends, at the smallest tolerance
  finufft accepts for the size (:func:`finufft_plan_at_floor`; finufft ≥ 2.6 refuses one below
  its rounding floor).

The exact double-double reference (``clisar.reference``) is an accuracy oracle, never a speed
peer.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np
import scipy.fft as sfft

WORKERS = max(1, len(os.sched_getaffinity(0)))


def masked_scene(size, k, *, mask="pulse", seed=0, frac=0.3, snr_db=30.0, dtype=np.complex64):
    """K on-grid point targets (random amplitudes in [1, 2), random phases) on a size × size grid
    through the unitary 2-D DFT with complex white noise ``snr_db`` below a unit target's image
    peak; ``mask`` "pulse" keeps a fraction ``frac`` of the columns (pulses), "sample" that
    fraction of the samples. Returns (data, mask (size, size) bool, truth (fftshifted))."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((size, size), np.complex128)
    cells = rng.choice(size * size, k, replace=False)
    truth.ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
    data = np.fft.fft2(np.fft.ifftshift(truth), norm="ortho")
    sigma = 10 ** (-snr_db / 20)
    data += sigma * (rng.standard_normal(data.shape) + 1j * rng.standard_normal(data.shape)) / math.sqrt(2)
    if mask == "pulse":
        cols = np.zeros(size, bool)
        cols[rng.choice(size, max(1, int(round(frac * size))), replace=False)] = True
        m = np.broadcast_to(cols[None, :], (size, size)).copy()
    elif mask == "sample":
        m = rng.random((size, size)) < frac
    else:
        raise ValueError(f"mask: expected 'pulse' or 'sample', got {mask!r}")
    return data.astype(dtype), m, truth


def steady_per_iteration(stamps) -> float:
    """Seconds per iteration from the end-of-iteration times: the median iteration, the first
    excluded. The first iterations of a fresh call touch freshly allocated memory (thousands of
    page faults, slow in a virtual machine) and a shared machine adds outliers; the median of
    the rest is the cost of the iterations a long solve consists of, for clisar and peers alike."""
    stamps = np.asarray(stamps, dtype=np.float64)
    return float(np.median(np.diff(stamps))) if stamps.size > 1 else float(stamps[-1])


def _inplace_fft(lib, axes):
    """(forward, inverse) callables transforming an array in place (unitary) with ``lib``."""
    if lib == "scipy":
        def fwd(a):
            return sfft.fftn(a, axes=axes, norm="ortho", overwrite_x=True, workers=WORKERS)

        def inv(a):
            return sfft.ifftn(a, axes=axes, norm="ortho", overwrite_x=True, workers=WORKERS)
    elif lib == "mkl":
        os.environ.setdefault("KMP_BLOCKTIME", "0")  # sleeping OpenMP threads between transforms
        import mkl_fft

        if len(axes) == 1:
            def fwd(a):
                return mkl_fft.fft(a, axis=-1, norm="ortho", out=a)

            def inv(a):
                return mkl_fft.ifft(a, axis=-1, norm="ortho", out=a)
        else:
            def fwd(a):
                return mkl_fft.fftn(a, axes=axes, norm="ortho", out=a)

            def inv(a):
                return mkl_fft.ifftn(a, axes=axes, norm="ortho", out=a)
    else:
        raise ValueError(f"fft_lib: expected 'scipy' or 'mkl', got {lib!r}")
    return fwd, inv


def scipy_admm(data, mask, lam_rel, iters, *, separable, rho=1.0, fft_lib="scipy"):
    """ADMM of ``clisar.reconstruct(method="admm", tol=0)`` in NumPy/SciPy.

    ``mask``: (M, N) bool; ``separable``: the per-pulse form (1-D FFTs along the pulses of the
    range-compressed data, valid when every range row is observed on each observed pulse).
    ``fft_lib``: "scipy" (SciPy's pocketfft, every core) or "mkl" (``mkl_fft``). Returns (image fftshifted, end-of-iteration times in s since the loop began).
    Residual norms and iterate norms are computed every iteration, as the stopping test needs.
    """
    dt = data.dtype
    real = np.float32 if dt == np.complex64 else np.float64
    y = np.where(mask, data, 0).astype(dt)
    lam = lam_rel * float(np.abs(sfft.ifft2(y, norm="ortho", workers=WORKERS)).max())
    if separable:
        if not np.all(mask == mask[:1]):
            raise ValueError("separable: the mask varies along range")
        y = sfft.ifft(y, axis=0, norm="ortho", workers=WORKERS).astype(dt)  # range compression, once
        axes = (-1,)
        scale = np.where(mask[0], rho / (1 + rho), 1.0).astype(real)[None, :]
    else:
        axes = (-2, -1)
        scale = np.where(mask, rho / (1 + rho), 1.0).astype(real)
    dy = (y / (1 + rho)).astype(dt)  # zero where unobserved
    w, z, u = np.zeros_like(y), np.zeros_like(y), np.zeros_like(y)
    v, z_old = np.empty_like(y), np.empty_like(y)
    f = np.empty(y.shape, real)
    t, tiny = real(lam / rho), real(np.finfo(real).tiny)
    fwd, inv = _inplace_fft(fft_lib, axes)
    stamps = []

    def loop():
        nonlocal w, z, z_old
        t0 = time.perf_counter()
        for _ in range(iters):
            w = fwd(w)
            w *= scale  # ρ/(1+ρ) on observed samples, 1 elsewhere
            w += dy  # y/(1+ρ) on observed samples
            x = inv(w)
            np.add(x, u, out=v)
            np.abs(v, out=f)  # soft threshold factor max(1 − t/|v|, 0)
            np.maximum(f, tiny, out=f)
            np.divide(t, f, out=f)
            np.subtract(1, f, out=f)
            np.maximum(f, 0, out=f)
            z, z_old = z_old, z
            np.multiply(v, f, out=z)
            np.subtract(v, z, out=u)
            np.subtract(x, z, out=v)
            r = math.sqrt(np.vdot(v, v).real)  # ‖X − Z‖
            np.subtract(z, z_old, out=v)
            s = rho * math.sqrt(np.vdot(v, v).real)  # ρ‖Z − Z_old‖
            norms = (np.vdot(x, x).real, np.vdot(z, z).real, np.vdot(u, u).real)  # the stopping test's scales
            np.subtract(z, u, out=w)  # the next x-update's input
            stamps.append(time.perf_counter() - t0)
        del r, s, norms

    loop()
    return np.fft.fftshift(z), stamps


def pyproximal_admm(data, mask, lam_rel, iters, rho=1.0):
    """pyproximal's ADMM on the same problem with the closed-form prox of the data term.

    Returns (image fftshifted, end-of-iteration times) or None when pyproximal is missing.
    """
    try:
        import pyproximal
        from pyproximal.ProxOperator import _check_tau
    except ImportError:
        return None
    shape = data.shape
    dt = data.dtype
    y = np.where(mask, data, 0).astype(dt)
    dm = mask.astype(np.float32 if dt == np.complex64 else np.float64)
    lam = lam_rel * float(np.abs(sfft.ifft2(y, norm="ortho", workers=WORKERS)).max())

    class MaskedFourierL2(pyproximal.ProxOperator):
        """f(x) = ½‖P·F(x) − y‖², F the unitary 2-D DFT: prox_τf(v) = F^H[(F v + τ P y)/(1 + τ P)]."""

        def __init__(self):
            super().__init__(None, True)

        def __call__(self, x):
            r = np.where(mask, sfft.fft2(x.reshape(shape), norm="ortho", workers=WORKERS) - y, 0)
            return 0.5 * float(np.vdot(r, r).real)

        @_check_tau
        def prox(self, x, tau):
            w = sfft.fft2(x.reshape(shape), norm="ortho", workers=WORKERS)
            w += tau * y
            w /= 1 + tau * dm
            return sfft.ifft2(w, norm="ortho", workers=WORKERS, overwrite_x=True).ravel()

    stamps = []
    t0 = time.perf_counter()
    _, z = pyproximal.optimization.primal.ADMM(MaskedFourierL2(), pyproximal.L1(sigma=lam), x0=np.zeros(y.size, dt),
                                               tau=1.0 / rho, niter=iters,
                                               callback=lambda x: stamps.append(time.perf_counter() - t0))
    return np.fft.fftshift(z.reshape(shape)), stamps


def masked_fft_operator(shape, mask, dtype):
    """pylops operator x (flat) → the observed samples of fft2(x, norm="ortho") (scipy, all cores)."""
    import pylops

    m, n = shape
    fft = pylops.signalprocessing.FFT2D(dims=(m, n), norm="ortho", engine="scipy", dtype=dtype, workers=WORKERS)
    fft = pylops.LinearOperator(fft, forceflat=True)  # flat vectors in and out, as the solvers expect
    return pylops.Restriction(m * n, np.flatnonzero(mask.ravel()), dtype=dtype, forceflat=True) * fft


INNER_LADDER = (5, 10, 20, 40, 80, 160, 320)


def pylops_omp(data, mask, atoms, truth, *, target_nmse=None, rel_tol=0.01, repeats=2, ladder=INNER_LADDER):
    """pylops OMP with ``niter_outer = atoms`` and ``niter_inner`` the first of ``ladder`` whose
    NMSE against ``truth`` is within ``rel_tol`` of ``target_nmse`` (the last one otherwise).

    Warmed up (one call per ladder step is the search itself); the chosen setting is then timed
    ``repeats`` times. Returns a dict: niter_inner, nmse, min_s, reached (bool), tried
    [(niter_inner, nmse)], or None when pylops is missing.
    """
    try:
        from pylops.optimization.sparsity import omp
    except ImportError:
        return None
    from clisar import metrics

    A = masked_fft_operator(data.shape, mask, np.complex128)
    y = data.astype(np.complex128).ravel()[np.flatnonzero(mask.ravel())]

    def run(inner):
        x = omp(A, y, niter_outer=atoms, niter_inner=inner, sigma=0.0)[0]
        return metrics.nmse(np.fft.fftshift(x.reshape(data.shape)), truth)

    tried = []
    chosen = ladder[-1]
    for inner in ladder:
        e = run(inner)
        tried.append((inner, e))
        if target_nmse is None or e <= target_nmse * (1 + rel_tol):
            chosen = inner
            break
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        e = run(chosen)
        times.append(time.perf_counter() - t0)
    reached = target_nmse is None or e <= target_nmse * (1 + rel_tol)
    return dict(niter_inner=chosen, nmse=e, min_s=float(min(times)), reached=bool(reached), tried=tried)


def numpy_recurrence_echo(offsets_m, amps, freqs_hz, los_m, rots, *, chunk=64):
    """(M, N) echo by the phasor recurrence in float64 NumPy, ranges relative to the target
    centre's range (the phase reference of :func:`clisar.echo_from_poses`).

    ``offsets_m`` (K, 3) body-frame scatterers, ``amps`` (K,), ``freqs_hz`` (M,) uniform,
    ``los_m`` (N, 3) radar-to-centre vectors, ``rots`` (N, 3, 3) body-to-frame rotations.
    Pulses are taken ``chunk`` at a time so K = 1e5 fits in memory.
    """
    from clisar import C_M_S

    n, m = los_m.shape[0], freqs_hz.size
    df = freqs_hz[1] - freqs_hz[0]
    out = np.empty((m, n), np.complex128)
    for p0 in range(0, n, chunk):
        p1 = min(n, p0 + chunk)
        dr = _delta_range(los_m[p0:p1], rots[p0:p1], offsets_m)
        e = amps[None, :] * np.exp(-4j * np.pi * freqs_hz[0] * dr / C_M_S)  # (pulses, K) phasors at f_0
        step = np.exp(-4j * np.pi * df * dr / C_M_S)
        for i in range(m):
            out[i, p0:p1] = e.sum(axis=1)
            e *= step
    return out


def _delta_range(los_m, rots, offsets_m):
    """|ρ + q| − |ρ| (pulses, K), q = R·o, without cancellation: (2ρ·q + |q|²)/(|ρ + q| + |ρ|)."""
    q = np.einsum("nij,kj->nki", rots, offsets_m)
    rho = los_m[:, None, :]
    return (2 * np.einsum("nki,nki->nk", np.broadcast_to(rho, q.shape), q) + np.einsum("nki,nki->nk", q, q)) / (
        np.linalg.norm(rho + q, axis=2) + np.linalg.norm(los_m, axis=1)[:, None])


def finufft_plan_inputs(offsets_m, amps, freqs_hz, los_m, rots, chunk=8):
    """Points 2π·frac(Δf·τ) and strengths a·exp(−j2π frac(f_c τ)) per pulse (τ = 2ΔR/c), formed
    exactly, a few pulses at a time so K = 1e6 stays within memory. Not timed: clisar forms the
    same quantities on the device inside its timed call, so this favours the peer."""
    from clisar._exact import cycles_frac

    n, k = los_m.shape[0], offsets_m.shape[0]
    df = freqs_hz[1] - freqs_hz[0]
    fc = freqs_hz[freqs_hz.size // 2]
    points = np.empty((n, k))
    strengths = np.empty((n, k), np.complex128)
    for p0 in range(0, n, chunk):
        p1 = min(n, p0 + chunk)
        dr = _delta_range(los_m[p0:p1], rots[p0:p1], offsets_m)
        points[p0:p1] = 2 * np.pi * cycles_frac(df, dr)
        strengths[p0:p1] = amps[None, :] * np.exp(-2j * np.pi * cycles_frac(fc, dr))
    return points, strengths


def finufft_echo(points, strengths, m, eps, *, upsampfac=None, plan=None):
    """(M, N) echo from :func:`finufft_plan_inputs` by one type-1 transform per pulse through one
    ``finufft.Plan`` (modes −M/2 .. M/2−1, the sign of the echo). ``upsampfac``: None picks 1.25
    for eps ≥ 1e-9 (finufft's advice for moderate accuracy) and 2.0 below. ``plan``: a plan
    made by :func:`finufft_make_plan` to reuse across calls (the warm state)."""
    if plan is None:
        plan = finufft_make_plan(m, eps, upsampfac=upsampfac)
    out = np.empty((m, points.shape[0]), np.complex64 if points.dtype == np.float32 else np.complex128)
    for n in range(points.shape[0]):
        plan.setpts(points[n])
        out[:, n] = plan.execute(strengths[n])
    return out


def finufft_make_plan(m, eps, *, upsampfac=None, dtype="complex128"):
    """A type-1 ``finufft.Plan`` for M modes (−M/2 .. M/2−1), every core; ``dtype`` complex64
    plans take float32 points and complex64 strengths."""
    import finufft

    if upsampfac is None:
        upsampfac = 1.25 if eps >= 1e-9 else 2.0
    return finufft.Plan(1, (m,), eps=eps, isign=-1, modeord=0, nthreads=WORKERS, upsampfac=upsampfac, dtype=dtype)


#: the tolerance steps :func:`finufft_plan_at_floor` tries above the one asked: 10^0.1 apart, up to 100×
FLOOR_STEPS = tuple(10.0 ** (k / 10) for k in range(21))


def finufft_plan_at_floor(m, eps, points, *, upsampfac=None, dtype="complex128"):
    """(plan, eps_used) for the smallest tolerance finufft accepts at or above ``eps`` for these
    ``points`` (N, K), or (None, None) when none up to 100·eps is. finufft 2.6 refuses, when the
    points are set, a tolerance below the rounding floor of its precision for the size (e.g.
    2.7e-6 in single for 64 modes) or beyond what the upsampling factor's kernel width reaches;
    earlier versions accepted it and returned their floor. Asking at the floor compares it as
    an expert would; the caller states the tolerance used beside the one asked."""
    # the pulse with the widest points: the floor grows with the points' spread
    probe = points[int(np.argmax(np.abs(points).max(axis=1)))]
    for factor in FLOOR_STEPS:
        plan = finufft_make_plan(m, eps * factor, upsampfac=upsampfac, dtype=dtype)
        try:
            plan.setpts(probe)
        except RuntimeError as exc:
            if "tolerance too small" not in str(exc):
                raise
            continue
        return plan, eps * factor
    return None, None
