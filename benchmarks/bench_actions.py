"""The actions stage: time per action, and how segmentation and clustering hold up off the defaults.

1. Time per action of the core (``extract``: split + 6x5 matrix) on simulated teleoperated
   trajectories (the five actions in turn, 50 Hz, 7-19 s each), automatic split against the split
   by the teleoperator's marks (the baseline: no signal processing), median over R actions.
2. Robustness: on N actions per variant (sample rate 30 / 50 / 100 Hz, sensor noise x1 / x2 / x3),
   the share of actions whose automatic split agrees with the marks (same count, every boundary
   within 0.5 s) and the ARI of DBSCAN on the 30-D features of 25 executions per action
   (channel-pooled standard scaling, eps = 2.75 x median 5-NN distance, min_samples = 5: the rule
   of ``tests/test_actions_features.py``), mean over 3 seeds.

Run: ``.venv/bin/python benchmarks/bench_actions.py`` (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from sklearn.cluster import DBSCAN
from sklearn.metrics import adjusted_rand_score
from sklearn.neighbors import NearestNeighbors

from common.runtime import HelpFormatter
from services.actions.features import extract
from services.actions.subactions import boundaries_agree, split_automatic, split_by_marks
from services.simulator.trajectories import ACTIONS, simulate_action


def channel_scaled(X: np.ndarray) -> np.ndarray:
    M = X.reshape(len(X), 6, 5)
    sd = M.reshape(-1, 5).std(axis=0)
    sd[sd == 0] = 1.0
    return (M / sd).reshape(len(X), -1)


def ari(X: np.ndarray, y: np.ndarray) -> float:
    Z = channel_scaled(X)
    kdist = NearestNeighbors(n_neighbors=5).fit(Z).kneighbors(Z)[0][:, -1]
    labels = DBSCAN(eps=2.75 * float(np.median(kdist)), min_samples=5).fit_predict(Z)
    return adjusted_rand_score(y, labels)


def timing(repeats: int) -> None:
    rng = np.random.default_rng(0)
    trs = [simulate_action(ACTIONS[i % 5], rng) for i in range(repeats)]
    rows = []
    for name, use_marks in (("marks (baseline)", True), ("automatic", False)):
        times = []
        for tr in trs:
            t0 = time.perf_counter()
            extract(tr.t, tr.channels, tr.subaction, use_marks=use_marks)
            times.append(time.perf_counter() - t0)
        rows.append((name, statistics.median(times) * 1e3))
    samples = statistics.median(tr.t.size for tr in trs)
    print(f"time per action (median of {repeats}, median {samples:.0f} samples at 50 Hz)")
    base = rows[0][1]
    for name, ms in rows:
        print(f"  {name:<18} {ms:7.2f} ms   x{ms / base:5.2f} vs marks")


def robustness(n: int, seeds: int) -> None:
    print(f"robustness: split agreement over {n} actions, DBSCAN ARI (25 per action, mean of {seeds} seeds)")
    print(f"  {'rate Hz':>7} {'noise':>5} {'agree':>7} {'ARI auto':>9} {'ARI marks':>9}")
    for rate, scale in ((50, 1), (30, 1), (100, 1), (50, 2), (50, 3)):
        rng = np.random.default_rng(1000 + rate + scale)
        ok = 0
        for i in range(n):
            tr = simulate_action(ACTIONS[i % 5], rng, rate_hz=rate, noise_scale=scale)
            ok += boundaries_agree(tr.t, split_automatic(tr.t, tr.channels), split_by_marks(tr.subaction), 0.5)
        aris = {True: [], False: []}
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            trs = [simulate_action(ACTIONS[i % 5], rng, rate_hz=rate, noise_scale=scale) for i in range(125)]
            y = np.arange(125) % 5
            for use_marks in (False, True):
                X = np.array([extract(tr.t, tr.channels, tr.subaction, use_marks=use_marks).vector for tr in trs])
                aris[use_marks].append(ari(X, y))
        print(f"  {rate:>7} {scale:>5} {ok / n:7.3f} {np.mean(aris[False]):9.3f} {np.mean(aris[True]):9.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=200, help="actions timed (median)")
    parser.add_argument("--n", type=int, default=300, help="actions per robustness variant")
    parser.add_argument("--seeds", type=int, default=3, help="seeds the robustness figures are averaged over")
    args = parser.parse_args()
    timing(args.repeats)
    robustness(args.n, args.seeds)


if __name__ == "__main__":
    main()
