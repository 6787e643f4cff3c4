"""Tests of apf3d.viz.replay: static HTML replays (no server) and LiveViewer set-up."""

from __future__ import annotations

import base64
import dataclasses
import json
import re
import struct
import subprocess
import sys
import sysconfig
import time
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest
import umsgpack
from conftest import SCENES

from apf3d import Obstacle, load_scene, plan
from apf3d.exceptions import DimensionMismatch, FrameNotFound, InvalidParameter
from apf3d.geometry.surface import box_surface
from apf3d.viz import live
from apf3d.viz import replay as viz

SHARE = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"
ROBOTS = SHARE / "example-robot-data" / "robots"
EVIL = "<script>alert(1)</script>"
VIEWER_JS = (Path(viz.meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text()
# The only absolute URL inside meshcat's bundle is an XML namespace (never fetched).
ALLOWED_URLS = {"http://www.w3.org/1999/xhtml"}

Q_START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
Q_END = np.array([1.2, 0.3, 0.4, -1.2, 0.3, 2.0, 0.2])


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def panda_models():
    model, col, vis = pin.buildModelsFromUrdf(
        str(ROBOTS / "panda_description/urdf/panda.urdf"), package_dirs=[str(SHARE)]
    )
    fingers = [model.getJointId("panda_finger_joint1"), model.getJointId("panda_finger_joint2")]
    q_ref = pin.neutral(model)
    for j in fingers:
        q_ref[model.joints[j].idx_q] = 0.04
    model, (col, vis) = pin.buildReducedModel(model, [col, vis], fingers, q_ref)
    return model, col, vis


@pytest.fixture(scope="module")
def ur5_models():
    return pin.buildModelsFromUrdf(
        str(ROBOTS / "ur_description/urdf/ur5_robot.urdf"), package_dirs=[str(SHARE)]
    )


def interpolate(q0: np.ndarray, q1: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - s) * q0 + s * q1


def se3(x: float, y: float, z: float) -> pin.SE3:
    return pin.SE3(np.eye(3), np.array([x, y, z]))


def obstacles():
    return [
        (EVIL, coal.Sphere(0.08), se3(0.45, 0.25, 0.45), (0.9, 0.2, 0.2, 0.8)),
        ("table top", coal.Box(0.3, 0.05, 0.3), se3(0.5, -0.3, 0.3), (0.2, 0.3, 0.9)),
        ("post", coal.Cylinder(0.05, 0.4), se3(-0.3, 0.4, 0.2), (0.8, 0.8, 0.1, 1.0)),
        ("bar", coal.Capsule(0.04, 0.3), se3(0.2, 0.55, 0.6), (0.6, 0.1, 0.8, 1.0)),
    ]


def commands(html_text: str) -> list[dict]:
    """Decode the msgpack commands embedded in a replay page."""
    m = re.search(r'<script id="apf3d-data" type="application/json">(.*?)</script>', html_text)
    assert m, "embedded data block missing"
    data = json.loads(m.group(1))
    return [umsgpack.unpackb(base64.b64decode(c)) for c in data["commands"]]


def floats(ext: umsgpack.Ext) -> np.ndarray:
    assert ext.type == 0x17  # the viewer decodes this ext code into a Float32Array
    return np.frombuffer(ext.data, dtype="<f4")


def animation(cmds: list[dict]) -> dict:
    (anim,) = [c for c in cmds if c["type"] == "set_animation"]
    return anim


@pytest.fixture(scope="module")
def panda_replay(panda_models, tmp_path_factory):
    model, col, _ = panda_models
    q = interpolate(Q_START, Q_END, 12)
    data = model.createData()
    pin.framesForwardKinematics(model, data, Q_END)
    goal = data.oMf[model.getFrameId("panda_hand")].translation.copy()
    cps = [[(goal, np.array([0.45, 0.25, 0.37]), 0.02 * i)] for i in range(len(q))]
    out = tmp_path_factory.mktemp("replay") / "panda.html"
    path = viz.record_html_from_model(
        out, model, col, q, obstacles=obstacles(), end_effector="panda_hand",
        goal_position=goal, title=f"Panda {EVIL} & co", control_points=cps,
    )  # fmt: skip
    return path, path.read_text(encoding="utf-8"), len(q)


# --------------------------------------------------------------------------- static replay


def test_panda_replay_is_self_contained(panda_replay):
    path, text, _ = panda_replay
    assert path.is_file() and path.suffix == ".html"
    assert VIEWER_JS[:5000] in text and VIEWER_JS[-5000:] in text  # bundle inlined
    assert not re.search(r"<script[^>]*\ssrc\s*=", text, re.IGNORECASE)
    assert not re.search(r"<link\b|<iframe\b|@import|\bsrc\s*=\s*[\"']?https?:", text, re.I)
    assert set(re.findall(r"https?://[^\s\"'<>)]+", text)) <= ALLOWED_URLS
    assert "viewer.connect(" not in text.split(VIEWER_JS[-200:])[-1]  # no websocket


def test_panda_collision_replay_size(panda_replay):
    path, _, _ = panda_replay
    assert path.stat().st_size <= 3_000_000


def test_user_names_are_escaped(panda_replay):
    _, text, _ = panda_replay
    assert EVIL not in text and "<script>alert" not in text
    assert "<title>Panda &lt;script&gt;alert(1)&lt;/script&gt; &amp; co</title>" in text
    paths = [c["path"] for c in commands(text) if c["type"] != "set_animation"]
    obstacle_paths = {p for p in paths if p.startswith("/meshcat/apf3d/obstacles/")}
    assert obstacle_paths == {
        "/meshcat/apf3d/obstacles/_script_alert_1___script_",
        "/meshcat/apf3d/obstacles/table_top",
        "/meshcat/apf3d/obstacles/post",
        "/meshcat/apf3d/obstacles/bar",
    }
    for p in paths:
        assert re.fullmatch(r"(/[A-Za-z0-9_-]+)+(/<object>)?", p), p


def test_animation_data_present(panda_models, panda_replay):
    model, col, _ = panda_models
    _, text, n = panda_replay
    anim = animation(commands(text))
    assert anim["options"]["play"] is True
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    robot = [p for p in clips if p.startswith("/meshcat/apf3d/robot/")]
    assert len(robot) == col.ngeoms
    for p in robot:
        pos, quat = clips[p]["tracks"]
        assert (pos["name"], quat["name"]) == (".position", ".quaternion")
        times = floats(pos["times"])
        assert len(times) == n and times[0] == 0 and np.all(np.diff(times) > 0)
        assert floats(pos["values"]).shape == (3 * n,)
        q = floats(quat["values"]).reshape(n, 4)
        np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-5)
    # the hand moves: its track is not constant
    hand = next(p for p in robot if "hand" in p)
    assert np.ptp(floats(clips[hand]["tracks"][0]["values"]).reshape(n, 3), axis=0).max() > 0.1
    assert "/meshcat/apf3d/ee_marker" in clips
    seg = clips["/meshcat/apf3d/control_points/segment_0/<object>"]
    names = [t["name"] for t in seg["tracks"]]
    assert names == [".position", ".quaternion", ".scale", ".material.color", ".visible"]
    colors = floats(seg["tracks"][3]["values"]).reshape(n, 3)
    assert colors[0, 0] == 1.0 and colors[0, 1] == 0.0  # clearance 0 -> red
    assert colors[-1, 1] > 0.8 and colors[-1, 0] < 0.1  # clearance 0.22 -> green


def test_scene_has_goal_trail_and_camera(panda_replay):
    _, text, n = panda_replay
    cmds = commands(text)
    objects = {c["path"]: c for c in cmds if c["type"] == "set_object"}
    assert "/meshcat/apf3d/goal" in objects and "/meshcat/apf3d/trail" in objects
    trail = objects["/meshcat/apf3d/trail"]["object"]
    assert trail["object"]["type"] == "Line"
    (cam,) = [c for c in cmds if c["type"] == "set_property" and c["property"] == "position"]
    assert cam["path"] == "/Cameras/default/rotated/<object>"
    data = json.loads(re.search(r'type="application/json">(.*?)</script>', text).group(1))
    eye, target = np.array(cam["value"]), np.array(data["camera_target"])
    assert 0.5 < np.linalg.norm(eye - target) < 6.0  # framed on a ~1 m scene, not the default


def test_ur5_replay(ur5_models, tmp_path):
    model, col, _ = ur5_models
    q = interpolate(np.zeros(6), np.array([1.0, -1.2, 1.5, -0.5, 1.0, 0.3]), 8)
    t = np.linspace(2.0, 5.5, len(q))
    out = viz.record_html_from_model(
        tmp_path / "sub" / "ur5.html", model, col, q, obstacles=obstacles()[:2],
        end_effector="tool0", t=t, title="UR5",
    )  # fmt: skip
    text = out.read_text()
    assert out.stat().st_size < 2_000_000
    anim = animation(commands(text))
    times = floats(anim["animations"][0]["clip"]["tracks"][0]["times"])
    np.testing.assert_allclose(times, t - t[0], atol=1e-6)
    assert '"duration":3.5' in text
    assert [p.name for p in out.parent.iterdir()] == ["ur5.html"]  # no temp file left


def test_visual_model_and_moving_obstacles(ur5_models, tmp_path):
    model, _, vis = ur5_models
    q = interpolate(np.zeros(6), np.full(6, 0.5), 5)
    moving = [[se3(0.5, 0.1 * i, 0.3)] for i in range(len(q))]
    out = viz.record_html_from_model(
        tmp_path / "ur5_visual.html", model, vis, q, obstacles=obstacles()[:1],
        obstacle_placements=moving, trail=False, background=(1, 1, 1), grid=False,
    )  # fmt: skip
    clips = {a["path"]: a["clip"] for a in animation(commands(out.read_text()))["animations"]}
    ys = floats(clips["/meshcat/apf3d/obstacles/_script_alert_1___script_"]["tracks"][0]["values"])
    np.testing.assert_allclose(ys.reshape(-1, 3)[:, 1], 0.1 * np.arange(len(q)), atol=1e-6)
    assert "/meshcat/apf3d/ee_marker" not in clips


def test_long_path_is_subsampled_and_fast(panda_models, tmp_path):
    model, col, _ = panda_models
    q = interpolate(Q_START, Q_END, 1000)
    start = time.perf_counter()
    out = viz.record_html_from_model(tmp_path / "long.html", model, col, q, obstacles=obstacles())
    elapsed = time.perf_counter() - start
    assert elapsed < 2.0
    clip = animation(commands(out.read_text()))["animations"][0]["clip"]
    times = floats(clip["tracks"][0]["times"])
    assert len(times) <= viz.MAX_FRAMES
    assert times[0] == 0.0 and times[-1] == pytest.approx(999 / viz.DEFAULT_FPS)


def test_single_configuration(panda_models, tmp_path):
    model, col, _ = panda_models
    out = viz.record_html_from_model(tmp_path / "one.html", model, col, Q_START)
    assert out.is_file()


def test_overwrite_is_atomic(panda_models, tmp_path, monkeypatch):
    model, col, _ = panda_models
    out = tmp_path / "replay.html"
    out.write_text("old")
    q = interpolate(Q_START, Q_END, 3)

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(viz.os, "replace", boom)
    with pytest.raises(OSError):
        viz.record_html_from_model(out, model, col, q)
    assert out.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.html"]
    monkeypatch.undo()
    viz.record_html_from_model(out, model, col, q)
    assert out.read_text().startswith("<!DOCTYPE html>")


def test_invalid_inputs(panda_models, tmp_path):
    model, col, _ = panda_models
    q = interpolate(Q_START, Q_END, 4)
    out = tmp_path / "x.html"
    with pytest.raises(DimensionMismatch):
        viz.record_html_from_model(out, model, col, q[:, :5])
    with pytest.raises(DimensionMismatch):
        viz.record_html_from_model(out, model, col, q, t=[0.0, 1.0])
    with pytest.raises(InvalidParameter):
        viz.record_html_from_model(out, model, col, q, t=[0.0, 2.0, 1.0, 3.0])
    with pytest.raises(FrameNotFound):
        viz.record_html_from_model(out, model, col, q, end_effector="no_such_frame")
    with pytest.raises(InvalidParameter):
        bad = [("o", coal.Sphere(0.1), se3(0, 0, 0), (1.0, 0.0))]
        viz.record_html_from_model(out, model, col, q, obstacles=bad)
    with pytest.raises(DimensionMismatch):
        viz.record_html_from_model(out, model, col, q, control_points=[[]])
    with pytest.raises(DimensionMismatch):
        one = [("o", coal.Sphere(0.1), se3(1, 0, 0), (1.0, 0.0, 0.0))]
        viz.record_html_from_model(out, model, col, q, obstacles=one, obstacle_placements=[[]])
    with pytest.raises(DimensionMismatch):
        viz.record_html_from_model(out, model, col, q, goal_position=[0.0, 1.0])
    with pytest.raises(InvalidParameter):
        viz.record_html_from_model(out, model, col, q, max_frames=1)
    assert not out.exists()


def test_recording_never_starts_a_server(panda_models, tmp_path, monkeypatch):
    model, col, _ = panda_models

    def forbidden(*args, **kwargs):
        raise AssertionError("a server or subprocess was started")

    monkeypatch.setattr(viz.meshcat.visualizer, "ViewerWindow", forbidden)
    monkeypatch.setattr(subprocess, "Popen", forbidden)
    viz.record_html_from_model(tmp_path / "r.html", model, col, interpolate(Q_START, Q_END, 3))


# --------------------------------------------------------------------------- helpers


def test_sanitize_and_unique_names():
    assert viz.sanitize_name(EVIL) == "_script_alert_1___script_"
    assert viz.sanitize_name("") == "unnamed"
    assert viz._unique_names(["a b", "a/b", "a_b"]) == ["a_b", "a_b_2", "a_b_3"]


def test_fit_camera_sees_all_points():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.5, -0.5, 0.0], [0.8, 0.5, 1.2], size=(200, 3))
    target, eye = viz.fit_camera(pts, (1.0, -0.7, 0.6))
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = pts - eye
    depth = rel @ fwd
    half = np.tan(np.radians(viz.CAMERA_FOV_DEG) / 2)
    u, v = rel @ right / depth / half, rel @ up / depth / half
    assert np.all(depth > 0) and np.abs(u).max() <= 1.0 and np.abs(v).max() <= 1.0
    assert max(np.abs(u).max(), np.abs(v).max()) > 0.8  # and fills the view
    assert abs(u.max() + u.min()) < 0.1 and abs(v.max() + v.min()) < 0.1  # centred


def test_stl_normals_are_recomputed():
    tri = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype="<f4")
    binary = b"x" * 80 + struct.pack("<I", 1) + np.zeros(3, "<f4").tobytes()
    binary += tri.tobytes() + b"\0\0"
    ascii_stl = b"solid s\nfacet normal 0 0 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n"
    ascii_stl += b"vertex 0 1 0\nendloop\nendfacet\nendsolid s\n"
    for data in (binary, ascii_stl):
        out = viz._stl_with_normals(data)
        assert len(out) == 84 + 50
        np.testing.assert_allclose(np.frombuffer(out, "<f4", 3, 84), [0, 0, 1])
        np.testing.assert_allclose(viz._stl_triangles(out), tri)


# --------------------------------------------------------------------------- live viewer


def test_live_viewer_construction_starts_nothing(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("nothing may start at construction")

    monkeypatch.setattr(subprocess, "Popen", forbidden)
    monkeypatch.setattr(viz.meshcat, "Visualizer", forbidden)
    v = live.LiveViewer()
    assert not v.started and v.url is None and v.host == "127.0.0.1"
    cmd = v.server_command()
    assert cmd[-2:] == ["127.0.0.1", ""] and "_serve_main" in cmd[-3]
    assert live.LiveViewer(port=7123).server_command()[-1] == "7123"
    v.close()  # closing a never-started viewer is fine
    with pytest.raises(InvalidParameter):
        v.animate(np.zeros((2, 7)))  # show() first


def test_live_viewer_refuses_public_hosts():
    for host in ("0.0.0.0", "192.168.1.10", "example.org", "::", "::1"):
        with pytest.raises(InvalidParameter):
            live.LiveViewer(host=host)
    assert live.LiveViewer(host="0.0.0.0", allow_remote=True).host == "0.0.0.0"
    assert live.LiveViewer(host="127.0.0.2").host == "127.0.0.2"
    assert live.LiveViewer(host="localhost").host == "localhost"
    with pytest.raises(InvalidParameter):
        live.LiveViewer(port=70000)


def test_local_bridge_listens_on_its_host_only(monkeypatch):
    import tornado.web

    calls = []
    monkeypatch.setattr(
        tornado.web.Application,
        "listen",
        lambda self, port, address=None, **kw: calls.append((port, address)),
    )
    bridge_cls = live._local_bridge_class()
    fake = bridge_cls.__new__(bridge_cls)  # no __init__: no socket is bound
    fake.host = "127.0.0.1"
    app = bridge_cls.make_app(fake)
    app.listen(7000)  # what meshcat's bridge calls, without an address
    assert calls == [(7000, "127.0.0.1")]


# --------------------------------------------------------------------------- apf3d results


@pytest.fixture(scope="module")
def table_result():
    scene = load_scene(SCENES / "panda_table.toml")
    return scene, plan(scene)


def clips_of(text: str) -> dict[str, dict]:
    return {a["path"]: a["clip"] for a in animation(commands(text))["animations"]}


def test_record_html_of_a_result(table_result, tmp_path):
    scene, result = table_result
    out = viz.record_html(result, scene, tmp_path / "table.html")
    text = out.read_text()
    assert "<title>apf3d: panda_table (panda, success)</title>" in text
    assert out.stat().st_size < 2_000_000
    cmds = commands(text)
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert {"/meshcat/apf3d/obstacles/table", "/meshcat/apf3d/obstacles/ball"} <= objects
    assert not any("control_points" in p for p in objects)
    goal = [c for c in cmds if c["type"] == "set_transform" and c["path"] == "/meshcat/apf3d/goal"]
    np.testing.assert_allclose(np.reshape(goal[0]["matrix"], (4, 4))[3, :3],
                               scene.robot.end_effector_position(scene.goal.q), atol=1e-6)
    times = floats(clips_of(text)["/meshcat/apf3d/ee_marker"]["tracks"][0]["times"])
    np.testing.assert_allclose(times, result.t, rtol=1e-5)  # the planner clock
    assert not any(p.startswith("/meshcat/apf3d/obstacles/") for p in clips_of(text))  # static


def test_record_html_times(table_result, tmp_path):
    scene, result = table_result
    n = len(result.path)
    out = viz.record_html(result, scene, tmp_path / "slow.html", t=np.linspace(0.0, 9.0, n))
    times = floats(clips_of(out.read_text())["/meshcat/apf3d/ee_marker"]["tracks"][0]["times"])
    assert times[-1] == pytest.approx(9.0)
    untimed = dataclasses.replace(result, t=np.zeros(0))  # e.g. a result without a clock
    out = viz.record_html(untimed, scene, tmp_path / "untimed.html")
    times = floats(clips_of(out.read_text())["/meshcat/apf3d/ee_marker"]["tracks"][0]["times"])
    assert times[-1] == pytest.approx((n - 1) / viz.DEFAULT_FPS, rel=1e-5)
    with pytest.raises(DimensionMismatch):
        viz.record_html(result, scene, tmp_path / "bad.html", t=[0.0, 1.0])


def test_record_html_moves_the_moving_obstacles(tmp_path):
    scene = load_scene(SCENES / "panda_thrown_ball.toml")
    (ball,) = scene.obstacles
    assert ball.is_moving
    result = plan(scene)
    out = viz.record_html(result, scene, tmp_path / "ball.html", control_points=True)
    clips = clips_of(out.read_text())
    track = clips["/meshcat/apf3d/obstacles/ball"]["tracks"][0]
    times = floats(track["times"])
    np.testing.assert_allclose(times, result.t, rtol=1e-5, atol=1e-6)
    positions = floats(track["values"]).reshape(-1, 3)
    expected = np.array([ball.placement_at(t).translation for t in result.t])
    np.testing.assert_allclose(positions, expected, atol=1e-5)  # 1 m/s along -y
    assert np.ptp(positions[:, 1]) > 0.5
    # the nearest-point segments follow the ball too: segment lengths are the clearances
    slots = [p for p in clips if p.startswith("/meshcat/apf3d/control_points/")]
    n = len(result.path)
    lengths = np.stack([floats(clips[p]["tracks"][2]["values"]).reshape(n, 3)[:, 1]
                        for p in slots])
    visible = np.array([clips[p]["tracks"][4]["values"] for p in slots], dtype=bool)
    shortest = np.where(visible, lengths, np.inf).min(axis=0)
    close = result.clearance < 0.1
    np.testing.assert_allclose(shortest[close], result.clearance[close], atol=2e-4)


def test_show_scene_moving_obstacle(tmp_path):
    scene = load_scene(SCENES / "ur5_swinging_bar.toml")
    (bar,) = scene.obstacles
    out = viz.show_scene(scene, tmp_path / "bar.html")
    clips = clips_of(out.read_text())
    quats = floats(clips["/meshcat/apf3d/obstacles/bar"]["tracks"][1]["values"]).reshape(-1, 4)
    expected = [pin.Quaternion(bar.placement_at(t).rotation).coeffs() for t in range(4)]
    for got, want in zip(quats, expected, strict=True):
        assert abs(np.dot(got, want)) == pytest.approx(1.0, abs=1e-5)  # q and -q: same turn


def test_record_html_with_control_points(table_result, tmp_path):
    scene, result = table_result
    plain = viz.record_html(result, scene, tmp_path / "plain.html")
    start = time.perf_counter()
    out = viz.record_html(result, scene, tmp_path / "cp.html", control_points=True)
    assert time.perf_counter() - start < 5.0
    size, extra = out.stat().st_size, out.stat().st_size - plain.stat().st_size
    assert size < 3_000_000 and 0 < extra < 1_000_000, (size, extra)
    clips = clips_of(out.read_text())
    slots = sorted(p for p in clips if p.startswith("/meshcat/apf3d/control_points/"))
    assert slots and all(p.endswith("/<object>") for p in slots)
    n = len(result.path)  # short path: every row is a keyframe
    lengths = np.stack([floats(clips[p]["tracks"][2]["values"]).reshape(n, 3)[:, 1]
                        for p in slots])
    visible = np.array([clips[p]["tracks"][4]["values"] for p in slots], dtype=bool)
    # the shortest visible segment of a row is the row's clearance (inside the influence)
    shortest = np.where(visible, lengths, np.inf).min(axis=0)
    close = result.clearance < 0.1
    assert close.any()
    np.testing.assert_allclose(shortest[close], result.clearance[close], atol=2e-4)


def test_show_scene_position_goal(tmp_path):
    scene = load_scene(SCENES / "ur5_window.toml")
    assert scene.goal.q is None
    out = viz.show_scene(scene, tmp_path / "window.html")
    text = out.read_text()
    assert out.stat().st_size < 2_000_000 and "apf3d scene: ur5_window (ur5)" in text
    cmds = commands(text)
    objects = {c["path"] for c in cmds if c["type"] == "set_object"}
    assert "/meshcat/apf3d/trail" not in objects  # no motion, no trail
    assert {f"/meshcat/apf3d/obstacles/{o.name}" for o in scene.obstacles} <= objects
    (goal,) = [c for c in cmds
               if c["type"] == "set_transform" and c["path"] == "/meshcat/apf3d/goal"]
    np.testing.assert_allclose(np.reshape(goal["matrix"], (4, 4))[3, :3], scene.goal.position)
    for clip in clips_of(text).values():  # a single pose: the start
        assert len(floats(clip["tracks"][0]["times"])) == 1


def test_show_scene_joint_goal(panda, tmp_path):
    scene = load_scene(SCENES / "panda_table.toml")
    out = viz.show_scene(scene, tmp_path / "table.html")
    text = out.read_text()
    cmds = commands(text)
    (goal,) = [c for c in cmds
               if c["type"] == "set_transform" and c["path"] == "/meshcat/apf3d/goal"]
    np.testing.assert_allclose(np.reshape(goal["matrix"], (4, 4))[3, :3],
                               panda.end_effector_position(scene.goal.q), atol=1e-6)
    clips = clips_of(text)
    robot = [p for p in clips if p.startswith("/meshcat/apf3d/robot/")]
    assert len(robot) == scene.robot.collision_model.ngeoms
    # start, start, goal, goal at t = 0, 1, 2, 3 s: the arm holds, moves, holds
    hand = next(p for p in robot if "hand" in p)
    pos = floats(clips[hand]["tracks"][0]["values"]).reshape(-1, 3)
    np.testing.assert_allclose(floats(clips[hand]["tracks"][0]["times"]), [0, 1, 2, 3])
    np.testing.assert_allclose(pos[0], pos[1])
    np.testing.assert_allclose(pos[2], pos[3])
    assert np.linalg.norm(pos[2] - pos[0]) > 0.1


def test_floor_under_the_base_and_a_legend(panda_replay, panda_models, tmp_path):
    """A thin floor box with its top at z = 0 (the Panda's base) covering the framed scene,
    and a legend naming the goal marker, the trail, the clearance colours and the floor."""
    _, text, _ = panda_replay
    cmds = commands(text)
    (floor,) = [c for c in cmds
                if c["type"] == "set_object" and c["path"] == "/meshcat/apf3d/floor"]
    geometry = floor["object"]["geometries"][0]
    assert geometry["type"] == "BoxGeometry"
    size = np.array([geometry["width"], geometry["height"], geometry["depth"]])
    (pose,) = [c for c in cmds if c["type"] == "set_transform"
               and c["path"] == "/meshcat/apf3d/floor"]
    centre = np.array(pose["matrix"], dtype=float).reshape(4, 4).T[:3, 3]
    top = centre[2] + size[2] / 2
    assert -0.005 < top <= 0.0 and size[2] < 0.02  # at the base, thin
    assert np.all(size[:2] > 1.0)  # wider than the Panda's reach over this path
    legend = re.search(r'<div id="apf3d-legend">(.*?)</div>\n', text).group(1)
    for label, colour in [("goal", "#1acc33"), ("end-effector trail", "#ff7f0e"),
                          ("clearance 0 mm (red) to 200 mm (green)", "#ff0000"),
                          ("floor (z = 0.00 m)", "")]:
        assert label in legend and colour in legend, (label, legend)
    model, col, _ = panda_models
    out = viz.record_html_from_model(tmp_path / "bare.html", model, col, [Q_START], trail=False,
                                     floor=False)
    bare = out.read_text()
    assert "/meshcat/apf3d/floor" not in [c.get("path") for c in commands(bare)]
    assert 'id="apf3d-legend"' not in bare  # nothing drawn that needs a key


# --------------------------------------------------------------------------- point clouds


def cloud_points(text: str) -> dict[str, np.ndarray]:
    """The drawn points (N, 3) of each cloud node of a replay."""
    out = {}
    for c in commands(text):
        if c["type"] == "set_object" and c["path"].startswith("/meshcat/apf3d/clouds/"):
            assert c["object"]["object"]["type"] == "Points"
            position = c["object"]["geometries"][0]["data"]["attributes"]["position"]
            out[c["path"]] = floats(position["array"]).reshape(-1, 3)
    return out


def test_replay_of_the_depth_scene_draws_its_cloud(tmp_path):
    scene = load_scene(SCENES / "panda_depth.toml")
    (camera,) = scene.obstacles
    out = viz.record_html(plan(scene), scene, tmp_path / "depth.html")
    (drawn,) = cloud_points(out.read_text()).values()
    assert list(cloud_points(out.read_text())) == ["/meshcat/apf3d/clouds/camera"]
    assert 1000 < len(drawn) <= viz.MAX_CLOUD_POINTS < len(camera.points)  # downsampled
    lo, hi = camera.points.min(axis=0), camera.points.max(axis=0)
    assert np.all(drawn >= lo - 1e-6) and np.all(drawn <= hi + 1e-6)  # voxel centroids


def test_small_cloud_is_drawn_whole_and_obstacles_stay(tmp_path):
    base = load_scene(SCENES / "panda_table.toml")
    table, ball = base.obstacles
    pts = np.random.default_rng(3).uniform(-1.0, 1.0, (500, 3)) * table.half_extents \
        + table.position
    cloud = Obstacle.point_cloud(pts, name=EVIL)
    scene = dataclasses.replace(base, obstacles=(cloud, ball))
    text = viz.show_scene(scene, tmp_path / "small.html").read_text()
    (drawn,) = cloud_points(text).values()
    np.testing.assert_allclose(drawn, pts.astype(np.float32))
    assert EVIL not in text
    objects = {c["path"] for c in commands(text) if c["type"] == "set_object"}
    assert "/meshcat/apf3d/obstacles/ball" in objects  # the primitives are drawn as before


def test_replay_of_a_100k_point_scene(tmp_path):
    """The table of panda_table as a 100k-point scan: at most MAX_CLOUD_POINTS drawn; the
    replay grows by less than 300 kB over the same replay with the primitive table (measured
    1.25 MB against 1.08 MB: README)."""
    base = load_scene(SCENES / "panda_table.toml")
    table, ball = base.obstacles
    pts = box_surface(table.half_extents, 0.00465) + table.position
    assert len(pts) >= 100_000
    scene = dataclasses.replace(base, obstacles=(Obstacle.point_cloud(pts, name="scan"), ball))
    result = plan(scene)
    assert result.success
    out = viz.record_html(result, scene, tmp_path / "scan.html")
    (drawn,) = cloud_points(out.read_text()).values()
    assert 1000 < len(drawn) <= viz.MAX_CLOUD_POINTS
    primitive = viz.record_html(result, base, tmp_path / "primitive.html")
    assert out.stat().st_size - primitive.stat().st_size < 300_000
    assert out.stat().st_size < 2_000_000


def test_cli_plan_html_of_the_depth_scene(tmp_path):
    done = subprocess.run([sys.executable, "-m", "apf3d.cli", "plan",
                           str(SCENES / "panda_depth.toml"), "--html", "depth.html"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "success: True" in done.stdout
    text = (tmp_path / "depth.html").read_text()
    assert "<title>apf3d: panda_depth (panda, success)</title>" in text
    assert list(cloud_points(text)) == ["/meshcat/apf3d/clouds/camera"]
