"""Closed-loop simulation of an RMP-tree with Lyapunov step control, and the certificate's
rules and checks (``rmp_gym.sim.certificate``)."""

from .certificate import (
    BOUND_ATOL,
    BOUND_RTOL,
    LYAPUNOV_TOL,
    bound_tolerance,
    fd_lyapunov_rate,
    lyapunov_budget,
    lyapunov_rose,
    rate_excess,
    refine_rate_check,
    refined_excess,
)
from .integrator import Simulator, StepResult

__all__ = [
    "BOUND_ATOL",
    "BOUND_RTOL",
    "LYAPUNOV_TOL",
    "Simulator",
    "StepResult",
    "bound_tolerance",
    "fd_lyapunov_rate",
    "lyapunov_budget",
    "lyapunov_rose",
    "rate_excess",
    "refine_rate_check",
    "refined_excess",
]
