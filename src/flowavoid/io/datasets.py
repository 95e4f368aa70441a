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
:mod:`~flowavoid.io.folder`, each registered in :data:`~flowavoid.io.base.DATASET_FORMATS`;
what they share is in :mod:`flowavoid.io.base` (the values) and :mod:`flowavoid.io.util` (the
readers). This module opens a data set by format name and detects the format; it re-exports
the shared names so ``from flowavoid.io.datasets import FlowPair`` keeps working.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from flowavoid.errors import FormatError, UnknownNameError
from flowavoid.io.base import (
    DATASET_FORMATS,
    DEFAULT_FPS_HZ,
    DatasetFormat,
    FlowDataset,
    FlowPair,
    FlowPairRef,
    MaskDataset,
    MaskFrame,
    MaskSequence,
)
from flowavoid.io.util import (
    check_shape,
    list_files,
    natural_key,
    read_binary_mask,
    read_image,
    read_label_image,
    require_dir,
    subdirs,
)

__all__ = [
    "FLOW_FORMATS",
    "MASK_FORMATS",
    "FORMATS",
    "DATASET_FORMATS",
    "DEFAULT_FPS_HZ",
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
    "check_shape",
    "list_files",
    "require_dir",
]

FLOW_FORMATS = ("middlebury", "sintel", "kitti", "folder")
"""Layouts :func:`open_flow_dataset` reads (the registered formats of kind flow; a test keeps them equal)."""
MASK_FORMATS = ("cdnet", "davis", "folder")
"""Layouts :func:`open_mask_dataset` reads."""
FORMATS = ("middlebury", "sintel", "kitti", "cdnet", "davis", "folder")
"""Every layout :func:`detect_format` recognises."""


def _format(fmt: str, kind: str) -> type[DatasetFormat]:
    valid = [n for n, c in DATASET_FORMATS.items() if c.kind in (kind, "both")]
    if fmt not in valid:
        raise UnknownNameError(f"{kind} data set format", fmt, valid)
    return DATASET_FORMATS.get(fmt)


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
    fmt = detect_format(path) if format is None else format
    return _format(fmt, "flow").open_flow(path, **options)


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
    fmt = detect_format(path) if format is None else format
    return _format(fmt, "mask").open_masks(path, **options)


def _by_priority() -> list[tuple[str, type[DatasetFormat]]]:
    return sorted(DATASET_FORMATS.items(), key=lambda item: (item[1].priority, item[0]))


def _signature(p: Path) -> str | None:
    for candidate in (p, p / "training"):
        if candidate.is_dir():
            for name, cls in _by_priority():
                if cls.matches(candidate):
                    return name
    return None


def detect_format(path: str | Path) -> str:
    """Guess the layout of a data set folder: one of :data:`FORMATS`.

    Looks for each registered layout's signature in ``path``: ``JPEGImages/`` + ``Annotations/``
    (davis), ``input/`` + ``groundtruth/`` (cdnet), ``clean/`` or ``final/`` + ``flow/``
    (sintel), ``image_2/`` + ``flow_occ/`` or ``flow_noc/`` (kitti), ``frame10.png``
    (middlebury), ``frames/`` (folder), also inside a ``training/`` sub-folder.  Failing that,
    a folder whose sub-folders are sequences of one layout (cdnet, middlebury, folder; cdnet
    also two levels down, ``category/video``) is that layout.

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
    children = subdirs(root)
    found = {c.name: sig for c in children if (sig := _signature(c)) is not None}
    kinds = set(found.values())
    if len(kinds) == 1 and DATASET_FORMATS.get(next(iter(kinds))).sequence_level:
        return kinds.pop()
    if kinds:
        listing = ", ".join(f"{name}/ ({fmt})" for name, fmt in found.items())
        raise FormatError(f"{root}: holds several data sets rather than one: {listing}; open one of them")
    if "cdnet" in DATASET_FORMATS and any(DATASET_FORMATS.get("cdnet").matches(g)
                                          for c in children for g in subdirs(c)):
        return "cdnet"  # CDnet's full release nests category/video/input
    expected = ", ".join(f"{name} ({cls.signature})" for name, cls in _by_priority())
    raise FormatError(f"{root}: cannot tell the data set format; expected one of: {expected}")
