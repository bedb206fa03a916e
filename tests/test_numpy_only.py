"""The core needs numpy alone: ``rmp_gym``, ``rmp_gym.rmp``, ``rmp_gym.sim`` and
``rmp_gym.tasks`` import and run with every other package out of reach.  ``.ci/run`` runs
this file and the core's tests again in a virtual environment without gymnasium."""

from __future__ import annotations

import subprocess
import sys

BLOCKED = ("gymnasium", "matplotlib", "stable_baselines3", "torch", "scipy", "daqp")

# A fresh interpreter in which importing any of BLOCKED fails as if it were not installed.
PRELUDE = f"""
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {BLOCKED!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}")
sys.meta_path.insert(0, Block())
"""

CORE = """
import numpy as np
import rmp_gym
from rmp_gym.rmp import (
    CircleDistance, ClfLeaf, CollisionAvoidance, CollisionAvoidanceParams, GoalAttractor, Node,
    Offset, RMPTree,
)
from rmp_gym.sim import Simulator, lyapunov_rose
from rmp_gym.tasks import GoalReaching2D

root = Node()
root.add(Offset(np.array([-3.0, 3.0])), ClfLeaf(GoalAttractor(), nominal="spiral"))
root.add(
    CircleDistance(np.zeros(2), 1.0),
    CollisionAvoidance(CollisionAvoidanceParams(epsilon=0.2), name="obstacle"),
)
tree = RMPTree(root, dim=2)
q, qd = np.array([[2.5, -3.2]]), np.array([[-1.0, 1.0]])
ev = tree.evaluate(q, qd, t=0.0, actions={"goal": np.array([[0.3, -1.0]])})
assert ev.a.shape == (1, 2) and ev.vdot[0] <= ev.bound[0] + 1e-9
sim = Simulator(tree, 0.05)
V = tree.lyapunov(q, qd)
for _ in range(20):
    r = sim.step(q, qd, 0.0, {"goal": np.array([[0.3, -1.0]])})
    assert not lyapunov_rose(V, r.lyapunov_after).any()
    q, qd, V = r.q, r.qd, r.lyapunov_after
task = GoalReaching2D(batch=4)
q, qd, goal = task.sample(np.random.default_rng(0), 4)
assert task.step(q, qd, 0.0).q.shape == (4, 2)
assert set(rmp_gym.ENVS) >= {"rmp_gym/GoalReaching2D-v0"}  # the records, nothing registered
bad = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED or m == "rmp_gym.envs")
assert not bad, bad
print("numpy alone: ok")
"""


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", PRELUDE + f"BLOCKED = {BLOCKED!r}\n" + code],
        capture_output=True,
        text=True,
    )


def test_the_core_runs_with_numpy_alone():
    done = run(CORE)
    assert done.returncode == 0, done.stderr
    assert "numpy alone: ok" in done.stdout


def test_the_block_is_real():
    """The check can fail: what needs gymnasium does not import under the block."""
    done = run("import rmp_gym.envs")
    assert done.returncode != 0 and "No module named 'gymnasium'" in done.stderr
