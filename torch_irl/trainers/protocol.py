"""The contract between a trainer and the experiment runner (see docs/development.md)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch

__all__ = ["Logger", "PolicyOnly", "RewardResult", "StepBudget", "Trainer", "TrainerResult"]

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


@dataclass(frozen=True)
class RewardResult:
    """The result of a trainer that learns a reward (the fields of :class:`TrainerResult`).

    Attributes:
        reward: the learned reward, (S,) or (S, A), detached.
        policy: the policy the trainer derives from it.
        history: one dict of logged metrics per step.
        converged: the trainer's stopping rule was met.
        n_steps: steps taken in total.
        metrics: the last step's metrics (for metrics.json).
        status: why training stopped, in one line.
    """

    reward: torch.Tensor
    policy: torch.Tensor
    history: list[dict[str, float]] = field(repr=False)
    converged: bool
    n_steps: int
    metrics: dict[str, float] = field(default_factory=dict, repr=False)
    status: str = ""


class StepBudget(ABC):
    """Mixin of trainers that stop when ``converged`` or after ``config.max_steps`` steps;
    a trainer using it says why it stopped in ``_status``."""

    converged: bool
    step: int
    config: Any
    history: list[dict[str, float]]

    @abstractmethod
    def _status(self) -> str:
        """Why training stopped (or where it stands), in one line."""

    def stop_at(self, steps: int | None) -> int:
        """The step a ``fit(steps)`` call runs to: ``steps`` more, within ``max_steps``."""
        limit = int(self.config.max_steps)
        return limit if steps is None else min(limit, self.step + steps)

    def outcome(self) -> dict[str, Any]:
        """The result fields every such trainer reports: ``history``, ``converged``,
        ``n_steps``, ``metrics`` (the last step's) and ``status``."""
        return {
            "history": list(self.history),
            "converged": self.converged,
            "n_steps": self.step,
            "metrics": dict(self.history[-1]) if self.history else {},
            "status": self._status(),
        }

    @property
    def done(self) -> bool:
        """Converged, or out of steps."""
        return self.converged or self.step >= self.config.max_steps

    @property
    def total_steps(self) -> int:
        """The step budget, ``config.max_steps``."""
        return int(self.config.max_steps)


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
