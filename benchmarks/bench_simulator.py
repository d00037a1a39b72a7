"""The simulated camera: time per rendered frame, against the bare ray cast it is built on.

For N scenes of the paper's scenario (seed 0): the median time of

- ``raycast``: one ``RaycastingScene.cast_rays`` of the frame's 307,200 camera rays on the
  scene's meshes (the floor of what any ray-cast renderer pays; the baseline);
- ``render``: the whole :func:`services.simulator.render.render` (scene building, camera rays,
  the projector-shadow cast, the sensor model, shading);
- ``render+encode``: the frame as the contract's PointCloud, msgpack-encoded, ready to publish.

Run: ``.venv/bin/python benchmarks/bench_simulator.py [--frames 20]``.
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import open3d as o3d

from common.runtime import HelpFormatter
from common.messages import encode
from services.simulator import render
from services.simulator.scenario import Scenario


def bare_raycast(scene) -> float:
    raycaster = o3d.t.geometry.RaycastingScene()
    for mesh, _, _ in render._environment(scene):
        raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    for part in render._placed_parts(scene):
        raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(part.mesh))
    optical, directions = render._rays(scene)
    rays = o3d.core.Tensor(np.hstack([np.broadcast_to(scene.camera.position, directions.shape), directions])
                           .astype(np.float32))
    t = time.perf_counter()
    raycaster.cast_rays(rays)
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="scenes rendered")
    args = parser.parse_args()
    scenario = Scenario(0)
    times = {"raycast": [], "render": [], "render+encode": []}
    render.render(scenario[0].scene)  # warm up Open3D
    for i in range(args.frames):
        sit = scenario[i]
        times["raycast"].append(bare_raycast(sit.scene))
        t = time.perf_counter()
        frame = sit.frame()
        times["render"].append(time.perf_counter() - t)
        t = time.perf_counter()
        frame = sit.frame()
        payload = encode(sit.cloud_message(frame))
        times["render+encode"].append(time.perf_counter() - t)
    base = statistics.median(times["raycast"])
    print(f"{args.frames} frames of 640x480 (payload {len(payload) / 1e6:.1f} MB)")
    print(f"{'step':<16}{'median ms':>10}{'ratio':>8}")
    for k, v in times.items():
        m = statistics.median(v)
        print(f"{k:<16}{1000 * m:>10.1f}{m / base:>8.2f}")


if __name__ == "__main__":
    main()
