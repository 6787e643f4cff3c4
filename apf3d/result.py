"""Results of a planning run, and the length of a joint path (:func:`path_length`)."""

from __future__ import annotations

import enum
import json
import os
import stat
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from apf3d.exceptions import DimensionMismatch, InvalidParameter


class PlanStatus(enum.Enum):
    """Why the planner stopped (the paper's Table I stopping criteria)."""

    REACHED = "REACHED"  #: criterion a: the goal is reached within tolerance
    STUCK = "STUCK"  #: criterion b: the joint moment vanished away from the goal (local minimum)
    MAX_ITERATIONS = "MAX_ITERATIONS"  #: criterion c: the iteration cap was hit


@dataclass(frozen=True)
class Collision:
    """The first collision found on a path.

    Attributes:
        step: index of the path row at or after which the collision happens.
        link: the robot link that collides.
        other: the obstacle, or the other link for a self-collision.
        q: the colliding configuration (rad).
        self_collision: True for a robot-robot collision.
    """

    step: int
    link: str
    other: str
    q: np.ndarray
    self_collision: bool = False

    def __str__(self) -> str:
        kind = "link" if self.self_collision else "obstacle"
        return f"step {self.step}: link {self.link} collides with {kind} {self.other}"


@dataclass(frozen=True)
class Validation:
    """Outcome of :func:`apf3d.collision.validate.validate_path`.

    Attributes:
        valid: True when no configuration on the densely interpolated path collides.
        checks: number of configurations checked.
        collision: the first collision, if any.
    """

    valid: bool
    checks: int
    collision: Collision | None = None


@dataclass(frozen=True)
class EscapeEvent:
    """A local-minimum detection and what was done about it.

    Attributes:
        iteration: planner iteration of the detection.
        kind: which detector fired (``"moment"``, ``"no_progress"``, ``"oscillation"``).
        q: configuration at the detection (rad).
        goal_distance: goal distance at the detection (m or rad).
        strategy: the escape strategy tried, if any.
        succeeded: whether the escape left the basin.
    """

    iteration: int
    kind: str
    q: np.ndarray
    goal_distance: float
    strategy: str = ""
    succeeded: bool = False


@dataclass(frozen=True, eq=False)
class PlanResult:
    """What :func:`apf3d.plan` returns. The path is always present (partial on failure).

    Attributes:
        status: why the planner stopped.
        success: goal reached AND the path passes :func:`apf3d.collision.validate.validate_path`.
        path: (N, nq) configurations (rad); the first row is exactly the start, and for a joint
            goal the last row is exactly the goal once reached.
        clearance: (N,) minimum robot-obstacle distance (m) at each row (exact below the
            influence distance, a lower bound above it).
        potential: (N,) total potential at each row.
        goal_distance: (N,) distance to the goal at each row (m for position goals, rad
            (infinity norm) for joint goals).
        iterations: planner iterations run.
        planning_time_s: wall-clock planning time (s), excluding validation.
        validation: the independent validation of the path.
        scene: scene name.
        robot: robot name.
        joint_names: names of the planned joints.
        events: local-minimum detections and escapes.
        segments: (strategy, first row, last row) of each part of the path.
        t: (N,) time (s) of each row on the planner clock.
    """

    status: PlanStatus
    success: bool
    path: np.ndarray
    clearance: np.ndarray
    potential: np.ndarray
    goal_distance: np.ndarray
    iterations: int
    planning_time_s: float
    validation: Validation
    scene: str = ""
    robot: str = ""
    joint_names: tuple[str, ...] = ()
    events: tuple[EscapeEvent, ...] = ()
    segments: tuple[tuple[str, int, int], ...] = ()
    t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def reached(self) -> bool:
        """True when the planner reached the goal (whether or not the path validated)."""
        return self.status is PlanStatus.REACHED

    @property
    def min_clearance(self) -> float:
        """Smallest clearance (m) along the path."""
        return float(np.min(self.clearance)) if self.clearance.size else float("nan")

    @property
    def path_length(self) -> float:
        """Joint-space length of the path (rad, sum of Euclidean step norms)."""
        return path_length(self.path)

    def to_dict(self) -> dict[str, Any]:
        """The JSON result of ``apf3d plan --out`` (see the README for the keys)."""
        return {
            "scene": self.scene,
            "robot": self.robot,
            "joint_names": list(self.joint_names),
            "status": self.status.value,
            "success": bool(self.success),
            "iterations": int(self.iterations),
            "planning_time_s": float(self.planning_time_s),
            "min_clearance_m": _finite_or_none(self.min_clearance),
            "path_length_rad": self.path_length,
            "collision": str(self.validation.collision) if self.validation.collision else None,
            "segments": [list(s) for s in self.segments],
            "escapes": [{"iteration": e.iteration, "kind": e.kind, "strategy": e.strategy,
                         "goal_distance": e.goal_distance, "succeeded": e.succeeded}
                        for e in self.events],
            "t": self.t.tolist(),
            "path": self.path.tolist(),
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_dict` as JSON, atomically."""
        return write_json_atomic(path, self.to_dict())


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def path_length(path: np.ndarray) -> float:
    """Joint-space length of a path (rad): the sum of the Euclidean norms of its steps."""
    path = np.asarray(path, dtype=float)
    if path.ndim != 2:
        raise DimensionMismatch(f"path must have shape (N, nq), got {path.shape}")
    if len(path) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def write_json_atomic(path: str | os.PathLike[str], data: Any) -> Path:
    """Write JSON to ``path`` via a temporary file and ``os.replace`` (never a truncated file)."""
    return write_text_atomic(path, json.dumps(data, indent=1))


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically: a temporary file in the same folder, flushed to
    disk, then ``os.replace``; a failed or interrupted write never leaves a truncated file.

    A symlink is kept: the file it points to is replaced (the temporary file goes next to
    that file). Character devices and FIFOs (``/dev/null``, ``/dev/stdout``, a named pipe) are
    written directly, not replaced (so not atomically; a FIFO nobody reads from is an error, not
    a wait); any other existing file that is not a regular file (a block device, a socket) is
    refused with :class:`~apf3d.exceptions.InvalidParameter`.

    The file gets the usual permissions (0o666 minus the umask), unlike ``tempfile.mkstemp``'s
    0o600. Returns ``path``.
    """
    given = Path(os.fspath(path))
    try:
        mode = os.stat(given).st_mode  # follows symlinks
    except FileNotFoundError:
        mode = None  # a new file, or a symlink to one
    if mode is not None and (stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)):
        _write_directly(given, text)
        return given
    if mode is not None and not stat.S_ISREG(mode):
        raise InvalidParameter(f"cannot write {given}: not a regular file")
    target = Path(os.path.realpath(given))
    tmp = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return given


def _write_directly(path: Path, text: str) -> None:
    """Write to a character device or a FIFO (opened without blocking: no reader -> ENXIO)."""
    fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
    os.set_blocking(fd, True)
    with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
        fh.write(text)
