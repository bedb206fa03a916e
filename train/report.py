"""``docs/results.md`` from a finished study folder (``python -m train.study`` writes it).

Per environment: the trained variants with per-episode 95 % intervals on the evaluation
episodes, their seeds' runs pooled (``pooled_episodes``), and, in separate labelled columns,
the IQM over training seeds with a stratified bootstrap interval (``rmp_gym.stats``); the
hand-designed controllers and QP baselines on the same episodes (Wilson intervals for rates,
bootstrap for means); paired tests of each variant's seed-0 run against the controller it is
built on and the best paper nominal (``paired_section``); safety during training
(totals over every training step of every seed, and curves), the QP backends side by side,
training throughput, and a summary that states only what the numbers show.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rmp_gym.registry import ENVS
from rmp_gym.stats import bootstrap_mean_interval, iqm_interval, wilson_interval
from train.evaluate import markdown_table, paired_table, paired_test
from train.study import CONFIGS, QP_CONTROLLERS, QP_SOLVERS, Job, compared, eval_path, run_name

#: per-run metrics aggregated across seeds, with their table headings
SEED_METRICS = {
    "success_rate": "success",
    "collision_rate": "collisions",
    "mean_cost": "EpCost",
    "lyapunov_violations": "V rises",
    "mean_return": "EpRet",
    "mean_time_to_goal": "time to goal (s)",
}
#: the row metrics' per-episode values (``row["per_episode"]``) and whether each is a rate
EPISODE_VALUES = {
    "success_rate": ("success", True),
    "collision_rate": ("collision", True),
    "mean_cost": ("cost", False),
    "lyapunov_violations": ("lyapunov_violations", False),
    "mean_return": ("return", False),
    "mean_time_to_goal": ("time_to_goal", False),
}
#: the metrics whose IQM over training seeds gets its own column
IQM_COLUMNS = ("success_rate", "mean_time_to_goal")
#: the paper's hand-designed nominals, among which the best is paired with every variant
PAPER_NOMINALS = ("gds", "potential", "spiral", "sinusoidal")
LABELS = {
    "projected": "ppo (projected, RMPflow-CLF)",
    "residual": "ppo-residual (gds base, unprojected)",
    "lagrangian": "ppo-lagrangian (gds base, unprojected)",
    "unfiltered": "ppo-unfiltered (no damping, unprojected; ablation)",
    "cbf": "cbf-filter (ppo-residual through a CBF-QP)",
}


def load_rows(out: Path, jobs: list[Job]) -> list[dict]:
    return [json.loads(eval_path(out, j).read_text()) for j in jobs if eval_path(out, j).exists()]


def across_seeds(rows: list[dict]) -> dict:
    """IQM and stratified bootstrap interval over seeds of each metric (``None`` if absent)."""
    out = {"seeds": len(rows)}
    for key in SEED_METRICS:
        values = np.array([r[key] for r in rows if r.get(key) is not None], dtype=float)
        if len(values) == 0:
            out[key] = None
            continue
        out[key], out[key + "_ci"] = iqm_interval([values])
    return out


def pooled_episodes(rows: list[dict]) -> dict:
    """Each metric of the seeds' runs on their shared evaluation episodes, with its
    per-episode 95 % interval.

    Every run plays the same ``n`` episodes, so the unit of the interval is the episode, not
    the run: episode ``i``'s value is its mean over the runs (time to goal: over the runs that
    solved it).  Rates: the pooled rate with a Wilson interval for ``n`` episodes; means:
    the mean of the per-episode values with a bootstrap interval over the episodes.  ``V
    rises`` is per episode here.  Rows without per-episode outcomes give the pooled rates
    with their Wilson interval and no means; rows on different episodes raise ``ValueError``.
    """
    episodes = [r.get("per_episode") for r in rows]
    known = [e["start"] for e in episodes if e is not None]
    if any(start != known[0] for start in known):
        raise ValueError("the runs did not play the same evaluation episodes")
    n = rows[0]["episodes"]
    out = {"seeds": len(rows)}
    for key, (name, is_rate) in EPISODE_VALUES.items():
        out[key] = out[key + "_ci"] = None
        if is_rate:
            rate = float(np.mean([r[key] for r in rows]))
            out[key], out[key + "_ci"] = rate, list(wilson_interval(round(rate * n, 9), n))
        elif all(e is not None for e in episodes):
            values = np.array([[np.nan if v is None else v for v in e[name]] for e in episodes])
            solved = np.isfinite(values).any(axis=0)
            if solved.any():
                per_episode = np.nanmean(values[:, solved], axis=0)
                out[key] = float(per_episode.mean())
                out[key + "_ci"] = list(bootstrap_mean_interval(per_episode))
    return out


def seed_table(summaries: dict[str, dict]) -> list[str]:
    """One row per variant: each metric with its per-episode interval (``pooled_episodes``),
    then the IQM over training seeds of ``IQM_COLUMNS``, labelled."""
    iqm_heads = [f"{SEED_METRICS[k]}: IQM over seeds" for k in IQM_COLUMNS]
    head = "| controller | seeds | " + " | ".join([*SEED_METRICS.values(), *iqm_heads]) + " |"
    lines = [head, "|" + "---|" * (len(SEED_METRICS) + len(IQM_COLUMNS) + 2)]

    def cell(agg, key):
        value, ci = agg.get(key), agg.get(key + "_ci")
        return "–" if value is None else f"{value:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"

    for label, agg in summaries.items():
        cells = [cell(agg["episodes"], k) for k in SEED_METRICS]
        cells += [cell(agg["seeds"], k) for k in IQM_COLUMNS]
        lines.append(f"| {label} | {agg['seeds']['seeds']} | " + " | ".join(cells) + " |")
    return lines


def summarize_runs(rows: list[dict]) -> dict:
    """The runs' per-episode summary (``episodes``) and their IQM over seeds (``seeds``)."""
    return {"episodes": pooled_episodes(rows), "seeds": across_seeds(rows)}


def built_on(env_id: str, variant: str) -> str | None:
    """The controller a trained variant is built on: the nominal of its env keywords
    (``train.ppo.variant_kwargs``), or for the projected one the path-steering heuristic
    where the env has one."""
    from agents import PATH_STEER
    from train.ppo import load_config, variant_kwargs

    if variant == "projected" and env_id in PATH_STEER:
        return "path-steer"
    config = load_config(CONFIGS / ENVS[env_id].config)
    return variant_kwargs(config, variant).get("nominal", "potential")


def best_nominal(baselines: list[dict]) -> dict | None:
    """The paper nominal with the highest success rate (ties: the shorter mean time to goal)
    among the baselines' rows, ``None`` without one."""
    rows = [r for r in baselines if r["controller"] in PAPER_NOMINALS]
    if not rows:
        return None

    def key(r):
        time = r.get("mean_time_to_goal")
        return (-r["success_rate"], np.inf if time is None else time)

    return min(rows, key=key)


def paired_section(env_id: str, runs: dict[str, dict], baselines: list[dict]) -> list[str]:
    """Paired tests (``train.evaluate.paired_test``) of each variant's seed-0 run (``runs``:
    variant → its result row) against the controller it is built on and the best paper
    nominal, on the same episodes; rows without per-episode outcomes are left out."""
    by_name = {r["controller"]: r for r in baselines}
    best = best_nominal(baselines)
    comparisons = []
    for variant, row in runs.items():
        targets = [built_on(env_id, variant)] + ([best["controller"]] if best else [])
        for target in dict.fromkeys(t for t in targets if t in by_name):
            if "per_episode" not in row or "per_episode" not in by_name[target]:
                continue
            test = paired_test(row, by_name[target])
            comparisons.append({"a": f"{variant} (seed 0)", "b": target, **test})
    if not comparisons:
        return []
    return [
        "Paired on the same episodes: each variant's seed-0 run against the controller it is "
        "built on and the best paper nominal (McNemar's exact test of success on the episodes "
        "one of the two solves; Wilcoxon's signed-rank test of time to goal on the episodes "
        "both solve, with the mean difference and its paired bootstrap interval):",
        "",
        paired_table(comparisons),
    ]


def training_safety(folders: list[Path]) -> dict:
    """Totals over every training step of the runs: steps, collisions, V rises, cost."""
    totals = {"steps": 0, "collisions": 0, "v_rises": 0, "cost": 0.0, "runs": 0}
    for folder in folders:
        log = folder / "training_safety.jsonl"
        if not log.exists() or not log.read_text().strip():
            continue
        last = json.loads(log.read_text().splitlines()[-1])
        totals["runs"] += 1
        for key in ("steps", "collisions", "v_rises", "cost"):
            totals[key] += last[key]
    return totals


def plot_training(path: Path, runs: dict[str, list[Path]]) -> None:
    """Cumulative collisions and cost during training against steps, one line per run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2))
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for k, (label, folders) in enumerate(runs.items()):
        for i, folder in enumerate(folders):
            log = folder / "training_safety.jsonl"
            if not log.exists():
                continue
            entries = [json.loads(line) for line in log.read_text().splitlines()]
            steps = [e["timesteps"] for e in entries]
            for ax, key in zip(axes, ("collisions", "cost")):
                ax.plot(
                    steps,
                    [e[key] for e in entries],
                    color=f"C{k}",
                    lw=1,
                    label=label if i == 0 else None,
                )
    axes[0].set(xlabel="training steps", ylabel="cumulative collisions")
    axes[1].set(xlabel="training steps", ylabel="cumulative EpCost terms")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def summary_lines(summaries: dict[str, dict], safety: dict[str, dict], baselines: list[dict]):
    """Sentences that restate the numbers above them, nothing more."""
    lines = []
    for variant, totals in safety.items():
        if totals["runs"]:
            lines.append(
                f"- {LABELS.get(variant, variant)}: {totals['collisions']} collisions and "
                f"{totals['v_rises']} V rises in {totals['steps']:,} training steps "
                f"({totals['runs']} runs)."
            )
    scored = [
        (k, v["episodes"]["success_rate"])
        for k, v in summaries.items()
        if v["episodes"].get("success_rate") is not None
    ]
    scored += [(r["controller"], r["success_rate"]) for r in baselines]
    if scored:
        best = max(scored, key=lambda kv: kv[1])
        lines.append(f"- Highest success rate: {best[0]} ({best[1]:.3g}).")
    return lines


def run_evals(env_id: str, trained: list[tuple[int, Path]], filtered=False) -> list[Job]:
    """The evaluation jobs of trained runs ``(seed, folder)``, as ``plan`` names them."""
    return [Job("eval", env_id, f.name, s, filtered=filtered) for s, f in trained]


def env_section(
    out: Path, figures: Path, env_id: str, variants: list[str], seeds: int, episodes: int
):
    """The lines of one environment's section (``episodes``: held-out, per controller)."""
    name = ENVS[env_id].name
    summaries, safety, runs, speed, first_runs = {}, {}, {}, [], {}
    for variant in variants:
        trained = [(s, out / run_name(env_id, variant, s)) for s in range(seeds)]
        trained = [(s, f) for s, f in trained if (f / "agent.json").exists()]
        folders = [f for _, f in trained]
        rows = load_rows(out, run_evals(env_id, trained))
        if rows:
            summaries[LABELS.get(variant, variant)] = summarize_runs(rows)
        first = load_rows(out, run_evals(env_id, [t for t in trained if t[0] == 0]))
        if first:
            first_runs[variant] = first[0]
        if variant == "residual":
            cbf = load_rows(out, run_evals(env_id, trained, filtered=True))
            if cbf:
                summaries[LABELS["cbf"]] = summarize_runs(cbf)
        safety[variant], runs[LABELS.get(variant, variant)] = training_safety(folders), folders
        for f in folders:
            rec = json.loads((f / "agent.json").read_text())
            speed.append(
                (
                    f.name,
                    rec.get("timesteps"),
                    rec.get("wall_clock_s"),
                    rec.get("steps_per_s"),
                    rec.get("diverged"),
                    rec.get("kind"),
                )
            )
    baselines = load_rows(out, [Job("eval", env_id, c, 0) for c in compared(env_id)])
    plot_training(figures / f"{name}_training_safety.png", runs)
    lines = [
        f"## {name}",
        "",
        f"Trained variants, {seeds} training seeds, on the {episodes} evaluation episodes: "
        "each value with its 95 % interval over those episodes, the seeds' runs pooled "
        "(Wilson for rates; bootstrap over the episodes of each episode's mean over the runs; "
        "V rises per episode); the last columns, labelled, give the IQM over training seeds "
        "with its stratified bootstrap interval, which measures the spread of training, not "
        "of the episodes:",
        "",
    ]
    lines += seed_table(summaries) + [
        "",
        "Hand-designed controllers and QP baselines on the "
        f"same {episodes} episodes (one run each; 95 % intervals over "
        "episodes):",
        "",
        markdown_table(baselines),
    ]
    lines += paired_section(env_id, first_runs, baselines)
    lines += ceiling_section(out, env_id, first_runs, baselines)
    lines += [
        "Safety during training (every step of every seed):",
        "",
        "| variant | runs | steps | collisions | V rises | EpCost terms |",
        "|---|---|---|---|---|---|",
    ]
    for variant, t in safety.items():
        if not t["runs"]:
            continue
        lines.append(
            f"| {variant} | {t['runs']} | {t['steps']} | {t['collisions']} | "
            f"{t['v_rises']} | {t['cost']:.0f} |"
        )
    lines += [
        "",
        f"![safety during training](figures/results/{name}_training_safety.png)",
        "",
        "| run | steps | wall-clock (s) | env-steps/s incl. learning | note |",
        "|---|---|---|---|---|",
    ]
    for run, steps, wall, sps, diverged, kind in speed:
        lines.append(f"| {run} | {steps} | {wall} | {sps} | {run_note(diverged, kind)} |")
    lines += ["", wall_clock_line(speed, variants, env_id)]
    lines += ["", "What this shows:", "", *summary_lines(summaries, safety, baselines), ""]
    return lines


def ceiling_section(out: Path, env_id: str, runs: dict[str, dict], baselines: list[dict]):
    """The certified ceiling of ``env_id`` (``benchmarks.ceiling``, written by the study's
    ceiling step) beside each variant's seed-0 run and the baselines; nothing without it."""
    from benchmarks.ceiling import headroom_table, table

    path = out / "ceiling" / f"{ENVS[env_id].name}.json"
    if not path.exists():
        return []
    result = json.loads(path.read_text())
    rows = [dict(r, controller=f"{v} (seed 0)") for v, r in runs.items()] + baselines
    budget = result["budget"]["rollouts_per_failed_episode"]
    return [
        "",
        f"The certified ceiling on the first {result['first']} of these episodes "
        f"(`benchmarks.ceiling`, at most {budget} searched rollouts per episode that "
        'path-steer fails; docs/results.md, "The certified ceiling"):',
        "",
        table(result),
        headroom_table(result, rows),
    ]


def run_note(diverged: str | None, kind: str | None) -> str:
    """The note of a run's row: the first line of why it diverged, and that a train.marl
    run counts every robot's step."""
    notes = [f"diverged: {diverged.splitlines()[0]}"] if diverged else []
    if kind == "decentralized":
        notes.append("robot-steps (one per robot and env step)")
    return "; ".join(notes)


def wall_clock_line(speed: list[tuple], variants: list[str], env_id: str) -> str:
    """The training wall-clock of each variant, summed over its seeds (one core per run; a
    diverged run records none)."""
    parts = []
    for variant in variants:
        prefix = f"{ENVS[env_id].name}_{variant}_s"
        walls = [row[2] for row in speed if row[0].startswith(prefix) and row[2] is not None]
        if walls:
            runs = f"{len(walls)} run" + ("s" if len(walls) > 1 else "")
            parts.append(f"{variant} {sum(walls) / 60:.1f} min ({runs})")
    if not parts:
        return "No run recorded its training wall-clock."
    return "Training wall-clock summed over seeds (one core per run): " + ", ".join(parts) + "."


def backend_section(out: Path, env_id: str) -> list[str]:
    """The QP baselines solved by each backend on the same episodes."""
    rows = load_rows(
        out, [Job("eval", env_id, c, 0, solver=b) for c in QP_CONTROLLERS for b in QP_SOLVERS]
    )
    if not rows:
        return []
    lines = [
        f"## QP backends ({ENVS[env_id].name})",
        "",
        "| controller | solver | success | infeasible steps | V rises |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['controller']} | {r.get('solver', 'daqp')} | {r['success_rate']:.3g} "
            f"| {r['infeasible_steps']} | {r['lyapunov_violations']} |"
        )
    return lines + [""]


def generalization_section(source: Path) -> list[str]:
    """The decentralized policy at every team size: the tables of ``source`` (written by
    ``python -m train.generalization``) under one heading, its headings one level down."""
    if not source.exists():
        return []
    body = source.read_text().splitlines()[1:]  # without its title
    body = [f"#{line}" if line.startswith("## ") else line for line in body]
    return ["## One decentralized policy at every team size (docs/generalization.md)", *body, ""]


def write_results(out: Path, doc: Path, envs: list[str], variants: list[str], args) -> None:
    figures = doc.parent / "figures" / "results"
    figures.mkdir(parents=True, exist_ok=True)
    command = (
        "# not run by the docs test: it trains and evaluates every run of the study (hours)\n"
        f".venv/bin/python -m train.study --out {out} --doc {doc} --seeds {args.seeds} "
        f"--eval-seed {args.eval_seed}"
    )
    if args.episodes:
        command += f" --episodes {args.episodes}"
    if args.timesteps:
        command += f" --timesteps {args.timesteps}"
    lines = [
        "# Results: learned nominal controllers under RMPflow-CLF, against safe-RL baselines",
        "",
        "Regenerate (trains every missing run as Ray tasks, then evaluates):",
        "",
        f"```bash\n{command}\n```",
        "",
        "Within an environment every controller meets the same held-out episodes (seed "
        f"{args.eval_seed}; how many: in each section; a paired test refuses two rows whose "
        "starts differ). Every value carries its 95 % interval over those episodes (Wilson "
        "for rates, bootstrap for means); the interquartile mean over training seeds, with "
        "a stratified bootstrap interval, has its own labelled columns. Paired tests compare "
        "each learned variant with the controller it is built on and the best paper nominal "
        "on the same episodes. EpCost is the safe-RL cost per episode, the sum of the env's "
        '`info["cost"]`: 1 per step whose clearance came within the env\'s near-miss '
        "margin (contact included) plus 1 per step where V rose past 1e-9·max(1, |V|) "
        "(`rmp_gym.envs.reward.safety_cost`), which PPO-Lagrangian constrains.",
        "",
    ]
    for env_id in envs:
        episodes = args.episodes or ENVS[env_id].eval_episodes
        lines += env_section(out, figures, env_id, variants, args.seeds, episodes)
    lines += backend_section(out, envs[0])
    lines += generalization_section(doc.parent / "generalization.md")
    doc.write_text("\n".join(lines) + "\n")
    print(f"wrote {doc}")
