"""The Robotarium profile of a task: unicycles driven through their look-ahead points.

The tree's configuration is the robots' look-ahead points ``p = (x, y) + d (cos θ, sin θ)``
and its velocity a *virtual* double integrator's, kept in software.  One control period:

1. the task's simulator integrates the tree's acceleration from ``(p, ṗ)`` over the period
   (RK4 with step control, the action held): the velocity it reaches is the command, the
   authors' ``v ← v + a dt`` (docs/theory.md §3.3);
2. outside the tree, the command is capped at the testbed's speed, mapped to ``(v, ω)``,
   optionally filtered (the testbed's barrier certificate, ``rmp_gym.robotarium.barrier``)
   and scaled down until both wheels are within their limit (``velocity_command``);
3. the testbed clips each wheel to its limit (a no-op for these commands, up to round-off)
   and moves the poses by forward Euler; the new look-ahead points and the point velocity
   of the command are the tree's next state.

V is the tree's Lyapunov function of the virtual double integrator.  The virtual step of 1
keeps it (``robotarium_virtual_lyapunov``); the caps, the filter and the Euler step of the
unicycle are outside the tree, so V at the executed state can rise, and each step reports
whether it did (``robotarium_lyapunov_rise``), how many robots' caps bound and the testbed's
acceptance counts (``rmp_gym.robotarium.checks``).  Numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..sim import StepResult, lyapunov_rose
from ..tasks.base import all_pairs
from .checks import CHECKS, increments
from .kinematics import (
    RobotariumParams,
    cap_speed,
    look_ahead_point,
    pose_from_point,
    si_to_uni,
    threshold_wheels,
    uni_to_si,
    unicycle_step,
    wheel_safe,
)

#: The profile's ``info`` keys (after the env's own ``INFO_KEYS``), in order.
ROBOTARIUM_INFO_KEYS = (
    "robotarium_pose",
    "robotarium_command",
    "robotarium_virtual_lyapunov",
    "robotarium_lyapunov_rise",
    "robotarium_speed_capped",
    "robotarium_wheel_capped",
    *(f"robotarium_{c}" for c in CHECKS),
)
#: Fractions of a control period at which the executed motion's clearance is sampled.
_PATH_S = (0.25, 0.5, 0.75, 1.0)
#: Every pose keeps this distance from the arena's edges (m) while its look-ahead point is
#: inside the profile's walls (``arena_walls``).
POSE_MARGIN = 0.05


def arena_walls(params: RobotariumParams | None = None) -> tuple:
    """The box ``(x_min, x_max, y_min, y_max)`` (m) of the profile's wall leaves: the arena
    shrunk by the look-ahead distance d and ``POSE_MARGIN``.  A pose is d behind its
    look-ahead point, so a point inside the box puts the pose ``POSE_MARGIN`` inside the
    arena."""
    params = params or RobotariumParams()
    x0, x1, y0, y1 = params.arena
    m = params.look_ahead + POSE_MARGIN
    return (x0 + m, x1 - m, y0 + m, y1 - m)


def with_arena(task_params, params: RobotariumParams | None = None):
    """A task's parameters with the arena's walls (``arena_walls``) unless they already
    have walls of their own."""
    if task_params.walls is not None:
        return task_params
    return replace(task_params, walls=arena_walls(params))


@dataclass
class Command:
    """Wheel-safe commands for a batch of teams.

    vw (B, N, 2): the unicycle commands ``(v, ω)`` sent; pdot (B, N, 2): the look-ahead
    points' velocity they produce (m/s); speed_capped, wheel_capped (B, N): where the speed
    cap and the wheel limit bound.
    """

    vw: np.ndarray
    pdot: np.ndarray
    speed_capped: np.ndarray
    wheel_capped: np.ndarray


def velocity_command(poses, pdot, params: RobotariumParams, command_filter=None) -> Command:
    """The commands for desired point velocities ``pdot (B, N, 2)`` at poses ``(B, N, 3)``:
    speed cap, ``(v, ω)``, ``command_filter(poses, vw) -> vw`` (if any), wheel limits."""
    theta, d = poses[..., 2], params.look_ahead
    capped, speed_capped = cap_speed(pdot, params.max_speed)
    vw = si_to_uni(capped, theta, d)
    if command_filter is not None:
        vw = command_filter(poses, vw)
    vw, wheel_capped = wheel_safe(vw, params)
    return Command(vw, uni_to_si(vw, theta, d), speed_capped, wheel_capped)


class RobotariumDynamics:
    """The Robotarium profile of a task's B instances: their poses and one period's motion.

    task: a ``rmp_gym.tasks`` task over planar robots (metres) whose control period is the
    testbed's; params: the testbed's constants (``RobotariumParams``).  ``command_filter``
    (``None``, or a callable ``(poses, vw) -> vw``) filters every command before the wheel
    limits (the barrier-certificate baseline).
    """

    def __init__(self, task, params: RobotariumParams | None = None):
        self.params = params or RobotariumParams()
        dt = task.params.control.dt
        if dt != self.params.dt:
            raise ValueError(
                f"the Robotarium steps every {self.params.dt} s; the task's period is {dt} s"
            )
        self.task, self.num_robots = task, task.num_robots
        self.pairs = all_pairs(self.num_robots)
        self.poses = np.zeros((task.batch, self.num_robots, 3))
        self.command_filter = None

    def sample_heading(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Uniform random headings ``(n, N)`` in [−π, π) (rad)."""
        return rng.uniform(-np.pi, np.pi, (n, self.num_robots))

    def reset(self, index, q: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Place instances ``index`` with look-ahead points ``q (n, 2N)`` at headings
        ``(n, N)``; returns the look-ahead points of the placed poses ``(n, 2N)`` (``q`` up
        to round-off: what a controller reading the poses computes)."""
        points = q.reshape(len(q), self.num_robots, 2)
        poses = pose_from_point(points, theta, self.params.look_ahead)
        self.poses[index] = poses
        return self.points(poses)

    def points(self, poses: np.ndarray) -> np.ndarray:
        """The tree's configuration ``(B, 2N)``: the look-ahead points of poses ``(B, N, 3)``."""
        return look_ahead_point(poses, self.params.look_ahead).reshape(len(poses), -1)

    def reset_info(self, index, V: np.ndarray) -> dict:
        """The profile's ``info`` at the start of instances ``index`` (nothing commanded)."""
        n, N = len(index), self.num_robots
        zero = np.zeros(n, dtype=np.int64)
        info = {
            "robotarium_pose": self.poses[index].copy(),
            "robotarium_command": np.zeros((n, N, 2)),
            "robotarium_virtual_lyapunov": np.array(V, dtype=float),
            "robotarium_lyapunov_rise": np.zeros(n, dtype=bool),
            "robotarium_speed_capped": zero.copy(),
            "robotarium_wheel_capped": zero.copy(),
        }
        info.update({f"robotarium_{c}": zero.copy() for c in CHECKS})
        return info

    def execute(self, virtual: StepResult) -> tuple[StepResult, dict]:
        """The motion the testbed executes for the virtual step ``virtual`` (from the current
        poses): the step result at the executed state and the profile's ``info``.  Nothing
        changes until ``commit``."""
        p, poses = self.params, self.poses
        B, N = poses.shape[:2]
        cmd = velocity_command(poses, virtual.qd.reshape(B, N, 2), p, self.command_filter)
        counts = increments(poses, cmd.vw, self.pairs, p)
        moved = threshold_wheels(cmd.vw, p)  # what the testbed executes (a no-op up to round-off)
        path = np.stack([unicycle_step(poses, moved, s * p.dt) for s in _PATH_S])
        new = path[-1]
        q, qd = self.points(new), cmd.pdot.reshape(B, -1)
        clear = self.task.clearance(self.points(path.reshape(-1, N, 3))).reshape(len(_PATH_S), B)
        clear = np.minimum(clear.min(axis=0), self.task.clearance(self.points(poses)))
        V = self.task.tree.lyapunov(q, qd)
        executed = replace(virtual, q=q, qd=qd, lyapunov_after=V, min_clearance=clear)
        info = {
            "robotarium_pose": new,
            "robotarium_command": cmd.vw,
            "robotarium_virtual_lyapunov": np.array(virtual.lyapunov_after, dtype=float),
            "robotarium_lyapunov_rise": lyapunov_rose(virtual.lyapunov_before, V),
            "robotarium_speed_capped": cmd.speed_capped.sum(axis=1),
            "robotarium_wheel_capped": cmd.wheel_capped.sum(axis=1),
        }
        info.update({f"robotarium_{c}": counts[c] for c in CHECKS})
        return executed, info

    def commit(self, info: dict):
        """Move the poses to those of a step's ``info`` (after the env accepted the step)."""
        self.poses = np.array(info["robotarium_pose"], dtype=float)
