"""The ground plane drawn by ray casting instead of by TinyRenderer.

The ground (``z = 0``, world-aligned tiles with a texture level each, see
:meth:`flowavoid.sim.scene.Scene.update_lod`) is most of the pixels TinyRenderer fills, and
TinyRenderer pays for every pixel of each triangle's bounding box twice over (two triangles per
tile) plus a full fragment shader.  A flat textured plane needs neither: each pixel's ray meets
it at ``Z = -c_z / d_z`` (``d`` the ray ``((u - cx) / fx, (v - cy) / fy, 1)`` in world axes,
so ``Z`` is the depth along the optical axis), the hit's ``(x, y)`` names the tile and the
texel, and the shading of a plane with a constant normal is a function of the texel value.

:class:`AnalyticGround` reproduces what TinyRenderer draws for the tiles: texture coordinates
``(x, y) / tile_m`` sampled nearest-neighbour as TinyRenderer's ``Model::diffuse`` does (the
fractional part, truncated to a texel; a negative fraction falls outside the texture and reads
as black), the texture stored bottom row first (TinyRenderer flips it on upload), ambient plus
Lambertian light computed in float32 and truncated, clipping at the near and far planes, and
the depth test against the objects TinyRenderer drew (ground wins ties, as it did when drawn
last).  Pixels differ from the rasterised ground only where float rounding of the texture
coordinate crosses a texel boundary (TinyRenderer interpolates it from the triangle's
vertices in float32).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from flowavoid.errors import ShapeError

__all__ = ["AnalyticGround"]


class AnalyticGround:
    """The ground tiles of a scene, drawn into TinyRenderer's buffers by ray casting.

    Parameters
    ----------
    tiles:
        ``(x0, x1, y0, y1)`` rectangles (as :meth:`Scene._ground_tiles` makes them): cells of
        ``cell_m`` (some quartered) on a regular grid, then four large quads around them.
    level_files:
        The ground texture's level images (level 0 first).
    tile_m:
        Metres per texture repeat.
    cell_m:
        Side of the grid cells.
    light_direction, ambient, diffuse:
        TinyRenderer's light (the scene's).
    """

    def __init__(self, tiles: Sequence[tuple[float, float, float, float]], level_files: Sequence[Path],
                 tile_m: float, cell_m: float, *, light_direction: tuple[float, float, float],
                 ambient: float, diffuse: float) -> None:
        import cv2

        if len(tiles) < 4:
            raise ShapeError(f"AnalyticGround: expected the tiled area and four outer quads, got {len(tiles)} tiles")
        self.tile_m = float(tile_m)
        t = np.asarray(tiles, np.float64)
        inner, outer = t[:-4], t[-4:]
        # The four outer quads: x < ax0, x >= ax1, then y < ay0, y >= ay1 between them.
        self._ax0, self._ax1 = float(outer[0, 1]), float(outer[1, 0])
        self._ay0, self._ay1 = float(outer[2, 3]), float(outer[3, 2])
        self._lo, self._hi = float(outer[0, 0]), float(outer[1, 1])
        self._half = cell_m / 2.0
        nx = int(round((self._ax1 - self._ax0) / self._half))
        ny = int(round((self._ay1 - self._ay0) / self._half))
        grid = np.full((nx, ny), -1, np.int64)
        for k, (x0, x1, y0, y1) in enumerate(inner):
            i0, i1 = (int(round((v - self._ax0) / self._half)) for v in (x0, x1))
            j0, j1 = (int(round((v - self._ay0) / self._half)) for v in (y0, y1))
            grid[i0:i1, j0:j1] = k
        if (grid < 0).any():
            raise ShapeError("AnalyticGround: the inner tiles do not cover their grid")
        # The grid with a border of the outer quads, indexed with clipped cell numbers: first
        # row x < ax0, last row x >= ax1, then first / last column y < ay0 / y >= ay1.
        first = len(inner)
        padded = np.empty((nx + 2, ny + 2), np.int64)
        padded[1:-1, 1:-1] = grid
        padded[0, :], padded[-1, :] = first, first + 1
        padded[1:-1, 0], padded[1:-1, -1] = first + 2, first + 3
        self._grid = grid
        self._padded = padded.reshape(-1)
        # TinyRenderer's texture: the file's RGB flipped upside down (row 0 = the image's last row).
        shade = _shade_lut(light_direction, ambient, diffuse).astype(np.uint32)
        levels = []
        for f in level_files:
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None or img.shape[0] != img.shape[1]:
                raise ShapeError(f"AnalyticGround: cannot read a square ground texture from {f}")
            bgr = shade[img[::-1].reshape(-1, 3)]  # shaded texels, TinyRenderer's row order
            # One RGBA word per texel (byte order R, G, B, A in memory, as TinyRenderer's output).
            word = bgr[:, 2] | (bgr[:, 1] << 8) | (bgr[:, 0] << 16) | np.uint32(255 << 24)
            levels.append(word.astype("<u4"))
        # Every level's texels in one table: level k starts at _offsets[k], rows _sizes[k] long.
        self._sizes = np.asarray([int(round(math.sqrt(t.shape[0]))) for t in levels], np.int64)
        self._offsets = np.concatenate([[0], np.cumsum([t.shape[0] for t in levels])[:-1]]).astype(np.int64)
        self._texels = np.concatenate(levels)
        self._rays_key: np.ndarray | None = None
        self._rays_ab: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros(0))

    def tile_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Tile index of ground points ``(x, y)`` (inside the ground square)."""
        nx, ny = self._grid.shape
        i = np.floor((x - self._ax0) / self._half)
        j = np.floor((y - self._ay0) / self._half)
        np.clip(i, -1, nx, out=i)
        np.clip(j, -1, ny, out=j)
        return self._padded[(i.astype(np.int64) + 1) * (ny + 2) + j.astype(np.int64) + 1]

    def draw(self, rgba: np.ndarray, depth_buffer: np.ndarray, part: np.ndarray, rotation_wc: np.ndarray,
             position: np.ndarray, rays: np.ndarray, levels: np.ndarray, first_part: int, near_m: float,
             far_m: float) -> None:
        """Draw the ground into a TinyRenderer view in place: ``rgba`` (TinyRenderer's
        ``(H, W)`` image as one uint32 RGBA word per pixel), ``depth_buffer`` and ``part``
        (``first_part + tile`` where the ground is seen); ``rays`` are the camera's pixel rays
        ``(H, W, 3)``, ``levels`` the tiles' texture levels."""
        cz = float(position[2])
        if cz <= 0.0:
            return  # at or below the ground plane: it is seen edge-on or from below (back face)
        a, b = self._ray_columns(rays)
        r = rotation_wc
        dz = a * r[2, 0] + b * r[2, 1] + r[2, 2]
        cand = np.flatnonzero(dz < 0.0)
        if cand.size == 0:
            return
        ac, bc = a[cand], b[cand]
        z = -cz / dz[cand]
        x = (ac * r[0, 0] + bc * r[0, 1] + r[0, 2]) * z + position[0]
        y = (ac * r[1, 0] + bc * r[1, 1] + r[1, 2]) * z + position[1]
        ground_buf = (far_m * (z - near_m) / (z * (far_m - near_m))).astype(np.float32)
        # Depth test against the objects TinyRenderer drew (buffer values: larger is farther).
        flat_part = part.reshape(-1)
        flat_depth = depth_buffer.reshape(-1)
        seen = (z >= near_m) & (z <= far_m) & (x >= self._lo) & (x <= self._hi) & (y >= self._lo) & (y <= self._hi)
        seen &= (flat_part[cand] < 0) | (ground_buf <= flat_depth[cand])
        keep = np.flatnonzero(seen)
        if keep.size == 0:
            return
        pix = cand[keep]
        x, y = x[keep], y[keep]
        tile = self.tile_at(x, y)
        level = levels[tile]
        size = self._sizes[level]
        # Model::diffuse: the fraction of the texture coordinate (wrapping below zero), truncated.
        u = x / self.tile_m
        v = y / self.tile_m
        iu = ((u - np.floor(u)) * size).astype(np.int64) % size
        iv = ((v - np.floor(v)) * size).astype(np.int64) % size
        rgba.reshape(-1)[pix] = self._texels[self._offsets[level] + iv * size + iu]
        flat_depth[pix] = ground_buf[keep]
        flat_part[pix] = first_part + tile

    def _ray_columns(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rays' ``x`` and ``y`` components, flattened float64 (cached per ray array)."""
        if self._rays_key is not rays:
            self._rays_ab = (rays[..., 0].astype(np.float64).reshape(-1), rays[..., 1].astype(np.float64).reshape(-1))
            self._rays_key = rays
        return self._rays_ab


def _shade_lut(light_direction: tuple[float, float, float], ambient: float, diffuse: float) -> np.ndarray:
    """TinyRenderer's shading of a texel value ``c`` on an upward face, as a 256-entry table:
    ``int(ambient * c + (diffuse * max(0, n . l)) * c)`` in float32, at most 255."""
    f = np.float32
    norm = math.sqrt(sum(v * v for v in light_direction))
    lz = f(f(light_direction[2]) / f(norm))
    c = np.arange(256, dtype=np.float32)
    value = f(ambient) * c + f(f(diffuse) * max(lz, f(0.0))) * c
    return np.minimum(value.astype(np.int64), 255).astype(np.uint8)
