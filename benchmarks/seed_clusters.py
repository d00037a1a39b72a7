"""Percept clusters per scenario seed: the clustering core online in scenario order, ARI per modality.

    python benchmarks/seed_clusters.py --seeds 110 111 --features-cache DIR

Each seed's features come from ``experiments.paper.cached_features`` in ``--features-cache`` (the
same files as ``groundling experiment --features-cache DIR``; rendered and perceived when absent).
The situations go through ``ClusteringEngine`` with its defaults one at a time, in scenario order;
printed per seed and modality: the adjusted Rand index of the first (largest) object's percept
(shape, colour) or the action's against the true concepts, noise counted as one cluster per
percept, and the number of clusters. A cheap check of the percepts (one pass, no grounding),
not the experiment's figures (10 orderings, mappings and accuracy).
"""
from __future__ import annotations

import argparse

import numpy as np
from sklearn.metrics import adjusted_rand_score

from experiments.paper import cached_features
from services.clustering.engine import MODALITIES, ClusteringEngine
from services.simulator.scenario import Scenario


def seed_clusters(seed: int, cache_dir) -> dict[str, tuple[float, int]]:
    """Per modality ``(ARI, clusters)`` after the 125 situations of ``seed`` in scenario order."""
    scenario = Scenario(seed)
    features = cached_features(scenario, cache_dir)
    engine = ClusteringEngine()
    first_object, truth = [], []
    for sit, feat in zip(scenario, features):
        engine.add_situation(sit.situation, feat.objects or None, feat.action)
        rec = engine.situations[-1]
        first_object.append(rec.shape[0] if rec.shape else -1)
        truth.append((sit.shape, sit.color, sit.action))
    first_object, truth = np.array(first_object), np.array(truth)
    out = {}
    for k, m in enumerate(MODALITIES):
        labels = engine.labels(m)
        ids = labels if m == "action" else np.where(first_object >= 0, labels[np.maximum(first_object, 0)], -1)
        noise = ids < 0
        scored = ids.copy()
        scored[noise] = ids.max(initial=0) + 1 + np.arange(noise.sum())
        out[m] = (float(adjusted_rand_score(truth[:, k], scored)), len(np.unique(ids[~noise])))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", required=True)
    ap.add_argument("--features-cache", required=True)
    args = ap.parse_args()
    print("| seed | " + " | ".join(f"{m} ARI (clusters)" for m in MODALITIES) + " |")
    print("| --- |" + " --- |" * len(MODALITIES))
    for seed in args.seeds:
        r = seed_clusters(seed, args.features_cache)
        print(f"| {seed} | " + " | ".join(f"{r[m][0]:.3f} ({r[m][1]})" for m in MODALITIES) + " |", flush=True)


if __name__ == "__main__":
    main()
