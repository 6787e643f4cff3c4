"""Camera geometry of sensed obstacles: quaternions, rigid transforms of points, depth images to
world points (the ROS optical frame: x right, y down, z forward) and the self-filter that drops
points near a set of spheres and capsules. numpy only; the file readers are
:mod:`apf3d.problems.sensors`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from apf3d.exceptions import InvalidParameter


def unit_quaternion(quat: npt.ArrayLike) -> np.ndarray | None:
    """``quat`` normalised, or None for a zero quaternion (norm below 1e-9). Huge components
    (beyond ~1e154, where the norm overflows) are divided by the largest one first."""
    quat = np.asarray(quat, dtype=float)
    big = float(np.max(np.abs(quat)))
    if big > 1e150:  # the norm would overflow (then it is at least 1 after the division)
        quat = quat / big
    norm = float(np.linalg.norm(quat))
    if norm < 1e-9:
        return None
    return quat / norm


def points_array(points: object, what: str) -> np.ndarray:
    """``points`` as an (N, 3) float64 array; InvalidParameter naming ``what`` otherwise."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InvalidParameter(f"{what} must have shape (N, 3), got {pts.shape}")
    return pts


def quaternion_matrix(quaternion_xyzw: object) -> np.ndarray:
    """The rotation matrix of a quaternion (x, y, z, w), normalised; refuses a zero or
    non-finite one."""
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    if q.shape != (4,) or not np.isfinite(q).all():
        raise InvalidParameter(f"a quaternion is 4 finite numbers (x, y, z, w), got "
                               f"{quaternion_xyzw!r}")
    unit = unit_quaternion(q)  # the scene checks' test and normalisation
    if unit is None:
        raise InvalidParameter(f"a quaternion must not be zero, got {quaternion_xyzw!r}")
    x, y, z, w = unit
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def _position(position: object) -> np.ndarray:
    t = np.asarray(position, dtype=np.float64)
    if t.shape != (3,) or not np.isfinite(t).all():
        raise InvalidParameter(f"a position is 3 finite numbers, got {position!r}")
    return t


def transform_points(points: np.ndarray, position: object, quaternion_xyzw: object
                     ) -> np.ndarray:
    """``R p + t`` for each point, with ``R`` the rotation of the quaternion (x, y, z, w)."""
    pts = points_array(points, "points")
    rot = quaternion_matrix(quaternion_xyzw)
    return pts @ rot.T + _position(position)


def depth_to_points(depth: np.ndarray, intrinsics: Sequence[float],
                    camera_pose: tuple[object, object] | None = None,
                    max_range: float = np.inf, stride: int = 1) -> np.ndarray:
    """World points (N, 3) of a depth image (see the module docstring for the convention).

    Args:
        depth: (H, W) float metres, or uint16 millimetres.
        intrinsics: (fx, fy, cx, cy) in pixels; fx, fy > 0.
        camera_pose: (position (3,), quaternion (x, y, z, w)) of the optical frame in the world;
            None for points in the optical frame.
        max_range: pixels with depth z > max_range (m) are dropped, like zero, negative and NaN
            ones.
        stride: use every ``stride``-th row and column.
    """
    d = np.asarray(depth)
    if d.ndim != 2 or d.size == 0:
        raise InvalidParameter(f"a depth image must be a non-empty 2-D array, got shape "
                               f"{d.shape}")
    if d.dtype == np.uint16:
        d = d.astype(np.float64) / 1000.0
    elif d.dtype.kind == "f":
        d = d.astype(np.float64, copy=False)
    else:
        raise InvalidParameter(f"a depth image is float metres or uint16 millimetres, got "
                               f"{d.dtype}")
    try:
        k = [float(v) for v in intrinsics]
    except (TypeError, ValueError):
        raise InvalidParameter(f"intrinsics must be 4 numbers (fx, fy, cx, cy), got "
                               f"{intrinsics!r}") from None
    if len(k) != 4 or not np.isfinite(k).all():
        raise InvalidParameter(f"intrinsics must be 4 finite numbers (fx, fy, cx, cy), got "
                               f"{intrinsics!r}")
    fx, fy, cx, cy = k
    if fx <= 0 or fy <= 0:
        raise InvalidParameter(f"focal lengths fx, fy must be > 0, got {fx}, {fy}")
    if not (isinstance(max_range, int | float) and max_range > 0) or np.isnan(max_range):
        raise InvalidParameter(f"max_range must be > 0 (m), got {max_range!r}")
    if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
        raise InvalidParameter(f"stride must be an integer >= 1, got {stride!r}")
    d = d[::stride, ::stride]
    rows, cols = np.nonzero((d > 0) & (d <= max_range))  # NaN compares False
    z = d[rows, cols]
    pts = np.empty((len(z), 3))
    pts[:, 0] = (cols * stride - cx) * z / fx
    pts[:, 1] = (rows * stride - cy) * z / fy
    pts[:, 2] = z
    if camera_pose is None:
        return pts
    try:
        position, quaternion = camera_pose
    except (TypeError, ValueError):
        raise InvalidParameter("camera_pose is (position, quaternion_xyzw)") from None
    return transform_points(pts, position, quaternion)


def remove_points_near(points: np.ndarray, centres: np.ndarray | None = None,
                       radii: np.ndarray | None = None, margin: float = 0.0,
                       capsules: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                       ) -> np.ndarray:
    """The points farther than radius + ``margin`` from every sphere and capsule (self-filter).

    Args:
        points: (N, 3).
        centres, radii: spheres, (M, 3) and (M,).
        margin: added to every radius (m), >= 0.
        capsules: (a (K, 3), b (K, 3), radii (K,)): segments a-b grown by the radii.

    Returns the kept points (in their order). Cost: one pass over the points against the
    union of the primitives' boxes, one sort of the points inside it by x, then each primitive
    against the points of its x slab (~10 ms for 100k points and 30 primitives).
    """
    pts = points_array(points, "points")
    if not np.isfinite(margin) or margin < 0:
        raise InvalidParameter(f"margin must be a finite number >= 0, got {margin!r}")
    seg_a, seg_b, seg_r = [], [], []
    if centres is not None or radii is not None:
        c = points_array(centres, "centres")
        r = np.asarray(radii, dtype=np.float64).reshape(-1)
        if len(r) != len(c):
            raise InvalidParameter(f"{len(c)} centres but {len(r)} radii")
        seg_a.append(c)
        seg_b.append(c)
        seg_r.append(r)
    if capsules is not None:
        a, b = points_array(capsules[0], "capsule ends"), points_array(capsules[1],
                                                                         "capsule ends")
        r = np.asarray(capsules[2], dtype=np.float64).reshape(-1)
        if not (len(a) == len(b) == len(r)):
            raise InvalidParameter(f"capsules: {len(a)}, {len(b)} ends and {len(r)} radii")
        seg_a.append(a)
        seg_b.append(b)
        seg_r.append(r)
    if not seg_a:
        return pts.copy()
    A, B = np.concatenate(seg_a), np.concatenate(seg_b)
    R = np.concatenate(seg_r) + margin
    if not (np.isfinite(A).all() and np.isfinite(B).all() and np.isfinite(R).all()) or (
            R < 0).any():
        raise InvalidParameter("sphere/capsule ends and radii must be finite, radii >= 0")
    lo = np.minimum(A, B) - R[:, None]
    hi = np.maximum(A, B) + R[:, None]
    glo, ghi = lo.min(axis=0), hi.max(axis=0)
    cand = np.flatnonzero(((pts >= glo) & (pts <= ghi)).all(axis=1))
    order = np.argsort(pts[cand, 0], kind="stable")
    cand = cand[order]
    sub = pts[cand]
    xs = np.ascontiguousarray(sub[:, 0])
    drop = np.zeros(len(pts), bool)
    for k in range(len(A)):
        i0, i1 = np.searchsorted(xs, [lo[k, 0], hi[k, 0]], side="left")[0], np.searchsorted(
            xs, hi[k, 0], side="right")
        slab = sub[i0:i1]
        inside = np.flatnonzero(((slab >= lo[k]) & (slab <= hi[k])).all(axis=1))
        if not len(inside):
            continue
        q = slab[inside]
        u = B[k] - A[k]
        uu = float(u @ u)
        t = np.clip((q - A[k]) @ u / uu, 0.0, 1.0) if uu > 0 else np.zeros(len(q))
        diff = q - A[k] - t[:, None] * u
        near = np.einsum("ij,ij->i", diff, diff) <= R[k] * R[k]
        drop[cand[i0 + inside[near]]] = True
    return pts[~drop]
