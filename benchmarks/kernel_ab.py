"""The compiled kernels of an earlier commit against the working tree's, in one process.

    .venv/bin/python -m benchmarks.kernel_ab --base 8af248d
    .venv/bin/python -m benchmarks.kernel_ab --base 8af248d --quick

``rmp_gym/rmp/_kernels.py`` as it was at ``--base`` (``git show``) is loaded as a second
module beside the working tree's.  For each env, its vector env's tree and state after a few
random steps are handed to both: one control period's kernels, the start stage
(``tree_stage``) and the RK4 substep (``rk4_substep``: the three later stages, V at the end,
the clearance's sample points), are timed in alternating rounds (base first, then the working
tree first, …; medians of the rounds), and their results compared bit for bit.  The ratio
base / working tree is the speed-up of the kernels alone: the env layer and the simulator's
Python are not in it.  The base must take the same arguments (the kernels since commit
107831a, which cut a batch into spans).  Compiling the base's copy takes about a minute.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
import types

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks.profile_step import make  # noqa: E402
from rmp_gym.rmp import _kernels  # noqa: E402
from rmp_gym.rmp.tree import _PIVOT_TOL  # noqa: E402
from rmp_gym.sim import integrator, threads  # noqa: E402

#: (id, batch, keywords): the compiled envs (teams of more than 64 robots run numpy).
CASES = [
    ("rmp_gym/GoalReaching2D-v0", 4096, {}),
    ("rmp_gym/MultiRobotGoalReaching-v0", 1024, {"num_robots": 10}),
    ("rmp_gym/ClutteredGoalReaching2D-v0", 1024, {}),
    ("rmp_gym/FormationPreservation-v0", 1024, {}),
]


def base_kernels(rev: str) -> types.ModuleType:
    """``rmp_gym/rmp/_kernels.py`` at ``rev`` as a module (compiled without numba's cache)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    source = subprocess.run(
        ["git", "show", f"{rev}:rmp_gym/rmp/_kernels.py"],
        cwd=root,
        check=True,
        capture_output=True,
        text=True,
    ).stdout.replace("cache=True", "cache=False")
    path = os.path.join(tempfile.mkdtemp(), "_kernels_base.py")
    with open(path, "w") as file:
        file.write(source)
    module = types.ModuleType("_kernels_base")
    module.__file__ = path
    exec(compile(source, path, "exec"), module.__dict__)
    return module


def inputs(env_id: str, batch: int, kwargs: dict, seed: int = 0) -> tuple:
    """``(q, qd, t, program)`` of the vector env after five random steps (the goal leaf's
    action random too)."""
    env = make(env_id, batch, 1, kwargs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(5):
        env.step(rng.uniform(-1, 1, env.action_space.shape))
    core = env.unwrapped.core
    tree = core.task.simulator.tree
    actions = {
        child.name: rng.uniform(-1, 1, (batch, len(edge.idx)))
        for (_, child), edge in zip(tree.root.edges, tree._fused)
        if getattr(edge, "clf", False)
    }
    t = np.full(batch, 0.3)
    return core.q.copy(), core.qd.copy(), t, tree.program(actions, batch)


def period(kernels, q, qd, t, program) -> tuple:
    """One control period's kernels: the start stage and the substep, their outputs."""
    count = threads.spans(*q.shape)
    a, bound = kernels.tree_stage(q, qd, t, *program, _PIVOT_TOL, count)
    substep = kernels.rk4_substep(
        q, qd, t, 0.05, a, bound, *program, _PIVOT_TOL, integrator._HERMITE, count
    )
    return (a, bound, *substep)


def same(x: tuple, y: tuple) -> bool:
    """Every output equal bit for bit (NaN where NaN)."""
    return len(x) == len(y) and all(np.array_equal(a, b, equal_nan=True) for a, b in zip(x, y))


def compare(base, args: tuple, rounds: int) -> tuple[float, float, bool]:
    """Median seconds per period of the base's and the working tree's kernels, alternating,
    and whether their results agree."""
    equal = same(period(base, *args), period(_kernels, *args))
    times = {"base": [], "now": []}
    order = [("base", base), ("now", _kernels)]
    for r in range(rounds):
        for name, kernels in order if r % 2 == 0 else order[::-1]:
            start = time.perf_counter()
            period(kernels, *args)
            times[name].append(time.perf_counter() - start)
    return statistics.median(times["base"]), statistics.median(times["now"]), equal


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", required=True, help="the commit whose kernels are the baseline")
    parser.add_argument("--rounds", type=int, default=21)
    parser.add_argument("--quick", action="store_true", help="batches of 64, 5 rounds")
    args = parser.parse_args(argv)
    base = base_kernels(args.base)
    rounds = 5 if args.quick else args.rounds
    print(f"kernels at {args.base} (base) against the working tree's; {rounds} rounds, medians")
    columns = ("environment", "B", "base (µs per instance)", "now (µs per instance)")
    print("| " + " | ".join(columns + ("speed-up", "bit for bit")) + " |")
    print("|---|---:|---:|---:|---:|---|")
    for env_id, batch, kwargs in CASES:
        batch = 64 if args.quick else batch
        t_base, t_now, equal = compare(base, inputs(env_id, batch, kwargs), rounds)
        name = env_id.split("/")[1]
        print(
            f"| {name} | {batch} | {t_base / batch * 1e6:.2f} | {t_now / batch * 1e6:.2f} | "
            f"{t_base / t_now:.2f}× | {'yes' if equal else '**no**'} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
