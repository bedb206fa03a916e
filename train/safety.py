"""Safety bookkeeping for SB3 training and evaluation, and the Lagrangian reward of PPO-Lag.

``SafetyMonitor`` counts, over every step it sees, collisions, steps where V rose past its
tolerance and the safe-RL cost, all as the env reports them in ``info`` (``"collision"``,
``"cost_lyapunov"``, ``"cost"``: ``rmp_gym.envs.reward.safety_cost``).  Wrapped around the
training env it gives the totals over *all* of training; around the evaluation env, the
tallies of each evaluation (``pop_stats``).

``LagrangianReward`` turns PPO into PPO-Lagrangian (Ray, Achiam & Amodei 2019): the agent
maximises ``reward − λ·cost``, and after every rollout ``λ ← max(0, λ + lr·(J_c − d))``,
``J_c`` the mean cost of the episodes finished in that rollout and ``d`` the cost limit.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper


class SafetyMonitor(VecEnvWrapper):
    """Counts collisions, V rises and safe-RL cost from each step's ``info``, per window and
    in total (an env of ``rmp_gym``: its ``info`` carries the cost)."""

    def __init__(self, venv):
        super().__init__(venv)
        self.totals = {"steps": 0, "episodes": 0, "collisions": 0, "v_rises": 0, "cost": 0.0}
        self._clear()

    def _clear(self):
        self.window = {"episodes": 0, "successes": 0, "collisions": 0, "v_rises": 0, "cost": 0.0}

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        rose = np.array([float(info["cost_lyapunov"]) for info in infos])
        cost = np.array([float(info["cost"]) for info in infos])
        collisions = np.array([bool(info["collision"]) for info in infos])
        for tally in (self.totals, self.window):
            tally["collisions"] += int(collisions.sum())
            tally["v_rises"] += int(rose.sum())
            tally["cost"] += float(cost.sum())
            tally["episodes"] += int(np.sum(dones))
        self.totals["steps"] += self.num_envs
        self.window["successes"] += sum(
            bool(info.get("is_success", False)) for info, d in zip(infos, dones) if d
        )
        return obs, rewards, dones, infos

    def pop_stats(self) -> dict:
        """The window's tallies since the last call (then cleared)."""
        w = self.window
        stats = {
            "episodes": w["episodes"],
            "success_rate": w["successes"] / max(w["episodes"], 1),
            "collision_steps": w["collisions"],
            "lyapunov_violations": w["v_rises"],
            "cost_per_episode": w["cost"] / max(w["episodes"], 1),
        }
        self._clear()
        return stats


class LagrangianReward(VecEnvWrapper):
    """``reward − λ·cost`` with λ updated by dual ascent towards ``cost_limit``.

    cost_limit: the allowed mean cost per episode ``d``; lr: the dual step size;
    multiplier: the initial λ ≥ 0.  The cost is each step's ``info["cost"]`` (the env's
    safe-RL cost).
    """

    def __init__(self, venv, cost_limit: float, lr: float = 0.05, multiplier: float = 0.0):
        super().__init__(venv)
        if cost_limit < 0 or lr <= 0 or multiplier < 0:
            raise ValueError("need cost_limit ≥ 0, lr > 0 and an initial multiplier ≥ 0")
        self.cost_limit, self.lr, self.multiplier = float(cost_limit), float(lr), float(multiplier)
        self.episode_cost = np.zeros(self.num_envs)
        self.finished: list[float] = []

    def reset(self):
        self.episode_cost[:] = 0.0
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        cost = np.array([float(info["cost"]) for info in infos])
        self.episode_cost += cost
        for i in np.flatnonzero(dones):
            self.finished.append(float(self.episode_cost[i]))
            self.episode_cost[i] = 0.0
        return obs, rewards - self.multiplier * cost, dones, infos

    def update(self) -> float:
        """One dual-ascent step from the episodes finished since the last one; returns λ.
        Without a finished episode λ is left as it is."""
        if self.finished:
            excess = float(np.mean(self.finished)) - self.cost_limit
            self.multiplier = max(0.0, self.multiplier + self.lr * excess)
            self.finished.clear()
        return self.multiplier


def find_wrapper(venv, kind: type):
    """The first wrapper of type ``kind`` in a chain of SB3 VecEnv wrappers, or ``None``."""
    while venv is not None:
        if isinstance(venv, kind):
            return venv
        venv = getattr(venv, "venv", None)
    return None


class TrainingSafety(BaseCallback):
    """After every rollout: the Lagrange multiplier's dual step (if the training env has a
    ``LagrangianReward``), and the safety totals over all training steps so far, in
    TensorBoard (``safety/*``) and appended to ``training_safety.jsonl`` in ``out``."""

    def __init__(self, out):
        super().__init__()
        self.out = Path(out)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        env = self.model.get_env()
        totals = dict(find_wrapper(env, SafetyMonitor).totals)
        lagrangian = find_wrapper(env, LagrangianReward)
        if lagrangian is not None:
            totals["lagrange_multiplier"] = lagrangian.update()
        for key, value in totals.items():
            self.logger.record(f"safety/{key}", value)
        with open(self.out / "training_safety.jsonl", "a") as fh:
            fh.write(json.dumps({"timesteps": int(self.num_timesteps), **totals}) + "\n")
