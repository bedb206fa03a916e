"""The control task contract (``Task``) and what every task shares: the goal leaf, the
simulator, start checks and goal bookkeeping.

A task is control only: its tree, its starts and goals, its clearance and its success
criterion.  The RL reward belongs to the environment layer (``rmp_gym/envs/reward.py``).

A task owns a batch of B instances of one RMP-tree.  Its per-instance goals live in
``task.goal`` (shape ``(B, G, 2)``, G goal leaves' blocks), which the tree's goal map reads in
place, so ``set_goals`` changes the goals of a running batch.  The goal leaf is named
``"goal"`` and takes actions of shape ``(B, G, 2)`` in ``[-1, 1]``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..rmp import (
    BoxDistance,
    ClfLeaf,
    CollisionAvoidance,
    GoalAttractor,
    GoalAttractorParams,
    Node,
    RMPTree,
    check_nominal,
    fused,
)
from ..sim import Simulator, StepResult

#: The largest action stiffness accepted, ``κ = action_scale · dt / (v_ref · 2^max_depth)``:
#: the gated action turns a robot's velocity at up to ``action_scale / v_ref`` rad/s (times
#: ``√2`` at a corner action), so ``κ`` is the turn it imposes over the finest substep step
#: control may take.  Measured (``python -m benchmarks.stiffness``, docs/design.md §3.6): no
#: env hit the depth limit up to κ = 0.2 in 400 adversarial steps, the 2D env first did at
#: κ ≈ 0.4; beyond, step control needs the fallback on most steps.
MAX_ACTION_STIFFNESS = 0.2


def max_action_scale(dt: float, v_ref: float, max_depth: int) -> float:
    """The largest ``action_scale`` (task units/s²) that step control resolves at period
    ``dt`` (s), gate speed ``v_ref`` (task units/s) and ``max_depth`` halvings:
    ``MAX_ACTION_STIFFNESS · v_ref · 2^max_depth / dt``."""
    return MAX_ACTION_STIFFNESS * v_ref * 2.0**max_depth / dt


@dataclass(frozen=True)
class ControlParams:
    """How the goal leaf is controlled.

    dt: control period (s); action_scale: acceleration per unit action above ``v_ref``
    (task units/s², at most ``max_action_scale(dt, v_ref, max_depth)``: ``ValueError``
    beyond); v_ref: speed scale of the action gate (task units/s); max_depth: step control's
    most halvings of one period (an integer in ``[0, 16]``).
    """

    dt: float = 0.05
    action_scale: float = 5.0
    v_ref: float = 1.0
    max_depth: int = 8

    def __post_init__(self):
        for key in ("dt", "action_scale", "v_ref"):
            value = getattr(self, key)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{key} must be a positive number, got {value!r}")
        depth = self.max_depth
        if (
            isinstance(depth, bool)
            or not isinstance(depth, int | np.integer)
            or not 0 <= depth <= 16
        ):
            raise ValueError(f"max_depth must be an integer in [0, 16], got {depth!r}")
        bound = max_action_scale(self.dt, self.v_ref, self.max_depth)
        if self.action_scale > bound:
            raise ValueError(
                f"action_scale must be at most {bound:.4g} at dt = {self.dt:g} s, v_ref = "
                f"{self.v_ref:g} and max_depth = {self.max_depth} (MAX_ACTION_STIFFNESS · v_ref "
                f"· 2^max_depth / dt: beyond it step control cannot resolve the action), got "
                f"{self.action_scale!r}"
            )


def distance_to(points: np.ndarray, center: np.ndarray) -> np.ndarray:
    """``‖p − center‖`` of planar points ``(M, 2)`` from one ``center (2,)``, ``(M,)``: the
    values of ``sqrt(Σ_i (p − c)_i²)``, computed column by column (a ``(2,)`` broadcast over
    ``(M, 2)`` rows costs numpy a loop per row)."""
    dx, dy = points[:, 0] - center[0], points[:, 1] - center[1]
    return np.sqrt(dx * dx + dy * dy)


def pairwise_distances(points: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """``‖p_i − p_j‖`` for each pair: points ``(B, N, 2)``, pairs ``(P, 2)`` → ``(B, P)``."""
    delta = points[:, pairs[:, 0]] - points[:, pairs[:, 1]]
    return np.sqrt(np.einsum("bpi,bpi->bp", delta, delta))


def pair_clearance(q: np.ndarray, pairs: np.ndarray, safety: float) -> np.ndarray:
    """``min_p ‖p_i − p_j‖ − safety`` over the pairs ``(P, 2)`` of each configuration ``q
    (B, 2N)``, ``(B,)``: the compiled kernel where it runs (the same numbers, one square root
    per configuration instead of one per pair), else ``pairwise_distances``."""
    if not fused.ENABLED:
        points = q.reshape(q.shape[0], -1, 2)
        return pairwise_distances(points, pairs).min(axis=1) - safety
    q = np.ascontiguousarray(q, dtype=float)
    return fused.K.pair_clearance(q, np.ascontiguousarray(pairs, dtype=np.int64), float(safety))


def norms(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Euclidean norms of ``x`` along ``axis``: ``np.linalg.norm``'s values bit for bit, at a
    fraction of its overhead on the small arrays of a single env.  Planar vectors (an axis of
    length 2) add their two squares column by column, the sum that numpy's reduction forms,
    without its per-row loop over a short axis."""
    if x.shape[axis] == 2:
        lead = (slice(None),) * (axis % x.ndim)
        u, v = x[lead + (0,)], x[lead + (1,)]
        return np.sqrt(u * u + v * v)
    return np.sqrt((x * x).sum(axis=axis))


def all_pairs(n: int) -> np.ndarray:
    """All unordered pairs ``i < j`` of n robots, shape ``(n(n−1)/2, 2)``."""
    i, j = np.triu_indices(n, 1)
    return np.stack([i, j], axis=1)


class Task(ABC):
    """Base class of a control task: B instances of one RMP-tree over ``num_robots`` planar
    robots (configuration ``q`` of shape ``(B, 2·num_robots)``, task units) with
    ``num_goals`` goal blocks.

    A new task sets ``num_robots``, ``num_goals`` and ``params`` (a dataclass with a
    ``control: ControlParams`` field) before calling ``Task.__init__``, and implements the
    abstract methods below; docs/extending.md has a worked example.

    batch: number of instances B; nominal: the goal leaf's base nominal (``"potential"``,
    ``"spiral"``, ``"sinusoidal"``, ``"gds"``), or ``None`` for a plain GDS goal attractor
    (RMPflow-GDS, no CLF leaf); projection: project the nominal onto the CLF half-space
    (``False`` is the unfiltered baseline); weight, rate: the CLF leaf's P and α options.
    """

    num_robots: int
    num_goals: int
    params: object
    num_threads: int | None = None  # the simulator's (``set_num_threads``)

    def __init__(
        self,
        batch: int = 1,
        nominal: str | None = "potential",
        projection: bool = True,
        weight: str = "identity",
        rate: str = "metric",
    ):
        if int(batch) != batch or batch < 1:
            raise ValueError(f"batch must be a positive integer, got {batch!r}")
        if nominal is not None:
            check_nominal(nominal)
        self.batch, self.nominal, self.projection = int(batch), nominal, bool(projection)
        self.weight, self.rate = weight, rate
        self.dim = 2 * self.num_robots
        self.goal = np.zeros((self.batch, self.num_goals, 2))
        self.goal[:] = self.default_goal()
        self.tree = RMPTree(self.build_tree(), self.dim)
        self.use_controller(self.tree)

    # -- the contract ---------------------------------------------------------------------
    @abstractmethod
    def build_tree(self) -> Node:
        """The root ``Node`` of the task's RMP-tree.  The goal leaf is ``goal_leaf(...)``
        (named ``"goal"``) under a map that reads ``goal_view()`` in place, so that
        ``set_goals`` moves the goals of a running batch."""

    @abstractmethod
    def default_goal(self) -> np.ndarray:
        """The reference goal(s), ``(G, 2)``."""

    @abstractmethod
    def clearance(self, q: np.ndarray) -> np.ndarray:
        """Smallest distance minus safety distance over every barrier, ``(B,)`` for ``q``
        ``(B, 2N)`` (any batch size: the simulator calls it on interpolated states)."""

    @abstractmethod
    def success(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Whether each instance reached its goal(s), ``(B,)`` bool."""

    @abstractmethod
    def goal_error(self, q: np.ndarray) -> np.ndarray:
        """Goal-leaf coordinates ``z = y − goal`` per goal block, ``(B, G, 2)``."""

    @abstractmethod
    def sample(self, rng: np.random.Generator, n: int):
        """``n`` random episodes: starts ``(n, 2N)``, start velocities ``(n, 2N)`` and goals
        ``(n, G, 2)``, all feasible (``check_start`` and ``check_goal`` pass)."""

    # -- shared ---------------------------------------------------------------------------
    def goal_leaf(self, params: GoalAttractorParams) -> ClfLeaf | GoalAttractor:
        """The goal leaf: a CLF leaf over the nominal, or the GDS attractor itself."""
        geometry = GoalAttractor(params, name="goal")
        if self.nominal is None:
            return geometry
        c = self.params.control
        return ClfLeaf(
            geometry,
            nominal=self.nominal,
            rate=self.rate,
            weight=self.weight,
            action_scale=c.action_scale,
            v_ref=c.v_ref,
            projection=self.projection,
        )

    def use_controller(self, controller, **options):
        """Simulate the closed loop of ``controller`` (the task's ``tree``, or an object with
        its ``evaluate``, ``lyapunov`` and ``take``, such as a QP baseline) from now on, at the
        task's control period and clearance; ``options`` go to ``Simulator`` (default
        ``max_depth``: the task's)."""
        c = self.params.control
        options.setdefault("max_depth", c.max_depth)
        options.setdefault("num_threads", self.num_threads)
        self.simulator = Simulator(controller, c.dt, self.clearance, **options)

    def set_num_threads(self, num_threads: int | None):
        """The threads the simulator's compiled substeps may use from now on, this
        simulator's and those of later ``use_controller`` calls (``None``: the default,
        ``rmp_gym.sim.threads``); ``ValueError`` unless a positive int or ``None``."""
        self.simulator.num_threads = num_threads
        self.num_threads = num_threads

    def goal_view(self) -> np.ndarray:
        """``task.goal`` as the flat ``(B, 2G)`` array the goal map reads (a view)."""
        return self.goal.reshape(self.batch, 2 * self.num_goals)

    def positions(self, q: np.ndarray) -> np.ndarray:
        """Robot positions ``(B, N, 2)`` from a configuration ``(B, 2N)``."""
        return q.reshape(q.shape[0], self.num_robots, 2)

    def set_goals(self, goals, index=None):
        """Set the goals ``(B, G, 2)`` (or ``(G, 2)`` broadcast) of instances ``index``."""
        goals = np.asarray(goals, dtype=float)
        index = slice(None) if index is None else index
        target = self.goal[index]
        try:
            goals = np.broadcast_to(goals, target.shape)
        except ValueError:
            raise ValueError(
                f"goal must have shape {target.shape[1:]} per instance, got {goals.shape}"
            ) from None
        if not np.isfinite(goals).all():
            raise ValueError("goal must be finite")
        self.check_goal(goals.reshape(-1, self.num_goals, 2))
        self.goal[index] = goals

    def check_feasible(self):
        """Raise ``ValueError`` stating the feasible range where the task's parameters leave
        ``sample`` no room (robots on a ring, obstacles in an arena); feasible by default."""
        return None

    def check_goal(self, goals: np.ndarray):
        """Raise ``ValueError`` for goals ``(n, G, 2)`` no robot may reach (inside an
        obstacle, say); by default every finite goal is reachable."""
        return None

    def check_start(self, q: np.ndarray, qd: np.ndarray):
        """Raise ``ValueError`` naming the problem for an infeasible start ``(B, 2N)``."""
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        if q.shape[1:] != (self.dim,) or qd.shape != q.shape:
            raise ValueError(
                f"start and start_velocity must have {self.num_robots} positions (2 each)"
            )
        if not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise ValueError("start and start_velocity must be finite")
        if np.any(self.clearance(q) <= 0.0):
            raise ValueError(self.collision_message())

    def collision_message(self) -> str:
        return "start state collides"

    @property
    def goal_robots(self) -> tuple[int, ...]:
        """For each goal block, the robot whose position it is, ``(G,)`` (default: robot g
        for block g)."""
        return tuple(range(self.num_goals))

    def goal_distances(self, q: np.ndarray) -> np.ndarray:
        """Distance of each goal block to its goal, ``(B, G)`` (task units)."""
        return norms(self.goal_error(q), axis=2)

    def goal_distance(self, q: np.ndarray) -> np.ndarray:
        """Mean of ``goal_distances`` over the goal blocks, ``(B,)``."""
        d = self.goal_distances(q)
        if d.shape[1] == 1:  # the mean of one (a sum over a short axis loops per row)
            return d[:, 0]
        return d.sum(axis=1) / d.shape[1]  # the mean, as ``mean`` computes it

    def goal_directions(self, q: np.ndarray, step: float = 1e-6) -> np.ndarray:
        """The unit direction ``(B, G, 2)`` in which each goal block's ``goal_distances``
        falls fastest as its robot moves: the straight way to the goal, or, where the
        distance goes around obstacles, the way around them.  Central differences of
        ``goal_distances`` over ``step`` (task units), moving every goal robot at once (a
        block's distance depends on its own robot only); zero where the distance is flat."""
        columns = 2 * np.asarray(self.goal_robots)
        grad = np.empty((len(q), self.num_goals, 2))
        for axis in (0, 1):
            dq = np.zeros(q.shape[1])
            dq[columns + axis] = step
            grad[..., axis] = self.goal_distances(q + dq) - self.goal_distances(q - dq)
        norm = np.linalg.norm(grad, axis=2, keepdims=True)
        return -grad / np.where(norm > 0, norm, 1.0)

    def step(self, q, qd, t, action=None, lyapunov=None, finish=None) -> StepResult | dict:
        """One control period of every instance; ``action`` ``(B, G, 2)`` held over it.

        ``lyapunov``: ``V(q, qd)`` ``(B,)`` when already known (saves one evaluation);
        ``finish``: per-part work on the parts' threads (``Simulator.step``).
        """
        actions = None if action is None or self.nominal is None else {"goal": action}
        return self.simulator.step(q, qd, t, actions, lyapunov=lyapunov, finish=finish)

    #: The per-instance arrays of a task, first axis the batch, that ``part`` slices (the
    #: others are shared by every instance).
    instance_arrays: tuple[str, ...] = ("goal",)

    def part(self, index) -> Task:
        """A shallow copy of this task for the batch instances ``index`` (a slice, or an int
        array): its ``instance_arrays`` those of this task's instances (views for a slice),
        the rest shared; for the env layer's work on a part of the batch (``success``,
        ``goal_error``, ``clearance``, …), not for simulation (its tree is this task's)."""
        view = object.__new__(type(self))  # a shallow copy (copy.copy, without its detours)
        view.__dict__.update(self.__dict__)
        view.batch = (
            len(range(*index.indices(self.batch))) if isinstance(index, slice) else len(index)
        )
        for name in self.instance_arrays:
            setattr(view, name, getattr(self, name)[index])
        return view


class RobotTeamTask(Task):
    """A task of several robots that keep ``params.safety_distance`` (centre to centre) on
    every pair in ``self.pairs`` and, where ``params.walls`` is a box
    ``(x_min, x_max, y_min, y_max)`` (m), stay inside it (``None``: no walls)."""

    pairs: np.ndarray

    def add_walls(self, root: Node) -> None:
        """Add the walls, if any, to ``root``: every robot's distances to the box's four
        sides (one ``BoxDistance`` over all 2N coordinates, divided by
        ``params.wall_scale``) into one barrier leaf ``"walls"`` of 4N blocks."""
        walls = self.params.walls
        if walls is None:
            return
        x0, x1, y0, y1 = walls
        low = np.tile([x0, y0], self.num_robots)
        high = np.tile([x1, y1], self.num_robots)
        box = BoxDistance(low, high, scale=self.params.wall_scale)
        root.add(box, CollisionAvoidance(self.params.wall, name="walls"))

    def wall_clearance(self, q: np.ndarray) -> np.ndarray:
        """Smallest distance of a robot to a side of the walls' box, negative outside,
        ``(B,)`` (m; ``inf`` without walls)."""
        walls = self.params.walls
        if walls is None:
            return np.full(q.shape[0], np.inf)
        x0, x1, y0, y1 = walls
        pos = self.positions(q)
        x, y = pos[..., 0], pos[..., 1]
        return np.minimum(np.minimum(x - x0, x1 - x), np.minimum(y - y0, y1 - y)).min(axis=1)

    def clearance(self, q):
        robots = pair_clearance(q, self.pairs, self.params.safety_distance)
        return robots if self.params.walls is None else np.minimum(robots, self.wall_clearance(q))

    def collision_message(self):
        if self.params.walls is not None:
            return (
                f"start positions overlap (two robots closer than "
                f"{self.params.safety_distance}) or a robot is not inside the walls"
            )
        return f"start positions overlap (two robots closer than {self.params.safety_distance})"


def normalise_walls(params) -> None:
    """Check the wall fields of a frozen parameter dataclass in its ``__post_init__``:
    ``walls`` stored as ``check_walls`` returns it, ``wall_scale`` positive."""
    object.__setattr__(params, "walls", check_walls(params.walls))
    if not params.wall_scale > 0:
        raise ValueError(f"wall_scale must be positive, got {params.wall_scale}")


def check_walls(walls) -> tuple | None:
    """``walls`` as a float box ``(x_min, x_max, y_min, y_max)`` (m), or ``None``;
    ``ValueError`` unless finite with ``x_min < x_max`` and ``y_min < y_max``."""
    if walls is None:
        return None
    box = np.asarray(walls, dtype=float)
    if box.shape != (4,) or not np.isfinite(box).all() or box[0] >= box[1] or box[2] >= box[3]:
        raise ValueError(f"walls must be a box (x_min, x_max, y_min, y_max), got {walls!r}")
    return tuple(float(b) for b in box)


def rejection_sample(rng: np.random.Generator, n: int, draw, accept, tries: int = 1000):
    """Draw ``n`` samples with ``draw(rng, m) -> arrays`` until ``accept(*arrays)`` holds."""
    out = None
    for _ in range(tries):
        cand = draw(rng, n)
        ok = accept(*cand)
        kept = tuple(c[ok] for c in cand)
        out = kept if out is None else tuple(np.concatenate([a, b]) for a, b in zip(out, kept))
        if len(out[0]) >= n:
            return tuple(a[:n] for a in out)
    raise RuntimeError("could not sample feasible starts; the task's parameters are too tight")
