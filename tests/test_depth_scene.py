"""The shipped depth-image scene (scenes/panda_depth.toml): its image is the render of known
primitives (tests/data/panda_depth_truth.toml) and of the arm; it loads with the arm filtered out,
plans, validates, and its path is collision-free against the true primitives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import apf3d
from apf3d.geometry.pointcloud import PointCloud
from apf3d.problems.sensors import read_depth
from apf3d.tools.depth_scene import depth_item, render_scene_depth

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "panda_depth.toml"
TRUTH = ROOT / "tests" / "data" / "panda_depth_truth.toml"


@pytest.fixture(scope="module")
def scene() -> apf3d.Scene:
    return apf3d.load_scene(SCENE)


@pytest.fixture(scope="module")
def truth() -> apf3d.Scene:
    return apf3d.load_scene(TRUTH)


def test_the_image_is_the_render_of_the_truth_and_the_arm(truth: apf3d.Scene) -> None:
    shipped = read_depth(SCENE.parent / "panda_depth.png")
    camera = depth_item(SCENE)
    again = render_scene_depth(truth.obstacles, camera, truth.robot, truth.start)
    assert shipped.shape == (240, 320)
    assert np.abs(shipped - again).max() <= 0.0005 + 1e-9  # rounded to the millimetre
    no_arm = render_scene_depth(truth.obstacles, camera)
    assert (np.abs(again - no_arm) > 0.001).sum() > 2000  # the arm is in the picture
    assert (SCENE.parent / "panda_depth.png").stat().st_size < 200_000


def test_same_problem_as_the_truth(scene: apf3d.Scene, truth: apf3d.Scene) -> None:
    np.testing.assert_array_equal(scene.start, truth.start)
    np.testing.assert_array_equal(scene.goal.q, truth.goal.q)
    straight = np.linspace(truth.start, truth.goal.q, 100)
    assert not apf3d.validate_path(truth.robot, truth, straight).valid  # it must go around


def test_every_point_lies_on_a_true_surface(scene: apf3d.Scene, truth: apf3d.Scene) -> None:
    """The self-filter removed the whole arm, and the optical-frame convention is right."""
    (camera,) = scene.obstacles
    cloud = PointCloud(camera.points, 0.0)
    on_truth = np.zeros(len(cloud), bool)
    for obs in truth.obstacles:
        pose = obs.placement
        idx, _ = cloud.within(obs.geometry(), (pose.rotation, pose.translation), 0.002)
        on_truth[idx] = True
    assert len(cloud) > 15_000
    assert on_truth.all()


def test_raw_image_freezes_the_arm(scene: apf3d.Scene) -> None:
    """Without the self-filter, the arm's own points put the start in collision."""
    camera = depth_item(SCENE)
    depth = read_depth(SCENE.parent / camera["file"])
    raw = apf3d.Obstacle.depth_image(depth, camera["intrinsics"],
                                     (camera["position"], camera["quaternion_xyzw"]),
                                     camera["max_range"])
    assert len(raw.points) > len(scene.obstacles[0].points) + 2000
    assert not apf3d.validate_path(scene.robot, [raw], scene.start[None, :]).valid


def test_plans_validates_and_misses_the_truth(scene: apf3d.Scene, truth: apf3d.Scene) -> None:
    result = apf3d.plan(scene)
    assert result.success
    assert apf3d.validate_path(scene.robot, scene, result.path).valid
    check = apf3d.validate_path(truth.robot, truth, result.path)
    assert check.valid, check.collision
