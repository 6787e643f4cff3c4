"""Every example-robot-data arm by name, the on-disk hull cache, and the arms' shipped scenes."""

from __future__ import annotations

import shutil
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

import apf3d
from apf3d import FrameNotFound, Robot
from apf3d.geometry import hullcache, meshes
from apf3d.robots.robot import example_urdf, find_example_robot_data
from apf3d.tools import stress

ROOT = Path(__file__).resolve().parents[1]

#: name -> (DoF, end-effector frame, self-collision pairs source)
ARMS = {
    "ur3": (6, "tool0", "computed"),
    "ur10": (6, "tool0", "computed"),
    "xarm7": (7, "link_eef", "srdf"),
    "z1": (6, "gripperStator", "computed"),
    "kinova": (6, "j2s6s200_end_effector", "computed"),
    "so100": (5, "gripper", "computed"),
    "so101": (5, "gripper_frame_link", "computed"),
    "baxter": (7, "right_gripper", "srdf"),
    "tiago": (7, "arm_tool_link", "computed"),
}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty hull cache, and a counter of the hulls computed."""
    monkeypatch.setenv(hullcache.CACHE_ENV, str(tmp_path / "cache"))
    calls = []
    original = meshes.convex_hull

    def counting(shape):
        calls.append(1)
        return original(shape)

    monkeypatch.setattr(meshes, "convex_hull", counting)
    return tmp_path / "cache", calls


@pytest.mark.parametrize("name", list(ARMS))
def test_arm_loads_with_its_dof_frame_and_pairs(name):
    robot = Robot.from_example(name)
    dof, ee, source = ARMS[name]
    assert (robot.nq, robot.end_effector, robot.self_pairs_source) == (dof, ee, source)
    assert robot.check_configuration(robot.q0).shape == (dof,)
    assert np.all(np.isfinite(robot.end_effector_position(robot.q0)))
    assert len(robot.distance_shapes) == len(robot.collision_model.geometryObjects) > 0
    assert robot.self_pairs and all(a < b for a, b in robot.self_pairs)


def test_reduced_models_lock_everything_but_the_arm():
    baxter = Robot.from_example("baxter")
    assert baxter.joint_names == ("right_s0", "right_s1", "right_e0", "right_e1", "right_w0",
                                  "right_w1", "right_w2")
    tiago = Robot.from_example("tiago")
    assert tiago.joint_names == tuple(f"arm_{k}_joint" for k in range(1, 8))


def test_continuous_joints_are_planned_as_revolute_within_their_urdf_limits():
    kinova = Robot.from_example("kinova")
    j = kinova.joint_names.index("j2s6s200_joint_1")
    assert (kinova.lower[j], kinova.upper[j]) == pytest.approx((-2 * np.pi, 2 * np.pi))


def test_unknown_planned_joint_names_the_joints():
    urdf = example_urdf("so100")
    with pytest.raises(FrameNotFound, match="planned joint 'elbow'.*elbow_flex"):
        Robot.from_urdf(urdf, package_dirs=[find_example_robot_data()], planned_joints=["elbow"])


def test_visual_meshes_are_read_on_first_use():
    robot = Robot.from_example("so100")
    assert callable(robot.visual_source)
    assert robot.visual_model.ngeoms > 0 and robot.visual_model is robot.visual_model
    assert not callable(robot.visual_source)


def test_hulls_come_from_the_cache_the_second_time(cache):
    folder, calls = cache
    first = Robot.from_example("xarm7")
    assert len(calls) == 8 and len(list((folder / "hulls").glob("*.npz"))) == 8
    second = Robot.from_example("xarm7")
    assert len(calls) == 8  # no hull computed
    for a, b in zip(first.distance_shapes, second.distance_shapes, strict=True):
        assert np.array_equal(np.asarray(a.points()), np.asarray(b.points()))
        assert a.num_polygons == b.num_polygons
        assert all(list(a.neighbors(v)) == list(b.neighbors(v)) for v in range(a.num_points))


def test_a_corrupt_cache_entry_is_rebuilt(cache):
    folder, calls = cache
    Robot.from_example("xarm7")
    entries = sorted((folder / "hulls").glob("*.npz"))
    entries[0].write_bytes(b"not an npz file")
    with np.load(entries[1]) as data:  # right format, tampered points: the checksum fails
        arrays = dict(data)
    arrays["points"] = arrays["points"] * 2.0
    np.savez(entries[1], **arrays)
    calls.clear()
    Robot.from_example("xarm7")
    assert len(calls) == 2
    calls.clear()
    Robot.from_example("xarm7")  # rewritten: valid again
    assert not calls


def test_a_stale_entry_is_rebuilt_when_the_mesh_changes(cache, tmp_path):
    _, calls = cache
    source = find_example_robot_data() / "example-robot-data" / "robots"
    mesh = tmp_path / "link.stl"
    shutil.copy(source / "panda_description/meshes/collision/link1.stl", mesh)
    loader = coal.MeshLoader()
    hull_a = hullcache.cached_hull(loader.load(str(mesh), np.ones(3)), mesh, np.ones(3))
    hullcache.cached_hull(loader.load(str(mesh), np.ones(3)), mesh, np.ones(3))
    assert len(calls) == 1
    shutil.copy(source / "panda_description/meshes/collision/link4.stl", mesh)
    hull_b = hullcache.cached_hull(coal.MeshLoader().load(str(mesh), np.ones(3)), mesh,
                                   np.ones(3))
    assert len(calls) == 2
    assert not np.array_equal(np.asarray(hull_a.points()), np.asarray(hull_b.points()))
    hullcache.cached_hull(coal.MeshLoader().load(str(mesh), 2 * np.ones(3)), mesh, 2 * np.ones(3))
    assert len(calls) == 3  # the scale is part of the key


def test_collision_meshes_are_read_on_first_use_by_validation(cache, monkeypatch):
    Robot.from_example("so101")  # fills the cache
    loads = []
    original = pin.buildGeomFromUrdf

    def counting(*args, **kwargs):
        loads.append(args[2])
        return original(*args, **kwargs)

    monkeypatch.setattr(pin, "buildGeomFromUrdf", counting)
    robot = Robot.from_example("so101")
    assert pin.GeometryType.COLLISION not in loads  # the planner's hulls come from the cache
    assert all(isinstance(g.geometry, coal.ConvexBase) or not g.meshPath.endswith(".stl")
               for g in robot.geometry_model.geometryObjects)
    exact = robot.collision_model
    assert loads.count(pin.GeometryType.COLLISION) == 1 and robot.collision_model is exact
    assert all(isinstance(g.geometry, coal.BVHModelBase)
               for g in exact.geometryObjects if g.meshPath.endswith(".stl"))
    names = [(g.name, g.parentJoint, g.meshPath, tuple(g.meshScale))
             for g in exact.geometryObjects]
    assert names == [(g.name, g.parentJoint, g.meshPath, tuple(g.meshScale))
                     for g in robot.geometry_model.geometryObjects]


@pytest.mark.parametrize("name", ["kinova", "so101", "tiago"])
def test_lazy_and_eager_loads_give_the_same_hulls(name, cache):
    """The planner's hulls from the cache are those of the exact meshes (a cold cache computes
    them from the meshes the validation reads)."""
    cold = Robot.from_example(name)
    warm = Robot.from_example(name)
    assert cold.self_pairs == warm.self_pairs
    for a, b, g in zip(cold.distance_shapes, warm.distance_shapes,
                       warm.collision_model.geometryObjects, strict=True):
        if isinstance(g.geometry, coal.BVHModelBase):
            assert np.array_equal(np.asarray(a.points()), np.asarray(b.points()))
            assert np.array_equal(np.asarray(meshes.convex_hull(g.geometry).points()),
                                  np.asarray(b.points()))


def _link_pairs(robot, pairs):
    return {frozenset((robot.link_names[a], robot.link_names[b])) for a, b in pairs}


def test_computed_pairs_are_judged_on_the_exact_meshes():
    """The UR10's base and upper-arm hulls overlap in ~16 % of the samples, its meshes never:
    "never in collision" on the meshes, so not a pair at all."""
    ur10 = Robot.from_example("ur10")
    assert frozenset(("base_link", "upper_arm_link")) not in _link_pairs(ur10, ur10.self_pairs)
    assert frozenset(("shoulder_link", "forearm_link")) in _link_pairs(ur10, ur10.self_pairs)


def test_hull_artefact_pairs_are_validated_but_not_repelled():
    """The UR3's base and upper arm meshes do collide (at a shoulder angle near pi) but in a
    sixteenth of the samples where their hulls do: the planner ignores the pair, validation
    checks it on the meshes."""
    from apf3d.collision.validate import CollisionChecker

    ur3 = Robot.from_example("ur3")
    pair = frozenset(("base_link", "upper_arm_link"))
    assert pair in _link_pairs(ur3, ur3.self_pairs)
    assert pair not in _link_pairs(ur3, ur3.planner_pairs)
    assert set(ur3.planner_pairs) < set(ur3.self_pairs)
    checked = {(p.first, p.second) for p in CollisionChecker(ur3, []).geom_model.collisionPairs}
    assert checked == set(ur3.self_pairs)
    assert Robot.from_example("ur5").planner_pairs == Robot.from_example("ur5").self_pairs


def test_an_unwritable_cache_is_skipped(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    monkeypatch.setenv(hullcache.CACHE_ENV, str(blocker))
    assert Robot.from_example("so100").nq == 5


def test_stress_workspace_scales_with_the_arm():
    small = stress.workspace(Robot.from_example("so100"))
    large = stress.workspace(Robot.from_example("ur10"))
    assert 0 < small.r_min < small.r_max < large.r_max
    assert small.size_max / small.r_max == pytest.approx(large.size_max / large.r_max)


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ARMS))
def test_shipped_scene_plans_and_validates(name):
    scene = apf3d.load_scene(ROOT / "scenes" / f"{name}_clutter.toml")
    assert scene.robot.name == name
    result = apf3d.plan(scene)
    assert result.success and result.validation is not None and result.validation.valid
    assert np.array_equal(result.path[0], scene.start)
    assert np.max(np.abs(result.path[-1] - scene.goal.q)) <= 0.01 + 1e-12
