"""The L1 proximal solvers against independent references: a bisection for the L1-ball
projection and SciPy's L-BFGS-B / SLSQP on the split (θ = u − v) reformulations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from torch_irl.convex import (
    project_l1_ball,
    proximal_gradient,
    proximal_newton,
    soft_threshold,
)


def _bisection_projection(v: np.ndarray, radius: float) -> np.ndarray:
    """The L1-ball projection by bisection on the threshold (a different algorithm)."""
    if np.abs(v).sum() <= radius:
        return v.copy()
    lo, hi = 0.0, np.abs(v).max()
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.maximum(np.abs(v) - mid, 0).sum() > radius:
            lo = mid
        else:
            hi = mid
    return np.sign(v) * np.maximum(np.abs(v) - hi, 0)


@pytest.mark.parametrize("radius", [0.0, 0.3, 1.0, 2.5, 100.0])
def test_l1_projection_matches_bisection(radius):
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = rng.normal(size=7) * rng.uniform(0.1, 3)
        out = project_l1_ball(v, radius)
        np.testing.assert_allclose(out, _bisection_projection(v, radius), atol=1e-12)
        assert np.abs(out).sum() <= radius + 1e-12


def test_soft_threshold_is_the_l1_prox():
    v = np.array([-2.0, -0.5, 0.0, 0.2, 3.0])
    np.testing.assert_allclose(soft_threshold(v, 1.0), [-1.0, 0.0, 0.0, 0.0, 2.0])


def _logistic_problem(seed: int):
    """A small multinomial logistic loss (numpy), with value, gradient and Hessian."""
    rng = np.random.default_rng(seed)
    n, a, f = 60, 3, 6
    x = rng.normal(size=(n, a, f))
    theta_true = np.array([2.0, -1.5, 0, 0, 0.7, 0])
    z = x @ theta_true
    p = np.exp(z - z.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    y = np.array([rng.choice(a, p=row) for row in p])

    def value(theta):
        z = x @ theta
        m = z.max(1, keepdims=True)
        lse = (m[:, 0] + np.log(np.exp(z - m).sum(1))).mean()
        return lse - z[np.arange(n), y].mean()

    def grad(theta):
        z = x @ theta
        p = np.exp(z - z.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        onehot = np.eye(a)[y]
        return np.einsum("na,naf->f", p - onehot, x) / n

    def hess(theta):
        z = x @ theta
        p = np.exp(z - z.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        mean = np.einsum("na,naf->nf", p, x)
        return (np.einsum("na,naf,nag->fg", p, x, x) - mean.T @ mean) / n

    return value, grad, hess, f


def _reference_penalised(value, grad, f, lam):
    def obj(w):
        u, v = w[:f], w[f:]
        return value(u - v) + lam * w.sum()

    def jac(w):
        g = grad(w[:f] - w[f:])
        return np.concatenate([g + lam, -g + lam])

    res = minimize(
        obj,
        np.zeros(2 * f),
        jac=jac,
        method="L-BFGS-B",
        bounds=[(0, None)] * (2 * f),
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10_000},
    )
    return res.fun


def _reference_constrained(value, grad, f, bound):
    def obj(w):
        return value(w[:f] - w[f:])

    def jac(w):
        g = grad(w[:f] - w[f:])
        return np.concatenate([g, -g])

    cons = {"type": "ineq", "fun": lambda w: bound - w.sum(), "jac": lambda w: -np.ones(2 * f)}
    res = minimize(
        obj,
        np.zeros(2 * f),
        jac=jac,
        method="SLSQP",
        bounds=[(0, None)] * (2 * f),
        constraints=[cons],
        options={"ftol": 1e-15, "maxiter": 1000},
    )
    return res.fun


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("lam", [0.001, 0.02, 0.1])
def test_penalised_solvers_reach_the_reference_objective(seed, lam):
    value, grad, hess, f = _logistic_problem(seed)
    reference = _reference_penalised(value, grad, f, lam)

    def prox(v, step):
        return soft_threshold(v, lam * step)

    def penalty(x):
        return lam * float(np.abs(x).sum())

    fista = proximal_gradient(
        lambda x: (value(x), grad(x)), prox, np.zeros(f), penalty=penalty, tol=1e-10
    )
    newton = proximal_newton(
        lambda x: (value(x), grad(x), hess(x)), prox, np.zeros(f), penalty=penalty, tol=1e-10
    )
    assert fista.converged and newton.converged
    for res in (fista, newton):
        assert abs(res.value + penalty(res.x) - reference) < 1e-6
        assert res.value + penalty(res.x) <= reference + 1e-9  # at least as good


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("bound", [0.5, 1.5, 3.0, 50.0])
def test_constrained_solvers_reach_the_reference_objective(seed, bound):
    value, grad, hess, f = _logistic_problem(seed)
    reference = _reference_constrained(value, grad, f, bound)

    def prox(v, step):
        return project_l1_ball(v, bound)

    fista = proximal_gradient(lambda x: (value(x), grad(x)), prox, np.zeros(f), tol=1e-10)
    newton = proximal_newton(
        lambda x: (value(x), grad(x), hess(x)), prox, np.zeros(f), indicator=True, tol=1e-10
    )
    assert fista.converged and newton.converged
    for res in (fista, newton):
        assert np.abs(res.x).sum() <= bound + 1e-9
        assert abs(res.value - reference) < 1e-6
    assert newton.n_iters < fista.n_iters


def test_solver_arguments_are_checked():
    with pytest.raises(ValueError, match="radius"):
        project_l1_ball(np.ones(2), -1.0)
    with pytest.raises(ValueError, match="tol"):
        proximal_gradient(lambda x: (0.0, x), lambda v, s: v, np.zeros(2), tol=0)
