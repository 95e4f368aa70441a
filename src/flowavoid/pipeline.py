"""The pipeline: frames -> flow -> ego-motion -> detection -> tracking -> threats -> command.

::

    pipeline = Pipeline.from_preset("default")
    for frame in source:
        result = pipeline.process(frame)
        if result is not None:
            vehicle.step(result.command)

:meth:`Pipeline.process` returns None for the first frame (flow needs two).  After that each
call returns the :class:`FrameResult` for the pair (previous frame, this frame).  Flow, masks
and boxes are in the *earlier* frame's coordinates at the processing resolution (frames wider
than ``preprocess.max_width`` are resized); ``FrameResult.scale`` converts back to the source's
pixels.  Every stage's time is recorded in ``FrameResult.timings_ms``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from flowavoid.avoidance.base import PLANNERS, Planner, PlannerInput
from flowavoid.config import PipelineConfig, load_config
from flowavoid.detection.base import DETECTORS, Detector, DetectorInput
from flowavoid.egomotion.base import EGOMOTION, EgoMotionEstimator, dense_correspondences
from flowavoid.flow.base import FLOW_BACKENDS, FlowBackend
from flowavoid.tracking.base import TRACKERS, Tracker
from flowavoid.types import (
    CameraModel, Command, Detections, EgoMotion, FlowField, Frame, Looming, Nearness, SparseFlow, Telemetry, Threat,
    Track,
)

if TYPE_CHECKING:
    from flowavoid.egomotion.looming import LongBaseline

log = logging.getLogger(__name__)

__all__ = ["Pipeline", "FrameResult", "STAGES", "FlightPipeline"]

#: Stage names used in ``FrameResult.timings_ms`` (decode is measured by the caller).
STAGES = ("preprocess", "flow", "egomotion", "detection", "tracking", "threat", "planning")


@dataclass(frozen=True, eq=False)
class FrameResult:
    """Everything the pipeline found for one frame pair.

    Attributes
    ----------
    frame, next_frame:
        The pair at the processing resolution; results are in ``frame``'s coordinates.
    source_index:
        ``frame.index``: the source's frame number of the earlier frame.
    scale:
        Source pixels per processing pixel (1.0 when not resized).
    flow, sparse:
        Dense and/or sparse flow from ``frame`` to ``next_frame``.
    ego:
        The camera's estimated motion.
    detections, tracks, threats:
        What was found and what the planner was told.
    command:
        The planner's command (before the safety supervisor).
    planner_debug:
        The planner's own view (the baseline's ROI and left/right sums, for display).
    timings_ms:
        Milliseconds per stage (keys from :data:`STAGES`).
    looming:
        The frame-wide time to contact from the flow's expansion (None when looming is off or
        there is no dense flow).
    corridor_occupancy:
        Fraction of the flight corridor that confirmed obstacles cover, ``[0, 1]``.
    nearness:
        Motion parallax per column (None when nearness is off or there is no dense flow).
    """

    frame: Frame
    next_frame: Frame
    camera: CameraModel
    scale: float
    flow: FlowField | None
    sparse: SparseFlow | None
    ego: EgoMotion
    detections: Detections
    tracks: tuple[Track, ...]
    threats: tuple[Threat, ...]
    command: Command
    planner_debug: dict[str, Any] = field(default_factory=dict)
    timings_ms: dict[str, float] = field(default_factory=dict)
    debug: dict[str, Any] = field(default_factory=dict)
    looming: Looming | None = None
    corridor_occupancy: float = 0.0
    nearness: Nearness | None = None

    @property
    def source_index(self) -> int:
        return self.frame.index

    @property
    def roi(self) -> tuple[float, float, float, float] | None:
        return self.planner_debug.get("roi")

    @property
    def balance(self) -> tuple[float, float] | None:
        return self.planner_debug.get("balance")

    def obstacles(self, kind: str | None = None) -> Detections:
        """The detections that confirmed tracks took up this frame (what the planner acts on).

        Without a tracker (``tracking.name = "none"``) every detection counts.  ``kind`` keeps only
        ``"moving"`` or ``"looming"`` ones.
        """
        keep = np.zeros(len(self.detections), bool)
        for t in self.tracks:
            if t.confirmed and 0 <= t.detection_index < len(keep):
                keep[t.detection_index] = True
        if kind is not None:
            keep &= np.array([k == kind for k in self.detections.kinds], bool)
        return self.detections.filter(keep)

    def mask(self, shape: tuple[int, int] | None = None) -> np.ndarray:
        """Union of the detections' masks, ``(H, W)`` bool, resized (nearest) to ``shape`` if given."""
        import cv2

        proc = self.detections.union_mask((self.frame.height, self.frame.width))
        if shape is None or tuple(shape) == proc.shape:
            return proc
        return cv2.resize(proc.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST).astype(bool)

    def boxes(self, *, source_pixels: bool = True) -> np.ndarray:
        """``(N, 4)`` float32 boxes, in source pixels by default."""
        return self.detections.xyxy * (np.float32(self.scale) if source_pixels else np.float32(1.0))

    def to_event(self) -> dict[str, Any]:
        """One line of the events file."""
        mean_disp = None
        if self.flow is not None:
            mean_disp = float(self.flow.magnitude.mean())
        elif self.sparse is not None and len(self.sparse):
            v = self.sparse.valid()
            mean_disp = float(np.linalg.norm(v.displacement, axis=1).mean()) if len(v) else 0.0
        event: dict[str, Any] = {
            "frame": self.frame.index,
            "timestamp_s": round(self.frame.timestamp_s, 6),
            "scale": self.scale,
            "detections": [
                {**d, "box": [round(v * self.scale, 1) for v in d["box"]]} for d in self.detections.to_json()
            ],
            "n_detections": len(self.detections),
            "tracks": [{"id": t.track_id, "box": [round(float(v) * self.scale, 1) for v in t.box],
                        "ttc_s": None if not np.isfinite(t.ttc_s) else round(t.ttc_s, 3),
                        "confirmed": t.confirmed} for t in self.tracks],
            "threats": [t.to_json() for t in self.threats],
            "command": self.command.to_json(),
            "ego": {"model": self.ego.model, "valid": self.ego.valid, "inliers": self.ego.inliers,
                    "residual_px": None if not np.isfinite(self.ego.residual_px) else round(self.ego.residual_px, 4),
                    "foe": None if self.ego.foe is None else [round(v * self.scale, 1) for v in self.ego.foe],
                    "reason": self.ego.reason},
            "mean_displacement_px": None if mean_disp is None else round(mean_disp, 4),
            "looming": None if self.looming is None else self.looming.to_json(),
            "nearness": None if self.nearness is None else self.nearness.to_json(),
            "corridor_occupancy": round(self.corridor_occupancy, 4),
            "timing_ms": {k: round(v, 3) for k, v in self.timings_ms.items()},
        }
        if self.balance is not None:
            event["left_magnitude"] = round(float(self.balance[0]), 3)
            event["right_magnitude"] = round(float(self.balance[1]), 3)
        return event


class Pipeline:
    """The configured chain of stages, stateful across frames (``reset()`` starts over)."""

    def __init__(self, config: PipelineConfig) -> None:
        self.config = config.check()
        self.flow: FlowBackend = FLOW_BACKENDS.create(config.flow.name, config.flow.params)
        self.egomotion: EgoMotionEstimator = EGOMOTION.create(config.egomotion.name, config.egomotion.params)
        self.detector: Detector = DETECTORS.create(config.detection.name, config.detection.params)
        self.tracker: Tracker = TRACKERS.create(config.tracking.name, config.tracking.params)
        self.planner: Planner = PLANNERS.create(config.planner.name, config.planner.params)
        from flowavoid.tracking.threat import ThreatAssessor

        self.threat = ThreatAssessor(config.threat)
        from flowavoid.egomotion.looming import LoomingEstimator

        corridor = {"corridor_half_width_deg": config.threat.corridor_half_width_deg,
                    "corridor_half_height_deg": config.threat.corridor_half_height_deg}
        self.looming = LoomingEstimator({**corridor, **config.looming.params}) if config.looming.enabled else None
        #: Times looming over ``looming.params.baseline_s`` (None: over each frame step).
        self.long_baseline = self._long_baseline()
        from flowavoid.egomotion.nearness import NearnessSettings

        #: How parallax becomes nearness (None: nearness is off).
        self.nearness = NearnessSettings.model_validate(config.nearness.params) if config.nearness.enabled else None
        from flowavoid.frames.preprocess import Preprocessor

        self.preprocessor = Preprocessor(config.preprocess)
        self._check_compatible()
        self._prev: Frame | None = None
        self._camera: CameraModel | None = None
        self._scale = 1.0
        self.frames_seen = 0

    def _check_compatible(self) -> None:
        from flowavoid.errors import ConfigError

        needs = getattr(self.detector, "needs", "any")
        self._needs_flow = needs != "image"
        if needs not in ("any", "image") and needs != self.flow.kind:
            raise ConfigError(
                f"detection.name: detector {self.config.detection.name!r} needs {needs} flow but flow backend "
                f"{self.config.flow.name!r} is {self.flow.kind}; choose a {needs} backend "
                f"(flowavoid backends) or another detector", key="detection.name")

    @classmethod
    def from_preset(cls, name: str = "default", overrides: Mapping[str, Any] | None = None) -> Pipeline:
        return cls(load_config(preset=name, overrides=overrides))

    @classmethod
    def from_file(cls, path: str, overrides: Mapping[str, Any] | None = None) -> Pipeline:
        return cls(load_config(path, overrides=overrides))

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def camera(self) -> CameraModel | None:
        return self._camera

    def reset(self) -> None:
        """Forget every frame and every track.

        Also reseeds OpenCV's random generator (RANSAC / MAGSAC draw from it), so that the same
        frames give the same results however many runs came before in the process.
        """
        import cv2

        cv2.setRNGSeed(0)
        for part in (self.flow, self.egomotion, self.detector, self.tracker, self.planner, self.preprocessor):
            part.reset()
        if self.looming is not None:
            self.looming.reset()
        if self.long_baseline is not None:
            self.long_baseline.reset()
        self._prev = None
        self._camera = None
        self.frames_seen = 0

    def process(self, frame: Frame, telemetry: Telemetry | None = None, *,
                rotation: np.ndarray | None = None, goal_bearing_deg: float | None = None) -> FrameResult | None:
        """Feed one frame; return the result for (previous frame, this frame), or None at first.

        Parameters
        ----------
        frame:
            The newest frame, at the source's resolution.
        telemetry:
            The vehicle's state (for the planner), if known.
        rotation:
            Optional ``(3, 3)`` camera rotation since the previous frame, from the gyro.
        goal_bearing_deg:
            Where the goal lies, if the planner should steer toward one.
        """
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        proc, scale = self.preprocessor(frame)
        t1 = time.perf_counter()
        timings["preprocess"] = (t1 - t0) * 1e3
        self.frames_seen += 1
        if self._camera is None or (self._camera.width, self._camera.height) != proc.size:
            self._camera = CameraModel(proc.width, proc.height, self.config.camera.hfov_deg)
            self._scale = scale
        raw = self.flow.update(proc) if self._needs_flow else None
        t2 = time.perf_counter()
        timings["flow"] = (t2 - t1) * 1e3
        prev, self._prev = self._prev, proc
        if prev is None or (raw is None and self._needs_flow):
            return None
        camera = self._camera
        flow = raw if isinstance(raw, FlowField) else None
        sparse = raw if isinstance(raw, SparseFlow) else None

        ego = self._estimate_ego(flow, sparse, camera, rotation, telemetry)
        t3 = time.perf_counter()
        timings["egomotion"] = (t3 - t2) * 1e3

        detections = self.detector.update(DetectorInput(prev, proc, camera, flow, sparse, ego))
        looming, detections = self._looming(flow, camera, proc, proc.timestamp_s - prev.timestamp_s, ego, rotation,
                                            telemetry, detections)
        nearness = self._nearness(flow, camera, proc.timestamp_s - prev.timestamp_s, ego, rotation, telemetry)
        t4 = time.perf_counter()
        timings["detection"] = (t4 - t3) * 1e3

        tracks = self.tracker.update(detections, prev.timestamp_s, image=prev.image, ego=ego)
        t5 = time.perf_counter()
        timings["tracking"] = (t5 - t4) * 1e3

        threats = self.threat.assess(tracks, camera, ego)
        occupancy = self.threat.corridor_occupancy(tracks, camera)
        t6 = time.perf_counter()
        timings["threat"] = (t6 - t5) * 1e3

        command = self.planner.update(PlannerInput(
            threats=threats, frame_shape=(proc.height, proc.width), camera=camera,
            timestamp_s=proc.timestamp_s, flow=flow, sparse=sparse, ego=ego, telemetry=telemetry,
            goal_bearing_deg=goal_bearing_deg, looming=looming, corridor_occupancy=occupancy, nearness=nearness,
        ))
        t7 = time.perf_counter()
        timings["planning"] = (t7 - t6) * 1e3
        return FrameResult(
            frame=prev, next_frame=proc, camera=camera, scale=self._scale, flow=flow, sparse=sparse, ego=ego,
            detections=detections, tracks=tracks, threats=threats, command=command,
            planner_debug=dict(getattr(self.planner, "debug", {}) or {}), timings_ms=timings,
            debug=dict(getattr(self.detector, "debug", {}) or {}), looming=looming, corridor_occupancy=occupancy,
            nearness=nearness,
        )

    def _long_baseline(self) -> LongBaseline | None:
        """A :class:`~flowavoid.egomotion.looming.LongBaseline` when looming times over ``baseline_s``."""
        if self.looming is None or self.looming.settings.baseline_s <= 0 or self.flow.kind != "dense":
            return None
        from flowavoid.egomotion.looming import LongBaseline

        backend = FLOW_BACKENDS.create(self.config.flow.name, self.config.flow.params)
        return LongBaseline(backend, self.looming.settings.baseline_s, self.looming.settings.baseline_width)

    def _looming(self, flow: FlowField | None, camera: CameraModel, newest: Frame, dt_s: float, ego: EgoMotion,
                 rotation: np.ndarray | None, telemetry: Telemetry | None,
                 detections: Detections) -> tuple[Looming | None, Detections]:
        """The frame-wide looming, and the detections with a looming one added when it is short.

        Timed on this step's ``flow``, or with ``looming.baseline_s`` over a longer span
        (:class:`~flowavoid.egomotion.looming.LongBaseline`, fed the ``newest`` frame).
        """
        if self.looming is None or flow is None:
            return None, detections
        from flowavoid.egomotion.looming import derotation_homography, looming_detection, with_detection

        pair = None
        if self.long_baseline is not None:
            step = derotation_homography(camera, ego, rotation)
            speed = telemetry.forward_mps if telemetry is not None else float("nan")
            pair = self.long_baseline.update(newest.image, newest.timestamp_s, step, speed)
        if pair is not None:
            looming = self.looming.estimate(pair.flow, camera, dt_s=pair.dt_s, derotation=pair.derotation,
                                            step_s=dt_s, telemetry=telemetry, span_speed_mps=pair.mean_speed_mps)
        else:
            looming = self.looming.estimate(flow, camera, dt_s=dt_s, ego=ego, rotation=rotation, telemetry=telemetry)
        s = self.looming.settings
        extra = looming_detection(looming, (camera.height, camera.width), ttc_s=s.looming_ttc_s,
                                  min_confidence=s.min_confidence, existing=detections)
        return looming, with_detection(detections, extra)

    def _nearness(self, flow: FlowField | None, camera: CameraModel, dt_s: float, ego: EgoMotion,
                  rotation: np.ndarray | None, telemetry: Telemetry | None) -> Nearness | None:
        """Motion parallax per column (:func:`~flowavoid.egomotion.nearness.estimate_nearness`), or None."""
        if self.nearness is None or flow is None:
            return None
        from flowavoid.egomotion.looming import derotation_homography
        from flowavoid.egomotion.nearness import estimate_nearness, travel_direction

        direction = travel_direction(telemetry, min_speed_mps=self.nearness.min_speed_mps)
        return estimate_nearness(flow, camera, dt_s=dt_s, direction=direction,
                                 derotation=derotation_homography(camera, ego, rotation), settings=self.nearness)

    def _estimate_ego(self, flow: FlowField | None, sparse: SparseFlow | None, camera: CameraModel,
                      rotation: np.ndarray | None, telemetry: Telemetry | None) -> EgoMotion:
        if self.config.egomotion.name in ("none", "static"):
            return self.egomotion.estimate(SparseFlow.empty(), camera)
        if sparse is None and flow is None:
            return EgoMotion.invalid("no flow computed (the detector works on images)")
        if sparse is not None:
            corr = sparse
        else:
            # About 20 x 27 samples at 4:3: plenty for 8 parameters, and cheap to fit.
            step = max(4, int(round(min(camera.width, camera.height) / 20)))
            corr = dense_correspondences(flow, step)
        return self.egomotion.estimate(corr, camera, rotation=rotation, telemetry=telemetry)


@runtime_checkable
class FlightPipeline(Protocol):
    """What a flight loop (``fly``, the simulator's closed loop) needs from a pipeline.

    :class:`Pipeline` follows it, and so do the simulator's scripted pilots.  ``process`` gets
    only what a drone has: the newest frame, telemetry, the gyro's rotation since the previous
    frame and the mission's goal bearing; it returns None (nothing decided yet) or a result
    with a ``.command`` (a :class:`~flowavoid.types.Command`).
    """

    def reset(self) -> None: ...

    def process(self, frame: Frame, telemetry: Telemetry | None = None, *,
                rotation: np.ndarray | None = None, goal_bearing_deg: float | None = None) -> Any: ...
