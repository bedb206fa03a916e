"""The batched steps' thread pool (``rmp_gym.sim.threads``): results bit for bit the same
whatever the thread count and the batch's split into spans, on every registered env's vector
env, and the thread count's sources (``num_threads``, ``RMP_GYM_NUM_THREADS``, the default)
and their errors.

The batches here are small (seconds), so the tests lower the threshold of threaded work
(``MIN_THREADED_WORK``) and the kernels' spans (``SPAN_WORK``, ``MIN_SPAN``) until every
batch runs on the threads, in parts, and every part is cut into spans of one or two
instances; a spy on ``map_parts`` holds that it did.
"""

from __future__ import annotations

import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from registry_cases import REGISTERED

import rmp_gym.sim.integrator as integrator
from rmp_gym.marl.sb3 import SharedPolicyVecEnv
from rmp_gym.rmp import fused
from rmp_gym.sim import Simulator, threads
from rmp_gym.tasks import GoalReaching2D

STEPS = 30


@pytest.fixture
def small_spans(monkeypatch):
    """Every batch threaded, kernels in spans of one or two instances; yields the calls'
    ``(parts, threads)``."""
    monkeypatch.setattr(threads, "MIN_THREADED_WORK", 0)
    monkeypatch.setattr(threads, "SPAN_WORK", 8)
    monkeypatch.setattr(threads, "MIN_SPAN", 1)
    calls = []
    real = integrator.map_parts

    def spy(step, count, n_threads):
        calls.append((count, n_threads))
        return real(step, count, n_threads)

    monkeypatch.setattr(integrator, "map_parts", spy)
    return calls


def _same(a, b, where="") -> None:
    """``a`` and ``b`` (arrays, dicts, tuples, scalars) equal bit for bit (NaN where NaN)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _same(x, y, f"{where}[{i}]")
    else:
        x, y = np.asarray(a), np.asarray(b)
        assert x.dtype == y.dtype and x.shape == y.shape, where
        if x.dtype.kind == "f":
            assert np.array_equal(
                x.view(np.uint64 if x.itemsize == 8 else np.uint32),
                y.view(np.uint64 if y.itemsize == 8 else np.uint32),
            ), where
        elif x.dtype == object:
            for i, (p, q) in enumerate(zip(x.ravel(), y.ravel())):
                _same(p, q, f"{where}.flat[{i}]")
        else:
            assert np.array_equal(x, y), where


def _rollout(env_id: str, kwargs: dict, num_threads: int, B: int = 5) -> list:
    env = gym.make_vec(
        env_id,
        num_envs=B,
        vectorization_mode="vector_entry_point",
        num_threads=num_threads,
        **kwargs,
    )
    assert env.unwrapped.task.simulator.num_threads == num_threads
    rng = np.random.default_rng(1)
    out = [env.reset(seed=3)]
    for _ in range(STEPS):  # large actions: step control halves, autoresets happen
        out.append(env.step(rng.uniform(-1, 1, env.action_space.shape)))
    env.close()
    return out


@pytest.mark.parametrize("env_id, kwargs", REGISTERED)
def test_vector_envs_are_the_same_bit_for_bit_on_1_2_and_3_threads(env_id, kwargs, small_spans):
    one = _rollout(env_id, kwargs, 1)
    assert all(n == 1 for _, n in small_spans)
    small_spans.clear()
    two = _rollout(env_id, kwargs, 2)
    if fused.ENABLED:  # the numpy path stays on one thread
        assert small_spans and all(c >= 2 and n == 2 for c, n in small_spans)
    _same(one, two)
    _same(one, _rollout(env_id, kwargs, 3))


def test_the_team_vec_env_is_the_same_on_1_and_2_threads(small_spans):
    def rollout(n):
        env = SharedPolicyVecEnv.registered("rmp_gym/MultiRobotGoalReaching-v0", 3, num_threads=n)
        assert env.core.task.simulator.num_threads == n
        env.seed(0)
        out = [env.reset()]
        rng = np.random.default_rng(0)
        for _ in range(10):
            out.append(env.step(rng.uniform(-1, 1, (env.num_envs, 2)))[:3])
        return out

    one = rollout(1)
    small_spans.clear()
    two = rollout(2)
    assert small_spans and all(n == 2 for _, n in small_spans)  # the threads ran
    _same(one, two)


def test_a_simulator_step_is_the_same_for_every_split_and_thread_count(monkeypatch):
    """One batch of 2D instances in chunks of 9, 4 and 1, cut into spans of 9, 4, 2 and 1
    instances, on 1 … 3 threads."""
    task = GoalReaching2D(9)
    rng = np.random.default_rng(0)
    q, qd, goals = task.sample(rng, 9)
    task.set_goals(goals)
    action = {"goal": rng.uniform(-1, 1, (9, 1, 2))}
    monkeypatch.setattr(threads, "MIN_THREADED_WORK", 0)
    monkeypatch.setattr(threads, "MIN_SPAN", 1)
    results = []
    for work in (4 * 9, 4 * 4, 4 * 2, 4):  # spans of 9, 4, 2 and 1 instances
        monkeypatch.setattr(threads, "SPAN_WORK", work)
        for chunk in (9, 4, 1):
            for n in (1, 2, 3):
                sim = Simulator(task.tree, 0.05, task.clearance, chunk=chunk, num_threads=n)
                r = sim.step(q, qd, 0.0, action)
                results.append(
                    (r.q, r.qd, r.lyapunov_after, r.bound_integral, r.min_clearance, r.start.a)
                )
    for r in results[1:]:
        _same(results[0], r)


@pytest.mark.parametrize("bad", [0, -1, 1.5, 2.0, "2", True])
def test_bad_thread_counts_raise_naming_num_threads(bad):
    with pytest.raises(ValueError, match="num_threads"):
        gym.make_vec("rmp_gym/GoalReaching2D-v0", num_envs=2, num_threads=bad)
    with pytest.raises(ValueError, match="num_threads"):
        Simulator(GoalReaching2D(1).tree, 0.05, num_threads=bad)
    sim = Simulator(GoalReaching2D(1).tree, 0.05, num_threads=2)
    with pytest.raises(ValueError, match="num_threads"):
        sim.num_threads = bad
    assert sim.num_threads == 2


def test_the_environment_variable_sets_the_default_and_the_keyword_wins(monkeypatch):
    tree = GoalReaching2D(1).tree
    monkeypatch.setattr(threads, "cores", lambda: 8)
    monkeypatch.delenv(threads.ENV_VAR, raising=False)
    assert Simulator(tree, 0.05).num_threads == 7  # leaves the learner its core
    monkeypatch.setattr(threads, "cores", lambda: 1)
    assert Simulator(tree, 0.05).num_threads == 1
    monkeypatch.setenv(threads.ENV_VAR, "3")
    assert Simulator(tree, 0.05).num_threads == 3
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0", num_envs=2, vectorization_mode="vector_entry_point"
    )
    assert env.unwrapped.task.simulator.num_threads == 3
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        num_threads=2,
    )
    assert env.unwrapped.task.simulator.num_threads == 2
    # a controller swapped in later keeps the env's count
    task = env.unwrapped.task
    task.use_controller(task.tree)
    assert task.simulator.num_threads == 2
    for bad in ("0", "two", "-2", "1.5"):
        monkeypatch.setenv(threads.ENV_VAR, bad)
        with pytest.raises(ValueError, match=threads.ENV_VAR):
            Simulator(tree, 0.05)


def test_parts_cover_the_batch_and_small_batches_stay_on_one_thread():
    for B in (1, 2, 7, 64, 1000, 4096):
        for n in (2, 20, 100):
            at_most = -(-B // threads.MIN_SPAN)  # as many as spans of MIN_SPAN instances
            assert 1 <= threads.spans(B, n) <= at_most <= B
            for chunk in (1, 64, 5000):
                for k in (1, 2, 3, 16):
                    cuts, used = threads.parts(B, n, chunk, k)
                    covered = np.concatenate([np.arange(B)[c] for c in cuts])
                    assert np.array_equal(covered, np.arange(B))
                    assert all(c.stop - c.start <= chunk for c in cuts)
                    threaded = k > 1 and B > 1 and B * n * n >= threads.MIN_THREADED_WORK
                    assert used == (min(k, len(cuts)) if threaded else 1)
                    if threaded:
                        assert len(cuts) >= min(B, k)
    assert threads.parts(1, 2, 64, 16) == ([slice(0, 1)], 1)  # the single env
    # pinned: the threshold is B·n² ≥ MIN_THREADED_WORK (2048), parts equal where threaded
    for (B, n, chunk, k), (count, used) in {
        (512, 2, 64, 2): (8, 2),  # 512 · 4 = 2048: threaded
        (511, 2, 64, 2): (8, 1),  # just below: one thread
        (6, 20, 64, 4): (4, 4),  # one part per thread
    }.items():
        cuts, on = threads.parts(B, n, chunk, k)
        assert (len(cuts), on) == (count, used)


def test_a_failing_part_raises_on_the_calling_thread():
    def step(k):
        if k == 3:
            raise ArithmeticError("part 3")
        return k

    assert threads.map_parts(step, 3, 2) == [0, 1, 2]
    with pytest.raises(ArithmeticError, match="part 3"):
        threads.map_parts(step, 5, 2)


@pytest.mark.parametrize("count", [2, 6])
def test_the_first_failing_part_in_order_raises_after_every_part_ends(count):
    """As one after the other would: where parts of this thread's group and of the pool's
    both fail, the first part's error reaches the caller (not a worker's in its place), and
    only once every part has ended."""
    ended = []

    def step(k):
        if k == 0:
            raise KeyError("part 0")
        time.sleep(0.05)  # the pool's parts end after this thread's error
        ended.append(k)
        raise ArithmeticError(f"part {k}")

    with pytest.raises(KeyError, match="part 0"):
        threads.map_parts(step, count, 2)
    assert ended == [count // 2]  # the pool's group ran to its own error before the raise


def test_a_forked_child_steps_on_threads_of_its_own(small_spans):
    """A pool made before ``fork`` has no threads in the child: the child makes its own."""
    import multiprocessing

    first = _rollout("rmp_gym/GoalReaching2D-v0", {}, 2)  # the parent's pool now exists
    with multiprocessing.get_context("fork").Pool(1) as pool:
        child = pool.apply_async(_rollout, ("rmp_gym/GoalReaching2D-v0", {}, 2)).get(120)
    _same(first, child)


def _fields(x, where=""):
    """Every array of a result, recursively (dataclasses, dicts, named tuples), by path."""
    if hasattr(x, "__dataclass_fields__"):
        for name in x.__dataclass_fields__:
            yield from _fields(getattr(x, name), f"{where}.{name}")
    elif isinstance(x, dict):
        for k, v in x.items():
            yield from _fields(v, f"{where}[{k!r}]")
    elif isinstance(x, tuple):
        for i, v in enumerate(x):
            yield from _fields(v, f"{where}[{i}]")
    elif x is not None:
        yield where, x


@pytest.mark.parametrize("env_id, kwargs", REGISTERED)
def test_a_threaded_steps_start_is_the_whole_batchs_evaluation(env_id, kwargs, monkeypatch):
    """The parts' ``start`` evaluations are joined on access (``integrator._Joined``): every
    field, the leaves' metrics and diagnostics included, equals the unsplit batch's bit for
    bit, and a copy or a pickle is a plain ``TreeEval`` with the same fields."""
    import copy
    import pickle

    from rmp_gym.rmp.tree import TreeEval

    monkeypatch.setattr(threads, "MIN_THREADED_WORK", 0)
    env = gym.make_vec(env_id, num_envs=7, vectorization_mode="vector_entry_point", **kwargs)
    env.reset(seed=2)
    core = env.unwrapped.core
    sim = core.task.simulator
    action = {"goal": np.random.default_rng(0).uniform(-1, 1, (7, core.num_goals, 2))}
    if core.task.nominal is None:
        action = None
    results = {}
    for n in (1, 3):
        sim.num_threads = n
        results[n] = sim.step(core.q, core.qd, core.t, action, lyapunov=core.V)
    whole, joined = results[1].start, results[3].start
    assert type(joined) is not TreeEval and isinstance(joined, TreeEval)  # joined from parts
    expected = dict(_fields(whole))
    for path, value in _fields(joined):
        _same(expected.pop(path), value, path)
    assert not expected  # no field missing
    for plain in (copy.deepcopy(results[3].start), pickle.loads(pickle.dumps(results[3].start))):
        assert type(plain) is TreeEval
        _same(dict(_fields(whole)), dict(_fields(plain)))


def _rollout_modes(env_id, kwargs, num_threads, layer, mode, B=6, steps=24):
    """A rollout with autoresets every few steps (a short time limit), the env layer in the
    parts (``layer``) or on the whole batch after the simulation (the path before it moved)."""
    from gymnasium.vector import AutoresetMode

    env = gym.make_vec(
        env_id,
        num_envs=B,
        vectorization_mode="vector_entry_point",
        num_threads=num_threads,
        max_episode_steps=5,
        autoreset_mode=AutoresetMode[mode],
        **kwargs,
    )
    core = env.unwrapped.core
    core.threaded_env_layer = layer and type(core).threaded_env_layer
    rng = np.random.default_rng(4)
    out = [env.reset(seed=[1, 2, 3, 4, 5, 6])]
    for _ in range(steps):
        out.append(env.step(rng.uniform(-1, 1, env.action_space.shape)))
    return out


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
@pytest.mark.parametrize("env_id, kwargs", REGISTERED)
def test_the_env_layer_in_the_parts_is_the_whole_batchs_bit_for_bit(
    env_id, kwargs, mode, small_spans
):
    """Reward, flags, ``info`` and observations made part by part on 2 threads (each part's
    instances observed on its thread, autoreset instances observed again at their reset)
    equal those of one thread with the env layer on the whole batch after the simulation."""
    reference = _rollout_modes(env_id, kwargs, 1, False, mode)
    small_spans.clear()
    _same(reference, _rollout_modes(env_id, kwargs, 2, True, mode))
    if fused.ENABLED:
        assert small_spans and all(c >= 2 and n == 2 for c, n in small_spans)


@pytest.mark.filterwarnings("error")  # no numpy warning from the part's env layer either
@pytest.mark.parametrize("field, value", [("qd", np.nan), ("q", np.inf)])
@pytest.mark.parametrize(
    "env_id", ["rmp_gym/GoalReaching2D-v0", "rmp_gym/FormationPreservation-v0"]
)
def test_a_step_that_leaves_the_finite_numbers_in_a_part_changes_nothing(
    env_id, field, value, small_spans, monkeypatch
):
    """A part whose step is not finite: ``RuntimeError`` naming every such instance of the
    batch (indices of the batch, not of the part), as on one thread with no warning first,
    and the state, the counters and the next observations are as before."""
    env = gym.make_vec(env_id, num_envs=6, vectorization_mode="vector_entry_point", num_threads=2)
    env.reset(seed=0)
    core = env.unwrapped.core
    before = (core.q.copy(), core.qd.copy(), core.t.copy(), core.V.copy(), core.steps.copy())
    obs = core.observe()
    real = integrator.Simulator._step

    def poisoned(self, tree, clearance, q, qd, t, acts, V0):
        r = real(self, tree, clearance, q, qd, t, acts, V0)
        if len(q) == 3 and q[0, 0] == before[0][3, 0]:  # the second part: instances 3–5
            getattr(r, field)[[0, 2]] = value
        return r

    monkeypatch.setattr(integrator.Simulator, "_step", poisoned)
    with pytest.raises(RuntimeError, match=r"instances \[3, 5\]"):
        env.step(np.zeros(env.action_space.shape))
    assert small_spans  # the parts ran
    for x, y in zip(before, (core.q, core.qd, core.t, core.V, core.steps)):
        _same(x, y)
    _same(obs, core.observation())
    monkeypatch.setattr(integrator.Simulator, "_step", real)
    env.step(np.zeros(env.action_space.shape))  # steps on from the same state
    assert (core.steps == before[4] + 1).all()


@pytest.mark.parametrize(
    "env_id, kwargs",
    [
        ("rmp_gym/GoalReaching2D-v0", {"nominal": "sinusoidal"}),
        ("rmp_gym/MultiRobotGoalReaching-v0", {"num_robots": 3, "dynamics": "robotarium"}),
        ("rmp_gym/ClutteredGoalReaching2D-v0", {"num_obstacles": 3}),
        ("rmp_gym/FormationPreservation-v0", {}),
    ],
)
def test_a_reset_reuses_its_checked_evaluation_bit_for_bit(env_id, kwargs):
    """The start evaluation and V that ``check_state`` made are the reset's ``V`` and its
    ``info`` (``commit``, ``reset_info``): the same bits as computed anew at the committed
    state (under the Robotarium profile, whose committed state is the look-ahead points, they
    are computed anew)."""
    env = gym.make_vec(env_id, num_envs=5, vectorization_mode="vector_entry_point", **kwargs)
    core = env.unwrapped.core
    for options in (None, {"reset_mask": np.array([True, False, True, True, False])}):
        _, info = env.reset(seed=7, options=options)
        index = np.flatnonzero(info["_lyapunov"])
        if kwargs.get("dynamics") == "robotarium":
            assert core._fresh is None  # nothing kept: the look-ahead points are evaluated anew
        else:  # the reset kept its checked evaluation of exactly these episodes
            assert core._fresh is not None and np.array_equal(core._fresh[0], index)
        reused = core.reset_info(index)
        core._fresh = None  # computed anew
        _same(reused, core.reset_info(index))
        _same(core.V[index], core.task.tree.take(index).lyapunov(core.q[index], core.qd[index]))
        for key, value in reused.items():
            _same(info[key][index], value, key)


def test_the_serial_share_measures_both_threads_parts(monkeypatch):
    """``benchmarks.profile_step.serial_share`` (the calling thread's share of a threaded
    step, by thread CPU time): on 2 threads the parts ran on two threads, and its figures are
    consistent (the bound is one thread's step over the serial work plus the busiest parts)."""
    from benchmarks.profile_step import PartClock, serial_share

    seen = []
    real_call = PartClock.__call__

    def spy(self, step, count, n_threads):
        out = real_call(self, step, count, n_threads)
        seen.append(len(self.inside))
        return out

    monkeypatch.setattr(PartClock, "__call__", spy)
    share = serial_share("rmp_gym/GoalReaching2D-v0", 512, 1, 2, rounds=1)
    assert max(seen) == 2  # both threads stepped parts
    assert 0 <= share["serial"] < share["one thread"]
    bound = share["one thread"] / (share["serial"] + share["parts (busiest thread)"])
    assert share["bound"] == pytest.approx(bound)
    held, busiest = share["parts outside the kernels"], share["parts (busiest thread)"]
    assert 0 < held < 2 * busiest
    lock = share["one thread"] / (share["serial"] + max(busiest, held))
    assert share["lock bound"] == pytest.approx(lock)


@pytest.mark.skipif(not fused.ENABLED, reason="times the compiled kernels")
def test_the_kernel_clock_times_the_kernels_on_their_threads_and_puts_them_back():
    from benchmarks.profile_step import NOGIL_KERNELS, kernel_clock

    before = [getattr(module, name) for module, names in NOGIL_KERNELS for name in names]
    env = gym.make_vec(
        "rmp_gym/GoalReaching2D-v0", num_envs=4, vectorization_mode="vector_entry_point"
    )
    env.reset(seed=0)
    with kernel_clock() as inside:
        start = time.thread_time()
        env.step(np.zeros((4, 2)))
        spent = time.thread_time() - start
    assert list(inside) == [threading.get_ident()]
    assert 0 < inside[threading.get_ident()] < spent
    after = [getattr(module, name) for module, names in NOGIL_KERNELS for name in names]
    assert all(a is b for a, b in zip(before, after))
