"""Threat assessment: tracks (and looming regions) -> bearing, time to contact, corridor.

Two near-field rules (issue 10) sit beside the time to contact:

* a threat in the corridor that is large in the view (``close_size_deg`` wide or more) and whose
  time to contact is unknown is ``close``: an object that fills the view and holds still has no
  expansion to time, and that means close, never clear;
* :meth:`ThreatAssessor.corridor_occupancy` is the fraction of the flight corridor that
  confirmed obstacles cover together (a hand split into several boxes still fills it).
"""

from __future__ import annotations

import math

import numpy as np

from flowavoid.config import ThreatConfig
from flowavoid.types import CameraModel, EgoMotion, Threat, Track

__all__ = ["ThreatAssessor"]


class ThreatAssessor:
    """Stateless: every frame's threats come from that frame's tracks."""

    def __init__(self, config: ThreatConfig | None = None) -> None:
        self.config = config or ThreatConfig()

    def reset(self) -> None:  # symmetry with the stateful stages
        pass

    def corridor_box(self, camera: CameraModel) -> tuple[float, float, float, float]:
        """The flight corridor in pixels ``(x0, y0, x1, y1)``, clipped to the image."""
        from flowavoid.egomotion.looming import corridor_box

        return corridor_box(camera, self.config.corridor_half_width_deg, self.config.corridor_half_height_deg)

    def _counts(self, track: Track) -> bool:
        """Whether ``track`` may be a threat: confirmed (``confirmed_only``) and matched
        ``min_hits`` times, unless its time to contact is under ``min_hits_unless_ttc_s``."""
        cfg = self.config
        if cfg.confirmed_only and not track.confirmed:
            return False
        if track.hits >= cfg.min_hits:
            return True
        return 0.0 < track.ttc_s < cfg.min_hits_unless_ttc_s

    def corridor_occupancy(self, tracks: tuple[Track, ...], camera: CameraModel) -> float:
        """Fraction ``[0, 1]`` of the corridor covered by the union of the obstacles' boxes.

        Counts the tracks that would be threats (confirmed ones when ``confirmed_only``, matched
        ``min_hits`` times), including those coasting on their prediction (an object that stopped).
        """
        x0, y0, x1, y1 = self.corridor_box(camera)
        cx0, cy0 = int(math.floor(x0)), int(math.floor(y0))
        cw, ch = int(math.ceil(x1)) - cx0 + 1, int(math.ceil(y1)) - cy0 + 1
        if cw <= 0 or ch <= 0:
            return 0.0
        covered = np.zeros((ch, cw), bool)
        for track in tracks:
            if not self._counts(track):
                continue
            bx0, by0, bx1, by1 = (float(v) for v in track.box)
            c0, c1 = max(0, int(math.floor(bx0)) - cx0), min(cw, int(math.ceil(bx1)) - cx0 + 1)
            r0, r1 = max(0, int(math.floor(by0)) - cy0), min(ch, int(math.ceil(by1)) - cy0 + 1)
            if c1 > c0 and r1 > r0:
                covered[r0:r1, c0:c1] = True
        return float(covered.mean())

    def assess(self, tracks: tuple[Track, ...], camera: CameraModel, ego: EgoMotion | None = None) -> tuple[Threat, ...]:
        cfg = self.config
        threats = []
        for track in tracks:
            if not self._counts(track):
                continue  # one-frame flickers are not obstacles; a real one is confirmed next frame
            x0, y0, x1, y1 = (float(v) for v in track.box)
            cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
            bearing = float(camera.bearing_deg(cx))
            elevation = float(camera.elevation_deg(cy))
            left, right = float(camera.bearing_deg(x0)), float(camera.bearing_deg(x1))
            top, bottom = float(camera.elevation_deg(y0)), float(camera.elevation_deg(y1))
            # In the corridor when the box's angular extent overlaps the corridor rectangle.
            in_corridor = (left <= cfg.corridor_half_width_deg and right >= -cfg.corridor_half_width_deg
                           and bottom <= cfg.corridor_half_height_deg and top >= -cfg.corridor_half_height_deg)
            ttc = track.ttc_s if track.ttc_s > 0 else math.inf
            if math.isfinite(ttc) and ttc > cfg.max_ttc_s:
                ttc = math.inf
            confidence = float(np.clip(track.score * min(1.0, track.hits / 3.0), 0.0, 1.0))
            if confidence < cfg.min_confidence:
                continue
            size = right - left
            threats.append(Threat(
                bearing_deg=bearing, elevation_deg=elevation, ttc_s=ttc, in_corridor=bool(in_corridor),
                confidence=confidence, source="looming" if track.kind == "looming" else "track",
                track_id=track.track_id, box=(x0, y0, x1, y1), size_deg=size,
                close=bool(in_corridor and not math.isfinite(ttc) and size >= cfg.close_size_deg),
            ))
        return tuple(threats)
