"""The study behind ``docs/results.md``: every env × controller × seed, as Ray tasks.

    python -m train.study --out runs/study --doc docs/results.md [--seeds 5]
        [--envs GoalReaching2D,...] [--variants projected,residual,...] [--timesteps N]
        [--address ray://host:10001] [--num-cpus 1] [--ceiling-budget 192]

Jobs: for every registered env with a training config, one PPO training per variant
(``train.ppo.VARIANTS``) and seed; then one evaluation per trained run, per hand-designed
controller and per baseline, each on the same held-out episodes.  Each job is a Ray task
(one CPU) on the local machine (default) or on an existing cluster (``--address``).  A job
returns its files or its result row to the driver, which writes them under ``--out``: the
results do not depend on where a job ran (every job is seeded, one torch thread), and a job
whose files exist is not run again, so an interrupted study resumes.  Progress is printed as
jobs finish.  ``--ship`` copies the seed-0 runs into ``agents/pretrained`` (a variant whose
seed 0 has no model: its lowest seed that has one).  Last, for the two hard presets, the
certified ceiling (``benchmarks.ceiling``, ``--ceiling-budget`` searched rollouts per failed
episode; 0 skips it) on the same episodes, which the report sets beside the controllers.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from rmp_gym.qp import QP_SOLVERS
from rmp_gym.qp_clf import QP_CONTROLLERS
from rmp_gym.registry import ENVS

CONFIGS = Path(__file__).parent / "configs"
#: hand-designed controllers and QP baselines evaluated beside the trained variants (and the
#: CBF filter over every residual run)
COMPARED = (
    "gds",
    "potential",
    "spiral",
    "sinusoidal",
    "random",
    "qp-clf",
    "qp-clf-slack",
)
#: files of a run folder that a training job returns (checkpoints stay on the worker)
RUN_FILES = (
    "model.zip",
    "vecnormalize.pkl",
    "agent.json",
    "evaluations.jsonl",
    "training_safety.jsonl",
    "DIVERGED",
)


@dataclass(frozen=True)
class Job:
    """One unit of work: ``kind`` ``"train"`` (variant, seed) or ``"eval"`` (controller: a
    name of ``train.evaluate.CONTROLLERS`` or a run folder name under ``out``; ``filtered``:
    through the CBF filter)."""

    kind: str
    env_id: str
    name: str
    seed: int
    filtered: bool = False
    solver: str = "daqp"

    @property
    def label(self) -> str:
        name = f"cbf-filter@{self.name}" if self.filtered else self.name
        solver = "" if self.solver == "daqp" else f"_{self.solver}"
        return f"{ENVS[self.env_id].name}_{name}{solver}_s{self.seed}"


def compared(env_id: str) -> tuple[str, ...]:
    """The hand-designed controllers and baselines evaluated on ``env_id``: ``COMPARED``, and
    the path-steering heuristic where it has settings (``agents.PATH_STEER``)."""
    from agents import PATH_STEER

    return COMPARED + (("path-steer",) if env_id in PATH_STEER else ())


def run_name(env_id: str, variant: str, seed: int) -> str:
    """The run folder name of a trained variant."""
    return f"{ENVS[env_id].name}_{variant}_s{seed}"


def study_envs(names: list[str] | None) -> list[str]:
    """The env ids of the study: every registered env with a training config, or those
    named (by id or short name)."""
    ids = [i for i, r in ENVS.items() if r.config is not None]
    if not names:
        return ids
    chosen = [i for i in ids if i in names or ENVS[i].name in names]
    unknown = set(names) - {i for i in chosen} - {ENVS[i].name for i in chosen}
    if unknown:
        raise ValueError(f"no trainable env named {sorted(unknown)}; choose from {ids}")
    return chosen


# -- jobs ---------------------------------------------------------------------------------
def train_job(job: Job, timesteps: int | None) -> dict[str, bytes]:
    """Train one run in a scratch folder; returns its files (name → bytes)."""
    from train.ppo import load_config, train

    record = ENVS[job.env_id]
    cfg = load_config(CONFIGS / record.config)
    if timesteps:
        cfg["total_timesteps"] = int(timesteps)
    config_path = f"train/configs/{record.config}"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / run_name(job.env_id, job.name, job.seed)
        try:
            if "num_teams" in cfg:  # one parameter-shared policy per robot (train.marl)
                from train.marl import train as train_shared

                train_shared(cfg, job.seed, folder, config_path, variant=job.name)
            else:
                train(
                    cfg,
                    job.seed,
                    folder,
                    job.env_id,
                    variant=job.name,
                    progress_bar=False,
                    config_path=config_path,
                )
        except (ValueError, RuntimeError) as err:  # PPO's parameters became NaN, say
            if job.name == "projected":
                raise
            keep_last_checkpoint(folder, err)
        return {f: (folder / f).read_bytes() for f in RUN_FILES if (folder / f).exists()}


def eval_job(job: Job, out: Path, episodes: int, eval_seed: int) -> dict:
    """Evaluate one controller (or trained run) on the held-out episodes: its result row."""
    from train.evaluate import evaluate_controller

    target = str(out / job.name) if (out / job.name).is_dir() else job.name
    row = evaluate_controller(
        target, job.env_id, episodes, eval_seed, solver=job.solver, filtered=job.filtered
    )
    name = f"cbf-filter@{job.name}" if job.filtered else job.name
    return {**row, "controller": name, "label": job.label, "seed": job.seed, "solver": job.solver}


def keep_last_checkpoint(folder: Path, err: Exception) -> None:
    """An unprojected run whose training diverged: its agent is the last checkpoint, and
    ``agent.json`` says where and why it stopped (``DIVERGED`` marks a run with none)."""
    from train.ppo import latest_checkpoint

    ckpt, norm = latest_checkpoint(folder / "checkpoints")
    record = json.loads((folder / "agent.json").read_text())
    record["diverged"] = f"{type(err).__name__}: {str(err)[:200]}"
    if ckpt is None or norm is None:
        (folder / "agent.json").write_text(json.dumps(record, indent=2))
        (folder / "DIVERGED").write_text(record["diverged"] + "\n")
        return
    shutil.copy2(ckpt, folder / "model.zip")
    shutil.copy2(norm, folder / "vecnormalize.pkl")
    record.update(timesteps=int(ckpt.stem.split("_")[-2]))
    (folder / "agent.json").write_text(json.dumps(record, indent=2))


def run_job(job: Job, out: str, timesteps: int | None, episodes: int | None, eval_seed: int):
    """Run one job (on whichever machine Ray chose); returns ``(job, result)``.
    ``episodes``: held-out episodes per evaluation (``None``: the env record's)."""
    import numpy as np
    import torch

    torch.set_num_threads(1)
    np.seterr(all="ignore")  # uncertified runs may overflow; their divergence is reported
    if job.kind == "train":
        return job, train_job(job, timesteps)
    episodes = ENVS[job.env_id].eval_episodes if episodes is None else episodes
    return job, eval_job(job, Path(out), episodes, eval_seed)


# -- the driver ---------------------------------------------------------------------------
def store(job: Job, result, out: Path) -> None:
    """Write a finished job's result under ``out``."""
    if job.kind == "train":
        folder = out / run_name(job.env_id, job.name, job.seed)
        folder.mkdir(parents=True, exist_ok=True)
        for name, data in result.items():
            (folder / name).write_bytes(data)
        record = json.loads((folder / "agent.json").read_text())
        if record.get("command"):  # the command names the run folder, not the job's scratch one
            record["command"] = re.sub(r"--out \S+", f"--out {folder}", record["command"])
            (folder / "agent.json").write_text(json.dumps(record, indent=2))
    else:
        path = eval_path(out, job)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=2))


def eval_path(out: Path, job: Job) -> Path:
    return out / "eval" / f"{job.label}.json"


def done(job: Job, out: Path) -> bool:
    """Whether a job's result is already under ``out`` (it is then not run again)."""
    if job.kind == "train":
        folder = out / run_name(job.env_id, job.name, job.seed)
        return (folder / "model.zip").exists() or (folder / "DIVERGED").exists()
    return eval_path(out, job).exists()


def plan(envs: list[str], variants: list[str], seeds: int) -> tuple[list[Job], list[Job]]:
    """The training jobs and the evaluation jobs of the study."""
    trains = [Job("train", e, v, s) for e in envs for v in variants for s in range(seeds)]
    evals = [Job("eval", j.env_id, run_name(j.env_id, j.name, j.seed), j.seed) for j in trains]
    evals += [
        Job("eval", j.env_id, run_name(j.env_id, j.name, j.seed), j.seed, filtered=True)
        for j in trains
        if j.name == "residual"
    ]
    evals += [Job("eval", e, c, 0) for e in envs for c in compared(e)]
    # the QP baselines with the other backends, on the first env (docs/results.md compares)
    evals += [Job("eval", envs[0], c, 0, solver=b) for c in QP_CONTROLLERS for b in QP_SOLVERS[1:]]
    return trains, evals


def evaluable(evals: list[Job], out: Path) -> list[Job]:
    """The evaluation jobs less those of runs that diverged before their first checkpoint
    (``DIVERGED``, no model: the report lists them as such)."""
    return [j for j in evals if not (out / j.name / "DIVERGED").exists()]


def run_all(
    jobs: list[Job], out: Path, address: str | None, num_cpus: int | None = None, **options
) -> None:
    """Run the jobs that are not done as Ray tasks; store each result as it arrives.
    ``num_cpus`` caps a local Ray instance (jobs at a time); a cluster has its own."""
    import ray

    todo = [j for j in jobs if not done(j, out)]
    if len(todo) < len(jobs):
        print(f"{len(jobs) - len(todo)} of {len(jobs)} jobs already done", flush=True)
    if not todo:
        return
    if not ray.is_initialized():
        cpus = None if address else num_cpus
        ray.init(address=address, num_cpus=cpus, include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(run_job)
    pending = [remote.remote(j, str(out.resolve()), **options) for j in todo]
    start = time.time()
    for k in range(1, len(todo) + 1):
        ready, pending = ray.wait(pending, num_returns=1)
        job, result = ray.get(ready[0])
        store(job, result, out)
        print(f"[{k}/{len(todo)}] {job.kind} {job.label} ({time.time() - start:.0f} s)", flush=True)


def ship(out: Path, envs: list[str], variants: list[str], seeds: int) -> None:
    """Copy each variant's lowest-seed run with a model (seed 0 unless that run diverged
    before its first checkpoint) into ``agents/pretrained`` (model, statistics, record)."""
    from agents import pretrained_path

    for env_id in envs:
        for variant in variants:
            runs = [out / run_name(env_id, variant, s) for s in range(seeds)]
            src = next((r for r in runs if (r / "model.zip").exists()), None)
            if src is None:
                print(f"not shipped (no seed has a model): {env_id} {variant}")
                continue
            dst = pretrained_path(env_id, variant)
            dst.mkdir(parents=True, exist_ok=True)
            for name in ("model.zip", "vecnormalize.pkl", "agent.json"):
                shutil.copy2(src / name, dst / name)
            print(f"shipped {src} -> {dst}")


def run_ceilings(out: Path, envs: list[str], episodes: int | None, seed: int, budget: int):
    """The certified ceiling (``benchmarks.ceiling``) of each env among ``envs`` that has one,
    on the evaluation's episodes, into ``out/ceiling/<name>.json`` (kept if it exists)."""
    from benchmarks import ceiling

    for env_id in (e for e in envs if e in ceiling.ENVS):
        path = out / "ceiling" / f"{ENVS[env_id].name}.json"
        if path.exists():
            continue
        n = episodes or ENVS[env_id].eval_episodes
        start = time.time()
        result = ceiling.ceiling(env_id, n, seed, budget, batch=32)
        result["seconds"]["total_s"] = time.time() - start
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1))
        print(f"ceiling {env_id}: {time.time() - start:.0f} s", flush=True)


def main(argv=None):
    from train.ppo import VARIANTS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="runs/study")
    ap.add_argument("--doc", default="docs/results.md", help="results document ('' for none)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--envs", default="", help="comma-separated ids or short names (default all)")
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated variants")
    ap.add_argument("--timesteps", type=int, default=None, help="override total_timesteps")
    ap.add_argument(
        "--episodes", type=int, default=None, help="per evaluation (default: the env record's)"
    )
    ap.add_argument("--eval-seed", type=int, default=777_000)
    ap.add_argument("--address", default=None, help="Ray cluster address (default: local)")
    ap.add_argument(
        "--ship", action="store_true", help="ship the seed-0 runs (else the lowest with a model)"
    )
    ap.add_argument("--num-cpus", type=int, default=None, help="local Ray: jobs at a time")
    ap.add_argument(
        "--ceiling-budget",
        type=int,
        default=192,
        help="the certified ceiling's rollouts per failed episode (benchmarks.ceiling; 0: none)",
    )
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    envs = study_envs([n for n in args.envs.split(",") if n])
    variants = [v for v in args.variants.split(",") if v]
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        ap.error(f"unknown variants {sorted(unknown)}; choose from {sorted(VARIANTS)}")
    trains, evals = plan(envs, variants, args.seeds)
    options = dict(timesteps=args.timesteps, episodes=args.episodes, eval_seed=args.eval_seed)
    run_all(trains, out, args.address, args.num_cpus, **options)
    if args.ship:
        ship(out, envs, variants, args.seeds)
    run_all(evaluable(evals, out), out, args.address, args.num_cpus, **options)
    if args.ceiling_budget:
        run_ceilings(out, envs, args.episodes, args.eval_seed, args.ceiling_budget)
    if args.doc:
        from train.report import write_results

        write_results(out, Path(args.doc), envs, variants, args)


if __name__ == "__main__":
    main()
