"""Words as people use them: the paper-faithful vocabulary and one-shot words (perfect percepts)."""

from __future__ import annotations

from collections import Counter

import msgpack
import numpy as np
import pytest

from experiments import paper
from services.grounding.engine import CrossSituationalLearner
from services.simulator import vocabulary as V
from services.simulator.scenario import Scenario


def occurrences(scenario: Scenario) -> Counter:
    return Counter(u for sit in scenario for u in sit.units)


def test_reconstructed_vocabulary_is_the_default_and_unchanged():
    default, named = Scenario(0), Scenario(0, vocabulary="reconstructed")
    assert [s.text for s in default] == [s.text for s in named]
    assert default.lexicon() == named.lexicon() and len(default.lexicon()) == 45


def test_paper_vocabulary_words_and_frequencies():
    sc = Scenario(3, vocabulary="paper")
    lex = sc.lexicon()
    assert len(lex) == 45
    for word in ("coca cola", "lemonade", "coffee", "sweets", "bmw", "narnia"):
        assert word in lex
    assert lex["coffee"] == "shape:cup" and lex["sweets"] == "shape:box" and lex["bmw"] == "shape:toy car"
    n = occurrences(sc)
    assert n["coffee"] == n["sweets"] == 1
    shapes = [w for w, c in lex.items() if c.startswith("shape:")]
    assert len(shapes) == 25 and all(n[w] >= 4 for w in shapes if w not in ("coffee", "sweets"))
    # the counts are fixed by the vocabulary, only who says what follows the seed
    other = occurrences(Scenario(4, vocabulary="paper"))
    assert all(other[w] == n[w] for w in lex if w not in V.AUXILIARY_WORDS)
    assert [s.text for s in Scenario(4, vocabulary="paper")] != [s.text for s in sc]
    # the scenes do not depend on the words
    assert repr(Scenario(3)[7].scene) == repr(sc[7].scene) and Scenario(3)[7].action == sc[7].action


def test_assign_refuses_counts_that_do_not_add_up():
    vocab = V.Vocabulary("bad", {**V.PAPER_WORDS, ("shape", "cup"): (("cup", 3),)})
    with pytest.raises(ValueError, match="counted 3 times"):
        vocab.assign(V.combinations(), 0)


def learn(vocabulary: str, order, n: int, **params) -> tuple[CrossSituationalLearner, Scenario]:
    sc = Scenario(0, vocabulary=vocabulary)
    learner = CrossSituationalLearner(**params)
    for i in order[:n]:
        learner.partial_fit(sc[i].situation, list(sc[i].truth.values()), text=sc[i].text)
    return learner, sc


def correct(learner: CrossSituationalLearner, lexicon: dict[str, str]) -> set[str]:
    m = learner.mappings()
    aux = set(m["auxiliary"])
    return {w for w, c in lexicon.items()
            if (w in aux if c == "auxiliary" else w not in aux and m["words"].get(w, {}).get("percept") == c)}


def test_paper_vocabulary_targets_with_perfect_percepts():
    """Every word grounded right in every ordering after all 125 (ordering 0's "racer", heard 4
    times, first grounded in an action by its early evidence, is put right by the senses rule:
    the toy car was in view at each of its hearings); at 60/40 every word heard but at most one."""
    sc = Scenario(0, vocabulary="paper")
    lexicon = sc.lexicon()
    full, split = [], []
    for order in paper.orderings(10, 0):
        results = paper.run_perfect_percepts(sc, order, lexicon)
        full.append(results["all"].correct_mappings)
        split.append(results["60/40"].correct_mappings)
        heard = {u for i in order[:75] for u in sc[i].units}
        assert results["60/40"].correct_mappings >= len(heard) - 1
        for m in ("shape", "color", "action"):
            assert results["60/40"].test.accuracy()[m] >= 0.9
    assert full == [45] * 10, full
    assert np.mean(split) >= 44, split


def test_one_shot_word_is_grounded_at_once_with_its_confidence():
    learner = CrossSituationalLearner()
    for i in range(30):
        colour, shape = ("red", "blue")[i % 2], ("ball", "cup", "box")[i % 3]
        learner.partial_fit(f"s{i}", [f"color:{colour}", f"shape:{shape}"], text=f"the {colour} {shape}")
    # "teacup" heard once: every other percept of its situation is explained
    learner.partial_fit("new", ["color:red", "shape:teacup"], text="the red teacup")
    entry = learner.mappings()["words"]["teacup"]
    assert entry["percept"] == "shape:teacup" and entry["count"] == 1
    assert 0.5 < entry["confidence"] <= 1.0
    assert learner.interpret(text="the teacup")["grounded"][1]["percept"] == "shape:teacup"


@pytest.mark.parametrize("one_shot_max", [2, 0])
def test_coffee_heard_once_early(one_shot_max):
    """Ordering 2 of the paper vocabulary hears "coffee" once, early: its evidence stays split
    over the cup, a colour and an action, and the rounds that reopen the percepts for synonyms
    give it the colour; read again with what is known at the end, only the cup is unexplained."""
    learner, sc = learn("paper", paper.orderings(3, 0)[2], 125, one_shot_max=one_shot_max)
    entry = learner.mappings()["words"]["coffee"]
    if one_shot_max:
        assert entry["percept"] == "shape:cup"
        assert entry["confidence"] > 0.2 and entry["count"] == 1
    else:
        assert entry["percept"] != "shape:cup"


def test_a_word_heard_first_with_nothing_known_is_grounded_once_the_rest_is_known():
    learner = CrossSituationalLearner()
    learner.partial_fit("s0", ["color:red", "shape:cup"], text="zorp blick")
    for i in range(1, 20):
        learner.partial_fit(f"s{i}", ["color:red", f"shape:x{i % 3}"], text=f"blick w{i % 3}")
    # now "blick" means red, so zorp's one hearing leaves only the cup unexplained
    assert learner.mappings()["words"]["zorp"]["percept"] == "shape:cup"
    # heard twice more with another unnamed shape and no cup: the grounding is undone
    learner.partial_fit("s98", ["color:red", "shape:jug"], text="zorp blick")
    learner.partial_fit("s99", ["color:red", "shape:jug"], text="blick zorp")
    assert learner.mappings()["words"]["zorp"]["percept"] == "shape:jug"


def test_level_percepts_leave_a_new_word_ungrounded():
    learner = CrossSituationalLearner()
    learner.partial_fit("s0", ["color:red", "shape:cup"], text="zorp blick")
    # two percepts, nothing known: level, so neither is chosen by a name tie-break
    assert "zorp" not in learner.mappings()["words"] and "blick" not in learner.mappings()["words"]


def test_two_hearings_agree_on_the_percept_they_share():
    learner = CrossSituationalLearner()
    learner.partial_fit("a", ["color:red", "shape:cup", "action:push"], text="dax")
    learner.partial_fit("b", ["color:blue", "shape:cup", "action:grab"], text="dax")
    assert learner.mappings()["words"]["dax"]["percept"] == "shape:cup"


def test_one_shot_state_round_trip_and_replay():
    order = paper.orderings(1, 0)[0]
    a, sc = learn("paper", order, 60)
    b = CrossSituationalLearner.from_state(msgpack.unpackb(msgpack.packb(a.get_state())))
    assert b.mappings() == a.mappings()
    for i in order[60:]:
        for learner in (a, b):
            learner.partial_fit(sc[i].situation, list(sc[i].truth.values()), text=sc[i].text)
    assert b.mappings() == a.mappings() and b.get_state() == a.get_state()
    # a replay of the same log that reads the mappings at other times ends in the same mappings
    c = CrossSituationalLearner()
    for k, i in enumerate(order):
        c.partial_fit(sc[i].situation, list(sc[i].truth.values()), text=sc[i].text)
        if k % 7 == 0:
            c.mappings()
    assert c.mappings() == a.mappings()


def test_paper_mode_has_no_one_shot_rule():
    learner = CrossSituationalLearner("paper")
    learner.partial_fit("a", ["color:red", "shape:cup"], text="dax")
    assert learner.mappings()["words"]["dax"]["percept"] in ("color:red", "shape:cup")


def test_further_sense_rule():
    from services.grounding.senses import further_sense

    # heard 3 times with its percept 0, twice without it, the box (5) in view both times
    assert further_sense([[0, 1], [0, 2], [0, 3], [5, 1], [5, 2]], 0, 2) == (5, False)
    assert further_sense([[0, 1], [5, 1]], 0, 2) == (-1, False)       # one hearing without it: too few
    assert further_sense([[0], [5, 1], [6, 2]], 0, 2) == (-1, False)  # nothing in common
    assert further_sense([[0], [5, 1], [5, 1]], 0, 2) == (-1, False)  # two in common: not one sense
    assert further_sense([[0], [0, 1]], 0, 2) == (-1, False)          # always with its percept
    # 5 in view at every hearing: it replaces the first sense
    assert further_sense([[0, 5], [5, 1], [5, 2]], 0, 2) == (5, True)
    # the hearings without 0 share 5 and 1, but only 5 was in view every time
    assert further_sense([[0, 5], [5, 1], [5, 1]], 0, 2) == (5, True)


@pytest.mark.parametrize("vocabulary", ["homonyms", "paper", "reconstructed"])
def test_homonyms_get_both_senses_and_no_other_word_gets_a_false_one(vocabulary):
    for order in paper.orderings(3, 0):
        learner, sc = learn(vocabulary, order, 125)
        senses = sc.senses()
        m = learner.mappings()
        for word, entry in m["words"].items():
            got = [s["percept"] for s in entry["senses"]]
            assert got[0] == entry["percept"]
            if word in senses:
                assert set(got) <= set(senses[word]), (word, got)
                if len(senses[word]) > 1:
                    assert set(got) == set(senses[word]), (word, got)
        if vocabulary == "homonyms":
            assert {w for w, cs in senses.items() if len(cs) > 1} == {"chocolate", "lemon", "milk"}
            # the synonyms of the homonyms' concepts still ground
            assert correct(learner, {w: cs[0] for w, cs in senses.items() if len(cs) == 1}) == {
                w for w, cs in senses.items() if len(cs) == 1}


def test_senses_survive_the_state_and_follow_a_relabel():
    order = paper.orderings(1, 0)[0]
    a, sc = learn("homonyms", order, 125)
    b = CrossSituationalLearner.from_state(msgpack.unpackb(msgpack.packb(a.get_state())))
    assert b.mappings() == a.mappings()
    entry = a.mappings()["words"]["chocolate"]
    second = entry["senses"][1]["percept"]
    # every situation with the second sense in view relabeled to a new percept: the sense moves
    for i in order:
        if second in sc[i].truth.values():
            a.relabel(sc[i].situation, ["shape:new" if p == second else p for p in sc[i].truth.values()])
    assert [s["percept"] for s in a.mappings()["words"]["chocolate"]["senses"]][1] == "shape:new"
