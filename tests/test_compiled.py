"""The compiled path (rmp_gym.rmp.fused, numba kernels) agrees with the numpy reference to
1e-12 on random trees, states and actions: every field of the evaluation, the Lyapunov
function and resolve (against the numpy resolve and dense solves), including where resolve
is undefined."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rmp_gym.rmp import (
    BoxDistance,
    CircleDistance,
    CirclesDistance,
    ClfLeaf,
    CollisionAvoidance,
    CollisionAvoidanceParams,
    Compose,
    Damper,
    DamperParams,
    DistancePreservation,
    DistancePreservationParams,
    GoalAttractor,
    GoalAttractorParams,
    Node,
    Offset,
    PairwiseDistance,
    RMPTree,
    Select,
    SingularMetricError,
    fused,
    resolve,
)
from rmp_gym.rmp import tree as tree_module
from rmp_gym.rmp.fused import numpy_path

pytestmark = pytest.mark.skipif(not fused.ENABLED, reason="numba is not installed")

TOL = 1e-12
NOMINALS = ("potential", "spiral", "sinusoidal", "gds")


def numpy_tree(tree: RMPTree) -> RMPTree:
    """The same tree on the numpy path (evaluate it within ``numpy_path``)."""
    with numpy_path():
        ref = RMPTree(tree.root, tree.dim)
    assert ref._fused is None
    return ref


def close(a, b, what):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, f"{what}: shapes {a.shape} and {b.shape}"
    scale = max(1.0, float(np.nanmax(np.abs(b)))) if b.size else 1.0
    np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL * scale, err_msg=what)


def compare(tree, q, qd, t, actions, strict=True):
    """Evaluate and take V on both paths; assert every field agrees."""
    assert tree._fused is not None, "the tree should run the compiled path"
    got, V, V_leaf = tree.evaluate(q, qd, t, actions, strict), None, None
    if strict:
        V, V_leaf = tree.lyapunov(q, qd), tree.lyapunov(q, qd, per_leaf=True)
    ref = numpy_tree(tree)
    with numpy_path():
        want = ref.evaluate(q, qd, t, actions, strict)
        V_ref, V_ref_leaf = ref.lyapunov(q, qd), ref.lyapunov(q, qd, per_leaf=True)
    for key in ("a", "f", "M", "vdot", "bound"):
        close(getattr(got, key), getattr(want, key), key)
    assert list(got.leaves) == list(want.leaves)
    for name, w in want.leaves.items():
        g = got.leaves[name]
        for key in ("f", "M", "vdot", "bound"):
            close(getattr(g, key), getattr(w, key), f"{name}.{key}")
        for key in w.geometry._fields:
            close(getattr(g.geometry, key), getattr(w.geometry, key), f"{name}.{key}")
        assert (g.clf is None) == (w.clf is None)
        if w.clf is not None:
            for key in ("nominal", "multiplier", "slack", "alpha"):
                close(getattr(g.clf, key), getattr(w.clf, key), f"{name}.clf.{key}")
            # the constraint's activity may differ only where λ is round-off
            differ = g.clf.active != w.clf.active
            assert np.all(np.abs(w.clf.multiplier[differ]) < 1e-12)
    if strict:
        close(V, V_ref, "V")
        for name, v in V_ref_leaf.items():
            close(V_leaf[name], v, f"V[{name}]")


def tree_2d(rng, B, clf, per_instance, radius, gate):
    goal = rng.uniform(-4, 4, (B, 2) if per_instance else 2)
    center = rng.uniform(-0.5, 0.5, (B, 2) if per_instance else 2)
    attractor = GoalAttractorParams(
        w_u=rng.uniform(2, 10), sigma=rng.uniform(0.5, 2), alpha=rng.uniform(0.5, 3)
    )
    leaf = GoalAttractor(attractor, name="goal")
    if clf is not None:
        leaf = ClfLeaf(leaf, **clf)
    root = Node()
    root.add(Offset(goal), leaf)
    obstacle = CollisionAvoidanceParams(epsilon=0.2, eta=rng.choice([0.0, 0.5]), gate=gate)
    root.add(CircleDistance(center, radius), CollisionAvoidance(obstacle, name="obstacle"))
    return RMPTree(root, 2)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    B=st.sampled_from([1, 3, 17]),
    clf=st.booleans(),
    nominal=st.sampled_from(NOMINALS),
    rate=st.sampled_from(["metric", "plain"]),
    weight=st.sampled_from(["identity", "inverse_metric"]),
    projection=st.booleans(),
    action=st.booleans(),
    per_instance=st.booleans(),
    radius=st.sampled_from([1.0, 0.7]),
    gate=st.sampled_from(["quadratic", "exponential"]),
)
def test_2d_trees_agree_with_numpy(
    seed,
    B,
    clf,
    nominal,
    rate,
    weight,
    projection,
    action,
    per_instance,
    radius,
    gate,
):
    rng = np.random.default_rng(seed)
    options = None
    if clf:
        options = dict(nominal=nominal, rate=rate, weight=weight, projection=projection)
    tree = tree_2d(rng, B, options, per_instance, radius, gate)
    q = rng.uniform(2, 5, (B, 2)) * rng.choice([-1, 1], (B, 2))
    qd = rng.uniform(-2, 2, (B, 2))
    t = rng.uniform(0, 20, B) if rng.random() < 0.5 else float(rng.uniform(0, 20))
    actions = {"goal": rng.uniform(-1, 1, (B, 1, 2))} if clf and action else None
    compare(tree, q, qd, t, actions)


def team_tree(rng, N, clf, gate, R, eta=0.0):
    pairs = np.array([(i, j) for i in range(N) for j in range(i + 1, N)])
    goals = rng.uniform(-10, 10, 2 * N)
    leaf = GoalAttractor(name="goal")
    if clf:
        leaf = ClfLeaf(leaf, nominal=rng.choice(NOMINALS))
    root = Node()
    root.add(Offset(goals), leaf)
    params = CollisionAvoidanceParams(epsilon=1e-8, gate=gate, eta=eta)
    root.add(
        PairwiseDistance(N, pairs, offset=R, scale=R), CollisionAvoidance(params, name="pairs")
    )
    return RMPTree(root, 2 * N)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    N=st.sampled_from([2, 5, 10, 40]),
    B=st.sampled_from([1, 4, 20]),
    clf=st.booleans(),
    gate=st.sampled_from(["quadratic", "exponential"]),
    R=st.sampled_from([1.0, 0.6]),
)
def test_team_trees_agree_with_numpy(seed, N, B, clf, gate, R):
    rng = np.random.default_rng(seed)
    tree = team_tree(rng, N, clf, gate, R)
    th = 2 * np.pi * np.arange(N) / N
    ring = max(10.0, 2.5 / (2 * np.sin(np.pi / N))) * np.stack([np.cos(th), np.sin(th)], 1)
    q = ring.reshape(-1) + 0.2 * rng.standard_normal((B, 2 * N))
    qd = rng.standard_normal((B, 2 * N))
    actions = {"goal": rng.uniform(-1, 1, (B, N, 2))} if clf else None
    compare(tree, q, qd, rng.uniform(0, 5), actions)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), B=st.sampled_from([1, 6]))
def test_formation_style_trees_agree_with_numpy(seed, B):
    """Select-then-Offset goal, damper, collision and distance preservation edges."""
    rng = np.random.default_rng(seed)
    N = 5
    dim = 2 * N
    pairs = np.array([(i, j) for i in range(N) for j in range(i + 1, N)])
    edges = np.array([(0, 1), (1, 2), (2, 3), (3, 4), (4, 0)])
    root = Node()
    root.add(
        Compose(Select(dim, [0, 1]), Offset(rng.uniform(-5, 5, (B, 2)))),
        ClfLeaf(GoalAttractor(name="goal"), nominal="sinusoidal"),
    )
    root.add(Offset(np.zeros(dim)), Damper(DamperParams(w=0.05, eta=1.5), name="damper"))
    root.add(
        PairwiseDistance(N, pairs, offset=0.5, scale=0.5),
        CollisionAvoidance(CollisionAvoidanceParams(epsilon=1e-6), name="collision"),
    )
    root.add(
        PairwiseDistance(N, edges, offset=rng.uniform(1.5, 2.5, len(edges))),
        DistancePreservation(DistancePreservationParams(gain=2.0), name="formation"),
    )
    tree = RMPTree(root, dim)
    th = 2 * np.pi * np.arange(N) / N
    q = (2 * np.stack([np.cos(th), np.sin(th)], 1)).reshape(-1)
    q = q + 0.1 * rng.standard_normal((B, dim))
    qd = rng.standard_normal((B, dim))
    actions = {"goal": rng.uniform(-1, 1, (B, 2))}
    compare(tree, q, qd, rng.uniform(0, 9, B), actions)


def test_non_finite_states_give_nan_where_numpy_does():
    rng = np.random.default_rng(1)
    tree = tree_2d(rng, 4, dict(nominal="spiral"), False, 1.0, "quadratic")
    q = rng.uniform(2, 4, (4, 2))
    q[1, 0] = np.nan
    q[2] = tree.root.edges[1][0].center  # on the obstacle's centre: s = −1
    qd = rng.uniform(-1, 1, (4, 2))
    got = tree.evaluate(q, qd, 0.0, None, strict=False).a
    with numpy_path(), np.errstate(all="ignore"):
        ref = numpy_tree(tree).evaluate(q, qd, 0.0, None, strict=False).a
    np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
    close(got[~np.isnan(ref)], ref[~np.isnan(ref)], "a")


def random_metrics(rng, B, n, rank=None):
    A = rng.standard_normal((B, n, rank or n))
    return A @ A.transpose(0, 2, 1) + (0.0 if rank else 0.1) * np.eye(n)


@pytest.mark.parametrize("n", [2, 3, 7, 20, 70, 130])
@pytest.mark.parametrize("B", [1, 5, 40])
def test_resolve_agrees_with_numpy_and_dense_solves(n, B):
    rng = np.random.default_rng(n * 100 + B)
    M = random_metrics(rng, B, n)
    f = rng.standard_normal((B, n))
    a = resolve(f, M)
    close(a, tree_module._numpy_resolve(f, M), "a vs numpy")
    dense = np.linalg.solve(M, f[..., None])[..., 0]
    np.testing.assert_allclose(a, dense, rtol=1e-9, atol=1e-9 * np.abs(dense).max())
    residual = np.einsum("bij,bj->bi", M, a) - f
    assert np.abs(residual).max() < 1e-10 * np.abs(M).max() * np.abs(a).max()


@pytest.mark.parametrize("n", [2, 6, 80])
def test_resolve_flags_the_same_instances_as_numpy(n):
    rng = np.random.default_rng(n)
    M = random_metrics(rng, 6, n)
    M[1] = random_metrics(rng, 1, n, rank=n - 1)[0]  # singular
    M[2] = -M[2]  # indefinite
    M[3, 0, 0] = np.inf
    f = rng.standard_normal((6, n))
    f[4, 0] = np.nan
    a = resolve(f, M, strict=False)
    ref = tree_module._numpy_resolve(f, M, strict=False)
    np.testing.assert_array_equal(np.isnan(a).any(axis=1), np.isnan(ref).any(axis=1))
    assert np.isnan(a[1:5]).all() and np.isfinite(a[[0, 5]]).all()
    with pytest.raises(SingularMetricError, match="instance 1"):
        resolve(f, M)


@pytest.mark.parametrize("n", [3, 20])
def test_resolve_gives_each_instance_the_same_bits_whatever_its_lanes(n):
    """The kernel factorises ``LANES`` instances side by side (one by one in a small batch):
    an instance's solution and flag are the same bit for bit alone, at any place in a batch,
    and beside failures."""
    from rmp_gym.rmp import _kernels

    B = 2 * _kernels.LANES + 7  # two full lane blocks and a partial one
    rng = np.random.default_rng(n)
    M = random_metrics(rng, B, n)
    f = rng.standard_normal((B, n))
    bad = [0, _kernels.LANES - 1, _kernels.LANES, B - 1]  # at the blocks' edges
    M[bad[0]] = -M[bad[0]]
    M[bad[1], 1, 1] = np.nan
    M[bad[2]] = random_metrics(rng, 1, n, rank=n - 1)[0]
    f[bad[3], 2] = np.inf
    a, ok, failed = _kernels.resolve(f, M, tree_module._PIVOT_TOL)
    assert failed == len(bad) and np.flatnonzero(~ok).tolist() == bad
    order = rng.permutation(B)
    a_shuffled, ok_shuffled, _ = _kernels.resolve(f[order], M[order], tree_module._PIVOT_TOL)
    np.testing.assert_array_equal(ok_shuffled, ok[order])
    np.testing.assert_array_equal(a_shuffled[ok_shuffled], a[order][ok[order]])
    for b in (1, _kernels.LANES + 1, B - 2):
        alone, ok_alone, _ = _kernels.resolve(f[b : b + 1], M[b : b + 1], tree_module._PIVOT_TOL)
        assert ok_alone[0]
        np.testing.assert_array_equal(alone[0], a[b])
    none, _, failed = _kernels.resolve(f[:0], M[:0], tree_module._PIVOT_TOL)
    assert none.shape == (0, n) and failed == 0


def lane_case(which: str, B: int):
    """``(tree, q, qd, t, actions)``: a team of 6 (pairs, damped) or a cluttered tree with
    per-instance goals and circles (each lane reads its own rows), B instances."""
    rng = np.random.default_rng(11)
    if which == "team":
        N = 6
        tree = team_tree(rng, N, True, "quadratic", 0.6, eta=0.5)
        th = 2 * np.pi * np.arange(N) / N
        ring = 10.0 * np.stack([np.cos(th), np.sin(th)], 1).reshape(-1)
        q, qd = ring + 0.2 * rng.standard_normal((B, 2 * N)), rng.standard_normal((B, 2 * N))
        actions = {"goal": rng.uniform(-1, 1, (B, N, 2))}
    else:
        tree = cluttered_tree(rng, B, True)
        q, qd = free_states(rng, tree, B)
        actions = {"goal": rng.uniform(-1, 1, (B, 2))}
    return tree, q, qd, rng.uniform(0, 5, B), actions


@pytest.mark.parametrize("which", ["team", "cluttered"])
def test_a_tree_gives_each_instance_the_same_bits_wherever_it_sits(which):
    """Resolve and the pairs compute ``LANES`` and ``PAIR_LANES`` instances side by side:
    over several lane blocks (with per-instance goals and circles in the cluttered tree), an
    instance's acceleration, rate bound and leaf forces are the same bit for bit in a
    shuffled batch and alone, and agree with the numpy code."""
    from rmp_gym.rmp import _kernels

    B = 2 * _kernels.LANES + 7
    tree, q, qd, t, actions = lane_case(which, B)
    rng = np.random.default_rng(12)
    compare(tree, q, qd, t, actions)
    ev = tree.evaluate(q, qd, t, actions)
    order = rng.permutation(B)
    moved = tree.take(order).evaluate(
        q[order], qd[order], t[order], {"goal": actions["goal"][order]}
    )
    for b in (0, _kernels.LANES, B - 1):
        alone = tree.take([b]).evaluate(q[[b]], qd[[b]], t[[b]], {"goal": actions["goal"][[b]]})
        np.testing.assert_array_equal(alone.a[0], ev.a[b])
    np.testing.assert_array_equal(moved.a, ev.a[order])
    np.testing.assert_array_equal(moved.bound, ev.bound[order])
    for name, leaf in ev.leaves.items():
        np.testing.assert_array_equal(moved.leaves[name].f, leaf.f[order], err_msg=name)


@pytest.mark.parametrize("which", ["team", "cluttered"])
def test_the_whole_tree_stage_is_the_edges_evaluation_bit_for_bit(which):
    """The whole-tree stage (``tree_stage``, which asks the distance edges for no leaf
    outputs) and ``RMPTree.evaluate`` (which keeps them) add the same pullbacks: the same
    acceleration and rate bound bit for bit, in one span and in several."""
    from rmp_gym.rmp import _kernels

    B = 2 * _kernels.LANES + 7
    tree, q, qd, t, actions = lane_case(which, B)
    ev = tree.evaluate(q, qd, t, actions)
    for spans in (1, 5):
        a, bound = _kernels.tree_stage(
            q, qd, t, *tree.program(actions, B), tree_module._PIVOT_TOL, spans
        )
        np.testing.assert_array_equal(a, ev.a)
        np.testing.assert_array_equal(bound, ev.bound)


def test_trees_the_kernels_do_not_cover_run_numpy():
    inner = Node()
    inner.add(Offset(np.zeros(2)), GoalAttractor(name="goal"))
    root = Node()
    root.add(Offset(np.ones(2)), inner)
    assert RMPTree(root, 2)._fused is None

    class MyAttractor(GoalAttractor):
        pass

    root = Node()
    root.add(Offset(np.ones(2)), MyAttractor(name="goal"))
    assert RMPTree(root, 2)._fused is None
    root = Node()
    root.add(Offset(np.ones(2)), GoalAttractor(name="goal"))
    assert RMPTree(root, 2)._fused is not None


def test_a_gds_leaf_given_an_action_raises_on_both_paths():
    tree = tree_2d(np.random.default_rng(0), 1, None, False, 1.0, "quadratic")
    q, qd = np.array([[2.5, -3.2]]), np.array([[-1.0, 1.0]])
    with pytest.raises(ValueError, match="takes no action"):
        tree.evaluate(q, qd, 0.0, {"goal": np.zeros((1, 1, 2))})
    with numpy_path(), pytest.raises(ValueError, match="takes no action"):
        numpy_tree(tree).evaluate(q, qd, 0.0, {"goal": np.zeros((1, 1, 2))})


@pytest.mark.parametrize("num_neighbors", [0, 1, 4, 9])
def test_team_observation_kernel_is_the_numpy_observation_bit_for_bit(num_neighbors):
    from rmp_gym.envs.multi_robot import MultiRobotCore

    core = MultiRobotCore(7, num_robots=10, num_neighbors=num_neighbors)
    rng = np.random.default_rng(num_neighbors)
    core.reset(rng, np.arange(7), None)
    core.qd[:] = rng.standard_normal(core.qd.shape)
    core.t[:] = rng.uniform(0, 30, 7)
    core.q[3, 2:4] = core.q[3, 6:8]  # a tie: two robots at the same distance from the others
    core.q[4] = np.round(core.q[4])  # more ties
    index = np.array([5, 0, 3])
    got, got_some = core.observe(), core.observe(index)
    with numpy_path():
        want, want_some = core.observe(), core.observe(index)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(got_some, want_some)


def test_goals_that_do_not_broadcast_raise_instead_of_reading_past_them():
    root = Node()
    root.add(Offset(np.zeros((3, 2))), GoalAttractor(name="goal"))
    tree = RMPTree(root, 2)
    q = np.ones((3, 2))
    tree.evaluate(q, q)
    with pytest.raises(ValueError, match="broadcast"):
        tree.evaluate(np.ones((5, 2)), np.ones((5, 2)))
    with pytest.raises(ValueError, match="broadcast"):
        tree.lyapunov(np.ones((5, 2)), np.ones((5, 2)))


def simulator_pair(tree, clearance, B):
    """A simulator of ``tree`` on the compiled path and one of the same tree on numpy."""
    from rmp_gym.sim import Simulator

    assert tree.program({}, B) is not None, "the tree should have a compiled substep"
    return Simulator(tree, 0.1, clearance), Simulator(numpy_tree(tree), 0.1, clearance)


def compare_steps(tree, clearance, q, qd, t, actions):
    """One control period on both paths: every field of the StepResult agrees."""
    fast, ref = simulator_pair(tree, clearance, len(q))
    got = fast.step(q, qd, t, actions)
    with numpy_path():
        want = ref.step(q, qd, t, actions)
    for key in ("q", "qd", "t", "lyapunov_before", "lyapunov_after", "bound_integral"):
        close(getattr(got, key), getattr(want, key), key)
    close(got.min_clearance, want.min_clearance, "min_clearance")
    np.testing.assert_array_equal(got.substeps, want.substeps)
    np.testing.assert_array_equal(got.depth_limit_hit, want.depth_limit_hit)
    return got


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    B=st.sampled_from([1, 5]),
    nominal=st.sampled_from(NOMINALS),
    projection=st.booleans(),
    per_instance=st.booleans(),
)
def test_the_compiled_substep_is_the_numpy_substep_2d(seed, B, nominal, projection, per_instance):
    """RK4 stages, V at the end, step control and the clearance on the interpolant."""
    rng = np.random.default_rng(seed)
    options = dict(nominal=nominal, projection=projection)
    tree = tree_2d(rng, B, options, per_instance, 1.0, "quadratic")
    center = tree.root.edges[1][0].center

    def clearance(x):
        c = np.broadcast_to(center, (B, 2))
        c = np.tile(c, (len(x) // B, 1))
        return np.linalg.norm(x - c, axis=1) - 1.0

    q = rng.uniform(1.3, 4, (B, 2)) * rng.choice([-1, 1], (B, 2))
    qd = rng.uniform(-3, 3, (B, 2))
    actions = {"goal": rng.uniform(-1, 1, (B, 1, 2))}
    compare_steps(tree, clearance, q, qd, rng.uniform(0, 20, B), actions)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), N=st.sampled_from([3, 10, 40]), B=st.sampled_from([1, 7]))
def test_the_compiled_substep_is_the_numpy_substep_for_teams(seed, N, B):
    """Teams up to 40 robots: a root of 80 coordinates (above 64, where the numpy resolve
    is LAPACK's and the whole-tree kernels once stopped)."""
    rng = np.random.default_rng(seed)
    tree = team_tree(rng, N, True, "quadratic", 1.0)
    th = 2 * np.pi * np.arange(N) / N
    radius = max(6.0, 2.5 / (2 * np.sin(np.pi / N)))
    q = (radius * np.stack([np.cos(th), np.sin(th)], 1)).reshape(-1)
    q = q + 0.2 * rng.standard_normal((B, 2 * N))
    qd = 2.0 * rng.standard_normal((B, 2 * N))
    compare_steps(tree, None, q, qd, 0.0, {"goal": rng.uniform(-1, 1, (B, N, 2))})


def test_a_substep_that_leaves_the_finite_numbers_stays_put_on_both_paths():
    """An instance whose start is the obstacle's centre (resolve undefined) is rolled back,
    with bound 0, on the compiled path as on numpy; the clearance is asked at the same
    points of the interpolant."""
    from rmp_gym.sim import integrator

    rng = np.random.default_rng(3)
    tree = tree_2d(rng, 3, dict(nominal="spiral"), False, 1.0, "quadratic")
    q = rng.uniform(2, 4, (3, 2))
    q[1] = tree.root.edges[1][0].center
    qd = rng.uniform(-1, 1, (3, 2))
    t = np.zeros(3)
    asked = []

    def clearance(x):
        asked.append(x.copy())
        return x.sum(axis=1)

    got = integrator._substep(tree, clearance, q, qd, t, 0.05, {}, None)
    with numpy_path(), np.errstate(all="ignore"):
        want = integrator._substep(numpy_tree(tree), clearance, q, qd, t, 0.05, {}, None)
    np.testing.assert_array_equal(got[4], want[4])
    assert got[4].tolist() == [False, True, False]
    for i, what in enumerate(("q1", "qd1", "bound", "V1", "lost", "clearance")):
        close(got[i], want[i], what)
    close(asked[0], asked[1], "the clearance's sample points")


def test_a_tree_listing_a_distance_edge_first_agrees_to_round_off():
    """The substep kernel adds block edges before distance edges; another order is a
    different sum of the same terms."""
    rng = np.random.default_rng(5)
    tree = tree_2d(rng, 4, dict(nominal="sinusoidal"), True, 1.0, "exponential")
    tree = RMPTree(Node(tree.root.edges[::-1]), 2)
    q = rng.uniform(2, 4, (4, 2))
    qd = rng.uniform(-1, 1, (4, 2))
    compare_steps(tree, None, q, qd, rng.uniform(0, 9, 4), {"goal": rng.uniform(-1, 1, (4, 2))})


@pytest.mark.parametrize(
    "sigma, alpha", [(1.0, 1.0), (0.1, 1.0), (2.0, 20.0), (3.0, 0.1), (0.1, 50.0), (0.5, 0.5)]
)
def test_the_goal_potential_interpolant_is_the_quadrature_to_round_off(sigma, alpha):
    """The compiled V interpolates the numpy code's Gauss–Legendre rule in r: over every
    panel, near the goal and past 10σ it agrees to 1e-14 of the potential's scale."""
    leaf = GoalAttractor(GoalAttractorParams(w_u=10.0, sigma=sigma, alpha=alpha), name="goal")
    root = Node()
    root.add(Offset(np.zeros(2)), leaf)
    tree = RMPTree(root, 2)
    rng = np.random.default_rng(7)
    r = np.concatenate([rng.uniform(0, 12 * sigma, 4000), [0.0, 1e-9, 10 * sigma]])
    angle = rng.uniform(0, 2 * np.pi, len(r))
    q = r[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    got = tree.lyapunov(q, np.zeros_like(q))
    with numpy_path():
        want = numpy_tree(tree).lyapunov(q, np.zeros_like(q))
    scale = 10.0 * (alpha * 12 * sigma + sigma)  # the size of Φ over the range
    assert np.abs(got - want).max() <= 1e-14 * scale


def cluttered_tree(rng, B, per_instance, nominal="potential"):
    """A robot among K circles (``CirclesDistance``) inside a box (``BoxDistance``)."""
    K = 5
    shape = (B, K) if per_instance else (K,)
    centers = rng.uniform(-3, 3, shape + (2,))
    radii = rng.uniform(0.2, 0.6, shape)
    root = Node()
    root.add(
        Offset(rng.uniform(-3, 3, (B, 2))), ClfLeaf(GoalAttractor(name="goal"), nominal=nominal)
    )
    circles = CollisionAvoidanceParams(epsilon=0.2, eta=rng.choice([0.0, 0.5]))
    root.add(CirclesDistance(centers, radii), CollisionAvoidance(circles, name="obstacles"))
    walls = CollisionAvoidanceParams(epsilon=1e-3, gate="exponential")
    root.add(
        BoxDistance([-4.0, -4.5], [4.5, 4.0], scale=0.7), CollisionAvoidance(walls, name="walls")
    )
    return RMPTree(root, 2)


def free_states(rng, tree, B):
    """Random states at least half a radius from every circle and 0.5 from the walls of
    ``cluttered_tree``: nearer, the barriers' metrics (s⁻⁴) make resolve ill-conditioned and
    round-off of different summation orders exceeds 1e-12."""
    circles = tree.root.edges[1][0]
    q = rng.uniform(-3.5, 3.5, (B, 2))
    for _ in range(200):
        bad = (circles.value(q) < 0.5).any(axis=1)
        if not bad.any():
            return q, rng.uniform(-2, 2, (B, 2))
        q[bad] = rng.uniform(-3.5, 3.5, (bad.sum(), 2))
    raise AssertionError("no free states")


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    B=st.sampled_from([1, 6]),
    per_instance=st.booleans(),
    nominal=st.sampled_from(NOMINALS),
)
def test_circles_and_box_trees_agree_with_numpy(seed, B, per_instance, nominal):
    """The cluttered task's edges: one point to K circles with per-instance centres and
    radii, and to a box's walls (a plane geometry, J̇ = 0)."""
    rng = np.random.default_rng(seed)
    tree = cluttered_tree(rng, B, per_instance, nominal)
    q, qd = free_states(rng, tree, B)
    actions = {"goal": rng.uniform(-1, 1, (B, 2))}
    compare(tree, q, qd, rng.uniform(0, 9, B), actions)
    compare_steps(tree, None, q, qd, rng.uniform(0, 9, B), actions)


def test_circles_moved_in_place_are_read_by_the_kernels():
    """The task moves its obstacles by writing into the map's arrays; the compiled path
    sees the new layout, as numpy does."""
    rng = np.random.default_rng(11)
    tree = cluttered_tree(rng, 3, True)
    q, qd = free_states(rng, tree, 3)
    circles = tree.root.edges[1][0]
    before = tree.evaluate(q, qd).a.copy()
    circles.centers[:] = rng.uniform(-3, 3, circles.centers.shape)
    circles.radii[:] = 0.1
    q, qd = free_states(rng, tree, 3)
    compare(tree, q, qd, 0.0, None)
    assert not np.allclose(tree.evaluate(q, qd).a, before)


@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    B=st.sampled_from([1, 4]),
    nominal=st.sampled_from(["potential", "gds"]),
    per_instance=st.booleans(),
)
def test_3d_trees_agree_with_numpy(seed, B, nominal, per_instance):
    """Blocks and points of dimension 3: the edge kernels' and potentials' general branch
    (planar ones are compiled with the dimension known; the substep calls the same edge
    kernels)."""
    rng = np.random.default_rng(seed)
    goal = rng.uniform(-4, 4, (B, 3) if per_instance else 3)
    center = rng.uniform(-0.5, 0.5, 3)
    root = Node()
    leaf = GoalAttractor(GoalAttractorParams(w_u=rng.uniform(2, 10)), name="goal", dim=3)
    root.add(Offset(goal), ClfLeaf(leaf, nominal=nominal))
    root.add(Offset(np.zeros(3)), Damper(DamperParams(w=0.5), name="damper", dim=3))
    obstacle = CollisionAvoidance(CollisionAvoidanceParams(epsilon=0.2), name="obstacle")
    root.add(CircleDistance(center, 1.0, dim=3), obstacle)
    tree = RMPTree(root, 3)
    q = rng.uniform(1.3, 4, (B, 3)) * rng.choice([-1, 1], (B, 3))
    qd = rng.uniform(-3, 3, (B, 3))
    actions = {"goal": rng.uniform(-1, 1, (B, 1, 3))}
    compare(tree, q, qd, rng.uniform(0, 20, B), actions)


@settings(max_examples=10, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    B=st.sampled_from([1, 11]),
    gate=st.sampled_from(["quadratic", "exponential"]),
)
def test_3d_teams_agree_with_numpy(seed, B, gate):
    """Pairs of points of dimension 3: the pair kernel's general branch (planar pairs are
    compiled with the dimension and the leaf kind known), over more than one block of
    lanes."""
    rng = np.random.default_rng(seed)
    N = 4
    pairs = np.array([(i, j) for i in range(N) for j in range(i + 1, N)])
    root = Node()
    leaf = GoalAttractor(name="goal", dim=3)
    root.add(Offset(rng.uniform(-6, 6, 3 * N)), ClfLeaf(leaf, nominal="potential"))
    params = CollisionAvoidanceParams(epsilon=1e-8, gate=gate)
    team = PairwiseDistance(N, pairs, offset=0.6, scale=0.6, dim=3)
    root.add(team, CollisionAvoidance(params, name="pairs"))
    tree = RMPTree(root, 3 * N)
    corners = 6.0 * np.eye(N, 3).reshape(-1)  # points 6 apart on the axes and at 0
    q = corners + 0.3 * rng.standard_normal((B, 3 * N))
    qd = rng.standard_normal((B, 3 * N))
    actions = {"goal": rng.uniform(-1, 1, (B, N, 3))}
    compare(tree, q, qd, rng.uniform(0, 20, B), actions)
