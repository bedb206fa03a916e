"""The cluttered preset: per-instance layouts, sampling, observation, the ``obstacles`` reset
option and bad input (rejected with a clear error, nothing changed)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import rmp_gym  # noqa: F401
from rmp_gym.sim import Simulator
from rmp_gym.tasks import ClutteredGoalReaching2D, ClutteredParams

ID = "rmp_gym/ClutteredGoalReaching2D-v0"
LAYOUT = np.array([[0.0, 0.0, 1.0], [3.0, 3.0, 0.5], [-3.0, 2.0, 0.8]])


def make_vec(n=3, **kwargs):
    kwargs.setdefault("autoreset_mode", AutoresetMode.SAME_STEP)  # final_info in the step
    return gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def state(env):
    core = env.unwrapped.core
    arrays = (core.q, core.qd, core.t, core.V, core.steps, core.task.goal, core.task.obstacles)
    return tuple(a.copy() for a in arrays)


def assert_same(a, b):
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


# -- sampling ----------------------------------------------------------------------------------
def test_sampled_layouts_starts_and_goals_meet_their_conditions():
    task = ClutteredGoalReaching2D(batch=1)
    p = task.params
    rng = np.random.default_rng(0)
    layout = task.sample_layouts(rng, 200)
    r = layout[..., 2]
    assert r.min() >= p.radius_range[0] and r.max() <= p.radius_range[1]
    c = layout[..., :2]
    gaps = np.linalg.norm(c[:, :, None] - c[:, None], axis=3) - r[:, :, None] - r[:, None]
    gaps[:, np.arange(p.num_obstacles), np.arange(p.num_obstacles)] = np.inf
    assert gaps.min() >= p.obstacle_gap  # the free space is connected
    assert (p.arena - np.abs(c).max(axis=2) - r).min() >= p.obstacle_gap
    start, vel, goal = task.sample_episodes(rng, layout)
    assert start.shape == vel.shape == (200, 2) and goal.shape == (200, 1, 2)
    both = np.stack([start, goal[:, 0]], axis=1)
    assert task.layout_clearance(layout, both).min() > p.sample_margin
    assert np.linalg.norm(start - goal[:, 0], axis=1).min() >= p.min_start_goal_distance
    assert task.blocked(layout, start, goal[:, 0]).all()
    assert np.abs(vel).max() <= p.max_start_speed


def test_blocked_segment():
    task = ClutteredGoalReaching2D(batch=1, params=ClutteredParams(num_obstacles=3))
    lay = LAYOUT[None].repeat(3, axis=0)
    start = np.array([[-4.0, 0.0], [-4.0, -4.0], [-4.0, 1.05]])
    goal = np.array([[4.0, 0.0], [4.0, -4.0], [4.0, 1.05]])
    np.testing.assert_array_equal(task.blocked(lay, start, goal), [True, False, False])


def test_every_episode_gets_a_new_layout_and_the_tree_reads_it_in_place():
    env = gym.make(ID)
    _, a = env.reset(seed=0)
    first = env.unwrapped.task.obstacles.copy()
    env.reset()
    second = env.unwrapped.task.obstacles
    assert not np.array_equal(first, second)
    task = env.unwrapped.task
    q = np.array([[0.0, 0.0]])
    s = task.tree.leaf_states(q, np.zeros((1, 2)))["obstacles"][0][0, :, 0]
    d = np.linalg.norm(second[0, :, :2], axis=1)
    np.testing.assert_allclose(s, d / second[0, :, 2] - 1.0)


# -- reset options -----------------------------------------------------------------------------
def test_obstacles_option_sets_a_fixed_layout_and_samples_a_blocked_episode():
    env = gym.make(ID, num_obstacles=3)
    for seed in range(3):
        _, info = env.reset(seed=seed, options={"obstacles": LAYOUT})
        task = env.unwrapped.task
        np.testing.assert_array_equal(task.obstacles[0], LAYOUT)
        assert task.blocked(task.obstacles, info["position"][None], task.goal[:, 0])[0]
    _, info = env.reset(options={"obstacles": LAYOUT, "start": [-4, 0], "goal": [4, 0]})
    np.testing.assert_array_equal(info["position"], [-4, 0])
    np.testing.assert_array_equal(info["velocity"], [0, 0])
    np.testing.assert_array_equal(env.unwrapped.task.goal[0, 0], [4, 0])


def test_given_start_and_goal_keep_the_sampled_layout_clear():
    env = gym.make(ID)
    for seed in range(5):
        env.reset(seed=seed, options={"start": [0.0, 0.0], "goal": [4.0, 4.0]})
        task = env.unwrapped.task
        points = np.array([[[0.0, 0.0], [4.0, 4.0]]])
        assert task.layout_clearance(task.obstacles, points).min() >= task.params.sample_margin


def test_fixed_goal_kwarg_layouts_keep_clear_of_it():
    env = make_vec(4, goal=(4.0, -4.0))
    env.reset(seed=0)
    for _ in range(3):
        task = env.unwrapped.task
        np.testing.assert_array_equal(task.goal[:, 0], np.tile([4.0, -4.0], (4, 1)))
        assert task.layout_clearance(task.obstacles, task.goal).min() > 0
        env.reset()


def test_vector_partial_reset_changes_only_the_masked_layouts():
    env = make_vec(3, num_obstacles=3)
    env.reset(seed=0)
    env.step(np.zeros((3, 2), np.float32))
    before = state(env)
    per_env = np.stack([LAYOUT, LAYOUT + [0, 0.5, 0], LAYOUT + [0.5, 0, 0]])
    mask = np.array([False, True, False])
    env.reset(options={"reset_mask": mask, "obstacles": per_env})
    after = state(env)
    np.testing.assert_array_equal(after[-1][1], per_env[1])  # restricted to the mask
    for i in (0, 2):
        for x, y in zip(before, after):
            np.testing.assert_array_equal(x[i], y[i])


def test_autoreset_draws_a_new_layout_for_the_finished_instance_only():
    env = make_vec(2, max_episode_steps=3)
    env.reset(seed=0)
    env.step(np.zeros((2, 2), np.float32))
    env.unwrapped.core.steps[1] = 0  # instance 1 finishes later
    before = env.unwrapped.task.obstacles.copy()
    env.step(np.zeros((2, 2), np.float32))
    _, _, _, trunc, _ = env.step(np.zeros((2, 2), np.float32))
    assert trunc.tolist() == [True, False]
    after = env.unwrapped.task.obstacles
    assert not np.array_equal(before[0], after[0])
    np.testing.assert_array_equal(before[1], after[1])


# -- observation -------------------------------------------------------------------------------
def test_observation_lists_the_nearest_obstacles_first_and_the_walls():
    env = gym.make(ID, num_obstacles=3, num_nearest=2)
    obs, _ = env.reset(
        seed=0, options={"obstacles": LAYOUT, "start": [2.0, 0.5], "goal": [-4.0, -4.0]}
    )
    assert obs.shape == (12 + 3 * 2,)
    np.testing.assert_allclose(obs[:6], [2.0, 0.5, -6.0, -4.5, 0.0, 0.0], rtol=1e-6)
    # surfaces: obstacle 0 at 2.06 − 1 = 1.06, obstacle 1 at 2.69 − 0.5 = 2.19, 2 at 5.0 − 0.8
    d0, d1 = np.hypot(2.0, 0.5) - 1.0, np.hypot(1.0, 2.5) - 0.5
    np.testing.assert_allclose(obs[6:12], [-2.0, -0.5, d0, 1.0, 2.5, d1], rtol=1e-6)
    np.testing.assert_allclose(obs[12:16], [7.0, 5.5, 3.0, 4.5], rtol=1e-6)
    assert env.observation_space.contains(obs)


def test_goal_frame_observation_rotates_the_relative_vectors_only():
    """x along goal − position, y to its left: with the goal straight below the robot the
    velocity and the obstacle offsets turn by +90°; position, goal offset, distances and walls
    stay as in the world frame."""
    options = {"obstacles": LAYOUT, "start": [2.0, 0.5], "goal": [2.0, -4.0]}
    options["start_velocity"] = [0.3, -0.1]
    world, _ = gym.make(ID, num_obstacles=3, num_nearest=2).reset(seed=0, options=options)
    env = gym.make(ID, num_obstacles=3, num_nearest=2, observation_frame="goal")
    goal, _ = env.reset(seed=0, options=options)
    turn = lambda v: np.array([-v[1], v[0]])  # noqa: E731  (the world's −y is the frame's x)
    np.testing.assert_allclose(goal[4:6], turn(world[4:6]), atol=1e-6)
    np.testing.assert_allclose(goal[6:8], turn(world[6:8]), atol=1e-6)
    np.testing.assert_allclose(goal[9:11], turn(world[9:11]), atol=1e-6)
    keep = np.r_[0:4, 8, 11:18]
    np.testing.assert_array_equal(goal[keep], world[keep])
    assert env.observation_space.contains(goal)


def test_velocity_frame_observation_puts_the_velocity_on_the_x_axis():
    """Along the velocity (0.3, −0.1): the velocity reads (‖v‖, 0) and the first obstacle's
    offset turns by the same angle; at rest the frame is the goal frame."""
    options = {"obstacles": LAYOUT, "start": [2.0, 0.5], "goal": [2.0, -4.0]}
    make = lambda frame: gym.make(ID, num_obstacles=3, num_nearest=2, observation_frame=frame)  # noqa: E731
    v = np.array([0.3, -0.1])
    world, _ = make("world").reset(seed=0, options={**options, "start_velocity": v})
    obs, _ = make("velocity").reset(seed=0, options={**options, "start_velocity": v})
    np.testing.assert_allclose(obs[4:6], [np.hypot(*v), 0.0], atol=1e-6)
    c, s = v / np.hypot(*v)
    np.testing.assert_allclose(
        obs[6:8], [c * world[6] + s * world[7], c * world[7] - s * world[6]], atol=1e-6
    )
    at_rest, _ = make("velocity").reset(seed=0, options=options)
    in_goal_frame, _ = make("goal").reset(seed=0, options=options)
    np.testing.assert_array_equal(at_rest, in_goal_frame)


def test_velocity_frame_action_is_the_world_action_turned_by_the_heading():
    """From the same state, ``(along, left)`` in the velocity frame steps exactly as the
    world-frame action ``along · v̂ + left · v̂⊥``."""
    v = np.array([0.6, 0.8])
    options = {"obstacles": LAYOUT, "start": [2.0, 0.5], "goal": [-4.0, -4.0]}
    options["start_velocity"] = v
    runs = []
    for frame, action in (("velocity", [0.2, -0.7]), ("world", 0.2 * v - 0.7 * v[::-1] * [-1, 1])):
        env = gym.make(ID, num_obstacles=3, action_frame=frame)
        env.reset(seed=0, options=options)
        runs.append(env.step(np.array(action, dtype=np.float32))[0])
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-6, atol=1e-7)
    assert not np.allclose(runs[0][:6], options["start"] + [0.0] * 4)


# -- the simulator restricts per-instance layouts with the tree -----------------------------------
def test_chunked_and_halved_integration_uses_each_instances_layout():
    task = ClutteredGoalReaching2D(batch=11)
    rng = np.random.default_rng(0)
    layout = task.sample_layouts(rng, 11)
    task.set_layout(layout)
    _, _, goal = task.sample_episodes(rng, layout)
    task.goal[:] = goal
    # just outside the first obstacle, heading into it fast: the substeps must be halved
    out = np.array([1.0, 0.0])
    q = layout[:, 0, :2] + (layout[:, 0, 2:] + 0.05) * out
    qd = np.tile(-3.0 * out, (11, 1)) + 0.1 * rng.uniform(-1, 1, (11, 2))
    action = {"goal": rng.uniform(-1, 1, (11, 1, 2))}
    whole = Simulator(task.tree, 0.2, task.clearance, chunk=64).step(q, qd, 0.0, action)
    parts = Simulator(task.tree, 0.2, task.clearance, chunk=4).step(q, qd, 0.0, action)
    np.testing.assert_allclose(whole.q, parts.q, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(whole.min_clearance, parts.min_clearance, rtol=1e-12)
    assert whole.substeps.max() > 1  # some instances were halved
    own = [
        task.layout_clearance(layout[i : i + 1], whole.q[i, None, None])[0, 0] for i in range(11)
    ]
    assert np.all(whole.min_clearance <= np.array(own) + 1e-12)


# -- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"obstacles": LAYOUT, "start": [0.2, 0.0]}, "start position is inside"),
        ({"obstacles": LAYOUT, "goal": [3.0, 3.2]}, "goal is inside"),
        ({"obstacles": LAYOUT, "start": [5.5, 0.0]}, "outside the walls"),
        ({"obstacles": np.where(np.isin(LAYOUT, [3.0]), np.nan, LAYOUT)}, "finite"),
        ({"obstacles": LAYOUT[:2]}, "shape"),
        ({"obstacles": LAYOUT[:, :2]}, "shape"),
        ({"obstacles": LAYOUT * [1, 1, -1]}, "radii must be positive"),
        ({"obstacles": "three"}, "obstacles"),
        ({"start": [np.nan, 1.0]}, "finite"),
        ({"goal": [1.0, 2.0, 3.0]}, "shape"),
        ({"obstacle": LAYOUT}, "unknown reset option"),
    ],
)
@pytest.mark.parametrize("make", ["single", "vector"])
def test_bad_reset_options_raise_and_change_nothing(options, match, make):
    env = gym.make(ID, num_obstacles=3) if make == "single" else make_vec(2, num_obstacles=3)
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, np.float32))
    before = state(env)
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)
    assert_same(before, state(env))
    env.step(np.zeros(env.action_space.shape, np.float32))  # still usable


def test_a_layout_that_leaves_no_blocked_segment_is_rejected():
    env = gym.make(ID, num_obstacles=1)
    env.reset(seed=0)
    before = state(env)
    with pytest.raises(ValueError, match="could not sample"):
        env.reset(options={"obstacles": [[20.0, 20.0, 1.0]]})  # outside the arena
    assert_same(before, state(env))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_obstacles": 0}, "num_obstacles"),
        ({"num_obstacles": 2.5}, "num_obstacles"),
        ({"num_obstacles": 3, "num_nearest": 4}, "num_nearest"),
        ({"num_nearest": -1}, "num_nearest"),
        ({"goal": (7.0, 0.0)}, "goal is inside"),
        ({"params": "big"}, "params"),
        ({"reward": {"bonus": 1.0}}, "unknown reward fields"),
        ({"reward": 3.0}, "reward must be a RewardParams"),
        ({"action_frame": "body"}, "action_frame must be one of"),
        ({"observation_frame": None}, "observation_frame must be one of"),
    ],
)
def test_bad_constructor_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ID, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"radius_range": (1.0, 0.5)}, "radius_range"),
        ({"num_obstacles": 0}, "num_obstacles"),
        ({"arena": 1.0}, "do not fit"),
        ({"obstacle_gap": 0.0}, "obstacle_gap"),
    ],
)
def test_bad_params_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ClutteredParams(**kwargs)


# -- an adversary that rams the nearest obstacle -------------------------------------------------
@pytest.mark.parametrize("target", ["obstacle", "wall"])
def test_ramming_policy_keeps_the_certificate(target):
    """Full action towards the nearest obstacle's centre (or the nearest wall), from the
    observation, over many episodes: V never rises, nothing is touched, and it gets close."""
    from certificate_checks import step_info

    from rmp_gym.sim import lyapunov_rose

    env = make_vec(6)
    obs, info = env.reset(seed=4)
    closest = np.inf
    for _ in range(250):
        if target == "obstacle":
            push = obs[:, 6:8]
        else:  # walls: distances to −x, −y, +x, +y in obs[18:22] (k = 4)
            walls = obs[:, 18:22]
            side = walls.argmin(axis=1)
            push = np.zeros((6, 2))
            push[np.arange(6), side % 2] = np.where(side < 2, -1.0, 1.0)
        action = push / np.linalg.norm(push, axis=1, keepdims=True)
        v = info["lyapunov"].copy()
        obs, _, term, trunc, info = env.step(action.astype(np.float32))
        s = step_info(info, term | trunc)
        assert not lyapunov_rose(v, s["lyapunov"]).any()
        assert np.all(s["lyapunov_rate"] <= s["lyapunov_rate_bound"] + 1e-9)
        assert not np.any(s["collision"])
        closest = min(closest, float(np.min(s["min_clearance"])))
    assert 0.0 < closest < 0.3


def test_the_steering_probe_turns_across_the_velocity_and_rests_at_rest():
    from benchmarks.calibrate_cluttered import controller, steer_action

    v = np.array([[2.0, 0.0], [0.0, -0.5], [0.0, 0.0]])
    left = steer_action(v, 0.3)
    np.testing.assert_allclose(left, [[0.0, 0.3], [0.3, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(np.sum(left * v, axis=1), 0.0)
    kwargs, policy = controller("steer-right-1.0")
    assert kwargs == {"nominal": "potential"}
    np.testing.assert_allclose(policy(v[:1], None), [[0.0, -1.0]])
    assert controller("path-steer")[0]["steer_gain"] > 0
    with pytest.raises(ValueError, match="unknown controller 'steer-up-1'"):
        controller("steer-up-1")
