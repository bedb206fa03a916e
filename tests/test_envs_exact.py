"""The env layer's fast paths are exact: the native 2D batch equals B single envs bit for bit
(every autoreset mode, every ``info`` key, ``final_obs`` and ``final_info`` included), and each
array routine rewritten for speed (planar norms, distances to a centre, the escape check, the
goal distance of one block, the 2D observation, the time features) returns the very bits of
the formula it replaced, which these tests keep as their reference.

Unlike tests/test_envs_vector.py (a tolerance, for the formation's batched resolve), nothing
here allows an ulp: the 2D task's batch is the single env's arithmetic row by row."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.envs.core import ESCAPE, escaped_instances
from rmp_gym.observations import time_features
from rmp_gym.tasks.base import distance_to, norms

ENV = "rmp_gym/GoalReaching2D-v0"
B = 8
SEEDS = [3, 1, 4, 1, 5, 9, 2, 6]
CONFIGS = {
    "default": {},
    # collisions end episodes (terminations beside truncations) and V may rise
    "unprojected": {"projection": False, "action_scale": 40.0},
    "steered": {"steer_gain": 1.0, "nominal": "spiral"},
}
MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED]


def same(a, b, what: str):
    """Bit-for-bit equality of two arrays (dtype, shape and every byte)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (
        f"{what}: {a.dtype}{a.shape} {b.dtype}{b.shape}"
    )
    assert a.tobytes() == b.tobytes(), f"{what}: values differ"


def same_info(a: dict, b: dict, what: str, rows=None):
    """Equal vector ``info`` dicts: the same keys and masks, the same values in ``rows`` (all
    rows by default; a partial reset's other rows are padding in either format)."""
    assert set(a) == set(b), f"{what}: keys {sorted(set(a) ^ set(b))}"
    for key in a:
        if key in ("final_obs", "final_info"):
            continue
        if key.startswith("_") or rows is None:
            same(a[key], b[key], f"{what} {key}")
        else:
            same(a[key][rows], b[key][rows], f"{what} {key}")
    if "final_obs" in a:
        done = a["_final_obs"]
        same(np.stack(a["final_obs"][done]), np.stack(b["final_obs"][done]), f"{what} final_obs")
        same_info(a["final_info"], b["final_info"], f"{what} final_info", done)


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.name)
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_the_2d_batch_is_the_single_envs_bit_for_bit(config, mode):
    """Seeded per instance, episodes of 5 steps staggered by masked resets (so that an
    autoreset touches some instances only; the unprojected config also ends episodes by
    collision), actions beyond the box (clipped) and at its corners: the native batch against
    SyncVectorEnv of single envs."""
    kwargs = {**CONFIGS[config], "max_episode_steps": 5}
    ours = gym.make_vec(
        ENV, num_envs=B, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )
    theirs = gym.make_vec(
        ENV, num_envs=B, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )
    obs_a, info_a = ours.reset(seed=SEEDS)
    obs_b, info_b = theirs.reset(seed=SEEDS)
    same(obs_a, obs_b, "reset obs")
    same_info(info_a, info_b, "reset info")
    rng = np.random.default_rng(7)
    finished = restarted = 0
    for k in range(16):
        actions = rng.uniform(-1.5, 1.5, (B, 2)).astype(np.float32)
        actions[k % B] = np.sign(actions[k % B])  # a corner of the box
        a, b = ours.step(actions), theirs.step(actions)
        for name, x, y in zip(("obs", "reward", "terminated", "truncated"), a[:4], b[:4]):
            same(x, y, f"step {k} {name}")
        same_info(a[4], b[4], f"step {k} info")
        done = a[2] | a[3]
        finished += done.sum()
        restarted += np.sum(a[4]["time"] == 0.0)
        mask = done.copy() if mode == AutoresetMode.DISABLED else np.zeros(B, dtype=bool)
        if k in (1, 2):  # stagger the episodes: autoresets then touch some instances only
            mask |= np.arange(B) % 3 == k
        if mask.any():
            obs_a, info_a = ours.reset(options={"reset_mask": mask.copy()})
            obs_b, info_b = theirs.reset(options={"reset_mask": mask.copy()})
            same(obs_a, obs_b, f"step {k} masked reset obs")
            same_info(info_a, info_b, f"step {k} masked reset info", mask)
    assert finished >= 2 * B  # every instance went through at least two episodes
    if mode == AutoresetMode.NEXT_STEP:
        assert restarted >= B  # resetting steps were compared too


# -- the rewritten routines against the formulas they replaced ---------------------------------
FLOATS = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 1e-160, 1e154, -1e154, 1e200, 1.0, -1.0]),
)


def planar(rows: int):
    return arrays(np.float64, (rows, 2), elements=FLOATS)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: arrays(np.float64, (n, 3, 2), elements=FLOATS)))
@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
def test_planar_norms_are_the_reduction_bit_for_bit(x):
    for axis in (-1, 2):
        same(norms(x, axis=axis), np.sqrt((x * x).sum(axis=axis)), f"axis {axis}")
    # on axes of another length, and on any axis, np.linalg.norm's values
    for axis in (1, 2):
        same(norms(x, axis=axis), np.linalg.norm(x, axis=axis), f"np.linalg.norm, axis {axis}")
    y = x[:, :2].transpose(0, 2, 1)  # a strided planar axis
    same(norms(y, axis=2), np.sqrt((y * y).sum(axis=2)), "strided")


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 12).flatmap(planar), planar(1))
@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")
def test_the_distance_to_a_centre_is_the_einsum_bit_for_bit(points, center):
    c = center[0]
    reference = np.sqrt(np.einsum("bi,bi->b", points - c, points - c))
    same(distance_to(points, c), reference, "q − c")
    # the observation measures centre − q: the same numbers
    same(distance_to(points, c), np.sqrt(np.einsum("bi,bi->b", c - points, c - points)), "c − q")


def test_the_planar_routines_agree_on_a_large_batch():
    """Beyond hypothesis' small arrays: the array sizes of a 4096 batch (numpy's SIMD loops)."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5 * 4096, 2)) * rng.lognormal(0, 8, size=(5 * 4096, 1))
    c = np.array([0.3, -1.7])
    same(distance_to(x, c), np.sqrt(np.einsum("bi,bi->b", x - c, x - c)), "distance")
    same(norms(x, axis=1), np.sqrt((x * x).sum(axis=1)), "norms")
    t = rng.uniform(0, 1e3, 4096)
    same(time_features(t), np.stack([np.sin(t / 4.0), np.cos(t / 4.0)], axis=1), "time")


@settings(max_examples=150, deadline=None)
@given(
    st.integers(1, 6).flatmap(
        lambda n: st.tuples(
            *[
                arrays(
                    np.float64,
                    (n, 4),
                    elements=st.one_of(
                        st.floats(-2e6, 2e6),
                        st.sampled_from([ESCAPE, -ESCAPE, np.nextafter(ESCAPE, 0), 1e300]),
                    ),
                )
                for _ in range(2)
            ]
        )
    )
)
def test_the_escape_check_is_the_per_row_rule(state):
    q, qd = state
    reference = ~((np.abs(q) < ESCAPE).all(axis=1) & (np.abs(qd) < ESCAPE).all(axis=1))
    same(escaped_instances(q, qd), reference, "escaped")


def test_the_goal_distance_of_one_block_is_the_mean():
    env = gym.make_vec(ENV, num_envs=64, vectorization_mode="vector_entry_point")
    env.reset(seed=0)
    task, q = env.unwrapped.core.task, env.unwrapped.core.q
    d = np.sqrt((task.goal_error(q) ** 2).sum(axis=2))
    same(task.goal_distance(q), d.sum(axis=1) / 1, "goal distance")


def reference_observation(core, index=slice(None)):
    """The 2D observation as it was computed before the column-by-column rewrite."""
    q, qd, t = core.q[index], core.qd[index], core.t[index]
    obs = np.empty((q.shape[0], 9))
    obs[:, 0:2] = core.task.goal[index][:, 0] - q
    obs[:, 2:4] = qd
    to_obstacle = obs[:, 4:6]
    np.subtract(core.task.center, q, out=to_obstacle)
    obs[:, 6] = np.sqrt(np.einsum("bi,bi->b", to_obstacle, to_obstacle))
    obs[:, 6] -= core.params.obstacle_radius
    phase = t / 4.0
    obs[:, 7:9] = np.stack([np.sin(phase), np.cos(phase)], axis=1)
    return obs.astype(np.float32)


@pytest.mark.parametrize("center", [(0.0, 0.0), (1.25, -0.5)])
def test_the_2d_observation_is_the_old_formula_bit_for_bit(center):
    from rmp_gym.tasks import GoalReaching2DParams

    params = GoalReaching2DParams(obstacle_center=center, obstacle_radius=0.7)
    env = gym.make_vec(ENV, num_envs=256, vectorization_mode="vector_entry_point", params=params)
    env.reset(seed=2)
    core = env.unwrapped.core
    rng = np.random.default_rng(1)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, (256, 2)))
        same(core.observe(), reference_observation(core), "all")
        index = np.flatnonzero(rng.random(256) < 0.3)
        same(core.observe(index), reference_observation(core, index), "subset")
