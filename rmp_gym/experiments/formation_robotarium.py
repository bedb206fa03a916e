"""Fig. 4 under the Robotarium profile: the formation experiment on the testbed's unicycles.

The same tree, controllers, goals and goal shuttle as the ideal run (``formation``), but the
robots are unicycles driven through their look-ahead points, with the testbed's speed and
wheel caps, period and acceptance checks (``rmp_gym.robotarium.dynamics``).  The ideal run's
start sticks out of the arena (a vertex at y ≈ 1.11 m), so here the robots start where a
testbed script would put them (``rmp_gym.robotarium.controller.formation_start``: the pentagon
turned about the leader until every look-ahead point is 0.1 m inside the profile's walls,
every robot facing the first goal); the tree has the walls (``arena_walls``).
``formation.run`` calls these helpers; they add the profile's metrics and two figures,
``formation_robotarium_error.png`` (edge errors beside the ideal run's) and
``formation_robotarium_lyapunov.png`` (V of the executed motion with its rises, and the
robots whose caps bound).
"""

from __future__ import annotations

import numpy as np

from ..robotarium import RobotariumDynamics, RobotariumParams
from ..robotarium.checks import collider_distances
from ..robotarium.controller import formation_start
from ..robotarium.kinematics import uni_to_wheels
from ..sim import lyapunov_rose
from . import plots

NAME = "formation_robotarium"


def placed_dynamics(task) -> RobotariumDynamics:
    """The profile of ``task`` (batch one) with its robots at ``formation_start``."""
    dynamics = RobotariumDynamics(task)
    poses, _ = formation_start(task, dynamics.params)
    dynamics.poses = poses[None].copy()
    return dynamics


def pose_history(task, tr) -> np.ndarray:
    """The poses ``(T+1, N, 3)`` of a profile run of ``task`` (its start, then each step)."""
    start, _ = formation_start(task, RobotariumParams())
    return np.concatenate([start[None], tr.profile["robotarium_pose"][:, 0]])


def profile_metrics(tr, dynamics: RobotariumDynamics) -> dict:
    """What survives on the testbed, from a profile run's trace (JSON-ready)."""
    prof, params = tr.profile, dynamics.params
    steps, N = len(tr.v_before), dynamics.num_robots
    poses = pose_history(dynamics.task, tr)
    wheels = np.abs(uni_to_wheels(prof["robotarium_command"][:, 0], params))
    speed_capped, wheel_capped = (
        prof["robotarium_speed_capped"][:, 0],
        prof["robotarium_wheel_capped"][:, 0],
    )
    return {
        "virtual_v_violations": int(
            lyapunov_rose(tr.v_before[:, 0], prof["robotarium_virtual_lyapunov"][:, 0]).sum()
        ),
        "speed_cap_rate": float(speed_capped.sum() / (steps * N)),
        "wheel_cap_rate": float(wheel_capped.sum() / (steps * N)),
        "capped_step_rate": float(((speed_capped + wheel_capped) > 0).mean()),
        "outside_arena": int(prof["robotarium_outside_arena"].sum()),
        "too_close": int(prof["robotarium_too_close"].sum()),
        "actuator_limit": int(prof["robotarium_actuator_limit"].sum()),
        "min_collider_distance": float(collider_distances(poses, dynamics.pairs, params).min()),
        "max_wheel_speed": float(wheels.max()),
        "pentagon_turn_deg": formation_start(dynamics.task, params)[1],
    }


def figures(out, ideal: dict, traces: dict, task) -> list[str]:
    """The profile's error and Lyapunov figures; ``ideal`` and ``traces``: the ideal and the
    profile runs' traces by controller key."""
    names = []
    fig = plots.new_figure(8.0, 4.5)
    ax = fig.add_subplot()
    for key, tr in traces.items():
        label = plots.LABELS[key]
        base = ideal[key]
        ax.plot(
            base.t,
            1e3 * task.formation_error(base.q[:, 0]),
            color=plots.COLORS[key],
            ls="--",
            lw=1.2,
            label=f"{label}, ideal",
        )
        ax.plot(
            tr.t,
            1e3 * task.formation_error(tr.q[:, 0]),
            color=plots.COLORS[key],
            lw=1.6,
            label=f"{label}, Robotarium profile",
        )
    ax.set_xlabel("t (s)")
    ax.set_ylabel("largest edge-length error (mm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("formation error: ideal double integrators and the Robotarium profile")
    names.append(plots.save(fig, out, f"{NAME}_error.png"))

    fig = plots.new_figure(8.0, 6.5)
    top, bottom = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    for key, tr in traces.items():
        color, label = plots.COLORS[key], plots.LABELS[key]
        V = tr.lyapunov[:, 0]
        top.plot(tr.t, V, color=color, lw=1.4, label=label)
        rose = np.flatnonzero(lyapunov_rose(tr.v_before[:, 0], tr.v_after[:, 0]))
        top.plot(
            tr.t[rose + 1],
            V[rose + 1],
            "x",
            color=color,
            ms=4,
            label=f"{label}: V rose ({len(rose)})",
        )
        capped = (
            tr.profile["robotarium_speed_capped"][:, 0]
            + tr.profile["robotarium_wheel_capped"][:, 0]
        )
        bottom.step(tr.t[1:], capped, color=color, lw=1.0, where="post", label=label)
    top.set_yscale("log")
    top.set_ylabel("V (executed motion)")
    top.grid(alpha=0.3, which="both")
    top.legend(fontsize=8)
    top.set_title("Robotarium profile: V of the executed motion and the caps that bound")
    bottom.set_xlabel("t (s)")
    bottom.set_ylabel("robots capped (speed or wheels)")
    bottom.grid(alpha=0.3)
    bottom.legend(fontsize=8)
    names.append(plots.save(fig, out, f"{NAME}_lyapunov.png"))
    return names
