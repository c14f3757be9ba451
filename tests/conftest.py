"""Shared fixtures: every test that takes ``device`` runs on every visible OpenCL device
(or only the one selected by ``CLISAR_DEVICE``); ``nofp64_device`` is the same device with
fp64 switched off, so the float-float path is tested everywhere."""

import os

import pytest

import clisar


def _selected():
    try:
        infos = clisar.devices()
    except Exception:  # pragma: no cover - no driver at all
        return []
    if os.environ.get("CLISAR_DEVICE"):
        return [clisar.get_device().info]
    return infos


_INFOS = _selected()


def pytest_report_header(config):
    lines = ["clisar test devices:"]
    lines += [f"  {i.describe()} fp64={i.fp64}" for i in _INFOS] or ["  none"]
    return lines


@pytest.fixture(scope="session", params=_INFOS or [None], ids=lambda i: f"{i.index}-{i.type}" if i else "no-device")
def device(request):
    if request.param is None:
        pytest.fail("no OpenCL device: install pocl-opencl-icd (make setup does this as root)")
    return clisar.get_device(request.param.index)


@pytest.fixture(scope="session")
def nofp64_device(device):
    return device.emulate(fp64=False)


@pytest.fixture(scope="session")
def fp64_device(device):
    if not device.fp64:
        pytest.skip(f"{device.info.describe()} has no fp64")
    return device


def pytest_terminal_summary(terminalreporter):
    """Under `make test-gpu-sim` (CLISAR_GPU_SIM=1), the device the gpu_sim cases ran on."""
    if os.environ.get("CLISAR_GPU_SIM") != "1":
        return
    sims = [i for i in _INFOS if i.platform == "Oclgrind"]
    checks = [n[9:].lower() for n in ("OCLGRIND_CHECK_API", "OCLGRIND_DATA_RACES", "OCLGRIND_UNINITIALIZED")
              if os.environ.get(n) == "1"]
    terminalreporter.write_sep("=", f"simulated GPU: {sims[0].describe()}; checks: memory, {', '.join(checks)}"
                               if sims else "simulated GPU: none visible (Oclgrind's ICD not in OCL_ICD_VENDORS)")
