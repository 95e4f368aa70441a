"""Nearness from motion parallax: how soon the drone reaches what it passes, beside its path too.

Looming times what lies *ahead*: the flow's expansion about the focus of expansion.  A trunk
40 degrees to the side does not expand about a point inside itself; it slides past, fast, and a
sidestep toward it (the commonest collision in the simulator's traces: a lateral escape into an
obstacle at the edge of the view) is never timed.  Motion parallax is the cue for that (the
"nearness" of insect-inspired navigation: Srinivasan's centring response; Zufferey and Floreano,
"Fly-inspired visual steering of an ultralight indoor aircraft", IEEE T-RO 2006).

For a camera translating with velocity ``T`` (after the gyro's rotation is taken out of the flow)
a static point on the unit ray ``r`` at distance ``d`` moves on the sphere by

    dr/dt = -(T - (T . r) r) / d,

away from the direction of travel, at the angular speed ``|T| sin(alpha) / d`` (``alpha``: the
angle between ``r`` and ``T``).  So, with only the *direction* of ``T`` known, each pixel's
parallax gives ``tau = d / |T| = dt sin(alpha) / parallax`` seconds: the time to fly the
distance to that point at the speed now, whatever the direction of travel.  The planner turns
it into metres with its own estimate of the speed (:mod:`flowavoid.avoidance.planner`).

Per frame pair (:func:`estimate_nearness`):

1. The flow's end points are derotated (the gyro's rotation homography) and both ends become
   unit rays; the parallax is the rays' displacement projected on the direction a static point
   must move (so a person walking the other way does not read near).
2. Pixels closer than ``min_alpha_deg`` to the direction of travel (little parallax: looming's
   domain) or with parallax under ``min_parallax_px`` (noise: under H.264 the flow's error is
   about half a pixel) read far.
3. Per column bin over the rows within ``band_deg`` of the horizon (the ground below and a
   ceiling above read near when flying low), ``tau`` is the ``quantile`` of its pixels' values.

>>> import numpy as np
>>> from flowavoid.types import CameraModel, FlowField
>>> cam = CameraModel(160, 120, 90.0)
>>> flow = np.zeros((120, 160, 2), np.float32)
>>> flow[..., 0] = -4.0  # every pixel moves 4 px left: sidestepping right past a near wall
>>> near = estimate_nearness(FlowField(flow), cam, dt_s=0.1, direction=(1.0, 0.0, 0.0))
>>> round(float(near.tau_s[near.bins // 2]), 1)  # d / |T| near the optical axis: f = 80 px, 4/80 rad in 0.1 s
2.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydantic import Field

from flowavoid.errors import ShapeError
from flowavoid.settings import Settings
from flowavoid.types import CameraModel, FlowField, Nearness, Telemetry

__all__ = ["NearnessSettings", "estimate_nearness", "travel_direction"]


class NearnessSettings(Settings):
    """How parallax becomes nearness (``[nearness.params]``)."""

    bins: int = Field(32, ge=4, le=256, description="column bins across the image")
    stride_px: int = Field(4, ge=1, le=32, description="flow sampled every this many pixels")
    band_deg: float = Field(15.0, gt=0, le=60, description="rows within this angle of the optical axis (the ground and a ceiling stay out)")
    min_alpha_deg: float = Field(10.0, ge=0, le=80, description="pixels closer than this to the direction of travel read far (no parallax there: looming's domain)")
    min_parallax_px: float = Field(1.0, ge=0, le=50, description="parallax under this many pixels (at the optical axis' scale) reads far: noise")
    quantile: float = Field(0.5, gt=0, lt=1, description="a bin's time is this quantile of its pixels' times (0.5: the obstacle fills half the band)")
    min_speed_mps: float = Field(0.1, ge=0, le=10, description="translating slower than this: no nearness (no parallax to measure)")


def travel_direction(telemetry: Telemetry | None, *, min_speed_mps: float) -> tuple[float, float, float] | None:
    """The unit direction of travel in the camera frame ``(x right, y down, z forward)`` from the
    reported body velocity, or None when it is unknown or slower than ``min_speed_mps``.

    >>> travel_direction(Telemetry(forward_mps=0.0, lateral_mps=0.5, vertical_mps=0.0), min_speed_mps=0.1)
    (1.0, -0.0, 0.0)
    """
    if telemetry is None:
        return None
    fwd, lat = float(telemetry.forward_mps), float(telemetry.lateral_mps)
    up = float(telemetry.vertical_mps) if math.isfinite(telemetry.vertical_mps) else 0.0
    if not (math.isfinite(fwd) and math.isfinite(lat)):
        return None
    speed = math.sqrt(fwd * fwd + lat * lat + up * up)
    if speed < max(min_speed_mps, 1e-9):
        return None
    return (lat / speed, -up / speed, fwd / speed)


def _rays(x: np.ndarray, y: np.ndarray, camera: CameraModel) -> np.ndarray:
    r = np.stack([(x - camera.cx) / camera.fx, (y - camera.cy) / camera.fy, np.ones_like(x)], axis=-1)
    return r / np.linalg.norm(r, axis=-1, keepdims=True)


def _derotated_ends(x: np.ndarray, y: np.ndarray, u: np.ndarray, v: np.ndarray,
                    derotation: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The flow's end points with the rotation's image motion taken out (``H^-1 (x + u)``)."""
    ex, ey = x + u, y + v
    if derotation is None:
        return ex, ey
    h = np.linalg.inv(np.asarray(derotation, np.float64))
    w = h[2, 0] * ex + h[2, 1] * ey + h[2, 2]
    return (h[0, 0] * ex + h[0, 1] * ey + h[0, 2]) / w, (h[1, 0] * ex + h[1, 1] * ey + h[1, 2]) / w


def estimate_nearness(flow: FlowField, camera: CameraModel, *, dt_s: float,
                      direction: Sequence[float] | None, derotation: np.ndarray | None = None,
                      settings: NearnessSettings | None = None) -> Nearness:
    """Per column bin, the time ``d / |T|`` to fly to what the flow's parallax puts there.

    Parameters
    ----------
    flow:
        ``(H, W, 2)`` flow from the older to the newer frame, at ``camera``'s size.
    dt_s:
        Seconds between the two frames.
    direction:
        Unit direction of travel in the camera frame ``(x right, y down, z forward)``
        (:func:`travel_direction`), or None: nothing is measured.
    derotation:
        ``(3, 3)`` image motion of the camera's rotation alone, older to newer pixels
        (:func:`~flowavoid.egomotion.looming.derotation_homography`), or None (no rotation).
    """
    s = settings or NearnessSettings()
    h, w = flow.shape
    if (w, h) != (camera.width, camera.height):
        raise ShapeError(f"estimate_nearness: expected flow of {camera.width}x{camera.height}, got {w}x{h}")
    edges = np.linspace(0.0, float(w), s.bins + 1)
    bearings = camera.bearing_deg(edges)
    far = np.full(s.bins, np.inf)
    if direction is None or not (math.isfinite(dt_s) and dt_s > 0):
        return Nearness(far, np.asarray(bearings, np.float64), valid=False,
                        why="no direction of travel (too slow or unknown)" if direction is None else "no time step")
    t = np.asarray(direction, np.float64)
    t = t / max(float(np.linalg.norm(t)), 1e-12)
    band = math.tan(math.radians(s.band_deg)) * camera.fy
    r0, r1 = max(0, int(camera.cy - band)), min(h, int(camera.cy + band) + 1)
    per_bin = max(1, int(round(w / s.bins / s.stride_px)))  # the same number of sampled columns in every bin
    cols = ((edges[:-1, None] + (np.arange(per_bin) + 0.5) * (w / s.bins / per_bin)).ravel()).astype(np.intp)
    ys, xs = np.meshgrid(np.arange(r0, r1, s.stride_px, dtype=np.float64), cols.astype(np.float64), indexing="ij")
    f = flow.flow[r0:r1:s.stride_px][:, np.minimum(cols, w - 1)].astype(np.float64)
    ex, ey = _derotated_ends(xs, ys, f[..., 0], f[..., 1], derotation)
    start, end = _rays(xs, ys, camera), _rays(ex, ey, camera)
    along = start @ t
    away = along[..., None] * start - t  # the way a static point moves: -(T - (T.r) r)
    sin_alpha = np.linalg.norm(away, axis=-1)
    parallax = np.einsum("...k,...k->...", end - start, away) / np.maximum(sin_alpha, 1e-12)
    floor_px = max(s.min_parallax_px, 1e-9)
    measurable = (sin_alpha >= math.sin(math.radians(s.min_alpha_deg))) & (along > -0.99)
    # The longest time each pixel could measure: a static point that far moves floor_px.
    reach = np.where(measurable, dt_s * sin_alpha * camera.fx / floor_px, 0.0)
    tau = np.full(parallax.shape, np.inf)
    ok = measurable & (parallax * camera.fx >= floor_px)
    tau[ok] = dt_s * sin_alpha[ok] / parallax[ok]
    out = _per_bin(tau, s.bins, per_bin, s.quantile, far)
    reach_out = _per_bin(reach, s.bins, per_bin, s.quantile, np.zeros(s.bins))
    return Nearness(out, np.asarray(bearings, np.float64), valid=True, why="", reach_s=reach_out)


def _per_bin(values: np.ndarray, bins: int, per_bin: int, quantile: float, empty: np.ndarray) -> np.ndarray:
    """The ``quantile`` of each column bin's samples (rows x ``bins * per_bin`` columns)."""
    per = values.reshape(values.shape[0], bins, per_bin).transpose(1, 0, 2).reshape(bins, -1)
    if not per.shape[1]:
        return empty.copy()
    return np.asarray(np.quantile(per, quantile, axis=1, method="lower"), np.float64)
