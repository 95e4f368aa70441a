"""Writing videos with PyAV: H.264 (libx264) MP4 that plays in a browser, or MJPG AVI.

::

    with VideoWriter("out.mp4", fps=30) as writer:
        for frame in source:
            writer.write(annotate(frame.image, ...))

The file is finalised when the ``with`` block ends, also when it ends with an exception, so a
run that fails half way leaves a valid video of the frames written until then. (A process that
is killed outright cannot finalise an MP4; record to ``.mkv`` where that matters, which stays
readable up to the last whole packet.)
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

_FASTSTART_SUFFIXES = {".mp4", ".m4v", ".mov"}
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

    Notes
    -----
    4:2:0 chroma needs even dimensions: an odd width or height is padded by one replicated
    column/row, so the video reads back as :attr:`encoded_size`. MP4/MOV files are written with
    ``movflags=+faststart`` (the ``moov`` index ahead of the media data) so a browser can start
    playing before the whole file has arrived.
    """

    def __init__(self, path: str | Path, fps: float, *, codec: str = "h264", crf: int = 23,
                 pix_fmt: str = "yuv420p", preset: str = "veryfast", qscale: int = 3) -> None:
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
        self.fps = fps_value
        self.codec = CODECS[key]
        self.crf = int(crf)
        self.preset = preset
        self.qscale = int(qscale)
        self.pix_fmt = "yuvj420p" if self.codec == "mjpeg" and pix_fmt == "yuv420p" else pix_fmt
        self.frames_written = 0
        self._rate = Fraction(fps_value).limit_denominator(1001)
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

        options = {"movflags": "+faststart"} if self.path.suffix.lower() in _FASTSTART_SUFFIXES else {}
        if self.codec == "libx264":
            codec_options = {"crf": str(self.crf), "preset": self.preset}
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
            stream.codec_context.time_base = 1 / self._rate
            stream.codec_context.open()
        except (av.FFmpegError, ValueError) as exc:
            container.close()
            self.path.unlink(missing_ok=True)
            raise ConfigError(
                f"VideoWriter: cannot encode {self.codec} {width}x{height} {self.pix_fmt} into {self.path.name}: {exc}"
            ) from None
        self._container, self._stream = container, stream

    def write(self, image: np.ndarray | Frame) -> None:
        """Append one image.

        Parameters
        ----------
        image:
            ``(H, W, 3)`` uint8 BGR (or ``(H, W)`` uint8 gray, or a :class:`~flowavoid.types.Frame`).
            Every image must have the size of the first.
        """
        import av

        if self._closed:
            raise ValueError(f"VideoWriter {self.path}: write after close")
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
        frame.pts = self.frames_written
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
