"""State(-action) visitation: the forward pass of Algorithm 1, Ziebart et al. (2008).

D_0(s) = p₀(s), D_{t+1}(s) = γ Σ_{s',a} D_t(s') π(a|s') P(s|s', a), and the visitation is
D = Σ_t D_t (a discounted occupancy measure when γ < 1). Visitation counts decisions, so
terminal states have visitation 0: mass that reaches them leaves. With a finite horizon H the
sum runs over t = 0..H-1; otherwise it is the solution of d = p₀ + γ P_πᵀ d.

The same recursion, with sources injected on the way, is the backward pass of soft value
iteration (``torch_irl.planning.soft``); the two share :func:`discounted_occupancy` and
:func:`finite_occupancy`.
"""

from __future__ import annotations

from typing import Literal

import torch

from torch_irl import ops
from torch_irl.mdp import TabularMDP
from torch_irl.planning.anderson import fixed_point
from torch_irl.planning.bellman import Stopping, default_tol, policy_matrix, use_exact

__all__ = ["discounted_occupancy", "finite_occupancy", "occupancy_source", "state_visitation"]


def _live(mdp: TabularMDP, x: torch.Tensor) -> torch.Tensor:
    return torch.where(mdp.terminal, torch.zeros_like(x), x)


def occupancy_source(
    mdp: TabularMDP, state_source: torch.Tensor, action_source: torch.Tensor | None = None
) -> torch.Tensor:
    """b = state_source + γ Pᵀ action_source, 0 on terminal states: the source of the
    occupancy (and adjoint) equation u = b + γ P_πᵀ u, whatever solves it."""
    b = state_source
    if action_source is not None:
        b = b + mdp.discount * ops.push(mdp, action_source)
    return _live(mdp, b)


def discounted_occupancy(
    mdp: TabularMDP,
    policy: torch.Tensor,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None = None,
    *,
    tol: float,
    max_iters: int,
    initial: torch.Tensor | None = None,
    accelerate: bool = True,
) -> tuple[torch.Tensor, int, bool]:
    """Solve u = b + γ P_πᵀ u iteratively, with b = state_source + γ Pᵀ action_source.

    Mass on terminal states is dropped at every step. ``action_source`` is mass placed on
    state-action pairs (it moves on through the dynamics but is not re-weighted by π).

    Args:
        mdp: the MDP.
        policy: (S, A) policy, zero on disallowed actions.
        state_source: (S,) mass injected at the states.
        action_source: optional (S, A) mass injected at the state-action pairs.
        tol: the relative accuracy (:class:`~torch_irl.planning.bellman.Stopping`, L1 norm).
        max_iters: most sweeps.
        initial: optional (S,) first iterate (a warm start, e.g. the last solve's u);
            default b.
        accelerate: Anderson acceleration when γ < 1
            (:func:`~torch_irl.planning.anderson.fixed_point`).

    Returns:
        (u (S,), sweeps, converged); the state-action occupancy is π·u (+ action_source).
    """
    b = occupancy_source(mdp, state_source, action_source)
    u = b if initial is None else _live(mdp, initial.to(b.dtype))
    operator = ops.occupancy_operator(mdp, policy)
    rule = Stopping(mdp, tol, norm="l1", what="the occupancy solve")

    def step(x: torch.Tensor, out: torch.Tensor) -> tuple[torch.Tensor, float, float]:
        return operator(b, x, out)

    u, n = fixed_point(step, u, rule, max_iters, accelerate=accelerate)
    return u, n, rule.converged


def finite_occupancy(
    mdp: TabularMDP,
    policy: torch.Tensor,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The forward recursion over t = 0..H-1 with sources injected at each step.

    u_t = b_t + γ P_{π,t-1}ᵀ(π_{t-1} u_{t-1} + c_{t-1}) with state sources b_t and
    state-action sources c_t; mass on terminal states is dropped.

    Args:
        mdp: the MDP (with a horizon H).
        policy: (H, S, A) or (S, A) policy, zero on disallowed actions; the rows of
            terminal states are not used (they may hold anything).
        state_source: (H, S) mass injected at the states at each step.
        action_source: optional (H, S, A) mass injected at the state-action pairs.

    Returns:
        (Σ_t u_t (S,), Σ_t (π_t u_t + c_t) (S, A)).
    """
    assert mdp.horizon is not None  # callers check
    return ops.finite_occupancy(mdp, policy, state_source, action_source)


@torch.no_grad()
def state_visitation(
    mdp: TabularMDP,
    policy: torch.Tensor,
    *,
    initial: torch.Tensor | None = None,
    state_action: bool = False,
    method: Literal["auto", "exact", "iterative"] = "auto",
    tol: float | None = None,
    max_iters: int = 100_000,
) -> torch.Tensor:
    """Expected (discounted) visitation of a policy: Σ_t γ^t P(s_t = s) over decisions.

    Totals: H (finite horizon, γ = 1) or Σ_t γ^t; 1/(1 − γ) for an infinite horizon without
    terminal states; less when mass reaches a terminal state.

    Args:
        mdp: the MDP.
        policy: (S, A) policy, or (H, S, A) for a finite horizon.
        initial: (S,) start distribution (default ``mdp.initial``).
        state_action: return D(s, a) = Σ_t γ^t P(s_t = s, a_t = a) instead of D(s).
        method: infinite horizon only: ``"exact"`` solves (I − γ P_πᵀ) d = p₀ densely,
            ``"iterative"`` runs the forward pass to convergence; ``"auto"`` is exact when
            S ≤ 2048. A finite horizon always runs the H-step forward pass.
        tol: stopping tolerance of the iterative method (default by dtype).
        max_iters: most sweeps of the iterative method.

    Returns:
        (S,) or (S, A) visitation.

    Raises:
        ValueError: invalid inputs, or a shortest-path policy whose visitation does not
            converge (it does not reach a terminal state with probability 1).
    """
    policy = ops.check_policy(mdp, policy)
    exact = use_exact(mdp, method)  # validates method
    p0 = mdp.initial if initial is None else mdp.check_distribution(initial)

    if mdp.horizon is not None:
        sources = torch.zeros(mdp.horizon, mdp.n_states, dtype=mdp.dtype, device=mdp.device)
        sources[0] = p0
        states, pairs = finite_occupancy(mdp, policy, sources)
        return pairs if state_action else states
    if policy.ndim == 3:
        raise ValueError("a time-indexed policy needs a finite horizon")
    policy = torch.where(mdp.decides, policy, torch.zeros_like(policy))

    if exact:
        eye = torch.eye(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
        system = eye - mdp.discount * policy_matrix(mdp, policy).T
        try:
            d = torch.linalg.solve(system, _live(mdp, p0))
        except torch.linalg.LinAlgError as err:
            raise ValueError(
                "the visitation is unbounded: the policy does not reach a terminal state "
                "with probability 1"
            ) from err
    else:
        tol = default_tol(mdp.dtype) if tol is None else tol
        d, n, converged = discounted_occupancy(mdp, policy, p0, tol=tol, max_iters=max_iters)
        if not converged and n == max_iters:  # (short of it: stalled at rounding, warned)
            hint = (
                "; with discount 1 the policy may not reach a terminal state with probability 1"
                if mdp.discount == 1
                else ""
            )
            raise ValueError(f"the visitation did not converge in {n} sweeps (tol {tol}){hint}")
    return d[:, None] * policy if state_action else d
