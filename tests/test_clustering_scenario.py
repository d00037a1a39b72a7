"""Clustering on the simulated robot's real output: the paper's 125 situations rendered as RGB-D
frames through the perception pipeline, the teleoperated joint streams through the actions core
(``experiments.features.extract_features``), then the clustering core with its defaults, online.

The extracted features are cached in pytest's cache directory under a name that follows the code
(``experiments.features.cached_features``; rendering costs about a second a frame on the shared machine).
"""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from conftest import assert_ids_stable_once_settled, noise_as_singletons
from services.clustering.engine import MODALITIES, ClusteringEngine

def cluster_online(scenario, features):
    """Feed the situations in scenario order; per situation the store index of its first object
    (perception lists the largest first), the truth, the number of relabeled earlier situations
    and, per modality, each situation's percept ID as it stood after every run."""
    engine = ClusteringEngine()
    first_object, truth, relabeled = [], [], []
    history = {m: [] for m in MODALITIES}
    for sit, feat in zip(scenario, features):
        r = engine.add_situation(sit.situation, feat.objects or None, feat.action)
        rec = engine.situations[-1]
        first_object.append(rec.shape[0] if rec.shape else -1)
        truth.append((sit.shape, sit.color, sit.action))
        relabeled.append(len(r.relabeled))
        for m in MODALITIES:
            history[m].append(per_situation(engine, np.array(first_object), m))
    return engine, np.array(first_object), np.array(truth), relabeled, history


def per_situation(engine, first_object, modality):
    """Each situation's percept ID of ``modality`` (its first object's for shape and colour; -1 none)."""
    labels = engine.labels(modality)
    return labels.copy() if modality == "action" else np.where(first_object >= 0, labels[first_object], -1)


@pytest.fixture(scope="module")
def clustered(scenario_features):
    return cluster_online(*scenario_features)


def ari_of(engine, first_object, truth, modality):

    return adjusted_rand_score(truth[:, MODALITIES.index(modality)],
                               noise_as_singletons(per_situation(engine, first_object, modality)))


# Measured on this output (docs/clustering.md): the VFH of a box, book or toy car changes with the
# side it shows, so the shape modality leans on the table-frame size; a mug's handle, seen in some
# frames and hidden in others, would make two cup sizes, so perception leaves thin parts out of
# the horizontal sides (services/perception/table_size.py).
@pytest.mark.parametrize("modality", ["shape", "color", "action"])
def test_clusters_match_the_true_percepts(clustered, modality):
    engine, first_object, truth, relabeled, _ = clustered
    score = ari_of(engine, first_object, truth, modality)
    info = engine.modalities[modality].fit_info
    print(f"{modality}: ARI {score:.3f} on the simulator's 125 situations (eps {info.eps:.3f}, {info.reason}, "
          f"min_samples {info.min_samples}, dim {info.dimension}); relabeled earlier situations: "
          f"total {sum(relabeled)}, max {max(relabeled)} per run")
    assert score >= 0.95


# Without tenure-weighted overlaps (identities.py), two action IDs changed percept here: one that
# named "lift up" went to "move" at situation 37, one went to "pull" at situation 91.
@pytest.mark.parametrize("modality", MODALITIES)
def test_ids_stay_with_their_percept_once_settled(clustered, modality):
    """No ID names another true percept once it has named one for 10 situations (the rule of
    ``test_clustering_accuracy.test_ids_stable_once_settled``, here on the simulator's output)."""

    _, _, truth, _, history = clustered
    assert_ids_stable_once_settled(history[modality], truth[:, MODALITIES.index(modality)], modality)


def test_every_action_percept_is_clustered(clustered):
    engine, *_ = clustered
    assert (engine.labels("action") >= 0).mean() >= 0.98
