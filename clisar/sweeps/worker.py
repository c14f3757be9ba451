"""What runs on a worker: one sweep case in, one record (and its arrays) out.

A worker process resolves its OpenCL device once (cached by :func:`clisar.get_device`) and keeps
it, with its built programs and FFT plans, for every case it runs. :class:`WorkerSetup` (a
Dask worker plugin) pins each worker of a cluster to one device. A case runs on the sweep's
``device`` if one was given, else the scene's ``device``, else the worker's pinned device,
else ``CLISAR_DEVICE``, then the first GPU, then the first CPU.

:func:`run_case` never raises for a failing case: the error (type, message, traceback) goes
into the record, so one bad case cannot stop a sweep. :func:`run_group` runs a group of cases
(:func:`clisar.sweeps.runner.case_groups`): each is simulated alone, all are imaged together
(:func:`clisar.pipeline.image_many`: one batched solve per method and setting), and each gets
the record and arrays :func:`run_case` would give it; a case that fails, fails alone.
"""

from __future__ import annotations

import datetime
import hashlib
import os
import platform
import signal
import tempfile
import threading
import time
import traceback
import warnings
import zlib
from pathlib import Path

import numpy as np

from .._version import __version__
from .._io import write_atomic

__all__ = ["CaseTask", "run_case", "run_group", "WorkerSetup", "device_state"]

# The device this process is pinned to (a selection string), set by WorkerSetup.
_PINNED: str | None = None
# One case at a time per process: a worker with several threads still shares one in-order queue,
# and timings stay those of one case.
_CASE_LOCK = threading.Lock()


class CaseTask(dict):
    """What a worker needs for one case (plain data, cheap to send): ``case_id``, ``index``,
    ``scene`` (nested dicts), ``save`` (list), ``device`` (a selection or None), ``files``
    (scene key → {name, data}: the bytes of its mesh / TLE files, a Dask future on a cluster)."""


def device_state(dev) -> dict:
    """Counters that show reuse: the context's id, programs built and FFT plans cached."""
    from .. import fft

    return {"context_id": f"{os.getpid()}:{id(dev.context):x}", "programs_built": dev.programs_built,
            "fft_plans": fft.cached_plans()}


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


def _worker_name() -> str:
    try:
        from distributed import get_worker

        w = get_worker()
        return str(w.name)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def _new_record(task: dict) -> dict:
    return {"case_id": task["case_id"], "index": task["index"], "status": "error",
            "worker": _worker_name(), "host": platform.node(), "pid": os.getpid(), "started_utc": _now(),
            "clisar_version": __version__}


def _failed(record: dict, exc: BaseException, renamed: dict) -> None:
    """The error of a failing case into its record (the user's file names, not the worker's copies)."""
    message, trace = str(exc), traceback.format_exc(limit=20)
    for local, original in renamed.items():  # name the user's file, not the worker's copy
        message, trace = message.replace(local, original), trace.replace(local, original)
    record["error"] = {"type": type(exc).__name__, "message": message, "traceback": trace}


def _start(task: dict, record: dict, renamed: dict):
    """(scene, device) of a case, its device noted in ``record``; ``renamed`` gets {local path:
    the scene's path} of its files."""
    from ..device import get_device
    from ..scene import scene_from_dict

    scene_data, local, digests = _with_local_files(task["scene"], task.get("files") or {})
    renamed.update(local)
    if digests:
        record["files_sha256"] = digests
    scene = scene_from_dict(scene_data)
    # an explicit device for the sweep, then the scene's own, then this worker's pin
    selection = task.get("device") or scene.device or _PINNED or None
    dev = get_device(selection)
    record["device"] = dev.info.describe()
    record["pinned"] = _PINNED
    record["reuse_before"] = device_state(dev)
    return scene, dev


def _finish(task: dict, record: dict, result, dev) -> dict:
    """The record's results from the case's RunResult; its arrays."""
    record["metrics"] = {name: _plain(m.metrics) for name, m in result.methods.items()}
    sim = result.simulation
    record["timings_s"] = _plain({**sim.timings_s, **result.timings_s})
    record["warnings"] = list(sim.warnings)
    record["reuse_after"] = device_state(dev)
    arrays = _arrays(result, task.get("save", ()))
    record["status"] = "ok"
    return arrays


def run_case(task: dict) -> tuple[dict, dict]:
    """Run one case: (record, arrays). ``arrays`` holds what ``task["save"]`` asks for."""
    from ..pipeline import run

    with _CASE_LOCK:
        t0 = time.perf_counter()
        record = _new_record(task)
        arrays, renamed = {}, {}
        try:
            scene, dev = _start(task, record, renamed)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # recorded by the pipeline into the record
                result = run(scene, device=dev)
            arrays = _finish(task, record, result, dev)
        except Exception as exc:  # any failure of the case itself is data, not a crash of the sweep
            _failed(record, exc, renamed)
        record["case_s"] = time.perf_counter() - t0
        record["group"], record["group_cases"] = task["case_id"], 1
        record["finished_utc"] = _now()
        return record, arrays


class _Member:
    """A case of a group on its way: its task, record, arrays, simulation and own seconds."""

    def __init__(self, task):
        self.task, self.record, self.arrays, self.renamed = task, _new_record(task), {}, {}
        self.dev = self.sim = None
        self.t_sim = 0.0  # plan and simulation
        self.case_s = 0.0  # its simulation, its share of the group's imaging, its own scoring


def run_group(tasks: list) -> list:
    """Run a group of cases: one (record, arrays) per task, in order, each what :func:`run_case`
    gives that task (the same metrics; its times hold its share of the group's batched solves;
    ``group`` is the id of the group's first case and ``group_cases`` the group's size). The
    device counters ``reuse_before`` are read before each case's simulation, ``reuse_after``
    after the group's imaging.

    Every case is simulated alone; the cases simulated are imaged together by
    :func:`clisar.pipeline.image_many` (one call per device). A case whose simulation fails
    fails alone; where the batched imaging raises, each case is imaged alone, so the case at
    fault fails with its own error and the others run."""
    from ..pipeline import RunResult, image, image_many, plan, simulate

    if len(tasks) == 1:
        return [run_case(tasks[0])]
    with _CASE_LOCK:
        members = [_Member(t) for t in tasks]
        for m in members:
            t0 = time.perf_counter()
            try:
                scene, m.dev = _start(m.task, m.record, m.renamed)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # recorded by the pipeline into the record
                    m.sim = simulate(scene, device=m.dev, prepared=plan(scene, device=m.dev))
            except Exception as exc:  # this case's failure, in its own record
                _failed(m.record, exc, m.renamed)
                m.sim = None
            m.t_sim = m.case_s = time.perf_counter() - t0
        by_device: dict = {}
        for m in members:
            if m.sim is not None:
                by_device.setdefault(id(m.dev), []).append(m)
        for group in by_device.values():
            dev = group[0].dev
            t1 = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    many = image_many([m.sim for m in group], device=dev)
            except Exception:  # imaged one by one below: the case at fault fails alone
                many = None
            share = (time.perf_counter() - t1) / len(group)
            for i, m in enumerate(group):
                t2 = time.perf_counter()
                try:
                    if many is None:
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            methods = image(m.sim, device=dev)
                        t_image = time.perf_counter() - t2
                    else:
                        methods, t_image = many[i], share
                    sim = m.sim
                    setup = sim.timings_s.get("setup", 0.0) + sum(r.metrics["setup_s"] for r in methods.values())
                    reference = sum(r.reference.runtime_s for r in methods.values())  # within "image"
                    result = RunResult(simulation=sim, methods=methods, timings_s={
                        "simulate": m.t_sim, "image": t_image, "reference": reference, "total": m.t_sim + t_image,
                        "setup": setup})
                    m.arrays = _finish(m.task, m.record, result, dev)
                except Exception as exc:  # any failure of the case itself is data, not a crash of the sweep
                    _failed(m.record, exc, m.renamed)
                m.case_s += time.perf_counter() - t2 + (share if many is not None else 0.0)
        out = []
        for m in members:
            m.record["case_s"] = m.case_s
            m.record["group"], m.record["group_cases"] = tasks[0]["case_id"], len(members)
            m.record["finished_utc"] = _now()
            out.append((m.record, m.arrays))
        return out


def _with_local_files(scene: dict, files: dict) -> tuple[dict, dict, dict]:
    """(the scene with its mesh / TLE files replaced by local copies of the bytes the client sent,
    {local path: the scene's path}, {scene key: SHA-256}). Copies live in a per-machine cache by
    content hash, so workers need no shared filesystem."""
    if not files:
        return scene, {}, {}
    target = dict(scene.get("target", {}))
    renamed, digests = {}, {}
    for key, info in files.items():
        digest = digests[key] = hashlib.sha256(info["data"]).hexdigest()
        local = Path(tempfile.gettempdir()) / "clisar-sweep-files" / digest[:32] / info["name"]
        if not local.is_file():
            local.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(local, info["data"])
        field = key.split(".", 1)[1]
        renamed[str(local)] = str(target.get(field, info["name"]))
        target[field] = str(local)
    return {**scene, "target": target}, renamed, digests


def _plain(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        else:
            out[k] = float(v)
    return out


def _arrays(result, save) -> dict:
    """The arrays a training pipeline reads, by the ``save`` options (see SAVE_OPTIONS)."""
    sim = result.simulation
    out = {}
    if "images" in save:
        out["truth"] = sim.truth.astype(np.float32)
        out["range_axis_m"] = np.asarray(sim.range_axis_m, np.float64)
        out["cross_range_axis_m"] = np.asarray(sim.cross_range_axis_m, np.float64)
        for name, m in result.methods.items():
            out[f"image_{name}"] = np.asarray(m.result.image, np.complex64)
            out[f"reference_{name}"] = np.asarray(m.reference.image, np.complex64)
    if "echo" in save:
        out["freqs_hz"] = np.asarray(sim.freqs_hz, np.float64)
        out["echo_clean"] = np.asarray(sim.clean, np.complex64)
        out["echo_noisy"] = np.asarray(sim.noisy, np.complex64)
        out["mask"] = np.asarray(sim.mask, bool)
    if "history" in save:
        for name, m in result.methods.items():
            h = m.result.history
            for field in ("objective", "primal_residual", "dual_residual", "penalty", "wall_s", "nmse"):
                out[f"history_{name}_{field}"] = np.asarray(getattr(h, field), np.float64)
    return out


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # pragma: no cover - distributed is a dependency; keep the module importable
    _WorkerPlugin = object


class WorkerSetup(_WorkerPlugin):
    """Dask worker plugin for sweep workers: optional device pinning, and Ctrl-C left to the client.

    ``selections``: pin worker ``i`` to ``selections[i % len(selections)]``, where ``i`` is the
    worker's name when it is an integer (as in a ``LocalCluster``; start external workers with
    ``dask worker --name 0 ...``), else a stable hash of its name; None: no pinning. A pinned
    worker resolves its device at once, so its context is built once. ``ignore_interrupt``: for
    the workers of a LocalCluster, which share the terminal's process group and would get Ctrl-C
    too, printing tracebacks while the client is still saving: they ignore SIGINT and stop when
    the client closes the cluster."""

    name = "clisar-sweep-worker"

    def __init__(self, selections=None, *, ignore_interrupt: bool = False):
        self.selections = None if selections is None else [str(s) for s in selections]
        if self.selections is not None and not self.selections:
            raise ValueError("WorkerSetup: selections: expected at least one device selection or None, got []")
        self.ignore_interrupt = ignore_interrupt

    def setup(self, worker):
        global _PINNED
        if self.ignore_interrupt and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        if self.selections is None:
            _PINNED = None
            return
        try:
            i = int(worker.name)
        except (TypeError, ValueError):
            i = zlib.crc32(str(worker.name).encode())  # stable across processes, unlike hash()
        _PINNED = self.selections[i % len(self.selections)]
        os.environ["CLISAR_DEVICE"] = _PINNED
        from ..device import get_device

        get_device(_PINNED)
