"""Scenes with several objects side by side: the one-object scenario unchanged bit for bit, the
objects apart and in view, the instruction naming the target."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from services.simulator import scene as scene_mod
from services.simulator.scenario import Scenario

# sha256 (first 20 hex digits) of the frame's points, colours and labels, the joint channels and the
# text of situations 0, 17 and 124 of seed 0 as the one-object scenario made them before scenes could
# hold several objects.
ONE_OBJECT = {0: "c3e9c2a58c37fad1dceb", 17: "ec12e96c9a067a69aada", 124: "0aac1e53141bbd1db008"}


def _fingerprint(sit) -> str:
    frame = sit.frame()
    h = hashlib.sha256()
    for a in (frame.points, frame.colors, frame.labels):
        h.update(np.ascontiguousarray(a).tobytes())
    for k in sorted(sit.trajectory.channels):
        h.update(np.asarray(sit.trajectory.channels[k]).tobytes())
    h.update(sit.text.encode())
    return h.hexdigest()[:20]


def test_one_object_is_the_papers_scenario_bit_for_bit():
    scenario = Scenario(0, objects=1)
    assert len(scenario) == 125 and scenario[17].situation == "sim0-017"
    assert {i: _fingerprint(scenario[i]) for i in ONE_OBJECT} == ONE_OBJECT
    assert scenario[0].others == () and scenario[0].scene.others == ()


def test_several_objects_share_the_target_stream_and_differ_from_it():
    one, three = Scenario(0), Scenario(0, objects=3, count=300)
    assert len(three) == 300 and three[5].situation == "sim0x3-005"
    assert three.order[:125] == one.order and sorted(three.order[125:250]) == sorted(one.order)
    assert three.order[125:250] != one.order
    for i in range(0, 300, 7):
        sit = three[i]
        pairs = [(sit.shape, sit.color)] + list(sit.others)
        assert len(pairs) == 3 and len(set(pairs)) == 3, "no object repeats the target or another one"
        if i < 125:
            assert (sit.text, sit.units, sit.action) == (one[i].text, one[i].units, one[i].action)
        assert f"shape:{sit.shape}" in sit.concepts and f"color:{sit.color}" in sit.concepts
        assert [o["shape"] for o in sit.object_truth] == [f"shape:{sh}" for sh, _ in pairs]


@pytest.mark.parametrize("k", [2, 4])
def test_objects_stand_apart_across_the_table(k):
    scenario = Scenario(3, objects=k, count=125)
    for i in range(0, 125, 5):
        objs = scenario[i].scene.objects
        assert len(objs) == k
        spans = sorted((o.position[1] + lo, o.position[1] + hi)
                       for o in objs for lo, hi in [scene_mod._lateral_extent(o.shape, o.yaw)])
        for (_, hi), (lo, _) in zip(spans, spans[1:]):
            assert lo - hi >= scene_mod.LAYOUT_GAP - 1e-9, "footprints closer than the gap"
        assert spans[0][0] >= -scene_mod.LAYOUT_HALF_WIDTH - 1e-9 and spans[-1][1] <= scene_mod.LAYOUT_HALF_WIDTH + 1e-9
        assert all(scene_mod.LAYOUT_AHEAD[0] <= o.position[0] <= scene_mod.LAYOUT_AHEAD[1] for o in objs)
        assert all(o.position[2] == scenario[i].scene.table_height for o in objs)


def test_every_object_is_in_view_with_its_own_colour():
    sit = Scenario(0, objects=3, count=10)[4]
    frame = sit.frame()
    assert frame.object_centers.shape == (3, 3)
    for k, obj in enumerate(sit.scene.objects):
        seen = frame.instances == k + 1
        assert seen.sum() > 500, f"object {k} ({obj.shape}) barely visible"
        assert np.all(frame.labels[seen] == 4)
        # the object's points lie around its true base centre (optical frame), within its size
        centre = np.nanmean(frame.points[seen], axis=0)
        assert np.linalg.norm(centre - frame.object_centers[k]) < 0.2
    assert set(np.unique(frame.instances)) == {0, 1, 2, 3}


def test_bad_scenes_are_refused():
    for bad in ({"objects": 0}, {"objects": 5}, {"objects": 1, "count": 10}, {"objects": 2, "count": 0}):
        with pytest.raises(ValueError):
            Scenario(0, **bad)


def test_simulate_objects_option_makes_the_scenario_it_names():
    import argparse

    from services.simulator.robot import add_arguments, scenario_of

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert scenario_of(parser.parse_args([])) == Scenario(0)
    three = scenario_of(parser.parse_args(["--objects", "3", "--seed", "2"]))
    assert (three.objects, three.seed, len(three)) == (3, 2, 125) and len(three[0].others) == 2
    assert len(scenario_of(parser.parse_args(["--objects", "2", "--start", "200", "--count", "50"]))) == 250
    with pytest.raises(ValueError, match="objects"):
        scenario_of(parser.parse_args(["--objects", "5"]))
