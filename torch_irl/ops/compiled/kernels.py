"""The compiled kernels: fused, parallel passes over a sparse transition table (Numba).

A Bellman backup or a visitation step reads each (state, action, successor) entry of the
table once; written as torch ops it also writes and re-reads an (S, A, K) temporary, and the
scatter of a visitation step serialises on atomic adds. These loops, parallel over chunks
of rows, do the same arithmetic in one pass with int32 indices and no temporaries. Each is
the compiled twin of a function of ``torch_irl.ops.reference`` (the wrappers with the
reference's signatures are in ``torch_irl.ops.compiled``):

- ``_expected_next``, ``_push``: E[v(s') | s, a] and its transpose (a gather through the
  transposed table, no atomics);
- ``_soft_sweep``: one soft Bellman backup fused with the two norms of the stopping rule;
- ``_pair_weights`` and ``_occupancy_sweep``: the weights π·P of a policy and the step
  u ← b + γ P_πᵀ u with its norms;
- ``_backward_induction`` and ``_finite_occupancy``: a finite horizon's H soft backups and
  its H-step forward recursion, each in one call; ``_finite_occupancy_rows``, the forward
  recursion on one thread for a small table, pushing mass through the table by rows;
- ``_log_softmax_rows`` and ``_log_softmax_grad``: log softmax(x/τ) over a small last axis
  and its vector-Jacobian product;
- ``_anderson_differences``: the vector work of an Anderson-accelerated step in parallel
  (``_anderson_pass`` over each chunk of states), and for a small history the whole step on
  one thread, ``_anderson_step``, with its least squares, ``_anderson_coefficients``;
- ``_valid_policy_rows``: the row checks of ``TabularMDP.check_policy``.

Every kernel but ``_finite_occupancy_rows`` (which pushes mass along the forward table's
rows) reads the table through one sparse product, ``_gather``, compiled for the layouts of
``torch_irl.ops.compiled.layout``; the exponentials and logarithms run as
vectorised loops (``torch_irl.ops.compiled.vecmath``). The gather lives in this file, not
its own: Numba checks a cached kernel against its own source file only, so a kernel and
the compiled code it inlines are kept together (``vecmath`` is the exception; see
docs/development.md). Defined only where Numba is installed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from torch_irl.ops.compiled.runtime import numba
from torch_irl.ops.compiled.vecmath import exp_array, log_array

if numba is not None:
    from numba import prange, types
    from numba.extending import overload
    from numba.np.numpy_support import as_dtype

__all__: list[str] = []  # compiled code, called through torch_irl.ops.compiled

if numba is not None:
    # Reassociation, contraction and approximate library functions ("afn": the sweeps'
    # exponentials and logarithms are vecmath's own, which it does not touch; the library
    # calls left are a terminal state's log of its number of allowed actions and a norm's
    # square root). No assumption of finite values: −inf marks disallowed actions.
    _jit = numba.njit(
        parallel=True, cache=True, nogil=True, fastmath={"reassoc", "contract", "afn"}
    )
    #: The same options on one thread, for a kernel written for small tables.
    _serial = numba.njit(cache=True, nogil=True, fastmath={"reassoc", "contract", "afn"})

    @numba.njit(cache=True, nogil=True)
    def _buffers(n_states: Any, n_actions: Any, dtype: Any) -> Any:  # pragma: no cover
        # Scratch for the vectorised passes over n_states states: two (n·A,) buffers and
        # four (n,) rows (the last, log_array's scratch). The finite-horizon backups take
        # one set per call (each chunk works on its part, H times over); a sweep takes one
        # per chunk, since a fresh (S·A,) set on every sweep would cost its page faults
        # (2 × 40 MB at 10⁶ states).
        n = n_states * n_actions
        return np.empty(n, dtype), np.empty(n, dtype), np.empty((4, n_states), dtype)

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
          x[col[i, k]], k_axis K zeros as ``layout.axis`` gives them;
        - (indptr, col, w, 0): CSR, row t = Σ_{indptr[t] ≤ j < indptr[t+1]} w[j] x[col[j]];
        - (ptr, row, col, w): blocked, the entries of block c (ptr[c]:ptr[c+1]) sorted by
          column, each adding w[j] x[col[j]] to its row lo + row[j] (rows lo..hi are block c).
          The rows start from the base and each entry adds its term scaled (a last pass
          out = base + scale · out over the block's rows was slower; docs/performance.md).

        The kernels unpack their table before a parallel loop and pass the four parts: arrays
        read from a tuple inside the loop are reloaded at every store (the compiler cannot
        tell that the store does not overwrite them; docs/development.md). The product is
        inlined into the kernel that calls it (a 10⁶-state soft sweep runs 2-30% faster than
        with the product called as a function), except in ``_expected_next`` and ``_push``
        (see ``_gather_apart``).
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

    @overload(_gather, jit_options=_gather_options, inline="always")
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

    @numba.njit(cache=True, **_gather_options)
    def _gather_apart(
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
        """``_gather`` as a function of its own, not inlined: for the two kernels that do
        nothing but the product, straight into their output (inlined there, the blocked
        product ran 6-10% slower; docs/performance.md)."""
        _gather(t0, t1, t2, t3, c, lo, hi, x, out, at, base, scale)

    @_jit
    def _expected_next(chunk: Any, forward: Any, v: Any, out: Any) -> None:  # pragma: no cover
        # out (S·A,): E[v(s') | s, a], chunks of states.
        n_actions = out.shape[0] // v.shape[0]
        t0, t1, t2, t3 = forward
        for c in prange((v.shape[0] + chunk - 1) // chunk):
            lo, hi = c * n_actions * chunk, min(v.shape[0], (c + 1) * chunk) * n_actions
            _gather_apart(t0, t1, t2, t3, c, lo, hi, v, out, lo, 0, 1)

    @_jit
    def _push(chunk: Any, incoming: Any, mass: Any, out: Any) -> None:  # pragma: no cover
        n = out.shape[0]
        t0, t1, t2, t3 = incoming
        for c in prange((n + chunk - 1) // chunk):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            _gather_apart(t0, t1, t2, t3, c, lo, hi, mass, out, lo, 0, 1)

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
        # zeros as layout.axis gives them.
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
            x, e, by_state = _buffers(hi - lo, n_actions, v.dtype)
            best, total, log_total, scratch = by_state[0], by_state[1], by_state[2], by_state[3]
            _gather(t0, t1, t2, t3, c, lo * n_actions, hi * n_actions, v, x, 0, r_flat, gamma)
            for s in range(lo, hi):
                j = (s - lo) * n_actions
                b = x[j]
                for a in range(1, n_actions):
                    b = max(b, x[j + a])
                best[s - lo] = b
                for a in range(n_actions):
                    x[j + a] = (x[j + a] - b) * inv_tau
            exp_array(x, e)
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
        policy: Any,
    ) -> None:  # pragma: no cover
        # values (H, S), q_out and log_pi (H, S, A) from V_H = last (S,); r is −inf on
        # disallowed actions; policy (H, S, A) receives π = e^x / Σ e^x (the exponentials
        # at hand), or nothing where it has no rows.
        horizon, n_states, n_actions = q_out.shape[0], q_out.shape[1], len(actions)
        n_chunks = (n_states + chunk - 1) // chunk
        # As in _soft_sweep: x holds q, then (q − max q)/τ, e its exponentials.
        x_all, e_all, by_state = _buffers(n_states, n_actions, values.dtype)
        t0, t1, t2, t3 = forward
        r_flat = r.reshape(-1)
        for t in range(horizon - 1, -1, -1):
            for c in prange(n_chunks):
                lo, hi = c * chunk, min(n_states, (c + 1) * chunk)
                x = x_all[lo * n_actions : hi * n_actions]
                e = e_all[lo * n_actions : hi * n_actions]
                total, log_total = by_state[0, lo:hi], by_state[1, lo:hi]
                scratch = by_state[3, lo:hi]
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
                exp_array(x, e)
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
                if policy.shape[0] > 0:
                    for s in range(lo, hi):
                        j = (s - lo) * n_actions
                        inv_total = 1 / total[s - lo]
                        for a in range(n_actions):
                            policy[t, s, a] = e[j + a] * inv_total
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
                            if policy.shape[0] > 0:
                                policy[t, s, a] = 1 / n_allowed

    @_jit
    def _finite_occupancy(
        chunk: Any,
        actions: Any,
        incoming: Any,
        policy: Any,
        state_source: Any,
        action_source: Any,
        gamma: Any,
        zero: Any,
        terminal: Any,
        states: Any,
        pairs: Any,
    ) -> None:  # pragma: no cover
        # policy (H or 1, S, A); action_source (H or 0, S, A); states (S,), pairs (S, A);
        # incoming: the transposed table with the source pairs as columns.
        horizon = state_source.shape[0]
        n_states, n_actions = pairs.shape[0], len(actions)
        n_chunks = (n_states + chunk - 1) // chunk
        carry = np.zeros(n_states, states.dtype)
        mass = np.zeros(n_states * n_actions, states.dtype)
        t0, t1, t2, t3 = incoming
        for t in range(horizon):
            tp = t if policy.shape[0] > 1 else 0
            for c in prange(n_chunks):
                lo, hi = c * chunk, min(n_states, (c + 1) * chunk)
                pi = policy[tp, lo:hi].reshape(-1)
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

    @_serial
    def _finite_occupancy_rows(
        actions: Any,
        forward: Any,
        policy: Any,
        state_source: Any,
        action_source: Any,
        gamma: Any,
        zero: Any,
        terminal: Any,
        states: Any,
        pairs: Any,
    ) -> None:  # pragma: no cover
        # _finite_occupancy on one thread, pushing each pair's mass forward through the
        # table by rows (forward: (k_axis, next_state (S·A, K), prob (S·A, K), 0)) instead of
        # gathering it through the transposed table: each time step reads the policy and the
        # table once, in order, with no CSR row bounds and no pair indices (on one thread,
        # 3.4× faster on a 5 × 5 grid with H = 20, 1.2× on 32 × 32 with H = 50;
        # docs/performance.md). The arguments are _finite_occupancy's.
        horizon = state_source.shape[0]
        n_states, n_actions = pairs.shape[0], len(actions)
        k_axis, next_state, prob = forward[0], forward[1], forward[2]
        n_succ = len(k_axis)
        carry = np.zeros(n_states, states.dtype)  # Σ mass · P into each state, before γ
        pushed = np.zeros(n_states, states.dtype)
        for t in range(horizon):
            tp = t if policy.shape[0] > 1 else 0
            pi = policy[tp].reshape(-1)
            pushed[:] = zero
            for s in range(n_states):
                live = not terminal[s]
                u = state_source[t, s] + gamma * carry[s] if live else zero
                states[s] += u
                for a in range(n_actions):
                    j = s * n_actions + a
                    m = pi[j] * u if live else zero  # (terminal rows: never read)
                    if action_source.shape[0] > 0:
                        m += action_source[t, s, a]
                    pairs[s, a] += m
                    for k in range(n_succ):
                        pushed[next_state[j, k]] += m * prob[j, k]
            carry, pushed = pushed, carry

    @_jit
    def _log_softmax_rows(chunk: Any, x: Any, inv_tau: Any, zero: Any, out: Any) -> None:
        # out[i] = (x[i] − max x[i])/τ − log Σ exp((x[i] − max x[i])/τ); rows of −inf stay.
        n, width = x.shape
        for c in prange((n + chunk - 1) // chunk):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            e = np.empty((hi - lo) * width, x.dtype)
            total = np.empty(hi - lo, x.dtype)
            log_total = np.empty_like(total)
            scratch = np.empty_like(total)
            for i in range(lo, hi):
                best = x[i, 0]
                for a in range(1, width):
                    best = max(best, x[i, a])
                for a in range(width):
                    out[i, a] = (x[i, a] - best) * inv_tau
            exp_array(out[lo:hi].reshape(-1), e)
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
            exp_array(y[lo:hi].reshape(-1), e)
            for i in range(lo, hi):
                total = zero
                for a in range(width):
                    total += g[i, a]
                j = (i - lo) * width
                for a in range(width):
                    out[i, a] = (g[i, a] - e[j + a] * total) * inv_tau

    @_serial
    def _anderson_pass(
        image: Any,
        x: Any,
        previous_image: Any,
        previous_residual: Any,
        residual: Any,
        d_images: Any,
        d_residuals: Any,
        head: Any,
        count: Any,
        lo: Any,
        hi: Any,
        row: Any,
        rhs: Any,
    ) -> Any:  # pragma: no cover
        # States lo..hi of an Anderson step's vector work: residual = image − x; for
        # count > 0 also the newest differences, in row head, and the dot products of the
        # first count rows of d_residuals with the newest row and with the residual, into
        # row and rhs; the sum of the squares of the residual. Sums in float64. The loops
        # index 1-D slices: indexing the (m, S) arrays by row and column in the loops made
        # the pass twice as slow.
        f, new_image, old = residual[lo:hi], image[lo:hi], x[lo:hi]
        total = 0.0
        for i in range(hi - lo):
            step = new_image[i] - old[i]
            f[i] = step
            total += step * step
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
                row[j] = dot_new
                rhs[j] = dot_residual
        return total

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
        # _anderson_pass over each chunk of states in parallel (each chunk's part of the
        # vectors stays in the cache between its loops): (‖f‖₂, the dot products of the
        # first count rows of d_residuals with the newest row and with the residual).
        n = image.shape[0]
        n_chunks = (n + chunk - 1) // chunk
        squares = np.zeros(n_chunks)
        row = np.zeros((n_chunks, count))
        rhs = np.zeros((n_chunks, count))
        for c in prange(n_chunks):
            lo, hi = c * chunk, min(n, (c + 1) * chunk)
            squares[c] = _anderson_pass(
                image,
                x,
                previous_image,
                previous_residual,
                residual,
                d_images,
                d_residuals,
                head,
                count,
                lo,
                hi,
                row[c],
                rhs[c],
            )
        return np.sqrt(squares.sum()), row.sum(axis=0), rhs.sum(axis=0)

    @_serial
    def _anderson_coefficients(
        gram: Any, row: Any, rhs: Any, norm: Any, rows: Any, state: Any, coef: Any
    ) -> Any:  # pragma: no cover
        # The small part of an Anderson step, as reference.anderson_step: the restart
        # test, the Gram matrix's newest row and column (row: the dot products of the rows
        # in use with the newest), state = [count, head, best] updated, and c (into coef)
        # from the regularised normal equations by Gaussian elimination with partial
        # pivoting (LAPACK's getrf and getrs for a matrix this small, as NumPy's solve);
        # the rows c has (0: a plain step).
        memory = gram.shape[0]
        count, head, best = int(state[0]), int(state[1]), state[2]
        if norm > 2 * best:
            count = head = 0
        elif rows > 0:
            count = rows
            for j in range(count):
                gram[head, j] = row[j]
                gram[j, head] = row[j]
            head = (head + 1) % memory
        state[2] = min(best, norm)
        state[0], state[1] = 0.0, 0.0
        if count == 0:
            return 0
        scale = gram[0, 0]
        for j in range(1, count):
            scale = max(scale, gram[j, j])
        if not scale > 0:
            return 0
        a = np.empty((count, count))
        for i in range(count):
            for j in range(count):
                a[i, j] = gram[i, j]
            a[i, i] += 1e-12 * scale
            coef[i] = rhs[i]
        for k in range(count):
            p = k
            for i in range(k + 1, count):
                if abs(a[i, k]) > abs(a[p, k]):
                    p = i
            if a[p, k] == 0.0:
                return 0
            if p != k:
                for j in range(count):
                    a[k, j], a[p, j] = a[p, j], a[k, j]
                coef[k], coef[p] = coef[p], coef[k]
            for i in range(k + 1, count):
                factor = a[i, k] / a[k, k]
                for j in range(k + 1, count):
                    a[i, j] -= factor * a[k, j]
                coef[i] -= factor * coef[k]
        for i in range(count - 1, -1, -1):
            acc = coef[i]
            for j in range(i + 1, count):
                acc -= a[i, j] * coef[j]
            coef[i] = acc / a[i, i]
        for i in range(count):
            if not (math.isfinite(coef[i]) and abs(coef[i]) <= 1e4):
                return 0
        state[0], state[1] = float(count), float(head)
        return count

    @_serial
    def _anderson_step(
        image: Any,
        x: Any,
        previous_image: Any,
        previous_residual: Any,
        residual: Any,
        d_images: Any,
        d_residuals: Any,
        gram: Any,
        mixed: Any,
        state: Any,
        first: Any,
    ) -> Any:  # pragma: no cover
        # One Anderson step on one thread for a small S (reference.anderson_step): the
        # differences and dot products (_anderson_pass over all states), then
        # _anderson_coefficients and the mix into ``mixed``. Returns (‖f‖₂, the rows
        # mixed: 0 for a plain step, whose iterate is image).
        n, memory = image.shape[0], d_images.shape[0]
        count, head = int(state[0]), int(state[1])
        rows = 0 if first else min(count + 1, memory)
        row = np.zeros(memory)
        rhs = np.zeros(memory)
        total = _anderson_pass(
            image,
            x,
            previous_image,
            previous_residual,
            residual,
            d_images,
            d_residuals,
            head,
            rows,
            0,
            n,
            row,
            rhs,
        )
        norm = np.sqrt(total)
        coef = np.empty(memory)
        used = _anderson_coefficients(gram, row, rhs, norm, rows, state, coef)
        for i in range(n if used else 0):
            acc = 0.0
            for j in range(used):
                acc += d_images[j, i] * coef[j]
            mixed[i] = image[i] - acc
        return norm, used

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
