"""The testbed's acceptance checks, counted the way the testbed counts them.

Every step the testbed checks the poses it is about to move and the commands it was given
(docs/theory.md §3.4): a robot outside the arena, two colliders too close, a wheel speed
above the limit (before the testbed clips it).  Its error counters grow by one per step in
which some robot is outside, by one per pair of robots too close, and by one per step in
which some command exceeds a wheel limit; ``increments`` returns exactly these increments.
Poses are ``(..., N, 3)``, commands ``(..., N, 2)`` (``rmp_gym.robotarium.kinematics``).
"""

from __future__ import annotations

import numpy as np

from .kinematics import RobotariumParams, heading, uni_to_wheels

#: The counters, in the order of ``increments``; the env's ``info`` carries them prefixed
#: ``robotarium_`` and the stand-in testbed under the testbed's own names (``TESTBED_NAMES``).
CHECKS = ("outside_arena", "too_close", "actuator_limit")
TESTBED_NAMES = {
    "outside_arena": "robots_outside_boundaries",
    "too_close": "robots_too_close",
    "actuator_limit": "exceeded_actuator_limits",
}


def outside_arena(poses: np.ndarray, params: RobotariumParams) -> np.ndarray:
    """Which robots stand outside the arena, ``(..., N)`` bool."""
    x0, x1, y0, y1 = params.arena
    x, y = poses[..., 0], poses[..., 1]
    return (x < x0) | (x > x1) | (y < y0) | (y > y1)


def collider_distances(poses: np.ndarray, pairs: np.ndarray, params: RobotariumParams):
    """Distances of the colliders (centred ``collision_offset`` ahead of each pose) of each
    pair ``(P, 2)`` of robots: ``(..., P)`` (m)."""
    centres = poses[..., :2] + params.collision_offset * heading(poses[..., 2])
    delta = centres[..., pairs[:, 0], :] - centres[..., pairs[:, 1], :]
    return np.linalg.norm(delta, axis=-1)


def too_close(poses: np.ndarray, pairs: np.ndarray, params: RobotariumParams) -> np.ndarray:
    """Which pairs' colliders are within the collision diameter, ``(..., P)`` bool."""
    return collider_distances(poses, pairs, params) <= params.collision_diameter


def actuator_exceeded(vw: np.ndarray, params: RobotariumParams) -> np.ndarray:
    """Which robots' commands ask a wheel for more than its limit, ``(..., N)`` bool."""
    return (np.abs(uni_to_wheels(vw, params)) > params.max_wheel_speed).any(axis=-1)


def increments(poses, vw, pairs, params: RobotariumParams) -> dict[str, np.ndarray]:
    """The testbed's counter increments for one step of poses ``(..., N, 3)`` under commands
    ``(..., N, 2)``: ``{check: (...) int}`` for each of ``CHECKS``."""
    return {
        "outside_arena": outside_arena(poses, params).any(axis=-1).astype(np.int64),
        "too_close": too_close(poses, pairs, params).sum(axis=-1).astype(np.int64),
        "actuator_limit": actuator_exceeded(vw, params).any(axis=-1).astype(np.int64),
    }
