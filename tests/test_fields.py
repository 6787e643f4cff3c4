"""Finite-difference checks of every potential gradient, and eq. 15 against pinocchio."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from apf3d.collision.distance import support_mask
from apf3d.planning import fields

RNG = np.random.default_rng(0)


def _fd(f, x, eps=1e-6):
    grad = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        dx = np.zeros_like(x)
        dx[i] = eps
        grad[i] = (f(x + dx) - f(x - dx)) / (2 * eps)
    return grad


@pytest.mark.parametrize("scale", [0.05, 0.2, 1.0, 3.0])
def test_attractive_force_is_minus_gradient(scale):
    error = RNG.normal(size=(5, 3)) * scale
    force, _ = fields.attractive(error, 2.0, 0.3)
    grad = _fd(lambda e: fields.attractive(e, 2.0, 0.3)[1], error)
    np.testing.assert_allclose(force, -grad, atol=1e-6)


def test_attractive_is_continuous_at_the_conic_switch():
    e_in = np.array([[0.3 - 1e-9, 0.0, 0.0]])
    e_out = np.array([[0.3 + 1e-9, 0.0, 0.0]])
    f_in, u_in = fields.attractive(e_in, 1.5, 0.3)
    f_out, u_out = fields.attractive(e_out, 1.5, 0.3)
    np.testing.assert_allclose(f_in, f_out, atol=1e-8)
    assert u_in == pytest.approx(u_out, abs=1e-8)
    # far away the force magnitude is constant: K_att d*
    f_far, _ = fields.attractive(np.array([[10.0, 0.0, 0.0]]), 1.5, 0.3)
    assert np.linalg.norm(f_far) == pytest.approx(1.5 * 0.3)


def test_repulsive_magnitude_is_minus_derivative():
    d = np.array([0.01, 0.03, 0.07, 0.099])
    mag, _ = fields.repulsive(d, 0.5, 0.1)
    grad = _fd(lambda x: fields.repulsive(x, 0.5, 0.1)[1], d)
    np.testing.assert_allclose(mag, -grad, rtol=1e-5)
    assert np.all(mag > 0)


def test_repulsion_vanishes_outside_influence():
    mag, u = fields.repulsive(np.array([0.1, 0.2, 5.0]), 1.0, 0.1)
    np.testing.assert_allclose(mag, 0.0)
    assert u == 0.0


def test_repulsion_closed_form():
    # U = 1/2 K (1/D - 1/Q)^2 at D = 0.05, Q = 0.1: 1/2 * 2 * (20 - 10)^2 = 100
    mag, u = fields.repulsive(np.array([0.05]), 2.0, 0.1)
    assert u == pytest.approx(100.0)
    assert mag[0] == pytest.approx(2.0 * 10.0 / 0.05**2)


def test_joint_limit_force_is_minus_gradient():
    lower, upper = np.array([-1.0, -2.0, 0.0]), np.array([1.0, 2.0, 3.0])
    q = np.array([-0.95, 1.97, 1.5])
    force, _ = fields.joint_limit(q, lower, upper, 0.1, 0.01)
    grad = _fd(lambda x: fields.joint_limit(x, lower, upper, 0.1, 0.01)[1], q)
    np.testing.assert_allclose(force, -grad, rtol=1e-5, atol=1e-9)
    assert force[0] > 0 and force[1] < 0 and force[2] == 0.0



def test_joint_moment_matches_frame_jacobians(panda):
    """eq. 15 with pinocchio's own point Jacobians (an independent computation)."""
    model = panda.model
    data = model.createData()
    q = pin.randomConfiguration(model)
    pin.computeJointJacobians(model, data, q)
    joints = np.array([2, 4, 7, 7])
    offsets = RNG.normal(size=(4, 3)) * 0.1
    forces = RNG.normal(size=(4, 3))
    expected = np.zeros(model.nv)
    points = []
    for j, off, f in zip(joints, offsets, forces, strict=True):
        placement = data.oMi[int(j)]
        p = placement.act(off)
        points.append(p)
        jac = pin.getJointJacobian(model, data, int(j), pin.LOCAL_WORLD_ALIGNED)
        jp = jac[:3] - pin.skew(p - placement.translation) @ jac[3:]
        expected += jp.T @ f
    got = fields.joint_moment(np.asarray(data.J), support_mask(model), np.array(points),
                              forces, joints)
    np.testing.assert_allclose(got, expected, atol=1e-10)


@pytest.mark.parametrize("goal_kind", ["joint", "position"])
def test_total_moment_is_minus_gradient_of_total_potential(panda, goal_kind):
    """The planner's M (attraction, repulsion incl. self, limits, joint attraction) is -dU/dq."""
    from apf3d.geometry.obstacle import Obstacle
    from apf3d.planning.apf import PlannerOptions, PotentialField
    from apf3d.problems.scene import Goal

    rng = np.random.default_rng(7)
    obstacles = [Obstacle(name=f"s{i}", type="sphere", position=p, radius=0.05)
                 for i, p in enumerate(rng.uniform([0.2, -0.4, 0.2], [0.6, 0.4, 0.8], (6, 3)))]
    if goal_kind == "joint":
        goal = Goal(q=panda.q0 + 0.6)
    else:
        goal = Goal(position=np.array([0.4, 0.3, 0.5]),
                    orientation_xyzw=np.array([1.0, 0.0, 0.0, 0.0]))
    opts = PlannerOptions(influence_distance=0.25, goal_repulsion_scaling=0.0,
                          goal_repulsion_distance=0.0, self_influence_distance=0.05,
                          self_repulsive_gain=1e-3, joint_limit_margin=0.3)
    field = PotentialField(panda, obstacles, goal, opts)
    checked = 0
    while checked < 3:
        q = np.clip(panda.q0 + rng.normal(size=7) * 0.3, panda.lower + 0.05, panda.upper - 0.05)
        state, _ = field.evaluate(q)
        if state.contacts.pair.size == 0 or state.contacts.distance.min() < 0.01:
            continue  # inside an obstacle the barrier is flat (D clamped): not differentiable
        checked += 1
        eps = 1e-6
        grad = np.zeros(7)
        for k in range(7):
            dq = np.zeros(7)
            dq[k] = eps
            grad[k] = (field.evaluate(q + dq)[0].potential
                       - field.evaluate(q - dq)[0].potential) / (2 * eps)
        np.testing.assert_allclose(state.moment, -grad, rtol=1e-4, atol=1e-6)
