"""Property-based fuzzing of what a user can pass (docs/design.md §3.6): random valid keyword
sets and reset options keep the certificate over a short rollout of adversarial actions;
random invalid keywords, reset options and actions raise ``ValueError`` and leave the env as it
was (its previous episode still steps, with a finite state).  Bounded examples, no deadline:
about a minute on two cores."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from certificate_checks import POLICIES, PreStep, Tally
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from registry_cases import REGISTERED

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.tasks.base import max_action_scale

ENVS = {
    "rmp_gym/GoalReaching2D-v0": {},
    "rmp_gym/MultiRobotGoalReaching-v0": {"num_robots": 3},
    "rmp_gym/FormationPreservation-v0": {},
    "rmp_gym/MultiRobotCrowd-v0": {"num_robots": 4},
    "rmp_gym/ClutteredGoalReaching2D-v0": {"num_obstacles": 3},
}
#: Rollout length of a valid example (steps), and the examples per property.
STEPS, EXAMPLES = 10, 10
SETTINGS = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
ADVERSARIAL = ("corners", "extreme", "pump")


@st.composite
def valid_keywords(draw):
    """An env id and keywords of its accepted range: any nominal, ``dt`` and ``action_scale``
    up to the bound at that ``dt``, a steering gain."""
    env_id = draw(st.sampled_from(list(ENVS)))
    default = gym.make(env_id, **ENVS[env_id]).unwrapped.core.params.control
    dt = default.dt * draw(st.sampled_from([0.5, 1.0, 2.0]))
    bound = max_action_scale(dt, default.v_ref, default.max_depth)
    scale = float(np.exp(draw(st.floats(np.log(1e-2 * bound), np.log(bound)))))
    kwargs = {
        **ENVS[env_id],
        "nominal": draw(st.sampled_from(["potential", "spiral", "sinusoidal", "gds"])),
        "dt": dt,
        "action_scale": scale,
        "steer_gain": draw(st.sampled_from([0.0, 3.0, 1e6])),
    }
    return env_id, kwargs


def certify(env, policy, rng, steps=STEPS) -> Tally:
    """A rollout of ``policy`` with V, the rate bound and collisions tallied per step."""
    core, tally = env.unwrapped.core, Tally()
    info = {"velocity": core.qd[0]}
    dim = env.action_space.shape[0]
    for k in range(steps):
        action = policy(rng, info["velocity"], dim).astype(np.float32)
        pre = PreStep.capture(core, action)
        _, _, term, _, info = env.step(action)
        tally.add(k, pre, {key: np.atleast_1d(v) for key, v in info.items()}, refine=False)
        if term:
            env.reset()
    return tally


@SETTINGS
@given(
    case=valid_keywords(),
    policy=st.sampled_from(ADVERSARIAL),
    seed=st.integers(0, 2**16),
    speed=st.sampled_from([0.0, 1.0, 30.0]),
)
def test_valid_keywords_and_options_keep_the_certificate(case, policy, seed, speed):
    env_id, kwargs = case
    env = gym.make(env_id, **kwargs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    core = env.unwrapped.core
    shape = (1, *core.position_shape)
    velocity = speed * rng.uniform(-1, 1, shape)[0]
    env.reset(options={"start": core.q.reshape(shape)[0], "start_velocity": velocity})
    tally = certify(env, POLICIES[policy], rng)
    assert tally.v_rises == 0, (kwargs, policy, tally.max_rise)
    assert tally.rate_violations == 0 and tally.collisions == 0, (kwargs, policy)


def bad_values(shape):
    """Values that no reset option of this shape accepts."""
    size = int(np.prod(shape))
    finite = st.floats(-5, 5)
    return st.one_of(
        st.sampled_from([np.nan, np.inf, -np.inf, 1e7, -1e150, 1e300]).map(
            lambda v: np.full(shape, v)
        ),
        st.lists(finite, min_size=size + 1, max_size=size + 3).map(np.array),  # wrong shape
        st.just(np.full(shape, 1 + 1j)),
        st.just(np.full(shape, None, dtype=object)),
        st.just("start"),
    )


def snapshot(core) -> list:
    return [a.copy() for a in (core.q, core.qd, core.t, core.V, core.task.goal, core.steps)]


@SETTINGS
@given(
    env_id=st.sampled_from(list(ENVS)),
    key=st.sampled_from(["start", "start_velocity", "goal"]),
    data=st.data(),
)
def test_invalid_reset_options_raise_and_leave_the_env_untouched(env_id, key, data):
    env = gym.make(env_id, **ENVS[env_id])
    core = env.unwrapped.core
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, np.float32))
    before = snapshot(core)
    value = data.draw(bad_values(core.option_shape(key)))
    with pytest.raises(ValueError, match=key):
        env.reset(options={key: value})
    for a, b in zip(before, snapshot(core)):
        np.testing.assert_array_equal(a, b)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert np.isfinite(info["lyapunov"]) and info["time"] == pytest.approx(2 * core.dt)


BAD_KEYWORDS = st.one_of(
    st.tuples(
        st.sampled_from(["action_scale", "dt", "steer_gain"]),
        st.sampled_from([-1.0, np.nan, np.inf, "5", True, 1 + 1j]),
    ),
    st.tuples(st.just("action_scale"), st.floats(1.01, 1e6).map(lambda f: f * 1024)),
    st.tuples(st.sampled_from(["nomnal", "acton_scale", "num_robot"]), st.just(1)),
    st.tuples(st.just("nominal"), st.sampled_from(["potentail", 3, None])),
)


@SETTINGS
@given(env_id=st.sampled_from(list(ENVS)), bad=BAD_KEYWORDS)
def test_invalid_keywords_raise_at_construction(env_id, bad):
    key, value = bad
    with pytest.raises(ValueError, match=key if key != "num_robot" else "unknown keyword"):
        gym.make(env_id, **ENVS[env_id], **{key: value})


@SETTINGS
@given(
    env_id=st.sampled_from(list(ENVS)),
    action=st.sampled_from(
        [np.array([1 + 1j, 0]), np.array([None, 0.0], dtype=object), ["a", "b"], [np.nan] * 2]
    ),
)
def test_invalid_actions_raise_and_leave_the_env_untouched(env_id, action):
    env = gym.make(env_id, **ENVS[env_id])
    core = env.unwrapped.core
    env.reset(seed=0)
    before = snapshot(core)
    full = np.resize(np.asarray(action, dtype=object), env.action_space.shape)
    with pytest.raises(ValueError, match="action"):
        env.step(full.astype(np.asarray(action).dtype))
    for a, b in zip(before, snapshot(core)):
        np.testing.assert_array_equal(a, b)


# -- the reproductions ------------------------------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs"), REGISTERED)
def test_action_scale_beyond_its_bound_raises_at_construction(env_id, kwargs):
    """``action_scale = 1e4`` (which raised V in the audit) and just past the bound raise,
    stating the bound; the bound itself builds."""
    c = gym.make(env_id, **kwargs).unwrapped.core.params.control
    bound = max_action_scale(c.dt, c.v_ref, c.max_depth)
    assert bound < 1e4
    for scale in (1e4, 1.001 * bound):
        with pytest.raises(ValueError, match=f"action_scale must be at most {bound:.4g}"):
            gym.make(env_id, **kwargs, action_scale=scale)
    assert gym.make(env_id, **kwargs, action_scale=bound).unwrapped.core.params.control


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"start_velocity": (1e150, 1e150)}, "below 1e"),
        ({"start_velocity": (1e10, 1e10)}, "below 1e"),
        ({"start": (np.nan, 0.0)}, "finite"),
        ({"goal": (1 + 1j, 0.0)}, "real numbers"),
    ],
)
def test_a_failed_reset_leaves_the_previous_episode_stepping(options, message):
    env = gym.make("rmp_gym/GoalReaching2D-v0")
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
    core = env.unwrapped.core
    before = snapshot(core)
    with pytest.raises(ValueError, match=f"{list(options)[0]}.*{message}|{message}"):
        env.reset(options=options)
    for a, b in zip(before, snapshot(core)):
        np.testing.assert_array_equal(a, b)
    for _ in range(3):
        _, _, _, _, info = env.step(np.ones(2, np.float32))
    assert np.isfinite(info["position"]).all() and np.isfinite(info["lyapunov"])
    assert info["time"] == pytest.approx(4 * core.dt)


def test_a_start_where_the_metric_is_singular_raises_before_anything_changes():
    """Two robots 1e-13 clear of each other: the collision leaf's metric overwhelms the rest
    and the root metric is singular to round-off."""
    env = gym.make("rmp_gym/MultiRobotGoalReaching-v0", num_robots=3)
    env.reset(seed=0)
    core = env.unwrapped.core
    start = core.q.reshape(3, 2).copy()
    start[1] = start[0] + [1.0 + 1e-13, 0.0]
    before = snapshot(core)
    with pytest.raises(ValueError, match=r"\['start'\].*outside the tree's domain"):
        env.reset(options={"start": start})
    for a, b in zip(before, snapshot(core)):
        np.testing.assert_array_equal(a, b)


def test_an_all_false_reset_mask_is_a_no_op():
    env = gym.make_vec("rmp_gym/ClutteredGoalReaching2D-v0", num_envs=3, num_obstacles=3)
    env.reset(seed=0)
    core = env.unwrapped.core
    before = snapshot(core) + [core.task.obstacles.copy()]
    obs, info = env.reset(seed=5, options={"reset_mask": np.zeros(3, bool)})
    assert info == {} and obs.shape == (3, *env.single_observation_space.shape)
    for a, b in zip(before, snapshot(core) + [core.task.obstacles]):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="unknown reset options"):
        env.reset(options={"reset_mask": np.zeros(3, bool), "strat": (0, 0)})


def test_a_crowd_the_ring_cannot_hold_raises_at_construction_with_the_range():
    with pytest.raises(ValueError, match="num_robots=40 .* 2 to 20"):
        gym.make("rmp_gym/MultiRobotCrowd-v0", num_robots=40)
    env = gym.make("rmp_gym/MultiRobotCrowd-v0", num_robots=20)
    for seed in range(5):
        env.reset(seed=seed)


def test_obstacles_the_arena_cannot_hold_raise_at_construction_with_the_range():
    with pytest.raises(ValueError, match="num_obstacles=40 do not fit .* 1 to 1[0-9]"):
        gym.make("rmp_gym/ClutteredGoalReaching2D-v0", num_obstacles=40)


def test_an_unknown_keyword_names_the_env_and_the_accepted_ones():
    with pytest.raises(ValueError, match=r"rmp_gym/GoalReaching2D-v0: .*\['nomnal'\].*'nominal'"):
        gym.make("rmp_gym/GoalReaching2D-v0", nomnal="gds")
    with pytest.raises(ValueError, match=r"MultiRobotCrowd-v0: .*'num_neighbors', 'num_robots'"):
        gym.make_vec("rmp_gym/MultiRobotCrowd-v0", num_envs=2, num_robot=4)


def test_the_bound_applies_at_the_dt_given_with_it():
    """``action_scale`` and ``dt`` given together: the bound is that of the given ``dt``."""
    bound = max_action_scale(0.025, 1.0, 8)
    env = gym.make("rmp_gym/GoalReaching2D-v0", dt=0.025, action_scale=0.9 * bound)
    assert env.unwrapped.core.params.control.action_scale == 0.9 * bound
    with pytest.raises(ValueError, match=f"at most {bound / 4:.4g} at dt = 0.1 s"):
        gym.make("rmp_gym/GoalReaching2D-v0", dt=0.1, action_scale=0.9 * bound)


@pytest.mark.parametrize(("env_id", "kwargs"), REGISTERED)
def test_a_failed_reset_draws_nothing(env_id, kwargs):
    """After a reset that raised, the next reset draws the episode an env that never saw the
    failed one draws: the generator was put back."""
    envs = [gym.make(env_id, **kwargs) for _ in range(2)]
    for env in envs:
        env.reset(seed=3)
    bad = np.full(envs[0].unwrapped.core.option_shape("start_velocity"), 1e9)
    with pytest.raises(ValueError, match="start_velocity"):
        envs[0].reset(options={"start_velocity": bad})
    a, b = (env.reset()[1]["position"] for env in envs)
    np.testing.assert_array_equal(a, b)
