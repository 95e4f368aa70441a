"""Multi-object tracking: a constant-velocity Kalman filter per obstacle, Hungarian assignment.

Each track's state is ``[cx, cy, log s, a, vx, vy, v_log_s]``: box centre (px), log of the box
scale ``s = sqrt(w * h)``, aspect ``a = w / h``, and their rates per second.  The rate of
``log s`` *is* the relative scale rate, so an approaching object's time to contact is simply
``1 / v_log_s`` seconds (for an object approaching at constant speed, image size grows as
``1 / distance``).

Assignment minimises ``1 - IoU`` plus a normalised centre distance (so small fast objects whose
boxes no longer overlap still match), gated, with :func:`scipy.optimize.linear_sum_assignment`.
A track is confirmed after ``min_hits`` matches, coasts on its prediction for up to
``max_misses`` missed frames, then dies; identities are never reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import Field

from flowavoid.settings import Settings
from flowavoid.tracking.base import TRACKERS, Tracker
from flowavoid.types import Detections, Track

__all__ = ["KalmanTracker", "box_to_state", "state_to_box", "iou_matrix"]

_DIM = 7


def box_to_state(box: np.ndarray) -> np.ndarray:
    """xyxy -> measurement ``[cx, cy, log s, a]``."""
    x0, y0, x1, y1 = (float(v) for v in box)
    w, h = max(1.0, x1 - x0 + 1.0), max(1.0, y1 - y0 + 1.0)
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0, 0.5 * math.log(w * h), w / h])


def state_to_box(x: np.ndarray) -> np.ndarray:
    """State -> xyxy float32."""
    cx, cy, ls, a = x[0], x[1], x[2], max(1e-3, x[3])
    s = math.exp(ls)
    w, h = s * math.sqrt(a), s / math.sqrt(a)
    return np.array([cx - (w - 1) / 2.0, cy - (h - 1) / 2.0, cx + (w - 1) / 2.0, cy + (h - 1) / 2.0], np.float32)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box in ``a`` (N, 4) with every box in ``b`` (M, 4), inclusive pixel corners."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    ax0, ay0, ax1, ay1 = (a[:, i][:, None] for i in range(4))
    bx0, by0, bx1, by1 = (b[:, i][None, :] for i in range(4))
    iw = np.clip(np.minimum(ax1, bx1) - np.maximum(ax0, bx0) + 1, 0, None)
    ih = np.clip(np.minimum(ay1, by1) - np.maximum(ay0, by0) + 1, 0, None)
    inter = iw * ih
    area_a = (ax1 - ax0 + 1) * (ay1 - ay0 + 1)
    area_b = (bx1 - bx0 + 1) * (by1 - by0 + 1)
    return inter / np.maximum(area_a + area_b - inter, 1e-9)


@dataclass
class _TrackState:
    track_id: int
    x: np.ndarray
    P: np.ndarray
    kind: str
    score: float
    age: int = 1
    hits: int = 1
    misses: int = 0
    mask: np.ndarray | None = None
    trail: list[tuple[float, float]] = field(default_factory=list)
    detection_index: int = -1
    #: Smoothed approach rate (1 / time to contact, 1/s) from the detections' own TTC, or None.
    rate_measured: float | None = None


@TRACKERS.register("kalman", aliases=("sort",))
class KalmanTracker(Tracker):
    """Kalman filter + Hungarian assignment with stable IDs, image velocity, scale rate and TTC."""

    summary = "constant-velocity Kalman filter per obstacle, Hungarian assignment; TTC from scale rate"

    class Settings(Settings):
        min_hits: int = Field(2, ge=1, description="matches before a track is confirmed")
        max_misses: int = Field(2, ge=0, description="missed frames a track survives on its prediction")
        iou_gate: float = Field(0.05, ge=0, le=1, description="a match needs at least this IoU ...")
        center_gate: float = Field(1.0, gt=0, description="... or a centre distance below this many box scales")
        position_noise_px: float = Field(2.0, gt=0, description="measurement noise of the box centre, pixels")
        scale_noise: float = Field(0.08, gt=0, description="measurement noise of log scale")
        acceleration_pxps2: float = Field(400.0, gt=0, description="process noise: image acceleration, px/s^2")
        scale_acceleration: float = Field(2.0, gt=0, description="process noise: change of scale rate, 1/s^2")
        min_ttc_hits: int = Field(3, ge=1, description="matches before a track reports a time to contact")
        min_scale_rate: float = Field(0.05, ge=0, description="scale rates below this (1/s) mean not approaching")
        measured_ttc_gain: float = Field(0.8, gt=0, le=1, description="smoothing gain for the detections' own time-to-contact measurements")
        trail_length: int = Field(20, ge=0, description="centres kept for drawing the trail")
        default_dt_s: float = Field(1 / 30, gt=0, description="frame interval when timestamps do not advance")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        self._tracks: list[_TrackState] = []
        self._next_id = 1
        self._last_t: float | None = None

    def reset(self) -> None:
        self._tracks = []
        self._next_id = 1
        self._last_t = None

    # ------------------------------------------------------------------------------------
    def _F(self, dt: float) -> np.ndarray:
        F = np.eye(_DIM)
        F[0, 4] = F[1, 5] = F[2, 6] = dt
        return F

    def _Q(self, dt: float) -> np.ndarray:
        s = self.settings
        q = np.zeros((_DIM, _DIM))
        a = s.acceleration_pxps2
        for i, j in ((0, 4), (1, 5)):
            q[i, i] = 0.25 * dt**4 * a * a
            q[i, j] = q[j, i] = 0.5 * dt**3 * a * a
            q[j, j] = dt**2 * a * a
        b = s.scale_acceleration
        q[2, 2] = 0.25 * dt**4 * b * b
        q[2, 6] = q[6, 2] = 0.5 * dt**3 * b * b
        q[6, 6] = dt**2 * b * b
        q[3, 3] = 1e-4
        return q

    def _R(self) -> np.ndarray:
        s = self.settings
        return np.diag([s.position_noise_px**2, s.position_noise_px**2, s.scale_noise**2, 0.05**2])

    @staticmethod
    def _H() -> np.ndarray:
        H = np.zeros((4, _DIM))
        H[0, 0] = H[1, 1] = H[2, 2] = H[3, 3] = 1.0
        return H

    def _new_track(self, box: np.ndarray, kind: str, score: float, mask: np.ndarray | None) -> _TrackState:
        z = box_to_state(box)
        x = np.zeros(_DIM)
        x[:4] = z
        P = np.diag([4.0, 4.0, 0.05, 0.01, 100.0**2, 100.0**2, 1.0])
        t = _TrackState(self._next_id, x, P, kind, score, mask=mask, trail=[(z[0], z[1])])
        self._next_id += 1
        return t

    def _measure_rate(self, t: _TrackState, detections: Detections, c: int) -> None:
        if detections.ttc_s is None:
            return
        ttc = float(detections.ttc_s[c])
        r = 1.0 / ttc if (math.isfinite(ttc) and ttc > 0) else 0.0
        a = self.settings.measured_ttc_gain
        t.rate_measured = r if t.rate_measured is None else a * r + (1 - a) * t.rate_measured

    # ------------------------------------------------------------------------------------
    def update(self, detections: Detections, timestamp_s: float) -> tuple[Track, ...]:
        from scipy.optimize import linear_sum_assignment

        s = self.settings
        dt = s.default_dt_s if self._last_t is None else timestamp_s - self._last_t
        if not math.isfinite(dt) or dt <= 0:
            dt = s.default_dt_s
        self._last_t = timestamp_s
        F = self._F(dt)
        H = self._H()
        R = self._R()
        Q = self._Q(dt)
        for t in self._tracks:
            t.x = F @ t.x
            t.P = F @ t.P @ F.T + Q
            t.age += 1
        predicted = np.array([state_to_box(t.x) for t in self._tracks], np.float32).reshape(-1, 4)
        boxes = detections.xyxy
        n_t, n_d = len(self._tracks), len(detections)
        matches: list[tuple[int, int]] = []
        if n_t and n_d:
            iou = iou_matrix(predicted, boxes)
            pc = (predicted[:, :2] + predicted[:, 2:]) / 2.0
            dc = (boxes[:, :2] + boxes[:, 2:]) / 2.0
            scale = np.sqrt(np.maximum(1.0, (predicted[:, 2] - predicted[:, 0] + 1) * (predicted[:, 3] - predicted[:, 1] + 1)))
            dist = np.linalg.norm(pc[:, None, :] - dc[None, :, :], axis=2) / scale[:, None]
            cost = (1.0 - iou) + 0.5 * dist
            kinds_t = np.array([t.kind for t in self._tracks])
            kinds_d = np.array(detections.kinds)
            allowed = ((iou >= s.iou_gate) | (dist <= s.center_gate)) & (kinds_t[:, None] == kinds_d[None, :])
            cost = np.where(allowed, cost, 1e6)
            rows, cols = linear_sum_assignment(cost)
            matches = [(int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c]]
        matched_t = {r for r, _ in matches}
        matched_d = {c for _, c in matches}
        for r, c in matches:
            t = self._tracks[r]
            z = box_to_state(boxes[c])
            y = z - H @ t.x
            S = H @ t.P @ H.T + R
            K = t.P @ H.T @ np.linalg.inv(S)
            t.x = t.x + K @ y
            t.P = (np.eye(_DIM) - K @ H) @ t.P
            t.hits += 1
            t.misses = 0
            t.score = float(detections.scores[c])
            t.detection_index = c
            self._measure_rate(t, detections, c)
            t.mask = detections.masks[c] if detections.masks is not None else None
        for i, t in enumerate(self._tracks):
            if i not in matched_t:
                t.misses += 1
                t.mask = None
                t.detection_index = -1
        self._tracks = [t for t in self._tracks if t.misses <= s.max_misses]
        for c in range(n_d):
            if c not in matched_d:
                track = self._new_track(boxes[c], detections.kinds[c], float(detections.scores[c]),
                                        detections.masks[c] if detections.masks is not None else None)
                track.detection_index = c
                self._measure_rate(track, detections, c)
                self._tracks.append(track)
        out = []
        for t in self._tracks:
            cx, cy = float(t.x[0]), float(t.x[1])
            if s.trail_length:
                t.trail.append((cx, cy))
                del t.trail[:-s.trail_length]
            rate = float(t.x[6])
            if t.rate_measured is not None:
                # The detections measure the approach directly (flow expansion, looming): that
                # leads the box-scale estimate, which lags behind a filter's smoothing.
                ttc = 1.0 / t.rate_measured if t.rate_measured > s.min_scale_rate else math.inf
            else:
                ttc = 1.0 / rate if (t.hits >= s.min_ttc_hits and rate > s.min_scale_rate) else math.inf
            out.append(Track(
                track_id=t.track_id, box=state_to_box(t.x),
                velocity_pxpf=np.array([t.x[4] * dt, t.x[5] * dt], np.float32),
                scale_rate=rate, ttc_s=ttc, age=t.age, hits=t.hits, misses=t.misses, score=t.score,
                kind=t.kind, confirmed=t.hits >= s.min_hits, mask=t.mask, trail=tuple(t.trail),
                detection_index=t.detection_index,
            ))
        return tuple(out)
