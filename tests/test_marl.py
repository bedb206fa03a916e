"""The multi-agent API (``multi_robot_v0``, ``crowd_v0``, ``formation_v0``): PettingZoo's own
tests (API on both forms, seeds on both, max_cycles, render), reset options, a fixed-size
observation for any team size (the crowd's pillars in it), the
team certificate under random and adversarial per-agent actions, the ParallelEnv and the
batched SB3 form step for step, and bad input."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pettingzoo")

from pettingzoo.test import (  # noqa: E402
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
)

from rmp_gym.marl import crowd_v0, formation_v0, multi_robot_v0  # noqa: E402
from rmp_gym.marl.agents import OBSTACLE_SIZE, obstacle_discs  # noqa: E402
from rmp_gym.sim import lyapunov_rose  # noqa: E402
from rmp_gym.tasks import MultiRobotParams  # noqa: E402

#: Each module with keywords that keep it small for the tests.
MODULES = {
    "multi_robot_v0": (multi_robot_v0, {"num_robots": 4}),
    "crowd_v0": (crowd_v0, {"num_robots": 4}),
    "formation_v0": (formation_v0, {}),
}


def small(name: str, **kwargs):
    """The small ParallelEnv of module ``name``, ``kwargs`` on top."""
    module, base = MODULES[name]
    return module.parallel_env(**{**base, **kwargs})


def test_each_module_names_its_env_in_the_metadata():
    names = {name: small(name).metadata["name"] for name in MODULES}
    assert names == {name: name for name in MODULES}


@pytest.mark.parametrize("name", MODULES)
def test_pettingzoo_test_suite_passes(name, headless):
    """Every test of ``pettingzoo.test`` that applies, on the parallel and the AEC form.
    The API tests probe ``reset`` with a made-up option, which the envs reject by default:
    they run with ``unknown_options="warn"``.  ``max_cycles_test`` makes the default size
    itself (10 robots, 8 in the crowd) for 4 cycles; the render test makes ``"human"``,
    which headless draws off screen."""
    module, base = MODULES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite observation bounds; the probe; headless
        parallel_api_test(small(name, unknown_options="warn"), num_cycles=30)
        api_test(module.env(unknown_options="warn", **base), num_cycles=30)
        parallel_seed_test(lambda: small(name), num_cycles=30)
        seed_test(lambda: module.env(**base), num_cycles=30)
        max_cycles_test(module)
        render_test(lambda render_mode=None: module.env(render_mode=render_mode, **base))


@pytest.mark.parametrize("name", MODULES)
def test_unknown_reset_options_are_rejected_as_in_the_single_env(name):
    env = small(name)
    env.reset(seed=0)
    state = env.core.q.copy(), env.core.task.goal.copy(), list(env.agents)
    with pytest.raises(ValueError, match=r"unknown reset options \['speed'\]"):
        env.reset(seed=1, options={"speed": 1.0})
    np.testing.assert_array_equal(env.core.q, state[0])
    np.testing.assert_array_equal(env.core.task.goal, state[1])
    assert env.agents == state[2]
    with pytest.warns(UserWarning, match="ignoring unknown reset options"):
        small(name, unknown_options="warn").reset(seed=0, options={"speed": 1.0})
    with pytest.raises(ValueError, match="unknown_options"):
        small(name, unknown_options="ignore")


def test_max_cycles_is_the_time_limit():
    env = small("multi_robot_v0", max_cycles=3)
    assert env.max_cycles == env.core.max_episode_steps == 3
    env.reset(seed=0)
    for _ in range(3):
        _, _, terms, truncs, _ = env.step({a: np.zeros(2) for a in env.agents})
    assert all(truncs.values()) and not any(terms.values()) and env.agents == []
    env.max_cycles = 5  # as parallel_api_test sets it
    assert env.core.max_episode_steps == 5
    assert small("multi_robot_v0", max_cycles=7, max_episode_steps=7).max_cycles == 7
    with pytest.raises(ValueError, match="disagree"):
        small("multi_robot_v0", max_cycles=3, max_episode_steps=4)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="max_cycles"):
            env.max_cycles = bad


@pytest.mark.parametrize("name", MODULES)
def test_rgb_array_frames_of_the_team(name):
    env = small(name, render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    for _ in range(5):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame = env.render()
    assert frame.shape == first.shape and not np.array_equal(frame, first)
    assert env.metadata["render_fps"] == round(1 / env.core.dt)
    env.close()
    assert env._renderer is None
    with pytest.raises(ValueError, match="render_mode"):
        small(name, render_mode="ansi")


@pytest.mark.parametrize(
    ("name", "agents"),
    [
        ("multi_robot_v0", ["robot_0", "robot_1", "robot_2"]),
        ("crowd_v0", ["robot_0", "robot_1", "robot_2"]),
        ("formation_v0", ["robot_0"]),  # the leader: the followers have no goal leaf
    ],
)
def test_aec_form_exists(name, agents):
    module, base = MODULES[name]
    env = module.env(**({"num_robots": 3} if base else {}))
    env.reset(seed=0)
    assert env.agents == env.possible_agents == agents


@pytest.mark.parametrize(
    ("name", "sizes", "dim"), [("multi_robot_v0", (4, 10, 40), 26), ("crowd_v0", (4, 8, 12), 44)]
)
def test_observation_size_does_not_depend_on_the_team_size(name, sizes, dim):
    shapes = set()
    for n in sizes:
        env = small(name, num_robots=n)
        obs, infos = env.reset(seed=n)
        assert len(obs) == n and env.agents == [f"robot_{i}" for i in range(n)]
        shapes |= {o.shape for o in obs.values()}
        assert all(env.observation_space(a).contains(obs[a]) for a in env.agents)
    assert shapes == {(dim,)}
    # with 3 other robots, the 4th neighbour slot is padding: present = 0
    obs, _ = small(name, num_robots=4).reset(seed=0)
    assert obs["robot_0"][4 + 5 * 3 + 4] == 0.0 and obs["robot_0"][4 + 4] == 1.0


def test_multi_robot_observation_is_the_shipped_policys():
    """26 entries, no obstacle block: own goal offset and velocity, 4 neighbours, the phase
    (the shipped decentralized agent reads exactly this)."""
    env = multi_robot_v0.parallel_env(num_robots=5)
    env.reset(seed=3)
    obs, *_ = env.step({a: np.full(2, 0.5, np.float32) for a in env.agents})
    obs = np.stack(list(obs.values()))
    core = env.core
    p, v = core.task.positions(core.q)[0], core.task.positions(core.qd)[0]
    np.testing.assert_allclose(obs[:, 0:2], core.task.goal[0] - p, rtol=1e-6)
    np.testing.assert_allclose(obs[:, 2:4], v, rtol=1e-6)
    np.testing.assert_allclose(obs[:, 24:26], np.broadcast_to(core.time_features(core.t), (5, 2)))
    assert env.m == 0 and obs.shape == (5, 26)


def obstacle_rows(env) -> np.ndarray:
    """The obstacle blocks of every agent, ``(A, m, 4)``."""
    start = 4 + 5 * env.k
    return env._observe()[:, start : start + OBSTACLE_SIZE * env.m].reshape(len(env.agents), -1, 4)


def test_crowd_observation_holds_the_nearest_pillars_nearest_first():
    env = crowd_v0.parallel_env()
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step({a: rng.uniform(-1, 1, 2).astype(np.float32) for a in env.agents})
    centres, reach = obstacle_discs(env.core.task)
    p = env.core.task.positions(env.core.q)[0]
    rows = obstacle_rows(env)
    assert env.m == 4 and rows.shape == (8, 4, 4)
    for i in range(8):
        gap = np.linalg.norm(centres - p[i], axis=1) - reach
        order = np.argsort(gap)
        np.testing.assert_allclose(rows[i, :, 0:2], centres[order] - p[i], rtol=1e-5)
        np.testing.assert_allclose(rows[i, :, 2], gap[order], rtol=1e-5)
        assert np.all(rows[i, :, 3] == 1.0)
    assert min(rows[:, 0, 2]) > 0  # no robot touches a pillar
    # fewer obstacles than slots: padding with present = 0; fewer slots: only the nearest
    env = crowd_v0.parallel_env(num_obstacles=6)
    env.reset(seed=1)
    rows = obstacle_rows(env)
    assert np.all(rows[:, 4:] == 0.0) and np.all(rows[:, :4, 3] == 1.0)
    env = crowd_v0.parallel_env(num_obstacles=2)
    env.reset(seed=1)
    assert env.observation_space("robot_0").shape == (4 + 20 + 8 + 2 + 2,)


def test_obstacle_block_is_on_where_the_task_has_obstacles():
    one = MultiRobotParams(num_robots=4, obstacles=((0.0, 0.0, 1.0),))
    env = multi_robot_v0.parallel_env(params=one)
    env.reset(seed=0)
    rows = obstacle_rows(env)
    assert env.m == 4 and np.all(rows[:, 0, 3] == 1.0) and np.all(rows[:, 1:] == 0.0)
    env = multi_robot_v0.parallel_env(num_robots=4, num_obstacles=1)  # asked for, none there
    env.reset(seed=0)
    assert np.all(obstacle_rows(env) == 0.0)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="num_obstacles"):
            crowd_v0.parallel_env(num_obstacles=bad)


def test_formation_leader_is_the_single_env():
    """The one agent's observation, reward and certificate are the single env's (same seed,
    same actions)."""
    env = formation_v0.parallel_env()
    obs, infos = env.reset(seed=4)
    single = gym.make("rmp_gym/FormationPreservation-v0")
    single_obs, single_info = single.reset(seed=4)
    assert env.observation_space("robot_0").shape == (26,)
    assert np.all(obs["robot_0"][[8, 13, 18, 23]] == 1.0)  # every follower is a neighbour
    np.testing.assert_allclose(obs["robot_0"][0:2], single_obs[0:2], rtol=1e-6)
    assert sorted(infos["robot_0"]) == sorted(k for k in single_info if k in infos["robot_0"])
    rng = np.random.default_rng(1)
    for _ in range(40):
        a = rng.uniform(-1, 1, 2).astype(np.float32)
        _, reward, _, _, infos = env.step({"robot_0": a})
        _, single_reward, _, _, single_info = single.step(a)
        assert reward["robot_0"] == single_reward
        for key in ("lyapunov", "lyapunov_rate_bound", "min_clearance", "clf_active"):
            assert infos["robot_0"][key] == single_info[key]
        np.testing.assert_array_equal(infos["robot_0"]["position"], single_info["position"][0])


@pytest.mark.parametrize("name", MODULES)
def test_agent_rewards_average_to_the_single_envs_reward(name):
    """Own progress (around the crowd's pillars, as the single env measures it), the time
    cost, the team's shaping and success: the mean over agents is the team's reward."""
    module, base = MODULES[name]
    env = small(name)
    env.reset(seed=2)
    single = gym.make(module.ENV_ID, **base)
    single.reset(seed=2)
    rng = np.random.default_rng(3)
    for _ in range(40):
        a = rng.uniform(-1, 1, (len(env.agents), 2)).astype(np.float32)
        _, rewards, _, _, _ = env.step(dict(zip(env.agents, a)))
        _, single_reward, _, _, _ = single.step(a.reshape(-1))
        assert np.mean(list(rewards.values())) == pytest.approx(single_reward, rel=1e-9, abs=1e-12)


def adversarial(env, obs):
    """Each agent accelerates along its own velocity, straight at its nearest pillar (if it
    sees one) or else its nearest neighbour otherwise: what pumps energy and drives robots
    into each other and into the pillars."""
    out = {}
    pillar = 4 + 5 * env.k
    for a in env.agents:
        o = obs[a]
        v = o[2:4]
        towards = o[pillar : pillar + 2] if env.m and o[pillar + 3] else o[4:6]
        d = v if np.linalg.norm(v) > 0.05 else towards
        out[a] = (d / (np.linalg.norm(d) + 1e-9)).astype(np.float32)
    return out


@pytest.mark.parametrize(
    ("name", "kwargs", "steps"),
    [
        ("multi_robot_v0", {"num_robots": 4}, 40),
        ("multi_robot_v0", {"num_robots": 30}, 15),
        ("crowd_v0", {"num_robots": 8}, 100),  # the robots reach the pillars after 70–90
        ("formation_v0", {}, 40),
    ],
)
@pytest.mark.parametrize("policy", ["random", "adversarial"])
def test_team_certificate_holds_for_any_per_agent_actions(name, kwargs, steps, policy):
    env = small(name, nominal="spiral", **kwargs)
    obs, infos = env.reset(seed=len(env.agents))
    v = infos["robot_0"]["lyapunov"]
    for _ in range(steps):
        if policy == "random":
            actions = {a: env.action_space(a).sample() for a in env.agents}
        else:
            actions = adversarial(env, obs)
        obs, rewards, term, trunc, infos = env.step(actions)
        info = infos["robot_0"]
        assert all(i["lyapunov"] == info["lyapunov"] for i in infos.values())  # a team value
        assert not lyapunov_rose(v, info["lyapunov"])
        assert info["lyapunov_rate"] <= info["lyapunov_rate_bound"] + 1e-9
        assert not any(i["collision"] for i in infos.values()) and info["min_clearance"] > 0
        v = info["lyapunov"]
        if not env.agents:
            break


@pytest.mark.parametrize("name", MODULES)
def test_parallel_env_and_native_batch_agree_step_for_step(name):
    from rmp_gym.marl.sb3 import SharedPolicyVecEnv

    module, base = MODULES[name]
    par = small(name, max_episode_steps=12)
    vec = SharedPolicyVecEnv.registered(module.ENV_ID, 1, seed=9, max_episode_steps=12, **base)
    A = len(par.possible_agents)
    obs_p, _ = par.reset(seed=9)
    obs_v = vec.reset()
    rng = np.random.default_rng(0)
    for _ in range(30):
        np.testing.assert_array_equal(np.stack(list(obs_p.values())), obs_v)
        a = rng.uniform(-1, 1, (A, 2)).astype(np.float32)
        obs_p, rew, term, trunc, infos = par.step(dict(zip(par.agents, a)))
        vec.step_async(a)
        obs_v, rew_v, done_v, infos_v = vec.step_wait()
        np.testing.assert_allclose(list(rew.values()), rew_v, rtol=1e-6)
        last = par.possible_agents[-1]
        assert infos_v[-1]["lyapunov"] == infos[last]["lyapunov"]
        np.testing.assert_array_equal(
            infos_v[-1]["projected_force"], infos[last]["projected_force"]
        )
        if not par.agents:  # truncated after 12 steps: both start the next episode
            assert done_v.all() and infos_v[0]["TimeLimit.truncated"]
            np.testing.assert_array_equal(
                np.stack(list(obs_p.values())),
                np.stack([i["terminal_observation"] for i in infos_v]),
            )
            obs_p, _ = par.reset()


MUTATIONS = {
    "missing": (lambda a, agents: a.pop(agents[-1]), "missing \\['robot_\\d'\\]"),
    "unknown": (lambda a, agents: a.update(robot_9=np.zeros(2)), "unknown \\['robot_9'\\]"),
    "shape": (lambda a, agents: a.update({agents[0]: np.zeros(3)}), "shape \\(2,\\)"),
    "nan": (lambda a, agents: a.update({agents[-1]: np.array([np.nan, 0.0])}), "finite"),
}


@pytest.mark.parametrize("mutation", MUTATIONS)
@pytest.mark.parametrize("name", MODULES)
def test_bad_actions_raise_and_change_nothing(name, mutation):
    mutate, match = MUTATIONS[mutation]
    env = small(name)
    env.reset(seed=0)
    before = env.core.q.copy(), env.core.qd.copy(), env.core.t.copy()
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    mutate(actions, env.agents)
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    for x, y in zip(before, (env.core.q, env.core.qd, env.core.t)):
        np.testing.assert_array_equal(x, y)


def test_a_follower_is_no_agent():
    env = formation_v0.parallel_env()
    env.reset(seed=0)
    actions = {"robot_0": np.zeros(2, np.float32), "robot_1": np.zeros(2, np.float32)}
    with pytest.raises(ValueError, match="unknown \\['robot_1'\\].*\\['robot_0'\\]"):
        env.step(actions)


def test_shared_policy_trains_with_sb3():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from rmp_gym.envs.multi_robot import MultiRobotCore
    from rmp_gym.marl.sb3 import SharedPolicyVecEnv

    venv = SharedPolicyVecEnv(MultiRobotCore, 2, 50, seed=0, num_robots=3)
    model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=1, device="cpu", seed=0)
    model.learn(192)
    obs = venv.reset()
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (6, 2)


@pytest.mark.parametrize(
    ("config", "env_id", "sizes", "obstacles"),
    [
        ("decentralized.toml", "rmp_gym/MultiRobotGoalReaching-v0", (3, 6), 0),
        ("crowd_decentralized.toml", "rmp_gym/MultiRobotCrowd-v0", (3,), 4),
    ],
)
def test_decentralized_agent_trains_once_and_runs_at_any_team_size(
    tmp_path, config, env_id, sizes, obstacles
):
    pytest.importorskip("stable_baselines3")
    from train import evaluate, marl
    from train.ppo import load_config

    cfg = load_config(f"train/configs/{config}")
    assert cfg["env"] == env_id
    cfg.update(total_timesteps=2048, num_teams=2)
    cfg["env_kwargs"]["num_robots"] = 4
    cfg["ppo"].update(n_steps=64, batch_size=256, n_epochs=1)
    folder = marl.train(cfg, seed=0, out=tmp_path / "dec")
    record = (folder / "agent.json").read_text()
    assert '"kind": "decentralized"' in record and '"algo": "ppo"' in record
    assert f'"num_obstacles": {obstacles}' in record
    for n in sizes:
        row = evaluate.evaluate_controller(str(folder), env_id, 2, 5, {"num_robots": n})
        assert row["episodes"] == 2 and row["collision_rate"] == 0
        assert row["lyapunov_violations"] == 0


def test_the_decentralized_lagrangian_baseline_is_unprojected_and_priced(tmp_path):
    """``variant="lagrangian"``: the goal leaves unprojected over the gds base, the dual
    multiplier updated after every rollout, checkpoints kept, and the evaluation reports the
    agent as uncertified."""
    pytest.importorskip("stable_baselines3")
    import json

    from train import evaluate, marl
    from train.ppo import load_config

    cfg = load_config("train/configs/crowd_decentralized.toml")
    cfg.update(total_timesteps=2048, num_teams=2, checkpoint={"freq": 512})
    cfg["env_kwargs"]["num_robots"] = 4
    cfg["ppo"].update(n_steps=64, batch_size=256, n_epochs=1)
    folder = marl.train(cfg, seed=0, out=tmp_path / "lag", variant="lagrangian")
    record = json.loads((folder / "agent.json").read_text())
    assert record["variant"] == "lagrangian" and record["command"] is None
    assert record["env_spec"]["kwargs"]["projection"] is False
    assert record["env_spec"]["kwargs"]["nominal"] == "gds"
    log = [json.loads(line) for line in (folder / "training_safety.jsonl").read_text().splitlines()]
    assert len(log) == 4 and all("lagrange_multiplier" in entry for entry in log)
    assert len(list((folder / "checkpoints").glob("*_steps.zip"))) == 4
    row = evaluate.evaluate_controller(str(folder), "rmp_gym/MultiRobotCrowd-v0", 2, 5)
    assert row["projection"] is False and row["episodes"] == 2


def test_mixed_team_sizes_are_their_parts_slot_for_slot():
    """A VecEnv of teams of 3 and of 5 robots steps each part as that part alone would."""
    pytest.importorskip("stable_baselines3")
    from rmp_gym.marl.sb3 import MixedTeamsVecEnv, SharedPolicyVecEnv

    env_id, kwargs = multi_robot_v0.ENV_ID, {"max_episode_steps": 6}
    mixed = MixedTeamsVecEnv.registered(env_id, 2, (3, 5), seed=4, **kwargs)
    alone = [
        SharedPolicyVecEnv.registered(env_id, 2, num_robots=n, seed=4 + i, **kwargs)
        for i, n in enumerate((3, 5))
    ]
    assert mixed.num_envs == 2 * 3 + 2 * 5
    obs = mixed.reset()
    np.testing.assert_array_equal(obs, np.concatenate([part.reset() for part in alone]))
    rng = np.random.default_rng(0)
    for _ in range(8):  # past the time limit: autoresets included
        actions = rng.uniform(-1, 1, (mixed.num_envs, 2)).astype(np.float32)
        got = mixed.step(actions)
        parts = [alone[0].step(actions[:6]), alone[1].step(actions[6:])]
        for i in range(3):
            np.testing.assert_array_equal(got[i], np.concatenate([p[i] for p in parts]))
        lyapunov = [info["lyapunov"] for part in parts for info in part[3]]
        assert [info["lyapunov"] for info in got[3]] == lyapunov
    with pytest.raises(ValueError, match="expected 16 actions"):
        mixed.step_async(np.zeros((15, 2)))


def test_mixed_team_sizes_need_one_observation_size():
    pytest.importorskip("stable_baselines3")
    from rmp_gym.marl.sb3 import MixedTeamsVecEnv, SharedPolicyVecEnv

    parts = [
        SharedPolicyVecEnv.registered(multi_robot_v0.ENV_ID, 1, num_robots=3, num_neighbours=k)
        for k in (2, 4)
    ]
    with pytest.raises(ValueError, match="observe differently"):
        MixedTeamsVecEnv(parts)


def test_a_config_with_team_sizes_trains_on_every_size(tmp_path):
    pytest.importorskip("stable_baselines3")
    from train import marl
    from train.ppo import load_config

    cfg = load_config("train/configs/decentralized.toml")
    cfg.update(total_timesteps=1024, num_teams=2, team_sizes=[3, 4])
    cfg["ppo"].update(n_steps=64, batch_size=224, n_epochs=1)
    venv = marl.make_env(cfg, 0)
    assert venv.num_envs == 2 * 3 + 2 * 4
    folder = marl.train(cfg, seed=0, out=tmp_path / "mixed")
    assert '"kind": "decentralized"' in (folder / "agent.json").read_text()
