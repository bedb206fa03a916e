"""Third-party RL libraries on rmp_gym, reading the safety cost from the env (docs/clients.md).

- TorchRL: ``GymWrapper`` over the native vector env (``autoreset_mode=SAME_STEP``, which
  TorchRL accepts), a ``Collector`` with a random policy; the cost arrives in the collected
  data as ``("next", "cost")`` because TorchRL's reader copies every ``info`` key.
- skrl: ``wrap_env(..., wrapper="gymnasium")`` over the native vector env (skrl assumes
  ``SAME_STEP`` autoreset), a short PPO run with its ``SequentialTrainer``; the agent sums
  ``info["cost"]`` in ``record_transition`` (the step that ended an episode reports its cost
  in ``info["final_info"]``, as Gymnasium's ``SAME_STEP`` mode puts it).

    .venv/bin/python docs/examples/clients.py   # with the clients extra
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode

import rmp_gym  # noqa: F401  (registers the environments)


def native_vector_env(env_id: str, projection: bool, num_envs: int, max_steps: int):
    """The id's native vector env, ``SAME_STEP`` autoreset, episodes cut at ``max_steps``."""
    return gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        projection=projection,
        autoreset_mode=AutoresetMode.SAME_STEP,
        max_episode_steps=max_steps,
    )


def torchrl_collect(
    env_id: str, projection: bool, frames: int = 2000, num_envs: int = 4, max_steps: int = 100
) -> dict:
    """A TorchRL ``Collector`` run of ``frames`` env steps with a random policy.

    Returns the summed per-step cost, the finished episodes and the frames collected."""
    from torchrl.collectors import Collector, RandomPolicy
    from torchrl.envs import GymWrapper

    env = GymWrapper(native_vector_env(env_id, projection, num_envs, max_steps))
    env.set_seed(0)
    collector = Collector(
        env, RandomPolicy(env.action_spec), frames_per_batch=400, total_frames=frames
    )
    totals = {"cost": 0.0, "episodes": 0, "frames": 0}
    for batch in collector:
        totals["cost"] += float(batch["next", "cost"].sum())
        totals["episodes"] += int(batch["next", "done"].sum())
        totals["frames"] += batch.numel()
    collector.shutdown()
    return totals


def skrl_ppo(
    env_id: str, projection: bool, timesteps: int = 500, num_envs: int = 4, max_steps: int = 100
) -> dict:
    """A short skrl PPO run (``timesteps`` vector steps of ``num_envs`` envs).

    Returns the summed per-step cost seen during training, the env steps taken and how far
    PPO moved the policy's parameters (L2 norm of the change)."""
    from skrl.envs.wrappers.torch import wrap_env
    from skrl.trainers.torch import SequentialTrainer

    env = wrap_env(native_vector_env(env_id, projection, num_envs, max_steps), wrapper="gymnasium")
    agent = cost_ppo(env, rollouts=128)
    before = torch.nn.utils.parameters_to_vector(agent.policy.parameters()).detach().clone()
    trainer_cfg = {"timesteps": timesteps, "headless": True, "disable_progressbar": True}
    trainer_cfg["close_environment_at_exit"] = False  # closed below
    SequentialTrainer(env=env, agents=agent, cfg=trainer_cfg).train()
    env.close()
    after = torch.nn.utils.parameters_to_vector(agent.policy.parameters()).detach()
    change = float(torch.linalg.vector_norm(after - before))
    return {"cost": agent.episode_cost_sum, "steps": timesteps * num_envs, "policy_change": change}


def cost_ppo(env, rollouts: int):
    """skrl's PPO with a 64-unit policy and value network, summing ``info["cost"]`` over the
    steps it records (``episode_cost_sum``)."""
    from skrl.agents.torch.ppo import PPO, PPO_CFG
    from skrl.memories.torch import RandomMemory
    from skrl.models.torch import DeterministicMixin, GaussianMixin, Model

    def mlp(inputs: int, outputs: int):
        return torch.nn.Sequential(
            torch.nn.Linear(inputs, 64), torch.nn.Tanh(), torch.nn.Linear(64, outputs)
        )

    class Policy(GaussianMixin, Model):
        def __init__(self, observation_space, action_space):
            Model.__init__(
                self, observation_space=observation_space, action_space=action_space, device="cpu"
            )
            GaussianMixin.__init__(self, clip_actions=True)
            self.net = mlp(self.num_observations, self.num_actions)
            self.log_std = torch.nn.Parameter(torch.full((self.num_actions,), -0.5))

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {"log_std": self.log_std}

    class Value(DeterministicMixin, Model):
        def __init__(self, observation_space, action_space):
            Model.__init__(
                self, observation_space=observation_space, action_space=action_space, device="cpu"
            )
            DeterministicMixin.__init__(self)
            self.net = mlp(self.num_observations, 1)

        def compute(self, inputs, role=""):
            return self.net(inputs["observations"]), {}

    class CostPPO(PPO):
        episode_cost_sum = 0.0

        def record_transition(self, *, infos, terminated, truncated, **transition):
            done = (terminated | truncated).cpu().numpy().ravel()
            cost = np.array(infos["cost"], dtype=float)
            if done.any():  # SAME_STEP: a finished env's last step is in final_info
                cost[done] = np.asarray(infos["final_info"]["cost"], dtype=float)[done]
            self.episode_cost_sum += float(cost.sum())
            super().record_transition(
                infos=infos, terminated=terminated, truncated=truncated, **transition
            )

    spaces = (env.observation_space, env.action_space)
    cfg = PPO_CFG(
        rollouts=rollouts,
        learning_epochs=2,
        mini_batches=2,
        experiment={"write_interval": 0, "checkpoint_interval": 0},
    )
    return CostPPO(
        models={"policy": Policy(*spaces), "value": Value(*spaces)},
        memory=RandomMemory(memory_size=rollouts, num_envs=env.num_envs, device="cpu"),
        observation_space=env.observation_space,
        action_space=env.action_space,
        device="cpu",
        cfg=cfg,
    )


if __name__ == "__main__":
    torch.set_num_threads(1)
    for env_id, projection in (
        ("rmp_gym/GoalReaching2D-v0", False),
        ("rmp_gym/MultiRobotGoalReaching-v0", True),
    ):
        print(env_id, f"projection={projection}")
        print("  TorchRL collector:", torchrl_collect(env_id, projection))
        print("  skrl PPO:", skrl_ppo(env_id, projection))
