"""Benchmark: compute_vfh per object vs PCL 1.13's pcl_vfh_estimation on the same objects.

The objects are the labelled objects of mOSD learn scenes (``../shared/data/mosd-learn``), at full
resolution, with normals estimated once (Open3D, k = 20) and written with the points, so that both
sides get the same input. Printed per variant: the median time per object, the median time per
1000 points, and the ratio to the PCL tool.

Two PCL figures are printed: the tool's wall time (process start, PCD load, compute, PCD save; what
a pipeline calling the tool would pay) and the compute time the tool reports itself ("Computing
[done, X ms"), which is the fair figure for the algorithm alone.

    .venv/bin/python benchmarks/bench_vfh.py [--scenes 0 5 10 ...] [--repeats 7] [--voxel 0.005]
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common.runtime import HelpFormatter  # noqa: E402
from services.perception.normals import estimate_normals  # noqa: E402
from services.perception.pcd import PcdCloud, read_pcd, write_pcd  # noqa: E402
from services.perception.vfh import compute_vfh  # noqa: E402

DATA = REPO.parent / "shared" / "data" / "mosd-learn"
# The tool prints "[done, X ms" on stdout after loading, computing and saving ("Computing" itself
# goes to stderr): the second figure is the compute time.
_TOOL_MS = re.compile(r"\[done, ([0-9.eE+-]+) ms")


def objects(scenes, voxel: float | None):
    out = []
    for s in scenes:
        cloud = read_pcd(DATA / f"learn{s}.pcd")
        label = cloud.fields["label"] // 10
        valid = np.isfinite(cloud.points).all(axis=1)
        for obj in np.unique(label[label >= 2]):
            pts = cloud.points[valid & (label == obj)]
            if voxel:
                import open3d as o3d

                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
                pts = np.asarray(pc.voxel_down_sample(voxel).points, dtype=np.float32)
            nrm = estimate_normals(pts, (0, 0, 0))
            ok = np.isfinite(nrm).all(axis=1)
            out.append((f"learn{s}/{obj}", pts[ok], nrm[ok]))
    return out


def time_python(points, normals, pcl_compat: bool, repeats: int) -> float:
    compute_vfh(points, normals, pcl_compat=pcl_compat)  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        compute_vfh(points, normals, pcl_compat=pcl_compat)
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def time_tool(tool: str, points, normals, tmp: Path, repeats: int) -> tuple[float, float, np.ndarray]:
    src, dst = tmp / "o.pcd", tmp / "v.pcd"
    write_pcd(src, PcdCloud(points=points, normals=normals), "binary")
    wall, own = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = subprocess.run([tool, str(src), str(dst)], capture_output=True, text=True, check=True)
        wall.append(time.perf_counter() - t0)
        done = _TOOL_MS.findall(res.stdout)
        if len(done) >= 2:
            own.append(float(done[1]) / 1e3)
    return float(np.median(wall)), float(np.median(own)) if own else float("nan"), read_pcd(dst).fields["vfh"][0]


def main() -> int:
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, nargs="+", default=list(range(0, 45, 4)), help="mOSD learn scene numbers")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs per object (median)")
    ap.add_argument("--tool-repeats", type=int, default=3, help="runs of PCL's tool per object (median)")
    ap.add_argument("--voxel", type=float, default=None, help="voxel-downsample each object first (metres)")
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"no data: {DATA} is absent", file=sys.stderr)
        return 2
    tool = shutil.which("pcl_vfh_estimation")
    objs = objects(args.scenes, args.voxel)
    sizes = np.array([len(p) for _, p, _ in objs])
    print(f"{len(objs)} objects from {len(args.scenes)} mOSD scenes, {sizes.min()}-{sizes.max()} points "
          f"(median {int(np.median(sizes))}){', voxel %g m' % args.voxel if args.voxel else ''}")
    rows = {"compute_vfh (published)": [], "compute_vfh (pcl_compat)": [],
            "pcl_vfh_estimation wall (incl. process start, I/O)": [],
            "pcl_vfh_estimation own compute time": []}
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for name, p, n in objs:
            rows["compute_vfh (published)"].append(time_python(p, n, False, args.repeats))
            rows["compute_vfh (pcl_compat)"].append(time_python(p, n, True, args.repeats))
            if tool:
                wall, own, ref = time_tool(tool, p, n, Path(tmp), args.tool_repeats)
                worst = max(worst, float(np.abs(compute_vfh(p, n, pcl_compat=True) - ref).max()))
                rows["pcl_vfh_estimation wall (incl. process start, I/O)"].append(wall)
                rows["pcl_vfh_estimation own compute time"].append(own)
    base_key = "pcl_vfh_estimation own compute time"
    base = np.median(rows[base_key]) if rows[base_key] else float("nan")
    print(f"{'variant':52s} {'median ms/object':>17s} {'ms/1000 pts':>12s} {'vs PCL compute':>15s}")
    for key, ts in rows.items():
        if not ts:
            print(f"{key:52s} {'(tool not installed)':>17s}")
            continue
        ts = np.asarray(ts)
        per_k = np.median(ts / sizes * 1000) * 1e3
        print(f"{key:52s} {np.median(ts) * 1e3:17.2f} {per_k:12.3f} {np.median(ts) / base:14.2f}x")
    if tool:
        print(f"pcl_compat vs pcl_vfh_estimation on these objects: max abs difference per bin {worst:.3g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
