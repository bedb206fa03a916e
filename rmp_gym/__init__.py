"""rmp_gym: provably stable, learnable multi-objective robot control.

Importing ``rmp_gym`` registers its Gymnasium environments (string entry points: nothing
heavy is imported until an environment is made):

- ``rmp_gym/GoalReaching2D-v0``
- ``rmp_gym/MultiRobotGoalReaching-v0`` (keyword ``num_robots``, default 10)
- ``rmp_gym/FormationPreservation-v0``
"""

from gymnasium.envs.registration import register as _register
from gymnasium.envs.registration import registry as _registry

#: id → (module:class stem, max_episode_steps)
ENV_IDS = {
    "rmp_gym/GoalReaching2D-v0": ("goal_reaching_2d:GoalReaching2D", 800),
    "rmp_gym/MultiRobotGoalReaching-v0": ("multi_robot:MultiRobotGoalReaching", 2000),
    "rmp_gym/FormationPreservation-v0": ("formation:FormationPreservation", 1200),
}

for _id, (_stem, _steps) in ENV_IDS.items():
    if _id not in _registry:
        _register(
            id=_id,
            entry_point=f"rmp_gym.envs.{_stem}Env",
            vector_entry_point=f"rmp_gym.envs.{_stem}VectorEnv",
            max_episode_steps=_steps,
        )
