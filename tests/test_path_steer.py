"""The steering heuristic (``steer_gain``): it only steers (across the velocity), towards
the way around the obstacles, it is added to the policy's action, and the path-steer agent
is it with a zero action."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401
from agents import PATH_STEER, PathSteerAgent


def make(env_id, n=8, **kwargs):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def cross(x, y):
    return x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0]


@pytest.mark.parametrize("env_id", sorted(PATH_STEER))
def test_steering_is_across_the_velocity_and_towards_the_way(env_id):
    env = make(env_id, **PathSteerAgent(env_id).env_kwargs)
    env.reset(seed=2)
    core = env.unwrapped.core
    for _ in range(30):  # get moving
        env.step(np.zeros((8,) + env.single_action_space.shape, dtype=np.float32))
    a = core.steering()
    v = core.task.positions(core.qd).reshape(8, -1, 2)[:, list(core.task.goal_robots)]
    u = core.path_directions()
    norms = np.linalg.norm(a, axis=2) * np.linalg.norm(v, axis=2)
    unclipped = np.abs(a).max(axis=2) < 1.0
    assert np.abs(np.sum(a * v, axis=2)[unclipped] / norms[unclipped]).max() < 1e-9
    turning = np.linalg.norm(a, axis=2) > 1e-3
    assert turning.any()
    assert (np.sign(cross(v, a)) == np.sign(cross(v, u)))[turning].all()  # to the way's side


def test_the_heuristic_is_added_to_the_action_before_the_clip():
    """From the same state, action ``b`` with ``steer_gain`` steps as ``clip(steering + b)``
    without it."""
    env_id = "rmp_gym/MultiRobotCrowd-v0"
    kwargs = PathSteerAgent(env_id).env_kwargs
    plain = {k: v for k, v in kwargs.items() if k != "steer_gain"}
    steered, unsteered = make(env_id, 3, **kwargs), make(env_id, 3, **plain)
    steered.reset(seed=5)
    unsteered.reset(seed=5)
    for _ in range(20):
        steered.step(np.zeros((3, 16), dtype=np.float32))
    a, b_ = steered.unwrapped.core, unsteered.unwrapped.core
    b_.q, b_.qd, b_.t, b_.V = a.q.copy(), a.qd.copy(), a.t.copy(), a.V.copy()
    b = np.random.default_rng(0).uniform(-1, 1, (3, 16)).astype(np.float32)
    total = np.clip(steered.unwrapped.core.steering().reshape(3, 16) + b, -1, 1)
    obs_a, *_ = steered.step(b)
    obs_b, *_ = unsteered.step(total)
    np.testing.assert_allclose(obs_a, obs_b, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("gain", [-1.0, float("nan"), True])
def test_bad_steer_gain_raises(gain):
    with pytest.raises(ValueError, match="steer_gain must be"):
        gym.make("rmp_gym/GoalReaching2D-v0", steer_gain=gain)


def test_an_env_without_settings_is_rejected():
    with pytest.raises(ValueError, match="path-steer has no settings"):
        PathSteerAgent("rmp_gym/GoalReaching2D-v0")
