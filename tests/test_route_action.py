"""The cluttered env's route action (``action_frame="route"``): it picks the path field that
the steering heuristic follows and a turn off it, it only ever steers (across the velocity),
it keeps the certificate under any action, and its bad keywords raise."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import given, settings
from hypothesis import strategies as st

import rmp_gym  # noqa: F401
from rmp_gym.envs.cluttered import ROUTE_CLEARANCES, ROUTE_TURN
from rmp_gym.envs.path_distance import steer_towards
from rmp_gym.sim import lyapunov_rose

ID = "rmp_gym/ClutteredGoalReaching2D-v0"
ROUTE = {"action_frame": "route", "steer_gain": 3.0, "action_scale": 4.0}
#: two discs with a 0.6 m gap between them on the way from START to GOAL: open to the
#: 0.2 m field (it needs 0.4 m), closed to the 0.5 m one (it needs 1.0 m), which goes around
GAP = np.array([[0.0, 1.3, 1.0], [0.0, -1.3, 1.0]] + [[4.3, 4.3, 0.4]] * 8)
START, GOAL = [-3.0, 0.0], [3.0, 0.0]


def make_vec(n, **kwargs):
    kwargs.setdefault("autoreset_mode", AutoresetMode.SAME_STEP)
    return gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)


def at_gap(env, velocity=(0.5, 0.3)):
    """``env`` reset at START (moving with ``velocity``) before the gap, with GOAL beyond."""
    options = {"obstacles": GAP, "start": START, "goal": GOAL, "start_velocity": velocity}
    return env.reset(seed=0, options=options)


# -- the mapping -----------------------------------------------------------------------------
def test_the_first_coordinate_picks_the_field_in_equal_bins():
    core = make_vec(1, **ROUTE).unwrapped.core
    a0 = np.array([-1.0, -0.34, -0.33, 0.0, 0.33, 0.34, 1.0])
    action = np.stack([a0, np.zeros_like(a0)], axis=1)[:, None]
    assert core.route_clearances == ROUTE_CLEARANCES == (0.2, 0.3, 0.5)
    np.testing.assert_array_equal(core.route_index(action), [0, 0, 1, 1, 1, 2, 2])


def test_the_picked_field_changes_the_way_followed_at_a_narrow_gap():
    """Before a 0.6 m gap the 0.2 m field points through it (straight at the goal) and the
    0.5 m field around a disc: the two route actions steer the robot differently."""
    env = make_vec(1, **ROUTE)
    at_gap(env)
    core = env.unwrapped.core
    narrow, wide = (core.route_directions(np.array([[[a0, 0.0]]]))[0, 0] for a0 in (-1.0, 1.0))
    np.testing.assert_allclose(narrow, [1.0, 0.0], atol=0.05)
    assert abs(wide[1]) > 0.3  # around the top or the bottom disc: 20° off the gap or more
    steer = [core.route_steering(np.array([[[a0, 0.0]]]))[0, 0] for a0 in (-1.0, 1.0)]
    assert np.linalg.norm(steer[0] - steer[1]) > 0.5


def test_the_second_coordinate_turns_the_followed_direction_left():
    env = make_vec(1, **ROUTE)
    at_gap(env)
    core = env.unwrapped.core
    u = core.routes[1].descent(core.q)[0]
    for a1 in (-1.0, -0.4, 0.7):
        turned = core.route_directions(np.array([[[0.0, a1]]]))[0, 0]
        c, s = np.cos(ROUTE_TURN * a1), np.sin(ROUTE_TURN * a1)
        np.testing.assert_allclose(turned, [c * u[0] - s * u[1], s * u[0] + c * u[1]], atol=1e-12)


@given(a=st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
@settings(max_examples=25, deadline=None)
def test_a_route_step_is_the_world_step_of_its_steering(a):
    """From the same state, route action ``a`` steps exactly as the world-frame action
    ``steer_towards(R(a[1]·ROUTE_TURN) · descent of field k(a[0]), v, gain)`` without any
    steering of the env's own."""
    a = np.array(a, dtype=np.float32).astype(float)  # as the env receives it
    route, world = gym.make(ID, **ROUTE), gym.make(ID, action_scale=4.0)
    at_gap(route)
    at_gap(world)
    core = route.unwrapped.core
    field = core.routes[min(int((a[0] + 1) / 2 * 3), 2)]
    turn = ROUTE_TURN * a[1]
    u = field.descent(core.q)[0]
    u = np.array(
        [np.cos(turn) * u[0] - np.sin(turn) * u[1], np.sin(turn) * u[0] + np.cos(turn) * u[1]]
    )
    expected = steer_towards(u, core.qd[0], 3.0)
    obs_route = route.step(a.astype(np.float32))[0]
    obs_world = world.step(expected.astype(np.float32))[0]
    np.testing.assert_allclose(obs_route, obs_world, rtol=1e-6, atol=1e-7)


def test_a_zero_route_action_is_path_steer():
    """The middle field of the default clearances is path-steer's 0.3 m: a zero route action
    follows exactly the episode of the path-steering heuristic."""
    from agents import PATH_STEER

    kwargs = dict(PATH_STEER[ID])
    route = make_vec(3, **{**kwargs, "action_frame": "route"})
    steer = make_vec(3, **kwargs)
    (a, _), (b, _) = route.reset(seed=3), steer.reset(seed=3)
    for _ in range(60):
        a, *_ = route.step(np.zeros((3, 2), np.float32))
        b, *_ = steer.step(np.zeros((3, 2), np.float32))
    np.testing.assert_array_equal(a, b)


def test_the_path_observation_shows_every_route_field():
    env = gym.make(ID, path_observation=True, **ROUTE)
    assert env.observation_space.shape == (12 + 3 * 4 + 3 * len(ROUTE_CLEARANCES),)
    obs, _ = at_gap(env)
    core = env.unwrapped.core
    for j, field in enumerate(core.routes):
        entries = obs[12 + 3 * 4 + 3 * j :][:3]
        assert entries[0] == pytest.approx(field(core.q)[0], rel=1e-6)
        np.testing.assert_allclose(entries[1:], field.descent(core.q)[0], atol=1e-6)
    assert env.observation_space.contains(obs)


# -- the certificate under any route action -------------------------------------------------
def assert_certified(env, policy, steps, seed):
    """``steps`` steps of ``policy(obs, core)``: V never rises beyond 1e-9·max(1, |V|), the
    rate bound holds at every step's start, nothing collides; returns the closest approach."""
    from certificate_checks import step_info

    obs, info = env.reset(seed=seed)
    core, closest = env.unwrapped.core, np.inf
    for _ in range(steps):
        v = np.asarray(info["lyapunov"], dtype=float).copy()
        obs, _, term, trunc, info = env.step(policy(obs, core).astype(np.float32))
        s = step_info(info, term | trunc)
        assert not lyapunov_rose(v, s["lyapunov"]).any()
        assert np.all(s["lyapunov_rate"] <= s["lyapunov_rate_bound"] + 1e-9)
        assert not np.any(s["collision"])
        closest = min(closest, float(np.min(s["min_clearance"])))
    return closest


@given(seed=st.integers(0, 2**16), held=st.booleans())
@settings(max_examples=6, deadline=None)
def test_random_route_actions_keep_the_certificate(seed, held):
    """Uniform random route actions, fresh each step or held for 20 steps (a committed,
    possibly absurd route), from random starts."""
    rng = np.random.default_rng(seed)
    held_action = rng.uniform(-1, 1, (4, 2))

    def policy(obs, core):
        if held and core.steps[0] % 20:
            return held_action
        held_action[:] = rng.uniform(-1, 1, (4, 2))
        return held_action

    assert_certified(make_vec(4, **ROUTE), policy, 120, seed)


@pytest.mark.parametrize("side", [-1.0, 1.0])
def test_turning_hardest_into_the_nearest_obstacle_keeps_the_certificate(side):
    """An adversary: every step, the field and the turn whose steering points most nearly at
    the nearest obstacle's centre (the narrowest field, turned fully to one side), and
    the extreme fixed choices: V never rises, nothing is touched, and it gets close."""

    def policy(obs, core):
        best = np.tile([side, side], (core.batch, 1))
        target = obs[:, 6:8]  # the nearest obstacle's centre − position (world frame)
        score = np.full(core.batch, -np.inf)
        for a0 in (-1.0, 0.0, 1.0):
            for a1 in (-1.0, 1.0):
                a = np.tile([a0, a1], (core.batch, 1))
                u = core.route_directions(a[:, None])[:, 0]
                s = np.sum(u * target, axis=1) / np.linalg.norm(target, axis=1)
                better = s > score
                best[better], score[better] = a[better], s[better]
        return best

    closest = assert_certified(make_vec(4, **ROUTE), policy, 200, 11)
    assert 0.0 < closest < 0.3


# -- bad keywords ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"route_clearances": (0.2, 0.4)}, "route_clearances needs action_frame='route'"),
        ({**ROUTE, "route_clearances": ()}, "at least one clearance"),
        ({**ROUTE, "route_clearances": (0.3, 0.2)}, "strictly increasing"),
        ({**ROUTE, "route_clearances": (0.3, 0.3)}, "strictly increasing"),
        ({**ROUTE, "route_clearances": (0.2, -0.1)}, "route_clearances must be a positive"),
        ({**ROUTE, "route_clearances": (0.2, float("nan"))}, "route_clearances must be a pos"),
        ({**ROUTE, "route_clearances": 0.3}, "route_clearances must be a sequence"),
        ({**ROUTE, "route_clearances": ("wide",)}, "route_clearances must be a positive"),
        ({**ROUTE, "steer_gain": 0.0}, "needs a steer_gain > 0"),
        ({"action_frame": "route"}, "needs a steer_gain > 0"),
        ({"action_frame": "routes", "steer_gain": 3.0}, "action_frame must be one of"),
    ],
)
def test_bad_route_keywords_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ID, **kwargs)
