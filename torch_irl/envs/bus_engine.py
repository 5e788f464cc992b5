"""The bus-engine replacement model of Rust (1987), "Optimal replacement of GMC bus engines:
an empirical model of Harold Zurcher", Econometrica 55(5).

Each month the superintendent observes a bus's odometer, discretised into mileage bins
x = 0, …, n − 1, and keeps the engine (action 0) or replaces it (action 1). Keeping costs
c(x) = 0.001·θ₁·x (maintenance that grows with mileage), replacing costs RC; after the
decision the bus drives j = 0, 1, 2, … bins with probabilities p_j, from x when kept and from
0 when replaced (the top bin absorbs). With type-1 extreme-value shocks of scale 1 on the
choices, the observed choice probabilities are the soft-optimal (τ = 1) policy of the reward
r(x, keep) = −0.001·θ₁·x, r(x, replace) = −RC at discount β: maximum-likelihood IRL on this
world is Rust's nested fixed-point (NFXP) estimator.

The first stage of Rust's two-step estimator, the pooled mileage increments, is the world's
structured transition estimator: :func:`estimate_increments`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from torch_irl.data.panel import Panel
from torch_irl.envs.world import World
from torch_irl.mdp import TabularMDP

__all__ = [
    "BUS_ACTIONS",
    "BUS_PARAMETERS",
    "IncrementEstimate",
    "bus_engine",
    "bus_transitions",
    "estimate_increments",
]

#: The actions: keep the engine, replace it.
BUS_ACTIONS = ("keep", "replace")
#: The reward's parameter names, in the order of the features' last axis.
BUS_PARAMETERS = ("theta_1", "RC")


def _check_increments(increments: Sequence[float]) -> tuple[float, ...]:
    p = tuple(float(v) for v in increments)
    if not p:
        raise ValueError("increments must list at least one probability")
    if any(not (math.isfinite(v) and v >= 0) for v in p):
        raise ValueError(f"increments must be probabilities, got {list(p)}")
    if abs(sum(p) - 1) > 1e-9:
        raise ValueError(f"increments must sum to 1, got {list(p)} (sum {sum(p):.12g})")
    return p


def bus_transitions(
    n_bins: int,
    increments: Sequence[float],
    *,
    discount: float,
    initial: torch.Tensor | None = None,
    dtype: torch.dtype = torch.float64,
) -> TabularMDP:
    """The mileage dynamics: keep x → min(x + j, n − 1), replace x → min(j, n − 1), with
    P(j) = ``increments[j]``.

    Args:
        n_bins: n, the number of mileage bins (≥ 2).
        increments: (J,) probabilities of driving j = 0, …, J − 1 bins in a month.
        discount: β.
        initial: (n,) start distribution (default: a new bus, x = 0).
        dtype: float dtype.

    Raises:
        ValueError: fewer than 2 bins, or increments that are not a distribution.
    """
    if isinstance(n_bins, bool) or not isinstance(n_bins, int) or n_bins < 2:
        raise ValueError(f"n_bins must be an integer >= 2, got {n_bins!r}")
    p = torch.tensor(_check_increments(increments), dtype=dtype)
    x = torch.arange(n_bins)
    j = torch.arange(len(p))
    keep = (x[:, None] + j[None, :]).clamp(max=n_bins - 1)
    replace = j[None, :].clamp(max=n_bins - 1).expand(n_bins, -1)
    next_state = torch.stack([keep, replace], dim=1)  # (n, 2, J)
    prob = p.expand(n_bins, 2, -1).clone()
    if initial is None:
        initial = torch.zeros(n_bins, dtype=dtype)
        initial[0] = 1.0
    return TabularMDP(next_state, prob, initial, discount=discount)


def bus_engine(
    n_bins: int = 90,
    *,
    theta_1: float = 2.293,
    replacement_cost: float = 10.075,
    increments: tuple[float, ...] = (0.3919, 0.5953, 0.0128),
    discount: float = 0.9999,
    dtype: torch.dtype = torch.float64,
) -> World:
    """Rust's bus-engine replacement world.

    The defaults are Rust's published estimates for his bus group 4 (Table IX; θ₁ = 2.293,
    RC = 10.075, p = (0.3919, 0.5953, 0.0128), β = 0.9999) on 90 bins of 5,000 miles.

    Args:
        n_bins: n, mileage bins.
        theta_1: θ₁, the maintenance cost per bin (times 0.001).
        replacement_cost: RC.
        increments: p, the probabilities of driving 0, 1, 2, … bins in a month.
        discount: β.
        dtype: float dtype.

    Returns:
        A :class:`World` whose ``features`` are (n, 2, 2) with ``true_reward = features @
        (θ₁, RC)``: φ(x, keep) = (−0.001·x, 0), φ(x, replace) = (0, −1); ``info`` has
        ``parameter_names`` (``theta_1``, ``RC``), ``parameters`` (their values), the
        ``increments`` and the world's structured transition estimator
        (``transition_estimator``: :func:`estimate_increments`).

    Raises:
        ValueError: a bad number of bins, increments that are not a distribution, or
            non-finite costs.
    """
    for name, value in (("theta_1", theta_1), ("replacement_cost", replacement_cost)):
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    mdp = bus_transitions(n_bins, increments, discount=discount, dtype=dtype)
    x = torch.arange(n_bins, dtype=dtype)
    features = torch.zeros(n_bins, 2, 2, dtype=dtype)
    features[:, 0, 0] = -0.001 * x
    features[:, 1, 1] = -1.0
    parameters = torch.tensor([theta_1, replacement_cost], dtype=dtype)
    return World(
        name="bus_engine",
        mdp=mdp,
        true_reward=features @ parameters,
        features=features,
        action_names=BUS_ACTIONS,
        info={
            "parameter_names": BUS_PARAMETERS,
            "parameters": parameters,
            "increments": tuple(float(v) for v in increments),
            "transition_estimator": estimate_increments,
        },
    )


@dataclass(frozen=True)
class IncrementEstimate:
    """The first stage of Rust's two-step estimator: pooled mileage increments.

    Attributes:
        mdp: the bus dynamics with the estimated increments (the panel's start distribution).
        increments: (J,) p̂_j = n_j / n.
        std_errors: (J,) their multinomial standard errors √(p̂_j(1 − p̂_j)/n).
        counts: (J,) n_j, the transitions with increment j.
        n_transitions: n, the transitions counted.
        n_censored: transitions into the top bin whose increment is not known (the top bin
            absorbs), left out.
        method: ``"increments"``.
    """

    mdp: TabularMDP
    increments: torch.Tensor
    std_errors: torch.Tensor
    counts: torch.Tensor
    n_transitions: int
    n_censored: int
    method: str = "increments"


def estimate_increments(
    panel: Panel,
    *,
    discount: float,
    n_increments: int = 3,
    dtype: torch.dtype = torch.float64,
) -> IncrementEstimate:
    """Estimate p by pooling the increments j = x' − x (kept) and j = x' (replaced) of the
    panel's observed transitions.

    A transition into the top bin from within ``n_increments − 1`` bins of it is censored (its
    increment may have been larger) and left out.

    Args:
        panel: a panel with S = n bins and A = 2 actions (keep, replace).
        discount: β of the estimated MDP.
        n_increments: J, the increments 0, …, J − 1 the model allows.
        dtype: float dtype.

    Raises:
        ValueError: a panel with another number of actions, an increment outside
            [0, J) (the data contradict the model: the row is named), or no transitions.
    """
    if panel.n_actions != 2:
        raise ValueError(
            f"the bus-engine model has 2 actions (keep, replace); the panel has {panel.n_actions}"
        )
    if n_increments < 1:
        raise ValueError(f"n_increments must be >= 1, got {n_increments}")
    top = panel.n_states - 1
    state, action, next_state, _ = panel.transitions()
    base = torch.where(action == 1, torch.zeros_like(state), state)
    jump = next_state - base
    bad = (jump < 0) | (jump >= n_increments)
    if bool(bad.any()):
        rows = panel._transition_rows()
        i = int(bad.nonzero()[0])
        raise ValueError(
            f"{panel.locate(int(rows[i]) + 1)}: mileage bin {int(next_state[i])} after bin "
            f"{int(state[i])} and action {BUS_ACTIONS[int(action[i])]} is an increment of "
            f"{int(jump[i])}, outside the model's 0..{n_increments - 1}"
        )
    censored = (next_state == top) & (base + n_increments - 1 > top)
    used = jump[~censored]
    if used.numel() == 0:
        raise ValueError(f"{panel.source}: no uncensored transitions to estimate increments from")
    counts = torch.bincount(used, minlength=n_increments)
    n = int(counts.sum())
    p = counts.to(dtype) / n
    mdp = bus_transitions(
        panel.n_states,
        [float(v) for v in p],
        discount=discount,
        initial=panel.start_distribution(dtype=dtype),
        dtype=dtype,
    )
    return IncrementEstimate(
        mdp=mdp,
        increments=p,
        std_errors=(p * (1 - p) / n).sqrt(),
        counts=counts,
        n_transitions=n,
        n_censored=int(censored.sum()),
    )
