"""The live ROS 2 input: a bag played as rmw_zenoh would publish it (CDR on rmw_zenoh keys, the
33-byte attachment) into ``python -m services.ros2``, situations out on ``robot/*``."""

from __future__ import annotations

import json
import struct
import time

import numpy as np
import pytest
import zenoh

from common.keys import Keys
from common.wire import packb
from services.ros2 import convert
from services.ros2.node import parse_attachment, topic_key
from services.ros2.topics import TopicMap
from services.simulator import bag as simbag
from services.simulator.scenario import Scenario
from tests.conftest import listen_robot, wait_for

N = 2
GID = bytes(range(16))
SPEEDUP = 4.0


def _attachment(seq: int, ts_ns: int) -> bytes:
    return struct.pack("<qqB16s", seq, ts_ns, 16, GID)


def test_keys_and_attachment():
    assert topic_key(0, "/joint_states", "sensor_msgs/msg/JointState") == \
        "0/joint_states/sensor_msgs::msg::dds_::JointState_/*"
    assert topic_key(3, "/head_rgbd_sensor/depth_registered/rectified_points/", "sensor_msgs/msg/PointCloud2",
                     "TypeHashNotSupported") == \
        "3/head_rgbd_sensor/depth_registered/rectified_points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported"
    assert len(_attachment(1, 2)) == 33 and parse_attachment(_attachment(7, 99)) == (7, 99, GID)
    assert parse_attachment(b"short") is None


@pytest.mark.parametrize("distro", ["jazzy", "humble"])
def test_rmw_zenoh_stream_into_the_service(distro, start_service, zsession, tmp_path):
    path = tmp_path / "s.mcap"
    simbag.write_bag(path, Scenario(0), 0, N, t0=1.8e9, distro=distro)
    store = convert.typestore(distro)
    keys = Keys("hsr1")
    got, subs = listen_robot(zsession, keys)
    service = start_service("ros2", "--topics", str(_topic_file(tmp_path, distro)), namespace="hsr1")
    from rosbags.rosbag2.storage_mcap import McapReader

    reader = McapReader(path)
    reader.open()
    pubs, seqs = {}, {}
    wall0, ts0 = time.monotonic(), None
    try:
        for conn, ts, raw in reader.messages(reader.connections):
            # 4x as fast as recorded: a live robot's streams are real time, so a big cloud's latency
            # stays small against the stamps
            ts0 = ts if ts0 is None else ts0
            time.sleep(max(0.0, wall0 + (ts - ts0) / SPEEDUP / 1e9 - time.monotonic()))
            if conn.topic not in pubs:
                h = store.hash_rihs01(conn.msgtype) if distro == "jazzy" else "TypeHashNotSupported"
                pubs[conn.topic] = zsession.declare_publisher(topic_key(0, conn.topic, conn.msgtype, h),
                                                              congestion_control=zenoh.CongestionControl.BLOCK)
                seqs[conn.topic] = 0
            seqs[conn.topic] += 1
            if conn.topic == "/joint_states" and seqs[conn.topic] == 40:
                seqs[conn.topic] += 1  # one lost message: the service notices the gap
            pubs[conn.topic].put(bytes(raw), attachment=_attachment(seqs[conn.topic], ts))
            if conn.topic == "/joint_states" and seqs[conn.topic] == 60:
                # undecodable CDR on the topic: a log line, nothing else changes
                pubs[conn.topic].put(b"\x00\x01\x00\x00\x01", attachment=_attachment(10**6, ts))
    finally:
        reader.close()
    # the last situation closes by the quiet time on the service's clock
    assert wait_for(lambda: len(got["cloud"]) == N, timeout=30), service.log()
    assert wait_for(lambda: sum(j.end for j in got["joints"]) == N, timeout=10), service.log()
    for s in subs:
        s.undeclare()
    scenario = Scenario(0)
    assert [u.text for u in got["utterance"]] == [scenario[k].text for k in range(N)]
    assert [c.situation for c in got["cloud"]] == [u.situation for u in got["utterance"]]
    frame = scenario[0].frame()
    np.testing.assert_array_equal(got["cloud"][0].points, frame.points)
    log = service.log()
    assert "/joint_states/sensor_msgs::msg::dds_::JointState_/" in log and "1 messages missed" in log
    assert "undecodable CDR" in log
    assert service.proc.poll() is None and service.stop() == 0


def test_the_lexicon_goes_out_on_a_ros_topic(start_service, zsession):
    got = []
    sub = zsession.declare_subscriber("0/groundling/mappings/std_msgs::msg::dds_::String_/*",
                                      lambda s: got.append((str(s.key_expr), s.payload.to_bytes(),
                                                            s.attachment.to_bytes())))
    start_service("ros2", namespace="hsr1")
    mappings = {"situations": 3, "words": {"red": {"percept": "color:1", "count": 3, "confidence": 0.9}},
                "percepts": {}, "auxiliary": ["the"], "phrases": []}
    pub = zsession.declare_publisher(Keys("hsr1").updates)
    for _ in range(2):
        pub.put(packb(mappings))
    pub.put(b"not msgpack")
    assert wait_for(lambda: len(got) == 2, timeout=10)
    key, payload, att = got[0]
    assert key.endswith(convert.typestore("jazzy").hash_rihs01(convert.STRING))
    assert json.loads(convert.decode(payload, convert.STRING).data) == mappings
    assert [parse_attachment(a)[0] for _, _, a in got] == [1, 2] and len(att) == 33
    sub.undeclare()


def _topic_file(tmp_path, distro):
    f = tmp_path / "topics.json5"
    f.write_text(f"{{distro: '{distro}'}}")
    assert TopicMap.from_file(f).distro == distro
    return f
