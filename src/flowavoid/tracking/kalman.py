"""Multi-object tracking: a constant-velocity Kalman filter per obstacle, Hungarian assignment.

Each track's state is ``[cx, cy, log s, a, vx, vy, v_log_s]``: box centre (px), log of the box
scale ``s = sqrt(w * h)``, aspect ``a = w / h``, and their rates per second.  The rate of
``log s`` *is* the relative scale rate, so an approaching object's time to contact is simply
``1 / v_log_s`` seconds (for an object approaching at constant speed, image size grows as
``1 / distance``).

Assignment minimises ``1 - IoU`` plus a normalised centre distance (so small fast objects whose
boxes no longer overlap still match), gated, with :func:`scipy.optimize.linear_sum_assignment`.
A track is confirmed after ``min_hits`` matches and coasts on its prediction for up to
``max_misses`` missed frames.

**Persistence.**  A confirmed track that is still missed after that is not dropped: an object
that entered the view and stopped is still there, though motion can no longer see it.  The
track is *held* for ``hold_s`` seconds: its velocity is set to zero, its box and mask stay
where it was last seen (moved with the camera when the pipeline passes the ego-motion), and
it carries its appearance (a hue-saturation histogram of the frame inside its last mask, when
the pipeline passes the image).  When the object moves again, a detection near the held box
(``hold_center_gate`` box scales, a similar size) that also looks alike
(``min_appearance``) re-acquires the *same* ID.  Held tracks are reported (``Track.held``,
``misses`` counting the frames since the last match) so the planner still avoids them; after
``hold_s`` they die.  Identities are never reused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import Field

from flowavoid.settings import Settings, tunable
from flowavoid.tracking.base import TRACKERS, Tracker
from flowavoid.types import Detections, EgoMotion, Track

__all__ = ["KalmanTracker", "box_to_state", "state_to_box", "iou_matrix", "appearance_histogram",
           "appearance_similarity", "transform_box", "transform_boxes"]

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


def appearance_histogram(image: np.ndarray, mask: np.ndarray | None, box: np.ndarray) -> np.ndarray | None:
    """Hue-saturation histogram (16 x 4 bins, float32, sums to 1) of ``image`` (BGR) inside
    ``mask`` (same size), or inside ``box`` when there is no mask; None when empty."""
    import cv2

    h, w = image.shape[:2]
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(w, int(box[2]) + 1), min(h, int(box[3]) + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    hsv = cv2.cvtColor(np.ascontiguousarray(image[y0:y1, x0:x1]), cv2.COLOR_BGR2HSV)
    m = None
    if mask is not None and mask.shape == (h, w):
        m = mask[y0:y1, x0:x1].astype(np.uint8)
        if not m.any():
            return None
    hist = cv2.calcHist([hsv], [0, 1], m, [16, 4], [0, 180, 0, 256]).ravel().astype(np.float32)
    total = float(hist.sum())
    return hist / total if total > 0 else None


def appearance_similarity(a: np.ndarray | None, b: np.ndarray | None) -> float:
    """Bhattacharyya coefficient of two normalised histograms (1 = identical); 1.0 if either is unknown."""
    if a is None or b is None:
        return 1.0
    return float(np.sum(np.sqrt(a * b)))


#: Largest change of a box's size that one frame's camera motion may cause (factor per frame).
MAX_BOX_SCALE_STEP = 2.0
_FAR_PX = 1e6  # a corner mapped further than this from the origin: the homography is broken


def transform_box(box: np.ndarray, H: np.ndarray) -> np.ndarray:
    """``box`` (xyxy) moved by the homography ``H``: its centre mapped, its sides scaled by the
    square root of the area change of its mapped corners, its aspect kept; float32.

    Not the bounding box of the mapped corners: that grows under every rotation (a box rolled
    by 3 degrees and back sixty times, as a noisy gyro does to a held track, grew 400-fold), and
    it overflows where a corner maps to infinity.  The size changes by at most
    :data:`MAX_BOX_SCALE_STEP` per call; where ``H`` maps the centre to infinity or behind the
    camera or a million pixels away, or is not finite, the box stays where it was.
    """
    return transform_boxes(np.asarray(box, np.float64).reshape(1, 4), H)[0]


def transform_boxes(boxes: np.ndarray, H: np.ndarray) -> np.ndarray:
    """:func:`transform_box` of every row of ``boxes`` ``(N, 4)`` at once; ``(N, 4)`` float32."""
    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    x0, y0, x1, y1 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    corners = np.stack([np.stack([x0, y0], 1), np.stack([x1, y0], 1), np.stack([x1, y1], 1),
                        np.stack([x0, y1], 1), np.stack([(x0 + x1) / 2.0, (y0 + y1) / 2.0], 1)], 1)  # (N, 5, 2)
    M = np.asarray(H, np.float64)
    pts = corners @ M[:, :2].T + M[:, 2]  # (N, 5, 3)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        xy = pts[..., :2] / pts[..., 2:3]
        broken = ~np.isfinite(pts).all(axis=(1, 2)) | (pts[..., 2] <= 1e-9).any(axis=1)
        broken |= ~(np.abs(xy).max(axis=(1, 2)) <= _FAR_PX)
    quad = xy[:, :4]
    # Shoelace area of the mapped corners against the box's own.
    area = 0.5 * np.abs(np.sum(quad[..., 0] * np.roll(quad[..., 1], -1, axis=1), axis=1)
                        - np.sum(quad[..., 1] * np.roll(quad[..., 0], -1, axis=1), axis=1))
    before = np.maximum(1e-9, (x1 - x0) * (y1 - y0))
    with np.errstate(invalid="ignore"):
        scale = np.where(area > 0, np.sqrt(np.where(area > 0, area, 1.0) / before), 1.0)
    scale = np.clip(scale, 1.0 / MAX_BOX_SCALE_STEP, MAX_BOX_SCALE_STEP)
    hw, hh = 0.5 * (x1 - x0) * scale, 0.5 * (y1 - y0) * scale
    cx, cy = xy[:, 4, 0], xy[:, 4, 1]
    out = np.stack([cx - hw, cy - hh, cx + hw, cy + hh], 1)
    return np.where(broken[:, None], b, out).astype(np.float32)


class _Looks:
    """Colour histograms of one frame's detections, each computed once, when first asked for."""

    def __init__(self, image: np.ndarray | None, detections: Detections) -> None:
        self.image, self.detections = image, detections
        self._cache: dict[int, np.ndarray | None] = {}

    @property
    def known(self) -> bool:
        return self.image is not None

    def __getitem__(self, c: int) -> np.ndarray | None:
        if c not in self._cache:
            d = self.detections
            assert self.image is not None
            self._cache[c] = appearance_histogram(self.image, d.masks[c] if d.masks is not None else None, d.xyxy[c])
        return self._cache[c]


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
    #: Held (stopped, unseen) since this timestamp, or None while it is seen or coasting.
    held_since: float | None = None
    #: Hue-saturation histogram (float32, sums to 1) of the frame inside the last mask, or None.
    appearance: np.ndarray | None = None
    #: The last detection's mask (kept while held) and box (moved with the camera since).
    last_mask: np.ndarray | None = None
    last_box: np.ndarray | None = None


@TRACKERS.register("kalman", aliases=("sort",))
class KalmanTracker(Tracker):
    """Kalman filter + Hungarian assignment with stable IDs, image velocity, scale rate and TTC."""

    summary = "constant-velocity Kalman filter per obstacle, Hungarian assignment; TTC from scale rate"

    class Settings(Settings):
        min_hits: int = tunable(2, low=1, high=4, ge=1, description="matches before a track is confirmed")
        max_misses: int = tunable(2, low=0, high=4, ge=0, description="missed frames a track survives on its prediction")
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
        hold_s: float = Field(2.0, ge=0, description="a confirmed track missed beyond max_misses is held (stopped, still there) this long before it dies (0 = never held)")
        hold_min_hits: int = Field(0, ge=0, description="only a track matched at least this many times is held (0: min_hits); a flicker confirmed by two noisy frames is not an object that stopped")
        hold_center_gate: float = Field(2.0, gt=0, description="a held track re-acquires a detection within this many box scales ...")
        hold_size_ratio: float = Field(2.0, ge=1, description="... whose size differs by at most this factor ...")
        min_appearance: float = Field(0.5, ge=0, le=1, description="... and whose colour histogram matches at least this well (Bhattacharyya similarity; needs the image)")
        appearance_weight: float = Field(0.5, ge=0, description="where a track could take several detections (objects crossing), colour dissimilarity adds this much to the matching cost (needs the image; 0 = geometry only)")
        default_dt_s: float = Field(1 / 30, gt=0, description="frame interval when timestamps do not advance")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        self._tracks: list[_TrackState] = []
        self._next_id = 1
        self._last_t: float | None = None
        self._last_ego: EgoMotion | None = None

    def reset(self) -> None:
        self._tracks = []
        self._next_id = 1
        self._last_t = None
        self._last_ego = None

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
    def update(self, detections: Detections, timestamp_s: float, *, image: np.ndarray | None = None,
               ego: EgoMotion | None = None) -> tuple[Track, ...]:
        """Feed one frame's detections; ``image`` (BGR, the detections' frame) gives held tracks an
        appearance, ``ego`` moves held boxes with the camera."""
        s = self.settings
        dt = s.default_dt_s if self._last_t is None else timestamp_s - self._last_t
        if not math.isfinite(dt) or dt <= 0:
            dt = s.default_dt_s
        self._last_t = timestamp_s
        # ``ego`` maps this frame to the next; held boxes from the previous frame move by the last one.
        self._predict(dt, self._last_ego)
        self._last_ego = ego
        looks = _Looks(image, detections)  # each detection's colour histogram, computed once per frame
        matches = self._associate(detections, looks)
        matched_t = {r for r, _ in matches}
        matched_d = {c for _, c in matches}
        for r, c in matches:
            self._correct(self._tracks[r], detections, c, looks)
        for i, t in enumerate(self._tracks):
            if i not in matched_t:
                self._missed(t, timestamp_s)
        self._tracks = [t for t in self._tracks if self._alive(t, timestamp_s)]
        for c in range(len(detections)):
            if c not in matched_d:
                mask = detections.masks[c] if detections.masks is not None else None
                track = self._new_track(detections.xyxy[c], detections.kinds[c], float(detections.scores[c]), mask)
                track.detection_index = c
                track.last_mask = mask
                track.last_box = detections.xyxy[c].copy()
                self._measure_rate(track, detections, c)
                if image is not None:
                    track.appearance = appearance_histogram(image, mask, detections.xyxy[c])
                self._tracks.append(track)
        return tuple(self._emit(t, dt) for t in self._tracks)

    def _predict(self, dt: float, ego: EgoMotion | None) -> None:
        F, Q = self._F(dt), self._Q(dt)
        move = ego is not None and ego.valid and ego.matrix is not None
        if move:  # a stopped object stays put in the world: its image moves with the camera
            assert ego is not None and ego.matrix is not None
            self._move_boxes(ego.matrix)
        for t in self._tracks:
            if t.held_since is not None:
                t.age += 1
                continue
            t.x = F @ t.x
            t.P = F @ t.P @ F.T + Q
            t.age += 1

    def _move_boxes(self, H: np.ndarray) -> None:
        """Every track's last box, and the held tracks' states, moved with the camera (one call)."""
        last = [t for t in self._tracks if t.last_box is not None]
        held = [t for t in self._tracks if t.held_since is not None]
        if not last and not held:
            return
        boxes = [t.last_box for t in last] + [state_to_box(t.x) for t in held]
        moved = transform_boxes(np.asarray(boxes, np.float64).reshape(-1, 4), H)
        for t, box in zip(last, moved[:len(last)]):
            t.last_box = box
        for t, box in zip(held, moved[len(last):]):
            t.x[:4] = box_to_state(box)

    def _associate(self, detections: Detections, looks: _Looks) -> list[tuple[int, int]]:
        """Gated Hungarian assignment of detections to tracks (held ones: wider gate, same look)."""
        from scipy.optimize import linear_sum_assignment

        s = self.settings
        n_t, n_d = len(self._tracks), len(detections)
        if not n_t or not n_d:
            return []
        predicted = np.array([state_to_box(t.x) for t in self._tracks], np.float32).reshape(-1, 4)
        boxes = detections.xyxy
        iou = iou_matrix(predicted, boxes)
        pc = (predicted[:, :2] + predicted[:, 2:]) / 2.0
        dc = (boxes[:, :2] + boxes[:, 2:]) / 2.0
        area_t = np.maximum(1.0, (predicted[:, 2] - predicted[:, 0] + 1) * (predicted[:, 3] - predicted[:, 1] + 1))
        area_d = np.maximum(1.0, (boxes[:, 2] - boxes[:, 0] + 1) * (boxes[:, 3] - boxes[:, 1] + 1))
        scale = np.sqrt(area_t)
        dist = np.linalg.norm(pc[:, None, :] - dc[None, :, :], axis=2) / scale[:, None]
        cost = (1.0 - iou) + 0.5 * dist
        kinds_t = np.array([t.kind for t in self._tracks])
        kinds_d = np.array(detections.kinds)
        allowed = ((iou >= s.iou_gate) | (dist <= s.center_gate)) & (kinds_t[:, None] == kinds_d[None, :])
        held = np.array([t.held_since is not None for t in self._tracks])
        if held.any():
            ratio = np.sqrt(np.maximum(area_t[:, None] / area_d[None, :], area_d[None, :] / area_t[:, None]))
            near = (dist <= s.hold_center_gate) & (ratio <= s.hold_size_ratio) & (kinds_t[:, None] == kinds_d[None, :])
            for r in np.nonzero(held)[0]:
                for c in np.nonzero(near[r])[0]:
                    if looks.known and self._tracks[r].appearance is not None:
                        sim = appearance_similarity(self._tracks[r].appearance, looks[c])
                        near[r, c] = sim >= s.min_appearance
                        cost[r, c] += 1.0 - sim
            allowed[held] = near[held]
        if looks.known and s.appearance_weight > 0:
            self._ambiguous_by_look(cost, allowed & ~held[:, None], looks)
        cost = np.where(allowed, cost, 1e6)
        rows, cols = linear_sum_assignment(cost)
        return [(int(r), int(c)) for r, c in zip(rows, cols) if allowed[r, c]]

    def _ambiguous_by_look(self, cost: np.ndarray, allowed: np.ndarray, looks: _Looks) -> None:
        """Where a track could take several detections (or a detection several tracks), as when
        two objects cross or overlap, add ``appearance_weight * (1 - colour similarity)`` to the
        cost, in place: geometry alone swaps their identities."""
        w = self.settings.appearance_weight
        rows = allowed.sum(axis=1) >= 2
        cols = allowed.sum(axis=0) >= 2
        for r, c in zip(*np.nonzero(allowed & (rows[:, None] | cols[None, :]))):
            if self._tracks[r].appearance is not None:
                cost[r, c] += w * (1.0 - appearance_similarity(self._tracks[r].appearance, looks[c]))

    def _correct(self, t: _TrackState, detections: Detections, c: int, looks: _Looks) -> None:
        H, R = self._H(), self._R()
        if t.held_since is not None:  # moving again: restart the velocity estimate from zero
            t.held_since = None
            t.P[4:, 4:] = np.diag([100.0**2, 100.0**2, 1.0])
        z = box_to_state(detections.xyxy[c])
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
        t.last_mask = t.mask
        t.last_box = detections.xyxy[c].copy()
        if looks.known:
            look = looks[c]  # the detection's mask and box, as t.mask and t.last_box are now
            if look is not None:
                t.appearance = look if t.appearance is None else 0.7 * t.appearance + 0.3 * look

    def _missed(self, t: _TrackState, timestamp_s: float) -> None:
        s = self.settings
        t.misses += 1
        t.detection_index = -1
        t.mask = None
        if t.held_since is None and t.misses > s.max_misses and s.hold_s > 0 and t.hits >= max(s.min_hits, s.hold_min_hits):
            t.held_since = timestamp_s
            t.x[4:] = 0.0  # stopped: it stays where it was last seen
            if t.last_box is not None:
                t.x[:4] = box_to_state(t.last_box)
            t.rate_measured = None
        if t.held_since is not None:
            t.mask = t.last_mask

    def _alive(self, t: _TrackState, timestamp_s: float) -> bool:
        s = self.settings
        if t.held_since is not None:
            return timestamp_s - t.held_since <= s.hold_s + 1e-9
        return t.misses <= s.max_misses

    def _emit(self, t: _TrackState, dt: float) -> Track:
        s = self.settings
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
        return Track(
            track_id=t.track_id, box=state_to_box(t.x),
            velocity_pxpf=np.array([t.x[4] * dt, t.x[5] * dt], np.float32),
            scale_rate=rate, ttc_s=ttc, age=t.age, hits=t.hits, misses=t.misses, score=t.score,
            kind=t.kind, confirmed=t.hits >= s.min_hits, mask=t.mask, trail=tuple(t.trail),
            detection_index=t.detection_index, held=t.held_since is not None,
        )
