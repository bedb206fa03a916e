"""The path-steering heuristic: it only steers (its action is across the velocity), it turns
towards the way around the obstacles, and it names its settings per env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401
from agents import PATH_STEER, PathSteerAgent

CLUTTERED = "rmp_gym/ClutteredGoalReaching2D-v0"


@pytest.mark.parametrize("env_id", sorted(PATH_STEER))
def test_the_action_is_across_the_velocity_and_towards_the_way(env_id):
    agent = PathSteerAgent(env_id)
    env = gym.make_vec(
        env_id, num_envs=8, vectorization_mode="vector_entry_point", **agent.env_kwargs
    )
    obs, _ = env.reset(seed=2)
    agent.bind(env)
    core = env.unwrapped.core
    for _ in range(30):  # get moving
        obs, *_ = env.step(agent.act(obs, env.single_action_space))
    a = agent.act(obs, env.single_action_space).reshape(8, -1, 2).astype(float)
    v = core.task.positions(core.qd).reshape(8, -1, 2)[:, list(core.task.goal_robots)]
    u = core.path_directions()
    cos = np.sum(a * v, axis=2) / np.maximum(
        np.linalg.norm(a, axis=2) * np.linalg.norm(v, axis=2), 1e-12
    )
    unclipped = np.abs(a).max(axis=2) < 1.0
    assert np.abs(cos[unclipped]).max() < 1e-5  # steering only
    cross = lambda x, y: x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]  # noqa: E731
    turning = np.linalg.norm(a, axis=2) > 1e-3
    assert (np.sign(cross(v, a)) == np.sign(cross(v, u)))[turning].all()  # to the way's side
    assert turning.any()


def test_an_env_without_settings_is_rejected():
    with pytest.raises(ValueError, match="path-steer has no settings"):
        PathSteerAgent("rmp_gym/GoalReaching2D-v0")
