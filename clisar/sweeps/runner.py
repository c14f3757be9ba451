"""Running a sweep: cases as Dask tasks on a cluster (or one by one in this process).

:func:`sweep` expands the spec, skips the cases the results folder already holds, submits the
rest to a ``dask.distributed`` cluster and stores each result as it arrives. Without a client
it starts a ``LocalCluster`` sized to the machine's OpenCL devices: one worker per GPU, each
pinned to its GPU; on a machine with only CPU devices two workers (see :data:`CPU_WORKERS`).
``workers=0`` runs the cases in this
process, one after the other, with no Dask at all: the serial reference and a debugging aid.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import importlib.util
import os
import signal
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ClisarValueError
from ..scene import scene_to_dict
from .spec import Case, SweepSpec, load_sweep, scene_files, sweep_from_dict
from .store import SweepStore, table_rows
from .worker import CaseTask, WorkerSetup, run_case, run_group

if TYPE_CHECKING:
    from collections.abc import Callable

    from distributed import Client

__all__ = ["sweep", "SweepResult", "local_cluster_plan", "case_groups", "TABLE_EVERY_S", "GROUP_MAX_CASES",
           "GROUP_MEMORY_BYTES"]

#: LocalCluster workers on a machine without GPUs. An OpenCL CPU device spreads each kernel over
#: every core, yet two workers measured 2.2-2.9x the cases per minute of one on a 2-core Xeon with
#: PoCL (bench/results/sweep-*): one worker's Python stages and the solvers' gaps between small
#: kernel launches leave the cores idle, and a second worker fills them.
CPU_WORKERS = 2

#: results.csv is rewritten at least this often (seconds) while a sweep runs, and at its end
TABLE_EVERY_S = 30.0

#: batch_cases: at most this many cases in a group (one worker's batch), so that a worker's
#: group does not leave the others idle at the end of a sweep
GROUP_MAX_CASES = 16
#: batch_cases: the imaging plans' device memory of a group's batch (every method's
#: ``ImagingPlan.memory_bytes`` of the group's problems, summed) stays within this many bytes
#: (a group larger is split; a case larger alone runs alone)
GROUP_MEMORY_BYTES = 1 << 30


@dataclasses.dataclass
class SweepResult:
    """What :func:`sweep` returns.

    ``cases``: every :class:`~clisar.sweeps.spec.Case` in sweep order; ``records``: case_id →
    record (status "ok" or "error", metrics per method, timings, device, worker, error);
    ``arrays``: case_id → arrays of the cases run now, kept only when there is no ``out``
    folder; ``ran`` / ``skipped``: how many cases ran now / were already finished;
    ``wall_s``: seconds for the whole call; ``files``: what was written (empty without ``out``).
    """

    spec: SweepSpec
    cases: list
    records: dict
    arrays: dict
    ran: int
    skipped: int
    wall_s: float
    out: Path | None = None
    files: list = dataclasses.field(default_factory=list)
    scheduler: str = ""

    @property
    def failed(self) -> list:
        """Cases whose record says error."""
        return [c for c in self.cases if self.records.get(c.case_id, {}).get("status") == "error"]

    @property
    def ok(self) -> list:
        return [c for c in self.cases if self.records.get(c.case_id, {}).get("status") == "ok"]

    def rows(self) -> list:
        """The results table as one dict per case (the rows of results.csv)."""
        return table_rows(self.cases, self.records, self.spec.varied_keys, self.spec.methods)


def local_cluster_plan(device=None, workers=None, *, check_only=False) -> tuple[int, list | None]:
    """(number of workers, device selection per worker or None) for a LocalCluster here.

    ``device``: one selection for every worker (default one worker unless ``workers``);
    otherwise one worker per GPU, pinned, or :data:`CPU_WORKERS` (at most the core count) on the
    CPU device. ``check_only``: validate
    ``workers`` and ``device`` (it must name a device of this machine) and return (0, None)."""
    from ..device import devices, find_device

    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ClisarValueError(f"workers: expected an integer >= 0 (0: run in this process), got {workers!r}")
    if device is not None:
        find_device(device)  # DeviceNotFoundError, naming the devices there are
        return (0, None) if check_only else ((workers or 1), [device])
    if check_only:
        return 0, None
    gpus = [i for i in devices() if i.type.upper() == "GPU"]
    if gpus:
        return (workers or len(gpus)), [f"{i.index}" for i in gpus]
    return (workers or max(1, min(CPU_WORKERS, os.cpu_count() or 1))), None


def sweep(spec: SweepSpec | os.PathLike | str | dict, out: os.PathLike | str | None = None, *,
          client: Client | str | None = None, workers: int | None = None, device: str | None = None,
          retry_failed: bool = True, progress: Callable[[dict], None] | None = None, dashboard: str | None = None,
          force: bool = False, summary: bool = False, batch_cases: bool = True,
          batch_max_cases: int = GROUP_MAX_CASES, batch_memory_bytes: int = GROUP_MEMORY_BYTES) -> SweepResult:
    """Run every case of a sweep; resume from ``out`` when it holds an earlier run.

    ``spec``: a :class:`SweepSpec`, a sweep TOML file, or its dictionary. ``out``: results
    folder (see :mod:`clisar.sweeps.store`); None keeps everything in memory and resumes nothing.
    ``client``: a ``distributed.Client`` or a scheduler address (``"tcp://host:8786"``); None
    starts a LocalCluster (see :func:`local_cluster_plan`) for this call. ``workers``: LocalCluster
    size (0: run in this process without Dask). ``device``: a device selection for every worker,
    over the scenes' own ``device`` (default: the scene's device, else per-worker pinning to the
    GPUs, else ``CLISAR_DEVICE``, GPU, CPU). ``retry_failed``: re-run cases recorded as failed.
    ``progress(event: dict)``: called once at the start (``kind`` "start") and after each case
    (``kind`` "case": done, total, case, record). ``dashboard``: the LocalCluster's dashboard
    and metrics address (default "127.0.0.1:0": this machine only, a free port; "0.0.0.0:8787"
    serves other machines; the dashboard pages need bokeh, the ``dashboard`` extra). A local
    cluster's scheduler and workers listen on 127.0.0.1 only.
    ``force``: add this sweep's cases to a folder that holds a sweep with another name or base
    scene (its spec is archived under ``history/``; its records stay). ``summary``: also write
    summary.md, summary.csv and plots/ (see :func:`clisar.sweeps.write_summary`) before the
    folder is released. ``batch_cases``: run the cases in groups (:func:`case_groups`: equal data
    shape and imaging methods, at most ``batch_max_cases`` cases and ``batch_memory_bytes`` of
    imaging-plan memory a group), each group one task that images its cases together
    (:func:`clisar.pipeline.image_many`) with the same results; False: one task per case.

    Nothing is written before the spec is valid and the cluster is up; the folder is locked
    while the sweep runs, so two sweeps never write into one folder at once.
    """
    t0 = time.perf_counter()
    spec = _as_spec(spec)
    if client is not None and workers is not None:
        raise ClisarValueError("workers: give either a client (an existing cluster) or workers (a local one), not both")
    if workers != 0 and importlib.util.find_spec("distributed") is None:
        raise ClisarValueError("workers: running the cases on a Dask cluster needs dask.distributed, which is not "
                               "installed: pip install 'clisar[sweep]'; or pass workers=0 (CLI: --workers 0) to run "
                               "them in this process")
    if client is None:
        local_cluster_plan(device, workers, check_only=True)
    if isinstance(batch_max_cases, bool) or not isinstance(batch_max_cases, int) or batch_max_cases < 1:
        raise ClisarValueError(f"batch_max_cases: expected an integer >= 1, got {batch_max_cases!r}")
    if (isinstance(batch_memory_bytes, bool) or not isinstance(batch_memory_bytes, (int, float))
            or not batch_memory_bytes > 0):
        raise ClisarValueError(f"batch_memory_bytes: expected a positive number of bytes, got {batch_memory_bytes!r}")
    cases = spec.expand()
    save = list(spec.save)
    store = SweepStore(out) if out is not None else None
    plan = {c.case_id: (None, save) for c in cases}  # case id → (record to reuse, what a run keeps)
    if store is not None:
        store.check(spec, force=force)
        plan = {c.case_id: store.resume(c, save, retry_failed) for c in cases}
    records = {cid: rec for cid, (rec, _) in plan.items() if rec is not None}
    save_for = {cid: keep for cid, (_, keep) in plan.items()}
    todo = [c for c in cases if c.case_id not in records]
    skipped = len(cases) - len(todo)
    notify = progress or (lambda event: None)
    arrays_kept = {}
    last_table = [time.perf_counter()]

    latch = _InterruptLatch()

    def finish(case: Case, record: dict, arrays: dict):
        if store is not None:
            record = store.write(case, record, arrays, save_for[case.case_id])
            if time.perf_counter() - last_table[0] > TABLE_EVERY_S:  # a long sweep's table stays current
                store.write_table(cases, records | {case.case_id: record}, spec.varied_keys, spec.methods)
                last_table[0] = time.perf_counter()
        else:
            record = dict(record, params=case.params, seed=case.seed, saved=save)
            if arrays:
                arrays_kept[case.case_id] = arrays
        records[case.case_id] = record
        notify({"kind": "case", "done": len(records), "total": len(cases), "case": case, "record": record})
        latch.check()  # a Ctrl-C whose KeyboardInterrupt was swallowed stops the sweep here

    contents = _file_contents(todo)
    tasks = [CaseTask(case_id=c.case_id, index=c.index, scene=scene_to_dict(c.scene), save=save_for[c.case_id],
                      device=device, files=_files_of(c, contents)) for c in todo]
    files = []
    with latch, _executor(todo, client, workers, device, dashboard) as (run_all, where):
        if store is not None:
            store.open(spec, cases)
        try:
            try:
                notify({"kind": "start", "total": len(cases), "skipped": skipped, "todo": len(todo), **where})
                grouping = None
                if batch_cases:
                    grouping = functools.partial(case_groups, todo, max_cases=batch_max_cases,
                                                 memory_bytes=batch_memory_bytes)
                run_all(todo, tasks, finish, grouping)
            finally:
                # whatever happened (Ctrl-C included), the table shows every case, finished or pending
                if store is not None:
                    files.append(store.write_table(cases, records, spec.varied_keys, spec.methods))
            result = SweepResult(spec=spec, cases=cases, records=records, arrays=arrays_kept, ran=len(todo),
                                 skipped=skipped, wall_s=time.perf_counter() - t0,
                                 out=None if store is None else store.root, files=files, scheduler=where["scheduler"])
            if summary and store is not None:
                from .summary import write_summary

                files += write_summary(result)
                result.wall_s = time.perf_counter() - t0
        finally:
            if store is not None:
                store.close()
    return result


class _InterruptLatch:
    """Remembers a Ctrl-C (SIGINT) while a sweep runs. Python's handler raises KeyboardInterrupt
    wherever the main thread is, and an exception raised in a destructor or a weakref callback
    (a released Dask future, a collected buffer) is printed and dropped: the sweep then ran to
    the end as if nothing was pressed. The handler here records the signal before raising, and
    :meth:`check`, called after every finished case, raises again if it was lost."""

    def __init__(self):
        self.hit = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            previous = signal.getsignal(signal.SIGINT)
            if callable(previous):  # an ignored or default-action SIGINT is left as it is
                def handler(signum, frame):
                    self.hit = True
                    previous(signum, frame)

                self._previous = previous
                signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
        return False

    def check(self):
        if self.hit:
            raise KeyboardInterrupt


def _as_spec(spec) -> SweepSpec:
    if isinstance(spec, (str, os.PathLike)):
        return load_sweep(spec)
    if isinstance(spec, dict):
        return sweep_from_dict(spec)
    if not isinstance(spec, SweepSpec):
        raise ClisarValueError(f"spec: expected a SweepSpec, a sweep TOML file or a dict, got {type(spec).__name__}")
    return spec


def _file_contents(cases) -> dict:
    """path → bytes of every mesh and TLE file the cases name (read once: workers get the bytes,
    so a cluster needs no shared filesystem, and every case uses the content its id hashed)."""
    out = {}
    for case in cases:
        for key, path in scene_files(case.scene).items():
            if path not in out:
                try:
                    out[path] = Path(path).read_bytes()
                except OSError as exc:
                    raise ClisarValueError(f"{key}: file {path!r} cannot be read ({exc.strerror or exc})") from None
    return out


def _files_of(case: Case, contents: dict) -> dict:
    return {k: {"name": Path(p).name, "path": p, "data": contents[p]} for k, p in scene_files(case.scene).items()}


def case_groups(cases: list, workers: int = 1, *, max_cases: int = GROUP_MAX_CASES,
                memory_bytes: int = GROUP_MEMORY_BYTES) -> list:
    """The cases (:class:`~clisar.sweeps.spec.Case`) in groups a worker runs together: lists of
    indices into ``cases``, in sweep order of each group's first case.

    Cases are grouped when their scenes give data of the same shape (radar.n_freqs,
    radar.n_pulses, radar.precision) for the same imaging methods and channels on the same
    device. A group holds at most ``max_cases`` cases, with several ``workers`` at most half a
    worker's share of the cases with its key (so every worker gets two groups or more, and none
    waits at the end for another's large group), and no more than fit
    ``memory_bytes``: the sum over its methods of the imaging plan's device memory for the
    group's problems (:func:`clisar.pipeline.imaging_plan_bytes`). A case whose plans cannot be
    estimated, or whose estimate alone exceeds the budget, forms a group by itself."""
    from ..pipeline import imaging_plan_bytes

    keyed: dict = {}
    for i, case in enumerate(cases):
        sc = case.scene
        channels = tuple(sc.imaging.channels) if sc.radar.polarization == "full" else ()
        key = (sc.radar.n_freqs, sc.radar.n_pulses, sc.radar.precision, sc.radar.polarization, channels,
               tuple(sc.imaging.methods), sc.device)
        keyed.setdefault(key, []).append(i)
    groups = []
    for members in keyed.values():
        size = _group_size(cases[members[0]].scene, max_cases, memory_bytes, imaging_plan_bytes)
        if workers > 1:
            size = min(size, -(-len(members) // (2 * workers)))
        size = max(1, size)
        groups += [members[j:j + size] for j in range(0, len(members), size)]
    return sorted(groups, key=lambda g: g[0])


def _group_size(scene, max_cases: int, budget: float, plan_bytes) -> int:
    """The most cases of ``scene``'s kind (at most ``max_cases``) whose imaging plans fit ``budget``."""
    try:
        if len(plan_bytes(scene, 1)) < len(scene.imaging.methods):  # some plan needs the data: alone
            return 1
        best = 1
        for k in range(2, max_cases + 1):
            if sum(b for _, b in plan_bytes(scene, k).values()) > budget:
                break
            best = k
        return best
    except Exception:  # an estimate that fails: the case runs alone, where its own error shows
        return 1


def _run_serial(todo, tasks, finish, grouping=None):
    if grouping is None:
        for case, task in zip(todo, tasks):
            finish(case, *run_case(task))
        return
    for group in grouping(1):
        for i, (record, arrays) in zip(group, run_group([tasks[i] for i in group])):
            finish(todo[i], record, arrays)


@contextlib.contextmanager
def _executor(todo, client, workers, device, dashboard):
    """(run_all(todo, tasks, finish), description) on the chosen scheduler; a cluster this
    starts (or a client it opens) is closed on the way out."""
    if not todo:
        yield _run_serial, {"scheduler": "none (every case was finished)", "workers": None, "dashboard": None}
        return
    if workers == 0:
        yield _run_serial, {"scheduler": "in-process", "workers": None, "dashboard": None}
        return
    from distributed import Client, LocalCluster

    own_cluster = own_client = None
    try:
        if client is None:
            n, pins = local_cluster_plan(device, workers)
            # everything on the loopback interface (Dask's default HTTP server would listen on every
            # interface), on free ports so two sweeps (or a notebook's cluster) never collide
            own_cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0" if dashboard is None else dashboard)
            client = own_client = Client(own_cluster)
            client.register_plugin(WorkerSetup(pins if device is None else None, ignore_interrupt=True))
        elif isinstance(client, str):
            address = client
            try:
                client = own_client = Client(address, timeout="20s")
            except (OSError, ValueError, TimeoutError) as exc:
                raise ClisarValueError(f"scheduler: cannot connect to {address!r} ({type(exc).__name__}: {exc}); "
                                       "expected the address of a running Dask scheduler, e.g. tcp://host:8786") from None
        elif not isinstance(client, Client):
            raise ClisarValueError(f"client: expected a distributed.Client, a scheduler address or None, got "
                                   f"{type(client).__name__}")
        n_workers = len(client.scheduler_info().get("workers", {}))
        # a LocalCluster serves the dashboard only with bokeh installed; a remote scheduler may have it
        link = getattr(client, "dashboard_link", None) if (own_cluster is None or _has_bokeh()) else None
        where = {"scheduler": str(client.scheduler.address), "workers": n_workers, "dashboard": link}
        yield functools.partial(_run_dask, client, device), where
    finally:
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()


def _run_dask(client, device, todo, tasks, finish, grouping=None):
    from distributed import as_completed

    by_key, futures = {}, []
    # each distinct file goes to the cluster once; tasks carry a reference to it
    shared = {}
    for task in tasks:
        for info in task["files"].values():
            if info["path"] not in shared:
                shared[info["path"]] = client.scatter(info["data"], hash=True)
            info["data"] = shared[info["path"]]
    try:
        if grouping is None:
            groups = [[i] for i in range(len(todo))]
        else:
            groups = grouping(max(1, len(client.scheduler_info().get("workers", {}))))
        for group in groups:
            # the key names what the result holds, so concurrent sweeps of the same case on one
            # scheduler share a task only when they ask for the same arrays on the same device
            if len(group) == 1:
                case, task = todo[group[0]], tasks[group[0]]
                variant = hashlib.sha256(repr((task["save"], device)).encode()).hexdigest()[:8]
                fut = client.submit(run_case, task, key=f"clisar-case-{case.case_id}-{variant}", pure=False)
            else:
                variant = hashlib.sha256(repr(([tasks[i]["save"] for i in group], device)).encode()).hexdigest()[:8]
                ids = hashlib.sha256(" ".join(todo[i].case_id for i in group).encode()).hexdigest()[:16]
                fut = client.submit(run_group, [tasks[i] for i in group], key=f"clisar-group-{ids}-{variant}",
                                    pure=False)
            by_key[fut.key] = group
            futures.append(fut)
        for fut in as_completed(futures):
            group = by_key[fut.key]
            try:
                results = fut.result() if len(group) > 1 else [fut.result()]
            except Exception as exc:  # the worker died (KilledWorker) or the task was lost: record it
                results = [(_lost(todo[i], exc), {}) for i in group]
            for i, (record, arrays) in zip(group, results):
                finish(todo[i], record, arrays)
            fut.release()
    except BaseException:
        if futures:
            try:
                client.cancel(futures)
            except Exception:  # the cluster may already be gone; nothing more to cancel
                pass
        raise


def _lost(case: Case, exc: BaseException) -> dict:
    return {"case_id": case.case_id, "index": case.index, "status": "error",
            "error": {"type": type(exc).__name__, "message": str(exc) or type(exc).__name__,
                      "traceback": "the task failed outside the case (worker lost or task cancelled)"}}


def _has_bokeh() -> bool:
    return importlib.util.find_spec("bokeh") is not None
