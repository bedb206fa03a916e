"""RL Baselines3 Zoo: the shipped hyperparameters (``train/zoo/ppo.yml``) equal the training
configs, and ``rl_zoo3.train``, ``rl_zoo3.enjoy`` and ``rl_zoo3.record_video`` run on a
registered id.  The run is marked ``zoo`` (deselected by default; ``.ci/run`` runs it after
installing the ``zoo`` extra: ``pytest -m zoo tests/test_zoo.py``)."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from rmp_gym.registry import ENVS

yaml = pytest.importorskip("yaml")

ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS = ROOT / "train" / "zoo" / "ppo.yml"
ENV_ID = "rmp_gym/GoalReaching2D-v0"
# RL Zoo's record_video has no --gym-packages: run it with rmp_gym imported (README)
RECORD_VIDEO = (
    'import runpy, rmp_gym; runpy.run_module("rl_zoo3.record_video", run_name="__main__")'
)


def call(expr: str):
    """RL Zoo's ``"dict(a=1, b=[2])"`` strings as the dict they evaluate to."""
    node = ast.parse(expr, mode="eval").body
    assert isinstance(node, ast.Call) and node.func.id == "dict"
    return {k.arg: ast.literal_eval(k.value) for k in node.keywords}


def config(name: str) -> dict:
    return tomllib.loads((ROOT / "train" / "configs" / name).read_text())


def test_zoo_hyperparameters_are_the_training_configs():
    zoo = yaml.safe_load(HYPERPARAMS.read_text())
    configs = {r.id: config(r.config) for r in ENVS.values() if r.config}
    # train.marl's configs (num_teams: one policy over every robot's slot) have no RL Zoo form
    trained = {i for i, cfg in configs.items() if "num_teams" not in cfg}
    assert set(zoo) == trained
    for env_id in trained:
        cfg = configs[env_id]
        z = dict(zoo[env_id])
        assert z.pop("n_envs") == cfg["num_envs"]
        assert z.pop("n_timesteps") == cfg["total_timesteps"]
        assert z.pop("policy") == "MlpPolicy"
        horizon = (
            {"max_episode_steps": cfg["max_episode_steps"]} if "max_episode_steps" in cfg else {}
        )
        assert z.pop("env_kwargs") == {**cfg["env_kwargs"], **horizon}  # gym.make's time limit
        assert call(z.pop("normalize")) == cfg["normalize"]
        ppo = dict(cfg["ppo"])
        assert call(z.pop("policy_kwargs")) == {
            "net_arch": ppo.pop("net_arch"),
            "log_std_init": ppo.pop("log_std_init"),
        }
        assert z == ppo


def run(*args: str, cwd: Path) -> str:
    done = subprocess.run(
        [sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    return done.stdout


@pytest.mark.zoo
def test_rl_zoo_trains_enjoys_and_records_a_video(tmp_path):
    pytest.importorskip("rl_zoo3")
    common = ["--algo", "ppo", "--env", ENV_ID, "-f", str(tmp_path / "logs")]
    run(
        "-m",
        "rl_zoo3.train",
        *common,
        "--gym-packages",
        "rmp_gym",
        "--conf-file",
        str(HYPERPARAMS),
        "--device",
        "cpu",
        "--seed",
        "0",
        "--eval-freq",
        "-1",
        "-n",
        "2048",
        "-params",
        "n_envs:4",
        "n_steps:128",
        "batch_size:256",
        "n_epochs:2",
        cwd=tmp_path,
    )
    folder = tmp_path / "logs" / "ppo" / "rmp_gym-GoalReaching2D-v0_1"
    assert (folder / "rmp_gym-GoalReaching2D-v0.zip").exists()
    assert (folder / "rmp_gym-GoalReaching2D-v0" / "vecnormalize.pkl").exists()
    out = run(
        "-m",
        "rl_zoo3.enjoy",
        *common,
        "--gym-packages",
        "rmp_gym",
        "--exp-id",
        "1",
        "--no-render",
        "--deterministic",
        "-n",
        "900",
        "--device",
        "cpu",
        cwd=tmp_path,
    )
    assert "Mean reward" in out and "Success rate" in out
    run("-c", RECORD_VIDEO, *common, "--exp-id", "1", "-n", "40", "-o", "videos", cwd=tmp_path)
    videos = list((tmp_path / "videos").glob("*.mp4"))
    assert videos and videos[0].stat().st_size > 1000
