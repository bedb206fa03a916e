"""Train the cluttered preset's held route selector (``agents.route_select``).

    python -m train.route_select --out runs/route_select

A contextual bandit over each episode's start.  On ``--episodes`` training episodes (seeds
clear of the evaluation seeds 5 000 and 777 000) every choice of ``CATALOGUE`` (a route action
held from the start, ``agents.route_select``) is rolled out, projection on, and its outcome
recorded: a *certified success* (the goal reached with no V rise past the tolerance and no
collision; ``benchmarks.ceiling.certified``) and its time.  Every choice meets the same
episodes, so each episode's row says what every choice would have done (full feedback).  An
MLP over the first observation's features (``agents.route_select.features``) is fitted to the
choices' successes, by ``--output`` (``fit_mlp``): ``policy`` (the default) fits a softmax
policy over the choices to the most expected certified successes, ``success`` a sigmoid per
choice to each one's successes (cross-entropy).  The margin by which another choice must
beat path-steer's score is chosen by K-fold cross-validation on these training episodes (the
rule's net episodes won against path-steer, summed over the folds' held-out parts), and the
final MLP is fitted on all of them.

OUT receives the rollouts (``data_<i>.npz``, one per chunk of ``--chunk`` episodes, reused by
a later run with the same settings; ``--workers`` processes roll the chunks out at once),
``agent.json`` (the agent: ``agents.route_select.load_route_select``) and prints what the
catalogue's oracle, the best fixed choice and the learned rule reach on the training episodes.
Deterministic given ``--seed``, whatever ``--workers``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents.route_select import (
    ENV_ID,
    ENV_KWARGS,
    OUTPUTS,
    RouteSelectAgent,
    choose,
    held_actions,
)
from benchmarks.ceiling import certified
from rmp_gym.sim import lyapunov_rose
from rmp_gym.sim.threads import ENV_VAR

#: the choices ``(a0, a1, hold)``: route field ``a0`` (−2/3: 0.2 m, 0: 0.3 m, 2/3: 0.5 m) held
#: for the whole episode, turn ``a1`` (× 60°) for the first ``hold`` control periods; 0 is
#: path-steer, 1–4 ``benchmarks.route_probe``'s held probes, 5–6 the wide field with a turn
#: to either side for its first 3 s (the shape of the certified ceiling's rescues)
CATALOGUE = (
    (0.0, 0.0, 0),
    (-2.0 / 3.0, 0.0, 0),
    (2.0 / 3.0, 0.0, 0),
    (0.0, -0.3, 1200),
    (0.0, 0.3, 1200),
    (2.0 / 3.0, -0.5, 60),
    (2.0 / 3.0, 0.5, 60),
)
#: training chunk ``i`` (``chunk`` episodes) is seeded ``seed · SEED_STRIDE + 104 729 · (i + 1)``
SEED_STRIDE = 1_000_003
#: a rollout slower than this (m/s) after ``SETTLE`` control periods is trapped: at rest away
#: from the goal, where the speed-gated action has no authority and V cannot rise
AT_REST, SETTLE = 1e-3, 40


def rollouts(choices, episodes: int, seed: int, env_kwargs: dict) -> dict:
    """Every choice of ``choices`` ``(C, 3)`` on the ``episodes`` episodes of ``seed`` (those
    ``train.evaluate`` meets at that seed and count) in the env of ``env_kwargs``, projection
    on: ``obs0`` ``(N, obs_dim)`` (the first observation) and per episode and choice
    ``(N, C)``: ``success`` (certified), ``time`` (s; ``inf`` where not), ``rises`` (V rises)
    and ``collision``."""
    choices = np.asarray(choices, dtype=float)
    env = gym.make_vec(
        ENV_ID, num_envs=episodes, vectorization_mode="vector_entry_point", **env_kwargs
    )
    out = {k: np.zeros((episodes, len(choices))) for k in ("success", "time", "rises", "collision")}
    for c, choice in enumerate(choices):
        obs, info = env.reset(seed=seed)
        if c == 0:
            out["obs0"] = obs.copy()
        res = _rollout(env, np.tile(choice, (episodes, 1)), np.asarray(info["lyapunov"], float))
        for key, value in res.items():
            out[key][:, c] = value
    env.close()
    out["success"] = certified(out["success"] > 0, out["rises"], out["collision"] > 0)
    out["time"] = np.where(out["success"], out["time"], np.inf)
    return out


def _rollout(env, choices: np.ndarray, v0: np.ndarray) -> dict:
    """One episode per slot of the reset vector env ``env`` under the held ``choices``
    ``(B, 3)``; stepped through its core, so that a finished slot is not reset, and ended for
    a slot at its goal, its time limit, a collision or a trap (``AT_REST``)."""
    core = env.unwrapped.core
    B = len(choices)
    live = np.ones(B, bool)
    res = {k: np.zeros(B) for k in ("success", "time", "rises", "collision")}
    prev_v = v0.copy()
    for step in range(core.max_episode_steps):
        _, term, _, info = core.step(core.check_action(held_actions(choices, step), B))
        v = np.asarray(info["lyapunov"], dtype=float).reshape(B)
        res["rises"][live] += lyapunov_rose(prev_v, v)[live]
        res["collision"][live] = np.maximum(res["collision"][live], info["collision"][live])
        hit = live & np.asarray(info["is_success"], dtype=bool)
        res["success"][hit], res["time"][hit] = 1.0, (step + 1) * core.dt
        prev_v = v
        live &= ~np.asarray(term)
        if step >= SETTLE:
            live &= np.linalg.norm(core.qd.reshape(B, -1), axis=1) > AT_REST
        if not live.any():
            break
    return res


def training_data(
    out: Path,
    episodes: int,
    chunk: int,
    seed: int,
    catalogue=None,
    run=None,
    env_kwargs=None,
    workers: int = 1,
) -> tuple[dict, int]:
    """The rollouts of ``catalogue`` on ``episodes`` training episodes in chunks of ``chunk``
    (``run(catalogue, n, seed, env_kwargs)``; defaults ``CATALOGUE``, ``rollouts`` and
    ``ENV_KWARGS``), each chunk cached in ``out/data_<i>.npz`` and reused if its settings
    (count, seed, catalogue, env keywords) match; concatenated, and how many chunks were
    reused.  With ``workers > 1`` the chunks not cached are rolled out on that many
    processes at once (one kernel thread each); each chunk's episodes and outcomes are the
    same whatever the count."""
    catalogue, run = CATALOGUE if catalogue is None else catalogue, run or rollouts
    env_kwargs = ENV_KWARGS if env_kwargs is None else env_kwargs
    env = json.dumps(env_kwargs, sort_keys=True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    parts, todo = {}, []
    for i in range(-(-episodes // chunk)):
        n = min(chunk, episodes - i * chunk)
        ep_seed = seed * SEED_STRIDE + 104_729 * (i + 1)
        path = out / f"data_{i}.npz"
        settings = np.array([n, ep_seed, *np.ravel(catalogue)], dtype=float)
        if path.exists():
            cached = dict(np.load(path))
            same = np.array_equal(cached.pop("settings"), settings)
            if same and str(cached.pop("env", "")) == env:
                parts[i] = cached
                continue
        todo.append((i, n, ep_seed, path, settings))
    t0, pool = time.time(), None
    if workers > 1 and len(todo) > 1:
        spawn = multiprocessing.get_context("spawn")  # no inherited threads or locks
        pool = ProcessPoolExecutor(min(workers, len(todo)), spawn, _one_kernel_thread)
    with pool or contextlib.nullcontext():
        jobs = [
            pool.submit(run, catalogue, n, s, env_kwargs) if pool else None for _, n, s, *_ in todo
        ]
        for (i, n, ep_seed, path, settings), job in zip(todo, jobs):
            part = job.result() if job else run(catalogue, n, ep_seed, env_kwargs)
            np.savez(path, settings=settings, env=np.array(env), **part)
            parts[i] = part
            rate = part["success"].mean(axis=0).round(3).tolist()
            print(f"chunk {i}: {n} episodes, seed {ep_seed}, {time.time() - t0:.0f} s in, {rate}")
    joined = [parts[i] for i in sorted(parts)]
    return {k: np.concatenate([p[k] for p in joined]) for k in joined[0]}, len(parts) - len(todo)


def _one_kernel_thread() -> None:
    """A rollout worker's start: its kernels run on one thread (``RMP_GYM_NUM_THREADS``),
    so that the workers do not oversubscribe the cores."""
    os.environ[ENV_VAR] = "1"


def fit_mlp(
    x: np.ndarray,
    y: np.ndarray,
    hidden: int,
    seed: int,
    output: str = "success",
    weight_decay: float = 1e-3,
):
    """An MLP (``hidden`` tanh units; 0: none, a linear map) fitted to successes ``y``
    ``(N, C)`` (bool) from normalised features ``x`` ``(N, F)`` by full-batch Adam, on a
    loss plus ``weight_decay`` times the squared weights; returns its layers as numpy
    ``(weight (out, in), bias (out,))`` pairs (``agents.base.mlp_forward``).  The loss, by
    ``output`` (``agents.route_select.OUTPUTS``):

    - ``"success"``: the mean sigmoid cross-entropy of each choice's success (the outputs
      are logits of each choice's chance of success);
    - ``"policy"``: minus the expected success of the softmax policy of the outputs,
      ``mean_i Σ_j softmax(z_i)_j y_ij``, over the episodes whose choices' outcomes differ
      (on the others every policy scores the same; all of them if none differ).  It spends
      the fit on what the choice decides, not on how likely the episode is to succeed at
      all.
    """
    import torch

    torch.manual_seed(seed)
    differ = y.any(axis=1) & ~y.all(axis=1)
    if output == "policy" and differ.any():
        x, y = x[differ], y[differ]
    sizes = [x.shape[1], *([hidden] if hidden else []), y.shape[1]]
    linear = [torch.nn.Linear(a, b, dtype=torch.float64) for a, b in zip(sizes, sizes[1:])]
    xt, yt = torch.as_tensor(x, dtype=torch.float64), torch.as_tensor(y, dtype=torch.float64)
    params = [p for m in linear for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=1e-2)
    for _ in range(FIT_STEPS):
        h = xt
        for i, m in enumerate(linear):
            h = m(h) if i == len(linear) - 1 else torch.tanh(m(h))
        if output == "success":
            loss = torch.nn.functional.binary_cross_entropy_with_logits(h, yt)
        else:
            loss = -(torch.softmax(h, dim=1) * yt).sum(dim=1).mean()
        loss = loss + weight_decay * sum((m.weight**2).sum() for m in linear)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return [(m.weight.detach().numpy().copy(), m.bias.detach().numpy().copy()) for m in linear]


#: full-batch Adam steps of ``fit_mlp``
FIT_STEPS = 1500
#: the margins tried by the cross-validation (probability units)
MARGINS = tuple(np.round(np.arange(0.0, 0.41, 0.02), 2))


def make_agent(
    obs0,
    success,
    hidden,
    seed,
    margin,
    record=None,
    cls=RouteSelectAgent,
    catalogue=None,
    output="success",
):
    """The agent of class ``cls`` over ``catalogue`` (default ``CATALOGUE``) fitted to first
    observations ``obs0`` ``(N, obs_dim)`` and the choices' successes ``(N, C)`` with the
    loss of ``output`` (``fit_mlp``), with ``margin``."""
    catalogue = CATALOGUE if catalogue is None else catalogue
    f = cls.features(obs0)
    mean, std = f.mean(axis=0), f.std(axis=0) + 1e-6
    layers = fit_mlp((f - mean) / std, success.astype(bool), hidden, seed, output)
    return cls(catalogue, mean, std, layers, margin, obs0.shape[1], output, record=record)


def outcome(chosen: np.ndarray, success: np.ndarray) -> dict:
    """What choosing ``chosen`` ``(N,)`` per episode gives, from the rollouts' successes
    ``(N, C)``: its success rate, and the episodes won and lost against path-steer (choice
    0)."""
    got = success[np.arange(len(chosen)), chosen]
    base = success[:, 0]
    return {
        "success": float(got.mean()),
        "won": int((got & ~base).sum()),
        "lost": int((base & ~got).sum()),
        "switched": int((chosen != 0).sum()),
    }


def cross_validate(obs0, success, hidden: int, seed: int, folds: int, **agent) -> dict:
    """Per margin of ``MARGINS``, the rule's outcome on the held-out parts of ``folds``
    folds of the training episodes (an MLP fitted on the rest each time, ``make_agent`` with
    the keywords ``agent``), summed."""
    rng = np.random.default_rng(seed)
    part = rng.permutation(len(obs0)) % folds
    chosen = {m: np.zeros(len(obs0), dtype=int) for m in MARGINS}
    for k in range(folds):
        fitted = make_agent(obs0[part != k], success[part != k], hidden, seed, 0.0, **agent)
        p = fitted.probabilities(obs0[part == k])
        for m in MARGINS:
            chosen[m][part == k] = choose(p, m)
    return {m: outcome(c, success) for m, c in chosen.items()}


def best_margin(cv: dict) -> float:
    """The margin of the most net episodes won (won − lost) in ``cv``; among equals, the
    largest (the rule that leaves path-steer least often)."""
    return max(cv, key=lambda m: (cv[m]["won"] - cv[m]["lost"], m))


def summary(success: np.ndarray) -> dict:
    """Each choice's success rate, the best fixed choice's, the catalogue's oracle's (the
    best choice per episode, knowing the outcomes) and the share of episodes on which every
    choice agrees (all succeed or all fail: nothing to choose) on the rollouts ``(N, C)``."""
    rates = success.mean(axis=0)
    oracle = success.any(axis=1)
    return {
        "choices_agree": float(np.mean(success.all(axis=1) | ~oracle)),
        "per_choice": rates.round(4).tolist(),
        "best_fixed": int(np.argmax(rates)),
        "oracle": float(oracle.mean()),
        "oracle_won": int((oracle & ~success[:, 0]).sum()),
    }


def train(
    out, episodes: int, chunk: int, seed: int, hidden: int, folds: int, output: str, workers: int
) -> Path:
    """Generate (or reuse) the rollouts on ``workers`` processes, cross-validate the margin,
    fit on every training episode with the loss of ``output`` (``fit_mlp``) and save the
    agent to ``out``; returns ``out``."""
    out = Path(out)
    start = time.time()
    data, reused = training_data(out, episodes, chunk, seed, workers=workers)
    command = (
        f"python -m train.route_select --out {out} --episodes {episodes} --chunk {chunk} "
        f"--seed {seed} --hidden {hidden} --folds {folds} --output {output}"
    )
    return fit_and_save(out, data, reused, start, hidden, seed, folds, command, output=output)


def fit_and_save(out: Path, data, reused, start, hidden, seed, folds, command, **agent) -> Path:
    """Cross-validate the margin on the rollouts ``data`` (``training_data``: ``reused``
    chunks of it cached; the run began at ``start``, ``time.time()``), fit on every training
    episode (``make_agent`` with the keywords ``agent``) and save the agent to ``out`` with
    its record (``command``: the line that made it); returns ``out``."""
    import torch

    torch.set_num_threads(1)
    obs0, success = data["obs0"], data["success"].astype(bool)
    facts = summary(success)
    cv = cross_validate(obs0, success, hidden, seed, folds, **agent)
    margin = best_margin(cv)
    print(json.dumps({"training_episodes": len(obs0), **facts}))
    for m in MARGINS:
        print(f"margin {m:.2f}: {cv[m]}")
    print(f"chosen margin {margin} (cross-validated: {cv[margin]})")
    record = {
        "trainer": command.split()[2],
        "command": command,
        "training_episodes": int(len(obs0)),
        "seed": seed,
        "hidden": hidden,
        "catalogue": facts,
        "cross_validated": {str(m): cv[m] for m in MARGINS},
        "margin": margin,
        "rollouts_rises": int(data["rises"].sum()),
        "rollouts_collisions": int(data["collision"].sum()),
    }
    fitted = make_agent(obs0, success, hidden, seed, margin, record=record, **agent)
    record["output"] = fitted.output
    record["fitted"] = outcome(fitted.select(obs0), success)
    record["wall_clock_s"] = round(time.time() - start, 1)  # this run's; reused rollouts: none
    record["reused_chunks"] = reused
    fitted.save(out)
    print(f"saved {out}/agent.json (on its training episodes: {record['fitted']})")
    return out


def arguments(doc: str, episodes: int, output: str) -> argparse.ArgumentParser:
    """The command line of a held-choice selector's training (this module's and
    ``train.team_select``'s): described by ``doc``'s first paragraph, ``episodes`` training
    episodes and the loss of ``output`` (``fit_mlp``) by default."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--episodes", type=int, default=episodes, help="training episodes")
    ap.add_argument("--chunk", type=int, default=256, help="episodes rolled out at once")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hidden", type=int, default=16, help="the MLP's tanh units (0: linear)")
    ap.add_argument("--folds", type=int, default=5, help="cross-validation folds")
    ap.add_argument(
        "--output",
        choices=OUTPUTS,
        default=output,
        help="the MLP's outputs: a softmax policy fitted to the most expected successes, or "
        "each choice's chance of success (fit_mlp)",
    )
    ap.add_argument("--workers", type=int, default=1, help="processes rolling chunks out at once")
    return ap


def parse(ap: argparse.ArgumentParser, argv) -> argparse.Namespace:
    """``argv`` parsed by ``ap`` (``arguments``), its counts checked (a usage error)."""
    args = ap.parse_args(argv)
    for name in ("episodes", "chunk", "workers"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be at least 1")
    if args.folds < 2 or args.hidden < 0:
        ap.error("--folds must be at least 2 and --hidden at least 0")
    return args


def main(argv=None):
    args = parse(arguments(__doc__, 16384, "policy"), argv)
    train(
        args.out,
        args.episodes,
        args.chunk,
        args.seed,
        args.hidden,
        args.folds,
        args.output,
        args.workers,
    )


if __name__ == "__main__":
    main()
