"""The native vector envs as Gymnasium's vector API defines them: the three autoreset modes
(DISABLED with the caller's masked resets) step for step against ``SyncVectorEnv`` of the
single env and under ``RecordEpisodeStatistics``, one seed per sub-env, and cleanup after a
failed construction."""

from __future__ import annotations

import gc
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics
from registry_cases import REGISTERED

from rmp_gym.envs import INFO_KEYS, GoalReaching2DVectorEnv

MODES = [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP]
B = 3
SEEDS = [7, 0, 123]
# A batch is the single env's arithmetic row by row; the formation's 10 × 10 resolve can
# round differently in a batch than alone (a few ulps), the other tasks agree bit for bit.
RTOL, ATOL = 1e-9, 1e-12


def native(env_id, kwargs, mode, **extra):
    return gym.make_vec(
        env_id,
        num_envs=B,
        vectorization_mode="vector_entry_point",
        autoreset_mode=mode,
        **kwargs,
        **extra,
    )


def sync(env_id, kwargs, mode, **extra):
    return gym.make_vec(
        env_id,
        num_envs=B,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
        **kwargs,
        **extra,
    )


def assert_close(a, b, rows=slice(None)):
    a, b = np.asarray(a)[rows], np.asarray(b)[rows]
    if a.dtype.kind in "biu":
        np.testing.assert_array_equal(a, b)
    else:
        np.testing.assert_allclose(a.astype(float), b.astype(float), rtol=RTOL, atol=ATOL)


def assert_same_info(a, b, rows=slice(None)):
    for key in INFO_KEYS:
        np.testing.assert_array_equal(a["_" + key], b["_" + key])
        assert_close(a[key], b[key], rows)


ROBOTARIUM = pytest.param(
    "rmp_gym/FormationPreservation-v0", {"dynamics": "robotarium"}, id="Formation-robotarium"
)


@pytest.mark.parametrize("mode", MODES, ids=lambda m: m.name)
@pytest.mark.parametrize(("env_id", "kwargs"), REGISTERED + [ROBOTARIUM])
def test_step_for_step_against_sync_vector_env(env_id, kwargs, mode):
    """Seeded per sub-env, through several autoresets (episodes of 6 steps, and successes
    or not): obs, rewards, flags and info, final_obs and final_info included."""
    a = native(env_id, kwargs, mode, max_episode_steps=6)
    b = sync(env_id, kwargs, mode, max_episode_steps=6)
    assert a.metadata["autoreset_mode"] == b.metadata["autoreset_mode"] == mode
    obs_a, info_a = a.reset(seed=SEEDS)
    obs_b, info_b = b.reset(seed=SEEDS)
    assert_close(obs_a, obs_b)
    assert_same_info(info_a, info_b)
    rng = np.random.default_rng(0)
    autoresets = 0
    for _ in range(20):
        actions = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        obs_a, rew_a, term_a, trunc_a, info_a = a.step(actions)
        obs_b, rew_b, term_b, trunc_b, info_b = b.step(actions)
        np.testing.assert_array_equal(term_a, term_b)
        np.testing.assert_array_equal(trunc_a, trunc_b)
        assert rew_a.dtype == rew_b.dtype == np.float64
        assert_close(rew_a, rew_b)
        assert_close(obs_a, obs_b)
        assert_same_info(info_a, info_b)
        assert set(info_a) == set(info_b)
        if "final_obs" in info_b:
            done = info_b["_final_obs"]
            np.testing.assert_array_equal(info_a["_final_obs"], done)
            assert_close(np.stack(info_a["final_obs"][done]), np.stack(info_b["final_obs"][done]))
            assert_same_info(info_a["final_info"], info_b["final_info"], done)
            autoresets += done.sum()
        if mode == AutoresetMode.NEXT_STEP:
            autoresets += np.sum(rew_a == 0.0)
    assert autoresets >= B * 2


@pytest.mark.parametrize("mode", MODES + [AutoresetMode.DISABLED], ids=lambda m: m.name)
def test_record_episode_statistics_counts_the_same_episodes(mode):
    """Gymnasium's episode statistics (returns, lengths) over many short episodes, some
    ended by success (the gds nominal) and some by the time limit (DISABLED: the finished
    instances reset with a mask)."""

    def episodes(env):
        env = RecordEpisodeStatistics(env)
        env.reset(seed=SEEDS)
        found = []
        for _ in range(600):
            _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
            if "episode" in info:
                done = info["_episode"]
                found += list(zip(info["episode"]["l"][done], info["episode"]["r"][done]))
            if env.metadata["autoreset_mode"] == AutoresetMode.DISABLED and (term | trunc).any():
                env.reset(options={"reset_mask": term | trunc})
        return found

    kwargs = {"nominal": "gds", "max_episode_steps": 250}
    env_id = "rmp_gym/GoalReaching2D-v0"
    ours = episodes(native(env_id, {}, mode, **kwargs))
    # the same episodes in any mode; under DISABLED, SyncVectorEnv's reset pops "reset_mask"
    # from the caller's options, so that RecordEpisodeStatistics above it restarts every
    # sub-env's statistics (Gymnasium 1.4): compare with its SAME_STEP episodes instead
    theirs_mode = AutoresetMode.SAME_STEP if mode == AutoresetMode.DISABLED else mode
    theirs = episodes(sync(env_id, {}, theirs_mode, **kwargs))
    assert len(ours) == len(theirs) >= 6
    lengths = [length for length, _ in ours]
    assert lengths == [length for length, _ in theirs]
    assert max(lengths) == 250 and min(lengths) < 250  # time limits and successes
    np.testing.assert_allclose([r for _, r in ours], [r for _, r in theirs], rtol=RTOL)


def test_next_step_autoreset_ignores_the_action_and_reports_the_new_episode():
    envs = [
        native("rmp_gym/GoalReaching2D-v0", {}, AutoresetMode.NEXT_STEP, max_episode_steps=3)
        for _ in range(2)
    ]
    starts = []
    for push, env in zip((0.0, 1.0), envs):
        env.reset(seed=1)
        for _ in range(3):
            last_obs, _, term, trunc, info = env.step(np.zeros((B, 2), np.float32))
        assert trunc.all() and "final_obs" not in info
        np.testing.assert_allclose(info["time"], 3 * 0.05)  # the last step, not a reset
        # the resetting step: its action changes nothing
        obs, reward, term, trunc, info = env.step(np.full((B, 2), push, np.float32))
        starts.append(obs)
        assert not np.array_equal(obs, last_obs)
        np.testing.assert_array_equal(reward, 0.0)
        assert not term.any() and not trunc.any()
        np.testing.assert_array_equal(info["time"], 0.0)
        np.testing.assert_array_equal(info["substeps"], 0)
        np.testing.assert_array_equal(env.unwrapped.core.steps, 0)
        _, _, _, _, info = env.step(np.zeros((B, 2), np.float32))
        np.testing.assert_allclose(info["time"], 0.05)  # the new episodes' first step
    np.testing.assert_array_equal(starts[0], starts[1])


def test_next_step_autoreset_never_integrates_the_last_state():
    """A finished episode's last state may be a contact or a divergence (without the
    projection); the resetting step does not integrate it."""
    env = native("rmp_gym/GoalReaching2D-v0", {}, AutoresetMode.NEXT_STEP, max_episode_steps=2)
    env.reset(seed=0)
    for _ in range(2):
        env.step(np.zeros((B, 2), np.float32))
    env.unwrapped.core.q[:] = 1e300  # as if every robot had been flung off
    obs, reward, _, _, info = env.step(np.zeros((B, 2), np.float32))
    assert np.isfinite(obs).all() and np.all(np.abs(info["position"]) < 10)
    np.testing.assert_array_equal(reward, 0.0)


def test_seed_lists_give_each_instance_the_single_envs_episodes():
    env = native("rmp_gym/FormationPreservation-v0", {}, AutoresetMode.NEXT_STEP)
    singles = [gym.make("rmp_gym/FormationPreservation-v0") for _ in range(B)]
    obs, info = env.reset(seed=SEEDS)
    for i, single in enumerate(singles):
        obs_i, info_i = single.reset(seed=SEEDS[i])
        np.testing.assert_array_equal(obs[i], obs_i)
        np.testing.assert_array_equal(info["position"][i], info_i["position"])
    # later resets draw from each instance's own generator, as a single env's do
    obs, _ = env.reset()
    for i, single in enumerate(singles):
        np.testing.assert_array_equal(obs[i], single.reset()[0])
    # None keeps an instance's generator; a mask resets (and reseeds) only its instances
    mask = np.array([True, False, True])
    obs, info = env.reset(seed=[5, 6, None], options={"reset_mask": mask})
    np.testing.assert_array_equal(obs[0], singles[0].reset(seed=5)[0])
    np.testing.assert_array_equal(obs[2], singles[2].reset()[0])
    np.testing.assert_array_equal(info["_position"], mask)


def test_an_int_seed_seeds_one_generator_for_the_batch():
    env = native("rmp_gym/GoalReaching2D-v0", {}, AutoresetMode.NEXT_STEP)
    core = env.unwrapped.core
    env.reset(seed=[1, 2, 3])
    env.reset(seed=4)  # back to one generator: the batch draws its starts in one call
    q, qd, _ = core.task.sample(np.random.Generator(np.random.PCG64(4)), B)
    np.testing.assert_array_equal(core.q, q)
    np.testing.assert_array_equal(core.qd, qd)


@pytest.mark.parametrize(
    "seed", [[1, 2], [1, 2, 3, 4], [1, -2, 3], [1.5, 2, 3], [True, 2, 3], "123", -1, 2.0]
)
def test_bad_seeds_raise(seed):
    env = native("rmp_gym/GoalReaching2D-v0", {}, AutoresetMode.NEXT_STEP)
    with pytest.raises(ValueError, match="seed must be"):
        env.reset(seed=seed)


@pytest.mark.parametrize(("env_id", "kwargs"), REGISTERED + [ROBOTARIUM])
def test_disabled_autoreset_with_masked_resets_against_sync_vector_env(env_id, kwargs):
    """Without autoreset the caller resets the finished instances with a mask: step for
    step, masked resets included, as ``SyncVectorEnv`` in the same mode (episodes of 6
    steps; the masked resets draw from each instance's generator, as the single envs do)."""
    mode = AutoresetMode.DISABLED
    a = native(env_id, kwargs, mode, max_episode_steps=6)
    b = sync(env_id, kwargs, mode, max_episode_steps=6)
    assert a.metadata["autoreset_mode"] == b.metadata["autoreset_mode"] == mode
    obs_a, info_a = a.reset(seed=SEEDS)
    obs_b, info_b = b.reset(seed=SEEDS)
    assert_close(obs_a, obs_b)
    rng = np.random.default_rng(0)
    resets = 0
    for k in range(20):
        actions = rng.uniform(-1, 1, a.action_space.shape).astype(np.float32)
        obs_a, rew_a, term_a, trunc_a, info_a = a.step(actions)
        obs_b, rew_b, term_b, trunc_b, info_b = b.step(actions)
        np.testing.assert_array_equal(term_a, term_b)
        np.testing.assert_array_equal(trunc_a, trunc_b)
        assert_close(rew_a, rew_b)
        assert_close(obs_a, obs_b)
        assert_same_info(info_a, info_b)
        assert set(info_a) == set(info_b) and "final_obs" not in info_a
        done = term_a | trunc_a
        if done.any():
            with pytest.raises(RuntimeError, match="reset_mask"):
                a.step(actions)  # a finished instance is not stepped on
        if k == 1:  # one instance restarts mid-episode: the episodes end at different steps
            done = np.arange(B) == 1
        if done.any():
            obs_a, info_a = a.reset(options={"reset_mask": done.copy()})
            obs_b, info_b = b.reset(options={"reset_mask": done.copy()})
            assert_close(obs_a, obs_b)
            assert set(info_a) == set(info_b)
            assert_same_info(info_a, info_b, done)
            np.testing.assert_array_equal(info_a["_lyapunov"], done)
            resets += done.sum()
    assert resets >= B * 2


def test_an_empty_reset_mask_is_a_no_op():
    env = native("rmp_gym/GoalReaching2D-v0", {}, AutoresetMode.DISABLED)
    obs, _ = env.reset(seed=0)
    env.step(np.zeros((B, 2), np.float32))
    before = env.unwrapped.core.q.copy(), env.unwrapped.core.t.copy()
    again, info = env.reset(options={"reset_mask": np.zeros(B, dtype=bool)})
    assert info == {}
    np.testing.assert_array_equal(env.unwrapped.core.q, before[0])
    np.testing.assert_array_equal(env.unwrapped.core.t, before[1])
    np.testing.assert_array_equal(again, env.unwrapped.core.observe())
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.zeros(B + 1, dtype=bool)})


@pytest.mark.parametrize("mode", ["Later", 3])
def test_unsupported_autoreset_modes_raise_at_make_time(mode):
    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        native("rmp_gym/GoalReaching2D-v0", {}, mode)


def test_a_mode_given_by_its_name_is_the_mode():
    env = native("rmp_gym/GoalReaching2D-v0", {}, "SameStep")
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP


def test_a_failed_construction_leaves_nothing_to_clean_up(monkeypatch):
    """An env whose __init__ raised can still be closed and collected: no AttributeError
    from close() (Gymnasium < 1.4 called it from __del__) and nothing 'ignored in __del__'."""
    unraisable = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    with pytest.raises(TypeError, match="unexpected keyword"):
        gym.make_vec(
            "rmp_gym/GoalReaching2D-v0", num_envs=2, vectorization_mode="vector_entry_point", foo=1
        )
    env = GoalReaching2DVectorEnv.__new__(GoalReaching2DVectorEnv)
    with pytest.raises(ValueError, match="render_mode"):
        env.__init__(num_envs=2, render_mode="ansi")
    env.close()
    env = gym.make("rmp_gym/GoalReaching2D-v0").unwrapped
    half = type(env).__new__(type(env))
    with pytest.raises(TypeError, match="unexpected keyword"):
        half.__init__(foo=1)
    half.close()
    del env, half
    gc.collect()
    assert unraisable == []


def test_rollout_metrics_do_not_depend_on_the_autoreset_mode():
    """The evaluation reads a finished episode's last step in either mode."""
    from rmp_gym.evaluation import rollout

    def metrics(mode):
        env = native("rmp_gym/GoalReaching2D-v0", {"nominal": "gds"}, mode)
        return rollout(env, lambda obs: np.zeros((B, 2), np.float32), seed=3)

    ours, theirs = metrics(AutoresetMode.NEXT_STEP), metrics(AutoresetMode.SAME_STEP)
    assert ours["success"].all()
    for key in ours:
        np.testing.assert_array_equal(ours[key], theirs[key], err_msg=key)
