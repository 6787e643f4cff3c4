"""The shortcutter of joint paths on the exact geometry, and its exact segment check.

:func:`shortcut` shortens any collision-free joint path (an RRT path or an APF path of hundreds
of small steps): random shortcuts between two rows, then waypoint reduction. Every new segment is
checked by :func:`segment_is_free` at the configurations :func:`apf3d.validate_path` checks
(:mod:`apf3d.geometry.paths`), coarse to fine with an early exit.

It lives in ``planning`` and not in ``trajectory`` because a planner needs it:
:func:`apf3d.planning.rrtconnect.plan_rrtconnect` (``simplify=True``, and so the hybrid planner)
shortcuts its own path; :mod:`apf3d.trajectory.smoothing` imports it from here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from apf3d.collision.edges import EdgeChecker, sampled_is_free
from apf3d.collision.validate import RESOLUTION, CollisionChecker
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.paths import (
    check_path,
    drop_duplicate_rows,
    segment_point,
    segment_steps,
)
from apf3d.problems.scene import Scene
from apf3d.robots.robot import Robot

#: Before shortcutting, an RRTConnect path is subdivided so that no segment is longer than this
#: (rad, infinity norm): the random shortcuts can then start and end inside long RRT edges.
SUBDIVIDE_STEP = 0.1


def segment_is_free(checker: CollisionChecker | EdgeChecker, qa: np.ndarray, qb: np.ndarray,
                    resolution: float = RESOLUTION, end_first: bool = True) -> bool:
    """True when the straight joint segment ``qa -> qb`` is collision-free.

    The configurations checked are exactly those :func:`apf3d.validate_path` checks
    for a path row ``qa`` followed by ``qb``: the samples ``k = 1..n`` of
    :func:`apf3d.geometry.paths.segment_steps`; ``qa`` itself is assumed free. With a
    :class:`~apf3d.collision.validate.CollisionChecker` they are visited coarse to fine
    (:func:`apf3d.collision.edges.sampled_is_free`) and the check stops at the first
    collision; the end (``k = n``) comes first when ``end_first`` is true (a sampled state,
    likely to collide), last otherwise (a path row, known to be free). An
    :class:`~apf3d.collision.edges.EdgeChecker` gives the same answer in one compiled call per
    edge (conservative advancement; exact checks only where the convex shapes touch).
    """
    if isinstance(checker, EdgeChecker):
        return checker.is_free(qa, qb, resolution, end_first)
    return sampled_is_free(checker, qa, qb, resolution, end_first)


def subdivide(path: np.ndarray, max_step: float) -> np.ndarray:
    """Insert rows on the straight segments so no step exceeds ``max_step`` (rad, inf norm)."""
    path = np.asarray(path, dtype=float)
    rows = [path[0]]
    for i in range(1, len(path)):
        n = segment_steps(path[i - 1], path[i], max_step)
        rows.extend(segment_point(path[i - 1], path[i], k, n) for k in range(1, n))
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
    checker: CollisionChecker | EdgeChecker | None = None,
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
    exit. The output is checked once more before it is returned: with a
    :class:`CollisionChecker` by its ``check_path`` (which also certifies the motion between the
    samples), so it never fails ``validate_path(robot, obstacles, out, resolution)``; with an
    :class:`~apf3d.collision.edges.EdgeChecker` at the samples (first row, then every segment),
    the check the planner's motions get: ``validate_path`` still judges the result, and may find
    a collision between two samples. The first and last rows are kept exactly.

    Args:
        robot: the robot.
        obstacles: the obstacles, or a scene.
        path: (N, nq) joint path (rad), collision-free at ``resolution``.
        seed: seed of the random choices; the same seed gives the same output.
        iterations: random shortcut attempts (0: waypoint reduction only).
        resolution: maximum joint motion (rad) between two collision checks.
        checker: a :class:`CollisionChecker` or an
            :class:`~apf3d.collision.edges.EdgeChecker` (the same answers, compiled) of this
            robot and these obstacles to reuse.

    Returns:
        The shortened (M, nq) path, ``M <= N``.

    Raises:
        InvalidParameter: bad arguments, a moving obstacle, or ``path`` itself is not
            collision-free (the shortcut cannot make it valid).
    """
    path = check_path(path, robot.nq)
    if resolution <= 0 or not np.isfinite(resolution):
        raise InvalidParameter(f"resolution must be positive, got {resolution}")
    if isinstance(iterations, bool) or not isinstance(iterations, int | np.integer) \
            or iterations < 0:
        raise InvalidParameter(f"iterations must be an integer >= 0, got {iterations!r}")
    obs = obstacles.obstacles if isinstance(obstacles, Scene) else tuple(obstacles)
    exact = checker.exact if isinstance(checker, EdgeChecker) else checker
    if any(o.is_moving for o in obs) or (exact is not None and exact.has_moving_obstacles):
        raise InvalidParameter("shortcut handles static obstacles only (a moving obstacle "
                               "makes a segment's validity depend on time)")
    if checker is None or exact is None:
        checker = exact = CollisionChecker(robot, obs)
    # a zero step checks nothing new; a (start, goal) pair stays for a zero-length path
    rows = list(drop_duplicate_rows(path, 0.0, keep_pair=True))
    rows = _random_shortcuts(checker, rows, np.random.default_rng(seed), int(iterations),
                             resolution)
    rows = _reduce_waypoints(checker, _furthest_visible(checker, rows, resolution), resolution)
    out = np.array(rows)
    if not _path_is_free(checker, out, resolution):
        # By construction this only happens when the input path was not collision-free.
        validation = exact.check_path(out, resolution)
        raise InvalidParameter(f"shortcut: the path is not collision-free "
                               f"({validation.collision}); shortcut needs a valid path")
    return out


def _path_is_free(checker: CollisionChecker | EdgeChecker, path: np.ndarray,
                  resolution: float) -> bool:
    """``checker.check_path(path, resolution).valid``: the first row, then every segment's
    samples; an :class:`~apf3d.collision.edges.EdgeChecker` gives the same answer in one
    compiled call per segment."""
    if not isinstance(checker, EdgeChecker):
        return checker.check_path(path, resolution).valid
    return checker.state_free(path[0]) and all(
        checker.is_free(a, b, resolution, end_first=False)
        for a, b in zip(path[:-1], path[1:], strict=True))


def _random_shortcuts(checker: CollisionChecker | EdgeChecker, rows: list[np.ndarray],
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


def _furthest_visible(checker: CollisionChecker | EdgeChecker, rows: list[np.ndarray],
                      resolution: float) -> list[np.ndarray]:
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


def _reduce_waypoints(checker: CollisionChecker | EdgeChecker, rows: list[np.ndarray],
                      resolution: float) -> list[np.ndarray]:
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
