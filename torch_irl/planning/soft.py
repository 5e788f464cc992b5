"""Soft value iteration, differentiable with respect to the reward.

The soft Bellman backup (Ziebart 2010, max-causal-entropy; the backward pass of Algorithm 1,
Ziebart et al. 2008, in log space):

    Q(s, a) = r(s, a) + γ Σ_s' P(s'|s, a) V(s'),   V(s) = τ log Σ_a exp(Q(s, a)/τ),
    log π(a|s) = (Q(s, a) − V(s))/τ.

Its gradient is the occupancy measure: ∂(p₀·V)/∂r(s, a) = Σ_t γ^t P(s_t = s, a_t = a) under
π, because ∂V(s)/∂Q(s, ·) = π(·|s). The custom backward passes below compute that gradient
(or any vector-Jacobian product of V and Q) by the visitation recursion of
``torch_irl.planning.visitation``:

- discounted / shortest path: implicit differentiation of the fixed point, solving the
  adjoint u = b + γ P_πᵀ u iteratively, memory O(S·A·K) whatever the number of sweeps;
- finite horizon: the forward recursion over t = 0..H-1, memory O(H·S·A) for the outputs.

``gradient="unrolled"`` differentiates the iterations with plain autograd instead (memory
grows with the number of sweeps); it is kept as a cross-check.
"""

from __future__ import annotations

import warnings
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from torch_irl import kernels
from torch_irl.mdp import TabularMDP
from torch_irl.planning.anderson import fixed_point
from torch_irl.planning.bellman import (
    PlanningResult,
    Stopping,
    default_tol,
    initial_values,
    q_backup,
    soft_values,
)
from torch_irl.planning.visitation import discounted_occupancy, finite_occupancy

__all__ = ["SoftValueIteration", "soft_value_iteration"]

Gradient = Literal["implicit", "unrolled"]


def _iterate(
    mdp: TabularMDP,
    reward: torch.Tensor,
    temperature: float,
    tol: float,
    max_iters: int,
    values: torch.Tensor,
    accelerate: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, int, bool]:
    """Sweep soft backups from ``values`` to the fixed point; (V, Q, log π where the kernel
    computed it in the same pass else None, sweeps, converged)."""
    rule = Stopping(mdp, tol, what="soft value iteration")
    sweep_reward = reward.contiguous()  # (an (S,) reward arrives as a broadcast view)

    def sweep(x: torch.Tensor, out: torch.Tensor) -> tuple[torch.Tensor, float, float]:
        return kernels.soft_sweep(mdp, sweep_reward, x, temperature, out)

    v, n = fixed_point(sweep, values, rule, max_iters, accelerate=accelerate)
    converged = rule.converged
    fused = kernels.soft_backup(mdp, sweep_reward, v, temperature)
    if fused is not None:
        return *fused, n, converged
    q = q_backup(mdp, reward, v)
    return soft_values(mdp, q, temperature), q, None, n, converged


def _backward_induction(
    mdp: TabularMDP, reward: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Finite horizon: V_H = 0, Q_t = r + γ P V_{t+1}, V_t = softmax_τ Q_t; ((H,S), (H,S,A),
    and log π_t (H,S,A) where the kernel computed it in the same pass, else None)."""
    assert mdp.horizon is not None  # callers check
    fused = kernels.backward_induction(mdp, reward, temperature)
    if fused is not None:
        return fused
    v = torch.zeros(mdp.n_states, dtype=mdp.dtype, device=mdp.device)
    vs, qs = [], []
    for _ in range(mdp.horizon):
        q = q_backup(mdp, reward, v)
        v = soft_values(mdp, q, temperature)
        vs.append(v)
        qs.append(q)
    return torch.stack(vs[::-1]), torch.stack(qs[::-1]), None


def _action_cotangent(mdp: TabularMDP, grad_q: torch.Tensor) -> torch.Tensor:
    # Q is a constant on terminal states and disallowed actions.
    return torch.where(mdp.decides, grad_q, torch.zeros_like(grad_q))


class _SoftFixedPoint(torch.autograd.Function):
    """(V, Q, log π) at the soft Bellman fixed point, with the implicit (adjoint) backward
    pass."""

    @staticmethod
    def forward(
        ctx: Any,
        reward: torch.Tensor,
        mdp: TabularMDP,
        temperature: float,
        tol: float,
        max_iters: int,
        values: torch.Tensor,
        info: dict[str, Any],
        accelerate: bool,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        v, q, log_pi, n, converged = _iterate(
            mdp, reward, temperature, tol, max_iters, values, accelerate
        )
        info.update(n_iters=n, converged=converged)
        ctx.mdp, ctx.temperature, ctx.tol, ctx.max_iters = mdp, temperature, tol, max_iters
        ctx.info, ctx.accelerate = info, accelerate
        if log_pi is None:
            log_pi = kernels.log_softmax(q, temperature)
        ctx.save_for_backward(log_pi)
        ctx.set_materialize_grads(False)
        return v, q, log_pi

    @staticmethod
    @once_differentiable
    def backward(
        ctx: Any, grad_v: Tensor | None, grad_q: Tensor | None, grad_log_pi: Tensor | None
    ) -> tuple[Any, ...]:
        (log_pi,) = ctx.saved_tensors
        mdp: TabularMDP = ctx.mdp
        grad_v, grad_q = _cotangents(mdp, log_pi, ctx.temperature, grad_v, grad_q, grad_log_pi)
        pi = torch.where(mdp.decides, log_pi.exp(), torch.zeros_like(log_pi))
        # info["warm_adjoint"] is a warm start for the adjoint solve (SoftValueIteration's);
        # the solution goes to info["adjoint"], so that a second backward pass through the
        # same graph starts from the same point and gives the same result.
        u, n, converged = discounted_occupancy(
            mdp,
            pi,
            grad_v,
            grad_q,
            tol=ctx.tol,
            max_iters=ctx.max_iters,
            initial=ctx.info.get("warm_adjoint"),
            accelerate=ctx.accelerate,
        )
        ctx.info.update(adjoint=u, adjoint_iters=n)
        if not converged and n == ctx.max_iters:  # (stalled at rounding: warned already)
            warnings.warn(
                f"soft value iteration: the adjoint solve did not converge in {n} sweeps",
                RuntimeWarning,
                stacklevel=2,
            )
        grad_r = pi * u[:, None] if grad_q is None else grad_q + pi * u[:, None]
        return grad_r, None, None, None, None, None, None, None


class _SoftBackwardInduction(torch.autograd.Function):
    """Finite-horizon (V_t, Q_t, log π_t), with the forward visitation recursion as backward
    pass."""

    @staticmethod
    def forward(
        ctx: Any, reward: torch.Tensor, mdp: TabularMDP, temperature: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        v, q, log_pi = _backward_induction(mdp, reward, temperature)
        ctx.mdp, ctx.temperature = mdp, temperature
        if log_pi is None:
            log_pi = kernels.log_softmax(q, temperature)
        ctx.save_for_backward(log_pi)
        ctx.set_materialize_grads(False)
        return v, q, log_pi

    @staticmethod
    @once_differentiable
    def backward(
        ctx: Any, grad_v: Tensor | None, grad_q: Tensor | None, grad_log_pi: Tensor | None
    ) -> tuple[Any, ...]:
        (log_pi,) = ctx.saved_tensors
        mdp: TabularMDP = ctx.mdp
        grad_v, grad_q = _cotangents(mdp, log_pi, ctx.temperature, grad_v, grad_q, grad_log_pi)
        _, pairs = finite_occupancy(mdp, log_pi, grad_v, grad_q, log=True)
        return pairs, None, None


def _cotangents(
    mdp: TabularMDP,
    log_pi: Tensor,
    temperature: float,
    grad_v: Tensor | None,
    grad_q: Tensor | None,
    grad_log_pi: Tensor | None,
) -> tuple[Tensor, Tensor | None]:
    """(V̄, Q̄) for the backward passes: the cotangent of log π folded into Q̄
    (∂ log π/∂Q = (I − π)/τ row by row), a missing V̄ as zeros and a missing Q̄ as None
    (no action source)."""
    if grad_log_pi is not None:
        # Rows where log π is −inf (disallowed) carry no cotangent.
        g = torch.where(torch.isfinite(log_pi), grad_log_pi, torch.zeros_like(grad_log_pi))
        g = kernels.log_softmax_backward(log_pi, g, temperature)
        grad_q = g if grad_q is None else grad_q + g
    if grad_v is None:
        grad_v = torch.zeros(log_pi.shape[:-1], dtype=log_pi.dtype, device=log_pi.device)
    return grad_v, None if grad_q is None else _action_cotangent(mdp, grad_q)


def soft_value_iteration(
    mdp: TabularMDP,
    reward: torch.Tensor,
    *,
    temperature: float = 1.0,
    tol: float | None = None,
    max_iters: int = 10_000,
    values: torch.Tensor | None = None,
    gradient: Gradient = "implicit",
    accelerate: bool = True,
    info: dict[str, Any] | None = None,
) -> PlanningResult:
    """Soft (maximum causal entropy) values and the Boltzmann policy, differentiable in r.

    An infinite horizon sweeps soft backups from ``values`` (default 0) until
    max|ΔV| ≤ tol·max(1, max|V|); a finite horizon H runs H steps of backward induction and
    returns time-indexed (H, ...) tensors. Backups are in log space (logsumexp), finite for
    rewards up to ±1e4 and temperatures down to 1e-3.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) reward; gradients flow back to it.
        temperature: τ > 0; as τ → 0 the values approach the hard optimum.
        tol: stopping tolerance (default 1e-10 in float64, 1e-5 in float32); also used by
            the adjoint solve of the backward pass.
        max_iters: most sweeps (forward, and adjoint in the backward pass).
        values: optional (S,) warm start (detached), e.g. the previous step's values.
        gradient: ``"implicit"`` (custom backward pass, constant memory) or ``"unrolled"``
            (autograd through every sweep).
        accelerate: with a discount γ < 1, mix the sweeps by Anderson acceleration (forward
            and adjoint solves; ``torch_irl.planning.anderson``): the same stopping rule on
            the plain step, in a fraction of the sweeps. Plain sweeps for γ = 1 and for
            ``gradient="unrolled"``.
        info: optional dict for the implicit backward pass of an infinite horizon: an (S,)
            tensor under ``"warm_adjoint"`` starts the adjoint solve from it (a warm start;
            the solution is the same), and the backward pass stores its solution under
            ``"adjoint"`` and its number of sweeps under ``"adjoint_iters"``.

    Returns:
        A :class:`PlanningResult` with ``values``, ``q_values``, ``log_policy``, ``policy``.

    Raises:
        TypeError, ValueError: invalid reward, temperature, warm start or option.
    """
    r = mdp.check_reward(reward)
    if isinstance(temperature, bool) or not isinstance(temperature, int | float):
        raise TypeError(f"temperature must be a float, got {type(temperature).__name__}")
    if not temperature > 0 or temperature == float("inf"):
        raise ValueError(f"temperature must be positive and finite, got {temperature}")
    if gradient not in ("implicit", "unrolled"):
        raise ValueError(f"gradient must be 'implicit' or 'unrolled', got {gradient!r}")
    temperature = float(temperature)
    tol = default_tol(mdp.dtype) if tol is None else tol

    if mdp.horizon is not None:
        if gradient == "implicit":
            v, q, log_policy = _SoftBackwardInduction.apply(r, mdp, temperature)
        else:
            v, q, _ = _backward_induction(mdp, r, temperature)
            log_policy = torch.log_softmax(q / temperature, dim=-1)
        n, converged = mdp.horizon, True
    else:
        init = initial_values(mdp, values)
        if gradient == "implicit":
            info = {} if info is None else info
            if info.get("warm_adjoint") is not None:
                info["warm_adjoint"] = initial_values(mdp, info["warm_adjoint"])
            v, q, log_policy = _SoftFixedPoint.apply(
                r, mdp, temperature, tol, max_iters, init, info, accelerate
            )
            n, converged = info["n_iters"], info["converged"]
        else:
            v, q, log_policy, n, converged = _iterate(
                mdp, r, temperature, tol, max_iters, init, False
            )
            if log_policy is None:
                log_policy = torch.log_softmax(q / temperature, dim=-1)
    return PlanningResult.from_log_policy(v, q, log_policy, n_iters=n, converged=converged)


class SoftValueIteration(nn.Module):
    """``nn.Module`` around :func:`soft_value_iteration` for one MDP.

    ``module(reward)`` plans on the reward and returns a :class:`PlanningResult`. With
    ``warm_start`` (infinite horizon) each call starts from the previous call's values, which
    cuts the sweeps when the reward changes little between optimiser steps. ``module.to``
    moves and casts the MDP too.

    Args:
        mdp: the MDP.
        temperature, tol, max_iters, gradient, accelerate: as :func:`soft_value_iteration`.
        warm_start: start each call from the last call's values.

    Attributes:
        warm_values: the (S,) values the next call starts from (None: zeros); part of a
            trainer's checkpoint, so that a resumed run plans exactly as an uninterrupted one.
        warm_adjoint: the (S,) solution of the last backward pass's adjoint solve, which the
            next backward pass starts from (None: its source); checkpointed likewise.
        last_adjoint_iters: sweeps of the last backward pass's adjoint solve (None before
            one ran).
    """

    def __init__(
        self,
        mdp: TabularMDP,
        *,
        temperature: float = 1.0,
        tol: float | None = None,
        max_iters: int = 10_000,
        gradient: Gradient = "implicit",
        warm_start: bool = True,
        accelerate: bool = True,
    ) -> None:
        super().__init__()
        self.mdp = mdp
        self.temperature = temperature
        self.tol = tol
        self.max_iters = max_iters
        self.gradient: Gradient = gradient
        self.warm_start = warm_start
        self.accelerate = accelerate
        self.warm_values: torch.Tensor | None = None
        # Shared with the backward pass of the last call, which writes its adjoint there.
        self._backward: dict[str, Any] = {}

    @property
    def warm_adjoint(self) -> torch.Tensor | None:
        # The last backward pass's solution, or (none ran since) the start it was given.
        u: torch.Tensor | None = self._backward.get("adjoint", self._backward.get("warm_adjoint"))
        return u

    @warm_adjoint.setter
    def warm_adjoint(self, u: torch.Tensor | None) -> None:
        self._backward = {} if u is None else {"warm_adjoint": u}

    @property
    def last_adjoint_iters(self) -> int | None:
        n: int | None = self._backward.get("adjoint_iters")
        return n

    def reset(self) -> None:
        """Forget the warm starts."""
        self.warm_values = None
        self._backward = {}

    def forward(self, reward: torch.Tensor) -> PlanningResult:
        warm = self.warm_start and self.mdp.horizon is None
        # A new dict per call: a backward pass of an earlier graph cannot overwrite it.
        start = self.warm_adjoint
        info = {"warm_adjoint": start} if warm and start is not None else {}
        self._backward = info
        result = soft_value_iteration(
            self.mdp,
            reward,
            temperature=self.temperature,
            tol=self.tol,
            max_iters=self.max_iters,
            values=self.warm_values if self.warm_start else None,
            gradient=self.gradient,
            accelerate=self.accelerate,
            info=info,
        )
        if warm:
            self.warm_values = result.values.detach()
        return result

    def _apply(self, fn: Any, recurse: bool = True) -> SoftValueIteration:
        super()._apply(fn, recurse)
        self.mdp = self.mdp._map(fn)
        if self.warm_values is not None:
            self.warm_values = fn(self.warm_values)
        if self.warm_adjoint is not None:
            self.warm_adjoint = fn(self.warm_adjoint)
        return self

    def extra_repr(self) -> str:
        return f"{self.mdp!r}, temperature={self.temperature}, gradient={self.gradient!r}"
