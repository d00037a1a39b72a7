"""The Bayesian baseline through the experiment: batch-fitted on each split's learned situations and
tested on the same situations as the proposed framework."""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from experiments.bayes import BayesianGrounder
from experiments.features import SituationFeatures
from experiments.scoring import TRAIN_SHARE, HeldOutScore, SplitResult, majority_concepts, occurrences, score_mappings
from services.simulator.scenario import Scenario


def baseline_features(feat: SituationFeatures) -> dict[str, np.ndarray]:
    out = {"action": feat.action}
    if feat.objects:
        # The model has one object per situation: the largest one perception found.
        out["shape"], out["color"] = feat.objects[0][:2]
    return out


def run_baseline(scenario: Scenario, features: Sequence[SituationFeatures], order: Sequence[int],
                 lexicon: dict[str, str], seed: int = 0, n_iter: int = 100) -> dict[str, SplitResult]:
    """Fit the Bayesian baseline on each split's learned situations and test it."""
    n = len(order)
    n_train = int(round(TRAIN_SHARE * n))
    results = {}
    for split, learned_idx, tested_idx in (("60/40", order[:n_train], order[n_train:]), ("all", order, order)):
        learned = [scenario[i] for i in learned_idx]
        batch = [{"situation": s.situation, "tokens": list(s.units), "features": baseline_features(features[i])}
                 for s, i in zip(learned, learned_idx)]
        model = BayesianGrounder(n_iter=n_iter, seed=seed).fit(batch)
        assigned = {s.situation: p for s, p in zip(learned, model.situation_percepts())}
        majority = majority_concepts(assigned, {s.situation: s.truth for s in learned})
        c, f = score_mappings(model.mappings(), majority, lexicon)
        score = HeldOutScore()
        for i in tested_idx:
            s = scenario[i]
            feats = baseline_features(features[i])
            score.add(s.units, s.concepts, model.interpret(list(s.units), features=feats)["grounded"], majority,
                      model.predict_components(feats))
        results[split] = SplitResult(c, f, score, occurrences(learned))
    return results
