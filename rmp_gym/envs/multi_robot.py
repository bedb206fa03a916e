"""``rmp_gym/MultiRobotGoalReaching-v0``: N robots swap to the antipodes of their starts."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..observations import multi_robot_observation
from ..tasks import MultiRobotGoalReaching, MultiRobotParams
from ..tasks.multi_robot import PRESETS, robotarium_params
from .base import RMPEnv, RMPVectorEnv
from .core import TaskCore
from .reward import RewardParams
from .scene import Scene

#: The reward weights of each preset of ``rmp_gym.tasks.multi_robot.PRESETS``: a crowd episode
#: is long and may fail, so time costs more and success pays more than by default.
PRESET_REWARDS = {"crowd": RewardParams(time_cost=0.02, success_bonus=10.0)}


class MultiRobotCore(TaskCore):
    """Observation and scene of the multi-robot task (per-robot blocks, k nearest others)."""

    threaded_env_layer = True
    task_class = MultiRobotGoalReaching
    params_class = MultiRobotParams
    robotarium_profile = True

    def __init__(
        self,
        batch,
        *,
        num_robots: int | None = None,
        num_neighbors: int | None = None,
        preset: str | None = None,
        params=None,
        dynamics: str = "double_integrator",
        **kwargs,
    ):
        if params is not None and not isinstance(params, MultiRobotParams):
            raise ValueError(f"params must be a MultiRobotParams, got {params!r}")
        if preset is not None and preset not in PRESETS:
            raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(PRESETS)}")
        if preset is not None and dynamics == "robotarium":
            raise ValueError(f"the {preset!r} preset has no Robotarium profile")
        self.preset = preset
        if preset is not None:
            default = PRESETS[preset]
        elif dynamics == "robotarium":  # the Robotarium profile's team is in metres
            default = robotarium_params()
        else:
            default = MultiRobotParams()
        if num_robots is not None:
            if (
                isinstance(num_robots, bool)
                or not isinstance(num_robots, int | np.integer)
                or num_robots < 2
            ):
                raise ValueError(f"num_robots must be an integer ≥ 2, got {num_robots!r}")
            params = replace(params or default, num_robots=int(num_robots))
        params = params or default
        n = params.num_robots
        if num_neighbors is None:
            num_neighbors = min(4, n - 1)
        if (
            isinstance(num_neighbors, bool)
            or not isinstance(num_neighbors, int | np.integer)
            or not 0 <= num_neighbors <= n - 1
        ):
            raise ValueError(
                f"num_neighbors must be an integer in [0, {n - 1}], got {num_neighbors!r}"
            )
        self.num_neighbors = int(num_neighbors)
        if dynamics == "robotarium":  # near misses: a tenth of the metre-scale safety distance
            self.cost_margin = 0.1 * params.safety_distance
        super().__init__(batch, params=params, dynamics=dynamics, **kwargs)

    def default_reward(self):
        if self.preset is None:
            return super().default_reward()
        return PRESET_REWARDS[self.preset]

    @property
    def per_robot(self) -> int:
        return 6 + 4 * self.num_neighbors

    def observation_bounds(self):
        size = self.num_robots * self.per_robot
        low = np.concatenate([np.full(size, -np.inf), [-1.0, -1.0]])
        return low, -low

    def observe(self, index=None):
        index = slice(None) if index is None else index
        task = self.task
        return multi_robot_observation(
            task, self.q[index], self.qd[index], self.t[index], task.goal[index], self.num_neighbors
        )

    def goal_for_start(self, start, sampled_goal):
        # The task's convention: every robot's goal is the antipode of its start.
        return -start.reshape(sampled_goal.shape)

    def scene(self, i):
        p = self.params
        a = p.ring_radius + 2.0
        name = "MultiRobotGoalReaching" if self.preset is None else f"MultiRobot {self.preset}"
        radii = p.obstacle_distances - 0.5 * p.safety_distance
        return Scene(
            limits=((-a, a), (-a, a)),
            robot_radius=0.5 * p.safety_distance,
            goal_robots=self.task.goal_robots,
            obstacles=tuple(
                ((float(c[0]), float(c[1])), float(r)) for c, r in zip(p.obstacle_centers, radii)
            ),
            title=f"{name} (N = {self.num_robots})",
        )


class MultiRobotGoalReachingEnv(RMPEnv):
    """N robots that each move to the antipode of their start without colliding.

    ## Description

    N planar double-integrator robots start near a ring (radius ``max(10, 0.3 N)``) and must
    each reach the antipode of their start, the RMPflow multi-robot experiment: one goal
    attractor per robot and collision avoidance between all pairs (safety distance 1,
    centre to centre). The policy's action shapes every robot's goal-leaf *nominal
    controller*, which RMPflow-CLF projects onto its CLF half-space. Whatever the policy does,
    the root Lyapunov function ``V`` never increases and no two robots touch; ``info``
    reports this certificate at every step.

    ## Certificate in ``info``

    ``lyapunov`` is V after the step; ``lyapunov_rate`` and ``lyapunov_rate_bound`` are the
    analytic V̇ and its certified bound at the step's start under the applied action;
    ``lyapunov_bound_integral`` is ``∫ lyapunov_rate_bound dt`` over the step's RK4 stages
    (≤ 0; 0.0 at reset). The check that can fail is ``info["lyapunov"] − V_before ≤
    info["lyapunov_bound_integral"] + ε`` (V falls at least as fast as certified, not only
    does not rise; ``rmp_gym.sim.rate_excess`` computes it with ε from RK4's error). Under
    ``dynamics="robotarium"`` the integral is the virtual step's: check it against
    ``info["robotarium_virtual_lyapunov"]`` (the executed state's V may rise).

    ## Action Space

    ``Box(-1, 1, (2N,), float32)``: entries ``2i, 2i+1`` are robot i's action ``a_i``, held
    over the control period, entering ``f_d,i = f_base + γ(‖ż_i‖) · M_i · (action_scale · a_i)``.
    An ``(N, 2)`` array is accepted too; out-of-range actions are clipped, NaN raises
    ``ValueError``.

    ## Observation Space

    ``Box(float32, (N·(6 + 4k) + 2,))`` with k = ``num_neighbors``; all entries unbounded
    except the last two. For each robot i in turn (``6 + 4k`` entries):

    | offset | observation |
    |---|---|
    | 0–1 | position p_i |
    | 2–3 | goal_i − p_i |
    | 4–5 | velocity v_i |
    | 6 … 6+2k−1 | p_j − p_i of the k nearest other robots, nearest first |
    | 6+2k … 6+4k−1 | v_j − v_i of the same robots |

    followed by ``sin(t/4), cos(t/4)`` in ``[-1, 1]`` (the phase of the sinusoidal nominal).

    ## Rewards

    ``progress · (d_prev − d) − time_cost + success_bonus · success``, ``d`` the robots' mean
    distance to their goals (defaults 1, 0.01, 5).

    ## Cost

    ``info["cost"]``, the safe-RL cost of the step: ``cost_collision`` (some pair touched;
    ends the episode) + ``cost_near_miss`` (the team's clearance under ``cost_margin``, 0.1,
    or a tenth of the safety distance under ``dynamics="robotarium"``, without contact) +
    ``cost_lyapunov`` (the team's V rose past its tolerance), each 0 or 1 and in ``info`` too
    (0 at reset).

    ## Starting State

    A random ring phase plus Gaussian noise (std 0.2) on each robot's start, rejected unless
    all robots are at least 1.5 apart; zero velocity; goals are the exact antipodes.
    ``reset(options=...)`` may set ``"start"`` ``(N, 2)`` (goals then default to ``-start``),
    ``"start_velocity"`` ``(N, 2)`` and ``"goal"`` ``(N, 2)``; overlapping robots or a
    non-finite value raise ``ValueError``.

    ## Episode End

    Terminates when every robot is within 0.25 of its goal and slower than 0.5
    (``info["is_success"]``), or on a collision or a coordinate or speed past 10⁶ (a
    diverged simulation; both only possible with ``projection=False``).
    Truncates after 2000 steps (100 s at ``dt = 0.05``; GDS goal attractors need 60–80 s).

    ## Arguments

    - ``num_robots``: N ≥ 2 (default 10); where the ring's radius is fixed (a preset) a team
      that the start sampler cannot place raises ``ValueError`` at construction, stating the
      sizes that fit (2 to 20 for ``"crowd"``).
    - ``num_neighbors``: k, the nearest robots each robot observes (default ``min(4, N − 1)``).
    - ``nominal``: ``"potential"`` (default), ``"spiral"``, ``"sinusoidal"`` or ``"gds"``.
    - ``action_scale``: acceleration authority per unit action (default 5),
      at most ``0.2 · v_ref · 2^max_depth / dt``
      (1024 at the default ``dt``;
      ``ValueError`` beyond it: step control could not resolve it, docs/design.md §3.6).
    - ``projection``: ``True`` (default); ``False`` is the unfiltered baseline.
    - ``dt``: control period in seconds (default 0.05).
    - ``goal``: fixed goals ``(N, 2)`` for every episode (default: the antipodes).
    - ``preset``: ``None`` (default) or the name of a preset (``PRESETS`` here and
      ``rmp_gym.tasks.multi_robot.PRESETS``: task parameters and reward weights; ``"crowd"``
      is ``rmp_gym/MultiRobotCrowd-v0``: 8 robots, four pillars, a mix of antipodal, exactly
      symmetric and deranged swaps, a 60 s limit; see docs/crowd.md); ``num_robots``,
      ``params`` and ``reward`` apply on top of it.
    - ``params``: a ``rmp_gym.tasks.MultiRobotParams`` for everything else (start layouts
      ``layout``, static obstacles ``obstacles``; with obstacles the reward's distance is the
      shortest path around the disc enclosing them).
    - ``reward``: a ``rmp_gym.envs.RewardParams`` or a mapping of its fields (the reward's
      weights).
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (a window; needs a display).
    - ``dynamics``: ``"double_integrator"`` (default) or ``"robotarium"``: the Robotarium
      profile (unicycles driven through look-ahead points 0.05 m ahead, 0.2 m/s and 12.5 rad/s
      per wheel applied outside the tree, forward Euler at 0.033 s) on a metre-scale team
      (``rmp_gym.tasks.multi_robot.robotarium_params``: ring radius 0.75 m, safety distance
      0.2 m, success within 0.05 m at ≤ 0.05 m/s); ``reset`` also takes ``"heading"``
      ``(N,)``; ``info`` adds the ``robotarium_*`` keys (docs/design.md §3.7).
    """

    core_class = MultiRobotCore


class MultiRobotGoalReachingVectorEnv(RMPVectorEnv):
    """``num_envs`` instances of ``MultiRobotGoalReachingEnv`` in one batched simulation.

    Made by ``gymnasium.make_vec("rmp_gym/MultiRobotGoalReaching-v0", num_envs=B)``; same
    arguments, spaces, rewards and ``info`` keys as the single env (batched, Gymnasium's
    vector ``info`` format), autoreset as ``autoreset_mode`` says (``NEXT_STEP`` by
    default, or ``SAME_STEP``), and it truncates after ``max_episode_steps`` (default 2000)
    itself.
    """

    core_class = MultiRobotCore
