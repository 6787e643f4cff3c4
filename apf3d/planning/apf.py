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
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from apf3d.exceptions import InvalidParameter
from apf3d.geometry.paths import segment_point, segment_steps
from apf3d.options import PlannerOptions
from apf3d.planning.escape import (
    EscapeContext,
    MinimumDetector,
    Route,
    Strategy,
    make_strategies,
)
from apf3d.planning.potential import (  # noqa: F401
    MIN_STEP_SCALE,
    FieldState,
    PotentialField,
    warm_up,
)
from apf3d.planning.segments import SCREEN_BLOCK, SegmentChecker  # noqa: F401
from apf3d.problems.checks import check_endpoints, checked_scene
from apf3d.problems.scene import Goal, Scene
from apf3d.result import EscapeEvent, PlanResult, PlanStatus, Validation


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
        InvalidParameter: bad options, or a scene built in Python with invalid values (the
            checks of :mod:`apf3d.problems.checks`, which the loaders run too).
        StartInCollision: the start collides (names the link and the obstacle).
        GoalInCollision: the joint goal collides.
    """
    opts = _resolve_options(scene, options)
    if validate is not None:
        opts = dataclasses.replace(opts, validate=validate)
    from apf3d.collision.validate import validate_path

    robot = scene.robot
    scene = checked_scene(scene)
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


class _LineStep(NamedTuple):
    """One try of :meth:`_Descent._line_step`: ``kind`` is ``"accepted"`` (``q``, ``state``,
    ``points`` are the new row's), ``"backtrack"`` or ``"stalled"`` (they are the try's start);
    ``scale`` is the next try's step scale."""

    kind: str
    scale: float
    q: np.ndarray
    state: FieldState
    points: np.ndarray


class _Descent:
    """The planning loop: descent, goal connection, local-minimum detection and escapes."""

    def __init__(self, field: PotentialField, start: np.ndarray, opts: PlannerOptions) -> None:
        self.field, self.opts = field, opts
        self.segments = SegmentChecker(field.distance, field.options.dt)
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
        self.started = False

    # ------------------------------------------------------------------ main loop
    def tick(self) -> PlanStatus | None:
        """One iteration; a final status, or None to go on."""
        field = self.field
        if field.reached(self.q, self.state, self.points):
            self.close("apf")
            _finish_at_goal(field, self.trace)
            return PlanStatus.REACHED
        if self._try_connect():
            return PlanStatus.REACHED
        if not self.started:
            self.started = True
            route = self._start_route()
            if route is not None:
                self._escape("start", route)
                return None
        self.iterations += 1
        stuck, self.scale = self._advance(self.scale)
        if stuck is not None:
            if not self._escape(stuck):
                self.close("apf")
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
        self.close("apf")
        if reached:
            _finish_at_goal(self.field, self.trace)
        return PlanStatus.REACHED if reached else PlanStatus.MAX_ITERATIONS

    def _advance(self, scale: float) -> tuple[str | None, float]:
        """One iteration of eq. 22 with backtracking; returns (detection or None, new scale)."""
        step = self._line_step((self.q, self.state, self.points), scale,
                               self.row_time(len(self.trace.path)), not self.field.dynamic)
        if step.kind != "accepted":
            return ("moment" if step.kind == "stalled" else None), step.scale
        self.q, self.state, self.points = step.q, step.state, step.points
        self.trace.add(self.q, self.state)
        kind = self.detector.update(self.q, self.state.goal_distance) if self.strategies else None
        return kind, step.scale

    def _line_step(self, here: tuple[np.ndarray, FieldState, np.ndarray], scale: float,
                   t: float, monotone: bool) -> _LineStep:
        """One try of the backtracking line search from ``here`` = (q, its field state, its
        attraction points) with the step ``scale``, the new configuration evaluated at time
        ``t`` (s).

        With ``monotone``, a step shorter than ``stall_step`` stalls, and a step that raises
        the potential backtracks (half the scale) or, already at :data:`MIN_STEP_SCALE`,
        stalls; without it (moving obstacles) every step is taken. An accepted step doubles
        the scale (up to 1). A step not accepted returns ``here``.
        """
        field = self.field
        q, state, _ = here
        q_new = field.step(q, state, scale)
        if monotone and np.max(np.abs(q_new - q)) < self.opts.stall_step:
            return _LineStep("stalled", scale, *here)
        field.set_time(t)
        new_state, new_points = field.evaluate(q_new)
        if monotone and new_state.potential > state.potential:
            if scale <= MIN_STEP_SCALE:
                # Even a step 64x shorter climbs: q sits at the bottom of a valley, the moment
                # has vanished at the step resolution (criterion b).
                return _LineStep("stalled", scale, *here)
            return _LineStep("backtrack", 0.5 * scale, *here)  # the step overshot the valley
        return _LineStep("accepted", min(1.0, 2.0 * scale), q_new, new_state, new_points)

    def row_time(self, row: int) -> float:
        """Planner-clock time (s) of a path row."""
        return row * self.opts.dt

    def close(self, name: str) -> None:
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
        self.close("apf")
        t0 = self.row_time(len(self.trace.path) - 1)
        return _connect(self.field, self.q, self.state.clearance, self.trace, t0,
                        self.opts.dt)

    # ------------------------------------------------------------------ escapes
    def _start_route(self) -> Strategy | None:
        """The route strategy when ``route_start`` asks for it and the hand's straight line
        to its goal is blocked (:meth:`Route.blocked`), else None."""
        if not self.opts.route_start or self.field.dynamic:
            return None
        for strategy in self.strategies:
            if isinstance(strategy, Route) and strategy.blocked(self.field, self.q):
                return strategy
        return None

    def _escape(self, kind: str, strategy: Strategy | None = None) -> bool:
        """Run the next escape strategy (or ``strategy``); False when none is left (the run
        is STUCK)."""
        opts = self.opts
        if not self.strategies or len(self.events) >= opts.max_escapes:
            return False
        if strategy is None:
            self._backtrack_if_worse()
            strategy = self.strategies[len(self.events) % len(self.strategies)]
        self.close("apf")
        first = len(self.trace.path) - 1
        ctx = EscapeContext(self.field, self.q.copy(), self.rng, self._sub_descent,
                            min(opts.max_step, 0.01), self.segments)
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
        state, points = field.evaluate(q)
        scale = 1.0
        for _ in range(iterations):
            step = self._line_step((q, state, points), scale, self.row_time(base + len(rows)),
                                   True)
            if step.kind == "stalled":
                break
            scale = step.scale
            if step.kind == "backtrack":
                continue
            q, state, points = step.q, step.state, step.points
            rows.append(q)
            if field.escape.target is not None and field.virtual_reached(q):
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
        if not self.fwd.segments.is_free(self.fwd.q, self.bwd.q, resolution, margin=margin):
            return False
        self._join(segment_steps(self.fwd.q, self.bwd.q, resolution, slack=0.0))
        return True

    def _join(self, n_checks: int) -> None:
        """Forward rows + the joining segment + the reverse rows backwards (ending at the goal)."""
        fwd, trace = self.fwd, self.fwd.trace
        fwd.close("apf")
        first = len(trace.path) - 1
        qa, qb = fwd.q, self.bwd.q
        for qk in _segment_rows(fwd.field, qa, qb, n_checks)[:-1]:
            trace.add_unevaluated(qk)
        trace.segments.append(("connect", first, len(trace.path)))
        self._append_reverse(trace)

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
    if not SegmentChecker(field.distance, field.options.dt).is_free(q, goal, resolution, t0,
                                                                   margin):
        return False
    first = len(trace.path) - 1
    rows = _segment_rows(field, q, goal, segment_steps(q, goal, resolution, slack=0.0))
    for k, qk in enumerate(rows):
        qk = goal.copy() if k == len(rows) - 1 else qk
        trace.add_unevaluated(qk, float(np.max(np.abs(goal - qk))))
    trace.segments.append(("connect", first, len(trace.path) - 1))
    return True


def _segment_rows(field: PotentialField, qa: np.ndarray, qb: np.ndarray, n_checks: int
                  ) -> list[np.ndarray]:
    """Rows of a checked straight segment (``qb`` last): one per check with moving obstacles
    (each row is a clock tick the check was made at), else ``max_step`` apart."""
    n = n_checks if field.dynamic else segment_steps(qa, qb, field.options.max_step, slack=0.0)
    return [segment_point(qa, qb, k, n) for k in range(1, n + 1)]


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
