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

Both stop when an optimality *certificate* c(θ) ≤ tol, checked at the point they return. By
default c is the prox-gradient mapping ‖G(θ)‖∞, G(θ) = L·(θ − prox(θ − ∇f(θ)/L)), which is
zero exactly at a minimiser but absolute: it shrinks with the gradient, so on a loss that is
already near its infimum (a near-separable logistic regression) it is met far from the
minimiser. A caller who knows its loss passes a certificate that means the same at every scale,
such as a relative duality gap (``torch_irl.trainers.apprenticeship.logistic_duality_gap``).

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
    "Certificate",
    "Face",
    "ProxResult",
    "l1_face",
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
#: certificate(θ, f(θ), ∇f(θ)) → an optimality measure, ≥ 0 and 0 exactly at a minimiser.
Certificate = Callable[[np.ndarray, float, np.ndarray], float]
#: face(x, ∇f(x), H, z) → the exact minimiser of the Newton model on the face of g that the
#: inexact model minimiser z lies on, or None when it leaves that face.
Face = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], "np.ndarray | None"]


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
        optimality: the certificate at x (by default ‖G(x)‖∞, the prox-gradient mapping).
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
    certificate: Certificate | None = None,
) -> ProxResult:
    """Minimise f + g by monotone FISTA with backtracking.

    Args:
        f: the smooth part, returning (value, gradient).
        prox: the prox of g (:func:`soft_threshold` or :func:`project_l1_ball` wrapped).
        x0: the start (e.g. the previous solution along a regularisation path); it should
            be feasible for a constraint (prox it first otherwise).
        penalty: g(θ), for the monotone test on f + g (0 for an indicator at feasible points).
        tol: stop when the certificate at x is ≤ tol.
        max_iters: most iterations.
        lipschitz: initial estimate of the Lipschitz constant of ∇f (doubled until the
            sufficient-decrease test holds).
        certificate: the optimality measure (None: ‖G(x)‖∞ with the current L).

    Returns:
        A :class:`ProxResult`.
    """
    if not (tol > 0 and max_iters >= 1 and lipschitz > 0):
        raise ValueError("tol and lipschitz must be positive and max_iters >= 1")
    lip = float(lipschitz)

    def measure(x: np.ndarray, fx: float, gx: np.ndarray) -> float:
        if certificate is not None:
            return float(certificate(x, fx, gx))
        return _mapping_norm(x, gx, prox, lip)

    x = np.array(x0, dtype=np.float64)
    fx, gx = f(x)
    objective = fx + penalty(x)
    optimality = measure(x, fx, gx)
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
            # (a relative slack for rounding: the loss may be far below 1)
            if f_new <= bound + 1e-12 * abs(fy) or not math.isfinite(bound):
                break
            lip *= 2.0
        new_objective = f_new + penalty(x_new)
        if new_objective > objective and y is not x:
            y, fy, gy, t = x, fx, gx, 1.0  # restart: the next step is a plain prox step
            continue
        t_new = 0.5 * (1.0 + math.sqrt(1.0 + 4.0 * t * t))
        momentum = (t - 1.0) / t_new
        x_old, x, fx, gx, objective, t = x, x_new, f_new, g_new, new_objective, t_new
        optimality = measure(x, fx, gx)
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
    certificate: Certificate | None = None,
    face: Face | None = None,
) -> ProxResult:
    """Minimise f + g by proximal Newton steps with a backtracking line search.

    Each iteration minimises g(z) + ∇f(x)ᵀ(z − x) + ½(z − x)ᵀH(z − x) by
    :func:`proximal_gradient` (to a tolerance that tightens with the outer optimality) and
    moves to x + t(z − x), halving t until the objective decreases by at least a tenth of the
    model's predicted decrease. For an ``indicator`` g (a constraint) the unconstrained
    Newton point is taken whenever it is feasible. With ``face`` (:func:`l1_face`), the
    inexact subproblem solution is replaced by the model's exact minimiser on the face it lies
    on (its support and signs) whenever that stays on the face and is no worse: FISTA finds
    the face quickly but converges slowly on an ill-conditioned model (a near-deterministic
    policy), and the exact step on the face restores Newton's fast local convergence.

    Args:
        f: the smooth part, returning (value, gradient, Hessian).
        prox: the prox of g.
        x0: the start (feasible for a constraint).
        penalty: g(θ) (0 for an indicator at feasible points).
        indicator: g is the indicator of a convex set (prox is then a projection).
        tol: stop when the certificate at x is ≤ tol.
        max_iters: most Newton iterations.
        inner_max_iters: most FISTA iterations per subproblem.
        certificate: the optimality measure (None: ‖G(x)‖∞ with L the largest eigenvalue
            of the Hessian).
        face: the exact model minimiser on a face of g (None: FISTA's solution as it is).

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
    stalled = 0
    n = 0
    for n in range(max_iters + 1):
        lip = max(float(np.linalg.eigvalsh(hx)[-1]), np.finfo(np.float64).tiny)
        mapping = _mapping_norm(x, gx, prox, lip)
        optimality = mapping if certificate is None else float(certificate(x, fx, gx))
        if optimality <= tol:
            return ProxResult(x, fx, optimality, n, True, lip)
        # Steps that no longer change the objective (a model at its rounding floor) cannot
        # meet the certificate: stop after a few of them, not after max_iters.
        if n == max_iters or stalled >= STALLED_ITERS:
            break
        z = _newton_point(x, gx, hx, prox, penalty, indicator, lip, mapping, inner_max_iters, face)
        d = z - x
        predicted = float(gx @ d) + penalty(z) - penalty(x)
        # A predicted decrease below the objective's rounding cannot be tested by a line
        # search: near the optimum the model is exact to that level, so take the full step.
        exact = -predicted <= 1e-13 * abs(objective)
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
        before = objective
        x, fx, gx, hx, objective = _ray_step(
            f, prox, penalty, indicator, (x_new, f_new, g_new, h_new, new_objective)
        )
        stalled = stalled + 1 if before - objective <= 1e-12 * abs(before) else 0
    return ProxResult(x, fx, optimality, n, False, lip)


Point = tuple[np.ndarray, float, np.ndarray, np.ndarray, float]
#: Newton iterations without any decrease of the objective after which proximal Newton stops.
STALLED_ITERS = 5


def _ray_step(
    f: Twice,
    prox: Prox,
    penalty: Callable[[np.ndarray], float],
    indicator: bool,
    point: Point,
) -> Point:
    """Move along the ray through x while the objective falls fast along it.

    On an exponential tail, f(tx) ≈ c·exp(−mt) (a near-separable logistic loss), a quadratic
    model steps a constant length 1/m and gains a factor e per iteration, and once the Hessian
    is at its rounding floor it gains nothing. When the objective's slope along x is at least
    its size, try 2x, 4x, … (projected onto the constraint) and keep the best point.
    """
    x, _, gx, _, objective = point
    slope = float(gx @ x) + (penalty(2 * x) - penalty(x))  # φ'(1) for a homogeneous g
    if not (-slope >= abs(objective) > 0):
        return point
    best = point
    for k in range(1, 64):
        z = 2.0**k * x
        if indicator:
            z = prox(z, 1.0)
        f_z, g_z, h_z = f(z)
        candidate = f_z + penalty(z)
        if not candidate < best[4]:
            break
        best = (z, f_z, g_z, h_z, candidate)
    return best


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
    face: Face | None,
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
    z = inner.x
    exact = None if face is None else face(x, grad, hessian, z)
    if (
        exact is not None
        and np.isfinite(exact).all()
        and model(exact)[0] + penalty(exact) <= model(z)[0] + penalty(z)
    ):
        return exact
    return z


def l1_face(*, radius: float | None = None, penalty: float | None = None) -> Face:
    """The :data:`Face` of g = indicator{‖θ‖₁ ≤ radius} or g = penalty·‖θ‖₁.

    On the face of z (support S = {i : z_i ≠ 0}, signs σ = sign(z_S)) g is linear, so the
    model's minimiser there is one linear solve with θ_i = 0 off S:

    - penalty λ: H_SS d_S = −(∇f_S + λσ + H_SN d_N);
    - ball: the same without λσ inside the ball (‖z‖₁ < radius), or on its boundary with the
      equality σᵀθ_S = radius through a multiplier (the KKT system of the face).

    The solution is returned only if it keeps the signs σ (it then lies on the face and is
    feasible); otherwise None.
    """
    if (radius is None) == (penalty is None):
        raise ValueError("give exactly one of radius and penalty")

    def exact(
        x: np.ndarray, grad: np.ndarray, hess: np.ndarray, z: np.ndarray
    ) -> np.ndarray | None:
        support = z != 0
        if not support.any():
            return None
        sign = np.sign(z[support])
        d = -x.copy()  # θ = 0 off the support
        h_ss = hess[np.ix_(support, support)]
        rhs = -(grad[support] + hess[np.ix_(support, ~support)] @ d[~support])
        if penalty is not None:
            rhs = rhs - penalty * sign
        ridge = 1e-12 * max(float(np.abs(np.diag(h_ss)).max()), np.finfo(np.float64).tiny)
        h_ss = h_ss + ridge * np.eye(len(h_ss))
        try:
            assert radius is None or radius >= 0
            on_boundary = radius is not None and np.abs(z).sum() >= radius * (1 - 1e-12)
            if on_boundary:
                assert radius is not None
                k = len(h_ss)
                kkt = np.zeros((k + 1, k + 1))
                kkt[:k, :k], kkt[:k, k], kkt[k, :k] = h_ss, sign, sign
                b = np.append(rhs, radius - float(sign @ x[support]))
                d[support] = np.linalg.solve(kkt, b)[:k]
            else:
                d[support] = np.linalg.solve(h_ss, rhs)
        except np.linalg.LinAlgError:
            return None
        out = x + d
        out[~support] = 0.0
        if not np.array_equal(np.sign(out[support]), sign):
            return None
        if radius is not None and np.abs(out).sum() > radius * (1 + 1e-12):
            return None
        return out

    return exact
