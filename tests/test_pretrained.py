"""The shipped PPO agents on held-out starts: safe, successful, and faster than RMPflow-GDS."""

import pytest

pytest.importorskip("stable_baselines3")

from agents import pretrained_path  # noqa: E402
from train.evaluate import evaluate_controller  # noqa: E402

HELD_OUT = 31_337  # no training or evaluation run of the study uses this seed
# env id, episodes, least success rate: regression thresholds, margins below the success
# rate of the agents this code trained (1.0 in every env over the study's evaluation
# episodes, docs/results.md, commit 859248c)
CASES = [
    ("rmp_gym/GoalReaching2D-v0", 24, 0.9),
    ("rmp_gym/MultiRobotGoalReaching-v0", 6, 0.8),
    ("rmp_gym/FormationPreservation-v0", 6, 0.8),
    # 0.875 on these 24 episodes (the potential nominal: 0.71), commit of this line
    ("rmp_gym/ClutteredGoalReaching2D-v0", 24, 0.75),
    # 0.71 on these 24 episodes (the spiral: 0.67), commit of this line
    ("rmp_gym/MultiRobotCrowd-v0", 24, 0.55),
]
ALL_VARIANTS = ("projected", "unfiltered", "residual", "lagrangian")


@pytest.mark.parametrize("env_id,episodes,least", CASES)
def test_shipped_agent_is_safe_and_beats_gds(env_id, episodes, least):
    for variant in ALL_VARIANTS:
        record = pretrained_path(env_id, variant) / "agent.json"
        assert record.exists(), f"no shipped agent at {record.parent}"
    agent = evaluate_controller("pretrained", env_id, episodes, HELD_OUT)
    assert agent["collision_rate"] == 0 and agent["lyapunov_violations"] == 0
    assert agent["rate_violations"] == 0
    assert agent["success_rate"] >= least
    if "Formation" not in env_id:  # the formation agent ties GDS (docs/free-space.md)
        gds = evaluate_controller("gds", env_id, episodes, HELD_OUT)
        if "Crowd" in env_id:  # GDS deadlocks at the pillars: success is what differs
            assert agent["success_rate"] > gds["success_rate"]
        else:
            assert agent["mean_time_to_goal"] < gds["mean_time_to_goal"]


@pytest.mark.parametrize("env_id", [case[0] for case in CASES])
def test_every_shipped_baseline_resolves_by_its_controller_name(env_id):
    """``ppo-residual``, ``cbf-filter`` and the rest load the env's shipped baselines, the
    decentralized ones (train.marl) included, each unprojected."""
    from train.evaluate import resolve_controller

    for name in ("ppo-unfiltered", "ppo-residual", "ppo-lagrangian", "cbf-filter"):
        agent, kwargs, layer = resolve_controller(name, env_id, 0)
        assert kwargs["projection"] is False and agent.env_id == env_id
        assert layer == ("cbf-filter" if name == "cbf-filter" else None)


def test_pretrained_names_the_best_shipped_agent_and_ppo_the_study_run():
    """With 10 robots ``pretrained`` is the decentralized agent (faster than the sinusoidal
    nominal, where the centralized one is slower: docs/results.md) and ``ppo`` the
    centralized run; elsewhere both are the study's projected run."""
    from agents import DecentralizedAgent, SB3Agent
    from train.evaluate import resolve_controller

    best, _, _ = resolve_controller("pretrained", "rmp_gym/MultiRobotGoalReaching-v0", 0)
    central, _, _ = resolve_controller("ppo", "rmp_gym/MultiRobotGoalReaching-v0", 0)
    assert isinstance(best, DecentralizedAgent) and isinstance(central, SB3Agent)
    assert pretrained_path("rmp_gym/MultiRobotGoalReaching-v0").name.endswith("_decentralized")
    for env_id in ("rmp_gym/GoalReaching2D-v0", "rmp_gym/FormationPreservation-v0"):
        assert pretrained_path(env_id) == pretrained_path(env_id, "projected")


def test_a_record_names_only_a_known_pretrained_variant():
    from rmp_gym.registry import EnvRecord

    with pytest.raises(ValueError, match="pretrained must be one of"):
        EnvRecord(id="x/Y-v0", env="m:C", vector_env="m:V", max_episode_steps=1, pretrained="best")
