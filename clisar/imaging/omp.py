"""2-D orthogonal matching pursuit on complex data (after Fang, Huang & Wu, arXiv:1101.5755).

Atoms are the columns of ``A = P·F``: a_p = the observed samples of the 2-D complex exponential
of image bin p; all have the same norm ``√(|Ω|/(RC))``. One iteration:

1. correlations ``c = A^H r`` for all atoms at once: the masked residual spectrum through one
   inverse FFT; pick ``j = argmax |c|``;
2. least-squares refit on the support S: ``G_SS x = (A^H y)_S`` with the Gram matrix
   ``G_ik = ifft2(P)[(i − k) mod (R, C)]`` (the mask's spectrum: no atom is ever formed), solved
   by an incremental Cholesky factor (one new row per atom: O(s²) per iteration);
3. residual ``r = P·(y − F(X_S))``: one forward FFT of the s-sparse image.

Stops (converged) when no atom correlates with the residual above ``threshold`` — the noise
rule: ``max|A^H r| ≤ threshold``, the greedy counterpart of the lasso's optimality condition,
with the threshold at the noise level (:mod:`clisar.imaging.rules`) — or when ``‖r‖ ≤
tol·‖y‖``; and also after ``max_atoms`` atoms (a cap), when the best atom is already in the
support or its correlation vanishes (nothing left to explain), or when the new atom is
numerically dependent on the support (Cholesky pivot ≤ 1e-10·‖a‖²).

:func:`solve_numpy` is the independent reference: explicit atoms and ``numpy.linalg.lstsq``
on the observed samples (O(|Ω|·s²) per iteration, for tests and modest sizes).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["solve_numpy", "solve_device"]

_PIVOT_RTOL = 1e-10


def solve_numpy(y, d, *, max_atoms, tol, recorder=None, threshold=0.0):
    """Reference OMP. Returns (X, iterations, converged, support (flat unshifted indices))."""
    rr, cc = y.shape
    rows, cols = np.nonzero(d)
    yo = y[rows, cols].astype(np.complex128)
    ynorm = np.linalg.norm(yo)
    res = yo.copy()
    support: list[int] = []
    atoms: list[np.ndarray] = []
    coef = np.zeros(0, np.complex128)
    converged = False
    k = 0
    for k in range(1, max_atoms + 1):
        full = np.zeros((rr, cc), np.complex128)
        full[rows, cols] = res
        corr = np.fft.ifft2(full, norm="ortho")
        j = int(np.argmax(np.abs(corr)))
        if np.abs(corr.ravel()[j]) <= threshold:
            k -= 1
            converged = True  # nothing above the noise is left
            break
        if j in support or np.abs(corr.ravel()[j]) <= 1e-14 * max(ynorm, 1e-300):
            k -= 1
            break
        p, q = divmod(j, cc)
        atom = np.exp(-2j * np.pi * (rows * p / rr + cols * q / cc)) / math.sqrt(rr * cc)
        trial = np.column_stack(atoms + [atom])
        if np.linalg.matrix_rank(trial) < trial.shape[1]:
            k -= 1
            break
        atoms.append(atom)
        support.append(j)
        coef = np.linalg.lstsq(trial, yo, rcond=None)[0]
        res = yo - trial @ coef
        rn = np.linalg.norm(res)
        stop = False
        if recorder is not None:
            stop = recorder.add(k, objective=0.5 * rn * rn, primal_residual=rn)
        if rn <= tol * ynorm:
            converged = True
            break
        if stop:
            break
    else:
        converged = threshold <= 0  # the sparsity level is the rule only without the noise threshold
    x = np.zeros(rr * cc, np.complex128)
    x[support] = coef
    return x.reshape(rr, cc), k, converged, np.asarray(support, dtype=np.int64)


def solve_device(ops, y_n, d, *, max_atoms, tol, recorder=None, scale=1.0, threshold_n=0.0):
    """OMP with correlations and residuals on the device; the s × s refit on the host in
    complex128. Returns (X_n, iterations, converged, support)."""
    from scipy.linalg import solve_triangular

    rr, cc = y_n.shape
    Y = ops.to_device(y_n.astype(ops.dtype))
    D = ops.to_device(d.astype(np.uint8))
    W = ops.to_device(y_n.astype(ops.dtype))
    ops.plan.inverse(W)
    c0 = ops.get(W).ravel().astype(np.complex128)  # A^H y
    gram = np.fft.ifft2(d.astype(np.float64))  # G_ik = gram[(i - k) mod (R, C)]
    g00 = float(gram[0, 0].real)
    ynorm = float(np.linalg.norm(y_n[d]))
    smax = max(1, min(max_atoms, rr * cc))
    L = np.zeros((smax, smax), np.complex128)
    zv = np.zeros(smax, np.complex128)
    sup_r = np.zeros(smax, np.int64)
    sup_c = np.zeros(smax, np.int64)
    support: list[int] = []
    chosen: set[int] = set()
    idx_dev = ops.cla.zeros(ops.queue, smax, np.int32)
    val_dev = ops.cla.zeros(ops.queue, smax, ops.dtype)
    idx_host = np.zeros(smax, np.int32)
    vals_host = np.zeros(smax, ops.dtype)
    coef = np.zeros(0, np.complex128)
    converged = False
    k = 0
    for k in range(1, max_atoms + 1):
        j, best = ops.argmax_clear(W)  # W is zero afterwards; the queue is drained
        s = len(support)
        if best <= threshold_n * threshold_n:
            k -= 1
            converged = True  # nothing above the noise is left
            break
        if j in chosen or best <= (1e-14 * max(ynorm, 1e-300)) ** 2:
            k -= 1
            break
        p, q = divmod(j, cc)
        b = gram[(sup_r[:s] - p) % rr, (sup_c[:s] - q) % cc]  # G[S, j]
        w = solve_triangular(L[:s, :s], b, lower=True) if s else np.zeros(0, np.complex128)
        piv = g00 - float(np.vdot(w, w).real)
        if piv <= _PIVOT_RTOL * g00:
            k -= 1
            break
        L[s, :s] = np.conj(w)
        L[s, s] = math.sqrt(piv)
        zv[s] = (c0[j] - np.vdot(w, zv[:s])) / L[s, s]
        sup_r[s], sup_c[s] = p, q
        support.append(j)
        chosen.add(j)
        s += 1
        coef = solve_triangular(L[:s, :s], zv[:s], lower=True, trans="C")
        idx_host[s - 1] = j
        vals_host[:s] = coef
        ops.scatter(W, idx_dev, val_dev, idx_host, vals_host, s)
        ops.plan.forward(W)
        ops.fourier_update(W, Y, D, 1.0, -1.0, 0.0, slot=0)  # W <- P (y - F X_S)
        ops.plan.inverse(W)  # correlations for the next atom
        (fs,) = ops.sums(0)
        rn = math.sqrt(fs[0])
        stop = False
        if recorder is not None:
            stop = recorder.add(k, objective=0.5 * fs[0] * scale * scale, primal_residual=rn * scale)
        if rn <= tol * ynorm:
            converged = True
            break
        if stop:
            break
    else:
        converged = threshold_n <= 0  # the sparsity level is the rule only without the noise threshold
    x = np.zeros(rr * cc, np.complex128)
    x[support] = coef
    return x.reshape(rr, cc), k, converged, np.asarray(support, dtype=np.int64)
