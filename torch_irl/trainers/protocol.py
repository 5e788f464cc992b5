"""The contract between a trainer and the experiment runner (see docs/development.md)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Any, Protocol

import numpy as np
import torch

__all__ = ["Logger", "PolicyOnly", "Trainer", "TrainerResult"]

#: ``logger(step, metrics)``: called by a trainer after every step.
Logger = Callable[[int, Mapping[str, float]], None]


class TrainerResult(Protocol):
    """What ``fit`` returns: a policy always, a reward where the trainer learns one."""

    @property
    def policy(self) -> torch.Tensor: ...

    @property
    def reward(self) -> torch.Tensor | None: ...

    @property
    def converged(self) -> bool: ...

    @property
    def n_steps(self) -> int: ...

    @property
    def metrics(self) -> dict[str, float]: ...

    @property
    def status(self) -> str:
        """Why training stopped (or where it stands), in one line for the user."""
        ...


class PolicyOnly:
    """Mixin of the results of trainers that learn a policy, not a reward."""

    @property
    def reward(self) -> None:
        """None: the trainer yields a policy, not a reward."""
        return None


class Trainer(Protocol):
    """What the experiment needs of a trainer.

    ``fit(steps)`` continues training for at most ``steps`` more steps (``fit(0)`` returns
    the current result), so the runner can checkpoint between chunks; ``state_dict`` holds
    tensors and plain data only, enough to resume bit for bit.
    """

    step: int
    history: list[dict[str, float]]
    logger: Logger | None

    @property
    def done(self) -> bool: ...

    @property
    def total_steps(self) -> int: ...

    def fit(self, steps: int | None = None) -> TrainerResult: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: Mapping[str, Any]) -> None: ...

    def named_parameters(self) -> Iterator[tuple[str, torch.Tensor]]: ...

    def figures(self) -> dict[str, np.ndarray]: ...
