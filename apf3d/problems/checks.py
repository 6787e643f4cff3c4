"""The checks of a problem (start, goal, obstacles, start and goal collisions), one copy shared by
the scene loader and by :func:`apf3d.plan` (for scenes built in Python).

Each ``*_problem`` function returns the first problem it finds as ``(key, reason)``, or None;
the loader raises it as ``SceneError(file, key, reason)``, :func:`checked_scene` as
``InvalidParameter("key: reason")``. They check values already parsed into numbers (the loader
names a wrong type at its own key first); :func:`checked_scene` turns Python values into arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from apf3d.collision.validate import CollisionChecker
from apf3d.exceptions import GoalInCollision, InvalidParameter, StartInCollision
from apf3d.geometry.camera import unit_quaternion as unit_quaternion  # one copy, re-exported
from apf3d.geometry.obstacle import (
    MAX_SCALE,
    MIN_SCALE,
    OBSTACLE_TYPES,
    SIZE_KEYS,
    Obstacle,
    cloud_problem,
    out_of_bounds,
)
from apf3d.problems.scene import Goal, Scene
from apf3d.robots.robot import Robot

#: A problem found by a check: (key, reason).
Problem = tuple[str, str]


# ---------------------------------------------------------------------- values
def quaternion_problem(quat: npt.ArrayLike, key: str) -> Problem | None:
    """A zero quaternion (see :func:`unit_quaternion`) at ``key``."""
    return (key, "zero quaternion") if unit_quaternion(quat) is None else None


def configuration_problem(robot: Robot, q: np.ndarray, key: str) -> Problem | None:
    """The first joint of ``q`` (nq finite numbers) outside the limits, at ``key[j]``."""
    outside = robot.first_outside_limits(q)
    if outside is None:
        return None
    (j,) = outside
    return f"{key}[{j}]", robot.outside_limits_message(j, float(q[j]))


def goal_problem(robot: Robot, goal: Goal) -> Problem | None:
    """Exactly one of ``q`` and ``position``, an orientation only with a position, ``q`` inside
    the limits, a non-zero orientation."""
    if (goal.q is None) == (goal.position is None):
        return "goal", "give exactly one of goal.q and goal.position"
    if goal.q is not None:
        if goal.orientation_xyzw is not None:
            return "goal.orientation_xyzw", "only allowed with goal.position"
        return configuration_problem(robot, goal.q, "goal.q")
    if goal.orientation_xyzw is not None:
        return quaternion_problem(goal.orientation_xyzw, "goal.orientation_xyzw")
    return None


def scale_problem(scale: np.ndarray) -> Problem | None:
    """Mesh scale factors: positive and within [:data:`MIN_SCALE`, :data:`MAX_SCALE`]."""
    for i, s in enumerate(np.asarray(scale, dtype=float).tolist()):
        if not s > 0:
            return f"scale[{i}]", f"must be positive, got {s!r}"
        if not MIN_SCALE <= s <= MAX_SCALE:
            return f"scale[{i}]", f"must be within [{MIN_SCALE:.0e}, {MAX_SCALE:.0e}], got {s:.6g}"
    return None


def obstacle_problem(obs: Obstacle) -> Problem | None:
    """A known type, a non-zero quaternion, finite positive sizes, a mesh file and a sane scale,
    a point cloud's points and radius (:func:`~apf3d.geometry.obstacle.cloud_problem`),
    and values within the scene's bounds (:func:`apf3d.geometry.obstacle.out_of_bounds`); keys
    relative to the obstacle (``radius``, ``half_extents[1]``)."""
    bad = type_problem(obs.type)
    if bad is not None:
        return bad
    if obs.type == "pointcloud":
        return cloud_problem(obs)
    quat = _floats(obs.quaternion_xyzw, (4,))
    if quat is None:
        return "quaternion_xyzw", f"must be 4 finite numbers, got {obs.quaternion_xyzw!r}"
    bad = quaternion_problem(quat, "quaternion_xyzw")
    for key in SIZE_KEYS[obs.type]:
        bad = bad or _size_problem(obs, key)
    if bad is None and obs.type == "mesh":
        scale = _floats(obs.scale, (3,))
        bad = scale_problem(scale) if scale is not None else \
            ("scale", f"must be 3 finite numbers, got {obs.scale!r}")
    return bad or out_of_bounds(obs)


def type_problem(kind: object) -> Problem | None:
    """An obstacle type that is not one of :data:`~apf3d.geometry.obstacle.OBSTACLE_TYPES`."""
    if kind in OBSTACLE_TYPES:
        return None
    return "type", f"unknown obstacle type {kind!r}; valid types: {', '.join(OBSTACLE_TYPES)}"


def _size_problem(obs: Obstacle, key: str) -> Problem | None:
    value = getattr(obs, key)
    if key == "file":
        return None if value is not None else ("file", "missing (required for a mesh)")
    arr = _floats(value, (3,) if key == "half_extents" else ())
    if arr is None:
        n = "3 finite numbers" if key == "half_extents" else "a finite number"
        return key, f"must be {n}, got {value!r}"
    for i, v in enumerate(arr.ravel().tolist()):
        if not v > 0:
            return (f"{key}[{i}]" if arr.ndim else key), f"must be positive, got {v!r}"
    return None


def duplicate_name(obstacles: Sequence[Obstacle]) -> tuple[int, str] | None:
    """The index of the first obstacle whose name an earlier one has, and the reason."""
    seen: set[str] = set()
    for i, obs in enumerate(obstacles):
        if obs.name in seen:
            return i, f"duplicate obstacle name {obs.name!r}"
        seen.add(obs.name)
    return None


def _floats(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``value`` as finite floats of ``shape``, or None."""
    if isinstance(value, str | bytes):
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    return arr if arr.shape == shape and bool(np.all(np.isfinite(arr))) else None


# ---------------------------------------------------------------------- scenes built in Python
def checked_scene(scene: Scene) -> Scene:
    """``scene`` with its start and goal as float arrays, after the checks a scene file gets.

    Raises:
        InvalidParameter: ``"key: reason"`` of the first problem (``"obstacle NAME: key:
            reason"`` for an obstacle).
    """
    robot = scene.robot
    start = robot.check_configuration(scene.start, "start")
    goal = _goal_arrays(robot, scene.goal)
    _raise(goal_problem(robot, goal))
    for obs in scene.obstacles:
        _raise(obstacle_problem(obs), f"obstacle {obs.name}: ")
    dup = duplicate_name(scene.obstacles)
    if dup is not None:
        _raise((f"obstacles[{dup[0]}].name", dup[1]))
    return dataclasses.replace(scene, start=start, goal=goal)


def _goal_arrays(robot: Robot, goal: Goal) -> Goal:
    """The goal's values as float arrays (goal_problem names a goal with both or neither)."""
    if (goal.q is None) == (goal.position is None):
        return goal
    if goal.q is not None:
        goal = dataclasses.replace(goal, q=robot.check_configuration(goal.q, "goal.q"))
    else:
        goal = dataclasses.replace(goal, position=_vector(goal.position, 3, "goal.position"))
    if goal.orientation_xyzw is not None:
        orientation = _vector(goal.orientation_xyzw, 4, "goal.orientation_xyzw")
        goal = dataclasses.replace(goal, orientation_xyzw=orientation)
    return goal


def _vector(value: Any, n: int, what: str) -> np.ndarray:
    arr = _floats(value, (n,))
    if arr is None:
        raise InvalidParameter(f"{what} must be {n} finite numbers, got {value!r}")
    return arr


def _raise(problem: Problem | None, prefix: str = "") -> None:
    if problem is not None:
        raise InvalidParameter(f"{prefix}{problem[0]}: {problem[1]}")


# ---------------------------------------------------------------------- collisions
def check_endpoints(scene: Scene, start_key: str = "start", goal_key: str = "goal.q") -> None:
    """Check on the exact geometry that the start (at t = 0) and a joint goal (against the
    static obstacles: when the arm gets there, moving ones may be elsewhere) are collision-free.

    Args:
        scene: the problem.
        start_key, goal_key: the keys the errors name (``problems[3].start`` in a problem set).

    Raises:
        StartInCollision: the start collides (names the link and the obstacle or other link).
        GoalInCollision: the joint goal collides. Both are
            :class:`~apf3d.exceptions.EndpointInCollision`.
    """
    checker = CollisionChecker(scene.robot, scene.obstacles)
    checker.set_time(0.0)
    _raise_hit(scene, StartInCollision, start_key, "start", checker.first_collision(scene.start))
    if scene.goal.q is None:
        return
    if checker.has_moving_obstacles:
        checker = CollisionChecker(scene.robot, [o for o in scene.obstacles if not o.is_moving])
    _raise_hit(scene, GoalInCollision, goal_key, "goal", checker.first_collision(scene.goal.q))


def _raise_hit(scene: Scene, error: type[StartInCollision | GoalInCollision], key: str,
               what: str, hit: tuple[str, str, bool] | None) -> None:
    if hit is None:
        return
    link, other, is_self = hit
    raise error(str(scene.source) if scene.source else scene.name, key,
                f"{what} configuration is in collision: link {link} collides with "
                f"{'link' if is_self else 'obstacle'} {other}")
