"""``planner="hybrid"``: APF with escapes, then OMPL RRTConnect when the escapes fail.

The paper's answer to local minima it cannot escape: "switch to a different planning strategy".
The APF runs first with a reduced iteration budget; if it does not produce a validated path,
RRTConnect (through apf3d's exact collision checker, then shortcut) continues from the last APF
configuration, so the APF's progress is kept; if that configuration is not usable, RRTConnect
starts from the start. ``PlanResult.segments`` says which strategy produced each part.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from apf3d.collision.validate import CollisionChecker, validate_path
from apf3d.planning.apf import PlannerOptions, plan
from apf3d.problems.scene import Scene
from apf3d.result import PlanResult

#: APF iterations before the hybrid planner switches to RRTConnect (the APF's former default, so
#: the hybrid solves at least what that APF solved). Measured again once RRTConnect's checks were
#: compiled (``collision/edges.py``, docs/benchmarks.md): on the tuning split of MotionBenchMaker
#: 1000 iterations had a lower p95 (789 ms against 1286 ms, 90/90 solved both), but the held-out
#: half then lost 2 of 83 problems to RRTConnect's 5 s limit, so 3000 stays.
HYBRID_APF_ITERATIONS = 3000
#: Motion-check resolution (rad) of the RRTConnect part: half of validate_path's, so its long
#: straight edges also pass a re-check at half the validation step (at 0.01 rad an edge that
#: grazes an obstacle can slip between two checks).
SAMPLING_RESOLUTION = 0.005


def plan_hybrid(scene: Scene, options: PlannerOptions | Mapping[str, Any] | None = None, *,
                apf_iterations: int = HYBRID_APF_ITERATIONS, time_limit: float = 5.0,
                seed: int = 0) -> PlanResult:
    """APF with escapes; on failure, RRTConnect (OMPL, exact geometry) from where it stopped.

    Args:
        scene: the problem (joint goal for the fallback; position goals get the APF only).
        options: APF options (see :class:`~apf3d.PlannerOptions`).
        apf_iterations: iteration cap of the APF part.
        time_limit: wall-clock limit (s) of the RRTConnect part.
        seed: seed of the RRTConnect part.
    """
    overrides = dict(options) if isinstance(options, Mapping) else {}
    if isinstance(options, PlannerOptions):
        overrides = {f.name: getattr(options, f.name) for f in dataclasses.fields(options)}
    overrides["max_iterations"] = min(int(overrides.get("max_iterations", apf_iterations)),
                                      apf_iterations)
    apf = plan(scene, overrides)
    if apf.success or scene.goal.q is None or any(o.is_moving for o in scene.obstacles):
        return apf
    from apf3d.planning.rrtconnect import plan_rrtconnect

    resume = _resume_row(scene, apf)
    sub = dataclasses.replace(scene, start=apf.path[resume].copy())
    rrt = plan_rrtconnect(sub, time_limit=time_limit, seed=seed,
                          resolution=SAMPLING_RESOLUTION)
    return _stitch(scene, apf, resume, rrt)


def _resume_row(scene: Scene, apf: PlanResult) -> int:
    """The last APF row from which the path so far is valid (0 if none but the start)."""
    if apf.validation.valid:
        return len(apf.path) - 1
    collision = apf.validation.collision
    last = max(0, (collision.step if collision else 1) - 1)
    checker = CollisionChecker(scene.robot, scene.obstacles)
    while last > 0 and (checker.collides(apf.path[last])
                        or not validate_path(scene.robot, scene, apf.path[: last + 1]).valid):
        last //= 2
    return last


def _stitch(scene: Scene, apf: PlanResult, resume: int, rrt: PlanResult) -> PlanResult:
    path = np.concatenate([apf.path[: resume + 1], rrt.path[1:]])
    validation = validate_path(scene.robot, scene, path)
    segments = tuple((n, a, min(b, resume)) for n, a, b in apf.segments if a < resume or a == 0)
    segments += (("rrtconnect", resume, len(path) - 1),)
    return dataclasses.replace(
        apf, status=rrt.status, success=bool(rrt.success and validation.valid), path=path,
        clearance=np.concatenate([apf.clearance[: resume + 1], rrt.clearance[1:]]),
        potential=np.concatenate([apf.potential[: resume + 1], rrt.potential[1:]]),
        goal_distance=np.concatenate([apf.goal_distance[: resume + 1], rrt.goal_distance[1:]]),
        iterations=apf.iterations + rrt.iterations,
        planning_time_s=apf.planning_time_s + rrt.planning_time_s, validation=validation,
        segments=segments, t=np.arange(len(path), dtype=float) * (apf.t[1] - apf.t[0]
                                                                   if len(apf.t) > 1 else 1.0),
    )
