"""Meshcat-based visualisation: self-contained HTML replays, and the scene building the live
viewer (:mod:`apf3d.viz.live`) shares.

* :func:`record_html_from_model` records a robot motion into ONE static HTML file (viewer
  JavaScript and msgpack scene commands inlined, no server, no network access needed).
* :func:`record_html` does it for an apf3d result in its scene (moving obstacles move on the
  planner clock, nearest-point segments optional), :func:`show_scene` for a scene alone.
* :class:`~apf3d.viz.live.LiveViewer` (in :mod:`apf3d.viz.live`) is the
  live viewer built on :func:`prepare_motion`, :func:`build_scene` and :func:`set_camera`.

Replay pages read optional parameters from the URL hash or query string:
``#t=1.5`` pauses the animation at 1.5 s, ``#play=0`` keeps it paused at the start and
``#controls=0`` hides meshcat's control panel (otherwise opened on its "Animations" folder).
"""

from __future__ import annotations

import base64
import contextlib
import html
import io
import json
import math
import os
import re
import struct
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import coal
import numpy as np
import pinocchio as pin
import umsgpack
from numpy.typing import ArrayLike

from apf3d.exceptions import DimensionMismatch, FrameNotFound, InvalidParameter
from apf3d.geometry.paths import check_path
from apf3d.geometry.pointcloud import voxel_downsample
from apf3d.result import write_text_atomic
from apf3d.robots.robot import frame_id

with warnings.catch_warnings():  # meshcat imports the deprecated zmq.eventloop.ioloop
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.geometry as mg
    from pinocchio.visualize import MeshcatVisualizer

__all__ = ["Obstacle", "SceneOptions", "build_scene", "fit_camera",
           "prepare_motion", "record_html", "record_html_from_model", "sanitize_name",
           "set_camera", "show_scene"]

Obstacle = tuple[str, coal.CollisionGeometry, pin.SE3, Sequence[float]]
"""``(name, geometry, placement, rgba)``; ``rgba`` may also be an RGB triple."""

ControlSegment = tuple[ArrayLike, ArrayLike, float]
"""``(robot_point, obstacle_point, clearance)`` in the world frame, metres."""

DEFAULT_FPS = 30.0
MAX_FRAMES = 300
CAMERA_FOV_DEG = 75.0  # meshcat's default PerspectiveCamera
DEFAULT_CAMERA_DIRECTION = (1.0, -0.75, 0.6)  # world frame, from the target towards the eye
ROOT = "apf3d"
#: Most points of one cloud drawn in a replay (a 100k-point scan is voxel-downsampled to this).
MAX_CLOUD_POINTS = 20_000
#: First voxel size (m) tried when a cloud is downsampled for display.
CLOUD_VOXEL = 0.01
#: Drawn size (m) of a cloud point.
CLOUD_POINT_SIZE = 0.008
_CLOUD_LOW = (0.25, 0.45, 0.85)
_CLOUD_HIGH = (0.9, 0.8, 0.55)
_VIEWER_JS = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
_NAME_RE = re.compile(r"[^A-Za-z0-9_-]")
_EXT_FLOAT32 = 0x17  # msgpack ext code the meshcat viewer decodes into a Float32Array
_TRAIL_COLOR = 0xFF7F0E
_GOAL_RGBA = (0.1, 0.8, 0.2, 0.85)


# --------------------------------------------------------------------------- helpers


def sanitize_name(name: str) -> str:
    """Return a meshcat path element made of ``[A-Za-z0-9_-]`` only.

    Args:
        name: Any user-given name (obstacle, geometry, ...).

    Returns:
        ``name`` with every other character replaced by ``_`` (``"unnamed"`` if empty).
    """
    return _NAME_RE.sub("_", str(name)) or "unnamed"


def _unique_names(names: Sequence[str]) -> list[str]:
    """Sanitise names and de-duplicate them with ``_2``, ``_3``... suffixes."""
    seen: set[str] = set()
    out = []
    for name in names:
        base = candidate = sanitize_name(name)
        k = 2
        while candidate in seen:
            candidate, k = f"{base}_{k}", k + 1
        seen.add(candidate)
        out.append(candidate)
    return out


def _rgba(color: Sequence[float]) -> np.ndarray:
    """Validate a colour given as RGB or RGBA in [0, 1] and return RGBA."""
    c = np.asarray(color, dtype=float).ravel()
    if c.size == 3:
        c = np.append(c, 1.0)
    if c.size != 4 or not np.all(np.isfinite(c)):
        raise InvalidParameter(f"a colour must be 3 or 4 finite numbers, got {color!r}")
    return np.clip(c, 0.0, 1.0)


def _hex(rgb: Sequence[float]) -> int:
    r, g, b = (int(round(255 * float(x))) for x in rgb[:3])
    return (r << 16) | (g << 8) | b


def _f32(values: ArrayLike) -> umsgpack.Ext:
    """Pack numbers as a msgpack extension the viewer decodes into a Float32Array."""
    return umsgpack.Ext(_EXT_FLOAT32, np.ascontiguousarray(values, dtype="<f4").tobytes())


def _to_three(p: ArrayLike) -> list[float]:
    """World (z up) point to the coordinates of meshcat's camera frame (three.js, y up)."""
    x, y, z = (float(v) for v in np.asarray(p, dtype=float))
    return [x, z, -y]


def _stl_triangles(data: bytes) -> np.ndarray:
    """(T, 3, 3) triangle vertices of a binary or ASCII STL file."""
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * count:
            rec = np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
            return np.frombuffer(data, dtype=rec, count=count, offset=84)["v"].astype(float)
    text = data.decode("ascii", errors="replace")
    nums = re.findall(r"vertex\s+(\S+)\s+(\S+)\s+(\S+)", text)
    return np.array(nums, dtype=float).reshape(-1, 3, 3)


def _stl_with_normals(data: bytes) -> bytes:
    """A binary STL of the same triangles with facet normals computed from the vertices."""
    tri = _stl_triangles(data)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    rec = np.zeros(len(tri), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    rec["n"], rec["v"] = n, tri
    return b"apf3d binary STL".ljust(80, b" ") + struct.pack("<I", len(tri)) + rec.tobytes()


class _RawCommand:
    """A pre-lowered meshcat command that any meshcat window can ``send``."""

    def __init__(self, data: dict[str, Any]) -> None:
        self.data = data

    def lower(self) -> dict[str, Any]:
        return self.data


class _RecordingWindow:
    """A meshcat window that records msgpack-encoded commands instead of sending them."""

    def __init__(self) -> None:
        self.commands: list[bytes] = []

    def send(self, command: Any) -> None:
        self.commands.append(umsgpack.packb(command.lower()))


class _GeometryLoader(MeshcatVisualizer):
    """Pinocchio's GeometryObject -> meshcat conversion, at a node path we choose."""

    def __init__(self, viewer: meshcat.Visualizer) -> None:
        super().__init__(pin.Model())
        self.viewer = viewer
        self.node_path = ""

    def getViewerNodeName(self, geometry_object: pin.GeometryObject, geometry_type: Any) -> str:
        return self.node_path

    def loadMeshFromFile(self, geometry_object: pin.GeometryObject) -> Any:
        """As pinocchio's, but STL files get their facet normals recomputed.

        Many STL exporters write zero normals, which three.js renders black.
        """
        if Path(geometry_object.meshPath).suffix.lower() == ".stl":
            data = _stl_with_normals(Path(geometry_object.meshPath).read_bytes())
            return mg.StlMeshGeometry.from_stream(io.BytesIO(data))
        return super().loadMeshFromFile(geometry_object)

    def load(self, path: str, geometry_object: pin.GeometryObject, color: ArrayLike | None) -> None:
        """Send ``set_object`` for ``geometry_object`` at ``path``.

        Pinocchio's loader warns (and sends nothing) for unsupported geometries.
        """
        self.node_path = path
        self.loadViewerGeometryObject(geometry_object, pin.GeometryType.VISUAL, color)


# --------------------------------------------------------------------------- sampling


@dataclass
class _Motion:
    """Everything sampled from the path that the scene and the animation need."""

    times: np.ndarray  # (K,) seconds, of the kept frames
    frames: np.ndarray  # (K,) indices into the path
    poses: np.ndarray  # (K, G, 7) xyz + quaternion (x, y, z, w) per robot geometry
    ee: np.ndarray | None  # (N, 3) end-effector positions over the whole path
    scales: np.ndarray  # (G, 3) mesh scales
    n_steps: int = 0  # N, the number of path steps
    obstacle_poses: np.ndarray | None = None  # (K, O, 7)
    extra_points: list[np.ndarray] = field(default_factory=list)


def _check_times(t: ArrayLike | None, n: int) -> np.ndarray:
    if t is None:
        return np.arange(n, dtype=float) / DEFAULT_FPS
    times = np.asarray(t, dtype=float).ravel()
    if times.shape != (n,):
        raise DimensionMismatch(f"t must have one time per path step ({n}), got {times.shape}")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
        raise InvalidParameter("t must be finite and non-decreasing")
    return times - times[0]


def _check_path(model: pin.Model, q_path: ArrayLike) -> np.ndarray:
    """``q_path`` as (N, nq) rows (a single configuration is one row)."""
    return check_path([q_path] if np.ndim(q_path) == 1 else q_path, model.nq, "q_path")


def _frame_indices(n: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` evenly spread step indices, always keeping the first and last."""
    if n <= max_frames:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, max(2, max_frames))).astype(int))


def _ee_frame_id(model: pin.Model, end_effector: str | None) -> int:
    if end_effector is None:
        return model.nframes - 1
    if not model.existFrame(end_effector):
        names = ", ".join(f.name for f in model.frames)
        raise FrameNotFound(f"unknown end-effector frame {end_effector!r}; frames: {names}")
    return frame_id(model, end_effector)


def _sample_motion(
    model: pin.Model,
    geometry_model: pin.GeometryModel,
    q: np.ndarray,
    times: np.ndarray,
    ee_frame: int | None,
    max_frames: int,
) -> _Motion:
    """Run forward kinematics along the path and collect geometry and end-effector poses."""
    data, gdata = model.createData(), geometry_model.createData()
    frames = _frame_indices(len(q), max_frames)
    keep = {int(i): k for k, i in enumerate(frames)}
    poses = np.empty((len(frames), geometry_model.ngeoms, 7))
    ee = np.empty((len(q), 3)) if ee_frame is not None else None
    for i, qi in enumerate(q):
        pin.forwardKinematics(model, data, qi)
        if ee is not None:
            ee[i] = pin.updateFramePlacement(model, data, ee_frame).translation
        if i in keep:
            pin.updateGeometryPlacements(model, data, geometry_model, gdata)
            poses[keep[i]] = [pin.SE3ToXYZQUAT(m) for m in gdata.oMg]
    scales = np.array([g.meshScale for g in geometry_model.geometryObjects]).reshape(-1, 3)
    return _Motion(times[frames], frames, poses, ee, scales, n_steps=len(q))


def _obstacle_poses(
    obstacles: Sequence[Obstacle],
    placements: Sequence[Sequence[pin.SE3]] | None,
    frames: np.ndarray,
    n_steps: int,
) -> np.ndarray | None:
    if placements is None or not obstacles:
        return None
    if any(len(step) != len(obstacles) for step in placements):
        raise DimensionMismatch("each step of obstacle_placements needs one SE3 per obstacle")
    if len(placements) != n_steps:
        raise DimensionMismatch("obstacle_placements must have one entry per path step")
    return np.array([[pin.SE3ToXYZQUAT(m) for m in placements[i]] for i in frames])


# --------------------------------------------------------------------------- camera


def _quat_to_matrix(qs: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (x, y, z, w) to (..., 3, 3) rotation matrices."""
    x, y, z, w = np.moveaxis(qs, -1, 0)
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(*range(2, qs.ndim + 1), 0, 1)


def _local_corners(geometries: Sequence[coal.CollisionGeometry]) -> np.ndarray:
    """(G, 8, 3) corners of each geometry's local AABB (NaN for unbounded geometries)."""
    out = np.full((len(geometries), 8, 3), np.nan)
    signs = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=float)
    for g, geom in enumerate(geometries):
        with contextlib.suppress(Exception):
            geom.computeLocalAABB()
            lo, hi = np.asarray(geom.aabb_local.min_), np.asarray(geom.aabb_local.max_)
            if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.ptp([lo, hi]) < 1e3:
                out[g] = lo + signs * (hi - lo)
    return out


def _world_corners(corners: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Corners (G, 8, 3) placed at poses (K, G, 7): finite world points, shape (M, 3)."""
    rot = _quat_to_matrix(poses[..., 3:])  # (K, G, 3, 3)
    pts = np.einsum("kgij,gcj->kgci", rot, corners) + poses[:, :, None, :3]
    pts = pts.reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _fit_distance(
    rel: np.ndarray, basis: np.ndarray, tans: np.ndarray, margin: float
) -> tuple[float, np.ndarray]:
    """Eye distance fitting points ``rel`` (relative to the target), and a re-centring shift.

    ``basis`` rows are the camera's right, up and towards-eye unit vectors; the shift moves
    the target so that the perspective image of the points is centred.
    """
    xy, depth = rel @ basis[:2].T, rel @ basis[2]
    dist = max(float((np.abs(xy) / tans + depth[:, None]).max()) * margin, 0.05)
    img = xy / np.maximum(dist - depth, 1e-6)[:, None]  # tangent-space image coordinates
    mid = 0.5 * (img.min(0) + img.max(0)) * dist
    return dist, mid @ basis[:2]


def fit_camera(
    points: ArrayLike,
    direction: ArrayLike = DEFAULT_CAMERA_DIRECTION,
    *,
    fov_deg: float = CAMERA_FOV_DEG,
    aspect: float = 1.0,
    margin: float = 1.08,
    target: ArrayLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Place a perspective camera so that all ``points`` fit in its view.

    Args:
        points: (M, 3) world points to frame (e.g. bounding-box corners).
        direction: World direction from the target towards the camera.
        fov_deg: Vertical field of view of the camera.
        aspect: Width / height the fit must hold for (1.0 is safe for landscape views).
        margin: Extra distance factor (> 1 leaves a border).
        target: Look-at point; default the centre of the points' bounding box.

    Returns:
        ``(target, eye)`` world positions.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    c = 0.5 * (pts.min(0) + pts.max(0)) if target is None else np.asarray(target, dtype=float)
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    right = np.cross(-d, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([0, 1.0, 0])
    up = np.cross(right, -d)
    tans = np.array([aspect, 1.0]) * math.tan(math.radians(fov_deg) / 2)
    basis = np.stack([right, up, d])
    dist, shift = _fit_distance(pts - c, basis, tans, margin)
    for _ in range(3 if target is None else 0):  # re-centre on the perspective image
        c = c + shift
        dist, shift = _fit_distance(pts - c, basis, tans, margin)
    return c, c + dist * d


# --------------------------------------------------------------------------- scene


def _geometry_object(name: str, geometry: coal.CollisionGeometry, placement: pin.SE3, color):
    go = pin.GeometryObject(name, 0, pin.SE3(placement), geometry)
    go.meshColor = _rgba(color)
    return go


def _node_matrix(pose: np.ndarray, scale: ArrayLike) -> np.ndarray:
    m = pin.XYZQUATToSE3(pose).homogeneous
    m[:3, :3] = m[:3, :3] * np.asarray(scale, dtype=float)[None, :]
    return m


def _load_robot(
    vis: meshcat.Visualizer,
    geometry_model: pin.GeometryModel,
    poses: np.ndarray,
    scales: np.ndarray,
    color: Sequence[float] | None,
) -> list[str]:
    """Send every robot geometry at its first pose; return the node paths."""
    loader = _GeometryLoader(vis)
    objs = geometry_model.geometryObjects
    paths = [f"{ROOT}/robot/{n}" for n in _unique_names([g.name for g in objs])]
    rgba = None if color is None else _rgba(color)
    for g, (path, go) in enumerate(zip(paths, objs, strict=True)):
        loader.load(path, go, rgba)
        vis[path].set_transform(_node_matrix(poses[g], scales[g]))
    return paths


def _load_obstacles(vis: meshcat.Visualizer, obstacles: Sequence[Obstacle]) -> list[str]:
    """Send the obstacles at their (first) placements; return the node paths."""
    loader = _GeometryLoader(vis)
    paths = [f"{ROOT}/obstacles/{n}" for n in _unique_names([o[0] for o in obstacles])]
    for path, (name, geometry, placement, color) in zip(paths, obstacles, strict=True):
        go = _geometry_object(sanitize_name(name), geometry, placement, color)
        loader.load(path, go, None)
        vis[path].set_transform(pin.SE3(placement).homogeneous)
    return paths


def display_points(points: np.ndarray, max_points: int = MAX_CLOUD_POINTS) -> np.ndarray:
    """At most ``max_points`` of a cloud for display: a voxel grid coarse enough (1 cm, doubled
    until the cloud fits), one point per occupied voxel (:func:`voxel_downsample`)."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    size = CLOUD_VOXEL
    while len(pts) > max_points:
        pts = voxel_downsample(np.asarray(points, dtype=float), size)
        size *= 2.0
    return pts


def _height_colors(points: np.ndarray) -> np.ndarray:
    """Per-point RGB (3, N) from blue (lowest) to sand (highest): the shape reads in depth."""
    z = points[:, 2]
    s = (z - z.min()) / max(float(np.ptp(z)), 1e-9)
    low, high = np.array(_CLOUD_LOW), np.array(_CLOUD_HIGH)
    return (low[:, None] * (1.0 - s) + high[:, None] * s).astype(np.float32)


def _load_clouds(vis: meshcat.Visualizer, clouds: Sequence[tuple[str, np.ndarray]]) -> None:
    """Send point clouds (world frame) as meshcat points, coloured by height."""
    names = _unique_names([name for name, _ in clouds])
    for name, (_, points) in zip(names, clouds, strict=True):
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        if not len(pts):
            continue
        vis[f"{ROOT}/clouds/{name}"].set_object(
            meshcat.geometry.PointCloud(pts.T.astype(np.float32), _height_colors(pts),
                                        size=CLOUD_POINT_SIZE))


def _load_markers(vis: meshcat.Visualizer, motion: _Motion, goal, trail: bool, radius: float):
    """Goal sphere, end-effector trail (a line through all EE positions) and EE marker."""
    if goal is not None:
        c = _GOAL_RGBA
        vis[f"{ROOT}/goal"].set_object(
            mg.Sphere(radius), mg.MeshPhongMaterial(color=_hex(c), opacity=c[3])
        )
        vis[f"{ROOT}/goal"].set_transform(pin.SE3(np.eye(3), np.asarray(goal)).homogeneous)
    if trail and motion.ee is not None and len(motion.ee) > 1:
        geom = mg.PointsGeometry(motion.ee.T.astype(np.float32))
        vis[f"{ROOT}/trail"].set_object(mg.Line(geom, mg.LineBasicMaterial(color=_TRAIL_COLOR)))
    if trail and motion.ee is not None:
        marker = mg.MeshPhongMaterial(color=_TRAIL_COLOR)
        vis[f"{ROOT}/ee_marker"].set_object(mg.Sphere(0.4 * radius), marker)
        vis[f"{ROOT}/ee_marker"].set_transform(pin.SE3(np.eye(3), motion.ee[0]).homogeneous)


def set_camera(vis: meshcat.Visualizer, target: np.ndarray, eye: np.ndarray) -> None:
    """Camera through the scene tree: ``/Cameras/default`` at the origin, eye as a property.

    meshcat's orbit controls look at the world origin; a page script (or the user) moves
    that target, which is why the eye is given in absolute coordinates here.
    """
    vis["/Cameras/default"].set_transform(np.eye(4))
    vis["/Cameras/default/rotated/<object>"].set_property("position", _to_three(eye))


# --------------------------------------------------------------------------- animation


def _track(name: str, jstype: str, times: np.ndarray, values: Any) -> dict[str, Any]:
    """A three.js keyframe track in JSON form with Float32 ``times``/``values``."""
    if jstype == "bool":
        return {"name": "." + name, "type": jstype, "times": _f32(times), "values": list(values)}
    return {"name": "." + name, "type": jstype, "times": _f32(times), "values": _f32(values)}


def _clip(path: str, tracks: list[dict[str, Any]]) -> dict[str, Any]:
    return {"path": f"/meshcat/{path}", "clip": {"fps": 1.0, "name": "default", "tracks": tracks}}


def _pose_clips(paths: Sequence[str], times: np.ndarray, poses: np.ndarray) -> list[dict]:
    """Position and quaternion tracks for nodes with poses (K, P, 7)."""
    return [
        _clip(
            path,
            [
                _track("position", "vector3", times, poses[:, j, :3]),
                _track("quaternion", "quaternion", times, poses[:, j, 3:]),
            ],
        )
        for j, path in enumerate(paths)
    ]


def _clearance_rgb(c: float, lo: float, hi: float) -> tuple[float, float, float]:
    """Red at ``c <= lo``, yellow half way, green at ``c >= hi``."""
    s = 0.0 if hi <= lo else min(max((c - lo) / (hi - lo), 0.0), 1.0)
    return (1.0, 2.0 * s, 0.0) if s < 0.5 else (2.0 * (1.0 - s), 0.85, 0.0)


def _segment_keys(seg: ControlSegment | None, lo: float, hi: float) -> list[float]:
    """position(3), quaternion(4), scale(3), rgb(3), visible(1) of a unit cylinder."""
    if seg is None:
        return [0.0] * 6 + [1.0, 1.0, 1e-6, 1.0, 0.0, 0.0, 0.0, 0.0]
    a, b = np.asarray(seg[0], dtype=float), np.asarray(seg[1], dtype=float)
    v = b - a
    length = float(np.linalg.norm(v))
    quat = pin.Quaternion.FromTwoVectors(np.array([0.0, 1.0, 0.0]), v) if length > 1e-9 else None
    q = [0.0, 0.0, 0.0, 1.0] if quat is None else list(quat.coeffs())
    rgb = _clearance_rgb(float(seg[2]), lo, hi)
    return [*(0.5 * (a + b)), *q, 1.0, max(length, 1e-6), 1.0, *rgb, 1.0]


def _control_point_clips(
    vis: meshcat.Visualizer,
    control_points: Sequence[Sequence[ControlSegment]],
    motion: _Motion,
    clearance_range: tuple[float, float],
    radius: float,
) -> list[dict]:
    """One cylinder per segment slot, animated (pose, length, colour, visibility)."""
    steps = [list(control_points[i]) for i in motion.frames]
    slots = max((len(s) for s in steps), default=0)
    clips = []
    for k in range(slots):
        keys = np.array(
            [_segment_keys(s[k] if k < len(s) else None, *clearance_range) for s in steps]
        )
        path = f"{ROOT}/control_points/segment_{k}"
        vis[path].set_object(mg.Cylinder(1.0, radius), mg.MeshPhongMaterial(color=0xFFFFFF))
        t = motion.times
        tracks = [
            _track("position", "vector3", t, keys[:, 0:3]),
            _track("quaternion", "quaternion", t, keys[:, 3:7]),
            _track("scale", "vector3", t, keys[:, 7:10]),
            _track("material.color", "color", t, keys[:, 10:13]),
            _track("visible", "bool", t, [bool(x) for x in keys[:, 13]]),
        ]
        clips.append(_clip(f"{path}/<object>", tracks))
        motion.extra_points.append(keys[keys[:, 13] > 0, 0:3])
    return clips


def _send_animation(vis: meshcat.Visualizer, clips: list[dict], play: bool) -> None:
    if clips:
        cmd = {
            "type": "set_animation",
            "path": "",
            "animations": clips,
            "options": {"play": bool(play), "repetitions": 1},
        }
        vis.window.send(_RawCommand(cmd))


# --------------------------------------------------------------------------- recording


@dataclass
class SceneOptions:
    """What a scene shows besides the robot (:func:`build_scene`): obstacles, goal marker,
    end-effector trail, nearest-point segments, obstacle motion, colours and playback."""

    obstacles: Sequence[Obstacle] = ()
    goal_position: ArrayLike | None = None
    trail: bool = True
    control_points: Sequence[Sequence[ControlSegment]] | None = None
    obstacle_placements: Sequence[Sequence[pin.SE3]] | None = None
    robot_color: Sequence[float] | None = None
    clearance_range: tuple[float, float] = (0.0, 0.2)
    marker_radius: float = 0.03
    background: Sequence[float] | None = None
    grid: bool = True
    play: bool = True
    floor: bool = True
    clouds: Sequence[tuple[str, np.ndarray]] = ()


def build_scene(
    vis: meshcat.Visualizer, geometry_model: pin.GeometryModel, motion: _Motion, opt: SceneOptions
) -> np.ndarray:
    """Send the whole scene and its animation; return the world points to frame."""
    if opt.background is not None:
        rgb = [float(x) for x in _rgba(opt.background)[:3]]
        vis["/Background"].set_property("top_color", rgb)
        vis["/Background"].set_property("bottom_color", rgb)
    if not opt.grid:
        vis["/Grid"].set_property("visible", False)
    robot = _load_robot(vis, geometry_model, motion.poses[0], motion.scales, opt.robot_color)
    obstacles = _load_obstacles(vis, opt.obstacles)
    _load_clouds(vis, opt.clouds)
    _load_markers(vis, motion, opt.goal_position, opt.trail, opt.marker_radius)
    clips = _pose_clips(robot, motion.times, motion.poses)
    if motion.obstacle_poses is not None:
        clips += _pose_clips(obstacles, motion.times, motion.obstacle_poses)
    if opt.trail and motion.ee is not None and len(motion.frames) > 1:
        ee = motion.ee[motion.frames]
        clips.append(_clip(f"{ROOT}/ee_marker", [_track("position", "vector3", motion.times, ee)]))
    if opt.control_points is not None:
        if len(opt.control_points) != motion.n_steps:
            raise DimensionMismatch("control_points must have one entry per path step")
        clips += _control_point_clips(
            vis, opt.control_points, motion, opt.clearance_range, 0.15 * opt.marker_radius
        )
    _send_animation(vis, clips, opt.play)
    return _framing_points(geometry_model, motion, opt)


def _framing_points(
    geometry_model: pin.GeometryModel, motion: _Motion, opt: SceneOptions
) -> np.ndarray:
    """World points the camera must see: robot over the path, obstacles, goal, trail."""
    pts = [
        _world_corners(
            _local_corners([g.geometry for g in geometry_model.geometryObjects]), motion.poses
        )
    ]
    if opt.obstacles:
        poses = motion.obstacle_poses
        if poses is None:
            poses = np.array([[pin.SE3ToXYZQUAT(pin.SE3(o[2])) for o in opt.obstacles]])
        pts.append(_world_corners(_local_corners([o[1] for o in opt.obstacles]), poses))
    pts += [np.asarray(points, dtype=float) for _, points in opt.clouds]
    if opt.goal_position is not None:
        pts.append(np.asarray(opt.goal_position, dtype=float).reshape(1, 3))
    if motion.ee is not None:
        pts.append(motion.ee)
    pts += motion.extra_points
    kept = [p.reshape(-1, 3) for p in pts if p.size]
    return np.concatenate(kept) if kept else np.zeros((1, 3))


_FLOOR_RGBA = (0.55, 0.52, 0.47, 1.0)  # darker than the robot's white meshes
_FLOOR_THICKNESS = 0.01  # m


def _floor_box(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents of a thin box whose top is the plane z = 0 of the robot base (or
    just under the lowest point framed, for an arm that lies in that plane), reaching past the
    framed points' x-y extent by a quarter of its size (at least 0.2 m) on every side."""
    lo, hi = points.min(axis=0), points.max(axis=0)
    margin = max(0.25 * float(np.max(hi[:2] - lo[:2])), 0.2)
    top = min(0.0, float(lo[2])) - 0.002  # 2 mm under meshcat's grid: no z-fighting
    half = np.array([*(0.5 * (hi[:2] - lo[:2]) + margin), 0.5 * _FLOOR_THICKNESS])
    centre = np.array([*(0.5 * (hi[:2] + lo[:2])), top - half[2]])
    return centre, half


def _load_floor(vis: meshcat.Visualizer, points: np.ndarray) -> float:
    """Draw the floor under the framed ``points``; return the z of its top."""
    centre, half = _floor_box(points)
    vis[f"{ROOT}/floor"].set_object(
        mg.Box(2.0 * half), mg.MeshPhongMaterial(color=_hex(_FLOOR_RGBA), opacity=1.0))
    vis[f"{ROOT}/floor"].set_transform(pin.SE3(np.eye(3), centre).homogeneous)
    return float(centre[2] + half[2])


def _swatch(css: str, label: str) -> str:
    return (f'<div class="apf3d-item"><span class="apf3d-swatch" style="background: {css}">'
            f"</span>{html.escape(label)}</div>")


def _legend_html(opt: SceneOptions, motion: _Motion, floor_z: float | None) -> str:
    """The page's key to the markers that were drawn (empty when none was)."""
    items = []
    if opt.goal_position is not None:
        items.append(_swatch(f"#{_hex(_GOAL_RGBA):06x}", "goal (end-effector position)"))
    if opt.trail and motion.ee is not None:
        items.append(_swatch(f"#{_TRAIL_COLOR:06x}", "end-effector trail and marker"))
    if opt.control_points is not None:
        lo, hi = opt.clearance_range
        stops = ", ".join(f"#{_hex(_clearance_rgb(x, 0.0, 1.0)):06x}" for x in (0.0, 0.5, 1.0))
        items.append(_swatch(f"linear-gradient(to right, {stops})",
                             f"nearest points, clearance {1e3 * lo:.0f} mm (red) to "
                             f"{1e3 * hi:.0f} mm (green)"))
    if floor_z is not None:
        z = round(floor_z, 2) + 0.0  # not "-0.00"
        items.append(_swatch(f"#{_hex(_FLOOR_RGBA):06x}", f"floor (z = {z:.2f} m)"))
    return f'<div id="apf3d-legend">{"".join(items)}</div>' if items else ""


def _viewer_js() -> str:
    js = _VIEWER_JS.read_text(encoding="utf-8")
    return re.sub(r"</(script)", r"<\\/\1", js, flags=re.IGNORECASE)


_PAGE_SCRIPT = """
(function () {
  "use strict";
  var data = JSON.parse(document.getElementById("apf3d-data").textContent);
  var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
  window.viewer = viewer;
  function bytes(s) {
    var bin = atob(s), out = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) { out[i] = bin.charCodeAt(i); }
    return out;
  }
  data.commands.forEach(function (c) { viewer.handle_command_bytearray(bytes(c)); });
  var tg = data.camera_target, cam = viewer.camera;
  var aspect = window.innerWidth / Math.max(1, window.innerHeight);
  var s = aspect < 1 ? 1 / aspect : 1;  // the fit in Python assumed width >= height
  cam.position.set(tg[0] + s * (cam.position.x - tg[0]), tg[1] + s * (cam.position.y - tg[1]),
                   tg[2] + s * (cam.position.z - tg[2]));
  viewer.controls.target.set(tg[0], tg[1], tg[2]);
  viewer.controls.update();
  var params = new URLSearchParams((location.hash || location.search).replace(/^[#?]/, ""));
  var anim = viewer.animator;
  if (params.has("t") && isFinite(parseFloat(params.get("t")))) {
    var t = parseFloat(params.get("t"));
    anim.pause(); anim.seek(t); anim.display_progress(t);
  } else if (params.get("play") === "0") {
    anim.pause(); anim.seek(0);
  }
  if (params.get("controls") !== "0") {
    try { viewer.gui.open(); viewer.gui.__folders.Scene.close(); } catch (e) { /* GUI API */ }
  }
  window.apf3d = {viewer: viewer, duration: data.duration,
                  seek: function (t) { anim.pause(); anim.seek(t); anim.display_progress(t); }};
  viewer.set_dirty();
})();
"""

_PAGE = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style>
body {{ margin: 0; overflow: hidden; font-family: sans-serif; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#apf3d-title {{ position: absolute; left: 8px; top: 6px; padding: 2px 6px; font-size: 14px;
  color: #fff; background: rgba(0, 0, 0, 0.35); border-radius: 3px; pointer-events: none; }}
#apf3d-legend {{ position: absolute; left: 8px; bottom: 8px; padding: 4px 8px; font-size: 12px;
  color: #fff; background: rgba(0, 0, 0, 0.45); border-radius: 3px; pointer-events: none; }}
.apf3d-swatch {{ display: inline-block; width: 22px; height: 10px; margin-right: 6px;
  vertical-align: middle; border: 1px solid rgba(255, 255, 255, 0.6); }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="apf3d-title">{title}</div>
{legend}
<!-- Viewer: meshcat (MIT) bundle main.min.js; licences: meshcat/viewer/dist/*LICENSE* -->
<script>
{viewer_js}
</script>
<script id="apf3d-data" type="application/json">{data}</script>
<script>{page_script}</script>
</body>
</html>
"""


def _render_page(title: str, commands: list[bytes], target: np.ndarray, duration: float,
                 legend: str = "") -> str:
    data = {
        "commands": [base64.b64encode(c).decode("ascii") for c in commands],
        "camera_target": _to_three(target),
        "duration": float(duration),
    }
    blob = json.dumps(data, separators=(",", ":")).replace("<", "\\u003c")
    return _PAGE.format(
        title=html.escape(str(title), quote=True),
        viewer_js=_viewer_js(),
        data=blob,
        page_script=_PAGE_SCRIPT,
        legend=legend,
    )


def _atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically, creating the parent folders."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text)


def prepare_motion(
    model: pin.Model,
    geometry_model: pin.GeometryModel,
    q_path: ArrayLike,
    t: ArrayLike | None,
    end_effector: str | None,
    opt: SceneOptions,
    max_frames: int,
) -> _Motion:
    """The checked, resampled motion (at most ``max_frames`` frames) of ``q_path`` for
    :func:`build_scene`.

    Raises:
        DimensionMismatch: a bad path, times or goal position.
        InvalidParameter: ``max_frames`` below 2.
    """
    q = _check_path(model, q_path)
    times = _check_times(t, len(q))
    if opt.goal_position is not None:
        goal = np.asarray(opt.goal_position, dtype=float)
        if goal.shape != (3,) or not np.all(np.isfinite(goal)):
            raise DimensionMismatch(f"goal_position must be 3 finite numbers, got {goal!r}")
    if int(max_frames) < 2:
        raise InvalidParameter(f"max_frames must be at least 2, got {max_frames}")
    ee_frame = _ee_frame_id(model, end_effector) if (opt.trail or end_effector) else None
    motion = _sample_motion(model, geometry_model, q, times, ee_frame, max_frames)
    motion.obstacle_poses = _obstacle_poses(
        opt.obstacles, opt.obstacle_placements, motion.frames, motion.n_steps
    )
    return motion


def record_html_from_model(
    out_path: str | os.PathLike[str],
    model: pin.Model,
    geometry_model: pin.GeometryModel,
    q_path: ArrayLike,
    *,
    obstacles: Sequence[Obstacle] = (),
    end_effector: str | None = None,
    goal_position: ArrayLike | None = None,
    t: ArrayLike | None = None,
    title: str = "apf3d replay",
    trail: bool = True,
    control_points: Sequence[Sequence[ControlSegment]] | None = None,
    obstacle_placements: Sequence[Sequence[pin.SE3]] | None = None,
    robot_color: Sequence[float] | None = None,
    clearance_range: tuple[float, float] = (0.0, 0.2),
    background: Sequence[float] | None = None,
    grid: bool = True,
    max_frames: int = MAX_FRAMES,
    camera_direction: ArrayLike = DEFAULT_CAMERA_DIRECTION,
    floor: bool = True,
    clouds: Sequence[tuple[str, np.ndarray]] = (),
) -> Path:
    """Record a robot motion as one self-contained, offline HTML replay (no server started).

    Args:
        out_path: HTML file to write (atomically; parent directories are created).
        model: Kinematic model; ``q_path`` columns follow its ``nq``.
        geometry_model: Geometry to draw (collision model for small files, or visual model).
        q_path: (N, nq) configurations.
        obstacles: ``(name, coal geometry, SE3 placement, rgba)`` items.
        end_effector: Frame whose trail is drawn; default the model's last frame.
        goal_position: Optional (3,) world position drawn as a small sphere.
        t: Optional (N,) non-decreasing times in seconds; default 30 steps per second.
        title: Page title and caption (HTML-escaped).
        trail: Draw the end-effector trail and a marker following the end effector.
        control_points: Optional per-step lists of ``(robot_point, obstacle_point,
            clearance)``, drawn as segments coloured red (close) to green (far).
        obstacle_placements: Optional per-step lists of SE3 (one per obstacle) for
            moving obstacles.
        robot_color: Optional RGB(A) overriding the geometry colours.
        clearance_range: Clearances mapped to red and to green.
        background: Optional flat RGB background instead of meshcat's gradient.
        grid: Show meshcat's ground grid.
        max_frames: Maximum number of animation keyframes (the path is subsampled).
        camera_direction: World direction from the scene centre towards the camera.
        floor: Draw a floor (a thin grey box) with its top at z = 0 of the robot base (lower
            if the framed scene reaches below), sized to the framed scene. The page's legend
            names the goal marker, the trail, the clearance colours and the floor drawn.
        clouds: ``(name, (N, 3) world points)`` point clouds, drawn as points coloured by
            height (downsample large ones first: :func:`display_points`).

    Returns:
        The path of the written file.

    Raises:
        DimensionMismatch: ``q_path``, ``t`` or per-step inputs have wrong shapes.
        InvalidParameter: Non-finite values, decreasing times or invalid colours.
        FrameNotFound: ``end_effector`` is not a frame of ``model``.
    """
    opt = SceneOptions(
        obstacles=list(obstacles), goal_position=goal_position, trail=trail,
        control_points=control_points, obstacle_placements=obstacle_placements,
        robot_color=robot_color, clearance_range=clearance_range, background=background,
        grid=grid, floor=floor, clouds=clouds,
    )  # fmt: skip
    motion = prepare_motion(model, geometry_model, q_path, t, end_effector, opt, max_frames)
    window = _RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    points = build_scene(vis, geometry_model, motion, opt)
    floor_z = _load_floor(vis, points) if opt.floor else None
    target, eye = fit_camera(points, camera_direction)
    set_camera(vis, target, eye)
    out = Path(out_path)
    legend = _legend_html(opt, motion, floor_z)
    _atomic_write(out, _render_page(title, window.commands, target, float(motion.times[-1]),
                                    legend))
    return out


# --------------------------------------------------------------------------- apf3d objects
_OBSTACLE_RGBA = (0.55, 0.55, 0.6, 0.9)


def _is_cloud(obstacle: Any) -> bool:
    return getattr(obstacle, "type", None) == "pointcloud"


def _scene_obstacles(scene: Any) -> list[Obstacle]:
    return [(o.name, o.geometry(), o.placement, _OBSTACLE_RGBA) for o in scene.obstacles
            if not _is_cloud(o)]


def _scene_clouds(scene: Any) -> list[tuple[str, np.ndarray]]:
    """The scene's point clouds, downsampled for display (:func:`display_points`)."""
    return [(o.name, display_points(o.points)) for o in scene.obstacles if _is_cloud(o)]


def _goal_marker(scene: Any) -> np.ndarray:
    if scene.goal.position is not None:
        return np.asarray(scene.goal.position, dtype=float)
    return scene.robot.end_effector_position(scene.goal.q)


def _control_segments(scene: Any, path: np.ndarray, influence: float,
                      times: np.ndarray | None = None) -> list[list[ControlSegment]]:
    """Per row, the nearest-point segments inside the influence distance (moving obstacles
    placed at the row's time)."""
    from apf3d.collision.distance import DistanceModel

    dm = DistanceModel(scene.robot, scene.obstacles, influence_distance=influence,
                       self_influence_distance=0.0)
    out = []
    for i, q in enumerate(path):
        if times is not None:
            dm.set_time(float(times[i]))
        dm.update(q)
        c = dm.contacts()
        out.append([(p, o, float(d)) for p, o, d in zip(c.point, c.other, c.distance,
                                                         strict=True)])
    return out


def _is_moving(obstacle: Any) -> bool:
    return bool(getattr(obstacle, "is_moving", False))


def _obstacle_placements(scene: Any, times: np.ndarray) -> list[list[pin.SE3]] | None:
    """Per row, the placement of every obstacle at the row's time; None if none moves."""
    if not any(_is_moving(o) for o in scene.obstacles):
        return None
    shapes = [o for o in scene.obstacles if not _is_cloud(o)]
    return [[o.placement_at(float(t)) if _is_moving(o) else o.placement for o in shapes]
            for t in times]


def _result_times(result: Any, t: ArrayLike | None) -> np.ndarray:
    """The replay times of the rows: ``t``, else ``result.t`` (the planner clock, s) when it
    holds one non-decreasing time per row and spans a positive duration, else 30 rows/s."""
    n = len(result.path)
    if t is not None:
        return _check_times(t, n)
    times = np.asarray(getattr(result, "t", np.zeros(0)), dtype=float).ravel()
    if (times.shape == (n,) and np.all(np.isfinite(times)) and np.all(np.diff(times) >= 0)
            and (n == 1 or times[-1] > times[0])):
        return times - times[0]
    return np.arange(n, dtype=float) / DEFAULT_FPS


def record_html(result: Any, scene: Any, out_path: str | os.PathLike[str], *,
                visual: bool = False, control_points: bool = False,
                t: ArrayLike | None = None) -> Path:
    """Write the self-contained HTML replay of a :class:`~apf3d.PlanResult` in its scene.

    Moving obstacles move with the robot, on the same clock.

    Args:
        result: the planning result.
        scene: its scene (robot and obstacles).
        out_path: HTML file to write.
        visual: draw the visual meshes (about 15 MB for the Panda) instead of the collision
            meshes (about 1.4 MB).
        control_points: draw the nearest-point segments (robot to obstacle, within 0.2 m) of
            every row, coloured by clearance (red at contact, green at 0.2 m).
        t: times (s) of the rows; default ``result.t``, the planner clock (``dt`` per row),
            or 30 rows/s when the result has no usable times.
    """
    robot = scene.robot
    geometry = robot.visual_model if visual else robot.collision_model
    times = _result_times(result, t)
    moving = any(_is_moving(o) for o in scene.obstacles)
    segments = (_control_segments(scene, result.path, 0.2, times if moving else None)
                if control_points else None)
    status = "success" if result.success else result.status.value
    return record_html_from_model(
        out_path, robot.model, geometry, result.path, obstacles=_scene_obstacles(scene),
        clouds=_scene_clouds(scene),
        end_effector=robot.end_effector, goal_position=_goal_marker(scene), t=times,
        title=f"apf3d: {scene.name} ({robot.name}, {status})", control_points=segments,
        obstacle_placements=_obstacle_placements(scene, times),
    )


def show_scene(scene: Any, out_path: str | os.PathLike[str], *, visual: bool = False) -> Path:
    """Render a scene without planning: the start pose, and for a joint goal the goal pose
    (held 1 s at the start, 1 s moving straight to the goal in joint space, held 1 s).

    Moving obstacles are drawn moving over the same seconds (from t = 0).
    """
    robot = scene.robot
    rows = [scene.start] if scene.goal.q is None else [scene.start, scene.start, scene.goal.q,
                                                       scene.goal.q]
    times = np.arange(len(rows), dtype=float)
    return record_html_from_model(
        out_path, robot.model, robot.visual_model if visual else robot.collision_model,
        np.array(rows), obstacles=_scene_obstacles(scene), clouds=_scene_clouds(scene),
        end_effector=robot.end_effector,
        goal_position=_goal_marker(scene), t=times, trail=False,
        title=f"apf3d scene: {scene.name} ({robot.name})",
        obstacle_placements=_obstacle_placements(scene, times),
    )
