"""Bridges to other libraries. ``rmp_gym.wrappers.sb3`` imports Stable-Baselines3 (only when
it is imported itself); ``rmp_gym.wrappers.safety`` holds the safe-RL cost wrappers
(docs/safe-rl.md), exported here and imported on first use."""

from __future__ import annotations

_SAFETY = (
    "RecordEpisodeCost",
    "VectorRecordEpisodeCost",
    "SafetyGymnasiumStep",
    "VectorSafetyGymnasiumStep",
    "EPISODE_COST_KEYS",
)
__all__ = list(_SAFETY)


def __getattr__(name: str):
    if name in _SAFETY:
        from . import safety

        return getattr(safety, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
