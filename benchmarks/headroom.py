"""How much of the cluttered preset's measured route headroom a controller takes.

    python -m benchmarks.headroom --eval runs/heldout.json --probe runs/probe.json \
        --agent route-select

The headroom is counted on one draw of episodes: ``--probe`` is the output of ``python -m
benchmarks.route_probe --catalogue`` (every held route choice of route-select's catalogue on
each episode, certified successes only), whose last row, the best choice per episode, is a
certified lower bound of what any policy can solve there; ``--eval`` is a ``train.evaluate
--json`` run on the same episodes (the same ``--episodes`` and ``--seed``) with the agent and
``path-steer`` among its controllers.  Pairing is checked: path-steer's per-episode successes
must be the same in both files, and so must the episodes' start digests where the probe file
has them (``route_probe`` writes them; files written before it did lack them).  It prints
the agent's net episodes won over path-steer, the headroom (episodes the catalogue's best
choice solves and path-steer does not) and the share taken, with a bootstrap interval over
episodes (``rmp_gym.stats.headroom_share``).  Several draws (``--eval A B --probe PA PB``,
paired in order) are each checked and reported, then pooled: their episodes joined into one
sample.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rmp_gym.stats import headroom_share

BASE = "path-steer"


def per_episode_row(rows: list[dict], name: str) -> dict:
    """The per-episode record of the ``train.evaluate`` row of ``name``."""
    for row in rows:
        if row["controller"] == name:
            return row["per_episode"]
    raise ValueError(
        f"no controller {name!r} in the evaluation (it has {[r['controller'] for r in rows]})"
    )


def per_episode_success(rows: list[dict], name: str) -> np.ndarray:
    """The per-episode successes ``(n,)`` bool of the ``train.evaluate`` row of ``name``."""
    return np.asarray(per_episode_row(rows, name)["success"], dtype=bool)


def outcomes(evaluation: dict, probe: list[dict], agent: str) -> tuple[np.ndarray, ...]:
    """The per-episode successes ``(n,)`` bool of ``agent``, path-steer and the ceiling (the
    probe's best choice per episode) on one draw, its pairing checked; ``evaluation``: a
    ``train.evaluate`` JSON, ``probe``: a ``benchmarks.route_probe`` JSON (its first row
    path-steer, its last the best per episode)."""
    if (
        len(probe) < 2
        or any("per_episode" not in row for row in (probe[0], probe[-1]))
        or (probe[0].get("action"), probe[-1].get("action")) != ("(0, 0, 0)", "best per episode")
    ):
        raise ValueError("the probe file is not a route_probe --catalogue output")
    base = per_episode_success(evaluation["results"], BASE)
    probe_base = np.asarray(probe[0]["per_episode"], dtype=bool)
    ceiling = np.asarray(probe[-1]["per_episode"], dtype=bool)
    if probe_base.shape != base.shape or np.any(probe_base != base):
        raise ValueError(
            "path-steer's successes differ between the probe and the evaluation: "
            "not the same episodes"
        )
    starts = per_episode_row(evaluation["results"], BASE).get("start")
    if "start" in probe[0] and probe[0]["start"] != starts:
        raise ValueError("the probe's episodes start elsewhere than the evaluation's")
    return per_episode_success(evaluation["results"], agent), base, ceiling


def share(evaluation: dict, probe: list[dict], agent: str) -> dict:
    """``rmp_gym.stats.headroom_share`` of ``agent`` over path-steer on one draw
    (``outcomes``)."""
    return headroom_share(*outcomes(evaluation, probe, agent))


def report(result: dict, agent: str, what: str) -> None:
    """Print ``result`` (``headroom_share``'s) as JSON and as a line about ``what``."""
    print(json.dumps(result))
    if result["share"] is not None:
        lo, hi = result["share_ci"]
        print(
            f"{what}: {agent} against {BASE}: {result['won']} won, {result['lost']} lost (net "
            f"{result['net']}) of {result['headroom']} episodes of headroom: share "
            f"{result['share']:.2f} [{lo:.2f}, {hi:.2f}]"
        )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--eval", required=True, nargs="+", type=Path, help="train.evaluate --json files"
    )
    ap.add_argument(
        "--probe",
        required=True,
        nargs="+",
        type=Path,
        help="route_probe --catalogue --json files, one per --eval file, in the same order",
    )
    ap.add_argument("--agent", default="route-select", help="the controller to credit")
    args = ap.parse_args(argv)
    if len(args.eval) != len(args.probe):
        ap.error(f"{len(args.eval)} --eval files but {len(args.probe)} --probe files")
    draws = []
    for ev, pr in zip(args.eval, args.probe):
        draws.append(outcomes(json.loads(ev.read_text()), json.loads(pr.read_text()), args.agent))
        report(headroom_share(*draws[-1]), args.agent, str(ev))
    if len(draws) > 1:
        pooled = headroom_share(*(np.concatenate(x) for x in zip(*draws)))
        report(pooled, args.agent, f"pooled over {len(draws)} draws")


if __name__ == "__main__":
    main()
