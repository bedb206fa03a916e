"""Multi-agent API: PettingZoo ParallelEnvs (one agent per robot with a goal leaf) and a
batched form for training one parameter-shared policy with SB3 (``rmp_gym.marl.sb3``).

Environments follow PettingZoo's module convention: ``rmp_gym.marl.multi_robot_v0``
(``MultiRobotGoalReaching-v0``, every robot an agent), ``rmp_gym.marl.crowd_v0``
(``MultiRobotCrowd-v0``, every robot an agent, the pillars in its observation) and
``rmp_gym.marl.formation_v0`` (``FormationPreservation-v0``, the leader the one agent).
Needs ``pettingzoo`` (the ``marl`` extra).
"""
