"""The planner's robot-to-cloud nearest points: one compiled call per cloud finds, for every robot
shape near a point cloud, the cloud point nearest to the shape and the exact distance.

Each robot shape is pruned by its bounding capsule and a 32-plane polytope (``local_dops``) around
it against the nodes of the cloud's tree (:class:`apf3d.geometry.pointcloud.PointCloud`), and
the candidate points are refined by the compiled GJK (a ball of the point radius against the
shape). :mod:`apf3d.collision.distance` splices these contacts with the solid pairs'.
"""

from __future__ import annotations

import coal
import numpy as np
from numba import njit

from apf3d.geometry import gjk
from apf3d.geometry.pointcloud import PointCloud, box_segment_bound2, segment_point_distance2
from apf3d.geometry.shapes import make_shape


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


@njit(cache=True)
def _node_bound(node, ax, ay, az, ux, uy, uz, uu, slo, shi, reach, planes, pr
                ):  # pragma: no cover - compiled
    """A lower bound (m) of the signed distance between a point ball in the tree node ``node``
    and a robot shape: the larger of the node's distance to the shape's capsule (segment
    ``a + t u`` grown by ``reach`` = capsule radius + point radius) and, when positive, to
    its polytope (``planes``) minus the point radius."""
    cap = np.sqrt(box_segment_bound2(node, ax, ay, az, ux, uy, uz, uu, slo, shi)) - reach
    gap = _node_dop_gap(node, planes)
    if gap > 0.0 and gap - pr > cap:
        return gap - pr
    return cap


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
                                          trans, dops, table, verts, graph,
                                          np.full(n_k, cutoff))
    hit = np.flatnonzero(np.isfinite(dist))
    m = hit.shape[0]
    joint = np.empty(m, np.int64)
    pair = np.empty(m, np.int64)
    for i in range(m):
        joint[i] = rob_joint[shapes[hit[i]]]
        pair[i] = idx[2, hit[i]]
    return (dist[hit], p1[hit], p2[hit], normal[hit], joint, np.zeros(m, np.int64), pair,
            np.zeros(m, np.bool_), m < n_k)


@njit(cache=True)
def _cloud_nearest(points, boxes, offsets, leaf, pr, shapes, caps, rot, trans, dops, table,
                   verts, graph, ceiling):  # pragma: no cover - compiled
    """Per robot shape ``shapes[k]``: the cloud point whose ball is nearest to the shape among
    the points whose capsule distance is at most ``ceiling[k]`` (m), and min(its distance,
    ``ceiling[k]``): a lower bound of the shape's distance to the cloud, exact when the
    nearest point's capsule distance is within the ceiling. Returns (distance (K,), inf where
    no point is under the ceiling; point on the shape (K, 3); point on the ball (K, 3); unit
    normal from the ball to the shape (K, 3)).

    Branch and bound on the cloud's tree (:class:`~apf3d.geometry.pointcloud.PointCloud`)
    with the shape's bounding capsule ``caps[k]`` (world ends 0:3, 3:6, radius 6) as the bound:
    a node is pruned when its box is farther from the capsule, or from the shape's polytope
    (``dops``, :attr:`DistanceGeometry.robot_dops`), than the best exact distance so far; a
    point is refined only when its capsule distance and its polytope bound are both below the
    best; the refinement is the exact ball-to-shape
    distance by GJK (:func:`_point_to_shape`, stopped as soon as it proves a point farther
    than the best). A core within gjk.CONTACT of the shape or inside it (penetration) gets its
    capsule distance (a lower bound: the capsule contains the shape) and the normal from the
    point to the capsule's axis; once a penetration is found, the points still to visit are
    taken by their capsule distance (so a link deep in a cloud costs no GJK per point).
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
    stack_lev = np.empty(64 * levels + 2, np.int64)
    stack_idx = np.empty(64 * levels + 2, np.int64)
    stack_lb = np.empty(64 * levels + 2)
    slo, shi = np.empty(3), np.empty(3)
    planes = np.empty((dops.shape[1], 4))
    for k in range(n_k):
        s = shapes[k]
        _place_dop(dops[s], rot[s], trans[s], planes)
        reach = caps[k, 6] + pr
        best = ceiling[k]
        found = False
        ax, ay, az = caps[k, 0], caps[k, 1], caps[k, 2]
        ux, uy, uz = caps[k, 3] - ax, caps[k, 4] - ay, caps[k, 5] - az
        uu = ux * ux + uy * uy + uz * uz
        for c in range(3):
            slo[c] = min(caps[k, c], caps[k, 3 + c])
            shi[c] = max(caps[k, c], caps[k, 3 + c])
        stack_lev[0], stack_idx[0] = levels - 1, 0
        stack_lb[0] = _node_bound(boxes[offsets[levels - 1]], ax, ay, az, ux, uy, uz, uu, slo,
                                  shi, reach, planes, pr)
        sp = 1
        while sp > 0:
            sp -= 1
            lev, j = stack_lev[sp], stack_idx[sp]
            if stack_lb[sp] > best:
                continue
            if lev == 0:
                for i in range(j * leaf, min((j + 1) * leaf, n)):
                    d2, t = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, points[i, 0],
                                                    points[i, 1], points[i, 2])
                    lower = np.sqrt(d2) - reach
                    if lower > best or (found and lower == best):
                        continue
                    p = points[i]
                    gap = _point_dop_gap(p, planes)
                    if gap > 0.0 and gap - pr > best:  # outside the box: a lower bound
                        continue
                    if best < 0.0:  # a penetration is known: deeper ones by their capsule
                        d = np.nan
                    else:
                        d = _point_to_shape(s, p, pr, rot, trans, table, verts, starts, edges,
                                            point_row, eye, q1, q2, guess, work, sel, w1, w2,
                                            wn, best)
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
            below = offsets[lev - 1]
            c0 = 2 * j
            lb0 = _node_bound(boxes[below + c0], ax, ay, az, ux, uy, uz, uu, slo, shi, reach,
                              planes, pr)
            if c0 + 1 < offsets[lev] - below:
                lb1 = _node_bound(boxes[below + c0 + 1], ax, ay, az, ux, uy, uz, uu, slo, shi,
                                  reach, planes, pr)
                # the farther child first on the stack, so that the nearer is searched first
                far, near, lb_far, lb_near = (c0 + 1, c0, lb1, lb0) if lb0 <= lb1 else \
                    (c0, c0 + 1, lb0, lb1)
                if lb_far <= best:
                    stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, far, lb_far
                    sp += 1
                if lb_near <= best:
                    stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, near, lb_near
                    sp += 1
            elif lb0 <= best:
                stack_lev[sp], stack_idx[sp], stack_lb[sp] = lev - 1, c0, lb0
                sp += 1
    return dist, p1, p2, normal
