"""The L1 proximal solvers against independent references: a bisection for the L1-ball
projection and SciPy's L-BFGS-B / SLSQP on the split (θ = u − v) reformulations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from torch_irl.convex import (
    l1_face,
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


def _separable_problem():
    """A logistic loss on samples that one θ direction separates: its infimum 0 is not
    attained, so inside a large L1 ball the minimiser lies on the boundary."""
    rng = np.random.default_rng(3)
    a, f = 3, 4
    x = rng.uniform(0, 1, size=(400, a, f))
    z = np.sort(x @ np.array([1.0, -1.0, 0.5, 0.0]), axis=1)
    x = x[z[:, -1] - z[:, -2] > 0.3][:40]  # samples with a margin of 0.3 along that θ
    n = len(x)
    y = (x @ np.array([1.0, -1.0, 0.5, 0.0])).argmax(1)

    def twice(theta):
        z = x @ theta
        m = z.max(1, keepdims=True)
        p = np.exp(z - m)
        p /= p.sum(1, keepdims=True)
        value = float((m[:, 0] + np.log(np.exp(z - m).sum(1)) - z[np.arange(n), y]).mean())
        onehot = np.eye(a)[y]
        grad = np.einsum("na,naf->f", p - onehot, x) / n
        c = x - np.einsum("na,naf->nf", p, x)[:, None, :]
        hess = np.einsum("na,naf,nag->fg", p, c, c) / n
        return value, grad, hess

    return twice, f


def test_an_absolute_mapping_is_met_far_from_the_minimiser_and_a_certificate_is_not():
    """The failure the certificates exist for: on a separable loss near its infimum the
    gradient, hence ‖G‖∞, is tiny where the loss still falls steeply along θ."""
    twice, _ = _separable_problem()
    bound = 400.0

    def prox(v, step):
        return project_l1_ball(v, bound)

    start = 60 * np.array([1.0, -1.0, 0.5, 0.0])  # ‖θ‖₁ = 150 < B, on the separating ray
    value, grad, _ = twice(start)
    assert np.abs(grad).max() < 1e-8  # what the absolute rule sees
    assert twice(2 * start)[0] < 0.01 * value  # what it misses: a feasible, far better point

    def frank_wolfe(x, fx, gx):  # an independent bound on (f(x) − min f)/f(x) over the ball
        gap = max(float(x @ gx) + bound * float(np.abs(gx).max()), 0.0)
        return 0.0 if fx == 0 else min(gap, fx) / fx  # (f ≥ 0: f(x) = 0 is optimal)

    absolute = proximal_newton(twice, prox, start, indicator=True, tol=1e-8)
    assert absolute.converged and absolute.n_iters == 0  # the old rule's false report
    relative = proximal_newton(
        twice, prox, start, indicator=True, tol=1e-8, certificate=frank_wolfe
    )
    assert relative.value < 1e-3 * value  # it went on, along the ray
    if relative.converged:  # then the certificate holds, and no feasible scaling is better
        assert frank_wolfe(relative.x, relative.value, twice(relative.x)[1]) <= 1e-8
        for t in np.linspace(1, bound / np.abs(relative.x).sum(), 5):
            assert twice(t * relative.x)[0] >= relative.value * (1 - 1e-8)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("form", ["ball", "penalty"])
def test_the_exact_face_step_reaches_the_reference_to_a_relative_tolerance(seed, form):
    value, grad, hess, f = _logistic_problem(seed)
    lam, bound = 0.02, 1.5
    if form == "ball":
        reference = _reference_constrained(value, grad, f, bound)

        def prox(v, step):
            return project_l1_ball(v, bound)

        def penalty(x):
            return 0.0

        face = l1_face(radius=bound)
    else:
        reference = _reference_penalised(value, grad, f, lam)

        def prox(v, step):
            return soft_threshold(v, lam * step)

        def penalty(x):
            return lam * float(np.abs(x).sum())

        face = l1_face(penalty=lam)
    res = proximal_newton(
        lambda x: (value(x), grad(x), hess(x)),
        prox,
        np.zeros(f),
        penalty=penalty,
        indicator=form == "ball",
        tol=1e-12,
        face=face,
    )
    assert res.converged
    assert res.value + penalty(res.x) == pytest.approx(reference, rel=1e-9, abs=1e-12)
    assert res.value + penalty(res.x) <= reference + 1e-12


def test_l1_face_is_the_exact_minimiser_on_a_face():
    """On a support and sign pattern, against the closed form of a quadratic (numpy solve)."""
    rng = np.random.default_rng(0)
    m = rng.normal(size=(5, 5))
    hess = m @ m.T + np.eye(5)
    grad, x = rng.normal(size=5), np.zeros(5)
    z = np.array([0.3, -0.2, 0.0, 0.1, 0.0])  # the face: support {0, 1, 3}, signs + − +
    support = z != 0
    exact = l1_face(penalty=0.1)(x, grad, hess, z)
    sign = np.sign(z[support])
    expect = np.zeros(5)
    expect[support] = np.linalg.solve(hess[np.ix_(support, support)], -(grad[support] + 0.1 * sign))
    if exact is not None:
        np.testing.assert_allclose(exact, expect, atol=1e-9)
        assert np.array_equal(np.sign(exact[support]), sign)
    else:  # it left the face: the signs of the closed form differ
        assert not np.array_equal(np.sign(expect[support]), sign)
    with pytest.raises(ValueError, match="exactly one"):
        l1_face()
