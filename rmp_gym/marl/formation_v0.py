"""PettingZoo's module convention for ``rmp_gym/FormationPreservation-v0``: the leader is the
one agent.

    from rmp_gym.marl import formation_v0
    env = formation_v0.parallel_env()
    observations, infos = env.reset(seed=0)
    while env.agents:  # env.agents == ["robot_0"]
        actions = {a: env.action_space(a).sample() for a in env.agents}
        observations, rewards, terminations, truncations, infos = env.step(actions)

The agents are the robots that own a goal leaf, and only the leader (robot 0) has one: its
action ``(2,)`` shapes that leaf's nominal, as in the single env.  The followers (robots 1–4)
are not agents and take no action: the RMP-tree already is their controller (their formation
(distance-preservation), collision and damper leaves), and there is no CLF leaf of theirs
whose nominal an action could shape; giving them actions would mean adding goal leaves, a
different task.  The leader observes 26 entries (``rmp_gym.marl.agents``): its goal offset and
velocity, the 4 followers (nearest first) as relative position, relative velocity and a
present flag, and the sinusoid phase.  Its reward is the single env's (goal progress, time
cost, formation cost, success bonus) and its ``infos`` have the single env's keys: V, V̇, the
bound, the clearance and collision are the team's (one tree), position, velocity, forces and
``clf_active`` the leader's.
"""

from __future__ import annotations

from pettingzoo.utils.conversions import parallel_to_aec

from .parallel import RMPParallelEnv

ENV_ID = "rmp_gym/FormationPreservation-v0"


def parallel_env(**kwargs) -> RMPParallelEnv:
    """The ParallelEnv; keywords as the Gymnasium env's (``nominal``, ``params``, ...), plus
    ``num_neighbours`` (k, default 4: every follower), ``max_episode_steps`` or PettingZoo's
    ``max_cycles`` (default the id's, 1200), and ``render_mode`` and ``unknown_options``
    (``RMPParallelEnv``)."""
    return RMPParallelEnv.registered(ENV_ID, name="formation_v0", **kwargs)


def env(**kwargs):
    """The same environment under PettingZoo's AEC API."""
    return parallel_to_aec(parallel_env(**kwargs))
