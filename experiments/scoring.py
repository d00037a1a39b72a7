"""The experiment's scoring rules: majority concepts of percepts, correct and false mappings,
held-out accuracy per modality, and the percept clusters against the truth (docs/experiment.md, "Scoring")."""
from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from services.simulator.scenario import AUXILIARY, Situation

MODALITY_KEYS = ("shape", "color", "action", "auxiliary")
ACCURACY_KEYS = MODALITY_KEYS + ("sentence",)
SPLITS = ("all", "60/40")
TRAIN_SHARE = 0.6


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
    """(correct, false) mappings of the vocabulary ``lexicon`` (word -> concept); see docs/experiment.md.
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
    curves: dict[str, dict[str, list[int]]] = field(default_factory=dict)  # several objects: learner -> curves
    referents: dict[str, dict] = field(default_factory=dict)  # several objects: learner -> resolution tallies
    feedback: dict = field(default_factory=dict)  # the same ordering with a simulated tutor (run_experiment)



def occurrences(situations: Sequence[Situation]) -> Counter:
    return Counter(u for sit in situations for u in sit.units)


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
