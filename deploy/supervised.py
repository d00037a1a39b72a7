"""One supervised child process of the launcher (:mod:`deploy.launcher`) and its restarts.

Started with ``subprocess`` (fork + exec: a fresh interpreter) in a session of its own, its output
appended to its log; on Linux it gets SIGTERM when the launcher dies. When it exits it is started
again after a backoff: 0.5 s, doubling up to 30 s, back to 0.5 s once it has stayed up a minute.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("groundling.launcher")

BACKOFF_START, BACKOFF_MAX, STABLE_AFTER = 0.5, 30.0, 60.0


def _load_libc():
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return None


# Loaded here, not in the child: between fork and exec only already-loaded code may run safely.
_LIBC = _load_libc() if sys.platform.startswith("linux") else None
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    # Children of a launcher that is killed outright must not outlive it. (The signal comes when
    # the thread that spawned the child ends; the launcher's spawning threads live as long as it.)
    _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Supervised:
    """One child process and its restart bookkeeping."""

    name: str
    argv: list[str]
    ready_key: str
    log_path: Path
    proc: subprocess.Popen | None = None
    restarts: int = 0
    started_at: float = 0.0
    backoff: float = BACKOFF_START
    restart_at: float | None = None
    exit_codes: list[int] = field(default_factory=list)

    def spawn(self) -> None:
        f = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(self.argv, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         env=dict(os.environ, PYTHONUNBUFFERED="1"), start_new_session=True,
                                         preexec_fn=_die_with_parent if _LIBC is not None else None)
        finally:
            f.close()
        self.started_at = time.monotonic()

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def terminate(self) -> None:
        if self.running():
            self.proc.send_signal(signal.SIGTERM)

    def tend(self, now: float) -> None:
        """One look of the supervisor (``now``: ``time.monotonic()``): start the process again
        when its restart is due; when it has exited, note its code and schedule the restart after
        the backoff (back to the first when it had stayed up ``STABLE_AFTER`` seconds)."""
        if self.restart_at is not None:
            if now >= self.restart_at:
                self.restart_at = None
                self.restarts += 1
                self.spawn()
                log.warning("restarted %s (pid %d, restart %d)", self.name, self.pid, self.restarts)
            return
        if self.proc is not None and self.proc.poll() is not None:
            code = self.proc.returncode
            self.exit_codes.append(code)
            if now - self.started_at > STABLE_AFTER:
                self.backoff = BACKOFF_START
            log.warning("%s (pid %d) exited with code %s; restarting in %.1f s", self.name, self.pid, code,
                        self.backoff)
            self.restart_at = now + self.backoff
            self.backoff = min(BACKOFF_MAX, self.backoff * 2)

    def wait(self, timeout: float) -> None:
        if self.proc is None:
            return
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.0f s; killing it", self.name, timeout)
            self.proc.kill()
            self.proc.wait(10)
