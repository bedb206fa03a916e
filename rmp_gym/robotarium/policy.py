"""A learned policy in plain numpy: MLP weights and the observation normalisation.

The shipped agents are SB3 PPO policies (torch) with ``VecNormalize`` statistics; on the
Robotarium neither SB3 nor the training stack is available, so ``agents.export`` writes the
deterministic part of such a policy into one ``.npz`` file (no pickle) and ``MlpPolicy``
evaluates it with numpy alone:

    z = clip((obs − mean) / sqrt(var + ε), −clip_obs, clip_obs)      (float32, as in training)
    a = clip(W_L σ(… σ(W_1 z + b_1) …) + b_L, low, high)              (σ: tanh or relu)

The file also holds the environment id and keyword arguments the policy was trained with
(``env_id``, ``env_kwargs``), from which ``RobotariumController.load`` builds the controller.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


@dataclass
class MlpPolicy:
    """A deterministic MLP policy with observation normalisation.

    weights, biases: per layer ``(out, in)`` and ``(out,)`` (torch's layout), the last one
    the action layer; activation: ``"tanh"`` or ``"relu"`` after every hidden layer;
    obs_mean, obs_var ``(obs_dim,)`` (``None``: no normalisation), epsilon, clip_obs: the
    normalisation; action_low, action_high ``(act_dim,)``: the action bounds; env_id,
    env_kwargs: the environment it was trained on.
    """

    weights: list
    biases: list
    activation: str = "tanh"
    obs_mean: np.ndarray | None = None
    obs_var: np.ndarray | None = None
    epsilon: float = 1e-8
    clip_obs: float = 10.0
    action_low: np.ndarray = field(default_factory=lambda: np.array([-1.0]))
    action_high: np.ndarray = field(default_factory=lambda: np.array([1.0]))
    env_id: str | None = None
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}")
        self.weights = [np.asarray(w, dtype=float) for w in self.weights]
        self.biases = [np.asarray(b, dtype=float) for b in self.biases]
        if not self.weights or len(self.weights) != len(self.biases):
            raise ValueError("an MLP needs one bias per weight matrix, at least one layer")
        for w, b, nxt in zip(self.weights, self.biases, self.weights[1:] + [None]):
            if (
                w.ndim != 2
                or b.shape != (w.shape[0],)
                or (nxt is not None and nxt.shape[1] != w.shape[0])
            ):
                raise ValueError("layer shapes do not chain")

    @property
    def obs_dim(self) -> int:
        return self.weights[0].shape[1]

    @property
    def act_dim(self) -> int:
        return self.weights[-1].shape[0]

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Observations ``(n, obs_dim)`` normalised as in training, float32."""
        if self.obs_mean is None:
            return np.asarray(obs, dtype=np.float32)
        z = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions ``(n, act_dim)`` (float64) for observations ``(n, obs_dim)``."""
        obs = np.asarray(obs)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"observations must have shape (n, {self.obs_dim}), got {obs.shape}")
        x = self.normalize(obs).astype(float)
        sigma = ACTIVATIONS[self.activation]
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            x = sigma(x @ w.T + b)
        a = x @ self.weights[-1].T + self.biases[-1]
        return np.clip(a, self.action_low, self.action_high)

    def save(self, path) -> None:
        """Write the policy to ``path`` (``.npz``, loadable without pickle)."""
        arrays = {f"weight_{i}": w for i, w in enumerate(self.weights)}
        arrays.update({f"bias_{i}": b for i, b in enumerate(self.biases)})
        if self.obs_mean is not None:
            arrays.update(obs_mean=self.obs_mean, obs_var=self.obs_var)
        meta = {
            "layers": len(self.weights),
            "activation": self.activation,
            "epsilon": self.epsilon,
            "clip_obs": self.clip_obs,
            "env_id": self.env_id,
            "env_kwargs": self.env_kwargs,
        }
        arrays.update(action_low=self.action_low, action_high=self.action_high)
        np.savez(path, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path) -> MlpPolicy:
        """Read a policy written by ``save``."""
        with np.load(path, allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            n = meta["layers"]
            return cls(
                weights=[f[f"weight_{i}"] for i in range(n)],
                biases=[f[f"bias_{i}"] for i in range(n)],
                activation=meta["activation"],
                obs_mean=f["obs_mean"] if "obs_mean" in f else None,
                obs_var=f["obs_var"] if "obs_var" in f else None,
                epsilon=meta["epsilon"],
                clip_obs=meta["clip_obs"],
                action_low=f["action_low"],
                action_high=f["action_high"],
                env_id=meta["env_id"],
                env_kwargs=meta["env_kwargs"],
            )
