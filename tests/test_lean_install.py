"""The core install: with pyvkfft, dask/distributed, matplotlib, xarray and h5netcdf unimportable
(as after ``pip install clisar`` without extras), the CLI still runs a scene end to end, writes data
and report without figures and says how to get them, and a sweep or a NetCDF output says which
extra it needs.

Each case is a child process whose import system refuses the optional packages, so the test
needs no second environment and no network."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import clisar

BLOCKED = ("pyvkfft", "distributed", "dask", "matplotlib", "mkl_fft", "bokeh", "xarray", "h5netcdf")

RUNNER = textwrap.dedent(f"""
    import importlib.abc, importlib.util, sys

    class Refuse(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in {BLOCKED!r}:
                raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
            return None

    sys.meta_path.insert(0, Refuse())
    # availability checks ask importlib.util.find_spec, which answers None for what is absent
    find_spec = importlib.util.find_spec
    importlib.util.find_spec = lambda name, package=None: (
        None if name.split(".")[0] in {BLOCKED!r} else find_spec(name, package))
    from clisar.cli import main
    code = main(sys.argv[1:])
    loaded = sorted({{m.split(".")[0] for m in sys.modules}} & set({BLOCKED!r}))
    assert not loaded, loaded
    sys.exit(code)
""")

SMALL_SCENE = """
[radar]
n_freqs = 32
n_pulses = 32
bandwidth_hz = 1.0e8
prf_hz = 10.0
[imaging]
methods = ["rd", "iadmm"]
"""


def _clisar(args, cwd, timeout_s=300):
    # the child imports the clisar this test process imported (a checkout's, not another install's)
    source = str(Path(clisar.__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1",
               PYTHONPATH=os.pathsep.join(p for p in (source, os.environ.get("PYTHONPATH", "")) if p))
    try:
        return subprocess.run([sys.executable, "-c", RUNNER, *args], cwd=cwd, env=env, capture_output=True,
                              text=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired as exc:  # subprocess.run kills and reaps the child first
        pytest.fail(f"clisar {' '.join(args)} did not finish in {timeout_s} s: {exc}")


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("lean") / "small.toml"
    path.write_text(SMALL_SCENE)
    return path


def test_run_without_extras_writes_data_and_report(scene_file, tmp_path, device):
    out = tmp_path / "out"
    proc = _clisar(["run", str(scene_file), "--out", str(out), "--device", device.info.index], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "no figures: pip install 'clisar[plot]'" in proc.stdout
    written = {p.name for p in out.iterdir()}
    assert {"report.md", "report.json", "data.npz", "data.mat", "scene.toml", "clisar-outputs.json"} <= written
    assert not any(name.endswith(".png") for name in written)
    report = json.loads((out / "report.json").read_text())
    assert set(report["methods"]) == {"rd", "iadmm"}
    assert "matplotlib is not installed" in (out / "report.md").read_text()


def test_devices_and_help_without_extras(tmp_path, device):
    proc = _clisar(["devices"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert device.info.name in proc.stdout and 'FFT (fft="auto")' in proc.stdout
    assert _clisar(["--help"], tmp_path).returncode == 0


def test_a_sweep_without_dask_names_its_extra(scene_file, tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(SMALL_SCENE + '\n[sweep]\nseeds = 1\n[sweep.axes]\n"noise.snr_db" = [0.0]\n')
    proc = _clisar(["sweep", str(sweep), "--out", str(tmp_path / "sw")], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "clisar: error:" in proc.stderr and "pip install 'clisar[sweep]'" in proc.stderr
    assert "--workers 0" in proc.stderr and "Traceback" not in proc.stderr
    # in process, no Dask needed
    proc = _clisar(["sweep", str(sweep), "--out", str(tmp_path / "sw"), "--workers", "0", "-q"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "sw" / "results.csv").is_file()


def test_a_netcdf_output_without_xarray_names_its_extra(tmp_path):
    scene = tmp_path / "nc.toml"
    scene.write_text(SMALL_SCENE + '\n[output]\nformats = ["npz", "netcdf"]\n')
    proc = _clisar(["run", str(scene), "--out", str(tmp_path / "out")], tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert "output.formats: 'netcdf' needs the optional extra clisar[netcdf]" in proc.stderr
    assert "pip install 'clisar[netcdf]'" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "out").exists()
