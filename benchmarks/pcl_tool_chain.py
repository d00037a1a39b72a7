"""PCL 1.13's command-line tools doing our perception's work on a mOSD scene (the reference chain
of :mod:`bench_perception`): plane, Euclidean clusters, normals and VFH per cluster, each tool's own
compute time, wall time and CPU time.
"""

from __future__ import annotations

import re
import resource
import subprocess
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from perception_frames import DATA
from services.perception.pcd import PcdCloud, write_pcd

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


