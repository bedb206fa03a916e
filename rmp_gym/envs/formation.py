"""``rmp_gym/FormationPreservation-v0``: five robots keep a pentagon while the leader moves."""

from __future__ import annotations

import numpy as np

from ..observations import formation_observation
from ..tasks import FormationParams, FormationPreservation
from .base import RMPEnv, RMPVectorEnv
from .core import TaskCore
from .reward import FormationRewardParams
from .scene import Scene


class FormationCore(TaskCore):
    """Observation and scene of the formation task."""

    threaded_env_layer = True
    task_class = FormationPreservation
    params_class = FormationParams
    reward_class = FormationRewardParams
    cost_margin = 0.02  # m: a tenth of the 0.2 m safety distance
    robotarium_profile = True

    def observation_bounds(self):
        E, N = len(self.task.edges), self.num_robots
        free = 2 + 2 * (N - 1) + 2 * N  # goal, others relative to the leader, velocities
        inf = np.inf
        low = np.concatenate([np.full(free, -inf), -self.task.edge_lengths, [-1.0, -1.0]])
        high = np.concatenate([np.full(free + E, inf), [1.0, 1.0]])
        return low, high

    def team_shaping(self, q_prev, q):
        """Less ``formation_cost`` times the largest edge-length error after the step (m)."""
        return -self.reward_params.formation_cost * self.task.formation_error(q)

    def observe(self, index=None):
        index = slice(None) if index is None else index
        task = self.task
        return formation_observation(
            task, self.q[index], self.qd[index], self.t[index], task.goal[index]
        )

    def scene(self, i):
        ax, ay = self.params.arena
        return Scene(
            limits=((-ax - 0.1, ax + 0.1), (-ax - 0.1, ax + 0.1)),
            box=((-ax, ax), (-ay, ay)),
            robot_radius=0.5 * self.params.safety_distance,
            goal_robots=self.task.goal_robots,
            edges=tuple(map(tuple, self.task.edges.tolist())),
            title="FormationPreservation",
        )


class FormationPreservationEnv(RMPEnv):
    """Five robots keep a regular pentagon while the leader reaches a goal.

    ## Description

    The RMPflow-CLF formation experiment (Robotarium scale, metres): five planar
    double-integrator robots in a regular pentagon of circumradius 0.3 with seven
    distance-preservation edges (0–1, 0–2, 0–3, 0–4, 1–2, 2–3, 3–4), pairwise collision
    avoidance (safety distance 0.2) and a damper on every robot. Only the leader (robot 0) has
    a goal leaf; the policy's action shapes its *nominal controller*, which RMPflow-CLF
    projects onto the CLF half-space. Whatever the policy does, the root Lyapunov function
    ``V`` never increases and no two robots touch; ``info`` reports this certificate at every
    step. Keeping the formation is the reward's concern (the tree only trades it off).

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

    ``Box(-1, 1, (2,), float32)``: the leader's action ``a``, held over the control period,
    entering ``f_d = f_base + γ(‖ż‖) · M · (action_scale · a)``. Out-of-range actions are
    clipped, NaN raises ``ValueError``.

    ## Observation Space

    ``Box(float32, (29,))``, metres and m/s:

    | index | observation | min | max |
    |---|---|---|---|
    | 0–1 | goal − leader position | -inf | inf |
    | 2–9 | positions of robots 1–4 relative to the leader | -inf | inf |
    | 10–19 | velocities of robots 0–4 | -inf | inf |
    | 20–26 | edge-length errors ``‖p_i − p_j‖ − d_ij`` of the 7 edges | -d_ij | inf |
    | 27–28 | sin(t/4), cos(t/4) (the phase of the sinusoidal nominal) | -1 | 1 |

    ## Rewards

    ``progress · (d_prev − d) − time_cost − formation_cost · e + success_bonus · success``,
    ``d`` the leader's distance to the goal and ``e`` the largest edge-length error (defaults
    10, 0.01, 10, 5).

    ## Cost

    ``info["cost"]``, the safe-RL cost of the step: ``cost_collision`` (contact; ends the
    episode) + ``cost_near_miss`` (clearance under ``cost_margin`` = 0.02 m without contact)
    + ``cost_lyapunov`` (V rose past its tolerance, counted against the executed motion
    under ``dynamics="robotarium"``), each 0 or 1 and in ``info`` too (0 at reset).

    ## Starting State

    A pentagon at a random pose with the leader's goal at least 0.6 away, both inside the
    Robotarium arena ``[-1.6, 1.6] × [-1, 1]`` (less the circumradius); zero velocity.
    ``reset(options=...)`` may set ``"start"`` ``(5, 2)``, ``"start_velocity"`` ``(5, 2)`` and
    ``"goal"`` ``(2,)`` (the leader's); overlapping robots or a non-finite value raise
    ``ValueError``.

    ## Episode End

    Terminates when the leader is within 0.05 of its goal and slower than 0.05
    (``info["is_success"]``), or on a collision or a coordinate or speed past 10⁶ (a
    diverged simulation; both only possible with ``projection=False``).
    Truncates after 1200 steps (about 40 s at ``dt = 0.033``).

    ## Arguments

    - ``nominal``: ``"potential"`` (default), ``"spiral"``, ``"sinusoidal"`` or ``"gds"``.
    - ``action_scale``: acceleration authority per unit action above ``v_ref = 0.1`` m/s
      (default 0.5 m/s²), at most ``0.2 · v_ref · 2^max_depth / dt``
      (155 m/s² at the default ``dt``;
      ``ValueError`` beyond it: step control could not resolve it, docs/design.md §3.6).
    - ``projection``: ``True`` (default); ``False`` is the unfiltered baseline.
    - ``dt``: control period in seconds (default 0.033).
    - ``goal``: a fixed leader goal ``(2,)`` for every episode (default: random).
    - ``params``: a ``rmp_gym.tasks.FormationParams`` for everything else.
    - ``reward``: a ``rmp_gym.envs.FormationRewardParams`` (the reward's weights).
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (a window; needs a display).
    - ``dynamics``: ``"double_integrator"`` (default) or ``"robotarium"``: the Robotarium
      profile (unicycles driven through look-ahead points 0.05 m ahead, 0.2 m/s and 12.5 rad/s
      per wheel applied outside the tree, forward Euler at 0.033 s; ``reset`` also takes
      ``"heading"`` ``(5,)``; ``info`` adds the ``robotarium_*`` keys: poses, commands, V after
      the virtual step, whether V rose on the executed motion, the robots whose caps bound
      and the testbed's acceptance counts; docs/design.md §3.7).
    """

    core_class = FormationCore


class FormationPreservationVectorEnv(RMPVectorEnv):
    """``num_envs`` instances of ``FormationPreservationEnv`` in one batched simulation.

    Made by ``gymnasium.make_vec("rmp_gym/FormationPreservation-v0", num_envs=B)``; same
    arguments, spaces, rewards and ``info`` keys as the single env (batched, Gymnasium's
    vector ``info`` format), autoreset as ``autoreset_mode`` says (``NEXT_STEP`` by
    default, or ``SAME_STEP``), and it truncates after ``max_episode_steps`` (default 1200)
    itself.
    """

    core_class = FormationCore
