"""Counterfactuals: the behaviour a fitted model predicts under changed parameters or
dynamics, with intervals by the delta method.

A counterfactual re-solves the model: the reward r(θ′) for changed parameters θ′ = c(θ̂)
(e.g. the replacement cost halved) on a possibly changed MDP (e.g. other mileage
increments), its soft-optimal policy π′, and outcomes g(θ̂) of π′:

- the occupancy: the long-run share of decisions in each state, d/Σd with
  d = Σ_t γ^t P(s_t = s) from the start distribution (the stationary distribution as γ → 1);
- the action rates Σ_s d(s) π′(a|s)/Σd (the bus engine's replacement demand per period);
- the value p₀·V′, the expected discounted utility including the choice shocks (the soft
  value; with extreme-value shocks of scale τ it omits τ·(Euler's constant) per period).

Their standard errors are the delta method's √(∇gᵀ Σ ∇g), with Σ the covariance of θ̂
(``torch_irl.inference.estimates``) and ∇g by autograd through the fixed point, exact for
dense systems (S ≤ ``DELTA_MAX_STATES``; above, the outcomes come without intervals).
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from dataclasses import dataclass, field

import torch

from torch_irl.mdp import TabularMDP
from torch_irl.planning import soft_value_iteration, state_visitation
from torch_irl.planning.bellman import policy_matrix

__all__ = ["DELTA_MAX_STATES", "Counterfactual", "counterfactual"]

#: The largest S whose occupancy is solved densely (and differentiably) for the delta method.
DELTA_MAX_STATES = 2048


@dataclass(frozen=True)
class Counterfactual:
    """One counterfactual's predictions.

    Attributes:
        name: what was changed (for tables).
        theta: (P,) the estimate θ̂ the counterfactual reward was evaluated at.
        policy: (S, A) π′.
        occupancy: (S,) the long-run share of decisions per state.
        action_rates: (A,) the long-run share of each action.
        action_rate_std_errors: (A,) their delta-method standard errors (None without a
            covariance, or above ``DELTA_MAX_STATES``).
        value: p₀·V′.
        value_std_error: its standard error (or None).
        level: the confidence level of :meth:`interval`.
    """

    name: str
    theta: torch.Tensor
    policy: torch.Tensor = field(repr=False)
    occupancy: torch.Tensor = field(repr=False)
    action_rates: torch.Tensor
    action_rate_std_errors: torch.Tensor | None
    value: float
    value_std_error: float | None
    level: float = 0.95

    def interval(self, estimate: float, std_error: float | None) -> tuple[float, float] | None:
        """The normal interval estimate ± z·se at ``level`` (None without a standard error)."""
        if std_error is None:
            return None
        z = statistics.NormalDist().inv_cdf(0.5 + self.level / 2)
        return estimate - z * std_error, estimate + z * std_error


def _occupancy(mdp: TabularMDP, policy: torch.Tensor) -> torch.Tensor:
    """d/Σd, d = (I − γ P_πᵀ)⁻¹ p₀ over non-terminal states: dense and differentiable."""
    eye = torch.eye(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
    p0 = torch.where(mdp.terminal, torch.zeros_like(mdp.initial), mdp.initial)
    d = torch.linalg.solve(eye - mdp.discount * policy_matrix(mdp, policy).T, p0)
    return d / d.sum()


def counterfactual(
    mdp: TabularMDP,
    reward: Callable[[torch.Tensor], torch.Tensor],
    theta: torch.Tensor,
    *,
    covariance: torch.Tensor | None = None,
    temperature: float = 1.0,
    name: str = "",
    level: float = 0.95,
) -> Counterfactual:
    """Predict behaviour under the reward ``reward(θ)`` on ``mdp``.

    Args:
        mdp: the (possibly changed) MDP, with an infinite horizon.
        reward: θ ↦ the counterfactual reward (S, A) (or (S,)), differentiable, e.g.
            ``lambda t: features @ (t * scale)`` for a parameter scaled.
        theta: (P,) the estimate θ̂ (the delta method differentiates at it).
        covariance: (P, P) the covariance of θ̂ (None: no intervals).
        temperature: τ.
        name: a label for tables.
        level: the intervals' confidence level.

    Raises:
        ValueError: a finite-horizon MDP, or a covariance of the wrong shape.
    """
    if mdp.horizon is not None:
        raise ValueError("counterfactuals need an infinite-horizon MDP (a discount or terminals)")
    p = theta.numel()
    if covariance is not None and tuple(covariance.shape) != (p, p):
        raise ValueError(f"covariance must be ({p}, {p}), got {tuple(covariance.shape)}")
    leaf = theta.detach().clone().requires_grad_(covariance is not None)
    changed = reward(leaf)
    plan = soft_value_iteration(mdp, changed, temperature=temperature)
    dense = mdp.n_states <= DELTA_MAX_STATES
    if dense:
        occupancy = _occupancy(mdp, plan.policy)
    else:
        d = state_visitation(mdp, plan.policy.detach())
        occupancy = d / d.sum()
    rates = (occupancy[:, None] * torch.where(mdp.decides, plan.policy, 0.0)).sum(0)
    value = mdp.initial @ plan.values
    rate_se: torch.Tensor | None = None
    value_se: float | None = None
    if covariance is not None and dense:
        outcomes = [*rates, value]
        grads = [
            torch.autograd.grad(g, leaf, retain_graph=i + 1 < len(outcomes))[0]
            for i, g in enumerate(outcomes)
        ]
        jac = torch.stack(grads)  # (A + 1, P)
        var = ((jac @ covariance.to(jac.dtype)) * jac).sum(-1).clamp_min(0)
        rate_se, value_se = var[:-1].sqrt().detach(), float(var[-1].sqrt())
    return Counterfactual(
        name=name,
        theta=theta.detach().clone(),
        policy=plan.policy.detach(),
        occupancy=occupancy.detach(),
        action_rates=rates.detach(),
        action_rate_std_errors=rate_se,
        value=float(value.detach()),
        value_std_error=value_se,
        level=level,
    )
