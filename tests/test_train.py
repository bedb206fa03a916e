"""Training, loading, resuming and evaluating agents end to end (short runs)."""

import json
import tomllib

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from agents import RandomAgent, ScriptedAgent, load_agent  # noqa: E402
from train import evaluate as ev  # noqa: E402
from train import ppo  # noqa: E402

SMOKE = "train/configs/smoke.toml"
RESULT_KEYS = {
    "controller",
    "env",
    "episodes",
    "projection",
    "success_rate",
    "collision_rate",
    "lyapunov_violations",
    "mean_return",
    "mean_time_to_goal",
    "min_clearance",
    "projection_rate",
    "success_rate_std",
    "mean_return_std",
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    ppo.main(["--config", SMOKE, "--seed", "3", "--out", str(out), "--no-progress"])
    return out


def test_training_saves_a_loadable_agent(trained):
    for name in ("model.zip", "vecnormalize.pkl", "agent.json"):
        assert (trained / name).exists()
    record = json.loads((trained / "agent.json").read_text())
    assert record["seed"] == 3 and record["timesteps"] >= 2048
    assert record["algo"] == "ppo"
    assert record["env_spec"]["kwargs"]["projection"] is True
    # the record is Gymnasium's spec: it makes the env it was trained on
    spec = gym.envs.registration.EnvSpec.from_json(json.dumps(record["env_spec"]))
    assert gym.make(spec).spec.to_json() == spec.to_json()
    agent = load_agent(trained)
    # SB3's own VecNormalize, frozen: observations normalised with the training statistics
    assert isinstance(agent.vecnormalize, VecNormalize)
    assert not agent.vecnormalize.training and not agent.vecnormalize.norm_reward
    obs = np.zeros((5, agent.vecnormalize.obs_rms.mean.shape[0]), dtype=np.float32)
    rms = agent.vecnormalize.obs_rms
    expected = np.broadcast_to(-rms.mean / np.sqrt(rms.var + 1e-8), obs.shape)
    np.testing.assert_allclose(agent.normalize(obs), expected, rtol=1e-6)
    space = gym.spaces.Box(-1, 1, (1, 2), np.float32)
    act = agent.act(obs, space)
    assert act.shape == (5, 1, 2) and np.all(np.abs(act) <= 1)
    assert list(trained.glob("checkpoints/rl_model_*_steps.zip"))
    assert (trained / "evaluations.jsonl").read_text().strip()


def test_an_agent_refuses_an_env_it_was_not_trained_on(trained):
    agent = load_agent(trained)
    agent.check_env(gym.make("rmp_gym/GoalReaching2D-v0", **agent.env_kwargs))
    agent.check_env(  # how an env is run is no mismatch
        gym.make_vec(
            "rmp_gym/GoalReaching2D-v0",
            num_envs=2,
            vectorization_mode="vector_entry_point",
            max_episode_steps=9,
            **agent.env_kwargs,
        )
    )
    with pytest.raises(ValueError, match="nominal='spiral' instead of 'potential'"):
        agent.check_env(gym.make("rmp_gym/GoalReaching2D-v0", nominal="spiral"))
    with pytest.raises(ValueError, match="instead of rmp_gym/GoalReaching2D-v0"):
        agent.check_env(gym.make("rmp_gym/FormationPreservation-v0"))
    with pytest.raises(ValueError, match=r"num_robots=4 instead of 10.*observations of shape"):
        ev.evaluate_controller("ppo", "rmp_gym/MultiRobotGoalReaching-v0", 2, 0, {"num_robots": 4})


def test_an_agent_folder_must_record_its_algorithm_and_env(trained, tmp_path):
    import shutil

    for name in ("model.zip", "vecnormalize.pkl", "agent.json"):
        shutil.copy2(trained / name, tmp_path / name)
    record = json.loads((tmp_path / "agent.json").read_text())
    (tmp_path / "agent.json").write_text(json.dumps({**record, "algo": "muzero"}))
    with pytest.raises(ValueError, match="unknown algorithm 'muzero'"):
        load_agent(tmp_path)
    del record["algo"], record["env_spec"]
    (tmp_path / "agent.json").write_text(json.dumps(record))
    with pytest.raises(ValueError, match="does not record algo and env_spec"):
        load_agent(tmp_path)


def test_training_resumes_from_the_last_checkpoint(trained, tmp_path, capsys):
    cfg = tomllib.loads(open(SMOKE).read())
    ckpt, _ = ppo.latest_checkpoint(trained / "checkpoints")
    assert ckpt is not None
    cfg["total_timesteps"] = 3072
    ppo.train(cfg, seed=3, out=trained, progress_bar=False)
    assert "resuming from" in capsys.readouterr().out
    record = json.loads((trained / "agent.json").read_text())
    assert record["timesteps"] >= 3072
    # the resumed run continued: its first update starts after the checkpoint's steps
    from stable_baselines3 import PPO

    assert PPO.load(trained / "model.zip").num_timesteps >= 3072


def test_evaluation_json_follows_the_schema(trained, tmp_path):
    out = tmp_path / "res.json"
    md = tmp_path / "res.md"
    rows = ev.main(
        [
            "--env",
            "rmp_gym/GoalReaching2D-v0",
            "--controllers",
            f"gds,spiral,random,{trained}",
            "--episodes",
            "4",
            "--seed",
            "5",
            "--json",
            str(out),
            "--md",
            str(md),
        ]
    )
    data = json.loads(out.read_text())
    assert len(data["results"]) == 4
    for row in data["results"]:
        assert RESULT_KEYS <= set(row)
        assert row["episodes"] == 4 and 0 <= row["success_rate"] <= 1
    assert "| controller |" in md.read_text()
    for row in rows:  # projection on: the certificate holds for every controller
        assert row["collision_rate"] == 0 and row["lyapunov_violations"] == 0


@pytest.mark.parametrize(
    "env_id",
    [
        "rmp_gym/GoalReaching2D-v0",
        "rmp_gym/MultiRobotGoalReaching-v0",
        "rmp_gym/FormationPreservation-v0",
    ],
)
def test_projected_controllers_are_safe_everywhere(env_id):
    extra = {"num_robots": 4} if "Multi" in env_id else {}
    for name in ("gds", "spiral", "random"):
        row = ev.evaluate_controller(name, env_id, 3, 11, extra)
        assert row["collision_rate"] == 0
        assert row["lyapunov_violations"] == 0 and row["rate_violations"] == 0


def test_unfiltered_violations_are_counted_not_hidden():
    """Random actions with projection off raise V: the evaluation must count it."""
    from rmp_gym.evaluation import rollout, summarize

    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        projection=False,
    )
    agent = RandomAgent(seed=0)
    m = rollout(env, lambda o: agent.act(o, env.single_action_space), seed=0, max_steps=200)
    row = summarize(m)
    assert row["lyapunov_violations"] > 0
    assert row["rate_violations"] > 0  # V̇ above the certificate's bound: the CLF would act
    assert row["projection_rate"] == 0  # nothing was projected


def test_scripted_agent_names_its_nominal():
    assert ScriptedAgent("spiral").env_kwargs == {"nominal": "spiral"}
    with pytest.raises(ValueError, match="unknown nominal"):
        ScriptedAgent("lqr")


def test_qp_baselines_run_through_the_evaluation():
    rows = [
        ev.evaluate_controller(k, "rmp_gym/GoalReaching2D-v0", 3, 3)
        for k in ("qp-clf", "qp-clf-slack")
    ]
    for row in rows:
        assert row["projection"] is False and row["episodes"] == 3
        assert row["collision_rate"] == 0
    # every leaf's CLF as a hard constraint stalls some robots short of the goal (the
    # obstacle's own V may never rise), the relaxation reaches it
    assert rows[1]["success_rate"] >= rows[0]["success_rate"]
