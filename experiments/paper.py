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

import copy
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from common.messages import PointCloud, decode, encode
from experiments.bayes import BayesianGrounder
from services.actions.features import extract as extract_action
from services.clustering.engine import ClusteringEngine
from services.grounding.engine import CrossSituationalLearner
from services.simulator.scenario import AUXILIARY, Scenario, Situation

MODALITY_KEYS = ("shape", "color", "action", "auxiliary")
ACCURACY_KEYS = MODALITY_KEYS + ("sentence",)
SPLITS = ("all", "60/40")
TRAIN_SHARE = 0.6


# --------------------------------------------------------------------------- features
@dataclass
class SituationFeatures:
    """What the perception and actions cores made of one situation's raw data.

    Attributes
    ----------
    situation : str
    objects : list of (ndarray (308,), ndarray (K,), ndarray (3,))
        VFH, colour histogram and size in the table's frame (``extent``: long, short, height,
        metres) of every object perception found (normally one).
    action : ndarray of shape (30,)
        The 6 x 5 action matrix, row-major.
    n_subactions : int
    perceive_seconds, render_seconds : float
    """

    situation: str
    objects: list[tuple[np.ndarray, ...]]
    action: np.ndarray
    n_subactions: int
    render_seconds: float = 0.0
    perceive_seconds: float = 0.0


def _perception_pipeline():
    from services.perception.pipeline import PerceptionPipeline

    return PerceptionPipeline()


def perceive(pipeline, sit: Situation, frame) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Run the perception core on one rendered frame; (VFH, colour histogram, table-frame size) per object
    found, largest first."""
    # Through the wire format and back, so that the core sees exactly what the service would.
    cloud = decode(PointCloud, encode(sit.cloud_message(frame)))
    result = pipeline.process(cloud.points, cloud.colors, cloud.width, cloud.height, cloud.viewpoint)
    objects = sorted(result.objects, key=lambda o: -o.n_points)
    return [(np.asarray(o.shape, np.float32), np.asarray(o.color, np.float32), np.asarray(o.extent, np.float32))
            for o in objects]


def situation_features(sit: Situation, use_marks: bool = True) -> SituationFeatures:
    """Render, perceive and extract the action of one situation.

    A fresh perception pipeline per situation: the head moves between situations, so there is no
    table plane worth tracking from the previous frame, and the features then depend on the
    situation alone (not on which situations came before, nor on how the work is split).
    """
    t0 = time.perf_counter()
    frame = sit.frame()
    t1 = time.perf_counter()
    objects = perceive(_perception_pipeline(), sit, frame)
    t2 = time.perf_counter()
    traj = sit.trajectory
    act = extract_action(traj.t, traj.channels, traj.subaction, use_marks=use_marks)
    return SituationFeatures(sit.situation, objects, np.asarray(act.vector, np.float32), int(act.n_subactions),
                             t1 - t0, t2 - t1)


def _features_of(seed: int, prefix: str, indices: Sequence[int], use_marks: bool) -> list[SituationFeatures]:
    scenario = Scenario(seed, prefix)
    return [situation_features(scenario[i], use_marks) for i in indices]


def extract_features(scenario: Scenario, *, use_marks: bool = True, progress: Callable[[int], None] | None = None,
                     workers: int = 1) -> list[SituationFeatures]:
    """Render and perceive every situation's frame, and extract its action feature, once.

    Parameters
    ----------
    scenario : Scenario
    use_marks : bool
        Split actions by the teleoperator's subaction marks (as the actions service does when the
        stream carries them); False splits them from the channels alone.
    progress : callable, optional
        Called with the number of situations done since the last call.
    workers : int
        Processes (``spawn``) sharing the work; the features are the same for any number.

    Returns
    -------
    features : list of SituationFeatures
        In scenario order (index ``i`` is ``scenario[i]``).
    """
    n = len(scenario)
    if workers <= 1:
        out = []
        for sit in scenario:
            out.append(situation_features(sit, use_marks))
            if progress:
                progress(1)
        return out
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    batches = [list(range(i, min(n, i + 5))) for i in range(0, n, 5)]
    results: dict[int, list[SituationFeatures]] = {}
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {pool.submit(_features_of, scenario.seed, scenario.prefix, b, use_marks): k for k, b in enumerate(batches)}
        from concurrent.futures import as_completed

        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            if progress:
                progress(len(results[futures[fut]]))
    return [f for k in range(len(batches)) for f in results[k]]


# --------------------------------------------------------------------------- scoring
def majority_concepts(percepts: dict[str, Sequence[str]], truth: dict[str, dict[str, str]]) -> dict[str, str]:
    """Percept -> the true concept most of the situations it was observed in had.

    Parameters
    ----------
    percepts : dict situation -> percept list (``"color:3"``, ...)
    truth : dict situation -> {modality: concept}
        Ties go to the concept named first in sorted order (deterministic).
    """
    votes: dict[str, Counter] = defaultdict(Counter)
    for sid, plist in percepts.items():
        for p in plist:
            modality = p.partition(":")[0]
            concept = truth[sid].get(modality)
            if concept is not None:
                votes[p][concept] += 1
    return {p: sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))[0][0] for p, c in votes.items()}


def score_mappings(mappings: dict, majority: dict[str, str], lexicon: dict[str, str],
                   senses: dict[str, tuple[str, ...]] | None = None) -> tuple[int, int]:
    """(correct, false) mappings of the vocabulary ``lexicon`` (word -> concept); see the module doc.
    A homonym of ``senses`` (word -> its concepts) is right when its first sense is any of them."""
    words, auxiliary = mappings.get("words", {}), set(mappings.get("auxiliary", []))
    correct = false = 0
    for word, concept in lexicon.items():
        own = (senses or {}).get(word, (concept,))
        if concept == AUXILIARY:
            if word in auxiliary:
                correct += 1
            elif word in words:
                false += 1
        elif word in auxiliary:
            false += 1
        elif word in words:
            if majority.get(words[word]["percept"]) in own:
                correct += 1
            else:
                false += 1
    return correct, false


def score_senses(mappings: dict, majority: dict[str, str], senses: dict[str, tuple[str, ...]]) -> dict:
    """Homonyms against the words' true concepts.

    Returns
    -------
    score : dict
        ``homonyms`` (words of more than one concept), ``complete`` (those with a sense of every
        one of their concepts), ``false_senses`` (senses, of any word, whose percept's majority
        concept is none of the word's), ``words_with_more_senses`` (non-homonyms with more than
        one sense, their percepts all of the word's concept: e.g. a concept split over two
        clusters).
    """
    words = mappings.get("words", {})
    homonyms = [w for w, cs in senses.items() if len(cs) > 1]
    complete = false = extra = 0
    for word, concepts in senses.items():
        entry = words.get(word)
        if entry is None:
            continue
        got = [majority.get(s["percept"]) for s in entry.get("senses", [entry])]
        false += sum(g not in concepts for g in got)
        if len(concepts) > 1:
            complete += set(concepts) <= set(got)
        elif len(got) > 1 and all(g in concepts for g in got):
            extra += 1
    return {"homonyms": len(homonyms), "complete": complete, "false_senses": false, "words_with_more_senses": extra}


def modality_of(concept: str) -> str:
    return AUXILIARY if concept == AUXILIARY else concept.partition(":")[0]


@dataclass
class HeldOutScore:
    """Test accuracy tallies of one split of one ordering."""

    right: Counter = field(default_factory=Counter)  # modality -> right words
    total: Counter = field(default_factory=Counter)  # modality -> test words
    sentences_right: int = 0
    sentences: int = 0
    word_right: Counter = field(default_factory=Counter)  # word -> right occurrences
    word_total: Counter = field(default_factory=Counter)

    def add(self, units: Sequence[str], concepts: Sequence[str], grounded: Sequence[dict], majority: dict[str, str],
            observed: Sequence[str] | None = None):
        """Score one test sentence from its interpretation (``grounded`` aligned with ``units``).

        ``observed``, when given, are the percepts perceived in the test situation: a content word is
        then right only if it is grounded in one of them (the instruction grounded in *this* scene).
        """
        by_token = {g["token"]: g for g in grounded}
        seen = None if observed is None else set(observed)
        all_right = True
        for unit, concept in zip(units, concepts):
            g = by_token.get(unit)
            if concept == AUXILIARY:
                ok = bool(g and g["auxiliary"])
            else:
                ok = bool(g and not g["auxiliary"] and g["percept"] is not None
                          and majority.get(g["percept"]) == concept and (seen is None or g["percept"] in seen))
            m = modality_of(concept)
            self.total[m] += 1
            self.word_total[unit] += 1
            if ok:
                self.right[m] += 1
                self.word_right[unit] += 1
            all_right &= ok
        self.sentences += 1
        self.sentences_right += int(all_right)

    def accuracy(self) -> dict[str, float]:
        acc = {m: (self.right[m] / self.total[m] if self.total[m] else float("nan")) for m in MODALITY_KEYS}
        acc["sentence"] = self.sentences_right / self.sentences if self.sentences else float("nan")
        return acc


@dataclass
class SplitResult:
    """One learner, one split, one ordering."""

    correct_mappings: int
    false_mappings: int
    test: HeldOutScore
    train_occurrences: Counter
    senses: dict = field(default_factory=dict)  # score_senses, when the vocabulary has homonyms


@dataclass
class OrderingResult:
    """One ordering: the proposed framework's curves and every learner's split results."""

    order: list[int]
    correct_curve: np.ndarray
    false_curve: np.ndarray
    splits: dict[str, dict[str, SplitResult]]  # learner -> split -> result
    seconds_per_situation: float = 0.0
    clusters: dict[str, dict[str, float]] = field(default_factory=dict)  # modality -> ari, clusters, noise
    errors: list[str] = field(default_factory=list)  # situations the clustering core failed on
    feedback: dict = field(default_factory=dict)  # the same ordering with a simulated tutor (run_experiment)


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


def _occurrences(situations: Sequence[Situation]) -> Counter:
    return Counter(u for sit in situations for u in sit.units)


def run_proposed(scenario: Scenario, features: Sequence[SituationFeatures], order: Sequence[int],
                 lexicon: dict[str, str], modes: Sequence[str] = ("refined", "paper"),
                 progress: Callable[[int], None] | None = None,
                 senses: dict[str, tuple[str, ...]] | None = None, tutor: Callable | None = None) -> OrderingResult:
    """Learn the situations in ``order`` online; score after each, and the two splits.

    ``modes`` are grounding-engine modes run side by side on the same percept stream; the first
    gives the curves. Returns learner keys ``"proposed"`` (first mode) and ``"proposed-<mode>"``
    for the others.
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
                    c, f, _test_proposed(testers[m], tested, test_majority, observed), _occurrences(learned),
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
                                     _occurrences([scenario[i] for i in order[:done]]),
                                     score_senses(learner.mappings(), majority, senses) if senses else {})
    return out


def cluster_quality(percepts: dict[str, Sequence[str]], truth: dict[str, dict[str, str]]) -> dict[str, dict[str, float]]:
    """Per modality: adjusted Rand index of the situations' percepts against the true concepts.

    A situation with no percept of the modality (DBSCAN noise, nothing perceived) counts as one
    more cluster, ``"none"``, as noise does in scikit-learn's own scoring of DBSCAN.
    """
    from sklearn.metrics import adjusted_rand_score

    out = {}
    for m in ("shape", "color", "action"):
        sids = sorted(percepts)
        found = [next((p for p in percepts[s] if p.startswith(m + ":")), "none") for s in sids]
        out[m] = {"ari": float(adjusted_rand_score([truth[s][m] for s in sids], found)),
                  "clusters": float(len(set(found) - {"none"})), "noise": float(found.count("none"))}
    return out


# --------------------------------------------------------------------------- baseline
def _baseline_features(feat: SituationFeatures) -> dict[str, np.ndarray]:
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
        batch = [{"situation": s.situation, "tokens": list(s.units), "features": _baseline_features(features[i])}
                 for s, i in zip(learned, learned_idx)]
        model = BayesianGrounder(n_iter=n_iter, seed=seed).fit(batch)
        assigned = {s.situation: p for s, p in zip(learned, model.situation_percepts())}
        majority = majority_concepts(assigned, {s.situation: s.truth for s in learned})
        c, f = score_mappings(model.mappings(), majority, lexicon)
        score = HeldOutScore()
        for i in tested_idx:
            s = scenario[i]
            feats = _baseline_features(features[i])
            score.add(s.units, s.concepts, model.interpret(list(s.units), features=feats)["grounded"], majority,
                      model.predict_components(feats))
        results[split] = SplitResult(c, f, score, _occurrences(learned))
    return results


# --------------------------------------------------------------------------- the experiment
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


def orderings(n_orderings: int, seed: int, n: int = 125) -> list[list[int]]:
    """The seeded orderings of the situations (ordering 0 is a permutation too, not the identity)."""
    return [[int(i) for i in np.random.default_rng([seed, 1000 + k]).permutation(n)] for k in range(n_orderings)]


def run_experiment(n_orderings: int = 10, seed: int = 0, *, baseline: bool = True, use_marks: bool = True,
                   modes: Sequence[str] = ("refined", "paper"), progress: bool = True,
                   features: Sequence[SituationFeatures] | None = None, workers: int = 1,
                   perfect_percepts: bool = False, features_cache=None,
                   vocabulary: str = "reconstructed", feedback: float = 0.0) -> ExperimentResult:
    """The paper's protocol (module doc). ``features`` may be passed to skip rendering/perception;
    else they are extracted, through :func:`cached_features` when ``features_cache`` names a directory.

    ``perfect_percepts`` adds the ablation :func:`run_perfect_percepts` as learner
    ``"ablation-perfect-percepts"``. ``vocabulary`` names the tutor's words
    (:data:`services.simulator.vocabulary.VOCABULARIES`; the scenes do not depend on it).
    ``feedback`` > 0 runs every ordering once more (first mode only) with a tutor giving feedback
    on that share of the situations (:class:`experiments.tutor.SimulatedTutor`).
    """
    from tqdm import tqdm

    scenario = Scenario(seed, vocabulary=vocabulary)
    lexicon = scenario.lexicon()
    senses = scenario.senses()
    senses = senses if any(len(cs) > 1 for cs in senses.values()) else None
    n = len(scenario)
    total = (0 if features is not None else n) + n_orderings * n + (n_orderings * 2 if baseline else 0)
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
        for k, order in enumerate(orderings(n_orderings, seed, n)):
            bar.set_postfix_str(f"proposed, ordering {k + 1}/{n_orderings}")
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
    reason = "" if baseline else "disabled (--no-baseline)"
    return ExperimentResult(seed, results, base, lexicon, list(features), _occurrences(list(scenario)), seconds, reason)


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
    out: dict = {"seed": result.seed, "orderings": len(result.orderings), "situations": len(result.features),
                 "vocabulary": len(result.lexicon)}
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


# --------------------------------------------------------------------------- feature cache
def save_features(path, seed: int, features: Sequence[SituationFeatures], use_marks: bool = True) -> None:
    """Store extracted features (``.npz``) with the scenario seed, the action split and the
    :func:`features_code_digest` of the code that made them, so that a rerun can skip rendering and
    perception."""
    owner = [i for i, f in enumerate(features) for _ in f.objects]
    shapes = [o[0] for f in features for o in f.objects]
    np.savez_compressed(
        path, seed=seed, use_marks=bool(use_marks), code=features_code_digest(),
        situation=np.array([f.situation for f in features]), owner=np.array(owner, dtype=np.int64),
        shape=np.stack(shapes) if shapes else np.zeros((0, 308), np.float32),
        color=np.stack([o[1] for f in features for o in f.objects]) if shapes else np.zeros((0, 1), np.float32),
        extent=np.stack([o[2] for f in features for o in f.objects]) if shapes else np.zeros((0, 3), np.float32),
        action=np.stack([f.action for f in features]), n_subactions=np.array([f.n_subactions for f in features]),
        render_seconds=np.array([f.render_seconds for f in features]),
        perceive_seconds=np.array([f.perceive_seconds for f in features]))


def load_features(path, seed: int, use_marks: bool = True) -> list[SituationFeatures]:
    """Features saved by :func:`save_features` for the same seed, action split and code.

    Raises
    ------
    ValueError
        The file holds another seed's or split's features, or was made by other code (or by a
        version of :func:`save_features` that did not record it).
    """
    with np.load(path) as z:
        if int(z["seed"]) != seed:
            raise ValueError(f"{path}: features of scenario seed {int(z['seed'])}, not {seed}")
        if bool(z["use_marks"]) != use_marks:
            raise ValueError(f"{path}: actions split {'by marks' if z['use_marks'] else 'automatically'}; "
                             f"asked for the other split")
        code = str(z["code"]) if "code" in z.files else "unrecorded"
        if code != features_code_digest():
            raise ValueError(f"{path}: features of code {code}, not of this code ({features_code_digest()})")
        objects: list[list] = [[] for _ in z["situation"]]
        shape, color, extent = z["shape"], z["color"], z["extent"]
        for k, i in enumerate(z["owner"]):
            objects[int(i)].append((shape[k], color[k], extent[k]))
        return [SituationFeatures(str(s), objects[i], z["action"][i], int(z["n_subactions"][i]),
                                  float(z["render_seconds"][i]), float(z["perceive_seconds"][i]))
                for i, s in enumerate(z["situation"])]


def features_code_digest() -> str:
    """A digest of the source that produces the features (simulator, perception, actions cores, this module).

    Naming a cache file after it makes the cache follow the code: any change to those packages
    gives a new name, so stale features are never reused.
    """
    import hashlib
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "services"
    h = hashlib.sha256()
    for package in ("simulator", "perception", "actions"):
        for path in sorted((root / package).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    # This module too: what perceive() keeps of each object (e.g. the extent) is part of the features.
    h.update(Path(__file__).read_bytes())
    return h.hexdigest()[:16]


def features_path(cache_dir, seed: int, use_marks: bool = True):
    """Where :func:`cached_features` keeps the features of ``seed`` and this code in ``cache_dir``."""
    from pathlib import Path

    return Path(cache_dir) / f"features-seed{seed}-{'marks' if use_marks else 'auto'}-{features_code_digest()}.npz"


def cached_features(scenario: Scenario, cache_dir, *, use_marks: bool = True, workers: int = 1,
                    progress: Callable[[int], None] | None = None) -> list[SituationFeatures]:
    """:func:`extract_features`, kept in ``cache_dir`` under a name that changes with the code.

    The one feature cache: the tests' (in pytest's cache) and ``groundling experiment
    --features-cache DIR``.
    """
    path = features_path(cache_dir, scenario.seed, use_marks)
    if path.exists():
        try:
            return load_features(path, scenario.seed, use_marks)
        except (ValueError, KeyError, OSError):
            pass  # unreadable, or written by an older save_features: made again below
    features = extract_features(scenario, use_marks=use_marks, progress=progress, workers=workers)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_features(path, scenario.seed, features, use_marks)
    return features
