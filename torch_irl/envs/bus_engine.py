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
from torch_irl.envs.world import World, check_finite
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
    check_finite(theta_1=theta_1, replacement_cost=replacement_cost)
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
        increments: (J,) p̂, the maximum-likelihood estimate with the censored transitions
            (:func:`estimate_increments`); p̂_j = n_j / n where none is censored.
        std_errors: (J,) their standard errors from the inverse information (the multinomial
            √(p̂_j(1 − p̂_j)/n) where none is censored).
        counts: (J,) n_j, the transitions whose increment j is observed.
        n_transitions: n, the transitions the estimate uses: the observed increments and
            the censored ones.
        n_censored: transitions into the top bin whose increment is known only to be at
            least the bins that were left to it (the top bin absorbs).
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
    panel's observed transitions, by maximum likelihood.

    A transition into the top bin from a base b (x kept, 0 replaced) within ``n_increments −
    1`` bins of it is censored: its increment is only known to be at least m = top − b. Its
    likelihood is P(j ≥ m), so the estimate is the Kaplan-Meier one, the maximum of the
    censored likelihood: with d_j the observed increments j and r_j the transitions known to
    have an increment of at least j (observed ≥ j, or censored at m > j), the hazards
    h_j = d_j / r_j give p̂_j = h_j Π_{i<j} (1 − h_i) (and p̂_{J−1} the mass left). Without
    censoring p̂_j = d_j / n. Leaving the censored transitions out instead keeps those from
    near the top only where their increment was small, and biases p̂ toward small
    increments. The standard errors are the delta method's through the hazards, whose
    estimates are independent with variances h_j(1 − h_j)/r_j (Greenwood's; the
    multinomial ones without censoring).

    Args:
        panel: a panel with S = n bins and A = 2 actions (keep, replace).
        discount: β of the estimated MDP.
        n_increments: J, the increments 0, …, J − 1 the model allows.
        dtype: float dtype.

    Raises:
        ValueError: a panel with another number of actions, an increment outside
            [0, J) (the data contradict the model: the row is named), no transitions, or
            censored transitions whose mass the data cannot share among the larger
            increments (none is known to reach them).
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
    observed = jump[~censored]
    if observed.numel() == 0:
        raise ValueError(f"{panel.source}: no uncensored transitions to estimate increments from")
    counts = torch.bincount(observed, minlength=n_increments)
    # Censored at m: an increment of at least m = top − base (m ≥ 1 tells something).
    at_least = torch.bincount((top - base)[censored], minlength=n_increments)
    p, std_errors = _censored_increments(counts, at_least, dtype, panel.source)
    n = int(counts.sum() + at_least[1:].sum())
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
        std_errors=std_errors,
        counts=counts,
        n_transitions=n,
        n_censored=int(censored.sum()),
    )


def _censored_increments(
    counts: torch.Tensor, at_least: torch.Tensor, dtype: torch.dtype, source: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """(p̂, standard errors) of increments observed ``counts[j]`` times and known to be at
    least m ``at_least[m]`` times (:func:`estimate_increments`: the Kaplan-Meier estimate
    and the delta method through its hazards)."""
    d, c = counts.to(torch.float64), at_least.to(torch.float64)
    # r_j: observed increments ≥ j, and censored ones known to be ≥ m > j.
    at_risk = d.flip(0).cumsum(0).flip(0) + (c.flip(0).cumsum(0).flip(0) - c)
    hazard = torch.where(at_risk > 0, d / at_risk.clamp(min=1), torch.zeros_like(d))
    hazard[-1] = 1.0  # the largest increment the model allows takes the mass left
    survive = torch.cat([d.new_ones(1), (1 - hazard[:-1]).cumprod(0)])
    unshared = (at_risk[:-1] == 0) & (survive[:-1] > 0)
    if bool(unshared.any()):
        j = int(unshared.nonzero()[0])
        raise ValueError(
            f"{source}: censored transitions put mass on increments of {j} or more, but "
            f"none is observed to be {j} or more: the data cannot share it among them"
        )

    p = hazard * survive
    variance = hazard * (1 - hazard) / at_risk.clamp(min=1)
    variance[-1] = 0.0
    # ∂p_j/∂h_j = Π_{i<j} (1 − h_i); ∂p_j/∂h_k = −h_j Π_{i<j, i≠k} (1 − h_i) for k < j.
    n = d.numel()
    grad = d.new_zeros(n, n)
    for j in range(n):
        grad[j, j] = survive[j]
        for k in range(j):
            others = torch.cat([1 - hazard[:k], 1 - hazard[k + 1 : j]])
            grad[j, k] = -hazard[j] * others.prod()
    covariance = grad @ torch.diag(variance) @ grad.T
    std_errors = covariance.diagonal().clamp(min=0).sqrt()
    return p.to(dtype), std_errors.to(dtype)
