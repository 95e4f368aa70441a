"""A run or flight as a Rerun recording (``rerun-sdk``, the ``rerun`` extra).

Entities (under the scope's name when one is given, e.g. ``bear/camera/image`` for an
evaluation's sequence), all on the ``frame`` (sequence) and ``time`` (the frame's timestamp) timelines:
``camera/image``, ``camera/mask`` (segmentation: 1 = detected), ``camera/boxes`` (labels
``"#3 TTC 1.8 s"``, class id = track id), ``camera/foe``, ``ttc/<track id>`` (scalar, seconds),
``command/label`` (text) and ``command/forward_mps``, ``command/lateral_mps``, ``command/yaw_rate_dps``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import MissingDependencyError
from flowavoid.logs.base import LoggedFrame, ResultLog

__all__ = ["RerunLog"]


def _rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise MissingDependencyError("rerun-sdk", "rerun", "--rerun (a Rerun recording)") from None
    return rr


class RerunLog(ResultLog):
    """Write to ``path`` (``.rrd``), or with ``path=None`` spawn (or connect to) a Rerun viewer."""

    def __init__(self, path: Path | None, *, application_id: str = "flowavoid") -> None:
        rr = _rerun()
        os.environ.setdefault("RERUN_ANALYTICS", "0")  # nothing leaves the machine
        self.path = path
        self._rr = rr
        self._rec = rr.RecordingStream(application_id)
        if path is None:
            self._rec.spawn()
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._rec.save(str(path))
        self.frames_logged = 0
        self._closed = False

    def write(self, item: LoggedFrame) -> None:
        rr, rec = self._rr, self._rec
        root = f"{item.scope}/" if item.scope else ""
        rec.set_time("frame", sequence=item.index)
        rec.set_time("time", duration=item.timestamp_s)
        rec.log(f"{root}camera/image", rr.Image(item.image[..., ::-1]))
        if item.mask is not None:
            rec.log(f"{root}camera/mask", rr.SegmentationImage(item.mask.astype(np.uint8)))
        rec.log(f"{root}camera/boxes", rr.Boxes2D(array=item.boxes, array_format=rr.Box2DFormat.XYXY,
                                                  labels=list(item.labels),
                                                  class_ids=[max(0, i) for i in item.track_ids]))
        if item.foe is not None:
            rec.log(f"{root}camera/foe", rr.Points2D([item.foe], radii=4.0, labels=["FOE"]))
        for track_id, ttc in item.ttc_s.items():
            rec.log(f"{root}ttc/{track_id}", rr.Scalars([ttc]))
        if item.command is not None:
            c = item.command
            rec.log(f"{root}command/label", rr.TextLog(f"{c.get('label')} {c.get('reason') or ''}".strip()))
            for key in ("forward_mps", "lateral_mps", "yaw_rate_dps"):
                if isinstance(c.get(key), (int, float)):
                    rec.log(f"{root}command/{key}", rr.Scalars([float(c[key])]))
        self.frames_logged += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._rec.flush()
        self._rec.disconnect()
