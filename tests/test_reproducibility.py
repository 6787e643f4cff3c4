"""Reproducibility: the same scene, options and seed give a bit-identical path.

Across repeated runs in one process, a freshly built robot, fresh processes with other hash
seeds, ``apf3d bench --workers 1`` and ``--workers 2``, the API and ``apf3d plan --out``
(floats round-trip through JSON exactly), and ``apf3d stress`` with one or two workers.
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import SCENES
from hypothesis import given, settings
from hypothesis import strategies as st

import apf3d
from apf3d.cli import main
from apf3d.problems.loading import load_scene
from apf3d.result import write_json_atomic
from apf3d.tools import stress

SHIPPED = ["paper_fig6", "panda_table", "ur5_pole", "panda_thrown_ball"]  # the last one moves
STRESS_CASES = [0, 1, 2, 6]  # seed 11 planar3: solved, position goal, escapes (solved or not)
TRAP = {  # unreachable goal: every escape strategy runs, the seeded random walk included
    "name": "trap", "robot": "planar3", "start": [0.0, 0.0, 0.0],
    "goal": {"position": [3.0, 0.0, 0.0]},
    "obstacles": [{"name": "ball", "type": "sphere", "position": [0.0, 1.5, 0.0], "radius": 0.1}],
    "planner": {"max_escapes": 3, "max_iterations": 400, "seed": 7},
}


@pytest.fixture(scope="module")
def problems(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """TOML files: shipped scenes, random stress scenes (150-iteration cap), the trap."""
    root = tmp_path_factory.mktemp("repro")
    files = [SCENES / f"{name}.toml" for name in SHIPPED]
    for k in STRESS_CASES:
        scene = {**stress.random_scene("planar3", 11, k), "planner": {"max_iterations": 150}}
        files.append(root / f"stress_{k}.toml")
        files[-1].write_text(stress.to_toml(scene))
    files.append(root / "trap.toml")
    files[-1].write_text(stress.to_toml(TRAP))
    return files


@pytest.fixture(scope="module")
def reference(problems: list[Path]) -> dict[str, apf3d.PlanResult]:
    return {p.stem: apf3d.plan(load_scene(p)) for p in problems}


def same(a: apf3d.PlanResult, b: apf3d.PlanResult) -> None:
    assert a.status == b.status
    assert a.path.dtype == b.path.dtype == np.float64
    assert np.array_equal(a.path, b.path)
    assert a.path.tobytes() == b.path.tobytes()  # bit-identical (-0.0 and +0.0 differ here)
    assert np.array_equal(a.clearance, b.clearance, equal_nan=True)
    assert np.array_equal(a.potential, b.potential, equal_nan=True)
    assert np.array_equal(a.t, b.t)
    assert a.segments == b.segments and a.iterations == b.iterations
    assert [(e.iteration, e.kind, e.strategy, e.succeeded) for e in a.events] == \
        [(e.iteration, e.kind, e.strategy, e.succeeded) for e in b.events]


def test_the_problems_cover_escapes_and_moving_obstacles(reference: dict[str, Any]) -> None:
    strategies = {e.strategy for r in reference.values() for e in r.events}
    assert {"route", "virtual_target", "virtual_obstacle"} <= strategies, strategies
    assert reference["panda_thrown_ball"].success and reference["paper_fig6"].success
    assert any(not r.success for r in reference.values())


def test_repeated_runs_are_bit_identical(problems: list[Path],
                                         reference: dict[str, apf3d.PlanResult]) -> None:
    for path in problems:
        same(apf3d.plan(load_scene(path)), reference[path.stem])


def test_a_fresh_robot_gives_the_same_path(problems: list[Path],
                                           reference: dict[str, apf3d.PlanResult]) -> None:
    """No state hides in the (cached) robot: a newly built one plans the same."""
    for path in problems:
        scene = load_scene(path)
        if scene.robot.name != "planar3":
            continue
        fresh = dataclasses.replace(scene, robot=apf3d.Robot.from_example("planar3"))
        assert fresh.robot is not scene.robot
        same(apf3d.plan(fresh), reference[path.stem])


_DIGESTS = """
import json, sys
import apf3d
from apf3d.tools.stress import path_digest
print(json.dumps({p: path_digest(apf3d.plan(apf3d.load_scene(p)).path) for p in sys.argv[1:]}))
"""


def _fresh_digests(problems: list[Path], hash_seed: str, before: str = "") -> dict[str, str]:
    """Path digests of ``problems`` planned in a new process (after running ``before``)."""
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    proc = subprocess.run([sys.executable, "-c", before + _DIGESTS, *map(str, problems)],
                          env=env, capture_output=True, text=True, timeout=300, check=True)
    return json.loads(proc.stdout.splitlines()[-1])


def test_a_fresh_process_with_another_hash_seed(problems: list[Path]) -> None:
    """String hashing (set and dict order of names) must not leak into the path: two fresh
    processes with different hash seeds plan the same paths."""
    assert _fresh_digests(problems, "4242") == _fresh_digests(problems, "17")


def test_this_process_and_a_fresh_one_agree(problems: list[Path],
                                            reference: dict[str, apf3d.PlanResult]) -> None:
    """The reference was planned in this test process, after whatever the tests before it
    computed; a fresh process plans the same paths."""
    assert _fresh_digests(problems, "17") == {str(p): stress.path_digest(reference[p.stem].path)
                                              for p in problems}


_BOX_QUERY = """
import coal, numpy as np
coal.distance(coal.Box(0.02, 0.02, 0.05), coal.Transform3s(np.eye(3), np.zeros(3)),
              coal.Box(0.1, 0.1, 0.5), coal.Transform3s(np.eye(3), np.array([0.1, 0.0, 0.0])),
              coal.DistanceRequest(), coal.DistanceResult())
"""


def test_what_a_process_computed_before_does_not_change_a_path(problems: list[Path]) -> None:
    """A coal box-box query before apf3d is imported (it switched coal's later box-box results,
    which changed paths by ~1e-13 rad) leaves the paths as a fresh process plans them:
    ``apf3d.collision.distance`` makes that switch at import."""
    assert _fresh_digests(problems, "17", _BOX_QUERY) == _fresh_digests(problems, "17")


def run_main(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_bench_one_and_two_workers_and_the_api_agree(problems: list[Path], tmp_path: Path,
                                                      reference: dict[str, apf3d.PlanResult],
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    runs = {}
    for workers in ("1", "2"):
        out = tmp_path / f"B{workers}.json"
        code, _, err = run_main(["bench", *map(str, problems), "--workers", workers,
                                 "--out", str(out)], capsys)
        assert code == 0, err
        runs[workers] = json.loads(out.read_text())["problems"]
    one, two = runs["1"], runs["2"]
    assert [p["name"] for p in one] == [p["name"] for p in two]
    assert len(one) == len(problems)
    for a, b, path in zip(one, two, problems, strict=True):
        assert (a["status"], a["iterations"]) == (b["status"], b["iterations"])
        assert a["path"] == b["path"]  # lists of floats: exact equality
        api = reference[path.stem]
        assert a["status"] == api.status.value
        assert np.array_equal(np.array(a["path"], dtype=float), api.path)
        assert np.array(a["path"], dtype=float).tobytes() == api.path.tobytes()


def test_api_and_cli_plan_out_agree(problems: list[Path], tmp_path: Path,
                                    reference: dict[str, apf3d.PlanResult],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    for path in problems:
        out = tmp_path / f"{path.stem}.json"
        code, stdout, err = run_main(["plan", str(path), "--out", str(out)], capsys)
        api = reference[path.stem]
        assert code == (0 if api.success else 1), (code, stdout, err)
        doc = json.loads(out.read_text())
        assert doc["status"] == api.status.value and doc["iterations"] == api.iterations
        cli_path = np.array(doc["path"], dtype=float)
        assert np.array_equal(cli_path, api.path) and cli_path.tobytes() == api.path.tobytes()
        assert np.array(doc["t"], dtype=float).tobytes() == api.t.tobytes()


def test_the_console_script_agrees(problems: list[Path], tmp_path: Path,
                                   reference: dict[str, apf3d.PlanResult]) -> None:
    """The real ``python -m apf3d.cli plan --out`` in a fresh process."""
    path = problems[STRESS_CASES.index(2) + len(SHIPPED)]  # an escape was taken
    out = tmp_path / "R.json"
    proc = subprocess.run([sys.executable, "-m", "apf3d.cli", "plan", str(path), "--out",
                           str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1) and proc.stderr == "", proc.stderr
    cli_path = np.array(json.loads(out.read_text())["path"], dtype=float)
    assert cli_path.tobytes() == reference[path.stem].path.tobytes()


def test_stress_one_and_two_workers_agree() -> None:
    one = stress.run_stress("planar3", 8, seed=2, workers=1, options={"max_iterations": 100})
    two = stress.run_stress("planar3", 8, seed=2, workers=2, options={"max_iterations": 100})
    keys = ("index", "name", "status", "success", "iterations", "rows", "path_sha256")
    assert [[c[k] for k in keys] for c in one["cases"]] == [[c[k] for k in keys]
                                                            for c in two["cases"]]
    scene = stress.random_scene("planar3", 2, 5)
    api = apf3d.plan(apf3d.problems.loading.scene_from_dict(scene), {"max_iterations": 100})
    assert one["cases"][5]["path_sha256"] == stress.path_digest(api.path)


# -------------------------------------------------------------------- JSON float round trip
def bits(x: float) -> bytes:
    return struct.pack("<d", x)


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=20))
def test_floats_round_trip_through_json_exactly(values: list[float]) -> None:
    back = json.loads(json.dumps(values, indent=1))
    assert [bits(v) for v in back] == [bits(v) for v in values]


def test_result_json_keeps_every_bit(tmp_path: Path) -> None:
    special = [0.0, -0.0, 5e-324, -5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
               0.1, 1 / 3, np.pi, np.nextafter(1.0, 2.0)]
    write_json_atomic(tmp_path / "x.json", {"path": [special]})
    back = json.loads((tmp_path / "x.json").read_text())["path"][0]
    assert [bits(v) for v in back] == [bits(float(v)) for v in special]
