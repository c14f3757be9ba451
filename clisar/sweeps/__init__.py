"""Parameter sweeps: many scenes (axes × explicit cases × seeds) run as Dask tasks.

* :mod:`clisar.sweeps.spec`: the sweep file (a scene file plus a ``[sweep]`` table) and its cases
* :mod:`clisar.sweeps.worker`: one case on a worker (device resolved once per worker)
* :mod:`clisar.sweeps.runner`: :func:`sweep`, on a ``dask.distributed`` cluster or in process
* :mod:`clisar.sweeps.store`: the results folder (records, arrays, results.csv; resumable)
* :mod:`clisar.sweeps.summary`: mean ± std over seeds, summary.md and plots

Names are imported from their modules on first use: the runner loads dask.distributed (0.25 s),
which ``clisar --help`` and the in-process mode (``workers=0``) never need.
"""

import importlib

#: public name → the module that defines it
_HOMES = {
    "sweep": "runner", "SweepResult": "runner", "local_cluster_plan": "runner",
    "EXAMPLE": "spec", "SAVE_OPTIONS": "spec", "Case": "spec", "SweepSpec": "spec", "case_id": "spec",
    "load_sweep": "spec", "sweep_from_dict": "spec", "sweep_to_toml": "spec",
    "SweepStore": "store", "aggregate": "summary", "write_summary": "summary",
    "WorkerSetup": "worker", "run_case": "worker",
}

__all__ = list(_HOMES)


def __getattr__(name):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'clisar.sweeps' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{home}", __name__), name)


def __dir__():
    return sorted(list(globals()) + __all__)
