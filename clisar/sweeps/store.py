"""The results folder of a sweep: one record per case, arrays on request, one table.

Layout of ``DIR``::

    sweep.toml        the resolved sweep (axes as lists, complete base scene): reproduces it
    sweep.json        the same as JSON, with every case's id, parameters and seed
    cases/<id>.json   one record per finished case (the source of truth; written atomically)
    data/<id>.npz     the case's arrays when ``save`` asks for images, echo or history
    results.csv       one row per case of the current sweep (rebuilt from the records)
    history/          earlier specs written into this folder, time-stamped
    .lock             held while a sweep runs, so two sweeps never write here at once

A case's arrays are written before its record, both atomically, so a record on disk always
means a complete case: a crash or Ctrl-C loses at most the cases in flight, and a re-run skips
every case with a record. Cases are keyed by a hash of their resolved scene, so records of
other sweeps sharing the folder are never mistaken for this one's.
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import io
import json
import math
import zipfile
from pathlib import Path

import numpy as np

from .._io import write_atomic
from .._lock import FileLock, LockHeld
from .._io import json_number
from ..scene import SceneError
from .spec import SAVE_OPTIONS, Case, SweepSpec, scene_value, sweep_to_toml

__all__ = ["SweepStore", "table_rows", "METRIC_COLUMNS", "TIMING_COLUMNS"]

#: per-method metrics in the table, as ``<method>.<metric>`` columns
METRIC_COLUMNS = ("entropy", "contrast", "nmse_db", "nmse_truth_db", "tbr_db", "runtime_s", "setup_s", "iterations", "converged",
                  "lam", "lam_rel", "pd", "false_alarms", "irw_range_m", "irw_cross_range_m", "pslr_db", "islr_db")
#: timings in the table (seconds): the pipeline's stages and the whole case on its worker
TIMING_COLUMNS = ("target", "geometry", "visibility", "echo", "noise", "simulate", "image", "total")


class SweepStore:
    """A sweep's results folder (see the module docstring)."""

    def __init__(self, out):
        self.root = Path(out)

    # -- set-up ---------------------------------------------------------------------------
    def check(self, spec: SweepSpec, *, force: bool = False) -> None:
        """Refuse a folder that is not a sweep's, or holds another sweep (other name or base
        scene) unless ``force``. Writes nothing."""
        root = self.root
        if root.exists() and not root.is_dir():
            raise SceneError(f"out: {str(root)!r} exists and is not a folder")
        if not root.is_dir() or not any(root.iterdir()):
            return
        try:
            old = json.loads((root / "sweep.json").read_text())
        except FileNotFoundError:
            raise SceneError(f"out: folder {str(root)!r} is not empty and holds no sweep results "
                             "(no sweep.json); choose a new or empty folder") from None
        except (OSError, ValueError) as exc:
            raise SceneError(f"out: {str(root / 'sweep.json')!r} cannot be read ({exc})") from None
        new = json.loads(_dumps(spec.resolved()))
        if not force and (old.get("name"), old.get("base")) != (new["name"], new["base"]):
            what = (f"named {old.get('name')!r}, not {new['name']!r}" if old.get("name") != new["name"] else
                    f"{old.get('name')!r} with another base scene")
            raise SceneError(f"out: folder {str(root)!r} holds the sweep {what}; choose another folder, or pass "
                             "--force (force=True) to add this sweep's cases to it (the old spec is kept under "
                             "history/)")

    def open(self, spec: SweepSpec, cases: list) -> None:
        """Create the folder or reopen one of an earlier run: lock it, clear temporary files a
        crash left, keep an earlier different spec under history/, write the resolved spec."""
        root = self.root
        (root / "cases").mkdir(parents=True, exist_ok=True)
        try:
            self._lock = FileLock(root / ".lock").acquire()
        except LockHeld as held:
            who = f" ({held.holder})" if held.holder else ""
            raise SceneError(f"out: folder {str(root)!r} is in use by another running sweep{who}; wait for it or "
                             "choose another folder") from None
        try:
            self._prepare(spec, cases)
        except BaseException:
            self.close()
            raise

    def _prepare(self, spec: SweepSpec, cases: list) -> None:
        root = self.root
        for tmp in [*root.glob(".clisar-*.tmp"), *root.glob("*/.clisar-*.tmp")]:
            tmp.unlink(missing_ok=True)
        if any(s != "metrics" for s in spec.save):
            (root / "data").mkdir(exist_ok=True)
        resolved = spec.resolved() | {"case_list": [
            {"index": c.index, "case_id": c.case_id, "params": c.params, "seed": c.seed} for c in cases]}
        text = _dumps(resolved)
        previous = root / "sweep.json"
        if previous.is_file() and previous.read_bytes() != text:
            # copies first: a crash before the new spec is written leaves the old one in place
            stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
            (root / "history").mkdir(exist_ok=True)
            for name in ("sweep.json", "sweep.toml"):
                if (root / name).is_file():
                    write_atomic(root / "history" / f"{stamp}-{name}", (root / name).read_bytes())
        write_atomic(previous, text)
        write_atomic(root / "sweep.toml", sweep_to_toml(spec).encode())

    def close(self) -> None:
        """Release the folder's lock."""
        lock = getattr(self, "_lock", None)
        if lock is not None:
            lock.release()
            self._lock = None

    # -- records --------------------------------------------------------------------------
    def record_path(self, cid: str) -> Path:
        return self.root / "cases" / f"{cid}.json"

    def data_path(self, cid: str) -> Path:
        return self.root / "data" / f"{cid}.npz"

    def load(self, cid: str) -> dict | None:
        """The record of case ``cid``, or None (missing or unreadable: the case re-runs)."""
        try:
            rec = json.loads(self.record_path(cid).read_text())
        except (OSError, ValueError):
            return None
        for key in ("metrics", "timings_s"):  # back to floats: "nan" / "inf" strings are only for the file
            if isinstance(rec.get(key), dict):
                rec[key] = _numbers(rec[key])
        return rec

    def resume(self, case: Case, save, retry_failed: bool = True) -> tuple[dict | None, list]:
        """(the stored record to reuse, or None; what a run of the case must keep), from one read.

        A record is reused when the case needs no re-run (see :meth:`finished`), or, without
        ``retry_failed``, when it failed. A re-run keeps ``save`` and whatever the case's ok
        record holds, so asking for other arrays never drops the ones already saved."""
        rec = self.load(case.case_id)
        if self._complete(case, rec, save) or (not retry_failed and rec is not None and rec.get("status") == "error"):
            return rec, list(save)
        had = rec.get("saved", []) if rec is not None and rec.get("status") == "ok" else []
        return None, [s for s in SAVE_OPTIONS if s in set(save) | set(had)]

    def finished(self, case: Case, save) -> dict | None:
        """The record of a case that needs no re-run: status ok, with every array ``save`` asks for."""
        rec = self.load(case.case_id)
        return rec if self._complete(case, rec, save) else None

    def _complete(self, case: Case, rec: dict | None, save) -> bool:
        return (rec is not None and rec.get("status") == "ok" and set(save) <= set(rec.get("saved", ["metrics"]))
                and (not set(save) - {"metrics"} or self._data_intact(case.case_id, rec)))

    def _data_intact(self, cid: str, rec: dict) -> bool:
        """The case's arrays are there and whole: the size and SHA-256 its record stored (or, for
        records without them, every array of the .npz readable, which checks the zip CRCs)."""
        path = self.data_path(cid)
        try:
            if "data_sha256" in rec:
                return (path.stat().st_size == rec.get("data_bytes")
                        and hashlib.sha256(path.read_bytes()).hexdigest() == rec["data_sha256"])
            with np.load(path, allow_pickle=False) as f:
                for name in f.files:
                    f[name]
            return True
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            return False

    def write(self, case: Case, record: dict, arrays: dict, save) -> dict:
        """Store one case: the arrays (if any, and only for a successful case), then the record.

        A failed re-run of a case that has an ok record keeps that record (with the new error as
        ``rerun_error``), so a transient failure never turns finished results into an error."""
        record = dict(record, params=case.params, seed=case.seed, saved=list(save) if record.get("status") == "ok"
                      else ["metrics"])
        if record["status"] != "ok":
            old = self.load(case.case_id)
            if old is not None and old.get("status") == "ok":
                record = dict(old, rerun_error=record.get("error"))
                write_atomic(self.record_path(case.case_id), _dumps(record))
                return record
        if arrays and record["status"] == "ok":
            buf = io.BytesIO()
            meta = _dumps({"case_id": case.case_id, "params": case.params, "seed": case.seed}).decode()
            np.savez_compressed(buf, case_json=np.array(meta), **arrays)
            data = buf.getvalue()
            write_atomic(self.data_path(case.case_id), data)
            record["data_file"] = str(Path("data") / f"{case.case_id}.npz")
            record["data_bytes"] = len(data)
            record["data_sha256"] = hashlib.sha256(data).hexdigest()
        write_atomic(self.record_path(case.case_id), _dumps(record))
        return record

    # -- table ----------------------------------------------------------------------------
    def write_table(self, cases: list, records: dict, varied_keys: list, methods: list) -> Path:
        """results.csv: one row per case in sweep order (status "pending" for cases not run)."""
        rows = table_rows(cases, records, varied_keys, methods)
        columns = list(rows[0]) if rows else ["case_id"]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
        w.writeheader()
        for row in rows:
            w.writerow({k: _csv(v) for k, v in row.items()})
        path = self.root / "results.csv"
        write_atomic(path, buf.getvalue().encode())
        return path


def table_rows(cases: list, records: dict, varied_keys: list, methods: list) -> list:
    """One flat dict per case: id, status, seed, varied keys, ``<method>.<metric>``,
    ``time.<stage>_s``, case_s, device, worker, error, data_file."""
    rows = []
    for case in cases:
        rec = records.get(case.case_id) or {"status": "pending"}
        row = {"index": case.index, "case_id": case.case_id, "status": rec.get("status", "pending"), "seed": case.seed}
        for k in varied_keys:
            row[k] = case.params.get(k, scene_value(case.scene, k))
        metrics = rec.get("metrics", {})
        for m in methods:
            for col in METRIC_COLUMNS:
                row[f"{m}.{col}"] = metrics.get(m, {}).get(col, math.nan)
        timings = rec.get("timings_s", {})
        for col in TIMING_COLUMNS:
            row[f"time.{col}_s"] = timings.get(col, math.nan)
        row["case_s"] = rec.get("case_s", math.nan)
        row["device"] = rec.get("device", "")
        row["worker"] = rec.get("worker", "")
        err = rec.get("error")
        row["error"] = f"{err['type']}: {err['message']}" if err else ""
        row["data_file"] = rec.get("data_file", "")
        rows.append(row)
    return rows


def _csv(v):
    if isinstance(v, list):
        return "+".join(str(x) for x in v)
    if isinstance(v, float) and not math.isfinite(v):
        return "" if math.isnan(v) else str(v)
    return v


def _dumps(obj) -> bytes:
    """Strict JSON (non-finite numbers as the strings "inf", "-inf", "nan", as in report.json)."""
    return json.dumps(_plain(obj), indent=1, allow_nan=False).encode()


def _plain(obj):
    """Nested dicts / lists of JSON types: NumPy values plain, numbers through ``json_number``."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (bool, int, float, np.bool_, np.number)):
        return json_number(obj)
    return obj if obj is None or isinstance(obj, str) else str(obj)


def _numbers(obj):
    if isinstance(obj, dict):
        return {k: _numbers(v) for k, v in obj.items()}
    if obj in ("nan", "inf", "-inf"):
        return float(obj)
    return obj
