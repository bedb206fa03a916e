"""The seed study behind ``docs/results.md``: PPO with projection against ``ppo-unfiltered``.

    python -m train.study --out runs/study --doc docs/results.md [--seeds 5] [--timesteps N]

For each environment it trains PPO with the projection and without it (``--no-projection``)
for every seed, evaluates each final agent on held-out starts, and writes ``docs/results.md``:
mean ± standard deviation across seeds, learning curves (success rate and V violations
against environment steps, from each run's ``evaluations.jsonl``), training throughput and
the steps and wall-clock time until the projected agent first evaluated at ≥ 0.9 success.
Finished runs are reused (a run folder with ``model.zip`` is not retrained), so an
interrupted study continues where it stopped.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rmp_gym.registry import ENVS
from train.evaluate import evaluate_controller, markdown_table
from train.ppo import load_config, train

#: environment id → its training config, for every registered env that has one
STUDY = {r.id: f"train/configs/{r.config}" for r in ENVS.values() if r.config is not None}
COMPARED = (
    "pretrained",
    "gds",
    "potential",
    "spiral",
    "sinusoidal",
    "random",
    "ppo-unfiltered",
    "qp-clf",
    "qp-clf-slack",
)
METRICS = (
    "success_rate",
    "collision_rate",
    "lyapunov_violations",
    "mean_return",
    "mean_time_to_goal",
    "min_clearance",
    "projection_rate",
)


def run_folder(out: Path, env_id: str, seed: int, projection: bool) -> Path:
    name = env_id.split("/")[1].removesuffix("-v0")
    return out / f"{name}_{'projected' if projection else 'unfiltered'}_s{seed}"


def _train_one(cfg: dict, seed: int, folder: Path, env_id: str, projection: bool) -> str:
    print(f"training {folder.name}", flush=True)
    try:
        train(
            cfg,
            seed,
            folder,
            env_id,
            projection=projection,
            progress_bar=False,
            config_path=STUDY[env_id],
        )
    except (ValueError, RuntimeError) as err:  # PPO's parameters became NaN, say
        if projection:
            raise
        keep_last_checkpoint(folder, err)
    return folder.name


def keep_last_checkpoint(folder: Path, err: Exception) -> None:
    """An unfiltered run whose training diverged: its agent is the last checkpoint, and
    ``agent.json`` says where and why it stopped."""
    import shutil

    from train.ppo import latest_checkpoint

    ckpt, norm = latest_checkpoint(folder / "checkpoints")
    record = json.loads((folder / "agent.json").read_text())
    record["diverged"] = f"{type(err).__name__}: {str(err)[:200]}"
    if ckpt is None or norm is None:  # no agent to keep
        (folder / "agent.json").write_text(json.dumps(record, indent=2))
        (folder / "DIVERGED").write_text(record["diverged"] + "\n")
        print(f"{folder.name} diverged before its first checkpoint: no agent", flush=True)
        return
    shutil.copy2(ckpt, folder / "model.zip")
    shutil.copy2(norm, folder / "vecnormalize.pkl")
    steps = int(ckpt.stem.split("_")[-2])
    record.update(timesteps=steps)
    (folder / "agent.json").write_text(json.dumps(record, indent=2))
    print(f"{folder.name} diverged after {steps} steps; keeping that checkpoint", flush=True)


def ship(out: Path, seed: int = 0) -> None:
    """Copy the study's seed-``seed`` runs into ``agents/pretrained`` (model, statistics and
    run record only): the shipped ``pretrained`` and ``ppo-unfiltered`` agents."""
    import shutil

    from agents import pretrained_path

    for env_id in STUDY:
        for projection in (True, False):
            src = run_folder(out, env_id, seed, projection)
            dst = pretrained_path(env_id, unfiltered=not projection)
            dst.mkdir(parents=True, exist_ok=True)
            for name in ("model.zip", "vecnormalize.pkl", "agent.json"):
                shutil.copy2(src / name, dst / name)
            print(f"shipped {src} -> {dst}")


def train_all(out: Path, seeds: int, timesteps: int | None, jobs: int = 1) -> None:
    """Train every (environment, projection, seed) run that has no model yet, ``jobs`` at a
    time (each run uses one core)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    todo = []
    for env_id, config in STUDY.items():
        cfg = load_config(config)
        if timesteps:
            cfg["total_timesteps"] = timesteps
        for projection in (True, False):
            for seed in range(seeds):
                folder = run_folder(out, env_id, seed, projection)
                if not ((folder / "model.zip").exists() or (folder / "DIVERGED").exists()):
                    todo.append((cfg, seed, folder, env_id, projection))
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=context) as pool:
        for name in pool.map(_train_one, *zip(*todo)) if todo else ():
            print(f"finished {name}", flush=True)


def aggregate(rows: list[dict]) -> dict:
    """Mean and standard deviation across seeds of each metric."""
    out = {}
    for key in METRICS:
        values = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
        out[key] = float(values.mean()) if len(values) else None
        out[key + "_std"] = float(values.std(ddof=1)) if len(values) > 1 else 0.0
    return out


def curves(folders: list[Path]) -> dict[str, np.ndarray]:
    """Learning curves of the runs, on the evaluation steps they share."""
    logs = [
        [json.loads(line) for line in (f / "evaluations.jsonl").read_text().splitlines()]
        for f in folders
        if (f / "evaluations.jsonl").exists()
    ]
    if not logs:
        return {}
    n = min(len(log) for log in logs)
    steps = np.array([e["timesteps"] for e in logs[0][:n]])
    success = np.array([[e["success_rate"] for e in log[:n]] for log in logs])
    viol = np.array([[e["lyapunov_violations"] for e in log[:n]] for log in logs])
    return {"steps": steps, "success": success, "violations": viol}


def plot_curves(path: Path, data: dict[str, dict]):
    """Success rate and V violations against environment steps, mean ± std over seeds."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for label, c in data.items():
        if not c:
            continue
        for ax, key in zip(axes, ("success", "violations")):
            mean, std = c[key].mean(axis=0), c[key].std(axis=0)
            ax.plot(c["steps"], mean, label=label)
            ax.fill_between(c["steps"], mean - std, mean + std, alpha=0.2)
    axes[0].set(xlabel="environment steps", ylabel="eval success rate", ylim=(-0.05, 1.05))
    axes[1].set(xlabel="environment steps", ylabel="eval steps with V rising")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def first_success(folder: Path, threshold: float = 0.9):
    """``(steps, seconds)`` of the first evaluation at ≥ ``threshold`` success, or None."""
    record = json.loads((folder / "agent.json").read_text())
    log = folder / "evaluations.jsonl"
    if not log.exists():
        return None
    for line in log.read_text().splitlines():
        e = json.loads(line)
        if e["success_rate"] >= threshold:
            frac = e["timesteps"] / max(record["timesteps"], 1)
            return e["timesteps"], frac * record.get("wall_clock_s", float("nan"))
    return None


def write_doc(out: Path, doc: Path, seeds: int, episodes: int, eval_seed: int):
    figures = doc.parent / "figures" / "results"
    figures.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Results: learned nominal controllers under RMPflow-CLF",
        "",
        "Regenerate (trains every run that is missing, then evaluates):",
        "",
        "```bash",
        f"python -m train.study --out {out} --doc {doc} --seeds {seeds}",
        "```",
        "",
        f"Each final agent is evaluated on {episodes} held-out episodes (seed "
        f"{eval_seed}); the tables give the mean ± standard deviation across {seeds} "
        "training seeds of each agent's per-run metric. `lyapunov_violations` counts "
        "steps where V rose by more than 1e-9·max(1, |V|); `projection_rate` is the "
        "fraction of steps where the projection changed the nominal (0 without it). "
        "The first evaluation comes after 20 000 steps: every projected run already "
        "succeeds there, because the base nominal under the projection reaches the goal "
        "by itself; what training buys is time to goal. Without the projection the "
        "nominal has no damping at all (the CLF is what dissipates energy), and in the "
        "multi-robot task near-contact flings make the unfiltered runs diverge.",
        "",
    ]
    for env_id in STUDY:
        name = env_id.split("/")[1]
        rows, data, speed, notes = [], {}, [], []
        for projection in (True, False):
            folders = [run_folder(out, env_id, s, projection) for s in range(seeds)]
            lost = [f.name for f in folders if (f / "DIVERGED").exists()]
            folders = [f for f in folders if (f / "model.zip").exists()]
            if not folders:
                continue
            label = "ppo (projected)" if projection else "ppo-unfiltered"
            if lost:
                notes.append(
                    f"{label}: {len(lost)} of {seeds} runs diverged (NaN parameters) "
                    f"before their first checkpoint and have no agent: "
                    f"{', '.join(lost)}; the row is over the other seeds."
                )
            per_seed = [evaluate_controller(str(f), env_id, episodes, eval_seed) for f in folders]
            row = {"controller": label, "projection": projection, **aggregate(per_seed)}
            rows.append(row)
            data[label] = curves(folders)
            for f in folders:
                rec = json.loads((f / "agent.json").read_text())
                steps = (
                    rec["timesteps"]
                    if "diverged" not in rec
                    else f"{rec['timesteps']} (diverged: the last checkpoint)"
                )
                speed.append(
                    (
                        label,
                        f.name,
                        steps,
                        rec.get("wall_clock_s"),
                        rec.get("steps_per_s"),
                        first_success(f) if projection else None,
                    )
                )
        if not rows:
            continue
        plot_curves(figures / f"{name}_curves.png", data)
        baselines = [evaluate_controller(c, env_id, episodes, eval_seed) for c in COMPARED]
        lines += [
            f"## {name}",
            "",
            "Across training seeds:",
            "",
            markdown_table(rows),
            *notes,
            "",
            "The shipped agents (seed 0) beside the paper's controllers and the "
            "baselines, on the same episodes:",
            "",
            markdown_table(baselines),
            "",
            f"![learning curves](figures/results/{name}_curves.png)",
            "",
            "| run | steps | wall-clock (s) | env-steps/s incl. learning "
            "| first eval ≥ 0.9 success (steps, s) |",
            "|---|---|---|---|---|",
        ]
        for _, run, steps, wall, sps, first in speed:
            first_txt = "–" if first is None else f"{first[0]}, {first[1]:.0f}"
            wall, sps = ("–" if x is None else x for x in (wall, sps))
            lines.append(f"| {run} | {steps} | {wall} | {sps} | {first_txt} |")
        lines.append("")
    doc.write_text("\n".join(lines) + "\n")
    print(f"wrote {doc}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/study")
    ap.add_argument("--doc", default="docs/results.md")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument(
        "--timesteps", type=int, default=None, help="override every config's total_timesteps"
    )
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--eval-seed", type=int, default=777_000)
    ap.add_argument("--jobs", type=int, default=2, help="training runs in parallel")
    ap.add_argument("--no-train", action="store_true", help="only evaluate finished runs")
    ap.add_argument(
        "--ship",
        action="store_true",
        help="copy the seed-0 runs into agents/pretrained before evaluating",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not args.no_train:
        train_all(out, args.seeds, args.timesteps, args.jobs)
    if args.ship:
        ship(out)
    write_doc(out, Path(args.doc), args.seeds, args.episodes, args.eval_seed)


if __name__ == "__main__":
    main()
