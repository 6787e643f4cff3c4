"""The compiled edge check (conservative advancement) against exact sampling, near obstacles."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENES

from apf3d import Robot, load_scene
from apf3d.collision.edges import EdgeChecker, sampled_is_free
from apf3d.collision.validate import CollisionChecker
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.geometry.paths import segment_steps
from apf3d.problems.scene import Scene


def near_edges(scene: Scene, checker: CollisionChecker, count: int, seed: int,
               spread: float = 0.2, longest: float = 1.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random edges from free configurations near the goal (the scenes' goals sit among the
    obstacles): a random direction, 0.02 to ``longest`` rad in the infinity norm."""
    robot = scene.robot
    rng = np.random.default_rng(seed)
    edges: list[tuple[np.ndarray, np.ndarray]] = []
    centre = np.asarray(scene.goal.q, dtype=float)
    while len(edges) < count:
        qa = np.clip(centre + rng.normal(0.0, spread, robot.nq), robot.lower, robot.upper)
        if checker.collides(qa):
            continue
        step = rng.normal(size=robot.nq)
        step /= np.abs(step).max()
        qb = np.clip(qa + step * rng.uniform(0.02, longest), robot.lower, robot.upper)
        edges.append((qa, qb))
    return edges


def agree(scene: Scene, edges: list[tuple[np.ndarray, np.ndarray]], resolution: float
          ) -> tuple[list[bool], EdgeChecker]:
    """The edge check's answers, asserted equal to exact sampling's at ``resolution``."""
    fast = EdgeChecker(scene.robot, scene.obstacles)
    answers = []
    for k, (qa, qb) in enumerate(edges):
        end_first = k % 2 == 0
        expected = sampled_is_free(fast.exact, qa, qb, resolution, end_first)
        assert fast.is_free(qa, qb, resolution, end_first) == expected, k
        answers.append(expected)
    return answers, fast


def test_agrees_with_sampling_near_the_shelf() -> None:
    scene = load_scene(SCENES / "panda_shelf.toml")
    edges = near_edges(scene, CollisionChecker(scene.robot, scene.obstacles), 120, seed=0)
    answers, fast = agree(scene, edges, 0.005)
    assert 10 < sum(answers) < len(answers) - 10  # both kinds of edges are tested
    samples = sum(segment_steps(a, b, 0.005) for a, b in edges)
    # a few distance queries per edge, not one per sample
    assert fast.queries + fast.exact_checks < 0.2 * samples


def test_never_frees_an_edge_dense_sampling_finds_colliding() -> None:
    """At the dense resolution itself the answers are dense sampling's (0.001 rad): every
    colliding configuration lies where the convex shapes touch, and is checked exactly."""
    scene = load_scene(SCENES / "panda_shelf.toml")
    edges = near_edges(scene, CollisionChecker(scene.robot, scene.obstacles), 30, seed=1,
                       longest=0.4)
    answers, _ = agree(scene, edges, 0.001)
    assert 0 < sum(answers) < len(answers)


def test_point_clouds_are_bounded_exactly(panda: Robot) -> None:
    scene = load_scene(SCENES / "panda_shelf.toml")
    rng = np.random.default_rng(3)
    board = next(o for o in scene.obstacles if o.name == "middle_board")
    centre = np.asarray(board.position, dtype=float)
    points = centre + rng.uniform(-1.0, 1.0, size=(4000, 3)) * np.array([0.2, 0.4, 0.02])
    cloud = Obstacle.point_cloud(points)
    obstacles = tuple(o for o in scene.obstacles if o is not board) + (cloud,)
    clouded = Scene(name="shelf_cloud", robot=panda, start=scene.start, goal=scene.goal,
                    obstacles=obstacles)
    edges = near_edges(clouded, CollisionChecker(panda, obstacles), 50, seed=4)
    answers, _ = agree(clouded, edges, 0.005)
    assert 0 < sum(answers) < len(answers)


def test_state_check_agrees_with_the_exact_checker(panda: Robot) -> None:
    scene = load_scene(SCENES / "panda_shelf.toml")
    fast = EdgeChecker(panda, scene.obstacles)
    rng = np.random.default_rng(5)
    verdicts = []
    for _ in range(300):
        q = np.clip(scene.goal.q + rng.normal(0.0, 0.3, panda.nq), panda.lower, panda.upper)
        verdicts.append(fast.state_free(q))
        assert verdicts[-1] == (not fast.exact.collides(q))
    assert 0 < sum(verdicts) < len(verdicts)


def test_moving_obstacles_and_bad_margins_are_refused(panda: Robot) -> None:
    scene = load_scene(SCENES / "panda_thrown_ball.toml")
    with pytest.raises(InvalidParameter, match="static"):
        EdgeChecker(panda, scene.obstacles)
    with pytest.raises(InvalidParameter, match="margin"):
        EdgeChecker(panda, [], margin=0.0)


def test_edge_profile_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from apf3d.cli import main

    out = tmp_path / "E.json"
    assert main(["edge-profile", str(SCENES / "panda_shelf.toml"), "--edges", "12",
                 "--out", str(out)]) == 0
    assert "compiled us" in capsys.readouterr().out
    row = json.loads(out.read_text())["runs"][0]
    assert row["edges"] == 12 and row["disagree"] == 0
    assert row["queries"] + row["exact_checks"] < row["sampling_checks"]
