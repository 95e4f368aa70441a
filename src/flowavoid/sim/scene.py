"""Build a :class:`~flowavoid.sim.spec.SceneSpec` in a headless PyBullet client and render it.

One PyBullet client per scene (``DIRECT`` mode, no window, no GPU), visual shapes only (the
simulator's contacts are computed analytically by :mod:`flowavoid.sim.geometry`, so no
collision shapes are needed), TinyRenderer with shadows off and no specular light (so shading
does not change with the viewpoint and frames differ only by motion).

The ground is not geometry either (by default): TinyRenderer draws the objects, and the ground
plane's tiles are ray-cast into its buffers by :class:`~flowavoid.sim.ground.AnalyticGround`
with TinyRenderer's own texel lookup and shading (rasterising ~150 tile bodies took two thirds
of the render time); ``ground="raster"`` keeps the tiles as bodies.

The sky is not geometry: pixels where nothing was rendered show a cylindrical panorama looked
up by the ray's direction, i.e. a backdrop at infinity whose exact optical flow is the
camera's rotation alone.
"""

from __future__ import annotations

import logging
import math
import os
import sys
from dataclasses import dataclass, field
from functools import cached_property
from types import ModuleType
from typing import Any

import numpy as np

from flowavoid.errors import ConfigError, EnvironmentStateError, MissingDependencyError
from flowavoid.sim.camera import camera_rotation, linearize_depth, pixel_rays, projection_matrix, view_matrix
from flowavoid.sim.ground import AnalyticGround
from flowavoid.sim.geometry import ShapeSet, quat_xyzw
from flowavoid.sim.meshes import shape_mesh
from flowavoid.sim.spec import PartPoser, SceneSpec, part_poses
from flowavoid.sim.textures import FEATURE_TEXELS, LOD_LEVELS, SKY_BOTTOM_DEG, SKY_TOP_DEG, sky_panorama, texture_level_files
from flowavoid.types import CameraModel

log = logging.getLogger(__name__)

__all__ = ["Scene", "RenderOutput", "import_pybullet", "SimulatorUnavailableError", "SKY", "GROUND"]

#: Object id of sky pixels (nothing rendered) and of the ground in segmentation images.
SKY = -1
GROUND = 0
#: How the ground is drawn (see :class:`Scene`).
GROUND_MODES = ("analytic", "raster")

_PYBULLET: ModuleType | None = None
# Panorama coordinates of every pixel for a roll-free camera at heading 0, by (camera, pitch).
_SKY_MAPS: dict[tuple[Any, ...], tuple[np.ndarray, np.ndarray]] = {}

# Light fixed in the world: ambient + Lambertian only (no specular), no shadows.
LIGHT_DIRECTION = (0.35, 0.55, 1.0)
LIGHT_AMBIENT = 0.55
LIGHT_DIFFUSE = 0.5
GROUND_GRID_OFFSET_M = (0.3719, 0.6173, 0.0)
TILED_MARGIN_M = 24.0  # ground tiles reach this far around the start and the goal
FINE_CORRIDOR_M = 8.0  # ground cells closer than this to the course line are split in four
LOD_HYSTERESIS = 0.15  # in levels (log2 of the footprint ratio)
LOD_BIAS = 1.0  # a level is used while the pixel footprint is below LOD_BIAS x its feature size


class SimulatorUnavailableError(MissingDependencyError):
    """PyBullet, which the simulator needs, cannot be imported."""

    def __init__(self, reason: str) -> None:
        Exception.__init__(self, f"the simulator needs the package 'pybullet' ({reason}); install it with: pip install pybullet")


def _flush_c_stdio() -> None:
    """Flush the C library's stdio buffers (so nothing buffered leaks past a redirect)."""
    import ctypes

    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library to flush (not a POSIX system): nothing buffered there
        return


def import_pybullet() -> ModuleType:
    """Import PyBullet once, keeping the build banner its C code prints off the terminal."""
    global _PYBULLET
    if _PYBULLET is not None:
        return _PYBULLET
    sys.stdout.flush()
    sys.stderr.flush()
    saved = (os.dup(1), os.dup(2))
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        import pybullet
    except ImportError as exc:
        raise SimulatorUnavailableError(str(exc)) from None
    finally:
        _flush_c_stdio()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])
        os.close(devnull)
    _PYBULLET = pybullet
    return pybullet


@dataclass(frozen=True, eq=False)
class RenderOutput:
    """One rendered view.

    Attributes
    ----------
    image:
        ``(H, W, 3)`` uint8 BGR.
    depth_buffer:
        ``(H, W)`` float32 PyBullet depth buffer, ``[0, 1]``.
    part:
        ``(H, W)`` int32 index of the scene part seen at each pixel (see :attr:`Scene.parts`);
        ``-1`` for the sky.  Parts from ``Scene.ground_part`` on are ground tiles.
    lod_changed:
        Indices of the parts whose texture level changed for this view (their appearance
        changed by more than motion explains).
    near_m, far_m:
        The clipping planes the view was rendered with.
    """

    image: np.ndarray
    depth_buffer: np.ndarray
    part: np.ndarray
    lod_changed: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    near_m: float = 0.05
    far_m: float = 150.0

    @cached_property
    def depth_m(self) -> np.ndarray:
        """``(H, W)`` float32 depth ``Z`` along the optical axis in metres, ``inf`` on the sky
        (computed on first use: a closed-loop flight without ground truth never needs it)."""
        depth = linearize_depth(self.depth_buffer, self.near_m, self.far_m)
        depth[self.part < 0] = np.inf
        return depth


class Scene:
    """A built scene: PyBullet bodies for every part, poses over time, rendering.

    Parameters
    ----------
    spec:
        What to build.
    camera:
        Intrinsics of the images :meth:`render` makes.
    near_m, far_m:
        Clipping planes (the far plane bounds the ground's visible extent).
    texture_size:
        Texels per texture tile (power of two).
    ground_cell_m:
        Side of the ground tiles around the course (each tile takes its own texture level).
    ground:
        ``"analytic"`` (default): the ground plane is drawn by ray casting (:class:`AnalyticGround`)
        and composited with TinyRenderer's objects by depth; ``"raster"``: the tiles are PyBullet
        bodies that TinyRenderer rasterises (about twice the render time; the two agree on all
        but a few texel-boundary pixels, see ``tests/test_sim_ground.py``).

    Attributes
    ----------
    parts:
        ``(object_index, part_index)`` for each scene part, objects numbered from 0 in
        ``spec.objects`` order, then ``(-1, tile)`` for the ground tiles (parts from
        :attr:`ground_part` on).
    part_object:
        int32 object id of each part for segmentation images: ``k + 1`` for object ``k``,
        :data:`GROUND` for ground tiles.
    shapes:
        :class:`ShapeSet` of the ``P`` object parts (not the ground), for distances.
    """

    def __init__(self, spec: SceneSpec, camera: CameraModel, *, near_m: float = 0.05, far_m: float = 150.0,
                 texture_size: int = 256, ground_cell_m: float = 6.0, ground: str = "analytic") -> None:
        if ground not in GROUND_MODES:
            raise ConfigError(f"Scene: expected ground in {GROUND_MODES}, got {ground!r}", key="ground")
        self.spec = spec
        self.ground_mode = ground
        self.camera = camera
        self.near_m = float(near_m)
        self.far_m = float(far_m)
        self._time_s: float | None = None
        self._p = import_pybullet()
        self._client: int | None = self._p.connect(self._p.DIRECT)
        try:
            self._build(texture_size, ground_cell_m)
        except BaseException:
            self.close()
            raise
        self._proj = projection_matrix(camera, self.near_m, self.far_m)
        self._rays = pixel_rays(camera)
        import cv2

        self._sky = sky_panorama(seed=spec.sky_seed)
        self._sky_rgba = cv2.cvtColor(self._sky, cv2.COLOR_BGR2RGBA)  # the sky in TinyRenderer's pixel format

    # ------------------------------------------------------------------ building
    def _build(self, texture_size: int, ground_tile_cell_m: float) -> None:
        p, cid = self._p, self._client
        textures: dict[tuple[str, Any], list[int]] = {}

        def texture_ids(name: str, tint: tuple[float, float, float] | None, seed: int) -> list[int]:
            key = (name, tint, seed)
            if key not in textures:
                files = texture_level_files(name, size=texture_size, seed=seed, tint_bgr=tint)
                textures[key] = [p.loadTexture(str(f), physicsClientId=cid) for f in files]
            return textures[key]

        parts: list[tuple[int, int]] = []
        specs = []
        bodies: list[int] = []
        lod_textures: list[list[int]] = []
        content_m: list[float] = []
        for k, obj in enumerate(self.spec.objects):
            for j, part in enumerate(obj.parts):
                verts, idx, uvs, normals = shape_mesh(part.shape, tile_m=part.tile_m, segments=part.segments)
                vs = p.createVisualShape(p.GEOM_MESH, vertices=verts.tolist(), indices=idx.tolist(),
                                         uvs=uvs.tolist(), normals=normals.tolist(), physicsClientId=cid)
                body = p.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs,
                                         physicsClientId=cid)
                # Texture variation per object so that repeated obstacles do not look identical.
                lod_textures.append(texture_ids(part.texture, part.tint_bgr, k % 4))
                content_m.append(FEATURE_TEXELS * part.tile_m / texture_size)
                parts.append((k, j))
                specs.append(part)
                bodies.append(body)
        # The ground goes last (TinyRenderer depth-tests before shading, so ground hidden behind
        # obstacles drawn earlier costs less), as world-aligned tiles so that each tile can take
        # the texture level its distance needs; beyond the tiled area, four large quads.
        tiles = self._ground_tiles(ground_tile_cell_m)
        tile_m = self.spec.ground_tile_m
        ground_files = texture_level_files(self.spec.ground_texture, size=texture_size, seed=0, tint_bgr=None)
        self._analytic: AnalyticGround | None = None
        if self.ground_mode == "analytic":
            self._analytic = AnalyticGround(tiles, ground_files, tile_m, ground_tile_cell_m,
                                            light_direction=LIGHT_DIRECTION, ambient=LIGHT_AMBIENT,
                                            diffuse=LIGHT_DIFFUSE)
        else:
            ground_textures = texture_ids(self.spec.ground_texture, None, 0)
            tile_bodies = self._raster_ground(tiles, tile_m)
            bodies += tile_bodies
            lod_textures += [ground_textures] * len(tile_bodies)
        content_m += [FEATURE_TEXELS * tile_m / texture_size] * len(tiles)
        n_parts = len(parts)
        self.parts = parts + [(-1, t) for t in range(len(tiles))]
        self.ground_part = n_parts
        self._tiles = np.asarray(tiles, np.float64).reshape(-1, 4)
        self._part_specs = specs
        self._bodies = np.asarray(bodies, np.int64)
        lut = np.full(int(self._bodies.max()) + 2 if len(self._bodies) else 1, -1, np.int32)
        lut[self._bodies + 1] = np.arange(len(self._bodies), dtype=np.int32)
        self._uid_to_part = lut  # index with uid + 1 (uid -1 = nothing rendered)
        self.part_object = np.asarray([k + 1 for k, _ in parts] + [GROUND] * len(tiles), np.int32)
        self._object_lut = np.concatenate([[SKY], self.part_object]).astype(np.int32)
        self.shapes = ShapeSet([s.shape for s in specs])
        self.moving_parts = np.asarray([i for i, (k, j) in enumerate(parts)
                                        if self.spec.objects[k].moving], np.int64)
        self.moving_objects = tuple(k for k, o in enumerate(self.spec.objects) if o.moving)
        self._poser = PartPoser([self.spec.objects[k] for k in self.moving_objects])  # parts as in moving_parts
        self._object_parts = [[i for i, (k2, _) in enumerate(parts) if k2 == k] for k in range(len(self.spec.objects))]
        #: First part index of each object (parts are stored object by object).
        self.object_first_part = np.asarray([ps[0] for ps in self._object_parts], np.int64)
        self._static_rot = np.empty((n_parts, 1, 3, 3))
        self._static_pos = np.empty((n_parts, 1, 3))
        zero = np.zeros(1)
        self._object_origin = np.asarray([o.trajectory.poses(zero)[1][0] for o in self.spec.objects],
                                         np.float64).reshape(-1, 3)
        for k, obj in enumerate(self.spec.objects):
            for i, (r, p_) in zip(self._object_parts[k], part_poses(obj, zero)):
                self._static_rot[i], self._static_pos[i] = r, p_
        self._part_center = self._static_pos[:, 0].copy()
        self._part_rot = self._static_rot[:, 0].copy()
        self._lod_textures = lod_textures
        self._lod_content_m = np.asarray(content_m, np.float64)
        self._lod_level = np.full(n_parts + len(tiles), -1, np.int64)
        self._time_s = None
        self.set_time(0.0)

    def _raster_ground(self, tiles: list[tuple[float, float, float, float]], tile_m: float) -> list[int]:
        """The ground as one TinyRenderer body per tile (``ground="raster"``): their body ids."""
        p, cid = self._p, self._client
        bodies = []
        for x0, x1, y0, y1 in tiles:
            verts = np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
            uvs = verts[:, :2] / tile_m
            vs = p.createVisualShape(p.GEOM_MESH, vertices=verts.tolist(), indices=[0, 1, 2, 0, 2, 3],
                                     uvs=uvs.tolist(), normals=[[0.0, 0.0, 1.0]] * 4, physicsClientId=cid)
            bodies.append(p.createMultiBody(baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=vs,
                                            physicsClientId=cid))
        return bodies

    def _ground_tiles(self, cell_m: float) -> list[tuple[float, float, float, float]]:
        """Rectangles ``(x0, x1, y0, y1)`` covering the ground square: cells of ``cell_m`` around
        the course (quartered near the course line), then four large quads out to the edge."""
        spec = self.spec
        ox, oy = GROUND_GRID_OFFSET_M[0], GROUND_GRID_OFFSET_M[1]
        half = spec.ground_size_m / 2.0
        xs = (spec.start_m[0], spec.goal_m[0])
        ys = (spec.start_m[1], spec.goal_m[1])
        margin = TILED_MARGIN_M
        nx0 = math.floor((min(xs) - margin - ox) / cell_m)
        nx1 = math.ceil((max(xs) + margin - ox) / cell_m)
        ny0 = math.floor((min(ys) - margin - oy) / cell_m)
        ny1 = math.ceil((max(ys) + margin - oy) / cell_m)
        ax0, ax1 = ox + nx0 * cell_m, ox + nx1 * cell_m
        ay0, ay1 = oy + ny0 * cell_m, oy + ny1 * cell_m
        start = np.asarray(spec.start_m[:2])
        seg = np.asarray(spec.goal_m[:2]) - start
        tiles = []
        for i in range(nx0, nx1):
            for j in range(ny0, ny1):
                x0, y0 = ox + i * cell_m, oy + j * cell_m
                center = np.array([x0 + cell_m / 2, y0 + cell_m / 2])
                along = float(np.clip(np.dot(center - start, seg) / max(float(np.dot(seg, seg)), 1e-9), 0.0, 1.0))
                if np.linalg.norm(center - (start + along * seg)) <= FINE_CORRIDOR_M:
                    # Near the course the drone sees the ground close up: split the cell in four so
                    # that each quarter can take its own texture level.
                    h = cell_m / 2
                    tiles += [(x0 + a * h, x0 + (a + 1) * h, y0 + b * h, y0 + (b + 1) * h) for a in (0, 1) for b in (0, 1)]
                else:
                    tiles.append((x0, x0 + cell_m, y0, y0 + cell_m))
        lo, hi = min(-half, ax0 - cell_m), max(half, ax1 + cell_m)
        tiles += [(lo, ax0, lo, hi), (ax1, hi, lo, hi), (ax0, ax1, lo, ay0), (ax0, ax1, ay1, hi)]
        return tiles

    def update_lod(self, camera_position: np.ndarray) -> np.ndarray:
        """Give every body the texture level its pixel footprint needs; return the indices of
        the parts (object parts and ground tiles) whose level changed.

        The footprint is the size of one pixel on the surface: ``distance / fx`` for object
        parts (distance to their nearest point), ``r**2 / (h fx)`` for ground tiles (slant
        range ``r`` to the tile's nearest point, camera height ``h``: the ground is seen at a
        grazing angle).  A level is chosen when the footprint exceeds the level's feature size,
        with hysteresis so that bodies do not flicker between levels.
        """
        cam = np.asarray(camera_position, np.float64)
        fx = self.camera.fx
        n = self.n_parts
        foot = np.empty(self._lod_level.shape[0])
        if n:
            d = self.shapes.distance(self._part_rot, self._part_center, cam)
            foot[:n] = np.maximum(d, 0.05) / fx
        t = self._tiles
        dx = np.maximum(np.maximum(t[:, 0] - cam[0], cam[0] - t[:, 1]), 0.0)
        dy = np.maximum(np.maximum(t[:, 2] - cam[1], cam[1] - t[:, 3]), 0.0)
        h = max(float(cam[2]), 0.2)
        foot[n:] = (dx * dx + dy * dy + h * h) / (h * fx)
        cont = np.log2(foot / (self._lod_content_m * LOD_BIAS))
        target = np.clip(np.ceil(cont), 0, LOD_LEVELS - 1).astype(np.int64)
        cur = self._lod_level
        change = (cur < 0) | ((target > cur) & (cont > cur + LOD_HYSTERESIS)) | \
                 ((target < cur) & (cont < cur - 1 - LOD_HYSTERESIS))
        changed = np.flatnonzero(change)
        for i in changed:
            level = int(target[i])
            if i < len(self._bodies):  # analytic ground tiles have no body: their level is only recorded
                self._p.changeVisualShape(int(self._bodies[i]), -1, textureUniqueId=self._lod_textures[i][level],
                                          rgbaColor=[1, 1, 1, 1], physicsClientId=self._client)
            cur[i] = level
        return changed

    # ------------------------------------------------------------------ state
    @property
    def n_parts(self) -> int:
        """Object parts, not counting the ground."""
        return self.ground_part

    def part_poses(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World poses of every object part at times ``t``: ``(P, K, 3, 3)`` and ``(P, K, 3)``.

        Static parts come from a cache; only moving objects are evaluated.
        """
        ts = np.atleast_1d(np.asarray(t, np.float64))
        k = ts.shape[0]
        rot = np.repeat(self._static_rot, k, axis=1)
        pos = np.repeat(self._static_pos, k, axis=1)
        if self.moving_parts.size:
            rot[self.moving_parts], pos[self.moving_parts] = self._poser(ts)
        return rot, pos

    def object_states(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position ``(N, 3)`` and velocity ``(N, 3)`` (m/s) of every object's origin at ``t``."""
        pos = self._object_origin.copy()
        vel = np.zeros_like(pos)
        dt = 1e-3
        for k in self.moving_objects:
            _, p = self.spec.objects[k].trajectory.poses(np.array([t - dt, t, t + dt]))
            pos[k] = p[1]
            vel[k] = (p[2] - p[0]) / (2 * dt)
        return pos, vel

    def set_time(self, t: float, poses: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Move every moving part to its pose at ``t`` seconds (all parts on the first call).

        ``poses``: the parts' poses at ``t`` if already known (``(P, 3, 3)``, ``(P, 3)``, from
        :meth:`part_poses`), which saves evaluating the trajectories again.
        """
        if self._time_s is not None and self._time_s == t:
            return
        if poses is not None and self._time_s is not None:
            rot, pos = poses
            for i in self.moving_parts:
                self._p.resetBasePositionAndOrientation(int(self._bodies[i]), pos[i].tolist(), quat_xyzw(rot[i]),
                                                        physicsClientId=self._client)
                self._part_center[i] = pos[i]
                self._part_rot[i] = rot[i]
            self._time_s = float(t)
            return
        objects = range(len(self.spec.objects)) if self._time_s is None else self.moving_objects
        ts = np.array([t], np.float64)
        for k in objects:
            for i, (r, p_) in zip(self._object_parts[k], part_poses(self.spec.objects[k], ts)):
                self._p.resetBasePositionAndOrientation(int(self._bodies[i]), p_[0].tolist(), quat_xyzw(r[0]),
                                                        physicsClientId=self._client)
                self._part_center[i] = p_[0]
                self._part_rot[i] = r[0]
        self._time_s = float(t)

    # ------------------------------------------------------------------ rendering
    def render(self, rotation_wc: np.ndarray, position: np.ndarray) -> RenderOutput:
        """Render the view from the camera pose ``(R_wc, c)`` at the current scene time
        (texture levels are updated for this viewpoint first)."""
        if self._client is None:
            raise EnvironmentStateError("Scene.render: the scene is closed")
        p = self._p
        cam = self.camera
        changed = self.update_lod(position)
        _, _, rgba, depth_buf, seg = p.getCameraImage(
            cam.width, cam.height, view_matrix(rotation_wc, position), self._proj,
            renderer=p.ER_TINY_RENDERER, shadow=0, lightDirection=LIGHT_DIRECTION,
            lightAmbientCoeff=LIGHT_AMBIENT, lightDiffuseCoeff=LIGHT_DIFFUSE, lightSpecularCoeff=0.0,
            physicsClientId=self._client)
        import cv2

        rgba = np.array(rgba, np.uint8, copy=None).reshape(cam.height, cam.width, 4)
        seg = np.asarray(seg, np.int32).reshape(cam.height, cam.width)
        part = self._uid_to_part[np.clip(seg, -1, self._uid_to_part.shape[0] - 2) + 1]
        depth_buffer = np.array(depth_buf, np.float32, copy=None).reshape(cam.height, cam.width)
        if not (rgba.flags.writeable and rgba.flags.c_contiguous):
            rgba = rgba.copy()  # drawn into below (ground, sky)
        if self._analytic is not None:
            if not depth_buffer.flags.writeable:
                depth_buffer = depth_buffer.copy()
            self._analytic.draw(rgba.view("<u4")[..., 0], depth_buffer, part, np.asarray(rotation_wc, np.float64),
                                np.asarray(position, np.float64), self._rays, self._lod_level[self.ground_part:],
                                self.ground_part, self.near_m, self.far_m)
        sky = part < 0
        rows = np.flatnonzero(sky.any(axis=1))
        if rows.size:
            lo, hi = int(rows[0]), int(rows[-1]) + 1
            colors = self._sky_rows(np.asarray(rotation_wc, np.float64), lo, hi)
            # One RGBA word per pixel: a third of the element copies of a 3-channel masked copy.
            np.copyto(rgba.view("<u4")[lo:hi, :, 0], colors.view("<u4")[..., 0], where=sky[lo:hi])
        image = cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)
        return RenderOutput(image, depth_buffer, part, changed, self.near_m, self.far_m)

    def _sky_rows(self, rotation_wc: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """Sky colours ``(hi - lo, W, 4)`` RGBA of image rows ``lo:hi``, looked up by ray direction.

        For a camera without roll (the drone's) the panorama coordinates depend on the pitch
        only up to a horizontal shift by the heading, so they are computed once per pitch.
        """
        import cv2

        forward = rotation_wc[:, 2]
        pitch = float(np.arcsin(np.clip(forward[2], -1.0, 1.0)))
        heading = float(np.arctan2(forward[1], forward[0]))
        w = self._sky.shape[1]
        if np.allclose(camera_rotation(heading, pitch), rotation_wc, atol=1e-9):
            cam = self.camera
            key = (cam.width, cam.height, cam.hfov_deg, self._sky.shape, round(pitch, 12))
            if key not in _SKY_MAPS:
                if len(_SKY_MAPS) > 8:
                    _SKY_MAPS.clear()
                _SKY_MAPS[key] = self._sky_lookup(camera_rotation(0.0, pitch))
            mx0, my = _SKY_MAPS[key]
            shift = np.float32(np.mod(-heading, 2.0 * np.pi) / (2.0 * np.pi) * w)
            mx = mx0[lo:hi] + shift
            mx[mx >= w] -= np.float32(w)
            my = my[lo:hi]
        else:
            mx, my = self._sky_lookup(rotation_wc)
            mx, my = mx[lo:hi], my[lo:hi]
        return cv2.remap(self._sky_rgba, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    def _sky_lookup(self, rotation_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Panorama coordinates ``(H, W)`` float32 of every pixel's ray."""
        rays = self._rays.reshape(-1, 3).astype(np.float64) @ rotation_wc.T
        az = np.arctan2(rays[:, 1], rays[:, 0])
        el = np.degrees(np.arctan2(rays[:, 2], np.hypot(rays[:, 0], rays[:, 1])))
        h, w = self._sky.shape[:2]
        # Azimuth grows counter-clockwise; the panorama's columns run clockwise so that the
        # sky's left-right order matches the image's.
        mx = (np.mod(-az, 2.0 * np.pi) / (2.0 * np.pi) * w).astype(np.float32)
        my = ((SKY_TOP_DEG - el) / (SKY_TOP_DEG - SKY_BOTTOM_DEG) * (h - 1)).astype(np.float32)
        shape = self._rays.shape[:2]
        return mx.reshape(shape), my.reshape(shape)

    def object_ids(self, part: np.ndarray) -> np.ndarray:
        """Segmentation by object: ``(H, W)`` int32, :data:`SKY`, :data:`GROUND` or ``k + 1`` for object ``k``."""
        return self._object_lut[part + 1]

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._client is not None:
            try:
                self._p.disconnect(physicsClientId=self._client)
            finally:
                self._client = None

    def __enter__(self) -> Scene:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
