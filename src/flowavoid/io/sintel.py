"""The MPI-Sintel training layout (Butler et al., ECCV 2012).

::

    <root>/clean/<seq>/frame_0001.png ...       rendering passes ("clean", "final", "albedo")
    <root>/flow/<seq>/frame_0001.flo ...        flow from frame N to frame N + 1
    <root>/invalid/<seq>/frame_0001.png ...     white = flow invalid      (optional, per frame)
    <root>/occlusions/<seq>/frame_0001.png ...  white = occluded in N + 1 (optional, per frame)

``<root>`` may also be the folder that holds ``training/``.  One pair per flow file, named
``<seq>/frame_%04d``; a pair's ``occluded`` is None where its occlusion mask is absent, and
pixels white in its invalid mask are not valid.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flowavoid.errors import FormatError
from flowavoid.io.base import DATASET_FORMATS, DatasetFormat, FlowDataset, FlowPairRef
from flowavoid.io.util import list_files, natural_key, subdirs
from flowavoid.io.flo import read_flo

__all__ = ["SintelFlowDataset"]

_FRAME_RE = re.compile(r"^frame_(\d+)$")


class SintelFlowDataset(FlowDataset):
    """Sintel training pairs.

    Parameters
    ----------
    root:
        The ``training`` folder (holding ``clean/``, ``final/``, ``flow/``) or its parent.
    pass_name:
        Which rendering to read the images from: ``"clean"`` or ``"final"``.
    sequences:
        Only these sequences (in this order); None = every sequence of ``flow/``.

    Raises
    ------
    FormatError
        ``flow/`` or the pass folder is missing, a requested sequence has no flow, or a flow
        file has no matching first or second frame.
    """

    format = "sintel"

    def __init__(self, root: str | Path, *, pass_name: str = "clean", sequences: Sequence[str] | None = None) -> None:
        self.pass_name = pass_name
        self._wanted = None if sequences is None else list(sequences)
        super().__init__(root)

    def _expected_layout(self) -> str:
        return f"{self.pass_name}/<seq>/frame_%04d.png and flow/<seq>/frame_%04d.flo"

    def _scan(self) -> list[FlowPairRef]:
        base = self.root
        if not (base / "flow").is_dir() and (base / "training" / "flow").is_dir():
            base = base / "training"
        flow_root = base / "flow"
        pass_root = base / self.pass_name
        if not flow_root.is_dir():
            raise FormatError(f"{base}: no flow/ folder; expected the Sintel training layout "
                              f"(the test set has no ground truth)")
        if not pass_root.is_dir():
            passes = [d.name for d in subdirs(base) if d.name not in ("flow", "invalid", "occlusions")]
            raise FormatError(f"{base}: no {self.pass_name}/ folder for pass {self.pass_name!r}; "
                              f"found: {', '.join(passes) or '(none)'}")
        available = [d.name for d in subdirs(flow_root)]
        names = available if self._wanted is None else self._wanted
        refs: list[FlowPairRef] = []
        for seq in names:
            seq_flow = flow_root / seq
            if not seq_flow.is_dir():
                raise FormatError(f"{seq_flow}: missing; expected ground-truth flow for Sintel sequence {seq!r} "
                                  f"(found: {', '.join(available) or '(none)'})")
            flows = list_files(seq_flow, (".flo",))
            if not flows:
                raise FormatError(f"{seq_flow}: no .flo files; expected flow/{seq}/frame_%04d.flo")
            for flow_path in sorted(flows, key=lambda p: natural_key(p.stem)):
                m = _FRAME_RE.match(flow_path.stem)
                if m is None:
                    raise FormatError(f"{flow_path}: unexpected name; expected frame_%04d.flo")
                number = int(m.group(1))
                digits = len(m.group(1))
                image1 = pass_root / seq / f"{flow_path.stem}.png"
                image2 = pass_root / seq / f"frame_{number + 1:0{digits}d}.png"
                for path, what in ((image1, "first frame"), (image2, "second frame")):
                    if not path.is_file():
                        raise FormatError(f"{path}: missing ({what} of the pair whose flow is {flow_path})")
                invalid = base / "invalid" / seq / f"{flow_path.stem}.png"
                occl = base / "occlusions" / seq / f"{flow_path.stem}.png"
                refs.append(FlowPairRef(
                    name=f"{seq}/{flow_path.stem}", sequence=seq, index=number - 1,
                    image1_path=image1, image2_path=image2, flow_path=flow_path, flow_reader=read_flo,
                    invalid_path=invalid if invalid.is_file() else None,
                    occlusion_path=occl if occl.is_file() else None,
                ))
        return refs


@DATASET_FORMATS.register("sintel")
class SintelFormat(DatasetFormat):
    """MPI-Sintel: ``clean/`` or ``final/`` + ``flow/`` (also inside ``training/``)."""

    kind = "flow"
    signature = "clean/ or final/ + flow/"
    priority = 30

    @staticmethod
    def matches(path: Path) -> bool:
        return ((path / "clean").is_dir() or (path / "final").is_dir()) and (path / "flow").is_dir()

    @classmethod
    def open_flow(cls, path: str | Path, **options: Any) -> FlowDataset:
        return SintelFlowDataset(path, **options)
