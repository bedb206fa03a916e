"""A controller to take to the Robotarium: poses ``(3, N)`` in, wheel-safe commands out.

``RobotariumController`` runs, with numpy alone, exactly what an env made with
``dynamics="robotarium"`` runs in one step (``rmp_gym.robotarium.dynamics``): the task's
RMP-tree on the look-ahead points and the software velocity, the virtual step, the speed
cap, the unicycle map and the wheel limits.  The testbed does the rest (it moves the
robots).  The policy, if any, is a ``MlpPolicy`` (``rmp_gym.robotarium.policy``) and sees
the env's observation; without one the action is zero (the nominal itself: RMPflow-CLF's
``"spiral"``, RMPflow-GDS's ``"gds"``, ...).

    controller = RobotariumController.from_config(
        "rmp_gym/FormationPreservation-v0", {"nominal": "spiral"}
    )
    for k in range(iterations):          # a Robotarium script
        x = r.get_poses()
        r.set_velocities(np.arange(N), controller(x))
        r.step()
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..observations import formation_observation, multi_robot_observation
from ..rmp import check_nominal
from ..tasks import FormationParams, FormationPreservation, MultiRobotGoalReaching
from ..tasks.multi_robot import robotarium_params
from .dynamics import arena_walls, velocity_command, with_arena
from .kinematics import RobotariumParams, heading, look_ahead_point, pose_from_point
from .policy import MlpPolicy

FORMATION_ID = "rmp_gym/FormationPreservation-v0"
MULTI_ROBOT_ID = "rmp_gym/MultiRobotGoalReaching-v0"
#: The formation's start keeps every look-ahead point this far inside the walls (m): more
#: than the testbed's start-up drive may leave a point off its place (5 cm and 0.2 rad).
START_MARGIN = 0.1
#: Environment keyword arguments that do not change the controller.
IGNORED_KWARGS = ("reward", "render_mode", "max_episode_steps", "dynamics")


def build_task(env_id: str, env_kwargs: dict | None = None):
    """The task (batch one) and its observation function ``(q, qd, t) -> obs`` that an env
    ``env_id`` made with ``env_kwargs`` and ``dynamics="robotarium"`` would run."""
    kw = {k: v for k, v in dict(env_kwargs or {}).items() if k not in IGNORED_KWARGS}
    nominal = kw.pop("nominal", "potential")
    check_nominal(nominal)
    projection = bool(kw.pop("projection", True))
    action_scale, dt, goal = kw.pop("action_scale", None), kw.pop("dt", None), kw.pop("goal", None)
    params = kw.pop("params", None)
    if env_id == FORMATION_ID:
        params = params or FormationParams()
        task_class = FormationPreservation
    elif env_id == MULTI_ROBOT_ID:
        num_robots = kw.pop("num_robots", None)
        params = params or robotarium_params(num_robots or 10)
        if num_robots is not None:
            params = replace(params, num_robots=int(num_robots))
        task_class = MultiRobotGoalReaching
        neighbors = kw.pop("num_neighbors", None)
        k = min(4, params.num_robots - 1) if neighbors is None else int(neighbors)
    else:
        raise ValueError(
            f"no Robotarium profile for {env_id!r}; use {FORMATION_ID} or {MULTI_ROBOT_ID}"
        )
    params = with_arena(params)
    if kw:
        raise ValueError(f"unknown environment keyword arguments {sorted(kw)}")
    control = params.control
    if action_scale is not None:
        control = replace(control, action_scale=float(action_scale))
    if dt is not None:
        control = replace(control, dt=float(dt))
    task = task_class(
        1, params=replace(params, control=control), nominal=nominal, projection=projection
    )
    if goal is not None:
        task.set_goals(np.asarray(goal, dtype=float).reshape(task.num_goals, 2))
    if env_id == FORMATION_ID:

        def observe(q, qd, t):
            return formation_observation(task, q, qd, t, task.goal)
    else:

        def observe(q, qd, t):
            return multi_robot_observation(task, q, qd, t, task.goal, k)

    return task, observe


def formation_start(task, params: RobotariumParams | None = None) -> tuple[np.ndarray, int]:
    """Start poses ``(N, 3)`` of the formation on the testbed, and the pentagon's turn
    (whole degrees) from the task's reference start: the leader at the second goal, every
    robot facing the first goal, the pentagon turned about the leader by the smallest angle
    that keeps every look-ahead point ``START_MARGIN`` inside the walls (``arena_walls``;
    the reference start's far vertex is outside the arena)."""
    params = params or RobotariumParams()
    p, N = task.params, task.num_robots
    leader = np.asarray(p.goals[1], dtype=float)
    toward = np.asarray(p.goals[0], dtype=float) - leader
    facing = np.full(N, np.arctan2(toward[1], toward[0]))
    x0, x1, y0, y1 = arena_walls(params)
    low = np.array([x0, y0]) + START_MARGIN
    high = np.array([x1, y1]) - START_MARGIN
    for turn in sorted(range(-180, 180), key=abs):
        h = facing[0] + np.radians(turn)
        points = task.polygon(leader - p.circumradius * heading(h), h)
        if np.all((points >= low) & (points <= high)):
            return pose_from_point(points, facing, params.look_ahead), turn
    raise ValueError("the formation does not fit inside the arena")


class RobotariumController:
    """Wheel-safe unicycle commands for one team from its poses.

    task: a task of batch one (``build_task``); observe: its observation function;
    policy: a ``MlpPolicy`` (``None``: zero action); params: the testbed's constants;
    command_filter: e.g. a ``UniBarrierCertificate`` (``None``: none).  Its state is the
    software velocity of the look-ahead points and the time; ``reset`` clears both.
    """

    def __init__(
        self, task, observe, policy: MlpPolicy | None = None, params=None, command_filter=None
    ):
        if task.batch != 1:
            raise ValueError("a controller drives one team: build its task with batch 1")
        self.task, self.observe, self.policy = task, observe, policy
        self.params = params or RobotariumParams()
        if task.params.control.dt != self.params.dt:
            raise ValueError(
                f"the Robotarium steps every {self.params.dt} s, not {task.params.control.dt} s"
            )
        self.command_filter = command_filter
        self.reset()

    @classmethod
    def from_config(cls, env_id: str, env_kwargs: dict | None = None, policy=None, **options):
        """The controller of an env configuration (id and keyword arguments, as in an
        agent's ``agent.json``), optionally with a policy."""
        return cls(*build_task(env_id, env_kwargs), policy=policy, **options)

    @classmethod
    def load(cls, path, **options):
        """The controller of a policy exported by ``agents.export`` (its env configuration
        comes with it)."""
        policy = MlpPolicy.load(path)
        return cls.from_config(policy.env_id, policy.env_kwargs, policy=policy, **options)

    @property
    def num_robots(self) -> int:
        return self.task.num_robots

    def reset(self):
        """Forget the software velocity (the robots are at rest) and restart the clock."""
        self.pdot = np.zeros((1, self.num_robots, 2))
        self.t = np.zeros(1)
        self.last = None

    def points(self, x: np.ndarray) -> np.ndarray:
        """The tree's configuration ``(1, 2N)`` for Robotarium poses ``(3, N)``."""
        return look_ahead_point(np.asarray(x, float).T, self.params.look_ahead).reshape(1, -1)

    def start_poses(self, points: np.ndarray, theta) -> np.ndarray:
        """Robotarium poses ``(3, N)`` whose look-ahead points are ``points (N, 2)`` at
        headings ``theta`` (rad, scalar or ``(N,)``)."""
        theta = np.broadcast_to(np.asarray(theta, dtype=float), (self.num_robots,))
        return pose_from_point(np.asarray(points, float), theta, self.params.look_ahead).T

    def set_goals(self, goals):
        """Set the goal blocks ``(G, 2)`` (the leader's ``(1, 2)`` in the formation)."""
        self.task.set_goals(np.asarray(goals, dtype=float).reshape(self.task.num_goals, 2))

    def arrived(self, x: np.ndarray) -> bool:
        """The task's success criterion at poses ``(3, N)`` and the software velocity."""
        return bool(self.task.success(self.points(x), self.pdot.reshape(1, -1))[0])

    def action(self, q: np.ndarray) -> np.ndarray:
        """The policy's action ``(1, G, 2)`` at configuration ``q`` (zero without a policy)."""
        G = self.task.num_goals
        if self.policy is None:
            return np.zeros((1, G, 2))
        obs = self.observe(q, self.pdot.reshape(1, -1), self.t)
        return np.clip(np.asarray(self.policy(obs), dtype=float), -1.0, 1.0).reshape(1, G, 2)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Wheel-safe unicycle commands ``(2, N)`` ``(v, ω)`` for Robotarium poses ``(3, N)``."""
        x = np.asarray(x, dtype=float)
        if x.shape != (3, self.num_robots):
            raise ValueError(f"poses must have shape (3, {self.num_robots}), got {x.shape}")
        q, qd = self.points(x), self.pdot.reshape(1, -1)
        virtual = self.task.step(q, qd, self.t, self.action(q))
        cmd = velocity_command(
            x.T[None], virtual.qd.reshape(1, -1, 2), self.params, self.command_filter
        )
        self.pdot, self.t = cmd.pdot, virtual.t
        self.last = {
            "lyapunov": float(virtual.lyapunov_before[0]),
            "virtual_lyapunov": float(virtual.lyapunov_after[0]),
            "speed_capped": int(cmd.speed_capped.sum()),
            "wheel_capped": int(cmd.wheel_capped.sum()),
        }
        return cmd.vw[0].T.copy()
