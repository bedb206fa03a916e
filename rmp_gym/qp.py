"""One entry point for every quadratic program of the baselines, through ``qpsolvers``.

``solve_qp(P, q, G, h, solver)`` minimises ``½ xᵀPx + qᵀx`` subject to ``G x ≤ h`` with the
backend named by ``solver``: ``"daqp"`` (dual active set, the default), ``"clarabel"``
(interior point) or ``"osqp"`` (ADMM, run to tight tolerances).  It returns ``None`` where the
backend reports no solution (infeasible, or failed; an exception of the backend included).
docs/results.md compares the backends.
"""

from __future__ import annotations

import warnings

import numpy as np

QP_SOLVERS = ("daqp", "clarabel", "osqp")
#: Per-backend options: tolerances tight enough that the backends agree to about 1e-6.
_OPTIONS = {
    "daqp": {"primal_tol": 1e-10},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "osqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100_000, "polishing": True},
}


def check_solver(solver: str) -> str:
    """``solver`` if it names a backend of ``QP_SOLVERS``, else ``ValueError``."""
    if solver not in QP_SOLVERS:
        raise ValueError(f"unknown QP solver {solver!r}; choose one of {QP_SOLVERS}")
    return solver


def solve_qp(P, q, G, h, solver: str = "daqp") -> np.ndarray | None:
    """``argmin ½ xᵀPx + qᵀx`` s.t. ``G x ≤ h``; P (n, n), q (n,), G (C, n), h (C,)."""
    import qpsolvers

    check_solver(solver)
    with warnings.catch_warnings():  # infeasibility is reported by returning None
        warnings.simplefilter("ignore")
        try:
            x = qpsolvers.solve_qp(
                np.asarray(P, float),
                np.asarray(q, float),
                np.ascontiguousarray(G, float),
                np.asarray(h, float),
                solver=solver,
                **_OPTIONS[solver],
            )
        except Exception:  # noqa: BLE001  a backend that rejects the data (OSQP's setup
            return None  # raises on badly scaled rows near contact) failed on this QP
    return None if x is None or not np.isfinite(x).all() else np.asarray(x)
