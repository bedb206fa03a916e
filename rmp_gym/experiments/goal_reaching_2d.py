"""2D goal reaching (paper Fig. 2): RMPflow-CLF with the potential, spiral and sinusoidal
nominals against RMPflow-GDS, from the reference start and the reference's other starts.

Each controller runs all starts in one batch for 40 s at the default control period.
Writes ``goal_reaching_2d_start{k}.png`` (one trajectory figure per start),
``goal_reaching_2d_lyapunov.png`` (V(t) of every run) and ``goal_reaching_2d.json``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..tasks import GoalReaching2D
from . import plots
from .metrics import group_performance, merge_performance, rollout, run_metrics, write_result

NAME = "goal_reaching_2d"
# (start, start velocity): the reference start first, then the reference's other starts.
STARTS = (
    ((2.5, -3.2), (-1.0, 1.0)),
    ((-2.0, -2.0), (2.3, 0.0)),
    ((2.0, -1.0), (1.0, 0.0)),
    ((-10.0, 0.0), (-1.0, 0.0)),
)
# controller key → the task's nominal (None: the GDS goal attractor itself, RMPflow-GDS)
CONTROLLERS = {
    "clf_potential": "potential",
    "clf_spiral": "spiral",
    "clf_sinusoidal": "sinusoidal",
    "gds": None,
}
DURATION = 40.0


def run(out_dir, quick: bool = False, progress: bool = True) -> dict:
    """Run the experiment, write its figures and JSON into ``out_dir``; return the JSON dict.

    quick: 30 s instead of 40 s (every run still reaches its goal).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    duration = 30.0 if quick else DURATION
    q0 = np.array([s for s, _ in STARTS])
    qd0 = np.array([v for _, v in STARTS])
    runs, groups, traces = {}, {}, {}
    task = None
    for key, nominal in CONTROLLERS.items():
        task = GoalReaching2D(batch=len(STARTS), nominal=nominal)
        tr = rollout(task, q0, qd0, duration, desc=f"{NAME} {key}", progress=progress)
        traces[key] = tr
        groups[key] = group_performance(tr)
        for i in range(len(STARTS)):
            m = run_metrics(tr, i, task)
            m.update(controller=plots.LABELS[key], start=q0[i], start_velocity=qd0[i])
            runs[f"{key}/start{i}"] = m

    p = task.params
    figures = []
    for i, (start, vel) in enumerate(STARTS):
        fig = plots.new_figure(6.0, 5.0)
        ax = fig.add_subplot()
        paths = {key: tr.q[:, i] for key, tr in traces.items()}
        plots.trajectory_2d(
            ax,
            paths,
            p.obstacle_center,
            p.obstacle_radius,
            p.goal,
            start,
            title=f"2D goal reaching from {tuple(start)}, velocity {tuple(vel)}",
        )
        figures.append(plots.save(fig, out, f"{NAME}_start{i}.png"))

    fig = plots.new_figure(10.0, 7.0)
    for i, (start, _) in enumerate(STARTS):
        ax = fig.add_subplot(2, 2, i + 1)
        series = [(key, plots.LABELS[key], tr.t, tr.lyapunov[:, i]) for key, tr in traces.items()]
        plots.time_series(ax, series, "V")
        ax.set_title(f"start {tuple(start)}", fontsize=10)
    figures.append(plots.save(fig, out, f"{NAME}_lyapunov.png"))

    result = {
        "experiment": NAME,
        "quick": quick,
        "config": {
            "duration": duration,
            "dt": p.control.dt,
            "starts": STARTS,
            "goal": p.goal,
            "controllers": {k: plots.LABELS[k] for k in CONTROLLERS},
        },
        "runs": runs,
        "performance": {"groups": groups, "total": merge_performance(list(groups.values()))},
        "figures": figures,
    }
    return write_result(out, NAME, result)
