"""The frame-source interface and its registry.

A source is an iterable of :class:`~flowavoid.types.Frame` and a context manager::

    with open_source("clip.mp4") as source:
        for frame in source:
            ...

Sources normalise every image to ``(H, W, 3)`` uint8 BGR at their edge, whatever the input
(grayscale, BGR, RGB, BGRA, 16-bit).  A frame that cannot be decoded is reported (logged and
counted in :attr:`FrameSource.skipped`) and skipped; a frame whose size differs from the first
raises :class:`~flowavoid.errors.FrameSizeError`.
"""

from __future__ import annotations

import logging
import queue
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FrameSizeError, ShapeError, SourceError
from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import Frame

log = logging.getLogger(__name__)

__all__ = ["FrameSource", "ReadAhead", "SOURCES", "open_source", "to_bgr", "VIDEO_SUFFIXES", "IMAGE_SUFFIXES",
           "MAX_CAMERA_INDEX"]

SOURCES: Registry[FrameSource] = Registry(
    "frame source",
    builtin_modules=("flowavoid.frames.video", "flowavoid.frames.folder", "flowavoid.frames.camera",
                     "flowavoid.frames.array", "flowavoid.frames.synthetic", "flowavoid.sim.source",
                     "flowavoid.frames.rosbag"),
)

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".h264", ".264", ".mjpg", ".mjpeg", ".ts", ".mpg", ".mpeg", ".wmv", ".flv"}
#: Largest camera index accepted (OpenCV's own limit on V4L2 is far lower).
MAX_CAMERA_INDEX = 9999
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm"}


def to_bgr(image: np.ndarray, *, channel_order: str = "bgr") -> np.ndarray:
    """Normalise an image to ``(H, W, 3)`` uint8 BGR.

    Parameters
    ----------
    image:
        ``(H, W)`` gray, ``(H, W, 1)``, ``(H, W, 3)`` or ``(H, W, 4)``; uint8, uint16 (scaled
        down by 257) or float in ``[0, 1]``.
    channel_order:
        ``"bgr"`` or ``"rgb"``: the order of a 3/4-channel input.
    """
    import cv2

    if not isinstance(image, np.ndarray):
        raise ShapeError(f"image: expected a numpy array, got {type(image).__name__}")
    if channel_order not in ("bgr", "rgb"):
        raise ShapeError(f"channel_order: expected 'bgr' or 'rgb', got {channel_order!r}")
    img = image
    if img.dtype == np.uint16:
        img = (img // 257).astype(np.uint8)
    elif img.dtype in (np.float32, np.float64):
        if img.size and (np.nanmin(img) < 0.0 or np.nanmax(img) > 1.0):
            raise ShapeError("image: float images must lie in [0, 1]")
        img = np.clip(np.nan_to_num(img) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    elif img.dtype == bool:
        img = img.astype(np.uint8) * 255
    elif img.dtype != np.uint8:
        raise ShapeError(f"image: expected uint8, uint16 or float dtype, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise ShapeError(f"image: expected (H, W), (H, W, 3) or (H, W, 4), got shape {image.shape}")
    if img.shape[2] == 4:
        code = cv2.COLOR_BGRA2BGR if channel_order == "bgr" else cv2.COLOR_RGBA2BGR
        return cv2.cvtColor(img, code)
    if channel_order == "rgb":
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    return np.ascontiguousarray(img)


class FrameSource(Configurable, ABC):
    """Base class of every frame source.

    Subclasses implement :meth:`_frames` (yield raw images with timestamps); the base class
    normalises them, numbers them, enforces a constant size and counts skipped frames.
    """

    #: Frames per second reported by the container or device (None when unknown).
    fps: float | None = None
    #: Whether a background thread may read this source's frames ahead of the pipeline
    #: (:class:`ReadAhead`): not a live one (a camera, a stream: frames read ahead are stale
    #: frames) nor one that keeps side data of the newest frame it gave (the simulator's truth).
    can_read_ahead: bool = True

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self.skipped = 0
        self.skipped_indices: list[int] = []
        self.delivered = 0
        self._size: tuple[int, int] | None = None
        self._closed = False

    @property
    def name(self) -> str:
        """Human-readable description of where frames come from."""
        return type(self).__name__

    @property
    def size(self) -> tuple[int, int] | None:
        """``(width, height)`` of the frames, once known."""
        return self._size

    @abstractmethod
    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        """Yield ``(index, timestamp_s, image_or_None, channel_order)``.

        ``image`` None means the frame at ``index`` could not be decoded; the base class reports
        and skips it.
        """

    def __iter__(self) -> Iterator[Frame]:
        if self._closed:
            raise SourceError(f"{self.name}: the source is closed")
        for index, timestamp_s, image, order in self._frames():
            if image is None:
                self.report_skip(index, "could not be decoded")
                continue
            bgr = to_bgr(image, channel_order=order)
            size = (bgr.shape[1], bgr.shape[0])
            if self._size is None:
                self._size = size
            elif size != self._size:
                raise FrameSizeError(
                    f"{self.name}: frame {index} is {size[0]}x{size[1]} but earlier frames are "
                    f"{self._size[0]}x{self._size[1]}; resize the input to one size"
                )
            self.delivered += 1
            yield Frame(bgr, float(timestamp_s), int(index))
        if self.delivered == 0:
            raise SourceError(f"{self.name}: no frame could be decoded; check that the input is a valid video or image set")

    def report_skip(self, index: int, why: str) -> None:
        self.skipped += 1
        self.skipped_indices.append(index)
        log.warning("%s: skipped frame %d (%s)", self.name, index, why)

    def close(self) -> None:
        self._closed = True

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ReadAhead:
    """The frames of ``frames`` read by a background thread, up to ``depth`` ahead of the consumer.

    A recording's decoding (PyAV and OpenCV release the GIL while they decode) then overlaps
    the pipeline's work on another core; the frames and their order are the source's own.  Not
    for sources whose :attr:`FrameSource.can_read_ahead` is False: frames read ahead of a
    real-time stream are stale frames.  An exception in the reader is raised in the consumer where the frame it
    failed on would have come; :meth:`close` (or leaving a ``with`` block) stops the reader.

    >>> with ReadAhead(range(5), depth=2) as frames:
    ...     list(frames)
    [0, 1, 2, 3, 4]
    """

    _END = object()

    def __init__(self, frames: Iterable[Any], depth: int = 2) -> None:
        if depth < 1:
            raise ValueError(f"ReadAhead: expected depth >= 1, got {depth}")
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._done = False
        self._thread = threading.Thread(target=self._read, args=(frames,), name="flowavoid-read-ahead", daemon=True)
        self._thread.start()

    def _read(self, frames: Iterable[Any]) -> None:
        try:
            for item in frames:
                if not self._put(item):
                    return
            self._put(self._END)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer, raised there
            self._put(_Failure(exc))

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._queue.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def __iter__(self) -> Iterator[Any]:
        while not self._done:
            item = self._queue.get()
            if item is self._END or isinstance(item, _Failure):
                self._done = True  # the reader has stopped: a second pass must not wait on it
                if isinstance(item, _Failure):
                    raise item.exc
                return
            yield item

    def close(self) -> None:
        """Stop the reader (frames it read but nobody took are dropped)."""
        self._stop.set()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> ReadAhead:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Failure:
    """An exception raised in :class:`ReadAhead`'s reader, on its way to the consumer."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


def open_source(spec: str | int | Path, **options: Any) -> FrameSource:
    """Open a frame source from a command-line style specification.

    * an integer (or a string of digits) -> camera index;
    * ``"demo"`` -> the built-in synthetic scene;
    * a ROS 2 bag folder (with ``metadata.yaml``), a ROS 1 ``.bag`` or an ``.mcap`` file -> ROS bag;
    * a directory -> image folder (sorted by name);
    * a file with a video suffix (or any other file) -> video file via PyAV;
    * ``"sim:SCENARIO"`` -> a simulated flight (needs the simulator).
    """
    if isinstance(spec, int) or (isinstance(spec, str) and spec.isdigit()):
        if isinstance(spec, str) and len(spec) > len(str(MAX_CAMERA_INDEX)):
            raise SourceError(f"camera index {spec[:20]}...: expected 0 to {MAX_CAMERA_INDEX}")
        index = int(spec)
        if not 0 <= index <= MAX_CAMERA_INDEX:
            raise SourceError(f"camera index {index}: expected 0 to {MAX_CAMERA_INDEX}")
        return SOURCES.create("camera", index=index, **options)
    text = str(spec)
    if text == "demo" or text.startswith("demo:"):
        return SOURCES.create("demo", **options)
    if text.startswith("sim:") or text == "sim":
        scenario = text.split(":", 1)[1] if ":" in text else "park"
        return SOURCES.create("sim", scenario=scenario, **options)
    if "://" in text:  # a stream URL (udp://, rtsp://, http://) goes to PyAV as it is
        return SOURCES.create("video", path=text, **options)
    path = Path(text).expanduser()
    if not path.exists():
        raise SourceError(f"{text}: no such file or directory")
    if (path.is_dir() and (path / "metadata.yaml").is_file()) or (
            path.is_file() and path.suffix.lower() in (".bag", ".mcap")):
        return SOURCES.create("rosbag", path=str(path), **options)  # ROS 2 bag folder, ROS 1 bag, MCAP
    if path.is_dir():
        return SOURCES.create("folder", path=str(path), **options)
    if not path.is_file():
        # A FIFO or a device would block the open in FFmpeg, where Ctrl-C cannot reach it.
        raise SourceError(f"{text}: is a special file (FIFO, device or socket); expected a video file, "
                          "an image folder, a camera index or a stream URL")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        raise SourceError(f"{text}: is a single image; give the folder that holds the image sequence")
    return SOURCES.create("video", path=str(path), **options)
