"""The potential field of one planning problem, composed of its parts: the goal side, the escapes'
terms and the step rule (:class:`Attraction`, :class:`EscapeTerms`, :class:`StepRule`)."""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from apf3d.collision.distance import Contacts, DistanceModel, DistanceQuery, world_points
from apf3d.geometry.obstacle import Obstacle
from apf3d.options import PlannerOptions
from apf3d.planning import fields
from apf3d.planning.route import ClearanceGrid
from apf3d.planning.segments import SegmentChecker
from apf3d.problems.scene import Goal
from apf3d.robots.robot import ControlPoint, Robot

#: Smallest step scale of the backtracking line search.
MIN_STEP_SCALE = 1.0 / 64.0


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


@dataclass(frozen=True, eq=False)
class Attraction:
    """The goal side of a field: the attraction points, their goal positions and the goal test.

    Attributes:
        goal: the goal.
        options: planner options.
        joint: (A,) parent joint of each attraction point.
        offset: (A, 3) attraction points in their joint frames (m).
        target: (A, 3) goal position of each attraction point (world, m).
        ee_index: row of the end effector among the attraction points.
        q_goal: the joint goal, or an empty array for a position goal.
        repulsion_scaling: the distance (rad or m) over which the repulsion vanishes near the
            goal (``goal_repulsion_scaling`` or ``goal_repulsion_distance``).
    """

    goal: Goal
    options: PlannerOptions
    joint: np.ndarray
    offset: np.ndarray
    target: np.ndarray
    ee_index: int
    q_goal: np.ndarray
    repulsion_scaling: float

    @classmethod
    def build(cls, robot: Robot, goal: Goal, options: PlannerOptions,
              distance: DistanceQuery) -> Attraction:
        """The attraction of ``goal`` (a joint goal's target positions come from ``distance``'s
        kinematics, which this moves to ``goal.q``)."""
        points = _attraction_points(robot, goal, options)
        joint = np.array([p.joint for p in points], dtype=np.int64)
        offset = np.array([p.offset for p in points])
        if goal.q is not None:
            distance.update(goal.q)
            target = world_points(distance.homogeneous, joint, offset)
        else:
            target = _goal_targets(goal, options)
        return cls(goal=goal, options=options, joint=joint, offset=offset, target=target,
                   ee_index=len(points) - 1 if goal.is_joint_goal else 0,
                   q_goal=np.zeros(0) if goal.q is None else np.asarray(goal.q, dtype=float),
                   repulsion_scaling=(options.goal_repulsion_scaling if goal.q is not None
                                      else options.goal_repulsion_distance))

    def points(self, distance: DistanceQuery) -> np.ndarray:
        """World positions of the attraction points after ``distance.update``."""
        return world_points(distance.homogeneous, self.joint, self.offset)

    def force(self, points: np.ndarray) -> tuple[np.ndarray, float]:
        """Forces on the attraction points and their potential (eq. 17-19)."""
        return fields.attractive(points - self.target, self.options.attractive_gain,
                                 self.options.conic_distance)

    def joint_term(self, q: np.ndarray, force: np.ndarray, potential: float
                   ) -> tuple[np.ndarray, float]:
        """``force``, ``potential`` plus the joint-space attraction to a joint goal."""
        gain = self.options.joint_attractive_gain
        if self.goal.q is not None and gain:
            err = q - self.goal.q
            force -= gain * err
            potential += 0.5 * gain * float(err @ err)
        return force, potential

    def goal_distance(self, q: np.ndarray, points: np.ndarray) -> float:
        """Joint goals: |q - q_goal|_inf (rad); position goals: end-effector distance (m)."""
        if self.goal.q is not None:
            return float(np.abs(q - self.goal.q).max())
        return float(np.linalg.norm(points[0] - self.target[0]))

    def reached(self, state: FieldState, points: np.ndarray | None = None) -> bool:
        """Criterion a: the goal is reached within tolerance."""
        opts = self.options
        if self.goal.q is not None:
            return state.goal_distance <= opts.joint_tolerance
        if state.goal_distance > opts.position_tolerance:
            return False
        if self.goal.orientation_xyzw is None or points is None:
            return True
        err = np.linalg.norm(points[1:] - self.target[1:], axis=1).max()
        return bool(err <= opts.orientation_tolerance * opts.orientation_point_offset)

    def goal_scale(self, q: np.ndarray, goal_distance: float) -> float:
        """Repulsion factor that vanishes at the goal (1 far from it)."""
        if self.goal.q is not None:
            scale = self.options.goal_repulsion_scaling
            dist = float(np.linalg.norm(q - self.goal.q))
        else:
            scale = self.options.goal_repulsion_distance
            dist = goal_distance
        return 1.0 if scale <= 0 else min(1.0, dist / scale)


def _orientation_points(robot: Robot, options: PlannerOptions) -> list[ControlPoint]:
    frame = robot.model.frames[robot.end_effector_id]
    d = options.orientation_point_offset
    return [ControlPoint(f"ee{axis}", int(frame.parentJoint), frame.placement.act(vec))
            for axis, vec in (("x", np.array([d, 0.0, 0.0])), ("y", np.array([0.0, d, 0.0])))]


def _attraction_points(robot: Robot, goal: Goal, options: PlannerOptions) -> list[ControlPoint]:
    ee = robot.control_points[-1]
    if goal.is_joint_goal:
        return [*robot.control_points[:-1], *_orientation_points(robot, options), ee]
    if goal.orientation_xyzw is not None:
        return [ee, *_orientation_points(robot, options)]
    return [ee]


def _goal_targets(goal: Goal, options: PlannerOptions) -> np.ndarray:
    """Goal positions of the end effector (and of the two hand-frame points with an
    orientation) of a position goal."""
    targets = [np.asarray(goal.position, dtype=float)]
    if goal.orientation_xyzw is not None:
        import pinocchio as pin

        x, y, z, w = goal.orientation_xyzw
        pose = pin.SE3(pin.Quaternion(w, x, y, z).matrix(), targets[0])
        d = options.orientation_point_offset
        targets += [pose.act(np.array([d, 0.0, 0.0])), pose.act(np.array([0.0, d, 0.0]))]
    return np.array(targets)


@dataclass(frozen=True, eq=False)
class StepRule:
    """The bounded batch update of eq. 22, clamped into the joint limits.

    Attributes:
        gain: alpha of eq. 22 (``step_gain``).
        max_step: the largest step (rad, infinity norm).
        tick_step: the largest step of one clock tick with moving obstacles (rad): ``dt``
            times the smallest joint velocity limit (inf without limits).
        lower: lower joint limits.
        upper: upper joint limits.
    """

    gain: float
    max_step: float
    tick_step: float
    lower: np.ndarray
    upper: np.ndarray

    @classmethod
    def of(cls, robot: Robot, options: PlannerOptions) -> StepRule:
        """The step rule of ``options`` on ``robot``'s limits."""
        vlim = np.asarray(robot.velocity_limit, dtype=float)
        vlim = vlim[np.isfinite(vlim) & (vlim > 0)]
        tick = options.dt * float(vlim.min()) if vlim.size else np.inf
        return cls(options.step_gain, options.max_step, tick, robot.lower, robot.upper)

    def step(self, q: np.ndarray, moment: np.ndarray, scale: float = 1.0,
             dynamic: bool = False) -> np.ndarray:
        """``q`` moved along ``moment``, the step ``scale`` (<= 1) times the full one; one clock
        tick's worth at most when ``dynamic``."""
        cap = min(self.max_step, self.tick_step) if dynamic else self.max_step
        return _bounded_step(q, moment, self.gain * scale, cap * scale, self.lower, self.upper)


@dataclass(eq=False)
class EscapeTerms:
    """The escape strategies' temporary terms of a field (see :mod:`apf3d.planning.escape`).

    Attributes:
        gain: attraction gain of the virtual target.
        target: a temporary end-effector attractor (world, m) replacing the goal's attraction,
            or None.
        obstacles: temporary joint-space repulsors (q*, radius rad, gain).
    """

    gain: float
    target: np.ndarray | None = None
    obstacles: list[tuple[np.ndarray, float, float]] = dataclasses.field(default_factory=list)

    @property
    def active(self) -> bool:
        """True when some term is set (the field is then summed term by term)."""
        return self.target is not None or bool(self.obstacles)

    def attraction(self, points: np.ndarray, ee_index: int, conic_distance: float
                   ) -> tuple[np.ndarray, float]:
        """Forces on the attraction points and potential of the virtual target: only the end
        effector (row ``ee_index``) is attracted."""
        force = np.zeros_like(points)
        k = ee_index
        f_ee, u = fields.attractive(points[k:k + 1] - self.target, self.gain, conic_distance)
        force[k] = f_ee[0]
        return force, u

    def obstacle_force(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint-space force and potential of the virtual obstacles at ``q``."""
        force = np.zeros_like(q)
        total = 0.0
        for center, radius, gain in self.obstacles:
            diff = q - center
            dist = float(np.linalg.norm(diff))
            if dist >= radius:
                continue
            d = max(dist, 1e-3)
            mag, u = fields.repulsive(np.array([d]), gain, radius)
            force += mag[0] * diff / d
            total += u
        return force, total


class PotentialField:
    """The total potential of one problem: attraction to the goal, repulsion, joint limits.

    It composes the problem's parts: the goal side (:class:`Attraction`), the distances
    (:class:`~apf3d.collision.distance.DistanceQuery`), the step rule (:class:`StepRule`) and
    the escapes' terms (:class:`EscapeTerms`).

    Args:
        robot: the robot.
        obstacles: the obstacles.
        goal: the goal.
        options: planner options.
        distance: a distance query of the same robot, obstacles and distance options to share
            (e.g. with the reverse descent's field); None builds one.
    """

    def __init__(self, robot: Robot, obstacles, goal: Goal, options: PlannerOptions,
                 distance: DistanceQuery | None = None) -> None:
        self.robot = robot
        self.options = options
        self.goal = goal
        self.distance = distance if distance is not None else DistanceModel(
            robot, obstacles, options.control_points, options.influence_distance,
            options.self_influence_distance if options.self_repulsive_gain > 0 else 0.0)
        self.lower, self.upper = robot.lower, robot.upper
        self.attraction = Attraction.build(robot, goal, options, self.distance)
        self.rule = StepRule.of(robot, options)
        self.escape = EscapeTerms(gain=options.attractive_gain)
        self._ee_data = robot.model.createData()

    def attraction_points(self) -> np.ndarray:
        """World positions of the attraction points after ``distance.update``."""
        return self.attraction.points(self.distance)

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
        if self.escape.target is None:
            return False
        return bool(np.linalg.norm(self.end_effector(q)[0] - self.escape.target) <= tolerance)

    def _attraction(self, points: np.ndarray) -> tuple[np.ndarray, float]:
        if self.escape.target is None:
            return self.attraction.force(points)
        # Escape: only the end effector is attracted, to the virtual target.
        return self.escape.attraction(points, self.attraction.ee_index,
                                      self.options.conic_distance)

    def goal_distance(self, q: np.ndarray, points: np.ndarray) -> float:
        """Joint goals: |q - q_goal|_inf (rad); position goals: end-effector distance (m)."""
        return self.attraction.goal_distance(q, points)

    def reached(self, q: np.ndarray, state: FieldState, points: np.ndarray | None = None) -> bool:
        """Criterion a: the goal is reached within tolerance (:meth:`Attraction.reached`)."""
        return self.attraction.reached(state, points)

    def evaluate(self, q: np.ndarray) -> tuple[FieldState, np.ndarray]:
        """The field at ``q``; also returns the attraction points' world positions."""
        self.distance.update(q)
        points = self.attraction.points(self.distance)
        return self.field_state(q, points, self.distance.contacts()), points

    def field_state(self, q: np.ndarray, points: np.ndarray, contacts: Contacts) -> FieldState:
        """The field at ``q`` from the attraction points' positions and the contacts (the part
        of :meth:`evaluate` after kinematics and distances)."""
        opts = self.options
        dm = self.distance
        att = self.attraction
        if not self.escape.active:
            # the common case in one compiled call (the same sums as below, in one kernel)
            moment, potential, u_rep1, goal_distance, clearance = fields.field(
                dm.jacobian, dm.support, points, att.target, att.joint,
                opts.attractive_gain, opts.conic_distance, contacts.distance, contacts.normal,
                contacts.point, contacts.joint, contacts.other, contacts.other_joint,
                contacts.is_self, contacts.lower_bound, opts.repulsive_gain,
                opts.self_repulsive_gain, opts.influence_distance, opts.self_influence_distance,
                q, self.lower, self.upper, opts.joint_limit_margin, opts.joint_limit_gain,
                att.q_goal, opts.joint_attractive_gain, att.repulsion_scaling)
            return FieldState(moment, potential, clearance, goal_distance, contacts, u_rep1)
        return self._term_by_term(q, points, contacts)

    def _term_by_term(self, q: np.ndarray, points: np.ndarray, contacts: Contacts
                      ) -> FieldState:
        """:meth:`field_state` summed term by term (with the escapes' terms)."""
        opts = self.options
        dm = self.distance
        f_att, u_att = self._attraction(points)
        goal_distance = self.goal_distance(q, points)
        jac = dm.jacobian
        moment = fields.joint_moment(jac, dm.support, points, f_att, self.attraction.joint)
        u_rep = u_rep1 = 0.0
        if contacts.pair.size:
            u_rep, u_rep1 = fields.repulsion_moment(
                jac, dm.support, contacts.distance, contacts.normal, contacts.point,
                contacts.joint, contacts.other, contacts.other_joint, contacts.is_self,
                (opts.repulsive_gain, opts.self_repulsive_gain),
                (opts.influence_distance, opts.self_influence_distance), moment,
                self.attraction.goal_scale(q, goal_distance))
        f_lim, u_lim = self._joint_space(q)
        return FieldState(moment + f_lim, u_att + u_rep + u_lim, contacts.clearance,
                          goal_distance, contacts, u_rep1)

    def _joint_space(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        """Force and potential of the joint-space terms: limits, virtual obstacles and the
        joint-space attraction to a joint goal."""
        opts = self.options
        f_lim, u_lim = fields.joint_limit(q, self.lower, self.upper, opts.joint_limit_margin,
                                          opts.joint_limit_gain)
        if self.escape.obstacles:
            f_virt, u_virt = self.escape.obstacle_force(q)
            f_lim, u_lim = f_lim + f_virt, u_lim + u_virt
        if self.escape.target is None:
            f_lim, u_lim = self.attraction.joint_term(q, f_lim, u_lim)
        return f_lim, u_lim

    def potential_at(self, q: np.ndarray, repulsion: float) -> tuple[float, float]:
        """(potential, goal distance) at ``q`` given the repulsion's potential there at full
        gain (``FieldState.repulsion`` of any field with the same obstacles and options): no
        distance query, only kinematics."""
        self.distance.update(q)
        points = self.attraction.points(self.distance)
        _, u_att = self._attraction(points)
        goal_distance = self.goal_distance(q, points)
        scale = self.attraction.goal_scale(q, goal_distance) if repulsion else 0.0
        return u_att + scale * repulsion + self._joint_space(q)[1], goal_distance

    def step(self, q: np.ndarray, state: FieldState, scale: float = 1.0) -> np.ndarray:
        """The bounded batch update of eq. 22, clamped into the joint limits
        (:meth:`StepRule.step`).

        ``scale`` (<= 1) shortens the step; the planner halves it when a step would raise the
        potential (a backtracking line search), so the descent settles instead of oscillating.
        """
        return self.rule.step(q, state.moment, scale, self.dynamic)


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
    """Load the step's and the route escape's compiled kernels (numba; compiled once and
    cached on disk) now.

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
    SegmentChecker(field.distance, field.options.dt).is_free(q, q + 0.05, 0.01, margin=0.5)
    fields.repulsive(np.array([0.05]), 1.0, 0.1)
    grid = ClearanceGrid.around([ball], np.zeros((1, 3)), pad=0.1)
    grid.route(grid.cost_to_go(np.zeros(3)), np.full(3, 0.05))
