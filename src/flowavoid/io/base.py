"""What every benchmark data set layout shares: the values it yields and the format registry.

* :class:`FlowPair` (two frames and the true flow) and the lazy :class:`FlowDataset` of them;
* :class:`MaskFrame` (a frame and its moving-object mask) and :class:`MaskSequence` /
  :class:`MaskDataset`;
* :class:`DatasetFormat` and :data:`DATASET_FORMATS`: one registered class per on-disk layout,
  saying what it holds (``kind``: flow or masks), how to recognise it and how to open it.

The layout modules import this module and :mod:`flowavoid.io.util`; this module imports none
of them (the registry loads them by name on first lookup), so there is no import cycle.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from flowavoid.errors import FormatError, ShapeError, UnknownNameError
from flowavoid.io.util import check_shape, read_binary_mask, read_image, read_label_image, require_dir
from flowavoid.registry import Registry
from flowavoid.types import Frame

__all__ = [
    "DEFAULT_FPS_HZ", "FlowPair", "FlowPairRef", "FlowDataset", "MaskFrame", "MaskSequence", "MaskDataset",
    "DatasetFormat", "DATASET_FORMATS",
]

DEFAULT_FPS_HZ = 30.0
"""Nominal frame rate used for :attr:`Frame.timestamp_s` when a layout stores none."""


class DatasetFormat(ABC):
    """One on-disk layout of a benchmark data set, registered in :data:`DATASET_FORMATS`.

    Subclasses set ``kind`` (``"flow"``: :class:`FlowDataset` of pairs, ``"mask"``:
    :class:`MaskDataset` of sequences, ``"both"``), ``sequence_level`` (the layout's root is
    one sequence, so a folder of them is one data set) and ``signature`` (what
    :meth:`matches` looks for, for messages), and implement :meth:`matches` and the openers.
    """

    kind: ClassVar[Literal["flow", "mask", "both"]] = "flow"
    sequence_level: ClassVar[bool] = False
    signature: ClassVar[str] = ""
    #: Order in which :func:`~flowavoid.io.datasets.detect_format` tries the layouts (lowest first).
    priority: ClassVar[int] = 50

    @staticmethod
    @abstractmethod
    def matches(path: Path) -> bool:
        """Whether the folder ``path`` has this layout's signature."""

    @classmethod
    def open_flow(cls, path: str | Path, **options: Any) -> FlowDataset:
        raise UnknownNameError("flow data set format", getattr(cls, "registry_name", cls.__name__),
                               [n for n, c in DATASET_FORMATS.items() if c.kind in ("flow", "both")])

    @classmethod
    def open_masks(cls, path: str | Path, **options: Any) -> MaskDataset:
        raise UnknownNameError("mask data set format", getattr(cls, "registry_name", cls.__name__),
                               [n for n, c in DATASET_FORMATS.items() if c.kind in ("mask", "both")])


DATASET_FORMATS: Registry[DatasetFormat] = Registry(
    "data set format",
    builtin_modules=("flowavoid.io.middlebury", "flowavoid.io.sintel", "flowavoid.io.kitti",
                     "flowavoid.io.cdnet", "flowavoid.io.davis", "flowavoid.io.folder"),
)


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
