"""The paper's scenario: 125 unique combinations, seeded, with consistent ground truth and messages."""
from __future__ import annotations

import numpy as np

from common.messages import JointSamples, PointCloud, Utterance, decode, encode
from services.simulator import vocabulary
from services.simulator.scenario import AUXILIARY, Scenario, combinations


def test_all_125_combinations_once_in_a_seeded_order():
    a, b, c = Scenario(0), Scenario(0), Scenario(1)
    assert len(a) == 125
    assert sorted(a.order) == sorted(combinations()) and len(set(a.order)) == 125
    assert a.order == b.order and a.order != c.order
    ids = [s.situation for s in a]
    assert len(set(ids)) == 125 and ids[17] == "sim0-017"


def test_a_situation_depends_on_seed_and_index_only():
    fresh = Scenario(0)[40]
    a = Scenario(0)
    for i in range(40):
        a[i]
    walked = a[40]
    assert (fresh.text, fresh.shape, fresh.scene.yaw) == (walked.text, walked.shape, walked.scene.yaw)
    np.testing.assert_array_equal(fresh.scene.position, walked.scene.position)
    np.testing.assert_array_equal(fresh.trajectory.channels["arm_flex"], walked.trajectory.channels["arm_flex"])
    assert Scenario(1)[40].scene.noise_seed != fresh.scene.noise_seed


def test_ground_truth_matches_the_sentence_and_the_combination():
    scenario = Scenario(0)
    for sit in scenario:
        assert " ".join(sit.units) == sit.text
        assert len(sit.units) == len(sit.concepts)
        content = sorted(c for c in sit.concepts if c != AUXILIARY)
        assert content == sorted(sit.truth.values())
        assert sit.scene.shape == sit.shape and sit.scene.color == sit.color and sit.trajectory.action == sit.action
    lexicon = scenario.lexicon()
    # Every one of the vocabulary's 45 words occurs in the default scenario.
    assert sorted(lexicon) == sorted(vocabulary.vocabulary())
    assert {w for w, c in lexicon.items() if c == AUXILIARY} == {"the", "please"}


def test_messages_follow_the_contract():
    sit = Scenario(0)[3]
    cloud = decode(PointCloud, encode(sit.cloud_message(stamp=12.5)))
    assert cloud.situation == sit.situation and (cloud.width, cloud.height) == (640, 480)
    assert cloud.points.shape == (640 * 480, 3) and cloud.colors.dtype == np.uint8
    assert np.isnan(cloud.points[:, 0]).any()
    chunks = [decode(JointSamples, encode(m)) for m in sit.joint_messages(chunk_seconds=0.5, t0=100.0)]
    assert len(chunks) > 2 and [c.end for c in chunks] == [False] * (len(chunks) - 1) + [True]
    assert [c.seq for c in chunks] == list(range(len(chunks)))
    t = np.concatenate([c.t for c in chunks])
    assert t[0] >= 100.0 and np.all(np.diff(t) > 0)
    assert len(t) == len(sit.trajectory.t)
    assert set(chunks[0].channels) >= {"torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing"}
    utt = decode(Utterance, encode(sit.utterance_message()))
    assert utt.text == sit.text and utt.tokens is None
