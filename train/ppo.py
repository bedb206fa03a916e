"""Train SB3 PPO on an rmp_gym environment, on the CPU.

    python -m train.ppo --config train/configs/goal_reaching_2d.toml --seed 0 --out runs/gr2d

One TOML file holds every hyperparameter (``train/configs/``); an optional top-level
``max_episode_steps`` shortens the training (and training-evaluation) episodes, not the
time limit of the environment the saved agent is evaluated in.  The run trains on the native
vector environment through the SB3 adapter, normalizes observations and rewards
(``VecNormalize``), evaluates the deterministic policy every ``eval.freq`` steps with the
safety metrics (success, collisions, V violations) through ``EvalCallback``, checkpoints every
``checkpoint.freq`` steps, logs to TensorBoard (``OUT/tb``) and shows the run's progress
(``train.progress``).
``--timesteps N`` sets the steps of the whole run (a short one: ``--timesteps 4096``).
Ctrl-C stops the run cleanly: it saves ``model.zip`` and ``vecnormalize.pkl`` as a finished
run does (and as its latest checkpoint).  Run the same command again after an interruption
and it resumes from the last checkpoint.
``--no-projection`` trains the unfiltered baseline (the nominal enters the tree unprojected).

OUT receives ``model.zip``, ``vecnormalize.pkl`` and ``agent.json`` (the algorithm, the env
spec, seed, config): the folder loads with ``agents.load_agent``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
import tomllib
from pathlib import Path

import numpy as np

from agents.sb3 import latest_checkpoint

#: The evaluation env's seed is the training seed plus this, so that the two never share starts.
EVAL_SEED_OFFSET = 10_000


def load_config(path) -> dict:
    """Read a training config (TOML)."""
    with open(path, "rb") as fh:
        return tomllib.load(fh)


#: What each trained variant changes in the config's env keywords, and whether it trains on
#: the Lagrangian reward: ``projected`` is RMPflow-CLF; ``residual`` the same learnable form
#: on the damped gds base, unprojected (the unsafe policy a practitioner would train);
#: ``lagrangian`` that env with PPO-Lagrangian on the safe-RL cost; ``unfiltered`` the
#: config's base nominal unprojected, with no damping at all (an ablation).
VARIANTS = {
    "projected": ({"projection": True}, False),
    "unfiltered": ({"projection": False}, False),
    "residual": ({"projection": False, "nominal": "gds"}, False),
    "lagrangian": ({"projection": False, "nominal": "gds"}, True),
}


def variant_kwargs(cfg: dict, variant: str) -> dict:
    """The env keywords of ``variant`` for config ``cfg``."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose one of {sorted(VARIANTS)}")
    return {**cfg.get("env_kwargs", {}), **VARIANTS[variant][0]}


def make_vec(env_id: str, num_envs: int, env_kwargs: dict, seed: int, max_episode_steps=None):
    """The native vector env behind the SB3 adapter, with the safety counts (SafetyMonitor)
    and episode statistics (VecMonitor); ``max_episode_steps``: a training horizon other than
    the registered time limit."""
    import gymnasium as gym
    from stable_baselines3.common.vec_env import VecMonitor

    import rmp_gym  # noqa: F401  (registers the environments)
    from rmp_gym.wrappers.sb3 import SB3VecEnv
    from train.safety import SafetyMonitor

    if max_episode_steps is not None:
        env_kwargs = {**env_kwargs, "max_episode_steps": int(max_episode_steps)}
    venv = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **env_kwargs
    )
    monitor = SafetyMonitor(SB3VecEnv(venv, seed=seed))
    return VecMonitor(monitor, info_keywords=("is_success", "cost"))


def env_spec(env_id: str, env_kwargs: dict) -> dict:
    """The spec of the single env ``env_id`` with ``env_kwargs``, as ``agent.json`` stores it."""
    import gymnasium as gym

    from agents.sb3 import spec_record

    env = gym.make(env_id, **env_kwargs)
    env.close()
    return spec_record(env.spec)


def check_resumable(out: Path, spec: dict) -> None:
    """Refuse to resume a run that was started for another environment or projection."""
    record_file = out / "agent.json"
    if not record_file.exists():
        return
    known = json.loads(record_file.read_text()).get("env_spec")
    if known != spec:
        was = "an unknown env" if known is None else f"{known['id']} with {known['kwargs']}"
        raise ValueError(
            f"{out} holds a run of {was}; cannot resume it as {spec['id']} with "
            f"{spec['kwargs']} (use another --out)"
        )


def policy_spec(ppo: dict, venv):
    """The policy class and its keyword arguments; pops ``policy``, ``net_arch`` and
    ``log_std_init`` from the ``[ppo]`` table ``ppo``.

    ``policy = "MlpPolicy"`` (default): SB3's MLP over the whole observation, layers
    ``net_arch``; ``"SharedRobotPolicy"`` (``agents.policies``): one MLP of layers
    ``net_arch`` shared by every robot of a multi-robot env (its layout read from ``venv``).
    """
    name = ppo.pop("policy", "MlpPolicy")
    net_arch, log_std = ppo.pop("net_arch", [64, 64]), ppo.pop("log_std_init", 0.0)
    if name == "MlpPolicy":
        return name, {"net_arch": net_arch, "log_std_init": log_std}
    if name != "SharedRobotPolicy":
        raise ValueError(f"unknown policy {name!r}; choose 'MlpPolicy' or 'SharedRobotPolicy'")
    from agents.policies import SharedRobotPolicy

    core = venv.get_attr("core")[0]
    kwargs = {"num_robots": core.num_robots, "per_robot": core.per_robot, "hidden": net_arch}
    return SharedRobotPolicy, {**kwargs, "log_std_init": log_std}


def new_normalization(cfg: dict, venv):
    """``venv`` under a fresh ``VecNormalize`` with the config's ``[normalize]`` settings."""
    from stable_baselines3.common.vec_env import VecNormalize

    norm = cfg.get("normalize", {})
    return VecNormalize(
        venv,
        norm_obs=norm.get("norm_obs", True),
        norm_reward=norm.get("norm_reward", True),
        clip_obs=norm.get("clip_obs", 10.0),
        gamma=cfg["ppo"]["gamma"],
    )


def new_ppo(cfg: dict, venv, seed: int, out: Path):
    """A fresh PPO model with the config's ``[ppo]`` hyperparameters (``policy``,
    ``net_arch`` and ``log_std_init`` choose the policy, see ``policy_spec``), TensorBoard
    logs under ``out/tb``."""
    from stable_baselines3 import PPO

    p = dict(cfg["ppo"])
    policy, policy_kwargs = policy_spec(p, venv)
    return PPO(
        policy,
        venv,
        seed=seed,
        device="cpu",
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(out / "tb"),
        verbose=0,
        **p,
    )


def lagrangian_env(venv, settings: dict, out: Path):
    """``venv`` under ``LagrangianReward`` with the config's ``[lagrangian]`` settings
    (``cost_limit``, ``lr``, ``multiplier``); a resumed run continues from its last λ."""
    from train.safety import LagrangianReward

    multiplier = float(settings.get("multiplier", 0.0))
    log = out / "training_safety.jsonl"
    if log.exists() and log.read_text().strip():
        last = json.loads(log.read_text().splitlines()[-1])
        multiplier = float(last.get("lagrange_multiplier", multiplier))
    return LagrangianReward(
        venv,
        cost_limit=float(settings.get("cost_limit", 0.0)),
        lr=float(settings.get("lr", 0.05)),
        multiplier=multiplier,
    )


def build_callbacks(
    cfg: dict, env_id: str, env_kwargs: dict, seed: int, out: Path, n_envs: int, lagrangian: bool
):
    """EvalCallback with the safety metrics, CheckpointCallback (steps ÷ n_envs) and the
    training-time safety totals (with the Lagrange multiplier's update)."""
    from stable_baselines3.common.callbacks import (
        BaseCallback,
        CallbackList,
        CheckpointCallback,
        EvalCallback,
    )
    from stable_baselines3.common.vec_env import VecNormalize

    from train.safety import LagrangianReward, SafetyMonitor, TrainingSafety, find_wrapper

    ev = cfg.get("eval", {})
    episodes = int(ev.get("episodes", 32))
    horizon = cfg.get("max_episode_steps")
    eval_env = make_vec(env_id, min(episodes, 16), env_kwargs, seed + EVAL_SEED_OFFSET, horizon)
    eval_monitor = find_wrapper(eval_env, SafetyMonitor)
    if lagrangian:  # the same wrapper chain as training (SB3 syncs VecNormalize along it),
        eval_env = LagrangianReward(eval_env, cost_limit=0.0)  # λ = 0: the true reward
    eval_env = VecNormalize(
        eval_env,
        training=False,
        norm_reward=False,
        clip_obs=cfg.get("normalize", {}).get("clip_obs", 10.0),
    )

    class LogSafety(BaseCallback):
        """After each evaluation: log and print the safety tallies of the eval episodes."""

        def _on_step(self) -> bool:
            stats = eval_monitor.pop_stats()
            for key, value in stats.items():
                self.logger.record(f"eval/{key}", value)
            parent = self.parent
            print(
                f"[eval] steps={self.num_timesteps} reward={parent.last_mean_reward:.2f} "
                f"success={stats['success_rate']:.2f} collision_steps={stats['collision_steps']} "
                f"V_violations={stats['lyapunov_violations']}",
                flush=True,
            )
            entry = {
                "timesteps": int(self.num_timesteps),
                "mean_reward": float(parent.last_mean_reward),
                **stats,
            }
            with open(out / "evaluations.jsonl", "a") as fh:
                fh.write(json.dumps(entry) + "\n")
            return True

    freq = max(int(ev.get("freq", 20_000)) // n_envs, 1)
    eval_cb = EvalCallback(
        eval_env,
        n_eval_episodes=episodes,
        eval_freq=freq,
        deterministic=True,
        callback_after_eval=LogSafety(),
        verbose=0,
    )
    ck = cfg.get("checkpoint", {})
    ck_cb = CheckpointCallback(
        save_freq=max(int(ck.get("freq", 20_000)) // n_envs, 1),
        save_path=str(out / "checkpoints"),
        save_vecnormalize=True,
    )
    return CallbackList([eval_cb, ck_cb, TrainingSafety(out)])


def train(
    cfg: dict,
    seed: int,
    out,
    env_id: str | None = None,
    variant: str = "projected",
    progress_bar: bool = True,
    config_path: str | None = None,
) -> Path:
    """Train (or resume) a PPO agent of ``variant`` (``VARIANTS``) as ``cfg`` says (read from
    ``config_path``, if from a file); returns the output folder."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from train.progress import RunProgress, interruptible

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env_id = env_id or cfg["env"]
    env_kwargs = variant_kwargs(cfg, variant)
    n_envs = int(cfg.get("num_envs", 8))
    total = int(cfg["total_timesteps"])
    torch.set_num_threads(1)

    spec = env_spec(env_id, env_kwargs)
    venv = make_vec(env_id, n_envs, env_kwargs, seed, cfg.get("max_episode_steps"))
    if VARIANTS[variant][1]:
        venv = lagrangian_env(venv, cfg.get("lagrangian", {}), out)
    ckpt, ckpt_norm = latest_checkpoint(out / "checkpoints")
    if ckpt is not None:
        check_resumable(out, spec)
        venv = VecNormalize.load(str(ckpt_norm), venv) if ckpt_norm else VecNormalize(venv)
        model = PPO.load(ckpt, env=venv, device="cpu")
        print(f"resuming from {ckpt.name} at {model.num_timesteps} steps", flush=True)
    else:
        venv = new_normalization(cfg, venv)
        model = new_ppo(cfg, venv, seed, out)
    remaining = total - model.num_timesteps
    record = {
        "algo": "ppo",
        "env_spec": spec,
        "seed": seed,
        "config": cfg,
        "variant": variant,
        "command": None
        if config_path is None
        else f"python -m train.ppo --config {config_path} --seed {seed} --out {out}"
        + f" --variant {variant}",
    }
    (out / "agent.json").write_text(json.dumps(record, indent=2))
    start = time.time()
    interrupted = False
    with interruptible():
        if remaining > 0:
            callbacks = build_callbacks(
                cfg, env_id, env_kwargs, seed, out, n_envs, VARIANTS[variant][1]
            )
            if progress_bar:
                callbacks.callbacks.append(RunProgress(total))
            try:
                model.learn(
                    remaining,
                    callback=callbacks,
                    reset_num_timesteps=ckpt is None,
                    tb_log_name="ppo",
                )
            except KeyboardInterrupt:
                interrupted = True
        wall = time.time() - start
        save_run(model, venv, out, interrupted)
    record.update(
        wall_clock_s=round(wall, 1),
        timesteps=int(model.num_timesteps),
        steps_per_s=round(max(model.num_timesteps - (total - remaining), 0) / max(wall, 1e-9), 1),
        interrupted=interrupted,
    )
    (out / "agent.json").write_text(json.dumps(record, indent=2))
    print(f"saved {out}/model.zip after {model.num_timesteps} steps ({wall:.0f} s)", flush=True)
    return out


def save_run(model, venv, out: Path, interrupted: bool = False) -> None:
    """Write ``model.zip`` and ``vecnormalize.pkl`` into ``out``; an interrupted run also
    leaves them as its latest checkpoint, so that the same command resumes from there."""
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    if interrupted:
        folder = out / "checkpoints"
        folder.mkdir(exist_ok=True)
        steps = int(model.num_timesteps)
        model.save(folder / f"rl_model_{steps}_steps.zip")
        venv.save(str(folder / f"rl_model_vecnormalize_{steps}_steps.pkl"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="TOML file with every hyperparameter")
    ap.add_argument("--env", default=None, help="environment id (default: the config's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="output folder (resumed if it has checkpoints)")
    ap.add_argument(
        "--variant",
        default="projected",
        choices=sorted(VARIANTS),
        help="projected (RMPflow-CLF, default), residual (gds base, unprojected), lagrangian "
        "(residual with PPO-Lagrangian) or unfiltered (no damping, unprojected: an ablation)",
    )
    ap.add_argument(
        "--timesteps",
        type=int,
        default=None,
        help="steps of the whole run (default: the config's total_timesteps)",
    )
    ap.add_argument("--no-progress", action="store_true", help="hide the progress display")
    args = ap.parse_args(argv)
    if args.timesteps is not None and args.timesteps < 1:
        ap.error("--timesteps must be at least 1")
    np.set_printoptions(precision=3)
    cfg = load_config(args.config)
    if args.timesteps is not None:
        cfg["total_timesteps"] = args.timesteps
    with stopped_quietly():
        train(
            cfg,
            args.seed,
            args.out,
            args.env,
            variant=args.variant,
            progress_bar=not args.no_progress,
            config_path=args.config,
        )


@contextlib.contextmanager
def stopped_quietly():
    """A Ctrl-C before training starts (while the envs are made and compiled) ends the
    command with one line and exit status 130, not a traceback."""
    try:
        yield
    except KeyboardInterrupt:
        print("\ninterrupted (Ctrl-C) before training started: nothing saved", flush=True)
        raise SystemExit(130) from None


if __name__ == "__main__":
    main()
