"""``apf3d edge-profile``: the cost of one exact edge check, sampling against the compiled check.

For each problem-set/1 file (or TOML scene), random edges near the obstacles: from free
configurations around each problem's joint goal (Gaussian, 0.2 rad per joint; the goals of the
MotionBenchMaker sets sit among the obstacles), a random direction, 0.02 to 1 rad in the infinity
norm, clipped to the limits (seeded). Each edge is checked by exact sampling
(:func:`apf3d.collision.edges.sampled_is_free`, one exact check per sample, coarse to fine with
an early exit) and by :class:`apf3d.collision.edges.EdgeChecker` (conservative advancement, one
compiled call per edge), at the same resolution, in the same process, one after the other.

Columns: microseconds per edge of each; exact checks per edge of sampling; distance queries
(bounded configurations) and exact checks per edge of the compiled check; the edges on which
they disagree (must be 0); ``dense``: edges free at the resolution that collide at 0.001 rad
(the sampling's own gap, the same for both checks: the compiled check at 0.001 rad gives dense
sampling's answers); ``hull``: free edges on which the compiled check still needed an exact check
(the convex shapes touch where the exact geometry does not: its conservativeness, paid in time).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.collision.edges import EdgeChecker, sampled_is_free
from apf3d.exceptions import InvalidParameter, SceneError
from apf3d.problems.loading import load_problem_entry
from apf3d.problems.scene import Scene
from apf3d.tools.bench import list_tasks

#: Resolution (rad) of the dense reference of the ``dense`` column.
DENSE_RESOLUTION = 0.001


def random_edges(scene: Scene, checker: EdgeChecker, count: int, rng: np.random.Generator,
                 spread: float = 0.2, longest: float = 1.0
                 ) -> list[tuple[np.ndarray, np.ndarray]]:
    """``count`` edges from free configurations near the scene's joint goal (or start): a
    Gaussian of ``spread`` rad per joint around it, then a random direction, 0.02 to ``longest``
    rad in the infinity norm, clipped to the joint limits."""
    robot = scene.robot
    centre = np.asarray(scene.goal.q if scene.goal.q is not None else scene.start, dtype=float)
    edges: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(1000 * count):
        if len(edges) == count:
            break
        qa = np.clip(centre + rng.normal(0.0, spread, robot.nq), robot.lower, robot.upper)
        if not checker.state_free(qa):
            continue
        step = rng.normal(size=robot.nq)
        step /= np.abs(step).max()
        qb = np.clip(qa + step * rng.uniform(0.02, longest), robot.lower, robot.upper)
        edges.append((qa, qb))
    return edges


class _Counting:
    """A :class:`~apf3d.collision.validate.CollisionChecker` that counts its checks."""

    def __init__(self, checker: Any) -> None:
        self.checker = checker
        self.count = 0

    def first_collision(self, q: np.ndarray) -> Any:
        self.count += 1
        return self.checker.first_collision(q)


def profile_edges(files: list[str], edges: int = 200, per_problem: int = 10,
                  resolution: float = 0.005, seed: int = 0) -> list[dict[str, Any]]:
    """One row per file (see the module docstring): ``edges`` edges, about ``per_problem``
    around the goal of each of ``edges / per_problem`` problems taken evenly through the file
    (invalid problems skipped, their edges taken around the next ones)."""
    if edges < 1 or per_problem < 1 or not resolution > 0:
        raise InvalidParameter(f"edges and per_problem must be >= 1 and resolution > 0, got "
                               f"{edges}, {per_problem}, {resolution}")
    rows: list[dict[str, Any]] = []
    rng = np.random.default_rng(seed)
    for file in files:
        count = len(list_tasks([file]))
        wanted = min(count, -(-edges // per_problem))
        picks = np.linspace(0, count - 1, wanted).round().astype(int).tolist()
        acc = dict.fromkeys(("edges", "free", "old_s", "new_s", "old_checks", "queries",
                             "exact", "disagree", "dense", "hull"), 0.0)
        for k, i in enumerate(picks):
            try:
                scene = load_problem_entry(file, i)
            except SceneError:
                continue  # an invalid problem of the set (a benchmark skips it too)
            fast = EdgeChecker(scene.robot, scene.obstacles)
            # the edges still wanted, spread over the problems left
            share = -(-(edges - int(acc["edges"])) // (len(picks) - k))
            sample = random_edges(scene, fast, share, rng)
            counting = _Counting(fast.exact)
            fast.is_free(*sample[0], resolution)  # compiled kernels loaded before the clock
            t0 = time.perf_counter()
            old = [sampled_is_free(counting, a, b, resolution)  # type: ignore[arg-type]
                   for a, b in sample]
            t1 = time.perf_counter()
            fast.queries = fast.exact_checks = 0
            new = []
            hull = 0
            for a, b in sample:
                before = fast.exact_checks
                new.append(fast.is_free(a, b, resolution))
                hull += int(new[-1] and fast.exact_checks > before)
            t2 = time.perf_counter()
            queries, exact = fast.queries, fast.exact_checks
            dense = sum(int(ok and not fast.is_free(a, b, DENSE_RESOLUTION))
                        for ok, (a, b) in zip(new, sample, strict=True))
            acc["edges"] += len(sample)
            acc["free"] += sum(old)
            acc["old_s"] += t1 - t0
            acc["new_s"] += t2 - t1
            acc["old_checks"] += counting.count
            acc["queries"] += queries
            acc["exact"] += exact
            acc["disagree"] += sum(int(o != n) for o, n in zip(old, new, strict=True))
            acc["dense"] += dense
            acc["hull"] += hull
        n = max(acc["edges"], 1.0)
        rows.append({"set": Path(file).stem, "edges": int(acc["edges"]),
                     "free": int(acc["free"]), "resolution": resolution,
                     "sampling_us": 1e6 * acc["old_s"] / n,
                     "sampling_checks": acc["old_checks"] / n,
                     "compiled_us": 1e6 * acc["new_s"] / n, "queries": acc["queries"] / n,
                     "exact_checks": acc["exact"] / n, "disagree": int(acc["disagree"]),
                     "dense_misses": int(acc["dense"]), "hull_exact": int(acc["hull"])})
    if len(rows) > 1:
        total = sum(r["edges"] for r in rows)
        summary: dict[str, Any] = {"set": "all", "edges": total,
                                   "free": sum(r["free"] for r in rows),
                                   "resolution": resolution}
        for key in ("sampling_us", "sampling_checks", "compiled_us", "queries",
                    "exact_checks"):
            summary[key] = sum(r[key] * r["edges"] for r in rows) / total
        for key in ("disagree", "dense_misses", "hull_exact"):
            summary[key] = sum(r[key] for r in rows)
        rows.append(summary)
    return rows


def format_edges(rows: list[dict[str, Any]]) -> str:
    """The table of :func:`profile_edges`."""
    head = (f"{'set':<18} {'edges':>5} {'free':>4} | {'sampling us':>11} {'checks':>6} | "
            f"{'compiled us':>11} {'queries':>7} {'exact':>5} | {'speed-up':>8} "
            f"{'disagree':>8} {'dense':>5} {'hull':>4}")
    lines = [f"resolution {rows[0]['resolution']:g} rad" if rows else "", head,
             "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['set']:<18} {r['edges']:>5} {r['free']:>4} | {r['sampling_us']:>11.1f} "
            f"{r['sampling_checks']:>6.1f} | {r['compiled_us']:>11.1f} {r['queries']:>7.2f} "
            f"{r['exact_checks']:>5.2f} | {r['sampling_us'] / r['compiled_us']:>7.1f}x "
            f"{r['disagree']:>8} {r['dense_misses']:>5} {r['hull_exact']:>4}")
    return "\n".join(lines)
