"""QP-CLF baselines: known QP instances, and the constraints' algebra on a real tree."""

import numpy as np
import pytest

pytest.importorskip("daqp")

from rmp_gym.qp_clf import QpClfTree, leaf_jacobians, solve_clf_qp  # noqa: E402
from rmp_gym.tasks import GoalReaching2D, MultiRobotGoalReaching  # noqa: E402


def test_feasible_instance_is_the_projection():
    # min ½‖u‖² s.t. u₀ ≤ −1 → u = (−1, 0)
    u = solve_clf_qp(np.zeros(2), np.array([[1.0, 0.0]]), np.array([-1.0]))
    np.testing.assert_allclose(u, [-1.0, 0.0], atol=1e-12)


def test_feasible_nominal_is_kept():
    u = solve_clf_qp(np.array([3.0, 1.0]), np.array([[1.0, 1.0]]), np.array([10.0]))
    np.testing.assert_allclose(u, [3.0, 1.0], atol=1e-12)


def test_infeasible_instance_is_reported():
    # u₀ ≤ −1 and −u₀ ≤ −1 cannot both hold.
    A, b = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])
    assert solve_clf_qp(np.zeros(2), A, b) is None


def test_a_backend_that_raises_counts_as_a_failed_qp(monkeypatch):
    """OSQP's setup raises on some near-contact rows; that QP is failed (``None``), not the
    whole evaluation."""
    import qpsolvers

    from rmp_gym.qp import solve_qp

    def reject(*args, **kwargs):
        raise RuntimeError("data validation error")

    monkeypatch.setattr(qpsolvers, "solve_qp", reject)
    assert solve_qp(np.eye(2), np.zeros(2), np.array([[1.0, 0.0]]), np.array([1.0]), "osqp") is None
    with pytest.raises(ValueError, match="unknown QP solver"):
        solve_qp(np.eye(2), np.zeros(2), np.array([[1.0, 0.0]]), np.array([1.0]), "cvx")


def test_slack_relaxation_splits_the_conflict():
    # ½u² + ½ρ(δ₁² + δ₂²), u − δ₁ ≤ −1, −u − δ₂ ≤ −1: by symmetry u = 0, δ = (1, 1).
    A, b = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])
    u = solve_clf_qp(np.zeros(2), A, b, "qp-clf-slack", slack_weight=1.0)
    np.testing.assert_allclose(u, [0.0, 0.0], atol=1e-9)
    # a heavier slack weight pulls u toward neither side either, but a nominal breaks the tie
    u = solve_clf_qp(np.array([4.0, 0.0]), A, b, "qp-clf-slack", slack_weight=1.0)
    assert 0.0 < u[0] < 4.0


def _random_states(task, rng, n):
    q, qd, goal = task.sample(rng, n)
    task.set_goals(goal)
    return q, qd


@pytest.mark.parametrize("Task", [GoalReaching2D, MultiRobotGoalReaching])
def test_constraint_rows_give_the_true_lyapunov_rate(Task):
    """V̇_k = A_k u + c_k along any acceleration u: compare Σ_k with a finite difference."""
    rng = np.random.default_rng(0)
    task = Task(batch=4, nominal="spiral", projection=False)
    q, qd = _random_states(task, rng, 4)
    qd = qd + rng.normal(size=qd.shape)
    qp = QpClfTree(task.tree, "qp-clf-slack")
    ev = task.tree.evaluate(q, qd)
    A, b, alpha, c = qp.constraints(ev, q, qd)
    u = rng.normal(size=q.shape)
    h = 1e-5
    V = task.tree.lyapunov
    fd = V(q + h * qd + 0.5 * h**2 * u, qd + h * u) - V(q - h * qd + 0.5 * h**2 * u, qd - h * u)
    fd /= 2 * h
    analytic = np.einsum("bcn,bn->b", A, u) + c.sum(axis=1)
    np.testing.assert_allclose(analytic, fd, rtol=1e-5, atol=1e-6)


def test_hard_qp_satisfies_every_constraint_when_feasible():
    rng = np.random.default_rng(1)
    task = MultiRobotGoalReaching(batch=6, nominal="potential", projection=False)
    q, qd = _random_states(task, rng, 6)
    qd = qd + rng.normal(size=qd.shape)
    qp = QpClfTree(task.tree, "qp-clf")
    out = qp.evaluate(q, qd)
    A, b, _, _ = qp.constraints(task.tree.evaluate(q, qd), q, qd)
    assert (~out.infeasible).any()
    for i in np.flatnonzero(~out.infeasible):
        assert np.all(A[i] @ out.a[i] <= b[i] + 1e-6 * (1 + np.abs(b[i])))
        assert out.vdot[i] <= out.bound[i] + 1e-6 * (1 + abs(out.bound[i]))


def test_leaf_jacobians_match_finite_differences():
    rng = np.random.default_rng(2)
    task = MultiRobotGoalReaching(batch=2, nominal="potential", projection=False)
    q, qd = _random_states(task, rng, 2)
    jac = leaf_jacobians(task.tree, q, qd)
    h = 1e-6
    states = task.tree.leaf_states
    for name, (J, _) in jac.items():
        zp = states(q + h * qd, qd)[name][0].reshape(2, -1)
        zm = states(q - h * qd, qd)[name][0].reshape(2, -1)
        np.testing.assert_allclose(
            np.einsum("bmn,bn->bm", J, qd), (zp - zm) / (2 * h), rtol=1e-6, atol=1e-7
        )


def test_needs_an_unprojected_tree():
    task = GoalReaching2D(nominal="potential", projection=True)
    with pytest.raises(ValueError, match="projection=False"):
        QpClfTree(task.tree)
    with pytest.raises(ValueError, match="unknown QP controller"):
        QpClfTree(GoalReaching2D(nominal="potential", projection=False).tree, "lqr")


def test_hard_braking_is_always_feasible():
    """Why the hard QP-CLF never reports infeasibility in these tasks: every row is
    ``ż_kᵀ M_k J_k u ≤ b_k`` with ``J_k q̇ = ż_k`` and ``M_k ≻ 0``, so ``u = −k q̇`` makes each
    row ``−k ż_kᵀ M_k ż_k`` and satisfies all of them for k large enough."""
    rng = np.random.default_rng(1)
    task = MultiRobotGoalReaching(batch=6, nominal="potential", projection=False)
    q, qd = _random_states(task, rng, 6)
    qd = qd + 3.0 * rng.normal(size=qd.shape)
    qp = QpClfTree(task.tree, "qp-clf")
    A, b, _, _ = qp.constraints(task.tree.evaluate(q, qd), q, qd)
    u = -1e6 * qd
    assert np.all(np.einsum("bcn,bn->bc", A, u) <= b)
    assert not qp.evaluate(q, qd).infeasible.any()


def test_infeasible_qp_falls_back_to_the_nominal(monkeypatch):
    import rmp_gym.qp_clf as qp_clf

    rng = np.random.default_rng(2)
    task = GoalReaching2D(batch=3, nominal="potential", projection=False)
    q, qd = _random_states(task, rng, 3)
    qp = QpClfTree(task.tree, "qp-clf")
    monkeypatch.setattr(qp_clf, "solve_clf_qp", lambda *args, **kw: None)
    out = qp.evaluate(q, qd)
    assert out.infeasible.all()
    np.testing.assert_array_equal(out.a, task.tree.evaluate(q, qd).a)
    np.testing.assert_array_equal(qp.pop_infeasible(), [True, True, True])
    assert not qp.pop_infeasible().any()  # popped: cleared
