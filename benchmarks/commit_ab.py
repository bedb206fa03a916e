"""The robot teams' batched step at an earlier commit against the working tree's, on one
thread each: two worker processes, one per checkout, asked in alternating rounds to time
steps of the same env.

The earlier commit is checked out into a temporary git worktree (``git worktree add``); each
worker (``benchmarks/commit_worker.py``) imports ``rmp_gym`` from its own checkout, builds
``gymnasium.make_vec("rmp_gym/MultiRobotGoalReaching-v0", num_envs=B,
vectorization_mode="vector_entry_point")`` with ``MultiRobotParams(**params)``, resets it
with seed 0 and, per round, times the same actions
(uniform in the action box, seed 1, drawn before the timing).  Rounds alternate which worker
runs first; the table gives the medians of the rounds' µs per instance-step, their ratio
(base / now: the speed-up) and whether the two checkouts' states (q, q̇ in float64) and
observations after every round are equal bit for bit.  Both workers run with one thread for
rmp_gym, numba and BLAS (``RMP_GYM_NUM_THREADS=1`` and the like), so the ratio is the
per-instance gain on one core; issue 24's goal for the teams is 2× against the commit before
its work (190bcdc).  Each checkout compiles its own kernels on first use (a minute or two;
numba's cache is per file).

    .venv/bin/python -m benchmarks.commit_ab --base 190bcdc
    .venv/bin/python -m benchmarks.commit_ab --base HEAD --quick
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKER = ROOT / "benchmarks" / "commit_worker.py"
#: (label, MultiRobotParams keywords, batch), as ``benchmarks.bench_threads``' teams.
TEAMS = [
    ("10 robots", {"num_robots": 10}, 1024),
    ("50 robots", {"num_robots": 50, "radius": 30.0}, 64),
]
QUICK = [("4 robots", {"num_robots": 4}, 8)]
#: One thread for every pool a worker could start.
ONE_THREAD = {
    k: "1"
    for k in ("RMP_GYM_NUM_THREADS", "NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS")
}


class Worker:
    """A worker process on one checkout: ``round(steps)`` returns ``(seconds, digest)``."""

    def __init__(self, checkout: Path, params: dict, batch: int, numpy_path: bool):
        env = {**os.environ, **ONE_THREAD, "PYTHONPATH": str(checkout)}
        if numpy_path:
            env["RMP_GYM_NUMPY"] = "1"
        spec = json.dumps({"params": params, "batch": batch})
        self.proc = subprocess.Popen(
            [sys.executable, str(WORKER), spec],
            cwd=checkout,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        self.origin = self._reply()["origin"]  # the rmp_gym it imported
        if Path(self.origin).resolve().parent != checkout.resolve():
            self.close()
            raise RuntimeError(f"worker for {checkout} imported rmp_gym from {self.origin}")

    def _reply(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"worker exited with {self.proc.wait()}")
        return json.loads(line)

    def round(self, steps: int) -> tuple[float, str]:
        self.proc.stdin.write(f"{steps}\n")
        self.proc.stdin.flush()
        reply = self._reply()
        return reply["seconds"], reply["digest"]

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


@contextlib.contextmanager
def worktree(rev: str):
    """A temporary checkout of ``rev`` (removed afterwards)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "base"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(path), rev], cwd=ROOT, check=True
        )
        try:
            yield path
        finally:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(path)], cwd=ROOT, check=False
            )


def compare(
    base: Path,
    params: dict,
    batch: int,
    rounds: int,
    steps: int,
    *,
    now: Path = ROOT,
    numpy_path: bool = False,
):
    """``(base µs, now µs, equal)``: medians per instance-step of the workers' rounds on the
    checkouts ``base`` and ``now`` and whether their states and observations agreed bit for bit
    after every round; ``numpy_path``: both run the numpy code (nothing to compile)."""
    workers = [Worker(base, params, batch, numpy_path), Worker(now, params, batch, numpy_path)]
    try:
        for w in workers:  # warm-up: compilation, first allocations
            w.round(1)
        times, equal = ([], []), True
        for r in range(rounds):
            order = (0, 1) if r % 2 == 0 else (1, 0)
            digests = {}
            for k in order:
                seconds, digests[k] = workers[k].round(steps)
                times[k].append(seconds / (steps * batch) * 1e6)
            equal &= digests[0] == digests[1]
    finally:
        for w in workers:
            w.close()
    return statistics.median(times[0]), statistics.median(times[1]), equal


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="the earlier commit (a git revision)")
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--steps", type=int, default=10, help="steps per round")
    ap.add_argument("--quick", action="store_true", help="a 4-robot batch of 8, 3 rounds")
    args = ap.parse_args(argv)
    cases, rounds = (QUICK, 3) if args.quick else (TEAMS, args.rounds)
    print(f"the teams' step at {args.base} (base) against the working tree's; one thread each,")
    print(f"{rounds} alternating rounds of {args.steps} steps, medians")
    print("| team | B | base (µs per instance-step) | now | speed-up | bit for bit |")
    print("|---|---:|---:|---:|---:|---|")
    with worktree(args.base) as base:
        for label, params, batch in cases:
            before, now, equal = compare(base, params, batch, rounds, args.steps)
            same = "yes" if equal else "**no**"
            print(
                f"| {label} | {batch} | {before:.1f} | {now:.1f} | {before / now:.2f}× | {same} |"
            )


if __name__ == "__main__":
    main()
