"""Whole files written atomically (temporary file, fsync, rename), and appends fsynced, by a
thread of their own.

The clustering state (:mod:`.state`) hands its IDs and engine snapshots over after a run, and the
fsync of the situations it logged, so that the disk never holds up a situation.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

log = logging.getLogger("groundling.clustering.state")


class FileWriter:
    """A thread that fsyncs appended files and writes whole files atomically (temporary file,
    fsync, rename).

    Files are handed over by name; a file handed over again before the thread got to it is
    written once, in its newest version (the IDs after every run coalesce while a write is slow).
    Appends are handed over by file descriptor (:meth:`sync`): each pass of the thread fsyncs
    them *before* it writes the files taken with them, so a file handed over after an append
    never reaches the disk ahead of it.
    """

    def __init__(self, directory: Path):
        self.dir = directory
        self._pending: dict[str, object] = {}  # name -> bytes, or a callable that makes them
        self._syncs: set[int] = set()  # file descriptors written to since their last fsync
        self._busy = False
        self._cond = threading.Condition()
        self._thread: threading.Thread | None = None

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="clustering-state-writer", daemon=True)
            self._thread.start()

    def put(self, name: str, data) -> None:
        with self._cond:
            self._start()
            self._pending.pop(name, None)  # re-inserted last: written after what was handed over before
            self._pending[name] = data
            self._cond.notify_all()

    def sync(self, fd: int) -> None:
        """fsync ``fd`` (a file appended to) in the thread, before any file handed over after this
        call. The caller keeps ``fd`` open until :meth:`flush` returned."""
        with self._cond:
            self._start()
            self._syncs.add(fd)
            self._cond.notify_all()

    def flush(self) -> None:
        """Return once every file handed over so far, and every append, is on disk."""
        with self._cond:
            self._cond.wait_for(lambda: not self._pending and not self._syncs and not self._busy)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._pending or self._syncs)
                syncs, files = self._syncs, self._pending
                self._syncs, self._pending, self._busy = set(), {}, True
            try:
                for fd in syncs:
                    os.fsync(fd)
                for name, data in files.items():
                    write_atomically(self.dir / name, data() if callable(data) else data)
            except OSError as exc:  # a full disk: the log still holds everything, the next write retries
                log.error("could not write the clustering state in %s: %s", self.dir, exc)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


def write_atomically(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole: a temporary file beside it, fsynced, renamed over it."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
