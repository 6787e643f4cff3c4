"""VAMP as a benchmark baseline (apf3d.planning.vamp) and the multi-planner benchmark table.

The table and the missing-VAMP message need no VAMP; the rest skips without ``import vamp``
(``vamp-planner`` is a source-only package: docs/benchmarks.md).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin
import pytest

from apf3d import cli
from apf3d.collision.validate import CollisionChecker, validate_path
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.planning import vamp as pv
from apf3d.problems.loading import load_scene
from apf3d.tools import bench

ROOT = Path(__file__).resolve().parent.parent
TABLE = ROOT / "scenes" / "panda_table.toml"
SHELF = ROOT / "scenes" / "panda_shelf.toml"


# ----------------------------------------------------------------- no VAMP needed
def test_apf_and_rrtconnect_side_by_side(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ompl")
    out = tmp_path / "B.json"
    args = ["bench", str(TABLE), str(SHELF), "--planner", "apf,rrtconnect", "--out", str(out)]
    assert cli.main(args) == 0
    text = capsys.readouterr().out
    tables = [line for line in text.splitlines() if line.startswith(("apf ", "rrtconnect "))]
    assert {line.split()[0] for line in tables} == {"apf", "rrtconnect"}
    head = next(line for line in text.splitlines() if "x median" in line)
    assert head.split()[:3] == ["planner", "solved", "median"]
    rows = {line.split()[0]: line.split() for line in text.splitlines()[
        text.splitlines().index(head) + 2:] if line.split() and line.split()[0] in
        ("apf", "rrtconnect")}
    assert rows["apf"][4:6] == ["1.0x", "1.0x"]  # the first planner is the reference
    report = json.loads(out.read_text())
    runs = report["runs"]
    assert set(runs) == {"apf", "rrtconnect"}
    for run in runs.values():
        assert run["summary"]["all"]["problems"] == 2
        assert run["summary"]["all"]["false_successes"] == 0
    ratio = (runs["rrtconnect"]["summary"]["all"]["median_time_s"]
             / runs["apf"]["summary"]["all"]["median_time_s"])
    assert rows["rrtconnect"][4] == f"{ratio:.1f}x"
    # resume: the journal is keyed by planner, so nothing runs again
    assert cli.main(args + ["--resume"]) == 0
    assert "resuming: 4 results" in capsys.readouterr().err


def _summary(solved: int, reached: int, limits: int, median: float, p95: float
             ) -> dict[str, Any]:
    return {"all": {"problems": 10, "invalid": 0, "solved": solved, "solved_pct": 10.0 * solved,
                    "false_successes": 0, "crashes": 0, "reached": reached,
                    "reached_but_colliding": reached - solved, "rejected_for_limits": limits,
                    "median_time_s": median, "p95_time_s": p95, "median_path_length_rad": 3.0,
                    "min_clearance_m": 0.01, "mean_escapes": 0.0}}


def test_the_comparison_is_against_vamp_when_it_ran() -> None:
    runs = {"hybrid": {"summary": _summary(10, 10, 0, 0.030, 1.0)},
            "vamp": {"summary": _summary(6, 8, 1, 0.0001, 0.0004)}}
    lines = bench.format_comparison(runs).splitlines()
    rows = {line.split()[0]: line for line in lines[2:4]}
    assert "300.0x" in rows["hybrid"] and "2500.0x" in rows["hybrid"]
    assert "2 (25.0%)" in rows["vamp"]  # 2 of the 8 paths VAMP returned fail validation
    assert rows["vamp"].split()[-2:] == ["1", "0"]  # 1 of them outside the limits; no false succ
    assert "over vamp's" in lines[-1]


def test_a_missing_vamp_is_one_line_before_planning(monkeypatch: pytest.MonkeyPatch,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setitem(sys.modules, "vamp", None)  # `import vamp` raises ImportError
    assert cli.main(["bench", str(TABLE), "--planner", "apf,vamp"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("apf3d: error: --planner vamp needs")
    assert "vamp-planner (source-only; see docs/benchmarks.md for an offline build)" in lines[0]
    with pytest.raises(InvalidParameter, match="plan_vamp needs VAMP"):
        pv.plan_vamp(load_scene(TABLE))


def test_the_docs_say_how_to_build_vamp() -> None:
    text = (ROOT / "docs" / "benchmarks.md").read_text()
    assert "## VAMP" in text and "vamp-planner" in text


@pytest.mark.parametrize("quat", [[0.0, 0.0, 0.0, 1.0], [0.2, -0.4, 0.7, 0.5],
                                  [0.9, 0.1, -0.3, 0.2], [0.0, 0.7071068, 0.0, 0.7071068]])
def test_euler_angles_follow_vamps_convention(quat: list[float]) -> None:
    obs = Obstacle(name="b", type="box", position=np.zeros(3),
                   quaternion_xyzw=np.array(quat) / np.linalg.norm(quat),
                   half_extents=np.ones(3))
    a, b, c = pv.euler_xyz(obs)
    rot = (pin.AngleAxis(c, np.array([0.0, 0, 1])).matrix()
           @ pin.AngleAxis(b, np.array([0.0, 1, 0])).matrix()
           @ pin.AngleAxis(a, np.array([1.0, 0, 0])).matrix())  # VAMP's R = Rz Ry Rx
    np.testing.assert_allclose(rot, obs.placement.rotation, atol=1e-12)


def test_a_cylinder_becomes_the_tighter_enclosing_shape() -> None:
    assert not pv.cylinder_as_capsule(0.03, 0.14)  # MotionBenchMaker's can: its box
    assert pv.cylinder_as_capsule(0.05, 0.35)  # a long post: its capsule
    r, length = 0.04, 0.3
    capsule_excess = 4.0 / 3.0 * math.pi * r ** 3
    box_excess = (4.0 - math.pi) * r ** 2 * length
    assert pv.cylinder_as_capsule(r, length) == (capsule_excess < box_excess)


# ----------------------------------------------------------------- with VAMP
def _panda_scene(obstacles: list[Obstacle]) -> Any:
    return dataclasses.replace(load_scene(TABLE), obstacles=tuple(obstacles))


def test_vamp_plans_a_shipped_scene_and_the_path_is_judged_exactly() -> None:
    pytest.importorskip("vamp")
    scene = load_scene(TABLE)
    result = pv.plan_vamp(scene, seed=0)
    assert result.status.value == "REACHED"
    np.testing.assert_array_equal(result.path[0], scene.start)
    np.testing.assert_array_equal(result.path[-1], scene.goal.q)
    assert result.planning_time_s > 0 and result.segments[0][0] == "vamp"
    if scene.robot.first_outside_limits(result.path) is None:
        check = validate_path(scene.robot, scene, result.path)
        assert result.success == check.valid
    else:
        assert not result.success
    again = pv.plan_vamp(scene, seed=0)
    np.testing.assert_array_equal(again.path, result.path)  # deterministic for a seed


def test_vamp_rows_in_the_benchmark() -> None:
    pytest.importorskip("vamp")
    tasks = bench.list_tasks([TABLE, SHELF], "vamp")
    rows = bench.run_benchmark(tasks)
    assert [r["status"] for r in rows] == ["REACHED", "REACHED"]
    for row in rows:
        assert row["success"] == (row["rejected"] is None)
        assert not row["false_success"]


def test_vamps_panda_sits_where_apf3ds_does() -> None:
    """Every sphere of VAMP's Panda touches apf3d's exact meshes at the same configuration
    (a base offset, another joint order or other zero angles would move them off)."""
    vamp = pytest.importorskip("vamp")
    scene = load_scene(TABLE)
    robot = scene.robot
    module = pv.vamp_robot(robot)
    rng = np.random.default_rng(0)
    configs = [scene.start] + [rng.uniform(robot.lower, robot.upper) for _ in range(3)]
    geom, data = robot.collision_model, robot.model.createData()
    gdata = pin.GeometryData(geom)
    for q in configs:
        pin.framesForwardKinematics(robot.model, data, q)  # the fingers are locked in the model
        pin.updateGeometryPlacements(robot.model, data, geom, gdata)
        spheres = [(s.x, s.y, s.z, s.r) for s in module.fk(q.astype(np.float32))]
        assert len(spheres) == module.n_spheres()
        far = 0
        for x, y, z, r in spheres:
            ball = coal.Sphere(float(r) + 0.01)
            where = coal.Transform3s(np.eye(3), np.array([x, y, z]))
            touches = any(coal.collide(o.geometry, coal.Transform3s(
                gdata.oMg[k].rotation, gdata.oMg[k].translation), ball, where,
                coal.CollisionRequest(), coal.CollisionResult())
                for k, o in enumerate(geom.geometryObjects))
            far += not touches
        assert far <= 2, (q, far)
    assert vamp.panda.joint_names() == list(robot.joint_names)


def test_obstacle_conversion_agrees_with_the_exact_check() -> None:
    """A sphere or a box on the hand collides in VAMP and in apf3d; moved 0.4 m sideways off the
    arm, it is free in both; a rotated bar hits only with the right orientation."""
    pytest.importorskip("vamp")
    scene = load_scene(TABLE)
    robot = scene.robot
    module = pv.vamp_robot(robot)
    q = np.asarray(scene.start, dtype=float)
    hand = robot.end_effector_position(q)
    shapes = {
        "ball": dict(type="sphere", radius=0.05),
        "box": dict(type="box", half_extents=np.array([0.04, 0.05, 0.03])),
        "can": dict(type="cylinder", radius=0.03, length=0.14),
        "rod": dict(type="capsule", radius=0.02, length=0.2),
    }
    for name, kw in shapes.items():
        for offset, hit in [(np.zeros(3), True), (np.array([0.0, 0.4, 0.0]), False)]:
            obs = Obstacle(name=name, position=hand + offset, **kw)  # type: ignore[arg-type]
            env = pv.vamp_environment([obs], module)
            vamp_free = bool(module.validate(q.astype(np.float32), env))
            exact = CollisionChecker(robot, [obs], self_collision=False).collides(q)
            assert exact == hit and vamp_free == (not hit), (name, offset)
    # a thin bar 0.15 m beside the hand, long along y: it reaches the hand only if its
    # rotation (90 degrees about z of a bar long along x) is converted right
    side = np.array([0.0, 0.15, 0.0])
    bar = Obstacle(name="bar", type="box", position=hand + side,
                   quaternion_xyzw=np.array([0.0, 0.0, math.sin(math.pi / 4),
                                             math.cos(math.pi / 4)]),
                   half_extents=np.array([0.3, 0.01, 0.01]))
    unrotated = dataclasses.replace(bar, quaternion_xyzw=np.array([0.0, 0.0, 0.0, 1.0]))
    for obs, hit in [(bar, True), (unrotated, False)]:
        env = pv.vamp_environment([obs], module)
        assert bool(module.validate(q.astype(np.float32), env)) == (not hit)
        assert CollisionChecker(robot, [obs], self_collision=False).collides(q) == hit


def test_unsupported_obstacles_are_named() -> None:
    pytest.importorskip("vamp")
    scene = load_scene(TABLE)
    mesh = Obstacle(name="statue", type="mesh", position=np.zeros(3))
    with pytest.raises(InvalidParameter, match="statue.*mesh"):
        pv.vamp_environment([mesh], pv.vamp_robot(scene.robot))
    with pytest.raises(InvalidParameter, match="joint goals only"):
        pv.plan_vamp(dataclasses.replace(scene, goal=dataclasses.replace(
            scene.goal, q=None, position=np.array([0.5, 0.0, 0.5]))))


def test_a_margin_grows_the_obstacles_in_vamps_model() -> None:
    pytest.importorskip("vamp")
    scene = load_scene(TABLE)
    module = pv.vamp_robot(scene.robot)
    q = np.asarray(scene.start, dtype=float).astype(np.float32)
    hand = scene.robot.end_effector_position(scene.start)
    ball = Obstacle(name="ball", type="sphere", position=hand + np.array([0.0, 0.3, 0.0]),
                    radius=0.05)
    assert module.validate(q, pv.vamp_environment([ball], module))
    assert not module.validate(q, pv.vamp_environment([ball], module, margin=0.3))
    with pytest.raises(InvalidParameter, match="margin"):
        pv.vamp_environment([ball], module, margin=-0.01)


def test_vamp_exact_returns_exact_paths() -> None:
    pytest.importorskip("vamp")
    pytest.importorskip("ompl")
    for path in (TABLE, SHELF):
        scene = load_scene(path)
        result = pv.plan_vamp_exact(scene, seed=0)
        assert result.success
        assert validate_path(scene.robot, scene, result.path, 0.005).valid
        assert result.segments[0][1] == 0 and result.segments[-1][2] == len(result.path) - 1
        assert {name for name, _, _ in result.segments} <= {"vamp", "rrtconnect"}


def test_vamps_cuboid_axes_are_the_obstacles_axes() -> None:
    vamp = pytest.importorskip("vamp")
    quat = np.array([0.2, -0.4, 0.7, 0.5]) / np.linalg.norm([0.2, -0.4, 0.7, 0.5])
    obs = Obstacle(name="b", type="box", position=np.zeros(3), quaternion_xyzw=quat,
                   half_extents=np.ones(3))
    cub = vamp.Cuboid([0.0, 0.0, 0.0], pv.euler_xyz(obs), [1.0, 1.0, 1.0])
    axes = np.array([[cub.axis_1_x, cub.axis_1_y, cub.axis_1_z],
                     [cub.axis_2_x, cub.axis_2_y, cub.axis_2_z],
                     [cub.axis_3_x, cub.axis_3_y, cub.axis_3_z]]).T
    np.testing.assert_allclose(axes, obs.placement.rotation, atol=1e-6)  # VAMP stores floats
