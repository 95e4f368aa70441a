"""Frames (and the gyro and velocity) from a ROS 1 bag, a ROS 2 bag folder or an MCAP file.

Read with the ``rosbags`` package (the ``ros`` extra), no ROS installation needed.  The image
topic (``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``) gives the frames, at the
message's header stamp.  When present, an IMU topic (``sensor_msgs/Imu``) gives the camera's
rotation between frames (the angular velocity integrated over the messages in between) and an
odometry topic (``nav_msgs/Odometry``) the body velocity: :meth:`RosbagSource.sensors_for`
hands both to the pipeline for each frame, as a drone's gyro and telemetry would.

Axes follow ROS REP 103: the IMU and the odometry twist are in a body frame with x forward, y
left, z up; the camera looks forward (optical frame: x right, y down, z forward).  Another
mounting can be given as ``body_to_camera`` (a 3x3 matrix, rows = camera axes in body axes).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from flowavoid.errors import MissingDependencyError, SourceError
from flowavoid.frames.base import SOURCES, FrameSource
from flowavoid.settings import Settings
from flowavoid.types import Telemetry

log = logging.getLogger(__name__)

__all__ = ["RosbagSource", "is_rosbag", "FLU_TO_OPTICAL", "IMAGE_TYPES"]

#: Camera optical axes (x right, y down, z forward) in REP-103 body axes (x forward, y left, z up).
FLU_TO_OPTICAL = ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0), (1.0, 0.0, 0.0))
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_IMU_TYPE = "sensor_msgs/msg/Imu"
_ODOM_TYPE = "nav_msgs/msg/Odometry"
_ENCODINGS = {"bgr8": ("bgr", 3), "rgb8": ("rgb", 3), "mono8": ("gray", 1), "8UC1": ("gray", 1),
              "bgra8": ("bgra", 4), "rgba8": ("rgba", 4), "8UC3": ("bgr", 3)}


def is_rosbag(path: str | Path) -> bool:
    """Whether ``path`` looks like a bag: a ``.bag`` / ``.mcap`` file or a folder with ``metadata.yaml``."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.suffix.lower() in (".bag", ".mcap") and p.is_file()


def _stamp_s(msg: Any, fallback_ns: int) -> float:
    stamp = getattr(getattr(msg, "header", None), "stamp", None)
    if stamp is not None:
        t = float(getattr(stamp, "sec", 0)) + float(getattr(stamp, "nanosec", getattr(stamp, "nsec", 0))) * 1e-9
        if t > 0:
            return t
    return fallback_ns * 1e-9


def _image_of(msg: Any, msgtype: str) -> tuple[np.ndarray | None, str]:
    import cv2

    if msgtype.endswith("CompressedImage"):
        data = np.frombuffer(bytes(msg.data), np.uint8)
        return (cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None), "bgr"
    enc = _ENCODINGS.get(str(msg.encoding))
    if enc is None:
        raise SourceError(f"image encoding {msg.encoding!r}: expected one of {', '.join(_ENCODINGS)}")
    order, channels = enc
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    raw = np.frombuffer(bytes(msg.data), np.uint8)
    if raw.size < h * step or step < w * channels:
        return None, order
    rows = raw[: h * step].reshape(h, step)[:, : w * channels]
    return np.ascontiguousarray(rows.reshape(h, w, channels) if channels > 1 else rows.reshape(h, w)), order


@SOURCES.register("rosbag")
class RosbagSource(FrameSource):
    """Frames from the image topic of a ROS bag; gyro rotation and velocity from its IMU / odometry."""

    class Settings(Settings):
        path: str = Field(..., description="ROS 1 .bag file, ROS 2 bag folder (with metadata.yaml) or .mcap file.")
        image_topic: str | None = Field(None, description="Image topic; None: the first Image / CompressedImage topic.")
        imu_topic: str | None = Field(None, description="IMU topic; None: the first sensor_msgs/Imu topic, if any.")
        odom_topic: str | None = Field(None, description="Odometry topic; None: the first nav_msgs/Odometry topic, if any.")
        max_frames: int | None = Field(None, ge=1, description="Stop after this many frames.")
        body_to_camera: tuple[tuple[float, float, float], ...] = Field(FLU_TO_OPTICAL, description=(
            "Camera optical axes (rows) in the IMU / odometry body axes; the default is a forward camera "
            "on a REP-103 body."))

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        try:
            from rosbags.highlevel import AnyReader  # noqa: F401
        except ImportError:
            raise MissingDependencyError("rosbags", "ros", "reading ROS bags") from None
        path = Path(self.settings.path).expanduser()
        if not path.exists():
            raise SourceError(f"{path}: no such bag")
        self.path = path
        m = np.asarray(self.settings.body_to_camera, np.float64)
        if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6):
            raise SourceError(f"body_to_camera: expected a 3x3 rotation matrix, got {self.settings.body_to_camera}")
        self._body_to_camera = m
        self._sensors: dict[int, tuple[Telemetry | None, np.ndarray | None]] = {}
        self.topics: dict[str, str | None] = {}
        self.fps = self._probe()

    @property
    def name(self) -> str:
        return f"rosbag {self.path.name}"

    @contextmanager
    def _reader(self) -> Iterator[Any]:
        """The bag, opened (a bag rosbags cannot read is one SourceError line)."""
        from rosbags.highlevel import AnyReader, AnyReaderError

        reader = AnyReader([self.path])
        try:
            reader.open()
        except (AnyReaderError, OSError, ValueError, KeyError) as exc:
            raise SourceError(f"cannot open {self.path} as a ROS bag: {exc}") from None
        try:
            yield reader
        finally:
            reader.close()

    def _pick(self, connections: list[Any], wanted: str | None, types: tuple[str, ...], role: str) -> Any:
        if wanted is not None:
            match = [c for c in connections if c.topic == wanted]
            if not match:
                raise SourceError(f"{self.path.name}: no topic {wanted!r} ({role}); topics: "
                                  f"{', '.join(sorted({c.topic for c in connections}))}")
            return match[0]
        match = [c for c in connections if c.msgtype in types]
        return match[0] if match else None

    def _probe(self) -> float | None:
        """Choose the topics (failing early on a bag without images) and estimate the frame rate."""
        with self._reader() as reader:
            conns = list(reader.connections)
            s = self.settings
            image = self._pick(conns, s.image_topic, IMAGE_TYPES, "images")
            if image is None:
                raise SourceError(f"{self.path.name}: no image topic (sensor_msgs/Image or CompressedImage)")
            imu = self._pick(conns, s.imu_topic, (_IMU_TYPE,), "IMU")
            odom = self._pick(conns, s.odom_topic, (_ODOM_TYPE,), "odometry")
            self.topics = {"image": image.topic, "imu": imu and imu.topic, "odom": odom and odom.topic}
            times = []
            for _, t_ns, _ in reader.messages(connections=[image]):
                times.append(t_ns * 1e-9)
                if len(times) >= 31:
                    break
        span = times[-1] - times[0] if len(times) > 1 else 0.0
        return (len(times) - 1) / span if span > 0 else None

    def length(self) -> int | None:
        """Image messages in the bag (capped by ``max_frames``), for progress bars."""
        with self._reader() as reader:
            n = sum(int(c.msgcount or 0) for c in reader.connections if c.topic == self.topics["image"])
        return n if self.settings.max_frames is None else min(n, self.settings.max_frames)

    def sensors_for(self, index: int) -> tuple[Telemetry | None, np.ndarray | None]:
        """``(telemetry, rotation)`` for the frame ``index`` just delivered: the odometry velocity (or
        None) and the gyro's ``(3, 3)`` camera rotation since the previous frame (None without an IMU
        or for the first frame); a direction ``d`` in the earlier camera frame is ``R @ d`` in this one."""
        return self._sensors.pop(index, (None, None))

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        import cv2

        topics = {t for t in self.topics.values() if t}
        index = 0
        rot = np.eye(3)  # camera rotation accumulated since the previous frame (camera axes)
        last_imu_t: float | None = None
        velocity: tuple[float, float, float] | None = None
        have_previous = False
        with self._reader() as reader:
            conns = [c for c in reader.connections if c.topic in topics]
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == self.topics["imu"]:
                    t = _stamp_s(msg, t_ns)
                    w = msg.angular_velocity
                    omega = self._body_to_camera @ np.array([w.x, w.y, w.z], np.float64)
                    if last_imu_t is not None and 0 < t - last_imu_t < 1.0 and np.isfinite(omega).all():
                        step, _ = cv2.Rodrigues(omega * (t - last_imu_t))
                        rot = rot @ step
                    last_imu_t = t
                    continue
                if conn.topic == self.topics["odom"]:
                    v = msg.twist.twist.linear
                    velocity = (float(v.x), float(v.y), float(v.z))
                    continue
                image, order = _image_of(msg, conn.msgtype)
                telemetry = None
                if velocity is not None:
                    # body x forward, y left, z up -> forward, lateral (right), vertical (up)
                    telemetry = Telemetry(forward_mps=velocity[0], lateral_mps=-velocity[1], vertical_mps=velocity[2])
                rotation = rot.T.copy() if have_previous and self.topics["imu"] and last_imu_t is not None else None
                self._sensors[index] = (telemetry, rotation)
                rot, have_previous = np.eye(3), True
                yield index, _stamp_s(msg, t_ns), image, order
                index += 1
                if self.settings.max_frames is not None and index >= self.settings.max_frames:
                    return

