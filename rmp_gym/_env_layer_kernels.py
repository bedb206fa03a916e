"""Compiled kernel (numba) of the 2D goal-reaching env layer: what a step gives each instance
(``TaskCore._outcome`` and ``GoalReaching2DCore.observe`` are the reference and the fallback
without numba; tests/test_env_layer_kernel.py holds them equal bit for bit).

The kernel holds no Python lock, so the parts of a threaded step run their env layers at once.
Every number is computed with the operations, in the order, that the numpy path uses: sums of
two squares under ``sqrt`` (not ``hypot``), the reward's zero team term added, float64 results
rounded once to float32.  The phase's sine and cosine come from numpy (its SIMD ``sin`` and
``cos`` may round otherwise than the C library's).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)  # the parts of a threaded step run it in parallel
def goal_reaching_2d_layer(
    q_prev,
    V_prev,
    q,
    qd,
    V,
    goal,
    clearance,
    active,
    phase,
    geometry,
    weights,
    finite,
    success,
    terminated,
    collision,
    clf_active,
    reward,
    costs,
    obs,
):
    """The 2D task's per-instance env layer for a step ``q_prev → q`` of n instances.

    Inputs: q_prev, q, qd (n, 2) (task units, units/s); V_prev, V (n,): V before and after;
    goal (n, 2); clearance (n,): the step's smallest clearance; active (n, K) bool: the goal
    leaf's CLF constraints that bound; phase (m, 2): ``(sin(t/4), cos(t/4))`` at the new
    times (m = n, or 0: no observation); geometry (7,): obstacle centre x, y, radius,
    success radius, success speed, ``ESCAPE``, ``LYAPUNOV_TOL``; weights (5,): progress,
    time cost, success bonus, cost margin, 1.0 if the projection is on else 0.0.

    Writes (n,): finite (state and V finite), success, terminated (success, collision or a
    coordinate or speed at ``ESCAPE`` or beyond), collision (clearance ≤ 0), clf_active (a
    CLF constraint bound, under the projection), reward; costs
    (4, n): ``cost, cost_collision, cost_near_miss, cost_lyapunov``; obs (m, 9) float32: the
    observation at the new state.
    """
    cx, cy, radius, success_radius, success_speed, escape, tol = (
        geometry[0],
        geometry[1],
        geometry[2],
        geometry[3],
        geometry[4],
        geometry[5],
        geometry[6],
    )
    progress, time_cost, bonus, margin, projection = (
        weights[0],
        weights[1],
        weights[2],
        weights[3],
        weights[4] != 0.0,
    )
    for b in range(q.shape[0]):
        x, y, vx, vy = q[b, 0], q[b, 1], qd[b, 0], qd[b, 1]
        finite[b] = (
            np.isfinite(x)
            and np.isfinite(y)
            and np.isfinite(vx)
            and np.isfinite(vy)
            and np.isfinite(V[b])
        )
        gx, gy = goal[b, 0], goal[b, 1]
        ex, ey = x - gx, y - gy
        d = np.sqrt(ex * ex + ey * ey)
        px, py = q_prev[b, 0] - gx, q_prev[b, 1] - gy
        d_prev = np.sqrt(px * px + py * py)
        reached = d <= success_radius and np.sqrt(vx * vx + vy * vy) <= success_speed
        success[b] = reached
        # the zero team term as numpy adds it (−0.0 + 0.0 is +0.0)
        reward[b] = ((progress * (d_prev - d) - time_cost) + 0.0) + bonus * (
            1.0 if reached else 0.0
        )
        escaped = not (
            abs(x) < escape and abs(y) < escape and abs(vx) < escape and abs(vy) < escape
        )
        c = clearance[b]
        collision[b] = c <= 0.0
        terminated[b] = reached or c <= 0.0 or escaped
        any_active = False
        for k in range(active.shape[1]):
            any_active = any_active or active[b, k]
        clf_active[b] = any_active and projection
        touch = 1.0 if c <= 0.0 else 0.0
        near = 1.0 if (c > 0.0 and c < margin) else 0.0
        rose = 1.0 if V[b] > V_prev[b] + tol * np.maximum(1.0, abs(V_prev[b])) else 0.0
        costs[0, b] = touch + near + rose
        costs[1, b], costs[2, b], costs[3, b] = touch, near, rose
        if obs.shape[0]:
            ox, oy = x - cx, y - cy
            obs[b, 0], obs[b, 1] = gx - x, gy - y
            obs[b, 2], obs[b, 3] = vx, vy
            obs[b, 4], obs[b, 5] = cx - x, cy - y
            obs[b, 6] = np.sqrt(ox * ox + oy * oy) - radius
            obs[b, 7], obs[b, 8] = phase[b, 0], phase[b, 1]
