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

An infinite horizon is solved by sweeps (with Anderson acceleration) or by Newton's method
(``torch_irl.planning.newton``, soft policy iteration; its factorisation then serves the
adjoint solve too); ``solver="auto"`` picks by S and γ (:func:`choose_solver`). Under
``create_graph=True`` the implicit backward pass is itself differentiable (a dense solve in
torch ops, up to ``NEWTON_DENSE_MAX_STATES`` states), so that second derivatives with respect
to the reward are exact.
"""

from __future__ import annotations

import warnings
from typing import Any, Literal

import torch
from torch import Tensor, nn
from torch.autograd.function import once_differentiable

from torch_irl import ops
from torch_irl.mdp import TabularMDP
from torch_irl.planning.anderson import fixed_point
from torch_irl.planning.bellman import (
    PlanningResult,
    Stopping,
    default_tol,
    initial_values,
    planning_warning,
)
from torch_irl.planning.extrapolation import Extrapolation
from torch_irl.planning.newton import (
    NEWTON_DENSE_MAX_STATES,
    PolicySystem,
    check_solver_options,
    differentiable_adjoint,
    local_table,
    newton_adjoint,
    policy64,
    soft_newton,
    use_dense,
)
from torch_irl.planning.visitation import discounted_occupancy, finite_occupancy

__all__ = [
    "EXTRAPOLATION_MIN_STATES",
    "NEWTON_ALWAYS_MAX_STATES",
    "NEWTON_MIN_DISCOUNT",
    "NEWTON_SPARSE_MAX_STATES",
    "NEWTON_SPARSE_MIN_DISCOUNT",
    "SoftValueIteration",
    "choose_solver",
    "soft_value_iteration",
]

Gradient = Literal["implicit", "unrolled"]
Solver = Literal["auto", "sweeps", "newton"]

#: :class:`SoftValueIteration` extrapolates its warm starts above this many states.
EXTRAPOLATION_MIN_STATES = 256
#: ``solver="auto"`` uses Newton's method at any discount γ < 1 up to this many states
#: whatever the table (a dense LU: 5 steps cost less than the sweeps' 20-100 there), ...
NEWTON_ALWAYS_MAX_STATES = 256
#: ... and above, from this discount on (below it, the sweeps: results at moderate
#: discounts stay those of earlier releases) ...
NEWTON_MIN_DISCOUNT = 0.99
#: ... for a local table (``local_table``: a sparse LU with little fill) up to this many
#: states, ...
NEWTON_SPARSE_MAX_STATES = 100_000
#: ... or any number of states from this discount on.
NEWTON_SPARSE_MIN_DISCOUNT = 0.999


def choose_solver(mdp: TabularMDP, solver: Solver = "auto") -> Literal["sweeps", "newton"]:
    """The solver that ``soft_value_iteration(..., solver=solver)`` runs on this MDP.

    ``"auto"``, from measurements (benchmarks/soft_solvers.py, docs/performance.md): for a
    discount γ < 1, Newton's method up to ``NEWTON_ALWAYS_MAX_STATES`` (256) states (a
    dense LU costs less than the sweeps there, at any γ); above, for 0.99 ≤ γ < 1 and a
    local table (``local_table``: a grid, a chain, whose sparse LU fills in little and whose
    sweeps converge slowly) up to ``NEWTON_SPARSE_MAX_STATES`` (10⁵) states, or any number
    from γ ≥ ``NEWTON_SPARSE_MIN_DISCOUNT`` (0.999) on; the sweeps (Anderson acceleration)
    otherwise: above 256 states for γ < 0.99, for a table whose successors are spread over
    all states (a random MDP: its LU fills in, and its sweeps converge in some 40 whatever
    γ), for a finite horizon (backward induction) and for γ = 1 (whose rate is the
    policy's termination, not γ). See docs/concepts/planning.md#choosing-a-solver.

    Raises:
        ValueError: an unknown ``solver``.
    """
    if solver not in ("auto", "sweeps", "newton"):
        raise ValueError(f"solver must be 'auto', 'sweeps' or 'newton', got {solver!r}")
    if solver != "auto":
        return solver
    if mdp.horizon is not None or mdp.discount >= 1:
        return "sweeps"
    if mdp.n_states <= NEWTON_ALWAYS_MAX_STATES:
        return "newton"
    if mdp.discount < NEWTON_MIN_DISCOUNT:
        return "sweeps"
    if not local_table(mdp):
        return "sweeps"
    if mdp.n_states <= NEWTON_SPARSE_MAX_STATES or mdp.discount >= NEWTON_SPARSE_MIN_DISCOUNT:
        return "newton"
    return "sweeps"


def _iterate(
    mdp: TabularMDP,
    reward: torch.Tensor,
    temperature: float,
    tol: float,
    max_iters: int,
    values: torch.Tensor,
    accelerate: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int, bool]:
    """Sweep soft backups from ``values`` to the fixed point; (V, Q, log π, sweeps,
    converged), V, Q and log π from one last backup."""
    rule = Stopping(mdp, tol, what="soft value iteration")
    sweep_reward = reward.contiguous()  # (an (S,) reward arrives as a broadcast view)

    def sweep(x: torch.Tensor, out: torch.Tensor) -> tuple[torch.Tensor, float, float]:
        return ops.soft_sweep(mdp, sweep_reward, x, temperature, out)

    v, n = fixed_point(sweep, values, rule, max_iters, accelerate=accelerate)
    converged = rule.converged
    v, q, log_pi = ops.soft_backup(mdp, sweep_reward, v, temperature)
    return v, q, log_pi, n, converged


def _action_cotangent(mdp: TabularMDP, grad_q: torch.Tensor) -> torch.Tensor:
    # Q is a constant on terminal states and disallowed actions.
    return torch.where(mdp.decides, grad_q, torch.zeros_like(grad_q))


class _SoftFixedPoint(torch.autograd.Function):
    """(V, Q, log π) at the soft Bellman fixed point, found by sweeps or Newton's method, with
    the implicit (adjoint) backward pass."""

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
        solver: str,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        ctx.system = None  # the factorisation for the adjoint (Newton's method)
        done: tuple[Tensor, Tensor, Tensor, int, bool] | None = None
        spent = 0  # backups of a Newton solve that gave up
        if solver == "newton":
            sol = soft_newton(
                mdp, reward, temperature=temperature, tol=tol, max_iters=max_iters, values=values
            )
            info.update(newton_steps=sol.newton_steps)
            if not sol.failed:
                done = sol.values, sol.q_values, sol.log_policy, sol.n_iters, sol.converged
                ctx.system, ctx.dense = sol.system, sol.dense
            else:
                warnings.warn(
                    f"soft value iteration: Newton's method gave up after {sol.newton_steps} "
                    "steps (a policy that does not terminate, or no convergence); going on "
                    "with the sweeps",
                    RuntimeWarning,
                    stacklevel=3,
                )
                solver, spent = "sweeps", sol.n_iters
        if done is None:
            v, q, log_pi, n, converged = _iterate(
                mdp, reward, temperature, tol, max_iters, values, accelerate
            )
            done = v, q, log_pi, spent + n, converged
            if converged and solver == "sweeps" and mdp.discount == 1 and use_dense(mdp):
                # A shortest path's sweeps stop by an estimated rate, which a slowly
                # terminating state can fool: Newton's method from their values checks
                # the stop with the rate of the policy's expected numbers of decisions (one
                # factorisation and one backup where it holds) and corrects it where not;
                # where float64 cannot resolve tol at that rate ((N − 1)·ε > tol) it says
                # so (converged False, a warning). Its result replaces the sweeps' unless
                # it failed.
                sol = soft_newton(
                    mdp,
                    reward,
                    temperature=temperature,
                    tol=tol,
                    max_iters=max_iters,
                    values=v,
                    sweeps=0,
                )
                if not sol.failed:
                    done = (
                        sol.values,
                        sol.q_values,
                        sol.log_policy,
                        spent + n + sol.n_iters,
                        sol.converged,
                    )
                    ctx.system, ctx.dense, solver = sol.system, sol.dense, "newton"
                    info.update(newton_steps=sol.newton_steps)
        v, q, log_pi, n, converged = done
        info.update(n_iters=n, converged=converged, solver=solver)
        ctx.mdp, ctx.temperature, ctx.tol, ctx.max_iters = mdp, temperature, tol, max_iters
        ctx.info, ctx.accelerate, ctx.solver = info, accelerate, solver
        ctx.save_for_backward(log_pi)  # an output: a differentiable backward reads it
        ctx.set_materialize_grads(False)
        return v, q, log_pi

    @staticmethod
    def backward(
        ctx: Any, grad_v: Tensor | None, grad_q: Tensor | None, grad_log_pi: Tensor | None
    ) -> tuple[Any, ...]:
        mdp: TabularMDP = ctx.mdp
        if torch.is_grad_enabled() and mdp.n_states <= NEWTON_DENSE_MAX_STATES:
            # create_graph=True: the backward pass in differentiable torch ops, reading the
            # saved log π, an output of this Function, so that differentiating it goes back
            # through the fixed point again (exact second derivatives).
            (log_pi,) = ctx.saved_tensors
            grad_r = differentiable_adjoint(
                mdp, log_pi, ctx.temperature, grad_v, grad_q, grad_log_pi
            )
            return grad_r, *(None,) * 8
        return _fixed_point_backward(ctx, grad_v, grad_q, grad_log_pi)


@once_differentiable
def _fixed_point_backward(
    ctx: Any, grad_v: Tensor | None, grad_q: Tensor | None, grad_log_pi: Tensor | None
) -> tuple[Any, ...]:
    """The implicit backward pass: r̄ = Q̄ + π·u with u = b + γ P_πᵀ u, solved with Newton's
    factorisation or by the sweeps of ``discounted_occupancy``."""
    (log_pi,) = ctx.saved_tensors
    mdp: TabularMDP = ctx.mdp
    grad_v, grad_q = _cotangents(mdp, log_pi, ctx.temperature, grad_v, grad_q, grad_log_pi)
    pi = torch.where(mdp.decides, log_pi.exp(), torch.zeros_like(log_pi))
    if ctx.solver == "newton":
        if ctx.system is None:  # (kept for a second backward pass through the same graph)
            ctx.system = PolicySystem(mdp, policy64(mdp, log_pi), dense=ctx.dense)
        u = newton_adjoint(mdp, ctx.system, grad_v, grad_q)
        ctx.info.update(adjoint=u, adjoint_iters=1)
    else:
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
            planning_warning(
                f"soft value iteration: the adjoint solve did not converge in {n} sweeps"
            )
    grad_r = pi * u[:, None] if grad_q is None else grad_q + pi * u[:, None]
    return grad_r, *(None,) * 8


class _SoftBackwardInduction(torch.autograd.Function):
    """Finite-horizon (V_t, Q_t, log π_t, π_t), with the forward visitation recursion as
    backward pass."""

    @staticmethod
    def forward(
        ctx: Any, reward: torch.Tensor, mdp: TabularMDP, temperature: float
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        v, q, log_pi, pi = ops.backward_induction(mdp, reward, temperature)
        ctx.mdp, ctx.temperature = mdp, temperature
        ctx.save_for_backward(log_pi, pi)
        ctx.set_materialize_grads(False)
        return v, q, log_pi, pi

    @staticmethod
    @once_differentiable
    def backward(
        ctx: Any,
        grad_v: Tensor | None,
        grad_q: Tensor | None,
        grad_log_pi: Tensor | None,
        grad_pi: Tensor | None,
    ) -> tuple[Any, ...]:
        log_pi, pi = ctx.saved_tensors
        mdp: TabularMDP = ctx.mdp
        if grad_pi is not None:  # (∂π/∂ log π = π, entry by entry)
            grad_log_pi = grad_pi * pi if grad_log_pi is None else grad_log_pi + grad_pi * pi
        grad_v, grad_q = _cotangents(mdp, log_pi, ctx.temperature, grad_v, grad_q, grad_log_pi)
        _, pairs = finite_occupancy(mdp, pi, grad_v, grad_q)  # (π at hand: no exp again)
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
        g = ops.log_softmax_backward(log_pi, g, temperature)
        grad_q = g if grad_q is None else grad_q + g
    if grad_v is None:
        grad_v = torch.zeros(log_pi.shape[:-1], dtype=log_pi.dtype, device=log_pi.device)
    return grad_v, None if grad_q is None else _action_cotangent(mdp, grad_q)


def check_options(
    mdp: TabularMDP, *, temperature: float, tol: float | None, max_iters: int, gradient: str
) -> tuple[float, float]:
    """(τ, tol) checked, tol's default filled in, for :func:`soft_value_iteration` and
    :class:`SoftValueIteration`.

    Raises:
        TypeError, ValueError: a temperature, tol or max_iters that is not a positive finite
            number (max_iters an int ≥ 1), or an unknown gradient; the message names it.
    """
    if isinstance(temperature, bool) or not isinstance(temperature, int | float):
        raise TypeError(f"temperature must be a float, got {type(temperature).__name__}")
    if not temperature > 0 or temperature == float("inf"):
        raise ValueError(f"temperature must be positive and finite, got {temperature}")
    if gradient not in ("implicit", "unrolled"):
        raise ValueError(f"gradient must be 'implicit' or 'unrolled', got {gradient!r}")
    tol = default_tol(mdp.dtype) if tol is None else tol
    check_solver_options(tol, max_iters)
    return float(temperature), float(tol)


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
    solver: Solver = "auto",
    info: dict[str, Any] | None = None,
) -> PlanningResult:
    """Soft (maximum causal entropy) values and the Boltzmann policy, differentiable in r.

    An infinite horizon solves V = T(V) from ``values`` (default 0) by sweeps of soft
    backups or by Newton's method (``solver``) until the error bound
    γ/(1 − γ)·max|T(V) − V| ≤ tol·max(1, max|V|) holds on a plain backup; a finite horizon H
    runs H steps of backward induction and returns time-indexed (H, ...) tensors. Backups are
    in log space (logsumexp), finite for rewards up to ±1e4 and temperatures down to 1e-3.

    Args:
        mdp: the MDP.
        reward: (S,) or (S, A) reward; gradients flow back to it.
        temperature: τ > 0; as τ → 0 the values approach the hard optimum.
        tol: stopping tolerance, > 0 (default 1e-10 in float64, 1e-5 in float32); also used
            by the adjoint solve of the backward pass.
        max_iters: most sweeps, ≥ 1 (forward, and adjoint in the backward pass); for Newton's
            method, most backups (one per Newton step).
        values: optional (S,) warm start (detached), e.g. the previous step's values.
        gradient: ``"implicit"`` (custom backward pass, constant memory) or ``"unrolled"``
            (autograd through every sweep).
        accelerate: with a discount γ < 1, mix the sweeps by Anderson acceleration (forward
            and adjoint solves; ``torch_irl.planning.anderson``): the same stopping rule on
            the plain step, in a fraction of the sweeps. Plain sweeps for γ = 1 and for
            ``gradient="unrolled"``.
        solver: infinite horizon only: ``"sweeps"`` (plain or accelerated sweeps),
            ``"newton"`` (Newton's method, ``torch_irl.planning.newton``: a few exact solves
            of (I − γP_π)v = r_π + τH(π), whose factorisation the backward pass reuses), or
            ``"auto"`` (:func:`choose_solver`: Newton up to 256 states at any γ < 1, and
            for γ ≥ 0.99 on local tables (grids, chains) up to 10⁵ states, or larger ones
            from γ ≥ 0.999; the sweeps otherwise, for γ = 1 and for
            ``gradient="unrolled"``).
        info: optional dict for an infinite horizon: the forward pass stores its backups
            under ``"n_iters"``, the solver run under ``"solver"`` and, for Newton's method,
            its steps under ``"newton_steps"``; an (S,) tensor under ``"warm_adjoint"`` starts
            the sweeps' adjoint solve from it (a warm start; the solution is the same), and
            the backward pass stores its solution under ``"adjoint"`` and its number of
            sweeps under ``"adjoint_iters"`` (1 for Newton's one solve).

    Returns:
        A :class:`PlanningResult` with ``values``, ``q_values``, ``log_policy``, ``policy``.
        The outputs are twice differentiable (``create_graph=True``) up to 2048 states.

    Raises:
        TypeError, ValueError: invalid reward, temperature, tol, max_iters, warm start or
            option.
    """
    r = mdp.check_reward(reward)
    temperature, tol = check_options(
        mdp, temperature=temperature, tol=tol, max_iters=max_iters, gradient=gradient
    )
    if gradient == "unrolled" and solver == "newton":
        raise ValueError(
            "gradient='unrolled' differentiates the sweeps; solver='newton' needs "
            "gradient='implicit'"
        )
    chosen = choose_solver(mdp, solver) if gradient == "implicit" else "sweeps"

    if mdp.horizon is not None:
        if gradient == "implicit":
            v, q, log_policy, policy = _SoftBackwardInduction.apply(r, mdp, temperature)
            return PlanningResult(v, q, policy, log_policy, mdp.horizon, True)
        v, q, _, _ = ops.backward_induction(mdp, r, temperature)
        log_policy = torch.log_softmax(q / temperature, dim=-1)
        n, converged = mdp.horizon, True
    else:
        init = initial_values(mdp, values)
        if gradient == "implicit":
            info = {} if info is None else info
            if info.get("warm_adjoint") is not None:
                info["warm_adjoint"] = initial_values(mdp, info["warm_adjoint"])
            v, q, log_policy = _SoftFixedPoint.apply(
                r, mdp, temperature, tol, max_iters, init, info, accelerate, chosen
            )
            n, converged = info["n_iters"], info["converged"]
        else:
            v, q, log_policy, n, converged = _iterate(
                mdp, r, temperature, tol, max_iters, init, False
            )
        if not converged and n >= max_iters:  # (short of it: stalled at rounding, warned)
            hint = "raise max_iters" + (", or use solver='newton'" if chosen != "newton" else "")
            Stopping(mdp, tol, what="soft value iteration").warn_out_of_iters(max_iters, hint)
    return PlanningResult.from_log_policy(v, q, log_policy, n_iters=n, converged=converged)


class SoftValueIteration(nn.Module):
    """``nn.Module`` around :func:`soft_value_iteration` for one MDP.

    ``module(reward)`` plans on the reward and returns a :class:`PlanningResult`. With
    ``warm_start`` (infinite horizon) each call starts from a prediction of its values
    extrapolated from the last calls' (``torch_irl.planning.extrapolation``: the polynomial
    through the last up to ``extrapolation + 1`` solutions, of the order that predicted the
    last one best; order 0 is the previous values), and each backward pass's adjoint solve
    likewise from the last ones: when the reward changes little and steadily between
    optimiser steps, that cuts the sweeps. ``module.to`` moves and casts the MDP too.

    Args:
        mdp: the MDP.
        temperature, tol, max_iters, gradient, accelerate, solver: as
            :func:`soft_value_iteration`.
        warm_start: start each call (and its backward pass) from the last calls' solutions.
        extrapolation: the highest order of the warm starts' extrapolation, ≥ 0 (0: the
            previous solution). MDPs of at most ``EXTRAPOLATION_MIN_STATES`` (256) states
            keep the previous solution: their solves (Newton's method, a dense LU) take a
            step or two from it, and scoring the predictions cost more than it saved (a
            25-state MaxEnt step: 1,260 steps/s against 1,600).

    Raises:
        TypeError, ValueError: as :func:`soft_value_iteration`, for the options; an
            ``extrapolation`` that is not an int ≥ 0.

    The warm starts are the module's state: ``state_dict()`` holds them (as the module's
    extra state: ``"values"`` and ``"adjoint"``, each the list of the last solutions, newest
    first, and ``"orders"``, the orders chosen for the next predictions) and
    ``load_state_dict`` restores them, so that a resumed run plans exactly as an
    uninterrupted one.

    Attributes:
        warm_values: the (S,) values of the last call (None: none yet, the next call starts
            from zeros); setting it starts the record of solutions anew from it.
        warm_adjoint: the (S,) solution of the last backward pass's adjoint solve (None:
            none yet); settable likewise.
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
        solver: Solver = "auto",
        extrapolation: int = 3,
    ) -> None:
        super().__init__()
        check_options(mdp, temperature=temperature, tol=tol, max_iters=max_iters, gradient=gradient)
        choose_solver(mdp, solver)  # (validates the name)
        self.solver: Solver = solver
        self.mdp = mdp
        self.temperature = temperature
        self.tol = tol
        self.max_iters = max_iters
        self.gradient: Gradient = gradient
        self.warm_start = warm_start
        self.accelerate = accelerate
        if (
            isinstance(extrapolation, bool)
            or not isinstance(extrapolation, int)
            or extrapolation < 0
        ):
            raise ValueError(f"extrapolation must be an int >= 0, got {extrapolation!r}")
        order = extrapolation if mdp.n_states > EXTRAPOLATION_MIN_STATES else 0
        self._values = Extrapolation(order)
        self._adjoints = Extrapolation(order)
        # Shared with the backward pass of the last call, which writes its adjoint there.
        self._backward: dict[str, Any] = {}

    def _pending(self) -> torch.Tensor | None:
        """The adjoint of the last call's backward pass (the last one, if the graph was
        differentiated twice), not yet in the record, in the MDP's dtype and device."""
        solved = self._backward.get("adjoint")
        return None if solved is None else solved.detach().to(self.mdp.prob)

    def _settle(self) -> None:
        """Move the last call's adjoint into the record of solutions: once per call, when
        the next call starts (or the state is replaced), so that a graph differentiated
        twice records its adjoint once."""
        solved = self._pending()
        self._backward.pop("adjoint", None)
        if solved is not None:
            self._adjoints.update(solved)

    def _adjoint_record(self) -> Extrapolation:
        """The record of adjoint solutions with the pending one in it (a copy then): what
        the next call will start from, without settling the current call."""
        solved = self._pending()
        if solved is None:
            return self._adjoints
        record = self._adjoints.copy()
        record.update(solved)
        return record

    @property
    def warm_values(self) -> torch.Tensor | None:
        return self._values.latest()

    @warm_values.setter
    def warm_values(self, v: torch.Tensor | None) -> None:
        self._values.reset()
        if v is not None:
            self._values.update(v)

    @property
    def warm_adjoint(self) -> torch.Tensor | None:
        solved = self._pending()
        return solved.clone() if solved is not None else self._adjoints.latest()

    @warm_adjoint.setter
    def warm_adjoint(self, u: torch.Tensor | None) -> None:
        self._backward = {}
        self._adjoints.reset()
        if u is not None:
            self._adjoints.update(u)

    @property
    def last_adjoint_iters(self) -> int | None:
        n: int | None = self._backward.get("adjoint_iters")
        return n

    def reset(self) -> None:
        """Forget the warm starts."""
        self._values.reset()
        self._adjoints.reset()
        self._backward = {}

    def get_extra_state(self) -> dict[str, Any]:
        """The warm starts, for ``state_dict``."""
        adjoints = self._adjoint_record()
        return {
            "values": list(self._values.history),
            "adjoint": list(adjoints.history),
            "orders": [self._values.order, adjoints.order],
        }

    def set_extra_state(self, state: Any) -> None:
        """Restore :meth:`get_extra_state` output (moved to the MDP's device). The form of
        earlier releases, ``{"values": V or None, "adjoint": u or None}``, is read too.

        Raises:
            ValueError: not such a dict, or an entry that is not an (S,) tensor of the MDP's
                dtype.
        """
        keys = set(state) if isinstance(state, dict) else None
        if keys not in ({"values", "adjoint"}, {"values", "adjoint", "orders"}):
            raise ValueError(
                "SoftValueIteration state must be a dict of 'values' and 'adjoint' (and "
                "'orders'), got "
                f"{sorted(state) if isinstance(state, dict) else type(state).__name__}"
            )
        mdp = self.mdp
        records: dict[str, list[Tensor]] = {}
        for key in ("values", "adjoint"):
            entries = state[key]
            if entries is None or isinstance(entries, Tensor):  # (the earlier form)
                entries = [] if entries is None else [entries]
            if not isinstance(entries, list | tuple):
                raise ValueError(
                    f"SoftValueIteration state {key!r} must be a list of tensors, got "
                    f"{type(entries).__name__}"
                )
            for u in entries:
                if (
                    not isinstance(u, Tensor)
                    or tuple(u.shape) != (mdp.n_states,)
                    or u.dtype != mdp.dtype
                ):
                    what = f"{u.dtype} {tuple(u.shape)}" if isinstance(u, Tensor) else type(u)
                    raise ValueError(
                        f"SoftValueIteration state {key!r} must be None or a {mdp.dtype} "
                        f"tensor of shape ({mdp.n_states},) (or a list of them), got {what}"
                    )
            records[key] = [u.to(mdp.device) for u in entries]
        orders = state.get("orders", [0, 0])
        if (
            not isinstance(orders, list | tuple)
            or len(orders) != 2
            or not all(isinstance(o, int) and not isinstance(o, bool) and o >= 0 for o in orders)
        ):
            raise ValueError(
                f"SoftValueIteration state 'orders' must be two ints >= 0, got {orders!r}"
            )
        self._backward = {}
        for record, key, order in zip(
            (self._values, self._adjoints), ("values", "adjoint"), orders, strict=True
        ):
            record.load_state_dict({"history": records[key], "order": order})

    @property
    def _warm(self) -> bool:
        """Whether calls start from the record of solutions (warm starts, infinite horizon)."""
        return self.warm_start and self.mdp.horizon is None

    def next_start(self) -> tuple[torch.Tensor | None, dict[str, Any]]:
        """The start of the next solve: its warm-start values (None: from zeros) and a new
        dict for the solve's ``info`` (holding the adjoint's warm start under
        ``"warm_adjoint"``), once the last call's adjoint is in the record. A call begins
        so, and a solve made outside the module (the compiled MaxEnt step,
        ``torch_irl.trainers.fused``) begins so too and ends with :meth:`record`."""
        if not self._warm:
            return None, {}
        self._settle()
        info: dict[str, Any] = {}
        start = self._adjoints.predict()
        if start is not None:
            info["warm_adjoint"] = start
        return self._values.predict(), info

    def solution_in_place(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The (S,) tensors that hold the last solution and the last adjoint, for a solve
        that reads its warm start there and writes its own solution and adjoint over them
        (the compiled MaxEnt step, ``torch_irl.trainers.fused``) and then calls
        :meth:`recorded_in_place`: what :meth:`next_start`, a solve and :meth:`record` would
        have left. None where that is not so (no warm starts, or none yet, or an
        extrapolated record): then those. Either way the last call's adjoint is moved
        into the record first, as :meth:`next_start` does."""
        if not self._warm:
            return None
        self._settle()
        values, adjoint = self._values.newest(), self._adjoints.newest()
        if values is None or adjoint is None:
            return None
        return values, adjoint

    def recorded_in_place(self, adjoint_iters: int | None) -> None:
        """Make the solve written into :meth:`solution_in_place`'s tensors the last call,
        whose adjoint solve took ``adjoint_iters`` (``last_adjoint_iters``); None for a
        finite horizon's call made outside the module (backward induction, no warm start
        and no adjoint solve: what a call of the module leaves)."""
        self._backward = {} if adjoint_iters is None else {"adjoint_iters": adjoint_iters}

    def record(self, values: torch.Tensor, info: dict[str, Any]) -> None:
        """Keep a solve begun by :meth:`next_start`: its (S,) ``values`` (with warm starts)
        and its ``info``, whose ``"adjoint"`` (S,) and ``"adjoint_iters"`` are the backward
        pass's (filled in when it runs, or by the caller)."""
        # A new dict per call: a backward pass of an earlier graph cannot overwrite it.
        self._backward = info
        if self._warm:
            self._values.update(values.detach())

    def forward(self, reward: torch.Tensor) -> PlanningResult:
        values, info = self.next_start()
        result = soft_value_iteration(
            self.mdp,
            reward,
            temperature=self.temperature,
            tol=self.tol,
            max_iters=self.max_iters,
            values=values,
            gradient=self.gradient,
            accelerate=self.accelerate,
            solver=self.solver,
            info=info,
        )
        self.record(result.values, info)
        return result

    def _apply(self, fn: Any, recurse: bool = True) -> SoftValueIteration:
        super()._apply(fn, recurse)
        self._settle()  # (with the MDP as it was: the pending adjoint is in its dtype)
        self.mdp = self.mdp._map(fn)
        self._values.apply(fn)
        self._adjoints.apply(fn)
        return self

    def extra_repr(self) -> str:
        return (
            f"{self.mdp!r}, temperature={self.temperature}, gradient={self.gradient!r}, "
            f"solver={self.solver!r}"
        )
