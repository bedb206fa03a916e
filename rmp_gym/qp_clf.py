"""QP-CLF baselines: every leaf's CLF constraint as a constraint on the root acceleration.

These are the controllers the paper compares RMPflow-CLF with.  For each leaf block k with
Lyapunov term ``V_k = ½ żᵀ G ż + Φ``, along any root acceleration ``u``

    V̇_k = ż_kᵀ (M_k (J_k u + J̇_k q̇) + ξ_k + ∇Φ_k),

and the CLF constraint ``V̇_k ≤ −α_k`` is linear in u (``α_k`` is the CLF leaf's rate, or
``żᵀBż`` for a GDS leaf).

* ``qp-clf`` (Morris et al.): ``min ½‖u − a_nom‖²`` under every constraint, hard.  Where the
  constraints conflict the QP is infeasible; the controller then applies ``a_nom`` (the
  unfiltered nominal resolved by RMPflow) and reports the instance in ``infeasible``.
* ``qp-clf-slack`` (Ames et al.): ``min ½‖u − a_nom‖² + ½ ρ Σ δ_k²`` under
  ``V̇_k ≤ −α_k + δ_k``: always feasible, with no guarantee on ``V``.

``a_nom`` is the root acceleration of the tree evaluated without projection.  QPs are solved
per instance through ``rmp_gym.qp`` (``solver``: DAQP by default, Clarabel or OSQP), rows
scaled to unit norm.

In exact arithmetic the hard QP is always feasible with this project's leaves: each row
reads ``ż_kᵀ M_k J_k u ≤ b_k`` with ``J_k q̇ = ż_k`` and ``M_k ≻ 0``, so braking hard
(``u = −k q̇``, k large) satisfies every row.  What goes wrong is that every leaf's own V must
decay, the obstacle's included, so robots may not approach a barrier and stall short of their
goals; and near contact the barrier rows are so ill-conditioned that DAQP fails, which is
reported as infeasible (the fallback then applies the unfiltered nominal, with no guarantee;
docs/results.md compares the backends on this).
The slack relaxation trades the constraints against the nominal and gives up the guarantee.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .qp import check_solver, solve_qp
from .rmp import ClfLeaf, Node, RMPTree, TreeEval

QP_CONTROLLERS = ("qp-clf", "qp-clf-slack")


@dataclass
class QpEval(TreeEval):
    """A ``TreeEval`` whose ``a`` is the QP's solution; ``infeasible (B,)`` marks instances
    where the hard QP had no solution (``qp-clf`` only)."""

    infeasible: np.ndarray = None


def leaf_jacobians(tree: RMPTree, q, qd) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each leaf's root Jacobian ``(B, m, n)`` and curvature ``J̇ q̇`` ``(B, m)``."""
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def walk(node: Node, x, xd, J, jd):
        for task_map, child in node.edges:
            Jm = task_map.jacobian(x)
            y, yd, _ = task_map.forward(x, xd)
            J_c = Jm @ J
            jd_c = np.einsum("bmn,bn->bm", Jm, jd) + task_map.jdot_xd(x, xd)
            if isinstance(child, Node):
                walk(child, y, yd, J_c, jd_c)
            else:
                out[child.name] = (J_c, jd_c)

    B, n = q.shape
    walk(tree.root, q, qd, np.broadcast_to(np.eye(n), (B, n, n)), np.zeros((B, n)))
    return out


def lyapunov_rows(tree: RMPTree, ev: TreeEval, q, qd):
    """Every leaf block's ``V̇_k = A_k u + c_k`` along a root acceleration ``u`` and its CLF
    rate: rows ``A (B, C, n)``, bounds ``b = −α − c (B, C)`` of ``V̇_k ≤ −α_k``, ``α (B, C)``
    and ``c (B, C)``; ``ev`` is the tree's evaluation at ``(q, q̇)``."""
    jac = leaf_jacobians(tree, q, qd)
    states = tree.leaf_states(q, qd, strict=False)
    rows, offsets, alphas = [], [], []
    for name, leaf in tree.leaves.items():
        e, (J, jd), (_, zd) = ev.leaves[name], jac[name], states[name]
        B, K, d = zd.shape
        g = e.geometry
        Mz = np.einsum("bkij,bkj->bki", g.M, zd)  # M_k ż_k
        rows.append(np.einsum("bki,bkin->bkn", Mz, J.reshape(B, K, d, -1)))
        offsets.append(
            np.einsum("bki,bki->bk", Mz, jd.reshape(B, K, d))
            + np.einsum("bki,bki->bk", zd, g.xi + g.grad_phi)
        )
        if isinstance(leaf, ClfLeaf):
            alphas.append(leaf.alpha(g, zd))
        else:
            alphas.append(np.einsum("bki,bki->bk", zd, g.damping))
    A, c, alpha = (np.concatenate(x, axis=1) for x in (rows, offsets, alphas))
    return A, -alpha - c, alpha, c


class QpLayer:
    """What a QP layer shared by the baselines has: the tree it wraps (``tree``, ``dim``), V
    of that tree, and the record of instances whose QP had no solution."""

    tree: RMPTree
    #: instances with an infeasible QP since the last ``pop_infeasible`` (replaced, never
    #: changed in place)
    infeasible_seen: np.ndarray = np.zeros(0, dtype=bool)

    def lyapunov(self, q, qd, per_leaf: bool = False):
        return self.tree.lyapunov(q, qd, per_leaf)

    def pop_infeasible(self) -> np.ndarray:
        """Which instances met an infeasible QP since the last call (any stage), then clear."""
        seen, self.infeasible_seen = self.infeasible_seen, np.zeros(0, dtype=bool)
        return seen

    def record_infeasible(self, infeasible: np.ndarray) -> None:
        """Add one evaluation's infeasible instances ``(B,)`` to the record."""
        seen = self.infeasible_seen
        self.infeasible_seen = (seen if len(seen) == len(infeasible) else False) | infeasible


class QpClfTree(QpLayer):
    """Drop-in for an ``RMPTree`` in the ``Simulator`` whose acceleration solves a QP-CLF.

    tree: the task's tree built with ``projection=False`` (so it resolves ``a_nom``);
    kind: ``"qp-clf"`` or ``"qp-clf-slack"``; slack_weight: ρ of the relaxation; solver: the
    QP backend (``rmp_gym.qp.QP_SOLVERS``).
    """

    def __init__(
        self, tree: RMPTree, kind: str = "qp-clf", slack_weight: float = 1e3, solver: str = "daqp"
    ):
        if kind not in QP_CONTROLLERS:
            raise ValueError(f"unknown QP controller {kind!r}; choose one of {QP_CONTROLLERS}")
        if any(isinstance(leaf, ClfLeaf) and leaf.projection for leaf in tree.leaves.values()):
            raise ValueError("QpClfTree needs a tree built with projection=False")
        self.tree, self.kind, self.slack_weight = tree, kind, float(slack_weight)
        self.solver = check_solver(solver)
        self.dim = tree.dim

    def take(self, index) -> QpClfTree:
        return QpClfTree(self.tree.take(index), self.kind, self.slack_weight, self.solver)

    def constraints(self, ev: TreeEval, q, qd):
        """Rows ``A (B, C, n)`` and bounds ``b (B, C)`` of ``V̇_k ≤ −α_k``, plus ``α (B, C)``
        and the offsets ``c (B, C)`` such that ``V̇_k = A_k u + c_k``."""
        return lyapunov_rows(self.tree, ev, q, qd)

    def evaluate(self, q, qd, t=0.0, actions=None, strict: bool = True) -> QpEval:
        ev = self.tree.evaluate(q, qd, t, actions, strict)
        A, b, alpha, c = self.constraints(ev, q, qd)
        u = ev.a.copy()
        infeasible = np.zeros(len(u), dtype=bool)
        finite = (
            np.isfinite(A).all(axis=(1, 2))
            & np.isfinite(b).all(axis=1)
            & np.isfinite(ev.a).all(axis=1)
        )
        for i in np.flatnonzero(finite):  # elsewhere the state is lost: a stays NaN
            sol = solve_clf_qp(ev.a[i], A[i], b[i], self.kind, self.slack_weight, self.solver)
            if sol is None:
                infeasible[i] = True
            else:
                u[i] = sol
        self.record_infeasible(infeasible)
        vdot = np.einsum("bcn,bn->b", A, u) + c.sum(axis=1)
        return QpEval(u, ev.f, ev.M, ev.leaves, vdot, -alpha.sum(axis=1), infeasible)


def solve_clf_qp(
    a_nom: np.ndarray,
    A: np.ndarray,
    b: np.ndarray,
    kind: str = "qp-clf",
    slack_weight: float = 1e3,
    solver: str = "daqp",
) -> np.ndarray | None:
    """``argmin ½‖u − a_nom‖²`` s.t. ``A u ≤ b`` (``"qp-clf"``; ``None`` if infeasible), or
    with slacks ``A u ≤ b + δ`` and cost ``½ ρ ‖δ‖²`` (``"qp-clf-slack"``).

    a_nom (n,), A (C, n), b (C,); rows are scaled to unit norm (the tolerance is a distance).
    """
    n, C = len(a_nom), len(b)
    scale = 1.0 / np.maximum(np.linalg.norm(A, axis=1), 1e-12)
    A, b = A * scale[:, None], b * scale
    if kind == "qp-clf":
        return solve_qp(np.eye(n), -a_nom, A, b, solver)
    H = np.diag(np.r_[np.ones(n), np.full(C, slack_weight)])
    x = solve_qp(H, np.r_[-a_nom, np.zeros(C)], np.hstack([A, -np.diag(scale)]), b, solver)
    return None if x is None else x[:n].copy()


def attach_qp_controller(
    task, kind: str, slack_weight: float = 1e3, solver: str = "daqp"
) -> QpClfTree:
    """Make ``task`` (built with ``projection=False``) run a QP-CLF controller instead of
    RMPflow-CLF.  Step control is off (``max_depth = 0``): a baseline whose V may rise would
    otherwise be halved to the depth limit on every such step; it runs plain RK4 at the
    control period, and its V increases are what the evaluation counts.  The whole batch is
    one chunk, so that the infeasibility record lives in this one ``QpClfTree``."""
    qp = QpClfTree(task.tree, kind, slack_weight, solver)
    task.use_controller(qp, max_depth=0, chunk=task.batch, lyapunov_control=False)
    return qp
