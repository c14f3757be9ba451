"""Runs, simulations and images as labelled ``xarray.Dataset`` objects (the extra ``clisar[netcdf]``).

* :func:`run_dataset`: a run from the arrays of its data.npz, its report and its scene;
  :func:`open_run` reads one from its output folder (data.nc, else data.npz with report.json
  and scene.toml); :func:`run_arrays` turns a run's Dataset back into data.npz's arrays;
* :func:`simulation_dataset`: a :class:`~clisar.pipeline.Simulation` (``Simulation.to_xarray()``);
* :func:`result_dataset`: one :class:`~clisar.imaging.ImagingResult` (``ImagingResult.to_xarray()``).

Dimensions: ``frequency`` (M, the echo's rows), ``pulse`` (N, its columns), ``range`` (M, the
images' rows), ``cross_range`` (N, their columns), ``method`` (one per ``imaging.methods``
entry), ``xyz`` (3, vector components), ``row`` and ``col`` (3, the rotation matrices'),
``scatterer`` (K). Their coordinates are in SI units, each with ``units`` and ``long_name``:
``frequency`` in Hz, ``pulse`` the slow time in s from the CPI midpoint, ``range`` and
``cross_range`` in m, ``doppler`` (on ``cross_range``) in Hz, and, where the geometry has a UTC
epoch (an orbit; a turntable has none), ``pulse_time_utc`` (on ``pulse``) as UTC datetimes: the
reference time (the CPI midpoint) plus the slow time, to the nanosecond. The images of every
method are ``image`` (method, range, cross_range) and their full-aperture references
``reference``; every other array keeps its data.npz name (``echo_noisy``, ``mask``, ``los_m``...).

This module imports xarray only when a Dataset is made or read, so that it loads without it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .._version import __version__
from ..errors import ClisarError, ClisarValueError

if TYPE_CHECKING:
    import xarray

__all__ = ["open_run", "run_dataset", "run_arrays", "simulation_dataset", "result_dataset", "require_xarray",
           "INSTALL_HINT", "AXES", "VARIABLES", "STACKED", "CF_CONVENTIONS", "TIME_ENCODING"]

INSTALL_HINT = "pip install 'clisar[netcdf]' (xarray and h5netcdf)"
#: the CF version the attributes follow
CF_CONVENTIONS = "CF-1.11"
#: how ``pulse_time_utc`` is stored in a file: whole nanoseconds, so that it reads back exactly
TIME_ENCODING = {"units": "nanoseconds since 1970-01-01", "calendar": "proleptic_gregorian",
                 "dtype": "int64"}

#: data.npz's axes and the coordinates they become: {array: (coordinate, dimension, attributes)}
AXES = {
    "freqs_hz": ("frequency", "frequency", {"units": "Hz", "long_name": "stepped frequency f_m",
                                            "standard_name": "radiation_frequency"}),
    "slow_time_s": ("pulse", "pulse", {"units": "s", "long_name": "slow time of the pulse from the CPI midpoint"}),
    "range_axis_m": ("range", "range", {"units": "m", "long_name": "range, positive away from the radar"}),
    "cross_range_axis_m": ("cross_range", "cross_range",
                           {"units": "m", "long_name": "cross-range, positive on the receding side"}),
    "doppler_axis_hz": ("doppler", "cross_range", {"units": "Hz", "long_name": "Doppler of the column's scatterers"}),
}
_ECHO, _IMAGE, _VEC = ("frequency", "pulse"), ("range", "cross_range"), ("xyz",)
#: data.npz's other arrays: {array: (dimensions, units or None, long name)}
VARIABLES = {
    "echo_clean": (_ECHO, None, "full-aperture noise-free echo"),
    "echo_noisy": (_ECHO, None, "observed samples with noise, 0 elsewhere"),
    "mask": (_ECHO, None, "observed samples (true: observed)"),
    "truth": (_IMAGE, None, "truth map: mean visible amplitude of the scatterers projected into the cell"),
    "truth_single_bounce": (_IMAGE, None, "target.amplitude = sbr: the truth map of the single-bounce centres"),
    "los_m": (("pulse", "xyz"), "m", "radar to the body origin, frame coordinates"),
    "rotations": (("pulse", "row", "col"), "1", "rotation from body to frame coordinates"),
    "range_unit": (_VEC, "1", "range unit vector at the CPI midpoint, frame coordinates"),
    "cross_range_unit": (_VEC, "1", "cross-range unit vector at the CPI midpoint, frame coordinates"),
    "range_unit_body": (_VEC, "1", "range unit vector at the CPI midpoint, body coordinates"),
    "cross_range_unit_body": (_VEC, "1", "cross-range unit vector at the CPI midpoint, body coordinates"),
    "omega_eff_rad_s": (("pulse", "xyz"), "rad/s", "effective rotation vector (perpendicular to the line of sight)"),
    "omega_eff_ref_rad_s": (_VEC, "rad/s", "effective rotation vector at the CPI midpoint"),
    "scatterer_offsets_m": (("scatterer", "xyz"), "m", "scatterer offsets, body coordinates"),
    "scatterer_normals": (("scatterer", "xyz"), "1", "scatterer outward unit normals, body coordinates"),
    "scatterer_range_m": (("scatterer",), "m", "scatterer projected on the range unit vector"),
    "scatterer_cross_range_m": (("scatterer",), "m", "scatterer projected on the cross-range unit vector"),
    "visible_amplitudes": (("pulse", "scatterer"), None, "scatterer amplitude after culling back faces"),
    "scatterer_bounces": (("scatterer",), "1", "target.amplitude = sbr: the reflections of each centre's ray paths"),
    "echo_hh": (_ECHO, None, "radar.polarization = full: the HH channel observed with noise, 0 elsewhere"),
    "echo_hh_clean": (_ECHO, None, "radar.polarization = full: the HH channel's noise-free echo"),
    "echo_hv": (_ECHO, None, "radar.polarization = full: the HV channel observed with noise, 0 elsewhere"),
    "echo_hv_clean": (_ECHO, None, "radar.polarization = full: the HV channel's noise-free echo"),
    "echo_vh": (_ECHO, None, "radar.polarization = full: the VH channel observed with noise, 0 elsewhere"),
    "echo_vh_clean": (_ECHO, None, "radar.polarization = full: the VH channel's noise-free echo"),
    "echo_vv": (_ECHO, None, "radar.polarization = full: the VV channel observed with noise, 0 elsewhere"),
    "echo_vv_clean": (_ECHO, None, "radar.polarization = full: the VV channel's noise-free echo"),
    "motion_residual_range_m": (("pulse",), "m", "residual range the observed echo carries"),
    "motion_prediction_range_m": (("pulse",), "m", "residual range from the orbit prediction"),
    "motion_jitter_range_m": (("pulse",), "m", "residual range from the range tracker's jitter"),
    "motion_drift_range_m": (("pulse",), "m", "residual range from the range tracker's drift"),
    "motion_phase_rad": (("pulse",), "rad", "residual phase the observed echo carries"),
}
#: the per-method images stacked along ``method``: {variable: (data.npz prefix, long name)}
STACKED = {"image": ("image_", "image of the sparse aperture"),
           "reference": ("reference_", "image of the full-aperture noise-free echo, same method")}
#: the per-method arrays kept one variable each (only the methods that estimated motion have them)
_PER_METHOD = {"phase_estimate_": ("rad", "estimated residual phase, constant and linear terms removed"),
               "range_estimate_": ("m", "estimated residual range, relative to the pulse nearest the CPI centre")}
#: the units of an array of another name, from its suffix (the names carry their units)
_SUFFIX_UNITS = (("_rad_s", "rad/s"), ("_hz", "Hz"), ("_rad", "rad"), ("_deg", "degree"), ("_m", "m"), ("_s", "s"))


def require_xarray(what: str = "labelled datasets"):
    """The xarray module, or a :class:`~clisar.errors.ClisarError` naming the extra to install."""
    try:
        import xarray
    except ImportError:
        raise ClisarError(f"xarray is needed for {what}: {INSTALL_HINT}") from None
    return xarray


def _suffix_units(name: str) -> str | None:
    return next((u for s, u in _SUFFIX_UNITS if name.endswith(s)), None)


def _attrs(units: str | None, long_name: str) -> dict:
    return {"long_name": long_name} | ({"units": units} if units else {})


def _pulse_times(reference_utc, slow_time_s: np.ndarray) -> np.ndarray | None:
    """(N,) datetime64[ns]: the reference time (a datetime64 or ISO 8601 text, "Z" allowed)
    plus the slow time rounded to the nanosecond; None without a reference time."""
    if reference_utc is None or (isinstance(reference_utc, str) and not reference_utc.strip()):
        return None
    ref = np.datetime64(str(reference_utc).strip().rstrip("Zz"), "ns")
    return ref + np.rint(np.asarray(slow_time_s, np.float64) * 1e9).astype("timedelta64[ns]")


def _method_names(arrays: dict, methods) -> list:
    found = [k[len("image_"):] for k in arrays if k.startswith("image_")]
    if methods is None:
        return found
    return [m for m in methods if m in found] + [m for m in found if m not in methods]


def _dataset(arrays: dict, *, reference_utc=None, methods=None, attrs: dict | None = None) -> xarray.Dataset:
    """The Dataset of data.npz's ``arrays`` (axes as coordinates, images stacked by method in the
    order of ``methods``, then any others found)."""
    xr = require_xarray()
    coords, data_vars = {}, {}
    for key, (name, dim, attrs_) in AXES.items():
        if key in arrays:
            coords[name] = (dim, np.asarray(arrays[key]), dict(attrs_))
    if "slow_time_s" in arrays:
        times = _pulse_times(reference_utc, arrays["slow_time_s"])
        if times is not None:
            coords["pulse_time_utc"] = ("pulse", times, {"long_name": "pulse time (UTC)", "standard_name": "time"})
    names = _method_names(arrays, methods)
    if names:
        coords["method"] = ("method", np.array(names, dtype=str), {"long_name": "imaging.methods entry"})
        for var, (prefix, long_name) in STACKED.items():
            stack = [np.asarray(arrays[prefix + n]) for n in names if prefix + n in arrays]
            if len(stack) == len(names):
                data_vars[var] = (("method",) + _IMAGE, np.stack(stack), {"long_name": long_name})
    stacked = {prefix + n for prefix, _ in STACKED.values() for n in names}
    for key, value in arrays.items():
        if key in AXES or key in stacked:
            continue
        value = np.asarray(value)
        if key in VARIABLES:
            dims, units, long_name = VARIABLES[key]
            if key == "mask" and value.ndim == 1:
                dims = ("pulse",)  # whole pulses
        else:
            prefix = next((p for p in _PER_METHOD if key.startswith(p)), None)
            if prefix is not None and value.ndim == 1:
                units, long_name = _PER_METHOD[prefix]
                dims, long_name = ("pulse",), f"{long_name} ({key[len(prefix):]})"
            else:  # an array this table does not know: its own dimensions, units from its name
                dims = tuple(f"{key}_dim{i}" for i in range(value.ndim))
                units, long_name = _suffix_units(key), key.replace("_", " ")
        data_vars[key] = (dims, value, _attrs(units, long_name))
    ds = xr.Dataset(data_vars, coords=coords, attrs=attrs or {})
    if "pulse_time_utc" in ds.coords:
        ds["pulse_time_utc"].encoding.update(TIME_ENCODING)
    return ds


def _globals(title: str, what: str, created: str = "") -> dict:
    """CF's global attributes: ``Conventions``, ``title``, ``source``, ``history``."""
    when = f"{created}: " if created else ""
    return {"Conventions": CF_CONVENTIONS, "title": title, "source": f"clisar {__version__}",
            "history": f"{when}{what} (clisar {__version__})"}


def run_dataset(arrays: dict, report: dict, scene: dict | None = None) -> xarray.Dataset:
    """The Dataset of a run from ``arrays`` (every array of its data.npz by name), ``report``
    (report.json's content) and ``scene`` (the resolved scene as nested tables, scene.toml's
    content; None: left out). The report and the scene are attributes, as JSON text
    (``report`` is data.npz's ``metadata``), with the data conventions (``data_conventions``)
    and CF's ``Conventions``, ``title``, ``source`` and ``history``."""
    attrs = _globals(f"clisar run: {report.get('scene', '')}", "clisar run", str(report.get("created_utc", "")))
    attrs["data_conventions"] = str(report.get("conventions", ""))
    attrs["report"] = json.dumps(report)
    if scene is not None:
        attrs["scene"] = json.dumps(scene)
    ref = (report.get("geometry") or {}).get("reference_time_utc")
    return _dataset(arrays, reference_utc=ref, methods=list(report.get("methods") or ()), attrs=attrs)


def simulation_dataset(sim, scene: dict | None = None) -> xarray.Dataset:
    """The Dataset of a :class:`~clisar.pipeline.Simulation`: its arrays (``sim.arrays()``) as in
    :func:`run_dataset`, without images; the noise power per sample (``noise_power``) and
    ``scene`` (the scene as nested tables, :func:`clisar.scene.scene_to_dict`; None: left out) as
    JSON text, as attributes."""
    import datetime

    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    attrs = _globals(f"clisar simulation: {sim.scene.name}", "clisar simulate", created)
    attrs["noise_power"] = float(sim.noise_power)
    if scene is not None:
        attrs["scene"] = json.dumps(scene)
    return _dataset(sim.arrays(), reference_utc=sim.geometry.reference_time_utc, attrs=attrs)


#: the ImagingResult fields that become attributes (scalars; booleans as 0 / 1)
_RESULT_ATTRS = ("method", "engine", "fft", "device", "loss", "lam", "lam_rel", "lam_rule", "noise_scale",
                 "huber_delta", "pilot_iterations", "penalty", "dft", "formation", "backprojection", "iterations",
                 "converged", "runtime_s", "setup_s", "objective", "nmse", "range_alignment", "autofocus",
                 "autofocus_s", "autofocus_iterations")


def result_dataset(result, *, name: str | None = None) -> xarray.Dataset:
    """The Dataset of one :class:`~clisar.imaging.ImagingResult`: ``image`` (range, cross_range)
    on its axes (metres, or bins when ``axis_unit`` is "bins"; ``doppler`` in Hz where known),
    the iteration history ``history_<field>`` (iteration), OMP's ``support`` (atom, index), the
    motion estimate's ``phase_estimate`` and ``range_estimate`` (pulse), and how it was made
    as attributes (method, loss, λ, iterations, run time...). ``name``: the ``title``'s label
    (default: the method)."""
    xr = require_xarray()
    metric = result.axis_unit == "m"
    units, in_bins = ("m", "") if metric else ("1", " (bins)")
    coords = {}
    for name, axis in (("range", result.range_axis), ("cross_range", result.cross_range_axis)):
        long_name = AXES[f"{name}_axis_m"][2]["long_name"] + in_bins
        coords[name] = (name, np.asarray(axis), _attrs(units, long_name))
    dop = result.doppler_axis_hz
    if dop is not None and np.size(dop) == np.size(result.cross_range_axis):
        coords["doppler"] = ("cross_range", np.asarray(dop), dict(AXES["doppler_axis_hz"][2]))
    data_vars = {"image": (_IMAGE, np.asarray(result.image), {"long_name": f"{result.method} image"})}
    h = result.history
    if h is not None:
        for field, (unit, long_name) in {"objective": (None, "objective"), "primal_residual": (None, "primal residual"),
                                         "dual_residual": (None, "dual residual"), "penalty": (None, "penalty"),
                                         "wall_s": ("s", "time since the call started"),
                                         "nmse": ("1", "relative error to the truth")}.items():
            data_vars[f"history_{field}"] = (("iteration",), np.asarray(getattr(h, field)), _attrs(unit, long_name))
    if result.support is not None:
        data_vars["support"] = (("atom", "index"), np.asarray(result.support),
                                {"long_name": "OMP atoms in the order chosen (row, column of image)"})
    for key, (unit, long_name) in (("phase_estimate_rad", _PER_METHOD["phase_estimate_"]),
                                   ("range_estimate_m", _PER_METHOD["range_estimate_"])):
        value = getattr(result, key)
        if value is not None:
            data_vars[key.rsplit("_", 1)[0]] = (("pulse",), np.asarray(value),
                                                 _attrs(unit if metric or unit == "rad" else "1", long_name))
    attrs = _globals(f"clisar image: {name or result.method}", "clisar.reconstruct")
    for key in _RESULT_ATTRS:
        value = getattr(result, key)
        attrs[key] = int(value) if isinstance(value, (bool, np.bool_)) else value
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


# ---------------------------------------------------------------------------------------------
# back to data.npz's arrays, and reading a run's folder
# ---------------------------------------------------------------------------------------------
def run_arrays(ds: xarray.Dataset) -> dict:
    """data.npz's arrays from a run's Dataset (:func:`run_dataset`, or data.nc read back): the
    coordinates under their array names (``freqs_hz``...), ``image_<method>`` and
    ``reference_<method>`` per method, every other variable by its name."""
    out = {}
    for key, (name, _, _) in AXES.items():
        if name in ds.variables:
            out[key] = ds[name].values
    methods = [str(m) for m in ds["method"].values] if "method" in ds.coords else []
    for var, (prefix, _) in STACKED.items():
        if var in ds.data_vars:
            for i, m in enumerate(methods):
                out[prefix + m] = ds[var].values[i]
    for key in ds.data_vars:
        if key not in STACKED:
            out[str(key)] = ds[key].values
    return out


def _missing(path: Path, what: str) -> ClisarValueError:
    found = sorted(p.name for p in path.iterdir())[:8]
    return ClisarValueError(f"open_run: {str(path)!r} has no {what}; expected the output folder of `clisar run` "
                            f"(found: {', '.join(found) or 'nothing'})")


def open_run(folder) -> xarray.Dataset:
    """A run's output folder as one labelled ``xarray.Dataset`` (see the module docstring): its
    data.nc where the run wrote one (``output.formats`` with "netcdf"), else its data.npz with
    report.json and scene.toml. Raises :class:`~clisar.errors.ClisarValueError` naming the
    folder and what is missing; needs xarray (``pip install 'clisar[netcdf]'``)."""
    xr = require_xarray("clisar.open_run")
    path = Path(folder).expanduser()
    if not path.is_dir():
        raise ClisarValueError(f"open_run: {str(path)!r} is not a folder; expected the output folder of a run "
                               "(clisar run scene.toml --out DIR)")
    nc = path / "data.nc"
    if nc.is_file():
        with xr.open_dataset(nc, engine="h5netcdf") as ds:
            return ds.load()
    npz = path / "data.npz"
    if not npz.is_file():
        raise _missing(path, "data.nc or data.npz (output.formats holds neither \"npz\" nor \"netcdf\"?)")
    for name in ("report.json", "scene.toml"):
        if not (path / name).is_file():
            raise _missing(path, name)
    import tomllib

    try:
        with np.load(npz, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files if k not in ("conventions", "metadata")}
        report = json.loads((path / "report.json").read_text())
        scene = tomllib.loads((path / "scene.toml").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # a damaged file: NumPy, json and tomllib raise ValueErrors
        why = f"{type(exc).__name__}: {exc}"
        raise ClisarValueError(f"open_run: cannot read the run in {str(path)!r} ({why})") from None
    return run_dataset(arrays, report, scene)
