"""The batched core that every environment of this package runs on.

A ``TaskCore`` owns B instances of one task (``rmp_gym.tasks``) with their state ``q, q̇``,
per-instance time, Lyapunov value and step counter, and knows how to reset a subset of them,
step all of them, observe them and report the certificate in ``info``.  The single
``gymnasium.Env`` classes are a core of batch one; the native ``gymnasium.vector.VectorEnv``
classes are a core of batch ``num_envs``; both run exactly the same code, so a vector env of one
reproduces the single env bit for bit.

Subclasses (one per task, in the env modules) define the observation (``observation_bounds``,
``observe``) and what a rendered frame shows (``scene``).
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import numbers
from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import fields, replace

import numpy as np
from gymnasium import spaces

from ..observations import time_features
from ..rmp import check_nominal
from ..robotarium.dynamics import ROBOTARIUM_INFO_KEYS, RobotariumDynamics, with_arena
from ..sim import lyapunov_rose
from ..tasks import Task
from .path_distance import steer_towards
from .reward import COST_KEYS, RewardParams, progress_and_time, safety_cost
from .scene import Scene

#: The ``info`` keys of every ``reset`` and ``step`` (docs/design.md §3.4), in order.
INFO_KEYS = (
    "position",
    "velocity",
    "time",
    "lyapunov",
    "lyapunov_rate",
    "lyapunov_rate_bound",
    # ∫ lyapunov_rate_bound dt over the step's RK4 stages (≤ 0; 0.0 at reset): the check
    # ``lyapunov − lyapunov_before ≤ lyapunov_bound_integral + ε`` can fail (rmp_gym.sim)
    "lyapunov_bound_integral",
    "clf_active",
    "nominal_force",
    "projected_force",
    "min_clearance",
    "collision",
    # the safe-RL cost of the step and its parts, 0/1 each (rmp_gym.envs.reward.safety_cost)
    "cost",
    "cost_collision",
    "cost_near_miss",
    "cost_lyapunov",
    "is_success",
    "substeps",
    "depth_limit_hit",
)

#: An episode ends when a coordinate or velocity reaches this size (task units, units/s): the
#: simulation of an uncertified (``projection=False``) controller has diverged.
ESCAPE = 1e6

#: Keys every core accepts in ``reset(options=...)`` (``reset_mask`` only by the vector envs;
#: the Robotarium profile adds ``"heading"``, a core may add more: its ``reset_options``).
RESET_OPTIONS = ("start", "start_velocity", "goal")

#: The ``dynamics`` keyword: the ideal double integrators (the default) or the Robotarium
#: profile (``rmp_gym.robotarium.dynamics``; docs/design.md §3.7).
DYNAMICS = ("double_integrator", "robotarium")


def escaped_instances(q: np.ndarray, qd: np.ndarray) -> np.ndarray:
    """Where a coordinate or speed of the finite states ``q, qd (B, n)`` reached ``ESCAPE``,
    bool ``(B,)``; one pass over the whole batch when none did (the common case: per-row
    reductions over a short axis cost numpy a loop per row)."""
    if max(q.max(), -q.min(), qd.max(), -qd.min()) < ESCAPE:
        return np.zeros(len(q), dtype=bool)
    return ~((np.abs(q) < ESCAPE).all(axis=1) & (np.abs(qd) < ESCAPE).all(axis=1))


def real_array(name: str, value, shape) -> np.ndarray:
    """``value`` as a float array if it holds real numbers (bool, int or float dtype), else
    ``ValueError`` naming ``name`` and the expected ``shape`` (complex values would lose their
    imaginary part, objects such as ``None`` are not numbers)."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):  # ragged sequences
        arr = None
    if arr is None or arr.dtype.kind not in "biuf":
        kind = "not an array" if arr is None else f"dtype {arr.dtype}"
        raise ValueError(f"{name} must be an array of real numbers of shape {shape}, got {kind}")
    return arr.astype(float)


def check_keywords(core_class: type, kwargs: Mapping, env: str, extra=()) -> None:
    """``ValueError`` naming ``env`` and listing the accepted keywords if ``kwargs`` holds
    one that neither ``core_class`` (its ``__init__`` and those it passes ``**kwargs`` to)
    nor the env class itself (``extra``) takes."""
    accepted = set(extra)
    for cls in core_class.__mro__:
        init = vars(cls).get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        accepted |= {p.name for p in params if p.kind is p.KEYWORD_ONLY}
        if not any(p.kind is p.VAR_KEYWORD for p in params):
            break
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise ValueError(
            f"{env}: unknown keyword argument{'s' if len(unknown) > 1 else ''} {unknown}; "
            f"accepted: {sorted(accepted)}"
        )


def keeps_generators(reset):
    """Decorate a core's ``reset(rng, index, options)`` so that, when it raises, the
    generators of ``rng`` (one, or a sequence) are put back where they were: a failed reset
    draws nothing, and the next one draws what it would have drawn."""

    @functools.wraps(reset)
    def wrapper(self, rng, index, options):
        generators = [rng] if isinstance(rng, np.random.Generator) else list(rng)
        states = [g.bit_generator.state for g in generators]
        try:
            return reset(self, rng, index, options)
        except BaseException:
            for g, state in zip(generators, states):
                g.bit_generator.state = state
            raise

    return wrapper


def positive_number(name: str, value, *, zero: bool = False) -> float:
    """``value`` as a float if it is a finite real number > 0 (≥ 0 with ``zero``), else
    ``ValueError``."""
    kind = "a number ≥ 0" if zero else "a positive number"
    if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    value = float(value)
    if not (np.isfinite(value) and (value >= 0 if zero else value > 0)):
        raise ValueError(f"{name} must be {kind}, got {value!r}")
    return value


class TaskCore(ABC):
    """B instances of a task and their state, shared by the single and the vector envs.

    A new environment subclasses it with ``task_class`` and ``params_class`` (its task and
    the task's parameter dataclass) and implements the per-task hooks ``observation_bounds``,
    ``observe`` and ``scene``; ``reward_class``, ``shaping`` and ``team_shaping`` change the
    reward, and ``goal_for_start`` the goal given to a user-chosen start (docs/extending.md).

    batch: number of instances B; nominal: the goal leaf's base nominal (one of
    ``"potential"``, ``"spiral"``, ``"sinusoidal"``, ``"gds"``); action_scale: acceleration
    authority per unit action (task units/s², ``None``: the task's default); projection:
    project the nominal onto the CLF half-space (``False``: the unfiltered baseline); dt:
    control period (s, ``None``: the task's default); goal: a fixed goal for every episode
    (shape of one instance's goals, see ``goal_shape``), ``None`` for random goals; params: the
    task's parameter dataclass (``None``: its defaults; ``action_scale`` and ``dt`` override
    its ``control``); reward: a ``RewardParams`` of ``reward_class``, or a mapping of some of
    its fields (a TOML table, say) over ``default_reward()``, or ``None``: ``default_reward()``;
    max_episode_steps: truncate an instance after this many steps (the vector envs; ``None``:
    never); dynamics: ``"double_integrator"`` (the tree's state is the robots' state) or
    ``"robotarium"`` (unicycles driven through their look-ahead points, the testbed's limits
    and checks; only where ``robotarium_profile`` is true); steer_gain: ``0`` (default) or
    the gain of a steering heuristic added to every action before it is clipped: each goal
    robot turns its velocity towards ``path_directions`` (the way around the obstacles where
    the task knows one; ``rmp_gym.envs.path_distance.steer_towards``), so that a policy
    learns a correction of it and a zero action is the heuristic (``agents.PathSteerAgent``).
    """

    task_class: type[Task]
    params_class: type
    reward_class: type[RewardParams] = RewardParams
    #: Clearance (task units) under which a step counts as a near miss in the safe-RL cost
    #: ``info["cost"]`` (``rmp_gym.envs.reward.safety_cost``).
    cost_margin: float = 0.1
    #: Whether the task runs under ``dynamics="robotarium"`` (metre-scale teams of robots).
    robotarium_profile: bool = False
    #: The reset options of this core (the profile's ``"heading"`` is added per instance).
    reset_options: tuple[str, ...] = RESET_OPTIONS

    def __init__(
        self,
        batch: int,
        *,
        nominal: str = "potential",
        action_scale=None,
        projection: bool = True,
        dt=None,
        goal=None,
        params=None,
        reward=None,
        max_episode_steps: int | None = None,
        dynamics: str = "double_integrator",
        steer_gain: float = 0.0,
    ):
        check_nominal(nominal)
        self.steer_gain = positive_number("steer_gain", steer_gain, zero=True)
        if dynamics not in DYNAMICS:
            raise ValueError(f"dynamics must be one of {DYNAMICS}, got {dynamics!r}")
        if dynamics == "robotarium" and not self.robotarium_profile:
            raise ValueError(f"{type(self).__name__} has no Robotarium profile")
        self.reward_params = self.make_reward(reward)
        if not isinstance(projection, bool | np.bool_):
            raise ValueError(f"projection must be True or False, got {projection!r}")
        params = self.make_params(params)
        if dynamics == "robotarium":  # the arena's walls join the tree (docs/design.md §3.7)
            params = with_arena(params)
        control = {}  # replaced together: the action_scale bound depends on dt
        if action_scale is not None:
            control["action_scale"] = positive_number("action_scale", action_scale)
        if dt is not None:
            control["dt"] = positive_number("dt", dt)
        params = replace(params, control=replace(params.control, **control))
        if max_episode_steps is not None:
            if (
                isinstance(max_episode_steps, bool)
                or int(max_episode_steps) != max_episode_steps
                or max_episode_steps < 1
            ):
                raise ValueError(
                    f"max_episode_steps must be a positive integer, got {max_episode_steps!r}"
                )
            max_episode_steps = int(max_episode_steps)
        self.max_episode_steps = max_episode_steps
        self.task = self.task_class(
            batch, params=params, nominal=nominal, projection=bool(projection)
        )
        self.params = params
        self.batch = self.task.batch
        self.task.check_feasible()
        self.num_robots, self.num_goals = self.task.num_robots, self.task.num_goals
        self.dt = params.control.dt
        # A fixed goal, checked now so that a goal inside an obstacle fails at make time.
        self.task.check_goal(self.task.goal)
        self.fixed_goal = None
        if goal is not None:
            self.fixed_goal = self._one_per_instance("goal", goal, self.goal_shape, 1)[0]
            self.task.set_goals(self.fixed_goal.reshape(self.num_goals, 2))
        #: the Robotarium profile's poses and motion (``None``: ideal double integrators)
        self.dynamics = RobotariumDynamics(self.task) if dynamics == "robotarium" else None
        profile = self.dynamics is not None
        self.info_keys = INFO_KEYS + (ROBOTARIUM_INFO_KEYS if profile else ())
        self.reset_options = type(self).reset_options + (("heading",) if profile else ())
        dim = self.task.dim
        self.q, self.qd = np.zeros((self.batch, dim)), np.zeros((self.batch, dim))
        self.t, self.V = np.zeros(self.batch), np.zeros(self.batch)
        self.steps = np.zeros(self.batch, dtype=np.int64)
        self.ready = np.zeros(self.batch, dtype=bool)
        # each instance's episode start (q, q̇, V): where step(restart=...) integrates it from
        self.start_state = (np.zeros_like(self.q), np.zeros_like(self.qd), np.zeros(self.batch))
        low, high = self.observation_bounds()
        self.observation_space = spaces.Box(
            low.astype(np.float32), high.astype(np.float32), dtype=np.float32
        )
        self.action_space = spaces.Box(-1.0, 1.0, (2 * self.num_goals,), dtype=np.float32)
        self.recorder = None  # a rendering.History when rendering, else None

    # -- to be defined per task -----------------------------------------------------------
    def make_params(self, params):
        """The task's parameter dataclass (``params`` or its defaults)."""
        if params is None:
            return self.params_class()
        if not isinstance(params, self.params_class):
            raise ValueError(f"params must be a {self.params_class.__name__}, got {params!r}")
        return params

    @abstractmethod
    def observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` of one instance's observation, float arrays ``(obs_dim,)``."""

    @abstractmethod
    def observe(self, index=None) -> np.ndarray:
        """Observations ``(n, obs_dim)`` float32 of instances ``index`` (all if ``None``),
        within ``observation_bounds``."""

    @abstractmethod
    def scene(self, i: int) -> Scene:
        """What a rendered frame of instance ``i`` shows besides robots, goals and trails."""

    def default_reward(self) -> RewardParams:
        """The reward's weights without a ``reward`` argument (and under a mapping's fields)."""
        return self.reward_class()

    def make_reward(self, reward) -> RewardParams:
        """The reward's weights from the ``reward`` argument (see the class docstring)."""
        if reward is None:
            return self.default_reward()
        if isinstance(reward, Mapping):
            known = {f.name for f in fields(self.reward_class)}
            unknown = sorted(set(reward) - known)
            if unknown:
                raise ValueError(f"unknown reward fields {unknown}; accepted: {sorted(known)}")
            return replace(self.default_reward(), **reward)
        if not isinstance(reward, self.reward_class):
            raise ValueError(f"reward must be a {self.reward_class.__name__}, got {reward!r}")
        return reward

    def goal_for_start(self, start: np.ndarray, sampled_goal: np.ndarray) -> np.ndarray:
        """Goals ``(n, G, 2)`` when the user gives a start but no goal (default: sampled)."""
        return sampled_goal

    def shaping(self, q_prev: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The dense part of the reward for steps ``q_prev → q``, ``(B,)`` (see ``reward``):
        goal progress and time cost, plus ``team_shaping``."""
        d_prev, d = self.task.goal_distance(q_prev), self.task.goal_distance(q)
        return progress_and_time(self.reward_params, d_prev, d) + self.team_shaping(q_prev, q)

    def team_shaping(self, q_prev: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The dense reward's terms beyond goal progress and time cost, ``(B,)``: the team's
        as a whole (also every agent's in ``rmp_gym.marl``); none by default."""
        return np.zeros(q.shape[0])

    def reward(self, q_prev: np.ndarray, q: np.ndarray, success: np.ndarray) -> np.ndarray:
        """Per-step reward ``shaping + success_bonus · success`` (``rmp_gym.envs.reward``)."""
        return self.shaping(q_prev, q) + self.reward_params.success_bonus * success

    def path_directions(self, index=None) -> np.ndarray:
        """The unit direction ``(n, G, 2)`` in which each goal block's distance to its goal
        falls fastest in instances ``index`` (all by default): ``task.goal_directions``."""
        index = slice(None) if index is None else index
        return self.task.goal_directions(self.q[index])

    def steering(self) -> np.ndarray:
        """The steering heuristic's action ``(B, G, 2)`` at the current state (see the
        class docstring's ``steer_gain``)."""
        v = self.task.positions(self.qd).reshape(self.batch, -1, 2)
        v = v[:, list(self.task.goal_robots)]
        return steer_towards(self.path_directions(), v, self.steer_gain)

    # -- shapes ---------------------------------------------------------------------------
    @property
    def position_shape(self) -> tuple[int, ...]:
        """Shape of ``info["position"]`` of one instance: ``(2,)`` or ``(N, 2)``."""
        return (2,) if self.num_robots == 1 else (self.num_robots, 2)

    @property
    def goal_shape(self) -> tuple[int, ...]:
        """Shape of one instance's goals and goal-leaf forces: ``(2,)`` or ``(G, 2)``."""
        return (2,) if self.num_goals == 1 else (self.num_goals, 2)

    def option_shape(self, key: str) -> tuple[int, ...] | None:
        """Shape of one instance's value of reset option ``key`` (``None``: not an option)."""
        shapes = {"start": self.position_shape, "start_velocity": self.position_shape}
        if self.dynamics is not None:
            shapes["heading"] = (self.num_robots,)
        return {**shapes, "goal": self.goal_shape}.get(key)

    def _one_per_instance(self, name, value, shape, n) -> np.ndarray:
        """``value`` of shape ``shape`` (broadcast) or ``(n, *shape)`` as float ``(n, *shape)``."""
        arr = real_array(name, value, shape)
        if arr.shape == shape:
            arr = np.broadcast_to(arr, (n, *shape))
        elif arr.shape != (n, *shape):
            per = f"{shape} or {(n, *shape)}" if n > 1 else f"{shape}"
            raise ValueError(f"{name} must have shape {per}, got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {value!r}")
        return np.array(arr)

    # -- actions --------------------------------------------------------------------------
    def check_action(self, action, n: int | None) -> np.ndarray:
        """Validate an action (``n=None``: one instance) and return it clipped, ``(B, G, 2)``.

        Accepted shapes: ``(2G,)`` or ``(G, 2)`` per instance, with a leading ``n`` for a batch;
        accepted dtypes: bool, integer and float.  Non-finite entries, another shape or
        another dtype (complex, object) raise ``ValueError``; nothing is changed.
        """
        G = self.num_goals
        lead = () if n is None else (n,)
        a = real_array("action", action, lead + (2 * G,))
        if a.shape not in (lead + (2 * G,), lead + (G, 2)):
            raise ValueError(f"action must have shape {lead + (2 * G,)}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("action must be finite (got NaN or inf); the state is unchanged")
        return np.clip(a, -1.0, 1.0).reshape(self.batch, G, 2)

    # -- reset ----------------------------------------------------------------------------
    @keeps_generators
    def reset(self, rng, index: np.ndarray, options: dict | None):
        """Start new episodes in instances ``index`` (int array ``(n,)``): sample starts and
        goals from ``rng``, then apply ``options`` (``start``, ``start_velocity``, ``goal``;
        under the Robotarium profile ``heading``, the robots' headings ``(N,)`` in rad, sampled
        uniformly otherwise).

        ``rng``: one ``np.random.Generator`` for all ``n`` instances (they draw from it in
        turn, in one call of ``task.sample``), or a sequence of ``n`` generators, one per
        instance, each drawing that instance's episode as a batch of one would (a single env
        with that generator draws the same episode).  Everything is validated before anything
        changes: a bad option raises ``ValueError`` and leaves every instance, and ``rng``, as
        it was (``check_state``; ``keeps_generators``).
        """
        options = self.check_option_names(options)
        n = len(index)
        if n == 0:
            return
        q, qd, goal = self.apply_options(options, n, *self._draw(rng, self.task.sample, n))
        heading = None
        if self.dynamics is not None:
            if "heading" in options:
                heading = self._one_per_instance(
                    "heading", options["heading"], (self.num_robots,), n
                )
            else:
                heading = self._draw(rng, self.dynamics.sample_heading, n)
        self.task.check_start(q, qd)
        self.task.check_goal(goal)
        checked = self.check_state(index, q, qd, goal, options)
        self.commit(index, q, qd, goal, heading, checked=checked)

    def check_option_names(self, options: dict | None) -> dict:
        """``options`` as a dict; ``ValueError`` for a key not in ``reset_options``."""
        options = dict(options or {})
        unknown = set(options) - set(self.reset_options)
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown)}; accepted: {list(self.reset_options)}"
            )
        return options

    def apply_options(self, options: dict, n: int, q, qd, goal):
        """Sampled ``q, qd (n, 2N)`` and ``goal (n, G, 2)`` with the ``start``,
        ``start_velocity`` and ``goal`` options (and a fixed goal) applied; shapes and
        finiteness checked, nothing changed."""
        if "start" in options:
            start = self._one_per_instance("start", options["start"], self.position_shape, n)
            q = start.reshape(n, -1)
            qd = np.zeros_like(q)
            goal = self.goal_for_start(q, goal)
        if "start_velocity" in options:
            qd = self._one_per_instance(
                "start_velocity", options["start_velocity"], self.position_shape, n
            ).reshape(n, -1)
        if "goal" in options:
            goal = self._one_per_instance("goal", options["goal"], self.goal_shape, n)
        elif self.fixed_goal is not None:
            goal = np.broadcast_to(self.fixed_goal, (n, *self.goal_shape))
        return q, qd, np.asarray(goal, dtype=float).reshape(n, self.num_goals, 2)

    def check_state(self, index: np.ndarray, q, qd, goal, options: Mapping, **layout):
        """``ValueError`` naming the reset ``options`` given unless the tree is defined at the
        starts ``q, qd (n, 2N)`` with goals ``goal (n, G, 2)`` in instances ``index``: every
        coordinate and speed below ``ESCAPE``, V finite, the root metric nonsingular and the
        resolved acceleration finite.  Nothing changes (``layout``: per-instance map
        parameters of the candidate episodes, e.g. obstacles, see ``candidate_tree``).

        Returns ``(V, ev)``: V ``(n,)`` and the tree's evaluation under a zero action at the
        starts (time 0), which ``commit`` and ``reset_info`` take instead of computing them
        again."""
        given = [k for k in ("start", "start_velocity", "goal", *layout) if k in options]
        named = f"reset options {given}" if given else "the sampled start"
        if escaped_instances(q, qd).any():
            raise ValueError(f"{named}: positions and velocities must be below {ESCAPE:g}")
        tree = self.candidate_tree(index, goal, **layout)
        with np.errstate(all="ignore"):
            V = tree.lyapunov(q, qd)
            try:
                ev = tree.evaluate(q, qd, 0.0, {"goal": np.zeros(goal.shape)})
            except ValueError as error:  # SingularMetricError: resolve undefined there
                raise ValueError(
                    f"{named}: the start is outside the tree's domain ({error})"
                ) from None
        if not (np.isfinite(V).all() and np.isfinite(ev.a).all()):
            raise ValueError(f"{named}: V or the acceleration is not finite at the start")
        return V, ev

    def candidate_tree(self, index: np.ndarray, goal):
        """The task's tree restricted to instances ``index`` with goals ``goal (n, G, 2)``
        (a copy: the env's goals are left as they are)."""
        saved = self.task.goal[index].copy()
        try:
            self.task.goal[index] = goal
            return self.task.tree.take(np.asarray(index))
        finally:
            self.task.goal[index] = saved

    def commit(self, index: np.ndarray, q, qd, goal, heading=None, checked=None):
        """Start the checked episodes ``q, qd (n, 2N)``, ``goal (n, G, 2)`` (and, under the
        Robotarium profile, ``heading (n, N)``) in instances ``index``; ``checked``: what
        ``check_state`` returned for these very episodes (their V and start evaluation, then
        not computed again), or ``None``."""
        self.task.goal[index] = goal
        self._fresh = None
        if self.dynamics is not None:  # the tree sees the look-ahead points of the poses
            q = self.dynamics.reset(index, q, heading)
            checked = None  # the look-ahead points are not the checked starts
        self.q[index], self.qd[index] = q, qd
        self.t[index], self.steps[index] = 0.0, 0
        if checked is None:
            self.V[index] = self._subtree(index).lyapunov(q, qd)
        else:
            self.V[index] = checked[0]
            self._fresh = (np.array(index), checked[1])
        self.start_state[0][index], self.start_state[1][index] = q, qd
        self.start_state[2][index] = self.V[index]
        self.ready[index] = True
        if self._observed is not None:
            self._observed[index] = self.observe(index)
        if self.recorder is not None:
            self.recorder.reset(index, self.task.positions(q), self.V[index])

    @staticmethod
    def _draw(rng, draw, n: int):
        """``draw(rng, n)`` (arrays with a leading ``n`` axis, or a tuple of them) from one
        generator, or ``draw(g, 1)`` from each of a sequence of ``n``, concatenated."""
        if isinstance(rng, np.random.Generator):
            return draw(rng, n)
        parts = [draw(g, 1) for g in rng]
        if isinstance(parts[0], tuple):
            return tuple(np.concatenate(arrays) for arrays in zip(*parts))
        return np.concatenate(parts)

    def reset_info(self, index: np.ndarray) -> dict:
        """The ``info`` arrays of instances ``index`` at their current (start) state; the
        certificate is the tree's at that state under a zero action."""
        n = len(index)
        q, qd = self.q[index], self.qd[index]
        fresh = self._fresh
        if fresh is not None and np.array_equal(fresh[0], index):  # committed by reset
            ev = fresh[1]
        else:
            zero = {"goal": np.zeros((n, self.num_goals, 2))}
            ev = self._subtree(index).evaluate(q, qd, self.t[index], zero)
        if self.threaded_env_layer:  # per-instance state: q, q̇ and the task's arrays
            part = self.task.part(index)
            clear, success = part.clearance(q), part.success(q, qd)
        else:
            clear = self.task.clearance(self.q)[index]
            success = self.task.success(self.q, self.qd)[index]
        collision = clear <= 0.0
        info = self._state_info(q, qd, self.t[index], self.V[index])
        info.update(self._certificate(ev))
        info.update({key: np.zeros(n) for key in COST_KEYS})  # no step, no cost
        info.update(
            lyapunov_bound_integral=np.zeros(n),
            min_clearance=clear,
            collision=collision,
            is_success=success,
            substeps=np.zeros(n, dtype=np.int64),
            depth_limit_hit=np.zeros(n, bool),
        )
        if self.dynamics is not None:
            info.update(self.dynamics.reset_info(index, self.V[index]))
        return {k: info[k] for k in self.info_keys}

    def _subtree(self, index):
        """The task's tree restricted to instances ``index`` (the tree itself for all)."""
        if len(index) == self.batch:
            return self.task.tree
        return self.task.tree.take(np.asarray(index))

    # -- step -----------------------------------------------------------------------------
    def step(self, action: np.ndarray, restart: np.ndarray | None = None):
        """One control period of every instance with a checked action ``(B, G, 2)``.

        Returns ``(reward, terminated, truncated, info)`` as arrays ``(B,)`` and a dict of
        arrays. ``terminated``: goal reached, or a collision, or a robot past ``ESCAPE`` (both
        only possible without the projection); ``truncated``: ``max_episode_steps`` reached.
        Under the Robotarium profile the tree's step is the virtual one and the state after
        it is the one the testbed executes (``RobotariumDynamics.execute``).

        ``restart``: indices ``(m,)`` of finished instances that the caller resets right after
        this step (next-step autoreset).  Their last state may be a contact or a divergence
        that cannot be integrated, so they are integrated from their episode's start instead;
        whatever this step reports or leaves for them is meaningless until they are reset.

        Where the batch is integrated in parts (``threaded_env_layer``), the reward, the flags
        and ``info`` of each part are computed on its thread, the same numbers as on the whole
        batch, and with ``observes_in_parts`` its observations too (``observation``).
        """
        if not self.ready.all():
            raise RuntimeError("call reset() before step()")
        task = self.task
        q, qd, t, V = self.q, self.qd, self.t, self.V
        if self.steer_gain > 0:
            action = np.clip(self.steering() + action, -1.0, 1.0)
        if restart is not None and len(restart):
            q, qd, t, V = q.copy(), qd.copy(), t.copy(), V.copy()
            q[restart], qd[restart], V[restart] = (s[restart] for s in self.start_state)
            t[restart] = 0.0
        self._observed = self._fresh = None
        if self.dynamics is None and self.threaded_env_layer:
            joined = {}  # the parts' outcomes, each written into its rows

            def finish(part, r):
                if len(range(*part.indices(self.batch))) == self.batch:
                    return self.outcome(q, V, r)  # one part: observed with or after the commit
                view = self.part(part)
                out = view.outcome(q[part], V[part], r)
                made = "observation" in out  # by an outcome that observes (the 2D core's)
                if self.observes_in_parts and not made and out["finite"].all():  # else raises
                    view.q, view.qd, view.t, view.V = out["q"], out["qd"], out["t"], out["V"]
                    out["observation"] = view.observe()
                _write_rows(joined, out, part, self.batch)  # the rows of this part alone
                return None

            out = task.step(q, qd, t, action, lyapunov=V, finish=finish) or joined
        else:
            r, profile = task.step(q, qd, t, action, lyapunov=V), {}
            if self.dynamics is not None:
                r, profile = self.dynamics.execute(r)
            out = self.outcome(q, V, r, profile)
        if not out["finite"].all():
            bad = np.flatnonzero(~out["finite"])
            raise RuntimeError(
                f"the simulation left the finite numbers in instances "
                f"{bad.tolist()}; the state is unchanged"
            )
        self.q, self.qd, self.t, self.V = out["q"], out["qd"], out["t"], out["V"]
        self._observed = out.get("observation")
        if self.dynamics is not None:
            self.dynamics.commit(profile)
        self.steps += 1
        if self.max_episode_steps is None:
            truncated = np.zeros(self.batch, dtype=bool)
        else:
            truncated = self.steps >= self.max_episode_steps
        if self.recorder is not None:
            self.recorder.append(task.positions(self.q), self.V)
        info = out["info"]
        return out["reward"], out["terminated"], truncated, {k: info[k] for k in self.info_keys}

    #: Whether a part of the batch can run the env layer by itself (``outcome`` on ``part``):
    #: true where the per-instance state of the core and its task is ``q, q̇, t, V``, the step
    #: counters and ``task.instance_arrays``; a core with more (per-instance maps, fields)
    #: leaves it false, and its env layer runs on the whole batch after the simulation.  With
    #: it true, ``commit`` observes the reset instances, so a core that sets per-instance state
    #: after ``commit`` (the cluttered core's path fields) must leave it false.
    threaded_env_layer: bool = False
    #: Whether the caller takes the observations right after each ``step`` (``observation``),
    #: so that a step's parts observe their instances on their threads (the envs set it).
    observes_in_parts: bool = False
    _observed = None  # the observations a step's parts made (``observation``), or None
    _fresh = None  # (index, start evaluation) of the episodes reset last, till a step

    def part(self, index: slice) -> TaskCore:
        """A shallow copy of this core for the batch instances ``index`` (a slice): its
        state, views of this core's, and its task's ``part``; for ``outcome`` on a part."""
        view = object.__new__(type(self))  # a shallow copy (copy.copy, without its detours)
        view.__dict__.update(self.__dict__)
        view.task = self.task.part(index)
        view.batch = view.task.batch
        view.q, view.qd, view.t, view.V = (
            self.q[index],
            self.qd[index],
            self.t[index],
            self.V[index],
        )
        view.steps = self.steps[index]
        return view

    def outcome(self, q_prev, V_prev, r, profile=None) -> dict:
        """What a step ``r`` (``StepResult``) from ``q_prev (B, n)`` with V ``V_prev (B,)``
        gives this core's instances: ``finite`` ``(B,)`` (where the new state is finite:
        ``step`` raises unless everywhere), the new state (``q``, ``qd``, ``t``, ``V``),
        ``reward``, ``terminated`` and ``info`` (with the Robotarium ``profile``'s entries);
        a core may add the observations at the new state (``"observation"``, where
        ``observes_in_parts``).  Nothing of this core changes."""
        if (
            np.isfinite(r.q).all()
            and np.isfinite(r.qd).all()
            and np.isfinite(r.lyapunov_after).all()
        ):
            finite = np.ones(len(r.q), dtype=bool)  # the common case, without per-row loops
        else:
            finite = (
                np.isfinite(r.q).all(1) & np.isfinite(r.qd).all(1) & np.isfinite(r.lyapunov_after)
            )
        quiet = np.errstate(all="ignore") if not finite.all() else contextlib.nullcontext()
        with quiet:  # not finite: step raises, whatever the numbers here
            return self._outcome(q_prev, V_prev, r, profile or {}, finite)

    def _outcome(self, q_prev, V_prev, r, profile, finite) -> dict:
        task = self.task
        success = task.success(r.q, r.qd)
        reward = self.reward(q_prev, r.q, success)
        collision = r.min_clearance <= 0.0
        # only an uncertified controller gets here: a near-contact fling sent a robot off
        escaped = escaped_instances(r.q, r.qd)
        t, V = np.array(r.t, dtype=float), r.lyapunov_after
        info = self._state_info(r.q, r.qd, t, V)
        info.update(self._certificate(r.start))
        info.update(self._step_record(r, collision, success))
        info.update(safety_cost(lyapunov_rose(V_prev, V), r.min_clearance, self.cost_margin))
        info.update(profile)
        terminated = success | collision | escaped
        return dict(
            finite=finite, q=r.q, qd=r.qd, t=t, V=V, reward=reward, terminated=terminated, info=info
        )

    def observation(self) -> np.ndarray:
        """Observations ``(B, obs_dim)`` float32 of every instance at the current state:
        those the last ``step`` made in its parts (``observes_in_parts``; kept current by
        ``commit`` since), else ``observe()``; handed over, not kept."""
        obs, self._observed = self._observed, None
        return self.observe() if obs is None else obs

    # -- info pieces ----------------------------------------------------------------------
    def _state_info(self, q, qd, t, V) -> dict:
        n = q.shape[0]
        return dict(
            position=q.reshape(n, *self.position_shape).copy(),
            velocity=qd.reshape(n, *self.position_shape).copy(),
            time=np.array(t, dtype=float),
            lyapunov=np.array(V, dtype=float),
        )

    @staticmethod
    def _step_record(r, collision: np.ndarray, success: np.ndarray) -> dict:
        """The info entries of a step ``r`` (``StepResult``) beyond the state and the
        certificate: its bound integral, smallest clearance, substeps and depth-limit flags,
        with the step's ``collision`` and ``success`` ``(B,)`` flags."""
        return dict(
            lyapunov_bound_integral=np.array(r.bound_integral, dtype=float),
            min_clearance=np.array(r.min_clearance, dtype=float),
            collision=collision,
            is_success=success,
            substeps=np.asarray(r.substeps, dtype=np.int64),
            depth_limit_hit=np.asarray(r.depth_limit_hit, dtype=bool),
        )

    def _certificate(self, ev) -> dict:
        goal = ev.leaves["goal"]
        n = goal.f.shape[0]
        return dict(
            lyapunov_rate=np.array(ev.vdot, dtype=float),
            lyapunov_rate_bound=np.array(ev.bound, dtype=float),
            clf_active=np.asarray(goal.clf.active).any(axis=1) & self.task.projection,
            nominal_force=np.array(goal.clf.nominal).reshape(n, *self.goal_shape),
            projected_force=np.array(goal.f).reshape(n, *self.goal_shape),
        )

    @staticmethod
    def time_features(t: np.ndarray) -> np.ndarray:
        """``(sin(t/4), cos(t/4))`` ``(n, 2)``: the phase of the sinusoidal nominal."""
        return time_features(t)


def _write_rows(into: dict, values: dict, rows: slice, B: int) -> None:
    """Write the arrays of ``values`` (nested dicts too) into the ``rows`` of the ``(B, ...)``
    arrays of ``into``, made on first use with each value's dtype and trailing shape."""
    for key, value in values.items():
        if isinstance(value, dict):
            _write_rows(into.setdefault(key, {}), value, rows, B)
            continue
        out = into.get(key)
        if out is None:  # setdefault is atomic: a part that lost the race writes the winner's
            out = into.setdefault(key, np.empty((B, *value.shape[1:]), dtype=value.dtype))
        out[rows] = value


def single_info(info: dict, i: int = 0) -> dict:
    """Instance ``i`` of batched ``info`` arrays, as the single env reports it (plain Python
    ``float``/``bool``/``int`` for scalars, fresh float64 arrays for vectors)."""
    out = {}
    for key, value in info.items():
        v = value[i]
        if isinstance(v, np.ndarray):
            out[key] = v.copy()
        elif isinstance(v, np.bool_):
            out[key] = bool(v)
        elif isinstance(v, np.integer):
            out[key] = int(v)
        else:
            out[key] = float(v)
    return out
