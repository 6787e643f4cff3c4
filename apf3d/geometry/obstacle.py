"""The :class:`Obstacle` value: a shape, a pose and an optional motion, with the bounds its
values must keep (:func:`out_of_bounds`). Pure geometry: it knows no robot and no scene file."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin

from apf3d.geometry import shapes

OBSTACLE_TYPES = shapes.SHAPE_KINDS
#: The size keys of each obstacle type (the obstacle's attributes a shape is built from).
SIZE_KEYS: dict[str, tuple[str, ...]] = {
    "sphere": ("radius",),
    "box": ("half_extents",),
    "cylinder": ("radius", "length"),
    "capsule": ("radius", "length"),
    "mesh": ("file",),
}

#: Largest |coordinate| (m) of an obstacle's position or waypoint. Far beyond any arm's reach;
#: coal's bounding volumes collapse in float64 around 1e15 m.
MAX_COORDINATE = 1e6
#: Largest speed (m/s) of an obstacle's velocity.
MAX_SPEED = 1e3
#: Largest angular speed (rad/s) of an obstacle's angular velocity.
MAX_ANGULAR_SPEED = 1e3
#: A moving obstacle is held within this box (m) however long it moves (see
#: :meth:`Obstacle.placement_at`).
FAR_AWAY = 1e9
#: Mesh scale factors must lie within these bounds.
MIN_SCALE, MAX_SCALE = 1e-6, 1e6
#: Sizes (m) of primitive obstacles (radius, length, half extents) must lie within these bounds:
#: coal's bounding-volume trees fail on a sphere of radius 5e-324 m.
MIN_SIZE, MAX_SIZE = 1e-6, 1e6


@dataclass(frozen=True, eq=False)
class Obstacle:
    """An obstacle in the world (robot base) frame, static or moving.

    Attributes:
        name: unique name within the scene.
        type: one of ``sphere | box | cylinder | capsule | mesh``.
        position: centre (m), shape (3,).
        quaternion_xyzw: orientation, unit quaternion (x, y, z, w).
        radius: sphere/cylinder/capsule radius (m).
        half_extents: box half side lengths (m), shape (3,).
        length: cylinder/capsule full length along local z (m).
        file: mesh file (absolute path once loaded).
        scale: mesh scale factors, shape (3,).
        velocity: constant linear velocity (m/s), shape (3,), or None.
        angular_velocity: constant angular velocity (rad/s, world frame), shape (3,), or None.
        waypoints: timed positions, rows ``[t, x, y, z]`` (s, m), or None.
    """

    name: str
    type: str
    position: np.ndarray
    quaternion_xyzw: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    radius: float = 0.0
    half_extents: np.ndarray = field(default_factory=lambda: np.zeros(3))
    length: float = 0.0
    file: Path | None = None
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    waypoints: np.ndarray | None = None

    @property
    def is_moving(self) -> bool:
        """True when the obstacle has a velocity or waypoints."""
        return self.velocity is not None or self.angular_velocity is not None or \
            self.waypoints is not None

    def placement_at(self, t: float) -> pin.SE3:
        """World pose at time ``t`` (s): constant linear and angular velocity (about the
        obstacle's centre, world frame), or linear interpolation between timed waypoints
        (held before the first and after the last). An obstacle moving at constant velocity
        stops at :data:`FAR_AWAY` m from the origin (long after it left every arm's reach;
        coal's bounding volumes fail further out)."""
        base = self.placement
        if not self.is_moving:
            return base
        if self.waypoints is not None:
            wp = self.waypoints
            pos = np.array([np.interp(t, wp[:, 0], wp[:, k]) for k in (1, 2, 3)])
            return pin.SE3(base.rotation, pos)
        pos = base.translation + (self.velocity if self.velocity is not None else 0.0) * t
        pos = np.clip(pos, -FAR_AWAY, FAR_AWAY)
        rot = base.rotation
        if self.angular_velocity is not None:
            rot = pin.exp3(np.asarray(self.angular_velocity, dtype=float) * t) @ rot
        return pin.SE3(rot, np.asarray(pos, dtype=float))

    @property
    def placement(self) -> pin.SE3:
        """World pose of the obstacle."""
        x, y, z, w = (float(v) for v in self.quaternion_xyzw)
        quat = pin.Quaternion(w, x, y, z)
        quat.normalize()
        return pin.SE3(quat.matrix(), np.asarray(self.position, dtype=float))

    def geometry(self) -> coal.CollisionGeometry:
        """The exact coal shape (a BVH for meshes): :func:`apf3d.geometry.shapes.make_shape`."""
        return shapes.make_shape(self.type, radius=self.radius, half_extents=self.half_extents,
                                 length=self.length, file=self.file, scale=self.scale)

    def convex_geometry(self) -> coal.CollisionGeometry:
        """A convex shape for distance queries: the primitive, or the hull of a mesh."""
        return shapes.convex(self.geometry())

    def to_dict(self) -> dict[str, Any]:
        """The obstacle as problem-set/1 keys."""
        out: dict[str, Any] = {"name": self.name, "type": self.type,
                               "position": np.asarray(self.position).tolist(),
                               "quaternion_xyzw": np.asarray(self.quaternion_xyzw).tolist()}
        for key in SIZE_KEYS[self.type]:
            value = getattr(self, key)
            out[key] = str(value) if key == "file" else np.asarray(value).tolist()
        return out


def out_of_bounds(obs: Obstacle) -> tuple[str, str] | None:
    """The first value of ``obs`` beyond the scene's bounds, as (key, reason), or None.

    Positions and waypoints must lie within :data:`MAX_COORDINATE` m of the origin, speeds
    within :data:`MAX_SPEED` m/s and :data:`MAX_ANGULAR_SPEED` rad/s, sizes within
    [:data:`MIN_SIZE`, :data:`MAX_SIZE`] m: an arm is not planned among obstacles light years
    away or smaller than a micron, and coal's bounding volumes break down there. Part of
    :func:`apf3d.problems.checks.obstacle_problem`, the check of the loader and of ``plan()``.
    """
    limits = (("waypoints", MAX_COORDINATE, "coordinate", "m"),
              ("position", MAX_COORDINATE, "coordinate", "m"),
              ("velocity", MAX_SPEED, "speed", "m/s"),
              ("angular_velocity", MAX_ANGULAR_SPEED, "angular speed", "rad/s"))
    for name, limit, what, unit in limits:
        items = _vectors(obs, name, 3)
        if isinstance(items, str):
            return name, items
        for key, arr in items:
            value = float(np.max(np.abs(arr)))
            if what != "coordinate" and value > 0:  # a norm that does not overflow
                value *= float(np.linalg.norm(arr / value))
            if value > limit:
                return key, f"{what} {value:.6g} {unit} is beyond the scene's bounds " \
                    f"({limit:.0e} {unit})"
    for name in (k for k in SIZE_KEYS.get(obs.type, ()) if k != "file"):
        size = np.asarray(getattr(obs, name), dtype=float)
        for i, value in enumerate(size.ravel().tolist()):
            if not MIN_SIZE <= value <= MAX_SIZE:
                key = f"{name}[{i}]" if size.ndim else name
                return key, f"must lie within [{MIN_SIZE:.0e}, {MAX_SIZE:.0e}] m, got {value!r}"
    return None


def _vectors(obs: Obstacle, name: str, n: int) -> list[tuple[str, np.ndarray]] | str:
    """The (key, n-vector) items of attribute ``name`` (one per waypoint), or why it has none."""
    value = getattr(obs, name)
    if value is None:
        return []
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return f"must be numbers, got {value!r}"
    if name == "waypoints":
        if arr.ndim != 2 or arr.shape[1:] != (4,) or not np.all(np.isfinite(arr)):
            return f"must be finite [t, x, y, z] rows, got shape {arr.shape}"
        return [(f"{name}[{i}]", row[1:]) for i, row in enumerate(arr)]
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        return f"must be {n} finite numbers, got {value!r}"
    return [(name, arr)]
