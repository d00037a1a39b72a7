"""The simulated scenario written as a rosbag2 and replayed: the same situations come out."""

from __future__ import annotations

import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.keys import Keys
from services.ros2.bags import cut_bag
from services.ros2.situations import SituationCutter
from services.ros2.topics import HSR_TOPICS, TopicMap
from services.simulator import bag as simbag
from services.simulator.scenario import Scenario
from tests.conftest import REPO, listen_robot, wait_for

N = 3
LOG = logging.getLogger("test")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bag") / "scenario.mcap"
    counts = simbag.write_bag(path, Scenario(0), 0, N, t0=1.8e9)
    assert counts["utterance"] == N and counts["cloud"] == N and path.is_file()
    return path


@pytest.fixture(scope="module")
def ros1_recording(tmp_path_factory) -> Path:
    """The same situations as a ROS 1 bag (rosbags' rosbag1 writer, Noetic's message definitions):
    PointCloud2, JointState, Twist and String on the same topics, headers with ``seq``."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    path = tmp_path_factory.mktemp("ros1") / "scenario.bag"
    store = get_typestore(Stores.ROS1_NOETIC)
    seq, now = {}, [None]
    # ROS 1's Header has a seq: the simulator's message builders get a Header that fills it in
    T = dict(store.types, **{"std_msgs/msg/Header": lambda **kw: store.types["std_msgs/msg/Header"](
        seq=seq[now[0]], **kw)})
    types = {"cloud": "sensor_msgs/msg/PointCloud2", "joints": "sensor_msgs/msg/JointState",
             "base": "geometry_msgs/msg/Twist", "utterance": "std_msgs/msg/String"}
    seq.update(dict.fromkeys(types, 0))
    v3 = T["geometry_msgs/msg/Vector3"]
    with Writer(path) as writer:
        conns = {k: writer.add_connection(simbag.TOPICS[k], types[k], typestore=store) for k in types}
        for stamp, kind, payload in simbag.scenario_events(Scenario(0), 0, N, 1.8e9):
            now[0] = kind
            if kind == "utterance":
                msg = T["std_msgs/msg/String"](data=payload)
            elif kind == "cloud":
                msg = simbag.pointcloud2(T, *payload, stamp=stamp, frame_id="head_rgbd_sensor_rgb_frame")
            elif kind == "joints":
                msg = T["sensor_msgs/msg/JointState"](
                    header=simbag.header(T, stamp), name=list(simbag.HSR_JOINTS),
                    position=np.array([payload.get(j, 0.0) for j in simbag.HSR_JOINTS], dtype=np.float64),
                    velocity=np.zeros(0), effort=np.zeros(0))
            else:
                msg = T["geometry_msgs/msg/Twist"](linear=v3(x=payload, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0))
            writer.write(conns[kind], int(round(stamp * 1e9)), store.serialize_ros1(msg, types[kind]))
            seq[kind] += 1
    assert seq["utterance"] == N and seq["cloud"] == N
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:  # a ROS 1 bag, with ROS 1's message definitions inside
        assert not reader.is2 and "uint32 seq" in reader.connections[0].msgdef.data
    return path


def _cut(path, topics=None):
    topics = topics or TopicMap()
    return [s for _, s in cut_bag(path, topics, SituationCutter("hsr1", None, topics.joint_map, LOG), LOG)]


def _check_against_the_simulator(sits):
    scenario = Scenario(0)
    assert len(sits) == N
    for k, s in enumerate(sits):
        sim = scenario[k]
        assert s.utterance.text == sim.text and s.situation.startswith("hsr1-")
        frame = sim.frame()
        np.testing.assert_array_equal(s.cloud.points, frame.points)
        np.testing.assert_array_equal(s.cloud.colors, frame.colors)
        assert (s.cloud.width, s.cloud.height) == (frame.width, frame.height)
        traj = sim.trajectory
        t_bag = traj.t - traj.t[0] + (s.cloud.stamp - 0.2) + 0.5  # where the writer put the trajectory
        t = np.concatenate([c.t for c in s.joints])
        inside = t <= t_bag[-1] + 1e-6
        idx = np.searchsorted(t_bag, t[inside] - 1e-6)
        np.testing.assert_allclose(t[inside], t_bag[idx], atol=1e-6)
        # the cut covers the trajectory's motion, from before its first stroke to after its last
        assert t[0] < traj.motion[0, 0] - traj.t[0] + t_bag[0] and t[-1] > traj.motion[-1, 1] - traj.t[0] + t_bag[0]
        for c in ("torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing"):
            got = np.concatenate([x.channels[c] for x in s.joints])[inside]
            np.testing.assert_allclose(got, traj.channels[c][idx], rtol=0, atol=1e-6, err_msg=c)
        assert [x.end for x in s.joints][-1] and not any(x.end for x in s.joints[:-1])


def test_a_written_bag_replays_to_the_simulators_situations(recording):
    _check_against_the_simulator(_cut(recording))


def test_a_ros1_bag_replays_to_the_simulators_situations(ros1_recording):
    _check_against_the_simulator(_cut(ros1_recording))


def test_a_rosbag2_directory_with_sqlite3_storage_and_humble(tmp_path):
    path = tmp_path / "scenario"
    simbag.write_bag(path, Scenario(0), 0, N, t0=1.8e9, distro="humble", storage="sqlite3")
    assert (path / "metadata.yaml").is_file() and (path / "scenario.db3").is_file()
    _check_against_the_simulator(_cut(path, TopicMap.from_dict({"distro": "humble"})))


def test_the_writers_topics_are_the_hsr_defaults():
    assert simbag.TOPICS == HSR_TOPICS


def test_a_topic_map_naming_missing_topics_or_wrong_types_says_so(recording, caplog, tmp_path):
    wrong = TopicMap.from_dict({"cloud": "/joint_states", "joints": "/nowhere"})
    with caplog.at_level(logging.WARNING):
        sits = _cut(recording, wrong)
    assert "topic /joint_states (cloud input) has type sensor_msgs/msg/JointState" in caplog.text
    assert "topic /nowhere (joints input) is not in" in caplog.text
    assert sits == []  # no clouds, no joints: every situation dropped, each with its line
    assert caplog.text.count("dropped: neither a cloud nor an action") == N
    f = tmp_path / "t.json5"
    f.write_text("{cloud: '/c', joint_map: {gripper: 'finger'}, // a comment\n}")
    tm = TopicMap.from_file(f)
    assert tm.topics["cloud"] == "/c" and tm.joint_map.gripper == "finger" and tm.topics["joints"] == "/joint_states"
    f.write_text("{camera: '/c'}")
    with pytest.raises(ValueError, match="unknown keys"):
        TopicMap.from_file(f)


@pytest.mark.parametrize("which", ["rosbag2", "ros1"])
def test_replay_bag_publishes_the_situations_on_robot_keys(which, request, router, zsession):
    recording = request.getfixturevalue({"rosbag2": "recording", "ros1": "ros1_recording"}[which])
    keys = Keys("hsr1")
    got, subs = listen_robot(zsession, keys)
    res = subprocess.run([sys.executable, "-m", "deploy.cli", "replay-bag", str(recording), "--connect", router,
                          "--namespace", "hsr1", "--rate", "0", "--linger", "0.5", "--wait", "5"],
                         cwd=REPO, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    assert wait_for(lambda: len(got["cloud"]) == N, timeout=10), res.stderr
    for s in subs:
        s.undeclare()
    scenario = Scenario(0)
    assert [u.text for u in got["utterance"]] == [scenario[k].text for k in range(N)]
    ids = [u.situation for u in got["utterance"]]
    assert [c.situation for c in got["cloud"]] == ids
    assert {j.situation for j in got["joints"]} == set(ids)
    assert sum(j.end for j in got["joints"]) == N
    assert "published 3 situations" in res.stderr


def test_replay_bag_reports_a_missing_or_unreadable_bag(tmp_path, router):
    bad = tmp_path / "broken.mcap"
    bad.write_bytes(b"not an mcap file")
    for path in (bad, tmp_path / "absent.mcap"):
        res = subprocess.run([sys.executable, "-m", "deploy.cli", "replay-bag", str(path), "--connect", router,
                              "--linger", "0", "--wait", "0"], cwd=REPO, capture_output=True, text=True, timeout=120)
        assert res.returncode == 1 and str(path) in res.stderr, res.stderr


def test_a_reduced_scenario_bag_replayed_into_the_whole_stack(tmp_path):
    """The whole-scenario replay (``benchmarks/ros2_replay_scenario.py``) on its first 10
    situations: ``groundling up``'s one-host stack from empty state, ``replay-bag`` into it; every
    situation cut once, in order, clustered and grounded."""
    from benchmarks.ros2_replay_scenario import replay_scenario

    n = 10
    path = tmp_path / "scenario.mcap"
    simbag.write_bag(path, Scenario(0), 0, n, t0=1.8e9)
    result = replay_scenario(str(path), rate=0, settle=60)
    assert result["replay_exit"] == 0, result
    assert result["situations_cut"] == n and result["texts_match"], result
    assert result["situations_with_percepts"] == n and result["situations_grounded"] == n, result
