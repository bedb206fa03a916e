"""The env-level certificate checks, shared by ``test_envs_guarantee`` and
``test_certificate_mutations`` (which plants bugs in the core and asserts that these checks
fail).

Per step of a rollout (single or vector env) a ``Tally`` counts

* ``v_rises``: V rose by more than ``1e-9·max(1, |V|)`` (the old check);
* ``rate_violations``: ``info["lyapunov_rate"] > info["lyapunov_rate_bound"]`` at the start;
* ``rate_check_failures``: the integrated rate check ``V_after − V_before ≤ ∫ bound dt + ε``
  (``rmp_gym.sim.rate_excess``) failed even after re-integrating the step in up to 64
  substeps (``refine_rate_check``: RK4's error shrinks, a certificate violation does not;
  after the first confirmed failure, later steps past ε are counted without refinement);
* ``fd_failures``: the analytic ``V̇`` reported in ``info`` disagrees with a finite
  difference of ``V`` along the resolved dynamics at the step's start
  (``rmp_gym.sim.fd_lyapunov_rate``) by more than ``FD_RTOL·scale + FD_ERR·fd_err``;
* ``collisions``.

``first`` records the first step at which each check failed.

Rollouts start from the env's random starts or, with ``start="near_goal"``, with the goal
robots within 1.5 σ of their goals and every robot moving (a random velocity each): the goal
metric's curvature ``ξ`` vanishes beyond a few σ of the goal and a rigidly moving formation
never changes its pair distances, so only such states exercise those terms.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

import rmp_gym  # noqa: F401  (registers the environments)
from rmp_gym.sim import fd_lyapunov_rate, rate_excess, refine_rate_check

#: V may rise by this much per step, relative to max(1, |V|) (LYAPUNOV_TOL, the old check).
TOL = 1e-9
#: The finite-difference check's tolerance: ``FD_RTOL`` of the rate's gross size plus
#: ``FD_ERR`` times the difference's own error estimate.  Measured on correct code (every env,
#: nominal and policy, with and without the projection, 7·10⁴ states): ``|fd − V̇|`` stayed
#: below 7 % of this tolerance (below 1.5·10⁻⁹ of the gross size, below 1.05 of the error
#: estimate).  The planted bugs' signal is typically 10⁻⁸ to 10⁻¹ of the gross size.
FD_RTOL, FD_ERR = 1e-9, 2.0
CHECKS = ("v_rise", "rate_bound", "integrated", "fd", "collision")


@dataclass
class Tally:
    """Counts of certificate failures over the steps of one rollout (see the module)."""

    steps: int = 0
    v_rises: int = 0
    rate_violations: int = 0
    collisions: int = 0
    max_rise: float = 0.0
    coarse_excess: int = 0  # steps past ε at the env's dt, before refinement
    rate_check_failures: int = 0
    max_excess: float = -np.inf  # the largest excess after refinement (V units)
    fd_checked: int = 0
    fd_failures: int = 0
    max_fd_ratio: float = 0.0  # the largest |fd − V̇| / tolerance
    first: dict = field(default_factory=dict)  # check name -> first failing step

    def _fail(self, check, step, count):
        if count:
            self.first.setdefault(check, step)

    def add(self, step, pre, info, fd=None, refine=True, cost=True):
        """Account for one step: ``pre`` the ``PreStep`` record, ``info`` the step's own info
        arrays (batched), ``fd`` the start state's ``fd_lyapunov_rate`` result or ``None``;
        ``cost``: also assert that the step's safe-RL cost is the rule (``check_cost``) for
        the V in ``info``."""
        V0, V1 = pre.V, np.asarray(info["lyapunov"], dtype=float)
        tol = TOL * np.maximum(1.0, np.abs(V0))
        rise = V1 - V0
        self.steps += rise.size
        n = int(np.sum(rise > tol))
        self.v_rises += n
        self._fail("v_rise", step, n)
        self.max_rise = max(self.max_rise, float(np.max(rise - tol)))
        rate = np.asarray(info["lyapunov_rate"]) - np.asarray(info["lyapunov_rate_bound"])
        n = int(np.sum(rate > tol))
        self.rate_violations += n
        self._fail("rate_bound", step, n)
        n = int(np.sum(info["collision"]))
        self.collisions += n
        self._fail("collision", step, n)
        if cost:
            check_cost(info, rise > tol, pre.margin)
        self._integrated(step, pre, V1, np.asarray(info["lyapunov_bound_integral"]), refine)
        if fd is not None:
            self._fd(step, fd, np.asarray(info["lyapunov_rate"], dtype=float))

    def _integrated(self, step, pre, V1, bound_integral, refine):
        assert np.all(bound_integral <= 0.0), "the certified rate is never positive"
        excess = rate_excess(pre.V, V1, bound_integral)
        bad = np.flatnonzero(excess > 0.0)
        self.coarse_excess += len(bad)
        # once a failure is confirmed, later steps past ε count unrefined (a broken
        # certificate fails most steps, and each refinement costs 84 periods)
        if len(bad) and refine and not self.rate_check_failures:
            sim = pre.simulator.take(bad)
            excess[bad], _ = refine_rate_check(
                sim, pre.q[bad], pre.qd[bad], pre.t[bad], {"goal": pre.action[bad]}
            )
        n = int(np.sum(excess > 0.0))
        self.rate_check_failures += n
        self._fail("integrated", step, n)
        self.max_excess = max(self.max_excess, float(np.max(excess)))

    def _fd(self, step, fd, reported):
        vdot, estimate, err, scale = fd
        # info reports the tree's own analytic V̇ at the step's start, under the applied action
        np.testing.assert_allclose(reported, vdot, rtol=1e-12, atol=1e-12 * scale.max())
        ratio = np.abs(estimate - reported) / (FD_RTOL * scale + FD_ERR * err)
        self.fd_checked += ratio.size
        n = int(np.sum(ratio > 1.0))
        self.fd_failures += n
        self._fail("fd", step, n)
        self.max_fd_ratio = max(self.max_fd_ratio, float(np.max(ratio)))

    def failed(self, checks) -> bool:
        """Whether ``checks`` (a name of ``CHECKS`` or several) failed at some step."""
        checks = (checks,) if isinstance(checks, str) else checks
        return any(check in self.first for check in checks)


@dataclass
class PreStep:
    """What a step starts from: state ``q, qd (B, n)``, time ``t (B,)``, ``V (B,)``, the
    clipped action ``(B, G, 2)`` and the tree and simulator of that step (snapshots: an
    autoreset within the step changes the env's goals and layouts)."""

    q: np.ndarray
    qd: np.ndarray
    t: np.ndarray
    V: np.ndarray
    action: np.ndarray
    tree: object
    simulator: object
    margin: float  # the core's near-miss clearance of the safe-RL cost (task units)

    @classmethod
    def capture(cls, core, action, n=None):
        simulator = core.task.simulator.take(np.arange(core.batch))
        return cls(
            core.q.copy(),
            core.qd.copy(),
            core.t.copy(),
            core.V.copy(),
            core.check_action(action, n),
            simulator.tree,
            simulator,
            core.cost_margin,
        )

    def fd(self):
        return fd_lyapunov_rate(self.tree, self.q, self.qd, self.t, {"goal": self.action})

    def take(self, index):
        """The record of instances ``index`` (int array)."""
        return PreStep(
            self.q[index],
            self.qd[index],
            self.t[index],
            self.V[index],
            self.action[index],
            self.tree.take(index),
            self.simulator.take(index),
            self.margin,
        )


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


def near_goal_options(task, rng, n=None):
    """``reset`` options that put the goal robots of ``n`` instances (``None``: one, unbatched)
    within 1.5 σ of their goals (σ of the goal attractor), the other robots moved along
    rigidly, every robot with a random velocity (up to 1 task unit/s per axis, 0.2 for the
    formation's slow robots)."""
    m = 1 if n is None else n
    p = task.params
    for _ in range(100):
        q, _, goal = task.sample(rng, m)
        angle = rng.uniform(0, 2 * np.pi, (m, task.num_goals))
        radius = p.attractor.sigma * rng.uniform(0, 1.5, (m, task.num_goals))
        offset = radius[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        points = task.positions(q)  # (m, N, 2)
        spots = goal + offset  # (m, G, 2): where the goal robots start
        if task.num_goals == task.num_robots:
            points = spots
        else:  # one goal robot, the leader: move the whole team with it
            points = points + (spots[:, 0] - points[:, p.leader])[:, None]
        q = points.reshape(m, -1)
        if np.all(task.clearance(q) > 0.1):
            break
    speed = 0.2 if task.num_goals < task.num_robots else 1.0
    qd = rng.uniform(-speed, speed, q.shape)
    shape = (m, task.num_robots, 2) if task.num_robots > 1 else (m, 2)
    options = {
        "start": q.reshape(shape),
        "start_velocity": qd.reshape(shape),
        "goal": goal if task.num_goals > 1 else goal[:, 0],
    }
    return options if n is not None else {k: v[0] for k, v in options.items()}


def _batched(info):
    """A single env's info as batch-one arrays."""
    return {k: np.atleast_1d(np.asarray(v)) for k, v in info.items()}


def run_single(
    env_id,
    kwargs,
    policy,
    steps,
    seed=0,
    *,
    start="random",
    fd_every=1,
    refine=True,
    stop=None,
) -> Tally:
    """A single-env rollout of ``steps`` steps (episodes reset as they end) from a
    ``"random"`` or ``"near_goal"`` start; every ``fd_every``-th step start gets the
    finite-difference check; ``stop``: a check name (or several), end the rollout at its
    first failure."""
    env = gym.make(env_id, **kwargs)
    core = env.unwrapped.core
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    if start == "near_goal":
        _, info = env.reset(options=near_goal_options(core.task, rng))
    tally, dim = Tally(), env.action_space.shape[0]
    for k in range(steps):
        action = policy(rng, info["velocity"], dim).astype(np.float32)
        pre = PreStep.capture(core, action)
        fd = pre.fd() if k % fd_every == 0 else None
        _, _, term, trunc, info = env.step(action)
        tally.add(k, pre, _batched(info), fd, refine)
        if stop is not None and tally.failed(stop):
            break
        if term or trunc:
            _, info = env.reset()
    env.close()
    return tally


#: The info keys a ``Tally`` reads.
STEP_KEYS = (
    "lyapunov",
    "lyapunov_rate",
    "lyapunov_rate_bound",
    "lyapunov_bound_integral",
    "collision",
    "cost",
    "cost_collision",
    "cost_near_miss",
    "cost_lyapunov",
    "min_clearance",
)


def check_cost(info: dict, rose: np.ndarray, margin: float):
    """The step's safe-RL cost in ``info`` is the documented rule, recomputed here from the
    step's clearance and its V rise ``rose (B,)``: a part for contact, for a near miss within
    ``margin`` without contact, and for V rising; the cost is their sum."""
    clearance = np.asarray(info["min_clearance"], dtype=float)
    parts = {
        "cost_collision": clearance <= 0.0,
        "cost_near_miss": (clearance > 0.0) & (clearance < margin),
        "cost_lyapunov": rose,
    }
    np.testing.assert_array_equal(info["cost_collision"], np.asarray(info["collision"], float))
    for key, expected in parts.items():
        np.testing.assert_array_equal(info[key], expected.astype(float), err_msg=key)
    np.testing.assert_array_equal(info["cost"], sum(p.astype(float) for p in parts.values()))


def step_info(info, done):
    """The step's own info per env (a finished env's is in ``final_info``: SAME_STEP)."""
    out = {k: np.array(info[k]) for k in STEP_KEYS}
    if done.any():
        for k in out:
            out[k][done] = info["final_info"][k][done]
    return out


def run_vector(
    env_id,
    kwargs,
    policy,
    steps,
    num_envs=6,
    seed=0,
    *,
    mode=AutoresetMode.SAME_STEP,
    start="random",
    fd_every=1,
    refine=True,
    stop=None,
) -> Tally:
    """``run_single`` for the native vector env of ``num_envs`` instances, autoreset in
    ``mode``: with ``NEXT_STEP`` an instance that finished resets in the next step, which is
    not a step of its dynamics and is not tallied."""
    env = gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        autoreset_mode=mode,
        **kwargs,
    )
    core = env.unwrapped.core
    rng = np.random.default_rng(seed)
    _, info = env.reset(seed=seed)
    if start == "near_goal":
        _, info = env.reset(options=near_goal_options(core.task, rng, num_envs))
    tally, dim = Tally(), env.single_action_space.shape[0]
    done = np.zeros(num_envs, dtype=bool)
    for k in range(steps):
        velocity = info["velocity"].reshape(num_envs, -1)
        actions = np.stack([policy(rng, velocity[i], dim) for i in range(num_envs)])
        actions = actions.astype(np.float32)
        pre = PreStep.capture(core, actions, num_envs)
        fd = pre.fd() if k % fd_every == 0 else None
        _, _, term, trunc, info = env.step(actions)
        if mode == AutoresetMode.SAME_STEP:
            tally.add(k, pre, step_info(info, term | trunc), fd, refine)
        elif not done.all():
            live = np.flatnonzero(~done)
            own = {key: np.asarray(info[key])[live] for key in STEP_KEYS}
            fd = None if fd is None else tuple(x[live] for x in fd)
            tally.add(k, pre.take(live), own, fd, refine)
        done = term | trunc
        if stop is not None and tally.failed(stop):
            break
    env.close()
    return tally


def assert_certified(tally: Tally):
    """Every check of the module held on every step."""
    assert tally.v_rises == 0, f"V rose in {tally.v_rises} steps (by up to {tally.max_rise:g})"
    assert tally.rate_violations == 0, f"V̇ > bound at {tally.rate_violations} step starts"
    assert tally.rate_check_failures == 0, (
        f"V fell slower than certified in {tally.rate_check_failures} steps "
        f"(excess up to {tally.max_excess:g} after refinement)"
    )
    assert tally.fd_failures == 0, (
        f"analytic V̇ ≠ finite difference at {tally.fd_failures} of {tally.fd_checked} states "
        f"(up to {tally.max_fd_ratio:g} × tolerance)"
    )
    assert tally.collisions == 0
