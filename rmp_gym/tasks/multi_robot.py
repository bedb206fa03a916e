"""Multi-robot goal reaching: N planar robots swap places on a ring.

Defaults follow docs/theory.md §3.2: 10 robots on a circle of radius 10, goal of robot i at
``10 (cos θ_i, sin θ_i)``, ``θ_i = 2πi/N``, start at the antipode, centre-to-centre safety
distance R = 1, default goal attractor per robot, collision avoidance on all pairs.

``MultiRobotParams.layout`` mixes three kinds of episodes (``LayoutMix``): the default
antipodal swap from a random ring phase, the paper's exactly symmetric swap (phase 0, tiny
noise: the deadlock of RMPflow-GDS) and random derangements of the ring positions.  ``CROWD``
is the hard preset of ``rmp_gym/MultiRobotCrowd-v0`` (docs/crowd.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..rmp import (
    CircleDistance,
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
    normalise_walls,
    norms,
    pairwise_distances,
    rejection_sample,
)

#: Candidate episodes of a feasibility probe (``check_feasible``), and the smallest fraction of
#: them that ``sample`` must keep for the parameters to count as feasible.
PROBE_DRAWS, MIN_ACCEPTANCE = 1000, 0.02
#: The start layouts of ``LayoutMix``, in the order of its probabilities.
LAYOUTS = ("antipodal", "symmetric", "permutation")


@dataclass(frozen=True)
class LayoutMix:
    """Probabilities of the start layouts of an episode (they must sum to 1).

    antipodal: random ring phase, Gaussian noise ``start_noise`` on each start, goals the
    exact antipodes of the starts (the default, alone: today's sampling draw for draw);
    symmetric: the paper's exactly symmetric swap (ring phase 0) with noise
    ``symmetric_noise`` (task units), goals the antipodes; permutation: random ring phase and
    noise ``start_noise``, robot i's goal the start of robot ``π(i)`` for a random
    derangement ``π`` (no robot starts at its goal).
    """

    antipodal: float = 1.0
    symmetric: float = 0.0
    permutation: float = 0.0
    symmetric_noise: float = 1e-3

    def __post_init__(self):
        p = self.probabilities
        if not (np.all(np.isfinite(p)) and np.all(p >= 0) and abs(p.sum() - 1.0) < 1e-9):
            raise ValueError(f"layout probabilities must be ≥ 0 and sum to 1, got {self}")
        if not (np.isfinite(self.symmetric_noise) and self.symmetric_noise >= 0):
            raise ValueError(f"symmetric_noise must be ≥ 0, got {self.symmetric_noise}")

    @property
    def probabilities(self) -> np.ndarray:
        """``(3,)`` probabilities in the order of ``LAYOUTS``."""
        return np.array([getattr(self, name) for name in LAYOUTS], dtype=float)

    @property
    def antipodal_only(self) -> bool:
        return self.antipodal == 1.0


@dataclass(frozen=True)
class MultiRobotParams:
    """N robots, ring radius (None: ``max(10, 0.3 N)``), safety distance, leaves, the start
    layouts and static obstacles.

    obstacles: static discs ``(x, y, radius)`` (task units); a robot keeps its centre
    ``radius + safety_distance / 2`` from an obstacle's centre (robots are discs of radius
    ``safety_distance / 2``), through one collision-avoidance leaf ``obstacle`` per disc
    (``"obstacle0"``, ``"obstacle1"``, ...).
    """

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
    layout: LayoutMix = LayoutMix()
    obstacles: tuple[tuple[float, float, float], ...] = ()
    obstacle: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=1e-8)
    # walls: None, or the box (x_min, x_max, y_min, y_max) every robot stays inside (a barrier
    # leaf on its distances to the sides, divided by wall_scale; the Robotarium profile sets it)
    walls: tuple | None = None
    wall: CollisionAvoidanceParams = CollisionAvoidanceParams(epsilon=0.2, eta=1.0)
    wall_scale: float = 0.02

    def __post_init__(self):
        normalise_walls(self)
        if int(self.num_robots) != self.num_robots or self.num_robots < 2:
            raise ValueError(f"num_robots must be an integer ≥ 2, got {self.num_robots!r}")
        if self.safety_distance <= 0:
            raise ValueError(f"safety_distance must be positive, got {self.safety_distance}")
        if self.start_noise < 0:
            raise ValueError(f"start_noise must be ≥ 0, got {self.start_noise}")
        if self.radius is not None and not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"radius must be positive, got {self.radius}")
        discs = np.asarray(self.obstacles, dtype=float).reshape(-1, 3)
        if not (np.isfinite(discs).all() and np.all(discs[:, 2] > 0)):
            raise ValueError(f"obstacles must be finite (x, y, radius > 0) discs: {self.obstacles}")

    @property
    def obstacle_centers(self) -> np.ndarray:
        """``(O, 2)`` centres of the static obstacles."""
        return np.asarray(self.obstacles, dtype=float).reshape(-1, 3)[:, :2]

    @property
    def obstacle_distances(self) -> np.ndarray:
        """``(O,)`` smallest centre-to-centre distance of a robot to each obstacle."""
        radii = np.asarray(self.obstacles, dtype=float).reshape(-1, 3)[:, 2]
        return radii + 0.5 * self.safety_distance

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
        for k, (center, dist) in enumerate(zip(p.obstacle_centers, p.obstacle_distances)):
            root.add(
                CircleDistance(center, dist, num_points=self.num_robots),
                CollisionAvoidance(p.obstacle, name=f"obstacle{k}"),
            )
        self.add_walls(root)
        return root

    def obstacle_clearance(self, q: np.ndarray) -> np.ndarray:
        """Smallest distance of a robot to an obstacle minus its safety distance, ``(B,)``
        (``inf`` without obstacles); ``q`` may be ``(B, 2N)`` or ``(B, N, 2)``."""
        p = self.params
        if not p.obstacles:
            return np.full(q.shape[0], np.inf)
        pos = q.reshape(q.shape[0], self.num_robots, 1, 2)
        d = np.linalg.norm(pos - p.obstacle_centers, axis=-1) - p.obstacle_distances
        return d.min(axis=(1, 2))

    def clearance(self, q):
        robots = super().clearance(q)
        return (
            robots if not self.params.obstacles else np.minimum(robots, self.obstacle_clearance(q))
        )

    def collision_message(self):
        if not self.params.obstacles:
            return super().collision_message()
        return f"{super().collision_message()} or a robot touches an obstacle"

    def goal_distances(self, q):
        """Each robot's distance to its goal, ``(B, N)``; with obstacles, the length of the
        shortest path around the disc that encloses them (``detour_disc``), so that the
        reward's progress term pays for passing the obstacles, not for running into them (a
        point inside the disc counts as its radial projection onto the rim)."""
        if not self.params.obstacles:
            return super().goal_distances(q)
        center, radius = self.detour_disc()
        return around_disc(self.positions(q) - center, self.goal - center, radius)

    def detour_disc(self) -> tuple[np.ndarray, float]:
        """Centre ``(2,)`` (the obstacles' centroid) and radius of the smallest disc about it
        that holds every obstacle's safety disc (``radius + safety_distance / 2``)."""
        p = self.params
        center = p.obstacle_centers.mean(axis=0)
        reach = np.linalg.norm(p.obstacle_centers - center, axis=1) + p.obstacle_distances
        return center, float(reach.max())

    def check_goal(self, goals):
        if self.params.obstacles and np.any(self.obstacle_clearance(goals) <= 0.0):
            raise ValueError("a goal is inside an obstacle (closer than its radius + R/2)")

    def goal_error(self, q):
        return self.positions(q) - self.goal

    def success(self, q, qd):
        p = self.params
        dist = norms(self.goal_error(q), axis=2)
        speed = norms(self.positions(qd), axis=2)
        return np.all((dist <= p.success_radius) & (speed <= p.success_speed), axis=1)

    def sample(self, rng: np.random.Generator, n: int):
        """Starts and goals of ``n`` episodes drawn from ``params.layout``; starts are
        rejected unless every pair keeps ``safety_distance + sample_margin``.

        Returns ``(n, 2N)`` starts, zero ``(n, 2N)`` velocities and ``(n, N, 2)`` goals.
        """
        N = self.num_robots
        start, goal = rejection_sample(rng, n, self._draw, self._acceptable)
        return start.reshape(n, 2 * N), np.zeros((n, 2 * N)), goal

    def _acceptable(self, start, goal) -> np.ndarray:
        """Whether drawn starts and goals ``(m, N, 2)`` are kept, ``(m,)``: every pair
        ``safety_distance + sample_margin`` apart, every robot ``sample_margin`` clear of
        the obstacles and the walls at its start and goal."""
        p = self.params
        ok = pairwise_distances(start, self.pairs).min(axis=1) > p.safety_distance + p.sample_margin
        if p.obstacles:
            clear = np.minimum(self.obstacle_clearance(start), self.obstacle_clearance(goal))
            ok &= clear > p.sample_margin
        if p.walls is not None:
            walls = np.minimum(self.wall_clearance(start), self.wall_clearance(goal))
            ok &= walls > p.sample_margin
        return ok

    def acceptance(self, draws: int = PROBE_DRAWS) -> float:
        """The fraction of ``draws`` candidate episodes (a fixed generator) that ``sample``
        keeps."""
        return float(np.mean(self._acceptable(*self._draw(np.random.default_rng(0), draws))))

    def check_feasible(self):
        """``ValueError`` unless ``sample`` keeps at least ``MIN_ACCEPTANCE`` of its draws
        (then a reset fails with probability below ``(1 − MIN_ACCEPTANCE)^1000 ≈ 2·10⁻⁹``),
        stating the team sizes that fit."""
        if self.acceptance() >= MIN_ACCEPTANCE:
            return
        p, N = self.params, self.num_robots
        fits = [
            m
            for m in range(2, N)
            if MultiRobotGoalReaching(1, replace(p, num_robots=m), nominal=None).acceptance()
            >= MIN_ACCEPTANCE
        ]
        room = f"2 to {fits[-1]}" if fits else "none"
        raise ValueError(
            f"num_robots={N} does not fit on the ring of radius {p.ring_radius:g}: fewer than "
            f"{MIN_ACCEPTANCE:.0%} of random starts keep every pair {p.safety_distance:g} + "
            f"{p.sample_margin:g} apart and clear of the obstacles; feasible num_robots with "
            f"these parameters: {room}"
        )

    def _draw(self, rng: np.random.Generator, m: int):
        """``m`` candidate ``(starts, goals)``, each ``(m, N, 2)``: the layout of each
        episode, a ring phase and Gaussian noise (the default draws exactly these two)."""
        p = self.params
        mix = p.layout
        kind = np.zeros(m, dtype=int)
        if not mix.antipodal_only:
            kind = rng.choice(len(LAYOUTS), size=m, p=mix.probabilities)
        symmetric = kind == LAYOUTS.index("symmetric")
        phase = np.where(symmetric, 0.0, rng.uniform(0, 2 * np.pi, m))
        noise = np.where(symmetric, mix.symmetric_noise, p.start_noise)[:, None, None]
        start = -self.ring(phase)
        start = start + noise * rng.standard_normal(start.shape)
        goal = -start
        permuted = np.flatnonzero(kind == LAYOUTS.index("permutation"))
        if len(permuted):
            order = derangements(rng, len(permuted), self.num_robots)
            goal[permuted] = start[permuted[:, None], order]
        return start, goal


def around_disc(a: np.ndarray, b: np.ndarray, radius: float) -> np.ndarray:
    """Length of the shortest path from ``a`` to ``b`` (``(..., 2)``, relative to a disc's
    centre) that does not enter the disc of ``radius``: the straight segment if it misses
    the disc, else the two tangents and the arc between them.  Points inside the disc are
    first projected radially onto its rim.  Shape ``(...)``."""
    ra, rb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    a = a * np.maximum(1.0, radius / np.maximum(ra, 1e-12))[..., None]
    b = b * np.maximum(1.0, radius / np.maximum(rb, 1e-12))[..., None]
    ra, rb = np.maximum(ra, radius), np.maximum(rb, radius)
    cos = np.clip(np.vecdot(a, b) / (ra * rb), -1.0, 1.0)
    angle = np.arccos(cos)
    ta, tb = np.arccos(radius / ra), np.arccos(radius / rb)  # tangent angles
    straight = np.linalg.norm(a - b, axis=-1)
    wrapped = np.sqrt(ra**2 - radius**2) + np.sqrt(rb**2 - radius**2) + radius * (angle - ta - tb)
    return np.where(angle > ta + tb, wrapped, straight)


def derangements(rng: np.random.Generator, m: int, n: int) -> np.ndarray:
    """``m`` uniformly random permutations of ``n`` items without fixed points, ``(m, n)``."""
    out = np.empty((m, n), dtype=int)
    todo = np.arange(m)
    while len(todo):
        perm = np.argsort(rng.random((len(todo), n)), axis=1)
        ok = np.all(perm != np.arange(n), axis=1)
        out[todo[ok]] = perm[ok]
        todo = todo[~ok]
    return out


#: The hard preset of ``rmp_gym/MultiRobotCrowd-v0`` (calibrated in docs/crowd.md): eight
#: robots on a ring of radius 5 around a cluster of four pillars whose gaps no robot fits
#: through (their notches are local minima of the root potential); 20 % antipodal swaps,
#: 30 % exactly symmetric swaps, 50 % derangements.
CROWD = MultiRobotParams(
    num_robots=8,
    radius=5.0,
    layout=LayoutMix(antipodal=0.2, symmetric=0.3, permutation=0.5),
    obstacles=((1.6, 0.0, 0.8), (0.0, 1.6, 0.8), (-1.6, 0.0, 0.8), (0.0, -1.6, 0.8)),
)

#: Named parameter presets of the multi-robot task (the ``preset`` argument of its envs).
PRESETS = {"crowd": CROWD}
