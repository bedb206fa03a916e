"""``python -m rmp_gym.experiments NAME --out DIR``: run the paper's experiments."""

from __future__ import annotations

import argparse
import sys

from . import EXPERIMENTS, run_all


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m rmp_gym.experiments",
        description="Run the RMPflow-CLF paper's experiments; write PNG figures and JSON "
        "metrics into --out.",
    )
    parser.add_argument("name", choices=[*EXPERIMENTS, "all"], help="which experiment")
    parser.add_argument("--out", required=True, help="output folder (created if missing)")
    parser.add_argument("--quick", action="store_true", help="shorter runs (for smoke tests)")
    parser.add_argument(
        "--markdown",
        default=None,
        help="also rewrite the generated section of this markdown file "
        "(e.g. docs/experiments.md) from the results",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress output")
    args = parser.parse_args(argv)
    names = list(EXPERIMENTS) if args.name == "all" else [args.name]
    results = run_all(
        args.out,
        quick=args.quick,
        progress=not args.no_progress,
        names=names,
        markdown=args.markdown,
    )
    from .report import summary_lines

    print("\n".join(summary_lines(results)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
