"""The plain folder layout for users' own footage (and what the simulator exports).

::

    <root>/<seq>/frames/<stem>.png|jpg        the frames, in natural order of their names
    <root>/<seq>/masks/<stem>.png             optional, per frame: 0 background, 1..254 ids of
                                              independently moving objects, 255 moving (no id);
                                              a missing file = the frame is not annotated
    <root>/<seq>/flow/<stem>.flo              optional: true flow from this frame to the next
    <root>/<seq>/occlusions/<stem>.png        optional: 255 = occluded in the next frame
    <root>/<seq>/invalid/<stem>.png           optional: 255 = flow not valid

``<root>`` may also be a single sequence folder (holding ``frames/`` itself).
:func:`write_folder_frame` writes one frame of this layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError, ShapeError
from flowavoid.io.base import (
    DATASET_FORMATS,
    DEFAULT_FPS_HZ,
    DatasetFormat,
    FlowDataset,
    FlowPairRef,
    MaskDataset,
    MaskSequence,
)
from flowavoid.io.util import list_files, require_dir, subdirs
from flowavoid.io.flo import read_flo, write_flo

__all__ = ["FolderSequence", "FolderFlowDataset", "open_folder_masks", "write_folder_frame",
           "FOLDER_IMAGE_SUFFIXES", "FOLDER_MOVING_LABEL"]

FOLDER_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
FOLDER_MOVING_LABEL = 255
"""Mask value for "moving" without an instance id."""


def _find_sequences(root: Path, sequences: Sequence[str] | None) -> list[tuple[str, Path]]:
    if (root / "frames").is_dir():
        found = {root.name: root}
    else:
        found = {d.name: d for d in subdirs(root) if (d / "frames").is_dir()}
    if not found:
        raise FormatError(f"{root}: no sequence; expected <seq>/frames/*.png (or frames/ directly in {root})")
    names = list(found) if sequences is None else list(sequences)
    for n in names:
        if n not in found:
            raise FormatError(f"{root}: no sequence {n!r} with a frames/ folder; found: {', '.join(found)}")
    return [(n, found[n]) for n in names]


def _list_frames(seq_dir: Path) -> list[Path]:
    frames = list_files(seq_dir / "frames", FOLDER_IMAGE_SUFFIXES)
    if not frames:
        raise FormatError(f"{seq_dir / 'frames'}: no images; expected .png or .jpg frames")
    stems = [f.stem for f in frames]
    if len(set(stems)) != len(stems):
        dup = next(s for s in stems if stems.count(s) > 1)
        raise FormatError(f"{seq_dir / 'frames'}: two frames share the stem {dup!r}; masks and flow are matched by stem")
    return frames


class FolderSequence(MaskSequence):
    """One sequence of the folder layout.

    ``instances_for(i)`` gives the stored ids (1..254, and 255 for "moving, no id") as int32;
    ``mask_for(i)`` is every non-zero pixel.

    Raises
    ------
    FormatError
        No frames, duplicate stems, or a mask whose stem matches no frame.
    """

    format = "folder"

    def __init__(self, folder: str | Path, name: str | None = None, *, fps_hz: float = DEFAULT_FPS_HZ) -> None:
        self.folder = require_dir(folder, "folder sequence")
        frames = _list_frames(self.folder)
        super().__init__(name or self.folder.name, frames, fps_hz=fps_hz)
        mask_dir = self.folder / "masks"
        by_stem = {f.stem: i for i, f in enumerate(frames)}
        self._annotations: dict[int, Path] = {}
        if mask_dir.is_dir():
            for m in list_files(mask_dir, (".png",)):
                if m.stem not in by_stem:
                    raise FormatError(f"{m}: mask has no frame frames/{m.stem}.*; expected masks named like their frames")
                self._annotations[by_stem[m.stem]] = m

    @property
    def has_masks(self) -> bool:
        """Whether any frame is annotated."""
        return bool(self._annotations)

    def annotation_path(self, index: int) -> Path | None:
        return self._annotations.get(index)

    def _instances_from_labels(self, labels: np.ndarray) -> np.ndarray:
        return labels.astype(np.int32)


def open_folder_masks(path: str | Path, *, sequences: Sequence[str] | None = None,
                      fps_hz: float = DEFAULT_FPS_HZ) -> MaskDataset:
    """Open the folder layout's sequences as mask sequences.

    Raises
    ------
    FormatError
        No sequence, or no sequence with a ``masks/`` folder.
    """
    root = require_dir(path, "folder data set")
    seqs = [FolderSequence(d, n, fps_hz=fps_hz) for n, d in _find_sequences(root, sequences)]
    if not any(s.has_masks for s in seqs):
        raise FormatError(f"{root}: no sequence has masks; expected <seq>/masks/<frame stem>.png")
    return MaskDataset(root, "folder", seqs)


class FolderFlowDataset(FlowDataset):
    """Flow pairs of the folder layout: one per ``flow/<stem>.flo``, named ``<seq>/<stem>``.

    Parameters
    ----------
    root:
        The layout's root or a single sequence folder.
    sequences:
        Only these sequences, in this order; None = every sequence with a ``flow/`` folder.

    Raises
    ------
    FormatError
        No sequence has ``flow/``, a flow file's stem matches no frame, or the last frame has a
        flow file (its second frame is missing).
    """

    format = "folder"

    def __init__(self, root: str | Path, *, sequences: Sequence[str] | None = None) -> None:
        self._wanted = None if sequences is None else list(sequences)
        super().__init__(root)

    def _expected_layout(self) -> str:
        return "<seq>/frames/<stem>.png and <seq>/flow/<stem>.flo"

    def _scan(self) -> list[FlowPairRef]:
        refs: list[FlowPairRef] = []
        for name, seq_dir in _find_sequences(self.root, self._wanted):
            flow_dir = seq_dir / "flow"
            if not flow_dir.is_dir():
                if self._wanted is not None:
                    raise FormatError(f"{flow_dir}: missing; expected ground-truth flow for sequence {name!r}")
                continue
            frames = _list_frames(seq_dir)
            by_stem = {f.stem: i for i, f in enumerate(frames)}
            for flow_path in list_files(flow_dir, (".flo",)):
                i = by_stem.get(flow_path.stem)
                if i is None:
                    raise FormatError(f"{flow_path}: no frame frames/{flow_path.stem}.*; expected flow named like its first frame")
                if i + 1 >= len(frames):
                    raise FormatError(f"{flow_path}: flow from the last frame {frames[i].name}; the second frame is missing")
                invalid = seq_dir / "invalid" / f"{flow_path.stem}.png"
                occl = seq_dir / "occlusions" / f"{flow_path.stem}.png"
                refs.append(FlowPairRef(
                    name=f"{name}/{flow_path.stem}", sequence=name, index=i, image1_path=frames[i],
                    image2_path=frames[i + 1], flow_path=flow_path, flow_reader=read_flo,
                    invalid_path=invalid if invalid.is_file() else None,
                    occlusion_path=occl if occl.is_file() else None,
                ))
        return refs


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise FormatError(f"{path}: cv2 could not encode the PNG")
    buf.tofile(path)


def write_folder_frame(sequence_dir: str | Path, stem: str, image: np.ndarray, *, mask: np.ndarray | None = None,
                       flow: np.ndarray | None = None, valid: np.ndarray | None = None,
                       occluded: np.ndarray | None = None) -> None:
    """Write one frame of the folder layout, with whatever ground truth is given.

    Parameters
    ----------
    sequence_dir:
        The sequence folder (created as needed).
    stem:
        File name without suffix, e.g. ``"000042"``; zero-pad numbers so names sort in order.
    image:
        ``(H, W, 3)`` uint8 BGR, written losslessly to ``frames/<stem>.png``.
    mask:
        ``(H, W)`` bool (written as 255 = moving) or uint8 ids (0 background, 1..254 objects,
        255 moving without id), to ``masks/<stem>.png``.
    flow, valid:
        ``(H, W, 2)`` float true flow from this frame to the next and its ``(H, W)`` bool
        validity, to ``flow/<stem>.flo`` (invalid vectors stored as unknown).
    occluded:
        ``(H, W)`` bool, to ``occlusions/<stem>.png`` (255 = occluded).
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ShapeError(f"write_folder_frame: expected image (H, W, 3) uint8 BGR, got "
                         f"{getattr(image, 'shape', type(image).__name__)} {getattr(image, 'dtype', '')}")
    if not stem or "/" in stem or "\\" in stem:
        raise ShapeError(f"write_folder_frame: expected a plain file stem, got {stem!r}")
    h, w = image.shape[:2]
    for label, arr in (("mask", mask), ("valid", valid), ("occluded", occluded)):
        if arr is not None and (not isinstance(arr, np.ndarray) or arr.shape != (h, w)):
            raise ShapeError(f"write_folder_frame: expected {label} of shape {(h, w)}, got {getattr(arr, 'shape', type(arr))}")
    if mask is not None and mask.dtype not in (np.bool_, np.uint8):
        raise ShapeError(f"write_folder_frame: expected mask as bool or uint8 ids, got {mask.dtype}")
    if valid is not None and flow is None:
        raise ShapeError("write_folder_frame: valid given without flow")
    seq = Path(sequence_dir)
    for sub in ("frames",) + (("masks",) if mask is not None else ()) + (("occlusions",) if occluded is not None else ()):
        (seq / sub).mkdir(parents=True, exist_ok=True)
    _write_png(seq / "frames" / f"{stem}.png", image)
    if mask is not None:
        labels = np.where(mask, np.uint8(FOLDER_MOVING_LABEL), np.uint8(0)) if mask.dtype == np.bool_ else mask
        _write_png(seq / "masks" / f"{stem}.png", np.ascontiguousarray(labels))
    if flow is not None:
        if not isinstance(flow, np.ndarray) or flow.shape != (h, w, 2):
            raise ShapeError(f"write_folder_frame: expected flow of shape {(h, w, 2)}, got {getattr(flow, 'shape', type(flow))}")
        write_flo(seq / "flow" / f"{stem}.flo", flow, valid)
    if occluded is not None:
        _write_png(seq / "occlusions" / f"{stem}.png", np.where(occluded.astype(bool), np.uint8(255), np.uint8(0)))


@DATASET_FORMATS.register("folder")
class FolderFormat(DatasetFormat):
    """The plain folder layout: ``<seq>/frames/`` with ``flow/`` and/or ``masks/`` (both kinds)."""

    kind = "both"
    sequence_level = True
    signature = "<seq>/frames/"
    priority = 60

    @staticmethod
    def matches(path: Path) -> bool:
        return (path / "frames").is_dir()

    @classmethod
    def open_flow(cls, path: str | Path, **options: Any) -> FlowDataset:
        return FolderFlowDataset(path, **options)

    @classmethod
    def open_masks(cls, path: str | Path, **options: Any) -> MaskDataset:
        return open_folder_masks(path, **options)
