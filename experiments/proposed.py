"""The proposed framework through the experiment: situations learned online, one after the other,
through the clustering core and the grounding engine, scored after each; and the ablation fed the
true concepts as percepts."""
from __future__ import annotations

import copy
import time
from collections.abc import Callable, Sequence

import numpy as np

from experiments.features import SituationFeatures
from experiments.scoring import (TRAIN_SHARE, HeldOutScore, OrderingResult, SplitResult, cluster_quality,
                                 majority_concepts, occurrences, score_mappings, score_senses)
from services.clustering.engine import ClusteringEngine
from services.grounding.engine import CrossSituationalLearner
from services.simulator.scenario import Scenario, Situation


def _test_proposed(learner: CrossSituationalLearner, situations: Sequence[Situation], majority,
                   observed: dict[str, Sequence[str]] | None = None) -> HeldOutScore:
    score = HeldOutScore()
    for sit in situations:
        score.add(sit.units, sit.concepts, learner.interpret(text=sit.text)["grounded"], majority,
                  None if observed is None else observed.get(sit.situation, []))
    return score


def _perceive_held_out(clustering: ClusteringEngine, learners: dict, percepts: dict[str, list[str]],
                       scenario: Scenario, features: Sequence[SituationFeatures], held_out: Sequence[int]):
    """Percepts of the held-out situations: the robot perceives them, the clusters take them in
    (relabeling learned situations as on the robot), the learners learn nothing from them.

    Works on copies, so that the main run goes on untouched. Returns the copied learners (with the
    relabels applied) and every situation's percepts after the held-out ones were clustered.
    """
    clustering = copy.deepcopy(clustering)
    learners = {m: copy.deepcopy(l) for m, l in learners.items()}
    percepts = dict(percepts)
    for index in held_out:
        sit, feat = scenario[index], features[index]
        try:
            result = clustering.add_situation(sit.situation, objects=feat.objects or None, action=feat.action)
        except Exception:  # as the clustering service would: the situation gets no percepts
            continue
        for sid, plist in result.relabeled.items():
            percepts[sid] = list(plist)
            for learner in learners.values():
                learner.relabel(sid, plist)
        percepts[sit.situation] = list(result.percepts)
    return learners, percepts


def run_proposed(scenario: Scenario, features: Sequence[SituationFeatures], order: Sequence[int],
                 lexicon: dict[str, str], modes: Sequence[str] = ("refined", "paper"),
                 progress: Callable[[int], None] | None = None,
                 senses: dict[str, tuple[str, ...]] | None = None, tutor: Callable | None = None) -> OrderingResult:
    """Learn the situations in ``order`` online; score after each, and the two splits.

    ``modes`` are grounding-engine modes run side by side on the same percept stream; the first
    gives the curves. Returns learner keys ``"proposed"`` (first mode) and ``"proposed-<mode>"``
    for the others. ``senses`` (word -> its concepts) scores homonyms (:func:`score_senses`);
    ``tutor`` (:class:`experiments.tutor.SimulatedTutor`) gives feedback after each situation.
    """
    n = len(order)
    n_train = int(round(TRAIN_SHARE * n))
    clustering = ClusteringEngine()
    learners = {m: CrossSituationalLearner(mode=m) for m in modes}
    names = {m: ("proposed" if i == 0 else f"proposed-{m}") for i, m in enumerate(modes)}
    percepts: dict[str, list[str]] = {}
    truth: dict[str, dict[str, str]] = {}
    correct_curve, false_curve = np.zeros(n, int), np.zeros(n, int)
    splits: dict[str, dict[str, SplitResult]] = {names[m]: {} for m in modes}
    t0 = time.perf_counter()
    errors: list[str] = []
    for step, index in enumerate(order):
        sit, feat = scenario[index], features[index]
        truth[sit.situation] = sit.truth
        try:
            result = clustering.add_situation(sit.situation, objects=feat.objects or None, action=feat.action)
        except Exception as exc:
            # What the clustering service does with a situation its core fails on: log it and
            # publish nothing, so the grounding service never learns that situation.
            errors.append(f"{sit.situation} (step {step}): {type(exc).__name__}: {exc}")
            result = None
        if result is not None:
            for sid, plist in result.relabeled.items():
                percepts[sid] = list(plist)
                for learner in learners.values():
                    learner.relabel(sid, plist)
            percepts[sit.situation] = list(result.percepts)
            for learner in learners.values():
                learner.partial_fit(sit.situation, result.percepts, text=sit.text)
            if tutor is not None:  # feedback on what was just learned (experiments.tutor)
                tutor(sit, result.percepts, learners)
        majority = majority_concepts(percepts, truth)
        correct_curve[step], false_curve[step] = score_mappings(learners[modes[0]].mappings(), majority, lexicon,
                                                                senses)
        done = step + 1
        if done in (n_train, n):
            split = "60/40" if done == n_train else "all"
            learned = [scenario[i] for i in order[:done]]
            tested = [scenario[i] for i in (order[n_train:] if split == "60/40" else order)]
            if split == "60/40":
                testers, observed = _perceive_held_out(clustering, learners, percepts, scenario, features,
                                                       order[n_train:])
                test_majority = majority_concepts({s.situation: observed[s.situation] for s in learned}, truth)
            else:
                testers, observed, test_majority = learners, percepts, majority
            for m, learner in learners.items():
                c, f = score_mappings(learner.mappings(), majority, lexicon, senses)
                splits[names[m]][split] = SplitResult(
                    c, f, _test_proposed(testers[m], tested, test_majority, observed), occurrences(learned),
                    score_senses(learner.mappings(), majority, senses) if senses else {})
        if progress:
            progress(1)
    seconds = (time.perf_counter() - t0) / n
    return OrderingResult(list(order), correct_curve, false_curve, splits, seconds, cluster_quality(percepts, truth),
                          errors)


def run_perfect_percepts(scenario: Scenario, order: Sequence[int], lexicon: dict[str, str],
                         mode: str = "refined", tutor: Callable | None = None,
                         curve: list | None = None,
                         senses: dict[str, tuple[str, ...]] | None = None) -> dict[str, SplitResult]:
    """Ablation: the grounding engine alone, fed the true concepts as percept IDs.

    Not the paper's result (those percepts are labels); it separates what the grounding engine does
    from what perception and clustering lose, on the same orderings, sentences and scoring.
    ``tutor`` (:class:`experiments.tutor.SimulatedTutor`) gives feedback after each situation;
    ``curve``, a list, receives the correct mappings after each situation.
    """
    n = len(order)
    n_train = int(round(TRAIN_SHARE * n))
    learner = CrossSituationalLearner(mode=mode)
    majority = {c: c for sit in scenario for c in sit.truth.values()}
    out = {}
    for step, index in enumerate(order):
        sit = scenario[index]
        learner.partial_fit(sit.situation, list(sit.truth.values()), text=sit.text)
        if tutor is not None:
            tutor(sit, list(sit.truth.values()), {mode: learner})
        if curve is not None:  # correct mappings after each situation
            curve.append(score_mappings(learner.mappings(), majority, lexicon, senses)[0])
        done = step + 1
        if done in (n_train, n):
            split = "60/40" if done == n_train else "all"
            tested = [scenario[i] for i in (order[n_train:] if split == "60/40" else order)]
            c, f = score_mappings(learner.mappings(), majority, lexicon, senses)
            out[split] = SplitResult(c, f, _test_proposed(learner, tested, majority),
                                     occurrences([scenario[i] for i in order[:done]]),
                                     score_senses(learner.mappings(), majority, senses) if senses else {})
    return out
