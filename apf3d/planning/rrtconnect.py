"""A sampling-based baseline (OMPL RRTConnect) and a path shortcutter, on the exact geometry.

* :func:`plan_rrtconnect` plans in the robot's joint space with OMPL's RRTConnect. States are
  checked with :class:`apf3d.collision.validate.CollisionChecker` (exact meshes, environment and
  self), and
  motions with a custom OMPL motion validator that checks *exactly* the configurations
  :func:`apf3d.validate_path` checks on a segment (no joint moves more than
  ``resolution`` between two checks, the same interpolation formula), so an RRTConnect path
  passes the independent validation by construction.
  The search itself is lazy: RRTConnect checks its motions at ``search_resolution`` (0.05 rad),
  most of which never reach the solution; the solution's edges are then checked at
  ``resolution``, and an edge that fails there is planned again at ``resolution`` (its own
  RRTConnect between its two ends) and spliced in.
* :func:`shortcut` shortens any joint path (an RRT path or an APF path of hundreds of small
  steps): random shortcuts between two rows, then waypoint reduction. Segments are checked
  midpoints first with an early exit.

Determinism: :func:`plan_rrtconnect` seeds OMPL's global seed generator (``ompl.util.RNG``) before
it builds anything, so every OMPL random generator it creates (state sampler, nearest-neighbour
structure) gets the same seed for the same ``seed``. RRTConnect is single-threaded and stops at its
first solution, so the same seed gives the same path whenever the problem is solved (or stopped by
``max_iterations``) before ``time_limit``; only a run cut by the wall-clock limit depends on timing.
Give ``max_iterations`` (and a generous ``time_limit``) for a result that never depends on timing.

Both handle static obstacles only (a moving obstacle raises InvalidParameter). OMPL
(``pip install ompl``, the ``apf3d[ompl]`` extra) is imported on first use.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from apf3d.collision.validate import RESOLUTION, CollisionChecker, check_endpoints, validate_path
from apf3d.exceptions import DimensionMismatch, InvalidParameter
from apf3d.problems.scene import Obstacle, Scene
from apf3d.result import PlanResult, PlanStatus
from apf3d.robots.robot import Robot

#: Motion-check resolution (rad) of the RRTConnect search; the solution is re-checked (and
#: repaired) at the caller's resolution.
SEARCH_RESOLUTION = 0.05
#: Influence distance (m) of the distance model that fills ``PlanResult.clearance``: exact
#: clearances below it, a (finite) lower bound above it.
CLEARANCE_INFLUENCE = 0.5
#: Before shortcutting, an RRTConnect path is subdivided so that no segment is longer than this
#: (rad, infinity norm): the random shortcuts can then start and end inside long RRT edges.
SUBDIVIDE_STEP = 0.1
#: Random shortcut attempts made by :func:`plan_rrtconnect` when ``simplify`` is true.
SHORTCUT_ITERATIONS = 200


# ---------------------------------------------------------------------- path helpers
def path_length(path: np.ndarray) -> float:
    """Joint-space length of a path (rad): the sum of the Euclidean norms of its steps."""
    path = np.asarray(path, dtype=float)
    if path.ndim != 2:
        raise DimensionMismatch(f"path must have shape (N, nq), got {path.shape}")
    if len(path) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _steps(delta: np.ndarray, resolution: float) -> int:
    """Number of checks of a segment: the same formula as :func:`apf3d.validate_path`."""
    return max(1, int(np.ceil(np.max(np.abs(delta)) / resolution - 1e-9)))


@functools.lru_cache(maxsize=4096)
def _bisection_order(n: int) -> tuple[int, ...]:
    """Interior indices 1..n-1 of a segment of ``n`` steps, midpoints first (breadth first)."""
    order: list[int] = []
    intervals = [(0, n)]
    while intervals:
        nxt = []
        for lo, hi in intervals:
            if hi - lo < 2:
                continue
            mid = (lo + hi) // 2
            order.append(mid)
            nxt.append((lo, mid))
            nxt.append((mid, hi))
        intervals = nxt
    return tuple(order)


def segment_is_free(checker: CollisionChecker, qa: np.ndarray, qb: np.ndarray,
                    resolution: float = RESOLUTION, end_first: bool = True) -> bool:
    """True when the straight joint segment ``qa -> qb`` is collision-free.

    The configurations checked are exactly those :func:`apf3d.validate_path` checks
    for a path row ``qa`` followed by ``qb``: ``qa + (qb - qa) * (k / n)``, ``k = 1..n``, with
    the same ``n``; ``qa`` itself is assumed free. They are visited midpoints first and the check
    stops at the first collision; the end (``k = n``) comes first when ``end_first`` is true (a
    sampled state, likely to collide), last otherwise (a path row, known to be free).
    """
    delta = qb - qa
    n = _steps(delta, resolution)
    order = _bisection_order(n)
    ks = (n, *order) if end_first else (*order, n)
    for k in ks:
        if checker.first_collision(qa + delta * (k / n)) is not None:
            return False
    return True


def subdivide(path: np.ndarray, max_step: float) -> np.ndarray:
    """Insert rows on the straight segments so no step exceeds ``max_step`` (rad, inf norm)."""
    path = np.asarray(path, dtype=float)
    rows = [path[0]]
    for i in range(1, len(path)):
        delta = path[i] - path[i - 1]
        n = max(1, int(np.ceil(np.max(np.abs(delta)) / max_step - 1e-9)))
        rows.extend(path[i - 1] + delta * (k / n) for k in range(1, n))
        rows.append(path[i])
    return np.array(rows)


# ---------------------------------------------------------------------- shortcutting
def shortcut(
    robot: Robot,
    obstacles: Sequence[Obstacle] | Scene,
    path: np.ndarray,
    *,
    seed: int = 0,
    iterations: int = 200,
    resolution: float = RESOLUTION,
    checker: CollisionChecker | None = None,
) -> np.ndarray:
    """Shorten a collision-free joint path; the result is a subset of its rows.

    1. Random shortcutting: ``iterations`` times, pick two rows ``i < j`` (``np.random``'s
       ``default_rng(seed)``) and replace the rows between them by the straight segment when that
       is collision-free and shorter.
    2. Waypoint reduction: from the start, jump to the furthest row a free straight segment
       reaches (doubling then bisection search), then one pass drops every remaining row whose
       removal keeps the straight segment between its neighbours collision-free.

    Every new segment is checked at exactly the configurations :func:`validate_path` checks at
    ``resolution`` (exact geometry, environment and self collisions), midpoints first with an early
    exit. The output is validated once more before it is returned, so it never fails
    ``validate_path(robot, obstacles, out, resolution)``. The first and last rows are kept exactly.

    Args:
        robot: the robot.
        obstacles: the obstacles, or a scene.
        path: (N, nq) joint path (rad), collision-free at ``resolution``.
        seed: seed of the random choices; the same seed gives the same output.
        iterations: random shortcut attempts (0: waypoint reduction only).
        resolution: maximum joint motion (rad) between two collision checks.
        checker: a :class:`CollisionChecker` of this robot and these obstacles to reuse.

    Returns:
        The shortened (M, nq) path, ``M <= N``.

    Raises:
        InvalidParameter: bad arguments, a moving obstacle, or ``path`` itself is not
            collision-free (the shortcut cannot make it valid).
    """
    path = _check_path(robot, path)
    if resolution <= 0 or not np.isfinite(resolution):
        raise InvalidParameter(f"resolution must be positive, got {resolution}")
    if isinstance(iterations, bool) or not isinstance(iterations, int | np.integer) \
            or iterations < 0:
        raise InvalidParameter(f"iterations must be an integer >= 0, got {iterations!r}")
    obs = obstacles.obstacles if isinstance(obstacles, Scene) else tuple(obstacles)
    if any(o.is_moving for o in obs) or (checker is not None and checker.has_moving_obstacles):
        raise InvalidParameter("shortcut handles static obstacles only (a moving obstacle "
                               "makes a segment's validity depend on time)")
    if checker is None:
        checker = CollisionChecker(robot, obs)
    rows = _drop_duplicates(path)
    rows = _random_shortcuts(checker, rows, np.random.default_rng(seed), int(iterations),
                             resolution)
    rows = _reduce_waypoints(checker, _furthest_visible(checker, rows, resolution), resolution)
    out = np.array(rows)
    validation = checker.check_path(out, resolution)
    if not validation.valid:
        # By construction this only happens when the input path was not collision-free.
        raise InvalidParameter(f"shortcut: the path is not collision-free "
                               f"({validation.collision}); shortcut needs a valid path")
    return out


def _check_path(robot: Robot, path: np.ndarray) -> np.ndarray:
    path = np.asarray(path, dtype=float)
    if path.ndim != 2 or path.shape[1] != robot.nq or len(path) == 0:
        raise DimensionMismatch(f"path must have shape (N, {robot.nq}), got {path.shape}")
    if not np.all(np.isfinite(path)):
        raise InvalidParameter("path has non-finite values")
    return path


def _drop_duplicates(path: np.ndarray) -> list[np.ndarray]:
    """The rows, without repeats of the previous row (a zero step checks nothing new)."""
    rows = [path[0].copy()]
    for q in path[1:]:
        if not np.array_equal(q, rows[-1]):
            rows.append(q.copy())
    if len(rows) == 1 and len(path) > 1:
        rows.append(path[-1].copy())  # keep a (start, goal) pair for a zero-length path
    return rows


def _random_shortcuts(checker: CollisionChecker, rows: list[np.ndarray],
                      rng: np.random.Generator, iterations: int, resolution: float
                      ) -> list[np.ndarray]:
    cum = _cumulative_length(rows)
    for _ in range(iterations):
        m = len(rows)
        if m < 3:
            break
        i, j = (int(v) for v in rng.integers(0, m, size=2))
        if i > j:
            i, j = j, i
        if j - i < 2:
            continue
        direct = float(np.linalg.norm(rows[j] - rows[i]))
        if cum[j] - cum[i] - direct <= 1e-9 * max(1.0, direct):
            continue  # already straight: nothing to gain
        if segment_is_free(checker, rows[i], rows[j], resolution, end_first=False):
            rows = rows[:i + 1] + rows[j:]
            cum = _cumulative_length(rows)
    return rows


def _furthest_visible(checker: CollisionChecker, rows: list[np.ndarray], resolution: float
                      ) -> list[np.ndarray]:
    """From each kept row, jump to the furthest row reachable by a free straight segment.

    The furthest row is searched by doubling then bisection (O(log N) segment checks per kept
    row, instead of one check per dropped row): cheap on APF paths of hundreds of rows.
    Visibility is not monotonic, so this may keep a row the next pass can still drop.
    """
    out = [rows[0]]
    a, last = 0, len(rows) - 1
    while a < last:
        good, bad, span = a + 1, None, 2  # a -> a + 1 is a segment of the input
        while good < last:
            k = min(a + span, last)
            if not segment_is_free(checker, rows[a], rows[k], resolution, end_first=False):
                bad = k
                break
            good, span = k, span * 2
        if bad is not None:
            while bad - good > 1:
                mid = (good + bad) // 2
                if segment_is_free(checker, rows[a], rows[mid], resolution, end_first=False):
                    good = mid
                else:
                    bad = mid
        out.append(rows[good])
        a = good
    return out


def _reduce_waypoints(checker: CollisionChecker, rows: list[np.ndarray], resolution: float
                      ) -> list[np.ndarray]:
    """One pass: drop each row whose neighbours are joined by a free straight segment."""
    if len(rows) < 3:
        return rows
    out = [rows[0]]
    for i in range(1, len(rows) - 1):
        # rows[i] can go when out[-1] -> rows[i + 1] is free; out[-1] -> rows[i] is known free.
        if not segment_is_free(checker, out[-1], rows[i + 1], resolution, end_first=False):
            out.append(rows[i])
    out.append(rows[-1])
    return out


def _cumulative_length(rows: list[np.ndarray]) -> np.ndarray:
    steps = np.linalg.norm(np.diff(np.array(rows), axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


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

        def __init__(self, si: Any, checker: CollisionChecker, nq: int, resolution: float
                     ) -> None:
            super().__init__(si)
            self.checker = checker
            self.nq = nq
            self.resolution = resolution

        def checkMotion(self, s1: Any, s2: Any) -> bool:  # noqa: N802 - OMPL's name
            qa = _to_array(s1, self.nq)
            qb = _to_array(s2, self.nq)
            return segment_is_free(self.checker, qa, qb, self.resolution, end_first=True)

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
    checker = CollisionChecker(robot, scene.obstacles)

    solved, raw, iterations, solve_time = _solve_lazy(robot, checker, start, goal, time_limit,
                                                      seed, resolution, search_resolution,
                                                      max_iterations)
    path = raw
    simplify_time = 0.0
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
            simplify_time = time.perf_counter() - t0
    validation = validate_path(robot, scene, path, resolution=min(resolution, RESOLUTION))
    return PlanResult(
        status=PlanStatus.REACHED if solved else PlanStatus.MAX_ITERATIONS,
        success=bool(solved and validation.valid),
        path=path,
        clearance=_clearances(robot, scene.obstacles, path),
        potential=np.zeros(len(path)),
        goal_distance=np.max(np.abs(path - goal), axis=1),
        iterations=iterations,
        planning_time_s=solve_time + simplify_time,
        validation=validation,
        scene=scene.name,
        robot=robot.name,
        joint_names=robot.joint_names,
        segments=(("rrtconnect", 0, len(path) - 1),),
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


def _solve_lazy(robot: Robot, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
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
        if not segment_is_free(checker, qa, qb, resolution, end_first=False):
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


def _solve(robot: Robot, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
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
        setup.setStateValidityChecker(
            lambda state: checker.first_collision(_to_array(state, nq)) is None)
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


def _clearances(robot: Robot, obstacles: Sequence[Obstacle], path: np.ndarray) -> np.ndarray:
    """Robot-obstacle clearance (m) at each row, finite (a bound far from every obstacle)."""
    from apf3d.collision.distance import DistanceModel

    dm = DistanceModel(robot, tuple(obstacles), influence_distance=CLEARANCE_INFLUENCE,
                       self_influence_distance=0.0)
    out = np.empty(len(path))
    for i, q in enumerate(path):
        dm.update(q)
        out[i] = dm.contacts().clearance
    return out
