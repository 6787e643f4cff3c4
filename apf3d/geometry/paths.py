"""Joint-space polylines: the input check of a path, its duplicate rows, and the one sampler of
straight segments (how many checks, which configurations, in which order) every checker uses."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence

import numpy as np

from apf3d.exceptions import DimensionMismatch, InvalidParameter

#: Slack of the exact checks' step count (:func:`segment_steps`): a segment longer than ``k``
#: steps by less than this fraction of a step is checked in ``k`` steps. The APF counts its own
#: straight segments with ``slack=0.0`` (kept as it always was: the planned paths do not move).
STEP_SLACK = 1e-9


def check_path(path: object, nq: int | None = None, what: str = "path") -> np.ndarray:
    """A path as a new (N, nq) float array, N >= 1, or an error naming ``what``.

    Args:
        path: the rows (anything ``np.array`` turns into numbers; not a string).
        nq: the number of columns required; None: any number >= 1.
        what: the argument's name in the messages.

    Raises:
        InvalidParameter: not numbers, or a non-finite value (the first one is named).
        DimensionMismatch: not of shape (N, nq) with N >= 1.
    """
    cols = "nq" if nq is None else str(nq)
    if isinstance(path, str | bytes):
        raise InvalidParameter(f"{what} must be a numeric array of shape (N, {cols}), "
                               f"got {path!r}")
    try:
        arr = np.array(path, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidParameter(f"{what} must be a numeric array of shape (N, {cols}), "
                               f"got {type(path).__name__}: {exc}") from None
    if arr.ndim != 2 or 0 in arr.shape or (nq is not None and arr.shape[1] != nq):
        raise DimensionMismatch(f"{what} must have shape (N, {cols}), got {arr.shape}")
    finite = np.isfinite(arr)
    if not np.all(finite):
        i, j = (int(v) for v in np.argwhere(~finite)[0])
        raise InvalidParameter(f"{what} has non-finite values, first {what}[{i}, {j}]="
                               f"{float(arr[i, j])!r}")
    return arr


def drop_duplicate_rows(path: np.ndarray, tol: float, *, keep_pair: bool = False) -> np.ndarray:
    """The rows of ``path`` without those within ``tol`` of the previous kept row.

    Args:
        path: (N, nq) rows.
        tol: Euclidean distance (rad) at or below which a row repeats the previous kept one;
            0.0: only exactly equal rows repeat.
        keep_pair: a path whose rows all repeat the first keeps its first and last rows (a
            zero-length segment) instead of collapsing to one row.

    Returns:
        A new array that starts with ``path[0]`` and ends with exactly ``path[-1]`` (the last
        kept row is replaced by it when it repeats that row).
    """
    keep = [0]
    for i in range(1, len(path)):
        repeat = (np.linalg.norm(path[i] - path[keep[-1]]) <= tol if tol > 0
                  else np.array_equal(path[i], path[keep[-1]]))
        if not repeat:
            keep.append(i)
    last = len(path) - 1
    if keep[-1] != last:
        if len(keep) > 1:
            keep[-1] = last  # end exactly at the last row
        elif keep_pair:
            keep.append(last)
    return path[keep]


def step_counts(largest_move: np.ndarray | float, resolution: float,
                slack: float = STEP_SLACK) -> np.ndarray:
    """Checks of straight segments whose largest joint motion is ``largest_move`` (rad, one
    value or an array): ``max(1, ceil(largest_move / resolution - slack))``, as floats (a sum
    of them cannot overflow)."""
    return np.maximum(np.ceil(np.asarray(largest_move, dtype=float) / resolution - slack), 1.0)


def segment_steps(qa: np.ndarray, qb: np.ndarray, resolution: float,
                  slack: float = STEP_SLACK) -> int:
    """Checks ``n`` of the straight segment ``qa -> qb`` so that no joint moves more than
    ``resolution`` (rad) between two of them: the samples ``segment_point(qa, qb, k, n)``,
    ``k = 1..n`` (the end included, the start not)."""
    largest = float(np.max(np.abs(qb - qa)))  # step_counts' arithmetic, without its arrays
    return max(1, math.ceil(largest / resolution - slack))


def segment_point(qa: np.ndarray, qb: np.ndarray, k: int, n: int) -> np.ndarray:
    """Sample ``k`` of ``n`` of the straight segment ``qa -> qb``: ``qa + (qb - qa) (k / n)``."""
    return qa + (qb - qa) * (k / n)


@functools.lru_cache(maxsize=4096)
def sample_order(n: int, end_first: bool = True) -> tuple[int, ...]:
    """The sample numbers ``1..n`` of a segment, coarse to fine, so a collision is found early.

    The end ``n``, then the multiples of ``n // 2``, ``n // 4``, ..., ``1`` not visited yet; with
    ``end_first`` false the end comes last instead (a path row, known to be free).
    """
    order = [n]
    seen = {n}
    step = n
    while step > 1:
        step = max(1, step // 2)
        for k in range(step, n + 1, step):
            if k not in seen:
                seen.add(k)
                order.append(k)
    return tuple(order) if end_first else (*order[1:], n)


def samples_pass(n: int, block_ok: Callable[[Sequence[int]], bool], *, end_first: bool = True,
                 block: int = 1) -> bool:
    """True when ``block_ok`` accepts every sample of a segment of ``n`` samples.

    The sample numbers of :func:`sample_order` are given to ``block_ok`` ``block`` at a time
    (the last block may be shorter); the first block it rejects ends the check.
    """
    order = sample_order(n, end_first)
    return all(block_ok(order[j:j + block]) for j in range(0, len(order), block))


def dense_samples(path: np.ndarray, resolution: float):
    """Yield (row index, configuration, fraction) along ``path``: its first row, then the
    samples ``k = 1..n`` of each segment (:func:`segment_steps`), the fraction ``k / n``."""
    yield 0, path[0], 0.0
    for i in range(1, len(path)):
        n = segment_steps(path[i - 1], path[i], resolution)
        for k in range(1, n + 1):
            yield i, segment_point(path[i - 1], path[i], k, n), k / n
