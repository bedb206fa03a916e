"""PettingZoo's module convention for ``rmp_gym/MultiRobotCrowd-v0`` (docs/crowd.md): one
agent per robot, 8 robots by default around four fixed pillars.

    from rmp_gym.marl import crowd_v0
    env = crowd_v0.parallel_env(nominal="spiral")
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

The per-agent observation is ``multi_robot_v0``'s plus an obstacle block
(``rmp_gym.marl.agents``): the 4 nearest pillars, nearest first, each as centre − own position,
surface distance and a present flag, 42 entries at any ``num_robots``.  The pillars are fixed
in the world and the rest of the observation is translation invariant, so without this block
a policy could not see them.  Each agent's progress is measured around the pillars' disc, as
the single env's reward measures the team's.
"""

from __future__ import annotations

from pettingzoo.utils.conversions import parallel_to_aec

from .parallel import RMPParallelEnv

ENV_ID = "rmp_gym/MultiRobotCrowd-v0"


def parallel_env(**kwargs) -> RMPParallelEnv:
    """The ParallelEnv; keywords as the Gymnasium env's (``num_robots``, ``nominal``, ...),
    plus ``num_neighbours`` (k, default 4), ``num_obstacles`` (m, default 4) and
    ``max_episode_steps`` or PettingZoo's ``max_cycles`` (default the id's, 1200), and
    ``render_mode`` and ``unknown_options`` (``RMPParallelEnv``)."""
    return RMPParallelEnv.registered(ENV_ID, name="crowd_v0", **kwargs)


def env(**kwargs):
    """The same environment under PettingZoo's AEC API."""
    return parallel_to_aec(parallel_env(**kwargs))
