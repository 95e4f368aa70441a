"""Threat assessment: tracks (and looming regions) -> bearing, time to contact, corridor."""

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

    def assess(self, tracks: tuple[Track, ...], camera: CameraModel, ego: EgoMotion | None = None) -> tuple[Threat, ...]:
        cfg = self.config
        threats = []
        for track in tracks:
            if cfg.confirmed_only and not track.confirmed:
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
            threats.append(Threat(
                bearing_deg=bearing, elevation_deg=elevation, ttc_s=ttc, in_corridor=bool(in_corridor),
                confidence=confidence, source="looming" if track.kind == "looming" else "track",
                track_id=track.track_id, box=(x0, y0, x1, y1), size_deg=right - left,
            ))
        return tuple(threats)
