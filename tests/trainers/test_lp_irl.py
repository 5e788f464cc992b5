"""Linear-programming IRL (Ng & Russell 2000): the sparse program's optimum against their
dense form, the optimality conditions checked on the recovered reward, their gridworld, and
every bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from oracles import DenseMDP, lp_irl_dense, random_dense_mdp

from torch_irl import Demonstrations, rollout
from torch_irl.envs import gridworld
from torch_irl.mdp import TabularMDP
from torch_irl.planning import value_iteration
from torch_irl.trainers import LinearProgrammingIRL, LPIRLConfig
from torch_irl.trainers.lp_irl import lp_irl, policy_from_demonstrations


def ng_russell_world(discount: float = 0.9):
    """Their 5×5 grid: four moves, wind 0.3, reward 1 in the absorbing upper-right square."""
    cells = torch.zeros(5, 5, dtype=torch.float64)
    cells[0, 4] = 1.0
    return gridworld(
        layout=["....G", ".....", ".....", ".....", "S...."],
        stay=False,
        slip=0.225,
        goal_terminal=False,
        goal_absorbing=True,
        cell_rewards=cells,
        discount=discount,
    )


def _random(seed: int, S: int = 7, A: int = 3):
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, S, A, gamma=0.8, branching=3, disallow=0.2)
    mdp = TabularMDP.from_dense(
        torch.tensor(m.P * m.allowed[..., None]),
        torch.tensor(m.p0),
        discount=m.gamma,
        allowed=torch.tensor(m.allowed),
    )
    q = np.where(m.allowed, rng.normal(size=(S, A)), -np.inf)
    return m, mdp, q.argmax(-1)


def _dense(mdp: TabularMDP) -> DenseMDP:
    S, A = mdp.n_states, mdp.n_actions
    return DenseMDP(
        mdp.to_dense().numpy(),
        np.zeros((S, A)),
        mdp.initial.numpy(),
        mdp.discount,
        mdp.terminal.numpy(),
        mdp.allowed.numpy(),
    )


def _check_optimality(mdp: TabularMDP, actions: np.ndarray, reward: np.ndarray, r_max: float):
    """The expert's policy is optimal for the recovered reward (a linear solve for V_π, then
    every Q(s, a) ≤ Q(s, π(s))), and |R| ≤ R_max."""
    P = mdp.to_dense().numpy()
    S = mdp.n_states
    P_pi = P[np.arange(S), actions]
    V = np.linalg.solve(np.eye(S) - mdp.discount * P_pi, reward)
    Q = reward[:, None] + mdp.discount * P @ V
    Q = np.where(mdp.allowed.numpy(), Q, -np.inf)
    assert (Q.max(-1) - Q[np.arange(S), actions] <= 1e-7).all()
    assert np.abs(reward).max() <= r_max + 1e-9


@pytest.mark.parametrize("lam", [0.0, 0.3, 1.05])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_sparse_program_has_the_optimum_of_the_dense_one(seed, lam):
    m, mdp, actions = _random(seed)
    solution = lp_irl(mdp, torch.tensor(actions), r_max=2.0, l1=lam)
    assert solution.objective == pytest.approx(lp_irl_dense(m, actions, 2.0, lam), abs=1e-7)
    reward = solution.reward.numpy()
    _check_optimality(mdp, actions, reward, 2.0)
    # The reported optimum is the objective of the reported reward, recomputed densely.
    P = mdp.to_dense().numpy()
    S = mdp.n_states
    P_pi = P[np.arange(S), actions]
    V = np.linalg.solve(np.eye(S) - mdp.discount * P_pi, reward)
    gaps = np.where(mdp.allowed.numpy(), (P_pi @ V)[:, None] - P @ V, np.inf)
    gaps[np.arange(S), actions] = np.inf
    margins = np.where(mdp.allowed.numpy().sum(-1) >= 2, gaps.min(-1), 0.0)
    assert solution.margin == pytest.approx(margins.sum(), abs=1e-7)
    assert solution.objective == pytest.approx(margins.sum() - lam * np.abs(reward).sum(), abs=1e-7)
    np.testing.assert_allclose(solution.values.numpy(), V, atol=1e-7)


@pytest.mark.parametrize("lam", [0.0, 1.05])
def test_ng_russell_gridworld(lam):
    world = ng_russell_world()
    mdp = world.mdp
    actions = value_iteration(mdp, world.true_reward).policy.argmax(-1)
    solution = lp_irl(mdp, actions, r_max=1.0, l1=lam)
    assert solution.objective == pytest.approx(
        lp_irl_dense(_dense(mdp), actions.numpy(), 1.0, lam), abs=1e-7
    )
    reward = solution.reward.numpy()
    _check_optimality(mdp, actions.numpy(), reward, 1.0)
    assert reward[4] == pytest.approx(1.0)  # the upper-right square is at R_max
    if lam:  # the penalty makes the reward sparser than the unpenalised one, its peak alone
        assert np.sort(reward)[-2] < 0.5
        plain = lp_irl(mdp, actions, r_max=1.0, l1=0.0).reward
        assert np.abs(reward).sum() < 0.5 * float(plain.abs().sum())


@pytest.mark.parametrize("r_max", [1e-12, 1e-9, 1e20, 1e100])
def test_any_reward_bound_gives_the_scaled_optimum(r_max):
    """The program is homogeneous in R_max: its optimum for R_max is R_max times the one for
    1 (the dense oracle's). HiGHS's absolute tolerances had made 1e-9 five times off, and its
    1e20 infinity made 1e20 an "unbounded" program."""
    world = ng_russell_world()
    mdp = world.mdp
    actions = value_iteration(mdp, world.true_reward).policy.argmax(-1)
    oracle = lp_irl_dense(_dense(mdp), actions.numpy(), 1.0, 1.05)
    solution = lp_irl(mdp, actions, r_max=r_max, l1=1.05)
    assert solution.objective == pytest.approx(r_max * oracle, rel=1e-7)
    reward = solution.reward.numpy() / r_max
    _check_optimality(mdp, actions.numpy(), reward, 1.0)
    assert reward[4] == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"r_max must be positive and at most 1e\+100"):
        LPIRLConfig(r_max=1e101)  # what a run's metrics can square
    with pytest.raises(ValueError, match=r"r_max = 1e\+308 is too large"):
        lp_irl(mdp, actions, r_max=1e308)


def test_terminal_states_keep_zero_reward():
    world = gridworld(layout=["...", ".#.", "..G"], slip=0.1, stay=False, discount=0.9)
    mdp = world.mdp
    actions = value_iteration(mdp, world.true_reward).policy.argmax(-1)
    solution = lp_irl(mdp, actions, r_max=1.0, l1=0.1)
    assert float(solution.reward[mdp.terminal].abs().max()) == 0.0
    live = ~mdp.terminal.numpy()
    # On the live states the expert stays optimal (V = 0 at the terminal state).
    P = mdp.to_dense().numpy()[live][:, :, live]
    S = int(live.sum())
    r = solution.reward.numpy()[live]
    a = actions.numpy()[live]
    V = np.linalg.solve(np.eye(S) - 0.9 * P[np.arange(S), a], r)
    Q = r[:, None] + 0.9 * P @ V
    assert (Q.max(-1) - Q[np.arange(S), a] <= 1e-7).all()


def test_policy_from_demonstrations_is_the_majority_action():
    world = gridworld(layout=["..", ".."], stay=False, goal_terminal=False, discount=0.9)
    # State 0: actions 2, 1, 3, 2 → 2; state 1: 1 and 0 tie → the lower, 0.
    demos = Demonstrations.from_lists(
        [[0, 1, 3], [0, 2, 3], [0, 0, 1], [3, 2], [1, 1]], [[2, 1], [1, 2], [3, 2], [3], [0]]
    )
    np.testing.assert_array_equal(policy_from_demonstrations(world.mdp, demos), [2, 0, 2, 3])
    with pytest.raises(ValueError, match=r"never visit 1 state\(s\).*\[3\]"):
        policy_from_demonstrations(world.mdp, demos.subset(torch.tensor([0, 1, 2, 4])))


def test_trainer_from_demonstrations_resumes_and_reports():
    world = ng_russell_world()
    policy = value_iteration(world.mdp, world.true_reward).policy
    demos = rollout(
        world.mdp, policy, 200, max_length=20, generator=torch.Generator().manual_seed(0)
    )
    logged = []
    trainer = LinearProgrammingIRL(
        world.mdp, demos, config=LPIRLConfig(l1=1.05), logger=lambda s, m: logged.append(s)
    )
    assert not trainer.done and trainer.fit(steps=0).n_steps == 0
    result = trainer.fit()
    assert trainer.done and result.converged and logged == [1]
    from_policy = lp_irl(world.mdp, policy, l1=1.05).reward
    torch.testing.assert_close(result.reward, from_policy)  # every state was visited
    fresh = LinearProgrammingIRL(world.mdp, demos, config=LPIRLConfig(l1=1.05))
    fresh.load_state_dict(trainer.state_dict())
    assert fresh.done and torch.equal(fresh.fit().reward, result.reward) and logged == [1]
    # The result's policy is the reward's greedy policy.
    torch.testing.assert_close(result.policy, value_iteration(world.mdp, result.reward).policy)


def test_bad_inputs():
    world = ng_russell_world()
    mdp = world.mdp
    soft = torch.full((mdp.n_states, mdp.n_actions), 0.25, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"deterministic expert policy, but state 0"):
        lp_irl(mdp, soft)
    # (a row of NaN passed the one-hot test, whose comparisons with NaN are False, and
    # was read as action 0)
    unknown = value_iteration(mdp, world.true_reward).policy.clone()
    unknown[3] = math.nan
    with pytest.raises(ValueError, match=r"but state 3 has π = \[nan"):
        lp_irl(mdp, unknown)
    actions = value_iteration(mdp, world.true_reward).policy.argmax(-1)
    with pytest.raises(ValueError, match="r_max must be positive"):
        lp_irl(mdp, actions, r_max=0.0)
    with pytest.raises(ValueError, match=r"l1 \(λ\) must be >= 0"):
        lp_irl(mdp, actions, l1=-1.0)
    with pytest.raises(ValueError, match="r_max must be positive"):
        LPIRLConfig(r_max=-1.0)
    with pytest.raises(ValueError, match="l1 must be >= 0"):
        LPIRLConfig(l1=-0.5)
    with pytest.raises(ValueError, match="needs a discounted infinite-horizon MDP"):
        lp_irl(mdp.replace(horizon=10), actions)
    with pytest.raises(ValueError, match=r"limited to 20 states \(max_states\).*has 25"):
        LinearProgrammingIRL(mdp, actions, config=LPIRLConfig(max_states=20))
    with pytest.raises(ValueError, match="must be \\(S,\\) actions or a stationary"):
        lp_irl(mdp, soft[None].expand(3, -1, -1))
    with pytest.raises(ValueError, match="policy actions must lie in"):
        lp_irl(mdp, torch.full((mdp.n_states,), 7))
