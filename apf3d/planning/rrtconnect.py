"""A sampling-based baseline (OMPL RRTConnect) on the exact geometry.

* :func:`plan_rrtconnect` plans in the robot's joint space with OMPL's RRTConnect. States and
  motions are checked by :class:`apf3d.collision.edges.EdgeChecker`: a state is free when the
  exact checker (:class:`apf3d.collision.validate.CollisionChecker`: exact meshes, environment
  and self) says so, a motion when it finds no collision at *exactly* the configurations
  :func:`apf3d.validate_path` checks on a segment (no joint moves more than ``resolution``
  between two checks, the same interpolation formula), so an RRTConnect path passes the
  independent validation's samples by construction (its certification of the motion between
  samples can still find a graze: then the shortcut's output gives way to the raw RRT path,
  and a raw path that grazes is reported with ``success=False``). The edge checker gives those
  answers in one compiled call per motion (conservative advancement on the convex shapes: only
  configurations where the convex shapes touch go to the exact checker), a custom OMPL motion
  validator calls it.
  The search itself is lazy: RRTConnect checks its motions at ``search_resolution`` (0.05 rad),
  most of which never reach the solution; the solution's edges are then checked at
  ``resolution``, and an edge that fails there is planned again at ``resolution`` (its own
  RRTConnect between its two ends) and spliced in.
  With ``simplify`` the solution is shortened by :func:`apf3d.planning.shortcut.shortcut`.

Determinism: :func:`plan_rrtconnect` seeds OMPL's global seed generator (``ompl.util.RNG``) before
it builds anything, so every OMPL random generator it creates (state sampler, nearest-neighbour
structure) gets the same seed for the same ``seed``. RRTConnect is single-threaded and stops at its
first solution, so the same seed gives the same path whenever the problem is solved (or stopped by
``max_iterations``) before ``time_limit``; only a run cut by the wall-clock limit depends on timing.
Give ``max_iterations`` (and a generous ``time_limit``) for a result that never depends on timing.

It handles static obstacles only (a moving obstacle raises InvalidParameter). OMPL
(``pip install ompl``, the ``apf3d[ompl]`` extra) is imported on first use.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np

from apf3d.collision.distance import path_clearances
from apf3d.collision.edges import EdgeChecker
from apf3d.collision.validate import RESOLUTION, validate_path
from apf3d.exceptions import InvalidParameter
from apf3d.planning.shortcut import SUBDIVIDE_STEP, shortcut, subdivide
from apf3d.problems.checks import check_endpoints
from apf3d.problems.scene import Scene
from apf3d.result import PlanResult, PlanStatus, Validation
from apf3d.robots.robot import Robot

#: Motion-check resolution (rad) of the RRTConnect search; the solution is re-checked (and
#: repaired) at the caller's resolution.
SEARCH_RESOLUTION = 0.05
#: Random shortcut attempts made by :func:`plan_rrtconnect` when ``simplify`` is true.
SHORTCUT_ITERATIONS = 200


# ---------------------------------------------------------------------- RRTConnect
def _import_ompl() -> tuple[Any, Any, Any]:
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as exc:  # pragma: no cover - ompl is an optional dependency
        raise InvalidParameter("plan_rrtconnect needs OMPL: pip install 'apf3d[ompl]'") from exc
    return ob, og, ou


@functools.cache
def _motion_validator_class() -> type:
    ob, _, _ = _import_ompl()

    class ExactMotionValidator(ob.MotionValidator):  # type: ignore[name-defined]
        """Checks a motion at the configurations :func:`validate_path` would check."""

        def __init__(self, si: Any, checker: EdgeChecker, nq: int, resolution: float) -> None:
            super().__init__(si)
            self.checker = checker
            self.nq = nq
            self.resolution = resolution

        def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 - OMPL's name
            qa = _to_array(s1, self.nq)
            qb = _to_array(s2, self.nq)
            return self.checker.is_free(qa, qb, self.resolution, end_first=True)

    return ExactMotionValidator


def _to_array(state: Any, nq: int) -> np.ndarray:
    return np.array([state[i] for i in range(nq)], dtype=float)


def plan_rrtconnect(
    scene: Scene,
    *,
    time_limit: float = 5.0,
    seed: int = 0,
    resolution: float = RESOLUTION,
    simplify: bool = True,
    max_iterations: int | None = None,
    search_resolution: float = SEARCH_RESOLUTION,
) -> PlanResult:
    """Plan from ``scene.start`` to the joint goal ``scene.goal.q`` with OMPL's RRTConnect.

    Args:
        scene: the problem; only joint goals are supported.
        time_limit: wall-clock limit (s) of the RRTConnect search.
        seed: seed of OMPL's random generators (and of the shortcutter); see the module
            docstring for what is deterministic.
        resolution: maximum joint motion (rad) between two collision checks of a motion.
        simplify: shorten the path with :func:`shortcut` (exact checks, so the result stays
            valid); its time is part of ``planning_time_s``.
        max_iterations: also stop after this many RRTConnect iterations (a budget that does not
            depend on the machine's speed); None: the time limit only.
        search_resolution: motion-check resolution (rad) of the search (see the module
            docstring); at or below ``resolution`` the search checks at ``resolution`` directly.

    Returns:
        A :class:`~apf3d.result.PlanResult`: status REACHED when RRTConnect found an exact
        solution, else MAX_ITERATIONS with the best partial path of the start tree (at least the
        start). ``success`` = solved and the path passes :func:`validate_path` (at
        ``min(resolution, 0.01)``). ``clearance`` is the robot-obstacle clearance at each row
        (exact below 0.5 m, a finite lower bound above; inf only in a scene without obstacles,
        as with :func:`apf3d.plan`), ``potential`` is zero, ``goal_distance`` is
        ``|q - q_goal|_inf`` (rad), ``iterations`` counts RRTConnect iterations.

    Raises:
        InvalidParameter: a position goal, a moving obstacle, or bad arguments.
        StartInCollision: the start or the goal collides.
    """
    if scene.goal.q is None:
        raise InvalidParameter("plan_rrtconnect supports joint goals only (goal.q), "
                               "not position goals")
    if any(o.is_moving for o in scene.obstacles):
        raise InvalidParameter("plan_rrtconnect plans among static obstacles only; "
                               f"{', '.join(o.name for o in scene.obstacles if o.is_moving)} move")
    _check_options(time_limit, seed, resolution, max_iterations)
    _check_options(time_limit, seed, search_resolution, max_iterations)
    robot = scene.robot
    start = robot.check_configuration(scene.start, "start")
    goal = robot.check_configuration(scene.goal.q, "goal.q")
    check_endpoints(scene)
    checker = EdgeChecker(robot, scene.obstacles)

    solved, raw, iterations, solve_time = _solve_lazy(robot, checker, start, goal, time_limit,
                                                      seed, resolution, search_resolution,
                                                      max_iterations)
    path = raw
    simplify_time = 0.0
    judge = min(resolution, RESOLUTION)
    validation = None
    if solved:
        path[0], path[-1] = start, goal
        if simplify and len(path) > 2:
            t0 = time.perf_counter()
            try:
                path = shortcut(robot, scene.obstacles, subdivide(path, SUBDIVIDE_STEP),
                                seed=seed, iterations=SHORTCUT_ITERATIONS,
                                resolution=resolution, checker=checker)
            except InvalidParameter:  # pragma: no cover - the RRT path is valid by construction
                path = raw
            # The shortcut's segments are checked at their samples; validate_path also
            # certifies the motion between them. A shortcut that grazes an obstacle between
            # two samples gives way to the RRT path, on the clock (as the shortcut's own
            # certified check_path did before the edge checker).
            validation = validate_path(robot, scene, path, resolution=judge)
            if not validation.valid and path is not raw:
                path = raw
                validation = validate_path(robot, scene, path, resolution=judge)
            simplify_time = time.perf_counter() - t0
    if validation is None:
        validation = validate_path(robot, scene, path, resolution=judge)
    return joint_path_result(scene, path, solved, validation, iterations,
                             solve_time + simplify_time, "rrtconnect")


def joint_path_result(scene: Scene, path: np.ndarray, solved: bool, validation: Validation,
                      iterations: int, planning_time_s: float, segment: str) -> PlanResult:
    """The :class:`~apf3d.result.PlanResult` of a sampling planner's joint-space path to
    ``scene.goal.q``: REACHED when ``solved`` (else MAX_ITERATIONS), ``success`` = solved and
    ``validation`` passed, the clearance at each row (:func:`path_clearances`), no potential,
    ``goal_distance`` = ``|q - q_goal|_inf`` (rad), one segment named ``segment``."""
    robot = scene.robot
    goal = np.asarray(scene.goal.q, dtype=float)
    return PlanResult(
        status=PlanStatus.REACHED if solved else PlanStatus.MAX_ITERATIONS,
        success=bool(solved and validation.valid),
        path=path,
        clearance=path_clearances(robot, scene.obstacles, path),
        potential=np.zeros(len(path)),
        goal_distance=np.max(np.abs(path - goal), axis=1),
        iterations=iterations,
        planning_time_s=planning_time_s,
        validation=validation,
        scene=scene.name,
        robot=robot.name,
        joint_names=robot.joint_names,
        segments=((segment, 0, len(path) - 1),),
        t=np.arange(len(path), dtype=float),
    )


def _check_options(time_limit: float, seed: int, resolution: float,
                   max_iterations: int | None) -> None:
    if isinstance(time_limit, bool) or not isinstance(time_limit, int | float) \
            or not np.isfinite(time_limit) or time_limit <= 0:
        raise InvalidParameter(f"time_limit must be a positive number (s), got {time_limit!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameter(f"seed must be an integer >= 0, got {seed!r}")
    if isinstance(resolution, bool) or not isinstance(resolution, int | float) \
            or not np.isfinite(resolution) or resolution <= 0:
        raise InvalidParameter(f"resolution must be a positive number (rad), got {resolution!r}")
    if max_iterations is not None and (isinstance(max_iterations, bool)
                                       or not isinstance(max_iterations, int | np.integer)
                                       or max_iterations <= 0):
        raise InvalidParameter(f"max_iterations must be a positive integer or None, "
                               f"got {max_iterations!r}")


def _solve_lazy(robot: Robot, checker: EdgeChecker, start: np.ndarray, goal: np.ndarray,
                time_limit: float, seed: int, resolution: float, search_resolution: float,
                max_iterations: int | None) -> tuple[bool, np.ndarray, int, float]:
    """RRTConnect at ``search_resolution``, then every edge of its solution checked at
    ``resolution``; a failing edge is re-planned at ``resolution`` and spliced in. Returns
    (solved?, path rows, iterations, time in s); unsolved: the rows checked so far."""
    if search_resolution <= resolution:
        return _solve(robot, checker, start, goal, time_limit, seed, resolution, max_iterations)
    t0 = time.perf_counter()
    solved, rows, iterations, _ = _solve(robot, checker, start, goal, time_limit, seed,
                                         search_resolution, max_iterations)
    if not solved:
        return False, rows, iterations, time.perf_counter() - t0
    out = [rows[0]]
    for k, (qa, qb) in enumerate(zip(rows[:-1], rows[1:], strict=True)):
        if not checker.is_free(qa, qb, resolution, end_first=False):
            left = time_limit - (time.perf_counter() - t0)
            budget = None if max_iterations is None else max_iterations - iterations
            if left <= 0 or (budget is not None and budget <= 0):
                return False, np.array(out), iterations, time.perf_counter() - t0
            ok, sub, count, _ = _solve(robot, checker, qa, qb, left, seed + 1 + k, resolution,
                                       budget)
            iterations += count
            if not ok:
                return False, np.array(out), iterations, time.perf_counter() - t0
            out.extend(sub[1:-1])
        out.append(qb)
    return True, np.array(out), iterations, time.perf_counter() - t0


def _solve(robot: Robot, checker: EdgeChecker, start: np.ndarray, goal: np.ndarray,
           time_limit: float, seed: int, resolution: float, max_iterations: int | None
           ) -> tuple[bool, np.ndarray, int, float]:
    """Run RRTConnect: (exact solution?, path rows, iterations, solve time in s)."""
    ob, og, ou = _import_ompl()
    nq = robot.nq
    previous_level = ou.getLogLevel()
    try:
        # Re-seeding OMPL's seed generator after earlier OMPL use logs an error but does reseed
        # it; every random generator created below is then seeded from ``seed``.
        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        ou.RNG.setSeed(int(seed) % 0xFFFFFFFE + 1)  # OMPL seeds are > 0 and 32 bits
        ou.setLogLevel(ou.LogLevel.LOG_WARN)

        space = ob.RealVectorStateSpace(nq)
        bounds = ob.RealVectorBounds(nq)
        for i, (lo, hi) in enumerate(zip(robot.lower, robot.upper, strict=True)):
            bounds.setLow(i, float(lo))
            bounds.setHigh(i, float(hi))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(lambda state: checker.state_free(_to_array(state, nq)))
        si = setup.getSpaceInformation()
        validator = _motion_validator_class()(si, checker, nq, resolution)
        si.setMotionValidator(validator)
        s_start, s_goal = space.allocState(), space.allocState()
        for i in range(nq):
            s_start[i] = float(start[i])
            s_goal[i] = float(goal[i])
        setup.setStartAndGoalStates(s_start, s_goal)
        setup.setPlanner(og.RRTConnect(si))

        count = [0]
        t0 = time.perf_counter()
        deadline = t0 + float(time_limit)

        def terminate() -> bool:
            if max_iterations is not None and count[0] >= max_iterations:
                return True
            if time.perf_counter() >= deadline:
                return True
            count[0] += 1
            return False

        setup.solve(ob.PlannerTerminationCondition(terminate))
        solve_time = time.perf_counter() - t0
        solved = bool(setup.haveExactSolutionPath())
        if setup.haveSolutionPath():
            states = setup.getSolutionPath().getStates()
            rows = np.array([_to_array(s, nq) for s in states])
        else:
            rows = start[None, :].copy()
        if len(rows) == 0 or not np.array_equal(rows[0], start):
            rows = np.vstack([start, rows]) if len(rows) else start[None, :].copy()
        if solved and not np.array_equal(rows[-1], goal):  # pragma: no cover - OMPL ends there
            rows = np.vstack([rows, goal])
        return solved, rows, count[0], solve_time
    finally:
        ou.setLogLevel(previous_level)

