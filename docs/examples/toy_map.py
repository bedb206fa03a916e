"""Recipe 2 (docs/extending.md): a new task map, half the squared distance to a point.

``y = ½‖x − c‖²`` (one coordinate), ``J = (x − c)ᵀ``, ``J̇ ẋ = ‖ẋ‖²``.  Implementing
``value``, ``jacobian`` and ``jdot_xd`` is enough: ``TaskMap`` supplies the pushforward and
the pullback.
"""

from __future__ import annotations

import numpy as np

from rmp_gym.rmp import TaskMap


class HalfSquaredDistance(TaskMap):
    """``ψ(x) = ½‖x − c‖²`` from ``n`` coordinates to 1."""

    def __init__(self, center):
        self.center = np.asarray(center, dtype=float)
        self.in_dim, self.out_dim = len(self.center), 1

    def value(self, x):
        d = x - self.center
        return 0.5 * np.vecdot(d, d)[:, None]

    def jacobian(self, x):
        return (x - self.center)[:, None, :]

    def jdot_xd(self, x, xd):
        return np.vecdot(xd, xd)[:, None]
