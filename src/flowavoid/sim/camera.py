"""The pinhole camera of :class:`~flowavoid.types.CameraModel` expressed as PyBullet matrices.

Conventions.  Camera frame (OpenCV): ``x`` right, ``y`` down, ``z`` forward along the optical
axis.  A camera pose is ``(R_wc, c)``: ``R_wc`` has the camera axes as columns in world
coordinates and ``c`` is the optical centre, so ``x_world = R_wc @ x_cam + c``.  Pixel
``(u, v)`` = column, row, with the origin at the top-left pixel's *centre*; a point projects
to ``u = fx X / Z + cx``, ``v = fy Y / Z + cy`` with ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``
exactly as :class:`CameraModel` states.

TinyRenderer samples pixel column ``i`` at screen ``x = i`` and row ``j`` at screen
``y = H - 1 - j`` (measured with edge sweeps; see ``tests/test_sim_truth.py``), which puts its
natural principal point at ``(W / 2, H / 2 - 1)``; :func:`projection_matrix` shifts the frustum
by half a pixel on each axis so that rendered images follow the ``CameraModel`` convention.
"""

from __future__ import annotations

import math

import numpy as np

from flowavoid.errors import ShapeError
from flowavoid.types import CameraModel

__all__ = ["camera_rotation", "view_matrix", "projection_matrix", "linearize_depth", "pixel_rays", "project"]


def camera_rotation(heading_rad: float, pitch_rad: float = 0.0) -> np.ndarray:
    """``R_wc`` of a camera whose optical axis points along ``heading_rad`` (counter-clockwise
    from world ``+x``), tilted up by ``pitch_rad`` (negative looks down), with no roll."""
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    f0, f1, f2 = ch * cp, sh * cp, sp  # forward
    r0, r1, r2 = sh, -ch, 0.0  # right
    # down = forward x right, term by term as np.cross computes it (the same bits, 20x faster)
    d0 = f1 * r2 - f2 * r1
    d1 = f2 * r0 - f0 * r2
    d2 = f0 * r1 - f1 * r0
    return np.array([[r0, d0, f0], [r1, d1, f1], [r2, d2, f2]])


def view_matrix(rotation_wc: np.ndarray, position: np.ndarray) -> list[float]:
    """PyBullet/OpenGL view matrix (16 floats, column-major) for the camera pose."""
    r = np.asarray(rotation_wc, np.float64)
    if r.shape != (3, 3):
        raise ShapeError(f"view_matrix: expected a (3, 3) rotation, got {r.shape}")
    r_gl = np.stack([r[:, 0], -r[:, 1], -r[:, 2]], axis=1)  # OpenGL camera: x right, y up, looks down -z
    v = np.eye(4)
    v[:3, :3] = r_gl.T
    v[:3, 3] = -r_gl.T @ np.asarray(position, np.float64)
    return v.T.reshape(-1).tolist()


def projection_matrix(camera: CameraModel, near_m: float, far_m: float) -> list[float]:
    """PyBullet/OpenGL projection matrix (16 floats, column-major) for ``camera``.

    The frustum is shifted by half a pixel (see the module notes) so that TinyRenderer's
    pixel ``(u, v)`` shows the ray through ``((u - cx) / fx, (v - cy) / fy, 1)``.
    """
    if not 0.0 < near_m < far_m:
        raise ShapeError(f"projection_matrix: expected 0 < near_m < far_m, got {near_m}, {far_m}")
    w, h = camera.width, camera.height
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * camera.fx / w
    p[1, 1] = 2.0 * camera.fy / h
    p[0, 2] = 1.0 / w
    p[1, 2] = 1.0 / h
    p[2, 2] = -(far_m + near_m) / (far_m - near_m)
    p[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    p[3, 2] = -1.0
    return p.T.reshape(-1).tolist()


def linearize_depth(buffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Metric depth ``Z`` (along the optical axis, metres) from PyBullet's ``[0, 1]`` depth buffer.

    Returns ``(H, W)`` float32; pixels at the far plane (nothing rendered) become ``inf``.
    """
    d = np.asarray(buffer, np.float32)
    z = (far_m * near_m) / (far_m - (far_m - near_m) * d)
    return np.where(d >= 1.0, np.float32(np.inf), z).astype(np.float32)


def pixel_rays(camera: CameraModel) -> np.ndarray:
    """``(H, W, 3)`` float32 rays ``((u - cx) / fx, (v - cy) / fy, 1)`` for every pixel."""
    u = (np.arange(camera.width, dtype=np.float64) - camera.cx) / camera.fx
    v = (np.arange(camera.height, dtype=np.float64) - camera.cy) / camera.fy
    rays = np.empty((camera.height, camera.width, 3), np.float32)
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays


def project(points_cam: np.ndarray, camera: CameraModel) -> np.ndarray:
    """Pixels ``(..., 2)`` of camera-frame points ``(..., 3)`` (no check that ``Z > 0``)."""
    p = np.asarray(points_cam, np.float64)
    z = p[..., 2]
    return np.stack([camera.fx * p[..., 0] / z + camera.cx, camera.fy * p[..., 1] / z + camera.cy], axis=-1)
