"""Thread scaling of the batched steps, and the robot teams' step before and after issue 24.

Scaling: env-steps per second of the native vector env (``num_threads`` = 1 and 2, one
process, interleaved rounds, medians) for the 2D env at B = 4096 and the 10-robot env at
B = 1024, on the same actions from the same reset: every step's observation, reward, flags
and ``info`` are checked equal bit for bit between the thread counts (the run fails if not).
Beside it, what the load of other processes hardly changes (``benchmarks.profile_step``'s
``serial_share``, thread CPU time): the share of a one-thread step that stays on the calling
thread with 2 threads, and the speed-up bound it leaves, for the step as it was before its
env layer moved into the threads' parts (``legacy_layer``, ``eager_join``) and as it is.

Resets: the CPU time of an autoreset of 5 instances (the reset and its ``info``) in the 2D
batch of 4096 and the 10-robot batch of 1024, before (the reset evaluating again what its
check evaluated, the reset ``info`` on the whole batch) and now, interleaved, medians.

Teams: one batched step per instance on one thread, of the 10-robot env (B = 1024) and the
50-robot env (B = 64), against the same env with the simulator's settings as they were
before (the clearance's all-pairs distances in numpy, one square root per pair; chunks of
``max(64, 2¹⁷ // n²)`` instances); the kernels, the same in both, cut the chunks into spans
in both, so the ratio leaves out what the spans gain.  The run checks the two bit for bit.

    .venv/bin/python -m benchmarks.bench_threads            # a few minutes
    .venv/bin/python -m benchmarks.bench_threads --rounds 3 # shorter, noisier
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rmp_gym  # noqa: E402, F401  (registers the environments)
from benchmarks.profile_step import legacy_layer, make, serial_share  # noqa: E402
from rmp_gym.sim import Simulator, threads  # noqa: E402
from rmp_gym.tasks import MultiRobotParams  # noqa: E402
from rmp_gym.tasks.base import pairwise_distances  # noqa: E402

TEAM = "rmp_gym/MultiRobotGoalReaching-v0"
SCALING = [
    ("2D goal reaching", "rmp_gym/GoalReaching2D-v0", {}, 4096),
    ("10-robot goal reaching", TEAM, {"num_robots": 10}, 1024),
]
TEAMS = [
    ("10 robots", {"num_robots": 10}, 1024),
    ("50 robots", {"params": MultiRobotParams(num_robots=50, radius=30.0)}, 64),
]
#: Targets (issue 24), as ratios measured in one run.
TARGET_SCALING = 1.7  # 2 threads over 1, on 2 free cores
TARGET_TEAM = 2.0  # per-instance team step, after over before, one thread


def legacy(env) -> None:
    """Give ``env`` the simulator as before issue 24 (see the module docstring)."""
    task = env.unwrapped.task
    sim, p = task.simulator, task.params

    def clearance(q):
        d = pairwise_distances(task.positions(q), task.pairs)
        return d.min(axis=1) - p.safety_distance

    chunk = max(64, 2**17 // task.dim**2)
    task.simulator = Simulator(
        sim.tree, sim.dt, clearance, sim.max_depth, sim.tol, chunk, sim.lyapunov_control, 1
    )


def same(a, b) -> bool:
    """Step results (tuples, dicts, arrays) equal bit for bit."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple | list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    x, y = np.asarray(a), np.asarray(b)
    if x.dtype != y.dtype or x.shape != y.shape:
        return False
    if x.dtype.kind == "f":
        return np.array_equal(x.view(f"u{x.itemsize}"), y.view(f"u{y.itemsize}"))
    return bool(np.array_equal(x, y))


def race(envs: dict, rounds: int, steps: int, seed: int = 0) -> tuple[dict, bool]:
    """Median env-steps/s of each env over ``rounds`` interleaved timed runs of ``steps``
    steps on the same actions, and whether every step's result was the same for all."""
    first = next(iter(envs.values()))
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (rounds * steps + 1, *first.action_space.shape))
    for env in envs.values():
        env.reset(seed=seed)
        env.step(actions[0])  # warm-up
    rates = {k: [] for k in envs}
    equal = True
    for r in range(rounds):
        outs = {}
        for key, env in envs.items():
            out = []
            t0 = time.perf_counter()
            for a in actions[1 + r * steps : 1 + (r + 1) * steps]:
                out.append(env.step(a))
            rates[key].append(env.num_envs * steps / (time.perf_counter() - t0))
            outs[key] = out
        ref = outs[next(iter(envs))]
        equal &= all(same(ref, o) for o in outs.values())
    return {k: statistics.median(v) for k, v in rates.items()}, equal


def scaling_table(rounds: int) -> tuple[str, bool]:
    lines = [
        "| environment | B | 1 thread (env-steps/s) | 2 threads (env-steps/s) | ratio "
        f"| ≥ {TARGET_SCALING:g}× | bit for bit equal | serial share, before → now "
        "| bound, before → now |",
        "|---|---:|---:|---:|---:|---|---|---:|---:|",
    ]
    ok = True
    for label, env_id, kwargs, B in SCALING:
        envs = {n: make(env_id, B, n, kwargs) for n in (1, 2)}
        steps = 4 if B >= 4096 else 2
        rate, equal = race(envs, rounds, steps)
        for env in envs.values():
            env.close()
        share = serial_share(env_id, B, steps, 2, max(3, rounds // 2), kwargs, before=True)
        old, now = share["before"], share["now"]
        ok &= equal
        ratio = rate[2] / rate[1]
        lines.append(
            f"| {label} | {B} | {rate[1]:,.0f} | {rate[2]:,.0f} | {ratio:.2f}× "
            f"| {'yes' if ratio >= TARGET_SCALING else '**no**'} | {'yes' if equal else '**NO**'} "
            f"| {100 * old['serial'] / old['one thread']:.1f} % → "
            f"{100 * now['serial'] / now['one thread']:.1f} % "
            f"| {old['bound']:.2f}× → {now['bound']:.2f}× |"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines), ok


def team_table(rounds: int) -> tuple[str, bool]:
    lines = [
        "| team | B | before (µs per instance-step) | now (µs per instance-step) | speed-up "
        f"| ≥ {TARGET_TEAM:g}× | bit for bit equal |",
        "|---|---:|---:|---:|---:|---|---|",
    ]
    ok = True
    for label, kwargs, B in TEAMS:
        envs = {"before": make(TEAM, B, 1, kwargs), "now": make(TEAM, B, 1, kwargs)}
        legacy(envs["before"])
        rate, equal = race(envs, rounds, 2)
        ok &= equal
        before, now = 1e6 / rate["before"], 1e6 / rate["now"]
        lines.append(
            f"| {label} | {B} | {before:.1f} | {now:.1f} | {before / now:.2f}× "
            f"| {'yes' if before / now >= TARGET_TEAM else '**no**'} "
            f"| {'yes' if equal else '**NO**'} |"
        )
        print(lines[-1], flush=True)
    return "\n".join(lines), ok


def reset_table(rounds: int, restarts: int = 5, repeats: int = 10) -> str:
    """The autoreset's CPU time before and now (module docstring)."""
    lines = [
        f"| environment | B | autoreset of {restarts}, before (µs) | now (µs) | speed-up |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, env_id, kwargs, B in SCALING:
        envs = {"before": make(env_id, B, 1, kwargs), "now": make(env_id, B, 1, kwargs)}
        legacy_layer(envs["before"])
        index = np.linspace(0, B - 1, restarts).astype(np.int64)
        times = {k: [] for k in envs}
        for env in envs.values():
            env.reset(seed=0)
        for _ in range(rounds):
            for key, env in envs.items():
                start = time.thread_time()
                for _ in range(repeats):
                    env.unwrapped._restart(index)
                    env.unwrapped.core.reset_info(index)
                times[key].append((time.thread_time() - start) / repeats)
        before, now = (statistics.median(times[k]) * 1e6 for k in ("before", "now"))
        lines.append(f"| {label} | {B} | {before:.0f} | {now:.0f} | {before / now:.2f}× |")
        print(lines[-1], flush=True)
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=7, help="interleaved timed rounds")
    args = ap.parse_args(argv)
    machine = (
        f"{platform.processor() or platform.machine()}, {threads.cores()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}"
    )
    print(f"Machine: {machine}; load average (1 min) {os.getloadavg()[0]:.1f}.\n", flush=True)
    scaling, ok1 = scaling_table(args.rounds)
    teams, ok2 = team_table(args.rounds)
    resets = reset_table(args.rounds)
    end = f"load average (1 min) at the end {os.getloadavg()[0]:.1f}"
    print(f"\n{scaling}\n\n{teams}\n\n{resets}\n\n{end}")
    if not (ok1 and ok2):
        raise SystemExit("results differ between thread counts or simulators")


if __name__ == "__main__":
    main()
