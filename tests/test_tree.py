"""The RMP-tree: reference values, the pullback against a dense computation from finite
differences, the induction lemma (V̇ along the resolved dynamics equals Σ ż(f + ξ + ∇Φ)) and the
certificate on random trees, batching, and bad input."""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rmp_gym.rmp import (
    CircleDistance,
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
)

# ---------------------------------------------------------------------------------------------
# the 2D example (its tree and start: docs/theory.md §3.1)

START_Q, START_QD = np.array([[2.5, -3.2]]), np.array([[-1.0, 1.0]])


def tree_2d(clf: bool = False, goal=(-3.0, 3.0), center=(0.0, 0.0), **clf_kw) -> RMPTree:
    root = Node()
    goal_leaf = GoalAttractor(name="goal")
    if clf:
        goal_leaf = ClfLeaf(goal_leaf, **clf_kw)
    root.add(Offset(np.asarray(goal, dtype=float)), goal_leaf)
    root.add(
        CircleDistance(np.asarray(center, dtype=float), 1.0),
        CollisionAvoidance(CollisionAvoidanceParams(epsilon=0.2), name="obstacle"),
    )
    return RMPTree(root, 2)


def test_2d_reference_values_at_the_start():
    """Independent values: the authors' reference implementation at the 2D start
    (docs/theory.md §4)."""
    ev = tree_2d().evaluate(START_Q, START_QD)
    np.testing.assert_allclose(ev.f[0], [1.35577219, -1.27674044], atol=1e-8)
    np.testing.assert_allclose(
        ev.M[0], [[1.01788078, -0.02288740], [-0.02288740, 1.02929587]], atol=1e-8
    )
    np.testing.assert_allclose(ev.a[0], [1.30471726, -1.21139013], atol=1e-8)
    s, sd = tree_2d().leaf_states(START_Q, START_QD)["obstacle"]
    assert s[0, 0, 0] == pytest.approx(3.06078810, abs=1e-8)
    assert sd[0, 0, 0] == pytest.approx(-1.40366842, abs=1e-8)


def _rk4(tree, q, qd, dt, steps, callback=None):
    def acc(q, qd):
        return tree.evaluate(q, qd).a

    for _ in range(steps):
        k1q, k1v = qd, acc(q, qd)
        k2q, k2v = qd + 0.5 * dt * k1v, acc(q + 0.5 * dt * k1q, qd + 0.5 * dt * k1v)
        k3q, k3v = qd + 0.5 * dt * k2v, acc(q + 0.5 * dt * k2q, qd + 0.5 * dt * k2v)
        k4q, k4v = qd + dt * k3v, acc(q + dt * k3q, qd + dt * k3v)
        q = q + dt / 6 * (k1q + 2 * k2q + 2 * k3q + k4q)
        qd = qd + dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        if callback:
            callback(q, qd)
    return q, qd


def test_2d_reference_trajectory_and_monotone_lyapunov():
    """RMPflow-GDS from the 2D start: positions at t = 1, 5 and the closest approach against
    the independent values of the authors' reference implementation (docs/theory.md §4,
    printed to 5 decimals) at the design's RK4 accuracy 3e-6 (measured here at dt = 0.01 s:
    2.2e-6), and V non-increasing."""
    tree, dt = tree_2d(), 0.01
    V = [tree.lyapunov(START_Q, START_QD)[0]]
    dist = []

    def record(q, qd):
        V.append(tree.lyapunov(q, qd)[0])
        dist.append(np.linalg.norm(q[0]))

    q, qd = _rk4(tree, START_Q, START_QD, dt, 100, record)
    np.testing.assert_allclose(q[0], [1.87587, -2.54966], atol=3e-6)
    q, qd = _rk4(tree, q, qd, dt, 400, record)
    np.testing.assert_allclose(q[0], [0.64612, -1.22357], atol=3e-6)
    q, qd = _rk4(tree, q, qd, dt, 200, record)
    assert min(dist) == pytest.approx(1.24466, abs=3e-6)
    assert np.all(np.diff(V) <= 1e-12 * np.abs(V[:-1]))


# ---------------------------------------------------------------------------------------------
# random trees


def all_pairs(N):
    return np.array([(i, j) for i in range(N) for j in range(i + 1, N)])


@dataclass
class Case:
    tree: RMPTree
    q: np.ndarray
    qd: np.ndarray
    t: object
    actions: dict
    distance_leaves: list = field(default_factory=list)  # names of barrier leaves
    clf_leaves: list = field(default_factory=list)


class Builder:
    """Draws a random tree: every robot gets a goal or a damper (so the root metric is PD),
    plus obstacles on random subsets of robots, pairwise collision and formation leaves, CLF
    leaves with random nominals, weights, rates and actions, and intermediate nodes."""

    def __init__(self, data, B, *, clf: bool, gds_eta_zero: bool = False):
        self.data, self.B, self.clf, self.eta_zero = data, B, clf, gds_eta_zero
        self.rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
        self.names = (f"leaf{i}" for i in itertools.count())
        self.leaf_K: dict[str, tuple[int, int]] = {}
        self.distance: list[str] = []
        self.clf_names: list[str] = []

    def draw(self, strategy, label=None):
        return self.data.draw(strategy, label=label)

    def eta(self, low=0.0, high=3.0):
        return 0.0 if self.eta_zero else float(self.rng.uniform(low, high))

    def maybe_clf(self, geometry, K, planar: bool):
        name = geometry.name
        self.leaf_K[name] = (K, geometry.dim)
        if not (self.clf and self.draw(st.booleans(), label=f"clf {name}")):
            return geometry
        nominals = ["potential", "spiral", "sinusoidal", "gds"] if planar else ["potential", "gds"]
        leaf = ClfLeaf(
            geometry,
            nominal=self.draw(st.sampled_from(nominals), label="nominal"),
            rate=self.draw(st.sampled_from(["metric", "plain"]), label="rate"),
            rate_coef=float(self.rng.uniform(0.05, 3.0)),
            weight=self.draw(st.sampled_from(["identity", "inverse_metric"]), label="weight"),
            action_scale=float(self.rng.choice([0.5, 5.0, 50.0])),
            v_ref=float(self.rng.choice([0.1, 1.0])),
        )
        self.clf_names.append(name)
        return leaf

    def goal_leaf(self, K):
        w_l = float(self.rng.uniform(0.01, 2.0))
        p = GoalAttractorParams(
            w_u=w_l + float(self.rng.uniform(0, 10)),
            w_l=w_l,
            sigma=float(self.rng.uniform(0.1, 2.0)),
            alpha=float(self.rng.uniform(0.3, 5.0)),
            eta=self.eta(0.1),
            gain=float(self.rng.uniform(0.2, 3.0)),
        )
        return self.maybe_clf(GoalAttractor(p, name=next(self.names)), K, planar=True)

    def damper_leaf(self, K):
        p = DamperParams(w=float(self.rng.uniform(0.01, 2.0)), eta=self.eta(0.1))
        return self.maybe_clf(Damper(p, name=next(self.names)), K, planar=True)

    def barrier_leaf(self, K, epsilon):
        p = CollisionAvoidanceParams(
            epsilon=epsilon,
            alpha_b=float(self.rng.choice([1e-5, 1e-2])),
            eta=self.eta(0.1),
            gate=self.draw(st.sampled_from(["quadratic", "exponential"]), label="gate"),
            gate_sigma=float(self.rng.uniform(0.3, 2.0)),
        )
        leaf = self.maybe_clf(CollisionAvoidance(p, name=next(self.names)), K, planar=False)
        self.distance.append(leaf.name)
        return leaf

    def formation_leaf(self, K):
        p = DistancePreservationParams(
            gain=float(self.rng.uniform(0.2, 3)),
            eta=self.eta(0.1),
            w=float(self.rng.uniform(0.1, 10)),
        )
        return self.maybe_clf(DistancePreservation(p, name=next(self.names)), K, planar=False)

    def goal_point(self, dim):
        per_instance = self.draw(st.booleans(), label="per-instance goal")
        shape = (self.B, dim) if per_instance else (dim,)
        return self.rng.uniform(-4, 4, shape)

    def build(self) -> Case:
        B, rng = self.B, self.rng
        N = self.draw(st.integers(1, 4), label="robots")
        n = 2 * N

        def sel(robots):
            return Select(n, [2 * i + c for i in robots for c in (0, 1)])

        root = Node()

        # goals and dampers: every robot is covered
        if self.draw(st.booleans(), label="stacked goals"):
            root.add(Offset(self.goal_point(n)), self.goal_leaf(N))
        else:
            for i in range(N):
                kind = self.draw(st.sampled_from(["compose", "node", "damper"]), label="robot")
                if kind == "compose":
                    root.add(Compose(sel([i]), Offset(self.goal_point(2))), self.goal_leaf(1))
                elif kind == "damper":
                    root.add(sel([i]), self.damper_leaf(1))
                else:  # an intermediate node for the robot, with a goal and maybe a damper
                    node = root.add(sel([i]), Node())
                    node.add(Offset(self.goal_point(2)), self.goal_leaf(1))
                    if self.draw(st.booleans(), label="node damper"):
                        node.add(Offset(np.zeros(2)), self.damper_leaf(1))

        # obstacles on random subsets of robots
        obstacles = []
        for _ in range(self.draw(st.integers(0, 2), label="obstacles")):
            robots = sorted(rng.choice(N, size=rng.integers(1, N + 1), replace=False).tolist())
            center = rng.uniform(-4, 4, (B, 2) if rng.random() < 0.5 else (2,))
            R = float(rng.uniform(0.3, 1.0))
            cmap = CircleDistance(center, R, num_points=len(robots))
            m = cmap if robots == list(range(N)) else Compose(sel(robots), cmap)
            root.add(m, self.barrier_leaf(len(robots), float(rng.choice([0.2, 1e-8]))))
            obstacles.append((robots, np.broadcast_to(center, (B, 2)), R))

        # pairwise collision avoidance and formation distances
        pair_R = []
        if N >= 2 and self.draw(st.booleans(), label="pair collision"):
            R = float(rng.uniform(0.2, 1.0))
            pairs = all_pairs(N)
            root.add(
                PairwiseDistance(N, pairs, offset=R, scale=R),
                self.barrier_leaf(len(pairs), float(rng.choice([0.2, 1e-8]))),
            )
            pair_R.append((pairs, R))
        if N >= 2 and self.draw(st.booleans(), label="formation"):
            pairs = all_pairs(N)
            pairs = pairs[rng.random(len(pairs)) < 0.7] if len(pairs) > 1 else pairs
            if len(pairs):
                offsets = rng.uniform(0.5, 2.0, len(pairs))
                pmap = PairwiseDistance(N, pairs, offset=offsets, scale=1.0)
                if self.draw(st.booleans(), label="formation via node"):
                    # through an intermediate node that selects all robots (a chain of maps)
                    node = root.add(Select(n, np.arange(n)), Node())
                    node.add(pmap, self.formation_leaf(len(pairs)))
                else:
                    root.add(pmap, self.formation_leaf(len(pairs)))

        tree = RMPTree(root, n)
        q = self.sample_positions(N, obstacles, pair_R)
        speed = float(rng.choice([0.1, 1.0, 3.0]))
        qd = rng.normal(size=(B, n)) * speed
        t = rng.uniform(0, 30, B) if rng.random() < 0.5 else float(rng.uniform(0, 30))
        actions = {}
        for name in self.clf_names:
            K, d = self.leaf_K[name]
            kind = self.draw(
                st.sampled_from(["uniform", "extreme", "huge", "none"]), label="action"
            )
            if kind == "none":
                continue
            if kind == "uniform":
                a = rng.uniform(-1, 1, (B, K, d))
            elif kind == "extreme":
                a = rng.choice([-1.0, 1.0], (B, K, d))
            else:
                a = rng.normal(size=(B, K, d)) * 1e3
            actions[name] = a if rng.random() < 0.5 else a.reshape(B, K * d)
        return Case(tree, q, qd, t, actions, self.distance, self.clf_names)

    def sample_positions(self, N, obstacles, pair_R, s_min=0.05):
        rng, B = self.rng, self.B
        out = np.empty((B, N, 2))
        for b in range(B):
            for _ in range(10000):
                p = rng.uniform(-5, 5, (N, 2))
                if obstacles and rng.random() < 0.3:  # a robot close to an obstacle's barrier
                    robots, c, R = obstacles[0]
                    p[robots[0]] = c[b] + R * (1 + rng.uniform(s_min, 0.3)) * _unit(rng)
                ok = all(
                    np.linalg.norm(p[r] - c[b]) > R * (1 + s_min)
                    for robots, c, R in obstacles
                    for r in robots
                )
                ok = ok and all(
                    np.linalg.norm(p[i] - p[j]) > R * (1 + s_min)
                    for pairs, R in pair_R
                    for i, j in pairs
                )
                if ok:
                    out[b] = p
                    break
            else:  # pragma: no cover
                raise RuntimeError("could not sample a collision-free state")
        return out.reshape(B, 2 * N)


def _unit(rng):
    v = rng.normal(size=2)
    return v / np.linalg.norm(v)


def _romberg_derivative(g, h0, levels=16, window=4):
    """``g'(0)`` of a batched function ``g(h) -> (..., B)``: central differences at steps
    ``h₀ 2⁻ⁱ``, Richardson extrapolation over every window of ``window`` consecutive steps and,
    per entry, the window whose last two extrapolations agree best (so a badly chosen ``h₀``,
    near a barrier say, costs nothing). Returns the estimate and its error estimate."""
    D = [(g(h0 / 2**i) - g(-h0 / 2**i)) / (2 * h0 / 2**i) for i in range(levels)]
    best_est = best_err = None
    for start in range(levels - window + 1):
        row = D[start : start + window]
        for j in range(1, window):  # eliminate the h^{2j} term
            prev = row[-1]
            row = [row[k + 1] + (row[k + 1] - row[k]) / (4**j - 1) for k in range(len(row) - 1)]
        est, err = row[-1], np.abs(row[-1] - prev)
        if best_est is None:
            best_est, best_err = est, err
        else:
            better = err < best_err
            best_est, best_err = np.where(better, est, best_est), np.where(better, err, best_err)
    return best_est, best_err


def fd_vdot(tree, q, qd, a):
    """V̇ along the resolved dynamics, by finite differences of the Lyapunov function.

    The derivative of ``V`` along the vector field ``(q̇, a)`` is linear in the direction, so it
    is taken in two parts, each with a step suited to it, and summed over the leaves:

    * ``∂_h V(q + h q̇, q̇)`` from ``tree.lyapunov(..., per_leaf=True)``;
    * ``‖a‖ ∂_h V(q, q̇ + h â)``: along a velocity direction the potential is constant, so
      this is the derivative of the kinetic terms ``½ żᵀG(z, ż)ż`` (from the leaves' ``metric``
      at the pushed-forward states). Differencing ``V`` itself would bury them under the
      round-off of a barrier's huge ``Φ`` (the kinetic term of a receding barrier with
      ``ε = 1e-8`` is ~1e-16 of its potential), times the huge accelerations there."""
    speed = np.abs(qd).max(axis=1)
    anorm = np.linalg.norm(a, axis=1)
    ahat = a / np.where(anorm > 0, anorm, 1.0)[:, None]
    names = list(tree.leaves)

    def along_q(h):
        V = tree.lyapunov(q + h[:, None] * qd, qd, per_leaf=True)
        return np.stack([V[name] for name in names])

    def along_qd(h):
        states = tree.leaf_states(q, qd + h[:, None] * ahat)
        out = []
        for name in names:
            z, zd = states[name]
            G = tree.leaves[name].metric(z, zd)
            out.append(0.5 * np.einsum("bki,bkij,bkj->b", zd, G, zd))
        return np.stack(out)

    est1, err1 = _romberg_derivative(along_q, 0.1 / (1e-3 + speed))
    est2, err2 = _romberg_derivative(along_qd, 0.5 * (0.1 + speed))
    return (est1 + anorm * est2).sum(axis=0), (err1 + anorm * err2).sum(axis=0)


def evaluate_case(case):
    ev = case.tree.evaluate(case.q, case.qd, case.t, case.actions)
    states = case.tree.leaf_states(case.q, case.qd)
    scale = sum(
        np.einsum(
            "bki,bki->b",
            np.abs(states[name][1]),
            np.abs(le.f) + np.abs(le.geometry.xi) + np.abs(le.geometry.grad_phi),
        )
        for name, le in ev.leaves.items()
    )
    return ev, states, scale


@given(data=st.data())
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_induction_lemma_and_certificate_on_random_trees(data):
    B = data.draw(st.integers(1, 3), label="B")
    case = Builder(data, B, clf=True).build()
    ev, states, scale = evaluate_case(case)
    assert ev.a.shape == ev.f.shape == case.q.shape and ev.M.shape == (B,) + case.q.shape[1:] * 2
    assert set(ev.leaves) == set(case.tree.leaves)
    np.testing.assert_allclose(sum(le.vdot for le in ev.leaves.values()), ev.vdot)
    np.testing.assert_allclose(sum(le.bound for le in ev.leaves.values()), ev.bound)
    # resolve: M a = f
    np.testing.assert_allclose(
        np.einsum("bij,bj->bi", ev.M, ev.a), ev.f, rtol=1e-9, atol=1e-9 * np.abs(ev.f).max()
    )

    # the induction lemma: V̇ along the resolved dynamics is Σ_k ż_kᵀ(f_k + ξ_k + ∇Φ_k)
    fd, fd_err = fd_vdot(case.tree, case.q, case.qd, ev.a)
    tol = 1e-8 * np.maximum(np.abs(ev.vdot), scale)
    assert np.all(np.abs(fd - ev.vdot) <= tol), (fd, ev.vdot, fd_err, scale)

    # the certificate: with every CLF leaf projecting, V̇ ≤ −Σα over CLF leaves, −Σ żᵀBż else
    assert np.all(ev.vdot <= ev.bound + 1e-11 * scale)
    assert np.all(fd <= ev.bound + tol)
    for name in case.clf_leaves:
        le = ev.leaves[name]
        assert np.all(le.vdot <= le.bound + 1e-11 * scale)
        assert np.all(le.clf.slack >= -1e-11 * scale[:, None])


@given(data=st.data())
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_gds_corollary_vdot_is_minus_damping(data):
    B = data.draw(st.integers(1, 2), label="B")
    case = Builder(data, B, clf=False).build()
    ev, _, scale = evaluate_case(case)
    fd, _ = fd_vdot(case.tree, case.q, case.qd, ev.a)
    tol = 1e-8 * np.maximum(np.abs(ev.bound), scale)
    np.testing.assert_allclose(ev.vdot, ev.bound, rtol=0, atol=1e-12 * scale.max())
    assert np.all(ev.bound <= 0)
    assert np.all(np.abs(fd - ev.bound) <= tol), (fd, ev.bound, scale)


@given(data=st.data())
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_without_damping_the_lyapunov_function_is_conserved(data):
    case = Builder(data, 1, clf=False, gds_eta_zero=True).build()
    ev, _, scale = evaluate_case(case)
    assert np.all(ev.bound == 0)
    fd, _ = fd_vdot(case.tree, case.q, case.qd, ev.a)
    assert np.all(np.abs(fd) <= 1e-8 * scale), (fd, scale)


def test_unprojected_adversarial_actions_can_violate_the_bound():
    """The certificate check above can fail: without the projection, an action along the
    velocity pumps energy in, and the root V̇ exceeds the bound."""
    tree = tree_2d(clf=True, nominal="spiral", projection=False)
    q, qd = START_Q, START_QD
    action = {"goal": np.sign(qd)[:, None]}
    ev = tree.evaluate(q, qd, 0.0, action)
    fd, _ = fd_vdot(tree, q, qd, ev.a)
    assert fd[0] > ev.bound[0] + 1e-3
    assert ev.vdot[0] == pytest.approx(fd[0], rel=1e-8)
    projected = tree_2d(clf=True, nominal="spiral").evaluate(q, qd, 0.0, action)
    assert projected.vdot[0] <= projected.bound[0] + 1e-12
    assert projected.leaves["goal"].clf.active.all()


def test_pullback_equals_dense_pullback_from_finite_differences():
    """Root (f, M) against Σ Jᵀ(f_k − M_k J̇_k q̇), Σ JᵀM_kJ with J and J̇q̇ of every leaf taken
    by finite differences of leaf_states (the whole chain of maps, nodes included)."""
    data_free_rng = np.random.default_rng(7)
    for _ in range(5):
        case = _fixed_case(data_free_rng)
        ev = case.tree.evaluate(case.q, case.qd, case.t, case.actions)
        q, qd = case.q, case.qd
        B, n = q.shape
        f = np.zeros((B, n))
        M = np.zeros((B, n, n))
        h = 1e-5

        def z(qq, name, tree=case.tree, qd=qd, B=B):
            return tree.leaf_states(qq, qd)[name][0].reshape(B, -1)

        for name, le in ev.leaves.items():
            J = np.stack(
                [(z(q + h * e, name) - z(q - h * e, name)) / (2 * h) for e in np.eye(n)], axis=-1
            )
            hh = 1e-4
            Jdqd = (z(q + hh * qd, name) - 2 * z(q, name) + z(q - hh * qd, name)) / hh**2
            K, d = le.f.shape[1:]
            Md = np.zeros((B, K * d, K * d))
            for k in range(K):
                Md[:, k * d : (k + 1) * d, k * d : (k + 1) * d] = le.M[:, k]
            f += np.einsum("bmn,bm->bn", J, le.f.reshape(B, -1) - np.einsum("bij,bj->bi", Md, Jdqd))
            M += np.einsum("bmi,bmk,bkj->bij", J, Md, J)
        np.testing.assert_allclose(ev.f, f, rtol=1e-5, atol=1e-5 * np.abs(f).max())
        np.testing.assert_allclose(ev.M, M, rtol=1e-6, atol=1e-7 * np.abs(M).max())


class _FixedData:
    """A stand-in for hypothesis' ``data`` that draws with numpy (for plain tests)."""

    def __init__(self, rng):
        self.rng = rng

    def draw(self, strategy, label=None):
        if label == "seed":
            return int(self.rng.integers(2**32))
        if label == "robots":
            return 3
        if label in ("obstacles",):
            return 2
        examples = {"B": 2}
        if label in examples:
            return examples[label]
        choices = {
            "nominal": ["potential", "gds"],
            "rate": ["metric", "plain"],
            "weight": ["identity", "inverse_metric"],
            "gate": ["quadratic", "exponential"],
            "robot": ["compose", "node", "damper"],
            "action": ["uniform", "extreme", "huge", "none"],
        }
        if label in choices:
            return choices[label][self.rng.integers(len(choices[label]))]
        return bool(self.rng.random() < 0.6)


def _fixed_case(rng):
    return Builder(_FixedData(rng), 2, clf=True).build()


# ---------------------------------------------------------------------------------------------
# batching


def _assert_evals_equal(batched, singles):
    for field_name in ("a", "f", "M", "vdot", "bound"):
        got = getattr(batched, field_name)
        expect = np.concatenate([getattr(s, field_name) for s in singles])
        np.testing.assert_allclose(got, expect, rtol=1e-13, atol=1e-13, err_msg=field_name)
    for name, le in batched.leaves.items():
        for attr in ("f", "M", "vdot", "bound"):
            expect = np.concatenate([getattr(s.leaves[name], attr) for s in singles])
            np.testing.assert_allclose(
                getattr(le, attr), expect, rtol=1e-13, atol=1e-13, err_msg=f"{name}.{attr}"
            )
        if le.clf is not None:
            for attr in ("nominal", "active", "multiplier", "slack", "alpha"):
                expect = np.concatenate([getattr(s.leaves[name].clf, attr) for s in singles])
                np.testing.assert_allclose(
                    getattr(le.clf, attr),
                    expect,
                    rtol=1e-13,
                    atol=1e-13,
                    err_msg=f"{name}.clf.{attr}",
                )


@pytest.mark.parametrize("clf", [False, True])
def test_batch_equals_single_evaluations_with_per_instance_goals(clf):
    rng = np.random.default_rng(11)
    B = 6
    goals = rng.uniform(-4, 4, (B, 2))
    centers = rng.uniform(-0.5, 0.5, (B, 2))
    kw = dict(nominal="sinusoidal", weight="inverse_metric") if clf else {}
    batched = tree_2d(clf, goal=goals, center=centers, **kw)
    q = rng.uniform(2, 4, (B, 2)) * rng.choice([-1, 1], (B, 2))
    qd = rng.normal(size=(B, 2))
    t = rng.uniform(0, 20, B)
    actions = {"goal": rng.uniform(-1, 1, (B, 1, 2))} if clf else None
    ev = batched.evaluate(q, qd, t, actions)
    singles = [
        tree_2d(clf, goal=goals[b], center=centers[b], **kw).evaluate(
            q[b : b + 1], qd[b : b + 1], t[b], {"goal": actions["goal"][b : b + 1]} if clf else None
        )
        for b in range(B)
    ]
    _assert_evals_equal(ev, singles)
    taken = [
        batched.take(np.array([b])).evaluate(
            q[b : b + 1],
            qd[b : b + 1],
            t[b : b + 1],
            {"goal": actions["goal"][b : b + 1]} if clf else None,
        )
        for b in range(B)
    ]
    _assert_evals_equal(ev, taken)
    V = batched.lyapunov(q, qd)
    np.testing.assert_allclose(
        V,
        [
            tree_2d(clf, goal=goals[b], center=centers[b], **kw).lyapunov(
                q[b : b + 1], qd[b : b + 1]
            )[0]
            for b in range(B)
        ],
        rtol=1e-14,
    )


def test_batch_equals_single_evaluations_on_random_multi_robot_trees():
    rng = np.random.default_rng(5)
    for _ in range(4):
        case = _fixed_case(rng)
        B = case.q.shape[0]
        ev = case.tree.evaluate(case.q, case.qd, case.t, case.actions)
        t = np.broadcast_to(case.t, (B,))
        singles = []
        for b in range(B):
            idx = np.array([b])
            acts = {k: v[idx] for k, v in case.actions.items()}
            singles.append(case.tree.take(idx).evaluate(case.q[idx], case.qd[idx], t[idx], acts))
        _assert_evals_equal(ev, singles)


def test_multi_robot_tree_shapes_and_symmetry():
    """10 robots on a circle, all-pairs collision avoidance: the symmetric start is a fixed
    point of the symmetry (accelerations are rotations of one another)."""
    N = 10
    th = 2 * np.pi * np.arange(N) / N
    goals = 10 * np.stack([np.cos(th), np.sin(th)], 1)
    root = Node()
    root.add(Offset(goals.reshape(-1)), GoalAttractor(name="goal"))
    root.add(
        PairwiseDistance(N, all_pairs(N), offset=1.0, scale=1.0),
        CollisionAvoidance(CollisionAvoidanceParams(epsilon=1e-8), name="pairs"),
    )
    tree = RMPTree(root, 2 * N)
    q = -goals.reshape(1, -1)
    qd = np.zeros_like(q)
    ev = tree.evaluate(q, qd)
    a = ev.a.reshape(N, 2)
    # rotate robot 0's acceleration by θ_i: robot i's
    rot = np.stack(
        [np.cos(th) * a[0, 0] - np.sin(th) * a[0, 1], np.sin(th) * a[0, 0] + np.cos(th) * a[0, 1]],
        1,
    )
    np.testing.assert_allclose(a, rot, atol=1e-12)
    assert ev.leaves["pairs"].f.shape == (1, 45, 1)
    assert ev.leaves["goal"].M.shape == (1, N, 2, 2)


# ---------------------------------------------------------------------------------------------
# bad input


def test_bad_shapes_and_values_raise():
    tree = tree_2d()
    for q, qd in [
        (np.zeros(2), np.zeros(2)),
        (np.zeros((1, 3)), np.zeros((1, 3))),
        (np.zeros((2, 2)), np.zeros((1, 2))),
        (np.zeros((1, 2, 1)), np.zeros((1, 2, 1))),
    ]:
        with pytest.raises(ValueError, match="shape"):
            tree.evaluate(q, qd)
        with pytest.raises(ValueError, match="shape"):
            tree.lyapunov(q, qd)
    for bad in (np.nan, np.inf, -np.inf):
        with pytest.raises(ValueError, match="finite"):
            tree.evaluate(np.array([[bad, 1.0]]), np.zeros((1, 2)))
        with pytest.raises(ValueError, match="finite"):
            tree.evaluate(np.array([[3.0, 1.0]]), np.array([[0.0, bad]]))


def test_singular_root_metric_raises():
    # only an obstacle leaf on a 2D root: M = g n nᵀ has rank one
    root = Node()
    root.add(CircleDistance(np.zeros(2), 1.0), CollisionAvoidance(name="obstacle"))
    lone = RMPTree(root, 2)
    with pytest.raises(SingularMetricError, match="instance 0"):
        lone.evaluate(np.array([[3.0, 0.0], [0.0, 2.0]]), np.ones((2, 2)))
    # in a generic direction the determinant is round-off, not zero: still singular
    rng = np.random.default_rng(0)
    for B in (1, 3):  # the scalar (B = 1) and the batched code paths
        for _ in range(100):
            q = rng.uniform(1.2, 5, (B, 2)) * rng.choice([-1, 1], (B, 2))
            with pytest.raises(SingularMetricError, match="singular"):
                lone.evaluate(q, rng.normal(size=(B, 2)))
    # a good instance beside a singular one: the message names the bad one
    root = Node()
    root.add(CircleDistance(np.zeros(2), 1.0), CollisionAvoidance(name="obstacle"))
    root.add(Offset(np.array([[0.0, 0.0], [1.0, 1.0]])), Damper(DamperParams(w=1.0)))
    ok = RMPTree(root, 2)
    ok.evaluate(np.array([[3.0, 0.0], [0.0, 2.0]]), np.ones((2, 2)))
    # a rigid formation of three robots: M has the rigid motions as null space (Cholesky path)
    root = Node()
    root.add(PairwiseDistance(3, all_pairs(3), offset=0.5), DistancePreservation(name="edges"))
    rigid = RMPTree(root, 6)
    for _ in range(50):
        with pytest.raises(SingularMetricError, match="singular"):
            rigid.evaluate(rng.uniform(-3, 3, (2, 6)), rng.normal(size=(2, 6)))
    # a 4-D root where the second robot has no leaf (the Cholesky path)
    root = Node()
    root.add(Select(4, [0, 1]), Damper(name="damper"))
    with pytest.raises(SingularMetricError, match="damper"):
        RMPTree(root, 4).evaluate(np.zeros((1, 4)), np.zeros((1, 4)))
    # a 4-D root where two robots only see each other's distance (rank one)
    root = Node()
    root.add(PairwiseDistance(2, [(0, 1)], offset=0.5), DistancePreservation(name="edge"))
    with pytest.raises(SingularMetricError):
        RMPTree(root, 4).evaluate(np.array([[0.0, 0.0, 1.0, 0.0]]), np.zeros((1, 4)))
    assert issubclass(SingularMetricError, ValueError)


@pytest.mark.parametrize("dim", [1, 2])
def test_a_state_on_a_barrier_raises_instead_of_returning_nan(dim):
    """On the obstacle's boundary (s = 0) the barrier metric is infinite: resolve refuses."""
    N = dim  # one robot (2-D root) or two robots (4-D root, the Cholesky path)
    root = Node()
    root.add(Offset(np.zeros(2 * N)), GoalAttractor(name="goal"))
    root.add(CircleDistance(np.zeros(2), 1.0, num_points=N), CollisionAvoidance(name="obs"))
    tree = RMPTree(root, 2 * N)
    q = np.tile([1.0, 0.0], (1, N)) * np.arange(1, N + 1).repeat(2)
    with np.errstate(all="ignore"), pytest.raises(SingularMetricError):
        tree.evaluate(q, -np.ones_like(q))


def test_bad_trees_and_actions_raise():
    tree = tree_2d(clf=True)
    with pytest.raises(ValueError, match="unknown leaves"):
        tree.evaluate(START_Q, START_QD, 0.0, {"goall": np.zeros((1, 1, 2))})
    with pytest.raises(ValueError, match="takes no action"):
        tree.evaluate(START_Q, START_QD, 0.0, {"obstacle": np.zeros((1, 1, 1))})
    with pytest.raises(ValueError):
        tree.evaluate(START_Q, START_QD, 0.0, {"goal": np.zeros((1, 3))})
    root = Node()
    root.add(Select(4, [0, 1]), GoalAttractor())
    with pytest.raises(ValueError, match="expects 4"):
        RMPTree(root, 2)
    root = Node()
    root.add(Select(3, [0, 1, 2]), GoalAttractor())
    with pytest.raises(ValueError, match="divide"):
        RMPTree(root, 3)
    root = Node()
    root.add(Offset(np.zeros(2)), GoalAttractor(name="a"))
    root.add(Offset(np.ones(2)), Damper(name="a"))
    with pytest.raises(ValueError, match="named 'a'"):
        RMPTree(root, 2)
