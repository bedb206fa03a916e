"""Calibration of ``rmp_gym/MultiRobotCrowd-v0``: how often each hand-designed nominal succeeds,
and why the failures fail.

    python -m rmp_gym.experiments.calibrate_crowd --episodes 300 --out docs/figures/crowd

Every controller (zero action over the ``potential``, ``spiral``, ``sinusoidal`` and ``gds``
nominals: the paper's controllers; ``random``: uniform actions over the potential nominal)
meets the same seeded episodes, run as one batched simulation per controller, up to the
preset's time limit.  Each episode is labelled with its start layout (antipodal, symmetric,
permutation; recovered from its start and goals) and, if it failed, with a failure class:

- ``deadlock``: at the limit every robot is at rest (speed below ``REST_SPEED``) and V fell
  by less than ``FLAT_V`` (relative) over the last ``WINDOW`` seconds.  At rest every nominal
  equals ``−∇Φ`` and the action's gate is closed, so V, which can never rise, is stuck at a
  critical point of the root potential: the episode would never succeed.  Its ``cause`` is
  ``obstacle`` if a robot that is not at its goal touches an obstacle (clearance below
  ``CONTACT``), else ``robots``.
- ``moving``: still moving at the limit (slow untangling, or still settling on the goals).

Success rates come with Wilson 95 % intervals.  Writes ``crowd_calibration.json`` and
``crowd_deadlock.png`` (the final state of one deadlocked GDS episode of the symmetric layout)
into ``--out`` and prints a markdown table (``--md`` writes it to a file).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..stats import wilson_interval
from ..tasks.multi_robot import LAYOUTS

ENV_ID = "rmp_gym/MultiRobotCrowd-v0"
CONTROLLERS = ("potential", "spiral", "sinusoidal", "gds", "random")
REST_SPEED = 0.02  # task units/s
FLAT_V = 1e-4  # relative fall of V over the window
WINDOW = 10.0  # seconds
CONTACT = 0.6  # task units of clearance (a robot at rest against a pillar keeps about 0.4)


def policy_for(name: str, seed: int):
    """``(nominal, policy)``: a zero-action policy over a nominal, or random actions."""
    if name == "random":
        rng = np.random.default_rng(seed)
        return "potential", lambda obs, shape: rng.uniform(-1, 1, shape).astype(np.float32)
    return name, lambda obs, shape: np.zeros(shape, np.float32)


def run_episodes(env, policy, seed: int) -> dict:
    """One episode in each instance of a native vector env's core, up to its time limit.

    Instances that succeed stop counting (the batch is stepped until all succeed or the
    limit).  Returns per-episode arrays:
    ``success``, ``time_to_goal`` (s, NaN if failed), ``v_rises`` (steps where V rose past
    the certificate's tolerance), ``collisions``, ``start``, ``goal``, ``q``, ``qd`` (the final
    or success state) and ``v_drop`` (relative fall of V over the last ``WINDOW`` s).
    """
    from ..sim import LYAPUNOV_TOL

    core = env.unwrapped.core
    B, T, dt = core.batch, core.max_episode_steps, core.dt
    core.reset(np.random.default_rng(seed), np.arange(B), None)
    start, goal = core.q.copy(), core.task.goal.copy()
    shape = (B, *core.action_space.shape)
    live = np.ones(B, dtype=bool)
    out = {
        "success": np.zeros(B, bool),
        "time_to_goal": np.full(B, np.nan),
        "v_rises": np.zeros(B, int),
        "collisions": np.zeros(B, int),
    }
    values = np.empty((T + 1, B))
    values[0] = core.V
    q, qd = core.q.copy(), core.qd.copy()
    steps = 0
    while steps < T and live.any():
        v_before = core.V.copy()
        action = policy(core.observe(), shape)
        _, _, _, info = core.step(core.check_action(action, B))
        steps += 1
        values[steps] = core.V
        tol = LYAPUNOV_TOL * np.maximum(1.0, np.abs(v_before))
        out["v_rises"][live] += (info["lyapunov"] - v_before > tol)[live]
        out["collisions"][live] += info["collision"][live]
        q[live], qd[live] = core.q[live], core.qd[live]
        hit = live & info["is_success"]
        out["time_to_goal"][hit] = core.t[hit]
        out["success"] |= hit
        live &= ~hit
    past = values[max(0, steps - int(round(WINDOW / dt)))]
    out["v_drop"] = (past - values[steps]) / np.maximum(1.0, np.abs(past))
    out.update(start=start, goal=goal, q=q, qd=qd)
    return out


def layout_of(task, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """The layout of each episode from its starts ``(n, 2N)`` and goals ``(n, N, 2)``:
    indices into ``LAYOUTS``."""
    n = start.shape[0]
    s = task.positions(start)
    antipodal = np.all(np.abs(goal + s) < 1e-12, axis=(1, 2))
    noise = task.params.layout.symmetric_noise
    symmetric = antipodal & np.all(np.abs(s + task.ring()) <= 10 * noise + 1e-12, axis=(1, 2))
    kind = np.full(n, LAYOUTS.index("permutation"))
    kind[antipodal] = LAYOUTS.index("antipodal")
    kind[symmetric] = LAYOUTS.index("symmetric")
    return kind


def classify(task, run: dict) -> np.ndarray:
    """Failure class of each episode: ``""`` (success), ``"deadlock/obstacle"``,
    ``"deadlock/robots"`` or ``"moving"``."""
    p = task.params
    pos, vel = task.positions(run["q"]), task.positions(run["qd"])
    speed = np.linalg.norm(vel, axis=2).max(axis=1)
    at_rest = (speed < REST_SPEED) & (run["v_drop"] < FLAT_V)
    away = np.linalg.norm(pos - run["goal"], axis=2) > p.success_radius  # (n, N)
    touching = np.zeros_like(away)
    if p.obstacles:
        d = np.linalg.norm(pos[:, :, None] - p.obstacle_centers, axis=-1) - p.obstacle_distances
        touching = (d < CONTACT).any(axis=2)
    labels = np.where(run["success"], "", "moving").astype(object)
    stuck = ~run["success"] & at_rest
    labels[stuck] = "deadlock/robots"
    labels[stuck & (away & touching).any(axis=1)] = "deadlock/obstacle"
    return labels


def summarize(task, run: dict) -> dict:
    """Success with Wilson intervals, overall and per layout, and the failure classes."""
    kinds, labels = layout_of(task, run["start"], run["goal"]), classify(task, run)

    def rate(mask):
        n, k = int(mask.sum()), int(run["success"][mask].sum())
        low, high = wilson_interval(k, n) if n else (0.0, 1.0)
        ttg = run["time_to_goal"][mask & run["success"]]
        return {
            "episodes": n,
            "success": k / n if n else None,
            "ci95": [low, high],
            "mean_time_to_goal": float(ttg.mean()) if len(ttg) else None,
        }

    everything = np.ones(len(kinds), bool)
    row = rate(everything)
    row["layouts"] = {name: rate(kinds == i) for i, name in enumerate(LAYOUTS)}
    row["failures"] = {
        name: {c: int(((labels == c) & (kinds == i)).sum()) for c in failure_classes()}
        for i, name in enumerate(LAYOUTS)
    }
    row["v_rises"] = int(run["v_rises"].sum())
    row["collisions"] = int(run["collisions"].sum())
    return row


def failure_classes() -> tuple[str, ...]:
    return ("deadlock/obstacle", "deadlock/robots", "moving")


def calibrate(episodes: int, seed: int, controllers=CONTROLLERS, env_kwargs=None) -> dict:
    """Run every controller on the same ``episodes`` seeded episodes; ``{name: row}`` plus
    the runs (for figures)."""
    import gymnasium as gym

    import rmp_gym  # noqa: F401  (registers the environments)

    rows, runs = {}, {}
    for name in controllers:
        nominal, policy = policy_for(name, seed)
        env = gym.make_vec(
            ENV_ID,
            num_envs=episodes,
            vectorization_mode="vector_entry_point",
            nominal=nominal,
            **(env_kwargs or {}),
        )
        run = run_episodes(env, policy, seed)
        rows[name] = summarize(env.unwrapped.task, run)
        runs[name] = (env, run)
        print(f"{name:>10}: {format_row(rows[name])}", flush=True)
    return {"rows": rows, "runs": runs}


def format_row(row: dict) -> str:
    low, high = row["ci95"]
    return f"success {row['success']:.3f} [{low:.3f}, {high:.3f}] of {row['episodes']}"


def markdown(rows: dict) -> str:
    """The calibration table: success (Wilson 95 %) overall and per layout, failures."""
    head = ["controller", "success [95 % CI]", "time to goal (s)"]
    head += [f"{name}" for name in LAYOUTS] + ["failures (deadlock obstacle / robots / moving)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, row in rows.items():
        low, high = row["ci95"]
        cells = [name, f"{row['success']:.3f} [{low:.3f}, {high:.3f}]"]
        ttg = row["mean_time_to_goal"]
        cells.append("–" if ttg is None else f"{ttg:.1f}")
        for layout in LAYOUTS:
            r = row["layouts"][layout]
            cells.append("–" if r["success"] is None else f"{r['success']:.2f} (n={r['episodes']})")
        fails = [sum(row["failures"][lay][c] for lay in LAYOUTS) for c in failure_classes()]
        cells.append(" / ".join(map(str, fails)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def deadlock_figure(env, run: dict, out: Path, controller: str) -> str | None:
    """Trajectory-free snapshot of the first deadlocked symmetric episode: robots, goals,
    obstacles; returns the file name (``None`` if no such episode)."""
    from . import plots

    task = env.unwrapped.task
    kinds, labels = layout_of(task, run["start"], run["goal"]), classify(task, run)
    hits = np.flatnonzero(
        (kinds == LAYOUTS.index("symmetric")) & (labels != "") & (labels != "moving")
    )
    if not len(hits):
        return None
    i = int(hits[0])
    p = task.params
    fig = plots.new_figure(5.5, 5.5)
    ax = fig.add_subplot()
    start, pos, goal = task.positions(run["start"])[i], task.positions(run["q"])[i], run["goal"][i]
    colors = plots._robot_colors(task.num_robots)
    from matplotlib.patches import Circle

    for center, radius in zip(p.obstacle_centers, np.asarray(p.obstacles).reshape(-1, 3)[:, 2]):
        ax.add_patch(Circle(center, radius, color="0.35"))
    for r in range(task.num_robots):
        ax.plot(*start[r], "o", mfc="none", color=colors[r], ms=6)
        ax.plot(*goal[r], "x", color=colors[r], ms=8, mew=2)
        ax.add_patch(Circle(pos[r], 0.5 * p.safety_distance, color=colors[r], alpha=0.85))
        ax.plot([start[r, 0], pos[r, 0]], [start[r, 1], pos[r, 1]], ":", color=colors[r], lw=0.8)
    a = p.ring_radius + 1.5
    ax.set(xlim=(-a, a), ylim=(-a, a), aspect="equal")
    speed = np.linalg.norm(task.positions(run["qd"])[i], axis=1).max()
    ax.set_title(
        f"{controller}, symmetric swap: {labels[i]} at t = {env.unwrapped.core.t[i]:.0f} s\n"
        f"(o start, x goal; max speed {speed:.1e}, V fell {run['v_drop'][i]:.1e} in the "
        f"last {WINDOW:.0f} s)",
        fontsize=9,
    )
    return plots.save(fig, out, "crowd_deadlock.png")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--out", default="docs/figures/crowd")
    ap.add_argument("--md", default=None, help="write the markdown table to this file")
    ap.add_argument("--env-kwargs", default="{}", help="JSON keyword arguments for the env")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    result = calibrate(args.episodes, args.seed, names, json.loads(args.env_kwargs))
    rows = result["rows"]
    if "gds" in result["runs"]:
        deadlock_figure(*result["runs"]["gds"], out, "gds")
    record = {"env": ENV_ID, "episodes": args.episodes, "seed": args.seed, "rows": rows}
    (out / "crowd_calibration.json").write_text(json.dumps(record, indent=2))
    table = markdown(rows)
    if args.md:
        Path(args.md).write_text(table)
    print(table)


if __name__ == "__main__":
    main()
