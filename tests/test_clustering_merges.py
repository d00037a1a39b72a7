"""A merge made by inserting percepts into a model fitted on fewer waits for a refit of the store.

Seed 0's three-object scenes in scenario order, the action modality with the service's settings
(refits beside the worker from 160 percepts): the refit of 199 percepts, caught up by insertion to
249, joined "pull" and "lift up", which every refit of the store itself (159 to 275 percepts)
keeps apart.
"""

import numpy as np
import pytest
from sklearn.metrics import adjusted_rand_score

from services.actions.features import extract as extract_action
from services.clustering.engine import ClusteringEngine
from services.clustering.modality import ModalityClusterer
from services.clustering.node import service_configs
from services.simulator.scenario import Scenario


@pytest.fixture(scope="module")
def actions():
    situations = list(Scenario(0, objects=3, count=275))
    feats = [np.asarray(extract_action(s.trajectory.t, s.trajectory.channels, s.trajectory.subaction,
                                       use_marks=True).vector, np.float32) for s in situations]
    return feats, [s.action for s in situations]


def test_insertion_does_not_join_actions_a_refit_keeps_apart(actions):
    feats, truth = actions
    engine = ClusteringEngine(service_configs())
    worst = 1.0
    for i, x in enumerate(feats):
        engine.add_situation(f"s{i}", action=x)
        if i >= 30:
            worst = min(worst, adjusted_rand_score(truth[:i + 1], engine.modalities["action"].ids))
    assert engine.modalities["action"].fit_info.n > 160  # the model was refitted beside the worker
    assert worst == pytest.approx(1.0)


def test_a_held_merge_keeps_the_earlier_ids_until_the_refit(actions):
    feats, truth = actions
    config = service_configs()["action"]
    mod = ModalityClusterer(config)
    held = 0
    for i, x in enumerate(feats):
        mod.add(x[None, :])
        before = mod.ids.copy()
        pending = mod._pending
        changed = mod.update()
        if mod._pending is not None and mod._pending is not pending and mod._pending.swap_at == mod.n + 1:
            held += 1
            assert len(changed) == 0 and np.array_equal(mod.ids[:len(before)], before)
    assert held >= 1
