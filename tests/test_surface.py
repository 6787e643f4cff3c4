"""Tests of apf3d.geometry.surface: samples lie on the surface and cover it at the spacing."""

from __future__ import annotations

import numpy as np
import pytest

from apf3d.exceptions import InvalidParameter
from apf3d.geometry import surface

S = 0.02


def _nearest(samples: np.ndarray, points: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(points[:, None, :] - samples[None, :, :], axis=2)
    return d.min(axis=1)


def _box_dist(p: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Unsigned distance of points to the surface of a box of half extents h."""
    q = np.abs(p) - h
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def _random_on_box(rng: np.random.Generator, h: np.ndarray, n: int) -> np.ndarray:
    p = rng.uniform(-h, h, size=(n, 3))
    k = rng.integers(0, 3, n)
    p[np.arange(n), k] = np.where(rng.random(n) < 0.5, -1.0, 1.0) * h[k]
    return p


def test_box_samples_lie_on_the_surface_and_cover_it() -> None:
    h = np.array([0.1, 0.05, 0.2])
    pts = surface.box_surface(h, S)
    np.testing.assert_allclose(_box_dist(pts, h), 0.0, atol=1e-12)
    rng = np.random.default_rng(0)
    assert _nearest(pts, _random_on_box(rng, h, 300)).max() <= S


@pytest.mark.parametrize("kind", ["sphere", "cylinder", "capsule"])
def test_round_shapes(kind: str) -> None:
    r, length = 0.07, 0.3
    rng = np.random.default_rng(1)
    if kind == "sphere":
        pts = surface.sphere_surface(r, S)
        np.testing.assert_allclose(np.linalg.norm(pts, axis=1), r, atol=1e-12)
        d = rng.normal(size=(300, 3))
        truth = r * d / np.linalg.norm(d, axis=1, keepdims=True)
    else:
        f = surface.cylinder_surface if kind == "cylinder" else surface.capsule_surface
        pts = f(r, length, S)
        a = rng.uniform(0, 2 * np.pi, 300)
        truth = np.column_stack([r * np.cos(a), r * np.sin(a),
                                 rng.uniform(-length / 2, length / 2, 300)])
        if kind == "capsule":  # every sample is r from the segment
            z = np.clip(pts[:, 2], -length / 2, length / 2)
            np.testing.assert_allclose(np.linalg.norm(pts - np.column_stack(
                [0 * z, 0 * z, z]), axis=1), r, atol=1e-12)
    assert _nearest(pts, truth).max() <= S


def test_mesh_samples_cover_each_triangle() -> None:
    v = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.2, 0.1]], dtype=float)
    pts = surface.mesh_surface(v, np.array([[0, 1, 2]]), S)
    rng = np.random.default_rng(2)
    u = rng.random((300, 2))
    u[u.sum(1) > 1] = 1 - u[u.sum(1) > 1]
    truth = v[0] + np.outer(u[:, 0], v[1] - v[0]) + np.outer(u[:, 1], v[2] - v[0])
    assert _nearest(pts, truth).max() <= S
    n = np.cross(v[1] - v[0], v[2] - v[0])
    np.testing.assert_allclose((pts - v[0]) @ n, 0.0, atol=1e-12)


def test_bad_spacing_is_refused() -> None:
    with pytest.raises(InvalidParameter, match="spacing must be a positive"):
        surface.box_surface(np.ones(3), 0.0)
