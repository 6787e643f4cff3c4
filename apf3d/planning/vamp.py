"""VAMP (``vamp-planner``) as a baseline: its SIMD RRT-Connect on its own sphere model of the arm.

:func:`plan_vamp` converts a scene's obstacles into a VAMP environment (:func:`vamp_environment`),
runs VAMP's RRT-Connect and its path simplification on VAMP's model of the robot (a set of
spheres, not the URDF's meshes), and then judges the path as apf3d judges every planner's path:
:func:`apf3d.collision.validate.validate_path` on the exact meshes. A VAMP path that leaves
apf3d's joint limits (VAMP's Panda has the older, wider limits of the MotionBenchMaker URDF) or
collides with the meshes is REACHED but not a success. VAMP's paths are a few long straight
edges, so they are validated at 0.005 rad (:data:`~apf3d.planning.hybrid.SAMPLING_RESOLUTION`,
as RRTConnect's), not at validate_path's default 0.01 rad: at 0.01 rad one VAMP path of the
MotionBenchMaker benchmark passed and then failed the benchmark's re-check at 0.005 rad.

:func:`plan_vamp_exact` uses VAMP as the fast front end of an exact planner: VAMP searches among
obstacles grown by a margin, apf3d checks every edge of its path on the exact meshes and
re-plans the edges that fail (VAMP with a larger margin, else OMPL RRTConnect).

VAMP is optional and not on PyPI as a wheel: ``vamp-planner`` is a source package whose build
downloads its C++ dependencies (docs/benchmarks.md describes an offline build). It is imported
on first use; without it :func:`plan_vamp` raises :class:`~apf3d.exceptions.InvalidParameter`
saying so (:data:`MISSING_VAMP`).

Conventions, checked against apf3d's models (tests/test_vamp.py): VAMP's Panda has the same
seven joints in the same order as example-robot-data's, its base at the world origin;
:data:`VAMP_ROBOTS` lists the apf3d robots VAMP has a model of, with the joint names both must
share. Obstacles: spheres, boxes and capsules map one to one (orientations as VAMP's Euler XYZ
angles, ``R = Rz Ry Rx``); a cylinder (VAMP has none) becomes the tighter, by volume, of the two
shapes that contain it: its capsule, or the box of its bounding dimensions; point clouds become
VAMP point clouds (CAPT) with the cloud's point radius. Meshes and moving obstacles are not
supported.

Determinism: VAMP's Halton sampler is deterministic; ``seed`` skips that many samples of it
before planning, so a seed gives the same path on every run.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from apf3d.collision.validate import validate_path
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.planning.hybrid import SAMPLING_RESOLUTION
from apf3d.planning.rrtconnect import joint_path_result
from apf3d.problems.checks import check_endpoints
from apf3d.problems.scene import Goal, Scene
from apf3d.result import PlanResult, Validation
from apf3d.robots.robot import Robot

#: apf3d robot name -> (VAMP's robot module, the planned joints both models must share, in
#: order). VAMP also has the UR5, but with a Robotiq gripper and its base 0.91 m up on a table,
#: which example-robot-data's bare UR5 at the origin is not: it is left out.
VAMP_ROBOTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "panda": ("panda", tuple(f"panda_joint{i}" for i in range(1, 8))),
}
#: What to say when ``import vamp`` fails, after "X needs ".
MISSING_VAMP = ("VAMP, which is not installed: pip install vamp-planner (source-only; see "
                "docs/benchmarks.md for an offline build)")
#: RRT-Connect iteration cap (VAMP's own default budget).
MAX_ITERATIONS = 1_000_000
#: Tree size cap of RRT-Connect (samples). VAMP's default, 10^6, sizes buffers that cost
#: 0.5-20 ms per call to set up on this machine, 10-400x its search on MotionBenchMaker (which
#: needs hundreds of samples); 10^5 costs microseconds.
MAX_SAMPLES = 100_000
#: Growth (m) of the obstacles in the search of :func:`plan_vamp_exact`: VAMP's spheres do not
#: cover the meshes everywhere (its fingers, the hand's edges).
REPAIR_MARGIN = 0.02


def import_vamp() -> Any:
    """The ``vamp`` module.

    Raises:
        InvalidParameter: VAMP is not installed (saying how to get it: :data:`MISSING_VAMP`).
    """
    try:
        import vamp
    except ImportError as exc:
        raise InvalidParameter(f"plan_vamp needs {MISSING_VAMP}") from exc
    return vamp


def vamp_robot(robot: Robot) -> Any:
    """VAMP's robot module for ``robot`` (e.g. ``vamp.panda``).

    Raises:
        InvalidParameter: VAMP has no model of this robot, or its joints differ from apf3d's.
    """
    entry = VAMP_ROBOTS.get(robot.name)
    if entry is None or tuple(robot.joint_names) != entry[1]:
        names = ", ".join(sorted(VAMP_ROBOTS))
        raise InvalidParameter(f"VAMP has no model of robot {robot.name!r} with joints "
                               f"{list(robot.joint_names)} (supported here: {names})")
    module = getattr(import_vamp(), entry[0])
    if tuple(module.joint_names()) != entry[1]:
        raise InvalidParameter(f"VAMP's {entry[0]} plans joints {list(module.joint_names())}, "
                               f"not {list(entry[1])}")
    return module


def euler_xyz(obstacle: Obstacle) -> list[float]:
    """VAMP's Euler angles (rad) of the obstacle's orientation: ``R = Rz(c) Ry(b) Rx(a)``."""
    return [float(v) for v in pin.rpy.matrixToRpy(obstacle.placement.rotation)]


def cylinder_as_capsule(radius: float, length: float) -> bool:
    """Whether a cylinder's capsule (excess volume 4/3 pi r^3) is tighter than its bounding box
    (excess (4 - pi) r^2 L); both contain the cylinder."""
    return 4.0 / 3.0 * math.pi * radius < (4.0 - math.pi) * length


def vamp_environment(obstacles: Sequence[Obstacle], robot_module: Any,
                     margin: float = 0.0) -> Any:
    """A ``vamp.Environment`` holding ``obstacles`` (see the module docstring for the mapping).

    Args:
        obstacles: static obstacles: sphere, box, cylinder, capsule or point cloud.
        robot_module: VAMP's robot module (its sphere radii bound the point-cloud queries).
        margin: grow every obstacle by this much (m): radii, half extents and half lengths (a
            box grown so contains the set of points within ``margin`` of the box), the same as
            growing every sphere of VAMP's robot by ``margin``.

    Raises:
        InvalidParameter: a mesh or a moving obstacle.
    """
    if not (isinstance(margin, int | float) and math.isfinite(margin) and margin >= 0):
        raise InvalidParameter(f"margin must be a number >= 0 (m), got {margin!r}")
    vamp = import_vamp()
    env = vamp.Environment()
    m = float(margin)
    for obs in obstacles:
        if obs.is_moving:
            raise InvalidParameter(f"plan_vamp plans among static obstacles only; obstacle "
                                   f"{obs.name!r} moves")
        centre = [float(v) for v in obs.position]
        radius, length = float(obs.radius) + m, float(obs.length)
        if obs.type == "sphere":
            env.add_sphere(vamp.Sphere(centre, radius))
        elif obs.type == "box":
            env.add_cuboid(vamp.Cuboid(centre, euler_xyz(obs),
                                       [float(v) + m for v in obs.half_extents]))
        elif obs.type == "capsule" or (obs.type == "cylinder"
                                       and cylinder_as_capsule(obs.radius, obs.length)):
            env.add_capsule(vamp.Cylinder(centre, euler_xyz(obs), radius, length))
        elif obs.type == "cylinder":
            half = [radius, radius, length / 2.0 + m]
            env.add_cuboid(vamp.Cuboid(centre, euler_xyz(obs), half))
        elif obs.is_cloud:
            r_min, r_max = robot_module.min_max_radii()
            points = np.asarray(obs.points, dtype=np.float32)
            env.add_pointcloud(points.tolist(), r_min, r_max, float(obs.point_radius) + m)
        else:
            raise InvalidParameter(f"plan_vamp: obstacle {obs.name!r} of type {obs.type!r} is "
                                   "not supported (VAMP takes spheres, boxes, cylinders, capsules "
                                   "and point clouds; `apf3d cloudify` turns meshes into clouds)")
    return env


@dataclasses.dataclass(frozen=True)
class VampRun:
    """A :func:`run_vamp` result: the plan, and VAMP's own clocks.

    Attributes:
        result: what :func:`plan_vamp` returns.
        own_time_s: the search and simplification times (s) VAMP measures itself
            (``PlanningResult.nanoseconds``): without the setup of its buffers and the Python
            call, which ``result.planning_time_s`` includes.
    """

    result: PlanResult
    own_time_s: float


def plan_vamp(scene: Scene, *, seed: int = 0, simplify: bool = True,
              max_iterations: int = MAX_ITERATIONS, max_samples: int = MAX_SAMPLES
              ) -> PlanResult:
    """Plan from ``scene.start`` to the joint goal with VAMP's RRT-Connect, then judge the path
    on apf3d's exact meshes (:func:`run_vamp`, the plan only)."""
    return run_vamp(scene, seed=seed, simplify=simplify, max_iterations=max_iterations,
                    max_samples=max_samples).result


def run_vamp(scene: Scene, *, seed: int = 0, simplify: bool = True,
             max_iterations: int = MAX_ITERATIONS, max_samples: int = MAX_SAMPLES) -> VampRun:
    """Plan from ``scene.start`` to the joint goal with VAMP's RRT-Connect, then judge the path
    on apf3d's exact meshes.

    Args:
        scene: the problem; joint goals and static obstacles only.
        seed: Halton samples skipped before planning (deterministic: same seed, same path).
        simplify: run VAMP's path simplification (its default routine) after the search.
        max_iterations: RRT-Connect iteration cap.
        max_samples: RRT-Connect tree size cap (see :data:`MAX_SAMPLES`).

    Returns:
        A :class:`VampRun`; its ``result`` is a :class:`~apf3d.result.PlanResult`: status
        REACHED when VAMP found a path, else MAX_ITERATIONS with the start only (also when the
        start or goal collides in VAMP's sphere model, segment
        ``"vamp:endpoint-in-collision"``). ``success`` = REACHED, the path within apf3d's joint
        limits and passing :func:`validate_path` at 0.005 rad; a path outside the limits gets a
        ``Validation(valid=False, checks=0)`` without a collision. ``planning_time_s`` is
        VAMP's search plus simplification, measured around the two calls (the environment's
        construction excluded). ``clearance`` as in :func:`apf3d.plan_rrtconnect`.

    Raises:
        InvalidParameter: VAMP missing, an unsupported robot or obstacle, a position goal,
            a bad seed or iteration cap.
        StartInCollision: the start or the goal collides on apf3d's meshes.
    """
    start, goal = _checked(scene, seed, max_iterations, max_samples)
    module = vamp_robot(scene.robot)
    env = vamp_environment(scene.obstacles, module)
    if not _endpoints_free(module, env, start, goal):
        return VampRun(_result(scene, start[None, :].copy(), False, 0, 0.0,
                               "vamp:endpoint-in-collision"), 0.0)
    search = _search(scene.robot, module, env, start, goal, seed, simplify, max_iterations,
                     max_samples)
    if search.path is None:
        return VampRun(_result(scene, start[None, :].copy(), False, search.iterations,
                               search.elapsed, "vamp"), search.own)
    return VampRun(_result(scene, search.path, True, search.iterations, search.elapsed, "vamp"),
                   search.own)


def _checked(scene: Scene, seed: int, max_iterations: int, max_samples: int
             ) -> tuple[np.ndarray, np.ndarray]:
    """The start and joint goal, after the argument and endpoint checks of :func:`run_vamp`."""
    if scene.goal.q is None:
        raise InvalidParameter("plan_vamp supports joint goals only (goal.q), not position goals")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise InvalidParameter(f"seed must be an integer >= 0, got {seed!r}")
    for key, value in (("max_iterations", max_iterations), ("max_samples", max_samples)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
            raise InvalidParameter(f"{key} must be a positive integer, got {value!r}")
    robot = scene.robot
    start = robot.check_configuration(scene.start, "start")
    goal = robot.check_configuration(scene.goal.q, "goal.q")
    check_endpoints(scene)
    return start, goal


def _endpoints_free(module: Any, env: Any, start: np.ndarray, goal: np.ndarray) -> bool:
    return bool(module.validate(start.astype(np.float32), env)
                and module.validate(goal.astype(np.float32), env))


@dataclasses.dataclass(frozen=True)
class _Search:
    path: np.ndarray | None  # rows from start to goal (exactly), None when not solved
    iterations: int
    elapsed: float  # s, around the calls
    own: float  # s, VAMP's own clocks


def _search(robot: Robot, module: Any, env: Any, start: np.ndarray, goal: np.ndarray,
            seed: int, simplify: bool, max_iterations: int, max_samples: int) -> _Search:
    """VAMP's RRT-Connect (then its simplification) from ``start`` to ``goal`` in ``env``."""
    vamp = import_vamp()
    settings = vamp.RRTCSettings()
    settings.range = float(vamp.ROBOT_RRT_RANGES.get(VAMP_ROBOTS[robot.name][0],
                                                     settings.range))
    settings.max_iterations = int(max_iterations)
    settings.max_samples = int(max_samples)
    sampler = module.halton()
    sampler.reset()
    sampler.skip(int(seed))
    t0 = time.perf_counter()
    found = module.rrtc(start.astype(np.float32), goal.astype(np.float32), env, settings,
                        sampler)
    elapsed = time.perf_counter() - t0
    own = found.nanoseconds * 1e-9
    if not found.solved:
        return _Search(None, int(found.iterations), elapsed, own)
    vpath = found.path
    if simplify:
        t0 = time.perf_counter()
        simple = module.simplify(vpath, env, vamp.SimplifySettings(), sampler)
        elapsed += time.perf_counter() - t0
        vpath, own = simple.path, own + simple.nanoseconds * 1e-9
    path = np.array(vpath.numpy(), dtype=float).reshape(-1, robot.nq)
    if len(path) < 2:
        path = np.vstack([start, goal])
    path[0], path[-1] = start, goal
    return _Search(path, int(found.iterations), elapsed, own)


def plan_vamp_exact(scene: Scene, *, margin: float = REPAIR_MARGIN, seed: int = 0,
                    time_limit: float = 5.0) -> PlanResult:
    """VAMP as a fast front end of an exact planner: VAMP searches with its spheres grown by
    ``margin``, then apf3d makes the path exact and repairs what is not.

    1. VAMP's RRT-Connect and simplification among the obstacles grown by ``margin`` (halved,
       then 0, while the start or the goal collides in that model: grasps touch their objects).
    2. Its rows are clamped into apf3d's joint limits (VAMP's Panda has wider ones); rows that
       collide on the exact meshes are dropped.
    3. Every edge between the rows left is checked on the exact meshes at
       :data:`~apf3d.planning.hybrid.SAMPLING_RESOLUTION` (the configurations
       :func:`validate_path` checks at that resolution); an edge that fails is planned again
       between its ends by VAMP with its spheres grown by 2 and 4 ``margin`` (kept when every
       edge of that passes the exact check), and else by
       :func:`~apf3d.planning.rrtconnect.plan_rrtconnect` (OMPL, exact checks; not shortcut).
       When VAMP finds no path at all, RRTConnect plans the whole problem.

    Args:
        scene: the problem (joint goal, static obstacles).
        margin: growth (m) of the obstacles in VAMP's search.
        seed: VAMP's Halton skip and the seed of the repairs.
        time_limit: wall-clock budget (s) of the repairs.

    Returns:
        A :class:`~apf3d.result.PlanResult` as :func:`plan_vamp`'s; ``segments`` say which
        edges are VAMP's (``"vamp"``) and which were repaired (``"rrtconnect"``);
        ``planning_time_s`` is everything from building VAMP's environment to the last repair.

    Raises:
        InvalidParameter: as :func:`plan_vamp`, or a bad margin or time limit.
        StartInCollision: the start or the goal collides on apf3d's meshes.
    """
    from apf3d.collision.validate import CollisionChecker
    from apf3d.planning.rrtconnect import plan_rrtconnect
    from apf3d.planning.shortcut import segment_is_free

    if isinstance(time_limit, bool) or not isinstance(time_limit, int | float) \
            or not math.isfinite(time_limit) or time_limit <= 0:
        raise InvalidParameter(f"time_limit must be a positive number (s), got {time_limit!r}")
    start, goal = _checked(scene, seed, MAX_ITERATIONS, MAX_SAMPLES)
    robot = scene.robot
    module = vamp_robot(robot)
    t0 = time.perf_counter()
    rows = np.vstack([start, goal])
    iterations = 0
    for m in (float(margin), float(margin) / 2.0, 0.0):
        env = vamp_environment(scene.obstacles, module, margin=m)
        if _endpoints_free(module, env, start, goal):
            search = _search(robot, module, env, start, goal, seed, True, MAX_ITERATIONS,
                             MAX_SAMPLES)
            iterations = search.iterations
            if search.path is not None:
                rows = np.clip(search.path, robot.lower, robot.upper)
            break
    checker = CollisionChecker(robot, scene.obstacles)
    rows = np.array([r for k, r in enumerate(rows)
                     if k in (0, len(rows) - 1) or checker.first_collision(r) is None])
    path: list[np.ndarray] = [start]
    segments: list[tuple[str, int, int]] = []
    solved = True
    grown: dict[float, Any] = {}  # the environments of the edge repairs, built when needed

    def exact(part: np.ndarray) -> bool:
        return all(segment_is_free(checker, a, b, SAMPLING_RESOLUTION, end_first=False)
                   for a, b in zip(part[:-1], part[1:], strict=True))

    for qa, qb in zip(rows[:-1], rows[1:], strict=True):
        first = len(path) - 1
        edge = np.vstack([qa, qb])
        retry = edge if exact(edge) else None
        if retry is None:
            # VAMP again between the edge's ends, with its spheres grown more
            for m in (2.0 * float(margin), 4.0 * float(margin)) if margin > 0 else ():
                if m not in grown:
                    grown[m] = vamp_environment(scene.obstacles, module, margin=m)
                env = grown[m]
                if _endpoints_free(module, env, qa, qb):
                    again = _search(robot, module, env, qa, qb, seed, True, MAX_ITERATIONS,
                                    MAX_SAMPLES)
                    if again.path is not None:
                        cand = np.clip(again.path, robot.lower, robot.upper)
                        if exact(cand):
                            retry = cand
                            break
        if retry is not None:
            path.extend(retry[1:])
            name = "vamp"
        else:
            left = time_limit - (time.perf_counter() - t0)
            sub = None if left <= 0 else plan_rrtconnect(
                dataclasses.replace(scene, start=qa, goal=Goal(q=qb)), time_limit=left,
                seed=seed + len(segments), resolution=SAMPLING_RESOLUTION, simplify=False)
            if sub is None or not sub.success:
                solved = False
                break
            iterations += sub.iterations
            path.extend(sub.path[1:])
            name = "rrtconnect"
        if segments and segments[-1][0] == name:
            segments[-1] = (name, segments[-1][1], len(path) - 1)
        else:
            segments.append((name, first, len(path) - 1))
    elapsed = time.perf_counter() - t0
    result = _result(scene, np.array(path), solved, iterations, elapsed, "vamp")
    return dataclasses.replace(result, segments=tuple(segments) or result.segments)


def _result(scene: Scene, path: np.ndarray, solved: bool, iterations: int, elapsed: float,
            segment: str) -> PlanResult:
    robot = scene.robot
    if robot.first_outside_limits(path) is not None:
        validation = Validation(valid=False, checks=0)
    else:
        validation = validate_path(robot, scene, path, resolution=SAMPLING_RESOLUTION)
    return joint_path_result(scene, path, solved, validation, iterations, elapsed, segment)

