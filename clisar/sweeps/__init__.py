"""Parameter sweeps: many scenes (axes × explicit cases × seeds) run as Dask tasks.

* :mod:`clisar.sweeps.spec`: the sweep file (a scene file plus a ``[sweep]`` table) and its cases
* :mod:`clisar.sweeps.worker`: one case on a worker (device resolved once per worker)
* :mod:`clisar.sweeps.runner`: :func:`sweep`, on a ``dask.distributed`` cluster or in process
* :mod:`clisar.sweeps.store`: the results folder (records, arrays, results.csv; resumable)
* :mod:`clisar.sweeps.summary`: mean ± std over seeds, summary.md and plots
"""

from .runner import SweepResult, local_cluster_plan, sweep
from .spec import EXAMPLE, SAVE_OPTIONS, Case, SweepSpec, case_id, load_sweep, sweep_from_dict, sweep_to_toml
from .store import SweepStore
from .summary import aggregate, write_summary
from .worker import WorkerSetup, run_case

__all__ = ["sweep", "SweepResult", "SweepSpec", "Case", "SweepStore", "WorkerSetup", "load_sweep",
           "sweep_from_dict", "sweep_to_toml", "case_id", "run_case", "aggregate", "write_summary",
           "local_cluster_plan", "SAVE_OPTIONS", "EXAMPLE"]
