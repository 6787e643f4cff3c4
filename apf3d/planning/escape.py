"""Local minima: detection, and escape strategies (the paper's section III, and more).

Detection (:class:`MinimumDetector`), besides the paper's criterion b (the moment vanishes,
checked by the planner):

* no progress: the best goal distance has not improved by ``progress_ratio`` within
  ``progress_window`` iterations;
* oscillation: over the window the arm moved a lot (sum of steps) but got nowhere (net
  displacement below ``oscillation_ratio`` of it).

Escapes, each a strategy object tried in a configurable order within an iteration budget:

* :class:`VirtualTarget`: a temporary attractor for the end effector (the paper): candidates are
  the retract point (``approach_distance`` back along the hand's current z axis), the goal's
  approach point (for joint goals: the same distance back along the hand's z axis at the goal)
  and random points around the end effector; the attraction gain is raised so that the
  virtual point's descending gradient exceeds the ascending gradient around the minimum (the
  paper's selection principle). It is released once the end effector reaches it or stalls.
* :class:`VirtualObstacle`: a temporary joint-space repulsor at the minimum that pushes the arm
  out and keeps it from falling back in, for the rest of the run.
* :class:`RandomWalk`: Barraquand-Latombe random walk with backtracking, seeded: collision-free
  random steps, then descent again; a new minimum worse than the best one backtracks (the path
  is cut back to the best minimum).
* :class:`Route`: a workspace route of the hand (:mod:`apf3d.planning.route`: a voxel grid of
  the obstacles' clearance, a wavefront from the goal's hand position) followed by virtual
  targets a look-ahead distance along it (pure pursuit), each released as the hand passes it.

A strategy returns the rows it appends (each straight segment between them collision-free on the
planner's geometry), and may change the field (virtual obstacles) for the rest of the run.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from apf3d.exceptions import InvalidParameter
from apf3d.options import ESCAPE_STRATEGIES
from apf3d.planning.route import (
    BLOCK,
    END_FREE,
    ClearanceGrid,
    arc_lengths,
    clearance_at,
    point_at,
)
from apf3d.planning.segments import SegmentChecker


class Field(Protocol):
    """What a strategy needs of the planner's potential field
    (:class:`~apf3d.planning.potential.PotentialField`)."""

    options: Any
    goal: Any
    lower: np.ndarray
    upper: np.ndarray
    #: the escapes' terms (:class:`~apf3d.planning.potential.EscapeTerms`): ``target``,
    #: ``gain``, ``obstacles``
    escape: Any
    #: the distance query (:class:`~apf3d.collision.distance.DistanceQuery`): its
    #: ``obstacles``
    distance: Any

    @property
    def dynamic(self) -> bool: ...

    def evaluate(self, q: np.ndarray) -> tuple[Any, np.ndarray]: ...

    def step(self, q: np.ndarray, state: Any, scale: float = 1.0) -> np.ndarray: ...

    def end_effector(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


@dataclass
class MinimumDetector:
    """No-progress and oscillation detection over a sliding window of iterations."""

    window: int = 60
    progress_ratio: float = 0.02
    oscillation_ratio: float = 0.1

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the history (after an escape)."""
        self._best = np.inf
        self._best_it = 0
        self._it = 0
        self._qs: deque[np.ndarray] = deque(maxlen=self.window + 1)
        self._travel: deque[float] = deque(maxlen=self.window)

    def update(self, q: np.ndarray, goal_distance: float) -> str | None:
        """Record an accepted step; returns ``"no_progress"``, ``"oscillation"`` or None."""
        self._it += 1
        if self._qs:
            self._travel.append(float(np.linalg.norm(q - self._qs[-1])))
        self._qs.append(q)
        if goal_distance < self._best * (1.0 - self.progress_ratio):
            self._best, self._best_it = goal_distance, self._it
        if self._it - self._best_it >= self.window:
            return "no_progress"
        if len(self._travel) == self.window:
            travel = sum(self._travel)
            net = float(np.linalg.norm(self._qs[-1] - self._qs[0]))
            if travel > 0.1 and net < self.oscillation_ratio * travel:
                return "oscillation"
        return None


@dataclass
class EscapeContext:
    """What a strategy gets: the field, the state, a seeded generator, the descent and the
    straight-segment check (on the field's distances) of its moves."""

    field: Field
    q: np.ndarray
    rng: np.random.Generator
    descend: Callable[[np.ndarray, int], list[np.ndarray]]
    resolution: float
    segments: SegmentChecker


class Strategy:
    """An escape strategy: ``run`` returns the rows to append (possibly empty = failed)."""

    name = "strategy"

    def run(self, ctx: EscapeContext) -> list[np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError


class VirtualTarget(Strategy):
    """A temporary end-effector attractor placed to overcome the gradient around the minimum."""

    name = "virtual_target"

    def __init__(self, radius: float = 0.25, candidates: int = 6, iterations: int = 150,
                 approach_distance: float = 0.15) -> None:
        self.radius = radius
        self.candidates = candidates
        self.iterations = iterations
        self.approach_distance = approach_distance
        self._tried_approach = False

    def _targets(self, ctx: EscapeContext) -> list[np.ndarray]:
        field = ctx.field
        ee, z_axis = field.end_effector(ctx.q)
        # Retract: back the hand out along its own approach axis (out of a shelf or a cage).
        out = [ee - self.approach_distance * z_axis]
        if field.goal.q is not None and not self._tried_approach:
            self._tried_approach = True
            p_goal, z_goal = field.end_effector(field.goal.q)
            out.append(p_goal - self.approach_distance * z_goal)
        dirs = ctx.rng.normal(size=(self.candidates, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        out += [ee + self.radius * d for d in dirs]
        return out

    def run(self, ctx: EscapeContext) -> list[np.ndarray]:
        field = ctx.field
        state, _ = field.evaluate(ctx.q)
        base = float(np.linalg.norm(state.moment))
        for target in self._targets(ctx):
            field.escape.target = target
            # the paper's selection principle: the virtual point's pull must beat the local
            # gradient; with a conic field the pull is K d*, so scale K accordingly.
            field.escape.gain = max(field.options.attractive_gain,
                                    3.0 * base / field.options.conic_distance)
            try:
                rows = ctx.descend(ctx.q, self.iterations)
            finally:
                field.escape.target = None
            if rows and np.max(np.abs(rows[-1] - ctx.q)) > 0.1:
                return rows
        return []


class VirtualObstacle(Strategy):
    """A joint-space repulsor at the minimum, kept for the rest of the run."""

    name = "virtual_obstacle"

    def __init__(self, radius: float = 0.4, gain: float = 0.05, iterations: int = 150,
                 kick: float = 0.05) -> None:
        self.radius = radius
        self.gain = gain
        self.iterations = iterations
        self.kick = kick

    def run(self, ctx: EscapeContext) -> list[np.ndarray]:
        field = ctx.field
        field.escape.obstacles.append((ctx.q.copy(), self.radius, self.gain))
        start = _free_kick(ctx, self.kick)
        if start is None:
            return []
        return [start, *ctx.descend(start, self.iterations)]


class RandomWalk(Strategy):
    """Barraquand-Latombe: a seeded random walk of collision-free steps, then descent."""

    name = "random_walk"

    def __init__(self, steps: int = 8, sigma: float = 0.15, iterations: int = 200) -> None:
        self.steps = steps
        self.sigma = sigma
        self.iterations = iterations

    def run(self, ctx: EscapeContext) -> list[np.ndarray]:
        rows: list[np.ndarray] = []
        q = ctx.q
        for _ in range(self.steps):
            nxt = _free_kick(ctx, self.sigma, q)
            if nxt is not None:
                rows.append(nxt)
                q = nxt
        if not rows:
            return []
        return rows + ctx.descend(q, self.iterations)


class Route(Strategy):
    """Pure pursuit of a workspace route of the hand to the goal's hand position.

    The route (:meth:`~apf3d.planning.route.ClearanceGrid.route`) runs down the wavefront of a
    voxel grid of the scene (built on first use, rebuilt when the hand leaves it); the virtual
    target is put ``lookahead`` m along it beyond the route point nearest to the hand, the
    descent runs ``chunk`` iterations towards it (or until the hand reaches it), and the target
    moves on. It stops ``arrive`` m before the route's end (the goal's attraction takes over
    there) or when the hand no longer advances along the route. When the hand stalls short of
    the target (the repulsion holds it), the target's gain doubles, up to ``max_boost`` times
    the paper's selection rule.
    """

    name = "route"

    def __init__(self, lookahead: float = 0.12, chunk: int = 25, max_chunks: int = 60,
                 arrive: float = 0.08, patience: int = 3, max_boost: float = 16.0) -> None:
        self.lookahead = lookahead
        self.max_boost = max_boost
        self.chunk = chunk
        self.max_chunks = max_chunks
        self.arrive = arrive
        self.patience = patience
        self._grid: ClearanceGrid | None = None
        self._cost: np.ndarray | None = None

    def _goal_point(self, field: Field) -> np.ndarray:
        goal = field.goal
        if goal.q is not None:
            return field.end_effector(goal.q)[0]
        return np.asarray(goal.position, dtype=float)

    def blocked(self, field: Field, q: np.ndarray, spacing: float = 0.02) -> bool:
        """Whether the straight line of the hand from ``q``'s position to the goal's passes
        closer than the route's clearance (:data:`~apf3d.planning.route.BLOCK`) to an obstacle
        (points every ``spacing`` m; none within :data:`~apf3d.planning.route.END_FREE` of its
        ends count)."""
        a, b = field.end_effector(q)[0], self._goal_point(field)
        length = float(np.linalg.norm(b - a))
        if length <= 2 * END_FREE:
            return False
        s = np.linspace(END_FREE, length - END_FREE, max(2, int(length / spacing)))
        pts = a + (s / length)[:, None] * (b - a)
        return bool(clearance_at(field.distance.obstacles, pts).min() < BLOCK)

    def plan_route(self, field: Field, hand: np.ndarray) -> np.ndarray | None:
        """The hand's route (m, (K, 3)) from ``hand`` to the goal's hand position: ``hand``
        first, the goal's hand position last; None when the grid has none."""
        goal = self._goal_point(field)
        if self._grid is None or not self._grid.contains(hand):
            ends = np.array([hand, goal]) if self._grid is None else np.array(
                [hand, goal, self._grid.origin,
                 self._grid.centre(np.array(self._grid.shape) - 1)])
            self._grid = ClearanceGrid.around(field.distance.obstacles, ends)
            self._cost = self._grid.cost_to_go(goal)
        assert self._cost is not None
        chain = self._grid.route(self._cost, hand)
        if chain is None:
            return None
        return np.vstack([hand, chain[1:-1], goal]) if len(chain) > 1 else np.array([hand, goal])

    def run(self, ctx: EscapeContext) -> list[np.ndarray]:
        field = ctx.field
        if field.dynamic:
            return []
        hand, _ = field.end_effector(ctx.q)
        points = self.plan_route(field, hand)
        if points is None:
            return []
        lengths = arc_lengths(points)
        state, _ = field.evaluate(ctx.q)
        base_gain = max(field.options.attractive_gain,
                        3.0 * float(np.linalg.norm(state.moment)) / self.lookahead)
        rows: list[np.ndarray] = []
        q, at, best, idle, boost = ctx.q, 0, -1, 0, 1.0
        try:
            for _ in range(self.max_chunks):
                hand, _ = field.end_effector(q)
                # the nearest route point, never behind the last one
                at += int(np.argmin(np.linalg.norm(points[at:] - hand, axis=1)))
                if lengths[-1] - lengths[at] <= self.arrive:
                    break
                if at > best:
                    best, idle = at, 0
                else:
                    idle += 1
                    if idle >= self.patience:
                        break
                target = point_at(points, lengths, lengths[at] + self.lookahead)
                field.escape.target = target
                field.escape.gain = base_gain * boost
                sub = ctx.descend(q, self.chunk)
                if sub:
                    rows += sub
                    q = sub[-1]
                # held back short of the target: pull harder (the repulsion holds the hand)
                stalled = len(sub) < self.chunk and \
                    np.linalg.norm(field.end_effector(q)[0] - target) > 0.5 * self.lookahead
                boost = min(self.max_boost, 2.0 * boost) if stalled else boost
        finally:
            field.escape.target = None
        if rows and np.max(np.abs(rows[-1] - ctx.q)) > 0.1:
            return rows
        return []


def _free_kick(ctx: EscapeContext, sigma: float, q: np.ndarray | None = None,
               tries: int = 8) -> np.ndarray | None:
    """A random collision-free straight move of scale ``sigma`` (rad) from ``q``."""
    field = ctx.field
    q = ctx.q if q is None else q
    for _ in range(tries):
        cand = np.clip(q + ctx.rng.normal(0.0, sigma, q.shape), field.lower, field.upper)
        if ctx.segments.is_free(q, cand, ctx.resolution):
            return cand
    return None


def make_strategies(names: Sequence[str]) -> list[Strategy]:
    """Strategy objects for names of :data:`ESCAPE_STRATEGIES`."""
    table: dict[str, type[Strategy]] = {"virtual_target": VirtualTarget,
                                        "virtual_obstacle": VirtualObstacle,
                                        "random_walk": RandomWalk, "route": Route}
    out = []
    for name in names:
        if name not in table:
            raise InvalidParameter(f"unknown escape strategy {name!r}; valid: "
                                   f"{', '.join(ESCAPE_STRATEGIES)}")
        out.append(table[name]())
    return out
