"""Object sizes in the table's frame per shape over scenario seeds: the footprint rule against thin parts dropped.

    python benchmarks/footprint_seeds.py --seeds 0 1 2 3 4 7 11 --cache /tmp/footprint-clouds

Each seed's 125 frames are rendered and perceived once (as ``experiments.features.perceive`` does);
the grid points and the table plane of every object that the pipeline measures are stored in
``--cache`` (one pickle per seed, a few MB), so that size rules can be compared on them without
rendering again. Printed: per shape, the long and short sides (median [min, max], cm; the largest
object of each frame) with thin parts dropped (``thin_part_mask``), with the footprint rule
(``table_size``), the longest cup against the shortest toy car, and the CPU time of both rules.
"""
from __future__ import annotations

import argparse
import pickle
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from services.perception import pipeline as pipeline_module
from services.perception.table_size import min_area_rectangle, plane_basis, table_size, thin_part_mask


def clouds(seed: int, cache: Path) -> list[dict]:
    """Per situation of ``seed``: its shape and the (points, plane) of each object, from ``cache`` or rendered."""
    path = cache / f"clouds-seed{seed}.pkl"
    if path.exists():
        return pickle.loads(path.read_bytes())
    from experiments.features import _perception_pipeline, perceive
    from services.simulator.scenario import Scenario

    measured, original = [], pipeline_module.table_size

    def record(points, plane, *args, **kwargs):
        measured.append((np.asarray(points, np.float32).copy(), np.asarray(plane, np.float64).copy()))
        return original(points, plane, *args, **kwargs)

    out = []
    pipeline_module.table_size = record
    try:
        for sit in Scenario(seed):
            measured.clear()
            perceive(_perception_pipeline(), sit, sit.frame())
            out.append({"situation": sit.situation, "shape": sit.shape, "objects": list(measured)})
    finally:
        pipeline_module.table_size = original
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(out))
    return out


def thin_dropped(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """(long, short) with every thin point dropped (unless the object is mostly thin)."""
    p = np.asarray(points, np.float64)
    body = ~thin_part_mask(p)
    p = p[body] if body.mean() >= 0.5 else p
    return min_area_rectangle(p @ plane_basis(plane[:3]).T)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4, 7, 11])
    ap.add_argument("--cache", type=Path, default=Path("/tmp/footprint-clouds"))
    args = ap.parse_args()
    sizes: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for seed in args.seeds:
        for sit in clouds(seed, args.cache):
            if not sit["objects"]:
                continue
            points, plane = max(sit["objects"], key=lambda o: len(o[0]))
            sizes[sit["shape"]]["thin dropped"].append(thin_dropped(points, plane))
            sizes[sit["shape"]]["footprint"].append(table_size(points, plane)[:2])
            sizes[sit["shape"]]["every point"].append(table_size(points, plane, ignore_thin_parts=False)[:2])

    def cell(values, side):
        v = np.asarray(values)[:, side] * 100
        return f"{np.median(v):.1f} [{v.min():.1f}, {v.max():.1f}]"

    print(f"seeds {args.seeds}; cm, median [min, max]")
    print("| shape | long, thin parts dropped | long, footprint | short, thin parts dropped | short, footprint |")
    print("| --- | --- | --- | --- | --- |")
    for shape, by_rule in sorted(sizes.items()):
        print(f"| {shape} | {cell(by_rule['thin dropped'], 0)} | {cell(by_rule['footprint'], 0)} | "
              f"{cell(by_rule['thin dropped'], 1)} | {cell(by_rule['footprint'], 1)} |")
    # CPU time per object of both rules side by side (the first seed's largest objects, three rounds).
    objects = [max(sit["objects"], key=lambda o: len(o[0])) for sit in clouds(args.seeds[0], args.cache) if sit["objects"]]
    thin_t, footprint_t = [], []
    for _ in range(3):
        for points, plane in objects:
            t0 = time.process_time()
            thin_dropped(points, plane)
            t1 = time.process_time()
            table_size(points, plane)
            footprint_t.append(time.process_time() - t1)
            thin_t.append(t1 - t0)
    print(f"CPU ms per object (median, seed {args.seeds[0]}): thin dropped {np.median(thin_t) * 1e3:.1f}, "
          f"footprint {np.median(footprint_t) * 1e3:.1f} (the height included)")
    for rule in ("thin dropped", "footprint"):
        car = np.asarray(sizes["toy car"][rule])[:, 0]
        cup = np.asarray(sizes["cup"][rule])[:, 0]
        every = np.asarray(sizes["toy car"]["every point"])[:, 0]
        print(f"{rule}: shortest toy car {car.min() * 100:.1f} cm (under 16 cm: {np.sum(car < 0.16)}, of them "
              f"under 16 cm with every point: {np.sum((car < 0.16) & (every < 0.16))}); longest cup "
              f"{cup.max() * 100:.1f} cm (over 9.5 cm: {np.sum(cup > 0.095)}); of {len(car)} cars, {len(cup)} cups")


if __name__ == "__main__":
    main()
