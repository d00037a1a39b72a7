"""The CPU time a service process spends, read from /proc while a benchmark drives it: the whole
process, its threads by name, and the clustering service's per answered situation.

Linux only (``/proc/<pid>/stat``, ``/proc/<pid>/task``); times have the kernel's clock tick
(``SC_CLK_TCK``, 10 ms here) as resolution.
"""

from __future__ import annotations

import contextlib
import os
import re
import threading
from pathlib import Path

import msgpack
import numpy as np
import zenoh

import perception_service_timing
from common.keys import Keys
from common.messages import PerceptClusters, decode
from common.zenoh_config import build_config

def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of process ``pid`` (every thread) in s; None once it is gone."""
    return perception_service_timing._cpu_seconds(pid)


def thread_cpu(pid: int) -> dict[str, float]:
    """CPU time (s) of process ``pid``'s threads, summed by thread name (``comm``: Zenoh's runtime
    threads are named, e.g. ``rx-0``, ``app-0``; CPython's all carry the program's name)."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    for task in perception_service_timing.process_tasks(pid):
        try:
            head, tail = (task / "stat").read_text().rsplit(")", 1)
        except OSError:
            continue  # a thread that ended meanwhile
        name = head.split("(", 1)[1]
        fields = tail.split()
        name = re.sub(r"-?\d+$", "", name) or name  # rx-0, rx-1 ... as one group
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


def child_pid(module: str) -> int | None:
    """The pid of this process's child running ``python -m module``, or None."""
    me = str(os.getpid())
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = (entry / "stat").read_text().rsplit(")", 1)[1].split()[1]
            if ppid == me and module.encode() in (entry / "cmdline").read_bytes().split(b"\0"):
                return int(entry.name)
        except OSError:
            continue
    return None


class ClusteringCpu:
    """The clustering service's CPU time as situations go through it, read from /proc at the
    first ``features/object`` it is sent and at each ``percepts/clusters`` it answers.

    ``per_situation(window)`` : array (k,), CPU s per situation over consecutive windows of
    ``window`` answered situations (the first window starts at the first ``features/object``).
    """

    def __init__(self, endpoint: str):
        self.endpoint = endpoint
        self.pid: int | None = None
        self.start: float | None = None
        self.readings: list[float] = []
        self.seen: set[str] = set()
        self.lock = threading.Lock()
        self.errors: list[str] = []
        self.threads_start: dict[str, float] = {}  # thread_cpu at the first features/object
        self.threads_end: dict[str, float] = {}  # thread_cpu at the last percepts/clusters

    def _read(self) -> float | None:
        if self.pid is None:
            self.pid = child_pid("services.clustering")
        return None if self.pid is None else cpu_seconds(self.pid)

    def on_objects(self, sample) -> None:
        try:
            with self.lock:
                if self.start is None:
                    self.start = self._read()
                    if self.pid is not None:
                        self.threads_start = thread_cpu(self.pid)
        except Exception as exc:  # a callback's exception would be lost in Zenoh's thread
            self.errors.append(repr(exc))

    def on_clusters(self, sample) -> None:
        try:
            situation = decode(PerceptClusters, sample.payload.to_bytes()).situation
            with self.lock:
                if situation in self.seen:
                    return
                self.seen.add(situation)
                cpu = self._read()
                if cpu is not None:
                    self.readings.append(cpu)
                    self.threads_end = thread_cpu(self.pid)
        except Exception as exc:
            self.errors.append(repr(exc))

    def diagnosis(self) -> str:
        return (f"pid {self.pid}, start {self.start}, {len(self.readings)} readings of {len(self.seen)} answers, "
                f"errors {self.errors[:3]}")

    @contextlib.contextmanager
    def attached(self):
        keys = Keys(None)
        with zenoh.open(build_config("client", connect=[self.endpoint])) as session:
            subs = [session.declare_subscriber(keys.object_features, self.on_objects),
                    session.declare_subscriber(keys.clusters, self.on_clusters)]
            yield self
            for s in subs:
                s.undeclare()

    def threads_per_situation(self) -> dict[str, float]:
        """CPU s per answered situation of each thread group, first features/object to last answer;
        ``(ended)`` the threads that ended meanwhile (with the 10 ms tick, can be slightly < 0)."""
        n = len(self.readings)
        if not n or not self.threads_start:
            return {}
        out = {k: (v - self.threads_start.get(k, 0.0)) / n for k, v in self.threads_end.items()}
        # a thread that ended leaves /proc/<pid>/task, its time stays in the process's (the
        # clustering service's refit process is a child: its time is in neither)
        out["(ended)"] = (self.readings[-1] - self.start) / n - sum(out.values())
        return out

    def per_situation(self, window: int) -> np.ndarray:
        if self.start is None or not self.readings:
            return np.array([])
        marks = np.array([self.start] + self.readings[window - 1::window])
        return np.diff(marks) / window


def clustering_runs(state_dir: Path) -> tuple[int, int]:
    """(situations, runs) the clustering service logged in ``state_dir``: a run reclusters once
    for the situations that queued up while the worker was busy (the first record of such a run
    carries ``batch``, :meth:`ClusteringState.append_many`)."""
    from services.clustering.state import LOG_NAME

    path = state_dir / LOG_NAME
    if not path.exists():
        return 0, 0
    situations = runs = 0
    skip = 0
    with open(path, "rb") as f:
        for rec in msgpack.Unpacker(f, raw=False):
            situations += 1
            if skip:
                skip -= 1
                continue
            runs += 1
            skip = int(rec.get("batch", 1)) - 1
    return situations, runs
