"""The paper's experiments (RMPflow-CLF, §Experimental Results): runs, metrics and figures.

``run_experiment(name, out_dir)`` runs one of ``EXPERIMENTS`` and ``run_all(out_dir)`` runs
them all; each writes PNG figures and a JSON file of metrics into ``out_dir`` and returns the
JSON as a dict.  ``quick=True`` shortens the runs (for tests and demos).  From the shell:
``python -m rmp_gym.experiments all --out DIR [--quick] [--markdown docs/experiments.md]``.
"""

from __future__ import annotations

import time
from pathlib import Path

from . import formation, goal_reaching_2d, multi_robot

EXPERIMENTS = {
    "goal_reaching_2d": goal_reaching_2d.run,
    "multi_robot": multi_robot.run,
    "formation": formation.run,
}


def run_experiment(name: str, out_dir, quick: bool = False, progress: bool = True) -> dict:
    """Run experiment ``name`` (a key of ``EXPERIMENTS``), writing into ``out_dir``."""
    if name not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {name!r}; choose one of {sorted(EXPERIMENTS)}")
    start = time.perf_counter()
    result = EXPERIMENTS[name](Path(out_dir), quick=quick, progress=progress)
    result["wall_seconds"] = time.perf_counter() - start
    return result


def run_all(out_dir, quick: bool = False, progress: bool = True, names=None, markdown=None) -> dict:
    """Run the experiments ``names`` (default all) into ``out_dir``; ``{name: result}``.

    markdown: path of a markdown file whose generated section (figures and metric tables)
    is rewritten from the results (see ``report.write_markdown``).
    """
    results = {}
    for name in names or EXPERIMENTS:
        if progress:
            print(f"[experiments] {name} ...", flush=True)
        results[name] = run_experiment(name, out_dir, quick=quick, progress=progress)
        if progress:
            print(f"[experiments] {name} done in {results[name]['wall_seconds']:.1f} s", flush=True)
    if markdown is not None:
        from .report import write_markdown

        write_markdown(markdown, results, out_dir)
    return results


__all__ = ["EXPERIMENTS", "run_all", "run_experiment"]
