"""Tests of the ``apf3d`` command line, run as ``python -m apf3d.cli`` in subprocesses.

Exit codes: 0 success, 1 valid input but not solved, 2 invalid input with one line on stderr and
never a traceback. Every command of this module runs once, a few at a time, in one fixture.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from apf3d.cli import main

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"
TABLE = SCENES / "panda_table.toml"
GAP = SCENES / "panda_gap.toml"
START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
NO_DIR = "/nonexistent_dir"


@dataclass(frozen=True)
class Run:
    args: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str


def run_cli(args: list[str], cwd: Path) -> Run:
    proc = subprocess.run([sys.executable, "-m", "apf3d.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)
    return Run(tuple(args), proc.returncode, proc.stdout, proc.stderr)


# ---------------------------------------------------------------------------- input files
def problem_set(problems: list[dict[str, Any]]) -> dict[str, Any]:
    return {"format": "problem-set/1", "robot": "panda", "scene": "tiny",
            "joint_names": JOINTS,
            "locked_joints": {"panda_finger_joint1": 0.065, "panda_finger_joint2": 0.065},
            "problems": problems}


TINY = problem_set([
    {"name": "reach", "start": START, "goal": [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785],
     "obstacles": [
         {"name": "table", "type": "box", "position": [0.6, 0.0, 0.1],
          "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0], "half_extents": [0.3, 0.6, 0.1]},
         {"name": "can", "type": "cylinder", "position": [0.3, -0.5, 0.5],
          "quaternion_xyzw": [0.0, 0.0, 0.0, 1.0], "radius": 0.03, "length": 0.12}]},
    {"name": "too_far", "start": START, "goal": [3.5, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785]},
])

SCENE_HEAD = f"""name = "bad"
robot = "panda"
start = {START}
"""

MBM_SCENE = """\
robot_state:
  joint_state:
    position: [0, 0, 0, 0, 0, 0, 0, 0, 0]
    name: [{names}]
name: ""
robot_model_name: panda
world:
  collision_objects:
    - id: crate
      primitive_poses:
        - position: [0.5, -0.25, 0.3]
          orientation: [0, 0, 0, 1]
      primitives:
        - type: box
          dimensions: [0.2, 0.3, 0.1]
"""
MBM_REQUEST = """\
planner_id: BKPIECEGood
goal_constraints:
  - joint_constraints:
{constraints}
start_state:
  joint_state:
    name: [{names}]
    position: [{positions}]
group_name: panda_arm
"""
MBM_GOAL = [0.1, 0.2, 0.3, -1.5, 0.5, 1.6, 0.7]


SIDE_STEP = f"""name = "side_step"
start = {START}
[robot]  # the robot of the problem set: loaded once per process
name = "panda"
locked_joints = {{ panda_finger_joint1 = 0.065, panda_finger_joint2 = 0.065 }}
[goal]
q = [-0.6, -0.5, 0.3, -2.0, 0.2, 1.9, 0.5]
[[obstacles]]
name = "post"
type = "cylinder"
position = [0.5, -0.5, 0.5]
radius = 0.05
length = 1.0
"""


def write_inputs(root: Path) -> None:
    (root / "tiny.json").write_text(json.dumps(TINY))
    (root / "side_step.toml").write_text(SIDE_STEP)
    (root / "bad.toml").write_text('name = "x"\nstart = [0.0,\n[goal\n')
    (root / "typo.toml").write_text("obstacle = []\n" + TABLE.read_text())
    (root / "limits.toml").write_text(SCENE_HEAD + "[goal]\nq = [3.5, 0, 0, -2, 0, 2, 0]\n")
    (root / "collide.toml").write_text(
        SCENE_HEAD + "[goal]\nq = [0.5, -0.785, 0, -2.356, 0, 1.571, 0.785]\n"
        '[[obstacles]]\nname = "ball"\ntype = "sphere"\nposition = [0.31, 0.0, 0.49]\n'
        "radius = 0.05\n")
    (root / "junk.stl").write_bytes(bytes(range(256)) * 7)
    (root / "junk.toml").write_text(
        SCENE_HEAD + "[goal]\nq = [0.5, -0.785, 0, -2.356, 0, 1.571, 0.785]\n"
        '[[obstacles]]\nname = "m"\ntype = "mesh"\nfile = "junk.stl"\nposition = [1, 1, 1]\n')
    (root / "broken.json").write_text(json.dumps(problem_set(
        [{"name": "p", "start": START, "goal": START, "planner": [1, 2]}])))
    names = ", ".join([*JOINTS, "panda_finger_joint1", "panda_finger_joint2"])
    family = root / "mbm" / "problems" / "box_panda"
    family.mkdir(parents=True)
    (family / "scene0001.yaml").write_text(MBM_SCENE.format(names=names))
    constraints = "\n".join(f"      - joint_name: {j}\n        position: {g}"
                            for j, g in zip(JOINTS, MBM_GOAL, strict=True))
    positions = ", ".join(str(v) for v in [*START, 0.04, 0.04])
    (family / "request0001.yaml").write_text(
        MBM_REQUEST.format(names=names, constraints=constraints, positions=positions))


# (id, arguments, regex the single stderr line must match after "apf3d: error: ").
# The first ones run in subprocesses (the real exit code and stderr of ``python -m apf3d.cli``);
# the others, through the same main(), in this process, to keep the suite fast.
SUBPROCESS_INVALID: list[tuple[str, list[str], str]] = [
    ("missing-file", ["plan", "nope.toml"], r"nope\.toml: cannot read file: No such file"),
    ("bad-toml", ["plan", "bad.toml"], r"bad\.toml: not valid TOML: "),
    ("unknown-key", ["plan", "typo.toml"], r"typo\.toml: obstacle: unknown key; valid keys: "),
    ("unknown-option", ["plan", str(TABLE), "--set", "max_iteration=5"],
     r"unknown planner option 'max_iteration'; valid options: .*max_iterations"),
    ("unwritable-out", ["plan", str(TABLE), "--out", f"{NO_DIR}/r.json"],
     rf"cannot write {NO_DIR}/r\.json: folder {NO_DIR} does not exist"),
    ("not-a-mesh", ["plan", "junk.toml"],  # coal's multi-line message is joined into one line
     r"junk\.toml: obstacles\[0\]\.file: cannot read mesh .*junk\.stl: "),
    ("unknown-flag", ["plan", str(TABLE), "--bogus"], r"unrecognized arguments: --bogus"),
    ("bench-missing-file", ["bench", "nope.json"], r"nope\.json: cannot read problem set"),
    ("profile-unknown-robot", ["profile", "--robot", "kuka", "--samples", "1"],
     r"unknown robot 'kuka'; valid names: panda, ur3, ur5, ur10, xarm7, z1, kinova, so100, so101, "
     r"baxter, tiago, planar3"),
]
IN_PROCESS_INVALID: list[tuple[str, list[str], str]] = [
    ("out-of-limits", ["plan", "limits.toml"],
     r"limits\.toml: goal\.q\[0\]: joint panda_joint1 = 3\.5 is outside its limits"),
    ("start-in-collision", ["plan", "collide.toml"],
     r"collide\.toml: start: start configuration is in collision: link panda_\w+ collides "
     r"with obstacle ball$"),
    ("bad-option-value", ["plan", str(TABLE), "--set", "max_iterations=abc"],
     r"max_iterations must be a number, got 'abc'"),
    ("set-without-value", ["plan", str(TABLE), "--set", "max_iterations"],
     r"--set expects OPTION=VALUE, got 'max_iterations'"),
    ("out-is-a-folder", ["plan", str(TABLE), "--out", "."], r"cannot write \.: it is a folder"),
    ("unknown-command", ["fly"], r"argument command: invalid choice: 'fly'"),
    ("bench-unknown-planner", ["bench", "--planner", "rrt", "tiny.json"],
     r"unknown planner 'rrt'; valid: apf"),
    ("bench-unwritable-out", ["bench", "tiny.json", "--out", f"{NO_DIR}/b.json"],
     rf"cannot write {NO_DIR}/b\.json: folder {NO_DIR} does not exist"),
    ("profile-bad-choice", ["profile", "--control-points", "all"],
     r"argument --control-points: invalid choice: 'all'"),
    ("import-mbm-missing", ["import-mbm", "nope_dir", "out"], r"nope_dir: no such file"),
]

# Invalid input that crashes today (library bugs), run in this process: main() lets the
# exception out, which ``python -m apf3d.cli`` prints as a traceback with exit code 1.
CRASHES: list[tuple[str, list[str], str, str]] = [
    ("profile-zero-samples", ["profile", "--samples", "0", "--obstacles", "1"], r"samples",
     "profile.py profile_step (line ~32-48) / cli.py _profile (line ~209) do not check --samples: "
     "0 samples reaches np.percentile of an empty array -> IndexError traceback, exit 1"),
    ("profile-negative-obstacles", ["profile", "--samples", "2", "--obstacles", "-1"],
     r"obstacles", "profile.py random_spheres (line ~27) gets n = -1: numpy ValueError "
     "'negative dimensions' traceback, exit 1; cli.py should reject --obstacles < 0"),
    ("bench-bad-problem", ["bench", "broken.json"], r"broken\.json: problems\[0\]\.planner",
     "scene.py _problem (line ~517) raises a bare TypeError for a non-object 'planner' and "
     "bench.py run_task (line ~71) / cli.py main (line ~91) only catch Apf3dError/OSError: "
     "traceback, exit 1"),
]

OK_RUNS: dict[str, list[str]] = {
    "plan": ["plan", str(TABLE), "--out", "R.json"],
    "unsolved": ["plan", str(GAP), "--set", "max_iterations=1", "--out", "U.json"],
    "bench1": ["bench", "tiny.json", "side_step.toml", "--out", "B1.json", "--progress"],
    "bench2": ["bench", "tiny.json", "side_step.toml", "--workers", "2", "--out", "B2.json"],
    "profile": ["profile", "--robot", "panda", "--obstacles", "3", "--samples", "5",
                "--out", "P.json"],
    "import-mbm": ["import-mbm", "mbm", "converted"],
}


@pytest.fixture(scope="module")
def cli(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Run]]:
    """Run every command of this module (cwd: a fresh folder with the inputs)."""
    root = tmp_path_factory.mktemp("cli")
    write_inputs(root)
    commands = dict(OK_RUNS)
    commands.update({name: args for name, args, _ in SUBPROCESS_INVALID})
    with cf.ThreadPoolExecutor(max_workers=4) as pool:
        futures = {name: pool.submit(run_cli, args, root) for name, args in commands.items()}
        return root, {name: f.result() for name, f in futures.items()}


def describe(run: Run) -> str:
    return f"apf3d {' '.join(run.args)} -> {run.returncode}\n{run.stdout}\n{run.stderr}"


def assert_one_line_error(run: Run, pattern: str) -> None:
    assert run.returncode == 2, describe(run)
    assert "Traceback" not in run.stderr, describe(run)
    lines = run.stderr.splitlines()
    assert len(lines) == 1, describe(run)
    assert lines[0].startswith("apf3d: error: "), describe(run)
    assert re.search(pattern, lines[0][len("apf3d: error: "):]), describe(run)
    assert run.stdout == "", describe(run)


# ------------------------------------------------------------------------------------ plan
def test_plan_writes_the_result(cli: tuple[Path, dict[str, Run]]) -> None:
    root, runs = cli
    run = runs["plan"]
    assert run.returncode == 0, describe(run)
    assert "Traceback" not in run.stderr
    out = run.stdout
    assert re.search(r"^scene: panda_table\s+robot: panda$", out, re.M), out
    assert re.search(r"^status: REACHED\s+success: True$", out, re.M), out
    assert re.search(r"^iterations: \d+\s+planning time: \d+\.\d ms$", out, re.M), out
    assert re.search(r"^minimum clearance: \d+\.\d mm\s+path length: \d+\.\d{3} rad$", out,
                     re.M), out

    data = json.loads((root / "R.json").read_text())
    assert {"scene", "robot", "joint_names", "status", "success", "iterations",
            "planning_time_s", "min_clearance_m", "path"} <= set(data)
    assert data["scene"] == "panda_table" and data["robot"] == "panda"
    assert data["joint_names"] == JOINTS
    assert data["status"] == "REACHED" and data["success"] is True
    assert isinstance(data["iterations"], int) and data["iterations"] >= 0
    assert data["planning_time_s"] > 0 and data["min_clearance_m"] > 0
    assert data["path"][0] == START  # exactly the start
    assert data["path"][-1] == [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785]  # exactly the goal
    assert all(len(row) == 7 for row in data["path"])
    assert data["collision"] is None
    assert not list(root.glob(".R.json.*"))  # no temporary file left behind


def test_unsolved_problem_exits_1(cli: tuple[Path, dict[str, Run]]) -> None:
    root, runs = cli
    run = runs["unsolved"]
    assert run.returncode == 1, describe(run)
    assert "Traceback" not in run.stderr and run.stderr == ""
    assert re.search(r"^status: MAX_ITERATIONS\s+success: False$", run.stdout, re.M)
    data = json.loads((root / "U.json").read_text())
    assert data["status"] == "MAX_ITERATIONS" and data["success"] is False
    assert 1 <= data["iterations"] <= 2  # 2 when a bidirectional descent runs both ends
    assert data["path"][0] == [-1.2, 0.3, 0.0, -1.9, 0.0, 2.2, 0.785]


# --------------------------------------------------------------------------- invalid input
@pytest.mark.parametrize(("name", "pattern"), [(n, p) for n, _, p in SUBPROCESS_INVALID],
                         ids=[n for n, _, _ in SUBPROCESS_INVALID])
def test_invalid_input_exits_2_with_one_line(cli: tuple[Path, dict[str, Run]], name: str,
                                             pattern: str) -> None:
    assert_one_line_error(cli[1][name], pattern)


def run_main(args: list[str], capsys: pytest.CaptureFixture[str]) -> Run:
    """main() in this process; argparse errors exit through SystemExit."""
    try:
        code = main(args)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return Run(tuple(args), int(code), out, err)


@pytest.mark.parametrize(("args", "pattern"), [(a, p) for _, a, p in IN_PROCESS_INVALID],
                         ids=[n for n, _, _ in IN_PROCESS_INVALID])
def test_invalid_input_in_process(cli: tuple[Path, dict[str, Run]], args: list[str],
                                  pattern: str, capsys: pytest.CaptureFixture[str],
                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(cli[0])
    assert_one_line_error(run_main(args, capsys), pattern)


@pytest.mark.filterwarnings("ignore:.*empty slice:RuntimeWarning",
                            "ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize(
    ("args", "pattern"),
    [pytest.param(a, p, id=n)
     for n, a, p, why in CRASHES])
def test_invalid_input_that_crashes(cli: tuple[Path, dict[str, Run]], args: list[str],
                                    pattern: str, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(cli[0])
    run = run_main(args, capsys)
    if args[0] == "bench":  # run_task promises: an invalid problem is INVALID, never raised
        assert run.returncode == 0 and "INVALID" not in run.stderr, describe(run)
    else:
        assert_one_line_error(run, pattern)


def test_no_command_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    out = capsys.readouterr()
    assert "usage: apf3d" in out.out
    assert out.err.count("\n") == 1 and "a command is required" in out.err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    import apf3d

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == apf3d.__version__


# ----------------------------------------------------------------------------------- bench
def test_bench_table_and_json(cli: tuple[Path, dict[str, Run]]) -> None:
    root, runs = cli
    run = runs["bench1"]
    assert run.returncode == 0, describe(run)
    assert "Traceback" not in run.stderr
    lines = run.stdout.splitlines()
    assert lines[0].split()[:3] == ["planner", "set", "solved"]
    end = next(k for k, line in enumerate(lines) if line.startswith("solved with escape"))
    rows = {line.split()[1]: line.split() for line in lines[2:end]}
    assert list(rows) == ["side_step", "tiny", "all"]
    strategies = {line.split()[0]: line.split()[1:] for line in lines[end + 2:]}
    assert strategies == {"(none)": ["1", "1", "2"]}  # both solved without an escape
    assert rows["tiny"][:5] == ["apf", "tiny", "1/1", "100%", "1"]  # the invalid one apart
    assert rows["side_step"][:5] == ["apf", "side_step", "1/1", "100%", "0"]
    assert rows["all"][:5] == ["apf", "all", "2/2", "100%", "1"]
    assert "3/3" in run.stderr and "problem/s" in run.stderr  # --progress: on off a terminal
    assert "wall time: " in run.stderr.splitlines()[-1]

    data = json.loads((root / "B1.json").read_text())
    assert {"planner", "problems", "summary"} <= set(data)
    assert data["planner"] == "apf"
    problems = data["problems"]
    assert [p["name"] for p in problems] == ["reach", "tiny[1]", "side_step"]
    for p in problems:
        assert {"set", "name", "status", "success", "planning_time_s", "iterations",
                "path"} <= set(p)
    reach, too_far, side = problems
    assert (reach["set"], reach["status"], reach["success"]) == ("tiny", "REACHED", True)
    assert reach["path"][0] == START and reach["planning_time_s"] > 0
    assert (too_far["set"], too_far["status"], too_far["success"]) == ("tiny", "INVALID", False)
    assert re.search(r"tiny\.json: problems\[1\]\.goal\[0\]: joint panda_joint1 = 3\.5 is "
                     r"outside its limits", too_far["error"])
    assert too_far["path"] == [] and too_far["planning_time_s"] is None
    assert (side["set"], side["status"], side["path"][0]) == ("side_step", "REACHED", START)
    summary = data["summary"]
    assert set(summary) == {"tiny", "side_step", "all"}
    assert (summary["tiny"]["problems"], summary["tiny"]["invalid"],
            summary["tiny"]["solved"], summary["tiny"]["solved_pct"]) == (2, 1, 1, 100.0)
    assert (summary["all"]["problems"], summary["all"]["invalid"]) == (3, 1)


def test_bench_workers_give_identical_paths(cli: tuple[Path, dict[str, Run]]) -> None:
    root, runs = cli
    assert runs["bench2"].returncode == 0, describe(runs["bench2"])
    one = json.loads((root / "B1.json").read_text())["problems"]
    two = json.loads((root / "B2.json").read_text())["problems"]
    assert [p["name"] for p in two] == [p["name"] for p in one]
    assert [p["status"] for p in two] == [p["status"] for p in one]
    assert [p["path"] for p in two] == [p["path"] for p in one]


# --------------------------------------------------------------------------- profile, mbm
def test_profile(cli: tuple[Path, dict[str, Run]]) -> None:
    root, runs = cli
    run = runs["profile"]
    assert run.returncode == 0, describe(run)
    assert "median us" in run.stdout and re.search(r"^panda\s+3\s", run.stdout, re.M)
    data = json.loads((root / "P.json").read_text())
    assert {"robot", "obstacles", "median_step_us", "p95_step_us", "breakdown"} <= set(data)
    assert data["robot"] == "panda" and data["obstacles"] == 3 and data["samples"] == 5
    assert 0 < data["median_step_us"] <= data["p95_step_us"]
    assert {"kinematics", "broad_phase", "narrow_phase",
            "fields_and_update"} <= set(data["breakdown"])
    assert all(v >= 0 for v in data["breakdown"].values())


def test_import_mbm(cli: tuple[Path, dict[str, Run]]) -> None:
    pytest.importorskip("yaml")
    root, runs = cli
    run = runs["import-mbm"]
    assert run.returncode == 0, describe(run)
    out = root / "converted" / "box.json"
    assert [(root / p).resolve() for p in run.stdout.split()] == [out.resolve()]
    doc = json.loads(out.read_text())
    assert doc["format"] == "problem-set/1" and doc["robot"] == "panda"
    assert doc["joint_names"] == JOINTS
    (problem,) = doc["problems"]
    assert problem["name"] == "box_0001"
    assert problem["start"] == START and problem["goal"] == MBM_GOAL
    (crate,) = problem["obstacles"]
    assert crate["type"] == "box" and crate["half_extents"] == [0.1, 0.15, 0.05]
