"""OpenCL device choice, capabilities and program building (the ground floor: no clisar imports
other than the error types).

Selection order (:func:`get_device`): the ``device=`` argument, then the ``CLISAR_DEVICE``
environment variable, then pyopencl's ``PYOPENCL_CTX`` (a bare platform index ``"P"`` meaning its
first device), then the first GPU, then the first CPU. A selection string is either ``"P:D"``
(indices into :func:`devices`' listing, the same as pyopencl's: platforms in
``pyopencl.get_platforms()`` order) or a case-insensitive substring of the platform name,
platform version, device name or vendor, or a device type (``gpu``, ``cpu``, ``accelerator``). When several devices match (two PoCL builds may be installed side by side),
the choice is deterministic: GPUs before accelerators before CPUs, then the newest platform
version, then listing order.
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import os
import re
import tempfile
import threading
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import DeviceError, DeviceNotFoundError, KernelBuildError, PrecisionError

if TYPE_CHECKING:
    from collections.abc import Hashable

    import pyopencl as cl

_LOG = logging.getLogger("clisar")

__all__ = ["DeviceInfo", "Device", "devices", "get_device", "find_device", "device_for_precision", "kernel_dir"]

ENV_VAR = "CLISAR_DEVICE"
PYOPENCL_ENV_VAR = "PYOPENCL_CTX"
#: what to install when no OpenCL device is found
NO_DEVICE_HINT = (
    "install an OpenCL driver: PoCL for CPUs (Debian/Ubuntu package pocl-opencl-icd, or without root "
    "`pip install 'clisar[pocl]'` in this environment: PoCL's wheel) or your GPU vendor's driver with its OpenCL ICD")
_TYPE_RANK = {"GPU": 0, "ACCELERATOR": 1, "CPU": 2}


def _cl():
    # pyopencl is imported lazily so that `clisar --help` and pure-NumPy paths work without a driver.
    import pyopencl as cl

    return cl


@dataclasses.dataclass(frozen=True)
class DeviceInfo:
    """What one OpenCL device offers. ``index`` is ``"P:D"`` in :func:`devices`' order."""

    index: str
    platform: str
    platform_version: str
    name: str
    vendor: str
    type: str
    version: str
    driver_version: str
    compute_units: int
    global_mem_bytes: int
    max_alloc_bytes: int
    fp64: bool

    def describe(self) -> str:
        """One line naming the device, for messages and reports."""
        return f"{self.name} [{self.type}] on {self.platform} ({self.platform_version}), device {self.index}"


def _type_name(cl_device) -> str:
    cl = _cl()
    t = cl_device.type
    if t & cl.device_type.GPU:
        return "GPU"
    if t & cl.device_type.ACCELERATOR:
        return "ACCELERATOR"
    if t & cl.device_type.CPU:
        return "CPU"
    return "OTHER"


def _has_fp64(cl_device) -> bool:
    try:
        return bool(cl_device.double_fp_config) and "cl_khr_fp64" in cl_device.extensions
    except Exception:  # some drivers raise for an unsupported query instead of returning 0
        return False


def _platforms():
    """Platforms in pyopencl's order, so that "P:D" means what it means in PYOPENCL_CTX."""
    cl = _cl()
    try:
        return cl.get_platforms()
    except cl.Error:  # the ICD loader reports "no platform" as an error
        return []


def _enumerate():
    """[(DeviceInfo, cl.Device)] for every device of every platform."""
    out = []
    for p_i, platform in enumerate(_platforms()):
        try:
            devs = platform.get_devices()
        except _cl().Error:
            devs = []
        for d_i, dev in enumerate(devs):
            info = DeviceInfo(
                index=f"{p_i}:{d_i}",
                platform=platform.name.strip(),
                platform_version=platform.version.strip(),
                name=dev.name.strip(),
                vendor=dev.vendor.strip(),
                type=_type_name(dev),
                version=dev.version.strip(),
                driver_version=dev.driver_version.strip(),
                compute_units=int(dev.max_compute_units),
                global_mem_bytes=int(dev.global_mem_size),
                max_alloc_bytes=int(dev.max_mem_alloc_size),
                fp64=_has_fp64(dev),
            )
            out.append((info, dev))
    return out


def devices() -> list[DeviceInfo]:
    """Every OpenCL device visible to this process, in a deterministic order."""
    return [info for info, _ in _enumerate()]


def _version_key(text: str) -> tuple:
    return tuple(int(x) for x in re.findall(r"\d+", text)[:4])


def _select(selection: str | None):
    entries = _enumerate()
    if not entries:
        raise DeviceNotFoundError(f"no OpenCL device found: {NO_DEVICE_HINT}")
    listing = "; ".join(f"{i.index} {i.name} [{i.type}] ({i.platform_version})" for i, _ in entries)
    if selection is None or selection.strip() == "":
        matches = [e for e in entries if e[0].type == "GPU"] or [e for e in entries if e[0].type == "CPU"] or entries
        return matches[0]
    sel = selection.strip()
    if re.fullmatch(r"\d+:\d+", sel):
        for e in entries:
            if e[0].index == sel:
                return e
        raise DeviceNotFoundError(f"device index {sel!r} does not exist; expected one of: {listing}")
    needle = sel.lower()
    if needle in ("gpu", "cpu", "accelerator"):
        matches = [e for e in entries if e[0].type.lower() == needle]
    else:
        matches = [
            e
            for e in entries
            if needle in " ".join((e[0].platform, e[0].platform_version, e[0].name, e[0].vendor)).lower()
        ]
    if not matches:
        raise DeviceNotFoundError(
            f"no OpenCL device matches {sel!r} (a 'P:D' index, a device type gpu/cpu/accelerator, "
            f"or a substring of the platform, version or device name); available: {listing}"
        )
    order = {e[0].index: i for i, e in enumerate(entries)}
    matches.sort(
        key=lambda e: (
            _TYPE_RANK.get(e[0].type, 3),
            tuple(-v for v in _version_key(e[0].platform_version)),
            order[e[0].index],
        )
    )
    return matches[0]


def default_selection() -> str | None:
    """The selection when none is given: ``CLISAR_DEVICE``, else ``PYOPENCL_CTX`` (``"P"``: that
    platform's first device), else None (first GPU, then first CPU)."""
    sel = os.environ.get(ENV_VAR, "").strip()
    if sel:
        return sel
    ctx = os.environ.get(PYOPENCL_ENV_VAR, "").strip()
    if not ctx:
        return None
    return f"{ctx}:0" if re.fullmatch(r"\d+", ctx) else ctx


def find_device(selection: str | None = None) -> DeviceInfo:
    """The :class:`DeviceInfo` that ``selection`` names (None: the default, see the module
    docstring) without creating a context; raises :class:`DeviceNotFoundError` naming the devices
    there are."""
    return _select(selection if selection is not None else default_selection())[0]


def kernel_dir() -> Path:
    """Folder holding the OpenCL sources: inside the wheel, or the source tree's ``kernels/``."""
    here = Path(__file__).resolve().parent
    for candidate in (here / "kernels", here.parent / "kernels"):
        if (candidate / "common.h").is_file():
            return candidate
    raise DeviceError(f"OpenCL kernel sources not found next to {here} (expected kernels/common.h); reinstall clisar")


class Device:
    """A resolved OpenCL device with its context, an in-order queue and a program cache.

    Obtain one with :func:`get_device`; entry points accept it as ``device=``. Programs are built
    once per (source, options) and kernels fetched once per program.
    """

    def __init__(self, info: DeviceInfo, cl_device: cl.Device, context: cl.Context | None = None,
                 queue: cl.CommandQueue | None = None):
        cl = _cl()
        self.info = info
        self.cl_device = cl_device
        self.context = context if context is not None else cl.Context([cl_device])
        self.queue = queue if queue is not None else cl.CommandQueue(self.context, cl_device)
        self._programs: dict = {}
        self._kernels: dict = {}
        self._seen: set = set()
        self._build_s = [0.0]  # a list, so that an emulated twin adds to the same total
        self._lock = threading.Lock()

    @property
    def programs_built(self) -> int:
        """How many OpenCL programs this context has built (each (source, defines) once)."""
        return len(self._programs)

    @property
    def build_s(self) -> float:
        """Seconds this context has spent building OpenCL programs (from source or from the
        driver's and pyopencl's caches), in total."""
        return self._build_s[0]

    # -- capabilities ----------------------------------------------------------------------
    @property
    def fp64(self) -> bool:
        return self.info.fp64

    @property
    def is_cpu(self) -> bool:
        return self.info.type == "CPU"

    @property
    def max_alloc_bytes(self) -> int:
        return self.info.max_alloc_bytes

    @property
    def global_mem_bytes(self) -> int:
        return self.info.global_mem_bytes

    def vector_lanes(self, kind: str, choices: tuple = (4, 8, 16), default: int = 8) -> int:
        """Lanes per vector of ``kind`` ("float", "double", "int", "long"...) for the kernels: on a
        CPU the widest of ``choices`` within the device's native vector width for that type (e.g.
        8 floats, 4 doubles or 4 longs with AVX2; twice that with AVX-512), else ``default``.

        Why: a wider vector spans several registers, and every builtin call taking or returning
        one gets a calling-convention note from clang (x86 without AVX-512); GPUs, which report
        scalar native widths, run the usual 8 lanes as instruction-level parallelism."""
        if not self.is_cpu:
            return default
        try:
            native = int(getattr(self.cl_device, f"native_vector_width_{kind}"))
        except Exception:  # a driver without the query: the portable width
            return default
        fits = [c for c in choices if c <= native]
        return max(fits) if fits else min(choices)

    def emulate(self, *, fp64: bool | None = None) -> "Device":
        """This device with capabilities switched off, sharing its context, queue and programs.

        ``emulate(fp64=False)`` runs the float-float path that devices without ``cl_khr_fp64``
        use, so it can be tested and compared on any device.
        """
        if fp64 and not self.info.fp64:
            raise DeviceError(f"fp64: {self.info.describe()} has no cl_khr_fp64; it cannot be emulated on")
        info = self.info if fp64 is None else dataclasses.replace(self.info, fp64=bool(fp64))
        twin = Device(info, self.cl_device, self.context, self.queue)
        twin._programs, twin._kernels, twin._seen, twin._lock = self._programs, self._kernels, self._seen, self._lock
        twin._build_s = self._build_s
        return twin

    def __repr__(self) -> str:
        return f"<clisar.Device {self.info.describe()}>"

    # -- programs --------------------------------------------------------------------------
    def program(self, source: str, defines: dict | None = None) -> cl.Program:
        """Built program for ``kernels/<source>`` with ``-D`` defines, cached per options."""
        options = _options(defines or {})
        key = (source, options)
        with self._lock:
            prog = self._programs.get(key)
            if prog is None:
                kdir = kernel_dir()
                path = kdir / source
                if not path.is_file():
                    raise DeviceError(f"kernel source {source!r} not found in {kdir}")
                text = path.read_text()
                stamp = _build_stamp(self.info, kdir, text, options)
                if not stamp.exists() and "compile notice" not in self._seen:
                    self._seen.add("compile notice")  # once per context (the lock is held here)
                    _LOG.info("compiling OpenCL kernels for %s (cached afterwards) …", self.info.name)
                t0 = time.perf_counter()
                prog = self._build(source, kdir, text, options)
                dt = time.perf_counter() - t0
                self._build_s[0] += dt
                _LOG.debug("built %s %s in %.2f s", source, " ".join(options), dt)
                _touch(stamp)
                self._programs[key] = prog
        return prog

    def first_time(self, key: Hashable) -> bool:
        """True the first time ``key`` (any hashable) is asked about on this context, then
        False: lets a caller do a one-off per context (e.g. a warm-up launch)."""
        with self._lock:
            if key in self._seen:
                return False
            self._seen.add(key)
            return True

    def kernel(self, source: str, name: str, defines: dict | None = None) -> cl.Kernel:
        """One kernel object of a cached program, fetched once."""
        options = _options(defines or {})
        key = (source, options, name)
        kern = self._kernels.get(key)
        if kern is None:
            kern = getattr(self.program(source, defines), name)
            self._kernels[key] = kern
        return kern

    def _build(self, source: str, kdir: Path, text: str, options: tuple):
        cl = _cl()
        opts = list(options) + ["-I", str(kdir)]
        try:
            # pyopencl reports a non-empty build log as a CompilerWarning (on every run, even from
            # its cache); the kernels build silently, so any log is a developer's matter: -v
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", cl.CompilerWarning)
                prog = cl.Program(self.context, text).build(options=opts)
        except cl.Error as exc:
            saved = _save_failed_source(kdir, text, options)
            log = getattr(exc, "what", None)
            log = log.what() if callable(getattr(log, "what", None)) else str(exc)
            raise KernelBuildError(
                f"building {source} failed on {self.info.describe()}\n"
                f"options: {' '.join(options)}\n"
                f"full source (common.h inlined, defines prepended) saved to {saved}\n"
                f"build log:\n{log}"
            ) from None
        for w in caught:
            if not issubclass(w.category, cl.CompilerWarning):  # not ours to silence: pass it on
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
        log = build_log(prog, self.cl_device)
        notes = [str(w.message) for w in caught if issubclass(w.category, cl.CompilerWarning)]
        if log or notes:
            _LOG.debug("compiler output for %s %s:\n%s", source, " ".join(options), log or "\n".join(notes))
        return prog


def build_log(program: cl.Program, cl_device: cl.Device) -> str:
    """The driver's build log of ``program`` on ``cl_device``, stripped ("" when silent or when
    the driver has none to give)."""
    cl = _cl()
    try:
        log = program.get_build_info(cl_device, cl.program_build_info.LOG)
    except cl.Error:
        return ""
    return (log or "").strip()


def _cache_dir() -> Path:
    """The user's cache folder for clisar (the platform's convention, e.g. ~/.cache/clisar)."""
    try:
        from platformdirs import user_cache_dir  # installed with pyopencl
    except ImportError:  # pragma: no cover - pyopencl always brings it
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "clisar"
    return Path(user_cache_dir("clisar", appauthor=False))


def _build_stamp(info: DeviceInfo, kdir: Path, text: str, options: tuple) -> Path:
    """A marker file for one (source text and headers, options, device, driver): present once
    that program was built here, so the next build comes from the driver's and pyopencl's
    binary caches. It only decides whether to announce a compilation."""
    headers = b"".join(h.read_bytes() for h in sorted(kdir.glob("*.h")))
    key = hashlib.sha1(b"\0".join([text.encode(), headers, " ".join(options).encode(), info.name.encode(),
                                    info.platform_version.encode(), info.driver_version.encode()]))
    return _cache_dir() / "builds" / key.hexdigest()


def _touch(stamp: Path) -> None:
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.touch()
    except OSError:  # a read-only home: the notice then shows on every first build, nothing else
        pass


def _options(defines: dict) -> tuple:
    opts = []
    for name in sorted(defines):
        value = defines[name]
        if value is None or value is False:
            continue
        opts.append(f"-D{name}" if value is True else f"-D{name}={value}")
    # only -D defines: the phase reduction needs IEEE arithmetic, so no relaxed-math options ever
    return tuple(opts)


def _save_failed_source(kdir: Path, text: str, options: tuple) -> Path:
    header = (kdir / "common.h").read_text()
    defines = "\n".join(
        "#define " + o[2:].replace("=", " ", 1) for o in options if o.startswith("-D")
    )
    body = text.replace('#include "common.h"', "")
    full = f"/* options: {' '.join(options)} */\n{defines}\n{header}\n{body}"
    digest = hashlib.sha1(full.encode()).hexdigest()[:12]
    out = Path(tempfile.gettempdir()) / f"clisar-failed-{digest}.cl"
    out.write_text(full)
    return out


_DEVICES: dict = {}
_DEVICES_LOCK = threading.Lock()


def get_device(device: Device | str | cl.Device | cl.Context | cl.CommandQueue | None = None) -> Device:
    """Resolve ``device`` to a :class:`Device` (cached: one context per OpenCL device).

    ``device`` may be a :class:`Device`, a selection string (see the module docstring), a
    ``pyopencl.Device``, ``Context`` or ``CommandQueue``, or None (``CLISAR_DEVICE``, then the
    first GPU, then the first CPU).
    """
    if isinstance(device, Device):
        return device
    cl = _cl()
    if isinstance(device, cl.CommandQueue):
        return _wrap(device.device, device.context, device)
    if isinstance(device, cl.Context):
        return _wrap(device.devices[0], device, None)
    if isinstance(device, cl.Device):
        return _wrap(device, None, None)
    if device is not None and not isinstance(device, str):
        raise DeviceError(
            f"device: expected a clisar.Device, a selection string, a pyopencl Device/Context/"
            f"CommandQueue or None; got {type(device).__name__}"
        )
    info, cl_device = _select(device if device is not None else default_selection())
    with _DEVICES_LOCK:
        key = (info.index, info.name, info.platform_version)
        dev = _DEVICES.get(key)
        if dev is None:
            dev = Device(info, cl_device)
            _DEVICES[key] = dev
    return dev


def device_for_precision(device, precision: str, alternative: str) -> Device:
    """:func:`get_device`, refusing ``precision="double"`` on a device without cl_khr_fp64;
    ``alternative`` completes the message ("use precision='single' ...")."""
    dev = get_device(device)
    if precision == "double" and not dev.fp64:
        raise PrecisionError(
            f"precision: 'double' needs cl_khr_fp64, which {dev.info.describe()} lacks; "
            f"use precision='single'{alternative}"
        )
    return dev


def _wrap(cl_device, context, queue) -> Device:
    for info, dev in _enumerate():
        if dev.int_ptr == cl_device.int_ptr:
            return Device(info, cl_device, context, queue)
    raise DeviceNotFoundError(f"the given pyopencl device {cl_device.name!r} is not among the visible devices")

