"""The old flat module paths of apf3d 0.1 keep serving their public names, with a warning."""

from __future__ import annotations

import importlib
import warnings

import pytest

import apf3d
from apf3d._compat import MOVED

#: A public name of each old module, and where it lives now.
SAMPLES = {
    "apf3d.meshes": "convex_hull", "apf3d.kinematics": "Kinematics", "apf3d.gjk": "shape_table",
    "apf3d.robot": "Robot", "apf3d.scene": "load_scene", "apf3d.mbm_import": "convert_mbm",
    "apf3d.distance": "DistanceModel", "apf3d.validate": "validate_path",
    "apf3d.fields": "attractive", "apf3d.escape": "make_strategies", "apf3d.planner": "plan",
    "apf3d.sampling": "plan_rrtconnect", "apf3d.hybrid": "plan_hybrid",
    "apf3d.reactive": "ReactiveController", "apf3d.postprocess": "make_trajectory",
    "apf3d.visualization": "LiveViewer", "apf3d.plots": "plot_result",
    "apf3d.bench": "run_benchmark", "apf3d.stress": "run_stress", "apf3d.profile": "profile_step",
}


def test_every_old_module_has_a_sample() -> None:
    assert set(SAMPLES) == set(MOVED)


@pytest.mark.parametrize("old", sorted(MOVED))
def test_old_path_serves_the_new_object_and_warns(old: str) -> None:
    module = importlib.import_module(old)
    name = SAMPLES[old]
    module._warned = False  # type: ignore[attr-defined]  # it warns once per process
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obj = getattr(module, name)
    new = next(importlib.import_module(t) for t in MOVED[old]
               if hasattr(importlib.import_module(t), name))
    assert obj is getattr(new, name)
    assert any(issubclass(w.category, DeprecationWarning) and old in str(w.message)
               for w in caught)


def test_old_paths_refuse_private_and_unknown_names() -> None:
    module = importlib.import_module("apf3d.planner")
    warnings.simplefilter("ignore", DeprecationWarning)
    with pytest.raises(AttributeError, match="_Descent"):
        module._Descent  # noqa: B018
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        module.nothing  # noqa: B018


def test_potential_field_left_the_top_level_with_a_warning() -> None:
    with pytest.warns(DeprecationWarning, match="apf3d.planning.potential"):
        field = apf3d.PotentialField
    from apf3d.planning.potential import PotentialField

    assert field is PotentialField
