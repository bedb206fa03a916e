"""GDS leaf RMPs (docs/theory.md §2), batched over B and over K identical blocks.

A leaf lives on a task coordinate ``z`` of shape ``(B, K, d)``: K independent copies of a
``d``-dimensional leaf (one goal per robot, one distance per pair, ...), each with its own
metric block.  A GDS leaf has a metric ``G(z, ż)``, damping ``B = η G`` and potential
``Φ(z)``; its natural form is ``M = G + Ξ_G`` and ``f = −∇Φ − B ż − ξ_G``.  Its Lyapunov
term is ``V = ½ żᵀ G ż + Φ`` and, under RMPflow, ``ż ᵀ(f + ξ + ∇Φ) = −żᵀ B ż``.

``geometry(z, zd)`` returns the terms a CLF leaf needs too; ``evaluate`` returns the GDS RMP.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

# Gauss–Legendre rule on [0, 1] for the goal attractor's potential (smooth integrand).
_GL_X, _GL_W = np.polynomial.legendre.leggauss(40)
_GL_X, _GL_W = 0.5 * (_GL_X + 1.0), 0.5 * _GL_W


class Geometry(NamedTuple):
    """A leaf's geometric terms at ``(z, ż)``; every array has the leaf's block shape.

    M (B, K, d, d): inertia ``G + Ξ_G``; xi (B, K, d): curvature ``ξ_G``;
    grad_phi (B, K, d): ``∇Φ``; energy (B, K): ``żᵀ G ż``; damping (B, K, d): ``B ż``.
    """

    M: np.ndarray
    xi: np.ndarray
    grad_phi: np.ndarray
    energy: np.ndarray
    damping: np.ndarray


@dataclass
class LeafEval:
    """A leaf's RMP and certificate terms at one state.

    f (B, K, d): natural-form force; M (B, K, d, d): inertia blocks; geometry: the GDS terms;
    vdot (B,): ``Σ_k ż_kᵀ(f_k + ξ_k + ∇Φ_k)``; bound (B,): the leaf's guaranteed rate
    (``−Σ α_k`` for a CLF leaf, ``−Σ żᵀBż`` for a GDS leaf); clf: projection diagnostics.
    """

    f: np.ndarray
    M: np.ndarray
    geometry: Geometry
    vdot: np.ndarray
    bound: np.ndarray
    clf: object = None


_dot = np.vecdot  # inner product over the last axis


_EYES: dict[int, np.ndarray] = {}


def _eye(d: int) -> np.ndarray:
    """A cached, read-only ``d × d`` identity."""
    eye = _EYES.get(d)
    if eye is None:
        eye = _EYES[d] = np.eye(d)
        eye.setflags(write=False)
    return eye


class Leaf(ABC):
    """Base class of a leaf RMP with block dimension ``dim``, named in its tree by ``name``.

    A leaf lives on K blocks of a task coordinate, ``z, ż`` of shape ``(B, K, dim)``.  A new
    leaf implements ``metric``, ``potential`` and ``geometry`` (its GDS terms); the default
    ``evaluate`` is then the GDS RMP ``f = −∇Φ − Bż − ξ``, ``M = G + Ξ``, and ``ClfLeaf`` can
    wrap it to project a nominal controller instead.  ``clf_rate_coef`` gives the default
    CLF rate of such a wrapper.  docs/extending.md has a worked example; docs/theory.md §1
    and §2 the formulas.
    """

    dim: int
    name: str

    @abstractmethod
    def metric(self, z: np.ndarray, zd: np.ndarray) -> np.ndarray:
        """``G(z, ż)``, shape ``(B, K, d, d)``, symmetric positive definite per block."""

    @abstractmethod
    def potential(self, z: np.ndarray) -> np.ndarray:
        """``Φ(z)``, shape ``(B, K)``, bounded below."""

    @abstractmethod
    def geometry(self, z: np.ndarray, zd: np.ndarray) -> Geometry:
        """The GDS terms at ``(z, ż)``: inertia ``M = G + Ξ_G``, curvature ``ξ_G``, ``∇Φ``,
        energy ``żᵀGż`` and damping ``Bż`` (shapes in ``Geometry``)."""

    def clf_rate_coef(self) -> float | None:
        """Default coefficient ``c`` of the rate ``α = c żᵀGż`` of a ``ClfLeaf`` over this
        leaf, or ``None`` if the leaf has none (``ClfLeaf`` then needs ``rate_coef``).  GDS
        leaves with damping ``B = ηG`` return ``η/2``: their own GDS force then satisfies the
        CLF constraint and is never projected (docs/theory.md §5)."""
        return None

    def lyapunov(self, z: np.ndarray, zd: np.ndarray) -> np.ndarray:
        """``V = Σ_k ½ ż_kᵀ G ż_k + Φ_k``, shape ``(B,)``."""
        G = self.metric(z, zd)
        kinetic = 0.5 * _dot(zd, (G @ zd[..., None])[..., 0])
        return (kinetic + self.potential(z)).sum(axis=1)

    def evaluate(self, z, zd, t=0.0, action=None) -> LeafEval:
        """The GDS RMP ``f = −∇Φ − Bż − ξ``, ``M = G + Ξ`` and its certificate terms."""
        if action is not None:
            raise ValueError(f"leaf '{self.name}' is a GDS leaf and takes no action")
        g = self.geometry(z, zd)
        f = -g.grad_phi - g.damping - g.xi
        dissipation = -_dot(zd, g.damping).sum(axis=1)
        return LeafEval(f, g.M, g, dissipation, dissipation)


@dataclass(frozen=True)
class GoalAttractorParams:
    """RMPflow's GoalAttractorUni: metric ``w(z) I``, potential gradient ``gain·w·tanh(α‖z‖)ẑ``."""

    w_u: float = 10.0
    w_l: float = 1.0
    sigma: float = 1.0
    alpha: float = 1.0
    eta: float = 2.0
    gain: float = 1.0

    def __post_init__(self):
        if not (self.w_u >= self.w_l > 0 and self.sigma > 0 and self.alpha > 0):
            raise ValueError(f"GoalAttractorParams: need w_u ≥ w_l > 0, σ > 0, α > 0: {self}")
        if self.eta < 0 or self.gain <= 0:
            raise ValueError(f"GoalAttractorParams: need η ≥ 0 and gain > 0: {self}")


class GoalAttractor(Leaf):
    """Goal attractor on ``z = y − goal`` (docs/theory.md §2.1), blocks of dimension ``dim``."""

    def __init__(self, params: GoalAttractorParams = GoalAttractorParams(), name="goal", dim=2):
        self.params, self.name, self.dim = params, name, dim

    def _weight(self, z):
        p = self.params
        r2 = _dot(z, z)
        e = (p.w_u - p.w_l) * np.exp((-0.5 / p.sigma**2) * r2)
        return r2, e + p.w_l, e

    def clf_rate_coef(self):
        return self.params.eta / 2.0

    def metric(self, z, zd):
        _, w, _ = self._weight(z)
        return w[..., None, None] * _eye(self.dim)

    def geometry(self, z, zd):
        p = self.params
        r2, w, e = self._weight(z)
        # tanh(αr)/r, → α at the goal: r is floored at a tiny value (where tanh(αr) = αr
        # exactly in floating point), not switched by a branch
        r = np.maximum(np.sqrt(r2), 1e-150)
        ratio = np.tanh(p.alpha * r) / r
        grad_phi = (w * ratio if p.gain == 1.0 else p.gain * w * ratio)[..., None] * z
        grad_w = ((-1.0 / p.sigma**2) * e)[..., None] * z  # ∇w
        speed2 = _dot(zd, zd)
        xi = zd * _dot(grad_w, zd)[..., None] - (0.5 * speed2)[..., None] * grad_w
        M = w[..., None, None] * _eye(self.dim)
        return Geometry(M, xi, grad_phi, w * speed2, (p.eta * w)[..., None] * zd)

    def potential(self, z):
        """``Φ(r) = gain ∫₀^r w(ρ) tanh(αρ) dρ``: closed form for ``w_l``, quadrature for the
        Gaussian part."""
        p = self.params
        r = np.sqrt(_dot(z, z))
        ar = p.alpha * r
        # log cosh(x) = log1p(2 sinh²(x/2)) without cancellation for small x, and
        # x + log1p(e^{−2x}) − log 2 (no overflow) for large x
        small = np.sinh(0.5 * np.minimum(ar, 20.0))
        logcosh = np.where(
            ar < 20.0, np.log1p(2.0 * small * small), ar + np.log1p(np.exp(-2.0 * ar)) - np.log(2.0)
        )
        upper = np.minimum(r, 10.0 * p.sigma)  # beyond 10σ the Gaussian part is below 1e-21
        # Two panels: tanh(αρ) has poles at ±iπ/(2α), close to [0, 10σ] when ασ is large, so
        # the rule on a single panel loses accuracy (1e-8 at ασ = 20); beyond 18/α,
        # tanh(αρ) = 1 to round-off and the integrand is a smooth Gaussian.
        if 18.0 >= 10.0 * p.sigma * p.alpha:
            panels = ((0.0 * upper, upper),)
        else:
            split = np.minimum(upper, 18.0 / p.alpha)
            panels = ((0.0 * split, split), (split, upper - split))
        gauss = 0.0
        for lo, width in panels:
            rho = lo[..., None] + width[..., None] * _GL_X
            integrand = np.exp(-0.5 * rho**2 / p.sigma**2) * np.tanh(p.alpha * rho)
            gauss = gauss + width * (integrand @ _GL_W)
        return p.gain * (p.w_l / p.alpha * logcosh + (p.w_u - p.w_l) * gauss)


@dataclass(frozen=True)
class CollisionAvoidanceParams:
    """RMPflow's CollisionAvoidance on ``s = d/R − 1``: ``w = s⁻⁴``, gated metric ``g = w u(ṡ)``.

    ``gate`` is ``"quadratic"`` (``u = ε + min(0, ṡ) ṡ``, the default) or ``"exponential"``
    (``u = ε + 1 − exp(−ṡ²/(2σ²))`` when approaching, ``σ = gate_sigma``).
    """

    epsilon: float = 0.2
    alpha_b: float = 1e-5
    eta: float = 0.0
    gate: str = "quadratic"
    gate_sigma: float = 1.0

    def __post_init__(self):
        if self.epsilon <= 0 or self.alpha_b <= 0 or self.eta < 0 or self.gate_sigma <= 0:
            raise ValueError(f"CollisionAvoidanceParams: need ε, α_b, σ > 0 and η ≥ 0: {self}")
        if self.gate not in ("quadratic", "exponential"):
            raise ValueError(f"CollisionAvoidanceParams: unknown gate {self.gate!r}")


class CollisionAvoidance(Leaf):
    """Barrier leaf on a normalised distance ``s > 0`` (obstacles §2.2, robot pairs §2.3)."""

    dim = 1

    def __init__(
        self, params: CollisionAvoidanceParams = CollisionAvoidanceParams(), name="collision"
    ):
        self.params, self.name = params, name

    def _gate(self, sd):
        """``u(ṡ)`` and ``u'(ṡ)``."""
        p = self.params
        approach = np.minimum(sd, 0.0)
        if p.gate == "quadratic":
            return p.epsilon + approach * sd, 2.0 * approach
        e = np.exp(-0.5 * approach**2 / p.gate_sigma**2)
        return p.epsilon + 1.0 - e, approach / p.gate_sigma**2 * e

    def clf_rate_coef(self):
        return self.params.eta / 2.0

    def metric(self, z, zd):
        s, sd = z[..., 0], zd[..., 0]
        u, _ = self._gate(sd)
        s2 = s * s
        return (u / (s2 * s2))[..., None, None]

    def geometry(self, z, zd):
        p = self.params
        s, sd = z[..., 0], zd[..., 0]
        s2 = s * s
        w = 1.0 / (s2 * s2)  # s⁻⁴
        dw = (-4.0 * w) / s  # w' = −4 s⁻⁵
        u, du = self._gate(sd)
        g = w * u
        sd2 = sd * sd
        M = (w * (u + 0.5 * sd * du))[..., None, None]  # g + ½ ṡ w u'
        xi = ((0.5 * sd2) * u * dw)[..., None]
        grad_phi = ((p.alpha_b * w) * dw)[..., None]
        damping = (p.eta * g * sd)[..., None] if p.eta else np.zeros_like(zd)
        return Geometry(M, xi, grad_phi, g * sd2, damping)

    def potential(self, z):
        s2 = z[..., 0] * z[..., 0]
        s4 = s2 * s2
        return (0.5 * self.params.alpha_b) / (s4 * s4)  # ½ α_b w², w = s⁻⁴


@dataclass(frozen=True)
class DistancePreservationParams:
    """Formation leaf on ``s = ‖y_i − y_j‖ − d_ij``: constant metric ``w``, ``Φ = ½ gain w s²``."""

    gain: float = 1.0
    eta: float = 2.0
    w: float = 1.0

    def __post_init__(self):
        if self.gain <= 0 or self.eta < 0 or self.w <= 0:
            raise ValueError(f"DistancePreservationParams: need gain, w > 0 and η ≥ 0: {self}")


class DistancePreservation(Leaf):
    """Formation distance leaf (docs/theory.md §2.4)."""

    dim = 1

    def __init__(
        self, params: DistancePreservationParams = DistancePreservationParams(), name="formation"
    ):
        self.params, self.name = params, name

    def clf_rate_coef(self):
        return self.params.eta / 2.0

    def metric(self, z, zd):
        return np.full(z.shape + (1,), self.params.w)

    def geometry(self, z, zd):
        p = self.params
        M = np.full(z.shape + (1,), p.w)
        grad_phi = p.gain * p.w * z
        sd = zd[..., 0]
        return Geometry(M, np.zeros_like(z), grad_phi, p.w * sd**2, p.eta * p.w * zd)

    def potential(self, z):
        return 0.5 * self.params.gain * self.params.w * z[..., 0] ** 2


@dataclass(frozen=True)
class DamperParams:
    """Damper: ``M = w I``, ``f = −η w ẏ``, no potential."""

    w: float = 0.01
    eta: float = 1.0

    def __post_init__(self):
        if self.w <= 0 or self.eta < 0:
            raise ValueError(f"DamperParams: need w > 0 and η ≥ 0: {self}")


class Damper(Leaf):
    """Damper leaf on a robot's own coordinates (docs/theory.md §2.5), blocks of dimension
    ``dim``."""

    def __init__(self, params: DamperParams = DamperParams(), name="damper", dim=2):
        self.params, self.name, self.dim = params, name, dim

    def clf_rate_coef(self):
        return self.params.eta / 2.0

    def metric(self, z, zd):
        return np.broadcast_to(self.params.w * _eye(self.dim), z.shape + (self.dim,))

    def geometry(self, z, zd):
        p = self.params
        M = np.broadcast_to(p.w * _eye(self.dim), z.shape + (self.dim,))
        zero = np.zeros_like(z)
        return Geometry(M, zero, zero, p.w * _dot(zd, zd), (p.eta * p.w) * zd)

    def potential(self, z):
        return np.zeros(z.shape[:2])
