"""The closed-loop simulator: the reference trajectory, Lyapunov step control, the depth
limit and clearance tracking inside a control period."""

import numpy as np
import pytest

from rmp_gym.sim import Simulator, rate_excess, refine_rate_check
from rmp_gym.tasks import ControlParams, GoalReaching2D, GoalReaching2DParams

# Independent values: the authors' reference implementation (docs/theory.md §4), RMPflow-GDS
# 2D example, positions at t = 1, 5, 20 s and the closest approach to the obstacle centre
# (1.24466, clearance 0.24466, at t ≈ 6.23 s), printed to 5 decimals.
REFERENCE = {1.0: (1.87587, -2.54966), 5.0: (0.64612, -1.22357), 20.0: (-2.69048, 2.26536)}
# The accuracy the design claims for RK4 at dt = 0.05 s against these values (measured with
# this code: 2.7e-6 for the positions, 2.8e-6 for the clearance).
REFERENCE_ATOL = 3e-6


def task_2d(dt=0.05, nominal=None, **kwargs):
    return GoalReaching2D(
        params=GoalReaching2DParams(control=ControlParams(dt=dt), **kwargs), nominal=nominal
    )


def simulate(task, q, qd, t_end):
    """Zero-action rollout; returns positions at every step and the step results."""
    q, qd = np.atleast_2d(q).astype(float), np.atleast_2d(qd).astype(float)
    dt = task.simulator.dt
    qs, results = [q], []
    for k in range(int(round(t_end / dt))):
        r = task.step(q, qd, k * dt)
        q, qd = r.q, r.qd
        qs.append(q)
        results.append(r)
    return np.stack(qs), results


@pytest.mark.parametrize("nominal", [None, "gds"])
def test_gds_reproduces_reference_trajectory(nominal):
    """RMPflow-GDS (the GDS attractor itself, or the CLF leaf with the GDS nominal, which the
    default rate never projects) through the simulator at dt = 0.05 s."""
    task = task_2d(nominal=nominal)
    assert task.simulator.dt == 0.05
    q0, qd0 = task.reference_start()
    qs, results = simulate(task, q0, qd0, 20.0)
    for t, ref in REFERENCE.items():
        np.testing.assert_allclose(qs[int(round(t / 0.05)), 0], ref, atol=REFERENCE_ATOL)
    # the closest approach falls between the 0.05 s samples (4.3e-5 above the minimum here):
    # the sampled distance is checked to that resolution, the in-period clearance (Hermite
    # interpolation inside every substep) to the design's accuracy
    d = np.linalg.norm(qs[:, 0], axis=1)
    assert 0.0 <= d.min() - 1.24466 < 1e-4
    assert abs(0.05 * d.argmin() - 6.23) < 0.06
    clearance = min(r.min_clearance[0] for r in results)
    assert abs(clearance - 0.24466) < REFERENCE_ATOL
    assert all(r.substeps[0] == 1 and not r.depth_limit_hit[0] for r in results)


def test_coarse_step_is_subdivided_and_v_does_not_rise():
    """dt = 2 s with a constant full action: one RK4 step raises V; step control splits it."""
    task = task_2d(dt=2.0, nominal="potential")
    q0, qd0 = task.reference_start()
    action = np.ones((1, 1, 2))
    r = task.step(q0[None], qd0[None], 0.0, action)
    assert r.substeps[0] > 1
    assert not r.depth_limit_hit[0]
    assert r.lyapunov_after[0] <= r.lyapunov_before[0] + 1e-9 * max(1, abs(r.lyapunov_before[0]))
    # the same period as a single RK4 step does raise V ...
    raw = Simulator(task.tree, 2.0, task.clearance, max_depth=0, lyapunov_control=False)
    r0 = raw.step(q0[None], qd0[None], 0.0, {"goal": action})
    assert r0.substeps[0] == 1
    assert r0.lyapunov_after[0] > r0.lyapunov_before[0] + 1.0
    # ... and step control at that depth limit replaces it by its certified fallback, and
    # says so: the period with the action zeroed, which keeps V here
    coarse = Simulator(task.tree, 2.0, task.clearance, max_depth=0)
    r1 = coarse.step(q0[None], qd0[None], 0.0, {"goal": action})
    assert r1.depth_limit_hit[0] and not r1.stopped[0]
    assert r1.lyapunov_after[0] <= r1.lyapunov_before[0]
    zero = raw.step(q0[None], qd0[None], 0.0, {"goal": 0 * action})
    np.testing.assert_array_equal(r1.q, zero.q)
    np.testing.assert_array_equal(r1.qd, zero.qd)


def test_the_fallback_stops_where_even_a_zero_action_raises_v():
    """dt = 10 s in one RK4 step: with or without the action V rises, so the fallback keeps
    the position and zeroes the velocity; V falls to the potential there."""
    task = task_2d(dt=10.0, nominal="potential")
    q0, qd0 = task.reference_start()
    sim = Simulator(task.tree, 10.0, task.clearance, max_depth=0)
    r = sim.step(q0[None], qd0[None], 0.0, {"goal": np.ones((1, 1, 2))})
    assert r.depth_limit_hit[0] and r.stopped[0]
    np.testing.assert_array_equal(r.q[0], q0)
    np.testing.assert_array_equal(r.qd[0], 0.0)
    np.testing.assert_allclose(r.lyapunov_after, task.tree.lyapunov(q0[None], 0 * qd0[None]))
    assert r.lyapunov_after[0] < r.lyapunov_before[0]
    assert r.bound_integral[0] == 0.0 and r.min_clearance[0] == task.clearance(q0[None])[0]


def test_depth_limit_is_reported_per_instance():
    """A batch where only one instance fails step control at the depth limit."""
    task = GoalReaching2D(
        batch=2, nominal="potential", params=GoalReaching2DParams(control=ControlParams(dt=2.0))
    )
    q0, qd0 = task.reference_start()
    q = np.stack([q0, q0])
    qd = np.stack([qd0, qd0])
    action = np.array([[[1.0, 1.0]], [[-1.0, -1.0]]])  # the second one passes in one step
    sim = Simulator(task.tree, 2.0, task.clearance, max_depth=0)
    r = sim.step(q, qd, 0.0, {"goal": action})
    np.testing.assert_array_equal(r.depth_limit_hit, [True, False])
    np.testing.assert_array_equal(r.substeps, [1, 1])
    sim2 = Simulator(task.tree, 2.0, task.clearance, max_depth=1)
    r2 = sim2.step(q, qd, 0.0, {"goal": action})
    np.testing.assert_array_equal(r2.substeps, [2, 1])


def test_simulator_rejects_bad_arguments():
    task = task_2d()
    with pytest.raises(ValueError):
        Simulator(task.tree, 0.0)
    with pytest.raises(ValueError):
        Simulator(task.tree, float("nan"))
    with pytest.raises(ValueError):
        Simulator(task.tree, 0.05, max_depth=-1)


def test_min_clearance_is_tracked_inside_the_period():
    """A fast pass over the obstacle: the closest approach lies inside a 0.1 s period, so
    both end points are farther from the obstacle than the reported in-period minimum, which
    matches a finely integrated trajectory."""
    fine = task_2d(dt=0.001)
    q, qd = np.array([[-2.0, 1.1]]), np.array([[8.0, 0.0]])
    states = [(q, qd)]
    for k in range(800):
        r = fine.step(q, qd, k * 0.001)
        q, qd = r.q, r.qd
        states.append((q, qd))
    qs = np.stack([s[0] for s in states])
    clear = fine.clearance(qs[:, 0])
    k_min = int(clear.argmin())
    true_min = clear[k_min]
    assert 100 < k_min < 700
    coarse = task_2d(dt=0.1)
    q_start, qd_start = states[k_min - 50]
    r = coarse.step(q_start, qd_start, 0.0)
    end_clear = coarse.clearance(r.q)[0]
    start_clear = coarse.clearance(q_start)[0]
    assert r.min_clearance[0] < min(start_clear, end_clear) - 0.01
    assert abs(r.min_clearance[0] - true_min) < 2e-3
    # the end point itself agrees with the fine trajectory
    np.testing.assert_allclose(r.q[0], qs[k_min + 50, 0], atol=5e-3)


def test_min_clearance_inside_a_single_substep():
    """The minimum inside one RK4 substep (no subdivision) comes from the interpolant: a
    disk (seen only by the clearance function) placed beside the path's midpoint."""
    task = task_2d()
    q, qd, dt = np.array([[-8.0, 4.0]]), np.array([[6.0, 0.0]]), 0.4
    fine = Simulator(task.tree, 0.001)
    path, vel = [q[0]], [qd[0]]
    x, v = q, qd
    for k in range(400):
        r = fine.step(x, v, k * 0.001)
        x, v = r.q, r.qd
        path.append(x[0])
        vel.append(v[0])
    path = np.array(path)
    normal = np.array([-vel[200][1], vel[200][0]]) / np.linalg.norm(vel[200])
    centre = path[200] + 0.8 * normal

    def clearance(p):
        return np.linalg.norm(p - centre, axis=1) - 0.5

    true_min = clearance(path).min()
    r = Simulator(task.tree, dt, clearance).step(q, qd, 0.0)
    assert r.substeps[0] == 1
    assert r.min_clearance[0] < min(clearance(q)[0], clearance(r.q)[0]) - 0.2
    assert abs(r.min_clearance[0] - true_min) < 5e-3


def test_no_clearance_function_reports_inf():
    task = task_2d()
    sim = Simulator(task.tree, 0.05, clearance=None)
    q0, qd0 = task.reference_start()
    r = sim.step(q0[None], qd0[None], 0.0)
    assert np.isinf(r.min_clearance[0])


def test_adversarial_actions_keep_v_monotone_and_clear():
    """Random, constant and bang-bang actions on a batch of sampled starts, dt = 0.05."""
    rng = np.random.default_rng(3)
    B = 16
    task = GoalReaching2D(batch=B, nominal="spiral")
    q, qd, goals = task.sample(rng, B)
    task.set_goals(goals)
    const = rng.choice([-1.0, 1.0], size=(B, 1, 2))
    for k in range(300):
        if k % 3 == 0:
            action = rng.uniform(-1, 1, (B, 1, 2))
        elif k % 3 == 1:
            action = const
        else:
            action = np.sign(qd)[:, None, :]  # pump energy along the velocity
        r = task.step(q, qd, k * 0.05, action)
        tol = 1e-9 * np.maximum(1.0, np.abs(r.lyapunov_before))
        assert np.all(r.lyapunov_after <= r.lyapunov_before + tol)
        assert np.all(r.min_clearance > 0)
        assert not r.depth_limit_hit.any()
        assert np.all(r.start.vdot <= r.start.bound + tol)
        # V falls at least as fast as certified over the step: rate_excess ≤ 0 at this dt,
        # or once RK4 resolves the step (refine_rate_check)
        excess = rate_excess(r.lyapunov_before, r.lyapunov_after, r.bound_integral)
        bad = np.flatnonzero(excess > 0)
        if len(bad):
            sim = task.simulator.like(tree=task.tree.take(bad))
            excess[bad], _ = refine_rate_check(
                sim, q[bad], qd[bad], k * 0.05, {"goal": action[bad]}
            )
        assert np.all(excess <= 0), excess.max()
        q, qd = r.q, r.qd


def _gds_slack(dt):
    """``ΔV − ∫ bound dt`` of RMPflow-GDS over its first 0.4 s from the 2D reference start,
    integrated at ``dt`` (V̇ = bound exactly for a GDS tree, so this is RK4's error)."""
    task = task_2d(dt=dt)
    q0, qd0 = task.reference_start()
    q, qd = q0[None], qd0[None]
    V0, integral = task.tree.lyapunov(q, qd)[0], 0.0
    for k in range(int(round(0.4 / dt))):
        r = task.step(q, qd, k * dt)
        q, qd, integral = r.q, r.qd, integral + r.bound_integral[0]
    return r.lyapunov_after[0] - V0 - integral, integral


def test_bound_integral_is_rk4_accurate():
    """The stage bounds combined with RK4's weights h/6·(1, 2, 2, 1): for a GDS tree (V̇ equal
    to its bound) ``ΔV − ∫ bound dt`` shrinks as dt⁴ (16× per halving; equal weights, say,
    would leave an O(dt) error), and ∫ bound dt matches the integral of a fine run."""
    slack = {dt: _gds_slack(dt) for dt in (0.1, 0.05, 0.025)}
    for coarse, fine in ((0.1, 0.05), (0.05, 0.025)):
        assert 10 < abs(slack[coarse][0] / slack[fine][0]) < 24
    assert abs(slack[0.025][0]) < 1e-6 * abs(slack[0.025][1])
    assert slack[0.05][1] < 0
    np.testing.assert_allclose(slack[0.05][1], _gds_slack(0.005)[1], rtol=1e-6)


def test_bound_integral_sums_over_halved_substeps():
    """A coarse period that step control splits (2 s: halves of 1 s, the first halved again):
    the bound integral is the sum over the accepted substeps, the same as two 1 s periods
    with the same splits; at this dt the RK4 estimate is far off (ΔV − ∫ bound dt ≈ 15), and
    ``refine_rate_check`` resolves it (the excess falls below 0 with enough substeps)."""
    task = task_2d(dt=2.0, nominal="potential")
    q0, qd0 = task.reference_start()
    action = np.ones((1, 1, 2))
    r = task.step(q0[None], qd0[None], 0.0, action)
    assert r.substeps[0] == 3
    half = task.simulator.like(dt=1.0)
    first = half.step(q0[None], qd0[None], 0.0, {"goal": action})
    second = half.step(first.q, first.qd, 1.0, {"goal": action})
    assert first.substeps[0] + second.substeps[0] == 3
    np.testing.assert_allclose(
        r.bound_integral, first.bound_integral + second.bound_integral, rtol=1e-12
    )
    assert rate_excess(r.lyapunov_before, r.lyapunov_after, r.bound_integral)[0] > 10
    excess, substeps = refine_rate_check(
        task.simulator, q0[None], qd0[None], 0.0, {"goal": action}, levels=(4, 16, 64, 256)
    )
    assert excess[0] <= 0 and substeps[0] > 4


def test_undefined_resolve_is_held_and_reported_not_raised():
    """Where the root metric is singular (a lone obstacle leaf: rank one everywhere) the
    simulator keeps the instance in place, marks it in contact and reports the depth limit,
    instead of raising in the middle of a batch."""
    from rmp_gym.rmp import CircleDistance, CollisionAvoidance, Node, RMPTree, resolve
    from rmp_gym.sim import Simulator

    q, qd = np.array([[3.0, 0.5], [0.0, 2.5]]), np.array([[-1.0, 0.0], [0.3, -1.0]])
    lone = Node()
    lone.add(CircleDistance(np.zeros(2), 1.0), CollisionAvoidance(name="obstacle"))
    singular = RMPTree(lone, 2)
    with pytest.raises(ValueError, match="singular"):
        singular.evaluate(q, qd)
    a = singular.evaluate(q, qd, strict=False).a
    assert np.isnan(a).all()
    M = np.stack([np.eye(2), np.array([[1.0, 1.0], [1.0, 1.0]])])
    out = resolve(np.ones((2, 2)), M, strict=False)
    np.testing.assert_allclose(out[0], [1.0, 1.0])
    assert np.isnan(out[1]).all()

    def clearance(x):
        return np.linalg.norm(x, axis=1) - 1.0

    sim = Simulator(singular, 0.05, clearance, max_depth=2, lyapunov_control=False)
    r = sim.step(q, qd, 0.0)
    np.testing.assert_array_equal(r.q, q)
    np.testing.assert_array_equal(r.qd, qd)
    assert r.depth_limit_hit.all() and np.all(r.min_clearance == 0.0)
    np.testing.assert_array_equal(r.bound_integral, 0.0)  # no dynamics, no certified decrease
    # under step control the depth limit's fallback stops them where they are, clear of contact
    r = Simulator(singular, 0.05, clearance, max_depth=2).step(q, qd, 0.0)
    np.testing.assert_array_equal(r.q, q)
    np.testing.assert_array_equal(r.qd, 0.0)
    assert r.depth_limit_hit.all() and r.stopped.all()
    np.testing.assert_array_equal(r.min_clearance, clearance(q))
    assert np.all(r.lyapunov_after <= r.lyapunov_before)
