"""The multi-agent API: PettingZoo's API and seed tests, a fixed-size observation for any team
size, the team certificate under random and adversarial per-agent actions, the ParallelEnv
and the batched SB3 form step for step, and bad input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import parallel_api_test, parallel_seed_test  # noqa: E402

from rmp_gym.envs.multi_robot import MultiRobotCore  # noqa: E402
from rmp_gym.marl import multi_robot_v0  # noqa: E402
from rmp_gym.sim import lyapunov_rose  # noqa: E402


def test_pettingzoo_api_and_seed_tests_pass():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the API test passes an unknown reset option
        parallel_api_test(multi_robot_v0.parallel_env(num_robots=4), num_cycles=60)
        parallel_seed_test(lambda: multi_robot_v0.parallel_env(num_robots=4), num_cycles=60)


def test_aec_form_exists():
    env = multi_robot_v0.env(num_robots=3)
    env.reset(seed=0)
    assert env.agents == ["robot_0", "robot_1", "robot_2"]


def test_observation_size_does_not_depend_on_the_team_size():
    sizes = set()
    for n in (4, 10, 40):
        env = multi_robot_v0.parallel_env(num_robots=n)
        obs, infos = env.reset(seed=n)
        assert len(obs) == n and env.agents == [f"robot_{i}" for i in range(n)]
        sizes |= {o.shape for o in obs.values()}
        assert all(env.observation_space(a).contains(obs[a]) for a in env.agents)
    assert sizes == {(26,)}
    # with 3 other robots, the 4th neighbour slot is padding: present = 0
    env = multi_robot_v0.parallel_env(num_robots=4)
    obs, _ = env.reset(seed=0)
    assert obs["robot_0"][4 + 5 * 3 + 4] == 0.0 and obs["robot_0"][4 + 4] == 1.0


def adversarial(obs, agents):
    """Each robot accelerates along its own velocity, straight at its nearest neighbour
    otherwise: what pumps energy and drives robots together."""
    out = {}
    for a in agents:
        o = obs[a]
        v, towards = o[2:4], o[4:6]
        d = v if np.linalg.norm(v) > 0.05 else towards
        out[a] = (d / (np.linalg.norm(d) + 1e-9)).astype(np.float32)
    return out


@pytest.mark.parametrize("n", [4, 30])
@pytest.mark.parametrize("policy", ["random", "adversarial"])
def test_team_certificate_holds_for_any_per_agent_actions(n, policy):
    env = multi_robot_v0.parallel_env(num_robots=n, nominal="spiral")
    obs, infos = env.reset(seed=n)
    v = infos["robot_0"]["lyapunov"]
    for _ in range(40 if n < 10 else 15):
        if policy == "random":
            actions = {a: env.action_space(a).sample() for a in env.agents}
        else:
            actions = adversarial(obs, env.agents)
        obs, rewards, term, trunc, infos = env.step(actions)
        info = infos["robot_0"]
        assert all(i["lyapunov"] == info["lyapunov"] for i in infos.values())  # a team value
        assert not lyapunov_rose(v, info["lyapunov"])
        assert info["lyapunov_rate"] <= info["lyapunov_rate_bound"] + 1e-9
        assert not any(i["collision"] for i in infos.values()) and info["min_clearance"] > 0
        v = info["lyapunov"]
        if not env.agents:
            break


def test_parallel_env_and_native_batch_agree_step_for_step():
    from rmp_gym.marl.sb3 import SharedPolicyVecEnv

    par = multi_robot_v0.parallel_env(num_robots=4, max_episode_steps=12)
    vec = SharedPolicyVecEnv(MultiRobotCore, 1, 12, seed=9, num_robots=4)
    obs_p, _ = par.reset(seed=9)
    obs_v = vec.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        np.testing.assert_array_equal(np.stack(list(obs_p.values())), obs_v)
        a = rng.uniform(-1, 1, (4, 2)).astype(np.float32)
        obs_p, rew, term, trunc, infos = par.step({f"robot_{i}": a[i] for i in range(4)})
        vec.step_async(a)
        obs_v, rew_v, done_v, infos_v = vec.step_wait()
        np.testing.assert_allclose(list(rew.values()), rew_v, rtol=1e-6)
        assert infos_v[2]["lyapunov"] == infos["robot_2"]["lyapunov"]
        np.testing.assert_array_equal(
            infos_v[1]["projected_force"], infos["robot_1"]["projected_force"]
        )
        if not par.agents:  # truncated after 12 steps: both start the next episode
            assert done_v.all() and infos_v[0]["TimeLimit.truncated"]
            np.testing.assert_array_equal(
                np.stack(list(obs_p.values())),
                np.stack([i["terminal_observation"] for i in infos_v]),
            )
            obs_p, _ = par.reset()


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda a: a.pop("robot_1"), "missing \\['robot_1'\\]"),
        (lambda a: a.update(robot_9=np.zeros(2)), "unknown \\['robot_9'\\]"),
        (lambda a: a.update(robot_0=np.zeros(3)), "shape \\(2,\\)"),
        (lambda a: a.update(robot_2=np.array([np.nan, 0.0])), "finite"),
    ],
)
def test_bad_actions_raise_and_change_nothing(mutate, match):
    env = multi_robot_v0.parallel_env(num_robots=3)
    env.reset(seed=0)
    before = env.core.q.copy(), env.core.qd.copy(), env.core.t.copy()
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    mutate(actions)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    for x, y in zip(before, (env.core.q, env.core.qd, env.core.t)):
        np.testing.assert_array_equal(x, y)


def test_shared_policy_trains_with_sb3():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from rmp_gym.marl.sb3 import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv(MultiRobotCore, 2, 50, seed=0, num_robots=3)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, device="cpu", seed=0)
    model.learn(192)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (6, 2)


def test_decentralized_agent_trains_once_and_runs_at_any_team_size(tmp_path):
    pytest.importorskip("stable_baselines3")
    from train import evaluate, marl
    from train.ppo import load_config

    cfg = load_config("train/configs/decentralized.toml")
    cfg.update(total_timesteps=2048, num_teams=2)
    cfg["env_kwargs"]["num_robots"] = 4
    cfg["ppo"].update(n_steps=64, batch_size=256, n_epochs=1)
    folder = marl.train(cfg, seed=0, out=tmp_path / "dec")
    record = (folder / "agent.json").read_text()
    assert '"kind": "decentralized"' in record and '"algo": "ppo"' in record
    for n in (3, 6):
        row = evaluate.evaluate_controller(
            str(folder), "rmp_gym/MultiRobotGoalReaching-v0", 2, 5, {"num_robots": n}
        )
        assert row["episodes"] == 2 and row["collision_rate"] == 0
        assert row["lyapunov_violations"] == 0
