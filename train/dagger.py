"""Imitation of a route-choosing expert (DAgger) with the cluttered preset's route action.

    python -m train.dagger --config train/configs/cluttered_dagger.toml --seed 0 --out runs/dagger

The env is the cluttered preset with the route action (``action_frame="route"``): an action
picks the path field that the steering heuristic follows (docs/cluttered.md, "The route
action").  The *expert*, at a state, holds each of ``EXPERT_ACTIONS`` (one per field, no
turn) from that state for ``horizon`` steps, in a copy of the episode reset to that state,
and picks the default field (the zero action: ``path-steer``) if it reaches the goal, else
the field that reaches it soonest, else the default.  It searches, so it runs only in
training; the *learner*, an SB3 ``MlpPolicy`` that acts from the observation alone,
regresses its mean action on the expert's.

Iteration 0 rolls out ``path-steer`` (the untrained learner's action is zero) on
``episodes`` training episodes and records every ``stride``-th state before ``record_steps``;
the continuation of a recorded state under the default field is its own episode (the
potential nominal does not read the time), so only the states of the failed episodes need
the other fields' rollouts.  Each later iteration rolls out the current learner on new
episodes and labels its states: by the expert's rollouts where the learner left the default
field or its episode failed, by the default otherwise (where the learner stayed on it and
reached the goal).  The learner is refitted on all the labels so far after each iteration.

OUT receives ``model.zip`` (an SB3 PPO model whose policy is the learner), ``vecnormalize.pkl``
(the observation statistics of the labelled states) and ``agent.json`` (the env spec, seed,
config, per-iteration counts): the folder loads with ``agents.load_agent`` and evaluates with
``train.evaluate`` like a PPO run.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from train.ppo import env_spec, load_config

#: the expert's held route actions ``(a0, a1)``: the centre of each field's bin, no turn;
#: the default (the middle field) first
EXPERT_ACTIONS = ((0.0, 0.0), (-2.0 / 3.0, 0.0), (2.0 / 3.0, 0.0))
#: iteration i's training episodes are seeded with ``seed · SEED_STRIDE + 7919 · (i + 1)``
#: (clear of the evaluation seeds 5 000, 777 000 and the study's)
SEED_STRIDE = 1_000_003
#: a rollout whose robot is slower than this (m/s) after ``SETTLE`` steps is trapped: at rest
#: away from the goal, where the speed-gated action has no authority and V cannot rise
AT_REST, SETTLE = 1e-3, 40


def make_env(env_id: str, kwargs: dict, n: int, max_episode_steps: int | None = None):
    """The native vector env of ``n`` instances (same-step autoreset)."""
    extra = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
    return gym.make_vec(
        env_id,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        **kwargs,
        **extra,
    )


def still_live(live: np.ndarray, term, qd: np.ndarray, step: int) -> np.ndarray:
    """Which rollouts ``(B,)`` go on after ``step``: those ``live`` that did not terminate
    (``term (B,)``) and, after ``SETTLE`` steps, are not trapped at rest (``qd (B, 2)``) —
    the one rule that ends both the learner's episodes and the expert's rollouts."""
    live = live & ~np.asarray(term)
    if step >= SETTLE:
        live &= np.linalg.norm(qd, axis=1) > AT_REST
    return live


def collect(env_id, kwargs, policy, episodes, seed, stride, record_steps):
    """Roll ``policy(obs) → actions`` out on ``episodes`` seeded episodes; returns the
    recorded states (every ``stride``-th step before ``record_steps``) as a dict of arrays
    (``obs``, ``q``, ``qd``, ``goal``, ``obstacles``, ``episode``, ``step``, ``a0``: the
    policy's ``a[0]`` there) and the per-episode success ``(episodes,)``."""
    env = make_env(env_id, kwargs, episodes)
    obs, _ = env.reset(seed=seed)
    # stepped directly: a finished episode is not reset (its path fields cost time)
    core = env.unwrapped.core
    live, success = np.ones(episodes, bool), np.zeros(episodes, bool)
    rec = {k: [] for k in ("obs", "q", "qd", "goal", "obstacles", "episode", "a0", "step")}
    for step in range(core.max_episode_steps):
        action = core.check_action(policy(obs), episodes)
        moving = np.linalg.norm(core.qd, axis=1) > 10 * AT_REST
        if step % stride == 0 and step < record_steps and (live & moving).any():
            i = np.flatnonzero(live & moving)
            for key, value in (
                ("obs", obs),
                ("q", core.q),
                ("qd", core.qd),
                ("goal", core.task.goal[:, 0]),
                ("obstacles", core.task.obstacles),
                ("a0", action[:, 0, 0]),
            ):
                rec[key].append(np.array(value[i]))
            rec["episode"].append(i)
            rec["step"].append(np.full(len(i), step))
        _, term, _, info = core.step(action)
        obs = core.observe()
        success |= live & np.asarray(info["is_success"])
        live = still_live(live, term, core.qd, step)
        if not live.any():
            break
    env.close()
    return {k: np.concatenate(v) for k, v in rec.items()}, success


#: at most this many expert rollouts run in one batch (each instance holds three path fields)
CHUNK = 512


def expert_outcomes(env_id, kwargs, states, actions, horizon):
    """Steps to the goal ``(n, len(actions))`` (``inf``: not within ``horizon``) of each
    recorded state ``(n,)`` under each held route action, in batches of ``CHUNK``."""
    n, m = len(states["q"]), len(actions)
    per = max(CHUNK // m, 1)
    parts = [
        _outcomes(env_id, kwargs, select(states, np.arange(i, min(i + per, n))), actions, horizon)
        for i in range(0, n, per)
    ]
    return np.concatenate(parts) if parts else np.zeros((0, m))


def _outcomes(env_id, kwargs, states, actions, horizon):
    n, m = len(states["q"]), len(actions)
    env = make_env(env_id, kwargs, n * m, max_episode_steps=horizon)
    rep = lambda x: np.repeat(x, m, axis=0)  # noqa: E731  (state i, action j at i·m + j)
    options = {
        "obstacles": rep(states["obstacles"]),
        "start": rep(states["q"]),
        "start_velocity": rep(states["qd"]),
        "goal": rep(states["goal"]),
    }
    env.reset(seed=0, options=options)
    core = env.unwrapped.core  # stepped directly, as in ``collect``
    held = core.check_action(np.tile(np.asarray(actions, dtype=np.float32), (n, 1)), n * m)
    steps = np.full(n * m, np.inf)
    live = np.ones(n * m, bool)
    for step in range(horizon):
        _, term, _, info = core.step(held)
        hit = live & np.asarray(info["is_success"])
        steps[hit] = step + 1
        live = still_live(live, term, core.qd, step)
        if not live.any():
            break
    env.close()
    return steps.reshape(n, m)


def expert_labels(outcomes: np.ndarray) -> np.ndarray:
    """The expert's choice ``(n,)`` (an index into ``EXPERT_ACTIONS``) from the outcomes
    ``(n, m)``: the default (0) where it reaches the goal or nothing does, else the soonest."""
    soonest = np.argmin(outcomes, axis=1)
    default_ok = np.isfinite(outcomes[:, 0])
    return np.where(default_ok | ~np.isfinite(outcomes.min(axis=1)), 0, soonest)


def label_iteration(env_id, kwargs, states, success, horizon, by_learner: bool):
    """Labels ``(n,)`` of one iteration's states: the expert's where it must be asked (the
    failed episodes' states; after iteration 0 also where the learner left the default
    field), the default elsewhere; and how many states asked it."""
    failed = ~success[states["episode"]]
    labels = np.zeros(len(states["q"]), dtype=int)
    left_default = np.abs(states["a0"]) >= 1.0 / 3.0  # the learner's a[0] off the middle bin
    idx = np.flatnonzero(failed | (left_default & by_learner))
    asked = select(states, idx)
    if by_learner:
        out = expert_outcomes(env_id, kwargs, asked, EXPERT_ACTIONS, horizon)
    else:  # path-steer's own continuation: the default fails from exactly these states
        out = expert_outcomes(env_id, kwargs, asked, EXPERT_ACTIONS[1:], horizon)
        out = np.concatenate([np.full((len(idx), 1), np.inf), out], axis=1)
    labels[idx] = expert_labels(out)
    return labels, len(idx)


def select(states: dict, idx: np.ndarray) -> dict:
    """The recorded states ``idx`` (every array of ``states`` indexed by it)."""
    return {k: v[idx] for k, v in states.items()}


def new_learner(env_id, kwargs, cfg: dict, seed: int):
    """A fresh PPO model (its policy is the learner) and a ``VecNormalize`` for its
    observations, over a one-instance env of ``kwargs``."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    from rmp_gym.wrappers.sb3 import SB3VecEnv

    venv = VecNormalize(
        SB3VecEnv(make_env(env_id, kwargs, 1), seed=seed),
        norm_reward=False,
        clip_obs=10.0,
    )
    d = cfg["dagger"]
    model = PPO(
        "MlpPolicy",
        venv,
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": d.get("net_arch", [64, 64]), "log_std_init": -1.0},
    )
    return model, venv


def fit(model, venv, obs: np.ndarray, targets: np.ndarray, weights: np.ndarray, cfg: dict, rng):
    """Refit the learner's mean action on ``targets`` ``(n, 2)`` (weighted MSE) from the
    observations ``(n, obs_dim)``, after setting the normalisation to their statistics;
    returns the last epoch's mean loss."""
    import torch

    d = cfg["dagger"]
    venv.obs_rms.mean = obs.mean(axis=0).astype(np.float64)
    venv.obs_rms.var = obs.var(axis=0).astype(np.float64) + 1e-8
    venv.obs_rms.count = float(len(obs))
    x = torch.as_tensor(venv.normalize_obs(obs), dtype=torch.float32)
    y = torch.as_tensor(targets, dtype=torch.float32)
    w = torch.as_tensor(weights / weights.mean(), dtype=torch.float32)
    policy = model.policy
    opt = torch.optim.Adam(policy.parameters(), lr=float(d.get("learning_rate", 1e-3)))
    batch = int(d.get("batch_size", 256))
    loss_value = 0.0
    for _ in range(int(d.get("epochs", 30))):
        order = rng.permutation(len(x))
        losses = []
        for start in range(0, len(x), batch):
            b = order[start : start + batch]
            mean = policy.get_distribution(x[b]).distribution.mean
            loss = (w[b] * ((mean - y[b]) ** 2).sum(dim=1)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        loss_value = float(np.mean(losses))
    return loss_value


def learner_policy(model, venv):
    """The learner as ``obs → actions`` (deterministic, clipped to the box)."""

    def act(obs):
        action, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
        return action

    return act


def train(cfg: dict, seed: int, out, config_path: str | None = None) -> Path:
    """Run the DAgger iterations of ``cfg`` (see the module); returns the output folder."""
    import torch

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env_id, kwargs, d = cfg["env"], dict(cfg["env_kwargs"]), cfg["dagger"]
    if kwargs.get("action_frame") != "route":
        raise ValueError(
            "train.dagger needs env_kwargs.action_frame = 'route' (its expert picks routes)"
        )
    model, venv = new_learner(env_id, kwargs, cfg, seed)
    rng = np.random.default_rng(seed)
    data = {"obs": [], "labels": []}
    log, start = [], time.time()
    for it in range(int(d["iterations"])):
        ep_seed = seed * SEED_STRIDE + 7919 * (it + 1)
        policy = (
            (lambda o: np.zeros((len(o), 2), np.float32))
            if it == 0
            else learner_policy(model, venv)
        )
        states, success = collect(
            env_id,
            kwargs,
            policy,
            int(d["episodes"]),
            ep_seed,
            int(d["stride"]),
            int(d["record_steps"]),
        )
        labels, asked = label_iteration(env_id, kwargs, states, success, int(d["horizon"]), it > 0)
        data["obs"].append(states["obs"])
        data["labels"].append(labels)
        obs, lab = np.concatenate(data["obs"]), np.concatenate(data["labels"])
        targets = np.array(EXPERT_ACTIONS)[lab]
        weights = np.where(lab > 0, float(d.get("route_weight", 1.0)), 1.0)
        loss = fit(model, venv, obs, targets, weights, cfg, rng)
        entry = {
            "iteration": it,
            "episode_seed": ep_seed,
            "episodes": int(d["episodes"]),
            "rollout_success": float(success.mean()),
            "states": int(len(labels)),
            "expert_asked": int(asked),
            "labels_off_default": int((labels > 0).sum()),
            "loss": loss,
            "wall_s": round(time.time() - start, 1),
        }
        log.append(entry)
        print(json.dumps(entry), flush=True)
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    record = {
        "algo": "ppo",
        "trainer": "train.dagger",
        "env_spec": env_spec(env_id, kwargs),
        "seed": seed,
        "config": cfg,
        "iterations": log,
        "command": None
        if config_path is None
        else f"python -m train.dagger --config {config_path} --seed {seed} --out {out}",
        "wall_clock_s": round(time.time() - start, 1),
    }
    (out / "agent.json").write_text(json.dumps(record, indent=2))
    print(f"saved {out}/model.zip ({record['wall_clock_s']:.0f} s)", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help="TOML file with every setting")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True, help="output folder")
    args = ap.parse_args(argv)
    train(load_config(args.config), args.seed, args.out, config_path=args.config)


if __name__ == "__main__":
    main()
