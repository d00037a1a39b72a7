"""What exact restarts cost the clustering stage: the per-situation saving and the restart itself.

Same synthetic stores as ``bench_clustering.py`` (one object and one action per situation, ``n``
stored percepts per modality, incremental strategy). Per size:

* ``published ms``: ``mark_published``, the record written after every run (40 bytes in place);
* ``pickle ms``: the worker's share of a snapshot (``write_snapshot(wait=False)``: pickling it and
  ``ids.npz`` for the writer thread), taken after each run with a refit and every
  ``checkpoint_every`` (100) runs otherwise;
* ``write ms`` / ``MB``: the writer thread's share (both files written, fsynced, renamed);
* ``restart s``: ``ClusteringState.load`` of the log of ``n`` situations plus the snapshot, with no
  situation to replay (a clean stop) and with ``--replay`` situations logged after the snapshot
  (a kill -9 just before the next snapshot was due: the worst case).

    .venv/bin/python benchmarks/bench_clustering_restart.py [--sizes 1000 10000] [--replay 99]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np

from bench_clustering import filled_engine, make_data
from common.runtime import HelpFormatter
from services.clustering.engine import ClusteringEngine, default_configs
from services.clustering.state import LOG_NAME, ClusteringState, _pack


def write_log(path: Path, shapes, colors, actions, n: int) -> None:
    """The situations log of the first n situations (one write, no fsync per record: setup only)."""
    with open(path / LOG_NAME, "wb") as f:
        for i in range(n):
            f.write(msgpack.packb({"situation": f"s{i}", "shapes": _pack(shapes[i:i + 1]),
                                   "colors": _pack(colors[i:i + 1]), "action": _pack(actions[i:i + 1])},
                                  use_bin_type=True))


def timed_load(directory: Path) -> float:
    engine = ClusteringEngine(default_configs())
    t0 = time.perf_counter()
    ClusteringState(directory).load(engine)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000], help="stored percepts per modality")
    parser.add_argument("--replay", type=int, default=99, help="situations logged after the snapshot")
    parser.add_argument("--seed", type=int, default=0, help="seed of the synthetic data")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"{'stored':>8} {'published ms':>13} {'pickle ms':>10} {'write ms':>9} {'MB':>6} {'restart s':>10} "
          f"{'restart + replay s':>19}")
    for n in args.sizes:
        shapes, colors, actions = make_data(n + args.replay, rng)
        engine, _ = filled_engine("incremental", shapes, colors, actions, n)
        root = Path(tempfile.mkdtemp(prefix="bench-restart-"))
        try:
            write_log(root, shapes, colors, actions, n)
            state = ClusteringState(root)
            t0 = time.perf_counter()
            state.mark_published(engine)
            published_t = time.perf_counter() - t0
            t0 = time.perf_counter()
            state.write_snapshot(engine, wait=False)
            pickle_t = time.perf_counter() - t0
            state.flush()
            write_t = time.perf_counter() - t0 - pickle_t
            size = (root / "engine.pickle").stat().st_size / 1e6
            clean = timed_load(root)
            # The same snapshot, with --replay more situations logged (and run) after it.
            for i in range(n, n + args.replay):
                engine.add_situation(f"s{i}", [(shapes[i], colors[i])], actions[i])
            write_log(root, shapes, colors, actions, n + args.replay)
            state.mark_published(engine)
            replayed = timed_load(root)
        finally:
            shutil.rmtree(root)
        print(f"{n:>8} {published_t * 1e3:>13.2f} {pickle_t * 1e3:>10.1f} {write_t * 1e3:>9.1f} {size:>6.1f} "
              f"{clean:>10.2f} {replayed:>19.2f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
