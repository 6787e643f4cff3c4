"""Executable motions from a geometric joint path: time parameterization and export.

A planner (the APF, OMPL, ...) returns a *geometric* path: a polyline of joint configurations
without timing. :func:`time_parameterize` turns it into a :class:`Trajectory` that starts at
the first waypoint at rest, ends at the last waypoint at rest, follows the polyline closely and
respects per-joint velocity and acceleration limits. A :class:`Trajectory` samples itself at a
fixed rate and exports to JSON, CSV and a ``trajectory_msgs/JointTrajectory``-shaped dict.

How the path is interpolated
----------------------------
The waypoints are joined by a cubic spline ``q(s)`` whose parameter ``s`` is the cumulative
joint-space (Euclidean, radians) arc length of the polyline, after dropping consecutive duplicate
waypoints. With that parameter a spline through collinear waypoints *is* the straight line (a
cubic spline reproduces linear data exactly, whatever the spacing), so runs of near-collinear
APF points do not ring, and ``|q'(s)|`` stays close to 1, which keeps toppra well conditioned.
Between waypoints a cubic spline still cuts or overshoots sharp corners, and a long segment next
to a corner can bulge. The guard: after each fit, every spline piece is compared with the
straight segment it replaces; each piece that strays more than ``max_deviation`` from its
segment gets a new knot at the segment's midpoint (a point *on* the polyline) and the spline is
refitted, until every piece is within tolerance. The result stays within ``max_deviation``
(default :data:`DEFAULT_MAX_DEVIATION` rad, Euclidean joint-space distance) of the polyline
that was validated collision-free, and the timed trajectory lies exactly on that spline (see
below), so the same bound holds for every sample.

Why toppra and not ruckig
-------------------------
`toppra <https://github.com/hungpham2511/toppra>`_ (TOPP-RA, Pham & Pham 2018) solves the
problem we have: follow a *given* geometric path in minimum time subject to joint velocity and
acceleration limits. It is mature, fast (two linear programs per grid point, no tuning) and it
returns a parameterization ``s(t)`` of our own spline, so the motion never leaves the validated
path. `ruckig <https://github.com/pantor/ruckig>`_ is an online trajectory generator: it
computes time-optimal *jerk-limited* motions from one state to a target state. It does not
follow a path: between two waypoints its motion is straight only with phase synchronization,
and in the community version (checked with ruckig 0.19.4) intermediate waypoints are computed
by a remote cloud API (Ruckig Pro does them locally), which an offline planner cannot use. The
only deviation-free use of ruckig is stop-and-go, waypoint to waypoint; on random 7-DoF paths
of 300 steps of 0.02 rad (Panda limits) that takes 21.2 s (wiggly path) and 19.9 s (smooth
path) against 14.0 s and 4.9 s with TOPP-RA. Ruckig is the right tool downstream: to stream this
trajectory to a controller that needs bounded jerk, or for point-to-point motions in free space.

How the timing is represented
-----------------------------
TOPP-RA returns the squared path speed ``x_i = sd(s_i)**2`` on a grid of path positions that
contains every spline knot. Between two grid points ``x`` is linear in ``s``, i.e. the path
acceleration ``sdd`` is constant (toppra's "constant-acceleration" parametrizer), so ``s(t)`` is
a quadratic in time on each interval and ``q(t) = q(s(t))`` is exactly a polynomial of degree 6.
:class:`Trajectory` stores that piecewise polynomial (``scipy.interpolate.PPoly`` layout); its
derivatives give ``qd`` and ``qdd`` exactly, and every sample lies on the spline. (toppra's
default output, a cubic spline in time through the grid points, is C2 but reaches 1.3-1.4 x
the acceleration limits on the 300-step test paths.) The acceleration is piecewise continuous:
it jumps at grid points, as time-optimal motions are bang-bang. Jerk is not limited; a robot
that needs bounded jerk (libfranka's motion generators reject acceleration jumps beyond the
Panda's jerk limits) must get the samples through a jerk-limiting filter (e.g. ruckig in
tracking mode), or be planned with a lower ``acceleration_scale``.

Limits and the safety margin
----------------------------
TOPP-RA enforces the limits at the grid points only; between them ``qd`` and ``qdd`` can exceed
them: with a 0.005 rad grid, by up to 48 % in acceleration on the wiggly test paths, because the
curvature ``q''`` changes fast near sharp corners. Two guards: the path is planned with
:data:`LIMIT_SAFETY_FACTOR` (0.98) times the (scaled) limits on a grid that is finer where the
path turns (each interval turns the tangent by at most ~0.05 rad and is at most ``grid_step``
long); then the exact motion is checked at 10 points of every time interval, each interval
above 0.99 x the requested limits is split and the problem solved again (usually zero or one
extra solve). The returned motion stays within the requested limits (measured max ratio 0.99,
also with finite differences of samples at 100-1000 Hz; a :class:`TimeParameterizationError`
is raised if it cannot be brought within 1.001 x). The price of the margin is ~1 % of duration.

Acceleration limits
-------------------
URDFs carry velocity limits (``pinocchio.Model.velocityLimit``) but no acceleration limits;
:data:`DEFAULT_ACCELERATION_LIMITS` supplies them for the robots apf3d ships with.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.exceptions import Apf3dError, DimensionMismatch, InvalidParameter
from apf3d.geometry.paths import check_path, drop_duplicate_rows
from apf3d.result import write_text_atomic

__all__ = [
    "DEFAULT_ACCELERATION_LIMITS",
    "DEFAULT_GRID_STEP",
    "DEFAULT_MAX_DEVIATION",
    "LIMIT_SAFETY_FACTOR",
    "TimeParameterizationError",
    "Trajectory",
    "time_parameterize",
]

#: Joint acceleration limits in rad/s^2, per robot, in the robot's joint order.
#:
#: * ``"panda"``: Franka Emika's published joint acceleration limits for the Panda (FR3 and
#:   Panda "Robot and interface specifications" of the Franka Control Interface documentation:
#:   ddq_max = 15, 7.5, 10, 12.5, 15, 20, 20 rad/s^2). These are hardware maxima; the same
#:   page also limits jerk (7500, 3750, 5000, 6250, 7500, 10000, 10000 rad/s^3), which TOPP-RA
#:   does not model: see the module docstring.
#: * ``"ur5"``: Universal Robots publish no joint acceleration limits (the arm is limited by
#:   torque). Their ROS 2 MoveIt configuration (Universal_Robots_ROS2_Driver,
#:   ``ur_moveit_config/config/joint_limits.yaml``) uses 5.0 rad/s^2 for every joint, "chosen
#:   conservatively". We assume 3.0 rad/s^2 per joint, more conservative still (about 1 s to
#:   reach the UR5's 3.15 rad/s URDF velocity limit), so that a payload does not make the
#:   planned motion torque-infeasible. Raise it if your application is validated for more.
#: * ``"planar3"``: the paper's simulated planar arm has no physical limits; 5.0 rad/s^2 is an
#:   arbitrary value in the range of the others (its URDF-style velocity limit is 2.0 rad/s).
DEFAULT_ACCELERATION_LIMITS: dict[str, tuple[float, ...]] = {
    "panda": (15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
    "ur5": (3.0, 3.0, 3.0, 3.0, 3.0, 3.0),
    "planar3": (5.0, 5.0, 5.0),
}

#: Default bound (rad, Euclidean joint-space distance) between the interpolating spline and
#: the input polyline.
DEFAULT_MAX_DEVIATION = 1e-3

#: Default largest spacing (rad of joint-space arc length) of TOPP-RA's grid.
DEFAULT_GRID_STEP = 5e-3

#: The path is planned with this fraction of the (scaled) limits, so that what happens between
#: TOPP-RA's grid points stays within the requested limits.
LIMIT_SAFETY_FACTOR = 0.98

# Consecutive waypoints closer than this (rad, Euclidean) are one waypoint.
_DUPLICATE_TOLERANCE = 1e-9
# Spline pieces are checked against their segment at this many interior points.
_DEVIATION_CHECKS_PER_PIECE = 16
# ... against this fraction of max_deviation, to cover the maximum between check points.
_DEVIATION_MARGIN = 0.98
_MAX_REFINEMENTS = 40
_MAX_SAMPLES = 10_000_000
_MIN_GRID_INTERVALS = 8
_TURN_STEP = 0.05
# After each TOPP-RA solve the motion is checked at this many interior points of every time
# interval; intervals above _REFINE_ABOVE x the limits are split and the problem solved again.
_LIMIT_CHECKS_PER_INTERVAL = 8
_REFINE_ABOVE = 0.99
_MAX_GRID_REFINEMENTS = 8
_LIMIT_RTOL = 1e-3
# A Trajectory's velocity at t = 0 and t = duration must be below this (rad/s) before it is
# set to exactly 0.
_REST_TOLERANCE = 1e-8


class TimeParameterizationError(Apf3dError, RuntimeError):
    """TOPP-RA found no parameterization (or toppra is not installed)."""


# --------------------------------------------------------------------------------------------
# Trajectory
# --------------------------------------------------------------------------------------------


def _derivative_coefficients(c: np.ndarray) -> np.ndarray:
    """Coefficients (PPoly layout, highest power first) of the time derivative."""
    degree = c.shape[0] - 1
    if degree == 0:
        return np.zeros_like(c)
    powers = np.arange(degree, 0, -1, dtype=float)
    return c[:-1] * powers[:, None, None]


def _read_only(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A timed joint motion that starts and ends at rest.

    The motion is a piecewise polynomial in time, stored in ``scipy.interpolate.PPoly`` layout:
    on ``breakpoints[i] <= t <= breakpoints[i + 1]``,
    ``q_j(t) = sum_k coefficients[k, i, j] * (t - breakpoints[i]) ** (degree - k)``.
    (``scipy.interpolate.PPoly(traj.coefficients, traj.breakpoints)`` rebuilds it.) A
    zero-duration trajectory (a hold) has ``breakpoints == [0, 0]`` and constant coefficients.

    Normally built by :func:`time_parameterize`. Before ``t = 0`` and after :attr:`duration`
    the robot holds the start and the goal at rest: :meth:`at` returns zero velocity and
    acceleration there. At exactly ``t = 0`` and ``t = duration`` the velocity is zero and the
    acceleration is the one just inside the motion (the final braking acceleration at the end).
    """

    joint_names: tuple[str, ...]
    breakpoints: np.ndarray = field(repr=False)
    coefficients: np.ndarray = field(repr=False)
    _derivatives: tuple[np.ndarray, np.ndarray] = field(
        init=False, repr=False, compare=False, default=(np.zeros(0), np.zeros(0))
    )

    def __post_init__(self) -> None:
        names = _check_joint_names(self.joint_names, None)
        x = _read_only(self.breakpoints)
        c = _read_only(self.coefficients)
        if x.ndim != 1 or x.shape[0] < 2:
            raise DimensionMismatch(
                f"breakpoints must have shape (m + 1,) with m >= 1, got shape {x.shape}"
            )
        m = x.shape[0] - 1
        if c.ndim != 3 or c.shape[0] < 1 or c.shape[1:] != (m, len(names)):
            raise DimensionMismatch(
                f"coefficients must have shape (degree + 1, {m}, {len(names)}) for "
                f"{m} interval(s) and {len(names)} joint(s), got shape {c.shape}"
            )
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(c))):
            raise InvalidParameter("breakpoints and coefficients must be finite")
        if x[0] != 0.0:
            raise InvalidParameter(f"breakpoints must start at 0, got {float(x[0])!r}")
        is_hold = m == 1 and x[1] == 0.0
        if not is_hold and np.any(np.diff(x) <= 0.0):
            bad = int(np.argmax(np.diff(x) <= 0.0))
            lo, hi = float(x[bad]), float(x[bad + 1])
            raise InvalidParameter(
                "breakpoints must be strictly increasing, got "
                f"breakpoints[{bad}]={lo!r} >= breakpoints[{bad + 1}]={hi!r}"
            )
        if is_hold and np.any(c[:-1] != 0.0):
            raise InvalidParameter("a zero-duration trajectory must have constant coefficients")
        dc = _derivative_coefficients(c)
        ddc = _derivative_coefficients(dc)
        dc.setflags(write=False)
        ddc.setflags(write=False)
        if not is_hold:
            tau_end = x[-1] - x[-2]
            qd_start = dc[-1, 0]
            qd_end = np.polyval(dc[:, -1, :], tau_end) if dc.shape[0] > 1 else dc[0, -1]
            worst = float(max(np.abs(qd_start).max(), np.abs(qd_end).max()))
            if worst > _REST_TOLERANCE:
                raise InvalidParameter(
                    f"a Trajectory must start and end at rest, got |qd| = {worst!r} rad/s at an end"
                )
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "breakpoints", x)
        object.__setattr__(self, "coefficients", c)
        object.__setattr__(self, "_derivatives", (dc, ddc))

    # -- construction -------------------------------------------------------------------------

    @classmethod
    def hold(cls, q: Sequence[float] | np.ndarray, joint_names: Sequence[str]) -> Trajectory:
        """A zero-duration trajectory at rest at ``q``."""
        q = np.asarray(q, dtype=float)
        names = _check_joint_names(joint_names, None)
        if q.shape != (len(names),):
            raise DimensionMismatch(
                f"q must have shape ({len(names)},) for {len(names)} joint names, "
                f"got shape {q.shape}"
            )
        return cls(names, np.zeros(2), q.reshape(1, 1, -1))

    # -- properties ---------------------------------------------------------------------------

    @property
    def duration(self) -> float:
        """Duration of the motion in seconds (0.0 for a hold)."""
        return float(self.breakpoints[-1])

    @property
    def nq(self) -> int:
        """Number of joints."""
        return len(self.joint_names)

    @property
    def start(self) -> np.ndarray:
        """Configuration at ``t = 0``."""
        return self.at(0.0)[0]

    @property
    def goal(self) -> np.ndarray:
        """Configuration at ``t = duration``."""
        return self.at(self.duration)[0]

    def __repr__(self) -> str:
        return (
            f"Trajectory(joint_names={self.joint_names!r}, duration={self.duration:.6g}, "
            f"intervals={self.breakpoints.shape[0] - 1}, degree={self.coefficients.shape[0] - 1})"
        )

    # -- evaluation ---------------------------------------------------------------------------

    def _evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x, c = self.breakpoints, self.coefficients
        dc, ddc = self._derivatives
        duration = self.duration
        if duration == 0.0:
            q = np.broadcast_to(c[-1, 0], (t.shape[0], self.nq)).copy()
            zeros = np.zeros_like(q)
            return q, zeros, zeros.copy()
        tc = np.clip(t, 0.0, duration)
        idx = np.clip(np.searchsorted(x, tc, side="right") - 1, 0, x.shape[0] - 2)
        tau = (tc - x[idx])[:, None]

        def horner(coef: np.ndarray) -> np.ndarray:
            out = np.array(coef[0, idx], dtype=float)
            for k in range(1, coef.shape[0]):
                out = out * tau + coef[k, idx]
            return out

        q, qd, qdd = horner(c), horner(dc), horner(ddc)
        # At rest at both ends (exactly, not up to rounding), holding still outside.
        qd[(t <= 0.0) | (t >= duration)] = 0.0
        qdd[(t < 0.0) | (t > duration)] = 0.0
        return q, qd, qdd

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration, each shape ``(nq,)``, at time ``t`` (s)."""
        try:
            tt = float(t)
        except (TypeError, ValueError):
            raise InvalidParameter(f"t must be a real number, got {t!r}") from None
        if not math.isfinite(tt):
            raise InvalidParameter(f"t must be finite, got {tt!r}")
        q, qd, qdd = self._evaluate(np.array([tt]))
        return q[0], qd[0], qdd[0]

    def sample_times(self, rate_hz: float) -> np.ndarray:
        """Sample times ``k / rate_hz`` from 0, plus ``duration`` as the last sample.

        The last interval is shorter than ``1 / rate_hz`` unless the duration is a multiple of
        the period (a uniform sample within 1 microsecond of the end is moved onto the end).
        """
        rate = _check_positive_scalar("rate_hz", rate_hz)
        duration = self.duration
        n_samples = duration * rate + 2.0
        if n_samples > _MAX_SAMPLES:
            raise InvalidParameter(
                f"rate_hz={rate!r} over {duration:.6g} s gives {n_samples:.3g} samples, "
                f"more than {_MAX_SAMPLES}"
            )
        n = int(math.floor(duration * rate))
        t = np.arange(n + 1, dtype=float) / rate
        t = t[t <= duration]
        gap = duration - t[-1]
        if gap > 0.0:
            if gap <= min(1e-6, 0.25 / rate) and t.shape[0] > 1:
                t[-1] = duration
            else:
                t = np.append(t, duration)
        return t

    def sample(self, rate_hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(t, q, qd, qdd)`` at :meth:`sample_times`: ``t`` shape (N,), others (N, nq)."""
        t = self.sample_times(rate_hz)
        q, qd, qdd = self._evaluate(t)
        return t, q, qd, qdd

    # -- export -------------------------------------------------------------------------------

    def to_dict(self, rate_hz: float = 100.0) -> dict[str, Any]:
        """Samples as plain JSON-serialisable lists.

        ``{"joint_names": [...], "rate_hz": float, "t": [...], "q": [[...], ...],
        "qd": [[...], ...], "qdd": [[...], ...]}``, one row per sample (see :meth:`sample`).
        """
        t, q, qd, qdd = self.sample(rate_hz)
        return {
            "joint_names": list(self.joint_names),
            "rate_hz": float(rate_hz),
            "t": t.tolist(),
            "q": q.tolist(),
            "qd": qd.tolist(),
            "qdd": qdd.tolist(),
        }

    def to_json(self, path: str | os.PathLike[str], rate_hz: float = 100.0) -> Path:
        """Write :meth:`to_dict` as JSON, atomically. Returns the path written."""
        text = json.dumps(self.to_dict(rate_hz), allow_nan=False)
        return _atomic_write_text(path, text + "\n")

    def csv_header(self) -> list[str]:
        """``t``, then ``q_<name>``..., ``qd_<name>``..., ``qdd_<name>``..."""
        return (
            ["t"]
            + [f"q_{n}" for n in self.joint_names]
            + [f"qd_{n}" for n in self.joint_names]
            + [f"qdd_{n}" for n in self.joint_names]
        )

    def to_csv(self, path: str | os.PathLike[str], rate_hz: float = 100.0) -> Path:
        """Write samples as CSV (header :meth:`csv_header`), atomically. Returns the path.

        Numbers are written with ``repr``, so reading them back with ``float`` is exact.
        """
        t, q, qd, qdd = self.sample(rate_hz)
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(self.csv_header())
        table = np.column_stack([t, q, qd, qdd])
        for row in table.tolist():
            writer.writerow([repr(v) for v in row])
        return _atomic_write_text(path, buf.getvalue())

    def to_ros_joint_trajectory(self, rate_hz: float = 100.0) -> dict[str, Any]:
        """Samples as a dict shaped like ``trajectory_msgs/msg/JointTrajectory``.

        ``{"joint_names": [...], "points": [{"positions": [...], "velocities": [...],
        "accelerations": [...], "time_from_start": {"sec": int, "nanosec": int}}, ...]}``.
        ``header`` is left to the caller (stamp it when sending). ``time_from_start`` is rounded
        to the nanosecond.
        """
        t, q, qd, qdd = self.sample(rate_hz)
        points = []
        for k in range(t.shape[0]):
            sec, nanosec = _split_seconds(float(t[k]))
            points.append(
                {
                    "positions": q[k].tolist(),
                    "velocities": qd[k].tolist(),
                    "accelerations": qdd[k].tolist(),
                    "time_from_start": {"sec": sec, "nanosec": nanosec},
                }
            )
        return {"joint_names": list(self.joint_names), "points": points}


def _split_seconds(t: float) -> tuple[int, int]:
    total_ns = int(round(t * 1e9))
    return total_ns // 1_000_000_000, total_ns % 1_000_000_000


def _atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`apf3d.result.write_text_atomic`)."""
    return write_text_atomic(path, text)


# --------------------------------------------------------------------------------------------
# Validation helpers
# --------------------------------------------------------------------------------------------


def _check_joint_names(joint_names: Any, nq: int | None) -> tuple[str, ...]:
    if isinstance(joint_names, str | bytes) or not isinstance(joint_names, Sequence | np.ndarray):
        raise InvalidParameter(
            f"joint_names must be a sequence of strings, got {type(joint_names).__name__}"
        )
    names = tuple(joint_names)
    for name in names:
        if not isinstance(name, str) or not name:
            raise InvalidParameter(f"joint names must be non-empty strings, got {name!r}")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InvalidParameter(f"joint names must be unique, repeated: {dup}")
    if nq is not None and len(names) != nq:
        raise DimensionMismatch(
            f"expected {nq} joint names (one per path column), got {len(names)}: {list(names)}"
        )
    if not names:
        raise DimensionMismatch("joint_names must not be empty")
    return names


def _check_positive_scalar(name: str, value: Any, upper: float | None = None) -> float:
    if isinstance(value, bool) or np.ndim(value) != 0:
        raise InvalidParameter(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise InvalidParameter(f"{name} must be finite and > 0, got {v!r}")
    if upper is not None and v > upper:
        raise InvalidParameter(f"{name} must be in (0, {upper:g}], got {v!r}")
    return v


def _check_limits(name: str, limits: Any, nq: int) -> np.ndarray:
    try:
        a = np.asarray(limits, dtype=float)
    except (TypeError, ValueError):
        raise InvalidParameter(f"{name} must be an array of {nq} numbers, got {limits!r}") from None
    if a.shape != (nq,):
        raise DimensionMismatch(f"{name} must have shape ({nq},), got shape {a.shape}")
    bad = ~np.isfinite(a) | (a <= 0.0)
    if np.any(bad):
        j = int(np.argmax(bad))
        raise InvalidParameter(f"{name} must be finite and > 0, got {name}[{j}]={float(a[j])!r}")
    return a


# --------------------------------------------------------------------------------------------
# Geometric path
# --------------------------------------------------------------------------------------------


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from ``points[k, m]`` to the segment ``[a[k], b[k]]`` (shapes (K, M, n))."""
    d = b - a
    dd = np.einsum("kn,kn->k", d, d)
    rel = points - a[:, None, :]
    lam = np.einsum("kmn,kn->km", rel, d) / np.where(dd > 0.0, dd, 1.0)[:, None]
    lam = np.clip(lam, 0.0, 1.0)
    closest = a[:, None, :] + lam[..., None] * d[:, None, :]
    return np.linalg.norm(points - closest, axis=-1)


def _piece_deviation(spline: Any, ss: np.ndarray, wp: np.ndarray, n_checks: int) -> np.ndarray:
    """Largest distance of each spline piece from its straight segment, at interior samples."""
    frac = (np.arange(1, n_checks + 1) / (n_checks + 1))[None, :]
    s = ss[:-1, None] + frac * np.diff(ss)[:, None]
    pts = spline(s.ravel()).reshape(s.shape[0], s.shape[1], -1)
    return _segment_distance(pts, wp[:-1], wp[1:]).max(axis=1)


def _fit_spline(waypoints: np.ndarray, max_deviation: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc-length parameter ``ss`` and knots ``wp`` of a cubic spline within tolerance.

    Knots are the waypoints plus midpoints of segments whose spline piece strayed too far.
    """
    from scipy.interpolate import CubicSpline

    wp = waypoints
    for _ in range(_MAX_REFINEMENTS):
        ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
        spline = CubicSpline(ss, wp, bc_type="not-a-knot")
        dev = _piece_deviation(spline, ss, wp, _DEVIATION_CHECKS_PER_PIECE)
        bad = np.flatnonzero(dev > _DEVIATION_MARGIN * max_deviation)
        if bad.size == 0:
            return ss, wp
        mids = 0.5 * (wp[bad] + wp[bad + 1])
        wp = np.insert(wp, bad + 1, mids, axis=0)
    raise TimeParameterizationError(
        f"could not fit a spline within max_deviation={max_deviation!r} rad of the path after "
        f"{_MAX_REFINEMENTS} refinements (largest deviation {float(dev.max())!r} rad)"
    )


def _gridpoints(
    ss: np.ndarray, spline_c: np.ndarray, grid_step: float, turn_step: float
) -> np.ndarray:
    """TOPP-RA grid: every knot, each knot interval split evenly into equal parts.

    A part is at most ``grid_step`` long and turns the path tangent by at most about
    ``turn_step`` rad (length <= turn_step / |q''|), so sharp corners get a fine grid and
    straight runs a coarse one.
    """
    h = np.diff(ss)
    # q'' is linear on a cubic piece, so its norm is largest at one of the piece's ends.
    qdd_left = 2.0 * spline_c[1]
    qdd_right = 6.0 * spline_c[0] * h[:, None] + 2.0 * spline_c[1]
    curvature = np.maximum(np.linalg.norm(qdd_left, axis=1), np.linalg.norm(qdd_right, axis=1))
    # At least _MIN_GRID_INTERVALS intervals, so that even a tiny motion has interior grid
    # points with a positive speed.
    step = min(grid_step, float(ss[-1]) / _MIN_GRID_INTERVALS)
    local = np.minimum(step, turn_step / np.maximum(curvature, 1e-12))
    n_sub = np.maximum(1, np.ceil(h / local - 1e-9).astype(int))
    parts = [ss[i] + h[i] * np.arange(n_sub[i]) / n_sub[i] for i in range(h.shape[0])]
    return np.concatenate(parts + [ss[-1:]])


# --------------------------------------------------------------------------------------------
# Time parameterization
# --------------------------------------------------------------------------------------------


def _compose(
    spline_c: np.ndarray,
    knots: np.ndarray,
    grid: np.ndarray,
    xs: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact ``q(s(t))`` as a degree-6 piecewise polynomial in time.

    ``spline_c`` are a cubic spline's coefficients (PPoly layout, shape (4, pieces, nq)),
    ``xs`` the squared path speeds at ``grid`` (which contains every knot). Between grid points
    the path acceleration is constant, ``u = (x[i+1] - x[i]) / (2 (s[i+1] - s[i]))``.
    """
    ds = np.diff(grid)
    sd = np.sqrt(xs)
    u = (xs[1:] - xs[:-1]) / (2.0 * ds)
    mean_speed = sd[:-1] + sd[1:]
    if np.any(mean_speed <= 0.0):
        i = int(np.argmax(mean_speed <= 0.0))
        raise TimeParameterizationError(
            f"toppra returned zero path speed on grid interval {i} (s={float(grid[i])!r}); "
            "the path is degenerate there"
        )
    dt = 2.0 * ds / mean_speed
    piece = np.clip(np.searchsorted(knots, grid[:-1], side="right") - 1, 0, knots.shape[0] - 2)
    offset = grid[:-1] - knots[piece]
    m = grid.shape[0] - 1
    # sigma(tau) = offset + sd * tau + u/2 * tau^2, ascending powers, shape (m, 3).
    sigma = np.column_stack([offset, sd[:-1], 0.5 * u])
    powers = [np.zeros((m, 1)) + 1.0, sigma]
    powers.append(_polymul(sigma, sigma))
    powers.append(_polymul(powers[2], sigma))
    c = spline_c[:, piece, :]  # (4, m, nq): c[0] multiplies sigma^3
    nq = c.shape[2]
    asc = np.zeros((m, 7, nq))
    for p in range(4):
        pw = powers[p]  # (m, 2p + 1)
        asc[:, : pw.shape[1], :] += pw[:, :, None] * c[3 - p][:, None, :]
    coefficients = np.ascontiguousarray(asc[:, ::-1, :].transpose(1, 0, 2))
    breakpoints = np.concatenate([[0.0], np.cumsum(dt)])
    return breakpoints, coefficients


def _solve_toppra(
    toppra: Any, constraints: list[Any], geometric: Any, grid: np.ndarray
) -> np.ndarray:
    """Squared path speeds at ``grid`` of the rest-to-rest time-optimal parameterization."""
    instance = toppra.algorithm.TOPPRA(
        constraints,
        geometric,
        gridpoints=grid,
        solver_wrapper="seidel",
        parametrizer="ParametrizeConstAccel",
    )
    instance.compute_parameterization(0.0, 0.0)
    data = instance.problem_data
    sd = data.sd_vec
    if (
        data.return_code != toppra.algorithm.ParameterizationReturnCode.Ok
        or sd is None
        or not np.all(np.isfinite(sd))
    ):
        raise TimeParameterizationError(
            f"toppra found no parameterization (return code {data.return_code}) on a grid of "
            f"{grid.shape[0]} points over a path of length {grid[-1]:.6g} rad"
        )
    xs = np.maximum(np.asarray(sd, dtype=float), 0.0) ** 2
    xs[0] = 0.0
    xs[-1] = 0.0
    return xs


def _interval_limit_ratio(
    breakpoints: np.ndarray, coefficients: np.ndarray, vmax: np.ndarray, amax: np.ndarray
) -> np.ndarray:
    """Per time interval, the largest ``|qd| / vmax`` or ``|qdd| / amax`` at check points."""
    dc = _derivative_coefficients(coefficients)
    ddc = _derivative_coefficients(dc)
    dt = np.diff(breakpoints)
    frac = np.linspace(0.0, 1.0, _LIMIT_CHECKS_PER_INTERVAL + 2)
    tau = dt[:, None] * frac[None, :]  # (m, checks)

    def horner(coef: np.ndarray) -> np.ndarray:  # (m, checks, nq)
        out = np.broadcast_to(coef[0][:, None, :], tau.shape + (coef.shape[2],)).copy()
        for k in range(1, coef.shape[0]):
            out = out * tau[..., None] + coef[k][:, None, :]
        return out

    rv = np.abs(horner(dc)) / vmax
    ra = np.abs(horner(ddc)) / amax
    return np.maximum(rv.max(axis=(1, 2)), ra.max(axis=(1, 2)))


def _polymul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise product of polynomials in ascending coefficient order."""
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1))
    for i in range(a.shape[1]):
        out[:, i : i + b.shape[1]] += a[:, i : i + 1] * b
    return out


def time_parameterize(
    path: np.ndarray,
    velocity_limits: Sequence[float] | np.ndarray,
    acceleration_limits: Sequence[float] | np.ndarray,
    *,
    joint_names: Sequence[str],
    velocity_scale: float = 1.0,
    acceleration_scale: float = 1.0,
    max_deviation: float = DEFAULT_MAX_DEVIATION,
    grid_step: float = DEFAULT_GRID_STEP,
) -> Trajectory:
    """Time-optimal, rest-to-rest trajectory along a joint-space polyline (TOPP-RA).

    Parameters
    ----------
    path:
        Waypoints, shape (N, nq), e.g. the configurations of a planner's path. Consecutive
        duplicates are dropped. A single waypoint, or waypoints that are all equal (within
        1e-9 rad), give a zero-duration trajectory at rest (:meth:`Trajectory.hold`).
    velocity_limits, acceleration_limits:
        Per-joint magnitudes, shape (nq,), rad/s and rad/s^2 (symmetric limits), all > 0.
        Acceleration limits are not in URDFs: see :data:`DEFAULT_ACCELERATION_LIMITS`.
    joint_names:
        One name per path column; carried into the exports.
    velocity_scale, acceleration_scale:
        Fractions in (0, 1] of the limits to plan with (like MoveIt's scaling factors).
    max_deviation:
        Largest allowed distance (rad, Euclidean in joint space) of the timed motion from the
        input polyline. Smaller values cut corners less but make sharp corners slower.
    grid_step:
        Largest spacing (rad of arc length) of TOPP-RA's grid; every waypoint is a grid point.

    Returns
    -------
    Trajectory
        Starts at ``path[0]`` and ends at ``path[-1]`` (up to rounding, ~1e-15), both at rest
        (velocity exactly 0). The motion lies on a cubic spline through the waypoints within
        ``max_deviation`` of the polyline, and its velocities and accelerations stay within the
        scaled limits (it is planned with :data:`LIMIT_SAFETY_FACTOR` of them; see the module
        docstring for why toppra, and how the spline avoids overshooting).

    Raises
    ------
    DimensionMismatch
        ``path`` is not 2-D, a limit array is not (nq,), or ``joint_names`` has the wrong
        length.
    InvalidParameter
        Non-finite waypoints, non-positive or non-finite limits, scales outside (0, 1], or a
        non-positive ``max_deviation`` / ``grid_step``.
    TimeParameterizationError
        toppra is missing or found no parameterization.
    """
    p = check_path(path)
    nq = p.shape[1]
    names = _check_joint_names(joint_names, nq)
    vlim = _check_limits("velocity_limits", velocity_limits, nq)
    alim = _check_limits("acceleration_limits", acceleration_limits, nq)
    vscale = _check_positive_scalar("velocity_scale", velocity_scale, upper=1.0)
    ascale = _check_positive_scalar("acceleration_scale", acceleration_scale, upper=1.0)
    tol = _check_positive_scalar("max_deviation", max_deviation)
    step = _check_positive_scalar("grid_step", grid_step)

    waypoints = drop_duplicate_rows(p, _DUPLICATE_TOLERANCE)
    if waypoints.shape[0] == 1:
        return Trajectory.hold(waypoints[0], names)

    try:
        import toppra
        import toppra.algorithm
        import toppra.constraint
    except ImportError as exc:  # pragma: no cover - toppra is a test dependency
        raise TimeParameterizationError(
            "time_parameterize needs toppra: pip install 'apf3d[trajectory]'"
        ) from exc

    ss, knots_q = _fit_spline(waypoints, tol)
    geometric = toppra.SplineInterpolator(ss, knots_q, bc_type="not-a-knot")
    v_req, a_req = vlim * vscale, alim * ascale
    constraints = [
        toppra.constraint.JointVelocityConstraint(
            np.column_stack([-v_req, v_req]) * LIMIT_SAFETY_FACTOR
        ),
        toppra.constraint.JointAccelerationConstraint(
            np.column_stack([-a_req, a_req]) * LIMIT_SAFETY_FACTOR,
            discretization_scheme=toppra.constraint.DiscretizationType.Interpolation,
        ),
    ]
    grid = _gridpoints(ss, geometric.cspl.c, step, _TURN_STEP)
    for attempt in range(_MAX_GRID_REFINEMENTS + 1):
        xs = _solve_toppra(toppra, constraints, geometric, grid)
        breakpoints, coefficients = _compose(geometric.cspl.c, ss, grid, xs)
        # TOPP-RA holds the limits at grid points; check between them and refine where the
        # motion comes close to the requested (not the safety-reduced) limits.
        ratio = _interval_limit_ratio(breakpoints, coefficients, v_req, a_req)
        bad = np.flatnonzero(ratio > _REFINE_ABOVE)
        if bad.size == 0 or attempt == _MAX_GRID_REFINEMENTS:
            break
        grid = np.insert(grid, bad + 1, 0.5 * (grid[bad] + grid[bad + 1]))
    worst = float(ratio.max())
    if worst > 1.0 + _LIMIT_RTOL:
        raise TimeParameterizationError(
            f"the parameterized motion exceeds a limit by a factor {worst:.6g} between TOPP-RA "
            f"grid points after {_MAX_GRID_REFINEMENTS} grid refinements ({grid.shape[0]} "
            "points); try a smaller grid_step or a larger max_deviation"
        )
    return Trajectory(names, breakpoints, coefficients)
