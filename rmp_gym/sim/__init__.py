"""Closed-loop simulation of an RMP-tree with Lyapunov step control."""

from .integrator import Simulator, StepResult

__all__ = ["Simulator", "StepResult"]
