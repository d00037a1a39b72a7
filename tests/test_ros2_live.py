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
from services.ros2.graph import HUMBLE_HASH, NodeName, QoS, gid, parse_token
from services.ros2.node import bridge_key, parse_attachment, topic_key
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
    assert bridge_key("", "/joint_states") == "joint_states" and bridge_key("/hsr/", "/a/b/") == "hsr/a/b"


def test_liveliness_token_format():
    """rmw_zenoh's liveliness_utils.cpp: admin space, domain, zid, node id, entity id, kind,
    enclave, namespace, node name, then topic, DDS type, hash and QoS, '/' in names as '%'."""
    node = NodeName(0, "aac3178e146ba6f1fc6e6a4085e77f21", "groundling")
    assert node.node_token() == "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/groundling"
    h = convert.typestore("jazzy").hash_rihs01(convert.STRING)
    assert NodeName(3, "1f", "g", "/robot/arm").endpoint_token(5, "MP", "/groundling/mappings", convert.STRING, h) == \
        f"@ros2_lv/3/1f/0/5/MP/%/%robot%arm/g/%groundling%mappings/std_msgs::msg::dds_::String_/{h}/::,10:,:,:,,"
    # every field at rmw_zenoh's default (reliable, volatile, keep last 42) is empty
    assert QoS(depth=42).keyexpr() == "::,:,:,:,,"
    assert QoS(reliability=2, durability=1, depth=5).keyexpr() == "2:1:,5:,:,:,,"
    key = node.endpoint_token(1, "MS", "joint_states", "sensor_msgs/msg/JointState", HUMBLE_HASH)
    assert parse_token(key) == {"domain": "0", "zid": "aac3178e146ba6f1fc6e6a4085e77f21", "node_id": "0", "id": "1",
                                "kind": "MS", "enclave": "/", "namespace": "/", "name": "groundling",
                                "topic": "/joint_states", "type": "sensor_msgs::msg::dds_::JointState_",
                                "hash": HUMBLE_HASH, "qos": "::,10:,:,:,,"}
    # the GID is XXH3-128 of the key, low 64 bits first (XXH3-128("abc") = 06b05ab6733a6185 78af5f94892f3950)
    assert gid("abc") == bytes.fromhex("78af5f94892f3950")[::-1] + bytes.fromhex("06b05ab6733a6185")[::-1]
    with pytest.raises(ValueError):
        parse_token("0/joint_states/x/y")


@pytest.mark.parametrize("distro", ["jazzy", "humble"])
def test_the_node_is_in_the_ros_graph(distro, start_service, zsession, tmp_path):
    """What ``ros2 node list`` / ``ros2 topic info`` read: the liveliness tokens under
    ``@ros2_lv/<domain>/**``, one for the node, one per subscription, one for the lexicon's publisher."""
    service = start_service("ros2", "--topics", str(_topic_file(tmp_path, distro)), "--domain", "4",
                            "--node-name", "learner", "--ros-namespace", "/hsr1", namespace="hsr1")
    tokens = [str(r.ok.key_expr) for r in zsession.liveliness().get("@ros2_lv/4/**", timeout=2.0) if r.ok]
    assert not [str(r.ok.key_expr) for r in zsession.liveliness().get("@ros2_lv/0/**", timeout=1.0) if r.ok]
    parsed = [parse_token(t) for t in tokens]
    (zid,) = {p["zid"] for p in parsed}
    store = convert.typestore(distro)
    h = (lambda t: HUMBLE_HASH) if distro == "humble" else store.hash_rihs01
    node = NodeName(4, zid, "learner", "/hsr1")
    topics = TopicMap()
    expected = {node.node_token()}
    for i, (kind, msgtype) in enumerate([("cloud", convert.POINTCLOUD2), ("joints", convert.JOINT_STATE),
                                         ("base", convert.TWIST), ("utterance", convert.STRING)], start=1):
        expected.add(node.endpoint_token(i, "MS", topics.topics[kind], msgtype, h(msgtype)))
    expected.add(node.endpoint_token(5, "MP", "/groundling/mappings", convert.STRING, h(convert.STRING)))
    assert set(tokens) == expected, sorted(set(tokens) ^ expected)
    assert len(tokens) == len(expected)
    assert service.stop() == 0
    assert wait_for(lambda: not any(r.ok for r in zsession.liveliness().get("@ros2_lv/4/**", timeout=1.0)), 10)


def _play(zsession, path, key_of, attach: bool, speedup: float = SPEEDUP, restamp: bool = False) -> None:
    """Put a bag's messages on Zenoh as a ROS 2 robot's middleware would: ``key_of(conn)`` the key,
    with rmw_zenoh's attachment when ``attach``; one joint state skipped (a gap) and one
    undecodable payload on the joint states' key. ``restamp``: header stamps moved to the wall
    clock of the playback (as a live robot stamps them)."""
    from rosbags.rosbag2.storage_mcap import McapReader

    reader = McapReader(path)
    reader.open()
    pubs, seqs = {}, {}
    wall0, ts0 = time.monotonic(), None
    try:
        for conn, ts, raw in reader.messages(reader.connections):
            # 4x as fast as recorded: a live robot's streams are real time, so a big cloud's latency
            # stays small against the stamps
            if ts0 is None:
                ts0, offset = ts, time.time() - ts * 1e-9
            time.sleep(max(0.0, wall0 + (ts - ts0) / speedup / 1e9 - time.monotonic()))
            if restamp and conn.msgtype != convert.STRING:
                raw = _restamped(raw, conn.msgtype, offset)
            if conn.topic not in pubs:
                pubs[conn.topic] = zsession.declare_publisher(key_of(conn),
                                                              congestion_control=zenoh.CongestionControl.BLOCK)
                seqs[conn.topic] = 0
            seqs[conn.topic] += 1
            if conn.topic == "/joint_states" and seqs[conn.topic] == 40:
                seqs[conn.topic] += 1  # one lost message: the service notices the gap
            extra = {"attachment": _attachment(seqs[conn.topic], ts)} if attach else {}
            pubs[conn.topic].put(bytes(raw), **extra)
            if conn.topic == "/joint_states" and seqs[conn.topic] == 60:
                # undecodable CDR on the topic: a log line, nothing else changes
                extra = {"attachment": _attachment(10**6, ts)} if attach else {}
                pubs[conn.topic].put(b"\x00\x01\x00\x00\x01", **extra)
    finally:
        reader.close()


def _restamped(raw: bytes, msgtype: str, offset: float) -> bytes:
    """``raw`` with its header stamp moved by ``offset`` s. The header is the first field of a
    stamped message, so its ``sec`` (int32) and ``nanosec`` (uint32) sit right after the 4-byte
    encapsulation header: patched in place, without re-encoding a 5 MB cloud."""
    if msgtype not in (convert.POINTCLOUD2, convert.JOINT_STATE, convert.TWIST_STAMPED):
        return raw
    sec, nsec = struct.unpack_from("<iI", raw, 4)
    t = sec + nsec * 1e-9 + offset
    out = bytearray(raw)
    struct.pack_into("<iI", out, 4, int(t), int(round((t % 1) * 1e9)) % 10**9)
    return bytes(out)


def _check_situations(got, service) -> None:
    # the last situation closes by the quiet time on the service's clock
    assert wait_for(lambda: len(got["cloud"]) == N, timeout=60), service.log()
    assert wait_for(lambda: sum(j.end for j in got["joints"]) == N, timeout=10), service.log()
    scenario = Scenario(0)
    assert [u.text for u in got["utterance"]] == [scenario[k].text for k in range(N)]
    assert [c.situation for c in got["cloud"]] == [u.situation for u in got["utterance"]]
    frame = scenario[0].frame()
    np.testing.assert_array_equal(got["cloud"][0].points, frame.points)
    assert "undecodable CDR" in service.log()
    assert service.proc.poll() is None and service.stop() == 0


@pytest.mark.parametrize("distro", ["jazzy", "humble"])
def test_rmw_zenoh_stream_into_the_service(distro, start_service, zsession, tmp_path):
    path = tmp_path / "s.mcap"
    simbag.write_bag(path, Scenario(0), 0, N, t0=1.8e9, distro=distro)
    store = convert.typestore(distro)
    keys = Keys("hsr1")
    got, subs = listen_robot(zsession, keys)
    service = start_service("ros2", "--topics", str(_topic_file(tmp_path, distro)), namespace="hsr1")

    def key_of(conn):
        h = store.hash_rihs01(conn.msgtype) if distro == "jazzy" else "TypeHashNotSupported"
        return topic_key(0, conn.topic, conn.msgtype, h)

    _play(zsession, path, key_of, attach=True)
    log = service.log()
    assert "/joint_states/sensor_msgs::msg::dds_::JointState_/" in log and "1 messages missed" in log
    _check_situations(got, service)
    for s in subs:
        s.undeclare()


def test_zenoh_bridge_ros2dds_keys_into_the_service(start_service, zsession, tmp_path):
    """``--bridge hsr``: zenoh-bridge-ros2dds's keys (``hsr/joint_states``: the bridge's namespace
    and the topic, no domain, no type, no attachment) -> the same situations; the lexicon goes out
    on ``hsr/groundling/mappings``; no rmw_zenoh token is declared. Without an attachment a String
    is timed by its arrival, so the bag is played in real time with its stamps moved to now, as a
    robot publishes."""
    path = tmp_path / "s.mcap"
    simbag.write_bag(path, Scenario(0), 0, N, t0=1.8e9)
    got, subs = listen_robot(zsession, Keys("hsr1"))
    lexicon = []
    lex_sub = zsession.declare_subscriber("hsr/groundling/mappings", lambda s: lexicon.append(s.payload.to_bytes()))
    service = start_service("ros2", "--bridge", "hsr", namespace="hsr1")
    assert not [r for r in zsession.liveliness().get("@ros2_lv/**", timeout=1.0) if r.ok]
    _play(zsession, path, lambda conn: bridge_key("hsr", conn.topic), attach=False, speedup=1.0, restamp=True)
    assert "hsr/joint_states: sensor_msgs/msg/JointState: undecodable CDR" in service.log()
    mappings = {"situations": 1, "words": {}, "percepts": {}, "auxiliary": [], "phrases": []}
    zsession.declare_publisher(Keys("hsr1").updates).put(packb(mappings))
    assert wait_for(lambda: len(lexicon) == 1, timeout=10)
    assert json.loads(convert.decode(lexicon[0], convert.STRING).data) == mappings
    _check_situations(got, service)
    for s in subs + [lex_sub]:
        s.undeclare()


def test_the_lexicon_goes_out_on_a_ros_topic(start_service, zsession):
    got = []
    sub = zsession.declare_subscriber("0/groundling/mappings/std_msgs::msg::dds_::String_/*",
                                      lambda s: got.append((str(s.key_expr), s.payload.to_bytes(),
                                                            s.attachment.to_bytes())))
    start_service("ros2", namespace="hsr1")
    (token,) = [str(r.ok.key_expr) for r in zsession.liveliness().get("@ros2_lv/0/*/*/*/MP/**", timeout=2.0)
                if r.ok]
    assert parse_token(token)["topic"] == "/groundling/mappings"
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
    assert parse_attachment(att)[2] == gid(token)  # the GID the graph derives from the publisher's token
    sub.undeclare()


def _topic_file(tmp_path, distro):
    f = tmp_path / "topics.json5"
    f.write_text(f"{{distro: '{distro}'}}")
    assert TopicMap.from_file(f).distro == distro
    return f
