"""The flow-backend interface and its registry.

Two ways to call a backend:

* :meth:`FlowBackend.compute` ``(prev, next)`` -- stateless, one pair of images;
* :meth:`FlowBackend.update` ``(frame)`` -- streaming; keeps the previous frame and returns the
  flow from it to ``frame`` (None on the first frame).  :meth:`FlowBackend.reset` forgets it.

Dense backends return :class:`~flowavoid.types.FlowField` (``(H, W, 2)`` float32, x then y,
pixels per frame); sparse ones :class:`~flowavoid.types.SparseFlow`.  Inputs may be
:class:`~flowavoid.types.Frame` values or ``(H, W)`` / ``(H, W, 3)`` uint8 arrays; backends
convert to what the underlying method needs at their edge.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.registry import Registry
from flowavoid.settings import Configurable
from flowavoid.types import FlowField, Frame, SparseFlow

__all__ = ["FlowBackend", "DenseFlowBackend", "SparseFlowBackend", "FLOW_BACKENDS", "as_gray", "as_bgr", "check_image"]

FLOW_BACKENDS: Registry[FlowBackend] = Registry(
    "flow backend", builtin_modules=("flowavoid.flow.sparse", "flowavoid.flow.dense"),
)

ImageLike = Frame | np.ndarray


def check_image(image: ImageLike, what: str) -> np.ndarray:
    """The uint8 ``(H, W)`` or ``(H, W, 3)`` array of a Frame or array; ShapeError otherwise."""
    arr = image.image if isinstance(image, Frame) else image
    if not isinstance(arr, np.ndarray):
        raise ShapeError(f"{what}: expected a Frame or a numpy array, got {type(image).__name__}")
    if arr.dtype != np.uint8:
        raise ShapeError(f"{what}: expected uint8 pixels, got {arr.dtype}")
    if arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[..., 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[2] == 3)):
        raise ShapeError(f"{what}: expected (H, W) gray or (H, W, 3) BGR, got shape {arr.shape}")
    if arr.shape[0] < 8 or arr.shape[1] < 8:
        raise ShapeError(f"{what}: expected at least 8x8 pixels, got {arr.shape[1]}x{arr.shape[0]}")
    return arr


def as_gray(image: ImageLike, what: str = "image") -> np.ndarray:
    """``(H, W)`` uint8 from a Frame or an array (gray or BGR)."""
    import cv2

    if isinstance(image, Frame):
        return image.gray
    arr = check_image(image, what)
    return arr if arr.ndim == 2 else cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY)


def as_bgr(image: ImageLike, what: str = "image") -> np.ndarray:
    """``(H, W, 3)`` uint8 BGR from a Frame or an array (gray or BGR)."""
    import cv2

    arr = check_image(image, what)
    return cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR) if arr.ndim == 2 else arr


class FlowBackend(Configurable, ABC):
    """Base class of every optical-flow backend."""

    #: ``"dense"`` or ``"sparse"``.
    kind: ClassVar[str] = "dense"
    #: One-line description for ``flowavoid backends``.
    summary: ClassVar[str] = ""
    #: Whether the backend is meant for offline reference use only (too slow for flight).
    reference_only: ClassVar[bool] = False
    #: Smallest ``(height, width)`` the backend accepts (below it OpenCV misbehaves).
    min_size_px: ClassVar[tuple[int, int]] = (8, 8)

    def __init__(self, settings: Any = None, **overrides: Any) -> None:
        super().__init__(settings, **overrides)
        self._prev: ImageLike | None = None

    @property
    def name(self) -> str:
        return self.registry_name or type(self).__name__

    def check_pair(self, prev: ImageLike, nxt: ImageLike) -> tuple[np.ndarray, np.ndarray]:
        a = check_image(prev, f"{self.name}: prev")
        b = check_image(nxt, f"{self.name}: next")
        if a.shape[:2] != b.shape[:2]:
            raise ShapeError(f"{self.name}: prev is {a.shape[1]}x{a.shape[0]} but next is {b.shape[1]}x{b.shape[0]}; frames must have one size")
        return a, b

    @abstractmethod
    def compute(self, prev: ImageLike, nxt: ImageLike) -> FlowField | SparseFlow:
        """Flow from ``prev`` to ``nxt``."""

    def update(self, frame: ImageLike) -> FlowField | SparseFlow | None:
        """Flow from the previous frame given to ``frame``; None for the first frame."""
        prev, self._prev = self._prev, frame
        if prev is None:
            return None
        return self.compute(prev, frame)

    def reset(self) -> None:
        """Forget the previous frame (and any other state across frames)."""
        self._prev = None


class DenseFlowBackend(FlowBackend):
    """A backend that gives a flow vector for every pixel."""

    kind: ClassVar[str] = "dense"

    @abstractmethod
    def compute(self, prev: ImageLike, nxt: ImageLike) -> FlowField:
        ...

    def update(self, frame: ImageLike) -> FlowField | None:  # type: ignore[override]
        return super().update(frame)  # type: ignore[return-value]

    @staticmethod
    def wrap(flow: np.ndarray, name: str, confidence: np.ndarray | None = None) -> FlowField:
        """Package a backend's raw output in the one layout: (H, W, 2) float32, finite."""
        out = np.ascontiguousarray(flow, dtype=np.float32)
        if not np.all(np.isfinite(out)):
            out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
        return FlowField(out, confidence, name)


class SparseFlowBackend(FlowBackend):
    """A backend that tracks a set of points."""

    kind: ClassVar[str] = "sparse"

    @abstractmethod
    def compute(self, prev: ImageLike, nxt: ImageLike, points: np.ndarray | None = None) -> SparseFlow:  # type: ignore[override]
        """Track ``points`` ((N, 2) float32 x, y; detected afresh when None) from prev to next."""

    def update(self, frame: ImageLike) -> SparseFlow | None:  # type: ignore[override]
        return super().update(frame)  # type: ignore[return-value]
