"""Batched RMPflow / RMPflow-CLF algebra: maps, leaves, the CLF leaf, nominals and the tree."""

from .clf import ClfDiagnostics, ClfLeaf, project_halfspace
from .leaves import (
    CollisionAvoidance,
    CollisionAvoidanceParams,
    Damper,
    DamperParams,
    DistancePreservation,
    DistancePreservationParams,
    Geometry,
    GoalAttractor,
    GoalAttractorParams,
    Leaf,
    LeafEval,
)
from .maps import (
    BoxDistance,
    CircleDistance,
    CirclesDistance,
    Compose,
    Offset,
    PairwiseDistance,
    Select,
    TaskMap,
)
from .nominal import NOMINALS, check_nominal
from .tree import Node, RMPTree, SingularMetricError, TreeEval, resolve

__all__ = [
    "BoxDistance",
    "CircleDistance",
    "CirclesDistance",
    "ClfDiagnostics",
    "ClfLeaf",
    "CollisionAvoidance",
    "CollisionAvoidanceParams",
    "Compose",
    "Damper",
    "DamperParams",
    "DistancePreservation",
    "DistancePreservationParams",
    "Geometry",
    "GoalAttractor",
    "GoalAttractorParams",
    "Leaf",
    "LeafEval",
    "NOMINALS",
    "Node",
    "Offset",
    "PairwiseDistance",
    "RMPTree",
    "Select",
    "SingularMetricError",
    "check_nominal",
    "TaskMap",
    "TreeEval",
    "project_halfspace",
    "resolve",
]
