"""The Stable-Baselines3 adapter: SB3's VecEnv semantics over the native vector envs, and PPO
running on every environment through it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from registry_cases import REGISTERED

import rmp_gym  # noqa: F401

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # noqa: E402

from rmp_gym.envs import INFO_KEYS  # noqa: E402
from rmp_gym.wrappers.sb3 import SB3VecEnv  # noqa: E402

ENVS = REGISTERED


def make(env_id, num_envs=4, seed=0, **kwargs):
    venv = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs
    )
    return SB3VecEnv(venv, seed=seed)


def test_sb3_autoreset_semantics():
    env = make("rmp_gym/GoalReaching2D-v0", num_envs=3, max_episode_steps=4)
    obs = env.reset()
    assert obs.shape == (3, 9) and obs.dtype == np.float32
    assert all(set(INFO_KEYS) <= set(i) for i in env.reset_infos)
    for k in range(4):
        env.step_async(np.zeros((3, 2), np.float32))
        obs, rewards, dones, infos = env.step_wait()
        assert rewards.dtype == np.float32 and dones.dtype == bool and len(infos) == 3
        for info in infos:
            assert set(INFO_KEYS) <= set(info)
            assert info["TimeLimit.truncated"] == (k == 3)
    assert dones.all()
    for i, info in enumerate(infos):
        term = info["terminal_observation"]
        assert term.shape == (9,) and not np.array_equal(term, obs[i])
        assert info["time"] == pytest.approx(4 * 0.05)  # the finished episode's step
        assert env.reset_infos[i]["time"] == 0.0  # the new episode's start
        assert isinstance(info["lyapunov"], float) and info["position"].shape == (2,)


def test_terminal_step_is_not_flagged_truncated():
    env = make("rmp_gym/GoalReaching2D-v0", num_envs=1, nominal="gds")
    env.set_options({"start": [2.5, -3.2], "start_velocity": [-1.0, 1.0], "goal": [-3.0, 3.0]})
    env.reset()
    for _ in range(800):
        _, _, dones, infos = env.step(np.zeros((1, 2), np.float32))
        if dones[0]:
            break
    assert dones[0] and infos[0]["is_success"] and not infos[0]["TimeLimit.truncated"]
    assert "terminal_observation" in infos[0]


def test_seeding_is_reproducible_and_attributes_are_shared():
    a, b = make("rmp_gym/GoalReaching2D-v0", seed=3), make("rmp_gym/GoalReaching2D-v0", seed=3)
    np.testing.assert_array_equal(a.reset(), b.reset())
    a.seed(7)
    b.seed(7)
    np.testing.assert_array_equal(a.reset(), b.reset())
    assert a.get_attr("render_mode") == [None] * 4
    assert a.env_is_wrapped(gym.Wrapper) == [False] * 4
    with pytest.raises(ValueError, match="all environments"):
        a.set_attr("foo", 1, indices=[0])


def sb3_stream(venv, steps=12):
    """Everything SB3 sees of ``steps`` random steps: observations, rewards, dones, terminal
    observations, the steps' and the resets' V."""
    env = SB3VecEnv(venv, seed=0)
    out = [env.reset()]
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs, rewards, dones, infos = env.step(rng.uniform(-1, 1, (3, 2)).astype(np.float32))
        terminal = [i.get("terminal_observation", np.zeros(9, np.float32)) for i in infos]
        out += [obs, rewards, dones, np.stack(terminal)]
        out += [np.array([i["lyapunov"] for i in infos])]
        out += [np.array([i["lyapunov"] for i in env.reset_infos])]
    assert sum(dones.sum() for dones in out[3::6]) >= 6  # episodes ended and restarted
    return out


@pytest.mark.parametrize("vectorization", ["vector_entry_point", "sync"])
def test_both_autoreset_modes_give_sb3_the_same_stream(vectorization):
    """SB3's semantics over NEXT_STEP (the default) and SAME_STEP, native or Gymnasium's
    SyncVectorEnv: the same observations, rewards, dones and infos step for step."""

    def make(mode):
        if vectorization == "sync":
            kwargs = {"vector_kwargs": {"autoreset_mode": mode}}
        else:
            kwargs = {"autoreset_mode": mode}
        return gym.make_vec(
            "rmp_gym/GoalReaching2D-v0",
            num_envs=3,
            vectorization_mode=vectorization,
            max_episode_steps=5,
            **kwargs,
        )

    ours = sb3_stream(make(AutoresetMode.NEXT_STEP))
    theirs = sb3_stream(make(AutoresetMode.SAME_STEP))
    assert len(ours) == len(theirs)
    for a, b in zip(ours, theirs):
        np.testing.assert_array_equal(a, b)


def test_adapter_rejects_disabled_autoreset():
    sync = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0",
        num_envs=2,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED},
    )
    with pytest.raises(ValueError, match="NEXT_STEP or SAME_STEP"):
        SB3VecEnv(sync)


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_ppo_runs_on_every_env(env_id, kwargs):
    venv = VecNormalize(VecMonitor(make(env_id, num_envs=8, max_episode_steps=64, **kwargs)))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=64,
        batch_size=128,
        n_epochs=2,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": [32, 32]},
    )
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    assert len(model.ep_info_buffer) >= 8  # episodes finished through the adapter
    obs = venv.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (8, venv.action_space.shape[0])
