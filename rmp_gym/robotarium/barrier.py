"""The testbed's own safety filter: the unicycle barrier certificate, as the testbed computes it.

In the Robotarium's style (docs/testbed.md): unicycle commands are mapped to the
velocities ``u_i`` of look-ahead points at the projection distance ``d``, and the closest
velocities in the least-squares sense are found subject to

- one row per pair: ``−2 (p_i − p_j)ᵀ(u_i − u_j) ≤ γ h_ij³``,
  ``h_ij = ‖p_i − p_j‖² − R²`` with ``R = safety_radius + 2d`` and γ the barrier gain;
- with an arena, four rows per robot, one per wall: e.g. ``u_y ≤ 0.4 γ (y_max − R/2 − p_y)³``;
- eight rows per robot, an octagon inscribed in the speed limit:
  ``(cos kπ/4, sin kπ/4)ᵀ u ≤ limit · cos(π/8)``;

then mapped back to unicycle commands.  The testbed solves this QP at every call, even where
the command already satisfies every row, with cvxopt's interior-point QP at loose tolerances
(relative and feasibility tolerance 1e-2, at most 50 iterations), and takes the answer only
where cvxopt reports it optimal; otherwise the whole team is commanded to stop.  The
``"testbed"`` solver does exactly this (cvxopt: the ``robotarium`` extra); ``"numpy"`` solves
the same QP by accelerated projected gradient on its dual to the same feasibility tolerance
(numpy alone: the stand-in's start-up drive); the backends of ``rmp_gym.qp`` solve it exactly.
``simulator_barrier`` returns the installed simulator's own function where it has one.
It certifies the barrier rows of the next instant, not the tree's V.
"""

from __future__ import annotations

import numpy as np

from ..qp import QP_SOLVERS, solve_qp
from ..qp_clf import QpLayer
from ..tasks.base import all_pairs
from .kinematics import look_ahead_point, si_to_uni, uni_to_si

#: Unit normals of the octagon's eight rows, ``(8, 2)``.
_OCTAGON = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=1)
#: The testbed's cvxopt options (its barrier module sets them for every QP it solves).
TESTBED_QP_OPTIONS = {"show_progress": False, "reltol": 1e-2, "feastol": 1e-2, "maxiters": 50}
#: The solvers of the certificate: the testbed's, the numpy one, and ``rmp_gym.qp``'s.
BARRIER_SOLVERS = ("testbed", "numpy", *QP_SOLVERS)


def testbed_qp(u_nom: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``argmin ‖u − u_nom‖²`` s.t. ``A u ≤ b`` as the testbed solves it (cvxopt, its
    options, only an ``"optimal"`` status counts); ``None`` where it does not."""
    try:
        from cvxopt import matrix, solvers, sparse
    except ImportError as err:  # the robotarium extra
        raise ImportError(
            "the testbed's barrier certificate needs cvxopt (pip install 'rmp_gym[robotarium]')"
        ) from err
    n = len(u_nom)
    P = sparse(matrix(2.0 * np.eye(n)))
    try:
        sol = solvers.qp(
            P, matrix(-2.0 * u_nom), matrix(A), matrix(b), options=dict(TESTBED_QP_OPTIONS)
        )
    except (ValueError, ArithmeticError):
        return None
    if sol["status"] != "optimal":
        return None
    return np.asarray(sol["x"], dtype=float).reshape(-1)


def dual_qp(
    u_nom: np.ndarray, A: np.ndarray, b: np.ndarray, tol: float = 1e-2, iterations: int = 5000
) -> np.ndarray | None:
    """``argmin ‖u − u_nom‖²`` s.t. ``A u ≤ b`` by accelerated projected gradient on the
    dual (numpy only): ``u = u_nom − Aᵀλ``, ``λ ≥ 0``; stops once no row is violated by
    more than ``tol`` and the duality gap ``λᵀ(b − A u)`` is below ``tol²``; ``None`` where
    it does not within ``iterations`` (an infeasible QP never does)."""
    Q, c = A @ A.T, A @ u_nom - b
    rate = 1.0 / max(np.linalg.eigvalsh(Q)[-1], 1e-300)
    lam = y = np.zeros(len(b))
    t = 1.0
    for _ in range(iterations):
        u = u_nom - A.T @ lam
        slack = b - A @ u
        if slack.min() >= -tol and lam @ slack <= tol * tol:  # feasible, and optimal
            return u
        new = np.maximum(y - rate * (Q @ y - c), 0.0)
        t_new = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        y = new + ((t - 1.0) / t_new) * (new - lam)
        lam, t = new, t_new
    return None


class UniBarrierCertificate(QpLayer):
    """The unicycle barrier certificate (with boundary), for batches of teams.

    safety_radius (m), barrier_gain (γ), projection_distance (d, m), magnitude_limit (m/s):
    the testbed's defaults 0.12, 150, 0.03, 0.2; arena: ``(x_min, x_max, y_min, y_max)``
    (m), or ``None`` for the plain certificate without wall rows; solver: one of
    ``BARRIER_SOLVERS`` (default ``"testbed"``).  Call it on poses ``(B, N, 3)`` and
    commands ``(B, N, 2)`` (the profile's ``command_filter``), or Robotarium-style with
    ``robotarium(dxu (2, N), x (3, N))``.  A QP layer that filters commands, not a tree:
    of ``QpLayer`` it uses the record of failed QPs (``pop_infeasible``).
    """

    def __init__(
        self,
        safety_radius: float = 0.12,
        barrier_gain: float = 150.0,
        projection_distance: float = 0.03,
        magnitude_limit: float = 0.2,
        arena: tuple | None = (-1.6, 1.6, -1.0, 1.0),
        solver: str = "testbed",
    ):
        if solver not in BARRIER_SOLVERS:
            raise ValueError(f"unknown barrier solver {solver!r}; choose one of {BARRIER_SOLVERS}")
        self.radius = float(safety_radius) + 2.0 * float(projection_distance)
        self.gain, self.d = float(barrier_gain), float(projection_distance)
        self.limit = float(magnitude_limit)
        self.arena = None if arena is None else tuple(float(a) for a in arena)
        self.solver = solver

    def constraints(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``A (C, 2N)`` and bounds ``b (C,)`` of ``A u ≤ b`` at look-ahead points
        ``(N, 2)``: pairs, then walls (with an arena), then the octagons."""
        N = len(points)
        pairs = all_pairs(N)
        diff = points[pairs[:, 0]] - points[pairs[:, 1]]
        h = np.einsum("pi,pi->p", diff, diff) - self.radius**2
        P = len(pairs)
        walls = [] if self.arena is None else self._walls(points)
        A = np.zeros((P + (len(walls) + 8) * N, N, 2))
        A[np.arange(P), pairs[:, 0]] = -2.0 * diff
        A[np.arange(P), pairs[:, 1]] = 2.0 * diff
        b = [self.gain * h**3]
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

    def _walls(self, points: np.ndarray) -> list:
        """``(normal, gap (N,))`` of the four wall rows, +y, −y, +x, −x."""
        x0, x1, y0, y1 = self.arena
        half, x, y = self.radius / 2, points[:, 0], points[:, 1]
        return [
            ((0.0, 1.0), y1 - half - y),
            ((0.0, -1.0), y - y0 - half),
            ((1.0, 0.0), x1 - half - x),
            ((-1.0, 0.0), x - x0 - half),
        ]

    def solve(self, u_nom: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """The QP's solution ``(2N,)`` with this certificate's solver, ``None`` if it failed."""
        if self.solver == "testbed":
            return testbed_qp(u_nom, A, b)
        if self.solver == "numpy":
            return dual_qp(u_nom, A, b)
        return solve_qp(np.eye(len(u_nom)), -u_nom, A, b, self.solver)

    def filter_team(self, poses: np.ndarray, vw: np.ndarray) -> tuple[np.ndarray, bool]:
        """One team: safe commands ``(N, 2)`` for poses ``(N, 3)`` and commands ``(N, 2)``,
        and whether the QP failed (then every command is zero)."""
        if len(poses) < 2:
            return vw.copy(), False
        theta = poses[:, 2]
        u_nom = uni_to_si(vw, theta, self.d).reshape(-1)
        A, b = self.constraints(look_ahead_point(poses, self.d))
        u = self.solve(u_nom, A, b)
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


class SimulatorBarrier(QpLayer):
    """The installed simulator's own certificate with boundary (``rps``, version 2's
    ``create_uni_barrier_certificate_with_boundary``), as a batched command filter; a QP
    that failed shows as an all-zero answer to a non-zero command."""

    def __init__(self, function, arena):
        self.function, self.arena = function, arena

    def __call__(self, poses: np.ndarray, vw: np.ndarray) -> np.ndarray:
        out = np.empty_like(vw)
        failed = np.zeros(len(vw), dtype=bool)
        for i in range(len(vw)):
            out[i] = np.asarray(self.function(vw[i].T.copy(), poses[i].T.copy()), float).T
            failed[i] = not out[i].any() and vw[i].any()
        self.record_infeasible(failed)
        return out


def simulator_barrier(arena=(-1.6, 1.6, -1.0, 1.0)) -> SimulatorBarrier | None:
    """The installed simulator's certificate with boundary at its defaults, or ``None``
    where no simulator with one is importable (version 1's differs: no octagon, gain 100,
    d = 0.05 m, and it is not used)."""
    try:
        from rps.utilities.barrier_certificates import (
            create_uni_barrier_certificate_with_boundary as create,
        )
    except ImportError:
        return None
    return SimulatorBarrier(create(boundary_points=np.asarray(arena, dtype=float)), arena)


def attach_uni_barrier(core, solver: str = "testbed", **options):
    """Filter every command of an env core under the Robotarium profile through the
    testbed's barrier certificate: the installed simulator's own function where it has one
    (and ``solver`` is ``"testbed"`` with no ``options``), else ``UniBarrierCertificate``
    (``options``: its gains).  Returns the filter (its ``pop_infeasible`` counts the QPs
    that failed)."""
    if core.dynamics is None:
        raise ValueError("the barrier certificate needs an env made with dynamics='robotarium'")
    arena = core.dynamics.params.arena
    barrier = simulator_barrier(arena) if solver == "testbed" and not options else None
    if barrier is None:
        barrier = UniBarrierCertificate(arena=arena, solver=solver, **options)
    core.dynamics.command_filter = barrier
    return barrier
