"""PettingZoo's module convention for ``rmp_gym/MultiRobotGoalReaching-v0``: one agent per
robot.

    from rmp_gym.marl import multi_robot_v0
    env = multi_robot_v0.parallel_env(num_robots=10)
    observations, infos = env.reset(seed=0)
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

Each agent observes 26 entries (``rmp_gym.marl.agents``: own goal offset and velocity, the 4
nearest robots, the sinusoid phase; no obstacle block, the task has no obstacles).
"""

from __future__ import annotations

from pettingzoo.utils.conversions import parallel_to_aec

from .parallel import RMPParallelEnv

ENV_ID = "rmp_gym/MultiRobotGoalReaching-v0"


def parallel_env(**kwargs) -> RMPParallelEnv:
    """The ParallelEnv; keywords as the Gymnasium env's (``num_robots``, ``nominal``, ...),
    plus ``num_neighbours`` (k, default 4), ``num_obstacles`` (m, default 0 unless ``params``
    has obstacles), ``max_episode_steps`` or PettingZoo's ``max_cycles`` (default the id's),
    and ``render_mode`` and ``unknown_options`` (``RMPParallelEnv``)."""
    return RMPParallelEnv.registered(ENV_ID, name="multi_robot_v0", **kwargs)


def env(**kwargs):
    """The same environment under PettingZoo's AEC API."""
    return parallel_to_aec(parallel_env(**kwargs))
