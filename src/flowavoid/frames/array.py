"""Frames held in memory: a list of arrays, or any iterable (a generator) that yields them.

::

    source = ArraySource([img0, img1, img2], fps=10, channel_order="rgb")

The images are a constructor argument, not a setting (settings are plain validated values), so
build this source directly rather than through ``SOURCES.create``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from typing import Any, Literal

import numpy as np
from pydantic import Field

from flowavoid.errors import ConfigError, ShapeError, SourceError
from flowavoid.frames.base import SOURCES, FrameSource
from flowavoid.settings import Settings

__all__ = ["ArraySource"]


@SOURCES.register("array")
class ArraySource(FrameSource):
    """Frames from in-memory images.

    Parameters
    ----------
    images:
        A sequence or iterable of images: ``(H, W)`` gray, ``(H, W, 1)``, ``(H, W, 3)`` or
        ``(H, W, 4)``; uint8, uint16 or float in ``[0, 1]`` (see
        :func:`~flowavoid.frames.base.to_bgr`). A ``None`` item stands for a lost frame: it is
        reported and skipped, keeping its index.
    settings, **overrides:
        ``fps`` and ``channel_order`` (see :class:`ArraySource.Settings`).
    timestamps_s:
        Optional capture time of each image in seconds, strictly increasing; default
        ``index / fps``.

    Notes
    -----
    Every delivered frame holds a copy, so the pipeline never writes into the caller's arrays.
    A sequence can be iterated any number of times; an iterator (a generator) once.
    """

    class Settings(Settings):
        fps: float = Field(30.0, gt=0, description="Frame rate; timestamps are index / fps unless given.")
        channel_order: Literal["bgr", "rgb"] = Field("bgr", description="Channel order of 3/4-channel images.")

    def __init__(self, images: Iterable[np.ndarray | None], settings: Any = None, *,
                 timestamps_s: Sequence[float] | np.ndarray | None = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        if isinstance(images, np.ndarray):
            if images.ndim < 3:
                raise ShapeError(f"ArraySource images: expected a sequence of images or an (N, H, W[, C]) stack, got an array of shape {images.shape}")
        elif not isinstance(images, Iterable) or isinstance(images, (str, bytes)):
            raise ShapeError(f"ArraySource images: expected a sequence or iterable of arrays, got {type(images).__name__}")
        self.images = images
        self._one_pass = isinstance(images, Iterator)
        self._used = False
        self.fps = float(self.settings.fps)
        self.timestamps_s: np.ndarray | None = None
        if timestamps_s is not None:
            ts = np.asarray(timestamps_s, dtype=np.float64)
            if ts.ndim != 1:
                raise ConfigError(f"ArraySource timestamps_s: expected a 1-D sequence, got shape {ts.shape}")
            if not np.all(np.isfinite(ts)):
                raise ConfigError("ArraySource timestamps_s: expected finite numbers, got inf or nan")
            if ts.size > 1 and not np.all(np.diff(ts) > 0):
                raise ConfigError("ArraySource timestamps_s: expected strictly increasing times")
            if isinstance(images, (Sequence, np.ndarray)) and len(images) != ts.size:
                raise ConfigError(f"ArraySource timestamps_s: expected {len(images)} times (one per image), got {ts.size}")
            self.timestamps_s = ts

    @property
    def name(self) -> str:
        count = f"{len(self.images)} " if isinstance(self.images, (Sequence, np.ndarray)) else ""
        return f"array of {count}images"

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        if self._one_pass and self._used:
            raise SourceError(f"{self.name}: built from an iterator, which can be read only once; pass a list to iterate again")
        self._used = True
        order = self.settings.channel_order
        ts = self.timestamps_s
        for index, image in enumerate(self.images):
            if ts is not None:
                if index >= ts.size:
                    raise ConfigError(f"ArraySource timestamps_s: {ts.size} times given but there are more images")
                timestamp_s = float(ts[index])
            else:
                timestamp_s = index / self.fps
            if image is None:
                yield index, timestamp_s, None, order
                continue
            if not isinstance(image, np.ndarray):
                raise ShapeError(f"ArraySource image {index}: expected a numpy array, got {type(image).__name__}")
            if order == "bgr" and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3:
                # to_bgr hands such an image back as is: copy so frames never alias caller data.
                image = np.array(image, copy=True)
            yield index, timestamp_s, image, order
