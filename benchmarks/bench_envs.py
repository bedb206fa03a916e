"""Environment throughput: the native batched vector envs against Gymnasium's SyncVectorEnv,
the single env against the reference-style solve, and training throughput.

For each environment id and batch size B this measures env-steps per second (B × steps / s)
of ``gymnasium.make_vec(id, B, vectorization_mode="vector_entry_point")`` (one batched
simulation) and of ``vectorization_mode="sync"`` (B single envs stepped in a Python loop), on
uniformly random actions, in the same run, and reports their ratio (each the best of a few
timed runs). Large sync batches are slow, so they are timed over only a few steps. The single
env (``gymnasium.make``) is timed step by step on the compiled path and on the numpy path,
interleaved with the reference-style 2D solve of ``benchmarks/reference_style.py``. With
``--train``, PPO's throughput including learning on every shipped config
(``benchmarks/bench_train.py``) is appended.

    .venv/bin/python benchmarks/bench_envs.py                 # tables on stdout
    .venv/bin/python benchmarks/bench_envs.py --train --write docs/benchmarks-envs.md
    .venv/bin/python benchmarks/bench_envs.py --quick         # small batches only
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rmp_gym  # noqa: E402, F401  (registers the environments)
from benchmarks import bench_peer, reference_style  # noqa: E402
from benchmarks.bench_tree import time_interleaved  # noqa: E402
from rmp_gym.rmp import fused  # noqa: E402
from rmp_gym.tasks import MultiRobotParams  # noqa: E402

CASES = [
    ("rmp_gym/GoalReaching2D-v0", {}, "2D goal reaching", (1, 64, 1024, 4096)),
    (
        "rmp_gym/MultiRobotGoalReaching-v0",
        {"num_robots": 10},
        "10-robot goal reaching",
        (1, 64, 256, 1024, 4096),
    ),
    ("rmp_gym/FormationPreservation-v0", {}, "formation (5 robots)", (1, 64, 1024, 4096)),
    ("rmp_gym/ClutteredGoalReaching2D-v0", {}, "cluttered 2D", (1, 16, 64, 1024)),
    (  # the default ring (radius 15) holds at most 46 robots (check_feasible)
        "rmp_gym/MultiRobotGoalReaching-v0",
        {"params": MultiRobotParams(num_robots=50, radius=20.0)},
        "50-robot goal reaching",
        (1, 16, 64),
    ),
    (  # the default ring (radius 30) is too tight to sample 100 starts 1.5 apart
        "rmp_gym/MultiRobotGoalReaching-v0",
        {"params": MultiRobotParams(num_robots=100, radius=40.0)},
        "100-robot goal reaching",
        (1, 16),
    ),
]
SINGLE = [case[:3] for case in CASES[:4]]
#: Targets (issue 14), as ratios measured in one process.
TARGET_STEP_PER_REFERENCE = 2.0  # the single 2D env's step, in reference-style solves
TARGET_SINGLE_SPEEDUP = 5.0  # the single envs against today's (the numpy path)
TARGET_VECTOR_STEP_PER_REFERENCE = 0.01  # one 2D env-step per instance at B = 4096
TARGET_TEAM_RATIO = 50.0  # 10 robots, native over sync, at B = 256


def reference_solve_s(repeats: int = 5) -> float:
    """Seconds per reference-style 2D solve (at the RMPflow example's start state), the best
    of ``repeats`` timed loops of about 0.05 s."""
    tree = reference_style.tree_2d()
    q, qd = np.array([2.5, -3.2]), np.array([-1.0, 1.0])
    return time_interleaved({"r": lambda: tree.solve(q, qd)}, 0.05 * repeats, repeats)["r"]


def single_env(env_id: str, kwargs: dict, budget: float) -> dict:
    """µs per step of the single env on the compiled and the numpy path, and of the
    reference-style 2D solve, interleaved."""
    rng = np.random.default_rng(0)

    def stepper(env):
        env.reset(seed=0)
        actions = iter(rng.uniform(-1, 1, (10**6, *env.action_space.shape)))

        def step():
            _, _, terminated, truncated, _ = env.step(next(actions))
            if terminated or truncated:
                env.reset()

        return step

    compiled = stepper(gym.make(env_id, **kwargs))
    with fused.numpy_path():
        plain = stepper(gym.make(env_id, **kwargs))

    def numpy_step():
        with fused.numpy_path():
            plain()

    tree = reference_style.tree_2d()
    q, qd = np.array([2.5, -3.2]), np.array([-1.0, 1.0])
    fns = {"compiled": compiled, "numpy": numpy_step, "reference": lambda: tree.solve(q, qd)}
    return {k: v * 1e6 for k, v in time_interleaved(fns, budget).items()}


def steps_for(B: int, budget: float, per_env_step: float, lo: int = 3, hi: int = 300) -> int:
    """How many vector steps fit a time budget, given a guess of the cost per env-step."""
    return int(np.clip(budget / max(per_env_step * B, 1e-9), lo, hi))


def time_env(env, n_steps: int, repeats: int, seed: int = 0, between=None) -> float:
    """Env-steps per second of ``n_steps`` random-action steps (after one warm-up step), the
    best of ``repeats`` runs (the least disturbed by other processes); ``between()`` runs
    after each (to time something else interleaved with them)."""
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
        if between is not None:
            between()
    return env.num_envs * n_steps / best


def measure(env_id, kwargs, B, budget):
    """``(native env-steps/s, sync env-steps/s, s per reference-style 2D solve)``, the
    reference timed between the native runs."""
    ref = [np.inf]

    def reference():
        ref[0] = min(ref[0], reference_solve_s(repeats=1))

    native = gym.make_vec(
        env_id, num_envs=B, vectorization_mode="vector_entry_point", num_threads=1, **kwargs
    )
    native_sps = time_env(native, steps_for(B, budget, 2e-5), repeats=3, between=reference)
    native.close()
    sync = gym.make_vec(env_id, num_envs=B, vectorization_mode="sync", **kwargs)
    sync_sps = time_env(sync, steps_for(B, budget, 1.5e-3), repeats=3 if B <= 64 else 2)
    sync.close()
    return native_sps, sync_sps, ref[0]


def single_table(budget: float) -> str:
    lines = [
        "| environment | single env step, compiled (µs) | numpy path (µs) | speed-up "
        "| reference-style 2D solve (µs) | step ÷ reference-style solve | targets met |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for env_id, kwargs, label in SINGLE:
        r = single_env(env_id, kwargs, budget)
        speedup, per_ref = r["numpy"] / r["compiled"], r["compiled"] / r["reference"]
        met = []
        if label.startswith(("2D", "10-robot")):
            ok = speedup >= TARGET_SINGLE_SPEEDUP
            met.append(f"speed-up ≥ {TARGET_SINGLE_SPEEDUP:g}×: " + ("yes" if ok else "**no**"))
        if label.startswith("2D"):
            ok = per_ref <= TARGET_STEP_PER_REFERENCE
            met.append(f"≤ {TARGET_STEP_PER_REFERENCE:g} solves: " + ("yes" if ok else "**no**"))
        lines.append(
            f"| {label} | {r['compiled']:.0f} | {r['numpy']:.0f} | {speedup:.1f}× "
            f"| {r['reference']:.0f} | {per_ref:.2f} | {'; '.join(met) or '–'} |"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines)


def vector_table(quick: bool, budget: float) -> str:
    rows = []
    for env_id, kwargs, label, sizes in CASES:
        for B in sizes:
            if quick and B > 256:
                continue
            native, sync, ref = measure(env_id, kwargs, B, budget)
            rows.append((label, B, native, sync, native / sync, 1.0 / native / ref))
            print(
                f"{label:24s} B={B:5d}  native {native:12,.0f}/s  sync {sync:10,.0f}/s  "
                f"ratio {native / sync:7.1f}x  env-step/ref {rows[-1][-1]:.4f}",
                flush=True,
            )
    lines = [
        "| environment | B | native vector env (env-steps/s) | SyncVectorEnv (env-steps/s) "
        "| ratio | one env-step ÷ reference-style solve |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for label, B, native, sync, ratio, per_ref in rows:
        lines.append(
            f"| {label} | {B} | {native:,.0f} | {sync:,.0f} | {ratio:.1f}× | {per_ref:.4f} |"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", help="write the markdown tables to this file")
    ap.add_argument("--quick", action="store_true", help="batch sizes up to 256 only")
    ap.add_argument("--train", action="store_true", help="append PPO training throughput")
    ap.add_argument("--budget", type=float, default=1.5, help="seconds per measurement")
    args = ap.parse_args(argv)
    single = single_table(args.budget)
    vector = vector_table(args.quick, args.budget)
    train = ""
    if args.train:
        from benchmarks import bench_train

        train = TRAIN.format(table=bench_train.table(bench_train.run()))
    machine = (
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}, "
        f"compiled path {'on' if fused.ENABLED else 'off'}"
    )
    text = HEADER.format(machine=machine, single=single) + vector + "\n" + FOOTER + train
    if args.write:  # the side-by-side section is bench_peer's: kept as it is
        kept = bench_peer.kept_section(args.write)
        text = text.rstrip("\n") + "\n" + kept if kept else text
        with open(args.write, "w") as fh:
            fh.write(text)
    print(text)


HEADER = """# Environment throughput

Regenerate with `.venv/bin/python -m benchmarks --write` (this file and docs/benchmarks.md;
this file alone: `.venv/bin/python benchmarks/bench_envs.py --train --write
docs/benchmarks-envs.md`). Absolute figures on a small machine shared with other work vary by
a factor of 2–4 between runs; the ratios, each measured within one process, are what to
compare.

Machine: {machine}.

## The single env

One `env.step` of the single env (`gymnasium.make`, what `SyncVectorEnv`, SB3's
`DummyVecEnv` and the RL Zoo step), on the compiled path (numba kernels, the default) and on
the numpy path (`RMP_GYM_NUMPY=1`: the code before the kernels), interleaved with the
reference-style 2D RMPflow solve (`benchmarks/reference_style.py`: one Python object per
node, dense Jacobians, pseudo-inverse), best of several repeats each. Targets (issue 14): a
2D step at most 2 reference-style solves; the 2D and the 10-robot steps 5× faster than the
numpy path.

{single}

Both paths run the same environment code and the same simulator logic: the compiled path
replaces the tree's root edges, resolve and V (`rmp_gym/rmp/fused.py`) and the RK4 substep
(`rk4_substep` in `rmp_gym/rmp/_kernels.py`), one kernel for the single env and every batch
size, and tests/test_compiled.py holds it to the numpy path to 1e-12 (every field of the step's
result, on random trees, states and actions). docs/benchmarks.md splits a step into its
parts: the tree and the substep now take about a third of it, and the environment layer
(action check, reward, success, observation and the fifteen-key `info`), numpy on arrays of
two numbers, about half. That layer is where the rest of the gap to the 5× target lies: at
B = 1 every numpy call costs about 1 µs whatever its size, and the layer makes dozens.

## Native vector envs against SyncVectorEnv

Env-steps per second (batch size × steps / wall time) on uniformly random actions, with the
default arguments (potential nominal, projection on), for the native batched vector env
(`gymnasium.make_vec(id, num_envs=B, vectorization_mode="vector_entry_point")`: one batched
simulation) and for Gymnasium's `SyncVectorEnv` of B single envs
(`vectorization_mode="sync"`), measured in the same run (best of 2–3 timed runs each; a sync
batch of 1024 or more is timed over only 3 steps); the ratio is native / sync. The last
column is one env-step per instance (1 / native env-steps/s) in reference-style 2D solves
timed in the same run. Targets (issue 14): for the 2D env at B = 4096 at most 0.01; for 10
robots a ratio of at least 50× at B = 256, rising to B = 1024.

"""

FOOTER = """
## Where the time goes in a batch

A control period is one RK4 step of the closed loop (four tree evaluations, the first shared
with the certificate reported in `info`), one V at its end and the clearance on the step's
cubic Hermite interpolant. The sync column runs the same single envs as the table above, so
every speed-up of the single env raises it too: the ratios compare the native batch with
single envs that are themselves compiled.

For the 2D task at large B the substep kernel (three stages, V, rollback, sample points)
takes the largest share of a step (per instance and stage: `exp`, `tanh`, square roots and
divisions), then the start evaluation and the clearance (the profile command below shows the
split). V no longer
dominates: the goal attractor's Gaussian part, a 40-node Gauss–Legendre rule of `exp` and
`tanh` on the numpy path, is on the compiled path a piecewise Chebyshev interpolant of that
same rule in `r` (16 coefficients per panel, panels at most `min(σ, 1/α)/2` wide, built once
per `(σ, α)`), within 1e-14 of the potential's scale (tests/test_compiled.py). The rest is numpy
over the batch: the reward, the observation and the `info` arrays, about a hundred array
operations per step. One env-step per instance is about 0.011 of a reference-style solve
against the target's 0.01, these tables on one thread (`num_threads=1`); with more threads a
large batch's parts step on them (docs/performance.md, `benchmarks/bench_threads.py`).

For robot teams each evaluation does N(N − 1)/2 pairs (a few divisions each, which dominate)
and one 2N × 2N Cholesky factorisation per instance; V is cheap while robots are farther than
10σ from their goals (the potential's Gaussian part is then one constant). The clearance
(all-pairs distances at the five sample points, a kernel) and the simulator's and env layer's
numpy are the rest; the observation's k nearest neighbours are a kernel. For 50 and 100
robots the pairs (1 225 and 4 950) and the factorisations dominate. Batches larger than the
simulator's `chunk` (about 1 300 instances for the 10-robot tree) are integrated chunk by
chunk, with the same results. At N = 10 the substep kernel (45 pairs, 10 goal blocks and a
20 × 20 Cholesky factorisation per instance and stage, exact and dense) takes most of the
batched step. With the single 10-robot env itself compiled, the sync column above is some
4 500 env-steps/s, so a ratio of 50× would need the whole batched step at about 4.4 µs per
instance (1 / (50 × 4 500) s), less than that substep's own cost per instance
(`rk4_substep`'s time per call divided by B in the profile below), which the exact solve
does not allow on one core. Profile a configuration by running
`benchmarks/bench_envs.py --quick` under Python's `cProfile` (sorted by `tottime`).
"""

TRAIN = """
## Training throughput including learning

PPO (Stable-Baselines3, CPU, one torch thread) on every shipped config of `train/configs`,
one update each (`num_envs × n_steps` env-steps on the native vector env behind the SB3
adapter, robot-steps for the decentralized config, then the config's `n_epochs` of
learning), timed by the run itself (`benchmarks/bench_train.py`):

{table}
"""


if __name__ == "__main__":
    main()
