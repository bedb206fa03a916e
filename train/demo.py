"""The main job: what RMPflow-CLF buys, in a few minutes on two CPU cores.

    python -m train.demo --out demo_out        (or the console script ``rmp-gym-demo``)
    python -m train.demo --out demo_out --full (the paper's experiments, 20 episodes)

1. compiles the numba kernels up front (the first run only; later runs load them from
   numba's cache), saying so, so that what follows is timed honestly;
2. evaluates the shipped PPO agents against the paper's controllers and an unsafe
   baseline on the same seeded starts (``QUICK``: ``QUICK_EPISODES`` episodes each; with
   ``--full`` every controller of the registry's ``demo`` lists, the QP-CLF controllers and
   all the unsafe baselines included, 20 episodes each),
   printing each controller's line as it finishes with the elapsed time, and the table;
3. writes an animated GIF of a learned agent, with its certificate V(t) on screen;
4. with ``--full`` first, reproduces the paper's three experiments (quick versions).
Everything goes into the output folder, which it names at the end.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from rmp_gym.registry import ENVS

#: episodes per controller of the default (quick) demo, and of ``--full``
QUICK_EPISODES, FULL_EPISODES = 5, 20
#: the quick demo's controllers per env (``--full``: every one of the registry's ``demo``):
#: the shipped agent, RMPflow-GDS or the heuristic, a paper nominal, and in 2D random actions
#: and the unsafe residual baseline (its V rises are the point); the slow ones (the QP
#: layers, the diverging ablations) are left to ``--full``
QUICK = {
    "rmp_gym/GoalReaching2D-v0": ("pretrained", "gds", "potential", "random", "ppo-residual"),
    "rmp_gym/MultiRobotGoalReaching-v0": ("pretrained", "gds", "spiral"),
    "rmp_gym/MultiRobotCrowd-v0": ("pretrained", "path-steer", "spiral"),
    "rmp_gym/FormationPreservation-v0": ("pretrained", "gds", "spiral"),
    "rmp_gym/ClutteredGoalReaching2D-v0": ("pretrained", "path-steer", "potential"),
}


def compile_kernels() -> float:
    """Make every env and step it once, so that numba compiles (or loads from its cache)
    every kernel before anything is timed; returns the seconds it took."""
    import gymnasium as gym

    start = time.time()
    for env_id in ENVS:
        env = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point")
        env.reset(seed=0)
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        env.close()
    return time.time() - start


def evaluate_all(out: Path, episodes: int, seed: int, full: bool = True) -> list[dict]:
    """The safety table for every environment (``full``: every controller of the registry's
    ``demo``, else ``QUICK``'s); writes ``results.json`` and ``results.md``, printing each
    controller's line (with the elapsed time) as it finishes."""
    from train.evaluate import evaluate_controller, markdown_table

    chosen = {env_id: r.demo if full else QUICK.get(env_id, r.demo) for env_id, r in ENVS.items()}
    runs = [(env_id, name) for env_id, names in chosen.items() for name in names]
    rows, md, start = [], [], time.time()
    for env_id, names in chosen.items():
        env_rows = []
        for name in names:
            done = runs.index((env_id, name)) + 1
            try:
                row = evaluate_controller(name, env_id, episodes, seed)
            except FileNotFoundError as err:
                print(f"  skipping {name} on {env_id}: {err}")
                continue
            env_rows.append(row)
            print(
                f"  [{done:>2}/{len(runs)} {time.time() - start:4.0f} s]"
                f" {env_id.split('/')[1]:>26} {name:>15}: success {row['success_rate']:.2f}"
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
    ap.add_argument(
        "--episodes",
        type=int,
        default=None,
        help=f"episodes per controller (default {QUICK_EPISODES}; {FULL_EPISODES} with --full)",
    )
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument(
        "--full", action="store_true", help="also the paper's experiments; 20 episodes each"
    )
    ap.add_argument("--skip-experiments", action="store_true", help="with --full: not them")
    args = ap.parse_args(argv)
    episodes = args.episodes or (FULL_EPISODES if args.full else QUICK_EPISODES)
    if episodes < 1:
        ap.error("--episodes must be at least 1")
    experiments = args.full and not args.skip_experiments
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.time()
    steps = 4 if experiments else 3
    print(f"1/{steps} compiling the kernels (the first run only; later runs load them) ...")
    import rmp_gym  # noqa: F401
    from train.evaluate import one_torch_thread

    one_torch_thread()
    print(f"    done in {compile_kernels():.0f} s", flush=True)
    step = 2
    if experiments:
        from rmp_gym.experiments import run_all

        print(f"{step}/{steps} the paper's experiments (quick versions)", flush=True)
        run_all(out / "experiments", quick=True)
        step += 1
    print(
        f"{step}/{steps} shipped agents against the paper's controllers and the unsafe "
        f"baselines, {episodes} episodes each",
        flush=True,
    )
    np.set_printoptions(precision=3)
    evaluate_all(out, episodes, args.seed, full=args.full)
    print(f"{step + 1}/{steps} an animated GIF of the learned 2D agent", flush=True)
    record_gif(out / "learned_agent.gif", every=4 if args.full else 8)
    print((out / "results.md").read_text())
    print(f"done in {time.time() - start:.0f} s; everything is in {out.resolve()}")


if __name__ == "__main__":
    main()
