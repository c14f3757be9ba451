"""Batched imaging peers: many independent problems at once, in NumPy/SciPy.

The problem set of the batched-throughput section of ``bench/imaging.py`` and the SciPy twin
of clisar's ``method="iadmm"`` vectorised over a batch of B problems.

* :func:`batch_scene` — B independent problems on an S × S grid: K on-grid point targets
  through the unitary 2-D DFT (as :func:`peers.masked_scene`), a different random 60 %
  missing-pulse mask per problem and per-sample Middleton Class A noise (A = 0.1, Γ = 0.01)
  at −10 dB SNR with a different seed per problem. Problem b depends only on (seed, b), so a
  smaller batch is the prefix of a larger one.
* :func:`clisar_parameters` — each problem's λ (the ``lam="auto"`` rule) and the adaptive
  penalty's settings (ρ₀, α, μ, τ, balance, support floor, clip range) taken from clisar's own
  helpers (``prepare``, ``rules``, ``_penalty_options``), so the twin runs the identical
  iteration from the identical start.
* :func:`scipy_iadmm_batch` — the iteration of ``clisar.imaging.admm.solve_device`` (ℓ2, the
  separable form: the range-compressed data ``F_r^H y`` computed once, 1-D FFTs along the
  pulses) and of ``clisar.imaging.robust.solve_device`` (LAD, 2-D FFTs) on (B, M, N) complex64
  arrays: ``scipy.fft`` over the last axis (ℓ2) or the last two (LAD) on every core, in place;
  per-problem vectors of ρ, λ, the over-relaxed updates, the three-case rule on the relative
  residuals (frozen after 100 iterations), the support floor at iteration 10 (ℓ2), Boyd's
  stopping rule with the absolute floor ``1e-3·tol·‖A^H y‖``, and per-problem stopping: a
  converged problem's image is taken out and the problem frozen; the arrays are compacted to
  the problems still running once at least an eighth of them have stopped (until then the
  stopped ones ride along, their results already saved). Data are normalised by each
  problem's ``max|A^H y|`` as clisar's device solvers do. With B = 1 it is the single-problem
  SciPy solve.
* :func:`scipy_iadmm_chunked` — the same over consecutive chunks of a few problems, which keeps
  the working set in cache on a CPU (the expert's refinement of the whole-batch form).
"""

from __future__ import annotations

import os
import time

import math

import numpy as np
import scipy.fft as sfft

WORKERS = max(1, len(os.sched_getaffinity(0)))

#: Class A parameters of the acceptance scene (those of bench/paper.py's synthetic scene)
CLASS_A = dict(A=0.1, gamma=0.01)
SNR_DB = -10.0
MISSING = 0.6


def batch_scene(size, batch, *, seed, k=None, missing=MISSING, snr_db=SNR_DB, device=None, noise_method="device"):
    """B independent problems on a size × size grid (M frequencies = N pulses = size).

    Returns ``data`` (B, M, N) complex64 (zero on the missing pulses), ``masks`` (B, N) bool
    (True: pulse observed, 40 % of them) and ``truths`` (B, M, N) complex64 on the image grid
    ``reconstruct(truth=...)`` expects (fftshifted, rows = range). Problem b: K = ``k``
    (default max(8, size²/2500)) targets of random amplitude in [1, 2) and phase at distinct
    random cells, its own pulse mask, Class A noise at ``snr_db`` on its observed samples
    (seed ``seed·100003 + b``); independent of ``batch``.
    """
    import clisar

    k = max(8, size * size // 2500) if k is None else k
    data = np.empty((batch, size, size), np.complex64)
    truths = np.zeros((batch, size, size), np.complex64)
    masks = np.empty((batch, size), bool)
    for b in range(batch):
        rng = np.random.default_rng([seed, b])
        truth = np.zeros((size, size), np.complex128)
        cells = rng.choice(size * size, k, replace=False)
        truth.ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
        clean = np.fft.fft2(np.fft.ifftshift(truth), norm="ortho").astype(np.complex64)
        mask = clisar.pulse_dropout_mask((size, size), missing, seed=rng)
        noisy = clisar.add_noise(np.where(mask, clean, 0), snr_db, mask=mask, model="class_a", seed=seed * 100003 + b,
                                 device=device, method=noise_method, **CLASS_A).echo
        data[b] = noisy
        truths[b] = truth
        masks[b] = mask[0]
    return data, masks, truths


def clisar_parameters(data, mask, loss, *, tol=1e-4):
    """The λ and penalty settings clisar's ``reconstruct(method="iadmm", loss=loss)`` uses for
    one problem, from its own helpers. Returns a dict: ``lam`` (caller units), ``scale``
    (max|A^H y|), ``aty_norm`` (‖A^H y‖), ``opts`` (the :class:`AdmmOptions` in the unitary
    form's units, LAD's penalty in the data's inverse unit), ``n_obs`` (observed samples)."""
    from clisar.imaging.calls import _penalty_options
    from clisar.imaging import rules as _rules
    from clisar.imaging.problem import prepare

    prob = prepare(data, mask, separable=(loss == "l2") or False)
    lmax = prob.scale if loss == "l2" else _rules.lam_max(prob.y, prob.d, loss)
    sigma = _rules.noise_scale(prob.y, prob.d, loss)
    lam = max(_rules.auto_lam(sigma, prob.d.size, _rules.AUTO_FACTOR), _rules.AUTO_FLOOR * lmax)
    opts = _penalty_options("adaptive", loss, prob, lam / lmax if lmax > 0 else 0.0, None, {})
    return dict(lam=float(lam), lam_max=float(lmax), scale=float(prob.scale), aty_norm=float(prob.aty_norm), opts=opts,
                n_obs=int(prob.d.sum()), tol=tol)


def scipy_parameters_batch(data, masks, loss, *, tol=1e-4):
    """:func:`clisar_parameters` for every problem of a batch at once, as an expert would write
    it (one batched inverse FFT in complex128 with ``workers``, per-problem medians and maxima
    over the last two axes): the same λ, starting penalty and floors, so that the SciPy
    implementations pay for their own set-up, as ``reconstruct`` and the plan do."""
    from clisar.imaging import rules as _rules
    from clisar.imaging.admm import AdmmOptions

    data = np.asarray(data)
    nb, m, n = data.shape
    masks = np.asarray(masks, bool).reshape(nb, n)
    y = np.where(masks[:, None, :], data, 0).astype(np.complex128)
    aty = sfft.ifft2(y, norm="ortho", workers=WORKERS)
    mag = np.abs(aty).reshape(nb, -1)
    scale = mag.max(axis=1)
    aty_norm = np.sqrt(np.sum(mag * mag, axis=1))
    n_obs = masks.sum(axis=1) * m
    size = m * n
    root = math.sqrt(math.log(max(size, 2)))
    out = []
    if loss == "l2":
        sigma = np.median(mag, axis=1) / math.sqrt(math.log(2.0))
        lmax = scale
    else:  # LAD: λ_max = max|A^H sign(y)|, σ_ψ = √(n_obs/N) (the pivotal scale), ρ₀ = 2/median|y_obs|
        with np.errstate(divide="ignore", invalid="ignore"):
            sgn = np.where(np.abs(y) > 0, y / np.abs(y), 0)
        lmax = np.abs(sfft.ifft2(sgn, norm="ortho", workers=WORKERS)).reshape(nb, -1).max(axis=1)
        sigma = np.sqrt(n_obs / size)
        # (B, N, M): the observed pulses' samples, moduli in the data's precision (as clisar's rule)
        obs = np.abs(np.where(masks[:, None, :], data, 0)).transpose(0, 2, 1)
    for b in range(nb):
        lam = max(_rules.AUTO_FACTOR * root * sigma[b], _rules.AUTO_FLOOR * lmax[b])
        rel = lam / lmax[b] if lmax[b] > 0 else 0.0
        if loss == "l2":
            rho = 2.0 * max(rel, 0.005)
            opts = AdmmOptions(rho=rho, adaptive=True, alpha=1.6, mu=100.0, tau=2.0, balance="relative",
                               support_floor_at=10, rho_min=min(1e-9, rho * 1e-9), rho_max=max(1e9, rho * 1e9))
        else:
            rho = 2.0 / float(np.median(obs[b][masks[b]]))
            opts = AdmmOptions(rho=rho, adaptive=True, alpha=1.6, mu=10.0, tau=2.0, balance="relative",
                               rho_min=min(1e-9, rho * 1e-9), rho_max=max(1e9, rho * 1e9))
        out.append(dict(lam=float(lam), lam_max=float(lmax[b]), scale=float(scale[b]), aty_norm=float(aty_norm[b]),
                        opts=opts, n_obs=int(n_obs[b]), tol=tol))
    return out


class _Timer:
    """Seconds spent in the FFT calls (``fft_s``)."""

    def __init__(self):
        self.fft_s = 0.0


def _sq(a):
    """Per-problem ‖a‖² of a (B, M, N) complex64 array (float32 sums, as in the device kernels)."""
    f = a.view(np.float32).reshape(a.shape[0], -1)
    return np.einsum("bi,bi->b", f, f).astype(np.float64)


def scipy_iadmm_batch(data, masks, params, *, loss="l2", tol=1e-4, max_iter=300, timer=None, compact=0.125):
    """iadmm (``loss`` "l2", separable form, or "lad", 2-D form) on a batch, each problem to its
    own stopping rule.

    ``data`` (B, M, N) complex (zero or anything on missing pulses), ``masks`` (B, N) bool,
    ``params``: one :func:`clisar_parameters` dict per problem, or None to compute them here with
    :func:`scipy_parameters_batch` (part of the solve's time, as in clisar's). ``timer``: a :class:`_Timer`
    whose ``fft_s`` accumulates the time in the FFT calls. ``compact``: compact the arrays to
    the running problems once this fraction of them has stopped.
    Returns (images (B, M, N) complex64 fftshifted in the caller's units, iterations (B,),
    converged (B,), final penalties (B,) in the caller's units).
    """
    if loss not in ("l2", "lad"):
        raise ValueError(f"loss: expected 'l2' or 'lad', got {loss!r}")
    if params is None:  # the λ rule and the starting penalty, vectorised over the batch (timed with the solve)
        params = scipy_parameters_batch(data, masks, loss, tol=tol)
    timer = timer if timer is not None else _Timer()
    data = np.asarray(data)
    nb, m, n = data.shape
    dt = np.complex64
    masks = np.asarray(masks, bool).reshape(nb, n)
    scale = np.array([p["scale"] for p in params])
    o = [p["opts"] for p in params]
    lad = loss == "lad"
    # normalised units (y/scale): ℓ2 λ/scale, ρ unchanged; LAD λ unchanged, ρ·scale
    lam = np.array([p["lam"] for p in params]) / (1.0 if lad else scale)
    unit = scale if lad else np.ones(nb)
    rho = np.array([q.rho for q in o]) * unit
    rho_min = np.array([q.rho_min for q in o]) * unit
    rho_max = np.array([q.rho_max for q in o]) * unit
    floor = np.array([1e-3 * tol * p["aty_norm"] for p in params]) / scale
    alpha = o[0].alpha
    mu, tau, freeze, floor_at, relative = o[0].mu, o[0].tau, o[0].freeze_after, o[0].support_floor_at, o[0].balance == "relative"
    for q in o:
        if (q.alpha, q.mu, q.tau, q.freeze_after, q.support_floor_at, q.balance, q.adapt_every, q.adaptive) != (
                alpha, mu, tau, freeze, floor_at, o[0].balance, 1, True):
            raise ValueError("params: every problem of a batch must use the same adaptive rule settings")
    n_obs = np.array([p["n_obs"] for p in params], float)

    y = np.where(masks[:, None, :], data, 0).astype(dt)
    y /= scale[:, None, None].astype(np.float32)
    dmask = masks[:, None, :].astype(np.float32)  # (B, 1, N): the mask is per pulse
    if lad:
        axes = (-2, -1)
    else:
        t0 = time.perf_counter()
        y = sfft.ifft(y, axis=-2, norm="ortho", overwrite_x=True, workers=WORKERS)  # range compression, once
        timer.fft_s += time.perf_counter() - t0
        axes = (-1,)

    def fwd(a):
        t0 = time.perf_counter()
        out = sfft.fftn(a, axes=axes, norm="ortho", overwrite_x=True, workers=WORKERS)
        timer.fft_s += time.perf_counter() - t0
        return out

    def inv(a):
        t0 = time.perf_counter()
        out = sfft.ifftn(a, axes=axes, norm="ortho", overwrite_x=True, workers=WORKERS)
        timer.fft_s += time.perf_counter() - t0
        return out

    w = np.zeros_like(y)  # the spectrum F(Z − U) going into the x-update
    z = np.zeros_like(y)
    u = np.zeros_like(y)
    v = np.empty_like(y)
    tmp = np.empty_like(y)
    mag = np.empty(y.shape, np.float32)
    if lad:
        r_ = np.zeros_like(y)  # data residual R (zero on missing pulses)
        u1 = np.zeros_like(y)
        y_sq = _sq(y)
    else:
        # x-update on observed pulses: W ← (Y + ρW)/(1 + ρ) = dy + c·W; elsewhere W unchanged
        def factors(rho_, d_):
            c = np.where(d_ > 0, (rho_ / (1 + rho_))[:, None, None], 1.0).astype(np.float32)
            return c

        cw = factors(rho, dmask)
        dy = y * (1 / (1 + rho))[:, None, None].astype(np.float32)

    images = np.zeros((nb, m, n), dt)
    iters = np.full(nb, max_iter, int)
    conv = np.zeros(nb, bool)
    rho_out = np.zeros(nb)
    idx = np.arange(nb)  # problem of each row of the arrays
    live = np.ones(nb, bool)  # row still running (stopped rows ride along until compaction)
    tiny = np.float32(np.finfo(np.float32).tiny)

    def save(rows, k, converged):
        b = idx[rows]
        images[b] = z[rows] * scale[b][:, None, None].astype(np.float32)
        iters[b] = k
        conv[b] = converged
        rho_out[b] = rho[rows] / unit[b]
        live[rows] = False

    for k in range(1, max_iter + 1):
        if lad:
            w = fwd(w)  # F(Z − U2)
            # FX = (D(R + Y − U1) + W)/(D + 1): W + D·(R + Y − U1 − W)/2
            np.add(r_, y, out=tmp)
            tmp -= u1
            tmp -= w
            tmp *= dmask * np.float32(0.5)
            w += tmp  # FX
            # V1 = D(α FX + (1 − α)(R + Y) − Y + U1) = D(α FX + (1 − α)R − αY + U1)
            np.multiply(w, np.float32(alpha), out=v)
            np.multiply(r_, np.float32(1 - alpha), out=tmp)
            v += tmp
            np.multiply(y, np.float32(alpha), out=tmp)
            v -= tmp
            v += u1
            v *= dmask
            # R' = soft(V1, 1/ρ), U1' = V1 − R'
            np.abs(v, out=mag)
            np.maximum(mag, tiny, out=mag)
            np.divide((1 / rho).astype(np.float32)[:, None, None], mag, out=mag)
            np.subtract(1, mag, out=mag)
            np.maximum(mag, 0, out=mag)
            np.multiply(v, mag, out=tmp)  # R'
            np.subtract(v, tmp, out=u1)
            # sums of the data block: |D(FX − Y) − R'|², |R' − R|², D|FX|², |R'|², |U1'|²
            np.subtract(w, y, out=v)
            v *= dmask
            v -= tmp
            f0 = _sq(v)
            np.subtract(tmp, r_, out=v)
            f1 = _sq(v)
            np.multiply(w, dmask, out=v)
            f2 = _sq(v)
            r_, tmp = tmp, r_
            f3 = _sq(r_)
            f4 = _sq(u1)
        else:
            w *= cw
            w += dy
        x = inv(w)  # X (w's buffer)
        # H = αX + (1 − α)Z, V = H + U, Z' = soft(V, λ/ρ), U' = V − Z', W = Z' − U'
        np.multiply(x, np.float32(alpha), out=v)
        np.multiply(z, np.float32(1 - alpha), out=tmp)
        v += tmp
        v += u
        np.abs(v, out=mag)
        np.maximum(mag, tiny, out=mag)
        np.divide((lam[idx] / rho).astype(np.float32)[:, None, None], mag, out=mag)
        np.subtract(1, mag, out=mag)
        np.maximum(mag, 0, out=mag)
        nnz = np.count_nonzero(mag.reshape(mag.shape[0], -1), axis=1)
        np.multiply(v, mag, out=tmp)  # Z'
        np.subtract(v, tmp, out=u)  # U'
        np.subtract(x, tmp, out=v)
        s0 = _sq(v)  # |X − Z'|²
        np.subtract(tmp, z, out=v)
        s1 = _sq(v)  # |Z' − Z|²
        s2 = _sq(x)
        z, tmp = tmp, z
        s3 = _sq(z)
        s4 = _sq(u)
        np.subtract(z, u, out=x)  # W = Z' − U' (in X's buffer)
        w = x
        if lad:
            r = np.sqrt(f0 + s0)
            s = rho * np.sqrt(f1 + s1)
            r_scale = np.maximum(np.maximum(np.sqrt(f2 + s2), np.sqrt(f3 + s3)), np.sqrt(y_sq))
            s_scale = rho * np.sqrt(f4 + s4)
            done = (r <= tol * r_scale + floor[idx]) & (s <= tol * s_scale + rho * floor[idx])
        else:
            r = np.sqrt(s0)
            s = rho * np.sqrt(s1)
            r_scale = np.maximum(np.sqrt(s2), np.sqrt(s3))
            s_scale = rho * np.sqrt(s4)
            done = (r <= tol * r_scale + floor[idx]) & (s <= tol * s_scale + floor[idx])
        done &= live
        if done.any():
            save(np.flatnonzero(done), k, True)
        if not live.any() or k == max_iter:
            break
        # the penalty rule (AdmmOptions.next_rho), per problem
        new = rho
        if k <= freeze:
            if k == floor_at:
                sf = (n_obs[idx] / (m * n)) * np.maximum(1.0 - nnz / np.maximum(n_obs[idx], 1), 0.02)
                new = np.minimum(np.maximum(rho, sf), rho_max[idx])
            else:
                rr, ss = (r / np.maximum(r_scale, 1e-300), s / np.maximum(s_scale, 1e-300)) if relative else (r, s)
                new = np.where(rr > mu * ss, np.minimum(rho * tau, rho_max[idx]),
                               np.where(ss > mu * rr, np.maximum(rho / tau, rho_min[idx]), rho))
        ch = np.flatnonzero((new != rho) & live)
        if ch.size:
            kap = (rho[ch] / new[ch]).astype(np.float32)[:, None, None]
            # U ← κU, and W = Z − U follows: W += (1 − κ)U
            w[ch] += (1 - kap) * u[ch]
            u[ch] *= kap
            if lad:
                u1[ch] *= kap
            rho = rho.copy()
            rho[ch] = new[ch]
            if not lad:
                cw[ch] = factors(rho[ch], dmask[ch])
                dy[ch] = y[ch] * (1 / (1 + rho[ch]))[:, None, None].astype(np.float32)
        # compaction: drop the stopped rows once enough of them have piled up
        stopped = np.count_nonzero(~live)
        if stopped and stopped >= compact * live.size:
            keep = np.flatnonzero(live)
            idx, rho, live = idx[keep], rho[keep], live[keep]
            w, z, u, y, dmask = w[keep], z[keep], u[keep], y[keep], dmask[keep]
            v, tmp, mag = np.empty_like(w), np.empty_like(w), np.empty(w.shape, np.float32)
            if lad:
                r_, u1, y_sq = r_[keep], u1[keep], y_sq[keep]
            else:
                cw, dy = cw[keep], dy[keep]
        if not lad:
            w = fwd(w)
    if live.any():  # the iteration cap
        save(np.flatnonzero(live), max_iter, False)
    return np.fft.fftshift(images, axes=(-2, -1)), iters, conv, rho_out


def scipy_iadmm_chunked(data, masks, params, chunk, *, loss="l2", tol=1e-4, max_iter=300, timer=None):
    """:func:`scipy_iadmm_batch` over consecutive chunks of ``chunk`` problems (a working set
    that stays in cache); the same results, concatenated."""
    outs = [scipy_iadmm_batch(data[i:i + chunk], masks[i:i + chunk], None if params is None else params[i:i + chunk],
                              loss=loss, tol=tol, max_iter=max_iter, timer=timer) for i in range(0, len(data), chunk)]
    return tuple(np.concatenate([o[j] for o in outs]) for j in range(4))
