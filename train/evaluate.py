"""Evaluate controllers side by side on the same seeded starts, with the safety metrics.

    python -m train.evaluate --env rmp_gym/GoalReaching2D-v0 \\
        --controllers pretrained,gds,potential,spiral,random,ppo-unfiltered,qp-clf,qp-clf-slack \\
        --episodes 50 --seed 1000 --json results.json --md results.md

Controllers: ``pretrained`` (the shipped PPO agent, projected: RMPflow-CLF), ``gds``,
``potential``, ``spiral``, ``sinusoidal`` (zero action over that nominal: the paper's
controllers), ``random`` (uniform actions over the potential nominal, projected),
``path-steer`` (a planner heuristic that steers along the way around the obstacles, in the
cluttered and crowd presets; ``agents.PathSteerAgent``), the unsafe
baselines ``ppo-residual`` (the same learnable form on the damped gds base, unprojected: what
a practitioner would train), ``ppo-lagrangian`` (that env trained with PPO-Lagrangian on the
safe-RL cost), ``cbf-filter`` (the residual agent's acceleration through a CBF-QP over every
barrier; ``rmp_gym.cbf``), ``uni-barrier`` (RMPflow-GDS without the projection, its commands
through the Robotarium's own unicycle barrier certificate; needs ``--dynamics robotarium``;
``rmp_gym.robotarium.barrier``) and ``ppo-unfiltered`` (the potential base unprojected, with no
damping at all: an ablation), ``qp-clf`` and ``qp-clf-slack`` (every leaf's CLF constraint on
the root acceleration, hard or relaxed; ``rmp_gym.qp_clf``; ``--qp-solver`` picks the QP
backend of these and of the filter), or a path to a saved agent: a run folder (its latest
checkpoint if it has no ``model.zip``), a checkpoint or any plain SB3 PPO ``.zip`` (its spaces
checked against the env).  Loading a saved agent runs pickled code: load only agents you
trust.  Every controller is checked against the env before any runs (an agent trained on
another env or team size is refused, with the reason); a controller that fails while it runs
is recorded with its error, and the JSON is rewritten as each controller finishes.
Every controller meets the same starts: one episode per environment of a vector env of
``episodes`` environments reset with ``seed``.  ``--dynamics robotarium`` runs every
controller under the Robotarium profile and adds the testbed's acceptance counts and the
cap rates to the table (``ROBOTARIUM_COLUMNS``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents import is_decentralized, load_agent, load_decentralized, pretrained_path, scripted
from rmp_gym.cbf import attach_cbf_filter
from rmp_gym.evaluation import rollout, summarize
from rmp_gym.qp import QP_SOLVERS
from rmp_gym.qp_clf import QP_CONTROLLERS, attach_qp_controller
from rmp_gym.robotarium.barrier import attach_uni_barrier

SCRIPTED = ("gds", "potential", "spiral", "sinusoidal", "random")
#: shipped trained agents: controller name → training variant (``train.ppo.VARIANTS``)
TRAINED = {
    "pretrained": "projected",
    "ppo-residual": "residual",
    "ppo-lagrangian": "lagrangian",
    "ppo-unfiltered": "unfiltered",
}
#: the residual agent's acceleration through the CBF-QP safety filter
FILTERED = ("cbf-filter",)
#: RMPflow-GDS, unprojected, through the Robotarium's barrier certificate (the profile only)
BARRIER = ("uni-barrier",)
#: one shared per-robot policy (``agents.decentralized``), at any ``--num-robots``
DECENTRALIZED = ("decentralized",)
#: a hand-designed heuristic that steers along the way around the obstacles (the cluttered
#: and crowd presets only; ``agents.PathSteerAgent``)
PLANNER = ("path-steer",)
CONTROLLERS = (
    tuple(TRAINED) + SCRIPTED + PLANNER + QP_CONTROLLERS + FILTERED + BARRIER + DECENTRALIZED
)
COLUMNS = (
    "controller",
    "projection",
    "success_rate",
    "collision_rate",
    "lyapunov_violations",
    "mean_cost",
    "mean_return",
    "mean_time_to_goal",
    "min_clearance",
    "projection_rate",
    "infeasible_steps",
)
#: The Robotarium profile's columns (``--dynamics robotarium``): the testbed's counts, the
#: episodes it would reject and the fraction of robot-steps where each cap bound.
ROBOTARIUM_COLUMNS = (
    "controller",
    "robotarium_rejected_rate",
    "robotarium_outside_arena",
    "robotarium_too_close",
    "robotarium_actuator_limit",
    "lyapunov_violations",
    "robotarium_speed_cap_rate",
    "robotarium_wheel_cap_rate",
)


def resolve_controller(name: str, env_id: str, seed: int):
    """``(agent, env_kwargs, layer)`` for a controller name or a saved agent's path;
    ``layer`` names the QP layer the env runs under (a QP-CLF kind, ``"cbf-filter"``,
    ``"uni-barrier"``) or is ``None``."""
    if name in SCRIPTED + PLANNER:
        agent = scripted(name, seed, env_id)
        return agent, dict(agent.env_kwargs, projection=True), None
    if name in QP_CONTROLLERS:
        return scripted("potential"), {"nominal": "potential", "projection": False}, name
    if name in BARRIER:
        return scripted("gds"), {"nominal": "gds", "projection": False}, name
    if name in FILTERED:
        agent = load_any(pretrained_path(env_id, "residual"), name)
        return agent, dict(agent.env_kwargs), name
    if name in DECENTRALIZED:
        agent = load_decentralized(pretrained_path(env_id, name), name=name)
        return agent, dict(agent.env_kwargs), None
    if name in TRAINED:
        agent = load_any(pretrained_path(env_id, TRAINED[name]), name)
    else:
        agent = load_saved(name)
    return agent, dict(agent.env_kwargs), None


def load_saved(path: str):
    """A saved agent named by its path: a run folder (its ``model.zip``, or its latest
    checkpoint if it has none), a checkpoint or any plain SB3 PPO ``.zip``; says which model
    it took when that is not the folder's ``model.zip``."""
    if not Path(path).exists():
        raise ValueError(
            f"unknown controller {path!r}: neither one of {', '.join(CONTROLLERS)} nor a path"
        )
    agent = load_any(path, path)
    if getattr(agent, "note", ""):
        print(f"  {agent.note}", flush=True)
    return agent


def load_any(path, name: str):
    """The agent saved in folder ``path``: decentralized (``train.marl``) or not."""
    return (load_decentralized if is_decentralized(path) else load_agent)(path, name=name)


def attach_layer(core, layer: str | None, solver: str):
    """Put the QP layer named ``layer`` under the closed loop of an env's ``core``; ``None``
    for none."""
    if layer is None:
        return None
    task = core.task
    if layer in BARRIER:
        return attach_uni_barrier(core, solver=solver)
    if layer in FILTERED:
        return attach_cbf_filter(task, solver=solver)
    return attach_qp_controller(task, layer, solver=solver)


def evaluate_controller(
    name: str,
    env_id: str,
    episodes: int,
    seed: int,
    extra_kwargs: dict | None = None,
    solver: str = "daqp",
    filtered: bool = False,
) -> dict:
    """Run ``episodes`` seeded episodes of one controller; the result row of the table.
    ``solver``: the backend of its QPs (QP-CLF and the CBF filter); ``filtered``: pass an
    unprojected agent's acceleration through the CBF filter."""
    agent, kwargs, layer = resolve_controller(name, env_id, seed)
    if filtered:
        if kwargs.get("projection", True) or layer is not None:
            raise ValueError(f"only an unprojected agent can be CBF-filtered, not {name}")
        layer = "cbf-filter"
    kwargs.update(extra_kwargs or {})
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point", **kwargs)
    agent.check_env(env)  # a trained agent only in the env it was trained on
    qp = attach_layer(env.unwrapped.core, layer, solver)
    space = env.single_action_space
    certified = bool(kwargs.get("projection", True)) and qp is None
    # an uncertified controller may fling robots off (the episode then ends as diverged and
    # its V rises are counted); numpy's overflow warnings on the way would only be noise, and
    # so would underflow anywhere (a narrow goal attractor's weight far from its goal)
    with np.errstate(all="warn" if certified else "ignore", under="ignore"):
        agent.bind(env)
        metrics = rollout(env, lambda obs: agent.act(obs, space), seed, qp=qp)
    env.close()
    row = {"controller": name, "env": env_id, "projection": certified}
    row.update(summarize(metrics))
    return row


def markdown_table(rows: list[dict], columns: tuple = COLUMNS) -> str:
    """The results as a markdown table: value and 95 % interval ``[low, high]`` where the row
    has one (Wilson for rates, bootstrap for means), else the value."""

    def cell(row, key):
        value = row.get(key)
        if value is None:
            return "–"
        if isinstance(value, bool | str | int):
            return str(value)
        ci = row.get(key + "_ci")
        return f"{value:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]" if ci is not None else f"{value:.3g}"

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r, k) for k in columns) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--env", required=True, help="environment id, e.g. rmp_gym/GoalReaching2D-v0")
    ap.add_argument(
        "--controllers",
        required=True,
        help=f"comma-separated names from {', '.join(CONTROLLERS)} or agent paths",
    )
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--json", required=True, help="where to write the results JSON")
    ap.add_argument("--md", default=None, help="where to write a markdown table")
    ap.add_argument(
        "--num-robots", type=int, default=None, help="robots of the multi-robot environment"
    )
    ap.add_argument("--qp-solver", default="daqp", choices=QP_SOLVERS, help="QP backend")
    ap.add_argument(
        "--dynamics",
        default=None,
        choices=("double_integrator", "robotarium"),
        help="the envs' dynamics (default: the env's own, the double integrator)",
    )
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    extra = {} if args.num_robots is None else {"num_robots": args.num_robots}
    if args.dynamics is not None:
        extra["dynamics"] = args.dynamics
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    one_torch_thread()
    problems = preflight(names, args.env, args.seed, extra)
    if problems:
        ap.exit(2, "refused before running anything:\n" + "\n".join(problems) + "\n")
    rows = evaluate_each(names, args, extra)
    failed = [r for r in rows if "error" in r]
    rows = [r for r in rows if "error" not in r]
    table = markdown_table(rows)
    if failed:
        table += "\nFailed: " + "; ".join(f"{r['controller']} ({r['error']})" for r in failed)
    if args.dynamics == "robotarium":
        table += "\n" + markdown_table(rows, ROBOTARIUM_COLUMNS)
    if args.md:
        Path(args.md).write_text(
            f"# {args.env}: {args.episodes} episodes, seed {args.seed}\n\n" + table
        )
    print(table)
    if failed:
        raise SystemExit(f"{len(failed)} of {len(names)} controllers failed; see {args.json}")
    return rows


def one_torch_thread() -> None:
    """Run the policies' forward passes on one thread: their batches are a few rows, and
    torch's thread pool only spins against the simulation (on two busy cores it made a
    shipped agent's evaluation over ten times slower)."""
    try:
        import torch
    except ImportError:
        return
    torch.set_num_threads(1)


def preflight(names: list[str], env_id: str, seed: int, extra: dict) -> list[str]:
    """Why any of the controllers ``names`` cannot run in ``env_id`` with ``extra`` keywords
    (an unknown name, a missing agent, an agent trained on another env or team size): one
    line each, none if all can.  Makes one single-instance env per controller; runs nothing."""
    problems = []
    for name in names:
        try:
            agent, kwargs, _ = resolve_controller(name, env_id, seed)
            env = gym.make_vec(
                env_id,
                num_envs=1,
                vectorization_mode="vector_entry_point",
                **{**kwargs, **extra},
            )
            try:
                agent.check_env(env)
            finally:
                env.close()
        except (ValueError, FileNotFoundError, TypeError) as err:
            problems.append(f"  {name}: {err}")
    return problems


def evaluate_each(names: list[str], args, extra: dict) -> list[dict]:
    """Evaluate the controllers one by one; after each, (re)write ``args.json`` with every
    row so far.  A controller that raises is recorded as ``{"controller", "env", "error"}``
    and the others still run; returns every row, the failed ones included."""
    rows = []
    for name in names:
        try:
            row = evaluate_controller(
                name, args.env, args.episodes, args.seed, extra, args.qp_solver
            )
            print(
                f"{name:>15}: success {row['success_rate']:.2f}  collisions "
                f"{row['collision_rate']:.2f}  V violations {row['lyapunov_violations']}",
                flush=True,
            )
        except Exception as err:  # recorded, so that the other controllers' results stay
            row = {"controller": name, "env": args.env, "error": f"{type(err).__name__}: {err}"}
            print(f"{name:>15}: failed: {row['error']}", flush=True)
        rows.append(row)
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"results": rows}, indent=2))
    return rows


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
