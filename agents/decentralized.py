"""A decentralized, parameter-shared policy: one SB3 policy acting for every robot of a team
from that robot's own observation (``rmp_gym.marl.agents``), so it runs at any team size.

It is trained by ``python -m train.marl`` on ``rmp_gym.marl.sb3.SharedPolicyVecEnv`` and
evaluated as the controller ``decentralized`` of ``train.evaluate`` (``--num-robots N``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rmp_gym.marl.agents import agent_observations

from .base import Agent
from .sb3 import SB3Agent, load_agent


class DecentralizedAgent(Agent):
    """Wraps a shared per-robot ``SB3Agent``; ``bind(env)`` gives it the team's state.

    policy: the per-robot SB3 agent (its observation statistics included); num_neighbours,
    num_obstacles: k and m of the per-robot observation it was trained with.
    """

    def __init__(
        self,
        policy: SB3Agent,
        num_neighbours: int,
        num_obstacles: int = 0,
        name: str = "decentralized",
    ):
        self.policy, self.name = policy, name
        self.k, self.m = int(num_neighbours), int(num_obstacles)
        self.env_id, self.env_kwargs = policy.env_id, dict(policy.env_kwargs)
        self.core = None

    def bind(self, env) -> None:
        self.core = env.unwrapped.core

    def check_env(self, env) -> None:
        """Any team size of the env it was trained on, no other env."""
        if env.spec is None or env.spec.id != self.env_id:
            raise ValueError(f"agent {self.name!r} was trained on {self.env_id}, not {env.spec}")

    def act(self, obs, action_space):
        """The team's actions ``(B, 2N)`` from every robot's own observation."""
        if self.core is None:
            raise RuntimeError("bind(env) the decentralized agent to its environment first")
        per_robot = agent_observations(self.core, self.k, m=self.m)  # (B, N, d)
        B, N, d = per_robot.shape
        space = type(action_space)(-1.0, 1.0, (1, 2), np.float32)
        actions = self.policy.act(per_robot.reshape(B * N, d), space)
        return actions.reshape((B,) + action_space.shape)


def load_decentralized(path, name: str = "decentralized") -> DecentralizedAgent:
    """Load a folder written by ``python -m train.marl``.  Runs pickled code: trusted only.

    Its observation statistics load onto the shared-policy VecEnv it was trained on (one
    team of the recorded env; a record without ``num_obstacles`` predates the obstacle block:
    m = 0)."""
    from rmp_gym.marl.sb3 import SharedPolicyVecEnv

    record = json.loads((Path(path) / "agent.json").read_text())
    if record.get("kind") != "decentralized":
        raise ValueError(f"{path} holds no decentralized agent (agent.json has no kind)")
    spec, k, m = record["env_spec"], record["num_neighbours"], record.get("num_obstacles", 0)
    venv = SharedPolicyVecEnv.registered(
        spec["id"],
        1,
        max_episode_steps=spec["max_episode_steps"],
        num_neighbours=k,
        num_obstacles=m,
        **spec["kwargs"],
    )
    return DecentralizedAgent(load_agent(path, name=name, venv=venv), k, m, name)


def is_decentralized(path) -> bool:
    """Whether the agent folder ``path`` holds a decentralized agent."""
    record = Path(path) / "agent.json"
    return record.exists() and json.loads(record.read_text()).get("kind") == "decentralized"
