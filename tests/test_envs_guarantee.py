"""The certificate in the environments (docs/design.md §3.5): with the projection, whatever the
actions, V never rises by more than 1e-9·max(1, |V|) in a step, V falls at least as fast as
certified over each step (``V_after − V_before ≤ ∫ bound dt + ε``), the analytic V̇ in
``info`` matches a finite difference of V along the resolved dynamics, and nothing collides;
without it the same checks find the violations.  The checks live in ``certificate_checks``;
``test_certificate_mutations`` plants bugs in the core and shows that they fail."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from certificate_checks import (
    POLICIES,
    PreStep,
    Tally,
    assert_certified,
    check_cost,
    corner_policy,
    extreme_policy,
    pump_policy,
    random_policy,
    run_single,
    run_vector,
)
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rmp_gym  # noqa: F401
from rmp_gym.sim import lyapunov_rose

ENVS = [
    ("rmp_gym/GoalReaching2D-v0", {}),
    ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 4}),
    ("rmp_gym/FormationPreservation-v0", {}),
    ("rmp_gym/MultiRobotCrowd-v0", {"num_robots": 4}),
    ("rmp_gym/ClutteredGoalReaching2D-v0", {}),
]
IDS = ["2d", "multi4", "formation", "crowd4", "cluttered"]


@pytest.mark.parametrize("policy", list(POLICIES))
@pytest.mark.parametrize(("env_id", "kwargs"), ENVS, ids=IDS)
def test_single_env_certificate_holds(env_id, kwargs, policy):
    assert_certified(run_single(env_id, kwargs, POLICIES[policy], 150))


@pytest.mark.parametrize("policy", ["random", "extreme", "pump"])
@pytest.mark.parametrize(("env_id", "kwargs"), ENVS, ids=IDS)
def test_vector_env_certificate_holds(env_id, kwargs, policy):
    assert_certified(run_vector(env_id, kwargs, POLICIES[policy], 120))


@pytest.mark.parametrize("nominal", ["spiral", "sinusoidal", "gds"])
@pytest.mark.parametrize(("env_id", "kwargs"), ENVS, ids=IDS)
def test_other_nominals_with_random_residuals(env_id, kwargs, nominal):
    assert_certified(run_vector(env_id, {**kwargs, "nominal": nominal}, random_policy, 100))


@pytest.mark.parametrize("policy", ["random", "pump"])
@pytest.mark.parametrize(("env_id", "kwargs"), ENVS, ids=IDS)
def test_near_goal_certificate_holds(env_id, kwargs, policy):
    """Goal robots start within 1.5 σ of their goals and every robot moves: the states where
    the goal metric's curvature ξ and the pair leaves of a deforming formation are at work."""
    assert_certified(run_vector(env_id, kwargs, POLICIES[policy], 80, start="near_goal"))
    assert_certified(run_single(env_id, kwargs, POLICIES[policy], 80, seed=1, start="near_goal"))


def test_ten_robot_default_env_certificate_holds():
    for start in ("random", "near_goal"):
        assert_certified(
            run_vector(
                "rmp_gym/MultiRobotGoalReaching-v0", {}, corner_policy, 60, num_envs=4, start=start
            )
        )


def test_eight_robot_crowd_certificate_holds():
    """The full preset: pillars, crowd and every layout (the symmetric swap among them)."""
    for policy in (corner_policy, pump_policy):
        assert_certified(run_vector("rmp_gym/MultiRobotCrowd-v0", {}, policy, 80, num_envs=6))


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_short_episodes_with_autoreset_certificate_holds(mode):
    """Many autoresets (episodes of 7 steps): a reset's V is never compared with the last."""
    tally = run_vector(
        "rmp_gym/GoalReaching2D-v0",
        {"max_episode_steps": 7},
        random_policy,
        60,
        num_envs=5,
        mode=mode,
    )
    assert_certified(tally)
    assert tally.steps == 5 * (60 if mode == AutoresetMode.SAME_STEP else 60 - 60 // 8)


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS, ids=IDS)
def test_without_projection_the_same_checks_find_violations(env_id, kwargs):
    """The test above can fail: pumping energy into the unfiltered baseline raises V, and V
    falls slower than certified; the finite-difference check still holds (it checks the
    RMPflow algebra, which holds with or without the projection)."""
    kwargs = {**kwargs, "projection": False}
    single = run_single(env_id, kwargs, pump_policy, 100)
    vector = run_vector(env_id, kwargs, extreme_policy, 60)
    for tally in (single, vector):
        assert tally.v_rises > 10 and tally.rate_violations > 10
        assert tally.rate_check_failures > 10
        assert tally.fd_failures == 0 and tally.fd_checked > 0
        with pytest.raises(AssertionError, match="V rose"):
            assert_certified(tally)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    actions=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=5, max_size=40),
)
def test_arbitrary_action_sequences_keep_v_monotone(seed, actions):
    """Any sequence (values beyond [-1, 1] are clipped), from any sampled start."""
    env = gym.make("rmp_gym/GoalReaching2D-v0", nominal="spiral")
    env.reset(seed=seed)
    tally = Tally()
    for k, a in enumerate(actions):
        action = np.asarray(a, dtype=np.float32)
        pre = PreStep.capture(env.unwrapped.core, action)
        fd = pre.fd()
        _, _, term, trunc, info = env.step(action)
        tally.add(k, pre, {key: np.atleast_1d(value) for key, value in info.items()}, fd)
        if term or trunc:
            break
    assert_certified(tally)


# -- the simulator's batch handling behind the vector envs -----------------------------------
def test_chunked_integration_equals_one_batch():
    from rmp_gym.sim import Simulator
    from rmp_gym.tasks import MultiRobotGoalReaching, MultiRobotParams

    task = MultiRobotGoalReaching(batch=11, params=MultiRobotParams(num_robots=4))
    rng = np.random.default_rng(0)
    q, qd, goal = task.sample(rng, 11)
    task.set_goals(goal)
    qd = rng.uniform(-1, 1, qd.shape)
    action = rng.uniform(-1, 1, (11, 4, 2))
    whole = Simulator(task.tree, 0.05, task.clearance, chunk=64)
    parts = Simulator(task.tree, 0.05, task.clearance, chunk=4)
    a = whole.step(q, qd, 0.0, {"goal": action})
    b = parts.step(q, qd, 0.0, {"goal": action})
    for x, y in [
        (a.q, b.q),
        (a.qd, b.qd),
        (a.lyapunov_after, b.lyapunov_after),
        (a.start.vdot, b.start.vdot),
        (a.min_clearance, b.min_clearance),
        (a.start.leaves["goal"].clf.nominal, b.start.leaves["goal"].clf.nominal),
    ]:
        np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-14)
    np.testing.assert_array_equal(a.substeps, b.substeps)


def test_unfiltered_baseline_is_not_subdivided_to_the_depth_limit():
    """Without the projection V rises in continuous time; halving cannot help, so step
    control only watches clearance there (and the env stays fast)."""
    from rmp_gym.tasks import GoalReaching2D

    certified = GoalReaching2D(batch=4, projection=True)
    baseline = GoalReaching2D(batch=4, projection=False)
    assert certified.simulator.lyapunov_control and not baseline.simulator.lyapunov_control
    tally = run_vector(
        "rmp_gym/GoalReaching2D-v0", {"projection": False}, pump_policy, 40, num_envs=4
    )
    assert tally.v_rises > 0
    env = gym.make("rmp_gym/GoalReaching2D-v0", projection=False)
    _, info = env.reset(seed=0)
    for _ in range(40):
        _, _, _, _, info = env.step(pump_policy(None, info["velocity"], 2).astype(np.float32))
        assert info["substeps"] == 1


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [("rmp_gym/FormationPreservation-v0", {}), ("rmp_gym/MultiRobotGoalReaching-v0", {})],
    ids=["formation", "multi10"],
)
def test_robotarium_profile_virtual_step_is_certified(env_id, kwargs):
    """Under the Robotarium profile the tree's (virtual) step carries the certificate: its V,
    ``robotarium_virtual_lyapunov``, falls as certified by ``lyapunov_bound_integral``, and
    the analytic V̇ matches the finite difference; the executed V is outside the tree."""
    env = gym.make(env_id, dynamics="robotarium", **kwargs)
    core = env.unwrapped.core
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    tally = Tally()
    for k in range(40):
        action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
        pre = PreStep.capture(core, action)
        fd = pre.fd()
        _, _, term, trunc, info = env.step(action)
        info = {key: np.atleast_1d(value) for key, value in info.items()}
        check_cost(info, lyapunov_rose(pre.V, info["lyapunov"]), core.cost_margin)  # executed
        info["lyapunov"] = info["robotarium_virtual_lyapunov"]
        tally.add(k, pre, info, fd, cost=False)
        if term or trunc:
            env.reset()
    assert_certified(tally)
