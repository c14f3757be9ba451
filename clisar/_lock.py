"""An exclusive, non-blocking lock on a file, held by this process until released: what keeps two
runs or two sweeps from writing one output folder at once.

POSIX uses ``fcntl.flock`` (the lock goes with the process: a crash or a kill releases it), other
systems ``msvcrt.locking``; both are imported only when a lock is taken. The lock file holds who
holds it (process id, host, start time) so the refusal can name the holder.
"""

from __future__ import annotations

import datetime
import json
import os
import socket

__all__ = ["FileLock", "LockHeld"]


class LockHeld(Exception):
    """The lock is held by another process; ``holder`` describes it (may be empty)."""

    def __init__(self, path: str, holder: str):
        super().__init__(path)
        self.path, self.holder = path, holder


class FileLock:
    """``FileLock(path).acquire()`` takes the lock or raises :class:`LockHeld`; ``release()``
    gives it back (also when the process ends). The holder may remove the file after releasing
    it: a process that opened the old file locks the new one instead (checked by inode)."""

    def __init__(self, path):
        self.path = os.fspath(path)
        self._fh = None

    def acquire(self) -> "FileLock":
        for _ in range(10):
            fh = open(self.path, "a+")
            try:
                _lock(fh)
            except OSError:
                fh.seek(0)
                holder = fh.read().strip()
                fh.close()
                raise LockHeld(self.path, _describe(holder)) from None
            if _same_file(fh, self.path):
                break
            # the holder removed the file between our open and our lock: lock the new one
            _unlock(fh)
            fh.close()
        else:  # pragma: no cover - ten removals in a row
            raise LockHeld(self.path, "")
        fh.seek(0)
        fh.truncate()
        fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                             "since_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}))
        fh.flush()
        self._fh = fh
        return self

    def release(self) -> None:
        fh, self._fh = self._fh, None
        if fh is None:
            return
        try:
            fh.seek(0)
            fh.truncate()
            _unlock(fh)
        finally:
            fh.close()

    @property
    def held(self) -> bool:
        return self._fh is not None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def _same_file(fh, path: str) -> bool:
    try:
        return os.path.samestat(os.fstat(fh.fileno()), os.stat(path))
    except OSError:
        return False


def _describe(holder: str) -> str:
    try:
        h = json.loads(holder)
        return f"process {h['pid']} on {h['host']} since {h['since_utc']}"
    except (ValueError, KeyError, TypeError):
        return ""


def _lock(fh) -> None:
    if os.name == "nt":  # pragma: no cover - exercised on Windows only
        import msvcrt

        fh.seek(0)
        msvcrt.locking(fh.fileno(), msvcrt.LK_NBLCK, 1)
    else:
        import fcntl

        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)


def _unlock(fh) -> None:
    if os.name == "nt":  # pragma: no cover
        import msvcrt

        fh.seek(0)
        msvcrt.locking(fh.fileno(), msvcrt.LK_UNLCK, 1)
    else:
        import fcntl

        fcntl.flock(fh, fcntl.LOCK_UN)
