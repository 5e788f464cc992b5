"""Bellman operators shared by every planner, and the planners' result type.

Q(s, a) = r(s, a) + γ Σ_s' P(s' | s, a) V(s') for allowed actions and −inf for disallowed
ones. A terminal state makes no decision: its value is 0 and its Q row is 0 on allowed
actions, so that its (unused) policy row is uniform over them.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torch_irl.mdp import TabularMDP

__all__ = [
    "EXACT_MAX_STATES",
    "PlanningResult",
    "default_tol",
    "greedy_policy",
    "hard_values",
    "initial_values",
    "policy_matrix",
    "policy_values",
    "q_backup",
    "soft_values",
    "stopped",
    "use_exact",
]


@dataclass(frozen=True)
class PlanningResult:
    """What a planner returns.

    For a finite horizon H every field but the counters has a leading time axis of length H
    (t = 0..H-1; the value after the last decision is 0 and not stored).

    Attributes:
        values: (S,) or (H, S) state values V.
        q_values: (S, A) or (H, S, A) action values Q (−inf for disallowed actions).
        policy: (S, A) or (H, S, A) π(a|s); one-hot for the exact planners.
        log_policy: log π, −inf where π is 0.
        n_iters: sweeps performed (H for a finite horizon; improvements for policy iteration).
        converged: whether the stopping rule was met within ``max_iters``.
    """

    values: torch.Tensor
    q_values: torch.Tensor
    policy: torch.Tensor
    log_policy: torch.Tensor
    n_iters: int
    converged: bool


#: Largest S for which ``method="auto"`` solves a dense linear system instead of iterating.
EXACT_MAX_STATES = 2048


def use_exact(mdp: TabularMDP, method: str) -> bool:
    """Whether ``method`` ("auto", "exact" or "iterative") means a dense solve for this MDP."""
    if method not in ("auto", "exact", "iterative"):
        raise ValueError(f"method must be 'auto', 'exact' or 'iterative', got {method!r}")
    return method == "exact" or (method == "auto" and mdp.n_states <= EXACT_MAX_STATES)


def default_tol(dtype: torch.dtype) -> float:
    """The default stopping tolerance: 1e-10 in float64, 1e-5 in float32."""
    return 1e-10 if dtype == torch.float64 else 1e-5


def stopped(new: torch.Tensor, old: torch.Tensor, tol: float) -> bool:
    """The stopping rule max|new − old| ≤ tol · max(1, max|new|)."""
    delta = float((new - old).abs().max())
    return delta <= tol * max(1.0, float(new.abs().max()))


def q_backup(mdp: TabularMDP, reward: torch.Tensor, next_values: torch.Tensor) -> torch.Tensor:
    """Q = r + γ E[V(s')], −inf on disallowed actions, 0 on a terminal state's allowed ones.

    Args:
        mdp: the MDP.
        reward: (S, A) reward, already checked.
        next_values: (S,) values of the successor states (0 on terminal states).

    Returns:
        (S, A) action values.
    """
    q = reward + mdp.discount * mdp.expected_next(next_values)
    if mdp.has_terminal:
        q = torch.where(mdp.terminal[:, None], torch.zeros_like(q), q)
    if mdp.has_disallowed:
        q = q.masked_fill(~mdp.allowed, float("-inf"))
    return q


def soft_values(mdp: TabularMDP, q: torch.Tensor, temperature: float) -> torch.Tensor:
    """V = τ log Σ_a exp(Q/τ), 0 on terminal states.

    Args:
        mdp: the MDP (for its terminal states).
        q: (..., S, A) action values.
        temperature: τ > 0.

    Returns:
        (..., S) values.
    """
    values = temperature * torch.logsumexp(q / temperature, dim=-1)
    if mdp.has_terminal:
        values = torch.where(mdp.terminal, torch.zeros_like(values), values)
    return values


def hard_values(mdp: TabularMDP, q: torch.Tensor) -> torch.Tensor:
    """V = max_a Q (0 on terminal states)."""
    values = q.max(dim=-1).values
    return torch.where(mdp.terminal, torch.zeros_like(values), values)


def greedy_policy(
    q: torch.Tensor, *, tie_tol: float = 0.0, current: torch.Tensor | None = None
) -> torch.Tensor:
    """The deterministic greedy policy as a one-hot (..., S, A) tensor.

    Ties are broken deterministically: among the actions within ``tie_tol`` of the best
    (scaled by max(1, |best|)), the ``current`` action if it is one of them, else the lowest
    index.

    Args:
        q: (..., S, A) action values (−inf for disallowed actions).
        tie_tol: relative tolerance under which two action values count as equal.
        current: optional (..., S) int64 actions of the previous policy.

    Returns:
        (..., S, A) one-hot policy in q's dtype.
    """
    best = q.max(dim=-1, keepdim=True).values
    near = q >= best - tie_tol * best.abs().clamp(min=1.0)
    actions = near.to(torch.int8).argmax(dim=-1)  # first True
    if current is not None:
        keep = near.gather(-1, current[..., None]).squeeze(-1)
        actions = torch.where(keep, current, actions)
    return torch.nn.functional.one_hot(actions, q.shape[-1]).to(q.dtype)


def policy_values(mdp: TabularMDP, policy: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """V(s) = Σ_a π(a|s) Q(s, a) over allowed actions (0 on terminal states)."""
    values = (policy * q.masked_fill(~mdp.allowed, 0.0)).sum(-1)
    return torch.where(mdp.terminal, torch.zeros_like(values), values)


def policy_matrix(mdp: TabularMDP, policy: torch.Tensor) -> torch.Tensor:
    """The dense (S, S) matrix P_π[s, s'] = Σ_a π(a|s) P(s'|s, a) among non-terminal states.

    Rows and columns of terminal states are zero: nothing is decided there, and mass that
    reaches them leaves the system. For small S only (oracles, exact solves).
    """
    n = mdp.n_states
    weights = torch.where(mdp.decides, policy, torch.zeros_like(policy))
    src = (weights[..., None] * mdp.prob).reshape(n, -1)
    dense = torch.zeros(n, n, dtype=mdp.dtype, device=mdp.device)
    dense.scatter_add_(1, mdp.next_state.reshape(n, -1), src)
    return dense.masked_fill(mdp.terminal[None, :], 0.0)


def initial_values(mdp: TabularMDP, values: torch.Tensor | None) -> torch.Tensor:
    """A checked, detached (S,) warm start (0 on terminal states), or zeros for None."""
    if values is None:
        return torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
    if not isinstance(values, torch.Tensor) or tuple(values.shape) != (mdp.n_states,):
        shape = tuple(values.shape) if isinstance(values, torch.Tensor) else type(values)
        raise ValueError(f"values (warm start) must have shape ({mdp.n_states},), got {shape}")
    if not bool(torch.isfinite(values).all()):
        raise ValueError("values (warm start) must be finite")
    v = values.detach().to(device=mdp.device, dtype=mdp.dtype)
    return torch.where(mdp.terminal, torch.zeros_like(v), v)
