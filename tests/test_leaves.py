"""GDS leaves: M, ξ, ∇Φ, damping and energy against finite differences of ``metric()`` and
``potential()``; the goal potential against an independent quadrature; reference values."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rmp_gym.rmp import (
    CollisionAvoidance,
    CollisionAvoidanceParams,
    Damper,
    DamperParams,
    DistancePreservation,
    DistancePreservationParams,
    GoalAttractor,
    GoalAttractorParams,
)

B, K = 3, 2
H = 1e-6


def _basis(shape, i):
    e = np.zeros(shape)
    e.reshape(shape[0], shape[1], -1)[:, :, i] = 1.0
    return e


def fd_geometry(leaf, z, zd):
    """Independent ``(M, ξ, ∇Φ)`` from finite differences of ``G = metric()`` and ``Φ``.

    ``M = G + ½ Σ_i ż_i ∂_ż g_i``;  ``ξ = (Σ_j ∂G/∂z_j ż_j) ż − ½ ∇_z(żᵀGż)``.
    """
    d = z.shape[-1]
    G = leaf.metric(z, zd)
    dG_dzd = []  # ∂G/∂ż_b, (B, K, d, d) each
    dG_dz = []
    grad_E = []
    grad_phi = []

    def energy(zz):
        return np.einsum("bki,bkij,bkj->bk", zd, leaf.metric(zz, zd), zd)

    for b in range(d):
        e = H * _basis(z.shape, b)
        dG_dzd.append((leaf.metric(z, zd + e) - leaf.metric(z, zd - e)) / (2 * H))
        dG_dz.append((leaf.metric(z + e, zd) - leaf.metric(z - e, zd)) / (2 * H))
        grad_E.append((energy(z + e) - energy(z - e)) / (2 * H))
        grad_phi.append((leaf.potential(z + e) - leaf.potential(z - e)) / (2 * H))
    # Ξ[:, b] = ½ (∂G/∂ż_b) ż
    Xi = 0.5 * np.stack([np.einsum("bkij,bkj->bki", dG, zd) for dG in dG_dzd], axis=-1)
    Gz = sum(dG * zd[..., j, None, None] for j, dG in enumerate(dG_dz))
    xi = np.einsum("bkij,bkj->bki", Gz, zd) - 0.5 * np.stack(grad_E, axis=-1)
    return G, G + Xi, xi, np.stack(grad_phi, axis=-1)


def _close(a, b, tol):
    np.testing.assert_allclose(a, b, rtol=tol, atol=tol * max(1.0, np.abs(b).max()))


def check_leaf(leaf, z, zd, eta, tol=1e-6):
    g = leaf.geometry(z, zd)
    G, M, xi, grad_phi = fd_geometry(leaf, z, zd)
    d = z.shape[-1]
    assert g.M.shape == (B, K, d, d) and g.xi.shape == z.shape
    assert g.grad_phi.shape == z.shape and g.energy.shape == (B, K)
    _close(g.M, M, tol)
    _close(g.xi, xi, tol)
    _close(g.grad_phi, grad_phi, tol)
    _close(g.energy, np.einsum("bki,bkij,bkj->bk", zd, G, zd), 1e-12)
    _close(g.damping, eta * np.einsum("bkij,bkj->bki", G, zd), 1e-12)
    # the GDS RMP and its certificate terms
    ev = leaf.evaluate(z, zd)
    _close(ev.f, -g.grad_phi - g.damping - g.xi, 1e-14)
    np.testing.assert_array_equal(ev.M, g.M)
    dissipation = -eta * np.einsum("bki,bkij,bkj->b", zd, G, zd)
    _close(ev.vdot, dissipation, 1e-12)
    _close(ev.bound, dissipation, 1e-12)
    terms = np.abs(zd) * (np.abs(ev.f) + np.abs(g.xi) + np.abs(g.grad_phi))
    np.testing.assert_allclose(
        ev.vdot,
        np.einsum("bki,bki->b", zd, ev.f + g.xi + g.grad_phi),
        rtol=0,
        atol=1e-13 * max(1.0, terms.max()),
    )
    # V = Σ ½ żᵀGż + Φ
    V = (0.5 * np.einsum("bki,bkij,bkj->bk", zd, G, zd) + leaf.potential(z)).sum(axis=1)
    _close(leaf.lyapunov(z, zd), V, 1e-13)


GOAL_PARAMS = [
    GoalAttractorParams(),
    GoalAttractorParams(w_u=10, w_l=0.01, sigma=0.1, alpha=1, gain=1, eta=1),  # formation leader
    GoalAttractorParams(w_u=3.0, w_l=0.5, sigma=2.0, alpha=4.0, gain=2.5, eta=0.0),
    GoalAttractorParams(w_u=1.0, w_l=1.0, sigma=1.0, alpha=0.3, gain=1.0, eta=0.7),
]


@pytest.mark.parametrize("params", GOAL_PARAMS, ids=range(len(GOAL_PARAMS)))
@pytest.mark.parametrize("dim", [2, 3])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_goal_attractor_against_finite_differences(params, dim, seed):
    rng = np.random.default_rng(seed)
    scale = 3 * params.sigma
    z = rng.normal(size=(B, K, dim)) * scale
    z[0, 0] *= 1e-3  # close to the goal
    z[1, 1] *= 1e-5
    zd = rng.normal(size=(B, K, dim))
    check_leaf(GoalAttractor(params, dim=dim), z, zd, params.eta)


def test_goal_attractor_at_the_goal():
    leaf = GoalAttractor()
    z = np.zeros((1, 1, 2))
    g = leaf.geometry(z, np.array([[[0.3, -0.2]]]))
    assert np.all(np.isfinite(g.grad_phi)) and np.all(g.grad_phi == 0)
    assert leaf.potential(z)[0, 0] == 0.0
    # ∇Φ is continuous at the goal (no dead zone): ∇Φ ≈ gain·w_u·α·z for small z
    for scale in (1e-9, 1e-6, 1e-4):
        z = np.array([[[1.0, -2.0]]]) * scale
        r = np.linalg.norm(z)
        expect = (9.0 * np.exp(-0.5 * r**2) + 1.0) * np.tanh(r) / r * z
        np.testing.assert_allclose(leaf.geometry(z, z)[2], expect, rtol=1e-13)


def simpson(f, a, b, n=20001):
    x = np.linspace(a, b, n)
    w = np.ones(n)
    w[1:-1:2], w[2:-1:2] = 4, 2
    return (b - a) / (n - 1) / 3 * np.sum(w * f(x))


@pytest.mark.parametrize(
    "params",
    GOAL_PARAMS
    + [
        GoalAttractorParams(sigma=0.5, alpha=10.0),
        GoalAttractorParams(w_u=50.0, w_l=2.0, sigma=3.0, alpha=3.0, gain=0.2),
        GoalAttractorParams(sigma=1.0, alpha=50.0),  # ασ large: tanh's poles near the axis
        GoalAttractorParams(w_l=0.01, alpha=0.01),  # log cosh of a small argument
    ],
    ids=range(len(GOAL_PARAMS) + 4),
)
@pytest.mark.parametrize("r", [1e-3, 0.05, 0.4, 1.0, 2.7, 6.0, 15.0, 60.0])
def test_goal_potential_against_quadrature(params, r):
    p = params

    def integrand(rho):
        w = (p.w_u - p.w_l) * np.exp(-0.5 * rho**2 / p.sigma**2) + p.w_l
        return p.gain * w * np.tanh(p.alpha * rho)

    # split at a few σ so that Simpson resolves both the Gaussian and the long linear tail
    knots = sorted({0.0, min(r, 20 / p.alpha), min(r, 12 * p.sigma), r})
    expect = sum(simpson(integrand, a, b) for a, b in zip(knots[:-1], knots[1:]))
    direction = np.array([0.6, -0.8])
    got = GoalAttractor(p).potential((r * direction)[None, None])[0, 0]
    assert got == pytest.approx(expect, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("gate", ["quadratic", "exponential"])
@pytest.mark.parametrize("sign", [-1.0, 1.0])
@pytest.mark.parametrize("eta", [0.0, 0.3])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_collision_avoidance_against_finite_differences(gate, sign, eta, seed):
    rng = np.random.default_rng(seed)
    params = CollisionAvoidanceParams(
        epsilon=rng.choice([0.2, 1e-8, 1.0]),
        eta=eta,
        alpha_b=rng.choice([1e-5, 0.1]),
        gate=gate,
        gate_sigma=rng.uniform(0.3, 2.0),
    )
    z = rng.uniform(0.3, 3.0, (B, K, 1))
    zd = sign * rng.uniform(0.05, 2.0, (B, K, 1))
    leaf = CollisionAvoidance(params)
    check_leaf(leaf, z, zd, eta, tol=1e-6)
    # the metric is a gated barrier weight: g = s⁻⁴ u(ṡ), ε when receding
    G = leaf.metric(z, zd)[..., 0, 0]
    if sign > 0:
        _close(G, params.epsilon * z[..., 0] ** -4, 1e-14)
    _close(leaf.potential(z), 0.5 * params.alpha_b * z[..., 0] ** -8, 1e-14)


@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=10, deadline=None)
def test_distance_preservation_against_finite_differences(seed):
    rng = np.random.default_rng(seed)
    p = DistancePreservationParams(
        gain=rng.uniform(0.1, 3), eta=rng.uniform(0, 5), w=rng.uniform(0.1, 10)
    )
    z, zd = rng.normal(size=(B, K, 1)), rng.normal(size=(B, K, 1))
    check_leaf(DistancePreservation(p), z, zd, p.eta)
    g = DistancePreservation(p).geometry(z, zd)
    _close(g.grad_phi, p.gain * p.w * z, 1e-14)


@pytest.mark.parametrize("dim", [1, 2, 3])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=5, deadline=None)
def test_damper_against_finite_differences(dim, seed):
    rng = np.random.default_rng(seed)
    p = DamperParams(w=rng.uniform(0.01, 2), eta=rng.uniform(0, 3))
    z, zd = rng.normal(size=(B, K, dim)), rng.normal(size=(B, K, dim))
    leaf = Damper(p, dim=dim)
    check_leaf(leaf, z, zd, p.eta)
    _close(leaf.evaluate(z, zd).f, -p.eta * p.w * zd, 1e-14)


# ---------------------------------------------------------------------------------------------
# Independent values: the authors' reference implementation (docs/theory.md §4), to the digits
# it prints (the damped obstacle force to 4 decimals, hence its 5e-5).


@pytest.mark.parametrize(
    "s, sd, eta, f, M",
    [
        (0.5, -0.7, 0.0, 21.65888, 18.88),
        (0.5, 0.4, 0.0, 2.06848, 3.2),
        (2.0, -1.5, 0.0, 0.3445313281, 0.29375),
        (0.5, -0.7, 0.3, 23.9773, 18.88),
    ],
)
def test_obstacle_leaf_reference_values(s, sd, eta, f, M):
    leaf = CollisionAvoidance(CollisionAvoidanceParams(epsilon=0.2, eta=eta))
    ev = leaf.evaluate(np.array([[[s]]]), np.array([[[sd]]]))
    assert ev.f[0, 0, 0] == pytest.approx(f, abs=5e-5 if eta else 1e-9)
    assert ev.M[0, 0, 0, 0] == pytest.approx(M, abs=1e-10)


def test_goal_attractor_reference_values():
    ev = GoalAttractor().evaluate(np.array([[[0.4, -0.3]]]), np.array([[[0.7, 0.2]]]))
    np.testing.assert_allclose(ev.f[0, 0], [-15.4441981478, -0.1166116642], atol=1e-9)
    np.testing.assert_allclose(ev.M[0, 0], 8.9424721233 * np.eye(2), atol=1e-9)


# ---------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize(
    "make",
    [
        lambda: GoalAttractorParams(w_u=0.5, w_l=1.0),
        lambda: GoalAttractorParams(w_l=0.0),
        lambda: GoalAttractorParams(sigma=0.0),
        lambda: GoalAttractorParams(alpha=-1.0),
        lambda: GoalAttractorParams(eta=-0.1),
        lambda: GoalAttractorParams(gain=0.0),
        lambda: CollisionAvoidanceParams(epsilon=0.0),
        lambda: CollisionAvoidanceParams(alpha_b=0.0),
        lambda: CollisionAvoidanceParams(eta=-1.0),
        lambda: CollisionAvoidanceParams(gate="cubic"),
        lambda: CollisionAvoidanceParams(gate="exponential", gate_sigma=0.0),
        lambda: DistancePreservationParams(w=0.0),
        lambda: DistancePreservationParams(gain=-1.0),
        lambda: DistancePreservationParams(eta=-1.0),
        lambda: DamperParams(w=0.0),
        lambda: DamperParams(eta=-1.0),
    ],
)
def test_invalid_params_raise(make):
    with pytest.raises(ValueError):
        make()


def test_gds_leaf_rejects_an_action():
    with pytest.raises(ValueError, match="takes no action"):
        GoalAttractor().evaluate(np.zeros((1, 1, 2)), np.zeros((1, 1, 2)), action=np.zeros(2))
