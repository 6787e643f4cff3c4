"""Tests of apf3d.problems.checks: one copy of each check for the loader and plan(), the start
and goal collision checks at load (StartInCollision, GoalInCollision), and the one builder of
coal shapes (apf3d.geometry.shapes)."""

from __future__ import annotations

import ast
import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pytest

import apf3d
from apf3d.collision.validate import validate_path
from apf3d.exceptions import (
    EndpointInCollision,
    GoalInCollision,
    InvalidParameter,
    SceneError,
    StartInCollision,
)
from apf3d.geometry import shapes
from apf3d.geometry.obstacle import Obstacle
from apf3d.planning.apf import plan
from apf3d.problems.checks import check_endpoints, checked_scene, obstacle_problem
from apf3d.problems.loading import (
    load_any,
    load_problem_entry,
    load_problem_set,
    load_scene,
    scene_from_dict,
)
from apf3d.problems.scene import Goal, Scene

READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # hand at about (0.31, 0, 0.49)
PANDA_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
SELF_COLLIDING = np.array([0.0, 0.5, 0.0, -3.0, 0.0, 0.0, 0.0])  # the forearm folds onto the base
WALL = {"name": "wall", "type": "box", "position": [0.3, 0.0, 0.45],
        "half_extents": [0.06, 0.005, 0.1]}  # in the hand's way at joint1 = 0
FAR = {"name": "far_ball", "type": "sphere", "position": [2.0, 2.0, 2.0], "radius": 0.1}
BALL = {"name": "ball", "type": "sphere", "position": [0.31, 0.0, 0.49], "radius": 0.05}
HIT = r"configuration is in collision: link panda_\w+ collides with obstacle "


def ready(joint1: float) -> list[float]:
    """The ready pose turned by ``joint1`` about the base."""
    return [joint1, *READY[1:]]


def scene_dict(start: list[float], goal: dict[str, Any], obstacles: list[dict[str, Any]]
               ) -> dict[str, Any]:
    return {"name": "checks", "robot": "panda", "start": start, "goal": goal,
            "obstacles": obstacles}


def write_toml(path: Path, start: list[float], goal_q: list[float]) -> Path:
    """A Panda scene with the ball around the ready pose's hand."""
    path.write_text(f"""
name = "endpoints"
robot = "panda"
start = {start}
[goal]
q = {goal_q}
[[obstacles]]
name = "ball"
type = "sphere"
position = [0.31, 0.0, 0.49]
radius = 0.05
""")
    return path


def write_problem_set(path: Path) -> Path:
    """Two problems: p0 free, p1 whose goal is the ready pose inside the ball."""
    problems = [{"name": "p0", "start": ready(-0.8), "goal": ready(0.8), "obstacles": [BALL]},
                {"name": "p1", "start": ready(-0.8), "goal": READY, "obstacles": [BALL]}]
    path.write_text(json.dumps({"format": "problem-set/1", "robot": "panda",
                                "joint_names": PANDA_JOINTS, "problems": problems}))
    return path


@pytest.fixture(scope="module")
def wall_scene() -> Scene:
    return scene_from_dict(scene_dict(ready(-0.8), {"q": ready(0.6)}, [WALL, FAR]))


# ---------------------------------------------------------------------- collisions at load
def test_free_endpoints_pass(wall_scene: Scene) -> None:
    check_endpoints(wall_scene)  # no error


def test_exception_hierarchy() -> None:
    assert issubclass(StartInCollision, EndpointInCollision)
    assert issubclass(GoalInCollision, EndpointInCollision)
    assert issubclass(EndpointInCollision, SceneError)
    assert not issubclass(GoalInCollision, StartInCollision)
    assert apf3d.GoalInCollision is GoalInCollision
    assert apf3d.EndpointInCollision is EndpointInCollision
    assert {"GoalInCollision", "EndpointInCollision"} <= set(apf3d.__all__)


def test_start_in_collision_raises_at_load(tmp_path: Path) -> None:
    path = write_toml(tmp_path / "start.toml", READY, ready(-0.8))
    with pytest.raises(StartInCollision,
                       match=f"^{re.escape(str(path))}: start: start {HIT}ball$") as info:
        load_scene(path)
    assert info.value.key == "start" and info.value.file == str(path)
    assert isinstance(info.value, EndpointInCollision)
    with pytest.raises(StartInCollision):
        load_any(path)


def test_goal_in_collision_raises_at_load(tmp_path: Path) -> None:
    """The README's promise: loading checks the goal too, and names it a goal."""
    path = write_toml(tmp_path / "goal.toml", ready(-0.8), READY)
    with pytest.raises(GoalInCollision,
                       match=f"^{re.escape(str(path))}: goal\\.q: goal {HIT}ball$") as info:
        load_scene(path)
    assert info.value.key == "goal.q" and info.value.file == str(path)
    assert not isinstance(info.value, StartInCollision)  # `except StartInCollision` misses it
    with pytest.raises(EndpointInCollision):  # the base catches both
        load_problem_entry(path, 0)


def test_goal_in_collision_in_a_problem_set(tmp_path: Path) -> None:
    path = write_problem_set(tmp_path / "set.json")
    assert load_problem_entry(path, 0).name == "p0"
    pattern = f"^{re.escape(str(path))}: problems\\[1\\]\\.goal: goal {HIT}ball$"
    with pytest.raises(GoalInCollision, match=pattern) as info:
        load_problem_entry(path, 1)
    assert info.value.key == "problems[1].goal"
    for load in (load_problem_set, load_any):
        with pytest.raises(GoalInCollision, match=pattern):
            load(path)


def test_plan_checks_the_endpoints_of_scenes_built_in_python(wall_scene: Scene) -> None:
    start_hit = dataclasses.replace(wall_scene, start=np.array(READY))
    with pytest.raises(StartInCollision, match=rf"^checks: start: start {HIT}wall$"):
        plan(start_hit)
    goal_hit = dataclasses.replace(wall_scene, goal=Goal(q=np.array(READY)))
    with pytest.raises(GoalInCollision, match=rf"^checks: goal\.q: goal {HIT}wall$") as info:
        plan(goal_hit)
    assert info.value.key == "goal.q"


def test_self_colliding_start_names_both_links(wall_scene: Scene) -> None:
    far_only = wall_scene.obstacles[1:]
    scene = dataclasses.replace(wall_scene, start=SELF_COLLIDING, obstacles=far_only)
    with pytest.raises(StartInCollision, match=r"start configuration is in collision: link "
                                               r"panda_\w+ collides with link panda_\w+$"):
        check_endpoints(scene)


def test_position_goal_only_checks_the_start() -> None:
    # the goal position is inside the wall, but it is not a configuration
    scene = scene_from_dict(scene_dict(ready(-0.8), {"position": [0.3, 0.0, 0.45]}, [WALL]))
    check_endpoints(scene)


def test_goal_is_checked_against_the_static_obstacles_only() -> None:
    """A moving obstacle on the goal at t = 0 is elsewhere when the arm gets there."""
    moving = dict(BALL, velocity=[0.0, 0.0, 1.0])
    scene = scene_from_dict(scene_dict(ready(-0.8), {"q": READY}, [moving]))
    assert scene.obstacles[0].is_moving
    with pytest.raises(GoalInCollision):
        scene_from_dict(scene_dict(ready(-0.8), {"q": READY}, [moving, dict(BALL, name="b")]))


def test_draft_scenes_may_skip_the_collision_checks() -> None:
    data = scene_dict(READY, {"q": READY}, [BALL])
    with pytest.raises(StartInCollision):
        scene_from_dict(data)
    assert scene_from_dict(data, check_collisions=False).obstacles[0].name == "ball"


def test_mesh_goal_in_collision_at_load(tmp_path: Path) -> None:
    corners = [[(1 if i & b else -1) * 0.05 for b in (1, 2, 4)] for i in range(8)]
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    lines = ["v {} {} {}".format(*c) for c in corners]
    lines += [f"f {a + 1} {b + 1} {c + 1}\nf {a + 1} {c + 1} {d + 1}" for a, b, c, d in quads]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    cube = {"name": "cube", "type": "mesh", "file": "cube.obj", "position": [0.31, 0.0, 0.49]}
    with pytest.raises(GoalInCollision, match=r"m\.toml: goal\.q: .*obstacle cube$"):
        scene_from_dict(scene_dict(ready(-0.8), {"q": READY}, [cube]), file=tmp_path / "m.toml")


# ---------------------------------------------------------------------- one copy of each check
@pytest.mark.parametrize(("change", "key", "reason"), [
    ({"radius": -1.0}, "radius", r"must be positive, got -1\.0"),
    ({"quaternion_xyzw": [0.0, 0.0, 0.0, 0.0]}, "quaternion_xyzw", "zero quaternion"),
    ({"position": [1e16, 0.0, 0.0]}, "position", r"coordinate 1e\+16 m is beyond"),
    ({"type": "cone"}, "type", r"unknown obstacle type 'cone'; valid types: sphere, box"),
], ids=["negative-radius", "zero-quaternion", "far", "unknown-type"])
def test_loader_and_plan_give_the_same_reason(wall_scene: Scene, change: dict[str, Any],
                                              key: str, reason: str) -> None:
    item = dict(FAR, **change)
    with pytest.raises(SceneError, match=rf"^<scene>: obstacles\[0\]\.{key}: {reason}") as info:
        scene_from_dict(scene_dict(ready(-0.8), {"q": ready(0.6)}, [item]))
    obstacle = Obstacle(name="far_ball", type=item["type"], position=np.array(item["position"]),
                        radius=item["radius"],
                        quaternion_xyzw=np.array(item.get("quaternion_xyzw", [0, 0, 0, 1.0])))
    assert obstacle_problem(obstacle) == (key, info.value.reason)
    with pytest.raises(InvalidParameter, match=rf"^obstacle far_ball: {key}: {reason}"):
        plan(dataclasses.replace(wall_scene, obstacles=(obstacle,)), {"max_iterations": 5})


@pytest.mark.parametrize(("goal", "pattern"), [
    (Goal(position=np.array([0.4, 0.0, 0.5]), orientation_xyzw=np.zeros(4)),
     r"^goal\.orientation_xyzw: zero quaternion$"),
    (Goal(q=np.array(READY), orientation_xyzw=np.array([0, 0, 0, 1.0])),
     r"^goal\.orientation_xyzw: only allowed with goal\.position$"),
    (Goal(), r"^goal: give exactly one of goal\.q and goal\.position$"),
    (Goal(q=np.array([3.5, *READY[1:]])),
     r"^goal\.q: joint panda_joint1 = 3\.5 is outside its limits \[-2\.8973, 2\.8973\]$"),
], ids=["zero-orientation", "orientation-with-q", "empty", "outside-limits"])
def test_goal_checks_of_scenes_built_in_python(wall_scene: Scene, goal: Goal, pattern: str
                                               ) -> None:
    with pytest.raises(InvalidParameter, match=pattern):
        checked_scene(dataclasses.replace(wall_scene, goal=goal))


def test_duplicate_obstacle_names_in_python(wall_scene: Scene) -> None:
    twice = (wall_scene.obstacles[0], wall_scene.obstacles[0])
    with pytest.raises(InvalidParameter, match=r"^obstacles\[1\]\.name: duplicate obstacle name "
                                               r"'wall'$"):
        checked_scene(dataclasses.replace(wall_scene, obstacles=twice))


def test_checked_scene_keeps_checked_values(wall_scene: Scene) -> None:
    """A loaded scene passes unchanged: the same arrays, bit for bit."""
    scene = checked_scene(wall_scene)
    assert scene.start is wall_scene.start and scene.goal.q is wall_scene.goal.q
    assert scene.obstacles == wall_scene.obstacles


def test_one_joint_limits_message(wall_scene: Scene) -> None:
    """The loader, Robot.check_configuration and validate_path word a joint outside its limits
    alike (Robot.outside_limits_message)."""
    robot = wall_scene.robot
    q = np.array([*READY[:3], 0.5, *READY[4:]])
    message = r"joint panda_joint4 = 0\.5 is outside its limits \[-3\.0718, -0\.0698\]$"
    assert robot.first_outside_limits(q) == (3,)
    assert robot.first_outside_limits(np.array([READY, q])) == (1, 3)
    assert robot.first_outside_limits(np.array(READY)) is None
    with pytest.raises(SceneError, match=r"^<scene>: start\[3\]: " + message):
        scene_from_dict(scene_dict(list(q), {"q": READY}, []))
    with pytest.raises(InvalidParameter, match=r"^start: " + message):
        robot.check_configuration(q, "start")
    with pytest.raises(InvalidParameter, match=r"^path row 1: " + message):
        validate_path(robot, [], np.array([READY, q]))


# ---------------------------------------------------------------------- shapes
def test_make_shape_builds_every_kind(tmp_path: Path) -> None:
    assert isinstance(shapes.make_shape("sphere", radius=0.1), coal.Sphere)
    box = shapes.make_shape("box", half_extents=[0.1, 0.2, 0.3])
    np.testing.assert_allclose(box.halfSide, [0.1, 0.2, 0.3])
    assert isinstance(shapes.make_shape("cylinder", radius=0.1, length=0.5), coal.Cylinder)
    capsule = shapes.make_shape("capsule", radius=0.1, length=0.5)
    assert isinstance(capsule, coal.Capsule) and shapes.convex(capsule) is capsule
    with pytest.raises(InvalidParameter, match="unknown shape kind 'cone'"):
        shapes.make_shape("cone")
    obj = tmp_path / "tri.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    mesh = shapes.make_shape("mesh", file=obj, scale=[2.0, 2.0, 2.0])
    assert mesh is shapes.load_mesh(obj, (2.0, 2.0, 2.0))  # one object per file and scale
    assert float(np.max(np.asarray(mesh.vertices()))) == 2.0
    hull = shapes.convex(mesh)
    assert isinstance(hull, coal.ConvexBase) and hull.num_points == 4


# ---------------------------------------------------------------------- layers
def _apf3d_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    return {n for n in names if n.startswith("apf3d")}


@pytest.mark.parametrize("package", ["geometry", "collision"])
def test_lower_layers_do_not_import_the_problems(package: str) -> None:
    """geometry < robots < collision < problems: the judge and the obstacle value know no
    scene file."""
    root = Path(apf3d.__file__).parent / package
    for path in root.glob("*.py"):
        bad = {m for m in _apf3d_imports(path)
               if m.split(".")[1] in ("problems", "planning", "trajectory", "viz", "tools")}
        assert not bad, (path.name, bad)


def test_old_paths_serve_the_moved_names() -> None:
    """apf3d 0.1's flat modules (apf3d._compat) still find what moved here."""
    import importlib
    import warnings

    from apf3d.geometry import obstacle
    from apf3d.problems import checks

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        old_scene = importlib.import_module("apf3d.scene")
        old_validate = importlib.import_module("apf3d.validate")
        assert old_scene.Obstacle is Obstacle and old_scene.load_scene is load_scene
        assert old_scene.out_of_bounds is obstacle.out_of_bounds
        assert old_scene.FAR_AWAY == obstacle.FAR_AWAY
        assert old_scene.unit_quaternion is checks.unit_quaternion
        assert old_validate.check_endpoints is check_endpoints
        assert old_validate.validate_path is validate_path
