"""The one builder of coal shapes: primitives from their sizes, meshes from their files, and the
convex shape of any of them (a primitive itself, or the hull of a mesh)."""

from __future__ import annotations

import functools
import os

import coal
import numpy as np
import numpy.typing as npt

from apf3d.exceptions import InvalidParameter
from apf3d.geometry import meshes

#: The kinds of shape :func:`make_shape` builds.
SHAPE_KINDS = ("sphere", "box", "cylinder", "capsule", "mesh")


def make_shape(kind: str, *, radius: float = 0.0, half_extents: npt.ArrayLike | None = None,
               length: float = 0.0, file: str | os.PathLike[str] | None = None,
               scale: npt.ArrayLike | None = None) -> coal.CollisionGeometry:
    """The exact coal shape of a ``kind`` (a BVH for a mesh), centred at its frame's origin.

    Args:
        kind: one of :data:`SHAPE_KINDS`.
        radius: sphere, cylinder and capsule radius (m).
        half_extents: box half side lengths (m), three numbers.
        length: cylinder and capsule full length along local z (m).
        file: mesh file (see :func:`load_mesh`).
        scale: mesh scale factors, three numbers (default 1).

    Raises:
        InvalidParameter: an unknown kind, or a box or mesh without its sizes or file. The sizes
            themselves are checked by the callers (the scene checks), not here.
    """
    if kind == "sphere":
        return coal.Sphere(radius)
    if kind == "box":
        if half_extents is None:
            raise InvalidParameter("a box needs half_extents")
        return coal.Box(*(2.0 * np.asarray(half_extents)))
    if kind == "cylinder":
        return coal.Cylinder(radius, length)
    if kind == "capsule":
        return coal.Capsule(radius, length)
    if kind == "mesh":
        if file is None:
            raise InvalidParameter("a mesh needs a file")
        return load_mesh(file, (1.0, 1.0, 1.0) if scale is None else scale)
    raise InvalidParameter(f"unknown shape kind {kind!r}; valid kinds: {', '.join(SHAPE_KINDS)}")


def load_mesh(path: str | os.PathLike[str], scale: npt.ArrayLike = (1.0, 1.0, 1.0)
              ) -> coal.BVHModelBase:
    """The mesh in ``path`` (any format assimp reads), scaled, as a coal BVH; one object per
    (path, scale), cached. Check the file first with :func:`apf3d.geometry.meshes.check_mesh_file`
    (assimp trusts its header counts)."""
    return _cached_mesh(os.fspath(path), tuple(float(s) for s in np.asarray(scale).ravel()))


@functools.lru_cache(maxsize=64)
def _cached_mesh(path: str, scale: tuple[float, ...]) -> coal.BVHModelBase:
    return coal.MeshLoader().load(path, np.array(scale))


def convex(shape: coal.CollisionGeometry) -> coal.CollisionGeometry:
    """A convex shape for distance queries: a primitive itself, or the hull of a mesh (thickened
    when flat: qhull crashes on those, see :func:`apf3d.geometry.meshes.convex_hull`)."""
    if isinstance(shape, coal.BVHModelBase):
        return meshes.convex_hull(shape)
    return shape


def bounding_radius(shape: coal.CollisionGeometry) -> float:
    """Radius (m) of a sphere around the shape's local AABB centre that contains it."""
    shape.computeLocalAABB()
    return float(shape.aabb_radius)


def aabb_center(shape: coal.CollisionGeometry) -> np.ndarray:
    """Centre of the shape's local AABB (its own frame)."""
    shape.computeLocalAABB()
    return np.array(shape.aabb_center, dtype=float)


def bounding_capsule(shape: coal.CollisionGeometry) -> tuple[np.ndarray, np.ndarray, float]:
    """(end a, end b, radius) of a capsule that contains the shape, in the shape's frame.

    Capsules are exact; a convex mesh gets its vertices' principal axis as the segment and the
    largest vertex distance to it as the radius (a capsule is convex, so containing the vertices
    means containing the hull); other shapes get their bounding sphere.
    """
    if isinstance(shape, coal.Capsule):
        half = np.array([0.0, 0.0, shape.halfLength])
        return -half, half, float(shape.radius)
    if isinstance(shape, coal.Convex) and shape.num_points >= 2:
        pts = np.asarray(shape.points(), dtype=float)
        mean = pts.mean(axis=0)
        axis = np.linalg.svd(pts - mean, full_matrices=False)[2][0]
        t = (pts - mean) @ axis
        a, b = mean + t.min() * axis, mean + t.max() * axis
        u = b - a
        s = np.clip((pts - a) @ u / max(float(u @ u), 1e-18), 0.0, 1.0)
        radius = float(np.sqrt(((pts - a - s[:, None] * u) ** 2).sum(axis=1)).max())
        return a, b, radius * (1.0 + 1e-9) + 1e-12
    center = aabb_center(shape)
    return center, center, bounding_radius(shape)
