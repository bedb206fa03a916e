"""The testbed's own safety filter: the unicycle barrier certificate with arena boundary.

In the Robotarium's style (docs/theory.md §3.4): unicycle commands are mapped to the
velocities ``u_i`` of look-ahead points at the projection distance ``d``, and the closest
velocities in the least-squares sense are found subject to

- one row per pair: ``−2 (p_i − p_j)ᵀ(u_i − u_j) ≤ γ h_ij³``,
  ``h_ij = ‖p_i − p_j‖² − R²`` with ``R = safety_radius + 2d`` and γ the barrier gain;
- four rows per robot, one per wall: e.g. ``u_y ≤ 0.4 γ (y_max − R/2 − p_y)³``;
- eight rows per robot, an octagon inscribed in the speed limit:
  ``(cos kπ/4, sin kπ/4)ᵀ u ≤ limit · cos(π/8)``;

then mapped back to unicycle commands.  Where the QP has no solution the whole team is
commanded to stop, as the testbed's filter does.  The QP goes through
``rmp_gym.qp.solve_qp`` (qpsolvers, imported only when a QP is solved).  It certifies the
barrier rows of the next instant, not the tree's V.
"""

from __future__ import annotations

import numpy as np

from ..qp import check_solver, solve_qp
from ..qp_clf import QpLayer
from ..tasks.base import all_pairs
from .kinematics import look_ahead_point, si_to_uni, uni_to_si

#: Unit normals of the octagon's eight rows, ``(8, 2)``.
_OCTAGON = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)


class UniBarrierCertificate(QpLayer):
    """The unicycle barrier certificate with boundary, for batches of teams.

    safety_radius (m), barrier_gain (γ), projection_distance (d, m), magnitude_limit (m/s):
    the testbed's defaults 0.12, 150, 0.03, 0.2; arena: ``(x_min, x_max, y_min, y_max)``
    (m); solver: the QP backend (``rmp_gym.qp.QP_SOLVERS``).  Call it on poses ``(B, N, 3)``
    and commands ``(B, N, 2)`` (the profile's ``command_filter``), or Robotarium-style with
    ``robotarium(dxu (2, N), x (3, N))``.  A QP layer that filters commands, not a tree:
    of ``QpLayer`` it uses the record of failed QPs (``pop_infeasible``).
    """

    def __init__(
        self,
        safety_radius: float = 0.12,
        barrier_gain: float = 150.0,
        projection_distance: float = 0.03,
        magnitude_limit: float = 0.2,
        arena: tuple = (-1.6, 1.6, -1.0, 1.0),
        solver: str = "daqp",
    ):
        self.radius = float(safety_radius) + 2.0 * float(projection_distance)
        self.gain, self.d = float(barrier_gain), float(projection_distance)
        self.limit, self.arena = float(magnitude_limit), tuple(float(a) for a in arena)
        self.solver = check_solver(solver)

    def constraints(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``A (C, 2N)`` and bounds ``b (C,)`` of ``A u ≤ b`` at look-ahead points
        ``(N, 2)``: pairs, then walls, then the octagons."""
        N = len(points)
        pairs = all_pairs(N)
        diff = points[pairs[:, 0]] - points[pairs[:, 1]]
        h = np.einsum("pi,pi->p", diff, diff) - self.radius**2
        P = len(pairs)
        A = np.zeros((P + 12 * N, N, 2))
        A[np.arange(P), pairs[:, 0]] = -2.0 * diff
        A[np.arange(P), pairs[:, 1]] = 2.0 * diff
        b = [self.gain * h**3]
        x0, x1, y0, y1 = self.arena
        half, x, y = self.radius / 2, points[:, 0], points[:, 1]
        walls = [
            ((0.0, 1.0), y1 - half - y),
            ((0.0, -1.0), y - y0 - half),
            ((1.0, 0.0), x1 - half - x),
            ((-1.0, 0.0), x - x0 - half),
        ]
        rows = P
        for normal, gap in walls:
            A[rows + np.arange(N), np.arange(N)] = normal
            b.append(0.4 * self.gain * gap**3)
            rows += N
        for normal in _OCTAGON:
            A[rows + np.arange(N), np.arange(N)] = normal
            b.append(np.full(N, self.limit * np.cos(np.pi / 8)))
            rows += N
        return A.reshape(len(A), 2 * N), np.concatenate(b)

    def filter_team(self, poses: np.ndarray, vw: np.ndarray) -> tuple[np.ndarray, bool]:
        """One team: safe commands ``(N, 2)`` for poses ``(N, 3)`` and commands ``(N, 2)``,
        and whether the QP failed (then every command is zero)."""
        if len(poses) < 2:
            return vw.copy(), False
        theta = poses[:, 2]
        u_nom = uni_to_si(vw, theta, self.d)
        A, b = self.constraints(look_ahead_point(poses, self.d))
        flat = u_nom.reshape(-1)
        if np.all(A @ flat <= b):
            return vw.copy(), False  # already safe: untouched
        u = solve_qp(np.eye(len(flat)), -flat, A, b, self.solver)
        if u is None:
            return np.zeros_like(vw), True
        return si_to_uni(u.reshape(-1, 2), theta, self.d), False

    def __call__(self, poses: np.ndarray, vw: np.ndarray) -> np.ndarray:
        """Safe commands ``(B, N, 2)`` for poses ``(B, N, 3)`` and commands ``(B, N, 2)``;
        the teams whose QP failed are remembered for ``pop_infeasible``."""
        out = np.empty_like(vw)
        failed = np.zeros(len(vw), dtype=bool)
        for i in range(len(vw)):
            out[i], failed[i] = self.filter_team(poses[i], vw[i])
        self.record_infeasible(failed)
        return out

    def robotarium(self, dxu: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The Robotarium's calling convention: commands ``(2, N)``, poses ``(3, N)``."""
        return self.filter_team(np.asarray(x, float).T, np.asarray(dxu, float).T)[0].T


def attach_uni_barrier(core, solver: str = "daqp", **options) -> UniBarrierCertificate:
    """Filter every command of an env core under the Robotarium profile through the
    barrier certificate (``options``: its gains); returns the certificate (its
    ``pop_infeasible`` counts the QPs that failed)."""
    if core.dynamics is None:
        raise ValueError("the barrier certificate needs an env made with dynamics='robotarium'")
    arena = core.dynamics.params.arena
    barrier = UniBarrierCertificate(arena=arena, solver=solver, **options)
    core.dynamics.command_filter = barrier
    return barrier
