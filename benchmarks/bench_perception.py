"""Benchmark: the whole perception pipeline per frame vs PCL 1.13's tools doing the same work.

Ours, per 640x480 mOSD learn scene (``../shared/data/mosd-learn``): the scene is encoded once as
the ``PointCloud`` msgpack message the service receives; each timed frame then decodes and
validates it as the service does, runs :class:`PerceptionPipeline` (table plane, segmentation,
normals, VFH, colour) and encodes the ``ObjectFeatures`` message. The decode and encode steps are
the service's own functions (``services.perception.node``) when that module provides them, else
``common.messages`` directly. Two cases are timed:

- *tracked*: the same scene again and again, as a still scene streamed at sensor rate; from the
  second frame on the table plane is tracked (refit) instead of searched;
- *cold*: a fresh pipeline per frame, so every frame pays the full RANSAC.

PCL, per scene, the reference chain (PCL's plane and Euclidean clusters, F1 0.80 on mOSD), with
our parameters:
``pcl_sac_segmentation_plane -thresh <plane distance> -max_it <RANSAC iterations>`` on the scene;
the points more than ``min_height`` above that plane written as an unorganized cloud (Python glue,
timed apart and not counted); ``pcl_cluster_extraction -tolerance 0.02 -min/-max <our point
limits>``; then for every cluster ``pcl_normal_estimation -k 20`` and ``pcl_vfh_estimation``.
Two figures per frame: the sum of the compute times the tools print themselves (the algorithms
as each tool times them, without process start and file I/O) and the sum of their wall times (process start, PCD
load and save included: what a pipeline built from the tools pays). PCL has no colour histogram
tool, so that part of our work has no counterpart. Ours and the tools run scene by scene in turn,
so that both see about the same machine load.

Also printed: CPU milliseconds per frame (ours: process time of this process, every thread; PCL:
user + system time of the tool processes), which move much less than wall times with the load of
a shared machine, and the load average before and after.

    .venv/bin/python benchmarks/bench_perception.py [--scenes 0 4 8 ...] [--repeats 10]
        [--tool-repeats 1] [--no-tools] [--blas-threads N] [--profile] [--json FILE]
        [--service-rounds 1] [--baseline REV]

``--service-rounds N`` (default 1) also sends every scene N times, each time as a new situation
(a cold frame), through a real ``python -m services.perception`` process behind an in-process Zenoh
router on loopback, and prints the median time from the put on ``robot/cloud`` to the arrival of
its ``features/object`` (:func:`bench_service`); ``--baseline REV`` runs the service of git
revision REV (exported with ``git archive``) beside it, frame by frame in turns, so that the two
medians come from the same machine load. Beside them: the reference figures the 20 ms aim was set
against (68 ms through the service, cold frames; PCL's tools 1.5 s), and this run's PCL tools
unless ``--no-tools``.

``--profile`` adds a per-step breakdown of our pipeline (timers around plane, segmentation and
its steps, walls, VFH, colour, decode, encode; measured in a separate run so that the timers do
not slow the figures above) and the top functions of a cProfile run. ``--blas-threads 1`` limits
numpy's BLAS (OpenBLAS) to one thread for our pipeline, through threadpoolctl.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import inspect
import json
import os
import pstats
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.runtime import HelpFormatter  # noqa: E402
from common.messages import ObjectFeature, ObjectFeatures, PointCloud, decode, encode  # noqa: E402
from services.perception import pipeline as pipeline_module  # noqa: E402
from services.perception.pcd import PcdCloud, read_pcd, write_pcd  # noqa: E402
from services.perception.pipeline import PerceptionPipeline  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "mosd-learn"
TOOLS = ("pcl_sac_segmentation_plane", "pcl_cluster_extraction", "pcl_normal_estimation", "pcl_vfh_estimation")
STEPS = ("plane", "clusters", "normals", "vfh")  # one per tool, same order
CLUSTER_TOLERANCE = 0.02  # the reference chain's Euclidean clustering distance
NORMAL_K = 20  # services.perception.normals.DEFAULT_K, PCL's usual choice too

# What the tools print (PCL 1.13): the compute time and, for the plane, its coefficients.
_SAC_DONE = re.compile(r"\[done, ([0-9.eE+-]+) ms, plane has")
_SAC_MODEL = re.compile(r"Model coefficients: \[([^\]]+)\]")
_CLUSTER_DONE = re.compile(r"\[done, ([0-9.eE+-]+) ms : (\d+) clusters\]")
_NORMALS_DONE = re.compile(r"Computed normals in ([0-9.eE+-]+) ms")
_DONE = re.compile(r"\[done, ([0-9.eE+-]+) ms")

DESCRIBE_REST = "describe, rest (centroid, grid subset)"
PROCESS_REST = "process, rest (validity, heights above the table)"


# --------------------------------------------------------------------------- ours

def service_codec():
    """(decode payload -> PointCloud, (cloud, result) -> ObjectFeatures, description).

    The service's own functions when ``services.perception.node`` has them, so that the benchmark
    follows the service; ``common.messages`` otherwise.
    """
    try:
        from services.perception import node

        return node.decode_cloud, node.features_message, "services.perception.node.decode_cloud / features_message"
    except (ImportError, AttributeError):
        pass

    def features_message(cloud, result):
        objects = [ObjectFeature(index=i, centroid=[float(x) for x in o.centroid],
                                 extent=[float(x) for x in o.extent], n_points=int(o.n_points),
                                 shape=o.shape, color=o.color) for i, o in enumerate(result.objects)]
        plane = [0.0] * 4 if result.plane is None else [float(x) for x in result.plane]
        return ObjectFeatures(situation=cloud.situation, plane=plane, objects=objects, stamp=cloud.stamp)

    return (lambda payload: decode(PointCloud, payload)), features_message, "common.messages.decode / encode"


def cloud_payload(scene: int) -> tuple[bytes, PcdCloud]:
    """The scene as the PointCloud message the service receives, and the cloud itself."""
    cloud = read_pcd(DATA / f"learn{scene}.pcd")
    msg = PointCloud(situation=f"bench:learn{scene}", points=cloud.points, width=cloud.width,
                     height=cloud.height, colors=cloud.colors, stamp=time.time(),
                     viewpoint=[float(x) for x in cloud.origin])
    return encode(msg), cloud


def run_frame(payload: bytes, pipeline: PerceptionPipeline, codec) -> tuple[dict, bytes, int]:
    """One frame as the service runs it; returns step times (s), the encoded message, #objects."""
    decode_cloud, features_message, _ = codec
    c0, t0 = time.process_time(), time.perf_counter()
    cloud = decode_cloud(payload)
    t1 = time.perf_counter()
    result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    t2 = time.perf_counter()
    out = encode(features_message(cloud, result))
    t3, c3 = time.perf_counter(), time.process_time()
    times = {"decode": t1 - t0, "pipeline": t2 - t1, "encode": t3 - t2, "total": t3 - t0, "cpu": c3 - c0}
    return times, out, len(result.objects)


def bench_ours_scene(payload: bytes, repeats: int, codec, tracked: dict, cold: dict) -> int:
    """Time one scene (tracked and cold frames, appended to the dicts); returns #objects found."""
    pipeline = PerceptionPipeline()
    _, out, n = run_frame(payload, pipeline, codec)  # first frame: full RANSAC, warms caches
    decode(ObjectFeatures, out)  # the message is valid for the next stage
    for _ in range(repeats):
        times, _, _ = run_frame(payload, pipeline, codec)
        for k, v in times.items():
            tracked[k].append(v)
    for _ in range(max(1, repeats // 3)):
        times, _, _ = run_frame(payload, PerceptionPipeline(), codec)
        for k, v in times.items():
            cold[k].append(v)
    return n


# --------------------------------------------------------------------------- PCL tools

def run_tool(args: list[str]) -> tuple[str, float, float]:
    """Run one tool; returns (stdout + stderr, wall s, CPU s of the child)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if res.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({res.returncode}): {res.stderr.strip()[-300:]}")
    return res.stdout + res.stderr, wall, cpu


def _seconds(pattern: re.Pattern, text: str, which: int = -1) -> float:
    found = pattern.findall(text)
    if not found:
        raise RuntimeError(f"no compute time in the tool's output: {text[-300:]!r}")
    hit = found[which]
    return float(hit[0] if isinstance(hit, tuple) else hit) / 1e3


def bench_tools_scene(scene: int, cloud: PcdCloud, tmp: Path, config) -> dict:
    """The PCL chain on one scene; per step: own compute time, wall time, CPU time (s)."""
    for old in tmp.glob("*.pcd"):
        old.unlink()
    own, wall, cpu = defaultdict(float), defaultdict(float), defaultdict(float)

    def tool(step, args, pattern, which=-1):
        text, w, c = run_tool(args)
        own[step] += _seconds(pattern, text, which)
        wall[step] += w
        cpu[step] += c
        return text

    text = tool("plane", [TOOLS[0], str(DATA / f"learn{scene}.pcd"), str(tmp / "plane.pcd"),
                          "-thresh", str(config.plane.distance), "-max_it", str(config.plane.ransac_iterations)],
                _SAC_DONE)
    plane = np.array([float(x) for x in _SAC_MODEL.search(text).group(1).split()])

    # Glue the tools do not offer: the points above the table, as an unorganized cloud.
    g0 = time.perf_counter()
    plane = plane / np.linalg.norm(plane[:3])
    if plane[:3] @ cloud.origin + plane[3] < 0:
        plane = -plane
    with np.errstate(invalid="ignore"):
        above = (cloud.points @ plane[:3].astype(np.float32) + np.float32(plane[3])) > config.segmentation.min_height
    write_pcd(tmp / "above.pcd", PcdCloud(points=cloud.points[above],
                                          colors=None if cloud.colors is None else cloud.colors[above]), "binary")
    glue = time.perf_counter() - g0

    tool("clusters", [TOOLS[1], str(tmp / "above.pcd"), str(tmp / "cluster.pcd"),
                      "-tolerance", str(CLUSTER_TOLERANCE), "-min", str(config.segmentation.min_points),
                      "-max", str(config.segmentation.max_points)], _CLUSTER_DONE)
    clusters = sorted(tmp.glob("cluster[0-9]*.pcd"))
    for path in clusters:
        normals, vfh = path.with_name(path.stem + "_n.pcd"), path.with_name(path.stem + "_vfh.pcd")
        tool("normals", [TOOLS[2], str(path), str(normals), "-k", str(NORMAL_K)], _NORMALS_DONE)
        # "[done" once after loading, once after computing, once after saving.
        tool("vfh", [TOOLS[3], str(normals), str(vfh)], _DONE, which=1)
    return {"own": dict(own), "wall": dict(wall), "cpu": dict(cpu), "glue": glue, "clusters": len(clusters)}


def bench_tools(scene: int, cloud: PcdCloud, repeats: int, config, tmp: Path) -> dict:
    """The PCL chain on one scene ``repeats`` times; the run with the median total wall time."""
    runs = [bench_tools_scene(scene, cloud, tmp, config) for _ in range(repeats)]
    runs.sort(key=lambda r: sum(r["wall"].values()))
    return runs[len(runs) // 2]


# --------------------------------------------------------------------------- profile

class StepTimers:
    """Wall and CPU (this thread) time accumulators installed around named functions."""

    def __init__(self):
        self.frame = defaultdict(float)
        self.frame_cpu = defaultdict(float)
        self.frames: list[tuple[dict, dict]] = []
        self._restore = []

    def wrap(self, owner, name: str, label: str) -> bool:
        """Time every call of ``owner.name`` under ``label``; False when there is no such function."""
        fn = getattr(owner, name, None)
        if fn is None or not callable(fn):
            return False
        acc, acc_cpu = self.frame, self.frame_cpu

        def timed(*args, **kwargs):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                acc[label] += time.perf_counter() - t0
                acc_cpu[label] += time.thread_time() - c0

        setattr(owner, name, timed)
        self._restore.append((owner, name, fn))
        return True

    def add(self, label: str, wall: float, cpu: float) -> None:
        self.frame[label] += wall
        self.frame_cpu[label] += cpu

    def end_frame(self) -> None:
        self.frames.append((dict(self.frame), dict(self.frame_cpu)))
        self.frame.clear()
        self.frame_cpu.clear()

    def restore(self) -> None:
        for owner, name, fn in reversed(self._restore):
            setattr(owner, name, fn)
        self._restore.clear()

    def medians(self, which: int) -> dict:
        """Median ms per frame of each label; ``which`` 0 for wall, 1 for CPU."""
        labels = {k for f in self.frames for k in f[which]}
        return {k: float(np.median([f[which].get(k, 0.0) for f in self.frames])) * 1e3 for k in labels}


def profile_ours(payloads: dict, repeats: int, codec) -> dict:
    """Per-step medians (ms per frame, tracked frames) and the cProfile top functions."""
    from services.perception import blob_merges, creases, segmentation

    # The organized segmentation's modules: each step is timed wherever its callers look it up.
    seg_modules = (segmentation, creases, blob_merges)

    timers = StepTimers()
    decode_cloud, features_message, _ = codec
    # Exclusive steps of a frame: with decode, encode and the two "rest" entries they add up to it.
    top = ("plane (tracker.update)", "segmentation", "size filter", "walls", "VFH", "colour", "table size")
    sub = []  # inclusive sub-steps of the segmentation (functions of its modules)
    names = {m.__name__ for m in seg_modules}
    own_functions = sorted({name for module in seg_modules
                            for name, fn in inspect.getmembers(module, inspect.isfunction) if fn.__module__ in names})
    stats_profile = cProfile.Profile()
    for payload in payloads.values():
        pipeline = PerceptionPipeline()
        run_frame(payload, pipeline, codec)  # first frame untimed: the tracked case is profiled
        for name in ("update", "update_columns"):  # organized clouds call update_columns
            timers.wrap(pipeline.tracker, name, "plane (tracker.update)")
        # The grid segmentation and its way back to full resolution (organized), or the voxels.
        for name in ("segment_grid", "grid_members", "segment_unorganized"):
            timers.wrap(pipeline_module, name, "segmentation")
        for name in ("size_filter", "sized_blobs", "within_limits"):
            timers.wrap(pipeline_module, name, "size filter")
        if not timers.wrap(pipeline, "_remove_walls", "walls"):
            timers.wrap(pipeline_module, "find_walls", "walls")
        timers.wrap(pipeline_module, "compute_vfh", "VFH")
        timers.wrap(pipeline_module, "color_histogram", "colour")
        timers.wrap(pipeline_module, "table_size", "table size")
        timers.wrap(pipeline, "_describe", "describe (incl. VFH, colour)")
        for name in own_functions:
            if name not in ("segment_grid", "grid_members", "segment_unorganized", "size_filter", "sized_blobs",
                            "within_limits"):
                wrapped = [timers.wrap(module, name, f"segmentation: {name}") for module in seg_modules]
                if any(wrapped) and f"segmentation: {name}" not in sub:
                    sub.append(f"segmentation: {name}")
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.thread_time()
            cloud = decode_cloud(payload)
            t1, c1 = time.perf_counter(), time.thread_time()
            result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
            t2, c2 = time.perf_counter(), time.thread_time()
            encode(features_message(cloud, result))
            t3, c3 = time.perf_counter(), time.thread_time()
            timers.add("decode", t1 - t0, c1 - c0)
            timers.add("process", t2 - t1, c2 - c1)
            timers.add("encode", t3 - t2, c3 - c2)
            timers.add("frame", t3 - t0, c3 - c0)
            timers.end_frame()
        timers.restore()
        # cProfile apart (its overhead would distort the timers), two frames per scene.
        stats_profile.enable()
        for _ in range(2):
            cloud = decode_cloud(payload)
            result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
            encode(features_message(cloud, result))
        stats_profile.disable()
    out = []
    for which in (0, 1):
        med = timers.medians(which)
        describe = med.pop("describe (incl. VFH, colour)", 0.0)
        med[DESCRIBE_REST] = max(0.0, describe - med.get("VFH", 0.0) - med.get("colour", 0.0)
                                 - med.get("table size", 0.0))
        inside = sum(med.get(k, 0.0) for k in top) + med[DESCRIBE_REST]
        med[PROCESS_REST] = max(0.0, med["process"] - inside)
        out.append(med)

    stats = pstats.Stats(stats_profile)
    n_frames = 2 * len(payloads)
    rows = []
    for (path, line, func), (_, _, tottime, cumtime, _) in stats.stats.items():
        if "/services/" in path or "/common/" in path:
            try:
                rel = Path(path).resolve().relative_to(REPO)
            except ValueError:
                rel = Path(path).name
            rows.append((cumtime / n_frames * 1e3, tottime / n_frames * 1e3, f"{rel}:{line}({func})"))
    rows.sort(reverse=True)
    return {"steps_ms": out[0], "steps_cpu_ms": out[1], "sub_steps": list(dict.fromkeys(sub)),
            "cprofile_top": rows[:25]}


# --------------------------------------------------------------------------- through the service

#: The reference figures the 20 ms aim was set against: cold frames through the service, and PCL's
#: tools on the same work (measured on another machine, so printed beside, never compared).
REFERENCE_SERVICE_MS = 68.0
REFERENCE_PCL_MS = 1500.0


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of process ``pid`` (every thread) from /proc; None where unreadable."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _code_root(revision: str, into: Path) -> Path:
    """The repository's tree at git ``revision``, exported into ``into`` (``git archive``)."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", revision], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def bench_service(scenes: list[int], rounds: int, roots: dict[str, Path], log_dir: Path,
                  timeout: float = 60.0, attach=None) -> dict:
    """Cold frames through real perception service processes, one per code root, side by side.

    An in-process Zenoh router listens on a free loopback port; each root's ``python -m
    services.perception`` connects to it under its own namespace (its label). Every frame is a
    new situation (so the service starts it from the pipeline's initial state: a cold frame, as on
    the robot); its PointCloud is encoded beforehand, and the time from the ``put`` on
    ``robot/cloud`` to the arrival of its ``features/object`` is measured. The services take turns
    frame by frame (the order swapped each round) so that both see the same machine load; the
    first frame of each is a warm-up and not counted. ``attach(endpoint)``, when given, is a
    context manager held while the services run (another client of the router: a viewer).

    Returns
    -------
    figures : dict
        Per label: ``latency`` (s per frame), ``cpu`` (s of the service process per frame, every
        thread; empty where /proc is unreadable), ``objects`` (per frame).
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
    out = {label: {"latency": [], "cpu": [], "objects": []} for label in roots}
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
                    t0 = time.perf_counter()
                    publishers[label].put(payload)
                    with done:
                        if not done.wait_for(lambda: situation in arrived, timeout):
                            raise RuntimeError(f"no features/object for {situation} within {timeout} s")
                        t1, n_objects = arrived.pop(situation)
                    cpu1 = _cpu_seconds(procs[label].pid)
                    if r < 0:
                        continue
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
    return out


# --------------------------------------------------------------------------- report

def blas_threads() -> str:
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return "unknown (no threadpoolctl)"
    return ", ".join(str(d["num_threads"]) for d in threadpool_info() if d.get("user_api") == "blas") or "none"


def med_ms(values) -> float:
    return float(np.median(values)) * 1e3 if len(values) else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 4)),
                    help="mOSD learn scene numbers (the default, every fourth: boxes, stacked, occluded, cylinders)")
    ap.add_argument("--repeats", type=int, default=10, help="tracked frames per scene (cold: a third)")
    ap.add_argument("--tool-repeats", type=int, default=1, help="runs of the PCL chain per scene")
    ap.add_argument("--no-tools", action="store_true", help="skip the PCL tools")
    ap.add_argument("--profile", action="store_true", help="also print the per-step breakdown of ours")
    ap.add_argument("--blas-threads", type=int, default=None, metavar="N",
                    help="limit numpy's BLAS to N threads for our pipeline (threadpoolctl; when not given: as is)")
    ap.add_argument("--service-rounds", type=int, default=1, metavar="N",
                    help="cold frames of each scene through the service process (0: skip)")
    ap.add_argument("--baseline", default=None, metavar="REV",
                    help="also run the service of git revision REV (git archive), frame by frame beside ours")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE", help="also write the figures as JSON")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"no data: {DATA} is absent", file=sys.stderr)
        return 2
    missing = [t for t in TOOLS if shutil.which(t) is None]
    use_tools = not args.no_tools and not missing
    blas = contextlib.nullcontext()
    if args.blas_threads is not None:
        from threadpoolctl import threadpool_limits

        blas = threadpool_limits(limits=args.blas_threads, user_api="blas")
    with blas:
        return report(args, use_tools, missing, PerceptionPipeline().config, service_codec())


def report(args, use_tools: bool, missing: list[str], config, codec) -> int:
    """Run both sides and print (and optionally save) the figures."""
    load0 = os.getloadavg()
    payloads, tools = {}, {}
    ours = {"tracked": defaultdict(list), "cold": defaultdict(list), "objects": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for s in args.scenes:
            payloads[s], cloud = cloud_payload(s)
            ours["objects"][s] = bench_ours_scene(payloads[s], args.repeats, codec, ours["tracked"], ours["cold"])
            if use_tools:
                tools[s] = bench_tools(s, cloud, args.tool_repeats, config, Path(tmp))
    load1 = os.getloadavg()

    print(f"{len(args.scenes)} mOSD learn scenes (640x480, {len(next(iter(payloads.values()))) / 2**20:.1f} MiB "
          f"PointCloud message each); load average {load0[0]:.1f} before, {load1[0]:.1f} after, "
          f"{os.cpu_count()} cores; numpy BLAS threads for ours: {blas_threads()}")
    print(f"ours: decode/encode by {codec[2]}; {args.repeats} tracked frames per scene after one warm-up, "
          f"{max(1, args.repeats // 3)} cold frames per scene; objects per scene "
          f"{[ours['objects'][s] for s in args.scenes]}")
    if use_tools:
        print(f"PCL 1.13 tools: plane -thresh {config.plane.distance} -max_it {config.plane.ransac_iterations}, "
              f"clusters -tolerance {CLUSTER_TOLERANCE} -min {config.segmentation.min_points} "
              f"-max {config.segmentation.max_points}, normals -k {NORMAL_K}, VFH per cluster; "
              f"clusters per scene {[tools[s]['clusters'] for s in args.scenes]}")
    elif missing:
        print(f"PCL tools skipped: not installed ({', '.join(missing)})")

    figures = {"scenes": args.scenes, "load_average": [load0[0], load1[0]], "objects": ours["objects"],
               "tools": use_tools, "blas_threads": blas_threads()}
    rows = []  # (label, wall ms, CPU ms or None, is a total)
    for case in ("tracked", "cold"):
        t = ours[case]
        rows.append((f"ours, {case}: whole frame (decode -> pipeline -> encode)", med_ms(t["total"]),
                     med_ms(t["cpu"]), True))
        for step in ("decode", "pipeline", "encode"):
            rows.append((f"  {step}", med_ms(t[step]), None, False))
        figures[f"ours_{case}_ms"] = {k: med_ms(v) for k, v in t.items()}
    if use_tools:
        per = [tools[s] for s in args.scenes]
        own = [sum(r["own"].values()) for r in per]
        wall = [sum(r["wall"].values()) for r in per]
        cpu = [sum(r["cpu"].values()) for r in per]

        def label(step, tool):
            return f"  {tool}{' (all clusters)' if step in ('normals', 'vfh') else ''}"

        rows.append(("PCL tools, their own printed compute times (summed)", med_ms(own), None, True))
        for step, tool in zip(STEPS, TOOLS):
            rows.append((label(step, tool), med_ms([r["own"].get(step, 0.0) for r in per]), None, False))
        rows.append(("PCL tools, wall time incl. process start and PCD I/O", med_ms(wall), med_ms(cpu), True))
        for step, tool in zip(STEPS, TOOLS):
            rows.append((label(step, tool), med_ms([r["wall"].get(step, 0.0) for r in per]),
                         med_ms([r["cpu"].get(step, 0.0) for r in per]), False))
        rows.append(("  (not counted: Python glue, points above the plane -> PCD)",
                     med_ms([r["glue"] for r in per]), None, False))
        figures.update(pcl_own_ms=med_ms(own), pcl_wall_ms=med_ms(wall), pcl_cpu_ms=med_ms(cpu),
                       pcl_clusters={s: tools[s]["clusters"] for s in args.scenes},
                       pcl_steps_own_ms={k: med_ms([r["own"].get(k, 0.0) for r in per]) for k in STEPS},
                       pcl_steps_wall_ms={k: med_ms([r["wall"].get(k, 0.0) for r in per]) for k in STEPS})
    own_ms, wall_ms = figures.get("pcl_own_ms", np.nan), figures.get("pcl_wall_ms", np.nan)
    cpu_ms = figures.get("pcl_cpu_ms", np.nan)
    print()
    header = f"{'median per frame':62s} {'wall ms':>8s} {'CPU ms':>8s}"
    if use_tools:
        print("ratios: this row / the PCL row (below 1: faster than PCL)")
        header += f" {'wall/PCL own':>13s} {'wall/PCL wall':>14s} {'CPU/PCL CPU':>12s}"
    print(header)
    for text, ms, cpu, total in rows:
        line = f"{text:62s} {ms:8.1f} " + (f"{cpu:8.1f}" if cpu is not None else " " * 8)
        if use_tools and total:
            line += f" {ms / own_ms:12.3f}x {ms / wall_ms:13.4f}x"
            if cpu is not None:
                line += f" {cpu / cpu_ms:11.4f}x"
        print(line)
    tracked, cold = figures["ours_tracked_ms"], figures["ours_cold_ms"]
    print(f"\naim <= 33 ms per frame (30 Hz): ours tracked {tracked['total']:.1f} ms wall, "
          f"{tracked['cpu']:.1f} ms CPU ({'met' if tracked['total'] <= 33 else 'not met'} on wall time, "
          f"{'met' if tracked['cpu'] <= 33 else 'not met'} on CPU time); cold {cold['total']:.1f} ms wall, "
          f"{cold['cpu']:.1f} ms CPU; fastest tracked frame {1e3 * min(ours['tracked']['total']):.1f} ms wall")
    if use_tools:
        print(f"PCL tools / ours (tracked): {own_ms / tracked['total']:.1f}x on their own compute times vs our "
              f"wall time, {wall_ms / tracked['total']:.1f}x on wall times, {cpu_ms / tracked['cpu']:.1f}x on CPU times")

    if args.profile:
        prof = profile_ours(payloads, max(3, args.repeats // 2), codec)
        wall_steps, cpu_steps = prof["steps_ms"], prof["steps_cpu_ms"]
        figures["profile_wall_ms"], figures["profile_cpu_ms"] = wall_steps, cpu_steps
        print(f"\nper-step breakdown of ours, tracked frames, timers (median ms per frame; this run's frame: "
              f"{wall_steps.get('frame', np.nan):.1f} ms wall, {cpu_steps.get('frame', np.nan):.1f} ms CPU "
              f"of this thread):")
        print(f"  {'step':60s} {'wall':>8s} {'CPU':>8s}")
        order = ["decode", "plane (tracker.update)", "segmentation", "size filter", "walls", "VFH", "colour",
                 "table size",
                 DESCRIBE_REST, PROCESS_REST, "encode"]
        for k in order:
            if k in wall_steps:
                print(f"  {k:60s} {wall_steps[k]:8.2f} {cpu_steps.get(k, np.nan):8.2f}")
        print("  segmentation sub-steps (functions of its modules; inclusive, nested calls in both):")
        for k in sorted(prof["sub_steps"], key=lambda k: -cpu_steps.get(k, 0.0)):
            if cpu_steps.get(k, 0.0) >= 0.05:
                print(f"    {k[len('segmentation: '):]:58s} {wall_steps[k]:8.2f} {cpu_steps[k]:8.2f}")
        print("\ncProfile (2 tracked frames per scene), our functions by cumulative time, ms per frame:")
        print(f"  {'cumul.':>8s} {'own':>8s}")
        for cum, own, name in prof["cprofile_top"]:
            print(f"  {cum:8.2f} {own:8.2f}  {name}")
    if args.service_rounds > 0:
        figures["service"] = report_service(args, figures.get("pcl_wall_ms"))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1, default=float))
    return 0


def report_service(args, pcl_wall_ms: float | None) -> dict:
    """Run and print :func:`bench_service`: this tree's service, and the baseline revision's beside it."""
    with tempfile.TemporaryDirectory() as tmp:
        roots = {"ours": REPO}
        if args.baseline:
            roots["baseline"] = _code_root(args.baseline, Path(tmp) / "baseline")
        load0 = os.getloadavg()
        got = bench_service(args.scenes, args.service_rounds, roots, Path(tmp))
        load1 = os.getloadavg()
    n = len(args.scenes) * args.service_rounds
    print(f"\nthrough the service: python -m services.perception behind an in-process Zenoh router on loopback, "
          f"put on robot/cloud -> features/object received; every frame a new situation (cold); {n} frames per "
          f"service{' taking turns' if len(roots) > 1 else ''}; load average {load0[0]:.1f} before, "
          f"{load1[0]:.1f} after, {os.cpu_count()} cores")
    print(f"  {'service':40s} {'median ms':>10s} {'p90 ms':>8s} {'CPU ms':>8s}  objects per frame "
          f"(CPU: the service process, every thread, mean per frame)")
    figures = {"load_average": [load0[0], load1[0]], "frames": n}
    for label, r in got.items():
        name = "ours (this tree)" if label == "ours" else f"baseline ({args.baseline})"
        med, p90 = med_ms(r["latency"]), float(np.percentile(r["latency"], 90)) * 1e3
        # /proc counts CPU time in clock ticks (10 ms): the mean over the frames, not the median.
        cpu = float(np.mean(r["cpu"])) * 1e3 if r["cpu"] else float("nan")
        print(f"  {name:40s} {med:10.1f} {p90:8.1f} {cpu:8.1f}  {r['objects'][:len(args.scenes)]}")
        figures[label] = {"median_ms": med, "p90_ms": p90, "cpu_ms": cpu, "objects": r["objects"]}
    ours = figures["ours"]["median_ms"]
    if "baseline" in got:
        ratio = figures["baseline"]["median_ms"] / ours
        same = got["baseline"]["objects"] == got["ours"]["objects"]
        print(f"  baseline / ours: {ratio:.2f}x on the median latency, "
              f"{figures['baseline']['cpu_ms'] / figures['ours']['cpu_ms']:.2f}x on the service's CPU time; "
              f"objects per frame {'the same' if same else 'differ'}")
        figures["ratio"] = ratio
    beside = f"reference figures: {REFERENCE_SERVICE_MS:.0f} ms; PCL's tools {REFERENCE_PCL_MS / 1e3:.1f} s"
    if pcl_wall_ms is not None and np.isfinite(pcl_wall_ms):
        beside += f", {pcl_wall_ms / 1e3:.2f} s wall in this run"
    print(f"  beside: {beside}; aim <= 20 ms median: {'met' if ours <= 20 else 'not met'} ({ours:.1f} ms)")
    return figures


if __name__ == "__main__":
    sys.exit(main())
