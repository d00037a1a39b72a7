"""Word-object corpora: the three-line format, the lexicon rule, P/R/F1 and the command."""

from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from services.grounding import corpus
from services.grounding.engine import CrossSituationalLearner

REPO = Path(__file__).resolve().parents[1]


def test_read_corpus_three_line_format():
    text = """# a comment
look at the ball
BALL DOG

# another comment

the doggie
DOG

oh

"""
    situations = list(corpus.read_corpus(text.splitlines()))
    assert situations == [
        corpus.Situation(("look", "at", "the", "ball"), ("BALL", "DOG")),
        corpus.Situation(("the", "doggie"), ("DOG",)),
        corpus.Situation(("oh",), ()),
    ]


def test_read_corpus_rejects_a_block_of_three_lines():
    with pytest.raises(ValueError, match="line 3"):
        list(corpus.read_corpus(["a b", "BALL", "extra line"]))


def test_read_gold():
    assert corpus.read_gold(["ball BALL", "", "# c", "doggie DOG"]) == {("ball", "BALL"),
                                                                    ("doggie", "DOG")}
    with pytest.raises(ValueError, match="gold line 1"):
        corpus.read_gold(["ball"])


def test_score():
    lex = [("ball", "BALL", 0.9), ("the", "DOG", 0.5), ("doggie", "DOG", 0.7)]
    s = corpus.score(lex, {("ball", "BALL"), ("doggie", "DOG"), ("kitty", "CAT"), ("dog", "DOG")})
    assert s["correct"] == 2
    assert s["precision"] == pytest.approx(2 / 3)
    assert s["recall"] == pytest.approx(2 / 4)
    assert s["f1"] == pytest.approx(2 * (2 / 3) * 0.5 / (2 / 3 + 0.5))
    assert corpus.score([], {("a", "B")})["f1"] == 0.0


def test_chance_probability_is_the_one_sided_fisher_exact_test():
    # a word heard 3 times, always with an object in view in 50 of 100 situations:
    # C(50, 3) / C(100, 3) (hypergeometric), a little below the binomial 0.5 ** 3
    p = corpus.chance_probability({"word": 3, "percept": 50, "both": 3, "situations": 100})
    assert p == pytest.approx(50 * 49 * 48 / (100 * 99 * 98))
    table = [[4, 2], [10, 84]]  # word x object: both, word only; object only, neither
    counts = {"word": 6, "percept": 14, "both": 4, "situations": 100}
    assert corpus.chance_probability(counts) == pytest.approx(
        stats.fisher_exact(table, alternative="greater")[1])
    assert corpus.chance_probability({"word": 0, "percept": 5, "both": 0, "situations": 9}) == 1.0


def synthetic(seed: int = 0, n: int = 300):
    """Objects A..E in view (two or three at a time); the speaker names one of them, wrapped in
    function words drawn from a small set."""
    rng = np.random.default_rng(seed)
    names = {"A": "apple", "B": "ball", "C": "cup", "D": "dog", "E": "egg"}
    fillers = ["look", "the", "a", "at", "is", "that", "oh", "you", "see"]
    out = []
    for _ in range(n):
        objs = list(rng.choice(list(names), size=int(rng.integers(2, 4)), replace=False))
        words = list(rng.choice(fillers, size=3)) + [names[objs[0]]]
        rng.shuffle(words)
        out.append(corpus.Situation(tuple(words), tuple(objs)))
    return out, {(w, o) for o, w in names.items()}


@pytest.mark.parametrize("seed, n", [(0, 300), (6, 60)])
def test_lexicon_on_a_synthetic_corpus_is_the_gold_lexicon(seed, n):
    # 60 situations: each name heard about 12 times, its learned confidence only ~0.5 (two or three
    # objects in view); the Fisher test still admits every name and nothing else
    situations, gold = synthetic(seed, n)
    learner = corpus.learn(situations)
    lex = corpus.lexicon(learner)
    assert {(w, o) for w, o, _ in lex} == gold
    assert all(0 < c <= 1 for _, _, c in lex)
    assert corpus.score(lex, gold)["f1"] == 1.0


def test_command_json(tmp_path):
    situations, gold = synthetic(1, 200)
    path = tmp_path / "c.txt"
    path.write_text("".join(f"{' '.join(s.words)}\n{' '.join(s.objects)}\n\n" for s in situations))
    gpath = tmp_path / "c.gold"
    gpath.write_text("".join(f"{w} {o}\n" for w, o in sorted(gold)))
    out = subprocess.run([sys.executable, "-m", "deploy.cli", "corpus", str(path), "--gold",
                          str(gpath), "--json"], cwd=REPO, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["f1"] == 1.0 and result["precision"] == 1.0 and result["recall"] == 1.0
    assert sorted((w, o) for w, o, _ in result["lexicon"]) == sorted(gold)


def test_command_reports_a_missing_file(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    corpus.add_arguments("corpus", parser)
    assert corpus.run("corpus", parser.parse_args([str(tmp_path / "none")])) == 2
    captured = capsys.readouterr()
    assert "none" in captured.err and captured.out == ""


def test_lexemes_group_inflected_forms():
    words = ["ring", "rings", "is", "i", "davids", "david", "bus", "kittycat", "kittycats", "oink"]
    assert corpus.lexemes(words) == [["david", "davids"], ["kittycat", "kittycats"],
                                     ["ring", "rings"]]
    assert corpus.lexemes(words, inflections=()) == []


def test_inflected_form_takes_its_stem_object():
    """"cups" is heard twice (too rare to pass the chance test alone), "cup" often: "cups" enters
    with the stem's object; "dogs", never with the stem's object in view, does not enter."""
    situations, _ = synthetic(2, 200)  # apple, ball, cup, dog, egg among A..E
    situations += [corpus.Situation(("cups",), ("C", "D")), corpus.Situation(("cups",), ("C",)),
                   corpus.Situation(("dogs", "oh"), ("A",)), corpus.Situation(("dogs",), ("B",))]
    learner = corpus.learn(situations)
    with_forms = {(w, o) for w, o, _ in corpus.lexicon(learner)}
    alone = {(w, o) for w, o, _ in corpus.lexicon(learner, inflections=())}
    assert ("cups", "C") in with_forms and ("cups", "C") not in alone
    assert ("cup", "C") in alone and ("dog", "D") in alone and ("dog", "D") in with_forms
    assert not any(w == "dogs" for w, _ in with_forms)


def test_chance_level_is_bonferroni_over_the_words_tested():
    situations, _ = synthetic(0, 300)
    learner = corpus.learn(situations)
    tested = len(learner.mappings()["words"])
    assert corpus.chance_level(learner) == pytest.approx(0.05 / tested)
    assert corpus.chance_level(learner, family_error=0.01) == pytest.approx(0.01 / tested)


def read_rollins(shared_data):
    root = shared_data / "corpora" / "fgt-rollins"
    with open(root / "rollins-fgt.txt") as f:
        situations = list(corpus.read_corpus(f))
    with open(root / "rollins-fgt.gold") as f:
        gold = corpus.read_gold(f)
    return situations, gold


def test_rollins_with_the_fixed_defaults(shared_data):
    situations, gold = read_rollins(shared_data)
    assert len(situations) == 619 and len(gold) == 34
    learner = corpus.learn(situations, CrossSituationalLearner())
    result = corpus.score(corpus.lexicon(learner), gold)
    # measured 21 correct of 32, P 0.656 R 0.618 F1 0.636 (docs/grounding.md; 33 pairs and 0.627
    # without one-shot words)
    assert result["correct"] == 21 and result["lexicon_size"] == 32, result
    assert result["f1"] == pytest.approx(0.636, abs=0.001), result
    # each mechanism's share, the others kept: without the inflected forms 0.533, without the
    # null word 0.576
    alone = corpus.score(corpus.lexicon(learner, inflections=()), gold)
    assert alone["f1"] == pytest.approx(0.533, abs=0.001), alone
    plain = corpus.score(corpus.lexicon(corpus.learn(situations,
                                                     CrossSituationalLearner(null_word=0.0))), gold)
    assert plain["f1"] == pytest.approx(0.576, abs=0.001), plain


def test_rollins_in_shuffled_orders(shared_data):
    """The file's order is one order of many: in 3 seeded shuffles (of the 12 in the docs, mean
    0.575) F1 stays above the association models and the Bayesian model's 0.55 on average."""
    situations, gold = read_rollins(shared_data)
    f1 = []
    for seed in range(3):
        order = list(situations)
        random.Random(seed).shuffle(order)
        f1.append(corpus.score(corpus.lexicon(corpus.learn(order)), gold)["f1"])
    assert min(f1) >= 0.5 and sum(f1) / 3 >= 0.55, f1
