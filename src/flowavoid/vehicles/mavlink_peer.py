"""A loopback MAVLink autopilot for tests, built with pymavlink.

It listens on ``udpin:127.0.0.1:PORT`` (port 0: a free one), so the adapter connects with
:attr:`MavlinkPeer.connection_string` (``udpout:127.0.0.1:PORT``)::

    with MavlinkPeer(autopilot="px4") as peer:
        with MavlinkVehicle(connection=peer.connection_string) as vehicle:
            vehicle.reset()

Once it has heard from the adapter it sends HEARTBEAT (autopilot type, mode, armed flag),
ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SYS_STATUS and EXTENDED_SYS_STATE at fixed
rates; answers COMMAND_LONG with COMMAND_ACK (arming, mode changes, take-off and landing change
its state); and records every SET_POSITION_TARGET_LOCAL_NED, COMMAND_LONG and
OBSTACLE_DISTANCE with its receive time.  Armed, it integrates the latest body-velocity
setpoint (or climbs after a take-off command) so the adapter's take-off can complete.
``silent = True`` makes it stop sending anything.
"""

from __future__ import annotations

import ipaddress
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Literal

from flowavoid.errors import ConfigError
from flowavoid.vehicles.mavlink import ARDUCOPTER_GUIDED_MODE, PX4_OFFBOARD_MAIN_MODE, open_mavlink

__all__ = ["MavlinkPeer", "Received"]

POLL_S = 0.02
PX4_POSCTL_MAIN_MODE = 3
PX4_AUTO_MAIN_MODE = 4
PX4_AUTO_LAND_SUB_MODE = 6
ARDUCOPTER_LOITER_MODE = 5
ARDUCOPTER_LAND_MODE = 9


@dataclass(frozen=True)
class Received:
    """One message the peer received: its fields (``msg.to_dict()``) and when it arrived."""

    fields: dict[str, Any]
    received_s: float

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


def _px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


class MavlinkPeer:
    """An emulated autopilot on the loopback interface (see the module docstring).

    Parameters
    ----------
    host, port:
        Loopback address to listen on; port 0 picks a free one.
    autopilot:
        ``"px4"`` or ``"ardupilot"``: HEARTBEAT autopilot field and mode encoding.
    system_id, component_id:
        Our MAVLink ids.
    armed:
        Initial armed flag.
    heartbeat_hz, telemetry_hz:
        Send rates.
    attitude_rad:
        ``(roll, pitch, yaw)`` reported in ATTITUDE.
    position_ned_m, velocity_ned_mps:
        Reported in LOCAL_POSITION_NED (velocity replaced by the setpoint while armed).
    relative_alt_m:
        Reported in GLOBAL_POSITION_INT (None: ``-z``).
    battery_pct:
        SYS_STATUS ``battery_remaining``.
    ack:
        Answer COMMAND_LONG (False: never, to test ack timeouts).
    deny:
        MAV_CMD ids to refuse with MAV_RESULT_DENIED.
    signing_key:
        A 32-byte MAVLink 2 signing secret: sign everything sent, accept only signed messages.
    send_to:
        Send to this local port (``udpout``) instead of listening: for an adapter that listens
        (``connection="udpin:127.0.0.1:PORT"``), as a real autopilot sending to a ground station does.
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = 0, autopilot: Literal["px4", "ardupilot"] = "px4",
                 system_id: int = 1, component_id: int = 1, armed: bool = False, heartbeat_hz: float = 2.0,
                 telemetry_hz: float = 20.0, attitude_rad: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 position_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 velocity_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 relative_alt_m: float | None = None, battery_pct: int = 80, ack: bool = True,
                 deny: tuple[int, ...] = (), climb_rate_mps: float = 2.0, signing_key: bytes | None = None,
                 send_to: int | None = None) -> None:
        try:
            loopback = ipaddress.ip_address(host).is_loopback
        except ValueError:
            loopback = False
        if not loopback:
            raise ConfigError(f"MavlinkPeer: expected a loopback IP address, got {host!r}", key="host")
        if autopilot not in ("px4", "ardupilot"):
            raise ConfigError(f"MavlinkPeer: expected autopilot 'px4' or 'ardupilot', got {autopilot!r}", key="autopilot")
        self.host, self._port = host, port
        self.autopilot = autopilot
        self.system_id, self.component_id = system_id, component_id
        self.armed = armed
        self.heartbeat_hz, self.telemetry_hz = heartbeat_hz, telemetry_hz
        self.attitude_rad = attitude_rad
        self.position_ned_m = list(position_ned_m)
        self.velocity_ned_mps = velocity_ned_mps
        self.relative_alt_m = relative_alt_m
        self.battery_pct = battery_pct
        self.ack = ack
        self.deny = set(deny)
        self.climb_rate_mps = climb_rate_mps
        self.signing_key = signing_key
        self.send_to = send_to
        self.silent = False
        self.custom_mode = (_px4_custom_mode(PX4_POSCTL_MAIN_MODE) if autopilot == "px4" else ARDUCOPTER_LOITER_MODE)
        self.landed = True
        self.setpoints: list[Received] = []
        self.commands: list[Received] = []
        self.obstacle_distances: list[Received] = []
        self.heartbeats: list[Received] = []
        self._takeoff_target_m: float | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._conn: Any = None
        self._mavlink: Any = None
        self._boot_s = time.monotonic()

    # ------------------------------------------------------------------ lifecycle

    @property
    def port(self) -> int:
        if self._conn is None:
            raise ConfigError("MavlinkPeer: not started; call start() or use it as a context manager")
        return int(self._conn.port.getsockname()[1])

    @property
    def connection_string(self) -> str:
        """What the adapter's ``connection`` setting should be."""
        return f"udpout:{self.host}:{self.port}"

    def start(self) -> MavlinkPeer:
        if self._conn is not None:
            return self
        from pymavlink.dialects.v20 import ardupilotmega

        self._mavlink = ardupilotmega
        where = f"udpin:{self.host}:{self._port}" if self.send_to is None else f"udpout:{self.host}:{self.send_to}"
        self._conn = open_mavlink(where, source_system=self.system_id, source_component=self.component_id)
        if self.signing_key is not None:
            self._conn.setup_signing(self.signing_key, sign_outgoing=True)
        self._stop.clear()
        self._boot_s = time.monotonic()
        for target, name in ((self._rx_loop, "rx"), (self._tx_loop, "tx")):
            thread = threading.Thread(target=target, name=f"mavlink-peer-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self._threads = []
        if self._conn is not None:
            self._conn.close()
        self._conn = None

    def __enter__(self) -> MavlinkPeer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ inspection

    @property
    def mode(self) -> str:
        """The current mode's name (as pymavlink names it)."""
        from pymavlink import mavutil

        msg = self._mavlink.MAVLink_heartbeat_message(*self._heartbeat_fields())
        return mavutil.mode_string_v10(msg)

    def setpoint_times(self) -> list[float]:
        with self._lock:
            return [r.received_s for r in self.setpoints]

    def commands_named(self, command: int) -> list[Received]:
        with self._lock:
            return [r for r in self.commands if r["command"] == command]

    # ------------------------------------------------------------------ loops

    def _heartbeat_fields(self) -> tuple[int, int, int, int, int, int]:
        m = self._mavlink
        base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        autopilot = m.MAV_AUTOPILOT_PX4 if self.autopilot == "px4" else m.MAV_AUTOPILOT_ARDUPILOTMEGA
        status = m.MAV_STATE_ACTIVE if self.armed else m.MAV_STATE_STANDBY
        return (m.MAV_TYPE_QUADROTOR, autopilot, base, self.custom_mode, status, 3)

    def _handle_command(self, fields: dict[str, Any]) -> int:
        m = self._mavlink
        command = int(fields["command"])
        if command in self.deny:
            return m.MAV_RESULT_DENIED
        if command == m.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = fields["param1"] == 1.0
            if not self.armed:
                self.landed = True
                self._takeoff_target_m = None
        elif command == m.MAV_CMD_DO_SET_MODE:
            main, sub = int(fields["param2"]), int(fields["param3"])
            self.custom_mode = _px4_custom_mode(main, sub) if self.autopilot == "px4" else main
        elif command == m.MAV_CMD_NAV_TAKEOFF:
            if not self.armed:
                return m.MAV_RESULT_TEMPORARILY_REJECTED
            self._takeoff_target_m = float(fields["param7"])
            self.landed = False
        elif command == m.MAV_CMD_NAV_LAND:
            self.custom_mode = (_px4_custom_mode(PX4_AUTO_MAIN_MODE, PX4_AUTO_LAND_SUB_MODE)
                                if self.autopilot == "px4" else ARDUCOPTER_LAND_MODE)
            self._takeoff_target_m = None
        else:
            return m.MAV_RESULT_UNSUPPORTED
        return m.MAV_RESULT_ACCEPTED

    def _rx_loop(self) -> None:
        conn = self._conn
        while not self._stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=POLL_S)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                continue
            if msg is None:
                continue
            kind = msg.get_type()
            now = time.monotonic()
            record = Received(msg.to_dict(), now)
            ack_for = None
            with self._lock:
                if kind == "SET_POSITION_TARGET_LOCAL_NED":
                    self.setpoints.append(record)
                elif kind == "COMMAND_LONG":
                    self.commands.append(record)
                    ack_for = (int(msg.command), self._handle_command(record.fields))
                elif kind == "OBSTACLE_DISTANCE":
                    self.obstacle_distances.append(record)
                elif kind == "HEARTBEAT":
                    self.heartbeats.append(record)
            if ack_for is not None and self.ack and not self.silent:
                try:
                    conn.mav.command_ack_send(ack_for[0], ack_for[1], 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
                except OSError:
                    continue

    def _integrate(self, dt_s: float) -> tuple[float, float, float]:
        """Move the emulated vehicle; the NED velocity to report (call with the lock held)."""
        if not self.armed:
            return self.velocity_ned_mps
        vx = vy = vz = 0.0
        if self._takeoff_target_m is not None:
            height = -self.position_ned_m[2]
            if height < self._takeoff_target_m:
                vz = -self.climb_rate_mps
            else:
                self._takeoff_target_m = None  # reached: follow setpoints from now on
        elif self.setpoints and self.custom_mode in (_px4_custom_mode(PX4_OFFBOARD_MAIN_MODE), ARDUCOPTER_GUIDED_MODE):
            last = self.setpoints[-1]
            if time.monotonic() - last.received_s < 0.5:
                yaw = self.attitude_rad[2]
                fwd, right, down = last["vx"], last["vy"], last["vz"]
                vx = fwd * math.cos(yaw) - right * math.sin(yaw)
                vy = fwd * math.sin(yaw) + right * math.cos(yaw)
                vz = down
        self.position_ned_m[0] += vx * dt_s
        self.position_ned_m[1] += vy * dt_s
        self.position_ned_m[2] = min(0.0, self.position_ned_m[2] + vz * dt_s)
        if self.relative_alt_m is not None:
            self.relative_alt_m = -self.position_ned_m[2]
        if -self.position_ned_m[2] > 0.05:
            self.landed = False
        return (vx, vy, vz)

    def _tx_loop(self) -> None:
        m = self._mavlink
        conn = self._conn
        beat_period = 1.0 / self.heartbeat_hz
        tel_period = 1.0 / self.telemetry_hz
        next_beat = next_tel = time.monotonic()
        while not self._stop.wait(POLL_S / 2):
            now = time.monotonic()
            if self.silent:
                next_beat = next_tel = now
                continue
            try:
                if now >= next_beat:
                    next_beat = now + beat_period
                    with self._lock:
                        fields = self._heartbeat_fields()
                    conn.mav.heartbeat_send(*fields)
                if now >= next_tel:
                    next_tel = now + tel_period
                    boot_ms = int((now - self._boot_s) * 1000)
                    with self._lock:
                        vx, vy, vz = self._integrate(tel_period)
                        x, y, z = self.position_ned_m
                        roll, pitch, yaw = self.attitude_rad
                        rel_alt = self.relative_alt_m if self.relative_alt_m is not None else -z
                        landed = self.landed
                        battery = self.battery_pct
                        armed = self.armed
                    conn.mav.attitude_send(boot_ms, roll, pitch, yaw, 0.0, 0.0, 0.0)
                    conn.mav.local_position_ned_send(boot_ms, x, y, z, vx, vy, vz)
                    conn.mav.global_position_int_send(boot_ms, 473977420, 85455940, 500000 + int(rel_alt * 1000),
                                                      int(rel_alt * 1000), 0, 0, 0, 0)
                    conn.mav.sys_status_send(0, 0, 0, 100, 12000, 500, battery, 0, 0, 0, 0, 0, 0)
                    state = (m.MAV_LANDED_STATE_ON_GROUND if landed or not armed else m.MAV_LANDED_STATE_IN_AIR)
                    conn.mav.extended_sys_state_send(m.MAV_VTOL_STATE_UNDEFINED, state)
            except OSError:
                if self._stop.is_set():
                    return
