"""Closed-loop use: a reactive APF controller that turns the current joints and obstacles into a
joint velocity command at a fixed rate.

    controller = ReactiveController(robot, goal, obstacles, rate_hz=100.0)
    while not controller.reached(q):
        dq = controller.step(q, obstacles_now)   # rad/s, within the URDF velocity limits
        q = robot_driver.send_velocity(dq)       # your robot

Each call is one APF iteration of :class:`~apf3d.planning.apf.PotentialField` (kinematics, nearest
points, fields, ``M = sum J^T F``): the bounded joint step is turned into a velocity over one
period and scaled down, as a whole, so that no joint exceeds its velocity limit (the direction is
kept). Obstacles may move between calls: pass their current poses each step (the same obstacles,
by name, as at construction), or a different set (the distance model is then rebuilt, slower).
A point cloud (a camera) is passed anew each period as a new ``pointcloud`` obstacle of the same
name: only its query structure is built (~5 ms per 100k points), never the robot's geometry.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.planning.apf import PlannerOptions, PotentialField
from apf3d.problems.scene import Goal
from apf3d.robots.robot import Robot


class ReactiveController:
    """A fixed-rate APF velocity controller.

    Args:
        robot: the robot.
        goal: the goal (joint or end-effector position goal).
        obstacles: the obstacles known at start-up (their shapes and names).
        options: planner options (gains, influence distance ...).
        rate_hz: control rate (Hz); one call of :meth:`step` per period.
        velocity_scale: fraction (0, 1] of the URDF velocity limits that may be used.
    """

    def __init__(self, robot: Robot, goal: Goal | np.ndarray, obstacles: Sequence[Obstacle] = (),
                 options: PlannerOptions | Mapping[str, Any] | None = None, *,
                 rate_hz: float = 100.0, velocity_scale: float = 1.0) -> None:
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise InvalidParameter(f"rate_hz must be positive, got {rate_hz!r}")
        if not 0 < velocity_scale <= 1:
            raise InvalidParameter(f"velocity_scale must be in (0, 1], got {velocity_scale!r}")
        if not isinstance(goal, Goal):
            goal = Goal(q=robot.check_configuration(goal, "goal"))
        if isinstance(options, Mapping):
            options = PlannerOptions.from_mapping(options)
        self.options = options or PlannerOptions()
        self.robot, self.goal = robot, goal
        self.period = 1.0 / rate_hz
        self.velocity_limit = robot.velocity_limit * velocity_scale
        self._obstacles = tuple(obstacles)
        self.field = PotentialField(robot, self._obstacles, goal, self.options)
        self.last_clearance = float("inf")

    def _update_obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        same = len(obstacles) == len(self._obstacles) and all(
            a.name == b.name and a.type == b.type for a, b in zip(obstacles, self._obstacles,
                                                                  strict=True))
        if not same:
            self._obstacles = tuple(obstacles)
            self.field = PotentialField(self.robot, self._obstacles, self.goal, self.options)
            return
        distance = self.field.distance
        for k, obs in enumerate(obstacles):
            if obs.is_cloud:
                if obs is not self._obstacles[k]:
                    distance.replace_cloud(k, obs)
            else:
                distance.place_obstacle(k, obs.placement)
        self._obstacles = tuple(obstacles)

    def step(self, q: np.ndarray, obstacles: Sequence[Obstacle] | None = None) -> np.ndarray:
        """Joint velocity command (rad/s) at ``q`` among the obstacles as they are now."""
        q = self.robot.check_configuration(q, "q")
        if obstacles is not None:
            self._update_obstacles(obstacles)
        state, _ = self.field.evaluate(q)
        self.last_clearance = state.clearance
        if self.field.reached(q, state):
            return np.zeros_like(q)
        dq = (self.field.step(q, state) - q) / self.period
        ratio = float(np.max(np.abs(dq) / self.velocity_limit))
        return dq / ratio if ratio > 1.0 else dq

    def reached(self, q: np.ndarray) -> bool:
        """True when ``q`` is at the goal within the planner's tolerance."""
        state, points = self.field.evaluate(np.asarray(q, dtype=float))
        return self.field.reached(np.asarray(q, dtype=float), state, points)


def obstacles_at(obstacles: Sequence[Obstacle], t: float) -> list[Obstacle]:
    """The obstacles placed where their motion puts them at time ``t`` (s), as static ones.

    Static obstacles are returned as they are (the same objects), so a controller fed this list
    every period keeps their query structures (a point cloud's tree is not rebuilt)."""
    out = []
    for obs in obstacles:
        if not obs.is_moving:
            out.append(obs)
            continue
        pose = obs.placement_at(t)
        quat = _quaternion_xyzw(pose.rotation)
        out.append(dataclasses.replace(obs, position=np.array(pose.translation),
                                       quaternion_xyzw=quat, velocity=None,
                                       angular_velocity=None, waypoints=None))
    return out


def _quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    quat = pin.Quaternion(rotation)
    return np.array([quat.x, quat.y, quat.z, quat.w])
