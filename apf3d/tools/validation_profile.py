"""``apf3d profile --validation``: what the certification between samples costs.

Plans every k-th problem of problem-set/1 files with the APF, then validates each solved path
twice per round, alternating, in the same process: samples only (``certify=False``) and samples
plus the certification of the motion between them (the default). Reports per set the median
milliseconds of both, their ratio, the extra configurations the certification checked, and the
paths it rejected (collisions between samples that the samples alone miss).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.collision.validate import CollisionChecker
from apf3d.exceptions import Apf3dError
from apf3d.planning.apf import plan
from apf3d.problems.loading import load_problem_entry
from apf3d.tools.bench import list_tasks


def profile_validation(files: Sequence[str | Path], every: int = 5, repeats: int = 3,
                       options: dict[str, Any] | None = None) -> list[dict[str, Any]]:
    """One row per solved problem: set, name, sampled and certified ms (medians of
    ``repeats``), checks of each, and whether the certification found a collision."""
    rows = []
    for task in [t for t in list_tasks(files) if t.index % every == 0]:
        try:
            scene = load_problem_entry(task.file, task.index)
        except Apf3dError:  # an invalid problem (a goal outside the limits): bench's "invalid"
            continue
        result = plan(scene, dict(options or {}, validate=False))
        if result.status.name != "REACHED":
            continue
        checker = CollisionChecker(scene.robot, scene.obstacles)
        times: dict[bool, list[float]] = {False: [], True: []}
        outcome = {}
        for _ in range(repeats):
            for certify in (False, True):
                t0 = time.perf_counter()
                outcome[certify] = checker.check_path(result.path, certify=certify)
                times[certify].append(time.perf_counter() - t0)
        rows.append({"set": Path(task.file).stem, "name": scene.name,
                     "sampled_ms": 1e3 * float(np.median(times[False])),
                     "certified_ms": 1e3 * float(np.median(times[True])),
                     "sampled_checks": outcome[False].checks,
                     "certified_checks": outcome[True].checks,
                     "sampled_valid": outcome[False].valid,
                     "certified_valid": outcome[True].valid})
    return rows


def format_validation(rows: Sequence[dict[str, Any]]) -> str:
    """Per set and overall: paths, median ms sampled / certified, ratio of the medians, checks,
    and paths only the certification rejects."""
    lines = [f"{'set':<18} {'paths':>5} {'sampled ms':>10} {'certified ms':>12} {'ratio':>6} "
             f"{'checks':>7} {'+checks':>7} {'rejected':>8}", "-" * 80]
    sets = sorted({r["set"] for r in rows}) + ["all"]
    for name in sets:
        part = [r for r in rows if name in ("all", r["set"])]
        if not part:
            continue
        a = float(np.median([r["sampled_ms"] for r in part]))
        b = float(np.median([r["certified_ms"] for r in part]))
        checks = float(np.median([r["sampled_checks"] for r in part]))
        extra = float(np.median([r["certified_checks"] - r["sampled_checks"] for r in part
                                 if r["sampled_valid"]] or [0.0]))
        rejected = sum(r["sampled_valid"] and not r["certified_valid"] for r in part)
        lines.append(f"{name:<18} {len(part):>5} {a:>10.1f} {b:>12.1f} {b / a:>6.2f} "
                     f"{checks:>7.0f} {extra:>7.0f} {rejected:>8}")
    return "\n".join(lines)
