"""Export a trained SB3 agent to plain numpy, for the Robotarium.

    python -m agents.export agents/pretrained/formation formation_policy.npz
    python -m agents.export --robotarium upload agents/pretrained/formation
    python -m agents.export --robotarium upload --env rmp_gym/MultiRobotGoalReaching-v0 \
        --nominal gds

writes the deterministic policy (the actor MLP's weights, its activation, the action
bounds), the ``VecNormalize`` observation statistics and the agent's environment
configuration into one ``.npz`` file that ``rmp_gym.robotarium.MlpPolicy.load`` and
``rmp_gym.robotarium.RobotariumController.load`` read with numpy alone.  Loading the agent
runs pickled code: export only agents you trust.

With ``--robotarium DIR`` it writes the one file to upload instead: ``DIR/NAME.py``, a
self-contained testbed script that needs numpy alone, and its parameters ``DIR/NAME.npz``
(``rmp_gym.robotarium.script``), for a saved agent or, with ``--env`` and ``--nominal``, the
nominal controller of the formation or the multi-robot task.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from rmp_gym.robotarium import MlpPolicy
from rmp_gym.robotarium.controller import FORMATION_ID
from rmp_gym.robotarium.script import write_script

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


def export_robotarium(folder, agent=None, env_id=None, nominal=None, **options):
    """Write the testbed script and its parameters to ``folder`` for the agent saved in
    ``agent`` (a folder) or the nominal ``nominal`` of ``env_id``; ``options``: ``name``,
    ``legs``, ``iterations``, ``quick`` (no figure, not in real time: a local check).
    Returns the script's and the parameters' paths."""
    if (agent is None) == (nominal is None):
        raise ValueError("give an agent folder or --env and --nominal, not both")
    policy = None
    if agent is not None:
        policy = to_numpy(load_agent(agent))
        env_id, kwargs = policy.env_id, policy.env_kwargs
    else:
        env_id, kwargs = env_id or FORMATION_ID, {"nominal": nominal}
    quick = bool(options.get("quick", False))
    config = {
        "env_id": env_id,
        "env_kwargs": kwargs,
        "legs": int(options.get("legs", 3)),
        "iterations": int(options.get("iterations", 4000)),
        "show_figure": not quick,
        "real_time": not quick,
    }
    name = options.get("name") or f"robotarium_{env_id.split('/')[-1].split('-')[0].lower()}"
    return write_script(folder, name, config, policy)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("agent", nargs="?", help="a saved agent folder (model.zip, vecnormalize.pkl)")
    ap.add_argument("out", nargs="?", help="the .npz file to write")
    ap.add_argument("--robotarium", metavar="DIR", help="write the testbed script to DIR")
    ap.add_argument("--env", default=None, help="with --nominal: the environment id")
    ap.add_argument("--nominal", default=None, help="export this nominal, no policy")
    ap.add_argument("--name", default=None, help="the script's file name, without .py")
    ap.add_argument("--legs", type=int, default=3, help="the formation's goals to reach")
    ap.add_argument("--iterations", type=int, default=4000, help="most steps")
    ap.add_argument("--quick", action="store_true", help="no figure, not in real time")
    args = ap.parse_args(argv)
    if args.robotarium:
        script, npz = export_robotarium(
            args.robotarium,
            args.agent,
            args.env,
            args.nominal,
            name=args.name,
            legs=args.legs,
            iterations=args.iterations,
            quick=args.quick,
        )
        print(f"wrote {script} and {npz}")
        return
    if not (args.agent and args.out):
        ap.error("give an agent folder and an output file, or --robotarium DIR")
    policy = export(args.agent, args.out)
    print(f"wrote {Path(args.out)}: {policy.obs_dim} → {policy.act_dim}, {policy.env_id}")


if __name__ == "__main__":
    main()
