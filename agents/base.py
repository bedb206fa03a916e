"""The agent interface and the scripted agents."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from gymnasium import spaces

from rmp_gym.rmp import check_nominal


def mlp_forward(x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The MLP's logits ``(B, C)`` at inputs ``x`` ``(B, F)``: ``tanh`` hidden layers of
    ``layers`` (weight ``(out, in)``, bias ``(out,)``), the last one linear."""
    h = x
    for i, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if i < len(layers) - 1:
            h = np.tanh(h)
    return h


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


#: the path-steering heuristic's env settings per env id (the envs with a way around their
#: obstacles): its base nominal, the path field of the cluttered arena, the action scale and
#: the steering gain (``TaskCore``'s ``steer_gain``)
PATH_STEER = {
    "rmp_gym/ClutteredGoalReaching2D-v0": {
        "nominal": "potential",
        "path_clearance": 0.3,
        "action_scale": 4.0,
        "steer_gain": 3.0,
    },
    "rmp_gym/MultiRobotCrowd-v0": {"nominal": "spiral", "action_scale": 2.0, "steer_gain": 3.0},
}


class PathSteerAgent(ScriptedAgent):
    """A hand-designed planner heuristic, not one of the paper's nominals: zero action in an
    env whose ``steer_gain`` turns each goal robot's velocity towards the way around the
    obstacles (``TaskCore.steering``: only the part of the action across the velocity, which
    the CLF leaves free), over the env's base nominal."""

    def __init__(self, env_id: str):
        if env_id not in PATH_STEER:
            raise ValueError(f"path-steer has no settings for {env_id}; it has {list(PATH_STEER)}")
        self.name, self.env_kwargs = "path-steer", dict(PATH_STEER[env_id])


def scripted(name: str, seed: int = 0, env_id: str | None = None) -> Agent:
    """A scripted agent by name: one of the nominals, ``"random"`` or ``"path-steer"`` (for
    ``env_id``)."""
    if name == "path-steer":
        return PathSteerAgent(env_id)
    return RandomAgent(seed) if name == "random" else ScriptedAgent(name)
