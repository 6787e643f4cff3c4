"""Benchmark runner behind ``apf3d bench``: problem-set/1 files and TOML scenes.

Problems run one per task, in this process or in any ``concurrent.futures.Executor`` (a
``ProcessPoolExecutor`` for ``--workers N``; a Dask or Ray executor spreads a large benchmark
over a cluster). Every reported success is re-validated here with a fresh exact collision check
at half the planner's validation resolution, so a false success cannot hide; with
``--verify-against`` (a problem set whose obstacles are sensed clouds, against the primitives they
were sampled from) also against the same-named original problem: a path that touches the
original obstacles (or whose original cannot be found) is a false success.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from apf3d.exceptions import Apf3dError
from apf3d.problems.loading import load_any, robot_loads
from apf3d.tools.executors import Pool, stream
from apf3d.tools.journal import Journal, task_key

PLANNERS = ("apf", "hybrid", "rrtconnect", "vamp", "vamp-exact")

#: Resolution (rad) of the tools' own re-validation of every success (``apf3d bench`` and
#: ``apf3d stress``): half of :data:`apf3d.collision.validate.RESOLUTION`, the planners'.
RECHECK_RESOLUTION = 0.005


@dataclass(frozen=True)
class Task:
    """One problem to run: the file, the problem index, the planner options and the file of
    the original problems a success is re-checked against (``--verify-against``)."""

    file: str
    index: int
    planner: str
    options: tuple[tuple[str, Any], ...] = ()
    verify: str | None = None


def list_tasks(files: Sequence[str | Path], planner: str = "apf",
               options: dict[str, Any] | None = None,
               verify: Sequence[str | None] | None = None) -> list[Task]:
    """One task per problem of every file (problem-set/1 JSON or TOML scene); ``verify``: the
    original set of each file (:func:`pair_originals`), or None."""
    tasks = []
    opts = tuple(sorted((options or {}).items()))
    for k, f in enumerate(files):
        n = _count_problems(Path(f))
        original = None if verify is None else verify[k]
        tasks += [Task(str(f), i, planner, opts, original) for i in range(n)]
    return tasks


def pair_originals(files: Sequence[str | Path], originals: Sequence[str | Path] | None
                   ) -> list[str | None] | None:
    """The original problem set of each benched file: one file per benched file, in order, or
    one directory holding files of the benched files' names.

    Raises:
        Apf3dError: the counts differ, or a file is missing.
    """
    if not originals:
        return None
    if len(originals) == 1 and Path(originals[0]).is_dir():
        paired = [Path(originals[0]) / Path(f).name for f in files]
    elif len(originals) == len(files):
        paired = [Path(o) for o in originals]
    else:
        raise Apf3dError(f"--verify-against: give one original per benched file ({len(files)}) "
                         f"or one directory, got {len(originals)}")
    for p in paired:
        if not p.is_file():
            raise Apf3dError(f"--verify-against: {p}: no such file")
    return [str(p) for p in paired]


@functools.lru_cache(maxsize=32)
def _problem_index(path: str) -> dict[str, int]:
    import json

    try:
        data = json.loads(Path(path).read_text())
        return {str(p.get("name")): i for i, p in enumerate(data["problems"])}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise Apf3dError(f"{path}: cannot read problem set: {exc}") from exc


def verify_original(original: str, scene: Any, result: Any) -> bool | None:
    """Whether ``result``'s path is free against the same-named problem of ``original`` (its
    exact obstacles, at :data:`RECHECK_RESOLUTION`); None when ``original`` has no such
    problem or it cannot be loaded."""
    from apf3d.collision.validate import validate_path
    from apf3d.problems.loading import load_problem_entry

    index = _problem_index(original).get(scene.name)
    if index is None:
        return None
    try:
        truth = load_problem_entry(original, index)
    except Apf3dError:
        return None
    return validate_path(truth.robot, truth, result.path, RECHECK_RESOLUTION, t=result.t).valid


def _count_problems(path: Path) -> int:
    if path.suffix.lower() != ".json":
        return 1
    import json

    try:
        data = json.loads(path.read_text())
        return len(data["problems"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise Apf3dError(f"{path}: cannot read problem set: {exc}") from exc


def run_task(task: Task) -> dict[str, Any]:
    """Run one problem; invalid input is reported as status ``INVALID``, never raised."""
    from apf3d.collision.validate import validate_path
    from apf3d.problems.loading import load_problem_entry

    try:
        scene = load_problem_entry(task.file, task.index)
        result, extra = _run_planner(task.planner, scene, dict(task.options))
    except (Apf3dError, ValueError, TypeError) as exc:
        # invalid input of one problem: reported, never fatal for the whole benchmark
        return {"set": Path(task.file).stem, "name": f"{Path(task.file).stem}[{task.index}]",
                "index": task.index, "status": "INVALID", "success": False, "error": str(exc),
                "planning_time_s": None, "iterations": 0, "path": []}
    false_success = False
    verified: bool | None = None
    if result.success:
        recheck = validate_path(scene.robot, scene, result.path, RECHECK_RESOLUTION,
                                t=result.t)
        false_success = not recheck.valid
        if task.verify is not None:
            verified = verify_original(task.verify, scene, result)
            false_success = false_success or verified is not True
    return {
        "set": scene.set_name or Path(task.file).stem, "name": scene.name, "index": task.index,
        "status": result.status.value, "success": bool(result.success),
        "false_success": false_success,
        "verified_against_original": verified,
        "collision": str(result.validation.collision) if result.validation.collision else None,
        "rejected": _rejection(scene.robot, result),
        "planning_time_s": result.planning_time_s, "iterations": result.iterations,
        "path_length_rad": result.path_length, "min_clearance_m": result.min_clearance,
        "escapes": len(result.events),
        "escaped_by": sorted({e.strategy for e in result.events if e.succeeded}),
        "strategies": sorted({name for name, _, _ in result.segments}),
        "path": result.path.tolist(),
        **extra,
    }


def _rejection(robot: Any, result: Any) -> str | None:
    """Why exact validation rejected a path that reached the goal (``"collision"`` on the exact
    meshes, or ``"joint limits"``: the planner's model has other limits), else None."""
    if result.success or result.status.value != "REACHED":
        return None
    if result.validation.collision is not None:
        return "collision"
    return "joint limits" if robot.first_outside_limits(result.path) is not None else "invalid"


def _run_planner(planner: str, scene: Any, options: dict[str, Any]
                 ) -> tuple[Any, dict[str, Any]]:
    """The planner's result, and the row's planner-specific fields (VAMP's own clock)."""
    from apf3d.planning.apf import plan

    if planner == "apf":
        return plan(scene, options or None), {}
    if planner == "hybrid":
        from apf3d.planning.hybrid import plan_hybrid

        return plan_hybrid(scene, options or None), {}
    if planner == "rrtconnect":
        from apf3d.planning.hybrid import SAMPLING_RESOLUTION
        from apf3d.planning.rrtconnect import plan_rrtconnect

        return plan_rrtconnect(scene, seed=int(options.get("seed", 0)),
                               resolution=SAMPLING_RESOLUTION), {}
    if planner == "vamp":
        from apf3d.planning.vamp import run_vamp

        run = run_vamp(scene, seed=int(options.get("seed", 0)))
        return run.result, {"own_time_s": run.own_time_s}
    if planner == "vamp-exact":
        from apf3d.planning.vamp import plan_vamp_exact

        return plan_vamp_exact(scene, seed=int(options.get("seed", 0))), {}
    raise Apf3dError(f"unknown planner {planner!r}; valid: {', '.join(PLANNERS)}")


def run_benchmark(
    tasks: Sequence[Task],
    executor: cf.Executor | Pool | None = None,
    progress: Callable[[int, int], None] | None = None,
    journal: Journal | None = None,
    workers: dict[int, int] | None = None,
) -> list[dict[str, Any]]:
    """Run the tasks (results in task order), optionally on an executor.

    Args:
        tasks: the problems.
        executor: a ``concurrent.futures.Executor`` or a :class:`~apf3d.tools.executors.Pool`
            (which also survives dead workers); ``None`` runs in this process.
        progress: called with (done, total): once before the first result, then per result.
        journal: skip the problems it holds (``--resume``) and append each new result to it.
        workers: filled with worker pid -> robot models that worker loaded for these tasks.
    """
    pool = executor if isinstance(executor, Pool) or executor is None else Pool(executor)
    results: list[dict[str, Any] | None] = [None] * len(tasks)
    keys = [task_key(t.file, t.index, t.planner, dict(t.options), t.verify) for t in tasks]
    if journal is not None:
        results = [journal.done.get(k) for k in keys]
    todo = [i for i, r in enumerate(results) if r is None]
    done = len(tasks) - len(todo)
    if progress:
        progress(done, len(tasks))
    for j, (row, pid, loads) in stream(run_task_on_worker, [tasks[i] for i in todo], pool,
                                       _crash_on_worker):
        i = todo[j]
        results[i] = row
        if journal is not None:
            journal.append(keys[i], row)
        if workers is not None and pid:
            workers[pid] = workers.get(pid, 0) + loads
        done += 1
        if progress:
            progress(done, len(tasks))
    return [r for r in results if r is not None]


def run_task_on_worker(task: Task) -> tuple[dict[str, Any], int, int]:
    """:func:`run_task`, with the worker's pid and how many robot models it loaded for this
    task (0 when the worker's cache already held the robot)."""
    before = robot_loads()
    row = run_task(task)
    return row, os.getpid(), robot_loads() - before


def crash_row(task: Task, error: str) -> dict[str, Any]:
    """The row of a problem whose worker died twice: status ``CRASH``, not solved."""
    return {"set": Path(task.file).stem, "name": f"{Path(task.file).stem}[{task.index}]",
            "index": task.index, "status": "CRASH", "success": False, "error": error,
            "planning_time_s": None, "iterations": 0, "path": []}


def _crash_on_worker(task: Task, error: str) -> tuple[dict[str, Any], int, int]:
    return crash_row(task, error), 0, 0


def map_ordered(fn: Callable[[Any], Any], items: Sequence[Any],
                executor: cf.Executor | None = None,
                progress: Callable[[int, int], None] | None = None) -> list[Any]:
    """``[fn(x) for x in items]``, in order, in this process or on an executor, reporting
    progress as results come in (a dead worker raises, as the executor does)."""
    results: list[Any] = [None] * len(items)
    pool = None if executor is None else Pool(executor)
    for done, (i, result) in enumerate(stream(fn, items, pool, _no_crash), 1):
        results[i] = result
        if progress:
            progress(done, len(items))
    return results


def _no_crash(item: Any, error: str) -> Any:
    raise RuntimeError(f"a worker died running {item!r}: {error}")


def summarize(problems: Iterable[dict[str, Any]], split: int = 0) -> dict[str, dict[str, Any]]:
    """Per-set (and overall ``"all"``) solved %, times, path lengths and clearances.

    With ``split > 0`` there are also ``"all:tune"`` (problem index < split: the problems the
    defaults were tuned on) and ``"all:held-out"`` (the rest) rows.
    """
    groups: dict[str, list[dict[str, Any]]] = {}
    for p in problems:
        groups.setdefault(p["set"], []).append(p)
        groups.setdefault("all", []).append(p)
        if split > 0:
            part = "all:tune" if p.get("index", 0) < split else "all:held-out"
            groups.setdefault(part, []).append(p)
    return {name: _summary(items) for name, items in groups.items()}


def _summary(items: list[dict[str, Any]]) -> dict[str, Any]:
    valid = [p for p in items if p["status"] != "INVALID"]
    solved = [p for p in valid if p["success"]]
    times = np.array([p["planning_time_s"] for p in solved], dtype=float)
    own = np.array([p["own_time_s"] for p in solved if "own_time_s" in p], dtype=float)
    lengths = np.array([p["path_length_rad"] for p in solved], dtype=float)
    clear = np.array([p["min_clearance_m"] for p in solved], dtype=float)
    return {
        "problems": len(items), "invalid": len(items) - len(valid), "solved": len(solved),
        "solved_pct": 100.0 * len(solved) / len(valid) if valid else 0.0,
        "false_successes": sum(1 for p in valid if p.get("false_success")),
        "crashes": sum(1 for p in valid if p["status"] == "CRASH"),
        "reached": sum(1 for p in valid if p["status"] == "REACHED"),
        "reached_but_colliding": sum(1 for p in valid
                                     if p["status"] == "REACHED" and not p["success"]),
        "rejected_for_limits": sum(1 for p in valid if p.get("rejected") == "joint limits"),
        "median_time_s": float(np.median(times)) if times.size else None,
        "p95_time_s": float(np.percentile(times, 95)) if times.size else None,
        "median_own_time_s": float(np.median(own)) if own.size else None,
        "p95_own_time_s": float(np.percentile(own, 95)) if own.size else None,
        "median_path_length_rad": float(np.median(lengths)) if lengths.size else None,
        "min_clearance_m": float(clear.min()) if clear.size else None,
        "mean_escapes": float(np.mean([p.get("escapes", 0) for p in valid])) if valid else 0.0,
    }


def format_table(summary: dict[str, dict[str, Any]], planner: str) -> str:
    """A plain-text table of :func:`summarize` output."""
    head = (f"{'planner':<8} {'set':<18} {'solved':>13} {'invalid':>7} {'median ms':>10} "
            f"{'p95 ms':>9} {'path rad':>9} {'min clear mm':>12} {'escapes':>7} "
            f"{'false succ':>10}")
    lines = [head, "-" * len(head)]
    order = sorted(k for k in summary if not k.startswith("all")) + sorted(
        k for k in summary if k.startswith("all"))
    for name in order:
        s = summary[name]
        n_valid = s["problems"] - s["invalid"]
        lines.append(
            f"{planner:<8} {name:<18} {s['solved']:>4}/{n_valid:<3} {s['solved_pct']:>3.0f}% "
            f"{s['invalid']:>7} {_ms(s['median_time_s']):>10} {_ms(s['p95_time_s']):>9} "
            f"{_num(s['median_path_length_rad'], 2):>9} "
            f"{_num(None if s['min_clearance_m'] is None else 1000 * s['min_clearance_m'], 1):>12} "
            f"{s.get('mean_escapes', 0.0):>7.1f} {s['false_successes']:>10}")
    return "\n".join(lines)


def format_strategies(problems: Iterable[dict[str, Any]]) -> str:
    """Per escape strategy (``reverse:`` ones: the reverse descent's), per set: in how many
    solved problems one of its escapes left a minimum (``escaped_by`` of the rows), and how many
    were solved without any escape."""
    counts: dict[str, dict[str, int]] = {}
    sets: list[str] = []
    for p in problems:
        if p["set"] not in sets:
            sets.append(p["set"])
        if not p["success"]:
            continue
        for name in p.get("escaped_by") or ["(none)"]:
            row = counts.setdefault(name, {})
            for key in (p["set"], "all"):
                row[key] = row.get(key, 0) + 1
    cols = [*sets, "all"]
    lines = [f"{'solved with escape':<26}" + "".join(f"{c[:16]:>17}" for c in cols)]
    lines.append("-" * len(lines[0]))
    for name in sorted(counts):
        lines.append(f"{name:<26}" + "".join(f"{counts[name].get(c, 0):>17}" for c in cols))
    return "\n".join(lines)


def format_comparison(runs: dict[str, dict[str, Any]]) -> str:
    """Planners side by side on the same problems (the ``all`` rows): solved share, median and
    p95 planning times and their ratios to the reference planner (``vamp`` when it ran, else the
    first), and how many of the paths each planner returned (REACHED) exact validation rejected
    ("rejected": collisions on the meshes, and of them "limits": outside the joint limits).
    Medians and p95s are over each planner's own successes."""
    names = list(runs)
    ref = "vamp" if "vamp" in runs else names[0]
    base = runs[ref]["summary"]["all"]
    head = (f"{'planner':<12} {'solved':>8} {'median ms':>10} {'p95 ms':>9} "
            f"{'x median':>9} {'x p95':>8} {'path rad':>9} {'escapes':>7} {'reached':>7} "
            f"{'rejected':>14} {'limits':>6} {'false succ':>10}")
    lines = [head, "-" * len(head)]
    for name in names:
        s = runs[name]["summary"]["all"]
        bad = s["reached_but_colliding"]
        share = f"{bad} ({100.0 * bad / s['reached']:.1f}%)" if s.get("reached") else "-"
        lines.append(f"{name:<12} {s['solved_pct']:>7.1f}% {_ms(s['median_time_s']):>10} "
                     f"{_ms(s['p95_time_s']):>9} "
                     f"{_ratio(s['median_time_s'], base['median_time_s']):>9} "
                     f"{_ratio(s['p95_time_s'], base['p95_time_s']):>8} "
                     f"{_num(s['median_path_length_rad'], 2):>9} "
                     f"{s.get('mean_escapes', 0.0):>7.1f} {s.get('reached', 0):>7} {share:>14} "
                     f"{s.get('rejected_for_limits', 0):>6} {s['false_successes']:>10}")
    for name in names:
        s = runs[name]["summary"]["all"]
        if s.get("median_own_time_s") is not None:
            lines.append(f"{name}'s own clock (search + simplify, without its buffer setup and "
                         f"the Python call): median {1e6 * s['median_own_time_s']:.0f} us, p95 "
                         f"{1e6 * s['p95_own_time_s']:.0f} us")
    lines.append(f"x median, x p95: planning time over {ref}'s (medians and p95s of each "
                 "planner's own successes); rejected: returned paths that fail exact validation")
    return "\n".join(lines)


def _ratio(x: float | None, ref: float | None) -> str:
    return "-" if x is None or not ref else f"{x / ref:.1f}x"


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{1000 * x:.1f}"


def _num(x: float | None, digits: int) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def progress_bar(stream: TextIO | None = None, force: bool = False,
                 unit: str = "problem") -> Callable[[int, int], None]:
    """A tqdm progress bar on ``stream`` (default: the current ``sys.stderr``) that moves as
    results arrive and shows the rate and the time left; off when the stream is not a
    terminal, unless ``force``. Call it with (done, total); it closes itself at done == total.
    """
    from tqdm import tqdm

    state: dict[str, Any] = {}

    def show(done: int, total: int) -> None:
        out = stream if stream is not None else sys.stderr
        bar = state.get("bar")
        if bar is None:
            if not (force or out.isatty()):
                return
            bar = state["bar"] = tqdm(total=total, initial=done, file=out, unit=unit,
                                      dynamic_ncols=True, mininterval=0.2, smoothing=0.1)
        bar.update(done - bar.n)
        if done >= total:
            bar.close()
            state.clear()

    return show


def make_executor(workers: int) -> cf.Executor | None:
    """A process pool for ``workers > 1``, else None (run in this process)."""
    return cf.ProcessPoolExecutor(max_workers=workers) if workers > 1 else None


__all__ = ["Task", "format_strategies", "format_table", "list_tasks", "load_any",
           "make_executor", "progress_bar", "run_benchmark", "run_task", "summarize"]
