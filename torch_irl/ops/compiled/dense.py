"""Newton's method on a small soft Bellman equation in one compiled call (Numba, one thread).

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

Kept in its own file: Numba checks a cached kernel against its own source file only, and
nothing here reads ``kernels.py``'s sparse product. Defined only where Numba is installed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from torch_irl.ops.compiled.runtime import numba

__all__: list[str] = []  # compiled code, called through torch_irl.ops.compiled

#: What ``_soft_newton`` reports in ``stats[0]``.
RUNNING, CONVERGED, STALLED, OUT_OF_ITERS, FAILED = 0, 1, 2, 3, 4

if numba is not None:
    _jit = numba.njit(cache=True, nogil=True)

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
