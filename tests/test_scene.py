"""Tests of apf3d.problems.scene: TOML scenes, scene_from_dict and problem-set/1 JSON files.

Every error path of the strict validation must raise SceneError naming the file, the key and
the reason. Robots come from apf3d.problems.scene's internal cache, so each is loaded once per
session.
"""

from __future__ import annotations

import copy
import json
import math
import os
import re
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pytest

from apf3d.exceptions import Apf3dError, SceneError
from apf3d.geometry.obstacle import OBSTACLE_TYPES
from apf3d.problems.loading import (
    load_any,
    load_problem_entry,
    load_problem_set,
    load_scene,
    problem_names,
    scene_from_dict,
)

START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
GOAL = [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785]
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
FINGERS = {"panda_finger_joint1": 0.065, "panda_finger_joint2": 0.065}


# ------------------------------------------------------------------------------------ helpers
def toml_value(value: Any) -> str:
    """A TOML literal for the small subset the tests need (nan and inf included)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        items = (f"{json.dumps(k)} = {toml_value(v)}" for k, v in value.items())
        return "{ " + ", ".join(items) + " }"
    raise TypeError(value)


def to_toml(data: dict[str, Any]) -> str:
    """Scalars and lists first, then tables, then arrays of tables."""
    lines: list[str] = []
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    arrays = {k: v for k, v in data.items()
              if isinstance(v, list) and v and all(isinstance(i, dict) for i in v)}
    for key, value in data.items():
        if key not in tables and key not in arrays:
            lines.append(f"{json.dumps(key)} = {toml_value(value)}")
    for key, table in tables.items():
        lines.append(f"\n[{json.dumps(key)}]")
        lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in table.items()]
    for key, items in arrays.items():
        for item in items:
            lines.append(f"\n[[{json.dumps(key)}]]")
            lines += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in item.items()]
    return "\n".join(lines) + "\n"


# 8 corners of the unit cube [-1, 1]^3 (index bits: x, y, z) and its 12 triangles.
CORNERS = [[(1 if i & 1 else -1), (1 if i & 2 else -1), (1 if i & 4 else -1)] for i in range(8)]
QUADS = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
TRIANGLES = [t for a, b, c, d in QUADS for t in ((a, b, c), (a, c, d))]


def write_stl_cube(path: Path) -> Path:
    """An ASCII STL cube of half side 1."""
    out = ["solid cube"]
    for tri in TRIANGLES:
        out += ["  facet normal 0 0 0", "    outer loop"]
        out += ["      vertex {} {} {}".format(*CORNERS[i]) for i in tri]
        out += ["    endloop", "  endfacet"]
    out.append("endsolid cube")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")
    return path


def write_obj_cube(path: Path) -> Path:
    """A Wavefront OBJ cube of half side 1."""
    out = ["v {} {} {}".format(*c) for c in CORNERS]
    out += ["f {} {} {}".format(*(i + 1 for i in tri)) for tri in TRIANGLES]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(out) + "\n")
    return path


def base_scene() -> dict[str, Any]:
    """A valid Panda scene as a dict with the TOML keys."""
    return {
        "name": "demo",
        "robot": "panda",
        "start": list(START),
        "goal": {"q": list(GOAL)},
        "obstacles": [
            {"name": "table", "type": "box", "position": [0.6, 0.0, 0.1],
             "half_extents": [0.3, 0.6, 0.1]},
            {"name": "ball", "type": "sphere", "position": [0.45, 0.25, 0.32], "radius": 0.08},
            {"name": "pole", "type": "cylinder", "position": [-0.5, 0.5, 0.5], "radius": 0.05,
             "length": 1.0},
            {"name": "bar", "type": "capsule", "position": [-0.5, -0.5, 0.5], "radius": 0.04,
             "length": 0.5, "quaternion_xyzw": [0.7071068, 0.0, 0.0, 0.7071068]},
            {"name": "cube", "type": "mesh", "file": "meshes/cube.stl",
             "position": [-0.6, 0.0, 0.3], "scale": [0.05, 0.05, 0.05]},
        ],
    }


@pytest.fixture
def scene_dir(tmp_path: Path) -> Path:
    """tmp_path with a cube mesh in meshes/ and two files that are not meshes."""
    write_stl_cube(tmp_path / "meshes" / "cube.stl")
    write_obj_cube(tmp_path / "meshes" / "cube.obj")
    (tmp_path / "meshes" / "random.stl").write_bytes(np.random.default_rng(0).bytes(2001))
    (tmp_path / "meshes" / "text.stl").write_text("this is not a mesh\n")
    (tmp_path / "meshes" / "empty.obj").write_text("")
    (tmp_path / "meshes" / "bad_index.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    (tmp_path / "meshes" / "points.xyz").write_text("1 2 3\n")
    return tmp_path


def write_scene(directory: Path, data: dict[str, Any] | str, name: str = "scene.toml") -> Path:
    path = directory / name
    path.write_text(data if isinstance(data, str) else to_toml(data))
    return path


# ------------------------------------------------------------------------------ valid scenes
def test_valid_toml_scene_with_every_obstacle_type(scene_dir: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    data = base_scene()
    data["description"] = "every obstacle type"
    data["obstacles"][0]["quaternion_xyzw"] = [0.0, 0.0, 1.0, 1.0]  # normalised on load
    data["obstacles"][0]["position"] = [0.9, 0.0, 0.1]  # turned, the table would hit the base
    data["planner"] = {"max_iterations": 500, "repulsive_gain": 0.001}
    path = write_scene(scene_dir, data)
    monkeypatch.chdir(scene_dir.parent)  # the mesh is relative to the scene file, not the cwd

    scene = load_scene(path)

    assert scene.name == "demo" and scene.set_name == "demo"
    assert scene.source == path
    assert scene.robot.name == "panda" and scene.robot.nq == 7
    np.testing.assert_array_equal(scene.start, START)
    assert scene.goal.is_joint_goal
    np.testing.assert_array_equal(scene.goal.q, GOAL)
    assert scene.goal.position is None and scene.goal.orientation_xyzw is None
    assert scene.planner == {"max_iterations": 500, "repulsive_gain": 0.001}
    assert problem_names([scene]) == ["demo"]

    table, ball, pole, bar, cube = scene.obstacles
    assert [o.type for o in scene.obstacles] == ["box", "sphere", "cylinder", "capsule", "mesh"]
    assert set(OBSTACLE_TYPES) - {"pointcloud"} == {o.type for o in scene.obstacles}
    np.testing.assert_allclose(table.quaternion_xyzw, [0, 0, math.sqrt(0.5), math.sqrt(0.5)])
    np.testing.assert_array_equal(table.half_extents, [0.3, 0.6, 0.1])
    np.testing.assert_array_equal(ball.position, [0.45, 0.25, 0.32])
    assert ball.radius == 0.08
    np.testing.assert_array_equal(ball.quaternion_xyzw, [0, 0, 0, 1])  # default orientation
    assert (pole.radius, pole.length) == (0.05, 1.0)
    assert (bar.radius, bar.length) == (0.04, 0.5)
    assert cube.file == (scene_dir / "meshes" / "cube.stl").resolve()
    assert cube.file.is_absolute()
    np.testing.assert_array_equal(cube.scale, [0.05, 0.05, 0.05])

    assert isinstance(table.geometry(), coal.Box)
    np.testing.assert_allclose(table.geometry().halfSide, [0.3, 0.6, 0.1])
    assert isinstance(ball.geometry(), coal.Sphere)
    assert isinstance(pole.geometry(), coal.Cylinder)
    assert isinstance(bar.geometry(), coal.Capsule)
    mesh = cube.geometry()
    assert isinstance(mesh, coal.BVHModelBase) and mesh.num_tris == 12
    np.testing.assert_allclose(np.abs(np.asarray(mesh.vertices())), 0.05)  # scaled
    assert cube.convex_geometry() is not None
    np.testing.assert_allclose(bar.placement.rotation @ [0, 0, 1], [0, -1, 0], atol=1e-6)

    assert table.to_dict()["half_extents"] == [0.3, 0.6, 0.1]
    assert cube.to_dict()["file"] == str(cube.file)


def test_obj_mesh_and_robot_table_form(scene_dir: Path) -> None:
    data = base_scene()
    data["robot"] = {"name": "panda", "locked_joints": dict(FINGERS)}
    data["obstacles"] = [{"name": "cube", "type": "mesh", "file": "meshes/cube.obj",
                          "position": [-0.6, 0.0, 0.3]}]
    scene = load_scene(write_scene(scene_dir, data))
    assert scene.robot.name == "panda"
    assert scene.robot.joint_names == tuple(JOINTS)  # the fingers are locked, not planned
    (cube,) = scene.obstacles
    assert cube.geometry().num_tris == 12
    np.testing.assert_array_equal(cube.scale, [1, 1, 1])


def test_robot_name_string_form_for_the_planar_arm() -> None:
    scene = scene_from_dict({"name": "planar", "robot": "planar3", "start": [0.0, 0.1, 0.2],
                             "goal": {"position": [1.0, 1.0, 0.0]}})
    assert scene.robot.name == "planar3" and scene.robot.nq == 3
    assert scene.obstacles == ()
    assert scene.source is None


def test_position_goal_with_orientation(tmp_path: Path) -> None:
    data = base_scene()
    data["obstacles"] = data["obstacles"][:2]
    data["goal"] = {"position": [0.4, 0.1, 0.5], "orientation_xyzw": [0.0, 2.0, 0.0, 0.0]}
    scene = load_scene(write_scene(tmp_path, data))
    assert not scene.goal.is_joint_goal and scene.goal.q is None
    np.testing.assert_array_equal(scene.goal.position, [0.4, 0.1, 0.5])
    np.testing.assert_array_equal(scene.goal.orientation_xyzw, [0, 1, 0, 0])  # normalised


def test_repository_scenes_all_load() -> None:
    scenes = sorted((Path(__file__).resolve().parent.parent / "scenes").glob("panda_*.toml"))
    assert scenes
    for path in scenes:
        (scene,) = load_any(path)
        assert scene.name == path.stem and scene.robot.name == "panda"


def test_scene_from_dict_errors_name_the_given_file_or_scene() -> None:
    data = base_scene()
    data["obstacles"] = data["obstacles"][:2]
    data["obstacle"] = []
    with pytest.raises(SceneError, match=r"^/some/where\.toml: obstacle: unknown key") as info:
        scene_from_dict(data, file="/some/where.toml")
    assert info.value.file == "/some/where.toml" and info.value.key == "obstacle"
    with pytest.raises(SceneError, match=r"^<scene>: obstacle: unknown key"):
        scene_from_dict(data)
    with pytest.raises(SceneError, match=r"^<scene>: a scene must be a table/dict"):
        scene_from_dict([1, 2])  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ error paths
Mutation = Callable[[dict[str, Any]], Any]


def obstacle(i: int, **changes: Any) -> Mutation:
    def change(d: dict[str, Any]) -> None:
        for key, value in changes.items():
            if value is None:
                d["obstacles"][i].pop(key)
            else:
                d["obstacles"][i][key] = value
    return change


def setitem(*keys: Any, value: Any) -> Mutation:
    def change(d: dict[str, Any]) -> None:
        target = d
        for k in keys[:-1]:
            target = target[k]
        if value is None:
            target.pop(keys[-1])
        else:
            target[keys[-1]] = value
    return change


def add_obstacle(**item: Any) -> Mutation:
    return lambda d: d["obstacles"].append(item)


def short_start(d: dict[str, Any]) -> None:
    d["start"] = d["start"][:6]


# (id, mutation, key, reason regex)
ERRORS: list[tuple[str, Mutation, str, str]] = [
    ("typo-top-level-key", setitem("obstacle", value=[]), "obstacle",
     r"unknown key; valid keys: .*\bgoal\b.*\bobstacles\b.*\brobot\b.*\bstart\b"),
    ("unknown-obstacle-key", obstacle(1, colour=[1, 0, 0]), r"obstacles\[1\]\.colour",
     r"unknown key; valid keys: .*\bcolor\b.*\bhalf_extents\b.*\bquaternion_xyzw\b.*\btype\b"),
    ("unknown-goal-key", setitem("goal", "tolerance", value=0.1), r"goal\.tolerance",
     r"unknown key; valid keys: .*\borientation_xyzw, position, q\b"),
    ("unknown-robot-key", setitem("robot", value={"name": "panda", "model": "x"}),
     r"robot\.model", r"unknown key; valid keys: .*\blocked_joints\b.*\bname\b"),
    ("string-for-number", obstacle(1, radius="0.08"), r"obstacles\[1\]\.radius",
     r"must be a number, got '0\.08'"),
    ("string-in-vector", setitem("start", 2, value="0"), r"start\[2\]",
     r"must be a number, got '0'"),
    ("bool-for-number", obstacle(0, position=[True, 0.0, 0.1]), r"obstacles\[0\]\.position\[0\]",
     "must be a number, got True"),
    ("string-for-vector", setitem("start", value="zeros"), "start",
     r"must be a list of 7 numbers, got 'zeros'"),
    ("short-position", obstacle(0, position=[0.6, 0.0]), r"obstacles\[0\]\.position",
     "must have 3 numbers, got 2"),
    ("long-half-extents", obstacle(0, half_extents=[0.1, 0.1, 0.1, 0.1]),
     r"obstacles\[0\]\.half_extents", "must have 3 numbers, got 4"),
    ("short-start", short_start, "start", "must have 7 numbers, got 6"),
    ("short-goal", setitem("goal", "q", value=GOAL[:3]), r"goal\.q", "must have 7 numbers, got 3"),
    ("short-quaternion", obstacle(0, quaternion_xyzw=[0, 0, 1]), r"obstacles\[0\]\.quaternion_xyzw",
     "must have 4 numbers, got 3"),
    ("nan-position", obstacle(0, position=[0.6, math.nan, 0.1]), r"obstacles\[0\]\.position\[1\]",
     "must be finite, got nan"),
    ("inf-radius", obstacle(1, radius=math.inf), r"obstacles\[1\]\.radius",
     "must be finite, got inf"),
    ("minus-inf-start", setitem("start", 1, value=-math.inf), r"start\[1\]",
     "must be finite, got -inf"),
    ("nan-goal", setitem("goal", "q", 6, value=math.nan), r"goal\.q\[6\]",
     "must be finite, got nan"),
    ("zero-radius", obstacle(1, radius=0.0), r"obstacles\[1\]\.radius",
     r"must be positive, got 0\.0"),
    ("negative-length", obstacle(2, length=-1.0), r"obstacles\[2\]\.length",
     r"must be positive, got -1\.0"),
    ("zero-half-extent", obstacle(0, half_extents=[0.3, 0.0, 0.1]),
     r"obstacles\[0\]\.half_extents\[1\]", r"must be positive, got 0\.0"),
    ("negative-mesh-scale", obstacle(4, scale=[1.0, -1.0, 1.0]), r"obstacles\[4\]\.scale\[1\]",
     r"must be positive, got -1\.0"),
    ("zero-quaternion", obstacle(3, quaternion_xyzw=[0.0, 0.0, 0.0, 0.0]),
     r"obstacles\[3\]\.quaternion_xyzw", "zero quaternion"),
    ("zero-goal-orientation",
     setitem("goal", value={"position": [0.4, 0.0, 0.5], "orientation_xyzw": [0, 0, 0, 0]}),
     r"goal\.orientation_xyzw", "zero quaternion"),
    ("unknown-robot", setitem("robot", value="kuka"), r"robot\.name",
     r"unknown robot 'kuka'; valid names: panda, ur3, ur5, ur10, xarm7, z1, kinova, so100, so101, "
     r"baxter, tiago, planar3"),
    ("unknown-robot-table", setitem("robot", value={"name": "iiwa"}), r"robot\.name",
     r"unknown robot 'iiwa'; valid names: panda, ur3, ur5, ur10, xarm7, z1, kinova, so100, so101, "
     r"baxter, tiago, planar3"),
    ("robot-not-a-name", setitem("robot", value=["panda"]), "robot",
     r"must be a robot name or a table, got \['panda'\]"),
    ("missing-robot", setitem("robot", value=None), "robot",
     r"missing \(a robot name or a \[robot\] table\)"),
    ("unknown-locked-joint",
     setitem("robot", value={"name": "panda", "locked_joints": {"nope": 0.0}}), "robot",
     "locked joint 'nope' not in the model"),
    ("locked-joints-not-a-table",
     setitem("robot", value={"name": "panda", "locked_joints": [0.0]}), r"robot\.locked_joints",
     "must be a table joint name -> value"),
    ("unknown-obstacle-type", obstacle(0, type="cone"), r"obstacles\[0\]\.type",
     r"unknown obstacle type 'cone'; valid types: sphere, box, cylinder, capsule, mesh"),
    ("missing-type", obstacle(0, type=None), r"obstacles\[0\]\.type",
     "unknown obstacle type None"),
    ("missing-box-size", obstacle(0, half_extents=None), r"obstacles\[0\]\.half_extents",
     r"missing \(required for a box\)"),
    ("missing-cylinder-length", obstacle(2, length=None), r"obstacles\[2\]\.length",
     r"missing \(required for a cylinder\)"),
    ("missing-sphere-radius", obstacle(1, radius=None), r"obstacles\[1\]\.radius",
     r"missing \(required for a sphere\)"),
    ("missing-mesh-file", obstacle(4, file=None), r"obstacles\[4\]\.file",
     r"missing \(required for a mesh\)"),
    ("radius-on-a-box", obstacle(0, radius=0.1), r"obstacles\[0\]\.radius", "not a key of a box"),
    ("half-extents-on-a-sphere", obstacle(1, half_extents=[0.1, 0.1, 0.1]),
     r"obstacles\[1\]\.half_extents", "not a key of a sphere"),
    ("scale-on-a-capsule", obstacle(3, scale=[1, 1, 1]), r"obstacles\[3\]\.scale",
     "not a key of a capsule"),
    ("missing-position", obstacle(1, position=None), r"obstacles\[1\]\.position",
     "must be a list of 3 numbers, got None"),
    ("missing-obstacle-name", obstacle(1, name=None), r"obstacles\[1\]\.name",
     "must be a non-empty string, got None"),
    ("duplicate-obstacle-name", obstacle(2, name="table"), r"obstacles\[2\]\.name",
     "duplicate obstacle name 'table'"),
    ("obstacles-not-a-list", setitem("obstacles", value={"table": 1}), "obstacles",
     "must be a list of tables"),
    ("mesh-file-not-found", obstacle(4, file="meshes/nope.stl"), r"obstacles\[4\]\.file",
     r"file not found: .*meshes/nope\.stl"),
    ("mesh-file-is-a-folder", obstacle(4, file="meshes"), r"obstacles\[4\]\.file",
     r"file not found: .*meshes"),
    ("random-bytes-stl", obstacle(4, file="meshes/random.stl"), r"obstacles\[4\]\.file",
     r"cannot read mesh .*random\.stl: binary STL header claims \d+ triangles"),
    ("text-stl", obstacle(4, file="meshes/text.stl"), r"obstacles\[4\]\.file",
     r"cannot read mesh .*text\.stl"),
    ("empty-obj", obstacle(4, file="meshes/empty.obj"), r"obstacles\[4\]\.file",
     r"cannot read mesh .*empty\.obj: .*too small"),
    ("obj-index-out-of-range", obstacle(4, file="meshes/bad_index.obj"),
     r"obstacles\[4\]\.file", r"cannot read mesh .*bad_index\.obj: .*index out of range"),
    ("unknown-mesh-format", obstacle(4, file="meshes/points.xyz"), r"obstacles\[4\]\.file",
     r"cannot read mesh .*points\.xyz: .*No suitable reader"),
    ("start-below-limit", setitem("start", 3, value=0.5), r"start\[3\]",
     r"joint panda_joint4 = 0\.5 is outside its limits \[-3\.0718, -0\.0698\]"),
    ("goal-above-limit", setitem("goal", "q", 0, value=3.0), r"goal\.q\[0\]",
     r"joint panda_joint1 = 3 is outside its limits \[-2\.8973, 2\.8973\]"),
    ("goal-q-and-position", setitem("goal", "position", value=[0.4, 0.0, 0.5]), "goal",
     "give exactly one of goal.q and goal.position"),
    ("goal-empty", setitem("goal", value={"orientation_xyzw": [0, 0, 0, 1]}), "goal",
     "give exactly one of goal.q and goal.position"),
    ("goal-q-with-orientation", setitem("goal", "orientation_xyzw", value=[0, 0, 0, 1]),
     r"goal\.orientation_xyzw", "only allowed with goal.position"),
    ("goal-missing", setitem("goal", value=None), "goal",
     r"missing or not a table \(goal\.q or goal\.position\)"),
    ("goal-not-a-table", setitem("goal", value=list(GOAL)), "goal", "missing or not a table"),
    ("start-missing", setitem("start", value=None), "start", r"missing \(7 joint values\)"),
    ("name-missing", setitem("name", value=None), "name", "must be a non-empty string"),
    ("name-empty", setitem("name", value=""), "name", "must be a non-empty string, got ''"),
    ("planner-not-a-table", setitem("planner", value=[1, 2]), "planner", "must be a table"),
]


@pytest.mark.parametrize("via", ["toml", "dict"])
@pytest.mark.parametrize(("mutate", "key", "reason"), [e[1:] for e in ERRORS],
                         ids=[e[0] for e in ERRORS])
def test_invalid_scene(scene_dir: Path, via: str, mutate: Mutation, key: str,
                       reason: str) -> None:
    data = base_scene()
    mutate(data)
    path = scene_dir / "scene.toml"
    with pytest.raises(SceneError, match=f"(?s)^{re.escape(str(path))}: {key}: {reason}") as info:
        if via == "toml":
            load_scene(write_scene(scene_dir, data))
        else:
            scene_from_dict(data, file=path)
    assert info.value.file == str(path)
    assert re.fullmatch(key, info.value.key)
    assert isinstance(info.value, Apf3dError) and isinstance(info.value, ValueError)


def test_the_unmodified_base_scene_is_valid(scene_dir: Path) -> None:
    """The error cases above fail because of their mutation only."""
    assert len(load_scene(write_scene(scene_dir, base_scene())).obstacles) == 5


def test_toml_nan_and_inf_literals_are_rejected(tmp_path: Path) -> None:
    text = to_toml(base_scene()).replace('"radius" = 0.08', '"radius" = nan')
    assert "= nan" in text
    with pytest.raises(SceneError, match=r"scene\.toml: obstacles\[1\]\.radius: must be finite"):
        load_scene(write_scene(tmp_path, text))
    text = to_toml(base_scene()).replace('"length" = 1.0', '"length" = +inf')
    with pytest.raises(SceneError, match=r"scene\.toml: obstacles\[2\]\.length: must be finite"):
        load_scene(write_scene(tmp_path, text))


def test_not_toml(tmp_path: Path) -> None:
    path = write_scene(tmp_path, 'name = "x"\nstart = [0.0, 1.0\n[goal\n')
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: not valid TOML: ") as info:
        load_scene(path)
    assert info.value.key is None
    path.write_bytes(b'name = "\xff\xfe"\n')
    with pytest.raises(SceneError, match=r"scene\.toml: not valid TOML: .*utf-8"):
        load_scene(path)


def test_missing_file_and_folder(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: cannot read file: "
                                         "No such file or directory"):
        load_scene(path)
    with pytest.raises(SceneError, match=r"cannot read file: Is a directory"):
        load_scene(tmp_path)
    with pytest.raises(SceneError, match=r"nope\.json: cannot read file: No such file"):
        load_problem_set(tmp_path / "nope.json")


def test_urdf_robot_with_missing_file(tmp_path: Path) -> None:
    data = base_scene()
    data["robot"] = {"urdf": "robots/arm.urdf"}
    with pytest.raises(SceneError, match=r"scene\.toml: robot\.urdf: file not found: "
                                         r".*robots/arm\.urdf"):
        load_scene(write_scene(tmp_path, data))


def test_mesh_with_non_finite_vertices_is_rejected(tmp_path: Path) -> None:
    facet = struct.pack("<12fH", *([math.nan] * 12), 0)
    (tmp_path / "nan.stl").write_bytes(b"\0" * 80 + struct.pack("<I", 1) + facet)
    data = base_scene()
    data["obstacles"] = [{"name": "m", "type": "mesh", "file": "nan.stl",
                          "position": [0.5, 0.0, 0.5]}]
    with pytest.raises(SceneError, match=r"obstacles\[0\]\.file: .*(finite|nan)"):
        load_scene(write_scene(tmp_path, data))


def test_unknown_planner_option_in_scene_is_a_scene_error(tmp_path: Path) -> None:
    data = base_scene()
    data["obstacles"] = []
    data["planner"] = {"max_iteration": 10}
    with pytest.raises(SceneError, match=r"scene\.toml: planner\.max_iteration: unknown"):
        load_scene(write_scene(tmp_path, data))


# ------------------------------------------------------------------------- problem-set/1 JSON
def problem_set(**changes: Any) -> dict[str, Any]:
    doc: dict[str, Any] = {
        "format": "problem-set/1",
        "robot": "panda",
        "scene": "tiny",
        "joint_names": list(JOINTS),
        "locked_joints": dict(FINGERS),
        "problems": [
            {"name": "p0", "start": list(START), "goal": list(GOAL), "obstacles": [
                {"name": "table", "type": "box", "position": [0.6, 0.0, 0.1],
                 "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0], "half_extents": [0.3, 0.6, 0.1]},
                {"name": "can", "type": "cylinder", "position": [0.5, -0.5, 0.5],
                 "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0], "radius": 0.03, "length": 0.12},
                {"name": "ball", "type": "sphere", "position": [0.45, 0.25, 0.32],
                 "radius": 0.08},
            ]},
            {"name": "p1", "start": list(START), "goal": [0.3, *START[1:]], "obstacles": []},
        ],
    }
    doc.update(changes)
    return doc


def write_json(path: Path, doc: Any) -> Path:
    path.write_text(json.dumps(doc))
    return path


def test_load_problem_set(tmp_path: Path) -> None:
    path = write_json(tmp_path / "tiny.json", problem_set())
    scenes = load_problem_set(path)
    assert problem_names(scenes) == ["p0", "p1"]
    first = scenes[0]
    assert first.set_name == "tiny" and first.source == path
    assert first.robot.name == "panda" and first.robot.joint_names == tuple(JOINTS)
    np.testing.assert_array_equal(first.start, START)
    np.testing.assert_array_equal(first.goal.q, GOAL)
    assert [o.type for o in first.obstacles] == ["box", "cylinder", "sphere"]
    assert (first.obstacles[1].radius, first.obstacles[1].length) == (0.03, 0.12)
    assert scenes[1].obstacles == ()
    assert scenes[0].robot is scenes[1].robot  # one robot per set
    entry = load_problem_entry(path, 1)
    assert entry.name == "p1" and entry.set_name == "tiny"
    np.testing.assert_array_equal(entry.goal.q, [0.3, *START[1:]])
    assert problem_names(load_any(path)) == ["p0", "p1"]


def test_problem_set_name_defaults_to_the_file_stem(tmp_path: Path) -> None:
    doc = problem_set()
    del doc["scene"], doc["joint_names"]
    assert load_problem_entry(write_json(tmp_path / "shelf.json", doc), 0).set_name == "shelf"


def test_out_of_limit_problem_raises_only_for_that_entry(tmp_path: Path) -> None:
    doc = problem_set()
    doc["problems"].append({"name": "bad", "start": list(START), "goal": [3.5, *GOAL[1:]]})
    path = write_json(tmp_path / "tiny.json", doc)
    assert load_problem_entry(path, 0).name == "p0"
    assert load_problem_entry(path, 1).name == "p1"
    msg = (f"^{re.escape(str(path))}: problems\\[2\\]\\.goal\\[0\\]: joint panda_joint1 = 3\\.5 "
           r"is outside its limits \[-2\.8973, 2\.8973\]")
    with pytest.raises(SceneError, match=msg):
        load_problem_entry(path, 2)
    with pytest.raises(SceneError, match=msg):
        load_problem_set(path)


PROBLEM_SET_ERRORS: list[tuple[str, Callable[[dict[str, Any]], Any], str, str]] = [
    ("wrong-format", lambda d: d.update(format="problem-set/2"), "format",
     r"expected 'problem-set/1', got 'problem-set/2'"),
    ("missing-format", lambda d: d.pop("format"), "format", "expected 'problem-set/1', got None"),
    ("wrong-joint-names", lambda d: d.update(joint_names=JOINTS[::-1]), "joint_names",
     r"must be \['panda_joint1', .*'panda_joint7'\], got \['panda_joint7'"),
    ("too-few-joint-names", lambda d: d.update(joint_names=JOINTS[:6]), "joint_names",
     r"must be \['panda_joint1'"),
    ("unknown-header-key", lambda d: d.update(problem=[]), "problem", "unknown key"),
    ("unknown-robot", lambda d: d.update(robot="kuka"), r"robot\.name",
     r"unknown robot 'kuka'; valid names: panda, ur3, ur5, ur10, xarm7, z1, kinova, so100, so101, "
     r"baxter, tiago, planar3"),
    ("missing-robot", lambda d: d.pop("robot"), "robot", "must be a non-empty string, got None"),
    ("no-problems", lambda d: d.update(problems=[]), "problems", "must be a non-empty list"),
    ("problems-not-a-list", lambda d: d.update(problems={"p0": 1}), "problems",
     "must be a non-empty list"),
    ("unknown-problem-key", lambda d: d["problems"][0].update(goal_q=[0]),
     r"problems\[0\]\.goal_q", r"unknown key; valid keys: .*\bgoal\b.*\bstart\b"),
    ("problem-not-an-object", lambda d: d["problems"].__setitem__(0, [1]), r"problems\[0\]",
     "must be an object"),
    ("missing-problem-name", lambda d: d["problems"][0].pop("name"), r"problems\[0\]\.name",
     "must be a non-empty string"),
    ("start-outside-limits", lambda d: d["problems"][0]["start"].__setitem__(3, 0.0),
     r"problems\[0\]\.start\[3\]", r"joint panda_joint4 = 0 is outside its limits"),
    ("short-goal", lambda d: d["problems"][0].update(goal=GOAL[:6]), r"problems\[0\]\.goal",
     "must have 7 numbers, got 6"),
    ("bad-obstacle", lambda d: d["problems"][0]["obstacles"][1].update(radius=-0.03),
     r"problems\[0\]\.obstacles\[1\]\.radius", "must be positive"),
    ("duplicate-obstacle", lambda d: d["problems"][0]["obstacles"][2].update(name="can"),
     r"problems\[0\]\.obstacles\[2\]\.name", "duplicate obstacle name 'can'"),
]


@pytest.mark.parametrize(("mutate", "key", "reason"), [e[1:] for e in PROBLEM_SET_ERRORS],
                         ids=[e[0] for e in PROBLEM_SET_ERRORS])
def test_invalid_problem_set(tmp_path: Path, mutate: Callable[[dict[str, Any]], Any], key: str,
                             reason: str) -> None:
    doc = problem_set()
    mutate(doc)
    path = write_json(tmp_path / "tiny.json", doc)
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: {key}: {reason}"):
        load_problem_entry(path, 0)
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: {key}: {reason}"):
        load_problem_set(path)


def test_problem_index_out_of_range(tmp_path: Path) -> None:
    path = write_json(tmp_path / "tiny.json", problem_set())
    for index in (2, -1):
        with pytest.raises(SceneError, match=rf"tiny\.json: problems: no problem {index} "
                                             r"\(has 2\)"):
            load_problem_entry(path, index)


def test_problem_set_not_json(tmp_path: Path) -> None:
    path = tmp_path / "tiny.json"
    path.write_text('{"format": "problem-set/1", ')
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: not valid JSON"):
        load_problem_set(path)
    write_json(path, [problem_set()])
    with pytest.raises(SceneError, match=r"tiny\.json: the top level must be an object"):
        load_problem_entry(path, 0)


def test_problem_set_is_reread_after_a_change(tmp_path: Path) -> None:
    path = write_json(tmp_path / "tiny.json", problem_set())
    assert load_problem_entry(path, 0).name == "p0"
    doc = problem_set()
    doc["problems"][0]["name"] = "renamed"
    write_json(path, doc)
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))  # a distinct mtime
    assert load_problem_entry(path, 0).name == "renamed"


def test_toml_file_as_a_problem_entry(scene_dir: Path) -> None:
    path = write_scene(scene_dir, base_scene())
    assert load_problem_entry(path, 0).name == "demo"
    with pytest.raises(SceneError, match=r"scene\.toml: a TOML scene has one problem, not 2"):
        load_problem_entry(path, 1)


def test_joint_names_not_a_list(tmp_path: Path) -> None:
    path = write_json(tmp_path / "tiny.json", problem_set(joint_names=7))
    with pytest.raises(SceneError, match=r"tiny\.json: joint_names: must be"):
        load_problem_entry(path, 0)


@pytest.mark.parametrize("planner", [[1, 2], "fast"])
def test_problem_planner_not_an_object(tmp_path: Path, planner: Any) -> None:
    doc = copy.deepcopy(problem_set())
    doc["problems"][0]["planner"] = planner
    path = write_json(tmp_path / "tiny.json", doc)
    with pytest.raises(SceneError, match=r"tiny\.json: problems\[0\]\.planner: must be"):
        load_problem_entry(path, 0)
