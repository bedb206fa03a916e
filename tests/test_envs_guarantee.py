"""The certificate in the environments (docs/design.md §3.5): with the projection, V never rises by
more than 1e-9·max(1, |V|) in a step, ``lyapunov_rate ≤ lyapunov_rate_bound`` and nothing
collides, whatever the actions; without it the same checks find the violations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import rmp_gym  # noqa: F401

TOL = 1e-9
ENVS = [
    ("rmp_gym/GoalReaching2D-v0", {}),
    ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 4}),
    ("rmp_gym/FormationPreservation-v0", {}),
    ("rmp_gym/MultiRobotCrowd-v0", {"num_robots": 4}),
    ("rmp_gym/ClutteredGoalReaching2D-v0", {}),
]
IDS = ["2d", "multi4", "formation", "crowd4", "cluttered"]


def random_policy(rng, velocity, dim):
    return rng.uniform(-1, 1, dim)


def extreme_policy(rng, velocity, dim):
    return np.ones(dim)


def corner_policy(rng, velocity, dim):
    return rng.choice([-1.0, 1.0], dim)


def pump_policy(rng, velocity, dim):
    """Push along the goal robots' velocities: pumps energy in as fast as the action allows."""
    v = np.asarray(velocity, dtype=float).reshape(-1)[:dim]
    return v / (1e-9 + np.abs(v))


POLICIES = {
    "random": random_policy,
    "extreme": extreme_policy,
    "corners": corner_policy,
    "pump": pump_policy,
}


class Tally:
    """Counts certificate violations over consecutive steps of one episode stream."""

    def __init__(self):
        self.steps = self.v_rises = self.rate_violations = self.collisions = 0
        self.max_rise = 0.0

    def add(self, v_before, info):
        tol = TOL * np.maximum(1.0, np.abs(v_before))
        rise = np.asarray(info["lyapunov"]) - v_before
        self.steps += np.size(rise)
        self.v_rises += int(np.sum(rise > tol))
        self.max_rise = max(self.max_rise, float(np.max(rise - tol)))
        rate = np.asarray(info["lyapunov_rate"]) - np.asarray(info["lyapunov_rate_bound"])
        self.rate_violations += int(np.sum(rate > tol))
        self.collisions += int(np.sum(info["collision"]))
        assert np.all(np.asarray(info["cost"]) == np.asarray(info["collision"], dtype=float))


def run_single(env_id, kwargs, policy, steps, seed=0) -> Tally:
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    tally, dim = Tally(), env.action_space.shape[0]
    for _ in range(steps):
        v = info["lyapunov"]
        _, _, term, trunc, info = env.step(policy(rng, info["velocity"], dim).astype(np.float32))
        tally.add(v, info)
        if term or trunc:
            _, info = env.reset()
    env.close()
    return tally


TALLIED = (
    "lyapunov",
    "lyapunov_rate",
    "lyapunov_rate_bound",
    "collision",
    "cost",
    "min_clearance",
)


def step_info(info, done):
    """The step's own info per env (a finished env's is in ``final_info``: SAME_STEP)."""
    out = {k: np.array(info[k]) for k in TALLIED}
    if done.any():
        for k in out:
            out[k][done] = info["final_info"][k][done]
    return out


def run_vector(
    env_id, kwargs, policy, steps, num_envs=6, seed=0, mode=AutoresetMode.SAME_STEP
) -> Tally:
    env = gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=mode,
        **kwargs,
    )
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    tally, dim = Tally(), env.single_action_space.shape[0]
    done = np.zeros(num_envs, dtype=bool)
    for _ in range(steps):
        v = info["lyapunov"].copy()
        velocity = info["velocity"].reshape(num_envs, -1)
        actions = np.stack([policy(rng, velocity[i], dim) for i in range(num_envs)])
        _, _, term, trunc, info = env.step(actions.astype(np.float32))
        if mode == AutoresetMode.SAME_STEP:
            tally.add(v, step_info(info, term | trunc))
        elif not done.all():  # NEXT_STEP: an env that finished last step resets now
            tally.add(v[~done], {k: np.asarray(info[k])[~done] for k in TALLIED})
        done = term | trunc
    env.close()
    return tally


def assert_certified(tally: Tally):
    assert tally.v_rises == 0, f"V rose in {tally.v_rises} steps (by up to {tally.max_rise:g})"
    assert tally.rate_violations == 0
    assert tally.collisions == 0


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


def test_ten_robot_default_env_certificate_holds():
    assert_certified(
        run_vector("rmp_gym/MultiRobotGoalReaching-v0", {}, corner_policy, 60, num_envs=4)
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
    """The test above can fail: pumping energy into the unfiltered baseline raises V."""
    kwargs = {**kwargs, "projection": False}
    single = run_single(env_id, kwargs, pump_policy, 100)
    vector = run_vector(env_id, kwargs, extreme_policy, 60)
    for tally in (single, vector):
        assert tally.v_rises > 10 and tally.rate_violations > 10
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
    _, info = env.reset(seed=seed)
    tally = Tally()
    for a in actions:
        v = info["lyapunov"]
        _, _, term, trunc, info = env.step(np.asarray(a, dtype=np.float32))
        tally.add(v, info)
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
