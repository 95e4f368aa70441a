"""Benchmark data sets with ground truth: one reading API over six on-disk layouts.

Two kinds of data set:

* **Flow data sets** (Middlebury, MPI-Sintel, KITTI, the plain folder layout) are sequences of
  :class:`FlowPair`: two frames, the true flow from the first to the second and its validity.
  Open one with :func:`open_flow_dataset`::

      for pair in open_flow_dataset("../shared/data/middlebury"):
          score.add(backend(pair.image1, pair.image2), pair.flow, pair.valid)

* **Mask data sets** (CDnet, DAVIS, the plain folder layout) are collections of
  :class:`MaskSequence`: frames with a ground-truth "moving" mask on some of them.  Open one
  with :func:`open_mask_dataset`; iterating a sequence yields one :class:`MaskFrame` per frame,
  in order, with the mask set only where the frame is annotated (and, for CDnet, inside the
  temporal region of interest)::

      for seq in open_mask_dataset("../shared/data/davis"):
          for item in seq:
              detections = pipeline.update(item.frame)
              if item.mask is not None:
                  score.add(seq.name, detections.union_mask(item.mask.shape), item.mask)

Everything is loaded lazily: opening a data set only lists files (and checks that the layout is
complete), each image is decoded when asked for.

Errors: a path that does not exist or is not a folder raises
:class:`~flowavoid.errors.SourceError`; a folder without the expected layout, a missing partner
file (second frame, ground truth) or a malformed file raises
:class:`~flowavoid.errors.FormatError` naming the path and what was expected.

The format-specific classes live in :mod:`flowavoid.io.middlebury`, :mod:`~flowavoid.io.sintel`,
:mod:`~flowavoid.io.kitti`, :mod:`~flowavoid.io.cdnet`, :mod:`~flowavoid.io.davis` and
:mod:`~flowavoid.io.folder`; this module holds what they share.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError, ShapeError, SourceError, UnknownNameError
from flowavoid.types import Frame

__all__ = [
    "FLOW_FORMATS",
    "MASK_FORMATS",
    "FORMATS",
    "FlowPair",
    "FlowPairRef",
    "FlowDataset",
    "MaskFrame",
    "MaskSequence",
    "MaskDataset",
    "open_flow_dataset",
    "open_mask_dataset",
    "detect_format",
    "read_image",
    "read_label_image",
    "read_binary_mask",
    "natural_key",
]

FLOW_FORMATS = ("middlebury", "sintel", "kitti", "folder")
"""Layouts :func:`open_flow_dataset` reads."""
MASK_FORMATS = ("cdnet", "davis", "folder")
"""Layouts :func:`open_mask_dataset` reads."""
FORMATS = ("middlebury", "sintel", "kitti", "cdnet", "davis", "folder")
"""Every layout :func:`detect_format` recognises."""

DEFAULT_FPS_HZ = 30.0
"""Nominal frame rate used for :attr:`Frame.timestamp_s` when a layout stores none."""


# --------------------------------------------------------------------------------------------
# Small readers shared by the layouts
# --------------------------------------------------------------------------------------------


def natural_key(name: str) -> tuple[Any, ...]:
    """Sort key that orders embedded numbers by value: ``frame2`` before ``frame10``."""
    parts = re.split(r"(\d+)", name)
    return tuple(int(p) if p.isdigit() else p.lower() for p in parts)


def _read_bytes(path: Path) -> np.ndarray:
    try:
        return np.fromfile(path, np.uint8)
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None


def read_image(path: str | Path) -> np.ndarray:
    """Decode an image file as ``(H, W, 3)`` uint8 BGR (gray and 16-bit inputs are converted).

    Raises
    ------
    FormatError
        The file is missing, empty or not a decodable image.
    """
    import cv2

    p = Path(path)
    data = _read_bytes(p)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if image is None:
        raise FormatError(f"{p}: cannot decode as an image ({data.size} bytes); expected a PNG/JPEG/BMP file")
    return image


def _png_is_palette(data: np.ndarray) -> bool:
    # PNG signature (8) + IHDR length (4) + "IHDR" (4) + width, height (8) + bit depth (1): colour
    # type is byte 25; 3 = palette.  cv2 expands palettes to BGR, losing the indices.
    return data.size > 25 and bytes(data[:8]) == b"\x89PNG\r\n\x1a\n" and int(data[25]) == 3


def read_label_image(path: str | Path) -> np.ndarray:
    """Read an annotation image as ``(H, W)`` integer labels, exactly as stored.

    Gray PNG/BMP files give their values; 3-channel files whose channels are equal give one of
    them; palette PNGs (DAVIS 2017 style) give their palette indices.  8-bit files give uint8,
    16-bit gray files uint16.

    Raises
    ------
    FormatError
        The file is missing or undecodable, or is a colour image whose channels differ.
    """
    import cv2

    p = Path(path)
    data = _read_bytes(p)
    if _png_is_palette(data):
        from PIL import Image  # matplotlib's dependency; cv2 cannot keep palette indices

        with Image.open(p) as im:
            return np.array(im, dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise FormatError(f"{p}: cannot decode as an image ({data.size} bytes); expected a label PNG")
    if image.ndim == 3:
        if image.shape[2] == 4:
            image = image[..., :3]
        if image.shape[2] == 3 and not (np.array_equal(image[..., 0], image[..., 1])
                                        and np.array_equal(image[..., 0], image[..., 2])):
            raise FormatError(f"{p}: expected a gray label image, got a colour image whose channels differ")
        image = image[..., 0]
    if image.dtype not in (np.uint8, np.uint16):
        raise FormatError(f"{p}: expected 8- or 16-bit labels, got {image.dtype}")
    return np.ascontiguousarray(image)


def read_binary_mask(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a mask image as ``(H, W)`` bool, True where the stored value is non-zero (white).

    ``shape`` ``(H, W)``, when given, is checked: a mismatch raises :class:`FormatError`.
    """
    labels = read_label_image(path)
    check_shape(path, labels.shape, shape, "mask")
    return labels > 0


def check_shape(path: str | Path, got: tuple[int, ...], expected: tuple[int, int] | None, what: str) -> None:
    """Raise :class:`FormatError` when ``got[:2]`` differs from ``expected`` ``(H, W)``."""
    if expected is not None and tuple(got[:2]) != tuple(expected):
        raise FormatError(f"{path}: {what} is {got[1]}x{got[0]} (WxH) but the frame is "
                          f"{expected[1]}x{expected[0]}; expected matching sizes")


def require_dir(path: str | Path, what: str) -> Path:
    """``path`` as a :class:`Path`; :class:`SourceError` if it is missing or not a folder."""
    p = Path(path).expanduser()
    if not p.exists():
        raise SourceError(f"{what}: {p} does not exist")
    if not p.is_dir():
        raise SourceError(f"{what}: expected a folder, got the file {p}")
    return p


def list_files(folder: Path, suffixes: Sequence[str]) -> list[Path]:
    """Files in ``folder`` whose suffix (case-insensitive) is one of ``suffixes``, naturally sorted."""
    wanted = {s.lower() for s in suffixes}
    return sorted((f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in wanted),
                  key=lambda f: natural_key(f.name))


# --------------------------------------------------------------------------------------------
# Flow data sets
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FlowPair:
    """Two frames and the true optical flow from the first to the second.

    Attributes
    ----------
    name:
        Unique within its data set: ``"RubberWhale"``, ``"alley_1/frame_0001"``, ``"000042"``.
    image1, image2:
        ``(H, W, 3)`` uint8 BGR, the earlier and the later frame.
    flow:
        ``(H, W, 2)`` float32 true flow, x then y, pixels from ``image1`` to ``image2``; 0
        where not valid.
    valid:
        ``(H, W)`` bool: where ``flow`` is known (and not marked invalid by the data set).
    occluded:
        ``(H, W)`` bool, True where the pixel of ``image1`` is not visible in ``image2``; None
        where the data set has no occlusion mask for this pair.
    sequence:
        The sequence the pair comes from (``"alley_1"``); equals ``name`` for one-pair
        sequences.
    index:
        Zero-based position of ``image1`` in its sequence.
    """

    name: str
    image1: np.ndarray
    image2: np.ndarray
    flow: np.ndarray
    valid: np.ndarray
    occluded: np.ndarray | None = None
    sequence: str = ""
    index: int = 0

    def __post_init__(self) -> None:
        for label, img in (("image1", self.image1), ("image2", self.image2)):
            if not isinstance(img, np.ndarray) or img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
                raise ShapeError(f"FlowPair.{label}: expected (H, W, 3) uint8 BGR, got "
                                 f"{getattr(img, 'shape', type(img).__name__)} {getattr(img, 'dtype', '')}")
        h, w = self.image1.shape[:2]
        if self.image2.shape != self.image1.shape:
            raise ShapeError(f"FlowPair.image2: expected shape {self.image1.shape}, got {self.image2.shape}")
        if not isinstance(self.flow, np.ndarray) or self.flow.shape != (h, w, 2) or self.flow.dtype != np.float32:
            raise ShapeError(f"FlowPair.flow: expected ({h}, {w}, 2) float32, got "
                             f"{getattr(self.flow, 'shape', type(self.flow).__name__)} {getattr(self.flow, 'dtype', '')}")
        for label, m in (("valid", self.valid), ("occluded", self.occluded)):
            if m is None and label == "occluded":
                continue
            if not isinstance(m, np.ndarray) or m.shape != (h, w) or m.dtype != bool:
                raise ShapeError(f"FlowPair.{label}: expected ({h}, {w}) bool, got "
                                 f"{getattr(m, 'shape', type(m).__name__)} {getattr(m, 'dtype', '')}")
        if not self.sequence:
            object.__setattr__(self, "sequence", self.name)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (int(self.image1.shape[0]), int(self.image1.shape[1]))

    @property
    def visible(self) -> np.ndarray:
        """``(H, W)`` bool: valid and not occluded (``valid`` itself when occlusion is unknown).

        Sintel calls these pixels "matched", KITTI "noc".
        """
        if self.occluded is None:
            return self.valid
        return self.valid & ~self.occluded

    def frames(self, fps_hz: float = DEFAULT_FPS_HZ) -> tuple[Frame, Frame]:
        """The two images as :class:`~flowavoid.types.Frame` values, ``1 / fps_hz`` seconds apart."""
        t0 = self.index / fps_hz
        return (Frame(self.image1, t0, self.index), Frame(self.image2, t0 + 1.0 / fps_hz, self.index + 1))


@dataclass(frozen=True)
class FlowPairRef:
    """Where one :class:`FlowPair` lives on disk (nothing loaded).

    ``flow_reader`` turns ``flow_path`` into ``(flow, valid)``; ``invalid_path`` and
    ``occlusion_path`` are optional masks, white = invalid / occluded (``occlusion_reader``,
    when set, turns ``occlusion_path`` into the ``(H, W)`` bool occlusion mask instead).
    """

    name: str
    sequence: str
    index: int
    image1_path: Path
    image2_path: Path
    flow_path: Path
    flow_reader: Callable[[Path], tuple[np.ndarray, np.ndarray]]
    invalid_path: Path | None = None
    occlusion_path: Path | None = None
    occlusion_reader: Callable[[Path], np.ndarray] | None = None

    def load(self) -> FlowPair:
        """Read the files; :class:`FormatError` for a malformed one or mismatched sizes."""
        image1 = read_image(self.image1_path)
        image2 = read_image(self.image2_path)
        if image2.shape != image1.shape:
            raise FormatError(f"{self.image2_path}: frame is {image2.shape[1]}x{image2.shape[0]} but "
                              f"{self.image1_path.name} is {image1.shape[1]}x{image1.shape[0]}; expected equal sizes")
        shape = image1.shape[:2]
        flow, valid = self.flow_reader(self.flow_path)
        check_shape(self.flow_path, flow.shape, shape, "flow")
        if self.invalid_path is not None:
            valid = valid & ~read_binary_mask(self.invalid_path, shape)
            flow = np.where(valid[..., None], flow, np.float32(0.0)).astype(np.float32)
        occluded = None
        if self.occlusion_path is not None:
            if self.occlusion_reader is None:
                occluded = read_binary_mask(self.occlusion_path, shape)
            else:
                occluded = self.occlusion_reader(self.occlusion_path)
                check_shape(self.occlusion_path, occluded.shape, shape, "occlusion mask")
        return FlowPair(self.name, image1, image2, flow, valid, occluded, self.sequence, self.index)


class FlowDataset(Sequence[FlowPair]):
    """An ordered, lazily loaded collection of :class:`FlowPair`.

    Subclasses find their pairs in :meth:`_scan`; indexing or iterating loads one pair at a
    time.  ``len(ds)``, ``ds[i]``, ``ds["RubberWhale"]``, ``ds.names`` and ``ds.refs`` work on
    every layout.
    """

    format: str = ""

    def __init__(self, root: str | Path) -> None:
        self.root = require_dir(root, f"{self.format or 'flow'} data set")
        self.refs: tuple[FlowPairRef, ...] = tuple(self._scan())
        if not self.refs:
            raise FormatError(f"{self.root}: no flow pairs with ground truth found; expected {self._expected_layout()}")
        self._by_name = {r.name: i for i, r in enumerate(self.refs)}

    @abstractmethod
    def _scan(self) -> list[FlowPairRef]:
        """Every pair's files, in order; raise :class:`FormatError` for an incomplete layout."""

    def _expected_layout(self) -> str:
        return "a flow data set"

    @property
    def names(self) -> list[str]:
        """Pair names, in order."""
        return [r.name for r in self.refs]

    @property
    def sequences(self) -> list[str]:
        """Sequence names, in order of first appearance."""
        return list(dict.fromkeys(r.sequence for r in self.refs))

    def __len__(self) -> int:
        return len(self.refs)

    def __getitem__(self, key: int | str) -> FlowPair:  # type: ignore[override]
        if isinstance(key, str):
            if key not in self._by_name:
                raise UnknownNameError(f"{self.format} flow pair", key, self.names)
            return self.refs[self._by_name[key]].load()
        if isinstance(key, slice):
            raise TypeError("FlowDataset: slicing is not supported; iterate or index one pair at a time")
        return self.refs[key].load()

    def __iter__(self) -> Iterator[FlowPair]:
        for ref in self.refs:
            yield ref.load()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.root)!r}, {len(self)} pairs)"


# --------------------------------------------------------------------------------------------
# Mask data sets
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class MaskFrame:
    """One frame of a :class:`MaskSequence` with its ground truth, if any.

    Attributes
    ----------
    frame:
        The image as a :class:`~flowavoid.types.Frame` (``index`` = position in the sequence,
        ``timestamp_s = index / fps_hz``).
    mask:
        ``(H, W)`` bool, True on independently moving objects; None where the frame is not
        evaluated (not annotated, or outside CDnet's temporal region of interest).
    instances:
        ``(H, W)`` int32 object ids (0 = background), None where ``mask`` is None.
    valid:
        ``(H, W)`` bool: the pixels that count (CDnet: inside ROI.bmp, not labelled "outside
        ROI" or "unknown"); None means every pixel counts.
    path:
        The image file.
    labels:
        The annotation exactly as stored (``(H, W)`` uint8; CDnet's raw codes, which
        :class:`~flowavoid.evaluation.metrics.CDnetScore` takes), None where ``mask`` is None.
    """

    frame: Frame
    mask: np.ndarray | None
    instances: np.ndarray | None
    valid: np.ndarray | None
    path: Path
    labels: np.ndarray | None = None

    @property
    def index(self) -> int:
        return self.frame.index

    @property
    def image(self) -> np.ndarray:
        return self.frame.image

    @property
    def evaluated(self) -> bool:
        """Whether this frame has ground truth to score against."""
        return self.mask is not None


class MaskSequence(ABC):
    """A sequence of frames with moving-object ground truth on some of them, loaded lazily.

    Frame indices are zero-based positions in :attr:`frame_paths`.  ``mask_for(i)`` is None
    for a frame without ground truth; :attr:`evaluated_indices` lists those that have it.

    Parameters
    ----------
    name:
        Sequence name (``"highway"``, ``"blackswan"``).
    frame_paths:
        The image files, in temporal order.
    fps_hz:
        Frame rate used for timestamps (nominal where the layout stores none).
    """

    format: str = ""

    def __init__(self, name: str, frame_paths: Sequence[Path], *, fps_hz: float = DEFAULT_FPS_HZ) -> None:
        if not frame_paths:
            raise FormatError(f"{name}: sequence has no frames")
        if not fps_hz > 0:
            raise ShapeError(f"fps_hz: expected a positive frame rate, got {fps_hz}")
        self.name = name
        self.frame_paths: tuple[Path, ...] = tuple(frame_paths)
        self.fps_hz = float(fps_hz)

    # -- to implement -------------------------------------------------------------------------

    @abstractmethod
    def annotation_path(self, index: int) -> Path | None:
        """The ground-truth file of frame ``index``, or None where it has none."""

    def labels_for(self, index: int) -> np.ndarray | None:
        """The annotation of frame ``index`` exactly as stored, ``(H, W)`` uint8 (uint16 for a
        16-bit file), or None where the frame has no annotation file.

        CDnet: the codes 0/50/85/170/255; DAVIS: 0/255 or palette indices; folder: instance
        ids with 255 = moving.
        """
        path = self.annotation_path(self._check_index(index))
        if path is None:
            return None
        labels = read_label_image(path)
        check_shape(path, labels.shape, self.frame_shape, "annotation")
        return labels

    def mask_for(self, index: int) -> np.ndarray | None:
        """``(H, W)`` bool ground truth (True = moving object) of frame ``index``, or None."""
        labels = self._evaluated_labels(index)
        return None if labels is None else self._mask_from_labels(labels)

    def instances_for(self, index: int) -> np.ndarray | None:
        """``(H, W)`` int32 object ids (0 = background) of frame ``index``, or None.

        Layouts without instance annotations give the mask as the single id 1.
        """
        labels = self._evaluated_labels(index)
        return None if labels is None else self._instances_from_labels(labels)

    def valid_for(self, index: int) -> np.ndarray | None:
        """``(H, W)`` bool pixels that count when scoring frame ``index``; None = all of them."""
        self._check_index(index)
        return None

    def ground_truth(self, index: int) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """``(mask, instances, valid)`` of frame ``index``, decoding the annotation once.

        All three are None for a frame that is not evaluated.
        """
        labels = self._evaluated_labels(index)
        if labels is None:
            return None, None, None
        return self._mask_from_labels(labels), self._instances_from_labels(labels), self._valid_from_labels(labels)

    # Hooks: how a layout turns its stored labels into mask / instances / valid region.
    def _mask_from_labels(self, labels: np.ndarray) -> np.ndarray:
        return labels > 0

    def _instances_from_labels(self, labels: np.ndarray) -> np.ndarray:
        return (labels > 0).astype(np.int32)

    def _valid_from_labels(self, labels: np.ndarray) -> np.ndarray | None:
        return None

    def _evaluated_labels(self, index: int) -> np.ndarray | None:
        if self._check_index(index) not in self._evaluated_set:
            return None
        return self.labels_for(index)

    # -- shared -------------------------------------------------------------------------------

    @cached_property
    def evaluated_indices(self) -> tuple[int, ...]:
        """Zero-based indices of the frames that have ground truth to score against."""
        return tuple(i for i in range(len(self.frame_paths)) if self.annotation_path(i) is not None)

    @cached_property
    def _evaluated_set(self) -> frozenset[int]:
        return frozenset(self.evaluated_indices)

    @property
    def frame_names(self) -> list[str]:
        """File stems of the frames, in order."""
        return [p.stem for p in self.frame_paths]

    @cached_property
    def frame_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the frames (read from the first one)."""
        return read_image(self.frame_paths[0]).shape[:2]  # type: ignore[return-value]

    def image(self, index: int) -> np.ndarray:
        """Frame ``index`` as ``(H, W, 3)`` uint8 BGR."""
        path = self.frame_paths[self._check_index(index)]
        img = read_image(path)
        check_shape(path, img.shape, self.frame_shape, "image")
        return img

    def frame(self, index: int) -> Frame:
        """Frame ``index`` as a :class:`~flowavoid.types.Frame`."""
        return Frame(self.image(index), index / self.fps_hz, index)

    def __getitem__(self, index: int) -> MaskFrame:
        index = self._check_index(index)
        labels = self._evaluated_labels(index)
        if labels is None:
            mask = instances = valid = None
        else:
            mask = self._mask_from_labels(labels)
            instances = self._instances_from_labels(labels)
            valid = self._valid_from_labels(labels)
        return MaskFrame(frame=self.frame(index), mask=mask, instances=instances, valid=valid,
                         path=self.frame_paths[index], labels=labels)

    def __iter__(self) -> Iterator[MaskFrame]:
        """Every frame in order (ground truth set on the evaluated ones)."""
        for i in range(len(self.frame_paths)):
            yield self[i]

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[Frame]:
        """Frames ``start`` (inclusive) to ``stop`` (exclusive), without ground truth."""
        stop = len(self.frame_paths) if stop is None else stop
        for i in range(start, stop):
            yield self.frame(i)

    def __len__(self) -> int:
        return len(self.frame_paths)

    def _check_index(self, index: int) -> int:
        if not isinstance(index, (int, np.integer)) or isinstance(index, bool):
            raise TypeError(f"{self.name}: expected an integer frame index, got {type(index).__name__}")
        n = len(self.frame_paths)
        if not 0 <= index < n:
            raise IndexError(f"{self.name}: frame index {index} out of range; expected 0 to {n - 1}")
        return int(index)

    def __repr__(self) -> str:
        return (f"{type(self).__name__}({self.name!r}, {len(self)} frames, "
                f"{len(self.evaluated_indices)} evaluated)")


class MaskDataset(Sequence[MaskSequence]):
    """An ordered collection of :class:`MaskSequence`; ``ds[i]`` or ``ds["blackswan"]``."""

    def __init__(self, root: Path, format: str, sequences: Sequence[MaskSequence]) -> None:
        self.root = root
        self.format = format
        self._sequences = tuple(sequences)
        if not self._sequences:
            raise FormatError(f"{root}: no {format} sequences found")
        self._by_name = {s.name: s for s in self._sequences}

    @property
    def names(self) -> list[str]:
        return [s.name for s in self._sequences]

    def __len__(self) -> int:
        return len(self._sequences)

    def __getitem__(self, key: int | str) -> MaskSequence:  # type: ignore[override]
        if isinstance(key, str):
            if key not in self._by_name:
                raise UnknownNameError(f"{self.format} sequence", key, self.names)
            return self._by_name[key]
        if isinstance(key, slice):
            raise TypeError("MaskDataset: slicing is not supported; index one sequence at a time")
        return self._sequences[key]

    def __iter__(self) -> Iterator[MaskSequence]:
        return iter(self._sequences)

    def __repr__(self) -> str:
        return f"MaskDataset({str(self.root)!r}, {self.format!r}, {self.names})"


# --------------------------------------------------------------------------------------------
# Opening by format name, and detecting the format
# --------------------------------------------------------------------------------------------


def _flow_classes() -> dict[str, Callable[..., FlowDataset]]:
    from flowavoid.io.folder import FolderFlowDataset
    from flowavoid.io.kitti import KittiFlowDataset
    from flowavoid.io.middlebury import MiddleburyFlowDataset
    from flowavoid.io.sintel import SintelFlowDataset

    return {"middlebury": MiddleburyFlowDataset, "sintel": SintelFlowDataset, "kitti": KittiFlowDataset,
            "folder": FolderFlowDataset}


def _mask_openers() -> dict[str, Callable[..., MaskDataset]]:
    from flowavoid.io.cdnet import open_cdnet
    from flowavoid.io.davis import open_davis
    from flowavoid.io.folder import open_folder_masks

    return {"cdnet": open_cdnet, "davis": open_davis, "folder": open_folder_masks}


def open_flow_dataset(path: str | Path, format: str | None = None, **options: Any) -> FlowDataset:
    """Open a flow data set.

    Parameters
    ----------
    path:
        The data set's root folder (for Middlebury, Sintel's ``training`` or a single
        sequence folder also work; see each layout's class).
    format:
        One of :data:`FLOW_FORMATS`; None detects it with :func:`detect_format`.
    **options:
        Passed to the layout's class: ``pass_name="final"`` and ``sequences=[...]`` for
        Sintel, ``flow_dir="flow_noc"`` for KITTI, ``sequences=[...]`` for Middlebury and the
        folder layout.

    Raises
    ------
    UnknownNameError
        ``format`` is not a flow layout.
    SourceError, FormatError
        The folder is missing, or lacks the layout.
    """
    classes = _flow_classes()
    fmt = detect_format(path) if format is None else format
    if fmt not in classes:
        raise UnknownNameError("flow data set format", fmt, list(FLOW_FORMATS))
    return classes[fmt](path, **options)


def open_mask_dataset(path: str | Path, format: str | None = None, **options: Any) -> MaskDataset:
    """Open a data set of sequences with moving-object masks.

    Parameters
    ----------
    path:
        The data set's root folder, or a single sequence folder (CDnet: the folder holding
        ``input/``; folder layout: the folder holding ``frames/``).
    format:
        One of :data:`MASK_FORMATS`; None detects it with :func:`detect_format`.
    **options:
        Passed to the layout's opener: ``resolution`` and ``sequences`` for DAVIS,
        ``sequences`` for CDnet and the folder layout, ``fps_hz`` for all.
    """
    openers = _mask_openers()
    fmt = detect_format(path) if format is None else format
    if fmt not in openers:
        raise UnknownNameError("mask data set format", fmt, list(MASK_FORMATS))
    return openers[fmt](path, **options)


def _subdirs(p: Path) -> list[Path]:
    return sorted((d for d in p.iterdir() if d.is_dir()), key=lambda d: natural_key(d.name))


def _is_davis(p: Path) -> bool:
    return (p / "JPEGImages").is_dir() and (p / "Annotations").is_dir()


def _is_cdnet(p: Path) -> bool:
    return (p / "input").is_dir() and (p / "groundtruth").is_dir()


def _is_sintel(p: Path) -> bool:
    return ((p / "clean").is_dir() or (p / "final").is_dir()) and (p / "flow").is_dir()


def _is_kitti(p: Path) -> bool:
    return (((p / "image_2").is_dir() or (p / "colored_0").is_dir())
            and ((p / "flow_occ").is_dir() or (p / "flow_noc").is_dir()))


def _is_middlebury(p: Path) -> bool:
    return (p / "frame10.png").is_file() or ((p / "other-data").is_dir() and (p / "other-gt-flow").is_dir())


def _is_folder(p: Path) -> bool:
    return (p / "frames").is_dir()


_SIGNATURES = (("davis", _is_davis), ("cdnet", _is_cdnet), ("sintel", _is_sintel), ("kitti", _is_kitti),
               ("middlebury", _is_middlebury), ("folder", _is_folder))
# Layouts whose root is itself one sequence, so a folder of them is one data set.
_SEQUENCE_LEVEL = ("cdnet", "middlebury", "folder")


def _signature(p: Path) -> str | None:
    for candidate in (p, p / "training"):
        if candidate.is_dir():
            for name, test in _SIGNATURES:
                if test(candidate):
                    return name
    return None


def detect_format(path: str | Path) -> str:
    """Guess the layout of a data set folder: one of :data:`FORMATS`.

    Looks for each layout's signature in ``path``: ``JPEGImages/`` + ``Annotations/`` (davis),
    ``input/`` + ``groundtruth/`` (cdnet), ``clean/`` or ``final/`` + ``flow/`` (sintel),
    ``image_2/`` + ``flow_occ/`` or ``flow_noc/`` (kitti), ``frame10.png`` (middlebury),
    ``frames/`` (folder), also inside a ``training/`` sub-folder.  Failing that, a folder whose
    sub-folders are sequences of one layout (cdnet, middlebury, folder; cdnet also two levels
    down, ``category/video``) is that layout.

    Raises
    ------
    SourceError
        ``path`` is not a folder.
    FormatError
        No layout matches, or the sub-folders are different data sets (such as the shared
        data folder holding ``davis/`` and ``sintel/``): the message says which.
    """
    root = require_dir(path, "data set")
    here = _signature(root)
    if here is not None:
        return here
    children = _subdirs(root)
    found = {c.name: sig for c in children if (sig := _signature(c)) is not None}
    kinds = set(found.values())
    if len(kinds) == 1 and kinds <= set(_SEQUENCE_LEVEL):
        return kinds.pop()
    if kinds:
        listing = ", ".join(f"{name}/ ({fmt})" for name, fmt in found.items())
        raise FormatError(f"{root}: holds several data sets rather than one: {listing}; open one of them")
    if any(_is_cdnet(g) for c in children for g in _subdirs(c)):
        return "cdnet"  # CDnet's full release nests category/video/input
    raise FormatError(
        f"{root}: cannot tell the data set format; expected one of: davis (JPEGImages/ + Annotations/), "
        "cdnet (input/ + groundtruth/), sintel (clean/ or final/ + flow/), kitti (image_2/ + flow_occ/), "
        "middlebury (<seq>/frame10.png), folder (<seq>/frames/)"
    )
