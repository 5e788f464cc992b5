"""Transition probabilities estimated from observed transitions.

The frequency estimator P̂(s' | s, a) = n(s, a, s') / n(s, a) is the maximum-likelihood
estimate of one multinomial per state-action pair, the first stage of Rust's (1987, §4)
nested fixed-point estimation; its standard errors are the multinomial
sqrt(P̂(1 − P̂) / n(s, a)). Additive (Dirichlet) smoothing adds α to every cell of a declared
support: P̃ = (n(s, a, s') + α) / (n(s, a) + α·K(s, a)), the posterior mean under a symmetric
Dirichlet(α) prior on that support. The estimate is stored sparsely, as a
:class:`TabularMDP` with only the successors a pair can reach (observed, or in the smoothing
support). Pairs never observed are never filled silently: they raise, or are filled as the
caller names and recorded. Everything is documented in ``docs/concepts/panel_data.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, overload

import torch

from torch_irl.data.panel import Panel
from torch_irl.mdp import TabularMDP
from torch_irl.memory import check_memory

__all__ = ["FILLS", "SUPPORTS", "TransitionEstimate", "estimate_transitions"]

Fill = Literal["error", "uniform", "stay", "disallow"]
Support = Literal["action", "all"]

#: What ``unobserved`` may say about pairs never observed.
FILLS: tuple[str, ...] = ("error", "uniform", "stay", "disallow")
#: Where additive smoothing puts its mass.
SUPPORTS: tuple[str, ...] = ("action", "all")

#: How many unobserved pairs an error message lists.
_SHOWN = 5


@dataclass(frozen=True, eq=False)
class TransitionEstimate:
    """Transition probabilities estimated from data, with their counts and standard errors.

    Attributes:
        mdp: the estimated MDP; ``mdp.next_state[s, a, :]`` holds only the successors observed
            after (s, a), or those of the smoothing support (K = the widest row).
        counts: (S, A, K) int64, the number of observed transitions (s, a) →
            ``mdp.next_state[s, a, k]``; 0 on smoothing-only cells, filled pairs and padding.
        n_observations: (S, A) int64, n(s, a), the observed transitions out of each pair.
        std_errors: (S, A, K), aligned with ``mdp.prob``: sqrt(n·P̂(1 − P̂)) / (n + α·K(s, a))
            with P̂ = counts / n, the sampling standard deviation of the estimator (the
            multinomial sqrt(P̂(1 − P̂)/n) when α = 0); NaN on the cells of filled pairs (no
            data), 0 on padding.
        unobserved: (U, 2) int64, the (s, a) pairs never observed among those that need a
            row (allowed actions of non-terminal states), sorted by state then action.
        fill: how they were filled: ``error`` (there were none), ``uniform``, ``stay`` or
            ``disallow``.
        method: ``frequency`` (α = 0) or ``additive`` (α > 0).
        smoothing: α.
        support: the smoothing support, ``action`` or ``all`` (used only when α > 0).
    """

    mdp: TabularMDP
    counts: torch.Tensor
    n_observations: torch.Tensor
    std_errors: torch.Tensor
    unobserved: torch.Tensor
    fill: str
    method: str
    smoothing: float
    support: str

    @property
    def n_transitions(self) -> int:
        """N, the number of observed transitions."""
        return int(self.n_observations.sum())

    @property
    def filled(self) -> torch.Tensor:
        """(S, A) bool: the pairs whose row was filled (or disallowed) for lack of data."""
        mask = torch.zeros(self.mdp.n_states, self.mdp.n_actions, dtype=torch.bool)
        mask[self.unobserved[:, 0], self.unobserved[:, 1]] = True
        return mask

    def __repr__(self) -> str:
        return (
            f"TransitionEstimate(n_transitions={self.n_transitions}, method={self.method!r}, "
            f"smoothing={self.smoothing}, n_unobserved={self.unobserved.shape[0]}, "
            f"fill={self.fill!r}, mdp={self.mdp!r})"
        )


@overload
def estimate_transitions(
    data: Panel,
    /,
    *,
    n_states: int | None = None,
    n_actions: int | None = None,
    smoothing: float = 0.0,
    support: Support = "action",
    unobserved: Fill = "error",
    discount: float,
    horizon: int | None = None,
    initial: torch.Tensor | None = None,
    terminal: torch.Tensor | None = None,
    allowed: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
) -> TransitionEstimate: ...


@overload
def estimate_transitions(
    data: torch.Tensor,
    actions: torch.Tensor,
    next_states: torch.Tensor,
    /,
    *,
    n_states: int,
    n_actions: int,
    smoothing: float = 0.0,
    support: Support = "action",
    unobserved: Fill = "error",
    discount: float,
    horizon: int | None = None,
    initial: torch.Tensor,
    terminal: torch.Tensor | None = None,
    allowed: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
) -> TransitionEstimate: ...


def estimate_transitions(
    data: Panel | torch.Tensor,
    actions: torch.Tensor | None = None,
    next_states: torch.Tensor | None = None,
    /,
    *,
    n_states: int | None = None,
    n_actions: int | None = None,
    smoothing: float = 0.0,
    support: Support = "action",
    unobserved: Fill = "error",
    discount: float,
    horizon: int | None = None,
    initial: torch.Tensor | None = None,
    terminal: torch.Tensor | None = None,
    allowed: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
) -> TransitionEstimate:
    """Estimate P(s' | s, a) from a panel's transitions, or from (N,) arrays of them.

    Args:
        data: a :class:`Panel` (its consecutive rows within segments), or the (N,) states of
            N observed transitions, with ``actions`` and ``next_states`` (N,) beside it.
        actions, next_states: with arrays only.
        n_states, n_actions: S and A (required with arrays; a panel's own by default).
        smoothing: α ≥ 0 added to every cell of the support of an observed pair.
        support: where smoothing puts mass: ``action``, the successors observed after action
            a from any state (K = the largest such set), or ``all``, every state (K = S).
        unobserved: what to do with allowed pairs of non-terminal states never observed:
            ``error`` raises; ``uniform`` gives them P(s' | s, a) = 1/S (K = S); ``stay``
            P(s | s, a) = 1; ``disallow`` marks the action not allowed in that state.
        discount, horizon, terminal: as :class:`TabularMDP`.
        initial: (S,) start distribution; a panel's default is the empirical distribution
            of its segments' first states (required with arrays).
        allowed: (S, A) bool, the actions permitted (default all); observed transitions
            must use allowed actions of non-terminal states.
        dtype: float64 or float32.

    Returns:
        The :class:`TransitionEstimate`.

    Raises:
        TypeError: arrays that are not integer tensors, or a wrong argument type.
        ValueError: arrays of different lengths or with out-of-range entries, an observed
            transition out of a terminal state or by a disallowed action (naming where),
            unobserved pairs with ``unobserved="error"`` (how many, and the first few),
            ``disallow`` leaving a state without actions, or invalid MDP arguments.
    """
    if isinstance(data, Panel):
        if actions is not None or next_states is not None:
            raise TypeError("with a Panel, give no actions or next_states arrays")
        for name, given, own in (
            ("n_states", n_states, data.n_states),
            ("n_actions", n_actions, data.n_actions),
        ):
            if given is not None and given != own:
                raise ValueError(f"{name} = {given} but the panel has {name} = {own}")
        rows = data._transition_rows()
        s, a = data.state[rows], data.action[rows]
        s2 = data.state[rows + 1]
        n_states, n_actions = data.n_states, data.n_actions

        def where(i: int) -> str:
            return data.locate(int(rows[i]))

        if initial is None:
            initial = data.start_distribution(dtype=dtype)
    else:
        if n_states is None or n_actions is None:
            raise ValueError("n_states and n_actions are required with transition arrays")
        if initial is None:
            raise ValueError(
                "initial is required with transition arrays (a Panel gives the empirical "
                "distribution of its segments' first states)"
            )
        s, a, s2 = _check_arrays(data, actions, next_states, n_states, n_actions)

        def where(i: int) -> str:
            return f"transition {i}"

    return _estimate(
        s,
        a,
        s2,
        where,
        n_states=n_states,
        n_actions=n_actions,
        smoothing=smoothing,
        support=support,
        fill=unobserved,
        discount=discount,
        horizon=horizon,
        initial=initial,
        terminal=terminal,
        allowed=allowed,
        dtype=dtype,
    )


def _check_arrays(
    states: object, actions: object, next_states: object, n_states: int, n_actions: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    out = []
    for name, x, size in (
        ("states", states, n_states),
        ("actions", actions, n_actions),
        ("next_states", next_states, n_states),
    ):
        if not isinstance(x, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
        if x.dtype.is_floating_point or x.dtype.is_complex or x.dtype == torch.bool:
            raise TypeError(f"{name} must be an integer tensor, got {x.dtype}")
        if x.ndim != 1:
            raise ValueError(f"{name} must be 1-D (N,), got shape {tuple(x.shape)}")
        x = x.cpu().to(torch.int64)
        bad = (x < 0) | (x >= size)
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(f"{name}[{i}] = {int(x[i])} is out of range [0, {size})")
        out.append(x)
    if len({x.shape[0] for x in out}) > 1:
        raise ValueError(
            "states, actions and next_states differ in length: "
            f"{', '.join(str(x.shape[0]) for x in out)}"
        )
    return out[0], out[1], out[2]


def _mask(name: str, value: torch.Tensor | None, shape: tuple[int, ...]) -> torch.Tensor | None:
    if value is None:
        return None
    if not isinstance(value, torch.Tensor) or value.dtype != torch.bool:
        raise TypeError(f"{name} must be a bool tensor of shape {shape}")
    if tuple(value.shape) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {tuple(value.shape)}")
    return value.cpu()


def _pairs(pairs: torch.Tensor) -> str:
    shown = ", ".join(f"({int(s)}, {int(a)})" for s, a in pairs[:_SHOWN].tolist())
    return shown + (", ..." if pairs.shape[0] > _SHOWN else "")


def _estimate(
    s: torch.Tensor,
    a: torch.Tensor,
    s2: torch.Tensor,
    where: Callable[[int], str],
    *,
    n_states: int,
    n_actions: int,
    smoothing: float,
    support: str,
    fill: str,
    discount: float,
    horizon: int | None,
    initial: torch.Tensor,
    terminal: torch.Tensor | None,
    allowed: torch.Tensor | None,
    dtype: torch.dtype,
) -> TransitionEstimate:
    if isinstance(smoothing, bool) or not isinstance(smoothing, int | float):
        raise TypeError(f"smoothing must be a float, got {type(smoothing).__name__}")
    if not (math.isfinite(smoothing) and smoothing >= 0):
        raise ValueError(f"smoothing must be a finite number >= 0, got {smoothing}")
    if support not in SUPPORTS:
        raise ValueError(f"support must be one of {', '.join(SUPPORTS)}; got {support!r}")
    if fill not in FILLS:
        raise ValueError(f"unobserved must be one of {', '.join(FILLS)}; got {fill!r}")
    if dtype not in (torch.float32, torch.float64):
        raise TypeError(f"dtype must be float32 or float64, got {dtype}")
    n_s, n_a = n_states, n_actions
    terminal = _mask("terminal", terminal, (n_s,))
    allowed = _mask("allowed", allowed, (n_s, n_a))
    term = terminal if terminal is not None else torch.zeros(n_s, dtype=torch.bool)
    allow = allowed.clone() if allowed is not None else torch.ones(n_s, n_a, dtype=torch.bool)

    pair = s * n_a + a
    n_obs = torch.bincount(pair, minlength=n_s * n_a)
    # Observed data must be consistent with the declared model.
    for bad, what in (
        (term[s], "leaves terminal state"),
        (~allow[s, a], "uses an action not allowed in state"),
    ):
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(
                f"{where(i)}: the observed transition {int(s[i])} -> {int(s2[i])} under "
                f"action {int(a[i])} {what} {int(s[i])}"
            )
    decides = allow & ~term[:, None]
    missing = decides & (n_obs.reshape(n_s, n_a) == 0)
    unobserved = missing.nonzero()
    n_missing = int(unobserved.shape[0])
    if n_missing and fill == "error":
        raise ValueError(
            f"{n_missing} of {int(decides.sum())} state-action pairs are never observed: "
            f"(s, a) = {_pairs(unobserved)}; fill them with unobserved='uniform', 'stay' or "
            "'disallow', or declare them in allowed/terminal"
        )
    if fill == "disallow" and n_missing:
        allow[missing] = False
        stuck = ~term & ~allow.any(1)
        if bool(stuck.any()):
            states = stuck.nonzero().squeeze(1)
            shown = ", ".join(str(int(x)) for x in states[:_SHOWN]) + (
                ", ..." if states.shape[0] > _SHOWN else ""
            )
            raise ValueError(
                f"unobserved='disallow' would leave {states.shape[0]} state(s) with no "
                f"allowed action (no action observed there): {shown}; fill them with "
                "'uniform' or 'stay', or mark them terminal"
            )

    # The distinct observed (pair, successor) cells, sorted by pair then successor.
    cell, cell_count = torch.unique(pair * n_s + s2, return_counts=True)
    cell_pair, cell_succ = cell // n_s, cell % n_s
    observed = n_obs > 0
    flat_missing = missing.reshape(-1)
    alpha = float(smoothing)
    if alpha > 0 and support == "action":
        supports = [torch.unique(cell_succ[cell_pair % n_a == j]) for j in range(n_a)]
        widths = torch.tensor([x.shape[0] for x in supports], dtype=torch.int64)
        width = torch.where(observed, widths.repeat(n_s), 0)
    elif alpha > 0:
        width = torch.where(observed, n_s, 0)
    else:
        width = n_obs.new_zeros(n_s * n_a)
        width.index_add_(0, cell_pair, torch.ones_like(cell_pair))
    width = torch.where(flat_missing, {"uniform": n_s, "stay": 1}.get(fill, 0), width)
    k = max(1, int(width.max()) if width.numel() else 1)
    check_memory(
        n_s * n_a * k * (8 + 8 + 2 * dtype.itemsize), f"a transition estimate with K = {k}"
    )

    next_state = torch.zeros(n_s * n_a, k, dtype=torch.int64)
    counts = torch.zeros(n_s * n_a, k, dtype=torch.int64)
    if alpha > 0 and support == "action":
        for j, succ in enumerate(supports):
            rows = (observed.reshape(n_s, n_a)[:, j]).nonzero().squeeze(1) * n_a + j
            next_state[rows, : succ.shape[0]] = succ
            here = cell_pair % n_a == j
            slot = torch.searchsorted(succ, cell_succ[here])
            counts[cell_pair[here], slot] = cell_count[here]
    elif alpha > 0:
        next_state[observed] = torch.arange(n_s)
        counts[cell_pair, cell_succ] = cell_count
    else:
        slot = torch.arange(cell.shape[0]) - torch.searchsorted(cell_pair, cell_pair)
        next_state[cell_pair, slot] = cell_succ
        counts[cell_pair, slot] = cell_count
    if fill == "uniform":
        next_state[flat_missing] = torch.arange(n_s)
    elif fill == "stay":
        next_state[flat_missing, 0] = torch.arange(n_s).repeat_interleave(n_a)[flat_missing]

    stored = torch.arange(k) < width[:, None]
    n = n_obs.to(torch.float64)[:, None]
    denominator = n + alpha * width.to(torch.float64)[:, None]
    c = counts.to(torch.float64)
    estimated = stored & observed[:, None]
    prob = torch.where(estimated, (c + alpha) / denominator.clamp(min=1e-300), 0.0)
    p_hat = c / n.clamp(min=1)
    std = torch.where(
        estimated, torch.sqrt(n * p_hat * (1 - p_hat)) / denominator.clamp(min=1e-300), 0.0
    )
    filled = stored & flat_missing[:, None]
    prob = torch.where(filled, 1.0 / width.clamp(min=1).to(torch.float64)[:, None], prob)
    std = torch.where(filled, math.nan, std)

    shape = (n_s, n_a, k)
    mdp = TabularMDP(
        next_state.reshape(shape),
        prob.reshape(shape).to(dtype),
        initial,
        discount=discount,
        horizon=horizon,
        terminal=terminal,
        allowed=allow if (allowed is not None or fill == "disallow") else None,
    )
    if not torch.equal(mdp.next_state, next_state.reshape(shape)):  # pragma: no cover
        raise RuntimeError("the estimate's successors are not in the MDP's canonical order")
    return TransitionEstimate(
        mdp=mdp,
        counts=counts.reshape(shape),
        n_observations=n_obs.reshape(n_s, n_a),
        std_errors=std.reshape(shape).to(dtype),
        unobserved=unobserved,
        fill=fill,
        method="additive" if alpha > 0 else "frequency",
        smoothing=alpha,
        support=support,
    )
