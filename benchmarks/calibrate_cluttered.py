"""Calibration of ``rmp_gym/ClutteredGoalReaching2D-v0``: how often each hand-designed nominal
succeeds, and why the others fail.

    python -m benchmarks.calibrate_cluttered --episodes 300 --seed 2000 \\
        --out docs/figures/cluttered --doc docs/cluttered.md

Every controller (``CONTROLLERS``: zero action over the ``potential``, ``spiral``,
``sinusoidal`` and ``gds`` nominals; uniform random actions over ``potential``; the
``path-steer`` heuristic; and the steering probes, a constant steer across the velocity over
``potential``) meets the same ``episodes`` seeded
episodes (one per instance of a vector env reset with ``seed``), run to success or to the time
limit.  Success rates come with Wilson 95 % intervals.  Every failure is classified from the
last ``WINDOW`` seconds of its episode:

- ``trap``: at rest away from the goal (speed below ``REST`` m/s at the end) and ``V`` flat
  (it fell by less than ``FLAT``·max(1, V) over the window): the robot sits at a critical
  point of the root potential, where the speed-gated action has no authority either;
- ``settling``: within ``NEAR`` m of the goal, still converging;
- ``moving``: anything else (still travelling at the time limit).

The trap's neighbourhood is counted too: obstacles and walls within ``NEAR`` m of the robot.
Writes ``calibration.json`` and ``traps.png`` (trapped trajectories) into ``--out`` and the
generated section of ``--doc``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.evaluation import step_info
from rmp_gym.sim import lyapunov_rose
from rmp_gym.stats import wilson_interval

ENV_ID = "rmp_gym/ClutteredGoalReaching2D-v0"
#: the paper's nominals, each with zero action
NOMINALS = ("potential", "spiral", "sinusoidal", "gds")
#: the steering probes: ``steer-left-0.3`` is the action ``0.3 · R(+90°) v̂`` over potential
PROBES = tuple(f"steer-{side}-{m}" for m in ("0.3", "1.0") for side in ("left", "right"))
CONTROLLERS = NOMINALS + ("random", "path-steer") + PROBES
WINDOW, REST, FLAT, NEAR = 10.0, 0.01, 1e-4, 0.5
BEGIN, END = "<!-- calibration: generated -->", "<!-- calibration: end -->"


def steer_action(velocity: np.ndarray, magnitude: float) -> np.ndarray:
    """``magnitude · R(90°) v̂`` per instance, ``(B, 2)`` from velocities ``(B, 2)`` (m/s):
    a constant steer to the left of the velocity (to the right for a negative magnitude),
    zero at rest."""
    speed = np.linalg.norm(velocity, axis=1, keepdims=True)
    unit = np.divide(velocity, speed, out=np.zeros_like(velocity), where=speed > 0)
    return magnitude * np.stack([-unit[:, 1], unit[:, 0]], axis=1)


def controller(name: str):
    """``(env keywords, policy)`` of a controller of ``CONTROLLERS``; ``policy(velocity, rng)``
    gives the actions ``(B, 2)``."""
    from agents import PATH_STEER

    if name in NOMINALS:
        return {"nominal": name}, lambda v, rng: np.zeros_like(v)
    if name == "random":
        return {"nominal": "potential"}, lambda v, rng: rng.uniform(-1, 1, v.shape)
    if name == "path-steer":
        return dict(PATH_STEER[ENV_ID]), lambda v, rng: np.zeros_like(v)
    if name in PROBES:
        _, side, m = name.split("-")
        sign = 1.0 if side == "left" else -1.0
        return {"nominal": "potential"}, lambda v, rng: steer_action(v, sign * float(m))
    raise ValueError(f"unknown controller {name!r}; choose from {CONTROLLERS}")


def run_controller(name: str, episodes: int, seed: int, env_kwargs: dict) -> dict:
    """One seeded episode per instance; per-episode arrays and the recorded paths."""
    kwargs, policy = controller(name)
    env = gym.make_vec(
        ENV_ID,
        num_envs=episodes,
        vectorization_mode="vector_entry_point",
        **{**kwargs, **env_kwargs},
    )
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    task = env.unwrapped.task
    layout, goal = task.obstacles.copy(), task.goal[:, 0].copy()
    path, values, speed = [info["position"].copy()], [info["lyapunov"].copy()], []
    live = np.ones(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    end = np.zeros(episodes, dtype=int)
    collisions = rises = 0
    velocity = np.asarray(info["velocity"], dtype=float)
    while live.any():
        action = policy(velocity, rng)
        _, _, term, trunc, info = env.step(action.astype(np.float32))
        done = term | trunc
        s = step_info(info, done)
        v_prev = values[-1]
        rose = lyapunov_rose(v_prev, s["lyapunov"])
        rises += int(np.sum(rose & live))
        collisions += int(np.sum(s["collision"] & live))
        keep = np.where(live[:, None], s["position"], path[-1])
        path.append(keep)
        values.append(np.where(live, s["lyapunov"], v_prev))
        speed.append(np.where(live, np.linalg.norm(s["velocity"], axis=1), 0.0))
        velocity = np.asarray(info["velocity"], dtype=float)
        success |= live & s["is_success"]
        end[live & done] = len(path) - 1
        live &= ~done
    env.close()
    dt = env.unwrapped.core.dt
    return dict(
        name=name,
        dt=dt,
        layout=layout,
        goal=goal,
        path=np.stack(path, axis=1),  # (episodes, steps + 1, 2)
        values=np.stack(values, axis=1),
        speed=np.stack(speed, axis=1),
        success=success,
        end=end,
        collisions=collisions,
        lyapunov_rises=rises,
        arena=task.params.arena,
    )


def classify(run: dict) -> np.ndarray:
    """``"success"``, ``"trap"``, ``"settling"`` or ``"moving"`` per episode."""
    n, window = len(run["success"]), int(round(WINDOW / run["dt"]))
    label = np.full(n, "success", dtype=object)
    for i in np.flatnonzero(~run["success"]):
        e = run["end"][i]
        v = run["values"][i, max(e - window, 0) : e + 1]
        flat = v[0] - v[-1] <= FLAT * max(1.0, abs(v[-1]))
        rest = run["speed"][i, e - 1] < REST
        dist = np.linalg.norm(run["path"][i, e] - run["goal"][i])
        label[i] = "trap" if rest and flat else ("settling" if dist < NEAR else "moving")
    return label


def neighbourhood(run: dict, i: int) -> tuple[int, int]:
    """Obstacles and walls within ``NEAR`` of episode ``i``'s final position."""
    p, lay = run["path"][i, run["end"][i]], run["layout"][i]
    obstacles = int(np.sum(np.linalg.norm(lay[:, :2] - p, axis=1) - lay[:, 2] < NEAR))
    walls = int(np.sum(run["arena"] - np.abs(p) < NEAR))
    return obstacles, walls


def gap_width(run: dict, i: int) -> float:
    """Sum of the two smallest obstacle surface distances at episode ``i``'s final position:
    the width of the gap the robot rests in (m)."""
    p, lay = run["path"][i, run["end"][i]], run["layout"][i]
    surface = np.sort(np.linalg.norm(lay[:, :2] - p, axis=1) - lay[:, 2])
    return float(surface[:2].sum())


def summarize(run: dict) -> dict:
    label = classify(run)
    n, k = len(label), int(run["success"].sum())
    lo, hi = wilson_interval(k, n)
    traps = np.flatnonzero(label == "trap")
    near = [neighbourhood(run, i) for i in traps]
    gaps = [gap_width(run, i) for i, (o, w) in zip(traps, near) if o >= 2 and w == 0]
    times = run["end"][run["success"]] * run["dt"]
    return dict(
        controller=run["name"],
        episodes=n,
        success_rate=k / n,
        success_ci95=(lo, hi),
        traps=int(len(traps)),
        settling=int(np.sum(label == "settling")),
        moving=int(np.sum(label == "moving")),
        trap_between_obstacles=int(sum(o >= 2 and w == 0 for o, w in near)),
        trap_at_wall=int(sum(w >= 1 for o, w in near)),
        trap_other=int(sum(o < 2 and w == 0 for o, w in near)),
        trap_gap_quartiles=np.percentile(gaps, [25, 50, 75]).tolist() if gaps else None,
        trap_max_final_speed=float(
            max((run["speed"][i, run["end"][i] - 1] for i in traps), default=0)
        ),
        median_time_to_goal=float(np.median(times)) if len(times) else None,
        collisions=run["collisions"],
        lyapunov_rises=run["lyapunov_rises"],
    )


def trap_figure(run: dict, out: Path, count: int = 4) -> str:
    """Trapped trajectories of ``run`` and their V over time."""
    from matplotlib.patches import Circle, Rectangle

    from rmp_gym.experiments.plots import GOAL, OBSTACLE, new_figure, save

    label = classify(run)
    traps = np.flatnonzero(label == "trap")[:count]
    fig = new_figure(3.0 * max(len(traps), 1), 5.6)
    axes = fig.subplots(2, max(len(traps), 1), squeeze=False, height_ratios=(3, 1.3))
    a = run["arena"]
    for col, i in enumerate(traps):
        ax, strip = axes[0, col], axes[1, col]
        for x, y, r in run["layout"][i]:
            ax.add_patch(Circle((x, y), r, color=OBSTACLE))
        ax.add_patch(Rectangle((-a, -a), 2 * a, 2 * a, fill=False, lw=1.5, color="0.3"))
        e = run["end"][i]
        p = run["path"][i, : e + 1]
        ax.plot(p[:, 0], p[:, 1], lw=1.2, color="tab:blue")
        ax.plot(*p[0], "o", color="tab:blue", ms=4)
        ax.plot(*p[-1], "s", color="k", ms=4)
        ax.plot(*run["goal"][i], "*", color=GOAL, ms=11)
        ax.set_xlim(-a - 0.3, a + 0.3)
        ax.set_ylim(-a - 0.3, a + 0.3)
        ax.set_aspect("equal")
        ax.set_title(f"episode {i}", fontsize=8)
        ax.tick_params(labelsize=6)
        t = np.arange(e + 1) * run["dt"]
        strip.plot(t, run["values"][i, : e + 1], color="tab:blue", lw=1.0)
        strip.set_xlabel("t (s)", fontsize=7)
        strip.set_ylabel("V", fontsize=7)
        strip.tick_params(labelsize=6)
    fig.suptitle(f"{run['name']}: trapped episodes (o start, ■ rest, ★ goal)", fontsize=9)
    return save(fig, out, "traps.png")


def markdown(
    rows: list[dict],
    command: str,
    figure: str,
    params: dict,
    common_failures: int,
    any_failures: int,
    probe_oracle: float | None,
) -> str:
    lines = [
        BEGIN,
        "",
        f"`{command}`",
        "",
        f"Parameters: {params}.",
        "",
        "| controller | success | 95 % interval | traps | between obstacles | at a wall | "
        "other | settling | moving | median time to goal (s) | collisions | V rises |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["success_ci95"]
        t = r["median_time_to_goal"]
        lines.append(
            f"| {r['controller']} | {r['success_rate']:.3f} | [{lo:.3f}, {hi:.3f}] | "
            f"{r['traps']} | {r['trap_between_obstacles']} | {r['trap_at_wall']} | "
            f"{r['trap_other']} | {r['settling']} | {r['moving']} | "
            f"{'–' if t is None else f'{t:.1f}'} | {r['collisions']} | {r['lyapunov_rises']} |"
        )
    gaps = rows[0]["trap_gap_quartiles"]
    if gaps:
        lines += [
            "",
            f"Traps between obstacles ({rows[0]['controller']}): width of the gap the robot "
            f"rests in (sum of the two nearest surface distances), quartiles "
            f"{gaps[0]:.2f} / {gaps[1]:.2f} / {gaps[2]:.2f} m.",
        ]
    lines += [
        "",
        f"Episodes that every paper nominal fails: {common_failures}; that at least one "
        f"fails: {any_failures} (of {rows[0]['episodes']}).",
        "",
    ]
    if probe_oracle is not None:
        lines += [
            "The zero action over potential and the four steering probes, the best of them "
            f"chosen per episode (an oracle): success {probe_oracle:.3f}.",
            "",
        ]
    lines += [
        f"![trapped episodes](figures/cluttered/{figure})",
        "",
        END,
    ]
    return "\n".join(lines)


def write_doc(doc: Path, section: str) -> None:
    """Replace the generated section of ``doc`` (or append it)."""
    text = doc.read_text() if doc.exists() else ""
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + section + rest.split(END, 1)[1]
    else:
        text = text + ("\n" if text else "") + section + "\n"
    doc.write_text(text)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--out", default=None, help="folder for calibration.json and traps.png")
    ap.add_argument("--doc", default=None, help="markdown file whose generated section to write")
    args = ap.parse_args(argv)
    rows, runs = [], {}
    for name in args.controllers.split(","):
        runs[name] = run_controller(name, args.episodes, args.seed, {})
        rows.append(summarize(runs[name]))
        r = rows[-1]
        print(
            f"{name:>11}: success {r['success_rate']:.3f} {np.round(r['success_ci95'], 3)} "
            f"traps {r['traps']} settling {r['settling']} moving {r['moving']} "
            f"collisions {r['collisions']} V rises {r['lyapunov_rises']}",
            flush=True,
        )
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        best = max(
            (r for r in rows if r["controller"] in NOMINALS), key=lambda r: r["success_rate"]
        )
        figure = trap_figure(runs[best["controller"]], out)
        params = gym.make(ENV_ID).unwrapped.core.params
        described = {
            "num_obstacles": params.num_obstacles,
            "radius_range": params.radius_range,
            "arena": params.arena,
            "obstacle_gap": params.obstacle_gap,
            "time_limit_s": gym.spec(ENV_ID).max_episode_steps * params.control.dt,
        }
        (out / "calibration.json").write_text(
            json.dumps({"params": described, "results": rows}, indent=2, default=float)
        )
        if args.doc:
            command = (
                f"python -m benchmarks.calibrate_cluttered --episodes {args.episodes} "
                f"--seed {args.seed} --out {args.out} --doc {args.doc}"
            )
            failed = np.array([~runs[c]["success"] for c in NOMINALS if c in runs])
            probed = [c for c in ("potential",) + PROBES if c in runs]
            oracle = None
            if len(probed) == 1 + len(PROBES):
                oracle = float(np.array([runs[c]["success"] for c in probed]).any(axis=0).mean())
            section = markdown(
                rows,
                command,
                figure,
                described,
                int(failed.all(axis=0).sum()),
                int(failed.any(axis=0).sum()),
                oracle,
            )
            write_doc(Path(args.doc), section)
    return rows


if __name__ == "__main__":
    main()
