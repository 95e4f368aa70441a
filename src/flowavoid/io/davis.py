"""The DAVIS video object segmentation layout (Perazzi et al., CVPR 2016; Pont-Tuset et al. 2017).

::

    <root>/JPEGImages/480p/<seq>/00000.jpg ...
    <root>/Annotations/480p/<seq>/00000.png ...

DAVIS 2016 annotations are gray PNGs, non-zero = the (single) moving object.  DAVIS 2017
annotations are palette PNGs whose indices are object ids, with 255 marking "void" pixels
(object borders) that do not count; both are read.  A frame without an annotation file is
not evaluated.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError
from flowavoid.io.base import DATASET_FORMATS, DatasetFormat, MaskDataset, MaskSequence
from flowavoid.io.util import list_files, png_is_palette, require_dir, subdirs

__all__ = ["DavisSequence", "open_davis", "DAVIS_FPS_HZ", "DAVIS_VOID_LABEL"]

DAVIS_FPS_HZ = 24.0
"""DAVIS videos are 24 frames per second."""
DAVIS_VOID_LABEL = 255
"""In palette (DAVIS 2017) annotations: pixels that are not evaluated."""


class DavisSequence(MaskSequence):
    """One DAVIS sequence: ``frame_paths`` from ``JPEGImages``, masks from ``Annotations``.

    ``mask_for(i)`` is the union of all objects, ``instances_for(i)`` the object ids (DAVIS 2016:
    the single id 1) and ``valid_for(i)`` excludes void pixels of palette annotations.
    """

    format = "davis"

    def __init__(self, name: str, frame_dir: Path, annotation_dir: Path, *, fps_hz: float = DAVIS_FPS_HZ) -> None:
        frames = list_files(frame_dir, (".jpg", ".jpeg", ".png"))
        if not frames:
            raise FormatError(f"{frame_dir}: no frames; expected %05d.jpg files")
        super().__init__(name, frames, fps_hz=fps_hz)
        self.frame_dir = frame_dir
        self.annotation_dir = annotation_dir
        stems = {p.stem: p for p in list_files(annotation_dir, (".png",))}
        self._annotations = {i: stems[f.stem] for i, f in enumerate(frames) if f.stem in stems}

    def annotation_path(self, index: int) -> Path | None:
        return self._annotations.get(index)

    @cached_property
    def palette(self) -> bool:
        """Whether the annotations are palette PNGs (object ids, DAVIS 2017 style)."""
        first = next(iter(self._annotations.values()), None)
        if first is None:
            return False
        with open(first, "rb") as fh:
            head = np.frombuffer(fh.read(32), np.uint8)
        return png_is_palette(head)

    def valid_for(self, index: int) -> np.ndarray | None:
        labels = self._evaluated_labels(index)
        return None if labels is None else self._valid_from_labels(labels)

    def _mask_from_labels(self, labels: np.ndarray) -> np.ndarray:
        if self.palette:
            return (labels > 0) & (labels != DAVIS_VOID_LABEL)
        return labels > 0

    def _instances_from_labels(self, labels: np.ndarray) -> np.ndarray:
        if self.palette:
            return np.where(labels == DAVIS_VOID_LABEL, 0, labels).astype(np.int32)
        return (labels > 0).astype(np.int32)

    def _valid_from_labels(self, labels: np.ndarray) -> np.ndarray | None:
        if self.palette:
            void = labels == DAVIS_VOID_LABEL
            return ~void if void.any() else None
        return None


def open_davis(path: str | Path, *, resolution: str = "480p", sequences: Sequence[str] | None = None,
               fps_hz: float = DAVIS_FPS_HZ) -> MaskDataset:
    """Open a DAVIS root (the folder holding ``JPEGImages/`` and ``Annotations/``).

    Parameters
    ----------
    resolution:
        The sub-folder of both: ``"480p"`` or ``"Full-Resolution"``.
    sequences:
        Only these sequences, in this order; None = every folder of ``JPEGImages/<resolution>``.

    Raises
    ------
    FormatError
        Missing folders, a requested sequence that is absent, or a sequence without an
        annotation folder.
    """
    root = require_dir(path, "DAVIS data set")
    images, annotations = root / "JPEGImages", root / "Annotations"
    for d in (images, annotations):
        if not d.is_dir():
            raise FormatError(f"{d}: missing; expected a DAVIS root with JPEGImages/ and Annotations/")
    image_root = images / resolution
    if not image_root.is_dir():
        found = [d.name for d in subdirs(images)]
        raise FormatError(f"{image_root}: missing; expected resolution folder {resolution!r}, found: "
                          f"{', '.join(found) or '(none)'}")
    available = [d.name for d in subdirs(image_root)]
    names = available if sequences is None else list(sequences)
    seqs = []
    for name in names:
        frame_dir = image_root / name
        if not frame_dir.is_dir():
            raise FormatError(f"{frame_dir}: missing; no DAVIS sequence {name!r} (found: {', '.join(available) or '(none)'})")
        annotation_dir = annotations / resolution / name
        if not annotation_dir.is_dir():
            raise FormatError(f"{annotation_dir}: missing; expected the annotations of DAVIS sequence {name!r}")
        seqs.append(DavisSequence(name, frame_dir, annotation_dir, fps_hz=fps_hz))
    return MaskDataset(root, "davis", seqs)


@DATASET_FORMATS.register("davis")
class DavisFormat(DatasetFormat):
    """DAVIS 2016/2017: ``JPEGImages/<res>/<seq>/`` + ``Annotations/<res>/<seq>/`` (masks)."""

    kind = "mask"
    signature = "JPEGImages/ + Annotations/"
    priority = 10

    @staticmethod
    def matches(path: Path) -> bool:
        return (path / "JPEGImages").is_dir() and (path / "Annotations").is_dir()

    @classmethod
    def open_masks(cls, path: str | Path, **options: Any) -> MaskDataset:
        return open_davis(path, **options)
