"""Exact checks of straight joint-space edges in one compiled call: conservative advancement.

:func:`sampled_is_free` is the reference: the straight segment ``qa -> qb`` is free when the
exact checker (:class:`~apf3d.collision.validate.CollisionChecker`: meshes, self pairs) finds no
collision at its samples ``k = 1..n`` (:func:`~apf3d.geometry.paths.segment_steps` at
``resolution``; ``qa`` itself is assumed free, it is a tree state or a path row), the
configurations :func:`apf3d.validate_path` checks. One Python call per sample.

:class:`EdgeChecker` gives the same answer with a few distance queries per edge. At a sample
``q(s)`` (``s = k / n``) the compiled kernel computes a lower bound ``d_l`` of every moving
link's distance to the obstacles and ``d_p`` of every self pair :func:`apf3d.validate_path`
checks (``robot.self_pairs``): the broad phase's bounding sphere against the obstacle's box,
then the link's capsule, and only when those are too small the compiled GJK on the link's
convex shape (a hull contains its mesh, so the hull distance bounds the mesh distance from
below; GJK's own gap is taken off) or, for point clouds,
:func:`~apf3d.collision.cloud_pairs.cloud_pairs` with the needed distance as its ceiling. No
point of link ``l`` moves more than ``V_l = sum_j R_jl |qb_j - qa_j|`` per unit of ``s``
(``R_jl``: a configuration-independent bound of the distance of link ``l``'s bounding sphere from
joint ``j``'s origin, the chain's translations in between plus the travel of the prismatic
joints; 1 per metre for a prismatic ``j``); a self pair moves apart at most by the sum over the
joints that support one link and not the other. So every sample ``k'`` with
``|k' - k| / n < min_l (d_l - margin) / V_l`` (and the pairs' terms) is free on the convex
shapes with ``margin`` to spare, hence free on the exact geometry: those samples need no check.
The kernel covers the samples by recursive halving: it bounds the middle sample of an interval
of samples against the radius the whole interval needs (so a long free edge costs a few
queries), splits off what is certified and goes on with the rest. A sample whose bound is at or
below ``margin`` (touching or penetrating on the convex shapes) is handed back to Python and
checked by the exact checker, as :func:`sampled_is_free` checks it; the first that collides ends
the check.

The answer is therefore exactly :func:`sampled_is_free`'s at the same ``resolution``: the samples
it skips are free on the exact geometry, the others are checked by the same exact checker. The
only cost of the convex shapes' conservativeness is speed (more exact checks where a hull
touches while its mesh does not). Links and self pairs that do not move on the edge are not
bounded (their clearance is that of ``qa``, assumed free), so a robot resting on a table costs
nothing. A model whose kinematics are not compiled (not a chain of 1-DoF joints) is checked by
:func:`sampled_is_free`. Static obstacles only.
"""

from __future__ import annotations

from collections.abc import Sequence

import coal
import numpy as np
import pinocchio as pin
from numba import njit

from apf3d.collision.cloud_pairs import cloud_pairs
from apf3d.collision.distance import (
    DistanceGeometry,
    DistanceQuery,
    capsule_bound,
    place_shape,
    segment_distance,
    world_points,
)
from apf3d.collision.validate import RESOLUTION, CollisionChecker
from apf3d.exceptions import InvalidParameter
from apf3d.geometry import gjk
from apf3d.geometry.kinematics import ChainArrays, displacement_bounds, forward_chain
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.paths import samples_pass, segment_point, segment_steps
from apf3d.robots.robot import Robot

#: Obstacle types whose coal shape is the solid primitive (a point strictly inside collides).
_SOLID = frozenset({"box", "sphere", "capsule", "cylinder"})
#: Kernel answers: every sample certified free; a sample surely collides.
_CERTIFIED, _COLLIDES = -1, -2
#: :func:`_radius`'s answer for a configuration that surely collides.
_SURE = -2.0
#: Depth (m) a point must have inside a primitive obstacle to count as surely colliding.
_INSIDE = 1e-6
#: Clearance (m) the convex shapes must keep for a configuration to count as free without an
#: exact check: GJK's and coal's tolerances are far below it.
MARGIN = 1e-4


def sampled_is_free(checker: CollisionChecker, qa: np.ndarray, qb: np.ndarray,
                    resolution: float = RESOLUTION, end_first: bool = True) -> bool:
    """True when the exact checker finds no collision at the samples ``k = 1..n`` of the
    segment ``qa -> qb`` (:func:`~apf3d.geometry.paths.segment_steps` at ``resolution``, rad),
    the configurations :func:`apf3d.validate_path` checks for a row ``qa`` followed by ``qb``;
    ``qa`` itself is assumed free. They are visited coarse to fine
    (:func:`~apf3d.geometry.paths.sample_order`), the end first when ``end_first`` (a sampled
    state, likely to collide), last otherwise (a path row, known to be free); the first
    collision ends the check."""
    n = segment_steps(qa, qb, resolution)
    return samples_pass(
        n, lambda ks: checker.first_collision(segment_point(qa, qb, ks[0], n)) is None,
        end_first=end_first)


class EdgeChecker:
    """Edge and state checks of one robot among static obstacles, exact and compiled.

    Args:
        robot: the robot.
        obstacles: the obstacles (static; point clouds allowed).
        margin: clearance (m) of the convex shapes below which a sample is checked exactly.
        checker: the exact checker of this robot and these obstacles to reuse (one is built
            otherwise).

    Attributes:
        exact: the :class:`~apf3d.collision.validate.CollisionChecker` of the exact checks.
        compiled: the compiled check is used (the robot's kinematics are compiled).
        edges: edges checked by :meth:`is_free` so far.
        queries: distance queries (bounded configurations) of the compiled kernel so far.
        refinements: pair distances refined past their cheap bounds (GJK or cloud queries).
        exact_checks: configurations given to the exact checker so far.

    Raises:
        InvalidParameter: a moving obstacle, or a margin that is not a positive number.
    """

    def __init__(self, robot: Robot, obstacles: Sequence[Obstacle], margin: float = MARGIN,
                 checker: CollisionChecker | None = None) -> None:
        obstacles = tuple(obstacles)
        if any(o.is_moving for o in obstacles):
            raise InvalidParameter("EdgeChecker handles static obstacles only")
        if isinstance(margin, bool) or not isinstance(margin, int | float) \
                or not np.isfinite(margin) or margin <= 0:
            raise InvalidParameter(f"margin must be a positive number (m), got {margin!r}")
        self.robot = robot
        self.obstacles = obstacles
        self.margin = float(margin)
        self.exact = checker if checker is not None else CollisionChecker(robot, obstacles)
        self.edges = self.queries = self.refinements = self.exact_checks = 0
        geometry = DistanceGeometry.build(robot, obstacles, self_influence_distance=0.0)
        query = DistanceQuery(geometry)
        self.compiled = bool(query.kinematics.compiled)
        chain = query.kinematics.chain
        obs_rows, obs_rot, obs_trans = query.placed_obstacles()
        n_s = len(geometry.robot_shapes)
        reach = _reach(chain, geometry.robot_joint, geometry.robot_rows, robot.model)
        pairs = np.array(robot.self_pairs, dtype=np.int64).reshape(-1, 2)
        self._chain = (chain.parent, chain.kind, chain.axis, chain.index, chain.placement)
        self._scratch = (np.tile(np.eye(4), (len(chain.parent), 1, 1)),
                         np.zeros((6, robot.model.nv)),
                         np.concatenate([np.zeros((n_s, 3, 3)), obs_rot]),
                         np.concatenate([np.zeros((n_s, 3)), obs_trans]),
                         np.zeros(2, dtype=np.int64))
        self._robot = (geometry.robot_joint, geometry.robot_rows, reach,
                       _exact_points(robot, geometry))
        #: GJK's warm start of every pair (its last separation): speed only, the bounds stay
        #: bounds whatever the start
        self._guesses = np.zeros((n_s * len(obstacles) + len(pairs), 3))
        self._pairs = (pairs, _pair_reach(chain.parent, geometry.robot_joint, reach, pairs))
        self._obs = (obs_rows, np.array([o.type in _SOLID and not o.is_cloud
                                         for o in obstacles], dtype=np.bool_),
                     *geometry.gjk_tables, self._guesses)
        self._clouds = _cloud_tables(obstacles, geometry)

    def is_free(self, qa: np.ndarray, qb: np.ndarray, resolution: float = RESOLUTION,
                end_first: bool = True) -> bool:
        """The answer of :func:`sampled_is_free` for the segment ``qa -> qb`` (rad) at
        ``resolution`` (rad): True when no sample ``k = 1..n`` collides (``qa`` is assumed
        free). With ``end_first`` the end is bounded first (a sampled state, likely to
        collide)."""
        self.edges += 1
        qa = np.ascontiguousarray(qa, dtype=float)
        qb = np.ascontiguousarray(qb, dtype=float)
        if not self.compiled:
            self.exact_checks += segment_steps(qa, qb, resolution)
            return sampled_is_free(self.exact, qa, qb, resolution, end_first)
        n = segment_steps(qa, qb, resolution)
        stack = np.empty((n + 2, 2), dtype=np.int64)
        top = np.zeros(1, dtype=np.int64)
        if end_first and n > 1:
            stack[0] = 1, n - 1
            stack[1] = n, n
            top[0] = 2
        else:
            stack[0] = 1, n
            top[0] = 1
        return self._run(qa, qb, n, False, stack, top)

    def state_free(self, q: np.ndarray) -> bool:
        """True when ``q`` (rad) is collision-free on the exact geometry (the answer of
        ``not exact.collides(q)``): free without an exact check when every link and self pair
        keeps ``margin`` on the convex shapes."""
        q = np.ascontiguousarray(q, dtype=float)
        if not self.compiled:
            self.exact_checks += 1
            return not self.exact.collides(q)
        stack = np.ones((1, 2), dtype=np.int64)
        return self._run(q, q, 1, True, stack, np.ones(1, dtype=np.int64))

    def _run(self, qa: np.ndarray, qb: np.ndarray, n: int, every: bool, stack: np.ndarray,
             top: np.ndarray) -> bool:
        """Resume the kernel until every sample is certified (True) or an exact check of a
        sample it hands back collides (False)."""
        counts = self._scratch[4]
        counts[:] = 0
        try:
            while True:
                k = _advance(qa, qb, n, every, stack, top, self.margin, *self._chain,
                             *self._scratch, *self._robot, *self._pairs, *self._obs,
                             *self._clouds)
                if k == _CERTIFIED:
                    return True
                if k == _COLLIDES:
                    return False
                self.exact_checks += 1
                if self.exact.collides(segment_point(qa, qb, k, n)):
                    return False
        finally:
            self.queries += int(counts[0])
            self.refinements += int(counts[1])


def _exact_points(robot: Robot, geometry: DistanceGeometry) -> np.ndarray:
    """(S,) per robot shape: its points :func:`_point_inside` tests lie on the link's exact
    geometry (a box link whose convex shape is the box itself; a hull every vertex
    of which is a vertex of the link's mesh, checked to 1e-12 m), so one strictly inside a
    primitive obstacle is a collision of the exact check."""
    out = np.zeros(len(geometry.robot_shapes), dtype=np.bool_)
    for s, (obj, shape) in enumerate(zip(robot.collision_model.geometryObjects,
                                         geometry.robot_shapes, strict=True)):
        exact = obj.geometry
        if isinstance(exact, coal.BVHModelBase) and isinstance(shape, coal.ConvexBase):
            hull = np.asarray(shape.points(), dtype=float).reshape(-1, 3)
            mesh = np.asarray(exact.vertices(), dtype=float).reshape(-1, 3)
            found = {tuple(v) for v in np.round(mesh, 12).tolist()}
            out[s] = all(tuple(v) in found for v in np.round(hull, 12).tolist())
        elif isinstance(exact, coal.Box) and isinstance(shape, coal.Box):
            out[s] = bool(np.array_equal(exact.halfSide, shape.halfSide)
                          and float(exact.getSweptSphereRadius()) == 0.0)
    return out


def _reach(chain: ChainArrays, robot_joint: np.ndarray, rows: np.ndarray, model: pin.Model
           ) -> np.ndarray:
    """(S, nj) ``R[s, j]``: how far (m) a point of robot shape ``s`` can move per radian of
    revolute joint ``j``, 1 per metre of a prismatic ``j``, 0 for the joints that do not move it
    (:func:`~apf3d.geometry.kinematics.displacement_bounds` of the shapes' bounding spheres,
    by joint instead of by coordinate; all zeros for a model the compiled check does not run)."""
    out = np.zeros((len(robot_joint), len(chain.parent)))
    bounds = displacement_bounds(model, robot_joint, rows[:, 0:3], rows[:, 3])
    if bounds is not None:
        for k in range(1, len(chain.parent)):
            out[:, k] = bounds[model.joints[k].idx_q]
    return out


def _pair_reach(parent: np.ndarray, robot_joint: np.ndarray, reach: np.ndarray,
                pairs: np.ndarray) -> np.ndarray:
    """(P, nj) the :func:`_reach` rows of the self pairs: the joints that move one shape of the
    pair and not the other (the joints that move both move them together)."""
    out = np.zeros((len(pairs), len(parent)))
    for p, (a, b) in enumerate(pairs):
        chains = []
        for s in (a, b):
            k, seen = int(robot_joint[s]), set()
            while k > 0:
                seen.add(k)
                k = int(parent[k])
            chains.append(seen)
        for j in chains[0] - chains[1]:
            out[p, j] = reach[a, j]
        for j in chains[1] - chains[0]:
            out[p, j] = reach[b, j]
    return out


def _cloud_tables(obstacles: tuple[Obstacle, ...], geometry: DistanceGeometry) -> tuple:
    """The point clouds packed for the kernel: (cloud of each obstacle (-1: none), per cloud the
    ranges of its points, boxes and level offsets and its leaf size (C, 7), point radii (C,),
    points, boxes, offsets (concatenated), the robot shapes' polytopes)."""
    cloud_of = np.full(len(obstacles), -1, dtype=np.int64)
    meta: list[tuple[int, ...]] = []
    radii: list[float] = []
    pts: list[np.ndarray] = []
    boxes: list[np.ndarray] = []
    offsets: list[np.ndarray] = []
    p0 = b0 = o0 = 0
    for o in geometry.clouds:
        cloud = obstacles[o].cloud
        points, _, node_boxes, levels, leaf = cloud.tree
        cloud_of[o] = len(meta)
        meta.append((p0, p0 + len(points), b0, b0 + len(node_boxes), o0, o0 + len(levels),
                     leaf))
        radii.append(cloud.point_radius)
        pts.append(points)
        boxes.append(node_boxes)
        offsets.append(np.asarray(levels, dtype=np.int64))
        p0, b0, o0 = p0 + len(points), b0 + len(node_boxes), o0 + len(levels)
    dops = geometry.robot_dops if geometry.robot_dops is not None else np.zeros((1, 1, 4))
    return (cloud_of, np.array(meta, dtype=np.int64).reshape(-1, 7),
            np.array(radii, dtype=float),
            np.ascontiguousarray(np.concatenate(pts)) if pts else np.zeros((0, 3)),
            np.ascontiguousarray(np.concatenate(boxes)) if boxes else np.zeros((0, 6)),
            np.concatenate(offsets) if offsets else np.zeros(0, dtype=np.int64), dops)


# ---------------------------------------------------------------------- compiled kernels
# numba, without fastmath: IEEE arithmetic in a fixed order, so results are reproducible.
@njit(cache=True)
def _advance(qa, qb, n, every, stack, top, margin, parent, kind, axis, index, placement,
             poses, jac, rot, trans, counts, rob_joint, rob, reach, on_mesh, pairs, pair_reach,
             obs, solid, table, verts, graph, guesses, cloud_of, cloud_meta, cloud_radius,
             cloud_points, cloud_boxes, cloud_offsets, dops):  # pragma: no cover - compiled
    """Certify the samples of the intervals on ``stack`` ((M, 2) first and last sample
    numbers, ``top[0]`` of them), halving: returns the number of a sample the convex shapes
    cannot clear by ``margin`` (to check exactly; the rest stays on the stack, so a call
    resumes), -1 when every sample is certified, -2 when a sample surely collides (a point of
    a link's exact geometry strictly inside a primitive obstacle). ``counts`` counts the bounded
    configurations and the refined pairs."""
    nq = qa.shape[0]
    dq = np.empty(nq)
    q = np.empty(nq)
    for i in range(nq):
        dq[i] = qb[i] - qa[i]
    while top[0] > 0:
        top[0] -= 1
        ka, kb = stack[top[0], 0], stack[top[0], 1]
        km = (ka + kb) // 2
        h = max(km - ka, kb - km)
        t = km / n
        for i in range(nq):
            q[i] = qa[i] + dq[i] * t  # segment_point's arithmetic
        forward_chain(q, parent, kind, axis, index, placement, poses, jac)
        counts[0] += 1
        r = _radius(dq, h / n, every, margin, counts, index, poses, rot, trans, rob_joint, rob,
                    reach, on_mesh, pairs, pair_reach, obs, solid, table, verts, graph,
                    guesses, cloud_of, cloud_meta, cloud_radius, cloud_points, cloud_boxes,
                    cloud_offsets, dops)
        if r == _SURE:
            return -2
        if r < 0.0:
            if km + 1 <= kb:
                stack[top[0], 0], stack[top[0], 1] = km + 1, kb
                top[0] += 1
            if ka <= km - 1:
                stack[top[0], 0], stack[top[0], 1] = ka, km - 1
                top[0] += 1
            return km
        c = h
        if r * n < h:
            c = min(h, int(np.floor(r * n * (1.0 - 1e-9))))
        if km + c + 1 <= kb:
            stack[top[0], 0], stack[top[0], 1] = km + c + 1, kb
            top[0] += 1
        if ka <= km - c - 1:
            stack[top[0], 0], stack[top[0], 1] = ka, km - c - 1
            top[0] += 1
    return -1


@njit(cache=True)
def _radius(dq, hs, every, margin, counts, index, poses, rot, trans, rob_joint, rob, reach,
            on_mesh, pairs, pair_reach, obs, solid, table, verts, graph, guesses, cloud_of,
            cloud_meta, cloud_radius, cloud_points, cloud_boxes, cloud_offsets,
            dops):  # pragma: no cover - compiled
    """At the configuration of ``poses``: a radius ``r`` (units of the edge parameter) over
    which no moving shape or self pair can close its convex clearance to ``margin``, capped
    just above ``hs`` (the radius the caller needs); -1 when some clearance is at or below
    ``margin`` (:data:`_SURE` when, on top, a point of a link's exact geometry is strictly
    inside a primitive obstacle: the exact check would find that collision). ``every``: bound
    the shapes and pairs that do not move too (a state check).

    Every pair (robot shape and obstacle, or self pair) first gets its cheap bound (bounding
    sphere against the obstacle's box, then the capsules); then, smallest radius first, only
    the pairs whose cheap radius is below the radius found so far are refined (GJK on the
    convex shapes, warm-started from the pair's last separation, or the cloud query, each
    stopped as soon as it proves that radius)."""
    n_s, n_o, nj = rob_joint.shape[0], obs.shape[0], reach.shape[1]
    n_env, n_pairs = n_s * n_o, pairs.shape[0]
    centers = world_points(poses, rob_joint, rob[:, 0:3])
    ends_a = world_points(poses, rob_joint, rob[:, 4:7])
    ends_b = world_points(poses, rob_joint, rob[:, 7:10])
    speed = np.zeros(n_s)
    for s in range(n_s):
        for j in range(1, nj):
            speed[s] += reach[s, j] * abs(dq[index[j, 0]])
    cap = hs * (1.0 + 1e-6) + 1e-15
    lower = np.empty(n_env + n_pairs)  # cheap bounds (m)
    rate = np.zeros(n_env + n_pairs)  # m per unit of the edge parameter
    key = np.full(n_env + n_pairs, np.inf)  # radius of the bound; inf: nothing to do
    for s in range(n_s):
        v = speed[s]
        if v == 0.0 and not every:
            continue
        cx, cy, cz = centers[s, 0], centers[s, 1], centers[s, 2]
        ax, ay, az = ends_a[s, 0], ends_a[s, 1], ends_a[s, 2]
        ux, uy, uz = ends_b[s, 0] - ax, ends_b[s, 1] - ay, ends_b[s, 2] - az
        uu = ux * ux + uy * uy + uz * uz
        for o in range(n_o):
            i = s * n_o + o
            dx, dy, dz = cx - obs[o, 9], cy - obs[o, 10], cz - obs[o, 11]
            ex = max(abs(obs[o, 0] * dx + obs[o, 3] * dy + obs[o, 6] * dz) - obs[o, 12], 0.0)
            ey = max(abs(obs[o, 1] * dx + obs[o, 4] * dy + obs[o, 7] * dz) - obs[o, 13], 0.0)
            ez = max(abs(obs[o, 2] * dx + obs[o, 5] * dy + obs[o, 8] * dz) - obs[o, 14], 0.0)
            lb = np.sqrt(ex * ex + ey * ey + ez * ez) - rob[s, 3] - obs[o, 15] - 1e-9
            if _bound_radius(lb, v, margin) < cap:
                lb = max(lb, capsule_bound(ax, ay, az, ux, uy, uz, uu, rob[s, 10], obs[o]))
            lower[i], rate[i], key[i] = lb, v, _bound_radius(lb, v, margin)
    for p in range(n_pairs):
        v = 0.0
        for j in range(1, nj):
            v += pair_reach[p, j] * abs(dq[index[j, 0]])
        if v == 0.0 and not every:
            continue
        a, b = pairs[p, 0], pairs[p, 1]
        dx = centers[a, 0] - centers[b, 0]
        dy = centers[a, 1] - centers[b, 1]
        dz = centers[a, 2] - centers[b, 2]
        lb = np.sqrt(dx * dx + dy * dy + dz * dz) - rob[a, 3] - rob[b, 3] - 1e-9
        if _bound_radius(lb, v, margin) < cap:
            lb = max(lb, segment_distance(ends_a[a], ends_b[a], ends_a[b], ends_b[b])
                     - rob[a, 10] - rob[b, 10])
        i = n_env + p
        lower[i], rate[i], key[i] = lb, v, _bound_radius(lb, v, margin)
    placed = False
    n_starts = verts.shape[0] + 1
    starts, edges = graph[:n_starts], graph[n_starts:]
    work = np.empty(gjk.WORK)
    sel = np.empty(3, np.int64)
    p1, p2 = np.empty(3), np.empty(3)
    best = cap
    while True:
        i = np.argmin(key)
        if not key[i] < best:
            return best
        if not placed:
            _place_shapes(poses, rob_joint, rob, rot, trans)
            placed = True
        v = rate[i]
        need = margin + v * best + 1e-12
        counts[1] += 1
        if i < n_env:
            s, o = i // n_o, i % n_o
            cl = cloud_of[o]
            if cl >= 0:
                m = cloud_meta[cl]
                idx = np.zeros((3, 1), np.int64)
                idx[0, 0] = s
                hit = cloud_pairs(poses, rob, rob_joint, idx, cloud_points[m[0]:m[1]],
                                  cloud_boxes[m[2]:m[3]], cloud_offsets[m[4]:m[5]], m[6],
                                  cloud_radius[cl], rot, trans, dops, table, verts, graph,
                                  need)[0]
                fine = hit[0] if hit.shape[0] > 0 else need
            else:
                fine = _hull_bound(s, n_s + o, need, table, verts, starts, edges, rot, trans,
                                   p1, p2, guesses[i], work, sel)
        else:
            fine = _hull_bound(pairs[i - n_env, 0], pairs[i - n_env, 1], need, table, verts,
                               starts, edges, rot, trans, p1, p2, guesses[i], work, sel)
        lb = max(lower[i], fine)
        if lb <= margin:
            if i < n_env and solid[i % n_o] and on_mesh[i // n_o] \
                    and _point_inside(i // n_o, n_s + i % n_o, table, verts, rot, trans):
                return _SURE
            return -1.0
        key[i] = np.inf
        best = min(best, _bound_radius(lb, v, margin))


@njit(cache=True)
def _bound_radius(lb, v, margin):  # pragma: no cover - compiled
    """The radius (edge parameter) a clearance bound ``lb`` (m) certifies at ``v`` m per unit:
    ``(lb - margin) / v``; a shape that does not move: inf when ``lb > margin``, else -inf
    (to refine)."""
    if v > 0.0:
        return (lb - margin) / v
    return np.inf if lb > margin else -np.inf


@njit(cache=True)
def _place_shapes(poses, rob_joint, rob, rot, trans):  # pragma: no cover - compiled
    """World rotations ``rot[s]`` and positions ``trans[s]`` of the robot shapes (written in
    place) from the joint poses."""
    for s in range(rob_joint.shape[0]):
        place_shape(poses[rob_joint[s]], rob, s, rot, trans)


@njit(cache=True)
def _hull_bound(a, b, need, table, verts, starts, edges, rot, trans, p1, p2, guess, work,
                sel):  # pragma: no cover - compiled
    """A lower bound (m) of the distance between shapes ``a`` and ``b`` of the GJK table (world
    poses ``rot``, ``trans``): ``need`` when GJK proves them farther apart than ``need``,
    ``-inf`` when it cannot tell (contact, penetration, an unsupported shape, no
    convergence). ``guess``: GJK's first direction (updated); its distance is an upper bound,
    less its relative gap."""
    ka, kb = int(table[a, 0]), int(table[b, 0])
    if ka < 0 or kb < 0:
        return -np.inf
    ra, rb = table[a, 1], table[b, 1]
    d, ok = gjk.nearest(ka, table[a, 2:], verts, starts, edges, rot[a], trans[a],
                        kb, table[b, 2:], verts, starts, edges, rot[b], trans[b], p1, p2, guess,
                        work, sel, need + ra + rb)
    if d == np.inf:
        return need
    if not ok:
        return -np.inf
    return d * (1.0 - 2.0 * gjk.TOLERANCE) - ra - rb - 1e-12


@njit(cache=True)
def _point_inside(a, b, table, verts, rot, trans):  # pragma: no cover - compiled
    """True when a point of robot shape ``a``'s exact geometry (a box's corners; a hull's
    vertices, which are vertices of the link's mesh: see :func:`_exact_points`) lies deeper
    than :data:`_INSIDE` inside obstacle ``b``, a solid primitive (rows of the GJK table, world
    poses ``rot``, ``trans``)."""
    ka, kb = int(table[a, 0]), int(table[b, 0])
    pa, pb, rb = table[a, 2:], table[b, 2:], table[b, 1]
    if ka == gjk.POLYTOPE:
        first, count = int(pa[3]), int(pa[4])
        for v in range(first, first + count):
            if _inside(verts[v, 0], verts[v, 1], verts[v, 2], rot[a], trans[a], kb, pb, rb,
                       rot[b], trans[b]):
                return True
    elif ka == gjk.BOX:
        for c in range(8):
            if _inside(pa[0] if c & 1 else -pa[0], pa[1] if c & 2 else -pa[1],
                       pa[2] if c & 4 else -pa[2], rot[a], trans[a], kb, pb, rb, rot[b],
                       trans[b]):
                return True
    return False


@njit(cache=True)
def _inside(x, y, z, rot_a, trans_a, kb, pb, rb, rot_b, trans_b):  # pragma: no cover - compiled
    """True when the point (x, y, z) of frame a (pose ``rot_a``, ``trans_a``) is deeper than
    :data:`_INSIDE` inside the primitive ``kb`` (GJK parameters ``pb``, radius ``rb``) at pose
    b."""
    wx = rot_a[0, 0] * x + rot_a[0, 1] * y + rot_a[0, 2] * z + trans_a[0] - trans_b[0]
    wy = rot_a[1, 0] * x + rot_a[1, 1] * y + rot_a[1, 2] * z + trans_a[1] - trans_b[1]
    wz = rot_a[2, 0] * x + rot_a[2, 1] * y + rot_a[2, 2] * z + trans_a[2] - trans_b[2]
    lx = rot_b[0, 0] * wx + rot_b[1, 0] * wy + rot_b[2, 0] * wz
    ly = rot_b[0, 1] * wx + rot_b[1, 1] * wy + rot_b[2, 1] * wz
    lz = rot_b[0, 2] * wx + rot_b[1, 2] * wy + rot_b[2, 2] * wz
    depth = _INSIDE
    if kb == gjk.BOX:
        return (abs(lx) < pb[0] - depth and abs(ly) < pb[1] - depth
                and abs(lz) < pb[2] - depth)
    if kb == gjk.POINT:
        return lx * lx + ly * ly + lz * lz < (rb - depth) ** 2 and rb > depth
    if kb == gjk.SEGMENT:
        cz = min(max(lz, -pb[0]), pb[0])
        return lx * lx + ly * ly + (lz - cz) ** 2 < (rb - depth) ** 2 and rb > depth
    if kb == gjk.CYLINDER:
        return (abs(lz) < pb[1] - depth and pb[0] > depth
                and lx * lx + ly * ly < (pb[0] - depth) ** 2)
    return False
