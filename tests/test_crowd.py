"""``rmp_gym/MultiRobotCrowd-v0``: the preset's layouts, obstacles and deadlocks, its
calibration helpers and the robot-shared PPO policy (docs/crowd.md)."""

from __future__ import annotations

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.envs import MultiRobotGoalReachingVectorEnv, RewardParams
from rmp_gym.envs.multi_robot import PRESET_REWARDS
from rmp_gym.experiments.calibrate_crowd import classify, layout_of, run_episodes
from rmp_gym.registry import ENVS
from rmp_gym.tasks import MultiRobotGoalReaching, MultiRobotParams
from rmp_gym.tasks.multi_robot import CROWD, LAYOUTS, LayoutMix, around_disc, derangements

ID = "rmp_gym/MultiRobotCrowd-v0"


def test_one_record_with_the_preset_and_its_time_limit():
    record = ENVS[ID]
    assert dict(record.kwargs) == {"preset": "crowd"} and record.max_episode_steps == 1200
    env = gym.make(ID)
    core = env.unwrapped.core
    assert core.params == CROWD and core.num_robots == 8
    assert env.observation_space.shape == (8 * 22 + 2,) and env.action_space.shape == (16,)
    assert env.spec.max_episode_steps == 1200
    # a vector env made directly finds its own record's limit, not the default task's
    assert MultiRobotGoalReachingVectorEnv(2, preset="crowd").max_episode_steps == 1200
    assert MultiRobotGoalReachingVectorEnv(2).max_episode_steps == 2000


def test_default_task_keeps_its_sampling():
    """Today's antipodal sampling, draw for draw (tests/test_regression.py pins the env)."""
    task = MultiRobotGoalReaching(batch=1, params=MultiRobotParams(num_robots=5))
    q, qd, goal = task.sample(np.random.default_rng(4), 6)
    rng = np.random.default_rng(4)
    phase = rng.uniform(0, 2 * np.pi, 6)
    start = -task.ring(phase) + 0.2 * rng.standard_normal((6, 5, 2))
    np.testing.assert_array_equal(q, start.reshape(6, 10))
    np.testing.assert_array_equal(goal, -start)
    assert not np.any(qd)


def test_layouts_are_drawn_with_their_probabilities_and_shapes():
    task = MultiRobotGoalReaching(batch=1, params=CROWD)
    n = 600
    q, _, goal = task.sample(np.random.default_rng(0), n)
    kinds = layout_of(task, q, goal)
    share = np.bincount(kinds, minlength=3) / n
    np.testing.assert_allclose(share, CROWD.layout.probabilities, atol=0.06)
    start = task.positions(q)
    sym = kinds == LAYOUTS.index("symmetric")
    np.testing.assert_allclose(
        start[sym], np.broadcast_to(-task.ring(), start[sym].shape), atol=0.01
    )
    assert np.abs(start[sym] + task.ring()).max() > 0  # the tiny noise is there
    perm = kinds == LAYOUTS.index("permutation")
    for s, g in zip(start[perm], goal[perm]):
        match = np.all(g[:, None] == s[None], axis=2)  # goal i is the start of robot j
        assert match.sum(axis=1).tolist() == [1] * 8 and not match.diagonal().any()
    assert np.all(task.clearance(q) > CROWD.sample_margin)
    assert np.all(task.obstacle_clearance(goal) > CROWD.sample_margin)


def test_progress_is_measured_around_the_pillars():
    """With obstacles the reward's distance is the path around their enclosing disc:
    running radially into the cluster earns nothing, going around it does."""
    task = MultiRobotGoalReaching(batch=1, params=CROWD)
    center, radius = task.detour_disc()
    np.testing.assert_array_equal(center, 0.0)
    assert radius == pytest.approx(1.6 + 0.8 + 0.5)
    a, b = np.array([-5.0, 0.0]), np.array([5.0, 0.0])
    wrapped = 2 * np.sqrt(25 - radius**2) + radius * (np.pi - 2 * np.arccos(radius / 5))
    assert around_disc(a, b, radius) == pytest.approx(wrapped)
    assert around_disc(a + [0, 4.0], b + [0, 4.0], radius) == pytest.approx(10.0)  # misses it
    inside = around_disc(np.array([-1.0, 0.0]), b, radius)
    assert inside == pytest.approx(around_disc(np.array([-radius, 0.0]), b, radius))
    task.set_goals(np.tile(b, (8, 1)))
    q = np.tile(a, (1, 8))
    rim, into = np.tile([-radius, 0.0], (1, 8)), np.tile([-1.0, 0.0], (1, 8))
    # on the way to the rim the progress is less than the straight distance covered, and
    # from the rim into the cluster (a notch) there is none
    assert 0 < task.goal_distance(q)[0] - task.goal_distance(rim)[0] < 5.0 - radius
    assert task.goal_distance(into)[0] == pytest.approx(task.goal_distance(rim)[0])
    plain = MultiRobotGoalReaching(batch=1, params=MultiRobotParams(num_robots=8))
    plain.set_goals(np.tile(b, (8, 1)))
    assert plain.goal_distance(q) == pytest.approx(10.0)


def test_goal_directions_point_straight_or_along_a_tangent_of_the_disc():
    """The descent direction of the distance around the pillars: straight at the goal where
    the segment misses the disc, else along the tangent from the robot to the disc (the
    line through the robot in that direction passes the centre at exactly the radius), on
    the side of the shorter way; without obstacles, the goal offset's direction."""
    task = MultiRobotGoalReaching(batch=1, params=replace(CROWD, num_robots=3))
    _, radius = task.detour_disc()
    goals = np.array([[5.0, 0.0], [5.0, 4.0], [5.0, 0.0]])
    task.set_goals(goals)
    p = np.array([[-5.0, 0.5], [-5.0, 4.0], [-5.0, -0.5]])
    d = task.goal_directions(p.reshape(1, 6))[0]
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(d[1], [1.0, 0.0], atol=1e-8)  # misses the disc
    cross = p[:, 0] * d[:, 1] - p[:, 1] * d[:, 0]
    np.testing.assert_allclose(np.abs(cross[[0, 2]]), radius, rtol=1e-6)
    assert d[0, 1] > 0 > d[2, 1]  # above the axis over the top, below it underneath
    plain = MultiRobotGoalReaching(batch=1, params=MultiRobotParams(num_robots=3))
    plain.set_goals(goals)
    offset = goals - p
    expected = offset / np.linalg.norm(offset, axis=1, keepdims=True)
    np.testing.assert_allclose(plain.goal_directions(p.reshape(1, 6))[0], expected, atol=1e-8)


def test_derangements_have_no_fixed_points():
    perms = derangements(np.random.default_rng(1), 200, 5)
    assert np.all(np.sort(perms, axis=1) == np.arange(5))
    assert not np.any(perms == np.arange(5))
    assert len({tuple(p) for p in perms}) > 30  # of the 44 derangements of 5


def test_obstacles_are_leaves_and_part_of_the_clearance():
    task = MultiRobotGoalReaching(batch=1, params=CROWD)
    assert {f"obstacle{k}" for k in range(4)} <= set(task.tree.leaves)
    q = -task.ring().reshape(1, -1)
    q[0, :2] = [1.6 + 1.2, 0.0]  # 1.2 from a pillar's centre: 0.1 inside its safety distance
    np.testing.assert_allclose(task.obstacle_clearance(q), -0.1, atol=1e-12)
    assert task.clearance(q)[0] == pytest.approx(-0.1)
    env = gym.make(ID)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="obstacle"):
        env.reset(options={"start": task.positions(q)[0]})
    with pytest.raises(ValueError, match="goal is inside an obstacle"):
        env.reset(options={"goal": np.zeros((8, 2)) + [1.6, 0.0]})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"preset": "jam"}, "unknown preset"),
        ({"dynamics": "robotarium"}, "no Robotarium profile"),
        ({"reward": {"bonus": 1.0}}, "unknown reward fields"),
        ({"reward": {"time_cost": float("nan")}}, "finite"),
        ({"reward": 3.0}, "RewardParams"),
    ],
)
def test_bad_preset_arguments_raise_at_make_time(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ID, **kwargs)


@pytest.mark.parametrize(
    "mix",
    [
        {"antipodal": 0.5},
        {"antipodal": 0.5, "symmetric": 0.6, "permutation": -0.1},
        {"symmetric_noise": -1.0},
    ],
)
def test_bad_layout_mixes_raise(mix):
    with pytest.raises(ValueError):
        LayoutMix(**mix)


@pytest.mark.parametrize("change", [{"obstacles": ((0.0, 0.0, -1.0),)}, {"radius": 0.0}])
def test_bad_obstacles_or_radius_raise(change):
    with pytest.raises(ValueError, match="|".join(change)):
        replace(CROWD, **change)


def test_preset_reward_and_its_overrides():
    core = gym.make(ID).unwrapped.core
    assert (
        core.reward_params
        == PRESET_REWARDS["crowd"]
        == RewardParams(time_cost=0.02, success_bonus=10.0)
    )
    core = gym.make(ID, reward={"success_bonus": 30.0}).unwrapped.core
    assert core.reward_params == RewardParams(time_cost=0.02, success_bonus=30.0)
    assert core.params == CROWD
    plain = gym.make("rmp_gym/MultiRobotGoalReaching-v0", reward={"time_cost": 0.5})
    assert plain.unwrapped.core.reward_params == RewardParams(time_cost=0.5)


def test_gds_deadlocks_on_the_symmetric_swap_and_spiral_does_not():
    """The premise of the preset: at rest no nominal (and no action) can leave a critical
    point of the root potential; the spiral's swirl avoids coming to rest there."""
    start = (-MultiRobotGoalReaching(batch=1, params=CROWD).ring()).copy()
    start += 1e-3 * np.random.default_rng(0).standard_normal(start.shape)
    ends = {}
    for nominal in ("gds", "spiral"):
        env = gym.make(ID, nominal=nominal)
        _, info = env.reset(seed=0, options={"start": start})
        v0 = info["lyapunov"]
        for _ in range(1200):  # the time limit, 60 s
            _, _, term, trunc, info = env.step(np.zeros(16, np.float32))
            assert info["lyapunov"] <= v0 + 1e-9 * max(1.0, abs(v0)) and not info["collision"]
            v0 = info["lyapunov"]
            if term:
                break
        ends[nominal] = (term, info)
    term, info = ends["gds"]
    assert not term and np.linalg.norm(info["velocity"], axis=1).max() < 0.02
    task = env.unwrapped.task
    d = np.linalg.norm(info["position"][:, None] - CROWD.obstacle_centers, axis=-1)
    assert (d - CROWD.obstacle_distances).min() < 0.6  # resting against the pillars
    assert ends["spiral"][0] and ends["spiral"][1]["is_success"]
    assert task.num_robots == 8


def test_calibration_helpers():
    env = gym.make_vec(
        ID, num_envs=6, vectorization_mode="vector_entry_point", nominal="gds", max_episode_steps=40
    )
    run = run_episodes(env, lambda obs, shape: np.zeros(shape, np.float32), seed=3)
    assert not run["success"].any() and run["v_rises"].sum() == 0
    labels = classify(env.unwrapped.task, run)
    assert set(labels) == {"moving"}  # after 2 s every robot is still on its way
    run["qd"][:] = 0.0
    run["v_drop"][:] = 0.0
    run["q"][0] = run["start"][0]
    run["q"][0, :2] = [1.6 + 1.5, 0.0]  # robot 0 rests against a pillar, away from its goal
    labels = classify(env.unwrapped.task, run)
    assert labels[0] == "deadlock/obstacle"


def test_render_shows_the_pillars(tmp_path):
    env = gym.make(ID, render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (640, 512, 3)
    scene = env.unwrapped.core.scene(0)
    assert len(scene.obstacles) == 4 and scene.obstacles[0] == ((1.6, 0.0), pytest.approx(0.8))
    assert "crowd" in scene.title
    from PIL import Image

    Image.fromarray(frame).save(tmp_path / "crowd.png")


def test_shared_robot_policy_is_the_same_controller_for_every_robot():
    """Permuting the robots' observation blocks permutes their actions; the value is
    invariant."""
    pytest.importorskip("stable_baselines3")  # the train extra
    import torch
    from stable_baselines3 import PPO

    from agents.policies import SharedRobotPolicy
    from train.ppo import make_vec

    venv = make_vec(ID, 2, {"num_robots": 3}, seed=0)
    model = PPO(
        SharedRobotPolicy,
        venv,
        n_steps=8,
        batch_size=8,
        device="cpu",
        seed=0,
        policy_kwargs={"num_robots": 3, "per_robot": 14, "hidden": [16]},
    )
    policy = model.policy
    obs = torch.randn(4, 3 * 14 + 2)
    perm = [2, 0, 1]
    swapped = torch.cat([obs[:, :42].reshape(4, 3, 14)[:, perm].reshape(4, 42), obs[:, 42:]], 1)
    with torch.no_grad():
        a = policy.get_distribution(obs).distribution.mean.reshape(4, 3, 2)
        b = policy.get_distribution(swapped).distribution.mean.reshape(4, 3, 2)
        torch.testing.assert_close(b, a[:, perm])
        torch.testing.assert_close(policy.predict_values(obs), policy.predict_values(swapped))
    assert sum(p.numel() for p in policy.action_net.parameters()) == 16 * 2 + 2


def test_crowd_config_trains_a_loadable_shared_policy_agent(tmp_path):
    """train/configs/crowd.toml, shrunk: train.ppo builds the shared policy from the env's
    layout, and the saved agent loads and acts for every robot."""
    pytest.importorskip("stable_baselines3")  # the train extra
    from agents import load_agent
    from agents.policies import SharedRobotPolicy
    from train import ppo

    cfg = ppo.load_config("train/configs/crowd.toml")
    cfg.update(total_timesteps=128, num_envs=2)
    cfg["env_kwargs"]["num_robots"] = 3
    cfg["ppo"].update(n_steps=64, batch_size=64, n_epochs=1)
    cfg["eval"] = {"freq": 10**9, "episodes": 2}
    ppo.train(cfg, 0, tmp_path, progress_bar=False)
    agent = load_agent(tmp_path)
    assert isinstance(agent.model.policy, SharedRobotPolicy)
    assert agent.env_kwargs["reward"]["success_bonus"] == 20.0
    env = gym.make_vec(ID, num_envs=2, vectorization_mode="vector_entry_point", **agent.env_kwargs)
    obs, _ = env.reset(seed=0)
    action = agent.act(obs, env.single_action_space)
    assert action.shape == (2, 6) and np.all(np.abs(action) <= 1)
