"""Our perception pipeline timed in this process, frame by frame, as the service runs it (the
"ours" half of :mod:`bench_perception`): a mOSD learn scene as the PointCloud message the service
receives, decoded, processed and encoded with the service's own functions; and the per-step
profile (timers around named functions, then cProfile) behind ``bench_perception.py --profile``.
"""

from __future__ import annotations

import cProfile
import inspect
import pstats
import sys
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from common.messages import ObjectFeature, ObjectFeatures, PointCloud, decode, encode  # noqa: E402
from services.perception import pipeline as pipeline_module  # noqa: E402
from services.perception.pcd import PcdCloud, read_pcd  # noqa: E402
from services.perception.pipeline import PerceptionPipeline  # noqa: E402

#: The mOSD learn scenes (``learn<N>.pcd``), beside the repository.
DATA = REPO.parent / "shared" / "data" / "mosd-learn"
DESCRIBE_REST = "describe, rest (centroid, grid subset)"
PROCESS_REST = "process, rest (validity, heights above the table)"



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
        # Organized clouds call _descriptors directly, unorganized ones through _describe.
        for name in ("_descriptors", "_describe"):
            if timers.wrap(pipeline, name, "describe (incl. VFH, colour)"):
                break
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


