"""Typed values handed between the pipeline's stages.

Every hand-off between stages is one of these dataclasses.  They validate themselves on
construction and raise :class:`~flowavoid.errors.ShapeError` ("expected X, got Y") for bad
arrays.  Conventions, used everywhere in the package:

* Images are ``(H, W, 3)`` ``uint8`` **BGR** (OpenCV order); sources convert at their edge.
* Image coordinates: x to the right, y down, origin at the top-left pixel's centre, in pixels.
* Flow fields are ``(H, W, 2)`` ``float32``; channel 0 is x, channel 1 is y, in pixels per frame
  (from this frame to the next).
* Boxes are ``xyxy`` float32 pixels: ``(x_min, y_min, x_max, y_max)`` with *inclusive* corners
  (a box from column 0 to column 9 is 10 pixels wide), as connected components give them.
* Vehicle body frame: forward (+), right (+), up (+); yaw rate positive turning right
  (clockwise seen from above), in degrees per second.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from flowavoid.errors import ShapeError

__all__ = [
    "Frame",
    "FlowField",
    "SparseFlow",
    "CameraModel",
    "EgoMotion",
    "Detection",
    "Detections",
    "Track",
    "Threat",
    "Looming",
    "Nearness",
    "CommandLabel",
    "Command",
    "Telemetry",
    "fuse_velocity",
]


def _check_array(name: str, value: Any, *, ndim: int | None = None, shape: tuple[int | None, ...] | None = None,
                 dtype: Any = None) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise ShapeError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if ndim is not None and value.ndim != ndim:
        raise ShapeError(f"{name}: expected {ndim} dimensions, got shape {value.shape}")
    if shape is not None:
        if value.ndim != len(shape) or any(s is not None and s != v for s, v in zip(shape, value.shape)):
            want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
            raise ShapeError(f"{name}: expected shape {want}, got {value.shape}")
    if dtype is not None and value.dtype != np.dtype(dtype):
        raise ShapeError(f"{name}: expected dtype {np.dtype(dtype)}, got {value.dtype}")
    return value


# --------------------------------------------------------------------------------------------
# Frames and flow
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Frame:
    """One video frame.

    Attributes
    ----------
    image:
        ``(H, W, 3)`` uint8, BGR.
    timestamp_s:
        Capture time in seconds (monotonic within a stream; need not start at zero).
    index:
        Position in the stream, counting every frame the source decoded (skipped corrupt
        frames keep their number, so gaps show).
    """

    image: np.ndarray
    timestamp_s: float = 0.0
    index: int = 0

    def __post_init__(self) -> None:
        _check_array("Frame.image", self.image, ndim=3, dtype=np.uint8)
        if self.image.shape[2] != 3:
            raise ShapeError(f"Frame.image: expected 3 channels (BGR), got shape {self.image.shape}")
        if self.image.shape[0] < 2 or self.image.shape[1] < 2:
            raise ShapeError(f"Frame.image: expected at least 2x2 pixels, got {self.image.shape[:2]}")
        if not math.isfinite(self.timestamp_s):
            raise ShapeError(f"Frame.timestamp_s: expected a finite number, got {self.timestamp_s}")

    @property
    def height(self) -> int:
        return int(self.image.shape[0])

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return (self.width, self.height)

    @cached_property
    def gray(self) -> np.ndarray:
        """``(H, W)`` uint8 luminance, computed once."""
        import cv2

        return cv2.cvtColor(self.image, cv2.COLOR_BGR2GRAY)


@dataclass(frozen=True, eq=False)
class FlowField:
    """Dense optical flow from one frame to the next.

    Attributes
    ----------
    flow:
        ``(H, W, 2)`` float32, channel 0 = x (right), channel 1 = y (down), pixels per frame.
    confidence:
        Optional ``(H, W)`` float32 in ``[0, 1]``; 1 = trusted.
    backend:
        Name of the backend that computed it.
    """

    flow: np.ndarray
    confidence: np.ndarray | None = None
    backend: str = ""

    def __post_init__(self) -> None:
        _check_array("FlowField.flow", self.flow, ndim=3, dtype=np.float32)
        if self.flow.shape[2] != 2:
            raise ShapeError(f"FlowField.flow: expected shape (H, W, 2), got {self.flow.shape}")
        if self.confidence is not None:
            _check_array("FlowField.confidence", self.confidence, shape=self.flow.shape[:2], dtype=np.float32)

    @property
    def shape(self) -> tuple[int, int]:
        """``(H, W)``."""
        return (int(self.flow.shape[0]), int(self.flow.shape[1]))

    @cached_property
    def magnitude(self) -> np.ndarray:
        """``(H, W)`` float32 flow length in pixels per frame."""
        return np.sqrt(self.flow[..., 0] ** 2 + self.flow[..., 1] ** 2)

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Flow at integer-rounded ``(N, 2)`` x, y positions, ``(N, 2)`` float32."""
        pts = np.asarray(points)
        h, w = self.shape
        xi = np.clip(np.rint(pts[:, 0]).astype(np.intp), 0, w - 1)
        yi = np.clip(np.rint(pts[:, 1]).astype(np.intp), 0, h - 1)
        return self.flow[yi, xi]


@dataclass(frozen=True, eq=False)
class SparseFlow:
    """Tracked points from one frame to the next.

    Attributes
    ----------
    points:
        ``(N, 2)`` float32 x, y in the earlier frame.
    next_points:
        ``(N, 2)`` float32 x, y in the later frame.
    status:
        ``(N,)`` bool, True where the point was tracked (and passed any consistency check).
    error:
        ``(N,)`` float32 tracking error (backend specific; for pyramidal LK the mean absolute
        patch difference; NaN where unknown).
    """

    points: np.ndarray
    next_points: np.ndarray
    status: np.ndarray
    error: np.ndarray | None = None
    backend: str = ""

    def __post_init__(self) -> None:
        _check_array("SparseFlow.points", self.points, shape=(None, 2), dtype=np.float32)
        n = self.points.shape[0]
        _check_array("SparseFlow.next_points", self.next_points, shape=(n, 2), dtype=np.float32)
        _check_array("SparseFlow.status", self.status, shape=(n,), dtype=bool)
        if self.error is not None:
            _check_array("SparseFlow.error", self.error, shape=(n,), dtype=np.float32)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def displacement(self) -> np.ndarray:
        """``(N, 2)`` float32 ``next_points - points``."""
        return self.next_points - self.points

    def valid(self) -> SparseFlow:
        """Only the points whose status is True."""
        keep = self.status
        return SparseFlow(
            self.points[keep], self.next_points[keep], self.status[keep],
            None if self.error is None else self.error[keep], self.backend,
        )

    @classmethod
    def empty(cls, backend: str = "") -> SparseFlow:
        z = np.zeros((0, 2), np.float32)
        return cls(z, z.copy(), np.zeros(0, bool), np.zeros(0, np.float32), backend)


# --------------------------------------------------------------------------------------------
# Camera and ego-motion
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with square pixels and the principal point at the image centre.

    ``hfov_deg`` defaults to the DJI Tello's 82.6 degrees.
    """

    width: int
    height: int
    hfov_deg: float = 82.6

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ShapeError(f"CameraModel: expected a size of at least 2x2, got {self.width}x{self.height}")
        if not 1.0 <= self.hfov_deg < 179.0:
            raise ShapeError(f"CameraModel.hfov_deg: expected 1 to 179 degrees, got {self.hfov_deg}")

    @property
    def fx(self) -> float:
        """Focal length in pixels."""
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return self.fx

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` float64 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> CameraModel:
        """The same optics at another resolution."""
        return CameraModel(width, height, self.hfov_deg)

    def bearing_deg(self, x: float | np.ndarray) -> float | np.ndarray:
        """Horizontal bearing of image column ``x``; positive to the right of the optical axis."""
        return np.degrees(np.arctan2(np.asarray(x, dtype=np.float64) - self.cx, self.fx))

    def elevation_deg(self, y: float | np.ndarray) -> float | np.ndarray:
        """Vertical angle of image row ``y``; positive above the optical axis."""
        return np.degrees(np.arctan2(self.cy - np.asarray(y, dtype=np.float64), self.fy))


@dataclass(frozen=True, eq=False)
class EgoMotion:
    """The camera's own motion between two frames, as estimated from the background.

    Attributes
    ----------
    model:
        ``"none"``, ``"homography"``, ``"affine"`` or ``"essential"``: which model explains the
        background.
    matrix:
        ``(3, 3)`` float64 homography (pixel coordinates, earlier -> later frame) for the
        global models; for ``"essential"`` the *infinite homography* (rotation part,
        ``K R K^-1``), so background flow = rotation flow + translation flow along the FOE
        radial direction.
    foe:
        Focus of expansion ``(x, y)`` in pixels, or None when translation is negligible or
        unknown.  May lie outside the image.
    inliers, n_points:
        Background points consistent with the model, and points used.
    residual_px:
        Median residual of inliers in pixels.
    valid:
        Whether the estimate can be trusted; when False, ``reason`` says why.
    translation:
        Unit translation direction in the camera frame (x right, y down, z forward), for the
        essential model; None otherwise.
    """

    model: str = "none"
    matrix: np.ndarray | None = None
    foe: tuple[float, float] | None = None
    inliers: int = 0
    n_points: int = 0
    residual_px: float = float("nan")
    valid: bool = False
    reason: str = ""
    translation: np.ndarray | None = None
    scores: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.matrix is not None:
            _check_array("EgoMotion.matrix", self.matrix, shape=(3, 3))
        if self.valid and self.matrix is None and self.model != "none":
            raise ShapeError("EgoMotion: a valid estimate of a model needs its matrix")

    @property
    def inlier_ratio(self) -> float:
        return self.inliers / self.n_points if self.n_points else 0.0

    @classmethod
    def identity(cls, reason: str = "identity (camera assumed static)") -> EgoMotion:
        return cls(model="homography", matrix=np.eye(3), valid=True, reason=reason, residual_px=0.0)

    @classmethod
    def invalid(cls, reason: str, n_points: int = 0) -> EgoMotion:
        return cls(model="none", valid=False, reason=reason, n_points=n_points)


# --------------------------------------------------------------------------------------------
# Detections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Detection:
    """One obstacle in one frame (a view of a row of :class:`Detections`)."""

    box: np.ndarray
    score: float
    mask: np.ndarray | None = None
    flow: np.ndarray | None = None
    kind: str = "moving"

    @property
    def center(self) -> tuple[float, float]:
        return (float(self.box[0] + self.box[2]) / 2.0, float(self.box[1] + self.box[3]) / 2.0)

    @property
    def area(self) -> float:
        return float(max(0.0, self.box[2] - self.box[0] + 1.0) * max(0.0, self.box[3] - self.box[1] + 1.0))


@dataclass(frozen=True, eq=False)
class Detections:
    """Obstacles found in one frame, as parallel arrays.

    Attributes
    ----------
    xyxy:
        ``(N, 4)`` float32 boxes in pixels.
    scores:
        ``(N,)`` float32 in ``[0, 1]``.
    masks:
        Optional ``(N, H, W)`` bool, one per detection.
    flow:
        Optional ``(N, 2)`` float32 mean residual flow (pixels per frame) of each detection.
    kinds:
        ``N`` strings: ``"moving"`` (moves independently of the camera) or ``"looming"``
        (static but approaching).
    ttc_s:
        Optional ``(N,)`` float32 time to contact measured in this frame pair, seconds (``inf``
        when not approaching): from the expansion of each detection's own flow.
    """

    xyxy: np.ndarray
    scores: np.ndarray
    masks: np.ndarray | None = None
    flow: np.ndarray | None = None
    kinds: tuple[str, ...] = ()
    ttc_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        _check_array("Detections.xyxy", self.xyxy, shape=(None, 4), dtype=np.float32)
        n = self.xyxy.shape[0]
        _check_array("Detections.scores", self.scores, shape=(n,), dtype=np.float32)
        if self.masks is not None:
            _check_array("Detections.masks", self.masks, ndim=3, dtype=bool)
            if self.masks.shape[0] != n:
                raise ShapeError(f"Detections.masks: expected {n} masks, got {self.masks.shape[0]}")
        if self.flow is not None:
            _check_array("Detections.flow", self.flow, shape=(n, 2), dtype=np.float32)
        if self.kinds and len(self.kinds) != n:
            raise ShapeError(f"Detections.kinds: expected {n} entries, got {len(self.kinds)}")
        if self.ttc_s is not None:
            _check_array("Detections.ttc_s", self.ttc_s, shape=(n,), dtype=np.float32)
        if n and np.any(self.xyxy[:, 2:] < self.xyxy[:, :2]):
            raise ShapeError("Detections.xyxy: expected x_max >= x_min and y_max >= y_min")
        if not self.kinds:
            object.__setattr__(self, "kinds", ("moving",) * n)

    def __len__(self) -> int:
        return int(self.xyxy.shape[0])

    def __iter__(self) -> Iterator[Detection]:
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i: int) -> Detection:
        return Detection(
            box=self.xyxy[i], score=float(self.scores[i]),
            mask=None if self.masks is None else self.masks[i],
            flow=None if self.flow is None else self.flow[i], kind=self.kinds[i],
        )

    @classmethod
    def empty(cls, shape: tuple[int, int] | None = None) -> Detections:
        """No detections; with ``shape`` (H, W) the masks array is present but empty."""
        masks = None if shape is None else np.zeros((0, *shape), bool)
        return cls(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), masks, np.zeros((0, 2), np.float32))

    def union_mask(self, shape: tuple[int, int]) -> np.ndarray:
        """``(H, W)`` bool: every detection's mask, or its box where it has no mask."""
        out = np.zeros(shape, bool)
        if self.masks is not None and self.masks.shape[1:] == shape:
            if len(self):
                out |= self.masks.any(axis=0)
            return out
        h, w = shape
        for x0, y0, x1, y1 in self.xyxy:
            out[max(0, int(y0)):min(h, int(math.ceil(y1)) + 1), max(0, int(x0)):min(w, int(math.ceil(x1)) + 1)] = True
        return out

    def filter(self, keep: np.ndarray | Sequence[bool]) -> Detections:
        keep = np.asarray(keep, bool)
        return Detections(
            self.xyxy[keep], self.scores[keep],
            None if self.masks is None else self.masks[keep],
            None if self.flow is None else self.flow[keep],
            tuple(k for k, m in zip(self.kinds, keep) if m),
            None if self.ttc_s is None else self.ttc_s[keep],
        )

    def to_json(self) -> list[dict[str, Any]]:
        out = []
        for i, d in enumerate(self):
            item: dict[str, Any] = {"box": [round(float(v), 2) for v in d.box], "score": round(d.score, 4), "kind": d.kind}
            if d.flow is not None:
                item["flow"] = [round(float(v), 3) for v in d.flow]
            if self.ttc_s is not None:
                t = float(self.ttc_s[i])
                item["ttc_s"] = round(t, 3) if math.isfinite(t) else None
            out.append(item)
        return out


# --------------------------------------------------------------------------------------------
# Tracks and threats
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Track:
    """An obstacle followed across frames.

    Attributes
    ----------
    track_id:
        Stable identity, unique within a run.
    box:
        ``(4,)`` float32 xyxy, the filter's current estimate.
    velocity_pxpf:
        ``(2,)`` float32 image-plane velocity of the box centre, pixels per frame.
    scale_rate:
        Relative growth of the box size per second (``d(size)/dt / size``, 1/s); positive when
        approaching.
    ttc_s:
        Time to contact from the scale rate (``1 / scale_rate``), ``inf`` when not approaching.
    age, hits, misses:
        Frames since birth, frames matched, consecutive frames unmatched.
    kind:
        ``"moving"`` or ``"looming"``, from the detections that fed it.
    detection_index:
        Which of this frame's detections updated it (-1 while it coasts on its prediction).
    held:
        True while the object is unseen but taken to be still there (it stopped): the tracker
        keeps its last box and mask for a configurable time and re-acquires the same ID.
    """

    track_id: int
    box: np.ndarray
    velocity_pxpf: np.ndarray
    scale_rate: float = 0.0
    ttc_s: float = float("inf")
    age: int = 1
    hits: int = 1
    misses: int = 0
    score: float = 1.0
    kind: str = "moving"
    confirmed: bool = False
    mask: np.ndarray | None = None
    trail: tuple[tuple[float, float], ...] = ()
    detection_index: int = -1
    held: bool = False

    @property
    def center(self) -> tuple[float, float]:
        return (float(self.box[0] + self.box[2]) / 2.0, float(self.box[1] + self.box[3]) / 2.0)


@dataclass(frozen=True)
class Threat:
    """Something the planner must consider: a tracked obstacle or a looming region.

    Attributes
    ----------
    bearing_deg, elevation_deg:
        Direction from the optical axis; bearing positive right, elevation positive up.
    ttc_s:
        Time to contact in seconds (``inf`` when not approaching).
    in_corridor:
        Whether it lies in the flight corridor (the region the drone will pass through).
    confidence:
        ``[0, 1]``.
    source:
        ``"track"``, ``"looming"`` or ``"flow"`` (the baseline's raw flow).
    track_id:
        The track it came from, or -1.
    box:
        xyxy pixels, for display.
    size_deg:
        Angular width.
    close:
        Large in the view (at least ``ThreatConfig.close_size_deg`` wide) with an unknown time
        to contact: close, never clear.
    """

    bearing_deg: float
    elevation_deg: float
    ttc_s: float
    in_corridor: bool
    confidence: float
    source: str = "track"
    track_id: int = -1
    box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    size_deg: float = 0.0
    close: bool = False

    def to_json(self) -> dict[str, Any]:
        return {
            "bearing_deg": round(self.bearing_deg, 2), "elevation_deg": round(self.elevation_deg, 2),
            "ttc_s": None if not math.isfinite(self.ttc_s) else round(self.ttc_s, 3),
            "in_corridor": self.in_corridor, "confidence": round(self.confidence, 3),
            "source": self.source, "track_id": self.track_id,
            "box": [round(v, 1) for v in self.box], "size_deg": round(self.size_deg, 2), "close": self.close,
        }


@dataclass(frozen=True, eq=False)
class Nearness:
    """Motion parallax per column bin: how soon the drone reaches what lies in each direction.

    Attributes
    ----------
    tau_s:
        ``(B,)`` float64: per column bin, distance / own speed in seconds for what the parallax
        puts there (``inf``: far, or nothing measurable); metres are ``tau_s`` times the speed.
    edges_deg:
        ``(B + 1,)`` float64 bearings of the bins' edges, left to right (positive right).
    valid:
        Whether anything could be measured (a direction of travel and a time step); when
        False, ``why`` says why.
    reach_s:
        ``(B,)`` float64 or None (unknown): per column bin, the longest ``tau_s`` it could have
        measured (a static point that far moves by the smallest parallax counted); 0 where the
        bin looks along the direction of travel.  ``tau_s`` reading far says a bin is clear
        only for what lies well within its reach.
    """

    tau_s: np.ndarray
    edges_deg: np.ndarray
    valid: bool = True
    why: str = ""
    reach_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        _check_array("Nearness.tau_s", self.tau_s, ndim=1, dtype=np.float64)
        _check_array("Nearness.edges_deg", self.edges_deg, shape=(self.tau_s.shape[0] + 1,), dtype=np.float64)
        if self.reach_s is not None:
            _check_array("Nearness.reach_s", self.reach_s, shape=self.tau_s.shape, dtype=np.float64)

    @property
    def bins(self) -> int:
        """Number of column bins."""
        return int(self.tau_s.shape[0])

    def to_json(self) -> dict[str, Any]:
        """The bins' times and reaches (None: far / unknown), edges and validity, for the events file.

        >>> Nearness(np.array([np.inf, 1.25]), np.array([-10.0, 0.0, 10.0])).to_json()["tau_s"]
        [None, 1.25]
        """
        def times(values: np.ndarray | None) -> list[float | None] | None:
            return None if values is None else [round(float(v), 3) if math.isfinite(v) else None for v in values]

        return {"valid": self.valid, "why": self.why, "edges_deg": [round(float(v), 2) for v in self.edges_deg],
                "tau_s": times(self.tau_s), "reach_s": times(self.reach_s)}

    def runs(self, max_tau_s: float) -> list[tuple[float, float, float]]:
        """Runs of neighbouring bins nearer than ``max_tau_s``: ``(left_deg, right_deg, min tau_s)``.

        >>> Nearness(np.array([9.0, 1.0, 0.5, 9.0]), np.array([-40.0, -20.0, 0.0, 20.0, 40.0])).runs(2.0)
        [(-20.0, 20.0, 0.5)]
        """
        out: list[tuple[float, float, float]] = []
        start = None
        for i, near in enumerate([*(self.tau_s < max_tau_s), False]):
            if near and start is None:
                start = i
            elif not near and start is not None:
                out.append((float(self.edges_deg[start]), float(self.edges_deg[i]), float(np.min(self.tau_s[start:i]))))
                start = None
        return out


@dataclass(frozen=True)
class Looming:
    """Frame-wide looming: how soon the camera meets what fills the view, from the flow's expansion.

    Attributes
    ----------
    ttc_s:
        Time to contact in seconds, counted from the later frame of the pair (``inf`` when
        nothing expands).
    confidence:
        ``[0, 1]``: how clearly the expansion stands above the flow's noise (and how much of
        the region the expansion model explains).
    valid:
        Whether the flow allowed a fit at all; when False, ``why`` says why.
    why:
        What was found, or why nothing could be.
    region:
        ``(x0, y0, x1, y1)`` inclusive pixels of the expanding region at the processing
        resolution, or None.
    region_frac:
        Fraction of the frame the expanding region covers.
    divergence_per_frame:
        ``du/dx + dv/dy`` of the fitted affine flow (``2 / ttc`` in frames for a frontal surface).
    foe:
        Fixed point of the fitted expansion ``(x, y)`` pixels, or None.
    distance_m:
        ``ttc_s`` times the vehicle's forward speed where telemetry reports one, else NaN.
    source:
        ``"frame"`` (the whole corridor expands: a wall, a plane seen head-on) or ``"region"``
        (one part of the view expands: an object approaching), or ``""``.
    columns:
        ``(x0, x1)`` pixel ranges of the region's column runs that loom: a wall with a gap is two
        runs with the gap between them (empty: the whole region).
    """

    ttc_s: float = float("inf")
    confidence: float = 0.0
    valid: bool = False
    why: str = ""
    region: tuple[float, float, float, float] | None = None
    region_frac: float = 0.0
    divergence_per_frame: float = 0.0
    foe: tuple[float, float] | None = None
    distance_m: float = float("nan")
    source: str = ""
    columns: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if not 0.0 <= self.confidence <= 1.0:
            raise ShapeError(f"Looming.confidence: expected a value in [0, 1], got {self.confidence}")
        if math.isnan(self.ttc_s):
            raise ShapeError("Looming.ttc_s: expected a number or inf, got NaN")

    @classmethod
    def invalid(cls, why: str) -> Looming:
        return cls(valid=False, why=why)

    def to_json(self) -> dict[str, Any]:
        return {
            "ttc_s": round(self.ttc_s, 3) if math.isfinite(self.ttc_s) else None,
            "confidence": round(self.confidence, 3), "valid": self.valid, "why": self.why,
            "region": None if self.region is None else [round(float(v), 1) for v in self.region],
            "region_frac": round(self.region_frac, 4), "source": self.source,
            "distance_m": round(self.distance_m, 3) if math.isfinite(self.distance_m) else None,
        }


# --------------------------------------------------------------------------------------------
# Commands and telemetry
# --------------------------------------------------------------------------------------------


class CommandLabel(str, enum.Enum):
    """Discrete command for simple vehicles and for display."""

    FORWARD = "FORWARD"
    LEFT = "LEFT"
    RIGHT = "RIGHT"
    UP = "UP"
    DOWN = "DOWN"
    BRAKE = "BRAKE"
    HOVER = "HOVER"
    LAND = "LAND"
    STOP = "STOP"  # emergency: motors off / land now


@dataclass(frozen=True)
class Command:
    """A body-frame velocity command.

    Attributes
    ----------
    forward_mps, lateral_mps, vertical_mps:
        Velocities in metres per second; lateral positive right, vertical positive up.
    yaw_rate_dps:
        Degrees per second, positive turning right.
    label:
        The discrete decision.
    reason:
        Why (for the events log).
    """

    forward_mps: float = 0.0
    lateral_mps: float = 0.0
    vertical_mps: float = 0.0
    yaw_rate_dps: float = 0.0
    label: CommandLabel = CommandLabel.HOVER
    reason: str = ""

    def __post_init__(self) -> None:
        for name in ("forward_mps", "lateral_mps", "vertical_mps", "yaw_rate_dps"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ShapeError(f"Command.{name}: expected a finite number, got {value!r}")
        if not isinstance(self.label, CommandLabel):
            object.__setattr__(self, "label", CommandLabel(self.label))

    @classmethod
    def hover(cls, reason: str = "") -> Command:
        return cls(label=CommandLabel.HOVER, reason=reason)

    @classmethod
    def land(cls, reason: str = "") -> Command:
        return cls(label=CommandLabel.LAND, reason=reason)

    @property
    def speed_mps(self) -> float:
        return math.sqrt(self.forward_mps**2 + self.lateral_mps**2 + self.vertical_mps**2)

    @property
    def is_motion(self) -> bool:
        """True for anything but hover / land / stop (the only safe commands without video)."""
        return self.label not in (CommandLabel.HOVER, CommandLabel.LAND, CommandLabel.STOP)

    def to_json(self) -> dict[str, Any]:
        return {
            "forward_mps": round(self.forward_mps, 4), "lateral_mps": round(self.lateral_mps, 4),
            "vertical_mps": round(self.vertical_mps, 4), "yaw_rate_dps": round(self.yaw_rate_dps, 3),
            "label": self.label.value, "reason": self.reason,
        }


@dataclass(frozen=True)
class Telemetry:
    """Vehicle state as reported by the vehicle (NaN where unknown).

    Angles in degrees (roll right-wing-down positive, pitch nose-up positive, yaw clockwise
    positive), height above take-off in metres, body-frame velocities in m/s, battery in
    percent, ``timestamp_s`` on the receiver's monotonic clock.  ``position_m`` is
    ``(x forward-at-reset / north, y right / east, z up)`` in metres from the take-off point, where
    the vehicle knows it (the simulator and dry-run: the heading at reset; MAVLink: north, east).
    ``velocity_step_mps`` is the step the velocities are reported in (a Tello: whole dm/s, 0.1;
    0: as exact as the vehicle measures them): a velocity read as ``v`` lies within half a step
    of ``v``, so a drone creeping at 0.03 m/s reads 0.0 (:func:`fuse_velocity`).
    """

    timestamp_s: float = float("nan")
    battery_pct: float = float("nan")
    height_m: float = float("nan")
    roll_deg: float = float("nan")
    pitch_deg: float = float("nan")
    yaw_deg: float = float("nan")
    forward_mps: float = float("nan")
    lateral_mps: float = float("nan")
    vertical_mps: float = float("nan")
    position_m: tuple[float, float, float] | None = None
    armed: bool | None = None
    flying: bool | None = None
    mode: str = ""
    velocity_step_mps: float = 0.0

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in self.__dict__.items():
            if isinstance(value, float):
                out[key] = None if not math.isfinite(value) else round(value, 4)
            else:
                out[key] = value
        return out


def fuse_velocity(reported_mps: float, commanded_mps: float, step_mps: float) -> float:
    """The speed a vehicle most likely has, from a quantised report and the command it was given.

    A report ``r`` in steps of ``step_mps`` says the speed lies in ``[r - step/2, r + step/2]``;
    the command, where it lies in that interval, is the better estimate within it (a drone told
    to creep at 0.03 m/s, reported at 0.0, creeps); outside it, the nearest end of the interval
    (a drone still accelerating toward its command).  ``step_mps = 0`` (exact reports) or an
    unknown report: the report, else the command.

    Examples
    --------
    >>> fuse_velocity(0.0, 0.03, 0.1), fuse_velocity(0.3, 0.8, 0.1), fuse_velocity(0.3, 0.8, 0.0)
    (0.03, 0.35, 0.3)
    """
    if not math.isfinite(reported_mps):
        return commanded_mps
    if not step_mps > 0 or not math.isfinite(commanded_mps):
        return reported_mps
    half = 0.5 * step_mps
    return round(min(max(commanded_mps, reported_mps - half), reported_mps + half), 9)

