"""The per-agent view of a multi-robot task core: observations, rewards and infos per robot.

Every robot is an agent whose action ``(2,)`` shapes its own goal leaf's nominal controller;
the core steps the whole team as one RMP-tree, so the certificate holds whatever each agent
does.  The per-agent observation has a fixed size, independent of the team size N:

| entries | observation (task units) |
|---|---|
| 0–1 | own goal − own position |
| 2–3 | own velocity |
| 4 + 5j … 8 + 5j | neighbour j (k nearest first): relative position, velocity, present |
| 4 + 5k … 5 + 5k | sin(t/4), cos(t/4) (the phase of the sinusoidal nominal) |

A team with fewer than k other robots pads the missing neighbours with zeros and ``present
= 0``.  The reward of agent i is ``progress · (d_prev,i − d_i) − time_cost + success_bonus ·
team_success``: its own progress, the time cost, and a success term shared by the team.
"""

from __future__ import annotations

import numpy as np

from ..envs.core import INFO_KEYS

#: Per-neighbour entries: relative position, relative velocity, present.
NEIGHBOUR_SIZE = 5
#: Info keys of the agent's own robot; every other key of ``INFO_KEYS`` is the team's value.
OWN_KEYS = ("position", "velocity", "clf_active", "nominal_force", "projected_force")
TEAM_KEYS = tuple(k for k in INFO_KEYS if k not in OWN_KEYS)


def observation_size(k: int) -> int:
    """Entries of one agent's observation with ``k`` neighbours."""
    return 4 + NEIGHBOUR_SIZE * k + 2


def agent_observations(core, k: int, index=None) -> np.ndarray:
    """Observations ``(n, N, 4 + 5k + 2)`` float32 of instances ``index`` of ``core`` (a
    multi-robot ``TaskCore``), every robot an agent."""
    index = slice(None) if index is None else index
    task = core.task
    p, v = task.positions(core.q[index]), task.positions(core.qd[index])
    n, N = p.shape[:2]
    own = np.concatenate([task.goal[index] - p, v], axis=2)
    neighbours = np.zeros((n, N, k, NEIGHBOUR_SIZE))
    m = min(k, N - 1)
    if m:
        rel = p[:, None, :, :] - p[:, :, None, :]  # [b, i, j] = p_j − p_i
        d2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
        d2[:, np.arange(N), np.arange(N)] = np.inf
        nearest = np.argsort(d2, axis=2, kind="stable")[:, :, :m]
        rows = np.arange(n)[:, None, None]
        neighbours[:, :, :m, 0:2] = p[rows, nearest] - p[:, :, None]
        neighbours[:, :, :m, 2:4] = v[rows, nearest] - v[:, :, None]
        neighbours[:, :, :m, 4] = 1.0
    time = np.broadcast_to(core.time_features(core.t[index])[:, None, :], (n, N, 2))
    return np.concatenate([own, neighbours.reshape(n, N, -1), time], axis=2).astype(np.float32)


def agent_rewards(core, q_prev: np.ndarray, q: np.ndarray, success: np.ndarray) -> np.ndarray:
    """Per-agent rewards ``(B, N)`` of the step ``q_prev → q`` (``success (B,)``: the team's)."""
    r = core.reward_params
    d_prev = np.linalg.norm(core.task.goal_error(q_prev), axis=2)
    d = np.linalg.norm(core.task.goal_error(q), axis=2)
    return r.progress * (d_prev - d) - r.time_cost + r.success_bonus * success[:, None]


def agent_infos(info: dict, projection: bool) -> dict[str, np.ndarray]:
    """Per-agent info arrays ``(B, N, ...)`` from a team's batched ``info``: own position,
    velocity, nominal and projected force and whether the projection changed its own
    nominal; every other key (``TEAM_KEYS``) is the team's, repeated."""
    nominal, projected = info["nominal_force"], info["projected_force"]
    B, N = nominal.shape[:2]
    out = {}
    for key in INFO_KEYS:
        if key in TEAM_KEYS:
            out[key] = np.repeat(np.asarray(info[key])[:, None], N, axis=1)
        elif key == "clf_active":
            out[key] = np.any(nominal != projected, axis=2) & projection
        else:
            out[key] = np.asarray(info[key]).reshape(B, N, 2)
    return out
