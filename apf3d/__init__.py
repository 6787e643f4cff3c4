"""apf3d: whole-arm obstacle avoidance for real manipulators with an improved artificial
potential field (workspace potentials, control points on the arm, ``M = sum J_i^T F_i``).

The names below are the public API; the subpackages (``robots``, ``problems``, ``geometry``,
``collision``, ``planning``, ``trajectory``, ``viz``, ``tools``) hold the rest (ARCHITECTURE.md).
"""

import warnings as _warnings
from typing import Any as _Any

from apf3d import _compat
from apf3d.collision.validate import validate_path
from apf3d.exceptions import (
    Apf3dError,
    DimensionMismatch,
    EndpointInCollision,
    FrameNotFound,
    GoalInCollision,
    InvalidParameter,
    RobotNotFound,
    SceneError,
    StartInCollision,
)
from apf3d.geometry.obstacle import Obstacle
from apf3d.options import PlannerOptions
from apf3d.planning.apf import plan
from apf3d.planning.hybrid import plan_hybrid
from apf3d.planning.reactive import ReactiveController
from apf3d.planning.rrtconnect import plan_rrtconnect
from apf3d.problems.loading import load_any, load_problem_set, load_scene
from apf3d.problems.scene import Goal, Scene
from apf3d.result import Collision, EscapeEvent, PlanResult, PlanStatus, Validation
from apf3d.robots.robot import ControlPoint, Robot
from apf3d.trajectory.smoothing import TrajectoryError, make_trajectory
from apf3d.trajectory.timing import TimeParameterizationError, Trajectory

__version__ = "0.2.0"

_compat.install()

__all__ = [
    "Apf3dError",
    "Collision",
    "ControlPoint",
    "DimensionMismatch",
    "EndpointInCollision",
    "EscapeEvent",
    "FrameNotFound",
    "Goal",
    "GoalInCollision",
    "InvalidParameter",
    "Obstacle",
    "PlanResult",
    "PlanStatus",
    "PlannerOptions",
    "ReactiveController",
    "Robot",
    "RobotNotFound",
    "Scene",
    "SceneError",
    "StartInCollision",
    "TimeParameterizationError",
    "Trajectory",
    "TrajectoryError",
    "Validation",
    "__version__",
    "load_any",
    "load_problem_set",
    "load_scene",
    "make_trajectory",
    "plan",
    "plan_hybrid",
    "plan_rrtconnect",
    "validate_path",
]


def __getattr__(name: str) -> _Any:
    """``apf3d.PotentialField`` (internal mutable state) left the top level in 0.2."""
    if name == "PotentialField":
        _warnings.warn("apf3d.PotentialField moved to apf3d.planning.potential.PotentialField "
                       "(internal planner state, not part of the public API)",
                       DeprecationWarning, stacklevel=2)
        from apf3d.planning import potential

        return potential.PotentialField
    raise AttributeError(f"module 'apf3d' has no attribute {name!r}")
