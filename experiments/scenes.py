"""The experiment on scenes with several objects (``groundling experiment --objects K``, K > 1).

Each situation shows K objects side by side; the instruction names one of them (the target) and
the action is done on it (:class:`~services.simulator.scenario.Scenario` with ``objects=K``). The
situations are learned online, as in :mod:`experiments.proposed`: the clustering core gives every
object's percepts (``ClusterResult.objects``), and the grounding learns through
:class:`~services.grounding.referential.SceneLearner` — ``proposed`` resolving each scene's
referent before learning it, ``proposed-union`` from the union of all objects' percepts (the plain
learner, for comparison) — side by side on the same percept stream.

Scoring is that of the one-object experiment (docs/experiment.md) with the truth taken per object:
a percept's majority concept is counted over the *objects* it was observed on (which perceived
object is which scene object: the frame's ground truth, ``SituationFeatures.object_truth``), the
action percept over the situations. A test word is right when it is grounded in a percept of the
*target* object (or the situation's action) of the right concept.

**Referent resolution.** After all learned situations, ``new_scenes`` further scenes whose objects
and instruction were never seen together in learning are perceived and clustered (on copies, as the
60/40 held-out situations are), and each instruction is resolved against its scene
(:func:`services.grounding.referents.resolve`): right when the object chosen is the target (by the
ground truth of which perceived object is which), and the action right when its percept's majority
concept is the situation's action.
"""
from __future__ import annotations

import copy
import time
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np

from experiments.features import SituationFeatures
from experiments.scoring import TRAIN_SHARE, HeldOutScore, OrderingResult, SplitResult, majority_concepts, \
    occurrences, score_mappings
from services.clustering.engine import ClusteringEngine
from services.grounding.engine import CrossSituationalLearner
from services.grounding.referential import SceneLearner
from services.grounding.referents import resolve
from services.simulator.scenario import Scenario, Situation

LEARNERS = {"proposed": True, "proposed-union": False}  # name -> resolve the referent before learning


class _Percepts:
    """Every learned situation's current per-object percepts and action, and the truth items of scoring."""

    def __init__(self):
        self.objects: dict[str, list[dict]] = {}
        self.action: dict[str, str | None] = {}
        self.flat: dict[str, list[str]] = {}

    def update(self, situation: str, flat: list[str], objects: list[dict]) -> None:
        self.flat[situation] = list(flat)
        self.objects[situation] = objects
        self.action[situation] = next((p for p in flat if p.startswith("action:")), None)

    def items(self, situations: Sequence[Situation], features: dict[str, SituationFeatures]):
        """Scoring items: per perceived object its percepts and the true concepts of the scene object
        it is, per situation its action percept and true action."""
        percepts, truth = {}, {}
        for sit in situations:
            sid = sit.situation
            if sid not in self.objects:
                continue
            on = features[sid].object_truth
            for k, o in enumerate(self.objects[sid]):
                if k < len(on) and on[k] >= 0:
                    percepts[f"{sid}#{k}"] = o["percepts"]
                    truth[f"{sid}#{k}"] = sit.object_truth[on[k]]
            percepts[f"{sid}#action"] = [self.action[sid]] if self.action[sid] else []
            truth[f"{sid}#action"] = {"action": sit.truth["action"]}
        return percepts, truth

    def target(self, sit: Situation, feat: SituationFeatures) -> list[str]:
        """The percepts of the situation's target object (perceived object on scene object 0) and its action."""
        sid = sit.situation
        own = [p for k, o in enumerate(self.objects.get(sid, [])) if k < len(feat.object_truth)
               and feat.object_truth[k] == 0 for p in o["percepts"]]
        return own + ([self.action[sid]] if self.action.get(sid) else [])


def _cluster(clustering: ClusteringEngine, learners: dict, state: _Percepts, sit: Situation,
             feat: SituationFeatures, learn: bool, errors: list[str] | None = None):
    """Cluster one situation, apply the relabels to every learner, learn it when ``learn``."""
    try:
        result = clustering.add_situation(sit.situation, objects=feat.objects or None, action=feat.action)
    except Exception as exc:  # as the clustering service would: the situation gets no percepts
        if errors is not None:
            errors.append(f"{sit.situation}: {type(exc).__name__}: {exc}")
        return None
    for sid, plist in result.relabeled.items():
        state.update(sid, plist, result.relabeled_objects[sid])
        for learner in learners.values():
            learner.relabel(sid, plist, result.relabeled_objects[sid])
    state.update(sit.situation, result.percepts, result.objects)
    if learn:
        for learner in learners.values():
            learner.partial_fit(sit.situation, result.percepts, objects=result.objects, action=result.action,
                                text=sit.text)
    return result


def _test(learner, situations: Sequence[Situation], majority, state: _Percepts, features) -> HeldOutScore:
    score = HeldOutScore()
    for sit in situations:
        score.add(sit.units, sit.concepts, learner.interpret(text=sit.text)["grounded"], majority,
                  state.target(sit, features[sit.situation]))
    return score


def _held_out(clustering, learners, state, scenario, features, indices):
    """Copies of the cores with the held-out situations perceived and clustered, nothing learned from them."""
    clustering, learners, state = copy.deepcopy(clustering), copy.deepcopy(learners), copy.deepcopy(state)
    for i in indices:
        _cluster(clustering, learners, state, scenario[i], features[scenario[i].situation], learn=False)
    return learners, state


def resolve_new_scenes(clustering, learners, state, scenario: Scenario, features, indices: Sequence[int],
                       majority: dict[str, str]) -> dict[str, dict]:
    """Resolve each new scene's instruction against its objects (module doc); per learner, the tallies."""
    learners, state = _held_out(clustering, learners, state, scenario, features, indices)
    out = {}
    for name, learner in learners.items():
        right = action_right = unresolved = 0
        confidences = []
        for i in indices:
            sit = scenario[i]
            sid = sit.situation
            objects = state.objects.get(sid, [])
            answer = resolve(learner.interpret(text=sit.text)["grounded"], objects)
            k = answer["referent"]["object"]
            on = features[sid].object_truth
            unresolved += k is None
            right += k is not None and k < len(on) and on[k] == 0
            confidences.append(answer["referent"]["confidence"])
            a = answer["action"]["percept"]
            action_right += a is not None and majority.get(a) == sit.truth["action"]
        n = len(indices)
        out[name] = {"scenes": n, "referent_right": int(right), "action_right": int(action_right),
                     "unresolved": int(unresolved), "confidence_median": float(np.median(confidences)) if n else 0.0}
    return out


def novel_scenes(scenario: Scenario, learned: Sequence[int], candidates: Sequence[int]) -> list[int]:
    """The candidates whose objects and instruction were never seen together in the learned situations."""
    def key(sit):
        return frozenset(((sit.shape, sit.color),) + sit.others), sit.text

    seen = {key(scenario[i]) for i in learned}
    return [i for i in candidates if key(scenario[i]) not in seen]


def run_scenes(scenario: Scenario, features: Sequence[SituationFeatures], order: Sequence[int],
               lexicon: dict[str, str], new_scenes: Sequence[int] = (), mode: str = "refined",
               progress: Callable[[int], None] | None = None) -> OrderingResult:
    """Learn the situations in ``order`` online with every learner of :data:`LEARNERS`; score after
    each, the two splits, and (``new_scenes``, scenario indices) the referent resolution."""
    by_sid = {f.situation: f for f in features}
    n = len(order)
    n_train = int(round(TRAIN_SHARE * n))
    clustering = ClusteringEngine()
    learners = {name: SceneLearner(CrossSituationalLearner(mode=mode), resolve=r) for name, r in LEARNERS.items()}
    state = _Percepts()
    curves = {name: (np.zeros(n, int), np.zeros(n, int)) for name in learners}
    splits: dict[str, dict[str, SplitResult]] = {name: {} for name in learners}
    errors: list[str] = []
    learned: list[Situation] = []
    t0 = time.perf_counter()
    for step, index in enumerate(order):
        sit = scenario[index]
        _cluster(clustering, learners, state, sit, by_sid[sit.situation], learn=True, errors=errors)
        learned.append(sit)
        majority = majority_concepts(*state.items(learned, by_sid))
        for name, learner in learners.items():
            curves[name][0][step], curves[name][1][step] = score_mappings(learner.mappings(), majority, lexicon)
        done = step + 1
        if done in (n_train, n):
            split = "60/40" if done == n_train else "all"
            tested_idx = order[n_train:] if split == "60/40" else order
            tested = [scenario[i] for i in tested_idx]
            if split == "60/40":
                testers, test_state = _held_out(clustering, learners, state, scenario, by_sid, tested_idx)
                test_majority = majority_concepts(*test_state.items(learned, by_sid))
            else:
                testers, test_state, test_majority = learners, state, majority
            for name, learner in learners.items():
                c, f = score_mappings(learner.mappings(), majority, lexicon)
                splits[name][split] = SplitResult(c, f, _test(testers[name], tested, test_majority, test_state, by_sid),
                                                  occurrences(learned))
        if progress:
            progress(1)
    seconds = (time.perf_counter() - t0) / n
    majority = majority_concepts(*state.items(learned, by_sid))
    referents = resolve_new_scenes(clustering, learners, state, scenario, by_sid, list(new_scenes), majority) \
        if len(new_scenes) else {}
    return OrderingResult(list(order), curves["proposed"][0], curves["proposed"][1], splits, seconds,
                          _cluster_quality(state, learned, by_sid), errors,
                          {name: {"correct": c.tolist(), "false": f.tolist()} for name, (c, f) in curves.items()},
                          referents)


def _cluster_quality(state: _Percepts, learned: Sequence[Situation], features) -> dict[str, dict[str, float]]:
    """Per modality, the adjusted Rand index of the perceived objects' (shape, colour) or the
    situations' (action) percepts against the truth; no percept counts as one more cluster."""
    from sklearn.metrics import adjusted_rand_score

    percepts, truth = state.items(learned, features)
    out = {}
    for m in ("shape", "color", "action"):
        keys = sorted(k for k in truth if m in truth[k])
        found = [next((p for p in percepts[k] if p.startswith(m + ":")), "none") for k in keys]
        out[m] = {"ari": float(adjusted_rand_score([truth[k][m] for k in keys], found)),
                  "clusters": float(len(set(found) - {"none"})), "noise": float(found.count("none"))}
    return out


def scenes_summary(orderings: Sequence[OrderingResult]) -> dict:
    """The summary's ``scenes`` section: per learner the curves (mean, sd) and the referent resolution."""
    out = {}
    for name in orderings[0].curves:
        c = np.array([o.curves[name]["correct"] for o in orderings], float)
        f = np.array([o.curves[name]["false"] for o in orderings], float)
        entry = {"curves": {"correct_mean": c.mean(0).round(3).tolist(), "correct_sd": c.std(0).round(3).tolist(),
                            "false_mean": f.mean(0).round(3).tolist(), "false_sd": f.std(0).round(3).tolist()}}
        if orderings[0].referents:
            tallies = [o.referents[name] for o in orderings]
            total = Counter()
            for t in tallies:
                total.update({k: v for k, v in t.items() if k != "confidence_median"})
            entry["referents"] = {
                "scenes_per_ordering": tallies[0]["scenes"],
                "referent_accuracy_mean": float(np.mean([t["referent_right"] / t["scenes"] for t in tallies])),
                "referent_accuracy_per_ordering": [t["referent_right"] / t["scenes"] for t in tallies],
                "action_accuracy_mean": float(np.mean([t["action_right"] / t["scenes"] for t in tallies])),
                "unresolved_mean": float(np.mean([t["unresolved"] for t in tallies])),
                "confidence_median": float(np.median([t["confidence_median"] for t in tallies])),
            }
        out[name] = entry
    return out
