"""Train the crowd preset's held team selector (``agents.team_select``).

    python -m train.team_select --out runs/team_select

The contextual bandit of ``train.route_select`` on the crowd: on ``--episodes`` training
episodes (seeds clear of the evaluation seeds 1 and 777 000) every choice of ``CATALOGUE``
(a team choice held from the start, ``agents.team_select``) is rolled out, projection on, and
its certified success recorded (goal reached with no V rise and no collision;
``benchmarks.ceiling.certified``).  An MLP over the start's team features predicts each
choice's success; the margin by which another choice must beat path-steer's prediction is
chosen by K-fold cross-validation, and the final MLP is fitted on every training episode
(``train.route_select.fit_and_save``).  OUT receives the rollouts (``data_<i>.npz``, reused by
a rerun with the same settings) and ``agent.json``.  Deterministic given ``--seed``.
``--fixed J`` writes instead the hand rule that holds choice J in every episode.
"""

from __future__ import annotations

import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import rmp_gym  # noqa: F401  (registers the environments)
from agents.team_select import TeamSelectAgent, push_directions, team_actions
from benchmarks.ceiling import certified
from rmp_gym.evaluation import rollout
from train.route_select import arguments, fit_and_save, parse, training_data

#: the choices ``(k, s, hold)``: 0 is path-steer; 1–3 a pull of −1.5, −2 and −2.5 (path-steer's
#: own steering weakened); 4–5 every derangement robot pushed left or right for its first 4 s
#: (the certified ceiling's rescue); 6–7 the same pushes over the pull of −1.5
CATALOGUE = (
    (0.0, 0.0, 0),
    (-1.5, 0.0, 0),
    (-2.0, 0.0, 0),
    (-2.5, 0.0, 0),
    (0.0, 1.0, 80),
    (0.0, -1.0, 80),
    (-1.5, 1.0, 80),
    (-1.5, -1.0, 80),
)
ENV_ID = TeamSelectAgent.env_id
ENV_KWARGS = dict(TeamSelectAgent.default_kwargs)


def rollouts(choices, episodes: int, seed: int, env_kwargs: dict) -> dict:
    """Every choice of ``choices`` ``(C, 3)`` on the ``episodes`` episodes of ``seed`` in the
    env of ``env_kwargs``, projection on, each run by ``rmp_gym.evaluation.rollout`` (the
    loop of ``train.evaluate``): ``obs0`` ``(N, obs_dim)`` and per episode and choice
    ``(N, C)``: ``success`` (certified), ``time`` (s; ``inf`` where not), ``rises`` and
    ``collision``."""
    env = gym.make_vec(
        ENV_ID, num_envs=episodes, vectorization_mode="vector_entry_point", **env_kwargs
    )
    out = {"obs0": env.reset(seed=seed)[0].copy()}
    columns = [rollout(env, held_policy(row, episodes), seed) for row in np.asarray(choices)]
    env.close()
    stack = lambda key: np.stack([m[key] for m in columns], axis=1)  # noqa: E731
    out["rises"], out["collision"] = stack("lyapunov_violations"), stack("collision")
    out["success"] = certified(stack("success") > 0, out["rises"], out["collision"] > 0)
    out["time"] = np.where(out["success"], stack("time_to_goal"), np.inf)
    return out


def held_policy(row, episodes: int):
    """The policy ``obs → action`` that holds choice ``row`` ``(k, s, hold)`` in every slot
    from the first observation it sees (its push directions are read there)."""
    rows, steps, push = np.tile(row, (episodes, 1)), iter(range(10**9)), []

    def policy(obs):
        step = next(steps)
        if step == 0:
            push.append(push_directions(obs))
        return team_actions(obs, rows, step, push[0])

    return policy


def fixed_rule(choice: int, out) -> Path:
    """Write to ``out`` the hand rule that holds catalogue choice ``choice`` in every episode
    (a team-select agent whose MLP ignores the features: zero weights, the highest bias on
    ``choice``), to compare a learned selector with the best fixed choice; returns ``out``."""
    if not 0 <= choice < len(CATALOGUE):
        raise ValueError(f"choice must lie in [0, {len(CATALOGUE)}), got {choice}")
    start = _start(1)
    n_features = TeamSelectAgent.features(start).shape[1]
    bias = np.where(np.arange(len(CATALOGUE)) == choice, 10.0, -10.0)
    layers = [(np.zeros((len(CATALOGUE), n_features)), bias)]
    record = {"trainer": "train.team_select", "rule": f"choice {choice}: {CATALOGUE[choice]}"}
    agent = TeamSelectAgent(
        CATALOGUE,
        np.zeros(n_features),
        np.ones(n_features),
        layers,
        0.0,
        start.shape[1],
        "success",
        record=record,
    )
    return agent.save(out)


def _start(n: int) -> np.ndarray:
    """First observations ``(n, obs_dim)`` of the crowd (seed 0)."""
    env = gym.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", **ENV_KWARGS)
    obs, _ = env.reset(seed=0)
    env.close()
    return obs


def main(argv=None):
    ap = arguments(__doc__, 1024, "success")
    ap.add_argument(
        "--fixed", type=int, help="write the hand rule that always holds this choice instead"
    )
    args = parse(ap, argv)
    if args.fixed is not None and not 0 <= args.fixed < len(CATALOGUE):
        ap.error(f"--fixed must lie in [0, {len(CATALOGUE)}), got {args.fixed}")
    if args.fixed is not None:
        print(f"saved {fixed_rule(args.fixed, args.out)}/agent.json")
        return
    out = Path(args.out)
    start = time.time()
    data, reused = training_data(
        out,
        args.episodes,
        args.chunk,
        args.seed,
        CATALOGUE,
        rollouts,
        ENV_KWARGS,
        args.workers,
    )
    command = (
        f"python -m train.team_select --out {out} --episodes {args.episodes} --chunk "
        f"{args.chunk} --seed {args.seed} --hidden {args.hidden} --folds {args.folds} "
        f"--output {args.output}"
    )
    agent = {"cls": TeamSelectAgent, "catalogue": CATALOGUE, "output": args.output}
    fit_and_save(out, data, reused, start, args.hidden, args.seed, args.folds, command, **agent)


if __name__ == "__main__":
    main()
