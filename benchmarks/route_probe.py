"""What fixed route actions already do against ``path-steer`` on the cluttered preset.

    python -m benchmarks.route_probe --episodes 100 --seed 5000 --json runs/route_probe.json

The route action (``action_frame="route"``, docs/cluttered.md) picks which path field the
steering heuristic follows (``a[0]``: one bin per clearance of ``route_clearances``) and turns
the followed direction by ``a[1] · ROUTE_TURN``.  Each probe holds one such action for the
whole episode, in the env of ``path-steer`` (``agents.PATH_STEER``) with the route action;
the zero action is ``path-steer`` itself.  Every probe meets the same seeded episodes, and is
compared with ``path-steer`` on them (McNemar's exact test); the last row is the best probe
per episode (an oracle that knows the outcomes: how much a route choice made at the start
and held could gain).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents import PATH_STEER
from benchmarks.ceiling import certified
from rmp_gym.envs.cluttered import ROUTE_CLEARANCES
from rmp_gym.evaluation import rollout
from rmp_gym.stats import mcnemar_exact, wilson_interval

ENV_ID = "rmp_gym/ClutteredGoalReaching2D-v0"
#: the held turns ``a[1]`` of the probes (× ``ROUTE_TURN``: ±18°)
TURNS = (0.0, -0.3, 0.3)


def probe_actions(clearances=ROUTE_CLEARANCES) -> list[tuple[float, float]]:
    """The held route actions ``(a0, a1)``: the centre of each field's bin of ``a[0]`` with no
    turn, then the middle field with each turn of ``TURNS``; ``(0, 0)`` (path-steer, for an
    odd number of fields) first."""
    n = len(clearances)
    centres = [round(-1.0 + (2 * k + 1) / n, 6) for k in range(n)]
    actions = [(c, 0.0) for c in centres] + [(centres[n // 2], t) for t in TURNS if t]
    return sorted(actions, key=lambda a: (a != (0.0, 0.0), a[1] != 0.0))


def probe_env(episodes: int):
    """The vector env of the probes: path-steer's, with the route action."""
    return gym.make_vec(
        ENV_ID,
        num_envs=episodes,
        vectorization_mode="vector_entry_point",
        **PATH_STEER[ENV_ID],
        action_frame="route",
    )


def run_probe(action, episodes: int, seed: int) -> np.ndarray:
    """Per-episode certified success ``(episodes,)`` (no V rise, no collision; said if there
    is any) of route action ``action`` held in every step, or
    of a choice ``(a0, a1, hold)`` of ``train.route_select.CATALOGUE`` (the field held, the
    turn for the first ``hold`` control periods; ``agents.route_select.held_actions``)."""
    from agents.route_select import held_actions

    env = probe_env(episodes)
    choice = np.tile(np.asarray(action, dtype=float), (episodes, 1))
    if choice.shape[1] == 2:
        choice = np.concatenate([choice, np.full((episodes, 1), np.inf)], axis=1)
    steps = iter(range(10**9))
    metrics = rollout(env, lambda obs: held_actions(choice, next(steps)), seed)
    env.close()
    rises, collision = metrics["lyapunov_violations"], metrics["collision"] > 0
    if rises.any() or collision.any():  # the projection forbids both: never expected
        print(f"  {action}: {int(rises.sum())} V rises, {int(collision.sum())} collisions")
    return certified(metrics["success"].astype(bool), rises, collision)


def table(rows: list[dict], probe: str = "route action (a0, a1)") -> str:
    """The probes as a markdown table: success with its Wilson interval and the paired test
    against path-steer; ``probe`` heads the first column."""
    lines = [
        f"| {probe} | field clearance (m) | turn (°) | success | 95 % interval "
        "| only it solves | only path-steer solves | McNemar p |",
        "|" + "---|" * 8,
    ]
    for r in rows:
        lo, hi = r["interval"]
        lines.append(
            f"| {r['action']} | {r['clearance']} | {r['turn_deg']} | {r['success']:.3f} "
            f"| [{lo:.3f}, {hi:.3f}] | {r['a_only']} | {r['b_only']} | {r['p_value']:.3g} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    from rmp_gym.envs.cluttered import ROUTE_TURN

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--json", default=None, help="where to write the per-episode outcomes")
    ap.add_argument(
        "--catalogue",
        action="store_true",
        help="probe route-select's choices (train.route_select.CATALOGUE) instead",
    )
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    n = len(ROUTE_CLEARANCES)
    outcomes = {}
    if args.catalogue:
        from train.route_select import CATALOGUE as probes
    else:
        probes = probe_actions()
    for action in probes:
        outcomes[action] = run_probe(action, args.episodes, args.seed)
        print(f"{action}: success {outcomes[action].mean():.3f}", flush=True)
    from train.evaluate import start_digests

    env = probe_env(args.episodes)
    starts = start_digests(env, args.seed)  # the episodes, as train.evaluate names them
    env.close()
    base = outcomes[probes[0]]  # path-steer, first in both lists
    best = np.any(list(outcomes.values()), axis=0)
    rows = []
    for action, success in [*outcomes.items(), ("best per episode", best)]:
        test = mcnemar_exact(success, base)
        k = None if isinstance(action, str) else min(int((action[0] + 1) / 2 * n), n - 1)
        label = action if isinstance(action, str) else f"({', '.join(f'{x:g}' for x in action)})"
        rows.append(
            {
                "action": label,
                "clearance": "–" if k is None else ROUTE_CLEARANCES[k],
                "turn_deg": "–" if k is None else round(float(np.degrees(ROUTE_TURN * action[1]))),
                "success": float(success.mean()),
                "interval": wilson_interval(int(success.sum()), len(success)),
                "a_only": test["a_only"],
                "b_only": test["b_only"],
                "p_value": test["p_value"],
                "per_episode": success.astype(int).tolist(),
                "start": starts,
            }
        )
    print(f"\n{args.episodes} episodes, seed {args.seed}; path-steer is (0, 0)\n")
    if args.catalogue:
        print("choices (a0, a1, hold): the turn a1 held for the first `hold` control periods\n")
    print(table(rows, "choice (a0, a1, hold)" if args.catalogue else "route action (a0, a1)"))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
