"""A PPO policy for robot teams: one small network shared by every robot.

The multi-robot observation is N per-robot blocks of ``per_robot`` entries followed by
``extra`` global entries (the time features), and the action is N per-robot blocks of 2
(``rmp_gym.envs.MultiRobotGoalReachingEnv``).  ``SharedRobotPolicy`` applies one MLP to every
robot's block (with the global entries appended) and one linear head to each robot's latent,
so every robot runs the same controller on its own view; the value is a linear function of the
robots' mean latent.  N robots thus cost no more parameters than one, and what one robot learns
(how to pass the pillars, say) every robot knows.  Use it from SB3 as
``PPO(SharedRobotPolicy, env, policy_kwargs={"num_robots": N, "per_robot": 6 + 4k})``.
"""

from __future__ import annotations

import torch
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn


def mlp(sizes: list[int]) -> nn.Sequential:
    """``Linear``–``Tanh`` layers of the given sizes (a Tanh after every layer)."""
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(a, b), nn.Tanh()]
    return nn.Sequential(*layers)


class SharedRobotExtractor(nn.Module):
    """Per-robot latents ``(B, N·h)`` for the actor and their mean ``(B, h)`` for the critic.

    num_robots: N; per_robot: entries per robot block; hidden: layer sizes of the shared MLPs
    (the last is h); the observation's entries after the N blocks are appended to every block.
    """

    def __init__(self, obs_dim: int, num_robots: int, per_robot: int, hidden: list[int]):
        super().__init__()
        self.N, self.per = int(num_robots), int(per_robot)
        self.extra = obs_dim - self.N * self.per
        if self.extra < 0:
            raise ValueError(
                f"observation of {obs_dim} entries has no {num_robots} blocks of {per_robot}"
            )
        sizes = [self.per + self.extra, *hidden]
        self.actor, self.critic = mlp(sizes), mlp(sizes)
        self.latent_dim_pi = self.N * hidden[-1]
        self.latent_dim_vf = hidden[-1]

    def blocks(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, N, per_robot + extra)``: each robot's block with the global entries."""
        B = obs.shape[0]
        robots = obs[:, : self.N * self.per].reshape(B, self.N, self.per)
        extra = obs[:, self.N * self.per :].unsqueeze(1).expand(B, self.N, self.extra)
        return torch.cat([robots, extra], dim=2)

    def forward_actor(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(self.blocks(obs)).reshape(obs.shape[0], -1)

    def forward_critic(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.blocks(obs)).mean(dim=1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_actor(obs), self.forward_critic(obs)


class PerRobotHead(nn.Module):
    """One ``Linear(h, 2)`` applied to each of N latents: ``(B, N·h) → (B, 2N)``."""

    def __init__(self, num_robots: int, hidden: int):
        super().__init__()
        self.N, self.hidden = num_robots, hidden
        self.linear = nn.Linear(hidden, 2)
        nn.init.orthogonal_(self.linear.weight, gain=0.01)
        nn.init.zeros_(self.linear.bias)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        B = latent.shape[0]
        return self.linear(latent.reshape(B, self.N, self.hidden)).reshape(B, 2 * self.N)


class SharedRobotPolicy(ActorCriticPolicy):
    """SB3 actor-critic whose actor and critic are shared over robots (see the module).

    num_robots, per_robot: the observation's layout; hidden: the shared MLPs' layer sizes.
    The action's log standard deviation stays one parameter per action entry.
    """

    def __init__(self, *args, num_robots: int, per_robot: int, hidden=(64, 64), **kwargs):
        self.num_robots, self.per_robot, self.hidden = int(num_robots), int(per_robot), list(hidden)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = SharedRobotExtractor(
            self.features_dim, self.num_robots, self.per_robot, self.hidden
        )

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        self.action_net = PerRobotHead(self.num_robots, self.hidden[-1])
        self.optimizer = self.optimizer_class(
            self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs
        )
