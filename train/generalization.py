"""How one decentralized policy does at team sizes it was and was not trained on.

    python -m train.generalization --doc docs/generalization.md [--sizes 4,10,20,40]

For each team size N it evaluates, on the same held-out episodes of
``rmp_gym/MultiRobotGoalReaching-v0`` with N robots, the shipped ``decentralized`` agent,
every hand-designed nominal (potential, spiral, sinusoidal) and RMPflow-GDS (``gds``), and at
N = 10 the centralized shipped agent (``ppo``, whose observation size fixes
N = 10), and writes one table per N with 95 % intervals.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from train.evaluate import evaluate_controller, markdown_table

ENV_ID = "rmp_gym/MultiRobotGoalReaching-v0"
HAND = ("potential", "spiral", "sinusoidal", "gds")
CENTRALIZED_SIZE = 10


def evaluate_size(n: int, episodes: int, seed: int) -> list[dict]:
    """The rows of one team size."""
    names = ("decentralized", *HAND) + (("ppo",) if n == CENTRALIZED_SIZE else ())
    rows = []
    for name in names:
        row = evaluate_controller(name, ENV_ID, episodes, seed, {"num_robots": n})
        rows.append({**row, "num_robots": n})
        print(
            f"N = {n:>3} {name:>14}: success {row['success_rate']:.2f}  "
            f"time {row['mean_time_to_goal']}",
            flush=True,
        )
    return rows


def training_sizes() -> str:
    """The team sizes the shipped decentralized agent was trained on, as text ("4 and 10")."""
    from agents import pretrained_path

    record = json.loads((pretrained_path(ENV_ID, "decentralized") / "agent.json").read_text())
    config = record["config"]
    sizes = config.get("team_sizes") or [config["env_kwargs"]["num_robots"]]
    return " and ".join(str(n) for n in sizes)


def best_hand(rows: list[dict]) -> dict:
    """The best hand-designed controller: success first, then time to goal."""
    hand = [r for r in rows if r["controller"] in HAND]
    return max(hand, key=lambda r: (r["success_rate"], -(r["mean_time_to_goal"] or 1e9)))


def verdict(agent: dict, other: dict) -> str:
    """``"beats"``, ``"loses to"`` or ``"ties with"``: success first, then time to goal, a
    difference counting only where the two 95 % intervals do not overlap."""
    for key, better in (("success_rate", 1), ("mean_time_to_goal", -1)):
        a, b = agent.get(key + "_ci"), other.get(key + "_ci")
        if a is None or b is None:
            continue
        if a[0] > b[1]:
            return "beats" if better > 0 else "loses to"
        if a[1] < b[0]:
            return "loses to" if better > 0 else "beats"
    return "ties with"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--doc", default="docs/generalization.md")
    ap.add_argument("--json", default=None, help="also write every row here")
    ap.add_argument("--sizes", default="4,10,20,40")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=424_242)
    ap.add_argument("--rows", default=None, help="rebuild the doc from a --json file instead")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    saved = None if args.rows is None else json.loads(Path(args.rows).read_text())["results"]
    lines = [
        "# One decentralized policy at every team size",
        "",
        "Regenerate:",
        "",
        "```bash\n# not run by the docs test: 30 episodes at four team sizes for every "
        "controller (tens of minutes)\n"
        f".venv/bin/python -m train.generalization --doc {args.doc} --sizes {args.sizes} "
        f"--episodes {args.episodes} --seed {args.seed}\n```",
        "",
        f"The shipped `decentralized` agent (one PPO policy shared by every robot, trained on "
        f"teams of {training_sizes()} robots, `python -m train.marl`) against the hand-designed "
        "nominals "
        f"and RMPflow-GDS on the same {args.episodes} held-out episodes per team size, and at "
        f"N = {CENTRALIZED_SIZE} against the centralized agent. Rates with Wilson intervals, "
        "times with bootstrap intervals.",
        "",
    ]
    rows = []
    for n in sizes:
        if saved is None:
            size_rows = evaluate_size(n, args.episodes, args.seed)
        else:
            size_rows = [r for r in saved if r["num_robots"] == n]
        rows += size_rows
        dec = next(r for r in size_rows if r["controller"] == "decentralized")
        hand = best_hand(size_rows)
        lines += [
            f"## N = {n}",
            "",
            markdown_table(size_rows),
            f"The decentralized agent {verdict(dec, hand)} the best hand-designed controller "
            f"here ({hand['controller']}): success first, then mean time to goal, a "
            "difference counting only where the 95 % intervals do not overlap.",
            "",
        ]
        central = next((r for r in size_rows if r["controller"] == "ppo"), None)
        if central is not None:
            lines += [f"Against the centralized agent it {verdict(dec, central)} it.", ""]
    Path(args.doc).write_text("\n".join(lines) + "\n")
    if args.json:
        Path(args.json).write_text(json.dumps({"results": rows}, indent=2))
    print(f"wrote {args.doc}")


if __name__ == "__main__":
    main()
