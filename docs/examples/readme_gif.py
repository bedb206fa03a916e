"""The README's picture: the shipped crowd agent, certified, on one episode, with V(t).

    .venv/bin/python docs/examples/readme_gif.py --out crowd.gif

Eight robots swap places around four pillars (``rmp_gym/MultiRobotCrowd-v0``) under the
shipped PPO agent, the projection on: the strip under the arena is the certificate V, which
never rises.  The frames are the env's own renderer (``render_mode="rgb_array"``), every
``--every``-th step, shrunk by ``--scale`` and written as a GIF (Pillow).
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents import is_decentralized, load_agent, load_decentralized, pretrained_path

ENV_ID = "rmp_gym/MultiRobotCrowd-v0"


def episode_frames(seed: int, every: int, max_steps: int = 1200):
    """The rendered frames ``(H, W, 3)`` of one episode and whether it reached the goals and
    whether V ever rose."""
    path = pretrained_path(ENV_ID)
    load = load_decentralized if is_decentralized(path) else load_agent
    agent = load(path, name="crowd")
    env = gym.make_vec(
        ENV_ID,
        num_envs=1,
        vectorization_mode="vector_entry_point",
        render_mode="rgb_array",
        **agent.env_kwargs,
    )
    agent.check_env(env)
    agent.bind(env)
    obs, info = env.reset(seed=seed)
    frames, v_prev, rose, success = [env.render()[0]], info["lyapunov"][0], False, False
    for step in range(max_steps):
        obs, _, term, trunc, info = env.step(agent.act(obs, env.single_action_space))
        v = info["lyapunov"][0]
        rose |= bool(v > v_prev + 1e-9 * max(1.0, abs(v_prev)))
        v_prev = v
        if step % every == 0 or term[0] or trunc[0]:
            frames.append(env.render()[0])
        if term[0] or trunc[0]:
            success = bool(info["is_success"][0])
            break
    env.close()
    return frames, success, rose


def save_gif(frames, path: str, scale: float, ms: int) -> None:
    """Frames as a looping GIF, each shrunk by ``scale`` (an adaptive palette per frame)."""
    from PIL import Image

    images = []
    for frame in frames:
        image = Image.fromarray(np.asarray(frame))
        size = (int(image.width * scale), int(image.height * scale))
        images.append(image.resize(size, Image.LANCZOS).quantize(colors=64))
    images[0].save(path, save_all=True, append_images=images[1:], duration=ms, loop=0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="crowd.gif")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--every", type=int, default=8, help="keep every n-th step")
    ap.add_argument("--scale", type=float, default=0.75, help="frame size factor")
    args = ap.parse_args(argv)
    frames, success, rose = episode_frames(args.seed, args.every)
    save_gif(frames, args.out, args.scale, ms=60)
    print(f"{len(frames)} frames; reached the goals: {success}; V rose: {rose}")


if __name__ == "__main__":
    main()
