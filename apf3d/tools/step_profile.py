"""``apf3d profile``: the cost of one full APF step, with a per-part breakdown and the C++ floor.

The problem: ``N`` spheres of radius 0.05 m uniform in [0.2, 0.8] x [-0.5, 0.5] x [0, 1] m
(seed 0), random in-limit configurations (seed 1), a joint goal. One step is everything an
iteration does: kinematics and Jacobians, the broad phase, coal's nearest points, the fields,
``M = sum J^T F`` and the bounded update. The brute-force floor is the bare C++ work of
``computeJointJacobians + updateFramePlacements + updateGeometryPlacements + computeDistances``
over every robot-obstacle pair (convex hulls), timed in the same run.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pinocchio as pin

from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.planning.apf import PlannerOptions, PotentialField
from apf3d.problems.scene import Goal
from apf3d.robots.robot import Robot


def random_spheres(n: int, seed: int = 0, radius: float = 0.05) -> list[Obstacle]:
    """``n`` spheres uniform in [0.2, 0.8] x [-0.5, 0.5] x [0, 1] m."""
    rng = np.random.default_rng(seed)
    centers = rng.uniform([0.2, -0.5, 0.0], [0.8, 0.5, 1.0], size=(n, 3))
    return [Obstacle(name=f"sphere{i}", type="sphere", position=c, radius=radius)
            for i, c in enumerate(centers)]


def profile_step(robot_name: str, n_obstacles: int, samples: int = 300, repeats: int = 5,
                 control_points: str = "nearest") -> dict[str, Any]:
    """Median and p95 microseconds of one APF step, a breakdown, and the brute-force floor."""
    if isinstance(n_obstacles, bool) or not isinstance(n_obstacles, int) or n_obstacles < 0:
        raise InvalidParameter(f"the number of obstacles must be >= 0, got {n_obstacles!r}")
    if samples < 1 or repeats < 1:
        raise InvalidParameter(f"samples and repeats must be >= 1, got {samples}, {repeats}")
    robot = Robot.from_example(robot_name)
    obstacles = random_spheres(n_obstacles)
    rng = np.random.default_rng(1)
    qs = rng.uniform(robot.lower, robot.upper, size=(samples, robot.nq))
    goal = Goal(q=np.clip(robot.q0, robot.lower, robot.upper))
    field = PotentialField(robot, obstacles, goal, PlannerOptions(control_points=control_points))
    step_us = np.array([time_step(field, q, repeats) for q in qs])
    parts, means = _breakdown(field, qs, repeats)
    floor = _brute_force_us(robot, obstacles, qs[: min(samples, 50)], repeats)
    median = float(np.median(step_us))
    return {
        "robot": robot_name, "obstacles": n_obstacles, "control_points": control_points,
        "samples": samples, "median_step_us": median,
        "p95_step_us": float(np.percentile(step_us, 95)),
        "brute_force_us": floor, "ratio_to_brute_force": median / floor if floor else None,
        "breakdown": parts, "breakdown_mean": means,
    }


def time_step(field: PotentialField, q: np.ndarray, repeats: int) -> float:
    """The least of ``repeats`` times (us) of one APF step (evaluate + step) at ``q``."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, _ = field.evaluate(q)
        field.step(q, state)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best


def _breakdown(field: PotentialField, qs: np.ndarray, repeats: int
               ) -> tuple[dict[str, float], dict[str, float]]:
    """Median and mean microseconds of each part of a step, timed one after the other (the
    means add up to the mean of the parts' sum; medians of parts need not)."""
    dm = field.distance
    names = ("kinematics", "broad_phase", "narrow_phase", "fields_and_update")
    times: dict[str, list[float]] = {k: [] for k in names}
    for q in qs:
        best = dict.fromkeys(names, np.inf)
        for _ in range(repeats):
            t = [time.perf_counter()]
            dm.update(q)
            t.append(time.perf_counter())
            broad = dm.broad_phase()
            t.append(time.perf_counter())
            contacts = dm.narrow_phase(broad)
            t.append(time.perf_counter())
            state = field.field_state(q, field.attraction_points(), contacts)
            field.step(q, state)
            t.append(time.perf_counter())
            for k, name in enumerate(names):
                best[name] = min(best[name], t[k + 1] - t[k])
        for name in names:
            times[name].append(1e6 * best[name])
    return ({name: float(np.median(v)) for name, v in times.items()},
            {name: float(np.mean(v)) for name, v in times.items()})


#: Obstacles per pinocchio GeometryModel of the brute-force floor: adding an object to one
#: costs O(n^2) (pinocchio resizes its collision-pair mapping), so 10000 obstacles would take
#: hours to set up; chunks of this size hold every robot-obstacle pair all the same.
FLOOR_CHUNK = 500


def _brute_force_us(robot: Robot, obstacles: list[Obstacle], qs: np.ndarray, repeats: int
                    ) -> float:
    """Median microseconds of the bare C++ calls over every robot-obstacle pair.

    The obstacles are split into GeometryModels of :data:`FLOOR_CHUNK` (each also holding the
    robot's shapes): one ``computeJointJacobians + updateFramePlacements``, then
    ``updateGeometryPlacements + computeDistances`` per chunk.
    """
    model = robot.model
    data = model.createData()
    chunks = [_floor_model(robot, obstacles[i:i + FLOOR_CHUNK])
              for i in range(0, len(obstacles), FLOOR_CHUNK)] or [_floor_model(robot, [])]
    out = []
    for q in qs:
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            for gm, gd in chunks:
                pin.updateGeometryPlacements(model, data, gm, gd)
                if gm.collisionPairs:
                    pin.computeDistances(gm, gd)
            best = min(best, time.perf_counter() - t0)
        out.append(1e6 * best)
    return float(np.median(out))


def _floor_model(robot: Robot, obstacles: list[Obstacle]
                 ) -> tuple[pin.GeometryModel, pin.GeometryData]:
    """The robot's convex shapes and ``obstacles`` in one GeometryModel, every robot-obstacle
    pair a collision pair."""
    gm = pin.GeometryModel()
    for obj, shape in zip(robot.collision_model.geometryObjects, robot.distance_shapes,
                          strict=True):
        gm.addGeometryObject(pin.GeometryObject(obj.name, obj.parentJoint, obj.parentFrame,
                                                obj.placement, shape))
    n_robot = len(robot.distance_shapes)
    for obs in obstacles:
        gm.addGeometryObject(pin.GeometryObject(obs.name, 0, 0, obs.placement,
                                                obs.convex_geometry()))
    for r in range(n_robot):
        for o in range(n_robot, n_robot + len(obstacles)):
            gm.addCollisionPair(pin.CollisionPair(r, o))
    return gm, pin.GeometryData(gm)


_PARTS = ("kinematics", "broad_phase", "narrow_phase", "fields_and_update")


def format_profile(rows: list[dict[str, Any]]) -> str:
    """A table of :func:`profile_step` rows: whole steps (median, p95), the C++ floor, and the
    mean of each part with their sum, which the last line says how to read."""
    head = (f"{'robot':<7} {'obstacles':>9} {'median us':>10} {'p95 us':>9} {'C++ floor us':>12}"
            f" {'ratio':>6} | " + " ".join(f"{p[:12]:>12}" for p in _PARTS)
            + f" {'= sum':>8}")
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = r["ratio_to_brute_force"]
        parts = r.get("breakdown_mean") or r["breakdown"]
        lines.append(
            f"{r['robot']:<7} {r['obstacles']:>9} {r['median_step_us']:>10.1f} "
            f"{r['p95_step_us']:>9.1f} {r['brute_force_us']:>12.1f} "
            f"{'-' if ratio is None else f'{ratio:.2f}':>6} | "
            + " ".join(f"{parts[p]:>12.1f}" for p in _PARTS)
            + f" {sum(parts[p] for p in _PARTS):>8.1f}")
    lines.append("parts: mean us of each part over the samples, timed one after the other; they "
                 "add up to '= sum', the mean of a step timed in parts (the median step is timed "
                 "whole)")
    return "\n".join(lines)
