"""Nearest points of separated convex shapes (GJK), compiled, for the planner's narrow phase.

coal computes the same in C++ in about 2 us per pair, but a call through its Python bindings,
with the result read back, costs about 5 us: the narrow phase of one step (10 to 20 pairs in the
MotionBenchMaker scenes) was half of a planning step. Here every candidate pair of a step is done
in one compiled call.

Only what GJK does well is done here: the distance and witness points of two *separated*
shapes. A pair whose cores come within :data:`CONTACT` of each other (touching or penetrating:
the witness points no longer define a direction, and the depth needs EPA), a shape kind not
listed below, or a run that does not converge, is flagged, and the caller asks coal for that
pair. Validation never uses this module: every path is checked on coal's exact geometry.

Shapes are swept spheres around a core: a point (sphere), a segment along z (capsule), a box
(half extents), a cylinder along z (radius, half length) or a convex polytope (its vertices).
"""

from __future__ import annotations

import coal
import numpy as np
from numba import njit

#: kinds of :func:`shape_table`
POINT, BOX, SEGMENT, CYLINDER, POLYTOPE, UNSUPPORTED = 0, 1, 2, 3, 4, -1
#: cores closer than this (m) go to coal (contact or penetration)
CONTACT = 1e-5
MAX_ITERATIONS = 64
#: convergence: the duality gap |v|^2 - v.w below this fraction of |v|^2 (a relative error of
#: about half of it on the distance)
TOLERANCE = 1e-8
#: size of the scratch of :func:`nearest`
WORK = 52


def shape_table(shapes: list[coal.CollisionGeometry]) -> tuple[np.ndarray, ...]:
    """(kind (S,), radius (S,), parameters (S, 5): half extents / half length / cylinder
    radius and half length, then the vertex range start and count, vertices (V, 3), and the
    polytopes' edge graph in CSR form: ``edges[starts[v]:starts[v + 1]]`` are the neighbours of
    vertex ``v``) of coal shapes, in their own frames. A polytope without a usable edge graph
    (a vertex without neighbours) has its vertices searched one by one."""
    n = len(shapes)
    kind = np.full(n, UNSUPPORTED, dtype=np.int64)
    radius = np.zeros(n)
    params = np.zeros((n, 5))
    verts: list[np.ndarray] = []
    neighbours: list[list[int]] = []
    start = 0
    for i, s in enumerate(shapes):
        swept = float(s.getSweptSphereRadius()) if hasattr(s, "getSweptSphereRadius") else 0.0
        if swept != 0.0:
            continue
        if isinstance(s, coal.Sphere):
            kind[i], radius[i] = POINT, float(s.radius)
        elif isinstance(s, coal.Box):
            kind[i], params[i, 0:3] = BOX, np.asarray(s.halfSide, dtype=float)
        elif isinstance(s, coal.Capsule):
            kind[i], radius[i], params[i, 0] = SEGMENT, float(s.radius), float(s.halfLength)
        elif isinstance(s, coal.Cylinder):
            kind[i], params[i, 0], params[i, 1] = CYLINDER, float(s.radius), float(s.halfLength)
        elif isinstance(s, coal.ConvexBase) and s.num_points >= 1:
            pts = np.asarray(s.points(), dtype=float).reshape(-1, 3)
            kind[i], params[i, 3], params[i, 4] = POLYTOPE, start, len(pts)
            verts.append(pts)
            graph = _edge_graph(s, len(pts))
            neighbours += [[start + j for j in nb] for nb in graph] if graph is not None else \
                [[] for _ in range(len(pts))]
            start += len(pts)
    vertices = np.concatenate(verts) if verts else np.zeros((0, 3))
    starts = np.zeros(len(neighbours) + 1, dtype=np.int64)
    starts[1:] = np.cumsum([len(nb) for nb in neighbours])
    edges = np.array([j for nb in neighbours for j in nb], dtype=np.int64)
    return kind, radius, params, np.ascontiguousarray(vertices), starts, edges


def _edge_graph(shape: coal.ConvexBase, n: int) -> list[list[int]] | None:
    """Each vertex's neighbours on the hull, or None if some vertex has none."""
    try:
        graph = [[int(j) for j in shape.neighbors(v)] for v in range(n)]
    except (RuntimeError, TypeError, ValueError):  # pragma: no cover - no neighbours stored
        return None
    if n > 1 and any(not nb or any(not 0 <= j < n for j in nb) for nb in graph):
        return None
    return graph


@njit(cache=True, inline="always")
def _support(kind, params, verts, starts, edges, hint, rot, trans, dx, dy, dz, out
             ):  # pragma: no cover - compiled
    """World support point of a core in world direction d (written to ``out``); returns the
    vertex used (polytopes: found by climbing the edge graph from ``hint``, or by a search of
    every vertex without one), else -1."""
    # direction in the shape frame: R^T d
    lx = rot[0, 0] * dx + rot[1, 0] * dy + rot[2, 0] * dz
    ly = rot[0, 1] * dx + rot[1, 1] * dy + rot[2, 1] * dz
    lz = rot[0, 2] * dx + rot[1, 2] * dy + rot[2, 2] * dz
    sx = sy = sz = 0.0
    if kind == BOX:
        sx = params[0] if lx >= 0.0 else -params[0]
        sy = params[1] if ly >= 0.0 else -params[1]
        sz = params[2] if lz >= 0.0 else -params[2]
    elif kind == SEGMENT:
        sz = params[0] if lz >= 0.0 else -params[0]
    elif kind == CYLINDER:
        rxy = np.sqrt(lx * lx + ly * ly)
        if rxy > 1e-300:
            sx, sy = params[0] * lx / rxy, params[0] * ly / rxy
        sz = params[1] if lz >= 0.0 else -params[1]
    elif kind == POLYTOPE:
        first, count = int(params[3]), int(params[4])
        if starts[first + 1] > starts[first] or count == 1:
            # a linear function's local maximum on a convex polytope's edge graph is global
            v = hint if first <= hint < first + count else first
            best = verts[v, 0] * lx + verts[v, 1] * ly + verts[v, 2] * lz
            climbing = True
            while climbing:
                climbing = False
                for e in range(starts[v], starts[v + 1]):
                    k = edges[e]
                    dot = verts[k, 0] * lx + verts[k, 1] * ly + verts[k, 2] * lz
                    if dot > best:
                        best, v, climbing = dot, k, True
                        break
        else:
            v = first
            best = -np.inf
            for k in range(first, first + count):
                dot = verts[k, 0] * lx + verts[k, 1] * ly + verts[k, 2] * lz
                if dot > best:
                    best, v = dot, k
        sx, sy, sz = verts[v, 0], verts[v, 1], verts[v, 2]
        for r in range(3):
            out[r] = rot[r, 0] * sx + rot[r, 1] * sy + rot[r, 2] * sz + trans[r]
        return v
    for r in range(3):
        out[r] = rot[r, 0] * sx + rot[r, 1] * sy + rot[r, 2] * sz + trans[r]
    return -1


@njit(cache=True, inline="always")
def _closest_segment(w, lam):  # pragma: no cover - compiled
    """Closest point to the origin on segment w[0]-w[1]: barycentrics of the vertices kept in
    ``lam``; returns (number kept, their indices)."""
    ax, ay, az = w[0, 0], w[0, 1], w[0, 2]
    ex, ey, ez = w[1, 0] - ax, w[1, 1] - ay, w[1, 2] - az
    ee = ex * ex + ey * ey + ez * ez
    t = 0.0 if ee <= 0.0 else -(ax * ex + ay * ey + az * ez) / ee
    if t <= 0.0:
        lam[0] = 1.0
        return 1, 0, -1, -1
    if t >= 1.0:
        lam[0] = 1.0
        return 1, 1, -1, -1
    lam[0], lam[1] = 1.0 - t, t
    return 2, 0, 1, -1


@njit(cache=True, inline="always")
def _closest_triangle(w, i, j, k, bary):  # pragma: no cover - compiled
    """Closest point to the origin on triangle w[i] w[j] w[k] (Ericson, Real-Time Collision
    Detection, 5.1.5): barycentrics (of i, j, k) in ``bary``; returns the squared distance."""
    ax, ay, az = w[i, 0], w[i, 1], w[i, 2]
    bx, by, bz = w[j, 0], w[j, 1], w[j, 2]
    cx, cy, cz = w[k, 0], w[k, 1], w[k, 2]
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    d1 = -(abx * ax + aby * ay + abz * az)
    d2 = -(acx * ax + acy * ay + acz * az)
    u = v = 0.0
    if d1 <= 0.0 and d2 <= 0.0:
        u, v = 0.0, 0.0
    else:
        d3 = -(abx * bx + aby * by + abz * bz)
        d4 = -(acx * bx + acy * by + acz * bz)
        if d3 >= 0.0 and d4 <= d3:
            u, v = 1.0, 0.0
        else:
            vc = d1 * d4 - d3 * d2
            if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
                u, v = d1 / (d1 - d3), 0.0
            else:
                d5 = -(abx * cx + aby * cy + abz * cz)
                d6 = -(acx * cx + acy * cy + acz * cz)
                if d6 >= 0.0 and d5 <= d6:
                    u, v = 0.0, 1.0
                else:
                    vb = d5 * d2 - d1 * d6
                    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
                        u, v = 0.0, d2 / (d2 - d6)
                    else:
                        va = d3 * d6 - d5 * d4
                        if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
                            t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
                            u, v = 1.0 - t, t
                        else:
                            denom = va + vb + vc
                            u, v = vb / denom, vc / denom
    bary[0], bary[1], bary[2] = 1.0 - u - v, u, v
    px = ax + abx * u + acx * v
    py = ay + aby * u + acy * v
    pz = az + abz * u + acz * v
    return px * px + py * py + pz * pz


_FACES = np.array([[0, 1, 2, 3], [0, 1, 3, 2], [0, 2, 3, 1], [1, 2, 3, 0]], dtype=np.int64)


@njit(cache=True, inline="always")
def _reduce(w, wa, wb, n, lam, bary, best_bary, sel):  # pragma: no cover - compiled
    """Replace the simplex w[:n] by the smallest sub-simplex holding its closest point to the
    origin; returns (new n, intersecting). ``lam`` gets the barycentrics; ``bary``,
    ``best_bary`` and ``sel`` are scratch."""
    if n == 1:
        lam[0] = 1.0
        return 1, False
    if n == 2:
        m, i0, i1, _ = _closest_segment(w, lam)
        sel[0], sel[1] = i0, i1
        _move(w, wa, wb, sel, m)
        return m, False
    if n == 3:
        _closest_triangle(w, 0, 1, 2, bary)
        return _keep(w, wa, wb, bary, 0, 1, 2, lam, sel), False
    # tetrahedron: the origin inside, or the closest of the faces that can see it
    best = np.inf
    best_face = -1
    for f in range(4):
        i, j, k, o = _FACES[f, 0], _FACES[f, 1], _FACES[f, 2], _FACES[f, 3]
        abx, aby, abz = w[j, 0] - w[i, 0], w[j, 1] - w[i, 1], w[j, 2] - w[i, 2]
        acx, acy, acz = w[k, 0] - w[i, 0], w[k, 1] - w[i, 1], w[k, 2] - w[i, 2]
        nx, ny, nz = aby * acz - abz * acy, abz * acx - abx * acz, abx * acy - aby * acx
        sign_p = -(nx * w[i, 0] + ny * w[i, 1] + nz * w[i, 2])
        sign_o = nx * (w[o, 0] - w[i, 0]) + ny * (w[o, 1] - w[i, 1]) + nz * (w[o, 2] - w[i, 2])
        if sign_p * sign_o < 0.0 or sign_o == 0.0:  # the origin is beyond this face
            d = _closest_triangle(w, i, j, k, bary)
            if d < best:
                best, best_face = d, f
                best_bary[0], best_bary[1], best_bary[2] = bary[0], bary[1], bary[2]
    if best_face < 0:
        return 4, True
    f = best_face
    return _keep(w, wa, wb, best_bary, _FACES[f, 0], _FACES[f, 1], _FACES[f, 2], lam,
                 sel), False


@njit(cache=True, inline="always")
def _keep(w, wa, wb, bary, v0, v1, v2, lam, sel):  # pragma: no cover - compiled
    """Keep the vertices v0 < v1 < v2 whose barycentric is positive (moved to the front), with
    their barycentrics in ``lam``; returns their number."""
    m = 0
    for t in range(3):
        if bary[t] > 0.0:
            sel[m] = v0 if t == 0 else (v1 if t == 1 else v2)
            lam[m] = bary[t]
            m += 1
    if m == 0:  # rounding: keep the first vertex
        sel[0], lam[0], m = v0, 1.0, 1
    _move(w, wa, wb, sel, m)
    return m


@njit(cache=True, inline="always")
def _move(w, wa, wb, sel, m):  # pragma: no cover - compiled
    """w[t] = w[sel[t]] (and wa, wb) for t < m; sel is increasing, so in place is safe."""
    for t in range(m):
        s = sel[t]
        if s != t:
            for r in range(3):
                w[t, r], wa[t, r], wb[t, r] = w[s, r], wa[s, r], wb[s, r]


@njit(cache=True)
def nearest(kind_a, par_a, verts_a, starts_a, edges_a, rot_a, trans_a,
            kind_b, par_b, verts_b, starts_b, edges_b, rot_b, trans_b,
            p1, p2, guess, work, sel, bound=np.inf):  # pragma: no cover - compiled
    """GJK between the cores of two shapes: (core distance, ok); the cores' witness points in
    ``p1``, ``p2``. ``ok`` is False when the cores come within :data:`CONTACT` of each other or
    the run does not converge (the caller asks coal). ``guess``: the direction to search first
    (the pair's last ``p1 - p2``, a warm start; zero: the shapes' origins), updated. ``work``
    (:data:`WORK`,) and ``sel`` (3,) are scratch. ``bound``: stop with (inf, True) as soon as
    the distance is known to exceed it (the lower bound ``v.w / |v|`` of an iteration; the
    witness points are then not set); the default never stops early."""
    w = work[0:12].reshape(4, 3)
    wa = work[12:24].reshape(4, 3)
    wb = work[24:36].reshape(4, 3)
    lam = work[36:40]
    sa = work[40:43]
    sb = work[43:46]
    bary = work[46:49]
    best_bary = work[49:52]
    # start from the last separation of this pair, else the difference of the shapes' origins
    vx, vy, vz = guess[0], guess[1], guess[2]
    if vx * vx + vy * vy + vz * vz < 1e-24:
        vx, vy, vz = trans_a[0] - trans_b[0], trans_a[1] - trans_b[1], trans_a[2] - trans_b[2]
    if vx * vx + vy * vy + vz * vz < 1e-24:
        vx = 1.0
    ha = _support(kind_a, par_a, verts_a, starts_a, edges_a, -1, rot_a, trans_a, -vx, -vy, -vz,
                  sa)
    hb = _support(kind_b, par_b, verts_b, starts_b, edges_b, -1, rot_b, trans_b, vx, vy, vz,
                  sb)
    for r in range(3):
        w[0, r], wa[0, r], wb[0, r] = sa[r] - sb[r], sa[r], sb[r]
    lam[0] = 1.0
    n = 1
    vx, vy, vz = w[0, 0], w[0, 1], w[0, 2]
    ok = False
    for _ in range(MAX_ITERATIONS):
        vv = vx * vx + vy * vy + vz * vz
        if vv < CONTACT * CONTACT:
            return np.sqrt(vv), False
        ha = _support(kind_a, par_a, verts_a, starts_a, edges_a, ha, rot_a, trans_a, -vx, -vy,
                      -vz, sa)
        hb = _support(kind_b, par_b, verts_b, starts_b, edges_b, hb, rot_b, trans_b, vx, vy, vz,
                      sb)
        wx, wy, wz = sa[0] - sb[0], sa[1] - sb[1], sa[2] - sb[2]
        vw = vx * wx + vy * wy + vz * wz
        if vw > 0.0 and vw * vw > bound * bound * vv:
            return np.inf, True  # every point of the difference is farther than bound
        if vv - (vx * wx + vy * wy + vz * wz) <= TOLERANCE * vv:
            ok = True  # no support point is closer: v is the closest point
            break
        duplicate = False
        for t in range(n):
            if w[t, 0] == wx and w[t, 1] == wy and w[t, 2] == wz:
                duplicate = True
        if duplicate:
            ok = True
            break
        w[n, 0], w[n, 1], w[n, 2] = wx, wy, wz
        for r in range(3):
            wa[n, r], wb[n, r] = sa[r], sb[r]
        n += 1
        n, inside = _reduce(w, wa, wb, n, lam, bary, best_bary, sel)
        if inside:
            return 0.0, False
        vx = vy = vz = 0.0
        for t in range(n):
            vx += lam[t] * w[t, 0]
            vy += lam[t] * w[t, 1]
            vz += lam[t] * w[t, 2]
    for r in range(3):
        p1[r] = 0.0
        p2[r] = 0.0
        for t in range(n):
            p1[r] += lam[t] * wa[t, r]
            p2[r] += lam[t] * wb[t, r]
    dx, dy, dz = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    d = np.sqrt(dx * dx + dy * dy + dz * dz)
    if ok and d >= CONTACT:
        guess[0], guess[1], guess[2] = dx, dy, dz
        return d, True
    return d, False


def pack(tables: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One table of several :func:`shape_table` tables, rows and vertices in order: rows
    (S, 7): kind, radius, the 5 parameters (vertex ranges shifted); vertices (V, 3); graph: the
    CSR starts (V + 1) then the edges (vertex indices shifted)."""
    rows, verts, starts, edges = [], [], [0], []
    n_verts = 0
    for kind, radius, params, v, st, ed in tables:
        p = params.copy()
        p[:, 3] += n_verts
        rows.append(np.column_stack([kind.astype(float), radius, p]))
        verts.append(v)
        starts.extend((st[1:] + starts[-1]).tolist())
        edges.append(ed + n_verts)
        n_verts += len(v)
    table = np.ascontiguousarray(np.concatenate(rows)) if rows else np.zeros((0, 7))
    vertices = np.ascontiguousarray(np.concatenate(verts)) if verts else np.zeros((0, 3))
    graph = np.concatenate([np.array(starts, dtype=np.int64),
                            *[e.astype(np.int64) for e in edges]])
    return table, vertices, graph


@njit(cache=True)
def pair_distances(idx, n_env, n_robot, rot, trans, table, verts, graph, guesses, rob_joint,
                   contact):  # pragma: no cover - compiled
    """Distances and witness points of candidate pairs ``idx`` (see ``DistanceModel``): robot
    shape ``idx[0, i]`` against obstacle ``idx[1, i]`` (the first ``n_env``) or robot shape
    ``idx[1, i]``. ``table``, ``verts``, ``graph``: :func:`pack` of the robot shapes then the
    obstacles; ``rot``, ``trans``: their world poses (obstacle ``o`` at ``n_robot + o``);
    ``guesses``: the last separation of every pair (by pair index ``idx[2, i]``), updated.
    ``rob_joint``: parent joint of each robot shape.

    Returns (distance, point on the robot, point on the other, unit normal from the other to
    the robot, joint of the robot point, joint of the other (0: an obstacle), robot-robot flag,
    flags of the pairs left to coal (their distance, points and normal are for the caller to
    fill)). The normal is zero where the distance is below ``contact``."""
    n = idx.shape[1]
    dist = np.empty(n)
    p1 = np.zeros((n, 3))
    p2 = np.zeros((n, 3))
    normal = np.zeros((n, 3))
    joint = np.empty(n, np.int64)
    other_joint = np.zeros(n, np.int64)
    is_self = np.zeros(n, np.bool_)
    coal_pairs = np.zeros(n, np.bool_)
    work = np.empty(WORK)
    sel = np.empty(3, np.int64)
    n_starts = verts.shape[0] + 1
    starts = graph[:n_starts]
    edges = graph[n_starts:]
    for i in range(n):
        a = idx[0, i]
        b = idx[1, i] + (n_robot if i < n_env else 0)
        joint[i] = rob_joint[a]
        if i >= n_env:
            other_joint[i] = rob_joint[idx[1, i]]
            is_self[i] = True
        ka, kb = int(table[a, 0]), int(table[b, 0])
        if ka < 0 or kb < 0:
            coal_pairs[i] = True
            continue
        d, ok = nearest(ka, table[a, 2:], verts, starts, edges, rot[a], trans[a],
                        kb, table[b, 2:], verts, starts, edges, rot[b], trans[b], p1[i], p2[i],
                        guesses[idx[2, i]], work, sel)
        ra, rb = table[a, 1], table[b, 1]
        if not ok or d - ra - rb < CONTACT:
            coal_pairs[i] = True
            continue
        for r in range(3):
            u = (p2[i, r] - p1[i, r]) / d
            p1[i, r] += ra * u
            p2[i, r] -= rb * u
        dist[i] = d - ra - rb
        if dist[i] >= contact:
            x, y, z = p1[i, 0] - p2[i, 0], p1[i, 1] - p2[i, 1], p1[i, 2] - p2[i, 2]
            norm = np.sqrt(x * x + y * y + z * z)
            normal[i, 0], normal[i, 1], normal[i, 2] = x / norm, y / norm, z / norm
    return dist, p1, p2, normal, joint, other_joint, is_self, coal_pairs
