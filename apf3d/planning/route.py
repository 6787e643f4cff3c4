"""Workspace routes for the hand: a voxel grid of the scene's clearance, a wavefront (Dijkstra)
cost-to-go from every voxel to a goal point, and the route down it.

The ``route`` escape (:class:`apf3d.planning.escape.Route`) feeds points of such a route one
after another to the end effector as virtual targets, so the hand is led around the obstacles
(out of a cage's opening, from under a table) instead of being pushed against them.

The grid (:class:`ClearanceGrid`) holds, at every voxel centre, the signed distance (m) to the
nearest obstacle: closed-form for spheres, boxes, cylinders and capsules; the box of its convex
hull's local bounds for a mesh (conservative); the nearest point minus the point radius for a
point cloud. Voxels closer than ``block`` to an obstacle are not passable, voxels closer than
``prefer`` cost more (a route keeps away from obstacles when it can). Everything is seeded-free
and deterministic: Dijkstra's ties are broken by voxel index.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from apf3d.geometry.obstacle import Obstacle

#: Edge (m) of a grid voxel.
VOXEL = 0.04
#: The grid spans the points it is built for, grown by this (m) on every side.
PAD = 0.4
#: Most voxels along one axis (the voxel grows when a box would need more).
MAX_CELLS = 64
#: The hand's centre keeps at least this clearance (m) on a route (except near its ends).
BLOCK = 0.04
#: Voxels with less clearance than this (m) cost more to cross.
PREFER = 0.12
#: Cost factor of a voxel at zero clearance: ``1 + WEIGHT (PREFER - c) / PREFER``.
WEIGHT = 8.0
#: Voxels within this distance (m) of a route's ends are passable whatever their clearance
#: (a goal hand position sits next to the object it grasps).
END_FREE = 0.1


@dataclass(frozen=True, eq=False)
class ClearanceGrid:
    """Signed distances (m) to the nearest obstacle at the centres of a voxel grid.

    Attributes:
        origin: world position (m) of the centre of voxel (0, 0, 0), shape (3,).
        voxel: voxel edge (m).
        clearance: (nx, ny, nz) signed distance of each voxel centre (negative inside).
    """

    origin: np.ndarray
    voxel: float
    clearance: np.ndarray

    @classmethod
    def around(cls, obstacles: Sequence[Obstacle], points: np.ndarray, pad: float = PAD,
               voxel: float = VOXEL) -> ClearanceGrid:
        """The grid of the box around ``points`` (m, (K, 3)) grown by ``pad`` (m)."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
        voxel = max(voxel, float((hi - lo).max()) / (MAX_CELLS - 1))
        shape = np.maximum(np.ceil((hi - lo) / voxel).astype(np.int64) + 1, 1)
        axes = [lo[k] + voxel * np.arange(shape[k]) for k in range(3)]
        centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return cls(lo, voxel, clearance_at(obstacles, centres).reshape(tuple(shape)))

    @property
    def shape(self) -> tuple[int, int, int]:
        """Voxels along x, y, z."""
        nx, ny, nz = self.clearance.shape
        return nx, ny, nz

    def contains(self, p: np.ndarray) -> bool:
        """Whether the world point ``p`` (m) lies within the grid's box."""
        idx = np.round((np.asarray(p, dtype=float) - self.origin) / self.voxel)
        return bool(np.all(idx >= 0) and np.all(idx < np.array(self.shape)))

    def index(self, p: np.ndarray) -> np.ndarray:
        """The voxel (3 ints) whose centre is nearest to ``p`` (m), clipped into the grid."""
        idx = np.round((np.asarray(p, dtype=float) - self.origin) / self.voxel).astype(np.int64)
        return np.clip(idx, 0, np.array(self.shape) - 1)

    def centre(self, idx: np.ndarray) -> np.ndarray:
        """World position (m) of the centres of voxels ``idx`` (..., 3)."""
        return self.origin + self.voxel * np.asarray(idx, dtype=float)

    def near(self, p: np.ndarray, radius: float) -> np.ndarray:
        """(nx, ny, nz) mask of the voxels whose centre is within ``radius`` (m) of ``p``."""
        axes = [self.origin[k] + self.voxel * np.arange(n) - p[k]
                for k, n in enumerate(self.shape)]
        d2 = (axes[0][:, None, None] ** 2 + axes[1][None, :, None] ** 2
              + axes[2][None, None, :] ** 2)
        return d2 <= radius * radius

    def cost_to_go(self, goal: np.ndarray, block: float = BLOCK, prefer: float = PREFER,
                   weight: float = WEIGHT, end_free: float = END_FREE) -> np.ndarray:
        """(nx, ny, nz) cost (m, weighted by the clearance penalty) of the cheapest route from
        each voxel to the voxel of ``goal`` (m); inf where no route exists."""
        passable = (self.clearance >= block) | self.near(goal, end_free)
        penalty = 1.0 + weight * np.clip((prefer - self.clearance) / prefer, 0.0, 1.0)
        return _wavefront(passable, penalty, self.index(goal), self.voxel)

    def route(self, cost: np.ndarray, start: np.ndarray, end_free: float = END_FREE
              ) -> np.ndarray | None:
        """The route (m, (K, 3) voxel centres, ending at the goal voxel) down ``cost`` (of
        :meth:`cost_to_go`) from the voxel of ``start`` (m), or from the cheapest reachable
        voxel within ``end_free`` of it; None when none is reachable."""
        near = self.near(start, max(end_free, self.voxel))
        here = self.index(start)
        if not np.isfinite(cost[tuple(here)]):
            masked = np.where(near & np.isfinite(cost), cost, np.inf)
            if not np.isfinite(masked.min()):
                return None
            here = np.array(np.unravel_index(int(np.argmin(masked)), cost.shape))
        chain = _descend(cost, here.astype(np.int64))
        return self.centre(chain)


def clearance_at(obstacles: Sequence[Obstacle], points: np.ndarray) -> np.ndarray:
    """Signed distance (m) of each point (m, (N, 3)) to the nearest obstacle at its static pose
    (inf without obstacles): exact for spheres, boxes, cylinders, capsules and point clouds,
    the convex hull's local bounding box for meshes (never larger than the true distance)."""
    pts = np.ascontiguousarray(points, dtype=float)
    out = np.full(len(pts), np.inf)
    solids = [o for o in obstacles if not o.is_cloud]
    if solids:
        kind, rot, trans, par = _solid_table(solids)
        _solid_distances(pts, kind, rot, trans, par, out)
    for obs in obstacles:
        if obs.is_cloud:
            from scipy.spatial import cKDTree

            dist, _ = cKDTree(np.asarray(obs.points, dtype=float)).query(pts)
            out = np.minimum(out, np.asarray(dist, dtype=float) - obs.point_radius)
    return out


#: Shape codes of :func:`_solid_distances`.
_KINDS = {"sphere": 0, "box": 1, "capsule": 2, "cylinder": 3}


def _solid_table(solids: Sequence[Obstacle]) -> tuple[np.ndarray, ...]:
    """Shape code, world rotation, translation and parameters (box: centre offset and half
    extents; others: radius, length) of each obstacle; a mesh is the box of its hull's local
    bounds."""
    n = len(solids)
    kind = np.zeros(n, dtype=np.int64)
    rot, trans, par = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 6))
    for k, obs in enumerate(solids):
        pose = obs.placement
        rot[k], trans[k] = np.asarray(pose.rotation), np.asarray(pose.translation)
        if obs.type in ("sphere", "capsule", "cylinder"):
            kind[k] = _KINDS[obs.type]
            par[k, 0], par[k, 1] = obs.radius, obs.length
        elif obs.type == "box":
            kind[k] = 1
            par[k, 3:] = obs.half_extents
        else:
            shape = obs.convex_geometry()
            shape.computeLocalAABB()
            lo, hi = np.asarray(shape.aabb_local.min_), np.asarray(shape.aabb_local.max_)
            kind[k] = 1
            par[k, :3], par[k, 3:] = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return kind, rot, trans, par


@njit(cache=True)
def _solid_distances(pts, kind, rot, trans, par, out):  # pragma: no cover - compiled
    """``out[i] = min(out[i], signed distance of point i to each solid)`` (m)."""
    for o in range(kind.shape[0]):
        for i in range(pts.shape[0]):
            dx = pts[i, 0] - trans[o, 0]
            dy = pts[i, 1] - trans[o, 1]
            dz = pts[i, 2] - trans[o, 2]
            x = rot[o, 0, 0] * dx + rot[o, 1, 0] * dy + rot[o, 2, 0] * dz
            y = rot[o, 0, 1] * dx + rot[o, 1, 1] * dy + rot[o, 2, 1] * dz
            z = rot[o, 0, 2] * dx + rot[o, 1, 2] * dy + rot[o, 2, 2] * dz
            k = kind[o]
            if k == 0:
                d = np.sqrt(x * x + y * y + z * z) - par[o, 0]
            elif k == 1:
                ax = abs(x - par[o, 0]) - par[o, 3]
                ay = abs(y - par[o, 1]) - par[o, 4]
                az = abs(z - par[o, 2]) - par[o, 5]
                ox, oy, oz = max(ax, 0.0), max(ay, 0.0), max(az, 0.0)
                d = min(max(ax, max(ay, az)), 0.0) + np.sqrt(ox * ox + oy * oy + oz * oz)
            elif k == 2:
                zc = min(max(z, -0.5 * par[o, 1]), 0.5 * par[o, 1])
                d = np.sqrt(x * x + y * y + (z - zc) ** 2) - par[o, 0]
            else:
                ar = np.sqrt(x * x + y * y) - par[o, 0]
                az = abs(z) - 0.5 * par[o, 1]
                orr, oz = max(ar, 0.0), max(az, 0.0)
                d = min(max(ar, az), 0.0) + np.sqrt(orr * orr + oz * oz)
            if d < out[i]:
                out[i] = d


def _offsets() -> tuple[np.ndarray, np.ndarray]:
    """The 26 neighbour offsets of a voxel and their lengths (in voxels)."""
    offs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                     if (i, j, k) != (0, 0, 0)], dtype=np.int64)
    return offs, np.sqrt((offs ** 2).sum(axis=1).astype(float))


_OFFS, _LENS = _offsets()


def _wavefront(passable: np.ndarray, penalty: np.ndarray, goal: np.ndarray, voxel: float
               ) -> np.ndarray:
    """Dijkstra from ``goal`` over the passable voxels (26-connected): an edge costs its length
    (m) times the mean penalty of its two voxels."""
    return _dijkstra(np.ascontiguousarray(passable), np.ascontiguousarray(penalty, dtype=float),
                     goal.astype(np.int64), float(voxel), _OFFS, _LENS)


@njit(cache=True)
def _dijkstra(passable, penalty, goal, voxel, offs, lens):  # pragma: no cover - compiled
    """Dijkstra with a binary heap of (cost, voxel key) in two arrays (lazy deletion; equal
    costs pop the smaller key first)."""
    nx, ny, nz = passable.shape
    cost = np.full((nx, ny, nz), np.inf)
    done = np.zeros((nx, ny, nz), dtype=np.bool_)
    cost[goal[0], goal[1], goal[2]] = 0.0
    hc = np.empty(4 * nx * ny * nz + 1)
    hk = np.empty(4 * nx * ny * nz + 1, dtype=np.int64)
    hc[0], hk[0] = 0.0, (goal[0] * ny + goal[1]) * nz + goal[2]
    size = 1
    while size > 0:
        c, key = hc[0], hk[0]
        size -= 1
        _sift_down(hc, hk, size, hc[size], hk[size])
        i, rest = divmod(key, ny * nz)
        j, k = divmod(rest, nz)
        if done[i, j, k]:
            continue
        done[i, j, k] = True
        for m in range(offs.shape[0]):
            a, b, d = i + offs[m, 0], j + offs[m, 1], k + offs[m, 2]
            if a < 0 or b < 0 or d < 0 or a >= nx or b >= ny or d >= nz:
                continue
            if done[a, b, d] or not passable[a, b, d]:
                continue
            nc = c + voxel * lens[m] * 0.5 * (penalty[i, j, k] + penalty[a, b, d])
            if nc < cost[a, b, d]:
                cost[a, b, d] = nc
                if size == hc.shape[0]:
                    hc = np.concatenate((hc, np.empty(size)))
                    hk = np.concatenate((hk, np.empty(size, dtype=np.int64)))
                _sift_up(hc, hk, size, nc, (a * ny + b) * nz + d)
                size += 1
    return cost


@njit(cache=True)
def _less(c1, k1, c2, k2):  # pragma: no cover - compiled
    return c1 < c2 or (c1 == c2 and k1 < k2)


@njit(cache=True)
def _sift_up(hc, hk, pos, c, key):  # pragma: no cover - compiled
    """Insert (c, key) at the free slot ``pos`` of the heap and restore the order."""
    while pos > 0:
        parent = (pos - 1) >> 1
        if not _less(c, key, hc[parent], hk[parent]):
            break
        hc[pos], hk[pos] = hc[parent], hk[parent]
        pos = parent
    hc[pos], hk[pos] = c, key


@njit(cache=True)
def _sift_down(hc, hk, size, c, key):  # pragma: no cover - compiled
    """Put (c, key) at the root of a heap of ``size`` entries and restore the order."""
    if size == 0:
        return
    pos = 0
    while True:
        child = 2 * pos + 1
        if child >= size:
            break
        if child + 1 < size and _less(hc[child + 1], hk[child + 1], hc[child], hk[child]):
            child += 1
        if not _less(hc[child], hk[child], c, key):
            break
        hc[pos], hk[pos] = hc[child], hk[child]
        pos = child
    hc[pos], hk[pos] = c, key


@njit(cache=True)
def _descend_chain(cost, start, offs):  # pragma: no cover - compiled
    nx, ny, nz = cost.shape
    out = np.empty((nx * ny * nz, 3), dtype=np.int64)
    out[0] = start
    n = 1
    i, j, k = start[0], start[1], start[2]
    while cost[i, j, k] > 0.0 and n < out.shape[0]:
        best, bi, bj, bk = cost[i, j, k], -1, -1, -1
        for m in range(offs.shape[0]):
            a, b, d = i + offs[m, 0], j + offs[m, 1], k + offs[m, 2]
            if a < 0 or b < 0 or d < 0 or a >= nx or b >= ny or d >= nz:
                continue
            if cost[a, b, d] < best:
                best, bi, bj, bk = cost[a, b, d], a, b, d
        if bi < 0:
            break
        i, j, k = bi, bj, bk
        out[n, 0], out[n, 1], out[n, 2] = i, j, k
        n += 1
    return out[:n]


def _descend(cost: np.ndarray, start: np.ndarray) -> np.ndarray:
    """The voxels (K, 3) of the steepest descent of ``cost`` from ``start`` to its zero."""
    return _descend_chain(cost, start, _OFFS)


def arc_lengths(points: np.ndarray) -> np.ndarray:
    """Cumulative length (m) along a polyline (K, 3), starting at 0."""
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def point_at(points: np.ndarray, lengths: np.ndarray, s: float) -> np.ndarray:
    """The point (m) at arc length ``s`` (m, clipped) of a polyline with :func:`arc_lengths`."""
    s = float(np.clip(s, 0.0, lengths[-1]))
    k = int(np.searchsorted(lengths, s, side="right")) - 1
    if k >= len(points) - 1:
        return points[-1].copy()
    span = lengths[k + 1] - lengths[k]
    w = 0.0 if span <= 0 else (s - lengths[k]) / span
    return points[k] + w * (points[k + 1] - points[k])
