"""``apf3d cloudify``: a problem set whose obstacles are point clouds sampled from its primitives.

Every obstacle of every problem is sampled on its surface on a grid of about ``spacing`` metres
(:mod:`apf3d.geometry.surface`), optionally with Gaussian noise (seeded: problem ``k`` uses
``np.random.default_rng([seed, k])``), and written as one cloud file per problem (PLY, binary
little-endian float32). The new problem set names the same robot, starts and goals, and replaces
the sampled obstacles by one ``pointcloud`` obstacle; obstacles whose names start with a
``--keep`` prefix stay primitives (a known table, say). Each cloud's ``point_radius`` covers the
sampling gaps and the noise: :func:`covering_radius` (every surface point lies within
``spacing / sqrt(2)`` of a sample, and the noise moves a sample along the surface normal by
less than 3 sigma in 99.7 % of draws). ``apf3d bench NEW.json --verify-against
ORIGINAL.json`` then re-checks every success against the original primitives.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.exceptions import InvalidParameter, SceneError
from apf3d.geometry import surface
from apf3d.problems.sensors import quaternion_matrix, write_points

#: Folder of the cloud files, next to the new problem set.
CLOUD_DIR = "clouds"


def covering_radius(spacing: float, noise: float) -> float:
    """Point radius (m) of a cloud sampled every ``spacing`` m with Gaussian ``noise`` (m):
    ``spacing / sqrt(2) + 3 noise`` (the largest gap of a square cell's centre to its corners,
    and three sigmas of the noise across the surface). Not a hard bound (the noise is
    Gaussian): ``apf3d bench --verify-against`` checks the paths against the primitives."""
    return spacing / math.sqrt(2.0) + 3.0 * noise


def obstacle_points(obstacle: Mapping[str, Any], spacing: float, base: Path) -> np.ndarray:
    """World points on the surface of one problem-set/1 obstacle (a dict of its keys)."""
    kind = obstacle.get("type")
    if kind == "box":
        local = surface.box_surface(np.asarray(obstacle["half_extents"], dtype=float), spacing)
    elif kind == "sphere":
        local = surface.sphere_surface(float(obstacle["radius"]), spacing)
    elif kind == "cylinder":
        local = surface.cylinder_surface(float(obstacle["radius"]), float(obstacle["length"]),
                                         spacing)
    elif kind == "capsule":
        local = surface.capsule_surface(float(obstacle["radius"]), float(obstacle["length"]),
                                        spacing)
    elif kind == "mesh":
        local = _mesh_points(base / str(obstacle["file"]), obstacle.get("scale", [1, 1, 1]),
                             spacing)
    else:
        raise InvalidParameter(f"obstacle {obstacle.get('name')!r}: cannot sample type {kind!r}")
    rotation = quaternion_matrix(obstacle.get("quaternion_xyzw", [0.0, 0.0, 0.0, 1.0]))
    return surface.transform(local, rotation, np.asarray(obstacle["position"], dtype=float))


def _mesh_points(path: Path, scale: Sequence[float], spacing: float) -> np.ndarray:
    from apf3d.geometry.shapes import load_mesh

    mesh = load_mesh(str(path), tuple(float(s) for s in scale))
    tris = np.array([[mesh.tri_indices(i)[k] for k in range(3)] for i in range(mesh.num_tris)])
    return surface.mesh_surface(mesh.vertices(), tris, spacing)


def _kept(obstacle: Mapping[str, Any], keep: Sequence[str]) -> bool:
    return any(str(obstacle.get("name", "")).startswith(prefix) for prefix in keep)


def cloudify_problem(problem: Mapping[str, Any], spacing: float, noise: float,
                     rng: np.random.Generator, keep: Sequence[str], base: Path
                     ) -> tuple[dict[str, Any], np.ndarray]:
    """The problem with its sampled obstacles replaced, and the cloud (world frame, (N, 3))."""
    obstacles = list(problem.get("obstacles", []))
    sampled = [o for o in obstacles if not _kept(o, keep)]
    parts = [obstacle_points(o, spacing, base) for o in sampled]
    cloud = np.concatenate(parts) if parts else np.zeros((0, 3))
    if noise > 0 and len(cloud):
        cloud = cloud + rng.normal(0.0, noise, size=cloud.shape)
    out = dict(problem)
    out["obstacles"] = [dict(o) for o in obstacles if _kept(o, keep)]
    return out, cloud


def cloudify(problem_set: str | Path, out_dir: str | Path, spacing: float, noise: float = 0.0,
             keep: Sequence[str] = (), seed: int = 0) -> Path:
    """Write the cloud version of ``problem_set`` into ``out_dir``; returns the new set's path.

    Args:
        problem_set: a problem-set/1 JSON file.
        out_dir: folder of the new set (same file name) and its ``clouds/`` files.
        spacing: sample spacing (m) on every surface.
        noise: standard deviation (m) of the Gaussian noise added to every coordinate.
        keep: obstacles whose names start with one of these stay primitives.
        seed: noise seed; problem ``k`` draws from ``default_rng([seed, k])``.
    """
    src = Path(problem_set)
    if not (isinstance(noise, int | float) and math.isfinite(noise) and noise >= 0):
        raise InvalidParameter(f"noise must be a finite number >= 0 (m), got {noise!r}")
    try:
        data = json.loads(src.read_text())
    except (OSError, ValueError) as exc:
        raise SceneError(str(src), None, f"cannot read the problem set: {exc}") from exc
    if not isinstance(data, dict) or not isinstance(data.get("problems"), list):
        raise SceneError(str(src), "problems", "a problem-set/1 file needs a list of problems")
    out = Path(out_dir)
    (out / CLOUD_DIR).mkdir(parents=True, exist_ok=True)
    problems = []
    for k, problem in enumerate(data["problems"]):
        new, cloud = cloudify_problem(problem, spacing, noise, np.random.default_rng([seed, k]),
                                      keep, src.parent)
        if len(cloud):
            name = f"{CLOUD_DIR}/{problem.get('name', k)}.ply"
            write_points(out / name, cloud)
            new["obstacles"].append({"name": "cloud", "type": "pointcloud", "file": name,
                                     "point_radius": covering_radius(spacing, noise)})
        problems.append(new)
    result = dict(data, problems=problems,
                  source=f"{data.get('source', src.name)}; cloudify spacing {spacing} m, "
                         f"noise {noise} m, seed {seed}")
    path = out / src.name
    path.write_text(json.dumps(result, indent=1) + "\n")
    return path
