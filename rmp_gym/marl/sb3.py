"""B teams × A agents as one native batch, presented to Stable-Baselines3 as a ``VecEnv`` of
B·A agent slots: one parameter-shared, decentralized policy acts for every agent.

The agents are those of the ParallelEnv (the robots with a goal leaf: all N robots of the
multi-robot tasks, the crowd included).  Slot ``b·A + a`` is agent a of team b; its
observation, reward and info are those of the ParallelEnv's a-th agent
(``rmp_gym.marl.agents``).  The B teams step as one batched simulation (no Python loop over
agents or teams); a team that terminates or truncates is reset in the same step, and each
of its A slots gets SB3's ``terminal_observation`` and ``TimeLimit.truncated``.  Seeding
follows the ParallelEnv's: a team batch of one reset with seed s is the ParallelEnv reset
with seed s, step for step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from ..envs.core import check_keywords, single_info
from ..sim.threads import check_threads
from .agents import (
    NUM_NEIGHBOURS,
    agent_infos,
    agent_observations,
    agent_rewards,
    observation_size,
    registered_core,
    view_sizes,
)


class _OneBatchVecEnv(VecEnv):
    """A VecEnv whose slots are one object (a native batch): attributes and methods are the
    object's, the same for every slot."""

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices: VecEnvIndices = None, **kwargs):
        result = getattr(self, method_name)(*args, **kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


class SharedPolicyVecEnv(_OneBatchVecEnv):
    """``num_teams`` teams of a team ``TaskCore`` as ``num_teams · A`` SB3 slots.

    core_class: the task's ``TaskCore``; max_episode_steps: the time limit; num_neighbours,
    num_obstacles: k and m of the observation (as the ParallelEnv's); seed: the seed of the
    first ``reset``; num_threads: the batch's threads (as the vector envs'); other keywords
    go to the core.
    """

    def __init__(
        self,
        core_class,
        num_teams: int,
        max_episode_steps: int,
        num_neighbours: int = NUM_NEIGHBOURS,
        num_obstacles: int | None = None,
        seed: int | None = None,
        num_threads: int | None = None,
        **kwargs,
    ):
        check_keywords(core_class, kwargs, type(self).__name__)
        if num_threads is not None:
            check_threads(num_threads)
        self.core = core_class(num_teams, max_episode_steps=max_episode_steps, **kwargs)
        self.core.task.set_num_threads(num_threads)
        self.k, self.m = view_sizes(self.core.task, num_neighbours, num_obstacles)
        self.teams, self.per_team = self.core.batch, len(self.core.task.goal_robots)
        box = spaces.Box(-np.inf, np.inf, (observation_size(self.k, self.m),), np.float32)
        self.render_mode = None
        super().__init__(self.teams * self.per_team, box, spaces.Box(-1.0, 1.0, (2,), np.float32))
        self._rng, _ = seeding.np_random(seed)
        self._actions = None

    @classmethod
    def registered(cls, env_id: str, num_teams: int, **kwargs) -> SharedPolicyVecEnv:
        """``num_teams`` teams of a registered id: its core, its registered keywords with
        ``kwargs`` on top, its time limit unless ``max_episode_steps`` is given."""
        core_class, steps, kwargs = registered_core(env_id, kwargs)
        return cls(core_class, num_teams, steps, **kwargs)

    def seed(self, seed: int | None = None):
        """Seed the next ``reset`` (one seed for the whole batch)."""
        self._rng, _ = seeding.np_random(seed)
        return [seed] * self.num_envs

    def reset(self):
        index = np.arange(self.teams)
        self.core.reset(self._rng, index, None)
        self.reset_infos = self._infos(self.core.reset_info(index), index)
        return self._observe()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        action = self.core.check_action(
            np.asarray(self._actions).reshape(self.teams, self.per_team, 2), self.teams
        )
        q_prev = self.core.q.copy()
        _, terminated, truncated, info = self.core.step(action)
        rewards = agent_rewards(self.core, q_prev, self.core.q, info["is_success"])
        infos = self._infos(info, np.arange(self.teams))
        obs = self._observe()
        done = terminated | truncated
        if done.any():
            index = np.flatnonzero(done)
            self.core.reset(self._rng, index, None)
            fresh = self._infos(self.core.reset_info(index), index)
            new_obs = self._observe()
            for b in index:
                for i in range(self.per_team):
                    slot = b * self.per_team + i
                    infos[slot]["terminal_observation"] = obs[slot].copy()
                    self.reset_infos[slot] = fresh[slot]
                    obs[slot] = new_obs[slot]
        slot_done = np.repeat(done, self.per_team)
        for slot, info_s in enumerate(infos):
            b = slot // self.per_team
            info_s["TimeLimit.truncated"] = bool(truncated[b] and not terminated[b])
        return obs, rewards.reshape(-1).astype(np.float32), slot_done, infos

    def _observe(self) -> np.ndarray:
        return agent_observations(self.core, self.k, m=self.m).reshape(self.num_envs, -1)

    def _infos(self, info: dict, index: np.ndarray) -> list[dict] | dict[int, dict]:
        """Per-slot info dicts of teams ``index`` (a list over every slot when all teams,
        else a dict slot → info)."""
        per_agent = agent_infos(self.core, info)
        out = {}
        for j, b in enumerate(index):
            team = single_info(per_agent, j)
            for i in range(self.per_team):
                out[b * self.per_team + i] = single_info(team, i)
        if len(index) == self.teams:
            return [out[s] for s in range(self.num_envs)]
        return out

    def close(self) -> None:
        pass


class MixedTeamsVecEnv(_OneBatchVecEnv):
    """Several ``SharedPolicyVecEnv`` (teams of different sizes, say) as one SB3 ``VecEnv``
    whose slots are theirs in order: one shared policy trains on every team size at once.

    The parts must share their observation and action spaces (the per-agent view has the
    same size at any N); each steps as its own native batch.  ``core`` is the first part's
    (its ``cost_margin``, its task's parameters).
    """

    def __init__(self, parts: list[SharedPolicyVecEnv]):
        if not parts:
            raise ValueError("MixedTeamsVecEnv needs at least one part")
        first = parts[0]
        for part in parts[1:]:
            if part.observation_space != first.observation_space:
                raise ValueError(
                    f"parts observe differently: {part.observation_space} and "
                    f"{first.observation_space}"
                )
        self.parts, self.core = list(parts), first.core
        self.k, self.m = first.k, first.m
        self._bounds = np.cumsum([0] + [p.num_envs for p in parts])
        self.render_mode = None
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)

    @classmethod
    def registered(
        cls, env_id: str, num_teams: int, team_sizes, seed: int | None = None, **kwargs
    ) -> MixedTeamsVecEnv:
        """``num_teams`` teams of each size in ``team_sizes`` of a registered id (part i is
        seeded with ``seed + i``); other keywords as ``SharedPolicyVecEnv.registered``."""
        return cls(
            [
                SharedPolicyVecEnv.registered(
                    env_id,
                    num_teams,
                    num_robots=int(n),
                    seed=None if seed is None else seed + i,
                    **kwargs,
                )
                for i, n in enumerate(team_sizes)
            ]
        )

    def seed(self, seed: int | None = None):
        """Seed the next ``reset`` of part i with ``seed + i``."""
        for i, part in enumerate(self.parts):
            part.seed(None if seed is None else seed + i)
        return [seed] * self.num_envs

    def reset(self):
        obs = np.concatenate([part.reset() for part in self.parts])
        self.reset_infos = [info for part in self.parts for info in part.reset_infos]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if len(actions) != self.num_envs:
            raise ValueError(f"expected {self.num_envs} actions, got {len(actions)}")
        for part, lo, hi in zip(self.parts, self._bounds[:-1], self._bounds[1:]):
            part.step_async(actions[lo:hi])

    def step_wait(self):
        results = [part.step_wait() for part in self.parts]
        self.reset_infos = [info for part in self.parts for info in part.reset_infos]
        obs, rewards, dones = (np.concatenate([r[i] for r in results]) for i in range(3))
        return obs, rewards, dones, [info for r in results for info in r[3]]

    def close(self) -> None:
        for part in self.parts:
            part.close()
