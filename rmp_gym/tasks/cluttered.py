"""Cluttered goal reaching: one planar robot, K circular obstacles and the walls of an arena.

Every instance has its own obstacle layout, ``task.obstacles`` of shape ``(B, K, 3)`` (rows
``(x, y, radius)``), which the tree's obstacle map reads in place, as the goal map reads
``task.goal``: ``set_layout`` changes the obstacles of a running batch.  All K obstacles are
one ``CirclesDistance`` map and one collision-avoidance leaf of K blocks; the four walls of
the arena ``[−arena, arena]²`` are one ``BoxDistance`` map and a second barrier leaf, so the
robot can neither leave the arena nor go around the whole field.  Sampled obstacles keep a
gap from each other and from the walls (the free space stays connected), and sampled starts
and goals are such that the straight segment between them crosses an obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..rmp import (
    BoxDistance,
    CirclesDistance,
    CollisionAvoidance,
    CollisionAvoidanceParams,
    GoalAttractorParams,
    Node,
    Offset,
)
from .base import ControlParams, Task, norms

#: Rejection-sampling draws before a layout or a start is declared infeasible, and the
#: restarts from scratch among them of a layout that has no room for its next obstacle.
TRIES, RESTARTS = 2000, 20


@dataclass(frozen=True)
class ClutteredParams:
    """Arena, obstacles, leaves and sampling of the cluttered task (lengths in m).

    num_obstacles: K; radius_range: sampled radii, uniform in ``[low, high]``; arena: the
    walls are at ``±arena`` on both axes; obstacle_gap: sampled obstacles keep this distance
    from each other and from the walls; obstacle, wall: the barrier leaves (damped: a GDS
    leaf's damping only adds to the certified decrease of V); wall_scale: the walls' barrier
    coordinate is
    ``distance / wall_scale``; goal: the goal before the first reset; sample_margin: sampled
    starts and goals keep this clearance from obstacles and walls.
    """

    num_obstacles: int = 10
    radius_range: tuple = (0.6, 1.3)
    arena: float = 5.0
    obstacle_gap: float = 0.3
    # damped barriers (η = 1): undamped, a robot in a pocket rattles between two barriers for
    # minutes instead of coming to rest (docs/cluttered.md)
    obstacle: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=0.2, eta=1.0)
    wall: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=0.2, eta=1.0)
    wall_scale: float = 1.0
    attractor: GoalAttractorParams = GoalAttractorParams()
    control: ControlParams = field(default_factory=ControlParams)
    goal: tuple = (-3.5, 3.5)
    sample_margin: float = 0.4
    min_start_goal_distance: float = 4.0
    max_start_speed: float = 0.5
    success_radius: float = 0.1
    success_speed: float = 0.5

    def __post_init__(self):
        k = self.num_obstacles
        if isinstance(k, bool) or int(k) != k or k < 1:
            raise ValueError(f"num_obstacles must be a positive integer, got {k!r}")
        low, high = self.radius_range
        if not 0 < low <= high:
            raise ValueError(f"radius_range must be (low, high) with 0 < low ≤ high: {low, high}")
        for key in ("arena", "wall_scale", "obstacle_gap", "sample_margin"):
            if not getattr(self, key) > 0:
                raise ValueError(f"{key} must be positive, got {getattr(self, key)!r}")
        if 2 * (high + self.obstacle_gap) >= 2 * self.arena:
            raise ValueError("the largest obstacle and its gap do not fit in the arena")


class LayoutClearance:
    """Distance to the nearest obstacle surface or wall per instance (the simulator's
    clearance, restricted with the tree).

    obstacles: ``(B, K, 3)`` rows ``(x, y, radius)``, read in place; arena: the walls'
    half-width.  Called with ``q`` of shape ``(m·B, 2)`` (m configurations of each instance,
    stacked), returns ``(m·B,)``.
    """

    def __init__(self, obstacles: np.ndarray, arena: float):
        self.obstacles, self.arena = obstacles, arena

    def __call__(self, q: np.ndarray) -> np.ndarray:
        B = self.obstacles.shape[0]
        if q.shape[0] % B:
            raise ValueError(f"clearance of {B} layouts got {q.shape[0]} configurations")
        p = q.reshape(-1, B, 1, 2)
        delta = p - self.obstacles[..., :2]
        surface = np.sqrt(np.vecdot(delta, delta)) - self.obstacles[..., 2]
        wall = self.arena - np.abs(p[:, :, 0]).max(axis=-1)
        return np.minimum(surface.min(axis=-1), wall).reshape(-1)

    def take(self, index) -> LayoutClearance:
        return LayoutClearance(self.obstacles[index], self.arena)


class ClutteredGoalReaching2D(Task):
    """The cluttered task, batched over B instances with per-instance goals and layouts."""

    num_robots = 1
    num_goals = 1

    def __init__(self, batch=1, params: ClutteredParams | None = None, **kwargs):
        self.params = params or ClutteredParams()
        self.num_obstacles = int(self.params.num_obstacles)
        if int(batch) != batch or batch < 1:
            raise ValueError(f"batch must be a positive integer, got {batch!r}")
        # the layout before the first reset: one fixed draw that keeps clear of the goal
        self.obstacles = np.empty((int(batch), self.num_obstacles, 3))
        goal = np.asarray(self.params.goal, dtype=float)[None, None]
        try:
            self.obstacles[:] = self.sample_layouts(np.random.default_rng(0), 1, goal)
        except RuntimeError:
            raise ValueError(self._crowded_message()) from None
        super().__init__(batch, **kwargs)

    def _crowded_message(self) -> str:
        """Why the obstacles do not fit, with the most that do (bisection over K, each
        placement drawn with a fixed generator)."""
        p, low, high = self.params, 0, self.num_obstacles
        while high - low > 1:
            mid = (low + high) // 2
            probe = object.__new__(type(self))
            probe.params, probe.num_obstacles = replace(p, num_obstacles=mid), mid
            try:
                probe.sample_layouts(np.random.default_rng(0), 1, np.zeros((1, 0, 2)))
                low = mid
            except RuntimeError:
                high = mid
        return (
            f"num_obstacles={self.num_obstacles} do not fit in the arena (±{p.arena:g}, radii "
            f"{p.radius_range}, {p.obstacle_gap:g} apart): feasible num_obstacles with these "
            f"parameters: {f'1 to {low}' if low else 'none'}"
        )

    # -- the tree -------------------------------------------------------------------------
    def default_goal(self):
        return np.asarray(self.params.goal, dtype=float)[None]

    def build_tree(self):
        p = self.params
        root = Node()
        root.add(Offset(self.goal_view()), self.goal_leaf(p.attractor))
        root.add(
            CirclesDistance(self.obstacles[..., :2], self.obstacles[..., 2]),
            CollisionAvoidance(p.obstacle, name="obstacles"),
        )
        a = p.arena
        root.add(
            BoxDistance([-a, -a], [a, a], scale=p.wall_scale),
            CollisionAvoidance(p.wall, name="walls"),
        )
        return root

    # -- geometry -------------------------------------------------------------------------
    @property
    def clearance(self) -> LayoutClearance:
        """Smallest distance to an obstacle surface or a wall: ``clearance(q)`` ``(B,)``."""
        return LayoutClearance(self.obstacles, self.params.arena)

    def layout_clearance(self, layout: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Clearance of ``points`` ``(n, P, 2)`` in the layouts ``(n, K, 3)``: ``(n, P)``."""
        n, P = points.shape[:2]
        flat = points.transpose(1, 0, 2).reshape(n * P, 2)
        return LayoutClearance(layout, self.params.arena)(flat).reshape(P, n).T

    def set_layout(self, layout, index=None):
        """Replace the obstacles ``(n, K, 3)`` of instances ``index`` (all if ``None``), in
        place; the layouts must pass ``check_layout``."""
        index = slice(None) if index is None else index
        self.obstacles[index] = self.check_layout(layout)

    def check_layout(self, layout) -> np.ndarray:
        """``layout`` as a float ``(n, K, 3)`` array, or ``ValueError`` (shape, non-finite,
        radius ≤ 0)."""
        layout = np.asarray(layout, dtype=float)
        K = self.num_obstacles
        if layout.ndim != 3 or layout.shape[1:] != (K, 3):
            raise ValueError(
                f"obstacles must have shape ({K}, 3) per instance (rows x, y, radius), "
                f"got {layout.shape[1:] if layout.ndim == 3 else layout.shape}"
            )
        if not np.isfinite(layout).all():
            raise ValueError("obstacles must be finite")
        if np.any(layout[..., 2] <= 0):
            raise ValueError("obstacle radii must be positive")
        return layout

    def check_start(self, q, qd, layout=None):
        """``ValueError`` for a start ``(n, 2)`` that is non-finite, misshapen, or not clear of
        the obstacles and walls of ``layout`` ``(n, K, 3)`` (default: the current layouts)."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        if q.ndim != 2 or q.shape[1:] != (2,) or qd.shape != q.shape:
            raise ValueError("start and start_velocity must have shape (2,) per instance")
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise ValueError("start and start_velocity must be finite")
        layout = self.obstacles if layout is None else layout
        if np.any(self.layout_clearance(layout, q[:, None]) <= 0.0):
            raise ValueError("start position is inside (or on) an obstacle or outside the walls")

    def check_goal(self, goals, layout=None):
        layout = self.obstacles if layout is None else layout
        goals = np.asarray(goals, dtype=float).reshape(-1, 1, 2)
        if len(goals) != len(layout):
            raise ValueError(f"{len(goals)} goals for {len(layout)} obstacle layouts")
        if np.any(self.layout_clearance(layout, goals) <= 0.0):
            raise ValueError("goal is inside (or on) an obstacle or outside the walls")

    def goal_error(self, q):
        return q[:, None, :] - self.goal

    def success(self, q, qd):
        p = self.params
        return (norms(q - self.goal[:, 0], axis=1) <= p.success_radius) & (
            norms(qd, axis=1) <= p.success_speed
        )

    # -- sampling -------------------------------------------------------------------------
    def sample_layouts(self, rng: np.random.Generator, n: int, clear_of=None) -> np.ndarray:
        """Random layouts ``(n, K, 3)``: radii uniform in ``radius_range``, every obstacle at
        least ``obstacle_gap`` from the others and from the walls and at least
        ``sample_margin`` from the points ``clear_of`` ``(n, P, 2)`` (a given start or goal).
        Obstacles are placed one after the other; a layout with no room left for the next
        one is drawn again from scratch.
        """
        layout = np.zeros((n, self.num_obstacles, 3))
        points = np.zeros((n, 0, 2)) if clear_of is None else np.asarray(clear_of, dtype=float)
        todo = np.arange(n)
        for _ in range(RESTARTS):
            todo = todo[~self._place(rng, layout, todo, points[todo])]
            if len(todo) == 0:
                return layout
        raise RuntimeError("could not place the obstacles; the arena is too crowded")

    def _place(self, rng, layout, todo, points) -> np.ndarray:
        """Place every obstacle of the layouts ``todo`` in place; ``(len(todo),)`` bool: done."""
        p = self.params
        ok = np.ones(len(todo), dtype=bool)
        for k in range(self.num_obstacles):
            need = np.flatnonzero(ok)
            for _ in range(TRIES // RESTARTS):
                m = len(need)
                r = rng.uniform(*p.radius_range, m)
                room = p.arena - r - p.obstacle_gap
                c = rng.uniform(-1.0, 1.0, (m, 2)) * room[:, None]
                placed = layout[todo[need], :k]
                gap = np.linalg.norm(c[:, None] - placed[..., :2], axis=2) - r[:, None]
                fits = (gap - placed[..., 2] >= p.obstacle_gap).all(axis=1)
                near = np.linalg.norm(c[:, None] - points[need], axis=2) - r[:, None]
                fits &= (near >= p.sample_margin).all(axis=1)
                layout[todo[need[fits]], k] = np.column_stack([c[fits], r[fits]])
                need = need[~fits]
                if len(need) == 0:
                    break
            ok[need] = False
        return ok

    def blocked(self, layout, start, goal) -> np.ndarray:
        """Whether the segment from ``start`` to ``goal`` (``(n, 2)`` each) crosses an
        obstacle of ``layout`` ``(n, K, 3)``: ``(n,)`` bool."""
        d = goal - start
        rel = layout[..., :2] - start[:, None]
        t = np.clip(np.vecdot(rel, d[:, None]) / np.vecdot(d, d)[:, None], 0.0, 1.0)
        nearest = rel - t[..., None] * d[:, None]
        return (np.vecdot(nearest, nearest) < layout[..., 2] ** 2).any(axis=1)

    def sample(self, rng: np.random.Generator, n: int):
        """``n`` random episodes in the current layouts of instances ``0 … n−1`` (``n ≤ B``;
        a new layout per episode is the environment's: ``sample_layouts``, then
        ``sample_episodes``)."""
        if not 0 < n <= self.batch:
            raise ValueError(f"sample: n must lie in [1, {self.batch}] (one layout each)")
        return self.sample_episodes(rng, self.obstacles[:n])

    def sample_episodes(self, rng: np.random.Generator, layout: np.ndarray, start=None, goal=None):
        """Starts ``(n, 2)``, start velocities ``(n, 2)`` and goals ``(n, 1, 2)`` for the
        layouts ``(n, K, 3)``: positions uniform in the arena with ``sample_margin`` of
        clearance, at least ``min_start_goal_distance`` apart, the segment between them
        blocked by an obstacle.  A given ``start`` or ``goal`` ``(n, 2)`` is kept (the other
        is sampled to satisfy the same conditions; both given are returned as they are);
        ``ValueError`` if none is found.
        """
        p = self.params
        n = len(layout)
        vel = rng.uniform(-p.max_start_speed, p.max_start_speed, (n, 2))
        if start is not None and goal is not None:
            return start, vel, goal[:, None, :]
        out_s, out_g = np.zeros((n, 2)), np.zeros((n, 2))
        todo = np.arange(n)
        for _ in range(TRIES):
            m = len(todo)
            s = rng.uniform(-p.arena, p.arena, (m, 2)) if start is None else start[todo]
            g = rng.uniform(-p.arena, p.arena, (m, 2)) if goal is None else goal[todo]
            drawn = np.stack([s, g], axis=1)[:, [start is None, goal is None]]
            ok = (self.layout_clearance(layout[todo], drawn) > p.sample_margin).all(axis=1)
            ok &= np.linalg.norm(s - g, axis=1) >= p.min_start_goal_distance
            ok &= self.blocked(layout[todo], s, g)
            out_s[todo[ok]], out_g[todo[ok]] = s[ok], g[ok]
            todo = todo[~ok]
            if len(todo) == 0:
                break
        else:
            raise ValueError(
                "could not sample a start and goal whose straight segment an obstacle blocks "
                "(with the clearance and distance the task asks) for this obstacle layout"
            )
        return out_s, vel, out_g[:, None, :]
