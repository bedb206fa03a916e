"""Rollouts and metrics shared by the experiments.

``rollout`` runs a task's batch of B instances with a zero action (the base nominal, or
RMPflow-GDS) for a fixed simulated time and records every control period in a ``Trace``;
``run_metrics`` turns one instance of a trace into the JSON-ready numbers the experiments
report (time to goal, path length, clearance, the discrete Lyapunov bookkeeping, jerk, step
control statistics).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..sim import lyapunov_rose


@dataclass
class Trace:
    """One rollout of a batch of B instances over T control periods.

    t (T+1,): times (s); q, qd (T+1, B, n): states; goal (T+1, B, G, 2): goals in force at
    each state; success (T+1, B): the task's success criterion at each state;
    v_before, v_after (T, B): V at the start and end of each period; substeps (T, B);
    depth_limit_hit (T, B); min_clearance (T, B): smallest clearance during each period;
    events: ``(time, instance, what)`` notes (goal swaps); wall_s: wall-clock seconds;
    profile: under the Robotarium profile, its ``info`` of every period stacked ``(T, B, ...)``
    (``rmp_gym.robotarium.dynamics.ROBOTARIUM_INFO_KEYS``; empty otherwise).
    """

    dt: float
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    goal: np.ndarray
    success: np.ndarray
    v_before: np.ndarray
    v_after: np.ndarray
    substeps: np.ndarray
    depth_limit_hit: np.ndarray
    min_clearance: np.ndarray
    events: list = field(default_factory=list)
    wall_s: float = 0.0
    profile: dict = field(default_factory=dict)

    @property
    def batch(self) -> int:
        return self.q.shape[1]

    @property
    def lyapunov(self) -> np.ndarray:
        """V at every recorded state, ``(T+1, B)``."""
        return np.concatenate([self.v_before[:1], self.v_after], axis=0)


class Progress:
    """A progress line: tqdm when it is installed, else a plain line every 10 %."""

    def __init__(self, total: int, desc: str, enabled: bool = True):
        self.total, self.desc, self.enabled, self.n, self._next = total, desc, enabled, 0, 0.1
        self._bar = None
        if enabled:
            try:
                from tqdm import tqdm
            except ImportError:
                print(f"{desc}: 0%", file=sys.stderr, flush=True)
            else:
                self._bar = tqdm(total=total, desc=desc, unit="step", leave=False, mininterval=0.5)

    def update(self, n: int = 1):
        self.n += n
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(n)
        elif self.n >= self._next * self.total:
            print(f"{self.desc}: {100 * self.n / self.total:.0f}%", file=sys.stderr, flush=True)
            self._next += 0.1

    def close(self):
        if self._bar is not None:
            self._bar.close()


def rollout(
    task,
    q0,
    qd0,
    t_end: float,
    *,
    on_step: Callable | None = None,
    stop: Callable | None = None,
    desc: str = "rollout",
    progress: bool = True,
    dynamics=None,
) -> Trace:
    """Simulate ``task`` from ``q0, qd0`` (``(B, n)``) with a zero action up to ``t_end``.

    ``dynamics``: a ``rmp_gym.robotarium.RobotariumDynamics`` of ``task``, already reset to
    the start poses, to run under the Robotarium profile (``None``: the double integrators).

    ``on_step(task, k, t, q, qd, success)`` runs after each period (it may call
    ``task.set_goals``; it returns a list of event notes or ``None``);
    ``stop(success_so_far, events)`` ends the rollout early when it returns true
    (``success_so_far`` is the ``(k + 2, B)`` success record up to the current state).
    """
    q = np.array(q0, dtype=float).reshape(task.batch, task.dim)
    qd = np.array(qd0, dtype=float).reshape(task.batch, task.dim)
    task.check_start(q, qd)
    dt = task.simulator.dt
    steps = int(round(t_end / dt))
    B, n = q.shape
    t = np.arange(steps + 1) * dt
    Q, QD = np.empty((steps + 1, B, n)), np.empty((steps + 1, B, n))
    goal = np.empty((steps + 1,) + task.goal.shape)
    success = np.zeros((steps + 1, B), dtype=bool)
    vb, va = np.empty((steps, B)), np.empty((steps, B))
    sub, hit = np.empty((steps, B), dtype=int), np.empty((steps, B), dtype=bool)
    clear = np.empty((steps, B))
    Q[0], QD[0], goal[0], success[0] = q, qd, task.goal, task.success(q, qd)
    events: list = []
    profile: list = []
    bar = Progress(steps, desc, progress)
    start = time.perf_counter()
    k = 0
    for k in range(steps):
        r = task.step(q, qd, t[k])
        if dynamics is not None:
            r, info = dynamics.execute(r)
            dynamics.commit(info)
            profile.append(info)
        q, qd = r.q, r.qd
        vb[k], va[k] = r.lyapunov_before, r.lyapunov_after
        sub[k], hit[k], clear[k] = r.substeps, r.depth_limit_hit, r.min_clearance
        Q[k + 1], QD[k + 1] = q, qd
        success[k + 1] = task.success(q, qd)
        if on_step is not None:
            notes = on_step(task, k, t[k + 1], q, qd, success[k + 1])
            events.extend(notes or [])
        goal[k + 1] = task.goal
        bar.update()
        if stop is not None and stop(success[: k + 2], events):
            break
    else:
        k = steps - 1
    wall = time.perf_counter() - start
    bar.close()
    T = k + 1
    return Trace(
        dt,
        t[: T + 1],
        Q[: T + 1],
        QD[: T + 1],
        goal[: T + 1],
        success[: T + 1],
        vb[:T],
        va[:T],
        sub[:T],
        hit[:T],
        clear[:T],
        events,
        wall,
        {key: np.stack([p[key] for p in profile]) for key in (profile[0] if profile else ())},
    )


def first_time(flags: np.ndarray, t: np.ndarray) -> float | None:
    """The first time at which ``flags`` holds, or ``None``."""
    idx = np.flatnonzero(flags)
    return float(t[idx[0]]) if len(idx) else None


def path_length(p: np.ndarray) -> np.ndarray:
    """Length of polylines ``p (T, ..., 2)`` per trailing robot, shape ``(...)``."""
    return np.linalg.norm(np.diff(p, axis=0), axis=-1).sum(axis=0)


def jerk(p: np.ndarray, dt: float) -> np.ndarray:
    """Finite-difference jerk ``‖Δ³p‖ / dt³`` of positions ``p (T, ..., 2)``: ``(T−3, ...)``."""
    if len(p) < 4:
        return np.zeros((0,) + p.shape[1:-1])
    return np.linalg.norm(np.diff(p, n=3, axis=0), axis=-1) / dt**3


def run_metrics(trace: Trace, i: int, task, robots=None) -> dict:
    """The metrics of instance ``i`` of ``trace`` (JSON-ready).

    robots: indices of the robots whose path and jerk are measured (default all); the
    travel window for jerk is the time up to arrival (the whole run if it never arrives).
    """
    t, dt = trace.t, trace.dt
    pos = trace.q[:, i].reshape(len(t), -1, 2)
    robots = np.arange(pos.shape[1]) if robots is None else np.atleast_1d(robots)
    pos = pos[:, robots]
    arrival = first_time(trace.success[:, i], t)
    k_end = len(t) if arrival is None else int(round(arrival / dt)) + 1
    j = jerk(pos[:k_end], dt)
    dv = trace.v_after[:, i] - trace.v_before[:, i]
    rel = dv / np.maximum(1.0, np.abs(trace.v_before[:, i]))
    sub = trace.substeps[:, i]
    steps = len(sub)
    goal_dist = np.linalg.norm(task.goal_error(trace.q[-1, i][None])[0], axis=-1)
    return {
        "time_to_goal": arrival,
        "simulated_time": float(t[-1]),
        "path_length": float(path_length(pos).mean()),
        "min_clearance": float(trace.min_clearance[:, i].min()),
        "max_v_increase": float(dv.max()),
        "max_relative_v_increase": float(rel.max()),
        "v_violations": int(lyapunov_rose(trace.v_before[:, i], trace.v_after[:, i]).sum()),
        "v_start": float(trace.lyapunov[0, i]),
        "v_final": float(trace.lyapunov[-1, i]),
        "jerk_rms": float(np.sqrt(np.mean(j**2))) if j.size else 0.0,
        "jerk_max": float(j.max()) if j.size else 0.0,
        "final_goal_distance": float(goal_dist.max()),
        "steps": int(steps),
        "total_substeps": int(sub.sum()),
        "max_substeps": int(sub.max()),
        "subdivided_steps": int((sub > 1).sum()),
        "depth_limit_hits": int(trace.depth_limit_hit[:, i].sum()),
    }


def group_performance(trace: Trace) -> dict:
    """Simulation speed and step-control statistics of one batched rollout."""
    steps, B = trace.substeps.shape
    sim = float(trace.t[-1])
    return {
        "batch": int(B),
        "steps": int(steps),
        "simulated_seconds": sim,
        "wall_seconds": float(trace.wall_s),
        "simulated_seconds_per_wall_second": sim / trace.wall_s if trace.wall_s else None,
        "instance_seconds_per_wall_second": B * sim / trace.wall_s if trace.wall_s else None,
        "wall_ms_per_step": 1e3 * trace.wall_s / steps if steps else None,
        "fraction_subdivided": float((trace.substeps > 1).mean()),
        "mean_substeps": float(trace.substeps.mean()),
        "max_substeps": int(trace.substeps.max()),
        "depth_limit_hits": int(trace.depth_limit_hit.sum()),
    }


def merge_performance(groups: list[dict]) -> dict:
    """Totals over several rollouts (per instance-step weighting of the fractions)."""
    weights = np.array([g["steps"] * g["batch"] for g in groups], dtype=float)
    sim = sum(g["simulated_seconds"] * g["batch"] for g in groups)
    wall = sum(g["wall_seconds"] for g in groups)
    return {
        "rollouts": len(groups),
        "instance_steps": int(weights.sum()),
        "instance_seconds": sim,
        "wall_seconds": wall,
        "instance_seconds_per_wall_second": sim / wall if wall else None,
        "fraction_subdivided": float(
            np.dot(weights, [g["fraction_subdivided"] for g in groups]) / weights.sum()
        ),
        "mean_substeps": float(
            np.dot(weights, [g["mean_substeps"] for g in groups]) / weights.sum()
        ),
        "max_substeps": max(g["max_substeps"] for g in groups),
        "depth_limit_hits": sum(g["depth_limit_hits"] for g in groups),
    }


def jsonable(obj):
    """Numbers, arrays and containers as plain JSON values (non-finite floats → None)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer | int):
        return int(obj)
    if isinstance(obj, np.floating | float):
        return float(obj) if math.isfinite(obj) else None
    return obj


def write_result(out, name: str, result: dict) -> dict:
    """``result`` made JSON-safe and written to ``out/<name>.json``; returns the safe copy."""
    import json

    result = jsonable(result)
    (out / f"{name}.json").write_text(json.dumps(result, indent=2))
    return result
