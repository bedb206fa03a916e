"""The Lagrangian loop written against the Gymnasium API alone (docs/examples/lagrangian.py):
its multiplier rises on an unprojected env and stays 0 on a projected one."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "lagrangian.py"
sys.path.insert(0, str(EXAMPLE.parent))
from lagrangian import lagrangian  # noqa: E402


def test_the_only_project_import_is_the_registration():
    tree = ast.parse(EXAMPLE.read_text(encoding="utf-8"))
    modules = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    modules |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert {m for m in modules if m.split(".")[0] == "rmp_gym"} == {"rmp_gym"}
    assert modules <= {"__future__", "gymnasium", "numpy", "rmp_gym"}


def test_multiplier_rises_unprojected_and_stays_zero_projected():
    kwargs = dict(iterations=4, episodes=3, max_steps=60)
    free = lagrangian("rmp_gym/GoalReaching2D-v0", projection=False, **kwargs)
    safe = lagrangian("rmp_gym/GoalReaching2D-v0", projection=True, **kwargs)
    assert min(free["cost"]) > 1.0  # over the limit in every iteration ...
    assert np.all(np.diff(free["lambda"]) > 0) and free["lambda"][0] > 0  # ... so λ rises
    assert safe["cost"] == [0.0] * 4 and safe["lambda"] == [0.0] * 4
