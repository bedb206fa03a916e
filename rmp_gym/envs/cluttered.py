"""``rmp_gym/ClutteredGoalReaching2D-v0``: one planar robot crosses a field of K obstacles."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..tasks import ClutteredGoalReaching2D, ClutteredParams
from .base import RMPEnv, RMPVectorEnv
from .core import RESET_OPTIONS, TaskCore, keeps_generators, positive_number
from .path_distance import PathDistance, steer_towards
from .reward import progress_and_time
from .scene import Scene

#: The robot is a point; frames draw it with this radius (m).
DRAWN_ROBOT_RADIUS = 0.12
#: the frames an action may be given in (see ``ClutteredGoalReaching2DEnv``); ``"route"`` is
#: the route-level action: which path field the steering follows, and a turn off it
ACTION_FRAMES = ("world", "velocity", "route")
#: the route action's path fields without ``route_clearances``: their clearances (m)
ROUTE_CLEARANCES = (0.2, 0.3, 0.5)
#: the route action's largest turn of the followed direction (rad), at ``a[1] = ±1``
ROUTE_TURN = np.pi / 3
#: the frames of the observation's relative vectors
OBSERVATION_FRAMES = ("world", "goal", "velocity")


def _choice(name: str, value, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value


def _rotate(v: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Vectors ``v`` ``(B, ..., 2)`` rotated by the angles whose cosine and sine are ``c``,
    ``s`` ``(B,)``."""
    c = c.reshape((-1,) + (1,) * (v.ndim - 2))
    s = s.reshape(c.shape)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def _direction(v: np.ndarray, fallback: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cosine and sine ``(B,)`` of the direction of ``v`` ``(B, 2)``; ``fallback``'s where
    ``v`` is zero."""
    v = np.where((np.abs(v) > 0).any(axis=1, keepdims=True), v, fallback)
    n = np.linalg.norm(v, axis=1)
    return v[:, 0] / n, v[:, 1] / n


def _clearances(value) -> tuple[float, ...]:
    """``route_clearances`` as a tuple of increasing positive floats, else ``ValueError``."""
    try:
        values = tuple(value)
    except TypeError:
        raise ValueError(
            f"route_clearances must be a sequence of positive numbers, got {value!r}"
        ) from None
    if not values:
        raise ValueError("route_clearances must hold at least one clearance, got none")
    values = tuple(positive_number("route_clearances", v) for v in values)
    if any(b <= a for a, b in zip(values, values[1:])):
        raise ValueError(f"route_clearances must be strictly increasing, got {value!r}")
    return values


def _count(name: str, value, low: int) -> int:
    """``value`` as an int ≥ ``low``, else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ValueError(f"{name} must be an integer ≥ {low}, got {value!r}")
    return int(value)


class ClutteredCore(TaskCore):
    """Observation, scene and the ``obstacles`` reset option of the cluttered task."""

    task_class = ClutteredGoalReaching2D
    params_class = ClutteredParams
    reset_options = RESET_OPTIONS + ("obstacles",)

    def __init__(
        self,
        batch,
        *,
        num_obstacles: int | None = None,
        num_nearest: int | None = None,
        action_frame: str = "world",
        observation_frame: str = "world",
        path_clearance: float = 0.0,
        path_observation: bool = False,
        route_clearances=None,
        params=None,
        **kwargs,
    ):
        self.action_frame = _choice("action_frame", action_frame, ACTION_FRAMES)
        if route_clearances is not None and self.action_frame != "route":
            raise ValueError(
                f"route_clearances needs action_frame='route', got {self.action_frame!r}"
            )
        if self.action_frame == "route":
            route_clearances = _clearances(
                ROUTE_CLEARANCES if route_clearances is None else route_clearances
            )
            if not positive_number("steer_gain", kwargs.get("steer_gain", 0.0), zero=True) > 0:
                raise ValueError("action_frame='route' needs a steer_gain > 0 (it steers)")
        self.route_clearances = route_clearances or ()
        self.observation_frame = _choice("observation_frame", observation_frame, OBSERVATION_FRAMES)
        path_clearance = positive_number("path_clearance", path_clearance, zero=True)
        if path_observation and not (path_clearance > 0 or self.action_frame == "route"):
            raise ValueError(
                "path_observation needs a path_clearance > 0 or action_frame='route' (a path field)"
            )
        self.path_observation = bool(path_observation)
        params = self.make_params(params)
        if num_obstacles is not None:
            params = replace(params, num_obstacles=_count("num_obstacles", num_obstacles, 1))
        K = params.num_obstacles
        if num_nearest is None:
            num_nearest = min(4, K)
        self.num_nearest = _count("num_nearest", num_nearest, 0)
        if self.num_nearest > K:
            raise ValueError(f"num_nearest must be at most num_obstacles = {K}, got {num_nearest}")
        goal = np.asarray(kwargs.get("goal"), dtype=float)
        if goal.shape == (2,) and np.isfinite(goal).all():  # the first layout keeps clear of it
            params = replace(params, goal=tuple(goal.tolist()))
        super().__init__(batch, params=params, **kwargs)
        self.path_distance = (
            PathDistance(self.batch, params.arena, path_clearance) if path_clearance > 0 else None
        )
        #: the route action's path fields, one per route clearance (the reward's where equal)
        self.routes = tuple(
            self.path_distance
            if self.path_distance is not None and c == path_clearance
            else PathDistance(self.batch, params.arena, c)
            for c in self.route_clearances
        )

    # -- reward ---------------------------------------------------------------------------
    def shaping(self, q_prev, q):
        """As ``TaskCore.shaping``, with the path distance for ``d`` where the reward asks."""
        if self.path_distance is None:
            return super().shaping(q_prev, q)
        d_prev, d = self.path_distance(q_prev), self.path_distance(q)
        return progress_and_time(self.reward_params, d_prev, d)

    def path_directions(self, index=None):
        """As ``TaskCore.path_directions``, along the path field where there is one."""
        if self.path_distance is None:
            return super().path_directions(index)
        index = slice(None) if index is None else index
        return self.path_distance.descent(self.q[index], index)[:, None]

    # -- observation ----------------------------------------------------------------------
    def observation_bounds(self):
        k, r = self.num_nearest, self.params.radius_range[1]
        inf = np.full(6, np.inf)
        near = np.tile([np.inf, np.inf, r], k)  # relative centre, surface distance ≥ −radius
        low = np.concatenate([-inf, -near, np.full(4, -np.inf), [-1.0, -1.0]])
        high = np.concatenate([inf, np.full(3 * k, np.inf), np.full(4, np.inf), [1.0, 1.0]])
        if self.path_observation:  # per observed field: path length ≥ 0, its unit direction
            n = len(self.route_clearances) or 1  # see observed_fields
            low = np.append(low, np.tile([0.0, -1.0, -1.0], n))
            high = np.append(high, np.tile([np.inf, 1.0, 1.0], n))
        return low, high

    def observed_fields(self) -> tuple[PathDistance, ...]:
        """The path fields that ``path_observation`` shows: the route action's (one per route
        clearance) or else the reward's."""
        return self.routes or (self.path_distance,)

    def observe(self, index=None):
        index = slice(None) if index is None else index
        q, qd, t = self.q[index], self.qd[index], self.t[index]
        layout = self.task.obstacles[index]
        to_goal = self.task.goal[index][:, 0] - q
        to_center = layout[..., :2] - q[:, None]
        surface = np.linalg.norm(to_center, axis=2) - layout[..., 2]
        order = np.argsort(surface, axis=1, kind="stable")[:, : self.num_nearest]
        rows = np.arange(len(q))[:, None]
        near = np.concatenate([to_center[rows, order], surface[rows, order, None]], axis=2)
        a = self.params.arena
        walls = np.concatenate([q + a, a - q], axis=1)  # to the walls at −a (x, y), +a (x, y)
        path = []
        if self.path_observation:
            fields = self.observed_fields()
            lengths = np.stack([f(q, index) for f in fields], axis=1)
            path = [lengths, np.stack([f.descent(q, index) for f in fields], axis=1)]
        if self.observation_frame != "world":  # x along goal − position (or ż), y to its left
            c, s = _direction(to_goal, np.array([1.0, 0.0]))
            if self.observation_frame == "velocity":  # at rest: the goal frame
                c, s = _direction(qd, np.stack([c, s], axis=1))
            qd = _rotate(qd, c, -s)
            near[..., :2] = _rotate(near[..., :2], c, -s)
            if path:
                path[1] = _rotate(path[1], c, -s)
        if path:  # (length, direction) per field
            path = [np.concatenate([path[0][..., None], path[1]], axis=2).reshape(len(q), -1)]
        parts = [q, to_goal, qd, near.reshape(len(q), -1), walls, self.time_features(t), *path]
        return np.concatenate(parts, axis=1).astype(np.float32)

    def scene(self, i):
        a = self.params.arena
        return Scene(
            limits=((-a - 0.5, a + 0.5), (-a - 0.5, a + 0.5)),
            box=((-a, a), (-a, a)),
            walls=True,
            obstacles=tuple(((x, y), r) for x, y, r in self.task.obstacles[i].tolist()),
            robot_radius=DRAWN_ROBOT_RADIUS,
            goal_robots=(0,),
            title="ClutteredGoalReaching2D",
        )

    # -- actions ----------------------------------------------------------------------------
    def step(self, action, restart=None):
        """As ``TaskCore.step``; an action in the velocity frame (``(along, left)`` of the
        velocity at the start of the period) is turned into the world frame first and held,
        as a world-frame action is, over the period; a route action ``(B, 1, 2)`` is replaced
        by the steering along the route it picks (``route_steering``), held likewise."""
        if self.action_frame == "velocity":
            c, s = _direction(self.qd, np.array([1.0, 0.0]))  # at rest the gate is closed
            action = _rotate(action, c, s)
        elif self.action_frame == "route":
            action = self.route_steering(action)
        return super().step(action, restart)

    def steering(self):
        """As ``TaskCore.steering``; none added with the route action, which is the
        steering itself (``route_steering``)."""
        if self.action_frame == "route":
            return np.zeros((self.batch, 1, 2))
        return super().steering()

    def route_index(self, action: np.ndarray) -> np.ndarray:
        """The route field ``(B,)`` (an index into ``route_clearances``) that route actions
        ``(B, 1, 2)`` pick: ``a[0]`` in ``[-1, 1]`` cut into as many equal bins as there are
        fields, narrowest clearance first (a zero action picks the middle one)."""
        n = len(self.routes)
        return np.minimum(np.floor((action[:, 0, 0] + 1.0) / 2.0 * n).astype(int), n - 1)

    def route_directions(self, action: np.ndarray) -> np.ndarray:
        """The unit directions ``(B, 1, 2)`` that route actions ``(B, 1, 2)`` steer towards:
        the descent of the picked field (``route_index``) turned left by
        ``a[1] · ROUTE_TURN``."""
        k = self.route_index(action)
        u = np.zeros((self.batch, 2))
        for i, field in enumerate(self.routes):
            picked = np.flatnonzero(k == i)
            if picked.size:
                u[picked] = field.descent(self.q[picked], picked)
        turn = ROUTE_TURN * action[:, 0, 1]
        return _rotate(u, np.cos(turn), np.sin(turn))[:, None]

    def route_steering(self, action: np.ndarray) -> np.ndarray:
        """The world-frame action ``(B, 1, 2)`` of route actions ``(B, 1, 2)``: the steering
        heuristic (``steer_towards``, gain ``steer_gain``) towards ``route_directions``; only
        across the velocity, where the CLF leaves the nominal free."""
        return steer_towards(self.route_directions(action), self.qd[:, None], self.steer_gain)

    # -- reset ----------------------------------------------------------------------------
    def _episodes(self, rng, n: int, given: dict, layout):
        """``(layout, q, qd, goal)`` of ``n`` episodes from one generator: the layout given or
        sampled clear of the given start and goal (checked against it), then the starts and
        goals not given, sampled in it with their segment blocked."""
        if layout is None:
            points = np.stack(list(given.values()), axis=1) if given else None
            layout = self.task.sample_layouts(rng, n, points)
        zero = np.zeros((n, 2))
        if "start" in given:
            self.task.check_start(given["start"], zero, layout)
        if "goal" in given:
            self.task.check_goal(given["goal"], layout)
        episode = self.task.sample_episodes(rng, layout, given.get("start"), given.get("goal"))
        return (layout, *episode)

    def option_shape(self, key):
        if key == "obstacles":
            return (self.task.num_obstacles, 3)
        return super().option_shape(key)

    def candidate_tree(self, index, goal, obstacles):
        """As ``TaskCore.candidate_tree``, with the obstacles ``(n, K, 3)`` of the candidate
        layouts (the env's are left as they are)."""
        saved = self.task.obstacles[index].copy()
        try:
            self.task.obstacles[index] = obstacles
            return super().candidate_tree(index, goal)
        finally:
            self.task.obstacles[index] = saved

    @keeps_generators
    def reset(self, rng, index, options):
        """As ``TaskCore.reset``, with a new obstacle layout per reset instance: sampled to
        keep clear of a given start and goal, or ``options["obstacles"]`` (``(K, 3)`` rows
        ``(x, y, radius)``, or one such array per reset instance).  Starts and goals not
        given are sampled in the new layout with their segment blocked.  Everything is
        checked before anything changes."""
        options = self.check_option_names(options)
        n = len(index)
        if n == 0:
            return
        given = {
            key: self._one_per_instance(key, options[key], (2,), n)
            for key in ("start", "goal")
            if key in options
        }
        if "goal" not in given and self.fixed_goal is not None:
            given["goal"] = np.broadcast_to(self.fixed_goal, (n, 2))
        layout = None
        if "obstacles" in options:
            shape = self.option_shape("obstacles")
            layout = self._one_per_instance("obstacles", options["obstacles"], shape, n)
            layout = self.task.check_layout(layout)
        if isinstance(rng, np.random.Generator):
            layout, q, qd, goal = self._episodes(rng, n, given, layout)
        else:  # one generator per instance: each draws its episode as a batch of one
            parts = [
                self._episodes(
                    g,
                    1,
                    {k: v[i : i + 1] for k, v in given.items()},
                    None if layout is None else layout[i : i + 1],
                )
                for i, g in enumerate(rng)
            ]
            layout, q, qd, goal = (np.concatenate(x) for x in zip(*parts))
        q, qd, goal = self.apply_options(options, n, q, qd, goal)
        self.task.check_start(q, qd, layout)
        self.task.check_goal(goal, layout)
        checked = self.check_state(index, q, qd, goal, options, obstacles=layout)
        self.task.set_layout(layout, index)
        self.commit(index, q, qd, goal, checked=checked)
        for field in {id(f): f for f in (self.path_distance, *self.routes) if f}.values():
            field.set(index, layout, self.task.goal[index][:, 0])


class ClutteredGoalReaching2DEnv(RMPEnv):
    """The cluttered goal-reaching environment.

    ## Description

    One planar double-integrator robot must cross a field of K circular obstacles (keyword
    ``num_obstacles``, default 10, radii uniform in ``[0.6, 1.3]``) to a goal, inside an arena
    ``[-5, 5]²`` whose walls are barrier leaves too, so that it can neither leave nor go
    around the whole field. Every episode has a new random layout, and the straight segment
    from start to goal is always blocked by an obstacle. The tree: a goal leaf, one
    collision-avoidance leaf of K blocks over one batched map of per-instance centres and
    radii, and one wall leaf. The policy's action shapes the goal leaf's *nominal
    controller*, which RMPflow-CLF projects onto its CLF half-space: whatever the policy does,
    ``V`` never increases and the robot never touches an obstacle or a wall. Since ``V``
    cannot rise, a robot that comes to rest in a local minimum of the root potential (a
    pocket between obstacles, or between an obstacle and a wall) stays there, with any
    policy (the action is gated by the speed): a good nominal must not enter such traps.
    docs/cluttered.md measures how often the paper's nominals do.

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the action ``a`` of the goal leaf, held over the control
    period ``dt``; ``f_d = f_base(z, ż, t) + γ(‖ż‖) · M · (action_scale · a)`` with
    ``γ(s) = min(s / v_ref, 1)``; out-of-range actions are clipped, NaN raises ``ValueError``.

    With ``action_frame="route"`` the two entries choose a route instead, and the goal leaf's
    action is the path-steering heuristic along it (``steer_gain`` > 0): ``a[0]`` picks one of
    the path fields of ``route_clearances`` (default 0.2, 0.3, 0.5 m; ``[-1, 1]`` cut into
    equal bins, narrowest first, so that a zero action picks the middle one), ``a[1]`` turns
    the direction in which that field falls by ``a[1] · 60°`` to the left, and the action
    applied is ``clip(steer_gain · (u − (u·v̂) v̂))`` for that direction ``u``. It only ever
    acts across the velocity, the one part of the nominal that the CLF leaves free: none of
    it is cut by the projection, which still acts on the goal leaf's nominal as for any other
    action. A world- or velocity-frame action spends most of its size along the velocity,
    where the potential nominal already sits on the CLF's boundary and the projection removes
    everything but braking; the route action spends none there (docs/cluttered.md, "The route
    action"). With the default clearances and ``path_clearance=0.3``, a zero route action is
    exactly ``path-steer``.

    ## Observation Space

    ``Box(float32, (12 + 3k,))`` (``15 + 3k`` with ``path_observation``, ``12 + 3k + 3m``
    with it and the route action's m fields), k = ``num_nearest``
    (default ``min(4, K)``), task units (m, m/s); with ``observation_frame="goal"``
    (``"velocity"``) the velocity, the obstacles' relative centres and the path direction in
    the goal (velocity) frame:

    | index | observation | min | max |
    |---|---|---|---|
    | 0–1 | position | -inf | inf |
    | 2–3 | goal − position | -inf | inf |
    | 4–5 | velocity | -inf | inf |
    | 6 + 3j, 7 + 3j | centre − position of the j-th nearest obstacle (by surface) | -inf | inf |
    | 8 + 3j | distance to its surface | −max radius | inf |
    | 6+3k … 9+3k | distance to the walls at x = −5, y = −5, x = 5, y = 5 | -inf | inf |
    | 10+3k, 11+3k | sin(t/4), cos(t/4) (the phase of the sinusoidal nominal) | -1 | 1 |
    | 12+3k | path length to the goal (only with ``path_observation``) | 0 | inf |
    | 13+3k, 14+3k | unit direction in which it falls (ditto) | -1 | 1 |
    | 12+3k+3j … 14+3k+3j | route action: j-th route field's length, direction | 0, -1 | inf, 1 |

    ## Rewards

    ``progress · (d_prev − d) − time_cost + success_bonus · success``, ``d`` the distance to
    the goal (defaults 1, 0.01, 5; keyword ``reward``: a ``rmp_gym.envs.RewardParams`` or a
    mapping of its fields). With ``path_clearance > 0``, ``d`` is the length of the shortest
    path to the goal that keeps that clearance from every surface (gaps narrower than twice
    it count as closed; ``rmp_gym.envs.path_distance``).

    ## Cost

    ``info["cost"]``, the safe-RL cost of the step: ``cost_collision`` (contact with an
    obstacle or a wall; ends the episode) + ``cost_near_miss`` (clearance under
    ``cost_margin`` = 0.1 without contact) + ``cost_lyapunov`` (V rose past its tolerance),
    each 0 or 1 and in ``info`` too (0 at reset).

    ## Starting State

    With ``self.np_random``: a layout (obstacles at least 0.3 apart and from the walls, so
    the free space is connected), then start and goal uniform in the arena, at least 0.4
    from every obstacle and wall, at least 4 apart, the segment between them crossing an
    obstacle; start velocity uniform in ``[-0.5, 0.5]²``. ``reset(options=...)`` may set
    ``"obstacles"`` ``(K, 3)`` (rows ``x, y, radius``: a fixed layout), ``"start"`` ``(2,)``
    (zero velocity unless ``"start_velocity"`` ``(2,)`` is given) and ``"goal"`` ``(2,)``; a
    sampled layout keeps clear of a given start and goal. A layout that overlaps the start or
    goal, a non-positive radius, a wrong shape, a non-finite value, a position or speed of
    10⁶ or more, or a start where the tree is undefined raises ``ValueError`` and changes
    nothing. ``num_obstacles`` that do not fit in the arena raise ``ValueError`` at
    construction, stating how many do.

    ## Episode End

    Terminates when the robot is within 0.1 of the goal and slower than 0.5
    (``info["is_success"]``), or on a collision or a coordinate or speed past 10⁶ (both only
    possible with ``projection=False``). Truncates after 1200 steps (60 s at ``dt = 0.05``).

    ## Arguments

    - ``num_obstacles``: K ≥ 1 (default 10); ``num_nearest``: k ≤ K obstacles observed.
    - ``action_frame``: ``"world"`` (default), ``"velocity"``: the action is
      ``(along, left)`` of the velocity at the start of the control period (at rest, of the
      x axis), so that steering and braking are separate coordinates; or ``"route"``: the
      action picks the path field that the steering heuristic follows and a turn off it
      (see Action Space; needs ``steer_gain > 0``).
    - ``route_clearances``: with ``action_frame="route"`` only, the clearances (m, strictly
      increasing, each > 0) of the route action's path fields (default ``(0.2, 0.3, 0.5)``);
      with ``path_observation`` every one of them is observed.
    - ``observation_frame``: ``"world"`` (default), ``"goal"`` or ``"velocity"``: the
      velocity, the obstacles' relative centres and the path direction are given in the
      frame whose x axis points at the goal (or along the velocity; at rest, at the goal);
      position, goal offset, distances and walls stay in the world frame.
    - ``reward``: a ``rmp_gym.envs.RewardParams`` (the reward's weights).
    - ``path_clearance``: ``0`` (default) or the clearance (m) of the shortest-path field
      that the reward's progress then reads.
    - ``path_observation``: append that field's value at the robot and the unit direction in
      which it falls (3 entries; needs ``path_clearance > 0``); with the route action, those
      of every route field instead (3 per field).
    - ``steer_gain``: ``0`` (default) or the gain of the path-steering heuristic added to the
      (world-frame) action before it is clipped (``TaskCore``; along the path field where
      ``path_clearance > 0``, else straight at the goal).
    - ``nominal``: ``"potential"`` (default), ``"spiral"``, ``"sinusoidal"`` or ``"gds"``.
    - ``action_scale``: acceleration authority per unit action above ``v_ref`` (default 5),
      at most ``0.2 · v_ref · 2^max_depth / dt``
      (1024 at the default ``dt``;
      ``ValueError`` beyond it: step control could not resolve it, docs/design.md §3.6).
    - ``projection``: ``True`` (default); ``False`` is the unfiltered baseline.
    - ``dt``: control period in seconds (default 0.05).
    - ``goal``: a fixed goal ``(2,)`` for every episode (layouts keep clear of it).
    - ``params``: a ``rmp_gym.tasks.ClutteredParams`` for everything else (radius range,
      arena, gaps, leaves, sampling).
    - ``render_mode``: ``None`` or ``"rgb_array"``.
    """

    core_class = ClutteredCore


class ClutteredGoalReaching2DVectorEnv(RMPVectorEnv):
    """``num_envs`` instances of ``ClutteredGoalReaching2DEnv`` in one batched simulation,
    each with its own obstacle layout.

    Made by ``gymnasium.make_vec("rmp_gym/ClutteredGoalReaching2D-v0", num_envs=B)``; same
    arguments, spaces, rewards and ``info`` keys as the single env (batched, Gymnasium's
    vector ``info`` format), same-step autoreset (a reset instance gets a new layout), and it
    truncates after ``max_episode_steps`` (default 1200) itself. ``reset(options=...)`` takes
    ``"obstacles"`` of shape ``(K, 3)`` (every reset instance) or ``(num_envs, K, 3)``.
    """

    core_class = ClutteredCore
