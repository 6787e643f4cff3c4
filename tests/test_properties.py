"""Property-based robustness tests: malformed and adversarial scene files and API arguments.

The contract under test (README, "Scenes" and "Command line"):

* the library raises only its own errors (:class:`apf3d.exceptions.Apf3dError` subclasses), and
  a :class:`~apf3d.exceptions.SceneError` names the file and the key;
* nothing hangs: every example runs under a hypothesis deadline and a hard per-example alarm;
* ``apf3d plan FILE`` on invalid input exits 2 with exactly one line on stderr, no traceback.

Known library bugs are pinned by ``xfail(strict=True)`` tests (they start failing, i.e. XPASS,
once the bug is fixed). So that the properties stay green meanwhile, the generated inputs may
skip exactly those inputs with an ``assume`` naming the xfail test: remove the filter together
with the marker when the bug is fixed. The bugs fixed so far keep their tests as regression
tests at the end of this file (no generated input is filtered any more).

Hypothesis runs derandomized without an example database (no files in the repository, the same
examples on every run); the whole file runs in well under a minute.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import json
import math
import os
import re
import signal
import struct
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, example, given, settings
from hypothesis import strategies as st

import apf3d
from apf3d import PlannerOptions, plan, validate_path
from apf3d.cli import main
from apf3d.exceptions import (
    Apf3dError,
    EndpointInCollision,
    GoalInCollision,
    InvalidParameter,
    SceneError,
    StartInCollision,
)
from apf3d.geometry.obstacle import Obstacle
from apf3d.problems.loading import load_scene, scene_from_dict
from apf3d.problems.scene import Goal, Scene
from apf3d.robots.robot import EXAMPLE_ROBOTS
from apf3d.tools.stress import to_toml

ROOT = Path(__file__).resolve().parent.parent
PER_EXAMPLE_S = 20.0  # hard alarm: a hang fails the example instead of blocking the suite


# APF3D_HYPOTHESIS_RANDOM=1 turns derandomize off, so that ``--hypothesis-seed N`` picks the
# examples (to check that the properties hold beyond the fixed examples of one hypothesis version)
RANDOM = bool(os.environ.get("APF3D_HYPOTHESIS_RANDOM"))


def _settings(n: int, deadline_s: float = 10.0) -> settings:
    return settings(max_examples=n, deadline=timedelta(seconds=deadline_s), derandomize=not RANDOM,
                    database=None, print_blob=False,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                           HealthCheck.data_too_large])


class Hang(Exception):
    """Raised by :func:`time_limit` when the block runs too long."""


@contextlib.contextmanager
def time_limit(seconds: float) -> Iterator[None]:
    """Fail a block that runs longer than ``seconds`` (SIGALRM: main thread, Python code)."""
    def alarm(signum: int, frame: Any) -> None:
        raise Hang(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ------------------------------------------------------------------------------ base scenes
PLANAR_START = [-1.5708, 1.5708, 0.0]
PLANAR_GOAL = [0.5, 0.5, 0.5]
PANDA_START = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
PANDA_GOAL = [0.9, 0.3, 0.2, -1.8, 0.0, 2.0, 0.785]

CUBE_OBJ = "".join(f"v {x} {y} {z}\n" for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)) + (
    "f 1 3 4\nf 1 4 2\nf 5 6 8\nf 5 8 7\nf 1 2 6\nf 1 6 5\n"
    "f 3 7 8\nf 3 8 4\nf 1 5 7\nf 1 7 3\nf 2 4 8\nf 2 8 6\n")


def planar_scene() -> dict[str, Any]:
    """Every obstacle type around the planar arm, a joint goal, a planner table."""
    return {
        "name": "planar",
        "robot": "planar3",
        "start": list(PLANAR_START),
        "goal": {"q": list(PLANAR_GOAL)},
        "obstacles": [
            {"name": "ball", "type": "sphere", "position": [2.0, 2.0, 0.0], "radius": 0.15},
            {"name": "crate", "type": "box", "position": [-2.0, 1.5, 0.0],
             "half_extents": [0.1, 0.2, 0.1]},
            {"name": "post", "type": "cylinder", "position": [1.5, -1.8, 0.0], "radius": 0.1,
             "length": 0.4},
            {"name": "bar", "type": "capsule", "position": [-1.5, -1.5, 0.0], "radius": 0.05,
             "length": 0.3, "quaternion_xyzw": [0.0, 0.7071068, 0.0, 0.7071068]},
            {"name": "cube", "type": "mesh", "file": "meshes/cube.obj",
             "position": [0.0, -2.2, 0.0], "scale": [0.1, 0.1, 0.1]},
        ],
        "planner": {"repulsive_gain": 0.0005, "max_iterations": 500},
    }


def planar_position_scene() -> dict[str, Any]:
    """A position goal with orientation, moving obstacles (velocity and waypoints)."""
    return {
        "name": "planar_pos",
        "robot": {"name": "planar3"},
        "start": list(PLANAR_START),
        "goal": {"position": [1.0, 1.2, 0.0], "orientation_xyzw": [0.0, 0.0, 0.3826834, 0.9238795]},
        "obstacles": [
            {"name": "drifter", "type": "sphere", "position": [-2.0, 2.0, 0.0], "radius": 0.1,
             "velocity": [0.0, 0.1, 0.0]},
            {"name": "shuttle", "type": "box", "half_extents": [0.1, 0.1, 0.1],
             "waypoints": [[0.0, 2.2, -2.0, 0.0], [5.0, 2.2, -1.5, 0.0]]},
            {"name": "spinner", "type": "capsule", "position": [-2.2, -1.0, 0.0], "radius": 0.05,
             "length": 0.3, "angular_velocity": [0.0, 0.0, 1.0]},
        ],
    }


def panda_scene() -> dict[str, Any]:
    return {
        "name": "panda",
        "robot": {"name": "panda", "locked_joints": {"panda_finger_joint1": 0.02}},
        "start": list(PANDA_START),
        "goal": {"q": list(PANDA_GOAL)},
        "obstacles": [
            {"name": "table", "type": "box", "position": [0.6, 0.0, 0.1],
             "half_extents": [0.3, 0.6, 0.1]},
            {"name": "ball", "type": "sphere", "position": [0.45, 0.25, 0.32], "radius": 0.08},
        ],
        "description": "panda base",
    }


BASES = {"planar": planar_scene, "planar_pos": planar_position_scene, "panda": panda_scene}


@pytest.fixture(scope="module", autouse=True)
def _compiled_kernels() -> None:
    """Compile (fresh clone) or load the planner's numba kernels before the first example: the
    first plan of a cold cache takes 15-45 s, past the examples' deadline and alarm."""
    from apf3d.planning.potential import warm_up

    warm_up()
    for make in BASES.values():
        data = make()
        data["obstacles"] = [o for o in data["obstacles"] if o["type"] != "mesh"]
        plan(scene_from_dict(data), {"max_iterations": 15})


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the base scenes' mesh and a few files that are not scenes or meshes."""
    root = tmp_path_factory.mktemp("props")
    (root / "meshes").mkdir()
    (root / "meshes" / "cube.obj").write_text(CUBE_OBJ)
    (root / "junk.bin").write_bytes(np.random.default_rng(1).bytes(700))
    (root / "text.stl").write_text("not a mesh at all\n")
    (root / "empty.obj").write_text("")
    (root / "folder.stl").mkdir()
    for name, make in BASES.items():  # the unmodified bases are valid (the tests rely on it)
        path = root / f"{name}.toml"
        path.write_text(to_toml(make()))
        load_scene(path)
    return root


_counter = iter(range(10**9))


def write_scene(directory: Path, data: dict[str, Any] | str | bytes) -> Path:
    path = directory / f"case_{next(_counter)}.toml"
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data if isinstance(data, str) else to_toml(data))
    return path


# ------------------------------------------------------------------------------ strategies
SPECIAL_FLOATS = [0.0, -0.0, -1.0, 1e-300, -1e-300, 1e300, -1e300, math.nan, math.inf, -math.inf,
                  1e16, 2.0**53 + 1, 5e-324]
SPECIAL_SCALARS = [0, -1, 1, 2**63 - 1, -(2**63), True, False, "", "x", "0.1", "nan", "panda",
                   "planar3", "ur5", "kuka", "sphere", "mesh", "meshes/cube.obj", "junk.bin",
                   "text.stl", "empty.obj", "folder.stl", "missing.stl", "/", "../", "\u00e9\u4e2d",
                   "virtual_target"]
_text = st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=8)
scalars = st.one_of(
    st.sampled_from(SPECIAL_FLOATS),
    st.sampled_from(SPECIAL_SCALARS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**63), 2**63 - 1),
    _text,
)
vectors = st.lists(st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(-5, 5)), max_size=8)
values = st.one_of(
    scalars,
    vectors,
    st.lists(st.lists(st.floats(-5, 5), min_size=4, max_size=4), max_size=3),  # waypoint-like
    st.recursive(scalars, lambda ch: st.lists(ch, max_size=4)
                 | st.dictionaries(_text, ch, max_size=3), max_leaves=6),
    st.just([]),
    st.just({}),
    st.just(None),  # None deletes the key (TOML has no null)
)


def _paths(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key / index path into a nested dict/list (containers included)."""
    out = [prefix] if prefix else []
    if isinstance(data, dict):
        for k, v in data.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _paths(v, (*prefix, i))
    return out


def _tables(data: Any, prefix: tuple = ()) -> list[tuple]:
    out = [prefix] if isinstance(data, dict) else []
    if isinstance(data, dict):
        for k, v in data.items():
            out += _tables(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += _tables(v, (*prefix, i))
    return out


def _set(data: Any, path: tuple, value: Any) -> None:
    target = data
    for key in path[:-1]:
        target = target[key]
    last = path[-1]
    if value is None:
        if isinstance(target, dict):
            target.pop(last, None)
        else:
            del target[last]
    else:
        target[last] = value


@st.composite
def mutated_scenes(draw: st.DrawFn, bases: tuple[str, ...] = ("planar", "planar_pos", "panda")
                   ) -> tuple[dict[str, Any], list[tuple]]:
    """A base scene with one to three mutations: (scene, [(path, value), ...])."""
    base_name = draw(st.sampled_from(bases))
    data = BASES[base_name]()
    mutations = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["set", "set", "set", "unknown_key", "resize"]))
        if kind == "unknown_key":
            table = draw(st.sampled_from(_tables(data)))
            key = draw(st.sampled_from(["colour", "Name", "obstacle", "goal_q", "tolerance", "x"])
                       | _text.filter(bool))
            target = data
            for k in table:
                target = target[k]
            if key in target:
                continue
            path, value = (*table, key), draw(values.filter(lambda v: v is not None))
        elif kind == "resize":
            lists = [p for p in _paths(data) if _get(data, p).__class__ is list]
            if not lists:
                continue
            path = draw(st.sampled_from(lists))
            old = _get(data, path)
            n = draw(st.integers(0, len(old) + 3))
            value = (old + old + old + [0.0, 0.0, 0.0])[:n]
            if not value:
                value = []
        else:
            paths = _paths(data)
            if not paths:
                continue
            path, value = draw(st.sampled_from(paths)), draw(values)
        try:
            _set(data, path, copy.deepcopy(value))
        except (KeyError, IndexError, TypeError):
            continue
        mutations.append((path, value))
    return data, mutations


def _get(data: Any, path: tuple) -> Any:
    for key in path:
        data = data[key]
    return data


# ------------------------------------------------------------------------------ assertions
def check_scene_error(exc: SceneError, path: Path, mutations: list[tuple] | None = None) -> None:
    """A SceneError names the file and (for a parsed file) the key."""
    assert exc.file == str(path), exc
    assert str(exc).startswith(f"{path}: "), exc
    if mutations is not None:  # the TOML parsed: the error must name a key
        assert exc.key, exc
        tops = {str(p[0]) for p, _ in mutations}
        top = top_key(exc.key)
        # a new robot changes nq (start, goal) and a new robot table can be invalid itself
        assert top in tops or "robot" in tops, (exc.key, mutations)


_FIRST_KEY = re.compile(r'"(?:[^"\\]|\\.)*"|[A-Za-z0-9_-]*')


def top_key(key: str) -> str:
    """The first key of an error's key path (``"a.b".radius`` -> ``a.b``): the loader writes a
    key that is not a bare TOML key as a TOML basic string, so TOML reads it back."""
    first = _FIRST_KEY.match(key).group()  # type: ignore[union-attr]
    return next(iter(tomllib.loads(f"{first} = 0"))) if first.startswith('"') else first


def check_result(scene: Scene, result: apf3d.PlanResult) -> None:
    """Invariants of every returned result."""
    path = result.path
    assert path.ndim == 2 and path.shape[1] == scene.robot.nq and len(path) >= 1
    assert np.all(np.isfinite(path))
    np.testing.assert_array_equal(path[0], scene.start)
    assert np.all(path >= scene.robot.lower - 1e-9) and np.all(path <= scene.robot.upper + 1e-9)
    assert len(result.clearance) == len(path)
    if result.success:
        assert result.reached and result.validation.valid


def plan_or_apf3d_error(scene: Scene, options: dict[str, Any] | None = None) -> None:
    try:
        result = plan(scene, options if options is not None else {"max_iterations": 15})
    except EndpointInCollision as exc:
        assert exc.key in ("start", "goal.q"), exc
        assert re.search(r"configuration is in collision: link \S+ collides with "
                         r"(obstacle|link) \S", str(exc)), exc
        if scene.source is not None:
            assert exc.file == str(scene.source)
        return
    except Apf3dError:
        return
    check_result(scene, result)


# ============================================================================ scene files
def load_or_check_error(path: Path, mutations: list[tuple], by_key: bool = False
                        ) -> Scene | None:
    """The scene of ``path``, or None after checking its SceneError names the file and a
    mutated key (``by_key``: the hypothesis event says which key)."""
    try:
        scene = load_scene(path)
    except SceneError as exc:
        event(f"SceneError at {top_key(exc.key or '-')}" if by_key
              else "SceneError")
        check_scene_error(exc, path, mutations)
        return None
    event("loaded, planned")
    return scene


def _with_key(base: str, table: tuple, key: str) -> tuple[dict[str, Any], list[tuple]]:
    data = BASES[base]()
    _get(data, table)[key] = 1.0
    return data, [((*table, key), 1.0)]


@_settings(100)
@given(case=mutated_scenes())
@example(case=_with_key("planar", (), "."))  # hypothesis 6.1xx drew this one: `.: unknown key`
@example(case=_with_key("panda", ("obstacles", 0), "a.b"))
@example(case=_with_key("planar", ("goal",), "[0]"))
def test_mutated_scene_files_raise_scene_errors(scene_dir: Path, case: tuple) -> None:
    data, mutations = case
    path = write_scene(scene_dir, data)
    with time_limit(PER_EXAMPLE_S):
        scene = load_or_check_error(path, mutations, by_key=True)
        if scene is None:
            return
        for obs in scene.obstacles:  # what loads is normalised
            assert abs(np.linalg.norm(obs.quaternion_xyzw) - 1.0) < 1e-9
        plan_or_apf3d_error(scene)


NUMBERS = st.one_of(st.floats(-1e11, 1e11), st.floats(-4.0, 4.0), st.sampled_from(
    [0.0, -0.0, 5e-324, 1e-300, 1e-12, 1e300, 1e11, -1e11, math.pi, -3.1416, 0.0400001]))


@st.composite
def numeric_mutations(draw: st.DrawFn) -> tuple[dict[str, Any], list[tuple]]:
    """Numbers replaced by finite extremes (tiny, huge, zero, signed zero, at the limits):
    unlike :func:`mutated_scenes`, most of these scenes load, so the planner sees them."""
    data = BASES[draw(st.sampled_from(["planar", "planar", "planar_pos", "panda"]))]()
    leaves = [p for p in _paths(data) if type(_get(data, p)) in (int, float)]
    mutations = []
    for _ in range(draw(st.integers(1, 4))):
        path, value = draw(st.sampled_from(leaves)), draw(NUMBERS)
        _set(data, path, value)
        mutations.append((path, value))
    return data, mutations


@_settings(50)
@given(case=numeric_mutations())
def test_numeric_extremes_load_or_fail_cleanly_and_plan(scene_dir: Path, case: tuple) -> None:
    data, mutations = case
    path = write_scene(scene_dir, data)
    with time_limit(PER_EXAMPLE_S):
        scene = load_or_check_error(path, mutations)
        if scene is not None:
            plan_or_apf3d_error(scene)


@_settings(60)
@given(data=st.recursive(scalars, lambda ch: st.lists(ch, max_size=4)
                         | st.dictionaries(st.sampled_from(["name", "robot", "start", "goal",
                                                            "obstacles", "planner", "q", "type",
                                                            "position", "radius"]) | _text,
                                           ch, max_size=6), max_leaves=20))
def test_arbitrary_data_is_a_scene_error(data: Any) -> None:
    with time_limit(PER_EXAMPLE_S):
        try:
            scene_from_dict(data, file="/x/scene.toml")
        except SceneError as exc:
            assert exc.file == "/x/scene.toml" and str(exc).startswith("/x/scene.toml: ")


@_settings(40)
@given(raw=st.one_of(st.binary(max_size=300), _text.map(str.encode),
                     st.sampled_from([b"", b"\xff\xfe", b"name = \n", b"[[obstacles]]\n",
                                      b"a = 1\na = 2\n", b"robot = 'planar3'\n" * 3,
                                      b"[goal]\nq = [0,0,0]\n[goal]\n"])))
def test_random_bytes_are_a_scene_error(scene_dir: Path, raw: bytes) -> None:
    path = write_scene(scene_dir, raw)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    check_scene_error(info.value, path)


VERTEX = st.one_of(st.floats(-2, 2), st.sampled_from([math.nan, math.inf, 1e300, 0.0, 1e-300]))


@_settings(40)
@given(vertices=st.lists(st.tuples(VERTEX, VERTEX, VERTEX), max_size=8),
       faces=st.lists(st.tuples(*[st.integers(-3, 10)] * 3), max_size=8),
       ext=st.sampled_from(["obj", "OBJ", "stl", "ply", "off", "dae", "xyz", ""]))
def test_generated_mesh_files(scene_dir: Path, vertices: list, faces: list, ext: str) -> None:
    """Loading either works or is a SceneError naming file and key; loaded meshes plan."""
    mesh = scene_dir / "meshes" / f"gen_{next(_counter)}.{ext}"
    mesh.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in vertices)
                    + "".join(f"f {a} {b} {c}\n" for a, b, c in faces))
    data = planar_scene()
    data["obstacles"][4]["file"] = str(mesh.relative_to(scene_dir))
    path = write_scene(scene_dir, data)
    with time_limit(PER_EXAMPLE_S):
        try:
            scene = load_scene(path)
        except SceneError as exc:
            check_scene_error(exc, path)
            assert exc.key == "obstacles[4].file", exc
            return
        plan_or_apf3d_error(scene)  # flat meshes too: their hull is thickened


@_settings(12)
@given(count=st.sampled_from([0, 1, 2, 1000, 2**31, 2**32 - 1]), tail=st.binary(max_size=120),
       solid=st.booleans())
def test_truncated_binary_stl(scene_dir: Path, count: int, tail: bytes, solid: bool) -> None:
    mesh = scene_dir / "meshes" / f"bin_{next(_counter)}.stl"
    header = (b"solid x" if solid else b"binary").ljust(80, b"\0")
    mesh.write_bytes(header + struct.pack("<I", count) + tail)
    data = planar_scene()
    data["obstacles"][4]["file"] = str(mesh)
    path = write_scene(scene_dir, data)
    with time_limit(PER_EXAMPLE_S):
        try:
            scene = load_scene(path)
        except SceneError as exc:
            check_scene_error(exc, path)
            assert exc.key == "obstacles[4].file"
            return
        plan_or_apf3d_error(scene)


# ---------------------------------------------------------------- start and goal, limits
ANGLE = st.one_of(st.floats(-4.0, 4.0), st.sampled_from([math.pi, -math.pi, 3.1416, -3.1416,
                                                          1e300, math.nan, -math.inf]))


@_settings(60)
@given(start=st.lists(ANGLE, min_size=3, max_size=3), goal=st.lists(ANGLE, min_size=3, max_size=3))
def test_start_and_goal_outside_limits_or_in_collision(scene_dir: Path, start: list, goal: list
                                                       ) -> None:
    """Out of limits: SceneError at load naming start[i]/goal.q[i]; in collision:
    StartInCollision or GoalInCollision at load naming the file, the key, the link and the
    obstacle, exactly when the exact collision checker says the configuration collides."""
    from apf3d.collision.validate import CollisionChecker

    data = planar_scene()
    data["obstacles"].append({"name": "wall", "type": "box", "position": [0.9, 0.9, 0.0],
                              "half_extents": [0.25, 0.25, 0.25]})
    data["start"], data["goal"]["q"] = start, goal
    path = write_scene(scene_dir, data)
    limit = math.pi + 1e-9

    def first_bad(q: list[float]) -> int | None:  # non-finite values are reported first
        for test in (lambda v: not math.isfinite(v), lambda v: abs(v) > limit):
            hits = [i for i, v in enumerate(q) if test(v)]
            if hits:
                return hits[0]
        return None

    bad = [(k, first_bad(q)) for k, q in (("start", start), ("goal.q", goal))
           if first_bad(q) is not None]
    with time_limit(PER_EXAMPLE_S):
        if bad:
            with pytest.raises(SceneError) as info:
                load_scene(path)
            check_scene_error(info.value, path)
            key, i = bad[0]
            assert info.value.key == f"{key}[{i}]", info.value
            return
        draft = scene_from_dict(data, file=path, check_collisions=False)
        checker = CollisionChecker(draft.robot, draft.obstacles)
        hits = [(k, error) for k, q, error in (("start", draft.start, StartInCollision),
                                               ("goal.q", draft.goal.q, GoalInCollision))
                if checker.first_collision(q) is not None]
        if hits:
            with pytest.raises(EndpointInCollision) as info:
                load_scene(path)  # checked at load
            assert info.value.file == str(path) and info.value.key == hits[0][0]
            assert type(info.value) is hits[0][1], info.value
            assert re.search(r"link link\d collides with (obstacle \w+|link link\d)$",
                             str(info.value)), info.value
        else:
            check_result(draft, plan(load_scene(path), {"max_iterations": 5}))


def test_empty_obstacle_list(scene_dir: Path) -> None:
    data = planar_scene()
    data["obstacles"] = []
    scene = load_scene(write_scene(scene_dir, data))
    assert scene.obstacles == ()
    result = plan(scene)
    assert result.success
    check_result(scene, result)


# ------------------------------------------------------------------------ API arguments
OPTION_VALUES = st.one_of(
    scalars, vectors, st.just(None), st.just([]), st.just({}),
    st.lists(st.sampled_from(["virtual_target", "virtual_obstacle", "random_walk", "nope"]),
             max_size=4),
)
OPTION_NAMES = [f.name for f in dataclasses.fields(PlannerOptions)]


@pytest.fixture(scope="module")
def planar(scene_dir: Path) -> Scene:
    return load_scene(scene_dir / "planar.toml")


@_settings(80)
@given(options=st.dictionaries(st.sampled_from(OPTION_NAMES) | _text, OPTION_VALUES,
                               min_size=1, max_size=3))
def test_planner_options(planar: Scene, options: dict[str, Any]) -> None:
    """Bad options raise InvalidParameter (PlannerOptions, plan); good ones give a result."""
    if isinstance(options.get("max_iterations"), int) and options["max_iterations"] > 50:
        options["max_iterations"] = 50  # a valid huge cap only takes long
    options.setdefault("max_iterations", 30)
    with time_limit(PER_EXAMPLE_S):
        try:
            PlannerOptions.from_mapping(options)
        except InvalidParameter:
            with pytest.raises(InvalidParameter):
                plan(planar, options)
            return
        check_result(planar, plan(planar, options))


ARRAY_VALUES = st.one_of(st.floats(-4, 4), st.sampled_from([math.nan, math.inf, -math.inf,
                                                            1e300, -1e300, 0.0]))


@_settings(80)
@given(shape=st.sampled_from([(0, 3), (1, 3), (2, 3), (4, 3), (3,), (2, 2), (2, 4), (2, 3, 1),
                              (0,), ()]),
       data=st.data(),
       resolution=st.one_of(st.floats(1e-3, 10), st.sampled_from(
           [0.0, -1.0, math.nan, math.inf, -math.inf, 1e300, 0.005, 1])))
def test_validate_path_arguments(planar: Scene, shape: tuple, data: st.DataObject,
                                 resolution: float) -> None:
    n = int(np.prod(shape)) if shape else 1
    flat = data.draw(st.lists(ARRAY_VALUES, min_size=n, max_size=n))
    path = np.array(flat, dtype=float).reshape(shape)
    with time_limit(PER_EXAMPLE_S):
        try:
            check = validate_path(planar.robot, planar, path, resolution)
        except Apf3dError:
            return
    assert check.checks >= 1


@_settings(60)
@given(q=st.one_of(st.lists(ARRAY_VALUES, max_size=5), st.lists(st.lists(ARRAY_VALUES,
                   max_size=3), max_size=3), ARRAY_VALUES, st.none()))
def test_check_configuration_and_plan_api(planar: Scene, q: Any) -> None:
    """Scene objects built in Python (not from a file): the start is checked by plan."""
    try:
        arr = planar.robot.check_configuration(q, "start")
    except InvalidParameter:  # ragged nested lists too
        with pytest.raises(Apf3dError):
            plan(dataclasses.replace(planar, start=q), {"max_iterations": 5})
        return
    plan_or_apf3d_error(dataclasses.replace(planar, start=arr), {"max_iterations": 5})


@_settings(30)
@given(name=st.one_of(_text, st.sampled_from(["Panda", "panda ", "ur11", "planar", "", "PANDA"])))
def test_unknown_robot_names(name: str) -> None:
    assume(name not in EXAMPLE_ROBOTS)
    with pytest.raises(apf3d.RobotNotFound, match="valid names: " + ", ".join(EXAMPLE_ROBOTS)):
        apf3d.Robot.from_example(name)
    with pytest.raises(SceneError, match=r"robot(\.name)?: unknown robot"):
        scene_from_dict({"name": "x", "robot": name, "start": [0, 0, 0], "goal": {"q": [0, 0, 0]}},
                        file="/x/s.toml")


# --------------------------------------------------------------------------- huge scenes
def _many_spheres(n: int, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` small spheres outside the planar arm's reach (2.5 m), none near the path."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = rng.uniform(-6.0, 6.0, 3)
        p[2] = rng.uniform(-0.5, 0.5)
        if np.linalg.norm(p[:2]) > 2.8:
            out.append({"name": f"s{len(out)}", "type": "sphere",
                        "position": [float(x) for x in p], "radius": 0.05})
    return out


THOUSANDS = 2000


def test_thousands_of_obstacles_load_quickly(scene_dir: Path) -> None:
    data = planar_scene()
    data["obstacles"] = _many_spheres(THOUSANDS)
    path = write_scene(scene_dir, data)
    t0 = time.perf_counter()
    with time_limit(30):
        scene = load_scene(path)
    assert len(scene.obstacles) == THOUSANDS
    assert time.perf_counter() - t0 < 5.0


def test_thousands_of_obstacles_plan_quickly(scene_dir: Path) -> None:
    data = planar_scene()
    data["obstacles"] = _many_spheres(THOUSANDS)
    scene = load_scene(write_scene(scene_dir, data))
    with time_limit(5.0):
        result = plan(scene, {"max_iterations": 30})
    check_result(scene, result)


# ================================================================================= CLI
def run_main(args: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(args)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, out.getvalue(), err.getvalue()


def assert_one_line_error(code: int, out: str, err: str, pattern: str = "") -> None:
    assert code == 2, (code, out, err)
    assert "Traceback" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("apf3d: error: "), err
    assert re.search(pattern, lines[0]), (pattern, lines[0])
    assert out == "", out


@_settings(25)
@given(case=mutated_scenes(bases=("planar", "planar_pos")))
def test_cli_plan_on_generated_scenes(scene_dir: Path, case: tuple) -> None:
    """In process: invalid -> exit 2, one line naming the file; valid -> 0 or 1, no stderr."""
    data, _ = case
    path = write_scene(scene_dir, data)
    with time_limit(PER_EXAMPLE_S):
        code, out, err = run_main(["plan", str(path), "--set", "max_iterations=15"])
    if code == 2:
        assert_one_line_error(code, out, err, re.escape(str(path)))
    else:
        assert code in (0, 1) and err == "" and out.startswith("scene: "), (code, out, err)


@_settings(3, deadline_s=60)
@given(case=mutated_scenes(bases=("planar",)))
def test_cli_plan_subprocess_on_generated_scenes(scene_dir: Path, case: tuple) -> None:
    """The real exit code and stderr of ``python -m apf3d.cli plan FILE``."""
    data, _ = case
    path = write_scene(scene_dir, data)
    try:
        load_scene(path)
        expect_invalid = False
    except SceneError:
        expect_invalid = True
    proc = subprocess.run([sys.executable, "-m", "apf3d.cli", "plan", str(path), "--set",
                           "max_iterations=15"], capture_output=True, text=True, timeout=120)
    if expect_invalid or proc.returncode == 2:
        assert_one_line_error(proc.returncode, proc.stdout, proc.stderr, re.escape(str(path)))
    else:
        assert proc.returncode in (0, 1) and proc.stderr == "", proc


@_settings(40)
@given(key=st.sampled_from(OPTION_NAMES + ["max_iteration", "", "=", " seed"]),
       raw=st.one_of(st.sampled_from(["", "abc", "NaN", "Infinity", "-Infinity", "1e400", "-1",
                                      "0", "null", "true", "[]", "{}", "[1]", '"x"', "1.5",
                                      "1e300", '["nope"]', "9" * 25]),
                     st.integers(-(2**64), 2**64).map(str), _text))
def test_cli_set_values(scene_dir: Path, key: str, raw: str) -> None:
    with time_limit(PER_EXAMPLE_S):
        code, out, err = run_main(["plan", str(scene_dir / "planar.toml"), "--set",
                                   f"{key}={raw}", "--set", "max_iterations=10"])
    if code == 2:
        assert_one_line_error(code, out, err)
    else:
        assert code in (0, 1) and err == "", (code, out, err)


# =============================================================================== files
def test_mesh_paths_resolve_relative_to_the_scene_file(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "scenes" / "meshes").mkdir(parents=True)
    (tmp_path / "scenes" / "meshes" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "elsewhere").mkdir()
    data = planar_scene()
    (tmp_path / "scenes" / "s.toml").write_text(to_toml(data))
    scene_file = tmp_path / "scenes" / "s.toml"
    mesh = (tmp_path / "scenes" / "meshes" / "cube.obj").resolve()
    for cwd in (tmp_path / "elsewhere", tmp_path, tmp_path / "scenes" / "meshes"):
        monkeypatch.chdir(cwd)
        for arg in (scene_file, os.path.relpath(scene_file)):
            assert load_scene(arg).obstacles[4].file == mesh
    # the same relative name next to the cwd is not picked up
    monkeypatch.chdir(tmp_path / "elsewhere")
    (tmp_path / "elsewhere" / "meshes").mkdir()
    (tmp_path / "elsewhere" / "meshes" / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "scenes" / "meshes" / "cube.obj").unlink()
    with pytest.raises(SceneError, match=r"obstacles\[4\]\.file: file not found: .*scenes/meshes"):
        load_scene(tmp_path / "scenes" / "s.toml")


def test_unreadable_scene_and_mesh_files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "cube.obj").write_text(CUBE_OBJ)
    path = tmp_path / "s.toml"
    path.write_text(to_toml(planar_scene()))
    if os.geteuid() != 0:  # pragma: no cover - root reads everything
        os.chmod(tmp_path / "meshes" / "cube.obj", 0)
        with pytest.raises(SceneError, match=r"obstacles\[4\]\.file: cannot read mesh"):
            load_scene(path)
        os.chmod(path, 0)
    else:  # simulate EACCES
        real = Path.read_bytes

        def denied(self: Path) -> bytes:
            if self == path:
                raise PermissionError(13, "Permission denied", str(self))
            return real(self)

        monkeypatch.setattr(Path, "read_bytes", denied)
    with pytest.raises(SceneError, match=f"^{re.escape(str(path))}: cannot read file: "
                                         "Permission denied"):
        load_scene(path)
    assert_one_line_error(*run_main(["plan", str(path)]), r"cannot read file: Permission denied")


@pytest.mark.parametrize("target", ["json", "html"])
def test_results_are_written_atomically(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        planar: Scene, target: str) -> None:
    """A write that fails midway leaves the old file intact and no temporary file."""
    from apf3d import result as result_mod
    from apf3d.viz import replay as visualization

    result = plan(planar, {"max_iterations": 10})
    out = tmp_path / f"R.{target}"
    out.write_text("OLD")

    def write() -> None:
        if target == "json":
            result.save(out)
        else:
            visualization.record_html(result, planar, out)

    class Boom(OSError):
        pass

    def failing_replace(src: Any, dst: Any) -> None:
        raise Boom(28, "No space left on device")

    monkeypatch.setattr(os, "replace", failing_replace)
    with pytest.raises(Boom):
        write()
    assert out.read_text() == "OLD"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
    monkeypatch.undo()

    # a failure while the text is written (a full disk): the same
    real_fdopen = os.fdopen

    def short_write(fd: int, *args: Any, **kwargs: Any) -> Any:
        fh = real_fdopen(fd, *args, **kwargs)

        def write_part(text: str) -> int:
            fh.__class__.write(fh, text[: len(text) // 2])
            raise Boom(28, "No space left on device")

        fh.write = write_part  # type: ignore[method-assign]
        return fh

    monkeypatch.setattr(os, "fdopen", short_write)
    with pytest.raises(Boom):
        write()
    assert out.read_text() == "OLD"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
    monkeypatch.undo()

    # json.dumps failing (a value that cannot be encoded): nothing is touched
    if target == "json":
        def bad_dumps(*args: Any, **kwargs: Any) -> str:
            raise ValueError("cannot encode")

        monkeypatch.setattr(result_mod.json, "dumps", bad_dumps)
        with pytest.raises(ValueError):
            result.save(out)
        assert out.read_text() == "OLD"
        assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]
        monkeypatch.undo()
    write()
    assert out.read_text() != "OLD"
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


def test_no_pickle_anywhere() -> None:
    """No module or test loads or writes pickles (results, caches, problem sets are JSON)."""
    pattern = re.compile(r"\b(c?pickle|dill|cloudpickle|joblib|shelve|marshal)\b|allow_pickle\s*="
                         r"\s*True|torch\.load")
    offenders = []
    for folder in ("apf3d", "tests", "examples"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name == Path(__file__).name:
                continue
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if pattern.search(line):
                    offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not offenders, "\n".join(offenders)


def test_names_in_html_are_escaped(tmp_path: Path) -> None:
    from apf3d.viz.replay import record_html, show_scene

    evil = "<script>alert(1)</script>"
    data = planar_scene()
    data["name"] = evil
    data["obstacles"] = data["obstacles"][:4]
    data["obstacles"][0]["name"] = evil
    data["obstacles"][1]["name"] = '"><img src=x onerror=alert(2)>'
    scene = scene_from_dict(data, file=tmp_path / "s.toml")
    result = plan(scene, {"max_iterations": 20})
    benign = scene_from_dict(_planar(), file=tmp_path / "b.toml")
    plain = Path(record_html(plan(benign, {"max_iterations": 20}), benign, tmp_path / "b.html")
                 ).read_text(encoding="utf-8")
    for page in (record_html(result, scene, tmp_path / "r.html", control_points=True),
                 show_scene(scene, tmp_path / "s.html")):
        text = Path(page).read_text(encoding="utf-8")
        assert evil not in text
        assert data["obstacles"][1]["name"] not in text
        assert "&lt;script&gt;alert(1)&lt;/script&gt;" in text  # the title, escaped
        for tag in ("<script", "<img", "onerror"):  # no element beyond the page's own
            assert text.count(tag) == plain.count(tag), tag


@pytest.mark.parametrize("flag", ["--out", "--html"])
def test_unwritable_output_is_a_clear_error(tmp_path: Path, scene_dir: Path, flag: str) -> None:
    scene = str(scene_dir / "planar.toml")
    (tmp_path / "file").write_text("x")
    cases = [(f"{tmp_path}/missing/r.x", "folder .* does not exist"),
             (f"{tmp_path}/file/r.x", "folder .* does not exist"),
             (str(tmp_path), "it is a folder")]
    for target, pattern in cases:
        code, out, err = run_main(["plan", scene, flag, target, "--set", "max_iterations=5"])
        assert_one_line_error(code, out, err, f"cannot write {re.escape(target)}: {pattern}")
    if os.geteuid() != 0:  # pragma: no cover - root writes into read-only folders
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        code, out, err = run_main(["plan", scene, flag, str(ro / "r.x")])
        assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err


# ======================================== fixed bugs (were xfail(strict=True)): regressions
def _planar(**changes: Any) -> dict[str, Any]:
    data = planar_scene()
    data["obstacles"] = data["obstacles"][:4]
    data.update(changes)
    return data


@pytest.mark.parametrize("obstacle", [
    {"name": "far", "type": "sphere", "position": [1e16, 0.0, 0.0], "radius": 0.1},
    {"name": "far", "type": "sphere", "position": [2.0, 2.0, 0.0], "radius": 0.1,
     "velocity": [1e300, 0.0, 0.0]},
    {"name": "far", "type": "box", "half_extents": [0.1, 0.1, 0.1],
     "waypoints": [[0.0, 2.0, 2.0, 0.0], [1.0, 1e20, 2.0, 0.0]]},
], ids=["position", "velocity", "waypoints"])
def test_far_obstacles_are_rejected(tmp_path: Path,
                                                        obstacle: dict[str, Any]) -> None:
    path = write_scene(tmp_path, _planar(obstacles=[obstacle]))
    try:
        plan(load_scene(path), {"max_iterations": 5})
    except Apf3dError:
        pass
    assert_one_line_error(*run_main(["plan", str(path)]))


_SUBPROCESS_PLAN = """
import sys
from apf3d.cli import main
raise SystemExit(main(["plan", sys.argv[1], "--set", "max_iterations=5"]))
"""


@pytest.mark.parametrize("mesh, scale", [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", [0.1, 0.1, 0.1]),
    (CUBE_OBJ, [1e-9, 0.1, 0.1]),
    ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", [0.1, 0.1, 0.1]),
], ids=["flat-quad", "thin-scale", "collinear"])
def test_degenerate_meshes_never_crash_the_process(tmp_path: Path, mesh: str,
                                                    scale: list[float]) -> None:
    (tmp_path / "m.obj").write_text(mesh)
    data = _planar()
    data["obstacles"].append({"name": "wall", "type": "mesh", "file": "m.obj",
                              "position": [0.0, -2.2, 0.0], "scale": scale})
    path = write_scene(tmp_path, data)
    proc = subprocess.run([sys.executable, "-c", _SUBPROCESS_PLAN, str(path)],
                          capture_output=True, text=True, timeout=120)
    # valid (a flat wall is a fine obstacle: 0/1) or rejected (2, one line); never a crash
    assert proc.returncode in (0, 1, 2), proc.returncode
    assert "Traceback" not in proc.stderr and len(proc.stderr.splitlines()) <= 1, proc.stderr


def test_lying_ply_header_does_not_hang(tmp_path: Path) -> None:
    (tmp_path / "m.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 99999999999\n"
                                     b"property float x\nend_header\n")
    data = _planar()
    data["obstacles"].append({"name": "m", "type": "mesh", "file": "m.ply",
                              "position": [0.0, -2.2, 0.0]})
    path = write_scene(tmp_path, data)
    code = "import sys; from apf3d import load_scene\ntry: load_scene(sys.argv[1])\n" \
           "except Exception: pass\n"
    try:
        subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                       timeout=5)
    except subprocess.TimeoutExpired:
        pytest.fail("load_scene did not return within 5 s")


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_huge_quaternion_is_normalised(tmp_path: Path) -> None:
    data = _planar()
    data["obstacles"][1]["quaternion_xyzw"] = [1e300, 1e300, 0.0, 0.0]
    try:
        scene = load_scene(write_scene(tmp_path, data))
    except SceneError:
        return  # rejecting it is fine too
    np.testing.assert_allclose(scene.obstacles[1].quaternion_xyzw,
                               [math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0])


def test_locked_joint_values_are_checked_against_limits(tmp_path: Path) -> None:
    data = panda_scene()
    data["robot"]["locked_joints"] = {"panda_finger_joint1": 5.0}
    with pytest.raises(SceneError, match=r"robot.*panda_finger_joint1.*limit"):
        load_scene(write_scene(tmp_path, data))


def test_negative_seed_is_invalid(scene_dir: Path) -> None:
    with pytest.raises(InvalidParameter, match="seed"):
        PlannerOptions(seed=-1)


def test_huge_progress_window_is_invalid(planar: Scene) -> None:
    with pytest.raises(InvalidParameter):
        plan(planar, {"progress_window": 2**63, "max_iterations": 5})


@pytest.mark.parametrize("options", [{"step_gain": 10**30}, {"escapes": 5}, {"escapes": None}],
                         ids=["huge-int", "escapes-int", "escapes-null"])
def test_planner_options_never_raise_type_errors(scene_dir: Path, options: dict[str, Any]) -> None:
    code, out, err = run_main(["plan", str(scene_dir / "planar.toml"), "--set",
                               f"{next(iter(options))}={json.dumps(next(iter(options.values())))}"])
    assert_one_line_error(code, out, err)


@pytest.mark.parametrize("path, resolution", [
    ([PLANAR_START, [-1.5708, 1.5708, 1.0]], 1e-300),
    ([PLANAR_START, [-1.5708, 1.5708, 1e300]], 0.01),  # the short last link spins freely
], ids=["tiny-resolution", "huge-joint-value"])
def test_validate_path_checks_are_bounded(planar: Scene, path: list, resolution: float) -> None:
    with time_limit(1.5):
        try:
            validate_path(planar.robot, planar, np.array(path), resolution)
        except Apf3dError:
            pass


@pytest.mark.parametrize("change", [
    {"goal": Goal(position=np.full(3, math.nan))},
    {"goal": Goal()},
    {"goal": Goal(q=np.array([10.0, 0.0, 0.0]))},
    {"goal": Goal(q=np.zeros(2))},
    {"goal": Goal(q=np.array([math.nan, 0.0, 0.0]))},
    {"obstacles": (Obstacle(name="o", type="sphere", position=np.array([1.0, 0.0, 0.0]),
                            radius=-1.0),)},
], ids=["goal-nan-position", "goal-empty", "goal-outside-limits", "goal-short", "goal-nan",
        "negative-radius"])
def test_plan_checks_api_built_scenes(planar: Scene, change: dict[str, Any]) -> None:
    """Scenes built in Python get the checks of scene files (was a false success for NaN goals)."""
    scene = dataclasses.replace(planar, **change)
    with pytest.raises(InvalidParameter):
        plan(scene, {"max_iterations": 20})


def test_plan_accepts_a_list_start(planar: Scene) -> None:
    scene = dataclasses.replace(planar, start=[float(v) for v in planar.start])
    result = plan(scene, {"max_iterations": 20})
    np.testing.assert_array_equal(result.path[0], planar.start)


@pytest.mark.parametrize("call", [
    lambda s: s.robot.check_configuration("abc"),
    lambda s: s.robot.check_configuration({}),
    lambda s: validate_path(s.robot, s, "abc"),
    lambda s: validate_path(s.robot, s, np.zeros((2, 3)), "a"),
    lambda s: validate_path(s.robot, s, np.zeros((2, 3)), 2**70),
    lambda s: apf3d.Robot.from_example([]),
    lambda s: apf3d.Robot.from_example("panda", locked_joints={"panda_finger_joint1": "x"}),
    lambda s: load_scene(123),
], ids=["check_configuration-str", "check_configuration-dict", "validate_path-str",
        "resolution-str", "resolution-huge-int", "from_example-list", "locked-joint-str",
        "load_scene-int"])
def test_wrong_argument_types_are_apf3d_errors(planar: Scene, call: Any) -> None:
    with pytest.raises(Apf3dError):
        call(planar)


def test_atomic_write_keeps_symlinks(tmp_path: Path, planar: Scene) -> None:
    result = plan(planar, {"max_iterations": 5})
    real = tmp_path / "real.json"
    real.write_text("OLD")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    result.save(link)
    assert link.is_symlink() and json.loads(real.read_text())["scene"] == "planar"


# ------------------------------------------------- fixed bugs: what the tests above miss
def _mesh_scene(tmp_path: Path, name: str, content: bytes | str, **obstacle: Any) -> Path:
    mesh = tmp_path / name
    mesh.write_bytes(content if isinstance(content, bytes) else content.encode())
    data = _planar()
    data["obstacles"].append({"name": "m", "type": "mesh", "file": name,
                              "position": [0.0, -2.2, 0.0], **obstacle})
    return write_scene(tmp_path, data)


_PLY_HEAD = "ply\nformat {fmt} 1.0\nelement vertex {nv}\nproperty float x\nproperty float y\n" \
            "property float z\nelement face {nf}\nproperty list uchar int vertex_indices\n" \
            "end_header\n"
_TETRA = [(0.0, 0.0, 0.0), (0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (0.0, 0.0, 0.1)]
_TETRA_FACES = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]


def _binary_ply(nv: int, nf: int) -> bytes:
    body = b"".join(struct.pack("<3f", *v) for v in _TETRA)
    body += b"".join(struct.pack("<B3i", 3, *f) for f in _TETRA_FACES)
    return _PLY_HEAD.format(fmt="binary_little_endian", nv=nv, nf=nf).encode() + body


def _ascii_ply(nv: int, nf: int) -> str:
    return (_PLY_HEAD.format(fmt="ascii", nv=nv, nf=nf)
            + "".join(f"{x} {y} {z}\n" for x, y, z in _TETRA)
            + "".join(f"3 {a} {b} {c}\n" for a, b, c in _TETRA_FACES))


@pytest.mark.parametrize("name, content, pattern", [
    ("bin.ply", _binary_ply(10**9, 4), r"PLY header claims 1000000000 vertex elements"),
    ("bin_faces.ply", _binary_ply(4, 10**8), r"PLY header claims 100000000 face elements"),
    ("faces.ply", _ascii_ply(4, 99999999), r"PLY header claims 99999999 face elements"),
    ("no_end.ply", "ply\nformat ascii 1.0\nelement vertex 3\n", r"PLY header has no end_header"),
    ("lie.off", "OFF\n99999999999 1 0\n0 0 0\n", r"OFF header claims 99999999999 vertices"),
    ("lie.stl", b"binary".ljust(80, b"\0") + struct.pack("<I", 10**6) + bytes(100),
     r"binary STL header claims 1000000 triangles"),
], ids=["binary-ply-vertices", "binary-ply-faces", "ascii-ply-faces", "ply-no-end-header",
        "off", "binary-stl"])
def test_lying_mesh_headers_are_scene_errors(tmp_path: Path, name: str, content: bytes | str,
                                             pattern: str) -> None:
    path = _mesh_scene(tmp_path, name, content)
    with time_limit(5.0), pytest.raises(SceneError) as info:
        load_scene(path)
    check_scene_error(info.value, path)
    assert info.value.key == "obstacles[4].file"
    assert re.search(rf"cannot read mesh .*{re.escape(name)}: {pattern}", str(info.value))


@pytest.mark.parametrize("name, content", [
    ("ok_bin.ply", _binary_ply(4, 4)), ("ok_ascii.ply", _ascii_ply(4, 4)),
    ("ok.off", "OFF\n4 4 0\n" + "".join(f"{x} {y} {z}\n" for x, y, z in _TETRA)
     + "".join(f"3 {a} {b} {c}\n" for a, b, c in _TETRA_FACES)),
], ids=["binary-ply", "ascii-ply", "off"])
def test_honest_mesh_headers_load(tmp_path: Path, name: str, content: bytes | str) -> None:
    scene = load_scene(_mesh_scene(tmp_path, name, content))
    assert scene.obstacles[4].geometry().num_tris == 4


def test_flat_mesh_hull_is_thickened(tmp_path: Path) -> None:
    """A single quad (a wall) loads; its convex hull is a thin slab, not a qhull crash."""
    from apf3d.geometry import meshes

    path = _mesh_scene(tmp_path, "wall.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
                       "f 1 2 3\nf 2 4 3\n", scale=[2.0, 2.0, 2.0],
                       position=[0.0, -2.2, 0.5])  # above the arm's plane: the start is free
    hull = load_scene(path).obstacles[4].convex_geometry()
    points = np.asarray(hull.points(), dtype=float)
    # the largest principal extent of the 2 m square is between its side and its diagonal
    thickness = np.ptp(points[:, 2]) / meshes.MIN_RELATIVE_HULL_THICKNESS
    assert 2.0 - 1e-6 <= thickness <= 2.0 * 2**0.5 + 1e-6
    assert np.ptp(points[:, 0]) == pytest.approx(2.0)


@pytest.mark.parametrize("obstacle, key, pattern", [
    ({"file": "line.obj"}, "obstacles[4].file", r"no surface: its vertices .* are collinear"),
    ({"file": "cube.obj", "scale": [1e-7, 1.0, 1.0]}, "obstacles[4].scale[0]",
     r"must be within \[1e-06, 1e\+06\], got 1e-07"),
    ({"file": "cube.obj", "scale": [1.0, 1e300, 1.0]}, "obstacles[4].scale[1]",
     r"must be within \[1e-06, 1e\+06\]"),
    ({"file": "far.obj"}, "obstacles[4].file", r"vertex coordinate of 1e\+07 m"),
], ids=["collinear", "tiny-scale", "huge-scale", "far-vertex"])
def test_degenerate_meshes_are_scene_errors(tmp_path: Path, obstacle: dict[str, Any], key: str,
                                            pattern: str) -> None:
    (tmp_path / "line.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    (tmp_path / "cube.obj").write_text(CUBE_OBJ)
    (tmp_path / "far.obj").write_text(CUBE_OBJ + "v 1e7 0 0\nf 1 2 9\n")
    data = _planar()
    data["obstacles"].append({"name": "m", "type": "mesh", "position": [0.0, -2.2, 0.0],
                              **obstacle})
    path = write_scene(tmp_path, data)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    check_scene_error(info.value, path)
    assert info.value.key == key and re.search(pattern, info.value.reason), info.value


@pytest.mark.parametrize("changes, key, pattern", [
    ({"position": [2.0, 1e7, 0.0]}, "obstacles[0].position", r"coordinate 1e\+07 m is beyond"),
    ({"velocity": [0.0, 600.0, 801.0]}, "obstacles[0].velocity", r"speed 1000\.8 m/s"),
    ({"velocity": [0.0, 0.0, 1e300]}, "obstacles[0].velocity", r"speed 1e\+300 m/s"),
    ({"angular_velocity": [2e3, 0.0, 0.0]}, "obstacles[0].angular_velocity",
     r"angular speed 2000 rad/s"),
    ({"waypoints": [[0.0, 2.0, 2.0, 0.0], [1.0, 2.0, -2e6, 0.0]]}, "obstacles[0].waypoints[1]",
     r"coordinate 2e\+06 m"),
], ids=["position", "speed", "huge-speed", "angular-speed", "waypoint"])
def test_obstacles_beyond_the_scene_bounds(tmp_path: Path, changes: dict[str, Any], key: str,
                                           pattern: str) -> None:
    obstacle = {"name": "o", "type": "sphere", "position": [2.0, 2.0, 0.0], "radius": 0.1}
    obstacle.update(changes)
    if "waypoints" in changes:
        del obstacle["position"]
    path = write_scene(tmp_path, _planar(obstacles=[obstacle]))
    with pytest.raises(SceneError) as info:
        load_scene(path)
    check_scene_error(info.value, path)
    assert info.value.key == key and re.search(pattern, info.value.reason), info.value
    assert_one_line_error(*run_main(["plan", str(path)]), re.escape(key))


def test_obstacles_beyond_the_scene_bounds_in_python(planar: Scene) -> None:
    far = Obstacle(name="far", type="sphere", position=np.array([1e16, 0.0, 0.0]), radius=0.1)
    fast = Obstacle(name="fast", type="sphere", position=np.array([2.0, 2.0, 0.0]), radius=0.1,
                    velocity=np.array([1e300, 0.0, 0.0]))
    for obs, pattern in ((far, r"obstacle far: position: coordinate 1e\+16 m"),
                         (fast, r"obstacle fast: velocity: speed 1e\+300 m/s")):
        with pytest.raises(InvalidParameter, match=pattern):
            plan(dataclasses.replace(planar, obstacles=(obs,)), {"max_iterations": 5})


def test_a_long_run_keeps_moving_obstacles_in_range() -> None:
    from apf3d.geometry.obstacle import FAR_AWAY

    obs = Obstacle(name="o", type="sphere", position=np.zeros(3), radius=0.1,
                   velocity=np.array([1e3, -1e3, 0.0]))
    np.testing.assert_array_equal(obs.placement_at(1e15).translation, [FAR_AWAY, -FAR_AWAY, 0.0])
    np.testing.assert_array_equal(obs.placement_at(2.0).translation, [2e3, -2e3, 0.0])


def test_locked_joint_errors_name_the_joint() -> None:
    with pytest.raises(InvalidParameter, match=r"locked joint 'panda_finger_joint1': value must "
                                               r"be a number, got 'x'"):
        apf3d.Robot.from_example("panda", locked_joints={"panda_finger_joint1": "x"})
    with pytest.raises(InvalidParameter, match=r"locked joint 'panda_finger_joint2' = 0\.1 is "
                                               r"outside its limits \[0, 0\.04\] by more than "
                                               r"their span \(allowed: \[-0\.04, 0\.08\]\)"):
        apf3d.Robot.from_example("panda", locked_joints={"panda_finger_joint2": 0.1})
    apf3d.Robot.from_example("panda", locked_joints={"panda_finger_joint2": 0.065})  # MBM's
    with pytest.raises(InvalidParameter, match=r"robot name must be a string, got \[\]"):
        apf3d.Robot.from_example([])  # type: ignore[arg-type]


@pytest.mark.parametrize("options, pattern", [
    ({"seed": -1}, r"seed must be an integer in \[0, 2\*\*64\), got -1"),
    ({"seed": 2**64}, r"seed must be an integer in \[0, 2\*\*64\)"),
    ({"progress_window": 10**9 + 1}, r"progress_window must be at most 1e\+09"),
    ({"max_iterations": 2**70}, r"max_iterations must be at most 1e\+09"),
    ({"dt": 1e300}, r"dt must be at most 1e\+09"),
    ({"step_gain": 10**400}, r"step_gain must be finite"),
    ({"escapes": 5}, r"escapes must be a list of names of route, virtual_target"),
    ({"escapes": None}, r"escapes must be a list of names"),
], ids=["seed-negative", "seed-huge", "window", "iterations", "dt", "int-beyond-floats",
        "escapes-int", "escapes-null"])
def test_planner_option_bounds(options: dict[str, Any], pattern: str) -> None:
    with pytest.raises(InvalidParameter, match=pattern):
        PlannerOptions.from_mapping(options)


def test_planner_options_keep_valid_extremes() -> None:
    opts = PlannerOptions(seed=2**64 - 1, max_iterations=10**9, escapes=["random_walk"])
    assert opts.escapes == ("random_walk",)


@pytest.mark.parametrize("path, resolution, pattern", [
    ([PLANAR_START, [-1.5708, 1.5708, 1.0]], 1e-7, r"resolution must be within \[1e-06, 1e\+06\]"),
    ([PLANAR_START, [-1.5708, 1.5708, 1.0]], math.nan, r"resolution must be within"),
    ([PLANAR_START, [-1.5708, 1.5708, 1.0]], True, r"resolution must be a number"),
    ([PLANAR_START, [3.1, -3.1, 3.1]] * 3, 1e-6,
     r"needs 2\.34e\+07 collision checks, more than 1e\+07"),
    ([PLANAR_START, PLANAR_START, [-1.5708, 3.2, 0.0]], 0.01,
     r"path row 2: joint joint2 = 3\.2 is outside its limits \[-3\.14159, 3\.14159\]"),
], ids=["resolution-tiny", "resolution-nan", "resolution-bool", "too-many-checks",
        "outside-limits"])
def test_validate_path_bounds(planar: Scene, path: list, resolution: Any, pattern: str) -> None:
    with time_limit(2.0), pytest.raises(InvalidParameter, match=pattern):
        validate_path(planar.robot, planar, np.array(path), resolution)


def test_validate_path_accepts_rows_on_the_limits(planar: Scene) -> None:
    lower, upper = planar.robot.lower, planar.robot.upper
    check = validate_path(planar.robot, [], np.array([lower, upper + 1e-10]), 1.0,
                          self_collision=False)
    assert check.valid and check.checks == 1 + 7  # 2 pi / 1 rad per check


def test_atomic_write_to_devices_and_other_files(tmp_path: Path, planar: Scene) -> None:
    """Character devices are written, not replaced; a FIFO without a reader is an error (not a
    wait); sockets are refused; a dangling symlink gets its target written."""
    import socket

    from apf3d.result import write_text_atomic

    assert write_text_atomic("/dev/null", "x") == Path("/dev/null")
    assert Path("/dev/null").is_char_device()
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with time_limit(5.0), pytest.raises(OSError):
        write_text_atomic(fifo, "x")
    sock_path = tmp_path / "sock"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(sock_path))
        with pytest.raises(InvalidParameter, match=r"cannot write .*sock: not a regular file"):
            write_text_atomic(sock_path, "x")
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "new.json")
    write_text_atomic(dangling, "NEW")
    assert dangling.is_symlink() and (tmp_path / "new.json").read_text() == "NEW"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dangling.json", "fifo", "new.json",
                                                          "sock"]


@pytest.mark.parametrize(("base", "table", "key", "named"), [
    ("panda", (), ".", '"."'), ("panda", (), "a.b", '"a.b"'), ("panda", (), "", '""'),
    ("panda", (), 'say "hi"', r'"say \"hi\""'), ("panda", (), "colour", "colour"),
    ("panda", ("goal",), "q.x", 'goal."q.x"'),
    ("panda", ("obstacles", 1), "a[0]", 'obstacles[1]."a[0]"'),
    ("panda", ("obstacles", 1), "x-y_2", "obstacles[1].x-y_2"),
    ("panda", ("robot", "locked_joints"), "a.b", 'robot.locked_joints."a.b"'),
    ("planar", ("planner",), "a b", 'planner."a b"'),
], ids=["dot", "dotted", "empty", "quotes", "bare", "nested", "bracket", "bare-nested",
        "locked-joint", "planner-option"])
def test_error_keys_are_quoted_like_toml(scene_dir: Path, base: str, table: tuple, key: str,
                                         named: str) -> None:
    """A key that is not a bare TOML key is named as TOML writes it, so the name is unambiguous
    and ``tomllib`` reads it back; ordinary keys are named as before."""
    data = BASES[base]()
    _get(data, table)[key] = "x"  # not a number: a locked joint's value is checked first
    path = write_scene(scene_dir, data)
    with pytest.raises(SceneError) as info:
        load_scene(path)
    assert info.value.key == named, info.value
    assert str(info.value).startswith(f"{path}: {named}: "), info.value
    assert top_key(info.value.key) == (str(table[0]) if table else key)
