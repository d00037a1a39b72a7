"""What the perception core's levers buy: configurations that move the features, and describing a
frame's objects on a second thread or process (the same features), timed in this process.

    python benchmarks/perception_levers.py [--rounds 2] [--scenes 0 4 8 ...] [--f1-stride 3]

Three parts, each on the mOSD learn scenes (``../shared/data/mosd-learn``), every frame cold (a
fresh pipeline), CPU time of this thread; the first round is a warm-up and not counted:

- *configurations*: the defaults, a 10 mm thin-part voxel (``table_size.THIN_VOXEL``), VFH on at
  most 1 000 grid points, the segmentation's grid at stride 3; they take turns frame by frame, and
  the median of the per-frame ratios to the defaults is printed beside each median. All but the
  defaults move features (stride 3 the segments: mOSD's F1 must be measured again; the others
  the extents or the VFH: the experiment's ARIs);
- *the descriptors' share*: per frame, the CPU of all objects' descriptors and of the largest
  object's; what the objects after the largest take is the most a second core could save;
- *descriptors beside the worker*: each frame's objects described again, serially, by two threads,
  and with all but the largest object in one spawned process (the largest here meanwhile); wall
  and CPU time of this process, and whether the objects are the same to the last bit.

``--idle`` instead times the same cold frames (the node's ``decode_cloud`` and ``process_cloud`` on a
copy of a fresh pipeline, as the service's worker runs them) back to back, after a 50 ms sleep
and after 50 ms of busy waiting, the three taking turns: what a core that idles between frames
(the service waiting for the next cloud) costs a frame.

``--f1-stride S`` instead scores the segmentation at grid stride S on all 45 mOSD learn scenes, as
``groundling evaluate-segmentation`` scores the defaults (about 30 s).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import numpy as np

from perception_frames import DATA, cloud_payload
from common.runtime import HelpFormatter
from services.perception import node, table_size
from services.perception.pipeline import PerceptionPipeline, PipelineConfig

FIELDS = ("indices", "centroid", "extent", "n_points", "shape", "color")
_CHILD_PIPELINE: PerceptionPipeline | None = None  # a pool process's pipeline, made at its first object


def _limit_blas() -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, "blas")


def _describe_in_child(args) -> object:
    """One object's descriptors in a pool process (a pipeline of the defaults made once)."""
    global _CHILD_PIPELINE
    if _CHILD_PIPELINE is None:
        _CHILD_PIPELINE = PerceptionPipeline()
    return PerceptionPipeline._descriptors(_CHILD_PIPELINE, *args)


def configurations(payloads: dict, rounds: int) -> None:
    base = PipelineConfig()
    variants = {
        "defaults": (base, table_size.THIN_VOXEL),
        "thin-part voxel 10 mm": (base, 0.010),
        "VFH on at most 1000 grid points": (dataclasses.replace(base, vfh_max_points=1000), table_size.THIN_VOXEL),
        "segmentation grid at stride 3": (
            dataclasses.replace(base, segmentation=dataclasses.replace(base.segmentation, stride=3)),
            table_size.THIN_VOXEL),
    }
    default_voxel = table_size.THIN_VOXEL
    got = {name: [] for name in variants}
    try:
        for r in range(rounds + 1):
            for payload in payloads.values():
                for name, (config, voxel) in variants.items():
                    table_size.THIN_VOXEL = voxel
                    pipeline = PerceptionPipeline(config)
                    c0 = time.thread_time()
                    node.process_cloud(node.decode_cloud(payload), pipeline)
                    if r:
                        got[name].append(time.thread_time() - c0)
    finally:
        table_size.THIN_VOXEL = default_voxel
    base_times = np.array(got["defaults"])
    print(f"configurations ({len(base_times)} cold frames each, taking turns), CPU of this thread per frame:")
    for name, times in got.items():
        times = np.array(times)
        print(f"  {name:34s} {1e3 * np.median(times):7.1f} ms   {np.median(base_times / times):.3f}x the defaults' speed")


def recorded_descriptors(payloads: dict) -> dict:
    """Per scene: the pipeline and the arguments of each ``_descriptors`` call of a cold frame."""
    calls = {}
    original = PerceptionPipeline._descriptors
    for scene, payload in payloads.items():
        pipeline, args = PerceptionPipeline(), []

        def record(*a, pipeline=pipeline, args=args):
            args.append(a)
            return original(pipeline, *a)

        pipeline._descriptors = record
        node.process_cloud(node.decode_cloud(payload), pipeline)
        del pipeline._descriptors
        calls[scene] = (pipeline, args)
    return calls


def descriptor_share(payloads: dict, rounds: int) -> None:
    original = PerceptionPipeline._descriptors
    rows = []
    for r in range(rounds + 1):
        for payload in payloads.values():
            pipeline, per_object = PerceptionPipeline(), []

            def timed(*a, pipeline=pipeline, per_object=per_object):
                c0 = time.thread_time()
                out = original(pipeline, *a)
                per_object.append(time.thread_time() - c0)
                return out

            pipeline._descriptors = timed
            c0 = time.thread_time()
            node.process_cloud(node.decode_cloud(payload), pipeline)
            if r and per_object:
                rows.append((time.thread_time() - c0, sum(per_object), max(per_object)))
    frame, total, largest = np.array(rows).T
    rest = (total - largest) / frame
    print(f"\nthe descriptors' share ({len(rows)} cold frames): frame {1e3 * np.median(frame):.1f} ms CPU, "
          f"descriptors {1e3 * np.median(total):.1f} ms ({np.median(total / frame):.0%}), the largest object's "
          f"{1e3 * np.median(largest):.1f} ms; the other objects' share of the frame: median {np.median(rest):.0%}, "
          f"{np.min(rest):.0%}-{np.max(rest):.0%}")


def _slim(args: tuple) -> tuple:
    """The arguments of one ``_descriptors`` call with only the object's own points (for a pipe)."""
    points, colors, members, on_grid, normals, viewpoint, plane = args
    keep = np.unique(np.concatenate([members, on_grid]))
    local = np.full(len(points), -1, dtype=np.int64)
    local[keep] = np.arange(len(keep))
    return (points[keep], None if colors is None else colors[keep], local[members], local[on_grid], normals,
            viewpoint, plane)


def _same(a, b, keep) -> bool:
    """Two DetectedObjects equal to the last bit; ``keep`` maps ``b``'s local indices back (or None)."""
    for field in FIELDS:
        x, y = getattr(a, field), getattr(b, field)
        if field == "indices" and keep is not None:
            y = keep[y]
        if not np.array_equal(np.asarray(x), np.asarray(y)):
            return False
    return True


def beside_the_worker(payloads: dict, rounds: int) -> None:
    calls = recorded_descriptors(payloads)
    original = PerceptionPipeline._descriptors
    threads = ThreadPoolExecutor(2)
    processes = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=_limit_blas)
    try:
        first = next(a for _, args in calls.values() for a in args)
        processes.submit(_describe_in_child, _slim(first)).result()  # the child's imports, not timed
        modes = ("serial", "two threads", "the others in one process")
        got = {m: [] for m in modes}
        same = True
        for r in range(rounds + 1):
            for pipeline, args in calls.values():
                if not args:
                    continue
                for mode in modes:
                    t0, c0 = time.perf_counter(), time.process_time()
                    if mode == "serial":
                        out = [original(pipeline, *a) for a in args]
                    elif mode == "two threads":
                        out = list(threads.map(lambda a: original(pipeline, *a), args))
                    else:
                        largest = int(np.argmax([len(a[2]) for a in args]))
                        slim = {k: _slim(a) for k, a in enumerate(args) if k != largest}
                        futures = {k: processes.submit(_describe_in_child, s) for k, s in slim.items()}
                        mine = original(pipeline, *args[largest])
                        out = [mine if k == largest else futures[k].result() for k in range(len(args))]
                    if r:
                        got[mode].append((time.perf_counter() - t0, time.process_time() - c0))
                    if r == 1 and mode != "serial":
                        reference = [original(pipeline, *a) for a in args]
                        for k, (a, b) in enumerate(zip(reference, out)):
                            keep = None
                            if mode != "two threads" and k != largest:
                                keep = np.unique(np.concatenate([args[k][2], args[k][3]]))
                            same &= _same(a, b, keep)
    finally:
        threads.shutdown()
        processes.shutdown()
    print(f"\nthe descriptors of each frame's objects ({len(got['serial'])} frames; this process's CPU, the child's "
          f"not counted):")
    for mode, rows in got.items():
        wall, cpu = np.array(rows).T
        print(f"  {mode:28s} wall median {1e3 * np.median(wall):6.1f} ms, mean {1e3 * np.mean(wall):6.1f}; "
              f"CPU mean {1e3 * np.mean(cpu):6.1f} ms")
    print(f"  the same objects to the last bit: {'yes' if same else 'NO'}")


def f1_at_stride(stride: int) -> None:
    from services.perception.evaluation import _natural_key, evaluate_scene, scores

    base = PipelineConfig()
    config = dataclasses.replace(base, segmentation=dataclasses.replace(base.segmentation, stride=stride))
    files = sorted(DATA.glob("*.pcd"), key=_natural_key)
    per = [evaluate_scene(path, pipeline=PerceptionPipeline(config)) for path in files]
    got = scores(sum(s["matched"] for s in per), sum(s["objects"] for s in per), sum(s["segments"] for s in per))
    print(f"segmentation grid at stride {stride}, {len(files)} mOSD learn scenes: "
          + ", ".join(f"{k} {v:.3f}" for k, v in got.items())
          + f" ({sum(s['segments'] for s in per)} segments, {sum(s['matched'] for s in per)} found)")


def idle_before_frames(payloads: dict, rounds: int, pause: float = 0.05) -> None:
    initial = PerceptionPipeline()
    modes = ("back to back", f"after {1e3 * pause:.0f} ms asleep", f"after {1e3 * pause:.0f} ms busy")
    got = {m: [] for m in modes}
    for r in range(rounds + 1):
        for mode in modes:
            for payload in payloads.values():
                frame = bytes(payload)  # a new buffer, as each cloud arrives
                if mode.endswith("asleep"):
                    time.sleep(pause)
                elif mode.endswith("busy"):
                    t = time.perf_counter()
                    while time.perf_counter() - t < pause:
                        pass
                c0 = time.thread_time()
                node.process_cloud(node.decode_cloud(frame), copy.deepcopy(initial))
                if r:
                    got[mode].append(time.thread_time() - c0)
    print(f"cold frames ({len(got[modes[0]])} each, the modes taking turns), CPU of this thread per frame:")
    for mode, times in got.items():
        print(f"  {mode:20s} median {1e3 * np.median(times):6.1f} ms, mean {1e3 * np.mean(times):6.1f}")


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 4)), help="mOSD learn scene numbers")
    ap.add_argument("--rounds", type=int, default=2, help="counted rounds over the scenes (after one warm-up)")
    ap.add_argument("--f1-stride", type=int, default=None, metavar="S",
                    help="only score the segmentation at grid stride S on the mOSD learn scenes")
    ap.add_argument("--idle", action="store_true", help="only time cold frames after the core idled or not")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"no data: {DATA} is absent", file=sys.stderr)
        return 2
    _limit_blas()
    if args.f1_stride is not None:
        f1_at_stride(args.f1_stride)
        return 0
    payloads = {s: cloud_payload(s)[0] for s in args.scenes}
    if args.idle:
        idle_before_frames(payloads, args.rounds)
        return 0
    configurations(payloads, args.rounds)
    descriptor_share(payloads, args.rounds)
    beside_the_worker(payloads, args.rounds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
