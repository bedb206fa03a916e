"""Train the crowd's side selector (``agents.sides``) from held-side rollouts of path-steer.

    python -m train.sides --out runs/crowd_sides

1. **Data.** ``--episodes`` training episodes (a vector env reset with ``--seed``; the
   held-out evaluation uses seed 777000).  Each is rolled out with path-steer, the
   projection on, and no push; each episode it fails gets ``--patterns`` random patterns of
   sides ``s ∈ {−1, 0, +1}^N`` (all left and all right among them) held at ``--magnitude``
   for ``--hold`` s, and ``--success-episodes`` of the ones it solves get ``--patterns`` too
   (to learn where a push breaks a success).  Each rollout's outcome is certified (success,
   no V rise, no collision: ``benchmarks.ceiling.certified``).
2. **Fit.** The success model ``σ(mean_i b_i + Σ_i (s_i w_i − |s_i| c_i))`` with ``(b, w,
   c)`` a small MLP of each robot's features at t = 0 (``agents.sides.robot_features``),
   logistic loss with weight decay, full batch Adam, on the rollouts of a random 80 % of
   the derangement episodes (the swap layouts' robots are never pushed); the epoch with the
   lowest loss on the other 20 % is kept.
3. **Write.** ``OUT/agent.json`` (the MLP's weights as JSON, hold, magnitude, the command,
   the data's counts and the fit's losses) and ``OUT/data.npz`` (the rollouts).

Deterministic given ``--seed``.  The summary printed (and in ``agent.json``) gives, on the
training episodes, how many path-steer fails (and how many swap-layout episodes it fails),
how many some pattern rescues, what the fixed patterns all left and all right rescued and
broke where they were tried, and the fraction of robots the model pushes.  ``--data`` refits
from a run's ``data.npz``; ``--margin`` pushes only where ``|w| − c`` exceeds it;
``--rule left`` (or ``right``) writes the hand-written rule's agent instead (every robot of a
derangement to that side, no data, no fit).  docs/crowd.md, "A learned side selector", has
the agent's paired result.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents.base import PATH_STEER
from agents.sides import CROWD, SideMLP, held_push, robot_features, swap_robots
from benchmarks.ceiling import certified
from rmp_gym.evaluation import step_info
from rmp_gym.sim import lyapunov_rose

#: slots per vector env of rollouts (the crowd steps fastest at a few hundred)
CHUNK = 256
#: the crowd env's control period (s)
DT = 0.05


def draw(episodes: int, seed: int) -> tuple[np.ndarray, dict]:
    """The observations at t = 0 ``(E, D)`` and reset options (``start``,
    ``start_velocity``, ``goal``: ``(E, N, 2)``) of the episodes a crowd vector env of
    ``episodes`` instances starts at ``seed`` (as ``train.evaluate`` draws them)."""
    env = gym.make_vec(CROWD, num_envs=episodes, vectorization_mode="vector_entry_point")
    obs, _ = env.reset(seed=seed)
    core = env.unwrapped.core
    q, qd, _ = core.start_state
    shape = (episodes, *core.position_shape)
    options = {
        "start": q.reshape(shape).copy(),
        "start_velocity": qd.reshape(shape).copy(),
        "goal": np.array(core.task.goal, dtype=float).reshape(shape),
    }
    env.close()
    return obs, options


def rollouts(options: dict, push: np.ndarray, hold: int, chunk: int = CHUNK):
    """Path-steer, projection on, from episodes ``options`` (arrays ``(R, N, 2)``) with
    ``push`` ``(R, 2N)`` held for ``hold`` steps; ``(certified success (R,) bool, time to
    goal (R,) s, NaN where not solved)``."""
    R = len(push)
    success, times = np.zeros(R, dtype=bool), np.full(R, np.nan)
    kwargs = dict(PATH_STEER[CROWD], projection=True)
    for lo in range(0, R, chunk):
        part = slice(lo, min(lo + chunk, R))
        n = part.stop - part.start
        env = gym.make_vec(CROWD, num_envs=n, vectorization_mode="vector_entry_point", **kwargs)
        _, info = env.reset(options={k: v[part] for k, v in options.items()})
        prev_v = np.asarray(info["lyapunov"], dtype=float).copy()
        live, won = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
        rises, hit = np.zeros(n), np.zeros(n, dtype=bool)
        t_goal, step = np.full(n, np.nan), 0
        while live.any():
            action = push[part] if step < hold else np.zeros_like(push[part])
            _, _, term, trunc, info = env.step(action)
            done = np.asarray(term) | np.asarray(trunc)
            s = step_info(info, done)
            v = np.asarray(s["lyapunov"], dtype=float)
            rises[live] += lyapunov_rose(prev_v, v)[live]
            hit[live] |= np.asarray(s["collision"], dtype=bool)[live]
            solved = live & np.asarray(s["is_success"], dtype=bool)
            won[solved], t_goal[solved] = True, np.asarray(s["time"])[solved]
            prev_v = np.where(done, np.asarray(info["lyapunov"], dtype=float), v)
            live &= ~done
            step += 1
        env.close()
        success[part] = certified(won, rises, hit)
        times[part] = np.where(success[part], t_goal, np.nan)
    return success, times


def random_patterns(rng, count: int, n: int) -> np.ndarray:
    """``count ≥ 2`` patterns ``(count, n)``: all left (+1), all right (−1), then uniform in
    {−1, 0, +1}^n."""
    rest = rng.integers(-1, 2, size=(count - 2, n)).astype(float)
    return np.concatenate([np.ones((1, n)), -np.ones((1, n)), rest])


def generate(args, rng, log) -> dict:
    """The rollouts: ``episode (R,)`` index, ``signs (R, N)``, ``success (R,)``, ``time (R,)``,
    and ``obs (E, D)`` at t = 0."""
    obs, options = draw(args.episodes, args.seed)
    E, N = options["start"].shape[:2]
    hold = int(round(args.hold / DT))
    t0 = time.perf_counter()
    base_s, base_t = rollouts(options, np.zeros((E, 2 * N), np.float32), hold)
    log(f"path-steer: {base_s.sum()}/{E} solved ({time.perf_counter() - t0:.0f} s)")
    failed = np.flatnonzero(~base_s)
    solved = rng.permutation(np.flatnonzero(base_s))[: args.success_episodes]
    chosen = np.concatenate([failed, solved])
    episode = np.repeat(chosen, args.patterns)
    signs = np.concatenate([random_patterns(rng, args.patterns, N) for _ in chosen])
    t0 = time.perf_counter()
    pick = {k: v[episode] for k, v in options.items()}
    s, t = rollouts(pick, held_push(obs[episode], signs, args.magnitude), hold)
    log(f"{len(episode)} held-side rollouts ({time.perf_counter() - t0:.0f} s)")
    return {
        "obs": obs,
        "episode": np.concatenate([np.arange(E), episode]),
        "signs": np.concatenate([np.zeros((E, N)), signs]),
        "success": np.concatenate([base_s, s]),
        "time": np.concatenate([base_t, t]),
    }


def fit(data: dict, args, rng, log) -> tuple[SideMLP, dict]:
    """The side MLP fitted to ``data`` (see the module); its record of losses."""
    import torch

    torch.manual_seed(args.seed)
    torch.set_num_threads(1)  # a small MLP: torch's thread pool only spins against other work
    feats = robot_features(data["obs"])  # (E, N, F)
    flat = feats.reshape(-1, feats.shape[-1])
    mean, std = flat.mean(0), flat.std(0) + 1e-6
    x = torch.tensor((feats - mean) / std, dtype=torch.float32)
    keep = ~swap_robots(data["obs"]).all(axis=1)[data["episode"]]  # derangements' rollouts
    episode = data["episode"][keep]
    ep = torch.tensor(episode)
    s = torch.tensor(data["signs"][keep], dtype=torch.float32)
    y = torch.tensor(data["success"][keep], dtype=torch.float32)
    episodes = np.unique(episode)
    val_eps = rng.permutation(episodes)[: max(1, len(episodes) // 5)]
    val = torch.tensor(np.isin(episode, val_eps))
    sizes = [feats.shape[-1], args.hidden, args.hidden, 3]
    net = torch.nn.Sequential(
        torch.nn.Linear(sizes[0], sizes[1]),
        torch.nn.Tanh(),
        torch.nn.Linear(sizes[1], sizes[2]),
        torch.nn.Tanh(),
        torch.nn.Linear(sizes[2], sizes[3]),
    )
    opt = torch.optim.Adam(net.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    loss_fn = torch.nn.BCEWithLogitsLoss()

    def losses():
        out = net(x)[ep]  # (R, N, 3)
        logit = out[..., 0].mean(-1) + (s * out[..., 1] - s.abs() * out[..., 2]).sum(-1)
        return loss_fn(logit[~val], y[~val]), loss_fn(logit[val], y[val])

    best = (np.inf, None, -1)
    for epoch in range(args.epochs):
        opt.zero_grad()
        train_loss, val_loss = losses()
        train_loss.backward()
        opt.step()
        if val_loss.item() < best[0]:
            best = (val_loss.item(), [p.detach().clone() for p in net.parameters()], epoch)
    with torch.no_grad():
        for p, q in zip(net.parameters(), best[1]):
            p.copy_(q)
        train_loss, val_loss = losses()
    linear = [m for m in net if isinstance(m, torch.nn.Linear)]
    mlp = SideMLP(
        [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linear],
        mean,
        std,
        args.margin,
    )
    record = {"epoch": best[2], "train_loss": train_loss.item(), "val_loss": val_loss.item()}
    log(f"fit: epoch {best[2]}, loss train {record['train_loss']:.4f} val {record['val_loss']:.4f}")
    return mlp, record


def summary(data: dict, mlp: SideMLP) -> dict:
    """Counts on the training episodes: path-steer's failures (and the swap layouts' episodes
    and failures, ``agents.sides.swap_robots``), those some pattern rescues, and each fixed
    rule's rescues and broken successes where it was rolled out, and the fraction of
    robots the model pushes."""
    E, N = len(data["obs"]), data["signs"].shape[1]
    ep, signs, succ = data["episode"], data["signs"], data["success"]
    base = succ[:E]
    swap = swap_robots(data["obs"]).all(axis=1)
    out = {"episodes": E, "path_steer_failures": int((~base).sum())}
    out["swap_episodes"], out["swap_failures"] = int(swap.sum()), int((~base & swap).sum())
    out["rescuable"] = int(np.isin(np.flatnonzero(~base), ep[E:][succ[E:]]).sum())
    rules = {"all left": np.ones((E, N)), "all right": -np.ones((E, N))}
    for name, pattern in rules.items():
        hit = (signs[E:] == pattern[ep[E:]]).all(axis=1)
        tried = ep[E:][hit]
        result = succ[E:][hit]
        out[name] = {
            "tried": int(len(tried)),
            "rescued": int((result & ~base[tried]).sum()),
            "broken": int((~result & base[tried]).sum()),
        }
    out["model_pushes"] = float(np.abs(mlp.sides(data["obs"])).mean())
    return out


def write_rule(args) -> None:
    """``OUT/agent.json`` of the hand-written rule ``args.rule`` (no data, no fit)."""
    args.out.mkdir(parents=True, exist_ok=True)
    agent = {
        "kind": "sides",
        "env": CROWD,
        "rule": args.rule,
        "hold": int(round(args.hold / DT)),
        "magnitude": args.magnitude,
    }
    (args.out / "agent.json").write_text(json.dumps(agent, indent=1))
    print(f"wrote {args.out / 'agent.json'}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seed", type=int, default=0, help="training episodes' seed (not 777000)")
    ap.add_argument("--episodes", type=int, default=1024)
    ap.add_argument("--patterns", type=int, default=16, help="patterns per searched episode")
    ap.add_argument("--success-episodes", type=int, default=96)
    ap.add_argument("--hold", type=float, default=4.0, help="seconds the push is held")
    ap.add_argument("--magnitude", type=float, default=1.0, help="push, action units")
    ap.add_argument("--hidden", type=int, default=32)
    ap.add_argument("--epochs", type=int, default=2000)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--weight-decay", type=float, default=1e-3)
    ap.add_argument(
        "--margin", type=float, default=0.0, help="push where |w| − c exceeds it (logit units)"
    )
    ap.add_argument(
        "--rule",
        choices=("left", "right"),
        help="write the hand-written rule's agent instead (every deranged robot to that side)",
    )
    ap.add_argument("--data", type=Path, help="reuse a data.npz instead of generating it")
    args = ap.parse_args(argv)
    if args.seed == 777000:
        ap.error("seed 777000 draws the held-out episodes: train on another")
    if args.patterns < 2 or args.episodes < 2:
        ap.error("need --patterns ≥ 2 and --episodes ≥ 2")

    def log(text):
        print(text, flush=True)

    t0 = time.perf_counter()
    if args.rule is not None:
        write_rule(args)
        return
    if args.data is None:
        data = generate(args, np.random.default_rng([args.seed, 0]), log)
    else:
        data = dict(np.load(args.data))
    args.out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(args.out / "data.npz", **data)
    mlp, record = fit(data, args, np.random.default_rng([args.seed, 1]), log)
    counts = summary(data, mlp)
    log(json.dumps(counts))
    agent = {
        "kind": "sides",
        "env": CROWD,
        "hold": int(round(args.hold / DT)),
        "magnitude": args.magnitude,
        "mlp": mlp.to_json(),
        "fit": record,
        "training": counts,
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
        "command": "python -m train.sides " + " ".join(sys.argv[1:] if argv is None else argv),
        "wall_clock_s": round(time.perf_counter() - t0, 1),
    }
    (args.out / "agent.json").write_text(json.dumps(agent, indent=1))
    log(f"wrote {args.out / 'agent.json'}")


if __name__ == "__main__":
    main()
