"""Newton's method for the soft Bellman equation: soft policy iteration.

The soft Bellman operator T(V)(s) = τ log Σ_a exp(Q(s, a)/τ), Q = r + γ P V, is smooth and
convex in V, with derivative γ P_π at V (π = softmax(Q/τ), the Boltzmann policy of V).
Newton's method (Newton-Kantorovich) on V = T(V),

    V ← V + (I − γ P_π)⁻¹ (T(V) − V),

is soft policy iteration: T(V) = r_π + τ H(π) + γ P_π V (r_π = Σ_a π r, H(π) = −Σ_a π log π),
so the new V solves (I − γ P_π) V = r_π + τ H(π) exactly: it is the soft value of π.
Policy iteration is Newton's method (Puterman & Brumelle 1979); Rust (1987, 2000) solves the
fixed point of his bus-engine model (dynamic discrete choice, NFXP) by contraction sweeps
followed by Newton-Kantorovich steps. For γ < 1 each iterate after the first is the soft value
of a policy, which the next policy improves on, so the values increase monotonically to the
fixed point from any start and converge quadratically near it: 5-15 steps whatever γ, where
sweeps need about log(1/tol)/(1 − γ).

**Stopping.** Every iterate V_k is checked as the sweeps are (``Stopping``): T(V_k) is a
plain backup, and the solver stops when γ/(1 − γ)·‖T(V_k) − V_k‖ ≤ tol·max(1, ‖T(V_k)‖),
returning T(V_k) with its Q and policy, so that ``tol`` is the accuracy of the result
whichever solver ran. For γ = 1 (a shortest path) ρ/(1 − ρ) is max_s N(s) − 1, with
N = (I − P_π)⁻¹ 1 the expected number of decisions until termination under π, from the same
factorisation: to first order T(V) − V* = −((I − P_π)⁻¹ − I)(T(V) − V), whose max norm is
at most (max N − 1)·‖T(V) − V‖ (an estimate, as the sweeps' estimated rate is); where
(max N − 1)·ε > tol no step can meet it in float64, and none is taken as meeting it. At the
dtype's resolution the rule may be out of reach (float32 at high γ): after
``NEWTON_PATIENCE`` steps there it stops with ``converged`` False and the sweeps' warning.

**Linear algebra.** The systems are solved directly, on the CPU and in float64 whatever the
MDP's dtype: a dense LU (LAPACK getrf/getrs) up to ``NEWTON_DENSE_MAX_STATES`` states, a
sparse LU (SuperLU, ``scipy.sparse.linalg.splu``, minimum-degree ordering of AᵀA + A,
diagonal pivots: I − γ P_π is diagonally dominant) above. The factorisation at the returned
policy serves the implicit backward pass: the adjoint (I − γ P_πᵀ) u = b is one solve with it
(:meth:`PolicySystem.solve_adjoint`). :func:`differentiable_adjoint` is the same backward
pass written with differentiable torch ops and a dense solve, for second derivatives.

A shortest path whose soft policy cannot be factorised (a state that never terminates) or
whose expected numbers of decisions the factorisation cannot resolve (``_expected_decisions``:
the iterates of a shortest path whose soft values are unbounded), or a solve that has not
converged in ``NEWTON_MAX_STEPS`` Newton steps, reports ``failed``; the caller then runs the
sweeps (``torch_irl.planning.soft``).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sparse
import scipy.sparse.linalg as sparse_linalg
import torch
from scipy.linalg import lapack

from torch_irl import ops
from torch_irl.mdp import TabularMDP
from torch_irl.planning.bellman import Stopping, policy_matrix
from torch_irl.planning.visitation import occupancy_source

__all__ = [
    "NEWTON_DENSE_MAX_STATES",
    "NEWTON_DENSE_MIN_SPARSE",
    "NEWTON_MAX_STEPS",
    "NEWTON_PATIENCE",
    "NEWTON_SWEEPS",
    "NewtonSolution",
    "PolicySystem",
    "check_solver_options",
    "differentiable_adjoint",
    "local_table",
    "newton_adjoint",
    "policy64",
    "soft_newton",
    "use_dense",
]

#: Largest S whose systems are factorised densely; sparse LU above ...
NEWTON_DENSE_MAX_STATES = 2048
#: ... and above this S already for a local table (``local_table``), whose sparse LU is cheap.
NEWTON_DENSE_MIN_SPARSE = 256
#: Newton steps after which the solve gives up (it needs 5-15 where it converges).
NEWTON_MAX_STEPS = 100
#: Newton steps at the dtype's resolution before the rule is declared out of reach.
NEWTON_PATIENCE = 3
#: Plain contraction sweeps before the first Newton step of a sparse solve, where a sweep
#: costs a fraction of a factorisation: they save one or two of the 9-11 steps on 10⁴-state
#: grids and chains. A dense solve starts at once: there a sweep costs as much as a
#: factorisation (docs/performance.md, the soft solvers).
NEWTON_SWEEPS = 10

Linear = Literal["auto", "dense", "sparse"]


# ------------------------------------------------------------------ the linear systems
@dataclass(frozen=True)
class _Pattern:
    """Where the entries of P_π go, for one MDP (cached on it): each (s, a, k) entry of the
    table adds π(a|s)·P(k|s, a) to the slot ``slot[s, a, k]`` of A = I − γ P_π, stored
    densely (column-major S²) or as CSC (``indptr``, ``indices``, with the diagonal in
    ``diag``) of the symmetrically permuted A[order][:, order] (``order`` None: as it is);
    entries into terminal states, and padding, go to a last slot that is dropped."""

    slot: np.ndarray  # (S·A·K,) int64
    n_slots: int
    dense: bool
    indptr: np.ndarray  # CSC (sparse only)
    indices: np.ndarray
    diag: np.ndarray  # (S,) slots of the diagonal
    order: np.ndarray | None = None


def _pattern(mdp: TabularMDP, dense: bool, order: np.ndarray | None = None) -> _Pattern:
    """The cached pattern, or (``order`` given) a new sparse one in that order, cached."""
    key = "_newton_dense" if dense else "_newton_sparse"
    cached: _Pattern | None = getattr(mdp, key, None)
    if cached is not None and order is None:
        return cached
    n, n_actions, n_succ = mdp.next_state.shape
    rows = np.repeat(np.arange(n, dtype=np.int64), n_actions * n_succ)
    cols = mdp.next_state.cpu().numpy().reshape(-1).astype(np.int64)
    terminal = mdp.terminal.cpu().numpy()
    drop = terminal[cols] | (mdp.prob.cpu().numpy().reshape(-1) == 0)
    diag_keys = np.arange(n, dtype=np.int64)
    if dense:
        # Column-major, so that LAPACK factorises the array's transpose view without a copy.
        slot = np.where(drop, n * n, cols * n + rows)
        empty = np.zeros(0, np.int64)
        pattern = _Pattern(slot, n * n + 1, True, empty, empty, diag_keys * (n + 1))
    else:
        if order is not None:  # entry (s, t) of A is entry (position of s, of t) of A[order]
            position = np.empty(n, dtype=np.int64)
            position[order] = diag_keys
            rows, cols = position[rows], position[cols]
        # Column-major keys of the entries and of the diagonal; their sorted union is CSC.
        keys = cols * n + rows
        kept = int((~drop).sum())
        unique, inverse = np.unique(
            np.concatenate([keys[~drop], diag_keys * (n + 1)]), return_inverse=True
        )
        slot = np.full(len(keys), len(unique), dtype=np.int64)
        slot[~drop] = inverse[:kept]
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(unique // n, minlength=n), out=indptr[1:])
        diag = inverse[kept:]
        indices = (unique % n).astype(np.int32)
        pattern = _Pattern(slot, len(unique) + 1, False, indptr, indices, diag, order)
    object.__setattr__(mdp, key, pattern)
    return pattern


class PolicySystem:
    """A factorisation of A = I − γ P_π for one policy π, on the CPU in float64.

    Rows and columns of terminal states are those of the identity (nothing is decided
    there, and mass that reaches them leaves), so a source that is 0 on terminal states has
    a solution that is 0 there. The sparse LU orders the unknowns by minimum degree on
    AᵀA + A once per MDP (the pattern of A is the same for every policy, since π > 0 on
    every allowed action), and factorises A in that order afterwards: the ordering is most
    of the cost of a chain's factorisation (docs/performance.md).

    Args:
        mdp: the MDP.
        policy: (S, A) float64 NumPy policy, 0 on disallowed actions and terminal states.
        dense: a dense LU (LAPACK) rather than a sparse one (SuperLU).

    Raises:
        ValueError: A is singular (a shortest-path policy that does not terminate from
            some state).
    """

    @classmethod
    def from_factors(cls, lu: np.ndarray, pivots: np.ndarray) -> PolicySystem:
        """A dense system from LU factors already made, in LAPACK's layout (``lu``
        column-major, ``pivots`` 0-based, as ``scipy.linalg.lapack.dgetrf`` returns them):
        those of ``torch_irl.ops.dense_soft_newton``."""
        system = cls.__new__(cls)
        system.dense, system.n_states, system._order = True, len(pivots), None
        system._lu = (lu, pivots)
        return system

    def __init__(self, mdp: TabularMDP, policy: np.ndarray, *, dense: bool) -> None:
        pattern = _pattern(mdp, dense)
        n = mdp.n_states
        self.dense = dense
        self.n_states = n
        self._lu: Any
        self._order = pattern.order
        entries = self._entries(mdp, pattern, policy)
        singular = ValueError("I − γP_π is singular: the policy does not terminate")
        if dense:
            lu, pivots, info = lapack.dgetrf(entries.reshape(n, n).T, overwrite_a=True)
            if info != 0 or not np.isfinite(lu).all():
                raise singular
            self._lu = (lu, pivots)
            return
        matrix = sparse.csc_matrix((entries, pattern.indices, pattern.indptr), shape=(n, n))
        # Diagonal pivots: A is diagonally dominant by rows (strictly for γ < 1).
        ordered = pattern.order is not None
        try:
            self._lu = sparse_linalg.splu(
                matrix,
                permc_spec="NATURAL" if ordered else "MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
        except RuntimeError as err:  # "Factor is exactly singular"
            raise singular from err
        if not ordered:  # the first factorisation: keep its ordering for the next ones
            _pattern(mdp, False, np.argsort(self._lu.perm_c))

    @staticmethod
    def _entries(mdp: TabularMDP, pattern: _Pattern, policy: np.ndarray) -> np.ndarray:
        prob = _cpu64(mdp.prob).reshape(-1)
        weight = (policy[:, :, None] * prob.reshape((*policy.shape, -1))).reshape(-1)
        counts = np.bincount(pattern.slot, weight, minlength=pattern.n_slots)
        entries: np.ndarray = -mdp.discount * counts[:-1]
        entries[pattern.diag] += 1.0
        return entries

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x with (I − γ P_π) x = b, for an (S,) float64 b."""
        return self._solve(b, transpose=False)

    def solve_adjoint(self, b: np.ndarray) -> np.ndarray:
        """x with (I − γ P_π)ᵀ x = b, for an (S,) float64 b (the adjoint, or visitation)."""
        return self._solve(b, transpose=True)

    def _solve(self, b: np.ndarray, *, transpose: bool) -> np.ndarray:
        if self.dense:
            lu, pivots = self._lu
            x, _ = lapack.dgetrs(lu, pivots, b, trans=1 if transpose else 0)
            return np.asarray(x)
        order = self._order
        trans = "T" if transpose else "N"
        if order is None:
            return np.asarray(self._lu.solve(b, trans=trans))
        x = np.empty_like(b)
        x[order] = self._lu.solve(b[order], trans=trans)  # A[order][:, order] y = b[order]
        return x


def _cpu64(t: torch.Tensor) -> np.ndarray:
    """A float64 NumPy view (or copy) of a tensor."""
    return t.detach().to(device="cpu", dtype=torch.float64).numpy()


def _expected_decisions(system: PolicySystem, live: np.ndarray) -> float | None:
    """max_s N(s), N = (I − P_π)⁻¹ 1 the expected number of decisions until termination
    under π (a shortest path, γ = 1), from the factorisation; None where it cannot be
    trusted: N not finite, below 1/2 at a live state (N = 1 + P_π N ≥ 1 there, so such a
    solve is rounding noise), or so large that I − P_π is singular to float64's working
    precision (N·ε ≥ 1, where 1 − 1/N rounds to 1). That is a policy that practically never
    terminates, as the soft policy of a shortest path whose values are unbounded becomes
    when its iterates grow: their solves then come out as noise, and a rate taken from them
    could certify a point that is not a fixed point."""
    n = system.solve(live.astype(np.float64))[live]
    if n.size == 0:
        return 1.0
    if not (np.isfinite(n).all() and n.min() >= 0.5 and n.max() * np.finfo(np.float64).eps < 1):
        return None
    return max(1.0, float(n.max()))


def local_table(mdp: TabularMDP) -> bool:
    """Whether a sparse LU of I − γP_π is cheap: in a sample of states, at most 1% of the
    entries reach a successor farther than √S + 1 states in index order, or those that do
    reach at most ``_HUBS`` distinct states (a grid's rows or a chain, perhaps with a reset
    such as the bus engine's replacement, fill in little; a table of successors spread over
    all states, a random MDP, fills it in to dense). Cached on the MDP."""
    cached: bool | None = getattr(mdp, "_local_table", None)
    if cached is not None:
        return cached
    n = mdp.n_states
    rows = torch.arange(0, n, max(1, n // 4096), device=mdp.device)
    live = mdp.prob[rows] > 0
    far = live & ((mdp.next_state[rows] - rows[:, None, None]).abs() > math.isqrt(n) + 1)
    hubs = mdp.next_state[rows][far].unique().numel()
    local = bool(far.sum() * 100 <= live.sum()) or hubs <= _HUBS
    object.__setattr__(mdp, "_local_table", local)
    return local


#: Distinct far successors that still count as a local table (see local_table).
_HUBS = 64


def use_dense(mdp: TabularMDP, linear: Linear = "auto") -> bool:
    """Whether ``linear`` means a dense LU for this MDP: ``"auto"`` is dense up to
    ``NEWTON_DENSE_MIN_SPARSE`` states, and up to ``NEWTON_DENSE_MAX_STATES`` for a table
    that is not local (whose sparse LU would fill in); sparse above.

    Raises:
        ValueError: an unknown ``linear``.
    """
    if linear not in ("auto", "dense", "sparse"):
        raise ValueError(f"linear must be 'auto', 'dense' or 'sparse', got {linear!r}")
    if linear != "auto":
        return linear == "dense"
    n = mdp.n_states
    return n <= NEWTON_DENSE_MIN_SPARSE or (n <= NEWTON_DENSE_MAX_STATES and not local_table(mdp))


def policy64(mdp: TabularMDP, log_pi: torch.Tensor) -> np.ndarray:
    """π as float64 NumPy, 0 on disallowed actions and terminal states."""
    pi = np.exp(_cpu64(log_pi))
    if mdp.has_terminal or mdp.has_disallowed:
        pi = np.where(mdp.decides.cpu().numpy(), pi, 0.0)
    return pi


# ------------------------------------------------------------------------- the solver
@dataclass(frozen=True)
class NewtonSolution:
    """What :func:`soft_newton` returns.

    Attributes:
        values: (S,) V = T(V_k), the backup of the last iterate.
        q_values: (S, A) Q of the last iterate (−inf on disallowed actions).
        log_policy: (S, A) log π = (Q − V)/τ.
        n_iters: backups performed: the sweeps and one per Newton iterate.
        newton_steps: linear solves (Newton steps) performed.
        converged: whether the stopping rule was met.
        failed: Newton's method gave up (a singular system, a non-finite step, or
            ``NEWTON_MAX_STEPS`` steps); the caller should fall back to the sweeps.
        system: the factorisation at the returned policy where one was made (always for
            γ = 1), else None.
        dense: whether the systems were factorised densely.
    """

    values: torch.Tensor
    q_values: torch.Tensor
    log_policy: torch.Tensor
    n_iters: int
    newton_steps: int
    converged: bool
    failed: bool
    system: PolicySystem | None
    dense: bool


def soft_newton(
    mdp: TabularMDP,
    reward: torch.Tensor,
    *,
    temperature: float,
    tol: float,
    max_iters: int,
    values: torch.Tensor,
    sweeps: int | None = None,
    linear: Linear = "auto",
) -> NewtonSolution:
    """Solve V = T(V) by ``sweeps`` plain sweeps, then Newton steps (soft policy iteration).

    Args:
        mdp: an infinite-horizon MDP (γ < 1, or γ = 1 with terminal states).
        reward: (S, A) reward (detached here).
        temperature: τ > 0.
        tol: the stopping rule's relative accuracy (``Stopping``), > 0.
        max_iters: most backups (sweeps and Newton iterates together), ≥ 1.
        values: (S,) first iterate (0 on terminal states).
        sweeps: plain contraction sweeps before the first Newton step (None:
            ``NEWTON_SWEEPS`` for a sparse LU, none for a dense one).
        linear: ``"dense"`` or ``"sparse"`` LU, or ``"auto"`` (:func:`use_dense`).

    Returns:
        A :class:`NewtonSolution`.

    Raises:
        ValueError: a finite horizon, a non-positive or non-finite ``tol``, ``max_iters``
            or ``sweeps`` out of range, an unknown ``linear``.
    """
    if mdp.horizon is not None:
        raise ValueError("Newton's method solves infinite-horizon problems (horizon None)")
    check_solver_options(tol, max_iters)
    dense = use_dense(mdp, linear)
    if sweeps is None:
        sweeps = 0 if dense else NEWTON_SWEEPS
    if isinstance(sweeps, bool) or not isinstance(sweeps, int) or sweeps < 0:
        raise ValueError(f"sweeps must be an int >= 0, got {sweeps!r}")
    reward = reward.detach().contiguous()
    rule = Stopping(mdp, tol, what="soft value iteration (Newton)", patience=NEWTON_PATIENCE)
    if dense and sweeps == 0:
        fast = ops.dense_soft_newton(
            mdp, reward, values, temperature, tol, max_iters, NEWTON_MAX_STEPS, NEWTON_PATIENCE
        )
        if fast is not None:
            return _compiled_solution(mdp, fast, rule)
    v = values
    n = min(sweeps, max_iters - 1)  # (the last backup is a check)
    for _ in range(n):
        v, _, _ = ops.soft_sweep(mdp, reward, v, temperature)
    steps = 0
    failed = False
    live = ~mdp.terminal.cpu().numpy()
    while True:
        n += 1
        image, q, log_pi = ops.soft_backup(mdp, reward, v, temperature)
        step = image - v
        delta, size = float(step.abs().max()), float(image.abs().max())
        system: PolicySystem | None = None
        rate = None
        if mdp.discount == 1:  # the rate comes from the factorisation
            try:
                system = PolicySystem(mdp, policy64(mdp, log_pi), dense=dense)
            except ValueError:
                failed = True
                break
            decisions = _expected_decisions(system, live)
            if decisions is None:
                failed = True
                break
            rate = 1 - 1 / decisions
        if rule.observe(delta, size, rate=rate) or n >= max_iters:
            break
        if steps == NEWTON_MAX_STEPS:
            failed = True
            break
        if system is None:
            system = PolicySystem(mdp, policy64(mdp, log_pi), dense=dense)
        correction = system.solve(_cpu64(step))
        steps += 1
        if not np.isfinite(correction).all():
            failed = True
            break
        v = v + torch.from_numpy(correction).to(device=v.device, dtype=v.dtype)
    converged = rule.converged and not failed
    return NewtonSolution(image, q, log_pi, n, steps, converged, failed, system, dense)


def _compiled_solution(mdp: TabularMDP, fast: ops.DenseNewton, rule: Stopping) -> NewtonSolution:
    """The :class:`NewtonSolution` of ``ops.dense_soft_newton``'s loop (the warning of a
    solve stopped at the resolution is the rule's)."""
    if fast.status == "stalled":
        rule.warn_resolution(fast.delta, max(1.0, fast.size), mdp.discount)
    failed = fast.status == "failed"
    system = None
    if fast.lu is not None and fast.pivots is not None:
        system = PolicySystem.from_factors(fast.lu, fast.pivots)
    return NewtonSolution(
        fast.values,
        fast.q_values,
        fast.log_policy,
        fast.n_iters,
        fast.newton_steps,
        fast.status == "converged",
        failed,
        system,
        True,
    )


def check_solver_options(tol: float, max_iters: int) -> None:
    """Refuse a tolerance that is not a positive finite number and ``max_iters`` < 1.

    Raises:
        TypeError: ``tol`` is not a number or ``max_iters`` not an int.
        ValueError: ``tol`` ≤ 0 or not finite; ``max_iters`` < 1.
    """
    if isinstance(tol, bool) or not isinstance(tol, numbers.Real):
        raise TypeError(f"tol must be a float, got {type(tol).__name__}")
    if not (tol > 0 and math.isfinite(tol)):
        raise ValueError(f"tol must be positive and finite, got {tol}")
    if isinstance(max_iters, bool) or not isinstance(max_iters, numbers.Integral):
        raise TypeError(f"max_iters must be an int, got {type(max_iters).__name__}")
    if max_iters < 1:
        raise ValueError(f"max_iters must be >= 1, got {max_iters}")


# ------------------------------------------------------------------- the backward pass
def newton_adjoint(
    mdp: TabularMDP,
    system: PolicySystem,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None = None,
) -> torch.Tensor:
    """Solve u = b + γ P_πᵀ u, b = state_source + γ Pᵀ action_source, with a factorisation:
    what ``discounted_occupancy`` computes by iteration, in one solve.

    Args:
        mdp: the MDP.
        system: the factorisation of I − γ P_π for the policy.
        state_source: (S,) mass injected at the states.
        action_source: optional (S, A) mass injected at the state-action pairs.

    Returns:
        (S,) u in the sources' dtype and device, 0 on terminal states.
    """
    b = occupancy_source(mdp, state_source, action_source)
    u = system.solve_adjoint(_cpu64(b))
    return torch.from_numpy(u).to(device=b.device, dtype=b.dtype)


def differentiable_adjoint(
    mdp: TabularMDP,
    log_pi: torch.Tensor,
    temperature: float,
    grad_v: torch.Tensor | None,
    grad_q: torch.Tensor | None,
    grad_log_pi: torch.Tensor | None,
) -> torch.Tensor:
    """The reward's cotangent at the fixed point, r̄ = Q̄ + π·u with
    (I − γ P_πᵀ) u = V̄ + γ Pᵀ Q̄, written with differentiable torch ops (a dense solve), so
    that autograd can differentiate the backward pass itself (``create_graph=True``).

    ``log_pi`` is the fixed point's own output: differentiating through it goes back
    through the planner, which is what makes the second derivative exact.

    Args:
        mdp: the MDP.
        log_pi: (S, A) log π at the fixed point (−inf on disallowed actions).
        temperature: τ.
        grad_v, grad_q, grad_log_pi: the cotangents of V, Q and log π (None: zero).

    Returns:
        (S, A) the cotangent of the reward.
    """
    decides = mdp.decides
    zeros = torch.zeros_like(log_pi)
    pi_all = torch.where(torch.isfinite(log_pi), log_pi, zeros).exp()
    pi_all = torch.where(torch.isfinite(log_pi), pi_all, zeros)
    q_bar = zeros if grad_q is None else grad_q
    if grad_log_pi is not None:
        g = torch.where(torch.isfinite(log_pi), grad_log_pi, zeros)
        q_bar = q_bar + (g - pi_all * g.sum(-1, keepdim=True)) / temperature
    q_bar = torch.where(decides, q_bar, zeros)
    pi = torch.where(decides, pi_all, zeros)
    v_bar = zeros[:, 0] if grad_v is None else grad_v
    b = occupancy_source(mdp, v_bar, q_bar)
    eye = torch.eye(mdp.n_states, dtype=log_pi.dtype, device=log_pi.device)
    system = eye - mdp.discount * policy_matrix(mdp, pi)
    u = torch.linalg.solve(system.T, b)
    return q_bar + pi * u[:, None]
