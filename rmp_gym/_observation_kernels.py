"""Compiled kernels (numba) of the observations (``rmp_gym.observations`` is the reference
and the fallback without numba; tests/test_compiled.py holds them equal bit for bit)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)  # the parts of a threaded step observe in parallel
def team_observation(p, v, goal, k, out):
    """The multi-robot observation's robot blocks, bit for bit as ``multi_robot_observation``.

    p, v, goal (n, N, 2): positions, velocities, goals; k: neighbours per robot; writes, per
    instance and robot i, ``p_i, goal_i − p_i, v_i``, then ``p_j − p_i`` and ``v_j − v_i`` of
    the k nearest other robots (nearest first, ties to the lower index, as a stable argsort
    of the squared distances with the robot itself at infinity) into ``out (n, N, 6 + 4k)``.
    """
    n, N = p.shape[0], p.shape[1]
    best_d = np.empty(max(k, 1))
    best_j = np.empty(max(k, 1), dtype=np.int64)
    for b in range(n):
        for i in range(N):
            px, py = p[b, i, 0], p[b, i, 1]
            out[b, i, 0], out[b, i, 1] = px, py
            out[b, i, 2], out[b, i, 3] = goal[b, i, 0] - px, goal[b, i, 1] - py
            out[b, i, 4], out[b, i, 5] = v[b, i, 0], v[b, i, 1]
            m = 0
            for j in range(N):
                d = np.inf
                if j != i:
                    rx, ry = p[b, j, 0] - px, p[b, j, 1] - py
                    d = rx * rx + ry * ry
                if m < k:
                    pos = m
                    m += 1
                elif k > 0 and d < best_d[k - 1]:
                    pos = k - 1
                else:
                    continue
                while pos > 0 and best_d[pos - 1] > d:
                    best_d[pos], best_j[pos] = best_d[pos - 1], best_j[pos - 1]
                    pos -= 1
                best_d[pos], best_j[pos] = d, j
            for r in range(k):
                j = best_j[r]
                out[b, i, 6 + 2 * r] = p[b, j, 0] - px
                out[b, i, 7 + 2 * r] = p[b, j, 1] - py
                out[b, i, 6 + 2 * k + 2 * r] = v[b, j, 0] - v[b, i, 0]
                out[b, i, 7 + 2 * k + 2 * r] = v[b, j, 1] - v[b, i, 1]
