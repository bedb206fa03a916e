"""Task definitions shared by the environments and the experiments."""

from .base import ControlParams, RewardParams, Task
from .formation import FormationParams, FormationPreservation
from .goal_reaching_2d import GoalReaching2D, GoalReaching2DParams
from .multi_robot import MultiRobotGoalReaching, MultiRobotParams

TASKS = {
    "goal_reaching_2d": GoalReaching2D,
    "multi_robot": MultiRobotGoalReaching,
    "formation": FormationPreservation,
}

__all__ = [
    "TASKS",
    "ControlParams",
    "FormationParams",
    "FormationPreservation",
    "GoalReaching2D",
    "GoalReaching2DParams",
    "MultiRobotGoalReaching",
    "MultiRobotParams",
    "RewardParams",
    "Task",
]
