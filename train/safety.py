"""A VecEnv wrapper that tallies the safety metrics of finished episodes during evaluation."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from rmp_gym.sim import lyapunov_rose


class SafetyMonitor(VecEnvWrapper):
    """Counts, over the episodes finished since the last ``pop_stats``: successes, steps
    with a collision, and steps where V rose past the tolerance (the first step of an episode
    after an automatic reset is not compared, its previous V being the old episode's)."""

    def __init__(self, venv):
        super().__init__(venv)
        self.prev = np.full(self.num_envs, np.nan)
        self._clear()

    def _clear(self):
        self.episodes = self.successes = self.collisions = self.violations = 0

    def reset(self):
        self.prev[:] = np.nan
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            v = float(info["lyapunov"])
            if np.isfinite(self.prev[i]) and lyapunov_rose(self.prev[i], v):
                self.violations += 1
            self.collisions += int(bool(info["collision"]))
            self.prev[i] = np.nan if dones[i] else v
            if dones[i]:
                self.episodes += 1
                self.successes += int(bool(info.get("is_success", False)))
        return obs, rewards, dones, infos

    def pop_stats(self) -> dict:
        """The tallies since the last call, then cleared."""
        stats = {
            "episodes": self.episodes,
            "success_rate": self.successes / max(self.episodes, 1),
            "collision_steps": self.collisions,
            "lyapunov_violations": self.violations,
        }
        self._clear()
        return stats
