"""The CLF projection (paper eq. (23), docs/theory.md §5.2): feasibility, minimality in the
P-norm against independent solvers, the ClfLeaf's constraint and diagnostics, and the nominals."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rmp_gym.rmp import (
    NOMINALS,
    ClfLeaf,
    CollisionAvoidance,
    CollisionAvoidanceParams,
    Damper,
    DamperParams,
    DistancePreservation,
    DistancePreservationParams,
    GoalAttractor,
    GoalAttractorParams,
    project_halfspace,
)
from rmp_gym.rmp.nominal import speed_gate


def _spd(rng, shape, d):
    A = rng.normal(size=shape + (d, d))
    return A @ np.swapaxes(A, -1, -2) + 0.05 * np.eye(d)


def _kkt(f_d, n, b, P):
    """min ½(f − f_d)ᵀP(f − f_d) s.t. nᵀf = b, by a dense KKT solve (one instance)."""
    d = len(f_d)
    A = np.zeros((d + 1, d + 1))
    A[:d, :d], A[:d, d], A[d, :d] = P, n, n
    sol = np.linalg.solve(A, np.concatenate([P @ f_d, [b]]))
    return sol[:d], sol[d]


@pytest.mark.parametrize("weight", ["identity", "inverse_metric"])
@given(seed=st.integers(0, 2**31 - 1), d=st.integers(1, 4))
@settings(max_examples=40, deadline=None)
def test_projection_is_the_closest_feasible_point(weight, seed, d):
    rng = np.random.default_rng(seed)
    n_inst = 16
    f_d = rng.normal(size=(n_inst, d)) * 3
    normal = rng.normal(size=(n_inst, d))
    bound = rng.normal(size=n_inst) * 3
    metric = _spd(rng, (n_inst,), d) if weight == "inverse_metric" else None
    f, lam = project_halfspace(f_d, normal, bound, metric)
    assert f.shape == f_d.shape and lam.shape == (n_inst,)
    excess = np.einsum("bi,bi->b", normal, f_d) - bound
    lhs = np.einsum("bi,bi->b", normal, f)
    tol = 1e-12 * (1 + np.abs(bound) + np.abs(normal).sum(-1) * np.abs(f).sum(-1))
    assert np.all(lhs <= bound + tol)
    for i in range(n_inst):
        P = np.eye(d) if metric is None else np.linalg.inv(metric[i])
        if excess[i] <= 0:  # feasible nominal: unchanged
            assert lam[i] == 0.0
            np.testing.assert_array_equal(f[i], f_d[i])
            continue
        # active: equality, and the KKT point of the equality-constrained problem
        assert lam[i] > 0 and abs(lhs[i] - bound[i]) <= tol[i]
        f_kkt, mu = _kkt(f_d[i], normal[i], bound[i], P)
        np.testing.assert_allclose(f[i], f_kkt, rtol=1e-9, atol=1e-9 * np.abs(f_kkt).max())
        assert mu == pytest.approx(lam[i], rel=1e-8)  # P(f − f_d) = −μ n and f = f_d − λ P⁻¹n

        # no sampled feasible point is closer in the P-norm
        def dist(g, i=i, P=P):
            return np.einsum("...i,ij,...j->...", g - f_d[i], P, g - f_d[i])

        samples = f[i] + rng.normal(size=(4000, d)) * rng.choice([1e-3, 0.1, 3.0], (4000, 1))
        feasible = samples @ normal[i] <= bound[i]
        assert np.all(dist(samples[feasible]) >= dist(f[i]) * (1 - 1e-12))


def test_projection_zero_normal_and_broadcast_shapes():
    f_d = np.ones((2, 3, 2))
    f, lam = project_halfspace(f_d, np.zeros((2, 3, 2)), -np.ones((2, 3)))
    np.testing.assert_array_equal(f, f_d)
    assert np.all(lam == 0)
    f, lam = project_halfspace(f_d, np.ones((2, 3, 2)), np.zeros((2, 3)), np.eye(2) * 2)
    np.testing.assert_allclose(f, 0.0, atol=1e-15)  # (1,1)·f ≤ 0, moved along M n = 2(1, 1)
    np.testing.assert_allclose(lam, 0.5)


# ---------------------------------------------------------------------------------------------
# the ClfLeaf


def _goal_state(rng, B=4, K=3, speed=1.0):
    z = rng.normal(size=(B, K, 2)) * 2
    zd = rng.normal(size=(B, K, 2)) * speed
    return z, zd


GEOMETRIES = {
    "goal": lambda: GoalAttractor(),
    "leader": lambda: GoalAttractor(GoalAttractorParams(w_l=0.01, sigma=0.1, eta=1.0)),
    "goal3d": lambda: GoalAttractor(dim=3),
    "formation": lambda: DistancePreservation(DistancePreservationParams(w=10, eta=5)),
    "damper": lambda: Damper(DamperParams(w=0.5, eta=1.0)),
    "collision": lambda: CollisionAvoidance(CollisionAvoidanceParams(eta=0.5)),
}


def _state_for(name, rng, B=4, K=3, speed=1.0):
    d = 3 if name == "goal3d" else (1 if name in ("formation", "collision") else 2)
    z = rng.normal(size=(B, K, d)) * 2
    if name == "collision":
        z = rng.uniform(0.1, 3.0, (B, K, 1))
    zd = rng.normal(size=(B, K, d)) * speed
    return z, zd


@pytest.mark.parametrize("geom", sorted(GEOMETRIES))
@pytest.mark.parametrize("weight", ["identity", "inverse_metric"])
@pytest.mark.parametrize("rate", ["metric", "plain"])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_clf_leaf_enforces_its_constraint(geom, weight, rate, seed):
    rng = np.random.default_rng(seed)
    z, zd = _state_for(geom, rng, speed=rng.choice([1e-3, 1.0, 10.0]))
    g_leaf = GEOMETRIES[geom]()
    nominals = ["potential", "gds"] if z.shape[-1] != 2 else sorted(NOMINALS)
    nominal = nominals[rng.integers(len(nominals))]
    leaf = ClfLeaf(
        g_leaf, nominal=nominal, rate=rate, weight=weight, rate_coef=rng.uniform(0.1, 3.0)
    )
    action = rng.choice([-1.0, 1.0], size=z.shape) * rng.choice([1.0, 1e3])
    ev = leaf.evaluate(z, zd, t=rng.uniform(0, 30), action=action)
    g = ev.geometry
    d = ev.clf
    E = np.einsum("bki,bkij,bkj->bk", zd, g_leaf.metric(z, zd), zd)
    alpha = leaf.rate_coef * (E if rate == "metric" else np.einsum("bki,bki->bk", zd, zd))
    np.testing.assert_allclose(d.alpha, alpha, rtol=1e-13)
    b = -np.einsum("bki,bki->bk", zd, g.grad_phi + g.xi) - alpha
    lhs = np.einsum("bki,bki->bk", zd, ev.f)
    scale = 1 + np.abs(b) + np.einsum("bki,bki->bk", np.abs(zd), np.abs(d.nominal))
    assert np.all(lhs <= b + 1e-12 * scale)
    assert np.all(np.abs(lhs - b)[d.active] <= 1e-12 * scale[d.active])
    np.testing.assert_array_equal(ev.f[~d.active], d.nominal[~d.active])
    np.testing.assert_allclose(d.slack, b - lhs, rtol=0, atol=1e-12 * scale.max())
    assert np.all(d.multiplier >= 0) and np.all(d.active == (d.multiplier > 0))
    # the certificate terms: V̇_k = Σ ż(f + ξ + ∇Φ) ≤ −Σ α
    np.testing.assert_allclose(ev.bound, -alpha.sum(axis=1), rtol=1e-13)
    vdot = np.einsum("bki,bki->b", zd, ev.f + g.xi + g.grad_phi)
    np.testing.assert_allclose(ev.vdot, vdot, rtol=0, atol=1e-12 * scale.sum(1).max())
    assert np.all(ev.vdot <= ev.bound + 1e-12 * scale.sum(axis=1))
    # the projection moved the force along P⁻¹ż: the same as project_halfspace
    f, lam = project_halfspace(d.nominal, zd, b, g.M if weight == "inverse_metric" else None)
    np.testing.assert_allclose(ev.f, f, rtol=1e-12, atol=1e-12 * np.abs(f).max())
    np.testing.assert_array_equal(ev.M, g.M)


@pytest.mark.parametrize("weight", ["identity", "inverse_metric"])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=20, deadline=None)
def test_project_equals_qp_solution(weight, seed):
    """ClfLeaf.project is the solution of eq. (23) of the paper: compared with a dense KKT solve.

    Every leaf of the library has an isotropic metric block (w I, or 1-d), for which the
    P = M⁻¹ and P = I projections coincide, so the geometry gets a random anisotropic M."""
    rng = np.random.default_rng(seed)
    z, zd = _goal_state(rng, B=2, K=2)
    leaf = ClfLeaf(GoalAttractor(), weight=weight)
    g = leaf.geometry(z, zd)
    g = g._replace(M=_spd(rng, (2, 2), 2))
    f_d = rng.normal(size=z.shape) * 20
    ev = leaf.project(g, zd, f_d)
    b = -np.einsum("bki,bki->bk", zd, g.grad_phi + g.xi) - ev.clf.alpha
    for i in range(2):
        for k in range(2):
            if np.dot(zd[i, k], f_d[i, k]) <= b[i, k]:
                assert not ev.clf.active[i, k]
                continue
            P = np.eye(2) if weight == "identity" else np.linalg.inv(g.M[i, k])
            f_kkt, _ = _kkt(f_d[i, k], zd[i, k], b[i, k], P)
            np.testing.assert_allclose(ev.f[i, k], f_kkt, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("geom", ["goal", "leader", "goal3d", "formation", "damper", "collision"])
@pytest.mark.parametrize("weight", ["identity", "inverse_metric"])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=15, deadline=None)
def test_default_rate_never_projects_the_gds_nominal(geom, weight, seed):
    rng = np.random.default_rng(seed)
    z, zd = _state_for(geom, rng, B=8, K=3, speed=rng.choice([1e-2, 1.0, 30.0]))
    g_leaf = GEOMETRIES[geom]()
    leaf = ClfLeaf(g_leaf, nominal="gds", weight=weight)
    assert leaf.rate_coef == pytest.approx(g_leaf.params.eta / 2)
    ev = leaf.evaluate(z, zd)
    assert not ev.clf.active.any()
    np.testing.assert_array_equal(ev.f, g_leaf.evaluate(z, zd).f)
    np.testing.assert_array_equal(ev.clf.multiplier, 0.0)
    # and the zero action leaves it alone too
    ev = leaf.evaluate(z, zd, action=np.zeros(z.shape))
    assert not ev.clf.active.any()


def test_projection_off_passes_the_nominal_and_reports_violations():
    rng = np.random.default_rng(3)
    z, zd = _goal_state(rng, B=6, K=2)
    action = np.sign(zd)  # pushes along the velocity: pumps energy in
    on = ClfLeaf(GoalAttractor(), nominal="spiral").evaluate(z, zd, 2.0, action)
    off = ClfLeaf(GoalAttractor(), nominal="spiral", projection=False).evaluate(z, zd, 2.0, action)
    np.testing.assert_array_equal(off.f, off.clf.nominal)
    np.testing.assert_array_equal(off.clf.nominal, on.clf.nominal)
    np.testing.assert_array_equal(off.clf.active, on.clf.active)
    np.testing.assert_allclose(off.clf.multiplier, on.clf.multiplier)
    assert on.clf.active.any()
    assert np.all(off.clf.slack[off.clf.active] < 0)
    assert np.any(off.vdot > off.bound)
    assert np.all(on.vdot <= on.bound + 1e-9)


# ---------------------------------------------------------------------------------------------
# nominals and the learnable form


@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_nominal_formulas(seed):
    rng = np.random.default_rng(seed)
    z, zd = _goal_state(rng)
    leaf = GoalAttractor()
    g = leaf.geometry(z, zd)
    t = rng.uniform(0, 40)
    speed = np.linalg.norm(zd, axis=-1, keepdims=True)
    turned = np.stack([g.grad_phi[..., 1], -g.grad_phi[..., 0]], -1)
    np.testing.assert_array_equal(NOMINALS["potential"](g, zd, t), -g.grad_phi)
    np.testing.assert_allclose(NOMINALS["spiral"](g, zd, t), -g.grad_phi + speed * turned)
    np.testing.assert_allclose(
        NOMINALS["sinusoidal"](g, zd, t), -g.grad_phi + np.sin(t / 4) * speed * turned
    )
    np.testing.assert_allclose(NOMINALS["gds"](g, zd, t), leaf.evaluate(z, zd).f)
    # per-instance time
    ts = rng.uniform(0, 40, z.shape[0])
    per = NOMINALS["sinusoidal"](g, zd, ts)
    for b in range(z.shape[0]):
        np.testing.assert_allclose(per[b], NOMINALS["sinusoidal"](g, zd, ts[b])[b])
    # the learnable form: f_d = f_base + γ(‖ż‖) M (scale a)
    a = rng.uniform(-1, 1, z.shape)
    clf = ClfLeaf(leaf, nominal="spiral", action_scale=3.0, v_ref=0.5)
    gamma = np.minimum(speed / 0.5, 1.0)
    expect = NOMINALS["spiral"](g, zd, t) + gamma * np.einsum("bkij,bkj->bki", g.M, 3.0 * a)
    np.testing.assert_allclose(clf.nominal_force(g, zd, t, a), expect)
    np.testing.assert_allclose(speed_gate(zd, 0.5), gamma[..., 0])
    # flat actions (B, K·d) are accepted
    np.testing.assert_allclose(clf.nominal_force(g, zd, t, a.reshape(len(a), -1)), expect)


@pytest.mark.parametrize("nominal", sorted(NOMINALS))
def test_every_nominal_equals_the_potential_force_at_rest(nominal):
    rng = np.random.default_rng(0)
    z = rng.normal(size=(3, 2, 2))
    zd = np.zeros_like(z)
    leaf = ClfLeaf(GoalAttractor(), nominal=nominal)
    ev = leaf.evaluate(z, zd, t=1.3, action=rng.choice([-1.0, 1.0], z.shape))
    np.testing.assert_allclose(ev.f, -ev.geometry.grad_phi, rtol=1e-14)
    assert not ev.clf.active.any()


def test_invalid_clf_arguments_raise():
    g = GoalAttractor()
    with pytest.raises(ValueError, match="nominal"):
        ClfLeaf(g, nominal="pid")
    with pytest.raises(ValueError, match="rate"):
        ClfLeaf(g, rate="cubic")
    with pytest.raises(ValueError, match="weight"):
        ClfLeaf(g, weight="metric")
    with pytest.raises(ValueError, match="coefficient"):
        ClfLeaf(g, rate_coef=0.0)
    with pytest.raises(ValueError, match="coefficient"):  # η = 0: the default c = η/2 = 0
        ClfLeaf(CollisionAvoidance())
    with pytest.raises(ValueError, match="positive"):
        ClfLeaf(g, action_scale=0.0)
    with pytest.raises(ValueError, match="positive"):
        ClfLeaf(g, v_ref=-1.0)
    leaf = ClfLeaf(DistancePreservation(), nominal="spiral")
    with pytest.raises(ValueError, match="planar"):
        leaf.evaluate(np.ones((1, 1, 1)), np.ones((1, 1, 1)))
    with pytest.raises(ValueError):  # an action of the wrong size
        ClfLeaf(g).evaluate(np.ones((1, 2, 2)), np.ones((1, 2, 2)), action=np.ones(3))
