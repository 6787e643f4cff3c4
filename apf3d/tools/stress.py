"""Stress testing behind ``apf3d stress``: random scenes, planned and independently re-checked.

:func:`generate` draws random problems for one robot: spheres, boxes and capsules around the arm (a
fifth of them thin: small balls, plates and wires, which a coarse collision check can miss),
a random collision-free start inside the joint limits, and a random collision-free joint goal
(sometimes an end-effector position goal, the end effector of a random collision-free
configuration, so that it is reachable). The ``clutter`` kind (:func:`clutter_scene`) is a
tabletop: the hand above a table at the start and at the goal, 3-8 objects between them, the
straight joint-space segment blocked; OMPL RRTConnect's share of them (``reference``) says how
many are reachable. Problem ``k`` of seed ``S`` comes from
``np.random.default_rng([S, k])``: it does not depend on how many problems are drawn, so a
failure is reproduced from ``(S, k)`` alone (``apf3d stress --seed S --scenes k+1``), and every
case carries its scene as a dict of TOML keys (:func:`apf3d.problems.loading.scene_from_dict` reads
it back).

:func:`run_stress` plans every problem with :func:`apf3d.plan` and re-checks every reported
success independently of the planner (:func:`recheck`): :func:`apf3d.validate_path` at
:data:`RECHECK_RESOLUTION` (half the planner's own validation step), the first row exactly the
start, every row finite and inside the joint limits, and the last row at the goal within the
planner's tolerance. A success that fails any of these is a *false success*.

Cases are plain data (JSON-able dicts in and out), so they run in a process pool
(``--workers``) with the same results as in this process, in the same order.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from apf3d.exceptions import Apf3dError, InvalidParameter
from apf3d.robots.robot import EXAMPLE_ROBOTS
from apf3d.tools.bench import RECHECK_RESOLUTION, map_ordered

#: Robots ``apf3d stress`` knows: every robot ``Robot.from_example`` loads.
ROBOTS = EXAMPLE_ROBOTS
#: Format tag of STRESS.json.
FORMAT = "stress/1"
#: Fraction of problems with an end-effector position goal instead of a joint goal.
POSITION_GOAL_FRACTION = 0.25
#: Fraction of thin obstacles (small balls, plates, wires: the ones a coarse collision check
#: steps over), and their thickness range (m, radius or half thickness).
THIN_FRACTION = 0.2
THIN_MIN, THIN_MAX = 0.002, 0.01
#: Attempts at a collision-free configuration before the obstacles are drawn again.
_CONFIG_ATTEMPTS = 200
#: Obstacle sets drawn before a problem is given up (a robot boxed in at every try).
_SCENE_ATTEMPTS = 50

#: Random configurations (seed 0) whose end-effector positions give an arm's reach.
REACH_SAMPLES = 200

# A configuration inside the limits of the first robots (the others use their q0), to load them
# through the scene cache.
_HOME = {
    "panda": [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
    "ur5": [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0],
    "planar3": [0.0, 0.0, 0.0],
}


@dataclass(frozen=True)
class Workspace:
    """Where obstacles are drawn for one robot (m).

    Obstacle centres are ``centre + r u``, ``u`` a random unit vector (in the plane z = 0 for a
    planar arm, with a small random z), ``r`` uniform in ``[r_min, r_max]``.
    """

    centre: tuple[float, float, float]
    r_min: float
    r_max: float
    size_min: float
    size_max: float
    max_obstacles: int
    planar: bool = False


#: The first robots' workspaces, kept so that their seeds draw the problems they always drew;
#: every other arm's comes from its reach (:func:`workspace`).
WORKSPACES = {
    "panda": Workspace((0.0, 0.0, 0.33), 0.25, 0.85, 0.03, 0.12, 6),
    "ur5": Workspace((0.0, 0.0, 0.09), 0.25, 0.85, 0.03, 0.12, 6),
    "planar3": Workspace((0.0, 0.0, 0.0), 0.4, 2.6, 0.05, 0.2, 5, planar=True),
}


def workspace(robot: Any) -> Workspace:
    """Where obstacles are drawn for ``robot``: :data:`WORKSPACES` for the first robots, else
    around its shoulder (the origin of its second joint at ``q0``) out to its reach ``R`` (the
    largest shoulder-to-end-effector distance over :data:`REACH_SAMPLES` random configurations,
    seed 0): ``r`` in ``[0.3 R, R]``, sizes ``[0.035 R, 0.14 R]``, up to 6 obstacles (the
    Panda's table in units of its reach)."""
    if robot.name in WORKSPACES:
        return WORKSPACES[robot.name]
    import pinocchio as pin

    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.q0)
    centre = np.array(data.oMi[min(2, robot.model.njoints - 1)].translation)
    rng = np.random.default_rng(0)
    samples = rng.uniform(robot.lower, robot.upper, size=(REACH_SAMPLES, robot.nq))
    reach = max(float(np.linalg.norm(robot.end_effector_position(q) - centre)) for q in samples)
    x, y, z = (float(v) for v in centre)
    return Workspace((x, y, z), 0.3 * reach, reach, 0.035 * reach,
                     0.14 * reach, 6)


@dataclass(frozen=True)
class StressCase:
    """One generated problem: its index, the seed it came from and the scene (TOML keys)."""

    index: int
    seed: int
    scene: dict[str, Any] = field(hash=False)


# ---------------------------------------------------------------------- generation
@functools.lru_cache(maxsize=8)
def _robot(name: str) -> Any:
    from apf3d.problems.loading import scene_from_dict

    if name not in ROBOTS:
        raise InvalidParameter(f"unknown robot {name!r}; valid: {', '.join(ROBOTS)}")
    home = _home(name)
    return scene_from_dict({"name": "home", "robot": name, "start": home,
                            "goal": {"q": home}}, check_collisions=False).robot


@functools.lru_cache(maxsize=16)
def _home(name: str) -> list[float]:
    if name in _HOME:
        return _HOME[name]
    from apf3d.robots.robot import Robot

    return [float(x) for x in Robot.from_example(name).q0]


def _unit(rng: np.random.Generator, planar: bool) -> np.ndarray:
    while True:
        v = rng.normal(size=3)
        if planar:
            v[2] = 0.0
        n = float(np.linalg.norm(v))
        if n > 1e-6:
            return v / n


def _random_obstacles(rng: np.random.Generator, ws: Workspace) -> list[dict[str, Any]]:
    n = int(rng.integers(1, ws.max_obstacles + 1))
    out = []
    for i in range(n):
        kind = str(rng.choice(["sphere", "box", "capsule"]))
        r = float(rng.uniform(ws.r_min, ws.r_max))
        pos = np.asarray(ws.centre) + r * _unit(rng, ws.planar)
        if ws.planar:
            pos[2] = float(rng.uniform(-0.05, 0.05))
        item: dict[str, Any] = {"name": f"{kind}{i}", "type": kind,
                                "position": [float(x) for x in pos]}
        size = float(rng.uniform(ws.size_min, ws.size_max))
        thin = float(rng.uniform(THIN_MIN, THIN_MAX)) if rng.random() < THIN_FRACTION else None
        if kind == "sphere":
            item["radius"] = size if thin is None else thin
        elif kind == "box":  # a thin box is a plate
            half = rng.uniform(0.5, 1.0, 3) * size
            if thin is not None:
                half[int(rng.integers(3))] = thin
            item["half_extents"] = [float(x) for x in half]
        else:  # a thin capsule is a wire
            item["radius"] = 0.5 * size if thin is None else thin
            item["length"] = float(rng.uniform(1.0, 4.0) * size)
        if kind != "sphere":
            quat = rng.normal(size=4)
            item["quaternion_xyzw"] = [float(x) for x in quat / np.linalg.norm(quat)]
        out.append(item)
    return out


def _free_configuration(rng: np.random.Generator, robot: Any, checker: Any) -> np.ndarray | None:
    for _ in range(_CONFIG_ATTEMPTS):
        q = rng.uniform(robot.lower, robot.upper)
        if checker.first_collision(q) is None:
            return q
    return None


def random_scene(robot_name: str, seed: int, index: int) -> dict[str, Any]:
    """Problem ``index`` of ``seed`` for ``robot_name``, as a dict of TOML scene keys.

    Raises:
        InvalidParameter: unknown robot, or no collision-free start and goal were found.
    """
    from apf3d.collision.validate import CollisionChecker
    from apf3d.problems.loading import scene_from_dict

    robot = _robot(robot_name)
    ws = workspace(robot)
    rng = np.random.default_rng([seed, index])
    home = _home(robot_name)
    for _ in range(_SCENE_ATTEMPTS):
        obstacles = _random_obstacles(rng, ws)
        draft = scene_from_dict({"name": "draft", "robot": robot_name, "start": home,
                                 "goal": {"q": home}, "obstacles": obstacles},
                                check_collisions=False)
        checker = CollisionChecker(robot, draft.obstacles)
        start = _free_configuration(rng, robot, checker)
        goal_q = _free_configuration(rng, robot, checker) if start is not None else None
        if start is None or goal_q is None:
            continue
        goal: dict[str, Any]
        if rng.random() < POSITION_GOAL_FRACTION:
            position = robot.end_effector_position(goal_q)
            if ws.planar:
                position[2] = 0.0
            goal = {"position": [float(x) for x in position]}
        else:
            goal = {"q": [float(x) for x in goal_q]}
        return {"name": f"stress_{robot_name}_{seed}_{index}", "robot": robot_name,
                "start": [float(x) for x in start], "goal": goal, "obstacles": obstacles}
    raise InvalidParameter(f"no collision-free start and goal for problem {index} of seed {seed}")


#: Scene kinds of :func:`generate`: ``random`` (:func:`random_scene`) and ``clutter``
#: (:func:`clutter_scene`).
KINDS = ("random", "clutter")
#: Clutter scenes: how many objects stand between the start and the goal, and their sizes (m,
#: in units of the Panda's reach; scaled by the arm's reach / 0.85).
CLUTTER_OBJECTS = (3, 8)
CLUTTER_SIZE = (0.03, 0.07)
#: Clutter scenes: the table top (m, Panda units): x range, y half width, top height below the
#: base, and the region of the hand above it (x range, |y| range, height range above the top).
TABLE_X, TABLE_Y, TABLE_TOP = (0.3, 1.0), 0.7, -0.02
HAND_X, HAND_Y, HAND_Z = (0.35, 0.7), (0.15, 0.5), (0.05, 0.45)
#: Clutter scenes: the start and the goal are the arm's home configuration plus this much
#: normal noise per joint (rad), clipped into the limits: arm poses a user would give above a
#: table, not anywhere in the UR5's +-2 pi joint ranges.
CLUTTER_SIGMA = 0.8


def _hand_configuration(rng: np.random.Generator, robot: Any, checker: Any, side: float,
                        scale: float) -> np.ndarray | None:
    """A collision-free configuration near the home one (:data:`CLUTTER_SIGMA`) whose end
    effector is above the table on the ``side`` (+1 or -1) of y (rejection sampling)."""
    home = np.asarray(_home(robot.name), dtype=float)
    for _ in range(20 * _CONFIG_ATTEMPTS):
        q = np.clip(home + rng.normal(0.0, CLUTTER_SIGMA, robot.nq), robot.lower, robot.upper)
        x, y, z = robot.end_effector_position(q) / scale
        if not (HAND_X[0] <= x <= HAND_X[1] and HAND_Y[0] <= side * y <= HAND_Y[1]
                and HAND_Z[0] <= z - TABLE_TOP <= HAND_Z[1]):
            continue
        if checker.first_collision(q) is None:
            return q
    return None


def _clutter(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, scale: float
             ) -> list[dict[str, Any]]:
    """The table and 3-8 boxes, spheres and cylinders around the hand's straight line
    from ``a`` to ``b`` (m); the first one on it."""
    x0, x1 = TABLE_X
    table = {"name": "table", "type": "box",
             "position": [0.5 * (x0 + x1) * scale, 0.0, (TABLE_TOP - 0.02) * scale],
             "half_extents": [0.5 * (x1 - x0) * scale, TABLE_Y * scale, 0.02 * scale]}
    out: list[dict[str, Any]] = [table]
    n = int(rng.integers(CLUTTER_OBJECTS[0], CLUTTER_OBJECTS[1] + 1))
    for i in range(n):
        kind = str(rng.choice(["sphere", "box", "cylinder"]))
        t = float(rng.uniform(0.3, 0.7))
        spread = 0.0 if i == 0 else 0.12 * scale
        pos = a + t * (b - a) + rng.normal(0.0, spread, 3)
        pos[2] = max(pos[2], (TABLE_TOP + 0.02) * scale)
        size = float(rng.uniform(*CLUTTER_SIZE)) * scale
        item: dict[str, Any] = {"name": f"{kind}{i}", "type": kind,
                                "position": [float(v) for v in pos]}
        if kind == "sphere":
            item["radius"] = size
        elif kind == "box":
            item["half_extents"] = [float(v) for v in rng.uniform(0.6, 1.4, 3) * size]
        else:
            item["radius"] = 0.7 * size
            item["length"] = float(rng.uniform(2.0, 5.0) * size)
        if kind != "sphere":
            yaw = float(rng.uniform(0.0, np.pi))
            item["quaternion_xyzw"] = [0.0, 0.0, float(np.sin(0.5 * yaw)),
                                       float(np.cos(0.5 * yaw))]
        out.append(item)
    return out


def clutter_scene(robot_name: str, seed: int, index: int) -> dict[str, Any]:
    """Problem ``index`` of ``seed`` of the ``clutter`` kind: a table in front of the arm, the
    hand above it on one side at the start and on the other at the joint goal (both near the
    home configuration and collision-free, by rejection sampling), 3-8 objects (boxes,
    spheres, cylinders) around the hand's straight line between them, the first one on it, and
    the straight joint-space segment from the start to the goal in collision. Lengths are the
    Panda's, scaled by the arm's reach (:func:`workspace`) over 0.85 m.

    Raises:
        InvalidParameter: unknown robot, or no such problem was found.
    """
    from apf3d.collision.validate import CollisionChecker, validate_path
    from apf3d.problems.loading import scene_from_dict

    robot = _robot(robot_name)
    ws = workspace(robot)
    scale = ws.r_max / 0.85
    rng = np.random.default_rng([seed, index, 1])
    home = _home(robot_name)
    empty = scene_from_dict({"name": "draft", "robot": robot_name, "start": home,
                             "goal": {"q": home}, "obstacles": _clutter(rng, np.zeros(3),
                                                                        np.zeros(3), scale)[:1]},
                            check_collisions=False)
    table_only = CollisionChecker(robot, empty.obstacles)
    for _ in range(_SCENE_ATTEMPTS):
        side = 1.0 if rng.random() < 0.5 else -1.0
        start = _hand_configuration(rng, robot, table_only, side, scale)
        goal = _hand_configuration(rng, robot, table_only, -side, scale) \
            if start is not None else None
        if start is None or goal is None:
            continue
        a, b = robot.end_effector_position(start), robot.end_effector_position(goal)
        for _ in range(10):
            obstacles = _clutter(rng, a, b, scale)
            draft = scene_from_dict({"name": "draft", "robot": robot_name, "start": home,
                                     "goal": {"q": home}, "obstacles": obstacles},
                                    check_collisions=False)
            checker = CollisionChecker(robot, draft.obstacles)
            if checker.first_collision(start) is not None or \
                    checker.first_collision(goal) is not None:
                continue
            if validate_path(robot, draft.obstacles, np.array([start, goal])).valid:
                continue  # the straight segment is free: not a cluttered problem
            return {"name": f"clutter_{robot_name}_{seed}_{index}", "robot": robot_name,
                    "start": [float(x) for x in start], "goal": {"q": [float(x) for x in goal]},
                    "obstacles": obstacles}
    raise InvalidParameter(f"no cluttered problem {index} of seed {seed}")


def generate(robot_name: str, n: int, seed: int, kind: str = "random") -> list[StressCase]:
    """``n`` problems (indices 0..n-1) of ``seed`` for ``robot_name``, of ``kind``
    (:data:`KINDS`)."""
    _check_counts(n, seed)
    if kind not in KINDS:
        raise InvalidParameter(f"unknown scene kind {kind!r}; valid: {', '.join(KINDS)}")
    make = random_scene if kind == "random" else clutter_scene
    return [StressCase(k, seed, make(robot_name, seed, k)) for k in range(n)]


def _check_counts(n: int, seed: int, workers: int = 1) -> None:
    for name, value, low in (("scenes", n, 1), ("seed", seed, 0), ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InvalidParameter(f"{name} must be an integer >= {low}, got {value!r}")


# ---------------------------------------------------------------------- independent re-check
def recheck(scene: Any, result: Any, options: Any) -> str | None:
    """Why a reported success is false, or None when it holds (independent of the planner).

    Args:
        scene: the :class:`~apf3d.problems.scene.Scene`.
        result: its :class:`~apf3d.result.PlanResult`.
        options: the :class:`~apf3d.planning.apf.PlannerOptions` it was planned with (tolerances).
    """
    from apf3d.collision.validate import validate_path

    path = np.asarray(result.path, dtype=float)
    robot = scene.robot
    if path.ndim != 2 or path.shape[1] != robot.nq or len(path) == 0:
        return f"path has shape {path.shape}"
    if not np.all(np.isfinite(path)):
        return "path has non-finite values"
    if not np.array_equal(path[0], scene.start):
        return "the first row is not the start"
    out = robot.first_outside_limits(path)
    if out is not None:
        row, j = out
        return f"row {row}: {robot.outside_limits_message(j, path[row, j])}"
    if scene.goal.q is not None:
        err = float(np.max(np.abs(path[-1] - scene.goal.q)))
        if err > options.joint_tolerance + 1e-12:
            return f"the last row is {err:.3g} rad from the joint goal"
    else:
        err = float(np.linalg.norm(robot.end_effector_position(path[-1]) - scene.goal.position))
        if err > options.position_tolerance + 1e-12:
            return f"the end effector ends {err:.3g} m from the position goal"
    check = validate_path(robot, scene, path, resolution=RECHECK_RESOLUTION,
                          t=np.asarray(result.t) if len(result.t) == len(path) else None)
    if not check.valid:
        return f"collision at {RECHECK_RESOLUTION} rad: {check.collision}"
    return None


def to_toml(scene: Mapping[str, Any]) -> str:
    """A scene dict (TOML keys, e.g. a case's ``scene``) as a TOML file for ``apf3d plan``.

    Every top-level key becomes one line; tables and arrays of tables are written inline.
    Non-finite floats become TOML's ``nan``/``inf``.
    """
    return "".join(f"{_toml_str(str(k))} = {_toml_value(v)}\n" for k, v in scene.items())


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_str(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{_toml_str(str(k))} = {_toml_value(v)}"
                                for k, v in value.items()) + " }"
    raise InvalidParameter(f"cannot write {type(value).__name__} {value!r} as TOML")


def _toml_str(text: str) -> str:
    # JSON escapes are TOML escapes, minus surrogate pairs (ensure_ascii=False) and plus DEL
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def path_digest(path: np.ndarray) -> str:
    """SHA-256 of the path's float64 bytes: equal digests mean bit-identical paths."""
    arr = np.ascontiguousarray(np.asarray(path, dtype="<f8"))
    return hashlib.sha256(repr(arr.shape).encode() + arr.tobytes()).hexdigest()


def run_case(scene_data: Mapping[str, Any], options: Mapping[str, Any] | None = None,
             reference: float = 0.0) -> dict[str, Any]:
    """Plan one scene (TOML keys) and re-check a success; plain data in and out. With
    ``reference`` > 0 (s), OMPL RRTConnect also plans it within that time (seed 0, joint goals
    only): ``reference_success`` (re-checked as the APF's), else None.

    Invalid input (any :class:`~apf3d.exceptions.Apf3dError`) is reported as ``INVALID``; any
    other exception is a library bug, reported as ``CRASH`` with its type and message.
    """
    from apf3d.planning.apf import PlannerOptions, plan
    from apf3d.problems.loading import scene_from_dict

    base = {"name": scene_data.get("name", "?"), "success": False, "false_success": False,
            "reason": None, "iterations": 0, "planning_time_s": None, "rows": 0,
            "path_sha256": None}
    try:
        scene = scene_from_dict(scene_data)
        result = plan(scene, dict(options) if options else None)
        opts = PlannerOptions.from_mapping(dict(options or {}),
                                           PlannerOptions.from_mapping(scene.planner))
    except Apf3dError as exc:
        return {**base, "status": "INVALID", "error": " ".join(str(exc).split())}
    except Exception as exc:  # a library bug: recorded, the run goes on
        return {**base, "status": "CRASH", "error": f"{type(exc).__name__}: {exc}"}
    reason = recheck(scene, result, opts) if result.success else None
    out = {**base, "status": result.status.value, "success": bool(result.success),
           "false_success": reason is not None, "reason": reason,
           "iterations": int(result.iterations),
           "planning_time_s": float(result.planning_time_s), "rows": len(result.path),
           "path_sha256": path_digest(result.path),
           "escaped_by": sorted({e.strategy for e in result.events if e.succeeded})}
    if reason is not None:
        out["path"] = result.path.tolist()
    out["reference_success"] = _reference(scene, reference, opts) if reference > 0 else None
    return out


def _reference(scene: Any, time_limit: float, opts: Any) -> bool | None:
    """Whether OMPL RRTConnect solves ``scene`` within ``time_limit`` s (its success re-checked
    by :func:`recheck`); None for a position goal."""
    from apf3d.planning.hybrid import SAMPLING_RESOLUTION
    from apf3d.planning.rrtconnect import plan_rrtconnect

    if scene.goal.q is None:
        return None
    result = plan_rrtconnect(scene, time_limit=time_limit, resolution=SAMPLING_RESOLUTION)
    return bool(result.success) and recheck(scene, result, opts) is None


def _run_one(args: tuple[dict[str, Any], dict[str, Any], float]) -> dict[str, Any]:
    return run_case(*args)


# ---------------------------------------------------------------------- the whole run
def run_stress(
    robot: str,
    scenes: int,
    seed: int,
    workers: int = 1,
    options: Mapping[str, Any] | None = None,
    executor: cf.Executor | None = None,
    progress: Callable[[int, int], None] | None = None,
    kind: str = "random",
    reference: float = 0.0,
) -> dict[str, Any]:
    """Generate ``scenes`` problems, plan them and re-check every success.

    Args:
        robot: one of :data:`ROBOTS`.
        scenes: number of problems.
        seed: seed of the generator (>= 0).
        workers: processes (1: this process); ignored when ``executor`` is given.
        options: planner option overrides for every problem (e.g. ``{"max_iterations": 300}``).
        executor: any ``concurrent.futures.Executor`` to run the cases on.
        progress: called with (done, total) after each case.
        kind: the scenes' kind (:data:`KINDS`).
        reference: with > 0 (s), OMPL RRTConnect plans every problem too, within that time
            (the ``reference_success`` of each case; :func:`run_case`).

    Returns:
        The STRESS.json document: ``format, robot, seed, scenes, options, summary, cases``
        (each case: ``index, name, status, success, false_success, reason, iterations,
        planning_time_s, rows, path_sha256``; false successes also carry ``scene`` and ``path``).
    """
    _check_counts(scenes, seed, workers)
    if robot not in ROBOTS:
        raise InvalidParameter(f"unknown robot {robot!r}; valid: {', '.join(ROBOTS)}")
    opts = dict(options or {})
    from apf3d.planning.apf import PlannerOptions

    PlannerOptions.from_mapping(opts)  # bad options fail here, not once per case
    t0 = time.perf_counter()
    cases = generate(robot, scenes, seed, kind)
    jobs = [(c.scene, opts, reference) for c in cases]
    own = None
    if executor is None and workers > 1:
        executor = own = cf.ProcessPoolExecutor(max_workers=workers)
    try:
        results: list[dict[str, Any] | None] = map_ordered(_run_one, jobs, executor, progress)
    finally:
        if own is not None:
            own.shutdown()
    out_cases = []
    for case, res in zip(cases, results, strict=True):
        assert res is not None
        item = {"index": case.index, **res}
        if res["false_success"] or res["status"] == "CRASH":
            item["scene"] = case.scene
        out_cases.append(item)
    return {"format": FORMAT, "robot": robot, "seed": seed, "scenes": scenes, "kind": kind,
            "reference_time_limit_s": reference, "options": opts,
            "recheck_resolution_rad": RECHECK_RESOLUTION,
            "wall_time_s": time.perf_counter() - t0,
            "summary": summarize(out_cases), "cases": out_cases}


def summarize(cases: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Counts: generated, solved, false successes, unsolved, invalid, crashes."""
    status = [c["status"] for c in cases]
    solved = sum(1 for c in cases if c["success"] and not c["false_success"])
    return {
        "generated": len(cases),
        "solved": solved,
        "false_successes": sum(1 for c in cases if c["false_success"]),
        "unsolved": sum(1 for c, s in zip(cases, status, strict=True)
                        if not c["success"] and s not in ("INVALID", "CRASH")),
        "invalid": status.count("INVALID"),
        "crashes": status.count("CRASH"),
        "by_status": {s: status.count(s) for s in sorted(set(status))},
        "reference_solved": sum(1 for c in cases if c.get("reference_success")),
        "solved_of_reference": sum(1 for c in cases if c.get("reference_success")
                                   and c["success"] and not c["false_success"]),
    }


def format_table(report: Mapping[str, Any]) -> str:
    """The plain-text table ``apf3d stress`` prints (then one line per false success/crash)."""
    s = report["summary"]
    n = max(s["generated"], 1)
    head = (f"{'robot':<8} {'seed':>6} {'generated':>9} {'solved':>12} {'false succ':>10} "
            f"{'unsolved':>8} {'invalid':>7} {'crashes':>7}")
    row = (f"{report['robot']:<8} {report['seed']:>6} {s['generated']:>9} "
           f"{s['solved']:>6} {100.0 * s['solved'] / n:>4.0f}% {s['false_successes']:>10} "
           f"{s['unsolved']:>8} {s['invalid']:>7} {s['crashes']:>7}")
    if any(c.get("reference_success") is not None for c in report["cases"]):
        ref, both = s["reference_solved"], s["solved_of_reference"]
        head += f" {'RRTConnect':>12} {'APF of those':>14}"
        row += (f" {ref:>6} {100.0 * ref / n:>4.0f}% "
                f"{both:>7} {100.0 * both / max(ref, 1):>5.0f}%")
    lines = [head, "-" * len(head), row]
    for c in report["cases"]:
        if c["false_success"]:
            lines.append(f"FALSE SUCCESS seed {report['seed']} scene {c['index']} ({c['name']}): "
                         f"{c['reason']}")
        elif c["status"] in ("CRASH", "INVALID"):
            lines.append(f"{c['status']} seed {report['seed']} scene {c['index']} ({c['name']}): "
                         f"{c.get('error')}")
    return "\n".join(lines)


__all__ = ["FORMAT", "KINDS", "RECHECK_RESOLUTION", "ROBOTS", "StressCase", "clutter_scene",
           "format_table", "generate",
           "path_digest", "random_scene", "recheck", "run_case", "run_stress", "summarize",
           "to_toml", "workspace"]
