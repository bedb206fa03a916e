"""Task maps: Jacobians and curvature terms against finite differences, and every structured
pullback against the generic dense one ``(Jᵀ(f − M J̇ẋ), JᵀMJ)``."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rmp_gym.rmp import (
    BoxDistance,
    CircleDistance,
    CirclesDistance,
    Compose,
    Offset,
    PairwiseDistance,
    Select,
    TaskMap,
)
from rmp_gym.rmp.maps import MapCache, blocks_to_dense

B = 3
H = 1e-5  # central-difference step; truncation ~H², round-off ~1e-16/H


def fd_jacobian(m: TaskMap, x: np.ndarray) -> np.ndarray:
    """``∂ψ/∂x`` by central differences, ``(B, m, n)``."""
    cols = []
    for j in range(x.shape[1]):
        e = np.zeros_like(x)
        e[:, j] = H
        cols.append((m.value(x + e) - m.value(x - e)) / (2 * H))
    return np.stack(cols, axis=-1)


def fd_jdot_xd(m: TaskMap, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """``d/dt [J(x + t ẋ)] ẋ`` at ``t = 0`` by central differences."""
    Jp, Jm = m.jacobian(x + H * xd), m.jacobian(x - H * xd)
    return np.einsum("bmn,bn->bm", (Jp - Jm) / (2 * H), xd)


def fd_jdot_xd_from_value(m: TaskMap, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
    """``J̇ẋ = d²/dt² ψ(x + t ẋ)`` at ``t = 0`` (independent of the analytic Jacobian)."""
    h = 1e-4
    return (m.value(x + h * xd) - 2 * m.value(x) + m.value(x - h * xd)) / h**2


# ---------------------------------------------------------------------------------------------
# map factories: each returns (map, x, xd) with a state away from singularities


def _points(rng, N, dim, min_sep=0.5, spread=3.0):
    """N points with pairwise distances ≥ min_sep (rejection sampling)."""
    while True:
        p = rng.uniform(-spread, spread, size=(B, N, dim))
        d = np.linalg.norm(p[:, :, None] - p[:, None], axis=-1) + np.eye(N) * 1e9
        if d.min() > min_sep:
            return p.reshape(B, N * dim)


def make_offset(rng):
    return Offset(rng.normal(size=4)), rng.normal(size=(B, 4)), rng.normal(size=(B, 4))


def make_offset_per_instance(rng):
    return Offset(rng.normal(size=(B, 6))), rng.normal(size=(B, 6)), rng.normal(size=(B, 6))


def make_select(rng):
    return Select(7, [5, 0, 3]), rng.normal(size=(B, 7)), rng.normal(size=(B, 7))


def make_circle(rng, K=1, dim=2):
    c = rng.normal(size=dim)
    x = (c + rng.uniform(1.5, 4, (B, K, 1)) * _unit(rng, (B, K, dim))).reshape(B, K * dim)
    return CircleDistance(c, 1.3, num_points=K, dim=dim), x, rng.normal(size=(B, K * dim))


def make_circle_per_instance(rng, K=3):
    c = rng.normal(size=(B, 2))
    x = (c[:, None] + rng.uniform(1.5, 4, (B, K, 1)) * _unit(rng, (B, K, 2))).reshape(B, 2 * K)
    return CircleDistance(c, 0.7, num_points=K), x, rng.normal(size=(B, 2 * K))


def make_circles_per_instance(rng, K=4):
    """One point and K circles with per-instance centres and radii, the point outside all."""
    radii = rng.uniform(0.3, 1.5, (B, K))
    x = rng.normal(size=(B, 2))
    away = radii + rng.uniform(0.3, 3.0, (B, K))
    centers = x[:, None] + away[..., None] * _unit(rng, (B, K, 2))
    return CirclesDistance(centers, radii), x, rng.normal(size=(B, 2))


def make_circles_shared_dim3(rng, K=2):
    radii = rng.uniform(0.3, 1.5, K)
    x = rng.normal(size=(B, 3))
    centers = x[0] + (radii + 2.0)[:, None] * _unit(rng, (K, 3))
    return CirclesDistance(centers, radii), x, rng.normal(size=(B, 3))


def make_box(rng):
    low = rng.uniform(-5, -3, 2)
    return BoxDistance(low, -low, scale=0.7), rng.uniform(-2, 2, (B, 2)), rng.normal(size=(B, 2))


def _unit(rng, shape):
    v = rng.normal(size=shape)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def all_pairs(N):
    return np.array([(i, j) for i in range(N) for j in range(i + 1, N)])


def make_pairwise_all(rng, N=5, dim=2):
    m = PairwiseDistance(N, all_pairs(N), offset=1.0, scale=1.0, dim=dim)
    return m, _points(rng, N, dim), rng.normal(size=(B, N * dim))


def make_pairwise_collision_scale(rng, N=4):
    m = PairwiseDistance(N, all_pairs(N), offset=0.4, scale=0.4)
    return m, _points(rng, N, 2), rng.normal(size=(B, N * 2))


def make_pairwise_formation(rng):
    edges = [(0, 1), (0, 2), (0, 3), (0, 4), (1, 2), (2, 3), (3, 4)]
    offsets = rng.uniform(0.3, 0.6, len(edges))
    m = PairwiseDistance(5, edges, offset=offsets, scale=1.0)
    return m, _points(rng, 5, 2), rng.normal(size=(B, 10))


def make_pairwise_reversed_subset(rng):
    # pairs listed as (j, i) with j > i and a point that belongs to no pair
    m = PairwiseDistance(4, [(2, 0), (3, 1)], offset=[0.5, 0.2], scale=2.0)
    return m, _points(rng, 4, 2), rng.normal(size=(B, 8))


def make_compose_select_offset(rng):
    m = Compose(Select(6, [2, 3]), Offset(rng.normal(size=2)))
    return m, rng.normal(size=(B, 6)), rng.normal(size=(B, 6))


def make_compose_select_circle(rng):
    c, x, xd = make_circle(rng, K=2)
    m = Compose(Select(7, [4, 5, 0, 1]), c)
    X = rng.normal(size=(B, 7))
    X[:, [4, 5, 0, 1]] = x
    return m, X, rng.normal(size=(B, 7))


def make_compose_select_pairwise(rng):
    p, x, _ = make_pairwise_all(rng, N=3)
    m = Compose(Select(8, [6, 7, 0, 1, 2, 3]), p)
    X = rng.normal(size=(B, 8))
    X[:, [6, 7, 0, 1, 2, 3]] = x
    return m, X, rng.normal(size=(B, 8))


def make_compose_nonlinear_first(rng):
    # a curved inner map: distances of 3 points to a circle, then an offset of those distances
    c, x, xd = make_circle(rng, K=3)
    return Compose(c, Offset(rng.normal(size=3))), x, xd


def make_compose_nested(rng):
    p, x, _ = make_pairwise_formation(rng)
    inner = Compose(Select(12, list(range(2, 12))), p)
    m = Compose(inner, Select(7, [6, 0, 3]))
    X = rng.normal(size=(B, 12))
    X[:, 2:] = x
    return m, X, rng.normal(size=(B, 12))


FACTORIES = {
    "offset": make_offset,
    "offset_per_instance": make_offset_per_instance,
    "select": make_select,
    "circle_K1": make_circle,
    "circle_K4": lambda rng: make_circle(rng, K=4),
    "circle_K2_dim3": lambda rng: make_circle(rng, K=2, dim=3),
    "circle_per_instance": make_circle_per_instance,
    "circles_per_instance": make_circles_per_instance,
    "circles_shared_dim3": make_circles_shared_dim3,
    "box": make_box,
    "pairwise_all": make_pairwise_all,
    "pairwise_all_dim3": lambda rng: make_pairwise_all(rng, N=4, dim=3),
    "pairwise_collision_scale": make_pairwise_collision_scale,
    "pairwise_formation": make_pairwise_formation,
    "pairwise_reversed_subset": make_pairwise_reversed_subset,
    "compose_select_offset": make_compose_select_offset,
    "compose_select_circle": make_compose_select_circle,
    "compose_select_pairwise": make_compose_select_pairwise,
    "compose_nonlinear_first": make_compose_nonlinear_first,
    "compose_nested": make_compose_nested,
}
NAMES = sorted(FACTORIES)


def _close(a, b, tol):
    scale = max(1.0, np.abs(b).max())
    np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale)


@pytest.mark.parametrize("name", NAMES)
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=8, deadline=None)
def test_jacobian_and_curvature_against_finite_differences(name, seed):
    m, x, xd = FACTORIES[name](np.random.default_rng(seed))
    J = m.jacobian(x)
    assert J.shape == (B, m.out_dim, m.in_dim)
    _close(J, fd_jacobian(m, x), 1e-7)
    jd = m.jdot_xd(x, xd)
    assert jd.shape == (B, m.out_dim)
    _close(jd, fd_jdot_xd(m, x, xd), 1e-7)
    _close(jd, fd_jdot_xd_from_value(m, x, xd), 1e-5)

    # the pushforward agrees with value, J ẋ and (where it keeps one) J̇ẋ
    y, yd, cache = m.forward(x, xd)
    _close(y, m.value(x), 1e-14)
    _close(yd, np.einsum("bmn,bn->bm", J, xd), 1e-13)
    if cache.jdot_xd is not None:
        _close(cache.jdot_xd, jd, 1e-12)


def _random_blocks(rng, m_dim, kind):
    """A child metric in block form: 1-d diagonal blocks, dense (K = 1), or 2×2 blocks."""
    if kind == "diag":
        return rng.uniform(0.1, 3.0, (B, m_dim, 1, 1))
    d = m_dim if kind == "dense" else 2
    A = rng.normal(size=(B, m_dim // d, d, d))
    return A @ A.transpose(0, 1, 3, 2) + 0.1 * np.eye(d)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("kind", ["diag", "dense", "blocks2"])
@given(seed=st.integers(0, 2**31 - 1))
@settings(max_examples=5, deadline=None)
def test_structured_pullback_equals_dense_pullback(name, kind, seed):
    rng = np.random.default_rng(seed)
    m, x, xd = FACTORIES[name](rng)
    if kind == "blocks2" and m.out_dim % 2:
        kind = "dense"
    Mb = _random_blocks(rng, m.out_dim, kind)
    f = rng.normal(size=(B, m.out_dim))
    _, _, cache = m.forward(x, xd)
    f_x, M_x = m.pullback(cache, f, Mb)

    J = m.jacobian(x)
    Md = blocks_to_dense(Mb)
    expect_f = np.einsum("bmn,bm->bn", J, f - np.einsum("bij,bj->bi", Md, m.jdot_xd(x, xd)))
    expect_M = np.einsum("bmi,bmk,bkj->bij", J, Md, J)
    assert f_x.shape == (B, m.in_dim) and M_x.shape == (B, m.in_dim, m.in_dim)
    _close(f_x, expect_f, 1e-12)
    _close(M_x, expect_M, 1e-12)

    # the base class's generic pullback, fed a dense cache, agrees too
    dense = MapCache(x, xd, m.jdot_xd(x, xd), {"J": J})
    g_f, g_M = TaskMap.pullback(m, dense, f, Mb)
    _close(g_f, expect_f, 1e-12)
    _close(g_M, expect_M, 1e-12)


def test_blocks_to_dense():
    rng = np.random.default_rng(0)
    Mb = rng.normal(size=(2, 3, 2, 2))
    D = blocks_to_dense(Mb)
    assert D.shape == (2, 6, 6)
    for k in range(3):
        np.testing.assert_array_equal(D[:, 2 * k : 2 * k + 2, 2 * k : 2 * k + 2], Mb[:, k])
    mask = np.kron(np.eye(3), np.ones((2, 2))) == 0
    assert np.all(D[:, mask] == 0)
    np.testing.assert_array_equal(blocks_to_dense(Mb[:, :1]), Mb[:, 0])


def test_known_values():
    # obstacle map of the 2D example at its start state: independent values, the authors'
    # reference implementation (docs/theory.md §4)
    m = CircleDistance(np.zeros(2), 1.0)
    s, sd, _ = m.forward(np.array([[2.5, -3.2]]), np.array([[-1.0, 1.0]]))
    np.testing.assert_allclose(s[0, 0], 3.06078810, atol=1e-8)
    np.testing.assert_allclose(sd[0, 0], -1.40366842, atol=1e-8)
    # pair distance with the relative velocity in its curvature term (docs/theory.md §2.3):
    # analytic values, the robots move together so δ̇ = 0 and J̇ẋ = 0
    p = PairwiseDistance(2, [(0, 1)], offset=1.0, scale=1.0)
    x = np.array([[0.0, 0.0, 2.0, 0.0]])
    xd = np.array([[0.0, 1.0, 0.0, 1.0]])  # both robots move together: δ̇ = 0
    s, sd, cache = p.forward(x, xd)
    assert s[0, 0] == pytest.approx(1.0) and sd[0, 0] == 0.0 and cache.jdot_xd[0, 0] == 0.0


def test_take_restricts_per_instance_parameters():
    rng = np.random.default_rng(1)
    goals = rng.normal(size=(4, 2))
    centers = rng.normal(size=(4, 2))
    m = Compose(Offset(goals), CircleDistance(centers, 0.5))
    x = rng.normal(size=(4, 2)) * 5
    idx = np.array([3, 1])
    np.testing.assert_allclose(m.take(idx).value(x[idx]), m.value(x)[idx])
    shared = Offset(goals[0])
    assert shared.take(idx) is shared
    circles, x, _ = make_circles_per_instance(rng)
    idx = np.array([2, 0])
    np.testing.assert_allclose(circles.take(idx).value(x[idx]), circles.value(x)[idx])
    box = BoxDistance([-1.0, -2.0], [1.0, 2.0])
    assert box.take(idx) is box


def test_circles_and_box_known_values_and_in_place_layouts():
    centers = np.array([[[3.0, 0.0], [0.0, -2.0]]])
    radii = np.array([[1.0, 0.5]])
    m = CirclesDistance(centers, radii)
    s, sd, _ = m.forward(np.zeros((1, 2)), np.array([[1.0, 0.0]]))
    np.testing.assert_allclose(s, [[2.0, 3.0]])  # (3 − 1)/1, (2 − 0.5)/0.5
    np.testing.assert_allclose(sd, [[-1.0, 0.0]])
    centers[0, 0] = [0.0, 2.0]  # the task moves an obstacle: the map reads it in place
    np.testing.assert_allclose(m.value(np.zeros((1, 2))), [[1.0, 3.0]])
    box = BoxDistance([-1.0, -2.0], [1.0, 2.0], scale=0.5)
    np.testing.assert_allclose(box.value(np.array([[0.5, 1.0]])), [[3.0, 1.0, 6.0, 2.0]])


def test_invalid_maps_raise():
    with pytest.raises(ValueError, match="radius"):
        CircleDistance(np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="distinct"):
        Select(4, [1, 1])
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        Select(4, [0, 4])
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        Select(4, [-1])
    with pytest.raises(ValueError, match="two points"):
        PairwiseDistance(1, [(0, 0)])
    with pytest.raises(ValueError, match="itself"):
        PairwiseDistance(3, [(1, 1)])
    with pytest.raises(ValueError, match="twice"):
        PairwiseDistance(3, [(0, 1), (1, 0)])
    with pytest.raises(ValueError, match=r"\[0, 3\)"):
        PairwiseDistance(3, [(0, 3)])
    with pytest.raises(ValueError, match="scale"):
        PairwiseDistance(3, [(0, 1)], scale=0.0)
    with pytest.raises(ValueError, match="radii must be positive"):
        CirclesDistance(np.zeros((2, 2)), [1.0, 0.0])
    with pytest.raises(ValueError, match="centers must be"):
        CirclesDistance(np.zeros((2, 2)), np.ones(3))
    with pytest.raises(ValueError, match="high > low"):
        BoxDistance([0.0, 0.0], [1.0, 0.0])
    with pytest.raises(ValueError, match="scale"):
        BoxDistance([0.0], [1.0], scale=0.0)
    with pytest.raises(ValueError, match="Compose"):
        Compose(Select(4, [0, 1, 2]), Offset(np.zeros(2)))
