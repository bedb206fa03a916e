"""The RMPflow-CLF leaf (paper eq. (23), docs/theory.md §5.2): a nominal force projected onto
its CLF half-space.

For a leaf geometry ``(G, Φ)`` the CLF constraint on the leaf force is

    żᵀ f ≤ b,   b = −żᵀ(∇Φ + ξ_G) − α(ż),

and the minimally invasive force is the closest point to the nominal ``f_d`` in the P-norm,

    f* = f_d − λ P⁻¹ ż,   λ = max(0, żᵀ f_d − b) / (żᵀ P⁻¹ ż),

with ``P = I`` (``weight="identity"``) or ``P = M⁻¹`` (``weight="inverse_metric"``, i.e. the
closest acceleration in the M-norm).  Each of the K blocks of a leaf has its own constraint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .leaves import Geometry, Leaf, LeafEval, _dot
from .nominal import NOMINALS, check_nominal, learnable


@dataclass
class ClfDiagnostics:
    """What the projection did, per block: shapes ``(B, K, d)`` for forces, ``(B, K)`` else.

    nominal: ``f_d`` before projection; active: whether the constraint was violated (and, with
    projection on, enforced); multiplier: ``λ ≥ 0``; slack: ``b − żᵀf`` of the applied force
    (≥ 0 when projected, negative where an unprojected nominal violates the CLF); alpha: ``α``.
    """

    nominal: np.ndarray
    active: np.ndarray
    multiplier: np.ndarray
    slack: np.ndarray
    alpha: np.ndarray


def project_halfspace(f_d, normal, bound, metric=None):
    """Closest point to ``f_d`` in ``{f : normalᵀ f ≤ bound}`` in the P-norm.

    ``f_d``, ``normal``: ``(..., d)``; ``bound``: ``(...)``; ``metric``: ``None`` for ``P = I``
    or ``M`` ``(..., d, d)`` for ``P = M⁻¹``.  Returns ``(f, λ)``; a zero normal leaves ``f_d``
    unchanged (the constraint then reads ``0 ≤ bound``).
    """
    direction = normal if metric is None else (metric @ normal[..., None])[..., 0]
    denom = _dot(normal, direction)
    excess = _dot(normal, f_d) - bound
    # λ = max(0, excess) / denom, and 0 where denom = 0 (a zero normal)
    lam = np.divide(np.maximum(excess, 0.0), denom, out=np.zeros_like(denom), where=denom > 0.0)
    return f_d - lam[..., None] * direction, lam


class ClfLeaf(Leaf):
    """A leaf whose force is a nominal controller projected onto its CLF half-space.

    geometry: a GDS leaf that supplies ``G``, ``Φ`` and their curvature terms (its damping is
    used only by the ``"gds"`` nominal); nominal: a name in ``NOMINALS``; rate: ``"metric"``
    (``α = c żᵀGż``, default) or ``"plain"`` (``α = c‖ż‖²``); rate_coef: ``c``, default
    ``geometry.clf_rate_coef()`` (so the GDS force is never projected); weight: ``"identity"`` or
    ``"inverse_metric"``; action_scale, v_ref: the learnable form's authority (task units/s²)
    and gate speed (task units/s); projection: ``False`` passes the nominal through unprojected
    (the unfiltered baseline) while still reporting the CLF diagnostics.
    """

    def __init__(
        self,
        geometry: Leaf,
        nominal="potential",
        rate="metric",
        rate_coef=None,
        weight="identity",
        action_scale=5.0,
        v_ref=1.0,
        projection=True,
        name=None,
    ):
        check_nominal(nominal)
        if rate not in ("metric", "plain"):
            raise ValueError(f"unknown rate {rate!r}; choose 'metric' or 'plain'")
        if weight not in ("identity", "inverse_metric"):
            raise ValueError(f"unknown weight {weight!r}; choose 'identity' or 'inverse_metric'")
        coef = geometry.clf_rate_coef() if rate_coef is None else rate_coef
        if coef is None:
            raise ValueError(
                f"leaf {geometry.name!r} has no default CLF rate coefficient; pass rate_coef"
            )
        coef = float(coef)
        if not coef > 0:
            raise ValueError(f"the CLF rate coefficient must be positive, got {coef}")
        if not (action_scale > 0 and v_ref > 0):
            raise ValueError("action_scale and v_ref must be positive")
        self.geometry_leaf, self.nominal, self.rate, self.rate_coef = geometry, nominal, rate, coef
        self.weight, self.action_scale, self.v_ref = weight, float(action_scale), float(v_ref)
        self.projection = bool(projection)
        self.dim = geometry.dim
        self.name = geometry.name if name is None else name

    def metric(self, z, zd):
        return self.geometry_leaf.metric(z, zd)

    def potential(self, z):
        return self.geometry_leaf.potential(z)

    def geometry(self, z, zd) -> Geometry:
        return self.geometry_leaf.geometry(z, zd)

    def alpha(self, g: Geometry, zd) -> np.ndarray:
        """The class-K rate ``α`` per block, shape ``(B, K)``."""
        if self.rate == "metric":
            return self.rate_coef * g.energy
        return self.rate_coef * _dot(zd, zd)

    def nominal_force(self, g: Geometry, zd, t=0.0, action=None) -> np.ndarray:
        """``f_d``: the base nominal, plus the gated action term when an action is given."""
        base = NOMINALS[self.nominal](g, zd, t)
        if action is None:
            return base
        action = np.asarray(action, dtype=float).reshape(base.shape)
        return learnable(base, g, zd, action, self.action_scale, self.v_ref)

    def evaluate(self, z, zd, t=0.0, action=None) -> LeafEval:
        g = self.geometry(z, zd)
        return self.project(g, zd, self.nominal_force(g, zd, t, action))

    def project(self, g: Geometry, zd, f_d) -> LeafEval:
        """Project ``f_d`` (``(B, K, d)``) onto the CLF half-space of every block."""
        alpha = self.alpha(g, zd)
        c = _dot(zd, g.grad_phi + g.xi)  # żᵀ(∇Φ + ξ)
        b = -c - alpha
        metric = g.M if self.weight == "inverse_metric" else None
        if self.projection:
            f, lam = project_halfspace(f_d, zd, b, metric)
        else:
            f, lam = f_d, project_halfspace(f_d, zd, b, metric)[1]
        zf = _dot(zd, f)
        vdot = (zf + c).sum(axis=1)  # Σ żᵀ(f + ξ + ∇Φ)
        diag = ClfDiagnostics(f_d, lam > 0.0, lam, b - zf, alpha)
        return LeafEval(f, g.M, g, vdot, -alpha.sum(axis=1), diag)
