"""Live cameras through OpenCV's ``VideoCapture`` (V4L2, DirectShow, Media Foundation, AVFoundation)."""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
from pydantic import Field

from flowavoid.errors import SourceError
from flowavoid.frames.base import MAX_CAMERA_INDEX, SOURCES, FrameSource
from flowavoid.settings import Settings

log = logging.getLogger(__name__)

__all__ = ["CameraSource", "CAPTURE_APIS"]

#: ``api`` setting -> name of the OpenCV ``CAP_*`` constant.
CAPTURE_APIS = {
    "any": "CAP_ANY",
    "v4l2": "CAP_V4L2",
    "dshow": "CAP_DSHOW",
    "msmf": "CAP_MSMF",
    "avfoundation": "CAP_AVFOUNDATION",
    "gstreamer": "CAP_GSTREAMER",
    "ffmpeg": "CAP_FFMPEG",
}


@SOURCES.register("camera")
class CameraSource(FrameSource):
    """Frames from a camera, timestamped with :func:`time.monotonic` when each read returns.

    The device is opened when the source is built, so a missing camera fails at once. A failed
    read is reported and counted as a skipped frame; ``max_failures`` failed reads in a row end
    the stream with :class:`~flowavoid.errors.SourceError` (an unplugged camera must not look
    like a camera that sees nothing new). The device is released when iteration ends or on
    :meth:`close`; iterating again reopens it.
    """

    can_read_ahead = False  # live: frames read ahead would be stale

    class Settings(Settings):
        index: int = Field(0, ge=0, le=MAX_CAMERA_INDEX, description="Camera index (0 is the first camera).")
        width: int | None = Field(None, ge=2, description="Requested frame width in pixels; None: the camera's default.")
        height: int | None = Field(None, ge=2, description="Requested frame height in pixels; None: the camera's default.")
        fps: float | None = Field(None, gt=0, description="Requested frame rate; None: the camera's default.")
        api: Literal["any", "v4l2", "dshow", "msmf", "avfoundation", "gstreamer", "ffmpeg"] = Field(
            "any", description="OpenCV capture backend.")
        max_failures: int = Field(30, ge=1, description="Failed reads in a row after which the stream stops with SourceError.")
        max_frames: int | None = Field(None, ge=1, description="Stop after this many reads; None: until closed.")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._capture: Any = None
        self._open()

    @property
    def name(self) -> str:
        return f"camera {self.settings.index}"

    def _open(self) -> None:
        import cv2

        s = self.settings
        capture = cv2.VideoCapture(s.index, getattr(cv2, CAPTURE_APIS[s.api]))
        if not capture.isOpened():
            capture.release()
            raise SourceError(
                f"camera {s.index} could not be opened; check that it is connected and not in use "
                f"by another program (api={s.api})"
            )
        if s.width is not None:
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, s.width)
        if s.height is not None:
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, s.height)
        if s.fps is not None:
            capture.set(cv2.CAP_PROP_FPS, s.fps)
        reported = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = reported if reported > 0 else s.fps
        self._capture = capture

    def _release(self) -> None:
        capture, self._capture = self._capture, None
        if capture is not None:
            capture.release()

    def close(self) -> None:
        self._release()
        super().close()

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        if self._capture is None:
            self._open()
        capture = self._capture
        limit = self.settings.max_frames
        failures = 0
        index = 0
        try:
            while limit is None or index < limit:
                ok, image = capture.read()
                timestamp_s = time.monotonic()
                if not ok or image is None:
                    failures += 1
                    if failures >= self.settings.max_failures:
                        raise SourceError(
                            f"{self.name}: {failures} reads in a row failed; the camera stopped "
                            f"delivering frames (unplugged or in use?)"
                        )
                    yield index, timestamp_s, None, "bgr"
                else:
                    failures = 0
                    yield index, timestamp_s, image, "bgr"
                index += 1
        finally:
            self._release()
