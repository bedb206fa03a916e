"""RMP-tree evaluation cost: µs per instance-evaluation of ``RMPTree.evaluate``.

Trees (the project's experiments, docs/theory.md §3):

* 2D goal reaching, RMPflow-GDS: goal attractor at (−3, 3) through an ``Offset`` plus the
  obstacle (``CircleDistance``, centre 0, radius 1, ε = 0.2), at the start state
  q = (2.5, −3.2), q̇ = (−1, 1);
* the same tree as RMPflow-CLF: the goal leaf a ``ClfLeaf`` with the spiral nominal and an
  action (so the learnable form, the CLF projection and the diagnostics all run);
* N = 10, 50, 100 robots: per-robot goal attractors through one ``Offset`` on the stacked 2N
  configuration (K = N blocks), plus all-pairs ``PairwiseDistance(offset=1, scale=1)`` with
  ``CollisionAvoidance(ε = 1e-8)``, at the antipodal start on a ring (radius 10 for 10 robots,
  wider for more so that neighbours start 2.5 apart), with a little noise and random
  velocities.

Each is timed at batch sizes B = 1 and B = 1024 on the compiled path (the default with
numba), at B = 1 on the numpy path, and against the reference-style solve of
``benchmarks/reference_style.py`` (one Python object per node, dense Jacobians, pseudo-inverse)
on the same state, in the same process, the three interleaved; each figure is the best of
several repeats of a timed loop, divided by B, and the ratios are what to compare across
machines.

    .venv/bin/python benchmarks/bench_tree.py                        # table on stdout
    .venv/bin/python benchmarks/bench_tree.py --write docs/benchmarks.md
    .venv/bin/python -m benchmarks.bench_tree --quick                # B = 1 only
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import platform
import sys
import time

# One BLAS thread unless the caller says otherwise: the matrices here are tiny (at most
# 200 × 200), and on a small shared machine OpenBLAS's thread pool makes a 100 × 100 solve
# 10–100× slower and the timings erratic. Set before numpy is imported.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmarks import reference_style  # noqa: E402
from rmp_gym.rmp import (  # noqa: E402
    CircleDistance,
    ClfLeaf,
    CollisionAvoidance,
    CollisionAvoidanceParams,
    GoalAttractor,
    Node,
    Offset,
    PairwiseDistance,
    RMPTree,
    fused,
)

CASES = ("2D GDS", "2D CLF", "10 robots", "50 robots", "100 robots")
#: Targets (issue 14): the 2D trees at B = 1 at least this many times faster than the
#: reference-style solve; the 100-robot tree at B = 1 within this many µs.
TARGET_SPEEDUP = {"2D GDS": 3.0, "2D CLF": 3.0}
TARGET_B1_US = {"100 robots": 2000.0}


def tree_2d(clf: bool) -> RMPTree:
    root = Node()
    goal = GoalAttractor(name="goal")
    if clf:
        goal = ClfLeaf(goal, nominal="spiral")
    root.add(Offset(np.array([-3.0, 3.0])), goal)
    root.add(
        CircleDistance(np.zeros(2), 1.0),
        CollisionAvoidance(CollisionAvoidanceParams(epsilon=0.2), name="obstacle"),
    )
    return RMPTree(root, 2)


def tree_robots(N: int) -> tuple[RMPTree, np.ndarray]:
    """N robots on a ring (radius 10, as in the paper, or wider so that neighbours start at
    least 2.5 apart), each with its goal at the antipode; returns the tree and the start."""
    th = 2 * np.pi * np.arange(N) / N
    radius = max(10.0, 2.5 / (2 * np.sin(np.pi / N)))
    goals = radius * np.stack([np.cos(th), np.sin(th)], axis=1)
    pairs = np.array([(i, j) for i in range(N) for j in range(i + 1, N)])
    root = Node()
    root.add(Offset(goals.reshape(-1)), GoalAttractor(name="goal"))
    root.add(
        PairwiseDistance(N, pairs, offset=1.0, scale=1.0),
        CollisionAvoidance(CollisionAvoidanceParams(epsilon=1e-8), name="pairs"),
    )
    return RMPTree(root, 2 * N), -goals.reshape(-1)


def case(name: str, B: int, rng: np.random.Generator):
    """``(tree, q, qd, t, actions)`` for a named case at batch size B."""
    if name.startswith("2D"):
        clf = name == "2D CLF"
        q = np.tile([2.5, -3.2], (B, 1)) + 0.01 * rng.standard_normal((B, 2))
        qd = np.tile([-1.0, 1.0], (B, 1))
        actions = {"goal": rng.uniform(-1, 1, (B, 1, 2))} if clf else None
        return tree_2d(clf), q, qd, 0.0, actions
    N = int(name.split()[0])
    tree, start = tree_robots(N)
    q = start + 0.2 * rng.standard_normal((B, 2 * N))
    qd = 0.5 * rng.standard_normal((B, 2 * N))
    return tree, q, qd, 0.0, None


def reference_of(name: str, tree: RMPTree):
    """The reference-style tree of a case (``benchmarks/reference_style.py``)."""
    if name.startswith("2D"):
        return reference_style.tree_2d()
    N = tree.dim // 2
    return reference_style.tree_robots(tree.root.edges[0][0].goal.reshape(N, 2))


def loops(fn, budget: float, repeats: int) -> tuple[int, int]:
    """``(calls per timed loop, repeats)`` for a budget of seconds."""
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    n = max(1, int(budget / repeats / max(once, 1e-7)))
    return n, repeats if once * repeats < 4 * budget else 3


def time_interleaved(fns: dict, budget: float, repeats: int = 7) -> dict:
    """Best-of-repeats seconds per call of each ``fns[key]()``, the timed loops of the
    different functions interleaved (so that a load spike hits them alike)."""
    plan = {}
    for key, fn in fns.items():
        fn()
        plan[key] = loops(fn, budget / len(fns), repeats)
    best = dict.fromkeys(fns, np.inf)
    for r in range(max(rep for _, rep in plan.values())):
        for key, fn in fns.items():
            n, rep = plan[key]
            if r >= rep:
                continue
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            best[key] = min(best[key], (time.perf_counter() - t0) / n)
    return best


def run(batches=(1, 1024), budget: float = 1.0):
    rng = np.random.default_rng(0)
    rows = []
    for name in CASES:
        tree, q, qd, t, actions = case(name, 1, rng)
        with fused.numpy_path():
            plain = RMPTree(tree.root, tree.dim)
        ref = reference_of(name, tree)
        a_ref = ref.solve(q[0], qd[0])
        a = tree.evaluate(q, qd, t, actions).a[0]
        if actions is None and not np.allclose(a, a_ref, rtol=1e-9, atol=1e-9):
            raise AssertionError(f"{name}: the reference-style solve disagrees: {a} vs {a_ref}")

        def numpy_eval(plain=plain, q=q, qd=qd, t=t, actions=actions):
            with fused.numpy_path():
                plain.evaluate(q, qd, t, actions)

        fns = {
            "compiled": functools.partial(tree.evaluate, q, qd, t, actions),
            "numpy": numpy_eval,
            "reference": functools.partial(ref.solve, q[0], qd[0]),
        }
        best = time_interleaved(fns, 3 * budget)
        row = {"case": name, 1: best["compiled"] * 1e6}
        row["numpy"], row["reference"] = best["numpy"] * 1e6, best["reference"] * 1e6
        for B in batches:
            if B == 1:
                continue
            tree, q, qd, t, actions = case(name, B, rng)
            fn = functools.partial(tree.evaluate, q, qd, t, actions)
            row[B] = time_interleaved({"c": fn}, budget)["c"] / B * 1e6
        rows.append(row)
        print(
            f"  {name}: "
            + ", ".join(f"B={B}: {row[B]:.3g} µs" for B in batches)
            + f", numpy {row['numpy']:.3g} µs, reference-style {row['reference']:.3g} µs",
            file=sys.stderr,
        )
    return rows


def fmt(us: float) -> str:
    return f"{us:,.0f}" if us >= 100 else f"{us:.3g}"


def table(rows, batches) -> str:
    head = "| tree | " + " | ".join(f"B = {B} (µs / instance)" for B in batches)
    head += (
        " | numpy path, B = 1 (µs) | reference-style, B = 1 (µs) | speed-up vs reference-style"
        " (B = 1) | target | met |"
    )
    lines = [head, "|" + "---|" * (len(batches) + 6)]
    for r in rows:
        name = r["case"]
        speedup = r["reference"] / r[1]
        if name in TARGET_SPEEDUP:
            target, met = f"≥ {TARGET_SPEEDUP[name]:g}×", speedup >= TARGET_SPEEDUP[name]
        elif name in TARGET_B1_US:
            target, met = f"≤ {fmt(TARGET_B1_US[name])} µs at B = 1", r[1] <= TARGET_B1_US[name]
        else:
            target, met = "–", None
        cells = [fmt(r[B]) for B in batches]
        cells += [fmt(r["numpy"]), fmt(r["reference"]), f"{speedup:.1f}×", target]
        cells.append("–" if met is None else ("yes" if met else "**no**"))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def step_profile(budget: float, steps: int = 100) -> list[tuple[str, float, float]]:
    """Where one step of the single 2D env goes: ``(part, compiled µs, numpy µs)`` rows.

    The simulator's ``step``, its substep (``integrator._substep``) and the tree's
    ``evaluate`` outside the substep (the start evaluation) are wrapped with timers, so that
    one run of ``steps`` env steps splits into its parts (consistent shares, whatever the
    load); the run with the least total time of several, alternating between the two paths,
    is reported."""
    import gymnasium as gym

    import rmp_gym  # noqa: F401  (registers the environments)
    from rmp_gym.sim import integrator

    state = {"acc": None, "in_substep": False}

    def timed(fn, key):
        def wrapper(*args, **kwargs):
            if key == "start" and state["in_substep"]:
                return fn(*args, **kwargs)
            t0 = time.perf_counter()
            state["in_substep"] |= key == "substep"
            try:
                return fn(*args, **kwargs)
            finally:
                state["in_substep"] &= key != "substep"
                state["acc"][key] += time.perf_counter() - t0

        return wrapper

    def instrumented():
        env = gym.make("rmp_gym/GoalReaching2D-v0")
        core = env.unwrapped.core
        tree, sim = core.task.tree, core.task.simulator
        acc = dict.fromkeys(("env", "sim", "start", "substep"), 0.0)
        tree.evaluate = timed(tree.evaluate, "start")
        sim.step = timed(sim.step, "sim")
        actions = np.random.default_rng(0).uniform(-1, 1, (steps, 2)).astype(np.float32)

        def run():
            state["acc"] = acc
            for key in acc:
                acc[key] = 0.0
            env.reset(seed=0)
            for a in actions:
                t0 = time.perf_counter()
                _, _, terminated, truncated, _ = env.step(a)
                acc["env"] += time.perf_counter() - t0
                if terminated or truncated:
                    env.reset()
            return {k: v / steps * 1e6 for k, v in acc.items()}

        return run

    substep = integrator._substep
    integrator._substep = timed(substep, "substep")
    try:
        compiled = instrumented()
        with fused.numpy_path():
            plain = instrumented()
        best = {"c": None, "n": None}
        t_end = time.perf_counter() + 4 * budget
        while time.perf_counter() < t_end or best["n"] is None:
            for key, run in (("c", compiled), ("n", plain)):
                with contextlib.ExitStack() as stack:
                    if key == "n":
                        stack.enter_context(fused.numpy_path())
                    parts = run()
                if best[key] is None or parts["env"] < best[key]["env"]:
                    best[key] = parts
    finally:
        integrator._substep = substep

    def row(label, fn):
        return (label, fn(best["c"]), fn(best["n"]))

    return [
        row("env step (`env.step`, the whole)", lambda p: p["env"]),
        row(
            "start evaluation (`RMPTree.evaluate`: the certificate in `info`)", lambda p: p["start"]
        ),
        row(
            "RK4 substep (three stages, V at the end, clearance on the path)",
            lambda p: p["substep"],
        ),
        row(
            "rest of the simulator (checks, step control)",
            lambda p: p["sim"] - p["start"] - p["substep"],
        ),
        row(
            "environment layer (action check, reward, success, observation, `info`)",
            lambda p: p["env"] - p["sim"],
        ),
    ]


def profile_table(rows) -> str:
    env_c, env_n = rows[0][1], rows[0][2]
    lines = [
        "| part of one step | compiled path (µs) | share | numpy path (µs) | share |",
        "|---|---:|---:|---:|---:|",
    ]
    for label, c, n in rows:
        lines.append(f"| {label} | {c:.0f} | {c / env_c:.0%} | {n:.0f} | {n / env_n:.0%} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", metavar="PATH", help="write the table as Markdown to PATH")
    ap.add_argument("--quick", action="store_true", help="B = 1 only, short timing")
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per timed cell")
    args = ap.parse_args(argv)
    batches = (1,) if args.quick else (1, 1024)
    budget = 0.2 if args.quick else args.budget
    rows = run(batches, budget)
    text = table(rows, batches)
    profile = profile_table(step_profile(budget))
    print(text)
    print(profile)
    if args.write:
        env = (
            f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
            f"{platform.python_version()}, numpy {np.__version__}"
        )
        env += f", numba {_numba_version()}, OPENBLAS_NUM_THREADS="
        env += os.environ["OPENBLAS_NUM_THREADS"]
        with open(args.write, "w") as fh:
            fh.write(DOC.format(table=text, profile=profile, machine=env))
        print(f"wrote {args.write}", file=sys.stderr)


def _numba_version() -> str:
    try:
        import numba
    except ImportError:
        return "not installed"
    return numba.__version__ if fused.ENABLED else f"{numba.__version__} (disabled)"


DOC = """# Benchmarks: RMP-tree evaluation

Cost of one `RMPTree.evaluate` (pushforward, leaf RMPs, CLF projection where there is a CLF
leaf, pullback, resolve, certificate terms), in µs per instance-evaluation (wall time of a
batched call divided by the batch size B; best of 7 repeats; one BLAS thread, see below), on
the compiled path (numba kernels, the default), on the numpy path (`RMP_GYM_NUMPY=1`, or no
numba) and for the reference-style solve of `benchmarks/reference_style.py`, all three timed
in the same process, interleaved. Regenerate with

    .venv/bin/python -m benchmarks --write      # this file and docs/benchmarks-envs.md
    .venv/bin/python benchmarks/bench_tree.py --write docs/benchmarks.md     # this file only

{table}

Trees: *2D GDS* is RMPflow's 2D example (goal attractor at (−3, 3) through an `Offset`,
obstacle `CircleDistance` centre 0 radius 1 with `CollisionAvoidance(ε = 0.2)`) at its start
state; *2D CLF* is the same with the goal leaf a `ClfLeaf` (spiral nominal, an action, the
CLF projection); *N robots* has one `Offset` on the stacked 2N configuration carrying N goal
attractor blocks plus all-pairs `PairwiseDistance(offset = 1, scale = 1)` with
`CollisionAvoidance(ε = 1e-8)` (N(N − 1)/2 pairs).

The yardstick, `benchmarks/reference_style.py`, is written in the structure of the RMPflow
authors' implementation: one Python object per node, column vectors, a dense Jacobian and
J̇ per edge, pullback by dense products and resolve by the SVD pseudo-inverse; the benchmark
checks that its acceleration agrees with the tree's before timing it (for *2D CLF* it
solves the GDS tree: the authors' structure has no CLF layer). The reference-style solve
builds one 1 × 2N Jacobian and one 2N × 2N product per robot pair, so it grows as N⁴.
Targets (issue 14): the 2D trees at B = 1 at least 3× faster than the reference-style solve;
the 100-robot tree within 2 ms at B = 1. Absolute timings on a small machine shared with
other work vary by a factor of 2–4 from run to run; the ratios within one run are what to
compare.

## Where a single env step goes

One step of the single `GoalReaching2D-v0` env (B = 1, the unit of Gymnasium's
`SyncVectorEnv` and of SB3's `DummyVecEnv`), per step, split into its parts:

{profile}

The parts are timed inside the same steps (the simulator's `step`, its RK4 substep and the
tree's start evaluation wrapped with timers; 100 random-action steps, the least disturbed of
several runs). A control period is one RK4 step (four tree evaluations, the first shared with
the certificate reported in `info`) plus one V at its end (V at its start is the previous
step's); step control almost never subdivides with the projection on. On the numpy path the
evaluations dominate: at B = 1 each is some 80 numpy calls on arrays of two or four numbers,
so per-call overhead, not arithmetic, is the cost. The compiled path evaluates the start
state edge by edge (a kernel per root edge and one for resolve, then the `TreeEval` with
every leaf's terms that `info` reports) and does the rest of the substep in one kernel call
(`rk4_substep` in `rmp_gym/rmp/_kernels.py`: the three later stages, the RK4 combination,
the rollback of instances that left the finite numbers, V at the end and the points of the
path where the clearance is sampled; the task's clearance is one call on those five
points). What is left
is numpy on tiny arrays, a few µs per call: the simulator's checks and step control and, now
half of the step, the environment layer (action check, reward with two goal distances,
success test, observation, the fifteen-key `info` and its conversion to Python scalars).
That layer is shared with the batched envs and with subclasses that override its parts
(rewards, observations); it is where the gap to the single-env targets lies
(docs/benchmarks-envs.md).

## The N-robot resolve

For N robots the root metric is a dense 2N × 2N matrix per instance: the goal leaves give
`w_i I₂` blocks on the diagonal and the pairs a graph Laplacian of rank-one 2 × 2 blocks
`m_p n_p n_pᵀ`. The compiled kernel assembles it in one pass over the pairs (scatter into
the four blocks of each pair, O(N²) work), never through a dense product per pair. Resolve is
one Cholesky factorisation and two substitutions: a kernel for 2N ≤ 64, LAPACK's
factorisation with the kernel's substitution beyond (at 2N = 200 the factorisation is
2.7 MFLOP). The Laplacian is not sparse: the barrier metric `s⁻⁴ (ε + ṡ²)` of an approaching
pair has no cutoff distance (at s = 19, ṡ = −1 it is 8 × 10⁻⁶ of a goal metric, far above
round-off), so dropping far pairs would change the solve, not just its cost; the dense
factorisation is the exact solve's floor. At B = 1024 and N = 100 the root metrics alone are
330 MB, so that cell measures memory bandwidth as much as arithmetic.

The script pins OpenBLAS to one thread (`OPENBLAS_NUM_THREADS=1` unless already set): the
matrices are at most 200 × 200, and on a small machine shared with other work the OpenBLAS
thread pool made a single 100 × 100 solve 10–100× slower and the timings erratic. Code that
evaluates many-robot trees in a loop (simulators, vector environments) should do the same,
e.g. with `threadpoolctl` or the environment variable.

Machine: {machine}.
"""


if __name__ == "__main__":
    main()
