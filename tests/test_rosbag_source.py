"""ROS bags as a frame source: bags written here with rosbags' own writers, read back through the source."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rosbags", reason="the ros extra (rosbags) is not installed")

from rosbags.typesys import Stores, get_typestore  # noqa: E402

from flowavoid.errors import SourceError  # noqa: E402
from flowavoid.frames.base import open_source  # noqa: E402
from flowavoid.frames.rosbag import RosbagSource  # noqa: E402

FPS = 10.0
YAW_RATE = 0.5  # rad/s about body z (up): the drone turns left
W, H = 64, 48


def _messages(ts, n_frames=5, compressed=False):
    """(topic, msgtype, t_ns, message) in time order: frames at 10 fps, IMU at 200 Hz, odometry at 20 Hz."""
    import cv2

    m = ts.types
    def header(t):
        return m["std_msgs/msg/Header"](stamp=m["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int(round((t % 1) * 1e9))),
                                        frame_id="camera")
    def vec(x=0.0, y=0.0, z=0.0):
        return m["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)
    out = []
    t0 = 100.0
    for k in range(int(n_frames / FPS * 200) + 1):
        t = t0 + k / 200
        imu = m["sensor_msgs/msg/Imu"](header=header(t), orientation=m["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1),
                                       orientation_covariance=np.zeros(9), angular_velocity=vec(z=YAW_RATE),
                                       angular_velocity_covariance=np.zeros(9), linear_acceleration=vec(z=9.81),
                                       linear_acceleration_covariance=np.zeros(9))
        out.append(("/imu", "sensor_msgs/msg/Imu", t, imu))
    for k in range(n_frames * 2):
        t = t0 + k / 20 + 0.001
        pose = m["geometry_msgs/msg/PoseWithCovariance"](
            pose=m["geometry_msgs/msg/Pose"](position=m["geometry_msgs/msg/Point"](x=0, y=0, z=0),
                                             orientation=m["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1)),
            covariance=np.zeros(36))
        twist = m["geometry_msgs/msg/TwistWithCovariance"](
            twist=m["geometry_msgs/msg/Twist"](linear=vec(x=1.5, y=0.25), angular=vec(z=YAW_RATE)), covariance=np.zeros(36))
        out.append(("/odom", "nav_msgs/msg/Odometry", t,
                    m["nav_msgs/msg/Odometry"](header=header(t), child_frame_id="base_link", pose=pose, twist=twist)))
    for i in range(n_frames):
        t = t0 + i / FPS + 0.002
        img = np.zeros((H, W, 3), np.uint8)
        img[:, : 4 + 4 * i] = (200, 100, 0)  # BGR: blue band growing
        if compressed:
            data = np.frombuffer(cv2.imencode(".png", img)[1].tobytes(), np.uint8)
            msg = m["sensor_msgs/msg/CompressedImage"](header=header(t), format="png", data=data)
            out.append(("/camera/image/compressed", "sensor_msgs/msg/CompressedImage", t, msg))
        else:
            rgb = np.ascontiguousarray(img[..., ::-1]).reshape(-1)
            msg = m["sensor_msgs/msg/Image"](header=header(t), height=H, width=W, encoding="rgb8", is_bigendian=0,
                                             step=W * 3, data=rgb)
            out.append(("/camera/image_raw", "sensor_msgs/msg/Image", t, msg))
    return sorted(out, key=lambda item: item[2])


def _write_ros2(path, compressed=False, mcap=False):
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if mcap else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        conns = {}
        for topic, msgtype, t, msg in _messages(ts, compressed=compressed):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], int(round(t * 1e9)), ts.serialize_cdr(msg, msgtype))
    return path


def _write_ros1(path):
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    with Writer(path) as writer:
        conns = {}
        for topic, msgtype, t, msg in _messages(get_typestore(Stores.ROS2_HUMBLE)):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], int(round(t * 1e9)), ts.serialize_ros1(_to_ros1(msg, ts), msgtype))
    return path


def _to_ros1(msg, ts):
    """A ROS 2 message object as the ROS 1 type of the same name (headers gain a seq)."""
    import dataclasses

    cls = ts.types[msg.__msgtype__]
    values = {}
    for f in dataclasses.fields(cls):
        if f.name == "seq":
            values[f.name] = 0
            continue
        v = getattr(msg, f.name)
        values[f.name] = _to_ros1(v, ts) if hasattr(v, "__msgtype__") else v
    return cls(**values)


def _check_source(src):
    frames = list(src)
    assert len(frames) == 5 and frames[0].size == (W, H)
    # rgb8 decoded to BGR; the band grows by 4 px per frame
    assert tuple(frames[2].image[0, 0]) == (200, 100, 0) and tuple(frames[2].image[0, 12]) == (0, 0, 0)
    assert [f.timestamp_s for f in frames] == pytest.approx([100.002 + i / FPS for i in range(5)], abs=1e-6)
    assert src.fps == pytest.approx(FPS, rel=0.05)


def test_ros2_bag_frames_gyro_rotation_and_velocity(tmp_path):
    bag = _write_ros2(tmp_path / "flight")
    src = open_source(str(bag))
    assert isinstance(src, RosbagSource)
    assert src.topics == {"image": "/camera/image_raw", "imu": "/imu", "odom": "/odom"}
    assert src.length() == 5
    seen = []
    for frame in src:
        seen.append(src.sensors_for(frame.index))
    telemetry, rotation = seen[0]
    assert rotation is None  # nothing to rotate from before the first frame
    assert telemetry.forward_mps == pytest.approx(1.5) and telemetry.lateral_mps == pytest.approx(-0.25)
    for _, rotation in seen[1:]:
        # yaw left by 0.05 rad per frame: about the camera's y axis (down); a direction straight
        # ahead in the earlier camera frame now points right (+x) in this one
        angle = math.acos((np.trace(rotation) - 1) / 2)
        assert angle == pytest.approx(YAW_RATE / FPS, rel=0.06)
        ahead = rotation @ np.array([0.0, 0.0, 1.0])
        assert ahead[0] > 0.04 and abs(ahead[1]) < 1e-9


def test_ros2_bag_of_compressed_images(tmp_path):
    _check_source(open_source(str(_write_ros2(tmp_path / "c", compressed=True))))


def test_ros2_bag_in_mcap_storage_and_the_bare_mcap_file(tmp_path):
    bag = _write_ros2(tmp_path / "m", mcap=True)
    _check_source(open_source(str(bag)))
    (mcap_file,) = bag.glob("*.mcap")
    _check_source(open_source(str(mcap_file)))


def test_ros1_bag(tmp_path):
    src = open_source(str(_write_ros1(tmp_path / "flight.bag")))
    _check_source(src)


def test_bag_errors(tmp_path):
    bag = _write_ros2(tmp_path / "flight")
    with pytest.raises(SourceError, match="no topic '/nope'"):
        RosbagSource(path=str(bag), image_topic="/nope")
    bad = tmp_path / "bad.bag"
    bad.write_bytes(b"not a bag at all")
    with pytest.raises(SourceError, match="cannot open"):
        open_source(str(bad))


def test_run_feeds_the_bag_gyro_to_the_pipeline(tmp_path, monkeypatch):
    from flowavoid.pipeline import Pipeline
    from flowavoid.runner import run_pipeline

    calls = []
    original = Pipeline.process

    def spy(self, frame, telemetry=None, **kwargs):
        calls.append((telemetry, kwargs.get("rotation")))
        return original(self, frame, telemetry, **kwargs)

    monkeypatch.setattr(Pipeline, "process", spy)
    with open_source(str(_write_ros2(tmp_path / "flight"))) as src:
        run_pipeline(src, Pipeline.from_preset("default"), progress=False)
    assert len(calls) == 5 and calls[0][1] is None
    assert all(r is not None and r.shape == (3, 3) for _, r in calls[1:])
    assert all(t.forward_mps == pytest.approx(1.5) for t, _ in calls)
