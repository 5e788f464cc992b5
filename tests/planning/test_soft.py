"""Soft value iteration: enumeration oracles, the gradient identity and its backward passes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import as_numpy, to_tabular
from oracles import (
    discounted_occupancy,
    finite_visitation_loops,
    random_dense_mdp,
    soft_enumeration,
    soft_vi_loops,
)

from torch_irl import SoftValueIteration, soft_value_iteration, value_iteration

#: Every test runs under both backends of torch_irl.ops (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("backend")


@pytest.mark.parametrize("temperature", [1.0, 0.3, 2.5])
@pytest.mark.parametrize("seed", [0, 1])
def test_finite_horizon_soft_values_equal_enumeration(temperature, seed):
    # Undiscounted: with γ < 1 the soft value is not a log-sum over paths.
    H = 4
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, 5, 3, gamma=1.0, deterministic=True, n_terminal=1, disallow=0.2)
    mdp = to_tabular(m, horizon=H)
    res = soft_value_iteration(mdp, torch.tensor(m.r), temperature=temperature)
    for s in range(5):
        expected = soft_enumeration(m, H, s, temperature)
        assert float(res.values[0, s]) == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert res.policy.shape == (H, 5, 3) and res.n_iters == H and res.converged


@pytest.mark.parametrize("temperature", [1.0, 0.1])
def test_discounted_soft_values_equal_loop_implementation(temperature):
    rng = np.random.default_rng(9)
    m = random_dense_mdp(rng, 6, 3, gamma=0.8, n_terminal=1, disallow=0.3)
    res = soft_value_iteration(to_tabular(m), torch.tensor(m.r), temperature=temperature, tol=1e-14)
    assert res.converged
    np.testing.assert_allclose(as_numpy(res.values), soft_vi_loops(m, temperature, 400), atol=1e-11)
    # The policy is the Boltzmann policy of Q: log π = (Q − V)/τ on allowed actions.
    q, v = as_numpy(res.q_values), as_numpy(res.values)
    live = ~m.terminal[:, None] & m.allowed
    np.testing.assert_allclose(
        as_numpy(res.log_policy)[live], ((q - v[:, None]) / temperature)[live], atol=1e-10
    )
    assert torch.all(res.policy[torch.tensor(~m.allowed)] == 0)


def _soft_occupancy(m, res) -> np.ndarray:
    pi = as_numpy(res.policy)
    return discounted_occupancy(m, pi)[:, None] * pi


@pytest.mark.parametrize("gradient", ["implicit", "unrolled"])
@pytest.mark.parametrize(
    "case",
    [
        dict(S=7, A=3, gamma=0.9),
        dict(S=7, A=3, gamma=0.85, n_terminal=2, disallow=0.3),
        dict(S=6, A=2, gamma=1.0, n_terminal=1),
    ],
)
def test_gradient_of_start_value_is_soft_occupancy(case, gradient):
    rng = np.random.default_rng(21)
    m = random_dense_mdp(rng, **case)
    mdp = to_tabular(m)
    r = torch.tensor(m.r, requires_grad=True)
    res = soft_value_iteration(mdp, r, tol=1e-14, max_iters=100_000, gradient=gradient)
    (mdp.initial @ res.values).backward()
    np.testing.assert_allclose(as_numpy(r.grad), _soft_occupancy(m, res), atol=1e-9)
    # A state reward gets the state visitation.
    rs = torch.tensor(m.r[:, 0], requires_grad=True)
    res = soft_value_iteration(mdp, rs, tol=1e-14, max_iters=100_000, gradient=gradient)
    (mdp.initial @ res.values).backward()
    np.testing.assert_allclose(
        as_numpy(rs.grad), discounted_occupancy(m, as_numpy(res.policy)), atol=1e-9
    )


@pytest.mark.parametrize("gradient", ["implicit", "unrolled"])
def test_finite_horizon_gradient_is_the_forward_pass(gradient):
    H = 6
    rng = np.random.default_rng(8)
    m = random_dense_mdp(rng, 6, 3, gamma=0.95, n_terminal=1, disallow=0.2)
    mdp = to_tabular(m, horizon=H)
    r = torch.tensor(m.r[:, 0], requires_grad=True)
    res = soft_value_iteration(mdp, r, temperature=0.7, gradient=gradient)
    (mdp.initial @ res.values[0]).backward()
    expected = finite_visitation_loops(m, as_numpy(res.policy), H)
    np.testing.assert_allclose(as_numpy(r.grad), expected, atol=1e-12)


def _loss(res, mdp, weights_q):
    """A loss touching V, Q (allowed entries), log π and π, to test every output's
    cotangent."""
    allowed = mdp.allowed if res.q_values.ndim == 2 else mdp.allowed.expand_as(res.q_values)
    q = torch.where(allowed, res.q_values, torch.zeros_like(res.q_values))
    lp = torch.where(allowed, res.log_policy, torch.zeros_like(res.log_policy))
    loss = (res.values**2).sum() + (weights_q * q).sum() + (weights_q * lp.exp()).sum()
    return loss + (weights_q.cos() * res.policy).sum()


@pytest.mark.parametrize("horizon", [None, 5])
def test_gradcheck_and_implicit_equals_unrolled(horizon):
    rng = np.random.default_rng(4)
    m = random_dense_mdp(rng, 5, 3, gamma=0.7, n_terminal=1, disallow=0.25)
    mdp = to_tabular(m, horizon=horizon)
    shape = (5, 3) if horizon is None else (horizon, 5, 3)
    w = torch.tensor(rng.normal(size=shape))

    def f(r, gradient):
        res = soft_value_iteration(mdp, r, temperature=0.8, tol=1e-15, gradient=gradient)
        return _loss(res, mdp, w)

    r = torch.tensor(m.r, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: f(x, "implicit"), (r,), eps=1e-6, atol=1e-6)
    g_imp = torch.autograd.grad(f(r, "implicit"), r)[0]
    g_unr = torch.autograd.grad(f(r, "unrolled"), r)[0]
    torch.testing.assert_close(g_imp, g_unr, rtol=1e-9, atol=1e-10)


def test_terminal_and_disallowed_entries_get_no_gradient():
    rng = np.random.default_rng(12)
    m = random_dense_mdp(rng, 6, 3, gamma=0.9, n_terminal=2, disallow=0.3)
    mdp = to_tabular(m)
    r = torch.tensor(m.r, requires_grad=True)
    res = soft_value_iteration(mdp, r)
    (mdp.initial @ res.values).backward()
    assert torch.all(r.grad[torch.tensor(~m.allowed)] == 0)
    assert torch.all(r.grad[-2:] == 0)
    assert torch.all(res.values[-2:] == 0)


def test_low_temperature_approaches_hard_values():
    rng = np.random.default_rng(1)
    m = random_dense_mdp(rng, 8, 3, gamma=0.9, n_terminal=1)
    mdp = to_tabular(m)
    r = torch.tensor(m.r)
    hard = value_iteration(mdp, r).values
    for tau in (1e-2, 1e-3):
        soft = soft_value_iteration(mdp, r, temperature=tau).values
        # 0 ≤ V_soft − V_hard ≤ τ log A / (1 − γ)
        gap = soft - hard
        assert torch.all(gap >= -1e-9) and torch.all(gap <= tau * np.log(3) / 0.1 + 1e-9)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("horizon", [None, 10])
def test_extreme_rewards_and_temperatures_stay_finite(dtype, horizon):
    rng = np.random.default_rng(0)
    m = random_dense_mdp(rng, 10, 4, gamma=0.9, n_terminal=1, disallow=0.2)
    mdp = to_tabular(m, horizon=horizon, dtype=dtype)
    r = torch.tensor(np.sign(m.r) * 1e4, dtype=dtype, requires_grad=True)
    for tau in (1e-3, 1.0, 1e3):
        res = soft_value_iteration(mdp, r, temperature=tau, max_iters=2000)
        assert torch.isfinite(res.values).all() and torch.isfinite(res.policy).all()
        sums = res.policy.sum(-1)
        torch.testing.assert_close(sums, torch.ones_like(sums), rtol=0, atol=1e-5)
        (v0,) = torch.autograd.grad(
            (mdp.initial * (res.values if horizon is None else res.values[0])).sum(), r
        )
        assert torch.isfinite(v0).all()


def test_module_warm_start_reduces_sweeps_and_matches_function():
    rng = np.random.default_rng(6)
    m = random_dense_mdp(rng, 20, 4, gamma=0.95, branching=4)
    mdp = to_tabular(m)
    module = SoftValueIteration(mdp, temperature=1.0)
    r = torch.tensor(m.r)
    first = module(r)
    second = module(r + 1e-3)
    assert second.n_iters < first.n_iters
    reference = soft_value_iteration(mdp, r + 1e-3)
    torch.testing.assert_close(second.values, reference.values, rtol=0, atol=1e-8)
    module32 = module.to(torch.float32)
    assert module32.mdp.dtype == torch.float32
    out = module32(r.float())
    assert out.values.dtype == torch.float32
    module32.reset()
    assert module32(r.float()).n_iters > out.n_iters  # a cold start needs more sweeps


def test_invalid_options_are_errors():
    rng = np.random.default_rng(0)
    m = random_dense_mdp(rng, 3, 2)
    mdp = to_tabular(m)
    r = torch.tensor(m.r)
    with pytest.raises(ValueError, match="temperature"):
        soft_value_iteration(mdp, r, temperature=0.0)
    with pytest.raises(ValueError, match="gradient"):
        soft_value_iteration(mdp, r, gradient="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="warm start"):
        soft_value_iteration(mdp, r, values=torch.zeros(4, dtype=torch.float64))
