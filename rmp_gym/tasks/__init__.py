"""Control tasks shared by the environments and the experiments (``Task`` is the contract)."""

from .base import ControlParams, Task
from .cluttered import ClutteredGoalReaching2D, ClutteredParams
from .formation import FormationParams, FormationPreservation
from .goal_reaching_2d import GoalReaching2D, GoalReaching2DParams
from .multi_robot import MultiRobotGoalReaching, MultiRobotParams

__all__ = [
    "ClutteredGoalReaching2D",
    "ClutteredParams",
    "ControlParams",
    "FormationParams",
    "FormationPreservation",
    "GoalReaching2D",
    "GoalReaching2DParams",
    "MultiRobotGoalReaching",
    "MultiRobotParams",
    "Task",
]
