"""Matplotlib figures (optional extra ``apf3d[plot]``): runs, joint angles, the paper's figures.

* :func:`plot_result`: clearance, potential, goal distance and joint angles of any run, with the
  local-minimum detections (red lines) and the non-APF segments (shaded) marked.
* :func:`plot_planar_run`: the paper's Fig. 6-8 for the planar arm (end-effector trajectory and
  whole-arm sweep).
* :func:`plot_cspace_map`: the paper's Fig. 1 and 5, a C-space obstacle map over two joints
  (the others held at their start values), computed on the exact collision geometry, with a
  planned path overlaid.
* :func:`plot_potential_surfaces`: the paper's Fig. 3 and 4, the attractive, repulsive and total
  potential of a single point over a workspace grid, as 3D surfaces.

matplotlib is imported lazily so the core never needs it; figures are drawn with the
non-interactive Agg backend (in a Jupyter kernel the notebook's inline backend is kept) and
saved to a file when ``out`` is given (the figure is then closed).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from apf3d.exceptions import Apf3dError, InvalidParameter
from apf3d.problems.scene import Scene
from apf3d.result import PlanResult

#: Cell values of :class:`CSpaceMap.grid`.
FREE, OBSTACLE, SELF_COLLISION = 0, 1, 2

_SEGMENT_COLORS = {"connect": "tab:blue", "escape": "tab:orange", "join": "tab:purple"}


def _in_jupyter_kernel() -> bool:
    ipython = sys.modules.get("IPython")
    if ipython is None:
        return False
    shell = ipython.get_ipython()
    return shell is not None and getattr(shell, "kernel", None) is not None


def _pyplot() -> Any:
    try:
        import matplotlib

        if not _in_jupyter_kernel():
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise Apf3dError("plots need matplotlib: pip install 'apf3d[plot]'") from exc
    return plt


def _save(fig: Any, out: str | os.PathLike[str] | None) -> Any:
    if out is not None:
        fig.savefig(out, dpi=110, bbox_inches="tight")
        _pyplot().close(fig)
    return fig


# ---------------------------------------------------------------------- any run
def event_rows(result: PlanResult) -> list[int]:
    """The path row of each local-minimum detection of ``result.events``.

    An event stores the configuration at the detection, which is a row of the path, unless a
    later backtrack (random walk) cut that row away: then the nearest row is given.
    """
    return [row for row, _ in _event_marks(result)]


def _event_marks(result: PlanResult) -> list[tuple[int, bool]]:
    """(row, exact) of each event: exact is False when the row was cut by a backtrack."""
    marks: list[tuple[int, bool]] = []
    if not len(result.path):
        return marks
    for event in result.events:
        dist = np.max(np.abs(result.path - np.asarray(event.q)[None, :]), axis=1)
        row = int(np.argmin(dist))
        marks.append((row, bool(dist[row] <= 1e-9)))
    return marks


def _segment_kind(name: str) -> str:
    return name.split(":", 1)[0]


def plot_result(result: PlanResult, scene: Scene | None = None,
                out: str | os.PathLike[str] | None = None) -> Any:
    """Clearance, potential and goal distance per row, and joint angles against their limits.

    Local-minimum detections (``result.events``) are red vertical lines, labelled with the
    escape strategy that was tried; segments that are not plain descent (``connect``,
    ``escape:*``) are shaded.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    rows = np.arange(len(result.path))
    axes[0, 0].plot(rows, 1000 * np.minimum(result.clearance, 1.0))
    axes[0, 0].set(title="minimum clearance", xlabel="path row", ylabel="mm")
    axes[0, 1].plot(rows, result.potential)
    axes[0, 1].set(title="total potential", xlabel="path row")
    axes[1, 0].plot(rows, result.goal_distance)
    axes[1, 0].set(title="goal distance", xlabel="path row",
                   ylabel="rad (joint goal) / m (position goal)")
    marks = _event_marks(result)
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        labelled: set[str] = set()
        for row, exact in marks:
            key = "local minimum" if exact else "local minimum (cut by a backtrack)"
            ax.axvline(row, color="red", alpha=0.6, lw=1.0, ls="-" if exact else "--",
                       label=key if key not in labelled else None)
            labelled.add(key)
        for name, first, last in result.segments:
            kind = _segment_kind(name)
            if kind == "apf":
                continue
            ax.axvspan(first, last, color=_SEGMENT_COLORS.get(kind, "tab:green"), alpha=0.12,
                       label=name if name not in labelled else None)
            labelled.add(name)
        if labelled and ax is not axes[1, 0]:  # the goal-distance panel has the annotations
            ax.legend(fontsize=7, loc="best")
    for (row, _), event in zip(marks, result.events, strict=True):
        axes[1, 0].annotate(f"{event.kind}: {event.strategy}" if event.strategy else event.kind,
                            (row, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -4),
                            textcoords="offset points", fontsize=6, color="red", rotation=90,
                            va="top")
    _joint_panel(axes[1, 1], result, scene)
    escapes = f", {len(result.events)} local minima" if result.events else ""
    fig.suptitle(f"{result.scene}: {result.status.value}, success={result.success}{escapes}")
    fig.tight_layout()
    return _save(fig, out)


def _joint_panel(ax: Any, result: PlanResult, scene: Scene | None) -> None:
    rows = np.arange(len(result.path))
    for j in range(result.path.shape[1]):
        label = result.joint_names[j] if j < len(result.joint_names) else f"q{j}"
        line = ax.plot(rows, result.path[:, j], lw=1, label=label)[0]
        if scene is not None:
            for limit in (scene.robot.lower[j], scene.robot.upper[j]):
                ax.axhline(limit, color=line.get_color(), ls=":", lw=0.7)
    ax.set(title="joint angles and limits (dotted)", xlabel="path row", ylabel="rad")
    ax.legend(fontsize=6, ncol=2)


# ---------------------------------------------------------------------- planar runs
def _arm_points(scene: Scene, q: np.ndarray) -> np.ndarray:
    """World positions of the joint origins and the end effector of a planar arm."""
    import pinocchio as pin

    model = scene.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    pts = [data.oMi[j].translation for j in range(1, model.njoints)]
    pts.append(data.oMf[scene.robot.end_effector_id].translation)
    return np.array(pts)


def _draw_obstacles(ax: Any, scene: Scene, names: set[str] | None = None,
                    t: float = 0.0) -> None:
    """The obstacles' outlines in the xy plane (moving ones at time ``t``)."""
    import matplotlib.patches as patches

    for obs in scene.obstacles:
        if names is not None and obs.name not in names:
            continue
        place = _placement(obs, t)
        x, y = place.translation[:2]
        if obs.type in ("sphere", "cylinder", "capsule"):
            ax.add_patch(patches.Circle((x, y), obs.radius, color="0.4", alpha=0.8))
        elif obs.type == "box":
            hx, hy = obs.half_extents[:2]
            rot = place.rotation
            yaw = float(np.degrees(np.arctan2(rot[1, 0], rot[0, 0])))
            ax.add_patch(patches.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, angle=yaw,
                                           rotation_point="center", color="0.4"))


def _planar_limits(scene: Scene, arms: np.ndarray, pad: float = 0.2
                   ) -> tuple[tuple[float, float], tuple[float, float]]:
    """The paper's frame (x -1..2.7, y -1.5..2.7), grown to hold the arm, goal and obstacles."""
    pts = [arms.reshape(-1, 3)[:, :2], np.array([[-1.0 + pad, -1.5 + pad], [2.7 - pad, 2.7 - pad]])]
    if scene.goal.position is not None:
        pts.append(np.asarray(scene.goal.position, dtype=float)[None, :2])
    for obs in scene.obstacles:
        size = obs.radius if obs.type != "box" else float(np.linalg.norm(obs.half_extents[:2]))
        pts.append(np.array([obs.position[:2] - size, obs.position[:2] + size]))
    allp = np.concatenate(pts)
    lo, hi = allp.min(0) - pad, allp.max(0) + pad
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def plot_planar_run(result: PlanResult, scene: Scene,
                    out: str | os.PathLike[str] | None = None, every: int = 0) -> Any:
    """The paper's Fig. 6-8 for a planar run: (a) end-effector trajectory, (b) whole-arm sweep."""
    plt = _pyplot()
    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(11, 5.2))
    arms = np.array([_arm_points(scene, q) for q in result.path])
    every = every or max(1, len(arms) // 25)
    xlim, ylim = _planar_limits(scene, arms)
    for ax in (ax_a, ax_b):
        _draw_obstacles(ax, scene)
        if scene.goal.position is not None:
            ax.plot(*scene.goal.position[:2], "r*", ms=14, label="goal")
        ax.set_aspect("equal")
        ax.set(xlim=xlim, ylim=ylim, xlabel="x (m)", ylabel="y (m)")
        ax.grid(alpha=0.3)
    ax_a.plot(arms[:, -1, 0], arms[:, -1, 1], "b.-", ms=2, lw=0.8, label="end effector")
    marks = event_rows(result)
    if marks:
        ax_a.plot(arms[marks, -1, 0], arms[marks, -1, 1], "rx", ms=9, mew=2,
                  label="local minimum")
    ax_a.set_title("(a) end-effector trajectory")
    ax_a.legend(loc="best", fontsize=8)
    colors = plt.cm.viridis(np.linspace(0, 1, len(arms[::every]) + 1))
    for arm, color in zip([*arms[::every], arms[-1]], colors, strict=False):
        ax_b.plot(np.r_[0.0, arm[:, 0]], np.r_[0.0, arm[:, 1]], "-o", color=color, ms=2, lw=1)
    ax_b.set_title("(b) whole-arm sweep (dark = start)")
    fig.suptitle(f"{scene.name}: {result.status.value}, min clearance "
                 f"{1000 * result.min_clearance:.0f} mm, {len(result.path)} rows")
    fig.tight_layout()
    return _save(fig, out)


# ---------------------------------------------------------------------- C-space (Fig. 1, 5)
@dataclass(frozen=True)
class CSpaceMap:
    """A C-space obstacle map over two joints.

    Attributes:
        joints: the two joint indices (columns of a configuration).
        values: the sampled angles (rad) of each of the two joints, shapes (n0,) and (n1,).
        grid: (n1, n0) cell values, ``grid[i1, i0]`` for ``values[1][i1], values[0][i0]``:
            :data:`FREE`, :data:`OBSTACLE` (robot-obstacle collision) or
            :data:`SELF_COLLISION`.
        q_fixed: the configuration the other joints are held at (rad).
    """

    joints: tuple[int, int]
    values: tuple[np.ndarray, np.ndarray]
    grid: np.ndarray
    q_fixed: np.ndarray

    def cell(self, q: np.ndarray) -> int:
        """The value of the cell nearest to ``q`` (only the two mapped joints are used)."""
        i0 = int(np.argmin(np.abs(self.values[0] - q[self.joints[0]])))
        i1 = int(np.argmin(np.abs(self.values[1] - q[self.joints[1]])))
        return int(self.grid[i1, i0])

    @property
    def free_fraction(self) -> float:
        """Share of the free cells."""
        return float(np.mean(self.grid == FREE))


def _joint_range(scene: Scene, j: int) -> tuple[float, float]:
    lo, hi = float(scene.robot.lower[j]), float(scene.robot.upper[j])
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi - lo > 1e3:
        return -np.pi, np.pi
    return lo, hi


def cspace_map(scene: Scene, joints: Sequence[int] = (0, 1), resolution: int = 120,
               q_fixed: np.ndarray | None = None, self_collision: bool = True,
               t: float = 0.0) -> CSpaceMap:
    """Sample the C-space obstacles over two joints with the exact collision checker.

    Args:
        scene: the scene (robot and obstacles).
        joints: the two joints to map (indices into the configuration).
        resolution: cells per joint, over the joint limits ([-pi, pi] for unlimited joints).
        q_fixed: the configuration of the other joints (default ``scene.start``).
        self_collision: also mark self-collisions.
        t: time (s) at which moving obstacles are placed.
    """
    from apf3d.collision.validate import CollisionChecker

    j0, j1 = (int(j) for j in joints)
    nq = scene.robot.nq
    if len(tuple(joints)) != 2 or j0 == j1 or not (0 <= j0 < nq and 0 <= j1 < nq):
        raise InvalidParameter(f"joints must be two different indices in 0..{nq - 1}, "
                               f"got {tuple(joints)}")
    if int(resolution) < 2:
        raise InvalidParameter(f"resolution must be at least 2, got {resolution}")
    base = np.array(scene.start if q_fixed is None else q_fixed, dtype=float)
    a = np.linspace(*_joint_range(scene, j0), int(resolution))
    b = np.linspace(*_joint_range(scene, j1), int(resolution))
    checker = CollisionChecker(scene.robot, scene.obstacles, self_collision=self_collision)
    checker.set_time(float(t))
    grid = np.zeros((len(b), len(a)), dtype=np.int8)
    q = base.copy()
    for i1, v1 in enumerate(b):
        q[j1] = v1
        for i0, v0 in enumerate(a):
            q[j0] = v0
            hit = checker.first_collision(q)
            if hit is not None:
                grid[i1, i0] = SELF_COLLISION if hit[2] else OBSTACLE
    return CSpaceMap((j0, j1), (a, b), grid, base)


def plot_cspace_map(scene: Scene, joints: Sequence[int] = (0, 1), resolution: int = 120,
                    out: str | os.PathLike[str] | None = None, result: PlanResult | None = None,
                    *, cmap: CSpaceMap | None = None, t: float = 0.0) -> Any:
    """The paper's Fig. 1 and 5: C-space obstacles over two joints, the path overlaid.

    The other joints are held at their start values; a planned path (``result``) is drawn as
    its projection on the two joints, with its start, its end, the goal (joint goals) and the
    local-minimum detections. Where the path also moves the other joints, the map is only the
    slice through the start.

    Args:
        scene: the scene.
        joints: the two joints to map.
        resolution: cells per joint (see :func:`cspace_map`).
        out: PNG file to write.
        result: a planning result to overlay.
        cmap: a precomputed :func:`cspace_map` (then ``joints``, ``resolution`` and ``t`` are
            unused).
        t: time (s) at which moving obstacles are placed.
    """
    plt = _pyplot()
    from matplotlib.colors import ListedColormap

    m = cmap if cmap is not None else cspace_map(scene, joints, resolution, t=t)
    j0, j1 = m.joints
    a, b = m.values
    fig, ax = plt.subplots(figsize=(6.4, 5.8))
    colors = ListedColormap(["white", "0.35", "lightsteelblue"])
    ax.imshow(m.grid, origin="lower", cmap=colors, vmin=0, vmax=2, interpolation="nearest",
              extent=(a[0], a[-1], b[0], b[-1]), aspect="auto")
    names = scene.robot.joint_names
    ax.set(xlabel=f"{names[j0]} (rad)", ylabel=f"{names[j1]} (rad)",
           xlim=(a[0], a[-1]), ylim=(b[0], b[-1]))
    ax.plot(scene.start[j0], scene.start[j1], "o", color="tab:green", ms=9, label="start")
    if scene.goal.q is not None:
        ax.plot(scene.goal.q[j0], scene.goal.q[j1], "*", color="tab:red", ms=14, label="goal")
    if result is not None and len(result.path):
        _overlay_path(ax, result, j0, j1)
    held = [f"{names[k]}={m.q_fixed[k]:.2f}" for k in range(scene.robot.nq) if k not in (j0, j1)]
    ax.set_title(f"{scene.name}: C-space obstacles (dark; self-collision light)\n"
                 + (f"held: {', '.join(held)}" if held else ""), fontsize=10)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    return _save(fig, out)


def _overlay_path(ax: Any, result: PlanResult, j0: int, j1: int) -> None:
    path = result.path
    ax.plot(path[:, j0], path[:, j1], "-", color="tab:blue", lw=1.5, label="path")
    for name, first, last in result.segments:
        kind = _segment_kind(name)
        if kind != "apf":
            ax.plot(path[first:last + 1, j0], path[first:last + 1, j1], "-", lw=2.5,
                    color=_SEGMENT_COLORS.get(kind, "tab:green"), alpha=0.8)
    end_style = "s" if result.reached else "X"
    ax.plot(path[-1, j0], path[-1, j1], end_style, color="black", ms=8,
            label=f"end ({result.status.value})")
    marks = event_rows(result)
    if marks:
        ax.plot(path[marks, j0], path[marks, j1], "x", color="red", ms=10, mew=2,
                label="local minimum")


# ---------------------------------------------------------------------- potentials (Fig. 3, 4)
@dataclass(frozen=True)
class PotentialGrid:
    """Potentials of a single point over a horizontal workspace grid.

    Attributes:
        x: (nx,) grid x coordinates (m).
        y: (ny,) grid y coordinates (m).
        z: height of the slice (m).
        attractive: (ny, nx) attractive potential (eq. 1, conic far away).
        repulsive: (ny, nx) repulsive potential (eq. 5, summed over the obstacles), unclipped.
        force: (ny, nx, 2) net force in the plane (eq. 9-10).
        goal: (3,) the goal point.
        obstacles: names of the obstacles that cross the plane (the others are left out).
        t: time (s) at which moving obstacles were placed.
    """

    x: np.ndarray
    y: np.ndarray
    z: float
    attractive: np.ndarray
    repulsive: np.ndarray
    force: np.ndarray
    goal: np.ndarray
    obstacles: tuple[str, ...] = ()
    t: float = 0.0

    @property
    def total(self) -> np.ndarray:
        """The total potential (eq. 8)."""
        return self.attractive + self.repulsive


def _placement(obs: Any, t: float) -> Any:
    return obs.placement_at(t) if getattr(obs, "is_moving", False) else obs.placement


def _z_range(obs: Any, place: Any) -> tuple[float, float]:
    """Vertical extent (m) of an obstacle at ``place``, from its placed bounding box."""
    shape = obs.geometry()
    shape.computeLocalAABB()
    lo, hi = np.asarray(shape.aabb_local.min_), np.asarray(shape.aabb_local.max_)
    signs = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)], dtype=float)
    z = (lo + signs * (hi - lo)) @ np.asarray(place.rotation)[2] + float(place.translation[2])
    return float(z.min()), float(z.max())


def _outline_radius(obs: Any, z: float, centre_z: float) -> float:
    """Radius (m) of a round obstacle's outline in the plane at height ``z``."""
    if obs.type == "sphere":
        dz = float(z - centre_z)
        return float(np.sqrt(max(obs.radius**2 - dz**2, 0.0)))
    return float(obs.radius)


def _obstacle_distance_2d(obs: Any, place: Any, p: np.ndarray, z: float = 0.0
                          ) -> tuple[float, np.ndarray] | None:
    """Signed distance (m) in the plane from ``p`` (2,) to an obstacle's outline (the obstacle
    at ``place``), and the unit vector from the obstacle towards ``p`` (circles for round
    shapes, rectangles for boxes)."""
    centre = np.asarray(place.translation, dtype=float)
    c = centre[:2]
    if obs.type in ("sphere", "cylinder", "capsule"):
        v = p - c
        n = float(np.linalg.norm(v))
        radius = _outline_radius(obs, z, float(centre[2]))
        return n - radius, (v / n if n > 1e-12 else np.array([1.0, 0.0]))
    if obs.type == "box":
        rot = place.rotation
        yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        cs, sn = np.cos(yaw), np.sin(yaw)
        r = np.array([[cs, -sn], [sn, cs]])
        local = r.T @ (p - c)
        h = np.asarray(obs.half_extents[:2], dtype=float)
        excess = np.abs(local) - h
        outside = np.maximum(excess, 0.0)
        dist = float(np.linalg.norm(outside) + min(float(excess.max()), 0.0))
        if dist > 0:
            g = np.sign(local) * outside
        else:
            k = int(np.argmax(excess))
            g = np.zeros(2)
            g[k] = np.sign(local[k]) or 1.0
        g = r @ (g / max(float(np.linalg.norm(g)), 1e-12))
        return dist, g
    return None  # meshes are left out of the planar picture


def _goal_point(scene: Scene) -> np.ndarray:
    if scene.goal.position is not None:
        return np.asarray(scene.goal.position, dtype=float)
    assert scene.goal.q is not None  # a goal is a position or a configuration
    return scene.robot.end_effector_position(scene.goal.q)


def _default_extent(scene: Scene, goal: np.ndarray, pad: float = 0.5
                    ) -> tuple[float, float, float, float]:
    corners = [goal[:2], np.zeros(2), scene.robot.end_effector_position(scene.start)[:2]]
    for obs in scene.obstacles:
        size = obs.radius if obs.type != "box" else float(np.linalg.norm(obs.half_extents[:2]))
        corners += [obs.position[:2] - size, obs.position[:2] + size]
    pts = np.array(corners)
    lo, hi = pts.min(0) - pad, pts.max(0) + pad
    return float(lo[0]), float(hi[0]), float(lo[1]), float(hi[1])


def potential_grid(scene: Scene, resolution: int = 80,
                   extent: Sequence[float] | None = None, *,
                   influence_distance: float | None = None,
                   repulsive_gain: float | None = None, t: float = 0.0) -> PotentialGrid:
    """The potentials of one point over the plane ``z = goal z`` (the paper's Fig. 3 and 4).

    The point is attracted to the goal (the end effector's goal position for joint goals) with
    :func:`apf3d.planning.fields.attractive` and repelled by every obstacle that crosses the plane
    with :func:`apf3d.planning.fields.repulsive`, the obstacles being their outlines in the plane
    (circles for spheres, cylinders and capsules; rectangles for boxes; meshes are left out). Gains
    come from the scene's planner options unless given.

    Args:
        scene: the scene.
        resolution: grid cells along each axis.
        extent: ``(xmin, xmax, ymin, ymax)`` (m); default around the goal, obstacles and arm.
        influence_distance: Q* (m), default the scene's.
        repulsive_gain: K_rep, default the scene's.
        t: time (s) at which moving obstacles are placed.
    """
    from apf3d.planning import fields
    from apf3d.planning.apf import PlannerOptions

    if int(resolution) < 2:
        raise InvalidParameter(f"resolution must be at least 2, got {resolution}")
    opts = PlannerOptions.from_mapping(scene.planner) if scene.planner else PlannerOptions()
    q_star = opts.influence_distance if influence_distance is None else float(influence_distance)
    k_rep = opts.repulsive_gain if repulsive_gain is None else float(repulsive_gain)
    goal = _goal_point(scene)
    x0, x1, y0, y1 = _default_extent(scene, goal) if extent is None else extent
    xs, ys = np.linspace(x0, x1, int(resolution)), np.linspace(y0, y1, int(resolution))
    z = float(goal[2])
    placed = [(o, _placement(o, float(t))) for o in scene.obstacles if o.type != "mesh"]
    placed = [(o, pl) for o, pl in placed if _z_range(o, pl)[0] <= z <= _z_range(o, pl)[1]]
    u_att = np.zeros((len(ys), len(xs)))
    u_rep = np.zeros_like(u_att)
    force = np.zeros((len(ys), len(xs), 2))
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            p = np.array([x, y])
            f_att, u_att[iy, ix] = fields.attractive(
                np.array([[x - goal[0], y - goal[1], 0.0]]), opts.attractive_gain,
                opts.conic_distance)
            force[iy, ix] = f_att[0, :2]
            near = [d for d in (_obstacle_distance_2d(o, pl, p, z) for o, pl in placed) if d]
            if near:
                dist = np.array([d for d, _ in near])
                mag, u_rep[iy, ix] = fields.repulsive(dist, k_rep, q_star)
                force[iy, ix] += np.sum(mag[:, None] * np.array([g for _, g in near]), axis=0)
    return PotentialGrid(xs, ys, z, u_att, u_rep, force, goal, tuple(o.name for o, _ in placed),
                         float(t))


def plot_potential_surfaces(scene: Scene, out: str | os.PathLike[str] | None = None,
                            resolution: int = 80, extent: Sequence[float] | None = None, *,
                            cap: float | None = None, influence_distance: float | None = None,
                            repulsive_gain: float | None = None, t: float = 0.0,
                            grid: PotentialGrid | None = None) -> Any:
    """The paper's Fig. 3 and 4: attractive, repulsive and total potential of a single point.

    Three 3D surfaces over the workspace grid of :func:`potential_grid`, and a top view of the
    total potential with the direction of the net force (eq. 9-10). The repulsion grows without
    bound at the obstacles, so it is clipped at ``cap`` (default: the largest attractive value
    on the grid) for display. Moving obstacles are placed at time ``t`` (s); ``grid`` is a
    precomputed :func:`potential_grid`.
    """
    plt = _pyplot()
    g = grid if grid is not None else potential_grid(
        scene, resolution, extent, influence_distance=influence_distance,
        repulsive_gain=repulsive_gain, t=t)
    top = float(np.max(g.attractive)) if cap is None else float(cap)
    rep = np.minimum(g.repulsive, top)
    total = g.attractive + rep
    xx, yy = np.meshgrid(g.x, g.y)
    fig = plt.figure(figsize=(16, 4.6))
    panels = (("attractive (eq. 1)", g.attractive, "Blues"),
              ("repulsive (eq. 5, clipped)", rep, "Reds"),
              ("total (eq. 8)", total, "viridis"))
    for k, (title, values, colormap) in enumerate(panels):
        ax = fig.add_subplot(1, 4, k + 1, projection="3d")
        ax.plot_surface(xx, yy, values, cmap=colormap, linewidth=0, antialiased=False,
                        rcount=50, ccount=50)
        ax.set(title=title, xlabel="x (m)", ylabel="y (m)")
        ax.view_init(elev=35, azim=-60)
    ax = fig.add_subplot(1, 4, 4)
    ax.contourf(xx, yy, total, levels=30, cmap="viridis")
    step = max(1, len(g.x) // 20)
    f = g.force[::step, ::step]
    norm = np.maximum(np.linalg.norm(f, axis=2), 1e-12)
    ax.quiver(xx[::step, ::step], yy[::step, ::step], f[..., 0] / norm, f[..., 1] / norm,
              color="white", scale=28, width=0.004)
    _draw_obstacles(ax, scene, names=set(g.obstacles), t=g.t)
    ax.plot(g.goal[0], g.goal[1], "r*", ms=14)
    ax.set_aspect("equal")
    ax.set(title="total and net force direction", xlabel="x (m)", ylabel="y (m)",
           xlim=(g.x[0], g.x[-1]), ylim=(g.y[0], g.y[-1]))
    fig.suptitle(f"{scene.name}: potentials of one point at z = {g.z:.2f} m "
                 f"(goal {np.round(g.goal[:2], 2).tolist()})")
    fig.tight_layout()
    return _save(fig, out)


def plot_sweep(report: dict[str, Any], out: str | os.PathLike[str] | None = None) -> Any:
    """The ``apf3d sweep`` comparison: solved % (left) and median / p95 planning time (right)
    per setting of a SWEEP.json document (``report["settings"]``)."""
    plt = _pyplot()
    rows = report["settings"]
    names = list(rows[0]["options"]) if rows else []
    labels = ["\n".join(str(s["options"].get(k)) for k in names) for s in rows]
    x = np.arange(len(rows))
    fig, (left, right) = plt.subplots(1, 2, figsize=(max(8.0, 1.6 * len(rows)), 4.2))
    left.bar(x, [s["summary"]["solved_pct"] for s in rows], color="tab:green")
    left.set_ylabel("solved %")
    left.set_ylim(0, 105)
    ms = [[np.nan if s["summary"][k] is None else 1000 * s["summary"][k] for s in rows]
          for k in ("median_time_s", "p95_time_s")]
    right.bar(x - 0.2, ms[0], width=0.4, label="median")
    right.bar(x + 0.2, ms[1], width=0.4, label="p95")
    right.set_ylabel("planning time of the solved problems (ms)")
    right.legend()
    for ax in (left, right):
        ax.set_xticks(x, labels, fontsize=8)
        ax.set_xlabel(" / ".join(names))
    fig.suptitle(f"apf3d sweep: {report['planner']}")
    fig.tight_layout()
    return _save(fig, out)


__all__ = ["FREE", "OBSTACLE", "SELF_COLLISION", "CSpaceMap", "PotentialGrid", "cspace_map",
           "event_rows", "plot_cspace_map", "plot_planar_run", "plot_potential_surfaces",
           "plot_result", "plot_sweep", "potential_grid"]
