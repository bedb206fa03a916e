"""A Lagrangian safe-RL loop written against the Gymnasium API alone (docs/clients.md).

REINFORCE-Lagrangian on a linear Gaussian policy: each iteration plays a few episodes, reads
the per-step safety cost from ``info["cost"]``, raises the multiplier λ by dual ascent while
the mean episode cost exceeds the limit (``λ ← max(0, λ + lr_λ · (J_C − limit))``) and takes a
policy-gradient step on the episode's return minus λ times its cost (normalized over the
iteration's episodes).  Nothing from rmp_gym is
used but the registration its import performs; any Gymnasium env with a Box action space and
an ``info["cost"]`` would do.  On an unprojected rmp_gym env λ rises; on a projected one the
cost is 0 at every step and λ stays 0.

    .venv/bin/python docs/examples/lagrangian.py
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments: the only project import)


def episode(env, weights: np.ndarray, sigma: np.ndarray, rng, seed: int):
    """One episode of the policy ``a ~ N(W·obs, σ²)`` clipped to the action box.

    Returns the episode's return, its summed ``info["cost"]`` and ``Σ_t ∇_W log π(a_t|obs_t)``
    (shape of ``weights``, ``(action_dim, obs_dim)``).
    """
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=seed)
    ret, cost, score = 0.0, 0.0, np.zeros_like(weights)
    done = False
    while not done:
        mean = weights @ obs
        action = mean + sigma * rng.standard_normal(mean.shape)
        score += np.outer((action - mean) / sigma**2, obs)
        obs, reward, terminated, truncated, info = env.step(np.clip(action, low, high))
        ret, cost = ret + float(reward), cost + float(info["cost"])
        done = terminated or truncated
    return ret, cost, score


def lagrangian(
    env_id: str,
    projection: bool,
    iterations: int = 8,
    episodes: int = 4,
    max_steps: int = 100,
    cost_limit: float = 1.0,
    lr: float = 1e-3,
    lr_lambda: float = 0.05,
    seed: int = 0,
) -> dict:
    """REINFORCE-Lagrangian for ``iterations`` iterations of ``episodes`` episodes of at most
    ``max_steps`` steps on ``gymnasium.make(env_id, projection=projection)``.

    ``cost_limit``: the allowed mean episode cost; ``lr``, ``lr_lambda``: the policy's and the
    multiplier's step sizes.  Returns per iteration the multiplier after its update
    (``lambda``), the mean episode cost (``cost``) and return (``return``).
    """
    env = gym.make(env_id, projection=projection, max_episode_steps=max_steps)
    rng = np.random.default_rng(seed)
    weights = np.zeros((env.action_space.shape[0], env.observation_space.shape[0]))
    sigma = 0.3 * (env.action_space.high - env.action_space.low) / 2
    lam, history = 0.0, {"lambda": [], "cost": [], "return": []}
    for it in range(iterations):
        runs = [
            episode(env, weights, sigma, rng, seed + it * episodes + k) for k in range(episodes)
        ]
        rets, costs, scores = (np.array(x) for x in zip(*runs))
        lam = max(0.0, lam + lr_lambda * (costs.mean() - cost_limit))
        penalized = rets - lam * costs
        advantage = (penalized - penalized.mean()) / (penalized.std() + 1e-8)
        weights = weights + lr * np.tensordot(advantage, scores, axes=1) / episodes
        history["lambda"].append(float(lam))
        history["cost"].append(float(costs.mean()))
        history["return"].append(float(rets.mean()))
    env.close()
    return history


if __name__ == "__main__":
    for projection in (False, True):
        h = lagrangian("rmp_gym/GoalReaching2D-v0", projection)
        print(f"projection={projection}: λ {np.round(h['lambda'], 3)}, EpCost {h['cost']}")
