"""The environments' RL reward (goal progress, a time cost and a success bonus) and the
safe-RL cost of a step.

The control tasks (``rmp_gym.tasks``) know nothing of it; an env core (``TaskCore``) holds a
``RewardParams`` and may add task-specific terms (the formation's edge error) by overriding
``TaskCore.shaping``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RewardParams:
    """Per-step reward ``progress · (d_prev − d) − time_cost + success_bonus · success``.

    ``d``: the mean distance of the goal blocks to their goals (task units) before and after
    the step; the time cost is per step; the bonus is paid on the step that succeeds.
    """

    progress: float = 1.0
    time_cost: float = 0.01
    success_bonus: float = 5.0

    def __post_init__(self):
        for key in ("progress", "time_cost", "success_bonus"):
            if not np.isfinite(getattr(self, key)):
                raise ValueError(f"RewardParams.{key} must be finite, got {getattr(self, key)!r}")


@dataclass(frozen=True)
class FormationRewardParams(RewardParams):
    """The formation's reward: ``RewardParams`` less ``formation_cost · e`` per step, ``e``
    the largest edge-length error (m)."""

    progress: float = 10.0
    formation_cost: float = 10.0


def progress_and_time(params: RewardParams, d_prev: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``progress · (d_prev − d) − time_cost``, ``(B,)``."""
    return params.progress * (d_prev - d) - params.time_cost


#: The per-step safe-RL cost in ``info``: the cost and its three parts, which sum to it.
COST_KEYS = ("cost", "cost_collision", "cost_near_miss", "cost_lyapunov")


def safety_cost(v_rose: np.ndarray, min_clearance: np.ndarray, margin: float) -> dict:
    """The safe-RL cost of steps and its parts, float arrays ``(B,)`` of 0/1 under
    ``COST_KEYS`` (the env core reports them in ``info``; docs/design.md §3.4).

    ``cost_collision``: the step touched (``min_clearance ≤ 0``); ``cost_near_miss``: it
    came within ``margin`` of contact without touching (``0 < min_clearance < margin``, task
    units; each env core names its ``cost_margin``); ``cost_lyapunov``: V rose past its
    tolerance (``v_rose``: ``rmp_gym.sim.lyapunov_rose`` of the step).  ``cost`` is their sum,
    0, 1 or 2 per step: 1 for a step within the margin (contact included) plus 1 for a step
    where V rose, the ``EpCost`` of the evaluation.  It is informative before anything
    breaks, so that a Lagrangian method can learn from it.
    """
    clearance = np.asarray(min_clearance, dtype=float)
    parts = {
        "cost_collision": (clearance <= 0.0).astype(float),
        "cost_near_miss": ((clearance > 0.0) & (clearance < margin)).astype(float),
        "cost_lyapunov": np.asarray(v_rose, dtype=bool).astype(float),
    }
    return {"cost": sum(parts.values()), **parts}
