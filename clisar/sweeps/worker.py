"""What runs on a worker: one sweep case in, one record (and its arrays) out.

A worker process resolves its OpenCL device once (cached by :func:`clisar.get_device`) and keeps
it, with its built programs and FFT plans, for every case it runs. :class:`WorkerSetup` (a
Dask worker plugin) pins each worker of a cluster to one device. A case runs on the sweep's
``device`` if one was given, else the scene's ``device``, else the worker's pinned device,
else ``CLISAR_DEVICE``, then the first GPU, then the first CPU.

:func:`run_case` never raises for a failing case: the error (type, message, traceback) goes
into the record, so one bad case cannot stop a sweep.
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

__all__ = ["CaseTask", "run_case", "WorkerSetup", "device_state"]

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


def run_case(task: dict) -> tuple[dict, dict]:
    """Run one case: (record, arrays). ``arrays`` holds what ``task["save"]`` asks for."""
    from ..device import get_device
    from ..pipeline import run
    from ..scene import scene_from_dict

    with _CASE_LOCK:
        t0 = time.perf_counter()
        record = {"case_id": task["case_id"], "index": task["index"], "status": "error",
                  "worker": _worker_name(), "host": platform.node(), "pid": os.getpid(), "started_utc": _now(),
                  "clisar_version": __version__}
        arrays, renamed = {}, {}
        try:
            scene_data, renamed, digests = _with_local_files(task["scene"], task.get("files") or {})
            if digests:
                record["files_sha256"] = digests
            scene = scene_from_dict(scene_data)
            # an explicit device for the sweep, then the scene's own, then this worker's pin
            selection = task.get("device") or scene.device or _PINNED or None
            dev = get_device(selection)
            record["device"] = dev.info.describe()
            record["pinned"] = _PINNED
            record["reuse_before"] = device_state(dev)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # recorded by the pipeline into the record
                result = run(scene, device=dev)
            record["metrics"] = {name: _plain(m.metrics) for name, m in result.methods.items()}
            sim = result.simulation
            record["timings_s"] = _plain({**sim.timings_s, **result.timings_s})
            record["warnings"] = list(sim.warnings)
            record["reuse_after"] = device_state(dev)
            arrays = _arrays(result, task.get("save", ()))
            record["status"] = "ok"
        except Exception as exc:  # any failure of the case itself is data, not a crash of the sweep
            message, trace = str(exc), traceback.format_exc(limit=20)
            for local, original in renamed.items():  # name the user's file, not the worker's copy
                message, trace = message.replace(local, original), trace.replace(local, original)
            record["error"] = {"type": type(exc).__name__, "message": message, "traceback": trace}
        record["case_s"] = time.perf_counter() - t0
        record["finished_utc"] = _now()
        return record, arrays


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
