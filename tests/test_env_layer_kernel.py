"""The 2D env layer's compiled kernel (``rmp_gym._env_layer_kernels``, run by
``GoalReaching2DCore.outcome``) against the numpy path it replaces (``TaskCore.outcome`` and
the numpy ``observe``, which ``fused.numpy_path`` selects): reward, flags, every ``info``
entry and the observation the same bits, over random states and adversarial ones (the success
radius and speed, the near-miss margin, contact, ``ESCAPE``, V's budget, signed zeros in the
reward, states that left the finite numbers), and over rollouts with autoresets on 1 and 2
threads."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import rmp_gym.envs.goal_reaching_2d as gr2d
from rmp_gym.envs import RewardParams
from rmp_gym.envs.core import ESCAPE
from rmp_gym.rmp import fused
from rmp_gym.sim import threads
from rmp_gym.sim.certificate import LYAPUNOV_TOL

pytestmark = pytest.mark.skipif(not fused.ENABLED, reason="the kernel needs numba")


def same_bits(a, b, where="") -> None:
    """``a`` and ``b`` (arrays or dicts of them) of one dtype and shape and equal bit for
    bit (floats compared as integers: −0.0 is not 0.0), NaN wherever the other is NaN."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            same_bits(a[key], b[key], f"{where}[{key!r}]")
        return
    x, y = np.ascontiguousarray(a), np.ascontiguousarray(b)
    assert (x.dtype, x.shape) == (y.dtype, y.shape), where
    if x.dtype.kind != "f":
        assert np.array_equal(x, y), where
        return
    nan = np.isnan(x)
    assert np.array_equal(nan, np.isnan(y)), where
    bits = np.uint64 if x.itemsize == 8 else np.uint32
    assert np.array_equal(x.view(bits)[~nan], y.view(bits)[~nan]), where


def numpy_outcome(core, q_prev, V_prev, r) -> dict:
    """The numpy path's outcome of step ``r`` and, with ``observes_in_parts``, its
    observations at the new state."""
    with fused.numpy_path():
        assert not core.compiled_layer()
        out = core.outcome(q_prev, V_prev, r)
        if core.observes_in_parts:
            view = core.part(slice(None))
            view.q, view.qd, view.t, view.V = out["q"], out["qd"], out["t"], out["V"]
            out["observation"] = view.observe()
    return out


def captured_step(core, rng):
    """A real step of ``core`` from its state under a random action: ``(q_prev, V_prev, r)``
    as ``outcome`` receives them."""
    seen = []
    real = core.outcome

    def spy(q_prev, V_prev, r, profile=None):
        seen.append((q_prev, V_prev, r))
        return real(q_prev, V_prev, r, profile)

    core.outcome = spy
    try:
        core.step(rng.uniform(-1, 1, (core.batch, 1, 2)))
    finally:
        del core.outcome
    return seen[0]


def ulps(x, k):
    """``x`` moved ``k`` floats up (``k`` < 0: down), elementwise."""
    x = np.asarray(x, dtype=float)
    for _ in range(abs(k)):
        x = np.nextafter(x, np.inf if k > 0 else -np.inf)
    return x


def adversarial(core, r, rng):
    """``r`` with its state, V, time and clearance set on and around every threshold of the
    env layer (and where the observation's float32 rounding is closest to a tie), cycling
    over the batch (n ≥ 8); the previous state and V beside it."""
    n = len(r.q)
    p, goal = core.params, core.task.goal[:, 0]
    k = rng.integers(-2, 3, n)  # floats from the threshold
    angle = rng.uniform(0, 2 * np.pi, n)
    unit = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    kind = np.arange(n) % 8
    q = r.q.copy() + rng.normal(0, 2, r.q.shape)
    qd = rng.normal(0, 1, r.qd.shape)
    radius = np.array([ulps(p.success_radius, j) for j in k])
    speed = np.array([ulps(p.success_speed, j) for j in k])
    on = kind == 0  # on the success radius, slow
    q[on], qd[on] = goal[on] + radius[on, None] * unit[on], 0.1 * unit[on]
    on = kind == 1  # on the goal, at the speed limit
    q[on], qd[on] = goal[on], speed[on, None] * unit[on]
    on = kind == 7  # the distance to the obstacle's surface on a float32 rounding midpoint
    f32 = rng.uniform(0.5, 4, n).astype(np.float32)
    mid = (f32.astype(float) + np.nextafter(f32, np.float32(np.inf)).astype(float)) / 2
    q[on] = core.task.center + (p.obstacle_radius + mid[on, None]) * unit[on]
    q[on, 0] = [ulps(x, j) for x, j in zip(q[on, 0], k[on])]
    edge = kind == 2  # a coordinate or speed on ESCAPE
    column = rng.integers(0, 4, n)
    state = np.concatenate([q, qd], axis=1)
    state[edge, column[edge]] = ulps(ESCAPE, 0) * np.where(k[edge] > 0, 1.0, -1.0)
    state[edge, column[edge]] = [ulps(v, j) for v, j in zip(state[edge, column[edge]], k[edge])]
    q, qd = state[:, :2], state[:, 2:]
    clear = rng.uniform(-0.5, 1.0, n)
    edges = np.array([0.0, -0.0, core.cost_margin, 1e-300])[rng.integers(0, 4, n)]
    clear[kind == 3] = [ulps(c, j) for c, j in zip(edges[kind == 3], k[kind == 3])]
    V_prev = rng.choice([0.0, 0.5, 1.0, 3.0, 1e3], n) * rng.uniform(0.5, 2, n)
    V_prev[kind == 4] = rng.choice([0.0, 1.0, 1e3], int((kind == 4).sum()))
    budget = LYAPUNOV_TOL * np.maximum(1.0, np.abs(V_prev))
    V = V_prev - rng.uniform(0, 1, n)
    V[kind == 4] = [ulps(v + b, j) for v, b, j in zip(V_prev[kind == 4], budget[kind == 4], k)]
    q_prev = q + rng.normal(0, 0.1, q.shape)
    q_prev[kind == 5] = q[kind == 5]  # no progress: the reward is −time_cost (+0.0)
    t = r.t + rng.choice([0.0, 0.05, 1e3, 2 * np.pi], n)
    bad = kind == 6  # states that left the finite numbers
    q[bad & (k < 0), 0] = np.nan
    qd[bad & (k == 0), 1] = np.inf
    V[bad & (k > 0)] = -np.inf
    q, qd = np.ascontiguousarray(q), np.ascontiguousarray(qd)
    r = dataclasses.replace(r, q=q, qd=qd, t=t, lyapunov_after=V, min_clearance=clear)
    return q_prev, V_prev, r


#: Reward weights under which a step without progress earns +0.0 only through the zero team
#: term: −3·0 − 0 = −0.0, then + 0.0, then + (−1)·0 = −0.0.
SIGNED_ZERO = {"progress": -3.0, "time_cost": 0.0, "success_bonus": -1.0}


def core_of(B, **kwargs):
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0", num_envs=B, vectorization_mode="vector_entry_point", **kwargs
    )
    env.reset(seed=B)
    return env.unwrapped.core


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"nominal": "sinusoidal", "reward": RewardParams(time_cost=0.0, success_bonus=-2.0)},
        {"projection": False, "nominal": "gds"},
        {"reward": SIGNED_ZERO},
    ],
)
@pytest.mark.parametrize("observes", [True, False])
def test_the_kernel_is_the_numpy_env_layer_bit_for_bit(kwargs, observes):
    core = core_of(256, **kwargs)
    core.observes_in_parts = observes
    rng = np.random.default_rng(len(kwargs))
    for trial in range(6):
        q_prev, V_prev, r = captured_step(core, rng)
        if trial % 2:
            q_prev, V_prev, r = adversarial(core, r, rng)
        got = core.outcome(q_prev, V_prev, r)
        assert ("observation" in got) == observes
        same_bits(numpy_outcome(core, q_prev, V_prev, r), got)


def test_the_adversarial_states_reach_every_branch():
    """The adversarial batch holds successes and failures, contacts, near misses, escapes, V
    rises, non-finite states and a reward of +0.0 that is −0.0 without the zero team term
    (else the comparison above would not test them)."""
    core = core_of(400, reward=SIGNED_ZERO)
    rng = np.random.default_rng(0)
    out = numpy_outcome(core, *adversarial(core, captured_step(core, rng)[2], rng))
    info, finite = out["info"], out["finite"]
    for flag in (info["is_success"], info["collision"], info["cost_near_miss"] > 0, finite):
        assert flag.any() and not flag.all()
    assert (info["cost_lyapunov"][finite] > 0).any() and not info["cost_lyapunov"].all()
    escaped = out["terminated"] & ~info["is_success"] & ~info["collision"] & finite
    assert escaped.any()
    zero = out["reward"] == 0.0
    assert zero.any() and not np.signbit(out["reward"][zero]).any()


def test_the_step_runs_the_kernel_and_subclass_hooks_fall_back_to_numpy(monkeypatch):
    calls = []
    real = gr2d.goal_reaching_2d_layer
    monkeypatch.setattr(gr2d, "goal_reaching_2d_layer", lambda *a: calls.append(1) or real(*a))
    core = core_of(8)
    core.step(np.zeros((8, 1, 2)))
    assert calls
    assert core.compiled_layer()

    class Shaped(gr2d.GoalReaching2DCore):
        def team_shaping(self, q_prev, q):
            return np.ones(len(q))

    assert not Shaped(4).compiled_layer()


def rollout(num_threads, compiled, monkeypatch, B=12, steps=40):
    """A vector-env rollout with short episodes, successes (starts on the goal) and
    autoresets, its env layer compiled or numpy."""
    monkeypatch.setattr(gr2d.GoalReaching2DCore, "compiled_layer", lambda self: compiled)
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0",
        num_envs=B,
        vectorization_mode="vector_entry_point",
        num_threads=num_threads,
        max_episode_steps=7,
    )
    rng = np.random.default_rng(5)
    start = rng.uniform(2, 4, (B, 2))
    out = [env.reset(seed=list(range(B)), options={"start": start, "goal": start + 0.03})]
    for _ in range(steps):
        out.append(env.step(rng.uniform(-1, 1, env.action_space.shape)))
    return out


@pytest.mark.parametrize("num_threads", [1, 2])
def test_rollouts_with_the_kernel_are_the_numpy_rollouts_bit_for_bit(num_threads, monkeypatch):
    monkeypatch.setattr(threads, "MIN_THREADED_WORK", 0)
    reference = rollout(1, False, monkeypatch)
    got = rollout(num_threads, True, monkeypatch)
    assert any(step[2].any() for step in got[1:])  # some episodes succeeded
    assert any(step[3].any() for step in got[1:])  # and some were truncated
    for i, (want, have) in enumerate(zip(reference, got)):
        for j, (x, y) in enumerate(zip(want, have)):
            same_bits(x, y, f"step {i}, item {j}")


def test_the_single_env_takes_the_kernels_observation_bit_for_bit(monkeypatch):
    """The single env's step returns the observation its outcome made (``observation``),
    the numpy observation of the new state bit for bit."""
    made = []
    real = gr2d.goal_reaching_2d_layer
    monkeypatch.setattr(
        gr2d, "goal_reaching_2d_layer", lambda *a: made.append(a[-1].shape[0]) or real(*a)
    )
    env = gym.make("rmp_gym/GoalReaching2D-v0")
    env.reset(seed=1)
    core = env.unwrapped.core
    rng = np.random.default_rng(1)
    for _ in range(20):
        obs = env.step(rng.uniform(-1, 1, 2).astype(np.float32))[0]
        with fused.numpy_path():
            same_bits(core.observe()[0], obs)
    assert made == [1] * 20  # every step's kernel wrote one observation row
