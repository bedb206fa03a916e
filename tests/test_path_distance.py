"""The shortest-path distance of the cluttered reward: against closed-form path lengths, gaps
that open and close with the clearance, and the env's reward that reads it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401
from rmp_gym.envs.path_distance import PathDistance

ID = "rmp_gym/ClutteredGoalReaching2D-v0"
FAR_CORNER = np.array([[4.8, 4.8, 0.05]])  # a layout that blocks nothing of interest


def distance(layout, goal, points, clearance=0.3):
    pd = PathDistance(len(points), 5.0, clearance)
    pd.set(
        np.arange(len(points)),
        np.repeat(layout[None], len(points), 0),
        np.tile(goal, (len(points), 1)),
    )
    return pd(np.asarray(points, dtype=float))


def test_open_space_distance_is_the_straight_distance_to_three_percent():
    rng = np.random.default_rng(0)
    goal = np.array([0.3, -0.7])
    points = rng.uniform(-3.5, 3.5, (40, 2))
    straight = np.linalg.norm(points - goal, axis=1)
    ratio = distance(FAR_CORNER, goal, points) / straight
    assert ratio.min() > 1 - 1e-9 and ratio.max() < 1.03


def test_the_way_around_a_disc_is_the_tangent_and_arc_length():
    """Start and goal at distance D on either side of a disc of radius R: the shortest path
    keeping clearance c hugs the circle of radius ρ = R + c:
    ``2√(D² − ρ²) + ρ(π − 2 acos(ρ/D))``."""
    R, c, D = 1.0, 0.3, 3.0
    rho = R + c
    exact = 2 * np.sqrt(D**2 - rho**2) + rho * (np.pi - 2 * np.arccos(rho / D))
    got = distance(np.array([[0.0, 0.0, R]]), np.array([D, 0.0]), [[-D, 0.0]], c)[0]
    assert exact < got < 1.03 * exact  # longer than straight (6.0) by the detour


@pytest.mark.parametrize(("gap", "closed"), [(0.4, True), (0.8, False)])
def test_a_gap_narrower_than_twice_the_clearance_is_closed(gap, closed):
    y = 1.0 + gap / 2
    layout = np.array([[0.0, y, 1.0], [0.0, -y, 1.0]])
    d = distance(layout, np.array([3.0, 0.0]), [[-3.0, 0.0]], 0.3)[0]
    assert (d > 7.0) == closed
    if not closed:
        assert d == pytest.approx(6.0, rel=1e-9)


def test_a_sealed_goal_leaves_the_field_finite_and_outside_above_inside():
    """Four discs whose gaps are closed seal the goal in: cells outside read the largest
    joined value plus their straight distance, above every cell inside."""
    layout = np.array([[1.5, 0.0, 1.0], [-1.5, 0.0, 1.0], [0.0, 1.5, 1.0], [0.0, -1.5, 1.0]])
    pd = PathDistance(1, 5.0, 0.3)
    field = pd.field(layout, np.zeros(2))
    assert np.isfinite(field).all()
    inside = np.linalg.norm(pd.points, axis=-1) < 0.4
    outside = np.linalg.norm(pd.points, axis=-1) > 3.0
    assert field[outside].min() > field[inside].max()
    corner = distance(layout, np.zeros(2), [[4.0, 4.0]])[0]
    assert corner > np.hypot(4.0, 4.0)


def test_the_env_reward_is_progress_along_the_path():
    kwargs = {"path_clearance": 0.3}
    env = gym.make_vec(ID, num_envs=4, vectorization_mode="vector_entry_point", **kwargs)
    env.reset(seed=1)
    core = env.unwrapped.core
    d_prev = core.path_distance(core.q)
    _, reward, *_ = env.step(np.zeros((4, 2), dtype=np.float32))
    expected = d_prev - core.path_distance(core.q) - core.reward_params.time_cost
    np.testing.assert_allclose(reward, expected, rtol=1e-12)
    straight = np.linalg.norm(core.q - core.task.goal[:, 0], axis=1)
    assert (core.path_distance(core.q) >= straight - 1e-9).all()


def test_the_path_observation_is_the_field_and_its_descent_in_the_goal_frame():
    """The appended entries: the path length at the robot and the unit direction in which it
    falls, turned into the goal frame; in open space that direction is the goal's, (1, 0)."""
    env = gym.make(ID, path_clearance=0.3, path_observation=True, observation_frame="goal")
    assert env.observation_space.shape == (12 + 3 * 4 + 3,)
    options = {"obstacles": np.array([[4.0, 4.0, 0.6]] * 10), "start": [-3.0, -3.5]}
    obs, _ = env.reset(seed=0, options={**options, "goal": [2.0, -2.0]})
    core = env.unwrapped.core
    assert obs[-3] == pytest.approx(core.path_distance(core.q)[0], rel=1e-6)
    np.testing.assert_allclose(obs[-2:], [1.0, 0.0], atol=0.08)  # the grid: within 3 %
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"path_clearance": -0.1}, "path_clearance must be"),
        ({"path_clearance": float("nan")}, "path_clearance must be"),
        ({"path_clearance": True}, "path_clearance must be"),
        ({"path_observation": True}, "path_observation needs"),
    ],
)
def test_bad_path_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ID, **kwargs)
