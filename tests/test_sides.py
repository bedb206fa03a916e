"""The crowd's side selector (``agents.sides``, ``train.sides``): the push it holds, the
decision of its success model, the certificate under its actions, the shipped weights and the
training command."""

import itertools
import json

import gymnasium as gym
import numpy as np
import pytest
from certificate_checks import PreStep, Tally, assert_certified, step_info

from agents import pretrained_path
from agents.base import PATH_STEER
from agents.sides import (
    CROWD,
    SideMLP,
    SidesAgent,
    fixed_sides,
    is_sides,
    load_sides,
    robot_features,
    swap_robots,
)

KWARGS = dict(PATH_STEER[CROWD], projection=True)


def crowd(num_envs, seed=0):
    env = gym.make_vec(CROWD, num_envs=num_envs, vectorization_mode="vector_entry_point", **KWARGS)
    obs, info = env.reset(seed=seed)
    return env, obs, info


def random_mlp(rng, hidden=5, scale=1.0):
    sizes = [robot_features(np.zeros((1, 8 * 22 + 2))).shape[-1], hidden, hidden, 3]
    layers = [
        (scale * rng.standard_normal((o, i)), scale * rng.standard_normal(o))
        for i, o in zip(sizes, sizes[1:])
    ]
    return SideMLP(layers, rng.standard_normal(sizes[0]), rng.uniform(0.5, 2.0, sizes[0]))


def test_the_held_push_is_the_pattern_from_the_first_observation_then_zero():
    """For ``hold`` steps robot i is pushed by magnitude · s_i along the left normal of its
    goal − start (computed here from the reset's own start and goal), s the selector's
    pattern of the t = 0 observation; from step ``hold`` on the action is exactly zero
    (path-steer)."""
    rng = np.random.default_rng(3)
    env, obs, _ = crowd(3)
    core = env.unwrapped.core
    start = core.task.positions(core.q).copy()
    goal = np.array(core.task.goal, dtype=float)
    seen = []
    patterns = rng.integers(-1, 2, size=(3, 8)).astype(float)

    def selector(o):
        seen.append(o.copy())
        return patterns

    hold, magnitude = 7, 0.6
    agent = SidesAgent(selector, hold, magnitude)
    agent.bind(env)
    d = goal - start
    left = np.stack([-d[..., 1], d[..., 0]], -1) / np.linalg.norm(d, axis=-1, keepdims=True)
    expected = (magnitude * patterns[..., None] * left).reshape(3, 16)
    for step in range(hold + 4):
        action = agent.act(obs, env.single_action_space)
        if step < hold:
            np.testing.assert_allclose(action, expected, atol=1e-6, err_msg=f"step {step}")
        else:
            assert not action.any(), f"step {step}: the push outlasted hold = {hold}"
        obs, *_ = env.step(action)
    assert len(seen) == 1 and np.array_equal(seen[0][:, -2:], [[0.0, 1.0]] * 3)
    env.close()


def test_a_new_episode_in_one_slot_restarts_its_push_alone():
    """A slot whose observation reads t = 0 again (an autoreset) gets a fresh pattern and
    count; the other slot's push runs out on time."""
    env, obs, _ = crowd(2)
    calls = []
    agent = SidesAgent(lambda o: calls.append(len(o)) or np.ones((len(o), 8)), hold=3)
    agent.bind(env)
    space = env.single_action_space
    obs, *_ = env.step(agent.act(obs, space))  # step 0 of both
    agent.act(obs, space)  # step 1 of both
    again = obs.copy()
    again[1, -2:] = [0.0, 1.0]  # slot 1 restarts
    a = agent.act(again, space)  # slot 0: step 2, slot 1: step 0
    assert calls == [2, 1] and a[0].any() and a[1].any()
    for _ in range(2):  # slot 0: steps 3, 4 (past hold); slot 1: steps 1, 2
        a = agent.act(obs, space)
        assert not a[0].any() and a[1].any()
    assert not agent.act(obs, space).any()
    env.close()


def test_the_chosen_sides_maximise_the_success_model():
    """``SideMLP.sides`` is the pattern in {−1, 0, +1}^8 of largest model logit among those
    that leave the swap robots unpushed, checked against all 3^8 patterns, for random models
    on a batch that holds swap and derangement episodes."""
    rng = np.random.default_rng(0)
    env, obs, _ = crowd(12)
    env.close()
    swap = swap_robots(obs)
    assert swap.all(axis=1).any() and (~swap).all(axis=1).any()
    every = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=8)))  # (6561, 8)
    for trial in range(20):
        mlp = random_mlp(rng, scale=1.5)
        _, w, c = np.moveaxis(mlp(robot_features(obs)), -1, 0)  # (B, 8) each
        chosen = mlp.sides(obs)
        assert not chosen[swap].any()
        w, c = np.where(swap, 0.0, w), np.where(swap, 0.0, c)  # a swap robot's push: no gain
        gains = every @ w.T - np.abs(every) @ c.T  # (6561, B)
        own = (chosen * w - np.abs(chosen) * c).sum(axis=1)
        np.testing.assert_allclose(own, gains.max(axis=0), atol=1e-12, err_msg=str(trial))


def test_the_certificate_holds_under_the_agents_actions():
    """Full pushes (magnitude 1, every robot) for the first 2 s, then path-steer: V never
    rises, the rate bound and the integrated check hold, nothing collides."""
    rng = np.random.default_rng(1)
    env, obs, info = crowd(4, seed=5)
    core = env.unwrapped.core
    agent = SidesAgent(lambda o: rng.choice([-1.0, 1.0], size=(len(o), 8)), hold=40)
    agent.bind(env)
    tally = Tally()
    for k in range(60):
        action = agent.act(obs, env.single_action_space)
        pre = PreStep.capture(core, action, 4)
        fd = pre.fd() if k % 10 == 0 else None
        obs, _, term, trunc, info = env.step(action)
        tally.add(k, pre, step_info(info, np.asarray(term) | np.asarray(trunc)), fd)
    env.close()
    assert_certified(tally)


def test_the_shipped_agent_loads_and_resolves_by_its_path():
    """``agents/pretrained/crowd_sides`` loads, with the env settings of path-steer, and
    ``train.evaluate`` takes its folder as a controller."""
    from train.evaluate import resolve_controller

    path = pretrained_path(CROWD, "sides")
    assert is_sides(path)
    record = json.loads((path / "agent.json").read_text())
    agent = load_sides(path)
    resolved, kwargs, layer = resolve_controller(str(path), CROWD, 0)
    assert isinstance(resolved, SidesAgent) and layer is None
    assert kwargs == dict(KWARGS) and resolved.hold == record["hold"]
    env, obs, _ = crowd(16)
    sides = agent.selector(obs)
    assert sides.shape == (16, 8) and set(np.unique(sides)) <= {-1.0, 0.0, 1.0}
    # the stored weights and margin, and no push for a swap robot
    np.testing.assert_array_equal(sides, SideMLP(**record["mlp"]).sides(obs))
    assert not sides[swap_robots(obs)].any()
    env.close()
    with pytest.raises(ValueError, match="no side-selector"):
        load_sides(pretrained_path(CROWD, "projected"))


def test_the_left_rule_pushes_every_deranged_robot_left_and_no_swap_robot():
    """``--rule left``: +1 for each robot whose goal is not its antipode, 0 for the others
    (the swap layouts' robots), on a batch that holds both layouts."""
    env, obs, _ = crowd(64)
    core = env.unwrapped.core
    p = core.task.positions(core.q)
    swap = np.linalg.norm(np.asarray(core.task.goal) + p, axis=-1) < 1e-9
    env.close()
    assert swap.all(axis=1).any() and (~swap).all(axis=1).any()
    np.testing.assert_array_equal(fixed_sides("left")(obs), np.where(swap, 0.0, 1.0))
    with pytest.raises(ValueError, match="unknown side rule"):
        fixed_sides("up")


def test_the_agent_refuses_another_env():
    env = gym.make_vec(
        "rmp_gym/MultiRobotGoalReaching-v0", num_envs=1, vectorization_mode="vector_entry_point"
    )
    with pytest.raises(ValueError, match="acts in"):
        SidesAgent(lambda o: 0, hold=1).check_env(env)
    env.close()
    with pytest.raises(ValueError, match="hold"):
        SidesAgent(lambda o: 0, hold=-1)


def test_the_training_command_runs_end_to_end(tmp_path):
    """A tiny run: data, fit, agent.json; the agent it writes loads and acts."""
    pytest.importorskip("torch")
    from train import sides

    out = tmp_path / "run"
    args = ["--out", str(out), "--episodes", "3", "--patterns", "2", "--success-episodes", "1"]
    sides.main(args + ["--epochs", "5", "--hidden", "4"])
    data = np.load(out / "data.npz")
    record = json.loads((out / "agent.json").read_text())
    assert record["kind"] == "sides" and record["training"]["episodes"] == 3
    assert len(data["success"]) == 3 + 2 * (record["training"]["path_steer_failures"] + 1)
    agent = load_sides(out)
    env, obs, _ = crowd(2)
    agent.bind(env)
    assert agent.act(obs, env.single_action_space).shape == (2, 16)
    env.close()
    with pytest.raises(SystemExit):
        sides.main(["--out", str(out), "--seed", "777000"])
