"""A built-in synthetic scene generated in code: ``flowavoid demo`` needs no download.

A large textured background is viewed through a camera that pans and slowly zooms in (as a drone
flying forward while drifting would see it), and textured objects move independently across it.
Everything is known exactly: the background's flow, every object's mask and velocity, so the
same generator also gives tests their answers.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from flowavoid.frames.base import SOURCES, FrameSource
from flowavoid.settings import Settings
from flowavoid.testing import random_blob_mask, textured_image

__all__ = ["SyntheticScene", "SceneTruth", "DemoSource"]


@dataclass(frozen=True, eq=False)
class SceneTruth:
    """Ground truth for frame ``index``.

    ``flow`` is the exact flow from this frame to the next (background by the camera's motion,
    object pixels by the object's motion); ``labels`` holds 0 for background and ``k`` for the
    ``k``-th object; ``boxes`` are the objects' xyxy boxes (rows for objects not in view are NaN).
    """

    index: int
    flow: np.ndarray
    labels: np.ndarray
    boxes: np.ndarray


class SyntheticScene:
    """Deterministic scene generator.

    Parameters
    ----------
    width, height:
        Frame size.
    n_objects:
        Independently moving objects.
    pan_pxpf:
        Camera pan, background pixels per frame (x, y); the background moves opposite.
    zoom_per_frame:
        Relative zoom per frame (forward flight makes the background expand).
    object_speed_pxpf:
        Speed of each object across the image.
    seed:
        Fixes textures, object shapes and paths.
    """

    def __init__(self, width: int = 320, height: int = 240, *, n_objects: int = 2,
                 pan_pxpf: tuple[float, float] = (1.5, 0.3), zoom_per_frame: float = 0.002,
                 object_speed_pxpf: float = 3.0, seed: int = 0) -> None:
        import cv2

        self.width, self.height = width, height
        self.pan = np.array(pan_pxpf, np.float64)
        self.zoom = float(zoom_per_frame)
        rng = np.random.default_rng(seed)
        margin = 2.0
        self._world = textured_image(int(height * margin), int(width * margin), seed=seed, scales=(1.5, 4.0, 12.0))
        self._world_center = np.array([self._world.shape[1] / 2.0, self._world.shape[0] / 2.0])
        self._objects = []
        for k in range(n_objects):
            radius = float(rng.uniform(0.12, 0.18) * min(width, height))
            size = int(np.ceil(radius * 2.6))
            patch = textured_image(size, size, seed=seed * 101 + k + 1, scales=(1.0, 3.0))
            tint = np.array(rng.uniform(0.6, 1.4, 3))
            patch = np.clip(patch.astype(np.float32) * tint, 0, 255).astype(np.uint8)
            mask = random_blob_mask(size, size, (size / 2, size / 2), radius, seed=seed * 7 + k, wobble=0.2)
            mask = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
            angle = rng.uniform(0, 2 * np.pi)
            velocity = object_speed_pxpf * np.array([np.cos(angle), np.sin(angle)])
            start = np.array([rng.uniform(0.25, 0.75) * width, rng.uniform(0.3, 0.7) * height])
            self._objects.append((patch, mask, start, velocity))

    def _camera_matrix(self, t: int) -> np.ndarray:
        """2x3 affine mapping world texture pixels to image pixels at frame ``t``."""
        s = (1.0 + self.zoom) ** t
        center = self._world_center + self.pan * t
        img_c = np.array([(self.width - 1) / 2.0, (self.height - 1) / 2.0])
        return np.array([[s, 0.0, img_c[0] - s * center[0]], [0.0, s, img_c[1] - s * center[1]]])

    def _object_position(self, k: int, t: int) -> np.ndarray:
        """Object centre at frame ``t``, bouncing inside the frame."""
        _, mask, start, velocity = self._objects[k]
        pos = start + velocity * t
        half = mask.shape[0] / 2.0
        span = np.array([self.width, self.height], np.float64) - 2 * half
        rel = np.mod(pos - half, 2 * span)
        rel = np.where(rel > span, 2 * span - rel, rel)
        return rel + half

    def _object_velocity(self, k: int, t: int) -> np.ndarray:
        return self._object_position(k, t + 1) - self._object_position(k, t)

    def render(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Frame ``t`` as BGR uint8 and its label image (0 background, k+1 object k)."""
        import cv2

        image = cv2.warpAffine(self._world, self._camera_matrix(t), (self.width, self.height),
                               flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT101)
        labels = np.zeros((self.height, self.width), np.uint8)
        for k, (patch, mask, _, _) in enumerate(self._objects):
            c = self._object_position(k, t)
            half = patch.shape[0] / 2.0
            m = np.float32([[1, 0, c[0] - half], [0, 1, c[1] - half]])
            warped = cv2.warpAffine(patch, m, (self.width, self.height), flags=cv2.INTER_LINEAR)
            wmask = cv2.warpAffine(mask.astype(np.uint8) * 255, m, (self.width, self.height), flags=cv2.INTER_LINEAR) > 127
            image[wmask] = warped[wmask]
            labels[wmask] = k + 1
        return image, labels

    def truth(self, t: int) -> SceneTruth:
        """Exact flow from frame ``t`` to ``t + 1``, labels and boxes of frame ``t``."""
        _, labels = self.render(t)
        a0, a1 = self._camera_matrix(t), self._camera_matrix(t + 1)
        # Background: image point p at t comes from world q = A0^-1 p; at t+1 it is at A1 q.
        s_ratio = a1[0, 0] / a0[0, 0]
        xs, ys = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        flow = np.empty((self.height, self.width, 2), np.float32)
        flow[..., 0] = (s_ratio - 1.0) * xs + (a1[0, 2] - s_ratio * a0[0, 2])
        flow[..., 1] = (s_ratio - 1.0) * ys + (a1[1, 2] - s_ratio * a0[1, 2])
        boxes = np.full((len(self._objects), 4), np.nan, np.float32)
        for k in range(len(self._objects)):
            sel = labels == k + 1
            if sel.any():
                flow[sel] = self._object_velocity(k, t).astype(np.float32)
                yy, xx = np.nonzero(sel)
                boxes[k] = (xx.min(), yy.min(), xx.max(), yy.max())
        return SceneTruth(t, flow, labels, boxes)


@SOURCES.register("demo", aliases=("synthetic",))
class DemoSource(FrameSource):
    """The built-in synthetic scene as a frame source (``flowavoid run demo``)."""

    class Settings(Settings):
        width: int = Field(320, ge=32, le=4096, description="frame width")
        height: int = Field(240, ge=32, le=4096, description="frame height")
        frames: int = Field(90, ge=2, le=100000, description="number of frames")
        fps: float = Field(30.0, gt=0, description="frame rate for timestamps")
        n_objects: int = Field(2, ge=0, le=16, description="independently moving objects")
        pan_x_pxpf: float = Field(1.5, description="camera pan, x, pixels per frame")
        pan_y_pxpf: float = Field(0.3, description="camera pan, y, pixels per frame")
        zoom_per_frame: float = Field(0.002, ge=-0.05, le=0.05, description="relative zoom per frame")
        object_speed_pxpf: float = Field(3.0, ge=0, description="object speed, pixels per frame")
        seed: int = Field(0, ge=0, description="scene seed")
        max_frames: int | None = Field(None, ge=1, description="stop after this many frames")

    def __init__(self, settings=None, **overrides) -> None:  # type: ignore[no-untyped-def]
        super().__init__(settings, **overrides)
        s = self.settings
        self.scene = SyntheticScene(s.width, s.height, n_objects=s.n_objects, pan_pxpf=(s.pan_x_pxpf, s.pan_y_pxpf),
                                    zoom_per_frame=s.zoom_per_frame, object_speed_pxpf=s.object_speed_pxpf, seed=s.seed)
        self.fps = s.fps

    @property
    def name(self) -> str:
        return "demo scene"

    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None, str]]:
        s = self.settings
        n = s.frames if s.max_frames is None else min(s.frames, s.max_frames)
        for t in range(n):
            image, _ = self.scene.render(t)
            yield t, t / s.fps, image, "bgr"
