"""Device listing, selection and program building."""

import os

import numpy as np
import pytest

import clisar
from clisar.device import _select, kernel_dir


def test_devices_lists_capabilities():
    infos = clisar.devices()
    assert infos, "PoCL (or another driver) must be visible"
    for info in infos:
        assert info.compute_units >= 1
        assert info.max_alloc_bytes <= info.global_mem_bytes
        assert isinstance(info.fp64, bool)
        assert info.index.count(":") == 1


def test_selection_by_index_type_and_substring(device):
    info = device.info
    assert clisar.get_device(info.index).info == info
    assert clisar.get_device(info.type.lower()).info.type == info.type
    assert clisar.get_device(info.name[:6]).info.name.startswith(info.name[:6])
    # the same selection resolves to the same cached Device (one context per device)
    assert clisar.get_device(info.index) is clisar.get_device(info.index)


def test_environment_variable_selects(monkeypatch, device):
    monkeypatch.setenv("CLISAR_DEVICE", device.info.index)
    assert clisar.get_device().info == device.info


def test_unknown_selection_lists_devices(monkeypatch):
    with pytest.raises(clisar.DeviceNotFoundError, match=r"no OpenCL device matches 'no-such-device'.*available: 0:0"):
        clisar.get_device("no-such-device")
    with pytest.raises(clisar.DeviceNotFoundError, match=r"device index '9:9' does not exist"):
        clisar.get_device("9:9")
    monkeypatch.setenv("CLISAR_DEVICE", "no-such-device")
    with pytest.raises(clisar.DeviceNotFoundError, match="no-such-device"):
        clisar.get_device()


def test_bad_device_argument_type():
    with pytest.raises(clisar.DeviceError, match="device: expected a clisar.Device.*got int"):
        clisar.get_device(3)


def test_deterministic_choice_prefers_newest_platform(monkeypatch):
    """Two PoCL builds side by side: a substring that matches both picks the newer version."""
    from clisar import device as devmod

    def fake(index, version):
        return (devmod.DeviceInfo(index, "Portable Computing Language", version, "cpu-x", "v", "CPU", "", "", 2, 1, 1, True), object())

    entries = [fake("0:0", "OpenCL 3.0 PoCL 3.1+debian"), fake("1:0", "OpenCL 3.0 PoCL 6.0")]
    monkeypatch.setattr(devmod, "_enumerate", lambda: entries)
    assert _select("pocl")[0].index == "1:0"
    assert _select("PoCL 3.1")[0].index == "0:0"
    monkeypatch.setattr(devmod, "_enumerate", lambda: entries[::-1])
    assert _select("pocl")[0].index == "1:0"


def test_programs_and_kernels_are_cached(device):
    defines = dict(REAL_DOUBLE=0, USE_FP64=0, METHOD=1, DELAY_MODE=2, AMP_COMPLEX=0, AMP_PER_PULSE=0, CULL=0, SPECULAR=0, VW=8)
    k1 = device.kernel("echo.cl", "echo_direct", defines)
    assert device.kernel("echo.cl", "echo_direct", dict(defines)) is k1
    assert device.program("echo.cl", defines) is device.program("echo.cl", defines)


def test_build_failure_names_device_options_and_saved_source(device):
    with pytest.raises(clisar.KernelBuildError) as err:
        device.program("echo.cl", dict(REAL_DOUBLE=0, USE_FP64=0))  # METHOD etc. missing: #error
    msg = str(err.value)
    assert device.info.name in msg and "-DREAL_DOUBLE=0" in msg and "echo.cl needs METHOD" in msg
    saved = msg.split("saved to ")[1].split()[0]
    assert os.path.isfile(saved) and "#define REAL_DOUBLE 0" in open(saved).read()


def test_kernel_sources_ship_with_the_package():
    assert (kernel_dir() / "echo.cl").is_file() and (kernel_dir() / "common.h").is_file()


def test_emulated_no_fp64_device_shares_context(device):
    twin = device.emulate(fp64=False)
    assert not twin.fp64 and twin.context is device.context
    with pytest.raises(clisar.PrecisionError, match="precision: 'double' needs cl_khr_fp64"):
        clisar.phase_sum(np.full((2, 2), 1e6), np.ones(2), np.array([1e10]), precision="double", device=twin)


def test_a_first_compilation_is_announced_once(monkeypatch, tmp_path, device, caplog):
    """A build with no mark in the cache folder logs the notice the CLI shows; the next context
    that builds the same program (from the binary caches) stays quiet."""
    import logging

    from clisar.device import Device

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    caplog.set_level(logging.INFO, logger="clisar")
    notices = []
    for _ in range(2):
        fresh = Device(device.info, device.cl_device)  # a new context: nothing built yet
        caplog.clear()
        fresh.program("noise.cl", {"REAL_DOUBLE": 0, "VW": 8, "PHILOX_WIDE": 1, "USE_FP64": 0})
        notices.append([r.getMessage() for r in caplog.records if "compiling OpenCL kernels" in r.getMessage()])
        assert fresh.programs_built == 1 and fresh.build_s > 0
    assert notices[0] == [f"compiling OpenCL kernels for {device.info.name} (cached afterwards) …"]
    assert notices[1] == []


def test_imaging_workspace_warms_only_its_methods_kernels(device):
    from clisar.imaging.problem import KERNEL_SETS, DeviceOps

    ops = DeviceOps(device, (32, 32), np.complex64, kernels=KERNEL_SETS["omp"])
    assert set(ops.k) == set(KERNEL_SETS["omp"])
    ops.zeros()  # any other kernel is fetched at its first call
    W = ops.zeros()
    ops.scale(W, 0.5)
    assert "scale_buffer" in ops.k
