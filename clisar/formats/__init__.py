"""Data formats a run can write beside its report: the names ``output.formats`` takes, the
optional extra each needs, and one entry point that builds a format's files.

* ``npz`` and ``mat`` (NumPy and MATLAB/Octave; the default, written by :mod:`clisar.report`)
  need nothing beyond clisar's core;
* ``netcdf`` (``data.nc``, :mod:`clisar.formats.netcdf`) needs xarray and h5netcdf, the extra
  ``clisar[netcdf]``;
* ``sicd`` (one ``image_<method>.sicd`` per method) and ``cphd`` (``data.cphd``) need sarpy, the
  extra ``clisar[sarpy]``.

Each optional format is a module of this package with one function, ``run_files(run, arrays,
report) -> {file name: bytes}`` (``run`` the :class:`~clisar.pipeline.RunResult`, ``arrays``
every array of data.npz by name, ``report`` the content of report.json), imported only when
the format is written. This package imports none of them, nor their third-party modules.

:func:`aperture` picks from a file's arrays what ``clisar reconstruct`` images, whatever the
format that held them.
"""

from __future__ import annotations

import importlib
import importlib.util

import numpy as np

from ..errors import ClisarValueError

__all__ = ["FORMATS", "DEFAULT_FORMATS", "EXTRAS", "DATA_KEYS", "missing_extra", "run_files", "aperture"]

#: every format ``output.formats`` takes
FORMATS = ("npz", "mat", "netcdf", "sicd", "cphd")
#: what a run writes unless ``output.formats`` says otherwise
DEFAULT_FORMATS = ("npz", "mat")
#: the optional formats: {format: (the pip extra, the modules it installs)}
EXTRAS = {"netcdf": ("clisar[netcdf]", ("xarray", "h5netcdf")),
          "sicd": ("clisar[sarpy]", ("sarpy",)),
          "cphd": ("clisar[sarpy]", ("sarpy",))}
#: the module of this package that writes each optional format
_MODULES = {"netcdf": "netcdf", "sicd": "sicd", "cphd": "cphd"}


def _check(fmt: str, what: str) -> None:
    if fmt not in FORMATS:
        raise ClisarValueError(f"{what}: expected one of {', '.join(map(repr, FORMATS))}, got {fmt!r}")


def missing_extra(fmt: str) -> str | None:
    """The pip extra to install for ``fmt`` (``"clisar[netcdf]"``, ``"clisar[sarpy]"``) when one of
    the modules it needs is not installed; None when the format can be written (npz and mat
    always). Nothing is imported: the modules are only looked for."""
    _check(fmt, "fmt")
    extra, modules = EXTRAS.get(fmt, (None, ()))
    if any(importlib.util.find_spec(m) is None for m in modules):
        return extra
    return None


def run_files(fmt: str, run, arrays: dict, report: dict) -> dict[str, bytes]:
    """The files of the optional format ``fmt`` for ``run``: {file name in the output folder:
    contents}, from the module ``clisar.formats.<module>`` of that format (imported now).
    ``arrays``: every array of data.npz by name; ``report``: the content of report.json."""
    _check(fmt, "fmt")
    if fmt not in _MODULES:
        raise ClisarValueError(f"fmt: {fmt!r} is written by clisar.report itself; expected one of "
                               f"{', '.join(map(repr, _MODULES))}")
    extra = missing_extra(fmt)
    if extra is not None:
        modules = " and ".join(EXTRAS[fmt][1])
        raise ClisarValueError(f"output.formats: {fmt!r} needs {modules}, which are not installed: "
                               f"pip install '{extra}'")
    module = importlib.import_module(f"{__name__}.{_MODULES[fmt]}")
    return module.run_files(run, arrays, report)


#: the names of the data array ``clisar reconstruct`` images, first found wins: a run's, then a plain one
DATA_KEYS = ("echo_noisy", "data")


def aperture(arrays: dict, source: str) -> tuple:
    """(data, mask, truth, axes, arrays): what ``clisar reconstruct`` images, from ``arrays``
    (every array of a file by its data.npz name; ``source`` names the file in errors). ``data``:
    the first of :data:`DATA_KEYS` (M × N); ``mask``: the file's ((M, N) or (N,), any 0/1 dtype; a
    MATLAB 1 × N row as (N,)), every pulse observed without one; ``truth`` or None; ``axes``:
    ``range_axis_m`` and ``cross_range_axis_m`` (keyword arguments of ``reconstruct``) where the
    file has both, else empty. Raises ClisarValueError ("input: ...")."""
    key = next((k for k in DATA_KEYS if k in arrays), None)
    if key is None:
        raise ClisarValueError(f"input: {source!r} holds no array named {' or '.join(map(repr, DATA_KEYS))} "
                               f"(M frequencies x N pulses); found {sorted(arrays)}")
    data = np.asarray(arrays[key])
    mask = np.asarray(arrays["mask"]) if "mask" in arrays else np.ones(data.shape[-1], bool)
    if mask.ndim == 2 and mask.shape[0] == 1 and data.shape[-1] == mask.shape[1] and data.shape[0] != 1:
        mask = mask[0]  # MATLAB stores a vector as a 1 × N matrix
    truth = np.asarray(arrays["truth"]) if "truth" in arrays else None
    axes = {}
    if "range_axis_m" in arrays and "cross_range_axis_m" in arrays:
        axes = {k: np.ravel(arrays[k]) for k in ("range_axis_m", "cross_range_axis_m")}
    return data, mask, truth, axes, arrays
