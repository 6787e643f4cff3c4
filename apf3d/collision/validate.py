"""Independent path validation on the exact collision geometry.

This module shares no distance code with the planner: it builds its own pinocchio
``GeometryModel`` from the robot's exact collision objects (meshes as BVHs, not hulls) and the
obstacles' exact shapes, interpolates the path so that no joint moves more than ``resolution``
between two checks, and runs boolean collision checks (environment and self).

Point clouds (:class:`~apf3d.geometry.pointcloud.PointCloud`) are checked against the exact link
geometry without coal's broad phase: a point collides when its ball (``point_radius``) touches
the link. Sound for every link: the candidates are the points whose ball comes within the link's
convex shape (:attr:`~apf3d.robots.robot.Robot.distance_shapes`: the primitive itself, or the
convex hull of a mesh, which contains the mesh), found exactly by
:meth:`~apf3d.geometry.pointcloud.PointCloud.within` (closed-form distances, no point within
the stated radius missed); a primitive link collides with any candidate, a mesh link (a BVH)
with a candidate whose ball coal's sphere-vs-BVH check says touches the mesh (coal's semantics of
a mesh: its triangles, as for the primitive obstacles).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import coal
import numpy as np
import pinocchio as pin
from numba import njit

from apf3d.exceptions import DimensionMismatch, InvalidParameter
from apf3d.geometry.kinematics import Kinematics, displacement_bounds
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.paths import check_path, dense_samples, step_counts
from apf3d.geometry.pointcloud import link_table
from apf3d.geometry.shapes import bounding_capsule
from apf3d.result import Collision, Validation
from apf3d.robots.robot import LIMIT_TOLERANCE as LIMIT_TOLERANCE  # the limits' slack
from apf3d.robots.robot import Robot

#: Default maximum joint motion (rad) between two collision checks.
RESOLUTION = 0.01
#: Bounds of the resolution (rad): below, the checks never end; above, only the rows are checked
#: anyway.
MIN_RESOLUTION, MAX_RESOLUTION = 1e-6, 1e6
#: Most collision checks one :func:`validate_path` call may need (minutes of checks).
MAX_CHECKS = 10**7
#: Certification tolerance (m): between two checked configurations no point of the robot moves
#: more than this without a certificate (see :meth:`CollisionChecker.check_path`), so a path
#: that passes comes no deeper than this into an obstacle anywhere between its samples.
CERTIFY_TOLERANCE = 1e-4


@runtime_checkable
class HasObstacles(Protocol):
    """Anything with obstacles (a :class:`~apf3d.problems.scene.Scene`): what
    :func:`validate_path` checks against, without this layer importing the problems'."""

    @property
    def obstacles(self) -> Sequence[Obstacle]:
        """The obstacles."""


class CollisionChecker:
    """Exact collision checks of one robot among obstacles.

    The robot's own collision model (a pinocchio ``GeometryModel``, its self pairs among its
    collision pairs) is checked against the obstacles in a separate coal dynamic AABB tree, so
    that setting up n obstacles costs O(n log n) (a pinocchio ``GeometryModel`` costs O(n^2) per
    added object); one check is two C++ broad-phase queries (robot-world, then the robot's self
    pairs in its own AABB tree) whatever the number of obstacles.

    Args:
        robot: the robot (its ``collision_model`` is used as is).
        obstacles: the obstacles (their exact shapes; meshes as BVHs).
        self_collision: also check the robot's self-collision pairs.
    """

    def __init__(self, robot: Robot, obstacles: tuple[Obstacle, ...] | list[Obstacle],
                 self_collision: bool = True) -> None:
        self.robot = robot
        self.data = robot.model.createData()
        self.geom_model = pin.GeometryModel(robot.collision_model)
        self.geom_model.removeAllCollisionPairs()
        if self_collision:
            for a, b in robot.self_pairs:
                self.geom_model.addCollisionPair(pin.CollisionPair(a, b))
        self.geom_data = pin.GeometryData(self.geom_model)
        for request in self.geom_data.collisionRequests:
            # a cached GJK guess makes a reused checker answer differently from a fresh one
            # within ~1e-6 m of contact: every check starts from the same guess instead
            request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
        self._robot = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(
            robot.model, self.geom_model, self.geom_data)
        self._links = self._robot.getCollisionObjects()
        self.obstacles = tuple(obstacles)
        self._clouds = [o for o in self.obstacles if o.is_cloud]
        self._solid = [o for o in self.obstacles if not o.is_cloud]
        self._objects = [coal.CollisionObject(o.geometry(), _transform(o.placement))
                         for o in self._solid]
        shapes = [obj.geometry for obj in self.geom_model.geometryObjects]
        #: the mesh links' exact BVHs (None for primitives: their shape is exact)
        self._meshes = [g if isinstance(g, coal.BVHModelBase) else None for g in shapes]
        #: the links' convex shapes and bounding capsules, packed for the compiled check
        self._table = link_table(robot.distance_shapes, [
            bounding_capsule(hull) for hull in robot.distance_shapes]) if self._clouds else None
        #: per cloud, the links' capsule clearances carried between checks (clouds are static)
        self._trackers = [o.cloud.tracker(len(shapes)) for o in self._clouds]
        self._moving = [k for k, o in enumerate(self._solid) if o.is_moving]
        self._world = coal.DynamicAABBTreeCollisionManager()
        if self._objects:
            self._world.registerObjects(self._objects)
        self._world.setup()
        self._request = coal.CollisionRequest()
        self._request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
        self._margin_request = coal.CollisionRequest()
        self._margin_request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
        self._spheres = _bounding_spheres(self.geom_model)
        #: (nq, links) displacement per unit joint motion (None: the model has other joints)
        self._bounds = displacement_bounds(robot.model, self._spheres[0], self._spheres[1],
                                           self._spheres[2])
        boxes = [obj.getAABB() for obj in self._objects]
        radii = [o.cloud.point_radius for o in self._clouds]
        #: world AABBs of the solid obstacles, then of the clouds (their points' balls)
        self._boxes = (
            np.array([b.min_ for b in boxes] + [o.cloud.lower - r for o, r in
                                                zip(self._clouds, radii, strict=True)]
                     ).reshape(-1, 3),
            np.array([b.max_ for b in boxes] + [o.cloud.upper + r for o, r in
                                                zip(self._clouds, radii, strict=True)]
                     ).reshape(-1, 3))
        self._pairs = np.array([(cp.first, cp.second) for cp in self.geom_model.collisionPairs],
                               dtype=np.int64).reshape(-1, 2)
        self._kinematics = Kinematics(robot.model)
        if self._bounds is not None:  # a self pair's distance changes only by the joints
            first = self._bounds[:, self._pairs[:, 0]]
            second = self._bounds[:, self._pairs[:, 1]]
            # that are not ancestors of both
            self._pair_bounds = first * (second == 0) + second * (first == 0)
        #: configurations checked between samples by the last :meth:`check_path`
        self.certify_checks = 0

    @property
    def has_moving_obstacles(self) -> bool:
        """True when some obstacle moves."""
        return bool(self._moving)

    def set_time(self, t: float) -> None:
        """Place the moving obstacles at time ``t`` (s)."""
        for k in self._moving:
            obj = self._objects[k]
            obj.setTransform(_transform(self._solid[k].placement_at(t)))
            obj.computeAABB()
        if self._moving:
            self._world.update()

    def _place(self, q: np.ndarray) -> None:
        pin.updateGeometryPlacements(self.robot.model, self.data, self.geom_model,
                                     self.geom_data, q)
        self._robot.update(False)

    def _hits_world(self) -> bool:
        if self._clouds and self._cloud_hit() is not None:
            return True
        if not self._objects:
            return False
        callback = coal.CollisionCallBackDefault()
        callback.data.request = self._request
        self._robot.getManager().collide(self._world, callback)
        return bool(callback.data.result.isCollision())

    def _cloud_hit(self) -> tuple[int, str] | None:
        """(link index, cloud name) of the first link touching a cloud point, links in order,
        clouds in scene order (the robot placed by :meth:`_place`). One compiled call per
        cloud finds the first link with a point whose ball touches its convex shape (the
        primitive, or the mesh's hull: exact, :meth:`~apf3d.geometry.pointcloud.PointCloud.
        first_touching_link`); a mesh link then needs coal's sphere-vs-BVH check of those
        points, and the search resumes after it when none touches."""
        assert self._table is not None
        n = len(self._meshes)
        poses = np.array([m.homogeneous for m in self.geom_data.oMg]).reshape(-1, 4, 4)
        rots, trans = poses[:, :3, :3], poses[:, :3, 3]
        first = 0
        while first < n:
            found = [(cloud, *cloud.cloud.first_touching_link(self._table, rots, trans, first,
                                                              tracker, surface_first=True))
                     for cloud, tracker in zip(self._clouds, self._trackers, strict=True)]
            g = min((f[1] for f in found if f[1] >= 0), default=-1)
            if g < 0:
                return None
            for c, (cloud, link, points, dist, complete) in enumerate(found):
                if link != g:
                    continue
                if self._mesh_touches(g, cloud, points, dist, rots[g], trans[g]):
                    return g, cloud.name
                if not complete:  # one point on the surface said no: all of link g's
                    _, points, dist, _ = cloud.cloud.first_touching_link(
                        self._table, rots, trans, g, self._trackers[c])
                    if self._mesh_touches(g, cloud, points, dist, rots[g], trans[g]):
                        return g, cloud.name
            first = g + 1
        return None

    def _mesh_touches(self, g: int, cloud: Obstacle, points: np.ndarray, dist: np.ndarray,
                      rot: np.ndarray, trans: np.ndarray) -> bool:
        """Whether link g touches one of ``points`` (their balls touch its convex shape): a
        primitive does; a mesh (a BVH) when coal's sphere-vs-BVH check says so for one of
        them. The points whose centres lie nearest the convex shape's surface are tried first
        (``|dist + radius|`` ascending): a ball deep inside the shape meets no triangle of the
        mesh, so when a link is deep in a cloud the deepest points are the last to say yes
        (the answer does not depend on the order, only the number of coal calls)."""
        mesh = self._meshes[g]
        if mesh is None:
            return True
        radius = max(cloud.cloud.point_radius, 1e-12)
        ball = coal.Sphere(radius)
        link = coal.Transform3s(rot, trans)
        at = coal.Transform3s()
        request = coal.CollisionRequest()
        result = coal.CollisionResult()
        for k in np.argsort(np.abs(dist + radius), kind="stable").tolist():
            at.setTranslation(points[k])
            result.clear()
            if coal.collide(mesh, link, ball, at, request, result):
                return True
        return False

    def _hits_self(self) -> bool:
        """Self pairs, through the robot's broad-phase manager (placed by :meth:`_place`)."""
        return bool(self.geom_model.collisionPairs) and bool(
            pin.computeCollisions(self._robot, True))

    def collides(self, q: np.ndarray) -> bool:
        """True when the robot touches an obstacle or itself at ``q``."""
        self._place(q)
        return self._hits_world() or self._hits_self()

    def first_collision(self, q: np.ndarray) -> tuple[str, str, bool] | None:
        """(link, other, is_self) of the first colliding pair at ``q``, or None: links in
        collision-model order against obstacles in scene order, then the self pairs."""
        self._place(q)
        if self._hits_world():
            for g, link in enumerate(self._links):
                callback = coal.CollisionCallBackDefault()
                callback.data.request = self._request
                self._world.collide(link, callback)
                if not callback.data.result.isCollision():
                    continue
                for obs, obj in zip(self._solid, self._objects, strict=True):
                    result = coal.CollisionResult()
                    if coal.collide(link, obj, self._request, result):
                        return self.robot.link_names[g], obs.name, False
            hit = self._cloud_hit()
            if hit is not None:
                return self.robot.link_names[hit[0]], hit[1], False
        if self._hits_self():
            # the self pairs in order, to name the first colliding one (only after a hit)
            pin.computeCollisions(self.robot.model, self.data, self.geom_model, self.geom_data,
                                  q, True)
            for k, res in enumerate(self.geom_data.collisionResults):
                if res.isCollision():
                    cp = self.geom_model.collisionPairs[k]
                    names = self.robot.link_names
                    return names[cp.first], names[cp.second], True
        return None

    def check_path(self, path: np.ndarray, resolution: float = RESOLUTION,
                   t: np.ndarray | None = None, certify: bool = True) -> Validation:
        """Check ``path`` densely: at most ``resolution`` (rad) per joint between checks, then
        (static obstacles, 1-DoF joints: :attr:`certifies`) the motion between every two
        checked configurations is certified free (:meth:`_certify`), so that a collision
        between samples is found too (to :data:`CERTIFY_TOLERANCE`).

        The collision reported is the first one at a sample, else the first one between
        samples. With moving obstacles, ``t`` (s, one per row) gives the time of each row;
        between rows time is interpolated like the configuration (samples only).
        """
        checks = 0
        self.certify_checks = 0
        times = None if t is None or not self._moving else np.asarray(t, dtype=float)
        samples = []
        for step, q, frac in dense_samples(path, resolution):
            checks += 1
            if times is not None:
                t_here = times[step] if step == 0 else \
                    times[step - 1] + frac * (times[step] - times[step - 1])
                self.set_time(float(t_here))
            hit = self.first_collision(q)
            if hit is not None:
                link, other, is_self = hit
                return Validation(False, checks, Collision(step, link, other, q.copy(), is_self))
            samples.append((step, q, frac))
        if certify and self.certifies and len(samples) > 1:
            between = self._certify(_certification_nodes(samples))
            if between is not None:
                step, q, (link, other, is_self) = between
                return Validation(False, checks + self.certify_checks,
                                  Collision(step, link, other, q, is_self))
        return Validation(True, checks + self.certify_checks)

    @property
    def certifies(self) -> bool:
        """Whether :meth:`check_path` also certifies the motion between its samples: static
        obstacles and a model of 1-DoF revolute and prismatic joints."""
        return self._bounds is not None and not self._moving

    def _certify(self, samples: list[tuple[int, np.ndarray]]
                 ) -> tuple[int, np.ndarray, tuple[str, str, bool]] | None:
        """(row, configuration, pair) of a collision between two collision-free samples
        (:func:`_certification_nodes`: consecutive ones lie on one straight segment of the
        path), or None when every straight motion between them is certified free.

        Conservative advancement: a motion ``dq`` moves no point of link ``g`` by more than
        ``d_g = B[:, g] @ |dq|`` (:func:`~apf3d.geometry.kinematics.displacement_bounds`), and
        changes the distance of a self pair by at most the same sum over the joints that are
        not ancestors of both. When at both ends every link is farther than ``d_g / 2`` from
        every obstacle (a self pair: farther than its bound / 2 from each other), nothing can
        touch in between. Each sample is checked once, with the larger margin of its two
        motions; a motion that is not certified so is cut in half at a configuration checked
        exactly, recursively, until its ``d_g`` is below the tolerance.
        """
        assert self._bounds is not None
        qs = np.array([q for _, q in samples])
        dq = np.abs(np.diff(qs, axis=0))
        links = 0.5 * (dq @ self._bounds)  # (segments, links)
        pairs = 0.5 * (dq @ self._pair_bounds)  # (segments, pairs)
        pad = np.zeros((1, links.shape[1])), np.zeros((1, pairs.shape[1]))
        at_links = np.maximum(np.vstack([pad[0], links]), np.vstack([links, pad[0]]))
        at_pairs = np.maximum(np.vstack([pad[1], pairs]), np.vstack([pairs, pad[1]]))
        near = [self._near(q, at_links[i], at_pairs[i]) for i, q in enumerate(qs)]
        for i in range(len(qs) - 1):
            if near[i] or near[i + 1]:
                hit = self._uncertified(qs[i], qs[i + 1], near[i], near[i + 1])
                if hit is not None:
                    return samples[i + 1][0], hit[0], hit[1]
        return None

    def _uncertified(self, qa: np.ndarray, qb: np.ndarray, near_a: bool, near_b: bool
                     ) -> tuple[np.ndarray, tuple[str, str, bool]] | None:
        """A colliding configuration between two collision-free ones (``near_a``: whether
        ``qa`` was within the margins of a larger motion, likewise ``near_b``), or None when
        the motion is certified free (see :meth:`_certify`)."""
        stack = [(qa, qb, near_a, near_b)]
        while stack:
            a, b, check_a, check_b = stack.pop()
            dq = np.abs(b - a)
            links, pairs = 0.5 * (dq @ self._bounds), 0.5 * (dq @ self._pair_bounds)
            if float(links.max()) <= 0.5 * CERTIFY_TOLERANCE:
                continue
            near_a = check_a and self._near(a, links, pairs)
            near_b = check_b and self._near(b, links, pairs)
            if not (near_a or near_b):
                continue
            mid = 0.5 * (a + b)
            self.certify_checks += 1
            hit = self.first_collision(mid)
            if hit is not None:
                return mid, hit
            stack += [(mid, b, True, near_b), (a, mid, near_a, True)]
        return None

    def _near(self, q: np.ndarray, links: np.ndarray, pairs: np.ndarray) -> bool:
        """Whether at ``q`` some link ``g`` comes within ``links[g]`` of an obstacle, or self
        pair ``p`` within ``pairs[p]`` (coal's checks with a security margin)."""
        self._kinematics.update(q)
        lo, hi = self._boxes
        world, self_pairs = _candidates(self._kinematics.poses, self._spheres[0],
                                        self._spheres[1], self._spheres[2], links, lo, hi,
                                        self._pairs, pairs)
        request = self._margin_request
        placed = False
        solid = len(self._objects)
        for g, k in world.tolist():  # the links' bounding balls (grown) against the AABBs
            if not placed:
                self._place(q)
                placed = True
            if k >= solid:  # a cloud: the points within the margin of the link's hull
                m = self.geom_data.oMg[g]
                if self._clouds[k - solid].cloud.collides(
                        self.robot.distance_shapes[g], (m.rotation, m.translation),
                        float(links[g])):
                    return True
                continue
            request.security_margin = float(links[g])
            if coal.collide(self._links[g], self._objects[k], request, coal.CollisionResult()):
                return True
        for i in self_pairs.tolist():
            if not placed:
                self._place(q)
                placed = True
            request.security_margin = float(pairs[i])
            ga, gb = self._pairs[i]
            if coal.collide(self._links[int(ga)], self._links[int(gb)], request,
                            coal.CollisionResult()):
                return True
        return False


#: At most this many sampling steps between two configurations certified together (a longer
#: stretch needs larger margins, so more of it is bisected; a shorter one more margin checks).
CERTIFY_STRIDE = 4


def _certification_nodes(samples: list[tuple[int, np.ndarray, float]]
                         ) -> list[tuple[int, np.ndarray]]:
    """The samples :meth:`CollisionChecker._certify` starts from: the first, every row (the
    motion between two nodes stays on one straight segment of the path) and every
    :data:`CERTIFY_STRIDE`-th sample in between."""
    nodes = [(samples[0][0], samples[0][1])]
    since = 0
    for step, q, frac in samples[1:]:
        since += 1
        if frac == 1.0 or since >= CERTIFY_STRIDE:
            nodes.append((step, q))
            since = 0
    return nodes


@njit(cache=True)
def _candidates(joints, parents, centres, radii, links, lo, hi, pairs, pair_margins
                ):  # pragma: no cover - compiled
    """The (link, obstacle) pairs whose bounding ball grown by the link's margin reaches the
    obstacle's AABB, and the self pairs whose balls come within the pair's margin."""
    n = len(parents)
    world = np.empty((n, 3))
    for g in range(n):
        pose = joints[parents[g]]
        for r in range(3):
            world[g, r] = (pose[r, 0] * centres[g, 0] + pose[r, 1] * centres[g, 1]
                           + pose[r, 2] * centres[g, 2] + pose[r, 3])
    out = np.empty((n * len(lo), 2), dtype=np.int64)
    count = 0
    for g in range(n):
        reach = radii[g] + links[g]
        for k in range(len(lo)):
            d2 = 0.0
            for r in range(3):
                gap = max(lo[k, r] - world[g, r], world[g, r] - hi[k, r], 0.0)
                d2 += gap * gap
            if d2 <= reach * reach:
                out[count, 0], out[count, 1] = g, k
                count += 1
    close = np.empty(len(pairs), dtype=np.int64)
    near = 0
    for i in range(len(pairs)):
        a, b = pairs[i, 0], pairs[i, 1]
        d2 = 0.0
        for r in range(3):
            d = world[a, r] - world[b, r]
            d2 += d * d
        if np.sqrt(d2) - radii[a] - radii[b] <= pair_margins[i]:
            close[near] = i
            near += 1
    return out[:count], close[:near]


def _bounding_spheres(geom_model: pin.GeometryModel
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(parent joint, centre in the joint's frame, radius, centre in the object's frame) of
    each collision object's bounding sphere (that of its local AABB)."""
    parents, centres, local, radii = [], [], [], []
    for obj in geom_model.geometryObjects:
        shape = obj.geometry
        shape.computeLocalAABB()
        parents.append(obj.parentJoint)
        local.append(np.array(shape.aabb_center, dtype=float))
        centres.append(obj.placement.act(local[-1]))
        radii.append(float(shape.aabb_radius))
    return (np.array(parents, dtype=np.int64), np.array(centres, dtype=float).reshape(-1, 3),
            np.array(radii, dtype=float), np.array(local, dtype=float).reshape(-1, 3))


def _transform(pose: pin.SE3) -> coal.Transform3s:
    return coal.Transform3s(pose.rotation, pose.translation)


def validate_path(robot: Robot, scene: HasObstacles | Sequence[Obstacle],
                  path: np.ndarray, resolution: float = RESOLUTION,
                  self_collision: bool = True, t: np.ndarray | None = None,
                  certify: bool = True) -> Validation:
    """Check a joint path for collisions on the exact geometry.

    Args:
        robot: the robot.
        scene: a scene, or its obstacles.
        path: (N, nq) configurations (rad).
        resolution: maximum joint motion (rad) between two checks.
        self_collision: also check self-collisions.
        t: (N,) time (s) of each row; required when an obstacle moves.
        certify: also certify the motion between the checks (see
            :meth:`CollisionChecker.check_path`); False checks the samples only (faster,
            and a graze between two samples can pass).

    Returns:
        A :class:`~apf3d.result.Validation` naming the first collision (row, link, obstacle).

    Raises:
        InvalidParameter: ``path`` is not an (N, nq) array of finite numbers inside the joint
            limits (within :data:`LIMIT_TOLERANCE`), ``resolution`` is not a number in
            ``[MIN_RESOLUTION, MAX_RESOLUTION]``, or more than :data:`MAX_CHECKS` checks would be
            needed (a :class:`~apf3d.exceptions.DimensionMismatch` for a wrong shape).
    """
    path = _checked_path(robot, path)
    resolution = _checked_resolution(resolution)
    deltas = np.max(np.abs(np.diff(path, axis=0)), axis=1, initial=0.0)
    checks = 1 + float(np.sum(step_counts(deltas, resolution)))  # dense_samples
    if checks > MAX_CHECKS:
        raise InvalidParameter(f"validating this path at resolution {resolution:.3g} needs "
                               f"{checks:.3g} collision checks, more than {MAX_CHECKS:.0e}: "
                               "use a coarser resolution")
    obstacles = tuple(scene.obstacles if isinstance(scene, HasObstacles) else scene)
    if any(o.is_moving for o in obstacles):
        if t is None:
            raise InvalidParameter("the scene has moving obstacles: give the row times t")
        t = np.asarray(t, dtype=float)
        if t.shape != (len(path),) or not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
            raise DimensionMismatch(f"t must be {len(path)} non-decreasing finite times, "
                                    f"got shape {t.shape}")
    return CollisionChecker(robot, obstacles, self_collision).check_path(path, resolution, t,
                                                                         certify)


def _checked_path(robot: Robot, path: object) -> np.ndarray:
    arr = check_path(path, robot.nq)
    outside = robot.first_outside_limits(arr)
    if outside is not None:
        row, j = outside
        raise InvalidParameter(f"path row {row}: {robot.outside_limits_message(j, arr[row, j])}")
    return arr


def _checked_resolution(resolution: object) -> float:
    if isinstance(resolution, bool) or \
            not isinstance(resolution, int | float | np.integer | np.floating):
        raise InvalidParameter(f"resolution must be a number (rad), got {resolution!r}")
    try:
        value = float(resolution)
    except OverflowError:
        value = math.inf
    if not MIN_RESOLUTION <= value <= MAX_RESOLUTION:  # also NaN
        raise InvalidParameter(f"resolution must be within [{MIN_RESOLUTION:.0e}, "
                               f"{MAX_RESOLUTION:.0e}] rad, got {resolution!r}")
    return value
