"""The examples run: the reactive loop among primitives (examples/reactive_loop.py) and among a
30 Hz point cloud of a moving ball (examples/reactive_cloud.py), whose clearance is measured
against the true ball."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import apf3d

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def cloud_example() -> ModuleType:
    return load_example("reactive_cloud")


def test_reactive_cloud_reaches_with_positive_true_clearance(cloud_example: ModuleType) -> None:
    run = cloud_example.run()
    assert run.reached and np.isfinite(run.time_to_goal)
    assert run.min_clearance > 0.0
    assert run.sensor_frames == pytest.approx(run.control_steps * 30 / 100, abs=1)


def test_reactive_cloud_ball_is_in_the_way(cloud_example: ModuleType,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A camera that never sees the ball lets the arm hit it: the avoidance is real."""
    far = cloud_example.sphere_surface(cloud_example.BALL_RADIUS, 0.01) + 5.0
    monkeypatch.setattr(cloud_example, "sense",
                        lambda t, speed: apf3d.Obstacle.point_cloud(far, name="camera"))
    assert cloud_example.run().min_clearance < 0.0


def test_reactive_cloud_main_prints_the_measures(cloud_example: ModuleType,
                                                 capsys: pytest.CaptureFixture[str]) -> None:
    run = cloud_example.main(["--speed", "0.6"])
    out = capsys.readouterr().out
    assert run.reached and run.min_clearance > 0
    assert "reached the goal" in out and "minimum clearance to the true ball" in out


@pytest.mark.parametrize("scene", ["panda_thrown_ball.toml", "panda_depth.toml"])
def test_reactive_loop_runs(scene: str) -> None:
    """The primitive example, also on the depth-image scene (a cloud)."""
    done = subprocess.run([sys.executable, str(EXAMPLES / "reactive_loop.py"), "--scene",
                           str(EXAMPLES.parent / "scenes" / scene)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("reached the goal")
