"""The RRTConnect baseline and the shortcutter: validity, determinism, shortening."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ompl")

from apf3d import PlanStatus, load_scene, validate_path  # noqa: E402
from apf3d.collision.validate import CollisionChecker  # noqa: E402
from apf3d.exceptions import InvalidParameter  # noqa: E402
from apf3d.geometry.obstacle import Obstacle  # noqa: E402
from apf3d.geometry.paths import sample_order  # noqa: E402
from apf3d.planning.rrtconnect import plan_rrtconnect  # noqa: E402
from apf3d.planning.shortcut import segment_is_free, shortcut, subdivide  # noqa: E402
from apf3d.problems.scene import Goal  # noqa: E402
from apf3d.result import path_length  # noqa: E402

SCENES = Path(__file__).parent.parent / "scenes"


@pytest.fixture(scope="module")
def gap():
    return load_scene(SCENES / "panda_gap.toml")


@pytest.fixture(scope="module")
def gap_result(gap):
    return plan_rrtconnect(gap, seed=0)


@pytest.fixture(scope="module")
def gap_raw(gap):
    return plan_rrtconnect(gap, seed=0, simplify=False)


# ---------------------------------------------------------------------- RRTConnect
def test_rrtconnect_solves_the_gap(gap, gap_result):
    r = gap_result
    assert r.status is PlanStatus.REACHED
    assert r.success and r.validation.valid
    assert validate_path(gap.robot, gap, r.path).valid
    np.testing.assert_array_equal(r.path[0], gap.start)
    np.testing.assert_array_equal(r.path[-1], gap.goal.q)
    n = len(r.path)
    assert r.path.shape == (n, gap.robot.nq)
    assert len(r.clearance) == len(r.potential) == len(r.goal_distance) == len(r.t) == n
    assert np.all(np.isfinite(r.clearance)) and r.min_clearance > 0.0
    assert np.all(r.potential == 0.0)
    np.testing.assert_allclose(r.goal_distance, np.max(np.abs(r.path - gap.goal.q), axis=1))
    assert r.goal_distance[-1] == 0.0
    assert r.segments == (("rrtconnect", 0, n - 1),)
    assert r.planning_time_s > 0.0 and r.iterations > 0
    assert np.all(r.path >= gap.robot.lower) and np.all(r.path <= gap.robot.upper)
    json.dumps(r.to_dict(), allow_nan=False)


def test_raw_rrt_path_is_valid_and_simplification_shortens_it(gap, gap_raw, gap_result):
    assert gap_raw.success
    assert validate_path(gap.robot, gap, gap_raw.path).valid
    assert gap_result.path_length < gap_raw.path_length
    assert path_length(gap_result.path) == pytest.approx(gap_result.path_length)


def test_same_seed_same_path(gap, gap_result, gap_raw):
    again = plan_rrtconnect(gap, seed=0)
    np.testing.assert_array_equal(again.path, gap_result.path)
    assert again.iterations == gap_result.iterations
    raw_again = plan_rrtconnect(gap, seed=0, simplify=False)
    np.testing.assert_array_equal(raw_again.path, gap_raw.path)


def test_other_seed_other_path(gap, gap_raw):
    other = plan_rrtconnect(gap, seed=1, simplify=False)
    assert other.success
    assert other.path.shape != gap_raw.path.shape or not np.array_equal(other.path, gap_raw.path)


def test_iteration_budget_is_a_status(gap, gap_raw):
    # seed 0 needs more iterations than this, and the budget does not depend on wall time
    assert gap_raw.iterations > 3
    r = plan_rrtconnect(gap, seed=0, max_iterations=3)
    assert r.status is PlanStatus.MAX_ITERATIONS
    assert not r.success
    assert r.iterations <= 3
    np.testing.assert_array_equal(r.path[0], gap.start)
    assert validate_path(gap.robot, gap, r.path).valid  # the partial path is a start-tree branch
    again = plan_rrtconnect(gap, seed=0, max_iterations=3)
    np.testing.assert_array_equal(again.path, r.path)


def test_position_goal_is_rejected(gap):
    scene = dataclasses.replace(gap, goal=Goal(position=np.array([0.4, 0.0, 0.5])))
    with pytest.raises(InvalidParameter, match="joint goal"):
        plan_rrtconnect(scene)


@pytest.mark.parametrize("kwargs", [{"time_limit": 0.0}, {"seed": -1}, {"resolution": 0.0},
                                    {"max_iterations": 0}])
def test_bad_arguments(gap, kwargs):
    with pytest.raises(InvalidParameter):
        plan_rrtconnect(gap, **kwargs)


# ---------------------------------------------------------------------- segment checks
def test_sample_order_visits_each_sample_once_the_end_last_for_path_rows():
    for n in range(1, 40):
        order = sample_order(n, end_first=False)
        assert sorted(order) == list(range(1, n + 1))
        assert order[-1] == n
    assert sample_order(8, end_first=False)[0] == 4


def test_segment_check_agrees_with_validate_path(gap):
    robot = gap.robot
    checker = CollisionChecker(robot, gap.obstacles)
    rng = np.random.default_rng(0)
    outcomes = set()
    tried = 0
    while tried < 30:
        qa = rng.uniform(robot.lower, robot.upper)
        if checker.first_collision(qa) is not None:
            continue
        qb = np.clip(qa + rng.uniform(-0.4, 0.4, robot.nq), robot.lower, robot.upper)
        tried += 1
        free = segment_is_free(checker, qa, qb)
        assert free == validate_path(robot, gap, np.array([qa, qb])).valid
        outcomes.add(free)
    assert outcomes == {True, False}


# ---------------------------------------------------------------------- shortcut
def _zigzag(robot, n=12, amplitude=0.3):
    """A collision-free zig-zag on joint 1 between two arm poses, far from any obstacle."""
    qa = np.array([-0.6, 0.0, 0.0, -1.9, 0.0, 2.0, 0.785])
    qb = np.array([0.6, 0.0, 0.0, -1.9, 0.0, 2.0, 0.785])
    s = np.linspace(0.0, 1.0, n)
    path = qa + s[:, None] * (qb - qa)
    path[1:-1, 1] += amplitude * np.where(np.arange(1, n - 1) % 2, 1.0, -1.0)
    return path


def test_shortcut_straightens_a_free_zigzag(panda):
    far = (Obstacle(name="far", type="sphere", position=np.array([3.0, 3.0, 3.0]), radius=0.1),)
    path = _zigzag(panda)
    assert validate_path(panda, far, path).valid
    out = shortcut(panda, far, path, seed=0)
    np.testing.assert_array_equal(out, path[[0, -1]])
    assert path_length(out) == pytest.approx(np.linalg.norm(path[-1] - path[0]))


def test_shortcut_keeps_validity_and_is_deterministic(gap, gap_raw):
    robot = gap.robot
    path = subdivide(gap_raw.path, 0.1)
    out = shortcut(robot, gap, path, seed=3)
    assert validate_path(robot, gap, out).valid
    assert path_length(out) < path_length(path)
    np.testing.assert_array_equal(out[0], path[0])
    np.testing.assert_array_equal(out[-1], path[-1])
    # the output is a subset of the input rows, in order
    idx = [int(np.flatnonzero(np.all(path == q, axis=1))[0]) for q in out]
    assert idx == sorted(idx)
    again = shortcut(robot, gap.obstacles, path, seed=3)
    np.testing.assert_array_equal(out, again)


def test_shortcut_around_an_obstacle_keeps_the_detour(panda):
    # a ball where the hand is half-way along the straight segment; the zig-zag leans back
    path = _zigzag(panda, n=9, amplitude=0.25)
    path[1:-1, 1] -= 0.5
    ball = (Obstacle(name="ball", type="sphere", position=np.array([0.58, 0.0, 0.40]),
                     radius=0.05),)
    assert not validate_path(panda, ball, path[[0, -1]]).valid
    assert validate_path(panda, ball, path).valid
    out = shortcut(panda, ball, path, seed=0, iterations=50)
    assert validate_path(panda, ball, out).valid
    assert 3 <= len(out) < len(path)
    assert path_length(out) < path_length(path)
    np.testing.assert_array_equal(out, shortcut(panda, ball, path, seed=0, iterations=50))


def test_shortcut_rejects_an_invalid_path(gap):
    through = np.array([gap.start, gap.goal.q])  # straight through the pillars
    assert not validate_path(gap.robot, gap, through).valid
    with pytest.raises(InvalidParameter, match="not collision-free"):
        shortcut(gap.robot, gap, subdivide(through, 0.2), seed=0)


def test_shortcut_small_paths(panda):
    q = panda.q0
    np.testing.assert_array_equal(shortcut(panda, (), q[None, :]), q[None, :])
    np.testing.assert_array_equal(shortcut(panda, (), np.array([q, q, q])), np.array([q, q]))
    with pytest.raises(InvalidParameter):
        shortcut(panda, (), np.array([q, q]), iterations=-1)


def test_path_length():
    path = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])
    assert path_length(path) == pytest.approx(6.0)
    assert path_length(path[:1]) == 0.0


def test_moving_obstacles_are_rejected(gap, panda):
    moving = dataclasses.replace(gap.obstacles[0], velocity=np.array([0.1, 0.0, 0.0]))
    scene = dataclasses.replace(gap, obstacles=(moving, *gap.obstacles[1:]))
    with pytest.raises(InvalidParameter, match="static obstacles"):
        plan_rrtconnect(scene)
    with pytest.raises(InvalidParameter, match="static obstacles"):
        shortcut(panda, scene, np.array([panda.q0, panda.q0]))
