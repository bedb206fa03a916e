"""Compiled kernel (numba) of the simulator's hot path: one RK4 substep of a compiled tree.

``rk4_substep`` does, in one call, what ``Simulator._rk4`` and the rest of a substep do in
numpy for a tree on the compiled path (``rmp_gym.rmp.fused``): the three later RK4 stages
(``tree_stage``), the RK4 combination, the rollback of instances whose stages left the finite
numbers, V at the substep's end and the configurations at which the clearance is sampled.
The arithmetic is the numpy code's, operation for operation, so results agree with it to
round-off (tests/test_compiled.py); the numpy code stays the reference and the fallback.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..rmp._kernels import tree_potential, tree_stage


@njit(cache=True, error_model="numpy")
def rk4_substep(q, qd, t, h, k1a, b1, blocks, distances, tol, hermite):
    """One RK4 substep of ``h`` s from ``q, qd (B, n)`` at times ``t (B,)``.

    ``k1a (B, n)``, ``b1 (B,)``: the acceleration and rate bound at the start (the first
    stage); ``blocks, distances, tol``: the tree as ``tree_stage`` takes it; ``hermite (S,
    4)``: the cubic Hermite weights of the clearance's sample points.

    Returns ``q1, qd1 (B, n)``, ``bound (B,)`` (RK4's ``h/6·(b₁ + 2b₂ + 2b₃ + b₄)``), ``V1
    (B,)``, ``lost (B,)`` (a stage left the finite numbers: the instance stays put with
    bound 0) and the sample points ``(S·B, n)`` (row ``s·B + b``: point s of instance b).
    """
    k2v = qd + 0.5 * h * k1a
    k2a, b2 = tree_stage(q + 0.5 * h * qd, k2v, t + 0.5 * h, blocks, distances, tol)
    k3v = qd + 0.5 * h * k2a
    k3a, b3 = tree_stage(q + 0.5 * h * k2v, k3v, t + 0.5 * h, blocks, distances, tol)
    k4v = qd + h * k3a
    k4a, b4 = tree_stage(q + h * k3v, k4v, t + h, blocks, distances, tol)
    q1 = q + h / 6.0 * (qd + 2 * k2v + 2 * k3v + k4v)
    qd1 = qd + h / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
    bound = h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)
    B, n = q.shape
    lost = np.zeros(B, dtype=np.bool_)
    for b in range(B):
        finite = True
        for i in range(n):
            finite = finite and math.isfinite(q1[b, i]) and math.isfinite(qd1[b, i])
        if not finite:
            lost[b] = True
            q1[b, :], qd1[b, :], bound[b] = q[b, :], qd[b, :], 0.0
    V1 = tree_potential(q1, qd1, blocks, distances)
    S = hermite.shape[0]
    points = np.empty((S * B, n))
    for s in range(S):
        w0, w1, w2, w3 = hermite[s, 0], hermite[s, 1], hermite[s, 2], hermite[s, 3]
        for b in range(B):
            for i in range(n):
                points[s * B + b, i] = (
                    w0 * q[b, i] + w1 * (h * qd[b, i]) + w2 * q1[b, i] + w3 * (h * qd1[b, i])
                )
    return q1, qd1, bound, V1, lost, points
