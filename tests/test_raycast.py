"""Tests of apf3d.geometry.raycast: rendered depths against closed forms and surface distances."""

from __future__ import annotations

import numpy as np

from apf3d.geometry.raycast import render_depth
from apf3d.problems.sensors import depth_to_points

K = (100.0, 100.0, 32.0, 24.0)
EYE = np.eye(3)


def test_a_wall_reads_its_distance_everywhere() -> None:
    wall = ("box", EYE, np.array([0.0, 0.0, 2.0]), [5.0, 5.0, 0.01])
    depth = render_depth([wall], 64, 48, K, EYE, np.zeros(3))
    np.testing.assert_allclose(depth, 1.99, atol=1e-12)


def test_nearest_surface_wins_and_misses_read_zero() -> None:
    ball = ("sphere", EYE, np.array([0.0, 0.0, 1.0]), [0.2])
    can = ("cylinder", EYE, np.array([0.0, 0.0, 3.0]), [0.5, 0.4])
    depth = render_depth([can, ball], 64, 48, K, EYE, np.zeros(3))
    assert abs(depth[24, 32] - 0.8) < 1e-12  # the ball's front, before the can's cap at 2.8
    assert depth[0, 0] == 0.0


def test_back_projected_points_lie_on_the_surfaces() -> None:
    rot = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looks along world x
    centre = np.array([1.5, 0.1, 0.3])
    ball = ("sphere", EYE, centre, [0.25])
    depth = render_depth([ball], 64, 48, K, rot, np.zeros(3))
    pts = depth_to_points(depth, K, (np.zeros(3), _quat(rot)))
    assert len(pts) > 50
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), 0.25, atol=1e-9)


def _quat(rot: np.ndarray) -> np.ndarray:
    import pinocchio as pin

    q = pin.Quaternion(rot)
    return np.array([q.x, q.y, q.z, q.w])
