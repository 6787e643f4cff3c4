"""The hybrid planner: APF first, OMPL RRTConnect from where it stopped."""

from __future__ import annotations

import numpy as np
from conftest import SCENES

from apf3d import load_scene, validate_path
from apf3d.planning.hybrid import plan_hybrid


def test_falls_back_to_rrtconnect_and_stitches():
    scene = load_scene(SCENES / "panda_gap.toml")
    starved = {"max_iterations": 5, "escapes": [], "goal_connect": False,
               "bidirectional": False}
    result = plan_hybrid(scene, starved, time_limit=10.0, seed=3)
    assert result.success
    names = [name for name, _, _ in result.segments]
    assert names[0] == "apf" and names[-1] == "rrtconnect"
    np.testing.assert_array_equal(result.path[0], scene.start)
    np.testing.assert_array_equal(result.path[-1], scene.goal.q)
    assert validate_path(scene.robot, scene, result.path, resolution=0.005).valid
    assert len(result.clearance) == len(result.path) == len(result.t)


def test_apf_success_is_returned_as_is():
    scene = load_scene(SCENES / "panda_table.toml")
    result = plan_hybrid(scene)
    assert result.success
    assert all(not name.startswith("rrt") for name, _, _ in result.segments)


def test_position_goal_gets_the_apf_only():
    scene = load_scene(SCENES / "ur5_window.toml")
    result = plan_hybrid(scene, {"max_iterations": 3})
    assert not result.success
    assert all(name != "rrtconnect" for name, _, _ in result.segments)
