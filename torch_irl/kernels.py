"""Fused CPU kernels for the sweeps over a sparse transition table.

A Bellman backup or a visitation step reads each (state, action, successor) entry of the
table once; written as torch ops it also writes and re-reads an (S, A, K) temporary, and the
scatter of a visitation step serialises on atomic adds. On CPU these kernels, compiled by
Numba and parallel over rows, do the same arithmetic in one pass with int32 indices and no
temporaries:

- :func:`expected_next`: E[v(s') | s, a] (a gather along the rows);
- :func:`push`: its transpose, through a transposed (CSR) copy of the table, so that each
  successor state sums its incoming entries (a gather too, no atomics);
- :func:`soft_sweep`: one soft Bellman backup V ← τ log Σ_a exp((r + γ P V)/τ) fused with
  the two norms of the stopping rule;
- :class:`OccupancyOperator`: u ← b + γ P_πᵀ u for a fixed policy, the weights π·P formed
  once per solve, again with the norms;
- :func:`backward_induction` and :func:`finite_occupancy`: a finite horizon's H soft
  backups and its H-step forward recursion, each in one call (the recursion can take
  log π and exponentiate it as it goes); :func:`soft_backup`, the same backup once from
  given values, with Q and log π (the outputs of a discounted solve);
- :func:`valid_policy`: the row checks of ``TabularMDP.check_policy`` in one pass;
- :func:`anderson_differences`: the vector work of an Anderson-accelerated step (the
  residual, the newest differences and their dot products) in one pass.

The exponentials and logarithms run as vectorised loops (``torch_irl.vecmath``); for
tables of 2¹⁶ entries or more (counted H times for a finite horizon H) the loops over the
K successors of a pair and over the A actions of a state are unrolled (the kernels are
compiled for that K and that A). Every kernel reads the table through one sparse product,
``_gather``, compiled for the layout of the MDP's table (``_layout``): by rows (K entries a
pair, CSR for the transpose), or, for a large table whose successors lie far from their
states (``_use_blocks``), by blocks of rows sorted by column, so that the values are read in
order instead of at random.

Each function falls back to the plain torch expression (the reference, differentiable by
autograd) when the tensors are not on the CPU, when autograd must see the operation, when
Numba is missing, or when ``TORCH_IRL_KERNELS=torch`` is set in the environment. The
arrays are read through zero-copy NumPy views; the kernels' copy of the table is built once
per MDP and cached on it.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from torch_irl.vecmath import exp_array, log_array

if TYPE_CHECKING:
    from torch_irl.mdp import TabularMDP

numba: Any
try:  # pragma: no cover - exercised by whichever branch the environment has
    import numba
    from numba import prange, types
    from numba.extending import overload
    from numba.np.numpy_support import as_dtype
except ImportError:  # pragma: no cover
    numba = None

__all__ = [
    "OccupancyOperator",
    "anderson_differences",
    "backward_induction",
    "enabled",
    "expected_next",
    "finite_occupancy",
    "log_softmax",
    "log_softmax_backward",
    "push",
    "soft_backup",
    "soft_sweep",
    "valid_policy",
]


def _chunk(n_states: int) -> int:
    """States per parallel chunk: up to 4096 (amortising the scheduling), and small enough
    that a few thousand states still make 32 chunks to share among the threads."""
    return int(min(4096, max(64, 2 ** int(math.log2(max(1, n_states // 32))))))


def _compiled() -> bool:
    """Numba is there and ``TORCH_IRL_KERNELS=torch`` does not ask for the reference."""
    return numba is not None and os.environ.get("TORCH_IRL_KERNELS", "numba") != "torch"


def enabled(*tensors: torch.Tensor) -> bool:
    """Whether the compiled kernels serve these tensors (CPU, no autograd needed)."""
    if not _compiled():
        return False
    if any(t.device.type != "cpu" for t in tensors):
        return False
    return not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))


#: A call over fewer entries than this runs on one thread: starting and joining a parallel
#: region costs more than the work (and, with another process on the cores, far more: a
#: thread that is not scheduled stalls the region; docs/performance.md).
SERIAL_MAX_ENTRIES = 1 << 15


def _threads(entries: int) -> None:
    # Follow torch's thread count, so that one setting (torch.set_num_threads) governs both.
    assert numba is not None
    if entries < SERIAL_MAX_ENTRIES:
        numba.set_num_threads(1)
        return
    numba.set_num_threads(max(1, min(torch.get_num_threads(), numba.config.NUMBA_NUM_THREADS)))


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().contiguous().numpy()


# ----------------------------------------------------------------------------- kernels
if numba is not None:
    # Reassociation and contraction only: no assumption of finite values (−inf marks
    # disallowed actions in the reference), no approximate functions.
    _jit = numba.njit(
        parallel=True, cache=True, nogil=True, fastmath={"reassoc", "contract", "afn"}
    )

    @numba.njit(cache=True, nogil=True)
    def _buffers(n_states: Any, n_actions: Any, dtype: Any) -> Any:  # pragma: no cover
        # Scratch for the vectorised passes over n_states states: three (n·A,) buffers and
        # three (n,) rows. The finite-horizon kernels take one set per call (each chunk
        # works on its part, H times over); a sweep takes one per chunk, since a fresh
        # (S·A,) set on every sweep would cost its page faults (3 × 40 MB at 10⁶ states).
        n = n_states * n_actions
        return (
            np.empty(n, dtype),
            np.empty(n, dtype),
            np.empty(n, dtype),
            np.empty((3, n_states), dtype),
        )

    def _gather(
        t0: Any,
        t1: Any,
        t2: Any,
        t3: Any,
        c: Any,
        lo: Any,
        hi: Any,
        x: Any,
        out: Any,
        at: Any,
        base: Any,
        scale: Any,
    ) -> None:
        """out[at : at + hi − lo] = base + scale · (rows lo..hi of a sparse matrix times x),
        base a number or an array read at the rows lo..hi (compiled code only). The matrix
        is a table (t0, t1, t2, t3) in one of three layouts, told apart by their types:

        - (k_axis, col (n, K), w (n, K), 0): K entries per row, row i = Σ_k w[i, k]
          x[col[i, k]], k_axis K zeros as _axis gives them;
        - (indptr, col, w, 0): CSR, row t = Σ_{indptr[t] ≤ j < indptr[t+1]} w[j] x[col[j]];
        - (ptr, row, col, w): blocked, the entries of block c (ptr[c]:ptr[c+1]) sorted by
          column, each adding w[j] x[col[j]] to its row lo + row[j] (rows lo..hi are block c).
          The rows start from the base and each entry adds its term scaled: a last pass
          out = base + scale · out over the block's rows made the sweep's product 1.2×
          slower (25 against 22 ms at 10⁶ states).

        The kernels unpack their table before a parallel loop and pass the four parts: arrays
        read from a tuple inside the loop are reloaded at every store (the compiler cannot
        tell that the store does not overwrite them), which made the gather 1.4× slower.
        """
        raise TypeError("_gather is compiled code")  # pragma: no cover

    _gather_options: Any = {"fastmath": {"reassoc", "contract", "afn"}, "nogil": True}

    def _entry(base: Any, i: Any) -> Any:
        """base[i] for an array, base for a number (compiled code only)."""
        raise TypeError("_entry is compiled code")  # pragma: no cover

    @overload(_entry, inline="always")
    def _entry_overload(base: Any, i: Any) -> Any:
        def element(base: Any, i: Any) -> Any:
            return base[i]  # pragma: no cover

        def number(base: Any, i: Any) -> Any:
            return base  # pragma: no cover

        return element if isinstance(base, types.Array) else number

    @overload(_gather, jit_options=_gather_options)
    def _gather_overload(
        t0: Any,
        t1: Any,
        t2: Any,
        t3: Any,
        c: Any,
        lo: Any,
        hi: Any,
        x: Any,
        out: Any,
        at: Any,
        base: Any,
        scale: Any,
    ) -> Any:
        # out's dtype for the scale, the base and the sums (a float32 table sums in float32).
        real = as_dtype(out.dtype).type
        zero = real(0)
        if isinstance(t3, types.Array):

            def blocked(
                t0: Any,
                t1: Any,
                t2: Any,
                t3: Any,
                c: Any,
                lo: Any,
                hi: Any,
                x: Any,
                out: Any,
                at: Any,
                base: Any,
                scale: Any,
            ) -> None:  # pragma: no cover
                factor = real(scale)
                for i in range(lo, hi):
                    out[at + i - lo] = real(_entry(base, i))
                for j in range(t0[c], t0[c + 1]):
                    out[at + t1[j]] += factor * t3[j] * x[t2[j]]

            return blocked
        if t1.ndim == 2:
            # K zeros as a tuple: K is a constant and the loop over k unrolls.
            n_k = len(t0) if isinstance(t0, types.BaseTuple) else -1

            def by_rows(
                t0: Any,
                t1: Any,
                t2: Any,
                t3: Any,
                c: Any,
                lo: Any,
                hi: Any,
                x: Any,
                out: Any,
                at: Any,
                base: Any,
                scale: Any,
            ) -> None:  # pragma: no cover
                k_max = n_k if n_k >= 0 else len(t0)
                factor = real(scale)
                for i in range(lo, hi):
                    acc = zero
                    for k in range(k_max):
                        acc += t2[i, k] * x[t1[i, k]]
                    out[at + i - lo] = real(_entry(base, i)) + factor * acc

            return by_rows

        def csr(
            t0: Any,
            t1: Any,
            t2: Any,
            t3: Any,
            c: Any,
            lo: Any,
            hi: Any,
            x: Any,
            out: Any,
            at: Any,
            base: Any,
            scale: Any,
        ) -> None:  # pragma: no cover
            factor = real(scale)
            for t in range(lo, hi):
                acc = zero
                for j in range(t0[t], t0[t + 1]):
                    acc += t2[j] * x[t1[j]]
                out[at + t - lo] = real(_entry(base, t)) + factor * acc

        return csr

    @_jit
    def _expected_next(chunk: Any, forward: Any, v: Any, out: Any) -> None:  # pragma: no cover
        # out (S·A,): E[v(s') | s, a], chunks of states.
        n_actions = out.shape[0] // v.shape[0]
        t0, t1, t2, t3 = forward
        for c in prange((v.shape[0] + chunk - 1) // chunk):
            lo, hi = c * n_actions * chunk, min(v.shape[0], (c + 1) * chunk) * n_actions
            _gather(t0, t1, t2, t3, c, lo, hi, v, out, lo, 0, 1)

    @_jit
    def _push(chunk: Any, incoming: Any, mass: Any, out: Any) -> None:  # pragma: no cover
        n = out.shape[0]
        t0, t1, t2, t3 = incoming
        for c in prange((n + chunk - 1) // chunk):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            _gather(t0, t1, t2, t3, c, lo, hi, mass, out, lo, 0, 1)

    @_jit
    def _soft_sweep(
        chunk: Any,
        actions: Any,
        forward: Any,
        r: Any,
        v: Any,
        gamma: Any,
        tau: Any,
        inv_tau: Any,
        term_ptr: Any,
        term_idx: Any,
        out: Any,
    ) -> tuple[float, float]:  # pragma: no cover
        # r is −inf on disallowed actions (exp gives 0 there); gamma, tau and inv_tau = 1/tau
        # carry the dtype of v, so that float32 tables are summed in float32; actions: A
        # zeros as _axis gives them.
        n_states, n_actions = r.shape[0], len(actions)
        n_chunks = (n_states + chunk - 1) // chunk
        deltas = np.zeros(n_chunks)
        sizes = np.zeros(n_chunks)
        t0, t1, t2, t3 = forward
        r_flat = r.reshape(-1)
        for c in prange(n_chunks):
            lo, hi = c * chunk, min(n_states, (c + 1) * chunk)
            # q = r + γ E[V(s')] of the chunk's pairs, then the scaled advantages
            # (q − max q)/τ, their exponentials and the logarithms of the sums, each as one
            # vectorised pass.
            x, e, scratch, by_state = _buffers(hi - lo, n_actions, v.dtype)
            best, total, log_total = by_state[0], by_state[1], by_state[2]
            _gather(t0, t1, t2, t3, c, lo * n_actions, hi * n_actions, v, x, 0, r_flat, gamma)
            for s in range(lo, hi):
                j = (s - lo) * n_actions
                b = x[j]
                for a in range(1, n_actions):
                    b = max(b, x[j + a])
                best[s - lo] = b
                for a in range(n_actions):
                    x[j + a] = (x[j + a] - b) * inv_tau
            exp_array(x, e, scratch)
            for i in range(hi - lo):
                t = e[i * n_actions]
                for a in range(1, n_actions):
                    t += e[i * n_actions + a]
                total[i] = t
            log_array(total, log_total, scratch)
            for s in range(lo, hi):
                out[s] = best[s - lo] + tau * log_total[s - lo]
            for i in range(term_ptr[c], term_ptr[c + 1]):
                out[term_idx[i]] = 0
            delta = 0.0
            size = 0.0
            for s in range(lo, hi):
                delta = max(delta, abs(out[s] - v[s]))
                size = max(size, abs(out[s]))
            deltas[c] = delta
            sizes[c] = size
        return deltas.max(), sizes.max()

    @_jit
    def _pair_weights(
        chunk: Any, src: Any, pt: Any, policy: Any, out: Any
    ) -> None:  # pragma: no cover
        n = src.shape[0]
        for c in prange((n + chunk - 1) // chunk):
            for j in range(c * chunk, min(n, (c + 1) * chunk)):
                out[j] = pt[j] * policy[src[j]]

    @_jit
    def _occupancy_sweep(
        chunk: Any,
        incoming: Any,
        b: Any,
        u: Any,
        gamma: Any,
        term_ptr: Any,
        term_idx: Any,
        out: Any,
    ) -> tuple[float, float]:  # pragma: no cover
        # incoming: the transposed table with the source states as columns, weights π·P.
        n = out.shape[0]
        n_chunks = (n + chunk - 1) // chunk
        deltas = np.zeros(n_chunks)
        sizes = np.zeros(n_chunks)
        t0, t1, t2, t3 = incoming
        for c in prange(n_chunks):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            _gather(t0, t1, t2, t3, c, lo, hi, u, out, lo, b, gamma)
            for i in range(term_ptr[c], term_ptr[c + 1]):
                out[term_idx[i]] = 0
            delta = 0.0
            size = 0.0
            for t in range(lo, hi):
                delta += abs(out[t] - u[t])
                size += abs(out[t])
            deltas[c] = delta
            sizes[c] = size
        return deltas.sum(), sizes.sum()

    @_jit
    def _backward_induction(
        chunk: Any,
        actions: Any,
        forward: Any,
        r: Any,
        gamma: Any,
        tau: Any,
        inv_tau: Any,
        term_ptr: Any,
        term_idx: Any,
        last: Any,
        values: Any,
        q_out: Any,
        log_pi: Any,
    ) -> None:  # pragma: no cover
        # values (H, S), q_out and log_pi (H, S, A) from V_H = last (S,); r is −inf on
        # disallowed actions.
        horizon, n_states, n_actions = q_out.shape[0], q_out.shape[1], len(actions)
        n_chunks = (n_states + chunk - 1) // chunk
        # As in _soft_sweep: x holds q, then (q − max q)/τ, e its exponentials.
        x_all, e_all, scratch_all, by_state = _buffers(n_states, n_actions, values.dtype)
        t0, t1, t2, t3 = forward
        r_flat = r.reshape(-1)
        for t in range(horizon - 1, -1, -1):
            for c in prange(n_chunks):
                lo, hi = c * chunk, min(n_states, (c + 1) * chunk)
                x = x_all[lo * n_actions : hi * n_actions]
                e = e_all[lo * n_actions : hi * n_actions]
                scratch = scratch_all[lo * n_actions : hi * n_actions]
                total, log_total = by_state[0, lo:hi], by_state[1, lo:hi]
                v_next = values[t + 1] if t + 1 < horizon else last
                q_t = q_out[t]
                _gather(
                    t0, t1, t2, t3, c, lo * n_actions, hi * n_actions, v_next, x, 0, r_flat, gamma
                )
                for s in range(lo, hi):
                    j = (s - lo) * n_actions
                    for a in range(n_actions):
                        q_t[s, a] = x[j + a]
                    best = q_t[s, 0]
                    for a in range(1, n_actions):
                        best = max(best, q_t[s, a])
                    values[t, s] = best
                    for a in range(n_actions):
                        x[j + a] = (q_t[s, a] - best) * inv_tau
                exp_array(x, e, scratch)
                for i in range(hi - lo):
                    acc = e[i * n_actions]
                    for a in range(1, n_actions):
                        acc += e[i * n_actions + a]
                    total[i] = acc
                log_array(total, log_total, scratch)
                for s in range(lo, hi):
                    j = (s - lo) * n_actions
                    values[t, s] += tau * log_total[s - lo]
                    for a in range(n_actions):
                        log_pi[t, s, a] = x[j + a] - log_total[s - lo]
                for i in range(term_ptr[c], term_ptr[c + 1]):
                    # No decision: value 0, Q = 0 on allowed actions, π uniform over them.
                    s = term_idx[i]
                    values[t, s] = 0
                    n_allowed = 0
                    for a in range(n_actions):
                        if r[s, a] > -np.inf:
                            q_out[t, s, a] = 0
                            n_allowed += 1
                    for a in range(n_actions):
                        if r[s, a] > -np.inf:
                            log_pi[t, s, a] = -np.log(n_allowed)

    @_jit
    def _finite_occupancy(
        chunk: Any,
        actions: Any,
        incoming: Any,
        policy: Any,
        is_log: Any,
        state_source: Any,
        action_source: Any,
        gamma: Any,
        zero: Any,
        terminal: Any,
        states: Any,
        pairs: Any,
    ) -> None:  # pragma: no cover
        # policy (H or 1, S, A), or log π where is_log (exponentiated chunk by chunk);
        # action_source (H or 0, S, A); states (S,), pairs (S, A); incoming: the transposed
        # table with the source pairs as columns.
        horizon = state_source.shape[0]
        n_states, n_actions = pairs.shape[0], len(actions)
        n_chunks = (n_states + chunk - 1) // chunk
        carry = np.zeros(n_states, states.dtype)
        mass = np.zeros(n_states * n_actions, states.dtype)
        e_all, scratch_all, _, _ = _buffers(n_states, n_actions, states.dtype)
        t0, t1, t2, t3 = incoming
        for t in range(horizon):
            tp = t if policy.shape[0] > 1 else 0
            for c in prange(n_chunks):
                lo, hi = c * chunk, min(n_states, (c + 1) * chunk)
                pi = policy[tp, lo:hi].reshape(-1)
                if is_log:
                    e = e_all[lo * n_actions : hi * n_actions]
                    exp_array(pi, e, scratch_all[lo * n_actions : hi * n_actions])
                    pi = e
                for s in range(lo, hi):
                    live = not terminal[s]
                    u = state_source[t, s] + carry[s] if live else zero
                    states[s] += u
                    j = (s - lo) * n_actions
                    for a in range(n_actions):
                        m = pi[j + a] * u if live else zero  # (terminal rows: never read)
                        if action_source.shape[0] > 0:
                            m += action_source[t, s, a]
                        mass[s * n_actions + a] = m
                        pairs[s, a] += m
            if t + 1 < horizon:
                for c in prange(n_chunks):
                    lo, hi = c * chunk, min(n_states, (c + 1) * chunk)
                    _gather(t0, t1, t2, t3, c, lo, hi, mass, carry, lo, 0, gamma)

    @_jit
    def _log_softmax_rows(chunk: Any, x: Any, inv_tau: Any, zero: Any, out: Any) -> None:
        # out[i] = (x[i] − max x[i])/τ − log Σ exp((x[i] − max x[i])/τ); rows of −inf stay.
        n, width = x.shape
        for c in prange((n + chunk - 1) // chunk):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            e = np.empty((hi - lo) * width, x.dtype)
            scratch = np.empty_like(e)
            total = np.empty(hi - lo, x.dtype)
            log_total = np.empty_like(total)
            for i in range(lo, hi):
                best = x[i, 0]
                for a in range(1, width):
                    best = max(best, x[i, a])
                for a in range(width):
                    out[i, a] = (x[i, a] - best) * inv_tau
            exp_array(out[lo:hi].reshape(-1), e, scratch)
            for i in range(hi - lo):
                acc = zero
                for a in range(width):
                    acc += e[i * width + a]
                total[i] = acc
            log_array(total, log_total, scratch)
            for i in range(lo, hi):
                for a in range(width):
                    out[i, a] -= log_total[i - lo]

    @_jit
    def _log_softmax_grad(chunk: Any, y: Any, g: Any, inv_tau: Any, zero: Any, out: Any) -> None:
        # d/dx of y = log_softmax(x/τ): (g − softmax · Σ g)/τ, with zero where y = −inf.
        n, width = y.shape
        for c in prange((n + chunk - 1) // chunk):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            e = np.empty((hi - lo) * width, y.dtype)
            scratch = np.empty_like(e)
            exp_array(y[lo:hi].reshape(-1), e, scratch)
            for i in range(lo, hi):
                total = zero
                for a in range(width):
                    total += g[i, a]
                j = (i - lo) * width
                for a in range(width):
                    out[i, a] = (g[i, a] - e[j + a] * total) * inv_tau

    @_jit
    def _anderson_differences(
        chunk: Any,
        image: Any,
        x: Any,
        previous_image: Any,
        previous_residual: Any,
        residual: Any,
        d_images: Any,
        d_residuals: Any,
        head: Any,
        count: Any,
    ) -> Any:  # pragma: no cover
        # residual = image − x; for count > 0 also the newest differences, in row head,
        # and the dot products of the first count rows of d_residuals with the newest row
        # and with the residual; each chunk's part of the vectors stays in the cache
        # between its loops. Sums in float64. The loops index 1-D slices: indexing the
        # (m, S) arrays by row and column in the loops made the pass twice as slow.
        n = image.shape[0]
        n_chunks = (n + chunk - 1) // chunk
        squares = np.zeros(n_chunks)
        row = np.zeros((n_chunks, count))
        rhs = np.zeros((n_chunks, count))
        for c in prange(n_chunks):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            f, new_image, old = residual[lo:hi], image[lo:hi], x[lo:hi]
            total = 0.0
            for i in range(hi - lo):
                step = new_image[i] - old[i]
                f[i] = step
                total += step * step
            squares[c] = total
            if count > 0:
                d_image, d_new = d_images[head, lo:hi], d_residuals[head, lo:hi]
                image_before, f_before = previous_image[lo:hi], previous_residual[lo:hi]
                for i in range(hi - lo):
                    d_image[i] = new_image[i] - image_before[i]
                    d_new[i] = f[i] - f_before[i]
                for j in range(count):
                    d = d_residuals[j, lo:hi]
                    dot_new = 0.0
                    dot_residual = 0.0
                    for i in range(hi - lo):
                        dot_new += d[i] * d_new[i]
                        dot_residual += d[i] * f[i]
                    row[c, j] = dot_new
                    rhs[c, j] = dot_residual
        return np.sqrt(squares.sum()), row.sum(axis=0), rhs.sum(axis=0)

    @_jit
    def _valid_policy_rows(
        chunk: Any, policy: Any, allowed: Any, terminal: Any, atol: Any
    ) -> Any:  # pragma: no cover
        # Whether every row of policy (T, S, A) at a non-terminal state is finite,
        # non-negative, sums to 1 within atol and puts no mass on a disallowed action.
        n_steps, n_states, width = policy.shape
        n_chunks = (n_states + chunk - 1) // chunk
        ok = np.ones(n_chunks, np.bool_)
        for c in prange(n_chunks):
            good = True
            for t in range(n_steps):
                for s in range(c * chunk, min(n_states, (c + 1) * chunk)):
                    row = True
                    total = 0.0
                    for a in range(width):
                        x = policy[t, s, a]
                        row &= (x >= 0) & (x < np.inf) & (allowed[s, a] | (x == 0))
                        total += x
                    good &= (row & (abs(total - 1.0) <= atol)) | terminal[s]
            ok[c] = good
        return ok.all()


# ------------------------------------------------------------------ the cached layout
@dataclass(frozen=True)
class _Layout:
    """The table in the kernels' layout (see :func:`_layout`): the forward table (pairs by
    successor state) and the transposed one (states by incoming entry), as ``_gather``
    takes them."""

    blocked: bool  # by blocks (see _use_blocks) or by rows
    chunk: int  # states per parallel chunk (per block where blocked)
    actions: tuple[int, ...] | np.ndarray  # A zeros (see _axis)
    forward: tuple[Any, ...]  # (k_axis, next_state, prob, 0) or (ptr, row, next_state, prob)
    incoming_index: tuple[Any, ...]  # (indptr,) or (ptr, row) of the transposed entries
    src_pair: np.ndarray  # (nnz,) int32: s·A + a of each incoming entry
    src_state: np.ndarray  # (nnz,) int32: s
    prob_t: np.ndarray  # (nnz,) P(t | s, a)
    term_ptr: np.ndarray  # (chunks + 1,) int64: terminal states of chunk c are
    term_idx: np.ndarray  # term_idx[term_ptr[c]:term_ptr[c+1]] (int64, sorted)
    terminal: np.ndarray  # (S,) bool
    # The weights π·P of the transposed table for the operator whose token is in
    # weight_owner[0] (allocated on first use).
    weight: np.ndarray = field(default_factory=lambda: np.zeros(0))
    weight_owner: list[Any] = field(default_factory=lambda: [None])

    def incoming(self, col: np.ndarray, w: np.ndarray) -> tuple[Any, ...]:
        """The transposed table with columns ``col`` (source pairs or states) and weights
        ``w``, both in the order of ``src_pair``."""
        return (*self.incoming_index, col, w) + ((0,) if len(self.incoming_index) == 1 else ())


#: Tables of at least this many entries (times the horizon, if finite) get kernels compiled
#: for their K and A (see _axis).
_UNROLL_MIN_ENTRIES = 2**16
#: The blocked layout (see _use_blocks): for tables of at least this many states, in
#: blocks of at most this many rows (so that a row within its block fits 16 bits), for
#: successors mostly farther than this from their state.
_BLOCKED_MIN_STATES = 2**17
_BLOCK_ROWS = 2**16
_NEAR = 2**14
#: Anderson's vector work runs compiled from this many states on: a compiled call costs
#: about 55 µs however small (the dispatch and the parallel launch), the torch ops 31 µs at
#: 25 states; at 10⁴ states the two take 73 and 81 µs.
_PASS_MIN_STATES = 2**14


def _axis(mdp: TabularMDP, n: int) -> tuple[int, ...] | np.ndarray:
    """An axis of n entries (the K successors of a pair, the A actions of a state) as the
    kernels take it, n zeros: for a large table a tuple, whose length is a constant when
    Numba compiles, so the loops along the axis are unrolled and vectorised (at 10⁶ states,
    E[V(s')] takes 16-19 ms instead of 31-33 ms by rows with K a constant, and a float32
    soft sweep 22-23 ms instead of 26-29 ms with A one too); for a small table an array,
    whose length is read at run time, so that one compiled kernel serves every size (each
    size costs a few seconds of compilation once). A finite horizon's kernels run all H
    steps in one call, so its table counts H times (a MaxEnt step on a 32 × 32 grid with
    H = 50, 25,600 entries, takes 4.0 ms instead of 5.1 ms)."""
    if mdp.next_state.numel() * (mdp.horizon or 1) >= _UNROLL_MIN_ENTRIES:
        return (0,) * n
    return np.zeros(n, np.int8)


def _use_blocks(mdp: TabularMDP) -> bool:
    """Whether the gathers go by blocks: for a table of many states whose successors lie
    mostly far from their own state (more than half of the entries of 4096 sampled states
    farther than ``_NEAR`` states). Gathered row by row, such a table reads the values at
    random across the whole vector, which misses the per-core caches at every entry; by
    blocks, the entries of 2¹⁶ rows sorted by successor read it in order (on a random
    10⁶-state table E[V(s')] takes 16 ms instead of 29 in float32, 25 instead of 64 in
    float64). A local table (a grid world: successors within a row's width) stays by rows,
    where the gathers hit the caches anyway and the blocked scatter would cost 1.7-2×."""
    n_states = mdp.n_states
    if n_states < _BLOCKED_MIN_STATES or mdp.n_actions > _BLOCK_ROWS:
        return False
    rows = torch.arange(0, n_states, max(1, n_states // 4096))
    live = mdp.prob[rows] > 0
    far = (mdp.next_state[rows] - rows[:, None, None]).abs() > _NEAR
    return bool(2 * (far & live).sum() > live.sum())


def _blocks(
    row: torch.Tensor, col: torch.Tensor, rows_per_block: int, n_blocks: int, n_cols: int
) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """The entries (row, col) in ``n_blocks`` blocks of ``rows_per_block`` rows, sorted by
    column within a block: (the order, the block pointers (int64), each entry's row within
    its block (uint16))."""
    block = torch.div(row, rows_per_block, rounding_mode="floor")
    order = torch.argsort(block * n_cols + col, stable=True)
    counts = torch.bincount(block, minlength=n_blocks)
    ptr = torch.zeros(n_blocks + 1, dtype=torch.int64)
    torch.cumsum(counts, 0, out=ptr[1:])
    local = (row - block * rows_per_block)[order]
    return order, _np(ptr), _np(local.to(torch.int32)).astype(np.uint16)


def _layout(mdp: TabularMDP) -> _Layout:
    """The kernels' copy of the table, built once per MDP and cached on it.

    By rows: the forward table as (S·A, K) int32 successors next to the MDP's own
    probabilities, the transposed one as CSR (the incoming entries of each state, in the
    order of their pairs). By blocks (:func:`_use_blocks`): both as entries in blocks of
    rows, sorted by column within a block, with their rows within the block as uint16
    (10 bytes an entry in float32 instead of 8)."""
    cached: _Layout | None = getattr(mdp, "_kernel_layout", None)
    if cached is not None:
        return cached
    n_states, n_actions, n_succ = mdp.next_state.shape
    n_pairs = n_states * n_actions
    blocked = _use_blocks(mdp)
    chunk = max(1, _BLOCK_ROWS // n_actions) if blocked else _chunk(n_states)
    keep = (mdp.prob > 0).reshape(-1)
    flat_next = mdp.next_state.reshape(-1)[keep]
    flat_prob = mdp.prob.reshape(-1)[keep]
    pair = torch.arange(n_pairs, dtype=torch.int64)
    pair = pair[:, None].expand(-1, n_succ).reshape(-1)[keep]
    n_chunks = (n_states + chunk - 1) // chunk
    forward: tuple[Any, ...]
    incoming_index: tuple[Any, ...]
    if blocked:
        order, ptr, row = _blocks(pair, flat_next, chunk * n_actions, n_chunks, n_states)
        forward = (ptr, row, _np(flat_next[order].to(torch.int32)), _np(flat_prob[order]))
        order, ptr, row = _blocks(flat_next, pair, chunk, n_chunks, n_pairs)
        incoming_index = (ptr, row)
    else:
        forward = (
            _axis(mdp, n_succ),
            _np(mdp.next_state.to(torch.int32)).reshape(n_pairs, n_succ),
            _np(mdp.prob).reshape(n_pairs, n_succ),
            0,
        )
        order = torch.argsort(flat_next, stable=True)
        indptr = torch.zeros(n_states + 1, dtype=torch.int64)
        torch.cumsum(torch.bincount(flat_next, minlength=n_states), 0, out=indptr[1:])
        incoming_index = (_np(indptr),)
    src_pair = pair[order].to(torch.int32)
    term_idx = mdp.terminal.nonzero().reshape(-1)
    bounds = torch.arange(n_chunks + 1, dtype=torch.int64) * chunk
    layout = _Layout(
        blocked=blocked,
        chunk=chunk,
        actions=_axis(mdp, n_actions),
        forward=forward,
        incoming_index=incoming_index,
        src_pair=_np(src_pair),
        src_state=_np(torch.div(src_pair, n_actions, rounding_mode="floor")),
        prob_t=_np(flat_prob[order]),
        term_ptr=_np(torch.searchsorted(term_idx, bounds)),
        term_idx=_np(term_idx),
        terminal=_np(mdp.terminal),
        weight=np.zeros(0, dtype=_np(mdp.prob).dtype),
    )
    object.__setattr__(mdp, "_kernel_layout", layout)
    return layout


def _fits(mdp: TabularMDP) -> bool:
    # int32 indices address up to 2³¹ − 1 pairs and entries.
    return mdp.next_state.numel() < 2**31 and mdp.n_states * mdp.n_actions < 2**31


def _scalar(dtype: torch.dtype) -> Any:
    """The NumPy scalar type of a float dtype (kernel arguments must match the arrays')."""
    return np.float32 if dtype == torch.float32 else np.float64


# ------------------------------------------------------------------------- the API
def expected_next(mdp: TabularMDP, values: torch.Tensor) -> torch.Tensor:
    """(S, A) E[v(s') | s, a] = Σ_k P(k | s, a) v(next_state[s, a, k])."""
    if not (enabled(values, mdp.prob) and _fits(mdp)) or values.dtype != mdp.dtype:
        return (mdp.prob * values[mdp.next_state]).sum(-1)
    layout = _layout(mdp)
    out = torch.empty(mdp.n_states, mdp.n_actions, dtype=values.dtype)
    _threads(mdp.next_state.numel())
    _expected_next(layout.chunk, layout.forward, _np(values), out.numpy().reshape(-1))
    return out


def push(mdp: TabularMDP, mass: torch.Tensor) -> torch.Tensor:
    """(S,) out(s') = Σ_{s,a} m(s, a) P(s' | s, a), the transpose of :func:`expected_next`."""
    if not (enabled(mass, mdp.prob) and _fits(mdp)) or mass.dtype != mdp.dtype:
        out = torch.zeros(mdp.n_states, dtype=mass.dtype, device=mass.device)
        return out.index_add_(
            0, mdp.next_state.reshape(-1), (mass[..., None] * mdp.prob).reshape(-1)
        )
    layout = _layout(mdp)
    out = torch.empty(mdp.n_states, dtype=mass.dtype)
    _threads(mdp.next_state.numel())
    _push(
        layout.chunk,
        layout.incoming(layout.src_pair, layout.prob_t),
        _np(mass).reshape(-1),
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
    """One soft Bellman backup and the max norms of the stopping rule.

    Args:
        mdp: the MDP.
        reward: (S, A) reward.
        values: (S,) current values (0 on terminal states).
        temperature: τ > 0.
        out: optional (S,) buffer for V' (not ``values``), used by the kernels (reusing a
            buffer spares the page faults of a fresh allocation on every sweep).

    Returns:
        (V', max|V' − V|, max|V'|), V' = τ log Σ_a exp((r + γ E[V(s')])/τ), 0 on terminal
        states; V' is differentiable when the torch reference is used.
    """
    if not (enabled(reward, values, mdp.prob) and _fits(mdp)):
        # The reference: the backup as plain torch ops (see torch_irl.planning.bellman).
        from torch_irl.planning.bellman import q_backup, soft_values

        new = soft_values(mdp, q_backup(mdp, reward, values), temperature)
        d = new.detach()
        return new, float((d - values.detach()).abs().max()), float(d.abs().max())
    layout = _layout(mdp)
    if mdp.has_disallowed:
        reward = reward.masked_fill(~mdp.allowed, float("-inf"))
    if out is None:
        out = torch.empty(mdp.n_states, dtype=mdp.dtype)
    scalar = _scalar(mdp.dtype)
    _threads(mdp.next_state.numel())
    delta, size = _soft_sweep(
        layout.chunk,
        layout.actions,
        layout.forward,
        _np(reward),
        _np(values),
        scalar(mdp.discount),
        scalar(temperature),
        scalar(1 / temperature),
        layout.term_ptr,
        layout.term_idx,
        out.numpy(),
    )
    return out, float(delta), float(size)


def backward_induction(
    mdp: TabularMDP, reward: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """Finite horizon: V_t, Q_t and log π_t for t = H−1..0 from V_H = 0 ((H, S), (H, S, A),
    (H, S, A)), as ``torch_irl.planning.soft`` defines them; None where the kernels do not
    apply."""
    if mdp.horizon is None:
        return None
    return _backups(
        mdp, reward, temperature, mdp.horizon, torch.zeros(mdp.n_states, dtype=mdp.dtype)
    )


def soft_backup(
    mdp: TabularMDP, reward: torch.Tensor, values: torch.Tensor, temperature: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """One soft backup from ``values`` (S,): (V, Q, log π) ((S,), (S, A), (S, A)), as
    ``q_backup``, ``soft_values`` and a log-softmax of Q in ``torch_irl.planning`` give
    them, in one pass (the outputs of a discounted solve); None where the kernels do not
    apply."""
    if values.dtype != mdp.dtype:
        return None
    out = _backups(mdp, reward, temperature, 1, values)
    return None if out is None else (out[0][0], out[1][0], out[2][0])


def _backups(
    mdp: TabularMDP, reward: torch.Tensor, temperature: float, horizon: int, last: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """``horizon`` soft backups from V = ``last``: (V_t, Q_t, log π_t) for t = H−1..0."""
    if not (enabled(reward, last, mdp.prob) and _fits(mdp)):
        return None
    layout = _layout(mdp)
    r = reward.detach()
    if mdp.has_disallowed:
        r = r.masked_fill(~mdp.allowed, float("-inf"))
    values = torch.empty(horizon, mdp.n_states, dtype=mdp.dtype)
    q = torch.empty(horizon, mdp.n_states, mdp.n_actions, dtype=mdp.dtype)
    log_pi = torch.empty_like(q)
    scalar = _scalar(mdp.dtype)
    _threads(mdp.next_state.numel())
    _backward_induction(
        layout.chunk,
        layout.actions,
        layout.forward,
        _np(r),
        scalar(mdp.discount),
        scalar(temperature),
        scalar(1 / temperature),
        layout.term_ptr,
        layout.term_idx,
        _np(last),
        values.numpy(),
        q.numpy(),
        log_pi.numpy(),
    )
    return values, q, log_pi


def finite_occupancy(
    mdp: TabularMDP,
    policy: torch.Tensor,
    state_source: torch.Tensor,
    action_source: torch.Tensor | None,
    log: bool = False,
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The finite-horizon forward recursion of ``torch_irl.planning.visitation`` in one
    call: (Σ_t u_t, Σ_t (π_t u_t + c_t)); None where the kernels do not apply. With
    ``log``, ``policy`` holds log π and is exponentiated inside the kernel."""
    tensors = [policy, state_source, mdp.prob] + ([] if action_source is None else [action_source])
    if not (enabled(*tensors) and _fits(mdp)) or any(t.dtype != mdp.dtype for t in tensors):
        return None
    layout = _layout(mdp)
    pi = policy if policy.ndim == 3 else policy[None]
    c = (
        np.zeros((0, mdp.n_states, mdp.n_actions), dtype=layout.prob_t.dtype)
        if action_source is None
        else _np(action_source)
    )
    states = torch.zeros(mdp.n_states, dtype=mdp.dtype)
    pairs = torch.zeros(mdp.n_states, mdp.n_actions, dtype=mdp.dtype)
    scalar = _scalar(mdp.dtype)
    _threads(mdp.next_state.numel())
    _finite_occupancy(
        layout.chunk,
        layout.actions,
        layout.incoming(layout.src_pair, layout.prob_t),
        _np(pi),
        log,
        _np(state_source),
        c,
        scalar(mdp.discount),
        scalar(0),
        layout.terminal,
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
        scalar = _scalar(x.dtype)
        _threads(rows.numel())
        _log_softmax_rows(
            _chunk(len(rows)), rows.numpy(), scalar(1 / temperature), scalar(0), out.numpy()
        )
        out = out.reshape(x.shape)
        ctx.temperature = temperature
        ctx.save_for_backward(out)
        return out

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (y,) = ctx.saved_tensors
        return _log_softmax_vjp(y, grad, ctx.temperature), None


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
    """The vector work of one step of Anderson acceleration (``torch_irl.planning.anderson``)
    in one pass: residual ← f = image − x and, with ``previous`` = (image, residual) of the
    step before, the newest differences d_images[head] ← image − previous image and
    d_residuals[head] ← f − previous residual.

    Returns:
        (‖f‖₂, d_residuals[:count] · d_residuals[head], d_residuals[:count] · f), the two
        dot-product vectors float64 on the CPU and empty without ``previous``. As torch ops
        the same reads and writes the vectors 22 times instead of 11 at count = 5, but
        below ``_PASS_MIN_STATES`` states the compiled call's fixed cost is the larger.
    """
    tensors = [image, x, residual, d_images, d_residuals, *(previous or ())]
    if (
        len(image) < _PASS_MIN_STATES
        or not (enabled(*tensors) and image.dtype in (torch.float32, torch.float64))
        or any(t.dtype != image.dtype for t in tensors)
    ):
        torch.sub(image, x, out=residual)
        norm = float(residual.norm())
        if previous is None:
            empty = torch.zeros(0, dtype=torch.float64)
            return norm, empty, empty
        torch.sub(image, previous[0], out=d_images[head])
        torch.sub(residual, previous[1], out=d_residuals[head])
        row = (d_residuals[:count] @ d_residuals[head]).double().cpu()
        return norm, row, (d_residuals[:count] @ residual).double().cpu()
    before = np.zeros(0, _np(image).dtype)
    image_before, f_before = (before, before) if previous is None else map(_np, previous)
    _threads(image.numel())
    norm, row, rhs = _anderson_differences(
        _chunk(len(image)),
        _np(image),
        _np(x),
        image_before,
        f_before,
        residual.numpy(),
        d_images.numpy(),
        d_residuals.numpy(),
        head,
        count if previous is not None else 0,
    )
    return float(norm), torch.from_numpy(row), torch.from_numpy(rhs)


def valid_policy(mdp: TabularMDP, policy: torch.Tensor, atol: float) -> bool | None:
    """Whether ``policy`` ((S, A) or (H, S, A), the MDP's dtype) passes the row checks of
    ``TabularMDP.check_policy`` (in one pass instead of a dozen tensor operations); None
    where the kernels do not apply."""
    if not enabled(policy) or policy.dtype not in (torch.float32, torch.float64):
        return None
    _threads(policy.numel())
    rows = _np(policy).reshape(-1, mdp.n_states, mdp.n_actions)
    valid = _valid_policy_rows(
        _chunk(mdp.n_states), rows, _np(mdp.allowed), _np(mdp.terminal), float(atol)
    )
    return bool(valid)


def _log_softmax_vjp(y: torch.Tensor, grad: torch.Tensor, temperature: float) -> torch.Tensor:
    rows = y.reshape(-1, y.shape[-1])
    g = grad.reshape(rows.shape).contiguous()
    out = torch.empty_like(rows)
    scalar = _scalar(y.dtype)
    _threads(rows.numel())
    _log_softmax_grad(
        _chunk(len(rows)),
        rows.numpy(),
        g.numpy(),
        scalar(1 / temperature),
        scalar(0),
        out.numpy(),
    )
    return out.reshape(y.shape)


def _rows_ok(x: torch.Tensor) -> bool:
    """Whether the row kernels serve x (CPU, float, a small last axis)."""
    return (
        _compiled()
        and x.device.type == "cpu"
        and x.dtype in (torch.float32, torch.float64)
        and x.shape[-1] <= 64
    )


def log_softmax_backward(
    log_p: torch.Tensor, grad: torch.Tensor, temperature: float
) -> torch.Tensor:
    """The vector-Jacobian product of y = log softmax(x/τ) at y: (g − softmax·Σg)/τ."""
    if not _rows_ok(log_p):
        return (grad - log_p.exp() * grad.sum(-1, keepdim=True)) / temperature
    return _log_softmax_vjp(log_p, grad, temperature)


def log_softmax(x: torch.Tensor, temperature: float) -> torch.Tensor:
    """log softmax(x/τ) over the last axis (differentiable), as ``torch.log_softmax``;
    rows kernels on the CPU, where torch's reduction over a small last axis is slow."""
    if not _rows_ok(x):
        return torch.log_softmax(x / temperature, dim=-1)
    out: torch.Tensor = _LogSoftmax.apply(x, temperature)
    return out


class OccupancyOperator:
    """u ↦ b + γ P_πᵀ u for one policy (0 on terminal states), with the L1 norms of a step.

    The weights π(a|s)·P(t|s, a) of the transposed table are formed once per policy, in a
    buffer that the MDP keeps for the last operator built (an older operator used again
    recomputes them): one (S·A·K) buffer per MDP however many solves run.

    Args:
        mdp: the MDP.
        policy: (S, A) policy, zero on disallowed actions and terminal states.
    """

    def __init__(self, mdp: TabularMDP, policy: torch.Tensor) -> None:
        self.mdp = mdp
        self.policy = policy
        self.fast = enabled(policy, mdp.prob) and _fits(mdp) and policy.dtype == mdp.dtype
        self._token = object()  # whose weights the buffer holds (no reference to self)
        if self.fast:
            self._layout = _layout(mdp)
            self._weights()

    def _weights(self) -> np.ndarray:
        layout = self._layout
        if layout.weight_owner[0] is not self._token:
            if layout.weight.size == 0:
                layout.weight.resize(layout.prob_t.shape, refcheck=False)
            _threads(self.mdp.next_state.numel())
            _pair_weights(
                layout.chunk,
                layout.src_pair,
                layout.prob_t,
                _np(self.policy).reshape(-1),
                layout.weight,
            )
            layout.weight_owner[0] = self._token
        return layout.weight

    def __call__(
        self, source: torch.Tensor, u: torch.Tensor, out: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, float, float]:
        """(u', Σ|u' − u|, Σ|u'|) with u' = source + γ P_πᵀ u, zeroed on terminal states;
        ``out``, an optional (S,) buffer for u' (not ``u``), is used by the kernels."""
        mdp = self.mdp
        if not self.fast:
            new = source + mdp.discount * push(mdp, self.policy * u[:, None])
            if mdp.has_terminal:
                new = torch.where(mdp.terminal, torch.zeros_like(new), new)
            return new, float((new - u).abs().sum()), float(new.abs().sum())
        layout = self._layout
        weight = self._weights()
        if out is None:
            out = torch.empty(mdp.n_states, dtype=mdp.dtype)
        scalar = _scalar(mdp.dtype)
        _threads(mdp.next_state.numel())
        delta, size = _occupancy_sweep(
            layout.chunk,
            layout.incoming(layout.src_state, weight),
            _np(source),
            _np(u),
            scalar(mdp.discount),
            layout.term_ptr,
            layout.term_idx,
            out.numpy(),
        )
        return out, float(delta), float(size)
