"""Links to a Tello: the :class:`TelloLink` protocol the vehicle needs, and the SDK spoken over UDP.

The UDP link binds its three sockets to the interface that routes to the Tello (``local_host =
"auto"``), and its receivers accept datagrams only from the Tello's address.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import deque
from typing import Any, Protocol

from flowavoid.errors import VehicleError, VehicleTimeoutError
from flowavoid.types import Frame
from flowavoid.vehicles.tello.protocol import (
    DRAIN_MAX_DATAGRAMS,
    SENT_HISTORY,
    TELLO_STATE_PORT,
    TELLO_VIDEO_PORT,
    UDP_RECV_BYTES,
    VIDEO_SOCKET_BUFFER_BYTES,
    format_rc,
)
from flowavoid.vehicles.tello.receivers import H264UdpReceiver, TelloStateReceiver

log = logging.getLogger(__name__)

__all__ = ["TelloLink", "UdpLink", "route_interface"]


def route_interface(host_ip: str) -> str:
    """The local IP address of the interface that routes to ``host_ip`` (sends nothing).

    Raises
    ------
    VehicleError
        When no interface routes there (not on the Tello's Wi-Fi, for example).
    """
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.connect((host_ip, 9))  # a UDP connect only picks the route
        return str(probe.getsockname()[0])
    except OSError as exc:
        raise VehicleError(f"Tello: no network route to {host_ip} ({exc.strerror or exc}); "
                           f"is this computer on the Tello's Wi-Fi?") from exc
    finally:
        probe.close()


class TelloLink(Protocol):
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


class UdpLink:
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
        self._local_host = settings.local_host

    # ---------------------------------------------------------------- sockets

    def _bind(self, port: int, *, rcvbuf: int | None = None) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if rcvbuf:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            sock.bind((self._local_host, port))
        except OSError as exc:
            sock.close()
            raise VehicleError(f"Tello: cannot bind UDP {self._local_host}:{port} ({exc}); "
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
            self._local_host = route_interface(self._peer[0]) if s.local_host == "auto" else s.local_host
            self._cmd = self._bind(s.local_command_port)
            self._state_sock = self._bind(s.state_port)
            if s.video:
                self._video_sock = self._bind(s.video_port, rcvbuf=VIDEO_SOCKET_BUFFER_BYTES)
        try:
            self.command("command")
        except VehicleTimeoutError as exc:
            raise VehicleTimeoutError(f"{exc}: no reply from the drone; is it switched on and this computer on its "
                                      f"Wi-Fi (TELLO-XXXXXX)?") from exc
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
            self.state_rx = TelloStateReceiver(self._state_sock, expected_host=self._peer[0])
            self.state_rx.start()
        if not self.state_rx.wait(s.state_timeout_s):
            self.state_rx.raise_if_failed()
            raise VehicleTimeoutError(f"Tello: no state packet on UDP port {self.state_port} within "
                                      f"{s.state_timeout_s} s; check the firewall and the Wi-Fi link")

    def start_video(self) -> None:
        self.command("streamon")
        if self.video_rx is None:
            assert self._video_sock is not None
            self.video_rx = H264UdpReceiver(self._video_sock, max_backlog_bytes=self.s.max_video_backlog_bytes,
                                            expected_host=self._peer[0])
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
            self._send(format_rc(values))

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
            out.update(state_packets=self.state_rx.packets, malformed_state_packets=self.state_rx.malformed,
                       foreign_state_datagrams=self.state_rx.foreign_datagrams)
        if self.video_rx:
            out.update(frames_decoded=self.video_rx.frames_decoded, decode_errors=self.video_rx.decode_errors,
                       corrupt_frames=self.video_rx.corrupt_frames, video_bytes=self.video_rx.bytes_received,
                       foreign_video_datagrams=self.video_rx.foreign_datagrams)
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

