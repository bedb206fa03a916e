"""Safe-RL rollouts and metrics for any batched policy on an rmp_gym vector environment.

``rollout`` runs exactly one episode in each of B environments of a native vector env reset
with one seed, so every controller evaluated with the same ``(episodes, seed)`` meets the
same starts and goals.  Per episode it records success, collision, return, time to goal,
the smallest clearance, the fraction of steps where the projection changed the nominal, the
number of steps where V rose past the tolerance of docs/design.md §3.5 (``lyapunov_violations``) and
where ``lyapunov_rate`` exceeded its bound, and, for the QP baselines, infeasible steps.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .sim import lyapunov_budget, lyapunov_rose

EPISODE_KEYS = (
    "success",
    "collision",
    "return",
    "time_to_goal",
    "min_clearance",
    "projection_rate",
    "lyapunov_violations",
    "rate_violations",
    "infeasible_steps",
    "steps",
)


def step_info(info: dict, done: np.ndarray) -> dict:
    """The info of the step just taken, per env: under ``SAME_STEP`` autoreset an env that
    finished reports its last step in ``info["final_info"]`` and its reset in ``info``."""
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
    obs, info = env.reset(seed=seed)
    prev_v = np.asarray(info["lyapunov"], dtype=float).copy()
    live = np.ones(B, dtype=bool)
    m = {k: np.zeros(B) for k in EPISODE_KEYS}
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
            "steps": np.ones(B),
            "lyapunov_violations": rose,
            "rate_violations": rate_bad,
            "projection_rate": active,
            "infeasible_steps": np.zeros(B) if qp is None else qp.pop_infeasible(),
        }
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
    return m


def summarize(m: dict[str, np.ndarray]) -> dict:
    """Means with standard deviations and 95 % confidence half-widths of the episode metrics."""
    n = len(m["success"])
    out = {"episodes": n}

    def stat(name, values):
        values = values[np.isfinite(values)]
        if len(values) == 0:
            out[name], out[name + "_std"], out[name + "_ci95"] = None, None, None
            return
        std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
        out[name] = float(values.mean())
        out[name + "_std"] = std
        out[name + "_ci95"] = 1.96 * std / np.sqrt(len(values))

    stat("success_rate", m["success"])
    stat("collision_rate", m["collision"])
    out["lyapunov_violations"] = int(m["lyapunov_violations"].sum())
    out["rate_violations"] = int(m["rate_violations"].sum())
    out["infeasible_steps"] = int(m["infeasible_steps"].sum())
    stat("mean_return", m["return"])
    stat("mean_time_to_goal", m["time_to_goal"])
    out["min_clearance"] = float(m["min_clearance"].min())
    stat("projection_rate", m["projection_rate"])
    out["total_steps"] = int(m["steps"].sum())
    return out
