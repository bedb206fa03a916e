"""Closed-loop simulation of an RMP-tree with Lyapunov step control."""

from .certificate import LYAPUNOV_TOL, lyapunov_budget, lyapunov_rose
from .integrator import Simulator, StepResult

__all__ = ["LYAPUNOV_TOL", "Simulator", "StepResult", "lyapunov_budget", "lyapunov_rose"]
