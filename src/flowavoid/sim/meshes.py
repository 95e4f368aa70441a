"""Low-polygon textured meshes of the primitive shapes, with texture coordinates in metres.

TinyRenderer's cost grows with covered pixels and triangles, so the meshes are small (a
10-sided cylinder is 40 triangles, a sphere 10 x 6 facets).  Texture coordinates are the
surface distance divided by ``tile_m``, so every surface shows the same texel density whatever
its size.  Each function returns ``(vertices (N, 3), indices (M,), uvs (N, 2), normals (N, 3))``
in the shape's own frame.
"""

from __future__ import annotations

import math

import numpy as np

from flowavoid.sim.geometry import Box, Cylinder, Shape, Sphere

__all__ = ["Mesh", "box_mesh", "cylinder_mesh", "sphere_mesh", "grid_mesh", "shape_mesh"]

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def box_mesh(half_extents: tuple[float, float, float], tile_m: float) -> Mesh:
    hx, hy, hz = half_extents
    verts, uvs, normals, idx = [], [], [], []
    # (normal axis, sign, u axis, v axis)
    faces = [(0, 1, 1, 2), (0, -1, 1, 2), (1, 1, 0, 2), (1, -1, 0, 2), (2, 1, 0, 1), (2, -1, 0, 1)]
    h = (hx, hy, hz)
    for axis, sign, ua, va in faces:
        base = len(verts)
        for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = [0.0, 0.0, 0.0]
            p[axis] = sign * h[axis]
            p[ua] = su * h[ua]
            p[va] = sv * h[va]
            verts.append(p)
            uvs.append(((su * h[ua] + h[ua]) / tile_m, (sv * h[va] + h[va]) / tile_m))
            n = [0.0, 0.0, 0.0]
            n[axis] = float(sign)
            normals.append(n)
        # TinyRenderer culls back faces: wind every face counter-clockwise seen from outside.
        eu, ev = np.eye(3)[ua], np.eye(3)[va]
        if np.cross(eu, ev)[axis] * sign > 0:
            idx += [base, base + 1, base + 2, base, base + 2, base + 3]
        else:
            idx += [base, base + 2, base + 1, base, base + 3, base + 2]
    return _pack(verts, idx, uvs, normals)


def cylinder_mesh(radius: float, half_length: float, segments: int, tile_m: float) -> Mesh:
    verts, uvs, normals, idx = [], [], [], []
    circumference = 2.0 * math.pi * radius
    for i in range(segments + 1):
        a = 2.0 * math.pi * i / segments
        c, s = math.cos(a), math.sin(a)
        for z in (-half_length, half_length):
            verts.append((radius * c, radius * s, z))
            uvs.append((circumference * i / segments / tile_m, (z + half_length) / tile_m))
            normals.append((c, s, 0.0))
    for i in range(segments):
        a, b, c_, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        idx += [a, c_, b, b, c_, d]
    for z, sign in ((half_length, 1.0), (-half_length, -1.0)):
        center = len(verts)
        verts.append((0.0, 0.0, z))
        uvs.append((0.5, 0.5))
        normals.append((0.0, 0.0, sign))
        for i in range(segments):
            a = 2.0 * math.pi * i / segments
            verts.append((radius * math.cos(a), radius * math.sin(a), z))
            uvs.append((0.5 + radius * math.cos(a) / tile_m, 0.5 + radius * math.sin(a) / tile_m))
            normals.append((0.0, 0.0, sign))
        for i in range(segments):
            j = (i + 1) % segments
            idx += [center, center + 1 + i, center + 1 + j] if sign > 0 else [center, center + 1 + j, center + 1 + i]
    return _pack(verts, idx, uvs, normals)


def sphere_mesh(radius: float, segments: int, tile_m: float) -> Mesh:
    rings = max(3, segments // 2 + 1)
    verts, uvs, normals, idx = [], [], [], []
    for r in range(rings + 1):
        lat = -math.pi / 2 + math.pi * r / rings
        for i in range(segments + 1):
            lon = 2.0 * math.pi * i / segments
            n = (math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat))
            verts.append((radius * n[0], radius * n[1], radius * n[2]))
            uvs.append((radius * lon / tile_m, radius * (lat + math.pi / 2) / tile_m))
            normals.append(n)
    row = segments + 1
    for r in range(rings):
        for i in range(segments):
            a = r * row + i
            b, c, d = a + 1, a + row, a + row + 1
            idx += [a, b, d, a, d, c]
    return _pack(verts, idx, uvs, normals)


def grid_mesh(size_m: float, cells: int, tile_m: float, *, normal: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> Mesh:
    """A flat square of side ``size_m`` in the ``z = 0`` plane, centred, split into ``cells``^2
    quads (smaller triangles keep TinyRenderer's bounding boxes tight)."""
    xs = np.linspace(-size_m / 2, size_m / 2, cells + 1)
    gx, gy = np.meshgrid(xs, xs, indexing="ij")
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    uvs = verts[:, :2] / tile_m
    normals = np.tile(np.asarray(normal, np.float64), (verts.shape[0], 1))
    idx = []
    n = cells + 1
    for i in range(cells):
        for j in range(cells):
            a = i * n + j
            idx += [a, a + n, a + 1, a + 1, a + n, a + n + 1]
    return _pack(verts, idx, uvs, normals)


def shape_mesh(shape: Shape, *, tile_m: float, segments: int) -> Mesh:
    if isinstance(shape, Box):
        return box_mesh(shape.half_extents_m, tile_m)
    if isinstance(shape, Cylinder):
        return cylinder_mesh(shape.radius_m, shape.half_length_m, segments, tile_m)
    if isinstance(shape, Sphere):
        return sphere_mesh(shape.radius_m, segments, tile_m)
    raise TypeError(f"shape_mesh: expected a Sphere, Box or Cylinder, got {type(shape).__name__}")


def _pack(verts: object, idx: object, uvs: object, normals: object) -> Mesh:
    return (np.asarray(verts, np.float64), np.asarray(idx, np.int32), np.asarray(uvs, np.float64),
            np.asarray(normals, np.float64))
