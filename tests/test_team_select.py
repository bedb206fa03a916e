"""The crowd's held team selector (``agents.team_select``, ``train.team_select``): its actions
are the held choice's (a pull across the velocity, a push for the first steps on the
derangement robots only), its features do not change when the ring is turned, its rollouts
keep the certificate, and the training command writes an agent that acts as its training
rollouts did."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401
from agents.sides import BLOCK, robot_blocks, swap_robots
from agents.team_select import (
    TeamSelectAgent,
    load_team_select,
    push_directions,
    team_actions,
    team_features,
)
from train import team_select
from train.evaluate import evaluate_controller
from train.team_select import CATALOGUE, ENV_ID, ENV_KWARGS

SMALL = {"num_robots": 5}  # the fewest with 4 neighbours each (agents.sides.BLOCK)


def make_vec(n, **kwargs):
    return gym.make_vec(
        ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **ENV_KWARGS, **kwargs
    )


def spread_agent(obs, seed=0) -> TeamSelectAgent:
    """Random weights normalised on ``obs``, so that different starts pick different
    choices."""
    f = team_features(obs)
    rng = np.random.default_rng(seed)
    c = len(CATALOGUE)
    layers = [(rng.normal(size=(8, f.shape[1])), rng.normal(size=8))]
    layers.append((3 * rng.normal(size=(c, 8)), rng.normal(size=c)))
    mean, std = f.mean(axis=0), f.std(axis=0) + 1e-6
    return TeamSelectAgent(CATALOGUE, mean, std, layers, 0.0, obs.shape[1], "success")


def test_the_agent_holds_its_choice_and_its_start_pushes():
    env = make_vec(24, **SMALL)
    obs, _ = env.reset(seed=5)
    agent = spread_agent(obs, seed=4)
    rows = np.asarray(CATALOGUE)[agent.select(obs)]
    pushed = (rows[:, 1] != 0) & ~swap_robots(obs).all(axis=1)
    assert len({tuple(r) for r in rows}) >= 3 and pushed.any()  # pushes on derangements too
    push = push_directions(obs)
    for step in range(90):  # past the pushes' 80 steps
        action = agent.act(obs, env.single_action_space)
        np.testing.assert_array_equal(action, team_actions(obs, rows, step, push))
        obs, *_ = env.step(action)
    env.close()


def test_team_actions_pull_across_the_velocity_and_push_only_at_first():
    rng = np.random.default_rng(0)
    B, N = 64, 8
    obs = rng.normal(scale=2.0, size=(B, N * BLOCK + 2)).astype(np.float32)
    b = robot_blocks(obs)
    v = b[..., 4:6]
    pull = team_actions(obs, np.tile([0.3, 0.0, 0.0], (B, 1)), 0, np.zeros((B, N, 2)))
    pull = pull.reshape(B, N, 2)
    # |k| = 0.3 keeps the pull inside the box: it is exactly across the velocity
    np.testing.assert_allclose(np.einsum("bni,bni->bn", pull, v), 0.0, atol=1e-5)
    push = push_directions(obs)
    rows = np.tile([0.0, 1.0, 10.0], (B, 1))
    np.testing.assert_allclose(team_actions(obs, rows, 9, push), push.reshape(B, -1), atol=1e-7)
    assert not team_actions(obs, rows, 10, push).any()
    big = team_actions(obs, np.tile([-50.0, 1.0, 10.0], (B, 1)), 0, push)
    assert np.abs(big).max() <= 1.0  # clipped to the action box


def test_swap_robots_are_never_pushed():
    env = make_vec(64)
    obs, _ = env.reset(seed=3)
    env.close()
    swap = swap_robots(obs)
    assert swap.any() and (~swap).any()  # both layouts in the draw
    push = push_directions(obs)
    assert not push[swap].any()
    np.testing.assert_allclose(np.linalg.norm(push[~swap], axis=-1), 1.0, atol=1e-6)


def test_team_features_do_not_change_when_the_ring_is_turned():
    env = make_vec(16)
    obs, _ = env.reset(seed=7)
    env.close()
    angle = 0.7
    R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    b = robot_blocks(obs).astype(float)
    pairs = b.reshape(*b.shape[:2], -1, 2) @ R.T  # a block is 2-vectors only
    turned = np.concatenate([pairs.reshape(len(obs), -1), obs[:, -2:]], axis=1)
    np.testing.assert_allclose(team_features(turned), team_features(obs), atol=1e-4)


def test_the_training_command_writes_agents_that_act_as_its_rollouts(tmp_path, monkeypatch):
    """A tiny run (three choices, 6 episodes of 5 robots, 30 s) writes an agent; the hand
    rule of each choice, evaluated by ``train.evaluate`` on the training episodes, succeeds
    exactly where that choice's training rollouts did, and no rollout raised V or
    collided."""
    short = dict(ENV_KWARGS, **SMALL, max_episode_steps=600)
    monkeypatch.setattr(team_select, "ENV_KWARGS", short)
    monkeypatch.setattr(team_select, "CATALOGUE", CATALOGUE[:1] + CATALOGUE[3:5])
    monkeypatch.setattr("train.route_select.FIT_STEPS", 50)
    args = ["--out", str(tmp_path), "--episodes", "6", "--chunk", "6", "--folds", "2"]
    team_select.main([*args, "--hidden", "4"])
    agent = load_team_select(tmp_path)
    assert agent.choices.shape == (3, 3)
    assert agent.record["rollouts_rises"] == 0 and agent.record["rollouts_collisions"] == 0
    data = np.load(tmp_path / "data_0.npz")
    success, seed = data["success"].astype(bool), int(data["settings"][1])
    assert success.any() and not success.all()  # the check below can tell outcomes apart
    extra = dict(SMALL, max_episode_steps=600)
    for j in range(3):  # the pull, the push (on derangements) and path-steer, each held
        rule = team_select.fixed_rule(j, tmp_path / f"fixed{j}")
        row = evaluate_controller(str(rule), ENV_ID, 6, seed, extra)
        got = row["per_episode"]
        np.testing.assert_array_equal(np.asarray(got["success"], bool), success[:, j])
        when = np.where(success[:, j], data["time"][:, j], np.nan)  # s, NaN where not solved
        np.testing.assert_allclose(np.asarray(got["time_to_goal"], float), when, rtol=1e-12)
    with pytest.raises(SystemExit):
        team_select.main(["--out", str(tmp_path / "bad"), "--fixed", "3"])


def test_a_rejected_batch_leaves_the_agent_as_it_was():
    env = make_vec(4, **SMALL)
    obs, _ = env.reset(seed=1)
    env.close()
    agent = spread_agent(obs, seed=4)
    agent.act(obs, None)
    choice, steps = agent.choice.copy(), agent.steps.copy()
    bad = np.zeros((3, obs.shape[1] + 5), np.float32)  # another width, at t = 0
    bad[:, -1] = 1.0
    with pytest.raises(ValueError, match=rf"fitted on observations \(B, {obs.shape[1]}\)"):
        agent.act(bad, None)
    np.testing.assert_array_equal(agent.choice, choice)
    np.testing.assert_array_equal(agent.steps, steps)
    with pytest.raises(ValueError, match="acts in rmp_gym/MultiRobotCrowd-v0 only"):
        from train.evaluate import resolve_controller

        resolve_controller("team-select", "rmp_gym/ClutteredGoalReaching2D-v0", 0)


def test_a_saved_agent_of_another_kind_or_shape_is_refused(tmp_path):
    (tmp_path / "agent.json").write_text('{"kind": "route-select"}')
    with pytest.raises(ValueError, match="not a team-select agent"):
        load_team_select(tmp_path)
    (tmp_path / "agent.json").write_text('{"kind": "team-select", "choices": [[0, 0, 0]]}')
    with pytest.raises(ValueError, match="without"):
        load_team_select(tmp_path)
    layers = [(np.zeros((len(CATALOGUE), 13)), np.zeros(len(CATALOGUE)))]
    with pytest.raises(ValueError, match="reads 13 features"):
        TeamSelectAgent(CATALOGUE, np.zeros(12), np.ones(12), layers, 0.0, 178, "success")


def test_a_fixed_rule_holds_its_choice_everywhere(tmp_path):
    team_select.main(["--out", str(tmp_path), "--fixed", "3"])
    agent = load_team_select(tmp_path)
    env = make_vec(12)
    obs, _ = env.reset(seed=11)
    env.close()
    assert (agent.select(obs) == 3).all()
    with pytest.raises(ValueError, match="choice must lie in"):
        team_select.fixed_rule(len(CATALOGUE), tmp_path)


def test_the_shipped_agent_is_the_team_select_controller():
    from agents import pretrained_path
    from train.evaluate import resolve_controller

    agent = load_team_select(pretrained_path(ENV_ID, "team_select"))
    np.testing.assert_array_equal(agent.choices, np.asarray(CATALOGUE))
    assert agent.record["trainer"] == "train.team_select"
    assert agent.record["training_episodes"] == 1024
    by_name, kwargs, layer = resolve_controller("team-select", ENV_ID, 0)
    assert kwargs == dict(ENV_KWARGS, projection=True) and layer is None
    env = make_vec(32)
    obs, _ = env.reset(seed=2)
    env.close()
    np.testing.assert_array_equal(by_name.select(obs), agent.select(obs))
    small = make_vec(1, **SMALL)  # trained on 8 robots: refused for 5
    with pytest.raises(ValueError, match="fitted on observations of 178 entries"):
        agent.check_env(small)
    small.close()
