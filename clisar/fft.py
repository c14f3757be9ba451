"""FFT providers: unitary 2-D transforms of complex device buffers, behind one plan interface.

Three providers:

* ``"vkfft"``: VkFFT through pyvkfft's OpenCL backend. The transform runs on the device; plan
  creation compiles kernels (0.2–2.5 s on PoCL), so plans are cached per (context, shape, dtype).
* ``"host"``: the host's pocketfft (``scipy.fft``, all cores) on the device buffer mapped into
  host memory. On a CPU device the map is zero-copy, so this is the fast path there; on a GPU
  the map moves the data both ways (it works, but slowly).
* ``"mkl"``: Intel MKL's FFT (``mkl_fft``, the optional extra ``clisar[mkl]``) on the mapped
  buffer, in place, like ``"host"``. On the x86 CPUs measured it is 2–3× faster than pocketfft
  (``bench/imaging.py`` prints the FFT pair times of every provider installed).

``"auto"`` chooses by device type: on CPU devices ``"mkl"`` when ``mkl_fft`` is installed, else
``"host"``; on other devices ``"vkfft"`` when pyvkfft (the optional extra ``clisar[gpu]``) is
installed, else ``"host"`` (correct, but each transform then crosses the bus twice).

MKL's OpenMP threads spin for 200 ms after each parallel region by default, which on a CPU
device steals the cores the OpenCL kernels between two transforms run on (measured: a 1024²
ADMM iteration 7.5 ms instead of 5.1 ms). Unless the environment already sets it, the first
MKL plan sets ``KMP_BLOCKTIME=0`` before loading MKL, so its threads sleep as soon as a
transform ends; it has no effect when MKL was loaded earlier (e.g. an MKL build of NumPy).

Convention (both providers, checked by the tests against NumPy): ``forward`` is
``numpy.fft.fft2(x, norm="ortho")`` (kernel ``exp(-j·2π·k·n/L)``) and ``inverse`` is
``numpy.fft.ifft2(x, norm="ortho")``, in place on a C-contiguous (rows, cols) array of complex64
or complex128. Plans with ``ndim=1`` transform each row instead (``numpy.fft.fft(x, axis=-1,
norm="ortho")``), a batch of contiguous 1-D transforms. A plan with ``batch=B`` transforms a
(B, rows, cols) array: B independent transforms of the last two axes (or of every row), one
call (VkFFT's batched plan; pocketfft/MKL over the leading axis, optionally only some problems).
"""

from __future__ import annotations

import abc
import importlib.util
import os
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .device import Device, get_device
from .errors import ClisarTypeError, ClisarValueError, DeviceError, PrecisionError

if TYPE_CHECKING:
    import numpy.typing as npt
    import pyopencl.array as cl_array

__all__ = ["FFT_PROVIDERS", "FFTPlan", "fft_plan", "resolve_provider", "mkl_available", "vkfft_available", "describe_auto", "fft2", "cached_plans", "clear_plan_cache"]

FFT_PROVIDERS = ("auto", "vkfft", "host", "mkl")
_DTYPES = (np.dtype(np.complex64), np.dtype(np.complex128))


def resolve_provider(device: Device, fft: str = "auto") -> str:
    """The concrete provider (``"vkfft"`` or ``"host"``) that ``fft`` names on ``device``."""
    if not isinstance(fft, str) or fft not in FFT_PROVIDERS:
        raise ClisarValueError(f"fft: expected one of {', '.join(repr(p) for p in FFT_PROVIDERS)}, got {fft!r}")
    if fft != "auto":
        return fft
    # Measured on the CI machine class: pocketfft on mapped buffers is 1.7-5x faster than VkFFT
    # on PoCL, and MKL 2-3x faster than pocketfft; on GPUs VkFFT avoids two host transfers per
    # transform.
    if not device.is_cpu:
        return "vkfft" if vkfft_available() else "host"
    return "mkl" if mkl_available() else "host"


def mkl_available() -> bool:
    """True when the optional ``mkl_fft`` package (``pip install 'clisar[mkl]'``) is installed."""
    return importlib.util.find_spec("mkl_fft") is not None


def vkfft_available() -> bool:
    """True when the optional ``pyvkfft`` package (``pip install 'clisar[gpu]'``) is installed."""
    return importlib.util.find_spec("pyvkfft") is not None


def describe_auto(device: Device) -> str:
    """What ``fft="auto"`` uses on ``device``, and what would make it faster (one line)."""
    provider = resolve_provider(device, "auto")
    if device.is_cpu:
        return provider + ("" if provider == "mkl" else " (pocketfft; MKL's FFT is 2-3x faster on x86: pip install 'clisar[mkl]')")
    return provider + ("" if provider == "vkfft" else " (pyvkfft not installed, so transforms cross the bus: "
                       "pip install 'clisar[gpu]')")


class FFTPlan(abc.ABC):
    """A cached in-place unitary 2-D FFT for one (context, shape, dtype).

    Attributes: ``provider`` (``"vkfft"`` / ``"host"`` / ``"mkl"``), ``shape``, ``dtype``, ``ndim`` (2: both
    axes, 1: along each row), ``plan_s`` (seconds
    spent creating the plan, VkFFT kernel compilation or the host's first transform).
    ``forward(a)`` / ``inverse(a)`` transform a ``pyopencl.array.Array`` of that shape and dtype
    in place and return it; commands go on the device's queue in order with its kernels.
    """

    provider = ""

    def __init__(self, device: Device, shape: tuple, dtype: npt.DTypeLike, ndim: int = 2, batch: int = 1):
        self.device = device
        self.shape = tuple(shape)
        self.dtype = np.dtype(dtype)
        self.ndim = int(ndim)
        self.batch = int(batch)
        #: the shape of the arrays the plan transforms: (rows, cols), or (batch, rows, cols)
        self.array_shape = self.shape if self.batch == 1 else (self.batch,) + self.shape
        self.plan_s = 0.0

    def _check(self, a) -> None:
        shape = tuple(a.shape)
        if shape == (1,) + self.shape and self.batch == 1:
            shape = self.shape  # a batch of one
        if shape != self.array_shape or a.dtype != self.dtype or not a.flags.c_contiguous:
            raise ClisarValueError(
                f"array: this {self.provider} plan transforms C-contiguous {self.array_shape} {self.dtype} arrays, "
                f"got shape {tuple(a.shape)} dtype {a.dtype} (c_contiguous={a.flags.c_contiguous})"
            )

    @abc.abstractmethod
    def forward(self, a: cl_array.Array, runs=None) -> cl_array.Array:
        """Forward unitary transform of ``a`` in place; returns ``a``. ``runs``: for a batched
        plan, the (start, stop) ranges of problems to transform (None: all); a provider may
        transform more (VkFFT transforms the whole batch)."""

    @abc.abstractmethod
    def inverse(self, a: cl_array.Array, runs=None) -> cl_array.Array:
        """Inverse unitary transform of ``a`` in place; returns ``a`` (``runs`` as for forward)."""

    def __repr__(self) -> str:
        return f"<FFTPlan {self.provider} {self.array_shape} {self.dtype} {self.ndim}-D plan {self.plan_s:.3f} s>"


class _VkFFTPlan(FFTPlan):
    provider = "vkfft"

    def __init__(self, device, shape, dtype, ndim=2, batch=1):
        super().__init__(device, shape, dtype, ndim, batch)
        try:
            from pyvkfft.opencl import VkFFTApp
        except ImportError as exc:  # pyvkfft is the optional extra clisar[gpu]
            raise DeviceError(f"fft: 'vkfft' needs pyvkfft with its OpenCL backend ({exc}); pip install 'clisar[gpu]', "
                              "or use fft='host'") from None
        t0 = time.perf_counter()
        try:
            self._app = VkFFTApp(self.array_shape, self.dtype, queue=device.queue, ndim=self.ndim, inplace=True,
                                 norm="ortho")
        except Exception as exc:  # VkFFT reports unsupported sizes/devices with assorted exception types
            raise DeviceError(
                f"fft: VkFFT cannot plan a {self.array_shape} {self.dtype} transform on {device.info.describe()}: {exc}; "
                f"use fft='host'"
            ) from None
        self.plan_s = time.perf_counter() - t0

    def forward(self, a, runs=None):
        self._check(a)
        self._app.fft(a if a.shape == self.array_shape else a.reshape(self.array_shape), queue=self.device.queue)
        return a

    def inverse(self, a, runs=None):
        self._check(a)
        self._app.ifft(a if a.shape == self.array_shape else a.reshape(self.array_shape), queue=self.device.queue)
        return a


def _host_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class _HostPlan(FFTPlan):
    """pocketfft (``scipy.fft``, all cores) on the buffer mapped into host memory, in place."""

    provider = "host"

    def __init__(self, device, shape, dtype, ndim=2, batch=1):
        super().__init__(device, shape, dtype, ndim, batch)
        self._axes = (-2, -1) if self.ndim == 2 else (-1,)
        self.workers = _host_workers()
        t0 = time.perf_counter()
        self._load()
        # host libraries cache twiddle factors (pocketfft) or commit descriptors (MKL) per shape
        # on first use: pay that here, not in a solver loop
        scratch = np.zeros(self.array_shape, self.dtype)
        self._transform(scratch, True)
        self._transform(scratch, False)
        self.plan_s = time.perf_counter() - t0

    def _load(self) -> None:
        import scipy.fft

        self._fwd, self._inv = scipy.fft.fftn, scipy.fft.ifftn

    def _transform(self, view: np.ndarray, forward: bool) -> None:
        """Transform the host array ``view`` in place."""
        fn = self._fwd if forward else self._inv
        out = fn(view, axes=self._axes, norm="ortho", overwrite_x=True, workers=self.workers)
        if not np.shares_memory(out, view):  # scipy writes in place for contiguous complex input
            view[...] = out

    def _run(self, a, forward: bool, runs=None):
        import pyopencl as cl

        self._check(a)
        queue = self.device.queue
        view, _ = cl.enqueue_map_buffer(queue, a.base_data, cl.map_flags.READ | cl.map_flags.WRITE,
                                        a.offset, self.array_shape, self.dtype, is_blocking=True)
        try:
            if runs is None or self.batch == 1:
                self._transform(view, forward)
            else:  # only the problems still iterating (each run is a contiguous block of them)
                for start, stop in runs:
                    self._transform(view[start:stop], forward)
        finally:
            view.base.release(queue)
        return a

    def forward(self, a, runs=None):
        return self._run(a, True, runs)

    def inverse(self, a, runs=None):
        return self._run(a, False, runs)


class _MklPlan(_HostPlan):
    """Intel MKL's FFT (``mkl_fft``) on the mapped buffer, written in place through ``out=``."""

    provider = "mkl"

    def _load(self) -> None:
        if not mkl_available():
            raise DeviceError("fft: 'mkl' needs the optional package mkl_fft; pip install 'clisar[mkl]' (x86-64), "
                              "or use fft='host'")
        # before MKL's OpenMP runtime starts: sleeping, not spinning, threads (module docstring)
        os.environ.setdefault("KMP_BLOCKTIME", "0")
        import mkl_fft

        if self.ndim == 2:
            self._fwd = lambda v: mkl_fft.fftn(v, axes=(-2, -1), norm="ortho", out=v)
            self._inv = lambda v: mkl_fft.ifftn(v, axes=(-2, -1), norm="ortho", out=v)
        else:
            self._fwd = lambda v: mkl_fft.fft(v, axis=-1, norm="ortho", out=v)
            self._inv = lambda v: mkl_fft.ifft(v, axis=-1, norm="ortho", out=v)

    def _transform(self, view: np.ndarray, forward: bool) -> None:
        out = (self._fwd if forward else self._inv)(view)
        if not np.shares_memory(out, view):  # pragma: no cover - out= is honoured for C-contiguous arrays
            view[...] = out


_PLANS: dict = {}
_PLANS_LOCK = threading.Lock()


def fft_plan(device: Any = None, shape: tuple[int, int] | None = None, dtype: npt.DTypeLike = np.complex64,
             fft: str = "auto", ndim: int = 2, batch: int = 1) -> FFTPlan:
    """The cached plan for an in-place unitary FFT of a (rows, cols) array of ``dtype``.

    ``fft``: ``"auto"`` | ``"vkfft"`` | ``"host"`` | ``"mkl"`` (see the module docstring). ``ndim``: 2 (the
    2-D transform) or 1 (a 1-D transform of every row). ``batch``: B > 1 plans B transforms of
    a (B, rows, cols) array in one call. complex128 with ``"vkfft"`` needs cl_khr_fp64 on the
    device.
    """
    dev = get_device(device)
    provider = resolve_provider(dev, fft)
    if shape is None or len(tuple(shape)) != 2 or any((not isinstance(s, (int, np.integer))) or s < 1 for s in shape):
        raise ClisarValueError(f"shape: expected two positive integers (rows, cols), got {shape!r}")
    shape = (int(shape[0]), int(shape[1]))
    if ndim not in (1, 2) or isinstance(ndim, bool):
        raise ClisarValueError(f"ndim: expected 1 (along rows) or 2, got {ndim!r}")
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise ClisarValueError(f"batch: expected a positive integer (problems per call), got {batch!r}")
    dt = np.dtype(dtype)
    if dt not in _DTYPES:
        raise ClisarTypeError(f"dtype: expected complex64 or complex128, got {dt}")
    if provider == "vkfft" and dt == np.complex128 and not dev.fp64:
        raise PrecisionError(f"dtype: complex128 FFTs with fft='vkfft' need cl_khr_fp64, which {dev.info.describe()} lacks; use complex64 or fft='host'")
    key = (dev.context.int_ptr, dev.queue.int_ptr, shape, dt.str, provider, int(ndim), int(batch))
    with _PLANS_LOCK:
        plan = _PLANS.get(key)
        if plan is None:
            cls = {"vkfft": _VkFFTPlan, "host": _HostPlan, "mkl": _MklPlan}[provider]
            plan = cls(dev, shape, dt, int(ndim), int(batch))
            _PLANS[key] = plan
    if plan.device is not dev:  # an emulated twin shares the queue: return a view bound to it
        twin = object.__new__(type(plan))
        twin.__dict__.update(plan.__dict__)
        twin.device = dev
        return twin
    return plan


def cached_plans() -> int:
    """How many plans the cache holds (each (context, shape, dtype, provider, ndim) once)."""
    with _PLANS_LOCK:
        return len(_PLANS)


def clear_plan_cache() -> None:
    """Drop every cached plan (frees VkFFT's device resources)."""
    with _PLANS_LOCK:
        _PLANS.clear()


def fft2(x, *, inverse: bool = False, device=None, fft: str = "auto") -> np.ndarray:
    """Unitary 2-D FFT of a host array through a provider (upload, transform, download).

    ``x``: (rows, cols) complex64 or complex128 (real input is promoted). Returns a new array of
    the same dtype: ``numpy.fft.fft2(x, norm="ortho")`` or, with ``inverse``, ``ifft2``.
    """
    import pyopencl.array as cla

    a = np.asarray(x)
    if a.ndim != 2 or a.size == 0:
        raise ClisarValueError(f"x: expected a non-empty 2-D array, got shape {a.shape}")
    if a.dtype == np.float32:
        a = a.astype(np.complex64)
    elif a.dtype in (np.float64,) or np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.complex128)
    if a.dtype not in _DTYPES:
        raise ClisarTypeError(f"x: expected complex64 or complex128 (or real float), got dtype {a.dtype}")
    plan = fft_plan(device, a.shape, a.dtype, fft)
    buf = cla.to_device(plan.device.queue, np.ascontiguousarray(a))
    (plan.inverse if inverse else plan.forward)(buf)
    return buf.get(queue=plan.device.queue)
