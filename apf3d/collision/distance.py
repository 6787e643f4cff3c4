"""Robot-obstacle and self distances of one planning step (the planner's only use of coal).

The robot shapes (convex hulls or primitives; for the paper's control-point mode, one
zero-radius sphere per control point) and the obstacles are plain coal shapes with reusable
``coal.Transform3s``; nothing goes into a pinocchio ``GeometryModel``, whose construction costs
O(n^2) per added object and made scenes with thousands of obstacles take minutes to set up.

:class:`DistanceGeometry` is the part built once (shapes, bounds, pair tables; shareable),
:class:`DistanceQuery` the per-step state on it (poses, warm starts, coal's transforms and
functors), :class:`DistanceModel` a query on a geometry of its own.

One step is one compiled kinematics pass, one compiled broad phase and one compiled narrow
phase, with coal only for the pairs the compiled one leaves:

1. :meth:`DistanceQuery.update`: joint poses and joint Jacobians
   (:class:`~apf3d.geometry.kinematics.Kinematics`: compiled for chains of 1-DoF joints,
   pinocchio for any other model);
2. the broad phase (:meth:`DistanceQuery.broad_phase`, compiled with numba): every robot
   shape's bounding sphere against every obstacle's oriented box grown by a radius; a pair that
   passes is refined with a capsule around the link against the obstacle's bounding sphere (the
   larger of two lower bounds is one too); only pairs whose bound is inside the influence
   distance go on, and the smallest bound of the others is the clearance's lower bound;
3. the nearest points of the pairs left (:meth:`DistanceQuery.narrow_phase`): separated pairs
   through the compiled GJK of :mod:`apf3d.geometry.gjk` (warm-started from each pair's last
   separation), pairs in contact or penetrating, unsupported shapes and unconverged runs
   through coal (EPA for the depth).

Point clouds (``pointcloud`` obstacles, :class:`~apf3d.geometry.pointcloud.PointCloud`) never go
to coal or the pair GJK. Their broad-phase bound is the cloud's box grown by the point radius;
each robot shape that passes gets, in one compiled call
(:func:`~apf3d.collision.cloud_pairs.cloud_pairs`), the cloud point
whose ball is nearest to its convex shape, when within the influence distance: a best-first
branch-and-bound on the cloud's tree (one heap of nodes and points) whose lower bounds are the
larger of the distance to the shape's bounding capsule and to a 32-plane polytope around the
shape (the cube's 26 directions and the shape's 3 principal axes,
:attr:`DistanceGeometry.robot_dops`); a point is refined by GJK only when it is popped, i.e.
when its bounds are below every other bound left (the ball's centre against the hull, stopped
as soon as a lower bound exceeds the best; no warm start, so the result does not depend on
earlier queries). Tolerance, the planner's clearance against the exact ball-to-link distance:

* separated pairs (the point's centre farther than ``gjk.CONTACT`` = 10 um from the shape): the
  exact distance from the ball to the link's convex shape, to GJK's tolerance (measured: at most
  2e-16 m off the closed-form distance on 400 Panda link-cloud pairs; tested to 1e-9 m). For a
  non-convex link mesh (the UR5's) the hull contains the mesh: the planner's distance is then
  at most the distance to the mesh (conservative by the hull's excess);
* touching or penetrating pairs: a lower bound, the point's depth in the bounding capsule
  (never shallower than the exact depth), with the normal from the point to the capsule's axis;
* links with no point within the influence distance: no contact; the lower bound of
  :attr:`Contacts.lower_bound` is the influence distance.

Gradients: for a pair (robot point ``p`` on joint ``j``, obstacle point ``o``) at distance ``D``,
``dD/dq = n^T J_p`` with ``n`` the unit vector from ``o`` to ``p`` and ``J_p`` the point Jacobian.
:func:`point_rows` evaluates ``v^T J_p`` for many points at once from the world-frame joint
Jacobians (pinocchio's ``data.J``): column ``k`` of ``J_p`` is ``v_k + w_k x p`` for the joints
that support ``j``, so ``v^T J_p = v^T Jv + (p x v)^T Jw`` on those columns.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin
from numba import njit

from apf3d.collision.cloud_pairs import cloud_bound, cloud_box, cloud_pairs, local_dops
from apf3d.exceptions import InvalidParameter
from apf3d.geometry import gjk
from apf3d.geometry.kinematics import Kinematics, forward_chain
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.shapes import aabb_center as _aabb_center
from apf3d.geometry.shapes import bounding_capsule as _bounding_capsule
from apf3d.geometry.shapes import bounding_radius as _bounding_radius
from apf3d.geometry.shapes import make_shape
from apf3d.options import CONTROL_POINT_MODES
from apf3d.robots.robot import Robot


def _settle_coal() -> None:
    """One distance and one collision query between every pair of coal primitives, at import.

    Measured (coal 3.0.3): the first box-box distance query in a process changes the results of
    later box-box queries by up to ~2e-11 m (a one-time switch: after it, every process agrees
    whatever it computes). Before this, a process that had planned one scene could find another
    path (~1e-13 rad apart) for the next one than a fresh process did. Making the switch here,
    before apf3d computes anything, gives every process the same state.
    """
    shapes = [make_shape("sphere", radius=0.05), make_shape("box", half_extents=[0.05] * 3),
              make_shape("capsule", radius=0.05, length=0.1),
              make_shape("cylinder", radius=0.05, length=0.1)]
    near = coal.Transform3s(np.eye(3), np.array([0.3, 0.01, 0.02]))
    for a in shapes:
        for b in shapes:
            coal.distance(a, coal.Transform3s(), b, near, coal.DistanceRequest(),
                          coal.DistanceResult())
            coal.collide(a, coal.Transform3s(), b, near, coal.CollisionRequest(),
                         coal.CollisionResult())


_settle_coal()

class Contacts(NamedTuple):
    """Nearest points of the pairs inside the influence distance at one configuration.

    Attributes:
        distance: signed distances (m), shape (P,); negative inside (penetration).
        point: witness points on the robot (world, m), shape (P, 3).
        other: witness points on the obstacle or the other link (world, m), shape (P, 3).
        normal: unit vectors from ``other`` to ``point`` (the gradient of the distance with respect
            to ``point``), shape (P, 3).
        joint: parent joint of ``point``, shape (P,).
        other_joint: parent joint of ``other`` (0 for obstacles), shape (P,).
        pair: index of the pair in the distance model, shape (P,): robot shape ``s`` and
            obstacle ``o`` are pair ``s * n_obstacles + o``; robot-robot pair ``k`` (of
            ``robot.self_pairs``) follows them as ``n_shapes * n_obstacles + k``.
        is_self: True for robot-robot pairs, shape (P,).
        lower_bound: a lower bound (m) of the distance of every robot-obstacle pair that was not
            computed (inf if none); the true clearance is ``min(distance, lower_bound)``.
    """

    distance: np.ndarray
    point: np.ndarray
    other: np.ndarray
    normal: np.ndarray
    joint: np.ndarray
    other_joint: np.ndarray
    pair: np.ndarray
    is_self: np.ndarray
    lower_bound: float

    @property
    def clearance(self) -> float:
        """Minimum robot-obstacle distance (m): exact when inside the influence distance."""
        env = self.distance[~self.is_self]
        return float(min(env.min(), self.lower_bound)) if env.size else self.lower_bound


class BroadPhase(NamedTuple):
    """The candidate pairs of one configuration (:meth:`DistanceQuery.broad_phase`).

    Attributes:
        pairs: (3, K) robot shape ``pairs[0, i]``; obstacle ``pairs[1, i]`` for the first
            ``n_env`` pairs and robot shape ``pairs[1, i]`` after them; the pair index
            ``pairs[2, i]`` (see :attr:`Contacts.pair`).
        n_env: number of robot-obstacle pairs (they come first).
        lower_bound: smallest lower bound (m) of the robot-obstacle pairs left out (inf if none).
        used: the robot shapes in some pair.
        world_rot: (S, 3, 3) world rotations of the robot shapes (set for ``used``).
        world_trans: (S, 3) world positions of the robot shapes (set for ``used``).
    """

    pairs: np.ndarray
    n_env: int
    lower_bound: float
    used: np.ndarray
    world_rot: np.ndarray
    world_trans: np.ndarray


@dataclass(frozen=True, eq=False)
class DistanceGeometry:
    """The fixed part of the distances of one robot among one scene's obstacles: the shapes,
    their bounds and the pair tables, built once (:meth:`build`) and shared by any number of
    :class:`DistanceQuery` (the forward and the reverse descent, repeated runs).

    Attributes:
        robot: the robot.
        obstacles: the obstacles (their shapes and motions; poses live in the queries).
        mode: ``"nearest"`` or ``"paper"`` (see :class:`DistanceModel`).
        influence_distance: Q* (m) of robot-obstacle pairs.
        self_influence_distance: influence distance (m) of robot-robot pairs.
        robot_shapes: coal shapes of the robot (one per link, or per control point).
        robot_names: link or control point name of each robot shape.
        robot_joint: (S,) parent joint of each robot shape.
        robot_rows: (S, 23) per robot shape, in its joint frame: bounding sphere centre (0:3)
            and radius (3), bounding capsule ends (4:7, 7:10) and radius (10), placement
            rotation (11:20, row major) and translation (20:23); see :func:`_broad_phase`.
        obstacle_shapes: coal shapes of the obstacles.
        obstacle_local: (O, 3) centre of each obstacle's bound in the obstacle frame.
        obstacle_rows: (O, 17) the obstacle rows of the broad phase before placement: bound
            half extents (12:15) and radius (15), bounding-sphere radius around the centre
            (16); the world rotation (0:9) and centre (9:12) are the queries'.
        self_pairs: (K, 2) robot shapes checked against each other.
        gjk_tables: :func:`apf3d.geometry.gjk.pack` of the robot shapes, then the obstacles.
        support: (njoints, nv) :func:`support_mask` of the robot's model.
        moving: indices of the moving obstacles.
        clouds: indices of the point-cloud obstacles (their pairs go through
            :func:`_cloud_nearest`, never coal or the pair GJK; their broad-phase bound is the
            cloud's box grown by the point radius).
        robot_dops: (S, D, 4) a discrete-orientation polytope around each robot shape, in the
            shape's frame: D planes ``n . x <= h`` (unit normal 0:3, offset 3) on the 26
            directions of the cube's faces, edges and corners and the 6 of the shape's
            principal axes (:func:`local_dops`). The cloud kernel's tight lower bound.
    """

    robot: Robot
    obstacles: tuple[Obstacle, ...]
    mode: str
    influence_distance: float
    self_influence_distance: float
    robot_shapes: tuple[coal.CollisionGeometry, ...]
    robot_names: tuple[str, ...]
    robot_joint: np.ndarray
    robot_rows: np.ndarray
    obstacle_shapes: tuple[coal.CollisionGeometry, ...]
    obstacle_local: np.ndarray
    obstacle_rows: np.ndarray
    self_pairs: np.ndarray
    gjk_tables: tuple[np.ndarray, np.ndarray, np.ndarray]
    support: np.ndarray
    moving: tuple[int, ...]
    clouds: tuple[int, ...] = ()
    robot_dops: np.ndarray | None = None

    @classmethod
    def build(cls, robot: Robot, obstacles: tuple[Obstacle, ...] | list[Obstacle],
              mode: str = "nearest", influence_distance: float = 0.1,
              self_influence_distance: float = 0.02) -> DistanceGeometry:
        """The geometry of ``robot`` among ``obstacles`` (arguments of :class:`DistanceModel`).

        Raises:
            ValueError: unknown ``mode``.
            InvalidParameter: a moving point cloud (clouds are static).
        """
        if mode not in CONTROL_POINT_MODES:
            raise ValueError(f"unknown control point mode {mode!r}")
        obstacles = tuple(obstacles)
        clouds = tuple(k for k, o in enumerate(obstacles) if o.is_cloud)
        for k in clouds:
            if obstacles[k].is_moving:
                raise InvalidParameter(f"point cloud {obstacles[k].name!r} moves: clouds are "
                                       "static (give a new cloud each period instead)")
        rob_shapes, names, joints, rows, rob_table = _robot_part(robot, mode)
        obs_shapes, local, obs_rows = _obstacle_part(obstacles)
        self_pairs = [] if mode == "paper" or self_influence_distance <= 0 else robot.planner_pairs
        return cls(
            robot=robot, obstacles=obstacles, mode=mode,
            influence_distance=float(influence_distance),
            self_influence_distance=float(self_influence_distance),
            robot_shapes=rob_shapes, robot_names=names, robot_joint=joints, robot_rows=rows,
            obstacle_shapes=obs_shapes, obstacle_local=local, obstacle_rows=obs_rows,
            self_pairs=np.array(self_pairs, dtype=np.int64).reshape(-1, 2),
            gjk_tables=gjk.pack([rob_table, gjk.shape_table(list(obs_shapes))]),
            support=support_mask(robot.model),
            moving=tuple(k for k, o in enumerate(obstacles) if o.is_moving),
            clouds=clouds, robot_dops=local_dops(rob_shapes) if clouds else None)

    @property
    def n_env(self) -> int:
        """Number of robot-obstacle pairs (their pair indices come first)."""
        return len(self.robot_shapes) * len(self.obstacles)

    def pair_names(self, pair: int) -> tuple[str, str]:
        """(robot link, obstacle or other link) names of a pair."""
        pair = int(pair)
        if pair < self.n_env:
            s, o = divmod(pair, len(self.obstacles))
            return self.robot_names[s], self.obstacles[o].name
        a, b = self.self_pairs[pair - self.n_env]
        return self.robot_names[a], self.robot_names[b]


def _robot_part(robot: Robot, mode: str) -> tuple:
    """(shapes, names, parent joints, broad-phase rows, GJK table) of the robot shapes."""
    if mode == "paper":
        items = [(make_shape("sphere", radius=0.0), cp.joint, pin.SE3(np.eye(3), cp.offset),
                  cp.name) for cp in robot.control_points]
    else:
        items = [(shape, obj.parentJoint, obj.placement, link)
                 for obj, shape, link in zip(robot.geometry_model.geometryObjects,
                                             robot.distance_shapes, robot.link_names,
                                             strict=True)]
    shapes = [shape for shape, _, _, _ in items]
    rows = _robot_rows(robot, mode, [(s, p) for s, _, p, _ in items])
    return (tuple(shapes), tuple(name for _, _, _, name in items),
            np.array([j for _, j, _, _ in items], dtype=np.int64), rows,
            _robot_table(robot, mode, shapes))


def _obstacle_part(obstacles: tuple[Obstacle, ...]
                   ) -> tuple[tuple[coal.CollisionGeometry, ...], np.ndarray, np.ndarray]:
    """Coal shapes of the obstacles, their bounds' local centres and their unplaced rows (see
    :attr:`DistanceGeometry.obstacle_rows`)."""
    shapes = [cloud_box(o.cloud) if o.is_cloud else o.convex_geometry() for o in obstacles]
    n = len(obstacles)
    local = np.zeros((n, 3))  # bound centre in the obstacle frame
    halves, radii = np.zeros((n, 3)), np.zeros(n)
    for k, (obs, shape) in enumerate(zip(obstacles, shapes, strict=True)):
        halves[k], radii[k], local[k] = cloud_bound(obs.cloud) if obs.is_cloud else \
            _obstacle_bound(obs, shape)
    rows = np.zeros((n, 17))
    rows[:, 12:15] = halves
    rows[:, 15] = radii
    rows[:, 16] = np.sqrt((halves * halves).sum(axis=1)) + radii
    return tuple(shapes), local, rows


class DistanceQuery:
    """The per-step distances of one :class:`DistanceGeometry`: joint poses, obstacle poses,
    GJK's warm starts, coal's transforms and functors.

    One step: :meth:`update` (kinematics), then :meth:`contacts` (:meth:`broad_phase` then
    :meth:`narrow_phase`), or :meth:`any_within` for a collision check.

    Args:
        geometry: the shapes and pair tables (shared, never changed).

    Attributes:
        geometry: the geometry.
        time: the time (s) the moving obstacles are placed at.
        compiled_pairs: separated pairs go through the compiled GJK
            (:mod:`apf3d.geometry.gjk`), the others (and every pair when False) through coal.
        support: (njoints, nv) the geometry's support mask.
        kinematics: the :class:`~apf3d.geometry.kinematics.Kinematics` of the robot's model.
        homogeneous: (nj, 4, 4) world poses of the joints at the last :meth:`update` (updated
            in place).
        jacobian: (6, nv) pinocchio's world-frame joint Jacobian ``data.J`` at the last
            :meth:`update` (updated in place).
        screening: :meth:`screen_segment` is available (compiled kinematics).
    """

    def __init__(self, geometry: DistanceGeometry) -> None:
        g = self.geometry = geometry
        self.robot, self.model, self.obstacles = g.robot, g.robot.model, g.obstacles
        self.influence_distance = g.influence_distance
        self.self_influence_distance = g.self_influence_distance
        self.time = 0.0
        self.compiled_pairs = True
        self.support = g.support
        self.kinematics = Kinematics(self.model)
        self.homogeneous = self.kinematics.poses
        self.jacobian = self.kinematics.jacobian
        self.screening = self.kinematics.compiled
        # the geometry's tables of every step, at hand
        self._rob_shapes, self._obs_shapes = g.robot_shapes, g.obstacle_shapes
        self._rob_joint, self._rob, self._self = g.robot_joint, g.robot_rows, g.self_pairs
        self._n_s, self._n_env, self._gjk = len(g.robot_shapes), g.n_env, g.gjk_tables
        n = len(g.obstacles)
        self._rob_tf = [coal.Transform3s() for _ in range(self._n_s)]
        self._obs_tf = [coal.Transform3s() for _ in range(n)]
        #: world poses of the robot shapes (set per step), then of the obstacles
        self._pose_rot = np.zeros((self._n_s + n, 3, 3))
        self._pose_trans = np.zeros((self._n_s + n, 3))
        #: the broad phase's obstacle rows (:attr:`DistanceGeometry.obstacle_rows`), placed
        self._obs = g.obstacle_rows.copy()
        #: every pair's last separation (GJK's warm start), by pair index
        self._guesses = np.zeros((self._n_env + len(self._self), 3))
        self._request = coal.DistanceRequest()
        self._results: list[coal.DistanceResult] = []
        self._functors: dict[int, coal.ComputeDistance] = {}
        #: the obstacles' bound centres (a cloud's changes with :meth:`replace_cloud`)
        self._obs_local = g.obstacle_local.copy()
        #: the clouds' query structures by obstacle index (replaceable: :meth:`replace_cloud`)
        self._clouds = {k: g.obstacles[k].cloud for k in g.clouds}
        self._is_cloud = np.zeros(n, dtype=bool)
        self._is_cloud[list(g.clouds)] = True
        self._env_limit = self.influence_distance
        for k, obs in enumerate(g.obstacles):
            self.place_obstacle(k, obs.placement)

    @property
    def has_moving_obstacles(self) -> bool:
        """True when some obstacle moves."""
        return bool(self.geometry.moving)

    def set_time(self, t: float) -> None:
        """Move the moving obstacles to their poses at time ``t`` (s)."""
        moving = self.geometry.moving
        if not moving or t == self.time:
            return
        self.time = t
        for k in moving:
            self.place_obstacle(k, self.obstacles[k].placement_at(t))

    def place_obstacle(self, k: int, pose: pin.SE3) -> None:
        """Move obstacle ``k`` (index in the obstacle list) to the world pose ``pose``."""
        rot, trans = pose.rotation, pose.translation
        self._obs_tf[k].setTransform(rot, trans)
        self._pose_rot[self._n_s + k] = rot
        self._pose_trans[self._n_s + k] = trans
        self._obs[k, 0:9] = rot.ravel()
        self._obs[k, 9:12] = rot @ self._obs_local[k] + trans

    def placed_obstacles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the obstacles as placed now: their broad-phase rows (O, 17) (see
        :attr:`DistanceGeometry.obstacle_rows`; world rotation 0:9 and bound centre 9:12 set),
        world rotations (O, 3, 3) and positions (O, 3) (m), for a caller's compiled query."""
        n_s = self._n_s
        return self._obs.copy(), self._pose_rot[n_s:].copy(), self._pose_trans[n_s:].copy()

    def replace_cloud(self, k: int, obstacle: Obstacle) -> None:
        """Put the point cloud ``obstacle`` in place of cloud obstacle ``k`` (a new sensor frame:
        its query structure is built once, ~5 ms per 100k points; nothing of the robot is
        rebuilt).

        Raises:
            InvalidParameter: obstacle ``k`` or ``obstacle`` is not a point cloud.
        """
        if k not in self._clouds or not obstacle.is_cloud:
            raise InvalidParameter(f"obstacle {k} and its replacement must be point clouds")
        cloud = self._clouds[k] = obstacle.cloud
        halves, radius, centre = cloud_bound(cloud)
        self._obs[k, 12:15] = halves
        self._obs[k, 15] = radius
        self._obs[k, 16] = float(np.sqrt(halves @ halves)) + radius
        self._obs_local[k] = centre
        self.place_obstacle(k, pin.SE3.Identity())

    # ------------------------------------------------------------------ per step
    def update(self, q: np.ndarray) -> None:
        """Joint poses and joint Jacobians at ``q``
        (:class:`~apf3d.geometry.kinematics.Kinematics`).
        """
        self.kinematics.update(q)

    def contacts(self, within: float | None = None) -> Contacts:
        """Nearest points of every pair whose bounds come within the influence distance.

        Call :meth:`update` first. ``within`` (m) replaces both influence distances (a small
        value makes a cheap collision check).
        """
        return self._nearest(*self._broad(within))

    def broad_phase(self, within: float | None = None) -> BroadPhase:
        """The first half of :meth:`contacts`: the candidate pairs at the configuration of the
        last :meth:`update` (compiled, :func:`_broad_phase`)."""
        return BroadPhase(*self._broad(within))

    def narrow_phase(self, broad: BroadPhase) -> Contacts:
        """The second half of :meth:`contacts`: the nearest points of the candidate pairs."""
        return self._nearest(*broad)

    def _broad(self, within: float | None = None) -> tuple:
        env = self.influence_distance if within is None else within
        limit = self.self_influence_distance if within is None else within
        self._env_limit = env
        return _broad_phase(self.homogeneous, self._rob_joint, self._rob, self._obs, self._self,
                            env, limit)

    def _nearest(self, idx: np.ndarray, n_env: int, lower: float, used: np.ndarray,
                 world_rot: np.ndarray, world_trans: np.ndarray) -> Contacts:
        """The nearest points of the candidate pairs ``idx`` (the fields of
        :class:`BroadPhase`): the cloud pairs through :func:`cloud_pairs`, the others
        through :meth:`_nearest_solid`; robot-obstacle contacts (solid, then clouds) first."""
        if not self._clouds:
            return self._nearest_solid(idx, n_env, lower, used, world_rot, world_trans)
        mask = self._is_cloud[idx[1, :n_env]]
        n_cloud = int(np.count_nonzero(mask))
        if n_cloud == 0:
            return self._nearest_solid(idx, n_env, lower, used, world_rot, world_trans)
        cloud, cloud_lower = self._cloud_contacts(idx[:, :n_env][:, mask], world_rot,
                                                  world_trans, self._env_limit)
        if n_cloud == idx.shape[1]:
            return cloud._replace(lower_bound=min(lower, cloud_lower))
        keep = np.ones(idx.shape[1], dtype=bool)
        keep[:n_env] = ~mask
        solid = self._nearest_solid(idx[:, keep], n_env - n_cloud, lower, used, world_rot,
                                    world_trans)
        n_solid = int(np.count_nonzero(~solid.is_self))
        fields = _splice(n_solid, *solid[:8], *cloud[:8])
        return Contacts(*fields, min(solid.lower_bound, cloud_lower))  # type: ignore[call-arg]

    def _cloud_contacts(self, idx: np.ndarray, world_rot: np.ndarray, world_trans: np.ndarray,
                        cutoff: float) -> tuple[Contacts, float]:
        """The contacts of the robot-cloud pairs ``idx`` (3, K) within ``cutoff`` (m), and the
        lower bound of the pairs without one (``cutoff``; inf if every pair has one)."""
        parts = []
        miss = False
        table, verts, graph = self._gjk
        clouds = np.unique(idx[1]).tolist() if len(self._clouds) > 1 else [int(idx[1, 0])]
        for o in clouds:
            sub = idx if len(clouds) == 1 else np.ascontiguousarray(idx[:, idx[1] == o])
            cloud = self._clouds[o]
            pts, _, boxes, offsets, leaf = cloud.tree
            *fields, missed = cloud_pairs(
                self.homogeneous, self._rob, self._rob_joint, np.ascontiguousarray(sub), pts,
                boxes, offsets, leaf, cloud.point_radius, world_rot, world_trans,
                self.geometry.robot_dops, table, verts, graph, float(cutoff))
            miss = miss or missed
            parts.append(Contacts(*fields, np.inf))  # type: ignore[call-arg]
        lower = float(cutoff) if miss else np.inf
        if len(parts) == 1:
            return parts[0]._replace(lower_bound=lower), lower
        fields = [np.concatenate([c[i] for c in parts]) for i in range(8)]
        return Contacts(*fields, lower), lower  # type: ignore[call-arg]

    def _nearest_solid(self, idx: np.ndarray, n_env: int, lower: float, used: np.ndarray,
                       world_rot: np.ndarray, world_trans: np.ndarray) -> Contacts:
        """The nearest points of the candidate pairs ``idx`` without clouds: compiled GJK for
        separated pairs, coal for the rest."""
        n = idx.shape[1]
        if n == 0:
            return Contacts(_EMPTY_F, _EMPTY_3, _EMPTY_3, _EMPTY_3, _EMPTY, _EMPTY, _EMPTY,
                            _EMPTY_B, lower)
        if self.compiled_pairs:
            dist, p1, p2, normal, joint, other_joint, is_self, to_coal = self._compiled_pairs(
                idx, n_env, world_rot, world_trans)
            todo = np.flatnonzero(to_coal).tolist()
            if not todo:
                return Contacts(distance=dist, point=p1, other=p2, normal=normal, joint=joint,
                                other_joint=other_joint, pair=idx[2], is_self=is_self,
                                lower_bound=lower)
        else:
            dist, p1, p2 = np.empty(n), np.empty((n, 3)), np.empty((n, 3))
            todo = list(range(n))
        results = self._coal_pairs(idx, used, world_rot, world_trans, todo, dist, p1, p2)
        normal, joint, other_joint, is_self, touching = _finish(
            p1, p2, dist, idx, n_env, self._rob_joint, _CONTACT_DISTANCE)
        for i in touching.tolist():
            # In contact or penetrating: the witness points say nothing about the direction;
            # coal's normal points from object 1 (robot) to object 2. (Only coal's pairs can
            # touch: the compiled ones stop gjk.CONTACT away.)
            normal[i] = -np.asarray(results[i].normal)
        return Contacts(distance=dist, point=p1, other=p2, normal=normal, joint=joint,
                        other_joint=other_joint, pair=idx[2], is_self=is_self, lower_bound=lower)

    def _coal_pairs(self, idx: np.ndarray, used: np.ndarray, world_rot: np.ndarray,
                    world_trans: np.ndarray, todo: list[int], dist: np.ndarray, p1: np.ndarray,
                    p2: np.ndarray) -> dict[int, coal.DistanceResult]:
        """Coal's distances and witness points of the candidate pairs ``todo`` (written into
        ``dist``, ``p1``, ``p2``); their results by candidate index."""
        if not todo:
            return {}
        self._place_robot(used, world_rot, world_trans)
        while len(self._results) < len(todo):
            self._results.append(coal.DistanceResult())
        out = {}
        for res, i in zip(self._results, todo, strict=False):
            dist[i] = self._coal_distance(int(idx[0, i]), int(idx[1, i]), int(idx[2, i]), res)
            p1[i] = res.getNearestPoint1()
            p2[i] = res.getNearestPoint2()
            out[i] = res
        return out

    def _place_robot(self, used: np.ndarray, world_rot: np.ndarray, world_trans: np.ndarray
                     ) -> None:
        """Set the coal transforms of the robot shapes ``used`` to their world poses."""
        tfs = self._rob_tf
        for g in used.tolist():
            tfs[g].setTransform(world_rot[g], world_trans[g])

    def _coal_distance(self, a: int, b: int, pair: int, res: coal.DistanceResult) -> float:
        """Coal's distance of pair ``pair`` (robot shape ``a`` and obstacle or robot shape
        ``b``), its result in ``res`` (cleared first); the robot shapes placed."""
        res.clear()
        other = self._obs_tf[b] if pair < self._n_env else self._rob_tf[b]
        return self._functor(pair, a, b)(self._rob_tf[a], other, self._request, res)

    def _functor(self, pair: int, a: int, b: int) -> coal.ComputeDistance:
        """Coal's distance functor of pair ``pair`` (robot shape ``a`` and obstacle or robot shape
        ``b``), made on first use: a call costs ~1.4 us less than ``coal.distance`` and gives
        the same results (it keeps no state between calls with this request)."""
        f = self._functors.get(pair)
        if f is None:
            other = self._obs_shapes[b] if pair < self._n_env else self._rob_shapes[b]
            f = self._functors[pair] = coal.ComputeDistance(self._rob_shapes[a], other)
        return f

    def any_within(self, margin: float) -> bool:
        """True when some pair (robot-obstacle or robot-robot) is closer than ``margin`` (m, at
        most; in contact or penetrating counts) at the configuration of the last
        :meth:`update`: the pairs of the broad phase within the margin, one coal distance each,
        stopping at the first that is (faster here than computing them all compiled)."""
        idx, n_env, _, used, world_rot, world_trans = self._broad(margin + 1e-9)
        if idx.shape[1] == 0:
            return False
        if self._clouds:
            cloud = np.zeros(idx.shape[1], dtype=bool)
            cloud[:n_env] = self._is_cloud[idx[1, :n_env]]
            if cloud.any():
                hits, _ = self._cloud_contacts(idx[:, cloud], world_rot, world_trans, margin)
                if len(hits.distance) and float(hits.distance.min()) <= margin:
                    return True
                idx = idx[:, ~cloud]
        self._place_robot(used, world_rot, world_trans)
        if not self._results:
            self._results.append(coal.DistanceResult())
        res = self._results[0]
        return any(self._coal_distance(a, b, pair, res) <= margin
                   for a, b, pair in zip(idx[0].tolist(), idx[1].tolist(), idx[2].tolist(),
                                         strict=True))

    def _compiled_pairs(self, idx: np.ndarray, n_env: int, world_rot: np.ndarray,
                        world_trans: np.ndarray) -> tuple[np.ndarray, ...]:
        """:func:`apf3d.geometry.gjk.pair_distances` of the candidate pairs ``idx``."""
        n_s = self._n_s
        self._pose_rot[:n_s] = world_rot
        self._pose_trans[:n_s] = world_trans
        return gjk.pair_distances(idx, n_env, n_s, self._pose_rot, self._pose_trans, *self._gjk,
                                  self._guesses, self._rob_joint, _CONTACT_DISTANCE)

    def screen_segment(self, qa: np.ndarray, qb: np.ndarray, n: int, samples: np.ndarray,
                       within: float) -> np.ndarray | None:
        """The broad phase at samples ``k`` (of ``samples``) ``qa + (qb - qa) (k + 1) / n`` of a
        straight segment, in one compiled call: per sample, the number of candidate pairs
        within ``within`` m. A sample without candidates has no pair within ``within``
        (:meth:`any_within` would say False without a coal call). None when the kinematics
        are not compiled (the caller checks sample by sample).
        """
        chain = self.kinematics.chain
        if not self.screening:
            return None
        return _screen_segment(np.asarray(qa, dtype=float), np.asarray(qb, dtype=float), n,
                               np.asarray(samples, dtype=np.int64), chain.parent, chain.kind,
                               chain.axis, chain.index, chain.placement, self._rob_joint,
                               self._rob, self._obs, self._self, within)

    def pair_names(self, pair: int) -> tuple[str, str]:
        """(robot link, obstacle or other link) names of a pair
        (:meth:`DistanceGeometry.pair_names`)."""
        return self.geometry.pair_names(pair)


class DistanceModel(DistanceQuery):
    """A :class:`DistanceQuery` on a geometry of its own: the distances of one robot in one
    scene.

    Args:
        robot: the robot.
        obstacles: the obstacles.
        mode: ``"nearest"`` (exact nearest point of every link to every obstacle) or ``"paper"``
            (the paper's control points: joint origins, link midpoints, end effector).
        influence_distance: Q* (m), pairs farther than this are not computed.
        self_influence_distance: influence distance (m) of robot-robot pairs; 0 disables them.
    """

    def __init__(
        self,
        robot: Robot,
        obstacles: tuple[Obstacle, ...] | list[Obstacle],
        mode: str = "nearest",
        influence_distance: float = 0.1,
        self_influence_distance: float = 0.02,
    ) -> None:
        super().__init__(DistanceGeometry.build(robot, obstacles, mode, influence_distance,
                                                self_influence_distance))


#: Influence distance (m) of :func:`path_clearances` (the planners' ``PlanResult.clearance``):
#: exact clearances below it, a finite lower bound above it.
CLEARANCE_INFLUENCE = 0.5


def path_clearances(robot: Robot, obstacles: tuple[Obstacle, ...] | list[Obstacle],
                    path: np.ndarray, influence: float = CLEARANCE_INFLUENCE) -> np.ndarray:
    """Robot-obstacle clearance (m) at each row of ``path``: exact below ``influence``, a
    finite lower bound above it (inf only without obstacles)."""
    dm = DistanceModel(robot, tuple(obstacles), influence_distance=influence,
                       self_influence_distance=0.0)
    out = np.empty(len(path))
    for i, q in enumerate(path):
        dm.update(q)
        out[i] = dm.contacts().clearance
    return out

def _robot_rows(robot: Robot, mode: str, items: list[tuple[coal.CollisionGeometry, pin.SE3]]
                ) -> np.ndarray:
    """:attr:`DistanceGeometry.robot_rows` for (shape, placement) ``items``; the convex hulls'
    bounding capsules (an SVD each) are computed once per robot."""
    if mode == "nearest":
        cached = _ROBOT_ROWS.get(id(robot))
        if cached is not None:
            return cached
    rows = []
    for shape, placement in items:
        a, b, r = _bounding_capsule(shape)
        rows.append(np.concatenate([
            placement.act(_aabb_center(shape)), [_bounding_radius(shape)],
            placement.act(a), placement.act(b), [r],
            placement.rotation.ravel(), placement.translation]))
    out = np.array(rows).reshape(-1, 23)
    if mode == "nearest":
        _ROBOT_ROWS[id(robot)] = out
        weakref.finalize(robot, _ROBOT_ROWS.pop, id(robot), None)
    return out


#: ``_robot_rows`` of the robots alive, by ``id``.
_ROBOT_ROWS: dict[int, np.ndarray] = {}


def _robot_table(robot: Robot, mode: str, shapes: list[coal.CollisionGeometry]
                 ) -> tuple[np.ndarray, ...]:
    """:func:`apf3d.geometry.gjk.shape_table` of the robot's shapes, computed once per robot
    (reading a hull's edge graph through the bindings costs ~5 ms for the Panda)."""
    if mode != "nearest":
        return gjk.shape_table(shapes)
    cached = _ROBOT_TABLES.get(id(robot))
    if cached is None:
        cached = _ROBOT_TABLES[id(robot)] = gjk.shape_table(shapes)
        weakref.finalize(robot, _ROBOT_TABLES.pop, id(robot), None)
    return cached


#: ``_robot_table`` of the robots alive, by ``id``.
_ROBOT_TABLES: dict[int, tuple[np.ndarray, ...]] = {}

_EMPTY = np.zeros(0, dtype=np.int64)
_EMPTY_F = np.zeros(0)
_EMPTY_B = np.zeros(0, dtype=bool)
_EMPTY_3 = np.zeros((0, 3))
#: Below this distance (m) the witness points give no direction: coal's normal is used.
_CONTACT_DISTANCE = 1e-6


# ---------------------------------------------------------------------- compiled kernels
# numba, without fastmath: IEEE arithmetic in a fixed order, so results are reproducible.
@njit(cache=True)
def world_points(homogeneous: np.ndarray, joints: np.ndarray, offsets: np.ndarray
                 ) -> np.ndarray:
    """World positions of points ``offsets[i]`` given in the frames of ``joints[i]``.

    Args:
        homogeneous: (nj, 4, 4) joint poses.
        joints: (P,) joint of each point.
        offsets: (P, 3) positions in the joint frames (m).
    """
    out = np.empty((joints.shape[0], 3))
    for i in range(joints.shape[0]):
        h = homogeneous[joints[i]]
        for r in range(3):
            out[i, r] = (h[r, 0] * offsets[i, 0] + h[r, 1] * offsets[i, 1]
                         + h[r, 2] * offsets[i, 2] + h[r, 3])
    return out


@njit(cache=True)
def _candidates(homogeneous, rob_joint, rob, obs, self_pairs, env_limit, self_limit,
                idx):  # pragma: no cover - compiled
    """The pairs whose bounds come within the limits, into ``idx`` (3, K) (only counted when
    ``idx`` has no columns): returns (pairs, robot-obstacle pairs, lower bound of the
    robot-obstacle pairs left out, which robot shapes are in some pair)."""
    n_s, n_o = rob_joint.shape[0], obs.shape[0]
    keep = idx.shape[1] > 0
    centers = world_points(homogeneous, rob_joint, rob[:, 0:3])
    ends_a = world_points(homogeneous, rob_joint, rob[:, 4:7])
    ends_b = world_points(homogeneous, rob_joint, rob[:, 7:10])
    is_used = np.zeros(n_s, np.bool_)
    k = 0
    lower = np.inf
    for s in range(n_s):
        cx, cy, cz = centers[s, 0], centers[s, 1], centers[s, 2]
        ax, ay, az = ends_a[s, 0], ends_a[s, 1], ends_a[s, 2]
        ux, uy, uz = ends_b[s, 0] - ax, ends_b[s, 1] - ay, ends_b[s, 2] - az
        uu = ux * ux + uy * uy + uz * uz
        for o in range(n_o):
            dx, dy, dz = cx - obs[o, 9], cy - obs[o, 10], cz - obs[o, 11]
            ex = max(abs(obs[o, 0] * dx + obs[o, 3] * dy + obs[o, 6] * dz) - obs[o, 12], 0.0)
            ey = max(abs(obs[o, 1] * dx + obs[o, 4] * dy + obs[o, 7] * dz) - obs[o, 13], 0.0)
            ez = max(abs(obs[o, 2] * dx + obs[o, 5] * dy + obs[o, 8] * dz) - obs[o, 14], 0.0)
            bound = np.sqrt(ex * ex + ey * ey + ez * ez) - rob[s, 3] - obs[o, 15]
            if bound <= env_limit:  # refine with the link's capsule
                capsule = capsule_bound(ax, ay, az, ux, uy, uz, uu, rob[s, 10], obs[o])
                bound = max(bound, capsule)
            if bound <= env_limit:
                if keep:
                    idx[0, k], idx[1, k], idx[2, k] = s, o, s * n_o + o
                is_used[s] = True
                k += 1
            elif bound < lower:
                lower = bound
    n_env = k
    for i in range(self_pairs.shape[0]):
        a, c = self_pairs[i, 0], self_pairs[i, 1]
        dx = centers[a, 0] - centers[c, 0]
        dy = centers[a, 1] - centers[c, 1]
        dz = centers[a, 2] - centers[c, 2]
        bound = np.sqrt(dx * dx + dy * dy + dz * dz) - rob[a, 3] - rob[c, 3]
        if bound <= self_limit:  # refine with the two capsules
            capsule = segment_distance(ends_a[a], ends_b[a], ends_a[c], ends_b[c])
            bound = max(bound, capsule - rob[a, 10] - rob[c, 10])
        if bound <= self_limit:
            if keep:
                idx[0, k], idx[1, k], idx[2, k] = a, c, n_s * n_o + i
            is_used[a] = is_used[c] = True
            k += 1
    return k, n_env, lower, is_used


@njit(cache=True)
def _splice(n_first, d1, p1, o1, v1, j1, oj1, pr1, s1, d2, p2, o2, v2, j2, oj2, pr2, s2
            ):  # pragma: no cover - compiled
    """The contact fields of ``1[:n_first]``, then ``2``, then ``1[n_first:]`` (robot-obstacle
    contacts first, the robot-robot ones last)."""
    a, b = n_first, d2.shape[0]
    n = d1.shape[0] + b
    d, p, o, v = np.empty(n), np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    j, oj, pr = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    s = np.empty(n, np.bool_)
    for i in range(n):
        if i < a:
            src, k = 1, i
        elif i < a + b:
            src, k = 2, i - a
        else:
            src, k = 1, i - b
        if src == 1:
            d[i], j[i], oj[i], pr[i], s[i] = d1[k], j1[k], oj1[k], pr1[k], s1[k]
            p[i], o[i], v[i] = p1[k], o1[k], v1[k]
        else:
            d[i], j[i], oj[i], pr[i], s[i] = d2[k], j2[k], oj2[k], pr2[k], s2[k]
            p[i], o[i], v[i] = p2[k], o2[k], v2[k]
    return d, p, o, v, j, oj, pr, s


@njit(cache=True)
def _broad_phase(homogeneous, rob_joint, rob, obs, self_pairs, env_limit,
                 self_limit):  # pragma: no cover - compiled
    """Candidate pairs of one configuration (``rob``, ``obs``: see :class:`DistanceGeometry`).

    Returns (idx, n_env, lower, used, world_rot, world_trans): ``idx`` (3, K) holds robot shape
    ``idx[0, i]``, obstacle ``idx[1, i]`` for the first ``n_env`` pairs and robot shape
    ``idx[1, i]`` after them, and the pair index ``idx[2, i]``; ``lower`` is the smallest lower
    bound of the robot-obstacle pairs left out (inf if none); ``used`` lists the robot shapes
    in some pair; ``world_rot``, ``world_trans`` are the shapes' world poses (set for ``used``).
    """
    n_s = rob_joint.shape[0]
    idx = np.empty((3, n_s * obs.shape[0] + self_pairs.shape[0]), np.int64)
    k, n_env, lower, is_used = _candidates(homogeneous, rob_joint, rob, obs, self_pairs,
                                           env_limit, self_limit, idx)
    used = np.flatnonzero(is_used)
    world_rot = np.empty((n_s, 3, 3))
    world_trans = np.empty((n_s, 3))
    for s in used:
        place_shape(homogeneous[rob_joint[s]], rob, s, world_rot, world_trans)
    return idx[:, :k].copy(), n_env, lower, used, world_rot, world_trans


@njit(cache=True)
def place_shape(h, rob, s, rot, trans):  # pragma: no cover - compiled
    """World rotation ``rot[s]`` and position ``trans[s]`` (written in place) of robot shape
    ``s`` (a row of ``rob``: see :class:`DistanceGeometry`) from its joint's world pose ``h``."""
    for r in range(3):
        for c in range(3):
            rot[s, r, c] = (h[r, 0] * rob[s, 11 + c] + h[r, 1] * rob[s, 14 + c]
                            + h[r, 2] * rob[s, 17 + c])
        trans[s, r] = (h[r, 0] * rob[s, 20] + h[r, 1] * rob[s, 21]
                       + h[r, 2] * rob[s, 22] + h[r, 3])


@njit(cache=True)
def _count_candidates(homogeneous, rob_joint, rob, obs, self_pairs, limit
                      ):  # pragma: no cover - compiled
    """Number of pairs of :func:`_broad_phase` within ``limit`` (both kinds), without building
    the pair list: the same bounds, for screening."""
    return _candidates(homogeneous, rob_joint, rob, obs, self_pairs, limit, limit,
                       np.empty((3, 0), np.int64))[0]


@njit(cache=True)
def _screen_segment(qa, qb, n, samples, parent, kind, axis, index, placement, rob_joint, rob,
                    obs, self_pairs, within):  # pragma: no cover - compiled
    """Per sample of the segment: the number of candidate pairs of :func:`_broad_phase` within
    ``within``, with the poses of :func:`~apf3d.geometry.kinematics.forward_chain` (the same
    arithmetic as :meth:`DistanceQuery.update` at the same ``q``)."""
    count = np.zeros(samples.shape[0], np.int64)
    poses = np.empty((parent.shape[0], 4, 4))
    jac = np.empty((6, qa.shape[0]))
    q = np.empty_like(qa)
    for j in range(samples.shape[0]):
        t = (samples[j] + 1) / n
        for i in range(qa.shape[0]):
            q[i] = qa[i] + (qb[i] - qa[i]) * t
        forward_chain(q, parent, kind, axis, index, placement, poses, jac)
        count[j] = _count_candidates(poses, rob_joint, rob, obs, self_pairs, within)
    return count


@njit(cache=True)
def capsule_bound(ax, ay, az, ux, uy, uz, uu, radius, b):  # pragma: no cover - compiled
    """A lower bound (m) of the distance between the capsule ``a + t u`` (t in [0, 1]) of
    ``radius`` and the obstacle ``b`` (a placed row of
    :attr:`DistanceGeometry.obstacle_rows`): the larger of the
    segment against the obstacle's bounding sphere and the segment's gaps to the obstacle's box
    along the box axes (every point of the segment is at least that far from the box)."""
    wx, wy, wz = b[9] - ax, b[10] - ay, b[11] - az
    t = 0.0
    if uu > 1e-18:
        t = min(max((wx * ux + wy * uy + wz * uz) / uu, 0.0), 1.0)
    wx, wy, wz = wx - t * ux, wy - t * uy, wz - t * uz
    sphere = np.sqrt(wx * wx + wy * wy + wz * wz) - b[16]
    gaps = 0.0
    for i in range(3):  # box axis i: column i of the rotation
        ri = b[i] * (ax - b[9]) + b[3 + i] * (ay - b[10]) + b[6 + i] * (az - b[11])
        di = b[i] * ux + b[3 + i] * uy + b[6 + i] * uz
        lo, hi = min(ri, ri + di), max(ri, ri + di)
        gap = max(lo - b[12 + i], -b[12 + i] - hi, 0.0)
        gaps += gap * gap
    box = np.sqrt(gaps) - b[15]
    return max(sphere, box) - radius - 1e-9  # minus a rounding margin


@njit(cache=True)
def segment_distance(p1, q1, p2, q2):  # pragma: no cover - compiled
    """Distance (m) between the segments p1-q1 and p2-q2 (Ericson, Real-Time Collision
    Detection, 5.1.9), minus a rounding margin so that it stays a lower bound."""
    d1x, d1y, d1z = q1[0] - p1[0], q1[1] - p1[1], q1[2] - p1[2]
    d2x, d2y, d2z = q2[0] - p2[0], q2[1] - p2[1], q2[2] - p2[2]
    rx, ry, rz = p1[0] - p2[0], p1[1] - p2[1], p1[2] - p2[2]
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    s = t = 0.0
    if a > 1e-18 or e > 1e-18:
        if a <= 1e-18:
            t = min(max(f / e, 0.0), 1.0)
        else:
            c = d1x * rx + d1y * ry + d1z * rz
            if e <= 1e-18:
                s = min(max(-c / a, 0.0), 1.0)
            else:
                b = d1x * d2x + d1y * d2y + d1z * d2z
                denom = a * e - b * b
                if denom > 0.0:
                    s = min(max((b * f - c * e) / denom, 0.0), 1.0)
                t = (b * s + f) / e
                if t < 0.0:
                    t = 0.0
                    s = min(max(-c / a, 0.0), 1.0)
                elif t > 1.0:
                    t = 1.0
                    s = min(max((b - c) / a, 0.0), 1.0)
    wx, wy, wz = rx + d1x * s - d2x * t, ry + d1y * s - d2y * t, rz + d1z * s - d2z * t
    return np.sqrt(wx * wx + wy * wy + wz * wz) - 1e-9


@njit(cache=True)
def _finish(p1, p2, dist, idx, n_env, rob_joint, contact):  # pragma: no cover - compiled
    """Unit normals (p1 - p2) / |p1 - p2| (zero rows where ``dist < contact``, listed in
    ``touching``), joints, other joints (0 for obstacles) and the robot-robot flags."""
    n = p1.shape[0]
    normal = np.zeros((n, 3))
    joint = np.empty(n, np.int64)
    other_joint = np.zeros(n, np.int64)
    is_self = np.zeros(n, np.bool_)
    touching = np.empty(n, np.int64)
    m = 0
    for i in range(n):
        joint[i] = rob_joint[idx[0, i]]
        if i >= n_env:
            other_joint[i] = rob_joint[idx[1, i]]
            is_self[i] = True
        if dist[i] < contact:
            touching[m] = i
            m += 1
            continue
        x, y, z = p1[i, 0] - p2[i, 0], p1[i, 1] - p2[i, 1], p1[i, 2] - p2[i, 2]
        norm = np.sqrt(x * x + y * y + z * z)
        normal[i, 0], normal[i, 1], normal[i, 2] = x / norm, y / norm, z / norm
    return normal, joint, other_joint, is_self, touching[:m].copy()


# ---------------------------------------------------------------------- Jacobian rows
def point_rows(
    jacobian: np.ndarray, support: np.ndarray, points: np.ndarray, vectors: np.ndarray,
    joints: np.ndarray,
) -> np.ndarray:
    """``v_i^T J_i`` for points ``p_i`` attached to ``joints[i]``: shape (P, nv).

    Args:
        jacobian: world-frame joint Jacobians (pinocchio's ``data.J`` after
            ``computeJointJacobians``, or :attr:`DistanceQuery.jacobian`), shape (6, nv).
        support: (njoints, nv) mask of the joints that move each joint.
        points: world points (m), shape (P, 3).
        vectors: world vectors, shape (P, 3).
        joints: parent joint of each point, shape (P,).
    """
    jac = np.asarray(jacobian)
    rows = vectors @ jac[:3] + np.cross(points, vectors) @ jac[3:]
    return rows * support[joints]


def point_jacobians(
    jacobian: np.ndarray, support: np.ndarray, points: np.ndarray, joints: np.ndarray
) -> np.ndarray:
    """World-frame linear Jacobians of points ``p_i`` on ``joints[i]``: shape (P, 3, nv), from
    the world-frame joint Jacobians ``jacobian`` (6, nv) as in :func:`point_rows`."""
    jac = np.asarray(jacobian)
    lin = jac[None, :3, :] - np.cross(points[:, :, None], jac[None, 3:, :], axis=1)
    return lin * support[joints][:, None, :]


def support_mask(model: pin.Model) -> np.ndarray:
    """(njoints, nv) boolean mask: column k moves joint j."""
    mask = np.zeros((model.njoints, model.nv))
    for j in range(1, model.njoints):
        k = j
        while k > 0:
            joint = model.joints[k]
            mask[j, joint.idx_v: joint.idx_v + joint.nv] = 1.0
            k = model.parents[k]
    return mask


def _obstacle_bound(obstacle: Obstacle, shape: coal.CollisionGeometry
                    ) -> tuple[np.ndarray, float, np.ndarray]:
    """(half extents, radius, local centre) of a box-plus-radius bound of an obstacle."""
    zero = np.zeros(3)
    if obstacle.type == "sphere":
        return zero, obstacle.radius, zero
    if obstacle.type == "box":
        return np.asarray(obstacle.half_extents, dtype=float), 0.0, zero
    if obstacle.type == "capsule":
        return np.array([0.0, 0.0, 0.5 * obstacle.length]), obstacle.radius, zero
    if obstacle.type == "cylinder":
        return np.array([obstacle.radius, obstacle.radius, 0.5 * obstacle.length]), 0.0, zero
    shape.computeLocalAABB()
    box = shape.aabb_local
    return 0.5 * (np.asarray(box.max_) - np.asarray(box.min_)), 0.0, _aabb_center(shape)
