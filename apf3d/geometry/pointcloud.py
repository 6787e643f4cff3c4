"""A point-cloud obstacle: a compiled bounding-volume tree for the planner and exact checks.

:class:`PointCloud` holds N points (m), each standing for a ball of radius ``point_radius``
(default :data:`POINT_RADIUS` = 5 mm: the sensor's noise and a margin for the sampling gaps are
the caller's to add). It answers:

* :meth:`PointCloud.nearest_to_capsules` (the planner's hot path): for K capsules (segment
  ``a_k b_k`` grown by ``r_k``, the bounding capsules of the links), the nearest point of each
  and its distance ``|p - segment| - r_k - point_radius`` when that is <= ``cutoff``. Exact (the
  float64 point-to-segment formula of a brute-force loop; tested to agree to 1e-12 m) and never
  misses a point within the cutoff: the tree is only pruned by true lower bounds, shrunk by a
  4e-9 relative slack against their own rounding.
* :meth:`PointCloud.within` / :meth:`PointCloud.collides` / :meth:`PointCloud.distance_to_shape`
  (validation): the points whose exact Euclidean distance to a coal shape (Sphere, Box, Capsule,
  Cylinder, Convex) placed in the world is <= ``point_radius + margin``. Candidates come from the
  tree (the shape's bounding sphere grown by the radius and margin, pruned with slack), then each
  candidate's distance is computed in closed form (convex hulls: inside, the largest facet-plane
  distance; outside, the nearest triangle), so no point within the stated distance is missed;
  the only error is float64 rounding (~1e-15 m at 1 m).

Tolerance between the two: a link's bounding capsule contains the link, so the capsule
clearance is a lower bound of the exact point-to-link clearance: ``capsule distance <= exact
distance`` always (conservative), and the gap is at most the capsule's excess over the link
(measured on the Panda's hulls at 100 random configurations, 252 link-cloud pairs within
0.1 m: median 15 mm, p95 72 mm, max 95 mm). The planner therefore does not use the capsule
distance: :mod:`apf3d.collision.distance` traverses this tree (:attr:`PointCloud.tree`) with
tighter bounds and refines the candidates to the exact ball-to-hull distance by GJK (see its
docstring for the tolerance); validation uses :meth:`PointCloud.within` here.

The structure: points sorted along a 30-bit Morton (Z-order) curve over their bounding box
(compiled LSD radix sort, 3 passes of 10 bits, O(N)); leaves of :data:`LEAF_SIZE` consecutive
points; an implicit binary tree of axis-aligned boxes over consecutive leaves (level k node i
covers level k-1 nodes 2i and 2i+1), built bottom-up in O(N). Queries are depth-first
branch-and-bound: the nearer child first, a node pruned when its lower bound (the larger of the
box-to-segment-box gap and the box's bounding sphere to the segment) exceeds the best distance
so far, so a capsule far from the cloud costs one root test and points far from the arm cost
nothing.

Chosen by measurement (this 2-core machine, numba 0.6x, no fastmath; points on the surfaces of
10 random boxes in front of the Panda; query = the Panda's 17 link capsules at one random
configuration, cutoff 0.1 m, median over 100 configurations, best of 3;
``python -m apf3d.tools.cloud_profile``):

==============================  ==============================  ============================
structure                       build ms (10k / 100k / 300k)    17-capsule query us (same N)
==============================  ==============================  ============================
Morton tree (this module)       0.4 / 5.0 / 20                  10 / 13 / 15
uniform grid, 4 cm cells        0.15 / 1.6 / 5.5                9 / 20 / 26
uniform grid, 2 cm cells        0.2 / 1.9 / 5.7                 44 / 48 / 54
coal OcTree, 1 cm voxels        2.7 / 25 / 30                   3100 / 8200 / 5000
scipy cKDTree (8 samples/seg)   2.0 / 35 / 96                   96 / 500 / 1570
==============================  ==============================  ============================

(grid query at 100k for 1 / 2 / 4 / 8 cm cells: 278 / 48 / 15 / 24 us, kernel only.) The grid
builds fastest but its query depends on a cell size that suits one density and one cutoff
(1 cm is 18x slower than 4 cm), and a dense grid's memory grows with the bounding box (a 10 m
room at 4 cm is 15 M cells); the tree adapts to the density, needs O(N) memory whatever the
extent, visits the nearer boxes first so its query barely grows with N, and builds 100k points
in 5 ms (target 30 ms). coal's OcTree answers a capsule against voxels (not points) and costs
milliseconds per call through Python; cKDTree answers points, not segments, and its build is
slower than the target. Ingest of 100k points: 4.9 ms; an APF step among 10 spheres measured
12.7 us in the same run (18.6 us in another), so adding the cloud query (median 13 us at 100k,
17 us at 300k; p95 55 / 83 us, at configurations where links cut through the boxes and many
points are near the axis) gives 2.0x / 2.3x a 10-primitive step (target <= 3x; the repulsion
of the hits is not counted). The validation check (:meth:`collides` for
the 17 Panda links at 100k points) takes ~0.25 ms.
"""

from __future__ import annotations

from typing import NamedTuple

import coal
import numpy as np
from numba import njit

from apf3d.exceptions import InvalidParameter

#: Default radius (m) of the ball each point stands for.
POINT_RADIUS = 0.005
#: Points per leaf of the tree.
LEAF_SIZE = 8
#: Relative slack of the pruning bounds (against rounding of the bounds themselves).
_SLACK = 1e-9
#: Farthest clearance (m) a motion bound of :meth:`PointCloud.first_touching_link` starts from.
_TRACK_CUTOFF = 0.1


class CapsuleHits(NamedTuple):
    """The nearest cloud point of each capsule (:meth:`PointCloud.nearest_to_capsules`).

    Attributes:
        distance: (K,) ``|p - segment| - r - point_radius`` (m), inf where no point is within
            the cutoff (negative: penetration).
        point: (K, 3) the nearest points (NaN where none).
        point_index: (K,) their indices in the input array (-1 where none).
        on_segment: (K, 3) the nearest points of the segments (NaN where none).
    """

    distance: np.ndarray
    point: np.ndarray
    point_index: np.ndarray
    on_segment: np.ndarray


class PointCloud:
    """N points (m) as obstacles of radius ``point_radius`` (see the module docstring).

    Args:
        points: (N, 3) finite coordinates, N >= 1 (copied).
        point_radius: radius (m) of each point's ball, >= 0.
        leaf_size: points per leaf.
    """

    def __init__(self, points: np.ndarray, point_radius: float = POINT_RADIUS,
                 leaf_size: int = LEAF_SIZE) -> None:
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise InvalidParameter(f"points must have shape (N, 3) with N >= 1, got {pts.shape}")
        if not (np.isfinite(point_radius) and point_radius >= 0):
            raise InvalidParameter(f"point_radius must be a finite number >= 0, got "
                                   f"{point_radius!r}")
        if isinstance(leaf_size, bool) or not isinstance(leaf_size, int) or leaf_size < 1:
            raise InvalidParameter(f"leaf_size must be an integer >= 1, got {leaf_size!r}")
        pts = np.ascontiguousarray(pts)
        ok, self.lower, self.upper = _bounds(pts)
        if not ok:
            raise InvalidParameter("points must be finite (no NaN or inf)")
        self.point_radius = float(point_radius)
        self.leaf_size = leaf_size
        #: indices into the input array of :attr:`points`
        self.order = _morton_order(pts, self.lower, self.upper)
        #: the points, in tree order
        self.points = pts[self.order]
        self._boxes, self._offsets = _build_boxes(self.points, leaf_size)

    def __len__(self) -> int:
        return len(self.points)

    @property
    def tree(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
        """(points in tree order, their input indices, node boxes, level offsets, leaf size):
        the arrays compiled queries elsewhere traverse (see the module docstring)."""
        return self.points, self.order, self._boxes, self._offsets, self.leaf_size

    # ------------------------------------------------------------------ planner
    def nearest_to_capsules(self, a: np.ndarray, b: np.ndarray, radius: np.ndarray,
                            cutoff: float) -> CapsuleHits:
        """For each capsule (segment ``a[k] b[k]`` grown by ``radius[k]``), the nearest point
        whose distance ``|p - segment| - radius[k] - point_radius`` is <= ``cutoff``."""
        a2, b2, r = _capsules(a, b, radius)
        return CapsuleHits(*_nearest(self.points, self.order, self._boxes, self._offsets,
                                     self.leaf_size, a2, b2, r + self.point_radius,
                                     float(cutoff)))

    def points_within_capsule(self, a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
        """Indices (into the input array, ascending) of the points with ``|p - segment| <=
        radius + point_radius``."""
        a2, b2, r = _capsules(a, b, np.array([radius]))
        idx = _within(self.points, self._boxes, self._offsets, self.leaf_size, a2[0], b2[0],
                      float(r[0] + self.point_radius))
        return np.sort(self.order[idx])

    # ------------------------------------------------------------------ validation
    def within(self, shape: coal.CollisionGeometry, pose: object, margin: float = 0.0
               ) -> tuple[np.ndarray, np.ndarray]:
        """(indices into the input array, exact distances ``|p - shape| - point_radius``) of
        the points within ``point_radius + margin`` of ``shape`` placed at ``pose``
        (``coal.Transform3s``, a 4x4 matrix, or (rotation (3, 3), translation (3,))).

        Supported shapes: coal Sphere, Box, Capsule, Cylinder and Convex (hulls); distances
        inside a shape are negative (minus the depth)."""
        if not np.isfinite(margin) or margin < 0:
            raise InvalidParameter(f"margin must be a finite number >= 0, got {margin!r}")
        rot, trans = _pose(pose)
        kind, params, verts, tris, normals, offs = _cached_table(shape)
        shape.computeLocalAABB()
        centre = rot @ np.asarray(shape.aabb_center, dtype=float) + trans
        reach = float(shape.aabb_radius) + self.point_radius + margin
        cand = _within(self.points, self._boxes, self._offsets, self.leaf_size, centre, centre,
                       reach * (1 + _SLACK) + 1e-12)
        limit = (self.point_radius + margin) * (1 + _SLACK) + 1e-12
        d = _shape_distances(self.points, cand, kind, params, verts, tris, normals, offs, rot,
                             trans, limit)
        d -= self.point_radius
        keep = d <= margin
        idx, dist = self.order[cand[keep]], d[keep]
        srt = np.argsort(idx)
        return idx[srt], dist[srt]

    def collides(self, shape: coal.CollisionGeometry, pose: object, margin: float = 0.0
                 ) -> bool:
        """Whether some point's ball comes within ``margin`` of the shape (exact, see
        :meth:`within`)."""
        return bool(len(self.within(shape, pose, margin)[0]))

    def distance_to_shape(self, shape: coal.CollisionGeometry, pose: object, cutoff: float
                          ) -> tuple[float, int]:
        """(exact ``min |p - shape| - point_radius``, its point's index) over the points
        within ``cutoff``; (inf, -1) if there are none."""
        idx, dist = self.within(shape, pose, cutoff)
        if not len(idx):
            return np.inf, -1
        k = int(np.argmin(dist))
        return float(dist[k]), int(idx[k])

    def first_touching_link(self, links: LinkTable, rots: np.ndarray, trans: np.ndarray,
                            first: int = 0,
                            tracker: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                            surface_first: bool = False
                            ) -> tuple[int, np.ndarray, np.ndarray, bool]:
        """(g, points (M, 3), their distances ``|p - shape| - point_radius`` <= 0, complete):
        the first link ``g >= first`` of ``links`` placed at (rots[g], trans[g]) that some
        point's ball touches (exact, like :meth:`within` per link, in one compiled call), and
        every such point (``complete`` True); (-1, empty, empty, True) when none. With
        ``surface_first``, the search of link g stops at its first touching point whose ball
        crosses the shape's surface (``|distance + point_radius| <= point_radius``), returned
        alone (``complete`` False): enough when any point on the surface decides, and the
        caller asks again without it otherwise. ``tracker`` (:meth:`tracker`, updated in
        place) carries each link's capsule clearance from one call to the next, so that a link
        which moved less than its clearance skips the tree (exact: a bound, not a cache)."""
        if tracker is None:
            tracker = self.tracker(len(links.kind))
        g, idx, dist, complete = _link_candidates(
            self.points, self.order, self._boxes, self._offsets, self.leaf_size,
            self.point_radius, np.ascontiguousarray(rots, dtype=np.float64),
            np.ascontiguousarray(trans, dtype=np.float64), *links, int(first), *tracker,
            bool(surface_first))
        return int(g), self.points[idx], dist, bool(complete)

    @staticmethod
    def tracker(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A fresh motion-bound state of n links for :meth:`first_touching_link`: (clearance
        lower bounds, capsule ends a, b at which they hold)."""
        return np.full(n, -np.inf), np.zeros((n, 3)), np.zeros((n, 3))

    def octree(self, resolution: float) -> coal.OcTree:
        """coal's OcTree of the points (voxels of ``resolution`` m), for coal.collide /
        coal.distance; a voxel contains its points, so coal with a security margin of
        ``point_radius`` never misses a point's ball (it may report up to a voxel diagonal
        early)."""
        if not (np.isfinite(resolution) and resolution > 0):
            raise InvalidParameter(f"resolution must be > 0, got {resolution!r}")
        return coal.makeOctree(self.points, float(resolution))


class LinkTable(NamedTuple):
    """The links' shapes and bounding capsules (in their frames), packed for
    :meth:`PointCloud.first_touching_link` (:func:`link_table`)."""

    kind: np.ndarray
    params: np.ndarray
    cap_a: np.ndarray
    cap_b: np.ndarray
    cap_r: np.ndarray
    vstart: np.ndarray
    verts: np.ndarray
    fstart: np.ndarray
    tris: np.ndarray
    normals: np.ndarray
    offs: np.ndarray


def link_table(shapes: list[coal.CollisionGeometry] | tuple[coal.CollisionGeometry, ...],
               capsules: list[tuple[np.ndarray, np.ndarray, float]]) -> LinkTable:
    """Pack the links' convex shapes (supported by :meth:`PointCloud.within`) and their
    bounding capsules (ends a, b and radius, containing the shape)."""
    tables = [_cached_table(shape) for shape in shapes]
    params = np.zeros((len(tables), 3))
    for g, t in enumerate(tables):
        params[g, :len(t[1])] = t[1]
    sizes_v = [len(t[2]) for t in tables]
    sizes_f = [len(t[3]) for t in tables]
    return LinkTable(
        np.array([t[0] for t in tables], dtype=np.int64), params,
        np.array([c[0] for c in capsules], dtype=float).reshape(-1, 3),
        np.array([c[1] for c in capsules], dtype=float).reshape(-1, 3),
        np.array([c[2] for c in capsules], dtype=float).reshape(-1),
        np.concatenate([[0], np.cumsum(sizes_v)]).astype(np.int64),
        np.concatenate([t[2] for t in tables] + [np.zeros((0, 3))]).reshape(-1, 3),
        np.concatenate([[0], np.cumsum(sizes_f)]).astype(np.int64),
        np.concatenate([t[3] for t in tables] + [np.zeros((0, 3), np.int64)]
                       ).astype(np.int64).reshape(-1, 3),
        np.concatenate([t[4] for t in tables] + [np.zeros((0, 3))]).reshape(-1, 3),
        np.concatenate([t[5] for t in tables] + [np.zeros(0)]).reshape(-1))


def voxel_downsample(points: np.ndarray, size: float) -> np.ndarray:
    """One point per occupied voxel of edge ``size`` (m): the centroid of its points, in the
    order of the voxels' first points (for display; not a conservative obstacle model)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidParameter(f"points must have shape (N, 3), got {pts.shape}")
    if not (np.isfinite(size) and size > 0):
        raise InvalidParameter(f"voxel size must be > 0, got {size!r}")
    if len(pts) == 0:
        return pts.copy()
    if not np.isfinite(pts).all():
        raise InvalidParameter("points must be finite (no NaN or inf)")
    cells = np.floor((pts - pts.min(axis=0)) / size).astype(np.int64)
    _, first, inverse = np.unique(cells, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    count = np.bincount(inverse)
    out = np.empty((len(count), 3))
    for k in range(3):
        out[:, k] = np.bincount(inverse, weights=pts[:, k]) / count
    return out[np.argsort(first, kind="stable")]


# ---------------------------------------------------------------------- python helpers
def _capsules(a: np.ndarray, b: np.ndarray, radius: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a2 = np.ascontiguousarray(a, dtype=np.float64).reshape(-1, 3)
    b2 = np.ascontiguousarray(b, dtype=np.float64).reshape(-1, 3)
    r = np.ascontiguousarray(radius, dtype=np.float64).reshape(-1)
    if not (len(a2) == len(b2) == len(r)):
        raise InvalidParameter(f"capsules: {len(a2)}, {len(b2)} ends and {len(r)} radii")
    return a2, b2, r


def _pose(pose: object) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(pose, coal.Transform3s):
        return (np.array(pose.getRotation(), dtype=float),
                np.array(pose.getTranslation(), dtype=float))
    if isinstance(pose, tuple | list) and len(pose) == 2:
        rot, trans = (np.asarray(pose[0], dtype=float), np.asarray(pose[1], dtype=float))
    else:
        m = np.asarray(pose, dtype=float)
        if m.shape != (4, 4):
            raise InvalidParameter("a pose is a coal.Transform3s, a 4x4 matrix or (rotation, "
                                   "translation)")
        rot, trans = m[:3, :3], m[:3, 3]
    if rot.shape != (3, 3) or trans.shape != (3,):
        raise InvalidParameter(f"rotation (3, 3) and translation (3,), got {rot.shape}, "
                               f"{trans.shape}")
    return np.ascontiguousarray(rot), np.ascontiguousarray(trans)


#: shape tables by id of the shape (holding the shape, so that the id stays its own)
_TABLES: dict[int, tuple[coal.CollisionGeometry, tuple]] = {}


def _cached_table(shape: coal.CollisionGeometry) -> tuple:
    """:func:`_shape_table` and the hull's facets; a hull's are computed once per shape object
    (reading its triangles through coal's bindings costs ~0.3 ms; hulls are not edited in
    place), the primitives' every time."""
    hit = _TABLES.get(id(shape))
    if hit is not None and hit[0] is shape:
        return hit[1]
    kind, params, verts, tris = _shape_table(shape)
    normals, offs = _facets(verts, tris)
    if kind != 4:
        return kind, params, verts, tris, normals, offs
    if len(_TABLES) >= 1024:
        _TABLES.clear()
    table = (kind, params, verts, tris, normals, offs)
    _TABLES[id(shape)] = (shape, table)
    return table


_SHAPES = {"Sphere": 0, "Box": 1, "Capsule": 2, "Cylinder": 3, "Convex": 4}


def _shape_table(shape: coal.CollisionGeometry
                 ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """(kind, parameters, hull vertices, hull triangles) of a supported coal shape."""
    name = type(shape).__name__
    empty_v, empty_t = np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    if isinstance(shape, coal.Sphere):
        return 0, np.array([shape.radius]), empty_v, empty_t
    if isinstance(shape, coal.Box):
        return 1, np.array(shape.halfSide, dtype=float), empty_v, empty_t
    if isinstance(shape, coal.Capsule):
        return 2, np.array([shape.radius, shape.halfLength]), empty_v, empty_t
    if isinstance(shape, coal.Cylinder):
        return 3, np.array([shape.radius, shape.halfLength]), empty_v, empty_t
    if isinstance(shape, coal.ConvexBase):
        if not hasattr(shape, "polygons") or shape.num_polygons == 0:
            raise InvalidParameter(f"a {name} without triangles: build the hull with "
                                   "buildConvexHull(True, ...) (or apf3d.meshes.convex_hull)")
        verts = np.ascontiguousarray(shape.points(), dtype=float)
        tris = np.array([[shape.polygons(i)[j] for j in range(3)]
                         for i in range(shape.num_polygons)], dtype=np.int64).reshape(-1, 3)
        return 4, np.zeros(1), verts, tris
    raise InvalidParameter(f"unsupported shape {name}; supported: {', '.join(_SHAPES)}")


# ---------------------------------------------------------------------- compiled kernels
# numba, without fastmath: IEEE arithmetic in a fixed order, so results are reproducible.
@njit(cache=True)
def _bounds(points):  # pragma: no cover - compiled
    """(all finite, lower corner, upper corner)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(points.shape[0]):
        for k in range(3):
            v = points[i, k]
            if not np.isfinite(v):
                return False, lo, hi
            lo[k] = min(lo[k], v)
            hi[k] = max(hi[k], v)
    return True, lo, hi


@njit(cache=True, inline="always")
def _spread(v):  # pragma: no cover - compiled
    """The 10 low bits of ``v`` at every third bit."""
    v &= 0x3FF
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    v = (v | (v << 2)) & 0x09249249
    return v


@njit(cache=True)
def _morton_order(points, lo, hi):  # pragma: no cover - compiled
    """The permutation that sorts the points along a 30-bit Morton curve (LSD radix sort)."""
    n = points.shape[0]
    scale = np.empty(3)
    for k in range(3):
        ext = hi[k] - lo[k]
        scale[k] = 1023.999 / ext if ext > 0 else 0.0
    codes = np.empty(n, np.int64)
    for i in range(n):
        c = 0
        for k in range(3):
            q = int((points[i, k] - lo[k]) * scale[k])
            c |= _spread(min(max(q, 0), 1023)) << k
        codes[i] = c
    order = np.arange(n)
    tmp = np.empty(n, np.int64)
    count = np.empty(1025, np.int64)
    for shift in (0, 10, 20):
        count[:] = 0
        for i in range(n):
            count[((codes[order[i]] >> shift) & 1023) + 1] += 1
        for j in range(1024):
            count[j + 1] += count[j]
        for i in range(n):
            d = (codes[order[i]] >> shift) & 1023
            tmp[count[d]] = order[i]
            count[d] += 1
        order, tmp = tmp, order
    return order


@njit(cache=True)
def _build_boxes(points, leaf):  # pragma: no cover - compiled
    """Boxes (lo xyz, hi xyz) of every node, level by level from the leaves, and each level's
    first row (the last entry is the total)."""
    n = points.shape[0]
    sizes = [(n + leaf - 1) // leaf]
    while sizes[-1] > 1:
        sizes.append((sizes[-1] + 1) // 2)
    offsets = np.zeros(len(sizes) + 1, np.int64)
    for k in range(len(sizes)):
        offsets[k + 1] = offsets[k] + sizes[k]
    boxes = np.empty((offsets[-1], 6))
    for j in range(sizes[0]):
        for k in range(3):
            boxes[j, k] = np.inf
            boxes[j, 3 + k] = -np.inf
        for i in range(j * leaf, min((j + 1) * leaf, n)):
            for k in range(3):
                boxes[j, k] = min(boxes[j, k], points[i, k])
                boxes[j, 3 + k] = max(boxes[j, 3 + k], points[i, k])
    for lev in range(1, len(sizes)):
        below, here = offsets[lev - 1], offsets[lev]
        for j in range(sizes[lev]):
            c0 = below + 2 * j
            row = here + j
            for k in range(6):
                boxes[row, k] = boxes[c0, k]
            if 2 * j + 1 < sizes[lev - 1]:
                for k in range(3):
                    boxes[row, k] = min(boxes[row, k], boxes[c0 + 1, k])
                    boxes[row, 3 + k] = max(boxes[row, 3 + k], boxes[c0 + 1, 3 + k])
    return boxes, offsets


@njit(cache=True, inline="always")
def segment_point_distance2(ax, ay, az, ux, uy, uz, uu, px, py, pz):  # pragma: no cover - compiled
    """(squared distance from p to the segment a + t u, t)."""
    wx, wy, wz = px - ax, py - ay, pz - az
    t = 0.0
    if uu > 0.0:
        t = (wx * ux + wy * uy + wz * uz) / uu
        t = min(max(t, 0.0), 1.0)
    dx, dy, dz = wx - t * ux, wy - t * uy, wz - t * uz
    return dx * dx + dy * dy + dz * dz, t


@njit(cache=True, inline="always")
def box_segment_bound2(box, ax, ay, az, ux, uy, uz, uu, slo, shi):  # pragma: no cover - compiled
    """A lower bound of the squared distance between the box and the segment: the larger of
    the gap between the box and the segment's box, and the box's bounding sphere to the
    segment."""
    gap = 0.0
    for k in range(3):
        g = max(box[k] - shi[k], slo[k] - box[3 + k], 0.0)
        gap += g * g
    cx, cy, cz = 0.5 * (box[0] + box[3]), 0.5 * (box[1] + box[4]), 0.5 * (box[2] + box[5])
    hx, hy, hz = 0.5 * (box[3] - box[0]), 0.5 * (box[4] - box[1]), 0.5 * (box[5] - box[2])
    d2, _ = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, cx, cy, cz)
    s = np.sqrt(d2) - np.sqrt(hx * hx + hy * hy + hz * hz)
    if s > 0.0:
        s2 = s * s
        if s2 > gap:
            return s2 * (1.0 - 4.0 * _SLACK)
    return gap * (1.0 - 4.0 * _SLACK)


@njit(cache=True)
def _nearest(points, order, boxes, offsets, leaf, a, b, reach, cutoff
             ):  # pragma: no cover - compiled
    """Per capsule k: (distance |p - seg| - reach[k] if <= cutoff else inf, the point, its
    index in the input (order[tree index]) or -1, the nearest point of the segment); NaN
    points where none."""
    n = points.shape[0]
    n_caps = a.shape[0]
    levels = offsets.shape[0] - 1
    dist = np.full(n_caps, np.inf)
    index = np.full(n_caps, -1, np.int64)
    point = np.full((n_caps, 3), np.nan)
    foot = np.full((n_caps, 3), np.nan)
    stack_lev = np.empty(64 * levels + 2, np.int64)
    stack_idx = np.empty(64 * levels + 2, np.int64)
    stack_lb = np.empty(64 * levels + 2)
    slo, shi = np.empty(3), np.empty(3)
    for c in range(n_caps):
        limit = cutoff + reach[c]
        if not limit >= 0.0:
            continue
        best2 = limit * limit
        ax, ay, az = a[c, 0], a[c, 1], a[c, 2]
        ux, uy, uz = b[c, 0] - ax, b[c, 1] - ay, b[c, 2] - az
        uu = ux * ux + uy * uy + uz * uz
        for k in range(3):
            slo[k] = min(a[c, k], b[c, k])
            shi[k] = max(a[c, k], b[c, k])
        bi, bt = -1, 0.0
        top = levels - 1
        sp = 0
        stack_lev[0], stack_idx[0] = top, 0
        stack_lb[0] = box_segment_bound2(boxes[offsets[top]], ax, ay, az, ux, uy, uz, uu, slo, shi)
        sp = 1
        while sp > 0:
            sp -= 1
            lev, j, lb = stack_lev[sp], stack_idx[sp], stack_lb[sp]
            if lb > best2:
                continue
            if lev == 0:
                for i in range(j * leaf, min((j + 1) * leaf, n)):
                    d2, t = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, points[i, 0],
                                                    points[i, 1], points[i, 2])
                    if d2 < best2 or (bi < 0 and d2 <= best2):
                        best2, bi, bt = d2, i, t
                continue
            below = offsets[lev - 1]
            size_below = offsets[lev] - below
            c0 = 2 * j
            lb0 = box_segment_bound2(boxes[below + c0], ax, ay, az, ux, uy, uz, uu, slo, shi)
            if c0 + 1 < size_below:
                lb1 = box_segment_bound2(boxes[below + c0 + 1], ax, ay, az, ux, uy, uz, uu, slo,
                                         shi)
                # push the farther child first so that the nearer one is searched first
                if lb0 <= lb1:
                    if lb1 <= best2:
                        stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, c0 + 1, lb1
                        sp += 1
                    if lb0 <= best2:
                        stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, c0, lb0
                        sp += 1
                else:
                    if lb0 <= best2:
                        stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, c0, lb0
                        sp += 1
                    if lb1 <= best2:
                        stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, c0 + 1, lb1
                        sp += 1
            elif lb0 <= best2:
                stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, c0, lb0
                sp += 1
        if bi >= 0:
            dist[c] = np.sqrt(best2) - reach[c]
            index[c] = order[bi]
            point[c] = points[bi]
            foot[c, 0], foot[c, 1], foot[c, 2] = ax + bt * ux, ay + bt * uy, az + bt * uz
    return dist, point, index, foot


@njit(cache=True)
def _within(points, boxes, offsets, leaf, a, b, reach):  # pragma: no cover - compiled
    """Tree indices of the points with |p - segment a b| <= reach."""
    n = points.shape[0]
    levels = offsets.shape[0] - 1
    out = np.empty(64, np.int64)
    m = 0
    if not reach >= 0.0:
        return out[:0]
    r2 = reach * reach
    ax, ay, az = a[0], a[1], a[2]
    ux, uy, uz = b[0] - ax, b[1] - ay, b[2] - az
    uu = ux * ux + uy * uy + uz * uz
    slo, shi = np.empty(3), np.empty(3)
    for k in range(3):
        slo[k] = min(a[k], b[k])
        shi[k] = max(a[k], b[k])
    stack_lev = np.empty(64 * levels + 2, np.int64)
    stack_idx = np.empty(64 * levels + 2, np.int64)
    stack_lev[0], stack_idx[0] = levels - 1, 0
    sp = 1
    while sp > 0:
        sp -= 1
        lev, j = stack_lev[sp], stack_idx[sp]
        if box_segment_bound2(boxes[offsets[lev] + j], ax, ay, az, ux, uy, uz, uu, slo, shi) > r2:
            continue
        if lev == 0:
            for i in range(j * leaf, min((j + 1) * leaf, n)):
                d2, _ = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, points[i, 0],
                                                points[i, 1], points[i, 2])
                if d2 <= r2:
                    if m == out.shape[0]:
                        grown = np.empty(2 * m, np.int64)
                        grown[:m] = out
                        out = grown
                    out[m] = i
                    m += 1
            continue
        size_below = offsets[lev] - offsets[lev - 1]
        for c in (2 * j, 2 * j + 1):
            if c < size_below:
                stack_lev[sp], stack_idx[sp] = lev - 1, c
                sp += 1
    return out[:m]


@njit(cache=True)
def _seg3(p, a, b):  # pragma: no cover - compiled
    d2, _ = segment_point_distance2(a[0], a[1], a[2], b[0] - a[0], b[1] - a[1], b[2] - a[2],
                        (b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2 + (b[2] - a[2]) ** 2,
                        p[0], p[1], p[2])
    return np.sqrt(d2)


@njit(cache=True)
def _hull_distance(q, verts, tris, normals, offs, limit):  # pragma: no cover - compiled
    """Signed distance from q to the convex hull (local frame): inside, the largest facet-plane
    distance (minus the depth); outside, the nearest triangle. When the largest plane distance
    (a lower bound) exceeds ``limit``, that bound instead."""
    worst = -np.inf
    for f in range(tris.shape[0]):
        s = normals[f, 0] * q[0] + normals[f, 1] * q[1] + normals[f, 2] * q[2] - offs[f]
        worst = max(worst, s)
    if worst <= 0.0 or worst > limit:
        return worst
    return _nearest_triangle(q, verts, tris, normals, offs)


@njit(cache=True)
def _nearest_triangle(q, verts, tris, normals, offs):  # pragma: no cover - compiled
    """Distance from q to the nearest triangle of a hull (local frame)."""
    best = np.inf
    for f in range(tris.shape[0]):
        v0, v1, v2 = verts[tris[f, 0]], verts[tris[f, 1]], verts[tris[f, 2]]
        nx, ny, nz = normals[f, 0], normals[f, 1], normals[f, 2]
        s = nx * q[0] + ny * q[1] + nz * q[2] - offs[f]
        if abs(s) >= best:
            continue
        if nx != 0.0 or ny != 0.0 or nz != 0.0:
            # the projection inside the triangle: the plane distance
            px, py, pz = q[0] - s * nx, q[1] - s * ny, q[2] - s * nz
            inside = True
            for e in range(3):
                p0 = verts[tris[f, e]]
                p1 = verts[tris[f, (e + 1) % 3]]
                ex, ey, ez = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
                wx, wy, wz = px - p0[0], py - p0[1], pz - p0[2]
                cx = ey * wz - ez * wy
                cy = ez * wx - ex * wz
                cz = ex * wy - ey * wx
                if cx * nx + cy * ny + cz * nz < 0.0:
                    inside = False
                    break
            if inside:
                best = min(best, abs(s))
                continue
        best = min(best, _seg3(q, v0, v1), _seg3(q, v1, v2), _seg3(q, v2, v0))
    return best


@njit(cache=True)
def _facets(verts, tris):  # pragma: no cover - compiled
    """Outward unit normals and offsets of the triangles (zero for degenerate ones)."""
    m = tris.shape[0]
    normals = np.zeros((m, 3))
    offs = np.zeros(m)
    cen = np.zeros(3)
    for i in range(verts.shape[0]):
        for k in range(3):
            cen[k] += verts[i, k] / verts.shape[0]
    for f in range(m):
        v0, v1, v2 = verts[tris[f, 0]], verts[tris[f, 1]], verts[tris[f, 2]]
        e1 = v1 - v0
        e2 = v2 - v0
        n = np.array([e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2],
                      e1[0] * e2[1] - e1[1] * e2[0]])
        norm = np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
        if norm <= 1e-300:
            offs[f] = np.inf  # plane distance -inf: never the largest
            continue
        n /= norm
        d = n[0] * v0[0] + n[1] * v0[1] + n[2] * v0[2]
        if n[0] * cen[0] + n[1] * cen[1] + n[2] * cen[2] > d:
            n = -n
            d = -d
        normals[f] = n
        offs[f] = d
    return normals, offs


@njit(cache=True)
def _shape_distances(points, cand, kind, params, verts, tris, normals, offs, rot, trans,
                     limit):  # pragma: no cover - compiled
    """Exact signed distances of points[cand] to the shape placed at (rot, trans) (for hulls,
    exact where <= ``limit``, a lower bound > ``limit`` elsewhere)."""
    out = np.empty(cand.shape[0])
    q = np.empty(3)
    for j in range(cand.shape[0]):
        p = points[cand[j]]
        for k in range(3):  # q = rot^T (p - trans)
            q[k] = (rot[0, k] * (p[0] - trans[0]) + rot[1, k] * (p[1] - trans[1])
                    + rot[2, k] * (p[2] - trans[2]))
        out[j] = _local_distance(q, kind, params, verts, tris, normals, offs, limit)
    return out


@njit(cache=True)
def _local_distance(q, kind, params, verts, tris, normals, offs, limit
                    ):  # pragma: no cover - compiled
    """Signed distance of the local point q to the shape (see :func:`_shape_distances`)."""
    if kind == 0:
        return np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2) - params[0]
    if kind == 1:
        o2 = 0.0
        inner = -np.inf
        for k in range(3):
            e = abs(q[k]) - params[k]
            inner = max(inner, e)
            if e > 0.0:
                o2 += e * e
        return np.sqrt(o2) if o2 > 0.0 else inner
    if kind == 2:
        z = min(max(q[2], -params[1]), params[1])
        return np.sqrt(q[0] ** 2 + q[1] ** 2 + (q[2] - z) ** 2) - params[0]
    if kind == 3:
        dr = np.sqrt(q[0] ** 2 + q[1] ** 2) - params[0]
        dz = abs(q[2]) - params[1]
        if dr > 0.0 or dz > 0.0:
            return np.sqrt(max(dr, 0.0) ** 2 + max(dz, 0.0) ** 2)
        return max(dr, dz)
    return _hull_distance(q, verts, tris, normals, offs, limit)


@njit(cache=True)
def _clear(points, order, boxes, offsets, leaf, a, b, reach, g, budget, last_a, last_b
           ):  # pragma: no cover - compiled
    """Whether no point is within ``reach`` of the segment a b (link g's capsule), by a motion
    bound when possible: the distance from a point to a segment changes by at most the larger
    displacement of its ends, so the clearance at (a, b) is at least ``budget[g]`` minus that
    displacement since (last_a[g], last_b[g]); when that is not positive, the exact clearance
    (the tree's nearest point within :data:`_TRACK_CUTOFF`) becomes the new budget."""
    move = 0.0
    ma, mb = 0.0, 0.0
    for k in range(3):
        ma += (a[k] - last_a[g, k]) ** 2
        mb += (b[k] - last_b[g, k]) ** 2
        last_a[g, k], last_b[g, k] = a[k], b[k]
    move = np.sqrt(max(ma, mb)) * (1 + _SLACK) + 1e-12
    budget[g] -= move
    if budget[g] > 1e-9:
        return True
    dist, _, _, _ = _nearest(points, order, boxes, offsets, leaf, a.reshape(1, 3),
                             b.reshape(1, 3), np.array([reach]), _TRACK_CUTOFF)
    budget[g] = min(dist[0], _TRACK_CUTOFF) * (1 - _SLACK) - 1e-12
    return budget[g] > 1e-9


@njit(cache=True)
def _separating_facet(q, normals, offs, limit, start):  # pragma: no cover - compiled
    """(f, worst): a facet f whose plane is farther than ``limit`` from q (then so is the
    convex hull, which lies behind every facet plane), tried from ``start`` on (the last one
    found: neighbouring points share it); (-1, the largest facet-plane distance) when there is
    none."""
    m = normals.shape[0]
    worst = -np.inf
    for i in range(m):
        f = start + i
        if f >= m:
            f -= m
        s = normals[f, 0] * q[0] + normals[f, 1] * q[1] + normals[f, 2] * q[2] - offs[f]
        if s > limit:
            return f, s
        worst = max(worst, s)
    return -1, worst


@njit(cache=True)
def _link_candidates(points, order, boxes, offsets, leaf, point_radius, rots, trans, kind,
                     params, cap_a, cap_b, cap_r, vstart, verts, fstart, tris, normals, offs,
                     first, budget, last_a, last_b, surface_first
                     ):  # pragma: no cover - compiled
    """(g, tree indices, distances ``|p - shape| - point_radius`` <= 0, complete): the first
    link g >= ``first`` with a point whose ball touches its shape at (rots[g], trans[g]), and
    all such points (complete), or with ``surface_first`` the first of them whose ball crosses
    the shape's surface alone (not complete); (-1, empty, empty, True) if none. Candidates:
    the points within the link's bounding capsule grown by the point radius (with slack), then
    the exact closed-form distance.
    ``budget[g]`` is a lower bound of the capsule's clearance at its last ends (last_a[g],
    last_b[g]), updated in place: see :func:`_clear`."""
    limit = point_radius * (1 + _SLACK) + 1e-12
    q = np.empty(3)
    a = np.empty(3)
    b = np.empty(3)
    for g in range(first, rots.shape[0]):
        rot, t = rots[g], trans[g]
        for k in range(3):
            a[k] = (rot[k, 0] * cap_a[g, 0] + rot[k, 1] * cap_a[g, 1]
                    + rot[k, 2] * cap_a[g, 2] + t[k])
            b[k] = (rot[k, 0] * cap_b[g, 0] + rot[k, 1] * cap_b[g, 1]
                    + rot[k, 2] * cap_b[g, 2] + t[k])
        reach = (cap_r[g] + point_radius) * (1 + _SLACK) + 1e-12
        if _clear(points, order, boxes, offsets, leaf, a, b, reach, g, budget, last_a, last_b):
            continue
        near = _within(points, boxes, offsets, leaf, a, b, reach)
        if near.shape[0] == 0:
            continue
        vs, fs = verts[vstart[g]:vstart[g + 1]], tris[fstart[g]:fstart[g + 1]]
        ns, os = normals[fstart[g]:fstart[g + 1]], offs[fstart[g]:fstart[g + 1]]
        keep = np.empty(near.shape[0], np.int64)
        dist = np.empty(near.shape[0])
        m = 0
        witness = 0
        for j in range(near.shape[0]):
            p = points[near[j]]
            for k in range(3):  # q = rot^T (p - t)
                q[k] = (rot[0, k] * (p[0] - t[0]) + rot[1, k] * (p[1] - t[1])
                        + rot[2, k] * (p[2] - t[2]))
            if kind[g] == 4:
                witness, worst = _separating_facet(q, ns, os, limit, witness)
                if witness >= 0:
                    continue  # a facet plane farther than the limit: the hull is too
                witness = 0
                # inside: the largest facet-plane distance; else the nearest triangle
                d = (worst if worst <= 0.0 else _nearest_triangle(q, vs, fs, ns, os)
                     ) - point_radius
            else:
                d = _local_distance(q, kind[g], params[g], vs, fs, ns, os, limit) - point_radius
            if d <= 0.0:
                if surface_first and abs(d + point_radius) <= point_radius:
                    keep[0], dist[0] = near[j], d
                    return g, keep[:1], dist[:1], False
                keep[m], dist[m] = near[j], d
                m += 1
        if m:
            return g, keep[:m], dist[:m], True
    return -1, np.empty(0, np.int64), np.empty(0), True
