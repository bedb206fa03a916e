"""A newcomer's path through training and evaluation: a short run started and stopped from
the command line (Ctrl-C included), its folder evaluated, plain SB3 models loaded, and an
evaluation that refuses what cannot run and keeps what did."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from train import evaluate as ev  # noqa: E402
from train import ppo  # noqa: E402
from train.progress import RunProgress, progress_line, run_end  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMOKE = "train/configs/smoke.toml"
ENV = "rmp_gym/GoalReaching2D-v0"


def command(*args: str, **kwargs) -> subprocess.Popen:
    """``python -m ...`` from the repository root, this checkout first on the path."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


def evaluate_folder(folder: Path, tmp_path: Path, *extra: str) -> tuple[int, str, dict]:
    """``train.evaluate`` of one saved agent; (exit status, output, the JSON or {})."""
    out = tmp_path / "eval.json"
    proc = command(
        "-m", "train.evaluate", "--env", ENV, "--controllers", str(folder),
        "--episodes", "2", "--json", str(out), *extra,
    )  # fmt: skip
    text, _ = proc.communicate(timeout=600)
    return proc.returncode, text, json.loads(out.read_text()) if out.exists() else {}


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A run of 400 000 steps stopped by SIGINT once it has trained a little; (folder, its
    output)."""
    out = tmp_path_factory.mktemp("interrupted")
    proc = command(
        "-m", "train.ppo", "--config", SMOKE, "--timesteps", "400000", "--out", str(out)
    )  # fmt: skip
    lines = []
    for line in proc.stdout:  # plain lines: stdout is a pipe, not a terminal
        lines.append(line)
        if line.startswith("[eval]"):  # past the first evaluation: trained a little
            proc.send_signal(signal.SIGINT)
            break
    rest, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, "".join(lines) + rest
    return out, "".join(lines) + rest


def test_a_short_run_trains_and_its_folder_evaluates(tmp_path):
    out = tmp_path / "run"
    proc = command(
        "-m", "train.ppo", "--config", SMOKE, "--timesteps", "4096", "--out", str(out)
    )  # fmt: skip
    text, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, text
    record = json.loads((out / "agent.json").read_text())
    assert record["timesteps"] == 4096 and record["interrupted"] is False
    assert "training: 0 of 4,096 steps done" in text and "4,096/4,096 steps (100 %)" in text
    rc, text, results = evaluate_folder(out, tmp_path)
    assert rc == 0, text
    (row,) = results["results"]
    assert row["episodes"] == 2 and row["lyapunov_violations"] == 0


def test_ctrl_c_saves_the_model_and_says_so_in_one_line(interrupted, tmp_path):
    out, text = interrupted
    assert "Traceback" not in text
    assert text.count("interrupted (Ctrl-C)") == 1
    record = json.loads((out / "agent.json").read_text())
    assert record["interrupted"] is True and 0 < record["timesteps"] < 400_000
    steps = record["timesteps"]
    for name in ("model.zip", "vecnormalize.pkl"):
        assert (out / name).exists()
    # the saved model is the one trained so far, and the run's latest checkpoint
    from stable_baselines3 import PPO

    assert PPO.load(out / "model.zip").num_timesteps == steps
    assert ppo.latest_checkpoint(out / "checkpoints")[0].name == f"rl_model_{steps}_steps.zip"
    rc, text, results = evaluate_folder(out, tmp_path)
    assert rc == 0, text
    assert results["results"][0]["lyapunov_violations"] == 0


def test_a_folder_of_checkpoints_evaluates_its_latest(interrupted, tmp_path):
    out, _ = interrupted
    folder = tmp_path / "only_checkpoints"
    (folder / "checkpoints").mkdir(parents=True)
    (folder / "agent.json").write_text((out / "agent.json").read_text())
    for path in (out / "checkpoints").iterdir():
        (folder / "checkpoints" / path.name).write_bytes(path.read_bytes())
    latest = ppo.latest_checkpoint(folder / "checkpoints")[0].name
    rc, text, results = evaluate_folder(folder, tmp_path)
    assert rc == 0, text
    assert f"has no model.zip: using its latest checkpoint, {latest}" in text
    assert results["results"][0]["episodes"] == 2


def test_a_resumed_run_counts_the_whole_run(interrupted, capsys):
    out, _ = interrupted
    steps = json.loads((out / "agent.json").read_text())["timesteps"]
    total = steps + 512  # one rollout of the smoke config (128 steps × 4 envs)
    ppo.main(["--config", SMOKE, "--timesteps", str(total), "--out", str(out)])
    text = capsys.readouterr().out
    assert f"resuming from rl_model_{steps}_steps.zip" in text
    assert f"training: {steps:,} of {total:,} steps done" in text
    assert f"{total:,}/{total:,} steps (100 %)" in text


def test_a_plain_sb3_model_is_checked_against_the_env(tmp_path):
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from rmp_gym.wrappers.sb3 import SB3VecEnv

    venv = SB3VecEnv(gym.make_vec(ENV, num_envs=2, vectorization_mode="vector_entry_point"))
    PPO("MlpPolicy", VecMonitor(venv), n_steps=16, batch_size=32, device="cpu").save(
        tmp_path / "plain.zip"
    )
    rc, text, results = evaluate_folder(tmp_path / "plain.zip", tmp_path)
    assert rc == 0, text
    assert "a plain SB3 PPO model" in text and results["results"][0]["episodes"] == 2
    proc = command(
        "-m", "train.evaluate", "--env", "rmp_gym/FormationPreservation-v0",
        "--controllers", f"gds,{tmp_path / 'plain.zip'}", "--episodes", "2",
        "--json", str(tmp_path / "f.json"),
    )  # fmt: skip
    text, _ = proc.communicate(timeout=600)
    assert proc.returncode == 2 and "Traceback" not in text
    assert "no env recorded) does not fit rmp_gym/FormationPreservation-v0" in text
    assert "observations of shape (29,) instead of (9,)" in text
    assert not (tmp_path / "f.json").exists()  # refused before anything ran


def test_incompatible_agents_are_refused_before_anything_runs(monkeypatch, tmp_path, capsys):
    def never(*args, **kwargs):
        raise AssertionError("a controller ran although the evaluation was refused")

    monkeypatch.setattr(ev, "evaluate_controller", never)
    out = tmp_path / "r.json"
    with pytest.raises(SystemExit) as stop:
        ev.main(
            ["--env", "rmp_gym/MultiRobotGoalReaching-v0", "--controllers",
             "gds,ppo,nosuch", "--num-robots", "20", "--json", str(out)]
        )  # fmt: skip
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "ppo: agent 'ppo' was trained on" in err
    assert "num_robots=20 instead of 10" in err
    assert "unknown controller 'nosuch'" in err and "gds:" not in err
    assert not out.exists()


def test_one_controllers_error_keeps_the_others_results(monkeypatch, tmp_path):
    real = ev.evaluate_controller
    written = []

    def flaky(name, *args, **kwargs):
        if name == "spiral":
            raise RuntimeError("solver broke")
        written.append(json.loads(out.read_text()) if out.exists() else None)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(ev, "evaluate_controller", flaky)
    out, md = tmp_path / "r.json", tmp_path / "r.md"
    args = ["--env", ENV, "--controllers", "gds,spiral,potential", "--episodes", "2"]
    with pytest.raises(SystemExit, match="1 of 3 controllers failed"):
        ev.main([*args, "--json", str(out), "--md", str(md)])
    rows = json.loads(out.read_text())["results"]
    assert [r["controller"] for r in rows] == ["gds", "spiral", "potential"]
    assert rows[1]["error"] == "RuntimeError: solver broke"
    assert rows[0]["episodes"] == rows[2]["episodes"] == 2
    # written as the controllers finished: gds's row was on disk before potential ran
    assert written[0] is None and [r["controller"] for r in written[1]["results"]] == [
        "gds",
        "spiral",
    ]
    assert "Failed: spiral (RuntimeError: solver broke)" in md.read_text()


def test_progress_counts_the_whole_run_and_rounds_to_rollouts():
    assert run_end(0, 4096, 512) == 4096
    assert run_end(0, 4096, 28_672) == 28_672  # SB3 stops after a whole rollout
    assert run_end(36_864, 40_000, 512) == 40_448
    assert run_end(5000, 4096, 512) == 5000  # nothing left: no rollout
    assert progress_line(250, 1000, None) == "250/1,000 steps ( 25 %)  measuring the rate ..."
    assert progress_line(250, 1000, 50.0) == "250/1,000 steps ( 25 %)  50 steps/s  ETA 0:15"
    # the clock starts after the first step (its compilation is not in the rate)
    bar = RunProgress(1000)
    bar.clock = (100.0, 10)
    bar.num_timesteps = 10 + 600
    assert bar.rate(102.0) is None  # not measured long enough yet
    assert bar.rate(106.0) == pytest.approx(100.0)


def test_a_shipped_agent_runs_under_the_robotarium_profile_but_not_in_another_env():
    import gymnasium as gym

    from agents import load_agent, pretrained_path

    env_id = "rmp_gym/FormationPreservation-v0"
    agent = load_agent(pretrained_path(env_id))
    agent.check_env(gym.make(env_id, dynamics="robotarium", **agent.env_kwargs))
    with pytest.raises(ValueError, match="nominal='spiral' instead of 'potential'"):
        agent.check_env(gym.make(env_id, dynamics="robotarium", nominal="spiral"))


def test_the_quick_demo_picks_from_the_registrys_demo_controllers():
    from rmp_gym.registry import ENVS
    from train.demo import QUICK

    assert set(QUICK) == {i for i in ENVS if i.startswith("rmp_gym/")}  # not other tests' ids
    for env_id, names in QUICK.items():
        assert "pretrained" in names and set(names) <= set(ENVS[env_id].demo)
