"""The per-agent view of a team task core: observations, rewards and infos per agent.

The agents are the robots that own a goal leaf (``task.goal_robots``, in goal-block order):
every robot of the multi-robot tasks, the leader alone in the formation.  Agent i's action
``(2,)`` shapes its own goal leaf's nominal controller; the core steps the whole team as one
RMP-tree, so the certificate holds whatever each agent does.  The per-agent observation has
a fixed size, independent of the team size N (task units):

| entries | observation |
|---|---|
| 0–1 | own goal − own position |
| 2–3 | own velocity |
| 4 + 5j … 8 + 5j | neighbour j (k nearest first): p_j − p_i, v_j − v_i, present |
| 4 + 5k + 4l … 7 + 5k + 4l | obstacle l (m nearest first): c_l − p_i, surface distance, present |
| 4 + 5k + 4m … 5 + 5k + 4m | (m > 0 only) the way around the obstacles (see below) |
| last two | sin(t/4), cos(t/4) (the phase of the sinusoidal nominal) |

The obstacle block (m = ``num_obstacles``) is there by default only where the task has static
obstacles (the crowd's pillars: fixed in the world, so a translation-invariant observation
could not see them otherwise); elsewhere m = 0 and the observation is the 26 entries of
``multi_robot_v0``.  An obstacle's surface distance is ``‖c − p‖ − (radius + R/2)``, the gap
between the robot's disc and the obstacle (0 at contact; what its collision leaf keeps
positive), and "nearest" means smallest surface distance.  Fewer than k other robots or m
obstacles are padded with zeros and ``present = 0``.  With obstacles (m > 0) two entries
give the unit direction in which the agent's own goal distance falls fastest
(``task.goal_directions``): in the crowd, the way around the pillars' disc; without
obstacles it would repeat the goal offset's direction and is left out.

The reward of agent i is ``progress · (d_prev,i − d_i) − time_cost + team_shaping +
success_bonus · team_success``: its own progress (``d_i`` as the single env's reward
measures it, ``task.goal_distances``: around the pillars' disc in the crowd), the time cost,
the team's shaping terms (``TaskCore.team_shaping``: the formation's edge-length error) and
a success term shared by the team.
"""

from __future__ import annotations

import numpy as np
from gymnasium.envs.registration import load_env_creator

from ..envs.core import INFO_KEYS
from ..envs.reward import progress_and_time
from ..registry import ENVS

#: Per-neighbour entries: relative position, relative velocity, present.
NEIGHBOUR_SIZE = 5
#: Per-obstacle entries: centre − own position, surface distance, present.
OBSTACLE_SIZE = 4
#: Neighbours each agent observes, whatever the team size.
NUM_NEIGHBOURS = 4
#: Obstacles each agent observes where the task has static obstacles (the crowd has 4).
NUM_OBSTACLES = 4
#: Info keys of the agent's own robot; every other key of ``INFO_KEYS`` is the team's value.
OWN_KEYS = ("position", "velocity", "clf_active", "nominal_force", "projected_force")
TEAM_KEYS = tuple(k for k in INFO_KEYS if k not in OWN_KEYS)


def registered_core(env_id: str, kwargs: dict) -> tuple[type, int, dict]:
    """The ``TaskCore`` class of a registered id, its time limit and its keywords: the id's
    registered ones with ``kwargs`` on top (``max_episode_steps`` among them overrides the
    id's time limit)."""
    record = ENVS[env_id]
    kwargs = {**record.kwargs, **kwargs}
    steps = kwargs.pop("max_episode_steps", record.max_episode_steps)
    return load_env_creator(record.env).core_class, steps, kwargs


def obstacle_discs(task) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``(O, 2)`` and reaches ``(O,)`` (radius + R/2: the smallest centre-to-centre
    distance of a robot) of the task's static obstacles; ``O = 0`` for a task without any."""
    params = task.params
    if not getattr(params, "obstacles", ()):
        return np.zeros((0, 2)), np.zeros(0)
    return params.obstacle_centers, params.obstacle_distances


def _count(name: str, value) -> int:
    """``value`` as an int if it is an integer ≥ 0, else ``ValueError``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise ValueError(f"{name} must be an integer ≥ 0, got {value!r}")
    return int(value)


def view_sizes(task, num_neighbours=NUM_NEIGHBOURS, num_obstacles=None) -> tuple[int, int]:
    """The checked ``(k, m)`` of the per-agent view of ``task``; ``num_obstacles=None``:
    ``NUM_OBSTACLES`` where the task has static obstacles, else 0."""
    if num_obstacles is None:
        num_obstacles = NUM_OBSTACLES if len(obstacle_discs(task)[0]) else 0
    return _count("num_neighbours", num_neighbours), _count("num_obstacles", num_obstacles)


def observation_size(k: int, m: int = 0) -> int:
    """Entries of one agent's observation with ``k`` neighbours and ``m`` obstacles."""
    return 4 + NEIGHBOUR_SIZE * k + OBSTACLE_SIZE * m + (2 if m else 0) + 2


def agent_observations(core, k: int, index=None, m: int = 0) -> np.ndarray:
    """Observations ``(n, A, 4 + 5k + 4m + 2)`` float32 of instances ``index`` of ``core``
    (a team ``TaskCore``), one row per agent (``task.goal_robots``)."""
    index = slice(None) if index is None else index
    task = core.task
    robots = np.asarray(task.goal_robots)
    p, v = task.positions(core.q[index]), task.positions(core.qd[index])
    n, A = p.shape[0], len(robots)
    own_p = p[:, robots]
    own = np.concatenate([task.goal[index] - own_p, v[:, robots]], axis=2)
    time = np.broadcast_to(core.time_features(core.t[index])[:, None, :], (n, A, 2))
    blocks = [own, neighbour_block(p, v, robots, k), obstacle_block(task, own_p, m)]
    if m:  # the way around the obstacles (without any: the goal offset's direction)
        blocks.append(task.goal_directions(core.q[index]))
    blocks.append(time)
    return np.concatenate(blocks, axis=2).astype(np.float32)


def neighbour_block(p: np.ndarray, v: np.ndarray, robots: np.ndarray, k: int) -> np.ndarray:
    """The k nearest other robots of each agent, ``(n, A, 5k)``: ``p_j − p_i``, ``v_j − v_i``,
    present, nearest first, from positions and velocities ``(n, N, 2)`` and the agents'
    robots ``(A,)``."""
    n, N = p.shape[:2]
    A = len(robots)
    out = np.zeros((n, A, k, NEIGHBOUR_SIZE))
    m = min(k, N - 1)
    if m:
        rel = p[:, None, :, :] - p[:, robots, None, :]  # [b, a, j] = p_j − p_robots[a]
        d2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
        d2[:, np.arange(A), robots] = np.inf
        nearest = np.argsort(d2, axis=2, kind="stable")[:, :, :m]
        rows = np.arange(n)[:, None, None]
        out[:, :, :m, 0:2] = p[rows, nearest] - p[:, robots, None]
        out[:, :, :m, 2:4] = v[rows, nearest] - v[:, robots, None]
        out[:, :, :m, 4] = 1.0
    return out.reshape(n, A, -1)


def obstacle_block(task, own_p: np.ndarray, m: int) -> np.ndarray:
    """The m nearest static obstacles of each agent at ``own_p`` ``(n, A, 2)``, ``(n, A,
    4m)``: centre − own position, surface distance, present, smallest surface distance
    first."""
    n, A = own_p.shape[:2]
    out = np.zeros((n, A, m, OBSTACLE_SIZE))
    centres, reach = obstacle_discs(task)
    j = min(m, len(centres))
    if j:
        rel = centres - own_p[:, :, None, :]  # (n, A, O, 2)
        gap = np.linalg.norm(rel, axis=3) - reach
        nearest = np.argsort(gap, axis=2, kind="stable")[:, :, :j]
        out[:, :, :j, 0:2] = np.take_along_axis(rel, nearest[..., None], axis=2)
        out[:, :, :j, 2] = np.take_along_axis(gap, nearest, axis=2)
        out[:, :, :j, 3] = 1.0
    return out.reshape(n, A, -1)


def agent_rewards(core, q_prev: np.ndarray, q: np.ndarray, success: np.ndarray) -> np.ndarray:
    """Per-agent rewards ``(B, A)`` of the step ``q_prev → q`` (``success (B,)``: the team's).
    With one agent (the formation's leader) this is the single env's reward."""
    r = core.reward_params
    own = progress_and_time(r, core.task.goal_distances(q_prev), core.task.goal_distances(q))
    return own + core.team_shaping(q_prev, q)[:, None] + r.success_bonus * success[:, None]


def agent_infos(core, info: dict) -> dict[str, np.ndarray]:
    """Per-agent info arrays ``(B, A, ...)`` from a team's batched ``info``: own position,
    velocity, nominal and projected force and whether the projection changed its own
    nominal; every other key (``TEAM_KEYS``) is the team's, repeated."""
    robots = list(core.task.goal_robots)
    B, A = len(info["lyapunov"]), len(robots)
    nominal = np.asarray(info["nominal_force"]).reshape(B, A, 2)
    projected = np.asarray(info["projected_force"]).reshape(B, A, 2)
    out = {
        "position": np.asarray(info["position"]).reshape(B, -1, 2)[:, robots],
        "velocity": np.asarray(info["velocity"]).reshape(B, -1, 2)[:, robots],
        "clf_active": np.any(nominal != projected, axis=2) & core.task.projection,
        "nominal_force": nominal,
        "projected_force": projected,
    }
    out.update({key: np.repeat(np.asarray(info[key])[:, None], A, axis=1) for key in TEAM_KEYS})
    return {key: out[key] for key in INFO_KEYS}
