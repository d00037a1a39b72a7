"""ROS 2 messages to the contract's messages: pure functions, no Zenoh, no ROS installation.

CDR payloads are decoded with ``rosbags``' typestores (:func:`decode`); the converters take the
decoded message objects (anything with the ROS field names as attributes):

- ``sensor_msgs/msg/PointCloud2`` of any field layout -> :class:`~common.messages.PointCloud`
  (:func:`pointcloud_from_ros`);
- ``sensor_msgs/msg/JointState`` -> positions of the contract's joints through a :class:`JointMap`
  (:func:`joint_positions`); a run of them, with the base velocity of a ``geometry_msgs/msg/Twist``
  (or ``TwistStamped``) topic, -> :class:`~common.messages.JointSamples` (:func:`joint_samples`);
- ``std_msgs/msg/String`` -> :class:`~common.messages.Utterance` (:func:`utterance_from_ros`).

Every function raises :class:`ValueError` with a message naming what is wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Mapping

import numpy as np
from rosbags.typesys import Stores, get_typestore

from common.messages import JointSamples, PointCloud, Utterance

#: ROS 2 distributions whose message definitions ``rosbags`` ships.
DISTROS: dict[str, Stores] = {"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
JOINT_STATE = "sensor_msgs/msg/JointState"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
STRING = "std_msgs/msg/String"

# sensor_msgs/PointField datatypes -> numpy kinds (byte order added per message).
_POINTFIELD_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@lru_cache(maxsize=None)
def typestore(distro: str = "jazzy"):
    """The ``rosbags`` typestore of a ROS 2 distribution (``"humble"`` or ``"jazzy"``)."""
    try:
        return get_typestore(DISTROS[distro])
    except KeyError:
        raise ValueError(f"unknown ROS 2 distribution {distro!r}; known: {', '.join(DISTROS)}") from None


def decode(raw: bytes | bytearray | memoryview, msgtype: str, distro: str = "jazzy") -> Any:
    """Decode a CDR payload (with its 4-byte encapsulation header) as ``msgtype``.

    Raises
    ------
    ValueError
        The type is unknown to the typestore, or the bytes are not a CDR ``msgtype``.
    """
    store = typestore(distro)
    if msgtype not in store.types:
        raise ValueError(f"message type {msgtype!r} is not in the {distro} typestore")
    data = bytes(raw)
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"{msgtype}: not a CDR payload (encapsulation header {data[:4].hex() or 'missing'})")
    try:
        return store.deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises SerdeError, struct.error or others on bad bytes
        raise ValueError(f"{msgtype}: undecodable CDR ({len(data)} bytes): {exc}") from None


def encode(msg: Any, msgtype: str, distro: str = "jazzy") -> bytes:
    """CDR bytes (little endian, with the encapsulation header) of a ``rosbags`` message object."""
    return bytes(typestore(distro).serialize_cdr(msg, msgtype))


def stamp_seconds(header: Any) -> float:
    """A ``std_msgs/Header``'s stamp in seconds (float), computed as ``ns * 1e-9`` like a bag's
    receive times, so that a stamp and a bag time of the same nanosecond compare equal."""
    return (int(header.stamp.sec) * 10**9 + int(header.stamp.nanosec)) * 1e-9


def _check_type(msg: Any, expected: str | tuple[str, ...]) -> None:
    expected = (expected,) if isinstance(expected, str) else expected
    got = getattr(msg, "__msgtype__", None)
    if got is not None and got not in expected:
        raise ValueError(f"expected a {' or '.join(expected)}, got a {got}")


# -- PointCloud2 -------------------------------------------------------------------------------

def _field_dtype(f: Any, order: str, name: str) -> np.dtype:
    if f.datatype not in _POINTFIELD_DTYPES:
        raise ValueError(f"PointCloud2 field {name!r}: unknown datatype {f.datatype}")
    if int(getattr(f, "count", 1) or 1) != 1:
        raise ValueError(f"PointCloud2 field {name!r}: count {f.count}, expected 1")
    return np.dtype(order + _POINTFIELD_DTYPES[f.datatype])


def pointcloud_from_ros(msg: Any, situation: str = "ros2") -> PointCloud:
    """A ``sensor_msgs/PointCloud2`` as the contract's PointCloud.

    Fields ``x``, ``y``, ``z`` (float32 or float64) are read at their offsets, whatever else the
    point holds (padding, intensity, normals); colour comes from ``rgb`` (float32 whose bytes are
    ``0x00RRGGBB``, PCL's packing, or uint32) or ``rgba`` (uint32 ``0xAARRGGBB``). A point with a
    non-finite coordinate becomes a NaN row. ``row_step`` padding is skipped; ``is_bigendian`` is
    honoured.

    Returns
    -------
    PointCloud
        ``points`` float32 ``(height * width, 3)`` m, ``colors`` uint8 ``(N, 3)`` or None,
        ``stamp`` s from the header, ``frame`` the header's ``frame_id``.
    """
    _check_type(msg, POINTCLOUD2)
    width, height, step = int(msg.width), int(msg.height), int(msg.point_step)
    row_step = int(msg.row_step)
    if height < 1 and width == 0:
        height = 1
    order = ">" if msg.is_bigendian else "<"
    fields = {f.name: f for f in msg.fields}
    missing = [c for c in "xyz" if c not in fields]
    if missing:
        raise ValueError(f"PointCloud2 has no field {', '.join(missing)} (fields: {', '.join(fields) or 'none'})")
    if step <= 0 or row_step < width * step:
        raise ValueError(f"PointCloud2: point_step {step} and row_step {row_step} do not fit width {width}")
    names, formats, offsets = [], [], []
    color = next((c for c in ("rgb", "rgba") if c in fields), None)
    for name in ("x", "y", "z") + ((color,) if color else ()):
        f = fields[name]
        dt = _field_dtype(f, order, name)
        if name in "xyz" and dt.kind != "f":
            raise ValueError(f"PointCloud2 field {name!r} is not a float (datatype {f.datatype})")
        if name == color and dt.itemsize != 4:
            raise ValueError(f"PointCloud2 field {name!r} has {dt.itemsize} bytes, expected 4")
        if int(f.offset) + dt.itemsize > step:
            raise ValueError(f"PointCloud2 field {name!r} at offset {f.offset} lies outside point_step {step}")
        # Packed colour is read as the 4 raw bytes' unsigned integer, whatever its declared type.
        names.append(name)
        formats.append(np.dtype(order + "u4") if name == color else dt)
        offsets.append(int(f.offset))
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data, dtype=np.uint8)
    if data.size < height * row_step:
        raise ValueError(f"PointCloud2: {data.size} data bytes, height x row_step = {height} x {row_step}")
    rows = data[: height * row_step].reshape(height, row_step)[:, : width * step]
    pts = np.ascontiguousarray(rows).view(np.dtype({"names": names, "formats": formats, "offsets": offsets,
                                                    "itemsize": step})).reshape(-1)
    points = np.empty((pts.size, 3), dtype=np.float32)
    with np.errstate(invalid="ignore", over="ignore"):
        for i, c in enumerate("xyz"):
            points[:, i] = pts[c]
    points[~np.isfinite(points).all(axis=1)] = np.nan
    colors = None
    if color:
        packed = pts[color].astype(np.uint32)
        colors = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    return PointCloud(situation=situation, points=points, width=width, height=height, colors=colors,
                      stamp=stamp_seconds(msg.header), frame=str(msg.header.frame_id) or "camera")


# -- JointState and Twist ------------------------------------------------------------------------

#: Contract channels read as joint positions (the gripper's closing flag is derived, see JointMap).
POSITION_CHANNELS = ("torso_lift", "arm_flex", "wrist_roll")


@dataclass(frozen=True)
class JointMap:
    """Which ``JointState`` joints feed the contract's channels.

    Attributes
    ----------
    joints : mapping of str -> str
        Contract channel (``torso_lift`` m, ``arm_flex`` rad, ``wrist_roll`` rad) -> joint name.
    gripper : str
        The joint whose position is the gripper's opening; ``gripper_closing`` is 1 on a sample
        where it decreased faster than ``closing_threshold`` since the sample before, else 0.
    closing_threshold : float
        Units of the gripper joint per s (rad/s for the HSR's ``hand_motor_joint``).
    twist_timeout : float
        s; a base velocity command older than this counts as 0 (a base controller stops when its
        command stream stops).
    """

    joints: Mapping[str, str] = field(default_factory=lambda: {
        "torso_lift": "arm_lift_joint", "arm_flex": "arm_flex_joint", "wrist_roll": "wrist_roll_joint"})
    gripper: str = "hand_motor_joint"
    closing_threshold: float = 0.1
    twist_timeout: float = 0.5

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> JointMap:
        """From a topic-map file's ``"joints"`` entry: ``{"torso_lift": NAME, ..., "gripper": NAME,
        "closing_threshold": F, "twist_timeout": S}``; omitted keys keep the HSR's defaults."""
        default = cls()
        unknown = set(d) - set(POSITION_CHANNELS) - {"gripper", "closing_threshold", "twist_timeout"}
        if unknown:
            raise ValueError(f"joint map: unknown keys {sorted(unknown)}")
        joints = dict(default.joints)
        for c in POSITION_CHANNELS:
            if c in d:
                if not isinstance(d[c], str) or not d[c]:
                    raise ValueError(f"joint map: {c!r} must be a joint name")
                joints[c] = d[c]
        try:
            return cls(joints=joints, gripper=str(d.get("gripper", default.gripper)),
                       closing_threshold=float(d.get("closing_threshold", default.closing_threshold)),
                       twist_timeout=float(d.get("twist_timeout", default.twist_timeout)))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"joint map: {exc}") from None

    def sources(self) -> dict[str, str]:
        """Channel -> joint name, the gripper under ``"gripper"``."""
        return {**self.joints, "gripper": self.gripper}


def joint_positions(msg: Any, joint_map: JointMap) -> dict[str, float]:
    """The mapped joints' positions in one ``sensor_msgs/JointState``, keyed by channel (and
    ``"gripper"``); joints the message does not name are absent. Names may come in any order,
    with any other joints among them.

    Raises
    ------
    ValueError
        ``name`` and ``position`` differ in length, or a joint is named twice.
    """
    _check_type(msg, JOINT_STATE)
    names, pos = list(msg.name), np.asarray(msg.position, dtype=np.float64).reshape(-1)
    if len(names) != pos.size:
        raise ValueError(f"JointState: {len(names)} names but {pos.size} positions")
    index = {}
    for i, n in enumerate(names):
        if n in index:
            raise ValueError(f"JointState: joint {n!r} named twice")
        index[n] = i
    return {c: float(pos[index[j]]) for c, j in joint_map.sources().items() if j in index}


def twist_forward(msg: Any) -> float:
    """Forward base velocity, m/s: ``linear.x`` of a ``Twist`` or a ``TwistStamped``."""
    _check_type(msg, (TWIST, TWIST_STAMPED))
    twist = getattr(msg, "twist", msg)
    v = float(twist.linear.x)
    if not math.isfinite(v):
        raise ValueError(f"Twist: linear.x is {v}")
    return v


def base_velocity_at(t: np.ndarray, twist_t: np.ndarray, twist_v: np.ndarray, timeout: float) -> np.ndarray:
    """Base velocity at sample times ``t`` (T,) s: the latest command at or before each time
    (``twist_t`` (K,) s increasing, ``twist_v`` (K,) m/s), 0 where there is none or it is older than
    ``timeout`` s."""
    t = np.asarray(t, dtype=np.float64)
    out = np.zeros(t.shape)
    if len(twist_t) == 0:
        return out
    i = np.searchsorted(np.asarray(twist_t), t, side="right") - 1
    ok = i >= 0
    ok[ok] = (t[ok] - np.asarray(twist_t)[i[ok]]) <= timeout
    out[ok] = np.asarray(twist_v)[i[ok]]
    return out


def joint_samples(situation: str, t: np.ndarray, positions: Mapping[str, np.ndarray], joint_map: JointMap, *,
                  twist_t: np.ndarray = (), twist_v: np.ndarray = (),
                  previous_gripper: tuple[float, float] | None = None,
                  seq: int = 0, end: bool = False) -> JointSamples:
    """A JointSamples chunk with the contract's five channels.

    Parameters
    ----------
    situation : str
    t : ndarray of shape (T,)
        Sample times, s, increasing.
    positions : mapping
        Channel (``torso_lift``, ``arm_flex``, ``wrist_roll``, ``gripper``) -> positions (T,);
        NaN where unknown.
    joint_map : JointMap
    twist_t, twist_v : array-like of shape (K,)
        Base velocity commands: times (s, increasing) and forward velocity (m/s).
    previous_gripper : (float, float), optional
        ``(time, position)`` of the gripper on the sample before ``t[0]``, so that the first
        sample's closing flag is known (0 otherwise).
    seq, end : the chunk's index within the action (contract v2) and whether it is the last.
    """
    t = np.asarray(t, dtype=np.float64)
    channels = {c: np.asarray(positions.get(c, np.full(t.shape, np.nan)), dtype=np.float64)
                for c in POSITION_CHANNELS}
    channels["base_velocity"] = base_velocity_at(t, np.asarray(twist_t, dtype=np.float64),
                                                 np.asarray(twist_v, dtype=np.float64), joint_map.twist_timeout)
    g = np.asarray(positions.get("gripper", np.full(t.shape, np.nan)), dtype=np.float64)
    channels["gripper_closing"] = closing_flags(t, g, joint_map.closing_threshold, previous_gripper)
    return JointSamples(situation=situation, t=t, channels=channels, seq=seq, end=end)


def closing_flags(t: np.ndarray, opening: np.ndarray, threshold: float,
                  previous: tuple[float, float] | None = None) -> np.ndarray:
    """1.0 on each sample where the gripper's ``opening`` (T,) fell faster than ``threshold`` per s
    since the sample before, else 0.0 (also where either is NaN). ``previous`` is the
    ``(time, opening)`` of the sample before ``t[0]``, when known."""
    t = np.asarray(t, dtype=np.float64)
    g = np.asarray(opening, dtype=np.float64)
    out = np.zeros(t.shape)
    if t.size == 0:
        return out
    t0, g0 = previous if previous is not None else (np.nan, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = (g - np.concatenate([[g0], g[:-1]])) / (t - np.concatenate([[t0], t[:-1]]))
    out[rate < -abs(threshold)] = 1.0
    return out


# -- String ----------------------------------------------------------------------------------------

def utterance_from_ros(msg: Any, situation: str) -> Utterance:
    """A ``std_msgs/String`` (the speech recogniser's text) as an Utterance.

    Raises
    ------
    ValueError
        The text is empty or only white space.
    """
    _check_type(msg, STRING)
    text = str(msg.data).strip()
    if not text:
        raise ValueError("String: empty utterance")
    return Utterance(situation=situation, text=text)
