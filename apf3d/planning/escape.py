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
                                        "random_walk": RandomWalk}
    out = []
    for name in names:
        if name not in table:
            raise InvalidParameter(f"unknown escape strategy {name!r}; valid: "
                                   f"{', '.join(ESCAPE_STRATEGIES)}")
        out.append(table[name]())
    return out
