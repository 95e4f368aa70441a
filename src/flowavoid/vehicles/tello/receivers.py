"""Background UDP receivers that keep only the newest value: Tello state packets and H.264 video.

Both are one :class:`LatestValueReceiver`: a daemon thread reads its socket, drops datagrams
from any host but the vehicle's (``expected_host``; counted in ``foreign_datagrams``), turns the
rest into a value (a state dict, a decoded frame) and keeps only the newest one with the time
its data arrived.  A consumer that reads slowly never builds up latency.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from typing import Generic, TypeVar

from flowavoid.errors import FormatError, VehicleError
from flowavoid.types import Frame
from flowavoid.vehicles.tello.protocol import (
    RECEIVER_POLL_S,
    UDP_RECV_BYTES,
    parse_tello_state,
)

log = logging.getLogger(__name__)

__all__ = ["H264UdpReceiver", "LatestValueReceiver", "TelloStateReceiver", "annexb_last_sps"]

T = TypeVar("T")
#: Datagrams read in one batch at most (bounds one iteration of a flooded receiver).
MAX_BATCH_DATAGRAMS = 4096


class LatestValueReceiver(Generic[T]):
    """A daemon thread reading one UDP socket until :meth:`close`, keeping the newest value.

    Subclasses implement :meth:`_decode` (datagram payloads -> a value, or None when they make
    none); ``batch = True`` hands it every datagram waiting at once (video), else one at a time.

    Parameters
    ----------
    sock:
        A bound UDP socket (the receiver sets its timeout; the caller closes it).
    expected_host:
        Accept datagrams only from this IP address (the vehicle's); None accepts any sender.

    Attributes
    ----------
    datagrams:
        Datagrams accepted from the expected host.
    foreign_datagrams:
        Datagrams dropped because another host sent them (spoofing, or a second drone).
    error:
        What stopped the thread, if it died (raised by :meth:`raise_if_failed`).
    """

    name = "receiver"
    batch = False

    def __init__(self, sock: socket.socket, *, expected_host: str | None = None) -> None:
        self._sock = sock
        self.expected_host = expected_host
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._value: T | None = None
        self._received_s = math.nan
        self.datagrams = 0
        self.foreign_datagrams = 0
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ thread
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

    def _run(self) -> None:
        while not self._stop.is_set():
            payloads = self._read()
            if not payloads:
                continue
            received_s = time.monotonic()
            value = self._decode(payloads, received_s)
            if value is not None:
                self._set(value, received_s)

    def _accept(self, sender: tuple[str, int]) -> bool:
        if self.expected_host is None or sender[0] == self.expected_host:
            self.datagrams += 1
            return True
        self.foreign_datagrams += 1
        level = logging.WARNING if self.foreign_datagrams == 1 else logging.DEBUG
        log.log(level, "%s: dropped a datagram from %s:%d (expected %s)", self.name, sender[0], sender[1],
                self.expected_host)
        return False

    def _read(self) -> list[bytes]:
        """The accepted payloads waiting now (after up to one poll period for the first)."""
        try:
            data, sender = self._sock.recvfrom(UDP_RECV_BYTES)
        except TimeoutError:
            return []
        payloads = [data] if self._accept(sender) else []
        total = len(data)
        while self.batch and total < self._batch_bytes() and len(payloads) < MAX_BATCH_DATAGRAMS:
            if not select.select([self._sock], [], [], 0.0)[0]:
                break
            data, sender = self._sock.recvfrom(UDP_RECV_BYTES)
            total += len(data)
            if self._accept(sender):
                payloads.append(data)
        return payloads

    def _batch_bytes(self) -> int:
        return 1 << 24

    def _decode(self, payloads: list[bytes], received_s: float) -> T | None:  # pragma: no cover - overridden
        raise NotImplementedError

    def _set(self, value: T, received_s: float) -> None:
        with self._arrived:
            self._value = value
            self._received_s = received_s
            self._arrived.notify_all()

    # ------------------------------------------------------------------ consumer side
    def latest(self) -> tuple[T | None, float]:
        """``(value, received_s)`` of the newest value (``(None, nan)`` before the first)."""
        with self._lock:
            return self._value, self._received_s

    def wait(self, timeout_s: float) -> bool:
        """Wait until at least one value has arrived; False on timeout or when the thread died."""
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while self._value is None:
                left = deadline - time.monotonic()
                if left <= 0.0 or self.error is not None:
                    return False
                self._arrived.wait(min(left, RECEIVER_POLL_S))
            return True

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


class TelloStateReceiver(LatestValueReceiver[dict[str, float]]):
    """Tello state packets, parsed; only the newest well-formed one is kept.

    A missing field means "unknown now", never an old value.  ``packets`` counts well-formed
    packets, ``malformed`` the ones ignored.
    """

    name = "tello-state"

    def __init__(self, sock: socket.socket, *, expected_host: str | None = None) -> None:
        super().__init__(sock, expected_host=expected_host)
        self.packets = 0
        self.malformed = 0

    def _decode(self, payloads: list[bytes], received_s: float) -> dict[str, float] | None:
        newest = None
        for data in payloads:
            try:
                newest = parse_tello_state(data)
            except FormatError as exc:
                self.malformed += 1
                log.debug("ignored a malformed Tello state packet: %s", exc)
                continue
            self.packets += 1
        return newest

    def latest(self) -> tuple[dict[str, float] | None, float]:
        fields, received_s = super().latest()
        return (None if fields is None else dict(fields)), received_s


def annexb_last_sps(buffer: bytes) -> int:
    """Offset of the last start code that begins an SPS NAL unit (type 7), or -1."""
    pos = len(buffer)
    while True:
        pos = buffer.rfind(b"\x00\x00\x01", 0, pos)
        if pos < 0:
            return -1
        if pos + 3 < len(buffer) and buffer[pos + 3] & 0x1F == 7:
            return pos - 1 if pos > 0 and buffer[pos - 1] == 0 else pos


class H264UdpReceiver(LatestValueReceiver[Frame]):
    """Decode a raw H.264 stream arriving as UDP datagrams; keep only the newest clean frame.

    The thread reads every datagram that is waiting, feeds them to PyAV's H.264 parser and
    decoder (``av.CodecContext.create("h264", "r")``) and converts only the last decoded picture
    of the batch to BGR, so a slow consumer never builds up latency: older frames are dropped.
    When more than ``max_backlog_bytes`` are waiting at once (the decoder fell behind), the
    backlog before the newest SPS (the start of a key frame) is discarded.

    Only clean pictures count as frames: a picture the decoder marks corrupt (errors concealed)
    is dropped and counted, and so is every picture after a corrupt one or a decode error until
    the next key frame (its references are broken), so corrupt slices can never make the video
    look fresh.

    Attributes
    ----------
    frames_decoded:
        Clean pictures decoded so far; ``Frame.index`` of the newest frame equals it minus one.
    corrupt_frames:
        Pictures dropped as corrupt (or decoded from broken references).
    decode_errors:
        Packets the decoder rejected (normal before the first key frame and after loss).
    bytes_received, bytes_discarded:
        Stream bytes read, and dropped by the backlog rule.
    """

    name = "tello-video"
    batch = True

    def __init__(self, sock: socket.socket, *, max_backlog_bytes: int = 2_000_000,
                 expected_host: str | None = None) -> None:
        super().__init__(sock, expected_host=expected_host)
        self.max_backlog_bytes = max_backlog_bytes
        self.frames_decoded = 0
        self.corrupt_frames = 0
        self.decode_errors = 0
        self.bytes_received = 0
        self.bytes_discarded = 0
        self._codec = None
        self._broken = False  # a corrupt picture or an error: wait for a key frame

    def _batch_bytes(self) -> int:
        return 4 * self.max_backlog_bytes

    def _decode(self, payloads: list[bytes], received_s: float) -> Frame | None:
        import av

        if self._codec is None:
            self._codec = av.CodecContext.create("h264", "r")
        data = b"".join(payloads)
        self.bytes_received += len(data)
        if len(data) > self.max_backlog_bytes:
            cut = annexb_last_sps(data)
            if cut > 0:
                self.bytes_discarded += cut
                log.warning("video decoder behind by %d bytes; skipping to the newest key frame", cut)
                data = data[cut:]
        try:
            packets = self._codec.parse(data)
        except av.FFmpegError as exc:
            self._decode_failed(exc)
            return None
        newest = None
        for packet in packets:
            try:
                pictures = self._codec.decode(packet)
            except av.FFmpegError as exc:
                self._decode_failed(exc)
                continue
            for picture in pictures:
                if self._clean(picture):
                    self.frames_decoded += 1
                    newest = picture
        if newest is None:
            return None
        return Frame(newest.to_ndarray(format="bgr24"), received_s, self.frames_decoded - 1)

    def _decode_failed(self, exc: BaseException) -> None:
        self.decode_errors += 1
        self._broken = self._broken or self.frames_decoded > 0
        log.debug("H.264 decode error: %s", exc)

    def _clean(self, picture: object) -> bool:
        if getattr(picture, "is_corrupt", False):
            self.corrupt_frames += 1
            self._broken = True
            return False
        if self._broken and not getattr(picture, "key_frame", False):
            self.corrupt_frames += 1
            return False
        self._broken = False
        return True
