"""What RL Baselines3 Zoo steps against the native vector env, through SB3's VecEnv interface.

RL Zoo (``python -m rl_zoo3.train``) makes its training env with SB3's ``make_vec_env``: a
``DummyVecEnv`` of ``n_envs`` single envs, each in a ``Monitor``, stepped one after the other in
Python.  ``python -m train.ppo`` gives PPO the native batched vector env through
``rmp_gym.wrappers.sb3.SB3VecEnv`` (with ``VecMonitor``).  For each environment, at the
``n_envs`` of ``train/zoo/ppo.yml``, this measures env-steps per second of both on uniformly
random actions (best of three timed runs) and, with ``--ppo``, PPO's training throughput on
both (the same hyperparameters, learning included), in the same run.

    .venv/bin/python benchmarks/bench_zoo.py            # env stepping
    .venv/bin/python benchmarks/bench_zoo.py --ppo      # and PPO training (a few minutes)
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)

CASES = [  # id, keyword arguments and n_envs of train/zoo/ppo.yml
    ("rmp_gym/GoalReaching2D-v0", {"nominal": "potential"}, 16),
    ("rmp_gym/MultiRobotGoalReaching-v0", {"nominal": "potential", "num_robots": 10}, 8),
    ("rmp_gym/FormationPreservation-v0", {"nominal": "potential"}, 16),
]


def zoo_vec_env(env_id: str, kwargs: dict, n_envs: int):
    """RL Zoo's default training env: ``make_vec_env`` (a ``DummyVecEnv`` of ``Monitor``-ed
    single envs)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    return make_vec_env(env_id, n_envs=n_envs, seed=0, env_kwargs=kwargs, vec_env_cls=DummyVecEnv)


def native_vec_env(env_id: str, kwargs: dict, n_envs: int):
    """``train.ppo``'s training env: the native vector env through the SB3 adapter."""
    from stable_baselines3.common.vec_env import VecMonitor

    from rmp_gym.wrappers.sb3 import SB3VecEnv

    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point", **kwargs)
    return VecMonitor(SB3VecEnv(venv, seed=0))


def steps_per_second(venv, n_steps: int, repeats: int = 3) -> float:
    """Env-steps per second of ``n_steps`` random-action steps, the best of ``repeats``."""
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (n_steps, venv.num_envs, *venv.action_space.shape))
    venv.reset()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions.astype(np.float32):
            venv.step(a)
        best = min(best, time.perf_counter() - t0)
    return venv.num_envs * n_steps / best


def ppo_steps_per_second(venv, timesteps: int) -> float:
    """PPO's training throughput (env-steps per second, learning included) on ``venv``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    n_steps = max(timesteps // (2 * venv.num_envs), 32)
    model = PPO(
        "MlpPolicy",
        VecNormalize(venv, gamma=0.995),
        n_steps=n_steps,
        batch_size=min(512, n_steps * venv.num_envs),
        n_epochs=10,
        gamma=0.995,
        device="cpu",
        seed=0,
        policy_kwargs={"net_arch": [64, 64]},
    )
    t0 = time.perf_counter()
    model.learn(timesteps)
    return model.num_timesteps / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=150, help="vector steps per timed run")
    ap.add_argument("--ppo", type=int, nargs="?", const=16_384, default=0, help="PPO steps")
    args = ap.parse_args()
    lines = [
        "| environment | n_envs | RL Zoo's DummyVecEnv (env-steps/s) | native (env-steps/s) "
        "| ratio |",
        "|---|---:|---:|---:|---:|",
    ]
    for env_id, kwargs, n_envs in CASES:
        zoo = steps_per_second(zoo_vec_env(env_id, kwargs, n_envs), args.steps)
        ours = steps_per_second(native_vec_env(env_id, kwargs, n_envs), args.steps)
        lines.append(f"| {env_id} | {n_envs} | {zoo:,.0f} | {ours:,.0f} | {ours / zoo:.1f}× |")
        print(lines[-1], flush=True)
        if args.ppo:
            zoo = ppo_steps_per_second(zoo_vec_env(env_id, kwargs, n_envs), args.ppo)
            ours = ppo_steps_per_second(native_vec_env(env_id, kwargs, n_envs), args.ppo)
            lines.append(
                f"| PPO on {env_id} | {n_envs} | {zoo:,.0f} | {ours:,.0f} | {ours / zoo:.1f}× |"
            )
            print(lines[-1], flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
