"""Multi-agent API: PettingZoo ParallelEnvs (one agent per robot) and a batched form for
training one parameter-shared policy with SB3 (``rmp_gym.marl.sb3``).

Environments follow PettingZoo's module convention: ``rmp_gym.marl.multi_robot_v0``.
Needs ``pettingzoo`` (the ``marl`` extra).
"""
