"""The :class:`Obstacle` value: a shape, a pose and an optional motion, or a sensed point cloud,
with the bounds its values must keep (:func:`out_of_bounds`). Pure geometry: no scene file."""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from apf3d.exceptions import InvalidParameter
from apf3d.geometry import camera, shapes
from apf3d.geometry.pointcloud import POINT_RADIUS, PointCloud

#: The obstacle types of an :class:`Obstacle`: the shapes and ``pointcloud`` (scene files also
#: have ``depth``, turned into a ``pointcloud`` when loaded).
OBSTACLE_TYPES = (*shapes.SHAPE_KINDS, "pointcloud")
#: Margin (m) of the depth self-filter: points within each link's bounding capsule plus this
#: margin, at the configuration the image was taken, are removed
#: (:meth:`Obstacle.depth_image`).
SELF_FILTER_MARGIN = 0.02
#: The size keys of each obstacle type (the obstacle's attributes a shape is built from).
SIZE_KEYS: dict[str, tuple[str, ...]] = {
    "sphere": ("radius",),
    "box": ("half_extents",),
    "cylinder": ("radius", "length"),
    "capsule": ("radius", "length"),
    "mesh": ("file",),
    "pointcloud": (),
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
        points: a ``pointcloud``'s points (m), shape (N, 3), in the **world** frame (the sensor
            pose already applied; ``position`` and ``quaternion_xyzw`` stay the identity).
        point_radius: radius (m) of the ball each point stands for (``pointcloud``).
        source: the scene-file keys a ``pointcloud`` was read from (``file`` absolute,
            ``position``, ``quaternion_xyzw``; or a ``depth`` obstacle's keys), written back by
            :meth:`to_dict`; None for a cloud given as an array (written inline).

    Point clouds are static (a moving one is refused by
    :func:`apf3d.problems.checks.obstacle_problem`; a reactive controller gets a new cloud each
    period instead). Their query structure (:attr:`cloud`) is built once per obstacle, on first
    use.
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
    points: np.ndarray | None = None
    point_radius: float = POINT_RADIUS
    source: Mapping[str, Any] | None = None

    # ------------------------------------------------------------------ point clouds
    @classmethod
    def point_cloud(cls, points: np.ndarray, name: str = "cloud",
                    point_radius: float = POINT_RADIUS, position: npt.ArrayLike | None = None,
                    quaternion_xyzw: npt.ArrayLike | None = None) -> Obstacle:
        """A ``pointcloud`` obstacle of ``points`` (m, (N, 3)) given in the sensor frame
        (``position``, ``quaternion_xyzw`` in the world; identity when None).

        Raises:
            InvalidParameter: not (N, 3) with N >= 1, a NaN or infinite coordinate, a bad pose
                or point radius.
        """
        pts = camera.points_array(points, "points")
        if len(pts) == 0:
            raise InvalidParameter("a point cloud needs at least one point, got none")
        if not np.isfinite(pts).all():
            raise InvalidParameter("point cloud coordinates must be finite (no NaN or inf)")
        if position is not None or quaternion_xyzw is not None:
            pts = camera.transform_points(
                pts, np.zeros(3) if position is None else position,
                [0.0, 0.0, 0.0, 1.0] if quaternion_xyzw is None else quaternion_xyzw)
        radius = _point_radius(point_radius)
        return cls(name=name, type="pointcloud", position=np.zeros(3), points=pts,
                   point_radius=radius)

    @classmethod
    def depth_image(cls, depth: np.ndarray, intrinsics: npt.ArrayLike,
                    pose: tuple[npt.ArrayLike, npt.ArrayLike], max_range: float = np.inf,
                    robot: _HasLinkCapsules | None = None, q: np.ndarray | None = None,
                    margin: float = SELF_FILTER_MARGIN, name: str = "depth",
                    point_radius: float = POINT_RADIUS, stride: int = 1) -> Obstacle:
        """A ``pointcloud`` obstacle from a depth image
        (:func:`apf3d.geometry.camera.depth_to_points`: the ROS optical frame, x right, y
        down, z forward; ``pose`` = (position, quaternion_xyzw) of the optical frame in the
        world; depth z in float metres or uint16 millimetres; zero, NaN and > ``max_range`` are
        no reading).

        With ``robot`` and ``q`` (the configuration the image was taken at), the points on
        the robot are removed first: every point within a link's bounding capsule
        (:meth:`apf3d.robots.robot.Robot.link_capsules`) plus ``margin`` m. A camera that sees
        the arm must not freeze it.

        Raises:
            InvalidParameter: a bad image, intrinsics or pose; ``robot`` without ``q``; no
                point left.
        """
        pts = camera.depth_to_points(depth, cast(Sequence[float], intrinsics), pose, max_range,
                                     stride)
        if robot is not None:
            if q is None:
                raise InvalidParameter("the self-filter needs q, the configuration of the "
                                       "robot when the image was taken")
            pts = camera.remove_points_near(pts, margin=margin,
                                            capsules=robot.link_capsules(q))
        if len(pts) == 0:
            raise InvalidParameter("the depth image has no point left (no reading within "
                                   "max_range, or every point on the robot)")
        return cls.point_cloud(pts, name=name, point_radius=point_radius)

    @property
    def is_cloud(self) -> bool:
        """True for a ``pointcloud`` obstacle."""
        return self.type == "pointcloud"

    @functools.cached_property
    def cloud(self) -> PointCloud:
        """The query structure of a ``pointcloud`` (built once, ~5 ms per 100k points).

        Raises:
            InvalidParameter: not a point cloud.
        """
        if not self.is_cloud or self.points is None:
            raise InvalidParameter(f"obstacle {self.name!r} is a {self.type}, not a point cloud")
        return PointCloud(self.points, self.point_radius)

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
        """The exact coal shape (a BVH for meshes): :func:`apf3d.geometry.shapes.make_shape`.

        Raises:
            InvalidParameter: a point cloud (it has no coal shape: use :attr:`cloud`).
        """
        if self.is_cloud:
            raise InvalidParameter(f"obstacle {self.name!r} is a point cloud: it has no coal "
                                   "shape (use .cloud)")
        return shapes.make_shape(self.type, radius=self.radius, half_extents=self.half_extents,
                                 length=self.length, file=self.file, scale=self.scale)

    def convex_geometry(self) -> coal.CollisionGeometry:
        """A convex shape for distance queries: the primitive, or the hull of a mesh."""
        return shapes.convex(self.geometry())

    def to_dict(self) -> dict[str, Any]:
        """The obstacle as problem-set/1 keys (a cloud: its source keys, else inline points)."""
        if self.is_cloud:
            if self.source is not None:
                return {"name": self.name, "type": "pointcloud",
                        **{k: _plain(v) for k, v in self.source.items()},
                        "point_radius": self.point_radius}
            return {"name": self.name, "type": "pointcloud",
                    "points": np.asarray(self.points).tolist(),
                    "point_radius": self.point_radius}
        out: dict[str, Any] = {"name": self.name, "type": self.type,
                               "position": np.asarray(self.position).tolist(),
                               "quaternion_xyzw": np.asarray(self.quaternion_xyzw).tolist()}
        for key in SIZE_KEYS[self.type]:
            value = getattr(self, key)
            out[key] = str(value) if key == "file" else np.asarray(value).tolist()
        return out


class _HasLinkCapsules(Protocol):
    """A robot (:class:`apf3d.robots.robot.Robot`), as the depth self-filter sees it."""

    def link_capsules(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World capsules (a, b, radii) containing the links at ``q``."""


def _point_radius(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidParameter(f"point_radius must be a number (m), got {value!r}")
    if not 0.0 <= float(value) <= MAX_SIZE:
        raise InvalidParameter(f"point_radius must lie within [0, {MAX_SIZE:.0e}] m, got "
                               f"{value!r}")
    return float(value)


def _plain(value: Any) -> Any:
    """A JSON value of a source key (paths as strings, arrays as lists)."""
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def cloud_problem(obs: Obstacle) -> tuple[str, str] | None:
    """The first problem of a ``pointcloud`` obstacle as (key, reason), or None: (N, 3) finite
    points within :data:`MAX_COORDINATE` m, N >= 1, a point radius in [0, :data:`MAX_SIZE`] m,
    and no motion (clouds are static)."""
    for key in ("velocity", "angular_velocity", "waypoints"):
        if getattr(obs, key) is not None:
            return key, ("a point cloud is static: give the reactive controller a new cloud "
                         "each period instead of a moving one")
    if obs.points is None:
        return "points", "missing (a pointcloud needs points or a file)"
    try:
        pts = np.asarray(obs.points, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return "points", "must be [x, y, z] numbers"
    if pts.ndim != 2 or pts.shape[1:] != (3,) or len(pts) == 0:
        return "points", f"must be a non-empty list of [x, y, z], got shape {pts.shape}"
    bad = np.flatnonzero(~np.isfinite(pts).all(axis=1))
    if len(bad):
        return f"points[{int(bad[0])}]", f"must be finite, got {pts[bad[0]].tolist()!r}"
    far = np.flatnonzero(np.abs(pts).max(axis=1) > MAX_COORDINATE)
    if len(far):
        return f"points[{int(far[0])}]", f"coordinate beyond the scene's bounds " \
            f"({MAX_COORDINATE:.0e} m)"
    try:
        _point_radius(obs.point_radius)
    except InvalidParameter as exc:
        return "point_radius", str(exc).removeprefix("point_radius ")
    return None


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
