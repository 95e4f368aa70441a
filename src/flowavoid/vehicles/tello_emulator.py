"""A loopback Tello: answers the SDK's UDP commands, streams state packets and H.264 video.

For tests and for trying a pipeline without a drone::

    with TelloEmulator() as tello:
        vehicle = TelloVehicle(host="127.0.0.1", command_port=tello.command_port,
                               local_host="127.0.0.1", state_port=0, video_port=0)
        with vehicle:
            obs = vehicle.reset()

It binds only loopback addresses.  Like a Tello it replies to the socket a command came from,
enters SDK mode on ``command``, then sends state packets to that host; the video (a scrolling
texture with the frame number drawn as a bar code, see :func:`read_marker`) starts on
``streamon``.  A real Tello sends to ports 8890 / 11111; the emulator sends only to the ports
named by the SDK 3.0 command ``port <state> <video>`` (or given to the constructor), so a test
never sprays packets at the standard ports.

Fault injection: ``drop_rate`` (each incoming command, reply and state packet is lost with that
probability), ``video_drop_rate`` (same for video datagrams), ``reply_delay_s``, ``silent``
(receive and record but never reply), ``refuse`` (answer ``error``), ``mute`` (obey, never
answer), :meth:`stop_video` (cut
the stream), :meth:`pause_state` (no state packets: a lost link).

Emulated flight: ``takeoff`` lifts to 0.8 m; ``rc`` sticks set velocities (stick 100 =
``speed_mps_at_full_stick``) that move the height and yaw; state velocities are reported in
decimetres per second with z down (``vgz = -up``).
"""

from __future__ import annotations

import fractions
import ipaddress
import logging
import random
import select
import socket
import threading
import time
from collections.abc import Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError, ShapeError

log = logging.getLogger(__name__)

__all__ = ["TelloEmulator", "ReceivedCommand", "draw_marker", "read_marker", "MARKER_BITS"]

#: Bits of the frame number drawn in the top rows of every video frame.
MARKER_BITS = 16
UDP_VIDEO_CHUNK_BYTES = 1460  # what a real Tello sends per datagram
UDP_RECV_BYTES = 4096
POLL_S = 0.02
TAKEOFF_HEIGHT_CM = 80
KNOWN_OK = {"command", "takeoff", "land", "emergency", "streamon", "streamoff", "stop", "motoron", "motoroff"}


def _check_loopback(host: str) -> None:
    try:
        is_loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise ConfigError(f"TelloEmulator: expected a loopback IP address, got {host!r}", key="host") from None
    if not is_loopback:
        raise ConfigError(f"TelloEmulator: expected a loopback address (127.x.x.x), got {host!r}", key="host")


def _marker_cell(width: int) -> int:
    return max(2, width // (MARKER_BITS + 2))


def draw_marker(image: np.ndarray, value: int) -> np.ndarray:
    """A copy of ``image`` (``(H, W, 3)`` uint8) with ``value`` drawn as a bar code in its top rows.

    Bit ``i`` (least significant first) is cell ``i + 1`` of width ``W // 18``; white is 1.
    Survives H.264 compression; read it back with :func:`read_marker`.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ShapeError(f"draw_marker: expected (H, W, 3) uint8, got {image.shape} {image.dtype}")
    cell = _marker_cell(image.shape[1])
    out = image.copy()
    out[:cell] = 128
    for bit in range(MARKER_BITS):
        x0 = (bit + 1) * cell
        out[:cell, x0:x0 + cell] = 235 if (value >> bit) & 1 else 16
    return out


def read_marker(image: np.ndarray) -> int:
    """The value :func:`draw_marker` drew into ``image`` (after compression)."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise ShapeError(f"read_marker: expected (H, W, 3), got {image.shape}")
    cell = _marker_cell(image.shape[1])
    q = max(1, cell // 4)
    value = 0
    for bit in range(MARKER_BITS):
        x0 = (bit + 1) * cell
        patch = image[q:cell - q, x0 + q:x0 + cell - q]
        if float(patch.mean()) > 128.0:
            value |= 1 << bit
    return value


@dataclass(frozen=True)
class ReceivedCommand:
    """One datagram the emulator's command port received (after simulated loss)."""

    text: str
    received_s: float
    address: tuple[str, int]


class TelloEmulator:
    """A Tello on the loopback interface (see the module docstring).

    Parameters
    ----------
    host:
        Loopback address to bind and send to (anything else is refused).
    command_port:
        Port to bind for commands (0: a free one; read :attr:`command_port`).
    state_port, video_port:
        Where to send state and video on the client's host; None: wait for a ``port`` command.
    width, height, fps:
        Video size and rate.
    state_hz:
        State packets per second.
    battery_pct:
        Reported battery (state ``bat`` and the ``battery?`` reply).
    speed_mps_at_full_stick, yaw_dps_at_full_stick:
        How the emulated drone answers rc sticks.
    drop_rate, video_drop_rate, reply_delay_s, silent:
        Fault injection.
    refuse:
        Commands (a verb such as ``"takeoff"`` or a whole text) answered with ``error``.
    mute:
        Commands carried out but never answered (the reply is lost).
    gop_frames:
        Key-frame interval of the encoder.
    seed:
        Seeds the packet-loss draws and the texture.

    Attributes
    ----------
    received:
        Every command datagram received, in order (:class:`ReceivedCommand`).
    rc_history:
        Every well-formed ``rc`` as ``(a, b, c, d)``.
    flying, sdk_mode, video_on:
        Emulated state.
    frames_sent, state_packets_sent, replies_sent:
        Counters.
    """

    def __init__(self, *, host: str = "127.0.0.1", command_port: int = 0, state_port: int | None = None,
                 video_port: int | None = None, width: int = 320, height: int = 240, fps: float = 30.0,
                 state_hz: float = 10.0, battery_pct: int = 87, speed_mps_at_full_stick: float = 1.0,
                 yaw_dps_at_full_stick: float = 100.0, drop_rate: float = 0.0, video_drop_rate: float = 0.0,
                 reply_delay_s: float = 0.0, silent: bool = False, refuse: Collection[str] = (),
                 mute: Collection[str] = (),
                 gop_frames: int = 15, seed: int = 0) -> None:
        _check_loopback(host)
        if width < 32 or height < 32 or width % 2 or height % 2:
            raise ShapeError(f"TelloEmulator: expected an even video size of at least 32x32, got {width}x{height}")
        for name, rate in (("drop_rate", drop_rate), ("video_drop_rate", video_drop_rate)):
            if not 0.0 <= rate < 1.0:
                raise ConfigError(f"TelloEmulator: expected {name} in [0, 1), got {rate}", key=name)
        if not (fps > 0 and state_hz > 0 and reply_delay_s >= 0 and gop_frames >= 1):
            raise ConfigError("TelloEmulator: expected fps > 0, state_hz > 0, reply_delay_s >= 0, gop_frames >= 1")
        self.host = host
        self._requested_command_port = command_port
        self.state_port = state_port
        self.video_port = video_port
        self.width, self.height, self.fps = width, height, fps
        self.state_hz = state_hz
        self.battery_pct = battery_pct
        self.speed_mps_at_full_stick = speed_mps_at_full_stick
        self.yaw_dps_at_full_stick = yaw_dps_at_full_stick
        self.drop_rate = drop_rate
        self.video_drop_rate = video_drop_rate
        self.reply_delay_s = reply_delay_s
        self.silent = silent
        self.refuse = set(refuse)
        self.mute = set(mute)
        self.gop_frames = gop_frames
        self.seed = seed
        #: Fields merged into every state packet (exact values for parsing tests).
        self.state_overrides: dict[str, str] = {}

        self.received: list[ReceivedCommand] = []
        self.rc_history: list[tuple[int, int, int, int]] = []
        self.flying = False
        self.sdk_mode = False
        self.video_on = False
        self.frames_sent = 0
        self.state_packets_sent = 0
        self.replies_sent = 0
        self.client_host: str | None = None

        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._cmd_sock: socket.socket | None = None
        self._out_sock: socket.socket | None = None
        self._rng_cmd = random.Random(seed)
        self._rng_state = random.Random(seed + 1)
        self._rng_video = random.Random(seed + 2)
        self._height_cm = 0.0
        self._yaw_deg = 0.0
        self._rc = (0, 0, 0, 0)
        self._video_generation = 0
        self._state_paused = False
        self._texture: np.ndarray | None = None

    # ------------------------------------------------------------------ lifecycle

    @property
    def command_port(self) -> int:
        """The bound command port (after :meth:`start`)."""
        if self._cmd_sock is None:
            raise ConfigError("TelloEmulator: not started; call start() or use it as a context manager")
        return int(self._cmd_sock.getsockname()[1])

    @property
    def address(self) -> tuple[str, int]:
        return (self.host, self.command_port)

    def start(self) -> TelloEmulator:
        """Bind the command socket and start the command, state and video threads."""
        if self._cmd_sock is not None:
            return self
        self._cmd_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cmd_sock.bind((self.host, self._requested_command_port))
        self._out_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._out_sock.bind((self.host, 0))
        self._stop.clear()
        for target, name in ((self._command_loop, "cmd"), (self._state_loop, "state"), (self._video_loop, "video")):
            thread = threading.Thread(target=target, name=f"tello-emulator-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def close(self) -> None:
        """Stop the threads and close the sockets (idempotent)."""
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)
        self._threads = []
        for sock in (self._cmd_sock, self._out_sock):
            if sock is not None:
                sock.close()
        self._cmd_sock = self._out_sock = None

    def __enter__(self) -> TelloEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ controls for tests

    def stop_video(self) -> None:
        """Cut the video stream (as if the link dropped it); ``streamon`` or :meth:`start_video` resumes."""
        with self._lock:
            self.video_on = False

    def start_video(self) -> None:
        with self._lock:
            self.video_on = True
            self._video_generation += 1

    def pause_state(self, paused: bool = True) -> None:
        """Stop (or resume) sending state packets, as when the Wi-Fi link drops."""
        with self._lock:
            self._state_paused = paused

    def send_state_packet(self, payload: bytes) -> None:
        """Send ``payload`` to the client's state port now (for malformed-packet tests)."""
        dest = self._state_dest()
        if dest is None:
            raise ConfigError("TelloEmulator: no client state port known yet (no 'command'/'port' received)")
        assert self._out_sock is not None
        self._out_sock.sendto(payload, dest)

    @property
    def commands(self) -> list[str]:
        """The texts of every received command, in order."""
        with self._lock:
            return [c.text for c in self.received]

    @property
    def last_rc(self) -> tuple[int, int, int, int] | None:
        with self._lock:
            return self.rc_history[-1] if self.rc_history else None

    @property
    def height_cm(self) -> float:
        with self._lock:
            return self._height_cm

    def state_text(self) -> str:
        """The state packet the emulator would send now."""
        with self._lock:
            full = self.speed_mps_at_full_stick
            a, b, c, d = self._rc if self.flying else (0, 0, 0, 0)
            vgx = round(b / 100.0 * full * 10.0)
            vgy = round(a / 100.0 * full * 10.0)
            vgz = round(-c / 100.0 * full * 10.0)
            fields = {
                "pitch": "0", "roll": "0", "yaw": str(round(self._yaw_deg)),
                "vgx": str(vgx), "vgy": str(vgy), "vgz": str(vgz),
                "templ": "60", "temph": "63", "tof": str(int(self._height_cm) + 10),
                "h": str(int(round(self._height_cm))), "bat": str(int(self.battery_pct)), "baro": "123.45",
                "time": "0", "agx": "0.00", "agy": "0.00", "agz": "-1000.00",
            }
            fields.update(self.state_overrides)
        return "".join(f"{k}:{v};" for k, v in fields.items()) + "\r\n"

    # ------------------------------------------------------------------ command port

    def _handle(self, text: str) -> str | None:
        """Apply one command; the reply text, or None for commands that get none (rc)."""
        words = text.split()
        if not words:
            return "error"
        verb = words[0]
        if verb in self.refuse or text in self.refuse:
            return "error"
        with self._lock:
            if verb == "command":
                self.sdk_mode = True
                return "ok"
            if not self.sdk_mode:
                return "error Not in SDK mode"
            if verb == "rc":
                try:
                    values = tuple(int(w) for w in words[1:])
                except ValueError:
                    return None
                if len(values) == 4 and all(-100 <= v <= 100 for v in values):
                    self.rc_history.append(values)  # type: ignore[arg-type]
                    self._rc = values  # type: ignore[assignment]
                return None
            if verb == "port" and len(words) == 3:
                try:
                    state_port, video_port = int(words[1]), int(words[2])
                except ValueError:
                    return "error"
                if not (1 <= state_port <= 65535 and 1 <= video_port <= 65535):
                    return "error"
                self.state_port, self.video_port = state_port, video_port
                return "ok"
            if text == "battery?":
                return str(int(self.battery_pct))
            if text == "height?":
                return f"{int(self._height_cm)}dm"
            if text == "sdk?":
                return "30"
            if verb in KNOWN_OK and len(words) == 1:
                if verb == "takeoff":
                    self.flying = True
                    self._height_cm = float(TAKEOFF_HEIGHT_CM)
                elif verb in ("land", "emergency"):
                    self.flying = False
                    self._height_cm = 0.0
                    self._rc = (0, 0, 0, 0)
                elif verb == "streamon":
                    self.video_on = True
                    self._video_generation += 1
                elif verb == "streamoff":
                    self.video_on = False
                return "ok"
        return "error"

    def _command_loop(self) -> None:
        sock = self._cmd_sock
        assert sock is not None and self._out_sock is not None
        pending: list[tuple[float, bytes, tuple[str, int]]] = []
        while not self._stop.is_set():
            wait = POLL_S
            if pending:
                wait = max(0.0, min(wait, min(p[0] for p in pending) - time.monotonic()))
            try:
                ready = select.select([sock], [], [], wait)[0]
            except (OSError, ValueError):
                return  # socket closed under us by close()
            now = time.monotonic()
            due = [p for p in pending if p[0] <= now]
            pending = [p for p in pending if p[0] > now]
            for _, payload, address in due:
                sock.sendto(payload, address)
                with self._lock:
                    self.replies_sent += 1
            if not ready:
                continue
            try:
                data, address = sock.recvfrom(UDP_RECV_BYTES)
            except OSError:
                continue
            if self._rng_cmd.random() < self.drop_rate:
                continue  # lost on the way in
            text = data.decode("ascii", errors="replace").strip()
            with self._lock:
                self.received.append(ReceivedCommand(text, now, address))
                self.client_host = address[0]
            reply = self._handle(text)
            if reply is None or self.silent or text in self.mute or text.split(" ")[0] in self.mute:
                continue
            if self._rng_cmd.random() < self.drop_rate:
                continue  # lost on the way out
            pending.append((now + self.reply_delay_s, reply.encode("ascii"), address))

    # ------------------------------------------------------------------ state and video

    def _state_dest(self) -> tuple[str, int] | None:
        with self._lock:
            if not self.sdk_mode or self.client_host is None or self.state_port is None or self._state_paused:
                return None
            return (self.client_host, self.state_port)

    def _integrate(self, dt_s: float) -> None:
        with self._lock:
            if not self.flying:
                return
            a, b, c, d = self._rc
            self._height_cm = max(0.0, self._height_cm + c / 100.0 * self.speed_mps_at_full_stick * 100.0 * dt_s)
            self._yaw_deg = (self._yaw_deg + d / 100.0 * self.yaw_dps_at_full_stick * dt_s + 180.0) % 360.0 - 180.0

    def _state_loop(self) -> None:
        period = 1.0 / self.state_hz
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            next_s += period
            self._integrate(period)
            dest = self._state_dest()
            if dest is None or self._out_sock is None:
                continue
            if self._rng_state.random() < self.drop_rate:
                continue
            try:
                self._out_sock.sendto(self.state_text().encode("ascii"), dest)
            except OSError as exc:
                if self._stop.is_set():
                    return
                log.debug("emulator state send failed: %s", exc)
                continue
            with self._lock:
                self.state_packets_sent += 1

    def frame_image(self, n: int) -> np.ndarray:
        """Video frame ``n``: ``(H, W, 3)`` uint8 BGR texture scrolled 4 px per frame, marker ``n``."""
        if self._texture is None:
            from flowavoid.testing import textured_image

            self._texture = textured_image(self.height, 2 * self.width, seed=self.seed)
        shift = (4 * n) % (2 * self.width)
        view = np.roll(self._texture, -shift, axis=1)[:, : self.width]
        return draw_marker(np.ascontiguousarray(view), n)

    def make_encoder(self) -> Any:
        """A fresh libx264 encoder (baseline, zero latency) of the emulator's size and rate."""
        import av

        encoder = av.CodecContext.create("libx264", "w")
        encoder.width, encoder.height, encoder.pix_fmt = self.width, self.height, "yuv420p"
        rate = fractions.Fraction(self.fps).limit_denominator(1000)
        encoder.framerate = rate
        encoder.time_base = 1 / rate
        encoder.gop_size = self.gop_frames
        encoder.bit_rate = 600_000
        encoder.options = {"preset": "ultrafast", "tune": "zerolatency", "profile": "baseline"}
        return encoder

    def _video_loop(self) -> None:
        import av

        period = 1.0 / self.fps
        encoder = None
        generation = -1
        pts = 0
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            next_s = max(next_s + period, time.monotonic() - period)
            with self._lock:
                on = self.video_on and self.client_host is not None and self.video_port is not None
                dest = (self.client_host, self.video_port) if on else None
                gen = self._video_generation
            if dest is None or self._out_sock is None:
                continue
            if encoder is None or gen != generation:
                encoder, generation, pts = self.make_encoder(), gen, 0  # a fresh stream starts with SPS + IDR
            n = self.frames_sent
            picture = av.VideoFrame.from_ndarray(self.frame_image(n), format="bgr24").reformat(format="yuv420p")
            picture.pts = pts
            pts += 1
            payload = b"".join(bytes(p) for p in encoder.encode(picture))
            for offset in range(0, len(payload), UDP_VIDEO_CHUNK_BYTES):
                if self._rng_video.random() < self.video_drop_rate:
                    continue
                try:
                    self._out_sock.sendto(payload[offset:offset + UDP_VIDEO_CHUNK_BYTES], dest)  # type: ignore[arg-type]
                except OSError as exc:
                    if self._stop.is_set():
                        return
                    log.debug("emulator video send failed: %s", exc)
                    break
            with self._lock:
                self.frames_sent += 1

    def __repr__(self) -> str:
        port = self._cmd_sock.getsockname()[1] if self._cmd_sock else None
        return f"TelloEmulator({self.host}:{port}, flying={self.flying}, video_on={self.video_on})"

