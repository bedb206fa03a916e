"""The held route selector (``agents.route_select``, ``train.route_select``): it holds the
choice it selects from each episode's first observation, its actions keep the certificate,
the shipped agent loads and evaluates by name, and the training command runs end to end."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import rmp_gym  # noqa: F401
from agents import pretrained_path
from agents.route_select import (
    ENV_ID,
    ENV_KWARGS,
    RouteSelectAgent,
    features,
    held_actions,
    load_route_select,
    observation_layout,
)
from rmp_gym.observations import time_features
from rmp_gym.sim import lyapunov_rose
from train import route_select
from train.route_select import CATALOGUE

SMALL = {"num_obstacles": 4}  # the preset with fewer discs: cheaper resets, same spaces


def make_vec(n, **kwargs):
    return gym.make_vec(
        ENV_ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        autoreset_mode=AutoresetMode.SAME_STEP,
        **ENV_KWARGS,
        **SMALL,
        **kwargs,
    )


def spread_agent(seed=0, margin=0.0, output="success") -> RouteSelectAgent:
    """An agent with random weights, normalised on some starts, so that different starts pick
    different choices (the shipped one switches from path-steer rarely)."""
    env = make_vec(32)
    obs = env.reset(seed=1000 + seed)[0]
    env.close()
    f = features(obs)
    rng = np.random.default_rng(seed)
    c = len(CATALOGUE)
    layers = [(rng.normal(size=(8, f.shape[1])), rng.normal(size=8))]
    layers.append((3 * rng.normal(size=(c, 8)), rng.normal(size=c)))
    mean, std = f.mean(axis=0), f.std(axis=0) + 1e-6
    return RouteSelectAgent(CATALOGUE, mean, std, layers, margin, obs.shape[1], output)


def shipped():
    return load_route_select(pretrained_path(ENV_ID, "route_select"))


# -- the held choice -----------------------------------------------------------------------
def test_the_agent_holds_the_choice_it_selects_at_the_first_step():
    """Every action of a rollout is the selected choice's held action at that step (the
    field always, the turn for the first ``hold`` steps; ``held_actions``, as the training
    rollouts apply it too), the selection made from the observation at t = 0 alone."""
    agent = spread_agent()
    env = make_vec(16)
    obs, _ = env.reset(seed=3)
    space = env.single_action_space
    chosen = agent.select(obs)
    assert len(set(chosen.tolist())) >= 3  # the check sees several choices, path-steer's too
    steps = int(max(row[2] for row in CATALOGUE if row[2] < 1200)) + 5
    rows = np.asarray(CATALOGUE)[chosen]
    for step in range(steps):
        action = agent.act(obs, space)
        turn = np.where(step < rows[:, 2], rows[:, 1], 0.0)
        expected = np.stack([rows[:, 0], turn], axis=1).astype(np.float32)
        np.testing.assert_array_equal(held_actions(rows, step), expected)
        np.testing.assert_array_equal(action, expected, err_msg=f"step {step}")
        obs, _, term, trunc, _ = env.step(action)
        assert not (term | trunc).any()  # no new episode within the check
    env.close()


def test_a_fresh_episode_gets_a_fresh_choice_and_only_it():
    """In a batch where one slot starts a new episode (its phase is exactly t = 0), that slot
    alone is chosen anew and its hold counted from zero; the others keep theirs."""
    agent = spread_agent()
    env = make_vec(8)
    first, _ = env.reset(seed=5)
    space = env.single_action_space
    agent.act(first, space)
    held = agent.choice.copy()
    obs, _ = env.reset(seed=6)  # other episodes: their t = 0 observations
    later = obs.copy()
    phase = observation_layout(obs.shape[1])["phase"]
    later[:, phase] = time_features(np.full(len(obs), 2.0))  # t = 2 s: under way
    later[3] = obs[3]  # slot 3 starts a new episode
    agent.act(later, space)
    np.testing.assert_array_equal(np.delete(agent.choice, 3), np.delete(held, 3))
    assert agent.choice[3] == agent.select(obs[3:4])[0]
    assert agent.steps[3] == 1 and np.all(np.delete(agent.steps, 3) == 2)
    env.close()


def test_no_later_control_period_looks_like_a_fresh_episode():
    """The claim behind ``FRESH_TOL``: within the time limit no t = n·dt > 0 has a phase
    within the tolerance of t = 0's."""
    from agents.route_select import FRESH_TOL

    t = 0.05 * np.arange(1, 1201)
    gap = np.max(np.abs(time_features(t) - [0.0, 1.0]), axis=1)
    assert gap.min() > 100 * FRESH_TOL


@pytest.mark.parametrize("output", ["success", "policy"])
def test_margin_keeps_path_steer_unless_another_choice_is_clearly_better(output):
    agent = spread_agent(output=output)
    env = make_vec(16)
    obs, _ = env.reset(seed=3)
    p = agent.probabilities(obs)
    if output == "policy":  # a softmax over the choices
        np.testing.assert_allclose(p.sum(axis=1), 1.0, rtol=1e-12)
    gain = p.max(axis=1) - p[:, 0]
    for margin in (0.0, float(np.median(gain)), 1.0):
        agent.margin = margin
        chosen = agent.select(obs)
        np.testing.assert_array_equal(chosen != 0, gain > margin)
        switched = chosen != 0
        np.testing.assert_array_equal(chosen[switched], p[switched].argmax(axis=1))
    env.close()


def test_the_agent_refuses_an_episode_already_under_way_and_other_envs():
    agent = spread_agent()
    env = make_vec(4)
    obs, _ = env.reset(seed=1)
    obs, *_ = env.step(np.zeros((4, 2), np.float32))
    with pytest.raises(ValueError, match="first observation"):
        agent.act(obs, env.single_action_space)
    with pytest.raises(ValueError, match="route-select needs the env keywords"):
        agent.check_env(gym.make_vec(ENV_ID, num_envs=1, vectorization_mode="vector_entry_point"))
    with pytest.raises(ValueError, match="choice 0 must be path-steer"):
        RouteSelectAgent(
            CATALOGUE[1:], agent.mean, agent.std, agent.layers, 0.0, agent.obs_dim, "success"
        )
    env.close()


def test_the_agent_refuses_observations_of_another_width():
    """Fitted on the 4 nearest obstacles, it refuses an env that observes 2 (a clear error
    from ``check_env`` and from ``act``, before any state changes)."""
    agent = spread_agent()
    env = make_vec(2, num_nearest=2)
    obs, _ = env.reset(seed=1)
    assert agent.obs_dim == obs.shape[1] + 6
    with pytest.raises(ValueError, match=f"fitted on observations of {agent.obs_dim} entries"):
        agent.check_env(env)
    with pytest.raises(ValueError, match=rf"fitted on observations \(B, {agent.obs_dim}\)"):
        agent.act(obs, env.single_action_space)
    assert len(agent.choice) == 0
    env.close()


# -- the certificate -----------------------------------------------------------------------
@pytest.mark.parametrize("which", ["shipped", "spread"])
def test_the_agents_actions_keep_the_certificate(which):
    """Its actions in the projected env: V never rises beyond 1e-9·max(1, |V|), the rate
    bound holds at every step's start, nothing collides."""
    from certificate_checks import step_info

    agent = shipped() if which == "shipped" else spread_agent(1)
    env = make_vec(8, projection=True)
    obs, info = env.reset(seed=21)
    for _ in range(150):
        v = np.asarray(info["lyapunov"], dtype=float).copy()
        obs, _, term, trunc, info = env.step(agent.act(obs, env.single_action_space))
        s = step_info(info, term | trunc)
        assert not lyapunov_rose(v, s["lyapunov"]).any()
        assert np.all(s["lyapunov_rate"] <= s["lyapunov_rate_bound"] + 1e-9)
        assert not np.any(s["collision"])
    env.close()


# -- the shipped agent -----------------------------------------------------------------------
def test_the_shipped_agent_loads_and_is_the_route_select_controller(tmp_path):
    from train.evaluate import resolve_controller

    agent = shipped()
    np.testing.assert_array_equal(agent.choices, np.asarray(CATALOGUE))
    assert agent.record["trainer"] == "train.route_select"
    assert agent.output == agent.record["output"] == "policy"  # the loss the docs describe
    by_name, kwargs, layer = resolve_controller("route-select", ENV_ID, 0)
    assert kwargs == dict(ENV_KWARGS, projection=True) and layer is None
    env = make_vec(16)
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(by_name.probabilities(obs), agent.probabilities(obs))
    agent.margin = 0.123  # a margin other than any default
    again = load_route_select(agent.save(tmp_path / "copy"))
    np.testing.assert_array_equal(again.probabilities(obs), agent.probabilities(obs))
    np.testing.assert_array_equal(again.select(obs), agent.select(obs))
    assert again.margin == 0.123
    (tmp_path / "copy" / "agent.json").write_text(json.dumps({"kind": "decentralized"}))
    with pytest.raises(ValueError, match="not a route-select agent"):
        load_route_select(tmp_path / "copy")
    env.close()


def test_features_do_not_change_when_the_arena_is_turned():
    """The features read lengths, distances and angles between directions only: turning
    every vector of the observation by 90° leaves them as they were."""
    env = make_vec(6)
    obs, _ = env.reset(seed=9)
    lay = observation_layout(obs.shape[1])
    turned = obs.astype(float).copy()
    k = (lay["walls"].start - 6) // 3
    pairs = [2, 4] + [6 + 3 * j for j in range(k)]
    pairs += [lay["fields"] + 3 * j + 1 for j in range(3)]
    for i in pairs:
        turned[:, i], turned[:, i + 1] = -obs[:, i + 1], obs[:, i]
    np.testing.assert_allclose(features(turned), features(obs), atol=1e-6)
    env.close()


# -- the training command --------------------------------------------------------------------
def test_outcome_counts_and_the_margin_rule():
    success = np.array([[1, 0], [0, 1], [0, 1], [1, 1], [0, 0]], dtype=bool)
    got = route_select.outcome(np.array([1, 1, 0, 1, 1]), success)
    assert got == {"success": 0.4, "won": 1, "lost": 1, "switched": 4}
    cv = {0.0: {"won": 3, "lost": 2}, 0.1: {"won": 2, "lost": 0}, 0.2: {"won": 2, "lost": 0}}
    assert route_select.best_margin(cv) == 0.2  # most net won; among equals the largest


@pytest.mark.parametrize("output", ["policy", "success"])
def test_the_fit_learns_which_choice_decides(output, monkeypatch):
    """Synthetic full feedback: on a fifth of the episodes choice 1 succeeds where the first
    feature is positive and choice 0 where it is not; on the rest both succeed, or both
    fail, at random.  The fitted MLP's best choice is right on nearly every deciding episode
    of a fresh draw (a sign slip in either loss picks the wrong one)."""
    import torch

    from agents.base import mlp_forward

    def draw(n, seed):
        rng = np.random.default_rng(seed)
        x = rng.normal(size=(n, 3))
        y = np.stack([x[:, 0] <= 0, x[:, 0] > 0], axis=1)
        tie = rng.random(n) < 0.8
        y[tie] = (rng.random(int(tie.sum())) < 0.85)[:, None]
        return x, y, ~tie

    monkeypatch.setattr(route_select, "FIT_STEPS", 300)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        layers = route_select.fit_mlp(*draw(1000, 0)[:2], 8, 0, output)
    finally:
        torch.set_num_threads(threads)
    x, y, decides = draw(2000, 1)
    best = mlp_forward(x, layers).argmax(axis=1)
    assert y[np.arange(len(y)), best][decides].mean() > 0.95


def test_the_training_command_runs_end_to_end(tmp_path, monkeypatch):
    """A tiny run (two choices, 6 episodes of the 4-disc preset) writes an agent that loads;
    a second run reuses the cached rollouts and writes the same agent (deterministic)."""
    monkeypatch.setattr(route_select, "CATALOGUE", CATALOGUE[:3])
    short = dict(ENV_KWARGS, **SMALL, max_episode_steps=300)  # 15 s episodes
    monkeypatch.setattr(route_select, "ENV_KWARGS", short)
    monkeypatch.setattr(route_select, "FIT_STEPS", 50)
    args = ["--out", str(tmp_path), "--episodes", "6", "--chunk", "3", "--folds", "2"]
    route_select.main([*args, "--hidden", "4"])
    first = json.loads((tmp_path / "agent.json").read_text())
    agent = load_route_select(tmp_path)
    assert agent.choices.shape == (3, 3) and agent.record["training_episodes"] == 6
    assert first["record"]["rollouts_rises"] == 0 and first["record"]["rollouts_collisions"] == 0

    def no_rollouts(*a, **k):
        raise AssertionError("the cached rollouts were not reused")

    monkeypatch.setattr(route_select, "rollouts", no_rollouts)
    route_select.main([*args, "--hidden", "4"])
    second = json.loads((tmp_path / "agent.json").read_text())
    for record in (first["record"], second["record"]):
        record.pop("wall_clock_s")
    assert (first["record"].pop("reused_chunks"), second["record"].pop("reused_chunks")) == (0, 2)
    assert first == second
    # other env keywords: the cached rollouts are not theirs, so they are made again
    monkeypatch.setattr(route_select, "ENV_KWARGS", dict(short, max_episode_steps=200))
    with pytest.raises(AssertionError, match="were not reused"):
        route_select.main([*args, "--hidden", "4"])


def test_rollouts_on_several_workers_are_those_of_one(tmp_path):
    """``--workers 2`` rolls the chunks out on two processes: the same episodes and outcomes
    as one process, chunk for chunk."""
    short = dict(ENV_KWARGS, **SMALL, max_episode_steps=100)  # 5 s episodes
    args = (4, 2, 3, CATALOGUE[:2], None, short)
    one, _ = route_select.training_data(tmp_path / "one", *args, workers=1)
    two, _ = route_select.training_data(tmp_path / "two", *args, workers=2)
    assert one.keys() == two.keys()
    for key in one:
        np.testing.assert_array_equal(one[key], two[key], err_msg=key)


def test_headroom_pairs_the_probe_with_the_evaluation():
    from benchmarks.headroom import share

    def row(name, success):
        return {"controller": name, "per_episode": {"success": success}}

    ps, rs = [1, 0, 0, 1], [1, 1, 0, 1]
    evaluation = {"results": [row("route-select", rs), row("path-steer", ps)]}
    probe = [
        {"action": "(0, 0, 0)", "per_episode": ps},
        {"action": "(0.666667, 0, 0)", "per_episode": [0, 1, 1, 0]},
        {"action": "best per episode", "per_episode": [1, 1, 1, 1]},
    ]
    r = share(evaluation, probe, "route-select")
    assert (r["net"], r["headroom"], r["share"]) == (1, 2, 0.5)
    probe[0]["per_episode"] = [1, 0, 1, 0]  # other episodes: path-steer's outcomes differ
    with pytest.raises(ValueError, match="not the same episodes"):
        share(evaluation, probe, "route-select")
    probe[0]["per_episode"] = ps
    with pytest.raises(ValueError, match="no controller 'ppo'"):
        share(evaluation, probe, "ppo")
    evaluation["results"][1]["per_episode"]["start"] = ["a", "b", "c", "d"]
    probe[0]["start"] = ["a", "b", "c", "d"]
    assert share(evaluation, probe, "route-select")["net"] == 1
    probe[0]["start"] = ["a", "b", "c", "e"]
    with pytest.raises(ValueError, match="start elsewhere"):
        share(evaluation, probe, "route-select")
    for bad in ([], probe[:1], [probe[-1], probe[0]]):  # not a catalogue probe's rows
        with pytest.raises(ValueError, match="not a route_probe --catalogue output"):
            share(evaluation, bad, "route-select")


def test_headroom_pools_several_draws(tmp_path, capsys):
    """``--eval A B --probe PA PB``: each draw reported, then their episodes joined (net
    episodes and headroom add up); a probe file short of the evaluations is a usage error."""
    from benchmarks import headroom

    def row(name, success):
        return {"controller": name, "per_episode": {"success": success}}

    def draw(name, ps, rs, best):
        ev, pr = tmp_path / f"{name}.json", tmp_path / f"{name}_probe.json"
        ev.write_text(json.dumps({"results": [row("route-select", rs), row("path-steer", ps)]}))
        rows = [{"action": "(0, 0, 0)", "per_episode": ps}]
        pr.write_text(json.dumps(rows + [{"action": "best per episode", "per_episode": best}]))
        return str(ev), str(pr)

    a = draw("a", [1, 0, 0, 1], [1, 1, 0, 1], [1, 1, 1, 1])  # net 1 of 2
    b = draw("b", [0, 0, 1], [1, 1, 0], [1, 1, 1])  # net 1 of 2
    headroom.main(["--eval", a[0], b[0], "--probe", a[1], b[1]])
    lines = capsys.readouterr().out.splitlines()
    pooled = json.loads(lines[-2])
    assert (pooled["won"], pooled["lost"], pooled["headroom"]) == (3, 1, 4)
    assert lines[-1].startswith("pooled over 2 draws") and pooled["share"] == 0.5
    with pytest.raises(SystemExit):
        headroom.main(["--eval", a[0], b[0], "--probe", a[1]])
