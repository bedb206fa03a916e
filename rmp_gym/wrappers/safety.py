"""The safe-RL cost for third-party code: episode costs beside Gymnasium's episode statistics,
and the Safety-Gymnasium step form (docs/safe-rl.md).

Every rmp_gym env reports the per-step safe-RL cost in ``info`` (``"cost"`` and its parts
``"cost_collision"``, ``"cost_near_miss"``, ``"cost_lyapunov"``, 0/1 each; docs/design.md
§3.4).  These wrappers only read those keys:

- ``RecordEpisodeCost`` (a single env) and ``VectorRecordEpisodeCost`` (a vector env) are
  Gymnasium's ``RecordEpisodeStatistics`` (``info["episode"]`` with ``"r"``, ``"l"``,
  ``"t"`` at an episode's end) plus, in the same dict, ``EPISODE_COST_KEYS``: ``"c"`` the
  episode's summed cost, ``"collisions"``, ``"near_misses"`` and ``"v_rises"`` the steps that
  cost by each part (``c`` is their sum).  The vector form is Gymnasium's: arrays over the
  sub-envs with ``info["_episode"]`` the mask of those that finished, in every autoreset mode.
- ``SafetyGymnasiumStep`` and ``VectorSafetyGymnasiumStep``: ``step`` returns
  ``obs, reward, cost, terminated, truncated, info`` (Safety-Gymnasium's order), the cost
  being ``info["cost"]`` (under ``SAME_STEP`` autoreset a finished sub-env's cost is its last
  step's, from ``info["final_info"]``).

The PettingZoo form is ``rmp_gym.marl.wrappers.ParallelRecordEpisodeCost``.
"""

from __future__ import annotations

from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorWrapper
from gymnasium.wrappers import RecordEpisodeStatistics
from gymnasium.wrappers.vector import RecordEpisodeStatistics as VectorRecordEpisodeStatistics

#: The episode statistics added to ``info["episode"]`` and the per-step ``info`` key each sums.
EPISODE_COST_KEYS = {
    "c": "cost",
    "collisions": "cost_collision",
    "near_misses": "cost_near_miss",
    "v_rises": "cost_lyapunov",
}


def step_costs(info: dict) -> dict[str, np.ndarray | float]:
    """The step's cost and its parts from an env's ``info`` (scalars, or arrays over the
    sub-envs), keyed by ``EPISODE_COST_KEYS``; ``KeyError`` naming the keys if absent."""
    missing = [key for key in EPISODE_COST_KEYS.values() if key not in info]
    if missing:
        raise KeyError(
            f"info has no {missing}: the safe-RL cost wrappers read the per-step cost that "
            "every rmp_gym environment reports in info"
        )
    return {name: info[key] for name, key in EPISODE_COST_KEYS.items()}


def vector_step_costs(info: dict, done: np.ndarray, mode: AutoresetMode) -> dict:
    """``step_costs`` of a vector env's step, float arrays ``(num_envs,)``: under
    ``SAME_STEP`` a finished sub-env's values are its last step's (``info["final_info"]``),
    not those of the episode it was reset into."""
    costs = {name: np.array(value, dtype=float) for name, value in step_costs(info).items()}
    if mode == AutoresetMode.SAME_STEP and done.any():
        final = step_costs(info["final_info"])
        for name, value in costs.items():
            value[done] = np.asarray(final[name], dtype=float)[done]
    return costs


class RecordEpisodeCost(RecordEpisodeStatistics):
    """Gymnasium's ``RecordEpisodeStatistics`` plus the episode's safe-RL cost.

    At the end of an episode ``info[stats_key]`` holds ``"r"``, ``"l"``, ``"t"`` (return,
    length, seconds) and ``"c"`` (summed ``info["cost"]``, float), ``"collisions"``,
    ``"near_misses"``, ``"v_rises"`` (steps that cost by each part, int); the last
    ``buffer_length`` episode costs are in ``cost_queue``.
    """

    def __init__(self, env: gym.Env, buffer_length: int = 100, stats_key: str = "episode"):
        super().__init__(env, buffer_length=buffer_length, stats_key=stats_key)
        self.cost_stats_key = stats_key
        self.cost_queue: deque[float] = deque(maxlen=buffer_length)
        self.episode_costs = dict.fromkeys(EPISODE_COST_KEYS, 0.0)

    def reset(self, *, seed=None, options=None):
        out = super().reset(seed=seed, options=options)
        self.episode_costs = dict.fromkeys(EPISODE_COST_KEYS, 0.0)
        return out

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        for name, value in step_costs(info).items():
            self.episode_costs[name] += float(value)
        if terminated or truncated:
            stats = info[self.cost_stats_key]
            for name, total in self.episode_costs.items():
                stats[name] = total if name == "c" else int(round(total))
            self.cost_queue.append(self.episode_costs["c"])
            self.episode_costs = dict.fromkeys(EPISODE_COST_KEYS, 0.0)
        return obs, reward, terminated, truncated, info


class VectorRecordEpisodeCost(VectorRecordEpisodeStatistics):
    """Gymnasium's vector ``RecordEpisodeStatistics`` plus the episodes' safe-RL cost.

    When sub-envs finish, ``info[stats_key]`` holds ``"r"``, ``"l"``, ``"t"`` and
    ``"c"`` (float), ``"collisions"``, ``"near_misses"``, ``"v_rises"`` (int), arrays
    ``(num_envs,)`` that are 0 where ``info["_" + stats_key]`` is false.  Every autoreset
    mode: under ``NEXT_STEP`` the resetting step counts for no episode; under ``DISABLED``
    ``reset(options={"reset_mask": mask})`` starts the masked sub-envs' sums anew.
    """

    def __init__(self, env, buffer_length: int = 100, stats_key: str = "episode"):
        super().__init__(env, buffer_length=buffer_length, stats_key=stats_key)
        self.cost_stats_key = stats_key
        self.mode = self.env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        self.cost_queue: deque[float] = deque(maxlen=buffer_length)
        self.episode_costs = self._zeros()

    def _zeros(self) -> dict[str, np.ndarray]:
        return {name: np.zeros(self.num_envs) for name in EPISODE_COST_KEYS}

    def reset(self, seed=None, options=None):
        mask = None if options is None else options.get("reset_mask")
        out = super().reset(seed=seed, options=options)
        if mask is None:
            self.episode_costs = self._zeros()
        else:
            for total in self.episode_costs.values():
                total[np.asarray(mask)] = 0.0
        return out

    def step(self, actions):
        counted = ~self.prev_dones  # NEXT_STEP: a sub-env that finished resets now
        if self.mode == AutoresetMode.SAME_STEP:
            counted = np.ones(self.num_envs, dtype=bool)
        obs, reward, terminated, truncated, info = super().step(actions)
        done = np.asarray(terminated) | np.asarray(truncated)
        costs = vector_step_costs(info, done, self.mode)
        for name, total in self.episode_costs.items():
            total[~counted] = 0.0
            total[counted] += costs[name][counted]
        if done.any():
            stats = info[self.cost_stats_key]
            for name, total in self.episode_costs.items():
                value = np.where(done, total, 0.0)
                stats[name] = value if name == "c" else np.rint(value).astype(int)
            self.cost_queue.extend(self.episode_costs["c"][done])
            if self.mode == AutoresetMode.SAME_STEP:
                for total in self.episode_costs.values():
                    total[done] = 0.0
        return obs, reward, terminated, truncated, info


class SafetyGymnasiumStep(gym.Wrapper):
    """``step`` returns ``obs, reward, cost, terminated, truncated, info`` (the
    Safety-Gymnasium convention), ``cost = info["cost"]`` (float); ``reset`` is unchanged."""

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, float(step_costs(info)["c"]), terminated, truncated, info


class VectorSafetyGymnasiumStep(VectorWrapper):
    """``step`` returns ``obs, rewards, costs, terminations, truncations, info``, ``costs``
    the step's ``info["cost"]`` per sub-env, float64 ``(num_envs,)`` (under ``SAME_STEP``
    a finished sub-env's is its last step's); ``reset`` is unchanged."""

    def step(self, actions):
        obs, reward, terminated, truncated, info = self.env.step(actions)
        done = np.asarray(terminated) | np.asarray(truncated)
        mode = self.env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        cost = vector_step_costs(info, done, mode)["c"]
        return obs, reward, cost, terminated, truncated, info
