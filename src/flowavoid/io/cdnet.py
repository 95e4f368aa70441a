"""The CDnet 2012/2014 change-detection layout (Goyette et al. 2012; Wang et al. 2014).

One sequence per folder::

    <seq>/input/in000001.jpg ...        frames, numbered from 1
    <seq>/groundtruth/gt000001.png ...  labels: 0 static, 50 shadow, 85 outside ROI,
                                        170 unknown motion, 255 moving
    <seq>/ROI.bmp                       spatial region of interest (non-zero = evaluated)
    <seq>/temporalROI.txt               "first last": the frame numbers that are evaluated

The data set root may be one sequence, a folder of sequences, or the full release
(``<category>/<video>/``, sequences named ``category/video``).

Protocol (what :class:`~flowavoid.evaluation.metrics.CDnetScore` implements): only frames in
the temporal ROI and pixels inside ROI.bmp count; labels 85 and 170 are ignored; 50 (shadow)
counts as background; 255 is the positive class.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError
from flowavoid.io.base import DATASET_FORMATS, DEFAULT_FPS_HZ, DatasetFormat, MaskDataset, MaskSequence
from flowavoid.io.util import check_shape, list_files, read_label_image, require_dir, subdirs

__all__ = [
    "CDnetSequence",
    "open_cdnet",
    "read_temporal_roi",
    "CDNET_STATIC",
    "CDNET_SHADOW",
    "CDNET_OUTSIDE_ROI",
    "CDNET_UNKNOWN",
    "CDNET_MOVING",
    "CDNET_LABELS",
    "CDNET_IGNORED_LABELS",
]

CDNET_STATIC = 0
CDNET_SHADOW = 50
CDNET_OUTSIDE_ROI = 85
CDNET_UNKNOWN = 170
CDNET_MOVING = 255
CDNET_LABELS = (CDNET_STATIC, CDNET_SHADOW, CDNET_OUTSIDE_ROI, CDNET_UNKNOWN, CDNET_MOVING)
CDNET_IGNORED_LABELS = (CDNET_OUTSIDE_ROI, CDNET_UNKNOWN)

_INPUT_RE = re.compile(r"^in(\d+)$")


def read_temporal_roi(path: str | Path) -> tuple[int, int]:
    """``(first, last)`` evaluated frame numbers (inclusive, 1-based) from ``temporalROI.txt``.

    Raises
    ------
    FormatError
        Missing file, or content other than two integers ``first <= last``.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii", errors="replace")
    except OSError as exc:
        raise FormatError(f"{p}: cannot read ({exc.strerror or exc}); expected CDnet's temporalROI.txt") from None
    fields = text.split()
    if len(fields) != 2 or not all(f.isdigit() for f in fields):
        raise FormatError(f"{p}: expected two frame numbers 'first last', got {text.strip()[:60]!r}")
    first, last = int(fields[0]), int(fields[1])
    if first > last:
        raise FormatError(f"{p}: expected first <= last, got {first} > {last}")
    return first, last


class CDnetSequence(MaskSequence):
    """One CDnet video.

    Frame ``i`` (zero-based) is the file ``input/in%06d.jpg`` with number
    :attr:`frame_numbers` ``[i]`` (1-based in the data set).  :meth:`mask_for` gives the moving
    pixels (label 255) for frames inside the temporal ROI and None elsewhere;
    :meth:`labels_for` the raw label image of any frame with a ground-truth file;
    :meth:`valid_for` the pixels that count (inside :attr:`roi`, not labelled 85 or 170).

    Raises
    ------
    FormatError
        Missing ``input/``, ``groundtruth/``, ``ROI.bmp`` or ``temporalROI.txt``; a temporal
        ROI outside the frames; a frame of the temporal ROI without its ground-truth file.
    """

    format = "cdnet"

    def __init__(self, folder: str | Path, name: str | None = None, *, fps_hz: float = DEFAULT_FPS_HZ) -> None:
        self.folder = require_dir(folder, "CDnet sequence")
        input_dir, gt_dir = self.folder / "input", self.folder / "groundtruth"
        for d in (input_dir, gt_dir):
            if not d.is_dir():
                raise FormatError(f"{d}: missing; expected a CDnet sequence with input/ and groundtruth/")
        numbered = []
        for f in list_files(input_dir, (".jpg", ".jpeg", ".png")):
            m = _INPUT_RE.match(f.stem)
            if m is not None:
                numbered.append((int(m.group(1)), f))
        if not numbered:
            raise FormatError(f"{input_dir}: no frames; expected input/in%06d.jpg")
        numbered.sort()
        super().__init__(name or self.folder.name, [f for _, f in numbered], fps_hz=fps_hz)
        self.frame_numbers: tuple[int, ...] = tuple(n for n, _ in numbered)
        self.roi_path = self.folder / "ROI.bmp"
        if not self.roi_path.is_file():
            raise FormatError(f"{self.roi_path}: missing; expected CDnet's spatial region of interest")
        self.temporal_roi: tuple[int, int] = read_temporal_roi(self.folder / "temporalROI.txt")
        first, last = self.temporal_roi
        if first < self.frame_numbers[0] or last > self.frame_numbers[-1]:
            raise FormatError(f"{self.folder / 'temporalROI.txt'}: evaluates frames {first}..{last} but input/ holds "
                              f"frames {self.frame_numbers[0]}..{self.frame_numbers[-1]}")
        gt_names = {f.name for f in gt_dir.iterdir()}
        self._gt_paths: dict[int, Path] = {}
        for i, n in enumerate(self.frame_numbers):
            gt_name = f"gt{n:06d}.png"
            if gt_name in gt_names:
                self._gt_paths[i] = gt_dir / gt_name
            elif first <= n <= last:
                raise FormatError(f"{gt_dir / gt_name}: missing; frame {n} is inside the temporal ROI "
                                  f"{first}..{last} and needs ground truth")

    @cached_property
    def evaluated_indices(self) -> tuple[int, ...]:
        """Zero-based indices of the frames inside the temporal ROI."""
        first, last = self.temporal_roi
        return tuple(i for i, n in enumerate(self.frame_numbers) if first <= n <= last)

    def frame_number(self, index: int) -> int:
        """The data set's 1-based number of frame ``index``."""
        return self.frame_numbers[self._check_index(index)]

    def index_of(self, frame_number: int) -> int:
        """The zero-based index of the frame numbered ``frame_number``."""
        try:
            return self.frame_numbers.index(frame_number)
        except ValueError:
            raise IndexError(f"{self.name}: no frame number {frame_number}; expected "
                             f"{self.frame_numbers[0]}..{self.frame_numbers[-1]}") from None

    @cached_property
    def roi(self) -> np.ndarray:
        """``(H, W)`` bool spatial region of interest (ROI.bmp non-zero)."""
        labels = read_label_image(self.roi_path)
        check_shape(self.roi_path, labels.shape, self.frame_shape, "ROI")
        return labels > 0

    def annotation_path(self, index: int) -> Path | None:
        """The ground-truth file of frame ``index`` if the frame is inside the temporal ROI."""
        return self._gt_paths.get(index) if index in self._evaluated_set else None

    def labels_for(self, index: int) -> np.ndarray | None:
        """Raw ``(H, W)`` uint8 labels (0/50/85/170/255) of any frame with a ground-truth file."""
        path = self._gt_paths.get(self._check_index(index))
        if path is None:
            return None
        labels = read_label_image(path)
        check_shape(path, labels.shape, self.frame_shape, "ground truth")
        bad = ~np.isin(labels, CDNET_LABELS)
        if bad.any():
            values = np.unique(labels[bad])[:5].tolist()
            raise FormatError(f"{path}: unexpected label values {values}; expected only {list(CDNET_LABELS)}")
        return labels

    def valid_for(self, index: int) -> np.ndarray | None:
        """``(H, W)`` bool: inside :attr:`roi` and not labelled 85 (outside ROI) or 170 (unknown).

        Defined for every frame (ROI only where a frame has no ground-truth file).
        """
        labels = self.labels_for(index)
        return self.roi.copy() if labels is None else self._valid_from_labels(labels)

    def _mask_from_labels(self, labels: np.ndarray) -> np.ndarray:
        return labels == CDNET_MOVING

    def _instances_from_labels(self, labels: np.ndarray) -> np.ndarray:
        return (labels == CDNET_MOVING).astype(np.int32)

    def _valid_from_labels(self, labels: np.ndarray) -> np.ndarray:
        return self.roi & ~np.isin(labels, CDNET_IGNORED_LABELS)


def _is_cdnet(p: Path) -> bool:
    return (p / "input").is_dir() and (p / "groundtruth").is_dir()


def open_cdnet(path: str | Path, *, sequences: Sequence[str] | None = None,
               fps_hz: float = DEFAULT_FPS_HZ) -> MaskDataset:
    """Open one CDnet sequence, a folder of them, or the full ``category/video`` release.

    ``sequences`` keeps only these names (``"highway"``, or ``"baseline/highway"`` in the full
    release), in this order.
    """
    root = require_dir(path, "CDnet data set")
    found: dict[str, Path] = {}
    if _is_cdnet(root):
        found[root.name] = root
    else:
        for child in subdirs(root):
            if _is_cdnet(child):
                found[child.name] = child
            else:
                for grandchild in subdirs(child):
                    if _is_cdnet(grandchild):
                        found[f"{child.name}/{grandchild.name}"] = grandchild
    if not found:
        raise FormatError(f"{root}: no CDnet sequence; expected <seq>/input/in%06d.jpg and <seq>/groundtruth/")
    names = list(found) if sequences is None else list(sequences)
    missing = [n for n in names if n not in found]
    if missing:
        raise FormatError(f"{root}: no CDnet sequence {missing[0]!r}; found: {', '.join(found)}")
    return MaskDataset(root, "cdnet", [CDnetSequence(found[n], n, fps_hz=fps_hz) for n in names])


@DATASET_FORMATS.register("cdnet")
class CDnetFormat(DatasetFormat):
    """CDnet 2012/2014: ``<seq>/input/`` + ``<seq>/groundtruth/`` (masks)."""

    kind = "mask"
    sequence_level = True
    signature = "input/ + groundtruth/"
    priority = 20

    @staticmethod
    def matches(path: Path) -> bool:
        return _is_cdnet(path)

    @classmethod
    def open_masks(cls, path: str | Path, **options: Any) -> MaskDataset:
        return open_cdnet(path, **options)
