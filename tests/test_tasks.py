"""Tasks: start and goal checks, sampling constraints, batching, success and the formation."""

import numpy as np
import pytest

from rmp_gym.tasks import (
    ControlParams,
    FormationParams,
    FormationPreservation,
    GoalReaching2D,
    GoalReaching2DParams,
    MultiRobotGoalReaching,
    MultiRobotParams,
)
from rmp_gym.tasks.base import norms, pairwise_distances

# --- start states ---------------------------------------------------------------------------


@pytest.mark.parametrize("q", [(0.0, 0.0), (0.5, -0.5), (1.0, 0.0), (0.0, -1.0)])
def test_2d_start_inside_or_on_obstacle_rejected(q):
    task = GoalReaching2D()
    with pytest.raises(ValueError, match="obstacle"):
        task.check_start(np.array([q]), np.zeros((1, 2)))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_start_rejected(bad):
    for task in (GoalReaching2D(), MultiRobotGoalReaching(), FormationPreservation()):
        q, qd = task.reference_start()
        qb = q.copy()
        qb[1] = bad
        with pytest.raises(ValueError, match="finite"):
            task.check_start(qb[None], qd[None])
        qdb = qd.copy()
        qdb[0] = bad
        with pytest.raises(ValueError, match="finite"):
            task.check_start(q[None], qdb[None])


def test_wrong_start_shape_rejected():
    task = MultiRobotGoalReaching()
    q, qd = task.reference_start()
    with pytest.raises(ValueError):
        task.check_start(q[None, :-2], qd[None, :-2])


def test_overlapping_robots_rejected():
    task = MultiRobotGoalReaching()
    q, qd = task.reference_start()
    q = q.copy()
    q[2:4] = q[0:2] + np.array([0.6, 0.0])  # robots 0 and 1 closer than R = 1
    with pytest.raises(ValueError, match="overlap"):
        task.check_start(q[None], qd[None])
    form = FormationPreservation()
    q, qd = form.reference_start()
    q = q.copy()
    q[2:4] = q[0:2] + np.array([0.1, 0.0])  # closer than the 0.2 m safety distance
    with pytest.raises(ValueError, match="overlap"):
        form.check_start(q[None], qd[None])


def test_reference_starts_are_feasible():
    for task in (GoalReaching2D(), MultiRobotGoalReaching(), FormationPreservation()):
        q, qd = task.reference_start()
        task.check_start(q[None], qd[None])  # no error
        assert q.shape == (task.dim,) and qd.shape == (task.dim,)


def test_multi_robot_symmetric_start_is_exact_antipode():
    task = MultiRobotGoalReaching()
    q, qd = task.reference_start()
    np.testing.assert_array_equal(q.reshape(-1, 2), -task.goal[0])
    np.testing.assert_array_equal(qd, 0.0)
    np.testing.assert_allclose(np.linalg.norm(task.goal[0], axis=1), 10.0)


def test_formation_reference_start_is_the_pentagon():
    task = FormationPreservation()
    q, _ = task.reference_start()
    d = pairwise_distances(q.reshape(1, 5, 2), task.edges)[0]
    np.testing.assert_allclose(d, task.edge_lengths, atol=1e-12)
    np.testing.assert_allclose(q[:2], task.params.goals[1])
    side, diag = 0.35267, 0.57063
    assert np.all(
        np.isclose(task.edge_lengths, side, atol=1e-5)
        | np.isclose(task.edge_lengths, diag, atol=1e-5)
    )
    assert task.formation_error(q[None])[0] < 1e-12


# --- goals ----------------------------------------------------------------------------------


@pytest.mark.parametrize("goal", [(0.0, 0.0), (0.3, 0.4), (1.0, 0.0)])
def test_set_goals_rejects_goal_inside_obstacle(goal):
    task = GoalReaching2D(batch=2)
    before = task.goal.copy()
    with pytest.raises(ValueError, match="obstacle"):
        task.set_goals(np.array([goal]))
    with pytest.raises(ValueError, match="obstacle"):
        task.set_goals(np.array([[[-3.0, 3.0]], [goal]]))
    np.testing.assert_array_equal(task.goal, before)  # nothing changed


def test_set_goals_shapes_and_finiteness():
    task = GoalReaching2D(batch=3)
    task.set_goals(np.array([[2.0, 2.0]]))  # (G, 2) broadcast to every instance
    np.testing.assert_array_equal(task.goal, [[[2.0, 2.0]]] * 3)
    task.set_goals(np.array([[4.0, 0.0]]), index=[1])
    np.testing.assert_array_equal(task.goal[:, 0], [[2, 2], [4, 0], [2, 2]])
    with pytest.raises(ValueError, match="shape"):
        task.set_goals(np.zeros((3, 2, 2)) + 3)
    with pytest.raises(ValueError, match="finite"):
        task.set_goals(np.array([[np.nan, 2.0]]))


def test_set_goals_moves_the_attractor():
    """The tree reads task.goal in place: a new goal changes where the robot goes."""
    task = GoalReaching2D(nominal=None)
    task.set_goals(np.array([[3.0, 3.0]]))
    q, qd = np.array([[3.0, -3.0]]), np.zeros((1, 2))
    r = task.step(q, qd, 0.0)
    assert r.qd[0, 1] > 0 and r.qd[0, 1] > 10 * abs(r.qd[0, 0])


def test_constructor_rejects_bad_arguments():
    with pytest.raises(ValueError):
        GoalReaching2D(nominal="nope")
    with pytest.raises(ValueError):
        GoalReaching2D(batch=0)
    with pytest.raises(ValueError):
        ControlParams(dt=0.0)
    with pytest.raises(ValueError):
        ControlParams(action_scale=-1.0)
    with pytest.raises(ValueError):
        MultiRobotParams(num_robots=1)
    with pytest.raises(ValueError):
        GoalReaching2DParams(obstacle_radius=0.0)


# --- sampling -------------------------------------------------------------------------------


def test_2d_sample_respects_constraints():
    task = GoalReaching2D()
    p = task.params
    start, vel, goal = task.sample(np.random.default_rng(0), 500)
    assert start.shape == (500, 2) and vel.shape == (500, 2) and goal.shape == (500, 1, 2)
    r = p.obstacle_radius + p.sample_margin
    assert np.all(np.linalg.norm(start, axis=1) > r)
    assert np.all(np.linalg.norm(goal[:, 0], axis=1) > r)
    assert np.all(np.abs(start) <= p.arena) and np.all(np.abs(goal) <= p.arena)
    assert np.all(np.abs(vel) <= p.max_start_speed)
    assert np.all(np.linalg.norm(start - goal[:, 0], axis=1) >= p.min_start_goal_distance)
    # the samples are accepted by the task's own checks
    batch = GoalReaching2D(batch=500)
    batch.check_start(start, vel)
    batch.set_goals(goal)
    # and they are spread out, not a constant
    assert start.std(axis=0).min() > 1.0


def test_multi_robot_sample_respects_constraints():
    task = MultiRobotGoalReaching()
    p = task.params
    start, vel, goal = task.sample(np.random.default_rng(1), 50)
    assert start.shape == (50, 20) and goal.shape == (50, 10, 2)
    np.testing.assert_array_equal(vel, 0.0)
    d = pairwise_distances(start.reshape(50, 10, 2), task.pairs)
    assert np.all(d > p.safety_distance + p.sample_margin)
    np.testing.assert_array_equal(goal, -start.reshape(50, 10, 2))
    radius = np.linalg.norm(start.reshape(50, 10, 2), axis=2)
    assert np.all(np.abs(radius - 10.0) < 6 * p.start_noise)
    MultiRobotGoalReaching(batch=50).check_start(start, vel)


def test_formation_sample_respects_constraints():
    task = FormationPreservation()
    p = task.params
    start, vel, goal = task.sample(np.random.default_rng(2), 100)
    assert start.shape == (100, 10) and goal.shape == (100, 1, 2)
    pts = start.reshape(100, 5, 2)
    np.testing.assert_allclose(
        pairwise_distances(pts, task.edges),
        np.broadcast_to(task.edge_lengths, (100, 7)),
        atol=1e-12,
    )
    assert np.all(np.abs(pts) <= np.asarray(p.arena) + 1e-12)
    assert np.all(np.abs(goal[:, 0]) <= np.asarray(p.arena) - p.circumradius + 1e-12)
    lead = pts[:, p.leader]
    assert np.all(np.linalg.norm(lead - goal[:, 0], axis=1) >= p.min_goal_distance)
    FormationPreservation(batch=100).check_start(start, vel)


def test_sampling_is_reproducible():
    a = GoalReaching2D().sample(np.random.default_rng(7), 5)
    b = GoalReaching2D().sample(np.random.default_rng(7), 5)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


# --- batching -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make, dt_steps",
    [
        (lambda b: GoalReaching2D(batch=b, nominal="spiral"), 40),
        (
            lambda b: MultiRobotGoalReaching(
                batch=b, nominal="sinusoidal", params=MultiRobotParams(num_robots=4)
            ),
            20,
        ),
        (lambda b: FormationPreservation(batch=b, nominal="potential"), 20),
    ],
)
def test_batch_equals_singles(make, dt_steps):
    """A batch of B instances (own starts, goals, actions) steps exactly like B singles."""
    B = 3
    rng = np.random.default_rng(4)
    batch = make(B)
    q, qd, goals = batch.sample(rng, B)
    batch.set_goals(goals)
    singles = [make(1) for _ in range(B)]
    for i, s in enumerate(singles):
        s.set_goals(goals[i : i + 1])
    qs = [q[i : i + 1] for i in range(B)]
    qds = [qd[i : i + 1] for i in range(B)]
    G = batch.num_goals
    for k in range(dt_steps):
        t = k * batch.simulator.dt
        action = rng.uniform(-1, 1, (B, G, 2))
        r = batch.step(q, qd, t, action)
        for i, s in enumerate(singles):
            ri = s.step(qs[i], qds[i], t, action[i : i + 1])
            np.testing.assert_allclose(r.q[i], ri.q[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(r.qd[i], ri.qd[0], rtol=0, atol=1e-12)
            np.testing.assert_allclose(r.lyapunov_after[i], ri.lyapunov_after[0], rtol=1e-12)
            assert r.substeps[i] == ri.substeps[0]
            assert r.min_clearance[i] == pytest.approx(ri.min_clearance[0], abs=1e-12)
            qs[i], qds[i] = ri.q, ri.qd
        q, qd = r.q, r.qd


# --- success and errors ---------------------------------------------------------------------


def test_2d_success_needs_position_and_speed():
    task = GoalReaching2D()
    g = np.asarray(task.params.goal)
    assert task.success(g[None], np.zeros((1, 2)))[0]
    assert not task.success(g[None] + 0.2, np.zeros((1, 2)))[0]
    assert not task.success(g[None], np.array([[1.0, 0.0]]))[0]
    np.testing.assert_allclose(task.goal_error(g[None] + [[1.0, 0.0]]), [[[1.0, 0.0]]])


def test_multi_robot_success_needs_every_robot():
    task = MultiRobotGoalReaching()
    q = task.goal[0].reshape(1, -1).copy()
    assert task.success(q, np.zeros_like(q))[0]
    q[0, 5] += 1.0
    assert not task.success(q, np.zeros_like(q))[0]


def test_formation_error_measures_largest_edge_error():
    task = FormationPreservation()
    q, _ = task.reference_start()
    q = q.copy()
    q[8] += 0.01  # move robot 4 by 1 cm in x
    err = task.formation_error(q[None])[0]
    assert 0.0 < err <= 0.01 + 1e-12


def test_formation_leader_reaches_goal_and_keeps_pentagon():
    """Spiral leader, one leg from the reference start: arrives, formation error < 1 mm, no
    collision, V never rises.  Regression thresholds: margins around this code's values at
    commit 3a94ba5 (arrival 15.18 s, largest edge error 0.26 mm)."""
    task = FormationPreservation(nominal="spiral")
    q, qd = task.reference_start()
    q, qd = q[None], qd[None]
    dt = task.simulator.dt
    worst = 0.0
    for k in range(int(25.0 / dt)):
        r = task.step(q, qd, k * dt)
        q, qd = r.q, r.qd
        worst = max(worst, task.formation_error(q)[0])
        assert r.min_clearance[0] > 0
        assert r.lyapunov_after[0] <= r.lyapunov_before[0] + 1e-9 * max(1, r.lyapunov_before[0])
        if task.success(q, qd)[0]:
            break
    assert task.success(q, qd)[0], "leader did not reach its goal within 25 s"
    assert 10.0 < (k + 1) * dt < 22.0
    assert worst < 1e-3
    assert worst > 1e-5  # the measurement is not vacuous


@pytest.mark.parametrize("shape, axis", [((1, 2), 1), ((7, 2), -1), ((5, 10, 2), 2), ((3, 4), 0)])
def test_norms_are_numpys_bit_for_bit(shape, axis):
    x = np.random.default_rng(len(shape)).standard_normal(shape) * 1e3
    np.testing.assert_array_equal(norms(x, axis=axis), np.linalg.norm(x, axis=axis))


@pytest.mark.parametrize("params_class", [FormationParams, MultiRobotParams])
def test_bad_walls_or_wall_scale_raise_and_good_walls_are_stored_as_floats(params_class):
    with pytest.raises(ValueError, match="walls must be a box"):
        params_class(walls=(1.0, -1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="wall_scale must be positive"):
        params_class(wall_scale=0.0)
    assert params_class(walls=[-1, 1, -2, 2]).walls == (-1.0, 1.0, -2.0, 2.0)
