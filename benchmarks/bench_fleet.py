"""Grounding a fleet: per-situation cost and state size of the pooled learner with N namespaces.

The same ``--situations`` situations (the simulator's perfect percepts; robot ``k`` plays the
scenarios of seeds ``k``, ``k + N``, ...) are learned by a
:class:`~services.grounding.pooled.PooledLearner` with 1, 20 and 1,000 robots' namespaces, as the
grounding service does it: ``partial_fit`` of the qualified situation (pooled and the robot's own
learner), then a new view of both (what queries read). Beside it, a single
:class:`~services.grounding.engine.CrossSituationalLearner` on the same situations (the
one-robot service's work).

    python benchmarks/bench_fleet.py [--situations 5000] [--robots 1 20 1000]

Prints per N: median and p99 ms per situation, the snapshot's msgpack size (all learners) and
per situation, and the bytes of one robot's ``grounding/updates`` and of the pooled one.
"""

from __future__ import annotations

import argparse
import statistics
import time

import msgpack
import numpy as np

from common.runtime import HelpFormatter
from common.namespaces import qualify
from services.grounding.engine import CrossSituationalLearner
from services.grounding.pooled import PooledLearner
from services.simulator.vocabulary import perfect_percepts, scenario


def situations(n_robots: int, total: int) -> list[tuple[str, str, list[str], str]]:
    """(namespace, situation, percepts, text), robots taking turns."""
    per_robot = -(-total // n_robots)
    plays = []
    for k in range(n_robots):
        mine = []
        j = 0
        while len(mine) < per_robot:
            mine += [(combo, sent) for combo, sent in scenario(k + n_robots * j)]
            j += 1
        plays.append(mine[:per_robot])
    out = []
    for i in range(per_robot):
        for k in range(n_robots):
            if len(out) < total:
                combo, sent = plays[k][i]
                out.append((f"robot{k:04d}", f"sit-{i:05d}", perfect_percepts(combo), sent.text))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--situations", type=int, default=5000, help="situations learned per fleet size")
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 20, 1000], help="fleet sizes (namespaces)")
    args = parser.parse_args(argv)
    print(f"{'robots':>7} {'single ms':>10} {'pooled ms':>10} {'p99':>7} {'ratio':>6} {'state MB':>9} "
          f"{'state B/situation':>18} {'own update B':>13} {'pooled update B':>16}", flush=True)
    for n in args.robots:
        sits = situations(n, args.situations)
        single, pooled = CrossSituationalLearner(), PooledLearner()
        t_single, t_pooled = [], []
        for ns, sid, percepts, text in sits:
            t0 = time.perf_counter()
            single.partial_fit(qualify(ns, sid), percepts, text=text)
            single.view()
            t1 = time.perf_counter()
            pooled.partial_fit(qualify(ns, sid), percepts, text=text)
            pooled.pooled.view()
            for changed in pooled.take_changed():
                pooled.own[changed].view()
            t2 = time.perf_counter()
            t_single.append(t1 - t0)
            t_pooled.append(t2 - t1)
        state = len(msgpack.packb(pooled.get_state(), use_bin_type=True))
        own = len(msgpack.packb(pooled.own[sits[-1][0]].mappings(), use_bin_type=True))
        pooled_update = len(msgpack.packb(pooled.pooled.mappings(), use_bin_type=True))
        ms_s, ms_p = 1e3 * statistics.median(t_single), 1e3 * statistics.median(t_pooled)
        print(f"{n:>7} {ms_s:>10.2f} {ms_p:>10.2f} {1e3 * float(np.percentile(t_pooled, 99)):>7.2f} "
              f"{ms_p / ms_s:>6.2f} {state / 1e6:>9.1f} {state / len(sits):>18.0f} {own:>13} {pooled_update:>16}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
