"""The live ROS 2 input: a robot's topics over rmw_zenoh into situations on ``robot/*``.

ROS 2 with rmw_zenoh is Zenoh underneath. A topic is published on the key
``<domain id>/<topic without leading and trailing slash>/<pkg>::msg::dds_::<Type>_/<type hash>``
(Jazzy: ``RIHS01_<sha256>``; Humble: ``TypeHashNotSupported``); this node subscribes with ``*`` in
the hash slot, so either distribution matches. The payload is CDR with its 4-byte encapsulation
header; the attachment (33 bytes) holds the publisher's sequence number (int64), the source
timestamp (int64 ns) and its GID (a length byte, 16 bytes). The sequence numbers reveal lost
messages (logged); the source timestamp is the time of messages without a header.

Seen from ROS: the node declares rmw_zenoh's liveliness tokens (:mod:`services.ros2.graph`) for
itself, each subscription and the lexicon's publisher, so ``ros2 node list`` and ``ros2 topic
info`` show it. After each situation grounding learned (``grounding/updates``), the lexicon goes out
on ``/groundling/mappings`` as a ``std_msgs/msg/String`` holding the Mappings as JSON, on that
topic's rmw_zenoh key with rmw_zenoh's attachment, so that a ROS node subscribing to it gets what
was learned.

With ``bridge``, the node reads zenoh-bridge-ros2dds's keys instead: the topic name alone (under
the bridge's namespace), CDR payloads without an attachment.

The Zenoh callbacks only queue the sample; one worker thread decodes, converts, feeds the
:class:`~services.ros2.situations.SituationCutter` and publishes each closed situation, and lets
robot time pass when nothing arrives so that timeouts fire.
"""

from __future__ import annotations

import logging
import queue
import struct
import threading
import time
from collections import Counter

import zenoh

from common.keys import Keys
from common.messages import Mappings
from common.wire import ContractError, dumps_json, unpackb
from services.ros2 import convert
from services.ros2.bags import feed
from services.ros2.graph import HUMBLE_HASH, PUBLISHER, SUBSCRIPTION, NodeName, dds_type, gid
from services.ros2.replay import RobotPublisher
from services.ros2.situations import SituationCutter
from services.ros2.topics import TYPES, TopicMap

ATTACHMENT = struct.Struct("<qqB16s")  # sequence number, source timestamp ns, GID length, GID


def topic_key(domain: int, topic: str, msgtype: str, type_hash: str = "*") -> str:
    """The rmw_zenoh key expression of a topic (``type_hash`` ``*`` matches any distribution)."""
    return f"{domain}/{topic.strip('/')}/{dds_type(msgtype)}/{type_hash}"


def attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: sequence number, source timestamp (ns), GID (16 bytes)."""
    return ATTACHMENT.pack(seq, stamp_ns, len(gid), gid)


def parse_attachment(att: bytes | None) -> tuple[int, int, bytes] | None:
    """``(sequence number, source timestamp ns, GID)`` of an rmw_zenoh attachment, None if it is not one."""
    if att is None or len(att) != ATTACHMENT.size:
        return None
    seq, ts, n, gid = ATTACHMENT.unpack(att)
    return seq, ts, gid[:n]


def bridge_key(namespace: str, topic: str) -> str:
    """zenoh-bridge-ros2dds's key of a topic: its name without the leading and trailing slash,
    under the bridge's ``namespace`` when it has one (no domain, no type)."""
    return "/".join(p for p in (namespace.strip("/"), topic.strip("/")) if p)


class Ros2Node:
    """Subscribes to the topic map's topics on rmw_zenoh keys and publishes cut situations.

    Parameters
    ----------
    session : zenoh.Session
    keys : Keys
    topics : TopicMap
    cutter : SituationCutter
    log : logging.Logger
    domain : int
        The ROS domain ID (``ROS_DOMAIN_ID``).
    idle : float
        Seconds without a message after which robot time is advanced by the wall clock.
    mappings_topic : str or None
        The ROS topic of the lexicon; None: not published.
    node_name, ros_namespace : str
        The node's name and namespace in the ROS graph (its liveliness tokens).
    bridge : str or None
        Read zenoh-bridge-ros2dds keys under this bridge namespace (``''``: none) instead of
        rmw_zenoh's; the bridge has its own discovery, so no liveliness token is declared.
    """

    def __init__(self, session: zenoh.Session, keys: Keys, topics: TopicMap, cutter: SituationCutter,
                 log: logging.Logger, domain: int = 0, idle: float = 0.5,
                 mappings_topic: str | None = "/groundling/mappings", node_name: str = "groundling",
                 ros_namespace: str = "/", bridge: str | None = None):
        self.topics, self.cutter, self.log, self.idle = topics, cutter, log, idle
        self.publisher = RobotPublisher(session, keys)
        self.queue: queue.Queue = queue.Queue(maxsize=10_000)
        self.stopping = threading.Event()
        self.last_seq: dict[bytes, int] = {}
        self.missed: Counter = Counter()
        self.published = 0
        self.worker = threading.Thread(target=self._work, name="ros2-worker", daemon=True)
        self.worker.start()
        self.subscribers, self.tokens = [], []
        graph = NodeName(domain, str(session.info.zid()), node_name, ros_namespace) if bridge is None else None
        self._next_id = 1
        if graph is not None:
            self._token(session, graph.node_token())
        for kind, topic in topics.topics.items():
            if topic is None:
                continue
            if bridge is not None:
                # one key for every type of the topic: the worker decodes with each in turn
                key = bridge_key(bridge, topic)
                self.subscribers.append(session.declare_subscriber(
                    key, lambda s, kind=kind: self._on_sample(kind, TYPES[kind], s)))
                log.info("subscribed to %s (%s input, zenoh-bridge-ros2dds)", key, kind)
                continue
            for msgtype in TYPES[kind]:
                key = topic_key(domain, topic, msgtype)
                self.subscribers.append(session.declare_subscriber(
                    key, lambda s, kind=kind, msgtype=msgtype: self._on_sample(kind, (msgtype,), s)))
                log.info("subscribed to %s (%s input)", key, kind)
            # the graph shows one type per subscription: the input's first (a Twist for the base)
            self._token(session, graph.endpoint_token(self._entity_id(), SUBSCRIPTION, topic, TYPES[kind][0],
                                                      self._type_hash(TYPES[kind][0])))
        self._mappings_pub = self._updates_sub = None
        if mappings_topic:
            self._mappings_seq = 0
            if bridge is None:
                key = topic_key(domain, mappings_topic, convert.STRING, self._type_hash(convert.STRING))
                token = graph.endpoint_token(self._entity_id(), PUBLISHER, mappings_topic, convert.STRING,
                                             self._type_hash(convert.STRING))
                self._token(session, token)
                self._gid = gid(token)
            else:
                key, self._gid = bridge_key(bridge, mappings_topic), None
            self._mappings_pub = session.declare_publisher(key)
            self._mappings_lock = threading.Lock()
            self._updates_sub = session.declare_subscriber(keys.updates, self._on_update)
            log.info("publishing the lexicon on %s", key)

    def _type_hash(self, msgtype: str) -> str:
        if self.topics.distro == "humble":
            return HUMBLE_HASH
        return convert.typestore(self.topics.distro).hash_rihs01(msgtype)

    def _entity_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _token(self, session: zenoh.Session, key: str) -> None:
        self.tokens.append(session.liveliness().declare_token(key))
        self.log.info("in the ROS graph as %s", key)

    def _on_sample(self, kind: str, msgtypes: tuple[str, ...], sample: zenoh.Sample) -> None:
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        try:
            self.queue.put_nowait((kind, msgtypes, str(sample.key_expr), sample.payload.to_bytes(), att))
        except queue.Full:
            self.log.error("%s: queue full, message dropped", sample.key_expr)

    def _on_update(self, sample: zenoh.Sample) -> None:
        try:
            d = unpackb(sample.payload.to_bytes(), max_bytes=Mappings.max_bytes)
            Mappings.from_wire(d)
        except ContractError as exc:
            self.log.error("bad grounding/updates message: %s", exc)
            return
        msg = convert.typestore(self.topics.distro).types[convert.STRING](data=dumps_json(d).decode())
        with self._mappings_lock:
            self._mappings_seq += 1
            payload = convert.encode(msg, convert.STRING, self.topics.distro)
            if self._gid is None:  # the bridge's keys carry no attachment
                self._mappings_pub.put(payload)
            else:
                self._mappings_pub.put(payload, attachment=attachment(self._mappings_seq, time.time_ns(), self._gid))

    def _work(self) -> None:
        robot_now, wall_at = None, time.monotonic()
        while not self.stopping.is_set():
            try:
                kind, msgtypes, key, payload, att = self.queue.get(timeout=self.idle)
            except queue.Empty:
                if robot_now is not None:
                    self._publish(self.cutter.advance(robot_now + time.monotonic() - wall_at))
                continue
            meta = parse_attachment(att)
            if meta is not None:
                self._check_gap(key, *meta)
            arrival = meta[1] * 1e-9 if meta is not None and meta[1] > 0 else time.time()
            msg = errors = None
            for msgtype in msgtypes:
                try:
                    msg = convert.decode(payload, msgtype, self.topics.distro)
                    break
                except ValueError as exc:
                    errors = exc if errors is None else f"{errors}; {exc}"
            if msg is None:
                self.log.error("%s: %s", key, errors)
                continue
            try:
                self._publish(feed(self.cutter, kind, arrival, msg, self.topics, self.log))
            except Exception as exc:  # one bad message is one log line, never a dead worker
                self.log.error("%s: %s: %s", key, type(exc).__name__, exc)
            robot_now, wall_at = self.cutter.now, time.monotonic()

    def _check_gap(self, key: str, seq: int, _ts: int, gid: bytes) -> None:
        last = self.last_seq.get(gid)
        if last is not None and seq > last + 1:
            self.missed[key] += seq - last - 1
            self.log.warning("%s: %d messages missed (sequence %d after %d)", key, seq - last - 1, seq, last)
        self.last_seq[gid] = seq if last is None else max(seq, last)

    def _publish(self, situations) -> None:
        for sit in situations:
            self.publisher.publish(sit)
            self.published += 1

    def close(self) -> None:
        for s in self.subscribers + self.tokens + [x for x in (self._updates_sub, self._mappings_pub) if x is not None]:
            s.undeclare()
        self.stopping.set()
        self.worker.join(timeout=5)
        self.publisher.close()
