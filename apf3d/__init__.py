"""apf3d: whole-arm obstacle avoidance for real manipulators with an improved artificial
potential field (workspace potentials, control points on the arm, ``M = sum J_i^T F_i``)."""

from apf3d.exceptions import (
    Apf3dError,
    DimensionMismatch,
    FrameNotFound,
    InvalidParameter,
    RobotNotFound,
    SceneError,
    StartInCollision,
)
from apf3d.planner import PlannerOptions, PotentialField, plan
from apf3d.result import PlanResult, PlanStatus, Validation
from apf3d.robot import ControlPoint, Robot
from apf3d.scene import Goal, Obstacle, Scene, load_any, load_problem_set, load_scene
from apf3d.validate import validate_path

__version__ = "0.1.0"

__all__ = [
    "Apf3dError",
    "ControlPoint",
    "DimensionMismatch",
    "FrameNotFound",
    "Goal",
    "InvalidParameter",
    "Obstacle",
    "PlanResult",
    "PlanStatus",
    "PlannerOptions",
    "PotentialField",
    "Robot",
    "RobotNotFound",
    "Scene",
    "SceneError",
    "StartInCollision",
    "Validation",
    "__version__",
    "load_any",
    "load_problem_set",
    "load_scene",
    "plan",
    "validate_path",
]
