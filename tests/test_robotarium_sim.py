"""The profile against the Robotarium's own simulator (``rps``: the ``robotarium`` extra
installs version 1; version 2 where installed from its repository): the example script and
the exported controllers, a few short runs.  Skipped where ``rps`` is not installed at all;
an ``rps`` that is installed but broken fails."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from rmp_gym.robotarium.acceptance import main as acceptance

pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("rps") is None, reason="needs the Robotarium simulator (rps)"
)
ROOT = Path(__file__).resolve().parents[1]
#: What the simulator prints at the end of a script without errors (version 2, version 1).
NO_ERRORS = ("No errors or warnings in your simulation!", "No errors in your simulation!")


def test_example_exits_0_on_the_simulator():
    """The example, spiral leader, one leg, on ``rps``: exit status 0, the simulator's own
    verdict without errors."""
    out = subprocess.run(
        [sys.executable, "docs/examples/robotarium_formation.py", "--simulator", "rps"]
        + ["--legs", "1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    assert any(line in out.stdout for line in NO_ERRORS), out.stdout
    assert "arrivals (s): [" in out.stdout and "arrivals (s): []" not in out.stdout


def test_exported_controllers_on_the_simulator(tmp_path):
    """The formation (spiral, GDS, and the shipped learned leader where the train extra
    can export it) and the 10-robot swap (spiral, GDS): no run with an error count."""
    cases = ["formation/spiral", "formation/gds", "multi_robot/spiral", "multi_robot/gds"]
    argv = ["--runs", "2", "--legs", "1", "--iterations", "900", "--simulator", "rps"]
    if importlib.util.find_spec("stable_baselines3") is not None:
        from agents import pretrained_path
        from agents.export import export

        policy = tmp_path / "formation.npz"
        export(pretrained_path("rmp_gym/FormationPreservation-v0"), policy)
        cases.append("formation/learned")
        argv += ["--policy", str(policy)]
    rows = acceptance(argv + ["--cases", ",".join(cases)])
    assert sorted(r["case"] for r in rows) == sorted(cases)
    for row in rows:
        assert row["rejected"] == 0, row
        assert row["runs"] == 2 and row["steps"] > 0
    formation = [r for r in rows if r["case"].startswith("formation")]
    assert all(r["arrived"] == 2 for r in formation), formation
