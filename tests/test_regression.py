"""Regression pin: fixed-seed trajectories of every original environment, recorded before
the registry refactor (issue 8), must be reproduced exactly by the current code.

This is a *regression pin* (values from this code, not an independent reference): it proves
that a refactor changed no behaviour.  Re-record only for an intended behaviour change:

    python tests/test_regression.py --record

The trajectories were recorded at commit 4e7a705, before the simulator recorded
``info["lyapunov_bound_integral"]`` (issue 15), and are unchanged by it; that key of the same
rollouts is pinned separately (regression pin: values from this code at commit be276e5).
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401  (registers the environments)

DATA = Path(__file__).parent / "data" / "regression_trajectories.npz"
BOUND_DATA = Path(__file__).parent / "data" / "regression_bound_integral.npz"
CASES = {
    "GoalReaching2D": ("rmp_gym/GoalReaching2D-v0", {"nominal": "spiral"}, 60),
    "MultiRobot": ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 4}, 40),
    "Formation": ("rmp_gym/FormationPreservation-v0", {"nominal": "sinusoidal"}, 40),
    "GoalReaching2DUnfiltered": ("rmp_gym/GoalReaching2D-v0", {"projection": False}, 40),
}
KEYS = ("obs", "reward", "lyapunov", "lyapunov_rate", "lyapunov_rate_bound", "min_clearance")
BOUND_KEYS = ("lyapunov_bound_integral",)


def rollout(env_id: str, kwargs: dict, steps: int, seed: int = 3) -> dict[str, np.ndarray]:
    """A seeded episode under seeded random actions: observations, rewards, certificate."""
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = {k: [] for k in KEYS + BOUND_KEYS}
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        out["obs"].append(obs)
        out["reward"].append(reward)
        for k in KEYS[2:] + BOUND_KEYS:
            out[k].append(info[k])
        if term or trunc:
            break
    env.close()
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}


@pytest.mark.parametrize("case", sorted(CASES))
def test_trajectories_unchanged(case):
    recorded, bounds = np.load(DATA), np.load(BOUND_DATA)
    now = rollout(*CASES[case])
    for key in KEYS + BOUND_KEYS:
        np.testing.assert_allclose(
            now[key],
            (bounds if key in BOUND_KEYS else recorded)[f"{case}/{key}"],
            rtol=1e-12,
            atol=1e-12,
            err_msg=f"{case}: {key} changed",
        )


if __name__ == "__main__" and "--record" in sys.argv:
    runs = {c: rollout(*args) for c, args in CASES.items()}
    for path, keys in ((DATA, KEYS), (BOUND_DATA, BOUND_KEYS)):
        arrays = {f"{c}/{k}": run[k] for c, run in runs.items() for k in keys}
        np.savez_compressed(path, **arrays)
        print(f"recorded {len(arrays)} arrays into {path}")
