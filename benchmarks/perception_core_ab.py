"""The perception core of two code trees, cold frames, side by side: median ms per frame.

One long-lived process per tree imports that tree's ``services`` and perceives a scene when asked,
as the service does (decode the PointCloud message -> a fresh :class:`PerceptionPipeline` ->
encode the ObjectFeatures), timing the frame's wall time and the CPU time of its thread. The two
take turns frame by frame (the order swapped every frame), so that both see the same machine
load; the ratio of the medians is the figure to compare (the CPU time moves much less with the
load than the wall time). The first frame of each is a warm-up and not counted.

    python benchmarks/perception_core_ab.py --baseline DIR_OR_REV [--scenes 0 4 ...] [--rounds 4]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from revision_tree import export_tree

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "mosd-learn"


def serve(scenes: list[int]) -> None:
    """Perceive the scene asked on stdin (its position in ``scenes``), one line each; answer
    ``wall cpu`` (seconds, thread CPU) on stdout. Uses the ``services`` on ``sys.path``."""
    import time

    from threadpoolctl import threadpool_limits

    from common.messages import PointCloud, encode
    from services.perception.node import decode_cloud, features_message
    from services.perception.pcd import read_pcd
    from services.perception.pipeline import PerceptionPipeline

    payloads = []
    for s in scenes:
        c = read_pcd(DATA / f"learn{s}.pcd")
        payloads.append(encode(PointCloud(situation=f"ab:{s}", points=c.points, width=c.width, height=c.height,
                                          colors=c.colors, stamp=0.0, viewpoint=[float(x) for x in c.origin])))
    print("ready", flush=True)
    with threadpool_limits(limits=1, user_api="blas"):
        for line in sys.stdin:
            payload = payloads[int(line)]
            t0, c0 = time.perf_counter(), time.thread_time()
            cloud = decode_cloud(payload)
            result = PerceptionPipeline().process(cloud.points, cloud.colors, cloud.width, cloud.height,
                                                  cloud.viewpoint)
            encode(features_message(cloud, result))
            t1, c1 = time.perf_counter(), time.thread_time()
            print(f"{t1 - t0} {c1 - c0}", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="git revision or directory of the tree to compare with")
    ap.add_argument("--ours", type=Path, default=REPO, help="the other tree (default: this repository)")
    ap.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 4)), help="mOSD learn scenes")
    ap.add_argument("--rounds", type=int, default=4, help="timed frames of each scene per tree")
    ap.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        serve(args.scenes)
        return 0
    if not args.baseline:
        ap.error("--baseline is required")
    if not DATA.is_dir():
        print(f"no data: {DATA} is absent", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        base_root = Path(args.baseline)
        if not base_root.is_dir():
            base_root = export_tree(args.baseline, Path(tmp) / "baseline")
        roots = {"baseline": base_root, "ours": args.ours}
        got = {label: {"wall": [], "cpu": []} for label in roots}
        procs = {}
        for label, root in roots.items():
            cmd = [sys.executable, str(Path(__file__).resolve()), "--serve", "--scenes", *map(str, args.scenes)]
            procs[label] = subprocess.Popen(cmd, env=dict(os.environ, PYTHONPATH=str(root)), cwd=root, text=True,
                                            stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        try:
            for proc in procs.values():
                if proc.stdout.readline().strip() != "ready":
                    raise RuntimeError("a perception core process did not start")
            load0 = os.getloadavg()[0]
            frames = [(-1, 0)] + [(r, k) for r in range(args.rounds) for k in range(len(args.scenes))]
            for n, (r, k) in enumerate(frames):
                for label in (list(roots) if n % 2 == 0 else list(roots)[::-1]):
                    procs[label].stdin.write(f"{k}\n")
                    procs[label].stdin.flush()
                    wall, cpu = map(float, procs[label].stdout.readline().split())
                    if r >= 0:  # the first frame of each warms up
                        got[label]["wall"].append(wall)
                        got[label]["cpu"].append(cpu)
        finally:
            for proc in procs.values():
                proc.stdin.close()
                proc.wait(30)
        load1 = os.getloadavg()[0]
    n = len(got["ours"]["cpu"])
    print(f"perception core, cold frames (decode -> fresh pipeline -> encode), {len(args.scenes)} mOSD learn "
          f"scenes, {n} frames per tree, the two taking turns frame by frame; load average {load0:.1f} before, "
          f"{load1:.1f} after, {os.cpu_count()} cores")
    print(f"  {'tree':44s} {'wall ms':>8s} {'CPU ms':>8s}  (medians per frame; CPU of the thread)")
    med = {}
    for label, root in roots.items():
        med[label] = {k: float(np.median(v)) * 1e3 for k, v in got[label].items()}
        name = f"{label} ({args.baseline if label == 'baseline' else root})"
        print(f"  {name:44s} {med[label]['wall']:8.1f} {med[label]['cpu']:8.1f}")
    print(f"  baseline / ours: {med['baseline']['wall'] / med['ours']['wall']:.2f}x on wall time, "
          f"{med['baseline']['cpu'] / med['ours']['cpu']:.2f}x on CPU time")
    # The same scene, one frame after the other: the ratio of each pair moves less with the load.
    paired = {k: np.median(np.divide(got["baseline"][k], got["ours"][k])) for k in ("wall", "cpu")}
    print(f"  median of the per-frame ratios (the same scene, back to back): {paired['wall']:.2f}x on wall time, "
          f"{paired['cpu']:.2f}x on CPU time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
