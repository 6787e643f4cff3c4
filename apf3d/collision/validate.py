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

from apf3d.exceptions import DimensionMismatch, InvalidParameter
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
                                                              tracker))
                     for cloud, tracker in zip(self._clouds, self._trackers, strict=True)]
            g = min((f[1] for f in found if f[1] >= 0), default=-1)
            if g < 0:
                return None
            for cloud, link, points, dist in found:
                if link == g and self._mesh_touches(g, cloud, points, dist, rots[g], trans[g]):
                    return g, cloud.name
            first = g + 1
        return None

    def _mesh_touches(self, g: int, cloud: Obstacle, points: np.ndarray, dist: np.ndarray,
                      rot: np.ndarray, trans: np.ndarray) -> bool:
        """Whether link g touches one of ``points`` (their balls touch its convex shape): a
        primitive does; a mesh (a BVH) when coal's sphere-vs-BVH check says so."""
        mesh = self._meshes[g]
        if mesh is None:
            return True
        ball = coal.Sphere(max(cloud.cloud.point_radius, 1e-12))
        link = coal.Transform3s(rot, trans)
        request = coal.CollisionRequest()
        for k in np.argsort(dist, kind="stable").tolist():
            result = coal.CollisionResult()
            if coal.collide(mesh, link, ball, coal.Transform3s(np.eye(3), points[k]), request,
                            result):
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
                   t: np.ndarray | None = None) -> Validation:
        """Check ``path`` densely: at most ``resolution`` (rad) per joint between checks.

        With moving obstacles, ``t`` (s, one per row) gives the time of each row; between rows
        time is interpolated like the configuration.
        """
        checks = 0
        times = None if t is None or not self._moving else np.asarray(t, dtype=float)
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
        return Validation(True, checks)


def _transform(pose: pin.SE3) -> coal.Transform3s:
    return coal.Transform3s(pose.rotation, pose.translation)


def validate_path(robot: Robot, scene: HasObstacles | Sequence[Obstacle],
                  path: np.ndarray, resolution: float = RESOLUTION,
                  self_collision: bool = True, t: np.ndarray | None = None) -> Validation:
    """Check a joint path for collisions on the exact geometry.

    Args:
        robot: the robot.
        scene: a scene, or its obstacles.
        path: (N, nq) configurations (rad).
        resolution: maximum joint motion (rad) between two checks.
        self_collision: also check self-collisions.
        t: (N,) time (s) of each row; required when an obstacle moves.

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
    return CollisionChecker(robot, obstacles, self_collision).check_path(path, resolution, t)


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
