"""Small problems in one compiled call on the MDP's own (S, A, K) arrays (Numba, one
thread): Newton's method on a soft Bellman equation, and a whole MaxEnt step.

A Newton step of ``torch_irl.planning.newton`` is a soft backup, the matrix
A = I − γ P_π and a solve with it; on a few dozen states each piece is arithmetic of a few
microseconds, and the Python between them (the calls, their checks and conversions) costs
ten times that. ``_soft_newton`` runs the whole loop of ``planning.newton.soft_newton``
(the same iterates, the same stopping rule) on dense arrays in one call, and leaves the LU
factors of A at the returned policy, in LAPACK's layout, for the backward pass's adjoint
solve. The LU is Gaussian elimination with partial pivoting written out (S³/3
multiply-adds; below ``ops.NEWTON_COMPILED_MAX_STATES`` states it costs less than calling
LAPACK); its factors are those of LAPACK's ``getrf`` (row interchanges of whole rows, a
unit lower and an upper triangle in one column-major array, 0-based pivots as SciPy
reports them), so that ``scipy.linalg.lapack.dgetrs`` solves with them.

``_linear_maxent_step`` is a step of ``MaxEntIRL`` for a linear reward with Adam
(``ops.linear_maxent_step``): the reward, ``_soft_newton`` from the warm start, the
visitation by one solve with the same factors, the gradient and Adam. A finite horizon's
step, ``_linear_maxent_finite_step``, plans by its H soft backups and the forward recursion
instead (``_finite_plan``: ``_finite_backups`` and ``_finite_visitation``, the arithmetic
of ``kernels._backward_induction`` and ``kernels._finite_occupancy_rows``, keeping only
π_t and V_0, on a copy of the table with the states on the last axis, its successors read
once per state where the actions of each state share them, ``_shared``), with the
exponentials and logarithms of ``vecmath``. The two share the reward, the gradient and
the update (``_linear_reward``, ``_finish``, ``_update``).

Kept in its own file: Numba checks a cached kernel against its own source file only, and
nothing here reads ``kernels.py``'s sparse product (``vecmath`` is the exception, as for
``kernels.py``). Defined only where Numba is installed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from torch_irl.ops.compiled.runtime import numba
from torch_irl.ops.compiled.vecmath import exp_array, log_array

__all__: list[str] = []  # compiled code, called through torch_irl.ops.compiled

#: What ``_soft_newton`` reports in ``stats[0]``.
RUNNING, CONVERGED, STALLED, OUT_OF_ITERS, FAILED = 0, 1, 2, 3, 4

if numba is not None:
    _jit = numba.njit(cache=True, nogil=True)
    #: For the loops over a finite horizon's table and the features: reassociation (the
    #: sums and maxima vectorise) and contraction, no assumption of finite values (−inf
    #: marks disallowed actions), and NumPy's error model (no zero-division branch in the
    #: loops).
    _fast = numba.njit(
        cache=True, nogil=True, fastmath={"reassoc", "contract"}, error_model="numpy"
    )

    @_jit
    def _backup(
        next_state: Any,
        prob: Any,
        reward: Any,
        terminal: Any,
        gamma: float,
        tau: float,
        v: Any,
        image: Any,
        q: Any,
        log_pi: Any,
    ) -> Any:  # pragma: no cover - compiled
        # One soft backup from v with the reference's conventions (ops.reference): Q = −inf
        # on disallowed actions (the reward is −inf there), V = 0 and Q = 0 on a terminal
        # state's allowed actions; returns max|T(v) − v| and max|T(v)|.
        n_states, n_actions, n_succ = next_state.shape
        delta = 0.0
        size = 0.0
        for s in range(n_states):
            best = -np.inf
            for a in range(n_actions):
                r = reward[s, a]
                if r == -np.inf:
                    x = -np.inf
                elif terminal[s]:
                    x = 0.0
                else:
                    acc = 0.0
                    for k in range(n_succ):
                        acc += prob[s, a, k] * v[next_state[s, a, k]]
                    x = r + gamma * acc
                q[s, a] = x
                best = max(best, x)
            total = 0.0
            for a in range(n_actions):
                total += math.exp((q[s, a] - best) / tau)
            lse = math.log(total)
            for a in range(n_actions):
                log_pi[s, a] = (q[s, a] - best) / tau - lse
            value = 0.0 if terminal[s] else best + tau * lse
            image[s] = value
            delta = max(delta, abs(value - v[s]))
            size = max(size, abs(value))
        return delta, size

    @_jit
    def _factor(
        next_state: Any,
        prob: Any,
        terminal: Any,
        gamma: float,
        log_pi: Any,
        lu: Any,
        piv: Any,
        row: Any,
    ) -> bool:  # pragma: no cover - compiled
        # LU of A = I − γ P_π (rows and columns of terminal states those of the identity),
        # with lu[j, i] = A[i, j] (lu.T is A in column-major order, as LAPACK holds it).
        # The update of the trailing columns reads the pivot column's multipliers from the
        # buffer ``row`` (not from lu, which the compiler must assume it may alias) and
        # updates two columns at once, skipping pairs with nothing to add (the bus engine's
        # chains leave most of them empty): 2-3 times faster than a plain loop, and as fast
        # as LAPACK's getrf at 64 states, 1.4× its time at 96-128 (docs/performance.md).
        n_states, n_actions, n_succ = next_state.shape
        lu[:, :] = 0.0
        for s in range(n_states):
            lu[s, s] = 1.0
            if terminal[s]:
                continue
            for a in range(n_actions):
                p = math.exp(log_pi[s, a])
                if p == 0.0:
                    continue
                for k in range(n_succ):
                    t = next_state[s, a, k]
                    if not terminal[t]:
                        lu[t, s] -= gamma * p * prob[s, a, k]
        for k in range(n_states):
            pivot = k
            largest = abs(lu[k, k])
            for i in range(k + 1, n_states):
                if abs(lu[k, i]) > largest:
                    largest = abs(lu[k, i])
                    pivot = i
            piv[k] = pivot
            if pivot != k:
                for j in range(n_states):
                    lu[j, k], lu[j, pivot] = lu[j, pivot], lu[j, k]
            d = lu[k, k]
            if d == 0.0 or not math.isfinite(d):
                return False
            m = n_states - k - 1
            for i in range(m):
                lu[k, k + 1 + i] /= d
                row[i] = lu[k, k + 1 + i]
            j = k + 1
            while j + 1 < n_states:
                f = lu[j, k]
                g = lu[j + 1, k]
                if f != 0.0 or g != 0.0:
                    first = lu[j, k + 1 :]
                    second = lu[j + 1, k + 1 :]
                    for i in range(m):
                        x = row[i]
                        first[i] -= x * f
                        second[i] -= x * g
                j += 2
            if j < n_states:
                f = lu[j, k]
                if f != 0.0:
                    last = lu[j, k + 1 :]
                    for i in range(m):
                        last[i] -= row[i] * f
        return True

    @_jit
    def _lu_solve(lu: Any, piv: Any, b: Any) -> None:  # pragma: no cover - compiled
        # x with A x = b, in place in b, from _factor's A = P L U (the adjoint's Aᵀ solve
        # is LAPACK's getrs with the same factors, planning.newton.PolicySystem).
        n = len(b)
        for k in range(n):
            b[k], b[piv[k]] = b[piv[k]], b[k]
        for k in range(n):
            x = b[k]
            for i in range(k + 1, n):
                b[i] -= lu[k, i] * x
        for k in range(n - 1, -1, -1):
            b[k] /= lu[k, k]
            x = b[k]
            for i in range(k):
                b[i] -= lu[k, i] * x

    @_jit
    def _lu_solve_transposed(lu: Any, piv: Any, b: Any) -> None:  # pragma: no cover - compiled
        # x with Aᵀ x = b, in place in b, from _factor's P A = L U: Aᵀ = Uᵀ Lᵀ P, so Uᵀ y = b
        # (forward), Lᵀ z = y (backward, unit diagonal), x = Pᵀ z (the interchanges in
        # reverse order); each triangle read along lu's rows, where its columns lie.
        n = len(b)
        for k in range(n):
            x = b[k]
            for i in range(k):
                x -= lu[k, i] * b[i]
            b[k] = x / lu[k, k]
        for k in range(n - 1, -1, -1):
            x = b[k]
            for i in range(k + 1, n):
                x -= lu[k, i] * b[i]
            b[k] = x
        for k in range(n - 1, -1, -1):
            b[k], b[piv[k]] = b[piv[k]], b[k]

    @_jit
    def _soft_newton(
        next_state: Any,
        prob: Any,
        reward: Any,
        terminal: Any,
        gamma: float,
        tau: float,
        tol: float,
        eps: float,
        max_iters: int,
        max_steps: int,
        patience: int,
        v: Any,
        image: Any,
        q: Any,
        log_pi: Any,
        lu: Any,
        piv: Any,
        stats: Any,
    ) -> None:  # pragma: no cover - compiled
        # planning.newton.soft_newton for γ < 1 with a dense LU and no sweeps first: backups
        # from v (overwritten by the iterates), a Newton step while the stopping rule
        # (planning.bellman.Stopping) does not hold. stats: status, backups, Newton steps,
        # the last step's max|T(v) − v| and max|T(v)|, and whether lu holds the factors at
        # the returned policy.
        n = 0
        steps = 0
        stalled = 0
        status = RUNNING
        step = np.empty_like(v)
        row = np.empty_like(v)  # (_factor's buffer)
        delta = 0.0
        size = 0.0
        while status == RUNNING:
            n += 1
            delta, size = _backup(
                next_state, prob, reward, terminal, gamma, tau, v, image, q, log_pi
            )
            scale = max(1.0, size)
            if delta == 0.0 or gamma / (1.0 - gamma) * delta <= tol * scale:
                status = CONVERGED
                break
            stalled = stalled + 1 if delta <= 8.0 * eps * scale else 0
            if stalled >= patience:
                status = STALLED
                break
            if n >= max_iters:
                status = OUT_OF_ITERS
                break
            if steps == max_steps:
                status = FAILED
                break
            if not _factor(next_state, prob, terminal, gamma, log_pi, lu, piv, row):
                status = FAILED
                break
            for s in range(len(v)):
                step[s] = image[s] - v[s]
            _lu_solve(lu, piv, step)
            steps += 1
            for s in range(len(v)):
                if not math.isfinite(step[s]):
                    status = FAILED
            if status == FAILED:
                break
            for s in range(len(v)):
                v[s] += step[s]
        factored = 0.0
        if status != FAILED and _factor(next_state, prob, terminal, gamma, log_pi, lu, piv, row):
            factored = 1.0
        stats[0] = status
        stats[1] = n
        stats[2] = steps
        stats[3] = delta
        stats[4] = size
        stats[5] = factored

    @_jit
    def _adam(
        p: Any, g: Any, m: Any, v: Any, out: Any, hyper: Any
    ) -> bool:  # pragma: no cover - compiled
        # One step of torch.optim.Adam (single tensor; amsgrad and maximize off, weight
        # decay added to the gradient) from p, g, m, v into out[0] (p), out[1] (m), out[2]
        # (v); hyper: 1 − β1, β2, 1 − β2, lr/(1 − β1ᵗ), √(1 − β2ᵗ), eps, weight decay.
        # Whether every new parameter is finite.
        lerp, beta2, rest2, step_size, root2, eps, decay = (
            hyper[0],
            hyper[1],
            hyper[2],
            hyper[3],
            hyper[4],
            hyper[5],
            hyper[6],
        )
        finite = True
        for i in range(len(p)):
            x = g[i] + decay * p[i] if decay != 0.0 else g[i]
            mi = m[i] + lerp * (x - m[i])  # (torch's lerp, to rounding)
            vi = v[i] * beta2 + rest2 * x * x
            pi = p[i] + -step_size * (mi / (math.sqrt(vi) / root2 + eps))
            out[0, i], out[1, i], out[2, i] = pi, mi, vi
            finite = finite and math.isfinite(pi)
        return finite

    @_jit
    def _penalised(p: Any, grad: Any, l1: float, l2: float) -> float:  # pragma: no cover
        # λ₁‖p‖₁ + λ₂‖p‖² of one parameter, its gradient added to grad (∂|x| = sign x, 0 at
        # 0, as autograd's).
        total = 0.0
        if l1 != 0.0:
            acc = 0.0
            for i in range(len(p)):
                acc += abs(p[i])
            total += l1 * acc
        if l2 != 0.0:
            acc = 0.0
            for i in range(len(p)):
                acc += p[i] * p[i]
            total += l2 * acc
        if l1 != 0.0 or l2 != 0.0:
            for i in range(len(p)):
                sign = 1.0 if p[i] > 0 else (-1.0 if p[i] < 0 else 0.0)
                grad[i] += l1 * sign + l2 * (2.0 * p[i])
        return total

    @_fast
    def _linear_reward(
        features: Any, weight: Any, bias: Any, allowed: Any, r: Any, reward: Any, column: Any
    ) -> tuple[bool, float, float, bool]:  # pragma: no cover - compiled
        # r = Φw (+ b) for (S, F) features (the product vectorised: reassociated, as the
        # reference's BLAS product is) and the (S, A) reward, r(s) on allowed actions and
        # −inf elsewhere; whether every r(s) is finite, min r, max r, and whether every
        # row of Φ has at most one nonzero entry (one-hot, macro-cell or indicator
        # features), found in the same pass: then column[s] is the column of row s's
        # nonzero (−1 for a zero row), and _update forms Φᵀg from those S entries without
        # reading Φ again. The nonzeros are counted only while every row so far has at
        # most one (a dense Φ's first row ends the count). Φw of a 1024 × 1024 Φ: 0.16
        # ms dense, as without the count; 0.21 ms one-hot, whose Φᵀg then costs
        # microseconds instead of 0.16 ms.
        low, high = np.inf, -np.inf
        single = True
        for s in range(len(r)):
            acc = 0.0
            if single:
                count = 0
                where = 0
                for f in range(len(weight)):
                    x = features[s, f]
                    acc += x * weight[f]
                    nonzero = x != 0.0
                    count += nonzero
                    where += f if nonzero else 0
                column[s] = where if count else -1
                single = count <= 1
                if not single:
                    # Summed again as the rows below are (the counting loop vectorises
                    # with another order of the sum), so that equal rows get equal r.
                    acc = 0.0
                    for f in range(len(weight)):
                        acc += features[s, f] * weight[f]
            else:
                for f in range(len(weight)):
                    acc += features[s, f] * weight[f]
            if len(bias):
                acc += bias[0]
            if not math.isfinite(acc):
                return False, low, high, single
            r[s] = acc
            low, high = min(low, acc), max(high, acc)
            for a in range(reward.shape[1]):
                reward[s, a] = acc if allowed[s, a] else -np.inf
        return True, low, high, single

    @_jit
    def _finish(
        features: Any,
        column: Any,
        single: bool,
        weight: Any,
        bias: Any,
        r: Any,
        d: Any,
        v: Any,
        expert: Any,
        start: Any,
        objective: Any,
        adam: Any,
        m_w: Any,
        v_w: Any,
        m_b: Any,
        v_b: Any,
        grad_w: Any,
        grad_b: Any,
        stats: Any,
    ) -> bool:  # pragma: no cover - compiled
        # The end of a MaxEnt step from the reward r, the visitation D and the values V:
        # the scaled gradient in r, g = −(μ̃ − D)/scale, the dual r·μ̃ − p₀·V and the gaps,
        # then _update. Where it writes, stats[0] = 1 and stats[4:9] the objective, loss,
        # gradient norm and the gaps ‖μ̃ − D‖₁, ‖μ̃ − D‖∞ (stats[9], the reward's range, is
        # the caller's). Whether it wrote.
        scale = objective[0]
        g = np.empty(len(r))
        matched = 0.0
        start_value = 0.0
        gap_l1 = 0.0
        gap_linf = 0.0
        for s in range(len(r)):
            gap = expert[s] - d[s]
            g[s] = -gap / scale
            matched += r[s] * expert[s]
            start_value += start[s] * v[s]
            gap_l1 += abs(gap)
            gap_linf = max(gap_linf, abs(gap))
        dual = matched - start_value
        done, loss, norm = _update(
            features,
            column,
            single,
            weight,
            bias,
            g,
            -dual / scale,
            objective,
            adam,
            m_w,
            v_w,
            m_b,
            v_b,
            grad_w,
            grad_b,
        )
        if done:
            stats[0] = 1.0
            stats[4], stats[5], stats[6], stats[7], stats[8] = dual, loss, norm, gap_l1, gap_linf
        return done

    @_jit
    def _update(
        features: Any,
        column: Any,
        single: bool,
        weight: Any,
        bias: Any,
        g: Any,
        loss: float,
        objective: Any,
        adam: Any,
        m_w: Any,
        v_w: Any,
        m_b: Any,
        v_b: Any,
        grad_w: Any,
        grad_b: Any,
    ) -> tuple[bool, float, float]:  # pragma: no cover - compiled
        # The end of a MaxEnt step from the gradient g in r: Φᵀg (from the nonzeros
        # column[s] alone where ``single``, _linear_reward says; the same sums, in the same
        # order, less the zero terms) (+ Σg for the bias), the
        # penalty's gradient and value added (to the loss), the norm, clipping and Adam.
        # Where all of it is finite the gradients, parameters and moments take their new
        # values; otherwise nothing is written. Returns (written, loss, norm).
        gw = np.zeros(len(weight))  # (the gradients are written with the parameters)
        gb = np.empty(len(bias))
        zero_terms = 0.0  # (0, or NaN where a zero row's g is not finite, as 0·g is)
        if single:  # (each row's one nonzero, column[s], from _linear_reward)
            for s in range(len(g)):
                f = column[s]
                if f >= 0:
                    gw[f] += features[s, f] * g[s]
                else:
                    zero_terms += 0.0 * g[s]
        else:
            for s in range(len(g)):  # (by rows of Φ: each sum still runs over s in order)
                gs = g[s]
                for f in range(len(weight)):
                    gw[f] += features[s, f] * gs
        if len(bias):
            acc = 0.0
            for s in range(len(g)):
                acc += g[s]
            gb[0] = acc
        loss += _penalised(weight, gw, objective[1], objective[2])
        loss += _penalised(bias, gb, objective[1], objective[2])
        norm = 0.0
        for f in range(len(weight)):
            norm += gw[f] * gw[f]
        for i in range(len(bias)):
            norm += gb[i] * gb[i]
        norm = math.sqrt(norm) + zero_terms
        if not (math.isfinite(loss) and math.isfinite(norm)):
            return False, loss, norm
        clip = objective[3]
        if clip > 0.0:
            coef = min(clip / (norm + 1e-6), 1.0)  # (torch.nn.utils.clip_grad_norm_)
            for f in range(len(weight)):
                gw[f] *= coef
            for i in range(len(bias)):
                gb[i] *= coef
        new_w = np.empty((3, len(weight)))
        new_b = np.empty((3, len(bias)))
        if not _adam(weight, gw, m_w, v_w, new_w, adam):
            return False, loss, norm
        if not _adam(bias, gb, m_b, v_b, new_b, adam):
            return False, loss, norm
        grad_w[:] = gw
        grad_b[:] = gb
        weight[:] = new_w[0]
        m_w[:] = new_w[1]
        v_w[:] = new_w[2]
        bias[:] = new_b[0]
        m_b[:] = new_b[1]
        v_b[:] = new_b[2]
        return True, loss, norm

    @_jit
    def _linear_maxent_step(
        next_state: Any,
        prob: Any,
        terminal: Any,
        allowed: Any,
        gamma: float,
        planner: Any,
        values: Any,
        adjoint: Any,
        features: Any,
        weight: Any,
        bias: Any,
        expert: Any,
        start: Any,
        objective: Any,
        adam: Any,
        m_w: Any,
        v_w: Any,
        m_b: Any,
        v_b: Any,
        grad_w: Any,
        grad_b: Any,
        stats: Any,
    ) -> None:  # pragma: no cover - compiled
        # One step of MaxEntIRL for r = Φw (+ b) with Adam (trainers.fused): the reward,
        # Newton's method from the warm start ``values`` (_soft_newton), the visitation
        # D = π·u with (I − γP_π)ᵀ u = p₀, the gradient Φᵀ(D − μ̃)/scale (+ the
        # penalty's), clipping, and Adam. planner: τ, tol, eps, max_iters, max_steps,
        # patience; objective: scale, λ₁, λ₂, the clipping norm (≤ 0: none); m_*, v_*:
        # Adam's moments. Where the step completes (stats[0] = 1) the parameters, moments
        # and gradients take their new values and ``values`` and ``adjoint`` the solution V
        # and u; anything the reference would warn or raise about (a non-finite reward,
        # loss, gradient or parameter, a solve that did not converge) leaves all of them as
        # they were, stats[0] = 0. The warm start is read as 0 on terminal states.
        # stats: done, Newton's status, backups, Newton steps, objective, loss, gradient
        # norm, ‖μ̃ − D‖₁, ‖μ̃ − D‖∞, max r − min r.
        n_states, n_actions, _ = next_state.shape
        stats[0] = 0.0
        r = np.empty(n_states)
        reward = np.empty((n_states, n_actions))
        column = np.empty(n_states, dtype=np.int64)
        finite, low, high, single = _linear_reward(
            features, weight, bias, allowed, r, reward, column
        )
        if not finite:
            return
        stats[9] = high - low
        q = np.empty((n_states, n_actions))
        log_pi = np.empty((n_states, n_actions))
        lu = np.empty((n_states, n_states))
        piv = np.empty(n_states, dtype=np.int32)
        newton = np.empty(6)
        v = np.empty(n_states)  # (the iterates, from the warm start: 0 on terminal states)
        for s in range(n_states):
            v[s] = 0.0 if terminal[s] else values[s]
        image = np.empty(n_states)
        _soft_newton(
            next_state,
            prob,
            reward,
            terminal,
            gamma,
            planner[0],
            planner[1],
            planner[2],
            int(planner[3]),
            int(planner[4]),
            int(planner[5]),
            v,
            image,
            q,
            log_pi,
            lu,
            piv,
            newton,
        )
        stats[1], stats[2], stats[3] = newton[0], newton[1], newton[2]
        if newton[0] != CONVERGED or newton[5] == 0.0:
            return
        u = np.empty(n_states)
        for s in range(n_states):
            u[s] = 0.0 if terminal[s] else start[s]
        _lu_solve_transposed(lu, piv, u)
        d = np.zeros(n_states)
        for s in range(n_states):
            if not terminal[s]:
                for a in range(n_actions):
                    d[s] += math.exp(log_pi[s, a]) * u[s]
        if _finish(
            features,
            column,
            single,
            weight,
            bias,
            r,
            d,
            image,
            expert,
            start,
            objective,
            adam,
            m_w,
            v_w,
            m_b,
            v_b,
            grad_w,
            grad_b,
            stats,
        ):
            values[:] = image
            adjoint[:] = u

    @_jit
    def _shared(next_state: Any) -> bool:  # pragma: no cover - compiled
        # Whether every action of every state lists the same successors in the same order
        # (a grid world's canonical table: the neighbours of the state, whichever move is
        # intended). (A state's mismatches counted without a branch: 13 µs for a 32 × 32
        # grid's 25,600 entries, 30 µs with a return at the first mismatch.)
        for s in range(next_state.shape[0]):
            row = next_state[s]
            mismatches = 0
            for a in range(1, row.shape[0]):
                for k in range(row.shape[1]):
                    mismatches += row[a, k] != row[0, k]
            if mismatches:
                return False
        return True

    @_jit
    def _terminal_rows(terminal: Any, reward: Any, v: Any, pi: Any) -> None:  # pragma: no cover
        # A backup's terminal states: V = 0 and π (S, A) uniform over the allowed actions
        # (those of reward > −inf).
        n_states, n_actions = reward.shape
        for s in range(n_states):
            if terminal[s]:
                v[s] = 0.0
                n_allowed = 0
                for a in range(n_actions):
                    if reward[s, a] > -np.inf:
                        n_allowed += 1
                for a in range(n_actions):
                    pi[s, a] = 1.0 / n_allowed if reward[s, a] > -np.inf else 0.0

    @_fast
    def _finite_backups(
        actions: Any,
        successors: Any,
        index: Any,
        table: Any,
        terminal: Any,
        reward: Any,
        gamma: float,
        tau: float,
        policy: Any,
    ) -> Any:  # pragma: no cover - compiled
        # A finite horizon's H = len(policy) soft backups from V_H = 0, as
        # kernels._backward_induction computes them (the reference's conventions: reward
        # −inf on disallowed actions; on a terminal state V = 0 and π uniform over the
        # allowed actions), on one thread, keeping only π_t (into policy[t], (A, S)) and V_0
        # (returned). The table has the states on its last axis (_finite_plan): table
        # (A, K, S) the probabilities, index the successors, (A, K, S), or (K, S) where the
        # actions of each state share them (each successor's value then gathered once per
        # state, not once per action). Each pass runs over all the states, one vectorised
        # loop: each action's q as K multiply-adds of whole rows, the maximum, the
        # exponentials, their sums, the logarithms and π. actions, successors: A and K
        # zeros as layout.axis gives them (a tuple for a large table: the loops unroll).
        n_states, n_actions, n_succ = len(terminal), len(actions), len(successors)
        inv_tau = 1.0 / tau
        r = np.empty((n_actions, n_states))
        for a in range(n_actions):
            r_a = r[a]
            for s in range(n_states):
                r_a[s] = reward[s, a]
        near = np.empty((n_succ, n_states))
        v_next = np.zeros(n_states)
        v = np.empty(n_states)
        x = np.empty((n_actions, n_states))
        e = np.empty((n_actions, n_states))
        scratch = np.empty(n_states)  # (log_array's)
        best = np.empty(n_states)
        total = np.empty(n_states)
        log_total = np.empty(n_states)
        for t in range(len(policy) - 1, -1, -1):
            # q = r + γ E[V_{t+1}(s')], then (q − max q)/τ, its exponentials and the
            # logarithms of their sums.
            if index.ndim == 2:  # (a branch chosen when Numba compiles)
                for k in range(n_succ):
                    near_k, index_k = near[k], index[k]
                    for s in range(n_states):
                        near_k[s] = v_next[index_k[s]]
            for a in range(n_actions):
                x_a = x[a]
                x_a[:] = 0.0
                for k in range(n_succ):
                    table_ak = table[a, k]
                    if index.ndim == 2:
                        near_k = near[k]
                        for s in range(n_states):
                            x_a[s] += table_ak[s] * near_k[s]
                    else:
                        index_ak = index[a, k]
                        for s in range(n_states):
                            x_a[s] += table_ak[s] * v_next[index_ak[s]]
                r_a = r[a]
                if a == 0:
                    for s in range(n_states):
                        q = r_a[s] + gamma * x_a[s]
                        x_a[s] = q
                        best[s] = q
                else:
                    for s in range(n_states):
                        q = r_a[s] + gamma * x_a[s]
                        x_a[s] = q
                        best[s] = max(best[s], q)
            for a in range(n_actions):
                x_a = x[a]
                for s in range(n_states):
                    x_a[s] = (x_a[s] - best[s]) * inv_tau
            exp_array(x.reshape(-1), e.reshape(-1))
            total[:] = e[0]
            for a in range(1, n_actions):
                e_a = e[a]
                for s in range(n_states):
                    total[s] += e_a[s]
            log_array(total, log_total, scratch)
            for s in range(n_states):
                v[s] = best[s] + tau * log_total[s]
                total[s] = 1.0 / total[s]
            pi = policy[t]
            for a in range(n_actions):
                e_a, pi_a = e[a], pi[a]
                for s in range(n_states):
                    pi_a[s] = e_a[s] * total[s]
            _terminal_rows(terminal, reward, v, pi.T)
            v_next, v = v, v_next
        return v_next

    @_fast
    def _finite_visitation(
        actions: Any,
        successors: Any,
        index: Any,
        table: Any,
        terminal: Any,
        gamma: float,
        policy: Any,
        start: Any,
        d: Any,
    ) -> None:  # pragma: no cover - compiled
        # D(s) = Σ_t Σ_a π_t(a|s) u_t(s) with u_0 = p₀ and u_{t+1} = γ P_πtᵀ u_t (0 on
        # terminal states): the forward recursion of kernels._finite_occupancy_rows, summed
        # over actions, added to d, on _finite_backups' layout. Each pair's mass
        # m = π_t(a|s) u_t(s) as whole rows, then pushed along the table's entries; with
        # (K, S) successors shared by the actions, the mass Σ_a m P(k | s, a) that a state
        # sends to its k-th successor is summed first and added once (K stores a state
        # instead of A·K).
        n_states, n_actions, n_succ = len(terminal), len(actions), len(successors)
        horizon = len(policy)
        carry = np.zeros(n_states)  # Σ mass · P into each state, before γ
        pushed = np.empty(n_states)
        u = np.empty(n_states)
        mass = np.empty((n_actions, n_states))
        sent = np.empty(n_states)
        for t in range(horizon):
            pi = policy[t]
            for s in range(n_states):
                if terminal[s]:
                    u[s] = 0.0
                else:
                    u[s] = start[s] + gamma * carry[s] if t == 0 else gamma * carry[s]
            for a in range(n_actions):
                pi_a, mass_a = pi[a], mass[a]
                for s in range(n_states):
                    m = pi_a[s] * u[s]
                    mass_a[s] = m
                    d[s] += m
            if t + 1 == horizon:
                break
            pushed[:] = 0.0
            if index.ndim == 2:
                for k in range(n_succ):
                    sent[:] = 0.0
                    for a in range(n_actions):
                        mass_a, table_ak = mass[a], table[a, k]
                        for s in range(n_states):
                            sent[s] += mass_a[s] * table_ak[s]
                    index_k = index[k]
                    for s in range(n_states):
                        pushed[index_k[s]] += sent[s]
            else:
                for a in range(n_actions):
                    mass_a = mass[a]
                    for k in range(n_succ):
                        table_ak, index_ak = table[a, k], index[a, k]
                        for s in range(n_states):
                            pushed[index_ak[s]] += mass_a[s] * table_ak[s]
            carry, pushed = pushed, carry

    @_jit
    def _states_last(x: Any) -> Any:  # pragma: no cover - compiled
        # A copy of the (S, A, K) array x as (A, K, S), written row by row (2.6 times faster
        # than state by state).
        n_states, n_actions, n_succ = x.shape
        out = np.empty((n_actions, n_succ, n_states), dtype=x.dtype)
        for a in range(n_actions):
            for k in range(n_succ):
                out_ak = out[a, k]
                for s in range(n_states):
                    out_ak[s] = x[s, a, k]
        return out

    @_fast
    def _finite_plan(
        actions: Any,
        successors: Any,
        next_state: Any,
        prob: Any,
        terminal: Any,
        reward: Any,
        gamma: float,
        tau: float,
        policy: Any,
        start: Any,
        d: Any,
    ) -> Any:  # pragma: no cover - compiled
        # The H backups (π_t into the (H, A, S) scratch policy; V_0 returned) and the
        # visitation from p₀ into d, on the MDP's (S, A, K) table copied with the states on
        # the last axis at every call (28-38 µs at 32 × 32, 25,600 entries; a copy taken at
        # every call is never stale): the probabilities (A, K, S), and the successors
        # (A, K, S), or (K, S) where the actions of each state share them (_shared, checked
        # at every call).
        table = _states_last(prob)
        if _shared(next_state):
            index = _states_last(next_state[:, :1, :])[0]
            v0 = _finite_backups(
                actions, successors, index, table, terminal, reward, gamma, tau, policy
            )
            _finite_visitation(actions, successors, index, table, terminal, gamma, policy, start, d)
            return v0
        own = _states_last(next_state)
        v0 = _finite_backups(actions, successors, own, table, terminal, reward, gamma, tau, policy)
        _finite_visitation(actions, successors, own, table, terminal, gamma, policy, start, d)
        return v0

    @_fast
    def _linear_maxent_finite_step(
        actions: Any,
        successors: Any,
        next_state: Any,
        prob: Any,
        terminal: Any,
        allowed: Any,
        gamma: float,
        tau: float,
        policy: Any,
        features: Any,
        weight: Any,
        bias: Any,
        expert: Any,
        start: Any,
        objective: Any,
        adam: Any,
        m_w: Any,
        v_w: Any,
        m_b: Any,
        v_b: Any,
        grad_w: Any,
        grad_b: Any,
        stats: Any,
    ) -> None:  # pragma: no cover - compiled
        # _linear_maxent_step for a finite horizon H = len(policy): the reward, then
        # _finite_plan (the H soft backups, π_t into the (H, A, S) scratch ``policy``, and
        # the visitation D by the forward recursion from p₀), then the gradient, the
        # penalty, clipping and Adam as there. The
        # arguments and stats are _linear_maxent_step's (stats[1] = 1, the backups H,
        # Newton steps 0), with τ given alone and no warm start.
        n_states, n_actions = len(terminal), len(actions)
        stats[0] = 0.0
        r = np.empty(n_states)
        reward = np.empty((n_states, n_actions))
        column = np.empty(n_states, dtype=np.int64)
        finite, low, high, single = _linear_reward(
            features, weight, bias, allowed, r, reward, column
        )
        if not finite:
            return
        stats[1], stats[2], stats[3], stats[9] = 1.0, len(policy), 0.0, high - low
        d = np.zeros(n_states)
        v0 = _finite_plan(
            actions, successors, next_state, prob, terminal, reward, gamma, tau, policy, start, d
        )
        _finish(
            features,
            column,
            single,
            weight,
            bias,
            r,
            d,
            v0,
            expert,
            start,
            objective,
            adam,
            m_w,
            v_w,
            m_b,
            v_b,
            grad_w,
            grad_b,
            stats,
        )
