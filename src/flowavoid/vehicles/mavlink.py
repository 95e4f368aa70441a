"""A MAVLink autopilot (PX4 or ArduPilot) flown with body-frame velocity setpoints.

The adapter speaks MAVLink 2 through pymavlink (an optional extra: ``pip install
'flowavoid[mavlink]'``), imported only when a vehicle is built.

* ``reset`` opens the connection (``udpin:HOST:PORT`` listens, ``udpout:HOST:PORT`` sends
  first, ``tcp:HOST:PORT``, or a serial device such as ``/dev/ttyACM0``), starts sending our own
  HEARTBEAT at 1 Hz and waits for the autopilot's (:class:`~flowavoid.errors.VehicleTimeoutError`
  after ``heartbeat_timeout_s``).  Mode and armed state come from the autopilot's HEARTBEAT;
  telemetry from ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT (relative altitude),
  SYS_STATUS / BATTERY_STATUS and EXTENDED_SYS_STATE.
* ``step`` sets the latest SET_POSITION_TARGET_LOCAL_NED setpoint: frame
  MAV_FRAME_BODY_OFFSET_NED, velocity ``(forward, right, down)`` plus yaw rate, position /
  acceleration / yaw ignored (``type_mask`` = :data:`VELOCITY_YAW_RATE_TYPE_MASK`).  A background
  thread repeats the latest setpoint at ``setpoint_rate_hz`` (>= 10 Hz; PX4 leaves OFFBOARD
  below 2 Hz).
* **Failsafe by silence**: the stream stops on ``close()``, on LAND / STOP, on
  :meth:`MavlinkVehicle.stop_setpoints`, and whenever no new command came within
  ``command_timeout_s`` (a stalled or crashed pipeline).  The autopilot's own offboard-loss
  failsafe then takes over (PX4: ``COM_OF_LOSS_T`` then ``COM_OBL_RC_ACT``; ArduPilot GUIDED:
  ``GUID_TIMEOUT`` stops the vehicle).  Configure those on the autopilot: the adapter only
  guarantees the silence.  A later command resumes the stream (the autopilot stays in whatever
  mode its failsafe chose).
* Unarmed (``arm=False``, the default) the adapter never sends a mode change, arming, take-off
  or setpoint: it only listens and sends its heartbeat (and obstacle distances when asked).
  Armed, ``reset`` switches to OFFBOARD (PX4, after pre-streaming setpoints) or GUIDED
  (ArduPilot), arms with COMMAND_LONG and climbs to ``takeoff_altitude_m``.

Trust (:mod:`flowavoid.vehicles.mavlink_guard`): the adapter locks onto the first autopilot
heard (or ``target_system`` / ``target_component``): its system and component ids and, on UDP,
its address, so heartbeats and telemetry from anyone else are ignored and replies never go
elsewhere; ATTITUDE and LOCAL_POSITION_NED with NaN or infinite values are rejected (counted in
``info["rejected_messages"]``); with ``signing_key`` every message is MAVLink 2 signed and
unsigned or badly signed ones are rejected.

No video: observations have no frame unless a frame source is given (``source=``).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
from pydantic import Field

from flowavoid.errors import MissingDependencyError, ShapeError, VehicleError, VehicleTimeoutError
from flowavoid.settings import Settings
from flowavoid.types import Command, CommandLabel, Telemetry
from flowavoid.vehicles.base import VEHICLES, FrameFeed, Observation, StepResult, Vehicle
from flowavoid.vehicles.mavlink_guard import UdpPeerLock, finite_message, signing_key_bytes

log = logging.getLogger(__name__)

__all__ = [
    "MavlinkVehicle",
    "open_mavlink",
    "body_velocity_setpoint",
    "obstacle_distance_fields",
    "VELOCITY_YAW_RATE_TYPE_MASK",
    "OBSTACLE_SECTORS",
    "PX4_OFFBOARD_MAIN_MODE",
    "ARDUCOPTER_GUIDED_MODE",
]

# POSITION_TARGET_TYPEMASK bits: ignore x, y, z (1, 2, 4), ax, ay, az (64, 128, 256) and yaw
# (1024); use vx, vy, vz and yaw_rate.
VELOCITY_YAW_RATE_TYPE_MASK = 1 | 2 | 4 | 64 | 128 | 256 | 1024
OBSTACLE_SECTORS = 72
UINT16_MAX = 65535
PX4_OFFBOARD_MAIN_MODE = 6
ARDUCOPTER_GUIDED_MODE = 4
FORCE_DISARM_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in flight
RX_POLL_S = 0.05
MM_PER_M = 1000.0


def _import_pymavlink() -> tuple[Any, Any]:
    try:
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2
    except ImportError as exc:
        raise MissingDependencyError("pymavlink", "mavlink", "The MAVLink vehicle") from exc
    return mavutil, mavlink2


def open_mavlink(connection: str, *, source_system: int = 255, source_component: int = 191,
                 baud: int = 57600) -> Any:
    """Open a pymavlink connection that encodes MAVLink 2 (and parses 1 and 2).

    pymavlink picks its protocol version from the process environment; instead of changing
    that, the connection gets its own MAVLink 2 (``ardupilotmega`` dialect, a superset of
    ``common``) encoder/decoder, so OBSTACLE_DISTANCE's extension fields are sent.

    Raises
    ------
    MissingDependencyError
        Without pymavlink.
    VehicleError
        When the connection cannot be opened.
    """
    mavutil, mavlink2 = _import_pymavlink()
    try:
        conn = mavutil.mavlink_connection(connection, baud=baud, source_system=source_system,
                                          source_component=source_component, autoreconnect=False)
    except (OSError, ValueError) as exc:
        raise VehicleError(f"MAVLink: cannot open {connection!r}: {exc}") from exc
    conn.mav = mavlink2.MAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    conn.mav.robust_parsing = True
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False  # no auto-switch of pymavlink's global dialect
    return conn


def body_velocity_setpoint(command: Command) -> tuple[float, float, float, float]:
    """``(vx, vy, vz, yaw_rate)`` for SET_POSITION_TARGET_LOCAL_NED in a body NED frame.

    Metres per second forward, right and **down** (``vz = -vertical_mps``), and radians per
    second clockwise seen from above.  HOVER / BRAKE / LAND / STOP give zeros.
    """
    if command.label in (CommandLabel.HOVER, CommandLabel.BRAKE, CommandLabel.LAND, CommandLabel.STOP):
        return (0.0, 0.0, 0.0, 0.0)
    return (float(command.forward_mps), float(command.lateral_mps), -float(command.vertical_mps) + 0.0,
            math.radians(command.yaw_rate_dps))


def obstacle_distance_fields(distances_cm: Sequence[float] | np.ndarray, increment_deg: float, *,
                             min_distance_cm: int = 20, max_distance_cm: int = 1000) -> tuple[list[int], int, float]:
    """Encode distances for OBSTACLE_DISTANCE: ``(distances[72], increment, increment_f)``.

    Parameters
    ----------
    distances_cm:
        1 to 72 distances in centimetres, clockwise from the first sector; ``inf`` means "no
        obstacle" (sent as ``max_distance_cm + 1``), NaN "unknown" (sent as ``UINT16_MAX``).
        Finite values are clipped to ``[min_distance_cm, max_distance_cm]``; unused sectors
        are ``UINT16_MAX``.
    increment_deg:
        Angular width of each sector in degrees (> 0, all sectors within 360 degrees).
    """
    values = np.asarray(distances_cm, dtype=np.float64)
    if values.ndim != 1 or not 1 <= values.size <= OBSTACLE_SECTORS:
        raise ShapeError(f"OBSTACLE_DISTANCE: expected 1 to {OBSTACLE_SECTORS} distances, got shape {values.shape}")
    if np.any(values[~np.isnan(values)] < 0):
        raise ShapeError("OBSTACLE_DISTANCE: expected distances >= 0 cm (NaN for unknown)")
    if not (increment_deg > 0.0 and values.size * increment_deg <= 360.0 + 1e-6):
        raise ShapeError(f"OBSTACLE_DISTANCE: expected 0 < increment_deg and {values.size} sectors within 360 deg, "
                         f"got increment_deg={increment_deg}")
    if not 0 < min_distance_cm < max_distance_cm < UINT16_MAX - 1:
        raise ShapeError(f"OBSTACLE_DISTANCE: expected 0 < min_distance_cm < max_distance_cm < {UINT16_MAX - 1}, "
                         f"got {min_distance_cm}, {max_distance_cm}")
    out = [UINT16_MAX] * OBSTACLE_SECTORS
    for i, v in enumerate(values):
        if math.isnan(v):
            out[i] = UINT16_MAX
        elif math.isinf(v):
            out[i] = max_distance_cm + 1
        else:
            out[i] = int(round(min(max(v, min_distance_cm), max_distance_cm)))
    return out, int(max(1, min(255, round(increment_deg)))), float(increment_deg)


class _LinkState:
    """What the receive thread learned from the autopilot (guarded by the vehicle's lock)."""

    def __init__(self) -> None:
        self.heartbeat: Any = None
        self.heartbeat_s = math.nan
        self.mode = ""
        self.armed: bool | None = None
        self.attitude: tuple[float, float, float] | None = None  # roll, pitch, yaw, rad
        self.local: tuple[float, float, float, float, float, float] | None = None  # x y z vx vy vz (NED)
        self.relative_alt_m = math.nan
        self.battery_pct = math.nan
        self.landed_state: int | None = None
        self.telemetry_s = math.nan
        self.acks: dict[int, tuple[int, float]] = {}
        self.messages = 0
        #: Messages dropped: corrupt, badly signed (with signing on), or with non-finite values.
        self.rejected = 0


@VEHICLES.register("mavlink")
class MavlinkVehicle(Vehicle):
    """A PX4 / ArduPilot vehicle driven with velocity setpoints (see the module docstring).

    Parameters
    ----------
    settings, **overrides:
        See :class:`MavlinkVehicle.Settings`.
    source:
        Optional frame source (a :class:`~flowavoid.frames.base.FrameSource` or an iterable of
        Frames), read once per reset / step, for a camera that is not on the MAVLink link.

    Telemetry: angles from ATTITUDE; ``position_m`` is LOCAL_POSITION_NED as ``(north, east, up)``
    metres; body velocities rotate its NED velocity by the ATTITUDE yaw; ``height_m`` is
    GLOBAL_POSITION_INT's relative altitude (else ``-z``); ``flying`` from EXTENDED_SYS_STATE's
    landed state (else armed and above 0.3 m).

    Observation ``info``: ``heartbeat_age_s``, ``streaming`` (setpoints going out now),
    ``stale`` (stopped for lack of fresh commands), ``setpoints_sent``, ``setpoint``
    ``(vx, vy, vz, yaw_rate)``, ``target_system``, ``autopilot``, ``armed_adapter``.
    """

    summary = "PX4 / ArduPilot over MAVLink: body velocity setpoints, telemetry, obstacle distances"
    real = True

    class Settings(Settings):
        arm: bool = Field(False, description="Allow motors: set mode, arm and take off in reset, stream setpoints")
        connection: str = Field("udpin:0.0.0.0:14550",
                                description="pymavlink connection: udpin:/udpout:/tcp:HOST:PORT or a serial device")
        baud: int = Field(57600, gt=0, description="Serial baud rate")
        autopilot: Literal["px4", "ardupilot"] = Field("px4", description="Which mode to request: OFFBOARD or GUIDED")
        role: Literal["companion", "gcs"] = Field(
            "companion", description="Our HEARTBEAT type: onboard controller or ground station")
        source_system: int = Field(255, ge=1, le=255, description="Our MAVLink system id")
        source_component: int = Field(191, ge=1, le=255, description="Our component id (191: onboard computer)")
        target_system: int = Field(0, ge=0, le=255, description="Autopilot system id (0: the first heard)")
        target_component: int = Field(0, ge=0, le=255, description="Autopilot component id (0: from its heartbeat)")
        heartbeat_timeout_s: float = Field(5.0, gt=0.0, description="Wait for the autopilot's heartbeat in reset")
        heartbeat_interval_s: float = Field(1.0, gt=0.0, le=5.0, description="Period of our own heartbeat")
        link_timeout_s: float = Field(3.0, gt=0.0,
                                      description="step() raises VehicleTimeoutError after this long without a heartbeat")
        setpoint_rate_hz: float = Field(20.0, ge=10.0, le=100.0, description="Setpoint repeat rate")
        command_timeout_s: float = Field(0.5, gt=0.0, le=10.0,
                                         description="Stop streaming when no new command came for this long")
        ack_timeout_s: float = Field(1.5, gt=0.0, description="Wait for a COMMAND_ACK per attempt")
        ack_retries: int = Field(2, ge=0, le=10, description="Extra COMMAND_LONG attempts without an ack")
        body_frame: Literal["body_offset_ned", "body_ned"] = Field(
            "body_offset_ned", description="MAV_FRAME of the velocity setpoints")
        prestream_s: float = Field(0.5, ge=0.0, le=5.0,
                                   description="Stream zero setpoints this long before requesting OFFBOARD (PX4)")
        takeoff_altitude_m: float = Field(1.5, ge=0.0, le=50.0,
                                          description="Armed reset climbs to this relative altitude (0: no take-off)")
        takeoff_speed_mps: float = Field(0.5, gt=0.0, le=5.0, description="PX4 offboard climb speed for the take-off")
        takeoff_timeout_s: float = Field(20.0, gt=0.0, description="Give up the take-off after this long")
        stop_action: Literal["land", "kill"] = Field(
            "land", description="STOP label: land now, or kill = force disarm (falls out of the sky)")
        land_on_close: bool = Field(True, description="Armed close() commands a landing")
        signing_key: str | None = Field(
            None, description="MAVLink 2 signing secret: 64 hex digits, or env:NAME to read them from the environment "
                              "(None: no signing). Set the same key on the autopilot (SETUP_SIGNING)")

    def __init__(self, settings: Any = None, *, source: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        if source is not None and not hasattr(source, "__iter__"):
            raise ShapeError(f"MavlinkVehicle: expected source to be a FrameSource or an iterable of Frames, "
                             f"got {type(source).__name__}")
        _import_pymavlink()  # fail early and clearly without the extra
        self._signing_key = None if self.settings.signing_key is None else signing_key_bytes(self.settings.signing_key)
        self._peer_lock: UdpPeerLock | None = None
        self.source = source
        self._conn: Any = None
        self._mavlink: Any = None
        self._lock = threading.Condition()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._link = _LinkState()
        self._target = (0, 0)
        self._boot_s = time.monotonic()
        # setpoint stream state (guarded by self._lock)
        self._streaming = False
        self._setpoint = (0.0, 0.0, 0.0, 0.0)
        self._last_command_s = -math.inf
        self._hold_fresh = False  # reset() is in control: no stale cut-off
        self._stale = False
        self.setpoints_sent = 0
        self.heartbeats_sent = 0
        self._took_off = False
        self._landing = False  # LAND / STOP given: no setpoints until the next reset
        self._feed = FrameFeed("MavlinkVehicle")

    # ------------------------------------------------------------------ properties

    @property
    def armed(self) -> bool:
        return bool(self.settings.arm)

    @property
    def streaming(self) -> bool:
        """Whether setpoints are going out now."""
        with self._lock:
            return self._streaming_now(time.monotonic())

    def needs_keepalive(self, now: float | None = None) -> bool:
        """Always False: the adapter's own threads keep the link alive (heartbeat, setpoints)."""
        return False

    def keepalive(self) -> None:
        """Nothing to do; present so a supervisor can treat every vehicle alike."""

    # ------------------------------------------------------------------ lifecycle

    def _reset(self, seed: int | None) -> Observation:
        s = self.settings
        if self._conn is None:
            self._open()
        self._wait_heartbeat()
        self._landing = False
        if self.armed:
            self._take_control()
        with self._lock:
            self._last_command_s = time.monotonic()
        if self.source is not None:
            self._feed.start(self.source)
        log.info("MAVLink: connected to system %d component %d (%s), mode %s, %s",
                 self._target[0], self._target[1], s.autopilot, self._link.mode,
                 "ARMED adapter" if self.armed else "unarmed adapter (no setpoints)")
        return self._observation()

    def _step(self, command: Command) -> StepResult:
        self._check_link()
        terminated = False
        now = time.monotonic()
        if command.label in (CommandLabel.LAND, CommandLabel.STOP):
            terminated = True
            self._landing = True
            self.stop_setpoints()
            if self.armed:
                if command.label is CommandLabel.STOP and self.settings.stop_action == "kill":
                    self._command_long(self._mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_DISARM_MAGIC)
                else:
                    self._command_long(self._mavlink.MAV_CMD_NAV_LAND)
        else:
            setpoint = body_velocity_setpoint(command)
            with self._lock:
                self._setpoint = setpoint
                self._last_command_s = now
                if self.armed and not self._landing:
                    self._streaming = True
        truncated = False
        if self._feed.active:
            truncated = not self._feed.advance()
        return StepResult(self._observation(), terminated=terminated, truncated=truncated and not terminated,
                          info={"setpoint": self._setpoint, "label": command.label.value})

    def _close(self) -> None:
        errors: list[BaseException] = []
        self.stop_setpoints()
        try:
            if (self._conn is not None and self.armed and self._took_off and not self._landing
                    and self.settings.land_on_close):
                try:
                    self._command_long(self._mavlink.MAV_CMD_NAV_LAND)
                except VehicleError as exc:
                    log.error("MAVLink: landing on close failed: %s", exc)
                    errors.append(exc)
        finally:
            self._stop.set()
            for thread in self._threads:
                thread.join(2.0)
            self._threads = []
            if self._conn is not None:
                self._conn.close()
            self._conn = None
            self._feed.stop()
        if errors:
            raise errors[0]

    def stop_setpoints(self) -> None:
        """Stop the setpoint stream now (the autopilot's offboard-loss failsafe takes over)."""
        with self._lock:
            self._streaming = False

    # ------------------------------------------------------------------ obstacle distances

    def publish_obstacle_distance(self, distances_cm: Sequence[float] | np.ndarray, increment_deg: float, *,
                                  angle_offset_deg: float = 0.0, min_distance_cm: int = 20,
                                  max_distance_cm: int = 1000, sensor_type: int | None = None) -> None:
        """Send one OBSTACLE_DISTANCE message (72 sectors, body FRD frame).

        Parameters
        ----------
        distances_cm:
            See :func:`obstacle_distance_fields`.
        increment_deg:
            Sector width in degrees, clockwise.
        angle_offset_deg:
            Bearing of the first sector's centre relative to the nose, clockwise positive
            (e.g. ``-hfov/2 + increment/2`` for a forward camera).
        sensor_type:
            MAV_DISTANCE_SENSOR (default UNKNOWN: a camera-based estimate).

        Allowed unarmed: it is sensor data, not a motion command.
        """
        if self._conn is None:
            raise VehicleError("MavlinkVehicle.publish_obstacle_distance: not connected; call reset() first")
        distances, increment, increment_f = obstacle_distance_fields(
            distances_cm, increment_deg, min_distance_cm=min_distance_cm, max_distance_cm=max_distance_cm)
        m = self._mavlink
        with self._send_lock:
            self._conn.mav.obstacle_distance_send(
                int(time.time() * 1e6), m.MAV_DISTANCE_SENSOR_UNKNOWN if sensor_type is None else int(sensor_type),
                distances, increment, int(min_distance_cm), int(max_distance_cm), increment_f,
                float(angle_offset_deg), m.MAV_FRAME_BODY_FRD)

    # ------------------------------------------------------------------ connection

    def _open(self) -> None:
        s = self.settings
        _, self._mavlink = _import_pymavlink()
        self._conn = open_mavlink(s.connection, source_system=s.source_system,
                                  source_component=s.source_component, baud=s.baud)
        self._peer_lock = UdpPeerLock.install(self._conn)
        if self._signing_key is not None:
            # Outgoing messages are signed; incoming ones without a valid signature are rejected.
            self._conn.setup_signing(self._signing_key, sign_outgoing=True)
        self._stop.clear()
        self._boot_s = time.monotonic()
        for target, name in ((self._rx_loop, "rx"), (self._tx_loop, "tx")):
            thread = threading.Thread(target=target, name=f"flowavoid-mavlink-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def _wait_heartbeat(self) -> None:
        timeout = self.settings.heartbeat_timeout_s
        deadline = time.monotonic() + timeout
        with self._lock:
            while self._link.heartbeat is None:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    raise VehicleTimeoutError(f"MAVLink: no autopilot HEARTBEAT on {self.settings.connection!r} "
                                              f"within {timeout} s")
                self._lock.wait(min(left, RX_POLL_S))

    def _is_autopilot_heartbeat(self, msg: Any) -> bool:
        m = self._mavlink
        if msg.autopilot == m.MAV_AUTOPILOT_INVALID:
            return False
        if msg.type in (m.MAV_TYPE_GCS, m.MAV_TYPE_ONBOARD_CONTROLLER):
            return False
        if self._target != (0, 0) and msg.get_srcComponent() != self._target[1]:
            return False  # locked onto one autopilot: its system and component ids
        wanted = self.settings.target_system or self._target[0]
        return not wanted or msg.get_srcSystem() == wanted

    def _rx_loop(self) -> None:
        from pymavlink import mavutil

        m = self._mavlink
        conn = self._conn
        while not self._stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=RX_POLL_S)
            except (OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                log.error("MAVLink receive failed: %s", exc)
                time.sleep(RX_POLL_S)
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            if kind == "BAD_DATA" or not finite_message(msg):
                with self._lock:
                    self._link.rejected += 1  # corrupt, badly signed, or carrying NaN / infinite values
                continue
            now = time.monotonic()
            with self._lock:
                link = self._link
                link.messages += 1
                if kind == "HEARTBEAT":
                    if not self._is_autopilot_heartbeat(msg):
                        continue
                    if self._target == (0, 0):
                        self._target = (self.settings.target_system or msg.get_srcSystem(),
                                        self.settings.target_component or msg.get_srcComponent())
                    if self._peer_lock is not None and self._peer_lock.address is None:
                        self._peer_lock.lock()  # its address too: other senders are dropped
                    link.heartbeat = msg
                    link.heartbeat_s = now
                    link.armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                    link.mode = mavutil.mode_string_v10(msg)
                    self._lock.notify_all()
                    continue
                if self._target != (0, 0) and msg.get_srcSystem() != self._target[0]:
                    continue
                if kind == "ATTITUDE":
                    link.attitude = (msg.roll, msg.pitch, msg.yaw)
                elif kind == "LOCAL_POSITION_NED":
                    link.local = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
                elif kind == "GLOBAL_POSITION_INT":
                    link.relative_alt_m = msg.relative_alt / MM_PER_M
                elif kind in ("SYS_STATUS", "BATTERY_STATUS"):
                    if msg.battery_remaining >= 0:
                        link.battery_pct = float(msg.battery_remaining)
                elif kind == "EXTENDED_SYS_STATE":
                    link.landed_state = int(msg.landed_state)
                elif kind == "COMMAND_ACK":
                    link.acks[int(msg.command)] = (int(msg.result), now)
                    self._lock.notify_all()
                    continue
                else:
                    continue
                link.telemetry_s = now

    def _streaming_now(self, now: float) -> bool:
        """Whether a setpoint should go out now (call with the lock held)."""
        if not (self.armed and self._streaming):
            return False
        fresh = self._hold_fresh or now - self._last_command_s <= self.settings.command_timeout_s
        if not fresh and not self._stale:
            log.warning("MAVLink: no command for %.2f s; setpoints stopped (autopilot failsafe takes over)",
                        now - self._last_command_s)
        self._stale = not fresh
        return fresh

    def _tx_loop(self) -> None:
        s = self.settings
        m = self._mavlink
        period = 1.0 / s.setpoint_rate_hz
        heartbeat_type = m.MAV_TYPE_ONBOARD_CONTROLLER if s.role == "companion" else m.MAV_TYPE_GCS
        next_heartbeat = time.monotonic()
        next_setpoint = time.monotonic()
        frame = m.MAV_FRAME_BODY_OFFSET_NED if s.body_frame == "body_offset_ned" else m.MAV_FRAME_BODY_NED
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                if now >= next_heartbeat:
                    with self._send_lock:
                        self._conn.mav.heartbeat_send(heartbeat_type, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE)
                    self.heartbeats_sent += 1
                    next_heartbeat = now + s.heartbeat_interval_s
                if now >= next_setpoint:
                    next_setpoint = max(next_setpoint + period, now - period)
                    with self._lock:
                        send = self._streaming_now(now)
                        vx, vy, vz, yaw_rate = self._setpoint
                        target = self._target
                    if send and target != (0, 0):
                        with self._send_lock:
                            self._conn.mav.set_position_target_local_ned_send(
                                int((now - self._boot_s) * 1000) & 0xFFFFFFFF, target[0], target[1], frame,
                                VELOCITY_YAW_RATE_TYPE_MASK, 0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, yaw_rate)
                        self.setpoints_sent += 1
            except (OSError, ValueError) as exc:
                if self._stop.is_set():
                    return
                log.error("MAVLink send failed: %s", exc)
            wake = min(next_heartbeat, next_setpoint)
            self._stop.wait(max(0.0, min(wake - time.monotonic(), period)))

    # ------------------------------------------------------------------ commands

    def _command_long(self, command: int, *params: float) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; the MAV_RESULT.

        Raises VehicleTimeoutError without an ack after ``ack_retries + 1`` attempts and
        VehicleError when the autopilot refuses.
        """
        s = self.settings
        m = self._mavlink
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        attempts = s.ack_retries + 1
        for attempt in range(attempts):
            sent_s = time.monotonic()
            with self._send_lock:
                self._conn.mav.command_long_send(self._target[0], self._target[1], command, attempt, *p)
            deadline = sent_s + s.ack_timeout_s
            with self._lock:
                while True:
                    ack = self._link.acks.get(command)
                    if ack is not None and ack[1] >= sent_s:
                        break
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        ack = None
                        break
                    self._lock.wait(min(left, RX_POLL_S))
            if ack is None:
                continue
            result = ack[0]
            if result == m.MAV_RESULT_IN_PROGRESS or result == m.MAV_RESULT_ACCEPTED:
                return result
            name = m.enums["MAV_RESULT"][result].name if result in m.enums["MAV_RESULT"] else str(result)
            cmd_name = m.enums["MAV_CMD"][command].name if command in m.enums["MAV_CMD"] else str(command)
            raise VehicleError(f"MAVLink: autopilot refused {cmd_name}: {name}")
        cmd_name = m.enums["MAV_CMD"][command].name if command in m.enums["MAV_CMD"] else str(command)
        raise VehicleTimeoutError(f"MAVLink: no COMMAND_ACK for {cmd_name} after {attempts} attempts "
                                  f"of {s.ack_timeout_s} s")

    def _take_control(self) -> None:
        """Armed reset: mode, arm, take off (PX4 OFFBOARD or ArduPilot GUIDED)."""
        s = self.settings
        m = self._mavlink
        with self._lock:
            self._setpoint = (0.0, 0.0, 0.0, 0.0)
            self._hold_fresh = True
            self._streaming = s.autopilot == "px4"  # PX4 refuses OFFBOARD without a setpoint stream
        try:
            if s.autopilot == "px4":
                if not self._link.armed and s.prestream_s > 0.0:
                    time.sleep(s.prestream_s)
                self._command_long(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_OFFBOARD_MAIN_MODE, 0)
            else:
                self._command_long(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, ARDUCOPTER_GUIDED_MODE)
            if not self._link.armed:
                self._command_long(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
                self._wait_armed(s.ack_timeout_s * (s.ack_retries + 1))
            if s.takeoff_altitude_m > 0.0 and self._height() < 0.9 * s.takeoff_altitude_m:
                self._took_off = True
                if s.autopilot == "ardupilot":
                    self._command_long(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan,
                                       s.takeoff_altitude_m)
                else:
                    with self._lock:
                        self._setpoint = (0.0, 0.0, -s.takeoff_speed_mps, 0.0)
                self._wait_altitude(0.9 * s.takeoff_altitude_m, s.takeoff_timeout_s)
            self._took_off = True
            with self._lock:
                self._setpoint = (0.0, 0.0, 0.0, 0.0)
                self._streaming = True
        finally:
            with self._lock:
                self._hold_fresh = False
                self._last_command_s = time.monotonic()

    def _wait_armed(self, timeout_s: float) -> None:
        """An accepted arming is confirmed only by the heartbeat (PX4 may disarm at once)."""
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not self._link.armed:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    raise VehicleTimeoutError(f"MAVLink: arming was acknowledged but no HEARTBEAT showed the vehicle "
                                              f"armed within {timeout_s} s")
                self._lock.wait(min(left, RX_POLL_S))

    def _height(self) -> float:
        with self._lock:
            if math.isfinite(self._link.relative_alt_m):
                return self._link.relative_alt_m
            if self._link.local is not None:
                return -self._link.local[2]
        return math.nan

    def _wait_altitude(self, altitude_m: float, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            height = self._height()
            if math.isfinite(height) and height >= altitude_m:
                return
            if time.monotonic() >= deadline:
                raise VehicleTimeoutError(f"MAVLink: take-off did not reach {altitude_m:.2f} m within {timeout_s} s "
                                          f"(height {height:.2f} m)")
            self._check_link()
            time.sleep(RX_POLL_S)

    # ------------------------------------------------------------------ observations

    def _check_link(self) -> None:
        with self._lock:
            beat_s = self._link.heartbeat_s
        age = time.monotonic() - beat_s if math.isfinite(beat_s) else math.inf
        if age > self.settings.link_timeout_s:
            raise VehicleTimeoutError(f"MAVLink: no autopilot HEARTBEAT for {age:.1f} s "
                                      f"(link_timeout_s={self.settings.link_timeout_s})")

    def _telemetry(self) -> Telemetry:
        m = self._mavlink
        link = self._link
        nan = math.nan
        roll = pitch = yaw = nan
        forward = right = up = nan
        position = None
        if link.attitude is not None:
            roll, pitch, yaw = (math.degrees(a) for a in link.attitude)
        if link.local is not None:
            x, y, z, vx, vy, vz = link.local
            position = (float(x), float(y), -float(z) + 0.0)
            up = -vz + 0.0
            if link.attitude is not None:
                c, s_ = math.cos(link.attitude[2]), math.sin(link.attitude[2])
                forward = vx * c + vy * s_
                right = -vx * s_ + vy * c
        height = link.relative_alt_m
        if not math.isfinite(height) and link.local is not None:
            height = -link.local[2] + 0.0
        if link.landed_state is not None and link.landed_state != m.MAV_LANDED_STATE_UNDEFINED:
            flying: bool | None = link.landed_state in (m.MAV_LANDED_STATE_IN_AIR, m.MAV_LANDED_STATE_TAKEOFF,
                                                        m.MAV_LANDED_STATE_LANDING)
        elif link.armed is not None and math.isfinite(height):
            flying = bool(link.armed and height > 0.3)
        else:
            flying = None
        return Telemetry(timestamp_s=link.telemetry_s, battery_pct=link.battery_pct, height_m=height,
                         roll_deg=roll, pitch_deg=pitch, yaw_deg=yaw, forward_mps=forward, lateral_mps=right,
                         vertical_mps=up, position_m=position, armed=link.armed, flying=flying, mode=link.mode)

    def _observation(self) -> Observation:
        now = time.monotonic()
        with self._lock:
            telemetry = self._telemetry()
            info: dict[str, Any] = {
                "heartbeat_age_s": now - self._link.heartbeat_s if math.isfinite(self._link.heartbeat_s) else math.inf,
                "streaming": self._streaming_now(now),
                "stale": self._stale,
                "setpoints_sent": self.setpoints_sent,
                "setpoint": self._setpoint,
                "target_system": self._target[0],
                "autopilot": self.settings.autopilot,
                "armed_adapter": self.armed,
                "rejected_messages": self._link.rejected,
                "foreign_datagrams": 0 if self._peer_lock is None else self._peer_lock.foreign_datagrams,
                "signing": self._signing_key is not None,
            }
        return Observation(self._feed.frame, telemetry, self._feed.age_s(now), info)
