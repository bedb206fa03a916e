"""Episode statistics with the safe-RL cost for the PettingZoo ParallelEnvs (docs/safe-rl.md).

``ParallelRecordEpisodeCost`` gives each agent what Gymnasium's ``RecordEpisodeStatistics``
gives a single env, with the cost of ``rmp_gym.wrappers.RecordEpisodeCost``: on the step an
agent terminates or truncates, ``infos[agent]["episode"]`` holds ``"r"`` (its return),
``"l"`` (steps), ``"t"`` (seconds) and ``"c"``, ``"collisions"``, ``"near_misses"``,
``"v_rises"`` (``rmp_gym.wrappers.safety.EPISODE_COST_KEYS``), summed from the agent's own
``infos`` (in the rmp_gym ParallelEnvs the cost is the team's, the same for every agent).
"""

from __future__ import annotations

import time

from pettingzoo.utils.wrappers import BaseParallelWrapper

from ..wrappers.safety import EPISODE_COST_KEYS, step_costs


class ParallelRecordEpisodeCost(BaseParallelWrapper):
    """Per-agent episode statistics with the episode's safe-RL cost (see the module);
    ``stats_key``: the key of the statistics in an agent's ``infos``."""

    def __init__(self, env, stats_key: str = "episode"):
        super().__init__(env)
        self.stats_key = stats_key
        self.episode_stats: dict[str, dict[str, float]] = {}
        self.episode_start_time = time.perf_counter()

    def reset(self, seed=None, options=None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self.episode_stats = {a: self._zeros() for a in self.env.agents}
        self.episode_start_time = time.perf_counter()
        return observations, infos

    @staticmethod
    def _zeros() -> dict[str, float]:
        return {"r": 0.0, "l": 0, **dict.fromkeys(EPISODE_COST_KEYS, 0.0)}

    def step(self, actions):
        observations, rewards, terminations, truncations, infos = self.env.step(actions)
        for agent, reward in rewards.items():
            stats = self.episode_stats.setdefault(agent, self._zeros())
            stats["r"] += float(reward)
            stats["l"] += 1
            for name, value in step_costs(infos[agent]).items():
                stats[name] += float(value)
            if terminations[agent] or truncations[agent]:
                if self.stats_key in infos[agent]:
                    raise ValueError(f"infos[{agent!r}] already has {self.stats_key!r}")
                episode = {"r": stats["r"], "l": stats["l"]}
                episode["t"] = round(time.perf_counter() - self.episode_start_time, 6)
                episode["c"] = stats["c"]
                for name in ("collisions", "near_misses", "v_rises"):
                    episode[name] = int(round(stats[name]))
                infos[agent][self.stats_key] = episode
                del self.episode_stats[agent]
        return observations, rewards, terminations, truncations, infos
