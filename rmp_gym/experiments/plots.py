"""Figures of the experiments, drawn with matplotlib's Agg canvas (no pyplot, no global
backend switch, so the experiments can run inside any program)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

# Line colours of the controllers (tests look for these pixels in the figures).
COLORS = {
    "clf_potential": "#1f77b4",
    "clf_spiral": "#d62728",
    "clf_sinusoidal": "#2ca02c",
    "gds": "#9467bd",
}
LABELS = {
    "clf_potential": "RMPflow-CLF, potential",
    "clf_spiral": "RMPflow-CLF, spiral",
    "clf_sinusoidal": "RMPflow-CLF, sinusoidal",
    "gds": "RMPflow-GDS",
}
OBSTACLE = "#9e9e9e"
GOAL = "#e41a1c"
DPI = 100


def new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, out_dir: Path, name: str) -> str:
    path = Path(out_dir) / name
    fig.savefig(path, dpi=DPI, metadata={"Software": None})
    return name


def trajectory_2d(ax, paths: dict, obstacle_center, obstacle_radius, goal, start, title=""):
    """Fig. 2 style: grey obstacle disk, goal star, one path per controller, equal aspect."""
    ax.add_patch(Circle(obstacle_center, obstacle_radius, color=OBSTACLE, zorder=1))
    for key, p in paths.items():
        ax.plot(p[:, 0], p[:, 1], color=COLORS[key], lw=2.0, label=LABELS[key], zorder=3)
    ax.plot(*start, "o", color="black", ms=6, zorder=4, label="start")
    ax.plot(*goal, "*", color=GOAL, ms=16, mec="black", mew=0.6, zorder=5, label="goal")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, framealpha=0.9)


def multi_robot_panel(
    ax,
    pos: np.ndarray,
    goals: np.ndarray,
    safety: float,
    title: str,
    centre_radius: float | None = None,
):
    """Fig. 3 style: one coloured path per robot, start dots, goal crosses, equal aspect.

    pos (T, N, 2); goals (N, 2).  Returns legend handles for the markers.
    """
    N = pos.shape[1]
    cmap = _robot_colors(N)
    for r in range(N):
        ax.plot(pos[:, r, 0], pos[:, r, 1], color=cmap[r], lw=1.6, zorder=2)
        ax.plot(*pos[0, r], "o", color=cmap[r], ms=6, mec="black", mew=0.5, zorder=3)
        ax.plot(*goals[r], "x", color=cmap[r], ms=8, mew=2, zorder=3)
        ax.add_patch(Circle(pos[-1, r], safety / 2, fill=False, color=cmap[r], lw=0.8))
    if centre_radius is not None:
        ax.add_patch(Circle((0, 0), centre_radius, fill=False, ls="--", color="grey", lw=1))
    lim = 1.15 * max(np.abs(pos).max(), np.abs(goals).max())
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    handles = [
        Line2D([], [], ls="", marker="o", color="grey", mec="black", mew=0.5, label="start"),
        Line2D([], [], ls="", marker="x", color="grey", mew=2, label="goal"),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            mfc="none",
            color="grey",
            ms=10,
            label="final position (safety radius)",
        ),
    ]
    if centre_radius is not None:
        handles.append(Line2D([], [], ls="--", color="grey", label=f"r = {centre_radius:g}"))
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.grid(alpha=0.3)
    return handles


def _robot_colors(n: int):
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["turbo"]
    return [cmap(i if n <= 10 else i / max(n - 1, 1)) for i in range(n)]


def formation_snapshot(
    ax,
    pos: np.ndarray,
    leader_path: np.ndarray,
    goal,
    edges,
    arena,
    robot_diameter: float,
    leader: int,
    title: str,
    view=None,
    poses=None,
):
    """Fig. 4 style: arena, pentagon edges, robots, the leader's path so far (blue), goal.

    view: half-widths ``(x, y)`` of the drawn region (default: the arena plus a margin);
    poses: unicycle poses ``(N, 3)`` (the Robotarium profile): robots are drawn there, each
    with a line to its look-ahead point ``pos``, and the edges join the look-ahead points.
    """
    hx, hy = arena
    ax.add_patch(Rectangle((-hx, -hy), 2 * hx, 2 * hy, fill=False, color="black", lw=1))
    ax.plot(leader_path[:, 0], leader_path[:, 1], color="#1f77b4", lw=1.8, zorder=2)
    for i, j in edges:
        ax.plot(*np.stack([pos[i], pos[j]]).T, color="#555555", lw=1.0, zorder=3)
    bodies = pos if poses is None else poses[:, :2]
    for r, p in enumerate(bodies):
        face = "#ff7f0e" if r == leader else "#cccccc"
        ax.add_patch(
            Circle(p, robot_diameter / 2, facecolor=face, edgecolor="black", lw=0.8, zorder=4)
        )
        if poses is not None:
            ax.plot(*np.stack([p, pos[r]]).T, color="black", lw=1.2, zorder=5)
    ax.plot(*goal, "*", color=GOAL, ms=14, mec="black", mew=0.5, zorder=5)
    vx, vy = (hx + 0.05, hy + 0.05) if view is None else view
    ax.set_xlim(-vx, vx)
    ax.set_ylim(-vy, vy)
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=10)
    ax.tick_params(labelsize=7)


def time_series(ax, series: list, ylabel: str, log: bool = True, marks=()):
    """``series``: ``(key or colour, label, t, y)``; ``marks``: ``(t, colour)`` vertical lines."""
    for key, label, t, y in series:
        color = COLORS.get(key, key)
        y = np.asarray(y, dtype=float)
        if log:
            y = np.where(y > 0, y, np.nan)
        ax.plot(t, y, color=color, lw=1.6, label=label)
    for t, color in marks:
        ax.axvline(t, color=COLORS.get(color, color), ls=":", lw=1)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
