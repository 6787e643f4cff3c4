"""apf3d.geometry.paths: the one segment sampler gives exactly the configurations, counts and
orders of the copies it replaced (literal copies of the old code below), and the path helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from apf3d.exceptions import DimensionMismatch, InvalidParameter
from apf3d.geometry.paths import (
    check_path,
    dense_samples,
    drop_duplicate_rows,
    sample_order,
    samples_pass,
    segment_point,
    segment_steps,
    step_counts,
)
from apf3d.result import path_length


# ---------------------------------------------------------------------- the old code, verbatim
def old_dense(path, resolution):  # collision/validate.py _dense
    yield 0, path[0], 0.0
    for i in range(1, len(path)):
        delta = path[i] - path[i - 1]
        n = max(1, int(np.ceil(np.max(np.abs(delta)) / resolution - 1e-9)))
        for k in range(1, n + 1):
            yield i, path[i - 1] + delta * (k / n), k / n


def old_segment_samples(qa, qb, resolution):  # planning/potential.py
    return max(1, int(np.ceil(np.max(np.abs(qb - qa)) / resolution)))


def old_potential_order(n):  # planning/potential.py _bisection_order (indices 0..n-1)
    order = [n - 1]
    seen = {n - 1}
    step = n
    while step > 1:
        step = max(1, step // 2)
        for k in range(step - 1, n, step):
            if k not in seen:
                seen.add(k)
                order.append(k)
    return order


def old_rrt_steps(delta, resolution):  # planning/rrtconnect.py _steps
    return max(1, int(np.ceil(np.max(np.abs(delta)) / resolution - 1e-9)))


def old_rrt_order(n):  # planning/rrtconnect.py _bisection_order (interior 1..n-1, BFS)
    order = []
    intervals = [(0, n)]
    while intervals:
        nxt = []
        for lo, hi in intervals:
            if hi - lo < 2:
                continue
            mid = (lo + hi) // 2
            order.append(mid)
            nxt.append((lo, mid))
            nxt.append((mid, hi))
        intervals = nxt
    return tuple(order)


def old_subdivide(path, max_step):  # planning/rrtconnect.py subdivide
    rows = [path[0]]
    for i in range(1, len(path)):
        delta = path[i] - path[i - 1]
        n = max(1, int(np.ceil(np.max(np.abs(delta)) / max_step - 1e-9)))
        rows.extend(path[i - 1] + delta * (k / n) for k in range(1, n))
        rows.append(path[i])
    return np.array(rows)


def old_segment_rows(qa, qb, max_step):  # planning/apf.py _segment_rows (static obstacles)
    n = max(1, int(np.ceil(np.max(np.abs(qb - qa)) / max_step)))
    return [qa + (qb - qa) * ((k + 1) / n) for k in range(n)]


def old_rrt_drop(path):  # planning/rrtconnect.py _drop_duplicates
    rows = [path[0].copy()]
    for q in path[1:]:
        if not np.array_equal(q, rows[-1]):
            rows.append(q.copy())
    if len(rows) == 1 and len(path) > 1:
        rows.append(path[-1].copy())
    return np.array(rows)


def old_smoothing_drop(path, tol=1e-9):  # trajectory/smoothing.py _drop_duplicates
    keep = [0]
    for i in range(1, len(path)):
        if np.linalg.norm(path[i] - path[keep[-1]]) > tol:
            keep.append(i)
    if len(path) > 1 and keep[-1] != len(path) - 1:
        if len(keep) > 1:
            keep[-1] = len(path) - 1
        else:
            keep.append(len(path) - 1)
    return path[keep]


def old_timing_drop(path, tol=1e-9):  # trajectory/timing.py _remove_duplicates
    keep = [0]
    for i in range(1, path.shape[0]):
        if np.linalg.norm(path[i] - path[keep[-1]]) > tol:
            keep.append(i)
    if keep[-1] != path.shape[0] - 1:
        if len(keep) > 1:
            keep[-1] = path.shape[0] - 1
    return path[keep]


# ---------------------------------------------------------------------- segments
def _segments(seed: int = 0, count: int = 60) -> list[tuple[np.ndarray, np.ndarray]]:
    """Random segments, and segments a hair longer than a whole number of steps (0.07 / 0.01
    is 7.000000000000001: there the slack of the exact checks matters)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        qa = rng.uniform(-3.0, 3.0, 7)
        out.append((qa, qa + rng.uniform(-0.6, 0.6, 7) * rng.uniform(0.0, 1.0)))
    for length in (0.05, 0.07, 0.1, 0.3, 1e-12, 0.0):
        qa = rng.uniform(-1.0, 1.0, 7)
        qb = qa.copy()
        qb[3] += length
        out.append((qa, qb))
    return out


@pytest.mark.parametrize("resolution", [0.01, 0.005, 0.05, 0.1])
def test_counts_and_configurations_equal_the_old_formulas(resolution):
    for qa, qb in _segments():
        n_exact = segment_steps(qa, qb, resolution)
        assert n_exact == old_rrt_steps(qb - qa, resolution)
        n_apf = segment_steps(qa, qb, resolution, slack=0.0)
        assert n_apf == old_segment_samples(qa, qb, resolution)
        for k in range(1, n_exact + 1):  # rrtconnect: qa + delta * (k / n)
            new = segment_point(qa, qb, k, n_exact)
            assert new.dtype == np.float64
            np.testing.assert_array_equal(new, qa + (qb - qa) * (k / n_exact))
        for k in range(n_apf):  # potential: qa + (qb - qa) * ((k + 1) / n)
            np.testing.assert_array_equal(segment_point(qa, qb, k + 1, n_apf),
                                          qa + (qb - qa) * ((k + 1) / n_apf))
        new_rows = [segment_point(qa, qb, k, n_apf) for k in range(1, n_apf + 1)]
        for a, b in zip(new_rows, old_segment_rows(qa, qb, resolution), strict=True):
            np.testing.assert_array_equal(a, b)


def test_the_slack_is_what_tells_the_two_counts_apart():
    qa = np.zeros(3)
    qb = np.array([0.0, 0.07, 0.0])
    assert segment_steps(qa, qb, 0.01) == 7
    assert segment_steps(qa, qb, 0.01, slack=0.0) == 8


@pytest.mark.parametrize("resolution", [0.01, 0.003, 0.05])
def test_dense_samples_equal_the_old_dense(resolution):
    rng = np.random.default_rng(1)
    for _ in range(5):
        path = np.cumsum(rng.uniform(-0.1, 0.1, (12, 7)), axis=0)
        path[4] = path[3]  # a zero step
        new, old = list(dense_samples(path, resolution)), list(old_dense(path, resolution))
        assert len(new) == len(old)
        for (i, q, f), (i0, q0, f0) in zip(new, old, strict=True):
            assert i == i0 and f == f0
            np.testing.assert_array_equal(q, q0)
        deltas = np.max(np.abs(np.diff(path, axis=0)), axis=1)
        assert 1 + float(np.sum(step_counts(deltas, resolution))) == len(new)


def test_subdivide_equals_the_old_subdivide():
    pytest.importorskip("coal")
    from apf3d.planning.shortcut import subdivide

    rng = np.random.default_rng(2)
    for step in (0.1, 0.07, 0.01):
        path = np.cumsum(rng.uniform(-0.5, 0.5, (9, 6)), axis=0)
        np.testing.assert_array_equal(subdivide(path, step), old_subdivide(path, step))


@pytest.mark.parametrize("n", [*range(1, 70), 128, 255, 1000])
def test_sample_order_is_the_planner_order_and_covers_the_old_rrt_samples(n):
    # the APF's segment check visits exactly the samples it always did, in the same order
    assert sample_order(n) == tuple(k + 1 for k in old_potential_order(n))
    # the exact checks (RRTConnect, shortcut, smooth) check the same samples as before; only
    # the order of the interior ones changed (the answer of an all-free check cannot)
    assert sorted(sample_order(n, end_first=False)[:-1]) == sorted(old_rrt_order(n))
    assert sample_order(n, end_first=False)[-1] == n
    assert sample_order(n)[0] == n


def test_samples_pass_gives_blocks_in_order_and_stops_at_the_first_rejection():
    seen: list[tuple[int, ...]] = []

    def ok(ks):
        seen.append(tuple(ks))
        return 5 not in ks  # the second block (12, 6, 3, 9 | 1, 2, 4, 5 | ...)

    assert not samples_pass(12, ok, block=4)
    assert [k for b in seen for k in b] == list(sample_order(12)[:8])
    assert all(len(b) == 4 for b in seen)
    seen.clear()
    assert samples_pass(5, lambda ks: seen.append(tuple(ks)) is None, end_first=False)
    assert seen == [(k,) for k in sample_order(5, end_first=False)]


# ---------------------------------------------------------------------- rows
def _paths_with_repeats() -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    q = rng.uniform(-1, 1, 4)
    out = [q[None, :], np.array([q, q]), np.array([q, q, q]), np.array([q, q + 1e-12, q])]
    for _ in range(20):
        p = np.cumsum(rng.uniform(-0.1, 0.1, (10, 4)), axis=0)
        for i in rng.integers(1, 10, 4):
            p[i] = p[i - 1] + (rng.uniform(-1e-10, 1e-10, 4) if i % 2 else 0.0)
        out.append(p)
    return out


def test_drop_duplicate_rows_equals_each_old_copy():
    for p in _paths_with_repeats():
        np.testing.assert_array_equal(drop_duplicate_rows(p, 0.0, keep_pair=True),
                                      old_rrt_drop(p))
        np.testing.assert_array_equal(drop_duplicate_rows(p, 1e-9, keep_pair=True),
                                      old_smoothing_drop(p))
        np.testing.assert_array_equal(drop_duplicate_rows(p, 1e-9), old_timing_drop(p))


def test_path_length():
    path = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]])
    assert path_length(path) == 6.0
    assert path_length(path[:1]) == 0.0
    with pytest.raises(DimensionMismatch, match=r"path must have shape \(N, nq\)"):
        path_length(np.zeros(3))


@pytest.mark.parametrize(("path", "nq", "error", "match"), [
    (np.zeros(3), 3, DimensionMismatch, r"path must have shape \(N, 3\), got \(3,\)"),
    (np.zeros((0, 3)), None, DimensionMismatch, r"path must have shape \(N, nq\), got \(0, 3\)"),
    (np.zeros((2, 0)), None, DimensionMismatch, r"got \(2, 0\)"),
    (np.zeros((2, 4)), 3, DimensionMismatch, r"got \(2, 4\)"),
    ("abc", 3, InvalidParameter, r"path must be a numeric array of shape \(N, 3\), got 'abc'"),
    ([[0.0, 1.0], [0.0]], None, InvalidParameter, r"path must be a numeric array"),
    ([[10**400, 0.0]], None, InvalidParameter, r"path must be a numeric array"),
    ([[0.0, 0.0], [math.inf, 0.0]], 2, InvalidParameter,
     r"path has non-finite values, first path\[1, 0\]=inf"),
])
def test_check_path_errors(path, nq, error, match):
    with pytest.raises(error, match=match):
        check_path(path, nq)


def test_check_path_copies_and_names_its_argument():
    rows = np.zeros((2, 3))
    out = check_path(rows, 3)
    assert out is not rows and out.dtype == np.float64
    np.testing.assert_array_equal(out, rows)
    with pytest.raises(DimensionMismatch, match=r"q_path must have shape \(N, 3\)"):
        check_path(np.zeros(3), 3, "q_path")
