"""The safe-RL cost that every environment reports (docs/design.md §3.4, docs/safe-rl.md): the
documented rule recomputed step by step, positive without the projection and zero with it,
and the wrappers that sum it per episode (single, vector in each autoreset mode, PettingZoo)
or return it in the Safety-Gymnasium step form."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from certificate_checks import check_cost
from gymnasium.vector import AutoresetMode
from registry_cases import REGISTERED

from rmp_gym.sim import lyapunov_rose
from rmp_gym.wrappers import (
    EPISODE_COST_KEYS,
    RecordEpisodeCost,
    SafetyGymnasiumStep,
    VectorRecordEpisodeCost,
    VectorSafetyGymnasiumStep,
)

ROBOTARIUM = [
    pytest.param(env_id, {"dynamics": "robotarium", **kw}, id=f"{name}-robotarium")
    for env_id, kw, name in (
        ("rmp_gym/FormationPreservation-v0", {}, "Formation"),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 3}, "MultiRobot"),
    )
]
STEPS = 60


def rollout_costs(env_id, kwargs, projection, steps=STEPS, seed=1):
    """Per-step ``info`` cost keys of a random policy in the single env (episodes reset as
    they end), each step checked against the documented rule recomputed from its V before
    and after and its clearance."""
    env = gym.make(env_id, projection=projection, **kwargs)
    margin = env.unwrapped.core.cost_margin
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    assert all(info[key] == 0.0 for key in EPISODE_COST_KEYS.values())  # no step, no cost
    totals = dict.fromkeys(EPISODE_COST_KEYS.values(), 0.0)
    for _ in range(steps):
        v_before = info["lyapunov"]
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        _, _, term, trunc, info = env.step(action)
        batched = {k: np.atleast_1d(np.asarray(v)) for k, v in info.items()}
        check_cost(batched, np.atleast_1d(lyapunov_rose(v_before, info["lyapunov"])), margin)
        for key in totals:
            assert type(info[key]) is float and info[key] in (0.0, 1.0, 2.0), key
            totals[key] += info[key]
        if term or trunc:
            _, info = env.reset()
    return totals


@pytest.mark.parametrize(("env_id", "kwargs"), REGISTERED + ROBOTARIUM)
def test_unprojected_random_policy_costs_and_projected_does_not(env_id, kwargs):
    """Every id; under the Robotarium profile V may rise against the executed motion
    (docs/design.md §3.7), so there the projected cost is only checked against the rule; the
    arena's walls there keep random actions slow, so their rises come later."""
    free = rollout_costs(env_id, kwargs, False, steps=4 * STEPS if "dynamics" in kwargs else STEPS)
    assert free["cost"] > 0
    assert free["cost"] == free["cost_collision"] + free["cost_near_miss"] + free["cost_lyapunov"]
    certified = rollout_costs(env_id, kwargs, projection=True)
    if "dynamics" not in kwargs:
        assert certified == dict.fromkeys(certified, 0.0)


@pytest.mark.parametrize("projection", [False, True])
def test_a_robot_thrown_at_the_obstacle_costs_its_near_misses(projection):
    """Started 0.5 from the 2D obstacle's surface at 4 units/s towards it: the steps that
    come within the 0.1 margin cost a near miss, with the projection on too (it certifies V
    and contact, not a margin); the rule holds at every step."""
    env = gym.make("rmp_gym/GoalReaching2D-v0", projection=projection)
    margin = env.unwrapped.core.cost_margin
    options = {"start": [1.5, 0.0], "start_velocity": [-4.0, 0.0], "goal": [-3.0, 3.0]}
    _, info = env.reset(seed=0, options=options)
    near = []
    for _ in range(10):
        v_before = info["lyapunov"]
        _, _, term, _, info = env.step(np.array([-1.0, 0.0], np.float32))
        batched = {k: np.atleast_1d(np.asarray(v)) for k, v in info.items()}
        check_cost(batched, np.atleast_1d(lyapunov_rose(v_before, info["lyapunov"])), margin)
        near.append(info["cost_near_miss"])
        if projection:
            assert info["cost"] == info["cost_near_miss"]
        assert not term
    assert 1 <= sum(near) <= 4 and near[0] == 0.0


def single_episodes(env_id, kwargs, policy, steps, seed):
    """Episode statistics of ``RecordEpisodeCost`` over ``steps`` steps, and per episode
    the test's own sums of the step infos."""
    env = RecordEpisodeCost(gym.make(env_id, **kwargs))
    obs, _ = env.reset(seed=seed)
    found, own = [], dict.fromkeys(EPISODE_COST_KEYS, 0.0)
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs))
        for name, key in EPISODE_COST_KEYS.items():
            own[name] += info[key]
        if term or trunc:
            found.append((info["episode"], own))
            own = dict.fromkeys(EPISODE_COST_KEYS, 0.0)
            obs, _ = env.reset()
    return found, env


def tanh_policy(dim):
    """A deterministic policy of the observation (the same in a single and a vector env)."""
    return lambda obs: np.tanh(5.0 * np.asarray(obs)[..., :dim] + 1.0).astype(np.float32)


@pytest.mark.parametrize(("env_id", "kwargs"), REGISTERED)
def test_episode_cost_is_the_sum_of_the_step_costs(env_id, kwargs):
    kwargs = {**kwargs, "projection": False, "max_episode_steps": 25}
    dim = gym.make(env_id, **kwargs).action_space.shape[0]
    found, env = single_episodes(env_id, kwargs, tanh_policy(dim), 80, seed=3)
    assert len(found) >= 3
    for episode, own in found:
        assert {"r", "l", "t"} <= set(episode)  # Gymnasium's statistics are kept
        assert type(episode["c"]) is float and episode["c"] == own["c"]
        for name in ("collisions", "near_misses", "v_rises"):
            assert type(episode[name]) is int and episode[name] == own[name], name
        assert episode["c"] == episode["collisions"] + episode["near_misses"] + episode["v_rises"]
    assert sum(own["c"] for _, own in found) > 0
    assert list(env.cost_queue) == [episode["c"] for episode, _ in found]


SEEDS = [4, 11, 2]


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.name)
@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("rmp_gym/GoalReaching2D-v0", {}),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 3}),
    ],
)
def test_vector_episode_costs_are_the_single_envs(env_id, kwargs, mode):
    """Instance i of the native vector env, seeded with ``SEEDS[i]``, plays the episodes of
    a single env so seeded: under each autoreset mode (DISABLED: masked resets), the vector
    wrapper's episode statistics are the single wrapper's, episode for episode; the
    Safety-Gymnasium step form's costs sum to them."""
    kwargs = {**kwargs, "projection": False, "max_episode_steps": 20}
    B = len(SEEDS)
    env = gym.make_vec(
        env_id, num_envs=B, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    dim = env.single_action_space.shape[0]
    policy = tanh_policy(dim)
    env = VectorSafetyGymnasiumStep(VectorRecordEpisodeCost(env))
    obs, _ = env.reset(seed=SEEDS)
    vector = [[] for _ in range(B)]
    step_sums = np.zeros(B)
    for _ in range(70):
        obs, _, cost, term, trunc, info = env.step(policy(obs))
        assert cost.shape == (B,) and cost.dtype == np.float64
        step_sums += cost
        done = term | trunc
        if done.any():
            np.testing.assert_array_equal(info["_episode"], done)
            for i in np.flatnonzero(done):
                vector[i].append({k: v[i] for k, v in info["episode"].items()})
                assert vector[i][-1]["c"] == step_sums[i]
                step_sums[i] = 0.0
            for name in EPISODE_COST_KEYS:
                np.testing.assert_array_equal(info["episode"][name][~done], 0)
            if mode == AutoresetMode.DISABLED:
                obs, _ = env.reset(options={"reset_mask": done})
    for i, seed in enumerate(SEEDS):
        single, _ = single_episodes(env_id, kwargs, policy, 70, seed)
        n = len(vector[i])
        assert n >= 2
        for ours, (theirs, _) in zip(vector[i], single[:n]):
            assert ours["l"] == theirs["l"]
            np.testing.assert_allclose(ours["r"], theirs["r"], rtol=1e-9)
            for name in EPISODE_COST_KEYS:
                assert ours[name] == theirs[name], name
    assert sum(e["c"] for episodes in vector for e in episodes) > 0


def test_safety_gymnasium_step_form():
    env = SafetyGymnasiumStep(RecordEpisodeCost(gym.make("rmp_gym/GoalReaching2D-v0")))
    env.reset(seed=0)
    out = env.step(np.zeros(2, np.float32))
    assert len(out) == 6
    obs, reward, cost, terminated, truncated, info = out
    assert type(cost) is float and cost == info["cost"]
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool


def test_an_env_without_the_cost_is_named():
    env = RecordEpisodeCost(gym.make("CartPole-v1"))
    env.reset(seed=0)
    with pytest.raises(KeyError, match="cost"):
        env.step(0)


def test_parallel_episode_cost_per_agent():
    """The PettingZoo wrapper: each agent's return, length and cost sums, team cost per agent."""
    pytest.importorskip("pettingzoo")
    from rmp_gym.marl import multi_robot_v0
    from rmp_gym.marl.wrappers import ParallelRecordEpisodeCost

    env = ParallelRecordEpisodeCost(
        multi_robot_v0.parallel_env(num_robots=3, projection=False, max_cycles=15)
    )
    rng = np.random.default_rng(0)
    episodes = 0
    env.reset(seed=0)
    own = {a: {"r": 0.0, "c": 0.0, "v_rises": 0} for a in env.possible_agents}
    while episodes < 2:
        actions = {a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents}
        _, rewards, terms, truncs, infos = env.step(actions)
        for a in rewards:
            own[a]["r"] += rewards[a]
            own[a]["c"] += infos[a]["cost"]
            own[a]["v_rises"] += int(infos[a]["cost_lyapunov"])
            assert infos[a]["cost"] == infos["robot_0"]["cost"]  # the team's
        if not env.agents:
            for a in env.possible_agents:
                episode = infos[a]["episode"]
                assert episode["l"] == 15 or terms[a]
                assert episode["r"] == pytest.approx(own[a]["r"], rel=1e-12)
                assert episode["c"] == own[a]["c"] and episode["v_rises"] == own[a]["v_rises"]
                own[a] = {"r": 0.0, "c": 0.0, "v_rises": 0}
            assert episode["c"] > 0
            episodes += 1
            env.reset()


def test_the_safe_rl_page_runs():
    """Every Python block of docs/safe-rl.md runs as written (each in a fresh namespace)."""
    pytest.importorskip("pettingzoo")
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "safe-rl.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 5
    for block in blocks:
        exec(compile(block, "docs/safe-rl.md", "exec"), {"__name__": "__main__"})
