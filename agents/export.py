"""Export a trained SB3 agent to plain numpy, for the Robotarium.

    python -m agents.export agents/pretrained/formation formation_policy.npz

writes the deterministic policy (the actor MLP's weights, its activation, the action
bounds), the ``VecNormalize`` observation statistics and the agent's environment
configuration into one ``.npz`` file that ``rmp_gym.robotarium.MlpPolicy.load`` and
``rmp_gym.robotarium.RobotariumController.load`` read with numpy alone.  Loading the agent
runs pickled code: export only agents you trust.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rmp_gym.robotarium import MlpPolicy

from .sb3 import SB3Agent, load_agent


def to_numpy(agent: SB3Agent) -> MlpPolicy:
    """The numpy twin of an SB3 PPO agent with an MLP actor (tanh or relu)."""
    import torch

    policy = agent.model.policy
    layers = [*policy.mlp_extractor.policy_net, policy.action_net]
    linear = [m for m in layers if isinstance(m, torch.nn.Linear)]
    kinds = {type(m) for m in layers} - {torch.nn.Linear}
    names = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}
    if len(kinds) > 1 or not kinds <= set(names):
        raise ValueError(f"only MLPs with one tanh or relu activation export, got {kinds}")
    if not isinstance(policy.pi_features_extractor.flatten, torch.nn.Flatten):
        raise ValueError("only flat observations export")
    norm = agent.vecnormalize
    rms = None if norm is None else norm.obs_rms
    space = agent.model.action_space
    return MlpPolicy(
        weights=[m.weight.detach().cpu().numpy().astype(float) for m in linear],
        biases=[m.bias.detach().cpu().numpy().astype(float) for m in linear],
        activation=names[kinds.pop()] if kinds else "tanh",
        obs_mean=None if rms is None else np.asarray(rms.mean, dtype=float),
        obs_var=None if rms is None else np.asarray(rms.var, dtype=float),
        epsilon=1e-8 if norm is None else float(norm.epsilon),
        clip_obs=10.0 if norm is None else float(norm.clip_obs),
        action_low=np.asarray(space.low, dtype=float),
        action_high=np.asarray(space.high, dtype=float),
        env_id=agent.env_id,
        env_kwargs=dict(agent.env_kwargs),
    )


def export(folder, path) -> MlpPolicy:
    """Load the agent in ``folder`` and write its numpy twin to ``path``."""
    policy = to_numpy(load_agent(folder))
    policy.save(path)
    return policy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("agent", help="a saved agent folder (model.zip, vecnormalize.pkl)")
    ap.add_argument("out", help="the .npz file to write")
    args = ap.parse_args(argv)
    policy = export(args.agent, args.out)
    print(f"wrote {Path(args.out)}: {policy.obs_dim} → {policy.act_dim}, {policy.env_id}")


if __name__ == "__main__":
    main()
