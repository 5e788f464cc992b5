"""Planners: exact dynamic programming, soft value iteration and visitation measures."""

from torch_irl.planning.bellman import PlanningResult, PlanningWarning
from torch_irl.planning.exact import (
    policy_evaluation,
    policy_iteration,
    proper_policy,
    value_iteration,
)
from torch_irl.planning.path_maxent import path_maxent
from torch_irl.planning.soft import SoftValueIteration, soft_value_iteration
from torch_irl.planning.visitation import state_visitation

__all__ = [
    "PlanningResult",
    "PlanningWarning",
    "SoftValueIteration",
    "path_maxent",
    "policy_evaluation",
    "policy_iteration",
    "proper_policy",
    "soft_value_iteration",
    "state_visitation",
    "value_iteration",
]
