"""What every planner shares: the stopping rule, greedy and hard values, the result type.

Q(s, a) = r(s, a) + γ Σ_s' P(s' | s, a) V(s') for allowed actions and −inf for disallowed
ones (``torch_irl.ops.q_backup``). A terminal state makes no decision: its value is 0 and
its Q row is 0 on allowed actions, so that its (unused) policy row is uniform over them.
"""

from __future__ import annotations

import contextlib
import contextvars
import itertools
import os
import sys
import warnings
from collections.abc import Iterator
from dataclasses import dataclass

import torch

from torch_irl.mdp import TabularMDP

__all__ = [
    "EXACT_MAX_STATES",
    "PlanningResult",
    "PlanningWarning",
    "Stopping",
    "default_tol",
    "greedy_policy",
    "hard_values",
    "initial_values",
    "planning_warnings",
    "policy_matrix",
    "policy_values",
    "use_exact",
]


class PlanningWarning(RuntimeWarning):
    """A planner's result that did not meet its tolerance: its iteration reached
    ``max_iters``, or stopped at its dtype's resolution (the result says ``converged``
    False). A ``RuntimeWarning``."""


#: The list that :func:`planning_warnings` collects into, where one is open.
_COLLECTING: contextvars.ContextVar[list[str] | None] = contextvars.ContextVar(
    "planning_warnings", default=None
)


@contextlib.contextmanager
def planning_warnings() -> Iterator[list[str]]:
    """Inside, the planners' warnings (:class:`PlanningWarning`) are collected into the list
    it yields, each distinct message once, instead of being warned (the evaluation of a run
    reports them as the run's warnings). Other warnings are untouched."""
    said: list[str] = []
    token = _COLLECTING.set(said)
    try:
        yield said
    finally:
        _COLLECTING.reset(token)


#: The folders of the frames a planner's warning passes over: this package's (two levels
#: above this file) and torch's (whose ``no_grad`` and autograd wrap the planners).
_INTERNAL = (
    os.path.dirname(os.path.dirname(os.path.abspath(__file__))) + os.sep,
    os.path.dirname(os.path.abspath(torch.__file__)) + os.sep,
)


def planning_warning(message: str) -> None:
    """Warn ``message`` as a :class:`PlanningWarning` at the first frame outside torch_irl
    and torch (the line that called the planner, however deep the call), or collect it
    where :func:`planning_warnings` is open."""
    said = _COLLECTING.get()
    if said is not None:
        if message not in said:
            said.append(message)
        return
    frame, level = sys._getframe(1), 2
    while frame.f_back is not None and frame.f_code.co_filename.startswith(_INTERNAL):
        frame, level = frame.f_back, level + 1
    warnings.warn(message, PlanningWarning, stacklevel=level)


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

    @classmethod
    def from_log_policy(
        cls,
        values: torch.Tensor,
        q_values: torch.Tensor,
        log_policy: torch.Tensor,
        n_iters: int,
        converged: bool,
    ) -> PlanningResult:
        """The result of a soft planner: ``policy`` is exp(``log_policy``)."""
        return cls(values, q_values, log_policy.exp(), log_policy, n_iters, converged)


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


class Stopping:
    """The stopping rule of every fixed-point iteration x_{k+1} = T(x_k), T a ρ-contraction.

    It stops when the a-posteriori bound on the distance to the fixed point,

        ‖x_{k+1} − x*‖ ≤ ρ/(1 − ρ) · ‖x_{k+1} − x_k‖ ≤ tol · max(1, ‖x_{k+1}‖),

    holds. For a discount γ < 1, ρ = γ: a guarantee, in the max norm for values (Bellman
    operators) and in the L1 norm for visitation (their transposes). For γ = 1 (a shortest
    path, a contraction only in a weighted norm) ρ is estimated as the largest of the last
    three ratios ‖Δ_{k+1}‖/‖Δ_k‖ of successive steps (geometric convergence; an estimate,
    not a guarantee).

    A dtype resolves steps down to about ε·‖x‖ (float32: ε = 1.2e-7), so the rule cannot be
    met when tol·(1 − ρ)/ρ is below that (float32 at γ = 0.99 with tol = 1e-5 needs 1e-7).
    Once the steps have stayed at the values' resolution (≤ 8 ε·‖x‖, rounding noise) for
    ``patience`` steps (50 sweeps), it stops with ``converged`` False and warns, with the
    accuracy reached, instead of running to ``max_iters``.

    A solver that is not a plain iteration (Newton's method, ``torch_irl.planning.newton``)
    applies the same rule to the plain step T(x) − x of each of its iterates, and may give
    the rate for γ = 1 itself (:meth:`observe`'s ``rate``).

    Args:
        mdp: the MDP (its discount and dtype).
        tol: the relative accuracy asked for.
        norm: ``"max"`` for values, ``"l1"`` for visitation.
        what: the iteration's name, for the warning.
        patience: steps at the resolution before it gives up.
    """

    def __init__(
        self,
        mdp: TabularMDP,
        tol: float,
        *,
        norm: str = "max",
        what: str = "the iteration",
        patience: int = 50,
    ) -> None:
        self.tol, self.norm, self.what, self.patience = tol, norm, what, patience
        self.discount = mdp.discount
        self.eps = torch.finfo(mdp.dtype).eps
        self.dtype = str(mdp.dtype).replace("torch.", "")
        self.converged = False
        self._deltas: list[float] = []
        self._stalled = 0

    def _size(self, x: torch.Tensor) -> float:
        return float(x.abs().max()) if self.norm == "max" else float(x.abs().sum())

    def done(self, new: torch.Tensor, old: torch.Tensor) -> bool:
        """Whether to stop after the step ``old`` → ``new`` (``converged`` says why)."""
        return self.observe(self._size(new - old), self._size(new))

    def observe(self, delta: float, size: float, *, rate: float | None = None) -> bool:
        """:meth:`done` from the norms of the step, ‖new − old‖, and of the iterate, ‖new‖
        (for the compiled sweeps, which compute them in the same pass).

        ``rate``, for γ = 1 only, is a contraction rate ρ < 1 known otherwise (Newton's
        method has it from its factorisation), used instead of the estimate from the steps.
        """
        scale = max(1.0, size)
        self._deltas = [*self._deltas[-3:], delta]
        known = rate if rate is not None and self.discount == 1 and rate < 1 else None
        # A known rate can put the rounding of a step, ε·‖x‖, beyond the bound: a shortest
        # path whose expected number of decisions N has (N − 1)·ε > tol, whose steps fall
        # below the values' resolution (or to 0) long before the values are within tol.
        # No step certifies it then; the steps count toward the stall below.
        resolvable = known is None or known / (1 - known) * self.eps <= self.tol
        if delta == 0 and resolvable:
            return self._set(True)
        rho = known if known is not None else self._rate()
        if resolvable and rho is not None and rho / (1 - rho) * delta <= self.tol * scale:
            return self._set(True)
        # At the values' resolution the steps are rounding noise: they cannot shrink further.
        self._stalled = self._stalled + 1 if delta <= 8 * self.eps * scale else 0
        if self._stalled < self.patience:
            return False
        self.warn_resolution(delta, scale, rho)
        return self._set(False)

    def warn_resolution(self, delta: float, scale: float, rho: float | None) -> None:
        """The warning of a solve stopped at the dtype's resolution (by :meth:`observe`, or
        by a compiled loop that applies this rule itself), at the step norm ``delta`` of
        iterates of size ``scale`` (≥ 1) and contraction ``rho``."""
        self.converged = False
        reached = (
            "" if rho is None else f" (a relative error near {rho / (1 - rho) * delta / scale:.1e})"
        )
        planning_warning(
            f"{self.what}: stopped at {self.dtype}'s resolution before meeting tol = "
            f"{self.tol:g}{reached}: at a contraction of {rho if rho is not None else 1:.6g} "
            f"the rule needs steps below tol·(1 − ρ)/ρ of the values, finer than "
            f"{self.dtype} resolves ({self.eps:.1e}); use "
            f"{'float64 or ' if self.dtype == 'float32' else ''}a larger tol"
        )

    def warn_out_of_iters(self, max_iters: int, hint: str) -> None:
        """The warning of an iteration that ran ``max_iters`` steps short of the rule (its
        result says ``converged`` False); ``hint`` says what would meet it for γ < 1. At
        γ = 1 the values may be unbounded instead, and the warning says so."""
        if self.discount == 1:
            hint = (
                "raise max_iters if they converge slowly); at γ = 1 the values are unbounded "
                "where a policy that never terminates collects reward on its cycle"
            )
        else:
            hint += ")"
        planning_warning(
            f"{self.what}: max_iters = {max_iters} reached short of tol = {self.tol:g} at "
            f"γ = {self.discount:g}; the result is not converged ({hint}"
        )

    def _rate(self) -> float | None:
        """ρ: the discount, or for γ = 1 the estimate from the last steps (None if unknown
        or not contracting)."""
        if self.discount < 1:
            return self.discount
        history = self._deltas
        if len(history) < 4 or min(history) == 0:
            return None
        rho = max(b / a for a, b in itertools.pairwise(history))
        return rho if rho < 1 else None

    def _set(self, converged: bool) -> bool:
        self.converged = converged
        return True


def hard_values(mdp: TabularMDP, q: torch.Tensor) -> torch.Tensor:
    """V = max_a Q (0 on terminal states)."""
    values = q.amax(dim=-1)  # (not max(dim=-1): see ops.reference.log_sum_exp)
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
    best = q.amax(dim=-1, keepdim=True)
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
    return torch.where(mdp.terminal, torch.zeros_like(v), v) if mdp.has_terminal else v
