"""Straight joint-space segments checked against the planner's distance model: free when no
sample comes closer than a margin (:class:`SegmentChecker`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from apf3d.collision.distance import DistanceQuery
from apf3d.geometry.paths import samples_pass, segment_point, segment_steps

__all__ = ["SCREEN_BLOCK", "SegmentChecker"]

#: Samples of a straight segment per compiled broad-phase call (:meth:`SegmentChecker.is_free`).
SCREEN_BLOCK = 16


@dataclass(frozen=True, eq=False)
class SegmentChecker:
    """Checks straight segments with a distance query (the planner's fast model, not the judge).

    Attributes:
        distance: the distance query (moved to every sample it checks).
        dt: the clock tick between two samples with moving obstacles (s).
    """

    distance: DistanceQuery
    dt: float = 0.0

    def is_free(self, qa: np.ndarray, qb: np.ndarray, resolution: float,
                t0: float | None = None, margin: float = 0.0) -> bool:
        """True when no sample of the straight segment, every ``resolution`` (rad, the samples
        ``k = 1..n`` of :func:`apf3d.geometry.paths.segment_steps` with ``slack=0.0``), brings
        a pair closer than ``margin`` (m).

        With moving obstacles and ``t0`` given, sample ``k`` is checked at ``t0 + k dt``
        (each sample becomes a path row). The samples go coarse to fine
        (:func:`apf3d.geometry.paths.sample_order`), so a collision usually ends the check
        early. With static obstacles a compiled broad phase screens blocks of
        :data:`SCREEN_BLOCK` samples first
        (:meth:`~apf3d.collision.distance.DistanceModel.screen_segment`); coal is called only
        where some pair can come within the margin, and stops at the first pair that does.
        """
        n = segment_steps(qa, qb, resolution, slack=0.0)
        dm = self.distance
        dynamic = dm.has_moving_obstacles
        within = margin + 1e-9
        screened = not dynamic and dm.screening

        def block_ok(ks: Sequence[int]) -> bool:
            count = dm.screen_segment(qa, qb, n, np.array(ks) - 1, within) if screened else None
            for j, k in enumerate(ks):
                if count is not None and count[j] == 0:
                    continue
                if t0 is not None and dynamic:
                    dm.set_time(t0 + k * self.dt)
                dm.update(segment_point(qa, qb, k, n))
                if dm.any_within(margin):
                    return False
            return True

        return samples_pass(n, block_ok, end_first=True, block=SCREEN_BLOCK)
