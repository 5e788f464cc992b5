"""Proximal-gradient solvers for smooth convex losses with an L1 term.

    minimise f(θ) + g(θ),   f smooth and convex,   g = λ‖θ‖₁ or the indicator of ‖θ‖₁ ≤ B.

:func:`proximal_gradient` is FISTA (Beck & Teboulle 2009, "A fast iterative
shrinkage-thresholding algorithm", with backtracking) made monotone by a restart whenever a
step would increase the objective (O'Donoghue & Candès 2015). Its prox is
:func:`soft_threshold` for the penalised form and :func:`project_l1_ball` (Duchi et al. 2008,
"Efficient projections onto the ℓ1-ball", Figure 1) for the constrained form, where FISTA is
accelerated projected gradient.

:func:`proximal_newton` (Lee, Sun & Saunders 2014, "Proximal Newton-type methods for
minimizing composite functions") minimises, at each iterate, the exact second-order model of
f plus g, by the same FISTA on that quadratic (no pass over the data), then takes a
backtracking line search on the true objective. For a few hundred parameters the Hessian is
cheap, and the method converges in tens of iterations where plain FISTA needs tens of
thousands on ill-conditioned problems (a near-deterministic logistic policy).

The stopping rule of both is the prox-gradient mapping, G(θ) = L·(θ − prox(θ − ∇f(θ)/L)): it
is zero exactly at a minimiser, and ‖G(θ)‖∞ ≤ tol is the stated tolerance.

The solvers work on small float64 NumPy vectors on the CPU (a few hundred parameters; per
operation NumPy costs a fifth of torch at this size); the caller's f may compute on any
device.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ProxResult",
    "project_l1_ball",
    "proximal_gradient",
    "proximal_newton",
    "soft_threshold",
]

#: f(θ) → (value, gradient).
Smooth = Callable[[np.ndarray], tuple[float, np.ndarray]]
#: f(θ) → (value, gradient, Hessian).
Twice = Callable[[np.ndarray], tuple[float, np.ndarray, np.ndarray]]
#: prox(v, step) → argmin_θ g(θ) + ‖θ − v‖²/(2·step).
Prox = Callable[[np.ndarray, float], np.ndarray]


def soft_threshold(v: np.ndarray, threshold: float) -> np.ndarray:
    """The prox of threshold·‖θ‖₁: sign(v)·max(|v| − threshold, 0)."""
    return np.sign(v) * np.maximum(np.abs(v) - threshold, 0.0)


def project_l1_ball(v: np.ndarray, radius: float) -> np.ndarray:
    """The Euclidean projection of (1-D) v onto {θ : ‖θ‖₁ ≤ radius}, radius ≥ 0.

    Sort-based (Duchi et al. 2008): θ = sign(v)·max(|v| − η, 0), where η ≥ 0 is the
    threshold at which the result has norm ``radius`` (η = 0 when v is inside the ball).
    """
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    if radius == 0:
        return np.zeros_like(v)
    u = np.sort(np.abs(v))[::-1]
    css = np.cumsum(u)
    j = np.arange(1, u.size + 1)
    # u_j − (css_j − r)/j > 0 holds exactly for j ≤ ρ (it is monotone in j for sorted u).
    rho = int(np.count_nonzero(u - (css - radius) / j > 0)) - 1
    eta = max(float(css[rho] - radius) / (rho + 1), 0.0)
    return soft_threshold(v, eta)


@dataclass(frozen=True)
class ProxResult:
    """What :func:`proximal_gradient` returns.

    Attributes:
        x: the solution.
        value: f(x) (the smooth part; add g yourself, it is known in closed form).
        optimality: ‖G‖∞, the prox-gradient mapping at the point the last step started
            from (the returned x is that step's result, with an objective no worse).
        n_iters: iterations taken.
        converged: optimality ≤ tol within ``max_iters``.
        lipschitz: the final step-size constant L (a good start for a related problem).
    """

    x: np.ndarray
    value: float
    optimality: float
    n_iters: int
    converged: bool
    lipschitz: float


def proximal_gradient(
    f: Smooth,
    prox: Prox,
    x0: np.ndarray,
    *,
    penalty: Callable[[np.ndarray], float] = lambda x: 0.0,
    tol: float = 1e-8,
    max_iters: int = 10_000,
    lipschitz: float = 1.0,
) -> ProxResult:
    """Minimise f + g by monotone FISTA with backtracking.

    Args:
        f: the smooth part, returning (value, gradient).
        prox: the prox of g (:func:`soft_threshold` or :func:`project_l1_ball` wrapped).
        x0: the start (e.g. the previous solution along a regularisation path); it should
            be feasible for a constraint (prox it first otherwise).
        penalty: g(θ), for the monotone test on f + g (0 for an indicator at feasible points).
        tol: stop when ‖G(x)‖∞ ≤ tol.
        max_iters: most iterations.
        lipschitz: initial estimate of the Lipschitz constant of ∇f (doubled until the
            sufficient-decrease test holds).

    Returns:
        A :class:`ProxResult`.
    """
    if not (tol > 0 and max_iters >= 1 and lipschitz > 0):
        raise ValueError("tol and lipschitz must be positive and max_iters >= 1")
    lip = float(lipschitz)
    x = np.array(x0, dtype=np.float64)
    fx, gx = f(x)
    objective = fx + penalty(x)
    optimality = _mapping_norm(x, gx, prox, lip)
    if optimality <= tol:
        return ProxResult(x, fx, optimality, 0, True, lip)
    y, fy, gy = x, fx, gx
    t = 1.0
    n = 0
    for n in range(1, max_iters + 1):
        while True:  # backtracking on the quadratic upper bound at y
            x_new = prox(y - gy / lip, 1.0 / lip)
            d = x_new - y
            f_new, g_new = f(x_new)
            bound = fy + float(gy @ d) + 0.5 * lip * float(d @ d)
            if f_new <= bound + 1e-12 * max(1.0, abs(fy)) or not math.isfinite(bound):
                break
            lip *= 2.0
        # G(y) = L·(y − x_new): the optimality of the point the step was taken from.
        optimality = lip * float(np.abs(d).max())
        new_objective = f_new + penalty(x_new)
        if new_objective > objective and y is not x:
            y, fy, gy, t = x, fx, gx, 1.0  # restart: the next step is a plain prox step
            continue
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        momentum = (t - 1.0) / t_new
        x_old, x, fx, gx, objective, t = x, x_new, f_new, g_new, new_objective, t_new
        if optimality <= tol:
            return ProxResult(x, fx, optimality, n, True, lip)
        if momentum > 0:
            y = x + momentum * (x - x_old)
            fy, gy = f(y)
        else:
            y, fy, gy = x, fx, gx
    return ProxResult(x, fx, optimality, n, False, lip)


def _mapping_norm(x: np.ndarray, grad: np.ndarray, prox: Prox, lip: float) -> float:
    """‖G(x)‖∞ = L·‖x − prox(x − ∇f(x)/L)‖∞."""
    return lip * float(np.abs(x - prox(x - grad / lip, 1.0 / lip)).max())


def proximal_newton(
    f: Twice,
    prox: Prox,
    x0: np.ndarray,
    *,
    penalty: Callable[[np.ndarray], float] = lambda x: 0.0,
    indicator: bool = False,
    tol: float = 1e-8,
    max_iters: int = 200,
    inner_max_iters: int = 5_000,
) -> ProxResult:
    """Minimise f + g by proximal Newton steps with a backtracking line search.

    Each iteration minimises g(z) + ∇f(x)ᵀ(z − x) + ½(z − x)ᵀH(z − x) by
    :func:`proximal_gradient` (to a tolerance that tightens with the outer optimality) and
    moves to x + t(z − x), halving t until the objective decreases by at least a tenth of the
    model's predicted decrease. For an ``indicator`` g (a constraint) the unconstrained
    Newton point is taken whenever it is feasible.

    Args:
        f: the smooth part, returning (value, gradient, Hessian).
        prox: the prox of g.
        x0: the start (feasible for a constraint).
        penalty: g(θ) (0 for an indicator at feasible points).
        indicator: g is the indicator of a convex set (prox is then a projection).
        tol: stop when ‖G(x)‖∞ ≤ tol, with L the largest eigenvalue of the Hessian.
        max_iters: most Newton iterations.
        inner_max_iters: most FISTA iterations per subproblem.

    Returns:
        A :class:`ProxResult` (``n_iters`` counts Newton iterations, ``lipschitz`` is the
        last L).
    """
    if not (tol > 0 and max_iters >= 1 and inner_max_iters >= 1):
        raise ValueError("tol must be positive, max_iters and inner_max_iters >= 1")
    x = np.array(x0, dtype=np.float64)
    fx, gx, hx = f(x)
    objective = fx + penalty(x)
    lip = 1.0
    optimality = math.inf
    for n in range(max_iters + 1):
        lip = max(float(np.linalg.eigvalsh(hx)[-1]), 1e-12)
        optimality = _mapping_norm(x, gx, prox, lip)
        if optimality <= tol:
            return ProxResult(x, fx, optimality, n, True, lip)
        if n == max_iters:
            break
        z = _newton_point(x, gx, hx, prox, penalty, indicator, lip, optimality, inner_max_iters)
        d = z - x
        predicted = float(gx @ d) + penalty(z) - penalty(x)
        # A predicted decrease below the objective's rounding cannot be tested by a line
        # search: near the optimum the model is exact to that level, so take the full step.
        exact = -predicted <= 1e-13 * max(1.0, abs(objective))
        step = 1.0
        while True:
            x_new = x + step * d
            f_new, g_new, h_new = f(x_new)
            new_objective = f_new + penalty(x_new)
            if exact or new_objective <= objective + 0.1 * step * predicted or step < 1e-10:
                break
            step *= 0.5
        if not exact and new_objective > objective:  # no progress possible in floating point
            return ProxResult(x, fx, optimality, n, False, lip)
        x, fx, gx, hx, objective = x_new, f_new, g_new, h_new, new_objective
    return ProxResult(x, fx, optimality, max_iters, False, lip)


def _newton_point(
    x: np.ndarray,
    grad: np.ndarray,
    hessian: np.ndarray,
    prox: Prox,
    penalty: Callable[[np.ndarray], float],
    indicator: bool,
    lip: float,
    optimality: float,
    inner_max_iters: int,
) -> np.ndarray:
    """argmin_z g(z) + ∇fᵀ(z − x) + ½(z − x)ᵀH(z − x), solved inexactly."""
    if indicator:
        try:
            z = x - np.linalg.solve(hessian + 1e-12 * lip * np.eye(x.size), grad)
        except np.linalg.LinAlgError:
            z = None
        if z is not None and np.isfinite(z).all() and np.array_equal(prox(z, 1.0 / lip), z):
            return z

    def model(z: np.ndarray) -> tuple[float, np.ndarray]:
        d = z - x
        hd = hessian @ d
        return float(grad @ d + 0.5 * (d @ hd)), grad + hd

    inner = proximal_gradient(
        model,
        prox,
        x,
        penalty=penalty,
        tol=max(0.1 * optimality, 1e-15),
        max_iters=inner_max_iters,
        lipschitz=lip,
    )
    return inner.x
