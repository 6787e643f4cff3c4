"""Exact ray casting against boxes, spheres and cylinders: depth images with a known truth.

A pinhole camera in the ROS optical convention (x right, y down, z forward; intrinsics
``fx, fy, cx, cy`` in pixels) looks from ``camera_pose``; :func:`render_depth` returns, per pixel,
the depth (the z coordinate in the camera frame, as depth cameras report it, not the ray length)
of the first surface hit, and 0 where the ray hits nothing. Used to ship a depth-image scene whose
obstacles are known, and by the tests of depth ingestion.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Shapes :func:`render_depth` can hit: (type, rotation (3, 3), centre (3,), sizes).
Shape = tuple[str, np.ndarray, np.ndarray, Sequence[float]]


def camera_rays(width: int, height: int, intrinsics: Sequence[float]) -> np.ndarray:
    """Ray directions in the optical frame, one per pixel, with unit z: shape (height, width, 3)."""
    fx, fy, cx, cy = (float(v) for v in intrinsics)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    return np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1)


def _box_hits(o: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Ray parameter of the first hit of rays ``o + t d`` with an axis-aligned box (inf: none)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - o) / d, (h - o) / d
    lo = np.nanmax(np.minimum(t1, t2), axis=-1)
    hi = np.nanmin(np.maximum(t1, t2), axis=-1)
    return np.where((hi >= lo) & (hi > 0), np.where(lo > 0, lo, np.inf), np.inf)


def _sphere_hits(o: np.ndarray, d: np.ndarray, r: float) -> np.ndarray:
    a = np.sum(d * d, axis=-1)
    b = np.sum(o * d, axis=-1)
    disc = b * b - a * (np.sum(o * o, axis=-1) - r * r)
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _cylinder_hits(o: np.ndarray, d: np.ndarray, r: float, length: float) -> np.ndarray:
    half = length / 2.0
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]
    disc = b * b - a * (o[..., 0] ** 2 + o[..., 1] ** 2 - r * r)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        z_side = o[..., 2] + t_side * d[..., 2]
        side = np.where((disc >= 0) & (a > 0) & (t_side > 0) & (np.abs(z_side) <= half),
                        t_side, np.inf)
        caps = []
        for z in (-half, half):
            t = (z - o[..., 2]) / d[..., 2]
            x, y = o[..., 0] + t * d[..., 0], o[..., 1] + t * d[..., 1]
            caps.append(np.where((t > 0) & (x * x + y * y <= r * r), t, np.inf))
    return np.minimum(side, np.minimum(*caps))


def render_depth(shapes: Sequence[Shape], width: int, height: int, intrinsics: Sequence[float],
                 camera_rotation: np.ndarray, camera_position: np.ndarray,
                 max_range: float = np.inf) -> np.ndarray:
    """Depth image (m, float64, 0 = no hit) of ``shapes`` seen by a pinhole camera.

    Args:
        shapes: ``(type, R, c, sizes)`` in the world frame: ``"box"`` (half extents),
            ``"sphere"`` (radius), ``"cylinder"`` (radius, full length along local z).
        camera_rotation, camera_position: the optical frame in the world (``world_from_camera``).
        max_range: hits beyond this depth (m) read 0, as a real camera's would.
    """
    rays_cam = camera_rays(width, height, intrinsics)
    rot = np.asarray(camera_rotation, dtype=float)
    origin = np.asarray(camera_position, dtype=float)
    rays = rays_cam @ rot.T
    best = np.full((height, width), np.inf)
    for kind, r_obj, centre, sizes in shapes:
        r_obj = np.asarray(r_obj, dtype=float)
        o = (origin - np.asarray(centre, dtype=float)) @ r_obj  # camera origin, object frame
        d = rays @ r_obj
        o = np.broadcast_to(o, d.shape)
        if kind == "box":
            t = _box_hits(o, d, np.asarray(sizes, dtype=float))
        elif kind == "sphere":
            t = _sphere_hits(o, d, float(sizes[0]))
        elif kind == "cylinder":
            t = _cylinder_hits(o, d, float(sizes[0]), float(sizes[1]))
        else:
            raise ValueError(f"render_depth cannot hit a {kind!r}")
        best = np.minimum(best, t)
    depth = np.where(np.isfinite(best), best, 0.0)  # rays have unit z: t is the depth
    return np.where(depth <= max_range, depth, 0.0)
