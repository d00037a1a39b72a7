"""Scenes with several objects side by side: the one-object scenario unchanged bit for bit, the
objects apart and in view, the instruction naming the target."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.simulator import scene as scene_mod
from services.simulator.scenario import Scenario

# Situations 0, 17 and 124 of seed 0 as the one-object scenario made them before scenes could hold
# several objects (written by the code of that time's tree, 18f625b): the frame at every 8th row
# and column (points, colours, labels), the number of valid pixels, the joint channels and the text.
ONE_OBJECT = Path(__file__).parent / "data" / "one_object_frames.npz"


def assert_same_situation(sit, ref: dict, i: int) -> None:
    """The situation as the reference holds it: text, labels and valid pixels exact, the points
    within 1e-6 m, a colour within 1 of 255, the joints within 1e-12. Not bit for bit: the points
    come from Open3D's ray casting, whose last bits may depend on the CPU's vector instructions
    (the sha256 of these frames that an earlier version of this test kept, recorded on another
    machine, is not what the same code gives on an AMD EPYC with AVX2); a pose moved by a
    micrometre, a label or a colour changed still fails.
    """
    frame = sit.frame()
    sub = (np.arange(frame.height)[::8, None] * frame.width + np.arange(frame.width)[None, ::8]).ravel()
    assert sit.text == str(ref[f"{i}/text"])
    assert np.count_nonzero(np.isfinite(frame.points[:, 0])) == int(ref[f"{i}/valid"])
    assert np.array_equal(frame.labels[sub], ref[f"{i}/labels"])
    points = ref[f"{i}/points"]
    assert np.array_equal(np.isnan(frame.points[sub]), np.isnan(points))
    np.testing.assert_allclose(frame.points[sub], points, rtol=0, atol=1e-6)
    assert np.abs(frame.colors[sub].astype(int) - ref[f"{i}/colors"]).max() <= 1
    channels = sorted(k.split("/", 2)[2] for k in ref if k.startswith(f"{i}/joint/"))
    assert sorted(sit.trajectory.channels) == channels
    for k in channels:
        np.testing.assert_allclose(sit.trajectory.channels[k], ref[f"{i}/joint/{k}"], rtol=1e-12, atol=1e-12)


def test_one_object_is_the_papers_scenario():
    scenario = Scenario(0, objects=1)
    assert len(scenario) == 125 and scenario[17].situation == "sim0-017"
    with np.load(ONE_OBJECT) as data:
        ref = dict(data)
    for i in (0, 17, 124):
        assert_same_situation(scenario[i], ref, i)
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
