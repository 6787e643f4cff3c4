"""Stress tests: a few hundred random problems planned and independently re-checked.

Most problems use the planar arm with a 150-iteration cap (fast); a few use the Panda and the
UR5. A false success (reported success, but the independent re-check fails) fails the suite and
is printed with its seed and scene index; add it to ``REGRESSIONS`` below once found.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import apf3d
from apf3d.cli import main
from apf3d.collision.validate import CollisionChecker
from apf3d.planning.apf import PlannerOptions
from apf3d.problems.loading import load_scene, scene_from_dict
from apf3d.tools import stress

FAST = {"max_iterations": 150}  # as many solved as with 300 here, in half the time

#: (robot, seed, index, options) of false successes found by ``apf3d stress``, replayed here.
#: None has been found so far (see docs/robustness.md for the campaigns run).
REGRESSIONS: list[tuple[str, int, int, dict[str, Any]]] = []


def describe(report: dict[str, Any]) -> str:
    return stress.format_table(report)


def assert_clean(report: dict[str, Any], n: int) -> None:
    s = report["summary"]
    assert s["generated"] == n, describe(report)
    assert s["false_successes"] == 0, describe(report)
    assert s["crashes"] == 0 and s["invalid"] == 0, describe(report)
    assert s["solved"] + s["unsolved"] == n
    assert len(report["cases"]) == n and [c["index"] for c in report["cases"]] == list(range(n))


# ---------------------------------------------------------------------------- the stress runs
def test_planar3_stress_two_workers() -> None:
    report = stress.run_stress("planar3", 200, seed=11, workers=2, options=FAST)
    assert_clean(report, 200)
    s = report["summary"]
    assert s["solved"] >= 70, describe(report)  # most random problems are solved
    assert set(s["by_status"]) <= {"REACHED", "MAX_ITERATIONS", "STUCK"}


@pytest.mark.parametrize(("robot", "n"), [("panda", 16), ("ur5", 12)])
def test_arm_stress(robot: str, n: int) -> None:
    report = stress.run_stress(robot, n, seed=5, options=FAST)
    assert_clean(report, n)
    assert report["summary"]["solved"] >= n // 3, describe(report)


@pytest.mark.parametrize(("robot", "seed", "index", "options"), REGRESSIONS)
def test_false_success_regressions(robot: str, seed: int, index: int,
                                   options: dict[str, Any]) -> None:  # pragma: no cover
    scene = stress.random_scene(robot, seed, index)
    case = stress.run_case(scene, options)
    assert not case["false_success"], case


# ---------------------------------------------------------------------------- generation
def test_generation_is_reproducible_and_index_addressable() -> None:
    first = stress.generate("planar3", 6, seed=3)
    again = stress.generate("planar3", 6, seed=3)
    assert [c.scene for c in first] == [c.scene for c in again]
    # problem k does not depend on how many are drawn
    assert stress.random_scene("planar3", 3, 4) == first[4].scene
    assert stress.generate("planar3", 2, seed=4)[0].scene != first[0].scene
    json.dumps([c.scene for c in first])  # plain data


def test_generated_scenes_are_valid_collision_free_and_varied() -> None:
    cases = stress.generate("planar3", 40, seed=21) + stress.generate("panda", 4, seed=21)
    kinds, position_goals = set(), 0
    for case in cases:
        scene = scene_from_dict(case.scene)
        robot = scene.robot
        checker = CollisionChecker(robot, scene.obstacles)
        assert 1 <= len(scene.obstacles) <= stress.WORKSPACES[robot.name].max_obstacles
        assert np.all(scene.start >= robot.lower) and np.all(scene.start <= robot.upper)
        assert checker.first_collision(scene.start) is None
        if scene.goal.q is not None:
            assert np.all(scene.goal.q >= robot.lower) and np.all(scene.goal.q <= robot.upper)
            assert checker.first_collision(scene.goal.q) is None
        else:
            position_goals += 1
            if robot.name == "planar3":
                assert scene.goal.position[2] == 0.0
                assert np.linalg.norm(scene.goal.position) <= 2.5 + 1e-9
        kinds |= {o.type for o in scene.obstacles}
    assert kinds == {"sphere", "box", "capsule"}
    assert 3 <= position_goals <= 25


def test_scene_dicts_round_trip_through_toml(tmp_path: Path) -> None:
    case = stress.generate("planar3", 3, seed=8)[2]
    path = tmp_path / "case.toml"
    path.write_text(stress.to_toml(case.scene))
    from_file, from_dict = load_scene(path), scene_from_dict(case.scene)
    np.testing.assert_array_equal(from_file.start, from_dict.start)
    for a, b in zip(from_file.obstacles, from_dict.obstacles, strict=True):
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.quaternion_xyzw, b.quaternion_xyzw)
    one = apf3d.plan(from_file, FAST)
    two = apf3d.plan(from_dict, FAST)
    assert np.array_equal(one.path, two.path)
    with pytest.raises(apf3d.InvalidParameter, match="cannot write"):
        stress.to_toml({"x": object()})


# ------------------------------------------------------------------ the independent re-check
@pytest.fixture(scope="module")
def corridor() -> apf3d.Scene:
    """The planar arm, a wall in front of it at x = 1.6 m."""
    return scene_from_dict({
        "name": "wall", "robot": "planar3", "start": [0.0, 0.0, 0.0],
        "goal": {"q": [0.0, 0.0, 0.0]},
        "obstacles": [{"name": "wall", "type": "box", "position": [1.5, 1.2, 0.0],
                       "half_extents": [0.2, 0.2, 0.2]}]})


def fake(path: list[list[float]]) -> Any:
    class Result:
        pass

    r = Result()
    r.path = np.array(path, dtype=float)  # type: ignore[attr-defined]
    r.t = np.arange(len(path)) * 0.01  # type: ignore[attr-defined]
    return r


@pytest.mark.parametrize(("path", "reason"), [
    ([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [0.0, 0.0, 0.0]], r"collision at 0\.005 rad: step \d+: "
     r"link link\d collides with obstacle wall"),
    ([[0.0, 0.0, 0.0], [0.0, 0.0, 3.5], [0.0, 0.0, 0.0]], r"row 1: joint joint3 = 3\.5 is outside"),
    ([[0.1, 0.0, 0.0], [0.0, 0.0, 0.0]], "the first row is not the start"),
    ([[0.0, 0.0, 0.0], [0.0, 0.0, 0.5]], r"the last row is 0\.5 rad from the joint goal"),
    ([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]], "non-finite"),
    ([[0.0, 0.0]], r"path has shape \(1, 2\)"),
], ids=["collision", "limits", "start", "goal", "nan", "shape"])
def test_recheck_catches_every_kind_of_false_success(corridor: apf3d.Scene, path: list,
                                                      reason: str) -> None:
    assert re.search(reason, stress.recheck(corridor, fake(path), PlannerOptions()) or "")


def test_recheck_accepts_true_successes_and_position_goals(corridor: apf3d.Scene) -> None:
    ok = [[0.0, 0.0, 0.0], [-0.3, 0.0, 0.0], [0.0, 0.0, 0.0]]
    assert stress.recheck(corridor, fake(ok), PlannerOptions()) is None
    ee = corridor.robot.end_effector_position(np.array([-0.3, 0.0, 0.0]))
    scene = apf3d.Scene("p", corridor.robot, corridor.start, apf3d.Goal(position=ee),
                        corridor.obstacles)
    assert stress.recheck(scene, fake(ok[:2]), PlannerOptions()) is None
    assert "from the position goal" in stress.recheck(scene, fake(ok), PlannerOptions())


def test_run_case_reports_invalid_and_crashes(monkeypatch: pytest.MonkeyPatch) -> None:
    scene = stress.random_scene("planar3", 1, 0)
    bad = {**scene, "start": [9.0, 0.0, 0.0]}
    case = stress.run_case(bad)
    assert case["status"] == "INVALID" and "start[0]" in case["error"]

    def boom(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("library bug")

    monkeypatch.setattr(apf3d.planning.apf, "plan", boom)
    case = stress.run_case(scene)
    assert case["status"] == "CRASH" and case["error"] == "RuntimeError: library bug"
    report = {"robot": "planar3", "seed": 1, "summary": stress.summarize([{**case, "index": 0}]),
              "cases": [{**case, "index": 0}]}
    assert report["summary"]["crashes"] == 1
    assert "CRASH seed 1 scene 0" in stress.format_table(report)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"robot": "kuka"}, "unknown robot 'kuka'"),
    ({"scenes": 0}, "scenes must be an integer >= 1"),
    ({"seed": -2}, "seed must be an integer >= 0"),
    ({"workers": 0}, "workers must be an integer >= 1"),
    ({"options": {"max_iteration": 3}}, "unknown planner option 'max_iteration'"),
])
def test_run_stress_rejects_bad_arguments(kwargs: dict[str, Any], message: str) -> None:
    args = {"robot": "planar3", "scenes": 1, "seed": 0, **kwargs}
    with pytest.raises(apf3d.InvalidParameter, match=message):
        stress.run_stress(**args)


# ------------------------------------------------------------------------------------ CLI
def test_cli_stress_table_json_and_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                              monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "STRESS.json"
    args = ["stress", "--robot", "planar3", "--scenes", "24", "--seed", "3",
            "--set", "max_iterations=150", "--out", str(out), "--progress"]
    assert main(args) == 0
    text = capsys.readouterr()
    lines = text.out.splitlines()
    assert lines[0].split() == ["robot", "seed", "generated", "solved", "false", "succ",
                                "unsolved", "invalid", "crashes"]
    row = lines[2].split()
    assert row[:3] == ["planar3", "3", "24"] and row[5:] == ["0", row[6], "0", "0"]
    assert "24/24" in text.err  # the progress bar (--progress: on off a terminal)
    doc = json.loads(out.read_text())
    assert doc["format"] == "stress/1" and doc["robot"] == "planar3" and doc["seed"] == 3
    assert doc["options"] == {"max_iterations": 150}
    assert doc["summary"]["generated"] == 24 and doc["summary"]["false_successes"] == 0
    assert int(row[3]) == doc["summary"]["solved"]
    assert all(len(c["path_sha256"]) == 64 for c in doc["cases"])
    assert not list(tmp_path.glob(".*"))  # written atomically, no temporary file left

    # a false success: exit 1, and the seed and scene are named
    calls = []

    def liar(scene: Any, result: Any, options: Any) -> str | None:
        calls.append(scene.name)
        return "collision at 0.005 rad: made up" if len(calls) == 2 else None

    monkeypatch.setattr(stress, "recheck", liar)
    assert main(args[:4] + ["6"] + args[5:]) == 1
    text = capsys.readouterr().out
    found = re.search(r"^FALSE SUCCESS seed 3 scene (\d+) \(stress_planar3_3_\d+\): "
                      r"collision at 0\.005 rad: made up$", text, re.M)
    assert found, text
    doc = json.loads(out.read_text())
    bad = doc["cases"][int(found.group(1))]
    assert bad["false_success"] and bad["scene"] == stress.random_scene("planar3", 3, bad["index"])
    assert len(bad["path"]) == bad["rows"]


def test_real_false_successes_are_found(capsys: pytest.CaptureFixture[str]) -> None:
    """With the planner's own validation off and no repulsion, the arm plows through
    obstacles and calls it a success: stress finds those false successes and exits 1."""
    code = main(["stress", "--robot", "planar3", "--scenes", "20", "--seed", "4", "--set",
                 "validate=false", "--set", "repulsive_gain=0", "--set", "max_iterations=150"])
    out = capsys.readouterr().out
    assert code == 1, out
    found = re.findall(r"^FALSE SUCCESS seed 4 scene (\d+) \(stress_planar3_4_\d+\): collision at "
                       r"0\.005 rad: step \d+: link link\d collides with obstacle \w+$", out, re.M)
    assert len(found) >= 2, out
    assert out.splitlines()[2].split()[5] == str(len(found))


@pytest.mark.parametrize(("args", "pattern"), [
    (["--scenes", "0"], r"scenes must be an integer >= 1, got 0"),
    (["--seed", "-1"], r"seed must be an integer >= 0, got -1"),
    (["--workers", "0"], r"workers must be an integer >= 1, got 0"),
    (["--robot", "kuka"], r"unknown robot 'kuka'; valid: panda, ur3, ur5"),
    (["--scenes", "x"], r"argument --scenes: invalid int value: 'x'"),
    (["--set", "max_iteration=3"], r"unknown planner option 'max_iteration'"),
    (["--set", "max_iterations"], r"--set expects OPTION=VALUE"),
    (["--out", "/nonexistent_dir/S.json"], r"cannot write /nonexistent_dir/S\.json: folder"),
])
def test_cli_stress_invalid_input(args: list[str], pattern: str,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    try:
        code = main(["stress", "--scenes", "1", *args])
    except SystemExit as exc:
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    assert code == 2 and out == "" and "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("apf3d: error: "), err
    assert re.search(pattern, lines[0]), lines[0]


def test_clutter_scenes_are_reproducible_blocked_and_collision_free() -> None:
    from apf3d.collision.validate import validate_path

    cases = stress.generate("panda", 2, 7, kind="clutter")
    assert [c.scene for c in cases] == [c.scene for c in stress.generate("panda", 2, 7, "clutter")]
    for case in cases:
        scene = scene_from_dict(case.scene)  # start and goal checked collision-free on loading
        names = [o.name for o in scene.obstacles]
        assert names[0] == "table"
        assert stress.CLUTTER_OBJECTS[0] <= len(names) - 1 <= stress.CLUTTER_OBJECTS[1]
        assert scene.goal.q is not None
        assert not validate_path(scene.robot, scene, np.array([scene.start, scene.goal.q])).valid
        for q in (scene.start, scene.goal.q):
            z = scene.robot.end_effector_position(q)[2]
            assert z > stress.TABLE_TOP + stress.HAND_Z[0] - 1e-9
    with pytest.raises(apf3d.InvalidParameter, match="unknown scene kind"):
        stress.generate("panda", 1, 0, kind="maze")


def test_clutter_reference_and_strategies_in_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("ompl")
    code = main(["stress", "--robot", "panda", "--kind", "clutter", "--scenes", "2",
                 "--reference", "5"])
    out = capsys.readouterr().out
    assert code == 0
    assert "RRTConnect" in out and "APF of those" in out
    assert "solved with escape" in out
