"""The planner: every shipped scene planned and independently validated, stopping criteria."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SCENES

import apf3d
from apf3d import PlannerOptions, PlanStatus, load_scene, plan, validate_path
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.problems.scene import Goal, Scene

SCENE_FILES = sorted(SCENES.glob("*.toml"))


@pytest.mark.parametrize("path", SCENE_FILES, ids=[p.stem for p in SCENE_FILES])
def test_every_scene_is_solved_and_validated(path):
    scene = load_scene(path)
    result = plan(scene)
    assert result.status is PlanStatus.REACHED, result.status
    assert result.success
    np.testing.assert_array_equal(result.path[0], scene.start)
    if scene.goal.q is not None:
        np.testing.assert_array_equal(result.path[-1], scene.goal.q)
    else:
        ee = scene.robot.end_effector_position(result.path[-1])
        assert np.linalg.norm(ee - scene.goal.position) <= PlannerOptions().position_tolerance
    assert result.min_clearance > 0.0
    # independent re-validation, finer than the planner's own
    assert validate_path(scene.robot, scene, result.path, resolution=0.005, t=result.t).valid
    assert len(result.clearance) == len(result.potential) == len(result.path)
    max_step = PlannerOptions.from_mapping(scene.planner).max_step
    assert np.all(np.abs(np.diff(result.path, axis=0)) <= max_step + 1e-12)


def test_paper_scenes_keep_clearance():
    for name in ("paper_fig6", "paper_fig7a", "paper_fig7b", "paper_fig8"):
        result = plan(load_scene(SCENES / f"{name}.toml"))
        assert result.success and result.min_clearance > 0.02, name


def test_joint_limits_never_exceeded(panda):
    scene = load_scene(SCENES / "panda_gap.toml")
    result = plan(scene)
    assert np.all(result.path >= panda.lower) and np.all(result.path <= panda.upper)


def test_iteration_cap_is_a_status():
    scene = load_scene(SCENES / "ur5_window.toml")
    result = plan(scene, {"max_iterations": 3})
    assert result.status is PlanStatus.MAX_ITERATIONS
    assert not result.success
    assert result.iterations == 3
    np.testing.assert_array_equal(result.path[0], scene.start)


def test_vanishing_moment_is_stuck(planar3):
    """Stretched towards a goal beyond its reach, the arm feels M = J^T F = 0: criterion b."""
    ball = (Obstacle(name="ball", type="sphere", position=np.array([0.0, 1.5, 0.0]),
                     radius=0.1),)
    scene = Scene(name="trap", robot=planar3, start=np.zeros(3),
                  goal=Goal(position=np.array([3.0, 0.0, 0.0])), obstacles=ball)
    result = plan(scene, {"escapes": []})
    assert result.status is PlanStatus.STUCK
    assert not result.success
    assert result.goal_distance[-1] == pytest.approx(0.5, abs=1e-6)
    assert result.events == ()


def test_escapes_are_recorded_and_bounded(planar3):
    """An unreachable goal: every escape is tried, recorded, and the run still ends STUCK."""
    ball = (Obstacle(name="ball", type="sphere", position=np.array([0.0, 1.5, 0.0]),
                     radius=0.1),)
    scene = Scene(name="trap", robot=planar3, start=np.zeros(3),
                  goal=Goal(position=np.array([3.0, 0.0, 0.0])), obstacles=ball)
    result = plan(scene, {"max_escapes": 4})
    assert result.status is PlanStatus.STUCK
    assert [e.strategy for e in result.events] == ["route", "virtual_target",
                                                   "virtual_obstacle", "random_walk"]
    for event in result.events:
        assert event.kind in ("moment", "no_progress", "oscillation")
        assert event.q.shape == (3,) and event.goal_distance >= 0.5 - 1e-6
    assert validate_path(planar3, scene, result.path).valid


def test_same_input_same_path():
    scene = load_scene(SCENES / "panda_shelf.toml")
    a, b = plan(scene), plan(scene)
    np.testing.assert_array_equal(a.path, b.path)


def test_paper_control_points_can_be_selected():
    scene = load_scene(SCENES / "paper_fig7b.toml")
    result = plan(scene, {"control_points": "paper"})
    assert result.status is PlanStatus.REACHED


def test_options_errors():
    with pytest.raises(InvalidParameter, match="unknown planner option 'step_gian'"):
        PlannerOptions.from_mapping({"step_gian": 1.0})
    with pytest.raises(InvalidParameter, match="max_step must be positive"):
        PlannerOptions(max_step=0.0)
    with pytest.raises(InvalidParameter, match="control_points must be one of"):
        PlannerOptions(control_points="all")
    with pytest.raises(InvalidParameter, match="repulsive_gain must be finite"):
        PlannerOptions(repulsive_gain=float("nan"))
    with pytest.raises(InvalidParameter, match="max_iterations must be an integer"):
        PlannerOptions(max_iterations=2.5)


def test_scene_planner_table_is_used():
    scene = load_scene(SCENES / "paper_fig6.toml")
    assert scene.planner["repulsive_gain"] == pytest.approx(2e-4)
    bad = dataclasses.replace(scene, planner={"no_such_option": 1})
    with pytest.raises(InvalidParameter, match="no_such_option"):
        plan(bad)


def test_result_json_keys():
    scene = load_scene(SCENES / "paper_fig8.toml")
    data = plan(scene).to_dict()
    for key in ("scene", "robot", "joint_names", "status", "success", "iterations",
                "planning_time_s", "min_clearance_m", "path"):
        assert key in data
    assert data["robot"] == "planar3" and data["status"] == "REACHED"


def test_bad_start_raises(panda):
    scene = load_scene(SCENES / "panda_table.toml")
    bad = dataclasses.replace(scene, start=np.full(7, 10.0))
    with pytest.raises(apf3d.InvalidParameter, match="outside its limits"):
        plan(bad)


@pytest.mark.parametrize("name", ["panda_table", "ur5_pole"])
def test_records_of_a_joined_path_are_the_forward_field(name):
    """Rows of the reverse descent get the forward field's potential and goal distance without
    a distance query; they equal a full evaluation of every row (to rounding)."""
    from apf3d.planning.apf import PotentialField

    scene = load_scene(SCENES / f"{name}.toml")
    result = plan(scene)
    assert "apf-reverse" in [s[0] for s in result.segments]
    opts = PlannerOptions.from_mapping(scene.planner)
    field = PotentialField(scene.robot, scene.obstacles, scene.goal, opts)
    states = [field.evaluate(q)[0] for q in result.path]
    # GJK starts each pair from that field's last separation of it (a warm start): two fields
    # agree to GJK's tolerance (relative 1e-8 on the squared distance), not bit for bit
    np.testing.assert_allclose(result.potential, [s.potential for s in states], rtol=1e-7,
                               atol=1e-15)
    np.testing.assert_array_equal(result.goal_distance, [s.goal_distance for s in states])
    np.testing.assert_allclose(result.clearance, [s.clearance for s in states], rtol=1e-8,
                               atol=1e-12)


@pytest.mark.parametrize("name", ["panda_gap", "ur5_pole"])
def test_segment_check_equals_every_pair_at_every_sample(name):
    """A straight segment is free exactly when no pair, at any of its samples, is within the
    margin: the screened, early-exit check against coal on every robot-obstacle and self pair;
    the same answer without the compiled screening."""
    from apf3d.collision.distance import DistanceModel
    from apf3d.geometry.paths import segment_steps
    from apf3d.planning.apf import PotentialField
    from apf3d.planning.segments import SegmentChecker

    scene = load_scene(SCENES / f"{name}.toml")
    opts = PlannerOptions.from_mapping(scene.planner)
    field = PotentialField(scene.robot, scene.obstacles, scene.goal, opts)
    plain = PotentialField(scene.robot, scene.obstacles, scene.goal, opts)
    plain.distance.screening = False
    every = DistanceModel(scene.robot, scene.obstacles, influence_distance=1e6,
                          self_influence_distance=1e6 if opts.self_repulsive_gain > 0 else 0.0)
    rng = np.random.default_rng(4)
    robot = scene.robot
    outcomes = []
    for _ in range(30):
        qa, qb = (rng.uniform(robot.lower, robot.upper) for _ in range(2))
        qb = qa + (qb - qa) * rng.uniform(0.05, 0.4)
        for margin in (0.0, 0.005, 0.05):
            free = SegmentChecker(field.distance, opts.dt).is_free(qa, qb, 0.01, margin=margin)
            n = segment_steps(qa, qb, 0.01, slack=0.0)
            closest = np.inf
            for k in range(n):
                every.update(qa + (qb - qa) * ((k + 1) / n))
                closest = min(closest, float(every.contacts().distance.min()))
            assert free == (closest > margin), (margin, closest)
            assert SegmentChecker(plain.distance, opts.dt).is_free(qa, qb, 0.01,
                                                                   margin=margin) == free
            outcomes.append(free)
    assert any(outcomes) and not all(outcomes)


@pytest.mark.parametrize("name", ["panda_table", "ur5_pole", "paper_fig7b"])
def test_compiled_field_equals_the_term_by_term_field(name):
    """The one-call field kernel of the common case gives the moment, potential, repulsion,
    goal distance and clearance of the term-by-term path (the one escapes use), here forced by
    a virtual obstacle too small and far to act."""
    from apf3d.planning.apf import PotentialField

    scene = load_scene(SCENES / f"{name}.toml")
    opts = PlannerOptions.from_mapping(scene.planner)
    field = PotentialField(scene.robot, scene.obstacles, scene.goal, opts)
    rng = np.random.default_rng(11)
    robot = scene.robot
    with_pairs = 0
    for _ in range(40):
        q = rng.uniform(robot.lower, robot.upper)
        field.escape.obstacles = []
        fast, points = field.evaluate(q)
        field.escape.obstacles = [(np.full(robot.nq, 1e3), 1e-6, 1.0)]
        slow = field.field_state(q, points, fast.contacts)
        np.testing.assert_allclose(fast.moment, slow.moment, rtol=1e-12, atol=1e-12)
        assert fast.potential == pytest.approx(slow.potential, rel=1e-12, abs=1e-15)
        assert fast.repulsion == pytest.approx(slow.repulsion, rel=1e-12, abs=1e-15)
        assert fast.goal_distance == pytest.approx(slow.goal_distance, rel=1e-14)
        assert fast.clearance == slow.clearance
        with_pairs += fast.contacts.pair.size > 0
    assert with_pairs >= 5
