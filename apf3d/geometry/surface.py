"""Points on the surfaces of primitive shapes and triangle meshes, on a grid of a given spacing.

Used to turn known obstacles into point clouds (``apf3d cloudify``) and to build test clouds
with a known truth. Every sampler works in the shape's own frame (coal's conventions: boxes by
half extents, cylinders and capsules along local z, centred) and covers the surface so that every
surface point lies within about ``spacing`` of a sample: faces, caps and bands are split into
cells no longer than ``spacing`` on a side, and each cell gets its corners.
"""

from __future__ import annotations

import math

import numpy as np

from apf3d.exceptions import InvalidParameter


def _count(length: float, spacing: float) -> int:
    """Intervals of at most ``spacing`` along ``length`` (at least one)."""
    return max(1, math.ceil(length / spacing - 1e-9))


def _grid(a: float, b: float, spacing: float) -> np.ndarray:
    """Points from ``a`` to ``b`` (both included), at most ``spacing`` apart."""
    return np.linspace(a, b, _count(b - a, spacing) + 1)


def _check_spacing(spacing: float) -> float:
    if not (isinstance(spacing, int | float) and math.isfinite(spacing) and spacing > 0):
        raise InvalidParameter(f"spacing must be a positive number of metres, got {spacing!r}")
    return float(spacing)


def box_surface(half_extents: np.ndarray, spacing: float) -> np.ndarray:
    """Points on the six faces of a box of half extents ``(hx, hy, hz)`` (m)."""
    spacing = _check_spacing(spacing)
    h = np.asarray(half_extents, dtype=float)
    axes = [_grid(-h[k], h[k], spacing) for k in range(3)]
    faces = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        u, v = np.meshgrid(axes[i], axes[j], indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.empty((u.size, 3))
            face[:, i], face[:, j], face[:, k] = u.ravel(), v.ravel(), sign * h[k]
            faces.append(face)
    return np.unique(np.concatenate(faces), axis=0)


def _ring(radius: float, z: float, spacing: float) -> np.ndarray:
    n = max(3, _count(2.0 * math.pi * radius, spacing))
    a = np.arange(n) * (2.0 * math.pi / n)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), np.full(n, z)])


def _disc(radius: float, z: float, spacing: float) -> np.ndarray:
    rings = [np.array([[0.0, 0.0, z]])]
    rings += [_ring(r, z, spacing) for r in _grid(0.0, radius, spacing)[1:]]
    return np.concatenate(rings)


def cylinder_surface(radius: float, length: float, spacing: float) -> np.ndarray:
    """Points on a cylinder of ``radius`` and full ``length`` along z (m): side and both caps."""
    spacing = _check_spacing(spacing)
    zs = _grid(-length / 2.0, length / 2.0, spacing)
    side = [_ring(radius, z, spacing) for z in zs]
    caps = [_disc(radius, z, spacing) for z in (-length / 2.0, length / 2.0)]
    return np.concatenate(side + caps)


def _cap(radius: float, z0: float, sign: float, spacing: float) -> np.ndarray:
    """A hemisphere of ``radius`` centred at ``(0, 0, z0)``, towards ``sign`` z."""
    n = _count(math.pi * radius / 2.0, spacing)
    rings = [np.array([[0.0, 0.0, z0 + sign * radius]])]
    for polar in np.linspace(0.0, math.pi / 2.0, n + 1)[1:]:
        rings.append(_ring(radius * math.sin(polar), z0 + sign * radius * math.cos(polar),
                           spacing))
    return np.concatenate(rings)


def sphere_surface(radius: float, spacing: float) -> np.ndarray:
    """Points on a sphere of ``radius`` (m), by rings of latitude."""
    spacing = _check_spacing(spacing)
    return np.concatenate([_cap(radius, 0.0, 1.0, spacing), _cap(radius, 0.0, -1.0, spacing)])


def capsule_surface(radius: float, length: float, spacing: float) -> np.ndarray:
    """Points on a capsule: a cylinder side of full ``length`` along z and two hemispheres."""
    spacing = _check_spacing(spacing)
    zs = _grid(-length / 2.0, length / 2.0, spacing)
    side = [_ring(radius, z, spacing) for z in zs]
    caps = [_cap(radius, length / 2.0, 1.0, spacing), _cap(radius, -length / 2.0, -1.0, spacing)]
    return np.concatenate(side + caps)


def mesh_surface(vertices: np.ndarray, triangles: np.ndarray, spacing: float) -> np.ndarray:
    """Points on every triangle of a mesh: a barycentric grid with edges of at most ``spacing``."""
    spacing = _check_spacing(spacing)
    v = np.asarray(vertices, dtype=float)
    out = []
    for tri in np.asarray(triangles, dtype=np.int64):
        a, b, c = v[tri]
        longest = max(np.linalg.norm(b - a), np.linalg.norm(c - b), np.linalg.norm(a - c))
        n = _count(float(longest), spacing)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        u, w = i[keep] / n, j[keep] / n
        out.append(a + np.outer(u, b - a) + np.outer(w, c - a))
    return np.concatenate(out) if out else np.zeros((0, 3))


def transform(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``rotation @ p + translation`` for every row ``p`` of ``points``."""
    return np.asarray(points, dtype=float) @ np.asarray(rotation, dtype=float).T + \
        np.asarray(translation, dtype=float)
