"""The incremental one-shot and sense passes against their from-scratch definitions.

:class:`~services.grounding.one_shot.RareWords` and :class:`~services.grounding.senses.SenseCache`
keep what they read between groundings; a learner whose passes read everything again at every
grounding (:func:`~services.grounding.one_shot.ground_rare`, :func:`~services.grounding.senses.further_sense`
over every word) must give the same groundings, every float exactly, after every situation of a
stream with many rare words, phrases, auxiliary words, homonyms, percepts that appear late,
relabels and their re-alignments, and a state round trip.
"""

from __future__ import annotations

import numpy as np
import pytest

from services.grounding.engine import CrossSituationalLearner
from services.grounding.one_shot import ground_rare
from services.grounding.senses import further_sense


class FromScratchRare:
    """The rare-word pass read from scratch: :func:`ground_rare` over the strategy's fresh shares."""

    def __init__(self):
        self.heard: set[int] = set()

    def ground(self, rare, heard_in, strategy, n_percepts, w2p):
        return ground_rare(rare, heard_in, strategy.fresh_shares, n_percepts, w2p)


class FromScratchSenses:
    """The sense pass read from scratch: :func:`further_sense` for every word."""

    def __init__(self):
        self.dirty: set[int] = set()

    def senses(self, words, w2p, heard_in, min_count):
        out, replaced = {}, {}
        for u in map(int, words):
            percept, replaces = further_sense([r.percepts for r in heard_in.get(u, ())], int(w2p[u]), min_count)
            if replaces:
                replaced[u] = percept
            elif percept >= 0:
                out[u] = [percept]
        return out, replaced


def from_scratch(learner: CrossSituationalLearner) -> CrossSituationalLearner:
    learner._rare = FromScratchRare()
    learner._senses = FromScratchSenses()
    return learner


MERGED = {"shape:1": "shape:0", "action:2": "action:1"}


def stream(seed: int, n: int):
    """``n`` situations ``(name, percepts as learned, true percepts, tokens)``: 8 shapes (two of
    them only after the first half), 6 colours, 5 actions, two synonyms each, a two-word phrase,
    two function words said almost always, a homonym (``choc``: colour 0 and shape 2), and a new
    word or a word heard once before said in place of a concept's word in about half the
    situations; percepts are sometimes lost or joined by a distractor."""
    rng = np.random.default_rng(seed)
    rare_once: list[str] = []
    n_rare = 0
    for i in range(n):
        n_shapes = 6 if i < n // 2 else 8
        shape, colour, action = int(rng.integers(n_shapes)), int(rng.integers(6)), int(rng.integers(5))
        truth = [f"shape:{shape}", f"color:{colour}", f"action:{action}"]
        words = [f"shape{shape}_{rng.integers(2)}", f"color{colour}_{rng.integers(2)}",
                 "lift up" if action == 0 else f"action{action}_{rng.integers(2)}"]
        if colour == 0 and rng.random() < 0.5:
            words[1] = "choc"
        if shape == 2 and rng.random() < 0.3:
            words[0] = "choc"
        if rng.random() < 0.5:
            slot = int(rng.integers(3))
            if rare_once and rng.random() < 0.4:
                word = rare_once.pop(int(rng.integers(len(rare_once))))
            else:
                word = f"rare{n_rare}"
                n_rare += 1
                rare_once.append(word)
            if rng.random() < 0.7:
                words[slot] = word
            else:
                words.append(word)
        words += ["the"] * int(rng.random() < 0.9) + ["a"] * int(rng.random() < 0.6)
        percepts = list(truth)
        if rng.random() < 0.1:
            percepts.pop(int(rng.integers(3)))
        if rng.random() < 0.15:
            percepts.append(f"shape:{rng.integers(n_shapes)}")
        order = rng.permutation(len(words))
        tokens = " ".join(words[j] for j in order).split()
        learned = [MERGED.get(p, p) for p in percepts] if i < n // 4 else percepts
        yield f"s{i}", learned, percepts, tokens


def assert_same(a: CrossSituationalLearner, b: CrossSituationalLearner, step: int) -> None:
    ga, gb = a._ground(), b._ground()
    assert np.array_equal(ga.w2p, gb.w2p), step
    assert np.array_equal(ga.p2w, gb.p2w), step
    assert ga.one_shot == gb.one_shot, step
    assert ga.senses == gb.senses, step
    assert a.mappings() == b.mappings(), step


# (2, 3, 0.0): every relabel re-aligns the whole store (realign_all_share), which moves every word's evidence
@pytest.mark.parametrize("seed,every,share", [(0, 1, 0.1), (1, 5, 0.1), (2, 3, 0.0)])
def test_incremental_passes_match_a_recompute_after_every_situation(seed, every, share):
    n = 300
    live = CrossSituationalLearner(realign_all_share=share, realign_all_min=0 if share == 0 else 8)
    reference = from_scratch(CrossSituationalLearner(realign_all_share=share,
                                                     realign_all_min=0 if share == 0 else 8))
    restored = None
    sits = list(stream(seed, n))
    one_shots = senses = 0
    for step, (name, learned, truth, tokens) in enumerate(sits):
        for learner in filter(None, (live, reference, restored)):
            learner.partial_fit(name, learned, tokens=tokens)
            if n // 4 <= step < n // 2:  # the merged early situations relabeled to the truth, one a step
                early = sits[step - n // 4]
                learner.relabel(early[0], early[2])
        if step == n // 2:
            restored = CrossSituationalLearner.from_state(live.get_state())
        if step % every == 0 or step == n - 1:
            assert_same(live, reference, step)
            if restored is not None:
                assert_same(restored, reference, step)
            g = live._ground()
            one_shots += len(g.one_shot)
            senses += len(g.senses)
    # the stream exercises what is compared
    assert one_shots > 100 and senses > 0
    assert live.mappings()["phrases"] == ["lift up"]
    assert "the" in live.mappings()["auxiliary"]
