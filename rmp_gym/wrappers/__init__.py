"""Bridges to other libraries. ``rmp_gym.wrappers.sb3`` imports Stable-Baselines3 (only when
it is imported itself)."""
