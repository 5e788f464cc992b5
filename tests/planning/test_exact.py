"""Value iteration, policy evaluation and policy iteration against independent oracles."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from conftest import as_numpy, to_tabular
from oracles import (
    DenseMDP,
    brute_force_finite_optimal_values,
    brute_force_optimal_values,
    evaluate,
    random_dense_mdp,
)

from torch_irl import (
    PlanningWarning,
    TabularMDP,
    policy_evaluation,
    policy_iteration,
    proper_policy,
    value_iteration,
)

#: Every test runs under both backends of torch_irl.ops (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("backend")

SMALL_CASES = [
    dict(S=4, A=3, gamma=0.9),
    dict(S=5, A=2, gamma=0.95, branching=2),
    dict(S=5, A=3, gamma=0.8, n_terminal=1, disallow=0.3),
    dict(S=4, A=3, gamma=0.5, deterministic=True, disallow=0.2),
    dict(S=5, A=2, gamma=1.0, n_terminal=1, branching=3),
]


def _ssp_ok(m: DenseMDP) -> bool:
    """γ = 1 cases need every deterministic policy proper for brute force; check it."""
    if m.gamma < 1:
        return True
    from oracles import all_deterministic_policies, policy_matrix

    return all(
        np.abs(np.linalg.eigvals(policy_matrix(m, pi))).max() < 1 - 1e-9
        for pi in all_deterministic_policies(m)
    )


@pytest.mark.parametrize("case", SMALL_CASES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vi_and_pi_equal_best_deterministic_policy(case, seed):
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, **case)
    if not _ssp_ok(m):
        m.P[:, :, -1] += 0.2  # make every policy proper: terminate w.p. ≥ 0.2 each step
        m.P /= m.P.sum(-1, keepdims=True)
    best = brute_force_optimal_values(m)
    mdp = to_tabular(m)
    r = torch.tensor(m.r)
    vi = value_iteration(mdp, r, tol=1e-13, max_iters=100_000)
    pi = policy_iteration(mdp, r, tol=1e-13)
    assert vi.converged and pi.converged
    np.testing.assert_allclose(as_numpy(vi.values), best, atol=1e-9)
    np.testing.assert_allclose(as_numpy(pi.values), best, atol=1e-9)
    # The greedy policies are optimal too: evaluate them independently.
    np.testing.assert_allclose(evaluate(m, as_numpy(vi.policy)), best, atol=1e-8)
    np.testing.assert_allclose(evaluate(m, as_numpy(pi.policy)), best, atol=1e-8)


@pytest.mark.parametrize("H", [1, 3, 6])
def test_finite_horizon_vi_and_pi_match_backward_induction(H):
    rng = np.random.default_rng(H)
    m = random_dense_mdp(rng, 6, 3, gamma=0.97, n_terminal=1, disallow=0.2)
    best = brute_force_finite_optimal_values(m, H)
    mdp = to_tabular(m, horizon=H)
    r = torch.tensor(m.r)
    vi = value_iteration(mdp, r)
    pi = policy_iteration(mdp, r)
    assert vi.values.shape == (H, 6) and vi.policy.shape == (H, 6, 3)
    np.testing.assert_allclose(as_numpy(vi.values[0]), best, atol=1e-12)
    np.testing.assert_allclose(as_numpy(pi.values[0]), best, atol=1e-12)
    ev = policy_evaluation(mdp, r, vi.policy)
    np.testing.assert_allclose(as_numpy(ev.values[0]), best, atol=1e-12)


def test_vi_equals_pi_on_larger_random_mdps():
    gen = torch.Generator().manual_seed(0)
    for S, A, K, gamma in [(200, 4, 5, 0.95), (500, 5, 3, 0.9)]:
        succ = torch.randint(S, (S, A, K), generator=gen)
        prob = torch.rand(S, A, K, generator=gen, dtype=torch.float64)
        prob /= prob.sum(-1, keepdim=True)
        mdp = TabularMDP(succ, prob, torch.full((S,), 1.0 / S, dtype=torch.float64), discount=gamma)
        r = torch.randn(S, A, generator=gen, dtype=torch.float64)
        vi = value_iteration(mdp, r, tol=1e-12)
        pi = policy_iteration(mdp, r, tol=1e-12)
        pi_exact = policy_iteration(mdp, r, evaluation="exact", tol=1e-12)
        torch.testing.assert_close(vi.values, pi.values, rtol=0, atol=1e-8)
        torch.testing.assert_close(vi.values, pi_exact.values, rtol=0, atol=1e-8)


def _sutton_barto_grid() -> tuple[torch.Tensor, torch.Tensor]:
    """Sutton & Barto (2018) Example 3.5: 5×5 grid, A→A' (+10), B→B' (+5), off-grid −1."""
    n = 5
    moves = [(-1, 0), (1, 0), (0, 1), (0, -1)]
    P = torch.zeros(n * n, 4, n * n, dtype=torch.float64)
    r = torch.zeros(n * n, 4, dtype=torch.float64)
    for row in range(n):
        for col in range(n):
            s = row * n + col
            for a, (dr, dc) in enumerate(moves):
                if (row, col) == (0, 1):
                    P[s, a, 4 * n + 1], r[s, a] = 1.0, 10.0
                elif (row, col) == (0, 3):
                    P[s, a, 2 * n + 3], r[s, a] = 1.0, 5.0
                elif 0 <= row + dr < n and 0 <= col + dc < n:
                    P[s, a, (row + dr) * n + col + dc] = 1.0
                else:
                    P[s, a, s], r[s, a] = 1.0, -1.0
    return P, r


# Published values (Sutton & Barto 2018, Figures 3.2 and 3.5), rounded to one decimal.
RANDOM_POLICY_VALUES = [
    [3.3, 8.8, 4.4, 5.3, 1.5],
    [1.5, 3.0, 2.3, 1.9, 0.5],
    [0.1, 0.7, 0.7, 0.4, -0.4],
    [-1.0, -0.4, -0.4, -0.6, -1.2],
    [-1.9, -1.3, -1.2, -1.4, -2.0],
]
OPTIMAL_VALUES = [
    [22.0, 24.4, 22.0, 19.4, 17.5],
    [19.8, 22.0, 19.8, 17.8, 16.0],
    [17.8, 19.8, 17.8, 16.0, 14.4],
    [16.0, 17.8, 16.0, 14.4, 13.0],
    [14.4, 16.0, 14.4, 13.0, 11.7],
]


@pytest.mark.parametrize("method", ["exact", "iterative"])
def test_textbook_gridworld_example_3_5(method):
    P, r = _sutton_barto_grid()
    mdp = TabularMDP.from_dense(P, torch.full((25,), 1 / 25, dtype=torch.float64), discount=0.9)
    uniform = torch.full((25, 4), 0.25, dtype=torch.float64)
    ev = policy_evaluation(mdp, r, uniform, method=method)
    expected = torch.tensor(RANDOM_POLICY_VALUES, dtype=torch.float64).reshape(-1)
    torch.testing.assert_close(ev.values, expected, rtol=0, atol=0.05 + 1e-9)
    for planner in (value_iteration, policy_iteration):
        opt = planner(mdp, r)
        expected = torch.tensor(OPTIMAL_VALUES, dtype=torch.float64).reshape(-1)
        torch.testing.assert_close(opt.values, expected, rtol=0, atol=0.05 + 1e-9)


def test_textbook_shortest_path_example_4_1():
    """Sutton & Barto Example 4.1: 4×4 grid, two terminal corners, reward −1, γ = 1."""
    n = 4
    moves = [(-1, 0), (1, 0), (0, 1), (0, -1)]
    P = torch.zeros(16, 4, 16, dtype=torch.float64)
    for s in range(16):
        row, col = divmod(s, n)
        for a, (dr, dc) in enumerate(moves):
            rr, cc = min(max(row + dr, 0), n - 1), min(max(col + dc, 0), n - 1)
            P[s, a, rr * n + cc] = 1.0
    terminal = torch.zeros(16, dtype=torch.bool)
    terminal[[0, 15]] = True
    mdp = TabularMDP.from_dense(
        P, torch.full((16,), 1 / 16, dtype=torch.float64), discount=1.0, terminal=terminal
    )
    r = -torch.ones(16, dtype=torch.float64)
    uniform = torch.full((16, 4), 0.25, dtype=torch.float64)
    expected = torch.tensor(
        [0, -14, -20, -22, -14, -18, -20, -20, -20, -20, -18, -14, -22, -20, -14, 0],
        dtype=torch.float64,
    )
    for method in ("exact", "iterative"):
        ev = policy_evaluation(mdp, r, uniform, method=method, tol=1e-13)
        torch.testing.assert_close(ev.values, expected, rtol=0, atol=1e-8)
    # Optimal: minus the Manhattan distance to the nearest terminal corner.
    dist = torch.tensor(
        [min(s // n + s % n, (n - 1 - s // n) + (n - 1 - s % n)) for s in range(16)],
        dtype=torch.float64,
    )
    for planner in (value_iteration, policy_iteration):
        torch.testing.assert_close(planner(mdp, r).values, -dist, rtol=0, atol=1e-12)


def test_proper_policy_reaches_terminal_and_rejects_trapped_states():
    P = torch.zeros(3, 2, 3, dtype=torch.float64)
    P[0, 0, 0] = P[0, 1, 1] = 1.0  # action 1 moves 0 → 1
    P[1, 0, 2] = P[1, 1, 1] = 1.0  # action 0 moves 1 → 2 (terminal)
    P[2, :, 2] = 1.0
    p0 = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    mdp = TabularMDP.from_dense(P, p0, discount=1.0, terminal=torch.tensor([False, False, True]))
    policy = proper_policy(mdp)
    assert policy[0].argmax() == 1 and policy[1].argmax() == 0
    trapped = P.clone()
    trapped[0, 1] = 0
    trapped[0, 1, 0] = 1.0
    mdp = TabularMDP.from_dense(
        trapped, p0, discount=1.0, terminal=torch.tensor([False, False, True])
    )
    with pytest.raises(ValueError, match="state 0 cannot reach a terminal"):
        proper_policy(mdp)


def test_improper_policy_evaluation_is_an_error():
    P = torch.zeros(2, 1, 2, dtype=torch.float64)
    P[0, 0, 0] = 1.0  # state 0 loops forever
    P[1, 0, 1] = 1.0
    mdp = TabularMDP.from_dense(
        P,
        torch.tensor([1.0, 0.0], dtype=torch.float64),
        discount=1.0,
        terminal=torch.tensor([False, True]),
    )
    with pytest.raises(ValueError, match="improper"):
        policy_evaluation(
            mdp, -torch.ones(2, dtype=torch.float64), torch.ones(2, 1, dtype=torch.float64)
        )


def test_tie_breaking_is_deterministic_and_lowest_index():
    P = torch.zeros(2, 3, 2, dtype=torch.float64)
    P[:, :, 0] = 1.0
    mdp = TabularMDP.from_dense(P, torch.tensor([1.0, 0.0], dtype=torch.float64), discount=0.9)
    r = torch.tensor([[0.0, 1.0, 1.0], [2.0, 2.0, 2.0]], dtype=torch.float64)
    for planner in (value_iteration, policy_iteration):
        assert planner(mdp, r).policy.argmax(-1).tolist() == [1, 0]


def test_float32_planning_matches_float64():
    rng = np.random.default_rng(7)
    m = random_dense_mdp(rng, 30, 4, gamma=0.9, branching=4, n_terminal=2, disallow=0.2)
    v64 = value_iteration(to_tabular(m), torch.tensor(m.r)).values
    v32 = value_iteration(to_tabular(m, dtype=torch.float32), torch.tensor(m.r).float()).values
    assert v32.dtype == torch.float32
    torch.testing.assert_close(v32.double(), v64, rtol=1e-4, atol=1e-4)


def _exact_values(mdp, reward):
    """V* as the exact value (a linear solve) of policy iteration's optimal policy: a
    finite algorithm, independent of value iteration's sweeps and stopping rule."""
    from torch_irl import policy_evaluation, policy_iteration

    policy = policy_iteration(mdp, reward, evaluation="exact").policy
    return policy_evaluation(mdp, reward, policy, method="exact").values


def test_value_iteration_meets_tol_relative_to_the_values_at_high_discount(monkeypatch):
    from torch_irl import value_iteration
    from torch_irl.envs import random_mdp
    from torch_irl.planning import exact as planners

    world = random_mdp(50, 4, 3, discount=0.999, generator=torch.Generator().manual_seed(0))
    exact = _exact_values(world.mdp, world.true_reward)
    low_mdp, low_reward = world.mdp.to(dtype=torch.float32), world.true_reward.float()
    # With its check (in float64), float32 meets tol = 1e-5 too.
    low = value_iteration(low_mdp, low_reward)
    assert low.converged and low.n_iters == planners.CHECK_FIRST_SWEEP
    relative = float((low.values.double() - exact).abs().max() / exact.abs().max())
    assert relative < 1e-5
    # The sweeps alone (no check):
    monkeypatch.setattr(planners, "CHECK_FIRST_SWEEP", 10**9)
    res = value_iteration(world.mdp, world.true_reward, tol=1e-10, max_iters=100_000)
    assert res.converged
    error = float((res.values - exact).abs().max())
    assert error <= 1e-10 * float(exact.abs().max())
    # float32 sweeps cannot: they say so, stop at their resolution, and are far closer than
    # before (the old rule stopped 8 away from values of 826).
    with pytest.warns(RuntimeWarning, match="stopped at float32's resolution"):
        low = value_iteration(low_mdp, low_reward, max_iters=100_000)
    assert not low.converged and low.n_iters < 100_000
    relative = float((low.values.double() - exact).abs().max() / exact.abs().max())
    assert relative < 2e-3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_value_iteration_near_a_discount_of_1_finishes_by_policy_iteration(seed):
    # γ = 0.9999: the sweeps alone would need some 230,000 to meet the rule; the optimal
    # values by enumeration of every deterministic policy (each a linear solve).
    m = random_dense_mdp(np.random.default_rng(seed), S=6, A=2, gamma=0.9999)
    best = brute_force_optimal_values(m)
    res = value_iteration(to_tabular(m), torch.tensor(m.r))
    assert res.converged and res.n_iters < 10_000
    np.testing.assert_allclose(as_numpy(res.values), best, rtol=1e-9, atol=0)
    np.testing.assert_allclose(evaluate(m, as_numpy(res.policy)), best, rtol=1e-9, atol=0)


def test_near_a_discount_of_1_an_advantage_smaller_than_tol_is_still_taken():
    # State 0 stays for 1 a step (action 0) or moves to state 1 (action 1), which pays
    # 1 + ε a step forever; ε makes moving better by 5e-6 in value (of 10⁴), beyond tol·|V|
    # = 1e-6, while its advantage in one step, 5e-10, is far inside a tie window of
    # tol·|Q| = 1e-6. After 256 sweeps staying still looks better: the check must take the
    # improvement, and the returned policy must not call it a tie.
    gamma, gain = 0.9999, 5e-6
    eps = (1 + gain * (1 - gamma)) / gamma - 1
    P = torch.zeros(2, 2, 2, dtype=torch.float64)
    P[0, 0, 0] = P[0, 1, 1] = P[1, :, 1] = 1.0
    mdp = TabularMDP.from_dense(P, torch.tensor([1.0, 0.0], dtype=torch.float64), discount=gamma)
    reward = torch.tensor([[1.0, 0.0], [1.0 + eps, 1.0 + eps]], dtype=torch.float64)
    res = value_iteration(mdp, reward)
    v1 = (1 + eps) / (1 - gamma)  # the optimal values by hand
    assert res.converged and res.n_iters < 10_000
    np.testing.assert_allclose(as_numpy(res.values), [gamma * v1, v1], rtol=1e-12, atol=0)
    assert res.policy[0].tolist() == [0.0, 1.0]


def test_the_check_takes_improvements_a_tie_window_would_leave_undone():
    # 2048 states at γ = 0.999 without a terminal state: the sweeps would need 23,000; a
    # check whose improvement ignored advantages within tol·|Q| never met the rule here
    # (13 s, not converged). The rule checked again in NumPy on the dense table.
    from torch_irl.envs import gridworld

    world = gridworld((32, 64), slip=0.1, discount=0.999, goal_terminal=False)
    mdp = world.mdp
    res = value_iteration(mdp, world.true_reward)
    assert res.converged and res.n_iters == 256
    v = as_numpy(res.values)
    r = as_numpy(mdp.check_reward(world.true_reward))  # (S, A), −inf where disallowed
    q = np.where(as_numpy(mdp.allowed), r + 0.999 * mdp.to_dense().numpy() @ v, -np.inf)
    step = np.abs(q.max(-1) - v).max()
    assert 0.999 / 0.001 * step <= 1e-10 * max(1.0, np.abs(v).max())


def test_policy_iteration_with_exact_evaluation_takes_an_advantage_below_tol():
    # One state with two loops paying 1 and 1 + δ a step at γ = 0.9999: the second is worth
    # δ/(1 − γ) = 5e-3 more (5e-7 of the value 10⁴, 5,000 tol), but its advantage in one
    # step, δ = 5e-7, lies within a window of tol·|Q| = 1e-6, which kept the first loop.
    gamma, delta = 0.9999, 5e-7
    P = torch.ones(1, 2, 1, dtype=torch.float64)
    mdp = TabularMDP.from_dense(P, torch.ones(1, dtype=torch.float64), discount=gamma)
    reward = torch.tensor([[1.0, 1.0 + delta]], dtype=torch.float64)
    first = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    res = policy_iteration(mdp, reward, policy=first, evaluation="exact")
    assert res.converged and res.policy[0].tolist() == [0.0, 1.0]
    np.testing.assert_allclose(as_numpy(res.values), [(1 + delta) / (1 - gamma)], rtol=1e-12)


def test_policy_iteration_stops_where_a_change_gains_nothing_beyond_rounding():
    # A constant reward makes every policy optimal, V = 1/(1 − γ) by hand; near γ = 1 the
    # solves' rounding, about ε/(1 − γ) of the values, looked like advantages of up to
    # 1e-11 above the tie window, and ties swapped for 9 rounds here (317 on a 40 × 40 grid
    # at 0.999999).
    from torch_irl.envs import gridworld

    gamma = 0.9999
    world = gridworld(30, slip=0.1, discount=gamma, goal_terminal=False)
    reward = torch.ones(world.mdp.n_states, dtype=torch.float64)
    res = policy_iteration(world.mdp, reward, evaluation="exact")
    assert res.converged and res.n_iters <= 2
    np.testing.assert_allclose(as_numpy(res.values), 1 / (1 - gamma), rtol=1e-10)


@pytest.mark.parametrize(("gamma", "delta"), [(0.999, 5e-4), (0.9999, 5e-3)])
def test_float32_policy_iteration_takes_an_advantage_below_float32_ties(gamma, delta):
    # One state, loops paying 1 and 1 + δ: the second is worth δ/(1 − γ) more (5e-4 of the
    # values, 50 tol), but in one step δ lies within float32's tie floor of 8 ε·|Q|; the
    # rounds run in float64.
    P = torch.ones(1, 2, 1, dtype=torch.float32)
    mdp = TabularMDP.from_dense(P, torch.ones(1, dtype=torch.float32), discount=gamma)
    reward = torch.tensor([[1.0, 1.0 + delta]], dtype=torch.float32)
    first = torch.tensor([[1.0, 0.0]])
    res = policy_iteration(mdp, reward, policy=first, evaluation="exact")
    assert res.converged and res.policy[0].tolist() == [0.0, 1.0]
    assert res.values.dtype == torch.float32
    exact = float(reward[0, 1]) / (1 - gamma)  # (the float32 reward, by hand)
    np.testing.assert_allclose(as_numpy(res.values), [exact], rtol=1e-6)


def test_float32_exact_evaluation_is_solved_in_float64():
    # In float32 at γ = 0.99 a float32 solve is accurate to about 1e-5 of the values: its
    # refinement step refused it as a policy that never terminates (in a discounted MDP
    # without terminal states) for policy iteration's policies here. The oracle: NumPy's
    # solve and value iteration on the float32 table in float64.
    rng = np.random.default_rng(0)
    m = random_dense_mdp(rng, 30, 4, gamma=0.99, branching=3)
    m.P = m.P.astype(np.float32).astype(np.float64)
    m.r = m.r.astype(np.float32).astype(np.float64)
    mdp, reward = to_tabular(m, dtype=torch.float32), torch.tensor(m.r, dtype=torch.float32)
    res = policy_iteration(mdp, reward, evaluation="exact")
    assert res.converged and res.values.dtype == torch.float32
    policy = as_numpy(res.policy).astype(np.float64)
    np.testing.assert_allclose(as_numpy(res.values), evaluate(m, policy), rtol=1e-6, atol=0)
    best = np.zeros(m.S)
    for _ in range(5_000):  # 0.99⁵⁰⁰⁰ ≈ 1e-22
        best = (m.r + m.gamma * m.P @ best).max(-1)
    assert (best - evaluate(m, policy)).max() <= 1e-5 * np.abs(best).max()


def test_float32_value_iteration_near_a_discount_of_1_finishes_by_policy_iteration():
    # float32 sweeps stop at float32's resolution near γ = 1 (here 7,429 sweeps at
    # γ = 0.999, converged False); the check, run in float64, meets the rule after 256. The
    # oracle: policy iteration in NumPy, each policy solved exactly, on the float32 table.
    from torch_irl.envs import gridworld

    gamma = 0.999
    world = gridworld(16, slip=0.2, discount=gamma, goal_terminal=False, dtype=torch.float32)
    mdp = world.mdp
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlanningWarning)
        res = value_iteration(mdp, world.true_reward)
    assert res.converged and res.n_iters == 256 and res.values.dtype == torch.float32
    # A tol finer than float32's rounding of the values is left to the sweeps, which stop
    # at float32's resolution and say so.
    with pytest.warns(PlanningWarning, match="stopped at float32's resolution"):
        fine = value_iteration(mdp, world.true_reward, tol=1e-7)
    assert not fine.converged
    P = mdp.to_dense().numpy().astype(np.float64)  # (S, A, S), no terminal state
    r = as_numpy(mdp.check_reward(world.true_reward)).astype(np.float64)
    S = mdp.n_states
    actions = np.zeros(S, dtype=int)
    for _ in range(50):
        v = np.linalg.solve(np.eye(S) - gamma * P[np.arange(S), actions], r[np.arange(S), actions])
        q = r + gamma * P @ v
        better = q.max(-1) > q[np.arange(S), actions] + 1e-12 * np.abs(v).max()
        if not better.any():
            break
        actions = np.where(better, q.argmax(-1), actions)
    else:
        raise AssertionError("the oracle's policy iteration did not settle")
    np.testing.assert_allclose(as_numpy(res.values), v, rtol=1e-6, atol=0)


def test_exact_ties_stay_ties_in_float32_at_high_discount():
    # Scaling a reward by c > 0 changes no optimal policy; in float32 at γ = 0.999 a tie
    # window of tol·(1 − γ) = 1e-8 lies below rounding (ε = 1.2e-7), and the ties of the
    # grid's symmetric moves went to whichever action rounding favoured.
    from torch_irl.envs import gridworld

    world = gridworld(8, slip=0.1, discount=0.999, dtype=torch.float32)
    policies = [value_iteration(world.mdp, c * world.true_reward).policy for c in (1.0, 1.5, 0.7)]
    assert torch.equal(policies[0], policies[1]) and torch.equal(policies[0], policies[2])


def test_sweeps_that_run_out_of_max_iters_say_so():
    assert issubclass(PlanningWarning, RuntimeWarning)
    m = random_dense_mdp(np.random.default_rng(0), S=6, A=2, gamma=0.99)
    mdp, r = to_tabular(m), torch.tensor(m.r)
    with pytest.warns(PlanningWarning, match=r"value iteration: max_iters = 100 reached short"):
        vi = value_iteration(mdp, r, max_iters=100)
    assert not vi.converged and vi.n_iters == 100
    policy = torch.tensor(np.eye(2)[np.zeros(6, dtype=int)])
    with pytest.warns(PlanningWarning, match=r"policy evaluation: max_iters = 100 reached"):
        ev = policy_evaluation(mdp, r, policy, method="iterative", max_iters=100)
    assert not ev.converged
    from torch_irl import soft_value_iteration
    from torch_irl.planning.bellman import planning_warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", PlanningWarning)  # collected, not warned
        with planning_warnings() as said:
            value_iteration(mdp, r, max_iters=100)
            value_iteration(mdp, r, max_iters=100)
    assert len(said) == 1 and said[0].startswith("value iteration: max_iters = 100 reached")
    for gradient in ("implicit", "unrolled"):
        with pytest.warns(PlanningWarning, match=r"soft value iteration: max_iters = 5 reached"):
            soft = soft_value_iteration(mdp, r, max_iters=5, solver="sweeps", gradient=gradient)
        assert not soft.converged


def test_planner_warnings_point_at_the_line_that_called_the_planner(monkeypatch):
    # However deep the planner's warning is raised (through torch's no_grad and autograd
    # wrappers, the fixed-point loop, the stopping rule), it names the caller's line; the
    # resolution warning named torch's no_grad wrapper before.
    from torch_irl import soft_value_iteration
    from torch_irl.envs import random_mdp
    from torch_irl.planning import exact as planners

    monkeypatch.setattr(planners, "CHECK_FIRST_SWEEP", 10**9)  # (the sweeps alone)
    gen = torch.Generator().manual_seed(0)
    world = random_mdp(50, 4, 3, discount=0.99, generator=gen, dtype=torch.float32)
    mdp, r = world.mdp, world.true_reward
    policy = torch.nn.functional.one_hot(torch.zeros(50, dtype=torch.int64), 4).float()
    calls = [
        ("resolution", lambda: value_iteration(mdp, r, max_iters=100_000)),
        ("max_iters = 10", lambda: value_iteration(mdp, r, max_iters=10)),
        (
            "max_iters = 10",
            lambda: policy_evaluation(mdp, r, policy, method="iterative", max_iters=10),
        ),
        ("max_iters = 5", lambda: soft_value_iteration(mdp, r, max_iters=5, solver="sweeps")),
    ]
    for match, call in calls:
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            call()
        (w,) = [w for w in said if issubclass(w.category, PlanningWarning)]
        assert match in str(w.message) and w.filename == __file__, (w.filename, w.message)


def test_shortest_path_iterations_estimate_their_rate():
    from torch_irl import policy_evaluation, value_iteration
    from torch_irl.envs import drone_world

    world = drone_world(layout=["P....S", ".T..T.", "...T.D", "B....."])
    exact = _exact_values(world.mdp, world.true_reward)
    res = value_iteration(world.mdp, world.true_reward)
    assert res.converged
    scale = float(exact.abs().max())
    assert float((res.values - exact).abs().max()) <= 1e-9 * scale
    ev = policy_evaluation(world.mdp, world.true_reward, res.policy, method="iterative")
    assert ev.converged and float((ev.values - exact).abs().max()) <= 1e-9 * scale


def test_a_slow_state_hidden_behind_a_fast_one_does_not_stop_value_iteration_early():
    # State 0 ends with probability 1/2 a step, state 1 with 1e-6 for a reward of −1e-11:
    # the sweeps' steps halve until they are below tol, state 1's 1e-11 a sweep unseen, and
    # its value after 34 sweeps was −3.5e-10 where the linear solve gives −1e-5.
    from torch_irl import value_iteration

    P = torch.zeros(3, 1, 3, dtype=torch.float64)
    P[0, 0, 0] = P[0, 0, 2] = 0.5
    P[1, 0, 1], P[1, 0, 2] = 1 - 1e-6, 1e-6
    P[2, 0, 2] = 1.0
    reward = torch.tensor([[-1.0], [-1e-11], [0.0]], dtype=torch.float64)
    mdp = TabularMDP.from_dense(
        P,
        torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64),
        discount=1.0,
        terminal=torch.tensor([False, False, True]),
    )
    exact = np.linalg.solve(np.eye(2) - P[:2, 0, :2].numpy(), reward[:2, 0].numpy())
    # At the default tol = 1e-10 float64 cannot resolve N = 1e6 decisions ((N − 1)·ε =
    # 2.2e-10): the values are the exact solve's, and the result says so.
    with pytest.warns(RuntimeWarning, match="stopped at float64's resolution"):
        uncertified = value_iteration(mdp, reward)
    assert not uncertified.converged
    np.testing.assert_allclose(as_numpy(uncertified.values)[:2], exact, rtol=1e-9, atol=0)
    res = value_iteration(mdp, reward, tol=1e-9)
    assert res.converged
    np.testing.assert_allclose(as_numpy(res.values)[:2], exact, rtol=1e-9, atol=0)


def test_a_slow_state_hidden_behind_a_fast_one_does_not_stop_soft_value_iteration_early():
    # The same chain, one action: the soft values are the policy's values; the sweeps
    # stopped at −3.5e-10 for state 1, and Newton's method from there checks and corrects.
    from torch_irl import soft_value_iteration

    P = torch.zeros(3, 1, 3, dtype=torch.float64)
    P[0, 0, 0] = P[0, 0, 2] = 0.5
    P[1, 0, 1], P[1, 0, 2] = 1 - 1e-6, 1e-6
    P[2, 0, 2] = 1.0
    reward = torch.tensor([[-1.0], [-1e-11], [0.0]], dtype=torch.float64, requires_grad=True)
    mdp = TabularMDP.from_dense(
        P,
        torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64),
        discount=1.0,
        terminal=torch.tensor([False, False, True]),
    )
    system = np.eye(2) - P[:2, 0, :2].numpy()
    exact = np.linalg.solve(system, reward.detach()[:2, 0].numpy())
    # At the default tol = 1e-10, float64 cannot certify a state of N = 1e6 decisions
    # ((N − 1)·ε = 2.2e-10): the values are Newton's, and the result says so.
    with pytest.warns(RuntimeWarning, match="stopped at float64's resolution"):
        uncertified = soft_value_iteration(mdp, reward.detach())
    assert not uncertified.converged
    np.testing.assert_allclose(as_numpy(uncertified.values)[:2], exact, rtol=1e-9, atol=0)
    res = soft_value_iteration(mdp, reward, tol=1e-9)
    assert res.converged
    np.testing.assert_allclose(as_numpy(res.values)[:2], exact, rtol=1e-9, atol=0)
    # Its gradient: the expected visits until termination from the start distribution.
    (mdp.initial @ res.values).backward()
    visits = np.linalg.solve(system.T, np.array([0.5, 0.5]))
    np.testing.assert_allclose(as_numpy(reward.grad)[:2, 0], visits, rtol=1e-9)
