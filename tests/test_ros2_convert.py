"""ROS 2 messages -> contract messages (services/ros2/convert.py), through real CDR bytes; the
simulator's bag writer builds some of the messages."""

import numpy as np
import pytest

from common.messages import PointCloud, decode as decode_wire, encode as encode_wire
from services.ros2 import convert
from services.simulator import bag as simbag

T = convert.typestore("jazzy").types
RNG = np.random.default_rng(7)


def _cloud2(layout, width, height, *, bigendian=False, row_pad=0, distro="jazzy"):
    """A PointCloud2 with fields ``layout`` = [(name, offset, datatype)], point_step from the layout's
    last byte rounded up to 8, random x/y/z with some non-finite points, random colours."""
    n = width * height
    step = max(off + np.dtype(convert._POINTFIELD_DTYPES[dt]).itemsize for _, off, dt in layout)
    step = (step + 7) // 8 * 8 + 4  # padding the converter must skip
    order = ">" if bigendian else "<"
    rec = np.zeros(n, dtype=np.dtype({"names": [f[0] for f in layout],
                                      "formats": [order + convert._POINTFIELD_DTYPES[f[2]] for f in layout],
                                      "offsets": [f[1] for f in layout], "itemsize": step}))
    xyz = RNG.uniform(-2, 2, (n, 3)).astype(np.float32)
    xyz[::7, 1] = np.nan
    xyz[::11, 2] = np.inf
    rgb = RNG.integers(0, 256, (n, 3), dtype=np.uint32)
    for i, c in enumerate("xyz"):
        if c in rec.dtype.names:
            rec[c] = xyz[:, i]
    packed = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    for name, _, dt in layout:
        if name == "rgb" and dt == 7:
            rec[name] = packed.view(np.float32).astype(order + "f4") if not bigendian else \
                packed.astype(">u4").view(">f4")
        elif name in ("rgb", "rgba"):
            rec[name] = packed | (np.uint32(200) << 24) if name == "rgba" else packed
    rows = rec.view(np.uint8).reshape(height, width * step)
    data = np.concatenate([rows, np.full((height, row_pad), 0xAB, np.uint8)], axis=1).reshape(-1)
    fields = [T["sensor_msgs/msg/PointField"](name=nm, offset=off, datatype=dt, count=1) for nm, off, dt in layout]
    msg = T[convert.POINTCLOUD2](header=simbag.header(T, 12.5, "head_rgbd_sensor_rgb_frame"), height=height,
                                 width=width, fields=fields, is_bigendian=bigendian, point_step=step,
                                 row_step=width * step + row_pad, data=data, is_dense=False)
    expect = xyz.copy()
    expect[~np.isfinite(expect).all(axis=1)] = np.nan
    return convert.encode(msg, convert.POINTCLOUD2, distro), expect, rgb.astype(np.uint8)


LAYOUTS = {
    "xyz": [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)],
    "xyz_rgb_pcl": [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 16, 7)],
    "rgb_uint32_first": [("rgb", 0, 6), ("x", 4, 7), ("y", 8, 7), ("z", 12, 7)],
    "rgba_shuffled": [("z", 4, 7), ("intensity", 8, 7), ("x", 12, 7), ("rgba", 16, 6), ("y", 24, 7)],
}


@pytest.mark.parametrize("name", sorted(LAYOUTS))
@pytest.mark.parametrize("organized", [True, False])
@pytest.mark.parametrize("bigendian", [False, True])
def test_pointcloud2_layouts(name, organized, bigendian):
    width, height = (8, 5) if organized else (40, 1)
    raw, xyz, rgb = _cloud2(LAYOUTS[name], width, height, bigendian=bigendian, row_pad=3 if organized else 0)
    cloud = convert.pointcloud_from_ros(convert.decode(raw, convert.POINTCLOUD2), situation="s")
    assert (cloud.width, cloud.height) == (width, height)
    assert cloud.points.dtype == np.float32 and cloud.points.shape == (40, 3)
    np.testing.assert_array_equal(cloud.points, xyz)  # NaN rows where any coordinate was not finite
    assert np.isnan(cloud.points[::7]).all()
    if any(f[0] in ("rgb", "rgba") for f in LAYOUTS[name]):
        np.testing.assert_array_equal(cloud.colors, rgb)
    else:
        assert cloud.colors is None
    assert cloud.stamp == 12.5 and cloud.frame == "head_rgbd_sensor_rgb_frame"
    back = decode_wire(PointCloud, encode_wire(cloud))  # the result passes the contract's checks
    np.testing.assert_array_equal(back.points, cloud.points)


def test_pointcloud_round_trip_through_ros():
    pts = RNG.uniform(-1, 1, (12, 3)).astype(np.float32)
    pts[3] = np.nan
    cloud = PointCloud("s", pts, width=4, height=3, colors=RNG.integers(0, 256, (12, 3), dtype=np.uint8),
                       stamp=3.25, frame="cam")
    msg = simbag.pointcloud2(T, cloud.points, cloud.colors, cloud.width, cloud.height, cloud.stamp, cloud.frame)
    back = convert.pointcloud_from_ros(convert.decode(convert.encode(msg, convert.POINTCLOUD2), convert.POINTCLOUD2))
    np.testing.assert_array_equal(back.points, pts)
    np.testing.assert_array_equal(back.colors, cloud.colors)
    assert (back.width, back.height, back.stamp, back.frame) == (4, 3, 3.25, "cam")


def test_pointcloud2_without_xyz_or_short_data_is_refused():
    raw, _, _ = _cloud2([("x", 0, 7), ("y", 4, 7), ("intensity", 8, 7)], 4, 1)
    with pytest.raises(ValueError, match="no field z"):
        convert.pointcloud_from_ros(convert.decode(raw, convert.POINTCLOUD2))
    msg = convert.decode(_cloud2(LAYOUTS["xyz"], 4, 2)[0], convert.POINTCLOUD2)
    msg.data = msg.data[:-5]
    with pytest.raises(ValueError, match="data bytes"):
        convert.pointcloud_from_ros(msg)
    msg = convert.decode(_cloud2(LAYOUTS["xyz"], 4, 2)[0], convert.POINTCLOUD2)
    msg.fields[2].offset = msg.point_step - 2
    with pytest.raises(ValueError, match="outside point_step"):
        convert.pointcloud_from_ros(msg)


def _joint_state(names, positions, stamp=1.0):
    return T[convert.JOINT_STATE](header=simbag.header(T, stamp), name=list(names),
                                  position=np.asarray(positions, dtype=np.float64),
                                  velocity=np.zeros(0), effort=np.zeros(0))


def test_joint_state_with_extra_joints_in_any_order():
    jm = convert.JointMap()
    names = ["head_pan_joint", "wrist_roll_joint", "hand_motor_joint", "arm_roll_joint", "arm_lift_joint",
             "base_roll_joint", "arm_flex_joint", "wrist_flex_joint"]
    pos = [0.1, -0.4, 0.9, 0.2, 0.15, 3.0, -1.2, 0.0]
    raw = convert.encode(_joint_state(names, pos), convert.JOINT_STATE)
    got = convert.joint_positions(convert.decode(raw, convert.JOINT_STATE), jm)
    assert got == {"torso_lift": 0.15, "arm_flex": -1.2, "wrist_roll": -0.4, "gripper": 0.9}
    # a partial message (a driver publishing the gripper on its own) gives what it has
    assert convert.joint_positions(_joint_state(["hand_motor_joint"], [0.5]), jm) == {"gripper": 0.5}
    with pytest.raises(ValueError, match="3 names but 2 positions"):
        convert.joint_positions(_joint_state(["a", "b", "c"], [1, 2]), jm)
    custom = convert.JointMap.from_dict({"torso_lift": "torso_joint", "gripper": "finger_joint"})
    assert convert.joint_positions(_joint_state(["finger_joint", "torso_joint"], [0.01, 0.3]), custom) == \
        {"torso_lift": 0.3, "gripper": 0.01}
    with pytest.raises(ValueError, match="unknown keys"):
        convert.JointMap.from_dict({"elbow": "x"})


def test_joint_samples_channels_gripper_and_base_velocity():
    jm = convert.JointMap()
    t = np.arange(10) * 0.02 + 100.0
    grip = np.array([1.0, 1.0, 0.99, 0.98, 0.97, 0.97, 0.97, 0.98, 0.99, 0.99])  # closes, holds, opens
    pos = {"torso_lift": np.linspace(0, 0.01, 10), "arm_flex": np.zeros(10), "wrist_roll": np.ones(10),
           "gripper": grip}
    twist_t = np.array([99.0, 100.05, 100.09])
    twist_v = np.array([0.3, 0.1, -0.2])
    js = convert.joint_samples("s", t, pos, jm, twist_t=twist_t, twist_v=twist_v, previous_gripper=(99.98, 1.01),
                               end=True)
    assert set(js.channels) == {"torso_lift", "arm_flex", "wrist_roll", "base_velocity", "gripper_closing"}
    # the sample before (1.01 at 99.98) makes the first sample a closing one too
    np.testing.assert_array_equal(js.channels["gripper_closing"], [1, 0, 1, 1, 1, 0, 0, 0, 0, 0])
    # 99.0's command is older than twist_timeout at 100.0: 0; then held until the next command
    np.testing.assert_allclose(js.channels["base_velocity"], [0, 0, 0, 0.1, 0.1, -0.2, -0.2, -0.2, -0.2, -0.2])
    assert js.end and js.situation == "s"
    # the sample before tells the first sample's flag
    first = convert.joint_samples("s", t[:2], {"gripper": np.array([0.9, 0.9])}, jm, previous_gripper=(99.98, 1.0))
    assert first.channels["gripper_closing"].tolist() == [1.0, 0.0]
    assert np.isnan(first.channels["torso_lift"]).all()


def test_twist_and_twist_stamped():
    v3 = T["geometry_msgs/msg/Vector3"]
    tw = T[convert.TWIST](linear=v3(x=0.12, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.3))
    assert convert.twist_forward(convert.decode(convert.encode(tw, convert.TWIST), convert.TWIST)) == 0.12
    st = T[convert.TWIST_STAMPED](header=simbag.header(T, 1.0), twist=tw)
    assert convert.twist_forward(st) == 0.12


def test_string_to_utterance():
    s = convert.decode(convert.encode(T[convert.STRING](data=" lift up the red cup "), convert.STRING),
                       convert.STRING)
    u = convert.utterance_from_ros(s, "hsr1-1")
    assert (u.text, u.situation) == ("lift up the red cup", "hsr1-1")
    with pytest.raises(ValueError, match="empty utterance"):
        convert.utterance_from_ros(T[convert.STRING](data="  "), "x")


@pytest.mark.parametrize("distro", ["humble", "jazzy"])
def test_both_distros_decode(distro):
    raw = convert.encode(convert.typestore(distro).types[convert.STRING](data="hi"), convert.STRING, distro)
    assert convert.decode(raw, convert.STRING, distro).data == "hi"
    raw, xyz, _ = _cloud2(LAYOUTS["xyz_rgb_pcl"], 3, 2, distro=distro)
    np.testing.assert_array_equal(convert.pointcloud_from_ros(convert.decode(raw, convert.POINTCLOUD2, distro)).points,
                                  xyz)


def test_bad_input_is_a_value_error_saying_what():
    good = convert.encode(_joint_state(["arm_lift_joint"], [0.1]), convert.JOINT_STATE)
    with pytest.raises(ValueError, match="undecodable CDR"):
        convert.decode(good[:9], convert.JOINT_STATE)
    with pytest.raises(ValueError, match="not a CDR payload"):
        convert.decode(b"\x07\x07garbage", convert.JOINT_STATE)
    with pytest.raises(ValueError, match="not a CDR payload"):
        convert.decode(b"", convert.STRING)
    with pytest.raises(ValueError, match="not in the jazzy typestore"):
        convert.decode(good, "my_msgs/msg/Unknown")
    with pytest.raises(ValueError, match="unknown ROS 2 distribution"):
        convert.decode(good, convert.STRING, "foxy")
    # a message of the wrong type given to a converter
    with pytest.raises(ValueError, match="expected a sensor_msgs/msg/PointCloud2, got a sensor_msgs/msg/JointState"):
        convert.pointcloud_from_ros(convert.decode(good, convert.JOINT_STATE))
    with pytest.raises(ValueError, match="expected a std_msgs/msg/String"):
        convert.utterance_from_ros(convert.decode(good, convert.JOINT_STATE), "s")
    # a JointState's bytes read as a PointCloud2 (a wrong type on a topic) do not decode
    with pytest.raises(ValueError, match="PointCloud2"):
        convert.pointcloud_from_ros(convert.decode(good, convert.POINTCLOUD2))
