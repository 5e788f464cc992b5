"""The compiled backend: each op of ``torch_irl.ops.reference`` as a fused CPU kernel.

The functions here take and return what their namesakes in ``torch_irl.ops.reference``
do, and compute the same values (to a few ulp: they sum in another order); they do not
check whether they apply. ``torch_irl.ops`` decides that, by one rule (CPU tensors of the
MDP's float dtype, Numba installed, autograd not needing to see the op, sizes; see
``torch_irl.ops.use_compiled``), and calls these or the reference.

A kernel reads zero-copy NumPy views of the tensors and writes into the outputs' views; the
table is read through the kernels' copy of it (``torch_irl.ops.compiled.layout``), built
once per MDP. Compiled by Numba on first use (a few seconds once, then cached on disk).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torch_irl.ops.compiled import dense, kernels
from torch_irl.ops.compiled.layout import Layout, axis, layout_of
from torch_irl.ops.compiled.runtime import (
    as_numpy,
    available,
    chunk_size,
    scalar_type,
    serial,
    set_threads,
)

if TYPE_CHECKING:
    from torch_irl.mdp import TabularMDP

__all__ = [
    "DenseNewton",
    "LinearMaxEntCall",
    "LinearMaxEntStep",
    "OccupancyOperator",
    "anderson_step",
    "available",
    "backward_induction",
    "dense_soft_newton",
    "expected_next",
    "finite_occupancy",
    "log_softmax",
    "log_softmax_backward",
    "push",
    "soft_backup",
    "soft_sweep",
    "valid_policy",
]


def expected_next(mdp: TabularMDP, values: torch.Tensor) -> torch.Tensor:
    """(S, A) E[v(s') | s, a] from (S,) values, as ``reference.expected_next``."""
    table = layout_of(mdp)
    out = torch.empty(mdp.n_states, mdp.n_actions, dtype=values.dtype)
    set_threads(mdp.next_state.numel())
    kernels._expected_next(table.chunk, table.forward, as_numpy(values), out.numpy().reshape(-1))
    return out


def push(mdp: TabularMDP, mass: torch.Tensor) -> torch.Tensor:
    """(S,) Σ_{s,a} m(s, a) P(s' | s, a) from (S, A) mass, as ``reference.push``: a gather
    through the transposed table, no atomics."""
    table = layout_of(mdp)
    out = torch.empty(mdp.n_states, dtype=mass.dtype)
    set_threads(mdp.next_state.numel())
    kernels._push(
        table.chunk,
        table.incoming(table.src_pair, table.prob_t),
        as_numpy(mass).reshape(-1),
        out.numpy(),
    )
    return out


def soft_sweep(
    mdp: TabularMDP,
    reward: torch.Tensor,
    values: torch.Tensor,
    temperature: float,
    out: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float, float]:
    """One soft Bellman backup fused with the two max norms of the stopping rule, as
    ``reference.soft_sweep``; V' is written to ``out`` where given."""
    table = layout_of(mdp)
    if mdp.has_disallowed:
        reward = reward.masked_fill(~mdp.allowed, float("-inf"))
    if out is None:
        out = torch.empty(mdp.n_states, dtype=mdp.dtype)
    scalar = scalar_type(mdp.dtype)
    set_threads(mdp.next_state.numel())
    delta, size = kernels._soft_sweep(
        table.chunk,
        table.actions,
        table.forward,
        as_numpy(reward),
        as_numpy(values),
        scalar(mdp.discount),
        scalar(temperature),
        scalar(1 / temperature),
        table.term_ptr,
        table.term_idx,
        out.numpy(),
    )
    return out, float(delta), float(size)


def backward_induction(
    mdp: TabularMDP, reward: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """A finite horizon's H soft backups from V_H = 0 in one call, as
    ``reference.backward_induction`` (π from the exponentials the backups take)."""
    assert mdp.horizon is not None  # (the dispatch checks)
    return _backups(
        mdp,
        reward,
        temperature,
        mdp.horizon,
        torch.zeros(mdp.n_states, dtype=mdp.dtype),
        policy=True,
    )


def soft_backup(
    mdp: TabularMDP, reward: torch.Tensor, values: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One soft backup from ``values`` with its Q and log π in one pass, as
    ``reference.soft_backup``."""
    v, q, log_pi, _ = _backups(mdp, reward, temperature, 1, values, policy=False)
    return v[0], q[0], log_pi[0]


def _backups(
    mdp: TabularMDP,
    reward: torch.Tensor,
    temperature: float,
    horizon: int,
    last: torch.Tensor,
    policy: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``horizon`` soft backups from V = ``last``: (V_t, Q_t, log π_t, π_t) for
    t = H−1..0 (π_t with no rows unless ``policy``)."""
    table = layout_of(mdp)
    r = reward.detach()
    if mdp.has_disallowed:
        r = r.masked_fill(~mdp.allowed, float("-inf"))
    values = torch.empty(horizon, mdp.n_states, dtype=mdp.dtype)
    q = torch.empty(horizon, mdp.n_states, mdp.n_actions, dtype=mdp.dtype)
    log_pi = torch.empty_like(q)
    pi = torch.empty_like(q) if policy else q.new_empty(0, mdp.n_states, mdp.n_actions)
    scalar = scalar_type(mdp.dtype)
    set_threads(mdp.next_state.numel())
    kernels._backward_induction(
        table.chunk,
        table.actions,
        table.forward,
        as_numpy(r),
        scalar(mdp.discount),
        scalar(temperature),
        scalar(1 / temperature),
        table.term_ptr,
        table.term_idx,
        as_numpy(last),
        values.numpy(),
        q.numpy(),
        log_pi.numpy(),
        pi.numpy(),
    )
    return values, q, log_pi, pi


def finite_occupancy(
    mdp: TabularMDP,
    policy: torch.Tensor,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The finite-horizon forward recursion in one call, as ``reference.finite_occupancy``.
    A table small enough for one thread (``runtime.serial``), by rows, pushes
    the mass forward through its rows; a larger one gathers it through the transposed
    table, in parallel."""
    table = layout_of(mdp)
    pi = policy if policy.ndim == 3 else policy[None]
    c = (
        np.zeros((0, mdp.n_states, mdp.n_actions), dtype=table.prob_t.dtype)
        if action_source is None
        else as_numpy(action_source)
    )
    states = torch.zeros(mdp.n_states, dtype=mdp.dtype)
    pairs = torch.zeros(mdp.n_states, mdp.n_actions, dtype=mdp.dtype)
    scalar = scalar_type(mdp.dtype)
    sources = (as_numpy(pi), as_numpy(state_source), c, scalar(mdp.discount), scalar(0))
    if serial(mdp.next_state.numel()) and not table.blocked:
        kernels._finite_occupancy_rows(
            table.actions, table.forward, *sources, table.terminal, states.numpy(), pairs.numpy()
        )
        return states, pairs
    set_threads(mdp.next_state.numel())
    kernels._finite_occupancy(
        table.chunk,
        table.actions,
        table.incoming(table.src_pair, table.prob_t),
        *sources,
        table.terminal,
        states.numpy(),
        pairs.numpy(),
    )
    return states, pairs


class _LogSoftmax(torch.autograd.Function):
    """log softmax(x/τ) over the last axis, with its backward pass, as row kernels."""

    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, temperature: float) -> torch.Tensor:
        rows = x.detach().reshape(-1, x.shape[-1]).contiguous()
        out = torch.empty_like(rows)
        scalar = scalar_type(x.dtype)
        set_threads(rows.numel())
        kernels._log_softmax_rows(
            chunk_size(len(rows)), rows.numpy(), scalar(1 / temperature), scalar(0), out.numpy()
        )
        out = out.reshape(x.shape)
        ctx.temperature = temperature
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (y,) = ctx.saved_tensors
        return log_softmax_backward(y, grad, ctx.temperature), None


def log_softmax(x: torch.Tensor, temperature: float) -> torch.Tensor:
    """log softmax(x/τ) over the last axis, differentiable (its own autograd Function), as
    ``reference.log_softmax``."""
    out: torch.Tensor = _LogSoftmax.apply(x, temperature)
    return out


def log_softmax_backward(
    log_p: torch.Tensor, grad: torch.Tensor, temperature: float
) -> torch.Tensor:
    """The vector-Jacobian product of y = log softmax(x/τ) at y, as
    ``reference.log_softmax_backward``."""
    rows = log_p.reshape(-1, log_p.shape[-1])
    g = grad.reshape(rows.shape).contiguous()
    out = torch.empty_like(rows)
    scalar = scalar_type(log_p.dtype)
    set_threads(rows.numel())
    kernels._log_softmax_grad(
        chunk_size(len(rows)),
        rows.numpy(),
        g.numpy(),
        scalar(1 / temperature),
        scalar(0),
        out.numpy(),
    )
    return out.reshape(log_p.shape)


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
    """One step of Anderson acceleration, as ``reference.anderson_step``: in one call on one
    thread where the history is small (:func:`serial` of its m·S entries); else the vector
    work in one parallel pass over each chunk of states (sums in float64), the small solve
    compiled, and the mix one ``torch.addmv``."""
    n, memory = len(image), len(d_images)
    image_now = as_numpy(image)
    before = np.zeros(0, image_now.dtype)
    image_before, f_before = (before, before) if previous is None else map(as_numpy, previous)
    if previous is None:  # (a first step starts a history)
        state[0] = state[1] = 0.0
    vectors = (
        image_now,
        as_numpy(x),
        image_before,
        f_before,
        residual.numpy(),
        d_images.numpy(),
        d_residuals.numpy(),
    )
    if serial(n * memory):
        norm, used = kernels._anderson_step(*vectors, gram, mixed.numpy(), state, previous is None)
        return float(norm), mixed if used else image
    rows = 0 if previous is None else min(int(state[0]) + 1, memory)
    set_threads(n * memory)  # (the rule the serial call above asked)
    norm, row, rhs = kernels._anderson_differences(chunk_size(n), *vectors, int(state[1]), rows)
    coef = np.empty(memory)
    used = kernels._anderson_coefficients(gram, row, rhs, norm, rows, state, coef)
    if not used:
        return float(norm), image
    weights = torch.from_numpy(coef[:used]).to(image.dtype)
    return float(norm), torch.addmv(image, d_images[:used].T, weights, alpha=-1, out=mixed)


@dataclass(frozen=True)
class DenseNewton:
    """What :func:`dense_soft_newton` returns.

    Attributes:
        values, q_values, log_policy: (S,), (S, A), (S, A) tensors of the last backup.
        status: ``"converged"``, ``"stalled"`` (the steps stayed at the dtype's resolution
            for ``patience`` steps), ``"out_of_iters"`` (``max_iters`` backups) or
            ``"failed"`` (a singular system, a non-finite step, ``max_steps`` steps).
        n_iters: backups performed (one per Newton iterate).
        newton_steps: linear solves performed.
        delta, size: max|T(V) − V| and max|T(V)| of the last backup.
        lu, pivots: the LU factors of I − γ P_π at the returned policy in LAPACK's layout
            (``lu`` column-major, ``pivots`` 0-based int32, as ``scipy.linalg.lapack.dgetrf``
            returns them), or None where the solve failed.
    """

    values: torch.Tensor
    q_values: torch.Tensor
    log_policy: torch.Tensor
    status: str
    n_iters: int
    newton_steps: int
    delta: float
    size: float
    lu: np.ndarray | None
    pivots: np.ndarray | None


_EPS64 = float(np.finfo(np.float64).eps)
_STATUS = {
    dense.CONVERGED: "converged",
    dense.STALLED: "stalled",
    dense.OUT_OF_ITERS: "out_of_iters",
    dense.FAILED: "failed",
}


def dense_soft_newton(
    mdp: TabularMDP,
    reward: torch.Tensor,
    values: torch.Tensor,
    temperature: float,
    tol: float,
    max_iters: int,
    max_steps: int,
    patience: int,
) -> DenseNewton:
    """Newton's method on V = T(V) for a discounted float64 MDP in one call: the loop of
    ``torch_irl.planning.newton.soft_newton`` with a dense LU and no sweeps first, from the
    (S,) ``values`` (0 on terminal states), stopping by ``planning.bellman.Stopping``'s rule
    with ``patience`` steps at the resolution."""
    n = mdp.n_states
    r = reward.detach()
    if mdp.has_disallowed:
        r = r.masked_fill(~mdp.allowed, float("-inf"))
    v = values.detach().numpy().copy()  # (the kernel overwrites it with the iterates)
    image = torch.empty(n, dtype=torch.float64)
    q = torch.empty(n, mdp.n_actions, dtype=torch.float64)
    log_pi = torch.empty_like(q)
    lu = np.empty((n, n))
    pivots = np.empty(n, dtype=np.int32)
    stats = np.empty(6)
    dense._soft_newton(
        mdp.next_state.numpy(),
        mdp.prob.numpy(),
        as_numpy(r),
        mdp.terminal.numpy(),
        float(mdp.discount),
        float(temperature),
        float(tol),
        _EPS64,
        int(max_iters),
        int(max_steps),
        int(patience),
        v,
        image.numpy(),
        q.numpy(),
        log_pi.numpy(),
        lu,
        pivots,
        stats,
    )
    factored = bool(stats[5])
    return DenseNewton(
        image,
        q,
        log_pi,
        _STATUS[int(stats[0])],
        int(stats[1]),
        int(stats[2]),
        float(stats[3]),
        float(stats[4]),
        lu.T if factored else None,  # (lu[j, i] = A[i, j]: its transpose is column-major A)
        pivots if factored else None,
    )


@dataclass(frozen=True)
class LinearMaxEntStep:
    """What ``torch_irl.ops.linear_maxent_step`` (a :class:`LinearMaxEntCall`) reports of a
    step it took (the parameters, their gradients, Adam's moments and, for a discounted
    MDP, the solution are written in place).

    Attributes:
        n_iters, newton_steps: the solve's backups and Newton steps (a finite horizon: H
            and 0).
        objective: the dual r·μ̃ − p₀·V at the reward before the step.
        loss: −objective / scale + the penalty.
        grad_norm: the gradient's norm before clipping.
        gap_l1, gap_linf: ‖μ̃ − D‖₁ and ‖μ̃ − D‖∞.
        reward_range: max r − min r.
    """

    n_iters: int
    newton_steps: int
    objective: float
    loss: float
    grad_norm: float
    gap_l1: float
    gap_linf: float
    reward_range: float


_NO_BIAS = np.zeros(0)

Tensors = tuple[torch.Tensor | None, ...]


def _storage(tensors: Tensors) -> tuple[Any, ...]:
    """Where and how each tensor's elements lie: (address, dtype, device, shape, strides),
    None for None."""
    return tuple(
        None if t is None else (t.data_ptr(), t.dtype, t.device, t.shape, t.stride())
        for t in tensors
    )


def _bound(
    mdp: TabularMDP,
    features: torch.Tensor,
    params: tuple[torch.Tensor, torch.Tensor | None],
    moments: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None],
    expert: torch.Tensor,
    solution: tuple[torch.Tensor, torch.Tensor] | None,
) -> Tensors:
    """Every tensor the compiled MaxEnt step reads or writes, the MDP's included."""
    table = (mdp.next_state, mdp.prob, mdp.terminal, mdp.allowed, mdp.initial)
    return (features, *params, *moments, expert, *(solution or (None, None)), *table)


def _vector(t: torch.Tensor | None) -> np.ndarray:
    """The kernel's view of a parameter-shaped tensor: a 0-d bias as a 1-vector, no bias
    as an empty one."""
    if t is None:
        return _NO_BIAS
    return (t.view(1) if t.ndim == 0 else t).detach().numpy()


class LinearMaxEntCall:
    """The compiled MaxEnt step bound to its tensors (``torch_irl.ops.linear_maxent_call``
    checks them and builds it): the kernel's views of the MDP, the features, the expert
    visitation, the parameters, Adam's moments and the solution are taken once, so that a
    run of steps on the same tensors pays per step only for its numbers and gradients. A
    discounted MDP's step runs Newton's method from the warm start; a finite horizon's, its
    H backups and forward recursion, into an (H, A, S) buffer for π_t that the call keeps.

    Args:
        mdp: the MDP.
        features: (S, F) Φ.
        params: (w, and b or None).
        moments: Adam's exp_avg and exp_avg_sq of w, then of b (None without a bias).
        expert: (S,) μ̃.
        solution: the two (S,) tensors of the warm start, V and u, written in place (None
            for a finite horizon, which needs none).
    """

    def __init__(
        self,
        mdp: TabularMDP,
        features: torch.Tensor,
        params: tuple[torch.Tensor, torch.Tensor | None],
        moments: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None],
        expert: torch.Tensor,
        solution: tuple[torch.Tensor, torch.Tensor] | None,
    ) -> None:
        weight, bias = params
        m_w, v_w, m_b, v_b = moments
        self._mdp = mdp
        self._finite = None
        if mdp.horizon is not None:
            self._finite = (
                axis(mdp, mdp.n_actions),
                axis(mdp, mdp.next_state.shape[-1]),
                np.empty((mdp.horizon, mdp.n_actions, mdp.n_states)),
            )
        warm = (None, None) if solution is None else (solution[0].numpy(), solution[1].numpy())
        self._storage = _storage(_bound(mdp, features, params, moments, expert, solution))
        self._shapes = (weight.shape, None if bias is None else bias.shape)
        self._views = (
            mdp.next_state.numpy(),
            mdp.prob.numpy(),
            mdp.terminal.numpy(),
            mdp.allowed.numpy(),
            float(mdp.discount),
            *warm,
            features.detach().numpy(),  # (any strides: a view, never a stale copy)
            _vector(weight),
            _vector(bias),
            expert.detach().numpy(),
            mdp.initial.numpy(),
            _vector(m_w),
            _vector(v_w),
            _vector(m_b),
            _vector(v_b),
        )

    def serves(
        self,
        mdp: TabularMDP,
        features: torch.Tensor,
        params: tuple[torch.Tensor, torch.Tensor | None],
        moments: tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None],
        expert: torch.Tensor,
        solution: tuple[torch.Tensor, torch.Tensor] | None,
    ) -> bool:
        """Whether these are the tensors the call was built for: the same MDP, and each
        tensor, the MDP's included, with its elements where they were when the views were
        taken, of the same dtype, device, shape and strides. Then each view addresses
        exactly the tensor's elements as they are now, whatever happened in between (a
        tensor whose memory was moved, by ``share_memory_()`` or ``p.data = ...``, has
        another address)."""
        return mdp is self._mdp and self._storage == _storage(
            _bound(mdp, features, params, moments, expert, solution)
        )

    def __call__(
        self,
        grads: tuple[torch.Tensor, torch.Tensor | None],
        planner: tuple[float, float, int, int, int],
        objective: tuple[float, float, float, float],
        adam: tuple[float, float, float, float, float, float, float],
    ) -> LinearMaxEntStep | None:
        """One step (``torch_irl.ops.linear_maxent_step`` says what it writes and takes);
        ``grads`` are new contiguous float64 CPU tensors shaped as the parameters.

        Raises:
            ValueError: ``grads`` that do not fit the parameters.
        """
        for name, g, shape in zip(
            ("gradient", "bias's gradient"), grads, self._shapes, strict=True
        ):
            if shape is None or g is None:
                if g is not None or shape is not None:
                    has = "no bias: it must be None" if shape is None else "a bias: it is missing"
                    raise ValueError(f"{name}: the reward has {has}")
            elif (
                g.shape != shape
                or g.dtype != torch.float64
                or not g.is_cpu
                or not g.is_contiguous()
            ):
                raise ValueError(
                    f"{name} must be a contiguous float64 CPU tensor of shape "
                    f"{tuple(shape)}, got {g.dtype} on {g.device}, shape {tuple(g.shape)}, "
                    f"strides {g.stride()}"
                )
        (nxt, prob, terminal, allowed, gamma, values, adjoint, phi, w, b, mu, p0, *moments) = (
            self._views
        )
        temperature, tol, max_iters, max_steps, patience = planner
        stats = np.empty(10)
        # (the reward's, the gradient's and the update's arguments, the same for both)
        numbers = [np.array(x, dtype=np.float64) for x in (objective, adam)]
        step = (phi, w, b, mu, p0, *numbers, *moments)
        step += (_vector(grads[0]), _vector(grads[1]), stats)
        if self._finite is not None:
            actions, successors, policy = self._finite
            dense._linear_maxent_finite_step(
                actions,
                successors,
                nxt,
                prob,
                terminal,
                allowed,
                gamma,
                float(temperature),
                policy,
                *step,
            )
        else:
            solver = [temperature, tol, _EPS64, max_iters, max_steps, patience]
            dense._linear_maxent_step(
                nxt,
                prob,
                terminal,
                allowed,
                gamma,
                np.array(solver, dtype=np.float64),
                values,
                adjoint,
                *step,
            )
        if stats[0] != 1.0:
            return None
        return LinearMaxEntStep(
            int(stats[2]),
            int(stats[3]),
            float(stats[4]),
            float(stats[5]),
            float(stats[6]),
            float(stats[7]),
            float(stats[8]),
            float(stats[9]),
        )


def valid_policy(mdp: TabularMDP, policy: torch.Tensor, atol: float) -> bool:
    """Whether ``policy`` ((S, A) or (H, S, A), shape already checked) passes the row checks
    of ``TabularMDP.check_policy``, in one pass: finite, non-negative rows summing to 1
    within ``atol``, no mass on a disallowed action, at every non-terminal state."""
    set_threads(policy.numel())
    rows = as_numpy(policy).reshape(-1, mdp.n_states, mdp.n_actions)
    valid = kernels._valid_policy_rows(
        chunk_size(mdp.n_states),
        rows,
        as_numpy(mdp.allowed),
        as_numpy(mdp.terminal),
        float(atol),
    )
    return bool(valid)


class OccupancyOperator:
    """u ↦ b + γ P_πᵀ u for one policy (0 on terminal states), with the L1 norms of a step,
    as ``reference.OccupancyOperator``.

    The weights π(a|s)·P(t|s, a) of the transposed table are formed once per policy, in a
    buffer that the MDP's layout keeps for the last operator built (an older operator used
    again recomputes them): one (S·A·K) buffer per MDP however many solves run.

    Args:
        mdp: the MDP.
        policy: (S, A) policy, zero on disallowed actions and terminal states.
    """

    def __init__(self, mdp: TabularMDP, policy: torch.Tensor) -> None:
        self.mdp = mdp
        self.policy = policy
        self._token = object()  # whose weights the buffer holds (no reference to self)
        self._layout: Layout = layout_of(mdp)
        self._weights()

    def _weights(self) -> np.ndarray:
        table = self._layout
        if table.weight_owner[0] is not self._token:
            if table.weight.size == 0:
                table.weight.resize(table.prob_t.shape, refcheck=False)
            set_threads(self.mdp.next_state.numel())
            kernels._pair_weights(
                table.chunk,
                table.src_pair,
                table.prob_t,
                as_numpy(self.policy).reshape(-1),
                table.weight,
            )
            table.weight_owner[0] = self._token
        return table.weight

    def __call__(
        self, source: torch.Tensor, u: torch.Tensor, out: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, float, float]:
        """(u', Σ|u' − u|, Σ|u'|) with u' = source + γ P_πᵀ u, zeroed on terminal states,
        written to ``out`` where given."""
        mdp = self.mdp
        table = self._layout
        weight = self._weights()
        if out is None:
            out = torch.empty(mdp.n_states, dtype=mdp.dtype)
        scalar = scalar_type(mdp.dtype)
        set_threads(mdp.next_state.numel())
        delta, size = kernels._occupancy_sweep(
            table.chunk,
            table.incoming(table.src_state, weight),
            as_numpy(source),
            as_numpy(u),
            scalar(mdp.discount),
            table.term_ptr,
            table.term_idx,
            out.numpy(),
        )
        return out, float(delta), float(size)
