"""The CBF-QP safety filter: the usual safety layer over an unprojected policy.

Every barrier leaf of a tree (each ``CollisionAvoidance`` block: obstacles, walls, robot
pairs) measures a normalised distance ``h = s ≥ 0`` (0 at contact).  Its second-order
control barrier function condition (an exponential CBF with a double pole at ``−p``),

    ḧ + 2p ḣ + p² h ≥ 0,   ḧ = J u + J̇ q̇,   ḣ = J q̇,

is linear in the root acceleration ``u``.  The filter applies the closest acceleration to the
policy's ``a_nom`` (the tree resolved without projection) that satisfies every row:

    min ½‖u − a_nom‖²   s.t.   −J_k u ≤ J̇_k q̇ + 2p ṡ_k + p² s_k   for every barrier block k.

Where ``a_nom`` already satisfies every row it is returned unchanged (minimally invasive).
Braking hard satisfies the rows only approximately, so the QP can be infeasible near
contact; the filter then applies ``a_nom`` and reports the instance, as the QP-CLF
baseline does.  It certifies nothing about V: it keeps the barriers, not the Lyapunov
function.
"""

from __future__ import annotations

import numpy as np

from .qp import check_solver, solve_qp
from .qp_clf import QpEval, QpLayer, leaf_jacobians, lyapunov_rows
from .rmp import ClfLeaf, CollisionAvoidance, RMPTree

#: Pole ``p`` of the barrier condition (1/s): the filter starts braking about ``1/p`` seconds
#: of approach before contact.
CBF_POLE = 2.0


class CbfFilterTree(QpLayer):
    """Drop-in for an ``RMPTree`` in the ``Simulator`` whose acceleration is CBF-filtered.

    tree: the task's tree built with ``projection=False``; pole: ``p`` (1/s); solver: the QP
    backend (``rmp_gym.qp.QP_SOLVERS``).
    """

    def __init__(self, tree: RMPTree, pole: float = CBF_POLE, solver: str = "daqp"):
        if any(isinstance(leaf, ClfLeaf) and leaf.projection for leaf in tree.leaves.values()):
            raise ValueError("CbfFilterTree needs a tree built with projection=False")
        if not pole > 0:
            raise ValueError(f"pole must be positive, got {pole!r}")
        self.barriers = [
            n for n, leaf in tree.leaves.items() if isinstance(leaf, CollisionAvoidance)
        ]
        if not self.barriers:
            raise ValueError("the tree has no barrier (CollisionAvoidance) leaf to filter for")
        self.tree, self.pole, self.solver = tree, float(pole), check_solver(solver)
        self.dim = tree.dim

    def take(self, index) -> CbfFilterTree:
        return CbfFilterTree(self.tree.take(index), self.pole, self.solver)

    def constraints(self, q, qd):
        """Rows ``G (B, C, n)`` and bounds ``h (B, C)`` of ``G u ≤ h``, one per barrier block."""
        jac = leaf_jacobians(self.tree, q, qd)
        states = self.tree.leaf_states(q, qd, strict=False)
        p, rows, bounds = self.pole, [], []
        for name in self.barriers:
            (J, jd), (z, zd) = jac[name], states[name]
            rows.append(-J)
            bounds.append(jd + 2.0 * p * zd[..., 0] + p * p * z[..., 0])
        return np.concatenate(rows, axis=1), np.concatenate(bounds, axis=1)

    def evaluate(self, q, qd, t=0.0, actions=None, strict: bool = True) -> QpEval:
        ev = self.tree.evaluate(q, qd, t, actions, strict)
        G, h = self.constraints(q, qd)
        u = ev.a.copy()
        infeasible = np.zeros(len(u), dtype=bool)
        n = u.shape[1]
        for i in np.flatnonzero(np.isfinite(G).all(axis=(1, 2)) & np.isfinite(ev.a).all(axis=1)):
            if np.all(G[i] @ ev.a[i] <= h[i]):
                continue  # already safe: the nominal, untouched
            scale = 1.0 / np.maximum(np.linalg.norm(G[i], axis=1), 1e-12)
            sol = solve_qp(np.eye(n), -ev.a[i], G[i] * scale[:, None], h[i] * scale, self.solver)
            if sol is None:
                infeasible[i] = True
            else:
                u[i] = sol
        self.record_infeasible(infeasible)
        A, _, alpha, c = lyapunov_rows(self.tree, ev, q, qd)  # V̇ along the applied u
        vdot = np.einsum("bcn,bn->b", A, u) + c.sum(axis=1)
        return QpEval(u, ev.f, ev.M, ev.leaves, vdot, -alpha.sum(axis=1), infeasible)


def attach_cbf_filter(task, pole: float = CBF_POLE, solver: str = "daqp") -> CbfFilterTree:
    """Make ``task`` (built with ``projection=False``) run its policy through the CBF filter.
    Like the QP-CLF baselines it runs plain RK4 at the control period (no step control)."""
    cbf = CbfFilterTree(task.tree, pole, solver)
    task.use_controller(cbf, max_depth=0, chunk=task.batch, lyapunov_control=False)
    return cbf
