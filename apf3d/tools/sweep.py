"""``apf3d sweep``: the cross product of planner option values over the same problems, run as one
benchmark (same executor, same journal, ``--resume``), summarised as one comparison table.

A grid is ``OPTION=V1,V2,...`` (values parsed as JSON, else kept as strings); every setting is
checked as planner options before anything runs. The rows of every setting are the rows
``apf3d bench`` writes; the journal keys them by the setting's options, so a resumed sweep skips
exactly the (problem, setting) pairs already done.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from apf3d.exceptions import InvalidParameter
from apf3d.tools.bench import Task, list_tasks, run_benchmark, summarize
from apf3d.tools.executors import Pool
from apf3d.tools.journal import Journal

FORMAT = "sweep/1"


def parse_grid(items: Sequence[str]) -> dict[str, list[Any]]:
    """``["a=1,2", "b=x"]`` -> ``{"a": [1, 2], "b": ["x"]}``.

    Raises:
        InvalidParameter: an item is not ``OPTION=V1,V2,...``, or an option is given twice.
    """
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        values = [v.strip() for v in raw.split(",")]
        if not sep or not key or not all(values):
            raise InvalidParameter(f"--grid expects OPTION=V1,V2,..., got {item!r}")
        if key in grid:
            raise InvalidParameter(f"--grid {key} is given twice")
        grid[key] = [_value(v) for v in values]
    if not grid:
        raise InvalidParameter("apf3d sweep needs at least one --grid OPTION=V1,V2,...")
    return grid


def _value(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def settings(grid: dict[str, list[Any]], base: dict[str, Any] | None = None,
             planner: str = "apf") -> list[dict[str, Any]]:
    """Every combination of the grid's values (first option slowest), on top of ``base``;
    each checked as planner options of ``planner`` (apf and hybrid take the same options)."""
    from apf3d.options import PlannerOptions

    out = []
    for combo in itertools.product(*grid.values()):
        setting = {**(base or {}), **dict(zip(grid, combo, strict=True))}
        if planner in ("apf", "hybrid"):
            try:
                PlannerOptions.from_mapping(setting)
            except (InvalidParameter, TypeError, ValueError) as exc:
                raise InvalidParameter(f"--grid setting {label(setting)}: {exc}") from None
        out.append(setting)
    return out


def label(setting: dict[str, Any]) -> str:
    """``influence_distance=0.1 max_step=0.02``."""
    return " ".join(f"{k}={json.dumps(v) if not isinstance(v, str) else v}"
                    for k, v in setting.items())


def run_sweep(files: Sequence[str | Path], planner: str, grid: dict[str, list[Any]],
              base: dict[str, Any] | None = None,
              select: Callable[[list[Task]], list[Task]] = lambda t: t,
              pool: Pool | None = None, progress: Callable[[int, int], None] | None = None,
              journal: Journal | None = None) -> dict[str, Any]:
    """Run every setting of the grid on the (selected) problems of ``files``.

    Returns:
        The SWEEP.json document: ``format, planner, files, grid, settings`` (each: ``options,
        label, summary`` (the ``all`` row of :func:`~apf3d.tools.bench.summarize`), ``problems``).
    """
    combos = settings(grid, base, planner)
    per_setting = [select(list_tasks(files, planner, s)) for s in combos]
    tasks = [t for group in per_setting for t in group]
    rows = run_benchmark(tasks, pool, progress, journal)
    out, start = [], 0
    for setting, group in zip(combos, per_setting, strict=True):
        mine = rows[start:start + len(group)]
        start += len(group)
        out.append({"options": setting, "label": label(setting),
                    "summary": summarize(mine)["all"], "problems": mine})
    return {"format": FORMAT, "planner": planner, "files": [str(f) for f in files],
            "grid": grid, "settings": out}


def format_sweep(report: dict[str, Any]) -> str:
    """One line per setting: solved (count and %), median and p95 planning time, false
    successes and crashes."""
    width = max([7] + [len(s["label"]) for s in report["settings"]])
    head = (f"{'setting':<{width}} {'solved':>9} {'solved %':>8} {'median ms':>10} "
            f"{'p95 ms':>9} {'false succ':>10} {'crashes':>7}")
    lines = [head, "-" * len(head)]
    for s in report["settings"]:
        m = s["summary"]
        n_valid = m["problems"] - m["invalid"]
        lines.append(f"{s['label']:<{width}} {m['solved']:>4}/{n_valid:<4} "
                     f"{m['solved_pct']:>7.1f}% {_ms(m['median_time_s']):>10} "
                     f"{_ms(m['p95_time_s']):>9} {m['false_successes']:>10} "
                     f"{m.get('crashes', 0):>7}")
    return "\n".join(lines)


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{1000 * x:.1f}"


__all__ = ["FORMAT", "format_sweep", "label", "parse_grid", "run_sweep", "settings"]
