"""EPIC: the distance between two rewards up to potential shaping and positive scale.

Gleave, Dennis, Legg, Russell & Leike (2021), "Quantifying Differences in Reward Functions"
(ICLR). Definition 4.1, the canonically shaped reward over state and action distributions
D_S and D_A, with S, S′ ~ D_S and A ~ D_A independent,

    C(R)(s, a, s′) = R(s, a, s′) + E[γ R(s′, A, S′) − R(s, A, S′) − γ R(S, A, S′)],

is invariant to potential shaping γΦ(s′) − Φ(s) and to constants; EPIC (their
Section 4) is the Pearson distance D_ρ = √((1 − ρ)/2) between C(R_A) and C(R_B)
over a coverage distribution D of transitions (S, A, S′). It is a pseudometric:
0 for R_B = λR_A + shaping + c with λ > 0, 1 for R_B = −R_A.

Here everything is exact on the tabular MDP (sums, no sampling). The choices made for the
MDP's structure, documented in ``docs/concepts/reward_evaluation.md``:

- the coverage D is a weight w(s, a) on the MDP's decisions (non-terminal s, allowed a)
  times the dynamics, D(s, a, s′) = w(s, a) P(s′ | s, a): the Pearson distance is taken over
  transitions that can happen;
- D_S is the coverage's state marginal q(s) = Σ_a w(s, a), and the canonicalisation's
  actions are drawn from the coverage's conditional w(a | x) = w(x, a)/q(x) in the state x
  where the reward is read (uniform over x's allowed actions where q(x) = 0), so that a
  disallowed action is never read. A state-dependent D_A keeps the paper's
  cancellation (the shaping term does not depend on the action); with uniform coverage and
  every action allowed it is the paper's uniform D_A. The canonicalisation's S′ is drawn
  from D_S independently of (x, A), as the paper requires: drawn from the dynamics instead,
  the shaping terms would not cancel;
- a decision at a terminal state pays nothing (the MDP's convention), so every reward is
  read as 0 there: values that no planner reads do not count.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

import torch

from torch_irl.mdp import TabularMDP

__all__ = ["Coverage", "RewardFunction", "epic_distance"]

#: A reward of transitions: ``reward(s, a, s_next)`` on index tensors of one shape returns
#: the rewards, of that shape or with leading batch dimensions.
RewardFunction = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
#: ``"uniform"`` or a (S,) / (S, A) weight on states / state-action pairs.
Coverage = Literal["uniform"] | torch.Tensor

#: A canonical reward whose spread is below this fraction of the reward's scale is taken as
#: constant (equivalent to the zero reward): rounding would otherwise set its direction.
_ZERO_SPREAD = 1e-10
#: Entries of (x, a, s′) evaluated per call of a reward function.
_CHUNK = 1 << 20


def _decision_weights(mdp: TabularMDP, coverage: Coverage) -> torch.Tensor:
    """w(s, a) ≥ 0 on decisions, summing to 1, as (S, A) float64."""
    decides = mdp.decides
    if isinstance(coverage, str):
        if coverage != "uniform":
            raise ValueError(
                f"coverage must be 'uniform' or a (S,) or (S, A) tensor, got {coverage!r}"
            )
        w = decides.to(torch.float64)
        w = w / w.sum(-1, keepdim=True).clamp_min(1)
    elif isinstance(coverage, torch.Tensor):
        S, A = mdp.n_states, mdp.n_actions
        c = coverage.detach().to(device=mdp.device, dtype=torch.float64)
        if c.shape == (S,):
            w = c[:, None] * decides / decides.sum(-1, keepdim=True).clamp_min(1)
        elif c.shape == (S, A):
            w = c
        else:
            raise ValueError(
                f"coverage must have shape (S,) = ({S},) or (S, A) = ({S}, {A}), "
                f"got {tuple(coverage.shape)}"
            )
        if not bool(torch.isfinite(c).all()) or bool((c < 0).any()):
            raise ValueError("coverage must be finite and non-negative")
        w = torch.where(decides, w, torch.zeros_like(w))
    else:
        raise TypeError(
            f"coverage must be 'uniform' or a torch.Tensor, got {type(coverage).__name__}"
        )
    total = w.sum()
    if not float(total) > 0:
        raise ValueError(
            "coverage puts no weight on a decision (a non-terminal state and an allowed action)"
        )
    return w / total


def _action_weights(mdp: TabularMDP, w: torch.Tensor) -> torch.Tensor:
    """D_A(a | x): the coverage's conditional where q(x) > 0, else uniform over allowed."""
    q = w.sum(-1, keepdim=True)
    allowed = mdp.allowed.to(torch.float64)
    uniform = allowed / allowed.sum(-1, keepdim=True).clamp_min(1)
    return torch.where(q > 0, w / q.clamp_min(torch.finfo(torch.float64).tiny), uniform)


def _table_and_look_ahead(
    mdp: TabularMDP,
    reward: torch.Tensor | RewardFunction,
    q: torch.Tensor,
    pi: torch.Tensor,
    name: str,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The reward on the successor table, (..., S, A, K), and m(x) = E R(x, A, S′) with
    A ~ D_A(· | x), S′ ~ D_S, (..., S); both 0 at terminal states."""
    S, A, K = mdp.next_state.shape
    nxt = mdp.next_state
    on_table = mdp.prob > 0
    if callable(reward) and not isinstance(reward, torch.Tensor):
        s = torch.arange(S, device=mdp.device)[:, None, None].expand(S, A, K)
        a = torch.arange(A, device=mdp.device)[None, :, None].expand(S, A, K)
        table = _call(reward, s, a, nxt, name)
        rows = max(1, _CHUNK // (A * S))
        parts = []
        for start in range(0, S, rows):
            x = torch.arange(start, min(S, start + rows), device=mdp.device)
            xs, acts, ys = torch.meshgrid(
                x,
                torch.arange(A, device=mdp.device),
                torch.arange(S, device=mdp.device),
                indexing="ij",
            )
            r = _call(reward, xs, acts, ys, name)
            weight = pi[x][:, :, None] * q[None, None, :]
            parts.append(torch.where(weight > 0, r * weight, torch.zeros_like(r)).sum((-1, -2)))
        look = torch.cat(parts, -1)
    else:
        if not isinstance(reward, torch.Tensor):
            raise TypeError(
                f"{name} must be a torch.Tensor or a callable (s, a, s_next), "
                f"got {type(reward).__name__}"
            )
        r = reward.detach().to(device=mdp.device, dtype=torch.float64)
        shape = tuple(r.shape)
        if shape[-3:] == (S, A, K):
            table = r
            weight = pi[:, :, None] * q[nxt] * on_table
            look = torch.where(weight > 0, r * weight, torch.zeros_like(r)).sum((-1, -2))
        elif shape[-2:] == (S, A):
            table = r[..., None].expand(*shape, K)
            look = torch.where(pi > 0, r * pi, torch.zeros_like(r)).sum(-1)
        elif shape[-1:] == (S,):
            table = r[..., None, None].expand(*shape, A, K)
            look = r
        else:
            raise ValueError(
                f"{name} must have shape (..., S), (..., S, A) or (..., S, A, K) = "
                f"(..., {S}), (..., {S}, {A}) or (..., {S}, {A}, {K}) (K: the MDP's "
                f"successor table), got {shape}"
            )
    live = ~mdp.terminal
    table = torch.where(live[:, None, None], table, torch.zeros_like(table))
    look = torch.where(live, look, torch.zeros_like(look))
    possible = on_table & mdp.decides[:, :, None]
    if not bool(torch.isfinite(torch.where(possible, table, 0.0)).all()):
        raise ValueError(f"{name} is not finite on a transition the MDP can make")
    return table, look


def _call(
    reward: RewardFunction, s: torch.Tensor, a: torch.Tensor, s_next: torch.Tensor, name: str
) -> torch.Tensor:
    out = reward(s, a, s_next)
    if not isinstance(out, torch.Tensor) or tuple(out.shape[out.ndim - s.ndim :]) != tuple(s.shape):
        got = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
        raise ValueError(
            f"{name}(s, a, s_next) on index tensors of shape {tuple(s.shape)} must return a "
            f"tensor of that shape (after any batch dimensions), got {got}"
        )
    return out.detach().to(torch.float64)


def _direction(
    mdp: TabularMDP, table: torch.Tensor, look: torch.Tensor, q: torch.Tensor, W: torch.Tensor
) -> torch.Tensor:
    """The canonical reward on the table, centred and scaled to unit norm under W
    (0 for a reward equivalent to a constant).

    The canonical reward does not change when the table and the look-ahead shift by one
    constant, so both are first taken relative to the table's mean under W: the test for a
    constant then compares the spread with the reward's own variation, not with an offset
    (r + 1e10 was taken as a constant), over the values the coverage reads (the transitions
    it weighs, and the states they leave and enter; a value at a state it never reads set
    the scale too)."""
    g = mdp.discount
    offset = (W * torch.where(W > 0, table, torch.zeros_like(table))).sum((-1, -2, -3)) / W.sum()
    table = table - offset[..., None, None, None]
    look = look - offset[..., None]
    read = q > 0
    read[mdp.next_state[W > 0]] = True
    mean_look = (look * q).sum(-1)
    canon = table + g * look[..., mdp.next_state] - look[..., :, None, None]
    canon = canon - g * mean_look[..., None, None, None]
    canon = torch.where(W > 0, canon, torch.zeros_like(canon))
    centred = canon - (W * canon).sum((-1, -2, -3))[..., None, None, None]
    spread = (W * centred**2).sum((-1, -2, -3)).sqrt()
    live = torch.where(W > 0, table, torch.zeros_like(table)).abs().amax((-1, -2, -3))
    scale = torch.maximum(live, torch.where(read, look, torch.zeros_like(look)).abs().amax(-1))
    constant = spread <= _ZERO_SPREAD * scale
    unit = centred / torch.where(constant, 1.0, spread)[..., None, None, None]
    return torch.where(constant[..., None, None, None], torch.zeros_like(unit), unit)


@torch.no_grad()
def epic_distance(
    mdp: TabularMDP,
    reward_a: torch.Tensor | RewardFunction,
    reward_b: torch.Tensor | RewardFunction,
    *,
    coverage: Coverage = "uniform",
) -> torch.Tensor:
    """The EPIC distance between two rewards on ``mdp`` (Gleave et al. 2021), exact.

    D = √((1 − ρ)/2), ρ the Pearson correlation of the canonically shaped rewards over the
    coverage distribution of transitions (module docstring; ``docs/concepts/
    reward_evaluation.md``). It lies in [0, 1], is 0 for rewards equal up to positive scale,
    potential shaping and a constant, 1 for R against −R, and is symmetric and satisfies
    the triangle inequality. Computed as ½‖u_A − u_B‖ over the coverage, u the canonical
    reward centred and scaled to unit norm (the same number, without the cancellation of
    1 − ρ near ρ = 1); a reward equivalent to a constant has u = 0, so it is at ½ from every
    other reward and at 0 from another such reward.

    Args:
        mdp: the MDP; its discount γ enters the canonicalisation.
        reward_a, reward_b: rewards of shape (..., S) (of the state left), (..., S, A), or
            (..., S, A, K) (of each transition in ``mdp.next_state``'s successor table: a
            sparse reward, 0 on the transitions the table does not hold), or a callable
            ``reward(s, a, s_next)`` of index tensors of one shape returning rewards of that
            shape, optionally with leading batch dimensions (it is called on every (x, a, s′):
            S·A·S entries, in chunks; entries of zero weight, such as disallowed actions,
            are discarded, whatever their value). Leading dimensions are batch
            dimensions and broadcast; the longest matching trailing form is used (a (S, A)
            tensor is state-action even when S = A).
        coverage: ``"uniform"``: states uniform over the non-terminal states, actions uniform
            over each state's allowed actions; or a (S,) weight on states (e.g. the expert's
            state visitation; actions uniform over the allowed ones) or a (S, A) weight on
            state-action pairs (the expert's occupancy), normalised over decisions (weight
            on terminal states and disallowed actions is dropped). Next states follow the
            dynamics.

    Returns:
        float64 tensor of the broadcast batch shape (0-dimensional for two single rewards).

    Raises:
        TypeError: a reward is neither a tensor nor a callable, or ``coverage`` is neither.
        ValueError: a reward's shape fits no form, it is not finite on a possible
            transition, or ``coverage`` has the wrong shape, a negative entry or no weight
            on any decision.
    """
    w = _decision_weights(mdp, coverage)
    q = w.sum(-1)
    pi = _action_weights(mdp, w)
    W = w[:, :, None] * mdp.prob.to(torch.float64)
    units = []
    for name, reward in (("reward_a", reward_a), ("reward_b", reward_b)):
        table, look = _table_and_look_ahead(mdp, reward, q, pi, name)
        units.append(_direction(mdp, table, look, q, W))
    u_a, u_b = units
    gap = (W * (u_a - u_b) ** 2).sum((-1, -2, -3))
    return (0.5 * gap.sqrt()).clamp(0.0, 1.0)
