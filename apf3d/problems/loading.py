"""Scenes: obstacles, start and goal, read from TOML scene files or problem-set/1 JSON files.

Files are validated strictly: every error is a :class:`~apf3d.exceptions.SceneError` naming the
file, the key and the reason (unknown keys, wrong types or lengths, non-finite numbers,
non-positive sizes, zero quaternions, unknown robots or obstacle types, missing mesh files, start
or goal outside the joint limits, and a start or joint goal in collision:
:class:`~apf3d.exceptions.StartInCollision`, :class:`~apf3d.exceptions.GoalInCollision`). The
checks of the values are :mod:`apf3d.problems.checks`, which :func:`apf3d.plan` runs too.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.exceptions import Apf3dError, InvalidParameter, SceneError
from apf3d.geometry import meshes, shapes
from apf3d.geometry.obstacle import SELF_FILTER_MARGIN, SIZE_KEYS
from apf3d.geometry.obstacle import Obstacle as Obstacle  # its old home: apf3d.problems.scene
from apf3d.geometry.pointcloud import POINT_RADIUS
from apf3d.options import PlannerOptions
from apf3d.problems import sensors
from apf3d.problems.checks import (
    Problem,
    check_endpoints,
    configuration_problem,
    duplicate_name,
    goal_problem,
    obstacle_problem,
    quaternion_problem,
    scale_problem,
    type_problem,
    unit_quaternion,
)
from apf3d.problems.scene import Goal, Scene
from apf3d.robots.robot import EXAMPLE_ROBOTS, Robot

_OBSTACLE_KEYS = {"name", "type", "position", "quaternion_xyzw", "radius", "half_extents",
                  "length", "file", "scale", "color", "velocity", "angular_velocity",
                  "waypoints"}
_CLOUD_KEYS = {"name", "type", "file", "points", "position", "quaternion_xyzw", "point_radius",
               "color"}
_DEPTH_KEYS = {"name", "type", "file", "intrinsics", "position", "quaternion_xyzw", "max_range",
               "point_radius", "self_filter_margin", "stride", "color"}
_SCENE_KEYS = {"name", "robot", "start", "goal", "obstacles", "planner", "description"}
_ROBOT_KEYS = {"name", "urdf", "srdf", "package_dirs", "locked_joints", "end_effector"}
_GOAL_KEYS = {"q", "position", "orientation_xyzw"}


# ---------------------------------------------------------------------- public loaders
def load_scene(path: str | Path) -> Scene:
    """Read and validate a TOML scene file (one problem).

    Raises:
        SceneError: the file is missing, unreadable or invalid (names file, key, reason); a
            :class:`~apf3d.exceptions.StartInCollision` or
            :class:`~apf3d.exceptions.GoalInCollision` when the start or joint goal collides.
        InvalidParameter: ``path`` is not a path.
    """
    path = _as_path(path)
    data = _read_file(path, "toml")
    return scene_from_dict(data, file=path)


def load_problem_set(path: str | Path) -> list[Scene]:
    """Read and validate a problem-set/1 JSON file (see FORMAT.md): one Scene per problem.

    Raises:
        SceneError: the file or one of its problems is invalid. To keep the valid problems of a
            set with a few invalid ones (a benchmark), use :func:`load_problem_entry`.
    """
    _, problems = _problem_set_header(_as_path(path))
    return [load_problem_entry(path, i) for i in range(len(problems))]


def load_problem_entry(path: str | Path, index: int) -> Scene:
    """Problem ``index`` of a problem-set/1 file, or the scene of a TOML file (index 0)."""
    path = _as_path(path)
    if path.suffix.lower() != ".json":
        if index != 0:
            raise SceneError(str(path), None, f"a TOML scene has one problem, not {index + 1}")
        return load_scene(path)
    (robot, set_name), problems = _problem_set_header(path)
    if not 0 <= index < len(problems):
        raise SceneError(str(path), "problems", f"no problem {index} (has {len(problems)})")
    return _problem(_Ctx(path), robot, problems[index], f"problems[{index}]", set_name)


def _as_path(path: object) -> Path:
    """``path`` as a Path; InvalidParameter (not a bare TypeError) for anything else."""
    if not isinstance(path, str | os.PathLike):
        raise InvalidParameter(f"a scene file must be a path (str or os.PathLike), got {path!r}")
    return Path(path)


def _problem_set_header(path: Path) -> tuple[tuple[Robot, str], list[Any]]:
    stat = path.stat() if path.exists() else None
    return _cached_header(str(path), stat.st_mtime_ns if stat else 0)


@functools.lru_cache(maxsize=16)
def _cached_header(file: str, mtime_ns: int) -> tuple[tuple[Robot, str], list[Any]]:
    path = Path(file)
    data = _read_file(path, "json")
    ctx = _Ctx(path)
    ctx.keys(data, {"format", "robot", "source", "scene", "joint_names", "locked_joints",
                    "problems", "description"}, "")
    if data.get("format") != "problem-set/1":
        raise SceneError(file, "format", f"expected 'problem-set/1', got {data.get('format')!r}")
    robot_spec: dict[str, Any] = {"name": ctx.string(data, "robot", "")}
    if "locked_joints" in data:
        robot_spec["locked_joints"] = data["locked_joints"]
    robot = _robot(ctx, robot_spec, "robot")
    _check_joint_names(ctx, data, robot)
    problems = data.get("problems")
    if not isinstance(problems, list) or not problems:
        raise SceneError(file, "problems", "must be a non-empty list")
    return (robot, str(data.get("scene", path.stem))), problems


def load_any(path: str | Path) -> list[Scene]:
    """Load a TOML scene (one problem) or a problem-set/1 JSON file, by extension."""
    path = _as_path(path)
    if path.suffix.lower() == ".json":
        return load_problem_set(path)
    return [load_scene(path)]


def scene_from_dict(data: Mapping[str, Any], file: str | Path | None = None, *,
                    check_collisions: bool = True) -> Scene:
    """Validate a scene given as a dict with the TOML keys (see the README).

    Args:
        data: the scene's keys.
        file: the file it came from (error messages name it; relative mesh paths resolve
            against its folder).
        check_collisions: also check that the start and a joint goal are collision-free (a
            draft scene, whose start and goal are placeholders, may skip it).

    Raises:
        SceneError: an invalid value (names the file, the key and the reason);
            :class:`~apf3d.exceptions.StartInCollision` or
            :class:`~apf3d.exceptions.GoalInCollision` for a start or goal in collision.
    """
    ctx = _Ctx(Path(file) if file is not None else None)
    if not isinstance(data, Mapping):
        raise SceneError(ctx.name, None, "a scene must be a table/dict")
    ctx.keys(data, _SCENE_KEYS, "")
    name = ctx.string(data, "name", "")
    if "robot" not in data:
        raise SceneError(ctx.name, "robot", "missing (a robot name or a [robot] table)")
    robot = _robot(ctx, data["robot"], "robot")
    start = _configuration(ctx, robot, data.get("start"), "start")
    goal = _goal(ctx, robot, data.get("goal"))
    obstacles = _obstacles(ctx, data.get("obstacles", []), "obstacles", (robot, start))
    planner = _planner_table(ctx, data.get("planner", {}), "planner")
    scene = Scene(name=name, robot=robot, start=start, goal=goal, obstacles=obstacles,
                  planner=dict(planner), source=ctx.path, set_name=name)
    if check_collisions:
        check_endpoints(scene)
    return scene


# ---------------------------------------------------------------------- validation helpers
class _Ctx:
    """Where we are in a file, for error messages."""

    def __init__(self, path: Path | None) -> None:
        self.path = path

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<scene>"

    def error(self, key: str, reason: str) -> SceneError:
        return SceneError(self.name, key, reason)

    def keys(self, data: Mapping[str, Any], allowed: set[str], prefix: str) -> None:
        for key in data:
            if key not in allowed:
                raise self.error(_join(prefix, str(key)),
                                 f"unknown key; valid keys: {', '.join(sorted(allowed))}")

    def string(self, data: Mapping[str, Any], key: str, prefix: str) -> str:
        value = data.get(key)
        if not isinstance(value, str) or not value:
            raise self.error(_join(prefix, key), f"must be a non-empty string, got {value!r}")
        return value

    def number(self, value: Any, key: str, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"must be a number, got {value!r}")
        out = float(value)
        if not math.isfinite(out):
            raise self.error(key, f"must be finite, got {value!r}")
        if positive and out <= 0:
            raise self.error(key, f"must be positive, got {value!r}")
        return out

    def vector(self, value: Any, key: str, n: int, positive: bool = False) -> np.ndarray:
        if not isinstance(value, list | tuple):
            raise self.error(key, f"must be a list of {n} numbers, got {value!r}")
        if len(value) != n:
            raise self.error(key, f"must have {n} numbers, got {len(value)}")
        return np.array([self.number(v, f"{key}[{i}]", positive) for i, v in enumerate(value)])


def _join(prefix: str, key: str) -> str:
    """``prefix.key``, the key quoted the way TOML writes it unless it is a bare key."""
    key = _toml_key(key)
    return f"{prefix}.{key}" if prefix else key


_BARE_KEY_CHARS = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")
_TOML_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n",
                 "\f": "\\f", "\r": "\\r"}


def _toml_key(key: str) -> str:
    """``key`` as TOML writes it: bare (``radius``) or a basic string (``"a.b"``, ``"."``)."""
    if key and _BARE_KEY_CHARS.issuperset(key):
        return key
    chars = (_TOML_ESCAPES.get(c) or (f"\\u{ord(c):04X}" if ord(c) < 0x20 or ord(c) == 0x7F
                                      else c) for c in key)
    return '"' + "".join(chars) + '"'


def _read_file(path: Path, kind: str) -> dict[str, Any]:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise SceneError(str(path), None, f"cannot read file: {exc.strerror or exc}") from exc
    try:
        if kind == "toml":
            return tomllib.loads(raw.decode("utf-8"))
        data = json.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneError(str(path), None, f"not valid {kind.upper()}: {exc}") from exc
    if not isinstance(data, dict):
        raise SceneError(str(path), None, "the top level must be an object")
    return data


@functools.lru_cache(maxsize=32)
def _cached_robot(key: str) -> Robot:
    spec = json.loads(key)
    locked = spec.get("locked_joints")
    if "urdf" in spec:
        return Robot.from_urdf(spec["urdf"], srdf=spec.get("srdf"),
                               package_dirs=spec.get("package_dirs", []),
                               locked_joints=locked, end_effector=spec.get("end_effector"))
    return Robot.from_example(spec["name"], locked_joints=locked)


def robot_loads() -> int:
    """How many robot models this process has built (the robot cache's misses): a benchmark
    worker builds each robot once, however many problems it runs."""
    return _cached_robot.cache_info().misses


def _robot(ctx: _Ctx, spec: Any, key: str) -> Robot:
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, Mapping):
        raise ctx.error(key, f"must be a robot name or a table, got {spec!r}")
    ctx.keys(spec, _ROBOT_KEYS, key)
    spec = dict(spec)
    if "urdf" not in spec:
        name = spec.get("name")
        if name not in EXAMPLE_ROBOTS:
            raise ctx.error(_join(key, "name") if "name" in spec else key,
                            f"unknown robot {name!r}; valid names: {', '.join(EXAMPLE_ROBOTS)}"
                            " (or give urdf = ...)")
    else:
        for k in ("urdf", "srdf"):
            if k in spec:
                spec[k] = str(_resolve(ctx, spec[k], _join(key, k)))
        spec["package_dirs"] = [str(_resolve(ctx, d, _join(key, "package_dirs"), is_dir=True))
                                for d in spec.get("package_dirs", [])]
    locked = spec.get("locked_joints")
    if locked is not None:
        if not isinstance(locked, Mapping):
            raise ctx.error(_join(key, "locked_joints"), "must be a table joint name -> value")
        spec["locked_joints"] = {str(k): ctx.number(v, _join(_join(key, "locked_joints"), str(k)))
                                 for k, v in locked.items()}
    try:
        return _cached_robot(json.dumps(spec, sort_keys=True))
    except SceneError:
        raise
    except Apf3dError as exc:
        raise ctx.error(key, str(exc)) from exc


def _resolve(ctx: _Ctx, value: Any, key: str, is_dir: bool = False) -> Path:
    if not isinstance(value, str) or not value:
        raise ctx.error(key, f"must be a path string, got {value!r}")
    path = Path(value)
    if not path.is_absolute() and ctx.path is not None:
        path = ctx.path.parent / path
    if not (path.is_dir() if is_dir else path.is_file()):
        raise ctx.error(key, f"{'folder' if is_dir else 'file'} not found: {path}")
    return path.resolve()


def _check_joint_names(ctx: _Ctx, data: Mapping[str, Any], robot: Robot) -> None:
    names = data.get("joint_names")
    if names is not None and (not isinstance(names, list) or tuple(names) != robot.joint_names):
        raise ctx.error("joint_names", f"must be {list(robot.joint_names)}, got {names!r}")


def _check(ctx: _Ctx, problem: Problem | None, prefix: str = "") -> None:
    """Raise a problem found by :mod:`apf3d.problems.checks` as this file's SceneError."""
    if problem is not None:  # problem[0] is a key path already (start[3], scale[1])
        raise ctx.error(f"{prefix}.{problem[0]}" if prefix else problem[0], problem[1])


def _configuration(ctx: _Ctx, robot: Robot, value: Any, key: str) -> np.ndarray:
    q = _joint_values(ctx, robot, value, key)
    _check(ctx, configuration_problem(robot, q, key))
    return q


def _joint_values(ctx: _Ctx, robot: Robot, value: Any, key: str) -> np.ndarray:
    if value is None:
        raise ctx.error(key, f"missing ({robot.nq} joint values)")
    return ctx.vector(value, key, robot.nq)


def _goal(ctx: _Ctx, robot: Robot, value: Any) -> Goal:
    if not isinstance(value, Mapping):
        raise ctx.error("goal", "missing or not a table (goal.q or goal.position)")
    ctx.keys(value, _GOAL_KEYS, "goal")
    goal = Goal(
        q=_joint_values(ctx, robot, value["q"], "goal.q") if "q" in value else None,
        position=ctx.vector(value["position"], "goal.position", 3) if "position" in value
        else None,
        orientation_xyzw=ctx.vector(value["orientation_xyzw"], "goal.orientation_xyzw", 4)
        if "orientation_xyzw" in value else None)
    _check(ctx, goal_problem(robot, goal))
    if goal.orientation_xyzw is None:
        return goal
    return dataclasses.replace(goal, orientation_xyzw=unit_quaternion(goal.orientation_xyzw))


def _quaternion(ctx: _Ctx, value: Any, key: str) -> np.ndarray:
    quat = ctx.vector(value, key, 4)
    _check(ctx, quaternion_problem(quat, key))
    return unit_quaternion(quat)  # type: ignore[return-value]  # not None: checked


def _obstacles(ctx: _Ctx, value: Any, key: str, robot_at: tuple[Robot, np.ndarray]
               ) -> tuple[Obstacle, ...]:
    """The obstacles; ``robot_at`` (robot, start) is the depth self-filter's configuration."""
    if not isinstance(value, list):
        raise ctx.error(key, "must be a list of tables")
    out = tuple(_obstacle(ctx, item, f"{key}[{i}]", robot_at) for i, item in enumerate(value))
    dup = duplicate_name(out)
    if dup is not None:
        raise ctx.error(f"{key}[{dup[0]}].name", dup[1])
    return out


def _obstacle(ctx: _Ctx, item: Any, key: str, robot_at: tuple[Robot, np.ndarray]) -> Obstacle:
    if not isinstance(item, Mapping):
        raise ctx.error(key, f"must be a table, got {item!r}")
    if item.get("type") == "pointcloud":
        return _cloud_obstacle(ctx, item, key)
    if item.get("type") == "depth":
        return _depth_obstacle(ctx, item, key, robot_at)
    ctx.keys(item, _OBSTACLE_KEYS, key)
    name = ctx.string(item, "name", key)
    _check(ctx, type_problem(item.get("type")), key)
    kind = str(item["type"])
    _check_size_keys(ctx, item, key, kind)
    args: dict[str, Any] = {"name": name, "type": kind}
    args.update(_motion_args(ctx, item, key))
    if "position" in item or "waypoints" not in item:
        args["position"] = ctx.vector(item.get("position"), f"{key}.position", 3)
    if "quaternion_xyzw" in item:
        args["quaternion_xyzw"] = _quaternion(ctx, item["quaternion_xyzw"],
                                              f"{key}.quaternion_xyzw")
    for size_key in ("radius", "length"):
        if size_key in SIZE_KEYS[kind]:
            args[size_key] = ctx.number(item[size_key], f"{key}.{size_key}")
    if kind == "box":
        args["half_extents"] = ctx.vector(item["half_extents"], f"{key}.half_extents", 3)
    if kind == "mesh":
        args.update(_mesh_args(ctx, item, key))
    obstacle = Obstacle(**args)
    _check(ctx, obstacle_problem(obstacle), key)
    return obstacle


def _sensor_pose(ctx: _Ctx, item: Mapping[str, Any], key: str
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The sensor frame (position, unit quaternion xyzw) in the world; identity when absent."""
    position = ctx.vector(item["position"], f"{key}.position", 3) if "position" in item \
        else np.zeros(3)
    quat = _quaternion(ctx, item["quaternion_xyzw"], f"{key}.quaternion_xyzw") \
        if "quaternion_xyzw" in item else np.array([0.0, 0.0, 0.0, 1.0])
    return position, quat


def _point_radius(ctx: _Ctx, item: Mapping[str, Any], key: str) -> float:
    if "point_radius" not in item:
        return POINT_RADIUS
    radius = ctx.number(item["point_radius"], f"{key}.point_radius")
    if radius < 0:
        raise ctx.error(f"{key}.point_radius", f"must be >= 0 (m), got {radius!r}")
    return radius


def _sensor_file(ctx: _Ctx, item: Mapping[str, Any], key: str, read: Any) -> tuple[Path, Any]:
    """(absolute path, ``read(path)``) of a sensor file; its SceneError as this file's, at
    ``key.file``."""
    path = _resolve(ctx, item["file"], f"{key}.file")
    try:
        return path, read(path)
    except SceneError as exc:
        part = f"{exc.key}: " if exc.key else ""
        raise ctx.error(f"{key}.file", f"{path}: {part}{exc.reason}") from exc


def _cloud_obstacle(ctx: _Ctx, item: Mapping[str, Any], key: str) -> Obstacle:
    """A ``pointcloud``: ``file`` (PLY/PCD/NPY, relative to this file) or inline ``points``,
    in the sensor frame ``position``/``quaternion_xyzw``; its points stored in the world."""
    ctx.keys(item, _CLOUD_KEYS, key)
    name = ctx.string(item, "name", key)
    if ("file" in item) == ("points" in item):
        raise ctx.error(key, "a pointcloud needs exactly one of file and points")
    position, quat = _sensor_pose(ctx, item, key)
    radius = _point_radius(ctx, item, key)
    source: dict[str, Any] | None = None
    if "file" in item:
        path, local = _sensor_file(ctx, item, key, sensors.read_points)
        source = {"file": str(path), "position": position.tolist(),
                  "quaternion_xyzw": quat.tolist()}
    else:
        local = _inline_points(ctx, item["points"], f"{key}.points")
    obstacle = Obstacle.point_cloud(local, name=name, point_radius=radius, position=position,
                                    quaternion_xyzw=quat)
    obstacle = dataclasses.replace(obstacle, source=source)
    _check(ctx, obstacle_problem(obstacle), key)
    return obstacle


def _inline_points(ctx: _Ctx, value: Any, key: str) -> np.ndarray:
    if not isinstance(value, list) or not value:
        raise ctx.error(key, "must be a non-empty list of [x, y, z] (the cloud is empty)")
    if len(value) > sensors.MAX_POINTS:
        raise ctx.error(key, f"{len(value)} points; the limit is {sensors.MAX_POINTS}")
    return np.array([ctx.vector(p, f"{key}[{i}]", 3) for i, p in enumerate(value)])


def _depth_obstacle(ctx: _Ctx, item: Mapping[str, Any], key: str,
                    robot_at: tuple[Robot, np.ndarray]) -> Obstacle:
    """A ``depth`` image (16-bit PNG in mm or NPY in m) turned into a ``pointcloud``: the ROS
    optical frame at ``position``/``quaternion_xyzw``, ``intrinsics = [fx, fy, cx, cy]``,
    pixels beyond ``max_range`` dropped, the points on the robot at the start removed (each
    link's bounding capsule plus ``self_filter_margin``, default
    :data:`~apf3d.geometry.obstacle.SELF_FILTER_MARGIN`)."""
    ctx.keys(item, _DEPTH_KEYS, key)
    name = ctx.string(item, "name", key)
    for required in ("file", "intrinsics"):
        if required not in item:
            raise ctx.error(f"{key}.{required}", "missing (required for a depth image)")
    intrinsics = ctx.vector(item["intrinsics"], f"{key}.intrinsics", 4)
    for i in (0, 1):
        if intrinsics[i] <= 0:
            raise ctx.error(f"{key}.intrinsics[{i}]", f"focal length must be > 0 (pixels), got "
                            f"{intrinsics[i]!r}")
    position, quat = _sensor_pose(ctx, item, key)
    max_range = ctx.number(item["max_range"], f"{key}.max_range", positive=True) \
        if "max_range" in item else math.inf
    margin = ctx.number(item.get("self_filter_margin", SELF_FILTER_MARGIN),
                        f"{key}.self_filter_margin")
    if margin < 0:
        raise ctx.error(f"{key}.self_filter_margin", f"must be >= 0 (m), got {margin!r}")
    stride = item.get("stride", 1)
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise ctx.error(f"{key}.stride", f"must be an integer >= 1, got {stride!r}")
    radius = _point_radius(ctx, item, key)
    path, depth = _sensor_file(ctx, item, key, sensors.read_depth)
    robot, start = robot_at
    try:
        obstacle = Obstacle.depth_image(depth, intrinsics, (position, quat), max_range,
                                        robot=robot, q=start, margin=margin, name=name,
                                        point_radius=radius, stride=stride)
    except InvalidParameter as exc:
        raise ctx.error(f"{key}.file", f"{path}: {exc}") from exc
    source = {"type": "depth", "file": str(path), "intrinsics": intrinsics.tolist(),
              "position": position.tolist(), "quaternion_xyzw": quat.tolist(),
              "self_filter_margin": margin, "stride": stride,
              **({"max_range": max_range} if math.isfinite(max_range) else {})}
    obstacle = dataclasses.replace(obstacle, source=source)
    _check(ctx, obstacle_problem(obstacle), key)
    return obstacle


def _check_size_keys(ctx: _Ctx, item: Mapping[str, Any], key: str, kind: str) -> None:
    """The size keys of ``kind`` are given, and no other."""
    for size_key in SIZE_KEYS[kind]:
        if size_key not in item:
            raise ctx.error(f"{key}.{size_key}", f"missing (required for a {kind})")
    extra = {"radius", "half_extents", "length", "file", "scale"} - set(SIZE_KEYS[kind])
    if kind == "mesh":
        extra.discard("scale")
    for k in extra & set(item):
        raise ctx.error(f"{key}.{k}", f"not a key of a {kind}")


def _motion_args(ctx: _Ctx, item: Mapping[str, Any], key: str) -> dict[str, Any]:
    """velocity / angular_velocity (constant), or waypoints [[t, x, y, z], ...]."""
    out: dict[str, Any] = {}
    for k in ("velocity", "angular_velocity"):
        if k in item:
            out[k] = ctx.vector(item[k], f"{key}.{k}", 3)
    if "waypoints" in item:
        if out:
            raise ctx.error(f"{key}.waypoints", "give waypoints or velocities, not both")
        wps = item["waypoints"]
        if not isinstance(wps, list) or len(wps) < 2:
            raise ctx.error(f"{key}.waypoints", "must be a list of at least 2 [t, x, y, z]")
        arr = np.array([ctx.vector(w, f"{key}.waypoints[{i}]", 4) for i, w in enumerate(wps)])
        if np.any(np.diff(arr[:, 0]) <= 0):
            raise ctx.error(f"{key}.waypoints", "times must be strictly increasing")
        out["waypoints"] = arr
        out["position"] = arr[0, 1:].copy()
    return out


def _mesh_args(ctx: _Ctx, item: Mapping[str, Any], key: str) -> dict[str, Any]:
    """The mesh file and scale, checked so that neither assimp nor qhull sees a file they hang
    or crash on (see :mod:`apf3d.geometry.meshes`): header counts that fit in the file, a sane
    scale, finite vertices within reach that span a surface (flat meshes are fine: their hull
    is thickened)."""
    path = _resolve(ctx, item["file"], f"{key}.file")
    scale = ctx.vector(item.get("scale", [1.0, 1.0, 1.0]), f"{key}.scale", 3)
    _check(ctx, scale_problem(scale), key)
    try:
        meshes.check_mesh_file(path)
        mesh = shapes.load_mesh(path, scale)
    except InvalidParameter as exc:
        raise ctx.error(f"{key}.file", f"cannot read mesh {path}: {exc}") from exc
    except OSError as exc:
        raise ctx.error(f"{key}.file", f"cannot read mesh {path}: {exc.strerror or exc}"
                        ) from exc
    except Exception as exc:  # coal raises bare RuntimeError/ValueError on bad files
        raise ctx.error(f"{key}.file", f"cannot read mesh {path}: {exc}") from exc
    if mesh.num_tris == 0:
        raise ctx.error(f"{key}.file", f"mesh {path} has no triangles")
    vertices = np.asarray(mesh.vertices(), dtype=float).reshape(-1, 3)
    try:
        meshes.check_vertices(vertices)
    except InvalidParameter as exc:
        raise ctx.error(f"{key}.file", f"mesh {path}: {exc}") from exc
    extents, _ = meshes.principal_extents(vertices)
    if extents[1] < meshes.min_thickness(extents):
        raise ctx.error(f"{key}.file", f"mesh {path} has no surface: its vertices (scaled) are "
                        f"collinear or coincide (extents {extents[0]:.3g}, {extents[1]:.3g} m)")
    return {"file": path, "scale": scale}


def _problem(ctx: _Ctx, robot: Robot, item: Any, key: str, set_name: str) -> Scene:
    if not isinstance(item, Mapping):
        raise ctx.error(key, "must be an object")
    ctx.keys(item, {"name", "start", "goal", "obstacles", "planner"}, key)
    name = ctx.string(item, "name", key)
    start = _configuration(ctx, robot, item.get("start"), f"{key}.start")
    goal = Goal(q=_configuration(ctx, robot, item.get("goal"), f"{key}.goal"))
    obstacles = _obstacles(ctx, item.get("obstacles", []), f"{key}.obstacles", (robot, start))
    planner = _planner_table(ctx, item.get("planner", {}), f"{key}.planner")
    scene = Scene(name=name, robot=robot, start=start, goal=goal, obstacles=obstacles,
                  planner=planner, source=ctx.path, set_name=set_name)
    check_endpoints(scene, f"{key}.start", f"{key}.goal")
    return scene


def _planner_table(ctx: _Ctx, value: Any, key: str) -> dict[str, Any]:
    """The [planner] overrides, checked against PlannerOptions now (file, key, reason)."""
    if not isinstance(value, Mapping):
        raise ctx.error(key, f"must be a table of planner options, got {value!r}")
    try:
        PlannerOptions.from_mapping(value)
    except Apf3dError as exc:
        bad = next((k for k in value if k not in PlannerOptions.__dataclass_fields__), None)
        raise ctx.error(_join(key, str(bad)) if bad else key, str(exc)) from exc
    return dict(value)


def problem_names(scenes: Sequence[Scene]) -> list[str]:
    """Names of the problems, in order."""
    return [s.name for s in scenes]
