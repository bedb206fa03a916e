"""Closed-loop simulation of an RMP-tree with Lyapunov step control."""

from .integrator import LYAPUNOV_TOL, Simulator, StepResult

__all__ = ["LYAPUNOV_TOL", "Simulator", "StepResult"]
