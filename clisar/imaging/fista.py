"""FISTA (Beck & Teboulle 2009) for ``min_X ½‖P·F(X) − y‖² + λ‖X‖₁``: the baseline and the
cross-check of the ADMM minimiser; also with the Huber data term ``Σ h_δ(P·F(X) − y)``.

With the unitary masked DFT ``‖A‖ = 1``, so the step is 1 (the Huber function's second
derivative is at most 1 too) and the gradient step is a map in the Fourier domain:
``V − A^H ψ(A·V − y) = F^H[P ? F(V) − ψ(F(V) − y) : F(V)]`` with ψ(r) = r (ℓ2: the projection
``P ? y : F(V)``) or the clipped residual ψ(r) = r·min(1, δ/|r|) (Huber). One iteration:

    G = F^H[F(V) − P·ψ(F(V) − y)]
    X' = soft(G, λ)
    t' = (1 + sqrt(1 + 4t²)) / 2,   V' = X' + ((t − 1)/t')·(X' − X)

Stopping: ``‖X' − X‖ ≤ tol·‖X'‖ + 1e-3·tol·‖A^H y‖``. The history's objective is evaluated
at V (the point whose spectrum the iteration computes anyway); the result's objective is the
exact one at the returned X. The LAD loss is not smooth: FISTA does not apply to it.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["solve_numpy", "solve_device"]


def solve_numpy(y, d, lam, *, max_iter, tol, truth=None, recorder=None, delta=None):
    """Reference FISTA, complex128; ``delta``: the Huber threshold (None: ℓ2). Returns
    (X, iterations, converged)."""
    y = np.where(d, y, 0).astype(np.complex128)
    x = np.zeros_like(y)
    v = np.zeros_like(y)
    t = 1.0
    floor = 1e-3 * tol * np.linalg.norm(np.fft.ifft2(y, norm="ortho"))
    tnorm2 = None if truth is None else float(np.sum(np.abs(truth) ** 2))
    converged = False
    k = 0
    for k in range(1, max_iter + 1):
        fv = np.fft.fft2(v, norm="ortho")
        misfit = np.where(d, fv - y, 0)
        mm = np.abs(misfit)
        if delta is None:
            obj_v = 0.5 * np.sum(mm ** 2) + lam * np.abs(v).sum()
            psi = misfit
        else:
            obj_v = np.sum(np.where(mm <= delta, 0.5 * mm ** 2, delta * (mm - 0.5 * delta))) + lam * np.abs(v).sum()
            psi = misfit * np.minimum(1.0, delta / np.maximum(mm, 1e-300))
        g = v - np.fft.ifft2(psi, norm="ortho")
        mag = np.abs(g)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_new = np.where(mag > lam, g * (1 - lam / mag), 0)
        t_new = 0.5 * (1 + math.sqrt(1 + 4 * t * t))
        v = x_new + ((t - 1) / t_new) * (x_new - x)
        step = np.linalg.norm(x_new - x)
        x, t = x_new, t_new
        stop = False
        if recorder is not None:
            nm = math.nan if tnorm2 is None else float(np.sum(np.abs(x - truth) ** 2) / tnorm2)
            stop = recorder.add(k, objective=obj_v, primal_residual=step, penalty=1.0, nmse=nm)
        if step <= tol * np.linalg.norm(x) + floor:
            converged = True
            break
        if stop:
            break
    return x, k, converged


def solve_device(ops, y_n, d, lam_n, *, max_iter, tol, floor_n, truth_n=None, recorder=None, scale=1.0, delta_n=None):
    """FISTA on the device on data normalised by ``scale`` (``delta_n``: the Huber threshold in
    those units, None: ℓ2); returns (X_n, iterations, converged)."""
    Y = ops.to_device(y_n.astype(ops.dtype))
    D = ops.to_device(d.astype(np.uint8))
    T = None if truth_n is None else ops.to_device(truth_n.astype(ops.dtype))
    tnorm2 = None if truth_n is None else float(np.sum(np.abs(truth_n.astype(np.complex128)) ** 2))
    W, X = ops.zeros(), ops.zeros()  # W holds V between iterations
    t = 1.0
    v_l1 = 0.0
    converged = False
    k = 0
    s2 = scale * scale
    for k in range(1, max_iter + 1):
        ops.plan.forward(W)
        if delta_n is None:
            ops.fourier_update(W, Y, D, 1.0, 0.0, 1.0, slot=0)
        else:
            ops.huber_gradient(W, Y, D, delta_n, slot=0)
        ops.plan.inverse(W)
        t_new = 0.5 * (1 + math.sqrt(1 + 4 * t * t))
        ops.fista_shrink(W, X, T, lam_n, (t - 1) / t_new, slot=1)
        fs, ss = ops.sums(0, 1)
        t = t_new
        step = math.sqrt(ss[0])
        stop = False
        if recorder is not None:
            nm = math.nan if tnorm2 is None else ss[4] / tnorm2
            data_term = 0.5 * fs[0] if delta_n is None else fs[0]
            stop = recorder.add(k, objective=(data_term + lam_n * v_l1) * s2, primal_residual=step * scale,
                                penalty=1.0, nmse=nm)
        v_l1 = ss[3]
        if step <= tol * math.sqrt(ss[1]) + floor_n:
            converged = True
            break
        if stop:
            break
    return ops.get(X), k, converged
