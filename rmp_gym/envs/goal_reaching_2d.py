"""``rmp_gym/GoalReaching2D-v0``: one planar robot reaches a goal past a circular obstacle."""

from __future__ import annotations

import numpy as np

from ..rmp import fused
from ..sim.certificate import LYAPUNOV_TOL
from ..tasks import GoalReaching2D, GoalReaching2DParams
from ..tasks.base import distance_to
from .base import RMPEnv, RMPVectorEnv
from .core import ESCAPE, TaskCore
from .reward import COST_KEYS
from .scene import Scene

if fused.K is not None:  # numba is installed
    from .._env_layer_kernels import goal_reaching_2d_layer

#: The core's hooks that the compiled env layer reproduces: where a subclass replaces one,
#: its env layer runs numpy (``GoalReaching2DCore.outcome``).
COMPILED_HOOKS = ("_outcome", "_state_info", "_certificate", "shaping", "team_shaping", "reward")
COMPILED_HOOKS += ("observe", "time_features")
_NO_PHASE, _NO_OBSERVATION = np.zeros((0, 2)), np.zeros((0, 9), dtype=np.float32)

#: The robot is a point; frames draw it with this radius (m).
DRAWN_ROBOT_RADIUS = 0.12


class GoalReaching2DCore(TaskCore):
    """Observation and scene of the 2D goal-reaching task."""

    threaded_env_layer = True
    task_class = GoalReaching2D
    params_class = GoalReaching2DParams

    def observation_bounds(self):
        inf, r = np.inf, self.params.obstacle_radius
        low = np.array([-inf, -inf, -inf, -inf, -inf, -inf, -r, -1.0, -1.0])
        high = np.array([inf, inf, inf, inf, inf, inf, inf, 1.0, 1.0])
        return low, high

    def observe(self, index=None):
        index = slice(None) if index is None else index
        q, qd, t = self.q[index], self.qd[index], self.t[index]
        goal, center = self.task.goal[index][:, 0], self.task.center
        # column by column into the float32 result, each column computed in float64 and
        # rounded once as a float64 observation cast to float32 would be (numpy loops per
        # row when a (B, 2) block is written into a wider array)
        obs = np.empty((q.shape[0], 9), dtype=np.float32)
        for i in (0, 1):
            obs[:, i] = goal[:, i] - q[:, i]
            obs[:, 2 + i] = qd[:, i]
            obs[:, 4 + i] = center[i] - q[:, i]
        # ‖centre − q‖ = ‖q − centre‖ bit for bit
        obs[:, 6] = distance_to(q, center) - self.params.obstacle_radius
        phase = self.time_features(t)
        obs[:, 7], obs[:, 8] = phase[:, 0], phase[:, 1]
        return obs

    def compiled_layer(self) -> bool:
        """Whether ``outcome`` runs the compiled kernel: numba in use (``fused.ENABLED``),
        and this core's ``COMPILED_HOOKS`` and its task's class those the kernel reproduces."""
        cls = type(self)
        return (
            fused.ENABLED
            and type(self.task) is GoalReaching2D
            and all(getattr(cls, h) is getattr(GoalReaching2DCore, h) for h in COMPILED_HOOKS)
        )

    def outcome(self, q_prev, V_prev, r, profile=None) -> dict:
        """``TaskCore.outcome`` in one compiled pass over the instances that holds no Python
        lock (``rmp_gym._env_layer_kernels``), the same numbers bit for bit; with
        ``observes_in_parts`` also the observations at the new state (``"observation"``)."""
        if profile or not self.compiled_layer():
            return super().outcome(q_prev, V_prev, r, profile)
        n = len(r.q)
        t, V = np.array(r.t, dtype=float), r.lyapunov_after
        goal = r.start.leaves["goal"]
        flags = np.empty((5, n), dtype=bool)
        reward, costs = np.empty(n), np.empty((4, n))
        observe = self.observes_in_parts
        obs = np.empty((n, 9), dtype=np.float32) if observe else _NO_OBSERVATION
        p, w = self.params, self.reward_params
        geometry = (*self.task.center, p.obstacle_radius, p.success_radius, p.success_speed)
        goal_reaching_2d_layer(
            q_prev,
            V_prev,
            r.q,
            r.qd,
            V,
            self.task.goal[:, 0],
            r.min_clearance,
            np.asarray(goal.clf.active),
            self.time_features(t) if observe else _NO_PHASE,
            np.array((*geometry, ESCAPE, LYAPUNOV_TOL)),
            np.array(
                (w.progress, w.time_cost, w.success_bonus, self.cost_margin)
                + (float(self.task.projection),)
            ),
            *flags,
            reward,
            costs,
            obs,
        )
        finite, success, terminated, collision, clf_active = flags
        info = self._state_info(r.q, r.qd, t, V)
        info.update(
            lyapunov_rate=np.array(r.start.vdot, dtype=float),
            lyapunov_rate_bound=np.array(r.start.bound, dtype=float),
            clf_active=clf_active,
            nominal_force=np.array(goal.clf.nominal).reshape(n, 2),
            projected_force=np.array(goal.f).reshape(n, 2),
        )
        info.update(self._step_record(r, collision, success))
        info.update(zip(COST_KEYS, costs))
        out = dict(
            finite=finite, q=r.q, qd=r.qd, t=t, V=V, reward=reward, terminated=terminated, info=info
        )
        if observe:
            out["observation"] = obs
        return out

    def scene(self, i):
        p = self.params
        a = p.arena + 1.0
        return Scene(
            limits=((-a, a), (-a, a)),
            box=((-p.arena, p.arena), (-p.arena, p.arena)),
            obstacles=((tuple(p.obstacle_center), p.obstacle_radius),),
            robot_radius=DRAWN_ROBOT_RADIUS,
            goal_robots=(0,),
            title="GoalReaching2D",
        )


class GoalReaching2DEnv(RMPEnv):
    """The 2D goal-reaching environment.

    ## Description

    One planar double-integrator robot must reach a goal while a circular obstacle stands in
    the way: the RMPflow 2D example (goal attractor and collision-avoidance leaves, obstacle of
    radius 1 at the origin). The policy does not command accelerations: its action shapes the
    *nominal controller* of the goal leaf, which RMPflow-CLF projects onto the leaf's CLF
    half-space before the tree combines it with the obstacle leaf. Whatever the policy does,
    the root Lyapunov function ``V`` never increases and the robot never touches the
    obstacle; ``info`` reports this certificate at every step.

    ## Certificate in ``info``

    ``lyapunov`` is V after the step; ``lyapunov_rate`` and ``lyapunov_rate_bound`` are the
    analytic V̇ and its certified bound at the step's start under the applied action;
    ``lyapunov_bound_integral`` is ``∫ lyapunov_rate_bound dt`` over the step's RK4 stages
    (≤ 0; 0.0 at reset). The check that can fail is ``info["lyapunov"] − V_before ≤
    info["lyapunov_bound_integral"] + ε`` (V falls at least as fast as certified, not only
    does not rise; ``rmp_gym.sim.rate_excess`` computes it with ε from RK4's error).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``: the action ``a`` of the goal leaf, held over the control
    period ``dt``. The nominal force is ``f_d = f_base(z, ż, t) + γ(‖ż‖) · M · (action_scale ·
    a)`` with ``γ(s) = min(s / v_ref, 1)``; out-of-range actions are clipped, NaN raises
    ``ValueError``.

    ## Observation Space

    ``Box(float32, (9,))``, task units (m, m/s):

    | index | observation | min | max |
    |---|---|---|---|
    | 0–1 | goal − position | -inf | inf |
    | 2–3 | velocity | -inf | inf |
    | 4–5 | obstacle centre − position | -inf | inf |
    | 6 | distance to the obstacle's surface | -radius | inf |
    | 7–8 | sin(t/4), cos(t/4) (the phase of the sinusoidal nominal) | -1 | 1 |

    ## Rewards

    ``progress · (d_prev − d) − time_cost + success_bonus · success``, ``d`` the distance to
    the goal (defaults 1, 0.01, 5).

    ## Cost

    ``info["cost"]``, the safe-RL cost of the step: ``cost_collision`` (contact; ends the
    episode) + ``cost_near_miss`` (clearance under ``cost_margin`` = 0.1 without contact) +
    ``cost_lyapunov`` (V rose past its tolerance), each 0 or 1 and in ``info`` too (0 at
    reset).  With ``projection=True`` only a near miss can cost (the certificate rules out
    the other two).

    ## Starting State

    Start, goal and start velocity are sampled with ``self.np_random``: positions uniform in
    ``[-5, 5]²`` at least 0.5 from the obstacle's surface and at least 3 apart, velocity uniform
    in ``[-1, 1]²``. ``reset(options=...)`` may set ``"start"`` ``(2,)``, ``"start_velocity"``
    ``(2,)`` (zero when only ``"start"`` is given) and ``"goal"`` ``(2,)``; a start inside the
    obstacle, a non-finite value, a position or speed of 10⁶ or more, or a start where the
    tree is undefined (V not finite, a singular metric) raises ``ValueError`` naming the
    option, and the previous episode goes on unchanged. The RMPflow example's start is
    ``start=(2.5, -3.2), start_velocity=(-1, 1), goal=(-3, 3)``.

    ## Episode End

    Terminates when the robot is within 0.1 of the goal and slower than 0.5
    (``info["is_success"]``), or on a collision or a coordinate or speed past 10⁶ (a
    diverged simulation; both only possible with ``projection=False``).
    Truncates after 800 steps (40 s at ``dt = 0.05``).

    ## Arguments

    - ``nominal``: ``"potential"`` (default), ``"spiral"``, ``"sinusoidal"`` or ``"gds"`` (with
      a zero action ``"gds"`` reproduces RMPflow-GDS exactly).
    - ``action_scale``: acceleration authority per unit action above ``v_ref`` (default 5),
      at most ``0.2 · v_ref · 2^max_depth / dt``
      (1024 at the default ``dt``;
      ``ValueError`` beyond it: step control could not resolve it, docs/design.md §3.6).
    - ``projection``: ``True`` (default) applies the CLF projection; ``False`` is the
      unfiltered baseline, whose certificate fields then show the violations.
    - ``dt``: control period in seconds (default 0.05).
    - ``goal``: a fixed goal ``(2,)`` for every episode (default: random).
    - ``params``: a ``rmp_gym.tasks.GoalReaching2DParams`` for everything else.
    - ``reward``: a ``rmp_gym.envs.RewardParams`` (the reward's weights).
    - ``render_mode``: ``None``, ``"rgb_array"`` or ``"human"`` (a window; needs a display).
    """

    core_class = GoalReaching2DCore


class GoalReaching2DVectorEnv(RMPVectorEnv):
    """``num_envs`` instances of ``GoalReaching2DEnv`` in one batched simulation.

    Made by ``gymnasium.make_vec("rmp_gym/GoalReaching2D-v0", num_envs=B)``; same
    arguments, spaces, rewards and ``info`` keys as the single env (batched, Gymnasium's
    vector ``info`` format), autoreset as ``autoreset_mode`` says (``NEXT_STEP`` by
    default, or ``SAME_STEP``), and it truncates after ``max_episode_steps`` (default 800)
    itself.
    """

    core_class = GoalReaching2DCore
