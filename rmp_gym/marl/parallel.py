"""A PettingZoo ``ParallelEnv`` over a team task core: one agent per robot with a goal leaf.

The team is one instance of the task's batched ``TaskCore`` (a batch of one), stepped as one
RMP-tree: every agent's action shapes its own goal leaf's nominal, every nominal is
projected, and the certificate in each agent's ``infos`` (V, V̇, the bound, clearance,
collision) is the team's.  Robots without a goal leaf (the formation's followers) are no
agents: the tree's other leaves drive them.  Observations, rewards and per-agent infos:
``rmp_gym.marl.agents``.
"""

from __future__ import annotations

import numpy as np
from gymnasium import logger, spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from ..envs.base import RENDER_MODES, check_render_mode, render_frame, setup_rendering
from ..envs.core import single_info
from .agents import (
    NUM_NEIGHBOURS,
    agent_infos,
    agent_observations,
    agent_rewards,
    observation_size,
    registered_core,
    view_sizes,
)


class RMPParallelEnv(ParallelEnv):
    """The robots with a goal leaf of a team task as agents ``robot_i`` (i the robot's
    index: ``robot_0`` … ``robot_{N−1}`` in the multi-robot tasks, ``robot_0`` alone, the
    leader, in the formation).

    core_class: the task's ``TaskCore``; max_episode_steps: the time limit (truncation; also
    ``max_cycles``, PettingZoo's name, which can be set between episodes); num_neighbours,
    num_obstacles: k and m of the observation (``rmp_gym.marl.agents``;
    ``num_obstacles=None``: 4 where the task has static obstacles, else 0); render_mode:
    ``None``, ``"rgb_array"`` (``render()`` returns the team's frame, ``uint8 (H, W, 3)``)
    or ``"human"`` (a window; headless, it warns once and draws off screen), as the single
    env's; unknown_options: ``"raise"`` (default: an unknown ``reset`` option is a
    ``ValueError``, as in the single env) or ``"warn"`` (dropped with a warning: what
    PettingZoo's API tests expect, which probe ``reset`` with a made-up option); other
    keywords go to the core (``num_robots``, ``nominal``, ``projection``, ``action_scale``,
    ...); name: ``metadata["name"]``, PettingZoo's name of the env (the module's,
    ``crowd_v0``, for the envs of ``rmp_gym.marl``).

    Each agent's ``infos`` carry the team's certificate and safe-RL cost (``"cost"`` and
    its parts, ``rmp_gym.marl.agents``).
    """

    metadata = {"name": "rmp_gym_parallel_v0", "render_modes": RENDER_MODES, "render_fps": 20}
    _renderer = None  # here, not only in __init__: closing a half-made env must work

    def __init__(
        self,
        core_class,
        max_episode_steps: int,
        num_neighbours: int = NUM_NEIGHBOURS,
        num_obstacles: int | None = None,
        name: str = "rmp_gym_parallel_v0",
        render_mode: str | None = None,
        unknown_options: str = "raise",
        **kwargs,
    ):
        check_render_mode(render_mode, RENDER_MODES)
        if unknown_options not in ("raise", "warn"):
            raise ValueError(f"unknown_options must be 'raise' or 'warn', got {unknown_options!r}")
        self.unknown_options = unknown_options
        self.core = core_class(1, max_episode_steps=max_episode_steps, **kwargs)
        self.metadata = {**self.metadata, "name": name}
        self.k, self.m = view_sizes(self.core.task, num_neighbours, num_obstacles)
        setup_rendering(self, render_mode)
        self.possible_agents = [f"robot_{i}" for i in self.core.task.goal_robots]
        self.agents: list[str] = []
        box = spaces.Box(-np.inf, np.inf, (observation_size(self.k, self.m),), np.float32)
        self.observation_spaces = {a: box for a in self.possible_agents}
        self.action_spaces = {
            a: spaces.Box(-1.0, 1.0, (2,), np.float32) for a in self.possible_agents
        }
        self._rng, _ = seeding.np_random()

    @classmethod
    def registered(cls, env_id: str, **kwargs) -> RMPParallelEnv:
        """The ParallelEnv of a registered id: its core, its registered keywords with
        ``kwargs`` on top, its time limit unless ``max_episode_steps`` (or PettingZoo's
        ``max_cycles``) is given."""
        if "max_cycles" in kwargs:
            cycles = kwargs.pop("max_cycles")
            if kwargs.setdefault("max_episode_steps", cycles) != cycles:
                raise ValueError(
                    f"max_cycles={cycles!r} and max_episode_steps="
                    f"{kwargs['max_episode_steps']!r} disagree: give one of them"
                )
        core_class, steps, kwargs = registered_core(env_id, kwargs)
        return cls(core_class, steps, **kwargs)

    @property
    def max_cycles(self) -> int:
        """The time limit in steps (PettingZoo's name of ``max_episode_steps``)."""
        return self.core.max_episode_steps

    @max_cycles.setter
    def max_cycles(self, value: int):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {value!r}")
        self.core.max_episode_steps = int(value)

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    def reset(self, seed=None, options=None):
        """New episode: ``seed`` re-seeds the env; ``options`` as the single env's
        (``start``, ``start_velocity``, ``goal``, and what the core adds: ``heading`` under
        the Robotarium profile, say).  An unknown option key raises ``ValueError`` and
        changes nothing (with ``unknown_options="warn"``: dropped with a warning)."""
        options = dict(options or {})
        accepted = self.core.reset_options
        unknown = sorted(set(options) - set(accepted))
        if unknown and self.unknown_options == "warn":
            logger.warn(f"ignoring unknown reset options {unknown}; accepted: {list(accepted)}")
            options = {k: v for k, v in options.items() if k in accepted}
        self.core.check_option_names(options)  # ValueError before the seed is touched
        if seed is not None:
            self._rng, _ = seeding.np_random(seed)
        index = np.zeros(1, dtype=np.int64)
        self.core.reset(self._rng, index, options)
        self.agents = list(self.possible_agents)
        infos = agent_infos(self.core, self.core.reset_info(index))
        if self.render_mode == "human":
            self.render()
        return self._per_agent(self._observe()), self._infos(infos)

    def step(self, actions: dict):
        """One control period of the team; ``actions`` maps every live agent to ``(2,)``.
        A missing or unknown agent, another shape or a non-finite entry raises
        ``ValueError`` and changes nothing."""
        if not self.agents:
            raise RuntimeError("the episode is over (or never began): call reset()")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.agents]
        if missing or unknown:
            raise ValueError(
                f"actions must name every live agent exactly: missing {missing}, unknown "
                f"{unknown} (the agents: {self.agents})"
            )
        misshapen = [a for a in self.agents if np.shape(actions[a]) != (2,)]
        if misshapen:
            raise ValueError(f"each agent's action must have shape (2,); not so for {misshapen}")
        stacked = np.stack([np.asarray(actions[a], dtype=float) for a in self.agents])
        action = self.core.check_action(stacked[None], 1)  # NaN raises, nothing changes
        q_prev = self.core.q.copy()
        _, terminated, truncated, info = self.core.step(action)
        rewards = agent_rewards(self.core, q_prev, self.core.q, info["is_success"])[0]
        obs = self._per_agent(self._observe())
        infos = self._infos(agent_infos(self.core, info))
        term, trunc = bool(terminated[0]), bool(truncated[0])
        out = (
            obs,
            self._per_agent(rewards, float),
            self._per_agent(np.full(len(obs), term), bool),
            self._per_agent(np.full(len(obs), trunc), bool),
            infos,
        )
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return out

    def render(self):
        """The team's frame (``"rgb_array"``), or ``None`` after showing it (``"human"``)."""
        return render_frame(self)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _observe(self) -> np.ndarray:
        """The agents' observations ``(A, obs_dim)``."""
        return agent_observations(self.core, self.k, m=self.m)[0]

    def _per_agent(self, values, cast=None) -> dict:
        return {
            a: (values[i] if cast is None else cast(values[i]))
            for i, a in enumerate(self.possible_agents)
        }

    def _infos(self, infos: dict[str, np.ndarray]) -> dict[str, dict]:
        rows = single_info(infos)  # instance 0: arrays (A, ...)
        return {a: single_info(rows, i) for i, a in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """The team's state ``(q, q̇)`` flattened, float32."""
        return np.concatenate([self.core.q[0], self.core.qd[0]]).astype(np.float32)
