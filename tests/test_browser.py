"""Render recorded replays in headless Chromium and check the pictures.

Two kinds of replays: those of real planning results (``record_html(plan(scene), scene, path)``
for the Panda and the UR5 scenes), paused at two times, and a synthetic slow Panda motion that
checks the autoplay. Skipped when no Chromium is installed, unless the ``CI`` environment
variable is set (then a missing browser is a failure). All http(s) traffic goes to an
unreachable proxy, so the pages can only render if they are truly self-contained.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sysconfig
from pathlib import Path

import coal
import matplotlib.image as mpimg
import numpy as np
import pinocchio as pin
import pytest

from apf3d import load_scene, plan
from apf3d.viz import replay as viz

pytestmark = pytest.mark.slow  # headless Chromium renders replays

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
SHARE = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"
WIDTH, HEIGHT = 1024, 768
DURATION = 60.0
SCENES = Path(__file__).resolve().parent.parent / "scenes"
RESULT_SCENES = ("panda_table", "ur5_pole")


@pytest.fixture(scope="module")
def browser() -> str:
    exe = next((p for p in map(shutil.which, BROWSERS) if p), None)
    if exe is None:
        if os.environ.get("CI"):
            pytest.fail("CI is set but no Chromium/Chrome executable was found")
        pytest.skip("Chromium is not installed (apt-get install chromium)")
    return exe


def chromium_args(exe: str, url: str, png: Path, budget_ms: int, profile: Path,
                  size: tuple[int, int] = (WIDTH, HEIGHT)) -> list[str]:
    return [
        exe, "--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        "--no-first-run", "--proxy-server=http://127.0.0.1:9", f"--user-data-dir={profile}",
        f"--screenshot={png}", f"--window-size={size[0]},{size[1]}",
        f"--virtual-time-budget={budget_ms}", url,
    ]  # fmt: skip


def screenshots(exe: str, tmp: Path, jobs: dict[str, tuple[str, int]],
                size: tuple[int, int] = (WIDTH, HEIGHT)) -> dict[str, np.ndarray]:
    """Take the screenshots ``name -> (url, virtual time budget)``, two at a time.

    Software WebGL renders every frame of the virtual time: a long budget is cheaper in a
    smaller window.
    """
    images: dict[str, np.ndarray] = {}
    names = list(jobs)
    for batch in (names[i : i + 2] for i in range(0, len(names), 2)):
        procs = {}
        for name in batch:
            url, budget = jobs[name]
            png, profile = tmp / f"{name}.png", tmp / f"profile-{name}"
            args = chromium_args(exe, url, png, budget, profile, size)
            procs[name] = (
                png,
                subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE),
            )
        for name, (png, proc) in procs.items():
            _, err = proc.communicate(timeout=180)
            assert png.is_file(), f"no screenshot {name}: {err.decode(errors='replace')[-2000:]}"
            images[name] = mpimg.imread(png)[..., :3]
    return images


def foreground_mask(img: np.ndarray, skip_top: int = 30) -> np.ndarray:
    """Pixels differing from the background (the top rows are left out).

    meshcat's background is a vertical gradient, so every row's background is one colour:
    the row's most frequent colour (the scene covers well under half of any row).
    The top rows (title and the "Open Controls" bar) are ignored.
    """
    rows = np.round(img * 255).astype(np.int32)
    packed = rows[..., 0] << 16 | rows[..., 1] << 8 | rows[..., 2]
    mask = np.zeros(packed.shape, dtype=bool)
    for r in range(skip_top, len(rows)):
        values, counts = np.unique(packed[r], return_counts=True)
        bg = values[np.argmax(counts)]
        bg_rgb = np.array([bg >> 16 & 255, bg >> 8 & 255, bg & 255])
        mask[r] = np.abs(rows[r] - bg_rgb).max(axis=1) > 12
    return mask


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    model, col, _ = pin.buildModelsFromUrdf(
        str(SHARE / "example-robot-data/robots/panda_description/urdf/panda.urdf"),
        package_dirs=[str(SHARE)],
    )
    fingers = [model.getJointId("panda_finger_joint1"), model.getJointId("panda_finger_joint2")]
    q_ref = pin.neutral(model)
    for j in fingers:
        q_ref[model.joints[j].idx_q] = 0.04
    model, col = pin.buildReducedModel(model, col, fingers, q_ref)
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    q1 = np.array([1.6, 0.3, 0.4, -1.2, 0.3, 2.0, 0.2])
    q = q0 + np.linspace(0.0, 1.0, 120)[:, None] * (q1 - q0)
    # A slow 60 s motion: page loading and a busy machine advance the clock of the
    # autoplaying page by a few seconds beyond the virtual-time budget.
    t = np.linspace(0.0, DURATION, len(q))
    obstacles = [
        ("ball", coal.Sphere(0.08), pin.SE3(np.eye(3), np.array([0.45, 0.25, 0.45])), (1, 0, 0)),
    ]
    out = tmp_path_factory.mktemp("browser") / "replay.html"
    viz.record_html_from_model(
        out, model, col, q, obstacles=obstacles, end_effector="panda_hand", t=t
    )
    return out


def check_framing(name: str, img: np.ndarray, size: tuple[int, int] = (WIDTH, HEIGHT)) -> None:
    """The scene covers a real share of the picture, centred, over much of its height."""
    width, height_px = size
    assert img.shape[:2] == (height_px, width)
    mask = foreground_mask(img, skip_top=int(30 * height_px / HEIGHT))
    assert mask.mean() > 0.03, f"{name}: only {mask.mean():.1%} of the pixels show the scene"
    rows, cols = np.nonzero(mask)
    centre = (rows.mean() / height_px, cols.mean() / width)
    assert 0.25 < centre[0] < 0.75 and 0.25 < centre[1] < 0.75, f"{name}: off-centre"
    height = (np.percentile(rows, 99) - np.percentile(rows, 1)) / height_px
    assert height > 0.4, f"{name}: the scene spans only {height:.0%} of the height"


def test_replay_autoplays(browser, replay, tmp_path):
    """Without ``#t=``, the page plays: the virtual time decides the picture."""
    url = replay.resolve().as_uri()
    size = (WIDTH // 2, HEIGHT // 2)
    images = screenshots(
        browser,
        tmp_path,
        {
            "early": (f"{url}#controls=0", 500),
            "late": (f"{url}#controls=0", 10000),
        },
        size,
    )
    for name, img in images.items():
        check_framing(name, img, size)
    changed = np.abs(images["early"] - images["late"]).max(axis=2) > 0.05
    assert changed.mean() > 0.01, "autoplay shows the same picture at two virtual times"


# --------------------------------------------------------------------------- planned results


def robot_pixels(img: np.ndarray, skip_top: int = 30) -> np.ndarray:
    """Bright, unsaturated pixels: the robots' white/grey meshes (the obstacles are a darker
    grey, the background a saturated blue gradient)."""
    body = img[skip_top:]
    return (body.min(axis=2) > 0.7) & (np.ptp(body, axis=2) < 0.12)


@pytest.fixture(scope="module")
def result_shots(browser, tmp_path_factory) -> dict[str, dict[str, np.ndarray]]:
    """For each scene: plan it, record its replay with ``record_html`` (defaults) and take
    screenshots paused at the start and at the end of the motion."""
    tmp = tmp_path_factory.mktemp("results")
    jobs: dict[str, tuple[str, int]] = {}
    for name in RESULT_SCENES:
        scene = load_scene(SCENES / f"{name}.toml")
        result = plan(scene)
        assert result.success, name
        html = viz.record_html(result, scene, tmp / f"{name}.html")
        duration = float(result.t[-1])  # the replay runs on the planner clock
        url = html.resolve().as_uri()
        jobs[f"{name}-start"] = (f"{url}#t=0&controls=0", 1000)
        jobs[f"{name}-end"] = (f"{url}#t={duration:.3f}&controls=0", 1000)
    images = screenshots(browser, tmp, jobs)
    return {name: {"start": images[f"{name}-start"], "end": images[f"{name}-end"]}
            for name in RESULT_SCENES}


@pytest.mark.parametrize("name", RESULT_SCENES)
def test_planned_replay_shows_the_robot_moving(result_shots, name):
    shots = result_shots[name]
    for when, img in shots.items():
        check_framing(f"{name} {when}", img)
        robot = robot_pixels(img)
        assert robot.mean() > 0.004, f"{name} {when}: the robot covers {robot.mean():.2%}"
        rows, cols = np.nonzero(robot)
        span = (np.percentile(rows, 98) - np.percentile(rows, 2)) / HEIGHT
        assert span > 0.1, f"{name} {when}: the robot spans {span:.0%} of the height"
    changed = np.abs(shots["start"] - shots["end"]).max(axis=2) > 0.05
    assert changed.mean() > 0.015, f"{name}: start and end differ in {changed.mean():.1%}"
    rows, _ = np.nonzero(changed)
    assert np.ptp(rows) / HEIGHT > 0.1, f"{name}: only a speck changed"


# --------------------------------------------------------------------------- point clouds


def test_cloud_replay_draws_the_points(browser, tmp_path):
    """The depth scene's replay renders, and its cloud shows: the same replay without the
    cloud differs in a real share of the picture."""
    scene = load_scene(SCENES / "panda_depth.toml")
    result = plan(scene)
    with_cloud = viz.record_html(result, scene, tmp_path / "cloud.html")
    without = viz.record_html(result, dataclasses.replace(scene, obstacles=()),
                              tmp_path / "bare.html")
    jobs = {name: (f"{html.resolve().as_uri()}#t=0&controls=0", 1000)
            for name, html in (("cloud", with_cloud), ("bare", without))}
    images = screenshots(browser, tmp_path, jobs)
    check_framing("cloud", images["cloud"])
    changed = np.abs(images["cloud"] - images["bare"]).max(axis=2) > 0.05
    assert changed.mean() > 0.02, f"the cloud changes only {changed.mean():.1%} of the pixels"
