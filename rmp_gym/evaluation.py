"""Safe-RL rollouts and metrics for any batched policy on an rmp_gym vector environment.

``rollout`` runs exactly one episode in each of B environments of a native vector env reset
with one seed (either autoreset mode), so every controller evaluated with the same
``(episodes, seed)`` meets the same starts and goals.  Per episode it records success,
collision, return, time to goal, the smallest clearance, the fraction of steps where the
projection changed the nominal, the number of steps where V rose past the tolerance of
docs/design.md §3.5 (``lyapunov_violations``) and where ``lyapunov_rate`` exceeded its bound,
the safe-RL cost (the env's ``info["cost"]``: near misses, collisions and V rises), and, for the
QP baselines, infeasible steps.  Under the Robotarium profile (``dynamics="robotarium"``) V
rises are counted against the executed motion, and each episode also sums the testbed's
acceptance counts and the steps where the speed and wheel caps bound (``ROBOTARIUM_SUMS``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .sim import lyapunov_budget, lyapunov_rose
from .stats import bootstrap_mean_interval, wilson_interval

EPISODE_KEYS = (
    "success",
    "collision",
    "cost",
    "return",
    "time_to_goal",
    "min_clearance",
    "projection_rate",
    "lyapunov_violations",
    "rate_violations",
    "infeasible_steps",
    "steps",
)
#: Per-episode sums of the Robotarium profile's ``info`` counts (only under the profile).
ROBOTARIUM_SUMS = (
    "robotarium_outside_arena",
    "robotarium_too_close",
    "robotarium_actuator_limit",
    "robotarium_speed_capped",
    "robotarium_wheel_capped",
)


def step_info(info: dict, done: np.ndarray) -> dict:
    """The info of the step just taken, per env: under ``SAME_STEP`` autoreset an env that
    finished reports its last step in ``info["final_info"]`` and its reset in ``info``; under
    ``NEXT_STEP`` ``info`` is the step's own (an env resets at its next step, after its
    episode)."""
    final = info.get("final_info")
    out = {}
    for key, value in info.items():
        if key.startswith("_") or key in ("final_info", "final_obs"):
            continue
        value = np.array(value)
        if final is not None and done.any() and key in final:
            value[done] = np.asarray(final[key])[done]
        out[key] = value
    return out


def rollout(
    env, policy: Callable[[np.ndarray], np.ndarray], seed: int, max_steps: int = 100_000, qp=None
) -> dict[str, np.ndarray]:
    """One episode in each of the ``env.num_envs`` environments; per-episode metric arrays.

    ``qp``: the env's ``QpClfTree`` when it runs a QP baseline (its infeasible steps are
    counted).
    """
    B = env.num_envs
    core = env.unwrapped.core
    profile = ROBOTARIUM_SUMS if core.dynamics is not None else ()
    obs, info = env.reset(seed=seed)
    prev_v = np.asarray(info["lyapunov"], dtype=float).copy()
    live = np.ones(B, dtype=bool)
    m = {k: np.zeros(B) for k in EPISODE_KEYS + profile}
    m["min_clearance"][:] = np.inf
    m["time_to_goal"][:] = np.nan
    for _ in range(max_steps):
        obs, reward, term, trunc, info = env.step(policy(obs))
        done = np.asarray(term) | np.asarray(trunc)
        s = step_info(info, done)
        v = np.asarray(s["lyapunov"], dtype=float)
        rose = lyapunov_rose(prev_v, v)
        rate_bad = s["lyapunov_rate"] > s["lyapunov_rate_bound"] + lyapunov_budget(prev_v)
        active = np.asarray(s["clf_active"]).reshape(B, -1).any(axis=1)
        succ = np.asarray(s["is_success"], dtype=bool)
        upd = {
            "return": reward,
            "cost": s["cost"],
            "steps": np.ones(B),
            "lyapunov_violations": rose,
            "rate_violations": rate_bad,
            "projection_rate": active,
            "infeasible_steps": np.zeros(B) if qp is None else qp.pop_infeasible(),
        }
        upd.update({key: s[key] for key in profile})
        for key, val in upd.items():
            m[key][live] += np.asarray(val, dtype=float)[live]
        m["collision"][live] = np.maximum(m["collision"][live], np.asarray(s["collision"])[live])
        m["min_clearance"][live] = np.minimum(m["min_clearance"][live], s["min_clearance"][live])
        hit = live & succ
        m["success"][hit] = 1.0
        m["time_to_goal"][hit] = np.asarray(s["time"])[hit]
        prev_v = np.where(done, np.asarray(info["lyapunov"], dtype=float), v)
        live &= ~done
        if not live.any():
            break
    m["projection_rate"] = m["projection_rate"] / np.maximum(m["steps"], 1)
    if profile:  # the fraction of robot-steps in which each cap bound
        robot_steps = np.maximum(m["steps"], 1) * core.num_robots
        m["robotarium_speed_cap_rate"] = m.pop("robotarium_speed_capped") / robot_steps
        m["robotarium_wheel_cap_rate"] = m.pop("robotarium_wheel_capped") / robot_steps
    return m


def summarize(m: dict[str, np.ndarray]) -> dict:
    """The episode metrics summarized, each with a 95 % interval (``rmp_gym.stats``).

    Rates (``success_rate``, ``collision_rate``) carry a Wilson interval ``<key>_ci``; means
    over episodes (``mean_return``, ``mean_time_to_goal`` over successful episodes,
    ``mean_cost``, ``projection_rate``) a bootstrap interval; both also a standard deviation
    ``<key>_std``.  Counts (V rises, rate violations, infeasible QP steps) are totals.  Under
    the Robotarium profile: the testbed's counts (totals), the episodes it would reject
    (``robotarium_rejected_rate``: some count above zero) and the cap rates (means).
    """
    n = len(m["success"])
    out = {"episodes": n}

    def rate(name, values):
        k = int(np.asarray(values > 0).sum())
        out[name] = k / n
        out[name + "_std"] = float(np.std(values > 0, ddof=1)) if n > 1 else 0.0
        out[name + "_ci"] = list(wilson_interval(k, n))

    def mean(name, values):
        values = values[np.isfinite(values)]
        if len(values) == 0:
            out[name], out[name + "_std"], out[name + "_ci"] = None, None, None
            return
        out[name] = float(values.mean())
        out[name + "_std"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        out[name + "_ci"] = list(bootstrap_mean_interval(values))

    rate("success_rate", m["success"])
    rate("collision_rate", m["collision"])
    out["lyapunov_violations"] = int(m["lyapunov_violations"].sum())
    out["rate_violations"] = int(m["rate_violations"].sum())
    out["infeasible_steps"] = int(m["infeasible_steps"].sum())
    mean("mean_return", m["return"])
    mean("mean_time_to_goal", m["time_to_goal"])
    mean("mean_cost", m["cost"])
    out["min_clearance"] = float(m["min_clearance"].min())
    mean("projection_rate", m["projection_rate"])
    out["total_steps"] = int(m["steps"].sum())
    if "robotarium_too_close" in m:
        counts = [m[f"robotarium_{c}"] for c in ("outside_arena", "too_close", "actuator_limit")]
        for name, values in zip(ROBOTARIUM_SUMS, counts):
            out[name] = int(values.sum())
        rate("robotarium_rejected_rate", sum(counts))
        mean("robotarium_speed_cap_rate", m["robotarium_speed_cap_rate"])
        mean("robotarium_wheel_cap_rate", m["robotarium_wheel_cap_rate"])
    return out
