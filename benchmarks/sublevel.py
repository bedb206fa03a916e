"""The certified ceiling's upper bound: reachability inside the sublevel set {Φ ≤ V₀}.

Under the projection V never rises (beyond ``LYAPUNOV_TOL · max(1, |V|)`` per step), and
``V = Φ(q) + Σ ½ żᵀ G ż ≥ Φ(q)`` because every leaf's metric is positive definite (the goal
leaf's ``w ≥ w_l > 0``, a barrier's gated ``s⁻⁴ u`` with ``u ≥ ε > 0``).  A certified
trajectory therefore never leaves the connected component of ``{q : Φ(q) ≤ V_max}`` that
contains its start, ``V_max`` being V at the start (its start velocity's kinetic part
included) plus the tolerance summed over the time limit.  An episode whose success disc (the
success radius around the goal) does not meet that component is impossible for every
certified policy.

The component is over-approximated on a grid of square cells: a cell counts as passable
unless a lower bound of Φ over the whole cell exceeds ``V_max`` or the cell lies wholly inside
an obstacle or beyond a wall.  Φ is a sum of terms each monotone in one distance — the goal
attractor's ``Φ_g(r)`` increasing in the distance ``r`` to the goal, a barrier's
``½ α_b s⁻⁸`` decreasing in its normalised distance ``s > 0`` — and each distance's extreme
over a rectangle is exact (the nearest point of the cell to the goal, the farthest from an
obstacle's centre or a wall), so the sum of the terms' infima bounds Φ from below over the
cell.  The passable cells are joined through shared sides and corners (8-connectivity), so
every continuous path inside the true component runs through passable, connected cells: the
grid can only call more episodes possible, never an episode impossible that is not.  A
verdict "impossible" at any cell size is final; "possible" is refined on finer grids down to
the finest size asked for.

Robot teams (``rmp_gym/MultiRobotCrowd-v0``) get a per-robot relaxation: every other term
of the team's Φ (the other robots' goal attractors, the pairs' barriers) is ≥ 0, so robot i
stays in the component of ``{p : Φ_g,i(p) + Σ_obstacles ψ(p) ≤ V_max}`` of its start, and
the episode is impossible if some robot's success disc lies outside its component.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from rmp_gym.rmp import (
    CollisionAvoidance,
    CollisionAvoidanceParams,
    GoalAttractor,
    GoalAttractorParams,
)
from rmp_gym.sim.certificate import LYAPUNOV_TOL

#: the cell sizes (m) of the refinement, coarse to fine, and the most cells of one grid
CELLS, MAX_CELLS = (0.16, 0.08, 0.04, 0.02), 1_000_000
#: relative slack of the comparison with ``V_max`` (round-off of Φ's quadrature)
SLACK = 1e-9
#: the step (m) of the goal attractor's tabulated potential in the cells' bound
GOAL_STEP = 1e-3


def level(v0: float, steps: int) -> float:
    """``V_max``: the largest V a certified episode of ``steps`` control periods can reach from
    ``v0 ≥ 0`` (a step may rise by ``LYAPUNOV_TOL · max(1, V) ≤ LYAPUNOV_TOL · (V + 1)``,
    compounded: ``(v0 + 1)(1 + tol)^steps − 1``)."""
    return float((v0 + 1.0) * (1.0 + LYAPUNOV_TOL) ** steps - 1.0)


@dataclass(frozen=True)
class RobotPotential:
    """One robot's potential in the plane: ``Φ(p) = Φ_g(‖p − goal‖) + Σ_k ψ(‖p − c_k‖/R_k − 1)
    + Σ_walls ψ_w((p − low)/scale, (high − p)/scale)``.

    goal: ``(2,)``; attractor: the goal leaf's parameters; centres ``(K, 2)`` and radii
    ``(K,)``: the obstacles' ``CirclesDistance`` (or ``CircleDistance``) normalisation,
    ``barrier`` their leaf's parameters; walls: ``None`` or ``(low (2,), high (2,), scale,
    params)`` of a ``BoxDistance`` barrier.  Lengths in m.
    """

    goal: np.ndarray
    attractor: GoalAttractorParams
    centres: np.ndarray
    radii: np.ndarray
    barrier: CollisionAvoidanceParams
    walls: tuple | None = None

    def _goal_term(self, r: np.ndarray) -> np.ndarray:
        """``Φ_g(r)`` at distances ``r`` ``(M,)`` (m)."""
        z = np.stack([r, np.zeros_like(r)], axis=-1)[:, None, :]
        return GoalAttractor(self.attractor).potential(z)[:, 0]

    def _goal_floor(self, r: np.ndarray) -> np.ndarray:
        """A lower bound of ``Φ_g(r)``: ``Φ_g`` at ``r`` rounded down to a multiple of
        ``GOAL_STEP`` (``Φ_g`` is increasing; one tabulated evaluation per multiple)."""
        k = np.floor(r / GOAL_STEP).astype(int)
        table = self._goal_term(np.arange(k.max() + 1) * GOAL_STEP)
        return table[k]

    @staticmethod
    def _barrier(params: CollisionAvoidanceParams, s: np.ndarray) -> np.ndarray:
        return CollisionAvoidance(params).potential(s[..., None])

    def at(self, p: np.ndarray) -> np.ndarray:
        """Φ at points ``p`` ``(M, 2)``: ``(M,)``."""
        return self.cell_bound(p, np.zeros(2))[0]

    def cell_bound(self, centres: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A lower bound of Φ over each cell (centre ``(M, 2)``, half-widths ``half`` ``(2,)``,
        m) and whether the cell lies wholly inside an obstacle or beyond a wall: ``(M,)``
        each.  Points of a cell in collision are not counted (no certified state is there)."""
        near = np.maximum(np.abs(centres - self.goal) - half, 0.0)
        r = np.sqrt(np.vecdot(near, near))
        bound = self._goal_floor(r) if half.any() else self._goal_term(r)
        blocked = np.zeros(len(centres), dtype=bool)
        if len(self.radii):
            far = np.abs(centres[:, None, :] - self.centres) + half
            s = np.sqrt(np.vecdot(far, far)) / self.radii - 1.0  # largest s over the cell
            blocked |= (s <= 0.0).any(axis=1)
            bound = bound + self._barrier(self.barrier, np.maximum(s, 1e-30)).sum(axis=1)
        if self.walls is not None:
            low, high, scale, params = self.walls
            s = np.concatenate([centres + half - low, high - centres + half], axis=1) / scale
            blocked |= (s <= 0.0).any(axis=1)
            bound = bound + self._barrier(params, np.maximum(s, 1e-30)).sum(axis=1)
        return bound, blocked


def _grid(box: np.ndarray, cell: float):
    """Cell centres ``(nx·ny, 2)``, the grid's shape and its lower corner for ``box``
    ``(xmin, xmax, ymin, ymax)``."""
    low = np.array([box[0], box[2]])
    shape = np.maximum(np.ceil((np.array([box[1], box[3]]) - low) / cell).astype(int), 1)
    ix, iy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    centres = low + (np.stack([ix, iy], axis=-1).reshape(-1, 2) + 0.5) * cell
    return centres, tuple(shape), low


def reachable_at(
    phi: RobotPotential, v_max: float, start, goal, radius: float, box, cell: float, open_box=False
) -> bool:
    """Whether the success disc (``radius`` around ``goal``, inside ``box``) meets the grid's
    over-approximation of the component of ``{Φ ≤ v_max}`` that holds ``start``, on cells of
    side ``cell`` (m) over ``box`` ``(xmin, xmax, ymin, ymax)``.  The component must lie in
    ``box`` (an arena's walls), or ``open_box``: everything outside the box counts as one
    passable, connected region around it (a frame of passable cells), so that a way out of
    the box and back in is never missed.

    ``ValueError`` if the start's own cell is not passable (Φ(start) > v_max, or the start
    outside ``box``): the bound would not be sound."""
    centres, shape, low = _grid(np.asarray(box, float), cell)
    bound, blocked = phi.cell_bound(centres, np.full(2, 0.5 * cell))
    passable = (~blocked & (bound <= v_max * (1.0 + SLACK) + SLACK)).reshape(shape)
    frame = int(open_box)
    passable = np.pad(passable, frame, constant_values=True)
    labels, _ = ndimage.label(passable, structure=np.ones((3, 3), dtype=int))
    labels = labels[frame : frame + shape[0], frame : frame + shape[1]]
    passable = passable[frame : frame + shape[0], frame : frame + shape[1]]
    i, j = np.floor((np.asarray(start, float) - low) / cell).astype(int)
    if not (0 <= i < shape[0] and 0 <= j < shape[1]) or not passable[i, j]:
        raise ValueError(f"the start {start} lies outside the passable cells: Φ(start) > V_max?")
    gap = np.maximum(np.abs(centres - np.asarray(goal, float)) - 0.5 * cell, 0.0)
    hits = (np.vecdot(gap, gap) <= radius**2).reshape(shape)
    return bool(np.any(labels[hits] == labels[i, j]))


def pass_level(phi: RobotPotential, start, goal, radius: float, box, cell: float, iters=60):
    """A lower bound of the lowest pass between ``start`` and the success disc: the largest
    level at which the grid's passable cells (bound of Φ ≤ level) still do not join them,
    by bisection of its logarithm (``iters`` halvings).  Every continuous path from the
    start into the disc climbs to at least this Φ (its cells' bounds lie below its highest
    Φ); ``V_max`` below it makes the episode impossible."""
    centres, shape, low = _grid(np.asarray(box, float), cell)
    bound, blocked = phi.cell_bound(centres, np.full(2, 0.5 * cell))
    bound = np.where(blocked, np.inf, bound).reshape(shape)
    i, j = np.floor((np.asarray(start, float) - low) / cell).astype(int)
    gap = np.maximum(np.abs(centres - np.asarray(goal, float)) - 0.5 * cell, 0.0)
    hits = (np.vecdot(gap, gap) <= radius**2).reshape(shape)
    finite = bound[np.isfinite(bound)]
    lo, hi = max(float(bound[i, j]), 1e-12), float(finite.max())
    for _ in range(iters):
        mid = np.sqrt(lo * hi)
        labels, _ = ndimage.label(bound <= mid, structure=np.ones((3, 3), dtype=int))
        joined = labels[i, j] > 0 and np.any(labels[hits] == labels[i, j])
        lo, hi = (lo, mid) if joined else (mid, hi)
    return lo


def reachable(
    phi: RobotPotential,
    v_max: float,
    start,
    goal,
    radius: float,
    box,
    cells=CELLS,
    open_box=False,
) -> tuple[bool, float]:
    """``reachable_at`` refined over ``cells`` (coarse to fine; sizes that would need more than
    ``MAX_CELLS`` cells are skipped, the coarsest always run): ``(possible, cell)``, the
    verdict and the cell size (m) that gave it.  "Impossible" stops the refinement (it is
    final at any size)."""
    area = (box[1] - box[0]) * (box[3] - box[2])
    sizes = [c for c in cells if area / c**2 <= MAX_CELLS] or [max(cells)]
    for cell in sizes:
        if not reachable_at(phi, v_max, start, goal, radius, box, cell, open_box):
            return False, cell
    return True, sizes[-1]


def cluttered_potential(task, index: int) -> tuple[RobotPotential, np.ndarray]:
    """The root potential of instance ``index`` of a ``ClutteredGoalReaching2D`` task (its
    goal, obstacles and walls) and the box that holds the arena."""
    p = task.params
    layout = task.obstacles[index]
    a = p.arena
    walls = (np.array([-a, -a]), np.array([a, a]), p.wall_scale, p.wall)
    phi = RobotPotential(
        task.goal[index, 0].copy(),
        p.attractor,
        layout[:, :2].copy(),
        layout[:, 2].copy(),
        p.obstacle,
        walls,
    )
    return phi, np.array([-a, a, -a, a])


def robot_potential(task, index: int, robot: int) -> RobotPotential:
    """Robot ``robot``'s relaxed potential in instance ``index`` of a ``MultiRobotGoalReaching``
    task: its goal attractor and the static obstacles (the other terms dropped, each ≥ 0)."""
    p = task.params
    if p.walls is not None:
        raise ValueError("the per-robot relaxation covers teams without walls")
    return RobotPotential(
        task.goal[index, robot].copy(),
        p.attractor,
        p.obstacle_centers,
        p.obstacle_distances,
        p.obstacle,
    )
