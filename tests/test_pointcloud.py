"""Tests of apf3d.geometry.pointcloud: the capsule query against brute force, the exact shape
checks against closed forms and coal, the conservative capsule bound, downsampling."""

from __future__ import annotations

import coal
import numpy as np
import pytest

from apf3d.exceptions import InvalidParameter
from apf3d.geometry.pointcloud import POINT_RADIUS, PointCloud, voxel_downsample


def brute_capsules(points, a, b, r, point_radius):
    """(K, N) distances |p - segment| - r - point_radius, by the same formula in numpy."""
    u = b - a
    w = points[None] - a[:, None]
    uu = (u * u).sum(-1)
    t = np.where(uu[:, None] > 0, (w * u[:, None]).sum(-1) / np.where(uu > 0, uu, 1)[:, None],
                 0.0)
    t = np.clip(t, 0.0, 1.0)
    d = w - t[..., None] * u[:, None]
    return np.sqrt((d * d).sum(-1)) - r[:, None] - point_radius


@pytest.mark.parametrize("seed", range(6))
def test_capsule_query_equals_brute_force(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 3000))
    kind = seed % 3
    if kind == 0:
        pts = rng.uniform(-1, 1, size=(n, 3))
    elif kind == 1:  # clustered, duplicated points
        pts = np.repeat(rng.normal(0, 0.2, size=(max(n // 4, 1), 3)), 4, axis=0)
    else:  # a flat cloud (zero extent in z)
        pts = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])
    cloud = PointCloud(pts, point_radius=0.01, leaf_size=int(rng.integers(1, 20)))
    k = 40
    a = rng.uniform(-1.3, 1.3, size=(k, 3))
    b = a + rng.normal(0, 0.3, size=(k, 3))
    b[:5] = a[:5]  # spheres
    r = rng.uniform(0, 0.2, size=k)
    cutoff = 0.15
    hits = cloud.nearest_to_capsules(a, b, r, cutoff)
    d = brute_capsules(pts, a, b, r, 0.01)
    best = d.min(axis=1)
    within = best <= cutoff
    assert np.array_equal(np.isfinite(hits.distance), within)  # never misses one
    np.testing.assert_allclose(hits.distance[within], best[within], rtol=0, atol=1e-12)
    assert (hits.point_index[~within] == -1).all() and np.isnan(hits.point[~within]).all()
    idx = hits.point_index[within]
    np.testing.assert_array_equal(hits.point[within], pts[idx])
    np.testing.assert_allclose(d[within, idx], best[within], atol=1e-12)
    # the segment point is the foot of the nearest point
    foot = hits.on_segment[within]
    np.testing.assert_allclose(np.linalg.norm(hits.point[within] - foot, axis=1)
                               - r[within] - 0.01, best[within], atol=1e-12)


def test_capsule_query_far_cloud_and_empty_capsule_set():
    cloud = PointCloud(np.random.default_rng(0).uniform(5, 6, size=(1000, 3)))
    hits = cloud.nearest_to_capsules(np.zeros((3, 3)), np.ones((3, 3)), np.full(3, 0.1), 0.1)
    assert np.isinf(hits.distance).all() and (hits.point_index == -1).all()
    empty = cloud.nearest_to_capsules(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), 0.1)
    assert empty.distance.shape == (0,)


def test_points_within_capsule():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, size=(5000, 3))
    cloud = PointCloud(pts)
    a, b = np.array([-0.5, 0.1, 0.0]), np.array([0.4, -0.2, 0.3])
    got = cloud.points_within_capsule(a, b, 0.2)
    d = brute_capsules(pts, a[None], b[None], np.array([0.2]), POINT_RADIUS)[0]
    np.testing.assert_array_equal(got, np.flatnonzero(d <= 0))


def _random_pose(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    rot = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    return rot, rng.uniform(-0.1, 0.1, size=3)


def hull_of(points):
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(0, len(points))
    mesh.addVertices(np.asarray(points, dtype=float))
    mesh.endModel()
    mesh.buildConvexHull(True, "Qt")
    return mesh.convex


def _shapes(rng):
    hull = hull_of(rng.normal(0, 0.1, size=(40, 3)))
    return [coal.Sphere(0.1), coal.Box(0.2, 0.1, 0.3), coal.Capsule(0.05, 0.2),
            coal.Cylinder(0.08, 0.15), hull]


@pytest.mark.parametrize("seed", range(3))
def test_within_matches_coal_and_never_misses(seed):
    """Exact distances agree with coal's (1e-6: coal's GJK tolerance), and every point whose
    coal distance is inside point_radius + margin (minus that tolerance) is reported."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.35, 0.35, size=(1500, 3))
    cloud = PointCloud(pts, point_radius=0.01)
    ball = coal.Sphere(0.0)
    for shape in _shapes(rng):
        rot, trans = _random_pose(rng)
        tf = coal.Transform3s(rot, trans)
        margin = 0.02
        idx, dist = cloud.within(shape, tf, margin)
        assert cloud.collides(shape, (rot, trans), margin) == bool(len(idx))
        ref = np.empty(len(pts))
        for i, p in enumerate(pts):
            res = coal.DistanceResult()
            coal.distance(shape, tf, ball, coal.Transform3s(np.eye(3), p),
                          coal.DistanceRequest(), res)
            ref[i] = res.min_distance - 0.01
        outside = ref[idx] > 0
        np.testing.assert_allclose(dist[outside], ref[idx][outside], atol=1e-6)
        must = np.flatnonzero(ref <= margin - 1e-6)
        assert np.isin(must, idx).all(), type(shape).__name__
        assert (ref[idx] <= margin + 1e-6).all()


def test_within_inside_depth_closed_form():
    cloud = PointCloud(np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.3, 0.0, 0.0]]),
                       point_radius=0.0)
    idx, dist = cloud.within(coal.Box(0.2, 0.4, 0.6), np.eye(4))
    np.testing.assert_array_equal(idx, [0, 1])
    np.testing.assert_allclose(dist, [-0.1, -0.05], atol=1e-15)
    hull = hull_of([[x, y, z] for x in (-0.1, 0.1) for y in (-0.2, 0.2) for z in (-0.3, 0.3)])
    idx, dist = cloud.within(hull, coal.Transform3s(), 0.25)
    np.testing.assert_allclose(dist, [-0.1, -0.05, 0.2], atol=1e-15)
    assert cloud.distance_to_shape(hull, coal.Transform3s(), 0.5) == (pytest.approx(-0.1), 0)
    far = coal.Transform3s(np.eye(3), np.array([5.0, 0, 0]))
    assert cloud.distance_to_shape(hull, far, 0.5) == (np.inf, -1)


def test_capsule_bound_is_conservative():
    """A bounding capsule of a hull gives a distance <= the exact point-to-hull distance."""
    rng = np.random.default_rng(7)
    pts = rng.uniform(-0.4, 0.4, size=(4000, 3))
    cloud = PointCloud(pts)
    for _ in range(10):
        verts = rng.normal(0, 1, size=(30, 3)) * [0.03, 0.04, 0.12]
        hull = hull_of(verts)
        mean = verts.mean(axis=0)
        axis = np.linalg.svd(verts - mean)[2][0]
        t = (verts - mean) @ axis
        a, b = mean + t.min() * axis, mean + t.max() * axis
        u = b - a
        s = np.clip((verts - a) @ u / (u @ u), 0, 1)
        r = np.linalg.norm(verts - a - s[:, None] * u, axis=1).max() * (1 + 1e-9) + 1e-12
        rot, trans = _random_pose(rng)
        hits = cloud.nearest_to_capsules((rot @ a + trans)[None], (rot @ b + trans)[None],
                                         np.array([r]), 0.3)
        exact, _ = cloud.distance_to_shape(hull, (rot, trans), 0.3)
        assert hits.distance[0] <= exact + 1e-12


def test_voxel_downsample():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.25, 0.0, 0.0], [0.26, 0, 0]])
    out = voxel_downsample(pts, 0.1)
    np.testing.assert_allclose(out, [[0.02, 0.02, 0.02], [0.255, 0.0, 0.0]])
    rng = np.random.default_rng(0)
    big = rng.uniform(0, 1, size=(20000, 3))
    down = voxel_downsample(big, 0.1)
    assert len(down) == 1000
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)
    with pytest.raises(InvalidParameter, match="voxel size"):
        voxel_downsample(big, 0.0)


def test_bad_inputs():
    with pytest.raises(InvalidParameter, match="shape"):
        PointCloud(np.zeros((0, 3)))
    with pytest.raises(InvalidParameter, match="finite"):
        PointCloud(np.array([[0.0, np.nan, 0.0]]))
    with pytest.raises(InvalidParameter, match="point_radius"):
        PointCloud(np.zeros((2, 3)), point_radius=-1)
    cloud = PointCloud(np.zeros((2, 3)))
    with pytest.raises(InvalidParameter, match="capsules"):
        cloud.nearest_to_capsules(np.zeros((2, 3)), np.zeros((1, 3)), np.zeros(2), 0.1)
    with pytest.raises(InvalidParameter, match="unsupported shape"):
        cloud.within(coal.Ellipsoid(0.1, 0.2, 0.3), np.eye(4))
    with pytest.raises(InvalidParameter, match="pose"):
        cloud.within(coal.Sphere(0.1), np.eye(3))
    assert isinstance(cloud.octree(0.01), coal.OcTree)
