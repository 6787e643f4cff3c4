"""Tests of apf3d.tools.bench: tasks, running on an executor, summaries and the table."""

from __future__ import annotations

import concurrent.futures as cf
import io
import json
from pathlib import Path
from typing import Any

import pytest

from apf3d.exceptions import Apf3dError
from apf3d.tools import bench

START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
OBSTACLES = [
    {"name": "table", "type": "box", "position": [0.6, 0.0, 0.1],
     "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0], "half_extents": [0.3, 0.6, 0.1]},
    {"name": "ball", "type": "sphere", "position": [0.45, 0.25, 0.32], "radius": 0.08},
]
SCENE_TOML = f"""
name = "side_step"
robot = "panda"
start = {START}
[goal]
q = [-0.6, -0.5, 0.3, -2.0, 0.2, 1.9, 0.5]
[[obstacles]]
name = "post"
type = "cylinder"
position = [0.5, -0.5, 0.5]
radius = 0.05
length = 1.0
"""


def problem_set(problems: list[dict[str, Any]]) -> dict[str, Any]:
    return {"format": "problem-set/1", "robot": "panda", "scene": "tiny",
            "joint_names": [f"panda_joint{i}" for i in range(1, 8)],
            "locked_joints": {"panda_finger_joint1": 0.065, "panda_finger_joint2": 0.065},
            "problems": problems}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """A problem set (two valid problems, one with an out-of-limit goal) and a TOML scene."""
    root = tmp_path_factory.mktemp("bench")
    problems = [
        {"name": "reach", "start": START, "goal": [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785],
         "obstacles": OBSTACLES},
        {"name": "turn", "start": START, "goal": [-0.6, -0.5, 0.3, -2.0, 0.2, 1.9, 0.5],
         "obstacles": OBSTACLES},
        {"name": "bad", "start": START, "goal": [3.5, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785],
         "obstacles": OBSTACLES},
    ]
    ps = root / "tiny.json"
    ps.write_text(json.dumps(problem_set(problems)))
    scene = root / "side_step.toml"
    scene.write_text(SCENE_TOML)
    return [ps, scene]


@pytest.fixture(scope="module")
def serial(files: list[Path]) -> list[dict[str, Any]]:
    return bench.run_benchmark(bench.list_tasks(files))


def test_list_tasks(files: list[Path]) -> None:
    ps, scene = files
    tasks = bench.list_tasks(files, options={"max_step": 0.01, "attractive_gain": 2.0})
    assert [(t.file, t.index) for t in tasks] == [(str(ps), 0), (str(ps), 1), (str(ps), 2),
                                                 (str(scene), 0)]
    assert {t.planner for t in tasks} == {"apf"}
    assert tasks[0].options == (("attractive_gain", 2.0), ("max_step", 0.01))  # sorted
    assert bench.list_tasks([scene]) == [bench.Task(str(scene), 0, "apf", ())]


def test_list_tasks_of_an_unreadable_problem_set(tmp_path: Path) -> None:
    with pytest.raises(Apf3dError, match=r"nope\.json: cannot read problem set"):
        bench.list_tasks([tmp_path / "nope.json"])
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(Apf3dError, match=r"bad\.json: cannot read problem set"):
        bench.list_tasks([tmp_path / "bad.json"])
    (tmp_path / "noproblems.json").write_text('{"format": "problem-set/1"}')
    with pytest.raises(Apf3dError, match=r"noproblems\.json: cannot read problem set"):
        bench.list_tasks([tmp_path / "noproblems.json"])


def test_serial_results(files: list[Path], serial: list[dict[str, Any]]) -> None:
    ps = files[0]
    assert [p["name"] for p in serial] == ["reach", "turn", "tiny[2]", "side_step"]
    assert [p["set"] for p in serial] == ["tiny", "tiny", "tiny", "side_step"]
    for p in (serial[0], serial[1], serial[3]):
        assert p["status"] == "REACHED" and p["success"] is True
        assert p["false_success"] is False and p["collision"] is None
        assert p["path"][0] == START
        assert p["planning_time_s"] > 0 and p["min_clearance_m"] > 0
    assert serial[0]["path"][-1] == [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785]
    invalid = serial[2]
    assert invalid["status"] == "INVALID" and invalid["success"] is False
    assert invalid["error"] == (f"{ps}: problems[2].goal[0]: joint panda_joint1 = 3.5 is outside "
                                "its limits [-2.8973, 2.8973]")
    assert invalid["path"] == [] and invalid["planning_time_s"] is None
    json.dumps(serial)  # every result is JSON-ready


def test_thread_pool_gives_the_same_results(files: list[Path],
                                            serial: list[dict[str, Any]]) -> None:
    calls: list[tuple[int, int]] = []
    with cf.ThreadPoolExecutor(max_workers=2) as ex:
        threaded = bench.run_benchmark(bench.list_tasks(files), ex,
                                       lambda done, total: calls.append((done, total)))
    assert [p["name"] for p in threaded] == [p["name"] for p in serial]  # in task order
    assert [p["status"] for p in threaded] == [p["status"] for p in serial]
    assert [p["iterations"] for p in threaded] == [p["iterations"] for p in serial]
    assert [p["path"] for p in threaded] == [p["path"] for p in serial]
    assert calls == [(0, 4), (1, 4), (2, 4), (3, 4), (4, 4)]


def test_serial_progress(files: list[Path]) -> None:
    calls: list[tuple[int, int]] = []
    tasks = bench.list_tasks(files)[2:]  # the invalid problem and the scene
    results = bench.run_benchmark(tasks, None, lambda d, t: calls.append((d, t)))
    assert [p["status"] for p in results] == ["INVALID", "REACHED"]
    assert calls == [(0, 2), (1, 2), (2, 2)]
    assert bench.run_benchmark([]) == []


def test_run_task_reports_bad_options_as_invalid(files: list[Path]) -> None:
    (task,) = bench.list_tasks(files[1:], options={"max_iteration": 3})
    result = bench.run_task(task)
    assert result["status"] == "INVALID" and result["name"] == "side_step[0]"
    assert "unknown planner option 'max_iteration'" in result["error"]
    (task,) = bench.list_tasks(files[1:], options={"max_step": -0.5})
    result = bench.run_task(task)
    assert result["status"] == "INVALID" and result["success"] is False
    assert "max_step must be positive, got -0.5" in result["error"]


def test_run_task_never_raises_for_a_bad_problem(tmp_path: Path) -> None:
    path = tmp_path / "broken.json"
    path.write_text(json.dumps(problem_set([{"name": "p", "start": START, "goal": START,
                                             "planner": [1, 2]}])))
    result = bench.run_task(bench.Task(str(path), 0, "apf"))
    assert result["status"] == "INVALID"


# ------------------------------------------------------------------------- summary and table
def row(set_name: str, status: str, success: bool, time_s: float | None = 0.1,
        length: float = 1.0, clearance: float = 0.02, **extra: Any) -> dict[str, Any]:
    return {"set": set_name, "name": "x", "status": status, "success": success,
            "planning_time_s": time_s, "iterations": 3, "path_length_rad": length,
            "min_clearance_m": clearance, "path": [], **extra}


def test_summarize_counts_invalid_apart() -> None:
    problems = [
        row("shelf", "REACHED", True, 0.1, 1.0, 0.03),
        row("shelf", "REACHED", True, 0.3, 2.0, 0.01),
        row("shelf", "STUCK", False, 0.2),
        row("shelf", "INVALID", False, None),
        row("shelf", "INVALID", False, None),
        row("bin", "REACHED", False, 0.5, false_success=False),  # reached, path collides
        row("bin", "MAX_ITERATIONS", False, 0.4),
        row("table", "INVALID", False, None),
    ]
    summary = bench.summarize(problems)
    assert set(summary) == {"shelf", "bin", "table", "all"}
    shelf = summary["shelf"]
    assert (shelf["problems"], shelf["invalid"], shelf["solved"]) == (5, 2, 2)
    assert shelf["solved_pct"] == pytest.approx(100 * 2 / 3)  # of the 3 valid ones
    assert shelf["median_time_s"] == pytest.approx(0.2)
    assert shelf["median_path_length_rad"] == pytest.approx(1.5)
    assert shelf["min_clearance_m"] == pytest.approx(0.01)
    assert shelf["reached_but_colliding"] == 0 and shelf["false_successes"] == 0
    b = summary["bin"]
    assert (b["problems"], b["invalid"], b["solved"], b["solved_pct"]) == (2, 0, 0, 0.0)
    assert b["reached_but_colliding"] == 1
    assert b["median_time_s"] is None and b["min_clearance_m"] is None
    table = summary["table"]
    assert (table["problems"], table["invalid"], table["solved_pct"]) == (1, 1, 0.0)
    everything = summary["all"]
    assert (everything["problems"], everything["invalid"], everything["solved"]) == (8, 3, 2)
    assert everything["solved_pct"] == pytest.approx(40.0)  # 2 of 5 valid


def test_summarize_counts_false_successes() -> None:
    summary = bench.summarize([row("s", "REACHED", True, false_success=True),
                               row("s", "REACHED", True, false_success=False)])
    assert summary["s"]["false_successes"] == 1 and summary["s"]["solved_pct"] == 100.0


def test_format_table_names_every_set(serial: list[dict[str, Any]]) -> None:
    summary = bench.summarize(serial)
    text = bench.format_table(summary, "apf")
    lines = text.splitlines()
    assert lines[0].split()[:3] == ["planner", "set", "solved"]
    assert set(lines[1]) == {"-"}
    body = {line.split()[1]: line for line in lines[2:]}
    assert list(body) == ["side_step", "tiny", "all"]  # sorted, "all" last
    assert body["tiny"].split()[:5] == ["apf", "tiny", "2/2", "100%", "1"]
    assert body["side_step"].split()[:5] == ["apf", "side_step", "1/1", "100%", "0"]
    assert body["all"].split()[:5] == ["apf", "all", "3/3", "100%", "1"]
    only_invalid = bench.format_table(bench.summarize([row("void", "INVALID", False, None)]),
                                      "apf")
    assert "void" in only_invalid and " - " in only_invalid  # no times: dashes


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_shows_the_rate_and_the_time_left() -> None:
    out = _Tty()
    show = bench.progress_bar(out)
    for done in range(4):
        show(done, 3)
    text = out.getvalue()
    assert "3/3" in text and "problem/s" in text  # the rate
    assert "<00:00" in text  # the time left
    assert text.count("\n") <= 1  # redrawn in place, closed once


def test_progress_bar_off_a_terminal_unless_asked() -> None:
    out = io.StringIO()
    show = bench.progress_bar(out)
    for done in range(0, 11):
        show(done, 10)
    assert out.getvalue() == ""
    forced = io.StringIO()
    show = bench.progress_bar(forced, force=True)
    for done in range(2, 11):  # a resumed run starts at 2
        show(done, 10)
    assert "10/10" in forced.getvalue()


def test_make_executor() -> None:
    assert bench.make_executor(1) is None and bench.make_executor(0) is None
    ex = bench.make_executor(2)
    try:
        assert isinstance(ex, cf.ProcessPoolExecutor)
    finally:
        ex.shutdown()


def test_format_strategies_counts_solved_problems_per_escape() -> None:
    rows = [
        {"set": "cage", "success": True, "escaped_by": ["route", "reverse:route"]},
        {"set": "cage", "success": True, "escaped_by": ["route"]},
        {"set": "cage", "success": False, "escaped_by": ["virtual_target"]},
        {"set": "box", "success": True, "escaped_by": []},
    ]
    lines = bench.format_strategies(rows).splitlines()
    table = {line.split()[0]: [int(x) for x in line.split()[1:]] for line in lines[2:]}
    assert lines[0].split()[-3:] == ["cage", "box", "all"]
    assert table == {"(none)": [0, 1, 1], "reverse:route": [1, 0, 1], "route": [2, 0, 2]}
