"""Behaviour is unchanged by refactors: the planned paths of every shipped scene and of the golden
problem sets (tests/data/golden_*.json, problem-set/1 problems drawn by the stress generator,
seed 2026) are bit-for-bit those recorded in tests/data/golden_paths.json.

The digests were recorded on 4ea1955, the last commit of the flat layout, before the package was
split into subpackages. A change that is meant to change paths re-records them (and says so in
its commit): ``python tests/test_golden.py --record``.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import apf3d

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden_paths.json"
CASES = [str(p.relative_to(ROOT)) for p in sorted((ROOT / "scenes").glob("*.toml"))] + \
    ["tests/data/golden_panda.json", "tests/data/golden_ur5.json"]


def digest(path: np.ndarray) -> str:
    """SHA-256 of the path's float64 bytes (row-major)."""
    return hashlib.sha256(np.ascontiguousarray(path, dtype=np.float64).tobytes()).hexdigest()


def record_of(scene: apf3d.Scene) -> dict:
    r = apf3d.plan(scene)
    return {"status": r.status.name, "success": bool(r.success), "iterations": int(r.iterations),
            "rows": int(len(r.path)), "sha256": digest(r.path),
            "last": [float.hex(float(x)) for x in r.path[-1]]}


def _keys() -> list[str]:
    return list(json.loads(GOLDEN.read_text()))


def test_every_case_is_recorded() -> None:
    expected = {f"{rel}#{i}" for rel in CASES for i in range(len(apf3d.load_any(ROOT / rel)))}
    assert expected == set(_keys())


@pytest.mark.parametrize("key", _keys())
def test_path_is_bit_identical(key: str) -> None:
    rec = json.loads(GOLDEN.read_text())[key]
    rel, index = key.split("#")
    got = record_of(apf3d.load_any(ROOT / rel)[int(index)])
    assert (got["status"], got["success"], got["iterations"], got["rows"]) == \
        (rec["status"], rec["success"], rec["iterations"], rec["rows"])
    assert got["last"] == rec["last"]
    assert got["sha256"] == rec["sha256"]


if __name__ == "__main__" and "--record" in sys.argv:
    out = {f"{rel}#{i}": record_of(sc) for rel in CASES
           for i, sc in enumerate(apf3d.load_any(ROOT / rel))}
    GOLDEN.write_text(json.dumps(out, indent=1) + "\n")
