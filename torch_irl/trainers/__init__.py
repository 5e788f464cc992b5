"""Trainers: MaxEnt IRL (linear and deep, soft and classic)."""

from torch_irl.trainers.maxent import (
    ExpertVisitation,
    MaxEntConfig,
    MaxEntIRL,
    MaxEntResult,
    TrainingDiverged,
    optimizer_class,
)

__all__ = [
    "ExpertVisitation",
    "MaxEntConfig",
    "MaxEntIRL",
    "MaxEntResult",
    "TrainingDiverged",
    "optimizer_class",
]
