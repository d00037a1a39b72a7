"""Time per situation of the grounding engine (update + regrounding) against the naive recompute.

Synthetic stream: 500 percepts; 4,500 referential words (9 synonyms per percept) and 500 function
words (Zipf-distributed), 5,000 words in all. Each situation shows 3 percepts and says one synonym
of each plus 3 function words. The learner is first filled with N situations (N = 1k, 10k, 100k),
then each of R further situations is timed:

- ``refined``: the engine's default mode, ``partial_fit`` then ``ground()`` (the selection the
  mappings are read from);
- ``paper``: the engine's paper mode, same calls;
- ``naive``: the paper's procedure recomputed from all counts after every situation, written as
  the plain loop (sort every word-percept pair, walk the list once per round).

Also the time to build the ``mappings()`` dict once (5,000 entries), reported apart.

Run: ``.venv/bin/python benchmarks/bench_grounding.py`` (about 4 minutes on 2 cores);
``--sizes 1000 10000`` for a shorter run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from common.runtime import HelpFormatter
from services.grounding.engine import CrossSituationalLearner
from services.grounding.selection import exclusive_rounds_reference

N_PERCEPTS = 500
SYNONYMS = 9
N_FUNCTION = 500


class Stream:
    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        ranks = np.arange(1, N_FUNCTION + 1)
        self.zipf = (1 / ranks) / (1 / ranks).sum()

    def situation(self) -> tuple[list[str], list[str]]:
        ps = self.rng.choice(N_PERCEPTS, size=3, replace=False)
        words = [f"w{p}_{self.rng.integers(SYNONYMS)}" for p in ps]
        words += [f"f{f}" for f in self.rng.choice(N_FUNCTION, size=3, p=self.zipf)]
        order = self.rng.permutation(len(words))
        return [words[i] for i in order], [f"p:{p}" for p in ps]


def naive_paper_grounding(wo: np.ndarray, po: np.ndarray, wp: np.ndarray,
                          aux_factor: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """The paper's selection recomputed from all counts, as a plain loop over sorted pairs."""
    aux = wo > aux_factor * po.max()
    pairs = [(-wp[w, p], w, p) for w in range(wp.shape[0]) if not aux[w]
             for p in np.flatnonzero(wp[w])]
    pairs.sort()
    w2p, _ = exclusive_rounds_reference([w for _, w, _ in pairs], [p for _, _, p in pairs],
                                        wp.shape[0], wp.shape[1])
    by_percept = sorted((-wp[w, p] / po[p], p, w) for _, w, p in pairs)
    p2w, _ = exclusive_rounds_reference([p for _, p, _ in by_percept],
                                        [w for _, _, w in by_percept],
                                        wp.shape[1], wp.shape[0], max_rounds=1)
    return w2p, p2w


def fill(mode: str, n: int, seed: int = 0) -> tuple[CrossSituationalLearner, Stream]:
    stream = Stream(seed)
    learner = CrossSituationalLearner(mode)
    for i in range(n):
        words, percepts = stream.situation()
        learner.partial_fit(f"s{i}", percepts, tokens=words)
    return learner, stream


def time_engine(learner: CrossSituationalLearner, stream: Stream, reps: int
                ) -> tuple[list[float], list[float]]:
    """Wall-clock and CPU seconds of each timed situation."""
    learner.ground()
    wall, cpu = [], []
    for r in range(reps):
        words, percepts = stream.situation()
        t, c = time.perf_counter(), time.process_time()
        learner.partial_fit(f"t{r}", percepts, tokens=words)
        learner.ground()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return wall, cpu


def time_naive(learner: CrossSituationalLearner, stream: Stream, reps: int
               ) -> tuple[list[float], list[float]]:
    """Counts kept by the (paper-mode) learner; the grounding recomputed naively each time."""
    wall, cpu = [], []
    for r in range(reps):
        words, percepts = stream.situation()
        t, c = time.perf_counter(), time.process_time()
        learner.partial_fit(f"n{r}", percepts, tokens=words)
        counts = learner.counts
        nw, npc = len(counts.units), len(counts.percepts)
        naive_paper_grounding(counts.wo[:nw], counts.po[:npc], counts.wp[:nw, :npc])
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000], help="situations learned before the timed ones")
    ap.add_argument("--reps", type=int, default=50, help="timed situations per size (engine)")
    ap.add_argument("--naive-reps", type=int, default=5, help="timed situations per size (naive)")
    args = ap.parse_args()
    print("median ms per situation (partial_fit + regrounding); wall-clock, and CPU time of this "
          "process in brackets (the machine may be shared)")
    print(f"{'situations':>10} {'words':>6} {'refined':>16} {'paper':>16} {'naive':>18} "
          f"{'naive/refined':>13} {'naive/paper':>11} {'mappings()':>10}")
    for n in args.sizes:
        t0 = time.perf_counter()
        refined, rs = fill("refined", n)
        paper, ps = fill("paper", n)
        fill_s = time.perf_counter() - t0
        reps = args.reps if n < 100000 else max(args.reps // 3, 5)
        med = lambda xs: statistics.median(xs) * 1000  # noqa: E731
        rw, rc = map(med, time_engine(refined, rs, reps))
        pw, pc = map(med, time_engine(paper, ps, max(reps // 3, 3)))
        nw_, nc = map(med, time_naive(paper, ps, args.naive_reps))
        t = time.perf_counter()
        refined.mappings()
        t_map = (time.perf_counter() - t) * 1000
        print(f"{n:>10} {len(refined.counts.units):>6} {rw:>7.2f} [{rc:>6.2f}] {pw:>7.1f} [{pc:>6.1f}] "
              f"{nw_:>8.0f} [{nc:>7.0f}] {nc / rc:>13.0f} {nc / pc:>11.1f} {t_map:>10.1f}"
              f"   (fill {fill_s:.0f} s; {reps} reps refined, {args.naive_reps} naive)", flush=True)


if __name__ == "__main__":
    main()
