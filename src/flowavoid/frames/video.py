"""Video files decoded with PyAV (FFmpeg): any container and codec FFmpeg reads.

::

    with SOURCES.create("video", path="clip.mp4") as source:
        for frame in source:
            ...

A packet the decoder rejects (or a frame FFmpeg marks corrupt) is reported and skipped; decoding
goes on with the next packet, so one damaged frame of an MJPG stream costs that frame, and one of
an H.264 stream that frame and those predicted from it (until the next keyframe), not the rest of
the flight. Concealed frames carry garbage motion, so they are skipped unless ``keep_corrupt``.
"""

from __future__ import annotations

import logging
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from flowavoid.errors import SourceError
from flowavoid.frames.base import SOURCES, FrameSource
from flowavoid.io.util import MAX_IMAGE_PIXELS
from flowavoid.settings import Settings

log = logging.getLogger(__name__)

__all__ = ["VideoSource", "DEFAULT_FPS"]

#: Length of one round of waiting for a stream to open (Ctrl-C is seen between rounds).
OPEN_ROUND_S = 0.5
#: Frame rate assumed when neither the container nor the settings give one.
DEFAULT_FPS = 30.0


def _reason(exc: BaseException) -> str:
    """One line saying why FFmpeg (or the OS) refused, without the file name it repeats."""
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return " ".join(str(text).split())


class _SeenInterrupt:
    """While active (main thread only), remember a SIGINT and pass it on to the previous handler."""

    def __init__(self) -> None:
        self.hit = False
        self._previous: Any = None

    def _handle(self, signum: int, frame: Any) -> None:
        self.hit = True
        if callable(self._previous):
            self._previous(signum, frame)

    def __enter__(self) -> _SeenInterrupt:
        try:
            self._previous = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread: signals go elsewhere
            self._previous = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


@SOURCES.register("video")
class VideoSource(FrameSource):
    """Frames of a video file, decoded with PyAV.

    Frames come out as ``(H, W, 3)`` uint8 BGR with ``timestamp_s`` from the frame's
    presentation time (``pts * time_base``; ``index / fps`` when the container gives none) and
    ``index`` counting every frame position of the stream, decoded or skipped.

    The file is opened (and checked to hold a video stream) when the source is built, so a
    missing or unreadable file fails at once with :class:`~flowavoid.errors.SourceError`. The
    container is released when iteration ends or :meth:`close` is called; iterating again
    reopens it and starts over.
    """

    class Settings(Settings):
        path: str = Field(description="Video file to decode (any container/codec FFmpeg reads), or a stream URL (udp://, rtsp://, http://).")
        start_frame: int = Field(0, ge=0, description="Frames to decode and drop before the first delivered one.")
        max_frames: int | None = Field(None, ge=1, description="Stop after this many frame positions (decoded or skipped); None: the whole file.")
        threads: int = Field(1, ge=0, le=64, description="Decoder threads; 1 keeps latency and CPU use low, 0 lets FFmpeg choose.")
        fps: float | None = Field(None, gt=0, description="Override the stream's frame rate; timestamps then are index / fps instead of the container's. None: the stream's rate and timestamps.")
        keep_corrupt: bool = Field(False, description="Deliver frames FFmpeg decoded with concealed errors (marked corrupt) instead of skipping them.")
        options: dict[str, str] = Field(default_factory=dict, description="FFmpeg demuxer options passed to av.open, e.g. {'rtsp_transport': 'tcp'} or {'fflags': 'nobuffer'}.")
        max_consecutive_errors: int = Field(100, ge=1, description="Give up with SourceError after this many undecodable packets in a row.")
        timeout_s: float = Field(10.0, gt=0, le=3600, description="Give up with SourceError when opening or reading waits this long for data (a stream nobody sends to).")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        spec = self.settings.path
        # A URL must reach FFmpeg as written: Path() would fold its "//".
        self.path: Path | str = spec if "://" in spec else Path(spec).expanduser()
        self.can_read_ahead = not isinstance(self.path, str)  # a stream URL arrives in real time; a file does not
        self._container: Any = None
        self._stream: Any = None
        self._open()

    @property
    def name(self) -> str:
        return f"video {self.path}"

    def _open(self) -> None:
        import av

        if isinstance(self.path, Path) and self.path.is_file() and self.path.stat().st_size == 0:
            raise SourceError(f"cannot open {self.path}: the file is empty")
        try:
            container = self._open_container(av)
        except (av.FFmpegError, OSError) as exc:
            hint = "; is it a video file?" if isinstance(exc, av.error.InvalidDataError) else ""
            raise SourceError(f"cannot open {self.path}: {_reason(exc)}{hint}") from None
        if not container.streams.video:
            kinds = sorted({s.type for s in container.streams}) or ["none"]
            container.close()
            raise SourceError(f"cannot open {self.path}: no video stream (streams: {', '.join(kinds)})")
        stream = container.streams.video[0]
        ctx = stream.codec_context
        if ctx is None or getattr(ctx, "codec", None) is None:
            container.close()
            raise SourceError(f"cannot open {self.path}: the video stream has no decoder in this FFmpeg "
                              f"(codec {getattr(getattr(stream, 'codec', None), 'name', 'unknown')})")
        ctx.thread_count = self.settings.threads
        if self.settings.threads != 1:
            ctx.thread_type = "AUTO"
        pixels = int(ctx.width or 0) * int(ctx.height or 0)
        if pixels > MAX_IMAGE_PIXELS:
            container.close()
            raise SourceError(f"cannot open {self.path}: the stream declares {ctx.width}x{ctx.height} pixels; "
                              f"expected at most {MAX_IMAGE_PIXELS}")
        rate = stream.average_rate or stream.guessed_rate or stream.base_rate
        if self.settings.fps is not None:
            self.fps = float(self.settings.fps)
        elif rate and float(rate) > 0:
            self.fps = float(rate)
        else:
            self.fps = DEFAULT_FPS
        self._container = container
        self._stream = stream

    def length(self) -> int | None:
        """Frames the container says it holds (from its index, else duration x rate), capped by
        ``max_frames``; None when it does not say (a stream).  For progress bars: an estimate."""
        stream = self._stream
        n = int(stream.frames or 0) if stream is not None else 0
        if n <= 0 and stream is not None and stream.duration and stream.time_base:
            n = int(round(float(stream.duration * stream.time_base) * float(self.fps or DEFAULT_FPS)))
        if n <= 0:
            return None
        first = self.settings.start_frame
        n = max(0, n - int(first))
        return n if self.settings.max_frames is None else min(n, self.settings.max_frames)

    def _open_container(self, av: Any) -> Any:
        """``av.open`` bounded by ``timeout_s``; a stream URL is tried in short rounds, so that
        Ctrl-C (which FFmpeg's wait does not see) stops the wait within half a second."""
        timeout = float(self.settings.timeout_s)
        deadline = time.monotonic() + timeout
        with _SeenInterrupt() as seen:
            return self._open_rounds(av, timeout, deadline, seen)

    def _open_rounds(self, av: Any, timeout: float, deadline: float, seen: _SeenInterrupt) -> Any:
        while True:
            remaining = deadline - time.monotonic()
            attempt = min(remaining, OPEN_ROUND_S) if isinstance(self.path, str) else timeout
            attempt = max(attempt, 0.01)
            try:
                container = av.open(str(self.path), mode="r", options=dict(self.settings.options),
                                    timeout=(attempt, attempt))  # probing the stream reads too
            except av.error.ExitError:
                if seen.hit:  # PyAV ran our SIGINT handler inside FFmpeg's wait and swallowed its exception
                    raise KeyboardInterrupt from None
                if time.monotonic() >= deadline:
                    raise av.error.ExitError(0, f"no data within {timeout:g} s (timeout_s); "
                                                "is anything sending to it?") from None
                continue
            if attempt >= timeout:
                return container
            # Data flows: open again with the full read timeout (a pause may last timeout_s).
            container.close()
            return av.open(str(self.path), mode="r", options=dict(self.settings.options), timeout=(timeout, timeout))

    def _release(self) -> None:
        container, self._container, self._stream = self._container, None, None
        if container is not None:
            container.close()

    def close(self) -> None:
        self._release()
        super().close()

    def _packets(self, container: Any, stream: Any, seen: _SeenInterrupt | None, failed: Any,
                 position: Any) -> Iterator[Any]:
        """The stream's packets. Damaged container data is reported and skipped (the demuxer
        resynchronises or ends the stream); a stream silent for ``timeout_s`` ends with
        :class:`SourceError`; a Ctrl-C that FFmpeg's wait swallowed is raised again."""
        import av

        packets = container.demux(stream)
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                return
            except av.error.ExitError:
                if seen is not None and seen.hit:
                    raise KeyboardInterrupt from None
                raise SourceError(f"{self.name}: no data for {self.settings.timeout_s:g} s after frame "
                                  f"{position()} (timeout_s); the stream stopped") from None
            except av.FFmpegError as exc:
                log.warning("%s: cannot read a packet after frame %d (%s)", self.name, position(), _reason(exc))
                failed(_reason(exc))
                packets = container.demux(stream)
                continue
            if seen is not None and seen.hit:
                raise KeyboardInterrupt
            yield packet

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        import av

        if self._container is None:
            self._open()
        container, stream = self._container, self._stream
        fps = float(self.fps or DEFAULT_FPS)
        first = self.settings.start_frame
        stop = None if self.settings.max_frames is None else first + self.settings.max_frames
        # An fps override means the container's clock is not to be trusted.
        time_base = stream.time_base if self.settings.fps is None else None
        position = 0
        last_ts: float | None = None
        errors_in_row = 0

        def timestamp(pts: int | None, index: int) -> float:
            nonlocal last_ts
            ts = float(pts * time_base) if pts is not None and time_base is not None else index / fps
            # Stages downstream divide by frame intervals: keep time strictly increasing even
            # where a broken file repeats or reorders timestamps.
            if last_ts is not None and ts <= last_ts:
                ts = last_ts + 1.0 / fps
            last_ts = ts
            return ts

        def failed(why: str) -> None:
            nonlocal errors_in_row
            errors_in_row += 1
            if errors_in_row >= self.settings.max_consecutive_errors:
                raise SourceError(
                    f"{self.name}: {errors_in_row} packets in a row could not be decoded after frame "
                    f"{position} ({why}); the file is damaged from there on"
                )

        # A live stream's reads wait inside FFmpeg, whose interrupt check swallows Ctrl-C: remember it.
        seen = _SeenInterrupt().__enter__() if isinstance(self.path, str) else None
        try:
            for packet in self._packets(container, stream, seen, failed, lambda: position):  # noqa: B023 - the current position, on purpose
                if stop is not None and position >= stop:
                    break
                try:
                    decoded = packet.decode()
                except av.FFmpegError as exc:
                    if packet.size == 0:
                        # The flush packet at the end: nothing more to decode.
                        log.warning("%s: decoder failed while flushing (%s)", self.name, _reason(exc))
                        continue
                    failed(_reason(exc))
                    index, position = position, position + 1
                    if index >= first:
                        log.debug("%s: packet at frame %d rejected: %s", self.name, index, _reason(exc))
                        yield index, timestamp(packet.pts, index), None, "bgr"
                    continue
                for frame in decoded:
                    if stop is not None and position >= stop:
                        break
                    index, position = position, position + 1
                    if frame.is_corrupt and not self.settings.keep_corrupt:
                        failed("frame marked corrupt")
                        if index >= first:
                            yield index, timestamp(frame.pts, index), None, "bgr"
                        continue
                    errors_in_row = 0
                    if index < first:
                        continue
                    yield index, timestamp(frame.pts, index), frame.to_ndarray(format="bgr24"), "bgr"
        finally:
            if seen is not None:
                seen.__exit__()
            self._release()
