"""Domain-randomised training clips from the simulator: features in, exact moving-object masks out.

Each clip is one world built from a seed of :data:`flowavoid.splits.SIM_TRAINING_SEEDS`:

* **World.**  A registered scenario's obstacles and movers (people with swinging limbs, dogs,
  balls, kites, trees, walls), a random ground texture and sky, plus 1-3 extra movers made of
  random primitives (boxes, spheres, cylinders; 0.3-2 m, 1.5-9 m away) with random procedural
  textures and tints, moving in one of four ways: crossing, approaching the camera, stop-and-go
  (moves then stands still, or the reverse) and erratic (random waypoints).  The target is what
  moves *between the two frames*: a stopped object is not a target (the tracker keeps it).
* **Camera.**  Random field of view, pitch and frame rate; a flight of one kind per clip:
  hover with hand-held shake, hover drift, forward flight, yaw, strafe, or a mix.
* **Distractors** (``distractor_prob > 0``): water-like ripples, swaying foliage and sliding
  shadows drawn on the rendered frames (:mod:`flowavoid.learn.distractors`); they are
  background, so the targets do not change (the same seed gives the same world and masks).
  Further camera motions for ``camera_motions``: ``handheld`` (tremor and strong jitter) and
  ``orbit`` (strafe while yawing back); see :data:`ALL_CAMERA_MOTIONS`.
* **Exposure.**  A per-clip gain, gamma and sensor noise, a small per-frame flicker, and
  sometimes blur, applied to the rendered frames before the flow (what a camera delivers).

The inputs are then computed as the deployed pipeline computes them: the ``default`` preset's
preprocessing, flow backend (DIS) and ego-motion stage on those frames, then
:func:`~flowavoid.learn.features.segmenter_features`.  The target is the simulator's exact mask
of independently moving objects in the earlier frame (truth stays behind the door: it is read
only here, for labels).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError
from flowavoid.learn.distractors import apply_distractors, random_distractors
from flowavoid.learn.features import FEATURE_SIZE, segmenter_features
from flowavoid.types import Command, Frame

log = logging.getLogger(__name__)

__all__ = ["DatagenSettings", "Clip", "random_scene", "generate_clip", "generate_dataset", "CAMERA_MOTIONS"]

BASE_SCENARIOS = ("crossing", "park", "kite", "thrown_ball", "forest", "open", "wall_gap", "pole")
CAMERA_MOTIONS = ("shake", "drift", "forward", "yaw", "strafe", "mix")
#: All camera-motion kinds :func:`_flight` knows (the default settings draw from the first six).
ALL_CAMERA_MOTIONS = CAMERA_MOTIONS + ("handheld", "orbit")
MOVER_MOTIONS = ("crossing", "approaching", "stop_and_go", "erratic")


@dataclass(frozen=True)
class DatagenSettings:
    """What the generator randomises (kept in the model card)."""

    frames_per_clip: int = 20
    skip_frames: int = 2  # the first pairs, before the flow backend and ego-motion settle
    render_width: int = 320
    render_height: int = 240
    feature_size: tuple[int, int] = FEATURE_SIZE
    hfov_deg: tuple[float, float] = (60.0, 100.0)
    pitch_deg: tuple[float, float] = (-20.0, 8.0)
    fps: tuple[float, float] = (10.0, 30.0)
    extra_movers: tuple[int, int] = (1, 3)
    mover_size_m: tuple[float, float] = (0.3, 2.0)
    mover_distance_m: tuple[float, float] = (1.5, 9.0)
    gain: tuple[float, float] = (0.6, 1.4)
    gamma: tuple[float, float] = (0.7, 1.4)
    noise_gray: tuple[float, float] = (0.0, 4.0)
    flicker: float = 0.03
    blur_prob: float = 0.2
    preset: str = "default"
    #: Camera-motion kinds drawn from (uniformly), a subset of :data:`ALL_CAMERA_MOTIONS`.
    camera_motions: tuple[str, ...] = CAMERA_MOTIONS
    #: Probability of each image-space distractor (water, sway, shadow; :mod:`flowavoid.learn.distractors`).
    distractor_prob: float = 0.0


@dataclass(frozen=True, eq=False)
class Clip:
    """One clip's samples: ``features (N, C, h, w)`` float16, ``masks (N, h, w)`` uint8 (1 = moving)."""

    seed: int
    features: np.ndarray
    masks: np.ndarray
    info: dict[str, Any]


def _uniform(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(*lo_hi))


def _random_parts(rng: np.random.Generator, size_m: float) -> tuple[Any, ...]:
    """1-3 textured primitives stacked into one rigid body about ``size_m`` tall."""
    from flowavoid.sim.geometry import Box, Cylinder, Pose, Sphere
    from flowavoid.sim.spec import PartSpec
    from flowavoid.sim.textures import TEXTURES

    names = sorted(TEXTURES)
    parts = []
    z = 0.0
    for _ in range(int(rng.integers(1, 4))):
        s = size_m * float(rng.uniform(0.3, 0.6))
        kind = int(rng.integers(3))
        shape = (Box((s * float(rng.uniform(0.3, 1.0)), s * float(rng.uniform(0.3, 1.0)), s / 2)) if kind == 0
                 else Sphere(s / 2) if kind == 1 else Cylinder(s * float(rng.uniform(0.15, 0.5)), s / 2))
        tint = tuple(float(v) for v in rng.uniform(0.3, 1.2, 3)) if rng.random() < 0.7 else None
        parts.append(PartSpec(shape, Pose(np.eye(3), np.array([0.0, 0.0, z + s / 2])),
                              texture=names[int(rng.integers(len(names)))], tint_bgr=tint,
                              tile_m=float(rng.uniform(0.3, 2.0)), segments=8))
        z += s
    return tuple(parts)


def _random_trajectory(rng: np.random.Generator, motion: str, x: float, y: float, z: float, duration_s: float) -> Any:
    from flowavoid.sim.trajectories import Linear, Waypoints

    speed = float(rng.uniform(0.4, 4.0))
    heading = float(rng.uniform(0, 2 * math.pi))
    if motion == "crossing":
        v = (0.0, speed * (1 if rng.random() < 0.5 else -1), float(rng.uniform(-0.2, 0.2)) * speed)
        return Linear((x, y, z), v, t_ref_s=duration_s / 2)
    if motion == "approaching":
        return Linear((x, y, z), (-speed, -y / max(duration_s, 1.0) * float(rng.uniform(0, 1)), 0.0))
    if motion == "stop_and_go":
        t_stop = float(rng.uniform(0.2, 0.7)) * duration_s
        v = (speed * math.cos(heading), speed * math.sin(heading), 0.0)
        if rng.random() < 0.5:  # moves, then stands still
            return Linear((x, y, z), v, t_ref_s=0.0, t_end_s=t_stop)
        return Linear((x, y, z), v, t_ref_s=t_stop, t_start_s=t_stop)  # stands still, then moves
    pts = [(x, y, z)]
    for _ in range(5):
        px, py, pz = pts[-1]
        pts.append((px + float(rng.uniform(-1.5, 1.5)), py + float(rng.uniform(-1.5, 1.5)),
                    max(0.0, pz + float(rng.uniform(-0.5, 0.5)))))
    return Waypoints(pts, speed_mps=speed)


def random_scene(seed: int, settings: DatagenSettings, duration_s: float, hfov_deg: float) -> Any:
    """A scenario's world for ``seed`` with a random ground, sky and extra random movers."""
    from flowavoid.sim.scenarios import SCENARIOS
    from flowavoid.sim.spec import ObjectSpec
    from flowavoid.sim.textures import TEXTURES

    rng = np.random.default_rng([seed, 11])
    base = BASE_SCENARIOS[int(rng.integers(len(BASE_SCENARIOS)))]
    spec = SCENARIOS.create(base).build(seed)
    extra = []
    half = math.radians(hfov_deg) / 2 * 0.8
    for i in range(int(rng.integers(settings.extra_movers[0], settings.extra_movers[1] + 1))):
        x = _uniform(rng, settings.mover_distance_m)
        y = x * math.tan(half) * float(rng.uniform(-1, 1))
        z = float(rng.uniform(0.0, 2.0)) if rng.random() < 0.3 else 0.0
        motion = MOVER_MOTIONS[int(rng.integers(len(MOVER_MOTIONS)))]
        size = _uniform(rng, settings.mover_size_m)
        extra.append(ObjectSpec(f"mover_{i}", "box", _random_parts(rng, size),
                                _random_trajectory(rng, motion, x, y, z, duration_s)))
    ground = sorted(TEXTURES)[int(rng.integers(len(TEXTURES)))] if rng.random() < 0.5 else spec.ground_texture
    return replace(spec, objects=tuple(spec.objects) + tuple(extra), ground_texture=ground,
                   ground_tile_m=float(rng.uniform(2.0, 8.0)), sky_seed=int(rng.integers(7)),
                   description=f"datagen from {base}")


def _flight(rng: np.random.Generator, kind: str) -> Callable[[int, float], Command]:
    """A per-clip command law ``(step, time) -> Command`` of one camera-motion kind."""
    fwd = float(rng.uniform(0.5, 2.5))
    yaw = float(rng.uniform(15, 60)) * (1 if rng.random() < 0.5 else -1)
    lat = float(rng.uniform(0.3, 1.5)) * (1 if rng.random() < 0.5 else -1)
    hz = float(rng.uniform(0.2, 1.0))
    shake = float(rng.uniform(0.1, 0.6))

    def law(i: int, t: float) -> Command:
        jitter = rng.normal(0, shake, 4)
        if kind == "shake":
            return Command(0.3 * jitter[0], 0.3 * jitter[1], 0.3 * jitter[2], 20.0 * jitter[3])
        if kind == "drift":
            return Command(0.2 * math.sin(2 * math.pi * hz * t), 0.4 * math.cos(2 * math.pi * hz * t), 0.1 * jitter[2],
                           3.0 * jitter[3])
        if kind == "forward":
            return Command(fwd, 0.1 * jitter[1], 0.05 * jitter[2], 5.0 * jitter[3])
        if kind == "yaw":
            return Command(0.2 * fwd, 0.0, 0.0, yaw * math.sin(2 * math.pi * hz * t + 1.0))
        if kind == "strafe":
            return Command(0.1 * jitter[0], lat, 0.05 * jitter[2], 3.0 * jitter[3])
        if kind == "handheld":  # a tremor plus strong jitter on every axis
            tremor = math.sin(2 * math.pi * 3.0 * hz * t)
            return Command(0.5 * jitter[0] + 0.2 * tremor, 0.5 * jitter[1], 0.4 * jitter[2], 35.0 * jitter[3] + 10 * tremor)
        if kind == "orbit":  # strafe while yawing back toward the scene
            return Command(0.1 * jitter[0], lat, 0.05 * jitter[2], -25.0 * lat + 3.0 * jitter[3])
        return Command(fwd * 0.6, lat * math.sin(2 * math.pi * hz * t), 0.1 * jitter[2],
                       0.5 * yaw * math.sin(2 * math.pi * hz * t * 0.7) + 10.0 * jitter[3])

    return law


def _exposure(rng: np.random.Generator, settings: DatagenSettings) -> Callable[[np.ndarray], np.ndarray]:
    """A per-clip camera response: gain, gamma, noise, flicker, sometimes blur (BGR uint8 -> uint8)."""
    import cv2

    gain, gamma = _uniform(rng, settings.gain), _uniform(rng, settings.gamma)
    noise = _uniform(rng, settings.noise_gray)
    blur = rng.random() < settings.blur_prob
    lut_base = np.arange(256, dtype=np.float32) / 255.0

    def apply(img: np.ndarray) -> np.ndarray:
        g = gain * (1.0 + float(rng.normal(0, settings.flicker)))
        lut = np.clip(255.0 * g * lut_base ** gamma, 0, 255).astype(np.uint8)
        out = cv2.LUT(img, lut)
        if blur:
            out = cv2.GaussianBlur(out, (0, 0), 0.8)
        if noise > 0:
            out = np.clip(out + rng.normal(0, noise, out.shape), 0, 255).astype(np.uint8)
        return out

    return apply


def _pipeline(settings: DatagenSettings) -> Any:
    """The deployed front end (preprocess, flow, ego-motion); detection pinned to ``residual``."""
    from flowavoid.pipeline import Pipeline

    return Pipeline.from_preset(settings.preset, {"detection": {"name": "residual"}, "tracking": {"name": "none"}})


def generate_clip(seed: int, settings: DatagenSettings = DatagenSettings()) -> Clip:
    """Render one randomised clip and compute its samples (see the module doc)."""
    import cv2

    from flowavoid.detection.base import DetectorInput
    from flowavoid.sim.env import SimEnv

    rng = np.random.default_rng([seed, 23])
    hfov, fps = _uniform(rng, settings.hfov_deg), _uniform(rng, settings.fps)
    duration = settings.frames_per_clip / fps
    bad = [m for m in settings.camera_motions if m not in ALL_CAMERA_MOTIONS]
    if bad or not settings.camera_motions:
        raise ConfigError(f"datagen: camera_motions must be some of {ALL_CAMERA_MOTIONS}, got {bad}", key="camera_motions")
    motion = settings.camera_motions[int(rng.integers(len(settings.camera_motions)))]
    env = SimEnv(width=settings.render_width, height=settings.render_height, hfov_deg=hfov, fps=fps,
                 camera_pitch_deg=_uniform(rng, settings.pitch_deg), flow_truth=False, texture_size=128,
                 max_time_s=duration + 5.0, scene_factory=lambda s: random_scene(s, settings, duration, hfov))
    law, camera_response = _flight(rng, motion), _exposure(rng, settings)
    layers = [] if settings.distractor_prob <= 0 else random_distractors(  # own stream: the rest stays as it was
        np.random.default_rng([seed, 31]), (settings.render_height, settings.render_width), settings.distractor_prob, seed)
    pipeline = _pipeline(settings)
    feats, masks = [], []
    w, h = settings.feature_size
    with env:
        obs = env.reset(seed=seed)
        prev_truth = None
        for i in range(settings.frames_per_clip):
            truth = env.truth()
            image = apply_distractors(obs.frame.image, layers, i, truth.moving_labels > 0)
            frame = Frame(camera_response(image), obs.frame.timestamp_s, i)
            result = pipeline.process(frame)
            if result is not None and prev_truth is not None and i > settings.skip_frames:
                inp = DetectorInput(result.frame, result.next_frame, result.camera, result.flow, result.sparse,
                                    result.ego)
                feats.append(segmenter_features(inp, settings.feature_size).astype(np.float16))
                moving = _moving_now(prev_truth, env.spec, i - 1, fps)
                target = cv2.resize(moving.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
                masks.append(target.astype(np.uint8))
            prev_truth = truth
            step = env.step(law(i, i / fps))
            obs = step.observation
            if step.terminated or step.truncated:
                break
        info = {"seed": seed, "camera_motion": motion, "hfov_deg": round(hfov, 2), "fps": round(fps, 2),
                "scene": env.spec.description, "distractors": [type(d).__name__.lower() for d in layers]}
    if not feats:
        return Clip(seed, np.zeros((0, 7, h, w), np.float16), np.zeros((0, h, w), np.uint8), info)
    return Clip(seed, np.stack(feats), np.stack(masks), info)


def _moving_now(truth: Any, spec: Any, index: int, fps: float) -> np.ndarray:
    """``(H, W)`` bool: pixels of objects that move between frame ``index`` and the next."""
    from flowavoid.sim.spec import part_poses

    by_name = {o.name: o for o in spec.objects}
    labels = truth.moving_labels
    keep = np.zeros(256, bool)
    t = np.array([index / fps, (index + 1) / fps])
    for o in truth.objects:
        if not o.moving or o.label <= 0 or o.name not in by_name:
            continue
        moved = max(float(np.abs(p[1] - p[0]).max()) + float(np.abs(r[1] - r[0]).max())
                    for r, p in part_poses(by_name[o.name], t))
        keep[o.label] = moved > 1e-4
    return keep[labels]


def generate_dataset(seeds: Sequence[int], settings: DatagenSettings = DatagenSettings(), *,
                     on_clip: Callable[[Clip], None] | None = None) -> dict[str, Any]:
    """Clips for every seed (training seeds only), stacked: ``features``, ``masks``, ``clip`` (index per sample)."""
    from flowavoid.splits import SIM_TRAINING_SEEDS

    bad = [s for s in seeds if s not in SIM_TRAINING_SEEDS]
    if bad:
        raise ConfigError(f"datagen: seeds must come from SIM_TRAINING_SEEDS ({SIM_TRAINING_SEEDS.start}-"
                          f"{SIM_TRAINING_SEEDS.stop - 1}), got {bad[:5]}", key="seeds")
    feats, masks, clip_of, infos = [], [], [], []
    for k, seed in enumerate(seeds):
        clip = generate_clip(int(seed), settings)
        if on_clip is not None:
            on_clip(clip)
        if not len(clip.features):
            continue
        feats.append(clip.features)
        masks.append(clip.masks)
        clip_of.append(np.full(len(clip.masks), k, np.int32))
        infos.append(clip.info)
    if not feats:
        raise ConfigError("datagen: no samples were generated (every clip ended at once)", key="seeds")
    return {"features": np.concatenate(feats), "masks": np.concatenate(masks), "clip": np.concatenate(clip_of),
            "clips": infos, "settings": asdict(settings)}
