"""Depth images with a known truth: render a scene's primitives (and the robot) as a depth camera
would see them, so a shipped ``type = "depth"`` scene can be checked against what it shows.

The camera is the scene's ``depth`` obstacle (intrinsics, the ROS optical frame's ``position``
and ``quaternion_xyzw``, ``max_range``, ``file``); the truth is a scene file (TOML or
problem-set/1) holding the primitive obstacles (boxes, spheres, cylinders) that the image
shows. The robot is drawn too, at the scene's start, as its links' bounding capsules (cylinders
and end spheres), so the image contains the arm and the loader's self-filter has to remove it.

Regenerate the shipped image::

    python -m apf3d.tools.depth_scene scenes/panda_depth.toml tests/data/panda_depth_truth.toml
"""

from __future__ import annotations

import argparse
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.exceptions import InvalidParameter
from apf3d.geometry.camera import quaternion_matrix
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.raycast import Shape, render_depth
from apf3d.problems.loading import load_any
from apf3d.problems.sensors import write_depth_png
from apf3d.robots.robot import Robot

#: Image size (pixels) of the shipped depth scene: a 320 x 240 depth camera.
WIDTH, HEIGHT = 320, 240


def look_at(eye: Sequence[float], target: Sequence[float],
            up: Sequence[float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Rotation (world from optical frame) of a camera at ``eye`` looking at ``target``.

    The optical frame of ROS: z forward (towards ``target``), x right, y down (``-up`` as far as
    it is perpendicular to z).

    Raises:
        InvalidParameter: ``eye == target``, or the view direction is parallel to ``up``.
    """
    z = np.asarray(target, dtype=float) - np.asarray(eye, dtype=float)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(z) < 1e-9 or np.linalg.norm(x) < 1e-9 * np.linalg.norm(z):
        raise InvalidParameter("look_at needs a view direction not parallel to up")
    z /= np.linalg.norm(z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def capsule_shapes(a: np.ndarray, b: np.ndarray, radii: np.ndarray) -> list[Shape]:
    """Capsules (ends ``a``, ``b`` (K, 3), radii (K,)) as cylinders and end spheres."""
    out: list[Shape] = []
    for ak, bk, rk in zip(a, b, radii, strict=True):
        out += [("sphere", np.eye(3), ak, [rk]), ("sphere", np.eye(3), bk, [rk])]
        u = bk - ak
        length = float(np.linalg.norm(u))
        if length > 1e-9:
            z = u / length
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            out.append(("cylinder", np.column_stack([x, np.cross(z, x), z]), 0.5 * (ak + bk),
                        [rk, length]))
    return out


def obstacle_shapes(obstacles: Sequence[Obstacle]) -> list[Shape]:
    """Boxes, spheres and cylinders as :func:`~apf3d.geometry.raycast.render_depth` shapes.

    Raises:
        InvalidParameter: another obstacle type (the ray caster hits only these three).
    """
    out: list[Shape] = []
    for obs in obstacles:
        pose = obs.placement
        sizes = {"box": list(obs.half_extents), "sphere": [obs.radius],
                 "cylinder": [obs.radius, obs.length]}.get(obs.type)
        if sizes is None:
            raise InvalidParameter(f"obstacle {obs.name!r}: cannot render a {obs.type}")
        out.append((obs.type, pose.rotation, pose.translation, sizes))
    return out


def render_scene_depth(obstacles: Sequence[Obstacle], camera: Mapping[str, Any],
                       robot: Robot | None = None, q: np.ndarray | None = None,
                       width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """Depth image (m, 0 = no reading) of ``obstacles`` and the robot at ``q``.

    Args:
        obstacles: boxes, spheres and cylinders (the truth).
        camera: the keys of a ``depth`` obstacle: ``intrinsics``, ``position``,
            ``quaternion_xyzw`` (the optical frame in the world), optional ``max_range``.
        robot, q: the arm drawn as its links' bounding capsules at ``q`` (None: no arm).
        width, height: image size (pixels).
    """
    shapes = obstacle_shapes(obstacles)
    if robot is not None:
        if q is None:
            raise InvalidParameter("drawing the robot needs q")
        shapes += capsule_shapes(*robot.link_capsules(q))
    rotation = quaternion_matrix(camera.get("quaternion_xyzw", [0.0, 0.0, 0.0, 1.0]))
    return render_depth(shapes, width, height, camera["intrinsics"], rotation,
                        np.asarray(camera.get("position", [0.0, 0.0, 0.0]), dtype=float),
                        float(camera.get("max_range", np.inf)))


def depth_item(scene_file: Path) -> dict[str, Any]:
    """The single ``type = "depth"`` obstacle table of a TOML scene, read without loading it.

    Raises:
        InvalidParameter: none or several depth obstacles.
    """
    data = tomllib.loads(scene_file.read_text())
    items = [o for o in data.get("obstacles", []) if o.get("type") == "depth"]
    if len(items) != 1:
        raise InvalidParameter(f"{scene_file}: needs exactly one depth obstacle, has "
                               f"{len(items)}")
    return dict(items[0])


def write_scene_depth(scene_file: Path, truth_file: Path) -> Path:
    """Render the truth of ``truth_file`` (and its robot at its start) through the camera of
    ``scene_file``'s depth obstacle into that obstacle's ``file`` (16-bit PNG, mm)."""
    camera = depth_item(scene_file)
    (truth,) = load_any(truth_file)
    depth = render_scene_depth(truth.obstacles, camera, truth.robot, truth.start)
    out = scene_file.parent / camera["file"]
    write_depth_png(out, depth)
    return out


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m apf3d.tools.depth_scene SCENE.toml TRUTH``: (re)write the scene's image."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("scene", type=Path, help="a TOML scene with one depth obstacle")
    parser.add_argument("truth", type=Path, help="a scene file with the true primitives")
    args = parser.parse_args(argv)
    out = write_scene_depth(args.scene, args.truth)
    print(f"wrote {out} ({out.stat().st_size / 1e3:.1f} kB)")


if __name__ == "__main__":  # pragma: no cover - a maintenance command
    main()
