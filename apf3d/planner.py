"""The improved APF planner of the paper, on real arms in 3D.

One iteration (the paper's Table I): kinematics and joint Jacobians, nearest points to the
obstacles, forces at the control points, ``M = sum_i J_i^T F_i`` (eq. 15-21), and the batch update
``q <- q + alpha M`` (eq. 22) with a bounded step, clamped into the joint limits.

Control points (``PlannerOptions.control_points``):

* ``"nearest"`` (default): the exact nearest point of every link's convex geometry to every nearby
  obstacle, from coal, plus the end effector for attraction. This closes the gap of the paper's
  Fig. 2, where a link passes through an obstacle between two control points.
* ``"paper"``: the paper's set, every joint origin, every link midpoint and the end effector.

Attraction: for a position goal only the end effector is attracted (the paper's policy, eq. 17-19;
with an orientation, two extra points on the hand frame are attracted too). For a joint goal the
goal is a full configuration, so every attraction point ``p_i`` is attracted to its own goal
position ``p_i(q_goal)`` (eq. 1 applied to all points): the joint origins, link midpoints, the end
effector and two points on the hand frame, which together pin down the configuration.

Two improvements over the paper for joint goals, both documented options: the repulsion is scaled
down near the goal (goals a few millimetres from an obstacle stay reachable), and the straight
joint-space segment to the goal is tried whenever the arm has come closer, and taken when it is
collision-free.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numba import njit

from apf3d import fields
from apf3d.distance import CONTROL_POINT_MODES, Contacts, DistanceModel, world_points
from apf3d.escape import ESCAPE_STRATEGIES, EscapeContext, MinimumDetector, make_strategies
from apf3d.exceptions import InvalidParameter
from apf3d.result import EscapeEvent, PlanResult, PlanStatus, Validation
from apf3d.robot import ControlPoint, Robot
from apf3d.scene import Goal, Obstacle, Scene, out_of_bounds

logger = logging.getLogger(__name__)

#: Smallest step scale of the backtracking line search.
MIN_STEP_SCALE = 1.0 / 64.0
#: Samples of a straight segment per compiled broad-phase call (``segment_is_free``).
SCREEN_BLOCK = 16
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
            :mod:`apf3d.escape`); empty for the paper's plain APF.
        max_escapes: most escapes of one run.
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
        make_strategies(self.escapes)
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


class FieldState(NamedTuple):
    """The field at one configuration.

    Attributes:
        moment: M (eq. 15) plus the joint-limit force, shape (nq,).
        potential: total potential.
        clearance: minimum robot-obstacle distance (m).
        goal_distance: distance to the goal (m or rad).
        contacts: the nearest points that were computed.
        repulsion: the repulsion's potential without the near-goal scaling (the same for every
            field with these obstacles and options, whatever its goal).
    """

    moment: np.ndarray
    potential: float
    clearance: float
    goal_distance: float
    contacts: Contacts
    repulsion: float = 0.0


class PotentialField:
    """The total potential of one problem: attraction to the goal, repulsion, joint limits.

    Args:
        robot: the robot.
        obstacles: the obstacles.
        goal: the goal.
        options: planner options.
        distance: a distance model of the same robot, obstacles and distance options to share
            (e.g. with the reverse descent's field); None builds one.
    """

    def __init__(self, robot: Robot, obstacles, goal: Goal, options: PlannerOptions,
                 distance: DistanceModel | None = None) -> None:
        self.robot = robot
        self.options = options
        self.goal = goal
        self.distance = distance if distance is not None else DistanceModel(
            robot, obstacles, options.control_points, options.influence_distance,
            options.self_influence_distance if options.self_repulsive_gain > 0 else 0.0)
        self.lower, self.upper = robot.lower, robot.upper
        points = self._attraction_points(goal)
        self._att_joint = np.array([p.joint for p in points], dtype=np.int64)
        self._att_offset = np.array([p.offset for p in points])
        self._att_goal = self._goal_positions(goal)
        self._ee_index = len(points) - 1 if goal.is_joint_goal else 0
        self._ee_data = robot.model.createData()
        vlim = np.asarray(robot.velocity_limit, dtype=float)
        vlim = vlim[np.isfinite(vlim) & (vlim > 0)]
        #: largest step of one clock tick with moving obstacles (rad): dt times the smallest
        #: joint velocity limit
        self._tick_step = options.dt * float(vlim.min()) if vlim.size else np.inf
        self._q_goal = np.zeros(0) if goal.q is None else np.asarray(goal.q, dtype=float)
        self._repulsion_scaling = (options.goal_repulsion_scaling if goal.q is not None
                                   else options.goal_repulsion_distance)
        #: A temporary end-effector attractor (escape strategy), with its gain.
        self.virtual_target: np.ndarray | None = None
        self.virtual_gain = options.attractive_gain
        #: Temporary joint-space repulsors (q*, radius rad, gain) (escape strategy).
        self.virtual_obstacles: list[tuple[np.ndarray, float, float]] = []

    # ------------------------------------------------------------------ set-up
    def _orientation_points(self) -> list[ControlPoint]:
        frame = self.robot.model.frames[self.robot.end_effector_id]
        d = self.options.orientation_point_offset
        return [ControlPoint(f"ee{axis}", int(frame.parentJoint), frame.placement.act(vec))
                for axis, vec in (("x", np.array([d, 0.0, 0.0])), ("y", np.array([0.0, d, 0.0])))]

    def _attraction_points(self, goal: Goal) -> list[ControlPoint]:
        ee = self.robot.control_points[-1]
        if goal.is_joint_goal:
            return [*self.robot.control_points[:-1], *self._orientation_points(), ee]
        if goal.orientation_xyzw is not None:
            return [ee, *self._orientation_points()]
        return [ee]

    def _goal_positions(self, goal: Goal) -> np.ndarray:
        if goal.q is not None:
            self.distance.update(goal.q)
            return self._points()
        targets = [np.asarray(goal.position, dtype=float)]
        if goal.orientation_xyzw is not None:
            import pinocchio as pin

            x, y, z, w = goal.orientation_xyzw
            pose = pin.SE3(pin.Quaternion(w, x, y, z).matrix(), targets[0])
            d = self.options.orientation_point_offset
            targets += [pose.act(np.array([d, 0.0, 0.0])), pose.act(np.array([0.0, d, 0.0]))]
        return np.array(targets)

    def _points(self) -> np.ndarray:
        """World positions of the attraction points after ``distance.update``."""
        return world_points(self.distance.homogeneous, self._att_joint, self._att_offset)

    # ------------------------------------------------------------------ evaluation
    def set_time(self, t: float) -> None:
        """Place the moving obstacles at time ``t`` (s)."""
        self.distance.set_time(t)

    @property
    def dynamic(self) -> bool:
        """True when some obstacle moves."""
        return self.distance.has_moving_obstacles

    def end_effector(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position (m) and z axis of the end effector at ``q``."""
        import pinocchio as pin

        pin.framesForwardKinematics(self.robot.model, self._ee_data, q)
        pose = self._ee_data.oMf[self.robot.end_effector_id]
        return np.array(pose.translation), np.array(pose.rotation[:, 2])

    def virtual_reached(self, q: np.ndarray, tolerance: float = 0.02) -> bool:
        """The end effector is within ``tolerance`` (m) of the virtual target."""
        if self.virtual_target is None:
            return False
        return bool(np.linalg.norm(self.end_effector(q)[0] - self.virtual_target) <= tolerance)

    def _attraction(self, points: np.ndarray) -> tuple[np.ndarray, float]:
        opts = self.options
        if self.virtual_target is None:
            return fields.attractive(points - self._att_goal, opts.attractive_gain,
                                     opts.conic_distance)
        # Escape: only the end effector is attracted, to the virtual target.
        force = np.zeros_like(points)
        k = self._ee_index
        f_ee, u = fields.attractive(points[k:k + 1] - self.virtual_target, self.virtual_gain,
                                    opts.conic_distance)
        force[k] = f_ee[0]
        return force, u

    def _virtual_obstacle_force(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        force = np.zeros_like(q)
        total = 0.0
        for center, radius, gain in self.virtual_obstacles:
            diff = q - center
            dist = float(np.linalg.norm(diff))
            if dist >= radius:
                continue
            d = max(dist, 1e-3)
            mag, u = fields.repulsive(np.array([d]), gain, radius)
            force += mag[0] * diff / d
            total += u
        return force, total

    def goal_distance(self, q: np.ndarray, points: np.ndarray) -> float:
        """Joint goals: |q - q_goal|_inf (rad); position goals: end-effector distance (m)."""
        if self.goal.q is not None:
            return float(np.abs(q - self.goal.q).max())
        return float(np.linalg.norm(points[0] - self._att_goal[0]))

    def reached(self, q: np.ndarray, state: FieldState, points: np.ndarray | None = None) -> bool:
        """Criterion a: the goal is reached within tolerance."""
        opts = self.options
        if self.goal.q is not None:
            return state.goal_distance <= opts.joint_tolerance
        if state.goal_distance > opts.position_tolerance:
            return False
        if self.goal.orientation_xyzw is None or points is None:
            return True
        err = np.linalg.norm(points[1:] - self._att_goal[1:], axis=1).max()
        return bool(err <= opts.orientation_tolerance * opts.orientation_point_offset)

    def evaluate(self, q: np.ndarray) -> tuple[FieldState, np.ndarray]:
        """The field at ``q``; also returns the attraction points' world positions."""
        self.distance.update(q)
        points = self._points()
        return self.field_state(q, points, self.distance.contacts()), points

    def field_state(self, q: np.ndarray, points: np.ndarray, contacts: Contacts) -> FieldState:
        """The field at ``q`` from the attraction points' positions and the contacts (the part
        of :meth:`evaluate` after kinematics and distances)."""
        opts = self.options
        dm = self.distance
        if self.virtual_target is None and not self.virtual_obstacles:
            # the common case in one compiled call (the same sums as below, in one kernel)
            moment, potential, u_rep1, goal_distance, clearance = fields.field(
                dm.jacobian, dm.support, points, self._att_goal, self._att_joint,
                opts.attractive_gain, opts.conic_distance, contacts.distance, contacts.normal,
                contacts.point, contacts.joint, contacts.other, contacts.other_joint,
                contacts.is_self, contacts.lower_bound, opts.repulsive_gain,
                opts.self_repulsive_gain, opts.influence_distance, opts.self_influence_distance,
                q, self.lower, self.upper, opts.joint_limit_margin, opts.joint_limit_gain,
                self._q_goal, opts.joint_attractive_gain, self._repulsion_scaling)
            return FieldState(moment, potential, clearance, goal_distance, contacts, u_rep1)
        f_att, u_att = self._attraction(points)
        goal_distance = self.goal_distance(q, points)
        jac = dm.jacobian
        moment = fields.joint_moment(jac, dm.support, points, f_att, self._att_joint)
        u_rep = u_rep1 = 0.0
        if contacts.pair.size:
            u_rep, u_rep1 = fields.repulsion_moment(
                jac, dm.support, contacts.distance, contacts.normal, contacts.point,
                contacts.joint, contacts.other, contacts.other_joint, contacts.is_self,
                (opts.repulsive_gain, opts.self_repulsive_gain),
                (opts.influence_distance, opts.self_influence_distance), moment,
                self._goal_scale(q, goal_distance))
        f_lim, u_lim = self._joint_space(q)
        return FieldState(moment + f_lim, u_att + u_rep + u_lim, contacts.clearance,
                          goal_distance, contacts, u_rep1)

    def _joint_space(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """Force and potential of the joint-space terms: limits, virtual obstacles and the
        joint-space attraction to a joint goal."""
        opts = self.options
        f_lim, u_lim = fields.joint_limit(q, self.lower, self.upper, opts.joint_limit_margin,
                                          opts.joint_limit_gain)
        if self.virtual_obstacles:
            f_virt, u_virt = self._virtual_obstacle_force(q)
            f_lim, u_lim = f_lim + f_virt, u_lim + u_virt
        if self.goal.q is not None and self.virtual_target is None and opts.joint_attractive_gain:
            err = q - self.goal.q
            f_lim -= opts.joint_attractive_gain * err
            u_lim += 0.5 * opts.joint_attractive_gain * float(err @ err)
        return f_lim, u_lim

    def potential_at(self, q: np.ndarray, repulsion: float) -> tuple[float, float]:
        """(potential, goal distance) at ``q`` given the repulsion's potential there at full
        gain (``FieldState.repulsion`` of any field with the same obstacles and options): no
        distance query, only kinematics."""
        self.distance.update(q)
        points = self._points()
        _, u_att = self._attraction(points)
        goal_distance = self.goal_distance(q, points)
        scale = self._goal_scale(q, goal_distance) if repulsion else 0.0
        return u_att + scale * repulsion + self._joint_space(q)[1], goal_distance

    def _goal_scale(self, q: np.ndarray, goal_distance: float) -> float:
        """Repulsion factor that vanishes at the goal (1 far from it)."""
        if self.goal.q is not None:
            scale = self.options.goal_repulsion_scaling
            dist = float(np.linalg.norm(q - self.goal.q))
        else:
            scale = self.options.goal_repulsion_distance
            dist = goal_distance
        return 1.0 if scale <= 0 else min(1.0, dist / scale)

    def step(self, q: np.ndarray, state: FieldState, scale: float = 1.0) -> np.ndarray:
        """The bounded batch update of eq. 22, clamped into the joint limits.

        ``scale`` (<= 1) shortens the step; the planner halves it when a step would raise the
        potential (a backtracking line search), so the descent settles instead of oscillating.
        """
        opts = self.options
        cap = min(opts.max_step, self._tick_step) if self.dynamic else opts.max_step
        return _bounded_step(q, state.moment, opts.step_gain * scale, cap * scale,
                             self.lower, self.upper)

    # ------------------------------------------------------------------ straight segments
    def segment_is_free(self, qa: np.ndarray, qb: np.ndarray, resolution: float,
                        t0: float | None = None, margin: float = 0.0) -> bool:
        """True when no sample of the straight segment, every ``resolution`` (rad, the samples
        of :func:`segment_samples`), brings a pair closer than ``margin`` (m).

        With moving obstacles and ``t0`` given, sample ``k`` is checked at ``t0 + (k+1) dt``
        (each sample becomes a path row). The samples go in bisection order, so a collision
        usually ends the check early. With static obstacles a compiled broad phase screens
        blocks of samples first (:meth:`~apf3d.distance.DistanceModel.screen_segment`); coal
        is called only where some pair can come within the margin, and stops at the first
        pair that does.
        """
        n = segment_samples(qa, qb, resolution)
        order = _bisection_order(n)
        dm = self.distance
        within = margin + 1e-9
        screened = not self.dynamic and dm.screening
        count = np.zeros(0, dtype=np.int64)
        for j, k in enumerate(order):
            if screened and j % SCREEN_BLOCK == 0:
                block = dm.screen_segment(qa, qb, n, np.array(order[j:j + SCREEN_BLOCK]), within)
                assert block is not None
                count = block
            if screened and count[j % SCREEN_BLOCK] == 0:
                continue
            if t0 is not None and self.dynamic:
                dm.set_time(t0 + (k + 1) * self.options.dt)
            dm.update(qa + (qb - qa) * ((k + 1) / n))
            if dm.any_within(margin):
                return False
        return True


def segment_samples(qa: np.ndarray, qb: np.ndarray, resolution: float) -> int:
    """Number of samples (the end included, the start not) of a straight segment checked every
    ``resolution`` (rad, infinity norm)."""
    return max(1, int(np.ceil(np.max(np.abs(qb - qa)) / resolution)))


@njit(cache=True)
def _bounded_step(q, moment, gain, max_step, lower, upper):  # pragma: no cover - compiled
    """``clip(q + gain M, lower, upper)`` with ``|gain M|_inf`` capped at ``max_step`` (rad)."""
    size = 0.0
    for k in range(q.shape[0]):
        size = max(size, abs(gain * moment[k]))
    ratio = max_step / size if size > max_step else 1.0
    out = np.empty_like(q)
    for k in range(q.shape[0]):
        out[k] = min(max(q[k] + gain * moment[k] * ratio, lower[k]), upper[k])
    return out


@functools.cache
def warm_up() -> None:
    """Load the step's compiled kernels (numba; compiled once and cached on disk) now.

    :func:`plan` (and so the hybrid planner) calls it before starting its clock: the first plan
    in a process would otherwise count about half a second of loading as planning time.
    RRTConnect's timed search uses no kernel. Free after the first call.
    """
    robot = Robot.from_example("planar3")
    ball = Obstacle(name="ball", type="sphere", position=np.array([1.0, 0.2, 0.0]), radius=0.1)
    field = PotentialField(robot, [ball], Goal(q=np.full(robot.nq, 0.1)), PlannerOptions())
    q = np.zeros(robot.nq)
    state, _ = field.evaluate(q)
    field.step(q, state)
    field.segment_is_free(q, q + 0.05, 0.01, margin=0.5)
    fields.repulsive(np.array([0.05]), 1.0, 0.1)


def _bisection_order(n: int) -> list[int]:
    """Indices 0..n-1, coarse to fine (midpoints first): collisions are found sooner."""
    order: list[int] = [n - 1]
    seen = {n - 1}
    step = n
    while step > 1:
        step = max(1, step // 2)
        for k in range(step - 1, n, step):
            if k not in seen:
                seen.add(k)
                order.append(k)
    return order


# ---------------------------------------------------------------------- the planning loop
@dataclass
class _Trace:
    """The growing path and its per-row records."""

    path: list[np.ndarray]
    clearance: list[float]
    potential: list[float]
    goal_distance: list[float]
    segments: list[tuple[str, int, int]]
    #: ``FieldState.repulsion`` of each row (NaN where the field was not evaluated)
    repulsion: list[float] = dataclasses.field(default_factory=list)

    def truncate(self, row: int) -> None:
        """Keep rows 0..row."""
        for items in (self.path, self.clearance, self.potential, self.goal_distance,
                      self.repulsion):
            del items[row + 1:]

    def add(self, q: np.ndarray, state: FieldState) -> None:
        self.path.append(q)
        self.clearance.append(state.clearance)
        self.potential.append(state.potential)
        self.goal_distance.append(state.goal_distance)
        self.repulsion.append(state.repulsion)

    def add_unevaluated(self, q: np.ndarray, goal_distance: float = float("nan")) -> None:
        """A row whose records :func:`_fill_records` fills in later."""
        nan = float("nan")
        self.path.append(q)
        self.clearance.append(nan)
        self.potential.append(nan)
        self.goal_distance.append(goal_distance)
        self.repulsion.append(nan)


def plan(
    scene: Scene,
    options: PlannerOptions | Mapping[str, Any] | None = None,
    *,
    validate: bool | None = None,
) -> PlanResult:
    """Plan a path from ``scene.start`` to ``scene.goal`` with the APF.

    Args:
        scene: the problem (see :func:`apf3d.load_scene`).
        options: planner options; a mapping overrides the scene's ``[planner]`` table, which
            overrides the defaults.
        validate: override ``options.validate``.

    Returns:
        A :class:`~apf3d.result.PlanResult`. Not reaching the goal is a status, not an error.

    Raises:
        InvalidParameter: bad options.
        StartInCollision: the start or the goal collides (names the link and the obstacle).
    """
    opts = _resolve_options(scene, options)
    if validate is not None:
        opts = dataclasses.replace(opts, validate=validate)
    from apf3d.validate import check_endpoints, validate_path

    robot = scene.robot
    scene = _checked_scene(scene)
    start = scene.start
    check_endpoints(scene)
    warm_up()  # once per process, before the clock: loading the compiled kernels is not planning
    t0 = time.perf_counter()
    field = PotentialField(robot, scene.obstacles, scene.goal, opts)
    descent = _make_descent(field, scene, start, opts)
    status = descent.run()
    trace, iterations = descent.fwd.trace if isinstance(descent, _Bidirectional) else \
        descent.trace, descent.iterations
    planning_time = time.perf_counter() - t0
    # The records of rows the search added unevaluated (a checked straight segment, the reverse
    # descent) are diagnostics, filled in after the clock like RRTConnect's clearances.
    _fill_records(descent.fwd.field if isinstance(descent, _Bidirectional) else descent.field,
                  trace, opts.dt)
    path = np.array(trace.path)
    times = np.arange(len(path), dtype=float) * opts.dt
    if opts.validate:
        validation = validate_path(robot, scene, path, t=times)
    else:
        validation = Validation(True, 0)
    reached = status is PlanStatus.REACHED
    return PlanResult(
        status=status, success=reached and validation.valid, path=path,
        clearance=np.array(trace.clearance), potential=np.array(trace.potential),
        goal_distance=np.array(trace.goal_distance), iterations=iterations,
        planning_time_s=planning_time, validation=validation, scene=scene.name,
        robot=robot.name, joint_names=robot.joint_names, segments=tuple(trace.segments),
        events=tuple(descent.events),
        t=times,
    )


def _checked_scene(scene: Scene) -> Scene:
    """A scene built in Python gets the checks a scene file gets (start, goal, obstacles)."""
    robot = scene.robot
    start = robot.check_configuration(scene.start, "start")
    goal = scene.goal
    if (goal.q is None) == (goal.position is None):
        raise InvalidParameter("goal: give exactly one of goal.q and goal.position")
    if goal.q is not None:
        goal = dataclasses.replace(goal, q=robot.check_configuration(goal.q, "goal.q"))
    else:
        goal = dataclasses.replace(goal, position=_finite_vector(goal.position, 3,
                                                                 "goal.position"))
        if goal.orientation_xyzw is not None:
            quat = _finite_vector(goal.orientation_xyzw, 4, "goal.orientation_xyzw")
            if np.linalg.norm(quat) < 1e-9:
                raise InvalidParameter("goal.orientation_xyzw is a zero quaternion")
    for obs in scene.obstacles:
        _check_obstacle(obs)
    return dataclasses.replace(scene, start=start, goal=goal)


def _finite_vector(value: Any, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidParameter(f"{what} must be {n} numbers, got {value!r}") from exc
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise InvalidParameter(f"{what} must be {n} finite numbers, got {value!r}")
    return arr


def _check_obstacle(obs: Any) -> None:
    _finite_vector(obs.position, 3, f"obstacle {obs.name}: position")
    sizes = {"sphere": ("radius",), "box": ("half_extents",), "cylinder": ("radius", "length"),
             "capsule": ("radius", "length"), "mesh": ()}.get(obs.type)
    if sizes is None:
        raise InvalidParameter(f"obstacle {obs.name}: unknown type {obs.type!r}")
    for key in sizes:
        value = np.asarray(getattr(obs, key), dtype=float)
        if not np.all(np.isfinite(value)) or np.any(value <= 0):
            raise InvalidParameter(f"obstacle {obs.name}: {key} must be positive, got {value}")
    bad = out_of_bounds(obs)  # the loader's check: coal fails on obstacles light years away
    if bad is not None:
        raise InvalidParameter(f"obstacle {obs.name}: {bad[0]}: {bad[1]}")


def _make_descent(field: PotentialField, scene: Scene, start: np.ndarray,
                  opts: PlannerOptions) -> _Descent | _Bidirectional:
    forward = _Descent(field, start, opts)
    if not opts.bidirectional or scene.goal.q is None or field.dynamic:
        return forward
    back_opts = dataclasses.replace(opts, goal_connect=False, seed=opts.seed + 1)
    # the same robot, obstacles and distance options: one distance model serves both (every
    # evaluation updates it first; nothing keeps its poses between two evaluations)
    back_field = PotentialField(scene.robot, scene.obstacles, Goal(q=start), back_opts,
                                distance=field.distance)
    return _Bidirectional(forward, _Descent(back_field, scene.goal.q.copy(), back_opts), opts)


def _resolve_options(scene: Scene, options: PlannerOptions | Mapping[str, Any] | None
                     ) -> PlannerOptions:
    base = PlannerOptions.from_mapping(scene.planner) if scene.planner else PlannerOptions()
    if options is None:
        return base
    if isinstance(options, PlannerOptions):
        return options
    if not isinstance(options, Mapping):
        raise InvalidParameter(f"options must be PlannerOptions or a mapping, got {options!r}")
    return PlannerOptions.from_mapping(options, base)


class _Descent:
    """The planning loop: descent, goal connection, local-minimum detection and escapes."""

    def __init__(self, field: PotentialField, start: np.ndarray, opts: PlannerOptions) -> None:
        self.field, self.opts = field, opts
        self.trace = _Trace([], [], [], [], [])
        self.rng = np.random.default_rng(opts.seed)
        self.strategies = make_strategies(opts.escapes)
        self.detector = MinimumDetector(opts.progress_window)
        self.events: list[EscapeEvent] = []
        self.minima: list[tuple[float, int]] = []  # (goal distance, row) of visited minima
        self.iterations = 0
        self.q = start.copy()
        field.set_time(0.0)
        self.state, self.points = field.evaluate(self.q)
        self.trace.add(self.q, self.state)
        self.seg_start = 0
        self.last_try = np.inf
        self.scale = 1.0

    # ------------------------------------------------------------------ main loop
    def tick(self) -> PlanStatus | None:
        """One iteration; a final status, or None to go on."""
        field = self.field
        if field.reached(self.q, self.state, self.points):
            self._close("apf")
            _finish_at_goal(field, self.trace)
            return PlanStatus.REACHED
        if self._try_connect():
            return PlanStatus.REACHED
        self.iterations += 1
        stuck, self.scale = self._advance(self.scale)
        if stuck is not None:
            if not self._escape(stuck):
                self._close("apf")
                return PlanStatus.STUCK
            self.scale = 1.0
        return None

    def run(self) -> PlanStatus:
        """Iterate until a stopping criterion of Table I."""
        while self.iterations < self.opts.max_iterations:
            status = self.tick()
            if status is not None:
                return status
        return self.finish()

    def finish(self) -> PlanStatus:
        """Close the run at the iteration cap."""
        reached = self.field.reached(self.q, self.state, self.points)
        self._close("apf")
        if reached:
            _finish_at_goal(self.field, self.trace)
        return PlanStatus.REACHED if reached else PlanStatus.MAX_ITERATIONS

    def _advance(self, scale: float) -> tuple[str | None, float]:
        """One iteration of eq. 22 with backtracking; returns (detection or None, new scale)."""
        q_new = self.field.step(self.q, self.state, scale)
        if np.max(np.abs(q_new - self.q)) < self.opts.stall_step and not self.field.dynamic:
            return "moment", scale
        self.field.set_time(self.row_time(len(self.trace.path)))
        new_state, new_points = self.field.evaluate(q_new)
        if new_state.potential > self.state.potential and not self.field.dynamic:
            if scale <= MIN_STEP_SCALE:
                # Even a step 64x shorter climbs: q sits at the bottom of a valley, the moment
                # has vanished at the step resolution (criterion b).
                return "moment", scale
            return None, 0.5 * scale  # backtrack: the step overshot the valley
        self.q, self.state, self.points = q_new, new_state, new_points
        self.trace.add(self.q, self.state)
        kind = self.detector.update(self.q, self.state.goal_distance) if self.strategies else None
        return kind, min(1.0, 2.0 * scale)

    def row_time(self, row: int) -> float:
        """Planner-clock time (s) of a path row."""
        return row * self.opts.dt

    def _close(self, name: str) -> None:
        """End the current segment (merged with the previous one of the same strategy)."""
        last = len(self.trace.path) - 1
        segs = self.trace.segments
        if segs and segs[-1][0] == name and segs[-1][2] == self.seg_start:
            segs[-1] = (name, segs[-1][1], last)
        elif last > self.seg_start or not segs:
            segs.append((name, self.seg_start, last))
        self.seg_start = last

    def _try_connect(self) -> bool:
        if not _should_connect(self.field, self.state, self.last_try):
            return False
        self.last_try = self.state.goal_distance
        self._close("apf")
        t0 = self.row_time(len(self.trace.path) - 1)
        return _connect(self.field, self.q, self.state.clearance, self.trace, t0,
                        self.opts.dt)

    # ------------------------------------------------------------------ escapes
    def _escape(self, kind: str) -> bool:
        """Run the next escape strategy; False when none is left (the run is STUCK)."""
        opts = self.opts
        if not self.strategies or len(self.events) >= opts.max_escapes:
            return False
        self._backtrack_if_worse()
        strategy = self.strategies[len(self.events) % len(self.strategies)]
        self._close("apf")
        first = len(self.trace.path) - 1
        ctx = EscapeContext(self.field, self.q.copy(), self.rng, self._sub_descent,
                            min(opts.max_step, 0.01))
        rows = strategy.run(ctx)
        budget = opts.max_iterations - self.iterations
        rows = rows[: max(budget, 0)]
        self.iterations += len(rows)
        for q in rows:
            self.field.set_time(self.row_time(len(self.trace.path)))
            state, _ = self.field.evaluate(q)
            self.trace.add(q, state)
        self.events.append(EscapeEvent(self.iterations, kind, ctx.q, self.state.goal_distance,
                                       strategy.name, bool(rows)))
        if rows:
            self.q = self.trace.path[-1]
            self.state, self.points = self.field.evaluate(self.q)
            self.trace.segments.append((f"escape:{strategy.name}", first,
                                        len(self.trace.path) - 1))
            self.seg_start = len(self.trace.path) - 1
        self.detector.reset()
        self.last_try = np.inf
        return True

    def _backtrack_if_worse(self) -> None:
        """Barraquand-Latombe backtracking: return to the best minimum if this one is worse."""
        here = (self.state.goal_distance, len(self.trace.path) - 1)
        best = min(self.minima) if self.minima else None
        self.minima.append(here)
        if (best is None or here[0] <= best[0] or self.events[-1].strategy != "random_walk"
                or self.field.dynamic):  # cutting the path back would rewind the clock
            return
        row = best[1]
        self.trace.truncate(row)
        self.trace.segments = [(n, a, min(b, row)) for n, a, b in self.trace.segments if a < row]
        self.seg_start = row
        self.q = self.trace.path[-1]
        self.state, self.points = self.field.evaluate(self.q)

    def _sub_descent(self, q: np.ndarray, iterations: int) -> list[np.ndarray]:
        """Plain descent (no escapes) from ``q``: the rows it visits."""
        field = self.field
        rows: list[np.ndarray] = []
        base = len(self.trace.path)
        field.set_time(self.row_time(base - 1))
        state, _ = field.evaluate(q)
        scale = 1.0
        for _ in range(iterations):
            q_new = field.step(q, state, scale)
            if np.max(np.abs(q_new - q)) < self.opts.stall_step:
                break
            field.set_time(self.row_time(base + len(rows)))
            new_state, _ = field.evaluate(q_new)
            if new_state.potential > state.potential:
                if scale <= MIN_STEP_SCALE:
                    break
                scale *= 0.5
                continue
            scale = min(1.0, 2.0 * scale)
            q, state = q_new, new_state
            rows.append(q)
            if field.virtual_target is not None and field.virtual_reached(q):
                break
        return rows


class _Bidirectional:
    """Descents from the start towards the goal and from the goal towards the start, joined by
    the first collision-free straight segment between the two fronts (joint goals only).

    The reverse descent is the same APF with the start as its goal; it backs the arm out of the
    tight places goals often sit in (a shelf, a cage), where the forward descent gets stuck at
    the entrance.
    """

    def __init__(self, forward: _Descent, backward: _Descent, opts: PlannerOptions) -> None:
        self.fwd, self.bwd, self.opts = forward, backward, opts
        self.last_gap = np.inf
        self.joined = False

    @property
    def iterations(self) -> int:
        return self.fwd.iterations + self.bwd.iterations

    def run(self) -> PlanStatus:
        alive = {"fwd": True, "bwd": True}
        while self.iterations < self.opts.max_iterations and any(alive.values()):
            for name, d in (("fwd", self.fwd), ("bwd", self.bwd)):
                if not alive[name] or self.iterations >= self.opts.max_iterations:
                    continue
                status = d.tick()
                if status is PlanStatus.REACHED:
                    if d is self.bwd:
                        self._adopt_reverse()
                    return status
                if status is PlanStatus.STUCK:
                    alive[name] = False
            if self._try_join():
                return PlanStatus.REACHED
        status = self.fwd.finish() if alive["fwd"] else PlanStatus.STUCK
        return status if any(alive.values()) else PlanStatus.STUCK

    def _try_join(self) -> bool:
        gap = float(np.max(np.abs(self.fwd.q - self.bwd.q)))
        if gap >= 0.8 * self.last_gap:
            return False
        self.last_gap = gap
        field = self.fwd.field
        resolution = min(self.opts.max_step, 0.01)
        margin = _connect_margin(field, self.fwd.state.clearance, self.bwd.state.clearance)
        if not field.segment_is_free(self.fwd.q, self.bwd.q, resolution, margin=margin):
            return False
        self._join(segment_samples(self.fwd.q, self.bwd.q, resolution))
        return True

    def _join(self, n_checks: int) -> None:
        """Forward rows + the joining segment + the reverse rows backwards (ending at the goal)."""
        fwd, trace = self.fwd, self.fwd.trace
        fwd._close("apf")
        first = len(trace.path) - 1
        qa, qb = fwd.q, self.bwd.q
        for qk in _segment_rows(fwd.field, qa, qb, n_checks)[:-1]:
            trace.add_unevaluated(qk)
        trace.segments.append(("connect", first, len(trace.path)))
        self._append_reverse(trace)
        self.joined = True

    def _append_reverse(self, trace: _Trace) -> None:
        back = self.bwd.trace
        first = len(trace.path)
        for i in range(len(back.path) - 1, -1, -1):
            # the clearance and the repulsion do not depend on the goal: kept; the potential
            # and the goal distance are the forward field's (_fill_records)
            trace.add_unevaluated(back.path[i])
            trace.clearance[-1] = back.clearance[i]
            trace.repulsion[-1] = back.repulsion[i]
        trace.segments.append(("apf-reverse", first, len(trace.path) - 1))

    def _adopt_reverse(self) -> None:
        """The reverse descent reached the start: its path, reversed, is the plan."""
        trace = self.fwd.trace
        trace.truncate(-1)
        trace.segments.clear()
        self._append_reverse(trace)
        self.joined = True

    @property
    def events(self) -> list[EscapeEvent]:
        reverse = [dataclasses.replace(e, strategy=f"reverse:{e.strategy}")
                   for e in self.bwd.events]
        return [*self.fwd.events, *reverse]


def _should_connect(field: PotentialField, state: FieldState, last_try: float) -> bool:
    """Try the straight segment to a joint goal when the arm came 20 % closer since last time."""
    if not field.options.goal_connect or field.goal.q is None:
        return False
    return state.goal_distance < 0.8 * last_try


def _connect(field: PotentialField, q: np.ndarray, clearance: float, trace: _Trace,
             t0: float = 0.0, dt: float = 0.0) -> bool:
    """Append the straight segment from ``q`` (whose clearance is ``clearance``, m) to the goal
    if it is collision-free."""
    goal = field.goal.q
    if goal is None:
        return False
    resolution = min(field.options.max_step, 0.01)
    margin = _connect_margin(field, clearance, field.evaluate(goal)[0].clearance)
    if not field.segment_is_free(q, goal, resolution, t0, margin):
        return False
    first = len(trace.path) - 1
    rows = _segment_rows(field, q, goal, segment_samples(q, goal, resolution))
    for k, qk in enumerate(rows):
        qk = goal.copy() if k == len(rows) - 1 else qk
        trace.add_unevaluated(qk, float(np.max(np.abs(goal - qk))))
    trace.segments.append(("connect", first, len(trace.path) - 1))
    return True


def _segment_rows(field: PotentialField, qa: np.ndarray, qb: np.ndarray, n_checks: int
                  ) -> list[np.ndarray]:
    """Rows of a checked straight segment (``qb`` last): one per check with moving obstacles
    (each row is a clock tick the check was made at), else ``max_step`` apart."""
    n = n_checks if field.dynamic else max(
        1, int(np.ceil(np.max(np.abs(qb - qa)) / field.options.max_step)))
    return [qa + (qb - qa) * ((k + 1) / n) for k in range(n)]


def _connect_margin(field: PotentialField, clear_a: float, clear_b: float) -> float:
    """Clearance (m) a connecting segment must keep: the option, or 90 % of the clearances
    ``clear_a, clear_b`` of its two ends."""
    return max(0.0, float(min(field.options.connect_clearance, 0.9 * min(clear_a, clear_b))))


def _fill_records(field: PotentialField, trace: _Trace, dt: float = 0.0) -> None:
    """Potential, goal distance (of ``field``) and missing (NaN) clearances of the rows added
    unevaluated (NaN potential), each evaluated at its time ``row * dt``. Rows that know their
    clearance and repulsion (the reverse descent's) need no distance query
    (:meth:`PotentialField.potential_at`; the same potential as
    :meth:`~PotentialField.evaluate` up to rounding)."""
    for i in range(len(trace.path)):
        if not np.isnan(trace.potential[i]):
            continue
        field.set_time(i * dt)
        if np.isfinite(trace.clearance[i]) and np.isfinite(trace.repulsion[i]):
            trace.potential[i], trace.goal_distance[i] = field.potential_at(
                trace.path[i], trace.repulsion[i])
            continue
        state, _ = field.evaluate(trace.path[i])
        trace.potential[i] = state.potential
        trace.goal_distance[i] = state.goal_distance
        trace.repulsion[i] = state.repulsion
        if not np.isfinite(trace.clearance[i]):
            trace.clearance[i] = state.clearance


def _finish_at_goal(field: PotentialField, trace: _Trace) -> None:
    """For a joint goal within tolerance, the last row becomes exactly the goal."""
    if field.goal.q is None:
        return
    q_goal = field.goal.q.copy()
    if np.array_equal(trace.path[-1], q_goal):
        return
    field.set_time(len(trace.path) * field.options.dt)
    state, _ = field.evaluate(q_goal)
    trace.add(q_goal, state)
