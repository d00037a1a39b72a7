"""The paper's experiment (Roesler 2020, section 5): the proposed framework against the Bayesian baseline.

Protocol
--------
One seeded scenario of 125 situations (:class:`~services.simulator.scenario.Scenario`). Each
situation's frame is rendered and perceived once, and its joint stream turned into the action
feature once (:func:`extract_features`): neither depends on the order in which situations are
learned. Then, for each of ``n_orderings`` seeded orderings of the 125 situations:

- **proposed** — the situations are learned one after the other, as on the robot: the clustering
  core (:class:`~services.clustering.engine.ClusteringEngine`) stores the situation's features and
  reclusters everything seen so far, the grounding engine
  (:class:`~services.grounding.engine.CrossSituationalLearner`) applies the relabeled earlier
  situations and learns the new one from the raw instruction text. The mappings are scored after
  every situation. The **60/40** split is scored after the first 75 situations of the ordering,
  tested on its last 50; the **all** split after all 125, tested on all 125. (The first 75 steps of
  the all run are the 60/40 run: the cores are deterministic, so one pass gives both.)
- **baseline** — the Bayesian grounding model (:mod:`experiments.bayes`), batch-fitted on the
  same learned situations (the first 75, or all 125) with the same features and the instructions'
  word units, then tested on the same situations.

Scoring
-------
Every percept gets the *majority true concept* of the learned situations it was observed in (the
scenario's ground truth: which shape, colour and action each situation really had). Then:

- a **correct mapping** is a word of the vocabulary whose mapped percept's majority concept is the
  word's own concept, or an auxiliary word ("the", "please") that the learner flags auxiliary; a
  **false mapping** is a word mapped to a percept of another concept, a content word flagged
  auxiliary, or an auxiliary word mapped to a percept. Words never heard are neither.
- **accuracy** of a test situation's word: its interpretation (``interpret``) grounds it in a
  percept that was perceived in that situation and whose majority concept is the word's concept
  (for an auxiliary word: it is flagged auxiliary). The held-out situations of 60/40 are perceived
  and clustered after learning (the clusters take them in, relabeling learned situations as on the
  robot; the learner learns nothing from them), on copies, so the main run is untouched. Per
  modality it is the share of the test words of that modality that are right; ``sentence`` is the
  share of test sentences with every word right. A word never heard in learning is wrong. For the
  baseline the perceived percepts are the components it infers from the test features.
"""
from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from experiments.baseline import run_baseline
from experiments.features import SituationFeatures, cached_features, extract_features
from experiments.proposed import run_perfect_percepts, run_proposed
from experiments.scenes import novel_scenes, run_scenes, scenes_summary
from experiments.scoring import ACCURACY_KEYS, SPLITS, OrderingResult, SplitResult, occurrences
from services.simulator.scenario import Scenario


@dataclass
class ExperimentResult:
    """Everything measured, per ordering; :func:`summarize` turns it into summary.json."""

    seed: int
    orderings: list[OrderingResult]
    baseline: list[dict[str, SplitResult]] | None
    lexicon: dict[str, str]
    features: list[SituationFeatures]
    scenario_occurrences: Counter
    seconds: dict[str, float]
    baseline_reason: str = ""
    objects: int = 1
    learned: int = 125  # situations the orderings run through (the rest: new scenes)
    new_scenes: list[int] = field(default_factory=list)


def orderings(n_orderings: int, seed: int, n: int = 125) -> list[list[int]]:
    """The seeded orderings of the situations (ordering 0 is a permutation too, not the identity)."""
    return [[int(i) for i in np.random.default_rng([seed, 1000 + k]).permutation(n)] for k in range(n_orderings)]


def run_experiment(n_orderings: int = 10, seed: int = 0, *, baseline: bool = True, use_marks: bool = True,
                   modes: Sequence[str] = ("refined", "paper"), progress: bool = True,
                   features: Sequence[SituationFeatures] | None = None, workers: int = 1,
                   perfect_percepts: bool = False, features_cache=None, objects: int = 1,
                   situations: int | None = None, new_scenes: int | None = None,
                   vocabulary: str = "reconstructed", feedback: float = 0.0) -> ExperimentResult:
    """The paper's protocol (module doc). ``features`` may be passed to skip rendering/perception;
    else they are extracted, through :func:`cached_features` when ``features_cache`` names a directory.

    ``perfect_percepts`` adds the ablation :func:`run_perfect_percepts` as learner
    ``"ablation-perfect-percepts"``. ``vocabulary`` names the tutor's words
    (:data:`services.simulator.vocabulary.VOCABULARIES`; the scenes do not depend on it).
    ``feedback`` > 0 runs every ordering once more (first mode only) with a tutor giving feedback
    on that share of the situations (:class:`experiments.tutor.SimulatedTutor`).

    ``objects`` > 1 runs :mod:`experiments.scenes` instead: ``situations`` learned (default 250) in
    each ordering, then ``new_scenes`` (default 100) never seen scenes resolved; no baseline (it
    takes one object per situation), no ablation, and neither another vocabulary nor feedback
    (the scenes' scoring and learner know neither homonyms nor a tutor).

    Raises
    ------
    ValueError
        An option the chosen protocol does not take (above).
    """
    from tqdm import tqdm

    senses = None
    if objects == 1:
        if situations not in (None, 125) or new_scenes:
            raise ValueError("one object per scene is the paper's 125 situations, with no new scenes")
        scenario = Scenario(seed, vocabulary=vocabulary)
        n = len(scenario)
        lexicon = scenario.lexicon()
        senses = scenario.senses()
        senses = senses if any(len(cs) > 1 for cs in senses.values()) else None
    else:
        if vocabulary != "reconstructed":
            raise ValueError(f"vocabulary {vocabulary!r} with {objects} objects per scene: scenes of several "
                             "objects are scored against the reconstructed vocabulary only")
        if feedback > 0:
            raise ValueError(f"feedback with {objects} objects per scene: the simulated tutor corrects the "
                             "one-object learner only")
        n = 250 if situations is None else int(situations)
        new_scenes = 100 if new_scenes is None else int(new_scenes)
        scenario = Scenario(seed, objects=objects, count=n + new_scenes)
        baseline = perfect_percepts = False
        lexicon = Scenario(seed).lexicon()
    total = (0 if features is not None else len(scenario)) + n_orderings * n + (n_orderings * 2 if baseline else 0)
    seconds = {}
    with tqdm(total=total, desc="experiment", unit="step", disable=not progress, dynamic_ncols=True) as bar:
        t = time.perf_counter()
        if features is None:
            bar.set_postfix_str("render + perceive")
            if features_cache is None:
                features = extract_features(scenario, use_marks=use_marks, progress=bar.update, workers=workers)
            else:
                features = cached_features(scenario, features_cache, use_marks=use_marks, workers=workers,
                                           progress=bar.update)
        seconds["features"] = time.perf_counter() - t
        t = time.perf_counter()
        results = []
        fresh = novel_scenes(scenario, range(n), range(n, len(scenario))) if objects > 1 else []
        for k, order in enumerate(orderings(n_orderings, seed, n)):
            bar.set_postfix_str(f"proposed, ordering {k + 1}/{n_orderings}")
            if objects > 1:
                results.append(run_scenes(scenario, features, order, lexicon, fresh, modes[0], progress=bar.update))
                continue
            result = run_proposed(scenario, features, order, lexicon, modes, progress=bar.update, senses=senses)
            if perfect_percepts:
                result.splits["ablation-perfect-percepts"] = run_perfect_percepts(scenario, order, lexicon, modes[0],
                                                                                  senses=senses)
            if feedback > 0:
                from experiments.tutor import SimulatedTutor

                tutor = SimulatedTutor(feedback, seed * 1000 + k)
                taught = run_proposed(scenario, features, order, lexicon, modes[:1], senses=senses, tutor=tutor)
                result.feedback = {"correct_curve": taught.correct_curve, "given": tutor.given,
                                   "splits": taught.splits["proposed"]}
            results.append(result)
        seconds["proposed"] = time.perf_counter() - t
        t = time.perf_counter()
        base = None
        if baseline:
            base = []
            for k, order in enumerate(orderings(n_orderings, seed, n)):
                bar.set_postfix_str(f"baseline, ordering {k + 1}/{n_orderings}")
                base.append(run_baseline(scenario, features, order, lexicon, seed=seed + k))
                bar.update(2)
        seconds["baseline"] = time.perf_counter() - t
    reason = "" if baseline else ("disabled (--no-baseline)" if objects == 1 else
                                  "the Bayesian baseline takes one object per situation")
    return ExperimentResult(seed, results, base, lexicon, list(features), occurrences([scenario[i] for i in range(n)]),
                            seconds, reason, objects, n, fresh)


def _split_summary(results: Sequence[SplitResult]) -> dict:
    correct = np.array([r.correct_mappings for r in results], float)
    false = np.array([r.false_mappings for r in results], float)
    accs = [r.test.accuracy() for r in results]
    word_right, word_total = Counter(), Counter()
    for r in results:
        word_right.update(r.test.word_right)
        word_total.update(r.test.word_total)
    return {
        "correct_mappings_mean": float(correct.mean()),
        "correct_mappings_sd": float(correct.std(ddof=1)) if len(correct) > 1 else 0.0,
        "false_mappings_mean": float(false.mean()),
        "false_mappings_sd": float(false.std(ddof=1)) if len(false) > 1 else 0.0,
        "accuracy": {k: float(np.nanmean([a[k] for a in accs])) for k in ACCURACY_KEYS},
        "accuracy_sd": {k: float(np.nanstd([a[k] for a in accs], ddof=1)) if len(accs) > 1 else 0.0
                        for k in ACCURACY_KEYS},
        "accuracy_per_word": {w: word_right[w] / word_total[w] for w in sorted(word_total)},
        "test_occurrences_per_word": {w: int(word_total[w]) for w in sorted(word_total)},
        "learn_occurrences_per_word_mean": {
            w: float(np.mean([r.train_occurrences[w] for r in results])) for w in
            sorted(set().union(*[r.train_occurrences for r in results]))},
        "correct_mappings_per_ordering": [int(x) for x in correct],
        **({"senses": {k: float(np.mean([r.senses[k] for r in results])) for k in results[0].senses}}
           if results and results[0].senses else {}),
    }


def situations_to_reach(curve: np.ndarray, correct: int) -> int | None:
    """Situations learned before ``curve`` (correct mappings after each) first reaches ``correct``."""
    hit = np.flatnonzero(np.asarray(curve) >= correct)
    return int(hit[0]) + 1 if len(hit) else None


def _feedback_summary(orderings: Sequence[OrderingResult], target: int = 40) -> dict:
    without = [situations_to_reach(o.correct_curve, target) for o in orderings]
    taught = [situations_to_reach(o.feedback["correct_curve"], target) for o in orderings]

    def mean(xs):
        xs = [x for x in xs if x is not None]
        return float(np.mean(xs)) if xs else None

    return {"target_correct": target, "given_mean": float(np.mean([o.feedback["given"] for o in orderings])),
            "situations_to_target_without": without, "situations_to_target_with": taught,
            "situations_to_target_without_mean": mean(without), "situations_to_target_with_mean": mean(taught),
            "correct_mean_with": np.stack([o.feedback["correct_curve"] for o in orderings]).mean(0).round(3).tolist(),
            **{f"{split}_correct_mappings_mean_with": float(np.mean([o.feedback["splits"][split].correct_mappings
                                                                    for o in orderings])) for split in SPLITS}}


def summarize(result: ExperimentResult) -> dict:
    """summary.json: the contract's keys for ``proposed`` and ``baseline``, each split, and more."""
    learners = list(result.orderings[0].splits)
    out: dict = {"seed": result.seed, "orderings": len(result.orderings), "situations": result.learned,
                 "vocabulary": len(result.lexicon)}
    if result.objects > 1:
        out["objects"] = result.objects
        out["new_scenes"] = len(result.new_scenes)
        out["scenes"] = scenes_summary(result.orderings)
    for name in learners:
        out[name] = {split: _split_summary([o.splits[name][split] for o in result.orderings]) for split in SPLITS}
    if result.baseline is None:
        # The contract's keys are there either way; null says "not measured".
        empty = {"correct_mappings_mean": None, "correct_mappings_sd": None, "false_mappings_mean": None,
                 "accuracy": {k: None for k in ACCURACY_KEYS}}
        out["baseline"] = {"status": "not run", "reason": result.baseline_reason,
                           **{split: dict(empty, accuracy=dict(empty["accuracy"])) for split in SPLITS}}
    else:
        out["baseline"] = {split: _split_summary([b[split] for b in result.baseline]) for split in SPLITS}
        out["baseline"]["status"] = "run"
    for name in learners:
        out[name]["status"] = "run"
    correct = np.stack([o.correct_curve for o in result.orderings]).astype(float)
    false = np.stack([o.false_curve for o in result.orderings]).astype(float)
    if result.orderings[0].feedback:
        out["feedback"] = _feedback_summary(result.orderings)
    out["curves"] = {"correct_mean": correct.mean(0).round(3).tolist(), "correct_sd": correct.std(0).round(3).tolist(),
                     "false_mean": false.mean(0).round(3).tolist(), "false_sd": false.std(0).round(3).tolist()}
    out["clusters"] = {}
    for m in result.orderings[0].clusters:
        vals = {k: np.array([o.clusters[m][k] for o in result.orderings]) for k in ("ari", "clusters", "noise")}
        out["clusters"][m] = {"ari_mean": float(vals["ari"].mean()), "ari_sd": float(vals["ari"].std()),
                              "clusters_mean": float(vals["clusters"].mean()), "noise_mean": float(vals["noise"].mean())}
    objects = [len(f.objects) for f in result.features]
    out["perception"] = {
        "objects_per_situation": dict(sorted(Counter(objects).items())),
        "render_seconds_median": float(np.median([f.render_seconds for f in result.features])),
        "perceive_seconds_median": float(np.median([f.perceive_seconds for f in result.features])),
    }
    errors = [e for o in result.orderings for e in o.errors]
    out["clustering_errors"] = {"count": len(errors), "first": errors[:5]}
    out["seconds"] = {k: round(v, 2) for k, v in result.seconds.items()}
    out["seconds"]["proposed_per_situation_median"] = float(np.median([o.seconds_per_situation for o in result.orderings]))
    out["word_occurrences"] = {w: int(result.scenario_occurrences[w]) for w in sorted(result.lexicon)}
    out["lexicon"] = dict(sorted(result.lexicon.items()))
    return out
