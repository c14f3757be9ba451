"""Kernels build silently: every program the package builds on the device (each kernel file with
the define sets the package uses there, in each precision the device has) leaves an empty build
log and raises no pyopencl CompilerWarning; compiler output that does occur goes to the "clisar"
logger at DEBUG, never to the terminal.

The builds run in a subprocess with PYOPENCL_COMPILER_OUTPUT=1 (pyopencl reads it at import) and
the driver's and pyopencl's binary caches off, so every log is that of a fresh compile.
"""

import json
import logging
import os
import signal
import subprocess
import sys
import warnings

import pytest

from clisar import device as device_mod

#: the modules that build programs, each with a ``_program_variants(dev)``
MODULES = ("clisar.echo", "clisar.noise", "clisar.optics", "clisar.sbr", "clisar.imaging.problem",
           "clisar.imaging.polar", "clisar.imaging.backprojection", "clisar.imaging.fastbp", "clisar.imaging.ffbp",
           "clisar.imaging.autofocus")

_SCRIPT = r"""
import importlib, json, sys, warnings
warnings.simplefilter("always")
import pyopencl as cl
from clisar.device import _options, build_log, get_device, kernel_dir

dev = get_device()
kdir = kernel_dir()
rows = []
for name in sys.argv[1:]:
    for source, defines in importlib.import_module(name)._program_variants(dev):
        options = list(_options(defines))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            prog = cl.Program(dev.context, (kdir / source).read_text()).build(options=options + ["-I", str(kdir)])
        rows.append({"source": source, "options": " ".join(options), "log": build_log(prog, dev.cl_device),
                     "warnings": [str(w.message) for w in caught if issubclass(w.category, cl.CompilerWarning)]})
print(json.dumps(rows))
"""


def _build_all(device, timeout_s=300):
    env = dict(os.environ, CLISAR_DEVICE=device.info.index, PYOPENCL_COMPILER_OUTPUT="1", PYOPENCL_NO_CACHE="1",
               POCL_KERNEL_CACHE="0", CUDA_CACHE_DISABLE="1")
    proc = subprocess.Popen([sys.executable, "-c", _SCRIPT, *MODULES], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"building every program took over {timeout_s} s")
    finally:
        if proc.poll() is None:  # pragma: no cover - interrupted
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, err[-4000:]
    return json.loads(out.strip().splitlines()[-1]), err


def test_every_program_builds_with_an_empty_log(device):
    rows, err = _build_all(device)
    kernels = {p.name for p in device_mod.kernel_dir().glob("*.cl")}
    assert {r["source"] for r in rows} == kernels, "every kernel file is built by some module's variants"
    noisy = [f"{r['source']} {r['options']}:\n{r['log'] or chr(10).join(r['warnings'])}"
             for r in rows if r["log"] or r["warnings"]]
    assert not noisy, f"{len(noisy)} of {len(rows)} builds had compiler output:\n" + "\n\n".join(noisy)[:6000]
    assert "warning" not in err.lower(), err[-4000:]  # e.g. the compiler's own "N warnings generated."


def test_compiler_output_goes_to_the_debug_log(device, tmp_path, monkeypatch, caplog):
    """A build that does say something: no CompilerWarning reaches the caller, the log is in
    the "clisar" logger at DEBUG."""
    (tmp_path / "common.h").write_text("")
    (tmp_path / "talkative.cl").write_text('#warning "clisar-test-note"\n__kernel void k(__global float *x) { x[0] = 1.0f; }\n')
    monkeypatch.setattr(device_mod, "kernel_dir", lambda: tmp_path)
    fresh = device_mod.Device(device.info, device.cl_device)
    with caplog.at_level(logging.DEBUG, logger="clisar"), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fresh.program("talkative.cl", {"N": os.getpid()})  # a define of this run: no cached binary
    assert not [w for w in caught if "compiler" in str(w.category.__name__).lower()], [str(w.message) for w in caught]
    assert any(r.levelno == logging.DEBUG and ("clisar-test-note" in r.getMessage() or "compiler output" in r.getMessage())
               for r in caplog.records), [r.getMessage() for r in caplog.records]
