"""A Stable-Baselines3 ``VecEnv`` over a Gymnasium vector environment.

SB3 does not accept a ``gymnasium.vector.VectorEnv``.  ``SB3VecEnv`` presents one (best the
native one, ``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``; any vector env
with autoreset mode ``NEXT_STEP`` or ``SAME_STEP`` works) to SB3 with SB3's semantics: ``step``
returns ``(obs, rewards, dones, infos)`` with one ``info`` dict per environment; a finished
environment's dict is its last step's ``info`` plus ``"terminal_observation"`` and
``"TimeLimit.truncated"``, the returned observation is the first of its next episode, and the
reset ``info`` is in ``reset_infos``.  Under ``SAME_STEP`` these come from the step's
``final_obs`` and ``final_info``; under ``NEXT_STEP`` the adapter resets the finished
environments at once (``reset(options={"reset_mask": dones})``), so SB3 never sees the
resetting step.  Both give the same episodes: the native env draws a new episode from the
same generator either way.

    import gymnasium as gym, rmp_gym
    from rmp_gym.wrappers.sb3 import SB3VecEnv
    from stable_baselines3 import PPO

    venv = SB3VecEnv(gym.make_vec("rmp_gym/GoalReaching2D-v0", num_envs=16,
                                  vectorization_mode="vector_entry_point"), seed=0)
    PPO("MlpPolicy", venv, device="cpu", seed=0).learn(10_000)

The batch is one simulation: ``seed`` seeds the whole batch (SB3's per-env seeds ``s + i``
become the one seed ``s``), and attributes and methods are those of the vector env, the same
for every index.  Stable-Baselines3 is imported by this module only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices


def _split_info(info: dict, n: int, skip=("final_obs", "final_info")) -> list[dict[str, Any]]:
    """Gymnasium's vector ``info`` (arrays with ``"_key"`` masks) as n per-env dicts."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in info.items():
        if key.startswith("_") or key in skip:
            continue
        mask = info.get("_" + key)
        value = np.asarray(value)
        values = value.tolist() if value.ndim == 1 and value.dtype != object else value
        rows = range(n) if mask is None else np.flatnonzero(mask)
        for i in rows:
            out[i][key] = values[i]
    return out


class SB3VecEnv(VecEnv):
    """Stable-Baselines3 view of a Gymnasium vector env (autoreset ``NEXT_STEP`` or
    ``SAME_STEP``).

    venv: the vector environment (``num_envs`` instances); seed: the seed of the first
    ``reset`` (``None``: unseeded, or whatever ``seed()`` sets later).
    """

    def __init__(self, venv: gym.vector.VectorEnv, seed: int | None = None):
        mode = venv.metadata.get("autoreset_mode")
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                "SB3VecEnv needs a vector env with AutoresetMode.NEXT_STEP or SAME_STEP (the "
                f"rmp_gym vector envs offer both), got {mode!r}"
            )
        self.venv, self.autoreset_mode = venv, mode
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        if seed is not None:
            self.seed(seed)
        self._actions = None

    # -- the VecEnv protocol --------------------------------------------------------------
    def reset(self):
        seeds = [s for s in self._seeds if s is not None]
        options = self._merge_options(self._options)
        obs, info = self.venv.reset(seed=seeds[0] if seeds else None, options=options)
        self.reset_infos = _split_info(info, self.num_envs)
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, info = self.venv.step(self._actions)
        terminated, truncated = np.asarray(terminated), np.asarray(truncated)
        dones = terminated | truncated
        infos = _split_info(info, self.num_envs)
        if dones.any():
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                final_obs = info["final_obs"]
                final_infos = _split_info(info["final_info"], self.num_envs)
                reset_infos = infos
            else:
                final_obs, final_infos = obs, infos
                new_obs, reset_info = self.venv.reset(options={"reset_mask": dones})
                obs = np.where(dones.reshape(-1, *[1] * (obs.ndim - 1)), new_obs, obs)
                reset_infos = _split_info(reset_info, self.num_envs)
            for i in np.flatnonzero(dones):
                self.reset_infos[i] = reset_infos[i]
                infos[i] = final_infos[i]
                infos[i]["terminal_observation"] = final_obs[i]
        for i in range(self.num_envs):
            infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rewards, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        if len(list(self._get_indices(indices))) != self.num_envs:
            raise ValueError(
                "SB3VecEnv runs one batched simulation: set attributes for all "
                "environments at once (indices=None)"
            )
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        """Calls the vector env's method once; its result is reported for every index."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None for _ in range(self.num_envs)]
        return list(self.venv.render())

    # -- helpers --------------------------------------------------------------------------
    def _merge_options(self, options: list[dict]) -> dict | None:
        """SB3's per-env reset options as one vector-env ``options`` dict (values stacked
        along a leading ``num_envs`` axis; every env must give the same keys)."""
        if not any(options):
            return None
        keys = set(options[0])
        if any(set(o) != keys for o in options):
            raise ValueError("SB3VecEnv: every environment must get the same reset option keys")
        return {k: np.stack([np.asarray(o[k], dtype=float) for o in options]) for k in keys}
