"""Closed-loop integration of ``q̈ = resolve(tree(q, q̇, t, action))`` over a control period.

The policy's action is held over the period (zero-order hold); the base nominal, the speed
gate, the metrics and the CLF projection are state feedback, re-evaluated at every RK4 stage.
Step control keeps the discrete Lyapunov function non-increasing: a substep that would raise
``V`` by more than its share of ``tol · max(1, |V_start|)`` (for a certified tree, see
``lyapunov_control``), reach zero clearance, or leave the finite numbers is halved, down to
``max_depth`` halvings; an instance that still fails at the depth limit is accepted and
reported in ``StepResult.depth_limit_hit``, never silently.  Batches larger than the
simulator's ``chunk`` are integrated chunk by chunk, and with ``num_threads`` > 1 a large
batch is cut into parts integrated on that many threads (``rmp_gym.sim.threads``); neither
changes a result, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, fields, is_dataclass

import numpy as np

from ..rmp.tree import _PIVOT_TOL as PIVOT_TOL
from ..rmp.tree import RMPTree, TreeEval
from .certificate import LYAPUNOV_TOL
from .threads import map_parts, parts, resolve_threads, spans

try:  # numba is optional: without it every substep runs numpy
    from ..rmp import _kernels
except ImportError:
    _kernels = None

# Points inside a substep where the clearance is sampled on the cubic Hermite interpolant.
_HERMITE_S = np.array([0.25, 0.5, 0.75])
# Rows: the substep's end (s = 1), its start (s = 0) and the interior points; columns: the
# Hermite basis (h00, h10, h01, h11) weighting (q0, h·q̇0, q1, h·q̇1).
_HERMITE = np.array(
    [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0]]
    + [
        [2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2]
        for s in _HERMITE_S
    ]
)


@dataclass
class StepResult:
    """One control period for a batch of B instances.

    q, qd (B, n): state after the period; t (B,): time after it (s);
    lyapunov_before, lyapunov_after (B,): V at the start and the end;
    start (TreeEval): the tree at the start state under the applied controller (its ``vdot``
    and ``bound`` are the certificate at that state); substeps (B,): RK4 substeps used;
    depth_limit_hit (B,): a substep failed step control even at the depth limit (under
    step control: the fallback replaced it); stopped (B,): the fallback's stop was used;
    min_clearance (B,): the smallest clearance over the period (``inf`` if the task has none);
    bound_integral (B,): ``∫ bound dt`` over the period (V units, ≤ 0), the certified rate
    ``bound`` of every RK4 stage combined with the RK4 weights ``h/6·(1, 2, 2, 1)`` over every
    accepted substep (halvings included), so that a correct closed loop satisfies
    ``lyapunov_after − lyapunov_before ≤ bound_integral + ε`` with ``ε`` the integration
    error (see ``bound_integral_tolerance``); a substep whose stages left the finite numbers
    (the instance stays put and is reported) contributes 0.
    """

    q: np.ndarray
    qd: np.ndarray
    t: np.ndarray
    lyapunov_before: np.ndarray
    lyapunov_after: np.ndarray
    start: TreeEval
    substeps: np.ndarray
    depth_limit_hit: np.ndarray
    min_clearance: np.ndarray
    bound_integral: np.ndarray
    stopped: np.ndarray


class Simulator:
    """RK4 with Lyapunov step control for an ``RMPTree`` (batched over B).

    tree: the closed loop's RMP-tree; dt: control period (s, > 0); clearance: a function of
    ``q (B, n)`` returning the smallest distance minus safety distance ``(B,)``, or ``None``
    (one with per-instance geometry has ``take(index)``, restricted like the tree, and accepts
    ``(m·B, n)``: m configurations of each of its B instances, stacked);
    max_depth: the most halvings of one control period; tol: relative V tolerance; chunk:
    the most instances integrated at once (larger batches are integrated in consecutive
    chunks; ``None``: ``max(64, 2¹⁹ // n²)``, about 1 300 for a 10-robot tree, more than any
    batch for the 2D one; the kernels cut a chunk into cache-sized spans themselves).
    Chunking does not change results;
    lyapunov_control: subdivide substeps that raise V (``None``: only for a certified tree,
    i.e. unless a CLF leaf has its projection off — the unfiltered baseline's V rises in
    continuous time, where halving cannot help and would only run to the depth limit; its
    substeps are still subdivided for clearance and finiteness); num_threads: the threads a
    batch of a tree with compiled edges is integrated on (``None``: ``RMP_GYM_NUM_THREADS``,
    else ``max(1, cores − 1)``; ``rmp_gym.sim.threads``), which changes no result.
    """

    def __init__(
        self,
        tree: RMPTree,
        dt: float = 0.05,
        clearance: Callable[[np.ndarray], np.ndarray] | None = None,
        max_depth: int = 8,
        tol: float = LYAPUNOV_TOL,
        chunk: int | None = None,
        lyapunov_control: bool | None = None,
        num_threads: int | None = None,
    ):
        self.num_threads = num_threads  # checked by the setter
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        if max_depth < 0:
            raise ValueError(f"max_depth must be ≥ 0, got {max_depth}")
        if chunk is None:
            chunk = max(64, 2**19 // tree.dim**2)
        if int(chunk) != chunk or chunk < 1:
            raise ValueError(f"chunk must be a positive integer, got {chunk!r}")
        self.tree, self.dt, self.clearance = tree, float(dt), clearance
        self.max_depth, self.tol, self.chunk = int(max_depth), float(tol), int(chunk)
        if lyapunov_control is None:
            lyapunov_control = _certified(tree)
        self.lyapunov_control = bool(lyapunov_control)

    @property
    def num_threads(self) -> int:
        """The threads the compiled substeps of a batch may use (set: a positive int, or
        ``None`` for the default; ``ValueError`` otherwise)."""
        return self._num_threads

    @num_threads.setter
    def num_threads(self, value):
        self._num_threads = resolve_threads(value)

    def like(
        self,
        tree: RMPTree | None = None,
        dt: float | None = None,
        lyapunov_control: bool | None = None,
    ) -> Simulator:
        """A simulator with this one's settings but another ``tree``, period ``dt`` (s) or
        ``lyapunov_control`` (each ``None``: this one's)."""
        return self._like(tree, dt, lyapunov_control, self.clearance)

    def take(self, index) -> Simulator:
        """This simulator restricted to the batch instances ``index``: the tree, and the
        clearance where its geometry is per instance (``take``)."""
        return self._like(self.tree.take(index), None, None, _take(self.clearance, index))

    def _like(self, tree, dt, lyapunov_control, clearance) -> Simulator:
        return Simulator(
            self.tree if tree is None else tree,
            self.dt if dt is None else dt,
            clearance,
            self.max_depth,
            self.tol,
            self.chunk,
            self.lyapunov_control if lyapunov_control is None else lyapunov_control,
            self.num_threads,
        )

    def step(
        self, q, qd, t, actions: dict | None = None, lyapunov=None, finish=None
    ) -> StepResult | dict:
        """Integrate one control period from ``(q, qd)`` at time ``t`` (scalar or ``(B,)``).

        ``actions`` maps CLF leaf names to actions ``(B, K, d)``, held over the period;
        ``lyapunov`` is ``V(q, qd)`` ``(B,)`` if the caller already knows it (the previous
        step's ``lyapunov_after``, say), which saves one evaluation of V.

        ``finish``: a function ``(part, result)``, ``part`` a slice of the batch and
        ``result`` its ``StepResult``, run on the thread that integrated the part (the env
        layer's per-instance work, in parallel), returning a dict of arrays with a leading
        axis of the part's instances (nested dicts allowed) or ``None``; with it, ``step``
        returns the parts' dicts joined in batch order (``None`` if they returned ``None``)
        instead of the ``StepResult``.
        """
        q, qd = np.asarray(q, dtype=float), np.asarray(qd, dtype=float)
        B = q.shape[0]
        t = _per_instance(t, B)
        acts = {k: np.asarray(v, dtype=float).reshape(B, -1) for k, v in (actions or {}).items()}
        V0 = None if lyapunov is None else _per_instance(lyapunov, B)
        cuts, threads = parts(B, q.shape[1], self.chunk, self._threads_for(self.tree))
        if len(cuts) == 1:
            r = self._step(self.tree, self.clearance, q, qd, t, acts, V0)
            return r if finish is None else finish(cuts[0], r)

        def one(index):
            part = cuts[index]
            r = self._step(
                self.tree.take(part),
                _take(self.clearance, part),
                q[part],
                qd[part],
                t[part],
                {k: v[part] for k, v in acts.items()},
                None if V0 is None else V0[part],
            )
            return r if finish is None else finish(part, r)

        results = map_parts(one, len(cuts), threads)
        if finish is not None:
            return _concat(results)
        return StepResult(
            **{f.name: _concat([getattr(r, f.name) for r in results]) for f in fields(StepResult)}
        )

    def _threads_for(self, tree) -> int:
        """``num_threads`` for a tree with compiled edges (whose kernels release the GIL), 1
        for any other (numpy's threads are BLAS's business)."""
        return self.num_threads if getattr(tree, "compiled", False) else 1

    def _step(self, tree, clearance, q, qd, t, acts, V0) -> StepResult:
        start = tree.evaluate(q, qd, t, acts, strict=False)
        if V0 is None:
            V0 = tree.lyapunov(q, qd)
        budget = self.tol * np.maximum(1.0, np.abs(V0))
        q1, qd1, V1, clear, substeps, hit, bound, stopped = self._integrate(
            tree, clearance, q, qd, V0, t, self.dt, 0, acts, budget, (start.a, start.bound)
        )
        return StepResult(q1, qd1, t + self.dt, V0, V1, start, substeps, hit, clear, bound, stopped)

    def _integrate(self, tree, clearance, q, qd, V, t, h, depth, acts, budget, stage0=None):
        """Advance every instance of this (sub)batch by ``h`` seconds, halving where needed.

        Returns ``(q, qd, V, min_clearance, substeps, depth_limit_hit, bound_integral,
        stopped)`` after ``h``; ``stage0`` is ``(a, bound)`` at the start if already known.
        """
        q1, qd1, bound, V1, lost, clear = _substep(tree, clearance, q, qd, t, h, acts, stage0)
        # where resolve was undefined at some stage (a robot all but touching another, which
        # only an uncertified controller or a stage of a far too long substep reaches) the
        # substep fails: the instance stays put, in contact (clearance 0), and is halved or,
        # at the depth limit, replaced by the fallback (without step control: reported)
        clear[lost] = 0.0
        ok = (clear > 0.0) & np.isfinite(V1)
        if self.lyapunov_control:
            ok &= V1 <= V + budget * (h / self.dt)
        substeps = np.ones(len(q), dtype=int)
        stopped = np.zeros(len(q), dtype=bool)
        fail = np.flatnonzero(~ok)
        if depth == self.max_depth and self.lyapunov_control and len(fail):
            sub_acts = {k: v[fail] for k, v in acts.items()}
            q1[fail], qd1[fail], V1[fail], clear[fail], bound[fail], stopped[fail] = self._fallback(
                tree.take(fail),
                _take(clearance, fail),
                q[fail],
                qd[fail],
                V[fail],
                t[fail],
                h,
                sub_acts,
                budget[fail],
            )
        if depth == self.max_depth or ok.all():
            return q1, qd1, V1, clear, substeps, ~ok, bound, stopped
        hit = np.zeros(len(q), dtype=bool)
        sub, sub_acts = (
            (tree.take(fail), _take(clearance, fail)),
            {k: v[fail] for k, v in acts.items()},
        )
        state = (q[fail], qd[fail], V[fail])
        first = self._integrate(*sub, *state, t[fail], h / 2, depth + 1, sub_acts, budget[fail])
        second = self._integrate(
            *sub, *first[:3], t[fail] + h / 2, h / 2, depth + 1, sub_acts, budget[fail]
        )
        q1[fail], qd1[fail], V1[fail] = second[:3]
        clear[fail] = np.minimum(first[3], second[3])
        substeps[fail] = first[4] + second[4]
        hit[fail] = first[5] | second[5]
        bound[fail] = first[6] + second[6]
        stopped[fail] = first[7] | second[7]
        return q1, qd1, V1, clear, substeps, hit, bound, stopped

    def _fallback(self, tree, clearance, q, qd, V, t, h, acts, budget):
        """The certified replacement of a substep of ``h`` s that failed step control at the
        depth limit, for the m instances of ``tree`` at ``q, qd (m, n)``, ``V (m,)``.

        Returns ``(q1, qd1, V1, min_clearance, bound_integral, stopped)``: the substep with
        every action zeroed where that passes step control, else a stop ``(q, 0)`` (bound 0,
        the clearance of ``q``, which step control accepted; ``V(q, 0) ≤ V(q, q̇)``, the
        kinetic terms being ≥ 0).
        """
        zero = {k: np.zeros_like(v) for k, v in acts.items()}
        q1, qd1, bound, V1, lost, clear = _substep(tree, clearance, q, qd, t, h, zero, None)
        clear[lost] = 0.0
        stopped = ~((clear > 0.0) & np.isfinite(V1) & (V1 <= V + budget * (h / self.dt)))
        stop = np.flatnonzero(stopped)
        if len(stop):
            at, rest = q[stop], np.zeros_like(qd[stop])
            q1[stop], qd1[stop], bound[stop] = at, rest, 0.0
            V1[stop] = tree.take(stop).lyapunov(at, rest)
            clear[stop] = _path_clearance(_take(clearance, stop), at, rest, at, rest, h)
        return q1, qd1, V1, clear, bound, stopped

    @staticmethod
    def _rk4(tree, q, qd, t, h, acts, stage0=None):
        """One classical RK4 step of ``(q, q̇)``; ``stage0`` is ``(a, bound)`` at the start if
        already known.

        Returns ``(q1, qd1, bound_integral)``: the state after ``h`` and the RK4 quadrature
        ``h/6·(b₁ + 2b₂ + 2b₃ + b₄)`` of the stages' certified rates ``bound`` ``(B,)``.
        """

        def stage(x, v, tt):
            ev = tree.evaluate(x, v, tt, acts, strict=False)
            return ev.a, ev.bound

        k1a, b1 = stage(q, qd, t) if stage0 is None else stage0
        k2v = qd + 0.5 * h * k1a
        k2a, b2 = stage(q + 0.5 * h * qd, k2v, t + 0.5 * h)
        k3v = qd + 0.5 * h * k2a
        k3a, b3 = stage(q + 0.5 * h * k2v, k3v, t + 0.5 * h)
        k4v = qd + h * k3a
        k4a, b4 = stage(q + h * k3v, k4v, t + h)
        q1 = q + h / 6.0 * (qd + 2 * k2v + 2 * k3v + k4v)
        qd1 = qd + h / 6.0 * (k1a + 2 * k2a + 2 * k3a + k4a)
        return q1, qd1, h / 6.0 * (b1 + 2.0 * (b2 + b3) + b4)


def _per_instance(x, B: int) -> np.ndarray:
    """A scalar, one value or ``(B,)`` values as a fresh float array ``(B,)`` (``ValueError``
    for another shape)."""
    x = np.array(x, dtype=float)
    if x.shape == (B,):
        return x
    if x.size == 1:
        return np.full(B, x.reshape(-1)[0])
    raise ValueError(f"expected a scalar or shape ({B},), got shape {x.shape}")


def _substep(tree, clearance, q, qd, t, h, acts, stage0):
    """One RK4 substep of ``h`` s, by the compiled kernel where the tree has one, else numpy.

    Returns ``(q1, qd1, bound_integral, V1, lost, clearance)`` ``(B, n)``, ``(B,)``…: the
    state after ``h`` (an instance whose stages left the finite numbers, ``lost``, stays put
    with bound 0), V there and the smallest clearance over the substep (its start, its end
    and the interpolant between).
    """
    compiled = getattr(tree, "program", None)  # trees of other types have no kernel
    program = None if _kernels is None or compiled is None else compiled(acts, len(q))
    if program is None:
        q1, qd1, bound = Simulator._rk4(tree, q, qd, t, h, acts, stage0)
        lost = ~(np.isfinite(q1).all(axis=1) & np.isfinite(qd1).all(axis=1))
        if lost.any():
            q1[lost], qd1[lost], bound[lost] = q[lost], qd[lost], 0.0
        V1 = tree.lyapunov(q1, qd1)
        return q1, qd1, bound, V1, lost, _path_clearance(clearance, q, qd, q1, qd1, h)
    q, qd, t = (np.ascontiguousarray(a, dtype=float) for a in (q, qd, t))
    count = spans(*q.shape)
    if stage0 is None:
        stage0 = _kernels.tree_stage(q, qd, t, *program, PIVOT_TOL, count)
    a, b = (np.ascontiguousarray(x, dtype=float) for x in stage0)
    q1, qd1, bound, V1, lost, points = _kernels.rk4_substep(
        q, qd, t, h, a, b, *program, PIVOT_TOL, _HERMITE, count
    )
    if clearance is None:
        return q1, qd1, bound, V1, lost, np.full(len(q), np.inf)
    return q1, qd1, bound, V1, lost, clearance(points).reshape(-1, len(q)).min(axis=0)


def _path_clearance(clearance, q0, qd0, q1, qd1, h):
    """Smallest clearance at the substep's start and end and on its cubic Hermite
    interpolant."""
    if clearance is None:
        return np.full(q0.shape[0], np.inf)
    # The end, the start and the interior points in one call: (2 + S) B configurations.
    points = (
        _HERMITE[:, 0, None, None] * q0
        + _HERMITE[:, 1, None, None] * (h * qd0)
        + _HERMITE[:, 2, None, None] * q1
        + _HERMITE[:, 3, None, None] * (h * qd1)
    )
    B = q0.shape[0]
    return clearance(points.reshape(-1, q0.shape[1])).reshape(-1, B).min(axis=0)


def _take(clearance, index):
    """``clearance`` restricted to the instances ``index`` (shared geometry: itself)."""
    take = getattr(clearance, "take", None)
    return clearance if take is None else take(index)


def _certified(tree) -> bool:
    """Whether every CLF leaf of ``tree`` projects (trees without ``leaves``: assumed so)."""
    leaves = getattr(tree, "leaves", None)
    if not isinstance(leaves, dict):
        return True
    return all(getattr(leaf, "projection", True) for leaf in leaves.values())


def _concat(parts):
    """Concatenate per-chunk results along the batch axis: arrays, named tuples (Geometry) and
    dicts, recursively, and dataclasses (TreeEval, LeafEval, ...) joined lazily (``_Joined``)."""
    first = parts[0]
    if isinstance(first, np.ndarray):
        return np.concatenate(parts)
    if first is None:
        return None
    if isinstance(first, dict):
        return {k: _concat([p[k] for p in parts]) for k in first}
    if isinstance(first, tuple) and hasattr(first, "_fields"):
        return type(first)(*(_concat([p[i] for p in parts]) for i in range(len(first))))
    if is_dataclass(first):
        return _joined(parts)
    raise TypeError(f"cannot concatenate chunks of type {type(first).__name__}")


class _Joined:
    """Base of a dataclass result (``TreeEval``, ``LeafEval``, …) joined from the results of
    a batch's parts: each field is concatenated along the batch axis on its first access
    (``_JoinedField``), and kept.  A threaded step's ``start`` holds every leaf's metrics and
    the root's (``(B, n, n)``), which copied whole cost more than the step's other serial
    work; the env layer reads a few ``(B,)`` and ``(B, 2)`` fields of it."""

    def __reduce__(self):  # pickles (and copies) as the plain dataclass, every field joined
        base = type(self).__mro__[2]
        return base, tuple(getattr(self, f.name) for f in fields(base))


class _JoinedField:
    """A field of a ``_Joined`` result: the parts' values concatenated on first access, then
    kept in the instance (a non-data descriptor, which the instance's value shadows)."""

    def __init__(self, name: str):
        self.name = name

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        value = _concat([getattr(p, self.name) for p in obj.__dict__["_parts"]])
        obj.__dict__[self.name] = value
        return value


_JOINED: dict = {}  # the joined subclass of each dataclass


def _joined(parts):
    """The parts' dataclass results as one instance of a ``_Joined`` subclass of their type."""
    cls = type(parts[0])
    if issubclass(cls, _Joined):  # parts joined themselves
        cls = cls.__mro__[2]
    if cls not in _JOINED:
        names = {f.name: _JoinedField(f.name) for f in fields(cls)}
        _JOINED[cls] = type(cls.__name__, (_Joined, cls), {"__module__": cls.__module__, **names})
    out = object.__new__(_JOINED[cls])
    out.__dict__["_parts"] = list(parts)
    return out
