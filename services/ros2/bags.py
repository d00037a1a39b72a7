"""Recordings into situations: rosbag2 (MCAP or sqlite3) and ROS 1 bags, read with ``rosbags``,
through the converters and the situation cutter. Pure apart from reading the file.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.rosbag2.storage_mcap import McapReader

from services.ros2 import convert
from services.ros2.situations import CutSituation, SituationCutter
from services.ros2.topics import TYPES, TopicMap


def read_messages(path: str | Path, topics: TopicMap, log: logging.Logger) -> Iterator[tuple[str, str, int, object]]:
    """The bag's messages on the mapped topics in time order: ``(kind, msgtype, bag time ns, message)``.

    ``path``: a rosbag2 directory (``metadata.yaml`` with MCAP or sqlite3 storage), a single
    ``.mcap`` file, or a ROS 1 ``.bag``. A mapped topic missing from the bag, or recorded with a type
    its input does not take, is logged and skipped; an undecodable message is logged and skipped.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag")
    kinds = topics.kind_of()
    if path.is_file() and path.suffix == ".mcap":
        reader, ros2 = McapReader(path), True
    else:
        reader, ros2 = AnyReader([path], default_typestore=convert.typestore(topics.distro)), None
    reader.open()
    try:
        if ros2 is None:
            ros2 = reader.is2
        wanted, present = [], set()
        for conn in reader.connections:
            kind = kinds.get(conn.topic.strip("/"))
            if kind is None:
                continue
            present.add(kind)
            if conn.msgtype not in TYPES[kind]:
                log.error("topic %s (%s input) has type %s, expected %s: skipped", conn.topic, kind, conn.msgtype,
                          " or ".join(TYPES[kind]))
                continue
            wanted.append(conn)
        for kind, topic in topics.topics.items():
            if topic is not None and kind not in present:
                log.warning("topic %s (%s input) is not in %s", topic, kind, path)
        bad: Counter = Counter()
        for conn, ts, raw in reader.messages(wanted) if wanted else ():
            kind = kinds[conn.topic.strip("/")]
            try:
                if ros2:
                    msg = convert.decode(raw, conn.msgtype, topics.distro)
                else:
                    msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # rosbags' ROS 1 deserializer raises its own errors
                bad[conn.topic] += 1
                if bad[conn.topic] <= 3:
                    log.error("%s at %d ns: %s", conn.topic, ts, exc)
                continue
            yield kind, conn.msgtype, ts, msg
        for topic, n in bad.items():
            log.error("%s: %d undecodable messages skipped", topic, n)
    finally:
        reader.close()


def message_count(path: str | Path) -> int | None:
    """Messages in the bag (all topics), for a progress bar; None when unknown."""
    try:
        if Path(path).is_file() and Path(path).suffix == ".mcap":
            return None
        with AnyReader([Path(path)]) as reader:
            return reader.message_count
    except Exception:
        return None


def feed(cutter: SituationCutter, kind: str, bag_time: float, msg, topics: TopicMap,
         log: logging.Logger) -> list[CutSituation]:
    """One decoded message into the cutter, converted; a message the converters refuse is logged and
    changes nothing. Times: the header stamp where the message has one (0 counts as none), else the
    bag (arrival) time."""
    header = getattr(msg, "header", None)
    t = convert.stamp_seconds(header) if header is not None else 0.0
    t = t if t > 0 else bag_time
    try:
        if kind == "utterance":
            return cutter.on_utterance(t, convert.utterance_from_ros(msg, "-").text)
        if kind == "cloud":
            return cutter.on_cloud(_restamped(convert.pointcloud_from_ros(msg), t))
        if kind == "joints":
            return cutter.on_joints(t, convert.joint_positions(msg, topics.joint_map))
        return cutter.on_twist(t, convert.twist_forward(msg))
    except ValueError as exc:
        log.error("%s message at %.3f refused: %s", kind, t, exc)
        return []


def _restamped(cloud, t):
    cloud.stamp = t
    return cloud


def cut_bag(path: str | Path, topics: TopicMap, cutter: SituationCutter,
            log: logging.Logger) -> Iterator[tuple[float, CutSituation]]:
    """The situations of a recording, each with the bag time (s) at which it closed."""
    bag_time = 0.0
    for kind, _msgtype, ts, msg in read_messages(path, topics, log):
        bag_time = ts * 1e-9
        for sit in feed(cutter, kind, bag_time, msg, topics, log):
            yield bag_time, sit
    for sit in cutter.flush():
        yield bag_time, sit
