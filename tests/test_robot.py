"""Robot loading: example-robot-data names, URDF files, user pinocchio models."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from apf3d import FrameNotFound, InvalidParameter, Robot, RobotNotFound
from apf3d.robots.robot import EXAMPLE_ROBOTS, find_example_robot_data


def test_panda_is_reduced_to_seven_joints(panda):
    assert panda.nq == 7
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert panda.end_effector == "panda_hand_tcp"
    np.testing.assert_allclose(panda.q0, [0, -0.785398, 0, -2.35619, 0, 1.5707, 0.785398])
    assert len(panda.self_pairs) > 0
    assert all(type(s).__name__ in ("Convex", "Box") for s in panda.distance_shapes)


def test_panda_finger_value_is_settable():
    wide = Robot.from_example("panda", locked_joints={"panda_finger_joint1": 0.065,
                                                      "panda_finger_joint2": 0.065})
    narrow = Robot.from_example("panda")
    data_w, data_n = wide.model.createData(), narrow.model.createData()
    gw, gn = pin.GeometryData(wide.collision_model), pin.GeometryData(narrow.collision_model)
    pin.updateGeometryPlacements(wide.model, data_w, wide.collision_model, gw, wide.q0)
    pin.updateGeometryPlacements(narrow.model, data_n, narrow.collision_model, gn, narrow.q0)
    k = [g.name for g in wide.collision_model.geometryObjects].index("panda_leftfinger_0")
    offset = np.linalg.norm(gw.oMg[k].translation - gn.oMg[k].translation)
    assert offset == pytest.approx(0.025, abs=1e-6)


def test_ur5(ur5):
    assert ur5.nq == 6 and ur5.end_effector == "tool0"
    assert ur5.check_configuration(ur5.q0).shape == (6,)


def test_unknown_robot_lists_names():
    valid = ", ".join(EXAMPLE_ROBOTS)
    with pytest.raises(RobotNotFound, match=f"unknown robot .pandas.; valid names: {valid}"):
        Robot.from_example("pandas")


def test_from_urdf_and_frame_errors():
    share = find_example_robot_data()
    urdf = share / "example-robot-data/robots/ur_description/urdf/ur5_robot.urdf"
    robot = Robot.from_urdf(urdf, package_dirs=[share], end_effector="tool0")
    assert robot.nq == 6
    with pytest.raises(FrameNotFound, match="end-effector frame 'tool9'"):
        Robot.from_urdf(urdf, package_dirs=[share], end_effector="tool9")
    with pytest.raises(FrameNotFound, match="locked joint 'nope'"):
        Robot.from_urdf(urdf, package_dirs=[share], locked_joints={"nope": 0.0})
    with pytest.raises(InvalidParameter, match="URDF file not found"):
        Robot.from_urdf(share / "missing.urdf")


def test_from_pinocchio_copies_the_users_model(ur5):
    model = pin.Model(ur5.model)
    col = pin.GeometryModel(ur5.collision_model)
    n_frames = len(model.frames)
    robot = Robot.from_pinocchio(model, col, end_effector="tool0",
                                 locked_joints={"wrist_3_joint": 0.3})
    assert robot.nq == 5
    assert model.nq == 6 and len(model.frames) == n_frames  # untouched


def test_check_configuration_errors(panda):
    with pytest.raises(InvalidParameter, match=r"shape \(7,\).*got shape \(6,\)"):
        panda.check_configuration(np.zeros(6))
    with pytest.raises(InvalidParameter, match="non-finite"):
        panda.check_configuration(np.full(7, np.nan))
    with pytest.raises(InvalidParameter, match="panda_joint4 = 0.5 is outside its limits"):
        panda.check_configuration(np.array([0, 0, 0, 0.5, 0, 1, 0]))


def test_paper_control_points(planar3):
    names = [c.name for c in planar3.control_points]
    assert names == ["joint1", "mid:joint1", "joint2", "mid:joint2", "joint3", "mid:joint3",
                     "ee"]
