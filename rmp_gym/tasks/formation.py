"""Formation preservation: five robots keep a regular pentagon while the leader reaches a goal.

Defaults follow reference §3.3 (the Robotarium experiment): pentagon of circumradius 0.3 m,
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
    RewardParams,
    RobotTeamTask,
    all_pairs,
    pairwise_distances,
    rejection_sample,
)

EDGES = ((0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4))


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
    reward: RewardParams = RewardParams(progress=10.0, formation_cost=10.0)
    arena: tuple = (1.6, 1.0)  # half-widths of the Robotarium arena (x, y)
    min_goal_distance: float = 0.6
    success_radius: float = 0.05
    success_speed: float = 0.05


def pentagon(circumradius: float, center, heading) -> np.ndarray:
    """Regular pentagon with vertex 0 at ``center + r (cos h, sin h)``: ``(5, 2)``, or
    ``(m, 5, 2)`` for ``m`` centres ``(m, 2)`` and headings ``(m,)``."""
    theta = np.asarray(heading, dtype=float)[..., None] + 2 * np.pi * np.arange(5) / 5
    vertices = circumradius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return np.asarray(center, dtype=float)[..., None, :] + vertices


class FormationPreservation(RobotTeamTask):
    """Five robots, one leader goal leaf, formation and collision leaves, dampers."""

    num_robots = 5
    num_goals = 1

    def __init__(self, batch=1, params: FormationParams | None = None, **kwargs):
        self.params = params or FormationParams()
        p = self.params
        self.edges = np.asarray(p.edges, dtype=int)
        self.pairs = all_pairs(5)
        ref = pentagon(p.circumradius, (0.0, 0.0), 0.0)
        self.edge_lengths = pairwise_distances(ref[None], self.edges)[0]
        super().__init__(batch, **kwargs)

    def default_goal(self):
        return np.asarray(self.params.goals[0], dtype=float)[None]

    def reference_start(self):
        """Leader at the second goal, pentagon pointing at the first goal; zero velocity."""
        p = self.params
        leader = np.asarray(p.goals[1], dtype=float)
        to_goal = np.asarray(p.goals[0], dtype=float) - leader
        heading = np.arctan2(to_goal[1], to_goal[0])
        center = leader - p.circumradius * np.array([np.cos(heading), np.sin(heading)])
        return pentagon(p.circumradius, center, heading).reshape(-1), np.zeros(10)

    def _build(self):
        p = self.params
        lead = [2 * p.leader, 2 * p.leader + 1]
        root = Node()
        root.add(Compose(Select(10, lead), Offset(self.goal_view())), self.goal_leaf(p.attractor))
        root.add(Offset(np.zeros(10)), Damper(p.damper, name="damper"))
        root.add(
            PairwiseDistance(5, self.pairs, offset=p.safety_distance, scale=p.safety_distance),
            CollisionAvoidance(p.collision, name="collision"),
        )
        root.add(
            PairwiseDistance(5, self.edges, offset=self.edge_lengths, scale=1.0),
            DistancePreservation(p.formation, name="formation"),
        )
        return root

    def leader_position(self, q):
        return q[:, 2 * self.params.leader : 2 * self.params.leader + 2]

    def goal_error(self, q):
        return self.leader_position(q)[:, None, :] - self.goal

    def formation_error(self, q):
        """Largest edge-length error ``max |‖y_i − y_j‖ − d_ij|`` (m), ``(B,)``."""
        d = pairwise_distances(self.positions(q), self.edges)
        return np.abs(d - self.edge_lengths).max(axis=1)

    def success(self, q, qd):
        p = self.params
        lead = slice(2 * p.leader, 2 * p.leader + 2)
        return (np.linalg.norm(q[:, lead] - self.goal[:, 0], axis=1) <= p.success_radius) & (
            np.linalg.norm(qd[:, lead], axis=1) <= p.success_speed
        )

    def sample(self, rng: np.random.Generator, n: int):
        """Random pentagon pose and leader goal inside the arena.

        Returns ``(n, 10)`` starts, zero velocities and ``(n, 1, 2)`` goals.
        """
        p = self.params
        half = np.asarray(p.arena) - p.circumradius

        def draw(rng, m):
            center = rng.uniform(-half, half, (m, 2))
            heading = rng.uniform(0, 2 * np.pi, m)
            start = pentagon(p.circumradius, center, heading)
            goal = rng.uniform(-half, half, (m, 2))
            return start, goal

        def accept(start, goal):
            return np.linalg.norm(start[:, p.leader] - goal, axis=1) >= p.min_goal_distance

        start, goal = rejection_sample(rng, n, draw, accept)
        return start.reshape(n, 10), np.zeros((n, 10)), goal[:, None, :]
