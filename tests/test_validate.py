"""Tests of apf3d.collision.validate: dense path validation on the exact geometry (Panda)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from apf3d.collision.validate import RESOLUTION, CollisionChecker, validate_path
from apf3d.exceptions import DimensionMismatch, InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.problems.loading import scene_from_dict
from apf3d.problems.scene import Scene
from apf3d.result import Collision, Validation

READY = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]  # hand at about (0.31, 0, 0.49)


def ready(joint1: float) -> np.ndarray:
    """The ready pose turned by ``joint1`` about the base."""
    return np.array([joint1, *READY[1:]])


# A configuration whose forearm folds onto the base: q4 near its lower limit (-3.0718) and q6 at
# the extreme 0 (its lower limit is -0.0175); nothing but the robot itself is hit.
SELF_COLLIDING = np.array([0.0, 0.5, 0.0, -3.0, 0.0, 0.0, 0.0])

WALL = {"name": "wall", "type": "box", "position": [0.3, 0.0, 0.45],
        "half_extents": [0.06, 0.005, 0.1]}  # 1 cm thin, in the hand's way at joint1 = 0
FAR = {"name": "far_ball", "type": "sphere", "position": [2.0, 2.0, 2.0], "radius": 0.1}


def make_scene(obstacles: list[dict[str, Any]], start: np.ndarray, goal: np.ndarray,
               **extra: Any) -> Scene:
    return scene_from_dict({"name": "validate", "robot": "panda", "start": list(start),
                            "goal": {"q": list(goal)}, "obstacles": obstacles, **extra})


@pytest.fixture(scope="module")
def wall_scene() -> Scene:
    return make_scene([WALL, FAR], ready(-0.8), ready(0.6))


def test_thin_box_between_two_free_rows_is_caught_by_interpolation(wall_scene: Scene) -> None:
    robot = wall_scene.robot
    path = np.array([ready(-0.8), ready(-0.6), ready(0.6)])
    for row in path:  # every row is free on its own ...
        assert validate_path(robot, wall_scene, row[None, :]).valid
    # ... and the motion between them is certified too: with only the rows sampled, the
    # certification still finds the wall between rows 1 and 2
    coarse = validate_path(robot, wall_scene, path, resolution=10.0)
    assert not coarse.valid and coarse.checks > 3
    assert coarse.collision is not None and coarse.collision.step == 2
    assert coarse.collision.other == "wall"
    assert CollisionChecker(robot, wall_scene.obstacles).first_collision(coarse.collision.q)
    # without obstacles in the way the rows alone are certified free
    assert validate_path(robot, make_scene([FAR], path[0], path[-1]), path, resolution=10.0).valid

    result = validate_path(robot, wall_scene, path)

    assert not result.valid
    hit = result.collision
    assert isinstance(hit, Collision)
    assert hit.step == 2  # between rows 1 and 2
    assert hit.link in {"panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_link7"}
    assert hit.other == "wall" and not hit.self_collision
    assert str(hit) == f"step 2: link {hit.link} collides with obstacle wall"
    assert -0.6 < hit.q[0] < 0.6
    np.testing.assert_array_equal(hit.q[1:], READY[1:])
    assert CollisionChecker(robot, wall_scene.obstacles).first_collision(hit.q) == (
        hit.link, "wall", False)
    # the check stops at the first collision: 1 + 20 (row 1) + some of the 120 of row 2
    assert 21 < result.checks < 1 + 20 + 120


def test_obstacles_can_be_given_as_a_list(wall_scene: Scene) -> None:
    path = np.array([ready(-0.6), ready(0.6)])
    assert not validate_path(wall_scene.robot, list(wall_scene.obstacles), path).valid
    assert validate_path(wall_scene.robot, [], path).valid


def test_free_path_counts_the_interpolated_configurations(wall_scene: Scene) -> None:
    assert RESOLUTION == 0.01
    q = ready(-0.8)
    step1 = q + [-0.25, 0, 0, 0, 0, 0, 0]  # 25 checks
    step2 = step1 + [0, 0.05, 0, 0, 0, -0.03, 0]  # 5 checks (largest joint motion 0.05)
    path = np.array([q, step1, step2, step2])  # a repeated row is checked once

    result = validate_path(wall_scene.robot, wall_scene, path)

    assert result == Validation(True, 1 + 25 + 5 + 1)
    assert result.collision is None
    coarse = validate_path(wall_scene.robot, wall_scene, path, resolution=0.05)
    assert coarse.checks == 1 + 5 + 1 + 1
    assert validate_path(wall_scene.robot, wall_scene, path[:1]).checks == 1
    assert validate_path(wall_scene.robot, wall_scene, path.tolist()).valid  # lists are fine


def test_self_collision_is_detected_or_ignored(wall_scene: Scene) -> None:
    robot = wall_scene.robot
    far = wall_scene.obstacles[1:]
    hit = CollisionChecker(robot, far, self_collision=True).first_collision(SELF_COLLIDING)
    assert hit is not None and hit[2]  # a self-collision ...
    assert hit[0] in robot.link_names and hit[1] in robot.link_names
    assert CollisionChecker(robot, far, self_collision=False).first_collision(
        SELF_COLLIDING) is None  # ... and nothing else
    path = np.array([READY, SELF_COLLIDING])

    result = validate_path(robot, far, path, self_collision=True)

    assert not result.valid
    assert result.collision is not None and result.collision.self_collision
    assert result.collision.step == 1
    assert result.collision.other in robot.link_names
    assert " collides with link " in str(result.collision)
    ignored = validate_path(robot, far, path, self_collision=False)
    assert ignored.valid and ignored.collision is None
    largest = float(np.max(np.abs(SELF_COLLIDING - READY)))  # q6: 1.571 rad
    assert ignored.checks == 1 + math.ceil(largest / RESOLUTION) == 159


@pytest.mark.parametrize(("path", "message"), [
    (np.zeros(7), r"path must have shape \(N, 7\), got \(7,\)"),
    (np.zeros((3, 6)), r"path must have shape \(N, 7\), got \(3, 6\)"),
    (np.zeros((0, 7)), r"path must have shape \(N, 7\), got \(0, 7\)"),
    (np.zeros((2, 7, 1)), r"path must have shape \(N, 7\), got \(2, 7, 1\)"),
])
def test_bad_path_shape(wall_scene: Scene, path: np.ndarray, message: str) -> None:
    with pytest.raises(DimensionMismatch, match=message):
        validate_path(wall_scene.robot, wall_scene, path)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_path(wall_scene: Scene, bad: float) -> None:
    path = np.array([ready(-0.8), ready(-0.7)])
    path[1, 3] = bad
    with pytest.raises(InvalidParameter, match="path has non-finite values"):
        validate_path(wall_scene.robot, wall_scene, path)


@pytest.mark.parametrize("resolution", [0.0, -0.01])
def test_non_positive_resolution(wall_scene: Scene, resolution: float) -> None:
    path = np.array([ready(-0.8), ready(-0.7)])
    with pytest.raises(InvalidParameter,
                       match=rf"resolution must be within \[1e-06, 1e\+06\] rad, got {resolution}"):
        validate_path(wall_scene.robot, wall_scene, path, resolution=resolution)


def test_nan_resolution(wall_scene: Scene) -> None:
    path = np.array([ready(-0.8), ready(-0.7)])
    with pytest.raises(InvalidParameter, match="resolution must be"):
        validate_path(wall_scene.robot, wall_scene, path, resolution=math.nan)


# ----------------------------------------------------------------------------- mesh obstacles
def test_mesh_obstacle_collides_as_exact_geometry(tmp_path: Path) -> None:
    """A BVH mesh obstacle (an OBJ cube of half side 5 cm) around the hand is found (the start
    and goal checks at load: tests/test_checks.py)."""
    corners = [[(1 if i & b else -1) * 0.05 for b in (1, 2, 4)] for i in range(8)]
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    lines = ["v {} {} {}".format(*c) for c in corners]
    lines += [f"f {a + 1} {b + 1} {c + 1}\nf {a + 1} {c + 1} {d + 1}" for a, b, c, d in quads]
    (tmp_path / "cube.obj").write_text("\n".join(lines) + "\n")
    cube = {"name": "cube", "type": "mesh", "file": "cube.obj", "position": [0.31, 0.0, 0.49]}
    scene = scene_from_dict({"name": "m", "robot": "panda", "start": list(ready(-0.8)),
                             "goal": {"q": READY}, "obstacles": [cube]},
                            file=tmp_path / "m.toml", check_collisions=False)
    assert isinstance(scene.obstacles[0], Obstacle)
    result = validate_path(scene.robot, scene, np.array([ready(-0.8), READY]))
    assert not result.valid and result.collision.other == "cube"


def test_validate_path_takes_anything_with_obstacles(wall_scene: Scene) -> None:
    """validate_path reads ``.obstacles`` of any object (a Protocol: the collision layer does
    not import the problems')."""

    class Holder:
        obstacles = wall_scene.obstacles

    path = np.array([ready(-0.6), ready(0.6)])
    held = validate_path(wall_scene.robot, Holder(), path)
    assert not held.valid and held.collision.other == "wall"
    assert str(held.collision) == str(validate_path(wall_scene.robot, wall_scene, path).collision)


def test_broad_phase_agrees_with_every_pair(panda):
    """The AABB-tree check gives the same answer as checking every pair of one pinocchio
    GeometryModel holding the robot and the obstacles, and names a colliding pair."""
    import pinocchio as pin

    from apf3d.collision.validate import CollisionChecker

    rng = np.random.default_rng(2)
    obstacles = [Obstacle(name=f"b{i}", type="box", position=p,
                          half_extents=rng.uniform(0.02, 0.15, 3))
                 for i, p in enumerate(rng.uniform([0.2, -0.5, 0.0], [0.8, 0.5, 1.0], (10, 3)))]
    checker = CollisionChecker(panda, obstacles)
    every = pin.GeometryModel(panda.collision_model)
    every.removeAllCollisionPairs()
    n_robot = len(panda.collision_model.geometryObjects)
    for obs in obstacles:
        every.addGeometryObject(pin.GeometryObject(obs.name, 0, 0, obs.placement,
                                                   obs.geometry()))
    for r in range(n_robot):
        for o in range(n_robot, n_robot + len(obstacles)):
            every.addCollisionPair(pin.CollisionPair(r, o))
    for a, b in panda.self_pairs:
        every.addCollisionPair(pin.CollisionPair(a, b))
    every_data = pin.GeometryData(every)
    data = panda.model.createData()
    hits = 0
    for q in rng.uniform(panda.lower, panda.upper, size=(150, panda.nq)):
        expected = pin.computeCollisions(panda.model, data, every, every_data, q, False)
        assert checker.collides(q) == bool(expected)
        hit = checker.first_collision(q)
        assert (hit is not None) == bool(expected)
        if hit is not None:
            names = [*panda.link_names, *(o.name for o in obstacles)]
            pairs = {(names[cp.first], names[cp.second])
                     for cp, res in zip(every.collisionPairs, every_data.collisionResults,
                                        strict=True) if res.isCollision()}
            assert hit[:2] in pairs
        hits += bool(expected)
    assert 10 < hits < 140


def test_the_motion_between_samples_is_certified(wall_scene: Scene) -> None:
    """Random short motions near the thin wall, both ends free: whenever exact checks every
    2e-4 rad find a collision, validate_path finds one too, even with only the two rows
    sampled (the certification between samples); a free motion is never called colliding
    (every reported collision is an exactly checked configuration on the motion)."""
    robot = wall_scene.robot
    checker = CollisionChecker(robot, wall_scene.obstacles)
    rng = np.random.default_rng(7)
    hits = frees = 0
    while hits + frees < 20:
        side = rng.uniform(0.05, 0.3)  # across the wall (joint 1 through 0) or beside it
        a, b = (-side, side) if rng.random() < 0.5 else (side, side + rng.uniform(-0.1, 0.1))
        qa = np.clip(ready(a) + rng.normal(0.0, 0.1, 7), robot.lower, robot.upper)
        qb = np.clip(ready(b) + rng.normal(0.0, 0.1, 7), robot.lower, robot.upper)
        if checker.collides(qa) or checker.collides(qb):
            continue
        n = int(np.ceil(np.max(np.abs(qb - qa)) / 2e-4))
        dense = any(checker.collides(qa + (qb - qa) * k / n) for k in range(1, n))
        result = validate_path(robot, wall_scene, np.array([qa, qb]), resolution=10.0)
        assert result.valid == (not dense)
        if dense:
            assert result.collision is not None
            assert checker.collides(result.collision.q)
        hits += dense
        frees += not dense
    assert hits >= 5 and frees >= 5


def test_the_validation_profile_compares_sampled_and_certified(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from apf3d import cli
    from apf3d.tools.validation_profile import format_validation, profile_validation

    data = Path(__file__).parent / "data" / "golden_panda.json"
    rows = profile_validation([data], every=3, repeats=1)
    assert rows and all(r["set"] == "golden_panda" for r in rows)
    for r in rows:  # the certification only adds checks; a path it passes the samples pass
        assert r["certified_checks"] >= r["sampled_checks"]
        assert r["sampled_valid"] or not r["certified_valid"]
    table = format_validation(rows)
    assert table.splitlines()[0].split()[:3] == ["set", "paths", "sampled"]
    assert table.splitlines()[-1].split()[0] == "all"
    out = tmp_path / "P.json"
    assert cli.main(["profile", "--validation", str(data), "--every", "6",
                     "--out", str(out)]) == 0
    assert "certified ms" in capsys.readouterr().out and out.stat().st_size > 0
