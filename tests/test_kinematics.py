"""The compiled kinematics equal pinocchio's computeJointJacobians, for every model kind."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from apf3d.geometry.kinematics import Kinematics


def _pinocchio(model: pin.Model, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    return np.array([p.homogeneous for p in data.oMi.tolist()]), np.array(data.J)


def _assert_matches(model: pin.Model, seed: int = 0, n: int = 100) -> Kinematics:
    kin = Kinematics(model)
    np.random.seed(seed)  # pin.randomConfiguration draws from numpy's global generator
    for _ in range(n):
        q = pin.randomConfiguration(model)
        kin.update(q)
        poses, jac = _pinocchio(model, q)
        np.testing.assert_allclose(kin.poses, poses, rtol=0, atol=1e-12)
        np.testing.assert_allclose(kin.jacobian, jac, rtol=0, atol=1e-12)
    return kin


@pytest.mark.parametrize("name", ["panda", "ur5", "planar3"])
def test_example_robots_are_compiled_and_match_pinocchio(request, name):
    robot = request.getfixturevalue(name)
    assert _assert_matches(robot.model).compiled


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _branching_model() -> pin.Model:
    """Revolute, unaligned revolute, prismatic and unaligned prismatic joints on two branches,
    joints out of the order of their q indices' parents."""
    model = pin.Model()
    rng = np.random.default_rng(5)

    def placement():
        quat = pin.Quaternion(rng.normal(size=4)).normalized()
        return pin.SE3(quat.matrix(), rng.normal(size=3) * 0.3)

    a = model.addJoint(0, pin.JointModelRY(), placement(), "a")
    b = model.addJoint(a, pin.JointModelRevoluteUnaligned(_unit([1.0, 2.0, -0.5])),
                       placement(), "b")
    c = model.addJoint(a, pin.JointModelPZ(), placement(), "c")
    model.addJoint(b, pin.JointModelPrismaticUnaligned(_unit([0.3, -1.0, 0.2])),
                   placement(), "d")
    model.addJoint(c, pin.JointModelRX(), placement(), "e")
    model.lowerPositionLimit[:] = -2.0
    model.upperPositionLimit[:] = 2.0
    return model


def test_every_supported_joint_kind_on_a_tree_matches_pinocchio():
    assert _assert_matches(_branching_model(), seed=2).compiled


def test_other_joints_fall_back_to_pinocchio_with_the_same_numbers():
    model = _branching_model()
    model.addJoint(3, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    model.addJoint(0, pin.JointModelRUBZ(), pin.SE3.Identity(), "wheel")
    model.lowerPositionLimit[:] = -2.0
    model.upperPositionLimit[:] = 2.0
    kin = _assert_matches(model, seed=3, n=20)
    assert not kin.compiled


def test_an_axis_pinocchio_would_not_normalise_goes_to_pinocchio():
    model = pin.Model()
    model.addJoint(0, pin.JointModelRevoluteUnaligned(np.array([1.0, 2.0, -0.5])),
                   pin.SE3.Identity(), "b")
    kin = Kinematics(model)
    assert not kin.compiled
    kin.update(np.array([0.5]))
    np.testing.assert_array_equal(kin.poses, _pinocchio(model, np.array([0.5]))[0])


def test_update_writes_in_place():
    model = _branching_model()
    kin = Kinematics(model)
    poses, jac = kin.poses, kin.jacobian
    kin.update(np.full(model.nq, 0.3))
    assert kin.poses is poses and kin.jacobian is jac
    expected = _pinocchio(model, np.full(model.nq, 0.3))
    np.testing.assert_allclose(poses, expected[0], atol=1e-12)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_displacement_bounds_hold(name: str) -> None:
    """No point of a body's bounding sphere moves more than ``B[:, g] @ |dq|`` (seeded)."""
    from apf3d.geometry.kinematics import displacement_bounds
    from apf3d.robots.robot import Robot

    robot = Robot.from_example(name)
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(0)
    parents = np.array([o.parentJoint for o in robot.collision_model.geometryObjects])
    centres = rng.normal(0.0, 0.05, (len(parents), 3))
    radii = rng.uniform(0.0, 0.1, len(parents))
    bounds = displacement_bounds(model, parents, centres, radii)
    assert bounds is not None and bounds.shape == (model.nq, len(parents))
    tight = 0.0
    for _ in range(200):
        q = rng.uniform(robot.lower, robot.upper)
        dq = rng.normal(0.0, 0.3, model.nq)
        moved = []
        for qq in (q, q + dq):
            pin.forwardKinematics(model, data, qq)
            moved.append([data.oMi[int(j)].copy() for j in parents])
        for g in range(len(parents)):
            u = rng.normal(size=3)
            point = centres[g] + radii[g] * u / np.linalg.norm(u)
            step = np.linalg.norm(moved[1][g].act(point) - moved[0][g].act(point))
            bound = float(bounds[:, g] @ np.abs(dq))
            assert step <= bound + 1e-12
            if bound > 0:
                tight = max(tight, step / bound)
    assert tight > 0.3  # a bound, not a wild overestimate
