"""Acceptance on the simulator, run after run: the profile's controllers as testbed scripts.

    python -m agents.export agents/pretrained/formation formation.npz
    python -m rmp_gym.robotarium.acceptance --runs 20 --policy formation.npz --json acceptance.json

runs each case (the formation's shuttle with the spiral, GDS and the shipped learned
leader; the 10-robot swap with the spiral and GDS) ``--runs`` times on the simulator
(``rps`` where installed, else the stand-in; ``--simulator``), each run with its own seed
of the simulator's random draws (Python's and numpy's global generators for ``rps``, the
stand-in's own ``seed``), and reports per case: the runs with any error count (the
testbed's verdict), the counts summed, the arrival times, and the steps where V at the
executed state rose past the tolerance of docs/design.md §3.5 (a goal swap starts a new
potential and is not counted).  The learned leader's case needs ``--policy``, the leader
exported to ``.npz`` (``agents.export``: the library never imports the application).
"""

from __future__ import annotations

import argparse
import json
import random
from pathlib import Path

import numpy as np

from ..sim import lyapunov_rose
from .checks import CHECKS
from .controller import FORMATION_ID, MULTI_ROBOT_ID, RobotariumController, formation_start
from .simulator import error_counts, load_simulator

#: ``(name, env id, env kwargs or "learned", most steps)`` of every case.
CASES = (
    ("formation/spiral", FORMATION_ID, {"nominal": "spiral"}, 2400),
    ("formation/gds", FORMATION_ID, {"nominal": "gds"}, 2400),
    ("formation/learned", FORMATION_ID, "learned", 2400),
    ("multi_robot/spiral", MULTI_ROBOT_ID, {"nominal": "spiral"}, 2400),
    ("multi_robot/gds", MULTI_ROBOT_ID, {"nominal": "gds"}, 1500),
)


def start_poses(controller) -> np.ndarray:
    """Start poses ``(3, N)``: the formation's ``formation_start``; on the ring, every robot
    at the antipode of its goal, facing the centre."""
    task = controller.task
    if controller.task.num_goals == 1:
        return formation_start(task)[0].T
    start = -task.goal[0]
    return controller.start_poses(start, np.arctan2(-start[:, 1], -start[:, 0]))


def run(module, controller, seed: int, legs: int, iterations: int) -> dict:
    """One run: the testbed script with ``controller`` on ``module``'s ``Robotarium``."""
    random.seed(seed)
    np.random.seed(seed)  # noqa: NPY002  (the simulator draws from the global generator)
    goals, N = controller.task.params, controller.num_robots
    shuttle = controller.task.num_goals == 1
    controller.reset()
    if shuttle:
        controller.set_goals(goals.goals[0])
    else:
        controller.set_goals(controller.task.default_goal())
    poses = start_poses(controller)
    kwargs = {"seed": seed} if module.__name__.startswith("rmp_gym") else {}
    r = module.Robotarium(
        number_of_robots=N,
        show_figure=False,
        initial_conditions=poses.copy(),
        sim_in_real_time=False,
        **kwargs,
    )
    arrivals, rises, V, swapped = [], 0, None, False
    start = None
    for k in range(iterations):
        x = r.get_poses()
        if start is None:
            start = np.asarray(x, dtype=float).copy()
        if controller.arrived(x):
            arrivals.append(round(k * controller.params.dt, 3))
            if len(arrivals) == legs or not shuttle:
                break
            controller.set_goals(goals.goals[len(arrivals) % 2])
            swapped = True
        dxu = controller(x)
        now = controller.last["lyapunov"]
        if V is not None and not swapped:
            rises += bool(lyapunov_rose(V, now))
        V, swapped = now, False
        r.set_velocities(np.arange(N), dxu)
        r.step()
    offset = np.linalg.norm(start[:2] - poses[:2], axis=0).max()
    turn = np.abs(np.arctan2(np.sin(start[2] - poses[2]), np.cos(start[2] - poses[2]))).max()
    return {
        "seed": seed,
        "errors": error_counts(r),
        "arrivals": arrivals,
        "steps": k + 1,
        "lyapunov_rises": rises,
        "start_offset": float(offset),
        "start_turn": float(turn),
    }


def summarize(name: str, runs: list, legs: int) -> dict:
    """A case's row: rejected runs, summed counts, arrivals, V rises, start-up offsets."""
    rejected = sum(any(r["errors"].values()) for r in runs)
    finished = [r["arrivals"] for r in runs if len(r["arrivals"]) >= legs]
    last = [a[-1] for a in finished]
    first = [r["arrivals"][0] for r in runs if r["arrivals"]]
    return {
        "case": name,
        "runs": len(runs),
        "rejected": rejected,
        **{c: sum(r["errors"][c] for r in runs) for c in CHECKS},
        "arrived": len(finished),
        "arrival_s_median": float(np.median(last)) if last else None,
        "arrival_s_range": [min(last), max(last)] if last else None,
        "first_arrival_s_median": float(np.median(first)) if first else None,
        "first_arrival_s_range": [min(first), max(first)] if first else None,
        "lyapunov_rises": sum(r["lyapunov_rises"] for r in runs),
        "steps": sum(r["steps"] for r in runs),
        "start_offset_max": max(r["start_offset"] for r in runs),
        "start_turn_max": max(r["start_turn"] for r in runs),
    }


def span(median, bounds) -> str:
    """``median [low, high]`` (s), or a dash."""
    return "–" if bounds is None else f"{median:.1f} [{bounds[0]:.1f}, {bounds[1]:.1f}]"


def markdown(rows: list, simulator: str) -> str:
    """The rows as a markdown table."""
    head = (
        f"| case ({simulator}) | runs | rejected | outside arena | too close | actuator | "
        "first arrival (s), median [range] | all legs done | last arrival (s), median [range] | "
        "V rises / steps | largest start-up offset (m, rad) |"
    )
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['runs']} | {r['rejected']} | {r['outside_arena']} | "
            f"{r['too_close']} | {r['actuator_limit']} | "
            f"{span(r['first_arrival_s_median'], r['first_arrival_s_range'])} | "
            f"{r['arrived']} | {span(r['arrival_s_median'], r['arrival_s_range'])} | "
            f"{r['lyapunov_rises']} / {r['steps']} | "
            f"{r['start_offset_max']:.3f}, {r['start_turn_max']:.3f} |"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=20, help="runs per case (seeds 0, 1, ...)")
    ap.add_argument("--cases", default=",".join(c[0] for c in CASES), help="comma-separated")
    ap.add_argument("--simulator", default="auto", choices=("auto", "rps", "stand-in"))
    ap.add_argument("--policy", default=None, help="an exported formation leader (.npz)")
    ap.add_argument("--legs", type=int, default=3, help="the formation's goals to reach")
    ap.add_argument("--iterations", type=int, default=None, help="most steps (default: CASES)")
    ap.add_argument("--json", default=None, help="write the runs and rows here")
    args = ap.parse_args(argv)
    wanted = args.cases.split(",")
    unknown = set(wanted) - {c[0] for c in CASES}
    if unknown:
        ap.error(f"unknown cases {sorted(unknown)}")
    if "formation/learned" in wanted and args.policy is None:
        ap.error(
            "formation/learned needs --policy, an exported leader: "
            "python -m agents.export agents/pretrained/formation formation.npz"
        )
    module = load_simulator(args.simulator)
    rows, record = [], {}
    for name, env_id, kwargs, steps in CASES:
        if name not in wanted:
            continue
        if kwargs == "learned":
            controller = RobotariumController.load(args.policy)
        else:
            controller = RobotariumController.from_config(env_id, kwargs)
        legs = args.legs if controller.task.num_goals == 1 else 1
        runs = []
        for seed in range(args.runs):
            runs.append(run(module, controller, seed, legs, args.iterations or steps))
            print(json.dumps({"case": name, **runs[-1]}), flush=True)
        rows.append(summarize(name, runs, legs))
        record[name] = runs
        print(json.dumps(rows[-1]), flush=True)
    kind = "stand-in" if module.__name__.startswith("rmp_gym") else "rps"
    if kind == "rps":
        probe = module.Robotarium.__dict__
        kind = "rps v2" if "debug" in probe else "rps v1"
    print(markdown(rows, kind))
    if args.json:
        Path(args.json).write_text(json.dumps({"simulator": kind, "rows": rows, "runs": record}))
    return rows


if __name__ == "__main__":
    main()
