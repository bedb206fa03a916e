"""The agent interface and the scripted agents."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from gymnasium import spaces

from rmp_gym.rmp import check_nominal


class Agent(ABC):
    """A batched policy over an rmp_gym environment.

    name: label in evaluation tables; env_kwargs: keyword arguments the environment must be
    made with (``nominal``, ``projection``, ...).
    """

    name: str = "agent"
    env_kwargs: dict = {}

    @abstractmethod
    def act(self, obs: np.ndarray, action_space: spaces.Box) -> np.ndarray:
        """Actions for a batch of observations ``(B, obs_dim)``: ``(B, *action_shape)``."""

    def bind(self, env) -> None:
        """Called with the (vector) env before a rollout; agents that act on more than the
        observation (the decentralized one reads every robot's state) keep it."""
        return None

    def check_env(self, env) -> None:
        """Raise ``ValueError`` if this agent cannot act in ``env`` (a trained agent in an
        env other than its own); scripted agents act in any."""
        return None


class ScriptedAgent(Agent):
    """Zero action over a built-in nominal: exactly the paper's controller of that name."""

    def __init__(self, nominal: str):
        self.name = check_nominal(nominal)
        self.env_kwargs = {"nominal": nominal}

    def act(self, obs, action_space):
        return np.zeros((obs.shape[0],) + action_space.shape, dtype=np.float32)


class RandomAgent(Agent):
    """Uniform random actions in ``[-1, 1]`` over the potential nominal (seeded)."""

    def __init__(self, seed: int = 0, nominal: str = "potential"):
        self.name, self.env_kwargs = "random", {"nominal": nominal}
        self.rng = np.random.default_rng(seed)

    def act(self, obs, action_space):
        shape = (obs.shape[0],) + action_space.shape
        return self.rng.uniform(-1.0, 1.0, shape).astype(np.float32)


def scripted(name: str, seed: int = 0) -> Agent:
    """A scripted agent by name: one of the nominals or ``"random"``."""
    return RandomAgent(seed) if name == "random" else ScriptedAgent(name)
