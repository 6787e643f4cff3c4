"""Sensed obstacles: point clouds and depth images in the loader, the planner's distances, the
validator, the CLI (cloudify, bench --verify-against, profile --points) and the reactive loop."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin
import pytest

from apf3d import Robot
from apf3d.collision.distance import DistanceModel
from apf3d.collision.validate import CollisionChecker, validate_path
from apf3d.exceptions import InvalidParameter, SceneError
from apf3d.geometry.camera import quaternion_matrix
from apf3d.geometry.obstacle import SELF_FILTER_MARGIN, Obstacle
from apf3d.geometry.raycast import render_depth
from apf3d.planning.apf import plan
from apf3d.planning.reactive import ReactiveController
from apf3d.problems.loading import load_problem_set, load_scene, scene_from_dict
from apf3d.problems.scene import Goal, Scene
from apf3d.problems.sensors import write_depth_png, write_points

START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
GOAL = [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785]
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
INTRINSICS = [120.0, 120.0, 80.0, 60.0]
#: the camera: 1.6 m in front of the robot, looking back at it (optical z towards -x)
CAMERA_POSITION = np.array([1.6, 0.0, 0.5])
CAMERA_ROTATION = np.column_stack([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


def box_points(centre: list[float], half: list[float], spacing: float = 0.02) -> np.ndarray:
    """Points on the surface of an axis-aligned box."""
    from apf3d.geometry.surface import box_surface

    return box_surface(np.asarray(half, dtype=float), spacing) + np.asarray(centre)


def scene_data(obstacles: list[dict[str, Any]]) -> dict[str, Any]:
    return {"name": "cloudy", "robot": "panda", "start": START, "goal": {"q": GOAL},
            "obstacles": obstacles}


TABLE = box_points([0.6, 0.0, 0.1], [0.3, 0.6, 0.1])


# ---------------------------------------------------------------------------- the loader
def test_toml_scene_with_a_cloud_file_and_inline_points(tmp_path: Path) -> None:
    write_points(tmp_path / "scan.ply", TABLE - [0.0, 0.0, 0.05])
    (tmp_path / "scene.toml").write_text(f"""name = "cloudy"
robot = "panda"
start = {START}
[goal]
q = {GOAL}
[[obstacles]]
name = "table"
type = "pointcloud"
file = "scan.ply"
position = [0.0, 0.0, 0.05]
point_radius = 0.008
[[obstacles]]
name = "dots"
type = "pointcloud"
points = [[0.3, -0.5, 0.5], [0.3, -0.5, 0.55]]
""")
    scene = load_scene(tmp_path / "scene.toml")
    table, dots = scene.obstacles
    assert table.is_cloud and table.point_radius == 0.008
    np.testing.assert_allclose(table.points, TABLE.astype(np.float32), atol=1e-6)  # world
    assert table.to_dict()["file"] == str((tmp_path / "scan.ply").resolve())
    assert dots.to_dict()["points"] == [[0.3, -0.5, 0.5], [0.3, -0.5, 0.55]]
    again = scene_from_dict({**scene_data([table.to_dict(), dots.to_dict()])}, tmp_path / "x")
    np.testing.assert_array_equal(again.obstacles[0].points, table.points)
    np.testing.assert_array_equal(again.obstacles[1].points, dots.points)


def test_problem_set_cloud_file_is_relative_to_the_set(tmp_path: Path) -> None:
    (tmp_path / "sets" / "clouds").mkdir(parents=True)
    write_points(tmp_path / "sets" / "clouds" / "p.npy", TABLE)
    data = {"format": "problem-set/1", "robot": "panda", "joint_names": JOINTS,
            "problems": [{"name": "p", "start": START, "goal": GOAL, "obstacles": [
                {"name": "cloud", "type": "pointcloud", "file": "clouds/p.npy",
                 "quaternion_xyzw": [0, 0, 0, 1]}]}]}
    (tmp_path / "sets" / "s.json").write_text(json.dumps(data))
    (scene,) = load_problem_set(tmp_path / "sets" / "s.json")
    np.testing.assert_array_equal(scene.obstacles[0].points, TABLE)


def _write(tmp_path: Path, name: str, data: bytes | np.ndarray) -> str:
    path = tmp_path / name
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        np.save(path, data)
    return name


PLY_HEAD = b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n" \
    b"property float y\nproperty float z\nend_header\n"


@pytest.mark.parametrize(("obstacle", "key", "reason"), [
    ({"points": []}, "obstacles[0].points", "empty"),
    ({"points": [[0, 0, 0], [0, float("nan"), 1]]}, "obstacles[0].points[1][1]", "finite"),
    ({"points": [[0, 0]]}, "obstacles[0].points[0]", "3 numbers"),
    ({"file": "nan.npy"}, "obstacles[0].file", "NaN or infinite"),
    ({"file": "empty.npy"}, "obstacles[0].file", "empty"),
    ({"file": "liar.ply"}, "obstacles[0].file", "bytes"),
    ({"file": "huge.ply"}, "obstacles[0].file", "limit"),
    ({"file": "missing.ply"}, "obstacles[0].file", "not found"),
    ({"file": "scan.xyz"}, "obstacles[0].file", "format"),
    ({"file": "nan.npy", "points": [[0, 0, 0]]}, "obstacles[0]", "exactly one"),
    ({}, "obstacles[0]", "exactly one"),
    ({"points": [[1, 1, 1]], "point_radius": -0.1}, "obstacles[0].point_radius", ">= 0"),
    ({"points": [[1, 1, 1]], "velocity": [0, 0, 1]}, "obstacles[0].velocity", "unknown key"),
    ({"points": [[1, 1, 1]], "quaternion_xyzw": [0, 0, 0, 0]},
     "obstacles[0].quaternion_xyzw", "zero"),
    ({"points": [[1e9, 1, 1]]}, "obstacles[0].points[0]", "bounds"),
])
def test_bad_clouds_are_scene_errors(tmp_path: Path, obstacle: dict[str, Any], key: str,
                                     reason: str) -> None:
    _write(tmp_path, "nan.npy", np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
    _write(tmp_path, "empty.npy", np.zeros((0, 3)))
    _write(tmp_path, "liar.ply", PLY_HEAD + b"\0" * 24)
    _write(tmp_path, "huge.ply", PLY_HEAD.replace(b"1000", b"99999999999"))
    _write(tmp_path, "scan.xyz", b"0 0 0\n")
    item = {"name": "c", "type": "pointcloud", **obstacle}
    with pytest.raises(SceneError) as err:
        scene_from_dict(scene_data([item]), tmp_path / "scene.toml")
    assert err.value.key == key and err.value.file == str(tmp_path / "scene.toml")
    assert reason in err.value.reason


@pytest.mark.parametrize(("obstacle", "key", "reason"), [
    ({"intrinsics": [100, 100, 80]}, "obstacles[0].intrinsics", "4 numbers"),
    ({"intrinsics": [0, 100, 80, 60]}, "obstacles[0].intrinsics[0]", "> 0"),
    ({"intrinsics": [100, -1, 80, 60]}, "obstacles[0].intrinsics[1]", "> 0"),
    ({"file": "int.npy"}, "obstacles[0].file", "float"),
    ({"file": "cube.npy"}, "obstacles[0].file", "2-D"),
    ({"file": "far.npy", "max_range": 1.0}, "obstacles[0].file", "no point left"),
    ({"max_range": 0}, "obstacles[0].max_range", "positive"),
    ({"file": None}, "obstacles[0].file", "missing"),
    ({"intrinsics": None}, "obstacles[0].intrinsics", "missing"),
    ({"stride": 0}, "obstacles[0].stride", ">= 1"),
])
def test_bad_depth_images_are_scene_errors(tmp_path: Path, obstacle: dict[str, Any], key: str,
                                           reason: str) -> None:
    _write(tmp_path, "ok.npy", np.full((12, 16), 2.0))
    _write(tmp_path, "int.npy", np.full((12, 16), 2, dtype=np.int32))
    _write(tmp_path, "cube.npy", np.full((2, 12, 16), 2.0))
    _write(tmp_path, "far.npy", np.full((12, 16), 3.0))
    item = {"name": "d", "type": "depth", "file": "ok.npy", "intrinsics": INTRINSICS,
            "position": CAMERA_POSITION.tolist(), **obstacle}
    item = {k: v for k, v in item.items() if v is not None}
    with pytest.raises(SceneError) as err:
        scene_from_dict(scene_data([item]), tmp_path / "scene.toml")
    assert err.value.key == key
    assert reason in err.value.reason


def test_python_api_refuses_bad_clouds() -> None:
    with pytest.raises(InvalidParameter, match="at least one"):
        Obstacle.point_cloud(np.zeros((0, 3)))
    with pytest.raises(InvalidParameter, match="finite"):
        Obstacle.point_cloud(np.array([[0.0, np.inf, 0.0]]))
    with pytest.raises(InvalidParameter, match="shape"):
        Obstacle.point_cloud(np.zeros((4, 2)))
    moving = Obstacle(name="c", type="pointcloud", position=np.zeros(3), points=TABLE,
                      velocity=np.array([0.0, 0.0, 1.0]))
    with pytest.raises(InvalidParameter, match="static"):
        DistanceModel(Robot.from_example("planar3"), [moving])
    with pytest.raises(InvalidParameter, match="no coal shape"):
        Obstacle.point_cloud(TABLE).geometry()


def test_sensor_frame_is_applied() -> None:
    quat = [0.0, 0.0, np.sin(0.25), np.cos(0.25)]
    obs = Obstacle.point_cloud(TABLE, position=[1.0, 2.0, 3.0], quaternion_xyzw=quat)
    np.testing.assert_allclose(obs.points, TABLE @ quaternion_matrix(quat).T + [1.0, 2.0, 3.0])
    assert obs.cloud is obs.cloud  # built once


# ---------------------------------------------------------------------------- depth images
def robot_as_shapes(robot: Robot, q: np.ndarray) -> list[tuple]:
    """The links' bounding capsules as cylinders and end spheres, for the ray caster."""
    a, b, r = robot.link_capsules(q)
    shapes: list[tuple] = []
    for ak, bk, rk in zip(a, b, r, strict=True):
        u = bk - ak
        length = float(np.linalg.norm(u))
        shapes += [("sphere", np.eye(3), ak, [rk]), ("sphere", np.eye(3), bk, [rk])]
        if length > 1e-9:
            z = u / length
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            rot = np.column_stack([x, np.cross(z, x), z])
            shapes.append(("cylinder", rot, 0.5 * (ak + bk), [rk, length]))
    return shapes


def test_depth_image_of_the_robot_is_self_filtered(panda: Robot, tmp_path: Path) -> None:
    q = np.array(START)
    wall = ("box", np.eye(3), np.array([-0.6, 0.0, 0.5]), [0.05, 1.5, 1.5])
    depth = render_depth([wall, *robot_as_shapes(panda, q)], 160, 120, INTRINSICS,
                         CAMERA_ROTATION, CAMERA_POSITION)
    wall_only = render_depth([wall], 160, 120, INTRINSICS, CAMERA_ROTATION, CAMERA_POSITION)
    assert (np.abs(depth - wall_only) > 1e-6).sum() > 500  # the arm is in the picture
    pose = (CAMERA_POSITION, _quaternion(CAMERA_ROTATION))
    raw = Obstacle.depth_image(depth, INTRINSICS, pose)
    assert CollisionChecker(panda, [raw]).collides(q)  # unfiltered, the arm sees itself
    seen = Obstacle.depth_image(depth, INTRINSICS, pose, robot=panda, q=q)
    assert not CollisionChecker(panda, [seen]).collides(q)
    a, b, r = panda.link_capsules(q)
    for ak, bk, rk in zip(a, b, r, strict=True):  # nothing left within capsule + margin
        u = bk - ak
        t = np.clip((seen.points - ak) @ u / max(u @ u, 1e-18), 0, 1)
        gap = np.linalg.norm(seen.points - ak - t[:, None] * u, axis=1) - rk
        assert gap.min() > SELF_FILTER_MARGIN - 1e-9
    on_wall = np.abs(seen.points[:, 0] + 0.55) < 1e-6
    assert on_wall.sum() >= 0.9 * (wall_only > 0).sum() - (depth != wall_only).sum()
    # the same image as a scene file: 16-bit PNG in millimetres, filtered at the start
    write_depth_png(tmp_path / "d.png", depth)
    item = {"name": "cam", "type": "depth", "file": "d.png", "intrinsics": INTRINSICS,
            "position": pose[0].tolist(), "quaternion_xyzw": pose[1].tolist()}
    scene = scene_from_dict(scene_data([item]), tmp_path / "scene.toml")  # start collision-free
    assert scene.obstacles[0].to_dict()["type"] == "depth"
    again = scene_from_dict(scene_data([scene.obstacles[0].to_dict()]), tmp_path / "x.toml")
    np.testing.assert_array_equal(again.obstacles[0].points, scene.obstacles[0].points)


def _quaternion(rotation: np.ndarray) -> np.ndarray:
    quat = pin.Quaternion(rotation)
    return np.array([quat.x, quat.y, quat.z, quat.w])


# ---------------------------------------------------------------------------- distances
def random_cloud_near(robot: Robot, q: np.ndarray, rng: np.random.Generator, n: int = 3000,
                      gaps: tuple[float, float] = (-0.02, 0.15), link: int | None = None
                      ) -> np.ndarray:
    """Points scattered around the links' bounding capsules at ``q`` (``gaps`` m outside; one
    link's only when ``link`` is given)."""
    a, b, r = robot.link_capsules(q)
    k = rng.integers(len(a), size=n) if link is None else np.full(n, link)
    t = rng.uniform(size=(n, 1))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    gap = rng.uniform(*gaps, size=(n, 1))
    return a[k] + t * (b[k] - a[k]) + direction * (r[k][:, None] + gap)


def exact_link_distances(robot: Robot, obstacle: Obstacle, q: np.ndarray, cutoff: float
                         ) -> np.ndarray:
    """Exact ball-to-hull distance of every link (closed form of the validator's module)."""
    data = robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(robot.model, data, robot.collision_model, gdata, q)
    return np.array([obstacle.cloud.distance_to_shape(shape, (gdata.oMg[g].rotation,
                                                              gdata.oMg[g].translation),
                                                      cutoff)[0]
                     for g, shape in enumerate(robot.distance_shapes)])


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_planner_distances_match_the_exact_link_distances(name: str) -> None:
    """Separated pairs: the planner's distance is the exact ball-to-hull distance (GJK, to
    1e-9 m); penetrating ones are reported no shallower than the exact depth; every link within
    the influence distance has its contact; the cloud rows are bit-identical whatever was asked
    before."""
    robot = Robot.from_example(name)
    rng = np.random.default_rng(3)
    for trial in range(6):
        q = rng.uniform(robot.lower, robot.upper)
        obstacle = Obstacle.point_cloud(random_cloud_near(robot, q, rng),
                                        point_radius=0.004 * trial)
        dm = DistanceModel(robot, [obstacle], influence_distance=0.1)
        dm.update(q)
        contacts = dm.contacts()
        exact = exact_link_distances(robot, obstacle, q, 0.3)
        env = ~contacts.is_self
        got = dict(zip(contacts.pair[env].tolist(), contacts.distance[env].tolist(),
                       strict=True))
        for g, d in enumerate(exact):
            if d <= 0.1 - 1e-9:
                assert g in got, (name, trial, g, d)
            if g not in got:
                continue
            if d > 1e-4:
                assert abs(got[g] - d) <= 1e-9, (name, trial, g, got[g], d)
            else:
                assert got[g] <= d + 1e-12
        normals = contacts.normal[env]
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, rtol=1e-9)
        other = DistanceModel(robot, [obstacle], influence_distance=0.1)
        other.update(rng.uniform(robot.lower, robot.upper))
        other.contacts()
        other.update(q)
        again = other.contacts()  # the cloud rows (the self pairs' GJK is warm-started)
        for field in ("distance", "point", "other", "normal", "pair"):
            np.testing.assert_array_equal(getattr(again, field)[~again.is_self],
                                          getattr(contacts, field)[env])


def test_planner_distances_near_a_dense_surface_match_the_exact_ones(panda: Robot) -> None:
    """The best-first search near dense surfaces (thousands of points within the influence
    distance, so its heap grows): every link's distance is the exact ball-to-hull one (to
    1e-9 m) when separated, and no shallower than the exact depth when not."""
    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(5):
        q = rng.uniform(panda.lower, panda.upper)
        a, b, r = panda.link_capsules(q)
        k = int(rng.integers(2, len(a)))
        centre = 0.5 * (a[k] + b[k]) + rng.uniform(-0.05, 0.05, 3)
        cloud = box_points(centre.tolist(), [0.12, 0.12, 0.12], 0.006)  # ~4000 points
        obstacle = Obstacle.point_cloud(cloud, point_radius=0.003)
        dm = DistanceModel(panda, [obstacle], influence_distance=0.1)
        dm.update(q)
        contacts = dm.contacts()
        exact = exact_link_distances(panda, obstacle, q, 0.3)
        env = ~contacts.is_self
        got = dict(zip(contacts.pair[env].tolist(), contacts.distance[env].tolist(),
                       strict=True))
        for g, d in enumerate(exact):
            if d <= 0.1 - 1e-9:
                assert g in got, (g, d)
            if g in got:
                checked += 1
                if d > 1e-4:
                    assert abs(got[g] - d) <= 1e-9, (g, got[g], d)
                else:
                    assert got[g] <= d + 1e-12, (g, got[g], d)
    assert checked >= 10


def test_clouds_mix_with_primitives(panda: Robot) -> None:
    q = np.array(START)
    ball = Obstacle(name="ball", type="sphere", position=np.array([0.45, 0.0, 0.6]), radius=0.05)
    cloud = Obstacle.point_cloud(box_points([0.35, 0.15, 0.5], [0.03, 0.03, 0.03], 0.01))
    both = DistanceModel(panda, [ball, cloud])
    alone = DistanceModel(panda, [ball])
    for dm in (both, alone):
        dm.update(q)
    c_both, c_ball = both.contacts(), alone.contacts()
    ball_rows = ~c_both.is_self & (c_both.pair % 2 == 0)
    np.testing.assert_array_equal(c_both.distance[ball_rows], c_ball.distance[~c_ball.is_self])
    assert (c_both.pair[~c_both.is_self] % 2 == 1).any()
    flags = c_both.is_self.tolist()
    assert flags == sorted(flags)  # robot-robot pairs last


# ---------------------------------------------------------------------------- validation
@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_validation_never_misses_a_point(name: str) -> None:
    """The checker against a brute-force coal sphere-vs-mesh check of every point and link."""
    robot = Robot.from_example(name)
    rng = np.random.default_rng(5)
    gm = robot.collision_model
    hits = 0
    for _ in range(16):
        q = rng.uniform(robot.lower, robot.upper)
        pts = random_cloud_near(robot, q, rng, n=8, gaps=(-0.03, 0.02),
                                link=int(rng.integers(len(gm.geometryObjects))))
        obstacle = Obstacle.point_cloud(pts, point_radius=0.01)
        data = robot.model.createData()
        gdata = pin.GeometryData(gm)
        pin.updateGeometryPlacements(robot.model, data, gm, gdata, q)
        ball = coal.Sphere(0.01)
        brute = None
        for g, obj in enumerate(gm.geometryObjects):
            link = coal.Transform3s(gdata.oMg[g].rotation, gdata.oMg[g].translation)
            for p in pts:
                result = coal.CollisionResult()
                if coal.collide(obj.geometry, link, ball, coal.Transform3s(np.eye(3), p),
                                coal.CollisionRequest(), result):
                    brute = robot.link_names[g]
                    break
            if brute:
                break
        checker = CollisionChecker(robot, [obstacle], self_collision=False)
        assert checker.collides(q) == (brute is not None)
        first = checker.first_collision(q)
        assert (first[0] if first else None) == brute  # the same first link
        hits += brute is not None
    assert 0 < hits < 16  # both outcomes were exercised


def test_validation_of_a_link_deep_in_a_dense_cloud(panda: Robot) -> None:
    """A link inside a block of points (many balls wholly inside its mesh, which meet no
    triangle): the checker agrees with a brute-force coal sphere-vs-mesh check of every point,
    whatever order it tries them in."""
    gm = panda.collision_model
    rng = np.random.default_rng(8)
    q = np.array(START)
    data = panda.model.createData()
    gdata = pin.GeometryData(gm)
    pin.updateGeometryPlacements(panda.model, data, gm, gdata, q)
    ball = coal.Sphere(0.004)
    answers = set()
    for g in (3, 5):
        centre = gdata.oMg[g].translation
        grid = np.stack(np.meshgrid(*[np.arange(-0.06, 0.061, 0.012)] * 3), -1).reshape(-1, 3)
        for shift in (0.0, 0.2):
            pts = centre + grid + rng.normal(0.0, 1e-4, grid.shape) + [shift, 0.0, 0.0]
            obstacle = Obstacle.point_cloud(pts, point_radius=0.004)
            brute = None
            for h, obj in enumerate(gm.geometryObjects):
                link = coal.Transform3s(gdata.oMg[h].rotation, gdata.oMg[h].translation)
                if any(coal.collide(obj.geometry, link, ball, coal.Transform3s(np.eye(3), p),
                                    coal.CollisionRequest(), coal.CollisionResult())
                       for p in pts):
                    brute = panda.link_names[h]
                    break
            checker = CollisionChecker(panda, [obstacle], self_collision=False)
            first = checker.first_collision(q)
            assert (first[0] if first else None) == brute, (g, shift)
            answers.add(brute is None)
    assert answers == {True, False}


def test_planned_cloud_scene_validates_against_the_primitives(panda: Robot) -> None:
    box = {"name": "crate", "type": "box", "position": [0.5, -0.25, 0.3],
           "half_extents": [0.1, 0.15, 0.05]}
    primitive = scene_from_dict(scene_data([box]))
    pts = box_points(box["position"], box["half_extents"], 0.01)
    cloud = Scene(name="c", robot=panda, start=primitive.start, goal=primitive.goal,
                  obstacles=(Obstacle.point_cloud(pts, point_radius=0.0075),))
    result = plan(cloud)
    assert result.success
    assert validate_path(panda, cloud, result.path).valid
    assert validate_path(panda, primitive, result.path).valid


# ---------------------------------------------------------------------------- reactive loop
def test_reactive_controller_takes_a_new_cloud_each_period(panda: Robot) -> None:
    base = box_points([0.5, -0.4, 0.5], [0.05, 0.05, 0.05], 0.01)
    cloud = Obstacle.point_cloud(base, name="camera")
    controller = ReactiveController(panda, Goal(q=np.array(GOAL)), [cloud], rate_hz=30.0)
    field = controller.field
    q = np.array(START)
    clearances = []
    for k in range(4):
        frame = Obstacle.point_cloud(base + [0.0, 0.1 * k, 0.0], name="camera")
        q = q + controller.step(q, [frame]) * controller.period
        assert controller.field is field  # the robot's geometry is never rebuilt
        clearances.append(controller.last_clearance)
    fresh = DistanceModel(panda, [Obstacle.point_cloud(base + [0.0, 0.1 * 3, 0.0])])
    fresh.update(q)
    moved = field.distance
    moved.update(q)
    np.testing.assert_array_equal(moved.contacts().distance, fresh.contacts().distance)
    assert all(c > 0 for c in clearances)


# ---------------------------------------------------------------------------- the CLI
def run_cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "apf3d.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=600)


def test_cli_cloudify_and_bench_verify_against(tmp_path: Path) -> None:
    original = tmp_path / "tiny.json"
    crate = {"name": "crate", "type": "box", "position": [0.5, -0.25, 0.3],
             "quaternion_xyzw": [0, 0, 0, 1], "half_extents": [0.1, 0.15, 0.05]}
    table = {"name": "table", "type": "box", "position": [0.6, 0.0, -0.06],
             "half_extents": [0.3, 0.6, 0.05]}
    original.write_text(json.dumps({
        "format": "problem-set/1", "robot": "panda", "scene": "tiny", "joint_names": JOINTS,
        "problems": [{"name": "reach", "start": START, "goal": GOAL,
                      "obstacles": [crate, table]}]}))
    run = run_cli(["cloudify", str(original), "out", "--spacing", "0.02", "--noise", "0.001",
                   "--seed", "1", "--keep", "tab"], tmp_path)
    assert run.returncode == 0, run.stderr
    made = json.loads((tmp_path / "out" / "tiny.json").read_text())
    obstacles = made["problems"][0]["obstacles"]
    assert [o["type"] for o in obstacles] == ["box", "pointcloud"]  # the table stays a box
    assert (tmp_path / "out" / obstacles[1]["file"]).is_file()
    run = run_cli(["bench", "out/tiny.json", "--verify-against", str(original), "--out",
                   "b.json"], tmp_path)
    assert run.returncode == 0, run.stderr
    (problem,) = json.loads((tmp_path / "b.json").read_text())["problems"]
    assert problem["success"] and problem["verified_against_original"] is True
    assert not problem["false_success"]
    # a false success: the original has an obstacle the cloud does not show
    blocker = dict(crate, name="blocker", position=[0.45, 0.0, 0.55],
                   half_extents=[0.25, 0.25, 0.25])
    liar = tmp_path / "liar" / "tiny.json"
    liar.parent.mkdir()
    liar.write_text(original.read_text().replace(json.dumps(table), json.dumps(table) + ", "
                                                 + json.dumps(blocker)))
    assert "blocker" in liar.read_text()
    run = run_cli(["bench", "out/tiny.json", "--verify-against", str(liar.parent)], tmp_path)
    assert run.returncode == 0, run.stderr
    assert run.stdout.split("\n")[2].split()[-1] == "1"  # the false-success column
    run = run_cli(["bench", "out/tiny.json", "--verify-against", "a.json", "b.json"], tmp_path)
    assert run.returncode == 2 and "one original per benched file" in run.stderr


def test_cli_profile_points(tmp_path: Path) -> None:
    run = run_cli(["profile", "--robot", "panda", "--points", "2000", "20000", "--samples",
                   "5", "--out", "p.json"], tmp_path)
    assert run.returncode == 0, run.stderr
    rows = json.loads((tmp_path / "p.json").read_text())["runs"]
    assert [r["points"] for r in rows] == [2000, 20000]
    assert all(r["ingest_ms"] > 0 and r["median_step_us"] > 0 and r["step_10_primitives_us"] > 0
               for r in rows)
    assert "ingest ms" in run.stdout and "10 prim us" in run.stdout


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_reused_checker_agrees_with_fresh_ones_along_a_walk(name: str) -> None:
    """The motion bound carried between checks (a link that moved less than its capsule
    clearance skips the tree) never changes an answer: one checker along random small steps
    and random jumps agrees with a fresh checker at every configuration."""
    robot = Robot.from_example(name)
    rng = np.random.default_rng(11)
    q = rng.uniform(robot.lower, robot.upper)
    pts = random_cloud_near(robot, q, rng, n=40, gaps=(-0.02, 0.05))
    obstacle = Obstacle.point_cloud(pts, point_radius=0.01)
    reused = CollisionChecker(robot, [obstacle], self_collision=False)
    answers = set()
    for step in range(60):
        jump = step % 15 == 0
        q = rng.uniform(robot.lower, robot.upper) if jump else np.clip(
            q + rng.normal(0.0, 0.01, robot.nq), robot.lower, robot.upper)
        fresh = CollisionChecker(robot, [obstacle], self_collision=False)
        expected = fresh.first_collision(q)
        assert reused.first_collision(q) == expected, step
        answers.add(expected is None)
    assert answers == {True, False}  # both outcomes were exercised
