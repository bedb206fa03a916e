"""The Gymnasium environments: registration, spaces, info contract (docs/design.md §3.4), checkers,
determinism, single env ≡ vector env of one, reset options and bad input (docs/design.md §3.6)."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode
from registry_cases import FULL_SIZE, REGISTERED

from rmp_gym.envs import INFO_KEYS, RMPVectorEnv
from rmp_gym.registry import ENVS as RECORDS
from rmp_gym.tasks import GoalReaching2DParams

ENVS = REGISTERED + FULL_SIZE
# documented shapes of the original environments: (positions, goal, observation size,
# action size); every other registered env is checked against its own spaces
DOCUMENTED = {
    "GoalReaching2D": ((2,), (2,), 9, 2),
    "MultiRobotGoalReaching": ((3, 2), (3, 2), 3 * 14 + 2, 6),
    "MultiRobotGoalReaching-default": ((10, 2), (10, 2), 10 * 22 + 2, 20),
    "FormationPreservation": ((5, 2), (2,), 29, 2),
}


def shapes(env, case_id):
    """``(positions, goal, observation size, action size)`` of one instance."""
    core = env.unwrapped.core
    derived = (
        core.position_shape,
        core.goal_shape,
        core.observation_space.shape[0],
        core.action_space.shape[0],
    )
    if case_id in DOCUMENTED:
        assert derived == DOCUMENTED[case_id]
    return derived


def state(env):
    core = env.unwrapped.core
    return (
        core.q.copy(),
        core.qd.copy(),
        core.t.copy(),
        core.V.copy(),
        core.steps.copy(),
        core.task.goal.copy(),
    )


def assert_same_state(a, b):
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


# -- registration ------------------------------------------------------------------------
def test_ids_are_registered_with_time_limits():
    assert {
        "rmp_gym/GoalReaching2D-v0",
        "rmp_gym/MultiRobotGoalReaching-v0",
        "rmp_gym/FormationPreservation-v0",
    } <= set(RECORDS)
    for env_id, record in RECORDS.items():
        spec = gym.spec(env_id)
        assert spec.max_episode_steps == record.max_episode_steps
        assert spec.vector_entry_point == record.vector_env
        assert spec.kwargs == dict(record.kwargs)


def test_importing_rmp_gym_is_light():
    code = (
        "import sys, rmp_gym, rmp_gym.wrappers; "
        "bad = [m for m in ('torch', 'stable_baselines3', 'matplotlib', 'rmp_gym.envs') "
        "if m in sys.modules]; print(bad); assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


# -- spaces and the info contract ----------------------------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_spaces_and_info_contract(env_id, kwargs, request):
    env = gym.make(env_id, **kwargs)
    pos_shape, goal_shape, obs_size, act_size = shapes(env, request.node.callspec.id)
    assert env.action_space == gym.spaces.Box(-1, 1, (act_size,), np.float32)
    assert env.observation_space.shape == (obs_size,)
    assert env.observation_space.dtype == np.float32
    obs, info = env.reset(seed=3)
    for _ in range(3):
        assert env.observation_space.contains(obs)
        assert list(info) == list(INFO_KEYS)
        assert info["position"].shape == info["velocity"].shape == pos_shape
        assert info["position"].dtype == np.float64
        assert info["nominal_force"].shape == info["projected_force"].shape == goal_shape
        for key in (
            "time",
            "lyapunov",
            "lyapunov_rate",
            "lyapunov_rate_bound",
            "min_clearance",
            "cost",
        ):
            assert type(info[key]) is float, key
        for key in ("clf_active", "collision", "is_success"):
            assert type(info[key]) is bool, key
        assert type(info["substeps"]) is int
        assert info["min_clearance"] > 0 and not info["collision"] and info["cost"] == 0.0
        assert info["lyapunov"] >= 0
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert type(reward) is float and type(term) is bool and type(trunc) is bool
        assert info["substeps"] >= 1
    assert info["time"] == pytest.approx(3 * env.unwrapped.core.dt)


def test_info_matches_the_state_and_the_task():
    env = gym.make("rmp_gym/GoalReaching2D-v0")
    obs, info = env.reset(
        seed=0, options={"start": [2.5, -3.2], "start_velocity": [-1, 1], "goal": [-3, 3]}
    )
    np.testing.assert_array_equal(info["position"], [2.5, -3.2])
    np.testing.assert_array_equal(info["velocity"], [-1, 1])
    np.testing.assert_allclose(obs[:2], [-5.5, 6.2], rtol=1e-6)
    task = env.unwrapped.task
    np.testing.assert_array_equal(task.goal[0, 0], [-3, 3])
    q, qd = np.array([[2.5, -3.2]]), np.array([[-1.0, 1.0]])
    assert info["lyapunov"] == pytest.approx(float(task.tree.lyapunov(q, qd)[0]), rel=1e-12)
    assert info["time"] == 0.0 and info["substeps"] == 0
    obs, reward, _, _, info = env.step(np.zeros(2, np.float32))
    assert info["lyapunov"] < float(task.tree.lyapunov(q, qd)[0])
    assert info["lyapunov_rate"] <= info["lyapunov_rate_bound"] + 1e-9
    # nominal and projected force agree unless the projection acted
    if not info["clf_active"]:
        np.testing.assert_allclose(info["nominal_force"], info["projected_force"])


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_gymnasium_checker_passes(env_id, kwargs, headless):
    """On a machine without a display: every declared render mode, ``"human"`` included,
    is made, reset and rendered by the checker."""
    env = gym.make(env_id, **kwargs)
    with warnings.catch_warnings():
        # the observation bounds are honestly infinite where the quantity is unbounded
        warnings.filterwarnings("ignore", message=".*Box observation space .*infinity")
        warnings.filterwarnings("ignore", message=".*needs a display")  # the fallback's
        check_env(env.unwrapped)


def test_gymnasium_checker_passes_on_a_headless_machine():
    """A fresh interpreter with ``MPLBACKEND=Agg`` and no display, as on a CI server, runs
    Gymnasium's checker on every registered id with nothing patched."""
    code = (
        "import warnings, gymnasium as gym, rmp_gym\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "from rmp_gym.registry import ENVS\n"
        "warnings.simplefilter('ignore')\n"
        "for r in ENVS.values():\n"
        "    check_env(gym.make(r.id, **r.test_kwargs).unwrapped)\n"
        "print('checked', len(ENVS))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "Agg"
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"checked {len(RECORDS)}"


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_sb3_checker_passes(env_id, kwargs, headless):
    """Needs the ``train`` extra (stable-baselines3); skipped with ``[test]`` alone."""
    env_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = gym.make(env_id, **kwargs)
    env_checker.check_env(env.unwrapped, warn=False)


# -- the vector envs -----------------------------------------------------------------------
@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_make_vec_gives_the_native_vector_env(env_id, kwargs, request):
    env = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)
    pos_shape, goal_shape, obs_size, act_size = shapes(env, request.node.callspec.id)
    assert isinstance(env.unwrapped, RMPVectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP  # Gymnasium's default
    assert env.unwrapped.max_episode_steps == RECORDS[env_id].max_episode_steps
    assert env.observation_space.shape == (3, obs_size)
    assert env.action_space.shape == (3, act_size)
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, obs_size) and obs.dtype == np.float32
    obs, reward, term, trunc, info = env.step(env.action_space.sample())
    assert reward.shape == term.shape == trunc.shape == (3,)
    for key in INFO_KEYS:
        assert info["_" + key].all()
        assert info[key].shape[0] == 3
    assert info["position"].shape == (3, *pos_shape)
    assert info["nominal_force"].shape == (3, *goal_shape)


def test_vector_env_truncates_itself_and_autoresets_in_the_same_step():
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0",
        num_envs=4,
        vectorization_mode="vector_entry_point",
        max_episode_steps=5,
        autoreset_mode=AutoresetMode.SAME_STEP,
    )
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, info = env.reset(seed=1)
    for k in range(5):
        obs, reward, term, trunc, info = env.step(np.zeros((4, 2), np.float32))
        done = term | trunc
        if k < 4:
            assert not trunc.any() and "final_obs" not in info
    assert trunc.all()
    assert info["_final_obs"].all() and info["_final_info"].all()
    final = info["final_info"]
    assert set(INFO_KEYS) <= set(final) and final["_lyapunov"].all()
    np.testing.assert_allclose(final["time"], 5 * 0.05)
    np.testing.assert_array_equal(info["time"], 0.0)  # the new episodes
    assert all(o.shape == (9,) for o in info["final_obs"])
    assert not np.array_equal(np.stack(info["final_obs"]), obs)
    assert done.all()


def test_vector_partial_reset_with_mask():
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0", num_envs=3, vectorization_mode="vector_entry_point"
    )
    env.reset(seed=0)
    env.step(np.zeros((3, 2), np.float32))
    before = state(env)
    mask = np.array([False, True, False])
    obs, info = env.reset(options={"reset_mask": mask, "start": [1.0, 4.0]})
    after = state(env)
    np.testing.assert_array_equal(info["_lyapunov"], mask)
    np.testing.assert_array_equal(after[0][1], [1.0, 4.0])
    for i in (0, 2):
        for x, y in zip(before, after):
            np.testing.assert_array_equal(x[i], y[i])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_single_env_matches_vector_env_of_one(mode):
    """Step by step, through truncations and autoresets: obs, reward, flags and every info
    value (a single env reset where the vector env autoresets)."""
    for param in REGISTERED:
        env_id, kwargs = param.values
        single = gym.make(env_id, max_episode_steps=12, **kwargs)
        vector = gym.make_vec(
            env_id,
            num_envs=1,
            vectorization_mode="vector_entry_point",
            max_episode_steps=12,
            autoreset_mode=mode,
            **kwargs,
        )
        obs_a, info_a = single.reset(seed=5)
        obs_b, info_b = vector.reset(seed=5)
        rng = np.random.default_rng(0)

        def same_info(a, b, i=0):
            for key in INFO_KEYS:
                assert data_equivalence(np.asarray(a[key]), np.asarray(b[key][i])), key

        np.testing.assert_array_equal(obs_a, obs_b[0])
        same_info(info_a, info_b)
        done = False
        for _ in range(30):
            action = rng.uniform(-1.2, 1.2, single.action_space.shape).astype(np.float32)
            obs_b, rew_b, term_b, trunc_b, info_b = vector.step(action[None])
            if done and mode == AutoresetMode.NEXT_STEP:  # this step resets, ignoring action
                obs_a, info_a = single.reset()
                rew_a, term_a, trunc_a = 0.0, False, False
            else:
                obs_a, rew_a, term_a, trunc_a, info_a = single.step(action)
            assert rew_a == rew_b[0] and term_a == term_b[0] and trunc_a == trunc_b[0]
            done = term_a or trunc_a
            if done and mode == AutoresetMode.SAME_STEP:
                np.testing.assert_array_equal(obs_a, info_b["final_obs"][0])
                same_info(info_a, info_b["final_info"])
                obs_a, info_a = single.reset()
            np.testing.assert_array_equal(obs_a, obs_b[0])
            same_info(info_a, info_b)
        assert ("final_obs" in info_b) == (done and mode == AutoresetMode.SAME_STEP)


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_same_seed_same_episode(env_id, kwargs):
    def episode(make):
        env = make()
        obs, _ = env.reset(seed=42)
        rng = np.random.default_rng(1)
        out = [obs]
        for _ in range(10):
            a = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            out.append(env.step(a)[0])
        return np.stack(out)

    def single():
        return gym.make(env_id, **kwargs)

    def vector():
        return gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", **kwargs)

    np.testing.assert_array_equal(episode(single), episode(single))
    np.testing.assert_array_equal(episode(vector), episode(vector))
    env = single()
    a, _ = env.reset(seed=1)
    b, _ = env.reset(seed=2)
    assert not np.array_equal(a, b)


def test_random_starts_and_goals_vary_and_options_override():
    env = gym.make("rmp_gym/MultiRobotGoalReaching-v0", num_robots=4)
    _, a = env.reset(seed=0)
    _, b = env.reset()
    assert not np.allclose(a["position"], b["position"])
    start = 5 * np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    _, info = env.reset(options={"start": start})
    np.testing.assert_array_equal(info["position"], start)
    np.testing.assert_array_equal(env.unwrapped.task.goal[0], -start)  # antipodes
    goal = start[::-1] * 1.5
    _, info = env.reset(options={"start": start, "goal": goal})
    np.testing.assert_array_equal(env.unwrapped.task.goal[0], goal)


def test_fixed_goal_kwarg():
    env = gym.make("rmp_gym/FormationPreservation-v0", goal=(0.5, -0.4))
    for seed in range(3):
        env.reset(seed=seed)
        np.testing.assert_array_equal(env.unwrapped.task.goal[0, 0], [0.5, -0.4])


def test_success_terminates():
    env = gym.make("rmp_gym/GoalReaching2D-v0", nominal="gds")
    env.reset(seed=0, options={"start": [2.5, -3.2], "start_velocity": [-1, 1], "goal": [-3, 3]})
    for _ in range(800):
        _, reward, term, trunc, info = env.step(np.zeros(2, np.float32))
        if term or trunc:
            break
    assert term and not trunc and info["is_success"]
    assert reward > 1.0  # the success bonus
    assert np.linalg.norm(info["position"] - [-3, 3]) <= 0.1


# -- bad input (docs/design.md §3.6) ------------------------------------------------------
@pytest.mark.parametrize("make", ["single", "vector"])
def test_non_finite_or_misshapen_actions_raise_and_leave_the_state(make):
    if make == "single":
        env, shape = gym.make("rmp_gym/MultiRobotGoalReaching-v0", num_robots=3), (6,)
    else:
        env = gym.make_vec(
            "rmp_gym/MultiRobotGoalReaching-v0",
            num_envs=2,
            num_robots=3,
            vectorization_mode="vector_entry_point",
        )
        shape = (2, 6)
    env.reset(seed=0)
    env.step(np.zeros(shape, np.float32))
    before = state(env)
    for bad in (np.full(shape, np.nan), np.full(shape, np.inf)):
        bad = bad.astype(np.float32)
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)
        assert_same_state(before, state(env))
    one_nan = np.zeros(shape, np.float32)
    one_nan.flat[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        env.step(one_nan)
    for bad in (np.zeros((7,)), np.zeros((1, *shape)), np.zeros(()), "left"):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
        assert_same_state(before, state(env))
    env.step(np.full(shape, 7.0, np.float32))  # clipped, not rejected


def test_clipping_equals_the_saturated_action():
    a = gym.make("rmp_gym/GoalReaching2D-v0")
    b = gym.make("rmp_gym/GoalReaching2D-v0")
    a.reset(seed=0)
    b.reset(seed=0)
    oa = a.step(np.array([5.0, -3.0], np.float32))[0]
    ob = b.step(np.array([1.0, -1.0], np.float32))[0]
    np.testing.assert_array_equal(oa, ob)


@pytest.mark.parametrize(
    ("env_id", "kwargs", "match"),
    [
        ("rmp_gym/GoalReaching2D-v0", {"nominal": "lqr"}, "unknown nominal"),
        ("rmp_gym/GoalReaching2D-v0", {"nominal": None}, "unknown nominal"),
        ("rmp_gym/GoalReaching2D-v0", {"dt": 0.0}, "dt"),
        ("rmp_gym/GoalReaching2D-v0", {"dt": -0.05}, "dt"),
        ("rmp_gym/GoalReaching2D-v0", {"dt": float("nan")}, "dt"),
        ("rmp_gym/GoalReaching2D-v0", {"action_scale": 0}, "action_scale"),
        ("rmp_gym/GoalReaching2D-v0", {"action_scale": -1.0}, "action_scale"),
        ("rmp_gym/GoalReaching2D-v0", {"action_scale": "big"}, "action_scale"),
        ("rmp_gym/GoalReaching2D-v0", {"projection": "yes"}, "projection"),
        ("rmp_gym/GoalReaching2D-v0", {"goal": (0.0, 0.5)}, "goal is inside"),
        (
            "rmp_gym/GoalReaching2D-v0",
            {"params": GoalReaching2DParams(goal=(0.2, 0.1))},
            "goal is inside",
        ),
        ("rmp_gym/GoalReaching2D-v0", {"render_mode": "ansi"}, "render_mode"),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 1}, "num_robots"),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 0}, "num_robots"),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 2.5}, "num_robots"),
        (
            "rmp_gym/MultiRobotGoalReaching-v0",
            {"num_robots": 3, "num_neighbors": 3},
            "num_neighbors",
        ),
        ("rmp_gym/FormationPreservation-v0", {"dt": 0}, "dt"),
        ("rmp_gym/FormationPreservation-v0", {"goal": (0.0, 0.0, 1.0)}, "goal"),
    ],
)
@pytest.mark.filterwarnings("ignore:.*render_mode:UserWarning")
def test_bad_constructor_arguments_raise_at_make_time(env_id, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, **kwargs)
    with pytest.raises(ValueError, match=match):
        gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", **kwargs)


@pytest.mark.parametrize(
    ("env_id", "kwargs", "options", "match"),
    [
        ("rmp_gym/GoalReaching2D-v0", {}, {"start": [0.3, -0.2]}, "inside"),
        ("rmp_gym/GoalReaching2D-v0", {}, {"start": [1.0, 0.0]}, "inside"),
        ("rmp_gym/GoalReaching2D-v0", {}, {"start": [np.nan, 2.0]}, "finite"),
        ("rmp_gym/GoalReaching2D-v0", {}, {"start_velocity": [np.inf, 0.0]}, "finite"),
        ("rmp_gym/GoalReaching2D-v0", {}, {"start": [1.0, 2.0, 3.0]}, "shape"),
        ("rmp_gym/GoalReaching2D-v0", {}, {"goal": [0.0, 0.0]}, "goal is inside"),
        ("rmp_gym/GoalReaching2D-v0", {}, {"stat": [3.0, 3.0]}, "unknown reset option"),
        (
            "rmp_gym/MultiRobotGoalReaching-v0",
            {"num_robots": 3},
            {"start": [[0.0, 0.0], [0.5, 0.0], [5.0, 5.0]]},
            "overlap",
        ),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 3}, {"goal": [1.0, 2.0]}, "shape"),
        ("rmp_gym/FormationPreservation-v0", {}, {"start": np.zeros((5, 2))}, "overlap"),
    ],
)
def test_bad_reset_options_raise_and_leave_the_state(env_id, kwargs, options, match):
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.step(env.action_space.sample())
    before = state(env)
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)
    assert_same_state(before, state(env))
    env.step(env.action_space.sample())  # still usable


def test_step_before_reset_is_an_error():
    env = gym.make("rmp_gym/GoalReaching2D-v0").unwrapped
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
