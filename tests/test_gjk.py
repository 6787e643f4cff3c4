"""The compiled GJK against coal: distances, witness points, and what it leaves to coal."""

from __future__ import annotations

import zlib

import coal
import numpy as np
import pinocchio as pin
import pytest

from apf3d.geometry import gjk


def _shapes(panda):
    return {
        "sphere": coal.Sphere(0.05),
        "box": coal.Box(0.2, 0.4, 0.1),
        "capsule": coal.Capsule(0.03, 0.2),
        "cylinder": coal.Cylinder(0.05, 0.3),
        "hull": panda.distance_shapes[2],
        "hull2": panda.distance_shapes[8],
        "finger": panda.distance_shapes[9],
    }


def _one_pair(a, ta: pin.SE3, b, tb: pin.SE3, guess=None):
    table, verts, graph = gjk.pack([gjk.shape_table([a]), gjk.shape_table([b])])
    rot = np.array([ta.rotation, tb.rotation])
    trans = np.array([ta.translation, tb.translation])
    guesses = np.zeros((1, 3)) if guess is None else guess
    idx = np.zeros((3, 1), dtype=np.int64)
    dist, p1, p2, _, _, _, _, to_coal = gjk.pair_distances(
        idx, 1, 1, rot, trans, table, verts, graph, guesses, np.zeros(1, np.int64), 1e-6)
    return dist[0], p1[0], p2[0], bool(to_coal[0])


def _coal(a, ta, b, tb):
    res = coal.DistanceResult()
    d = coal.distance(a, coal.Transform3s(ta.rotation, ta.translation), b,
                      coal.Transform3s(tb.rotation, tb.translation), coal.DistanceRequest(), res)
    return d


def _point_distance(p, shape, pose):
    return _coal(coal.Sphere(0.0), pin.SE3(np.eye(3), p), shape, pose)


@pytest.mark.parametrize("kind_a", ["sphere", "box", "capsule", "cylinder", "hull", "finger"])
@pytest.mark.parametrize("kind_b", ["sphere", "box", "capsule", "cylinder", "hull2"])
def test_separated_pairs_match_coal(panda, kind_a, kind_b):
    shapes = _shapes(panda)
    a, b = shapes[kind_a], shapes[kind_b]
    rng = np.random.default_rng(zlib.crc32(f"{kind_a}-{kind_b}".encode()))
    checked = flagged = 0
    for _ in range(40):
        ta = pin.SE3(pin.Quaternion(rng.normal(size=4)).normalized().matrix(),
                     rng.normal(size=3) * 0.1)
        tb = pin.SE3(pin.Quaternion(rng.normal(size=4)).normalized().matrix(),
                     ta.translation + rng.normal(size=3) * 0.25)
        ref = _coal(a, ta, b, tb)
        d, p1, p2, to_coal = _one_pair(a, ta, b, tb)
        if ref <= 2 * gjk.CONTACT:
            assert to_coal  # touching or penetrating: coal's EPA, not GJK
            continue
        if to_coal:  # no convergence within MAX_ITERATIONS (curved surfaces): coal takes it
            flagged += 1
            continue
        # the witness points lie on the shapes, so d is at least the true distance
        assert abs(np.linalg.norm(p1 - p2) - d) <= 1e-9
        assert _point_distance(p1, a, ta) <= 1e-7
        assert _point_distance(p2, b, tb) <= 1e-7
        # not above coal's estimate beyond the two tolerances (ours: a relative 1e-8 on the
        # distance; coal: ~1e-6 m, and it may report a value a little below the distance)
        assert d <= ref * (1.0 + 10 * gjk.TOLERANCE) + 1e-12, (d, ref)
        assert ref - d <= 1e-6 + 1e-5 * ref, (d, ref)
        checked += 1
    assert checked >= 10 and flagged <= 0.1 * (checked + flagged)


def test_warm_start_gives_the_same_distance(panda):
    shapes = _shapes(panda)
    a, b = shapes["hull"], shapes["cylinder"]
    ta = pin.SE3(np.eye(3), np.zeros(3))
    tb = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.5), np.array([0.2, 0.15, 0.1]))
    guess = np.zeros((1, 3))
    d0 = _one_pair(a, ta, b, tb, guess)[0]
    assert np.linalg.norm(guess) > 0  # the separation was kept for the next call
    d1 = _one_pair(a, ta, b, tb, guess)[0]
    assert abs(d0 - d1) <= 1e-9 * max(d0, 1e-3)
    assert abs(d0 - _coal(a, ta, b, tb)) <= 1e-6


def test_unsupported_shapes_and_contact_go_to_coal(panda):
    box = coal.Box(0.2, 0.2, 0.2)
    far = pin.SE3(np.eye(3), np.array([1.0, 0.0, 0.0]))
    here = pin.SE3.Identity()
    assert _one_pair(coal.Ellipsoid(0.1, 0.2, 0.3), here, box, far)[3]
    swept = coal.Box(0.1, 0.1, 0.1)
    swept.setSweptSphereRadius(0.01)
    assert _one_pair(swept, here, box, far)[3]
    # penetrating and touching
    assert _one_pair(box, here, coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([0.15, 0, 0])))[3]
    assert _one_pair(box, here, coal.Sphere(0.1), pin.SE3(np.eye(3), np.array([0.2, 0, 0])))[3]
    # and a separated pair of supported shapes is not
    assert not _one_pair(box, here, coal.Sphere(0.1), far)[3]


def test_the_distance_model_agrees_with_coal_pair_by_pair(panda):
    from apf3d.collision.distance import DistanceModel
    from apf3d.geometry.obstacle import Obstacle

    rng = np.random.default_rng(7)
    obstacles = [Obstacle(name=f"c{i}", type="cylinder", position=p, radius=0.04, length=0.3)
                 for i, p in enumerate(rng.uniform([0.2, -0.4, 0.1], [0.7, 0.4, 0.9], (6, 3)))]
    obstacles += [Obstacle(name=f"b{i}", type="box", position=p,
                           half_extents=np.array([0.05, 0.2, 0.02]))
                  for i, p in enumerate(rng.uniform([0.2, -0.4, 0.1], [0.7, 0.4, 0.9], (4, 3)))]
    fast = DistanceModel(panda, obstacles, influence_distance=0.3, self_influence_distance=0.05)
    exact = DistanceModel(panda, obstacles, influence_distance=0.3, self_influence_distance=0.05)
    exact.compiled_pairs = False
    compared = 0
    for _ in range(30):
        q = panda.q0 + rng.normal(size=7) * 0.3
        for dm in (fast, exact):
            dm.update(q)
        a, b = fast.contacts(), exact.contacts()
        np.testing.assert_array_equal(a.pair, b.pair)
        np.testing.assert_allclose(a.distance, b.distance, atol=2e-6)  # coal: within 1e-6
        np.testing.assert_allclose(a.lower_bound, b.lower_bound)
        far = a.distance > 1e-3
        # unit normals from the other shape to the robot, in both
        np.testing.assert_allclose(np.linalg.norm(a.normal[far], axis=1), 1.0, atol=1e-9)
        compared += a.pair.size
    assert compared > 100
