"""The compiled path of ``RMPTree``: a tree's root edges evaluated by fused kernels.

A tree whose root edges are all of the kinds below is evaluated edge by edge by the kernels of
``rmp_gym.rmp._kernels`` (numba): each kernel does one edge's pushforward, leaf RMP, CLF
projection, certificate terms and pullback in one pass per instance, for B = 1 as for a batch
of thousands (one code path).  Supported edges (the shipped tasks' trees):

* ``Offset`` or ``Compose(Select, Offset)`` into ``GoalAttractor``, ``ClfLeaf`` over a
  ``GoalAttractor``, or ``Damper``;
* ``CircleDistance``, ``CirclesDistance``, ``PairwiseDistance`` or ``BoxDistance`` into
  ``CollisionAvoidance`` or ``DistancePreservation``.

Any other tree (inner nodes, other maps or leaves, subclasses) runs the numpy code, which is
the reference: the compiled path agrees with it to round-off (tests/test_compiled.py).  The
leaves' parameters and a ``ClfLeaf``'s options are read when the tree is built (leaf
parameters are frozen dataclasses); map parameters (goals, centres) are read in place at
every evaluation, as the numpy maps do.
Without numba, or with the environment variable ``RMP_GYM_NUMPY=1``, every tree runs numpy.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import numpy as np

from .clf import ClfDiagnostics, ClfLeaf
from .leaves import (
    _GL_W,
    _GL_X,
    CollisionAvoidance,
    Damper,
    DistancePreservation,
    Geometry,
    GoalAttractor,
    LeafEval,
)
from .maps import (
    BoxDistance,
    CircleDistance,
    CirclesDistance,
    Compose,
    Offset,
    PairwiseDistance,
    Select,
)

try:
    from . import _kernels as K
except ImportError:  # numba is optional: the numpy path runs everything
    K = None

#: Whether the compiled kernels are in use (numba importable, ``RMP_GYM_NUMPY`` unset).
ENABLED = K is not None and os.environ.get("RMP_GYM_NUMPY", "") in ("", "0")


@contextmanager
def numpy_path():
    """Within this context, trees built and every ``resolve`` run the numpy code (the
    reference; for comparisons and benchmarks)."""
    global ENABLED
    before, ENABLED = ENABLED, False
    try:
        yield
    finally:
        ENABLED = before


_TABLES: dict = {}
_NO_TABLE = np.zeros((1, 1))


def _gauss_table(sigma: float, alpha: float):
    """The goal potential's interpolant for ``(σ, α)``: ``(K.gauss_table, far)``, built once
    per pair of parameters (trees restricted by ``take`` share it)."""
    key = (float(sigma), float(alpha))
    if key not in _TABLES:
        table = K.gauss_table(*key, K.gauss_panels(*key), _GL_X, _GL_W)
        _TABLES[key] = table, float(K._gaussian_part(10.0 * key[0], *key, _GL_X, _GL_W))
    return _TABLES[key]


_NOMINAL_CODES = {"potential": 0, "spiral": 1, "sinusoidal": 2, "gds": 3}  # K.POTENTIAL, ...
_NO_ACTION = np.zeros((0, 0))


def _rows(a: np.ndarray) -> np.ndarray:
    """A map parameter (``(m,)`` shared or ``(B, m)`` per instance) as a C-contiguous
    ``(1 or B, m)`` float array."""
    a = np.asarray(a, dtype=float)
    return np.ascontiguousarray(a if a.ndim == 2 else a.reshape(1, -1))


class _Rows:
    """``_rows`` of a map parameter, kept while the parameter is the same contiguous array
    (whose values the kernels then read in place, as the numpy maps do)."""

    def __init__(self, what: str):
        self.what, self.source, self.rows = what, None, None

    def __call__(self, a, B: int, width: int) -> np.ndarray:
        """The rows for a batch of B; ``ValueError`` unless they broadcast to ``(B, width)``
        (the kernels index them unchecked)."""
        rows = self.rows if a is self.source else _rows(a)
        if rows.shape[0] not in (1, B) or rows.shape[1] != width:
            raise ValueError(
                f"{self.what} of shape {np.shape(a)} does not broadcast to ({B}, {width})"
            )
        if a is not self.source:
            shared = isinstance(a, np.ndarray) and np.may_share_memory(rows, a)
            self.source, self.rows = (a, rows) if shared else (None, None)
        return rows


class BlockEdge:
    """A coordinate map (``z = x[idx] − goal``) into a goal attractor, CLF or damper leaf."""

    def __init__(self, idx: np.ndarray, offset: Offset, leaf):
        self.idx, self.offset, self.leaf = np.ascontiguousarray(idx), offset, leaf
        self.clf = isinstance(leaf, ClfLeaf)
        self.kind = K.DAMPER if isinstance(leaf, Damper) else K.GOAL
        self.params, self.flags = self._params()
        self.table, self.far = _NO_TABLE, 0.0
        if self.kind == K.GOAL:
            self.table, self.far = _gauss_table(self.params[2], self.params[3])
        self._goal = _Rows("goal")

    def _params(self):
        """The leaf's parameters and options as the kernel's ``p`` and ``flags`` (read when
        the tree is built: leaf parameters are frozen dataclasses)."""
        leaf = self.leaf
        if self.kind == K.DAMPER:
            return np.array([leaf.params.w, leaf.params.eta]), np.zeros(5, dtype=np.int64)
        geo = leaf.geometry_leaf if self.clf else leaf
        g = geo.params
        p = [g.w_u, g.w_l, g.sigma, g.alpha, g.eta, g.gain, 0.0, 1.0, 1.0]
        flags = [0, 0, 0, 0, 0]
        if self.clf:
            p[6:] = leaf.rate_coef, leaf.action_scale, leaf.v_ref
            flags = [
                1,
                _NOMINAL_CODES[leaf.nominal],
                leaf.rate == "plain",
                leaf.weight == "inverse_metric",
                leaf.projection,
            ]
        return np.array(p), np.array(flags, dtype=np.int64)

    def action(self, action, B: int) -> np.ndarray:
        """The leaf's action as the kernels take it: ``(B, K·d)``, or ``(0, 0)`` for none;
        ``ValueError`` for an action of a GDS leaf or of the wrong size."""
        if action is None:
            return _NO_ACTION
        if not self.clf:
            raise ValueError(f"leaf '{self.leaf.name}' is a GDS leaf and takes no action")
        act = np.ascontiguousarray(np.asarray(action, dtype=float).reshape(B, -1))
        if act.shape[1] != len(self.idx):
            raise ValueError(
                f"action of leaf '{self.leaf.name}' has {act.shape[1]} entries per "
                f"instance, expected {len(self.idx)}"
            )
        return act

    def program_args(self, action, B: int) -> tuple:
        """This edge with its current goal and ``action`` as ``K.tree_stage`` takes it:
        ``(idx, goal, act, kind, p, flags, d, table, far)``."""
        goal = _writable(self._goal(self.offset.goal, B, len(self.idx)))
        act = _writable(self.action(action, B))
        d = self.leaf.dim
        return (self.idx, goal, act, self.kind, self.params, self.flags, d, self.table, self.far)

    def evaluate(self, q, qd, t, action, F, MM) -> LeafEval:
        """The leaf's ``LeafEval``; adds the pullback into ``F (B, n)``, ``MM (B, n, n)``."""
        B, d = q.shape[0], self.leaf.dim
        act = self.action(action, B)
        goal = self._goal(self.offset.goal, B, len(self.idx))
        Kb = len(self.idx) // d
        vec, M = np.empty((5, B, Kb, d)), np.empty((B, Kb, d, d))
        blk, tot = np.empty((4, B, Kb)), np.empty((2, B))
        K.block_edge(
            q,
            qd,
            self.idx,
            goal,
            t,
            act,
            self.kind,
            self.params,
            self.flags,
            F,
            MM,
            vec,
            M,
            blk,
            tot,
        )
        f, xi, gphi, damp, nominal = vec
        energy, lam, slack, alpha = blk
        vdot, bound = tot
        geometry = Geometry(M, xi, gphi, energy, damp)
        if not self.clf:
            return LeafEval(f, M, geometry, vdot, bound)
        diag = ClfDiagnostics(nominal, lam > 0.0, lam, slack, alpha)
        return LeafEval(f, M, geometry, vdot, bound, diag)

    def lyapunov(self, q, qd) -> np.ndarray:
        """The leaf's ``V = Σ_k ½ żᵀGż + Φ``, ``(B,)``."""
        goal = self._goal(self.offset.goal, q.shape[0], len(self.idx))
        return K.block_potential(
            q, qd, self.idx, goal, self.leaf.dim, self.kind, self.params, self.table, self.far
        )


class DistanceEdge:
    """A distance map (circles, point pairs, box walls) into a collision or
    distance-preservation leaf (``K.distance_edge``: each distance's geometry, ends and
    scale)."""

    def __init__(self, task_map, leaf):
        self.map, self.leaf = task_map, leaf
        dim, P = task_map.dim, task_map.out_dim
        self.normals, self.offset = np.zeros((P, dim)), np.zeros(P)
        self.scales = None  # per distance (1, P), or None: the circles' radii, read in place
        geo, ends = K.CENTRE, np.zeros(P, dtype=np.int64)
        if isinstance(task_map, CircleDistance):  # K points to one centre
            self.pi, self.pj = np.arange(P), ends
            self.scales = np.full((1, P), task_map.radius)
        elif isinstance(task_map, CirclesDistance):  # one point to K centres
            self.pi, self.pj = ends, np.arange(P)
        elif isinstance(task_map, BoxDistance):  # one point to the 2·dim walls
            geo, self.pi, self.pj = K.PLANE, ends, ends
            self.normals[np.arange(P), task_map._axis] = task_map._sign
            self.offset = np.ascontiguousarray(task_map._offset)
            self.scales = np.full((1, P), task_map.scale)
        else:  # PairwiseDistance
            geo = K.POINT
            self.pi = np.ascontiguousarray(task_map.pairs[:, 0])
            self.pj = np.ascontiguousarray(task_map.pairs[:, 1])
            self.offset = np.ascontiguousarray(task_map.offset, dtype=float)
            self.scales = np.full((1, P), task_map.scale)
        self.geo = geo
        self.kind, self.params = self._params()
        self._centers, self._radii = _Rows("circle centres"), _Rows("circle radii")
        self._no_centers = np.zeros((1, 1, dim))

    def _params(self):
        """The leaf's kind and parameters for the kernels (read when the tree is built)."""
        p = self.leaf.params
        if isinstance(self.leaf, DistancePreservation):
            return K.PRESERVATION, np.array([p.gain, p.eta, p.w])
        kind = K.COLLISION_QUADRATIC if p.gate == "quadratic" else K.COLLISION_EXPONENTIAL
        return kind, np.array([p.epsilon, p.alpha_b, p.eta, p.gate_sigma])

    def _args(self, B: int) -> tuple:
        """The map's part of ``K.distance_edge``'s arguments, ``(pi, pj, geo, centers,
        normals, offset, scales, dim)``, with the current centres and radii."""
        task_map, dim = self.map, self.map.dim
        centers, scales = self._no_centers, self.scales
        if isinstance(task_map, CircleDistance):
            centers = self._centers(task_map.center, B, dim).reshape(-1, 1, dim)
        elif isinstance(task_map, CirclesDistance):
            c, P = task_map.centers, task_map.K
            flat = c.reshape(c.shape[0], -1) if c.ndim == 3 else c.reshape(-1)
            centers = self._centers(flat, B, P * dim).reshape(-1, P, dim)
            scales = self._radii(task_map.radii, B, P)
        return (self.pi, self.pj, self.geo, centers, self.normals, self.offset, scales, dim)

    def program_args(self, action, B: int) -> tuple:
        """This edge as ``K.tree_stage`` takes it: ``(pi, pj, geo, centers, normals, offset,
        scales, dim, kind, p)``."""
        _no_action(self.leaf, action)
        pi, pj, geo, centers, normals, offset, scales, dim = self._args(B)
        centers, scales = _writable(centers), _writable(scales)
        return (pi, pj, geo, centers, normals, offset, scales, dim, self.kind, self.params)

    def evaluate(self, q, qd, t, action, F, MM) -> LeafEval:
        """The leaf's ``LeafEval``; adds the pullback into ``F (B, n)``, ``MM (B, n, n)``."""
        _no_action(self.leaf, action)
        B, P = q.shape[0], len(self.pi)
        out, vdot = np.empty((6, B, P)), np.empty(B)
        K.distance_edge(q, qd, *self._args(B), self.kind, self.params, F, MM, out, vdot)
        f, M, xi, gphi, energy, damp = out
        col = (B, P, 1)
        M = M.reshape(B, P, 1, 1)
        geometry = Geometry(M, xi.reshape(col), gphi.reshape(col), energy, damp.reshape(col))
        return LeafEval(f.reshape(col), M, geometry, vdot, vdot)

    def lyapunov(self, q, qd) -> np.ndarray:
        """The leaf's ``V = Σ_p ½ g ṡ² + Φ``, ``(B,)``."""
        return K.distance_potential(q, qd, *self._args(q.shape[0]), self.kind, self.params)


def _writable(a: np.ndarray) -> np.ndarray:
    """``a``, or a copy where it is read-only: the kernels' edge tuples must share one type."""
    return a if a.flags.writeable else a.copy()


def _no_action(leaf, action):
    if action is not None:
        raise ValueError(f"leaf '{leaf.name}' is a GDS leaf and takes no action")


# Placeholders for a tree without edges of one family: numba cannot iterate an empty tuple,
# and an edge with no blocks (no pairs) adds nothing.
_NO_BLOCKS = (
    np.zeros(0, dtype=np.int64),
    np.zeros((1, 0)),
    _NO_ACTION,
    0,
    np.zeros(9),
    np.zeros(5, dtype=np.int64),
    1,
    _NO_TABLE,
    0.0,
)
_NO_DISTANCES = (
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    0,
    np.zeros((1, 1, 1)),
    np.zeros((0, 1)),
    np.zeros(0),
    np.ones((1, 0)),
    1,
    0,
    np.zeros(4),
)


def program(edges: list, actions: dict, names: list, B: int) -> tuple:
    """A compiled tree's edges, with their current goals and the ``actions`` (leaf name →
    array), as the whole-tree kernels (``K.tree_stage``, ``K.tree_potential``) take them:
    ``(blocks, distances)``, tuples of per-edge argument tuples.  ``names`` are the edges'
    leaf names.  The kernels add the block edges first: the shipped trees list them first,
    so that the sums are in the order of ``RMPTree.evaluate``."""
    blocks, distances = [], []
    for edge, name in zip(edges, names):
        family = blocks if isinstance(edge, BlockEdge) else distances
        family.append(edge.program_args(actions.get(name), B))
    return tuple(blocks) or (_NO_BLOCKS,), tuple(distances) or (_NO_DISTANCES,)


def _edge(task_map, child):
    """The compiled edge of ``(task_map, child)``, or ``None`` if it has none."""
    leaf_type = type(child)
    if leaf_type is ClfLeaf:
        block_leaf = type(child.geometry_leaf) is GoalAttractor
    else:
        block_leaf = leaf_type in (GoalAttractor, Damper)
    map_type = type(task_map)
    if block_leaf:
        if map_type is Offset:
            return BlockEdge(np.arange(task_map.in_dim), task_map, child)
        if (
            map_type is Compose
            and type(task_map.first) is Select
            and type(task_map.second) is Offset
        ):
            return BlockEdge(task_map.first.indices, task_map.second, child)
        return None
    if leaf_type in (CollisionAvoidance, DistancePreservation) and map_type in (
        BoxDistance,
        CircleDistance,
        CirclesDistance,
        PairwiseDistance,
    ):
        return DistanceEdge(task_map, child)
    return None


def plan(root) -> list | None:
    """The compiled edges of a root ``Node``, or ``None`` if the tree must run numpy."""
    if not ENABLED:
        return None
    edges = []
    for task_map, child in root.edges:
        edge = _edge(task_map, child)
        if edge is None:
            return None
        edges.append(edge)
    return edges
