"""The main job: what RMPflow-CLF buys, in a few minutes on two CPU cores.

    python -m train.demo --out demo_out        (or the console script ``rmp-gym-demo``)

1. reproduces the paper's three experiments (quick versions) as figures and metrics;
2. evaluates the shipped PPO agents against the paper's controllers and the unsafe
   baselines on the same seeded starts, and prints the safety table;
3. writes an animated GIF of a learned agent, with its certificate V(t) on screen.
Everything goes into the output folder, which it names at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rmp_gym.registry import ENVS


def evaluate_all(out: Path, episodes: int, seed: int) -> list[dict]:
    """The safety table for every environment; writes ``results.json`` and ``results.md``."""
    from train.evaluate import evaluate_controller, markdown_table

    rows, md = [], []
    for env_id, record in ENVS.items():
        controllers = record.demo
        env_rows = []
        for name in controllers:
            try:
                row = evaluate_controller(name, env_id, episodes, seed)
            except FileNotFoundError as err:
                print(f"  skipping {name} on {env_id}: {err}")
                continue
            env_rows.append(row)
            print(
                f"  {env_id.split('/')[1]:>26} {name:>15}: success {row['success_rate']:.2f}"
                f"  collisions {row['collision_rate']:.2f}"
                f"  V violations {row['lyapunov_violations']}",
                flush=True,
            )
        rows += env_rows
        md.append(f"## {env_id}\n\n" + markdown_table(env_rows))
    (out / "results.json").write_text(json.dumps({"results": rows}, indent=2))
    (out / "results.md").write_text(
        f"# Safety table: {episodes} episodes per controller, seed {seed}\n\n" + "\n".join(md)
    )
    return rows


def record_gif(
    path: Path,
    env_id: str = "rmp_gym/GoalReaching2D-v0",
    seed: int = 7,
    max_frames: int = 400,
    every: int = 4,
):
    """Animated GIF of the shipped agent on one episode (every ``every``-th step)."""
    import gymnasium as gym
    from PIL import Image

    from agents import load_agent, pretrained_path

    agent = load_agent(pretrained_path(env_id))
    env = gym.make(env_id, render_mode="rgb_array", **agent.env_kwargs)
    agent.check_env(env)
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    for step in range(max_frames * every):
        action = agent.act(obs[None], env.action_space)[0]
        obs, _, term, trunc, _ = env.step(action)
        if step % every == 0:
            frames.append(env.render())
        if term or trunc:
            frames.append(env.render())
            break
    env.close()
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=80, loop=0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="demo_out", help="output folder (created)")
    ap.add_argument("--episodes", type=int, default=20, help="episodes per controller")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--skip-experiments", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    import rmp_gym  # noqa: F401

    if not args.skip_experiments:
        from rmp_gym.experiments import run_all

        print("1/3 the paper's experiments (quick versions)", flush=True)
        run_all(out / "experiments", quick=True)
    print("2/3 shipped agents against the paper's controllers and the unsafe baselines", flush=True)
    np.set_printoptions(precision=3)
    evaluate_all(out, args.episodes, args.seed)
    print("3/3 an animated GIF of the learned 2D agent", flush=True)
    record_gif(out / "learned_agent.gif")
    print((out / "results.md").read_text())
    print(f"done in {time.time() - start:.0f} s; everything is in {out.resolve()}")


if __name__ == "__main__":
    main()
