"""The planner's robot-to-cloud nearest points: one compiled call per cloud finds, for every robot
shape near a point cloud, the cloud point nearest to the shape and the exact distance.

Each robot shape is searched best first: the nodes of the cloud's tree
(:class:`apf3d.geometry.pointcloud.PointCloud`) and its points wait in one heap keyed by lower
bounds from the shape's bounding capsule and a 32-plane polytope (``local_dops``) around it, and
a point is refined by the compiled GJK (a ball of the point radius against the shape) only when
it is popped. :mod:`apf3d.collision.distance` splices these contacts with the solid pairs'.
"""

from __future__ import annotations

import coal
import numpy as np
from numba import njit

from apf3d.geometry import gjk
from apf3d.geometry.pointcloud import PointCloud, box_segment_bound2, segment_point_distance2
from apf3d.geometry.shapes import make_shape

#: tree levels at and below which the search tests points rather than nodes (2: buckets of
#: 4 leaves, 32 points: a point's capsule test is cheaper than two nodes' bounds)
BUCKET = 2
#: added to a node's level once its heap key includes its polytope bound
REFINED = 64


def cloud_bound(cloud: PointCloud) -> tuple[np.ndarray, float, np.ndarray]:
    """(half extents, radius, centre) of the broad-phase bound of a cloud: its points' box
    grown by the point radius (world frame: clouds are stored in the world)."""
    lo, hi = np.asarray(cloud.lower, dtype=float), np.asarray(cloud.upper, dtype=float)
    return 0.5 * (hi - lo), cloud.point_radius, 0.5 * (hi + lo)


def cloud_box(cloud: PointCloud) -> coal.CollisionGeometry:
    """A stand-in coal shape of a cloud (its box), for the tables; never queried."""
    halves = 0.5 * (np.asarray(cloud.upper) - np.asarray(cloud.lower))
    return make_shape("box", half_extents=np.maximum(halves, 1e-6))


def local_dops(shapes: tuple[coal.CollisionGeometry, ...]) -> np.ndarray:
    """(S, 32, 4) the planes of :attr:`DistanceGeometry.robot_dops`: each direction's support
    over the shape's vertices (a hull's points; a primitive's AABB corners), so the polytope
    contains the shape."""
    base = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 0], [1, 0, 1],
                     [1, 0, -1], [0, 1, 1], [0, 1, -1], [1, 1, 1], [1, 1, -1], [1, -1, 1],
                     [-1, 1, 1]], dtype=float)
    base /= np.linalg.norm(base, axis=1)[:, None]
    out = np.zeros((len(shapes), 32, 4))
    for k, shape in enumerate(shapes):
        if isinstance(shape, coal.Convex) and shape.num_points >= 1:
            pts = np.asarray(shape.points(), dtype=float).reshape(-1, 3)
        else:
            shape.computeLocalAABB()
            lo = np.asarray(shape.aabb_local.min_, dtype=float)
            hi = np.asarray(shape.aabb_local.max_, dtype=float)
            pts = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])
        axes = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)[2] \
            if len(pts) >= 3 else np.eye(3)
        dirs = np.concatenate([base, -base, axes, -axes])
        out[k, :, 0:3] = dirs
        support = (pts @ dirs.T).max(axis=0)
        out[k, :, 3] = support + 1e-9 * (1.0 + np.abs(support))  # against rounding
    return out


@njit(cache=True)
def _place_dop(local, rot, trans, out):  # pragma: no cover - compiled
    """The world planes (``out`` (D, 4)) of a robot shape's polytope ``local`` (D, 4) placed at
    (rot, trans): ``(R n) . x <= h + (R n) . t``."""
    for i in range(local.shape[0]):
        for r in range(3):
            out[i, r] = rot[r, 0] * local[i, 0] + rot[r, 1] * local[i, 1] + rot[r, 2] * local[i, 2]
        out[i, 3] = local[i, 3] + out[i, 0] * trans[0] + out[i, 1] * trans[1] + out[i, 2] * trans[2]


@njit(cache=True)
def _point_dop_gap(p, planes):  # pragma: no cover - compiled
    """The largest plane distance of ``p`` to the polytope: > 0 outside, a lower bound of the
    distance to the shape inside it (<= 0: no bound)."""
    best = -np.inf
    for i in range(planes.shape[0]):
        g = planes[i, 0] * p[0] + planes[i, 1] * p[1] + planes[i, 2] * p[2] - planes[i, 3]
        if g > best:
            best = g
    return best * (1.0 - 1e-9) - 1e-12


@njit(cache=True)
def _node_dop_gap(box, planes):  # pragma: no cover - compiled
    """A lower bound (m) of the distance between a tree node's box (lower xyz, upper xyz) and
    the polytope when > 0: the largest plane distance of the box's nearest corner."""
    cx, cy, cz = 0.5 * (box[0] + box[3]), 0.5 * (box[1] + box[4]), 0.5 * (box[2] + box[5])
    hx, hy, hz = 0.5 * (box[3] - box[0]), 0.5 * (box[4] - box[1]), 0.5 * (box[5] - box[2])
    best = -np.inf
    for i in range(planes.shape[0]):
        nx, ny, nz = planes[i, 0], planes[i, 1], planes[i, 2]
        g = (nx * cx + ny * cy + nz * cz - abs(nx) * hx - abs(ny) * hy - abs(nz) * hz
             - planes[i, 3])
        if g > best:
            best = g
    return best * (1.0 - 1e-9) - 1e-12


@njit(cache=True, inline="always")
def _capsule_bound(node, ax, ay, az, ux, uy, uz, uu, slo, shi, reach
                   ):  # pragma: no cover - compiled
    """A lower bound (m) of the signed distance between a point ball in the tree node ``node``
    and a robot shape: the node's distance to the shape's bounding capsule (segment
    ``a + t u`` grown by ``reach`` = capsule radius + point radius)."""
    return np.sqrt(box_segment_bound2(node, ax, ay, az, ux, uy, uz, uu, slo, shi)) - reach


@njit(cache=True)
def _point_to_shape(s, p, pr, rot, trans, table, verts, starts, edges, point_row, eye, q1, q2,
                    guess, work, sel, out1, out2, normal, best):  # pragma: no cover - compiled
    """The ball (centre ``p``, radius ``pr``) against robot shape ``s``: its signed distance,
    the witness points (``out1`` on the shape, ``out2`` on the ball) and the unit normal from
    ``out2`` to ``out1``. Separated cores: GJK (a fresh start, no warm start: reproducible
    whatever was asked before). Cores within gjk.CONTACT, or a run that does not converge:
    ``nan`` (the caller uses the capsule). Known to be farther than ``best``: inf (GJK stops
    at the first iteration that proves it)."""
    guess[0] = guess[1] = guess[2] = 0.0
    ra = table[s, 1]
    d, ok = gjk.nearest(int(table[s, 0]), table[s, 2:], verts, starts, edges, rot[s],
                        trans[s], gjk.POINT, point_row, verts, starts, edges, eye, p, q1, q2,
                        guess, work, sel, best + ra + pr)
    if d == np.inf:
        return np.inf
    if not ok or d - ra < gjk.CONTACT:
        return np.nan
    for r in range(3):
        u = (q2[r] - q1[r]) / d
        out1[r] = q1[r] + ra * u
        out2[r] = q2[r] - pr * u
        normal[r] = -u
    return d - ra - pr


@njit(cache=True)
def cloud_pairs(homogeneous, rob, rob_joint, idx, points, boxes, offsets, leaf, pr, rot,
                 trans, dops, table, verts, graph, cutoff):  # pragma: no cover - compiled
    """The contacts of the robot-cloud pairs ``idx`` (3, K: robot shape, cloud, pair index) of
    one cloud within ``cutoff``: (distance, robot point, cloud point, normal, joint, other
    joint (0), pair, robot-robot flag (False)) of the pairs with a hit (:func:`_cloud_nearest`),
    and whether some pair had none."""
    n_k = idx.shape[1]
    shapes = idx[0].copy()
    caps = np.empty((n_k, 7))
    for k in range(n_k):
        s = shapes[k]
        h = homogeneous[rob_joint[s]]
        for r in range(3):
            caps[k, r] = h[r, 0] * rob[s, 4] + h[r, 1] * rob[s, 5] + h[r, 2] * rob[s, 6] + h[r, 3]
            caps[k, 3 + r] = (h[r, 0] * rob[s, 7] + h[r, 1] * rob[s, 8] + h[r, 2] * rob[s, 9]
                              + h[r, 3])
        caps[k, 6] = rob[s, 10]
    dist, p1, p2, normal = _cloud_nearest(points, boxes, offsets, leaf, pr, shapes, caps, rot,
                                          trans, dops, table, verts, graph, cutoff)
    hit = np.flatnonzero(np.isfinite(dist))
    m = hit.shape[0]
    joint = np.empty(m, np.int64)
    pair = np.empty(m, np.int64)
    for i in range(m):
        joint[i] = rob_joint[shapes[hit[i]]]
        pair[i] = idx[2, hit[i]]
    return (dist[hit], p1[hit], p2[hit], normal[hit], joint, np.zeros(m, np.int64), pair,
            np.zeros(m, np.bool_), m < n_k)


@njit(cache=True, inline="always")
def _heap_push(keys, levs, idxs, size, key, lev, j):  # pragma: no cover - compiled
    """Push (key, lev, j) on the binary min-heap ``keys[:size]`` (capacity checked by the
    caller); returns the new size."""
    c = size
    while c > 0:
        parent = (c - 1) >> 1
        if keys[parent] <= key:
            break
        keys[c], levs[c], idxs[c] = keys[parent], levs[parent], idxs[parent]
        c = parent
    keys[c], levs[c], idxs[c] = key, lev, j
    return size + 1


@njit(cache=True, inline="always")
def _heap_pop(keys, levs, idxs, size):  # pragma: no cover - compiled
    """Remove the root of the min-heap ``keys[:size]`` (read by the caller first); returns the
    new size."""
    size -= 1
    key, lev, j = keys[size], levs[size], idxs[size]
    c = 0
    while True:
        child = 2 * c + 1
        if child >= size:
            break
        if child + 1 < size and keys[child + 1] < keys[child]:
            child += 1
        if keys[child] >= key:
            break
        keys[c], levs[c], idxs[c] = keys[child], levs[child], idxs[child]
        c = child
    keys[c], levs[c], idxs[c] = key, lev, j
    return size


@njit(cache=True)
def _grown(keys, levs, idxs):  # pragma: no cover - compiled
    """The heap arrays with twice the capacity (contents kept)."""
    n = keys.shape[0]
    k2, l2, i2 = np.empty(2 * n), np.empty(2 * n, np.int64), np.empty(2 * n, np.int64)
    k2[:n], l2[:n], i2[:n] = keys, levs, idxs
    return k2, l2, i2


@njit(cache=True)
def _cloud_nearest(points, boxes, offsets, leaf, pr, shapes, caps, rot, trans, dops, table,
                   verts, graph, cutoff):  # pragma: no cover - compiled
    """Per robot shape ``shapes[k]``: the cloud point whose ball is nearest to the shape, and
    its distance, when at most ``cutoff`` (m). Returns (distance (K,), inf where no point is
    within the cutoff; point on the shape (K, 3); point on the ball (K, 3); unit normal from
    the ball to the shape (K, 3)).

    Best-first branch and bound on the cloud's tree
    (:class:`~apf3d.geometry.pointcloud.PointCloud`): one min-heap holds tree nodes and single
    points keyed by a lower bound of their distance to the shape, the larger of the distance
    to the shape's bounding capsule ``caps[k]`` (world ends 0:3, 3:6, radius 6) and to its
    polytope (``dops``, :attr:`DistanceGeometry.robot_dops`); nothing whose bound exceeds the
    best exact distance so far is pushed, and the search ends when the smallest bound left
    does. A point is refined, by the exact ball-to-shape distance of GJK
    (:func:`_point_to_shape`, stopped as soon as it proves the point farther than the best),
    only when it is popped: so only the points whose bound is below the nearest distance cost
    a GJK, whatever the tree's order. A core within gjk.CONTACT of the shape or inside it
    (penetration) gets its capsule distance (a lower bound: the capsule contains the shape)
    and the normal from the point to the capsule's axis; once a penetration is found, the
    points still to visit are taken by their capsule distance (so a link deep in a cloud costs
    no GJK per point).
    """
    n = points.shape[0]
    n_k = shapes.shape[0]
    levels = offsets.shape[0] - 1
    dist = np.full(n_k, np.inf)
    p1 = np.zeros((n_k, 3))
    p2 = np.zeros((n_k, 3))
    normal = np.zeros((n_k, 3))
    n_starts = verts.shape[0] + 1
    starts, edges = graph[:n_starts], graph[n_starts:]
    work = np.empty(gjk.WORK)
    sel = np.empty(3, np.int64)
    guess, q1, q2 = np.zeros(3), np.zeros(3), np.zeros(3)
    w1, w2, wn = np.zeros(3), np.zeros(3), np.zeros(3)
    point_row = np.zeros(5)
    eye = np.eye(3)
    keys, levs, idxs = np.empty(256), np.empty(256, np.int64), np.empty(256, np.int64)
    slo, shi = np.empty(3), np.empty(3)
    planes = np.empty((dops.shape[1], 4))
    for k in range(n_k):
        s = shapes[k]
        _place_dop(dops[s], rot[s], trans[s], planes)
        reach = caps[k, 6] + pr
        best = cutoff
        found = False
        ax, ay, az = caps[k, 0], caps[k, 1], caps[k, 2]
        ux, uy, uz = caps[k, 3] - ax, caps[k, 4] - ay, caps[k, 5] - az
        uu = ux * ux + uy * uy + uz * uz
        for c in range(3):
            slo[c] = min(caps[k, c], caps[k, 3 + c])
            shi[c] = max(caps[k, c], caps[k, 3 + c])
        size = 0
        lb = _capsule_bound(boxes[offsets[levels - 1]], ax, ay, az, ux, uy, uz, uu, slo, shi,
                            reach)
        if lb <= best:
            size = _heap_push(keys, levs, idxs, size, lb, levels - 1, 0)
        while size > 0:
            lb, lev, j = keys[0], levs[0], idxs[0]
            if lb > best or (found and lb == best):
                break  # every bound left is at least this one
            size = _heap_pop(keys, levs, idxs, size)
            if lev < 0:  # a single point: refine it
                p = points[j]
                d2, t = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, p[0], p[1], p[2])
                lower = np.sqrt(d2) - reach
                if best < 0.0:  # a penetration is known: deeper ones by their capsule
                    d = np.nan
                else:
                    d = _point_to_shape(s, p, pr, rot, trans, table, verts, starts, edges,
                                        point_row, eye, q1, q2, guess, work, sel, w1, w2, wn,
                                        best)
                if np.isnan(d):  # touching or inside: the capsule's depth and axis
                    d = lower
                    fx, fy, fz = ax + t * ux - p[0], ay + t * uy - p[1], az + t * uz - p[2]
                    norm = np.sqrt(fx * fx + fy * fy + fz * fz)
                    if norm > 0.0:
                        wn[0], wn[1], wn[2] = -fx / norm, -fy / norm, -fz / norm
                    else:
                        wn[0], wn[1], wn[2] = 0.0, 0.0, 1.0
                    for r in range(3):
                        w1[r] = p[r]
                        w2[r] = p[r]
                if d < best or (not found and d <= best):
                    best = d
                    found = True
                    dist[k] = d
                    for r in range(3):
                        p1[k, r], p2[k, r], normal[k, r] = w1[r], w2[r], wn[r]
                continue
            if keys.shape[0] < size + max(leaf << BUCKET, 2):
                keys, levs, idxs = _grown(keys, levs, idxs)
            if lev < REFINED:  # keyed by its capsule bound: add the polytope's, look again
                gap = _node_dop_gap(boxes[offsets[lev] + j], planes) - pr
                if gap > lb:
                    if gap <= best:
                        size = _heap_push(keys, levs, idxs, size, gap, lev + REFINED, j)
                    continue
            else:
                lev -= REFINED
            if lev <= BUCKET:  # a bucket of leaves: its points, by their own bounds
                span = leaf << lev
                for i in range(j * span, min((j + 1) * span, n)):
                    d2, _ = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, points[i, 0],
                                                    points[i, 1], points[i, 2])
                    lower = np.sqrt(d2) - reach
                    if lower > best or (found and lower == best):
                        continue
                    gap = _point_dop_gap(points[i], planes) - pr
                    if gap > lower:  # outside the polytope: a tighter lower bound
                        if gap > best:
                            continue
                        lower = gap
                    size = _heap_push(keys, levs, idxs, size, lower, -1, i)
                continue
            below = offsets[lev - 1]
            for c in range(2 * j, min(2 * j + 2, offsets[lev] - below)):
                lb = _capsule_bound(boxes[below + c], ax, ay, az, ux, uy, uz, uu, slo, shi,
                                    reach)
                if lb <= best:
                    size = _heap_push(keys, levs, idxs, size, lb, lev - 1, c)
    return dist, p1, p2, normal
