"""What a log records per frame, taken once from a pipeline result, and the log's lifecycle."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["ResultLog", "LoggedFrame", "LogGroup", "logged_frame"]


@dataclass(frozen=True)
class LoggedFrame:
    """One frame's loggable content, in the result's frame pixels.

    ``boxes`` are ``(N, 4)`` xyxy with ``labels`` (``"#3 TTC 1.8 s"``) and ``track_ids`` (-1 for a
    detection no track took up); ``ttc_s`` maps track id to time to contact (finite only).
    """

    index: int
    timestamp_s: float
    image: np.ndarray
    mask: np.ndarray | None
    boxes: np.ndarray
    labels: tuple[str, ...]
    track_ids: tuple[int, ...]
    foe: tuple[float, float] | None
    ttc_s: dict[int, float]
    command: dict[str, Any] | None
    #: A name the entities / topics go under (an evaluation's sequence name), "" for none.
    scope: str = ""


def logged_frame(result: Any, command: Any = None, scope: str = "") -> LoggedFrame:
    """The :class:`LoggedFrame` of a pipeline ``FrameResult`` (``command``: the one sent, if not the
    planner's; ``scope``: a name to log under, e.g. an evaluation's sequence)."""
    from flowavoid.viz.labels import format_ttc

    frame = result.frame
    boxes, labels, ids = [], [], []
    taken = set()
    ttc: dict[int, float] = {}
    for track in result.tracks:
        box = np.asarray(track.box, np.float64).reshape(-1)
        if box.size == 4 and np.isfinite(box).all():
            boxes.append(box)
            labels.append(f"#{track.track_id} {format_ttc(track.ttc_s)}")
            ids.append(int(track.track_id))
            taken.add(track.detection_index)
        if track.ttc_s is not None and math.isfinite(track.ttc_s) and track.ttc_s > 0:
            ttc[int(track.track_id)] = float(track.ttc_s)
    det = result.detections
    for i, (box, kind) in enumerate(zip(det.xyxy, det.kinds)):
        if i not in taken:
            boxes.append(np.asarray(box, np.float64))
            labels.append(str(kind))
            ids.append(-1)
    mask = None
    if det.masks is not None and len(det):
        mask = det.masks.any(axis=0)
    ego = result.ego
    foe = None
    if ego is not None and ego.foe is not None and all(math.isfinite(v) for v in ego.foe):
        foe = (float(ego.foe[0]), float(ego.foe[1]))
    cmd = command if command is not None else result.command
    return LoggedFrame(index=int(frame.index), timestamp_s=float(frame.timestamp_s), image=frame.image, mask=mask,
                       boxes=np.array(boxes, np.float64).reshape(-1, 4), labels=tuple(labels), track_ids=tuple(ids),
                       foe=foe, ttc_s=ttc, command=None if cmd is None else cmd.to_json(),
                       scope="/".join(part for part in str(scope).replace("\\", "/").split("/") if part))


class ResultLog:
    """Base of the log writers: ``log(result)`` per frame, then ``close()`` (or a ``with`` block)."""

    def log(self, result: Any, command: Any = None, scope: str = "") -> None:
        """Record one pipeline result (``command``: the command actually sent, when known; ``scope``:
        a name its entities / topics go under, such as an evaluation's sequence)."""
        if result is None:
            return
        self.write(logged_frame(result, command, scope))

    def write(self, item: LoggedFrame) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Finish the file; safe to call more than once."""

    def __enter__(self) -> ResultLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LogGroup(ResultLog):
    """Several logs fed together (none: ``log`` does nothing); closes each, also after an error."""

    def __init__(self, logs: list[ResultLog]) -> None:
        self.logs = list(logs)

    def log(self, result: Any, command: Any = None, scope: str = "") -> None:
        if result is None or not self.logs:
            return
        item = logged_frame(result, command, scope)
        for log in self.logs:
            log.write(item)

    def close(self) -> None:
        from contextlib import ExitStack

        with ExitStack() as stack:
            for log in self.logs:
                stack.callback(log.close)
