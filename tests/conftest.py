"""Session fixtures: robots are immutable, so one of each serves every test."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from apf3d import Robot

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "scenes"


@pytest.fixture(scope="session", autouse=True)
def _hull_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Tests never read or fill the user's cache: a session-wide temporary APF3D_CACHE_DIR."""
    os.environ["APF3D_CACHE_DIR"] = str(tmp_path_factory.mktemp("apf3d-cache"))


@pytest.fixture(scope="session")
def panda() -> Robot:
    return Robot.from_example("panda")


@pytest.fixture(scope="session")
def ur5() -> Robot:
    return Robot.from_example("ur5")


@pytest.fixture(scope="session")
def planar3() -> Robot:
    return Robot.from_example("planar3")
