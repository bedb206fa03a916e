"""A small stand-in for the Robotarium's simulator class, to run testbed scripts here.

It implements the documented API (``Robotarium(number_of_robots=N, show_figure=...,
initial_conditions=poses, sim_in_real_time=..., skip_initialization=...)``, ``get_poses``,
``set_velocities``, ``step``, and both ends of a script: version 2's ``debug`` and version
1's ``call_at_scripts_end``), the testbed's dynamics (each wheel clipped to its limit,
forward Euler at 0.033 s, θ wrapped) and its acceptance checks, counted under the testbed's
own names (``errors``) before each step moves the robots.  Like the testbed it insists on
``get_poses`` once between steps.

Like version 2 it first drives the robots onto the initial poses (``startup``): from the
chargers (two rows of eleven along the arena's long edges, facing inwards, N of them drawn
at random), with its two-phase pose controller through its plain barrier certificate, until
every robot is within 5 cm and 0.2 rad of its pose; the checks do not count meanwhile.  So
the experiment starts a few centimetres and up to 0.2 rad away from the poses asked for,
differently from run to run (``seed``).  Version 2's step adds no noise to the poses (its
noise is in the simulated sensors, which this stand-in does not simulate).  It draws
nothing.  docs/testbed.md lists what else differs.  Numpy only.
"""

from __future__ import annotations

import numpy as np

from ..tasks.base import all_pairs
from .barrier import UniBarrierCertificate
from .checks import CHECKS, TESTBED_NAMES, increments
from .kinematics import RobotariumParams, heading, threshold_wheels, unicycle_step

#: The start-up drive's pose controller (version 2's two-phase controller): linear gain,
#: turn-rate scale (rad/s at 90° off), speed limit of the approach (m/s), the distance at
#: which the approach ends and its hysteresis (m), the heading tolerance of the turn (rad).
STARTUP_CONTROLLER = {
    "gain": 0.8,
    "turn": np.pi / 3,
    "speed": 0.15,
    "position_error": 0.05,
    "epsilon": 0.03,
    "rotation_error": 0.1,
}
#: The start-up ends once every robot is this close to its pose (m) and heading (rad).
STARTUP_TOLERANCE = (0.05, 0.2)
#: A robot that moved less than 0.1 m in 150 steps drives to a random point within 0.25 m.
DEADLOCK_STEPS, DEADLOCK_DISTANCE, DEADLOCK_REACH = 150, 0.1, 0.25
#: The start-up gives up (``RuntimeError``) after this many steps.
STARTUP_LIMIT = 20_000
STARTUP_SOLVER = "numpy"


def chargers(params: RobotariumParams) -> np.ndarray:
    """The 22 charger poses ``(22, 3)``: x on 11 points across the arena less a robot
    diameter, y at ± half its height less a robot diameter, facing inwards."""
    x0, x1, y0, y1 = params.arena
    w, h = x1 - x0 - params.robot_diameter, y1 - y0 - params.robot_diameter
    xs = np.linspace(-w / 2, w / 2, 11)
    rows = [(x, y, np.pi / 2 if y < 0 else -np.pi / 2) for x in xs for y in (-h / 2, h / 2)]
    return np.array(rows)


def wrap(angle):
    """Angles wrapped to (−π, π]."""
    return np.arctan2(np.sin(angle), np.cos(angle))


def pose_command(poses: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Version 2's two-phase pose controller as its start-up drive runs it, commands
    ``(N, 2)`` for poses and targets ``(N, 3)``: approach the target point (speed at most
    0.15 m/s) while farther than 2 cm, else turn on the spot to the target heading.  (The
    controller remembers each robot's phase, but the start-up also calls it robot by
    robot, which clears that memory: every step starts in the approach phase.)"""
    c = STARTUP_CONTROLLER
    vec = targets[:, :2] - poses[:, :2]
    dist = np.linalg.norm(vec, axis=1)
    err = wrap(targets[:, 2] - poses[:, 2])
    approach = dist > c["position_error"] - c["epsilon"]
    turn = ~approach & (np.abs(err) > c["rotation_error"])
    scale = np.where(dist > c["speed"], c["speed"] / np.maximum(dist, 1e-300), 1.0)
    vec = vec * scale[:, None]
    fwd = heading(poses[:, 2])
    along = np.einsum("ni,ni->n", fwd, vec)
    across = fwd[:, 0] * vec[:, 1] - fwd[:, 1] * vec[:, 0]
    vw = np.zeros((len(poses), 2))
    vw[approach, 0] = c["gain"] * along[approach]
    vw[approach, 1] = c["turn"] * np.arctan2(across, along)[approach] / (np.pi / 2)
    vw[turn, 1] = 2.0 * err[turn]
    return vw


class Robotarium:
    """N unicycle robots on the testbed (see the module docstring).

    number_of_robots: N; show_figure, sim_in_real_time: accepted and ignored (nothing is
    drawn, nothing waits); initial_conditions: poses ``(3, N)`` (default: a row along the
    x axis, 0.3 m apart, facing +x); skip_initialization: place the robots at once instead
    of the start-up drive (version 2's option); seed: the start-up's random draws (chargers,
    deadlock waypoints); params: the testbed's constants.
    """

    def __init__(
        self,
        number_of_robots: int = -1,
        show_figure: bool = False,
        initial_conditions: np.ndarray | None = None,
        sim_in_real_time: bool = False,
        skip_initialization: bool = False,
        seed=None,
        params: RobotariumParams | None = None,
    ):
        if not 1 <= number_of_robots <= (50 if skip_initialization else 22):
            raise ValueError(
                f"number_of_robots must be in 1 … 50 (22 with the start-up drive, one per "
                f"charger), got {number_of_robots!r}"
            )
        N = self.number_of_robots = int(number_of_robots)
        self.params = params or RobotariumParams()
        if initial_conditions is None or np.size(initial_conditions) == 0:
            x = 0.3 * (np.arange(N) - (N - 1) / 2)
            initial_conditions = np.stack([x, np.zeros(N), np.zeros(N)])
        target = np.array(initial_conditions, dtype=float)
        if target.shape != (3, N):
            raise ValueError(f"initial_conditions must have shape (3, {N}), got {target.shape}")
        self._velocities = np.zeros((2, N))
        self._pairs = all_pairs(N)
        self._checked_poses_already, self._called_step_already = False, True
        self.errors = {TESTBED_NAMES[c]: 0 for c in CHECKS}
        self.iterations = self.startup_steps = 0
        self.rng = np.random.default_rng(seed)
        if skip_initialization:
            self._poses = target.copy()
        else:
            self._poses = chargers(self.params)[self.rng.choice(22, N, replace=False)].T.copy()
            self.startup(target)

    def startup(self, target: np.ndarray) -> None:
        """Drive the robots onto the poses ``target (3, N)`` (no checks meanwhile)."""
        N, goal = self.number_of_robots, target.T
        barrier = UniBarrierCertificate(
            safety_radius=0.15,
            barrier_gain=100.0,
            projection_distance=0.05,
            arena=None,
            solver=STARTUP_SOLVER,
        )
        waypoint = np.full((N, 3), np.nan)
        since, anchor = np.zeros(N, dtype=int), self._poses.T[:, :2].copy()
        position_tol, heading_tol = STARTUP_TOLERANCE
        for step in range(STARTUP_LIMIT):
            poses = self._poses.T
            arrived = (np.linalg.norm(poses[:, :2] - goal[:, :2], axis=1) <= position_tol) & (
                np.abs(wrap(poses[:, 2] - goal[:, 2])) <= heading_tol
            )
            if arrived.all():
                return
            vw = pose_command(poses, goal)
            moved = np.linalg.norm(poses[:, :2] - anchor, axis=1)
            detour = ~np.isnan(waypoint[:, 0]) & ~arrived
            done = detour & (moved > DEADLOCK_DISTANCE)
            late = step - since > DEADLOCK_STEPS
            stuck = ~arrived & ((detour & ~done) | (moved < DEADLOCK_DISTANCE)) & late
            for i in np.flatnonzero(stuck):  # a new random waypoint within reach
                reach = self.rng.uniform(-DEADLOCK_REACH, DEADLOCK_REACH, 2)
                waypoint[i] = [*(poses[i, :2] + reach), self.rng.uniform(-np.pi, np.pi)]
            waypoint[done] = np.nan
            # progress, or a small command (nearly there): not a deadlock
            calm = ~detour & ((moved > DEADLOCK_DISTANCE) | (np.linalg.norm(vw, axis=1) <= 0.1))
            since[stuck | calm] = step
            anchor[calm] = poses[calm, :2]
            on_detour = ~np.isnan(waypoint[:, 0])
            vw[on_detour] = pose_command(poses[on_detour], waypoint[on_detour])
            self._move(barrier.filter_team(poses, vw)[0])
            self.startup_steps += 1
        raise RuntimeError(f"the start-up drive did not reach the poses in {STARTUP_LIMIT} steps")

    def _move(self, vw: np.ndarray) -> None:
        """Clip the wheels of commands ``(N, 2)`` and move every robot one period."""
        executed = threshold_wheels(vw, self.params)
        self._poses = unicycle_step(self._poses.T, executed, self.params.dt).T.copy()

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
        counts = increments(self._poses.T, self._velocities.T, self._pairs, self.params)
        for check in CHECKS:
            self.errors[TESTBED_NAMES[check]] += int(counts[check])
        self._move(self._velocities.T)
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
