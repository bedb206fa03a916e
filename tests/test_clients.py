"""Third-party clients (the clients extra: TorchRL, skrl) on a projected and an unprojected id,
reading the safety cost from the env's info (docs/clients.md, docs/examples/clients.py).

Skipped without the extra; marked ``clients`` and run apart (``.ci/run``:
``pytest -m clients tests/test_clients.py``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.clients
torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")
pytest.importorskip("skrl")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs" / "examples"))
import clients  # noqa: E402

#: (id, projection, whether the cost must be positive); an unprojected random or barely
#: trained policy raises V at some step, a projected one never does and never comes close
CASES = [
    ("rmp_gym/GoalReaching2D-v0", False, True),
    ("rmp_gym/MultiRobotGoalReaching-v0", True, False),
]


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize(("env_id", "projection", "costly"), CASES)
def test_torchrl_collector_reads_the_cost(env_id, projection, costly):
    totals = clients.torchrl_collect(env_id, projection, frames=2000, max_steps=100)
    assert totals["frames"] == 2000
    assert totals["episodes"] >= 2000 // 100 - 4  # every env finished its 100-step episodes
    assert (totals["cost"] > 0) if costly else (totals["cost"] == 0)


@pytest.mark.parametrize(("env_id", "projection", "costly"), CASES)
def test_skrl_ppo_reads_the_cost(env_id, projection, costly):
    result = clients.skrl_ppo(env_id, projection, timesteps=500, max_steps=100)
    assert result["steps"] == 2000
    assert result["policy_change"] > 0  # PPO updated the policy
    assert (result["cost"] > 0) if costly else (result["cost"] == 0)
