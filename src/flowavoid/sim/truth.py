"""Exact ground truth per frame: depth, segmentation, moving-object masks and boxes, optical
flow with occlusions, distance and time to contact of every object.

Optical flow from frame ``t`` to ``t+1`` is computed, not estimated: every pixel of frame ``t``
is back-projected with its rendered depth, moved by the rigid motion of the part it shows
(static parts do not move; a moving part's motion is ``T(t+1) T(t)^-1`` from its scripted
trajectory), and projected into the camera at ``t+1``.  Sky pixels are directions at infinity
and move with the camera's rotation only.  A pixel is marked *occluded* when its point is not
what frame ``t+1`` shows there: it leaves the image, goes behind the camera, lies behind the
surface rendered at ``t+1`` (depth test with a tolerance), or lands on sky (or sky lands on
geometry).  Where it is not occluded, warping frame ``t+1`` by the flow reproduces frame ``t``
(``flowavoid.testing.warp_backward``), up to texture resampling.

Boxes are ``xyxy`` float32 pixel *edges* in the image convention of :mod:`flowavoid.types`
(origin at the top-left pixel's centre): a mask covering columns ``x0..x1`` gives
``x0 - 0.5 .. x1 + 0.5``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.types import CameraModel

__all__ = ["ObjectTruth", "FrameTruth", "FlowTruth", "compute_flow", "object_boxes",
           "OCCLUSION_REL_TOL", "OCCLUSION_ABS_TOL_M"]

#: Depth test tolerance: a point is hidden at t+1 when it lies further than
#: ``rendered * (1 + OCCLUSION_REL_TOL) + OCCLUSION_ABS_TOL_M``.
OCCLUSION_REL_TOL = 0.015
OCCLUSION_ABS_TOL_M = 0.02

_FAR_FILL_M = 1.0e6  # stands in for the sky's infinite depth in interpolation


def _round(v: float, nd: int = 4) -> float | None:
    return round(float(v), nd) if math.isfinite(v) else None


@dataclass(frozen=True, eq=False)
class ObjectTruth:
    """One scene object in one frame.

    Attributes
    ----------
    object_id:
        Its value in :attr:`FrameTruth.segmentation` (``k + 1`` for the scene's object ``k``).
    name, kind:
        From the scenario (``"person_0"``, ``"person"``).
    moving:
        Moves independently of the camera.
    label:
        Its instance label in :attr:`FrameTruth.moving_labels` (1..254), 0 for static objects.
    box:
        ``(x_min, y_min, x_max, y_max)`` pixel edges of its visible pixels, or None when unseen.
    pixels:
        Visible pixel count.
    distance_m:
        Clearance: distance from the drone's collision sphere to the object's surface
        (negative when in contact).
    ttc_s:
        Time until the drone's collision sphere would touch the object if both kept their
        current velocities (``inf`` when they are not on a collision course).
    position_m, velocity_mps:
        World position and velocity of the object's origin.
    """

    object_id: int
    name: str
    kind: str
    moving: bool
    label: int
    box: tuple[float, float, float, float] | None
    pixels: int
    distance_m: float
    ttc_s: float
    position_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.object_id, "name": self.name, "kind": self.kind, "moving": self.moving, "label": self.label,
            "box": None if self.box is None else [round(v, 2) for v in self.box], "pixels": self.pixels,
            "distance_m": _round(self.distance_m), "ttc_s": _round(self.ttc_s),
            "position_m": [round(v, 4) for v in self.position_m],
            "velocity_mps": [round(v, 4) for v in self.velocity_mps],
        }


@dataclass(frozen=True, eq=False)
class FrameTruth:
    """Ground truth of one rendered frame.

    Attributes
    ----------
    index, timestamp_s:
        The frame's number and simulated time.
    camera:
        Intrinsics.
    camera_position_m, camera_rotation:
        Camera pose: ``(3,)`` optical centre and ``(3, 3)`` ``R_wc`` (columns: camera x right,
        y down, z forward, in world coordinates; world is z-up).
    depth_m:
        ``(H, W)`` float32 depth along the optical axis, ``inf`` on the sky.
    segmentation:
        ``(H, W)`` int32 object ids: ``-1`` sky, ``0`` ground, ``k + 1`` scene object ``k``.
    moving_labels:
        ``(H, W)`` uint8: 0 background, 1..254 one label per independently moving object.
    objects:
        Every scene object (visible or not).
    drone_position_m, drone_velocity_mps:
        World position and velocity of the drone.
    """

    index: int
    timestamp_s: float
    camera: CameraModel
    camera_position_m: np.ndarray
    camera_rotation: np.ndarray
    depth_m: np.ndarray
    segmentation: np.ndarray
    moving_labels: np.ndarray
    objects: tuple[ObjectTruth, ...]
    drone_position_m: np.ndarray
    drone_velocity_mps: np.ndarray

    @property
    def moving_mask(self) -> np.ndarray:
        """``(H, W)`` bool: pixels of independently moving objects."""
        return self.moving_labels > 0

    @property
    def moving_boxes(self) -> np.ndarray:
        """``(M, 4)`` float32 boxes of the visible moving objects, in label order."""
        boxes = [o.box for o in sorted(self.objects, key=lambda o: o.label) if o.moving and o.box is not None]
        return np.asarray(boxes, np.float32).reshape(-1, 4)

    def nearest(self) -> ObjectTruth | None:
        """The object closest to the drone."""
        return min(self.objects, key=lambda o: o.distance_m, default=None)

    def to_json(self) -> dict[str, Any]:
        return {
            "frame": self.index, "timestamp_s": round(self.timestamp_s, 6),
            "camera": {"position_m": [round(float(v), 5) for v in self.camera_position_m],
                       "rotation": [[round(float(v), 7) for v in row] for row in self.camera_rotation]},
            "drone": {"position_m": [round(float(v), 5) for v in self.drone_position_m],
                      "velocity_mps": [round(float(v), 5) for v in self.drone_velocity_mps]},
            "objects": [o.to_json() for o in self.objects],
        }


@dataclass(frozen=True, eq=False)
class FlowTruth:
    """Exact optical flow between two consecutive frames.

    Attributes
    ----------
    flow:
        ``(H, W, 2)`` float32 pixels, x then y, from frame ``from_index`` to ``to_index``
        (zero where occluded).
    occluded:
        ``(H, W)`` bool: the pixel's point is not visible in the later frame (hidden, out of
        the image or behind the camera).
    out_of_frame:
        ``(H, W)`` bool subset of ``occluded``: the point leaves the image.
    defined:
        ``(H, W)`` bool: False where the point goes behind the camera (no flow exists; the
        flow there is 0 and ``.flo`` files mark it unknown).
    appearance_changed:
        ``(H, W)`` bool: pixels on surfaces whose texture level changed between the frames
        (see :meth:`~flowavoid.sim.scene.Scene.update_lod`); the flow is exact there, but the
        brightness is not conserved.  None when nothing changed.
    """

    flow: np.ndarray
    occluded: np.ndarray
    out_of_frame: np.ndarray
    from_index: int
    to_index: int
    defined: np.ndarray | None = None
    appearance_changed: np.ndarray | None = None

    @property
    def photometric_valid(self) -> np.ndarray:
        """``(H, W)`` bool: not occluded and brightness conserved (for warping checks)."""
        if self.appearance_changed is None:
            return ~self.occluded
        return ~(self.occluded | self.appearance_changed)

    @property
    def valid(self) -> np.ndarray:
        """``(H, W)`` bool: not occluded."""
        return ~self.occluded


def compute_flow(depth0: np.ndarray, part0: np.ndarray, pose0: tuple[np.ndarray, np.ndarray],
                 pose1: tuple[np.ndarray, np.ndarray], depth1: np.ndarray, part1: np.ndarray,
                 camera: CameraModel, rays: np.ndarray, *,
                 part_motion: dict[int, tuple[np.ndarray, np.ndarray]] | None = None,
                 changed_parts: np.ndarray | None = None, from_index: int = 0, to_index: int = 1) -> FlowTruth:
    """Exact flow from frame 0 to frame 1 (see the module notes).

    Parameters
    ----------
    depth0, depth1:
        ``(H, W)`` float32 depths (``inf`` = sky) of the two frames.
    part0, part1:
        ``(H, W)`` int32 part indices (``-1`` = sky) of the two frames.
    pose0, pose1:
        Camera poses ``(R_wc (3, 3), c (3,))``.
    camera:
        Intrinsics of both frames.
    rays:
        ``(H, W, 3)`` :func:`~flowavoid.sim.camera.pixel_rays` of ``camera`` (precomputed).
    part_motion:
        World rigid motion ``(R, t)`` (``x1 = R x0 + t``) of each part that moved between the
        frames; parts not listed are static.
    changed_parts:
        Parts whose texture changed between the frames (marked in ``appearance_changed``).
    """
    h, w = camera.height, camera.width
    _check_shapes((h, w), (("depth0", depth0), ("depth1", depth1), ("part0", part0), ("part1", part1)))
    r0, c0 = (np.asarray(a, np.float64) for a in pose0)
    r1, c1 = (np.asarray(a, np.float64) for a in pose1)
    rx = rays[0, :, 0]  # (W,) normalised x of each column
    ry = rays[:, 0, 1]  # (H,) normalised y of each row
    sky = ~np.isfinite(depth0)
    any_sky = bool(sky.any())
    z0 = np.where(sky, np.float32(1.0), depth0) if any_sky else depth0
    keep_t = (~sky).astype(np.float32) if any_sky else None  # sky points are directions: no translation
    x1, y1, z1 = _static_points(z0, keep_t, rx, ry, r1.T @ r0, r1.T @ (c0 - c1))
    if part_motion:
        _move_parts((x1, y1, z1), part0, z0, rx, ry, w, (r0, c0), (r1, c1), part_motion)
    ahead = z1 > 1e-6
    u1, v1 = _project(camera, x1, y1, z1, ahead)
    flow = np.empty((h, w, 2), np.float32)
    flow[..., 0] = u1 - np.arange(w, dtype=np.float32)[None, :]
    flow[..., 1] = v1 - np.arange(h, dtype=np.float32)[:, None]
    inside = ahead & (u1 >= 0) & (u1 <= w - 1) & (v1 >= 0) & (v1 <= h - 1)
    out_of_frame = ~inside
    occluded = out_of_frame | _hidden(u1, v1, z1, inside, depth1, part1, sky if any_sky else None)
    if not ahead.all():
        flow[~ahead] = 0.0
    return FlowTruth(flow=flow, occluded=occluded, out_of_frame=out_of_frame, from_index=from_index, to_index=to_index,
                     defined=ahead, appearance_changed=_changed_mask(part0, changed_parts))


def _check_shapes(shape: tuple[int, int], arrays: tuple[tuple[str, np.ndarray], ...]) -> None:
    for name, arr in arrays:
        if arr.shape != shape:
            raise ShapeError(f"compute_flow: expected {name} of shape {shape}, got {arr.shape}")


def _static_points(z0: np.ndarray, keep_t: np.ndarray | None, rx: np.ndarray, ry: np.ndarray, ra: np.ndarray,
                   ta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame 0's pixels as static points in camera 1: ``(x1, y1, z1)``, each ``(H, W)`` float32.

    ``x1 = A (z ray) + b`` with ``A = R1^T R0`` (``ra``), ``b = R1^T (c0 - c1)`` (``ta``);
    computed per component because the rays are separable (x varies by column, y by row).
    ``keep_t`` is 0 on sky pixels (directions: no translation), None without sky.
    """
    p1 = []
    for i in range(3):
        row = (np.float32(ra[i, 0]) * rx)[None, :] + (np.float32(ra[i, 1]) * ry)[:, None] + np.float32(ra[i, 2])
        comp = z0 * row
        comp += np.float32(ta[i]) if keep_t is None else np.float32(ta[i]) * keep_t
        p1.append(comp)
    x1, y1, z1 = p1
    return x1, y1, z1


def _move_parts(points: tuple[np.ndarray, np.ndarray, np.ndarray], part0: np.ndarray, z0: np.ndarray,
                rx: np.ndarray, ry: np.ndarray, w: int, pose0: tuple[np.ndarray, np.ndarray],
                pose1: tuple[np.ndarray, np.ndarray], part_motion: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
    """Overwrite, in ``points`` (in place), the pixels of each moved part with its rigid motion applied."""
    (r0, c0), (r1, c1) = pose0, pose1
    x1, y1, z1 = points
    flat_part = part0.reshape(-1)
    present = np.bincount(flat_part + 1, minlength=1)
    for k, (rm, tm) in part_motion.items():
        if k + 1 >= present.shape[0] or present[k + 1] == 0:
            continue
        idx = np.flatnonzero(flat_part == k)
        rk = r1.T @ rm @ r0
        tk = r1.T @ (rm @ c0 + tm - c1)
        zz = z0.reshape(-1)[idx]
        px, py = rx[idx % w] * zz, ry[idx // w] * zz
        for comp, i in ((x1, 0), (y1, 1), (z1, 2)):
            comp.reshape(-1)[idx] = rk[i, 0] * px + rk[i, 1] * py + rk[i, 2] * zz + tk[i]


def _project(camera: CameraModel, x1: np.ndarray, y1: np.ndarray, z1: np.ndarray,
             ahead: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(u, v)`` in frame 1 of camera-1 points (those not ``ahead`` are left undivided)."""
    inv_z = np.float32(1.0) / np.where(ahead, z1, np.float32(1.0))
    u1 = np.float32(camera.fx) * x1 * inv_z + np.float32(camera.cx)
    v1 = np.float32(camera.fy) * y1 * inv_z + np.float32(camera.cy)
    return u1, v1


def _hidden(u1: np.ndarray, v1: np.ndarray, z1: np.ndarray, inside: np.ndarray, depth1: np.ndarray,
            part1: np.ndarray, sky: np.ndarray | None) -> np.ndarray:
    """``(H, W)`` bool: the point is not what frame 1 shows where it lands.

    It lies behind the surface rendered there (depth test with a tolerance) or lands on sky;
    a sky pixel of frame 0 (``sky``; None when frame 0 has none) is hidden where it lands on geometry.
    """
    import cv2

    u_s = np.where(inside, u1, np.float32(0.0))
    v_s = np.where(inside, v1, np.float32(0.0))
    d1 = np.where(np.isfinite(depth1), depth1, np.float32(_FAR_FILL_M))
    d_at = cv2.remap(d1, u_s, v_s, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sky_at = cv2.remap((part1 < 0).view(np.uint8), u_s, v_s, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE) > 0
    behind = z1 > d_at * np.float32(1.0 + OCCLUSION_REL_TOL) + np.float32(OCCLUSION_ABS_TOL_M)
    return np.where(sky, ~sky_at, sky_at | behind) if sky is not None else (sky_at | behind)


def _changed_mask(part0: np.ndarray, changed_parts: np.ndarray | None) -> np.ndarray | None:
    """``(H, W)`` bool: frame 0's pixels on a part whose texture changed; None when none did."""
    if changed_parts is None or not len(changed_parts):
        return None
    lut = np.zeros(max(int(part0.max()), int(np.max(changed_parts))) + 2, bool)
    lut[np.asarray(changed_parts, np.int64) + 1] = True
    return lut[part0 + 1]


def object_boxes(segmentation: np.ndarray, n_objects: int) -> tuple[list[tuple[float, float, float, float] | None], np.ndarray]:
    """Boxes (pixel edges) and pixel counts of object ids ``1..n_objects`` in ``segmentation``.

    Returns a list of ``n_objects`` boxes (None where unseen) and ``(n_objects,)`` int64 counts.
    """
    from scipy import ndimage

    labels = np.maximum(segmentation, 0)
    slices = ndimage.find_objects(labels, max_label=n_objects)
    counts = np.bincount(labels.reshape(-1), minlength=n_objects + 1)[1:n_objects + 1]
    boxes: list[tuple[float, float, float, float] | None] = []
    for sl in slices:
        if sl is None:
            boxes.append(None)
        else:
            ys, xs = sl
            boxes.append((xs.start - 0.5, ys.start - 0.5, xs.stop - 0.5, ys.stop - 0.5))
    return boxes, counts
