"""The cross-situational learner on the paper's vocabulary with perfect percepts, and its mechanics."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from services.grounding.engine import CrossSituationalLearner
from services.grounding.selection import (exclusive_rounds, exclusive_rounds_reference,
                                          sort_pairs)
from services.simulator import vocabulary as V

TRUTH = V.ground_truth()
SEEDS = range(10)


def run(mode: str, seed: int, fraction: float = 1.0, use_tokens: bool = False):
    """Learn the first ``fraction`` of one seeded scenario; interpret the held-out rest."""
    learner = CrossSituationalLearner(mode)
    situations = list(V.scenario(seed))
    n = int(round(fraction * len(situations)))
    for i, (combo, sentence) in enumerate(situations[:n]):
        kwargs = {"tokens": sentence.tokens} if use_tokens else {"text": sentence.text}
        assert learner.partial_fit(f"s{i}", V.perfect_percepts(combo), **kwargs)
    accuracy = V.held_out_accuracy(lambda text: learner.interpret(text=text), situations[n:])
    return learner.mappings(), accuracy


def test_vocabulary_has_45_words_and_125_combinations():
    words = V.vocabulary()
    assert len(words) == len(set(words)) == 45
    assert {"lift up", "coca cola", "toy car", "the", "please"} <= set(words)
    assert len(V.combinations()) == 125
    assert TRUTH["coke"] == ("shape", "bottle") and TRUTH["the"] == V.AUXILIARY


@pytest.mark.parametrize("use_tokens", [False, True])
def test_default_mode_grounds_all_45_words_in_each_of_10_orderings(use_tokens):
    for seed in SEEDS:
        m, _ = run("refined", seed, use_tokens=use_tokens)
        assert V.correct_mappings(m) == 45, (seed, m["words"])
        assert "the" in m["auxiliary"]
        if not use_tokens:  # phrases learned from raw text
            assert {"lift up", "coca cola", "toy car"} <= set(m["phrases"])


def test_default_mode_60_40_held_out():
    scores, acc = [], {mod: [] for mod in V.MODALITIES}
    for seed in SEEDS:
        m, accuracy = run("refined", seed, fraction=0.6)
        assert "the" in m["auxiliary"], seed
        scores.append(V.correct_mappings(m))
        for mod in V.MODALITIES:
            acc[mod].append(accuracy[mod])
    assert np.mean(scores) >= 43, scores
    for mod in V.MODALITIES:
        assert np.mean(acc[mod]) >= 0.95, (mod, acc[mod])


def test_paper_mode_figures_are_what_they_are():
    """The literal algorithm: a synonym whose percept a more frequent synonym took in the same
    round is forced onto another percept. With this vocabulary (at most four synonyms, for
    'bottle') that costs one word on all 125 situations and ~2.4 on 60/40."""
    full = [V.correct_mappings(run("paper", s)[0]) for s in SEEDS]
    split = [run("paper", s, fraction=0.6) for s in SEEDS]
    split_correct = [V.correct_mappings(m) for m, _ in split]
    assert 43 <= np.mean(full) < 45, full
    assert 41 <= np.mean(split_correct) < 44, split_correct
    refined = [V.correct_mappings(run("refined", s, fraction=0.6)[0]) for s in SEEDS]
    assert np.mean(refined) > np.mean(split_correct)


def test_no_false_auxiliary_detection_on_the_paper_scenario():
    for mode in ("refined", "paper"):
        for seed in SEEDS:
            for fraction in (1.0, 0.6):
                m, _ = run(mode, seed, fraction)
                assert set(m["auxiliary"]) <= set(V.AUXILIARY_WORDS), (mode, seed, m["auxiliary"])
                assert "the" in m["auxiliary"]


def test_algorithm_2_threshold():
    learner = CrossSituationalLearner("paper")
    # 'hello' heard in every situation, each percept seen at most twice: 6 > 2 * 2 -> auxiliary
    for i in range(6):
        learner.partial_fit(f"s{i}", [f"shape:{i % 3}"], text=f"hello w{i % 3}")
    m = learner.mappings()
    assert m["auxiliary"] == ["hello"]
    assert m["words"]["w0"]["percept"] == "shape:0"
    # at exactly twice max(PO) a word is not auxiliary
    learner = CrossSituationalLearner("paper")
    for i in range(4):
        learner.partial_fit(f"s{i}", [f"shape:{i % 2}"], text=f"hello w{i % 2}")
    assert learner.mappings()["auxiliary"] == []


def test_nonreferential_words_in_refined_mode():
    """A word heard with everything (below Algorithm 2's threshold) grounds nowhere in refined
    mode; paper mode, which has only Algorithm 2, grounds it."""
    rng = np.random.default_rng(0)
    situations = []
    for i in range(60):
        p, q = int(rng.integers(3)), int(rng.integers(3))
        text = f"w{p} um c{q}" if i % 3 else f"w{p} c{q}"
        situations.append((f"s{i}", [f"shape:{p}", f"color:{q}"], text))
    refined, paper = CrossSituationalLearner(), CrossSituationalLearner("paper")
    for s, p, t in situations:
        refined.partial_fit(s, p, text=t)
        paper.partial_fit(s, p, text=t)
    assert "um" in refined.mappings()["auxiliary"] and "um" not in refined.mappings()["words"]
    assert "um" not in paper.mappings()["auxiliary"] and "um" in paper.mappings()["words"]


def test_null_word_takes_a_percept_nobody_names():
    """An object always in view and never named (the table) ties with every single-word
    utterance's referent without the null word; with it, the table's evidence goes to the null
    word and each word grounds in its own object."""
    names = {"BALL": "ball", "CUP": "cup", "DOG": "dog"}
    objs = list(names)

    def learn(null_word):
        learner = CrossSituationalLearner(null_word=null_word)
        for i in range(36):
            o, d = objs[i % 3], objs[(i % 3 + 1 + (i // 3) % 2) % 3]
            learner.partial_fit(f"s{i}", ["object:A_TABLE", f"object:{o}", f"object:{d}"],
                                tokens=[names[o]])
        return {w: m["percept"] for w, m in learner.mappings()["words"].items()}

    assert learn(1.0) == {w: f"object:{o}" for o, w in names.items()}
    assert learn(0.0)["ball"] == "object:A_TABLE"  # the tie, broken by name


def test_state_of_version_2_loads_without_the_null_word():
    learner = CrossSituationalLearner(null_word=0.0)
    for i, (combo, sentence) in enumerate(list(V.scenario(0))[:40]):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    state = learner.get_state()
    state["version"] = 2
    del state["params"]["null_word"], state["ev_null"], state["ev_null_total"]
    state["situations"] = [row[:5] for row in state["situations"]]
    restored = CrossSituationalLearner.from_state(state)
    assert restored.params["null_word"] == 0.0
    assert restored.mappings() == learner.mappings()


def test_phrases_are_learned_substituted_and_dissolve():
    learner = CrossSituationalLearner()
    learner.partial_fit("a", ["action:0"], text="lift up the box")
    assert learner.tokenize("lift up the box") == ["lift", "up", "the", "box"]  # heard once
    learner.partial_fit("b", ["action:0"], text="please lift up it")
    assert learner.tokenize("Lift up the box") == ["lift up", "the", "box"]
    assert learner.mappings()["phrases"] == ["lift up"]
    assert "lift up" in learner.mappings()["words"]
    learner.partial_fit("c", ["action:1"], text="push up")  # 'up' heard without 'lift'
    assert learner.mappings()["phrases"] == []
    assert learner.tokenize("lift up") == ["lift", "up"]


def test_front_end_multiword_tokens_are_recognised_in_text():
    learner = CrossSituationalLearner()
    for i, (combo, sentence) in enumerate(V.scenario(2)):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), tokens=sentence.tokens)
    r = learner.interpret(text="please lift up the red toy car")
    assert r["tokens"] == ["please", "lift up", "the", "red", "toy car"]
    assert [g["percept"] for g in r["grounded"]] == [None, "action:0", None, "color:3", "shape:3"]


def test_selection_matches_the_sequential_loop():
    rng = np.random.default_rng(1)
    for trial in range(200):
        nw, npc = int(rng.integers(1, 30)), int(rng.integers(1, 10))
        e = int(rng.integers(0, nw * npc + 1))
        flat = rng.choice(nw * npc, size=e, replace=False)
        w, p = flat // npc, flat % npc
        s = rng.integers(1, 5, size=e).astype(float)  # many ties
        order = sort_pairs(w, p, s, rng.permutation(nw), rng.permutation(npc))
        fast = exclusive_rounds(w[order], p[order], nw, npc)
        slow = exclusive_rounds_reference(w[order], p[order], nw, npc)
        np.testing.assert_array_equal(fast[0], slow[0])
        np.testing.assert_array_equal(fast[1], slow[1])
        one = exclusive_rounds(w[order], p[order], nw, npc, max_rounds=1)
        np.testing.assert_array_equal(
            one[0], exclusive_rounds_reference(w[order], p[order], nw, npc, max_rounds=1)[0])


def test_exclusive_rounds_then_reopened():
    # 'a' and 'b' both co-occur most with percept 0; 'a' is stronger: round 0 gives 0 to 'a' and
    # 'b' its next percept in paper mode (count > 0 is enough); round structure is reported.
    w = np.array([0, 1, 1])
    p = np.array([0, 0, 1])
    s = np.array([5.0, 4.0, 1.0])
    order = sort_pairs(w, p, s, np.arange(2), np.arange(2))
    percept, rnd = exclusive_rounds(w[order], p[order], 2, 2)
    assert percept.tolist() == [0, 1] and rnd.tolist() == [0, 0]
    # without the weak pair, 'b' waits for round 1 and grounds as a synonym of percept 0
    percept, rnd = exclusive_rounds(np.array([0, 1]), np.array([0, 0]), 2, 1)
    assert percept.tolist() == [0, 0] and rnd.tolist() == [0, 1]


def test_ties_are_broken_by_name_not_by_arrival_order():
    situations = [(f"s{i}", [f"shape:{i % 2}"], f"x{i % 2} y{i % 2}") for i in range(8)]
    a, b = CrossSituationalLearner("paper"), CrossSituationalLearner("paper")
    for s in situations:
        a.partial_fit(s[0], s[1], text=s[2])
    for s in reversed(situations):
        b.partial_fit(s[0], s[1], text=s[2])
    assert a.mappings() == b.mappings()


def test_repeated_situation_changes_nothing():
    learner = CrossSituationalLearner()
    assert learner.partial_fit("s1", ["shape:0", "color:1"], text="grab the red cup")
    before = learner.get_state()
    assert not learner.partial_fit("s1", ["shape:2"], text="something else")
    assert learner.get_state() == before
    assert learner.n_situations == 1


@pytest.mark.parametrize("mode", ["refined", "paper"])
def test_relabel_updates_counts_like_learning_the_corrected_labels(mode):
    situations = list(V.scenario(3))[:60]
    wrong = CrossSituationalLearner(mode)
    right = CrossSituationalLearner(mode)
    swapped = {"shape:0": "shape:1", "shape:1": "shape:0"}
    for i, (combo, sentence) in enumerate(situations):
        percepts = V.perfect_percepts(combo)
        noisy = [swapped.get(p, p) for p in percepts] if i % 4 == 0 else percepts
        wrong.partial_fit(f"s{i}", noisy, text=sentence.text)
        right.partial_fit(f"s{i}", percepts, text=sentence.text)
    n_changed = 0
    for i, (combo, _) in enumerate(situations):
        percepts = V.perfect_percepts(combo)
        if i % 4 == 0 and {"shape:0", "shape:1"} & set(percepts):
            assert wrong.relabel(f"s{i}", percepts)
            n_changed += 1
        assert not wrong.relabel(f"s{i}", percepts)  # already these
    assert n_changed >= 5
    assert not wrong.relabel("unknown", ["shape:0"])
    sw, sr = wrong.get_state(), right.get_state()
    assert sw["po"] == sr["po"]
    assert sorted(map(tuple, sw["wp"])) == sorted(map(tuple, sr["wp"]))
    if mode == "paper":
        assert wrong.mappings() == right.mappings()
    else:  # evidence depends on history; the groundings agree
        assert ({w: e["percept"] for w, e in wrong.mappings()["words"].items()}
                == {w: e["percept"] for w, e in right.mappings()["words"].items()})


@pytest.mark.parametrize("mode", ["refined", "paper"])
def test_state_round_trip_through_msgpack(mode):
    situations = list(V.scenario(5))
    a = CrossSituationalLearner(mode)
    for i, (combo, sentence) in enumerate(situations[:70]):
        a.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    b = CrossSituationalLearner.from_state(msgpack.unpackb(msgpack.packb(a.get_state())))
    assert b.mappings() == a.mappings() and b.n_situations == 70 and b.mode == mode
    for i, (combo, sentence) in enumerate(situations[70:], start=70):
        a.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
        b.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    assert b.mappings() == a.mappings()
    assert b.get_state() == a.get_state()


def test_mappings_and_interpretation_shapes():
    learner = CrossSituationalLearner()
    for i, (combo, sentence) in enumerate(V.scenario(0)):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    m = learner.mappings()
    assert m["situations"] == 125
    assert set(m) == {"situations", "words", "percepts", "auxiliary", "phrases"}
    for entry in m["words"].values():
        assert set(entry) == {"percept", "count", "confidence", "senses"} and 0 <= entry["confidence"] <= 1
        assert entry["senses"] == [{k: entry[k] for k in ("percept", "count", "confidence")}]
    assert len(m["percepts"]) == 15
    for p, entry in m["percepts"].items():
        assert TRUTH[entry["word"]] == V.concept_of_percept(p)
    r = learner.interpret(text="Please lift up the crimson zebra")
    assert r["tokens"] == ["please", "lift up", "the", "crimson", "zebra"]
    by = {g["token"]: g for g in r["grounded"]}
    assert by["please"]["auxiliary"] and by["please"]["percept"] is None
    assert by["lift up"]["percept"] == V.percept_of(("action", "lift up"))
    assert by["crimson"]["percept"] == V.percept_of(("color", "red"))
    assert by["zebra"] == {"token": "zebra", "percept": None, "auxiliary": False, "confidence": 0.0}
    r = learner.interpret(tokens=["grab", "the", "coca cola"])
    assert [g["percept"] for g in r["grounded"]] == ["action:1", None, "shape:0"]


def test_bad_arguments():
    with pytest.raises(ValueError):
        CrossSituationalLearner("bogus")
    with pytest.raises(TypeError):
        CrossSituationalLearner(no_such_param=1)


def test_a_view_is_a_snapshot_that_later_learning_leaves_alone():
    """What queries read (LexiconView) answers as the learner did when it was made, however the
    learner goes on; a new change gives a new view."""
    import copy

    from services.grounding.answers import Answers

    learner = CrossSituationalLearner()
    situations = list(V.scenario(1))
    texts = ["please lift up the red coca cola", "the snowy unknownword box", "grab", "lift", "up the"]
    for i, (combo, sentence) in enumerate(situations[:40]):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    view = learner.view()
    assert learner.view() is view  # no change, the same view
    then = {t: learner.interpret(text=t) for t in texts}
    mappings = copy.deepcopy(learner.mappings())
    assert {t: view.interpret(text=t) for t in texts} == then and view.mappings == mappings
    answers = Answers(view, max_cached=1)
    assert answers.get("a", lambda: b"x") == b"x" and answers.get("a", lambda: b"y") == b"x"
    assert answers.get("b", lambda: b"z") == b"z" and answers.get("b", lambda: b"w") == b"w"  # beyond the bound
    for i, (combo, sentence) in enumerate(situations[40:], start=40):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    learner.relabel("s0", ["shape:9"])
    assert learner.view() is not view
    assert {t: view.interpret(text=t) for t in texts} == then and view.mappings == mappings
    assert learner.interpret(text=texts[0]) != then[texts[0]] or learner.mappings() != mappings


@pytest.mark.parametrize("minimum", [5, 6])
def test_a_relabel_of_a_large_share_realigns_every_situation(monkeypatch, minimum):
    """Few relabeled situations: only they are re-aligned before the next is learned; at least
    ``realign_all_share`` of the learned ones and at least ``realign_all_min`` (a reorganisation
    of the percepts): all of them."""
    situations = list(V.scenario(1))[:41]
    learner = CrossSituationalLearner(realign_passes=2, realign_all_share=0.1, realign_all_min=minimum)
    for i, (combo, sentence) in enumerate(situations[:40]):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    strategy = learner._strategy
    reshared: list[str] = []
    names = {id(r): n for n, r in learner._situations.items()}
    original = strategy._reshare
    monkeypatch.setattr(strategy, "_reshare", lambda record, new: (reshared.append(names[id(record)]),
                                                                   original(record, new)))

    def relabel_then_learn(relabeled: list[int], step: int) -> list[str]:
        reshared.clear()
        for i in relabeled:
            percepts = V.perfect_percepts(situations[i][0])
            assert learner.relabel(f"s{i}", [p.replace("shape:", "shape:9") for p in percepts])
        combo, sentence = situations[40]
        learner.partial_fit(f"n{step}", V.perfect_percepts(combo), text=sentence.text)
        names.update({id(r): n for n, r in learner._situations.items()})
        return reshared

    few = relabel_then_learn([3, 7, 11], 0)   # 3 of 40: below a tenth
    assert sorted(few) == sorted(["s3", "s7", "s11"] * 3)   # the relabel itself, then two passes
    many = relabel_then_learn(list(range(20, 25)), 1)   # 5 of 41: at least a tenth
    if minimum <= 5:
        assert sorted(set(many)) == sorted(learner._situations.keys() - {"n1"})
        assert len(many) == 5 + 2 * 41
    else:   # a tenth, but fewer than realign_all_min: only they
        assert sorted(many) == sorted([f"s{i}" for i in range(20, 25)] * 3)


def test_state_without_the_whole_store_realignment_continues_without_it():
    learner = CrossSituationalLearner()
    for i, (combo, sentence) in enumerate(list(V.scenario(0))[:30]):
        learner.partial_fit(f"s{i}", V.perfect_percepts(combo), text=sentence.text)
    state = learner.get_state()
    del state["params"]["realign_all_share"], state["params"]["realign_all_min"]
    assert CrossSituationalLearner.from_state(state).params["realign_all_share"] == float("inf")
    assert CrossSituationalLearner.from_state(learner.get_state()).params["realign_all_share"] == 0.1
