"""The trainer registry: a config dataclass and a builder per trainer name.

A new trainer plugs in with one entry: ``TRAINERS["name"] = TrainerEntry(ConfigClass,
build)``. The experiment reads the section ``trainer`` against ``ConfigClass`` and calls
``build(inputs, config)``; the trainer it returns follows :class:`Trainer`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import torch
from torch import nn

from torch_irl.data import Demonstrations
from torch_irl.mdp import TabularMDP
from torch_irl.trainers.maxent import MaxEntConfig, MaxEntIRL

__all__ = ["TRAINERS", "Trainer", "TrainerEntry", "TrainerInputs"]


class Trainer(Protocol):
    """What the experiment needs of a trainer."""

    step: int
    history: list[dict[str, float]]
    logger: Callable[[int, Mapping[str, float]], None] | None

    @property
    def done(self) -> bool: ...

    def fit(self, steps: int | None = None) -> Any: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...


@dataclass(frozen=True)
class TrainerInputs:
    """Everything a trainer may be built from.

    Attributes:
        mdp: the learner's MDP.
        features: (S, F) or (S, A, F) features.
        reward_model: the reward model (trainers without one ignore it).
        demos: the training demonstrations.
        logger: ``logger(step, metrics)``.
        generator: seeded random source for trainers that sample.
    """

    mdp: TabularMDP
    features: torch.Tensor
    reward_model: nn.Module
    demos: Demonstrations
    logger: Callable[[int, Mapping[str, float]], None] | None
    generator: torch.Generator


@dataclass(frozen=True)
class TrainerEntry:
    """A registered trainer: its config dataclass and how to build it."""

    config: type
    build: Callable[[TrainerInputs, Any], Trainer]


def _build_maxent(inputs: TrainerInputs, config: MaxEntConfig) -> Trainer:
    return MaxEntIRL(
        inputs.mdp,
        inputs.features,
        inputs.reward_model,
        inputs.demos,
        config=config,
        logger=inputs.logger,
    )


TRAINERS: dict[str, TrainerEntry] = {
    "maxent": TrainerEntry(MaxEntConfig, _build_maxent),
}
