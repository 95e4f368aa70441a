"""The Tello as a :class:`~flowavoid.vehicles.base.Vehicle`: lifecycle, safety rules, keep-alive."""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Literal

from pydantic import Field

from flowavoid.errors import VehicleError, VehicleTimeoutError
from flowavoid.settings import Settings
from flowavoid.types import Command, CommandLabel, Telemetry
from flowavoid.vehicles.base import VEHICLES, Observation, StepResult, Vehicle
from flowavoid.vehicles.tello.adapter import DjitellopyLink
from flowavoid.vehicles.tello.link import TelloLink, UdpLink
from flowavoid.vehicles.tello.watchdog import StickWatchdog
from flowavoid.vehicles.tello.protocol import (
    CM_PER_M,
    TELLO_AUTOLAND_S,
    TELLO_COMMAND_PORT,
    TELLO_HOST,
    TELLO_STATE_PORT,
    TELLO_VIDEO_PORT,
    format_rc,
    rc_from_command,
    telemetry_from_state,
)

log = logging.getLogger(__name__)

__all__ = ["TelloVehicle"]

#: ``info["link_warning"]`` stays this long after the last datagram from another host.
FOREIGN_WINDOW_S = 1.0

@VEHICLES.register("tello")
class TelloVehicle(Vehicle):
    """A DJI / Ryze Tello flown through the SDK's ``rc`` command.

    Lifecycle: ``reset`` enters SDK mode (``command``), starts the state and video threads and
    waits for the first state packet and the first decoded frame; armed, it then takes off.
    ``step`` sends one ``rc`` (armed and flying), ``land`` or ``emergency``.  ``close`` lands
    (armed), stops the stream, stops the threads and closes the sockets; when the landing fails
    the sockets are still closed and the error is raised afterwards.

    Unarmed (the default) the adapter never sends ``takeoff`` nor any ``rc``; ``step`` sends only
    the keep-alive query when one is due.

    Observation ``info`` holds ``state_age_s``, ``rc`` (this step's stick values: sent when armed
    and flying, only computed otherwise), ``last_rc_sent``, ``sent`` (the command text this call
    sent, ``"keepalive"`` or None), ``armed``, ``tof_m``, the receivers' counters
    (``frames_decoded``, ``corrupt_frames``, ``decode_errors``, ``state_packets``,
    ``malformed_state_packets``, ``foreign_state_datagrams``, ``foreign_video_datagrams``),
    ``watchdog_hovers`` (hovers the stick watchdog sent while the loop was late) and, while
    datagrams from another host keep coming, ``link_warning`` (the supervisor's ``link`` rule
    hovers on it).
    """

    summary = "DJI Tello over the SDK 2.0 UDP protocol (video, state, rc)"
    real = True

    class Settings(Settings):
        arm: bool = Field(False, description="Allow motors: take off in reset and send rc. False = never moves")
        host: str = Field(TELLO_HOST, description="Tello IP address")
        command_port: int = Field(TELLO_COMMAND_PORT, ge=1, le=65535, description="Tello's command UDP port")
        local_host: str = Field(
            "auto", description="Local address to bind the command, state and video sockets (auto: the interface "
                                "that routes to host; 0.0.0.0 listens on every interface)")
        local_command_port: int = Field(0, ge=0, le=65535, description="Local command socket port (0: any free port)")
        state_port: int = Field(TELLO_STATE_PORT, ge=0, le=65535,
                                description="Local UDP port for state packets (0: a free port, needs SDK 3.0)")
        video_port: int = Field(TELLO_VIDEO_PORT, ge=0, le=65535,
                                description="Local UDP port for the H.264 stream (0: a free port, needs SDK 3.0)")
        video: bool = Field(True, description="Start the video stream (streamon) and decode it")
        command_timeout_s: float = Field(1.0, gt=0.0, le=60.0, description="Wait for a reply per attempt")
        motion_timeout_s: float = Field(10.0, gt=0.0, le=60.0,
                                        description="Wait per attempt for takeoff/land (the Tello replies when done)")
        retries: int = Field(2, ge=0, le=20, description="Extra attempts after a command gets no reply")
        state_timeout_s: float = Field(3.0, gt=0.0, description="Wait for the first state packet in reset")
        video_timeout_s: float = Field(5.0, gt=0.0, description="Wait for the first decoded frame in reset")
        link_timeout_s: float = Field(2.0, gt=0.0,
                                      description="step() raises VehicleTimeoutError when no state packet came for this long")
        max_speed_mps: float = Field(1.0, gt=0.0, le=10.0,
                                     description="Speed at rc stick 100 (roughly 1 m/s in SDK mode; calibrate)")
        max_yaw_rate_dps: float = Field(100.0, gt=0.0, le=1000.0,
                                        description="Yaw rate at rc stick 100 (roughly 100 deg/s; calibrate)")
        stick_timeout_s: float = Field(
            0.3, gt=0.0, le=5.0, description="Armed: send a hover (rc 0 0 0 0) when no new command came for this long "
                                              "(the Tello holds its last sticks; a stalled loop must not fly on)")
        keepalive_interval_s: float = Field(5.0, gt=0.0, lt=TELLO_AUTOLAND_S,
                                            description="Send a keep-alive when nothing was sent for this long")
        velocity_signs: tuple[float, float, float] = Field(
            (1.0, 1.0, -1.0), description="Multipliers taking state (vgx, vgy, vgz) to (forward, right, up)")
        max_video_backlog_bytes: int = Field(2_000_000, ge=10_000,
                                             description="Skip to the newest key frame when this much video is waiting")
        djitellopy_channel_order: Literal["rgb", "bgr"] = Field(
            "rgb",
            description="Channel order of djitellopy frames (its BackgroundFrameRead gives RGB since 2.5)")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._link: TelloLink = UdpLink(self.settings)
        self._connected = False
        self._video_started = False
        self._flying = False
        self._last_sent_s = -math.inf
        self._last_rc: tuple[int, int, int, int] | None = None  # None: no rc sent yet
        self._foreign_seen = 0
        self._watchdog: StickWatchdog | None = None
        self._hovers_done = 0
        self._foreign_at = -math.inf

    @classmethod
    def from_djitellopy(cls, tello: Any, settings: Any = None, **overrides: Any) -> TelloVehicle:
        """Wrap an existing ``djitellopy.Tello`` object (duck-typed; djitellopy is not required).

        The same safety rules hold: unarmed, it never calls ``takeoff`` or ``send_rc_control``.
        Frames from ``get_frame_read().frame`` are taken as RGB unless
        ``djitellopy_channel_order="bgr"`` (djitellopy before 2.5 gave BGR).
        """
        vehicle = cls(settings, **overrides)
        vehicle._link = DjitellopyLink(tello, vehicle.settings)
        return vehicle

    # ------------------------------------------------------------------ properties

    @property
    def armed(self) -> bool:
        return bool(self.settings.arm)

    @property
    def flying(self) -> bool:
        """Whether this adapter took off and has not landed since."""
        return self._flying

    @property
    def state_port(self) -> int:
        """The bound local state port (after reset; useful when ``state_port=0``)."""
        return getattr(self._link, "state_port", 0)

    @property
    def video_port(self) -> int:
        return getattr(self._link, "video_port", 0)

    @property
    def sent(self) -> list[str]:
        """Every command text sent over UDP so far (empty for a djitellopy link)."""
        return list(getattr(self._link, "sent", []))

    # ------------------------------------------------------------------ keep-alive

    def needs_keepalive(self, now: float | None = None) -> bool:
        """Whether nothing was sent for ``keepalive_interval_s`` (monotonic ``now``)."""
        if not self._connected or self.is_closed:
            return False
        now = time.monotonic() if now is None else now
        return now - self._last_sent_s >= self.settings.keepalive_interval_s

    def keepalive(self) -> None:
        """Keep the Tello from auto-landing (15 s) and the SDK session open.

        Armed and flying: ``rc 0 0 0 0`` (a hover).  Otherwise: ``battery?``, which also checks
        that the link answers (:class:`VehicleTimeoutError` when it does not).
        """
        if not self._connected:
            raise VehicleError("TelloVehicle.keepalive: not connected; call reset() first")
        if self.armed and self._flying:
            self._link.rc((0, 0, 0, 0))
            self._last_rc = (0, 0, 0, 0)
        else:
            self._link.ping()
        self._last_sent_s = time.monotonic()

    # ------------------------------------------------------------------ lifecycle

    def _reset(self, seed: int | None) -> Observation:
        s = self.settings
        if not self._connected:
            self._link.connect()
            self._connected = True
            self._last_sent_s = time.monotonic()
        if s.video and not self._video_started:
            self._link.start_video()
            self._video_started = True
            self._last_sent_s = time.monotonic()
        if s.video and not self._link.wait_frame(s.video_timeout_s):
            raise VehicleTimeoutError(f"Tello: no video frame decoded within {s.video_timeout_s} s of streamon")
        sent = None
        if self.armed:
            if not self._flying:
                # Assume airborne until the Tello says otherwise: a lost "ok" must still get a
                # landing from close().  Only an explicit refusal means it stayed on the ground.
                self._flying = True
                try:
                    self._link.takeoff()
                except VehicleTimeoutError:
                    raise
                except VehicleError:
                    self._flying = False
                    raise
                sent = "takeoff"
            else:
                self._link.rc((0, 0, 0, 0))
                sent = "rc 0 0 0 0"
            self._last_rc = (0, 0, 0, 0)
            self._last_sent_s = time.monotonic()
        return self._observation({"sent": sent})

    def _step(self, command: Command) -> StepResult:
        s = self.settings
        self._check_link()
        sent: str | None = None
        terminated = False
        rc = rc_from_command(command, max_speed_mps=s.max_speed_mps, max_yaw_rate_dps=s.max_yaw_rate_dps)
        if command.label is CommandLabel.LAND:
            terminated = True
            self._unwatch()
            if self.armed and self._flying:
                self._link.land()
                self._flying = False
                sent = "land"
        elif command.label is CommandLabel.STOP:
            terminated = True
            self._unwatch()
            if self.armed and self._flying:
                self._link.emergency()
                self._flying = False
                sent = "emergency"
        elif self.armed and self._flying:
            self._link.rc(rc)
            self._last_rc = rc
            self._watch(rc)
            sent = format_rc(rc)
        if sent is not None:
            self._last_sent_s = time.monotonic()
        elif self.needs_keepalive():
            self.keepalive()
            sent = "keepalive"
        return StepResult(self._observation({"sent": sent, "rc": rc}), terminated=terminated,
                          info={"sent": sent, "rc": rc, "landed": not self._flying})

    def _close(self) -> None:
        errors: list[BaseException] = []
        self._unwatch()
        try:
            if self._connected and self.armed and self._flying:
                try:
                    self._link.land()
                    self._flying = False
                except VehicleError as exc:
                    log.error("Tello: landing on close failed: %s", exc)
                    errors.append(exc)
            if self._video_started:
                try:
                    self._link.stop_video()
                except VehicleError as exc:
                    errors.append(exc)
        finally:
            self._link.close()
            self._connected = False
            self._video_started = False
        if errors:
            raise errors[0]

    # ------------------------------------------------------------------ internals

    def _watch(self, rc: tuple[int, int, int, int]) -> None:
        """Tell the stick watchdog what was sent (started at the first rc of an armed flight)."""
        if self._watchdog is None:
            self._watchdog = StickWatchdog(self._link.rc, self.settings.stick_timeout_s)
            self._watchdog.start()
        self._watchdog.sent(rc)

    def _unwatch(self) -> None:
        if self._watchdog is not None:
            self._watchdog.stop()
            self._hovers_done += self._watchdog.hovers
            self._watchdog = None

    def _watchdog_hovers(self) -> int:
        return self._hovers_done + (0 if self._watchdog is None else self._watchdog.hovers)

    def _check_link(self) -> None:
        _, received_s = self._link.state()
        age = time.monotonic() - received_s if math.isfinite(received_s) else math.inf
        if age > self.settings.link_timeout_s:
            raise VehicleTimeoutError(f"Tello: no state packet for {age:.1f} s (link_timeout_s="
                                      f"{self.settings.link_timeout_s}); the Wi-Fi link is lost")

    def _observation(self, extra: dict[str, Any]) -> Observation:
        now = time.monotonic()
        fields, state_s = self._link.state()
        if fields is None:
            telemetry = Telemetry(flying=self._flying, armed=self._flying, mode="sdk")
            state_age = math.inf
        else:
            flying = self._flying or bool(fields.get("h", 0.0) > 0.0)
            telemetry = telemetry_from_state(fields, timestamp_s=state_s, flying=flying,
                                             velocity_signs=tuple(self.settings.velocity_signs))  # type: ignore[arg-type]
            state_age = max(0.0, now - state_s)
        frame, frame_s = self._link.newest_frame()
        frame_age = math.inf if frame is None else max(0.0, now - frame_s)
        info: dict[str, Any] = {"state_age_s": state_age, "armed": self.armed, "last_rc_sent": self._last_rc,
                                "watchdog_hovers": self._watchdog_hovers()}
        if fields is not None and "tof" in fields:
            info["tof_m"] = fields["tof"] / CM_PER_M
        info.update(self._link.stats())
        warning = self._link_warning(info, now)
        if warning:
            info["link_warning"] = warning
        info.update(extra)
        return Observation(frame, telemetry, frame_age, info)

    def _link_warning(self, stats: dict[str, Any], now: float) -> str | None:
        """Why the link is not to be trusted now: datagrams from a host that is not the Tello lately."""
        foreign = int(stats.get("foreign_state_datagrams", 0)) + int(stats.get("foreign_video_datagrams", 0))
        if foreign > self._foreign_seen:
            self._foreign_seen, self._foreign_at = foreign, now
        if now - self._foreign_at <= FOREIGN_WINDOW_S:
            return (f"{foreign} state / video datagrams from a host that is not the Tello ({self.settings.host}) "
                    f"in this flight, the latest {now - self._foreign_at:.1f} s ago")
        return None
