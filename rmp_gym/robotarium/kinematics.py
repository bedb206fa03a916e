"""The Robotarium's robots: constants, the look-ahead map, wheel limits and forward Euler.

Every function takes numpy arrays with the robots on the leading axes and the components on
the last one: poses ``(..., 3)`` as ``(x, y, θ)`` (m, m, rad), points and point velocities
``(..., 2)`` (m, m/s), unicycle commands ``(..., 2)`` as ``(v, ω)`` (m/s, rad/s), wheel speeds
``(..., 2)`` as ``(left, right)`` (rad/s).  The Robotarium's own API uses ``(3, N)`` and
``(2, N)`` arrays: transpose at that boundary (``rmp_gym.robotarium.controller``,
``rmp_gym.robotarium.testbed``).  docs/theory.md §3.4 lists the constants and the maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Commands are scaled to this fraction of the wheel limit, so that the testbed's own check
#: (wheel speed above the limit, recomputed from ``(v, ω)`` in floating point) never trips
#: on round-off.
WHEEL_MARGIN = 1.0 - 1e-9


@dataclass(frozen=True)
class RobotariumParams:
    """The testbed's constants (SI units).

    dt: control period (s); max_speed: linear speed limit (m/s), applied to the look-ahead
    point's velocity; wheel_radius, base_length: wheel radius and track (m); robot_diameter
    (m); collision_diameter: closest allowed distance of two colliders (m), each centred
    ``collision_offset`` (m) ahead of its pose; arena: ``(x_min, x_max, y_min, y_max)`` (m);
    look_ahead: the projection distance d of the look-ahead point (m).
    """

    dt: float = 0.033
    max_speed: float = 0.2
    wheel_radius: float = 0.016
    base_length: float = 0.11
    robot_diameter: float = 0.11
    collision_diameter: float = 0.135
    collision_offset: float = 0.025
    arena: tuple = (-1.6, 1.6, -1.0, 1.0)
    look_ahead: float = 0.05

    @property
    def max_wheel_speed(self) -> float:
        """Wheel speed limit (rad/s): ``max_speed / wheel_radius`` = 12.5."""
        return self.max_speed / self.wheel_radius

    @property
    def max_turn_rate(self) -> float:
        """Turn rate at standstill with both wheels at the limit (rad/s): about 3.64."""
        return 2.0 * self.wheel_radius / self.base_length * self.max_wheel_speed


def heading(theta: np.ndarray) -> np.ndarray:
    """Unit heading vectors ``(cos θ, sin θ)``, ``(..., 2)`` for angles ``(...)``."""
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


def look_ahead_point(poses: np.ndarray, d: float) -> np.ndarray:
    """The point ``p = (x, y) + d (cos θ, sin θ)`` of poses ``(..., 3)``: ``(..., 2)`` (m)."""
    return poses[..., :2] + d * heading(poses[..., 2])


def pose_from_point(points: np.ndarray, theta: np.ndarray, d: float) -> np.ndarray:
    """Poses ``(..., 3)`` whose look-ahead point is ``points (..., 2)`` at headings ``(...)``."""
    theta = np.asarray(theta, dtype=float)
    xy = points - d * heading(theta)
    return np.concatenate([xy, theta[..., None]], axis=-1)


def si_to_uni(pdot: np.ndarray, theta: np.ndarray, d: float) -> np.ndarray:
    """The unicycle command ``(v, ω)`` that moves the look-ahead point at ``pdot (..., 2)``:
    ``v = cos θ ṗ_x + sin θ ṗ_y``, ``ω = (−sin θ ṗ_x + cos θ ṗ_y) / d``."""
    c, s = np.cos(theta), np.sin(theta)
    v = c * pdot[..., 0] + s * pdot[..., 1]
    w = (-s * pdot[..., 0] + c * pdot[..., 1]) / d
    return np.stack([v, w], axis=-1)


def uni_to_si(vw: np.ndarray, theta: np.ndarray, d: float) -> np.ndarray:
    """The look-ahead point's velocity under ``(v, ω)`` ``(..., 2)``:
    ``ṗ = v (cos θ, sin θ) + d ω (−sin θ, cos θ)`` (the inverse of ``si_to_uni``)."""
    c, s = np.cos(theta), np.sin(theta)
    v, dw = vw[..., 0], d * vw[..., 1]
    return np.stack([c * v - s * dw, s * v + c * dw], axis=-1)


def uni_to_wheels(vw: np.ndarray, params: RobotariumParams) -> np.ndarray:
    """Wheel speeds ``(left, right) = ((2v − ℓω)/(2r), (2v + ℓω)/(2r))`` (rad/s)."""
    r, ell = params.wheel_radius, params.base_length
    v, w = vw[..., 0], vw[..., 1]
    return np.stack([(2 * v - ell * w) / (2 * r), (2 * v + ell * w) / (2 * r)], axis=-1)


def wheels_to_uni(wheels: np.ndarray, params: RobotariumParams) -> np.ndarray:
    """``(v, ω) = (r (ω_L + ω_R)/2, r (ω_R − ω_L)/ℓ)`` (the inverse of ``uni_to_wheels``)."""
    r, ell = params.wheel_radius, params.base_length
    left, right = wheels[..., 0], wheels[..., 1]
    return np.stack([r * (left + right) / 2, r * (right - left) / ell], axis=-1)


def cap_speed(pdot: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities ``(..., 2)`` scaled down to at most ``limit`` in magnitude, and where the
    cap bound ``(...)`` bool."""
    speed = np.linalg.norm(pdot, axis=-1)
    bound = speed > limit
    scale = np.where(bound, limit / np.where(bound, speed, 1.0), 1.0)
    return pdot * scale[..., None], bound


def wheel_safe(vw: np.ndarray, params: RobotariumParams) -> tuple[np.ndarray, np.ndarray]:
    """Commands ``(..., 2)`` scaled down (both components by one factor, so the look-ahead
    point keeps its direction) until both wheels are within ``WHEEL_MARGIN`` of the limit,
    and where the limit bound ``(...)`` bool."""
    top = np.abs(uni_to_wheels(vw, params)).max(axis=-1)
    limit = WHEEL_MARGIN * params.max_wheel_speed
    bound = top > limit
    scale = np.where(bound, limit / np.where(bound, top, 1.0), 1.0)
    return vw * scale[..., None], bound


def threshold_wheels(vw: np.ndarray, params: RobotariumParams) -> np.ndarray:
    """What the testbed executes for ``(v, ω)``: each wheel clipped to its limit on its own."""
    limit = params.max_wheel_speed
    return wheels_to_uni(np.clip(uni_to_wheels(vw, params), -limit, limit), params)


def unicycle_step(poses: np.ndarray, vw: np.ndarray, dt: float) -> np.ndarray:
    """Forward Euler of the unicycle over ``dt`` (s), as the testbed steps it, with θ wrapped
    to (−π, π]: ``(..., 3)``."""
    theta = poses[..., 2]
    x = poses[..., 0] + dt * vw[..., 0] * np.cos(theta)
    y = poses[..., 1] + dt * vw[..., 0] * np.sin(theta)
    th = theta + dt * vw[..., 1]
    return np.stack([x, y, np.arctan2(np.sin(th), np.cos(th))], axis=-1)
