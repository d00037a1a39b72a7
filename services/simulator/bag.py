"""The simulated scenario as a ROS 2 recording: a rosbag2 (MCAP) with an HSR's topics and types.

What a live HSR and its tutor would have produced, written with ``rosbags`` (no ROS needed): no
situation IDs, only continuous streams. Per situation, from its start ``T``:

- ``T``: the instruction on ``/groundling/utterance`` (``std_msgs/msg/String``);
- ``T + 0.2``: the head camera's frame on ``/head_rgbd_sensor/depth_registered/rectified_points``
  (``sensor_msgs/msg/PointCloud2``, organized, x/y/z float32 and PCL's packed float ``rgb``);
- from ``T + 0.5``: the teleoperated trajectory at its rate on ``/joint_states``
  (``sensor_msgs/msg/JointState``, all of the HSR's joints: ``arm_lift_joint`` = torso lift,
  ``arm_flex_joint``, ``wrist_roll_joint``, ``hand_motor_joint`` = the gripper's opening, which
  falls at ``CLOSING_SPEED`` rad/s while the trajectory's ``gripper_closing`` is 1) and its base
  velocity on ``/omni_base_controller/cmd_vel`` (``geometry_msgs/msg/Twist``);
- then the robot holds its last pose for ``hold`` s, the tutor brings it (gripper open again) to the
  next trajectory's first pose in ``reset`` s, and ``gap`` s later the next situation starts.

Joint states go on at the trajectory's rate the whole time, as a robot's joint state publisher
does. Every message's bag time is its header stamp (the String and the Twist have none: their
publication time).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from services.simulator.scenario import FRAME, Scenario

#: The HSR's topics in ROS 2 (the speech topic is groundling's own).
TOPICS = {"cloud": "/head_rgbd_sensor/depth_registered/rectified_points", "joints": "/joint_states",
          "base": "/omni_base_controller/cmd_vel", "utterance": "/groundling/utterance"}
#: The HSR's joints as its joint state publisher lists them; the simulated ones are the mapped four.
HSR_JOINTS = ("arm_lift_joint", "arm_flex_joint", "arm_roll_joint", "wrist_flex_joint", "wrist_roll_joint",
              "head_pan_joint", "head_tilt_joint", "hand_motor_joint")
_SIMULATED = {"arm_lift_joint": "torso_lift", "arm_flex_joint": "arm_flex", "wrist_roll_joint": "wrist_roll"}
#: Gripper opening, rad: fully open, and its speed while closing (rad/s).
OPEN, CLOSING_SPEED = 1.0, 0.5

_TYPES = {"cloud": "sensor_msgs/msg/PointCloud2", "joints": "sensor_msgs/msg/JointState",
          "base": "geometry_msgs/msg/Twist", "utterance": "std_msgs/msg/String"}


def header(T, stamp: float, frame_id: str = ""):
    """A ``std_msgs/Header`` (``T``: a typestore's types) at ``stamp`` s, rounded to the ns."""
    ns = int(round(stamp * 1e9))
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9),
                                    frame_id=frame_id)


def pointcloud2(T, points: np.ndarray, colors: np.ndarray | None, width: int, height: int, stamp: float,
                frame_id: str):
    """A ``sensor_msgs/PointCloud2``: x, y, z float32 at 0, 4, 8, PCL's packed float ``rgb`` at 12
    (``0x00RRGGBB``) when there are colours, 16-byte points.

    Parameters
    ----------
    T : the ``types`` of a rosbags typestore
    points : ndarray of shape (height * width, 3), float32, m, NaN rows for invalid pixels
    colors : ndarray of shape (height * width, 3), uint8, or None
    """
    rec = np.zeros(points.shape[0], dtype=np.dtype({"names": ["x", "y", "z", "rgb"],
                                                    "formats": ["<f4", "<f4", "<f4", "<u4"],
                                                    "offsets": [0, 4, 8, 12], "itemsize": 16}))
    pts = np.asarray(points, dtype=np.float32)
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    field = T["sensor_msgs/msg/PointField"]
    fields = [field(name=c, offset=4 * i, datatype=7, count=1) for i, c in enumerate("xyz")]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint32)
        rec["rgb"] = (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]
        fields.append(field(name="rgb", offset=12, datatype=7, count=1))
    return T["sensor_msgs/msg/PointCloud2"](
        header=header(T, stamp, frame_id), height=int(height), width=int(width), fields=fields,
        is_bigendian=False, point_step=16, row_step=16 * int(width), data=rec.view(np.uint8).reshape(-1),
        is_dense=bool(np.isfinite(pts).all()))


def gripper_opening(closing: np.ndarray, t: np.ndarray, start: float) -> np.ndarray:
    """The gripper's opening (rad) from a ``gripper_closing`` flag (T,) at times ``t`` (T,) s,
    starting at ``start``: it falls by ``CLOSING_SPEED * dt`` on each closing sample."""
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0] if t.size > 1 else 0.02))
    return start - CLOSING_SPEED * np.cumsum(dt * (np.asarray(closing) > 0.5))


def scenario_events(scenario: Scenario, start: int = 0, count: int | None = None, t0: float = 1.7e9, *,
                    hold: float = 3.0, reset: float = 2.0, gap: float = 1.0):
    """The recording's messages in time order: ``(stamp s, kind, payload)`` with ``kind`` one of
    ``"utterance"`` (text), ``"cloud"`` ((points, colors, width, height)), ``"joints"``
    (dict joint name -> position) and ``"base"`` (forward velocity, m/s).

    Yields situation by situation, rendering each frame (about 0.2 s) as it comes.
    """
    end = len(scenario) if count is None else min(len(scenario), start + count)
    T = t0
    pose = None  # the robot's joints as the previous situation left them
    for index in range(start, end):
        sit = scenario[index]
        traj = sit.trajectory
        rate_dt = float(np.median(np.diff(traj.t)))
        t = traj.t - traj.t[0] + T + 0.5
        joints = {j: traj.channels[c] for j, c in _SIMULATED.items()}
        joints["hand_motor_joint"] = gripper_opening(traj.channels["gripper_closing"], traj.t, OPEN)
        first = {j: float(v[0]) for j, v in joints.items()}
        events = [(T, "utterance", sit.text)]
        frame = sit.frame()
        events.append((T + 0.2, "cloud", (frame.points, frame.colors, frame.width, frame.height)))
        # before the trajectory: still at its first pose, or the tutor's reset from the last one
        before = np.arange(T - reset - gap, t[0] - rate_dt / 2, rate_dt) if pose is not None else \
            np.arange(T - 1.0, t[0] - rate_dt / 2, rate_dt)
        for tb in before:
            if pose is None:
                q = first
            else:
                f = float(np.clip((tb - (T - reset - gap)) / reset, 0.0, 1.0))
                q = {j: pose[j] + f * (first[j] - pose[j]) for j in first}
            events.append((float(tb), "joints", q))
        for k, tk in enumerate(t):
            events.append((float(tk), "base", float(traj.channels["base_velocity"][k])))
            events.append((float(tk), "joints", {j: float(v[k]) for j, v in joints.items()}))
        last = {j: float(v[-1]) for j, v in joints.items()}
        for th in np.arange(t[-1] + rate_dt, t[-1] + hold, rate_dt):
            events.append((float(th), "joints", last))
        pose = last
        T = t[-1] + hold + reset + gap
        events.sort(key=lambda e: e[0])
        yield from events


def write_bag(path: str | Path, scenario: Scenario, start: int = 0, count: int | None = None, t0: float = 1.7e9,
              distro: str = "jazzy", storage: str = "mcap", log=None) -> dict[str, int]:
    """Write the scenario's situations ``start .. start + count - 1`` as a rosbag2 recording.

    ``path`` ending in ``.mcap`` gives that single MCAP file (what ``ros2 bag play`` and Foxglove
    open); any other path a rosbag2 directory (``metadata.yaml`` and the storage file inside), as
    ``ros2 bag record -s mcap|sqlite3 -o PATH`` writes. Returns messages written per topic kind.
    """
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists already; not overwriting")
    store = get_typestore({"humble": Stores.ROS2_HUMBLE, "jazzy": Stores.ROS2_JAZZY}[distro])
    T = store.types
    single = path.suffix == ".mcap"
    if single and storage != "mcap":
        raise ValueError(f"{path}: a single .mcap file holds MCAP storage only")
    tmp = Path(tempfile.mkdtemp(prefix=".bag-", dir=path.parent)) if single else None
    target = tmp / path.stem if single else path
    counts = dict.fromkeys(TOPICS, 0)
    try:
        with Writer(target, version=9, storage_plugin=plugin) as writer:
            conns = {k: writer.add_connection(TOPICS[k], _TYPES[k], typestore=store) for k in TOPICS}
            v3 = T["geometry_msgs/msg/Vector3"]
            for stamp, kind, payload in scenario_events(scenario, start, count, t0):
                if kind == "utterance":
                    msg = T["std_msgs/msg/String"](data=payload)
                    if log:
                        log.info("%.3f %r", stamp, payload)
                elif kind == "cloud":
                    msg = pointcloud2(T, *payload, stamp=stamp, frame_id=FRAME)
                elif kind == "joints":
                    msg = T["sensor_msgs/msg/JointState"](
                        header=header(T, stamp), name=list(HSR_JOINTS),
                        position=np.array([payload.get(j, 0.0) for j in HSR_JOINTS], dtype=np.float64),
                        velocity=np.zeros(0), effort=np.zeros(0))
                else:
                    msg = T["geometry_msgs/msg/Twist"](linear=v3(x=payload, y=0.0, z=0.0),
                                                       angular=v3(x=0.0, y=0.0, z=0.0))
                writer.write(conns[kind], int(round(stamp * 1e9)), store.serialize_cdr(msg, _TYPES[kind]))
                counts[kind] += 1
        if single:
            (target / f"{path.stem}.mcap").rename(path)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return counts
