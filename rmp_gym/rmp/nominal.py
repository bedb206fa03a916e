"""Nominal controllers of a goal leaf (paper §V, docs/theory.md §5.4) and the learnable form
(docs/theory.md §5.5).

A nominal is a natural-form force ``f_d(z, ż, t)`` of shape ``(B, K, d)`` computed from the
leaf's geometry (``Geometry``).  All four equal ``−∇Φ`` at rest (``ż = 0``), the condition
under which RMPflow-CLF converges to critical points of the root potential.
"""

from __future__ import annotations

import numpy as np

from .leaves import Geometry, _dot

_TURN = np.array([1.0, -1.0])  # (x, y) ↦ (y, −x) after reversing the components

#: Time scale of the sinusoidal nominal (s): its swirl is weighted by ``sin(t / SINUSOID_TIME)``.
SINUSOID_TIME = 4.0


def sinusoid_phase(t) -> np.ndarray:
    """The phase ``t / SINUSOID_TIME`` (rad) of the sinusoidal nominal at time ``t`` (s)."""
    return np.asarray(t, dtype=float) / SINUSOID_TIME


def _time(t, ndim: int) -> np.ndarray:
    """Time ``t`` (scalar or ``(B,)``) shaped to broadcast against ``(B, K)`` arrays."""
    t = np.asarray(t, dtype=float)
    return t.reshape(t.shape + (1,) * (ndim - t.ndim)) if t.ndim else t


def _swirl(g: Geometry, zd: np.ndarray) -> np.ndarray:
    """``‖ż‖ v`` with ``v = −R(π/2) ∇Φ`` (the potential force turned by a right angle)."""
    if zd.shape[-1] != 2:
        raise ValueError("spiral and sinusoidal nominals need planar (d = 2) goal leaves")
    v = g.grad_phi[..., ::-1] * _TURN  # (∂₂Φ, −∂₁Φ)
    return np.sqrt(_dot(zd, zd))[..., None] * v


def potential(g: Geometry, zd, t):
    """``f = −∇Φ``."""
    return -g.grad_phi


def spiral(g: Geometry, zd, t):
    """``f = −∇Φ + ‖ż‖ v``."""
    return -g.grad_phi + _swirl(g, zd)


def sinusoidal(g: Geometry, zd, t):
    """``f = −∇Φ + sin(t/4) ‖ż‖ v`` (time dependent, t in seconds; ``SINUSOID_TIME = 4``)."""
    return -g.grad_phi + np.sin(sinusoid_phase(_time(t, 2)))[..., None] * _swirl(g, zd)


def gds(g: Geometry, zd, t):
    """The GDS force of the leaf's own geometry, ``f = −∇Φ − Bż − ξ``."""
    return -g.grad_phi - g.damping - g.xi


NOMINALS = {"potential": potential, "spiral": spiral, "sinusoidal": sinusoidal, "gds": gds}


def check_nominal(name) -> str:
    """``name`` if it names a nominal of ``NOMINALS``, else ``ValueError`` listing them."""
    if not isinstance(name, str) or name not in NOMINALS:
        raise ValueError(f"unknown nominal {name!r}; choose one of {sorted(NOMINALS)}")
    return name


def speed_gate(zd: np.ndarray, v_ref: float) -> np.ndarray:
    """Lipschitz gate ``γ(‖ż‖) = min(‖ż‖ / v_ref, 1)``, shape ``(B, K)``."""
    return np.minimum(np.sqrt(_dot(zd, zd)) / v_ref, 1.0)


def learnable(base: np.ndarray, g: Geometry, zd, action, scale: float, v_ref: float):
    """``f_d = f_base + γ(‖ż‖) · M · (scale · a)``; ``action`` of shape ``(B, K, d)``."""
    accel = (scale * speed_gate(zd, v_ref))[..., None] * action
    return base + (g.M @ accel[..., None])[..., 0]
