"""From a path to a trajectory: corner smoothing, time parameterization, export (the shortcutter
is :mod:`apf3d.planning.shortcut`: a planner uses it too)."""

from apf3d.trajectory.smoothing import (
    DEFAULT_CORNER_RADIUS,
    FALLBACK_CLEARANCE,
    MovingObstacleRetimingError,
    TrajectoryChoice,
    TrajectoryError,
    choose_trajectory,
    make_trajectory,
    resolve_acceleration_limits,
    simplify,
    smooth,
)
from apf3d.trajectory.timing import (
    DEFAULT_ACCELERATION_LIMITS,
    DEFAULT_GRID_STEP,
    DEFAULT_MAX_DEVIATION,
    LIMIT_SAFETY_FACTOR,
    TimeParameterizationError,
    Trajectory,
    time_parameterize,
)

__all__ = [
    "DEFAULT_ACCELERATION_LIMITS",
    "DEFAULT_CORNER_RADIUS",
    "DEFAULT_GRID_STEP",
    "DEFAULT_MAX_DEVIATION",
    "FALLBACK_CLEARANCE",
    "LIMIT_SAFETY_FACTOR",
    "MovingObstacleRetimingError",
    "TimeParameterizationError",
    "Trajectory",
    "TrajectoryChoice",
    "TrajectoryError",
    "choose_trajectory",
    "make_trajectory",
    "resolve_acceleration_limits",
    "simplify",
    "smooth",
    "time_parameterize",
]
