"""The certified ceiling of a hard preset: per episode, a certified lower bound and an upper bound.

    python -m benchmarks.ceiling --env rmp_gym/ClutteredGoalReaching2D-v0 --episodes 300 \\
        --seed 777000 --budget 1024 --json runs/ceiling/ClutteredGoalReaching2D.json

Episodes are ``train.evaluate``'s: one per instance of a vector env of ``--episodes``
environments reset with ``--seed`` (so they pair with its rows at the same seed and count;
the start digests are checked against ``path-steer``'s row).

- **Lower bound**: ``path-steer`` is evaluated on every episode (``train.evaluate``); each
  episode it fails, unless the upper bound proves it impossible, is searched with the
  projection on, so that every success found is certified (the run also checks: no V rise
  past the tolerance, no collision).  Every rollout of one search batch replays the same
  episode (reset options: layout, start, start velocity, goal) in all ``B`` slots of one
  vector env.  The stages (``STAGES``, in order, until one rollout succeeds within the time
  limit or ``--budget`` rollouts are spent): path-steer variants (other path-field clearances
  and steering gains — other nominals in the crowd — each with held biases of the action: a
  side, a direction, for a while), waypoints (cluttered: steer at a random free point, then
  path-steer), random shooting (piecewise-constant random actions on top of path-steer) and
  a cross-entropy search over piecewise-constant actions (scored by the episode's return).
- **Upper bound** (``benchmarks.sublevel``): reachability inside ``{Φ ≤ V_max}``; for a team,
  the per-robot relaxation.

Writes a JSON with per-episode rows (``path_steer``, ``lower``, ``stage``, ``rollouts``,
``rescue``: the held bias or waypoint that rescued it, ``upper``, ``upper_cell``, ``v0``; on
the cluttered preset, for each episode path-steer fails, ``pass``: a lower bound of the
lowest pass of Φ between start and goal, to set beside ``v_max``) and a summary (rates
with Wilson 95 % intervals), and prints the summary table and what the rescues held
(``details``).  ``--md`` also writes them.
"""

from __future__ import annotations

import argparse
import json
import re
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents.base import PATH_STEER
from benchmarks import sublevel
from rmp_gym.evaluation import step_info
from rmp_gym.sim import lyapunov_rose
from rmp_gym.stats import wilson_interval

CLUTTERED, CROWD = "rmp_gym/ClutteredGoalReaching2D-v0", "rmp_gym/MultiRobotCrowd-v0"
ENVS = (CLUTTERED, CROWD)
#: the search's stages in order
STAGES = ("path-steer-variants", "waypoints", "random-shooting", "cem")
#: path-steer variants: env keywords over ``PATH_STEER`` (per env), each run with the held biases
VARIANTS = {
    CLUTTERED: [
        {"path_clearance": c, "steer_gain": g}
        for c, g in ((0.3, 3.0), (0.5, 3.0), (0.15, 3.0), (0.3, 6.0), (0.3, 1.5))
    ],
    CROWD: [
        {"nominal": n, "steer_gain": g}
        for n, g in (("spiral", 3.0), ("spiral", 6.0), ("sinusoidal", 3.0), ("spiral", 1.5))
    ],
}
#: the upper bound's cell sizes (m), coarse to fine.  The crowd's per-robot grids (eight per
#: episode) cover the ring's box (``CROWD_BOX`` m about the origin; outside it counts as
#: passable); their level is the whole team's V₀, so loose that the coarsest grid decides
UPPER_CELLS = {CLUTTERED: sublevel.CELLS, CROWD: (0.16,)}
CROWD_BOX = 7.0
#: held biases: magnitudes (action units) and durations (s)
BIAS_MAGNITUDES, BIAS_DURATIONS = (0.4, 1.0), (1.5, 4.0)
#: random shooting and CEM: segment length (s) of the piecewise-constant actions
SHOOT_SEGMENT, CEM_SEGMENT = 1.0, 3.0
#: random shooting: batches of it before the CEM
SHOOT_ROUNDS = 1
CEM_ELITE, CEM_STD = 8, 0.5


@dataclass
class Outcome:
    """Per-slot results of one batch of rollouts: ``(B,)`` arrays, and the actions applied
    ``(T, B, A)`` (float32, before the env clips them)."""

    success: np.ndarray
    returns: np.ndarray
    rises: np.ndarray
    collision: np.ndarray
    actions: np.ndarray

    @property
    def certified_success(self) -> np.ndarray:
        """Successes with no V rise past the tolerance and no collision."""
        return certified(self.success, self.rises, self.collision)


def certified(success: np.ndarray, rises: np.ndarray, collision: np.ndarray) -> np.ndarray:
    """``(B,)``: which rollouts succeeded (bool) with no V rise (counts) and no collision
    (bool)."""
    return success & (rises == 0) & ~collision


@dataclass
class Replayer:
    """Vector envs of ``env_id`` made once per keyword set and batch size, each rollout
    replaying one episode (``options``) in every slot."""

    env_id: str
    envs: dict = field(default_factory=dict)

    def env(self, kwargs: dict, batch: int):
        key = (tuple(sorted(kwargs.items())), batch)
        if key not in self.envs:
            self.envs[key] = gym.make_vec(
                self.env_id, num_envs=batch, vectorization_mode="vector_entry_point", **kwargs
            )
        return self.envs[key]

    def run(self, kwargs: dict, options: dict, policy, batch: int, stop_at_success=True):
        """Run ``policy(obs, step) → (B, A)`` from the episode ``options`` in ``batch`` slots,
        projection on, to each slot's end (or the first certified success)."""
        env = self.env(dict(kwargs, projection=True), batch)
        obs, info = env.reset(options=options)
        prev_v = np.asarray(info["lyapunov"], dtype=float).copy()
        live = np.ones(batch, dtype=bool)
        out = {k: np.zeros(batch) for k in ("success", "returns", "rises", "collision")}
        log = []
        while live.any():
            action = np.asarray(policy(obs, len(log)), dtype=np.float32)
            log.append(action)
            obs, reward, term, trunc, info = env.step(action)
            done = np.asarray(term) | np.asarray(trunc)
            s = step_info(info, done)
            v = np.asarray(s["lyapunov"], dtype=float)
            out["returns"][live] += np.asarray(reward, dtype=float)[live]
            out["rises"][live] += lyapunov_rose(prev_v, v)[live]
            out["collision"][live] = np.maximum(out["collision"][live], s["collision"][live])
            out["success"][live] = np.asarray(s["is_success"], dtype=float)[live]
            prev_v = np.where(done, np.asarray(info["lyapunov"], dtype=float), v)
            live &= ~done
            won = certified(out["success"].astype(bool), out["rises"], out["collision"] > 0)
            if stop_at_success and won.any():
                break
        return Outcome(
            out["success"].astype(bool),
            out["returns"],
            out["rises"],
            out["collision"].astype(bool),
            np.stack(log),
        )

    def close(self):
        for env in self.envs.values():
            env.close()
        self.envs.clear()


def piecewise(plans: np.ndarray, segment: int):
    """The policy of piecewise-constant actions ``plans`` ``(B, S, A)``, each held for
    ``segment`` steps (the last one to the end)."""

    def policy(obs, step):
        return plans[:, min(step // segment, plans.shape[1] - 1)]

    return policy


def waypoint_policy(points: np.ndarray, release: float, gain: float = 1.0):
    """Push with ``gain`` (action units, world frame) towards ``points`` ``(B, 2)`` until within
    ``release`` m of it, then zero (path-steer's own steering goes on); the cluttered
    observation's first two entries are the position."""
    reached = np.zeros(len(points), dtype=bool)

    def policy(obs, step):
        d = points - obs[:, :2]
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        reached[:] |= dist[:, 0] < release
        return np.where(reached[:, None], 0.0, gain * d / np.maximum(dist, 1e-9))

    return policy


# -- the episodes ---------------------------------------------------------------------------
@dataclass
class Episode:
    """One evaluation episode: its reset ``options``, ``V`` at its start, its start digest and
    the task's instance it was drawn in (for the upper bound)."""

    index: int
    options: dict
    v0: float
    digest: str


def draw_episodes(env_id: str, episodes: int, seed: int):
    """The ``episodes`` episodes ``train.evaluate`` meets at ``seed`` and the task that holds
    them (instance ``i`` is episode ``i``)."""
    from train.evaluate import start_digests

    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point")
    digests = start_digests(env, seed)
    core = env.unwrapped.core
    q, qd, v0 = core.start_state
    shape = core.position_shape
    out = []
    for i in range(episodes):
        options = {
            "start": q[i].reshape(shape).copy(),
            "start_velocity": qd[i].reshape(shape).copy(),
            "goal": core.task.goal[i].reshape(shape).copy(),
        }
        if hasattr(core.task, "obstacles"):
            options["obstacles"] = core.task.obstacles[i].copy()
        out.append(Episode(i, options, float(v0[i]), digests[i]))
    return out, core.task, env


# -- the upper bound ------------------------------------------------------------------------
def upper_bound(env_id: str, task, episode: Episode, steps: int, cells=None):
    """``(possible, cell)``: the sublevel-set verdict of one episode (``benchmarks.sublevel``)
    and the cell size (m) that gave it; ``cells`` default: ``UPPER_CELLS``."""
    cells = UPPER_CELLS[env_id] if cells is None else cells
    v_max = sublevel.level(episode.v0, steps)
    i, o = episode.index, episode.options
    if env_id == CLUTTERED:
        phi, box = sublevel.cluttered_potential(task, i)
        radius = task.params.success_radius
        return sublevel.reachable(phi, v_max, o["start"], o["goal"], radius, box, cells)
    cell, box = 0.0, (-CROWD_BOX, CROWD_BOX, -CROWD_BOX, CROWD_BOX)
    for r in range(task.num_robots):
        phi = sublevel.robot_potential(task, i, r)
        g = o["goal"][r]
        ok, used = sublevel.reachable(
            phi, v_max, o["start"][r], g, task.params.success_radius, box, cells, open_box=True
        )
        cell = max(cell, used)
        if not ok:
            return False, used
    return True, cell


def pass_height(task, episode: Episode) -> float:
    """A lower bound of the lowest pass of Φ between a cluttered episode's start and its
    success disc, on the finest grid (``sublevel.pass_level``)."""
    phi, box = sublevel.cluttered_potential(task, episode.index)
    o = episode.options
    radius, cell = task.params.success_radius, UPPER_CELLS[CLUTTERED][-1]
    return sublevel.pass_level(phi, o["start"], o["goal"], radius, box, cell)


# -- the search -----------------------------------------------------------------------------
def held_biases(env_id: str, episode: Episode, steps_per_s: float, rng) -> list[tuple]:
    """Biases of the action held for a while, then zero: ``(bias (A,), steps held, label)``
    each.  Cluttered: eight directions in the frame of goal − start (0° at the goal, 90° to
    its left) at each magnitude and duration; crowd: each robot pushed to one side of its
    goal − start (all left, all right, and six random patterns of sides), at each magnitude
    and duration."""
    o = episode.options
    delta = (o["goal"] - o["start"]).reshape(-1, 2)
    unit = delta / np.linalg.norm(delta, axis=1, keepdims=True)
    left = np.stack([-unit[:, 1], unit[:, 0]], axis=1)
    if env_id == CLUTTERED:
        angles = np.arange(8) * np.pi / 4
        c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
        dirs = (c * unit + s * left)[:, None, :]  # (8, 1, 2)
        names = [f"{45 * k}°" for k in range(8)]
    else:
        n = len(unit)
        signs = rng.choice([-1.0, 1.0], size=(6, n))
        signs = np.concatenate([np.ones((1, n)), -np.ones((1, n)), signs])
        dirs = signs[..., None] * left  # (8, N, 2)
        names = ["all left", "all right"] + [f"sides {k}" for k in range(1, 7)]
    plans = []
    for m in BIAS_MAGNITUDES:
        for d in BIAS_DURATIONS:
            for x, name in zip(dirs, names):
                steps = int(round(d * steps_per_s))
                plans.append((m * x.reshape(-1), steps, f"{name} ×{m:g} for {d:g} s"))
    return plans


def stages(env_id: str, episode: Episode, batch: int, steps: int, steps_per_s: float, rng):
    """The search as a generator: yields ``(stage, kwargs, make, n, labels)`` batches,
    ``make(m)`` the policy of the batch's first ``m ≤ n`` rollouts and ``labels`` what each
    rollout holds (or ``None``), and receives each batch's ``Outcome``."""
    base = dict(PATH_STEER[env_id])
    A = np.asarray(episode.options["start"]).size
    # 1. path-steer variants, each with zero action and the held biases
    biases = held_biases(env_id, episode, steps_per_s, rng)
    for variant in VARIANTS[env_id]:
        n = len(biases) + 1
        held = np.zeros((n, steps, A), dtype=np.float32)
        for k, (bias, length, _) in enumerate(biases, start=1):
            held[k, :length] = bias
        kwargs, labels = dict(base, **variant), ["zero action"] + [b[2] for b in biases]
        make = lambda m, held=held: piecewise(held[:m], 1)  # noqa: E731
        yield "path-steer-variants", kwargs, make, n, labels
    # 2. waypoints (cluttered): a random free point, then path-steer
    if env_id == CLUTTERED:
        obstacles = episode.options["obstacles"]
        points = rng.uniform(-4.5, 4.5, (64 * batch, 2))
        gap = np.linalg.norm(points[:, None] - obstacles[:, :2], axis=2) - obstacles[:, 2]
        points = points[gap.min(axis=1) > 0.5][:batch]
        labels = [f"waypoint ({x:.2f}, {y:.2f})" for x, y in points]
        yield "waypoints", base, lambda m: waypoint_policy(points[:m], 0.5), len(points), labels
    # 3. random shooting on top of path-steer
    seg = int(round(SHOOT_SEGMENT * steps_per_s))
    S = -(-steps // seg)
    for _ in range(SHOOT_ROUNDS):
        scale = rng.choice([0.25, 0.5, 1.0], size=(batch, 1, 1))
        plans = (scale * rng.uniform(-1, 1, (batch, S, A))).astype(np.float32)
        make = lambda m, plans=plans: piecewise(plans[:m], seg)  # noqa: E731
        yield "random-shooting", base, make, batch, None
    # 4. CEM over piecewise-constant actions, scored by return
    seg = int(round(CEM_SEGMENT * steps_per_s))
    S = -(-steps // seg)
    mean, std = np.zeros((S, A)), np.full((S, A), CEM_STD)
    while True:
        plans = np.clip(mean + std * rng.standard_normal((batch, S, A)), -1, 1)
        plans = plans.astype(np.float32)
        make = lambda m, plans=plans: piecewise(plans[:m], seg)  # noqa: E731
        outcome = yield "cem", base, make, batch, None
        elite = plans[: len(outcome.returns)][np.argsort(-outcome.returns)[:CEM_ELITE]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.05


@dataclass
class Rescue:
    """A certified success found by the search: its stage, the env keywords, the actions it
    applied ``(T, A)`` (replayable through a fresh env, ``replay``) and what the rollout held
    (a held bias, a waypoint; ``None`` for random and CEM plans)."""

    stage: str
    kwargs: dict
    actions: np.ndarray
    label: str | None = None


def search(replayer: Replayer, episode: Episode, budget: int, batch: int, seed: int):
    """``(rescue or None, rollouts used)``: the stages in order until a certified success or
    ``budget`` rollouts."""
    env = replayer.env(dict(PATH_STEER[replayer.env_id], projection=True), 1)
    steps = env.unwrapped.max_episode_steps
    steps_per_s = 1.0 / env.unwrapped.core.dt
    rng = np.random.default_rng([seed, episode.index])
    gen = stages(replayer.env_id, episode, batch, steps, steps_per_s, rng)
    used, outcome = 0, None
    try:
        while True:
            stage, kwargs, make, n, labels = gen.send(outcome)
            if used >= budget:
                return None, used
            n = min(n, budget - used)
            if n == 0:  # a stage with nothing to try (no waypoint in free space): the next
                outcome = None
                continue
            outcome = replayer.run(kwargs, episode.options, make(n), n)
            used += n
            won = np.flatnonzero(outcome.certified_success)
            if len(won):
                label = None if labels is None else labels[won[0]]
                return Rescue(stage, kwargs, outcome.actions[:, won[0]], label), used
    finally:
        gen.close()


def replay(env_id: str, rescue: Rescue, options: dict) -> Outcome:
    """The rescue's actions, open loop, through a fresh single env of its keywords."""
    replayer = Replayer(env_id)
    actions = rescue.actions
    try:
        return replayer.run(
            rescue.kwargs,
            options,
            lambda obs, step: actions[min(step, len(actions) - 1)][None],
            1,
            stop_at_success=False,
        )
    finally:
        replayer.close()


# -- the command ----------------------------------------------------------------------------
def rate(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return {"count": int(k), "rate": k / n, "ci": [lo, hi]}


def ceiling(
    env_id: str, episodes: int, seed: int, budget: int, batch: int, first=None, log=None
) -> dict:
    """The ceiling's rows and summary (see the module docstring) over the ``first`` episodes
    (all if ``None``) of the ``episodes`` that ``train.evaluate`` draws at ``seed``."""
    from train.evaluate import evaluate_controller

    if env_id not in ENVS:
        raise ValueError(f"the ceiling covers {', '.join(ENVS)}, not {env_id}")
    if budget < 0 or batch < 1:
        raise ValueError(f"need budget ≥ 0 and batch ≥ 1, got {budget} and {batch}")
    log = log or (lambda text: print(text, flush=True))
    first = episodes if first is None else first
    if not 1 <= first <= episodes:
        raise ValueError(f"first must lie in [1, episodes = {episodes}], got {first}")
    clock = {}
    t0 = time.perf_counter()
    row = evaluate_controller("path-steer", env_id, episodes, seed)
    clock["path_steer_s"] = time.perf_counter() - t0
    drawn, task, draw_env = draw_episodes(env_id, episodes, seed)
    if [e.digest for e in drawn] != row["per_episode"]["start"]:
        raise RuntimeError("the replayed episodes differ from path-steer's: not paired")
    steps = draw_env.unwrapped.max_episode_steps
    t0 = time.perf_counter()
    uppers = [upper_bound(env_id, task, e, steps) for e in drawn[:first]]
    clock["upper_bound_s"] = time.perf_counter() - t0
    replayer = Replayer(env_id)
    rows = []
    t0 = time.perf_counter()
    for e, (possible, cell) in zip(drawn[:first], uppers):
        ps = bool(row["per_episode"]["success"][e.index])
        r = {"index": e.index, "start": e.digest, "v0": e.v0, "path_steer": ps}
        r.update(upper=possible, upper_cell=cell, lower=ps, stage="path-steer" if ps else None)
        if env_id == CLUTTERED and not ps:  # how close the episode comes to impossible
            r["pass"] = pass_height(task, e)
            r["v_max"] = sublevel.level(e.v0, steps)
        r["rollouts"] = 0
        if not ps and possible and budget:
            rescue, r["rollouts"] = search(replayer, e, budget, batch, seed)
            if rescue is not None:
                r.update(lower=True, stage=rescue.stage, rescue=rescue.label)
                r["rescue_env"] = {k: rescue.kwargs[k] for k in sorted(rescue.kwargs)}
            took = time.perf_counter() - t0
            log(
                f"  episode {e.index}: {r['stage'] or 'not rescued'}, "
                f"{r['rollouts']} rollouts, {took:.0f} s"
            )
        rows.append(r)
    clock["search_s"] = time.perf_counter() - t0
    replayer.close()
    draw_env.close()
    n = len(rows)
    count = lambda key: sum(bool(r[key]) for r in rows)  # noqa: E731
    summary = {
        "contradictions": sum(r["lower"] and not r["upper"] for r in rows),
        "episodes": n,
        "path_steer": rate(count("path_steer"), n),
        "lower": rate(count("lower"), n),
        "upper": rate(count("upper"), n),
        "rescued": sum(r["lower"] and not r["path_steer"] for r in rows),
        "impossible": n - count("upper"),
        "searched": sum(r["rollouts"] > 0 for r in rows),
        "rollouts": sum(r["rollouts"] for r in rows),
        "rescued_by_stage": {s: sum(r["stage"] == s for r in rows) for s in STAGES},
    }
    return {
        "env": env_id,
        "seed": seed,
        "episodes": episodes,
        "first": first,
        "budget": {"rollouts_per_failed_episode": budget, "batch": batch},
        "upper_bound": {
            "method": "sublevel set" if env_id == CLUTTERED else "per-robot sublevel set",
            "cells_m": list(UPPER_CELLS[env_id]),
            "max_cells": sublevel.MAX_CELLS,
        },
        "seconds": clock,
        "summary": summary,
        "per_episode": rows,
    }


def table(result: dict) -> str:
    """The summary as a markdown table."""
    s = result["summary"]

    def cell(key):
        v = s[key]
        return (
            f"{v['rate']:.3g} [{v['ci'][0]:.3g}, {v['ci'][1]:.3g}] ({v['count']}/{s['episodes']})"
        )

    lines = [
        "| episodes | path-steer | certified lower bound | upper bound | rescued | impossible "
        "| rollouts (episodes searched) |",
        "|---|---|---|---|---|---|---|",
        f"| {s['episodes']} | {cell('path_steer')} | {cell('lower')} | {cell('upper')} "
        f"| {s['rescued']} | {s['impossible']} | {s['rollouts']} ({s['searched']}) |",
    ]
    by = ", ".join(f"{k}: {v}" for k, v in s["rescued_by_stage"].items())
    return "\n".join(lines) + f"\n\nRescued by stage: {by}.\n"


def tally(values) -> str:
    """``"a: 3, b: 1"``: how often each value occurs, most frequent first."""
    return ", ".join(f"{k}: {n}" for k, n in Counter(values).most_common())


def held_parts(label: str) -> tuple[str, str, str]:
    """``(pattern, magnitude, duration)`` of a held bias's label (``held_biases``: e.g.
    ``"all left ×1 for 4 s"``); a label of another kind is its own pattern."""
    match = re.fullmatch(r"(.+) ×(\S+) for (\S+) s", label)
    return match.groups() if match else (label, "–", "–")


def v0_span(rows: list[dict]) -> str:
    """``"lo to hi"``: the range of the rows' V₀."""
    v0 = [r["v0"] for r in rows]
    return f"{min(v0):.4g} to {max(v0):.4g}"


def details(result: dict) -> str:
    """What the rescues held and how close the failures come to impossible, from the
    per-episode rows: the rescuing env keywords where they differ from ``path-steer``'s, the
    held bias's pattern, magnitude (action units) and duration (s), the range of V₀ over all
    episodes and over those ``path-steer`` fails and, on those (cluttered), the lowest pass's
    margin below ``v_max``."""
    rows = result["per_episode"]
    base = PATH_STEER[result["env"]]
    rescued = [r for r in rows if r["lower"] and not r["path_steer"]]
    failed = [r for r in rows if not r["path_steer"]]
    lines = [f"Rescued: {len(rescued)} of the {len(failed)} episodes path-steer fails."]
    if rescued:
        envs = [
            ", ".join(f"{k}={v}" for k, v in r["rescue_env"].items() if base.get(k) != v)
            or "path-steer's"
            for r in rescued
        ]
        held = [held_parts(r["rescue"] or r["stage"]) for r in rescued]
        lines += [
            f"- env keywords: {tally(envs)}",
            f"- held pattern: {tally(h[0] for h in held)}",
            f"- held magnitude: {tally(h[1] for h in held)}",
            f"- held for (s): {tally(h[2] for h in held)}",
        ]
    lines.append(
        f"- V₀: {v0_span(rows)}" + (f"; of the failures: {v0_span(failed)}" if failed else "")
    )
    margins = [(r["v_max"] - r["pass"], r["v_max"]) for r in failed if "pass" in r]
    if margins:
        gap = np.array([m for m, _ in margins])
        rel = np.array([m / v for m, v in margins])
        lines.append(
            f"- lowest pass below v_max: median {np.median(gap):.3g} "
            f"({100 * np.median(rel):.3g} %), least {gap.min():.3g}, most {gap.max():.3g} "
            f"({100 * rel.max():.3g} %)"
        )
    return "\n".join(lines) + "\n"


def headroom_table(result: dict, rows: list[dict]) -> str:
    """The ceiling's bounds and, beside them, each controller's success on the same episodes
    (``rows``: ``train.evaluate`` result rows, with ``projection`` and ``success_rate_ci``):
    its gap to the certified lower bound (the certified headroom it leaves) and, for an
    uncertified controller, its excess over the upper bound (successes no certified policy
    can have: what the certificate costs)."""
    s = result["summary"]
    low, up = s["lower"]["rate"], s["upper"]["rate"]

    def interval(rate, ci):
        return f"{rate:.3g} [{ci[0]:.3g}, {ci[1]:.3g}]"

    lines = [
        "| controller | certified | success | certified lower bound − success "
        "| success − upper bound |",
        "|---|---|---|---|---|",
        f"| upper bound (sublevel set) | – | {interval(up, s['upper']['ci'])} | – | – |",
        f"| certified lower bound (search) | yes | {interval(low, s['lower']['ci'])} | 0 | – |",
    ]
    for row in rows:
        rate, certified = row["success_rate"], bool(row["projection"])
        excess = "–" if certified else f"{rate - up:+.3g}"
        lines.append(
            f"| {row['controller']} | {'yes' if certified else 'no'} "
            f"| {interval(rate, row['success_rate_ci'])} | {low - rate:+.3g} | {excess} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", required=True, choices=ENVS)
    ap.add_argument("--episodes", type=int, default=300, help="episodes drawn (as train.evaluate)")
    ap.add_argument("--first", type=int, help="bound only the first of them (default: all)")
    ap.add_argument("--seed", type=int, default=777000)
    ap.add_argument("--budget", type=int, default=1024, help="rollouts per failed episode")
    ap.add_argument("--batch", type=int, default=64, help="slots of the search's vector env")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--md", type=Path)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    result = ceiling(args.env, args.episodes, args.seed, args.budget, args.batch, args.first)
    result["seconds"]["total_s"] = time.perf_counter() - t0
    text = table(result) + "\n" + details(result)
    print(text)
    for path, body in ((args.json, json.dumps(result, indent=1)), (args.md, text)):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(body)
    if result["summary"]["contradictions"]:  # an episode solved that the bound calls impossible
        raise SystemExit("the upper bound is unsound: see summary.contradictions")


if __name__ == "__main__":
    main()
