"""Formation preservation: five robots keep a regular pentagon while the leader reaches a goal.

Defaults follow docs/theory.md §3.3 (the Robotarium experiment): pentagon of circumradius 0.3 m,
distance graph 0–1, 0–2, 0–3, 0–4, 1–2, 2–3, 3–4, leader robot 0 with a goal leaf, goals
(−0.6, −0.6) and (0.6, 0.6) swapped on arrival; a damper on every robot, collision avoidance
on all pairs and a distance-preservation leaf on every edge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rmp import (
    CollisionAvoidance,
    CollisionAvoidanceParams,
    Compose,
    Damper,
    DamperParams,
    DistancePreservation,
    DistancePreservationParams,
    GoalAttractorParams,
    Node,
    Offset,
    PairwiseDistance,
    Select,
)
from .base import (
    ControlParams,
    RobotTeamTask,
    all_pairs,
    normalise_walls,
    norms,
    pairwise_distances,
    rejection_sample,
)

EDGES = ((0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4))
#: Sampled starts and goals keep this distance from the walls, where there are walls (m).
WALL_SAMPLE_MARGIN = 0.1


@dataclass(frozen=True)
class FormationParams:
    """Pentagon, leaves and goals of the formation task (metres, seconds)."""

    circumradius: float = 0.3
    edges: tuple = EDGES
    leader: int = 0
    goals: tuple = ((-0.6, -0.6), (0.6, 0.6))
    damper: DamperParams = DamperParams(w=0.01, eta=1.0)
    collision: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=1e-8, eta=0.5)
    safety_distance: float = 0.2
    formation: DistancePreservationParams = DistancePreservationParams(w=10.0, eta=5.0)
    attractor: GoalAttractorParams = GoalAttractorParams(w_l=0.01, sigma=0.1, eta=1.0)
    control: ControlParams = field(
        default_factory=lambda: ControlParams(dt=0.033, action_scale=0.5, v_ref=0.1)
    )
    arena: tuple = (1.6, 1.0)  # half-widths of the Robotarium arena (x, y)
    min_goal_distance: float = 0.6
    success_radius: float = 0.05
    success_speed: float = 0.05
    # walls: None, or the box (x_min, x_max, y_min, y_max) every robot stays inside (a barrier
    # leaf on its distances to the sides, divided by wall_scale; the Robotarium profile sets it)
    walls: tuple | None = None
    wall: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=0.2, eta=1.0)
    wall_scale: float = 0.02

    def __post_init__(self):
        normalise_walls(self)


def regular_polygon(n: int, circumradius: float, center, heading) -> np.ndarray:
    """Regular n-gon with vertex 0 at ``center + r (cos h, sin h)``: ``(n, 2)``, or
    ``(m, n, 2)`` for ``m`` centres ``(m, 2)`` and headings ``(m,)``."""
    theta = np.asarray(heading, dtype=float)[..., None] + 2 * np.pi * np.arange(n) / n
    vertices = circumradius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return np.asarray(center, dtype=float)[..., None, :] + vertices


class FormationPreservation(RobotTeamTask):
    """Robots in a regular polygon (one per vertex of the edge graph: five by default), one
    leader goal leaf, formation and collision leaves, dampers."""

    num_goals = 1

    def __init__(self, batch=1, params: FormationParams | None = None, **kwargs):
        self.params = params or FormationParams()
        p = self.params
        self.edges = np.asarray(p.edges, dtype=int)
        if self.edges.ndim != 2 or self.edges.shape[1] != 2 or self.edges.min() < 0:
            raise ValueError(f"edges must be pairs of robot indices, got {p.edges!r}")
        self.num_robots = int(self.edges.max()) + 1
        if not 0 <= p.leader < self.num_robots:
            raise ValueError(f"leader must be a robot of the graph, got {p.leader!r}")
        self.pairs = all_pairs(self.num_robots)
        ref = self.polygon((0.0, 0.0), 0.0)
        self.edge_lengths = pairwise_distances(ref[None], self.edges)[0]
        super().__init__(batch, **kwargs)

    def default_goal(self):
        return np.asarray(self.params.goals[0], dtype=float)[None]

    def polygon(self, center, heading) -> np.ndarray:
        """The reference shape at a pose: ``(N, 2)``, or ``(m, N, 2)`` for m poses."""
        return regular_polygon(self.num_robots, self.params.circumradius, center, heading)

    @property
    def leader_slice(self) -> slice:
        """The leader's two coordinates in ``q``."""
        return slice(2 * self.params.leader, 2 * self.params.leader + 2)

    def reference_start(self):
        """Leader at the second goal, pentagon pointing at the first goal; zero velocity."""
        p = self.params
        leader = np.asarray(p.goals[1], dtype=float)
        to_goal = np.asarray(p.goals[0], dtype=float) - leader
        heading = np.arctan2(to_goal[1], to_goal[0])
        center = leader - p.circumradius * np.array([np.cos(heading), np.sin(heading)])
        return self.polygon(center, heading).reshape(-1), np.zeros(self.dim)

    def build_tree(self):
        p, N = self.params, self.num_robots
        lead = list(range(self.dim))[self.leader_slice]
        root = Node()
        root.add(
            Compose(Select(self.dim, lead), Offset(self.goal_view())), self.goal_leaf(p.attractor)
        )
        root.add(Offset(np.zeros(self.dim)), Damper(p.damper, name="damper"))
        root.add(
            PairwiseDistance(N, self.pairs, offset=p.safety_distance, scale=p.safety_distance),
            CollisionAvoidance(p.collision, name="collision"),
        )
        root.add(
            PairwiseDistance(N, self.edges, offset=self.edge_lengths, scale=1.0),
            DistancePreservation(p.formation, name="formation"),
        )
        self.add_walls(root)
        return root

    @property
    def goal_robots(self) -> tuple[int, ...]:
        """The leader owns the one goal block."""
        return (self.params.leader,)

    def leader_position(self, q):
        return q[:, self.leader_slice]

    def goal_error(self, q):
        return self.leader_position(q)[:, None, :] - self.goal

    def formation_error(self, q):
        """Largest edge-length error ``max |‖y_i − y_j‖ − d_ij|`` (m), ``(B,)``."""
        d = pairwise_distances(self.positions(q), self.edges)
        return np.abs(d - self.edge_lengths).max(axis=1)

    def success(self, q, qd):
        p, lead = self.params, self.leader_slice
        return (norms(q[:, lead] - self.goal[:, 0], axis=1) <= p.success_radius) & (
            norms(qd[:, lead], axis=1) <= p.success_speed
        )

    def sample(self, rng: np.random.Generator, n: int):
        """Random polygon pose and leader goal inside the arena.

        Returns ``(n, 2N)`` starts, zero velocities and ``(n, 1, 2)`` goals.
        """
        p = self.params
        if p.walls is None:
            low = -np.asarray(p.arena, dtype=float)
            high = -low
        else:  # every robot and the goal at least WALL_SAMPLE_MARGIN inside the walls
            x0, x1, y0, y1 = p.walls
            low = np.array([x0, y0]) + WALL_SAMPLE_MARGIN
            high = np.array([x1, y1]) - WALL_SAMPLE_MARGIN
        low, high = low + p.circumradius, high - p.circumradius

        def draw(rng, m):
            center = rng.uniform(low, high, (m, 2))
            heading = rng.uniform(0, 2 * np.pi, m)
            start = self.polygon(center, heading)
            goal = rng.uniform(low, high, (m, 2))
            return start, goal

        def accept(start, goal):
            return np.linalg.norm(start[:, p.leader] - goal, axis=1) >= p.min_goal_distance

        start, goal = rejection_sample(rng, n, draw, accept)
        return start.reshape(n, self.dim), np.zeros((n, self.dim)), goal[:, None, :]
