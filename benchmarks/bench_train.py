"""Training throughput including learning: env-steps per second of PPO on every shipped config.

Each config of ``train/configs`` is trained for ``--updates`` PPO updates (one update is
``num_envs × n_steps`` env-steps, robot-steps for the decentralized config, then its
``n_epochs`` of learning) by ``train.ppo`` or ``train.marl`` into a temporary folder; the
figure is the run's own ``steps_per_s`` (all steps over the wall time of ``model.learn``).

    .venv/bin/python benchmarks/bench_train.py              # table on stdout
    .venv/bin/python benchmarks/bench_train.py --updates 2
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def throughput(config: Path, updates: int) -> tuple[int, float]:
    """``(env-steps, env-steps/s)`` of ``updates`` PPO updates on ``config``."""
    from train.ppo import load_config

    cfg = load_config(config)
    decentralized = "num_teams" in cfg
    if decentralized:  # one slot per robot of every team (the preset's team size by default)
        from train.marl import make_env

        slots = make_env(cfg, 0).num_envs
    else:
        slots = int(cfg.get("num_envs", 8))
    per_update = slots * int(cfg["ppo"]["n_steps"])
    cfg["total_timesteps"] = updates * per_update
    with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
        if decentralized:
            from train.marl import train

            train(cfg, 0, out)
        else:
            from train.ppo import train

            cfg.setdefault("eval", {})["freq"] = 10**12  # no evaluation inside the timing
            cfg.setdefault("checkpoint", {})["freq"] = 10**12
            train(cfg, 0, out, progress_bar=False)
        record = json.loads((Path(out) / "agent.json").read_text())
    return record["timesteps"], record["steps_per_s"]


def run(updates: int = 1) -> list[tuple[str, str, int, float, bool]]:
    """One row per config: ``(config, env id, env-steps, env-steps/s, robot-steps)``, the
    last whether the steps are robot-steps (the decentralized config)."""
    from train.ppo import load_config

    rows = []
    for config in sorted((ROOT / "train" / "configs").glob("*.toml")):
        cfg = load_config(config)
        steps, sps = throughput(config, updates)
        rows.append((config.name, cfg["env"], steps, sps, "num_teams" in cfg))
        print(f"  {config.name}: {steps} steps, {sps:,.0f} env-steps/s", file=sys.stderr)
    return rows


def table(rows) -> str:
    lines = [
        "| config | environment | env-steps timed | env-steps/s incl. learning |",
        "|---|---|---:|---:|",
    ]
    for name, env, steps, sps, robot_steps in rows:
        unit = " (robot-steps)" if robot_steps else ""
        lines.append(f"| `{name}`{unit} | `{env}` | {steps:,} | {sps:,.0f} |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=1, help="PPO updates per config")
    args = ap.parse_args(argv)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    print(table(run(args.updates)))


if __name__ == "__main__":
    main()
