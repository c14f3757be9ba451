"""A run's output folder as a transaction: checked before any work, locked while written, filled
in a temporary sibling and renamed into place, so a reader sees the previous outputs or the new
ones — never a mix, never a subset.

    folder = OutputFolder("out/run1", force=False).check(expected_bytes=...)   # before computing
    ...                                                                          # simulate, image
    folder.write({"report.json": b"...", ...})   # into a hidden sibling, fsynced, manifest last
    folder.commit()                              # rename into place; the lock is released

* :meth:`OutputFolder.check` refuses, with an :class:`OutputError` naming the folder, a path that
  is a file or lies under one, a folder whose parent this process cannot write (read-only, no
  permission, a pseudo file system: the lock, the temporary sibling and the renames live
  there), a mount point (which cannot be renamed), a non-empty folder without ``force``, a
  folder holding files clisar did not write (``force`` replaces clisar's outputs, never the
  user's files), not enough free disk
  for ``expected_bytes``, and a folder another process is writing (naming that process). It
  finishes the commit of a run that crashed between its two renames and clears what an
  interrupted run left.
* :meth:`OutputFolder.write` writes every file into ``.<name>.clisar-tmp-<id>`` beside the
  folder, each file fsynced, then ``clisar-outputs.json`` (names, sizes, SHA-256 of every file)
  last; a full disk or Ctrl-C removes the temporary folder and leaves the previous state.
* :meth:`OutputFolder.commit` moves an existing folder aside, renames the new one into place and
  removes the old one, with Ctrl-C deferred for those two renames.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import hashlib
import json
import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path

from ._lock import FileLock, LockHeld
from ._version import __version__
from .errors import ClisarValueError

__all__ = ["OutputFolder", "OutputError", "MANIFEST", "OUTPUT_PATTERNS"]

#: written last into every output folder: what is in it, so a later --force knows what it may replace
MANIFEST = "clisar-outputs.json"
#: names of the files a run writes (for folders written before the manifest existed)
OUTPUT_PATTERNS = ("report.json", "report.md", "scene.toml", "data.npz", "data.mat", "data.nc", "data.cphd",
                   "image_*.sicd", "*.png", MANIFEST)


class OutputError(ClisarValueError):
    """An output folder cannot be written (the message names it and says why)."""


def _mib(n: float) -> str:
    return f"{n / 2**20:.1f} MiB"


class OutputFolder:
    """One output folder, written as a transaction (see the module docstring)."""

    def __init__(self, path, *, force: bool = False):
        self.path = Path(path).expanduser().absolute()
        self.force = bool(force)
        self._lock: FileLock | None = None
        self._tmp: Path | None = None
        self._made: list[Path] = []  # parent folders this check created (removed again on abort)

    # -- names ------------------------------------------------------------------------------
    @property
    def _prefix(self) -> str:
        return f".{self.path.name}.clisar-"

    def _siblings(self, kind: str) -> list[Path]:
        parent = self.path.parent
        return sorted(parent.glob(f"{self._prefix}{kind}-*")) if parent.is_dir() else []

    # -- before any work --------------------------------------------------------------------
    def check(self, expected_bytes: int = 0) -> "OutputFolder":
        """Validate the folder and take its lock; raises :class:`OutputError`."""
        out = self.path
        shown = repr(str(out))
        if out.exists() and not out.is_dir():
            raise OutputError(f"out: {shown} exists and is not a folder; choose a folder name")
        ancestor = out
        while not ancestor.exists():
            if ancestor.parent == ancestor:
                break
            ancestor = ancestor.parent
        if ancestor != out and not ancestor.is_dir():
            raise OutputError(f"out: {shown} lies under {str(ancestor)!r}, which is a file, not a folder")
        if out.is_dir() and os.path.ismount(out):
            raise OutputError(f"out: {shown} is a mount point, which cannot be renamed; the outputs replace the "
                              "folder as a whole (written beside it, then renamed into place): expected a folder "
                              "inside it or elsewhere")
        # the lock, the temporary folder and the renames all happen in the parent folder, which
        # may be read-only where the folder itself is not (a writable mount on a read-only tree)
        self._probe(out.parent if out.exists() else ancestor, shown)
        if out.is_dir():  # and the folder itself, whose previous outputs a --force run removes
            self._probe(out, shown)
        try:
            self._make_parents()
            self._take_lock(shown)
            self._recover()
            self._check_contents(shown)
            self._check_space(expected_bytes, shown)
        except BaseException:
            self.abort()
            raise
        return self

    def _probe(self, folder: Path, shown: str) -> None:
        """Create and remove a folder in ``folder``: access(2) says yes to root on read-only
        trees and cannot tell a pseudo file system (/proc, /sys) from a real one."""
        try:
            probe = tempfile.mkdtemp(prefix=".clisar-probe-", dir=folder)
            os.rmdir(probe)
        except OSError as exc:
            raise _unwritable(shown, folder, exc) from None

    def _make_parents(self) -> None:
        missing = []
        p = self.path.parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        for p in reversed(missing):
            try:
                p.mkdir()
            except OSError as exc:  # the probe passed, but a parent's own file system may differ
                raise _unwritable(repr(str(self.path)), p.parent, exc) from None
            self._made.append(p)

    def _take_lock(self, shown: str) -> None:
        lock = FileLock(self.path.parent / f"{self._prefix}lock")
        try:
            lock.acquire()
        except OSError as exc:
            raise _unwritable(shown, self.path.parent, exc) from None
        except LockHeld as held:
            who = f" by {held.holder}" if held.holder else ""
            raise OutputError(f"out: {shown} is being written{who}; wait for that run or choose another folder") from None
        self._lock = lock

    def _recover(self) -> None:
        """With the lock held nobody else is writing: finish or undo what a crashed run left."""
        out = self.path
        for tmp in self._siblings("tmp"):
            if not out.exists() and (tmp / MANIFEST).is_file():
                # crashed between moving the old folder aside and renaming the new one into place
                os.replace(tmp, out)
            else:
                shutil.rmtree(tmp, ignore_errors=True)
        for old in self._siblings("old"):
            if out.exists():
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(old, out)

    def _check_contents(self, shown: str) -> None:
        out = self.path
        if not out.is_dir():
            return
        names = sorted(p.name for p in out.iterdir())
        if not names:
            return
        if not self.force:
            raise OutputError(f"out: folder {shown} is not empty; choose another or pass --force (force=True) to "
                              "replace the clisar outputs in it")
        known = set()
        try:
            known = {f["name"] for f in json.loads((out / MANIFEST).read_text())["files"]} | {MANIFEST}
        except (OSError, ValueError, KeyError, TypeError):
            pass
        foreign = [n for n in names if n not in known and not any(Path(n).match(p) for p in OUTPUT_PATTERNS)]
        if foreign:
            listed = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
            raise OutputError(f"out: folder {shown} holds files clisar did not write ({listed}); --force replaces a "
                              "previous run's outputs only: move those files or choose another folder")

    def _check_space(self, expected_bytes: int, shown: str) -> None:
        if expected_bytes <= 0:
            return
        free = shutil.disk_usage(self.path.parent).free
        if free < expected_bytes:
            raise OutputError(f"out: {shown} needs about {_mib(expected_bytes)} for its files, but only {_mib(free)} "
                              f"is free on its device; free some space or choose another folder")

    # -- writing ------------------------------------------------------------------------------
    def write(self, files: dict) -> dict:
        """Write ``{name: bytes}`` into the temporary sibling (manifest last); returns
        {name: final path}. A failure removes what was written and raises (a full disk as an
        :class:`OutputError` with the sizes)."""
        if self._lock is None:
            self.check()
        self._tmp = Path(tempfile.mkdtemp(prefix=f"{self._prefix}tmp-", dir=self.path.parent))
        entries = []
        name = ""
        try:
            for name, data in files.items():
                _write_synced(self._tmp / name, data)
                entries.append({"name": name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()})
            manifest = {"clisar_version": __version__, "written_utc": _now(), "files": entries}
            name = MANIFEST
            _write_synced(self._tmp / MANIFEST, (json.dumps(manifest, indent=2) + "\n").encode())
            _fsync_dir(self._tmp)
        except OSError as exc:
            self._discard_tmp()
            if exc.errno in (errno.ENOSPC, errno.EDQUOT):
                need = sum(len(d) for d in files.values())
                free = shutil.disk_usage(self.path.parent).free
                raise OutputError(f"out: no space left on the device while writing {name!r} into {str(self.path)!r}: "
                                  f"the outputs need {_mib(need)}, {_mib(free)} is free; nothing was changed") from None
            raise
        except BaseException:
            self._discard_tmp()
            raise
        return {n: str(self.path / n) for n in list(files) + [MANIFEST]}

    def commit(self) -> None:
        """Rename the written folder into place (the previous one, if any, is removed)."""
        if self._tmp is None:
            raise RuntimeError("commit() before write()")
        out = self.path
        with _deferred_interrupts():
            aside = None
            if out.exists():
                aside = Path(tempfile.mkdtemp(prefix=f"{self._prefix}old-", dir=out.parent))
                os.replace(out, aside)  # replaces the empty placeholder folder
            os.replace(self._tmp, out)
            self._tmp = None
            _fsync_dir(out.parent)
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)
        self._made = []
        self.close()

    # -- giving up ------------------------------------------------------------------------------
    def _discard_tmp(self) -> None:
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def abort(self) -> None:
        """Remove everything this transaction created and release the lock."""
        self._discard_tmp()
        self.close()
        for p in reversed(self._made):
            with contextlib.suppress(OSError):
                p.rmdir()
        self._made = []

    def close(self) -> None:
        if self._lock is not None:
            lock_path = Path(self._lock.path)
            self._lock.release()
            self._lock = None
            # the lock file goes too: the next writer creates a fresh one
            with contextlib.suppress(OSError):
                lock_path.unlink()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is not None:
            self.abort()
        else:
            self.close()


def _unwritable(shown: str, folder: Path, exc: OSError) -> OutputError:
    """The refusal of an output folder whose parent ``folder`` cannot be written, saying why."""
    reason = {errno.EROFS: "is on a read-only file system", errno.EACCES: "gives no permission to write",
              errno.EPERM: "gives no permission to write", errno.ENOSPC: "has no space left on its device"}
    why = reason.get(exc.errno, f"cannot be written ({exc.strerror or exc})")
    return OutputError(f"out: cannot write {shown}: {str(folder)!r} {why}; expected a folder where clisar can "
                       "create files (the outputs are written beside the folder, in a hidden sibling, then renamed "
                       "into place)")


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _write_synced(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    if os.name == "nt":  # pragma: no cover - directories cannot be opened there
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def _deferred_interrupts():
    """Hold SIGINT (Ctrl-C) for the two renames of a commit; delivered right after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    previous = signal.signal(signal.SIGINT, lambda *a: got.append(a))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if got and callable(previous):
            previous(*got[0])
