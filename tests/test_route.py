"""The ``route`` escape: the clearance grid, the wavefront and its route, and the strategy."""

from __future__ import annotations

import coal
import numpy as np
import pytest

import apf3d
from apf3d.geometry.obstacle import Obstacle
from apf3d.options import ESCAPE_STRATEGIES, PlannerOptions
from apf3d.planning.escape import Route, make_strategies
from apf3d.planning.potential import PotentialField
from apf3d.planning.route import BLOCK, END_FREE, ClearanceGrid, arc_lengths, clearance_at, point_at
from apf3d.problems.scene import Goal, Scene

QUAT = np.array([0.2, -0.3, 0.4, 0.8]) / np.linalg.norm([0.2, -0.3, 0.4, 0.8])
SHAPES = [
    Obstacle(name="ball", type="sphere", position=np.array([0.5, 0.1, 0.3]), radius=0.07),
    Obstacle(name="box", type="box", position=np.array([0.4, -0.2, 0.5]), quaternion_xyzw=QUAT,
             half_extents=np.array([0.1, 0.03, 0.05])),
    Obstacle(name="can", type="cylinder", position=np.array([0.2, 0.3, 0.2]),
             quaternion_xyzw=QUAT, radius=0.04, length=0.2),
    Obstacle(name="rod", type="capsule", position=np.array([0.6, 0.4, 0.6]),
             quaternion_xyzw=QUAT, radius=0.02, length=0.3),
]


def coal_distance(obs: Obstacle, p: np.ndarray) -> float:
    pose = obs.placement
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    here = coal.Transform3s()
    here.setTranslation(p)
    return coal.distance(coal.Sphere(1e-12), here, obs.geometry(),
                         coal.Transform3s(pose.rotation, pose.translation), req, res)


@pytest.mark.parametrize("obs", SHAPES, ids=[o.type for o in SHAPES])
def test_clearance_matches_coal_outside_the_shapes(obs: Obstacle) -> None:
    rng = np.random.default_rng(0)
    pts = obs.position + rng.uniform(-0.3, 0.3, (60, 3))
    got = clearance_at([obs], pts)
    for p, d in zip(pts, got, strict=True):
        if d > 1e-3:  # outside: the exact distance
            assert d == pytest.approx(coal_distance(obs, p), abs=1e-9)
        else:  # coal reports touching or penetration as <= 0 too
            assert coal_distance(obs, p) <= 1e-3 + 1e-9
    assert clearance_at([], pts).tolist() == [np.inf] * len(pts)


def test_clearance_of_a_point_cloud() -> None:
    cloud = Obstacle.point_cloud(np.array([[0.5, 0.0, 0.3], [0.5, 0.02, 0.3]]), point_radius=0.01)
    d = clearance_at([cloud], np.array([[0.5, 0.0, 0.5]]))
    assert d[0] == pytest.approx(0.2 - 0.01)


def wall_scene() -> list[Obstacle]:
    """A wall between x = 0.4 and x = 0.44, z = -0.5 .. 0.5, wider than the grid."""
    return [Obstacle(name="wall", type="box", position=np.array([0.42, 0.0, 0.0]),
                     half_extents=np.array([0.02, 0.6, 0.5]))]


def test_the_route_goes_over_the_wall_and_keeps_its_clearance() -> None:
    obstacles = wall_scene()
    a, b = np.array([0.2, 0.0, 0.3]), np.array([0.65, 0.0, 0.3])
    grid = ClearanceGrid.around(obstacles, np.array([a, b]))
    cost = grid.cost_to_go(b)
    route = grid.route(cost, a)
    assert route is not None
    assert np.linalg.norm(route[0] - a) <= grid.voxel
    assert np.linalg.norm(route[-1] - b) <= grid.voxel
    assert route[:, 2].max() >= 0.5 + BLOCK - 1e-9  # over the wall's top
    mid = [p for p in route if min(np.linalg.norm(p - a), np.linalg.norm(p - b)) > END_FREE]
    assert min(clearance_at(obstacles, np.array(mid))) >= BLOCK
    steps = np.linalg.norm(np.diff(route, axis=0), axis=1)
    assert steps.max() <= np.sqrt(3) * grid.voxel + 1e-12  # neighbouring voxels
    again = ClearanceGrid.around(obstacles, np.array([a, b]))
    assert np.array_equal(again.route(again.cost_to_go(b), a), route)  # deterministic


def test_no_route_through_a_closed_box() -> None:
    shell = [Obstacle(name=f"w{k}", type="box", position=np.array(p),
                      half_extents=np.array(h))
             for k, (p, h) in enumerate([
                 ((0.5, 0, -0.25), (0.3, 0.3, 0.05)), ((0.5, 0, 0.25), (0.3, 0.3, 0.05)),
                 ((0.25, 0, 0), (0.05, 0.3, 0.3)), ((0.75, 0, 0), (0.05, 0.3, 0.3)),
                 ((0.5, -0.25, 0), (0.3, 0.05, 0.3)), ((0.5, 0.25, 0), (0.3, 0.05, 0.3))])]
    inside, outside = np.array([0.5, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
    grid = ClearanceGrid.around(shell, np.array([inside, outside]))
    assert grid.route(grid.cost_to_go(inside), outside) is None


def test_arc_lengths_and_points_along_them() -> None:
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]])
    s = arc_lengths(pts)
    assert s.tolist() == [0.0, 1.0, 3.0]
    assert point_at(pts, s, 0.5).tolist() == [0.5, 0.0, 0.0]
    assert point_at(pts, s, 2.0).tolist() == [1.0, 1.0, 0.0]
    assert point_at(pts, s, 9.0).tolist() == [1.0, 2.0, 0.0]


def test_route_is_the_first_escape_and_a_known_strategy() -> None:
    assert ESCAPE_STRATEGIES[0] == "route"
    assert PlannerOptions().escapes[0] == "route"
    assert isinstance(make_strategies(["route"])[0], Route)


def test_route_escape_leads_the_hand_over_a_wall() -> None:
    """The Panda's hand behind a wall: the plain APF stops in front of it; one route escape
    leads the hand over the wall's top to the other side."""
    robot = apf3d.Robot.from_example("panda")
    wall = Obstacle(name="wall", type="box", position=np.array([0.42, 0.0, 0.25]),
                    half_extents=np.array([0.01, 0.3, 0.25]))
    scene = Scene(name="wall", robot=robot,
                  start=np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
                  goal=Goal(position=np.array([0.62, 0.0, 0.3])), obstacles=(wall,))
    field = PotentialField(robot, scene.obstacles, scene.goal, PlannerOptions())
    assert Route().blocked(field, scene.start)

    def hands(result: apf3d.PlanResult) -> np.ndarray:
        return np.array([robot.end_effector_position(q) for q in result.path])

    plain = apf3d.plan(scene, {"escapes": []})
    assert not plain.success and hands(plain)[:, 0].max() < 0.41
    routed = apf3d.plan(scene, {"escapes": ["route"], "max_escapes": 1})
    assert [(e.strategy, e.succeeded) for e in routed.events] == [("route", True)]
    first, last = next((a, b) for name, a, b in routed.segments if name == "escape:route")
    h = hands(routed)[first:last + 1]
    assert h[:, 2].max() > 0.5 and h[-1, 0] > 0.55  # over the top, then down behind the wall
    assert routed.validation.valid  # the path, reached or not, never collides
    again = apf3d.plan(scene, {"escapes": ["route"], "max_escapes": 1})
    assert np.array_equal(again.path, routed.path)


def test_route_start_follows_the_route_before_any_descent() -> None:
    """With ``route_start`` and the hand's straight line blocked, the first event is the route
    from the start (kind ``start``), before any local minimum."""
    robot = apf3d.Robot.from_example("panda")
    wall = Obstacle(name="wall", type="box", position=np.array([0.42, 0.0, 0.25]),
                    half_extents=np.array([0.01, 0.3, 0.25]))
    scene = Scene(name="wall", robot=robot,
                  start=np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
                  goal=Goal(position=np.array([0.62, 0.0, 0.3])), obstacles=(wall,))
    result = apf3d.plan(scene, {"escapes": ["route"], "route_start": True, "max_escapes": 1})
    first = result.events[0]
    assert (first.kind, first.strategy, first.succeeded) == ("start", "route", True)
    assert np.array_equal(first.q, scene.start)
    assert ("escape:route", 0) in [(name, a) for name, a, _ in result.segments]
