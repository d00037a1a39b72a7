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

``--core-beside`` also runs each of this tree's service frames in the benchmark's own process right
after the service (decode -> pipeline -> encode, as the worker does): the service's CPU per frame
(from the threads' nanosecond run times: the process, its worker thread, the others) and the
core's then come from the same frames under the same load, medians of both.

``--profile`` adds a per-step breakdown of our pipeline (timers around plane, segmentation and
its steps, walls, VFH, colour, decode, encode; measured in a separate run so that the timers do
not slow the figures above) and the top functions of a cProfile run. ``--blas-threads 1`` limits
numpy's BLAS (OpenBLAS) to one thread for our pipeline, through threadpoolctl.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from perception_frames import (DATA, DESCRIBE_REST, PROCESS_REST, REPO, bench_ours_scene,  # noqa: F401
                               cloud_payload, profile_ours, service_codec)
from pcl_tool_chain import CLUSTER_TOLERANCE, NORMAL_K, STEPS, TOOLS, bench_tools
from perception_service_timing import (REFERENCE_PCL_MS, REFERENCE_SERVICE_MS, _code_root,  # noqa: F401
                                       bench_service)
from common.runtime import HelpFormatter
from services.perception.pipeline import PerceptionPipeline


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
    ap.add_argument("--core-beside", action="store_true",
                    help="with --service-rounds: after each of this tree's service frames, also decode, process and "
                         "encode the same payload in this process (the core's CPU on the same frames, same load)")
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
        got = bench_service(args.scenes, args.service_rounds, roots, Path(tmp),
                            core_beside="ours" if args.core_beside else None)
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
    threads = [(label, r) for label, r in got.items() if r["process_cpu"]]
    if threads:
        print(f"  CPU per frame from the threads' run times (ns), medians over the frames, ms:")
        beside = any(r["core_cpu"] for _, r in threads)
        print(f"  {'service':40s} {'process':>8s} {'worker':>8s} {'others':>8s}"
              + (f" {'core here':>10s} {'process - core':>15s}" if beside else ""))
        for label, r in threads:
            name = "ours (this tree)" if label == "ours" else f"baseline ({args.baseline})"
            row = {k: med_ms(r[k]) for k in ("process_cpu", "worker_cpu", "other_cpu")}
            line = f"  {name:40s} {row['process_cpu']:8.1f} {row['worker_cpu']:8.1f} {row['other_cpu']:8.1f}"
            if r["core_cpu"]:
                row["core_cpu"] = med_ms(r["core_cpu"])
                row["process_minus_core"] = med_ms(np.subtract(r["process_cpu"], r["core_cpu"]))
                line += f" {row['core_cpu']:10.1f} {row['process_minus_core']:15.1f}"
            print(line)
            figures[label].update({f"{k}_median_ms": v for k, v in row.items()})
        print("  (worker: the thread that decodes, runs the pipeline, encodes and publishes; others: Zenoh's threads "
              "and the callback that copies the payload out"
              + ("; core here: the same payload decoded, processed and encoded in this process right after, the "
                 "pipeline a copy of a fresh one)" if beside else ")"))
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
