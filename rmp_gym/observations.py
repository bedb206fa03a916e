"""The team environments' observations as functions of a task's state (numpy; the
multi-robot observation has a compiled kernel where numba is installed, bit for bit the
same).

The env cores (``rmp_gym.envs``) observe through these functions, and so does the exported
Robotarium controller (``rmp_gym.robotarium.controller``), which runs where neither
gymnasium nor the env classes exist: a policy sees the same numbers in both places.
Layouts: the env classes' docstrings.
"""

from __future__ import annotations

import numpy as np

from .rmp import fused
from .rmp.nominal import sinusoid_phase
from .tasks.base import pairwise_distances

if fused.K is not None:  # numba is installed
    from ._observation_kernels import team_observation


def time_features(t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``(sin(t/4), cos(t/4))`` ``(n, 2)`` at times ``t (n,)`` (s): the sinusoid's phase,
    written into ``out (n, 2)`` (a view of an observation, say) when given."""
    phase = sinusoid_phase(t)
    if out is None:
        out = np.empty((len(phase), 2))
    # contiguous results first: numpy's SIMD sin and cos may round otherwise into strides
    out[:, 0], out[:, 1] = np.sin(phase), np.cos(phase)
    return out


def formation_observation(task, q, qd, t, goal) -> np.ndarray:
    """The formation env's observation ``(n, 2 + 4N + E)`` float32 of states ``q, qd (n, 2N)``
    (m, m/s) at times ``t (n,)`` with leader goals ``goal (n, 1, 2)``: goal − leader,
    the others relative to the leader, every velocity, the edge-length errors, the phase."""
    lead = task.params.leader
    p = task.positions(q)
    n = p.shape[0]
    others = np.delete(np.arange(task.num_robots), lead)
    to_goal = goal[:, 0] - p[:, lead]
    rel = (p[:, others] - p[:, lead : lead + 1]).reshape(n, -1)
    edge_err = pairwise_distances(p, task.edges) - task.edge_lengths
    return np.concatenate([to_goal, rel, qd, edge_err, time_features(t)], axis=1).astype(np.float32)


def multi_robot_observation(task, q, qd, t, goal, k: int) -> np.ndarray:
    """The multi-robot env's observation ``(n, N(6 + 4k) + 2)`` float32 of states
    ``q, qd (n, 2N)`` at times ``t (n,)`` with goals ``(n, N, 2)``: per robot its position,
    goal offset, velocity and the k nearest others' relative positions and velocities, then
    the phase."""
    p, v = task.positions(q), task.positions(qd)
    n, N = p.shape[:2]
    if fused.ENABLED:
        obs = np.empty((n, N * (6 + 4 * k) + 2))
        robots = obs[:, :-2].reshape(n, N, 6 + 4 * k)
        team_observation(
            np.ascontiguousarray(p), np.ascontiguousarray(v), np.ascontiguousarray(goal), k, robots
        )
        time_features(t, obs[:, -2:])
        return obs.astype(np.float32)
    parts = [p, goal - p, v]
    if k:
        rel = p[:, None, :, :] - p[:, :, None, :]  # [b, i, j] = p_j − p_i
        d2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
        diag = np.arange(N)
        d2[:, diag, diag] = np.inf
        nearest = np.argsort(d2, axis=2, kind="stable")[:, :, :k]
        rows = np.arange(n)[:, None, None]
        parts.append((p[rows, nearest] - p[:, :, None]).reshape(n, N, 2 * k))
        parts.append((v[rows, nearest] - v[:, :, None]).reshape(n, N, 2 * k))
    robots = np.concatenate(parts, axis=2).reshape(n, -1)
    return np.concatenate([robots, time_features(t)], axis=1).astype(np.float32)
