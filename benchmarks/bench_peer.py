"""Side by side with a peer: the native vector envs against VMAS's ``navigation`` scenario
(PyTorch on the CPU), interleaved in one process, on one core each and then on all cores each.

For N = 1, 10 and 50 robots (agents) and batch sizes B, each cell builds both batches and
times them in alternating rounds (ours then VMAS's, then the other way round), each round a
number of steps chosen to last about ``--round`` seconds, and reports the medians of the
rounds' env-steps per second (B × steps / s) and their ratio.  Actions are uniformly random
in each system's box, drawn before the timing.

- ours: ``gymnasium.make_vec(id, num_envs=B, vectorization_mode="vector_entry_point")`` of
  ``rmp_gym/GoalReaching2D-v0`` (N = 1) and ``rmp_gym/MultiRobotGoalReaching-v0`` with
  ``num_robots=N``, default arguments otherwise (autoreset on);
- VMAS: ``vmas.make_env("navigation", num_envs=B, device="cpu", continuous_actions=True,
  n_agents=N)``, the scenario's defaults otherwise (2 substeps of its 0.1 s step, lidar).

Threads: ``one core`` sets torch and numba to 1 thread (and passes ``num_threads=1`` to our
vector envs where they take it); ``all cores`` sets both to ``os.cpu_count()`` (and passes
``num_threads=os.cpu_count()``).  Needs the ``peer`` extra (``pip install -e ".[peer]"``).

    .venv/bin/python -m benchmarks.bench_peer                    # the full grid, stdout
    .venv/bin/python -m benchmarks.bench_peer --write docs/benchmarks-envs.md
    .venv/bin/python -m benchmarks.bench_peer --quick            # one tiny cell
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import statistics
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rmp_gym  # noqa: E402, F401  (registers the environments)
from rmp_gym.tasks import MultiRobotParams  # noqa: E402

#: N → (our id, its keywords, the batch sizes of the full grid).  50 robots need a wider
#: ring than the default's 15 (``check_feasible``: at most 46 fit there); N = 50 stops at
#: B = 64: beyond it one VMAS step alone takes seconds on a small machine.
CASES = {
    1: ("rmp_gym/GoalReaching2D-v0", {}, (1, 16, 64, 256, 1024, 4096)),
    10: ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 10}, (1, 16, 64, 256, 1024, 4096)),
    50: (
        "rmp_gym/MultiRobotGoalReaching-v0",
        {"params": MultiRobotParams(num_robots=50, radius=20.0)},
        (1, 16, 64),
    ),
}
#: VMAS's keywords beyond ``n_agents``: its default spawning box (±1) cannot hold 50 agents
#: and their goals 0.25 apart (its rejection sampling never ends), so N = 50 spawns in ±3.
VMAS_KWARGS = {50: {"world_spawning_x": 3, "world_spawning_y": 3}}
QUICK = {1: (1, 64)}
#: How the docs' section starts and ends (``--write`` replaces what lies between).
BEGIN, END = "<!-- bench_peer: begin -->", "<!-- bench_peer: end -->"
#: The heading of that section in docs/benchmarks-envs.md.
HEADING = "## Side by side with VMAS"
ACTION_POOL = 8  # distinct random action batches, cycled


def set_threads(n: int) -> None:
    """torch's and numba's thread counts (numba: at most its ``NUMBA_NUM_THREADS``)."""
    import numba
    import torch

    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


def takes_num_threads(env_id: str, kwargs: dict) -> bool:
    """Whether our vector env of ``env_id`` accepts a ``num_threads=`` keyword."""
    try:
        env = gym.make_vec(
            env_id, num_envs=1, vectorization_mode="vector_entry_point", num_threads=1, **kwargs
        )
    except (TypeError, ValueError) as error:
        if "num_threads" in str(error):
            return False
        raise
    env.close()
    return True


def ours(N: int, B: int, threads: int | None, seed: int = 0):
    """A function stepping our batch of N robots ``n`` times, and the batch (to close)."""
    env_id, kwargs, _ = CASES[N]
    extra = {} if threads is None else {"num_threads": threads}
    env = gym.make_vec(
        env_id, num_envs=B, vectorization_mode="vector_entry_point", **kwargs, **extra
    )
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pool = rng.uniform(-1, 1, (ACTION_POOL, *env.action_space.shape)).astype(np.float32)

    def run(n: int):
        for i in range(n):
            env.step(pool[i % ACTION_POOL])

    return run, env


def vmas_navigation(N: int, B: int, seed: int = 0):
    """A function stepping VMAS's ``navigation`` batch of N agents ``n`` times."""
    import torch
    import vmas

    env = vmas.make_env(
        "navigation",
        num_envs=B,
        device="cpu",
        continuous_actions=True,
        seed=seed,
        n_agents=N,
        **VMAS_KWARGS.get(N, {}),
    )
    env.reset()
    g = torch.Generator().manual_seed(seed)
    pool = [
        [(torch.rand(B, 2, generator=g) * 2 - 1) * agent.u_range for agent in env.agents]
        for _ in range(ACTION_POOL)
    ]

    def run(n: int):
        for i in range(n):
            env.step(pool[i % ACTION_POOL])

    return run, env


def steps_per_round(run, B: int, seconds: float) -> int:
    """Steps of ``run`` that last about ``seconds`` (after two warm-up steps)."""
    run(2)
    t0 = time.perf_counter()
    run(1)
    return max(1, round(seconds / max(time.perf_counter() - t0, 1e-9)))


def interleaved(runs: dict, B: int, rounds: int, seconds: float) -> dict:
    """Median env-steps/s of each of ``runs`` over ``rounds`` alternating rounds."""
    steps = {k: steps_per_round(run, B, seconds) for k, run in runs.items()}
    rates = {k: [] for k in runs}
    keys = list(runs)
    for r in range(rounds):
        for k in keys if r % 2 == 0 else keys[::-1]:
            t0 = time.perf_counter()
            runs[k](steps[k])
            rates[k].append(B * steps[k] / (time.perf_counter() - t0))
    return {k: statistics.median(v) for k, v in rates.items()}


def grid(cases: dict, modes: list, rounds: int, seconds: float) -> list:
    """Rows ``(mode, threads keyword used, N, B, ours, vmas)`` of the side-by-side run."""
    rows = []
    for mode, threads in modes:
        set_threads(threads)
        for N, sizes in cases.items():
            keyword = takes_num_threads(CASES[N][0], CASES[N][1])
            for B in sizes:
                mine, env = ours(N, B, threads if keyword else None)
                peer, _ = vmas_navigation(N, B)
                rates = interleaved({"ours": mine, "vmas": peer}, B, rounds, seconds)
                env.close()
                rows.append((mode, keyword, N, B, rates["ours"], rates["vmas"]))
                print(
                    f"{mode:9s} N={N:2d} B={B:5d}  rmp_gym {rates['ours']:12,.1f}/s  "
                    f"VMAS {rates['vmas']:12,.1f}/s  ratio {rates['ours'] / rates['vmas']:6.2f}x",
                    flush=True,
                )
    return rows


def rate(x: float) -> str:
    """Env-steps/s for the table: thousands separated, three digits below 100."""
    return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


def table(rows: list) -> str:
    lines = [
        "| threads | N | B | rmp_gym (env-steps/s) | VMAS (env-steps/s) | ratio |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for mode, keyword, N, B, mine, peer in rows:
        label = mode if keyword or mode == "one core" else f"{mode} (VMAS; ours 1 thread)"
        lines.append(f"| {label} | {N} | {B} | {rate(mine)} | {rate(peer)} | {mine / peer:.2f}× |")
    return "\n".join(lines)


def section(rows: list, seconds: float, rounds: int, elapsed: float, load: tuple) -> str:
    import numba
    import torch
    import vmas

    cores = os.cpu_count()
    machine = (
        f"{platform.machine()}, {cores} cores, Python {platform.python_version()}, numpy "
        f"{np.__version__}, numba {numba.__version__}, torch {torch.__version__}, VMAS "
        f"{vmas.__version__}"
    )
    return (
        f"{BEGIN}\n"
        f"Machine: {machine}; load average (1 min) {load[0]:.1f} at the start and "
        f"{load[1]:.1f} at the end; {rounds} interleaved rounds of about {seconds:g} s per "
        f"system and cell, medians; the run took {elapsed / 60:.1f} min.\n\n{table(rows)}\n{END}"
    )


def kept_section(path: str) -> str:
    """The side-by-side part of the markdown file ``path``, from its ``HEADING`` to its
    ``END`` (what ``bench_envs.py --write`` keeps when it rewrites the file), or ``""``."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = fh.read()
    except FileNotFoundError:
        return ""
    start, end = doc.find(HEADING), doc.find(END)
    if start < 0 or end < start:
        return ""
    return "\n" + doc[start : end + len(END)] + "\n"


def write(path: str, text: str) -> None:
    """Replace the section between ``BEGIN`` and ``END`` of ``path`` with ``text``."""
    with open(path, encoding="utf-8") as fh:
        doc = fh.read()
    pattern = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    if not pattern.search(doc):
        raise SystemExit(f"{path} has no {BEGIN} … {END} section to replace")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(pattern.sub(lambda _: text, doc))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", help="replace the side-by-side section of this markdown file")
    ap.add_argument("--quick", action="store_true", help="one core, N = 1, B = 1 and 64")
    ap.add_argument("--rounds", type=int, default=None, help="rounds per cell (default 5)")
    ap.add_argument("--round", type=float, default=None, help="seconds per round (0.2)")
    args = ap.parse_args(argv)
    rounds = args.rounds or (3 if args.quick else 5)
    seconds = args.round or (0.02 if args.quick else 0.2)
    cores = os.cpu_count() or 1
    modes = [("one core", 1)] + ([] if args.quick else [("all cores", cores)])
    cases = QUICK if args.quick else {N: sizes for N, (_, _, sizes) in CASES.items()}
    start, load = time.perf_counter(), os.getloadavg()[0]
    rows = grid(cases, modes, rounds, seconds)
    load = (load, os.getloadavg()[0])
    text = section(rows, seconds, rounds, time.perf_counter() - start, load)
    print(text)
    if args.write:
        write(args.write, text)
    return rows


if __name__ == "__main__":
    main()
