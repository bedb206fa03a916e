"""Gymnasium environments over the tasks: single ``Env`` and native ``VectorEnv`` classes.

The ids are registered when ``rmp_gym`` is imported:

- ``rmp_gym/GoalReaching2D-v0``: ``GoalReaching2DEnv`` and ``GoalReaching2DVectorEnv``
- ``rmp_gym/MultiRobotGoalReaching-v0``: ``MultiRobotGoalReachingEnv`` and
  ``MultiRobotGoalReachingVectorEnv``
- ``rmp_gym/FormationPreservation-v0``: ``FormationPreservationEnv`` and
  ``FormationPreservationVectorEnv``

Both kinds run the same batched ``TaskCore`` (``core.py``): a single env is a batch of one.
"""

from .base import RMPEnv, RMPVectorEnv
from .core import INFO_KEYS, TaskCore
from .formation import FormationPreservationEnv, FormationPreservationVectorEnv
from .goal_reaching_2d import GoalReaching2DEnv, GoalReaching2DVectorEnv
from .multi_robot import MultiRobotGoalReachingEnv, MultiRobotGoalReachingVectorEnv

__all__ = [
    "INFO_KEYS",
    "FormationPreservationEnv",
    "FormationPreservationVectorEnv",
    "GoalReaching2DEnv",
    "GoalReaching2DVectorEnv",
    "MultiRobotGoalReachingEnv",
    "MultiRobotGoalReachingVectorEnv",
    "RMPEnv",
    "RMPVectorEnv",
    "TaskCore",
]
