"""Generated scenes with a known answer for false looming: nothing on a collision course (or one thing).

Each scene is a short video from a static or hovering camera (a pinhole
:class:`~flowavoid.types.CameraModel`) over a textured background, with textured objects
placed in 3-D and projected exactly.  The answer is known by construction:

* ``crossing``: objects moving sideways at a constant depth (no expansion at all);
* ``passing``: one object flying toward the camera's plane on a straight line that misses the
  camera by at least its own width (its focus of expansion lies outside its image);
* ``traffic``: a cluster of objects driving down a "road" below the camera toward it, all with
  the road's vanishing point as focus of expansion, passing under the camera (the CDnet
  highway situation, generated);
* ``foliage``: a leaves texture swaying (a smooth, oscillating displacement field: local
  expansion and contraction that never approaches);
* ``hover``: a hovering camera's jitter (a small random similarity each frame, mean-reverting)
  over a textured plane, with one object crossing;
* ``head_on``: the positive control, one object on a collision course (the line it flies on
  passes through the camera's body), with its exact time to contact per frame.

Only ``head_on`` has something approaching; every frame of the others is a frame where a
looming detection is a false alarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flowavoid.types import CameraModel

__all__ = ["SCENE_KINDS", "NEGATIVE_KINDS", "LoomingScene", "SceneObject", "make_scene", "scene_objects"]

SCENE_KINDS = ("crossing", "passing", "traffic", "foliage", "hover", "head_on")
NEGATIVE_KINDS = tuple(k for k in SCENE_KINDS if k != "head_on")
_OBJECT_TEXTURES = ("cloth", "bark", "brick", "noise")


@dataclass(frozen=True)
class SceneObject:
    """One object: a textured rectangle ``size_m`` wide (height ``aspect`` times that), facing the camera.

    ``start_m`` ``(X, Y, Z)`` in the camera frame (x right, y down, z forward) and
    ``velocity_mps``; it moves in a straight line.
    """

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    size_m: float
    aspect: float = 1.0
    texture: str = "cloth"

    def position(self, t_s: float) -> np.ndarray:
        return np.add(self.start_m, np.multiply(self.velocity_mps, t_s))

    def ttc_s(self, t_s: float) -> float:
        """Time until it meets the camera's plane (``inf`` when it does not approach)."""
        z, vz = float(self.position(t_s)[2]), self.velocity_mps[2]
        return z / -vz if vz < 0 else math.inf

    def on_collision_course(self, body_radius_m: float = 0.0) -> bool:
        """Whether the line it flies on crosses the camera's plane within its own outline (grown by ``body_radius_m``)."""
        x, y, z = self.start_m
        vx, vy, vz = self.velocity_mps
        if vz >= 0:
            return False
        t = z / -vz
        hit_x, hit_y = x + vx * t, y + vy * t  # where its centre crosses the plane z = 0
        return (abs(hit_x) <= self.size_m / 2 + body_radius_m
                and abs(hit_y) <= self.aspect * self.size_m / 2 + body_radius_m)


@dataclass(frozen=True)
class LoomingScene:
    """A generated scene: ``frames`` (BGR uint8 ``(H, W, 3)``) at ``fps``, and the answer.

    ``approaching`` is True only when an object is on a collision course; ``ttc_s`` ``(N,)`` is
    then its exact time to contact per frame (``inf`` elsewhere), and ``boxes`` ``(N, 4)`` its
    image box ``(x0, y0, x1, y1)`` per frame (NaN where it is not in view).
    """

    kind: str
    seed: int
    fps: float
    frames: list[np.ndarray]
    approaching: bool
    ttc_s: np.ndarray
    boxes: np.ndarray
    objects: tuple[SceneObject, ...] = field(default=())


def make_scene(kind: str, *, seed: int, size: tuple[int, int] = (320, 240), fps: float = 25.0,
               n_frames: int = 40, noise_std: float = 2.0) -> LoomingScene:
    """The scene ``kind`` (one of :data:`SCENE_KINDS`), deterministic given ``seed``.

    Examples
    --------
    >>> scene = make_scene("passing", seed=0, n_frames=5)
    >>> len(scene.frames), scene.frames[0].shape, scene.approaching
    (5, (240, 320, 3), False)
    >>> make_scene("head_on", seed=0, n_frames=5).approaching
    True
    """
    if kind not in SCENE_KINDS:
        from flowavoid.errors import ConfigError

        raise ConfigError(f"make_scene: unknown scene kind {kind!r}; expected one of {', '.join(SCENE_KINDS)}")
    if n_frames < 2 or fps <= 0:
        from flowavoid.errors import ConfigError

        raise ConfigError(f"make_scene: expected n_frames >= 2 and fps > 0, got {n_frames} and {fps}")
    rng = np.random.default_rng(seed)
    w, h = size
    cam = CameraModel(w, h)
    objects = _objects(kind, rng)
    background = _background(kind, rng, w, h)
    jitter = _jitter(rng, n_frames) if kind == "hover" else None
    sway = _sway_fields(rng, w, h) if kind == "foliage" else None
    frames, ttc, boxes = [], np.full(n_frames, math.inf), np.full((n_frames, 4), np.nan)
    textures = {o.texture: _object_texture(o.texture, seed) for o in objects}
    for i in range(n_frames):
        t = i / fps
        image = _background_at(background, w, h, i, fps, jitter, sway)
        for k in sorted(range(len(objects)), key=lambda j: -float(objects[j].position(t)[2])):  # far ones first
            obj = objects[k]
            box = _draw(image, obj, textures[obj.texture], t, cam)
            if kind == "head_on" and k == 0 and box is not None:
                ttc[i], boxes[i] = obj.ttc_s(t), box
        if noise_std > 0:
            image = np.clip(image + np.random.default_rng(seed * 1000 + i).normal(0, noise_std, image.shape),
                            0, 255).astype(np.uint8)
        frames.append(image)
    approaching = any(o.on_collision_course() for o in objects)
    return LoomingScene(kind, seed, fps, frames, approaching, ttc, boxes, objects)


def scene_objects(kind: str, *, seed: int) -> tuple[SceneObject, ...]:
    """The objects of ``make_scene(kind, seed=seed)``, without rendering it."""
    return _objects(kind, np.random.default_rng(seed))


def _objects(kind: str, rng: np.random.Generator) -> tuple[SceneObject, ...]:
    """The scene's objects, drawn so that the answer holds (see the module docstring)."""
    def tex() -> str:
        return str(rng.choice(_OBJECT_TEXTURES))

    if kind in ("crossing", "hover"):
        out = []
        for _ in range(int(rng.integers(1, 4)) if kind == "crossing" else 1):
            z = float(rng.uniform(1.5, 4.0))
            side = float(rng.choice([-1.0, 1.0]))
            speed = float(rng.uniform(0.8, 3.0))
            heading = float(rng.uniform(-0.5, 0.5))  # radians from horizontal
            out.append(SceneObject((-side * z * 0.6, float(rng.uniform(-0.3, 0.3)) * z, z),
                                   (side * speed * math.cos(heading), speed * math.sin(heading) * 0.3, 0.0),
                                   float(rng.uniform(0.5, 1.5)), float(rng.uniform(0.6, 1.6)), tex()))
        return tuple(out)
    if kind in ("passing", "head_on"):
        z0, size = float(rng.uniform(4.0, 7.0)), float(rng.uniform(0.5, 1.2))
        speed = float(rng.uniform(1.5, 3.0))
        t_hit = z0 / speed
        x0, y0 = float(rng.uniform(-0.25, 0.25)) * z0, float(rng.uniform(-0.15, 0.15)) * z0
        if kind == "head_on":  # it meets the camera's plane within its own outline
            hit = rng.uniform(-0.3, 0.3, 2) * size / 2
        else:  # ... or beside the camera by at least its own width
            angle = float(rng.uniform(0, 2 * math.pi))
            hit = np.array([math.cos(angle), math.sin(angle)]) * size * float(rng.uniform(1.2, 2.5))
        v = ((float(hit[0]) - x0) / t_hit, (float(hit[1]) - y0) / t_hit, -speed)
        return (SceneObject((x0, y0, z0), v, size, float(rng.uniform(0.8, 1.25)), tex()),)
    if kind == "traffic":  # cars below the camera, driving toward it along the road
        speed, height = float(rng.uniform(8.0, 16.0)), float(rng.uniform(2.5, 5.0))
        out = []
        for _ in range(int(rng.integers(3, 6))):
            z = float(rng.uniform(12.0, 30.0))
            out.append(SceneObject((float(rng.uniform(-3.5, 3.5)), height - 0.8, z), (0.0, 0.0, -speed),
                                   float(rng.uniform(1.8, 2.4)), 0.6, tex()))
        return tuple(out)
    return ()  # foliage: nothing moves but the leaves


def _object_texture(name: str, seed: int) -> np.ndarray:
    from flowavoid.sim.textures import make_texture
    from flowavoid.testing import textured_image

    return textured_image(256, 256, seed=seed + 77) if name == "noise" else make_texture(name, size=256, seed=seed)


def _background(kind: str, rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    from flowavoid.sim.textures import make_texture

    name = "leaves" if kind == "foliage" else str(rng.choice(["grass", "leaves", "brick", "bark"]))
    big = make_texture(name, size=512, seed=int(rng.integers(0, 1000)))
    import cv2

    return cv2.resize(big, (w + 64, h + 64), interpolation=cv2.INTER_AREA)  # a margin for the jitter


def _jitter(rng: np.random.Generator, n: int) -> np.ndarray:
    """``(n, 4)`` hovering jitter per frame: dx, dy (pixels), rotation (degrees), log-scale; mean-reverting."""
    state, out = np.zeros(4), np.zeros((n, 4))
    step = np.array([0.7, 0.7, 0.12, 0.002])
    for i in range(n):
        state = 0.85 * state + rng.normal(0, 1, 4) * step
        out[i] = state
    return out


def _sway_fields(rng: np.random.Generator, w: int, h: int) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Two smooth unit fields (x and y sway per pixel), the sway amplitude (pixels) and period (s)."""
    import cv2

    fields = []
    for _ in range(2):
        f = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), float(rng.uniform(12, 25)))
        fields.append(f / (np.abs(f).max() + 1e-9))
    return fields[0], fields[1], float(rng.uniform(1.5, 4.0)), float(rng.uniform(0.8, 2.0))


def _background_at(background: np.ndarray, w: int, h: int, i: int, fps: float, jitter: np.ndarray | None,
                   sway: tuple[np.ndarray, np.ndarray, float, float] | None) -> np.ndarray:
    import cv2

    if sway is not None:
        fx, fy, amp, period = sway
        phase = 2 * math.pi * i / (fps * period)
        gy, gx = np.mgrid[0:h, 0:w].astype(np.float32)
        map_x = gx + 32 + amp * fx * math.sin(phase)
        map_y = gy + 32 + amp * fy * math.sin(phase + 1.0)
        return cv2.remap(background, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    if jitter is not None:
        dx, dy, rot, log_s = jitter[i]
        m = cv2.getRotationMatrix2D(((w - 1) / 2 + 32, (h - 1) / 2 + 32), float(rot), float(math.exp(log_s)))
        m[:, 2] += (dx - 32, dy - 32)
        return cv2.warpAffine(background, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return background[32:32 + h, 32:32 + w].copy()


def _draw(image: np.ndarray, obj: SceneObject, texture: np.ndarray, t_s: float,
          cam: CameraModel) -> tuple[float, float, float, float] | None:
    """Project ``obj`` at ``t_s`` and paint it into ``image`` (in place); its box, or None when out of view."""
    import cv2

    x, y, z = (float(v) for v in obj.position(t_s))
    if z < 0.3:
        return None
    u, v = cam.fx * x / z + cam.cx, cam.fy * y / z + cam.cy
    sw, sh = cam.fx * obj.size_m / z, cam.fy * obj.size_m * obj.aspect / z
    h, w = image.shape[:2]
    box = (u - sw / 2, v - sh / 2, u + sw / 2, v + sh / 2)
    if box[2] < 0 or box[0] > w - 1 or box[3] < 0 or box[1] > h - 1:
        return None
    th, tw = texture.shape[:2]
    m = np.float32([[sw / tw, 0, box[0]], [0, sh / th, box[1]]])
    inside = cv2.warpAffine(np.full((th, tw), 255, np.uint8), m, (w, h)) > 127
    image[inside] = cv2.warpAffine(texture, m, (w, h))[inside]
    return (max(0.0, box[0]), max(0.0, box[1]), min(w - 1.0, box[2]), min(h - 1.0, box[3]))
