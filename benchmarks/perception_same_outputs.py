"""Do two code trees perceive the same? Every output of the perception core, compared bit for bit.

Each tree's :class:`PerceptionPipeline` (a fresh one per frame, a cold frame as in the service)
runs in its own process on the same frames: the 45 mOSD learn scenes (``../shared/data/mosd-learn``)
and frames of the simulated scenario (seed 0, every 4th situation by default, rendered once and
cached). Compared per frame: the plane, the number of objects and, per object, its point indices
(the segment labels), centroid, extent, point count, VFH and colour histogram. Exit 0 when all are
equal to the last bit; otherwise each difference is printed with its largest absolute size.

    python benchmarks/perception_same_outputs.py --baseline REV [--scenes 0 1 ...] [--sim-every 4]
        [--cache DIR]

``--baseline REV`` is a git revision (exported with ``git archive``) or a directory holding a
checkout. The tree compared with it is this file's repository (``--ours DIR`` for another).
"""

from __future__ import annotations

import argparse
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from revision_tree import export_tree

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "mosd-learn"
FIELDS = ("indices", "centroid", "extent", "n_points", "shape", "color")


def render_sim_frames(every: int, cache: Path) -> Path:
    """The simulated scenario's frames (seed 0, situations 0, every, 2 every, ...) as PointCloud
    fields, rendered once into ``cache``; returns the file."""
    path = cache / f"sim0-every{every}.pkl"
    if path.exists():
        return path
    sys.path.insert(0, str(REPO))
    from common.messages import PointCloud, decode, encode
    from services.simulator.scenario import Scenario

    scenario, frames = Scenario(0), {}
    for index in range(0, len(scenario), every):
        sit = scenario[index]
        cloud = decode(PointCloud, encode(sit.cloud_message(sit.frame())))
        frames[f"sim0-{index:03d}"] = (cloud.points, cloud.colors, cloud.width, cloud.height,
                                       np.asarray(cloud.viewpoint, dtype=np.float64))
    cache.mkdir(parents=True, exist_ok=True)
    path.write_bytes(pickle.dumps(frames, protocol=pickle.HIGHEST_PROTOCOL))
    return path


def dump(scenes: list[int], sim_file: Path | None, out: Path) -> None:
    """Perceive every frame with the ``services`` on ``sys.path`` (the tree under test)."""
    from threadpoolctl import threadpool_limits

    from services.perception.pcd import read_pcd
    from services.perception.pipeline import PerceptionPipeline

    frames = {}
    for s in scenes:
        c = read_pcd(DATA / f"learn{s}.pcd")
        frames[f"learn{s}"] = (c.points, c.colors, c.width, c.height, c.origin)
    if sim_file is not None:
        frames.update(pickle.loads(sim_file.read_bytes()))
    got = {}
    with threadpool_limits(limits=1, user_api="blas"):
        for name, (points, colors, width, height, viewpoint) in frames.items():
            r = PerceptionPipeline().process(points, colors, width, height, viewpoint)
            got[name] = (None if r.plane is None else np.asarray(r.plane),
                         [{f: np.asarray(getattr(o, f)) for f in FIELDS} for o in r.objects])
    out.write_bytes(pickle.dumps(got, protocol=pickle.HIGHEST_PROTOCOL))


def run_tree(root: Path, scenes: list[int], sim_file: Path | None, out: Path) -> dict:
    """:func:`dump` in a process importing the tree at ``root``; returns its outputs."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--dump", str(out), "--scenes", *map(str, scenes)]
    if sim_file is not None:
        cmd += ["--sim-file", str(sim_file)]
    env = dict(os.environ, PYTHONPATH=str(root))
    subprocess.run(cmd, env=env, cwd=root, check=True)
    return pickle.loads(out.read_bytes())


def _max_abs(a: np.ndarray, b: np.ndarray) -> float:
    if a.shape != b.shape:
        return float("inf")
    return float(np.max(np.abs(a.astype(np.float64) - b.astype(np.float64)), initial=0.0))


def compare(base: dict, ours: dict) -> list[str]:
    """Every difference between two :func:`dump` outputs, one line each (empty: bit for bit)."""
    diffs = []
    for name in base:
        (bp, bo), (op, oo) = base[name], ours[name]
        if (bp is None) != (op is None) or (bp is not None and not np.array_equal(bp, op)):
            diffs.append(f"{name}: plane differs (max {_max_abs(bp, op) if bp is not None and op is not None else 'n/a'})")
        if len(bo) != len(oo):
            diffs.append(f"{name}: {len(bo)} objects in the baseline, {len(oo)} here")
            continue
        for k, (b, o) in enumerate(zip(bo, oo)):
            for f in FIELDS:
                if b[f].shape != o[f].shape or not np.array_equal(b[f], o[f]):
                    if f == "indices":
                        moved = len(np.setxor1d(b[f], o[f]))
                        diffs.append(f"{name} object {k}: indices differ ({moved} points moved of {len(b[f])})")
                    else:
                        diffs.append(f"{name} object {k}: {f} differs by up to {_max_abs(b[f], o[f]):.3g}")
    return diffs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="git revision or directory of the tree to compare with")
    ap.add_argument("--ours", type=Path, default=REPO, help="the tree compared (default: this repository)")
    ap.add_argument("--scenes", type=int, nargs="+", default=list(range(45)), help="mOSD learn scenes")
    ap.add_argument("--sim-every", type=int, default=4, help="every k-th simulated situation (0: none)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "groundling-perception-frames",
                    help="where the rendered simulator frames are kept")
    ap.add_argument("--dump", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--sim-file", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.dump:
        dump(args.scenes, args.sim_file, args.dump)
        return 0
    if not args.baseline:
        ap.error("--baseline is required")
    if not DATA.is_dir():
        print(f"no data: {DATA} is absent", file=sys.stderr)
        return 2
    sim_file = render_sim_frames(args.sim_every, args.cache) if args.sim_every > 0 else None
    with tempfile.TemporaryDirectory() as tmp:
        base_root = Path(args.baseline)
        if not base_root.is_dir():
            base_root = export_tree(args.baseline, Path(tmp) / "baseline")
        base = run_tree(base_root, args.scenes, sim_file, Path(tmp) / "base.pkl")
        ours = run_tree(args.ours, args.scenes, sim_file, Path(tmp) / "ours.pkl")
    diffs = compare(base, ours)
    n_objects = sum(len(o) for _, o in base.values())
    print(f"{len(base)} frames ({len(args.scenes)} mOSD learn scenes, {len(base) - len(args.scenes)} simulated), "
          f"{n_objects} objects in the baseline ({args.baseline}) against {args.ours}")
    for line in diffs:
        print("  " + line)
    print("the same to the last bit: plane, objects, indices, centroid, extent, n_points, VFH, colour"
          if not diffs else f"{len(diffs)} differences")
    return 0 if not diffs else 1


if __name__ == "__main__":
    sys.exit(main())
