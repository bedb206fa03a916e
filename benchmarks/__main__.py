"""Regenerate every benchmark document: ``python -m benchmarks --write`` writes
docs/benchmarks.md (tree evaluation, the single-step profile) and docs/benchmarks-envs.md
(single env, vector envs, training throughput); without ``--write`` the tables go to stdout.
"""

from __future__ import annotations

import argparse

from benchmarks import bench_envs, bench_tree


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="write docs/benchmarks*.md")
    ap.add_argument("--quick", action="store_true", help="short timings, small batches")
    args = ap.parse_args(argv)
    quick = ["--quick"] if args.quick else []
    bench_tree.main(quick + (["--write", "docs/benchmarks.md"] if args.write else []))
    envs = quick + ([] if args.quick else ["--train"])
    bench_envs.main(envs + (["--write", "docs/benchmarks-envs.md"] if args.write else []))


if __name__ == "__main__":
    main()
