"""The ``World`` returned by every environment builder."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from torch_irl.mdp import TabularMDP

__all__ = ["World", "check_finite"]


@dataclass(frozen=True)
class World:
    """A world: its MDP, the reward that the expert optimises, and default features.

    Attributes:
        name: a short name ("gridworld", "objectworld", "drone", ...).
        mdp: the :class:`TabularMDP`.
        true_reward: (S,) or (S, A) reward in the MDP's dtype.
        features: (S, F) (or (S, A, F)) default feature tensor for reward models.
        coords: (S, 2) (row, column) or (S, 3) (row, column, carrying) of a grid world's
            states, int64; None for worlds without a grid.
        layout: the map as a list of strings (row 0 first), None without a grid.
        action_names: one name per action.
        info: world-specific extras (object placement, station cells, ...). ``landmarks``,
            where present, lists states of interest besides the terminal ones (the drone's
            pick-up), which kernel features use as waypoints.
    """

    name: str
    mdp: TabularMDP
    true_reward: torch.Tensor
    features: torch.Tensor
    coords: torch.Tensor | None = None
    layout: list[str] | None = None
    action_names: tuple[str, ...] = ()
    info: dict[str, Any] = field(default_factory=dict)


def check_finite(**values: float) -> None:
    """Refuse a world's reward or cost given as NaN or an infinity, naming it (such a value
    would surface only later, as a non-finite reward deep in a planner).

    Raises:
        ValueError: a value that is not a finite number.
    """
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
