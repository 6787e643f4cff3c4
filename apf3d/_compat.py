"""Old import paths of the flat layout (apf3d 0.1), kept for one release with a DeprecationWarning.

``import apf3d.planner`` (and ``from apf3d.planner import plan``) gives a module whose public names
are looked up in the modules they moved to (CHANGELOG, "Moved"); the first use of each old module
warns once. Private names did not move with a promise and are not served.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import types
import warnings
from typing import Any

#: old module -> the modules that now hold its public names, searched in order.
MOVED: dict[str, tuple[str, ...]] = {
    "apf3d.meshes": ("apf3d.geometry.meshes",),
    "apf3d.kinematics": ("apf3d.geometry.kinematics",),
    "apf3d.gjk": ("apf3d.geometry.gjk",),
    "apf3d.robot": ("apf3d.robots.robot",),
    "apf3d.scene": ("apf3d.problems.scene", "apf3d.problems.loading", "apf3d.geometry.obstacle",
                    "apf3d.problems.checks"),
    "apf3d.mbm_import": ("apf3d.problems.mbm_import",),
    "apf3d.distance": ("apf3d.collision.distance", "apf3d.options"),
    "apf3d.validate": ("apf3d.collision.validate", "apf3d.problems.checks"),
    "apf3d.fields": ("apf3d.planning.fields",),
    "apf3d.escape": ("apf3d.planning.escape", "apf3d.options"),
    "apf3d.planner": ("apf3d.planning.apf", "apf3d.planning.potential", "apf3d.planning.segments",
                      "apf3d.options"),
    "apf3d.sampling": ("apf3d.planning.rrtconnect", "apf3d.planning.shortcut",
                       "apf3d.planning.segments", "apf3d.result"),
    "apf3d.hybrid": ("apf3d.planning.hybrid",),
    "apf3d.reactive": ("apf3d.planning.reactive",),
    "apf3d.postprocess": ("apf3d.trajectory.smoothing", "apf3d.tools.trajectory_bench"),
    "apf3d.visualization": ("apf3d.viz.replay", "apf3d.viz.live"),
    "apf3d.plots": ("apf3d.viz.plots",),
    "apf3d.bench": ("apf3d.tools.bench",),
    "apf3d.stress": ("apf3d.tools.stress",),
    "apf3d.profile": ("apf3d.tools.step_profile",),
}


class _MovedModule(types.ModuleType):
    """Stands at an old path; serves the public names of the new modules."""

    def __init__(self, name: str, targets: tuple[str, ...]) -> None:
        super().__init__(name, f"Moved: {name} is now {', '.join(targets)}.")
        self._targets = targets
        self._warned = False

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("_"):
            raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r}")
        if not self._warned:
            self._warned = True
            warnings.warn(f"{self.__name__} moved to {self._targets[0]}: import from there "
                          f"(the old path goes away in apf3d 0.3)", DeprecationWarning,
                          stacklevel=2)
        for target in self._targets:
            try:
                module = importlib.import_module(target)
            except ModuleNotFoundError:
                continue
            if hasattr(module, attr):
                return getattr(module, attr)
        raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r} "
                             f"(looked in {', '.join(self._targets)})")


class _Loader(importlib.abc.Loader):
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return _MovedModule(spec.name, MOVED[spec.name])

    def exec_module(self, module: types.ModuleType) -> None:
        return None


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname: str, path: Any = None, target: Any = None
                  ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in MOVED:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Loader())


def install() -> None:
    """Put the finder of the old paths on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.append(_Finder())
