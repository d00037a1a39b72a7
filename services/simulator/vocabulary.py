"""The tutor's vocabulary of the paper's experiment, its sentence frames, and the ground truth.

The experiment (Roesler 2020, Tables 1 and 2) has five shapes (bottle, cup, box, toy car, book),
five colours (yellow, pink, brown, red, white) and five actions (lift up, grab, push, pull, move);
every one of the 125 shape x colour x action combinations is one situation, and the tutor
describes it with the frame "action the colour shape" or "please action the colour shape", picking
one synonym per concept.

The paper's Table 1 (its exact synonym lists) could not be retrieved here, so the synonyms below are
a plausible reconstruction with the properties the paper describes: 45 words in all, 43 content
words (shape 16, colour 12, action 15) plus the two auxiliary words "the" and "please", with
multiword units ("lift up", "coca cola", "toy car") whose words never occur apart, so that the
learner has phrases to discover. No word belongs to two concepts.

Concepts are ``(modality, name)`` pairs such as ``("shape", "bottle")``; the auxiliary words map
to ``AUXILIARY``. "Perfect percepts" name a concept by its index in its modality's list
(``"shape:0"`` is the bottle), the form the clustering stage publishes.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

MODALITIES: tuple[str, ...] = ("shape", "color", "action")

SHAPES: tuple[str, ...] = ("bottle", "cup", "box", "toy car", "book")
COLORS: tuple[str, ...] = ("yellow", "pink", "brown", "red", "white")
ACTIONS: tuple[str, ...] = ("lift up", "grab", "push", "pull", "move")

CONCEPTS: dict[str, tuple[str, ...]] = {"shape": SHAPES, "color": COLORS, "action": ACTIONS}

#: Synonyms per concept; the first one is the concept's own name.
SYNONYMS: dict[tuple[str, str], tuple[str, ...]] = {
    ("shape", "bottle"): ("bottle", "coke", "coca cola", "soda"),
    ("shape", "cup"): ("cup", "mug", "glass"),
    ("shape", "box"): ("box", "carton", "package"),
    ("shape", "toy car"): ("toy car", "vehicle", "automobile"),
    ("shape", "book"): ("book", "novel", "notebook"),
    ("color", "yellow"): ("yellow", "golden"),
    ("color", "pink"): ("pink", "rose"),
    ("color", "brown"): ("brown", "tan"),
    ("color", "red"): ("red", "crimson", "scarlet"),
    ("color", "white"): ("white", "ivory", "snowy"),
    ("action", "lift up"): ("lift up", "raise", "hoist"),
    ("action", "grab"): ("grab", "grasp", "take"),
    ("action", "push"): ("push", "shove", "nudge"),
    ("action", "pull"): ("pull", "drag", "tug"),
    ("action", "move"): ("move", "shift", "relocate"),
}

AUXILIARY = ("auxiliary", None)
AUXILIARY_WORDS: tuple[str, ...] = ("the", "please")

#: The two sentence frames; each slot is filled with one synonym of the situation's concept.
FRAMES: tuple[tuple[str, ...], ...] = (
    ("action", "the", "color", "shape"),
    ("please", "action", "the", "color", "shape"),
)


def ground_truth() -> dict[str, tuple[str, str | None]]:
    """Every word's meaning: word -> ``(modality, concept)``, auxiliary words -> ``AUXILIARY``."""
    truth: dict[str, tuple[str, str | None]] = {}
    for concept, words in SYNONYMS.items():
        for word in words:
            truth[word] = concept
    for word in AUXILIARY_WORDS:
        truth[word] = AUXILIARY
    return truth


def vocabulary() -> list[str]:
    """All 45 words (content words first, in concept order, then the auxiliary words)."""
    return list(ground_truth())


@dataclass(frozen=True)
class Combination:
    """One situation of the experiment: the shape, colour and action shown (concept names)."""

    shape: str
    color: str
    action: str

    def concepts(self) -> list[tuple[str, str]]:
        return [("shape", self.shape), ("color", self.color), ("action", self.action)]


def combinations() -> list[Combination]:
    """The 125 shape x colour x action combinations, in a fixed order."""
    return [Combination(s, c, a) for s, c, a in itertools.product(SHAPES, COLORS, ACTIONS)]


def percept_of(concept: tuple[str, str]) -> str:
    """The perfect percept ID of a concept, e.g. ``("shape", "bottle") -> "shape:0"``."""
    modality, name = concept
    return f"{modality}:{CONCEPTS[modality].index(name)}"


def concept_of_percept(percept: str) -> tuple[str, str]:
    """Inverse of :func:`percept_of` for perfect percepts."""
    modality, _, index = percept.partition(":")
    return modality, CONCEPTS[modality][int(index)]


def perfect_percepts(combination: Combination) -> list[str]:
    """The percepts a perfect perception would report for a situation (shape, colour, action)."""
    return [percept_of(c) for c in combination.concepts()]


@dataclass(frozen=True)
class Sentence:
    """A generated instruction: its text and its units (multiword synonyms kept as one unit)."""

    text: str
    tokens: tuple[str, ...]


class SentenceGenerator:
    """Seeded generator of the tutor's instructions.

    Parameters
    ----------
    seed : int
        Seed of the generator; the same seed gives the same sentences in the same order.
    please_probability : float, default 0.5
        Probability of the frame "please action the colour shape" instead of "action the colour
        shape".
    """

    def __init__(self, seed: int = 0, please_probability: float = 0.5):
        self._rng = np.random.default_rng(seed)
        self.please_probability = float(please_probability)

    def synonym(self, concept: tuple[str, str]) -> str:
        """One synonym of ``concept``, uniformly at random."""
        words = SYNONYMS[concept]
        return words[int(self._rng.integers(len(words)))]

    def sentence(self, combination: Combination) -> Sentence:
        """An instruction describing ``combination``, words drawn at random."""
        frame = FRAMES[1] if self._rng.random() < self.please_probability else FRAMES[0]
        fill = {
            "shape": self.synonym(("shape", combination.shape)),
            "color": self.synonym(("color", combination.color)),
            "action": self.synonym(("action", combination.action)),
        }
        tokens = tuple(fill.get(slot, slot) for slot in frame)
        return Sentence(text=" ".join(tokens), tokens=tokens)

    def permutation(self, n: int) -> list[int]:
        """A random ordering of ``range(n)`` from this generator."""
        return [int(i) for i in self._rng.permutation(n)]


def scenario(seed: int) -> Iterator[tuple[Combination, Sentence]]:
    """The paper's scenario: all 125 combinations in a seeded random order, one sentence each."""
    gen = SentenceGenerator(seed)
    combos = combinations()
    for i in gen.permutation(len(combos)):
        yield combos[i], gen.sentence(combos[i])


def sentence_concepts(tokens: Sequence[str]) -> list[tuple[str, str | None]]:
    """The ground-truth meaning of each unit of a generated sentence."""
    truth = ground_truth()
    return [truth[t] for t in tokens]


def correct_mappings(mappings: dict) -> int:
    """Words of a learner's ``mappings()`` grounded in their concept's perfect percept; auxiliary
    words count when they are flagged auxiliary (and a content word flagged auxiliary does not)."""
    truth = ground_truth()
    aux = set(mappings["auxiliary"])
    n = 0
    for word, concept in truth.items():
        if concept == AUXILIARY:
            n += word in aux
        else:
            entry = mappings["words"].get(word)
            n += entry is not None and word not in aux and entry["percept"] == percept_of(concept)
    return n


def held_out_accuracy(interpret: Callable[[str], dict],
                      situations: Iterable[tuple[Combination, Sentence]]) -> dict[str, float]:
    """Per modality, the share of the held-out sentences' content words grounded in their concept's
    perfect percept.

    Parameters
    ----------
    interpret : callable str -> dict
        A learner's interpretation of a sentence's text (``{"grounded": [{"token", "percept"}, ...]}``,
        as ``CrossSituationalLearner.interpret(text=...)`` answers).
    situations : iterable of (Combination, Sentence)
        The held-out situations.

    Returns
    -------
    dict modality -> float
        Correct over heard; NaN for a modality no held-out sentence names.
    """
    hits = {m: [0, 0] for m in MODALITIES}
    for _, sentence in situations:
        got = {g["token"]: g["percept"] for g in interpret(sentence.text)["grounded"]}
        for token, concept in zip(sentence.tokens, sentence_concepts(sentence.tokens)):
            if concept == AUXILIARY:
                continue
            # a phrase heard too rarely to be learned is read word by word: right only if every
            # one of its words grounds in the phrase's percept
            parts = [token] if token in got else token.split()
            hits[concept[0]][1] += 1
            hits[concept[0]][0] += all(got.get(w) == percept_of(concept) for w in parts)
    return {m: h / t if t else float("nan") for m, (h, t) in hits.items()}
