"""A reference-style RMPflow solve: the yardstick of the benchmarks.

Written for the benchmarks in the structure of the RMPflow authors' implementation: one Python
object per node of the tree, column-vector states, a dense Jacobian and curvature term per
edge (``J (m, n)``, ``J̇ ẋ``), pullback by dense products ``Jᵀ (f − M J̇ ẋ)`` and
``Jᵀ M J``, and resolve by the SVD pseudo-inverse ``a = pinv(M) f``.  Its leaves are the
project's leaves written out per node (GoalAttractorUni, CollisionAvoidance on ``s = d/R −
1``), so its accelerations agree with ``RMPTree.evaluate`` to round-off; the benchmarks check
that before timing it.

Trees: ``tree_2d()`` is RMPflow's 2D example (goal through an offset, one circular obstacle);
``tree_robots(N)`` the centralized multi-robot tree (per robot a node selecting its
coordinates, carrying its goal attractor; per pair a collision leaf on the full 2N root).
"""

from __future__ import annotations

import numpy as np


class RMPNode:
    """A node: ``psi, J, J_dot`` map the parent's state to this node's (column vectors)."""

    def __init__(self, name, parent, psi, J, J_dot):
        self.name, self.parent, self.psi, self.J, self.J_dot = name, parent, psi, J, J_dot
        self.children = []
        if parent is not None:
            parent.children.append(self)
        self.x = self.x_dot = self.f = self.M = None

    def pushforward(self):
        """``x = ψ(x_parent)``, ``ẋ = J ẋ_parent``, then the children."""
        if self.psi is not None:
            self.x = self.psi(self.parent.x)
            self.x_dot = self.J(self.parent.x) @ self.parent.x_dot
        for child in self.children:
            child.pushforward()

    def pullback(self):
        """The children's pullbacks, summed: ``f = Σ Jᵀ(f_c − M_c J̇ ẋ)``, ``M = Σ Jᵀ M_c J``."""
        for child in self.children:
            child.pullback()
        n = self.x.shape[0]
        f, M = np.zeros((n, 1)), np.zeros((n, n))
        for child in self.children:
            J = child.J(self.x)
            J_dot = child.J_dot(self.x, self.x_dot)
            f += J.T @ (child.f - child.M @ J_dot @ self.x_dot)
            M += J.T @ child.M @ J
        self.f, self.M = f, M


class RMPRoot(RMPNode):
    """The root: ``solve(x, ẋ)`` runs pushforward, pullback and resolve."""

    def __init__(self, name):
        super().__init__(name, None, None, None, None)

    def solve(self, x, x_dot):
        """Root acceleration ``pinv(M) f`` at ``x, ẋ`` (``(n,)``), shape ``(n,)``."""
        self.x, self.x_dot = np.reshape(x, (-1, 1)), np.reshape(x_dot, (-1, 1))
        self.pushforward()
        self.pullback()
        return (np.linalg.pinv(self.M) @ self.f)[:, 0]


class RMPLeaf(RMPNode):
    """A leaf: its ``rmp(x, ẋ) -> (f, M)`` is evaluated in the pullback."""

    def __init__(self, name, parent, psi, J, J_dot, rmp):
        super().__init__(name, parent, psi, J, J_dot)
        self.rmp = rmp

    def pullback(self):
        self.f, self.M = self.rmp(self.x, self.x_dot)


def goal_attractor(w_u=10.0, w_l=1.0, sigma=1.0, alpha=1.0, eta=2.0, gain=1.0):
    """GoalAttractorUni's RMP on ``x = y − goal`` (column vectors)."""

    def rmp(x, x_dot):
        r = np.linalg.norm(x)
        beta = np.exp(-(r**2) / 2 / sigma**2)
        w = (w_u - w_l) * beta + w_l
        G = np.eye(x.shape[0]) * w
        grad_phi = np.tanh(alpha * r) / r * w * x * gain if r > 1e-150 else alpha * w * x * gain
        grad_w = -beta * (w_u - w_l) / sigma**2 * x
        xi = x_dot * (grad_w.T @ x_dot) - 0.5 * (x_dot.T @ x_dot) * grad_w
        return -grad_phi - eta * w * x_dot - xi, G

    return rmp


def collision_avoidance(epsilon=0.2, alpha=1e-5, eta=0.0):
    """CollisionAvoidance's RMP on the normalised distance ``s`` (``(1, 1)`` arrays)."""

    def rmp(x, x_dot):
        w = 1.0 / x**4
        grad_w = -4.0 / x**5
        u = epsilon + np.minimum(0.0, x_dot) * x_dot
        grad_u = 2.0 * np.minimum(0.0, x_dot)
        xi = 0.5 * x_dot**2 * u * grad_w
        M = w * u + 0.5 * x_dot * w * grad_u
        return -alpha * w * grad_w - xi - eta * w * u * x_dot, M

    return rmp


def offset(goal):
    """``ψ = y − goal`` on a 2-vector: ``(psi, J, J_dot)``."""
    g = np.reshape(goal, (-1, 1))
    n = g.shape[0]
    return (lambda y: y - g), (lambda y: np.eye(n)), (lambda y, y_dot: np.zeros((n, n)))


def circle_distance(center, radius, dim=2, at=0):
    """``ψ = ‖y_k − c‖/R − 1`` of the point at coordinates ``at, at + dim`` of ``y``."""
    c = np.reshape(center, (-1, 1))
    sl = slice(at, at + dim)

    def psi(y):
        return np.array([[np.linalg.norm(y[sl] - c) / radius - 1.0]])

    def J(y):
        out = np.zeros((1, y.shape[0]))
        d = y[sl] - c
        out[0, sl] = d[:, 0] / np.linalg.norm(d) / radius
        return out

    def J_dot(y, y_dot):
        out = np.zeros((1, y.shape[0]))
        d, v = y[sl] - c, y_dot[sl]
        r = np.linalg.norm(d)
        out[0, sl] = (v[:, 0] - d[:, 0] * (d.T @ v)[0, 0] / r**2) / r / radius
        return out

    return psi, J, J_dot


def pair_distance(i, j, radius, n):
    """``ψ = ‖y_i − y_j‖/R − 1`` of robots i and j of a stacked planar configuration."""
    si, sj = slice(2 * i, 2 * i + 2), slice(2 * j, 2 * j + 2)

    def psi(y):
        return np.array([[np.linalg.norm(y[si] - y[sj]) / radius - 1.0]])

    def J(y):
        d = y[si] - y[sj]
        g = d[:, 0] / np.linalg.norm(d) / radius
        out = np.zeros((1, n))
        out[0, si], out[0, sj] = g, -g
        return out

    def J_dot(y, y_dot):
        d, v = y[si] - y[sj], y_dot[si] - y_dot[sj]
        r = np.linalg.norm(d)
        g = (v[:, 0] - d[:, 0] * (d.T @ v)[0, 0] / r**2) / r / radius
        out = np.zeros((1, n))
        out[0, si], out[0, sj] = g, -g
        return out

    return psi, J, J_dot


def select(i, n):
    """Robot i's coordinates of a stacked planar configuration of dimension n."""
    sel = np.zeros((2, n))
    sel[:, 2 * i : 2 * i + 2] = np.eye(2)
    return (lambda y: sel @ y), (lambda y: sel), (lambda y, y_dot: np.zeros((2, n)))


def tree_2d(goal=(-3.0, 3.0), center=(0.0, 0.0), radius=1.0, epsilon=0.2) -> RMPRoot:
    """RMPflow's 2D example: goal attractor through an offset, one circular obstacle."""
    root = RMPRoot("root")
    RMPLeaf("goal", root, *offset(goal), goal_attractor())
    RMPLeaf("obstacle", root, *circle_distance(center, radius), collision_avoidance(epsilon))
    return root


def tree_robots(goals, radius=1.0, epsilon=1e-8) -> RMPRoot:
    """The centralized multi-robot tree: goals ``(N, 2)``, all-pairs collision avoidance."""
    N = len(goals)
    n = 2 * N
    root = RMPRoot("root")
    for i in range(N):
        robot = RMPNode(f"robot_{i}", root, *select(i, n))
        RMPLeaf(f"goal_{i}", robot, *offset(goals[i]), goal_attractor())
    for i in range(N):
        for j in range(i + 1, N):
            RMPLeaf(
                f"pair_{i}_{j}",
                root,
                *pair_distance(i, j, radius, n),
                collision_avoidance(epsilon),
            )
    return root
