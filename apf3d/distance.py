"""Robot-obstacle and self distances of one planning step: the only module that talks to coal.

All robot shapes (convex hulls or primitives), all obstacles and, for the paper's control-point
mode, one zero-radius sphere per control point live in one pinocchio ``GeometryModel``. A numpy
broad phase on bounding spheres keeps only the pairs whose lower-bound distance is inside the
influence distance; coal computes the exact nearest points of those pairs.

Gradients: for a pair (robot point ``p`` on joint ``j``, obstacle point ``o``) at distance ``D``,
``dD/dq = n^T J_p`` with ``n`` the unit vector from ``o`` to ``p`` and ``J_p`` the point Jacobian.
:func:`point_rows` evaluates ``v^T J_p`` for many points at once from pinocchio's world-frame joint
Jacobians (``data.J``): column ``k`` of ``J_p`` is ``v_k + w_k x p`` for the joints that support
``j``, so ``v^T J_p = v^T Jv + (p x v)^T Jw`` on those columns.
"""

from __future__ import annotations

from typing import NamedTuple

import coal
import numpy as np
import pinocchio as pin

from apf3d.robot import Robot
from apf3d.scene import Obstacle

CONTROL_POINT_MODES = ("nearest", "paper")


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
        pair: index of the collision pair in the distance model, shape (P,).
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


class DistanceModel:
    """The distance geometry of one robot in one scene, with its own pinocchio data.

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
        if mode not in CONTROL_POINT_MODES:
            raise ValueError(f"unknown control point mode {mode!r}")
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.influence_distance = float(influence_distance)
        self.self_influence_distance = float(self_influence_distance)
        self.obstacle_names = tuple(o.name for o in obstacles)
        self.obstacles = tuple(obstacles)
        self._moving = [k for k, o in enumerate(obstacles) if o.is_moving]
        self.time = 0.0
        self.geom_model = pin.GeometryModel()
        self._robot_geoms, self._robot_names = self._add_robot(robot, mode)
        self._obstacle_geoms = [self._add_obstacle(o) for o in obstacles]
        self._set_obstacle_bounds(obstacles)
        self._env_pairs = self._add_pairs(
            [(r, o) for r in self._robot_geoms for o in self._obstacle_geoms]
        )
        self._self_pairs = self._add_pairs(
            [] if mode == "paper" or self_influence_distance <= 0
            else [(self._robot_geoms[i], self._robot_geoms[j]) for i, j in robot.self_pairs]
        )
        self.geom_data = pin.GeometryData(self.geom_model)
        self._setup_bounds()
        self.support = _support_mask(robot.model)

    # ------------------------------------------------------------------ construction
    def _add_robot(self, robot: Robot, mode: str) -> tuple[list[int], list[str]]:
        ids, names = [], []
        if mode == "paper":
            for cp in robot.control_points:
                geom = pin.GeometryObject(f"cp:{cp.name}", cp.joint, pin.SE3(np.eye(3), cp.offset),
                                          coal.Sphere(0.0))
                ids.append(self.geom_model.addGeometryObject(geom))
                names.append(cp.name)
            return ids, names
        for obj, shape, link in zip(robot.collision_model.geometryObjects,
                                    robot.distance_shapes, robot.link_names, strict=True):
            geom = pin.GeometryObject(f"robot:{obj.name}", obj.parentJoint, obj.parentFrame,
                                      obj.placement, shape)
            ids.append(self.geom_model.addGeometryObject(geom))
            names.append(link)
        return ids, names

    def _add_obstacle(self, obstacle: Obstacle) -> int:
        geom = pin.GeometryObject(f"obstacle:{obstacle.name}", 0, 0, obstacle.placement,
                                  obstacle.convex_geometry())
        return int(self.geom_model.addGeometryObject(geom))

    def _set_obstacle_bounds(self, obstacles: tuple[Obstacle, ...] | list[Obstacle]) -> None:
        """Each obstacle is bounded by an oriented box (half extents h) grown by a radius r."""
        objs = self.geom_model.geometryObjects
        centers, rots, halves, radii = [], [], [], []
        for obs, g in zip(obstacles, self._obstacle_geoms, strict=True):
            placement = objs[g].placement
            half, radius, local = _obstacle_bound(obs, objs[g].geometry)
            centers.append(placement.act(local))
            rots.append(placement.rotation)
            halves.append(half)
            radii.append(radius)
        self._obs_center = np.array(centers).reshape(-1, 3)
        self._obs_rot = np.array(rots).reshape(-1, 3, 3)
        self._obs_half = np.array(halves).reshape(-1, 3)
        self._obs_radius = np.array(radii)
        self._all_spheres = not np.any(self._obs_half)

    def _add_pairs(self, pairs: list[tuple[int, int]]) -> np.ndarray:
        start = len(self.geom_model.collisionPairs)
        for a, b in pairs:
            self.geom_model.addCollisionPair(pin.CollisionPair(a, b))
        return np.arange(start, start + len(pairs))

    def _setup_bounds(self) -> None:
        """Bounding spheres of the robot shapes in their joint frames."""
        objs = self.geom_model.geometryObjects
        self._geom_joint = np.array([objs[g].parentJoint for g in range(len(objs))])
        centers, radii = [], []
        for g in self._robot_geoms:
            obj = objs[g]
            centers.append(obj.placement.act(_aabb_center(obj.geometry)))
            radii.append(_bounding_radius(obj.geometry))
        self._rob_center = np.array(centers).reshape(-1, 3)
        self._rob_radius = np.array(radii)
        self._rob_joint = self._geom_joint[self._robot_geoms]
        self._env_radius = self._rob_radius[:, None] + self._obs_radius[None, :]
        cps = self.geom_model.collisionPairs
        self._pair_joint1 = np.array([self._geom_joint[cp.first] for cp in cps], dtype=int)
        self._pair_joint2 = np.array([self._geom_joint[cp.second] for cp in cps], dtype=int)
        index = {g: k for k, g in enumerate(self._robot_geoms)}
        self._self_a = np.array([index[self.geom_model.collisionPairs[int(p)].first]
                                 for p in self._self_pairs], dtype=int)
        self._self_b = np.array([index[self.geom_model.collisionPairs[int(p)].second]
                                 for p in self._self_pairs], dtype=int)
        self._self_radius = self._rob_radius[self._self_a] + self._rob_radius[self._self_b]

    @property
    def self_pair_indices(self) -> np.ndarray:
        """Indices of the robot-robot pairs among the collision pairs."""
        return self._self_pairs

    @property
    def has_moving_obstacles(self) -> bool:
        """True when some obstacle moves."""
        return bool(self._moving)

    def set_time(self, t: float) -> None:
        """Move the moving obstacles to their poses at time ``t`` (s)."""
        if not self._moving or t == self.time:
            return
        self.time = t
        for k in self._moving:
            self.place_obstacle(k, self.obstacles[k].placement_at(t))

    def place_obstacle(self, k: int, pose: pin.SE3) -> None:
        """Move obstacle ``k`` (index in the obstacle list) to the world pose ``pose``."""
        objs = self.geom_model.geometryObjects
        g = self._obstacle_geoms[k]
        objs[g].placement = pose
        self._obs_center[k] = pose.act(_aabb_center(objs[g].geometry)) \
            if self.obstacles[k].type == "mesh" else pose.translation
        self._obs_rot[k] = pose.rotation

    # ------------------------------------------------------------------ per step
    def update(self, q: np.ndarray) -> None:
        """Kinematics and joint Jacobians at ``q`` (one pinocchio pass)."""
        pin.computeJointJacobians(self.model, self.data, q)

    def joint_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (nj, 3, 3) and translations (nj, 3) of the joints after update()."""
        oMi = self.data.oMi
        homo = np.array([oMi[j].homogeneous for j in range(self.model.njoints)])
        return homo[:, :3, :3], homo[:, :3, 3]

    def robot_sphere_centers(self, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
        """World centres of the robot shapes' bounding spheres."""
        j = self._rob_joint
        return np.einsum("nij,nj->ni", rot[j], self._rob_center) + trans[j]

    def contacts(self, rot: np.ndarray, trans: np.ndarray, within: float | None = None
                 ) -> Contacts:
        """Nearest points of every pair whose bounding spheres come within the influence distance.

        Call :meth:`update` first; ``rot, trans`` come from :meth:`joint_poses`. ``within`` (m)
        replaces both influence distances (a small value makes a cheap collision check).
        """
        centers = self.robot_sphere_centers(rot, trans)
        env_sel, lower = self._env_candidates(centers, within)
        self_sel = self._self_candidates(centers, within)
        pairs = np.concatenate([self._env_pairs[env_sel], self._self_pairs[self_sel]])
        if pairs.size:
            pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data)
        return self._narrow_phase(pairs, int(env_sel.size), lower)

    def _env_candidates(self, centers: np.ndarray, within: float | None = None
                        ) -> tuple[np.ndarray, float]:
        if self._env_pairs.size == 0:
            return self._env_pairs, float("inf")
        diff = centers[:, None, :] - self._obs_center[None, :, :]
        if self._all_spheres:
            local = diff
        else:
            local = np.abs(np.einsum("oji,roj->roi", self._obs_rot, diff)) - self._obs_half
            np.maximum(local, 0.0, out=local)
        bound = (np.sqrt(np.einsum("roi,roi->ro", local, local)) - self._env_radius).ravel()
        near = bound <= (self.influence_distance if within is None else within)
        far = bound[~near]
        return np.flatnonzero(near), float(far.min()) if far.size else float("inf")

    def _self_candidates(self, centers: np.ndarray, within: float | None = None) -> np.ndarray:
        if self._self_pairs.size == 0:
            return self._self_pairs
        diff = centers[self._self_a] - centers[self._self_b]
        bound = np.sqrt(np.einsum("ij,ij->i", diff, diff)) - self._self_radius
        limit = self.self_influence_distance if within is None else within
        return np.flatnonzero(bound <= limit)

    def _narrow_phase(self, pairs: np.ndarray, n_env: int, lower: float) -> Contacts:
        n = pairs.size
        gm, gd = self.geom_model, self.geom_data
        results = [pin.computeDistance(gm, gd, k) for k in pairs.tolist()]
        dist = np.array([r.min_distance for r in results])
        p1 = np.array([r.getNearestPoint1() for r in results]).reshape(n, 3)
        p2 = np.array([r.getNearestPoint2() for r in results]).reshape(n, 3)
        normal = p1 - p2
        length = np.sqrt(np.einsum("ij,ij->i", normal, normal))
        for i in np.flatnonzero(dist < 1e-6).tolist():
            # In contact or penetrating: the witness points say nothing about the direction;
            # coal's normal points from object 1 (robot) to object 2.
            normal[i] = -np.asarray(results[i].normal)
            length[i] = 1.0
        normal /= length[:, None]
        return Contacts(
            distance=dist, point=p1, other=p2, normal=normal,
            joint=self._pair_joint1[pairs], other_joint=self._pair_joint2[pairs],
            pair=pairs, is_self=np.arange(n) >= n_env, lower_bound=lower,
        )

    # ------------------------------------------------------------------ names for messages
    def pair_names(self, pair: int) -> tuple[str, str]:
        """(robot link, obstacle or other link) names of a collision pair."""
        cp = self.geom_model.collisionPairs[int(pair)]
        return self._geom_label(cp.first), self._geom_label(cp.second)

    def _geom_label(self, g: int) -> str:
        name = str(self.geom_model.geometryObjects[g].name)
        if g in self._robot_geoms:
            return self._robot_names[self._robot_geoms.index(g)]
        return name.split(":", 1)[1] if ":" in name else name


# ---------------------------------------------------------------------- Jacobian rows
def point_rows(
    data: pin.Data, support: np.ndarray, points: np.ndarray, vectors: np.ndarray,
    joints: np.ndarray,
) -> np.ndarray:
    """``v_i^T J_i`` for points ``p_i`` attached to ``joints[i]``: shape (P, nv).

    Args:
        data: pinocchio data after ``computeJointJacobians``.
        support: (njoints, nv) mask of the joints that move each joint.
        points: world points (m), shape (P, 3).
        vectors: world vectors, shape (P, 3).
        joints: parent joint of each point, shape (P,).
    """
    jac = np.asarray(data.J)
    rows = vectors @ jac[:3] + np.cross(points, vectors) @ jac[3:]
    return rows * support[joints]


def point_jacobians(
    data: pin.Data, support: np.ndarray, points: np.ndarray, joints: np.ndarray
) -> np.ndarray:
    """World-frame linear Jacobians of points ``p_i`` on ``joints[i]``: shape (P, 3, nv)."""
    jac = np.asarray(data.J)
    lin = jac[None, :3, :] - np.cross(points[:, :, None], jac[None, 3:, :], axis=1)
    return lin * support[joints][:, None, :]


def _support_mask(model: pin.Model) -> np.ndarray:
    """(njoints, nv) boolean mask: column k moves joint j."""
    mask = np.zeros((model.njoints, model.nv))
    for j in range(1, model.njoints):
        k = j
        while k > 0:
            joint = model.joints[k]
            mask[j, joint.idx_v: joint.idx_v + joint.nv] = 1.0
            k = model.parents[k]
    return mask


def _bounding_radius(shape: coal.CollisionGeometry) -> float:
    """Radius (m) of a sphere around the shape's local AABB centre that contains it."""
    shape.computeLocalAABB()
    return float(shape.aabb_radius)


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


def _aabb_center(shape: coal.CollisionGeometry) -> np.ndarray:
    shape.computeLocalAABB()
    return np.array(shape.aabb_center, dtype=float)
