"""Tutor feedback: the Feedback message, the learner's rules, and the service taking it over Zenoh."""

from __future__ import annotations

import time

import msgpack
import pytest

from common.keys import Keys
from common.messages import Feedback, Mappings, PerceptClusters, Utterance, decode, encode
from common.wire import ContractError, packb
from services.grounding.engine import CrossSituationalLearner
from services.simulator.vocabulary import perfect_percepts, scenario
from conftest import wait_for

K = Keys()


def test_feedback_message_round_trips_and_refuses_bad_input():
    for msg in (Feedback("s1", "coke", True, object=0), Feedback("s1", "lift up", False, percept="action:2")):
        assert decode(Feedback, encode(msg)) == msg
    bad = [({"situation": "s", "word": "w", "correct": True}, "object"),
           ({"situation": "s", "word": "w", "correct": True, "object": 0, "percept": "shape:1"}, "object"),
           ({"situation": "s", "word": "", "correct": True, "object": 0}, "word"),
           ({"situation": "s", "word": "w", "correct": "yes", "object": 0}, "correct"),
           ({"situation": "s", "word": "w", "correct": True, "object": -1}, "object"),
           ({"situation": "s", "word": "w", "correct": True, "percept": "shape"}, "percept")]
    for d, field in bad:
        with pytest.raises(ContractError) as err:
            decode(Feedback, packb(d))
        assert err.value.field == field, d


def _learner(n: int, **params) -> tuple[CrossSituationalLearner, list]:
    learner = CrossSituationalLearner(**params)
    situations = list(scenario(0))
    for i, (combo, sentence) in enumerate(situations[:n]):
        learner.partial_fit(f"s{i}", perfect_percepts(combo), text=sentence.text)
    return learner, situations


def test_a_confirmed_mapping_is_grounded_at_once():
    learner, situations = _learner(1)
    combo, sentence = situations[0]
    shape_word = sentence.tokens[-1]
    assert learner.mappings()["words"].get(shape_word, {}).get("percept") != perfect_percepts(combo)[0]
    assert learner.feedback("s0", shape_word, [perfect_percepts(combo)[0]], True)
    assert learner.mappings()["words"][shape_word]["percept"] == perfect_percepts(combo)[0]
    # an object's percepts (shape and colour): the word takes the one it has most evidence for
    assert learner.feedback("s0", sentence.tokens[-2], perfect_percepts(combo)[:2], True)
    assert learner.mappings()["words"][sentence.tokens[-2]]["percept"] in perfect_percepts(combo)[:2]


def test_a_confirmation_follows_its_situation_when_clustering_relabels_it():
    """The tutor confirmed what the situation showed: a relabel of that situation (its cluster
    split off under a new ID) carries the confirmation to the new percept, also across a restart."""
    learner, situations = _learner(1)
    combo, sentence = situations[0]
    shape, word = perfect_percepts(combo)[0], sentence.tokens[-1]
    assert learner.feedback("s0", word, [shape], True)
    renamed = shape.replace("shape:", "shape:9")
    assert learner.relabel("s0", [renamed if p == shape else p for p in perfect_percepts(combo)])
    assert learner.mappings()["words"][word]["percept"] == renamed
    restored = CrossSituationalLearner.from_state(learner.get_state())
    assert restored.mappings()["words"][word]["percept"] == renamed
    # a relabel of another situation showing the same percept leaves the confirmation where it is
    learner.partial_fit("s1", [renamed] + perfect_percepts(combo)[1:], text=sentence.text)
    pairs = dict(learner._feedback.pairs)
    assert learner.relabel("s1", [renamed.replace("shape:9", "shape:8")] + perfect_percepts(combo)[1:])
    assert learner._feedback.pairs == pairs


def test_a_rejected_mapping_is_not_chosen_again_without_new_evidence():
    learner, situations = _learner(40)
    m = learner.mappings()
    word, entry = next((w, e) for w, e in sorted(m["words"].items()) if e["count"] >= 3)
    sid = next(f"s{i}" for i, (c, s) in enumerate(situations[:40]) if word in s.tokens
               and entry["percept"] in perfect_percepts(c))
    assert learner.feedback(sid, word, [entry["percept"]], False)
    assert learner.mappings()["words"].get(word, {}).get("percept") != entry["percept"]
    # learning situations without the word keeps the rejection
    i = 40
    for combo, sentence in situations[40:]:
        if word not in sentence.tokens and entry["percept"] not in perfect_percepts(combo):
            learner.partial_fit(f"s{i}", perfect_percepts(combo), text=sentence.text)
        i += 1
        if i > 60:
            break
    assert learner.mappings()["words"].get(word, {}).get("percept") != entry["percept"]
    # new evidence: heard again with that percept, the evidence may choose it again
    learner.partial_fit("again", [entry["percept"]], text=word)
    learner.partial_fit("again2", [entry["percept"]], text=word)
    assert learner.mappings()["words"][word]["percept"] == entry["percept"]


def test_feedback_on_what_the_situation_did_not_have_changes_nothing():
    learner, situations = _learner(10)
    before = learner.mappings()
    assert not learner.feedback("nope", "the", ["shape:0"], True)
    assert not learner.feedback("s0", "zebra", ["shape:0"], True)
    assert not learner.feedback("s0", situations[0][1].tokens[-1], ["shape:99"], True)
    assert learner.mappings() == before


def test_feedback_is_part_of_the_state():
    learner, situations = _learner(30)
    combo, sentence = situations[3]
    learner.feedback("s3", sentence.tokens[-1], [perfect_percepts(combo)[2]], True)
    restored = CrossSituationalLearner.from_state(msgpack.unpackb(msgpack.packb(learner.get_state())))
    assert restored.mappings() == learner.mappings()
    assert restored.mappings()["words"][sentence.tokens[-1]]["percept"] == perfect_percepts(combo)[2]


def test_service_takes_feedback_and_keeps_it_after_a_restart(start_service, zsession, tmp_path):
    state = tmp_path / "state"
    svc = start_service("grounding", "--state-dir", str(state))
    time.sleep(0.5)
    situations = list(scenario(3))[:20]
    for i, (combo, sentence) in enumerate(situations):
        zsession.put(K.utterance, encode(Utterance(f"sit-{i:03d}", sentence.text)))
        zsession.put(K.clusters, encode(PerceptClusters(f"sit-{i:03d}", i + 1, perfect_percepts(combo))))

    def mappings():
        replies = list(zsession.get(K.mappings, timeout=5.0))
        return Mappings.from_wire(msgpack.unpackb(replies[0].ok.payload.to_bytes()))

    assert wait_for(lambda: mappings().situations == 20, 30), svc.log()
    combo, sentence = situations[0]
    word = sentence.tokens[-1]
    target = perfect_percepts(combo)[2]  # the action: surely not what the shape word means
    zsession.put(K.feedback, encode(Feedback("sit-000", word, True, percept=target)))
    assert wait_for(lambda: mappings().words.get(word, {}).get("percept") == target, 10), svc.log()
    # object 0 of a one-object situation: its shape and colour percepts
    zsession.put(K.feedback, encode(Feedback("sit-000", sentence.tokens[-2], False, object=0)))
    zsession.put(K.feedback, packb({"situation": "sit-000", "word": word, "correct": True}))  # malformed
    zsession.put(K.feedback, encode(Feedback("sit-999", word, True, percept=target)))  # unknown situation
    assert wait_for(lambda: "unknown situation sit-999" in svc.log(), 10), svc.log()
    before = mappings()
    assert sentence.tokens[-2] not in before.words or before.words[sentence.tokens[-2]]["percept"] not in perfect_percepts(combo)[:2]
    svc.kill()
    svc2 = start_service("grounding", "--state-dir", str(state))
    assert mappings().words == before.words, svc2.log()


def test_service_resolves_a_feedback_object_through_the_scene(start_service, zsession):
    svc = start_service("grounding")
    time.sleep(0.5)
    combo, sentence = list(scenario(3))[0]
    shape, color, action = perfect_percepts(combo)
    other = ["shape:99", "color:99"]
    objects = [{"index": 0, "percepts": other}, {"index": 2, "percepts": [shape, color]}]
    zsession.put(K.utterance, encode(Utterance("sit-000", sentence.text)))
    zsession.put(K.clusters, encode(PerceptClusters("sit-000", 1, other + [shape, color, action],
                                                    objects=objects, action=action)))

    def mappings():
        replies = list(zsession.get(K.mappings, timeout=5.0))
        return Mappings.from_wire(msgpack.unpackb(replies[0].ok.payload.to_bytes()))

    assert wait_for(lambda: mappings().situations == 1, 30), svc.log()
    zsession.put(K.feedback, encode(Feedback("sit-000", sentence.tokens[-1], True, object=1)))
    assert wait_for(lambda: "no object 1 (objects [0, 2])" in svc.log(), 10), svc.log()
    zsession.put(K.feedback, encode(Feedback("sit-000", sentence.tokens[-1], True, object=2)))
    assert wait_for(lambda: f"is [{shape!r}, {color!r}]" in svc.log(), 10), svc.log()


def test_simulated_tutor_corrects_a_wrong_word_in_every_learner():
    from experiments import paper
    from experiments.tutor import SimulatedTutor
    from services.simulator.scenario import Scenario

    sc = Scenario(0, vocabulary="paper")
    learners = {"refined": CrossSituationalLearner(), "paper": CrossSituationalLearner("paper")}
    tutor = SimulatedTutor(1.0, 0)
    sit = sc[0]
    percepts = list(sit.truth.values())
    for learner in learners.values():
        learner.partial_fit(sit.situation, percepts, text=sit.text)
    tutor(sit, percepts, learners)
    assert tutor.given == 1
    word = next(u for u, c in zip(sit.units, sit.concepts) if c != "auxiliary")
    for learner in learners.values():
        assert learner.mappings()["words"][word]["percept"] == sit.truth[sit.concepts[sit.units.index(word)].split(":")[0]]
    # a tutor who never speaks changes nothing
    silent = SimulatedTutor(0.0, 0)
    curve: list = []
    paper.run_perfect_percepts(sc, list(range(20)), sc.lexicon(), tutor=silent, curve=curve)
    assert silent.given == 0 and len(curve) == 20


def test_pooled_learner_takes_feedback_in_both_lexicons():
    from common.namespaces import qualify
    from services.grounding.pooled import PooledLearner

    pooled = PooledLearner()
    combo, sentence = list(scenario(0))[0]
    sid = qualify("hsr1", "s0")
    pooled.partial_fit(sid, perfect_percepts(combo), text=sentence.text)
    target = perfect_percepts(combo)[2]
    assert pooled.percepts_of(sid) == perfect_percepts(combo)
    assert pooled.feedback(sid, sentence.tokens[-1], [target], True)
    assert pooled.pooled.mappings()["words"][sentence.tokens[-1]]["percept"] == target
    assert pooled.own["hsr1"].mappings()["words"][sentence.tokens[-1]]["percept"] == target
    assert not pooled.feedback(qualify("hsr1", "nope"), sentence.tokens[-1], [target], True)


# -- feedback naming an object of a scene other than the one it was learned from -------------------

#: One-object situations that ground red, blue, green, ball, cube and zork (a synonym of cube).
_ONE = [("the red ball", ["shape:ball", "color:red", "action:lift"]),
        ("the blue cube", ["shape:cube", "color:blue", "action:push"]),
        ("the red cube", ["shape:cube", "color:red", "action:lift"]),
        ("the blue ball", ["shape:ball", "color:blue", "action:push"]),
        ("the green zork", ["shape:cube", "color:green", "action:lift"]),
        ("the green ball", ["shape:ball", "color:green", "action:push"]),
        ("the zork blue", ["shape:cube", "color:blue", "action:lift"]),
        ("a zork", ["shape:cube", "color:red", "action:push"])] * 2
_OBJECTS = [{"index": 0, "percepts": ["shape:ball", "color:red"]},
            {"index": 1, "percepts": ["shape:cube", "color:blue"]}]
_FLAT = ["shape:ball", "color:red", "shape:cube", "color:blue", "action:lift"]


def _scene_learner(text: str):
    from services.grounding.referential import SceneLearner

    learner = SceneLearner(CrossSituationalLearner(), revisit=0)
    for i, (t, p) in enumerate(_ONE):
        learner.partial_fit(f"o{i}", p, text=t)
    learner.partial_fit("scene", _FLAT, objects=_OBJECTS, action="action:lift", text=text)
    assert learner.scenes["scene"].chosen == 0  # learned from the red ball alone
    assert learner.learner.percepts_of("scene") == ["shape:ball", "color:red", "action:lift"]
    return learner


def _words(learner) -> dict[str, str]:
    return {w: e["percept"] for w, e in learner.mappings()["words"].items()}


def test_a_confirmed_other_object_of_a_scene_becomes_its_referent():
    learner = _scene_learner("the red ball")
    assert learner.feedback("scene", "ball", ["shape:cube", "color:blue"], True, object=1)
    # the scene is learned from the object named, and the word is grounded in one of its percepts
    assert learner.scenes["scene"].chosen == 1
    assert learner.learner.percepts_of("scene") == ["shape:cube", "color:blue", "action:lift"]
    assert _words(learner)["ball"] in ("shape:cube", "color:blue")
    # a revisit keeps what the tutor said, and so does the state
    assert learner.revisit() == 0 and learner.scenes["scene"].chosen == 1
    from services.grounding.referential import SceneLearner

    restored = SceneLearner.from_state(msgpack.unpackb(msgpack.packb(learner.get_state())),
                                       CrossSituationalLearner.from_state(
                                           msgpack.unpackb(msgpack.packb(learner.learner.get_state()))))
    assert restored.scenes["scene"].pinned == 1 and restored.revisit() == 0
    assert restored.mappings() == learner.mappings()


def test_a_rejected_other_object_of_a_scene_counts_against_the_word():
    learner = _scene_learner("the red ball zork")
    assert _words(learner)["zork"] == "shape:cube"
    assert learner.feedback("scene", "zork", ["shape:cube", "color:blue"], False, object=1)
    assert _words(learner).get("zork") != "shape:cube"
    # the scene stays learned from the red ball: a rejection does not tell the referent
    assert learner.scenes["scene"].chosen == 0
    # the same by percept rather than object
    learner = _scene_learner("the red ball zork")
    assert learner.feedback("scene", "zork", ["shape:cube"], False)
    assert _words(learner).get("zork") != "shape:cube"


def test_scene_feedback_the_learner_refuses_changes_nothing():
    learner = _scene_learner("the red ball")
    before = learner.mappings()
    assert not learner.feedback("scene", "cube", ["shape:cube", "color:blue"], True, object=1)  # not heard there
    assert not learner.feedback("scene", "ball", [], True, object=5)  # no such object
    assert learner.scenes["scene"].chosen == 0 and learner.scenes["scene"].pinned is None
    assert learner.learner.percepts_of("scene") == ["shape:ball", "color:red", "action:lift"]
    assert learner.mappings() == before


def test_service_counts_feedback_on_another_object_of_a_scene_after_a_restart(start_service, zsession, tmp_path):
    state = tmp_path / "state"
    svc = start_service("grounding", "--state-dir", str(state))
    time.sleep(0.5)
    for i, (text, percepts) in enumerate(_ONE):
        zsession.put(K.utterance, encode(Utterance(f"o{i:02d}", text)))
        zsession.put(K.clusters, encode(PerceptClusters(f"o{i:02d}", i + 1, percepts)))
    zsession.put(K.utterance, encode(Utterance("scene", "the red ball")))
    zsession.put(K.clusters, encode(PerceptClusters("scene", len(_ONE) + 1, _FLAT, objects=_OBJECTS,
                                                    action="action:lift")))

    def mappings():
        replies = list(zsession.get(K.mappings, timeout=5.0))
        return Mappings.from_wire(msgpack.unpackb(replies[0].ok.payload.to_bytes()))

    assert wait_for(lambda: mappings().situations == len(_ONE) + 1, 30), svc.log()
    assert mappings().words["ball"]["percept"] == "shape:ball"
    zsession.put(K.feedback, encode(Feedback("scene", "ball", True, object=1)))
    assert wait_for(lambda: mappings().words["ball"]["percept"] in ("shape:cube", "color:blue"), 10), svc.log()
    assert "dropped" not in svc.log()
    before = mappings()
    svc.kill()
    svc2 = start_service("grounding", "--state-dir", str(state))
    assert mappings().words == before.words, svc2.log()
