"""A small stand-in for the Robotarium's simulator class, to run testbed scripts here.

It implements the documented API (``Robotarium(number_of_robots=N, show_figure=...,
initial_conditions=poses)``, ``get_poses``, ``set_velocities``, ``step``, ``debug`` and
``call_at_scripts_end``), the testbed's dynamics (each wheel clipped to its limit, forward
Euler at 0.033 s, θ wrapped) and its acceptance checks, counted under the testbed's own names
(``errors``) before each step moves the robots.  Like the testbed it insists on
``get_poses`` once between steps.  It draws nothing, simulates no sensors and places the
robots at their initial poses at once (the real one drives them there first).  Numpy only.
"""

from __future__ import annotations

import numpy as np

from ..tasks.base import all_pairs
from .checks import CHECKS, TESTBED_NAMES, increments
from .kinematics import RobotariumParams, threshold_wheels, unicycle_step


class Robotarium:
    """N unicycle robots on the testbed (see the module docstring).

    number_of_robots: N; show_figure, sim_in_real_time: accepted and ignored (nothing is
    drawn, nothing waits); initial_conditions: poses ``(3, N)`` (default: a row along the
    x axis, 0.3 m apart, facing +x); params: the testbed's constants.
    """

    def __init__(
        self,
        number_of_robots: int = -1,
        show_figure: bool = False,
        initial_conditions: np.ndarray | None = None,
        sim_in_real_time: bool = False,
        params: RobotariumParams | None = None,
    ):
        if not 1 <= number_of_robots <= 50:
            raise ValueError(f"number_of_robots must be in 1 … 50, got {number_of_robots!r}")
        N = self.number_of_robots = int(number_of_robots)
        self.params = params or RobotariumParams()
        if initial_conditions is None or np.size(initial_conditions) == 0:
            x = 0.3 * (np.arange(N) - (N - 1) / 2)
            initial_conditions = np.stack([x, np.zeros(N), np.zeros(N)])
        poses = np.array(initial_conditions, dtype=float)
        if poses.shape != (3, N):
            raise ValueError(f"initial_conditions must have shape (3, {N}), got {poses.shape}")
        self._poses, self._velocities = poses, np.zeros((2, N))
        self._pairs = all_pairs(N)
        self._checked_poses_already, self._called_step_already = False, True
        self.errors = {TESTBED_NAMES[c]: 0 for c in CHECKS}
        self.iterations = 0

    def get_poses(self) -> np.ndarray:
        """The robots' poses ``(3, N)``: x, y (m), θ (rad); once per step."""
        if self._checked_poses_already:
            raise RuntimeError("get_poses() may be called only once per step()")
        self._checked_poses_already, self._called_step_already = True, False
        return self._poses.copy()

    def set_velocities(self, ids, velocities: np.ndarray) -> None:
        """Commands ``(2, len(ids))`` ``(v, ω)`` (m/s, rad/s) for robots ``ids``."""
        self._velocities[:, ids] = velocities

    def step(self) -> None:
        """Count the acceptance checks, clip the wheels, move every robot one period."""
        if self._called_step_already:
            raise RuntimeError("call get_poses() before step()")
        self._called_step_already, self._checked_poses_already = True, False
        p = self.params
        counts = increments(self._poses.T, self._velocities.T, self._pairs, p)
        for check in CHECKS:
            self.errors[TESTBED_NAMES[check]] += int(counts[check])
        executed = threshold_wheels(self._velocities.T, p)
        self._poses = unicycle_step(self._poses.T, executed, p.dt).T.copy()
        self.iterations += 1

    def debug(self) -> dict:
        """Print and return the error counts; a script that has any would be rejected."""
        bad = {k: v for k, v in self.errors.items() if v}
        if bad:
            print(f"the testbed would reject this script: {bad} in {self.iterations} steps")
        else:
            print(f"no errors in {self.iterations} steps: the script would run on the Robotarium")
        return dict(self.errors)

    call_at_scripts_end = debug
