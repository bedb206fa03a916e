"""Gymnasium environments over the tasks: single ``Env`` and native ``VectorEnv`` classes.

One module per environment defines a ``TaskCore`` subclass (observation, scene, reward) and
its two env classes; the ids, entry points and time limits are in ``rmp_gym.registry``.  Both
kinds run the same batched ``TaskCore`` (``core.py``): a single env is a batch of one.
"""

from .base import RMPEnv, RMPVectorEnv
from .cluttered import ClutteredGoalReaching2DEnv, ClutteredGoalReaching2DVectorEnv
from .core import INFO_KEYS, TaskCore
from .formation import FormationPreservationEnv, FormationPreservationVectorEnv
from .goal_reaching_2d import GoalReaching2DEnv, GoalReaching2DVectorEnv
from .multi_robot import MultiRobotGoalReachingEnv, MultiRobotGoalReachingVectorEnv
from .reward import FormationRewardParams, RewardParams
from .scene import Scene

__all__ = [
    "ClutteredGoalReaching2DEnv",
    "ClutteredGoalReaching2DVectorEnv",
    "INFO_KEYS",
    "FormationPreservationEnv",
    "FormationPreservationVectorEnv",
    "GoalReaching2DEnv",
    "GoalReaching2DVectorEnv",
    "MultiRobotGoalReachingEnv",
    "MultiRobotGoalReachingVectorEnv",
    "RMPEnv",
    "RewardParams",
    "FormationRewardParams",
    "Scene",
    "RMPVectorEnv",
    "TaskCore",
]
