"""Image sequences: every image file of a folder, in natural name order (``2.png`` before ``10.png``)."""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from flowavoid.errors import FormatError, SourceError
from flowavoid.frames.base import IMAGE_SUFFIXES, SOURCES, FrameSource
from flowavoid.settings import Settings

log = logging.getLogger(__name__)

__all__ = ["FolderSource", "natural_key", "list_images"]

_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> tuple[Any, ...]:
    """Sort key that orders runs of digits by value: ``frame2`` before ``frame10``.

    Splitting on digit runs alternates text and number, so keys of any two names compare
    position by position like with like. The name itself breaks ties (``01`` vs ``1``).
    """
    parts = _DIGITS.split(name.casefold())
    return (tuple(int(p) if i % 2 else p for i, p in enumerate(parts)), name)


def list_images(folder: str | Path) -> list[Path]:
    """The image files directly inside ``folder`` (suffixes in ``IMAGE_SUFFIXES``), naturally sorted.

    Hidden files (names starting with ``.``, such as macOS ``._`` resource forks) are left out.
    """
    root = Path(folder)
    files = [p for p in root.iterdir()
             if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()]
    return sorted(files, key=lambda p: natural_key(p.name))


def _read_image(path: Path) -> np.ndarray | None:
    """The image at ``path`` as stored (gray, BGR, BGRA, 16-bit), or None if it cannot be decoded.

    The size declared in the header is checked before decoding (a small file declaring
    20000 x 20000 pixels is refused, not decoded), and only regular files are read.
    """
    import cv2

    from flowavoid.io.util import check_image_header, read_bytes

    try:
        # read bytes ourselves: cv2.imread mangles non-ASCII paths on Windows
        data = read_bytes(path)
        check_image_header(path, data)
    except FormatError as exc:
        log.warning("%s", exc)
        return None
    if data.size == 0:
        return None
    try:
        return cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        log.debug("cannot decode %s: %s", path, exc)
        return None


@SOURCES.register("folder")
class FolderSource(FrameSource):
    """Frames from the image files of one folder.

    Images are read with ``IMREAD_UNCHANGED`` (so 16-bit, gray and BGRA files keep their data
    until :func:`~flowavoid.frames.base.to_bgr` normalises them). An image that cannot be decoded
    is reported and skipped, keeping its index. Timestamps are ``index / fps``.
    """

    class Settings(Settings):
        path: str = Field(description="Folder holding the image sequence.")
        fps: float = Field(30.0, gt=0, description="Frame rate of the sequence; timestamps are index / fps.")
        start_frame: int = Field(0, ge=0, description="Position in the sorted file list of the first frame.")
        max_frames: int | None = Field(None, ge=1, description="Stop after this many files; None: all.")

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self.path = Path(self.settings.path).expanduser()
        if not self.path.is_dir():
            what = "no such folder" if not self.path.exists() else "not a folder"
            raise SourceError(f"cannot open {self.path}: {what}")
        try:
            self.files = list_images(self.path)
        except OSError as exc:
            raise SourceError(f"cannot open {self.path}: {exc.strerror or exc}") from None
        if not self.files:
            suffixes = ", ".join(sorted(IMAGE_SUFFIXES))
            raise SourceError(f"{self.path}: the folder holds no image files (looked for {suffixes})")
        self.fps = float(self.settings.fps)

    @property
    def name(self) -> str:
        return f"folder {self.path}"

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        first = self.settings.start_frame
        stop = len(self.files) if self.settings.max_frames is None else min(len(self.files), first + self.settings.max_frames)
        for index in range(first, stop):
            path = self.files[index]
            image = _read_image(path)
            if image is None:
                log.debug("%s: cannot decode %s", self.name, path.name)
            yield index, index / self.fps, image, "bgr"
