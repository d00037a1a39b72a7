"""How the node is seen in the ROS graph: rmw_zenoh's liveliness tokens.

rmw_zenoh (Humble 0.1.x and Jazzy 0.2.x alike; ``liveliness_utils.cpp``) builds the ROS graph
from liveliness tokens, one per node and one per publisher, subscription, service or client::

    @ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS|SS|SC>/<enclave>/<namespace>/<node name>
        [/<topic>/<type>/<type hash>/<qos>]

``/`` inside a name is written ``%`` (the root namespace and enclave ``/`` become ``%``), the type
is the DDS name (``std_msgs::msg::dds_::String_``), the hash ``RIHS01_<sha256>`` (Jazzy) or
``TypeHashNotSupported`` (Humble), and the QoS
``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``
with rmw's enum values and every field equal to rmw_zenoh's default (reliable, volatile, keep
last 42, infinite durations, automatic liveliness) left empty. An entity's GID is the XXH3-128 of
its token key expression, low 64 bits first, as rmw_zenoh computes it.

These tokens are what ``ros2 node list``, ``ros2 topic list`` and ``ros2 topic info`` read.
"""

from __future__ import annotations

from dataclasses import dataclass

import xxhash

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
HUMBLE_HASH = "TypeHashNotSupported"

# rmw's QoS enum values (rmw/types.h)
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
#: rmw_zenoh's defaults (``qos.cpp``): a field equal to its default is left empty in the token.
ZENOH_DEFAULT = {"reliability": RELIABLE, "durability": VOLATILE, "history": KEEP_LAST, "depth": 42}


def mangle(name: str) -> str:
    """A ROS name as one key segment: ``/`` written ``%``."""
    return name.replace("/", "%")


def dds_type(msgtype: str) -> str:
    """rmw_zenoh's name of a message type: ``sensor_msgs/msg/JointState`` -> ``sensor_msgs::msg::dds_::JointState_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


@dataclass(frozen=True)
class QoS:
    """The QoS a token advertises (rmw enum values; durations are left at rmw_zenoh's infinite)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 10

    def keyexpr(self) -> str:
        def f(name):
            value = getattr(self, name)
            return "" if value == ZENOH_DEFAULT[name] else str(value)
        return f"{f('reliability')}:{f('durability')}:{f('history')},{f('depth')}:,:,:,,"


@dataclass(frozen=True)
class NodeName:
    """A ROS node as rmw_zenoh names it: the domain, the session's Zenoh ID, the node's entity ID."""

    domain: int
    zid: str
    name: str
    namespace: str = "/"
    enclave: str = "/"
    node_id: int = 0

    def _prefix(self, entity_id: int, kind: str) -> str:
        return (f"{ADMIN_SPACE}/{self.domain}/{self.zid}/{self.node_id}/{entity_id}/{kind}/"
                f"{mangle(self.enclave)}/{mangle(self.namespace)}/{mangle(self.name)}")

    def node_token(self) -> str:
        """The node's token key expression."""
        return self._prefix(self.node_id, NODE)

    def endpoint_token(self, entity_id: int, kind: str, topic: str, msgtype: str, type_hash: str,
                       qos: QoS = QoS()) -> str:
        """A publisher's (``MP``) or subscription's (``MS``) token key expression; ``topic`` is
        the fully qualified topic name (``/joint_states``)."""
        if kind not in (PUBLISHER, SUBSCRIPTION):
            raise ValueError(f"endpoint kind must be {PUBLISHER} or {SUBSCRIPTION}, got {kind!r}")
        if not topic.startswith("/"):
            topic = "/" + topic
        return (f"{self._prefix(entity_id, kind)}/{mangle(topic.rstrip('/'))}/{mangle(dds_type(msgtype))}/"
                f"{mangle(type_hash)}/{qos.keyexpr()}")


def gid(token: str) -> bytes:
    """An entity's GID (16 bytes) from its token key expression, as rmw_zenoh derives it."""
    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def parse_token(key: str) -> dict:
    """The fields of a token key expression (the inverse of :class:`NodeName`'s methods), for
    tests and tools: ``domain``, ``zid``, ``node_id``, ``id``, ``kind``, ``enclave``,
    ``namespace``, ``name`` and, for an endpoint, ``topic``, ``type``, ``hash``, ``qos``.
    ValueError if ``key`` is not one."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or any(not p for p in parts):
        raise ValueError(f"not an rmw_zenoh liveliness token: {key!r}")
    fields = dict(zip(("domain", "zid", "node_id", "id", "kind", "enclave", "namespace", "name"), parts[1:9]))
    for k in ("enclave", "namespace", "name"):
        fields[k] = fields[k].replace("%", "/")
    if fields["kind"] != NODE:
        if len(parts) != 13:
            raise ValueError(f"an endpoint token has 13 segments, got {len(parts)}: {key!r}")
        fields.update(topic=parts[9].replace("%", "/"), type=parts[10], hash=parts[11], qos=parts[12])
    return fields
