"""Closed-loop integration of ``q̈ = resolve(tree(q, q̇, t, action))`` over a control period.

The policy's action is held over the period (zero-order hold); the base nominal, the speed
gate, the metrics and the CLF projection are state feedback, re-evaluated at every RK4 stage.
Step control keeps the discrete Lyapunov function non-increasing: a substep that would raise
``V`` by more than its share of ``tol · max(1, |V_start|)`` (or reach zero clearance, or leave
the finite numbers) is halved, down to ``max_depth`` halvings; an instance that still fails at
the depth limit is accepted and reported in ``StepResult.depth_limit_hit``, never silently.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..rmp.tree import RMPTree, TreeEval

# Points inside a substep where the clearance is sampled on the cubic Hermite interpolant.
_HERMITE_S = np.array([0.25, 0.5, 0.75])


@dataclass
class StepResult:
    """One control period for a batch of B instances.

    q, qd (B, n): state after the period; t (B,): time after it (s);
    lyapunov_before, lyapunov_after (B,): V at the start and the end;
    start (TreeEval): the tree at the start state under the applied controller (its ``vdot``
    and ``bound`` are the certificate at that state); substeps (B,): RK4 substeps used;
    depth_limit_hit (B,): a substep failed step control even at the depth limit;
    min_clearance (B,): the smallest clearance over the period (``inf`` if the task has none).
    """

    q: np.ndarray
    qd: np.ndarray
    t: np.ndarray
    lyapunov_before: np.ndarray
    lyapunov_after: np.ndarray
    start: TreeEval
    substeps: np.ndarray
    depth_limit_hit: np.ndarray
    min_clearance: np.ndarray


class Simulator:
    """RK4 with Lyapunov step control for an ``RMPTree`` (batched over B).

    tree: the closed loop's RMP-tree; dt: control period (s, > 0); clearance: a function of
    ``q (B, n)`` returning the smallest distance minus safety distance ``(B,)``, or ``None``;
    max_depth: the most halvings of one control period; tol: relative V tolerance.
    """

    def __init__(self, tree: RMPTree, dt: float = 0.05,
                 clearance: Callable[[np.ndarray], np.ndarray] | None = None,
                 max_depth: int = 8, tol: float = 1e-9):
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        if max_depth < 0:
            raise ValueError(f"max_depth must be ≥ 0, got {max_depth}")
        self.tree, self.dt, self.clearance = tree, float(dt), clearance
        self.max_depth, self.tol = int(max_depth), float(tol)

    def step(self, q, qd, t, actions: dict | None = None) -> StepResult:
        """Integrate one control period from ``(q, qd)`` at time ``t`` (scalar or ``(B,)``).

        ``actions`` maps CLF leaf names to actions ``(B, K, d)``, held over the period.
        """
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        B = q.shape[0]
        t = np.broadcast_to(np.asarray(t, dtype=float), (B,))
        acts = {k: np.asarray(v, dtype=float).reshape(B, -1) for k, v in (actions or {}).items()}
        start = self.tree.evaluate(q, qd, t, acts)
        V0 = self.tree.lyapunov(q, qd)
        budget = self.tol * np.maximum(1.0, np.abs(V0))
        q1, qd1, V1, clear, substeps, hit = self._integrate(
            self.tree, q, qd, V0, t, self.dt, 0, acts, budget, start.a)
        clear = np.minimum(clear, self._clearance(q))
        return StepResult(q1, qd1, t + self.dt, V0, V1, start, substeps, hit, clear)

    def _clearance(self, q):
        if self.clearance is None:
            return np.full(q.shape[0], np.inf)
        return self.clearance(q)

    def _integrate(self, tree, q, qd, V, t, h, depth, acts, budget, a0=None):
        """Advance every instance of this (sub)batch by ``h`` seconds, halving where needed.

        Returns ``(q, qd, V, min_clearance, substeps, depth_limit_hit)`` after ``h``.
        """
        q1, qd1 = self._rk4(tree, q, qd, t, h, acts, a0)
        V1 = tree.lyapunov(q1, qd1)
        clear = self._path_clearance(q, qd, q1, qd1, h)
        ok = (V1 <= V + budget * (h / self.dt)) & (clear > 0.0)
        substeps = np.ones(len(q), dtype=int)
        if depth == self.max_depth or ok.all():
            return q1, qd1, V1, clear, substeps, ~ok
        hit = np.zeros(len(q), dtype=bool)
        bad = np.flatnonzero(~ok)
        sub, sub_acts = tree.take(bad), {k: v[bad] for k, v in acts.items()}
        state = (q[bad], qd[bad], V[bad])
        first = self._integrate(sub, *state, t[bad], h / 2, depth + 1, sub_acts, budget[bad])
        second = self._integrate(sub, *first[:3], t[bad] + h / 2, h / 2, depth + 1, sub_acts,
                                 budget[bad])
        q1[bad], qd1[bad], V1[bad] = second[:3]
        clear[bad] = np.minimum(first[3], second[3])
        substeps[bad] = first[4] + second[4]
        hit[bad] = first[5] | second[5]
        return q1, qd1, V1, clear, substeps, hit

    @staticmethod
    def _rk4(tree, q, qd, t, h, acts, a0=None):
        """One classical RK4 step of ``(q, q̇)``; ``a0`` is the acceleration at the start if
        already known."""
        def accel(x, v, tt):
            return tree.evaluate(x, v, tt, acts).a

        k1a = accel(q, qd, t) if a0 is None else a0
        k2v = qd + 0.5 * h * k1a
        k2a = accel(q + 0.5 * h * qd, k2v, t + 0.5 * h)
        k3v = qd + 0.5 * h * k2a
        k3a = accel(q + 0.5 * h * k2v, k3v, t + 0.5 * h)
        k4v = qd + h * k3a
        k4a = accel(q + h * k3v, k4v, t + h)
        q1 = q + h / 6.0 * (qd + 2 * k2v + 2 * k3v + k4v)
        qd1 = qd + h / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        return q1, qd1

    def _path_clearance(self, q0, qd0, q1, qd1, h):
        """Smallest clearance at the substep's end and on its cubic Hermite interpolant."""
        if self.clearance is None:
            return np.full(q0.shape[0], np.inf)
        c = self.clearance(q1)
        for s in _HERMITE_S:
            h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
            h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
            qs = h00 * q0 + h10 * h * qd0 + h01 * q1 + h11 * h * qd1
            c = np.minimum(c, self.clearance(qs))
        return c
