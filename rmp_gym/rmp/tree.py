"""The RMP-tree: pushforward → leaf evaluation → pullback → resolve, and its certificate.

A tree is a root ``Node`` of dimension n whose edges carry task maps to child nodes or leaves.
``RMPTree.evaluate(q, qd, t, actions)`` runs RMPflow on a batch ``q, qd`` of shape ``(B, n)``
and returns the root acceleration ``a = M⁻¹ f`` with the certificate of the paper:
``V = Σ_k V_k``, the analytic ``V̇ = Σ_k ż_kᵀ(f_k + ξ_k + ∇Φ_k)`` and its bound
``Σ_k bound_k`` (``−α_k`` for CLF leaves, ``−żᵀBż`` for GDS leaves).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import fused
from .leaves import Leaf, LeafEval
from .maps import TaskMap


class SingularMetricError(ValueError):
    """The root metric is singular or indefinite: RMPflow's resolve is undefined there."""


@dataclass
class Node:
    """An inner node: a list of ``(map, child)`` edges, ``child`` a ``Node`` or a ``Leaf``."""

    edges: list[tuple[TaskMap, Node | Leaf]] = field(default_factory=list)

    def add(self, task_map: TaskMap, child: Node | Leaf) -> Node | Leaf:
        """Attach ``child`` through ``task_map``; returns the child."""
        self.edges.append((task_map, child))
        return child

    def take(self, index: np.ndarray) -> Node:
        """The subtree restricted to the batch instances ``index`` (leaves are shared)."""
        return Node(
            [(m.take(index), c.take(index) if isinstance(c, Node) else c) for m, c in self.edges]
        )


@dataclass
class TreeEval:
    """Result of one evaluation: root ``a, f (B, n)``, ``M (B, n, n)``, per-leaf ``LeafEval``,
    ``vdot (B,)`` and ``bound (B,)`` (the certificate ``V̇ ≤ bound``)."""

    a: np.ndarray
    f: np.ndarray
    M: np.ndarray
    leaves: dict[str, LeafEval]
    vdot: np.ndarray
    bound: np.ndarray


# A pivot of the root metric at or below this fraction of its largest diagonal entry is
# round-off of a singular (positive semi-definite) matrix, not a positive one.
_PIVOT_TOL = 64 * np.finfo(float).eps


def _singular(M: np.ndarray, bad: int, detail: str) -> SingularMetricError:
    shown = f": {M[bad].tolist()}" if M.shape[-1] <= 4 else ""
    return SingularMetricError(
        f"root metric of instance {bad} is singular or indefinite ({detail}); every robot "
        f"needs a leaf with a positive metric (a goal or a damper){shown}"
    )


# Forward and back substitution with the Cholesky factor, vectorized over the batch, beats
# LAPACK's per-matrix LU solve for many small systems (3× for 256 metrics of 20×20); for a
# single instance or a large metric LAPACK wins.
_SUBSTITUTION_MIN_BATCH, _SUBSTITUTION_MAX_DIM = 16, 64
# The compiled resolve (Cholesky factorisations side by side, ``_kernels.LANES`` at a time,
# or one by one in a small batch) beat LAPACK's batched factorisation and the substitution
# for 1, 64 and 256 metrics of 100×100 in a one-off comparison; beyond here LAPACK factorises.
_KERNEL_RESOLVE_MAX_DIM = 128


def _cholesky_solve(L: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``a`` with ``L Lᵀ a = f``: ``L (B, n, n)`` lower triangular, ``f (B, n)``."""
    n = f.shape[1]
    y = np.empty_like(f)
    for i in range(n):
        y[:, i] = (f[:, i] - np.einsum("bj,bj->b", L[:, i, :i], y[:, :i])) / L[:, i, i]
    a = np.empty_like(f)
    for i in range(n - 1, -1, -1):
        a[:, i] = (y[:, i] - np.einsum("bj,bj->b", L[:, i + 1 :, i], a[:, i + 1 :])) / L[:, i, i]
    return a


def resolve(f: np.ndarray, M: np.ndarray, strict: bool = True) -> np.ndarray:
    """``a = M⁻¹ f`` for a positive definite root metric, ``f (B, n)``, ``M (B, n, n)``.

    A metric that is singular up to round-off (a rank-deficient sum of leaf metrics, e.g. a
    lone obstacle leaf on a planar robot: some Cholesky pivot is below ``64 ε`` of its
    diagonal entry), indefinite or not finite raises ``SingularMetricError`` naming the
    instance; with ``strict=False`` those instances get NaN accelerations instead (the
    simulator treats them as failed substeps).
    """
    if fused.ENABLED:
        return _compiled_resolve(f, M, strict)
    return _numpy_resolve(f, M, strict)


def _numpy_resolve(f: np.ndarray, M: np.ndarray, strict: bool = True) -> np.ndarray:
    """``resolve`` in numpy (the reference of the compiled path, and its fallback)."""
    B, n = f.shape
    if n == 2 and B == 1 and strict:  # LDLᵀ in Python floats: a single instance is overhead
        (m00, _), (m10, m11) = M[0].tolist()
        f0, f1 = f[0].tolist()
        if m00 > 0 and m00 * m11 - m10 * m10 > (_PIVOT_TOL * m11) * m00:
            l10 = m10 / m00
            a1 = (f1 - l10 * f0) / (m11 - l10 * m10)
            a0 = f0 / m00 - l10 * a1
            if math.isfinite(a0) and math.isfinite(a1):
                return np.array([[a0, a1]])
        return _lenient_resolve(f, M, strict)
    return _lenient_resolve(f, M, strict)


def _compiled_resolve(f: np.ndarray, M: np.ndarray, strict: bool) -> np.ndarray:
    """``resolve`` by the compiled kernels: the same tests and results as the numpy code (a
    kernel's Cholesky factorisation up to ``_KERNEL_RESOLVE_MAX_DIM``, LAPACK's beyond)."""
    f, M = np.ascontiguousarray(f, dtype=float), np.ascontiguousarray(M, dtype=float)
    if f.shape[1] <= _KERNEL_RESOLVE_MAX_DIM:
        a, ok, failed = fused.K.resolve(f, M, _PIVOT_TOL)
        if not failed:
            return a
    else:
        a, ok = _large_resolve(f, M)
        if ok.all():
            return a
    return _undefined(f, M, a, ok, strict)


def _large_resolve(f: np.ndarray, M: np.ndarray):
    """``(a, ok)`` for metrics beyond ``_KERNEL_RESOLVE_MAX_DIM`` on the compiled path: LAPACK's
    batched Cholesky factorisation, then the kernel's substitution with its factor (one
    factorisation, no LU solve)."""
    with np.errstate(all="ignore"):
        L, Mc, ok = _cholesky(M)
        a = fused.K.cholesky_solve(np.ascontiguousarray(L), np.ascontiguousarray(f))
        ok &= np.isfinite(a).all(axis=1)
    return a, ok


def _cholesky(M: np.ndarray):
    """Batched Cholesky factors ``L (B, n, n)`` of the metrics ``M``, the metrics factorised
    (``Mc``: the identity in place of an undefined one) and ``ok (B,)``: finite, factorisable
    and with no pivot at round-off of its diagonal."""
    B, n = M.shape[:2]
    ok = np.isfinite(M).reshape(B, -1).all(axis=1)
    eye = np.eye(n)
    Mc = M if ok.all() else np.where(ok[:, None, None], M, eye)
    try:
        L = np.linalg.cholesky(Mc)
    except np.linalg.LinAlgError:  # rare: find the instances that fail, one by one
        for i in range(B):
            try:
                np.linalg.cholesky(Mc[i])
            except np.linalg.LinAlgError:
                ok[i] = False
        Mc = np.where(ok[:, None, None], Mc, eye)
        L = np.linalg.cholesky(Mc)
    pivots = np.diagonal(L, axis1=1, axis2=2) ** 2
    ok &= (pivots > _PIVOT_TOL * np.diagonal(Mc, axis1=1, axis2=2)).all(axis=1)
    return L, Mc, ok


def _undefined(f, M, a, ok, strict) -> np.ndarray:
    """``a`` with NaN where resolve is undefined (``~ok``), or the error for the first such
    instance if ``strict``."""
    bad = int(np.flatnonzero(~ok)[0])
    if strict:
        raise _explain(f, M, bad)
    a[~ok] = np.nan
    return a


def _lenient_resolve(f: np.ndarray, M: np.ndarray, strict: bool) -> np.ndarray:
    """``resolve`` for a batch: the solve where it is defined, NaN (or an error) elsewhere."""
    B, n = f.shape
    with np.errstate(all="ignore"):
        if n == 2:
            # LDLᵀ in closed form (backward stable, unlike Cramer's rule, whose residual
            # M a − f grows with the condition number and would leak into the certificate's
            # V̇). det/(m00 m11) = 1 − ρ² is round-off when singular; the test needs no
            # division, and NaN or ∞ fail it too.
            m00, m10, m11 = M[:, 0, 0], M[:, 1, 0], M[:, 1, 1]
            ok = (m00 > 0) & (m00 * m11 - m10 * m10 > (_PIVOT_TOL * m11) * m00)
            l10 = m10 / m00
            a = np.empty_like(f)
            a[:, 1] = (f[:, 1] - l10 * f[:, 0]) / (m11 - l10 * m10)
            a[:, 0] = f[:, 0] / m00 - l10 * a[:, 1]
        else:
            L, Mc, ok = _cholesky(M)
            if B >= _SUBSTITUTION_MIN_BATCH and n <= _SUBSTITUTION_MAX_DIM:
                a = _cholesky_solve(L, f)
            else:
                a = np.linalg.solve(Mc, f[..., None])[..., 0]
        ok &= np.isfinite(a).all(axis=1)
    if ok.all():
        return a
    return _undefined(f, M, a, ok, strict)


def _explain(f: np.ndarray, M: np.ndarray, bad: int) -> SingularMetricError:
    """The error for instance ``bad``, whose resolve is undefined."""
    if not np.isfinite(M[bad]).all():
        return _singular(M, bad, "not finite")
    eig = np.linalg.eigvalsh(0.5 * (M[bad] + M[bad].T))
    if eig.min() <= _PIVOT_TOL * eig.max():
        return _singular(M, bad, f"smallest eigenvalue {eig.min():.3g}, largest {eig.max():.3g}")
    return SingularMetricError(f"root force of instance {bad} is not finite: {f[bad].tolist()}")


class RMPTree:
    """An RMP-tree over a root configuration of dimension ``dim``."""

    def __init__(self, root: Node, dim: int):
        self.root, self.dim = root, int(dim)
        self.leaves: dict[str, Leaf] = {}
        self._collect(root, dim)
        # the compiled edges (rmp_gym.rmp.fused), or None: the numpy code evaluates the tree
        self._fused = fused.plan(root)

    def take(self, index: np.ndarray) -> RMPTree:
        """The tree restricted to the batch instances ``index`` (for per-instance goals)."""
        return RMPTree(self.root.take(index), self.dim)

    def _collect(self, node: Node, dim: int):
        for task_map, child in node.edges:
            if task_map.in_dim != dim:
                raise ValueError(
                    f"a map of type {type(task_map).__name__} expects {task_map.in_dim} "
                    f"coordinates but its parent node has {dim}"
                )
            if isinstance(child, Node):
                self._collect(child, task_map.out_dim)
                continue
            if task_map.out_dim % child.dim:
                raise ValueError(
                    f"leaf '{child.name}' has blocks of dimension {child.dim}, which do not "
                    f"divide its map's {task_map.out_dim} coordinates"
                )
            if child.name in self.leaves:
                raise ValueError(f"two leaves are named '{child.name}'")
            self.leaves[child.name] = child

    def _check(self, q, qd, finite: bool = True):
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.dim or qd.shape != q.shape:
            raise ValueError(
                f"q and qd must both have shape (B, {self.dim}); got {q.shape} and {qd.shape}"
            )
        if finite and not (np.isfinite(q).all() and np.isfinite(qd).all()):
            raise ValueError("q and qd must be finite")
        return q, qd

    def evaluate(self, q, qd, t=0.0, actions: dict | None = None, strict: bool = True) -> TreeEval:
        """Run RMPflow at ``(q, qd)`` (``(B, n)``, time ``t`` scalar or ``(B,)``).

        ``actions`` maps CLF leaf names to their actions, ``(B, K, d)`` or ``(B, K·d)``.
        ``strict=False`` (the simulator's stages) accepts non-finite states and returns NaN
        accelerations where resolve is undefined, instead of raising.
        """
        q, qd = self._check(q, qd, finite=strict)
        if not self.leaves:
            raise ValueError("the tree has no leaves")
        actions = actions or {}
        if not actions.keys() <= self.leaves.keys():
            unknown = set(actions) - set(self.leaves)
            raise ValueError(f"actions name unknown leaves {sorted(unknown)}")
        out: dict[str, LeafEval] = {}
        if self._fused is None:
            f, M = self._pull(self.root, q, qd, t, actions, out)
        else:
            f, M = self._pull_fused(q, qd, t, actions, out)
        evals = iter(out.values())
        first = next(evals)
        vdot, bound = first.vdot, first.bound
        for e in evals:
            vdot, bound = vdot + e.vdot, bound + e.bound
        return TreeEval(resolve(f, M, strict), f, M, out, vdot, bound)

    def _pull(self, node, x, xd, t, actions, out):
        f = M = None
        owned = False  # whether f, M are this function's own sums (safe to add into)
        B = x.shape[0]
        for task_map, child in node.edges:
            y, yd, cache = task_map.forward(x, xd)
            if isinstance(child, Node):
                fc, Mc = self._pull(child, y, yd, t, actions, out)
                Mc = Mc[:, None]
            else:
                shape = (B, -1, child.dim)
                ev = child.evaluate(y.reshape(shape), yd.reshape(shape), t, actions.get(child.name))
                out[child.name] = ev
                fc, Mc = ev.f.reshape(B, -1), ev.M
            fp, Mp = task_map.pullback(cache, fc, Mc)
            if f is None:
                f, M = fp, Mp  # may be views of a leaf's arrays: never add into them
            elif owned:
                f += fp
                M += Mp
            else:
                f, M, owned = f + fp, M + Mp, True
        return f, M

    def _pull_fused(self, q, qd, t, actions, out):
        """``_pull`` of the root by the compiled edges: the root ``f (B, n)``, ``M (B, n, n)``;
        each leaf's ``LeafEval`` goes into ``out``."""
        B, n = q.shape
        q, qd = np.ascontiguousarray(q), np.ascontiguousarray(qd)
        tt = np.asarray(t, dtype=float).reshape(-1)  # (1,) or (B,): the kernels broadcast
        if tt.shape[0] not in (1, B):
            raise ValueError(f"t must be a scalar or have shape ({B},), got {np.shape(t)}")
        f, M = np.zeros((B, n)), np.zeros((B, n, n))
        for (_, child), edge in zip(self.root.edges, self._fused):
            out[child.name] = edge.evaluate(q, qd, tt, actions.get(child.name), f, M)
        return f, M

    @property
    def compiled(self) -> bool:
        """Whether the compiled kernels evaluate this tree's root edges (``fused``)."""
        return self._fused is not None

    def program(self, actions: dict, B: int) -> tuple | None:
        """The tree with its current goals and ``actions`` (leaf name → array) as the
        whole-tree kernels take it (``fused.program``), for a batch of ``B``; ``None`` where
        the numpy code evaluates the tree or the root has more than
        ``_KERNEL_RESOLVE_MAX_DIM`` coordinates (the whole-tree kernels resolve with the
        kernel's factorisation)."""
        if self._fused is None or self.dim > _KERNEL_RESOLVE_MAX_DIM:
            return None
        names = [child.name for _, child in self.root.edges]
        return fused.program(self._fused, actions, names, B)

    def leaf_states(self, q, qd, strict: bool = True) -> dict[str, tuple]:
        """Every leaf's pushed-forward ``(z, ż)``, each of shape ``(B, K, d)`` (``strict=False``
        accepts non-finite states)."""
        q, qd = self._check(q, qd, finite=strict)
        states: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._push(self.root, q, qd, states)
        return states

    def _push(self, node, x, xd, states):
        for task_map, child in node.edges:
            y, yd, _ = task_map.forward(x, xd)
            if isinstance(child, Node):
                self._push(child, y, yd, states)
            else:
                shape = (x.shape[0], -1, child.dim)
                states[child.name] = (y.reshape(shape), yd.reshape(shape))

    def lyapunov(self, q, qd, per_leaf: bool = False):
        """Root Lyapunov function ``V = Σ_k ½ ż_kᵀ G_k ż_k + Φ_k``, shape ``(B,)``.

        With ``per_leaf=True`` returns a dict of each leaf's ``V_k`` instead.
        """
        if self._fused is not None:
            q, qd = self._check(q, qd)
            q, qd = np.ascontiguousarray(q), np.ascontiguousarray(qd)
            terms = {
                child.name: edge.lyapunov(q, qd)
                for (_, child), edge in zip(self.root.edges, self._fused)
            }
            return terms if per_leaf else sum(terms.values())
        terms = {
            name: self.leaves[name].lyapunov(z, zd)
            for name, (z, zd) in self.leaf_states(q, qd).items()
        }
        return terms if per_leaf else sum(terms.values())
