"""VAMP (``vamp-planner``) as a baseline: its SIMD RRT-Connect on its own sphere model of the arm.

:func:`plan_vamp` converts a scene's obstacles into a VAMP environment (:func:`vamp_environment`),
runs VAMP's RRT-Connect and its path simplification on VAMP's model of the robot (a set of
spheres, not the URDF's meshes), and then judges the path as apf3d judges every planner's path:
:func:`apf3d.collision.validate.validate_path` on the exact meshes. A VAMP path that leaves
apf3d's joint limits (VAMP's Panda has the older, wider limits of the MotionBenchMaker URDF) or
collides with the meshes is REACHED but not a success.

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

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from apf3d.collision.validate import RESOLUTION, validate_path
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.problems.checks import check_endpoints
from apf3d.problems.scene import Scene
from apf3d.result import PlanResult, PlanStatus, Validation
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
#: Influence distance (m) of the distance model that fills ``PlanResult.clearance`` (as
#: :func:`apf3d.plan_rrtconnect`'s): exact clearances below it, a lower bound above it.
CLEARANCE_INFLUENCE = 0.5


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


def vamp_environment(obstacles: Sequence[Obstacle], robot_module: Any) -> Any:
    """A ``vamp.Environment`` holding ``obstacles`` (see the module docstring for the mapping).

    Args:
        obstacles: static obstacles: sphere, box, cylinder, capsule or point cloud.
        robot_module: VAMP's robot module (its sphere radii bound the point-cloud queries).

    Raises:
        InvalidParameter: a mesh or a moving obstacle.
    """
    vamp = import_vamp()
    env = vamp.Environment()
    for obs in obstacles:
        if obs.is_moving:
            raise InvalidParameter(f"plan_vamp plans among static obstacles only; obstacle "
                                   f"{obs.name!r} moves")
        centre = [float(v) for v in obs.position]
        if obs.type == "sphere":
            env.add_sphere(vamp.Sphere(centre, float(obs.radius)))
        elif obs.type == "box":
            env.add_cuboid(vamp.Cuboid(centre, euler_xyz(obs),
                                       [float(v) for v in obs.half_extents]))
        elif obs.type == "capsule" or (obs.type == "cylinder"
                                       and cylinder_as_capsule(obs.radius, obs.length)):
            env.add_capsule(vamp.Cylinder(centre, euler_xyz(obs), float(obs.radius),
                                          float(obs.length)))
        elif obs.type == "cylinder":
            half = [float(obs.radius), float(obs.radius), float(obs.length) / 2.0]
            env.add_cuboid(vamp.Cuboid(centre, euler_xyz(obs), half))
        elif obs.is_cloud:
            r_min, r_max = robot_module.min_max_radii()
            points = np.asarray(obs.points, dtype=np.float32)
            env.add_pointcloud(points.tolist(), r_min, r_max, float(obs.point_radius))
        else:
            raise InvalidParameter(f"plan_vamp: obstacle {obs.name!r} of type {obs.type!r} is "
                                   "not supported (VAMP takes spheres, boxes, cylinders, capsules "
                                   "and point clouds; `apf3d cloudify` turns meshes into clouds)")
    return env


@dataclass(frozen=True)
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
        limits and passing :func:`validate_path`; a path outside the limits gets a
        ``Validation(valid=False, checks=0)`` without a collision. ``planning_time_s`` is
        VAMP's search plus simplification, measured around the two calls (the environment's
        construction excluded). ``clearance`` as in :func:`apf3d.plan_rrtconnect`.

    Raises:
        InvalidParameter: VAMP missing, an unsupported robot or obstacle, a position goal,
            a bad seed or iteration cap.
        StartInCollision: the start or the goal collides on apf3d's meshes.
    """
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
    vamp = import_vamp()
    module = vamp_robot(robot)
    env = vamp_environment(scene.obstacles, module)
    q_start, q_goal = start.astype(np.float32), goal.astype(np.float32)
    if not (module.validate(q_start, env) and module.validate(q_goal, env)):
        return VampRun(_result(scene, start[None, :].copy(), False, 0, 0.0,
                               "vamp:endpoint-in-collision"), 0.0)

    settings = vamp.RRTCSettings()
    settings.range = float(vamp.ROBOT_RRT_RANGES.get(VAMP_ROBOTS[robot.name][0],
                                                     settings.range))
    settings.max_iterations = int(max_iterations)
    settings.max_samples = int(max_samples)
    sampler = module.halton()
    sampler.reset()
    sampler.skip(int(seed))
    t0 = time.perf_counter()
    found = module.rrtc(q_start, q_goal, env, settings, sampler)
    elapsed = time.perf_counter() - t0
    own = found.nanoseconds * 1e-9
    if not found.solved:
        return VampRun(_result(scene, start[None, :].copy(), False, int(found.iterations),
                               elapsed, "vamp"), own)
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
    return VampRun(_result(scene, path, True, int(found.iterations), elapsed, "vamp"), own)


def _result(scene: Scene, path: np.ndarray, solved: bool, iterations: int, elapsed: float,
            segment: str) -> PlanResult:
    robot = scene.robot
    if robot.first_outside_limits(path) is not None:
        validation = Validation(valid=False, checks=0)
    else:
        validation = validate_path(robot, scene, path, resolution=RESOLUTION)
    goal = np.asarray(scene.goal.q, dtype=float)
    return PlanResult(
        status=PlanStatus.REACHED if solved else PlanStatus.MAX_ITERATIONS,
        success=bool(solved and validation.valid),
        path=path,
        clearance=path_clearances(robot, scene.obstacles, path),
        potential=np.zeros(len(path)),
        goal_distance=np.max(np.abs(path - goal), axis=1),
        iterations=iterations,
        planning_time_s=elapsed,
        validation=validation,
        scene=scene.name,
        robot=robot.name,
        joint_names=robot.joint_names,
        segments=((segment, 0, len(path) - 1),),
        t=np.arange(len(path), dtype=float),
    )


def path_clearances(robot: Robot, obstacles: Sequence[Obstacle], path: np.ndarray
                    ) -> np.ndarray:
    """Robot-obstacle clearance (m) at each row of ``path``: exact below
    :data:`CLEARANCE_INFLUENCE`, a finite lower bound above it (inf without obstacles)."""
    from apf3d.collision.distance import DistanceModel

    dm = DistanceModel(robot, tuple(obstacles), influence_distance=CLEARANCE_INFLUENCE,
                       self_influence_distance=0.0)
    out = np.empty(len(path))
    for i, q in enumerate(path):
        dm.update(q)
        out[i] = dm.contacts().clearance
    return out
