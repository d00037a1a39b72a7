"""Learning from a word-object corpus: reading, streaming through the learner, scoring a lexicon.

Corpus format (the common three-line format of cross-situational word-learning corpora): an
utterance line (words separated by spaces), a line of the objects in view, a blank line; a line
starting with ``#`` is a comment. Gold file: one ``word OBJECT`` pair a line.

Every situation goes through :class:`~services.grounding.engine.CrossSituationalLearner` once, in
order (online, single pass), its objects as percepts of one modality (``"object:BOOK"``). The
lexicon is read from the learner by :func:`lexicon` (one rule, fixed defaults, documented in
docs/grounding.md), and scored against the gold pairs by :func:`score`.

Also the ``groundling corpus FILE [--gold GOLD] [--json]`` subcommand.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from scipy.stats import hypergeom

from services.grounding.engine import CrossSituationalLearner

MODALITY = "object"

#: The lexicon rule's defaults (see :func:`lexicon`); fixed, not tuned per corpus. No confidence
#: floor: the learner's confidence of a perfectly learned word is bounded by how many objects are in
#: view beside its referent (about 1/2 with two or three objects), so a floor would depend on the corpus.
MIN_CONFIDENCE = 0.0
#: The chance test is one test per grounded word, hundreds on a natural corpus: its level is the
#: family-wise error rate ``FAMILY_ERROR`` shared out over the tests (Bonferroni), so that the
#: lexicon as a whole admits a chance pair with probability at most 5 %.
FAMILY_ERROR = 0.05
#: Inflectional suffixes folded by the lexicon rule (English plural and possessive ``-s``), and the
#: shortest stem folded (so that "is", "as", "us" are not read as inflections of "i", "a", "u").
INFLECTIONS = ("s",)
MIN_STEM = 3


@dataclass(frozen=True)
class Situation:
    """One corpus situation: the utterance's words and the objects in view."""

    words: tuple[str, ...]
    objects: tuple[str, ...]


def read_corpus(lines: Iterable[str]) -> Iterator[Situation]:
    """Parse the three-line format.

    Parameters
    ----------
    lines : iterable of str
        The file's lines.

    Yields
    ------
    situation : Situation
        One per utterance/objects pair, in file order. A block with an utterance and no object line
        yields a situation with no objects; a malformed block (more than two lines) raises
        ValueError naming the line.
    """
    block: list[tuple[int, str]] = []

    def flush() -> Iterator[Situation]:
        if not block:
            return
        if len(block) > 2:
            raise ValueError(f"line {block[2][0]}: a situation has two lines (utterance, objects), "
                             f"found {len(block)}")
        words = tuple(block[0][1].split())
        objects = tuple(block[1][1].split()) if len(block) == 2 else ()
        yield Situation(words, objects)

    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if text.startswith("#"):
            continue
        if not text:
            yield from flush()
            block = []
            continue
        block.append((number, text))
    yield from flush()


def read_gold(lines: Iterable[str]) -> set[tuple[str, str]]:
    """Parse a gold lexicon: one ``word OBJECT`` pair a line (``#`` comments, blank lines ignored)."""
    gold: set[tuple[str, str]] = set()
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        parts = text.split()
        if len(parts) != 2:
            raise ValueError(f"gold line {number}: expected 'word OBJECT', got {text!r}")
        gold.add((parts[0], parts[1]))
    return gold


def read_corpus_and_gold(corpus_path, gold_path) -> tuple[list[Situation], set[tuple[str, str]]]:
    """A corpus file's situations (:func:`read_corpus`) and its gold lexicon (:func:`read_gold`)."""
    with open(corpus_path, encoding="utf-8") as f:
        situations = list(read_corpus(f))
    with open(gold_path, encoding="utf-8") as f:
        return situations, read_gold(f)


def learn(situations: Iterable[Situation], learner: CrossSituationalLearner | None = None
          ) -> CrossSituationalLearner:
    """Stream the situations through a learner (default parameters unless one is given)."""
    learner = learner if learner is not None else CrossSituationalLearner()
    for i, s in enumerate(situations):
        learner.partial_fit(f"corpus-{i}", [f"{MODALITY}:{o}" for o in s.objects],
                            tokens=s.words)
    return learner


def chance_probability(counts: dict) -> float:
    """Probability of co-occurring at least this often by chance: one-sided Fisher exact test.

    The 2x2 table of the word (heard or not) against the object (in view or not) over the ``N``
    situations learned: with the word heard in ``n`` situations and the object in view in ``m``,
    were the two unrelated, the co-occurrences ``X`` would be hypergeometric, and the word and the
    object co-occur ``k`` or more times with probability ``P(X >= k)`` (the p-value of
    ``scipy.stats.fisher_exact(..., alternative="greater")``).
    """
    n, k, total, m = counts["word"], counts["both"], counts["situations"], counts["percept"]
    if n == 0 or total == 0 or k == 0:
        return 1.0
    return float(hypergeom.sf(k - 1, total, min(m, total), min(n, total)))


def chance_level(learner: CrossSituationalLearner, min_confidence: float = MIN_CONFIDENCE,
                 family_error: float = FAMILY_ERROR) -> float:
    """The chance test's level: ``family_error`` over the number of grounded words tested.

    Returns
    -------
    max_chance : float
        Bonferroni's per-test level for the words whose confidence reaches ``min_confidence``.
    """
    tested = sum(e["confidence"] >= min_confidence for e in learner.mappings()["words"].values())
    return family_error / max(tested, 1)


def lexicon(learner: CrossSituationalLearner, min_confidence: float = MIN_CONFIDENCE,
            max_chance: float | None = None, inflections: Sequence[str] = INFLECTIONS,
            family_error: float = FAMILY_ERROR) -> list[tuple[str, str, float]]:
    """The learned lexicon, read by one rule.

    1. A grounded word enters with the object the learner maps it to when co-occurring with the
       object as often as it did would happen by chance with probability at most ``max_chance``
       (:func:`chance_probability`, a one-sided Fisher exact test on the word x object table) and
       its mapping's confidence is at least ``min_confidence`` (default 0: no floor, see
       ``MIN_CONFIDENCE``). ``max_chance`` None (default): Bonferroni's level,
       ``family_error`` over the number of words tested (:func:`chance_level`). Auxiliary and
       non-referential words are not grounded, so they never enter.
    2. Inflected forms are one lexeme (:func:`lexemes`): a grounded word and its forms with an
       inflectional suffix ("kittycat", "kittycats"). When a member of a lexeme entered by (1),
       the lexeme's object is that of its most often heard member that entered, and every grounded
       member that co-occurred with the object at least once enters with it (with the deciding
       member's confidence); a member that entered with another object gives way. Rarely heard
       forms thus borrow their stem's evidence, as a learner who knows the plural ending would.
       ``inflections=()`` disables this step.

    Objects are given without their modality prefix.

    Returns
    -------
    lexicon : list of (word, object, confidence)
        Sorted by decreasing confidence, then word.
    """
    words = learner.mappings()["words"]
    if max_chance is None:
        max_chance = chance_level(learner, min_confidence, family_error)
    entered: dict[str, tuple[str, float]] = {}
    for word, entry in words.items():
        if entry["confidence"] < min_confidence:
            continue
        if chance_probability(learner.cooccurrence(word, entry["percept"])) > max_chance:
            continue
        entered[word] = (entry["percept"], float(entry["confidence"]))
    final = dict(entered)
    for members in lexemes(words, inflections):
        known = [w for w in members if w in entered]
        if not known:
            continue
        # the most often heard member decides (ties: the shorter, i.e. the stem)
        lead = min(known, key=lambda w: (-learner.cooccurrence(w, entered[w][0])["word"], len(w), w))
        percept, conf = entered[lead]
        for w in members:
            final.pop(w, None)
            if learner.cooccurrence(w, percept)["both"] >= 1:
                final[w] = (percept, conf)
    out = [(w, p.split(":", 1)[-1], c) for w, (p, c) in final.items()]
    out.sort(key=lambda t: (-t[2], t[0]))
    return out


def lexemes(words: Iterable[str], inflections: Sequence[str] = INFLECTIONS,
            min_stem: int = MIN_STEM) -> list[list[str]]:
    """Group words with their inflected forms: ``w`` and ``w + suffix`` for each suffix.

    Parameters
    ----------
    words : iterable of str
        The vocabulary (e.g. the grounded words).
    inflections : sequence of str
        Suffixes; a word ``stem + suffix`` with ``stem`` in ``words`` and at least ``min_stem``
        characters long joins the stem's group.

    Returns
    -------
    groups : list of list of str
        Groups of two or more words, the stem first, in name order.
    """
    vocab = set(words)
    groups: dict[str, list[str]] = {}
    for w in sorted(vocab):
        for suffix in inflections:
            stem = w[:-len(suffix)] if suffix and w.endswith(suffix) else None
            if stem is not None and len(stem) >= min_stem and stem in vocab:
                groups.setdefault(stem, [stem]).append(w)
                break
    return [groups[k] for k in sorted(groups)]


def score(lex: Iterable[tuple[str, str, float]], gold: set[tuple[str, str]]) -> dict:
    """Precision (correct / lexicon pairs), recall (correct / gold pairs) and F1."""
    pairs = {(w, o) for w, o, _ in lex}
    correct = len(pairs & gold)
    precision = correct / len(pairs) if pairs else 0.0
    recall = correct / len(gold) if gold else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "correct": correct,
            "lexicon_size": len(pairs), "gold_size": len(gold)}


# ---------------------------------------------------------------------------- command line
def add_arguments(name: str, parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", type=Path, help="corpus in the three-line format")
    parser.add_argument("--gold", type=Path, help="gold lexicon (word OBJECT a line): print P/R/F1")
    parser.add_argument("--min-confidence", type=float, default=MIN_CONFIDENCE,
                        help="lexicon rule: minimum confidence")
    parser.add_argument("--max-chance", type=float, default=None,
                        help="lexicon rule: maximum chance probability of a pair (when not given: "
                             "--family-error over the number of words tested)")
    parser.add_argument("--family-error", type=float, default=FAMILY_ERROR,
                        help="lexicon rule: family-wise chance level")
    parser.add_argument("--no-inflections", action="store_true",
                        help="lexicon rule: do not fold inflected forms (-s) into one lexeme")
    parser.add_argument("--mode", choices=("refined", "paper"), default="refined",
                        help="learner mode")
    parser.add_argument("--json", action="store_true", help="one JSON document on stdout")


def run(name: str, args) -> int:
    try:
        with open(args.file, encoding="utf-8") as f:
            situations = list(read_corpus(f))
        gold = None
        if args.gold is not None:
            with open(args.gold, encoding="utf-8") as f:
                gold = read_gold(f)
    except (OSError, ValueError) as exc:
        print(f"groundling corpus: {exc}", file=sys.stderr)
        return 2
    start = time.perf_counter()
    learner = learn(situations, CrossSituationalLearner(args.mode))
    max_chance = (args.max_chance if args.max_chance is not None
                  else chance_level(learner, args.min_confidence, args.family_error))
    lex = lexicon(learner, args.min_confidence, max_chance,
                  () if args.no_inflections else INFLECTIONS)
    seconds = time.perf_counter() - start
    result: dict = {"situations": len(situations), "seconds": seconds, "max_chance": max_chance,
                    "lexicon": [[w, o, round(c, 4)] for w, o, c in lex]}
    if gold is not None:
        result.update(score(lex, gold))
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"{len(situations)} situations learned in {seconds * 1000:.0f} ms "
          f"(mode {args.mode}); lexicon of {len(lex)} pairs (confidence >= {args.min_confidence}, "
          f"chance <= {max_chance:.3g}):")
    for w, o, c in lex:
        mark = ""
        if gold is not None:
            mark = "  correct" if (w, o) in gold else "  -"
        print(f"  {w:<16} {o:<12} {c:.3f}{mark}")
    if gold is not None:
        print(f"precision {result['precision']:.3f}  recall {result['recall']:.3f}  "
              f"F1 {result['f1']:.3f}  ({result['correct']} correct of {len(lex)}; "
              f"{result['gold_size']} gold pairs)")
    return 0
