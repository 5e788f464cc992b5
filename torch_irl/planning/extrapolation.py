"""Warm starts predicted from the last solutions of a sequence of solves.

An optimiser moves the reward a little each step, so the soft values V(r_k) (and the
adjoint solutions of the backward pass) trace a smooth curve in k. The previous solution is
a warm start of order 0; the polynomial through the last p + 1 solutions, evaluated one step
ahead, is one of order p:

    x̂_{k+1} = Σ_{j=0..p} (−1)^j C(p + 1, j + 1) x_{k−j}
            (p = 1: 2x_k − x_{k−1};  p = 2: 3x_k − 3x_{k−1} + x_{k−2}; ...).

Which order predicts best depends on how steadily the optimiser moves (Adam's steps are
smooth, an L-BFGS line search is not), so :class:`Extrapolation` measures it: when a solve
has finished, each order's prediction of that solution (from the solutions before it) is
compared with it in the max norm, and the best order makes the next prediction. A
prediction that would have been worse than the previous solution is therefore never used
twice in a row, and a solver converges from any start, so the choice changes the number of
sweeps, not the result beyond the solver's tolerance. On MaxEnt fits of slippery
gridworlds (Adam, tol 1e-6) order 3 is chosen and about halves the sweeps a step
(docs/performance.md, "A MaxEnt fit at scale").
"""

from __future__ import annotations

from collections.abc import Callable
from math import comb
from typing import Any

import torch

__all__ = ["Extrapolation", "coefficients"]


def coefficients(order: int) -> list[float]:
    """The weights of x_k, x_{k−1}, ..., x_{k−order} in the order-``order`` prediction of
    x_{k+1}: (−1)^j C(order + 1, j + 1)."""
    return [float((-1) ** j * comb(order + 1, j + 1)) for j in range(order + 1)]


class Extrapolation:
    """The next warm start of a sequence of solves, extrapolated from its last solutions.

    Args:
        max_order: the highest polynomial order tried (0: the previous solution only).

    Attributes:
        history: the last ``max_order + 1`` solutions, newest first (copies).
        order: the order of the next :meth:`predict` (the best on the last solution).
    """

    def __init__(self, max_order: int = 3) -> None:
        if isinstance(max_order, bool) or not isinstance(max_order, int) or max_order < 0:
            raise ValueError(f"extrapolation must be an int >= 0, got {max_order!r}")
        self.max_order = max_order
        self.order = 0
        self._buffer: torch.Tensor | None = None  # (max_order + 1, S), newest row first
        self._table: torch.Tensor | None = None  # the weights of every order (_weights)
        self._count = 0

    @property
    def history(self) -> list[torch.Tensor]:
        buffer = self._buffer  # (copies: the buffer's rows move at every update)
        return [] if buffer is None else [buffer[i].clone() for i in range(self._count)]

    def latest(self) -> torch.Tensor | None:
        """A copy of the newest solution (None before any)."""
        return None if self._buffer is None or self._count == 0 else self._buffer[0].clone()

    def _weights(self, like: torch.Tensor) -> torch.Tensor:
        """(max_order + 1, max_order + 1): row p holds the order-p weights, zero-padded
        (made once, in the solutions' dtype and device)."""
        w = self._table
        if w is None or w.dtype != like.dtype or w.device != like.device:
            rows = [
                coefficients(p) + [0.0] * (self.max_order - p) for p in range(self.max_order + 1)
            ]
            w = self._table = torch.tensor(rows, dtype=like.dtype, device=like.device)
        return w

    def predict(self) -> torch.Tensor | None:
        """The warm start for the next solve, a new tensor (None before any solution)."""
        buffer = self._buffer
        if buffer is None or self._count == 0:
            return None
        order = min(self.order, self._count - 1)
        if order == 0:
            return buffer[0].clone()
        return self._weights(buffer)[order, : order + 1] @ buffer[: order + 1]

    def update(self, solution: torch.Tensor) -> None:
        """Record a finished solve's (detached) solution, and choose the order of the next
        prediction: the one that predicted this solution best, in the max norm."""
        buffer = self._buffer
        if buffer is None or buffer.shape[1:] != solution.shape or buffer.dtype != solution.dtype:
            buffer = self._buffer = solution.new_empty((self.max_order + 1, *solution.shape))
            self._count = 0
        count = self._count
        if count > 1:
            predictions = self._weights(solution)[:count, :count] @ buffer[:count]
            self.order = int((predictions - solution).abs().amax(dim=1).argmin())
        if self.max_order:
            buffer[1:] = buffer[:-1].clone()
        buffer[0] = solution
        self._count = min(count + 1, self.max_order + 1)

    def newest(self) -> torch.Tensor | None:
        """The tensor that holds the newest solution, for a solve that replaces it in
        place: for a record of order 0 (``max_order`` 0) that holds one, writing the new
        solution into it is what :meth:`update` does; None otherwise."""
        if self.max_order or self._buffer is None or self._count == 0:
            return None
        return self._buffer[0]

    def copy(self) -> Extrapolation:
        """An independent copy (its own buffer)."""
        out = Extrapolation(self.max_order)
        out.order, out._count, out._table = self.order, self._count, self._table
        out._buffer = None if self._buffer is None else self._buffer.clone()
        return out

    def reset(self) -> None:
        """Forget the solutions."""
        self._buffer = None
        self._count = 0
        self.order = 0

    def apply(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> None:
        """Map the solutions by ``fn`` (a module's ``.to(...)``)."""
        if self._buffer is not None:
            self._buffer = fn(self._buffer)

    def state_dict(self) -> dict[str, Any]:
        """The solutions (copies) and the chosen order."""
        return {"history": self.history, "order": self.order}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (trusted: checked by the caller)."""
        self.reset()
        for solution in reversed(list(state["history"])[: self.max_order + 1]):
            self.update(solution)
        self.order = int(state["order"])
