"""Situations cut from continuous streams (services/ros2/situations.py)."""

import logging

import numpy as np
import pytest

from common.messages import PointCloud
from services.ros2.situations import CutterConfig, SituationCutter, situation_id
from services.simulator import trajectories

T0 = 1_766_000_000.0  # an epoch time, as a live robot stamps


def _cloud(t, valid=True):
    pts = np.zeros((4, 3), np.float32) + (1.0 if valid else np.nan)
    return PointCloud("", pts, width=2, height=2, stamp=t, frame="cam")


def _pose(arm=0.0, torso=0.0, wrist=0.0, gripper=1.0):
    return {"arm_flex": arm, "torso_lift": torso, "wrist_roll": wrist, "gripper": gripper}


def _play(cutter, events):
    """Feed (t, kind, value) events in time order; returns the closed situations, flushed at the end."""
    out = []
    for t, kind, value in sorted(events, key=lambda e: (e[0], e[1] != "utterance")):
        if kind == "utterance":
            out += cutter.on_utterance(t, value)
        elif kind == "cloud":
            out += cutter.on_cloud(value)
        elif kind == "joints":
            out += cutter.on_joints(t, value)
        else:
            out += cutter.on_twist(t, value)
    return out + cutter.flush()


def _joints(t0, t1, arm=lambda t: 0.0, torso=lambda t: 0.0, rate=50.0):
    return [(t, "joints", _pose(arm=arm(t), torso=torso(t))) for t in np.arange(t0, t1, 1 / rate)]


def _ramp(a, b, height):
    return lambda t: height * float(np.clip((t - a) / (b - a), 0, 1))


def test_two_situations_each_with_its_cloud_and_action():
    events = [(T0, "utterance", "lift up the cup"), (T0 + 0.3, "cloud", _cloud(T0 + 0.3)),
              (T0 + 15, "utterance", "push the ball"), (T0 + 15.2, "cloud", _cloud(T0 + 15.2)),
              (T0 - 1.0, "cloud", _cloud(T0 - 1.0))]  # a cloud before any utterance belongs to none
    events += _joints(T0 - 2, T0 + 30, arm=_ramp(T0 + 1, T0 + 3, 1.0), torso=_ramp(T0 + 16, T0 + 18, 0.2))
    cutter = SituationCutter("hsr1")
    sits = _play(cutter, events)
    assert [s.situation for s in sits] == [situation_id("hsr1", T0), situation_id("hsr1", T0 + 15)]
    assert sits[0].situation == "hsr1-20251217T193320.000"
    assert [s.utterance.text for s in sits] == ["lift up the cup", "push the ball"]
    assert [s.cloud.stamp for s in sits] == [T0 + 0.3, T0 + 15.2]
    for s, (a, b) in zip(sits, [(T0 + 1, T0 + 3), (T0 + 16, T0 + 18)]):
        t = np.concatenate([c.t for c in s.joints])
        # from just before the first motion to shortly after the last, not the still seconds after
        assert a - 0.6 < t[0] < a and b <= t[-1] < b + 0.8
        assert [c.end for c in s.joints] == [False] * (len(s.joints) - 1) + [True]
        assert all(c.situation == s.situation for c in s.joints) and s.cloud.situation == s.situation
        assert [c.seq for c in s.joints] == list(range(len(s.joints)))
        assert set(s.joints[0].channels) == {"torso_lift", "arm_flex", "wrist_roll", "base_velocity",
                                             "gripper_closing"}
    arm = np.concatenate([c.channels["arm_flex"] for c in sits[0].joints])
    assert arm[0] == 0.0 and arm[-1] == 1.0
    assert np.ptp(np.concatenate([c.channels["arm_flex"] for c in sits[1].joints])) == 0.0
    assert cutter.dropped == 0


def test_the_situation_closes_when_still_without_waiting_for_the_next_utterance():
    cutter = SituationCutter(config=CutterConfig(quiet_time=2.0))
    closed_at = None
    cutter.on_utterance(T0, "grab it")
    cutter.on_cloud(_cloud(T0 + 0.1))
    for t, _, pose in _joints(T0, T0 + 20, arm=_ramp(T0 + 1, T0 + 3, 1.0)):
        if cutter.on_joints(t, pose):
            closed_at = t
            break
    assert closed_at is not None and T0 + 5.0 <= closed_at < T0 + 5.2


def test_the_next_utterance_ends_a_running_action():
    events = [(T0, "utterance", "move it"), (T0 + 0.2, "cloud", _cloud(T0 + 0.2)),
              (T0 + 10, "utterance", "grab the cup"), (T0 + 10.2, "cloud", _cloud(T0 + 10.2))]
    events += _joints(T0, T0 + 25, arm=lambda t: 0.5 * (t - T0))  # never still
    sits = _play(SituationCutter(), events)
    assert len(sits) == 2
    t = np.concatenate([c.t for c in sits[0].joints])
    assert t[-1] <= T0 + 10
    t2 = np.concatenate([c.t for c in sits[1].joints])
    assert t2[0] >= T0 + 10 - 0.5 - 1e-9


def test_a_robot_that_never_rests_closes_after_max_action(caplog):
    events = [(T0, "utterance", "move it"), (T0 + 0.2, "cloud", _cloud(T0 + 0.2))]
    events += _joints(T0, T0 + 40, arm=lambda t: 0.5 * (t - T0))
    cutter = SituationCutter(config=CutterConfig(max_action=20.0))
    with caplog.at_level(logging.WARNING):
        sits = []
        for t, kind, v in events:
            sits += cutter.on_utterance(t, v) if kind == "utterance" else \
                cutter.on_cloud(v) if kind == "cloud" else cutter.on_joints(t, v)
    assert len(sits) == 1 and "still moving 20 s after the first motion" in caplog.text
    t = np.concatenate([c.t for c in sits[0].joints])
    assert t[-1] <= T0 + 21.0


def test_no_motion_closes_without_an_action_and_says_so(caplog):
    events = [(T0, "utterance", "the red cup"), (T0 + 0.2, "cloud", _cloud(T0 + 0.2))] + _joints(T0, T0 + 20)
    cutter = SituationCutter(config=CutterConfig(motion_timeout=8.0))
    with caplog.at_level(logging.WARNING):
        sits = []
        for t, kind, v in events:
            sits += cutter.on_utterance(t, v) if kind == "utterance" else \
                cutter.on_cloud(v) if kind == "cloud" else cutter.on_joints(t, v)
    assert len(sits) == 1 and sits[0].joints == [] and sits[0].cloud is not None
    assert "no motion before 8 s after the utterance; closed without an action" in caplog.text


def test_no_cloud_and_no_motion_is_dropped(caplog):
    cutter = SituationCutter(config=CutterConfig(motion_timeout=3.0, cloud_timeout=3.0))
    with caplog.at_level(logging.WARNING):
        sits = _play(cutter, [(T0, "utterance", "hello")] + _joints(T0, T0 + 10)
                     + [(T0 + 1, "cloud", _cloud(T0 + 1, valid=False))])
    assert sits == [] and cutter.dropped == 1
    assert "has no valid point" in caplog.text and "dropped: neither a cloud nor an action" in caplog.text


def test_a_cloud_that_never_comes_leaves_a_situation_with_its_action(caplog):
    with caplog.at_level(logging.WARNING):
        sits = _play(SituationCutter(), [(T0, "utterance", "push")] + _joints(T0, T0 + 12, arm=_ramp(T0 + 1, T0 + 2, 1)))
    assert len(sits) == 1 and sits[0].cloud is None and sits[0].joints
    assert "no complete cloud before 5 s after the utterance" in caplog.text


def test_a_clock_jumping_back_drops_the_open_situation_and_starts_over(caplog):
    first = [(T0, "utterance", "lift"), (T0 + 0.2, "cloud", _cloud(T0 + 0.2))] + _joints(T0, T0 + 1.5,
                                                                                      arm=_ramp(T0 + 1, T0 + 3, 1))
    cutter = SituationCutter()
    with caplog.at_level(logging.WARNING):
        sits = []
        for t, kind, v in first:
            sits += cutter.on_utterance(t, v) if kind == "utterance" else \
                cutter.on_cloud(v) if kind == "cloud" else cutter.on_joints(t, v)
        # the bag starts again from its beginning
        sits += _play(cutter, [(T0 - 100, "utterance", "grab"), (T0 - 99.8, "cloud", _cloud(T0 - 99.8))]
                      + _joints(T0 - 100, T0 - 90, arm=_ramp(T0 - 99, T0 - 98, 1)))
    assert cutter.dropped == 1 and "lift" not in [s.utterance.text for s in sits]
    assert [s.utterance.text for s in sits] == ["grab"]
    assert "dropped: the clock jumped back by 100.000 s" in caplog.text


def test_motion_between_situations_belongs_to_none():
    events = [(T0, "utterance", "lift"), (T0 + 0.2, "cloud", _cloud(T0 + 0.2)),
              (T0 + 20, "utterance", "grab"), (T0 + 20.2, "cloud", _cloud(T0 + 20.2))]
    # the action 1-3 s; the tutor resets the arm at 8-10 s; the second situation has no motion
    arm = lambda t: _ramp(T0 + 1, T0 + 3, 1)(t) - _ramp(T0 + 8, T0 + 10, 1)(t)
    sits = _play(SituationCutter(), events + _joints(T0, T0 + 40, arm=arm))
    assert len(sits) == 2 and sits[1].joints == []
    assert np.concatenate([c.t for c in sits[0].joints])[-1] < T0 + 4


def test_a_teleoperated_action_with_noise_is_one_situation_covering_its_motion():
    rng = np.random.default_rng(3)
    for action in trajectories.ACTIONS:
        traj = trajectories.simulate_action(action, rng)
        t = traj.t + T0 + 0.5
        opening = 1.0 - 0.5 * np.cumsum(traj.channels["gripper_closing"]) / 50.0
        cutter = SituationCutter()
        sits = cutter.on_utterance(T0, action)
        sits += cutter.on_cloud(_cloud(T0 + 0.1))
        for i, ti in enumerate(t):
            sits += cutter.on_twist(ti, traj.channels["base_velocity"][i])
            sits += cutter.on_joints(ti, {c: traj.channels[c][i] for c in ("torso_lift", "arm_flex", "wrist_roll")}
                                     | {"gripper": opening[i]})
        last = {c: traj.channels[c][-1] for c in ("torso_lift", "arm_flex", "wrist_roll")} | {"gripper": opening[-1]}
        for k in range(1, 200):  # still at the last pose
            sits += cutter.on_joints(t[-1] + k / 50, last)
        assert len(sits) == 1, action
        got = np.concatenate([c.t for c in sits[0].joints])
        motion = traj.motion + T0 + 0.5
        assert got[0] <= motion[0, 0] and got[-1] >= motion[-1, 1] - 0.3, action
        # the samples are the stream's, the gripper flag and the base velocity included
        idx = np.searchsorted(t, got[got <= t[-1]])
        for c in ("arm_flex", "base_velocity", "gripper_closing"):
            ch = np.concatenate([x.channels[c] for x in sits[0].joints])[: idx.size]
            np.testing.assert_array_equal(ch[1:], traj.channels[c][idx][1:], err_msg=f"{action} {c}")


def test_bad_config_and_stamps_are_refused():
    with pytest.raises(ValueError, match="quiet_time"):
        CutterConfig(quiet_time=-1)
    with pytest.raises(ValueError, match="unknown motion thresholds"):
        CutterConfig(thresholds={"elbow": 1.0})
    with pytest.raises(ValueError, match="not finite"):
        SituationCutter().on_utterance(float("nan"), "x")
