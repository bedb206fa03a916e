"""Where a batched env-step's time goes: the native vector env of an id profiled over random
steps (cProfile on this thread's CPU time, so that other processes' load counts less), its
functions' own time summed by layer.

    .venv/bin/python -m benchmarks.profile_step --env rmp_gym/GoalReaching2D-v0 --batch 4096
    .venv/bin/python -m benchmarks.profile_step --env rmp_gym/MultiRobotGoalReaching-v0 \
        --batch 1024 --top 15
    .venv/bin/python -m benchmarks.profile_step --batch 4096 --threads 2 --before
    .venv/bin/python -m benchmarks.profile_step --batch 4096 --threads 2 --numpy-layer \
        --rounds 21

With ``--threads N`` (N > 1) it measures instead what of a step stays on the calling thread:
the CPU time of each thread per step (``time.thread_time``, which other processes' load
hardly changes), split into the simulator's parts (``rmp_gym.sim.threads.map_parts``) and
the rest, against the same env on one thread in the same process (interleaved).  The bound
``T₁ / (serial + the busiest thread's parts)`` is the speed-up N free cores could give if
the parts never waited for each other (for Python's lock, say): an upper bound.  With
``--before`` also for the step as it was before its env layer moved into the parts
(``legacy_layer``, ``eager_join``), in the same rounds; with ``--numpy-layer`` also for the
step with the numpy env layer where the core has a compiled one (the 2D core), likewise.

Layers: the compiled kernels (``rmp_gym/rmp/_kernels.py``), the compiled env layer
(``rmp_gym/_env_layer_kernels.py``), the rest of ``rmp_gym/rmp`` (the
tree's and the fused edges' Python), the simulator's Python (``rmp_gym/sim``), the tasks
(clearance, success, distances), the env layer (``rmp_gym/envs``, ``rmp_gym/observations.py``)
and numpy itself called from any of them; profiling adds a little per Python call.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import dataclasses
import os
import pstats
import statistics
import sys
import threading
import time

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rmp_gym  # noqa: E402, F401  (registers the environments)
import rmp_gym.envs.goal_reaching_2d as goal_reaching_2d  # noqa: E402
import rmp_gym.sim.integrator as integrator  # noqa: E402
from rmp_gym.rmp import fused  # noqa: E402

LAYERS = (  # (path fragment, layer), the first match wins
    ("rmp/_kernels.py", "compiled kernels"),
    ("rmp_gym/_env_layer_kernels.py", "compiled env layer"),
    ("rmp_gym/rmp/", "rmp Python (tree, fused edges)"),
    ("rmp_gym/sim/", "simulator Python"),
    ("rmp_gym/tasks/", "tasks (clearance, success, distances)"),
    ("rmp_gym/envs/", "env layer (core, vector env, observation)"),
    ("rmp_gym/observations.py", "env layer (core, vector env, observation)"),
)


def layer(path: str) -> str:
    path = path.replace(os.sep, "/")
    return next((name for part, name in LAYERS if part in path), "numpy and builtins")


def make(env_id: str, batch: int, num_threads: int | None = None, kwargs=None):
    """The native vector env of ``env_id`` (``kwargs``: its keywords)."""
    kwargs = dict(kwargs or {})
    if num_threads is not None:
        kwargs["num_threads"] = num_threads
    return gym.make_vec(env_id, num_envs=batch, vectorization_mode="vector_entry_point", **kwargs)


def profile(env_id: str, batch: int, steps: int, seed: int = 0) -> pstats.Stats:
    """cProfile (thread CPU time) of ``steps`` random steps after five warm-up steps."""
    env = make(env_id, batch)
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


class PartClock:
    """Wraps ``map_parts`` to sum each thread's CPU time (s) inside the parts it steps
    (``inside``) and, of it, inside the compiled kernels (``kernels``: ``kernel_clock``'s
    per-thread sums, read before and after each part)."""

    def __init__(self, kernels: dict | None = None):
        self.inside: dict[int, float] = {}
        self.in_kernels: dict[int, float] = {}
        self.kernels = {} if kernels is None else kernels
        self.real = integrator.map_parts

    def __call__(self, step, count, threads):
        def timed(k):
            ident = threading.get_ident()
            start, start_kernels = time.thread_time(), self.kernels.get(ident, 0.0)
            try:
                return step(k)
            finally:
                self.inside[ident] = self.inside.get(ident, 0.0) + time.thread_time() - start
                spent = self.kernels.get(ident, 0.0) - start_kernels
                self.in_kernels[ident] = self.in_kernels.get(ident, 0.0) + spent

        return self.real(timed, count, threads)


#: The compiled kernels a step calls that hold no Python lock, by module: the tree's and the
#: simulator's, and the 2D env layer's.
NOGIL_KERNELS = (
    (fused.K, ("block_edge", "distance_edge", "resolve", "tree_stage", "rk4_substep")),
    (goal_reaching_2d, ("goal_reaching_2d_layer",)),
)


@contextlib.contextmanager
def kernel_clock():
    """Within it, the CPU time (s) each thread spends inside ``NOGIL_KERNELS`` is summed
    into the yielded dict (thread id → s; a wrapper per kernel; none without numba)."""
    inside: dict[int, float] = {}
    wrapped = []

    def timed(real):
        def call(*args):
            start = time.thread_time()
            try:
                return real(*args)
            finally:
                ident = threading.get_ident()  # each thread adds to its own entry
                inside[ident] = inside.get(ident, 0.0) + time.thread_time() - start

        return call

    for module, names in NOGIL_KERNELS if fused.K is not None else ():
        for name in names:
            wrapped.append((module, name, getattr(module, name)))
            setattr(module, name, timed(wrapped[-1][2]))
    try:
        yield inside
    finally:
        for module, name, real in wrapped:
            setattr(module, name, real)


def legacy_layer(env) -> None:
    """Give the vector env ``env`` the step as it was before its env layer moved into the
    parts: reward, flags, ``info`` and observations on the whole batch after the simulation
    (in numpy, where the core has a compiled env layer),
    and a reset that evaluates again what ``check_state`` evaluated (``commit``'s V,
    ``reset_info``'s evaluation, clearance and success on the whole batch)."""
    core = env.unwrapped.core
    core.threaded_env_layer = False
    if hasattr(core, "compiled_layer"):  # the 2D core's compiled env layer came later still
        core.compiled_layer = lambda: False
    commit = core.commit

    def recompute(index, q, qd, goal, heading=None, checked=None):
        commit(index, q, qd, goal, heading)

    core.commit = recompute


@contextlib.contextmanager
def eager_join():
    """Within it, the parts' evaluations are joined as before the lazy join: every field of
    every leaf copied into the batch's arrays at once."""
    lazy = integrator._joined

    def eager(parts):
        cls = type(parts[0])
        fields = dataclasses.fields(cls)
        return cls(
            **{f.name: integrator._concat([getattr(p, f.name) for p in parts]) for f in fields}
        )

    integrator._joined = eager
    try:
        yield
    finally:
        integrator._joined = lazy


def serial_share(
    env_id: str,
    batch: int,
    steps: int,
    threads: int,
    rounds: int = 5,
    kwargs=None,
    before: bool = False,
    numpy_layer: bool = False,
) -> dict:
    """Per step (s of CPU), for the step as it is (``"now"``), with ``before`` as it was
    (``legacy_layer``, ``eager_join``) and with ``numpy_layer`` as it is but with the numpy
    env layer of a core that has a compiled one (``"numpy layer"``, the 2D core's
    ``compiled_layer`` off): one thread's whole step (``"one thread"``), and
    on ``threads`` threads the calling thread's work outside the parts (``"serial"``), the
    busiest thread's parts, the bound (module docstring), the parts' time outside the
    compiled kernels summed over the threads (``"parts outside the kernels"``: the Python
    and numpy that hold Python's lock, but for numpy's longer loops) and the ``"lock
    bound"``, one thread's step over the serial work plus the busiest thread's parts or, if
    longer, that lock-held time; medians over ``rounds`` interleaved rounds of ``steps``
    random steps of the env made with ``kwargs``."""
    kinds = ("now",) + ("before",) * before + ("numpy layer",) * numpy_layer
    envs = {(kind, n): make(env_id, batch, n, kwargs) for kind in kinds for n in (1, threads)}
    for (kind, _), env in envs.items():
        if kind == "before":
            legacy_layer(env)
        elif kind == "numpy layer":
            env.unwrapped.core.compiled_layer = lambda: False
    rng = np.random.default_rng(0)
    shape = next(iter(envs.values())).action_space.shape
    actions = rng.uniform(-1, 1, (rounds * steps + 5, *shape))
    for (kind, _), env in envs.items():
        with eager_join() if kind == "before" else contextlib.nullcontext():
            env.reset(seed=0)
            for a in actions[:5]:
                env.step(a)
    keys = ("one thread", "serial", "parts (busiest thread)", "bound")
    keys += ("parts outside the kernels", "lock bound")
    rows = {kind: {k: [] for k in keys} for kind in kinds}
    with kernel_clock() as kernels:
        clock = PartClock(kernels)
        integrator.map_parts = clock
        try:
            _rounds(envs, actions, rounds, steps, clock, rows)
        finally:
            integrator.map_parts = clock.real
    for env in envs.values():
        env.close()
    out = {kind: {k: statistics.median(v) for k, v in row.items()} for kind, row in rows.items()}
    return out if before or numpy_layer else out["now"]


def _rounds(envs: dict, actions, rounds: int, steps: int, clock: PartClock, rows: dict):
    """``serial_share``'s timed rounds, appended to ``rows``."""
    for r in range(rounds):
        chunk = actions[5 + r * steps : 5 + (r + 1) * steps]
        for (kind, n), env in envs.items():
            clock.inside.clear()
            clock.in_kernels.clear()
            with eager_join() if kind == "before" else contextlib.nullcontext():
                start = time.thread_time()
                for a in chunk:
                    env.step(a)
                mine = (time.thread_time() - start) / steps
            row = rows[kind]
            if n == 1:
                row["one thread"].append(mine)
                continue
            inside = {k: v / steps for k, v in clock.inside.items()}
            serial = mine - inside.get(threading.get_ident(), 0.0)
            busiest = max(inside.values(), default=0.0)
            held = sum(inside.values()) - sum(clock.in_kernels.values()) / steps
            row["serial"].append(serial)
            row["parts (busiest thread)"].append(busiest)
            row["bound"].append(row["one thread"][-1] / (serial + busiest))
            row["parts outside the kernels"].append(held)
            row["lock bound"].append(row["one thread"][-1] / (serial + max(busiest, held)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="rmp_gym/GoalReaching2D-v0")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--top", type=int, default=0, help="also list the N costliest functions")
    ap.add_argument(
        "--threads", type=int, default=1, help="N > 1: what stays on the calling thread"
    )
    ap.add_argument("--before", action="store_true", help="with --threads: also the step as it was")
    ap.add_argument(
        "--numpy-layer", action="store_true", help="with --threads: also the numpy env layer"
    )
    ap.add_argument("--rounds", type=int, default=5, help="with --threads: interleaved rounds")
    args = ap.parse_args(argv)
    if args.threads > 1:
        shares = serial_share(
            args.env,
            args.batch,
            args.steps,
            args.threads,
            args.rounds,
            before=args.before,
            numpy_layer=args.numpy_layer,
        )
        shares = shares if args.before or args.numpy_layer else {"now": shares}
        print(f"{args.env}, B = {args.batch}, {args.threads} threads (CPU ms per step, medians):")
        for kind, share in shares.items():
            one, serial = share["one thread"], share["serial"]
            print(
                f"  {kind}: one thread, whole step {one * 1e3:.3f}; {args.threads} threads: "
                f"calling thread outside the parts {serial * 1e3:.3f} "
                f"({100 * serial / one:.1f} %), busiest thread's parts "
                f"{share['parts (busiest thread)'] * 1e3:.3f}; bound {share['bound']:.2f}x; "
                f"parts outside the kernels (all threads) "
                f"{share['parts outside the kernels'] * 1e3:.3f}, lock bound "
                f"{share['lock bound']:.2f}x"
            )
        return shares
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
