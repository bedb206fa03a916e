"""The written contracts: abstract base classes refuse incomplete subclasses with a message
naming what is missing, a leaf supplies its own CLF rate, the reward is the env layer's."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401
from rmp_gym.envs import RewardParams, TaskCore
from rmp_gym.rmp import ClfLeaf, GoalAttractor, Leaf, TaskMap
from rmp_gym.tasks import Task


@pytest.mark.parametrize(
    ("base", "missing"),
    [
        (Leaf, "geometry"),
        (TaskMap, "jdot_xd"),
        (Task, "sample"),
        (TaskCore, "observe"),
    ],
)
def test_incomplete_subclasses_cannot_be_instantiated(base, missing):
    incomplete = type("Incomplete", (base,), {})
    with pytest.raises(TypeError, match=missing):
        incomplete.__new__(incomplete)  # what instantiation checks first


def test_a_leaf_without_a_default_rate_needs_rate_coef():
    class Flat(Leaf):
        dim, name = 2, "flat"

        def metric(self, z, zd):
            return np.broadcast_to(np.eye(2), z.shape + (2,))

        def potential(self, z):
            return np.zeros(z.shape[:2])

        def geometry(self, z, zd):
            return GoalAttractor().geometry(z, zd)

    with pytest.raises(ValueError, match="no default CLF rate coefficient; pass rate_coef"):
        ClfLeaf(Flat())
    assert ClfLeaf(Flat(), rate_coef=0.3).rate_coef == 0.3
    assert ClfLeaf(GoalAttractor()).rate_coef == GoalAttractor().params.eta / 2


def test_reward_weights_are_an_env_keyword():
    options = {"start": [2.5, -3.2], "goal": [-3.0, 3.0]}
    rewards = []
    for reward in (RewardParams(), RewardParams(time_cost=1.0)):
        env = gym.make("rmp_gym/GoalReaching2D-v0", reward=reward)
        env.reset(seed=0, options=options)
        rewards.append(env.step(np.zeros(2, np.float32))[1])
    assert rewards[1] == pytest.approx(rewards[0] - 0.99)
    # a mapping of fields (a TOML table of a training config) is the same weights
    env = gym.make("rmp_gym/GoalReaching2D-v0", reward={"time_cost": 1.0})
    assert env.unwrapped.core.reward_params == RewardParams(time_cost=1.0)
    with pytest.raises(ValueError, match="unknown reward fields"):
        gym.make("rmp_gym/GoalReaching2D-v0", reward={"time": 1.0})
    with pytest.raises(ValueError, match="reward must be a RewardParams"):
        gym.make("rmp_gym/GoalReaching2D-v0", reward=1.0)
