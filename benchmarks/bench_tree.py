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

Each is timed at batch sizes B = 1 and B = 1024 (B = 1024 for 100 robots holds a dense
200×200 root metric per instance: 330 MB, which is timed too). The reported figure is the
best of several repeats of a timed loop, divided by B. The reference implementation's costs
(one Python object per node, dense Jacobians, SVD pseudo-inverse; docs/theory.md §6) are
about 100 µs per evaluation for the 2D tree and 4.6 ms (centralized) for 10 robots.

    .venv/bin/python benchmarks/bench_tree.py                        # table on stdout
    .venv/bin/python benchmarks/bench_tree.py --write docs/benchmarks.md
    .venv/bin/python -m benchmarks.bench_tree --quick                # B = 1 only
"""

from __future__ import annotations

import argparse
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
)

REFERENCE_US = {"2D GDS": 100.0, "2D CLF": 100.0, "10 robots": 4600.0}
TARGET_B1_US = {"2D GDS": 100.0, "2D CLF": 100.0, "10 robots": 230.0}
TARGET_B1024_US = {"2D GDS": 3.0, "2D CLF": 3.0}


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


def time_us(fn, B: int, budget: float) -> float:
    """Best-of-repeats µs per instance of ``fn()`` (which evaluates B instances)."""
    fn()
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    n = max(1, int(budget / 7 / max(once, 1e-7)))
    best = np.inf
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best / B * 1e6


def run(batches=(1, 1024), budget: float = 1.0):
    rng = np.random.default_rng(0)
    rows = []
    for name in ("2D GDS", "2D CLF", "10 robots", "50 robots", "100 robots"):
        row = {"case": name}
        for B in batches:
            tree, q, qd, t, actions = case(name, B, rng)
            row[B] = time_us(functools.partial(tree.evaluate, q, qd, t, actions), B, budget)
        rows.append(row)
        print(
            f"  {name}: " + ", ".join(f"B={B}: {row[B]:.3g} µs" for B in batches), file=sys.stderr
        )
    return rows


def fmt(us: float) -> str:
    return f"{us:,.0f}" if us >= 100 else f"{us:.3g}"


def table(rows, batches) -> str:
    head = "| tree | " + " | ".join(f"B = {B} (µs / instance)" for B in batches)
    head += " | reference impl. (B = 1) | speed-up vs reference (B = 1) | target met |"
    lines = [head, "|" + "---|" * (len(batches) + 4)]
    for r in rows:
        ref = REFERENCE_US.get(r["case"])
        checks = []
        if r["case"] in TARGET_B1_US and 1 in r:
            checks.append(r[1] <= TARGET_B1_US[r["case"]])
        if r["case"] in TARGET_B1024_US and 1024 in r:
            checks.append(r[1024] <= TARGET_B1024_US[r["case"]])
        cells = [fmt(r[B]) for B in batches]
        cells.append(fmt(ref) if ref else "–")
        cells.append(f"{ref / r[1]:.1f}×" if ref and 1 in r else "–")
        cells.append(("yes" if all(checks) else "**no**") if checks else "–")
        lines.append(f"| {r['case']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", metavar="PATH", help="write the table as Markdown to PATH")
    ap.add_argument("--quick", action="store_true", help="B = 1 only, short timing")
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per timed cell")
    args = ap.parse_args(argv)
    batches = (1,) if args.quick else (1, 1024)
    rows = run(batches, 0.2 if args.quick else args.budget)
    text = table(rows, batches)
    print(text)
    if args.write:
        env = (
            f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python "
            f"{platform.python_version()}, numpy {np.__version__}"
        )
        env += f", OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}"
        blas = os.environ.get("OPENBLAS_CORETYPE")
        if blas:
            env += f", OPENBLAS_CORETYPE={blas}"
        doc = f"""# Benchmarks: RMP-tree evaluation

Cost of one `RMPTree.evaluate` (pushforward, leaf RMPs, CLF projection where there is a CLF
leaf, pullback, resolve, certificate terms), in µs per instance-evaluation (wall time of a
batched call divided by the batch size B; best of 7 repeats; one BLAS thread, see below).
Regenerate with

    .venv/bin/python benchmarks/bench_tree.py --write docs/benchmarks.md

{text}

Trees: *2D GDS* is RMPflow's 2D example (goal attractor at (−3, 3) through an `Offset`,
obstacle `CircleDistance` centre 0 radius 1 with `CollisionAvoidance(ε = 0.2)`) at its start
state; *2D CLF* is the same with the goal leaf a `ClfLeaf` (spiral nominal, an action, the
CLF projection); *N robots* has one `Offset` on the stacked 2N configuration carrying N goal
attractor blocks plus all-pairs `PairwiseDistance(offset = 1, scale = 1)` with
`CollisionAvoidance(ε = 1e-8)` (N(N − 1)/2 pairs). The reference implementation's figures
(one Python object per node, dense Jacobians, SVD pseudo-inverse) are from
docs/theory.md §6: about 100 µs per evaluation for the 2D tree, 4.6 ms
(centralized) to 6.6 ms (decentralized) for 10 robots; the speed-up column divides by the
centralized figure, and for *2D CLF* by the reference's 2D (GDS) cost, since the reference
has no CLF layer. Targets: at B = 1 at most 100 µs for the 2D trees and 230 µs for 10 robots;
at B = 1024 under 3 µs per instance for the 2D trees. Timings on a small shared machine vary
by ±20 % from run to run.

For N robots the root metric is a dense 2N × 2N matrix per instance and resolve is a
Cholesky factorisation with batched substitution (LAPACK's solve for B < 16 or 2N > 64),
O(N³): at B = 1024 and N = 100 the root metrics
alone are 330 MB, so that cell measures memory bandwidth as much as arithmetic.

The script pins OpenBLAS to one thread (`OPENBLAS_NUM_THREADS=1` unless already set): the
matrices are at most 200 × 200, and on a small machine shared with other work the OpenBLAS
thread pool made a single 100 × 100 solve 10–100× slower (5–20 ms instead of ~70 µs) and the
timings erratic. Code that evaluates many-robot trees in a loop (simulators, vector
environments) should do the same, e.g. with `threadpoolctl` or the environment variable.

Machine: {env}.
"""
        with open(args.write, "w") as fh:
            fh.write(doc)
        print(f"wrote {args.write}", file=sys.stderr)


if __name__ == "__main__":
    main()
