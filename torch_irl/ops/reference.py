"""The reference backend: every array operation of the planners as plain torch ops.

These are the definitions: differentiable by autograd, on any device and dtype, and what
the compiled kernels (``torch_irl.ops.compiled``, same signatures) are tested against. The
conventions of a backup are those of Ziebart (2010, maximum causal entropy) and of the
backward pass of Algorithm 1 in Ziebart et al. (2008), in log space:

    Q(s, a) = r(s, a) + γ Σ_s' P(s'|s, a) V(s'),   V(s) = τ log Σ_a exp(Q(s, a)/τ),
    log π(a|s) = (Q(s, a) − V(s))/τ,

with Q = −inf on disallowed actions, and on a terminal state V = 0 and Q = 0 on the allowed
actions (so that its unused policy row is uniform over them). The transposed maps (``push``,
the occupancy steps) are the forward pass of Algorithm 1 with sources injected on the way.

Shapes: S states, A actions, K successors, H horizon; an MDP is a
:class:`~torch_irl.mdp.TabularMDP`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

if TYPE_CHECKING:
    from torch_irl.mdp import TabularMDP

__all__ = [
    "OccupancyOperator",
    "anderson_coefficients",
    "anderson_differences",
    "anderson_step",
    "backward_induction",
    "expected_next",
    "finite_occupancy",
    "log_softmax",
    "log_softmax_backward",
    "log_sum_exp",
    "push",
    "q_backup",
    "q_values",
    "soft_backup",
    "soft_sweep",
    "soft_values",
]


def expected_next(mdp: TabularMDP, values: torch.Tensor) -> torch.Tensor:
    """E[v(s') | s, a] = Σ_k P(k | s, a) v(next_state[s, a, k]), a gather.

    Args:
        mdp: the MDP.
        values: (S,) values of the successor states.

    Returns:
        (S, A) expected successor values.
    """
    return (mdp.prob * values[mdp.next_state]).sum(-1)


def push(mdp: TabularMDP, mass: torch.Tensor) -> torch.Tensor:
    """The transpose of :func:`expected_next`: out(s') = Σ_{s,a} m(s, a) P(s' | s, a), a
    scatter-add.

    Args:
        mdp: the MDP.
        mass: (S, A) weights on state-action pairs (e.g. visitation times policy).

    Returns:
        (S,) the weight arriving at each successor state.
    """
    out = torch.zeros(mdp.n_states, dtype=mass.dtype, device=mass.device)
    return out.index_add_(0, mdp.next_state.reshape(-1), (mass[..., None] * mdp.prob).reshape(-1))


def q_values(mdp: TabularMDP, reward: torch.Tensor, expected: torch.Tensor) -> torch.Tensor:
    """Q = r + γ E[V(s')] from the expected successor values, −inf on disallowed actions,
    0 on a terminal state's allowed ones.

    Args:
        mdp: the MDP.
        reward: (S, A) reward, already checked.
        expected: (S, A) E[V(s') | s, a] (:func:`expected_next` of the values).

    Returns:
        (S, A) action values.
    """
    q = reward + mdp.discount * expected
    if mdp.has_terminal:
        q = torch.where(mdp.terminal[:, None], torch.zeros_like(q), q)
    if mdp.has_disallowed:
        q = q.masked_fill(~mdp.allowed, float("-inf"))
    return q


def q_backup(mdp: TabularMDP, reward: torch.Tensor, next_values: torch.Tensor) -> torch.Tensor:
    """Q = r + γ E[V(s')] (:func:`q_values` of :func:`expected_next`).

    Args:
        mdp: the MDP.
        reward: (S, A) reward, already checked.
        next_values: (S,) values of the successor states (0 on terminal states).

    Returns:
        (S, A) action values.
    """
    return q_values(mdp, reward, expected_next(mdp, next_values))


def log_sum_exp(x: torch.Tensor) -> torch.Tensor:
    """log Σ exp(x) over the last axis, as ``torch.logsumexp(x, dim=-1)`` (shifted by the
    detached row maximum, a finite one; −inf for a row of −inf, +inf for a row with +inf),
    differentiable. (On a busy machine torch 2.13's ``logsumexp`` and ``max``/``min`` over
    a dimension took milliseconds a call even for a few elements, as a parallel region
    waiting for its other thread would: 8 ms for a (560, 5) tensor, where ``amax`` took
    7 µs in the same process.)"""
    top = x.detach().amax(dim=-1, keepdim=True)
    top = torch.where(torch.isfinite(top), top, torch.zeros_like(top))
    return top.squeeze(-1) + torch.log(torch.exp(x - top).sum(dim=-1))


def soft_values(mdp: TabularMDP, q: torch.Tensor, temperature: float) -> torch.Tensor:
    """V = τ log Σ_a exp(Q/τ), 0 on terminal states.

    Args:
        mdp: the MDP (for its terminal states).
        q: (..., S, A) action values.
        temperature: τ > 0.

    Returns:
        (..., S) values.
    """
    values = temperature * log_sum_exp(q / temperature)
    if mdp.has_terminal:
        values = torch.where(mdp.terminal, torch.zeros_like(values), values)
    return values


def log_softmax(x: torch.Tensor, temperature: float) -> torch.Tensor:
    """log softmax(x/τ) over the last axis (log π from Q), differentiable.

    Args:
        x: (..., A) scores, −inf where an action is disallowed.
        temperature: τ > 0.

    Returns:
        (..., A) log-probabilities.
    """
    return torch.log_softmax(x / temperature, dim=-1)


def log_softmax_backward(
    log_p: torch.Tensor, grad: torch.Tensor, temperature: float
) -> torch.Tensor:
    """The vector-Jacobian product of y = log softmax(x/τ) at y: (g − softmax·Σg)/τ.

    Args:
        log_p: (..., A) y.
        grad: (..., A) the cotangent g of y (0 where y is −inf).
        temperature: τ > 0.

    Returns:
        (..., A) the cotangent of x.
    """
    return (grad - log_p.exp() * grad.sum(-1, keepdim=True)) / temperature


def soft_sweep(
    mdp: TabularMDP,
    reward: torch.Tensor,
    values: torch.Tensor,
    temperature: float,
    out: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float, float]:
    """One soft Bellman backup and the max norms of the stopping rule.

    Args:
        mdp: the MDP.
        reward: (S, A) reward.
        values: (S,) current values (0 on terminal states).
        temperature: τ > 0.
        out: optional (S,) buffer for V' (not ``values``); the compiled twin writes there
            (reusing a buffer spares a fresh allocation on every sweep), this one ignores it.

    Returns:
        (V', max|V' − V|, max|V'|), V' = τ log Σ_a exp((r + γ E[V(s')])/τ), 0 on terminal
        states; V' is differentiable here.
    """
    new = soft_values(mdp, q_backup(mdp, reward, values), temperature)
    d = new.detach()
    return new, float((d - values.detach()).abs().max()), float(d.abs().max())


def soft_backup(
    mdp: TabularMDP, reward: torch.Tensor, values: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One soft backup from ``values`` with the action values and the policy: the outputs
    of a discounted solve.

    Args:
        mdp: the MDP.
        reward: (S, A) reward.
        values: (S,) values (0 on terminal states).
        temperature: τ > 0.

    Returns:
        (V (S,), Q (S, A), log π (S, A)).
    """
    q = q_backup(mdp, reward, values)
    return soft_values(mdp, q, temperature), q, log_softmax(q, temperature)


def backward_induction(
    mdp: TabularMDP, reward: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A finite horizon's H soft backups: V_H = 0, Q_t = r + γ P V_{t+1}, V_t = τ log Σ_a
    exp(Q_t/τ), log π_t = (Q_t − V_t)/τ, and π_t.

    Args:
        mdp: the MDP, with a horizon H.
        reward: (S, A) reward.
        temperature: τ > 0.

    Returns:
        (V_t (H, S), Q_t (H, S, A), log π_t (H, S, A), π_t (H, S, A)) for t = 0..H−1.
    """
    assert mdp.horizon is not None  # callers check
    v = torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
    vs, qs = [], []
    for _ in range(mdp.horizon):
        q = q_backup(mdp, reward, v)
        v = soft_values(mdp, q, temperature)
        vs.append(v)
        qs.append(q)
    q_all = torch.stack(qs[::-1])
    log_pi = log_softmax(q_all, temperature)
    return torch.stack(vs[::-1]), q_all, log_pi, log_pi.exp()


def _live(mdp: TabularMDP, x: torch.Tensor) -> torch.Tensor:
    return torch.where(mdp.terminal, torch.zeros_like(x), x) if mdp.has_terminal else x


def finite_occupancy(
    mdp: TabularMDP,
    policy: torch.Tensor,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The forward recursion over t = 0..H−1 with sources injected at each step:
    u_t = b_t + γ P_{π,t−1}ᵀ(π_{t−1} u_{t−1} + c_{t−1}), mass on terminal states dropped.

    Args:
        mdp: the MDP, with a horizon H.
        policy: (H, S, A) or (S, A) policy, zero on disallowed actions (rows of terminal
            states unused).
        state_source: (H, S) the sources b_t.
        action_source: optional (H, S, A) the sources c_t.

    Returns:
        (Σ_t u_t (S,), Σ_t (π_t u_t + c_t) (S, A)).
    """
    assert mdp.horizon is not None  # callers check
    if mdp.has_terminal:
        policy = torch.where(mdp.terminal[:, None], torch.zeros_like(policy), policy)
    carry = torch.zeros(mdp.n_states, dtype=state_source.dtype, device=state_source.device)
    states = torch.zeros_like(carry)
    pairs = torch.zeros(mdp.n_states, mdp.n_actions, dtype=carry.dtype, device=carry.device)
    for t in range(mdp.horizon):
        u = _live(mdp, state_source[t] + carry)
        pi = policy[t] if policy.ndim == 3 else policy
        mass = pi * u[:, None]
        if action_source is not None:
            mass = mass + action_source[t]
        states = states + u
        pairs = pairs + mass
        carry = mdp.discount * push(mdp, mass)
    return states, pairs


class OccupancyOperator:
    """u ↦ b + γ P_πᵀ u for one policy (0 on terminal states), with the L1 norms of a step:
    one sweep of the occupancy (and adjoint) equation u = b + γ P_πᵀ u.

    Args:
        mdp: the MDP.
        policy: (S, A) policy, zero on disallowed actions and terminal states.
    """

    def __init__(self, mdp: TabularMDP, policy: torch.Tensor) -> None:
        self.mdp = mdp
        self.policy = policy

    def __call__(
        self, source: torch.Tensor, u: torch.Tensor, out: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, float, float]:
        """(u', Σ|u' − u|, Σ|u'|) with u' = source + γ P_πᵀ u, zeroed on terminal states,
        from (S,) ``source`` and ``u``; ``out`` (a buffer the compiled twin writes to) is
        ignored here."""
        mdp = self.mdp
        new = _live(mdp, source + mdp.discount * push(mdp, self.policy * u[:, None]))
        return new, float((new - u).abs().sum()), float(new.abs().sum())


def anderson_differences(
    image: torch.Tensor,
    x: torch.Tensor,
    previous: tuple[torch.Tensor, torch.Tensor] | None,
    residual: torch.Tensor,
    d_images: torch.Tensor,
    d_residuals: torch.Tensor,
    head: int,
    count: int,
) -> tuple[float, torch.Tensor, torch.Tensor]:
    """The vector work of one step of Anderson acceleration (Walker & Ni 2011;
    ``torch_irl.planning.anderson``): residual ← f = image − x and, with ``previous`` =
    (image, residual) of the step before, the newest differences d_images[head] ← image −
    previous image and d_residuals[head] ← f − previous residual.

    Args:
        image: (S,) T(x).
        x: (S,) the iterate.
        previous: (T(x), f) of the step before, or None.
        residual: (S,) output buffer for f.
        d_images, d_residuals: (m, S) ring buffers of differences; row ``head`` is written.
        head: the row to write.
        count: rows of the history in use (with the newest).

    Returns:
        (‖f‖₂, d_residuals[:count] · d_residuals[head], d_residuals[:count] · f), the two
        dot-product vectors float64 on the CPU and empty without ``previous``.
    """
    torch.sub(image, x, out=residual)
    norm = float(residual.norm())
    if previous is None:
        empty = torch.zeros(0, dtype=torch.float64)
        return norm, empty, empty
    torch.sub(image, previous[0], out=d_images[head])
    torch.sub(residual, previous[1], out=d_residuals[head])
    row = (d_residuals[:count] @ d_residuals[head]).double().cpu()
    return norm, row, (d_residuals[:count] @ residual).double().cpu()


def anderson_coefficients(gram: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """c = argmin ‖f − ΔF c‖₂ from the (n, n) Gram matrix of ΔF and rhs = ΔFᵀ f, float64
    NumPy, by the normal equations with a relative Tikhonov term 1e-12·max diag (which keeps
    the solve defined); None where they are ill-conditioned: a scale ≤ 0, an exactly
    singular system, or a coefficient that is not finite or beyond 1e4 (nearly dependent
    differences)."""
    if len(gram) == 0:
        return np.zeros(0)
    scale = float(gram.diagonal().max())
    if not scale > 0:
        return None
    try:
        coef = np.linalg.solve(gram + 1e-12 * scale * np.eye(len(gram)), rhs)
    except np.linalg.LinAlgError:
        return None
    if not np.isfinite(coef).all() or float(np.abs(coef).max()) > 1e4:
        return None
    return coef


def anderson_step(
    image: torch.Tensor,
    x: torch.Tensor,
    previous: tuple[torch.Tensor, torch.Tensor] | None,
    residual: torch.Tensor,
    d_images: torch.Tensor,
    d_residuals: torch.Tensor,
    gram: np.ndarray,
    mixed: torch.Tensor,
    state: np.ndarray,
) -> tuple[float, torch.Tensor]:
    """One step of Anderson acceleration (type II, Walker & Ni 2011;
    ``torch_irl.planning.anderson``) after a sweep ``image`` = T(x): the residual
    f = image − x into ``residual``; with ``previous`` = (T(x), f) of the step before, the
    newest differences into the ring buffers (:func:`anderson_differences`) and the Gram
    matrix of ``d_residuals`` updated; then the next iterate T(x) − ΔGᵀc, c from
    :func:`anderson_coefficients`, into ``mixed``.

    The safeguards: where ‖f‖₂ exceeds twice its smallest value so far, or the least
    squares are ill-conditioned, the history is cleared and the step is plain (T(x)).

    Args:
        image, x: (S,) T(x) and x.
        previous: (T(x), f) of the step before, or None (the first step: the history
            starts empty).
        residual: (S,) output buffer for f.
        d_images, d_residuals: (m, S) ring buffers of the differences of T(x) and of f.
        gram: (m, m) float64 NumPy Gram matrix of the rows of ``d_residuals`` in use,
            updated.
        mixed: (S,) output buffer for the mixed iterate.
        state: float64 NumPy [rows in use, the next row to write, the smallest ‖f‖₂ so
            far] (start at [0, 0, inf]), updated.

    Returns:
        (‖f‖₂, the next iterate: ``mixed``, or ``image`` for a plain step).
    """
    memory = len(d_images)
    count, head, best = int(state[0]), int(state[1]), float(state[2])
    if previous is None:  # (a first step starts a history)
        count = head = 0
    rows = 0 if previous is None else min(count + 1, memory)  # the history with this step
    norm, row, rhs = anderson_differences(
        image, x, previous, residual, d_images, d_residuals, head, rows
    )
    if norm > 2 * best:  # the mixing went astray: restart from a plain step
        count = head = 0
    elif rows:
        count = rows
        gram[head, :count] = row.numpy()
        gram[:count, head] = gram[head, :count]
        head = (head + 1) % memory
    coef = anderson_coefficients(gram[:count, :count], rhs.numpy()[:count]) if count else None
    if coef is None:  # no history, or nearly dependent differences: a plain step
        state[:] = 0, 0, min(best, norm)
        return norm, image
    state[:] = count, head, min(best, norm)
    weights = torch.from_numpy(coef).to(image.device, image.dtype)
    return norm, torch.addmv(image, d_images[:count].T, weights, alpha=-1, out=mixed)
