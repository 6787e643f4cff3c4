"""Moving obstacles: the planner clock, time-aware validation, evasion."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SCENES

from apf3d import InvalidParameter, PlanStatus, load_scene, plan, validate_path
from apf3d.problems.loading import scene_from_dict

DYNAMIC = ["panda_thrown_ball", "ur5_swinging_bar"]


@pytest.mark.parametrize("name", DYNAMIC)
def test_arm_evades_moving_obstacle_and_reaches_goal(name):
    scene = load_scene(SCENES / f"{name}.toml")
    result = plan(scene)
    assert result.status is PlanStatus.REACHED and result.success
    assert np.all(result.clearance > 0.0)
    np.testing.assert_allclose(result.t, np.arange(len(result.path)) * 0.01)
    assert validate_path(scene.robot, scene, result.path, t=result.t, resolution=0.005).valid
    # without the repulsive field the same descent runs into the obstacle
    blind = plan(scene, {"repulsive_gain": 0.0, "goal_connect": False})
    assert not blind.success


def test_validation_uses_the_row_times():
    scene = load_scene(SCENES / "panda_thrown_ball.toml")
    result = plan(scene)
    # replaying the same path with every row at t = 0.43 s puts the ball in the arm's way
    assert not all(
        validate_path(scene.robot, scene, result.path, t=np.full(len(result.path), t0)).valid
        for t0 in np.linspace(0.0, 1.2, 25))
    with pytest.raises(InvalidParameter, match="moving obstacles: give the row times"):
        validate_path(scene.robot, scene, result.path)


def test_obstacle_motion_models():
    scene = scene_from_dict({
        "name": "m", "robot": "planar3", "start": [0, 0, 0], "goal": {"position": [1, 1, 0]},
        "obstacles": [
            {"name": "a", "type": "sphere", "radius": 0.1, "position": [2, 2, 0],
             "velocity": [1, 0, 0], "angular_velocity": [0, 0, 1]},
            {"name": "b", "type": "sphere", "radius": 0.1,
             "waypoints": [[0, 2, 0, 0], [2, 2, 2, 0], [3, 0, 2, 0]]}]},
        check_collisions=False)  # b starts on the arm: only the obstacles' motions are tested
    a, b = scene.obstacles
    np.testing.assert_allclose(a.placement_at(0.5).translation, [2.5, 2, 0])
    np.testing.assert_allclose(b.placement_at(1.0).translation, [2, 1, 0])
    np.testing.assert_allclose(b.placement_at(2.5).translation, [1, 2, 0])
    np.testing.assert_allclose(b.placement_at(9.0).translation, [0, 2, 0])
    moved = dataclasses.replace(a, velocity=None, angular_velocity=None)
    assert not moved.is_moving
