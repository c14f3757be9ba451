"""FFT providers against NumPy's unitary FFT: every provider on every device (MKL where the
optional mkl_fft is installed), odd and even sizes, 1-D and 2-D plans, single and double
precision, plan caching and error messages."""

import numpy as np
import pyopencl.array as cla
import pytest

from clisar import fft as cfft
from clisar.errors import ClisarTypeError, ClisarValueError, DeviceError, PrecisionError

# relative L2 tolerance per precision (pyvkfft's accuracy table: ~2e-6 + 5e-7·log10 N in single)
TOL = {np.complex64: 2e-6, np.complex128: 1e-13}


def _rand(shape, dtype, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.standard_normal(shape) + 1j * rng.standard_normal(shape)).astype(dtype)


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


needs_vkfft = pytest.mark.skipif(not cfft.vkfft_available(), reason="pyvkfft (the optional extra clisar[gpu]) not installed")
needs_mkl = pytest.mark.skipif(not cfft.mkl_available(), reason="mkl_fft (the optional extra clisar[mkl]) not installed")

# keep VkFFT plans few: each compiles kernels on PoCL (0.2-2.5 s)
CASES = [("host", (32, 48), np.complex64), ("host", (33, 47), np.complex64), ("host", (33, 47), np.complex128),
         pytest.param("vkfft", (32, 48), np.complex64, marks=needs_vkfft),
         pytest.param("vkfft", (33, 47), np.complex64, marks=needs_vkfft),
         pytest.param("vkfft", (32, 48), np.complex128, marks=needs_vkfft),
         pytest.param("mkl", (32, 48), np.complex64, marks=needs_mkl),
         pytest.param("mkl", (33, 47), np.complex64, marks=needs_mkl),
         pytest.param("mkl", (33, 47), np.complex128, marks=needs_mkl)]


@pytest.mark.parametrize("provider,shape,dtype", CASES, ids=lambda v: str(v))
def test_forward_inverse_match_numpy(device, provider, shape, dtype):
    if dtype == np.complex128 and provider == "vkfft" and not device.fp64:
        pytest.skip("no fp64")
    x = _rand(shape, dtype)
    tol = TOL[dtype] * (1 + 0.5 * np.log10(x.size))
    f = cfft.fft2(x, device=device, fft=provider)
    assert f.dtype == dtype
    assert _rel(f, np.fft.fft2(x.astype(np.complex128), norm="ortho")) < tol
    b = cfft.fft2(x, inverse=True, device=device, fft=provider)
    assert _rel(b, np.fft.ifft2(x.astype(np.complex128), norm="ortho")) < tol
    # round trip on one buffer, in place
    plan = cfft.fft_plan(device, shape, dtype, provider)
    buf = cla.to_device(device.queue, x)
    plan.inverse(plan.forward(buf))
    assert _rel(buf.get(), x) < 2 * tol
    assert plan.provider == provider and plan.plan_s >= 0


def test_providers_agree_and_leave_neighbours_untouched(device):
    """Every provider transforms exactly its own array; a sentinel buffer beside it is unchanged."""
    x = _rand((32, 48), np.complex64, seed=3)
    outs = []
    for provider in ("host",) + (("vkfft",) if cfft.vkfft_available() else ()) + (("mkl",) if cfft.mkl_available() else ()):
        plan = cfft.fft_plan(device, x.shape, x.dtype, provider)
        a = cla.to_device(device.queue, x)
        sentinel = cla.to_device(device.queue, np.full(16, 7 + 7j, np.complex64))
        plan.forward(a)
        outs.append(a.get())
        assert np.all(sentinel.get() == 7 + 7j)
    for out in outs[1:]:
        assert _rel(out, outs[0]) < 1e-5


def test_auto_picks_by_device_type(device):
    expected = ("mkl" if cfft.mkl_available() else "host") if device.is_cpu else ("vkfft" if cfft.vkfft_available() else "host")
    assert cfft.resolve_provider(device, "auto") == expected
    assert cfft.fft_plan(device, (32, 48), np.complex64, "auto").provider == expected


def test_plans_are_cached(device):
    a = cfft.fft_plan(device, (32, 48), np.complex64, "host")
    b = cfft.fft_plan(device, (32, 48), np.complex64, "host")
    assert a is b
    c = cfft.fft_plan(device, (32, 48), np.complex128, "host")
    assert c is not a


def test_emulated_device_shares_plans(device):
    twin = device.emulate(fp64=False)
    plan = cfft.fft_plan(twin, (32, 48), np.complex64, "host")
    assert plan.device is twin
    with pytest.raises(PrecisionError, match="complex128.*cl_khr_fp64"):
        cfft.fft_plan(twin, (32, 48), np.complex128, "vkfft")


def test_errors_name_the_argument(device):
    with pytest.raises(ClisarValueError, match="fft: expected one of 'auto', 'vkfft', 'host', 'mkl', got 'fftw'"):
        cfft.fft_plan(device, (8, 8), np.complex64, "fftw")
    with pytest.raises(ClisarValueError, match="shape: expected two positive integers"):
        cfft.fft_plan(device, (8, 0), np.complex64, "host")
    with pytest.raises(ClisarTypeError, match="dtype: expected complex64 or complex128, got float32"):
        cfft.fft_plan(device, (8, 8), np.float32, "host")
    plan = cfft.fft_plan(device, (32, 48), np.complex64, "host")
    wrong = cla.zeros(device.queue, (48, 32), np.complex64)
    with pytest.raises(ClisarValueError, match=r"array: this host plan transforms C-contiguous \(32, 48\) complex64"):
        plan.forward(wrong)
    with pytest.raises(ClisarValueError, match="x: expected a non-empty 2-D array"):
        cfft.fft2(np.zeros(5, np.complex64), device=device)
    with pytest.raises(ClisarTypeError, match="x: expected complex64 or complex128"):
        cfft.fft2(np.zeros((4, 4), np.complex256 if hasattr(np, "complex256") else object), device=device)


@pytest.mark.parametrize("provider", ["host", pytest.param("vkfft", marks=needs_vkfft), pytest.param("mkl", marks=needs_mkl)])
@pytest.mark.parametrize("dtype", [np.complex64, np.complex128])
def test_row_plans_match_numpy(device, provider, dtype):
    """ndim=1 plans (the separable solvers' transforms) are numpy.fft.fft along each row."""
    if dtype == np.complex128 and provider == "vkfft" and not device.fp64:
        pytest.skip("no fp64 on this device")
    x = _rand((12, 40), dtype, seed=4)
    plan = cfft.fft_plan(device, x.shape, dtype, provider, ndim=1)
    buf = cla.to_device(device.queue, x)
    plan.forward(buf)
    tol = TOL[dtype]
    assert _rel(buf.get(), np.fft.fft(x, axis=-1, norm="ortho")) < tol
    plan.inverse(buf)
    assert _rel(buf.get(), x) < 2 * tol


def test_mkl_without_the_extra_is_a_clear_error(device, monkeypatch):
    monkeypatch.setattr(cfft, "mkl_available", lambda: False)
    assert cfft.resolve_provider(device, "auto") == ("host" if device.is_cpu else "vkfft")
    with pytest.raises(DeviceError, match=r"fft: 'mkl' needs the optional package mkl_fft; pip install 'clisar\[mkl\]'"):
        cfft.fft_plan(device, (7, 5), np.complex64, "mkl")


@needs_mkl
def test_mkl_threads_sleep_between_transforms(device):
    """The MKL plan leaves KMP_BLOCKTIME set (0 unless the user chose a value): spinning OpenMP
    threads would take the cores from the OpenCL kernels between two transforms."""
    import os

    cfft.fft_plan(device, (8, 6), np.complex64, "mkl")
    assert "KMP_BLOCKTIME" in os.environ
