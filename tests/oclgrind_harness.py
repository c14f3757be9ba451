"""What the simulated-GPU tests (``tests/test_gpu_sim.py``, ``make test-gpu-sim``) need around
Oclgrind: finding its device, reading its reports, and three narrow work-arounds, each for one
false report that is not clisar's, installed only in the test process and only for the Oclgrind
device.

1. ``pyopencl.characterize.nv_compute_capability`` asks every device for
   ``CL_DEVICE_COMPUTE_CAPABILITY_MAJOR_NV`` (0x4000, the vendor extension
   cl_nv_device_attribute_query) inside a try/except, at the first typed call of every kernel
   (``pyopencl.invoker._check_arg_size``) and at builds (``has_src_build_cache``). Oclgrind
   answers CL_INVALID_VALUE, as it should, and with ``OCLGRIND_CHECK_API=1`` also prints
   "OpenCL runtime error detected / clGetDeviceInfo / CL_INVALID_VALUE / param_name" — one per
   kernel. The work-around gives pyopencl's own answer for a device without that extension
   (None) without asking, so that every other CL_INVALID_VALUE still fails a test.

2. Oclgrind's uninitialised-memory plugin (``Uninitialized::hostMemoryStore``) re-allocates the
   shadow of the whole buffer at every host store and marks only the bytes of that store: a
   ``clEnqueueFillBuffer`` with a pattern shorter than the buffer (pyopencl's ``zeros`` fills
   byte by byte) leaves all but the last pattern "uninitialised", and every kernel reading a
   zeroed workspace then reports "Uninitialized value written to ...". The work-around writes a
   fill that covers a whole Oclgrind buffer as one host write of the repeated pattern (the same
   bytes, the same command order); partial fills go through unchanged.

3. The same plugin keeps the shadow of a released buffer for the next buffer Oclgrind creates
   at its index, at the old size: writes past it are not recorded, and reads of them report
   "uninitialised" (two plain kernels, a 64-float buffer then a 128-float one: 64 false
   reports). The work-around keeps every buffer of the test process alive while that check is
   on, so no index is reused (the cases are tiny).

Set aside by the report parser, not worked around (tests/test_gpu_sim.py): the compiler's
stores of a constant undef/poison to a whole vector element, overwritten at once by the stores
of its components.
"""

from __future__ import annotations

import os
import re

import numpy as np

OCLGRIND_PLATFORM = "Oclgrind"

# the first line of every error report Oclgrind prints on the process's stderr
REPORT = re.compile(r"^(Oclgrind - .*|OCLGRIND FATAL ERROR.*|Uninitialized .*|Invalid .*|Unaligned .*|"
                    r".*data race.*|Controlflow depends.*|Work-group divergence.*|"
                    r"Oclgrind: \d+ errors? generated.*)$", re.M)


def oclgrind_info():
    """The clisar DeviceInfo of the Oclgrind device, or None when it is not visible."""
    import clisar

    try:
        infos = clisar.devices()
    except Exception:  # pragma: no cover - no driver at all
        return None
    return next((i for i in infos if i.platform == OCLGRIND_PLATFORM), None)


def reports(stderr: str) -> list[str]:
    """The first lines of the Oclgrind error reports in ``stderr``."""
    return [m.group(0) for m in REPORT.finditer(stderr)]


def _is_oclgrind(dev) -> bool:
    try:
        return dev.platform.name.strip() == OCLGRIND_PLATFORM
    except Exception:  # pragma: no cover
        return False


def install() -> None:
    """Install both work-arounds (idempotent)."""
    import pyopencl as cl
    import pyopencl.characterize as ch

    if getattr(ch, "_clisar_oclgrind", False):
        return
    nv_orig = ch.nv_compute_capability

    def nv_compute_capability(dev):
        if _is_oclgrind(dev) and "cl_nv_device_attribute_query" not in dev.extensions:
            return None
        return nv_orig(dev)

    ch.nv_compute_capability = nv_compute_capability

    fill_orig = cl.enqueue_fill

    def enqueue_fill(queue, mem, pattern, size, *, offset=0, wait_for=None):
        if offset == 0 and _is_oclgrind(queue.device) and size == getattr(mem, "size", None):
            pat = np.frombuffer(memoryview(np.ascontiguousarray(pattern)).cast("B"), np.uint8)
            host = np.resize(pat, size)  # the pattern repeated over the buffer
            return cl.enqueue_copy(queue, mem, host, wait_for=wait_for, is_blocking=True)
        return fill_orig(queue, mem, pattern, size, offset=offset, wait_for=wait_for)

    cl.enqueue_fill = enqueue_fill

    if os.environ.get("OCLGRIND_UNINITIALIZED") == "1":
        kept = []

        class Buffer(cl.Buffer):
            def __init__(self, *args, **kwargs):
                super().__init__(*args, **kwargs)
                kept.append(self)

        cl.Buffer = Buffer
    ch._clisar_oclgrind = True
