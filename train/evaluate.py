"""Evaluate controllers side by side on the same seeded starts, with the safety metrics.

    python -m train.evaluate --env rmp_gym/GoalReaching2D-v0 \\
        --controllers pretrained,gds,potential,spiral,random,ppo-unfiltered,qp-clf,qp-clf-slack \\
        --episodes 50 --seed 1000 --json results.json --md results.md

Controllers: ``pretrained`` (the best shipped agent, projected: RMPflow-CLF; the registry
record's ``pretrained`` variant), ``ppo`` (the study's projected PPO run, which is
``pretrained`` except with 10 robots, where ``pretrained`` is ``decentralized``), ``gds``,
``potential``, ``spiral``, ``sinusoidal`` (zero action over that nominal: the paper's
controllers), ``random`` (uniform actions over the potential nominal, projected),
``path-steer`` (a planner heuristic that steers along the way around the obstacles, in the
cluttered and crowd presets; ``agents.PathSteerAgent``), ``route-select`` (a learned choice,
held from each episode's start, of the path field path-steer follows; the cluttered preset
only; ``agents.route_select``), ``team-select`` (a learned team choice held from the start
over path-steer; the crowd preset only; ``agents.team_select``), the unsafe
baselines ``ppo-residual`` (the same learnable form on the damped gds base, unprojected: what
a practitioner would train), ``ppo-lagrangian`` (that env trained with PPO-Lagrangian on the
safe-RL cost), ``cbf-filter`` (the residual agent's acceleration through a CBF-QP over every
barrier; ``rmp_gym.cbf``), ``uni-barrier`` (RMPflow-GDS without the projection, its commands
through the Robotarium's own unicycle barrier certificate; needs ``--dynamics robotarium``;
``rmp_gym.robotarium.barrier``) and ``ppo-unfiltered`` (the potential base unprojected, with no
damping at all: an ablation), ``qp-clf`` and ``qp-clf-slack`` (every leaf's CLF constraint on
the root acceleration, hard or relaxed; ``rmp_gym.qp_clf``; ``--qp-solver`` picks the QP
backend of these and of the filter), or a path to a saved agent: a side selector's folder
(``python -m train.sides``, the crowd), a run folder (its latest checkpoint if it has no
``model.zip``), a checkpoint or any plain SB3 PPO ``.zip`` (its spaces
checked against the env).  Loading a saved agent runs pickled code: load only agents you
trust.  Every controller is checked against the env before any runs (an agent trained on
another env or team size is refused, with the reason); a controller that fails while it runs
is recorded with its error, and the JSON is rewritten as each controller finishes.
Every controller meets the same starts: one episode per environment of a vector env of
``episodes`` environments reset with ``seed``.  ``--dynamics robotarium`` runs every
controller under the Robotarium profile and adds the testbed's acceptance counts and the
cap rates to the table (``ROBOTARIUM_COLUMNS``).

``--paired A,B`` (repeatable; both among ``--controllers``) compares two controllers on the
same episodes: McNemar's exact test of success and Wilcoxon's signed-rank test of time to goal
on the episodes both solve (``rmp_gym.stats.paired_comparison``).  Each row keeps its
per-episode outcomes and a digest of each episode's start (``row["per_episode"]``); a pair
whose starts differ is refused.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents import (
    is_decentralized,
    is_sides,
    load_agent,
    load_decentralized,
    load_sides,
    pretrained_path,
    scripted,
)
from agents.route_select import RouteSelectAgent, is_route_select, load_route_select
from agents.team_select import TeamSelectAgent, is_team_select, load_team_select
from rmp_gym.cbf import attach_cbf_filter
from rmp_gym.evaluation import rollout, summarize
from rmp_gym.qp import QP_SOLVERS
from rmp_gym.qp_clf import QP_CONTROLLERS, attach_qp_controller
from rmp_gym.robotarium.barrier import attach_uni_barrier
from rmp_gym.stats import paired_comparison

SCRIPTED = ("gds", "potential", "spiral", "sinusoidal", "random")
#: shipped trained agents: controller name → training variant (``train.ppo.VARIANTS``);
#: ``pretrained`` is the best agent shipped for the env (the registry record's ``pretrained``),
#: ``ppo`` the study's projected run
TRAINED = {
    "pretrained": None,
    "ppo": "projected",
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
#: the held route selector over path-steer's route action (the cluttered preset only;
#: ``agents.route_select``, trained by ``python -m train.route_select``)
ROUTE_SELECT = ("route-select",)
#: the held team selector over path-steer (the crowd preset only; ``agents.team_select``,
#: trained by ``python -m train.team_select``)
TEAM_SELECT = ("team-select",)
CONTROLLERS = (
    tuple(TRAINED)
    + SCRIPTED
    + PLANNER
    + ROUTE_SELECT
    + TEAM_SELECT
    + QP_CONTROLLERS
    + FILTERED
    + BARRIER
    + DECENTRALIZED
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
#: per-episode metrics each row keeps (``row["per_episode"]``) for the paired tests
PER_EPISODE = ("success", "time_to_goal", "collision", "cost", "return", "lyapunov_violations")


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
    for names, cls in ((ROUTE_SELECT, RouteSelectAgent), (TEAM_SELECT, TeamSelectAgent)):
        if name in names:
            if env_id != cls.env_id:
                raise ValueError(f"{name} acts in {cls.env_id} only, not {env_id}")
            agent = cls.load(pretrained_path(env_id, name.replace("-", "_")), name=name)
            return agent, dict(agent.env_kwargs, projection=True), None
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
    """The agent saved in folder ``path``: decentralized (``train.marl``), a route selector
    (``train.route_select``), a team selector (``train.team_select``), a side selector
    (``train.sides``) or an SB3 run."""
    if is_route_select(path):
        return load_route_select(path, name=name)
    if is_team_select(path):
        return load_team_select(path, name=name)
    if is_sides(path):
        return load_sides(path, name=name)
    return (load_decentralized if is_decentralized(path) else load_agent)(path, name=name)


def attach_layer(core, layer: str | None, solver: str):
    """Put the QP layer named ``layer`` under the closed loop of an env's ``core``; ``None``
    for none."""
    if layer is None:
        return None
    task = core.task
    if layer in BARRIER:
        return attach_uni_barrier(core)  # always the testbed's own computation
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
    starts = start_digests(env, seed)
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
    row["per_episode"] = per_episode(metrics, starts)
    return row


def start_digests(env, seed: int) -> list[str]:
    """One digest per environment of the episode that ``env.reset(seed=seed)`` starts: its
    start positions and velocities, goals and, where the task has one, obstacle layout; two
    controllers meet the same episodes exactly when their digests agree."""
    env.reset(seed=seed)
    core = env.unwrapped.core
    q, qd, _ = core.start_state
    parts = [q, qd, core.task.goal] + [getattr(core.task, "obstacles", np.zeros((len(q), 0)))]
    return [
        hashlib.sha1(
            b"".join(np.ascontiguousarray(p[i], float).tobytes() for p in parts)
        ).hexdigest()[:16]
        for i in range(len(q))
    ]


def per_episode(metrics: dict, starts: list[str]) -> dict:
    """The ``PER_EPISODE`` metrics as lists (``None`` where not finite, e.g. the time to goal
    of an unsolved episode) and the start digests."""
    out = {key: [float(v) if np.isfinite(v) else None for v in metrics[key]] for key in PER_EPISODE}
    out["start"] = list(starts)
    return out


def paired_rows(rows: list[dict], pairs: list[tuple[str, str]]) -> list[dict]:
    """McNemar's exact test of success and the signed-rank test of time to goal for each pair
    ``(A, B)`` of controller names among ``rows`` (``paired_test``); ``ValueError`` for a name
    not evaluated."""
    by_name = {r["controller"]: r for r in rows}
    missing = sorted({n for pair in pairs for n in pair} - set(by_name))
    if missing:
        raise ValueError(f"--paired names {missing}, not among the evaluated controllers")
    return [{"a": a, "b": b, **paired_test(by_name[a], by_name[b])} for a, b in pairs]


def paired_test(row_a: dict, row_b: dict) -> dict:
    """Two result rows compared on their episodes (``rmp_gym.stats.paired_comparison``);
    ``ValueError`` when a row has no per-episode outcomes or their episodes' starts differ."""
    ea, eb = row_a.get("per_episode"), row_b.get("per_episode")
    if ea is None or eb is None:
        raise ValueError("paired tests need the rows' per-episode outcomes (per_episode)")
    if ea["start"] != eb["start"]:
        raise ValueError(
            f"{row_a['controller']} and {row_b['controller']} did not play the same episodes: "
            "starts differ"
        )

    def times(e):
        return np.array([np.nan if t is None else t for t in e["time_to_goal"]])

    return paired_comparison(ea["success"], eb["success"], times(ea), times(eb))


def paired_table(comparisons: list[dict]) -> str:
    """The paired tests as a markdown table: discordant successes and McNemar's exact p; the
    episodes both solve, the mean difference of time to goal A − B (s) with its paired
    bootstrap interval, the median difference, the signed-rank test's rank-biserial
    correlation (positive: A slower) and its p."""
    head = (
        "| A | B | episodes | A only solves | B only solves | McNemar p | both solve "
        "| time A − B (s), mean | median | rank-biserial | signed-rank p |"
    )
    lines = [head, "|" + "---|" * 11]
    for c in comparisons:
        s, t = c["success"], c["time_to_goal"]
        ci = t["mean_difference_ci"]
        diff = "–" if ci is None else f"{t['mean_difference']:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"
        p_time = "–" if t["p_value"] is None else f"{t['p_value']:.3g}"
        median, r = (
            "–" if t[k] is None else f"{t[k]:.3g}" for k in ("median_difference", "rank_biserial")
        )
        lines.append(
            f"| {c['a']} | {c['b']} | {s['n']} | {s['a_only']} | {s['b_only']} "
            f"| {s['p_value']:.3g} | {t['both_solved']} | {diff} | {median} | {r} | {p_time} |"
        )
    return "\n".join(lines) + "\n"


def parse_pairs(specs: list[str] | None) -> list[tuple[str, str]]:
    """``["A,B", ...]`` as ``[(A, B), ...]``; ``ValueError`` for a spec that is not two
    different names."""
    pairs = []
    for spec in specs or []:
        names = [n.strip() for n in spec.split(",")]
        if len(names) != 2 or not all(names) or names[0] == names[1]:
            raise ValueError(f"--paired takes two different controller names A,B, got {spec!r}")
        pairs.append((names[0], names[1]))
    return pairs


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
    ap.add_argument(
        "--paired",
        action="append",
        metavar="A,B",
        help="paired tests of controller A against B on the same episodes (repeatable)",
    )
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    try:
        pairs = parse_pairs(args.paired)
    except ValueError as err:
        ap.error(str(err))
    extra = {} if args.num_robots is None else {"num_robots": args.num_robots}
    if args.dynamics is not None:
        extra["dynamics"] = args.dynamics
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = sorted({n for pair in pairs for n in pair} - set(names))
    if unknown:
        ap.error(f"--paired names {unknown}, not among --controllers")
    one_torch_thread()
    problems = preflight(names, args.env, args.seed, extra)
    if problems:
        ap.exit(2, "refused before running anything:\n" + "\n".join(problems) + "\n")
    every = evaluate_each(names, args, extra)
    failed = [r for r in every if "error" in r]
    rows = [r for r in every if "error" not in r]
    evaluated = {r["controller"] for r in rows}  # a failed controller's pairs are left out
    comparisons = paired_rows(rows, [p for p in pairs if set(p) <= evaluated])
    write_results(args.json, every, comparisons)
    table = markdown_table(rows)
    if comparisons:
        table += "\n" + paired_table(comparisons)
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
        write_results(args.json, rows)
    return rows


def write_results(path: str, rows: list[dict], comparisons: list[dict] | None = None) -> None:
    """Write the evaluation's JSON: ``{"results": rows}``, with ``"paired"`` once the paired
    tests are known."""
    out = {"results": rows} if comparisons is None else {"results": rows, "paired": comparisons}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
