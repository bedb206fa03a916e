"""The single ``gymnasium.Env`` and the native ``gymnasium.vector.VectorEnv`` over a TaskCore.

Concrete environments (one module per task) subclass both and set ``core_class``; the env
classes add only Gymnasium's conventions: spaces, seeding, Python scalars for the single env,
the vector ``info`` format and the autoreset modes for the vector env, and rendering.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..sim.threads import check_threads
from .core import TaskCore, check_keywords, single_info

#: Render modes of the single env (``"human"``: a matplotlib window) and of the vector env.
RENDER_MODES = ["human", "rgb_array"]
VECTOR_RENDER_MODES = ["rgb_array"]
#: The vector envs' autoreset modes; the first is the default.
AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED)


def check_render_mode(render_mode, modes):
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode must be None or one of {modes}, got {render_mode!r}")


def _is_seed(seed) -> bool:
    return isinstance(seed, int | np.integer) and not isinstance(seed, bool) and seed >= 0


class RMPEnv(gym.Env):
    """One instance of a task (a ``TaskCore`` of batch one); see the concrete subclasses.

    ``render_mode="human"`` shows every ``reset`` and ``step`` in a matplotlib window (at
    ``metadata["render_fps"]``); without a display (a headless server, ``MPLBACKEND=Agg``)
    it warns once, at make time, and draws the frames off screen instead of showing them.
    ``"rgb_array"``: ``render()`` returns the frame, ``uint8 (H, W, 3)``.

    ``info`` carries the certificate and the safe-RL cost of each step (``"cost"`` and its
    parts ``"cost_collision"``, ``"cost_near_miss"``, ``"cost_lyapunov"``; docs/design.md
    §3.4, docs/safe-rl.md).
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": 20}
    core_class: type[TaskCore]
    _renderer = None  # here, not only in __init__: closing a half-made env must work

    def __init__(self, render_mode: str | None = None, **kwargs: Any):
        check_render_mode(render_mode, RENDER_MODES)
        check_keywords(self.core_class, kwargs, _env_name(type(self), kwargs), ["render_mode"])
        self.core = self.core_class(1, **kwargs)
        self.core.observes_in_parts = True  # step observes right after the core's step
        self.observation_space = self.core.observation_space
        self.action_space = self.core.action_space
        setup_rendering(self, render_mode)

    @property
    def task(self):
        """The underlying task (``rmp_gym.tasks``), batch one."""
        return self.core.task

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        index = np.zeros(1, dtype=np.int64)
        self.core.reset(self.np_random, index, options)
        if self.render_mode == "human":
            self.render()
        return self.core.observe()[0], single_info(self.core.reset_info(index))

    def step(self, action):
        a = self.core.check_action(action, None)
        reward, terminated, _, info = self.core.step(a)
        if self.render_mode == "human":
            self.render()
        return (
            self.core.observation()[0],
            float(reward[0]),
            bool(terminated[0]),
            False,
            single_info(info),
        )

    def render(self):
        """The frame (``"rgb_array"``), or ``None`` after showing it (``"human"``)."""
        return render_frame(self)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class RMPVectorEnv(VectorEnv):
    """``num_envs`` instances of a task in one batched simulation; see the subclasses.

    Autoreset, chosen by ``autoreset_mode`` and reported in ``metadata["autoreset_mode"]``:

    - ``AutoresetMode.NEXT_STEP`` (the default, as in Gymnasium): a step that terminates or
      truncates an instance returns its last observation and ``info``; the next ``step``
      resets it (its action is ignored) and returns the new episode's first observation and
      reset ``info``, with reward 0 and ``terminated = truncated = False``.
    - ``AutoresetMode.SAME_STEP``: an instance that terminates or truncates is reset within
      the same ``step``; its last observation is in ``info["final_obs"]`` and its last
      ``info`` in ``info["final_info"]`` (each with a ``"_final_obs"`` / ``"_final_info"``
      mask), and the returned observation and ``info`` are those of the new episode.
    - ``AutoresetMode.DISABLED``: nothing resets by itself; the caller resets the finished
      instances with ``reset(options={"reset_mask": mask})`` before the next ``step``, which
      raises ``RuntimeError`` (and changes nothing) while one is still finished.  A mask
      with no ``True`` is a no-op (Gymnasium's ``SyncVectorEnv`` refuses it).

    ``info`` carries the safe-RL cost of each step (``"cost"`` and its parts
    ``"cost_collision"``, ``"cost_near_miss"``, ``"cost_lyapunov"``; docs/design.md §3.4) in
    the vector format with its masks, as every other key.

    Seeding (``reset(seed=...)``): an int seeds one generator for the whole batch, from which
    every instance's starts and goals are drawn in turn (not Gymnasium's ``seed + i`` per
    sub-env); a list of ``num_envs`` seeds (ints or ``None``) gives each instance a generator
    of its own, so that instance ``i`` plays the episodes, autoresets included, of a single env
    reset with ``seed[i]`` (``None`` keeps the instance's generator).  The next int seed goes
    back to one generator.

    ``num_threads``: the threads the batch's compiled substeps may use (``None``: the
    environment variable ``RMP_GYM_NUM_THREADS``, else ``max(1, cores − 1)``); results are
    the same bit for bit whatever the count (docs/performance.md).
    """

    metadata = {
        "render_modes": RENDER_MODES,
        "render_fps": 20,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }
    core_class: type[TaskCore]
    _renderer = None  # here, not only in __init__: closing a half-made env must work

    def __init__(
        self,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        num_threads: int | None = None,
        **kwargs: Any,
    ):
        check_render_mode(render_mode, VECTOR_RENDER_MODES)
        if num_threads is not None:
            check_threads(num_threads)
        check_keywords(self.core_class, kwargs, _env_name(type(self), kwargs), VECTOR_KEYWORDS)
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            autoreset_mode = None
        if autoreset_mode not in AUTORESET_MODES:
            raise ValueError(
                f"autoreset_mode must be one of {[m.name for m in AUTORESET_MODES]} "
                "(gymnasium.vector.AutoresetMode)"
            )
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if max_episode_steps is None:  # made directly, not by gymnasium.make_vec
            max_episode_steps = default_max_episode_steps(type(self), kwargs)
        self.num_envs = int(num_envs)
        self.core = self.core_class(self.num_envs, max_episode_steps=max_episode_steps, **kwargs)
        self.core.task.set_num_threads(num_threads)
        self.core.observes_in_parts = True  # step observes right after the core's step
        self.max_episode_steps = self.core.max_episode_steps
        self.single_observation_space = self.core.observation_space
        self.single_action_space = self.core.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.render_mode = render_mode
        self.autoreset_mode = autoreset_mode
        self.metadata = {
            **self.metadata,
            "render_fps": max(1, round(1.0 / self.core.dt)),
            "autoreset_mode": autoreset_mode,
        }
        self._rngs = None  # one generator per instance after a list of seeds, else None
        # finished, not yet reset (NEXT_STEP: reset at the next step; DISABLED: by the caller)
        self._pending = np.zeros(self.num_envs, dtype=bool)
        if render_mode is not None:
            from .rendering import History

            self.core.recorder = History(self.num_envs, self.core.dt)

    @property
    def task(self):
        """The underlying task (``rmp_gym.tasks``), batch ``num_envs``."""
        return self.core.task

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        """Reset every instance (or those of ``options["reset_mask"]``).

        seed: an int (one generator for the batch), a list of ``num_envs`` ints or ``None``
        (one generator per instance; see the class docstring) or ``None``; options: may hold
        ``start``, ``start_velocity`` and ``goal``, each of one instance's shape (applied to
        every reset instance) or with a leading ``num_envs`` axis, and ``reset_mask``, a bool
        array ``(num_envs,)``.  Returns observations ``(num_envs, obs_dim)`` and the vector
        ``info`` of the reset instances (empty, and nothing changed, for a mask of no
        ``True``).
        """
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (self.num_envs,) or mask.dtype != bool:
            raise ValueError(f"reset_mask must be a bool array of shape ({self.num_envs},)")
        index = np.flatnonzero(mask)
        seeds = self._check_seed(seed)
        if len(index) == 0:  # nothing to reset: a no-op
            self.core.check_option_names(options)
            return self.core.observe(), {}
        # Options with a leading num_envs axis are restricted to the instances being reset.
        for key, value in list(options.items()):
            arr = np.asarray(value)
            if (
                arr.ndim >= 1
                and arr.shape[0] == self.num_envs
                and len(index) != self.num_envs
                and arr.shape[1:] == self.core.option_shape(key)
            ):
                options[key] = arr[index]
        if seeds is None:
            super().reset(seed=None if seed is None else int(seed))
            if seed is not None:
                self._rngs = None
        else:
            self._seed_instances(seeds, index)
        self.core.reset(self._generators(index), index, options)
        self._pending[index] = False
        obs = self.core.observe()
        info = self._vector_info(self.core.reset_info(index), index)
        return obs, info

    def step(self, actions):
        """One control period of every instance, autoresetting as ``autoreset_mode`` says.

        actions: ``(num_envs, *action_shape)``.  Returns observations ``(num_envs, obs_dim)``,
        rewards, ``terminated`` and ``truncated`` ``(num_envs,)`` and the vector ``info``.
        """
        a = self.core.check_action(actions, self.num_envs)
        if self.autoreset_mode == AutoresetMode.DISABLED and self._pending.any():
            raise RuntimeError(
                f"instances {np.flatnonzero(self._pending).tolist()} have finished and "
                "autoreset is DISABLED: reset them with reset(options={'reset_mask': mask}) "
                "before the next step; the state is unchanged"
            )
        restart = np.flatnonzero(self._pending)
        reward, terminated, truncated, info = self.core.step(a, restart)
        reward = reward.astype(np.float64)
        if len(restart):  # NEXT_STEP: the instances that finished last step start anew
            self._restart(restart)
            reward[restart] = 0.0
            terminated[restart] = truncated[restart] = False
        obs = self.core.observation()
        info = self._vector_info(info, None)
        if len(restart):
            for key, value in self.core.reset_info(restart).items():
                info[key][restart] = value
        done = terminated | truncated
        if self.autoreset_mode != AutoresetMode.SAME_STEP:  # NEXT_STEP resets, DISABLED waits
            self._pending = done
        elif done.any():
            index = np.flatnonzero(done)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in index:
                final_obs[i] = obs[i].copy()
            final_info = {}
            for key, value in info.items():
                if not key.startswith("_"):
                    final_info[key] = value.copy()
                    final_info["_" + key] = done.copy()
            self._restart(index)
            fresh = self.core.reset_info(index)
            obs[index] = self.core.observe(index)
            for key, value in fresh.items():
                info[key][index] = value
            info["final_obs"], info["_final_obs"] = final_obs, done.copy()
            info["final_info"], info["_final_info"] = final_info, done.copy()
        return obs, reward, terminated, truncated, info

    def _restart(self, index: np.ndarray):
        """Autoreset instances ``index``: new episodes from their generators, no options."""
        self.core.reset(self._generators(index), index, None)

    def _check_seed(self, seed) -> list | None:
        """``seed`` validated: ``None`` for an int or ``None``, else the list of seeds."""
        if seed is None or _is_seed(seed):
            return None
        if (
            isinstance(seed, list | tuple | np.ndarray)
            and len(seed) == self.num_envs
            and all(s is None or _is_seed(s) for s in seed)
        ):
            return list(seed)
        raise ValueError(
            "seed must be a non-negative int (one generator for the batch), None, or a list of "
            f"{self.num_envs} such ints or None (one generator per instance), got {seed!r}"
        )

    def _seed_instances(self, seeds: list, index: np.ndarray):
        """Per-instance generators: ``seeds[i]`` for each reset instance ``i`` (``None``: its
        generator as it is); instances without one of their own get one spawned from the
        batch generator."""
        if self._rngs is None:
            self._rngs = self.np_random.spawn(self.num_envs)
        for i in index:
            if seeds[i] is not None:
                self._rngs[i] = seeding.np_random(int(seeds[i]))[0]

    def _generators(self, index: np.ndarray):
        """What instances ``index`` draw their episodes from (see ``TaskCore.reset``)."""
        if self._rngs is None:
            return self.np_random
        return [self._rngs[i] for i in index]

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


#: The keywords a vector env takes itself (the others go to its core).
VECTOR_KEYWORDS = (
    "num_envs",
    "max_episode_steps",
    "render_mode",
    "autoreset_mode",
    "num_threads",
)


def _env_name(cls: type, kwargs) -> str:
    """The id of the registry record of ``cls`` (its class name without one)."""
    from ..registry import record_of_class

    record = record_of_class(cls, kwargs)
    return cls.__name__ if record is None else record.id


def default_max_episode_steps(cls: type, kwargs=None) -> int | None:
    """The time limit of the registry record of ``cls`` made with ``kwargs`` (``None``: none)."""
    from ..registry import record_of_class

    record = record_of_class(cls, kwargs)
    return None if record is None else record.max_episode_steps


def setup_rendering(env, render_mode: str | None):
    """Give ``env`` (with a ``core`` of batch one) its ``render_mode``, ``render_fps`` and,
    with a render mode, a trail recorder; for ``"human"`` without a display, the warning and
    ``env.headless = True``: frames are then drawn off screen, not shown."""
    env.render_mode = render_mode
    env.metadata = {**env.metadata, "render_fps": max(1, round(1.0 / env.core.dt))}
    env.headless = False
    if render_mode is None:
        return
    from . import rendering

    env.core.recorder = rendering.History(1, env.core.dt)
    if render_mode == "human":
        backend = rendering.display_backend()
        if backend is not None:
            gym.logger.warn(rendering.HEADLESS_WARNING.format(backend=backend))
            env.headless = True


def render_frame(env):
    """``render()`` of a batch-one env set up by ``setup_rendering``: the frame
    (``"rgb_array"``), or ``None`` after showing it (``"human"``; drawn off screen when
    headless)."""
    renderer = _renderer(env)
    if renderer is None:
        return None
    if env.render_mode != "human":
        return renderer.draw(0)
    if env.headless:
        renderer.draw(0)
    else:
        renderer.show(0, env.metadata["render_fps"])
    return None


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
