"""The Middlebury optical-flow layout (Baker et al., IJCV 2011).

Two arrangements are read:

* flat: ``<root>/<Seq>/frame10.png``, ``frame11.png``, ``flow10.flo`` (``<root>`` may also be
  one sequence folder);
* the official download: ``<root>/other-data/<Seq>/frame10.png``, ``frame11.png`` and
  ``<root>/other-gt-flow/<Seq>/flow10.flo`` (sequences without ground truth are left out).

Each sequence is one :class:`~flowavoid.io.datasets.FlowPair` named after the sequence.
Middlebury has no occlusion masks; pixels whose flow is "unknown" (> 1e9) are not valid.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flowavoid.errors import FormatError
from flowavoid.io.base import DATASET_FORMATS, DatasetFormat, FlowDataset, FlowPairRef
from flowavoid.io.util import subdirs
from flowavoid.io.flo import read_flo

__all__ = ["MiddleburyFlowDataset"]

FRAME1_NAME = "frame10.png"
FRAME2_NAME = "frame11.png"
FLOW_NAME = "flow10.flo"


class MiddleburyFlowDataset(FlowDataset):
    """Middlebury pairs, one per sequence folder.

    Parameters
    ----------
    root:
        The folder holding the sequence folders, a single sequence folder, or the official
        ``other-data`` / ``other-gt-flow`` root.
    sequences:
        Only these sequences (in this order); None = all, sorted by name.

    Raises
    ------
    FormatError
        A requested sequence is absent, or a sequence with ``frame10.png`` lacks
        ``frame11.png`` or (flat arrangement) ``flow10.flo``.
    """

    format = "middlebury"

    def __init__(self, root: str | Path, *, sequences: Sequence[str] | None = None) -> None:
        self._wanted = None if sequences is None else list(sequences)
        super().__init__(root)

    def _expected_layout(self) -> str:
        return f"<seq>/{FRAME1_NAME}, <seq>/{FRAME2_NAME} and <seq>/{FLOW_NAME}"

    def _scan(self) -> list[FlowPairRef]:
        root = self.root
        found: dict[str, tuple[Path, Path]] = {}  # name -> (image folder, flow file)
        if (root / "other-data").is_dir() and (root / "other-gt-flow").is_dir():
            for gt_dir in subdirs(root / "other-gt-flow"):
                if (gt_dir / FLOW_NAME).is_file():
                    found[gt_dir.name] = (root / "other-data" / gt_dir.name, gt_dir / FLOW_NAME)
        elif (root / FRAME1_NAME).is_file():
            found[root.name] = (root, root / FLOW_NAME)
        else:
            for d in subdirs(root):
                if (d / FRAME1_NAME).is_file():
                    found[d.name] = (d, d / FLOW_NAME)
        names = sorted(found) if self._wanted is None else self._wanted
        refs = []
        for name in names:
            if name not in found:
                raise FormatError(f"{root}: no Middlebury sequence {name!r} with ground truth; "
                                  f"found: {', '.join(sorted(found)) or '(none)'}")
            image_dir, flow_path = found[name]
            frame1, frame2 = image_dir / FRAME1_NAME, image_dir / FRAME2_NAME
            for path, what in ((frame1, "first frame"), (frame2, "second frame"), (flow_path, "ground-truth flow")):
                if not path.is_file():
                    raise FormatError(f"{path}: missing ({what} of Middlebury sequence {name!r})")
            refs.append(FlowPairRef(name, name, 0, frame1, frame2, flow_path, read_flo))
        return refs


@DATASET_FORMATS.register("middlebury")
class MiddleburyFormat(DatasetFormat):
    """Middlebury flow: ``<seq>/frame10.png`` (or ``other-data/`` + ``other-gt-flow/``)."""

    kind = "flow"
    sequence_level = True
    signature = "<seq>/frame10.png"
    priority = 50

    @staticmethod
    def matches(path: Path) -> bool:
        return (path / "frame10.png").is_file() or ((path / "other-data").is_dir()
                                                    and (path / "other-gt-flow").is_dir())

    @classmethod
    def open_flow(cls, path: str | Path, **options: Any) -> FlowDataset:
        return MiddleburyFlowDataset(path, **options)
