"""Formation preservation (paper Fig. 4): five robots keep a regular pentagon while the
leader shuttles between the two goals, swapped each time it arrives.

The leader's goal leaf is RMPflow-CLF with the spiral nominal, or RMPflow-GDS (the goal
attractor itself).  Writes ``formation_snapshots.png`` (snapshots at several times, as in
Fig. 4: robots, pentagon edges, the leader's path so far and its goal),
``formation_error.png`` (largest edge-length error over time), ``formation_lyapunov.png``
and ``formation.json``; then the same runs under the Robotarium profile, beside the ideal
ones (``formation_robotarium``; their metrics under ``"robotarium"`` in the JSON).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..robotarium.dynamics import with_arena
from ..tasks import FormationParams, FormationPreservation
from . import formation_robotarium, plots
from .metrics import group_performance, merge_performance, rollout, run_metrics, write_result

NAME = "formation"
CONTROLLERS = {"clf_spiral": "spiral", "gds": None}
LEGS, QUICK_LEGS = 3, 1
MAX_TIME = 90.0  # each leg takes ≈ 12–17 s
ROBOT_DIAMETER = 0.11  # the Robotarium's robots (docs/theory.md §3.4), for the drawings only


class GoalShuttle:
    """``on_step`` hook: when an instance's leader arrives, give it the other goal."""

    def __init__(self, goals, batch: int, legs: int):
        self.goals = np.asarray(goals, dtype=float)
        self.index = np.zeros(batch, dtype=int)  # the goal now in force
        self.legs = np.zeros(batch, dtype=int)
        self.arrivals: list[list[float]] = [[] for _ in range(batch)]
        self.target = legs

    def __call__(self, task, k, t, q, qd, success):
        notes = []
        for i in np.flatnonzero(success & (self.legs < self.target)):
            self.legs[i] += 1
            self.arrivals[i].append(float(t))
            if self.legs[i] < self.target:
                self.index[i] = 1 - self.index[i]
                goal = self.goals[self.index[i]]
                task.set_goals(goal[None], index=[i])
                notes.append((float(t), int(i), f"goal -> {tuple(goal.tolist())}"))
        return notes

    def done(self, success, events) -> bool:
        return bool(np.all(self.legs >= self.target))


def snapshot_times(arrivals: list[float], t_end: float) -> list[float]:
    """Four snapshot times: start, half way through the first leg, first arrival, end."""
    if len(arrivals) >= 2:
        return [0.0, arrivals[0] / 2, arrivals[0], t_end]
    return [0.0, t_end / 3, 2 * t_end / 3, t_end]


def simulate(key: str, legs: int, progress: bool, robotarium: bool = False):
    """One controller's shuttle run: ``(task, trace, shuttle, metrics)``.

    robotarium: run under the Robotarium profile from its start (``formation_robotarium``).
    """
    params = with_arena(FormationParams()) if robotarium else None  # the profile's walls
    task = FormationPreservation(batch=1, params=params, nominal=CONTROLLERS[key])
    p = task.params
    task.set_goals(np.asarray(p.goals[0])[None])
    shuttle = GoalShuttle(p.goals, 1, legs)
    dynamics = formation_robotarium.placed_dynamics(task) if robotarium else None
    if robotarium:
        q0, qd0 = dynamics.points(dynamics.poses)[0], np.zeros(task.dim)
    else:
        q0, qd0 = task.reference_start()
    tr = rollout(
        task,
        q0[None],
        qd0[None],
        MAX_TIME,
        on_step=shuttle,
        stop=shuttle.done,
        desc=f"{NAME}{' robotarium' if robotarium else ''} {key}",
        progress=progress,
        dynamics=dynamics,
    )
    m = run_metrics(tr, 0, task, robots=[p.leader])
    err = task.formation_error(tr.q[:, 0])
    lead = slice(2 * p.leader, 2 * p.leader + 2)
    arrivals = shuttle.arrivals[0]
    m.update(
        controller=plots.LABELS[key],
        legs_completed=len(arrivals),
        arrival_times=arrivals,
        leg_durations=np.diff([0.0] + arrivals),
        formation_error_max=float(err.max()),
        formation_error_rms=float(np.sqrt(np.mean(err**2))),
        formation_error_final=float(err[-1]),
        leader_peak_speed=float(np.linalg.norm(tr.qd[:, 0, lead], axis=-1).max()),
    )
    if robotarium:
        m.update(formation_robotarium.profile_metrics(tr, dynamics))
    return task, tr, shuttle, m


def snapshots(traces, shuttles, task, out, name: str, poses=None) -> str:
    """Four snapshots per controller (Fig. 4), written to ``name``; ``poses``: per controller
    the unicycle poses ``(T+1, N, 3)`` of a Robotarium run."""
    p, keys = task.params, list(traces)
    # draw the arena and, should a robot stand outside it, enough around it to show the robot
    extent = (
        np.max([np.abs(tr.q[:, 0].reshape(-1, 2)).max(axis=0) for tr in traces.values()], axis=0)
        + ROBOT_DIAMETER / 2
    )
    view = tuple(np.maximum(np.asarray(p.arena), extent) + 0.05)
    fig = plots.new_figure(14.0, 2.5 * len(keys) + 0.3)
    for row, key in enumerate(keys):
        tr = traces[key]
        times = snapshot_times(shuttles[key].arrivals[0], float(tr.t[-1]))
        for col, ts in enumerate(times):
            k = int(round(ts / tr.dt))
            ax = fig.add_subplot(len(keys), len(times), row * len(times) + col + 1)
            pos = tr.q[k, 0].reshape(-1, 2)
            path = tr.q[: k + 1, 0, 2 * p.leader : 2 * p.leader + 2]
            plots.formation_snapshot(
                ax,
                pos,
                path,
                tr.goal[k, 0, 0],
                task.edges,
                p.arena,
                ROBOT_DIAMETER,
                p.leader,
                f"{plots.LABELS[key]}: t = {tr.t[k]:.1f} s",
                view,
                None if poses is None else poses[key][k],
            )
    return plots.save(fig, out, name)


def run(out_dir, quick: bool = False, progress: bool = True) -> dict:
    """Run the experiment, ideal and under the Robotarium profile, write its figures and
    JSON into ``out_dir``; return the JSON dict.

    quick: one leg instead of three.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    legs = QUICK_LEGS if quick else LEGS
    runs, groups, traces, shuttles = {}, {}, {}, {}
    task = None
    for key in CONTROLLERS:
        task, traces[key], shuttles[key], runs[key] = simulate(key, legs, progress)
        groups[key] = group_performance(traces[key])

    p = task.params
    figures = [snapshots(traces, shuttles, task, out, f"{NAME}_snapshots.png")]

    fig = plots.new_figure(8.0, 4.5)
    ax = fig.add_subplot()
    series = [
        (key, plots.LABELS[key], tr.t, 1e3 * task.formation_error(tr.q[:, 0]))
        for key, tr in traces.items()
    ]
    marks = [(t, key) for key, s in shuttles.items() for t in s.arrivals[0]]
    plots.time_series(ax, series, "largest edge-length error (mm)", log=False, marks=marks)
    ax.set_title("formation error (dotted: leader arrivals, goals swapped)")
    figures.append(plots.save(fig, out, f"{NAME}_error.png"))

    fig = plots.new_figure(8.0, 4.5)
    ax = fig.add_subplot()
    series = [(key, plots.LABELS[key], tr.t, tr.lyapunov[:, 0]) for key, tr in traces.items()]
    plots.time_series(ax, series, "V", marks=marks)
    ax.set_title("root Lyapunov function V(t) (it jumps up only where the goal is swapped)")
    figures.append(plots.save(fig, out, f"{NAME}_lyapunov.png"))

    # the same runs under the Robotarium profile, beside the ideal ones
    profile, robo_traces, robo_shuttles, poses = {}, {}, {}, {}
    for key in CONTROLLERS:
        task, robo_traces[key], robo_shuttles[key], profile[key] = simulate(
            key, legs, progress, robotarium=True
        )
        groups[f"robotarium/{key}"] = group_performance(robo_traces[key])
        poses[key] = formation_robotarium.pose_history(task, robo_traces[key])
    name = f"{formation_robotarium.NAME}_snapshots.png"
    figures.append(snapshots(robo_traces, robo_shuttles, task, out, name, poses))
    figures += formation_robotarium.figures(out, traces, robo_traces, task)

    result = {
        "experiment": NAME,
        "quick": quick,
        "config": {
            "legs": legs,
            "max_time": MAX_TIME,
            "dt": p.control.dt,
            "goals": p.goals,
            "circumradius": p.circumradius,
            "edges": p.edges,
            "edge_lengths": task.edge_lengths,
            "controllers": {k: plots.LABELS[k] for k in CONTROLLERS},
        },
        "runs": runs,
        "robotarium": {"runs": profile, "events": {k: t.events for k, t in robo_traces.items()}},
        "events": {key: tr.events for key, tr in traces.items()},
        "performance": {"groups": groups, "total": merge_performance(list(groups.values()))},
        "figures": figures,
    }
    return write_result(out, NAME, result)
