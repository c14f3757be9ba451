"""Synthetic imaging data shared by the imaging test modules: on-grid point targets through the
unitary 2-D DFT (no echo engine), and the error norms the tests compare with."""

import math

import numpy as np


def scene(r, c, k, *, seed=0, frac=0.5, noise=0.0, dtype=np.complex128):
    """(data (r, c), per-pulse mask (c,), truth (r, c) fftshifted) for k on-grid targets."""
    rng = np.random.default_rng(seed)
    truth = np.zeros((r, c), np.complex128)
    cells = rng.choice(r * c, k, replace=False)
    truth.ravel()[cells] = (1 + rng.random(k)) * np.exp(2j * np.pi * rng.random(k))
    data = np.fft.fft2(np.fft.ifftshift(truth), norm="ortho")
    if noise:
        data = data + noise * (rng.standard_normal(data.shape) + 1j * rng.standard_normal(data.shape)) / math.sqrt(2)
    mask = np.zeros(c, bool)
    mask[rng.choice(c, max(1, int(round(frac * c))), replace=False)] = True
    return data.astype(dtype), mask, truth


def rel(a, b):
    """Relative L2 difference ‖a − b‖/‖b‖."""
    return np.linalg.norm(np.asarray(a) - np.asarray(b)) / max(np.linalg.norm(np.asarray(b)), 1e-300)


def dtypes_for(device):
    return [np.complex64] + ([np.complex128] if device.fp64 else [])
