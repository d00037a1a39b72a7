"""Cold frames through real ``python -m services.perception`` processes behind an in-process Zenoh
router: the time from the put on ``robot/cloud`` to ``features/object`` and the service's CPU time
per frame, for this tree and a baseline revision side by side (``bench_perception.py
--service-rounds N --baseline REV``; ``bench_view_overhead.py`` with a viewer attached).
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
from pathlib import Path

from perception_frames import DATA
from revision_tree import export_tree
from common.messages import ObjectFeatures, PointCloud, decode, encode
from services.perception.pcd import read_pcd


#: The reference figures the 20 ms aim was set against: cold frames through the service, and PCL's
#: tools on the same work (measured on another machine, so printed beside, never compared).
REFERENCE_SERVICE_MS = 68.0
REFERENCE_PCL_MS = 1500.0
#: Seconds waited after a frame's features arrive before its CPU time is read: the service copies
#: the next situation's pipeline then (about a millisecond).
SPARE_COPY_WAIT = 0.01


def process_tasks(pid: int) -> list[Path]:
    """The ``/proc/<pid>/task/<tid>`` directories of process ``pid``'s threads (none once it is gone)."""
    try:
        return list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return []


def _thread_runtimes(pid: int) -> dict[int, float]:
    """CPU time (s, nanosecond resolution) of each thread of process ``pid``, by thread id, from
    ``/proc/<pid>/task/<tid>/schedstat``; empty where unreadable (no schedstats in the kernel)."""
    out = {}
    for task in process_tasks(pid):
        try:
            out[int(task.name)] = int((task / "schedstat").read_text().split()[0]) / 1e9
        except (OSError, ValueError, IndexError):
            continue  # a thread that ended meanwhile
    return out


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of process ``pid`` (every thread) from /proc; None where unreadable."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


_code_root = export_tree


def bench_service(scenes: list[int], rounds: int, roots: dict[str, Path], log_dir: Path,
                  timeout: float = 60.0, attach=None, core_beside: str | None = None) -> dict:
    """Cold frames through real perception service processes, one per code root, side by side.

    An in-process Zenoh router listens on a free loopback port; each root's ``python -m
    services.perception`` connects to it under its own namespace (its label). Every frame is a
    new situation (so the service starts it from the pipeline's initial state: a cold frame, as on
    the robot); its PointCloud is encoded beforehand, and the time from the ``put`` on
    ``robot/cloud`` to the arrival of its ``features/object`` is measured. The services take turns
    frame by frame (the order swapped each round) so that both see the same machine load; the
    first frame of each is a warm-up and not counted. ``attach(endpoint)``, when given, is a
    context manager held while the services run (another client of the router: a viewer).
    ``core_beside``, a label whose root is this process's code: right after each of that service's
    frames, the same payload is decoded, processed (a copy of a fresh pipeline, as the service
    does) and encoded in this process, so that the service's CPU per frame and the core's come
    from the same frames under the same load.

    Returns
    -------
    figures : dict
        Per label: ``latency`` (s per frame), ``cpu`` (s of the service process per frame, every
        thread, in clock ticks; empty where /proc is unreadable), ``objects`` (per frame); from the
        threads' nanosecond run times where the kernel keeps them (else empty): ``process_cpu``
        (s per frame, every thread), ``worker_cpu`` (the thread that ran longest over the run: the
        worker that decodes, runs the pipeline, encodes and publishes) and ``other_cpu`` (the
        others: Zenoh's threads, the callback that copies the payload out); with ``core_beside``,
        ``core_cpu`` (s of this process's thread per frame for the same payload).
    """
    import socket
    import threading

    import zenoh

    from common.delivery import declare_publisher
    from common.keys import Keys
    from common.zenoh_config import build_config

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    clouds = {s: read_pcd(DATA / f"learn{s}.pcd") for s in scenes}
    out = {label: {"latency": [], "cpu": [], "objects": [], "process_cpu": [], "worker_cpu": [], "other_cpu": [],
                   "core_cpu": []} for label in roots}
    threads: dict[str, list[dict[int, float]]] = {label: [] for label in roots}  # per frame, by thread id
    core = _core_frame() if core_beside else None
    procs, logs = {}, {}
    with zenoh.open(build_config("router", listen=[endpoint])), \
            zenoh.open(build_config("client", connect=[endpoint])) as session, \
            (attach(endpoint) if attach else contextlib.nullcontext()):
        arrived: dict[str, tuple[float, int]] = {}
        done = threading.Condition()

        def on_features(sample):
            t = time.perf_counter()
            msg = decode(ObjectFeatures, sample.payload.to_bytes())
            with done:
                arrived[msg.situation] = (t, len(msg.objects))
                done.notify_all()

        subscribers, publishers = [], {}
        try:
            for label, root in roots.items():
                keys = Keys(label)
                subscribers.append(session.declare_subscriber(keys.object_features, on_features))
                publishers[label] = declare_publisher(session, keys.cloud, cache=1)
                logs[label] = open(log_dir / f"perception-{label}.log", "wb")
                env = dict(os.environ, PYTHONPATH=str(root), PYTHONUNBUFFERED="1")
                procs[label] = subprocess.Popen(
                    [sys.executable, "-m", "services.perception", "--connect", endpoint, "--namespace", label],
                    cwd=root, env=env, stdout=logs[label], stderr=subprocess.STDOUT)
            for label in roots:
                token = Keys(label).service("perception")
                deadline = time.monotonic() + timeout
                while not any(True for _ in session.liveliness().get(token, timeout=1.0)):
                    if procs[label].poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"perception service {label!r} did not start; see {log_dir}")
            labels = list(roots)
            # Each service's first frame (imports and caches warming up) is not counted.
            frames = [(-1, scenes[0])] + [(r, s) for r in range(rounds) for s in scenes]
            for k, (r, s) in enumerate(frames):
                for label in (labels if k % 2 == 0 else labels[::-1]):
                    cloud = clouds[s]
                    situation = f"bench-{label}-{r}-{s}"
                    payload = encode(PointCloud(situation=situation, points=cloud.points, width=cloud.width,
                                                height=cloud.height, colors=cloud.colors, stamp=time.time(),
                                                viewpoint=[float(x) for x in cloud.origin]))
                    cpu0 = _cpu_seconds(procs[label].pid)
                    run0 = _thread_runtimes(procs[label].pid)
                    t0 = time.perf_counter()
                    publishers[label].put(payload)
                    with done:
                        if not done.wait_for(lambda: situation in arrived, timeout):
                            raise RuntimeError(f"no features/object for {situation} within {timeout} s")
                        t1, n_objects = arrived.pop(situation)
                    # The service copies the next situation's pipeline once the features are out:
                    # part of its work per frame, so waited for before the reading.
                    time.sleep(SPARE_COPY_WAIT)
                    cpu1 = _cpu_seconds(procs[label].pid)
                    run1 = _thread_runtimes(procs[label].pid)
                    if label == core_beside:
                        core_cpu = core(payload)
                    if r < 0:
                        continue
                    if run0 and run1:
                        threads[label].append({tid: t - run0.get(tid, 0.0) for tid, t in run1.items()})
                    if label == core_beside:
                        out[label]["core_cpu"].append(core_cpu)
                    out[label]["latency"].append(t1 - t0)
                    out[label]["objects"].append(n_objects)
                    if cpu0 is not None and cpu1 is not None:
                        out[label]["cpu"].append(cpu1 - cpu0)
        finally:
            for sub in subscribers:
                sub.undeclare()
            for pub in publishers.values():
                pub.undeclare()
            for proc in procs.values():
                proc.terminate()
            for proc in procs.values():
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(10)
            for log in logs.values():
                log.close()
    for label, frames in threads.items():
        if not frames:
            continue
        busiest = max({tid for f in frames for tid in f}, key=lambda tid: sum(f.get(tid, 0.0) for f in frames))
        for f in frames:
            total = sum(f.values())
            out[label]["process_cpu"].append(total)
            out[label]["worker_cpu"].append(f.get(busiest, 0.0))
            out[label]["other_cpu"].append(total - f.get(busiest, 0.0))
    return out


def _core_frame():
    """``frame(payload) -> s``: this thread's CPU time to decode, process and encode ``payload`` as the
    service's worker does (a copy of a fresh pipeline per situation), with this process's code."""
    import copy

    from services.perception import node
    from services.perception.pipeline import PerceptionPipeline

    initial = PerceptionPipeline()

    def frame(payload: bytes) -> float:
        c0 = time.thread_time()
        node.process_cloud(node.decode_cloud(payload), copy.deepcopy(initial))
        return time.thread_time() - c0

    return frame


