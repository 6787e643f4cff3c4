"""The trajectory benchmark behind ``apf3d bench-trajectory``: APF + simplify + smooth against
RRTConnect + shortcut on problem-set/1 files (path lengths and trajectory durations)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.collision.validate import RESOLUTION
from apf3d.exceptions import Apf3dError
from apf3d.planning.shortcut import SUBDIVIDE_STEP, shortcut, subdivide
from apf3d.problems.scene import Scene
from apf3d.result import PlanResult, path_length
from apf3d.robots.robot import Robot
from apf3d.trajectory.smoothing import (
    DEFAULT_CORNER_RADIUS,
    TrajectoryError,
    choose_trajectory,
    resolve_acceleration_limits,
    simplify,
    smooth,
)
from apf3d.trajectory.timing import TimeParameterizationError, time_parameterize

__all__ = ["compare_on_problems", "format_trajectory_comparison"]


def compare_on_problems(
    files: Sequence[str | Path],
    *,
    every: int = 10,
    limit: int = 0,
    time_limit: float = 5.0,
    seed: int = 0,
    rate_hz: float = 100.0,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """APF + :func:`simplify` + :func:`smooth` against RRTConnect + shortcut, per problem.

    For every ``every``-th problem of each file (the first ``limit`` of those if > 0): load
    it
    (invalid problems are skipped and reported), plan it with :func:`apf3d.plan` and with
    :func:`apf3d.plan_rrtconnect` (``time_limit``, ``seed``), and for the problems
    both solve measure the path lengths (rad) raw / simplified / simplified + smoothed and the
    trajectory duration (s) of :func:`make_trajectory`; for RRTConnect the raw length, the
    length after :func:`apf3d.planning.shortcut.shortcut` (what ``plan_rrtconnect(simplify=True)``
    returns), the length after :func:`simplify` + :func:`smooth` instead, and the duration of
    the shortcut path smoothed and timed by :func:`make_trajectory` (``simplify=False``).
    """
    from apf3d.planning.apf import plan
    from apf3d.planning.rrtconnect import SHORTCUT_ITERATIONS, plan_rrtconnect
    from apf3d.problems.loading import load_problem_entry

    rows: list[dict[str, Any]] = []
    for f in files:
        n = _count(Path(f))
        indices = list(range(0, n, max(1, int(every))))
        if limit > 0:
            indices = indices[:limit]
        for i in indices:
            row: dict[str, Any] = {"file": Path(f).stem, "index": i}
            rows.append(row)
            try:
                scene = load_problem_entry(f, i)
                row["name"] = scene.name
                apf = plan(scene)
                rrt = plan_rrtconnect(scene, time_limit=time_limit, seed=seed, simplify=False)
            except Apf3dError as exc:
                row["invalid"] = " ".join(str(exc).split())
                if progress:
                    progress(f"{row['file']}[{i}]: invalid ({row['invalid'][:60]})")
                continue
            row["apf_success"], row["rrt_success"] = bool(apf.success), bool(rrt.success)
            if apf.success and rrt.success:
                _measure(row, scene, apf, rrt, seed, rate_hz, SHORTCUT_ITERATIONS)
            if progress:
                progress(_progress_line(row))
    return rows


def _count(path: Path) -> int:
    if path.suffix.lower() != ".json":
        return 1
    import json

    return len(json.loads(path.read_text())["problems"])


def _measure(row: dict[str, Any], scene: Scene, apf: PlanResult, rrt: PlanResult, seed: int,
             rate_hz: float, shortcut_iterations: int) -> None:
    robot, obs = scene.robot, scene.obstacles
    t0 = time.perf_counter()
    simp = simplify(robot, obs, apf.path, seed=seed)
    smoothed = smooth(robot, obs, simp)
    row["post_time_s"] = time.perf_counter() - t0
    row["apf_raw"], row["apf_simplified"] = apf.path_length, path_length(simp)
    row["apf_processed"] = path_length(smoothed)
    row.update(_timing(robot, scene, apf.path, seed, rate_hz, simplify=True, prefix="apf"))
    try:  # for reference: the raw APF path timed as it is (not re-validated)
        row["apf_raw_duration"] = time_parameterize(
            apf.path, robot.velocity_limit, resolve_acceleration_limits(robot),
            joint_names=robot.joint_names).duration
    except TimeParameterizationError:  # pragma: no cover
        row["apf_raw_duration"] = None
    cut = shortcut(robot, obs, subdivide(rrt.path, SUBDIVIDE_STEP), seed=seed,
                   iterations=shortcut_iterations)
    row["rrt_raw"], row["rrt_shortcut"] = rrt.path_length, path_length(cut)
    row["rrt_processed"] = path_length(smooth(robot, obs, simplify(robot, obs, rrt.path,
                                                                    seed=seed)))
    row.update(_timing(robot, scene, cut, seed, rate_hz, simplify=False, prefix="rrt"))


def _timing(robot: Robot, scene: Scene, path: np.ndarray, seed: int, rate_hz: float, *,
            simplify: bool, prefix: str) -> dict[str, Any]:
    try:
        choice = choose_trajectory(robot, scene, path, rate_hz=rate_hz, simplify=simplify,
                                   smooth=True, seed=seed, corner_radius=DEFAULT_CORNER_RADIUS,
                                   resolution=RESOLUTION)
    except TrajectoryError as exc:
        return {f"{prefix}_duration": None, f"{prefix}_stage": f"error: {exc}"}
    return {f"{prefix}_duration": choice.trajectory.duration, f"{prefix}_stage": choice.stage}


def _progress_line(row: dict[str, Any]) -> str:
    head = f"{row['file']}[{row['index']}]: apf {row['apf_success']} rrt {row['rrt_success']}"
    if "apf_processed" not in row:
        return head
    return (f"{head}  apf {row['apf_raw']:.2f} -> {row['apf_processed']:.2f} rad "
            f"{row['apf_duration'] or float('nan'):.2f} s ({row['apf_stage']})  "
            f"rrt {row['rrt_raw']:.2f} -> {row['rrt_shortcut']:.2f} rad "
            f"{row['rrt_duration'] or float('nan'):.2f} s ({row['rrt_stage']})")


def _median(rows: list[dict[str, Any]], key: str) -> float:
    vals = [r[key] for r in rows if r.get(key) is not None]
    return float(np.median(vals)) if vals else float("nan")


def format_trajectory_comparison(rows: list[dict[str, Any]]) -> str:
    """Per-file and overall medians of :func:`compare_on_problems` rows, as a text table."""
    head = (f"{'set':<18} {'run':>4} {'inv':>4} {'apf':>4} {'rrt':>4} {'both':>4} | "
            f"{'apf raw':>8} {'simpl':>7} {'+smooth':>8} {'raw dur':>7} {'dur s':>6} | "
            f"{'rrt raw':>8} {'shortc':>7} {'ours':>7} {'dur s':>6} | {'apf<=rrt':>8}")
    lines = [head, "-" * len(head)]
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(r["file"], []).append(r)
    for name, items in [*sorted(groups.items()), ("all", rows)]:
        valid = [r for r in items if "invalid" not in r]
        both = [r for r in valid if "apf_processed" in r]
        shorter = sum(1 for r in both if r["apf_processed"] <= r["rrt_shortcut"] + 1e-9)
        lines.append(
            f"{name:<18} {len(items):>4} {len(items) - len(valid):>4} "
            f"{sum(r['apf_success'] for r in valid):>4} {sum(r['rrt_success'] for r in valid):>4} "
            f"{len(both):>4} | {_median(both, 'apf_raw'):>8.3f} "
            f"{_median(both, 'apf_simplified'):>7.3f} {_median(both, 'apf_processed'):>8.3f} "
            f"{_median(both, 'apf_raw_duration'):>7.2f} "
            f"{_median(both, 'apf_duration'):>6.2f} | {_median(both, 'rrt_raw'):>8.3f} "
            f"{_median(both, 'rrt_shortcut'):>7.3f} {_median(both, 'rrt_processed'):>7.3f} "
            f"{_median(both, 'rrt_duration'):>6.2f} | {shorter:>4}/{len(both):<3}")
    fallbacks = [r for r in rows if r.get("apf_stage") not in (None, "smoothed")
                 or r.get("rrt_stage") not in (None, "smoothed")]
    lines.append("")
    lines.append("medians over the problems both planners solve: path lengths (rad); dur s: "
                 "make_trajectory duration (s); raw dur: the raw APF path timed as it is; "
                 "ours: RRTConnect + simplify + smooth (rad)")
    lines.append(f"trajectories not from the smoothed path: {len(fallbacks)}"
                 + "".join(f"\n  {r['file']}[{r['index']}]: apf {r.get('apf_stage')}, "
                           f"rrt {r.get('rrt_stage')}" for r in fallbacks))
    return "\n".join(lines)
