"""One stray situation must not unteach the robot: after the simulator's 125 situations, a single
action or object far from everything (no utterance) changes no word's mapping and relabels at most
5 earlier situations, because outliers are left out of the embedding's fit
(``services/clustering/refit.py``, ``isolated``)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from services.actions.features import extract
from services.clustering.engine import ClusteringEngine, default_configs
from services.grounding.engine import CrossSituationalLearner

CHANNELS = ("torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing")


def sin_action() -> np.ndarray:
    """Every joint swinging at once: channel i is sin((i + 1) t), 200 samples."""
    t = np.linspace(0.0, 10.0, 200)
    return extract(t, {c: np.sin((i + 1) * t) for i, c in enumerate(CHANNELS)}).vector


def learned(scenario, features, **overrides):
    """Clustering and grounding after the 125 situations in scenario order, pickled (a fresh copy
    per stray)."""
    clustering, learner = ClusteringEngine(default_configs(**overrides)), CrossSituationalLearner()
    for sit, feat in zip(scenario, features):
        result = clustering.add_situation(sit.situation, feat.objects or None, feat.action)
        for sid, plist in result.relabeled.items():
            learner.relabel(sid, plist)
        learner.partial_fit(sit.situation, result.percepts, text=sit.text)
    return pickle.dumps((clustering, learner))


def with_stray(state: bytes, objects, action):
    clustering, learner = pickle.loads(state)
    before = {w: v["percept"] for w, v in learner.mappings()["words"].items()}
    result = clustering.add_situation("stray", objects, action)
    for sid, plist in result.relabeled.items():
        learner.relabel(sid, plist)
    after = {w: v["percept"] for w, v in learner.mappings()["words"].items()}
    return len(result.relabeled), sorted(w for w in set(before) | set(after) if before.get(w) != after.get(w))


def strays(features):
    shape, color, _ = features[0].objects[0]
    return {
        "sin action": (None, sin_action()),
        "extent 1e30": ([(shape, color, np.full(3, 1e30, np.float32))], None),
        "vector 3e38": (None, np.full(30, 3e38, np.float32)),
    }


@pytest.fixture(scope="module")
def robust(scenario_features):
    return learned(*scenario_features)


@pytest.mark.parametrize("stray", ["sin action", "extent 1e30", "vector 3e38"])
def test_one_stray_situation_changes_no_mapping(scenario_features, robust, stray):
    relabeled, changed = with_stray(robust, *strays(scenario_features[1])[stray])
    assert changed == [] and relabeled <= 5, (relabeled, changed)


@pytest.mark.parametrize("stray", ["extent 1e30", "vector 3e38"])
def test_without_the_outlier_rule_a_stray_unteaches(scenario_features, stray):
    """The cases above are real ones: fitted with the stray, the embedding moves for everyone.
    (The sin action does not, rule or not: the action's scale is a root mean square.)"""
    relabeled, changed = with_stray(learned(*scenario_features, outlier_factor=0.0),
                                    *strays(scenario_features[1])[stray])
    assert relabeled > 5 and changed
