"""The tabular MDP: one sparse representation of a discrete world.

Transitions are stored as up to ``K`` successors per state-action pair,
``next_state[S, A, K]`` with probabilities ``prob[S, A, K]``, so that a Bellman backup is a
gather and a weighted sum and a visitation step is a scatter-add: O(S·A·K) instead of
O(S²·A); those maps are ``expected_next`` and ``push`` of ``torch_irl.ops``. The conventions
(horizon, terminal and disallowed actions) are documented in ``docs/concepts/mdp.md``.
This module imports nothing of the package but ``torch_irl.memory`` (the bottom layer).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Literal

import torch

from torch_irl.memory import check_memory

__all__ = ["PROB_ATOL", "TabularMDP"]

#: Absolute tolerance on a transition row or start distribution summing to one.
PROB_ATOL = 1e-5


def _require_tensor(name: str, value: object) -> torch.Tensor:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    return value


def _require_shape(name: str, tensor: torch.Tensor, shape: tuple[int, ...]) -> None:
    if tuple(tensor.shape) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(tensor.shape)}")


def _first_index(mask: torch.Tensor) -> tuple[int, ...]:
    """The index of the first True entry of ``mask`` (which must have one), as ints."""
    return tuple(int(i) for i in mask.nonzero()[0])


def _check_distribution(name: str, p: torch.Tensor) -> None:
    """A probability vector: finite, non-negative, summing to 1 within :data:`PROB_ATOL`."""
    bad = ~torch.isfinite(p) | (p < 0)
    if bool(bad.any()):
        (s,) = _first_index(bad)
        raise ValueError(f"{name}[{s}] = {float(p[s])} is not a probability")
    if abs(float(p.sum()) - 1) > PROB_ATOL:
        raise ValueError(f"{name} sums to {float(p.sum()):.8g}, not 1")


def _require_constant(name: str, t: torch.Tensor) -> None:
    if t.requires_grad:  # the kernels read NumPy views, which autograd never sees
        raise ValueError(
            f"{name} requires grad, but the MDP's tensors are constants: the planners' "
            f"backward passes are with respect to the reward only; pass {name}.detach()"
        )


def _checked_initial(initial: torch.Tensor, n_states: int, prob: torch.Tensor) -> torch.Tensor:
    """A start distribution checked against the table's size, device and dtype, as a
    normalised tensor in that dtype."""
    initial = _require_tensor("initial", initial)
    _require_shape("initial", initial, (n_states,))
    if not initial.dtype.is_floating_point:
        raise TypeError(f"initial must be a float tensor, got {initial.dtype}")
    if initial.device != prob.device:
        raise ValueError(f"initial is on {initial.device} but prob is on {prob.device}")
    _require_constant("initial", initial)
    initial = initial.to(prob.dtype)
    _check_distribution("initial", initial)
    return initial / initial.sum()


def _check_timing(discount: float, horizon: int | None, terminal: torch.Tensor) -> None:
    """The discount in [0, 1] and the horizon an int ≥ 1 or None; γ = 1 without a horizon
    needs terminal states."""
    if isinstance(discount, bool) or not isinstance(discount, int | float):
        raise TypeError(f"discount must be a float, got {type(discount).__name__}")
    if not (math.isfinite(discount) and 0.0 <= discount <= 1.0):
        raise ValueError(f"discount must lie in [0, 1], got {discount}")
    if horizon is not None:
        if isinstance(horizon, bool) or not isinstance(horizon, int):
            raise TypeError(f"horizon must be an int or None, got {type(horizon).__name__}")
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
    elif discount == 1.0 and not bool(terminal.any()):
        raise ValueError(
            "discount = 1 without a horizon needs terminal states (a stochastic shortest "
            "path); give a horizon, terminal states or a discount < 1"
        )


def _canonical_successors(
    next_state: torch.Tensor, prob: torch.Tensor, n_states: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Merge duplicate successors and move zero-probability padding to the end.

    Successors of each (s, a) come out sorted by state index, each once, with their
    probabilities summed; padding has index 0 and probability 0. ``K`` shrinks to the largest
    number of distinct positive-probability successors (at least 1).
    """
    key = torch.where(prob > 0, next_state, torch.full_like(next_state, n_states))
    key, order = torch.sort(key, dim=-1, stable=True)
    p = torch.gather(prob, -1, order)
    starts = torch.ones_like(key, dtype=torch.bool)
    starts[..., 1:] = key[..., 1:] != key[..., :-1]
    starts &= key < n_states
    group = torch.cumsum(starts.to(torch.int64), dim=-1) - 1
    n_groups = starts.sum(-1)
    width = max(1, int(n_groups.max()) if n_groups.numel() else 1)
    valid = key < n_states
    slot = torch.where(valid, group, torch.full_like(group, width))  # width = discard slot
    merged_p = torch.zeros(*key.shape[:-1], width + 1, dtype=prob.dtype, device=prob.device)
    merged_p.scatter_add_(-1, slot, torch.where(valid, p, torch.zeros_like(p)))
    merged_s = torch.zeros(*key.shape[:-1], width + 1, dtype=torch.int64, device=key.device)
    merged_s.scatter_(-1, torch.where(starts, slot, torch.full_like(slot, width)), key)
    return merged_s[..., :width].contiguous(), merged_p[..., :width].contiguous()


class TabularMDP:
    """A finite MDP with sparse transitions.

    Args:
        next_state: (S, A, K) integer tensor, the possible successors of each (s, a).
        prob: (S, A, K) float tensor, their probabilities. For every allowed action of a
            non-terminal state the row sums to 1 (within :data:`PROB_ATOL`, then renormalised);
            other rows sum to 1 or to 0. Zero-probability padding is allowed and duplicate
            successors are merged.
        initial: (S,) start distribution.
        discount: γ in [0, 1].
        horizon: number of decisions H (rewards at t = 0..H-1), or None for an infinite
            horizon (discounted if γ < 1, a stochastic shortest path if γ = 1).
        terminal: (S,) bool, absorbing states: no reward, no decision, value 0.
        allowed: (S, A) bool, the actions permitted in each state (default all). Every
            non-terminal state needs at least one.

    Raises:
        TypeError: a tensor argument is not a tensor or has the wrong dtype.
        ValueError: shapes, index ranges, probabilities, discount or horizon are invalid (the
            message names the state and action concerned), or ``prob`` or ``initial``
            requires grad (gradients flow to the reward only).
    """

    next_state: torch.Tensor
    prob: torch.Tensor
    initial: torch.Tensor
    terminal: torch.Tensor
    allowed: torch.Tensor
    discount: float
    horizon: int | None
    #: Whether any state is terminal / any action disallowed (the ops skip no-op masks).
    has_terminal: bool
    has_disallowed: bool
    _decides: torch.Tensor

    def __init__(
        self,
        next_state: torch.Tensor,
        prob: torch.Tensor,
        initial: torch.Tensor,
        *,
        discount: float,
        horizon: int | None = None,
        terminal: torch.Tensor | None = None,
        allowed: torch.Tensor | None = None,
    ) -> None:
        next_state = _require_tensor("next_state", next_state)
        prob = _require_tensor("prob", prob)
        initial = _require_tensor("initial", initial)
        if next_state.ndim != 3:
            raise ValueError(f"next_state must have shape (S, A, K), got {tuple(next_state.shape)}")
        if (
            next_state.dtype.is_floating_point
            or next_state.dtype.is_complex
            or (next_state.dtype == torch.bool)
        ):
            raise TypeError(f"next_state must be an integer tensor, got {next_state.dtype}")
        n_states, n_actions, _ = next_state.shape
        if n_states == 0 or n_actions == 0 or next_state.shape[2] == 0:
            raise ValueError(f"next_state must be non-empty, got shape {tuple(next_state.shape)}")
        _require_shape("prob", prob, tuple(next_state.shape))
        if prob.dtype not in (torch.float32, torch.float64):
            raise TypeError(f"prob must be float32 or float64, got {prob.dtype}")
        device = prob.device
        if next_state.device != device:
            raise ValueError(f"next_state is on {next_state.device} but prob is on {device}")
        _require_constant("prob", prob)
        initial = _checked_initial(initial, n_states, prob)
        next_state = next_state.to(torch.int64)

        if terminal is None:
            terminal = torch.zeros(n_states, dtype=torch.bool, device=device)
        terminal = _require_tensor("terminal", terminal)
        _require_shape("terminal", terminal, (n_states,))
        if terminal.dtype != torch.bool:
            raise TypeError(f"terminal must be a bool tensor, got {terminal.dtype}")
        if allowed is None:
            allowed = torch.ones(n_states, n_actions, dtype=torch.bool, device=device)
        allowed = _require_tensor("allowed", allowed)
        _require_shape("allowed", allowed, (n_states, n_actions))
        if allowed.dtype != torch.bool:
            raise TypeError(f"allowed must be a bool tensor, got {allowed.dtype}")
        for name, t in (("terminal", terminal), ("allowed", allowed)):
            if t.device != device:
                raise ValueError(f"{name} is on {t.device} but prob is on {device}")

        bad = (next_state < 0) | (next_state >= n_states)
        if bool(bad.any()):
            s, a, k = _first_index(bad)
            raise ValueError(
                f"next_state[{s}, {a}, {k}] = {int(next_state[s, a, k])} is out of range "
                f"[0, {n_states})"
            )
        if not bool(torch.isfinite(prob).all()):
            s, a, k = _first_index(~torch.isfinite(prob))
            raise ValueError(f"prob[{s}, {a}, {k}] is not finite: {float(prob[s, a, k])}")
        if bool((prob < 0).any()):
            s, a, k = _first_index(prob < 0)
            raise ValueError(f"prob[{s}, {a}, {k}] is negative: {float(prob[s, a, k])}")
        row_sum = prob.sum(-1)
        decides = allowed & ~terminal[:, None]
        off = decides & ((row_sum - 1).abs() > PROB_ATOL)
        if bool(off.any()):
            s, a = _first_index(off)
            raise ValueError(
                f"transition probabilities of state {s}, action {a} sum to "
                f"{float(row_sum[s, a]):.8g}, not 1 (tolerance {PROB_ATOL})"
            )
        off = ~decides & ((row_sum - 1).abs() > PROB_ATOL) & (row_sum.abs() > PROB_ATOL)
        if bool(off.any()):
            s, a = _first_index(off)
            raise ValueError(
                f"transition probabilities of state {s}, action {a} (disallowed or terminal) "
                f"sum to {float(row_sum[s, a]):.8g}; they must sum to 1 or to 0"
            )
        no_action = ~terminal & ~allowed.any(-1)
        if bool(no_action.any()):
            (s,) = _first_index(no_action)
            raise ValueError(f"state {s} is not terminal and has no allowed action")
        _check_timing(discount, horizon, terminal)

        # Renormalise rows that are off by more than rounding, so that mass is conserved;
        # rows already summing to 1 are kept bit for bit (to_dense round-trips exactly).
        off = (row_sum > PROB_ATOL) & ((row_sum - 1).abs() > 8 * torch.finfo(prob.dtype).eps)
        scale = torch.where(off, row_sum, torch.ones_like(row_sum))
        prob = prob / scale[..., None]
        self.next_state, self.prob = _canonical_successors(next_state, prob, n_states)
        self.initial = initial
        self.terminal = terminal
        self.allowed = allowed
        self.discount = float(discount)
        self.horizon = horizon
        self._flags()

    def _flags(self) -> None:
        # Read on every sweep; computed once so that the ops skip masks that change nothing.
        self.has_terminal = bool(self.terminal.any())
        self.has_disallowed = not bool(self.allowed.all())
        self._decides = self.allowed & ~self.terminal[:, None]

    # ----------------------------------------------------------------------------- shape
    @property
    def n_states(self) -> int:
        """S, the number of states."""
        return int(self.next_state.shape[0])

    @property
    def n_actions(self) -> int:
        """A, the number of actions."""
        return int(self.next_state.shape[1])

    @property
    def n_successors(self) -> int:
        """K, the largest number of successors of a state-action pair."""
        return int(self.next_state.shape[2])

    @property
    def dtype(self) -> torch.dtype:
        """The float dtype of probabilities (and of every value computed on this MDP)."""
        return self.prob.dtype

    @property
    def device(self) -> torch.device:
        """The device that holds the tensors."""
        return self.prob.device

    @property
    def decides(self) -> torch.Tensor:
        """(S, A) bool: the action is allowed and the state is not terminal (computed once)."""
        return self._decides

    def __repr__(self) -> str:
        return (
            f"TabularMDP(n_states={self.n_states}, n_actions={self.n_actions}, "
            f"n_successors={self.n_successors}, discount={self.discount}, "
            f"horizon={self.horizon}, n_terminal={int(self.terminal.sum())}, "
            f"dtype={self.dtype}, device={self.device})"
        )

    # -------------------------------------------------------------------- conversions
    @classmethod
    def from_dense(
        cls,
        transitions: torch.Tensor,
        initial: torch.Tensor,
        *,
        discount: float,
        horizon: int | None = None,
        terminal: torch.Tensor | None = None,
        allowed: torch.Tensor | None = None,
    ) -> TabularMDP:
        """Build an MDP from a dense (S, A, S) transition tensor P[s, a, s'].

        Raises:
            TypeError, ValueError: as the constructor, and when ``transitions`` is not
                (S, A, S).
        """
        transitions = _require_tensor("transitions", transitions)
        if transitions.ndim != 3 or transitions.shape[0] != transitions.shape[2]:
            raise ValueError(
                f"transitions must have shape (S, A, S), got {tuple(transitions.shape)}"
            )
        if transitions.numel() == 0:
            raise ValueError(
                f"transitions must be non-empty (S, A ≥ 1), got {tuple(transitions.shape)}"
            )
        nonzero = transitions != 0
        width = max(1, int(nonzero.sum(-1).max()))
        order = torch.argsort(nonzero.to(torch.int8), dim=-1, descending=True, stable=True)
        next_state = order[..., :width].contiguous()
        prob = torch.gather(transitions, -1, next_state)
        return cls(
            next_state,
            prob,
            initial,
            discount=discount,
            horizon=horizon,
            terminal=terminal,
            allowed=allowed,
        )

    def to_dense(self) -> torch.Tensor:
        """The dense (S, A, S) transition tensor P[s, a, s'].

        Raises:
            TooLarge: S²·A entries do not fit in memory.
        """
        size = self.n_states**2 * self.n_actions
        check_memory(size * self.dtype.itemsize, f"a dense transition table of {size} entries")
        dense = torch.zeros(
            self.n_states, self.n_actions, self.n_states, dtype=self.dtype, device=self.device
        )
        return dense.scatter_add_(-1, self.next_state, self.prob)

    def _map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> TabularMDP:
        """A copy with every tensor mapped by ``fn`` (trusted: no re-validation)."""
        out = object.__new__(TabularMDP)
        out.next_state = fn(self.next_state)
        out.prob = fn(self.prob)
        out.initial = fn(self.initial)
        out.terminal = fn(self.terminal)
        out.allowed = fn(self.allowed)
        out.discount = self.discount
        out.horizon = self.horizon
        out._flags()
        return out

    def to(
        self, device: torch.device | str | None = None, dtype: torch.dtype | None = None
    ) -> TabularMDP:
        """A copy on ``device`` with float tensors in ``dtype`` (float32 or float64).

        Raises:
            TypeError: ``dtype`` is not float32 or float64.
        """
        if dtype is not None and dtype not in (torch.float32, torch.float64):
            raise TypeError(f"dtype must be float32 or float64, got {dtype}")

        def move(t: torch.Tensor) -> torch.Tensor:
            return t.to(device=device, dtype=dtype if t.is_floating_point() else None)

        return self._map(move)

    def replace(
        self,
        *,
        initial: torch.Tensor | None = None,
        discount: float | None = None,
        horizon: int | Literal["keep"] | None = "keep",
    ) -> TabularMDP:
        """A copy with a new start distribution, discount or horizon (validated).

        ``horizon=None`` makes the copy infinite-horizon; leaving it out keeps the horizon.
        The copy shares this MDP's table (the same tensors, already valid), and so the
        kernels' copy of it: at 10⁶ states a new table and its kernel copy took 1.1 GB.

        Raises:
            TypeError, ValueError: as the constructor, for the new values.
        """
        discount = self.discount if discount is None else discount
        new_horizon = self.horizon if horizon == "keep" else horizon
        _check_timing(discount, new_horizon, self.terminal)
        start = (
            self.initial if initial is None else _checked_initial(initial, self.n_states, self.prob)
        )
        out = self._map(lambda t: t)
        out.initial, out.discount, out.horizon = start, float(discount), new_horizon
        return out

    # ----------------------------------------------------------------------- checking
    def check_discounted(self, algorithm: str) -> None:
        """Require a discounted infinite-horizon MDP (γ < 1, no horizon) for ``algorithm``.

        Raises:
            ValueError: naming the algorithm, γ and the horizon.
        """
        if self.horizon is not None or not self.discount < 1:
            raise ValueError(
                f"{algorithm} needs a discounted infinite-horizon MDP (γ < 1, no horizon); "
                f"this one has γ = {self.discount}, horizon {self.horizon}"
            )

    def check_distribution(self, p: torch.Tensor, *, name: str = "initial") -> torch.Tensor:
        """Validate an (S,) start distribution as the constructor does ``initial``; return it
        in the MDP's dtype and device.

        Raises:
            TypeError: not a float tensor.
            ValueError: the wrong shape, a negative or non-finite entry, or a sum other than
                1 (within :data:`PROB_ATOL`); the message names the entry.
        """
        p = _require_tensor(name, p)
        _require_shape(name, p, (self.n_states,))
        if not p.dtype.is_floating_point:
            raise TypeError(f"{name} must be a float tensor, got {p.dtype}")
        _check_distribution(name, p.detach())
        return p.to(device=self.device, dtype=self.dtype)

    def check_reward(self, reward: torch.Tensor) -> torch.Tensor:
        """Validate a reward and return it as (S, A) (a broadcast view for an (S,) reward).

        Raises:
            TypeError: not a tensor, or a dtype or device other than the MDP's.
            ValueError: a shape other than (S,) or (S, A), or a non-finite entry.
        """
        reward = _require_tensor("reward", reward)
        if reward.dtype != self.dtype:
            raise TypeError(
                f"reward has dtype {reward.dtype} but the MDP has {self.dtype}; "
                "convert one of them (mdp.to(dtype=...))"
            )
        if reward.device != self.device:
            raise TypeError(f"reward is on {reward.device} but the MDP is on {self.device}")
        if tuple(reward.shape) == (self.n_states,):
            reward = reward[:, None].expand(self.n_states, self.n_actions)
        elif tuple(reward.shape) != (self.n_states, self.n_actions):
            raise ValueError(
                f"reward must have shape (S,) = ({self.n_states},) or (S, A) = "
                f"({self.n_states}, {self.n_actions}), got {tuple(reward.shape)}"
            )
        finite = torch.isfinite(reward.detach())
        if not bool(finite.all()):
            s, a = _first_index(~finite)
            raise ValueError(f"reward[{s}, {a}] is not finite: {float(reward.detach()[s, a])}")
        return reward

    def check_policy(
        self,
        policy: torch.Tensor,
        *,
        valid_rows: Callable[[torch.Tensor], bool] | None = None,
    ) -> torch.Tensor:
        """Validate a stochastic policy π(a|s), (S, A) or time-indexed (H, S, A).

        Rows of non-terminal states must be non-negative, sum to 1 (within
        :data:`PROB_ATOL`) and put no mass on disallowed actions. Rows of terminal states are
        not used.

        Args:
            policy: the policy.
            valid_rows: an optional faster test of the row conditions on the detached
                policy, run once its shape, dtype and device are checked: where it returns
                True the row checks are skipped (``torch_irl.ops.check_policy`` passes its
                compiled pass).

        Raises:
            TypeError: not a tensor, or a dtype or device other than the MDP's.
            ValueError: the shape or a row is invalid (the message names the row).
        """
        policy = _require_tensor("policy", policy)
        if policy.dtype != self.dtype:
            raise TypeError(f"policy has dtype {policy.dtype} but the MDP has {self.dtype}")
        if policy.device != self.device:
            raise TypeError(f"policy is on {policy.device} but the MDP is on {self.device}")
        sa = (self.n_states, self.n_actions)
        if policy.ndim == 3:
            if self.horizon is None or tuple(policy.shape) != (self.horizon, *sa):
                raise ValueError(
                    f"a time-indexed policy needs a finite horizon and shape (H, S, A) = "
                    f"({self.horizon}, {sa[0]}, {sa[1]}), got {tuple(policy.shape)}"
                )
        elif tuple(policy.shape) != sa:
            raise ValueError(f"policy must have shape (S, A) = {sa}, got {tuple(policy.shape)}")
        p = policy.detach()
        if valid_rows is not None and valid_rows(p):
            return policy  # (the checks below find what is wrong, and say it)
        live = ~self.terminal
        bad = (~torch.isfinite(p) | (p < 0)).any(-1) & live
        if bool(bad.any()):
            raise ValueError(f"policy row {_first_index(bad)} has a negative or non-finite entry")
        bad = ((p.sum(-1) - 1).abs() > PROB_ATOL) & live
        if bool(bad.any()):
            idx = _first_index(bad)
            raise ValueError(f"policy row {idx} sums to {float(p.sum(-1)[idx]):.8g}, not 1")
        bad = ((p > 0) & ~self.allowed).any(-1) & live
        if bool(bad.any()):
            raise ValueError(f"policy row {_first_index(bad)} puts mass on a disallowed action")
        return policy
