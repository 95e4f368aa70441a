"""Sensor and link models: what the flight loop gets from the simulated drone.

The renderer gives a perfect image at the exact time of the step; a real drone's pipeline sees
something else.  :class:`SensorModel` turns each rendered frame and the drone's true state into
what a drone reports, with one typed :class:`SensorSettings` per *profile*:

* **camera**: motion blur over the exposure (from the body's rotation and sideways motion),
  slow auto-exposure changes (a log-normal gain that drifts back to 1), pixel noise;
* **link**: H.264 encode and decode of every frame at a fixed bitrate (through PyAV, as the
  Tello's stream is), frames dropped at random, video latency with jitter (a frame captured at
  ``t`` arrives at ``t + latency_s + jitter_s |N(0, 1)|``, but not before the frame ahead of it:
  the stream decodes in order; when several have arrived since the last step, the newest is
  delivered, as a latest-value receiver does);
* **gyro**: the rotation between the two frames the pipeline last got, with angle random walk
  and a constant per-episode bias;
* **telemetry**: velocity quantised (the Tello reports whole dm/s) and delayed, yaw in whole
  degrees, and no position on a Tello (``position_m = None``: the goal bearing then comes from
  dead reckoning, :class:`~flowavoid.sim.navigation.DeadReckoning`).

Profiles (:data:`SENSOR_PROFILES`): ``ideal`` (all off: the renderer's frame, exact state; the
simulator's behaviour before sensor models existed) and ``tello`` (defaults below, with where
each number comes from).  Every random draw comes from a generator seeded by the episode seed,
so a sensor profile never changes the world and the same seed always gives the same readings.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import Field

from flowavoid.errors import ConfigError, MissingDependencyError
from flowavoid.settings import Settings
from flowavoid.types import CameraModel, Frame, Telemetry

__all__ = ["SensorSettings", "SENSOR_PROFILES", "sensor_settings", "SensorModel", "SensorReading", "H264Link",
           "TrueState"]


class SensorSettings(Settings):
    """One sensor profile; every field at its 'off' value is the ideal sensor."""

    latency_s: float = Field(0.0, ge=0.0, le=5.0, description="Video latency: capture to arrival, seconds")
    latency_jitter_s: float = Field(0.0, ge=0.0, le=2.0, description="Extra latency, |N(0, 1)| times this, seconds")
    frame_drop_prob: float = Field(0.0, ge=0.0, lt=1.0, description="Probability that a frame never arrives")
    h264_bitrate_kbps: float = Field(0.0, ge=0.0, description="H.264 encode/decode at this bitrate (0 = off)")
    h264_gop: int = Field(30, ge=1, le=600, description="Frames between H.264 key frames")
    exposure_s: float = Field(0.0, ge=0.0, le=0.2, description="Exposure time for motion blur (0 = none)")
    blur_depth_m: float = Field(4.0, gt=0.0, description="Scene depth assumed for blur from sideways motion")
    exposure_drift: float = Field(0.0, ge=0.0, le=1.0,
                                  description="Std of the log auto-exposure gain (0 = constant exposure)")
    exposure_tau_s: float = Field(3.0, gt=0.0, description="Time constant of the exposure drift")
    pixel_noise: float = Field(0.0, ge=0.0, le=50.0, description="Std of additive pixel noise (0-255 scale)")
    gyro_noise_dps_rt_s: float = Field(0.0, ge=0.0, description="Gyro angle random walk, deg / sqrt(s)")
    gyro_bias_dps: float = Field(0.0, ge=0.0, description="Std of the per-episode gyro bias, deg/s per axis")
    velocity_step_mps: float = Field(0.0, ge=0.0, description="Reported velocity resolution (0 = exact)")
    velocity_delay_s: float = Field(0.0, ge=0.0, le=2.0, description="Age of the reported velocity")
    yaw_step_deg: float = Field(0.0, ge=0.0, description="Reported yaw resolution (0 = exact)")
    position: bool = Field(True, description="Report the position (a Tello does not)")
    frame_timestamps: Literal["capture", "arrival"] = Field(
        "capture", description="What a delivered frame's timestamp_s (and its age) is counted from: its capture "
        "(a drone that stamps its frames), or its arrival (a receiver that stamps frames as they come, as "
        "flowavoid's Tello receiver must: the Tello's stream carries no capture time). Flying straight at walls "
        "under the tello profile (wall, pole, wall_gap, seeds 0-1), arrival stamps put the time between frames "
        "at 0.51-1.71 times the true one (5th-95th percentile) and doubled the frame-wide looming's median TTC "
        "error (0.21 -> 0.49)")


#: ``ideal``: today's perfect sensors. ``tello``: a DJI Tello streaming to a laptop over WiFi.
#: Latency 150 ms + jitter (users measure 100-300 ms end to end); 5 % frames lost; 2.5 Mbit/s
#: at 960x720 and 30 fps is about 0.12 bit per pixel and frame, 150 kbit/s at 320x240 and 15 fps;
#: 8 ms exposure outdoors; a MEMS gyro (MPU-class: ~0.3 deg/sqrt(s) with vibration, bias of
#: 0.5 deg/s after the start-up calibration); velocity in whole dm/s, 100 ms old; yaw in whole
#: degrees; no position.
SENSOR_PROFILES: dict[str, dict[str, Any]] = {
    "ideal": {},
    "tello": {
        "latency_s": 0.15, "latency_jitter_s": 0.05, "frame_drop_prob": 0.05, "h264_bitrate_kbps": 150.0,
        "h264_gop": 30, "exposure_s": 0.008, "exposure_drift": 0.12, "pixel_noise": 1.5,
        "gyro_noise_dps_rt_s": 0.3, "gyro_bias_dps": 0.5, "velocity_step_mps": 0.1, "velocity_delay_s": 0.1,
        "yaw_step_deg": 1.0, "position": False,
    },
}


def sensor_settings(profile: str, overrides: dict[str, Any] | None = None) -> SensorSettings:
    """The settings of a named profile, with ``overrides`` on top."""
    if profile not in SENSOR_PROFILES:
        raise ConfigError(f"sensors: expected one of {', '.join(SENSOR_PROFILES)}, got {profile!r}", key="sensors")
    return SensorSettings(**{**SENSOR_PROFILES[profile], **(overrides or {})})


@dataclass(frozen=True)
class TrueState:
    """What the simulator knows exactly at one step (the sensor model's input)."""

    time_s: float
    index: int
    image: np.ndarray
    camera_rotation: np.ndarray
    velocity_body_mps: np.ndarray
    yaw_rate_dps: float
    yaw_deg: float
    height_m: float
    position_m: tuple[float, float, float]


@dataclass(frozen=True, eq=False)
class SensorReading:
    """What the drone reports at one step: the newest delivered frame, telemetry and gyro.

    Attributes
    ----------
    frame:
        The newest frame that has arrived (the same object again while none newer has).
    telemetry:
        The drone's report now.
    gyro_rotation:
        ``(3, 3)`` measured camera rotation from the previously delivered frame to ``frame``
        (a direction ``d`` in the earlier camera frame is ``R @ d`` in the later one).
    frame_age_s:
        Seconds since ``frame`` was captured.
    """

    frame: Frame | None
    telemetry: Telemetry
    gyro_rotation: np.ndarray
    frame_age_s: float


def _rotvec_matrix(v: np.ndarray) -> np.ndarray:
    """Rodrigues: the rotation by ``|v|`` radians about ``v``."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx


class H264Link:
    """Encode each BGR frame with libx264 (zero latency, constant bitrate) and decode it back.

    Odd image sides are padded for yuv420p and cropped again after decoding.
    """

    def __init__(self, width: int, height: int, fps: float, bitrate_kbps: float, gop: int = 30) -> None:
        try:
            import av
        except ImportError as exc:  # pragma: no cover - av is a core dependency
            raise MissingDependencyError("the H.264 link model needs PyAV (pip install av)") from exc
        from fractions import Fraction

        self.size = (width, height)
        self._padded = (width + width % 2, height + height % 2)
        enc = av.CodecContext.create("libx264", "w")
        enc.width, enc.height = self._padded
        enc.pix_fmt = "yuv420p"
        enc.bit_rate = int(bitrate_kbps * 1000)
        enc.framerate = Fraction(fps).limit_denominator(1000)
        enc.time_base = 1 / enc.framerate
        enc.gop_size = gop
        enc.options = {"preset": "ultrafast", "tune": "zerolatency", "threads": "1"}
        self._enc = enc
        self._dec = av.CodecContext.create("h264", "r")
        self._pts = 0

    def transmit(self, image: np.ndarray) -> np.ndarray | None:
        """The image as the receiver decodes it, or None if the decoder gave nothing yet."""
        import av

        w, h = self.size
        img = image
        if self._padded != self.size:
            img = np.zeros((self._padded[1], self._padded[0], 3), np.uint8)
            img[:h, :w] = image
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        frame.pts = self._pts
        self._pts += 1
        out = None
        for packet in self._enc.encode(frame):
            for decoded in self._dec.decode(packet):
                out = decoded.to_ndarray(format="bgr24")
        return None if out is None else np.ascontiguousarray(out[:h, :w])


class SensorModel:
    """Turns true states into :class:`SensorReading` values (see the module notes)."""

    def __init__(self, settings: SensorSettings, camera: CameraModel, fps: float) -> None:
        self.settings = settings
        self.camera = camera
        self.fps = float(fps)
        self.frames_dropped = 0
        self.reset(0)

    @property
    def ideal(self) -> bool:
        return self.settings == SensorSettings()

    def reset(self, seed: int) -> None:
        """Start an episode: new random streams from ``seed``, empty link, new gyro bias."""
        s = self.settings
        self._rng = np.random.default_rng([int(seed), 0x5E750])
        self._bias = np.radians(self._rng.normal(0.0, s.gyro_bias_dps, 3)) if s.gyro_bias_dps > 0 else np.zeros(3)
        self._in_flight: list[tuple[float, Frame, np.ndarray]] = []  # (arrival, frame, camera rotation)
        self._captured_s = math.nan
        self._delivered: tuple[Frame, np.ndarray] | None = None
        self._previous_rotation: np.ndarray | None = None
        self._gyro = np.eye(3)
        self._velocities: deque[tuple[float, np.ndarray]] = deque()
        self._log_gain = 0.0
        self._noise_bank: np.ndarray | None = None
        self._last_time: float | None = None
        self._last_arrival = -math.inf
        self.frames_dropped = 0
        #: The newest captured frame as the receiver decodes it (before drops and latency; the
        #: camera's image if the decoder had none): what a dataset of every frame holds.
        self.last_image: np.ndarray | None = None
        self._link = None
        if s.h264_bitrate_kbps > 0:
            self._link = H264Link(self.camera.width, self.camera.height, self.fps, s.h264_bitrate_kbps, s.h264_gop)

    # ------------------------------------------------------------------ camera
    def _camera_image(self, state: TrueState, dt_s: float) -> np.ndarray:
        s = self.settings
        img = state.image
        if s.exposure_s > 0:
            img = self._blur(img, state)
        if s.exposure_drift > 0 and dt_s > 0:
            a = math.exp(-dt_s / s.exposure_tau_s)
            self._log_gain = a * self._log_gain + s.exposure_drift * math.sqrt(1 - a * a) * float(self._rng.normal())
        if s.exposure_drift > 0 or s.pixel_noise > 0:
            out = img.astype(np.float32) * math.exp(self._log_gain)
            if s.pixel_noise > 0:
                out += self._noise(out.shape)
            img = np.clip(out + 0.5, 0, 255).astype(np.uint8)
        return img

    def _noise(self, shape: tuple[int, ...]) -> np.ndarray:
        """Gaussian pixel noise: one of a few fields drawn per episode, shifted at random."""
        if self._noise_bank is None or self._noise_bank.shape[1:] != shape:
            self._noise_bank = self._rng.normal(0.0, self.settings.pixel_noise, (4, *shape)).astype(np.float32)
        k, dy, dx = (int(v) for v in self._rng.integers(0, (4, shape[0], shape[1])))
        return np.roll(self._noise_bank[k], (dy, dx), axis=(0, 1))

    def _blur(self, img: np.ndarray, state: TrueState) -> np.ndarray:
        """Linear motion blur: image motion at the centre during the exposure."""
        import cv2

        s = self.settings
        yaw = math.radians(state.yaw_rate_dps)
        dx = -(self.camera.fx * yaw + self.camera.fx * float(state.velocity_body_mps[1]) / s.blur_depth_m) * s.exposure_s
        dy = self.camera.fy * float(state.velocity_body_mps[2]) / s.blur_depth_m * s.exposure_s
        length = math.hypot(dx, dy)
        if length < 1.0:
            return img
        n = int(math.ceil(length)) + 1
        kernel = np.zeros((n, n), np.float32)
        c = (n - 1) / 2.0
        for t in np.linspace(-0.5, 0.5, 2 * n):
            kernel[int(round(c + t * dy)), int(round(c + t * dx))] += 1.0
        return cv2.filter2D(img, -1, kernel / kernel.sum(), borderType=cv2.BORDER_REFLECT)

    # ------------------------------------------------------------------ link
    def capture(self, state: TrueState) -> None:
        """A frame was rendered at ``state.time_s``: send it down the link."""
        s = self.settings
        dt = 0.0 if self._last_time is None else state.time_s - self._last_time
        self._last_time = state.time_s
        self._velocities.append((state.time_s, np.asarray(state.velocity_body_mps, np.float64).copy()))
        while len(self._velocities) >= 2 and self._velocities[1][0] <= state.time_s - s.velocity_delay_s:
            self._velocities.popleft()
        image = self._camera_image(state, dt)
        self.last_image = image
        if self._link is not None:
            image = self._link.transmit(image)
            self.last_image = self.last_image if image is None else image
        first = self._delivered is None and not self._in_flight
        dropped = image is None or (not first and s.frame_drop_prob > 0 and self._rng.random() < s.frame_drop_prob)
        if dropped:
            self.frames_dropped += 1
            return
        delay = s.latency_s + (s.latency_jitter_s * abs(float(self._rng.normal())) if s.latency_jitter_s > 0 else 0.0)
        frame = Frame(image, float(state.time_s), int(state.index))
        # The first frame is there at once: the drone hovered on the spot before the episode began.
        # The stream decodes in order: a late frame holds back the ones behind it.
        arrival = state.time_s if first else max(state.time_s + delay, self._last_arrival)
        self._last_arrival = arrival
        self._in_flight.append((arrival, frame, np.asarray(state.camera_rotation, np.float64)))

    def _deliver(self, now_s: float) -> None:
        arrived = [item for item in self._in_flight if item[0] <= now_s + 1e-9]
        if not arrived:
            return
        self._in_flight = [item for item in self._in_flight if item[0] > now_s + 1e-9]
        arrival, frame, rotation = max(arrived, key=lambda item: item[1].index)
        if self._delivered is not None and frame.index <= self._delivered[0].index:
            return  # nothing newer than what was shown
        prev = self._previous_rotation
        if self._delivered is None or prev is None:
            self._gyro = np.eye(3)
        else:
            self._gyro = (rotation.T @ prev) @ self._gyro_error(frame.timestamp_s - self._captured_s)
        self._captured_s = frame.timestamp_s
        if self.settings.frame_timestamps == "arrival":
            frame = Frame(frame.image, arrival, frame.index)
        self._delivered = (frame, rotation)
        self._previous_rotation = rotation

    def _gyro_error(self, dt_s: float) -> np.ndarray:
        s = self.settings
        if dt_s <= 0 or (s.gyro_noise_dps_rt_s == 0 and s.gyro_bias_dps == 0):
            return np.eye(3)
        noise = np.radians(self._rng.normal(0.0, s.gyro_noise_dps_rt_s * math.sqrt(dt_s), 3))
        return _rotvec_matrix(noise + self._bias * dt_s)

    # ------------------------------------------------------------------ telemetry
    def _telemetry(self, state: TrueState) -> Telemetry:
        s = self.settings
        v = self._velocities[0][1] if s.velocity_delay_s > 0 and self._velocities else state.velocity_body_mps
        if s.velocity_step_mps > 0:
            v = np.round(np.asarray(v) / s.velocity_step_mps) * s.velocity_step_mps
        yaw = state.yaw_deg
        if s.yaw_step_deg > 0:
            yaw = round(yaw / s.yaw_step_deg) * s.yaw_step_deg
        return Telemetry(
            timestamp_s=float(state.time_s), battery_pct=100.0, height_m=float(state.height_m), roll_deg=0.0,
            pitch_deg=0.0, yaw_deg=float(yaw), forward_mps=float(v[0]), lateral_mps=float(v[1]),
            vertical_mps=float(v[2]), position_m=state.position_m if s.position else None, armed=True, flying=True,
            mode="sim", velocity_step_mps=float(s.velocity_step_mps))

    def read(self, state: TrueState) -> SensorReading:
        """The report at ``state.time_s`` (call after :meth:`capture` of this step's frame)."""
        self._deliver(state.time_s)
        frame = None if self._delivered is None else self._delivered[0]
        # The age a receiver can know: since the frame's stamp (its capture, or with arrival stamps its arrival).
        age = math.inf if frame is None else max(0.0, state.time_s - frame.timestamp_s)
        return SensorReading(frame, self._telemetry(state), self._gyro, age)
