"""``ops.dense_soft_newton``, Newton's method in one compiled call: the same iterates,
counts and stopping as the Python loop of ``planning.newton.soft_newton`` (its definition),
a fixed point checked by a NumPy backup, and LU factors that solve the dense system
I − γP_π built by NumPy, in both directions."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from conftest import to_tabular
from oracles import DenseMDP, random_dense_mdp

from torch_irl import PlanningWarning, TabularMDP, ops
from torch_irl.planning import newton

pytestmark = pytest.mark.skipif(
    not ops.compiled.available(), reason="the compiled backend needs Numba"
)


def dense_system(m: DenseMDP, log_pi: np.ndarray) -> np.ndarray:
    """I − γP_π as NumPy builds it: rows and columns of terminal states the identity's."""
    live = ~m.terminal
    pi = np.where(live[:, None] & m.allowed, np.exp(log_pi), 0.0)
    P = np.where(live[None, None, :], m.P, 0.0)
    return np.eye(m.S) - m.gamma * np.einsum("sa,sat->st", pi, P)


def numpy_backup(m: DenseMDP, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    live = ~m.terminal
    q = r + m.gamma * np.einsum("sat,t->sa", np.where(live[None, None, :], m.P, 0.0), v)
    q = np.where(m.allowed, q, -np.inf)
    top = q.max(1)
    return np.where(live, top + np.log(np.exp(q - top[:, None]).sum(1)), 0.0)


def solve_both(mdp: TabularMDP, r: torch.Tensor, **kw):
    start = torch.zeros(mdp.n_states, dtype=mdp.dtype)
    kw = {"temperature": 1.0, "tol": 1e-10, "max_iters": 1000, "values": start, **kw}
    with ops.backend("compiled"):
        fast = newton.soft_newton(mdp, r, **kw)
    with ops.backend("reference"):
        slow = newton.soft_newton(mdp, r, **kw)
    return fast, slow


CASES = [  # (S, A, γ, terminal states, share of disallowed actions)
    (1, 2, 0.9, 0, 0.0),
    (7, 3, 0.5, 0, 0.0),
    (12, 4, 0.9, 2, 0.3),
    (40, 3, 0.99, 3, 0.2),
    (90, 2, 0.9999, 0, 0.0),
    (96, 4, 0.999, 5, 0.1),
]


@pytest.mark.parametrize(("S", "A", "gamma", "n_terminal", "disallow"), CASES)
def test_the_compiled_loop_is_the_python_loop(S, A, gamma, n_terminal, disallow):
    rng = np.random.default_rng(S)
    m = random_dense_mdp(
        rng, S, A, gamma=gamma, branching=min(S, 4), n_terminal=n_terminal, disallow=disallow
    )
    mdp = to_tabular(m)
    r = mdp.check_reward(torch.tensor(m.r) * 3)
    fast, slow = solve_both(mdp, r)
    assert fast.converged and slow.converged
    assert (fast.n_iters, fast.newton_steps) == (slow.n_iters, slow.newton_steps)
    scale = max(1.0, float(slow.values.abs().max()))
    assert float((fast.values - slow.values).abs().max()) <= 1e-12 * scale
    allowed = torch.as_tensor(m.allowed)
    diff = (fast.log_policy - slow.log_policy).abs()
    assert float(diff[allowed].max()) <= 1e-12 * scale
    assert bool(torch.isneginf(fast.log_policy[~allowed]).all())
    # The fixed point, by a NumPy backup of the returned values, to the rule's accuracy.
    v = fast.values.numpy()
    assert np.abs(numpy_backup(m, m.r * 3, v) - v).max() <= 1e-10 * scale * (1 - gamma) / gamma
    # The factors at the returned policy solve the NumPy system both ways.
    assert fast.system is not None and fast.dense
    matrix = dense_system(m, fast.log_policy.numpy())
    b = rng.normal(size=S)
    assert np.allclose(matrix @ fast.system.solve(b), b, rtol=0, atol=1e-10)
    assert np.allclose(matrix.T @ fast.system.solve_adjoint(b), b, rtol=0, atol=1e-10)


def test_a_warm_start_and_the_step_budget_as_the_python_loop():
    m = random_dense_mdp(np.random.default_rng(3), 20, 3, gamma=0.95, branching=4)
    mdp = to_tabular(m)
    r = mdp.check_reward(torch.tensor(m.r))
    first, _ = solve_both(mdp, r)
    warm = first.values + 0.01
    fast, slow = solve_both(mdp, r * 1.01, values=warm)
    assert (fast.n_iters, fast.newton_steps) == (slow.n_iters, slow.newton_steps)
    assert float((fast.values - slow.values).abs().max()) <= 1e-12 * float(slow.values.abs().max())
    # Out of backups: not converged, as the Python loop says.
    fast, slow = solve_both(mdp, r, max_iters=2)
    assert (fast.n_iters, fast.converged, fast.failed) == (2, False, False)
    assert (slow.n_iters, slow.converged, slow.failed) == (2, False, False)
    assert float((fast.values - slow.values).abs().max()) <= 1e-12 * float(slow.values.abs().max())


def test_a_tolerance_below_the_resolution_stalls_with_the_rules_warning():
    m = random_dense_mdp(np.random.default_rng(4), 10, 2, gamma=0.999, branching=3)
    mdp = to_tabular(m)
    r = mdp.check_reward(torch.tensor(m.r))
    messages = []
    for name in ("compiled", "reference"):
        with warnings.catch_warnings(record=True) as caught, ops.backend(name):
            warnings.simplefilter("always")
            sol = newton.soft_newton(
                mdp,
                r,
                temperature=1.0,
                tol=1e-300,
                max_iters=1000,
                values=torch.zeros(10, dtype=torch.float64),
            )
        assert not sol.converged and not sol.failed
        messages.append([str(w.message) for w in caught if w.category is PlanningWarning])
    assert len(messages[0]) == 1 and "resolution" in messages[0][0]
    assert len(messages[1]) == 1
    assert messages[0][0].split(" (a relative")[0] == messages[1][0].split(" (a relative")[0]


#: τ, tol, max_iters, max_steps, patience
ARGS = (1.0, 1e-10, 100, 100, 3)


def _six_states(seed: int):
    """A 6-state MDP, its (S, A) reward and zero values."""
    m = random_dense_mdp(np.random.default_rng(seed), 6, 2, gamma=0.9, branching=3)
    mdp = to_tabular(m)
    return mdp, mdp.check_reward(torch.tensor(m.r)), torch.zeros(6, dtype=torch.float64)


def test_the_rule_runs_the_python_loop_where_the_compiled_one_does_not_apply():
    mdp, r, v = _six_states(5)
    args = ARGS
    with ops.backend("compiled"):
        assert ops.dense_soft_newton(mdp, r, v, *args) is not None
        f32 = mdp.to(dtype=torch.float32)
        assert ops.dense_soft_newton(f32, r.float(), v.float(), *args) is None
        ssp = to_tabular(random_dense_mdp(np.random.default_rng(5), 6, 2, gamma=1.0, n_terminal=1))
        assert ops.dense_soft_newton(ssp, r, v, *args) is None
    with ops.backend("reference"):
        assert ops.dense_soft_newton(mdp, r, v, *args) is None
    big = random_dense_mdp(np.random.default_rng(6), ops.NEWTON_COMPILED_MAX_STATES + 1, 2)
    big_mdp = to_tabular(big)
    zeros = torch.zeros(big_mdp.n_states, dtype=torch.float64)
    with ops.backend("compiled"):
        assert (
            ops.dense_soft_newton(big_mdp, big_mdp.check_reward(torch.tensor(big.r)), zeros, *args)
            is None
        )


def test_bad_shapes_and_a_finite_horizon_are_refused():
    mdp, r, v = _six_states(7)
    args = ARGS
    with pytest.raises(ValueError, match=r"values must have shape \(6,\), got \(3,\)"):
        ops.dense_soft_newton(mdp, r, v[:3], *args)
    with pytest.raises(ValueError, match=r"reward must have shape \(6, 2\), got \(6,\)"):
        ops.dense_soft_newton(mdp, r[:, 0], v, *args)
    with pytest.raises(ValueError, match="infinite-horizon"):
        ops.dense_soft_newton(mdp.replace(horizon=5), r, v, *args)
