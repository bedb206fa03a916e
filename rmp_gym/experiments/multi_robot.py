"""Multi-robot goal reaching (paper Fig. 3): ten robots swap to the antipodes of their starts.

RMPflow-CLF with spiral nominals against RMPflow-GDS goal attractors, from the exactly
symmetric start (the deadlock case) and, in the full run, from a few starts with the
reference's N(0, 0.2²) noise (which breaks the symmetry).  Besides the common metrics it
measures the deadlock: time for all robots to reach their goals, closest approach to the
centre, time spent within ``CENTRE_RADIUS`` of the centre and the robots' speed there, stall
time (mean speed below ``STALL_SPEED`` before arrival) and jerk.

Writes ``multi_robot_trajectories.png`` (two panels as in Fig. 3), ``multi_robot_centre.png``
(distance to the centre and mean speed over time), ``multi_robot_lyapunov.png`` and
``multi_robot.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..tasks import MultiRobotGoalReaching
from . import plots
from .metrics import (
    first_time,
    group_performance,
    merge_performance,
    rollout,
    run_metrics,
    write_result,
)

NAME = "multi_robot"
CONTROLLERS = {"clf_spiral": "spiral", "gds": None}
DURATION = 150.0  # long enough for GDS to leave the symmetric deadlock (≈ 110–125 s)
QUICK_DURATION = 45.0  # spiral arrives at ≈ 36 s; GDS is still stuck
CENTRE_RADIUS = 3.0
STALL_SPEED = 0.1
NOISE, NOISY_STARTS = 0.2, 3


def centre_metrics(trace, i: int, num_robots: int) -> dict:
    """Deadlock measures of instance ``i`` over its travel window (up to arrival)."""
    T = len(trace.t)
    pos = trace.q[:, i].reshape(T, num_robots, 2)
    speed = np.linalg.norm(trace.qd[:, i].reshape(T, num_robots, 2), axis=-1)
    dist = np.linalg.norm(pos, axis=-1)
    arrival = first_time(trace.success[:, i], trace.t)
    k_end = T if arrival is None else int(round(arrival / trace.dt)) + 1
    inside = dist[:k_end] < CENTRE_RADIUS
    inside_speed = speed[:k_end][inside]
    return {
        "min_centre_distance": float(dist.min()),
        "time_within_centre_radius": float(inside.sum() * trace.dt / num_robots),
        "speed_within_centre_radius_mean": (
            float(inside_speed.mean()) if inside_speed.size else None
        ),
        "speed_within_centre_radius_min": (
            float(inside_speed.min()) if inside_speed.size else None
        ),
        "stall_time": float((speed[:k_end].mean(axis=1) < STALL_SPEED).sum() * trace.dt),
        "peak_speed": float(speed.max()),
    }


def run(out_dir, quick: bool = False, progress: bool = True) -> dict:
    """Run the experiment, write its figures and JSON into ``out_dir``; return the JSON dict.

    quick: the symmetric runs only, for 45 s (spiral arrives, GDS has not).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    duration = QUICK_DURATION if quick else DURATION
    runs, groups, traces, noisy = {}, {}, {}, {}
    task = None
    for key, nominal in CONTROLLERS.items():
        task = MultiRobotGoalReaching(batch=1, nominal=nominal)
        q0, qd0 = task.reference_start(noise=0.0)
        tr = rollout(
            task, q0[None], qd0[None], duration, desc=f"{NAME} {key} symmetric", progress=progress
        )
        traces[key] = tr
        groups[f"{key}/symmetric"] = group_performance(tr)
        m = run_metrics(tr, 0, task)
        m.update(centre_metrics(tr, 0, task.num_robots))
        m.update(controller=plots.LABELS[key], start="symmetric")
        runs[f"{key}/symmetric"] = m
        if quick:
            continue
        task = MultiRobotGoalReaching(batch=NOISY_STARTS, nominal=nominal)
        starts = np.stack(
            [task.reference_start(noise=NOISE, rng=seed)[0] for seed in range(NOISY_STARTS)]
        )
        tr = rollout(
            task,
            starts,
            np.zeros_like(starts),
            duration,
            desc=f"{NAME} {key} noisy",
            progress=progress,
        )
        noisy[key] = tr
        groups[f"{key}/noisy"] = group_performance(tr)
        for i in range(NOISY_STARTS):
            m = run_metrics(tr, i, task)
            m.update(centre_metrics(tr, i, task.num_robots))
            m.update(controller=plots.LABELS[key], start=f"noise {NOISE}, seed {i}")
            runs[f"{key}/noisy{i}"] = m

    p = task.params
    goals = task.ring()
    figures = []
    fig = plots.new_figure(11.0, 5.9)
    for j, (key, tag) in enumerate((("clf_spiral", "(a)"), ("gds", "(b)"))):
        ax = fig.add_subplot(1, 2, j + 1)
        tr = traces[key]
        pos = tr.q[:, 0].reshape(len(tr.t), -1, 2)
        arrival = runs[f"{key}/symmetric"]["time_to_goal"]
        when = (
            f"all at goals at {arrival:.1f} s"
            if arrival
            else f"not all at goals after {tr.t[-1]:.0f} s"
        )
        handles = plots.multi_robot_panel(
            ax, pos, goals, p.safety_distance, f"{tag} {plots.LABELS[key]}: {when}", CENTRE_RADIUS
        )
    fig.legend(handles=handles, loc="outside lower center", ncols=len(handles), fontsize=9)
    figures.append(plots.save(fig, out, f"{NAME}_trajectories.png"))

    fig = plots.new_figure(9.0, 6.5)
    ax1, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2, sharex=None)
    for key, tr in traces.items():
        T = len(tr.t)
        pos = tr.q[:, 0].reshape(T, -1, 2)
        speed = np.linalg.norm(tr.qd[:, 0].reshape(T, -1, 2), axis=-1)
        d = np.linalg.norm(pos, axis=-1)
        ax1.plot(
            tr.t,
            d.min(axis=1),
            color=plots.COLORS[key],
            lw=1.6,
            label=f"{plots.LABELS[key]}: closest robot",
        )
        ax1.plot(
            tr.t,
            d.mean(axis=1),
            color=plots.COLORS[key],
            lw=1.0,
            ls="--",
            label=f"{plots.LABELS[key]}: mean",
        )
        ax2.plot(tr.t, speed.mean(axis=1), color=plots.COLORS[key], lw=1.6, label=plots.LABELS[key])
    ax1.axhline(CENTRE_RADIUS, color="grey", ls=":", lw=1)
    ax1.set_ylabel("distance to centre")
    ax1.set_title("symmetric start: distance of the robots to the centre")
    ax2.axhline(STALL_SPEED, color="grey", ls=":", lw=1)
    ax2.set_ylabel("mean robot speed")
    ax2.set_xlabel("t (s)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    figures.append(plots.save(fig, out, f"{NAME}_centre.png"))

    fig = plots.new_figure(8.0, 4.5)
    ax = fig.add_subplot()
    series = [
        (key, f"{plots.LABELS[key]}, symmetric", tr.t, tr.lyapunov[:, 0])
        for key, tr in traces.items()
    ]
    plots.time_series(ax, series, "V")
    for key, tr in noisy.items():
        for i in range(tr.batch):
            ax.plot(
                tr.t,
                tr.lyapunov[:, i],
                color=plots.COLORS[key],
                lw=0.8,
                alpha=0.5,
                ls="--",
                label=f"{plots.LABELS[key]}, noisy starts" if i == 0 else None,
            )
    ax.legend(fontsize=8)
    ax.set_title("root Lyapunov function V(t)")
    figures.append(plots.save(fig, out, f"{NAME}_lyapunov.png"))

    result = {
        "experiment": NAME,
        "quick": quick,
        "config": {
            "duration": duration,
            "dt": p.control.dt,
            "num_robots": p.num_robots,
            "ring_radius": p.ring_radius,
            "safety_distance": p.safety_distance,
            "centre_radius": CENTRE_RADIUS,
            "stall_speed": STALL_SPEED,
            "noise": NOISE,
            "noisy_starts": 0 if quick else NOISY_STARTS,
            "controllers": {k: plots.LABELS[k] for k in CONTROLLERS},
        },
        "runs": runs,
        "performance": {"groups": groups, "total": merge_performance(list(groups.values()))},
        "figures": figures,
    }
    return write_result(out, NAME, result)
