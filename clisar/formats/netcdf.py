"""data.nc: a run as NetCDF-4 (HDF5) through xarray and h5netcdf (the extra ``clisar[netcdf]``).

The file is the Dataset of :func:`clisar.formats.labelled.run_dataset`: the dimensions, the
coordinates with their ``units`` and ``long_name``, every array of data.npz and the report and
scene as JSON text in the global attributes, with CF's ``Conventions``, ``title``, ``source``
and ``history``. Complex arrays are stored as h5netcdf writes them, HDF5 compound types of two
floats ``r`` and ``i`` named ``_PFNC_FLOAT_COMPLEX_TYPE`` / ``_PFNC_DOUBLE_COMPLEX_TYPE`` (the
nc-complex convention, which netCDF4-python 1.7 and later reads with ``auto_complex=True``),
so that ``xarray.open_dataset("data.nc")`` returns them complex64 / complex128 as written; the
mask is int8 with the attribute ``dtype = "bool"``, which xarray decodes; the pulse times are
int64 nanoseconds since 1970-01-01 UTC.

* :func:`run_files`: ``{"data.nc": bytes}`` for a run's output folder;
* :func:`dataset_bytes`: any Dataset as NetCDF-4 bytes;
* :func:`read_aperture`: what ``clisar reconstruct`` reads from a .nc file.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ClisarValueError
from . import aperture
from .labelled import require_xarray, run_arrays, run_dataset

if TYPE_CHECKING:
    import xarray

__all__ = ["run_files", "dataset_bytes", "read_aperture", "ENGINE"]

#: the xarray engine that writes and reads the files
ENGINE = "h5netcdf"
#: gzip level of every numeric array (HDF5 deflate)
_COMPLEVEL = 4


def dataset_bytes(ds: xarray.Dataset) -> bytes:
    """``ds`` as NetCDF-4 bytes (engine h5netcdf; numeric arrays compressed with gzip)."""
    require_xarray("NetCDF files")
    encoding = {name: {"zlib": True, "complevel": _COMPLEVEL} for name, v in ds.variables.items()
                if v.ndim and v.dtype.kind in "biufc" and name not in ds.dims}
    with tempfile.TemporaryDirectory(prefix="clisar-nc-") as tmp:  # every xarray since 2024.1 writes a path
        path = os.path.join(tmp, "data.nc")
        ds.to_netcdf(path, engine=ENGINE, encoding=encoding)
        return Path(path).read_bytes()


def run_files(run, arrays: dict, report: dict) -> dict[str, bytes]:
    """``{"data.nc": bytes}``: the run as NetCDF-4 (see the module docstring). ``arrays``: every
    array of data.npz by name; ``report``: report.json's content; ``run``: the
    :class:`~clisar.pipeline.RunResult`, whose scene the file stores as scene.toml does."""
    import tomllib

    from ..scene import portable_scene, scene_to_toml

    scene, _ = portable_scene(run.simulation.scene)  # as scene.toml holds it, so open_run reads the same either way
    return {"data.nc": dataset_bytes(run_dataset(arrays, report, tomllib.loads(scene_to_toml(scene))))}


def read_aperture(path) -> tuple:
    """(data, mask, truth, axes, arrays) from a .nc file, as ``clisar reconstruct`` reads an .npz
    (:func:`clisar.formats.aperture`): ``data`` the first of ``echo_noisy``, ``data`` (M × N),
    ``mask`` the file's ((M, N) or (N,), any 0/1 dtype; every pulse observed without one),
    ``truth`` or None, ``axes`` the keyword arguments ``range_axis_m`` and ``cross_range_axis_m``
    where the file has both axes (empty otherwise), ``arrays`` every array by its data.npz name
    (a run's data.nc: ``echo_clean``, ``reference_<method>``, ``image_<method>``...). Raises
    ClisarValueError ("input: ...")."""
    src = Path(path)
    if not src.is_file():
        raise ClisarValueError(f"input: {str(src)!r} is not a file")
    xr = require_xarray("reading .nc files")
    try:
        with xr.open_dataset(src, engine=ENGINE) as ds:
            arrays = run_arrays(ds.load())
    except Exception as exc:  # h5py, h5netcdf and xarray report unreadable files with assorted exceptions
        raise ClisarValueError(f"input: cannot read {str(src)!r} as NetCDF-4 ({type(exc).__name__}: {exc})") from None
    return aperture(arrays, str(src))
