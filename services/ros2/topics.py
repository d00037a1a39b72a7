"""Which ROS topics feed which contract input, as configuration (a JSON5 file for any robot).

::

    {
      cloud: "/head_rgbd_sensor/depth_registered/rectified_points",   // sensor_msgs/PointCloud2
      joints: "/joint_states",                                         // sensor_msgs/JointState
      base: "/omni_base_controller/cmd_vel",                           // geometry_msgs/Twist(Stamped)
      utterance: "/groundling/utterance",                              // std_msgs/String
      distro: "jazzy",                                                 // or "humble"
      joint_map: {torso_lift: "arm_lift_joint", arm_flex: "arm_flex_joint",
                  wrist_roll: "wrist_roll_joint", gripper: "hand_motor_joint"},
    }

Every key is optional: the defaults are the Toyota HSR's ROS 2 topics and joints. ``base: null``
means the robot has no base (base velocity 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import json5

from services.ros2.convert import DISTROS, JOINT_STATE, POINTCLOUD2, STRING, TWIST, TWIST_STAMPED, JointMap

#: The HSR's topics (the speech recogniser's is groundling's own).
HSR_TOPICS = {"cloud": "/head_rgbd_sensor/depth_registered/rectified_points", "joints": "/joint_states",
              "base": "/omni_base_controller/cmd_vel", "utterance": "/groundling/utterance"}
#: Message types each input accepts.
TYPES = {"cloud": (POINTCLOUD2,), "joints": (JOINT_STATE,), "base": (TWIST, TWIST_STAMPED), "utterance": (STRING,)}


@dataclass(frozen=True)
class TopicMap:
    """Topic per input (``cloud``, ``joints``, ``base``, ``utterance``; None: not used), the ROS 2
    distribution whose message definitions decode them, and the joint map."""

    topics: dict = field(default_factory=lambda: dict(HSR_TOPICS))
    distro: str = "jazzy"
    joint_map: JointMap = field(default_factory=JointMap)

    @classmethod
    def from_dict(cls, d: dict) -> TopicMap:
        unknown = set(d) - set(HSR_TOPICS) - {"distro", "joint_map"}
        if unknown:
            raise ValueError(f"topic map: unknown keys {sorted(unknown)}")
        topics = dict(HSR_TOPICS)
        for k in HSR_TOPICS:
            if k in d:
                if d[k] is not None and (not isinstance(d[k], str) or not d[k].strip("/")):
                    raise ValueError(f"topic map: {k!r} must be a topic name or null")
                topics[k] = d[k]
        for k in ("cloud", "joints", "utterance"):
            if topics[k] is None:
                raise ValueError(f"topic map: {k!r} is required")
        distro = d.get("distro", "jazzy")
        if distro not in DISTROS:
            raise ValueError(f"topic map: distro must be one of {sorted(DISTROS)}, got {distro!r}")
        return cls(topics=topics, distro=distro, joint_map=JointMap.from_dict(d.get("joint_map", {})))

    @classmethod
    def from_file(cls, path: str | Path) -> TopicMap:
        try:
            data = json5.loads(Path(path).read_text(encoding="utf-8"))
        except ValueError as exc:
            raise ValueError(f"{path}: not JSON5: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"{path}: a topic map is an object")
        return cls.from_dict(data)

    def kind_of(self) -> dict[str, str]:
        """Topic name (leading and trailing slashes dropped) -> input kind."""
        return {t.strip("/"): k for k, t in self.topics.items() if t is not None}
