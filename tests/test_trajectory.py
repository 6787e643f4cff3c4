"""Tests of apf3d.trajectory.timing: TOPP-RA time parameterization and the exports."""

from __future__ import annotations

import csv
import json
import logging
import math
import os

import numpy as np
import pytest

from apf3d.exceptions import DimensionMismatch, InvalidParameter
from apf3d.trajectory.timing import (
    DEFAULT_ACCELERATION_LIMITS,
    LIMIT_SAFETY_FACTOR,
    Trajectory,
    time_parameterize,
)

pytest.importorskip("toppra")

PANDA_V = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_A = np.array(DEFAULT_ACCELERATION_LIMITS["panda"])
NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))

# Finite differences of samples must stay within the limits up to this tolerance.
RTOL = 0.01
ATOL = 1e-6


def wiggly_path(seed: int, steps: int = 300, step: float = 0.02, wiggle: float = 0.5):
    """A random 7-DoF polyline of ``steps`` segments of ``step`` rad whose direction wanders."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=7)
    d /= np.linalg.norm(d)
    q = [rng.uniform(-1.0, 1.0, 7)]
    for _ in range(steps):
        d = d + wiggle * rng.normal(size=7)
        d /= np.linalg.norm(d)
        q.append(q[-1] + step * d)
    return np.array(q)


def distance_to_polyline(q: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Euclidean distance of each row of ``q`` to the polyline ``path``."""
    a, b = path[:-1], path[1:]
    d = b - a
    dd = np.maximum((d * d).sum(axis=1), 1e-300)
    out = np.empty(q.shape[0])
    for k in range(0, q.shape[0], 1000):
        chunk = q[k : k + 1000]
        rel = chunk[:, None, :] - a[None]
        lam = np.clip((rel * d[None]).sum(axis=-1) / dd[None], 0.0, 1.0)
        closest = a[None] + lam[..., None] * d[None]
        out[k : k + 1000] = np.linalg.norm(chunk[:, None, :] - closest, axis=-1).min(axis=1)
    return out


def assert_within_limits(traj: Trajectory, vmax, amax, rate_hz: float) -> None:
    t, q, qd, qdd = traj.sample(rate_hz)
    dt = np.diff(t)[:, None]
    v_fd = np.diff(q, axis=0) / dt
    a_fd = np.diff(qd, axis=0) / dt
    vmax, amax = np.asarray(vmax), np.asarray(amax)
    for what, values, limit in (
        ("finite-difference velocity", v_fd, vmax),
        ("finite-difference acceleration", a_fd, amax),
        ("velocity", qd, vmax),
        ("acceleration", qdd, amax),
    ):
        ratio = np.abs(values) / limit
        worst = np.unravel_index(np.argmax(ratio), ratio.shape)
        assert np.all(np.abs(values) <= limit * (1.0 + RTOL) + ATOL), (
            f"{what} at {rate_hz} Hz exceeds the limit by a factor {ratio[worst]:.4f} "
            f"(sample {worst[0]}, joint {worst[1]})"
        )


@pytest.fixture(scope="module")
def wiggly():
    path = wiggly_path(0)
    return path, time_parameterize(path, PANDA_V, PANDA_A, joint_names=NAMES)


@pytest.fixture(scope="module")
def short():
    path = wiggly_path(1, steps=40)
    return path, time_parameterize(path, PANDA_V, PANDA_A, joint_names=NAMES)


# -- limits, endpoints, geometry -------------------------------------------------------------


@pytest.mark.parametrize("rate_hz", [100.0, 250.0, 1000.0])
def test_wiggly_path_respects_limits(wiggly, rate_hz):
    _, traj = wiggly
    assert_within_limits(traj, PANDA_V, PANDA_A, rate_hz)


def test_scaled_limits_respected_and_slower(wiggly):
    path, fast = wiggly
    slow = time_parameterize(
        path[:61],
        PANDA_V,
        PANDA_A,
        joint_names=NAMES,
        velocity_scale=0.5,
        acceleration_scale=0.25,
    )
    assert_within_limits(slow, 0.5 * PANDA_V, 0.25 * PANDA_A, 500.0)
    full = time_parameterize(path[:61], PANDA_V, PANDA_A, joint_names=NAMES)
    assert slow.duration > 1.5 * full.duration


def test_starts_at_start_and_ends_at_rest_at_goal(wiggly):
    path, traj = wiggly
    t, q, qd, qdd = traj.sample(100.0)
    assert t[0] == 0.0 and t[-1] == traj.duration
    np.testing.assert_array_equal(q[0], path[0])
    np.testing.assert_allclose(q[-1], path[-1], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(qd[0], np.zeros(7))
    np.testing.assert_array_equal(qd[-1], np.zeros(7))
    # Just inside the ends the motion is slow: it really starts and stops smoothly.
    q_eps, qd_eps, _ = traj.at(traj.duration - 1e-4)
    assert np.all(np.abs(qd_eps) <= PANDA_A * 1e-4 * 1.01)
    # Outside [0, duration] the robot holds still.
    q_after, qd_after, qdd_after = traj.at(traj.duration + 5.0)
    np.testing.assert_allclose(q_after, path[-1], rtol=0, atol=1e-12)
    assert not qd_after.any() and not qdd_after.any()
    q_before, qd_before, qdd_before = traj.at(-1.0)
    np.testing.assert_array_equal(q_before, path[0])
    assert not qd_before.any() and not qdd_before.any()


def test_stays_close_to_the_polyline(wiggly):
    path, traj = wiggly
    _, q, _, _ = traj.sample(300.0)
    deviation = distance_to_polyline(q, path)
    # Default max_deviation is 1e-3 rad (Euclidean, joint space).
    assert deviation.max() <= 1e-3 + 1e-9, deviation.max()


def test_looser_deviation_is_faster_and_bounded():
    path = wiggly_path(2, steps=60)
    tight = time_parameterize(path, PANDA_V, PANDA_A, joint_names=NAMES, max_deviation=5e-4)
    loose = time_parameterize(path, PANDA_V, PANDA_A, joint_names=NAMES, max_deviation=5e-3)
    for traj, tol in ((tight, 5e-4), (loose, 5e-3)):
        _, q, _, _ = traj.sample(300.0)
        assert distance_to_polyline(q, path).max() <= tol + 1e-9
    assert loose.duration < tight.duration


def test_straight_line_is_time_optimal_trapezoid():
    """Every joint moves 1 rad: joint 2 (7.5 rad/s^2) is the bottleneck, trapezoidal profile."""
    path = np.array([np.zeros(7), np.ones(7)])
    traj = time_parameterize(path, PANDA_V, PANDA_A, joint_names=NAMES)
    v = PANDA_V[1] * LIMIT_SAFETY_FACTOR
    a = PANDA_A[1] * LIMIT_SAFETY_FACTOR
    expected = 1.0 / v + v / a  # cruise reached since sqrt(d * a) > v
    assert expected <= traj.duration <= expected * 1.005
    _, q, qd, _ = traj.sample(1000.0)
    # Straight: all joints stay equal (no overshoot of the spline) and reach the cruise speed.
    np.testing.assert_allclose(q - q[:, :1], 0.0, atol=1e-12)
    assert np.abs(qd[:, 1]).max() == pytest.approx(v, rel=1e-3)
    assert_within_limits(traj, PANDA_V, PANDA_A, 1000.0)


def test_reversal_and_sharp_corner_do_not_overshoot():
    """A there-and-back path and an L-shaped path of long segments stay on the polyline."""
    z, e0, e1 = np.zeros(3), np.eye(3)[0], np.eye(3)[1]
    for path in (np.array([z, 0.5 * e0, z]), np.array([z, e0, e0 + e1])):
        traj = time_parameterize(path, [2.0] * 3, [5.0] * 3, joint_names=("a", "b", "c"))
        _, q, _, _ = traj.sample(1000.0)
        assert distance_to_polyline(q, path).max() <= 1e-3 + 1e-9
        assert q[:, 0].max() <= path[:, 0].max() + 1e-3
        assert_within_limits(traj, [2.0] * 3, [5.0] * 3, 1000.0)


def test_duplicate_waypoints_are_ignored(short):
    path, traj = short
    doubled = np.repeat(path, 2, axis=0)
    again = time_parameterize(doubled, PANDA_V, PANDA_A, joint_names=NAMES)
    np.testing.assert_array_equal(again.breakpoints, traj.breakpoints)
    np.testing.assert_array_equal(again.coefficients, traj.coefficients)


def test_deterministic(short):
    path, traj = short
    again = time_parameterize(path.copy(), PANDA_V.copy(), PANDA_A.copy(), joint_names=NAMES)
    np.testing.assert_array_equal(again.breakpoints, traj.breakpoints)
    np.testing.assert_array_equal(again.coefficients, traj.coefficients)
    assert again.to_dict(200.0) == traj.to_dict(200.0)


@pytest.mark.parametrize(
    "path",
    [np.array([[0.1, 0.2, 0.3]]), np.tile([0.1, 0.2, 0.3], (5, 1))],
    ids=["single-point", "all-equal"],
)
def test_degenerate_path_gives_a_zero_duration_hold(path, tmp_path):
    traj = time_parameterize(path, [1.0] * 3, [1.0] * 3, joint_names=("a", "b", "c"))
    assert traj.duration == 0.0
    t, q, qd, qdd = traj.sample(100.0)
    np.testing.assert_array_equal(t, [0.0])
    np.testing.assert_array_equal(q, path[:1])
    assert not qd.any() and not qdd.any()
    ros = traj.to_ros_joint_trajectory()
    assert len(ros["points"]) == 1
    assert ros["points"][0]["time_from_start"] == {"sec": 0, "nanosec": 0}
    assert json.loads(traj.to_json(tmp_path / "hold.json").read_text())["t"] == [0.0]


def test_tiny_motion_is_still_exact():
    path = np.array([np.zeros(7), np.full(7, 1e-7)])
    traj = time_parameterize(path, PANDA_V, PANDA_A, joint_names=NAMES)
    assert 0.0 < traj.duration < 1e-2
    _, q, qd, _ = traj.sample(1e5)
    np.testing.assert_array_equal(q[0], path[0])
    np.testing.assert_allclose(q[-1], path[-1], rtol=0, atol=1e-18)
    assert not qd[-1].any()


def test_at_matches_sample_and_scipy_ppoly(short):
    _, traj = short
    t, q, qd, qdd = traj.sample(50.0)
    k = len(t) // 3
    q_k, qd_k, qdd_k = traj.at(t[k])
    np.testing.assert_array_equal(q_k, q[k])
    np.testing.assert_array_equal(qd_k, qd[k])
    np.testing.assert_array_equal(qdd_k, qdd[k])
    interpolate = pytest.importorskip("scipy.interpolate")
    pp = interpolate.PPoly(traj.coefficients, traj.breakpoints)
    inner = slice(1, -1)  # the ends are forced exactly to rest
    np.testing.assert_allclose(pp(t[inner]), q[inner], rtol=0, atol=1e-12)
    np.testing.assert_allclose(pp.derivative()(t[inner]), qd[inner], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pp.derivative(2)(t[inner]), qdd[inner], rtol=0, atol=1e-6)


@pytest.mark.parametrize("rate_hz", [100.0, 1000.0, 7.3])
def test_sample_times(short, rate_hz):
    _, traj = short
    t, q, qd, qdd = traj.sample(rate_hz)
    assert t[0] == 0.0 and t[-1] == traj.duration
    assert np.all(np.diff(t) > 0.0)
    np.testing.assert_allclose(np.diff(t)[:-1], 1.0 / rate_hz, rtol=1e-9)
    assert np.diff(t)[-1] <= 1.0 / rate_hz + 1e-12
    assert q.shape == qd.shape == qdd.shape == (t.shape[0], 7)


def test_sample_times_of_a_very_short_motion():
    smooth = Trajectory(("a",), np.array([0.0, 5e-7]), np.zeros((4, 1, 1)))
    np.testing.assert_array_equal(smooth.sample_times(100.0), [0.0, 5e-7])
    np.testing.assert_array_equal(
        Trajectory(("a",), np.array([0.0, 0.1]), np.zeros((4, 1, 1))).sample_times(10.0), [0.0, 0.1]
    )


def test_trajectory_is_immutable(short):
    _, traj = short
    with pytest.raises(AttributeError):
        traj.joint_names = ("x",) * 7  # type: ignore[misc]
    with pytest.raises(ValueError):
        traj.breakpoints[0] = 1.0


def test_toppra_logging_is_left_alone(short):
    """No handler is added to the root logger or toppra's (toppra adds a NullHandler itself)."""
    path, _ = short
    root_before = list(logging.getLogger().handlers)
    time_parameterize(path[:5], PANDA_V, PANDA_A, joint_names=NAMES)
    assert logging.getLogger().handlers == root_before
    toppra_handlers = logging.getLogger("toppra").handlers
    assert all(isinstance(h, logging.NullHandler) for h in toppra_handlers)


def test_default_acceleration_limits():
    assert len(DEFAULT_ACCELERATION_LIMITS["panda"]) == 7
    assert tuple(DEFAULT_ACCELERATION_LIMITS["panda"]) == (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0)
    assert len(DEFAULT_ACCELERATION_LIMITS["ur5"]) == 6
    assert all(v > 0 for lims in DEFAULT_ACCELERATION_LIMITS.values() for v in lims)


# -- exports ---------------------------------------------------------------------------------


def test_to_dict_is_plain_json(short):
    _, traj = short
    d = traj.to_dict(100.0)
    assert set(d) == {"joint_names", "rate_hz", "t", "q", "qd", "qdd"}
    assert d["joint_names"] == list(NAMES) and d["rate_hz"] == 100.0
    assert json.loads(json.dumps(d)) == d  # plain lists and floats only
    t, q, qd, qdd = traj.sample(100.0)
    np.testing.assert_array_equal(d["t"], t)
    np.testing.assert_array_equal(d["q"], q)
    np.testing.assert_array_equal(d["qd"], qd)
    np.testing.assert_array_equal(d["qdd"], qdd)


def test_json_round_trip(short, tmp_path):
    _, traj = short
    out = traj.to_json(tmp_path / "traj.json", rate_hz=250.0)
    assert out == tmp_path / "traj.json"
    loaded = json.loads(out.read_text(encoding="utf-8"))
    assert loaded == traj.to_dict(250.0)
    assert os.listdir(tmp_path) == ["traj.json"]  # no temporary file left behind


def test_csv_round_trip(short, tmp_path):
    _, traj = short
    out = traj.to_csv(tmp_path / "traj.csv", rate_hz=100.0)
    with out.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    header = rows[0]
    assert header == (
        ["t"] + [f"q_{n}" for n in NAMES] + [f"qd_{n}" for n in NAMES] + [f"qdd_{n}" for n in NAMES]
    )
    table = np.array([[float(v) for v in row] for row in rows[1:]])
    t, q, qd, qdd = traj.sample(100.0)
    np.testing.assert_array_equal(table, np.column_stack([t, q, qd, qdd]))  # exact
    assert os.listdir(tmp_path) == ["traj.csv"]


def test_ros_joint_trajectory_round_trip(short):
    _, traj = short
    msg = traj.to_ros_joint_trajectory(rate_hz=100.0)
    assert json.loads(json.dumps(msg)) == msg
    assert msg["joint_names"] == list(NAMES)
    t, q, qd, qdd = traj.sample(100.0)
    assert len(msg["points"]) == len(t)
    stamps = []
    for k, point in enumerate(msg["points"]):
        assert set(point) == {"positions", "velocities", "accelerations", "time_from_start"}
        np.testing.assert_array_equal(point["positions"], q[k])
        np.testing.assert_array_equal(point["velocities"], qd[k])
        np.testing.assert_array_equal(point["accelerations"], qdd[k])
        stamp = point["time_from_start"]
        assert isinstance(stamp["sec"], int) and isinstance(stamp["nanosec"], int)
        assert 0 <= stamp["nanosec"] < 1_000_000_000
        stamps.append(stamp["sec"] + stamp["nanosec"] * 1e-9)
    np.testing.assert_allclose(stamps, t, rtol=0, atol=1e-9)
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))


def test_exports_overwrite_atomically(short, tmp_path, monkeypatch):
    _, traj = short
    target = tmp_path / "traj.csv"
    target.write_text("old contents\n")
    traj.to_csv(target)
    assert target.read_text().startswith("t,q_panda_joint1,")

    def failing_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", failing_replace)
    before = target.read_text()
    with pytest.raises(OSError, match="disk full"):
        traj.to_json(target, rate_hz=10.0)
    assert target.read_text() == before  # untouched
    assert os.listdir(tmp_path) == ["traj.csv"]  # temp file removed


def test_export_into_missing_folder_fails_cleanly(short, tmp_path):
    _, traj = short
    with pytest.raises(FileNotFoundError):
        traj.to_json(tmp_path / "missing" / "traj.json")


# -- errors ----------------------------------------------------------------------------------

V3, A3, N3 = [1.0, 1.0, 1.0], [2.0, 2.0, 2.0], ("a", "b", "c")
P3 = np.array([[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]])


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        (
            dict(path=np.zeros(3)),
            DimensionMismatch,
            r"path must have shape \(N, nq\), got \(3,\)",
        ),
        (dict(path=np.zeros((0, 3))), DimensionMismatch, r"got \(0, 3\)"),
        (dict(path=np.zeros((2, 3, 1))), DimensionMismatch, r"got \(2, 3, 1\)"),
        (dict(path=[[0.0, 1.0], [0.0]]), InvalidParameter, r"path must be a numeric array"),
        (
            dict(path=[[0.0, 0.0, 0.0], [0.0, math.nan, 0.0]]),
            InvalidParameter,
            r"path has non-finite values, first path\[1, 1\]=nan",
        ),
        (dict(path=[[0.0, 0.0, math.inf], [0.0, 0.0, 0.0]]), InvalidParameter, r"path\[0, 2\]=inf"),
        (
            dict(velocity_limits=[1.0, 1.0]),
            DimensionMismatch,
            r"velocity_limits must have shape \(3,\), got shape \(2,\)",
        ),
        (
            dict(acceleration_limits=2.0),
            DimensionMismatch,
            r"acceleration_limits must have shape \(3,\), got shape \(\)",
        ),
        (
            dict(velocity_limits=[1.0, 0.0, 1.0]),
            InvalidParameter,
            r"velocity_limits must be finite and > 0, got velocity_limits\[1\]=0\.0",
        ),
        (
            dict(acceleration_limits=[1.0, 1.0, -3.0]),
            InvalidParameter,
            r"acceleration_limits\[2\]=-3\.0",
        ),
        (
            dict(acceleration_limits=[1.0, math.nan, 1.0]),
            InvalidParameter,
            r"acceleration_limits\[1\]=nan",
        ),
        (
            dict(velocity_scale=0.0),
            InvalidParameter,
            r"velocity_scale must be finite and > 0, got 0\.0",
        ),
        (dict(acceleration_scale=-0.5), InvalidParameter, r"acceleration_scale .* got -0\.5"),
        (
            dict(velocity_scale=1.5),
            InvalidParameter,
            r"velocity_scale must be in \(0, 1\], got 1\.5",
        ),
        (dict(acceleration_scale=math.nan), InvalidParameter, r"acceleration_scale .* got nan"),
        (dict(max_deviation=0.0), InvalidParameter, r"max_deviation must be finite and > 0"),
        (dict(grid_step=-1.0), InvalidParameter, r"grid_step must be finite and > 0, got -1\.0"),
        (dict(joint_names=("a", "b")), DimensionMismatch, r"expected 3 joint names .* got 2"),
        (dict(joint_names=("a", "b", "a")), InvalidParameter, r"unique, repeated: \['a'\]"),
        (dict(joint_names="abc"), InvalidParameter, r"joint_names must be a sequence of strings"),
        (dict(joint_names=("a", "", "c")), InvalidParameter, r"non-empty strings, got ''"),
    ],
)
def test_invalid_arguments(kwargs, error, match):
    args = dict(path=P3, velocity_limits=V3, acceleration_limits=A3, joint_names=N3)
    args.update(kwargs)
    with pytest.raises(error, match=match):
        time_parameterize(
            args.pop("path"), args.pop("velocity_limits"), args.pop("acceleration_limits"), **args
        )


def test_invalid_sampling_arguments(short):
    _, traj = short
    for bad in (0.0, -10.0, math.nan, math.inf):
        with pytest.raises(InvalidParameter, match=r"rate_hz must be finite and > 0"):
            traj.sample(bad)
    with pytest.raises(InvalidParameter, match=r"rate_hz must be a real number"):
        traj.to_dict("fast")  # type: ignore[arg-type]
    with pytest.raises(InvalidParameter, match=r"more than 10000000"):
        traj.sample(1e12)
    with pytest.raises(InvalidParameter, match=r"t must be finite, got nan"):
        traj.at(math.nan)


def test_trajectory_constructor_validates():
    with pytest.raises(
        DimensionMismatch, match=r"coefficients must have shape \(degree \+ 1, 2, 1\)"
    ):
        Trajectory(("a",), np.array([0.0, 1.0, 2.0]), np.zeros((4, 3, 1)))
    with pytest.raises(InvalidParameter, match=r"strictly increasing"):
        Trajectory(("a",), np.array([0.0, 1.0, 1.0]), np.zeros((4, 2, 1)))
    with pytest.raises(InvalidParameter, match=r"must start and end at rest, got \|qd\| = 1\.0"):
        Trajectory(("a",), np.array([0.0, 1.0]), np.array([[[1.0]], [[0.0]]]))  # q = t
    smooth = Trajectory(
        ("a",), np.array([0.0, 1.0]), np.array([[[-2.0]], [[3.0]], [[0.0]], [[0.0]]])
    )
    q, qd, qdd = smooth.at(1.0)  # q = 3 t^2 - 2 t^3
    assert (q[0], qd[0], qdd[0]) == (1.0, 0.0, -6.0)
    with pytest.raises(DimensionMismatch, match=r"q must have shape \(2,\)"):
        Trajectory.hold([0.0, 1.0, 2.0], ("a", "b"))
