"""2D goal reaching: one planar double integrator, a goal and a circular obstacle.

Defaults are RMPflow's 2D example (docs/theory.md §3.1): goal (−3, 3), obstacle centre (0, 0),
radius 1 with ε = 0.2, default goal attractor, start (2.5, −3.2) moving at (−1, 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rmp import (
    CircleDistance,
    CollisionAvoidance,
    CollisionAvoidanceParams,
    GoalAttractorParams,
    Node,
    Offset,
)
from .base import ControlParams, Task, distance_to, norms, rejection_sample


@dataclass(frozen=True)
class GoalReaching2DParams:
    """Geometry, leaves and sampling box of the 2D task (lengths in task units, m)."""

    goal: tuple = (-3.0, 3.0)
    start: tuple = (2.5, -3.2)
    start_velocity: tuple = (-1.0, 1.0)
    obstacle_center: tuple = (0.0, 0.0)
    obstacle_radius: float = 1.0
    obstacle: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=0.2)
    attractor: GoalAttractorParams = GoalAttractorParams()
    control: ControlParams = field(default_factory=ControlParams)
    arena: float = 5.0  # positions are sampled in [−arena, arena]²
    sample_margin: float = 0.5  # sampled starts and goals keep this clearance
    min_start_goal_distance: float = 3.0
    max_start_speed: float = 1.0
    success_radius: float = 0.1
    success_speed: float = 0.5

    def __post_init__(self):
        if self.obstacle_radius <= 0:
            raise ValueError(f"obstacle_radius must be positive, got {self.obstacle_radius}")


class GoalReaching2D(Task):
    """The 2D goal-reaching task, batched over B instances with per-instance goals."""

    num_robots = 1
    num_goals = 1

    def __init__(self, batch=1, params: GoalReaching2DParams | None = None, **kwargs):
        self.params = params or GoalReaching2DParams()
        self.center = np.asarray(self.params.obstacle_center, dtype=float)
        super().__init__(batch, **kwargs)

    def default_goal(self):
        return np.asarray(self.params.goal, dtype=float)[None]

    def build_tree(self):
        p = self.params
        root = Node()
        root.add(Offset(self.goal_view()), self.goal_leaf(p.attractor))
        root.add(
            CircleDistance(self.center, p.obstacle_radius),
            CollisionAvoidance(p.obstacle, name="obstacle"),
        )
        return root

    def reference_start(self):
        """The reference start state ``(q, qd)``, each ``(2,)``."""
        return (
            np.asarray(self.params.start, dtype=float),
            np.asarray(self.params.start_velocity, dtype=float),
        )

    def clearance(self, q):
        return distance_to(q, self.center) - self.params.obstacle_radius

    def collision_message(self):
        return "start position is inside (or on) the obstacle"

    def check_goal(self, goals):
        d = np.linalg.norm(goals.reshape(-1, 2) - self.center, axis=1)
        if np.any(d <= self.params.obstacle_radius):
            raise ValueError("goal is inside (or on) the obstacle")

    def goal_error(self, q):
        return q[:, None, :] - self.goal

    def success(self, q, qd):
        p = self.params
        return (norms(q - self.goal[:, 0], axis=1) <= p.success_radius) & (
            norms(qd, axis=1) <= p.success_speed
        )

    def sample(self, rng: np.random.Generator, n: int):
        """Random starts, start velocities and goals: ``(n, 2), (n, 2), (n, 1, 2)``."""
        p = self.params

        def draw(rng, m):
            start = rng.uniform(-p.arena, p.arena, (m, 2))
            goal = rng.uniform(-p.arena, p.arena, (m, 2))
            vel = rng.uniform(-p.max_start_speed, p.max_start_speed, (m, 2))
            return start, vel, goal

        def accept(start, vel, goal):
            r = p.obstacle_radius + p.sample_margin
            return (
                (np.linalg.norm(start - self.center, axis=1) > r)
                & (np.linalg.norm(goal - self.center, axis=1) > r)
                & (np.linalg.norm(start - goal, axis=1) >= p.min_start_goal_distance)
            )

        start, vel, goal = rejection_sample(rng, n, draw, accept)
        return start, vel, goal[:, None, :]
