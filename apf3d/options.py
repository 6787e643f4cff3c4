"""Planner options: one frozen value, checked when built, shared by the scene loader and the
planners (the loader checks a scene's ``[planner]`` table through it, without importing a planner).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from apf3d.exceptions import InvalidParameter

#: Control-point modes of :class:`PlannerOptions` (see :mod:`apf3d.planning.apf`).
CONTROL_POINT_MODES = ("nearest", "paper")
#: Local-minimum escape strategies, in their default order (see :mod:`apf3d.planning.escape`).
ESCAPE_STRATEGIES = ("route", "virtual_target", "virtual_obstacle", "random_walk")
#: Largest magnitude of a numeric option (``seed`` excepted): larger values are mistakes, and
#: overflow deques, clocks and counts (``progress_window = 2**63``).
MAX_OPTION = 10**9
#: Seeds are integers in ``[0, MAX_SEED)`` (``np.random.default_rng`` refuses negative ones).
MAX_SEED = 2**64


@dataclass(frozen=True)
class PlannerOptions:
    """Options of the APF planner. Units: m, rad.

    Attributes:
        control_points: ``"nearest"`` or ``"paper"`` (see the module docstring).
        attractive_gain: K_att of eq. 1.
        joint_attractive_gain: for joint goals, a joint-space term ``1/2 K_q |q - q_goal|^2``
            added to the workspace attraction: the workspace points pin the configuration down
            only weakly near the goal (a wrist rotation barely moves them), so without it the
            last centimetres converge slowly; 0 disables (the paper's pure workspace field).
        conic_distance: d* (m): quadratic attraction inside, conic beyond.
        repulsive_gain: K_rep of eq. 5.
        influence_distance: Q* (m) of eq. 5.
        self_repulsive_gain: K_rep between the robot's own links.
        self_influence_distance: Q* (m) between the robot's own links; 0 disables.
        step_gain: alpha of eq. 22 (rad per unit moment).
        max_step: largest joint motion (rad, infinity norm) of one iteration. With moving
            obstacles every row is a clock tick, and the step is also capped at
            ``dt`` times the robot's smallest joint velocity limit.
        max_iterations: criterion c of Table I.
        joint_tolerance: a joint goal is reached within this (rad, infinity norm).
        position_tolerance: a position goal is reached within this (m).
        orientation_tolerance: an orientation goal is reached within this (rad).
        stall_step: criterion b: the moment is said to vanish when ``alpha |M|`` (rad,
            infinity norm) falls below this.
        joint_limit_margin: rho (rad): the joint-limit barrier acts this close to a limit.
        joint_limit_gain: K_lim of the joint-limit barrier.
        goal_repulsion_scaling: for joint goals, repulsion is multiplied by
            ``min(1, |q - q_goal| / this)`` (rad); 0 disables.
        goal_repulsion_distance: for position goals, repulsion is multiplied by
            ``min(1, |p_ee - p_goal| / this)`` (m), so the field vanishes at the goal and a goal
            near an obstacle stays reachable (after Ge and Cui, 2000); 0 disables.
        goal_connect: for joint goals, try the straight segment to the goal when the arm has
            come closer; taken when collision-free.
        connect_clearance: a straight connecting segment must keep this clearance (m), or the
            clearance of its two ends if they are closer than that.
        orientation_point_offset: distance (m) of the two hand-frame attraction points from the
            end effector.
        dt: planner clock (s): row ``k`` of the path is at ``t = k dt`` and sees the moving
            obstacles there.
        bidirectional: for joint goals, also descend from the goal towards the start and join
            the two fronts with a collision-free straight segment.
        escapes: local-minimum escape strategies, tried in this order, cyclically (see
            :mod:`apf3d.planning.escape`); empty for the paper's plain APF.
        max_escapes: most escapes of one run.
        route_start: when ``route`` is among the escapes and the straight line of the hand
            from its start to its goal position passes within the route's clearance of an
            obstacle, follow the hand's workspace route first (before any descent; see
            :class:`apf3d.planning.escape.Route`).
        progress_window: iterations without 2 % progress in goal distance that count as a
            local minimum (also the oscillation window).
        validate: validate the path on the exact geometry (``success`` requires it).
        seed: seed of every random choice (escapes), an integer in ``[0, 2**64)``.

    Every other number must be finite and at most :data:`MAX_OPTION` (1e9) in magnitude.
    """

    control_points: str = "nearest"
    attractive_gain: float = 1.0
    joint_attractive_gain: float = 0.3
    conic_distance: float = 0.3
    repulsive_gain: float = 0.0005
    influence_distance: float = 0.1
    self_repulsive_gain: float = 0.0005
    self_influence_distance: float = 0.02
    step_gain: float = 0.5
    max_step: float = 0.03
    max_iterations: int = 8000
    joint_tolerance: float = 0.01
    position_tolerance: float = 0.005
    orientation_tolerance: float = 0.02
    stall_step: float = 1e-4
    joint_limit_margin: float = 0.1
    joint_limit_gain: float = 1e-4
    goal_repulsion_scaling: float = 0.5
    goal_repulsion_distance: float = 0.2
    goal_connect: bool = True
    connect_clearance: float = 0.005
    orientation_point_offset: float = 0.1
    dt: float = 0.01
    bidirectional: bool = True
    escapes: tuple[str, ...] = ESCAPE_STRATEGIES
    max_escapes: int = 12
    route_start: bool = False
    progress_window: int = 60
    validate: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if self.control_points not in CONTROL_POINT_MODES:
            raise InvalidParameter(
                f"control_points must be one of {', '.join(CONTROL_POINT_MODES)}, "
                f"got {self.control_points!r}")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.type in ("float", "int") and (isinstance(value, bool)
                                              or not isinstance(value, int | float)):
                raise InvalidParameter(f"{f.name} must be a number, got {value!r}")
            if f.type == "bool" and not isinstance(value, bool):
                raise InvalidParameter(f"{f.name} must be true or false, got {value!r}")
            if f.type == "int" and not isinstance(value, int):
                raise InvalidParameter(f"{f.name} must be an integer, got {value!r}")
            if f.type == "float" and not _finite(value):
                raise InvalidParameter(f"{f.name} must be finite, got {value!r}")
            if f.type in ("float", "int") and f.name != "seed" and abs(value) > MAX_OPTION:
                raise InvalidParameter(f"{f.name} must be at most {MAX_OPTION:.0e} in magnitude, "
                                       f"got {value!r}")
        if not 0 <= self.seed < MAX_SEED:
            raise InvalidParameter(f"seed must be an integer in [0, 2**64), got {self.seed!r}")
        for name in ("attractive_gain", "conic_distance", "influence_distance", "step_gain",
                     "max_step", "max_iterations", "joint_tolerance", "position_tolerance",
                     "orientation_tolerance", "orientation_point_offset", "dt"):
            if getattr(self, name) <= 0:
                raise InvalidParameter(f"{name} must be positive, got {getattr(self, name)!r}")
        self._check_escapes()
        for name in ("joint_attractive_gain", "repulsive_gain", "self_repulsive_gain",
                     "self_influence_distance",
                     "stall_step", "joint_limit_margin", "joint_limit_gain",
                     "goal_repulsion_scaling", "goal_repulsion_distance",
                     "connect_clearance"):
            if getattr(self, name) < 0:
                raise InvalidParameter(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def _check_escapes(self) -> None:
        if not isinstance(self.escapes, list | tuple) or \
                not all(isinstance(e, str) for e in self.escapes):
            raise InvalidParameter(f"escapes must be a list of names of "
                                   f"{', '.join(ESCAPE_STRATEGIES)}, got {self.escapes!r}")
        object.__setattr__(self, "escapes", tuple(self.escapes))
        for name in self.escapes:
            if name not in ESCAPE_STRATEGIES:
                raise InvalidParameter(f"unknown escape strategy {name!r}; valid: "
                                       f"{', '.join(ESCAPE_STRATEGIES)}")
        if self.max_escapes < 0 or self.progress_window < 1:
            raise InvalidParameter("max_escapes must be >= 0 and progress_window >= 1")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: PlannerOptions | None = None
                     ) -> PlannerOptions:
        """Options from a dict (e.g. a scene's ``[planner]`` table); unknown keys raise."""
        valid = {f.name for f in dataclasses.fields(cls)}
        for key in values:
            if key not in valid:
                raise InvalidParameter(
                    f"unknown planner option {key!r}; valid options: {', '.join(sorted(valid))}")
        values = dict(values)
        if isinstance(values.get("escapes"), list):
            values["escapes"] = tuple(values["escapes"])
        return dataclasses.replace(base or cls(), **values)


def _finite(value: float) -> bool:
    """math.isfinite for any int or float (an int beyond the float range is not finite)."""
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False
