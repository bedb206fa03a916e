"""Task maps: the edges of an RMP-tree, batched over a leading axis B.

A map ``ψ`` sends a parent coordinate ``x`` of shape ``(B, n)`` to a child coordinate
``y = ψ(x)`` of shape ``(B, m)``.  Every map offers

* ``forward(x, xd) -> (y, yd, cache)``: the pushforward ``(ψ(x), J ẋ)`` plus what the pullback
  needs (the curvature term ``J̇ ẋ`` among it);
* ``pullback(cache, f, M) -> (f_x, M_x)``: the natural-form pullback
  ``f_x = Jᵀ (f − M J̇ ẋ)``, ``M_x = Jᵀ M J`` for a child metric given as diagonal blocks
  ``M`` of shape ``(B, K, d, d)`` with ``K·d = m`` (a dense child metric is ``K = 1``);
  the result is dense, ``f_x (B, n)`` and ``M_x (B, n, n)``;
* ``jacobian(x) -> (B, m, n)`` and ``jdot_xd(x, xd) -> (B, m)`` in dense form, for tests and
  for the generic pullback.

Structured maps (offsets, selections, distances) pull back with scatter and sum operations;
``Compose`` chains two maps exactly (it is an intermediate node of the tree).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Inner product over the last axis: a gufunc, several times cheaper than einsum on tiny arrays.
_dot = np.vecdot


def blocks_to_dense(M: np.ndarray) -> np.ndarray:
    """Block-diagonal metric ``(B, K, d, d)`` as a dense ``(B, K·d, K·d)`` matrix."""
    B, K, d, _ = M.shape
    if K == 1:
        return M[:, 0]
    out = np.zeros((B, K * d, K * d))
    k = np.arange(K)
    # the (k, k) blocks of the (B, K, d, K, d) view; advanced indices come first: (K, B, d, d)
    out.reshape(B, K, d, K, d)[:, k, :, k, :] = M.transpose(1, 0, 2, 3)
    return out


@dataclass
class MapCache:
    """What a forward pass keeps for the pullback: the inputs, ``J̇ẋ`` and map-specific data."""

    x: np.ndarray
    xd: np.ndarray
    jdot_xd: np.ndarray
    data: dict[str, Any] = field(default_factory=dict)


class TaskMap(ABC):
    """Base class of a task map ``y = ψ(x)`` from ``in_dim`` to ``out_dim`` coordinates.

    A new map implements ``value``, ``jacobian`` and ``jdot_xd`` (dense, batched); the
    generic ``forward`` and ``pullback`` then work, and a structured map may override them
    for speed (tests compare both forms).  A map with per-instance parameters (goals,
    obstacle centres) overrides ``take``.  docs/extending.md has a worked example.
    """

    in_dim: int
    out_dim: int

    def forward(self, x: np.ndarray, xd: np.ndarray) -> tuple[np.ndarray, np.ndarray, MapCache]:
        """Pushforward: ``(y, ẏ, cache)`` with ``y = ψ(x)``, ``ẏ = J(x) ẋ``, shapes ``(B, m)``."""
        J = self.jacobian(x)
        jd = self.jdot_xd(x, xd)
        y = self.value(x)
        yd = np.einsum("bmn,bn->bm", J, xd)
        return y, yd, MapCache(x, xd, jd, {"J": J})

    @abstractmethod
    def value(self, x: np.ndarray) -> np.ndarray:
        """``ψ(x)``, shape ``(B, m)``."""

    @abstractmethod
    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Dense Jacobian ``∂ψ/∂x``, shape ``(B, m, n)``."""

    @abstractmethod
    def jdot_xd(self, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
        """Curvature term ``J̇(x, ẋ) ẋ``, shape ``(B, m)``."""

    def take(self, index: np.ndarray) -> TaskMap:
        """The map restricted to the batch instances ``index`` (maps with per-instance
        parameters, such as goals, slice them; others are shared)."""
        return self

    def pullback(self, cache: MapCache, f: np.ndarray, M: np.ndarray):
        """Generic dense pullback ``(Jᵀ(f − M J̇ẋ), Jᵀ M J)``; structured maps override it."""
        J = cache.data["J"] if "J" in cache.data else self.jacobian(cache.x)
        Md = blocks_to_dense(M)
        h = f - np.einsum("bij,bj->bi", Md, cache.jdot_xd)
        f_x = np.einsum("bmn,bm->bn", J, h)
        M_x = np.einsum("bmi,bmk,bkj->bij", J, Md, J, optimize=True)
        return f_x, M_x


class Offset(TaskMap):
    """``z = y − goal`` (J = I, J̇ = 0); ``goal`` broadcasts to ``(B, dim)``."""

    def __init__(self, goal: np.ndarray):
        self.goal = np.asarray(goal, dtype=float)
        self.in_dim = self.out_dim = self.goal.shape[-1]

    def value(self, x):
        return x - self.goal

    def take(self, index):
        return self if self.goal.ndim == 1 else Offset(self.goal[index])

    def jacobian(self, x):
        return np.broadcast_to(np.eye(self.in_dim), (x.shape[0], self.in_dim, self.in_dim))

    def jdot_xd(self, x, xd):
        return np.zeros_like(x)

    def forward(self, x, xd):
        return x - self.goal, xd, MapCache(x, xd, None)

    def pullback(self, cache, f, M):
        return f, blocks_to_dense(M)


class Select(TaskMap):
    """The coordinates ``x[:, indices]`` of a stacked configuration (one robot's block, say)."""

    def __init__(self, in_dim: int, indices):
        self.indices = np.asarray(indices, dtype=int)
        if self.indices.ndim != 1 or len(np.unique(self.indices)) != len(self.indices):
            raise ValueError("Select: indices must be a 1-D array of distinct coordinates")
        if self.indices.min() < 0 or self.indices.max() >= in_dim:
            raise ValueError(f"Select: indices must lie in [0, {in_dim})")
        self.in_dim, self.out_dim = in_dim, len(self.indices)

    def value(self, x):
        return x[:, self.indices]

    def jacobian(self, x):
        J = np.zeros((x.shape[0], self.out_dim, self.in_dim))
        J[:, np.arange(self.out_dim), self.indices] = 1.0
        return J

    def jdot_xd(self, x, xd):
        return np.zeros((x.shape[0], self.out_dim))

    def forward(self, x, xd):
        return x[:, self.indices], xd[:, self.indices], MapCache(x, xd, None)

    def pullback(self, cache, f, M):
        B, idx = f.shape[0], self.indices
        f_x = np.zeros((B, self.in_dim))
        f_x[:, idx] = f
        M_x = np.zeros((B, self.in_dim, self.in_dim))
        M_x[:, idx[:, None], idx[None, :]] = blocks_to_dense(M)
        return f_x, M_x


class CircleDistance(TaskMap):
    """Normalised distance of K points to a circle: ``s_k = ‖y_k − c‖ / R − 1``.

    ``x`` stacks K points of dimension ``dim`` (shape ``(B, K·dim)``); ``s`` has shape
    ``(B, K)``. ``center`` broadcasts to ``(B, dim)``, ``radius`` R > 0.
    """

    def __init__(self, center, radius: float, num_points: int = 1, dim: int = 2):
        if radius <= 0:
            raise ValueError(f"CircleDistance: radius must be positive, got {radius}")
        self.center = np.asarray(center, dtype=float)
        self.radius, self.K, self.dim = float(radius), num_points, dim
        self.in_dim, self.out_dim = num_points * dim, num_points

    def take(self, index):
        if self.center.ndim == 1:
            return self
        return CircleDistance(self.center[index], self.radius, self.K, self.dim)

    def _geometry(self, x):
        delta = x.reshape(x.shape[0], self.K, self.dim) - self.center[..., None, :]
        r = np.sqrt(_dot(delta, delta))
        return delta, r

    def value(self, x):
        _, r = self._geometry(x)
        return r / self.radius - 1.0

    def jacobian(self, x):
        delta, r = self._geometry(x)
        B = x.shape[0]
        J = np.zeros((B, self.K, self.K, self.dim))
        k = np.arange(self.K)
        J[:, k, k] = delta / (r[..., None] * self.radius)
        return J.reshape(B, self.K, self.in_dim)

    def jdot_xd(self, x, xd):
        delta, r = self._geometry(x)
        v = xd.reshape(delta.shape)
        vn = _dot(v, delta) / r
        return (_dot(v, v) - vn * vn) / (r * self.radius)

    def forward(self, x, xd):
        delta, r = self._geometry(x)
        n = delta / r[..., None]
        v = xd.reshape(delta.shape)
        vn = _dot(v, n)
        R = self.radius
        if R == 1.0:
            jd = (_dot(v, v) - vn * vn) / r
            return r - 1.0, vn, MapCache(x, xd, jd, {"n": n})
        jd = (_dot(v, v) - vn * vn) / (r * R)
        return r / R - 1.0, vn / R, MapCache(x, xd, jd, {"n": n})

    def pullback(self, cache, f, M):
        n, R, B = cache.data["n"], self.radius, f.shape[0]
        if M.shape[-1] != 1:
            return super().pullback(cache, f, M)
        m = M[..., 0, 0]  # (B, K)
        h = f - m * cache.jdot_xd
        if R != 1.0:
            h, m = h / R, m / R**2
        f_x = (h[..., None] * n).reshape(B, self.in_dim)
        nm = m[..., None] * n
        blocks = nm[..., :, None] * n[..., None, :]  # (m/R²) n nᵀ
        return f_x, blocks_to_dense(blocks)


class CirclesDistance(TaskMap):
    """Normalised distances of one point to K circles: ``s_k = ‖x − c_k‖ / R_k − 1``.

    ``x`` is one point of dimension ``dim`` (shape ``(B, dim)``); ``s`` has shape ``(B, K)``.
    ``centers`` ``(B, K, dim)`` or ``(K, dim)`` (shared) and ``radii`` ``(B, K)`` or ``(K,)``,
    all positive, are read in place at every evaluation, so a task that owns them changes the
    obstacle layout of a running batch by writing into them (``take`` copies the rows it keeps).
    All K obstacles of a robot are one map and one leaf of K blocks.
    """

    def __init__(self, centers, radii):
        self.centers = np.asarray(centers, dtype=float)
        self.radii = np.asarray(radii, dtype=float)
        if self.centers.ndim not in (2, 3) or self.radii.shape != self.centers.shape[:-1]:
            raise ValueError(
                "CirclesDistance: centers must be (K, dim) or (B, K, dim) and radii (K,) or "
                f"(B, K); got {self.centers.shape} and {self.radii.shape}"
            )
        if not np.all(self.radii > 0):
            raise ValueError("CirclesDistance: radii must be positive")
        self.K, self.dim = self.centers.shape[-2:]
        self.in_dim, self.out_dim = self.dim, self.K

    def take(self, index):
        if self.centers.ndim == 2:
            return self
        return CirclesDistance(self.centers[index], self.radii[index])

    def _geometry(self, x):
        """``x − c_k`` ``(B, K, dim)`` and ``‖x − c_k‖`` ``(B, K)``."""
        delta = x[:, None, :] - self.centers
        return delta, np.sqrt(_dot(delta, delta))

    def value(self, x):
        _, r = self._geometry(x)
        return r / self.radii - 1.0

    def jacobian(self, x):
        delta, r = self._geometry(x)
        return delta / (r * self.radii)[..., None]

    def jdot_xd(self, x, xd):
        return self.forward(x, xd)[2].jdot_xd

    def forward(self, x, xd):
        delta, r = self._geometry(x)
        n = delta / r[..., None]
        vn = _dot(xd[:, None, :], n)
        jd = (_dot(xd, xd)[:, None] - vn * vn) / (r * self.radii)
        return r / self.radii - 1.0, vn / self.radii, MapCache(x, xd, jd, {"n": n})

    def pullback(self, cache, f, M):
        if M.shape[-1] != 1:
            return super().pullback(cache, f, M)
        n, R = cache.data["n"], self.radii
        m = M[..., 0, 0]  # (B, K)
        h = (f - m * cache.jdot_xd) / R
        f_x = np.einsum("bk,bki->bi", h, n)
        nm = (m / (R * R))[..., None] * n
        return f_x, np.einsum("bki,bkj->bij", nm, n)


class BoxDistance(TaskMap):
    """Distances of one point to the walls of the box ``[low, high]``, divided by ``scale``:
    ``s = ((x₀ − low₀), (high₀ − x₀), (x₁ − low₁), (high₁ − x₁), …) / scale``.

    ``x`` ``(B, dim)``, ``s`` ``(B, 2·dim)``.  The map is affine (``J`` constant, ``J̇ = 0``),
    shared by every instance; its pullback of a diagonal metric is diagonal.
    """

    def __init__(self, low, high, scale: float = 1.0):
        self.low, self.high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        if self.low.ndim != 1 or self.low.shape != self.high.shape:
            raise ValueError("BoxDistance: low and high must be 1-D arrays of the same length")
        if not np.all(self.high > self.low):
            raise ValueError("BoxDistance: need high > low on every axis")
        if not scale > 0:
            raise ValueError(f"BoxDistance: scale must be positive, got {scale}")
        self.scale, self.dim = float(scale), len(self.low)
        self.in_dim, self.out_dim = self.dim, 2 * self.dim
        self._sign = np.tile([1.0, -1.0], self.dim)  # +1 for the low wall, −1 for the high
        self._axis = np.repeat(np.arange(self.dim), 2)
        self._offset = np.stack([-self.low, self.high], axis=1).reshape(-1)

    def value(self, x):
        return (self._sign * x[:, self._axis] + self._offset) / self.scale

    def jacobian(self, x):
        J = np.zeros((self.out_dim, self.in_dim))
        J[np.arange(self.out_dim), self._axis] = self._sign / self.scale
        return np.broadcast_to(J, (x.shape[0], self.out_dim, self.in_dim))

    def jdot_xd(self, x, xd):
        return np.zeros((x.shape[0], self.out_dim))

    def forward(self, x, xd):
        s = (self._sign * x[:, self._axis] + self._offset) / self.scale
        sd = (self._sign / self.scale) * xd[:, self._axis]
        return s, sd, MapCache(x, xd, np.zeros_like(s))

    def pullback(self, cache, f, M):
        if M.shape[-1] != 1:
            return super().pullback(cache, f, M)
        B, c = f.shape[0], self.scale
        pair = (self._sign * f).reshape(B, self.dim, 2).sum(axis=2) / c
        diag = M[..., 0, 0].reshape(B, self.dim, 2).sum(axis=2) / (c * c)
        M_x = np.zeros((B, self.dim, self.dim))
        k = np.arange(self.dim)
        M_x[:, k, k] = diag
        return pair, M_x


class PairwiseDistance(TaskMap):
    """Distances of P point pairs as one vectorized map: ``s_p = (‖y_i − y_j‖ − d_p) / R``.

    ``x`` stacks N points of dimension ``dim`` (shape ``(B, N·dim)``); ``pairs`` is ``(P, 2)``
    of distinct, unordered, non-repeated index pairs.  Collision avoidance uses ``offset = R``,
    ``scale = R`` (``s = d/R − 1``); distance preservation uses ``offset = d_ij``,
    ``scale = 1``.  The pullback scatters through the pairs' signed incidence matrix, so the
    root metric is assembled as a graph Laplacian of 2×2 blocks, never as a dense product per
    pair.
    """

    def __init__(self, num_points: int, pairs, offset=0.0, scale: float = 1.0, dim: int = 2):
        pairs = np.asarray(pairs, dtype=int).reshape(-1, 2)
        if num_points < 2:
            raise ValueError("PairwiseDistance: needs at least two points")
        if pairs.size == 0 or pairs.min() < 0 or pairs.max() >= num_points:
            raise ValueError(f"PairwiseDistance: pair indices must lie in [0, {num_points})")
        if np.any(pairs[:, 0] == pairs[:, 1]):
            raise ValueError("PairwiseDistance: a pair joins a point to itself")
        key = np.sort(pairs, axis=1)
        if len(np.unique(key, axis=0)) != len(key):
            raise ValueError("PairwiseDistance: a pair is listed twice")
        if scale <= 0:
            raise ValueError(f"PairwiseDistance: scale must be positive, got {scale}")
        self.pairs, self.N, self.dim, self.scale = pairs, num_points, dim, float(scale)
        self.offset = np.broadcast_to(np.asarray(offset, dtype=float), (len(pairs),)).copy()
        self.in_dim, self.out_dim = num_points * dim, len(pairs)
        P = len(pairs)
        self.incidence = np.zeros((num_points, P))
        self.incidence[pairs[:, 0], np.arange(P)] = 1.0
        self.incidence[pairs[:, 1], np.arange(P)] = -1.0
        self.abs_incidence = np.abs(self.incidence)
        comp = np.arange(dim)
        self._rows = (dim * pairs[:, 0])[:, None, None] + comp[None, :, None]
        self._cols = (dim * pairs[:, 1])[:, None, None] + comp[None, None, :]
        n = self.in_dim
        self._flat_ij = (self._rows * n + self._cols).reshape(-1)  # (P·dim·dim,)
        cols_t, rows_t = self._cols.transpose(0, 2, 1), self._rows.transpose(0, 2, 1)
        self._flat_ji = (cols_t * n + rows_t).reshape(-1)
        own = (dim * np.arange(num_points))[:, None, None]
        self._flat_ii = ((own + comp[:, None]) * n + (own + comp[None, :])).reshape(-1)

    def _geometry(self, x):
        p = x.reshape(x.shape[0], self.N, self.dim)
        delta = p[:, self.pairs[:, 0]] - p[:, self.pairs[:, 1]]
        d = np.sqrt(_dot(delta, delta))
        return delta, d

    def value(self, x):
        _, d = self._geometry(x)
        return (d - self.offset) / self.scale

    def jacobian(self, x):
        delta, d = self._geometry(x)
        n = delta / (d[..., None] * self.scale)
        B, P = d.shape
        J = np.zeros((B, P, self.N, self.dim))
        p = np.arange(P)
        J[:, p, self.pairs[:, 0]] = n
        J[:, p, self.pairs[:, 1]] = -n
        return J.reshape(B, P, self.in_dim)

    def jdot_xd(self, x, xd):
        return self.forward(x, xd)[2].jdot_xd

    def _forward_planar(self, x, xd):
        """``forward`` for dim = 2 on component arrays ``(B, P)`` (no tiny trailing axes)."""
        i, j = self.pairs[:, 0], self.pairs[:, 1]
        X, Y, VX, VY = x[:, 0::2], x[:, 1::2], xd[:, 0::2], xd[:, 1::2]
        dx, dy = X[:, i] - X[:, j], Y[:, i] - Y[:, j]
        d = np.sqrt(dx * dx + dy * dy)
        nx, ny = dx / d, dy / d
        dvx, dvy = VX[:, i] - VX[:, j], VY[:, i] - VY[:, j]
        vn = dvx * nx + dvy * ny
        jd = (dvx * dvx + dvy * dvy - vn * vn) / (d * self.scale)
        s = (d - self.offset) / self.scale
        return s, vn / self.scale, MapCache(x, xd, jd, {"nx": nx, "ny": ny})

    def _pullback_planar(self, cache, f, M):
        """``pullback`` for dim = 2: forces and Laplacian blocks from ``(B, P)`` components."""
        nx, ny, R, B = cache.data["nx"], cache.data["ny"], self.scale, f.shape[0]
        m = M[..., 0, 0]
        h = f - m * cache.jdot_xd
        if R != 1.0:
            h, m = h / R, m / R**2
        f_x = np.empty((B, self.in_dim))
        f_x[:, 0::2] = (h * nx) @ self.incidence.T
        f_x[:, 1::2] = (h * ny) @ self.incidence.T
        mx = m * nx
        wxx, wxy, wyy = mx * nx, mx * ny, m * ny * ny
        W = np.stack([wxx, wxy, wxy, wyy], axis=-1).reshape(B, -1)  # (B, P·2·2)
        M_x = np.zeros((B, self.in_dim * self.in_dim))
        M_x[:, self._flat_ij] = -W
        M_x[:, self._flat_ji] = -W
        A = self.abs_incidence.T
        diag = np.stack([wxx @ A, wxy @ A, wxy @ A, wyy @ A], axis=-1)  # (B, N, 4)
        M_x[:, self._flat_ii] = diag.reshape(B, -1)
        return f_x, M_x.reshape(B, self.in_dim, self.in_dim)

    def forward(self, x, xd):
        if self.dim == 2:
            return self._forward_planar(x, xd)
        delta, d = self._geometry(x)
        n = delta / d[..., None]
        v = xd.reshape(x.shape[0], self.N, self.dim)
        dv = v[:, self.pairs[:, 0]] - v[:, self.pairs[:, 1]]
        vn = _dot(dv, n)
        jd = (_dot(dv, dv) - vn * vn) / (d * self.scale)
        s = (d - self.offset) / self.scale
        return s, vn / self.scale, MapCache(x, xd, jd, {"n": n})

    def _scatter(self, D: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``Σ_p D[i, p] g[b, p, ...]`` for every point i: ``(B, P, ...) -> (B, N, ...)``."""
        B, P = g.shape[:2]
        return (D @ g.reshape(B, P, -1)).reshape((B, self.N) + g.shape[2:])

    def pullback(self, cache, f, M):
        if M.shape[-1] != 1:
            return super().pullback(cache, f, M)
        if self.dim == 2:
            return self._pullback_planar(cache, f, M)
        n, R, B = cache.data["n"], self.scale, f.shape[0]
        m = M[..., 0, 0]  # (B, P)
        h = f - m * cache.jdot_xd
        if R != 1.0:
            h, m = h / R, m / R**2
        f_x = self._scatter(self.incidence, h[..., None] * n).reshape(B, self.in_dim)
        W = (m[..., None] * n)[..., :, None] * n[..., None, :]  # (m/R²) n nᵀ: (B, P, dim, dim)
        # graph-Laplacian assembly on the flattened metric: the (i, j) and (j, i) blocks are −W
        # (W is symmetric), the (i, i) blocks the sum of W over the pairs that touch i
        M_x = np.zeros((B, self.in_dim * self.in_dim))
        negW = -W.reshape(B, -1)
        M_x[:, self._flat_ij] = negW
        M_x[:, self._flat_ji] = negW
        M_x[:, self._flat_ii] = self._scatter(self.abs_incidence, W).reshape(B, -1)
        return f_x, M_x.reshape(B, self.in_dim, self.in_dim)


class Compose(TaskMap):
    """``ψ₂ ∘ ψ₁``: an intermediate node of the tree, pulled back through both maps exactly."""

    def __init__(self, first: TaskMap, second: TaskMap):
        if first.out_dim != second.in_dim:
            raise ValueError(
                f"Compose: first map outputs {first.out_dim} coordinates, "
                f"second expects {second.in_dim}"
            )
        self.first, self.second = first, second
        self.in_dim, self.out_dim = first.in_dim, second.out_dim

    def value(self, x):
        return self.second.value(self.first.value(x))

    def take(self, index):
        return Compose(self.first.take(index), self.second.take(index))

    def jacobian(self, x):
        return self.second.jacobian(self.first.value(x)) @ self.first.jacobian(x)

    def jdot_xd(self, x, xd):
        y, yd, _ = self.first.forward(x, xd)
        inner = np.einsum("bmn,bn->bm", self.second.jacobian(y), self.first.jdot_xd(x, xd))
        return inner + self.second.jdot_xd(y, yd)

    def forward(self, x, xd):
        y, yd, c1 = self.first.forward(x, xd)
        z, zd, c2 = self.second.forward(y, yd)
        return z, zd, MapCache(x, xd, None, {"first": c1, "second": c2})

    def pullback(self, cache, f, M):
        f1, M1 = self.second.pullback(cache.data["second"], f, M)
        return self.first.pullback(cache.data["first"], f1, M1[:, None])
