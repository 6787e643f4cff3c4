"""The fixed-rate reactive controller, closed loop in simulation."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import SCENES

from apf3d import InvalidParameter, load_scene
from apf3d.planning.reactive import ReactiveController, obstacles_at


def _run(scene, rate_hz=100.0, steps=400):
    controller = ReactiveController(scene.robot, scene.goal,
                                    obstacles_at(scene.obstacles, 0.0), scene.planner,
                                    rate_hz=rate_hz)
    q, dt = scene.start.copy(), 1.0 / rate_hz
    clearances, speeds = [], []
    for k in range(steps):
        dq = controller.step(q, obstacles_at(scene.obstacles, k * dt))
        clearances.append(controller.last_clearance)
        speeds.append(np.abs(dq) / scene.robot.velocity_limit)
        q = np.clip(q + dq * dt, scene.robot.lower, scene.robot.upper)
        if controller.reached(q):
            return True, np.array(clearances), np.array(speeds)
    return False, np.array(clearances), np.array(speeds)


def test_dodges_the_thrown_ball_and_reaches_the_goal():
    scene = load_scene(SCENES / "panda_thrown_ball.toml")
    reached, clearances, speeds = _run(scene)
    assert reached
    assert np.all(clearances > 0.0)
    assert speeds.max() <= 1.0 + 1e-9  # URDF velocity limits


def test_velocity_scale_and_arguments():
    scene = load_scene(SCENES / "panda_table.toml")
    slow = ReactiveController(scene.robot, scene.goal.q, scene.obstacles, velocity_scale=0.2)
    dq = slow.step(scene.start)
    assert np.all(np.abs(dq) <= 0.2 * scene.robot.velocity_limit + 1e-12)
    assert np.any(dq != 0)
    # a different obstacle set rebuilds the distance model
    assert slow.step(scene.start, obstacles=scene.obstacles[:1]).shape == (7,)
    with pytest.raises(InvalidParameter, match="rate_hz must be positive"):
        ReactiveController(scene.robot, scene.goal, rate_hz=0.0)
    with pytest.raises(InvalidParameter, match="velocity_scale"):
        ReactiveController(scene.robot, scene.goal, velocity_scale=1.5)


def test_at_the_goal_the_command_is_zero():
    scene = load_scene(SCENES / "panda_table.toml")
    controller = ReactiveController(scene.robot, scene.goal, scene.obstacles)
    np.testing.assert_array_equal(controller.step(scene.goal.q), np.zeros(7))


def test_a_depth_scene_runs_closed_loop_without_rebuilding_its_cloud(monkeypatch):
    scene = load_scene(SCENES / "panda_depth.toml")
    (camera,) = scene.obstacles
    assert obstacles_at(scene.obstacles, 1.0)[0] is camera  # static: the same object
    controller = ReactiveController(scene.robot, scene.goal, scene.obstacles)
    rebuilt = []
    distance = controller.field.distance
    monkeypatch.setattr(distance, "replace_cloud", lambda k, obs: rebuilt.append(k))
    reached, clearances, _ = _run(scene)
    assert reached and np.all(clearances > 0.0)
    for k in range(5):
        controller.step(scene.start, obstacles_at(scene.obstacles, k * 0.01))
    assert rebuilt == []
