"""Forward-mode derivatives of the soft-optimal policy with respect to reward parameters.

For a reward r_θ and its soft fixed point, a direction δr = ∂r/∂θ_k moves

    δV = Σ_a π δQ,   δQ = δr + γ E[δV(s')],   so   (I − γ P_π) δV = Σ_a π δr,
    δ log π = (δQ − δV)/τ

(the implicit function theorem at the fixed point, whose Jacobian in V is γ P_π). A finite
horizon runs the same recursion backwards from δV_H = 0 with π_t. All P directions share one
factorisation of I − γ P_π (``torch_irl.planning.newton.PolicySystem``), so the (S, A, P)
Jacobian of log π costs one LU and P solves, where reverse mode needs one backward pass per
observed (s, a): the scores of maximum likelihood (``torch_irl.trainers.mle``) and the
delta method's gradients use it.
"""

from __future__ import annotations

import torch

from torch_irl.mdp import TabularMDP
from torch_irl.planning.newton import PolicySystem, policy64, use_dense

__all__ = ["log_policy_jacobian"]


def _expected_next(mdp: TabularMDP, values: torch.Tensor) -> torch.Tensor:
    """E[v(s') | s, a] for (S, P) values: (S, A, P)."""
    return (mdp.prob[..., None] * values[mdp.next_state]).sum(-2)


def log_policy_jacobian(
    mdp: TabularMDP,
    log_policy: torch.Tensor,
    reward_jacobian: torch.Tensor,
    *,
    temperature: float = 1.0,
) -> torch.Tensor:
    """∂ log π(a|s)/∂θ_k of the soft-optimal policy, for every (s, a) and k.

    Args:
        mdp: the MDP (discounted, a shortest path, or with a horizon).
        log_policy: (S, A) or time-indexed (H, S, A) soft-optimal log-policy at θ (its fixed
            point; ``soft_value_iteration(...).log_policy``).
        reward_jacobian: (S, A, P) ∂r(s, a)/∂θ_k (an (S,) reward's (S, P) is broadcast over
            actions).
        temperature: τ.

    Returns:
        (S, A, P), or (H, S, A, P) for a finite horizon; 0 on disallowed actions and
        terminal states.

    Raises:
        ValueError: shapes that do not match the MDP, or a shortest-path policy that does not
            terminate (I − P_π singular).
    """
    n, n_actions = mdp.n_states, mdp.n_actions
    jac = reward_jacobian.detach().to(device=mdp.device, dtype=mdp.dtype)
    if jac.ndim == 2:
        jac = jac[:, None, :].expand(n, n_actions, jac.shape[-1])
    if jac.ndim != 3 or tuple(jac.shape[:2]) != (n, n_actions):
        raise ValueError(
            f"reward_jacobian must be (S, A, P) = ({n}, {n_actions}, P), got "
            f"{tuple(reward_jacobian.shape)}"
        )
    decides = mdp.decides[..., None]
    jac = torch.where(decides, jac, torch.zeros_like(jac))
    lp = log_policy.detach()
    if mdp.horizon is not None:
        if lp.ndim != 3:
            raise ValueError("a finite horizon needs the time-indexed (H, S, A) log-policy")
        out = torch.zeros(*lp.shape, jac.shape[-1], dtype=mdp.dtype, device=mdp.device)
        dv = torch.zeros(n, jac.shape[-1], dtype=mdp.dtype, device=mdp.device)
        for t in reversed(range(lp.shape[0])):
            pi = torch.where(mdp.decides, lp[t].exp(), torch.zeros_like(lp[t]))
            dq = jac + mdp.discount * _expected_next(mdp, dv)
            dq = torch.where(decides, dq, torch.zeros_like(dq))
            dv = (pi[..., None] * dq).sum(1)
            out[t] = torch.where(decides, (dq - dv[:, None, :]) / temperature, 0.0)
        return out
    if tuple(lp.shape) != (n, n_actions):
        raise ValueError(f"log_policy must be (S, A) = ({n}, {n_actions}), got {tuple(lp.shape)}")
    pi64 = policy64(mdp, lp)
    system = PolicySystem(mdp, pi64, dense=use_dense(mdp))
    pi = torch.from_numpy(pi64).to(device=mdp.device, dtype=mdp.dtype)
    source = (pi[..., None] * jac).sum(1)  # (S, P)
    dv64 = system.solve(source.cpu().double().numpy().copy())
    dv = torch.from_numpy(dv64).to(device=mdp.device, dtype=mdp.dtype).reshape(n, -1)
    dq = jac + mdp.discount * _expected_next(mdp, dv)
    return torch.where(decides, (dq - dv[:, None, :]) / temperature, torch.zeros_like(dq))
