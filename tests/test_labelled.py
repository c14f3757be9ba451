"""Labelled data: clisar.open_run, Simulation.to_xarray and ImagingResult.to_xarray as xarray
Datasets with units, data.nc read back with xarray and h5netcdf against data.npz, the scene key
output.formats, and .nc files for clisar reconstruct."""

import dataclasses
import json
import shutil
import sys

import numpy as np
import pytest

import clisar
from clisar import cli, formats
from clisar.cli.reconstruct import _read_aperture
from clisar.outputs import OutputFolder
from clisar.pipeline import run, simulate
from clisar.report import write_outputs
from clisar.scene import DEFAULT_SCENE, SceneError, load_scene, scene_to_toml

xr = pytest.importorskip("xarray")
h5netcdf = pytest.importorskip("h5netcdf")
from clisar.formats import netcdf  # noqa: E402  (needs xarray)

M = N = 32
#: a small orbit scene (seconds): two methods, all three core-and-netcdf data formats
SCENE = DEFAULT_SCENE.replace(**{"radar.n_freqs": M, "radar.n_pulses": N, "radar.bandwidth_hz": 0.125e9,
                                 "radar.prf_hz": 10.0, "imaging.methods": ["rd", "iadmm_lad"],
                                 "output.formats": ["npz", "mat", "netcdf"]})
METHODS = ("rd", "iadmm_lad")
#: data.npz's axes and the coordinates docs/outputs.md says they become, with their units
AXES = {"freqs_hz": ("frequency", "Hz"), "slow_time_s": ("pulse", "s"), "range_axis_m": ("range", "m"),
        "cross_range_axis_m": ("cross_range", "m"), "doppler_axis_hz": ("doppler", "Hz")}


@pytest.fixture(scope="module")
def small(device):
    return run(SCENE, device=device)


@pytest.fixture(scope="module")
def out(small, tmp_path_factory):
    folder = tmp_path_factory.mktemp("labelled") / "run"
    write_outputs(small, folder, figures=False)
    return folder


@pytest.fixture(scope="module")
def npz(out):
    with np.load(out / "data.npz", allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


@pytest.fixture(scope="module")
def npz_only(out, tmp_path_factory):
    """The same run's folder without data.nc: open_run reads data.npz, report.json, scene.toml."""
    folder = tmp_path_factory.mktemp("npz-only") / "run"
    shutil.copytree(out, folder)
    (folder / "data.nc").unlink()
    return folder


def _check_units(ds):
    for name, coord in ds.coords.items():
        kind = coord.dtype.kind
        if kind == "M":  # datetimes: their unit is the type's, a CF time unit once in a file
            assert coord.encoding["units"] == "nanoseconds since 1970-01-01", name
            assert coord.attrs["standard_name"] == "time"
        elif kind in "iuf":
            assert coord.attrs.get("units"), f"{name} has no units"
        assert coord.attrs.get("long_name"), f"{name} has no long_name"


@pytest.mark.parametrize("source", ["npz", "netcdf"])
def test_open_run_labels_every_axis_with_units(source, out, npz_only, npz, small):
    ds = clisar.open_run(npz_only if source == "npz" else out)
    _check_units(ds)
    for key, (name, units) in AXES.items():
        assert ds[name].attrs["units"] == units, name
        np.testing.assert_array_equal(ds[name].values, npz[key])
    assert ds.echo_noisy.dims == ("frequency", "pulse") and ds.mask.dims == ("frequency", "pulse")
    assert ds.truth.dims == ("range", "cross_range") and ds.doppler.dims == ("cross_range",)
    assert ds.image.dims == ("method", "range", "cross_range") and ds.reference.dims == ds.image.dims
    assert list(ds.method.values) == list(METHODS)
    assert ds.los_m.dims == ("pulse", "xyz") and ds.los_m.attrs["units"] == "m"
    assert ds.rotations.dims == ("pulse", "row", "col") and ds.omega_eff_rad_s.attrs["units"] == "rad/s"
    assert ds.range_unit.dims == ("xyz",) and ds.scatterer_offsets_m.dims == ("scatterer", "xyz")
    for name in METHODS:
        image = ds.image.sel({"method": name}).values
        assert image.dtype == npz[f"image_{name}"].dtype
        np.testing.assert_array_equal(image, npz[f"image_{name}"])
        np.testing.assert_array_equal(ds.reference.sel({"method": name}).values, npz[f"reference_{name}"])
        np.testing.assert_array_equal(ds.image.loc[name].values, image)  # as docs/outputs.md shows
    # the UTC pulse times: the reference time plus the slow time, the geometry's times to the nanosecond
    report = json.loads((out / "report.json").read_text())
    ref = np.datetime64(report["geometry"]["reference_time_utc"].rstrip("Z"), "ns")
    assert ds.pulse_time_utc.dtype == np.dtype("datetime64[ns]") and ds.pulse_time_utc.dims == ("pulse",)
    offsets_s = (ds.pulse_time_utc.values - ref) / np.timedelta64(1, "s")
    np.testing.assert_allclose(offsets_s, npz["slow_time_s"], rtol=0, atol=1e-9)
    step_ns = np.abs((ds.pulse_time_utc.values - small.simulation.geometry.times_utc).astype(np.int64))
    assert step_ns.max() <= 1
    assert json.loads(ds.attrs["report"]) == report
    assert json.loads(ds.attrs["scene"])["output"]["formats"] == ["npz", "mat", "netcdf"]
    assert ds.attrs["Conventions"].startswith("CF-") and clisar.__version__ in ds.attrs["source"]


def test_data_nc_matches_data_npz_exactly(out, npz):
    """Every array of data.npz, read from data.nc by xarray alone, with its dtype."""
    with xr.open_dataset(out / "data.nc") as ds:
        ds.load()
    seen = set()
    for key, value in npz.items():
        if key == "conventions":
            got, name = ds.attrs["data_conventions"], "data_conventions"
        elif key == "metadata":
            got, name = ds.attrs["report"], "report"
        elif key in AXES:
            name = AXES[key][0]
            got = ds[name].values
        elif key.startswith(("image_", "reference_")):
            name, method = key.split("_", 1)
            got = ds[name].sel({"method": method}).values
        else:
            name, got = key, ds[key].values
        seen.add(name)
        if value.dtype.kind == "U":
            assert got == str(value), key
            continue
        assert got.dtype == value.dtype, key
        np.testing.assert_array_equal(got, value, err_msg=key)
    assert set(ds.data_vars) <= seen
    for name in ("echo_clean", "echo_noisy", "image", "reference"):
        assert np.iscomplexobj(ds[name].values) and np.any(ds[name].values.imag), name
    assert ds.mask.dtype == bool


def test_data_nc_is_netcdf4_with_cf_attributes(out, npz):
    """h5netcdf, the library that writes the format, reads the same values and attributes."""
    with h5netcdf.File(out / "data.nc", "r") as f:
        assert f.attrs["Conventions"].startswith("CF-") and f.attrs["title"] == "clisar run: default"
        assert clisar.__version__ in f.attrs["source"] and "clisar run" in f.attrs["history"]
        assert set(f.dimensions) >= {"frequency", "pulse", "range", "cross_range", "method"}
        echo = f.variables["echo_noisy"]
        assert echo.dimensions == ("frequency", "pulse") and echo.attrs["long_name"]
        np.testing.assert_array_equal(echo[...], npz["echo_noisy"])
        assert f.variables["frequency"].attrs["units"] == "Hz" and f.variables["range"].attrs["units"] == "m"
        assert f.variables["pulse_time_utc"].attrs["units"] == "nanoseconds since 1970-01-01"
    manifest = json.loads((out / "clisar-outputs.json").read_text())
    assert {"data.nc", "data.npz", "data.mat"} <= {e["name"] for e in manifest["files"]}


def test_read_aperture_of_data_nc_is_that_of_data_npz(out):
    data, mask, truth, axes, arrays = netcdf.read_aperture(out / "data.nc")
    want = _read_aperture(out / "data.npz")
    for got, exp in zip((data, mask, truth), want[:3]):
        assert got.dtype == exp.dtype
        np.testing.assert_array_equal(got, exp)
    assert axes.keys() == want[3].keys() == {"range_axis_m", "cross_range_axis_m"}
    for key in axes:
        np.testing.assert_array_equal(axes[key], want[3][key])
    npz_arrays = {k: v for k, v in want[4].items() if k not in ("conventions", "metadata")}
    assert arrays.keys() == npz_arrays.keys()
    for key, value in npz_arrays.items():
        assert arrays[key].dtype == value.dtype, key
        np.testing.assert_array_equal(arrays[key], value, err_msg=key)


def test_read_aperture_of_a_plain_file(tmp_path):
    rng = np.random.default_rng(3)
    data = (rng.standard_normal((8, 6)) + 1j * rng.standard_normal((8, 6))).astype(np.complex64)
    path = tmp_path / "plain.nc"
    xr.Dataset({"data": (("f", "p"), data)}).to_netcdf(path, engine="h5netcdf")
    got, mask, truth, axes, arrays = netcdf.read_aperture(path)
    np.testing.assert_array_equal(got, data)
    assert mask.shape == (6,) and mask.all() and truth is None and axes == {} and set(arrays) == {"data"}
    xr.Dataset({"other": (("f",), np.ones(3))}).to_netcdf(tmp_path / "other.nc", engine="h5netcdf")
    with pytest.raises(clisar.ClisarValueError, match=r"holds no array named 'echo_noisy' or 'data'.*\['other'\]"):
        netcdf.read_aperture(tmp_path / "other.nc")
    (tmp_path / "broken.nc").write_bytes(b"not an HDF5 file")
    with pytest.raises(clisar.ClisarValueError, match="cannot read .*broken.nc.* as NetCDF-4"):
        netcdf.read_aperture(tmp_path / "broken.nc")
    with pytest.raises(clisar.ClisarValueError, match="is not a file"):
        netcdf.read_aperture(tmp_path / "missing.nc")


def test_simulation_and_result_to_xarray(small):
    sim = small.simulation
    ds = sim.to_xarray()
    _check_units(ds)
    assert ds.echo_noisy.dims == ("frequency", "pulse") and "method" not in ds.dims
    np.testing.assert_array_equal(ds.echo_noisy.values, sim.noisy)
    np.testing.assert_array_equal(ds.mask.values, sim.mask)
    np.testing.assert_array_equal(ds.frequency.values, sim.freqs_hz)
    np.testing.assert_array_equal(ds.pulse.values, sim.geometry.slow_time_s)
    assert np.abs((ds.pulse_time_utc.values - sim.geometry.times_utc).astype(np.int64)).max() <= 1
    assert json.loads(ds.attrs["scene"])["radar"]["n_freqs"] == M and ds.attrs["noise_power"] == sim.noise_power
    res = small.methods["iadmm_lad"].result
    img = res.to_xarray()
    _check_units(img)
    assert img.image.dims == ("range", "cross_range") and img.range.attrs["units"] == "m"
    np.testing.assert_array_equal(img.image.values, res.image)
    np.testing.assert_array_equal(img.cross_range.values, res.cross_range_axis)
    assert img.history_objective.sizes["iteration"] == len(res.history) == res.iterations
    assert img.attrs["method"] == "iadmm" and img.attrs["loss"] == "lad" and img.attrs["converged"] in (0, 1)
    # a result on bins: dimensionless axes
    bins = clisar.reconstruct(sim.noisy, sim.mask, method="rd", engine="numpy")
    assert bins.to_xarray().range.attrs["units"] == "1"


def test_a_turntable_has_no_utc_times(device):
    scene = DEFAULT_SCENE.replace(**{"target.orbit": "turntable", "radar.n_freqs": 16, "radar.n_pulses": 16,
                                     "imaging.methods": ["rd"]})
    ds = simulate(scene, device=device).to_xarray()
    assert "pulse_time_utc" not in ds.coords and ds.pulse.attrs["units"] == "s"


def test_output_formats_key():
    assert DEFAULT_SCENE.output.formats == formats.DEFAULT_FORMATS == ("npz", "mat")
    assert formats.FORMATS == ("npz", "mat", "netcdf", "sicd", "cphd")
    with pytest.raises(SceneError, match=r"output\.formats: expected one of 'npz', 'mat', 'netcdf', 'sicd', 'cphd', "
                                         r"got 'hdf5'"):
        DEFAULT_SCENE.replace(**{"output.formats": ["npz", "hdf5"]})
    with pytest.raises(SceneError, match=r"output\.formats: expected at least one of"):
        DEFAULT_SCENE.replace(**{"output.formats": []})
    with pytest.raises(SceneError, match=r"output\.formats: expected a list, got 'netcdf'"):
        DEFAULT_SCENE.replace(**{"output.formats": "netcdf"})
    assert "[output]" in scene_to_toml(SCENE)
    assert formats.missing_extra("npz") is None and formats.missing_extra("netcdf") is None
    with pytest.raises(clisar.ClisarValueError, match="fmt: expected one of"):
        formats.missing_extra("tiff")


def test_a_missing_extra_is_refused_before_the_run(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(formats, "missing_extra", lambda fmt: "clisar[netcdf]" if fmt == "netcdf" else None)
    with pytest.raises(SceneError, match=r"output\.formats: 'netcdf' needs the optional extra clisar\[netcdf\] "
                                         r"\(xarray and h5netcdf\).*pip install 'clisar\[netcdf\]'"):
        DEFAULT_SCENE.replace(**{"output.formats": ["npz", "netcdf"]})
    scene = tmp_path / "scene.toml"
    scene.write_text('[output]\nformats = ["netcdf"]\n')
    assert cli.main(["run", str(scene), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    assert "clisar[netcdf]" in capsys.readouterr().err and not (tmp_path / "out").exists()
    with pytest.raises(clisar.ClisarValueError, match=r"pip install 'clisar\[netcdf\]'"):
        formats.run_files("netcdf", None, {}, {})


def test_force_replaces_a_data_nc(small, out, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(out, folder)
    scene = SCENE.replace(**{"output.formats": ["npz", "mat"]})
    default = dataclasses.replace(small, simulation=dataclasses.replace(small.simulation, scene=scene))
    write_outputs(default, folder, force=True, figures=False)
    assert not (folder / "data.nc").exists() and (folder / "data.npz").is_file()
    assert load_scene(folder / "scene.toml").output.formats == ("npz", "mat")
    # a folder written before the manifest: the format files are still known as clisar's
    for name in ("data.nc", "data.cphd", "image_rd.sicd"):
        (folder / name).write_bytes(b"x")
    (folder / "clisar-outputs.json").unlink()
    OutputFolder(folder, force=True).check().abort()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(clisar.ClisarValueError, match=r"files clisar did not write \(notes\.txt\)"):
        OutputFolder(folder, force=True).check()


def test_open_run_errors(small, out, tmp_path, monkeypatch):
    with pytest.raises(clisar.ClisarValueError, match="open_run: .*nowhere.* is not a folder"):
        clisar.open_run(tmp_path / "nowhere")
    with pytest.raises(clisar.ClisarValueError, match="has no data.nc or data.npz .*found: nothing"):
        clisar.open_run(tmp_path)
    folder = tmp_path / "run"
    shutil.copytree(out, folder)
    (folder / "data.nc").unlink()
    (folder / "report.json").unlink()
    with pytest.raises(clisar.ClisarValueError, match=r"open_run: .*run' has no report\.json"):
        clisar.open_run(folder)
    monkeypatch.setitem(sys.modules, "xarray", None)  # as without the extra
    with pytest.raises(clisar.ClisarError, match=r"needed for clisar.open_run: pip install 'clisar\[netcdf\]'"):
        clisar.open_run(out)
    for to_xarray in (small.simulation.to_xarray, small.methods["rd"].result.to_xarray):
        with pytest.raises(clisar.ClisarError, match=r"xarray is needed for labelled datasets: pip install"):
            to_xarray()


def test_clisar_reconstruct_images_data_nc_as_data_npz(out, small, device, tmp_path):
    """``clisar reconstruct RUN/data.nc`` (the suffix picks the reader) gives the run's image, as
    ``RUN/data.npz`` does, and with ``--formation backprojection`` the geometry rebuilt from the
    stored poses images the same as from data.npz."""
    got = {}
    for src in ("data.nc", "data.npz"):
        for formation, loss in (("rd", "lad"), ("backprojection", "l2")):  # the exact model takes l2
            dst = tmp_path / f"{src}.{formation}.npz"
            args = ["reconstruct", str(out / src), "--method", "iadmm", "--loss", loss, "--formation", formation,
                    "-o", str(dst), "--device", device.info.index, "-q"]
            assert cli.main(args) == 0
            with np.load(dst) as f:
                got[src, formation] = f["image"]
    want = small.methods["iadmm_lad"].result.image
    assert np.linalg.norm(got["data.nc", "rd"] - want) <= 1e-5 * np.linalg.norm(want)
    np.testing.assert_array_equal(got["data.nc", "rd"], got["data.npz", "rd"])
    np.testing.assert_array_equal(got["data.nc", "backprojection"], got["data.npz", "backprojection"])
