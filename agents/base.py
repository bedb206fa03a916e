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


#: the path-steering heuristic's env settings per env id (the envs with a way around their
#: obstacles): its base nominal, the path field of the cluttered arena, the action scale
PATH_STEER = {
    "rmp_gym/ClutteredGoalReaching2D-v0": {
        "nominal": "potential",
        "path_clearance": 0.3,
        "action_scale": 4.0,
    },
    "rmp_gym/MultiRobotCrowd-v0": {"nominal": "spiral", "action_scale": 2.0},
}


class PathSteerAgent(Agent):
    """A hand-designed planner heuristic, not one of the paper's nominals: each goal robot
    turns its velocity towards the way around the obstacles, ``a = clip(gain · (u − (u·v̂)
    v̂))`` with ``u`` the unit direction in which its path distance falls
    (``TaskCore.path_directions``) and ``v̂`` its unit velocity (world-frame actions; only
    the part across the velocity: steering, which the CLF leaves free).  It reads the env's
    state, so ``bind`` must see the env before ``act``."""

    def __init__(self, env_id: str, gain: float = 3.0):
        if env_id not in PATH_STEER:
            raise ValueError(f"path-steer has no settings for {env_id}; it has {list(PATH_STEER)}")
        self.name, self.env_kwargs, self.gain = "path-steer", dict(PATH_STEER[env_id]), gain
        self.core = None

    def bind(self, env) -> None:
        self.core = env.unwrapped.core

    def act(self, obs, action_space):
        core = self.core
        u = core.path_directions()  # (B, G, 2)
        v = core.task.positions(core.qd).reshape(len(u), -1, 2)[:, list(core.task.goal_robots)]
        speed = np.linalg.norm(v, axis=2, keepdims=True)
        v_hat = v / np.where(speed > 0, speed, 1.0)
        across = u - np.sum(u * v_hat, axis=2, keepdims=True) * v_hat
        action = np.clip(self.gain * across, -1.0, 1.0)
        return action.reshape((len(u),) + action_space.shape).astype(np.float32)


def scripted(name: str, seed: int = 0, env_id: str | None = None) -> Agent:
    """A scripted agent by name: one of the nominals, ``"random"`` or ``"path-steer"`` (for
    ``env_id``)."""
    if name == "path-steer":
        return PathSteerAgent(env_id)
    return RandomAgent(seed) if name == "random" else ScriptedAgent(name)
