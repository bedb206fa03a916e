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


def safety_cost(v_rose: np.ndarray, min_clearance: np.ndarray, margin: float) -> np.ndarray:
    """The constrained-RL cost of steps, ``(B,)``: 1 if the clearance came within ``margin``
    of contact during the step (task units; contact itself included) plus 1 if V rose past
    its tolerance.

    Unlike ``info["cost"]`` (1 on a collision, which ends the episode), this cost is
    informative before anything breaks, so that a Lagrangian method can learn from it; it is
    the ``EpCost`` of the evaluation.  Each env core names its ``cost_margin``.
    """
    near = np.asarray(min_clearance, dtype=float) < margin
    return near.astype(float) + np.asarray(v_rose, dtype=bool)
