"""Image-space distractors for the segmenter's training clips: motion that is *not* a target.

Real footage moves in ways that are not independently moving objects: foliage sways, water
ripples, shadows slide over the ground.  The simulator renders none of them, so a network
trained on it alone marks them as objects (DAVIS ``blackswan``: the water).  Each distractor is
a per-clip layer applied to every rendered frame before the flow is computed; the target masks
are left as they are (a distractor is background), and the layers are drawn only where no
moving object is (objects stay in front), except shadows, which fall on everything.

* :class:`Water`: a region filled with a sum of travelling gratings (ripples whose pattern
  changes from frame to frame; its flow is incoherent), blended over the ground.
* :class:`Sway`: a region (tinted with a leafy texture) warped by a small oscillating
  displacement, 0.4-2.5 px at 320 px width (branches in the wind).
* :class:`Shadow`: a soft dark blob sliding across the frame, darkening what it covers.

All randomness comes from the generator passed in, so a clip is reproducible from its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Water", "Sway", "Shadow", "random_distractors", "apply_distractors", "DISTRACTOR_KINDS"]

DISTRACTOR_KINDS = ("water", "sway", "shadow")


def _soft_ellipse(shape: tuple[int, int], cx: float, cy: float, ax: float, ay: float, feather: float) -> np.ndarray:
    """``(H, W)`` float32 in 0..1: an ellipse with a soft edge of ``feather`` (fraction of its size)."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    r = np.sqrt(((xs - cx) / max(ax, 1.0)) ** 2 + ((ys - cy) / max(ay, 1.0)) ** 2)
    return np.clip((1.0 - r) / max(feather, 1e-3), 0.0, 1.0).astype(np.float32)


@dataclass
class Water:
    """Travelling ripples in a soft region: ``alpha`` blend of gratings over the frame."""

    region: np.ndarray  # (H, W) float32 0..1
    base_bgr: np.ndarray  # (3,)
    waves: np.ndarray  # (K, 5): kx, ky, omega, phase, amplitude
    alpha: float

    def apply(self, img: np.ndarray, t: int, free: np.ndarray) -> np.ndarray:
        h, w = img.shape[:2]
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        pattern = np.zeros((h, w), np.float32)
        for kx, ky, om, ph, amp in self.waves:
            pattern += amp * np.sin(kx * xs + ky * ys - om * t + ph)
        water = self.base_bgr[None, None, :] + pattern[..., None]
        a = (self.alpha * self.region * free)[..., None]
        return np.clip(img * (1 - a) + water * a, 0, 255).astype(np.uint8)


@dataclass
class Sway:
    """A leafy region whose content oscillates by a small displacement field."""

    region: np.ndarray  # (H, W) float32 0..1
    leaves: np.ndarray  # (H, W, 3) float32, blended into the region
    tint: float
    amp_px: float
    omega: float
    k: tuple[float, float]

    def apply(self, img: np.ndarray, t: int, free: np.ndarray) -> np.ndarray:
        import cv2

        h, w = img.shape[:2]
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        phase = self.k[0] * xs + self.k[1] * ys + self.omega * t
        dx = (self.amp_px * np.sin(phase)).astype(np.float32)
        dy = (0.4 * self.amp_px * np.cos(1.3 * phase)).astype(np.float32)
        leafy = img.astype(np.float32) * (1 - self.tint) + self.leaves * self.tint
        warped = cv2.remap(leafy, xs + dx, ys + dy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        a = (self.region * free)[..., None]
        return np.clip(img * (1 - a) + warped * a, 0, 255).astype(np.uint8)


@dataclass
class Shadow:
    """A soft dark blob moving linearly; it darkens everything it covers (objects too)."""

    start: tuple[float, float]
    velocity: tuple[float, float]
    axes: tuple[float, float]
    darkness: float

    def apply(self, img: np.ndarray, t: int, free: np.ndarray) -> np.ndarray:
        cx = self.start[0] + self.velocity[0] * t
        cy = self.start[1] + self.velocity[1] * t
        blob = _soft_ellipse(img.shape[:2], cx, cy, self.axes[0], self.axes[1], 0.5)
        return np.clip(img * (1 - self.darkness * blob)[..., None], 0, 255).astype(np.uint8)


def _region(rng: np.random.Generator, shape: tuple[int, int], lower: bool) -> np.ndarray:
    h, w = shape
    cy = float(rng.uniform(0.6, 0.95)) * h if lower else float(rng.uniform(0.1, 0.9)) * h
    return _soft_ellipse(shape, float(rng.uniform(0.1, 0.9)) * w, cy, float(rng.uniform(0.15, 0.6)) * w,
                         float(rng.uniform(0.1, 0.35)) * h, float(rng.uniform(0.1, 0.5)))


def _water(rng: np.random.Generator, shape: tuple[int, int]) -> Water:
    w = shape[1]
    waves = []
    for _ in range(int(rng.integers(3, 6))):
        lam = float(rng.uniform(0.03, 0.15)) * w
        ang = float(rng.uniform(0, 2 * math.pi))
        k = 2 * math.pi / lam
        waves.append((k * math.cos(ang), k * math.sin(ang), float(rng.uniform(0.3, 2.0)),
                      float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(4, 18))))
    return Water(_region(rng, shape, lower=True), rng.uniform(40, 180, 3).astype(np.float32),
                 np.array(waves, np.float32), float(rng.uniform(0.5, 1.0)))


def _sway(rng: np.random.Generator, shape: tuple[int, int], seed: int) -> Sway:
    import cv2

    from flowavoid.sim.textures import make_texture

    h, w = shape
    tex = make_texture("leaves" if rng.random() < 0.7 else "grass", size=128, seed=seed)
    reps = (int(math.ceil(h / tex.shape[0])) + 1, int(math.ceil(w / tex.shape[1])) + 1, 1)
    scale = float(rng.uniform(0.5, 2.0))
    tiled = np.tile(tex, reps)
    tiled = cv2.resize(tiled, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR)
    tiled = np.tile(tiled, (max(1, h // tiled.shape[0] + 1), max(1, w // tiled.shape[1] + 1), 1))[:h, :w]
    lam = float(rng.uniform(0.1, 0.5)) * w
    ang = float(rng.uniform(0, 2 * math.pi))
    return Sway(_region(rng, shape, lower=False), tiled.astype(np.float32), float(rng.uniform(0.3, 0.9)),
                float(rng.uniform(0.4, 2.5)) * w / 320.0, float(rng.uniform(0.4, 1.5)),
                (2 * math.pi / lam * math.cos(ang), 2 * math.pi / lam * math.sin(ang)))


def _shadow(rng: np.random.Generator, shape: tuple[int, int]) -> Shadow:
    h, w = shape
    speed = float(rng.uniform(1.0, 6.0)) * w / 320.0
    ang = float(rng.uniform(0, 2 * math.pi))
    return Shadow((float(rng.uniform(0, 1)) * w, float(rng.uniform(0.3, 1.0)) * h),
                  (speed * math.cos(ang), speed * math.sin(ang)),
                  (float(rng.uniform(0.05, 0.25)) * w, float(rng.uniform(0.04, 0.2)) * h), float(rng.uniform(0.25, 0.6)))


def random_distractors(rng: np.random.Generator, shape: tuple[int, int], prob: float, seed: int) -> list:
    """Each kind of :data:`DISTRACTOR_KINDS` independently with probability ``prob`` (one clip)."""
    out: list = []
    if rng.random() < prob:
        out.append(_water(rng, shape))
    if rng.random() < prob:
        out.append(_sway(rng, shape, seed))
    if rng.random() < prob:
        out.append(_shadow(rng, shape))
    return out


def apply_distractors(img: np.ndarray, layers: list, t: int, moving: np.ndarray | None) -> np.ndarray:
    """``img`` (H, W, 3) uint8 with every layer at frame ``t``; ``moving`` (H, W) bool keeps objects in front."""
    if not layers:
        return img
    free = np.ones(img.shape[:2], np.float32) if moving is None else (~moving).astype(np.float32)
    for layer in layers:
        img = layer.apply(img, t, free)
    return img
