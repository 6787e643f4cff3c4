"""The problem values: :class:`Scene` (a robot, a start, a goal, obstacles) and :class:`Goal`.
Files become scenes in :mod:`apf3d.problems.loading`; the checks are :mod:`apf3d.problems.checks`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.geometry.obstacle import Obstacle as Obstacle  # its old home: apf3d.problems.scene
from apf3d.robots.robot import Robot


@dataclass(frozen=True, eq=False)
class Goal:
    """A joint goal ``q`` (rad), or an end-effector position goal (m) with optional orientation."""

    q: np.ndarray | None = None
    position: np.ndarray | None = None
    orientation_xyzw: np.ndarray | None = None

    @property
    def is_joint_goal(self) -> bool:
        """True for a joint-space goal."""
        return self.q is not None


@dataclass(frozen=True, eq=False)
class Scene:
    """One planning problem: a robot, a start, a goal and obstacles.

    Attributes:
        name: scene name.
        robot: the robot.
        start: start configuration (rad), shape (nq,).
        goal: the goal.
        obstacles: the obstacles.
        planner: planner option overrides from the file (names of ``PlannerOptions`` fields).
        source: the file the scene was read from, if any.
        set_name: name of the problem set the scene belongs to (problem-set/1 ``scene``).
    """

    name: str
    robot: Robot
    start: np.ndarray
    goal: Goal
    obstacles: tuple[Obstacle, ...] = ()
    planner: Mapping[str, Any] = field(default_factory=dict)
    source: Path | None = None
    set_name: str = ""
