"""Writing videos with PyAV: H.264 (libx264) MP4 that plays in a browser, or MJPG AVI.

::

    with VideoWriter("out.mp4", fps=30) as writer:
        for frame in source:
            writer.write(annotate(frame.image, ...))

The file is finalised when the ``with`` block ends, also when it ends with an exception, so a
run that fails half way leaves a valid video of the frames written until then.  MP4 / MOV files
are written *fragmented* (``movflags=frag_keyframe+empty_moov+default_base_moof``, a key frame
every second): the index is written up front and each second of video is a self-contained
fragment, so a process killed outright (SIGKILL, power loss) still leaves a file that plays up
to the last whole second.  Browsers and FFmpeg-based players play fragmented MP4 as usual.

Timestamps: ``write(image, timestamp_s=...)`` gives each frame its real presentation time
(variable frame rate, 1/90000 s resolution), so a replay reproduces the source's time base;
without timestamps frames are spaced ``1 / fps`` apart.
"""

from __future__ import annotations

import logging
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError, ShapeError
from flowavoid.types import Frame

log = logging.getLogger(__name__)

__all__ = ["VideoWriter", "CODECS"]

#: Codec names accepted by :class:`VideoWriter`, mapped to the FFmpeg encoder.
CODECS = {"h264": "libx264", "libx264": "libx264", "avc": "libx264", "mjpeg": "mjpeg", "mjpg": "mjpeg"}

_MP4_SUFFIXES = {".mp4", ".m4v", ".mov"}
#: MPEG's 90 kHz clock: presentation times are written in these ticks.
TIME_BASE = Fraction(1, 90000)
_FRAGMENT_FLAGS = "frag_keyframe+empty_moov+default_base_moof"
_MAX_FPS = 1000.0
_MAX_CRF = 51
_MJPEG_QSCALE_RANGE = (2, 31)


class VideoWriter:
    """Encode BGR images into a video file.

    Parameters
    ----------
    path:
        Output file; its suffix picks the container (``.mp4``, ``.mkv``, ``.mov``, ``.avi``).
        The folder must exist.
    fps:
        Frames per second (may be fractional, e.g. 29.97).
    codec:
        ``"h264"`` (libx264) or ``"mjpeg"`` (each frame an independent JPEG; use it with ``.avi``).
    crf:
        H.264 constant rate factor, 0 (lossless) to 51 (worst); 23 is x264's default.
    pix_fmt:
        Pixel format of the encoded stream. ``"yuv420p"`` is what browsers play; with MJPG it
        is written as the full-range ``"yuvj420p"`` that JPEG uses.
    preset:
        x264 speed/size trade-off; ``"veryfast"`` keeps encoding cheap on a small CPU.
    qscale:
        MJPG quantiser, 2 (best) to 31 (worst).
    fragmented:
        MP4 / MOV only: write a fragmented file that stays playable when the writer is killed
        (default).  False writes a classic ``+faststart`` file, whose index is only written by
        :meth:`close` (a killed writer leaves an unplayable file).
    keyframe_interval_s:
        Seconds between H.264 key frames (each starts a fragment): the most a killed writer
        can lose.

    Notes
    -----
    4:2:0 chroma needs even dimensions: an odd width or height is padded by one replicated
    column/row, so the video reads back as :attr:`encoded_size`.
    """

    def __init__(self, path: str | Path, fps: float, *, codec: str = "h264", crf: int = 23,
                 pix_fmt: str = "yuv420p", preset: str = "veryfast", qscale: int = 3, fragmented: bool = True,
                 keyframe_interval_s: float = 1.0) -> None:
        self.path = Path(path).expanduser()
        if not self.path.parent.is_dir():
            raise ConfigError(f"VideoWriter path: expected an existing folder, got {str(self.path.parent)!r}")
        if self.path.is_dir():
            raise ConfigError(f"VideoWriter path: expected a file name, got the folder {str(self.path)!r}")
        try:
            fps_value = float(fps)
        except (TypeError, ValueError):
            raise ConfigError(f"VideoWriter fps: expected a number, got {fps!r}") from None
        if not (0.0 < fps_value <= _MAX_FPS):
            raise ConfigError(f"VideoWriter fps: expected 0 < fps <= {_MAX_FPS:g}, got {fps!r}")
        key = str(codec).lower()
        if key not in CODECS:
            raise ConfigError(f"VideoWriter codec: expected one of {sorted(CODECS)}, got {codec!r}")
        if not (isinstance(crf, (int, np.integer)) and 0 <= crf <= _MAX_CRF):
            raise ConfigError(f"VideoWriter crf: expected an integer in [0, {_MAX_CRF}], got {crf!r}")
        lo, hi = _MJPEG_QSCALE_RANGE
        if not (isinstance(qscale, (int, np.integer)) and lo <= qscale <= hi):
            raise ConfigError(f"VideoWriter qscale: expected an integer in [{lo}, {hi}], got {qscale!r}")
        if not (isinstance(keyframe_interval_s, (int, float)) and 0 < keyframe_interval_s <= 60):
            raise ConfigError(f"VideoWriter keyframe_interval_s: expected 0 < seconds <= 60, got {keyframe_interval_s!r}")
        self.fps = fps_value
        self._rate = Fraction(fps_value).limit_denominator(1001)
        self.fragmented = bool(fragmented) and self.path.suffix.lower() in _MP4_SUFFIXES
        self.keyframe_interval_s = float(keyframe_interval_s)
        # AVI has no per-frame times (its rate is the time base): there, times round to frames
        self._time_base = 1 / self._rate if self.path.suffix.lower() == ".avi" else TIME_BASE
        self._first_ts: float | None = None
        self._last_pts = -1
        self.codec = CODECS[key]
        self.crf = int(crf)
        self.preset = preset
        self.qscale = int(qscale)
        self.pix_fmt = "yuvj420p" if self.codec == "mjpeg" and pix_fmt == "yuv420p" else pix_fmt
        self.frames_written = 0
        self._size: tuple[int, int] | None = None
        self._container: Any = None
        self._stream: Any = None
        self._closed = False

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width, height)`` of the images written, once the first one came."""
        return self._size

    @property
    def encoded_size(self) -> tuple[int, int] | None:
        """``(width, height)`` in the file: :attr:`size` rounded up to even numbers."""
        if self._size is None:
            return None
        return (self._size[0] + self._size[0] % 2, self._size[1] + self._size[1] % 2)

    def _open(self, width: int, height: int) -> None:
        import av

        options = {}
        if self.path.suffix.lower() in _MP4_SUFFIXES:
            options["movflags"] = _FRAGMENT_FLAGS if self.fragmented else "+faststart"
        if self.fragmented or self.path.suffix.lower() == ".mkv":
            # hand each packet to the OS at once: a killed process loses nothing FFmpeg had muxed
            options["flush_packets"] = "1"
        if self.codec == "libx264":
            gop = max(1, int(round(self.fps * self.keyframe_interval_s)))
            # no B-frames: presentation order is decode order, so a fragmented file starts at time 0
            codec_options = {"crf": str(self.crf), "preset": self.preset, "g": str(gop), "bf": "0",
                             "keyint_min": str(min(gop, 25))}
        else:
            codec_options = {"qmin": str(self.qscale), "qmax": str(self.qscale)}
        try:
            container = av.open(str(self.path), mode="w", options=options)
        except (av.FFmpegError, OSError, ValueError) as exc:
            # ValueError: FFmpeg knows no container for the suffix.
            raise ConfigError(f"VideoWriter: cannot write {self.path}: {getattr(exc, 'strerror', None) or exc}") from None
        try:
            stream = container.add_stream(self.codec, rate=self._rate, options=codec_options)
            stream.width, stream.height = width, height
            stream.pix_fmt = self.pix_fmt
            stream.time_base = self._time_base
            stream.codec_context.time_base = self._time_base
            stream.codec_context.framerate = self._rate
            stream.codec_context.open()
        except (av.FFmpegError, ValueError) as exc:
            container.close()
            self.path.unlink(missing_ok=True)
            raise ConfigError(
                f"VideoWriter: cannot encode {self.codec} {width}x{height} {self.pix_fmt} into {self.path.name}: {exc}"
            ) from None
        self._container, self._stream = container, stream

    def _next_pts(self, timestamp_s: float | None) -> int:
        """Ticks of :data:`TIME_BASE` since the first frame; strictly increasing."""
        period = max(1, int(round(1.0 / (self.fps * self._time_base))))
        if timestamp_s is None:
            pts = self._last_pts + period
        else:
            ts = float(timestamp_s)
            if not np.isfinite(ts):
                raise ShapeError(f"VideoWriter.write: expected a finite timestamp_s, got {timestamp_s!r}")
            if self._first_ts is None:
                self._first_ts = ts - (self._last_pts + period) * float(self._time_base) if self._last_pts >= 0 else ts
            pts = int(round((ts - self._first_ts) / float(self._time_base)))
            if pts <= self._last_pts:  # a source without real times repeats them: fall back to 1 / fps
                log.debug("VideoWriter %s: timestamp %.6f s not after the previous frame; 1 / fps later", self.path, ts)
                pts = self._last_pts + period
                self._first_ts = ts - pts * float(self._time_base)
        self._last_pts = pts
        return pts

    def write(self, image: np.ndarray | Frame, timestamp_s: float | None = None) -> None:
        """Append one image.

        Parameters
        ----------
        image:
            ``(H, W, 3)`` uint8 BGR (or ``(H, W)`` uint8 gray, or a :class:`~flowavoid.types.Frame`).
            Every image must have the size of the first.
        timestamp_s:
            The frame's capture time in seconds (any origin: the first one written is time 0).
            None: a :class:`~flowavoid.types.Frame`'s own ``timestamp_s`` when a Frame is given,
            else ``1 / fps`` after the previous frame.  A time that does not increase (a source
            without real times) is written ``1 / fps`` after the previous frame, and later
            times count from there.
        """
        import av

        if self._closed:
            raise ValueError(f"VideoWriter {self.path}: write after close")
        if timestamp_s is None and isinstance(image, Frame):
            timestamp_s = image.timestamp_s
        img = image.image if isinstance(image, Frame) else image
        if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or not (
            img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)
        ):
            got = f"{img.dtype} array of shape {img.shape}" if isinstance(img, np.ndarray) else type(img).__name__
            raise ShapeError(f"VideoWriter.write: expected an (H, W, 3) uint8 BGR image, got {got}")
        if img.shape[0] < 2 or img.shape[1] < 2:
            raise ShapeError(f"VideoWriter.write: expected at least 2x2 pixels, got {img.shape[1]}x{img.shape[0]}")
        size = (int(img.shape[1]), int(img.shape[0]))
        if self._size is None:
            self._open(size[0] + size[0] % 2, size[1] + size[1] % 2)
            self._size = size
        elif size != self._size:
            raise ShapeError(
                f"VideoWriter.write: expected {self._size[0]}x{self._size[1]} like the first frame, "
                f"got {size[0]}x{size[1]}"
            )
        if img.ndim == 2:
            import cv2

            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        pad_w, pad_h = size[0] % 2, size[1] % 2
        if pad_w or pad_h:
            img = np.pad(img, ((0, pad_h), (0, pad_w), (0, 0)), mode="edge")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="bgr24")
        frame.pts = self._next_pts(timestamp_s)
        frame.time_base = self._time_base
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames_written += 1

    def close(self) -> None:
        """Flush the encoder and finalise the file. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        container, self._container = self._container, None
        if container is None:
            log.warning("VideoWriter %s: no frame was written, so no file was created", self.path)
            return
        try:
            for packet in self._stream.encode(None):
                container.mux(packet)
        finally:
            container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"VideoWriter({str(self.path)!r}, fps={self.fps:g}, codec={self.codec!r}, frames={self.frames_written})"
