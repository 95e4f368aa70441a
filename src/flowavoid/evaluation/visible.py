"""Which simulator objects visibly move in a frame: independent image motion from exact truth.

A simulator export labels every object that *can* move (a person, a dog, a kite) in its masks,
also in frames where it stands still, waits to be thrown, or walks straight at the camera from
20 m away.  Motion is all a motion segmenter has; an object whose own motion moves its image by
less than the flow's noise is not a miss of the detector but an object that no motion-based
method can see in that frame.  The DAVIS and CDnet annotations have the same notion built in:
DAVIS annotates the object that moves, CDnet marks what it cannot decide as "unknown".

For each labelled object this module measures its **independent image motion**: the exact
optical flow of its pixels minus the flow that a *static* world point at the same pixel and
depth would have under the camera's own motion (the rigid flow), median over the object's
pixels, in source pixels per frame:

    P_w = R_wc0 (z K^-1 [u, v, 1]) + c0,        static flow = pi(R_wc1^T (P_w - c1)) - (u, v)

with the pinhole intrinsics ``K`` and poses of the export (``manifest.json`` camera,
``truth.jsonl`` per frame).  An object below ``min_px`` (:data:`MIN_VISIBLE_MOTION_PX`) is
*don't care* in that frame: it is neither a miss nor is a detection on it a false alarm.

>>> import numpy as np
>>> K = (100.0, 100.0, 1.5, 1.5)
>>> R, c = np.eye(3), np.zeros(3)
>>> depth = np.full((4, 4), 5.0)
>>> flow = rigid_flow(depth, K, (R, c), (R, c))   # the camera did not move: no rigid flow
>>> float(np.abs(flow).max())
0.0
>>> ids = np.zeros((4, 4), np.int32); ids[1:3, 1:3] = 7
>>> exact = np.zeros((4, 4, 2), np.float32); exact[..., 0] = 2.0   # the object moved 2 px right
>>> independent_motion_px(exact, flow, ids)
{7: 2.0}
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flowavoid.errors import FormatError, ShapeError

__all__ = ["MIN_VISIBLE_MOTION_PX", "SimMotion", "open_sim_motion", "rigid_flow", "independent_motion_px"]

#: Independent image motion below this (source pixels per frame, median over the object) is not
#: visible motion.  Half a pixel: the exported frames are 320 px wide and the default pipeline's
#: DIS flow works at half that resolution, where this is a quarter of a flow pixel, well inside
#: the endpoint error of any two-frame flow method on these scenes.
MIN_VISIBLE_MOTION_PX = 0.5

Intrinsics = tuple[float, float, float, float]
Pose = tuple[np.ndarray, np.ndarray]


def rigid_flow(depth_m: np.ndarray, intrinsics: Intrinsics, pose0: Pose, pose1: Pose) -> np.ndarray:
    """The flow ``(H, W, 2)`` float32 that static world points would have from camera 0 to camera 1.

    ``depth_m`` is ``(H, W)`` depth along the optical axis (<= 0 or non-finite: sky, flow 0);
    ``intrinsics`` ``(fx, fy, cx, cy)`` with the origin at the top-left pixel's centre; each pose
    ``(R_wc, c)``: the camera's axes (x right, y down, z forward) as columns in world coordinates
    and its position (Hartley and Zisserman 6.1: ``x = K R^T (X - c)``).
    """
    depth = np.asarray(depth_m, np.float64)
    if depth.ndim != 2:
        raise ShapeError(f"depth_m: expected an (H, W) array, got shape {depth.shape}")
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    ok = np.isfinite(depth) & (depth > 0)
    z = np.where(ok, depth, 1.0)
    cam0 = np.stack([(u - cx) / fx * z, (v - cy) / fy * z, z], axis=-1)
    (r0, c0), (r1, c1) = ((np.asarray(r, np.float64), np.asarray(c, np.float64)) for r, c in (pose0, pose1))
    world = cam0 @ r0.T + c0
    cam1 = (world - c1) @ r1
    zc = np.where(cam1[..., 2] > 1e-6, cam1[..., 2], np.nan)
    u1 = fx * cam1[..., 0] / zc + cx
    v1 = fy * cam1[..., 1] / zc + cy
    flow = np.stack([u1 - u, v1 - v], axis=-1)
    flow[~ok | ~np.isfinite(flow).all(axis=-1)] = 0.0
    return flow.astype(np.float32)


def independent_motion_px(exact_flow: np.ndarray, static_flow: np.ndarray, instances: np.ndarray) -> dict[int, float]:
    """Per object id (> 0) of ``instances``: the median of ``|exact - static|`` over its pixels."""
    if exact_flow.shape != static_flow.shape or exact_flow.shape[:2] != instances.shape:
        raise ShapeError(f"expected flows (H, W, 2) and instances (H, W) of one size, got {exact_flow.shape}, "
                         f"{static_flow.shape} and {instances.shape}")
    diff = np.linalg.norm(np.asarray(exact_flow, np.float64) - static_flow, axis=-1)
    return {int(g): round(float(np.median(diff[instances == g])), 4) for g in np.unique(instances) if g > 0}


@dataclass(frozen=True)
class SimMotion:
    """The truth a simulator export keeps for one sequence: intrinsics, poses, depth and exact flow."""

    folder: Path
    intrinsics: Intrinsics
    poses: tuple[Pose, ...]
    depth_scale_mm: float

    def visible_motion(self, index: int, instances: np.ndarray) -> dict[int, float] | None:
        """Independent image motion of every object of frame ``index`` (px/frame); None without a successor."""
        from flowavoid.io.flo import read_flo
        from flowavoid.io.util import read_label_image

        flo = self.folder / "flow" / f"{index:05d}.flo"
        dep = self.folder / "depth" / f"{index:05d}.png"
        if index + 1 >= len(self.poses) or not flo.is_file() or not dep.is_file():
            return None
        exact, _ = read_flo(flo)
        depth = read_label_image(dep).astype(np.float64) / self.depth_scale_mm  # 0: sky or too far
        if depth.shape != instances.shape or exact.shape[:2] != instances.shape:
            raise FormatError(f"{self.folder}: frame {index}: depth {depth.shape}, flow {exact.shape[:2]} and mask "
                              f"{instances.shape} differ in size")
        static = rigid_flow(depth, self.intrinsics, self.poses[index], self.poses[index + 1])
        return independent_motion_px(exact, static, instances)


def open_sim_motion(seq: Any) -> SimMotion | None:
    """The simulator truth of a folder sequence (a ``flowavoid sim export``); None for other data."""
    folder = getattr(seq, "folder", None)
    if folder is None:
        return None
    folder = Path(folder)
    truth = folder / "truth.jsonl"
    manifest = next((p for p in (folder / "manifest.json", folder.parent / "manifest.json") if p.is_file()), None)
    if not truth.is_file() or manifest is None or not (folder / "flow").is_dir() or not (folder / "depth").is_dir():
        return None
    meta = json.loads(manifest.read_text(encoding="utf-8"))
    cam = meta.get("camera") or {}
    if meta.get("format") != "flowavoid-sim" or not all(k in cam for k in ("fx", "fy", "cx", "cy")):
        return None
    poses = []
    for line in truth.read_text(encoding="utf-8").splitlines():
        if line.strip():
            rec = json.loads(line)["camera"]
            poses.append((np.array(rec["rotation"], np.float64), np.array(rec["position_m"], np.float64)))
    return SimMotion(folder, (float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"])),
                     tuple(poses), float(meta.get("depth_scale_mm", 1000.0)))
