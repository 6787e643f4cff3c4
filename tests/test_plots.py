"""Tests of apf3d.viz.plots: every figure is written as a real PNG, quickly (coarse grids)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import SCENES

from apf3d import PlanStatus, load_scene, plan
from apf3d.exceptions import InvalidParameter
from apf3d.geometry.obstacle import Obstacle
from apf3d.problems.scene import Goal, Scene
from apf3d.viz import plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path, min_bytes: int = 5_000) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert len(data) > min_bytes, f"{path.name} is only {len(data)} bytes"


def two_circles(robot) -> Scene:
    """The planar arm behind two closely spaced circles: the plain APF gets stuck there."""
    circles = ((1.05, 0.6, 0.17), (1.3, 0.6, 0.28))
    obstacles = tuple(Obstacle(name=f"circle{k + 1}", type="cylinder",
                               position=np.array([x, y, 0.0]), radius=r, length=0.4)
                      for k, (x, y, r) in enumerate(circles))
    return Scene(name="two_circles", robot=robot, start=np.array([-1.5708, 1.5708, 0.0]),
                 goal=Goal(position=np.array([0.0, 2.0, 0.0])), obstacles=obstacles,
                 planner={"repulsive_gain": 2e-4, "influence_distance": 0.1})


@pytest.fixture(scope="module")
def fig8():
    scene = load_scene(SCENES / "paper_fig8.toml")
    return scene, plan(scene)


@pytest.fixture(scope="module")
def with_events(planar3):
    scene = two_circles(planar3)
    return scene, plan(scene)


def test_plot_result_writes_png(tmp_path):
    scene = load_scene(SCENES / "panda_table.toml")
    result = plan(scene)
    out = tmp_path / "result.png"
    plots.plot_result(result, scene, out)
    assert_png(out)


def test_plot_result_marks_escape_events(with_events, tmp_path):
    scene, result = with_events
    assert result.events, "this scene is a local minimum of the plain APF: escapes expected"
    rows = plots.event_rows(result)
    assert len(rows) == len(result.events)
    assert all(0 <= r < len(result.path) for r in rows)
    for row, event in zip(rows, result.events, strict=True):
        # each detection happened at a configuration of the path
        assert np.max(np.abs(result.path[row] - event.q)) < 1e-9
    fig = plots.plot_result(result, scene)
    ax = fig.axes[0]
    red = [line for line in ax.lines if line.get_color() == "red"]
    assert len(red) == len(result.events)
    assert sorted(int(line.get_xdata()[0]) for line in red) == sorted(rows)
    escapes = [name for name, _, _ in result.segments if name.startswith("escape:")]
    assert escapes and len(ax.patches) >= len(escapes)  # shaded escape segments
    assert "local minima" in fig.texts[0].get_text()
    out = tmp_path / "events.png"
    fig.savefig(out)
    assert_png(out)


def test_plot_planar_run_writes_png(fig8, with_events, tmp_path):
    for name, (scene, result) in {"fig8": fig8, "events": with_events}.items():
        out = tmp_path / f"{name}.png"
        plots.plot_planar_run(result, scene, out)
        assert_png(out)


def test_cspace_map_marks_start_free(fig8, tmp_path):
    scene, result = fig8
    cmap = plots.cspace_map(scene, resolution=31)
    assert cmap.grid.shape == (31, 31)
    assert cmap.cell(scene.start) == plots.FREE
    assert plots.OBSTACLE in cmap.grid  # the two circles show up
    assert 0.5 < cmap.free_fraction < 1.0
    np.testing.assert_array_equal(cmap.q_fixed, scene.start)
    # an obstacle cell really collides
    from apf3d.collision.validate import CollisionChecker

    q = scene.start.copy()

    checker = CollisionChecker(scene.robot, scene.obstacles)
    obstacle_cells = np.argwhere(cmap.grid == plots.OBSTACLE)
    i1, i0 = obstacle_cells[len(obstacle_cells) // 2]
    q[0], q[1] = cmap.values[0][i0], cmap.values[1][i1]
    assert checker.first_collision(q) is not None
    out = tmp_path / "cspace.png"
    fig = plots.plot_cspace_map(scene, resolution=31, result=result, out=out)
    assert_png(out)
    assert fig is not None


def test_cspace_map_other_joints_and_errors(tmp_path):
    scene = load_scene(SCENES / "panda_table.toml")
    result = plan(scene)
    out = tmp_path / "panda_cspace.png"
    plots.plot_cspace_map(scene, joints=(0, 3), resolution=12, out=out, result=result)
    assert_png(out, 2_000)
    with pytest.raises(InvalidParameter):
        plots.cspace_map(scene, joints=(1, 1))
    with pytest.raises(InvalidParameter):
        plots.cspace_map(scene, joints=(0, 9))
    with pytest.raises(InvalidParameter):
        plots.cspace_map(scene, resolution=1)


def test_potential_surfaces(fig8, tmp_path):
    scene, _ = fig8
    grid = plots.potential_grid(scene, resolution=25)
    assert grid.attractive.shape == grid.repulsive.shape == (25, 25)
    # the attraction is smallest next to the goal, the repulsion is zero far from the circles
    iy, ix = np.unravel_index(np.argmin(grid.attractive), grid.attractive.shape)
    assert abs(grid.x[ix] - 0.5) < 0.2 and abs(grid.y[iy] - 1.0) < 0.2
    assert grid.repulsive[0, 0] == 0.0 and grid.repulsive.max() > 0.0
    assert np.all(grid.total >= grid.attractive)
    out = tmp_path / "potentials.png"
    plots.plot_potential_surfaces(scene, out, resolution=25)
    assert_png(out, 20_000)


def test_potential_surfaces_of_a_3d_scene(tmp_path):
    scene = load_scene(SCENES / "panda_shelf.toml")  # boxes, joint goal
    grid = plots.potential_grid(scene, resolution=15, influence_distance=0.3)
    assert grid.repulsive.max() > 0.0
    out = tmp_path / "shelf.png"
    plots.plot_potential_surfaces(scene, out, grid=grid)
    assert_png(out)


def test_stuck_result_plots(planar3, tmp_path):
    scene = two_circles(planar3)
    plain = plan(scene, {"escapes": []})
    assert plain.status is PlanStatus.STUCK and not plain.events
    out = tmp_path / "stuck.png"
    plots.plot_cspace_map(scene, resolution=20, result=plain, out=out)
    assert_png(out, 2_000)
    empty = dataclasses.replace(plain, events=())
    assert plots.event_rows(empty) == []


def test_moving_obstacles_are_placed_at_t(planar3, tmp_path):
    circle = Obstacle(name="circle", type="cylinder", position=np.array([0.5, 1.0, 0.0]),
                      radius=0.15, length=0.4, velocity=np.array([0.5, 0.0, 0.0]))
    scene = Scene(name="moving", robot=planar3, start=np.array([-1.5708, 1.5708, 0.0]),
                  goal=Goal(position=np.array([0.0, 1.5, 0.0])), obstacles=(circle,))
    extent = (-0.5, 2.0, -1.0, 2.0)
    centres = []
    for t in (0.0, 1.0):
        g = plots.potential_grid(scene, resolution=51, extent=extent, t=t)
        inside = g.repulsive >= g.repulsive.max()  # the clipped-at-the-barrier disc
        iy, ix = np.nonzero(inside)
        centres.append((g.x[ix].mean(), g.y[iy].mean()))
    assert centres[1][0] - centres[0][0] == pytest.approx(0.5, abs=0.06)
    assert centres[1][1] == pytest.approx(centres[0][1], abs=0.06)
    a = plots.cspace_map(scene, resolution=20, t=0.0)
    b = plots.cspace_map(scene, resolution=20, t=1.0)
    assert not np.array_equal(a.grid, b.grid)
    out = tmp_path / "moving.png"
    plots.plot_potential_surfaces(scene, out, resolution=20, t=1.0)
    assert_png(out)
