"""Tests of apf3d.problems.mbm_import: MotionBenchMaker MoveIt YAML -> problem-set/1 JSON."""

from __future__ import annotations

import io
import json
import pathlib
import sys
import tarfile

import pytest

from apf3d.exceptions import RobotNotFound, SceneError
from apf3d.problems.mbm_import import convert_mbm

pytest.importorskip("yaml")

R = 0.7071067811865476  # sin(pi/4): a rotation of 90 degrees about z is [0, 0, R, R]

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
START_NAMES = "[" + ", ".join(JOINTS + ["panda_finger_joint1", "panda_finger_joint2"]) + "]"


def scene_yaml(objects: str) -> str:
    """A moveit_msgs/PlanningScene in MotionBenchMaker's layout, with the given objects."""
    return f"""\
robot_state:
  joint_state:
    position: [0, 0, 0, 0, 0, 0, 0, 0, 0]
    name: {START_NAMES}
name: ""
robot_model_name: panda
world:
  collision_objects:
{objects}
allowed_collision_matrix:
  entry_names: [panda_hand]
  entry_values:
    - [false]
"""


def request_yaml(start: list[float], goal: list[float], fingers: float = 0.065) -> str:
    """A moveit_msgs/MotionPlanRequest with a joint-space start and goal (goal order shuffled)."""
    positions = ", ".join(str(v) for v in [*start, fingers, fingers])
    constraints = "\n".join(
        f"      - joint_name: {JOINTS[i]}\n        position: {goal[i]}"
        for i in (6, 0, 1, 2, 3, 4, 5)
    )
    return f"""\
planner_id: BKPIECEGood
goal_constraints:
  - joint_constraints:
{constraints}
allowed_planning_time: 60
start_state:
  joint_state:
    name: {START_NAMES}
    position: [{positions}]
group_name: panda_arm
"""


SHELF_1 = """\
    - id: Cube1
      primitive_poses:
        - position: [0.5, -0.25, 0.3]
          orientation: [0, 0, 0.7071067811865476, 0.7071067811865476]
      primitives:
        - type: box
          dimensions: [0.07, 0.3, 0.05]
    - primitives:
        - dimensions: [0.12, 0.03]
          type: cylinder
      id: can
      primitive_poses:
        - orientation: [0, 0, 0, 1]
          position: [1, 2, 3]
"""
SHELF_3 = """\
    - id: ball
      primitives:
        - type: sphere
          dimensions: [0.1]
      primitive_poses:
        - position: [0.25, 0, 1.5]
          orientation: [0, 0, 0, 1]
    - id: tilted
      primitives:
        - type: box
          dimensions: [1, 2, 4]
      primitive_poses:
        - position: {x: 0, y: 0, z: -0.5}
          orientation: {x: 0, y: 0, z: 3, w: 4}
"""
BIN_2 = """\
    - id: wall
      primitives:
        - type: 1
          dimensions: [0.5, 0.5, 0.5]
      primitive_poses:
        - position: [0, 0, 0]
          orientation: [0, 0, 0, 1]
"""
START = [0, -0.785, 0, -2.356, 0, 1.571, 0.785]
GOAL_1 = [0.1, 0.2, 0.3, -1.5, 0.5, 1.6, 0.7]
GOAL_3 = [-0.1, -0.2, -0.3, -2.5, -0.5, 2.6, -0.7]
GOAL_2 = [1, 1, 1, -1, 1, 1, 1]

FILES = {
    "shelf_panda/scene0001.yaml": scene_yaml(SHELF_1),
    "shelf_panda/request0001.yaml": request_yaml(START, GOAL_1),
    "shelf_panda/scene0003.yaml": scene_yaml(SHELF_3),
    "shelf_panda/request0003.yaml": request_yaml(START, GOAL_3),
    "bin_panda/scene0002.yaml": scene_yaml(BIN_2),
    "bin_panda/request0002.yaml": request_yaml(START, GOAL_2),
}

HEADER = {
    "format": "problem-set/1",
    "robot": "panda",
    "source": "MotionBenchMaker via VAMP resources",
}
LOCKED = {"panda_finger_joint1": 0.065, "panda_finger_joint2": 0.065}
START_F = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]

EXPECTED = {
    "shelf": {
        **HEADER,
        "scene": "shelf",
        "joint_names": JOINTS,
        "locked_joints": LOCKED,
        "problems": [
            {
                "name": "shelf_0001",
                "start": START_F,
                "goal": GOAL_1,
                "obstacles": [
                    {
                        "name": "Cube1",
                        "type": "box",
                        "position": [0.5, -0.25, 0.3],
                        "quaternion_xyzw": [0.0, 0.0, R, R],
                        "half_extents": [0.035, 0.15, 0.025],
                    },
                    {
                        "name": "can",
                        "type": "cylinder",
                        "position": [1.0, 2.0, 3.0],
                        "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
                        "radius": 0.03,
                        "length": 0.12,
                    },
                ],
            },
            {
                "name": "shelf_0003",
                "start": START_F,
                "goal": GOAL_3,
                "obstacles": [
                    {"name": "ball", "type": "sphere", "position": [0.25, 0.0, 1.5], "radius": 0.1},
                    {
                        "name": "tilted",
                        "type": "box",
                        "position": [0.0, 0.0, -0.5],
                        "quaternion_xyzw": [0.0, 0.0, 0.6, 0.8],
                        "half_extents": [0.5, 1.0, 2.0],
                    },
                ],
            },
        ],
    },
    "bin": {
        **HEADER,
        "scene": "bin",
        "joint_names": JOINTS,
        "locked_joints": LOCKED,
        "problems": [
            {
                "name": "bin_0002",
                "start": START_F,
                "goal": [1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0],
                "obstacles": [
                    {
                        "name": "wall",
                        "type": "box",
                        "position": [0.0, 0.0, 0.0],
                        "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0],
                        "half_extents": [0.25, 0.25, 0.25],
                    }
                ],
            }
        ],
    },
}


def make_archive(
    path: pathlib.Path, files: dict[str, str], mode: str = "w:bz2", prefix: str = "problems/"
) -> pathlib.Path:
    """Write ``files`` (name -> text) into a tar archive under ``prefix``."""
    with tarfile.open(path, mode) as tar:
        for name, text in files.items():
            data = text.encode()
            info = tarfile.TarInfo(prefix + name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


def make_directory(root: pathlib.Path, files: dict[str, str]) -> pathlib.Path:
    """Write ``files`` (name -> text) under ``root/problems``; return ``root``."""
    for name, text in files.items():
        path = root / "problems" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def load_all(paths: list[pathlib.Path]) -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in paths}


@pytest.mark.parametrize(
    ("suffix", "mode"), [(".tar.bz2", "w:bz2"), (".tar.gz", "w:gz"), (".tar", "w")]
)
def test_archive_converts_exactly(tmp_path: pathlib.Path, suffix: str, mode: str) -> None:
    archive = make_archive(tmp_path / f"problems{suffix}", FILES, mode)
    out = tmp_path / "out" / "nested"
    paths = convert_mbm(archive, out)
    assert paths == [out / "bin.json", out / "shelf.json"]
    documents = load_all(paths)
    assert documents == EXPECTED
    shelf = documents["shelf"]
    assert list(shelf) == list(EXPECTED["shelf"])  # key order
    assert list(shelf["problems"][0]) == ["name", "start", "goal", "obstacles"]
    assert list(shelf["problems"][0]["obstacles"][1]) == [
        "name",
        "type",
        "position",
        "quaternion_xyzw",
        "radius",
        "length",
    ]
    assert sorted(p.name for p in out.iterdir()) == ["bin.json", "shelf.json"]  # no temp files


def test_directory_form_matches_archive(tmp_path: pathlib.Path) -> None:
    root = make_directory(tmp_path / "src", FILES)
    from_root = load_all(convert_mbm(root, tmp_path / "a"))
    from_problems = load_all(convert_mbm(str(root / "problems"), str(tmp_path / "b")))
    from_family = load_all(convert_mbm(root / "problems" / "bin_panda", tmp_path / "c"))
    assert from_root == from_problems == EXPECTED
    assert from_family == {"bin": EXPECTED["bin"]}


def test_output_is_compact_and_replaces_existing_files(tmp_path: pathlib.Path) -> None:
    archive = make_archive(tmp_path / "p.tar.bz2", FILES)
    out = tmp_path / "out"
    out.mkdir()
    (out / "bin.json").write_text("old")
    (out / "keep.txt").write_text("untouched")
    convert_mbm(archive, out)
    text = (out / "bin.json").read_text()
    assert text.startswith('{"format":"problem-set/1","robot":"panda",')
    assert json.loads(text) == EXPECTED["bin"]
    assert (out / "keep.txt").read_text() == "untouched"
    assert sorted(p.name for p in out.iterdir()) == ["bin.json", "keep.txt", "shelf.json"]


def test_multi_primitive_objects_and_object_pose(tmp_path: pathlib.Path) -> None:
    objects = """\
    - id: pair
      pose:
        position: [1, 0, 0]
        orientation: [0, 0, 0.7071067811865476, 0.7071067811865476]
      primitives:
        - {type: sphere, dimensions: [0.2]}
        - {type: CYLINDER, dimensions: [2, 0.5]}
      primitive_poses:
        - {position: [1, 0, 0], orientation: [0, 0, 0, 1]}
        - {position: [0, 0, 0], orientation: [0, 0, 0, 1]}
"""
    files = {
        "x_panda/scene0007.yaml": scene_yaml(objects),
        "x_panda/request0007.yaml": request_yaml(START, GOAL_1),
    }
    (path,) = convert_mbm(make_archive(tmp_path / "p.tar", files, "w"), tmp_path / "out")
    ball, rod = json.loads(path.read_text())["problems"][0]["obstacles"]
    assert ball["name"] == "pair_0" and rod["name"] == "pair_1"
    assert ball["position"] == pytest.approx([1.0, 1.0, 0.0], abs=1e-15)
    assert rod["position"] == [1.0, 0.0, 0.0]
    assert rod["quaternion_xyzw"] == pytest.approx([0.0, 0.0, R, R], abs=1e-15)
    assert (rod["radius"], rod["length"]) == (0.5, 2.0)


def test_locked_joints_follow_the_start_states(tmp_path: pathlib.Path) -> None:
    files = dict(FILES)
    files["bin_panda/request0002.yaml"] = request_yaml(START, GOAL_2, fingers=0.04)
    paths = convert_mbm(make_archive(tmp_path / "p.tar", files, "w"), tmp_path / "out")
    documents = load_all(paths)
    assert documents["bin"]["locked_joints"] == {
        "panda_finger_joint1": 0.04,
        "panda_finger_joint2": 0.04,
    }
    files["shelf_panda/request0003.yaml"] = request_yaml(START, GOAL_3, fingers=0.04)
    with pytest.raises(SceneError, match=r"request0003\.yaml.*panda_finger_joint1 = 0\.04"):
        convert_mbm(make_archive(tmp_path / "q.tar", files, "w"), tmp_path / "out2")


# ------------------------------------------------------------------------------------- errors


def convert_files(tmp_path: pathlib.Path, files: dict[str, str]) -> list[pathlib.Path]:
    return convert_mbm(make_archive(tmp_path / "bad.tar.bz2", files), tmp_path / "out")


def test_missing_source(tmp_path: pathlib.Path) -> None:
    with pytest.raises(SceneError, match=r"nope\.tar\.bz2: no such file or directory"):
        convert_mbm(tmp_path / "nope.tar.bz2", tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_not_an_archive(tmp_path: pathlib.Path) -> None:
    bogus = tmp_path / "problems.tar.bz2"
    bogus.write_text("this is not a tar file\n")
    with pytest.raises(SceneError, match=r"problems\.tar\.bz2: not a directory or a \.tar"):
        convert_mbm(bogus, tmp_path / "out")


def test_no_problems(tmp_path: pathlib.Path) -> None:
    with pytest.raises(SceneError, match=r"no <scene>_<robot>/sceneNNNN\.yaml files found"):
        convert_files(tmp_path, {"README.txt": "hello"})
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SceneError, match="no <scene>_<robot>"):
        convert_mbm(empty, tmp_path / "out")


def test_scene_without_request(tmp_path: pathlib.Path) -> None:
    files = {k: v for k, v in FILES.items() if k != "shelf_panda/request0003.yaml"}
    with pytest.raises(
        SceneError, match=r"problems/shelf_panda/scene0003\.yaml: no matching request0003\.yaml"
    ) as info:
        convert_files(tmp_path, files)
    assert info.value.file == "problems/shelf_panda/scene0003.yaml"
    assert not (tmp_path / "out").exists()  # nothing written on error


def test_request_without_scene(tmp_path: pathlib.Path) -> None:
    files = {k: v for k, v in FILES.items() if k != "bin_panda/scene0002.yaml"}
    with pytest.raises(SceneError, match=r"request0002\.yaml: no matching scene0002\.yaml"):
        convert_files(tmp_path, files)


def test_scene_without_request_in_directory(tmp_path: pathlib.Path) -> None:
    files = {k: v for k, v in FILES.items() if k != "bin_panda/request0002.yaml"}
    root = make_directory(tmp_path / "src", files)
    with pytest.raises(SceneError, match=r"bin_panda/scene0002\.yaml: no matching request"):
        convert_mbm(root, tmp_path / "out")


@pytest.mark.parametrize("kind", ["cone", "mesh", "4", "9"])
def test_unknown_primitive_type(tmp_path: pathlib.Path, kind: str) -> None:
    files = dict(FILES)
    files["bin_panda/scene0002.yaml"] = scene_yaml(BIN_2.replace("type: 1", f"type: {kind}"))
    with pytest.raises(
        SceneError,
        match=r"bin_panda/scene0002\.yaml: world\.collision_objects\[0\]\.primitives\[0\]\.type: "
        r"unknown or unsupported primitive type",
    ) as info:
        convert_files(tmp_path, files)
    assert info.value.key == "world.collision_objects[0].primitives[0].type"


def test_missing_keys(tmp_path: pathlib.Path) -> None:
    files = dict(FILES)
    files["bin_panda/request0002.yaml"] = "planner_id: X\nstart_state: {}\n"
    with pytest.raises(SceneError, match=r"request0002\.yaml: start_state\.joint_state: missing"):
        convert_files(tmp_path, files)
    files["bin_panda/request0002.yaml"] = request_yaml(START, GOAL_2).replace(
        "goal_constraints:", "goals:"
    )
    with pytest.raises(SceneError, match=r"request0002\.yaml: goal_constraints: missing key"):
        convert_files(tmp_path, files)
    files = dict(FILES)
    files["bin_panda/scene0002.yaml"] = scene_yaml(BIN_2.replace("dimensions", "dims"))
    with pytest.raises(
        SceneError, match=r"collision_objects\[0\]\.primitives\[0\]\.dimensions: missing key"
    ):
        convert_files(tmp_path, files)
    files["bin_panda/scene0002.yaml"] = "name: empty\n"
    with pytest.raises(SceneError, match=r"scene0002\.yaml: world: missing key"):
        convert_files(tmp_path, files)


def test_missing_goal_joint(tmp_path: pathlib.Path) -> None:
    files = dict(FILES)
    files["bin_panda/request0002.yaml"] = request_yaml(START, GOAL_2).replace(
        "joint_name: panda_joint4", "joint_name: other_joint"
    )
    with pytest.raises(
        SceneError, match=r"goal_constraints\[0\]\.joint_constraints: no value for .*panda_joint4"
    ):
        convert_files(tmp_path, files)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("[0.5, 0.5, 0.5]", "[0.5, 0.5]", r"dimensions: a box needs 3 dimensions, got 2"),
        ("[0.5, 0.5, 0.5]", "[0.5, -0.5, 0.5]", r"dimensions must be positive"),
        ("[0.5, 0.5, 0.5]", "[0.5, abc, 0.5]", r"dimensions\[1\]: expected a finite number"),
        ("[0.5, 0.5, 0.5]", "[0.5, .nan, 0.5]", r"dimensions\[1\]: expected a finite number"),
        ("orientation: [0, 0, 0, 1]", "orientation: [0, 0, 0]", r"orientation: expected 4"),
        ("orientation: [0, 0, 0, 1]", "orientation: [0, 0, 0, 0]", r"zero quaternion"),
        ("position: [0, 0, 0]", "position: 3", r"position: expected a list or mapping"),
        ("id: wall", "name: wall", r"collision_objects\[0\]\.id: missing key"),
    ],
)
def test_malformed_values(tmp_path: pathlib.Path, old: str, new: str, message: str) -> None:
    files = dict(FILES)
    files["bin_panda/scene0002.yaml"] = scene_yaml(BIN_2.replace(old, new))
    with pytest.raises(SceneError, match=r"bin_panda/scene0002\.yaml: .*" + message):
        convert_files(tmp_path, files)


def test_unsupported_and_inconsistent_entries(tmp_path: pathlib.Path) -> None:
    files = dict(FILES)
    files["bin_panda/scene0002.yaml"] = scene_yaml(BIN_2 + "      meshes: [{vertices: []}]\n")
    with pytest.raises(SceneError, match=r"\[0\]\.meshes: only primitives are supported"):
        convert_files(tmp_path, files)
    files["bin_panda/scene0002.yaml"] = scene_yaml(BIN_2.replace("primitive_poses:", "x:"))
    with pytest.raises(SceneError, match=r"collision_objects\[0\]\.primitive_poses: missing"):
        convert_files(tmp_path, files)
    files = dict(FILES)
    files["bin_panda/request0002.yaml"] = request_yaml(START, GOAL_2).replace(", 0.065]", "]")
    with pytest.raises(SceneError, match=r"position: 9 joint names but 8 values"):
        convert_files(tmp_path, files)
    files = {**FILES, "bin_panda/scene2.yaml": FILES["bin_panda/scene0002.yaml"]}
    with pytest.raises(SceneError, match=r"duplicate scene number"):
        convert_files(tmp_path, files)


def test_invalid_yaml(tmp_path: pathlib.Path) -> None:
    files = dict(FILES)
    files["shelf_panda/scene0001.yaml"] = "world: [unclosed\n"
    with pytest.raises(SceneError, match=r"shelf_panda/scene0001\.yaml: invalid YAML"):
        convert_files(tmp_path, files)
    files["shelf_panda/scene0001.yaml"] = "- just\n- a list\n"
    with pytest.raises(SceneError, match=r"scene0001\.yaml: the file is not a YAML mapping"):
        convert_files(tmp_path, files)


def test_several_goal_constraints(tmp_path: pathlib.Path) -> None:
    files = dict(FILES)
    text = request_yaml(START, GOAL_2)
    files["bin_panda/request0002.yaml"] = text.replace(
        "allowed_planning_time", "  - joint_constraints: []\nallowed_planning_time"
    )
    with pytest.raises(SceneError, match=r"goal_constraints: expected exactly one goal constraint"):
        convert_files(tmp_path, files)


@pytest.mark.parametrize("name", ["../evil_panda/scene0001.yaml", "/abs_panda/scene0001.yaml"])
def test_unsafe_member_paths(tmp_path: pathlib.Path, name: str) -> None:
    archive = make_archive(tmp_path / "p.tar.bz2", {**FILES, name: "x: 1\n"}, prefix="")
    with pytest.raises(SceneError, match="unsafe archive member path"):
        convert_mbm(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_link_member_refused(tmp_path: pathlib.Path) -> None:
    archive = make_archive(tmp_path / "p.tar", FILES, "w")
    with tarfile.open(archive, "a") as tar:
        info = tarfile.TarInfo("problems/bin_panda/scene0004.yaml")
        info.type = tarfile.SYMTYPE
        info.linkname = "scene0002.yaml"
        tar.addfile(info)
    with pytest.raises(SceneError, match=r"scene0004\.yaml: archive member is not a regular"):
        convert_mbm(archive, tmp_path / "out")


@pytest.mark.parametrize(("suffix", "mode"), [(".tar", "w"), (".tar.gz", "w:gz")])
def test_truncated_archive(tmp_path: pathlib.Path, suffix: str, mode: str) -> None:
    archive = make_archive(tmp_path / f"p{suffix}", FILES, mode)
    data = archive.read_bytes()
    archive.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(SceneError, match=rf"p{suffix}: cannot read the archive"):
        convert_mbm(archive, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_files_outside_a_family_directory(tmp_path: pathlib.Path) -> None:
    archive = make_archive(tmp_path / "p.tar", FILES, "w", prefix="./")
    assert load_all(convert_mbm(archive, tmp_path / "ok")) == EXPECTED
    flat = {"./scene0001.yaml": "x: 1\n", "./request0001.yaml": "x: 1\n"}
    with pytest.raises(SceneError, match=r"scene0001\.yaml: not in a <scene>_<robot> directory"):
        convert_mbm(make_archive(tmp_path / "q.tar", flat, "w", prefix=""), tmp_path / "out")


def test_duplicate_family_directories(tmp_path: pathlib.Path) -> None:
    files = {**FILES, "../other/bin_panda/scene0002.yaml": FILES["bin_panda/scene0002.yaml"]}
    root = make_directory(
        tmp_path / "src", {k.replace("../", "more/"): v for k, v in files.items()}
    )
    with pytest.raises(SceneError, match=r"scene family 'bin' also in"):
        convert_mbm(root, tmp_path / "out")


def test_unknown_robot(tmp_path: pathlib.Path) -> None:
    with pytest.raises(RobotNotFound, match="valid names: panda"):
        convert_mbm(tmp_path, tmp_path / "out", robot="fetch")


def test_missing_pyyaml_gives_install_hint(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "yaml", None)  # makes `import yaml` raise ImportError
    with pytest.raises(ImportError, match=r"pip install pyyaml.*pip install apf3d\[mbm\]"):
        convert_mbm(tmp_path, tmp_path / "out")
