"""Train one parameter-shared, decentralized PPO policy for every robot of a team.

    python -m train.marl --config train/configs/decentralized.toml --seed 0 --out runs/dec
    python -m train.marl --config train/configs/crowd_decentralized.toml --seed 0 --out runs/cd

The env is ``rmp_gym.marl.sb3.SharedPolicyVecEnv`` of the config's ``env`` (a registered
multi-robot id: ``rmp_gym/MultiRobotGoalReaching-v0`` or ``rmp_gym/MultiRobotCrowd-v0``, its
registered keywords under ``[env_kwargs]``): ``num_teams`` teams as one native batch, one SB3
slot per robot.  With ``team_sizes = [4, 10]``, say, it is ``num_teams`` teams of each size,
each size a batch of its own (``rmp_gym.marl.sb3.MixedTeamsVecEnv``), and
``env_kwargs.num_robots`` is the size the agent's record names.  ``num_neighbours`` and the
optional ``num_obstacles`` are the per-robot observation's k and m (``rmp_gym.marl.agents``;
m defaults to 4 where the task has obstacles, else 0).  The run folder holds ``model.zip``,
``vecnormalize.pkl`` and ``agent.json`` (``kind = "decentralized"``, k and m, the algorithm,
the command); the agent then runs at any team size (``python -m train.evaluate
--controllers <folder> --num-robots 40``).

``--variant`` trains the baselines of ``train.ppo.VARIANTS`` on the same per-robot form:
``unfiltered`` and ``residual`` change the env keywords (the goal leaves unprojected),
``lagrangian`` also prices every slot's reward with the team's safe-RL cost (PPO-Lagrangian,
the config's ``[lagrangian]``).  Checkpoints are kept every ``[checkpoint] freq`` robot-steps,
so that a baseline whose parameters become NaN keeps its last one (``train.study``).
``--timesteps N`` sets the robot-steps of the run; Ctrl-C stops it and saves it as a finished
run (``train.ppo``).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from train.ppo import (
    VARIANTS,
    env_spec,
    lagrangian_env,
    load_config,
    new_normalization,
    new_ppo,
    save_run,
    stopped_quietly,
    variant_kwargs,
)


def make_env(cfg: dict, seed: int):
    """The shared-policy VecEnv of the config, with episode statistics and the safety counts."""
    from stable_baselines3.common.vec_env import VecMonitor

    from rmp_gym.marl.sb3 import MixedTeamsVecEnv, SharedPolicyVecEnv
    from train.safety import SafetyMonitor

    views = dict(num_neighbours=int(cfg["num_neighbours"]), num_obstacles=cfg.get("num_obstacles"))
    if "team_sizes" in cfg:  # num_teams teams of each size; num_robots is the evaluation's
        kwargs = {k: v for k, v in cfg.get("env_kwargs", {}).items() if k != "num_robots"}
        venv = MixedTeamsVecEnv.registered(
            cfg["env"], int(cfg["num_teams"]), cfg["team_sizes"], seed=seed, **views, **kwargs
        )
    else:
        venv = SharedPolicyVecEnv.registered(
            cfg["env"], int(cfg["num_teams"]), seed=seed, **views, **cfg.get("env_kwargs", {})
        )
    monitor = SafetyMonitor(venv)
    return VecMonitor(monitor, info_keywords=("is_success",))


def train(
    cfg: dict,
    seed: int,
    out,
    config_path: str | None = None,
    variant: str = "projected",
    progress: bool = True,
) -> Path:
    """Train ``variant`` (``train.ppo.VARIANTS``) as ``cfg`` says; returns the run folder.
    ``progress``: show the run's progress (``train.progress``).  Ctrl-C stops the run and
    saves it as a finished one (``train.ppo.save_run``)."""
    import torch
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    from train.progress import RunProgress, interruptible
    from train.safety import TrainingSafety

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    cfg = {**cfg, "env_kwargs": variant_kwargs(cfg, variant)}
    venv = make_env(cfg, seed)
    if VARIANTS[variant][1]:
        venv = lagrangian_env(venv, cfg.get("lagrangian", {}), out)
    venv = new_normalization(cfg, venv)
    model = new_ppo(cfg, venv, seed, out)
    record = {
        "kind": "decentralized",
        "algo": "ppo",
        "env_spec": env_spec(cfg["env"], cfg["env_kwargs"]),
        "num_neighbours": int(cfg["num_neighbours"]),
        "num_obstacles": venv.get_attr("m")[0],
        "seed": seed,
        "config": cfg,
        "variant": variant,
        "command": None
        if config_path is None
        else f"python -m train.marl --config {config_path} --seed {seed} --out {out}"
        + f" --variant {variant}",
    }
    (out / "agent.json").write_text(json.dumps(record, indent=2))
    every = int(cfg.get("checkpoint", {}).get("freq", 500_000))
    checkpoints = CheckpointCallback(
        save_freq=max(every // venv.num_envs, 1),
        save_path=str(out / "checkpoints"),
        save_vecnormalize=True,
    )
    start = time.time()
    total = int(cfg["total_timesteps"])
    callbacks = [checkpoints, TrainingSafety(out)]
    if progress:
        callbacks.append(RunProgress(total, unit="robot-steps"))
    interrupted = False
    with interruptible():
        try:
            model.learn(total, callback=CallbackList(callbacks), tb_log_name="ppo")
        except KeyboardInterrupt:
            interrupted = True
        wall = time.time() - start
        save_run(model, venv, out, interrupted)
    record.update(
        timesteps=int(model.num_timesteps),
        wall_clock_s=round(wall, 1),
        steps_per_s=round(model.num_timesteps / max(wall, 1e-9), 1),
        interrupted=interrupted,
    )
    (out / "agent.json").write_text(json.dumps(record, indent=2))
    print(f"saved {out}/model.zip after {model.num_timesteps} robot-steps ({wall:.0f} s)")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="robot-steps of the whole run (default: the config's total_timesteps)",
    )
    ap.add_argument("--variant", default="projected", choices=sorted(VARIANTS))
    ap.add_argument("--no-progress", action="store_true", help="hide the progress display")
    args = ap.parse_args(argv)
    if args.timesteps is not None and args.timesteps < 1:
        ap.error("--timesteps must be at least 1")
    cfg = load_config(args.config)
    if args.timesteps is not None:
        cfg["total_timesteps"] = args.timesteps
    with stopped_quietly():
        train(cfg, args.seed, args.out, args.config, args.variant, not args.no_progress)


if __name__ == "__main__":
    main()
