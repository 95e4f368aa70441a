"""The tracker interface and its registry."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

import numpy as np

from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import Detections, EgoMotion, Track

__all__ = ["Tracker", "TRACKERS", "NoTracker"]

TRACKERS: Registry[Tracker] = Registry(
    "tracker", builtin_modules=("flowavoid.tracking.base", "flowavoid.tracking.kalman"),
)


class Tracker(Configurable, ABC):
    """Base class of multi-object trackers."""

    summary: ClassVar[str] = ""

    @abstractmethod
    def update(self, detections: Detections, timestamp_s: float, *, image: np.ndarray | None = None,
               ego: EgoMotion | None = None) -> tuple[Track, ...]:
        """Feed one frame's detections; return the live tracks.

        ``image`` (BGR, the frame the detections are in) and ``ego`` (the camera's motion to the
        next frame) are optional: trackers that keep appearance or move unseen objects with the
        camera use them.
        """

    @abstractmethod
    def reset(self) -> None:
        """Drop every track; identities restart."""


@TRACKERS.register("none")
class NoTracker(Tracker):
    """Every detection is a fresh one-frame track (the study had no tracking)."""

    summary = "no tracking: each detection becomes a one-frame track"

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        self._next_id = 1

    def update(self, detections: Detections, timestamp_s: float, *, image: np.ndarray | None = None,
               ego: EgoMotion | None = None) -> tuple[Track, ...]:
        tracks = []
        for i, det in enumerate(detections):
            # Without tracking every detection stands on its own: confirmed at once.
            tracks.append(Track(self._next_id, det.box.copy(), np.zeros(2, np.float32), kind=det.kind,
                                score=det.score, mask=det.mask, confirmed=True, detection_index=i))
            self._next_id += 1
        return tuple(tracks)

    def reset(self) -> None:
        self._next_id = 1
