"""Newton's method for soft value iteration: values against dense NumPy oracles, the stopping
guarantee, the backward pass against the sweeps' and a linear solve, second derivatives
against complex-step differentiation, warm starts and bad input."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from conftest import as_numpy, to_tabular
from oracles import DenseMDP, discounted_occupancy, random_dense_mdp

from torch_irl import SoftValueIteration, TabularMDP, soft_value_iteration
from torch_irl.envs import gridworld, random_mdp
from torch_irl.planning import newton
from torch_irl.planning.soft import choose_solver

#: Every test runs under both backends of torch_irl.ops (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("backend")


# ------------------------------------------------------------------------- the oracles
def soft_fixed_point(m: DenseMDP, r: np.ndarray, temperature: float):
    """(V, Q, log π) at the soft Bellman fixed point, by Newton's method on dense arrays,
    in whatever dtype r has (complex for complex-step differentiation); Q and log π are
    only meaningful on allowed actions of non-terminal states."""
    live = ~m.terminal
    P = np.where(live[None, None, :], m.P, 0.0)  # mass into a terminal state leaves
    v = np.zeros(m.S, dtype=r.dtype)
    sizes = []
    for _ in range(200):
        q = r + m.gamma * np.einsum("sat,t->sa", P, v)
        top = np.where(m.allowed, q.real, -np.inf).max(1)
        e = np.where(m.allowed, np.exp((q - top[:, None]) / temperature), 0.0)
        t = np.where(live, top + temperature * np.log(e.sum(1)), 0.0)
        pi = np.where(live[:, None], e / e.sum(1, keepdims=True), 0.0)
        step = np.linalg.solve(np.eye(m.S) - m.gamma * np.einsum("sa,sat->st", pi, P), t - v)
        v = v + step
        sizes.append(float(np.abs(step).max()))
        if len(sizes) > 3 and sizes[-1] >= sizes[-2] >= sizes[-3]:  # at rounding noise
            break
    q = r + m.gamma * np.einsum("sat,t->sa", P, v)
    return v, q, (q - v[:, None]) / temperature


def soft_backup(m: DenseMDP, r: np.ndarray, v: np.ndarray, temperature: float) -> np.ndarray:
    """T(V), the plain soft backup, with loops over states and actions."""
    out = np.zeros(m.S)
    for s in range(m.S):
        if m.terminal[s]:
            continue
        qs = [
            r[s, a] + m.gamma * sum(m.P[s, a, t] * v[t] for t in range(m.S) if not m.terminal[t])
            for a in range(m.A)
            if m.allowed[s, a]
        ]
        top = max(qs)
        out[s] = top + temperature * np.log(sum(np.exp((q - top) / temperature) for q in qs))
    return out


def bus_engine(discount: float, theta=(2.293, 10.075)) -> tuple[DenseMDP, np.ndarray]:
    """Rust (1987)'s bus engine: 90 mileage bins, keep x → min(x + j, 89) or replace
    x → min(j, 89), j ∈ {0, 1, 2} with p = (0.3919, 0.5953, 0.0128); the features of the
    rewards keep −0.001·θ₁·x and replace −RC, so that r = φ·(θ₁, RC)."""
    S, p = 90, (0.3919, 0.5953, 0.0128)
    P = np.zeros((S, 2, S))
    for x in range(S):
        for j, pj in enumerate(p):
            P[x, 0, min(x + j, S - 1)] += pj
            P[x, 1, min(j, S - 1)] += pj
    phi = np.zeros((S, 2, 2))
    phi[:, 0, 0] = -0.001 * np.arange(S)
    phi[:, 1, 1] = -1.0
    m = DenseMDP(
        P,
        phi @ np.array(theta),
        np.full(S, 1 / S),
        discount,
        np.zeros(S, dtype=bool),
        np.ones((S, 2), dtype=bool),
    )
    return m, phi


def _relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(1.0, np.abs(b).max()))


# ---------------------------------------------------------------------------- values
CASES = [
    dict(S=8, A=3, branching=3),
    dict(S=9, A=3, n_terminal=2, disallow=0.3),
    dict(S=7, A=4, branching=2, disallow=0.4),
]


@pytest.mark.parametrize("discount", [0.9, 0.99, 0.9999])
@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("temperature", [1.0, 0.2])
def test_values_equal_the_dense_oracle(discount, case, temperature):
    rng = np.random.default_rng(case)
    m = random_dense_mdp(rng, gamma=discount, **CASES[case])
    info: dict = {}
    res = soft_value_iteration(
        to_tabular(m), torch.tensor(m.r), temperature=temperature, solver="newton", info=info
    )
    assert res.converged and info["solver"] == "newton"
    v, q, log_pi = soft_fixed_point(m, m.r, temperature)
    assert _relative(as_numpy(res.values), v) <= 1e-10
    live = m.allowed & ~m.terminal[:, None]
    assert _relative(as_numpy(res.q_values)[live], q[live]) <= 1e-10
    np.testing.assert_allclose(as_numpy(res.log_policy)[live], log_pi[live], atol=1e-9)
    assert np.all(as_numpy(res.policy)[~m.allowed] == 0)
    assert np.all(as_numpy(res.values)[m.terminal] == 0)
    # Newton's steps, not sweeps: a handful whatever γ.
    assert info["newton_steps"] <= 15 and res.n_iters == info["newton_steps"] + 1


@pytest.mark.parametrize("discount", [0.9, 0.99, 0.9999])
def test_bus_engine_equals_the_oracle_and_the_sweeps(discount):
    m, _ = bus_engine(discount)
    mdp = to_tabular(m)
    res = soft_value_iteration(mdp, torch.tensor(m.r), solver="newton")
    v, _, _ = soft_fixed_point(m, m.r, 1.0)
    assert res.converged and _relative(as_numpy(res.values), v) <= 1e-10
    if discount < 0.999:  # (plain sweeps need 230,000 sweeps at γ = 0.9999)
        swept = soft_value_iteration(mdp, torch.tensor(m.r), solver="sweeps", max_iters=50_000)
        assert swept.converged and _relative(as_numpy(swept.values), v) <= 1e-10


@pytest.mark.parametrize("discount", [0.9, 0.999])
def test_returned_values_meet_the_stopping_rule_on_a_plain_backup(discount):
    rng = np.random.default_rng(3)
    m = random_dense_mdp(rng, 8, 3, gamma=discount, n_terminal=1, disallow=0.2)
    m.r = m.r * 20  # values far from 1, so that the relative rule is tested
    mdp = to_tabular(m)
    for tol in (1e-4, 1e-8, 1e-12):
        res = soft_value_iteration(mdp, torch.tensor(m.r), tol=tol, solver="newton")
        v = as_numpy(res.values)
        step = np.abs(soft_backup(m, m.r, v, 1.0) - v).max()
        assert res.converged
        assert discount / (1 - discount) * step <= tol * max(1.0, np.abs(v).max())
    # Too few backups: converged is False, and the rule is indeed not met.
    with pytest.warns(RuntimeWarning, match=r"max_iters = 2 reached .*\(raise max_iters\)$"):
        res = soft_value_iteration(mdp, torch.tensor(m.r), tol=1e-12, max_iters=2, solver="newton")
    v = as_numpy(res.values)
    step = np.abs(soft_backup(m, m.r, v, 1.0) - v).max()
    assert not res.converged and res.n_iters == 2
    assert discount / (1 - discount) * step > 1e-12 * max(1.0, np.abs(v).max())


def test_float32_is_looser_and_says_when_it_cannot_meet_tol():
    m, _ = bus_engine(0.9)
    exact, _, _ = soft_fixed_point(m, m.r, 1.0)
    mdp32 = to_tabular(m, dtype=torch.float32)
    res = soft_value_iteration(mdp32, torch.tensor(m.r, dtype=torch.float32), solver="newton")
    assert res.values.dtype == torch.float32 and res.converged
    assert _relative(as_numpy(res.values).astype(np.float64), exact) <= 1e-5
    # At γ = 0.9999 the rule needs steps below 1e-9 of the values: float32 cannot.
    m, _ = bus_engine(0.9999)
    exact, _, _ = soft_fixed_point(m, m.r, 1.0)
    mdp32 = to_tabular(m, dtype=torch.float32)
    with pytest.warns(RuntimeWarning, match="stopped at float32's resolution"):
        res = soft_value_iteration(mdp32, torch.tensor(m.r, dtype=torch.float32), solver="newton")
    assert not res.converged and res.n_iters < 30
    assert _relative(as_numpy(res.values).astype(np.float64), exact) <= 1e-3


def test_shortest_path():
    rng = np.random.default_rng(5)
    m = random_dense_mdp(rng, 9, 3, gamma=1.0, n_terminal=2, disallow=0.2, branching=3)
    m.r = -1.0 - np.abs(m.r)  # costs: the soft values are finite at τ = 0.3
    mdp = to_tabular(m)
    res = soft_value_iteration(mdp, torch.tensor(m.r), temperature=0.3, solver="newton")
    v, _, _ = soft_fixed_point(m, m.r, 0.3)
    assert res.converged and _relative(as_numpy(res.values), v) <= 1e-10
    swept = soft_value_iteration(mdp, torch.tensor(m.r), temperature=0.3, solver="sweeps")
    assert swept.converged and _relative(as_numpy(swept.values), v) <= 1e-9
    # Its gradient is the expected visitation until termination.
    r = torch.tensor(m.r, requires_grad=True)
    res = soft_value_iteration(mdp, r, temperature=0.3, solver="newton")
    (mdp.initial @ res.values).backward()
    pi = as_numpy(res.policy)
    np.testing.assert_allclose(
        as_numpy(r.grad), discounted_occupancy(m, pi)[:, None] * pi, atol=1e-10
    )


def test_a_shortest_path_that_cannot_terminate_falls_back_to_the_sweeps():
    # State 1 only loops on itself: no policy terminates from it.
    P = np.zeros((3, 2, 3))
    P[0, 0, 2] = P[0, 1, 1] = 1.0
    P[1, :, 1] = 1.0
    P[2, :, 2] = 1.0
    mdp = TabularMDP.from_dense(
        torch.tensor(P),
        torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64),
        discount=1.0,
        terminal=torch.tensor([False, False, True]),
    )
    reward = torch.full((3, 2), -1.0, dtype=torch.float64)
    with pytest.warns(RuntimeWarning) as caught:
        res = soft_value_iteration(mdp, reward, solver="newton", max_iters=300)
    said = [str(w.message) for w in caught]
    assert any("Newton's method gave up" in m for m in said)
    assert any("max_iters = 300 reached short of tol" in m for m in said)  # the sweeps too
    assert not res.converged and res.n_iters == 300 + 1


def test_a_shortest_path_whose_soft_values_are_unbounded_is_not_reported_converged():
    # A random shortest path whose every live state can stay among the live states forever
    # by two actions or more: a policy uniform over those never terminates and gains at
    # least τ·log 2 − c > 0 a decision, so the soft values are +inf. Newton's iterates grow
    # (to 1e16) with their soft policies ever nearer a policy that never terminates, until
    # the expected numbers of decisions come out of the factorisation as rounding noise; a
    # rate taken from that noise certified a point whose backup moved it by 32.
    gen = torch.Generator().manual_seed(3)
    n, n_actions, cost = 20, 4, 0.01
    next_state = torch.randint(n, (n, n_actions, 3), generator=gen)
    prob = torch.rand(n, n_actions, 3, generator=gen, dtype=torch.float64)
    terminal = torch.zeros(n, dtype=torch.bool)
    terminal[0] = True
    mdp = TabularMDP(
        next_state,
        prob / prob.sum(-1, keepdim=True),
        torch.full((n,), 1 / n, dtype=torch.float64),
        discount=1.0,
        terminal=terminal,
    )
    dense = as_numpy(mdp.to_dense())
    staying = [
        sum(bool(dense[s, a, 0] == 0) for a in range(n_actions)) for s in range(1, n)
    ]  # (the oracle's premise: actions that never reach the terminal state 0)
    assert min(staying) >= 2 and cost < np.log(2)
    reward = torch.full((n, n_actions), -cost, dtype=torch.float64)
    with pytest.warns(RuntimeWarning) as caught:
        res = soft_value_iteration(mdp, reward, solver="newton", max_iters=500)
    said = [str(w.message) for w in caught]
    assert any("Newton's method gave up" in m for m in said)
    assert any("the values are unbounded" in m for m in said)
    assert not res.converged


def test_a_shortest_path_float64_cannot_resolve_at_tol_is_not_reported_converged():
    # A state that ends with probability p a decision: N = 1/p decisions, and a soft value
    # of log(e^-1 + e^-2)/p. For (N − 1)·ε > tol a step falls to 0 (below the values' ulp)
    # long before they are within tol: that zero step certified values 9e-5 off at p = 1e-12.
    for p in (1e-9, 1e-12):
        P = torch.zeros(2, 2, 2, dtype=torch.float64)
        P[0, :, 0], P[0, :, 1], P[1, :, 1] = 1 - p, p, 1.0
        mdp = TabularMDP.from_dense(
            P,
            torch.tensor([1.0, 0.0], dtype=torch.float64),
            discount=1.0,
            terminal=torch.tensor([False, True]),
        )
        reward = torch.tensor([[-1.0, -2.0], [0.0, 0.0]], dtype=torch.float64)
        with pytest.warns(RuntimeWarning, match="stopped at float64's resolution"):
            res = soft_value_iteration(mdp, reward, solver="newton")
        assert not res.converged
        exact = np.logaddexp(-1.0, -2.0) / p
        assert abs(float(res.values[0]) - exact) <= 1e3 * np.finfo(np.float64).eps / p * abs(exact)


# ---------------------------------------------------------------------- the backward pass
def _loss(res, mdp, weights):
    """A loss touching V, Q (allowed entries) and log π."""
    q = torch.where(mdp.allowed, res.q_values, torch.zeros_like(res.q_values))
    lp = torch.where(mdp.allowed, res.log_policy, torch.zeros_like(res.log_policy))
    return (res.values**2).sum() + (weights * q).sum() + (weights * lp.exp()).sum()


@pytest.mark.parametrize("discount", [0.9, 0.999])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_backward_equals_the_sweeps_backward_and_the_linear_solve(discount, case):
    rng = np.random.default_rng(10 + case)
    m = random_dense_mdp(rng, gamma=discount, **CASES[case])
    mdp = to_tabular(m)
    w = torch.tensor(rng.normal(size=(m.S, m.A)))
    grads = {}
    for solver in ("newton", "sweeps"):
        r = torch.tensor(m.r, requires_grad=True)
        res = soft_value_iteration(mdp, r, tol=1e-12, max_iters=100_000, solver=solver)
        grads[solver] = torch.autograd.grad(_loss(res, mdp, w), r)[0]
    torch.testing.assert_close(grads["newton"], grads["sweeps"], rtol=1e-8, atol=1e-9)
    # p₀·V: the state-action occupancy from a linear solve, and the adjoint itself.
    r = torch.tensor(m.r, requires_grad=True)
    info: dict = {}
    res = soft_value_iteration(mdp, r, solver="newton", info=info)
    (mdp.initial @ res.values).backward()
    pi = as_numpy(res.policy)
    d = discounted_occupancy(m, pi)
    np.testing.assert_allclose(as_numpy(r.grad), d[:, None] * pi, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(as_numpy(info["adjoint"]), d, rtol=1e-10, atol=1e-10)
    assert info["adjoint_iters"] == 1


def test_the_sparse_factorisation_equals_the_dense_one(monkeypatch):
    m, _ = bus_engine(0.999)
    mdp = to_tabular(m)
    w = torch.tensor(np.random.default_rng(0).normal(size=(m.S, m.A)))
    out = {}
    for limit in (newton.NEWTON_DENSE_MAX_STATES, 10):
        monkeypatch.setattr(newton, "NEWTON_DENSE_MAX_STATES", limit)
        r = torch.tensor(m.r, requires_grad=True)
        res = soft_value_iteration(mdp, r, solver="newton")
        out[limit] = res.values.detach(), torch.autograd.grad(_loss(res, mdp, w), r)[0]
    (v_dense, g_dense), (v_sparse, g_sparse) = out.values()
    torch.testing.assert_close(v_sparse, v_dense, rtol=1e-12, atol=0)
    torch.testing.assert_close(g_sparse, g_dense, rtol=1e-10, atol=1e-12)


def test_gradcheck_and_gradgradcheck():
    rng = np.random.default_rng(4)
    m = random_dense_mdp(rng, 5, 3, gamma=0.95, n_terminal=1, disallow=0.25)
    mdp = to_tabular(m)
    w = torch.tensor(rng.normal(size=(5, 3)))

    def f(r):
        res = soft_value_iteration(mdp, r, temperature=0.8, tol=1e-14, solver="newton")
        return _loss(res, mdp, w)

    r = torch.tensor(m.r, requires_grad=True)
    assert torch.autograd.gradcheck(f, (r,), eps=1e-6, atol=1e-6)
    assert torch.autograd.gradgradcheck(f, (r,), eps=1e-6, atol=1e-5)


# ------------------------------------------------------------------ second derivatives
def _complex_step_hessian(f, theta: np.ndarray) -> np.ndarray:
    """H[i, j] = ∂_j ∂_i f: ∂_i by a complex step (exact to rounding), ∂_j by central
    differences with one Richardson extrapolation (error O(δ⁴))."""

    def partial(i: int, x: np.ndarray) -> float:
        h = 1e-30
        z = x.astype(complex)
        z[i] += 1j * h
        return float(f(z).imag / h)

    n = len(theta)
    hess = np.zeros((n, n))
    for j in range(n):
        delta = 1e-3 * max(1.0, abs(theta[j]))

        def central(d: float, i: int, j: int = j) -> float:
            e = np.zeros(n)
            e[j] = d
            return (partial(i, theta + e) - partial(i, theta - e)) / (2 * d)

        for i in range(n):
            hess[i, j] = (4 * central(delta / 2, i) - central(delta, i)) / 3
    return hess


def test_bus_engine_log_likelihood_hessian_equals_complex_step():
    # Σ log π_θ(a|x) over observed (mileage, decision) counts, Rust's likelihood.
    discount = 0.9999
    theta0 = np.array([2.293, 10.075])
    m, phi = bus_engine(discount, theta0)
    rng = np.random.default_rng(0)
    counts = rng.integers(0, 20, size=(90, 2)).astype(float)

    def oracle(theta):
        _, _, log_pi = soft_fixed_point(m, phi @ theta, 1.0)
        return (counts * log_pi).sum()

    expected = _complex_step_hessian(oracle, theta0)
    mdp = to_tabular(m)
    features = torch.tensor(phi)

    def loglik(theta):
        res = soft_value_iteration(mdp, features @ theta, solver="newton")
        return (torch.tensor(counts) * res.log_policy).sum()

    hess = torch.autograd.functional.hessian(loglik, torch.tensor(theta0))
    assert np.abs(as_numpy(hess) - expected).max() <= 1e-7 * np.abs(expected).max()
    # The gradient too (a complex step of the oracle).
    theta = torch.tensor(theta0, requires_grad=True)
    (grad,) = torch.autograd.grad(loglik(theta), theta)
    h = 1e-30
    for i in range(2):
        z = theta0.astype(complex)
        z[i] += 1j * h
        assert float(grad[i]) == pytest.approx(oracle(z).imag / h, rel=1e-9)


@pytest.mark.parametrize("solver", ["newton", "sweeps"])
def test_hessian_through_values_q_values_and_log_policy(solver):
    rng = np.random.default_rng(7)
    m = random_dense_mdp(rng, 7, 3, gamma=0.97, n_terminal=1, disallow=0.25)
    n_features = 3
    phi = rng.normal(size=(7, 3, n_features))
    theta0 = rng.normal(size=n_features)
    live = m.allowed & ~m.terminal[:, None]
    counts = np.where(live, rng.integers(0, 5, size=(7, 3)), 0).astype(float)
    wv, wq = rng.normal(size=7), np.where(live, rng.normal(size=(7, 3)), 0.0)

    def oracle(theta):
        v, q, log_pi = soft_fixed_point(m, phi @ theta, 0.7)
        q, log_pi = np.where(live, q, 0.0), np.where(live, log_pi, 0.0)
        return (counts * log_pi).sum() + 0.1 * (wv * v**2).sum() + (wq * q).sum()

    expected = _complex_step_hessian(oracle, theta0)
    mdp = to_tabular(m)
    features, mask = torch.tensor(phi), torch.tensor(live)

    def loss(theta):
        res = soft_value_iteration(
            mdp, features @ theta, temperature=0.7, tol=1e-14, solver=solver, max_iters=50_000
        )
        lp = torch.where(mask, res.log_policy, torch.zeros_like(res.log_policy))
        q = torch.where(mask, res.q_values, torch.zeros_like(res.q_values))
        v_term = 0.1 * (torch.tensor(wv) * res.values**2).sum()
        return (torch.tensor(counts) * lp).sum() + v_term + (torch.tensor(wq) * q).sum()

    hess = torch.autograd.functional.hessian(loss, torch.tensor(theta0))
    assert np.abs(as_numpy(hess) - expected).max() <= 1e-7 * np.abs(expected).max()


# ------------------------------------------------------------------ warm starts, choice
def test_module_warm_start_needs_fewer_steps_and_matches_a_cold_start():
    m, _ = bus_engine(0.9999)
    mdp = to_tabular(m)
    module = SoftValueIteration(mdp, solver="newton")
    r = torch.tensor(m.r)
    first = module(r)
    second = module(r * 1.01)
    assert second.n_iters < first.n_iters
    cold = soft_value_iteration(mdp, r * 1.01, solver="newton")
    assert _relative(as_numpy(second.values), as_numpy(cold.values)) <= 1e-10
    # Starting at the fixed point: one backup checks it, no Newton step.
    info: dict = {}
    again = soft_value_iteration(mdp, r * 1.01, solver="newton", values=cold.values, info=info)
    assert again.converged and again.n_iters == 1 and info["newton_steps"] == 0


def test_auto_picks_newton_at_high_discount_and_keeps_the_sweeps_elsewhere():
    # Up to 256 states at any discount below 1; above, the sweeps below γ = 0.99.
    m, _ = bus_engine(0.95)
    assert choose_solver(to_tabular(m)) == "newton"
    info: dict = {}
    soft_value_iteration(to_tabular(m), torch.tensor(m.r), info=info)
    assert info["solver"] == "newton"
    assert choose_solver(gridworld(16, discount=0.9).mdp) == "newton"  # 256 states
    assert choose_solver(gridworld(17, discount=0.98).mdp) == "sweeps"  # 289, local
    assert choose_solver(gridworld(17, discount=0.99).mdp) == "newton"
    assert choose_solver(random_mdp(256, 4, 5, discount=0.5).mdp) == "newton"
    m99, _ = bus_engine(0.99)
    assert choose_solver(to_tabular(m99)) == "newton"
    assert choose_solver(to_tabular(m99), "sweeps") == "sweeps"
    assert choose_solver(to_tabular(m99, horizon=5)) == "sweeps"
    rng = np.random.default_rng(0)
    small = random_dense_mdp(rng, 4, 2, gamma=0.99)
    info = {}
    soft_value_iteration(to_tabular(small), torch.tensor(small.r), info=info, gradient="unrolled")
    assert "solver" not in info  # the unrolled path sweeps, with no Function
    ssp = random_dense_mdp(rng, 5, 2, gamma=1.0, n_terminal=1)
    assert choose_solver(to_tabular(ssp)) == "sweeps"
    # Any table up to 256 states; above, a local one (a grid, a chain) up to 10⁵ states,
    # or beyond from γ = 0.999 on; never a table of successors spread over all states.
    assert choose_solver(random_mdp(256, 4, 5, discount=0.99).mdp) == "newton"
    assert choose_solver(random_mdp(300, 4, 5, discount=0.9999).mdp) == "sweeps"
    grid = gridworld(50, slip=0.2, discount=0.99, macro_cells=5).mdp
    assert grid.n_states > 256 and choose_solver(grid) == "newton"
    n = 100_001
    chain = TabularMDP(
        torch.stack([torch.arange(n), torch.clamp(torch.arange(n) + 1, max=n - 1)], -1)[:, None],
        torch.full((n, 1, 2), 0.5, dtype=torch.float64),
        torch.full((n,), 1 / n, dtype=torch.float64),
        discount=0.99,
    )
    assert choose_solver(chain) == "sweeps"
    assert choose_solver(chain.replace(discount=0.999)) == "newton"


# ------------------------------------------------------------------------- bad input
def test_bad_options_are_errors():
    m, _ = bus_engine(0.99)
    mdp = to_tabular(m)
    r = torch.tensor(m.r)
    for tol in (-1.0, 0.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="tol"):
            soft_value_iteration(mdp, r, tol=tol)
        with pytest.raises(ValueError, match="tol"):
            SoftValueIteration(mdp, tol=tol)
        with pytest.raises(ValueError, match="tol"):
            newton.soft_newton(
                mdp, r, temperature=1.0, tol=tol, max_iters=10, values=torch.zeros(90).double()
            )
    for solver in ("newton", "sweeps"):
        with pytest.raises(ValueError, match="max_iters"):
            soft_value_iteration(mdp, r, max_iters=0, solver=solver)
    with pytest.raises(ValueError, match="max_iters"):
        SoftValueIteration(mdp, max_iters=0)
    with pytest.raises(TypeError, match="max_iters"):
        soft_value_iteration(mdp, r, max_iters=10.5)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="tol"):
        soft_value_iteration(mdp, r, tol="small")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="solver"):
        soft_value_iteration(mdp, r, solver="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="solver"):
        SoftValueIteration(mdp, solver="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="unrolled"):
        soft_value_iteration(mdp, r, solver="newton", gradient="unrolled")
    with pytest.raises(ValueError, match="linear"):
        newton.soft_newton(
            mdp,
            r,
            temperature=1.0,
            tol=1e-8,
            max_iters=10,
            values=torch.zeros(90).double(),
            linear="qr",  # type: ignore[arg-type]
        )
    # A finite horizon is backward induction whatever the solver.
    finite = to_tabular(m, horizon=4)
    res = soft_value_iteration(finite, r, solver="newton")
    assert res.values.shape == (4, 90) and res.n_iters == 4
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        soft_value_iteration(mdp, r, solver="newton")  # no warning where it converges


def test_maxent_solver_key():
    from torch_irl import LinearReward, MaxEntConfig, MaxEntIRL, rollout

    world = random_mdp(30, 3, 3, discount=0.99)
    features = torch.rand(30, 4, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    uniform = torch.full((30, 3), 1 / 3, dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    demos = rollout(world.mdp, uniform, 20, max_length=30, generator=gen)
    weights = {}
    for solver in ("newton", "sweeps"):
        cfg = MaxEntConfig(optimizer="sgd", lr=0.5, max_steps=3, tol=0.0, solver=solver)
        trainer = MaxEntIRL(world.mdp, features, LinearReward(4), demos, config=cfg)
        trainer.fit()
        weights[solver] = trainer.model.weight.detach()
        assert trainer.planner.solver == solver
    torch.testing.assert_close(weights["newton"], weights["sweeps"], rtol=1e-8, atol=1e-10)
    with pytest.raises(ValueError, match="solver"):
        MaxEntConfig(solver="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="gradient"):
        MaxEntConfig(solver="newton", gradient="unrolled")
    with pytest.raises(ValueError, match="planner_tol"):
        MaxEntConfig(planner_tol=0.0)
