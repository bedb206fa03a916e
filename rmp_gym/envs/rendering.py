"""Frames drawn with matplotlib's Agg canvas, returned (``rgb_array``) or shown (``human``).

A frame shows the arena (walls drawn solid where the task has them), the obstacles of the
drawn instance (its ``Scene``), every robot (a disc of its safety radius) with its trail, the
goals (crosses in the colour of their robot), the formation's edges, and below the arena a
strip of the root Lyapunov function V over the episode, which the certificate keeps
non-increasing.  ``rgb_array`` needs no display and no pyplot state; ``human`` shows the same
frame in a pyplot window, which needs an interactive matplotlib backend (without one, an env
warns once at construction and draws its frames off screen).  Nothing here is imported or
allocated unless an env has a render mode.
"""

from __future__ import annotations

import numpy as np

WIDTH, HEIGHT, DPI = 512, 640, 100
TRAIL = 2000  # most points of a trail kept per robot


#: The warning of an env made with ``render_mode="human"`` where no window can open.
HEADLESS_WARNING = (
    "render_mode='human' needs a display, but matplotlib's backend is {backend!r} (no display "
    "was found, or MPLBACKEND names a non-interactive backend): frames are drawn off screen "
    "and not shown. Use render_mode='rgb_array' for the frames (videos with "
    "gymnasium.wrappers.RecordVideo), or set DISPLAY to your display and MPLBACKEND to an "
    "interactive backend such as TkAgg or QtAgg to see them."
)


def display_backend() -> str | None:
    """``None`` if matplotlib can open a window (``render_mode="human"``), else the name of
    its non-interactive backend (Agg where there is no display)."""
    import matplotlib
    import matplotlib.pyplot  # noqa: F401  (resolves the backend: Agg when there is no display)
    from matplotlib.backends import BackendFilter, backend_registry

    backend = matplotlib.get_backend()
    if backend.lower() in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE):
        return backend
    return None


class History:
    """Per-instance trails ``(steps, N, 2)`` and V histories for rendering."""

    def __init__(self, batch: int, dt: float):
        self.dt = dt
        self.trails: list[list[np.ndarray]] = [[] for _ in range(batch)]
        self.values: list[list[float]] = [[] for _ in range(batch)]

    def reset(self, index, positions: np.ndarray, V: np.ndarray):
        for k, i in enumerate(index):
            self.trails[i] = [positions[k].copy()]
            self.values[i] = [float(V[k])]

    def append(self, positions: np.ndarray, V: np.ndarray):
        for i in range(len(self.trails)):
            self.trails[i].append(positions[i].copy())
            self.values[i].append(float(V[i]))
            if len(self.trails[i]) > TRAIL:
                del self.trails[i][0], self.values[i][0]


class Renderer:
    """Draws one instance of a ``TaskCore`` into a ``uint8 (HEIGHT, WIDTH, 3)`` array."""

    def __init__(self, core):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.core = core
        self.figure = Figure(figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        side = 0.84
        self.ax = self.figure.add_axes((0.12, 0.26, side, side * WIDTH / HEIGHT))
        self.strip = self.figure.add_axes((0.12, 0.05, side, 0.13))
        import matplotlib as mpl

        cmap = mpl.colormaps["tab10"]
        self.colors = [cmap(i % 10) for i in range(core.num_robots)]
        self.window, self.image = None, None  # the pyplot window of render_mode="human"

    def draw(self, i: int) -> np.ndarray:
        from matplotlib.patches import Circle, Rectangle

        core, scene, ax = self.core, self.core.scene(i), self.ax
        history = core.recorder
        ax.clear()
        (x0, x1), (y0, y1) = scene.limits
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        if scene.box is not None:
            (bx0, bx1), (by0, by1) = scene.box
            ax.add_patch(
                Rectangle(
                    (bx0, by0),
                    bx1 - bx0,
                    by1 - by0,
                    fill=False,
                    ls="-" if scene.walls else "--",
                    lw=2.0 if scene.walls else 0.8,
                    color="0.3" if scene.walls else "0.6",
                    zorder=0,
                )
            )
        for center, radius in scene.obstacles:
            ax.add_patch(Circle(center, radius, color="0.35", zorder=1))
            if scene.obstacle_margin:
                ax.add_patch(
                    Circle(
                        center,
                        radius + scene.obstacle_margin,
                        fill=False,
                        ls=":",
                        color="0.35",
                        zorder=1,
                    )
                )
        pos = core.task.positions(core.q[i : i + 1])[0]
        trail = np.asarray(history.trails[i]) if history.trails[i] else pos[None]
        for r in range(core.num_robots):
            ax.plot(
                trail[:, r, 0], trail[:, r, 1], color=self.colors[r], lw=1.0, alpha=0.7, zorder=2
            )
        for a, b in scene.edges:
            ax.plot(pos[[a, b], 0], pos[[a, b], 1], color="k", lw=1.0, alpha=0.6, zorder=3)
        radius = scene.robot_radius
        for r in range(core.num_robots):
            ax.add_patch(Circle(pos[r], radius, color=self.colors[r], alpha=0.85, zorder=4))
        goals = core.task.goal[i]
        for g, owner in enumerate(scene.goal_robots):
            ax.plot(
                goals[g, 0],
                goals[g, 1],
                marker="x",
                ms=9,
                mew=2.5,
                color=self.colors[owner],
                zorder=5,
            )
        ax.set_title(f"{scene.title}   t = {core.t[i]:.2f} s", fontsize=9)
        strip = self.strip
        strip.clear()
        values = np.asarray(history.values[i]) if history.values[i] else core.V[i : i + 1]
        times = core.t[i] - core.dt * np.arange(len(values))[::-1]
        strip.plot(times, values, color="tab:blue", lw=1.2)
        strip.set_xlim(min(times[0], core.t[i] - core.dt), max(core.t[i], core.dt))
        strip.tick_params(labelsize=7)
        strip.set_ylabel("V", fontsize=8)
        strip.set_xlabel("t (s)", fontsize=7, labelpad=1)
        strip.text(
            0.99,
            0.9,
            f"V = {core.V[i]:.4g}",
            transform=strip.transAxes,
            ha="right",
            va="top",
            fontsize=8,
        )
        self.canvas.draw()
        frame = np.asarray(self.canvas.buffer_rgba())[..., :3]
        return np.ascontiguousarray(frame)

    def show(self, i: int, fps: float) -> None:
        """Draw instance ``i`` into a pyplot window (made, or made again, as needed) and let
        the window show it for ``1 / fps`` seconds."""
        import matplotlib.pyplot as plt

        frame = self.draw(i)
        if self.window is None or not plt.fignum_exists(self.window.number):
            self.window = plt.figure("rmp_gym", figsize=(WIDTH / DPI, HEIGHT / DPI), dpi=DPI)
            ax = self.window.add_axes((0, 0, 1, 1))
            ax.set_axis_off()
            self.image = ax.imshow(frame)
        else:
            self.image.set_data(frame)
        plt.pause(1.0 / fps)

    def close(self):
        self.figure.clear()
        if self.window is not None:
            import matplotlib.pyplot as plt

            plt.close(self.window)
            self.window = None
