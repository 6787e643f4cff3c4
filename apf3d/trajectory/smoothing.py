"""Executable motions from planned paths: simplify, smooth, time-parameterize, re-validate.

A planned path (the APF's hundreds of small steps, or an RRT's few long edges) is geometry
only. :func:`make_trajectory` turns it into a :class:`~apf3d.trajectory.timing.Trajectory` a robot
can execute:

1. :func:`simplify`: :func:`apf3d.planning.shortcut.shortcut` (random shortcuts, then waypoint
   reduction, exact collision checks), repeated on the re-subdivided result while it keeps
   getting shorter; optionally a clearance margin on the planner's distance model.
2. :func:`smooth`: every corner of the simplified polyline is rounded by a quadratic Bezier arc
   (tangent to both segments); each arc is checked on the exact geometry (the configurations
   :func:`apf3d.validate_path` checks) and shrunk, then dropped, where it collides.
3. :func:`apf3d.trajectory.timing.time_parameterize` (TOPP-RA, URDF velocity limits,
   :data:`apf3d.trajectory.timing.DEFAULT_ACCELERATION_LIMITS`).
4. The trajectory is sampled at ``rate_hz`` and the samples are re-validated with
   :func:`apf3d.validate_path` (densely interpolated between samples). When that
   fails, the next candidate is timed: smoothed -> simplified -> smoothed and simplified
   again keeping a :data:`FALLBACK_CLEARANCE` margin on the new segments -> the raw path (a
   warning names the stage used and why the others failed). Shortcuts end where they touch an
   obstacle, and the timed spline may leave the polyline by up to 1e-3 rad, hence the margin
   stage. A trajectory that fails validation is never returned: :class:`TrajectoryError` is
   raised when even the raw path cannot be timed validly.

Moving obstacles
----------------
Shortcuts and smoothing change *when* the arm is where, so a scene with a moving obstacle is
timed from the raw planned path only, and the sampled trajectory is re-validated against the
obstacles at *its own* sample times (``validate_path(..., t=sample_times)``). When it collides,
:class:`MovingObstacleRetimingError` is raised: the scene cannot be retimed. Matching the
planner clock (``result.t``) instead is not possible in general: the planner's clock moves the
arm faster than the URDF velocity and acceleration limits allow (``panda_thrown_ball``: 0.83 s
on the planner clock, 1.49 s time-optimal at the full limits), and slowing down
(``velocity_scale``) only moves the arm later into the ball.

``apf3d bench-trajectory FILE.json [...] --every 5`` (:mod:`apf3d.tools.trajectory_bench`)
compares the processed APF paths with RRTConnect + shortcut on problem-set/1 files (see
``docs/trajectories.md``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from apf3d.collision.validate import RESOLUTION, CollisionChecker, validate_path
from apf3d.exceptions import Apf3dError, InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.paths import check_path, drop_duplicate_rows
from apf3d.planning.shortcut import SUBDIVIDE_STEP, segment_is_free, shortcut, subdivide
from apf3d.problems.scene import Scene
from apf3d.result import PlanResult, path_length
from apf3d.robots.robot import Robot
from apf3d.trajectory.timing import (
    DEFAULT_ACCELERATION_LIMITS,
    DEFAULT_MAX_DEVIATION,
    TimeParameterizationError,
    Trajectory,
    time_parameterize,
)

__all__ = [
    "DEFAULT_CORNER_RADIUS",
    "FALLBACK_CLEARANCE",
    "MovingObstacleRetimingError",
    "TrajectoryChoice",
    "TrajectoryError",
    "choose_trajectory",
    "make_trajectory",
    "resolve_acceleration_limits",
    "simplify",
    "smooth",
]

log = logging.getLogger(__name__)

#: Default corner radius of :func:`smooth` (rad, Euclidean joint-space distance from the corner
#: at which the rounding arc leaves each segment; at most half of each segment).
DEFAULT_CORNER_RADIUS = 0.25
#: :func:`simplify` runs at most this many shortcut rounds ...
SIMPLIFY_ROUNDS = 4
#: ... and stops when a round shortens the path by less than this fraction.
SIMPLIFY_MIN_GAIN = 1e-3
#: When a shortcut round's output grazes an obstacle (passes the shortcut's own checker but not
#: a fresh :func:`validate_path`), the round is redone keeping this margin (m, planner geometry).
GRAZING_MARGIN = 1e-3
#: When the trajectory along the simplified (and smoothed) path collides (a shortcut that
#: grazes an obstacle, and the timed spline leaves the polyline by up to
#: ``DEFAULT_MAX_DEVIATION`` rad), :func:`make_trajectory` simplifies and smooths again keeping
#: this margin (m, planner geometry) on the new segments before it falls back to the raw path.
FALLBACK_CLEARANCE = 5e-3
#: A corner arc that collides is retried with half the radius down to this radius (rad).
MIN_CORNER_RADIUS = 0.01
#: Largest joint-space spacing (rad) of the points sampled on a corner arc.
ARC_SPACING = 0.02
# time_parameterize's spline may leave the polyline by max_deviation; when the samples collide
# the candidate is timed again with these tighter bounds before falling back.
_MAX_DEVIATIONS = (DEFAULT_MAX_DEVIATION, DEFAULT_MAX_DEVIATION / 10.0)
_DUPLICATE = 1e-9


class TrajectoryError(Apf3dError, RuntimeError):
    """No candidate path gives a trajectory whose samples pass :func:`validate_path`."""


class MovingObstacleRetimingError(TrajectoryError):
    """A scene with moving obstacles cannot be retimed: the time-parameterized trajectory
    collides with a moving obstacle at its own times."""


# ---------------------------------------------------------------------- helpers
def _obstacles(scene: Scene | Sequence[Obstacle]) -> tuple[Obstacle, ...]:
    return tuple(scene.obstacles) if isinstance(scene, Scene) else tuple(scene)


def _static_obstacles(scene: Scene | Sequence[Obstacle], what: str) -> tuple[Obstacle, ...]:
    obs = _obstacles(scene)
    moving = [o.name for o in obs if o.is_moving]
    if moving:
        raise InvalidParameter(f"{what} handles static obstacles only ({', '.join(moving)} "
                               "move: a new segment's validity depends on time)")
    return obs


def _check_nonnegative(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) \
            or not math.isfinite(float(value)) or value < 0:
        raise InvalidParameter(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


class _MarginChecker(CollisionChecker):
    """Exact collision checks, plus a planner-geometry clearance margin on new segments.

    :func:`apf3d.planning.shortcut.segment_is_free` asks :meth:`first_collision` about every
    configuration of a candidate segment; here a configuration also "collides" when the
    planner's distance model (:class:`apf3d.collision.distance.DistanceModel`, convex link geometry)
    puts it closer than ``margin`` to an obstacle. :meth:`check_path` (shortcut's final check
    of its output, which keeps input segments that may be closer) uses the exact check only.
    """

    def __init__(self, robot: Robot, obstacles: tuple[Obstacle, ...], margin: float) -> None:
        from apf3d.collision.distance import DistanceModel

        super().__init__(robot, obstacles)
        self.margin = float(margin)
        self._dm = DistanceModel(robot, obstacles, influence_distance=self.margin + 0.01,
                                 self_influence_distance=0.0)
        self._enforce = True

    def clearance(self, q: np.ndarray) -> tuple[float, int]:
        """Planner-geometry clearance (m) at ``q`` and its pair (-1 if none computed)."""
        self._dm.update(q)
        c = self._dm.contacts()
        env = np.flatnonzero(~c.is_self)
        if env.size == 0:
            return c.lower_bound, -1
        k = int(env[np.argmin(c.distance[env])])
        d = float(c.distance[k])
        return (d, int(c.pair[k])) if d <= c.lower_bound else (c.lower_bound, -1)

    def first_collision(self, q: np.ndarray) -> tuple[str, str, bool] | None:
        hit = super().first_collision(q)
        if hit is not None or not self._enforce:
            return hit
        d, pair = self.clearance(q)
        if d < self.margin:
            if pair < 0:  # pragma: no cover - the influence distance exceeds the margin
                return "?", "?", False
            link, other = self._dm.pair_names(pair)
            return link, other, False
        return None

    def check_path(self, path: np.ndarray, resolution: float = RESOLUTION,
                   t: np.ndarray | None = None, certify: bool = True) -> Any:
        self._enforce = False
        try:
            return super().check_path(path, resolution, t, certify)
        finally:
            self._enforce = True


# ---------------------------------------------------------------------- simplify
def simplify(
    robot: Robot,
    scene: Scene | Sequence[Obstacle],
    path: np.ndarray,
    *,
    seed: int = 0,
    clearance: float = 0.0,
    iterations: int = 200,
    rounds: int = SIMPLIFY_ROUNDS,
    resolution: float = RESOLUTION,
) -> np.ndarray:
    """Shorten a collision-free path with :func:`apf3d.planning.shortcut.shortcut`.

    Each round subdivides the current path (:data:`apf3d.planning.shortcut.SUBDIVIDE_STEP`, so
    that shortcuts can start and end inside long segments) and shortcuts it with seed
    ``seed + round``; rounds stop after ``rounds`` or when one shortens the path by less than
    :data:`SIMPLIFY_MIN_GAIN`. The same arguments give the same output.

    Every round's output is re-validated with a fresh :func:`validate_path`: a shortcut that
    grazes an obstacle (a penetration of ~1e-6 m, within coal's GJK tolerance) can pass the
    shortcutter's own, reused checker and fail a fresh one. Such a round is redone with a
    :data:`GRAZING_MARGIN` clearance on the new segments, and dropped if it still fails.

    Args:
        robot: the robot.
        scene: the scene, or its obstacles (static only).
        path: (N, nq) collision-free joint path (rad), e.g. ``result.path``.
        seed: seed of the random shortcuts.
        clearance: margin (m). When > 0, a new straight segment is accepted only if the exact
            check passes AND the planner's distance model (convex link geometry, the distances
            the APF uses) keeps every checked configuration at least ``clearance`` from every
            obstacle. Parts of the input closer than that (e.g. next to a goal that touches a
            shelf) are kept as they are.
        iterations: random shortcut attempts per round.
        rounds: maximum number of shortcut rounds (>= 1).
        resolution: maximum joint motion (rad) between two collision checks.

    Returns:
        (M, nq) path, first and last rows exactly those of ``path``; it passes
        ``validate_path(robot, scene, out, resolution)`` and is never longer than ``path``.

    Raises:
        InvalidParameter: bad arguments, a moving obstacle, or ``path`` collides.
    """
    obstacles = _static_obstacles(scene, "simplify")
    p = check_path(path, robot.nq)
    margin = _check_nonnegative("clearance", clearance)
    if isinstance(rounds, bool) or not isinstance(rounds, int | np.integer) or rounds < 1:
        raise InvalidParameter(f"rounds must be an integer >= 1, got {rounds!r}")
    checker = (_MarginChecker(robot, obstacles, margin) if margin > 0
               else CollisionChecker(robot, obstacles))
    grazing: _MarginChecker | None = None
    out = p
    length = path_length(p)
    for k in range(int(rounds)):
        args = (robot, obstacles, out, seed + k, iterations, resolution, k == 0)
        new = _shortcut_round(checker, *args)
        if new is None:
            if grazing is None:
                grazing = _MarginChecker(robot, obstacles, max(margin, GRAZING_MARGIN))
            new = _shortcut_round(grazing, *args)
            if new is None:
                log.info("simplify: round %d grazes an obstacle even with a %.0e m margin; "
                         "stopping", k, grazing.margin)
                break
        new_length = path_length(new)
        gain = length - new_length
        if new_length <= length:
            out, length = new, new_length
        if gain < SIMPLIFY_MIN_GAIN * max(length, 1e-12):
            break
    return out


def _shortcut_round(checker: CollisionChecker, robot: Robot, obstacles: tuple[Obstacle, ...],
                    path: np.ndarray, seed: int, iterations: int, resolution: float,
                    first: bool) -> np.ndarray | None:
    """One shortcut round, or None when its output fails a fresh :func:`validate_path`."""
    try:
        new = shortcut(robot, obstacles, subdivide(path, SUBDIVIDE_STEP), seed=seed,
                       iterations=iterations, resolution=resolution, checker=checker)
    except InvalidParameter:
        if first:
            raise  # the input path collides
        return None  # pragma: no cover - a previous round's output is valid
    # A fresh checker: at grazing contacts (penetrations ~1e-6 m, coal's GJK tolerance) a reused
    # checker's answer can depend on its query history (cached GJK guesses).
    return new if validate_path(robot, obstacles, new, resolution).valid else None


# ---------------------------------------------------------------------- smooth
def _corner_arc(a: np.ndarray, w: np.ndarray, b: np.ndarray, radius: float,
                spacing: float) -> np.ndarray:
    """Points of the quadratic Bezier rounding corner ``w`` between segments ``a-w`` and
    ``w-b``: from ``w - radius u_in`` to ``w + radius u_out``, control point ``w``."""
    u_in = (w - a) / np.linalg.norm(w - a)
    u_out = (b - w) / np.linalg.norm(b - w)
    p0, p2 = w - radius * u_in, w + radius * u_out
    n = max(4, int(math.ceil(2.0 * radius / spacing)))
    s = np.linspace(0.0, 1.0, n + 1)[:, None]
    return (1 - s) ** 2 * p0 + 2 * s * (1 - s) * w + s**2 * p2


def smooth(
    robot: Robot,
    scene: Scene | Sequence[Obstacle],
    path: np.ndarray,
    *,
    radius: float = DEFAULT_CORNER_RADIUS,
    clearance: float = 0.0,
    resolution: float = RESOLUTION,
    spacing: float = ARC_SPACING,
) -> np.ndarray:
    """Round the corners of a collision-free polyline; the result stays collision-free.

    Every interior waypoint ``w`` is replaced by a quadratic Bezier arc from ``w - r u_in`` to
    ``w + r u_out`` (control point ``w``, tangent to both segments; ``r = min(radius, half of
    each adjacent segment)``), sampled every ``spacing`` rad or finer. Each arc is checked on the
    exact geometry at exactly the configurations :func:`apf3d.validate_path` checks at
    ``resolution`` (and, if ``clearance`` > 0, must keep that margin on the planner's distance
    model, as in :func:`simplify`); a failing arc is retried with half the radius, down to
    :data:`MIN_CORNER_RADIUS`, and the corner is kept sharp if none fits. The straight parts
    left between arcs lie on the input's segments. Finally the whole output is validated with
    :func:`validate_path`; a corner whose arc or neighbouring straight part collides is
    reverted to the sharp corner until it passes. Meant for simplified paths (a few long
    segments); on a raw APF path of tiny steps it changes little.

    Args:
        robot: the robot.
        scene: the scene, or its obstacles (static only).
        path: (N, nq) collision-free polyline (rad).
        radius: corner radius (rad, Euclidean), see above; 0 returns the path unchanged.
        clearance: margin (m) the arcs keep on the planner's distance model.
        resolution: maximum joint motion (rad) between two collision checks.
        spacing: largest spacing (rad) of the points sampled on an arc.

    Returns:
        (M, nq) polyline with the same first and last rows (consecutive duplicates dropped);
        it passes ``validate_path(robot, scene, out, resolution)`` and is never longer than
        ``path`` (an arc is shorter than the two half-segments it replaces).

    Raises:
        InvalidParameter: bad arguments, a moving obstacle, or ``path`` collides.
    """
    obstacles = _static_obstacles(scene, "smooth")
    p = drop_duplicate_rows(check_path(path, robot.nq), _DUPLICATE, keep_pair=True)
    radius = _check_nonnegative("radius", radius)
    margin = _check_nonnegative("clearance", clearance)
    for name, v in (("resolution", resolution), ("spacing", spacing)):
        if _check_nonnegative(name, v) <= 0:
            raise InvalidParameter(f"{name} must be > 0, got {v!r}")
    first = validate_path(robot, obstacles, p, resolution)
    if not first.valid:
        raise InvalidParameter(f"smooth: the path is not collision-free ({first.collision}); "
                               "smooth needs a valid path")
    n = len(p)
    if n < 3 or radius <= 0:
        return p
    checker = (_MarginChecker(robot, obstacles, margin) if margin > 0
               else CollisionChecker(robot, obstacles))
    lengths = np.linalg.norm(np.diff(p, axis=0), axis=1)
    arcs: dict[int, np.ndarray] = {}
    for i in range(1, n - 1):
        u_in, u_out = (p[i] - p[i - 1]) / lengths[i - 1], (p[i + 1] - p[i]) / lengths[i]
        if float(u_in @ u_out) > 1.0 - 1e-9:
            continue  # collinear: nothing to round
        r = min(radius, 0.5 * lengths[i - 1], 0.5 * lengths[i])
        while r >= MIN_CORNER_RADIUS:
            arc = _corner_arc(p[i - 1], p[i], p[i + 1], r, spacing)
            if all(segment_is_free(checker, arc[k - 1], arc[k], resolution, end_first=False)
                   for k in range(1, len(arc))):
                arcs[i] = arc
                break
            r *= 0.5
    while True:
        rows, owner = _assemble(p, arcs)
        check = validate_path(robot, obstacles, rows, resolution)
        if check.valid:
            return rows
        c = check.collision
        step = c.step if c is not None else 0
        culprits = {owner[k] for k in (step - 1, step) if 0 <= k < len(owner)} - {-1}
        if not culprits:  # pragma: no cover - only arcs and input segments are there
            return p
        for i in culprits:
            arcs.pop(i, None)


def _assemble(p: np.ndarray, arcs: dict[int, np.ndarray]) -> tuple[np.ndarray, list[int]]:
    rows, owner = [p[0]], [-1]
    for i in range(1, len(p) - 1):
        pts = arcs.get(i)
        if pts is None:
            rows.append(p[i])
            owner.append(-1)
            continue
        for q in pts:
            if np.linalg.norm(q - rows[-1]) > _DUPLICATE:
                rows.append(q)
                owner.append(i)
    rows.append(p[-1])
    owner.append(-1)
    return np.array(rows), owner


# ---------------------------------------------------------------------- trajectory
def resolve_acceleration_limits(robot: Robot, acceleration_limits: Any = None) -> np.ndarray:
    """``acceleration_limits`` (rad/s^2) as an array, or by default the robot's
    :data:`~apf3d.trajectory.timing.DEFAULT_ACCELERATION_LIMITS` (InvalidParameter if it has
    none)."""
    if acceleration_limits is not None:
        return np.asarray(acceleration_limits, dtype=float)
    if robot.name not in DEFAULT_ACCELERATION_LIMITS:
        raise InvalidParameter(
            f"no default acceleration limits for robot {robot.name!r} (known: "
            f"{', '.join(sorted(DEFAULT_ACCELERATION_LIMITS))}); pass acceleration_limits")
    return np.asarray(DEFAULT_ACCELERATION_LIMITS[robot.name], dtype=float)


def _input_path(robot: Robot, result_or_path: Any) -> np.ndarray:
    if isinstance(result_or_path, PlanResult):
        r = result_or_path
        if not r.success:
            why = f"status {r.status.value}"
            if r.validation.collision is not None:
                why += f", {r.validation.collision}"
            raise TrajectoryError(f"the plan is not a validated solution ({why}): "
                                  "nothing to time")
        return check_path(r.path, robot.nq)
    return check_path(result_or_path, robot.nq)


def _timed_candidate(
    robot: Robot, obstacles: tuple[Obstacle, ...], path: np.ndarray, *, rate_hz: float,
    vlim: np.ndarray, alim: np.ndarray, velocity_scale: float, acceleration_scale: float,
    moving: bool, resolution: float,
) -> tuple[Trajectory | None, str, float]:
    """Time ``path`` and validate its samples: (trajectory or None, reason of the failure,
    duration (s) of the last trajectory timed, nan if none)."""
    reason, duration = "", float("nan")
    for max_dev in _MAX_DEVIATIONS:
        try:
            traj = time_parameterize(path, vlim, alim, joint_names=robot.joint_names,
                                     velocity_scale=velocity_scale,
                                     acceleration_scale=acceleration_scale,
                                     max_deviation=max_dev)
        except TimeParameterizationError as exc:
            reason = f"time parameterization failed: {exc}"
            continue
        duration = traj.duration
        t, q, _, _ = traj.sample(rate_hz)
        try:
            check = validate_path(robot, obstacles, q, resolution=resolution,
                                  t=t if moving else None)
        except InvalidParameter as exc:  # a spline around a path along a joint limit
            reason = f"the sampled trajectory ({traj.duration:.3f} s) is invalid: {exc}"
            continue
        if check.valid:
            return traj, "", duration
        c = check.collision
        at = f" at t = {t[min(c.step, len(t) - 1)]:.3f} s" if c is not None else ""
        reason = f"the sampled trajectory ({traj.duration:.3f} s) collides{at}: {c}"
        if moving:
            break  # the spline is not the problem: the timing is
    return None, reason, duration


def _static_candidates(
    robot: Robot, obstacles: tuple[Obstacle, ...], path: np.ndarray, tag: str, *,
    simplify: bool, smooth: bool, seed: int, clearance: float, corner_radius: float,
    resolution: float,
) -> list[tuple[str, Callable[[], np.ndarray]]]:
    """(stage name, lazy path) of the smoothed and the simplified candidates."""
    cache: dict[str, np.ndarray] = {}

    def simplified() -> np.ndarray:
        if "path" not in cache:
            cache["path"] = _simplify(robot, obstacles, path, seed=seed, clearance=clearance,
                                      resolution=resolution)
        return cache["path"]

    base = simplified if simplify else (lambda: path)
    out: list[tuple[str, Callable[[], np.ndarray]]] = []
    if smooth:
        out.append((f"smoothed{tag}", lambda: _smooth(robot, obstacles, base(),
                                                      radius=corner_radius,
                                                      clearance=clearance,
                                                      resolution=resolution)))
    if simplify:
        out.append((f"simplified{tag}", simplified))
    return out


@dataclass(frozen=True, eq=False)
class TrajectoryChoice:
    """The trajectory :func:`make_trajectory` returns, with the candidate it was timed from.

    Attributes:
        trajectory: the validated trajectory.
        stage: the candidate's name ("smoothed", "simplified", ..., "raw"; see
            :func:`make_trajectory`).
        path: the candidate's geometric (M, nq) path.
    """

    trajectory: Trajectory
    stage: str
    path: np.ndarray


def choose_trajectory(
    robot: Robot, scene: Scene | Sequence[Obstacle], result_or_path: Any, *,
    rate_hz: float = 100.0, velocity_scale: float = 1.0, acceleration_scale: float = 1.0,
    acceleration_limits: Any = None, simplify: bool = True, smooth: bool = True, seed: int = 0,
    clearance: float = 0.0, corner_radius: float = DEFAULT_CORNER_RADIUS,
    resolution: float = RESOLUTION,
) -> TrajectoryChoice:
    """:func:`make_trajectory` (the same arguments), also saying which candidate was timed."""
    obstacles = _obstacles(scene)
    path = _input_path(robot, result_or_path)
    vlim = robot.velocity_limit
    alim = resolve_acceleration_limits(robot, acceleration_limits)
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, int | float | np.floating) \
            or not math.isfinite(rate_hz) or rate_hz <= 0:
        raise InvalidParameter(f"rate_hz must be a positive number, got {rate_hz!r}")
    moving = any(o.is_moving for o in obstacles)
    if not moving:
        raw_check = validate_path(robot, obstacles, path, resolution=resolution)
        if not raw_check.valid:
            raise TrajectoryError(f"the path itself collides ({raw_check.collision}): "
                                  "nothing to time")
    candidates: list[tuple[str, Callable[[], np.ndarray]]] = []
    if moving:
        if simplify or smooth:
            log.info("moving obstacles: the raw path is timed as planned "
                     "(no simplification or smoothing)")
    else:
        margins = [clearance] + ([FALLBACK_CLEARANCE] if clearance < FALLBACK_CLEARANCE else [])
        for k, margin in enumerate(margins):
            tag = "" if k == 0 else f" ({margin * 1e3:g} mm margin)"
            candidates += _static_candidates(
                robot, obstacles, path, tag, simplify=simplify, smooth=smooth, seed=seed,
                clearance=margin, corner_radius=corner_radius, resolution=resolution)
    candidates.append(("raw", lambda: path))
    failures: list[str] = []
    for stage, build in candidates:
        geometric = build()
        traj, reason, duration = _timed_candidate(
            robot, obstacles, geometric, rate_hz=float(rate_hz), vlim=vlim, alim=alim,
            velocity_scale=velocity_scale, acceleration_scale=acceleration_scale,
            moving=moving, resolution=resolution)
        if traj is not None:
            if failures:
                log.warning("trajectory: fell back to the %s path (%s)", stage,
                            "; ".join(failures))
            log.info("trajectory: %s path, %.3f s", stage, traj.duration)
            return TrajectoryChoice(traj, stage, geometric)
        failures.append(f"{stage}: {reason}")
        log.info("trajectory: the %s path gives no valid trajectory: %s", stage, reason)
    if moving:
        names = ", ".join(o.name for o in obstacles if o.is_moving)
        clock = ""
        if isinstance(result_or_path, PlanResult) and len(result_or_path.t):
            planned = float(result_or_path.t[-1] - result_or_path.t[0])
            clock = f"; the plan assumed {planned:.3f} s on the planner clock"
            if duration > planned:
                clock += ", faster than the joint limits allow"
        raise MovingObstacleRetimingError(
            f"the scene cannot be retimed: the time-parameterized trajectory of the planned "
            f"path collides with the moving obstacle(s) {names} at its own times "
            f"({failures[-1].split(': ', 1)[1]}){clock}")
    raise TrajectoryError("no valid trajectory: " + "; ".join(failures))


def make_trajectory(
    robot: Robot,
    scene: Scene | Sequence[Obstacle],
    result_or_path: PlanResult | np.ndarray,
    *,
    rate_hz: float = 100.0,
    velocity_scale: float = 1.0,
    acceleration_scale: float = 1.0,
    acceleration_limits: Sequence[float] | np.ndarray | None = None,
    simplify: bool = True,
    smooth: bool = True,
    seed: int = 0,
    clearance: float = 0.0,
    corner_radius: float = DEFAULT_CORNER_RADIUS,
    resolution: float = RESOLUTION,
) -> Trajectory:
    """An executable, validated trajectory along a planned path.

    Args:
        robot: the robot.
        scene: the scene, or its obstacles.
        result_or_path: a successful :class:`~apf3d.result.PlanResult` or an (N, nq) path.
        rate_hz: sampling rate (Hz) at which the trajectory is validated (use the same rate
            for :meth:`Trajectory.sample` / ``to_json``).
        velocity_scale, acceleration_scale: fractions in (0, 1] of the limits.
        acceleration_limits: (nq,) rad/s^2; default
            :data:`apf3d.trajectory.timing.DEFAULT_ACCELERATION_LIMITS` of ``robot.name``. Velocity
            limits are the URDF's (``robot.velocity_limit``).
        simplify: shorten the path with :func:`simplify` first (static scenes).
        smooth: round its corners with :func:`smooth` (static scenes).
        seed: seed of :func:`simplify`.
        clearance: margin (m) of :func:`simplify`.
        corner_radius: radius (rad) of :func:`smooth`.
        resolution: collision-check resolution (rad) of every validation.

    Returns
        Returns:
        A :class:`~apf3d.Trajectory` from the path's first row to its last, at rest
        at both ends, within the limits, whose samples at ``rate_hz`` (densely interpolated)
        pass :func:`apf3d.validate_path` (with moving obstacles: at the samples'
        times). Candidates are tried in the order smoothed, simplified, smoothed and
        simplified with a :data:`FALLBACK_CLEARANCE` margin (when ``clearance`` is smaller),
        raw; a fallback logs a warning on the ``apf3d.trajectory.smoothing`` logger.

    Raises:
        TrajectoryError: the result is not a validated solution, or no candidate (not even
            the raw path) gives a valid trajectory.
        MovingObstacleRetimingError: moving obstacles, and the timed raw path collides with
            one at its own times (see the module docstring).
        InvalidParameter: bad arguments (e.g. unknown robot without ``acceleration_limits``).
    """
    return choose_trajectory(
        robot, scene, result_or_path, rate_hz=rate_hz, velocity_scale=velocity_scale,
        acceleration_scale=acceleration_scale, acceleration_limits=acceleration_limits,
        simplify=simplify, smooth=smooth, seed=seed, clearance=clearance,
        corner_radius=corner_radius, resolution=resolution).trajectory


_simplify = simplify
_smooth = smooth
