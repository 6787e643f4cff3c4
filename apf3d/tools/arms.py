"""The table of example arms behind ``apf3d arms``: what each one is and how long it takes to load.

For each arm: DoF, end-effector frame, locked joints, collision geometry kind, where its
self-collision pairs come from, and two load times of ``Robot.from_example`` (imports excluded),
each in a fresh Python process: *first* with an empty hull cache (a new temporary
``APF3D_CACHE_DIR``), *cached* with the cache the first load filled.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from typing import Any

import coal
import numpy as np

from apf3d.robots.robot import EXAMPLE_ROBOTS, Robot

_TIMER = ("import time, apf3d; from apf3d.robots.robot import Robot; t = time.perf_counter(); "
          "Robot.from_example({name!r}); print(time.perf_counter() - t)")


def load_seconds(name: str, cache: str) -> float:
    """Seconds ``Robot.from_example(name)`` takes in a fresh process with ``cache`` as the hull
    cache folder."""
    env = {**os.environ, "APF3D_CACHE_DIR": cache}
    out = subprocess.run([sys.executable, "-c", _TIMER.format(name=name)], env=env, check=True,
                         capture_output=True, text=True)
    return float(out.stdout.strip().splitlines()[-1])


def geometry_kind(robot: Robot) -> str:
    """``primitives``, ``convex meshes`` or ``hulls of non-convex meshes`` (``+ primitives``
    when mixed): a mesh is convex when its hull keeps all its distinct vertices."""
    meshes = primitives = convex = 0
    for geom, hull in zip(robot.collision_model.geometryObjects, robot.distance_shapes,
                          strict=True):
        if not isinstance(geom.geometry, coal.BVHModelBase):
            primitives += 1
            continue
        meshes += 1
        vertices = np.asarray(geom.geometry.vertices()).reshape(-1, 3)
        convex += len(np.unique(vertices, axis=0)) == hull.num_points
    if not meshes:
        return "primitives"
    kind = "convex meshes" if convex == meshes else "hulls of non-convex meshes"
    return kind + (" + primitives" if primitives else "")


def arm_row(name: str, timed: bool = True) -> dict[str, Any]:
    """One row of the table (load times None when ``timed`` is false)."""
    robot = Robot.from_example(name)
    full = {n for n in _joint_names_of_file(name)} if name != "planar3" else set()
    locked = sorted(full - set(robot.joint_names))
    row: dict[str, Any] = {
        "arm": name, "dof": robot.nq, "end_effector": robot.end_effector,
        "locked": locked, "geometry": geometry_kind(robot),
        "self_pairs": _pairs_text(robot),
        "first_s": None, "cached_s": None,
    }
    if timed:
        with tempfile.TemporaryDirectory(prefix="apf3d-arms-") as cache:
            row["first_s"] = load_seconds(name, cache)
            row["cached_s"] = load_seconds(name, cache)
    return row


def _pairs_text(robot: Robot) -> str:
    """``computed (15)``, or ``computed (15; planner 14)`` when the planner ignores some of the
    validated pairs (hull artefacts, see :func:`apf3d.robots.robot.computed_self_pairs`)."""
    checked, planned = len(robot.self_pairs), len(robot.planner_pairs)
    extra = f"; planner {planned}" if planned != checked else ""
    return f"{robot.self_pairs_source} ({checked}{extra})"


def _joint_names_of_file(name: str) -> list[str]:
    """The moving joints of the arm's URDF (before locking)."""
    import xml.etree.ElementTree as ET

    from apf3d.robots.robot import example_urdf

    root = ET.parse(example_urdf(name)).getroot()
    return [j.get("name", "") for j in root.findall("joint") if j.get("type") != "fixed"]


def format_rows(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a Markdown table."""
    head = ("| arm | DoF | end effector | locked joints | collision geometry | self pairs "
            "| first load s | cached load s |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        locked = ", ".join(r["locked"]) if len(r["locked"]) <= 3 else \
            f"{len(r['locked'])} ({', '.join(r['locked'][:2])}, ...)"
        times = [f"{r[k]:.2f}" if r[k] is not None else "-" for k in ("first_s", "cached_s")]
        lines.append(f"| {r['arm']} | {r['dof']} | {r['end_effector']} | {locked or '-'} "
                     f"| {r['geometry']} | {r['self_pairs']} | {times[0]} | {times[1]} |")
    return "\n".join(lines)


def run(names: Sequence[str] | None = None, timed: bool = True) -> str:
    """The table of ``names`` (default: every example robot)."""
    return format_rows([arm_row(n, timed) for n in (names or EXAMPLE_ROBOTS)])


__all__ = ["arm_row", "format_rows", "geometry_kind", "load_seconds", "run"]
