"""Sparse optical flow: Shi-Tomasi corners tracked by pyramidal Lucas-Kanade.

The one built-in sparse backend, ``pyrlk``, defaults to the parameters of the study the
project grew from (``goodFeaturesToTrack`` with 100 corners, quality 0.3, distance 7, block 7;
``calcOpticalFlowPyrLK`` with a 15x15 window, 2 pyramid levels, 10 iterations / 0.03 px).  It
adds what the study lacked:

* a forward-backward consistency check: each point is tracked back from the next frame, and
  points whose round trip misses the start by more than ``fb_threshold_px`` get status False;
* in streaming mode (:meth:`PyrLKFlow.update`) the tracked points are carried from frame to
  frame, and new corners are detected -- away from the surviving ones -- when fewer than
  ``min_points`` survive.
"""

from __future__ import annotations

import logging
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, model_validator

from flowavoid.errors import ShapeError
from flowavoid.flow.base import FLOW_BACKENDS, ImageLike, SparseFlowBackend, check_image, as_gray
from flowavoid.settings import Settings
from flowavoid.types import Frame, SparseFlow

__all__ = ["PyrLKFlow"]

logger = logging.getLogger(__name__)


@FLOW_BACKENDS.register("pyrlk")
class PyrLKFlow(SparseFlowBackend):
    """Shi-Tomasi corners tracked by pyramidal Lucas-Kanade, with a forward-backward check.

    ``compute(prev, next, points=None)`` is stateless: it tracks ``points`` (``(N, 2)`` x, y
    pixels in ``prev``), or corners detected afresh on ``prev`` when ``points`` is None.
    ``update(frame)`` keeps the surviving points across frames and tops them up with new corners
    when fewer than ``min_points`` remain.

    Attributes
    ----------
    redetections:
        How many times :meth:`update` detected corners (the first frame included); reset by
        :meth:`reset`.
    """

    kind: ClassVar[str] = "sparse"
    summary: ClassVar[str] = ("Shi-Tomasi corners + pyramidal Lucas-Kanade, forward-backward checked, "
                              "points kept across frames (the study's sparse method)")
    #: Smallest image (height, width) in pixels this backend accepts.
    min_size_px: ClassVar[tuple[int, int]] = (8, 8)

    class Settings(Settings):
        max_corners: int = Field(100, ge=1, le=100_000,
                                 description="Most corners Shi-Tomasi detection returns (cv2 maxCorners)")
        quality_level: float = Field(0.3, gt=0.0, lt=1.0,
                                     description="Weakest corner kept, as a fraction of the strongest corner's "
                                                 "score (cv2 qualityLevel)")
        min_distance_px: float = Field(7.0, ge=0.0, le=1000.0,
                                       description="Minimum distance between detected corners, pixels (cv2 minDistance)")
        block_size: int = Field(7, ge=2, le=63,
                                description="Side of the neighbourhood the corner score is averaged over, pixels "
                                            "(cv2 blockSize)")
        win_size_px: int = Field(15, ge=3, le=255,
                                 description="Side of the square Lucas-Kanade search window at each pyramid level, "
                                             "pixels (cv2 winSize)")
        max_level: int = Field(2, ge=0, le=10,
                               description="Pyramid levels above the full-resolution image; 0 = no pyramid "
                                           "(cv2 maxLevel)")
        max_iterations: int = Field(10, ge=1, le=1000,
                                    description="Most Lucas-Kanade iterations per pyramid level (criteria COUNT)")
        epsilon: float = Field(0.03, gt=0.0, le=10.0,
                               description="Lucas-Kanade stops once an iteration moves the point less than this, "
                                           "pixels (criteria EPS)")
        min_eig_threshold: float = Field(1e-4, gt=0.0, le=1.0,
                                         description="Points whose gradient matrix's smaller eigenvalue (divided by the "
                                                     "window area) is below this are dropped as untrackable "
                                                     "(cv2 minEigThreshold)")
        fb_check: bool = Field(True, description="Track every point back from the next frame and reject points whose "
                                                 "round trip misses the start by more than fb_threshold_px")
        fb_threshold_px: float = Field(1.0, gt=0.0, le=100.0,
                                       description="Largest forward-backward round-trip error accepted, pixels")
        min_points: int | None = Field(None, ge=0, le=100_000,
                                       description="update() detects new corners when fewer tracked points than this "
                                                   "survive; None = half of max_corners; 0 = never re-detect")

        @model_validator(mode="after")
        def _min_points_within_max_corners(self) -> PyrLKFlow.Settings:
            if self.min_points is not None and self.min_points > self.max_corners:
                raise ValueError(f"min_points ({self.min_points}) must not exceed max_corners ({self.max_corners})")
            return self

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        import cv2

        s = self.settings
        self._lk_params: dict[str, Any] = dict(
            winSize=(s.win_size_px, s.win_size_px),
            maxLevel=s.max_level,
            criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, s.max_iterations, s.epsilon),
            minEigThreshold=s.min_eig_threshold,
        )
        self._prev_gray: np.ndarray | None = None
        self._points = np.zeros((0, 2), np.float32)
        self.redetections = 0

    @property
    def min_points(self) -> int:
        """The effective re-detection threshold (``min_points``, or half of ``max_corners``)."""
        s = self.settings
        return s.max_corners // 2 if s.min_points is None else s.min_points

    # ----------------------------------------------------------------------------------------
    # Public interface
    # ----------------------------------------------------------------------------------------

    def compute(self, prev: ImageLike, nxt: ImageLike, points: np.ndarray | None = None) -> SparseFlow:  # type: ignore[override]
        """Track ``points`` from ``prev`` to ``nxt``.

        Parameters
        ----------
        prev, nxt:
            Frames or ``(H, W)`` / ``(H, W, 3)`` uint8 arrays of one size.
        points:
            ``(N, 2)`` x, y pixel positions in ``prev``; None detects Shi-Tomasi corners on
            ``prev``.

        Returns
        -------
        SparseFlow
            ``status`` is True where Lucas-Kanade converged, the point stayed inside the image
            and (with ``fb_check``) the round trip closed within ``fb_threshold_px``;
            ``error`` is Lucas-Kanade's mean absolute patch difference (NaN where it failed).
        """
        self.check_pair(prev, nxt)
        g0 = self._gray(prev, "prev")
        g1 = self._gray(nxt, "next")
        pts = self._detect(g0) if points is None else self._check_points(points)
        return self._track(g0, g1, pts)

    def update(self, frame: ImageLike) -> SparseFlow | None:  # type: ignore[override]
        """Track the kept points into ``frame``; None for the first frame.

        Points that fail tracking are dropped; when fewer than ``min_points`` remain, corners
        are detected on the previous frame away from the survivors (at least
        ``min_distance_px``) to bring the set back to ``max_corners`` before tracking.
        A frame of another size than the previous one raises :class:`ShapeError` and starts
        the stream again from that frame.
        """
        gray = self._gray(frame, "frame")
        prev, self._prev_gray = self._prev_gray, gray
        if prev is None:
            self._points = self._detect(gray)
            self.redetections += 1
            return None
        if prev.shape != gray.shape:
            self._points = self._detect(gray)
            self.redetections += 1
            raise ShapeError(f"{self.name}: frame is {gray.shape[1]}x{gray.shape[0]} but the previous frame was "
                             f"{prev.shape[1]}x{prev.shape[0]}; frames of one stream must have one size")
        pts = self._points
        if len(pts) < self.min_points:
            fresh = self._detect(prev, existing=pts, max_new=self.settings.max_corners - len(pts))
            pts = np.concatenate([pts, fresh]) if len(fresh) else pts
            self.redetections += 1
            logger.debug("%s: %d points survived, detected %d new", self.name, len(self._points), len(fresh))
        flow = self._track(prev, gray, pts)
        self._points = flow.next_points[flow.status].copy()
        return flow

    def reset(self) -> None:
        """Forget the previous frame and the tracked points."""
        super().reset()
        self._prev_gray = None
        self._points = np.zeros((0, 2), np.float32)
        self.redetections = 0

    @property
    def tracked_points(self) -> np.ndarray:
        """``(N, 2)`` float32 copy of the points carried to the next :meth:`update`."""
        return self._points.copy()

    # ----------------------------------------------------------------------------------------
    # Internals
    # ----------------------------------------------------------------------------------------

    def _gray(self, image: ImageLike, what: str) -> np.ndarray:
        arr = check_image(image, f"{self.name}: {what}")
        min_h, min_w = self.min_size_px
        if arr.shape[0] < min_h or arr.shape[1] < min_w:
            raise ShapeError(f"{self.name}: {what}: expected at least {min_w}x{min_h} pixels, "
                             f"got {arr.shape[1]}x{arr.shape[0]}")
        gray = as_gray(image, f"{self.name}: {what}")
        if not isinstance(image, Frame) and gray is image:
            gray = gray.copy()  # kept across frames: the caller may reuse its buffer
        return gray

    def _check_points(self, points: Any) -> np.ndarray:
        if not isinstance(points, np.ndarray):
            raise ShapeError(f"{self.name}: points: expected an (N, 2) numpy array, got {type(points).__name__}")
        if points.ndim != 2 or points.shape[1] != 2:
            raise ShapeError(f"{self.name}: points: expected shape (N, 2) x, y, got {points.shape}")
        if not np.issubdtype(points.dtype, np.number):
            raise ShapeError(f"{self.name}: points: expected numbers, got dtype {points.dtype}")
        pts = np.array(points, dtype=np.float32)  # a copy: never hand the caller's array to OpenCV
        if not np.all(np.isfinite(pts)):
            raise ShapeError(f"{self.name}: points: expected finite coordinates, got NaN or inf")
        return pts

    def _detect(self, gray: np.ndarray, existing: np.ndarray | None = None, max_new: int | None = None) -> np.ndarray:
        """Shi-Tomasi corners ``(N, 2)`` float32, at least ``min_distance_px`` from ``existing``."""
        import cv2

        s = self.settings
        limit = s.max_corners if max_new is None else max_new
        if limit < 1:
            return np.zeros((0, 2), np.float32)
        mask = None
        if existing is not None and len(existing):
            mask = np.full(gray.shape, 255, np.uint8)
            radius = max(1, int(round(s.min_distance_px)))
            for x, y in np.rint(existing).astype(np.int64):
                cv2.circle(mask, (int(x), int(y)), radius, 0, -1)
        corners = cv2.goodFeaturesToTrack(gray, maxCorners=limit, qualityLevel=s.quality_level,
                                          minDistance=s.min_distance_px, mask=mask, blockSize=s.block_size)
        if corners is None:
            return np.zeros((0, 2), np.float32)
        return corners.reshape(-1, 2).astype(np.float32)

    def _track(self, g0: np.ndarray, g1: np.ndarray, pts: np.ndarray) -> SparseFlow:
        import cv2

        n = len(pts)
        if n == 0:
            return SparseFlow.empty(self.name)
        p0 = pts.reshape(-1, 1, 2)
        p1, st, err = cv2.calcOpticalFlowPyrLK(g0, g1, p0, None, **self._lk_params)
        nxt = p1.reshape(-1, 2).astype(np.float32)
        tracked = st.reshape(-1).astype(bool)
        finite = np.all(np.isfinite(nxt), axis=1)
        nxt[~finite] = pts[~finite]
        h, w = g0.shape
        inside = (nxt[:, 0] >= 0) & (nxt[:, 0] <= w - 1) & (nxt[:, 1] >= 0) & (nxt[:, 1] <= h - 1)
        status = tracked & finite & inside
        if self.settings.fb_check and np.any(status):
            back, st_back, _ = cv2.calcOpticalFlowPyrLK(g1, g0, nxt.reshape(-1, 1, 2), None, **self._lk_params)
            round_trip_px = np.linalg.norm(back.reshape(-1, 2) - pts, axis=1)
            status &= st_back.reshape(-1).astype(bool) & (round_trip_px <= self.settings.fb_threshold_px)
        error = err.reshape(-1).astype(np.float32)
        error[~tracked] = np.nan
        return SparseFlow(pts.copy(), nxt, status, error, self.name)
