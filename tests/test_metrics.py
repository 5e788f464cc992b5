"""Evaluation metrics against independent computations."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import as_numpy, dense_of
from oracles import evaluate

from torch_irl import Demonstrations, soft_value_iteration, value_iteration
from torch_irl.envs import drone_world, gridworld, random_mdp
from torch_irl.metrics import (
    expected_return,
    expected_value_difference,
    negative_log_likelihood,
    policy_agreement,
    reach_probability,
    reward_correlation,
    success_probability,
    success_rate,
    visitation_gap,
)


def test_evd_against_an_independent_evaluation():
    world = random_mdp(9, 3, 3, discount=0.9)
    mdp, true = world.mdp, world.true_reward
    assert expected_value_difference(mdp, true, true) == pytest.approx(0.0, abs=1e-9)
    assert expected_value_difference(mdp, true, 3 * true + 1) == pytest.approx(0.0, abs=1e-9)
    learned = torch.randn(9, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    m = dense_of(mdp, true)
    best = evaluate(m, as_numpy(value_iteration(mdp, true).policy))
    mine = evaluate(m, as_numpy(value_iteration(mdp, learned).policy))
    expected = float(np.mean(best - mine))  # uniform start
    evd = expected_value_difference(mdp, true, learned)
    assert evd == pytest.approx(expected, abs=1e-9) and evd >= 0
    soft = expected_value_difference(mdp, true, learned, soft=True, temperature=0.5)
    ref = evaluate(m, as_numpy(soft_value_iteration(mdp, true, temperature=0.5).policy))
    got = evaluate(m, as_numpy(soft_value_iteration(mdp, learned, temperature=0.5).policy))
    assert soft == pytest.approx(float(np.mean(ref - got)), abs=1e-9)


def test_expected_return_and_evd_with_a_finite_horizon():
    world = random_mdp(6, 2, 2, discount=1.0, horizon=4)
    mdp, true = world.mdp, world.true_reward
    policy = value_iteration(mdp, true).policy
    # The optimal policy's return is p₀·V_0 of backward induction.
    assert expected_return(mdp, true, policy) == pytest.approx(
        float(mdp.initial @ value_iteration(mdp, true).values[0])
    )
    assert expected_value_difference(mdp, true, -true) > 0


def test_policy_agreement_nll_gap_and_correlation_by_hand():
    a = torch.tensor([[0.9, 0.1], [0.2, 0.8], [0.6, 0.4]], dtype=torch.float64)
    b = torch.tensor([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    assert policy_agreement(a, b) == pytest.approx(1 / 3)
    w = torch.tensor([3.0, 1.0, 0.0], dtype=torch.float64)
    assert policy_agreement(a, b, weights=w) == pytest.approx(0.75)
    demos = Demonstrations.from_lists([[0, 1, 2], [2, 0]], [[0, 1], [1]])
    nll = negative_log_likelihood(a.log(), demos)
    assert nll == pytest.approx(-(np.log(0.9) + np.log(0.8) + np.log(0.4)) / 3)
    l1, linf = visitation_gap(torch.tensor([1.0, 2.0]), torch.tensor([1.5, 0.0]))
    assert (l1, linf) == (2.5, 2.0)
    x = torch.tensor([1.0, 2.0, 4.0, 3.0], dtype=torch.float64)
    y = torch.tensor([0.0, 5.0, 2.0, 1.0], dtype=torch.float64)
    assert reward_correlation(x, y) == pytest.approx(np.corrcoef(x, y)[0, 1])
    assert reward_correlation(x, 2 * x - 7) == pytest.approx(1.0)


def test_time_indexed_nll():
    log_pi = torch.log(torch.tensor([[[0.5, 0.5]], [[0.1, 0.9]]], dtype=torch.float64))
    demos = Demonstrations.from_lists([[0, 0, 0]], [[0, 1]])
    assert negative_log_likelihood(log_pi, demos) == pytest.approx(-(np.log(0.5) + np.log(0.9)) / 2)


def test_success_rate_on_deterministic_and_drone_worlds():
    world = gridworld(layout=["S..G"])
    east = torch.zeros(4, 5, dtype=torch.float64)
    east[:, 2] = 1.0
    stats = success_rate(world.mdp, east, n_episodes=10, max_length=5, generator=torch.Generator())
    assert stats.success_rate == 1.0 and stats.mean_length == 3.0 and stats.mean_failures is None
    short = success_rate(world.mdp, east, n_episodes=10, max_length=2, generator=torch.Generator())
    assert short.success_rate == 0.0
    drone = drone_world()
    policy = value_iteration(drone.mdp, drone.true_reward).policy
    stats = success_rate(
        drone.mdp,
        policy,
        n_episodes=400,
        max_length=400,
        generator=torch.Generator().manual_seed(0),
        failure=drone.info["failure"],
    )
    assert stats.success_rate == 1.0 and 0 < stats.mean_failures < 1


def _backward_success(dense, pi, terminal, fail, fail_state, limit):
    """P(success within the limit without failure) from each state, by backward recursion
    over the remaining steps (numpy): f_k(s) = Σ_a π(a|s) Σ_s' P̃(s'|s, a) f_{k−1}(s'), where
    P̃ removes the failure mass that lands in fail_state."""
    clean = dense.copy()
    if fail is not None:
        clean[:, :, fail_state] -= fail
    f = terminal.astype(float)
    for _ in range(limit):
        f = np.where(terminal, 1.0, np.einsum("sa,sat,t->s", pi, clean, f))
    return f


def test_success_probability_against_a_backward_recursion_and_sampling():
    world = drone_world(layout=["P..S", ".T.D", "B..."], wind=0.2)
    mdp = world.mdp
    policy = soft_value_iteration(
        mdp.replace(discount=0.95), world.true_reward, temperature=0.5
    ).policy
    dense, pi = as_numpy(mdp.to_dense()), as_numpy(policy)
    terminal, p0 = as_numpy(mdp.terminal), as_numpy(mdp.initial)
    fail, fail_state = as_numpy(world.info["failure"]), world.info["failure_state"]
    for limit in (1, 5, 40):
        plain = success_probability(mdp, policy, max_length=limit)
        assert plain == pytest.approx(
            p0 @ _backward_success(dense, pi, terminal, None, 0, limit), abs=1e-12
        )
        clean = success_probability(
            mdp, policy, max_length=limit, failure=world.info["failure"], failure_state=fail_state
        )
        oracle = p0 @ _backward_success(dense, pi, terminal, fail, fail_state, limit)
        assert clean == pytest.approx(oracle, abs=1e-12) and clean <= plain
    sampled = success_rate(
        mdp, policy, n_episodes=20_000, max_length=40, generator=torch.Generator().manual_seed(0)
    ).success_rate
    exact = success_probability(mdp, policy, max_length=40)
    assert abs(sampled - exact) < 4 * np.sqrt(exact * (1 - exact) / 20_000) + 1e-9
    with pytest.raises(ValueError, match="together"):
        success_probability(mdp, policy, max_length=3, failure=world.info["failure"])


def test_reach_probability_from_every_state_against_a_backward_recursion():
    world = drone_world(layout=["P..S", ".T.D", "B..."], wind=0.2)
    mdp = world.mdp
    policy = soft_value_iteration(
        mdp.replace(discount=0.9), world.true_reward, temperature=1.0
    ).policy
    dense, pi, terminal = as_numpy(mdp.to_dense()), as_numpy(policy), as_numpy(mdp.terminal)
    fail, fail_state = as_numpy(world.info["failure"]), world.info["failure_state"]
    for limit in (0, 1, 7, 60):
        reach = reach_probability(mdp, policy, max_length=limit)
        oracle = _backward_success(dense, pi, terminal, None, 0, limit)
        np.testing.assert_allclose(as_numpy(reach), oracle, atol=1e-12)
        clean = reach_probability(
            mdp, policy, max_length=limit, failure=world.info["failure"], failure_state=fail_state
        )
        oracle = _backward_success(dense, pi, terminal, fail, fail_state, limit)
        np.testing.assert_allclose(as_numpy(clean), oracle, atol=1e-12)
    # A time-indexed policy: π_k at decision k, from every state (a loop over steps).
    h = 6
    logits = torch.randn(h, *policy.shape, generator=torch.Generator().manual_seed(0))
    pis = torch.softmax(logits.double().masked_fill(~mdp.allowed, float("-inf")), dim=-1)
    timed = mdp.replace(horizon=h)
    f = terminal.astype(float)
    for k in reversed(range(h)):
        f = np.where(terminal, 1.0, np.einsum("sa,sat,t->s", as_numpy(pis[k]), dense, f))
    np.testing.assert_allclose(as_numpy(reach_probability(timed, pis, max_length=h)), f, atol=1e-12)
    with pytest.raises(ValueError, match="fewer than"):
        reach_probability(timed, pis, max_length=h + 1)
