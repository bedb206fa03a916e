"""Recipe 4 (docs/extending.md): another learning algorithm, SAC, on the native vector env.

Any SB3 algorithm takes the adapter ``SB3VecEnv``; the projection keeps every step certified
whatever the algorithm explores, so ``info`` can be checked during training too.

    python docs/examples/train_sac.py
"""

from __future__ import annotations

import gymnasium as gym

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.wrappers.sb3 import SB3VecEnv


def train_sac(timesteps: int = 2_000, num_envs: int = 4, seed: int = 0):
    """A short SAC run on GoalReaching2D; returns the model and its vector env."""
    from stable_baselines3 import SAC

    venv = SB3VecEnv(
        gym.make_vec(
            "rmp_gym/GoalReaching2D-v0", num_envs=num_envs, vectorization_mode="vector_entry_point"
        ),
        seed=seed,
    )
    model = SAC("MlpPolicy", venv, learning_starts=200, batch_size=64, device="cpu", seed=seed)
    return model.learn(timesteps), venv


if __name__ == "__main__":
    train_sac(20_000)
