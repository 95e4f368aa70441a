"""DJI / Ryze Tello over its text SDK (2.0) on UDP, without djitellopy.

Protocol (SDK 2.0 user guide):

* **Commands** go to ``host:command_port`` (``192.168.10.1:8889``) from one local UDP socket; the
  Tello replies to that socket with ``ok``, ``error...`` or a value (``battery?`` -> ``87``).
  ``rc a b c d`` (left/right, forward/back, up/down, yaw; each ``-100..100``) gets no reply.
* **State** arrives as text packets (about 10 Hz) on the local port ``state_port`` (8890):
  ``pitch:%d;roll:%d;yaw:%d;vgx:%d;vgy:%d;vgz:%d;templ:%d;temph:%d;tof:%d;h:%d;bat:%d;baro:%.2f;
  time:%d;agx:%.2f;agy:%.2f;agz:%.2f;\\r\\n``.
* **Video** is a raw H.264 (Annex B) byte stream split into UDP datagrams on the local port
  ``video_port`` (11111), after ``streamon``.
* The Tello lands by itself after 15 s without a command: see :meth:`TelloVehicle.keepalive`.

When ``state_port`` / ``video_port`` are not the standard 8890 / 11111 (port 0 picks free ones),
the adapter asks the Tello to send there with the SDK 3.0 command ``port <state> <video>``
(Tello EDU / Robomaster TT firmware).  A plain SDK 2.0 Tello answers ``error`` and the adapter
raises :class:`~flowavoid.errors.VehicleError`; use the standard ports with it.  The loopback
emulator (:mod:`flowavoid.vehicles.tello_emulator`) implements the command so tests can use
ephemeral ports.

Safety: nothing moves unless the vehicle is built with ``arm=True``.  Unarmed, ``reset``
connects, streams video and state and never takes off; ``step`` sends no ``rc`` at all, only the
keep-alive query ``battery?`` when one is due.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Literal, Protocol

import numpy as np
from pydantic import Field

from flowavoid.errors import FormatError, ShapeError, VehicleError, VehicleTimeoutError
from flowavoid.settings import Settings
from flowavoid.types import Command, CommandLabel, Frame, Telemetry
from flowavoid.vehicles.base import VEHICLES, Observation, StepResult, Vehicle

log = logging.getLogger(__name__)

__all__ = [
    "TelloVehicle",
    "TelloStateReceiver",
    "H264UdpReceiver",
    "parse_tello_state",
    "telemetry_from_state",
    "rc_from_command",
    "TELLO_HOST",
    "TELLO_COMMAND_PORT",
    "TELLO_STATE_PORT",
    "TELLO_VIDEO_PORT",
    "TELLO_AUTOLAND_S",
]

TELLO_HOST = "192.168.10.1"
TELLO_COMMAND_PORT = 8889
TELLO_STATE_PORT = 8890
TELLO_VIDEO_PORT = 11111
#: The Tello lands by itself after this long without a command.
TELLO_AUTOLAND_S = 15.0
RC_LIMIT = 100
#: Largest datagram we read on any socket (Tello video datagrams are at most 1460 bytes).
UDP_RECV_BYTES = 65536
#: Poll period of the receiver threads: bounds how long ``close()`` waits for them.
RECEIVER_POLL_S = 0.05
VIDEO_SOCKET_BUFFER_BYTES = 1 << 20
#: Sent command texts kept for inspection (about 5 minutes of rc at 30 Hz).
SENT_HISTORY = 10_000
#: At most this many late replies are thrown away before a command (bounds the loop).
DRAIN_MAX_DATAGRAMS = 64
CM_PER_M = 100.0
DM_PER_M = 10.0


# ============================================================================================
# Pure helpers: state parsing and command mapping
# ============================================================================================


def parse_tello_state(packet: bytes | str) -> dict[str, float]:
    """Parse one Tello state packet into ``{field: value}``.

    Fields are ``key:value`` pairs separated by ``;``; unknown keys are kept, fields whose value
    is not a single number (SDK 3.0's ``mpry:0,0,0``) are skipped, and missing fields are simply
    absent.

    Raises
    ------
    FormatError
        If the packet is not ASCII text or holds no numeric ``key:value`` field at all.
    """
    if isinstance(packet, bytes):
        try:
            text = packet.decode("ascii")
        except UnicodeDecodeError:
            raise FormatError(f"Tello state: expected ASCII text, got {packet[:32]!r}") from None
    elif isinstance(packet, str):
        text = packet
    else:
        raise FormatError(f"Tello state: expected bytes or str, got {type(packet).__name__}")
    fields: dict[str, float] = {}
    for item in text.strip().split(";"):
        key, sep, value = item.partition(":")
        key = key.strip()
        if not sep or not key:
            continue
        try:
            number = float(value)
        except ValueError:
            continue
        if math.isfinite(number):
            fields[key] = number
    if not fields:
        raise FormatError(f"Tello state: expected 'key:value;' fields, got {text[:64]!r}")
    return fields


def telemetry_from_state(fields: dict[str, float], *, timestamp_s: float, flying: bool | None = None,
                         velocity_signs: tuple[float, float, float] = (1.0, 1.0, -1.0),
                         mode: str = "sdk") -> Telemetry:
    """Convert parsed Tello state fields to :class:`~flowavoid.types.Telemetry`.

    Parameters
    ----------
    fields:
        From :func:`parse_tello_state`: ``pitch``/``roll``/``yaw`` degrees, ``vgx``/``vgy``/``vgz``
        decimetres per second, ``h`` centimetres above take-off, ``bat`` percent.  Missing ones
        become NaN.
    timestamp_s:
        When the packet was received (monotonic seconds).
    flying:
        Whether the drone is in the air, when the caller knows; otherwise inferred from ``h``.
    velocity_signs:
        Multipliers taking ``(vgx, vgy, vgz)`` to ``(forward, right, up)``.  The Tello reports its
        velocities in its own frame with z pointing down (so the default flips ``vgz``); reports
        differ on whether vgx/vgy follow the body or the take-off heading, so check on your
        firmware and change the signs here.
    """
    nan = math.nan

    def get(key: str, scale: float = 1.0) -> float:
        value = fields.get(key)
        return nan if value is None else value * scale + 0.0  # + 0.0: no negative zero

    height_m = get("h", 1.0 / CM_PER_M)
    if flying is None:
        flying = bool(math.isfinite(height_m) and height_m > 0.0)
    sx, sy, sz = velocity_signs
    return Telemetry(
        timestamp_s=timestamp_s,
        battery_pct=get("bat"),
        height_m=height_m,
        roll_deg=get("roll"),
        pitch_deg=get("pitch"),
        yaw_deg=get("yaw"),
        forward_mps=get("vgx", sx / DM_PER_M),
        lateral_mps=get("vgy", sy / DM_PER_M),
        vertical_mps=get("vgz", sz / DM_PER_M),
        armed=flying,
        flying=flying,
        mode=mode,
    )


def _percent(value: float, full_scale: float) -> int:
    return int(max(-RC_LIMIT, min(RC_LIMIT, round(value / full_scale * RC_LIMIT))))


def rc_from_command(command: Command, *, max_speed_mps: float = 1.0,
                    max_yaw_rate_dps: float = 100.0) -> tuple[int, int, int, int]:
    """The Tello ``rc a b c d`` stick values for a body-frame velocity command.

    ``a`` = right (+) / left (-), ``b`` = forward (+) / back (-), ``c`` = up (+) / down (-),
    ``d`` = yaw clockwise (+); each is ``round(value / full_scale * 100)`` clamped to
    ``-100..100``.  ``HOVER``, ``BRAKE``, ``LAND`` and ``STOP`` give all zeros.

    Parameters
    ----------
    max_speed_mps:
        The speed that stick 100 gives (all three axes).
    max_yaw_rate_dps:
        The yaw rate that stick 100 gives.
    """
    if not isinstance(command, Command):
        raise TypeError(f"rc_from_command: expected a Command, got {type(command).__name__}")
    if not (max_speed_mps > 0.0 and max_yaw_rate_dps > 0.0):
        raise ShapeError(f"rc_from_command: expected positive full-scale values, got "
                         f"max_speed_mps={max_speed_mps}, max_yaw_rate_dps={max_yaw_rate_dps}")
    if command.label in (CommandLabel.HOVER, CommandLabel.BRAKE, CommandLabel.LAND, CommandLabel.STOP):
        return (0, 0, 0, 0)
    return (
        _percent(command.lateral_mps, max_speed_mps),
        _percent(command.forward_mps, max_speed_mps),
        _percent(command.vertical_mps, max_speed_mps),
        _percent(command.yaw_rate_dps, max_yaw_rate_dps),
    )


def _format_rc(rc: tuple[int, int, int, int]) -> str:
    return "rc " + " ".join(str(int(v)) for v in rc)


# ============================================================================================
# Background receivers
# ============================================================================================


class _Receiver:
    """A daemon thread reading one UDP socket until :meth:`close`."""

    name = "receiver"

    def __init__(self, sock: socket.socket) -> None:
        self._sock = sock
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.error: BaseException | None = None

    def start(self) -> None:
        if self._thread is not None:
            return
        self._sock.settimeout(RECEIVER_POLL_S)
        self._thread = threading.Thread(target=self._guarded_run, name=f"flowavoid-{self.name}", daemon=True)
        self._thread.start()

    def _guarded_run(self) -> None:
        try:
            self._run()
        except OSError as exc:
            if not self._stop.is_set():
                self.error = exc
                log.error("%s stopped: %s", self.name, exc)
        except Exception as exc:  # recorded and raised by the vehicle's next step: never silent
            self.error = exc
            log.exception("%s thread failed", self.name)

    def _run(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def raise_if_failed(self) -> None:
        """Raise :class:`VehicleError` if the thread died (its error is the cause)."""
        if self.error is not None:
            raise VehicleError(f"Tello: the {self.name} receiver stopped: {self.error}") from self.error

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                log.error("%s thread did not stop within %.1f s", self.name, timeout_s)
        self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()


class TelloStateReceiver(_Receiver):
    """Parse Tello state packets from a bound UDP socket on a background thread.

    Only the newest well-formed packet is kept (a missing field means "unknown now", never an
    old value).  ``packets`` counts well-formed packets, ``malformed`` the ones ignored.
    """

    name = "tello-state"

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(sock)
        self.packets = 0
        self.malformed = 0
        self._fields: dict[str, float] | None = None
        self._received_s = math.nan
        self._arrived = threading.Condition(self._lock)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self._sock.recv(UDP_RECV_BYTES)
            except socket.timeout:
                continue
            received_s = time.monotonic()
            try:
                fields = parse_tello_state(data)
            except FormatError as exc:
                with self._lock:
                    self.malformed += 1
                log.debug("ignored a malformed Tello state packet: %s", exc)
                continue
            with self._arrived:
                self._fields = fields
                self._received_s = received_s
                self.packets += 1
                self._arrived.notify_all()

    def latest(self) -> tuple[dict[str, float] | None, float]:
        """``(fields, received_s)`` of the newest packet (``(None, nan)`` before the first)."""
        with self._lock:
            return (None if self._fields is None else dict(self._fields)), self._received_s

    def wait(self, timeout_s: float) -> bool:
        """Wait until at least one packet has arrived; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while self._fields is None:
                left = deadline - time.monotonic()
                if left <= 0.0 or self.error is not None:
                    return False
                self._arrived.wait(min(left, RECEIVER_POLL_S))
            return True


def _annexb_last_sps(buffer: bytes) -> int:
    """Offset of the last start code that begins an SPS NAL unit (type 7), or -1."""
    pos = len(buffer)
    while True:
        pos = buffer.rfind(b"\x00\x00\x01", 0, pos)
        if pos < 0:
            return -1
        if pos + 3 < len(buffer) and buffer[pos + 3] & 0x1F == 7:
            return pos - 1 if pos > 0 and buffer[pos - 1] == 0 else pos


class H264UdpReceiver(_Receiver):
    """Decode a raw H.264 stream arriving as UDP datagrams; keep only the newest frame.

    The thread reads every datagram that is waiting, feeds them to PyAV's H.264 parser and
    decoder (``av.CodecContext.create("h264", "r")``) and converts only the last decoded picture
    of the batch to BGR, so a slow consumer never builds up latency: older frames are dropped.
    When more than ``max_backlog_bytes`` are waiting at once (the decoder fell behind), the
    backlog before the newest SPS (the start of a key frame) is discarded.

    Attributes
    ----------
    frames_decoded:
        Pictures decoded so far; ``Frame.index`` of the newest frame equals it minus one.
    decode_errors:
        Packets the decoder rejected (normal before the first key frame and after loss).
    bytes_received, bytes_discarded:
        Stream bytes read, and dropped by the backlog rule.
    """

    name = "tello-video"

    def __init__(self, sock: socket.socket, *, max_backlog_bytes: int = 2_000_000) -> None:
        super().__init__(sock)
        self.max_backlog_bytes = max_backlog_bytes
        self.frames_decoded = 0
        self.decode_errors = 0
        self.bytes_received = 0
        self.bytes_discarded = 0
        self._frame: Frame | None = None
        self._received_s = math.nan
        self._arrived = threading.Condition(self._lock)

    def _read_waiting(self, first: bytes) -> bytes:
        chunks = [first]
        total = len(first)
        while total < 4 * self.max_backlog_bytes:
            ready, _, _ = select.select([self._sock], [], [], 0.0)
            if not ready:
                break
            chunk = self._sock.recv(UDP_RECV_BYTES)
            chunks.append(chunk)
            total += len(chunk)
        return b"".join(chunks)

    def _run(self) -> None:
        import av

        codec = av.CodecContext.create("h264", "r")
        while not self._stop.is_set():
            try:
                first = self._sock.recv(UDP_RECV_BYTES)
            except socket.timeout:
                continue
            data = self._read_waiting(first)
            received_s = time.monotonic()
            self.bytes_received += len(data)
            if len(data) > self.max_backlog_bytes:
                cut = _annexb_last_sps(data)
                if cut > 0:
                    self.bytes_discarded += cut
                    log.warning("video decoder behind by %d bytes; skipping to the newest key frame", cut)
                    data = data[cut:]
            newest = None
            try:
                packets = codec.parse(data)
            except av.FFmpegError as exc:
                self.decode_errors += 1
                log.debug("H.264 parse error: %s", exc)
                continue
            for packet in packets:
                try:
                    pictures = codec.decode(packet)
                except av.FFmpegError as exc:
                    self.decode_errors += 1
                    log.debug("H.264 decode error: %s", exc)
                    continue
                for picture in pictures:
                    self.frames_decoded += 1
                    newest = picture
            if newest is None:
                continue
            image = newest.to_ndarray(format="bgr24")
            frame = Frame(image, received_s, self.frames_decoded - 1)
            with self._arrived:
                self._frame = frame
                self._received_s = received_s
                self._arrived.notify_all()

    def latest(self) -> tuple[Frame | None, float]:
        """``(frame, received_s)``: the newest decoded frame and when its data arrived."""
        with self._lock:
            return self._frame, self._received_s

    def wait(self, timeout_s: float) -> bool:
        """Wait until at least one frame has been decoded; False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while self._frame is None:
                left = deadline - time.monotonic()
                if left <= 0.0 or self.error is not None:
                    return False
                self._arrived.wait(min(left, RECEIVER_POLL_S))
            return True


# ============================================================================================
# Links: the raw UDP SDK, or a user's djitellopy object
# ============================================================================================


class _TelloLink(Protocol):
    """What :class:`TelloVehicle` needs from a Tello, whatever speaks to it."""

    def connect(self) -> None: ...
    def start_video(self) -> None: ...
    def stop_video(self) -> None: ...
    def takeoff(self) -> None: ...
    def land(self) -> None: ...
    def emergency(self) -> None: ...
    def rc(self, values: tuple[int, int, int, int]) -> None: ...
    def ping(self) -> None: ...
    def state(self) -> tuple[dict[str, float] | None, float]: ...
    def newest_frame(self) -> tuple[Frame | None, float]: ...
    def wait_frame(self, timeout_s: float) -> bool: ...
    def stats(self) -> dict[str, Any]: ...
    def close(self) -> None: ...


class _UdpLink:
    """The Tello SDK spoken directly over UDP sockets."""

    def __init__(self, settings: Any) -> None:
        self.s = settings
        self._cmd: socket.socket | None = None
        self._state_sock: socket.socket | None = None
        self._video_sock: socket.socket | None = None
        self.state_rx: TelloStateReceiver | None = None
        self.video_rx: H264UdpReceiver | None = None
        self._cmd_lock = threading.Lock()
        #: The most recent command texts sent (rc included), for the events log and the tests.
        self.sent: deque[str] = deque(maxlen=SENT_HISTORY)
        self.timeouts = 0
        self._peer: tuple[str, int] = (settings.host, settings.command_port)

    # ---------------------------------------------------------------- sockets

    def _bind(self, port: int, *, rcvbuf: int | None = None) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if rcvbuf:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            sock.bind((self.s.local_host, port))
        except OSError as exc:
            sock.close()
            raise VehicleError(f"Tello: cannot bind UDP {self.s.local_host}:{port} ({exc}); "
                               f"is another Tello program running?") from exc
        return sock

    @property
    def state_port(self) -> int:
        return self._state_sock.getsockname()[1] if self._state_sock else 0

    @property
    def video_port(self) -> int:
        return self._video_sock.getsockname()[1] if self._video_sock else 0

    def connect(self) -> None:
        s = self.s
        try:
            self._peer = (socket.gethostbyname(s.host), s.command_port)
        except OSError as exc:
            raise VehicleError(f"Tello: cannot resolve host {s.host!r} ({exc})") from exc
        if self._cmd is None:
            self._cmd = self._bind(s.local_command_port)
            self._state_sock = self._bind(s.state_port)
            if s.video:
                self._video_sock = self._bind(s.video_port, rcvbuf=VIDEO_SOCKET_BUFFER_BYTES)
        self.command("command")
        video_port = self.video_port if s.video else TELLO_VIDEO_PORT
        if (self.state_port, video_port) != (TELLO_STATE_PORT, TELLO_VIDEO_PORT):
            try:
                self.command(f"port {self.state_port} {video_port}")
            except VehicleTimeoutError:
                raise
            except VehicleError as exc:
                raise VehicleError(f"{exc}. Only SDK 3.0 firmware can redirect the state and video streams; "
                                   f"use state_port={TELLO_STATE_PORT} and video_port={TELLO_VIDEO_PORT}") from exc
        if self.state_rx is None:
            assert self._state_sock is not None
            self.state_rx = TelloStateReceiver(self._state_sock)
            self.state_rx.start()
        if not self.state_rx.wait(s.state_timeout_s):
            self.state_rx.raise_if_failed()
            raise VehicleTimeoutError(f"Tello: no state packet on UDP port {self.state_port} within "
                                      f"{s.state_timeout_s} s; check the firewall and the Wi-Fi link")

    def start_video(self) -> None:
        self.command("streamon")
        if self.video_rx is None:
            assert self._video_sock is not None
            self.video_rx = H264UdpReceiver(self._video_sock, max_backlog_bytes=self.s.max_video_backlog_bytes)
            self.video_rx.start()

    def stop_video(self) -> None:
        if self._cmd is not None:
            self._send("streamoff")  # no wait: close() must not hang on a dead link

    # ---------------------------------------------------------------- commands

    def _send(self, text: str) -> None:
        assert self._cmd is not None
        try:
            self._cmd.sendto(text.encode("ascii"), self._peer)
        except OSError as exc:
            raise VehicleError(f"Tello: cannot send {text!r} to {self.s.host}:{self.s.command_port} ({exc})") from exc
        self.sent.append(text)

    def _drain(self) -> None:
        """Throw away late replies to earlier commands, so they are not taken for this one's."""
        assert self._cmd is not None
        for _ in range(DRAIN_MAX_DATAGRAMS):
            if not select.select([self._cmd], [], [], 0.0)[0]:
                return
            try:
                stale = self._cmd.recv(UDP_RECV_BYTES)
            except OSError:  # e.g. ICMP port unreachable from an earlier send
                continue
            log.debug("Tello: dropped a late reply %r", stale)

    def command(self, text: str, *, timeout_s: float | None = None) -> str:
        """Send ``text`` and return the reply; retry on silence.

        Raises :class:`VehicleTimeoutError` when no reply comes after ``retries + 1`` attempts,
        :class:`VehicleError` for an ``error`` reply (or, for a control command, anything but
        ``ok``).
        """
        if self._cmd is None:
            raise VehicleError("Tello: not connected")
        timeout = self.s.command_timeout_s if timeout_s is None else timeout_s
        attempts = self.s.retries + 1
        with self._cmd_lock:
            self._drain()
            reply = None
            for _ in range(attempts):
                self._send(text)
                deadline = time.monotonic() + timeout
                while reply is None:
                    left = deadline - time.monotonic()
                    if left <= 0.0:
                        break
                    if not select.select([self._cmd], [], [], left)[0]:
                        break
                    try:
                        data, sender = self._cmd.recvfrom(UDP_RECV_BYTES)
                    except ConnectionRefusedError:
                        continue  # ICMP unreachable: nobody listens yet; keep waiting / retry
                    if sender != self._peer:
                        log.warning("Tello: ignored a datagram from %s:%d (expected %s:%d)", *sender, *self._peer)
                        continue
                    reply = data.decode("ascii", errors="replace").strip()
                if reply is not None:
                    break
            if reply is None:
                self.timeouts += 1
                raise VehicleTimeoutError(f"Tello: no reply to {text!r} from {self.s.host}:{self.s.command_port} "
                                          f"after {attempts} attempts of {timeout} s")
        is_query = text.endswith("?")
        if reply.lower().startswith("error") or (not is_query and reply.lower() != "ok"):
            raise VehicleError(f"Tello refused {text!r}: replied {reply!r}")
        return reply

    def takeoff(self) -> None:
        self.command("takeoff", timeout_s=self.s.motion_timeout_s)

    def land(self) -> None:
        self.command("land", timeout_s=self.s.motion_timeout_s)

    def emergency(self) -> None:
        self.command("emergency")

    def rc(self, values: tuple[int, int, int, int]) -> None:
        with self._cmd_lock:
            self._send(_format_rc(values))

    def ping(self) -> None:
        reply = self.command("battery?")
        try:
            float(reply)
        except ValueError:
            raise VehicleError(f"Tello: expected a battery percentage for 'battery?', got {reply!r}") from None

    # ---------------------------------------------------------------- streams

    def state(self) -> tuple[dict[str, float] | None, float]:
        for rx in (self.state_rx, self.video_rx):
            if rx is not None:
                rx.raise_if_failed()
        return self.state_rx.latest() if self.state_rx else (None, math.nan)

    def newest_frame(self) -> tuple[Frame | None, float]:
        return self.video_rx.latest() if self.video_rx else (None, math.nan)

    def wait_frame(self, timeout_s: float) -> bool:
        if self.video_rx is None:
            return False
        if not self.video_rx.wait(timeout_s):
            self.video_rx.raise_if_failed()
            return False
        return True

    def stats(self) -> dict[str, Any]:
        out: dict[str, Any] = {"command_timeouts": self.timeouts}
        if self.state_rx:
            out.update(state_packets=self.state_rx.packets, malformed_state_packets=self.state_rx.malformed)
        if self.video_rx:
            out.update(frames_decoded=self.video_rx.frames_decoded, decode_errors=self.video_rx.decode_errors,
                       video_bytes=self.video_rx.bytes_received)
        return out

    def close(self) -> None:
        for rx in (self.state_rx, self.video_rx):
            if rx is not None:
                rx.close()
        for sock in (self._cmd, self._state_sock, self._video_sock):
            if sock is not None:
                sock.close()
        self._cmd = self._state_sock = self._video_sock = None
        self.state_rx = self.video_rx = None


class _DjitellopyLink:
    """A user's ``djitellopy.Tello`` object, used duck-typed (djitellopy is not a dependency).

    Uses ``connect``, ``streamon``/``streamoff``, ``get_frame_read().frame``, ``takeoff``,
    ``land``, ``emergency``, ``send_rc_control``, ``query_battery`` (or ``get_battery``) and the
    state getters ``get_pitch/roll/yaw``, ``get_speed_x/y/z``, ``get_height``, ``get_battery``.
    The frame reader gives no capture time, so a frame's age counts from when this adapter first
    saw that frame object (a lower bound of the true age).  The object is not ended on close: it
    belongs to the caller.
    """

    def __init__(self, tello: Any, settings: Any) -> None:
        for name in ("send_rc_control", "takeoff", "land", "get_frame_read"):
            if not callable(getattr(tello, name, None)):
                raise TypeError(f"TelloVehicle.from_djitellopy: expected a djitellopy Tello (with {name}()), "
                                f"got {type(tello).__name__}")
        self.tello = tello
        self.s = settings
        self._reader: Any = None
        self._last_image: Any = None
        self._frame: Frame | None = None
        self._frame_s = math.nan
        self._frames = 0

    def _call(self, name: str, *args: Any) -> Any:
        method: Callable[..., Any] | None = getattr(self.tello, name, None)
        if method is None:
            raise VehicleError(f"djitellopy Tello object has no {name}()")
        try:
            return method(*args)
        except TimeoutError as exc:
            raise VehicleTimeoutError(f"djitellopy {name}() timed out: {exc}") from exc
        except Exception as exc:  # djitellopy raises TelloException (a plain Exception)
            raise VehicleError(f"djitellopy {name}() failed: {exc}") from exc

    def connect(self) -> None:
        if callable(getattr(self.tello, "connect", None)):
            self._call("connect")

    def start_video(self) -> None:
        self._call("streamon")
        self._reader = self._call("get_frame_read")

    def stop_video(self) -> None:
        if self._reader is not None and callable(getattr(self.tello, "streamoff", None)):
            self._call("streamoff")
        self._reader = None

    def takeoff(self) -> None:
        self._call("takeoff")

    def land(self) -> None:
        self._call("land")

    def emergency(self) -> None:
        self._call("emergency")

    def rc(self, values: tuple[int, int, int, int]) -> None:
        self._call("send_rc_control", *(int(v) for v in values))

    def ping(self) -> None:
        self._call("query_battery" if callable(getattr(self.tello, "query_battery", None)) else "get_battery")

    def state(self) -> tuple[dict[str, float] | None, float]:
        getters = {"pitch": "get_pitch", "roll": "get_roll", "yaw": "get_yaw", "vgx": "get_speed_x",
                   "vgy": "get_speed_y", "vgz": "get_speed_z", "h": "get_height", "bat": "get_battery",
                   "tof": "get_distance_tof"}
        fields: dict[str, float] = {}
        for key, name in getters.items():
            if callable(getattr(self.tello, name, None)):
                value = self._call(name)
                if isinstance(value, (int, float)) and math.isfinite(value):
                    fields[key] = float(value)
        return (fields or None), time.monotonic()

    def _poll_frame(self) -> None:
        if self._reader is None:
            return
        image = getattr(self._reader, "frame", None)
        if image is None or image is self._last_image:
            return
        from flowavoid.frames.base import to_bgr

        self._last_image = image
        now = time.monotonic()
        bgr = to_bgr(np.asarray(image), channel_order=self.s.djitellopy_channel_order)
        self._frame = Frame(bgr, now, self._frames)
        self._frame_s = now
        self._frames += 1

    def newest_frame(self) -> tuple[Frame | None, float]:
        self._poll_frame()
        return self._frame, self._frame_s

    def wait_frame(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while True:
            self._poll_frame()
            if self._frame is not None:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(RECEIVER_POLL_S)

    def stats(self) -> dict[str, Any]:
        return {"frames_seen": self._frames, "djitellopy": True}

    def close(self) -> None:
        self._reader = None


# ============================================================================================
# The vehicle
# ============================================================================================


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
    sent, ``"keepalive"`` or None), ``armed``, ``tof_m`` and the receivers' counters (``frames_decoded``, ``decode_errors``, ``state_packets``,
    ``malformed_state_packets``).
    """

    summary = "DJI Tello over the SDK 2.0 UDP protocol (video, state, rc)"
    real = True

    class Settings(Settings):
        arm: bool = Field(False, description="Allow motors: take off in reset and send rc. False = never moves")
        host: str = Field(TELLO_HOST, description="Tello IP address")
        command_port: int = Field(TELLO_COMMAND_PORT, ge=1, le=65535, description="Tello's command UDP port")
        local_host: str = Field("0.0.0.0", description="Local address to bind the command, state and video sockets")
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
        self._link: _TelloLink = _UdpLink(self.settings)
        self._connected = False
        self._video_started = False
        self._flying = False
        self._last_sent_s = -math.inf
        self._last_rc: tuple[int, int, int, int] | None = None  # None: no rc sent yet

    @classmethod
    def from_djitellopy(cls, tello: Any, settings: Any = None, **overrides: Any) -> TelloVehicle:
        """Wrap an existing ``djitellopy.Tello`` object (duck-typed; djitellopy is not required).

        The same safety rules hold: unarmed, it never calls ``takeoff`` or ``send_rc_control``.
        Frames from ``get_frame_read().frame`` are taken as RGB unless
        ``djitellopy_channel_order="bgr"`` (djitellopy before 2.5 gave BGR).
        """
        vehicle = cls(settings, **overrides)
        vehicle._link = _DjitellopyLink(tello, vehicle.settings)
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
            if self.armed and self._flying:
                self._link.land()
                self._flying = False
                sent = "land"
        elif command.label is CommandLabel.STOP:
            terminated = True
            if self.armed and self._flying:
                self._link.emergency()
                self._flying = False
                sent = "emergency"
        elif self.armed and self._flying:
            self._link.rc(rc)
            self._last_rc = rc
            sent = _format_rc(rc)
        if sent is not None:
            self._last_sent_s = time.monotonic()
        elif self.needs_keepalive():
            self.keepalive()
            sent = "keepalive"
        return StepResult(self._observation({"sent": sent, "rc": rc}), terminated=terminated,
                          info={"sent": sent, "rc": rc, "landed": not self._flying})

    def _close(self) -> None:
        errors: list[BaseException] = []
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
        info: dict[str, Any] = {"state_age_s": state_age, "armed": self.armed, "last_rc_sent": self._last_rc}
        if fields is not None and "tof" in fields:
            info["tof_m"] = fields["tof"] / CM_PER_M
        info.update(self._link.stats())
        info.update(extra)
        return Observation(frame, telemetry, frame_age, info)
