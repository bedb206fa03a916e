"""Recipe 1 (docs/extending.md): a new leaf, a "soft well" around the goal.

Metric ``G(z) = w(z) I`` with ``w(z) = 1 + c‖z‖²`` (heavier far from the goal), potential
``Φ(z) = ½ k‖z‖²``, damping ``B = η G``.  Its metric depends on position only, so ``Ξ_G = 0``
(``M = G``) and the curvature is ``ξ_G = (∇w·ż) ż − ½‖ż‖² ∇w``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rmp_gym.rmp import Geometry, Leaf


@dataclass(frozen=True)
class SoftWellParams:
    c: float = 0.5  # metric growth per unit² of distance
    k: float = 2.0  # potential stiffness (1/s²)
    eta: float = 1.5  # damping gain


class SoftWell(Leaf):
    """The toy leaf on ``z = y − goal``, blocks of dimension ``dim``."""

    def __init__(self, params: SoftWellParams = SoftWellParams(), name="goal", dim=2):
        self.params, self.name, self.dim = params, name, dim

    def clf_rate_coef(self):
        return self.params.eta / 2.0

    def _w(self, z):
        return 1.0 + self.params.c * np.vecdot(z, z)  # (B, K)

    def metric(self, z, zd):
        return self._w(z)[..., None, None] * np.eye(self.dim)

    def potential(self, z):
        return 0.5 * self.params.k * np.vecdot(z, z)

    def geometry(self, z, zd):
        p, w = self.params, self._w(z)
        grad_w = 2.0 * p.c * z
        speed2 = np.vecdot(zd, zd)
        xi = zd * np.vecdot(grad_w, zd)[..., None] - 0.5 * speed2[..., None] * grad_w
        M = w[..., None, None] * np.eye(self.dim)
        return Geometry(M, xi, p.k * z, w * speed2, (p.eta * w)[..., None] * zd)
