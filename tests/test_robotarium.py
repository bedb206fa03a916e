"""The Robotarium profile: the unicycle maps, the limits, the testbed's acceptance checks, the
profile in the environments, its honest certificate, the testbed's barrier certificate, the
numpy export of a learned policy and the exported controller against a stand-in testbed."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.envs.core import INFO_KEYS
from rmp_gym.robotarium import (
    ROBOTARIUM_INFO_KEYS,
    Robotarium,
    RobotariumController,
    RobotariumParams,
    UniBarrierCertificate,
    velocity_command,
)
from rmp_gym.robotarium.checks import increments
from rmp_gym.robotarium.controller import (
    FORMATION_ID,
    MULTI_ROBOT_ID,
    START_MARGIN,
    build_task,
    formation_start,
)
from rmp_gym.robotarium.dynamics import arena_walls, with_arena
from rmp_gym.robotarium.kinematics import (
    look_ahead_point,
    si_to_uni,
    threshold_wheels,
    uni_to_si,
    uni_to_wheels,
    unicycle_step,
    wheels_to_uni,
)
from rmp_gym.sim import lyapunov_rose
from rmp_gym.tasks.base import all_pairs
from rmp_gym.tasks.multi_robot import robotarium_params


def needs_train_extra(*modules):
    """Skip unless the ``train`` extra's ``modules`` are installed (``[test]`` alone lacks
    them)."""
    for module in modules:
        pytest.importorskip(module)


ROOT = Path(__file__).resolve().parents[1]
P = RobotariumParams()
D = P.look_ahead


def random_poses(rng, shape):
    xy = rng.uniform(-1.0, 1.0, shape + (2,))
    return np.concatenate([xy, rng.uniform(-np.pi, np.pi, shape + (1,))], axis=-1)


def unicycle_flow(poses, vw):
    """The continuous unicycle's ``(ẋ, ẏ, θ̇)``."""
    th = poses[..., 2]
    return np.stack([vw[..., 0] * np.cos(th), vw[..., 0] * np.sin(th), vw[..., 1]], axis=-1)


def wheels_by_testbed(vw):
    """The testbed's own formula for the wheel speeds ``(2, N)`` of commands ``(2, N)``."""
    r, ell = P.wheel_radius, P.base_length
    return np.vstack(
        [(1 / (2 * r)) * (2 * vw[0] - ell * vw[1]), (1 / (2 * r)) * (2 * vw[0] + ell * vw[1])]
    )


# --- the maps -------------------------------------------------------------------------------


def test_look_ahead_velocity_is_the_inverse_map_by_finite_differences():
    """d/dt of the look-ahead point along the unicycle's motion is ``uni_to_si``, and the
    command ``si_to_uni(ṗ)`` moves the point at exactly ``ṗ`` (central differences)."""
    rng = np.random.default_rng(0)
    poses = random_poses(rng, (200,))
    vw = rng.uniform(-1, 1, (200, 2)) * [0.2, 4.0]
    h = 1e-6
    flow = unicycle_flow(poses, vw)
    fd = (look_ahead_point(poses + h * flow, D) - look_ahead_point(poses - h * flow, D)) / (2 * h)
    np.testing.assert_allclose(uni_to_si(vw, poses[:, 2], D), fd, atol=1e-8)
    pdot = rng.uniform(-0.3, 0.3, (200, 2))
    cmd = si_to_uni(pdot, poses[:, 2], D)
    flow = unicycle_flow(poses, cmd)
    fd = (look_ahead_point(poses + h * flow, D) - look_ahead_point(poses - h * flow, D)) / (2 * h)
    np.testing.assert_allclose(fd, pdot, atol=1e-8)
    np.testing.assert_allclose(uni_to_si(cmd, poses[:, 2], D), pdot, atol=1e-14)


def test_wheel_maps_are_inverse_and_match_the_testbed():
    rng = np.random.default_rng(1)
    vw = rng.uniform(-1, 1, (100, 2)) * [0.3, 6.0]
    wheels = uni_to_wheels(vw, P)
    np.testing.assert_allclose(wheels, wheels_by_testbed(vw.T).T, rtol=1e-14)
    np.testing.assert_allclose(wheels_to_uni(wheels, P), vw, atol=1e-14)
    assert P.max_wheel_speed == pytest.approx(12.5)
    assert P.max_turn_rate == pytest.approx(3.636, abs=1e-3)
    # spinning on the spot at the turn-rate limit puts both wheels at their limit
    np.testing.assert_allclose(np.abs(uni_to_wheels(np.array([0.0, P.max_turn_rate]), P)), 12.5)


def test_forward_euler_is_the_testbeds():
    poses = np.array([[0.1, -0.2, 3.1]])
    vw = np.array([[0.2, 2.0]])
    new = unicycle_step(poses, vw, P.dt)
    expect_th = 3.1 + P.dt * 2.0 - 2 * np.pi  # wrapped
    np.testing.assert_allclose(
        new, [[0.1 + P.dt * 0.2 * np.cos(3.1), -0.2 + P.dt * 0.2 * np.sin(3.1), expect_th]]
    )


# --- the limits -----------------------------------------------------------------------------


def test_limits_are_never_exceeded_by_a_command():
    """Whatever velocity the tree asks for, the command keeps both wheels within the limit
    (by the testbed's own formula), the point's speed within 0.2 m/s, and the direction."""
    rng = np.random.default_rng(2)
    poses = random_poses(rng, (500, 5))
    want = rng.standard_normal((500, 5, 2)) * rng.choice([0.01, 0.1, 1.0, 100.0], (500, 5, 1))
    cmd = velocity_command(poses, want, P)
    flat = cmd.vw.reshape(-1, 2).T
    assert np.abs(wheels_by_testbed(flat)).max() <= P.max_wheel_speed
    assert np.linalg.norm(cmd.pdot, axis=-1).max() <= P.max_speed * (1 + 1e-12)
    cos = np.einsum("bni,bni->bn", cmd.pdot, want) / (
        np.linalg.norm(cmd.pdot, axis=-1) * np.linalg.norm(want, axis=-1)
    )
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    # a slow enough request passes untouched; the caps are reported where they bound
    slow = 0.01 * want / np.linalg.norm(want, axis=-1, keepdims=True)
    small = velocity_command(poses, slow, P)
    np.testing.assert_allclose(small.pdot, slow, atol=1e-15)
    assert not small.speed_capped.any() and not small.wheel_capped.any()
    assert cmd.speed_capped.any() and cmd.wheel_capped.any()
    # the testbed's clipping is then a no-op
    np.testing.assert_allclose(threshold_wheels(cmd.vw, P), cmd.vw, atol=1e-15)


# --- the acceptance checks ------------------------------------------------------------------


def test_acceptance_counts_on_constructed_violations():
    pairs = all_pairs(4)
    facing = np.zeros(4)
    # robots 0, 1 outside (one count for the step); 2, 3 colliders 0.13 m apart (one pair)
    poses = np.array([[1.61, 0.0, 0.0], [0.0, -1.2, 0.0], [0.0, 0.0, 0.0], [0.13, 0.0, 0.0]])
    poses[:, 2] = facing
    vw = np.zeros((4, 2))
    c = increments(poses[None], vw[None], pairs, P)
    assert c["outside_arena"][0] == 1 and c["too_close"][0] == 1 and c["actuator_limit"][0] == 0
    # colliders sit 0.025 m ahead: facing each other the same poses are closer still,
    # facing away 0.18 m apart they are not too close
    away = poses.copy()
    away[2, 2], away[3] = np.pi, [0.13, 0.0, 0.0]
    assert increments(away[None], vw[None], pairs, P)["too_close"][0] == 0
    # three robots in a tight triangle: three pairs
    tri = np.array([[0, 0, 0], [0.1, 0, 0], [0.05, 0.08, 0], [1.0, 0.5, 0]], dtype=float)
    assert increments(tri[None], vw[None], pairs, P)["too_close"][0] == 3
    # one wheel just above its limit trips the actuator check
    over = vw.copy()
    over[1] = [0.2 * (1 + 1e-6), 0.0]
    assert increments(tri[None], over[None], pairs, P)["actuator_limit"][0] == 1
    over[1] = [0.2, 0.0]  # exactly at the limit: fine
    assert increments(tri[None], over[None], pairs, P)["actuator_limit"][0] == 0


def test_stand_in_testbed_counts_clips_and_enforces_the_call_order():
    x0 = np.array([[1.62, 0.0, 0.3], [0.0, 0.0, 0.5], [0.10, 0.0, 0.0]]).T
    r = Robotarium(number_of_robots=3, initial_conditions=x0, skip_initialization=True)
    for _ in range(2):
        x = r.get_poses()
        r.set_velocities(np.arange(3), np.array([[0.5, 0.0], [0.0, 0.0], [0.0, 0.0]]).T)
        r.step()
    assert r.errors == {
        "robots_outside_boundaries": 2,
        "robots_too_close": 2,
        "exceeded_actuator_limits": 2,
    }
    # the wheels were clipped: robot 0 moved 0.2 m/s for two periods
    np.testing.assert_allclose(r.get_poses()[0, 0] - x[0, 0], P.dt * 0.2 * np.cos(0.3), rtol=1e-12)
    with pytest.raises(RuntimeError):
        r.get_poses()
    assert r.debug()["robots_too_close"] == 2


# --- the profile in the environments ---------------------------------------------------------


def make(env_id, **kw):
    if env_id == MULTI_ROBOT_ID:
        kw.setdefault("num_robots", 3)
    return gym.make(env_id, dynamics="robotarium", **kw)


@pytest.mark.parametrize("env_id", [FORMATION_ID, MULTI_ROBOT_ID])
def test_profile_info_and_honest_certificate(env_id):
    """The virtual step keeps the certificate; V of the executed motion may rise, and every
    step says whether it did; no command exceeds a limit; the tree's configuration is the
    look-ahead points of the poses."""
    env = make(env_id, nominal="potential")
    rng = np.random.default_rng(3)
    options = None
    if env_id == FORMATION_ID:  # a long leg across the arena, the robots facing every way
        start = env.unwrapped.task.polygon((0.9, 0.3), 0.3)
        heading = [2.59, 0.67, 1.44, 0.27, 2.73]
        options = {"start": start, "goal": [[-1.2, -0.5]], "heading": heading}
    obs, info = env.reset(seed=0, options=options)
    assert tuple(info) == INFO_KEYS + ROBOTARIUM_INFO_KEYS
    v, rises, capped = info["lyapunov"], 0, 0
    for _ in range(600):
        obs, _, term, trunc, info = env.step(rng.uniform(-1, 1, env.action_space.shape))
        assert info["robotarium_virtual_lyapunov"] <= v + 1e-9 * max(1.0, abs(v))
        assert info["lyapunov_rate"] <= info["lyapunov_rate_bound"] + 1e-9 * max(1.0, abs(v))
        assert info["robotarium_lyapunov_rise"] == bool(lyapunov_rose(v, info["lyapunov"]))
        assert info["robotarium_actuator_limit"] == 0
        vw = info["robotarium_command"].T
        assert np.abs(wheels_by_testbed(vw)).max() <= P.max_wheel_speed
        np.testing.assert_allclose(
            look_ahead_point(info["robotarium_pose"], D), info["position"], atol=1e-15
        )
        rises += info["robotarium_lyapunov_rise"]
        capped += info["robotarium_wheel_capped"] + info["robotarium_speed_capped"]
        v = info["lyapunov"]
        if term or trunc:
            break
    # random headings at the start: the robots turn and the wheel limit binds; in the
    # formation V then rises in some steps (counted, not forbidden)
    assert capped > 0
    assert rises > 0 or env_id == MULTI_ROBOT_ID


def test_default_dynamics_keep_the_plain_info():
    env = gym.make(FORMATION_ID)
    _, info = env.reset(seed=0)
    assert tuple(info) == INFO_KEYS
    with pytest.raises(ValueError, match="heading"):
        env.reset(options={"heading": np.zeros(5)})


@pytest.mark.parametrize(
    "env_id, kwargs, match",
    [
        (FORMATION_ID, {"dynamics": "unicycle"}, "dynamics"),
        ("rmp_gym/GoalReaching2D-v0", {"dynamics": "robotarium"}, "Robotarium"),
        (FORMATION_ID, {"dynamics": "robotarium", "dt": 0.05}, "0.033"),
    ],
)
def test_bad_profile_arguments_raise(env_id, kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(env_id, **kwargs)


def test_heading_option_and_metre_scale_team():
    env = make(MULTI_ROBOT_ID)
    task = env.unwrapped.task
    assert task.params == with_arena(robotarium_params(3))
    assert task.params.walls == arena_walls(P)
    start = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5]])
    _, info = env.reset(options={"start": start, "heading": [0.0, np.pi / 2, -1.0]})
    np.testing.assert_allclose(info["robotarium_pose"][:, 2], [0.0, np.pi / 2, -1.0])
    np.testing.assert_allclose(info["position"], start)
    np.testing.assert_allclose(task.goal[0], -start)


def test_vector_env_of_one_is_the_single_env():
    single = make(FORMATION_ID, nominal="spiral")
    vec = gym.make_vec(
        FORMATION_ID,
        num_envs=1,
        vectorization_mode="vector_entry_point",
        dynamics="robotarium",
        nominal="spiral",
    )
    _, a = single.reset(seed=5)
    _, b = vec.reset(seed=5)
    for _ in range(20):
        _, _, _, _, a = single.step(np.zeros(2))
        _, _, _, _, b = vec.step(np.zeros((1, 2)))
    for key in ROBOTARIUM_INFO_KEYS:
        np.testing.assert_array_equal(np.asarray(a[key]), np.asarray(b[key])[0])


def test_constructed_violations_reach_info():
    """Two robots whose look-ahead points keep a (reduced) 0.1 m safety distance but whose
    colliders overlap, one of them outside the arena: the counts of the first step."""
    from dataclasses import replace

    # walls of their own, far out: the profile's would refuse these starts (tested below)
    params = replace(robotarium_params(2), safety_distance=0.1, walls=(-3.0, 3.0, -3.0, 3.0))
    env = make(MULTI_ROBOT_ID, num_robots=None, params=params)
    start = np.array([[1.58, 0.0], [1.43, 0.0]])  # 0.15 m apart, facing away from each other
    env.reset(options={"start": start, "heading": [0.0, np.pi], "goal": start})
    _, _, _, _, info = env.step(np.zeros(4))
    assert info["robotarium_outside_arena"] == 0  # the poses are 0.05 m behind the points
    assert info["robotarium_too_close"] == 1
    env.reset(options={"start": [[1.63, 0.0], [1.0, 0.0]], "heading": [np.pi, 0.0]})
    _, _, _, _, info = env.step(np.zeros(4))
    assert info["robotarium_outside_arena"] == 1 and info["robotarium_too_close"] == 0


# --- the testbed's barrier certificate ------------------------------------------------------


def test_barrier_rows_and_filter():
    needs_train_extra("cvxopt")
    cert = UniBarrierCertificate()
    poses = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, np.pi]])  # facing each other, 0.3 m apart
    points = look_ahead_point(poses, 0.03)
    A, b = cert.constraints(points)
    assert A.shape == (1 + 12 * 2, 4)
    diff = points[0] - points[1]
    np.testing.assert_allclose(A[0], np.concatenate([-2 * diff, 2 * diff]))
    h = diff @ diff - (0.12 + 2 * 0.03) ** 2
    assert b[0] == pytest.approx(150 * h**3)
    # +y wall of robot 0, octagon rows inscribed in the 0.2 m/s disk
    assert b[1] == pytest.approx(0.4 * 150 * (1.0 - 0.09 - points[0, 1]) ** 3)
    np.testing.assert_allclose(b[-16:], 0.2 * np.cos(np.pi / 8))
    # driving at each other at full speed is slowed down to what the rows allow
    vw = np.array([[0.2, 0.0], [0.2, 0.0]])
    safe = cert(poses[None], vw[None])[0]
    u = uni_to_si(safe, poses[:, 2], 0.03).reshape(-1)
    assert np.all(A @ u <= b + 1e-9)
    assert safe[0, 0] < 0.2 and not cert.pop_infeasible().any()
    # far apart and slow: the testbed still solves the QP, to its loose tolerance
    apart = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, np.pi]])
    slow = np.array([[0.05, 0.0], [0.05, 0.0]])
    np.testing.assert_allclose(cert(apart[None], slow[None])[0], slow, atol=2e-3)
    # the Robotarium's own calling convention
    np.testing.assert_allclose(cert.robotarium(vw.T, poses.T), safe.T)


def test_barrier_stops_the_team_when_its_qp_fails():
    needs_train_extra("cvxopt")
    cert = UniBarrierCertificate()
    # three robots already much closer than the barrier's radius: no velocity satisfies all
    poses = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.005, 0.01, 0.0]])
    out = cert(poses[None], np.full((1, 3, 2), 0.1))
    if cert.pop_infeasible()[0]:
        np.testing.assert_array_equal(out, 0.0)
    else:  # the solver found the (tiny) feasible set: the rows hold
        A, b = cert.constraints(look_ahead_point(poses, 0.03))
        u = uni_to_si(out[0], poses[:, 2], 0.03).reshape(-1)
        assert np.all(A @ u <= b + 1e-9)


def test_uni_barrier_in_the_evaluation():
    needs_train_extra("stable_baselines3", "cvxopt")
    from train.evaluate import ROBOTARIUM_COLUMNS, evaluate_controller, markdown_table

    extra = {"dynamics": "robotarium", "max_episode_steps": 40}
    row = evaluate_controller("uni-barrier", FORMATION_ID, 2, 0, extra)
    assert row["projection"] is False
    for key in ROBOTARIUM_COLUMNS[1:]:
        assert key in row, key
    assert row["robotarium_actuator_limit"] == 0
    assert 0.0 <= row["robotarium_rejected_rate"] <= 1.0
    assert "uni-barrier" in markdown_table([row], ROBOTARIUM_COLUMNS)
    with pytest.raises(ValueError, match="robotarium"):
        evaluate_controller("uni-barrier", FORMATION_ID, 1, 0, {"max_episode_steps": 2})


# --- export and the controller --------------------------------------------------------------


@pytest.mark.parametrize("env_id", [FORMATION_ID, MULTI_ROBOT_ID])
def test_exported_numpy_policy_equals_the_torch_policy(env_id, tmp_path):
    needs_train_extra("stable_baselines3")
    from agents import load_agent, pretrained_path
    from agents.export import to_numpy
    from rmp_gym.robotarium import MlpPolicy

    agent = load_agent(pretrained_path(env_id, "projected"))
    to_numpy(agent).save(tmp_path / "policy.npz")
    policy = MlpPolicy.load(tmp_path / "policy.npz")
    assert policy.env_id == env_id and policy.env_kwargs == agent.env_kwargs
    rng = np.random.default_rng(6)
    rms = agent.vecnormalize.obs_rms
    std = np.sqrt(rms.var)
    obs = (rms.mean + 3 * std * rng.standard_normal((2000, len(std)))).astype(np.float32)
    space = gym.spaces.Box(-1.0, 1.0, (policy.act_dim,), np.float32)
    np.testing.assert_allclose(policy(obs), agent.act(obs, space), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "env_id, kwargs",
    [(FORMATION_ID, {"nominal": "spiral"}), (MULTI_ROBOT_ID, {"nominal": "gds", "num_robots": 4})],
)
def test_controller_on_the_testbed_is_the_env_bit_for_bit(env_id, kwargs):
    env = make(env_id, **kwargs)
    _, info = env.reset(seed=7)
    controller = RobotariumController.from_config(env_id, kwargs)
    controller.set_goals(env.unwrapped.task.goal[0])
    N = controller.num_robots
    r = Robotarium(
        number_of_robots=N, initial_conditions=info["robotarium_pose"].T, skip_initialization=True
    )
    for _ in range(200):
        x = r.get_poses()
        np.testing.assert_array_equal(x.T, info["robotarium_pose"])
        dxu = controller(x)
        r.set_velocities(np.arange(N), dxu)
        r.step()
        _, _, term, trunc, info = env.step(np.zeros(env.action_space.shape))
        np.testing.assert_array_equal(dxu.T, info["robotarium_command"])
        assert controller.last["virtual_lyapunov"] == info["robotarium_virtual_lyapunov"]
        assert not (term or trunc)
    assert r.errors["exceeded_actuator_limits"] == 0


def test_controller_with_a_policy_is_the_env_with_that_policy(tmp_path):
    needs_train_extra("stable_baselines3")
    from agents import load_agent, pretrained_path
    from agents.export import to_numpy

    policy = to_numpy(load_agent(pretrained_path(FORMATION_ID)))
    policy.save(tmp_path / "formation.npz")
    controller = RobotariumController.load(tmp_path / "formation.npz")
    env = make(FORMATION_ID, **policy.env_kwargs)
    obs, info = env.reset(seed=8)
    controller.set_goals(env.unwrapped.task.goal[0])
    r = Robotarium(
        number_of_robots=5, initial_conditions=info["robotarium_pose"].T, skip_initialization=True
    )
    for _ in range(100):
        dxu = controller(r.get_poses())
        r.set_velocities(np.arange(5), dxu)
        r.step()
        obs, _, _, _, info = env.step(policy(obs[None])[0])
        np.testing.assert_array_equal(dxu.T, info["robotarium_command"])


def test_formation_start_fits_the_arena():
    controller = RobotariumController.from_config(FORMATION_ID)
    poses, turn = formation_start(controller.task)
    assert turn != 0 and abs(turn) < 72
    assert increments(poses[None], np.zeros((1, 5, 2)), all_pairs(5), P)["outside_arena"][0] == 0
    points = look_ahead_point(poses, D)
    np.testing.assert_allclose(points[0], controller.task.params.goals[1])
    # every look-ahead point START_MARGIN inside the walls: the start-up's offsets fit
    clear = controller.task.wall_clearance(points.reshape(1, -1))[0]
    assert clear >= START_MARGIN - 1e-12


BLOCKER = """
import sys
BLOCKED = {"gymnasium", "torch", "stable_baselines3", "scipy", "matplotlib", "qpsolvers"}
class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"blocked: {name}")
sys.meta_path.insert(0, Blocker())
"""


def run_numpy_only(code: str, tmp_path) -> str:
    script = tmp_path / "numpy_only.py"
    script.write_text(BLOCKER + code)
    out = subprocess.run(
        [sys.executable, str(script)],
        cwd=ROOT,
        env={"PYTHONPATH": str(ROOT), "PATH": ""},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_the_package_imports_with_numpy_alone(tmp_path):
    out = run_numpy_only(
        """
import rmp_gym.robotarium as rr
c = rr.RobotariumController.from_config("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 3})
x = c.start_poses(-c.task.goal[0], 0.0)
print(c(x).shape, sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED))
""",
        tmp_path,
    )
    assert out.strip() == "(2, 3) []"


def test_example_script_runs_end_to_end(tmp_path):
    """The Robotarium-style script, numpy only, against the stand-in testbed: once with the
    spiral nominal, once with the shipped PPO leader exported to numpy."""
    needs_train_extra("stable_baselines3")
    from agents import load_agent, pretrained_path
    from agents.export import to_numpy

    to_numpy(load_agent(pretrained_path(FORMATION_ID))).save(tmp_path / "leader.npz")
    out = run_numpy_only(
        f"""
import runpy
example = runpy.run_path("docs/examples/robotarium_formation.py")
policy = {str(tmp_path / "leader.npz")!r}
for argv in (["--legs", "2"], ["--legs", "1", "--policy", policy]):
    arrivals, errors = example["main"](argv + ["--simulator", "stand-in"])
    assert len(arrivals) == int(argv[1]), arrivals
    assert not any(errors.values()), errors
print("ok")
""",
        tmp_path,
    )
    assert "no errors" in out and out.strip().endswith("ok")


# --- the arena's walls in the tree ----------------------------------------------------------


def test_walls_box_and_clearance():
    """The walls are the arena shrunk by d and the pose margin; ``wall_clearance`` is the
    distance to the nearest side (negative outside); bad boxes are refused."""
    from rmp_gym.robotarium.dynamics import POSE_MARGIN
    from rmp_gym.tasks import FormationParams

    x0, x1, y0, y1 = arena_walls(P)
    assert (x0, x1, y0, y1) == pytest.approx((-1.5, 1.5, -0.9, 0.9))
    assert POSE_MARGIN + D == pytest.approx(0.1)
    task = build_task(FORMATION_ID)[0]
    points = np.array([[0.0, 0.0], [1.45, 0.0], [0.0, -0.88], [-1.0, 0.5], [0.3, 0.3]])
    assert task.wall_clearance(points.reshape(1, -1))[0] == pytest.approx(0.02)
    points[3] = [-1.52, 0.0]
    assert task.wall_clearance(points.reshape(1, -1))[0] == pytest.approx(-0.02)
    assert task.clearance(points.reshape(1, -1))[0] < 0  # outside the walls: a collision
    for bad in [(1.0, -1.0, -1.0, 1.0), (0, 1, 0), (0, np.inf, 0, 1)]:
        with pytest.raises(ValueError, match="walls"):
            FormationParams(walls=bad)


@pytest.mark.parametrize("env_id", [FORMATION_ID, MULTI_ROBOT_ID])
def test_walls_keep_every_pose_in_the_arena_under_any_action(env_id):
    """Goals beyond the arena's corner and the action pushing there at full strength: every
    look-ahead point stays inside the walls and every pose ``POSE_MARGIN`` inside the arena,
    the virtual step keeps V.  (Without the wall leaves the leader runs out.)"""
    from rmp_gym.robotarium.dynamics import POSE_MARGIN

    env = make(env_id, nominal="potential")
    task = env.unwrapped.task
    assert task.params.walls == arena_walls(P)
    G = task.num_goals
    corner = np.tile([1.7, 1.1], (G, 1))
    obs, info = env.reset(seed=1, options={"goal": corner})
    v, inner = info["lyapunov"], np.asarray(P.arena) + POSE_MARGIN * np.array([1, -1, 1, -1])
    closest = np.inf
    for _ in range(900):
        _, _, term, trunc, info = env.step(np.ones(env.action_space.shape))
        assert info["robotarium_virtual_lyapunov"] <= v + 1e-9 * max(1.0, abs(v))
        v = info["lyapunov"]
        clear = task.wall_clearance(info["position"].reshape(1, -1))[0]
        closest = min(closest, clear)
        pose = info["robotarium_pose"]
        assert np.all((pose[:, 0] > inner[0]) & (pose[:, 0] < inner[1]))
        assert np.all((pose[:, 1] > inner[2]) & (pose[:, 1] < inner[3]))
        assert info["robotarium_outside_arena"] == 0 and not info["collision"]
        assert not term
    assert 0.0 < closest < 0.1  # it did press against the walls


# --- the stand-in's start-up drive, the QPs, the simulator's loader ------------------------


def test_stand_in_drives_onto_the_initial_poses_first():
    """From the chargers onto the formation's start: every robot ends within 5 cm and
    0.2 rad, not exactly there, differently per seed; nothing is counted meanwhile."""
    from rmp_gym.robotarium.testbed import STARTUP_TOLERANCE, chargers

    task = build_task(FORMATION_ID)[0]
    target = formation_start(task)[0].T
    ends = []
    for seed in (1, 2):
        r = Robotarium(number_of_robots=5, initial_conditions=target, seed=seed)
        x = r.get_poses()
        offset = np.linalg.norm(x[:2] - target[:2], axis=0)
        turn = np.abs(np.angle(np.exp(1j * (x[2] - target[2]))))
        assert offset.max() <= STARTUP_TOLERANCE[0] and turn.max() <= STARTUP_TOLERANCE[1]
        assert offset.max() > 1e-3 and r.startup_steps > 100
        assert not any(r.errors.values()) and r.iterations == 0
        ends.append(x)
    assert np.abs(ends[0] - ends[1]).max() > 1e-4
    skip = Robotarium(number_of_robots=5, initial_conditions=target, skip_initialization=True)
    np.testing.assert_array_equal(skip.get_poses(), target)
    # the chargers: two rows of eleven facing inwards, a robot diameter inside the arena
    c = chargers(P)
    assert c.shape == (22, 3) and np.abs(c[:, 1]).max() == pytest.approx(1.0 - 0.055)
    np.testing.assert_allclose(np.sign(c[:, 1]) * c[:, 2], -np.pi / 2)
    with pytest.raises(ValueError, match="22"):
        Robotarium(number_of_robots=23)


def random_qps(rng, n_problems=40):
    """Feasible QPs ``(u_nom, A, b)``: rows that a random point satisfies with slack."""
    for _ in range(n_problems):
        n, m = 2 * rng.integers(2, 6), rng.integers(4, 30)
        A = rng.standard_normal((m, n))
        inside = rng.standard_normal(n) * 0.1
        b = A @ inside + rng.uniform(0.0, 0.05, m)
        yield rng.standard_normal(n) * 0.3, A, b


def test_dual_qp_meets_the_rows_and_the_exact_optimum():
    """The numpy solver satisfies every row to its tolerance, and its objective is within
    what that tolerance allows of the exact solver's."""
    needs_train_extra("qpsolvers", "daqp")
    from rmp_gym.qp import solve_qp
    from rmp_gym.robotarium.barrier import dual_qp

    rng = np.random.default_rng(11)
    for u_nom, A, b in random_qps(rng):
        exact = solve_qp(np.eye(len(u_nom)), -u_nom, A, b, "daqp")
        u = dual_qp(u_nom, A, b, tol=1e-4, iterations=100_000)
        assert u is not None and np.all(A @ u - b <= 1e-4)
        np.testing.assert_allclose(u, exact, atol=5e-3)
    # infeasible rows (u ≤ −1 and −u ≤ −1): no answer
    A, b = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])
    assert dual_qp(np.zeros(2), A, b, iterations=200) is None


def test_testbed_qp_is_cvxopts_loose_answer():
    """The testbed's QP: cvxopt at its loose tolerances, close to the exact solution but not
    equal; a QP it cannot solve gives ``None``, and the certificate then stops the team."""
    needs_train_extra("cvxopt", "qpsolvers", "daqp")
    from rmp_gym.qp import solve_qp
    from rmp_gym.robotarium.barrier import TESTBED_QP_OPTIONS, testbed_qp

    assert TESTBED_QP_OPTIONS["reltol"] == TESTBED_QP_OPTIONS["feastol"] == 1e-2
    rng = np.random.default_rng(12)
    gaps = []
    for u_nom, A, b in random_qps(rng):
        exact = solve_qp(np.eye(len(u_nom)), -u_nom, A, b, "daqp")
        u = testbed_qp(u_nom, A, b)
        if u is None:  # 50 iterations were not enough: the testbed would stop the team
            continue
        assert np.all(A @ u - b <= 1e-2 * (1 + np.abs(b)).max())
        gaps.append(np.abs(u - exact).max())
    assert len(gaps) > 30 and 1e-12 < max(gaps) < 5e-2
    A, b = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-1.0, -1.0])
    assert testbed_qp(np.zeros(2), A, b) is None


def test_simulator_loader_falls_back_only_where_rps_is_absent(tmp_path, monkeypatch):
    """No ``rps`` at all: the stand-in.  An ``rps`` that is there but broken: an
    ``ImportError`` naming the missing module, never the stand-in."""
    import importlib.util

    from rmp_gym.robotarium import simulator, testbed

    assert simulator.load_simulator("stand-in") is testbed
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "rps" else real_find_spec(n, *a)
    )
    assert simulator.load_simulator() is testbed
    monkeypatch.setattr(importlib.util, "find_spec", real_find_spec)
    broken = tmp_path / "rps"
    broken.mkdir()
    (broken / "__init__.py").write_text("")
    (broken / "robotarium.py").write_text("import cvxopt_that_is_missing\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in [m for m in sys.modules if m == "rps" or m.startswith("rps.")]:
        monkeypatch.delitem(sys.modules, name)
    with pytest.raises(ImportError, match="cvxopt_that_is_missing"):
        simulator.load_simulator()
    with pytest.raises(ValueError, match="prefer"):
        simulator.load_simulator("v3")
    r = Robotarium(number_of_robots=2, skip_initialization=True)
    assert simulator.version(r) == "stand-in"
    assert simulator.error_counts(r) == {
        c: 0 for c in ("outside_arena", "too_close", "actuator_limit")
    }


# --- one file to upload ---------------------------------------------------------------------

#: What a simulator prints at the end of a script without errors (stand-in, v2, v1).
NO_ERRORS = ("no errors in", "No errors or warnings in your simulation!", "No errors in your")


def run_isolated(script: Path) -> str:
    """Run ``script`` in a fresh interpreter whose path holds its own folder and the
    site-packages of numpy (no site, no ``PYTHONPATH``, so no editable install of
    ``rmp_gym``), after checking that ``rmp_gym`` is not importable."""
    site_packages = Path(np.__file__).parents[1]
    wrapper = script.parent / "isolated.py"
    wrapper.write_text(
        "import importlib.util, runpy, sys\n"
        f"sys.path.append({str(site_packages)!r})\n"
        "assert importlib.util.find_spec('rmp_gym') is None, 'rmp_gym is importable'\n"
        f"runpy.run_path({str(script)!r}, run_name='__main__')\n"
    )
    out = subprocess.run(
        [sys.executable, "-S", "-I", str(wrapper)],
        cwd=script.parent,
        env={"RMP_GYM_NUMPY": "1", "PATH": "", "MPLBACKEND": "Agg"},
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_single_file_export_runs_without_rmp_gym(tmp_path):
    """``agents.export --robotarium``: the formation (the shipped learned leader where the
    train extra can load it, else the spiral) and the 10-robot swap (GDS), each one script
    and one ``.npz``, run where ``rmp_gym`` is not importable: no errors."""
    from agents.export import export_robotarium

    learned = importlib.util.find_spec("stable_baselines3") is not None
    if learned:
        from agents import pretrained_path

        formation = {"agent": pretrained_path(FORMATION_ID)}
    else:
        formation = {"env_id": FORMATION_ID, "nominal": "spiral"}
    scripts = [
        export_robotarium(tmp_path / "f", **formation, legs=1, iterations=900, quick=True),
        export_robotarium(
            tmp_path / "m", env_id=MULTI_ROBOT_ID, nominal="gds", iterations=150, quick=True
        ),
    ]
    outs = []
    for script, npz in scripts:
        assert sorted(p.name for p in script.parent.iterdir()) == [npz.name, script.name]
        text = script.read_text()
        assert "import rmp_gym" not in text and "from rmp_gym" in text  # only the bundled copy
        outs.append(run_isolated(script))
        assert any(line in outs[-1] for line in NO_ERRORS), outs[-1]
        assert "arrivals (s):" in outs[-1]
    assert "arrivals (s): []" not in outs[0]  # the leader arrived
