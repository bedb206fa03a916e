"""Nominal-controller agents: one batched policy interface for scripted and trained agents.

An agent maps a batch of observations ``(B, obs_dim)`` to actions ``(B, *action_shape)`` in
``[-1, 1]`` and names the environment keyword arguments it needs (``env_kwargs``): a scripted
agent is a built-in nominal with zero action, a trained agent is an SB3 policy with the
``VecNormalize`` statistics it was trained with.
"""

from .base import PATH_STEER, Agent, PathSteerAgent, RandomAgent, ScriptedAgent, scripted
from .decentralized import DecentralizedAgent, is_decentralized, load_decentralized
from .sb3 import SB3Agent, load_agent, pretrained_path
from .sides import SidesAgent, is_sides, load_sides

__all__ = [
    "DecentralizedAgent",
    "is_decentralized",
    "is_sides",
    "load_decentralized",
    "Agent",
    "PATH_STEER",
    "PathSteerAgent",
    "RandomAgent",
    "SB3Agent",
    "SidesAgent",
    "ScriptedAgent",
    "load_agent",
    "load_sides",
    "pretrained_path",
    "scripted",
]
