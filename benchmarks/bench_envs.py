"""Environment throughput: the native batched vector envs against Gymnasium's SyncVectorEnv.

For each environment id and batch size B this measures env-steps per second (B × steps / s)
of ``gymnasium.make_vec(id, B, vectorization_mode="vector_entry_point")`` (one batched
simulation) and of ``vectorization_mode="sync"`` (B single envs stepped in a Python loop), on
uniformly random actions, in the same run, and reports their ratio (each the best of a few
timed runs). Large sync batches are slow, so they are timed over only a few steps.

    .venv/bin/python benchmarks/bench_envs.py                 # table on stdout
    .venv/bin/python benchmarks/bench_envs.py --write docs/benchmarks-envs.md
    .venv/bin/python benchmarks/bench_envs.py --quick         # small batches only
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)

CASES = [
    ("rmp_gym/GoalReaching2D-v0", {}, "2D goal reaching", (1, 64, 1024, 4096)),
    (
        "rmp_gym/MultiRobotGoalReaching-v0",
        {"num_robots": 10},
        "10-robot goal reaching",
        (1, 64, 256, 1024, 4096),
    ),
    ("rmp_gym/FormationPreservation-v0", {}, "formation (5 robots)", (1, 64, 1024, 4096)),
]


def steps_for(B: int, budget: float, per_env_step: float, lo: int = 3, hi: int = 300) -> int:
    """How many vector steps fit a time budget, given a guess of the cost per env-step."""
    return int(np.clip(budget / max(per_env_step * B, 1e-9), lo, hi))


def time_env(env, n_steps: int, repeats: int, seed: int = 0) -> float:
    """Env-steps per second of ``n_steps`` random-action steps (after one warm-up step), the
    best of ``repeats`` runs (the least disturbed by other processes)."""
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    space = env.action_space
    actions = rng.uniform(-1, 1, (n_steps + 1, *space.shape)).astype(np.float32)
    env.step(actions[0])
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for a in actions[1:]:
            env.step(a)
        best = min(best, time.perf_counter() - t0)
    return env.num_envs * n_steps / best


def measure(env_id, kwargs, B, budget):
    native = gym.make_vec(env_id, num_envs=B, vectorization_mode="vector_entry_point", **kwargs)
    native_sps = time_env(native, steps_for(B, budget, 2e-5), repeats=3)
    native.close()
    sync = gym.make_vec(env_id, num_envs=B, vectorization_mode="sync", **kwargs)
    sync_sps = time_env(sync, steps_for(B, budget, 1.5e-3), repeats=3 if B <= 64 else 2)
    sync.close()
    return native_sps, sync_sps


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", help="write the markdown table to this file")
    ap.add_argument("--quick", action="store_true", help="batch sizes up to 256 only")
    ap.add_argument("--budget", type=float, default=1.5, help="seconds per measurement")
    args = ap.parse_args()
    rows = []
    for env_id, kwargs, label, sizes in CASES:
        for B in sizes:
            if args.quick and B > 256:
                continue
            native, sync = measure(env_id, kwargs, B, args.budget)
            rows.append((label, B, native, sync, native / sync))
            print(
                f"{label:24s} B={B:5d}  native {native:12,.0f}/s  sync {sync:10,.0f}/s  "
                f"ratio {native / sync:7.1f}x",
                flush=True,
            )
    lines = [
        "| environment | B | native vector env (env-steps/s) | SyncVectorEnv (env-steps/s) "
        "| ratio |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, B, native, sync, ratio in rows:
        lines.append(f"| {label} | {B} | {native:,.0f} | {sync:,.0f} | {ratio:.1f}× |")
    table = "\n".join(lines)
    machine = (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}"
    )
    if args.write:
        with open(args.write, "w") as fh:
            fh.write(HEADER.format(machine=machine) + table + "\n" + FOOTER)
    print(table)


HEADER = """# Environment throughput

Env-steps per second (batch size × steps / wall time) on uniformly random actions, with the
default arguments (potential nominal, projection on), for the native batched vector env
(`gymnasium.make_vec(id, num_envs=B, vectorization_mode="vector_entry_point")`: one batched
simulation) and for Gymnasium's `SyncVectorEnv` of B single envs
(`vectorization_mode="sync"`), measured in the same run (best of 2–3 timed runs each; a sync
batch of 1024 or more is timed over only 3 steps); the ratio is native / sync.
Regenerate with `.venv/bin/python benchmarks/bench_envs.py --write docs/benchmarks-envs.md`.

Machine: {machine}.

"""

FOOTER = """
Timings on a small machine shared with other work slow both columns alike; ratios from
repeated runs agree to about ±10 %.

## Where the time goes

A control period is one RK4 step of the closed loop (four tree evaluations, the first shared
with the certificate reported in `info`) plus one evaluation of V at its end (V at its start is
the previous step's); step control almost never subdivides with the projection on. For the
10-robot task the four tree evaluations dominate: the root resolve of the 20 × 20 metric (a
batched Cholesky factorisation and substitution), the all-pairs distance map's pushforward and
pullback over 45 pairs (on component arrays, assembled as a graph Laplacian), and the goal
attractor's potential for V (a 40-node Gauss–Legendre rule per block). The simulator, the task
and the environment layer (observation, `info`, autoreset) add little. The single env, the
unit of the sync column, is mostly Python overhead of the same four evaluations at B = 1.
Batches larger than the simulator's `chunk` (about 330 instances for the 10-robot tree) are
integrated chunk by chunk, so their per-instance cost stays at the B ≈ 256 level instead of
growing with cache misses. Profile a configuration with
`python -m cProfile -s tottime benchmarks/bench_envs.py --quick`.
"""


if __name__ == "__main__":
    main()
