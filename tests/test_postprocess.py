"""Tests of apf3d.trajectory.smoothing: simplify, smooth, make_trajectory and ``plan
--trajectory``."""

from __future__ import annotations

import json
import logging
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, SCENES

import apf3d
from apf3d.collision.validate import validate_path
from apf3d.exceptions import Apf3dError, InvalidParameter
from apf3d.result import path_length
from apf3d.trajectory.smoothing import (
    MovingObstacleRetimingError,
    TrajectoryError,
    _MarginChecker,
    make_trajectory,
    simplify,
    smooth,
)
from apf3d.trajectory.timing import DEFAULT_ACCELERATION_LIMITS

pytest.importorskip("toppra")

STATIC = ("panda_gap", "panda_shelf")
RATE = 100.0
# Finite differences of the samples must stay within the limits up to this tolerance.
RTOL = 0.01
ATOL = 1e-6


@pytest.fixture(scope="module")
def planned():
    """One APF plan per static scene (and the thrown ball), planned once."""
    out = {}
    for name in (*STATIC, "panda_thrown_ball"):
        scene = apf3d.load_scene(SCENES / f"{name}.toml")
        result = apf3d.plan(scene)
        assert result.success, name
        out[name] = (scene, result)
    return out


@pytest.fixture(scope="module")
def simplified(planned):
    return {name: simplify(planned[name][0].robot, planned[name][0], planned[name][1].path)
            for name in STATIC}


@pytest.fixture(scope="module")
def trajectories(planned):
    return {name: make_trajectory(planned[name][0].robot, planned[name][0], planned[name][1],
                                  rate_hz=RATE) for name in STATIC}


@pytest.mark.parametrize("name", STATIC)
def test_trajectory_within_limits_valid_and_at_rest(name, planned, trajectories):
    scene, result = planned[name]
    robot, traj = scene.robot, trajectories[name]
    vmax = robot.velocity_limit
    amax = np.array(DEFAULT_ACCELERATION_LIMITS[robot.name])
    t, q, qd, qdd = traj.sample(RATE)
    assert t[0] == 0.0 and t[-1] == pytest.approx(traj.duration)
    dt = np.diff(t)
    assert np.all(dt > 0) and np.all(dt <= 1.0 / RATE + 1e-12)
    # finite differences of the samples
    v_fd = np.abs(np.diff(q, axis=0)) / dt[:, None]
    a_fd = np.abs(np.diff(qd, axis=0)) / dt[:, None]
    assert np.all(v_fd <= vmax * (1 + RTOL) + ATOL), (v_fd / vmax).max()
    assert np.all(a_fd <= amax * (1 + RTOL) + ATOL), (a_fd / amax).max()
    # and the exact derivatives at the samples
    assert np.all(np.abs(qd) <= vmax * (1 + RTOL) + ATOL)
    assert np.all(np.abs(qdd) <= amax * (1 + RTOL) + ATOL)
    # starts at the start, ends at rest at the goal
    np.testing.assert_allclose(q[0], result.path[0], atol=1e-9)
    np.testing.assert_allclose(q[0], scene.start, atol=1e-9)
    np.testing.assert_allclose(q[-1], scene.goal.q, atol=1e-9)
    assert np.all(qd[0] == 0.0) and np.all(qd[-1] == 0.0)
    # collision-free at the sampled resolution (densely interpolated between samples)
    check = validate_path(robot, scene, q)
    assert check.valid, check.collision
    assert traj.duration > 0.0


@pytest.mark.parametrize("name", STATIC)
def test_simplify_is_deterministic_and_shortens_apf_paths(name, planned, simplified):
    scene, result = planned[name]
    a = simplified[name]
    np.testing.assert_array_equal(a, simplify(scene.robot, scene, result.path, seed=0))
    assert path_length(a) < 0.95 * result.path_length
    assert len(a) < len(result.path)
    np.testing.assert_array_equal(a[0], result.path[0])
    np.testing.assert_array_equal(a[-1], result.path[-1])
    assert validate_path(scene.robot, scene, a).valid


def _on_polyline(points: np.ndarray, path: np.ndarray, tol: float = 1e-7) -> np.ndarray:
    a, b = path[:-1], path[1:]
    d = b - a
    dd = np.maximum((d * d).sum(axis=1), 1e-300)
    rel = points[:, None, :] - a[None]
    lam = np.clip((rel * d[None]).sum(axis=-1) / dd[None], 0.0, 1.0)
    closest = a[None] + lam[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1).min(axis=1) <= tol


def test_simplify_clearance_margin_holds_on_new_segments(planned):
    scene, result = planned["panda_shelf"]
    margin = 0.02
    out = simplify(scene.robot, scene, result.path, clearance=margin)
    assert validate_path(scene.robot, scene, out).valid
    assert path_length(out) < result.path_length
    probe = _MarginChecker(scene.robot, scene.obstacles, margin)
    new_segments = 0
    for qa, qb in zip(out[:-1], out[1:], strict=True):
        n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / 0.01 - 1e-9)))
        pts = qa + (qb - qa) * (np.arange(1, n + 1) / n)[:, None]
        if np.all(_on_polyline(pts, result.path)):
            continue  # a piece of the planned path, kept as it is
        new_segments += 1
        worst = min(probe.clearance(q)[0] for q in pts)
        assert worst >= margin - 1e-9, worst
    assert new_segments > 0
    with pytest.raises(InvalidParameter, match="clearance"):
        simplify(scene.robot, scene, result.path, clearance=-1.0)


def test_smooth_rounds_corners_and_stays_valid(planned, simplified):
    scene, _ = planned["panda_gap"]
    simple = simplified["panda_gap"]
    rounded = smooth(scene.robot, scene, simple)
    assert len(rounded) > len(simple)  # at least one corner became an arc
    assert path_length(rounded) <= path_length(simple) + 1e-12
    np.testing.assert_array_equal(rounded[0], simple[0])
    np.testing.assert_array_equal(rounded[-1], simple[-1])
    assert validate_path(scene.robot, scene, rounded).valid
    np.testing.assert_array_equal(smooth(scene.robot, scene, simple, radius=0.0), simple)


def test_fallback_is_logged_and_invalid_paths_raise(planned, monkeypatch, caplog):
    import apf3d.trajectory.smoothing as pp

    scene, result = planned["panda_gap"]
    straight = np.linspace(scene.start, scene.goal.q, 5)
    assert not validate_path(scene.robot, scene, straight).valid  # through the gap's walls
    # a smoothing that returns a colliding path: make_trajectory must fall back
    monkeypatch.setattr(pp, "_smooth", lambda *a, **k: straight)
    with caplog.at_level(logging.INFO, logger="apf3d.trajectory.smoothing"):
        traj = make_trajectory(scene.robot, scene, result)
    # to the simplified path, or to its 5 mm margin variant when that one's timing collides
    assert "fell back to the simplified" in caplog.text
    _, q, _, _ = traj.sample(RATE)
    assert validate_path(scene.robot, scene, q).valid
    # a colliding input path is never timed
    with pytest.raises(TrajectoryError, match="collides"):
        make_trajectory(scene.robot, scene, straight)
    assert issubclass(TrajectoryError, Apf3dError)


def test_unsolved_result_and_bad_options_raise(planned):
    scene, _ = planned["panda_gap"]
    failed = apf3d.plan(scene, {"max_iterations": 2})
    assert not failed.success
    with pytest.raises(TrajectoryError, match="not a validated solution"):
        make_trajectory(scene.robot, scene, failed)
    path = np.array([scene.start, scene.start + 0.01])
    with pytest.raises(InvalidParameter, match="rate_hz"):
        make_trajectory(scene.robot, scene, path, rate_hz=0.0)
    slow = make_trajectory(scene.robot, scene, path, simplify=False, smooth=False,
                           acceleration_limits=np.full(7, 0.5))
    fast = make_trajectory(scene.robot, scene, path, simplify=False, smooth=False)
    assert slow.duration > fast.duration


def test_moving_obstacle_scene_retimes_validly_or_raises(planned):
    scene, result = planned["panda_thrown_ball"]
    assert any(o.is_moving for o in scene.obstacles)
    try:
        traj = make_trajectory(scene.robot, scene, result, rate_hz=RATE)
    except MovingObstacleRetimingError as exc:
        msg = str(exc)
        assert "cannot be retimed" in msg and "ball" in msg and "planner clock" in msg
        assert isinstance(exc, TrajectoryError)
    else:  # pragma: no cover - depends on the planned path
        t, q, _, _ = traj.sample(RATE)
        assert validate_path(scene.robot, scene, q, t=t).valid
    with pytest.raises(InvalidParameter, match="static obstacles"):
        simplify(scene.robot, scene, result.path)


def test_cli_plan_writes_trajectory_json_and_real_time_replay(tmp_path):
    out, html = tmp_path / "traj.json", tmp_path / "replay.html"
    proc = subprocess.run(
        [sys.executable, "-m", "apf3d.cli", "plan", str(SCENES / "panda_table.toml"),
         "--trajectory", str(out), "--rate", "50", "--html", str(html)],
        capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    assert set(data) == {"joint_names", "rate_hz", "t", "q", "qd", "qdd"}
    assert data["rate_hz"] == 50.0
    t = np.array(data["t"])
    q, qd, qdd = (np.array(data[k]) for k in ("q", "qd", "qdd"))
    assert q.shape == qd.shape == qdd.shape == (len(t), 7)
    assert np.allclose(np.diff(t)[:-1], 0.02)
    assert "trajectory:" in proc.stdout
    # the replay lasts as long as the trajectory (real time), not the planner clock
    durations = [float(x) for x in re.findall(r'"duration":\s*([0-9.eE+-]+)', html.read_text())]
    assert any(abs(d - t[-1]) < 1e-6 for d in durations), (durations, t[-1])


def test_cli_rejects_a_bad_rate_before_planning(tmp_path, capsys):
    from apf3d.cli import main

    code = main(["plan", str(SCENES / "panda_table.toml"), "--trajectory",
                 str(tmp_path / "t.json"), "--rate", "-1"])
    assert code == 2 and "--rate" in capsys.readouterr().err
    assert not (tmp_path / "t.json").exists()


def test_cli_bench_trajectory_prints_the_table_and_writes_the_rows(tmp_path, capsys):
    pytest.importorskip("ompl")
    from apf3d.cli import main

    out = tmp_path / "rows.json"
    code = main(["bench-trajectory", str(SCENES / "panda_gap.toml"), "--every", "1",
                 "--out", str(out)])
    assert code == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].split()[:6] == ["set", "run", "inv", "apf", "rrt", "both"]
    gap = next(line for line in lines if line.startswith("panda_gap "))
    assert gap.split()[:6] == ["panda_gap", "1", "0", "1", "1", "1"]
    assert re.match(r"wall time: \d+ s$", lines[-1])
    assert "panda_gap[0]: apf True rrt True" in captured.err
    (row,) = json.loads(out.read_text())
    assert row["file"] == "panda_gap" and row["index"] == 0
    assert row["apf_processed"] <= row["apf_simplified"] <= row["apf_raw"]
    assert row["rrt_shortcut"] <= row["rrt_raw"]
    assert row["apf_duration"] > 0 and row["rrt_duration"] > 0
