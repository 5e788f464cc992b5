"""The backward pass of Ziebart et al. 2008, Algorithm 1 (non-causal maximum entropy), in log
space.

The 2008 model puts a maximum-entropy distribution on whole paths, P(ζ) ∝ exp(r(ζ)/τ) ·
Π_t P(s_{t+1}|s_t, a_t). Its partition functions over the paths that start in s at time t,
Z_t(s), follow the recursion of the paper's backward pass,

    Z_{a,t}(s, a) = exp(r(s, a)/τ) Σ_s' P(s'|s, a) Z_{t+1}(s'),   Z_t(s) = Σ_a Z_{a,t}(s, a),

and its local action probabilities are π_t(a|s) = Z_{a,t}(s, a)/Z_t(s). Written for the values
V_t = τ log Z_t and Q_t = τ log Z_{a,t} this is

    Q_t(s, a) = r(s, a) + τ log Σ_s' P(s'|s, a) exp(V_{t+1}(s')/τ),   V_t(s) = τ logsumexp_a Q_t/τ,

the causal soft backup (``soft_value_iteration``) with the expectation E[V'] replaced by the
"optimistic" τ log E[exp(V'/τ)]: by Jensen's inequality never smaller, equal exactly when
every transition is deterministic. In a stochastic MDP the path distribution lets the agent
prefer an action for the lucky outcomes it might have (docs/algorithms/maxent_2008.md).

Boundary conditions are the MDP's: a path ends in a terminal state (Z = 1, V = 0, Ziebart's
goal states) or after H decisions (Z_H = 1). Everything stays in log space, so that rewards
summed over long horizons never overflow (Z itself exceeds float64 beyond ~709τ).
"""

from __future__ import annotations

import torch

from torch_irl.mdp import TabularMDP
from torch_irl.ops import log_sum_exp, soft_values
from torch_irl.planning.bellman import PlanningResult

__all__ = ["check_path_mdp", "path_maxent"]


def check_path_mdp(mdp: TabularMDP) -> None:
    """Raise ValueError unless the MDP has a finite horizon and γ = 1 (what the 2008 model
    is defined on)."""
    if mdp.horizon is None:
        raise ValueError(
            "Ziebart 2008's Algorithm 1 needs a finite horizon (the N iterations of its "
            "backward pass); give the MDP a horizon (learner.horizon in a config)"
        )
    if mdp.discount != 1.0:
        raise ValueError(
            "Ziebart 2008's path distribution weighs a path by its undiscounted reward; the "
            f"MDP has discount {mdp.discount} (set it to 1, learner.discount: 1 in a config)"
        )


@torch.no_grad()
def path_maxent(
    mdp: TabularMDP, reward: torch.Tensor, *, temperature: float = 1.0
) -> PlanningResult:
    """Log partition functions and local action probabilities of Ziebart et al. 2008.

    Args:
        mdp: an MDP with a finite horizon H and no discount (γ = 1: the 2008 path
            distribution weighs a path by its undiscounted reward).
        reward: (S,) or (S, A) reward.
        temperature: τ > 0 (the paper's model is τ = 1).

    Returns:
        A :class:`PlanningResult` with time-indexed (H, ...) tensors: ``values`` τ log Z_t(s),
        ``q_values`` τ log Z_{a,t}(s, a) (−inf for disallowed actions), ``policy`` the local
        action probabilities π_t(a|s) and ``log_policy`` their logarithms. The forward pass
        (the expected state frequencies D) is ``state_visitation(mdp, result.policy)``.

    Raises:
        ValueError: an MDP without a horizon or with γ ≠ 1, a bad temperature or reward.
    """
    check_path_mdp(mdp)
    assert mdp.horizon is not None
    horizon = mdp.horizon
    if isinstance(temperature, bool) or not isinstance(temperature, int | float):
        raise TypeError(f"temperature must be a float, got {type(temperature).__name__}")
    if not (temperature > 0 and temperature != float("inf")):
        raise ValueError(f"temperature must be positive and finite, got {temperature}")
    r = mdp.check_reward(reward).detach()
    tau = float(temperature)
    # log P with −inf on zero-probability padding, so that it adds nothing to a logsumexp.
    log_prob = torch.where(mdp.prob > 0, mdp.prob.log(), torch.full_like(mdp.prob, -torch.inf))
    v = torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
    vs, qs = [], []
    for _ in range(horizon):
        # τ log Σ_k P_k exp(V(s'_k)/τ); a row without successors (disallowed, terminal) is −inf
        # and is overwritten below.
        optimistic = tau * log_sum_exp(log_prob + v[mdp.next_state] / tau)
        q = r + optimistic
        if mdp.has_terminal:
            q = torch.where(mdp.terminal[:, None], torch.zeros_like(q), q)
        q = q.masked_fill(~mdp.allowed, float("-inf"))
        v = soft_values(mdp, q, tau)
        vs.append(v)
        qs.append(q)
    values, q_values = torch.stack(vs[::-1]), torch.stack(qs[::-1])
    log_policy = torch.log_softmax(q_values / tau, dim=-1)
    return PlanningResult.from_log_policy(
        values, q_values, log_policy, n_iters=horizon, converged=True
    )
