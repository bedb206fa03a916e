"""Where a batched env-step's time goes: the native vector env of an id profiled over random
steps (cProfile on this thread's CPU time, so that other processes' load counts less), its
functions' own time summed by layer.

    .venv/bin/python -m benchmarks.profile_step --env rmp_gym/GoalReaching2D-v0 --batch 4096
    .venv/bin/python -m benchmarks.profile_step --env rmp_gym/MultiRobotGoalReaching-v0 \
        --batch 1024 --top 15

Layers: the compiled kernels (``rmp_gym/rmp/_kernels.py``), the rest of ``rmp_gym/rmp`` (the
tree's and the fused edges' Python), the simulator's Python (``rmp_gym/sim``), the tasks
(clearance, success, distances), the env layer (``rmp_gym/envs``, ``rmp_gym/observations.py``)
and numpy itself called from any of them; profiling adds a little per Python call.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rmp_gym  # noqa: E402, F401  (registers the environments)

LAYERS = (  # (path fragment, layer), the first match wins
    ("rmp/_kernels.py", "compiled kernels"),
    ("rmp_gym/rmp/", "rmp Python (tree, fused edges)"),
    ("rmp_gym/sim/", "simulator Python"),
    ("rmp_gym/tasks/", "tasks (clearance, success, distances)"),
    ("rmp_gym/envs/", "env layer (core, vector env, observation)"),
    ("rmp_gym/observations.py", "env layer (core, vector env, observation)"),
)


def layer(path: str) -> str:
    path = path.replace(os.sep, "/")
    return next((name for part, name in LAYERS if part in path), "numpy and builtins")


def profile(env_id: str, batch: int, steps: int, seed: int = 0) -> pstats.Stats:
    """cProfile (thread CPU time) of ``steps`` random steps after five warm-up steps."""
    env = gym.make_vec(env_id, num_envs=batch, vectorization_mode="vector_entry_point")
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps + 5, *env.action_space.shape)).astype(np.float32)
    for a in actions[:5]:
        env.step(a)
    prof = cProfile.Profile(time.thread_time)
    prof.enable()
    for a in actions[5:]:
        env.step(a)
    prof.disable()
    env.close()
    return pstats.Stats(prof)


def by_layer(stats: pstats.Stats) -> dict:
    """Seconds of own time per layer."""
    out = {}
    for (path, _, _), (_, _, own, _, _) in stats.stats.items():
        out[layer(path)] = out.get(layer(path), 0.0) + own
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="rmp_gym/GoalReaching2D-v0")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--top", type=int, default=0, help="also list the N costliest functions")
    args = ap.parse_args(argv)
    stats = profile(args.env, args.batch, args.steps)
    layers = by_layer(stats)
    total = sum(layers.values())
    print(f"{args.env}, B = {args.batch}: {total / args.steps * 1e3:.3f} ms CPU per step")
    for name, seconds in sorted(layers.items(), key=lambda kv: -kv[1]):
        per_step = seconds / args.steps
        print(
            f"  {name:44s} {per_step * 1e3:7.3f} ms  {per_step / args.batch * 1e9:7.1f} ns/inst"
            f"  {100 * seconds / total:5.1f} %"
        )
    if args.top:
        stats.sort_stats("tottime").print_stats(args.top)
    return layers


if __name__ == "__main__":
    main()
