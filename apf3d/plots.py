"""Matplotlib figures (optional extra ``apf3d[plot]``): runs, joint angles, the paper's figures.

matplotlib is imported lazily so the core never needs it; figures are drawn with the
non-interactive Agg backend and saved to a file when ``out`` is given.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from apf3d.exceptions import Apf3dError
from apf3d.result import PlanResult
from apf3d.scene import Scene


def _pyplot() -> Any:
    try:
        import matplotlib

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


def plot_result(result: PlanResult, scene: Scene | None = None,
                out: str | os.PathLike[str] | None = None) -> Any:
    """Clearance, potential and goal distance per row (escapes marked), and joint angles
    against their limits."""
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
    for ax in (axes[0, 0], axes[0, 1], axes[1, 0]):
        for event in result.events:
            ax.axvline(min(event.iteration, rows[-1]), color="red", alpha=0.4, lw=0.8)
        for name, first, last in result.segments:
            if name != "apf":
                ax.axvspan(first, last, color="green", alpha=0.08)
    _joint_panel(axes[1, 1], result, scene)
    fig.suptitle(f"{result.scene}: {result.status.value}, success={result.success}")
    fig.tight_layout()
    return _save(fig, out)


def _joint_panel(ax: Any, result: PlanResult, scene: Scene | None) -> None:
    rows = np.arange(len(result.path))
    for j in range(result.path.shape[1]):
        line = ax.plot(rows, result.path[:, j], lw=1, label=result.joint_names[j])[0]
        if scene is not None:
            for limit in (scene.robot.lower[j], scene.robot.upper[j]):
                ax.axhline(limit, color=line.get_color(), ls=":", lw=0.7)
    ax.set(title="joint angles and limits (dotted)", xlabel="path row", ylabel="rad")
    ax.legend(fontsize=6, ncol=2)


def _arm_points(scene: Scene, q: np.ndarray) -> np.ndarray:
    """World positions of the joint origins and the end effector of a planar arm."""
    import pinocchio as pin

    model = scene.robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    pts = [data.oMi[j].translation for j in range(1, model.njoints)]
    pts.append(data.oMf[scene.robot.end_effector_id].translation)
    return np.array(pts)


def _draw_obstacles(ax: Any, scene: Scene) -> None:
    import matplotlib.patches as patches

    for obs in scene.obstacles:
        x, y = obs.position[:2]
        if obs.type in ("sphere", "cylinder", "capsule"):
            ax.add_patch(patches.Circle((x, y), obs.radius, color="0.4", alpha=0.8))
        elif obs.type == "box":
            hx, hy = obs.half_extents[:2]
            ax.add_patch(patches.Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, color="0.4"))


def plot_planar_run(result: PlanResult, scene: Scene,
                    out: str | os.PathLike[str] | None = None, every: int = 0) -> Any:
    """The paper's Fig. 6-8 for a planar run: (a) end-effector trajectory, (b) whole-arm sweep."""
    plt = _pyplot()
    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(11, 5.2))
    arms = np.array([_arm_points(scene, q) for q in result.path])
    every = every or max(1, len(arms) // 25)
    for ax in (ax_a, ax_b):
        _draw_obstacles(ax, scene)
        if scene.goal.position is not None:
            ax.plot(*scene.goal.position[:2], "r*", ms=14, label="goal")
        ax.set_aspect("equal")
        ax.set(xlim=(-1.0, 2.7), ylim=(-1.5, 2.7), xlabel="x (m)", ylabel="y (m)")
        ax.grid(alpha=0.3)
    ax_a.plot(arms[:, -1, 0], arms[:, -1, 1], "b.-", ms=2, lw=0.8, label="end effector")
    ax_a.set_title("(a) end-effector trajectory")
    ax_a.legend(loc="lower left", fontsize=8)
    colors = plt.cm.viridis(np.linspace(0, 1, len(arms[::every]) + 1))
    for arm, color in zip([*arms[::every], arms[-1]], colors, strict=False):
        ax_b.plot(np.r_[0.0, arm[:, 0]], np.r_[0.0, arm[:, 1]], "-o", color=color, ms=2, lw=1)
    ax_b.set_title("(b) whole-arm sweep (dark = start)")
    fig.suptitle(f"{scene.name}: {result.status.value}, min clearance "
                 f"{1000 * result.min_clearance:.0f} mm, {len(result.path)} rows")
    fig.tight_layout()
    return _save(fig, out)
