"""Measuring point-cloud obstacles: ingest and capsule-query times, and the structures tried.

:func:`profile_cloud_steps` (``apf3d profile --robot R --points N ...``) times what the planner
pays: ingest (a PLY file or an array to a ready-to-query obstacle, ms) and one full APF step
(kinematics, broad phase, the cloud's exact nearest points, fields and update) among N points
on 10 random boxes, next to one step among 10 primitive obstacles measured in the same run.

:func:`profile_cloud` times :class:`apf3d.geometry.pointcloud.PointCloud` on the Panda: N points
on the surfaces of 10 random boxes in front of the robot, ingest (array -> ready to query) and
the nearest-point query of the Panda's link capsules at random configurations, next to one APF
step among 10 primitive obstacles (:func:`apf3d.profile.profile_step`) for the ratio.

:func:`compare_structures` times the alternatives on the same clouds and capsules: the Morton
tree of :mod:`apf3d.geometry.pointcloud`, a uniform grid with cell-sorted points (compiled here),
coal's OcTree (``coal.makeOctree`` + ``coal.distance`` per capsule) and scipy's cKDTree (scipy
is imported lazily here only; not a dependency of apf3d).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numba import njit

from apf3d.geometry.pointcloud import PointCloud, box_segment_bound2, segment_point_distance2

#: Region of the boxes (m): x, y, z ranges in front of the Panda.
REGION = ((0.3, 0.7), (-0.4, 0.4), (0.0, 0.8))
#: Range of the boxes' half extents (m).
HALF_EXTENTS = (0.03, 0.15)
#: The cutoff (m) of the queries: the planner's default influence distance.
CUTOFF = 0.1


def box_surface_points(n: int, seed: int = 0, n_boxes: int = 10) -> np.ndarray:
    """``n`` points uniform on the surfaces of ``n_boxes`` random boxes (rotated about z) in
    :data:`REGION`."""
    rng = np.random.default_rng(seed)
    lo = np.array([r[0] for r in REGION])
    hi = np.array([r[1] for r in REGION])
    centres = rng.uniform(lo, hi, size=(n_boxes, 3))
    halves = rng.uniform(*HALF_EXTENTS, size=(n_boxes, 3))
    yaw = rng.uniform(-np.pi, np.pi, size=n_boxes)
    areas = np.stack([halves[:, 1] * halves[:, 2], halves[:, 0] * halves[:, 2],
                      halves[:, 0] * halves[:, 1]], axis=1).repeat(2, axis=1)  # (B, 6 faces)
    w = areas.ravel() / areas.sum()
    face = rng.choice(len(w), size=n, p=w)
    box, side = face // 6, face % 6
    axis, sign = side // 2, np.where(side % 2 == 0, 1.0, -1.0)
    local = rng.uniform(-1.0, 1.0, size=(n, 3))
    local[np.arange(n), axis] = sign
    local *= halves[box]
    c, s = np.cos(yaw[box]), np.sin(yaw[box])
    out = np.empty((n, 3))
    out[:, 0] = c * local[:, 0] - s * local[:, 1]
    out[:, 1] = s * local[:, 0] + c * local[:, 1]
    out[:, 2] = local[:, 2]
    return out + centres[box]


def _panda_capsules(samples: int, seed: int
                    ) -> tuple[Any, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """The Panda and its links' bounding capsules (a, b, r) in the world at ``samples`` random
    configurations."""
    from apf3d.collision.distance import DistanceModel, world_points
    from apf3d.robots.robot import Robot

    robot = Robot.from_example("panda")
    dm = DistanceModel(robot, [])
    rng = np.random.default_rng(seed + 1)
    out = []
    for q in rng.uniform(robot.lower, robot.upper, size=(samples, robot.nq)):
        dm.update(q)
        rob, joint = dm.geometry.robot_rows, dm.geometry.robot_joint
        a = world_points(dm.homogeneous, joint, np.ascontiguousarray(rob[:, 4:7]))
        b = world_points(dm.homogeneous, joint, np.ascontiguousarray(rob[:, 7:10]))
        out.append((a, b, np.ascontiguousarray(rob[:, 10])))
    return robot, out


def _best_of(fn: Any, repeats: int, *args: Any) -> float:
    """The least of ``repeats`` wall times (s) of ``fn(*args)``."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best


def profile_cloud(n_points_list: list[int] | tuple[int, ...] = (10_000, 100_000, 300_000),
                  seed: int = 0, samples: int = 200, repeats: int = 5,
                  step_samples: int = 100) -> list[dict[str, Any]]:
    """Per N: ingest ms and the median/p95 microseconds of the Panda's capsule query (all
    configurations, and those with some capsule within :data:`CUTOFF` of the cloud), with one
    APF step among 10 spheres (``apf3d.profile.profile_step``) for the ratio."""
    from apf3d.tools.step_profile import profile_step

    _, caps = _panda_capsules(samples, seed)
    step = profile_step("panda", 10, samples=step_samples, repeats=repeats)["median_step_us"]
    rows = []
    for n in n_points_list:
        pts = box_surface_points(int(n), seed)
        PointCloud(pts[:100])  # compile / load the cache outside the timing
        ingest = _best_of(PointCloud, repeats, pts)
        cloud = PointCloud(pts)
        times, near = [], []
        for a, b, r in caps:
            t = _best_of(cloud.nearest_to_capsules, repeats, a, b, r, CUTOFF)
            times.append(1e6 * t)
            hits = cloud.nearest_to_capsules(a, b, r, CUTOFF)
            near.append(bool(np.isfinite(hits.distance).any()))
        times_a = np.array(times)
        near_a = np.array(near)
        near_us = float(np.median(times_a[near_a])) if near_a.any() else float("nan")
        rows.append({
            "points": int(n), "ingest_ms": 1e3 * ingest, "capsules": len(caps[0][2]),
            "query_us": float(np.median(times_a)), "query_p95_us": float(
                np.percentile(times_a, 95)),
            "query_near_us": near_us, "near_fraction": float(near_a.mean()),
            "step_10_primitives_us": step,
            "ratio": (step + float(np.median(times_a))) / step,
            "ratio_near": (step + near_us) / step,
        })
    return rows


def profile_cloud_steps(robot_name: str = "panda",
                        n_points_list: list[int] | tuple[int, ...] = (10_000, 100_000, 300_000),
                        seed: int = 0, samples: int = 200, repeats: int = 3
                        ) -> list[dict[str, Any]]:
    """Per N: ingest ms (array -> obstacle with its tree; and a PLY file -> the same), median and
    p95 us of one APF step among the cloud (:func:`box_surface_points`, seeded) at ``samples``
    random configurations, and the median step among 10 primitive spheres
    (:func:`apf3d.tools.step_profile.profile_step`, same run) with the ratio."""
    import tempfile
    from pathlib import Path

    from apf3d.geometry.obstacle import Obstacle
    from apf3d.planning.apf import PlannerOptions, PotentialField
    from apf3d.problems.scene import Goal
    from apf3d.problems.sensors import read_points, write_points
    from apf3d.robots.robot import Robot
    from apf3d.tools.step_profile import profile_step, time_step

    robot = Robot.from_example(robot_name)
    rng = np.random.default_rng(seed + 1)
    qs = rng.uniform(robot.lower, robot.upper, size=(samples, robot.nq))
    goal = Goal(q=np.clip(robot.q0, robot.lower, robot.upper))
    primitive = profile_step(robot_name, 10, samples=samples, repeats=repeats)["median_step_us"]
    rows = []
    for n in n_points_list:
        pts = box_surface_points(int(n), seed)
        _ = Obstacle.point_cloud(pts[:100]).cloud  # load the compiled kernels before timing
        ingest = _best_of(lambda pts=pts: Obstacle.point_cloud(pts).cloud, repeats)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "cloud.ply"
            write_points(path, pts)
            ingest_file = _best_of(
                lambda path=path: Obstacle.point_cloud(read_points(path)).cloud, repeats)
        field = PotentialField(robot, [Obstacle.point_cloud(pts)], goal, PlannerOptions())
        steps = np.array([time_step(field, q, repeats) for q in qs])
        median = float(np.median(steps))
        rows.append({"robot": robot_name, "points": int(n), "ingest_ms": 1e3 * ingest,
                     "ingest_file_ms": 1e3 * ingest_file, "median_step_us": median,
                     "p95_step_us": float(np.percentile(steps, 95)),
                     "step_10_primitives_us": primitive, "ratio": median / primitive})
    return rows


def format_cloud_steps(rows: list[dict[str, Any]]) -> str:
    """A table of :func:`profile_cloud_steps` rows."""
    head = (f"{'robot':<7} {'points':>8} {'ingest ms':>10} {'file ms':>8} {'step us':>8} "
            f"{'p95 us':>8} {'10 prim us':>10} {'ratio':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['robot']:<7} {r['points']:>8} {r['ingest_ms']:>10.2f} "
                     f"{r['ingest_file_ms']:>8.2f} {r['median_step_us']:>8.1f} "
                     f"{r['p95_step_us']:>8.1f} {r['step_10_primitives_us']:>10.1f} "
                     f"{r['ratio']:>6.2f}")
    lines.append("ingest: array -> obstacle ready to query (file ms: PLY read included); step: "
                 "one full APF step at random configurations (median, p95) among the cloud, "
                 "and among 10 primitive spheres in the same run; ratio = median / primitive")
    return "\n".join(lines)


def format_cloud_profile(rows: list[dict[str, Any]]) -> str:
    """A table of :func:`profile_cloud` rows."""
    head = (f"{'points':>8} {'ingest ms':>10} {'caps':>5} {'query us':>9} {'p95 us':>8} "
            f"{'near us':>8} {'near %':>7} {'step us':>8} {'ratio':>6} {'ratio near':>10}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['points']:>8} {r['ingest_ms']:>10.2f} {r['capsules']:>5} {r['query_us']:>9.1f}"
            f" {r['query_p95_us']:>8.1f} {r['query_near_us']:>8.1f} "
            f"{100 * r['near_fraction']:>7.0f} {r['step_10_primitives_us']:>8.1f} "
            f"{r['ratio']:>6.2f} {r['ratio_near']:>10.2f}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- alternatives
@njit(cache=True)
def _grid_build(points, cell):  # pragma: no cover - compiled
    """A dense uniform grid: (sorted points, cell start offsets, lower corner, dims)."""
    n = points.shape[0]
    lo = np.empty(3)
    dims = np.empty(3, np.int64)
    for k in range(3):
        lo[k] = points[:, k].min()
        dims[k] = int((points[:, k].max() - lo[k]) / cell) + 1
    n_cells = dims[0] * dims[1] * dims[2]
    key = np.empty(n, np.int64)
    start = np.zeros(n_cells + 1, np.int64)
    for i in range(n):
        cx = int((points[i, 0] - lo[0]) / cell)
        cy = int((points[i, 1] - lo[1]) / cell)
        cz = int((points[i, 2] - lo[2]) / cell)
        key[i] = (cx * dims[1] + cy) * dims[2] + cz
        start[key[i] + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    out = np.empty_like(points)
    for i in range(n):
        out[fill[key[i]]] = points[i]
        fill[key[i]] += 1
    return out, start, lo, dims


@njit(cache=True)
def _grid_nearest(points, start, lo, dims, cell, a, b, reach, cutoff
                  ):  # pragma: no cover - compiled
    """The capsule query on the grid: every cell of the capsule's box grown by the limit,
    each pruned by its box's lower bound."""
    n_caps = a.shape[0]
    dist = np.full(n_caps, np.inf)
    box = np.empty(6)
    slo, shi = np.empty(3), np.empty(3)
    c_lo, c_hi = np.empty(3, np.int64), np.empty(3, np.int64)
    for c in range(n_caps):
        limit = cutoff + reach[c]
        best2 = limit * limit
        found = False
        ax, ay, az = a[c, 0], a[c, 1], a[c, 2]
        ux, uy, uz = b[c, 0] - ax, b[c, 1] - ay, b[c, 2] - az
        uu = ux * ux + uy * uy + uz * uz
        for k in range(3):
            slo[k] = min(a[c, k], b[c, k])
            shi[k] = max(a[c, k], b[c, k])
            c_lo[k] = max(int(np.floor((slo[k] - limit - lo[k]) / cell)), 0)
            c_hi[k] = min(int(np.floor((shi[k] + limit - lo[k]) / cell)), dims[k] - 1)
        for i in range(c_lo[0], c_hi[0] + 1):
            for j in range(c_lo[1], c_hi[1] + 1):
                for m in range(c_lo[2], c_hi[2] + 1):
                    key = (i * dims[1] + j) * dims[2] + m
                    s0, s1 = start[key], start[key + 1]
                    if s0 == s1:
                        continue
                    box[0], box[1], box[2] = lo[0] + i * cell, lo[1] + j * cell, lo[2] + m * cell
                    box[3], box[4], box[5] = box[0] + cell, box[1] + cell, box[2] + cell
                    if box_segment_bound2(box, ax, ay, az, ux, uy, uz, uu, slo, shi) > best2:
                        continue
                    for p in range(s0, s1):
                        d2, _ = segment_point_distance2(ax, ay, az, ux, uy, uz, uu, points[p, 0],
                                            points[p, 1], points[p, 2])
                        if d2 <= best2:
                            best2 = d2
                            found = True
        if found:
            dist[c] = np.sqrt(best2) - reach[c]
    return dist


def _octree_query(octree: Any, a: np.ndarray, b: np.ndarray, r: np.ndarray) -> None:
    """coal.distance of each capsule to the OcTree (the voxels)."""
    import coal

    eye = coal.Transform3s()
    req = coal.DistanceRequest()
    res = coal.DistanceResult()
    for k in range(len(r)):
        u = b[k] - a[k]
        length = float(np.linalg.norm(u))
        z = u / length if length > 0 else np.array([0.0, 0.0, 1.0])
        x = np.cross(z, [1.0, 0.0, 0.0])
        if np.linalg.norm(x) < 1e-6:
            x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        rot = np.column_stack([x, np.cross(z, x), z])
        tf = coal.Transform3s(rot, 0.5 * (a[k] + b[k]))
        res.clear()
        coal.distance(coal.Capsule(float(r[k]), length), tf, octree, eye, req, res)


def compare_structures(n_points_list: list[int] | tuple[int, ...] = (10_000, 100_000, 300_000),
                       seed: int = 0, samples: int = 100, repeats: int = 3,
                       grid_cell: float = 0.04, octree_resolution: float = 0.01
                       ) -> list[dict[str, Any]]:
    """Build ms and median 17-capsule query us of each structure, per N (see the module
    docstring); the grid's and the tree's nearest distances are checked to agree."""
    import coal

    _, caps = _panda_capsules(samples, seed)
    rows: list[dict[str, Any]] = []
    pr = 0.005
    for n in n_points_list:
        pts = box_surface_points(int(n), seed)
        # Morton tree
        PointCloud(pts[:100])
        cloud = PointCloud(pts)
        q_tree = [_best_of(cloud.nearest_to_capsules, repeats, a, b, r, CUTOFF)
                  for a, b, r in caps]
        rows.append({"structure": "morton tree", "points": n,
                     "build_ms": 1e3 * _best_of(PointCloud, repeats, pts),
                     "query_us": 1e6 * float(np.median(q_tree))})
        # uniform grid
        _grid_build(pts[:100], grid_cell)
        g = _grid_build(pts, grid_cell)
        build = _best_of(_grid_build, repeats, pts, grid_cell)
        q_grid = []
        for a, b, r in caps:
            reach = r + pr
            q_grid.append(_best_of(_grid_nearest, repeats, g[0], g[1], g[2], g[3], grid_cell,
                                   a, b, reach, CUTOFF))
            d_grid = _grid_nearest(g[0], g[1], g[2], g[3], grid_cell, a, b, reach, CUTOFF)
            d_tree = cloud.nearest_to_capsules(a, b, r, CUTOFF).distance
            if not np.array_equal(d_grid, d_tree):
                raise AssertionError("grid and tree disagree")
        rows.append({"structure": f"grid {grid_cell * 100:g} cm", "points": n,
                     "build_ms": 1e3 * build, "query_us": 1e6 * float(np.median(q_grid))})
        # coal OcTree: distance of each link capsule to the occupied voxels
        build = _best_of(coal.makeOctree, repeats, pts, octree_resolution)
        octree = coal.makeOctree(pts, octree_resolution)
        q_oct = [_best_of(_octree_query, 1, octree, a, b, r)
                 for a, b, r in caps[: max(5, samples // 10)]]
        rows.append({"structure": f"coal OcTree {octree_resolution * 100:g} cm", "points": n,
                     "build_ms": 1e3 * build, "query_us": 1e6 * float(np.median(q_oct))})
        # scipy cKDTree (lazy, not an apf3d dependency): the nearest point of 8 samples along
        # each segment, a lower estimate of an exact capsule query's cost
        try:
            from scipy.spatial import cKDTree
        except ImportError:  # pragma: no cover - scipy absent
            continue
        build = _best_of(lambda pts=pts: cKDTree(pts), repeats)
        tree = cKDTree(pts)
        s = np.linspace(0.0, 1.0, 8)[None, :, None]
        q_kd = []
        for a, b, r in caps:
            seg = (a[:, None] + s * (b - a)[:, None]).reshape(-1, 3)
            q_kd.append(_best_of(tree.query, repeats, seg, 1, 0, 2,
                                 CUTOFF + r.max() + pr))
        rows.append({"structure": "scipy cKDTree (8 samples/seg)", "points": n,
                     "build_ms": 1e3 * build, "query_us": 1e6 * float(np.median(q_kd))})
    return rows


def format_structures(rows: list[dict[str, Any]]) -> str:
    """A table of :func:`compare_structures` rows."""
    head = f"{'structure':<30} {'points':>8} {'build ms':>9} {'query us':>9}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['structure']:<30} {r['points']:>8} {r['build_ms']:>9.2f} "
                     f"{r['query_us']:>9.1f}")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover - manual measurement
    print(format_structures(compare_structures()))
    print()
    print(format_cloud_profile(profile_cloud([10_000, 100_000, 300_000])))
