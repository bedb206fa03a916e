"""How the action's authority meets step control: V rises, depth-limit hits and fallbacks.

    .venv/bin/python -m benchmarks.stiffness --scales 500 1000 2000 4000 --steps 400

For each env (``ENVS``) and ``action_scale`` in ``--scales`` (or, with ``--kappa``, each
action stiffness ``κ = action_scale · dt / (v_ref · 2^max_depth)``: the turning the action can
impose, in radians, over the finest substep step control may take), one single env runs
``--steps`` steps of an adversarial policy (``--policy``: random corners of the action box by
default), episodes reset as they end.  Scales beyond the envs' bound
(``rmp_gym.tasks.base.max_action_scale``) are measured with the bound lifted (the scale is
set on the built ``ControlParams``), which is what the bound was chosen from.  Per run
it prints the V rises past the tolerance, the steps whose substeps hit the depth limit (the
fallback replaced them), the steps that used the fallback's stop, the mean substeps per step
and the wall time.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from rmp_gym.registry import ENVS as RECORDS
from rmp_gym.sim.certificate import lyapunov_rose

#: The envs measured, each with the keyword arguments of the test suite's size.
ENVS = {r.id: {**r.kwargs, **r.test_kwargs} for r in RECORDS.values()}


def corners(rng, shape):
    return rng.choice([-1.0, 1.0], shape)


def uniform(rng, shape):
    return rng.uniform(-1.0, 1.0, shape)


POLICIES = {"corners": corners, "random": uniform}


def _core(env_id: str, kwargs: dict, *, scale=None, kappa=None):
    """The env's core (batch one) at ``action_scale`` ``scale`` or at stiffness ``kappa``,
    the bound lifted."""
    import gymnasium as gym

    import rmp_gym  # noqa: F401  (registers the environments)

    default = gym.make(env_id, **kwargs).unwrapped.core
    c = default.params.control
    if kappa is not None:
        scale = kappa * c.v_ref * 2**c.max_depth / c.dt
    control = replace(c)
    object.__setattr__(control, "action_scale", float(scale))  # past the bound's check
    params = replace(default.params)
    object.__setattr__(params, "control", control)
    return type(default)(1, params=params, **kwargs), float(scale)


def measure(env_id, kwargs, steps, policy, seed=0, **scale):
    """One run: a dict of counts (see the module docstring)."""
    core, action_scale = _core(env_id, kwargs, **scale)
    rng = np.random.default_rng(seed)
    index = np.zeros(1, dtype=np.int64)
    core.reset(rng, index, None)
    results, simulate = [], core.task.step
    core.task.step = lambda *a, **k: results.append(simulate(*a, **k)) or results[-1]
    rises = hits = stops = substeps = 0
    start = time.perf_counter()
    for _ in range(steps):
        action = core.check_action(policy(rng, core.action_space.shape), None)
        V0 = core.V.copy()
        _, terminated, _, info = core.step(action)
        rises += int(lyapunov_rose(V0, info["lyapunov"]).sum())
        hits += int(info["depth_limit_hit"].sum())
        stops += int(results.pop().stopped.sum())
        substeps += int(info["substeps"].sum())
        if terminated.any() or core.steps[0] >= RECORDS[env_id].max_episode_steps:
            core.reset(rng, index, None)
    return {
        "env": env_id.split("/")[-1],
        "action_scale": action_scale,
        "kappa": action_scale
        * core.dt
        / (core.params.control.v_ref * 2**core.task.simulator.max_depth),
        "v_rises": rises,
        "depth_limit_hits": hits,
        "stops": stops,
        "mean_substeps": substeps / steps,
        "seconds": time.perf_counter() - start,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=float, nargs="*", default=[])
    ap.add_argument("--kappa", type=float, nargs="*", default=[])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--policy", choices=list(POLICIES), default="corners")
    ap.add_argument("--envs", nargs="*", default=list(ENVS), help="env ids (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    runs = [{"scale": s} for s in args.scales] + [{"kappa": k} for k in args.kappa]
    print("| env | action_scale | κ | V rises | depth-limit hits | stops | substeps | s |")
    print("|---|---|---|---|---|---|---|---|")
    for env_id in args.envs:
        for run in runs:
            m = measure(env_id, ENVS[env_id], args.steps, POLICIES[args.policy], args.seed, **run)
            print(
                f"| {m['env']} | {m['action_scale']:.4g} | {m['kappa']:.3g} | {m['v_rises']} "
                f"| {m['depth_limit_hits']} | {m['stops']} | {m['mean_substeps']:.1f} "
                f"| {m['seconds']:.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
