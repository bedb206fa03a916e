"""Trained SB3 agents: a PPO model plus its VecNormalize statistics and its run record.

A saved agent is a folder with ``model.zip`` (SB3), ``vecnormalize.pkl`` (observation
statistics) and ``agent.json`` (environment id and keyword arguments, training seed and
config).  Loading a model file unpickles parts of it and can run arbitrary code: load only
agents you trust (the shipped ones in ``agents/pretrained/`` are produced by
``python -m train.ppo``).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np

from rmp_gym.registry import ENVS

from .base import Agent

PRETRAINED = Path(__file__).parent / "pretrained"


def pretrained_path(env_id: str, variant: str = "projected") -> Path:
    """Folder of the shipped agent of a training variant (``train.ppo.VARIANTS``) for
    ``env_id``: the registry record's ``agent``, suffixed ``_<variant>`` except for the
    projected one."""
    record = ENVS.get(env_id)
    if record is None or record.agent is None:
        shipped = sorted(i for i, r in ENVS.items() if r.agent is not None)
        raise ValueError(f"no pretrained agent for {env_id!r}; shipped for: {shipped}")
    return PRETRAINED / (record.agent + ("" if variant == "projected" else f"_{variant}"))


class SB3Agent(Agent):
    """A deterministic SB3 policy; observations are normalized with the saved statistics."""

    def __init__(
        self,
        model,
        obs_rms=None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
        env_id: str | None = None,
        env_kwargs: dict | None = None,
        name: str = "ppo",
    ):
        self.model, self.obs_rms, self.clip_obs, self.epsilon = model, obs_rms, clip_obs, epsilon
        self.env_id, self.env_kwargs, self.name = env_id, dict(env_kwargs or {}), name

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        if self.obs_rms is None:
            return obs
        z = (obs - self.obs_rms.mean) / np.sqrt(self.obs_rms.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def act(self, obs, action_space):
        action, _ = self.model.predict(self.normalize(np.asarray(obs)), deterministic=True)
        return np.asarray(action, dtype=np.float32).reshape((obs.shape[0],) + action_space.shape)


def load_agent(path, name: str | None = None) -> SB3Agent:
    """Load a saved agent folder (or a ``model.zip`` inside one).  Runs pickled code."""
    from stable_baselines3 import PPO

    path = Path(path)
    folder = path.parent if path.suffix == ".zip" else path
    model_file = path if path.suffix == ".zip" else folder / "model.zip"
    if not model_file.exists():
        raise FileNotFoundError(f"no model at {model_file}")
    record = {}
    if (folder / "agent.json").exists():
        record = json.loads((folder / "agent.json").read_text())
    obs_rms, clip = None, 10.0
    norm_file = folder / "vecnormalize.pkl"
    if norm_file.exists():
        with open(norm_file, "rb") as fh:
            vecnorm = pickle.load(fh)
        obs_rms, clip = vecnorm.obs_rms, vecnorm.clip_obs
    model = PPO.load(model_file, device="cpu")
    return SB3Agent(
        model,
        obs_rms,
        clip,
        env_id=record.get("env"),
        env_kwargs=record.get("env_kwargs", {}),
        name=name or folder.name,
    )
