"""The single ``gymnasium.Env`` and the native ``gymnasium.vector.VectorEnv`` over a TaskCore.

Concrete environments (one module per task) subclass both and set ``core_class``; the env
classes add only Gymnasium's conventions: spaces, seeding, Python scalars for the single env,
the vector ``info`` format and same-step autoreset for the vector env, and rendering.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import TaskCore, single_info

RENDER_MODES = ["rgb_array"]


def _check_render_mode(render_mode):
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")


class RMPEnv(gym.Env):
    """One instance of a task (a ``TaskCore`` of batch one); see the concrete subclasses."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": 20}
    core_class: type[TaskCore]

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        _check_render_mode(render_mode)
        self.core = self.core_class(1, **kwargs)
        self.observation_space = self.core.observation_space
        self.action_space = self.core.action_space
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.core.dt))}
        self._renderer = None
        if render_mode is not None:
            from .rendering import History

            self.core.recorder = History(1, self.core.dt)

    @property
    def task(self):
        """The underlying task (``rmp_gym.tasks``), batch one."""
        return self.core.task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        index = np.zeros(1, dtype=np.int64)
        self.core.reset(self.np_random, index, options)
        return self.core.observe()[0], single_info(self.core.reset_info(index))

    def step(self, action):
        a = self.core.check_action(action, None)
        reward, terminated, _, info = self.core.step(a)
        return (
            self.core.observe()[0],
            float(reward[0]),
            bool(terminated[0]),
            False,
            single_info(info),
        )

    def render(self):
        renderer = _renderer(self)
        return None if renderer is None else renderer.draw(0)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class RMPVectorEnv(VectorEnv):
    """``num_envs`` instances of a task in one batched simulation; see the subclasses.

    Autoreset is ``SAME_STEP``: an instance that terminates or truncates is reset within the
    same ``step``; its last observation is in ``info["final_obs"]`` and its last ``info`` in
    ``info["final_info"]`` (each with a ``"_final_obs"`` / ``"_final_info"`` mask), and the
    returned observation and ``info`` are those of the new episode.
    """

    metadata = {
        "render_modes": RENDER_MODES,
        "render_fps": 20,
        "autoreset_mode": AutoresetMode.SAME_STEP,
    }
    core_class: type[TaskCore]

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        _check_render_mode(render_mode)
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is None:  # made directly, not by gymnasium.make_vec
            max_episode_steps = default_max_episode_steps(type(self))
        self.num_envs = int(num_envs)
        self.core = self.core_class(self.num_envs, max_episode_steps=max_episode_steps, **kwargs)
        self.max_episode_steps = self.core.max_episode_steps
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / self.core.dt))}
        self._renderer = None
        if render_mode is not None:
            from .rendering import History

            self.core.recorder = History(self.num_envs, self.core.dt)

    @property
    def task(self):
        """The underlying task (``rmp_gym.tasks``), batch ``num_envs``."""
        return self.core.task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset every instance (or those of ``options["reset_mask"]``); ``options`` may hold
        ``start``, ``start_velocity`` and ``goal``, each of one instance's shape (applied to
        every reset instance) or with a leading ``num_envs`` axis."""
        if seed is not None and not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an int (one seed for the whole batch), got {seed!r}")
        super().reset(seed=None if seed is None else int(seed))
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != bool:
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},)")
        index = np.flatnonzero(mask)
        # Options with a leading num_envs axis are restricted to the instances being reset.
        for key, value in list(options.items()):
            arr = np.asarray(value)
            if (
                arr.ndim >= 1
                and arr.shape[0] == self.num_envs
                and len(index) != self.num_envs
                and arr.shape[1:] in (self.core.position_shape, self.core.goal_shape)
            ):
                options[key] = arr[index]
        self.core.reset(self.np_random, index, options)
        obs = self.core.observe()
        info = self._vector_info(self.core.reset_info(index), index)
        return obs, info

    def step(self, actions):
        a = self.core.check_action(actions, self.num_envs)
        reward, terminated, truncated, info = self.core.step(a)
        obs = self.core.observe()
        info = self._vector_info(info, None)
        done = terminated | truncated
        if done.any():
            index = np.flatnonzero(done)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in index:
                final_obs[i] = obs[i].copy()
            final_info = {}
            for key, value in info.items():
                if not key.startswith("_"):
                    final_info[key] = value.copy()
                    final_info["_" + key] = done.copy()
            self.core.reset(self.np_random, index, None)
            fresh = self.core.reset_info(index)
            obs[index] = self.core.observe(index)
            for key, value in fresh.items():
                info[key][index] = value
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
        return obs, reward.astype(np.float64), terminated, truncated, info

    def _vector_info(self, values: dict, index) -> dict:
        """Gymnasium's vector ``info``: ``(num_envs, ...)`` arrays with ``"_key"`` masks."""
        info = {}
        if index is None or len(index) == self.num_envs:
            mask = np.ones(self.num_envs, dtype=bool)
            for key, value in values.items():
                info[key], info["_" + key] = value, mask.copy()
            return info
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[index] = True
        for key, value in values.items():
            full = np.zeros((self.num_envs, *value.shape[1:]), dtype=value.dtype)
            full[index] = value
            info[key], info["_" + key] = full, mask.copy()
        return info

    def render(self):
        """One ``rgb_array`` frame per instance (a list of ``num_envs`` arrays)."""
        renderer = _renderer(self)
        return None if renderer is None else [renderer.draw(i) for i in range(self.num_envs)]

    def close_extras(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def default_max_episode_steps(cls: type) -> int | None:
    """The time limit of the registry record whose entry point is ``cls`` (``None``: none)."""
    from ..registry import record_of_class

    record = record_of_class(cls)
    return None if record is None else record.max_episode_steps


def _renderer(env):
    """The env's renderer, made on first use; ``None`` (with a warning) without a render mode."""
    if env.render_mode is None:
        gym.logger.warn(
            "render() was called without a render_mode; create the env with render_mode='rgb_array'"
        )
        return None
    if env._renderer is None:
        from .rendering import Renderer

        env._renderer = Renderer(env.core)
    return env._renderer
