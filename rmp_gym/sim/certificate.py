"""The discrete-time certificate's rules: how much a step may raise ``V``, and how fast it
must fall.

**No rise.** A step from ``V_before`` to ``V_after`` keeps the certificate when
``V_after ≤ V_before + LYAPUNOV_TOL · max(1, |V_before|)``: round-off of the energy sums, not
a real rise (docs/design.md §3.5).  The simulator's step control, the environments'
evaluation, training-time safety counts and the experiments' metrics all use this rule.

**Checks that can fail.** In continuous time a certified closed loop has ``V̇ ≤ bound``
(``−Σ α_k`` over CLF leaves, ``−Σ żᵀBż`` over GDS leaves), so over a control period
``ΔV ≤ ∫ bound dt``.  The simulator integrates the bound with the RK4 stages it evaluates
anyway (``StepResult.bound_integral``, ``info["lyapunov_bound_integral"]``); for a correct
closed loop ``ΔV − ∫ bound dt`` is then at most RK4's error, and a wrong projection shows as a
larger excess (so may a wrong pullback, curvature term or resolve, where it makes V fall
slower than certified).  Two checks:

* the **rate check** of a step: ``V_after − V_before ≤ ∫ bound dt + ε`` with
  ``ε = BOUND_RTOL·|∫ bound dt| + BOUND_ATOL·max(1, |V_before|)`` (``rate_excess``).  The
  constants cover RK4's error on every step it resolves at the environments' default ``dt``
  (measured over 4.7·10⁵ env steps, see ``BOUND_RTOL``); near a contact a step may be
  unresolved at that ``dt`` (RK4's error there reached 88 % of ``|∫ bound dt|`` in our
  rollouts), so a step past ``ε`` is re-integrated in ``m`` equal substeps
  (``refine_rate_check``): RK4's error shrinks as ``m⁻⁴``, a violation of the certificate does
  not;
* the **rate identity** at a state: the analytic ``V̇ = Σ ż_kᵀ(f_k + ξ_k + ∇Φ_k)`` against a
  finite difference of ``V`` along the resolved dynamics (``fd_lyapunov_rate``), which the
  dissipation margin cannot hide and which sees errors of either sign.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # the integrator imports this module
    from ..rmp.tree import RMPTree
    from .integrator import Simulator

#: Relative tolerance of the guarantee: a step may raise V by at most
#: ``LYAPUNOV_TOL · max(1, |V|)``.
LYAPUNOV_TOL = 1e-9


def lyapunov_budget(v_before) -> np.ndarray:
    """The largest rise of V allowed from ``v_before`` (any shape): ``tol · max(1, |V|)``."""
    return LYAPUNOV_TOL * np.maximum(1.0, np.abs(v_before))


def lyapunov_rose(v_before, v_after) -> np.ndarray:
    """Where V rose past its budget (bool, broadcast shape of the two arguments)."""
    v_before = np.asarray(v_before, dtype=float)
    return np.asarray(v_after, dtype=float) > v_before + lyapunov_budget(v_before)


#: Relative part of the rate check's ε (of ``|∫ bound dt|``).  Measured on correct code over
#: 4.7·10⁵ vector-env steps at the default ``dt`` (the three envs with 4 and 10 robots, every
#: nominal; random, constant, corner and energy-pumping actions): ``ΔV − ∫ bound dt`` was below
#: 9·10⁻⁴ ``|∫ bound dt|`` on 99 % of the steps of every env and below 5·10⁻³ on 99.9 %; with
#: this ε no 2D, formation or 10-robot step exceeded it, and 0.08 % of the 4-robot steps did
#: (robots pushed towards each other, near contact: unresolved at ``dt = 0.05``, RK4's error
#: up to 88 % of ``|∫ bound dt|``, gone after refinement).  RK4's error grows as ``dt⁴``: at
#: twice the default ``dt`` 1.6 % of the 2D steps exceed ε.
BOUND_RTOL = 1e-2
#: Absolute part of the rate check's ε, per unit of ``max(1, |V|)`` (steps whose certified
#: decrease is tiny: a robot almost at rest far from its goal).
BOUND_ATOL = 1e-6
#: Substep counts ``m`` tried, in turn, on a step that fails the rate check at its ``dt``.
REFINEMENTS = (4, 16, 64)


def bound_tolerance(bound_integral, lyapunov_before, rtol=BOUND_RTOL, atol=BOUND_ATOL):
    """The rate check's ``ε = rtol·|∫ bound dt| + atol·max(1, |V_before|)`` (V units, (B,))."""
    bound_integral = np.asarray(bound_integral, dtype=float)
    lyapunov_before = np.asarray(lyapunov_before, dtype=float)
    return rtol * np.abs(bound_integral) + atol * np.maximum(1.0, np.abs(lyapunov_before))


def rate_excess(lyapunov_before, lyapunov_after, bound_integral, rtol=BOUND_RTOL, atol=BOUND_ATOL):
    """``V_after − V_before − ∫ bound dt − ε`` (V units, (B,)): positive where a step fails
    the rate check at the resolution it was integrated with."""
    dV = np.asarray(lyapunov_after, dtype=float) - np.asarray(lyapunov_before, dtype=float)
    return (
        dV
        - np.asarray(bound_integral, dtype=float)
        - bound_tolerance(bound_integral, lyapunov_before, rtol, atol)
    )


def refined_excess(simulator: Simulator, q, qd, t, actions=None, substeps: int = 4, **tol):
    """The rate excess of one control period of ``simulator`` from ``(q, q̇)`` ``(B, n)`` at
    time ``t`` (s, scalar or ``(B,)``), integrated as ``substeps`` periods of ``dt/substeps``
    with the same tree and clearance; ``actions`` are held over the period.  The finer
    integration only has to resolve the dynamics, so substeps are halved for clearance and
    finiteness but not where V rises (which, were the certificate broken, would halve every
    substep to the depth limit).

    ``simulator.tree`` must hold the goals of that period for exactly these B instances (for
    an env: ``sim.take(index)`` taken before the step).  ``tol``:
    ``rtol``, ``atol`` of ``rate_excess``.  Returns ``(B,)``.
    """
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    t = np.broadcast_to(np.asarray(t, dtype=float), (q.shape[0],))
    fine = simulator.like(dt=simulator.dt / substeps, lyapunov_control=False)
    V0 = V = simulator.tree.lyapunov(q, qd)
    integral = np.zeros(q.shape[0])
    for k in range(substeps):
        r = fine.step(q, qd, t + k * fine.dt, actions, lyapunov=V)
        q, qd, V = r.q, r.qd, r.lyapunov_after
        integral = integral + r.bound_integral
    return rate_excess(V0, V, integral, **tol)


def refine_rate_check(simulator: Simulator, q, qd, t, actions=None, levels=REFINEMENTS, **tol):
    """``refined_excess`` at each substep count of ``levels`` in turn, for the instances
    still past ε: returns ``(excess, substeps)`` ``(B,)``, the excess at the first count where
    it is ≤ 0 (RK4's error resolved) or at the last count (a violation of the certificate)."""
    q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
    B = q.shape[0]
    t = np.broadcast_to(np.asarray(t, dtype=float), (B,))
    actions = {k: np.asarray(v, dtype=float).reshape(B, -1) for k, v in (actions or {}).items()}
    excess, used = np.full(B, np.inf), np.zeros(B, dtype=int)
    todo = np.arange(B)
    for m in levels:
        sim = simulator.take(todo) if len(todo) < B else simulator
        sub = {k: v[todo] for k, v in actions.items()}
        excess[todo] = refined_excess(sim, q[todo], qd[todo], t[todo], sub, m, **tol)
        used[todo] = m
        todo = todo[excess[todo] > 0.0]
        if len(todo) == 0:
            break
    return excess, used


def fd_lyapunov_rate(tree: RMPTree, q, qd, t=0.0, actions=None, h0: float = 1e-2):
    """The analytic ``V̇`` at ``(q, q̇)`` ``(B, n)`` under ``actions`` and ``V̇`` from finite
    differences of ``V`` along the resolved dynamics.

    The curve ``τ ↦ (q + τq̇ + ½τ²a, q̇ + τa)``, ``a`` the tree's resolved acceleration, is
    tangent to the closed loop at ``τ = 0``; central differences of ``V`` on it at steps
    ``h·2⁻ⁱ``, ``i = 0…4``, ``h = h0 / max(1, ‖q̇‖_∞, ‖a‖_∞^½)`` (s, units of the task), are
    extrapolated twice (Richardson, truncation ``O(h⁶)``).
    Returns ``(vdot, fd, fd_err, scale)``, each ``(B,)``: ``fd_err`` estimates the difference's
    own error (the last two extrapolations' disagreement plus round-off ``ε_mach·Σ|V|/h``);
    ``scale = Σ_k Σ |ż_k|·(|f_k| + |ξ_k| + |∇Φ_k|)`` is the gross size of the rate's terms.
    """
    ev = tree.evaluate(q, qd, t, actions)
    q, qd, a = np.asarray(q, dtype=float), np.asarray(qd, dtype=float), ev.a

    def V(tau):
        return tree.lyapunov(q + tau * qd + (0.5 * tau * tau) * a, qd + tau * a)

    # the first step h0 shrinks with the state's own time scales (fast or accelerating robots)
    speed, accel = np.abs(qd).max(axis=1), np.abs(a).max(axis=1)
    first = h0 / np.maximum(1.0, np.maximum(speed, np.sqrt(accel)))[:, None]
    D, size = [], np.zeros(q.shape[0])
    for i in range(5):
        h = first * 0.5**i
        up, down = V(h), V(-h)
        D.append((up - down) / (2.0 * h[:, 0]))
        size = np.maximum(size, (np.abs(up) + np.abs(down)) / h[:, 0])
    R1 = [(4.0 * D[i + 1] - D[i]) / 3.0 for i in range(len(D) - 1)]
    R2 = [(16.0 * R1[i + 1] - R1[i]) / 15.0 for i in range(len(R1) - 1)]
    fd = R2[-1]
    err = np.abs(R2[-1] - R2[-2]) + 8.0 * np.finfo(float).eps * size
    states = tree.leaf_states(q, qd)
    scale = np.zeros(q.shape[0])
    for name, le in ev.leaves.items():
        zd = np.abs(states[name][1])
        gross = np.abs(le.f) + np.abs(le.geometry.xi) + np.abs(le.geometry.grad_phi)
        scale = scale + (zd * gross).sum(axis=(1, 2))
    return ev.vdot, fd, err, scale
