"""Distances, nearest points and their gradients: closed forms and finite differences."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from apf3d.collision.distance import DistanceModel, point_jacobians, point_rows
from apf3d.geometry.obstacle import Obstacle
from apf3d.robots.robot import PLANAR3_LINK_LENGTHS, PLANAR3_LINK_RADIUS


def _sphere(name, pos, r):
    return Obstacle(name=name, type="sphere", position=np.asarray(pos, float), radius=r)


def _contacts(dm, q):
    dm.update(q)
    return dm.contacts()


def test_planar_link_to_sphere_closed_form(planar3):
    # Arm stretched along x; a sphere above the middle of link 1 at height h.
    h, r = 0.3, 0.1
    dm = DistanceModel(planar3, [_sphere("ball", [0.5, h, 0.0], r)], influence_distance=0.5,
                       self_influence_distance=0.0)
    c = _contacts(dm, np.zeros(3))
    env = ~c.is_self
    link1 = [i for i in np.flatnonzero(env) if dm.pair_names(c.pair[i])[0] == "link1"][0]
    assert c.distance[link1] == pytest.approx(h - r - PLANAR3_LINK_RADIUS, abs=1e-6)
    np.testing.assert_allclose(c.point[link1], [0.5, PLANAR3_LINK_RADIUS, 0.0], atol=1e-6)
    np.testing.assert_allclose(c.normal[link1], [0.0, -1.0, 0.0], atol=1e-6)


def test_paper_mode_uses_points(planar3):
    dm = DistanceModel(planar3, [_sphere("ball", [0.5, 0.3, 0.0], 0.1)], mode="paper",
                       influence_distance=0.5)
    c = _contacts(dm, np.zeros(3))
    names = {dm.pair_names(p)[0]: d for p, d in zip(c.pair, c.distance, strict=True)}
    # the midpoint of link 1 is at (0.5, 0, 0): 0.3 - 0.1 from the sphere surface
    assert names["mid:joint1"] == pytest.approx(0.2, abs=1e-9)
    assert names["joint1"] == pytest.approx(np.hypot(0.5, 0.3) - 0.1, abs=1e-9)


def test_penetration_is_negative_and_normal_points_out(planar3):
    # A sphere centred just above link 2's axis, overlapping the capsule by 1 cm.
    y = PLANAR3_LINK_RADIUS + 0.05 - 0.01
    dm = DistanceModel(planar3, [_sphere("ball", [1.5, y, 0.0], 0.05)], influence_distance=0.1)
    c = _contacts(dm, np.zeros(3))
    k = int(np.argmin(c.distance))
    assert c.distance[k] == pytest.approx(-0.01, abs=1e-4)
    assert c.normal[k][1] < -0.99  # pushing the link away from the ball (towards -y)


def _all_env_distances(dm, q):
    dm.update(q)
    c = dm.contacts()
    return {int(p): d for p, d, s in zip(c.pair, c.distance, c.is_self, strict=True)}


@pytest.mark.parametrize("mode", ["nearest", "paper"])
def test_distance_gradient_finite_differences(panda, mode):
    rng = np.random.default_rng(3)
    obstacles = [_sphere(f"s{i}", p, 0.05)
                 for i, p in enumerate(rng.uniform([0.2, -0.4, 0.1], [0.7, 0.4, 0.9], (8, 3)))]
    obstacles.append(Obstacle(name="box", type="box", position=np.array([0.4, 0.0, 0.6]),
                              quaternion_xyzw=np.array([0.2, 0.1, 0.0, 0.97]) / np.linalg.norm(
                                  [0.2, 0.1, 0.0, 0.97]),
                              half_extents=np.array([0.1, 0.05, 0.08])))
    dm = DistanceModel(panda, obstacles, mode=mode, influence_distance=0.3,
                       self_influence_distance=0.05)
    q = panda.q0 + rng.normal(size=7) * 0.2
    dm.update(q)
    c = dm.contacts()
    assert c.pair.size > 3
    rows = point_rows(dm.jacobian, dm.support, c.point, c.normal, c.joint)
    rows_other = point_rows(dm.jacobian, dm.support, c.other, -c.normal, c.other_joint)
    rows = rows + np.where(c.is_self[:, None], rows_other, 0.0)
    eps = 1e-6
    for k in range(7):
        dq = np.zeros(7)
        dq[k] = eps
        plus, minus = _all_env_distances(dm, q + dq), _all_env_distances(dm, q - dq)
        fd = np.array([(plus[int(p)] - minus[int(p)]) / (2 * eps) for p in c.pair])
        np.testing.assert_allclose(rows[:, k], fd, atol=1e-5)


def test_point_jacobians_finite_differences(ur5):
    model, data = ur5.model, ur5.model.createData()
    rng = np.random.default_rng(1)
    q = pin.randomConfiguration(model)
    joints = np.array([1, 3, 6])
    offsets = rng.normal(size=(3, 3)) * 0.1

    def points(qq):
        pin.forwardKinematics(model, data, qq)
        return np.array([data.oMi[int(j)].act(o) for j, o in zip(joints, offsets, strict=True)])

    pts = points(q)
    pin.computeJointJacobians(model, data, q)
    dm_support = DistanceModel(ur5, []).support
    jac = point_jacobians(data.J, dm_support, pts, joints)
    eps = 1e-6
    for k in range(model.nv):
        dq = np.zeros(model.nv)
        dq[k] = eps
        fd = (points(q + dq) - points(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac[:, :, k], fd, atol=1e-6)


def _brute_force_env(robot, obstacles, q):
    """{(link geometry index, obstacle index): distance} over every pair, with coal directly."""
    model, data = robot.model, robot.model.createData()
    gdata = pin.GeometryData(robot.collision_model)
    pin.updateGeometryPlacements(model, data, robot.collision_model, gdata, q)
    out = {}
    for g, shape in enumerate(robot.distance_shapes):
        pose = gdata.oMg[g]
        tf = coal.Transform3s(pose.rotation, pose.translation)
        for k, obs in enumerate(obstacles):
            res = coal.DistanceResult()
            coal.distance(shape, tf, obs.convex_geometry(),
                          coal.Transform3s(obs.placement.rotation, obs.placement.translation),
                          coal.DistanceRequest(), res)
            out[g, k] = res.min_distance
    return out


@pytest.mark.parametrize("kind, count", [("box", 12), ("sphere", 60), ("capsule", 30)])
def test_broad_phase_misses_no_pair_inside_influence(panda, kind, count):
    """Every pair that coal puts inside Q* is among the computed contacts, with coal's distance;
    the clearance lower bound is below every pair left out. With 60 spheres the capsule
    refinement of the broad phase runs."""
    rng = np.random.default_rng(5)
    obstacles = []
    for i, p in enumerate(rng.uniform([0.2, -0.5, 0.0], [0.8, 0.5, 1.0], (count, 3))):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        obstacles.append(Obstacle(name=f"o{i}", type=kind, position=p, quaternion_xyzw=quat,
                                  half_extents=rng.uniform(0.02, 0.2, 3),
                                  radius=rng.uniform(0.02, 0.08),
                                  length=rng.uniform(0.05, 0.3)))
    dm = DistanceModel(panda, obstacles, influence_distance=0.1, self_influence_distance=0.0)
    n_obs = len(obstacles)
    for _ in range(12):
        q = pin.randomConfiguration(panda.model)
        dm.update(q)
        c = dm.contacts()
        computed = dict(zip(c.pair.tolist(), c.distance.tolist(), strict=True))
        for (g, k), d in _brute_force_env(panda, obstacles, q).items():
            pair = g * n_obs + k
            assert dm.pair_names(pair) == (panda.link_names[g], f"o{k}")
            if d <= 0.1:
                assert pair in computed, dm.pair_names(pair)
            if pair in computed:
                assert computed[pair] == pytest.approx(d, abs=1e-6)
            else:
                assert c.lower_bound <= d + 1e-9
        if c.pair.size:
            assert c.clearance <= c.distance.min() + 1e-12


def test_link_lengths_documented(planar3):
    assert planar3.end_effector_position(np.zeros(3))[0] == pytest.approx(sum(PLANAR3_LINK_LENGTHS))
