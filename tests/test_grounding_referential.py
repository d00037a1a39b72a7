"""Learning with referential ambiguity: three objects in every scene, the words naming one of them.

Perfect percepts (one ID per true shape, colour and action), so that what is measured is the
grounding alone: the plain learner fed the union of the objects' percepts against SceneLearner,
which learns each scene from the object its words best explain."""
from __future__ import annotations

import numpy as np

from services.grounding.engine import CrossSituationalLearner
from services.grounding.referential import SceneLearner
from services.simulator.vocabulary import CONCEPTS, concept_of_percept, ground_truth, percept_of, scenario


def _scenes(k: int, seed: int = 3, n: int = 250):
    """(situation, objects, action percept, text, position of the target) of ``n`` scenes with ``k`` objects."""
    rng = np.random.default_rng(seed)
    spoken = list(scenario(seed)) + list(scenario(seed + 1))
    out = []
    for i, (combo, sentence) in enumerate(spoken[:n]):
        shape, color, action = combo.concepts()
        pairs = [(("shape", s), ("color", c)) for s in CONCEPTS["shape"] for c in CONCEPTS["color"]
                 if (("shape", s), ("color", c)) != (shape, color)]
        objs = [[percept_of(shape), percept_of(color)]] + [[percept_of(a), percept_of(b)] for a, b in
                                                           (pairs[j] for j in rng.choice(len(pairs), k - 1, replace=False))]
        order = rng.permutation(k)
        out.append((f"s{i:03d}", [{"index": q, "percepts": objs[o]} for q, o in enumerate(order)], percept_of(action),
                    sentence.text, int(np.argmax(order == 0))))
    return out


def _correct(m: dict) -> int:
    right = 0
    for word, concept in ground_truth().items():
        if concept == ("auxiliary", None):
            right += word in m["auxiliary"]
        elif word in m["words"]:
            right += concept_of_percept(m["words"][word]["percept"]) == concept
    return right


def _learn(learner: SceneLearner, scenes) -> list[int]:
    curve = []
    for sid, objects, action, text, _ in scenes:
        flat = [p for o in objects for p in o["percepts"]] + [action]
        learner.partial_fit(sid, flat, objects=objects, action=action, text=text)
        curve.append(_correct(learner.mappings()))
    return curve


def test_resolving_the_referent_learns_faster_than_the_union_and_finds_the_targets():
    scenes = _scenes(3)
    union = _learn(SceneLearner(CrossSituationalLearner(), resolve=False), scenes)
    resolver = SceneLearner(CrossSituationalLearner())
    resolved = _learn(resolver, scenes)
    assert resolved[-1] == 45 and union[-1] >= 43
    assert resolved[124] > union[124], (resolved[124], union[124])
    chosen = [resolver.scenes[sid].chosen == target for sid, *_, target in scenes]
    assert np.mean(chosen) >= 0.95, np.mean(chosen)
    # What the learner holds for a scene is its target's percepts and the action, nothing else.
    sid, objects, action, _, target = scenes[-1]
    assert set(resolver.learner._situations[sid].percepts) == {
        resolver.learner._percept(p) for p in objects[target]["percepts"] + [action]}


def test_one_object_scenes_learn_exactly_as_the_plain_learner():
    plain, wrapped = CrossSituationalLearner(), SceneLearner(CrossSituationalLearner())
    for sid, objects, action, text, _ in _scenes(1, n=60):
        flat = objects[0]["percepts"] + [action]
        plain.partial_fit(sid, flat, text=text)
        wrapped.partial_fit(sid, flat, objects=objects, action=action, text=text)
    assert wrapped.mappings() == plain.mappings()
    assert not wrapped.partial_fit("s000", ["shape:0"], text="again"), "a repeat changes nothing"


def test_a_relabel_keeps_the_chosen_object():
    learner = SceneLearner(CrossSituationalLearner(), revisit=0)
    scenes = _scenes(3, n=125)
    _learn(learner, scenes)
    sid, objects, action, _, target = scenes[-1]
    assert learner.scenes[sid].chosen == target
    moved = [{"index": o["index"], "percepts": [p.replace("color:", "color:9") for p in o["percepts"]]} for o in objects]
    flat = [p for o in moved for p in o["percepts"]] + [action]
    assert learner.relabel(sid, flat, moved)
    assert set(learner.learner._situations[sid].percepts) == {
        learner.learner._percept(p) for p in moved[target]["percepts"] + [action]}


def test_state_round_trip_continues_exactly_as_without_it():
    import msgpack

    from services.grounding.scene_book import SceneBook

    scenes = _scenes(3, n=120)
    straight = SceneLearner(CrossSituationalLearner())
    _learn(straight, scenes)
    first = SceneLearner(CrossSituationalLearner())
    _learn(first, scenes[:70])  # a revisit is due at 75: the count towards it is part of the state
    state = msgpack.unpackb(msgpack.packb({"learner": first.learner.get_state(), "referents": first.get_state()}),
                            strict_map_key=False)
    resumed = SceneLearner.from_state(state["referents"], CrossSituationalLearner.from_state(state["learner"]))
    _learn(resumed, scenes[70:])
    assert resumed.mappings() == straight.mappings()
    assert {s: v.chosen for s, v in resumed.scenes.items()} == {s: v.chosen for s, v in straight.scenes.items()}
    assert SceneLearner.from_state(None, CrossSituationalLearner()).scenes == {}

    book = SceneBook(max_scenes=3)
    for i, (sid, objects, action, _, _) in enumerate(scenes[:5]):
        book.record(sid, i + 1, objects, action, namespace="ns" if i % 2 else None)
    book.record(scenes[3][0], 9, scenes[0][1], None, newest=False)
    again = SceneBook.from_state(msgpack.unpackb(msgpack.packb(book.get_state()), strict_map_key=False))
    assert again.get_state() == book.get_state() and again.latest() == book.latest() == scenes[4][0]
    assert again.latest("ns") == scenes[3][0] and again.objects(scenes[3][0]) == book.objects(scenes[3][0])
    assert scenes[0][0] not in again and len(again) == 3
