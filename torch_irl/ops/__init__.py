"""The array operations every planner is made of, and the one rule that picks their backend.

Each op has a torch **reference** (``torch_irl.ops.reference``: the definition,
differentiable, any device) and a **compiled** twin with the same signature
(``torch_irl.ops.compiled``: fused, parallel Numba kernels on the CPU). The functions here
are what the package calls; each asks :func:`use_compiled` once and runs one of the two:

- ``expected_next`` (P v, a gather) and ``push`` (Pᵀ m, its transpose), ``q_backup``;
- ``soft_sweep`` (one soft Bellman backup and the norms of the stopping rule),
  ``soft_backup`` (the same with Q and log π: the outputs of a discounted solve),
  ``backward_induction`` (a finite horizon's H backups);
- ``occupancy_operator`` (the step u ↦ b + γ P_πᵀ u of the occupancy and adjoint solves)
  and ``finite_occupancy`` (the H-step forward recursion), the forward pass of Algorithm 1
  of Ziebart et al. (2008);
- ``log_softmax`` and ``log_softmax_backward`` (log π from Q, and its vector-Jacobian
  product), ``anderson_step`` (the work of an Anderson-accelerated step after its sweep);
- ``check_policy`` (``TabularMDP.check_policy`` with its row checks in one compiled pass);
- ``dense_soft_newton``: Newton's method on a small discounted soft Bellman equation in one
  compiled call. It has no torch twin: its definition is the loop of
  ``torch_irl.planning.newton.soft_newton``, which runs where this returns None;
- ``linear_maxent_step``: a whole step of MaxEnt IRL for a linear reward with Adam on such
  an MDP, or on a small finite-horizon one, in one compiled call
  (``torch_irl.trainers.fused``). Its definition is the
  trainer's step through the planner, autograd and ``torch.optim.Adam``, which runs where
  this returns None. ``linear_maxent_call`` binds it to its tensors for a run of steps
  (the checks and views made once, again when a tensor moves).

The rule (:func:`use_compiled`): an op runs compiled when the compiled backend is active
(Numba installed, ``TORCH_IRL_KERNELS=torch`` not set in the environment, not overridden by
:func:`backend`), its tensors are CPU tensors of one float dtype (the MDP's, for an op on
an MDP whose table int32 indices address), autograd need not see it (grad mode off or no
tensor requiring grad, unless the op is its own autograd Function), and it is large (or
small) enough where the op says so (:data:`ROW_KERNEL_MAX_WIDTH`). Otherwise the reference
runs.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
from collections.abc import Callable, Iterator
from typing import Literal

import numpy as np
import torch

from torch_irl.mdp import PROB_ATOL, TabularMDP
from torch_irl.ops import compiled, reference
from torch_irl.ops.compiled import DenseNewton, LinearMaxEntCall, LinearMaxEntStep
from torch_irl.ops.compiled.layout import fits
from torch_irl.ops.compiled.runtime import serial
from torch_irl.ops.reference import log_sum_exp, q_values, soft_values

__all__ = [
    "NEWTON_COMPILED_MAX_STATES",
    "ROW_KERNEL_MAX_WIDTH",
    "Backend",
    "OccupancyStep",
    "active_backend",
    "anderson_step",
    "backend",
    "backward_induction",
    "check_policy",
    "dense_soft_newton",
    "expected_next",
    "finite_occupancy",
    "linear_maxent_call",
    "linear_maxent_step",
    "log_softmax",
    "log_softmax_backward",
    "log_sum_exp",
    "occupancy_operator",
    "push",
    "q_backup",
    "soft_backup",
    "soft_sweep",
    "soft_values",
    "use_compiled",
]

Backend = Literal["reference", "compiled"]

#: ``dense_soft_newton`` runs compiled up to this many states: there its LU, written out,
#: costs less than the Python loop's calls of LAPACK's (a solve on a dense random table:
#: 0.27 against 0.51 ms at 64 states, 0.63 against 0.68 at 96, 1.18 against 0.92 at 128;
#: docs/performance.md).
NEWTON_COMPILED_MAX_STATES = 96
#: The log-softmax row kernels serve a last axis (actions) of at most this length.
ROW_KERNEL_MAX_WIDTH = 64

_FLOATS = (torch.float32, torch.float64)
_forced: contextvars.ContextVar[Backend | None] = contextvars.ContextVar(
    "torch_irl_ops_backend", default=None
)

#: One step of an occupancy solve: (b, u, out) ↦ (u', Σ|u' − u|, Σ|u'|).
OccupancyStep = Callable[
    [torch.Tensor, torch.Tensor, torch.Tensor | None], tuple[torch.Tensor, float, float]
]


def active_backend() -> Backend:
    """The backend in effect: the one :func:`backend` forces, else ``"reference"`` where
    ``TORCH_IRL_KERNELS=torch`` is set or Numba is missing, else ``"compiled"``."""
    forced = _forced.get()
    if forced is not None:
        return forced
    if os.environ.get("TORCH_IRL_KERNELS", "numba") == "torch" or not compiled.available():
        return "reference"
    return "compiled"


@contextlib.contextmanager
def backend(name: Backend) -> Iterator[None]:
    """Run the block with the ``name`` backend: ``"reference"`` (the torch ops everywhere)
    or ``"compiled"`` (the kernels wherever the rest of :func:`use_compiled` allows, whatever
    ``TORCH_IRL_KERNELS`` says). For tests and comparisons::

        with torch_irl.ops.backend("reference"):
            result = soft_value_iteration(mdp, reward)

    Raises:
        ValueError: an unknown name.
        RuntimeError: ``"compiled"`` without Numba installed.
    """
    if name not in ("reference", "compiled"):
        raise ValueError(f"backend must be 'reference' or 'compiled', got {name!r}")
    if name == "compiled" and not compiled.available():
        raise RuntimeError("the compiled backend needs Numba, which is not installed")
    token = _forced.set(name)
    try:
        yield
    finally:
        _forced.reset(token)


def use_compiled(
    *tensors: torch.Tensor,
    mdp: TabularMDP | None = None,
    autograd: bool = True,
    min_length: int = 0,
    max_width: int | None = None,
) -> bool:
    """The one rule: whether an op on ``tensors`` runs compiled rather than the reference.

    Args:
        tensors: the op's tensor arguments (the first one's sizes are the op's size).
        mdp: the MDP of an op on its table: its probabilities join the tensors, their
            dtype must be the MDP's, and int32 indices must address the table.
        autograd: the op is a plain computation that autograd must see where grad mode is
            on and a tensor requires grad (then the reference runs); False for an op that
            is its own autograd Function.
        min_length: the first tensor's length from which the compiled call pays.
        max_width: the largest last axis of the first tensor the kernels serve.

    Returns:
        True where every condition holds (see the module docstring).
    """
    first = tensors[0]  # (the cheap tests first: the rule runs on every sweep)
    if (min_length and len(first) < min_length) or (
        max_width is not None and first.shape[-1] > max_width
    ):
        return False
    if active_backend() != "compiled":
        return False
    if mdp is not None:
        if not fits(mdp):
            return False
        tensors = (*tensors, mdp.prob)
    dtype = tensors[-1].dtype  # the MDP's, where there is one
    if dtype not in _FLOATS:
        return False
    grad = autograd and torch.is_grad_enabled()
    return all(t.is_cpu and t.dtype == dtype and not (grad and t.requires_grad) for t in tensors)


def expected_next(mdp: TabularMDP, values: torch.Tensor) -> torch.Tensor:
    """(S, A) E[v(s') | s, a] = Σ_k P(k | s, a) v(next_state[s, a, k]) from (S,) values."""
    if use_compiled(values, mdp=mdp):
        return compiled.expected_next(mdp, values)
    return reference.expected_next(mdp, values)


def push(mdp: TabularMDP, mass: torch.Tensor) -> torch.Tensor:
    """(S,) out(s') = Σ_{s,a} m(s, a) P(s' | s, a) from (S, A) mass, the transpose of
    :func:`expected_next`."""
    if use_compiled(mass, mdp=mdp):
        return compiled.push(mdp, mass)
    return reference.push(mdp, mass)


def q_backup(mdp: TabularMDP, reward: torch.Tensor, next_values: torch.Tensor) -> torch.Tensor:
    """(S, A) Q = r + γ E[V(s')], −inf on disallowed actions, 0 on a terminal state's allowed
    ones, from an (S, A) reward and (S,) successor values (``reference.q_backup``, its
    gather by :func:`expected_next`)."""
    return q_values(mdp, reward, expected_next(mdp, next_values))


def soft_sweep(
    mdp: TabularMDP,
    reward: torch.Tensor,
    values: torch.Tensor,
    temperature: float,
    out: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float, float]:
    """(V', max|V' − V|, max|V'|) for one soft Bellman backup V' of (S,) values under an
    (S, A) reward (``reference.soft_sweep``); ``out``, an (S,) buffer the kernel writes."""
    if use_compiled(reward, values, mdp=mdp):
        return compiled.soft_sweep(mdp, reward, values, temperature, out)
    return reference.soft_sweep(mdp, reward, values, temperature, out)


def soft_backup(
    mdp: TabularMDP, reward: torch.Tensor, values: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(V, Q, log π) ((S,), (S, A), (S, A)) of one soft backup from (S,) values
    (``reference.soft_backup``)."""
    if use_compiled(reward, values, mdp=mdp):
        return compiled.soft_backup(mdp, reward, values, temperature)
    return reference.soft_backup(mdp, reward, values, temperature)


def backward_induction(
    mdp: TabularMDP, reward: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(V_t, Q_t, log π_t, π_t) ((H, S), (H, S, A), (H, S, A), (H, S, A)) of a finite
    horizon's H soft backups from V_H = 0 (``reference.backward_induction``)."""
    if use_compiled(reward, mdp=mdp):
        return compiled.backward_induction(mdp, reward, temperature)
    return reference.backward_induction(mdp, reward, temperature)


def finite_occupancy(
    mdp: TabularMDP,
    policy: torch.Tensor,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(Σ_t u_t (S,), Σ_t (π_t u_t + c_t) (S, A)): the H-step forward recursion with (H, S)
    state and optional (H, S, A) action sources, the policy (S, A) or (H, S, A)
    (``reference.finite_occupancy``)."""
    tensors = [policy, state_source] + ([] if action_source is None else [action_source])
    if use_compiled(*tensors, mdp=mdp):
        return compiled.finite_occupancy(mdp, policy, state_source, action_source)
    return reference.finite_occupancy(mdp, policy, state_source, action_source)


def occupancy_operator(mdp: TabularMDP, policy: torch.Tensor) -> OccupancyStep:
    """The step (b, u, out) ↦ (u', Σ|u' − u|, Σ|u'|), u' = b + γ P_πᵀ u (0 on terminal
    states), for one (S, A) policy zero on disallowed actions and terminal states
    (``reference.OccupancyOperator``); the compiled one forms the weights π·P once."""
    if use_compiled(policy, mdp=mdp):
        return compiled.OccupancyOperator(mdp, policy)
    return reference.OccupancyOperator(mdp, policy)


def log_softmax(x: torch.Tensor, temperature: float) -> torch.Tensor:
    """(..., A) log softmax(x/τ) over the last axis, differentiable
    (``reference.log_softmax``)."""
    if use_compiled(x, autograd=False, max_width=ROW_KERNEL_MAX_WIDTH):
        return compiled.log_softmax(x, temperature)
    return reference.log_softmax(x, temperature)


def log_softmax_backward(
    log_p: torch.Tensor, grad: torch.Tensor, temperature: float
) -> torch.Tensor:
    """(..., A) the vector-Jacobian product (g − softmax·Σg)/τ of y = log softmax(x/τ) at
    y = ``log_p`` (``reference.log_softmax_backward``)."""
    if use_compiled(log_p, autograd=False, max_width=ROW_KERNEL_MAX_WIDTH):
        return compiled.log_softmax_backward(log_p, grad, temperature)
    return reference.log_softmax_backward(log_p, grad, temperature)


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
    """(‖f‖₂, the next iterate) of one Anderson-accelerated step after a sweep, its
    history and ``state`` updated (``reference.anderson_step``)."""
    tensors = [image, x, residual, d_images, d_residuals, mixed, *(previous or ())]
    if use_compiled(*tensors):
        return compiled.anderson_step(
            image, x, previous, residual, d_images, d_residuals, gram, mixed, state
        )
    return reference.anderson_step(
        image, x, previous, residual, d_images, d_residuals, gram, mixed, state
    )


def check_policy(mdp: TabularMDP, policy: torch.Tensor) -> torch.Tensor:
    """``mdp.check_policy(policy)`` for an (S, A) or (H, S, A) policy, its row checks in one
    compiled pass where the rule allows (the tensor checks then run only on a failure, to
    name the offending row).

    Raises:
        TypeError, ValueError: as :meth:`TabularMDP.check_policy`.
    """

    def valid_rows(p: torch.Tensor) -> bool:
        return use_compiled(p, autograd=False) and compiled.valid_policy(mdp, p, PROB_ATOL)

    return mdp.check_policy(policy, valid_rows=valid_rows)


def dense_soft_newton(
    mdp: TabularMDP,
    reward: torch.Tensor,
    values: torch.Tensor,
    temperature: float,
    tol: float,
    max_iters: int,
    max_steps: int,
    patience: int,
) -> DenseNewton | None:
    """Newton's method (soft policy iteration) on V = T(V) in one compiled call, from (S,)
    ``values`` under an (S, A) reward, with the LU factors at the returned policy for the
    adjoint solve; None where the rule runs the reference instead, the loop of
    ``torch_irl.planning.newton.soft_newton`` (the definition; same iterates and stopping
    rule): a discount of 1, another dtype than float64, more than
    :data:`NEWTON_COMPILED_MAX_STATES` states, or :func:`use_compiled` saying no.

    Raises:
        ValueError: a finite horizon, or a reward or values of the wrong shape (the
            compiled loop reads them without bounds checks).
    """
    if mdp.horizon is not None:
        raise ValueError("Newton's method solves infinite-horizon problems (horizon None)")
    shapes = {"reward": (mdp.n_states, mdp.n_actions), "values": (mdp.n_states,)}
    for name, t in (("reward", reward), ("values", values)):
        if tuple(t.shape) != shapes[name]:
            raise ValueError(f"{name} must have shape {shapes[name]}, got {tuple(t.shape)}")
    if (
        mdp.discount >= 1
        or mdp.dtype != torch.float64
        or mdp.n_states > NEWTON_COMPILED_MAX_STATES
        or not use_compiled(reward, values, mdp=mdp, autograd=False)
    ):
        return None
    return compiled.dense_soft_newton(
        mdp, reward, values, temperature, tol, max_iters, max_steps, patience
    )


def linear_maxent_step(
    mdp: TabularMDP,
    features: torch.Tensor,
    params: tuple[torch.Tensor, torch.Tensor | None],
    grads: tuple[torch.Tensor, torch.Tensor | None],
    moments: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None],
    expert: torch.Tensor,
    solution: tuple[torch.Tensor, torch.Tensor] | None,
    planner: tuple[float, float, int, int, int],
    objective: tuple[float, float, float, float],
    adam: tuple[float, float, float, float, float, float, float],
) -> LinearMaxEntStep | None:
    """One step of MaxEnt IRL (``torch_irl.trainers.maxent``) for the linear state reward
    r = Φw (+ b) with Adam, in one compiled call: the reward, the soft planner, the
    visitation D, the gradient of the scaled dual Φᵀ(D − μ̃)/scale with the penalty's,
    clipping and one step of ``torch.optim.Adam``. The planner is, for a discounted MDP,
    Newton's method (the loop of :func:`dense_soft_newton`) from the warm start
    ``solution[0]``, with D = π·u and (I − γ P_π)ᵀ u = p₀ (``mdp.initial``); for a finite
    horizon H, the H soft backups from V_H = 0 (as :func:`backward_induction`) and the
    forward recursion from p₀ (as :func:`finite_occupancy`), on one thread.

    ``params`` (w, and b or None) and ``moments`` (Adam's exp_avg and exp_avg_sq of w, then
    of b) are updated in place, ``grads`` (tensors shaped as the parameters) receive the
    clipped gradient, and ``solution`` (two (S,) tensors; None for a finite horizon) the
    new V and u; ``planner`` is (τ, tol, max_iters, Newton's max steps, patience; a finite
    horizon reads τ only), ``objective`` (scale, λ₁, λ₂, the clipping norm or 0), ``adam``
    (1 − β1, β2, 1 − β2, lr/(1 − β1ᵗ), √(1 − β2ᵗ), eps, weight decay) for the step t being
    taken.

    Returns None, changing nothing, where the reference step runs instead: another dtype
    than float64, the rule of :func:`use_compiled`; for a discounted MDP, where
    :func:`dense_soft_newton` would not run compiled (a discount of 1, more than
    :data:`NEWTON_COMPILED_MAX_STATES` states); for a finite horizon, a table of
    ``compiled.runtime.SERIAL_MAX_ENTRIES`` (2¹⁵) entries S·A·K or more, whose kernels run
    on torch's threads (``runtime.set_threads``); for (S, A, F) features or a tensor
    written in place that is not contiguous; and where the step meets what the reference
    warns or raises about (a non-finite reward, loss, gradient or parameter, a solve that
    does not converge).

    Raises:
        ValueError: tensors of shapes that do not fit together (the kernel reads them
            without bounds checks), or a ``solution`` missing for a discounted MDP or given
            for a finite horizon.
    """
    if features.ndim != 2:  # ((S, A, F) features: the reference)
        return None
    _check_shapes(
        [("gradient", grads[0], (features.shape[-1],))]
        + ([] if params[1] is None else [("bias's gradient", grads[1], ())])
    )
    present = [g for g in grads if g is not None]
    if not all(g.is_contiguous() for g in present) or not use_compiled(
        features, *present, autograd=False
    ):
        return None
    call = linear_maxent_call(mdp, features, params, moments, expert, solution)
    return None if call is None else call(grads, planner, objective, adam)


def linear_maxent_call(
    mdp: TabularMDP,
    features: torch.Tensor,
    params: tuple[torch.Tensor, torch.Tensor | None],
    moments: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None],
    expert: torch.Tensor,
    solution: tuple[torch.Tensor, torch.Tensor] | None,
    cached: LinearMaxEntCall | None = None,
) -> LinearMaxEntCall | None:
    """:func:`linear_maxent_step` bound to its tensors, for a run of steps on them: the
    checks and the kernel's views are made once. ``call(grads, planner, objective, adam)``
    takes a step as :func:`linear_maxent_step` does, ``grads`` new contiguous float64 CPU
    tensors shaped as the parameters. ``cached``, a call this returned before, is returned
    again where the tensors are still the ones it was built for (``cached.serves``: the
    same MDP, and each tensor, the MDP's included, with its elements where and as they
    were) and the compiled backend is still active; otherwise the tensors are checked and a
    new call is built. A finite horizon's call keeps an (H, A, S) buffer for π_t.

    Returns None where :func:`linear_maxent_step` would, for a reason its tensors give.

    Raises:
        ValueError: as :func:`linear_maxent_step`.
    """
    if features.ndim != 2 or active_backend() != "compiled":
        return None
    if cached is not None and cached.serves(mdp, features, params, moments, expert, solution):
        return cached
    n, n_features = mdp.n_states, features.shape[-1]
    weight, bias = params
    named: list[tuple[str, torch.Tensor | None, tuple[int, ...]]]
    named = [("weight", weight, (n_features,)), ("exp_avg", moments[0], (n_features,))]
    named += [("exp_avg_sq", moments[1], (n_features,))]
    if mdp.horizon is not None:
        if solution is not None:
            raise ValueError("a finite horizon has no warm start: solution must be None")
    elif solution is None:
        raise ValueError("solution is missing (a discounted MDP's warm start, V and u)")
    else:
        named += [("values", solution[0], (n,)), ("adjoint", solution[1], (n,))]
    if bias is not None:
        if moments[2] is None or moments[3] is None:
            raise ValueError("the bias's moments are missing (the reward has a bias)")
        named += [("bias", bias, ()), ("bias's exp_avg", moments[2], ())]
        named += [("bias's exp_avg_sq", moments[3], ())]
    written = [t for _, t, _ in named if t is not None]
    _check_shapes([("features", features, (n, n_features)), ("expert", expert, (n,)), *named])
    planned = (
        serial(mdp.next_state.numel())
        if mdp.horizon is not None
        else mdp.discount < 1 and n <= NEWTON_COMPILED_MAX_STATES
    )
    if (
        not planned
        or mdp.dtype != torch.float64
        or not all(t.is_contiguous() for t in written)  # (written through views)
        or not use_compiled(features, expert, *written, mdp=mdp, autograd=False)
    ):
        return None
    return compiled.LinearMaxEntCall(mdp, features, params, moments, expert, solution)


def _check_shapes(named: list[tuple[str, torch.Tensor | None, tuple[int, ...]]]) -> None:
    """Raise ValueError naming the first (name, tensor, shape) whose tensor is missing or
    has another shape (the compiled step reads them without bounds checks)."""
    for name, t, shape in named:
        if t is None:
            raise ValueError(f"{name} is missing (the reward has a bias)")
        if tuple(t.shape) != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(t.shape)}")
