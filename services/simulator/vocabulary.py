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

That reconstruction is the default (``"reconstructed"``). :data:`VOCABULARIES` also holds the
paper-faithful one (``"paper"``: five synonyms per shape, among them the words the paper names,
and fixed uneven word frequencies, "coffee" and "sweets" heard once in the 125 situations) and the
same with homonyms (``"homonyms"``: "chocolate", "lemon" and "milk" name a colour and a shape).
:meth:`Vocabulary.assign` gives every situation of a scenario its words.

Concepts are ``(modality, name)`` pairs such as ``("shape", "bottle")``; the auxiliary words map
to ``AUXILIARY``. "Perfect percepts" name a concept by its index in its modality's list
(``"shape:0"`` is the bottle), the form the clustering stage publishes.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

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
    """A generated instruction: its text, its units (multiword synonyms kept as one unit) and the
    frame slot of each unit (``"action"``, ``"the"``, ``"color"``, ...)."""

    text: str
    tokens: tuple[str, ...]
    slots: tuple[str, ...] = ()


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

    def sentence(self, combination: Combination, fill: dict[str, str] | None = None) -> Sentence:
        """An instruction describing ``combination``: the frame drawn at random, and the words of
        ``fill`` (slot -> word, :meth:`Vocabulary.assign`) or else drawn at random."""
        frame = FRAMES[1] if self._rng.random() < self.please_probability else FRAMES[0]
        if fill is None:
            fill = {
                "shape": self.synonym(("shape", combination.shape)),
                "color": self.synonym(("color", combination.color)),
                "action": self.synonym(("action", combination.action)),
            }
        tokens = tuple(fill.get(slot, slot) for slot in frame)
        return Sentence(text=" ".join(tokens), tokens=tokens, slots=frame)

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


#: Paper-faithful synonyms with how often each is said among the 25 situations of its concept
#: (Roesler 2020 names coca cola and lemonade for the bottle, coffee for the cup, sweets for the
#: box, bmw for the toy car and narnia for the book; the others are chosen here). Uneven on
#: purpose: "coffee" and "sweets" are said once in the 125 situations, every other shape word at
#: least 4 times, every colour and action word at least 6 times.
PAPER_WORDS: dict[tuple[str, str], tuple[tuple[str, int], ...]] = {
    ("shape", "bottle"): (("bottle", 7), ("coca cola", 6), ("lemonade", 4), ("soda", 4), ("water", 4)),
    ("shape", "cup"): (("cup", 10), ("mug", 6), ("tea", 4), ("glass", 4), ("coffee", 1)),
    ("shape", "box"): (("box", 10), ("carton", 6), ("package", 4), ("chocolates", 4), ("sweets", 1)),
    ("shape", "toy car"): (("toy car", 8), ("bmw", 5), ("vehicle", 4), ("automobile", 4), ("racer", 4)),
    ("shape", "book"): (("book", 8), ("narnia", 5), ("novel", 4), ("notebook", 4), ("story", 4)),
    ("color", "yellow"): (("yellow", 17), ("golden", 8)),
    ("color", "pink"): (("pink", 18), ("rose", 7)),
    ("color", "brown"): (("brown", 25),),
    ("color", "red"): (("red", 16), ("crimson", 9)),
    ("color", "white"): (("white", 25),),
    ("action", "lift up"): (("lift up", 17), ("raise", 8)),
    ("action", "grab"): (("grab", 15), ("take", 10)),
    ("action", "push"): (("push", 18), ("shove", 7)),
    ("action", "pull"): (("pull", 16), ("drag", 9)),
    ("action", "move"): (("move", 19), ("shift", 6)),
}

#: The paper-faithful words with three homonyms, each naming a colour and a shape: "chocolate"
#: (brown; the box, for "chocolates"), "lemon" (yellow, for "golden"; the bottle, for "lemonade"),
#: "milk" (white; the cup, for "tea"). The frequencies stay those of :data:`PAPER_WORDS`.
HOMONYM_WORDS: dict[tuple[str, str], tuple[tuple[str, int], ...]] = {
    **PAPER_WORDS,
    ("shape", "bottle"): (("bottle", 7), ("coca cola", 6), ("lemon", 4), ("soda", 4), ("water", 4)),
    ("shape", "cup"): (("cup", 10), ("mug", 6), ("milk", 4), ("glass", 4), ("coffee", 1)),
    ("shape", "box"): (("box", 10), ("carton", 6), ("package", 4), ("chocolate", 4), ("sweets", 1)),
    ("color", "yellow"): (("yellow", 17), ("lemon", 8)),
    ("color", "brown"): (("brown", 17), ("chocolate", 8)),
    ("color", "white"): (("white", 17), ("milk", 8)),
}


@dataclass(frozen=True)
class Vocabulary:
    """A tutor's vocabulary: the words of every concept and how they are drawn.

    Parameters
    ----------
    name : str
    words : dict of concept -> tuple of (word, count)
        A concept's words; ``count`` is how many of the concept's situations use the word (the
        counts of a concept sum to its number of situations, 25 in the 125-situation scenario),
        or None for every word: each situation draws one uniformly (:class:`SentenceGenerator`).
    """

    name: str
    words: dict[tuple[str, str], tuple[tuple[str, int | None], ...]] = field(repr=False)

    @property
    def counted(self) -> bool:
        """Whether the words' frequencies are fixed (else drawn uniformly per situation)."""
        return all(n is not None for ws in self.words.values() for _, n in ws)

    def senses(self) -> dict[str, tuple[tuple[str, str | None], ...]]:
        """Every word -> the concepts it names, in concept order (two or more for a homonym);
        auxiliary words -> ``(AUXILIARY,)``."""
        out: dict[str, tuple] = {}
        for concept, words in self.words.items():
            for word, _ in words:
                out[word] = out.get(word, ()) + (concept,)
        for word in AUXILIARY_WORDS:
            out[word] = (AUXILIARY,)
        return out

    def homonyms(self) -> list[str]:
        """The words that name more than one concept."""
        return [w for w, cs in self.senses().items() if len(cs) > 1]

    def assign(self, combos: Sequence[Combination], seed: int) -> list[dict[str, str]]:
        """The words of every situation of a scenario whose word counts are fixed.

        Parameters
        ----------
        combos : sequence of Combination
            The scenario's situations in presentation order.
        seed : int
            Which situation of a concept gets which of its words (a seeded shuffle of the
            concept's words, each repeated ``count`` times).

        Returns
        -------
        fills : list of dict
            Per situation, slot (``"shape"``, ``"color"``, ``"action"``) -> word.

        Raises
        ------
        ValueError
            The counts of a concept do not add up to its number of situations.
        """
        fills: list[dict[str, str]] = [{} for _ in combos]
        for k, (concept, words) in enumerate(self.words.items()):
            modality, name = concept
            where = [i for i, c in enumerate(combos) if getattr(c, modality) == name]
            pool = [w for w, n in words for _ in range(int(n))]
            if len(pool) != len(where):
                raise ValueError(f"{self.name}: the words of {concept} are counted {len(pool)} times "
                                 f"for {len(where)} situations")
            order = np.random.default_rng([seed, 7, k]).permutation(len(pool))
            for i, j in zip(where, order):
                fills[i][modality] = pool[int(j)]
        return fills


VOCABULARIES: dict[str, Vocabulary] = {
    "reconstructed": Vocabulary("reconstructed", {c: tuple((w, None) for w in ws) for c, ws in SYNONYMS.items()}),
    "paper": Vocabulary("paper", PAPER_WORDS),
    "homonyms": Vocabulary("homonyms", HOMONYM_WORDS),
}
DEFAULT_VOCABULARY = "reconstructed"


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
