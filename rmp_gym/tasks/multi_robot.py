"""Multi-robot goal reaching: N planar robots swap to the antipodes of their starts.

Defaults follow docs/theory.md §3.2: 10 robots on a circle of radius 10, goal of robot i at
``10 (cos θ_i, sin θ_i)``, ``θ_i = 2πi/N``, start at the antipode, centre-to-centre safety
distance R = 1, default goal attractor per robot, collision avoidance on all pairs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..rmp import (
    CollisionAvoidance,
    CollisionAvoidanceParams,
    GoalAttractorParams,
    Node,
    Offset,
    PairwiseDistance,
)
from .base import (
    ControlParams,
    RobotTeamTask,
    all_pairs,
    pairwise_distances,
    rejection_sample,
)


@dataclass(frozen=True)
class MultiRobotParams:
    """N robots, ring radius (None: ``max(10, 0.3 N)``), safety distance and leaves."""

    num_robots: int = 10
    radius: float | None = None
    safety_distance: float = 1.0
    collision: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=1e-8)
    attractor: GoalAttractorParams = GoalAttractorParams()
    control: ControlParams = field(default_factory=ControlParams)
    start_noise: float = 0.2  # std of the Gaussian noise on sampled starts
    sample_margin: float = 0.5  # sampled starts keep this clearance between robots
    success_radius: float = 0.25
    success_speed: float = 0.5

    def __post_init__(self):
        if int(self.num_robots) != self.num_robots or self.num_robots < 2:
            raise ValueError(f"num_robots must be an integer ≥ 2, got {self.num_robots!r}")
        if self.safety_distance <= 0:
            raise ValueError(f"safety_distance must be positive, got {self.safety_distance}")
        if self.start_noise < 0:
            raise ValueError(f"start_noise must be ≥ 0, got {self.start_noise}")

    @property
    def ring_radius(self) -> float:
        return max(10.0, 0.3 * self.num_robots) if self.radius is None else float(self.radius)


def robotarium_params(num_robots: int = 10) -> MultiRobotParams:
    """The task at the Robotarium's scale (metres, docs/theory.md §3.4): a ring of radius
    0.75 m inside the 3.2 m × 2 m arena, look-ahead points kept 0.2 m apart, the formation
    leader's goal attractor (docs/theory.md §3.3), the testbed's 0.033 s period, success
    within 5 cm at ≤ 5 cm/s."""
    return MultiRobotParams(
        num_robots=num_robots,
        radius=0.75,
        safety_distance=0.2,
        collision=CollisionAvoidanceParams(epsilon=1e-8, eta=0.5),
        attractor=GoalAttractorParams(w_l=0.01, sigma=0.1, eta=1.0),
        control=ControlParams(dt=0.033, action_scale=0.5, v_ref=0.1),
        start_noise=0.02,
        sample_margin=0.1,
        success_radius=0.05,
        success_speed=0.05,
    )


class MultiRobotGoalReaching(RobotTeamTask):
    """N robots, each with a goal leaf (K = N blocks) and pairwise collision avoidance."""

    def __init__(self, batch=1, params: MultiRobotParams | None = None, **kwargs):
        self.params = params or MultiRobotParams()
        self.num_robots = self.num_goals = int(self.params.num_robots)
        self.pairs = all_pairs(self.num_robots)
        super().__init__(batch, **kwargs)

    def ring(self, phase=0.0) -> np.ndarray:
        """Positions on the ring, ``radius (cos θ_i, sin θ_i)``, ``θ_i = 2πi/N + phase``:
        ``(N, 2)`` for a scalar phase, ``(m, N, 2)`` for ``m`` phases."""
        phase = np.asarray(phase, dtype=float)[..., None]
        theta = 2 * np.pi * np.arange(self.num_robots) / self.num_robots + phase
        return self.params.ring_radius * np.stack([np.cos(theta), np.sin(theta)], axis=-1)

    def default_goal(self):
        return self.ring()

    def reference_start(self, noise: float = 0.0, rng=None):
        """The antipodal start ``(q, qd)`` (``(2N,)`` each); exactly symmetric by default."""
        start = -self.ring()
        if noise > 0:
            start = start + noise * np.random.default_rng(rng).standard_normal(start.shape)
        return start.reshape(-1), np.zeros(self.dim)

    def build_tree(self):
        p = self.params
        R = p.safety_distance
        root = Node()
        root.add(Offset(self.goal_view()), self.goal_leaf(p.attractor))
        root.add(
            PairwiseDistance(self.num_robots, self.pairs, offset=R, scale=R),
            CollisionAvoidance(p.collision, name="collision"),
        )
        return root

    def goal_error(self, q):
        return self.positions(q) - self.goal

    def success(self, q, qd):
        p = self.params
        dist = np.linalg.norm(self.goal_error(q), axis=2)
        speed = np.linalg.norm(self.positions(qd), axis=2)
        return np.all((dist <= p.success_radius) & (speed <= p.success_speed), axis=1)

    def sample(self, rng: np.random.Generator, n: int):
        """Random ring phase plus Gaussian noise; goals are the exact antipodes of the starts.

        Returns ``(n, 2N)`` starts, zero ``(n, 2N)`` velocities and ``(n, N, 2)`` goals.
        """
        p, N = self.params, self.num_robots

        def draw(rng, m):
            phase = rng.uniform(0, 2 * np.pi, m)
            start = -self.ring(phase)
            start = start + p.start_noise * rng.standard_normal(start.shape)
            return (start,)

        def accept(start):
            sep = p.safety_distance + p.sample_margin
            return pairwise_distances(start, self.pairs).min(axis=1) > sep

        (start,) = rejection_sample(rng, n, draw, accept)
        return start.reshape(n, 2 * N), np.zeros((n, 2 * N)), -start
