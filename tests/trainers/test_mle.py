"""Maximum-likelihood IRL (NFXP): the log-likelihood, its gradient, Hessian and scores against
a dense NumPy implementation written here (complex-step derivatives), standard errors against
their formulas, identification, the bus engine's first stage against counts, and bad input."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from torch_irl import TabularMDP, rollout, soft_value_iteration
from torch_irl.data import Panel
from torch_irl.data.simulate import simulate_panel
from torch_irl.envs import bus_engine
from torch_irl.envs.bus_engine import estimate_increments
from torch_irl.inference import NotIdentified, covariance, estimate_table
from torch_irl.planning.tangents import log_policy_jacobian
from torch_irl.rewards import LinearReward
from torch_irl.trainers.mle import ChoiceData, MaximumLikelihoodIRL, MLEConfig


# ------------------------------------------------------------------- the NumPy oracle
def _lse(z):
    """log Σ exp over the last axis, for complex z (the max of the real part shifts)."""
    m = z.real.max(-1, keepdims=True)
    return m[..., 0] + np.log(np.exp(z - m).sum(-1))


def _oracle_log_policy(P, phi, theta, gamma, horizon=None):
    """log π of r = φθ by dense soft value iteration in complex arithmetic (so that the
    complex step gives exact derivatives): to 1e-15 for γ < 1, exactly for a horizon.

    log π = Q − lse(Q) does not change when V shifts by a constant (Q shifts by γ times it,
    lse(Q) too), so the sweeps stop when V's changes are a constant to 1e-15: V − V̄
    converges at the chain's mixing rate, V itself only at γ (350,000 sweeps at 0.9999)."""
    r = phi @ theta  # (S, A)
    n = P.shape[0]
    if horizon is not None:
        v = np.zeros(n, dtype=complex)
        out = []
        for _ in range(horizon):
            q = r + gamma * P @ v
            v = _lse(q)
            out.append(q - v[:, None])
        return np.stack(out[::-1])
    v = np.zeros(n, dtype=complex)
    for _ in range(20_000):
        new = _lse(r + gamma * P @ v)
        change = new - v
        if np.abs(change - change.mean()).max() < 1e-15:
            v = new
            break
        v = new
    q = r + gamma * P @ v
    return q - _lse(q)[:, None]


def _oracle(P, phi, theta, gamma, cells, counts, horizon=None):
    """(L, ∂L/∂θ by complex step, log π at the cells and its complex-step Jacobian)."""
    h = 1e-30
    lp = _oracle_log_policy(P, phi, theta.astype(complex), gamma, horizon)
    idx = tuple(cells.T)
    value = float((counts * lp[idx]).sum().real)
    grad, jac = np.zeros(len(theta)), np.zeros((len(cells), len(theta)))
    for k in range(len(theta)):
        step = theta.astype(complex)
        step[k] += 1j * h
        lpk = _oracle_log_policy(P, phi, step, gamma, horizon)
        jac[:, k] = lpk[idx].imag / h
        grad[k] = (counts * lpk[idx]).sum().imag / h
    return value, grad, lp[idx].real, jac


def _oracle_hessian(P, phi, theta, gamma, cells, counts, horizon=None):
    """Richardson-extrapolated central differences of the complex-step gradient."""

    def g(t):
        return _oracle(P, phi, t, gamma, cells, counts, horizon)[1]

    def central(d):
        cols = []
        for k in range(len(theta)):
            e = np.zeros(len(theta))
            e[k] = d
            cols.append((g(theta + e) - g(theta - e)) / (2 * d))
        return np.stack(cols, 1)

    d = 1e-3
    return (4 * central(d / 2) - central(d)) / 3


def _problem(seed, *, horizon=None, gamma=0.9):
    gen = torch.Generator().manual_seed(seed)
    S, A, K, F = 6, 3, 3, 3
    next_state = torch.randint(S, (S, A, K), generator=gen)
    prob = torch.rand(S, A, K, generator=gen, dtype=torch.float64) + 0.05
    prob /= prob.sum(-1, keepdim=True)
    mdp = TabularMDP(
        next_state,
        prob,
        torch.full((S,), 1 / S, dtype=torch.float64),
        discount=1.0 if horizon else gamma,
        horizon=horizon,
    )
    phi = torch.randn(S, A, F, generator=gen, dtype=torch.float64)
    theta = torch.randn(F, generator=gen, dtype=torch.float64)
    policy = soft_value_iteration(mdp, phi @ theta).policy
    demos = rollout(mdp, policy, 40, max_length=horizon or 8, generator=gen)
    return mdp, phi, theta, demos


@pytest.mark.parametrize(
    "horizon, gamma", [(None, 0.9), (None, 0.99), (None, 0.9999), (4, 1.0)], ids=str
)
def test_log_likelihood_gradient_hessian_and_scores_against_a_dense_numpy_oracle(horizon, gamma):
    mdp, phi, theta_star, demos = _problem(1, horizon=horizon, gamma=gamma)
    model = LinearReward(3)
    trainer = MaximumLikelihoodIRL(mdp, phi, model, demos)
    theta = theta_star + 0.3  # away from any optimum
    value, grad, hess, _ = trainer._value_and_grad(theta, hessian=True)
    choices = trainer.choices
    cells, counts = choices.cells.numpy(), choices.counts.numpy().astype(float)
    P = mdp.to_dense().numpy()
    o_value, o_grad, _, o_jac = _oracle(
        P, phi.numpy(), theta.numpy(), mdp.discount, cells, counts, horizon
    )
    assert value == pytest.approx(o_value, rel=1e-10)
    np.testing.assert_allclose(grad.numpy(), o_grad, rtol=1e-7, atol=1e-9)
    o_hess = _oracle_hessian(P, phi.numpy(), theta.numpy(), mdp.discount, cells, counts, horizon)
    scale = np.abs(o_hess).max()
    np.testing.assert_allclose(hess.numpy(), o_hess, rtol=1e-7, atol=1e-7 * scale)
    scores = trainer._cell_scores(theta)
    np.testing.assert_allclose(scores.numpy(), o_jac, rtol=1e-8, atol=1e-10)


def test_the_estimate_maximises_the_likelihood_and_scores_sum_to_zero_there():
    mdp, phi, _, demos = _problem(2)
    trainer = MaximumLikelihoodIRL(mdp, phi, LinearReward(3), demos)
    result = trainer.fit()
    assert result.converged
    choices = trainer.choices
    total_score = (result.cell_scores * choices.counts[:, None]).sum(0)
    assert float(total_score.abs().max()) < 1e-6
    # No direction of a small step raises the oracle's likelihood.
    P, cells = mdp.to_dense().numpy(), choices.cells.numpy()
    counts = choices.counts.numpy().astype(float)
    best = _oracle(P, phi.numpy(), result.theta.numpy(), mdp.discount, cells, counts)[0]
    rng = np.random.default_rng(0)
    for _ in range(6):
        nudge = result.theta.numpy() + 1e-3 * rng.normal(size=3)
        assert _oracle(P, phi.numpy(), nudge, mdp.discount, cells, counts)[0] <= best + 1e-9
    assert np.linalg.eigvalsh(-result.hessian.numpy()).min() > 0


def test_standard_errors_against_their_formulas():
    world = bus_engine()
    policy = soft_value_iteration(world.mdp, world.true_reward).policy
    panel = simulate_panel(
        world.mdp, policy, n_units=30, n_periods=80, generator=torch.Generator().manual_seed(3)
    )
    trainer = MaximumLikelihoodIRL(
        world.mdp, world.features, LinearReward(2), panel, parameter_names=("theta_1", "RC")
    )
    result = trainer.fit()
    assert result.converged
    # Per-observation scores, one row per panel row, by the forward-mode Jacobian.
    choices = result.choices
    per_row = result.cell_scores[choices.observation_cells].numpy()
    h = result.hessian.numpy()
    inv = np.linalg.inv(-h)
    b = per_row.T @ per_row
    units = np.zeros((panel.n_units, 2))
    np.add.at(units, panel.unit.numpy(), per_row)
    g = panel.n_units
    clustered = inv @ (g / (g - 1) * units.T @ units) @ inv
    for method, expect in (
        ("hessian", inv),
        ("bhhh", np.linalg.inv(b)),
        ("sandwich", inv @ b @ inv),
        ("cluster", clustered),
    ):
        np.testing.assert_allclose(covariance(result, method).numpy(), expect, rtol=1e-10)
    table = estimate_table(result, method="hessian", level=0.9)
    row = table.rows()[1]
    se = math.sqrt(inv[1, 1])
    assert row["name"] == "RC" and row["std_error"] == pytest.approx(se)
    assert row["z"] == pytest.approx(row["estimate"] / se)
    assert row["p_value"] == pytest.approx(math.erfc(abs(row["z"]) / math.sqrt(2)))
    assert row["ci_high"] - row["estimate"] == pytest.approx(1.6448536269514722 * se)


def test_a_parameter_the_data_cannot_identify_is_named_not_tabulated_as_nan():
    world = bus_engine(n_bins=20)
    policy = soft_value_iteration(world.mdp, world.true_reward).policy
    panel = simulate_panel(
        world.mdp, policy, n_units=10, n_periods=40, generator=torch.Generator().manual_seed(0)
    )
    # A third feature that copies the replacement indicator: RC and "copy" enter only as
    # their sum, so the likelihood is flat along RC − copy.
    phi = torch.cat([world.features, world.features[..., 1:]], dim=-1)
    trainer = MaximumLikelihoodIRL(
        world.mdp, phi, LinearReward(3), panel, parameter_names=("theta_1", "RC", "copy")
    )
    result = trainer.fit()
    with pytest.raises(NotIdentified, match="RC, copy"):
        covariance(result, "hessian")
    table = estimate_table(result)
    assert table.std_errors is None and "not identify" in table.note
    assert all(r["std_error"] is None for r in table.rows())
    assert "not identified" in table.format()


def _increments_made_here(panel: Panel, top: int) -> tuple[list[int], list[int]]:
    """(observed increments' counts, censored transitions' counts by the bins m that were
    left to the top one: the increment is at least m), from the panel's rows."""
    counts, at_least = [0, 0, 0], [0, 0, 0]
    rows = list(zip(panel.unit.tolist(), panel.state.tolist(), panel.action.tolist(), strict=True))
    for (u, x, a), (u2, x2, _) in itertools.pairwise(rows):
        if u != u2:
            continue
        base = 0 if a == 1 else x
        if x2 == top and base + 2 > top:
            at_least[top - base] += 1
        else:
            counts[x2 - base] += 1
    return counts, at_least


def test_the_first_stage_against_counts_made_here():
    world = bus_engine(n_bins=90, increments=(0.2, 0.5, 0.3))
    policy = soft_value_iteration(world.mdp, world.true_reward).policy
    panel = simulate_panel(
        world.mdp, policy, n_units=15, n_periods=50, generator=torch.Generator().manual_seed(5)
    )
    counts, at_least = _increments_made_here(panel, 89)
    assert sum(at_least) == 0  # (the premise: no bus reaches the top bin)
    est = estimate_increments(panel, discount=world.mdp.discount)
    assert est.counts.tolist() == counts and est.n_censored == 0
    n = sum(counts)
    p = np.array(counts) / n
    np.testing.assert_allclose(est.increments.numpy(), p)
    np.testing.assert_allclose(est.std_errors.numpy(), np.sqrt(p * (1 - p) / n))
    dense = est.mdp.to_dense().numpy()
    assert dense[10, 0, 11] == pytest.approx(p[1]) and dense[10, 1, 2] == pytest.approx(p[2])
    assert dense[89, 0, 89] == pytest.approx(1.0)  # the top bin absorbs


def _censored_log_likelihood(free: np.ndarray, counts: list[int], at_least: list[int]) -> float:
    """Σ_j d_j log p_j + Σ_m c_m log P(j ≥ m), p = (free, 1 − Σ free)."""
    p = np.append(free, 1 - free.sum())
    if (p <= 0).any():
        return -np.inf
    tail = np.cumsum(p[::-1])[::-1]  # P(j ≥ m)
    return float(np.dot(counts, np.log(p)) + np.dot(at_least, np.log(tail)))


def test_censored_increments_maximise_the_censored_likelihood():
    # 8 bins: buses reach the top one, where an increment of 1 or 2 from bin 6 (or of 0, 1
    # or 2 from bin 7) all read as bin 7. Leaving those transitions out kept bin 6's only
    # where its increment was 0: p̂_0 0.326 against the truth 0.3, 7 standard errors off
    # with 2,000 buses.
    from scipy.optimize import minimize

    truth = np.array([0.3, 0.6, 0.1])
    world = bus_engine(n_bins=8, replacement_cost=60.0, increments=tuple(truth), discount=0.99)
    policy = soft_value_iteration(world.mdp, world.true_reward).policy
    panel = simulate_panel(
        world.mdp, policy, n_units=1000, n_periods=12, generator=torch.Generator().manual_seed(0)
    )
    counts, at_least = _increments_made_here(panel, 7)
    assert at_least[1] + at_least[2] > 500  # (the premise: censoring matters here)
    est = estimate_increments(panel, discount=0.99)
    assert est.counts.tolist() == counts and est.n_censored == sum(at_least)
    assert est.n_transitions == sum(counts) + at_least[1] + at_least[2]

    def loss(z):
        return -_censored_log_likelihood(z, counts, at_least)

    best = minimize(
        loss,
        np.array([0.3, 0.3]),
        method="Nelder-Mead",
        options={"xatol": 1e-12, "fatol": 1e-12, "maxiter": 4000},
    )
    p = np.append(best.x, 1 - best.x.sum())
    np.testing.assert_allclose(est.increments.numpy(), p, atol=1e-7)
    assert np.all(np.abs(est.increments.numpy() - truth) < 4 * est.std_errors.numpy())
    # The standard errors: the inverse of the censored likelihood's observed information in
    # (p_0, p_1), by central differences, p_2 = 1 − p_0 − p_1 through the delta method.
    x, h = p[:2], 1e-5
    hess = np.zeros((2, 2))
    for i in range(2):
        for j in range(2):
            e_i, e_j = np.eye(2)[i] * h, np.eye(2)[j] * h
            hess[i, j] = (
                _censored_log_likelihood(x + e_i + e_j, counts, at_least)
                - _censored_log_likelihood(x + e_i - e_j, counts, at_least)
                - _censored_log_likelihood(x - e_i + e_j, counts, at_least)
                + _censored_log_likelihood(x - e_i - e_j, counts, at_least)
            ) / (4 * h * h)
    cov = np.linalg.inv(-hess)
    grad = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]])
    expected = np.sqrt(np.diag(grad @ cov @ grad.T))
    np.testing.assert_allclose(est.std_errors.numpy(), expected, rtol=1e-4)


def test_censored_mass_the_data_cannot_share_is_an_error():
    # Bin 2 kept at 2 (an increment of 0); bin 8 of 10 kept into the top bin 9: an increment
    # of 1 or 2, and no transition is observed to have either.
    panel = Panel.from_arrays(
        [0, 0, 1, 1], [0, 1, 0, 1], [2, 2, 8, 9], [0, 0, 0, 0], n_states=10, n_actions=2
    )
    with pytest.raises(ValueError, match="increments of 1 or more"):
        estimate_increments(panel, discount=0.99)


def test_bad_input_is_named():
    world = bus_engine(n_bins=10)
    mdp, phi = world.mdp, world.features
    keep_only = Panel.from_arrays(
        [0, 0, 1], [0, 1, 0], [0, 1, 0], [0, 0, 0], n_states=10, n_actions=2, min_periods=1
    )
    with pytest.raises(ValueError, match="without variation in the actions"):
        MaximumLikelihoodIRL(mdp, phi, LinearReward(2), keep_only)
    wide = Panel.from_arrays([0, 0], [0, 1], [0, 1], [0, 1], n_states=11, n_actions=2)
    with pytest.raises(ValueError, match="S = 11"):
        MaximumLikelihoodIRL(mdp, phi, LinearReward(2), wide)
    ok = Panel.from_arrays([0, 0], [0, 1], [0, 1], [0, 1], n_states=10, n_actions=2)
    with pytest.raises(ValueError, match="parameter_names lists 1 names"):
        MaximumLikelihoodIRL(mdp, phi, LinearReward(2), ok, parameter_names=("a",))
    with pytest.raises(TypeError, match="data"):
        MaximumLikelihoodIRL(mdp, phi, LinearReward(2), torch.zeros(3))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="dtype"):
        MaximumLikelihoodIRL(mdp, phi, LinearReward(2, dtype=torch.float32), ok)
    for kwargs, match in (
        ({"optimizer": "adam"}, "optimizer"),
        ({"tol": 0.0}, "tol"),
        ({"max_steps": 0}, "max_steps"),
        ({"temperature": -1.0}, "temperature"),
    ):
        with pytest.raises(ValueError, match=match):
            MLEConfig(**kwargs)
    with pytest.raises(ValueError, match="increment of 3"):
        jump = Panel.from_arrays([0, 0], [0, 1], [2, 5], [0, 0], n_states=10, n_actions=2)
        estimate_increments(jump, discount=0.99)


def test_a_choice_recorded_in_a_terminal_state_is_refused():
    # No choice is made in a terminal state: counted, its row added log(1/A) to the
    # log-likelihood and one to the observations, with θ unchanged.
    P = np.full((4, 3, 4), 0.25)
    terminal = torch.tensor([False, False, False, True])
    mdp = TabularMDP.from_dense(
        torch.tensor(P),
        torch.full((4,), 0.25, dtype=torch.float64),
        discount=0.9,
        terminal=terminal,
    )
    phi = torch.randn(4, 3, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    panel = Panel.from_arrays(
        [0, 0, 0, 1, 1, 1],
        [0, 1, 2, 0, 1, 2],
        [0, 1, 3, 1, 2, 3],
        [1, 0, 2, 0, 1, 0],
        n_states=4,
        n_actions=3,
    )
    with pytest.raises(
        ValueError, match=r"2 observed choice\(s\) are in terminal states \(the first in state 3\)"
    ):
        MaximumLikelihoodIRL(mdp, phi, LinearReward(2), panel)


def test_choice_data_groups_observations_by_cell():
    states = torch.tensor([3, 1, 3, 3, 1])
    actions = torch.tensor([0, 1, 0, 1, 1])
    data = ChoiceData.of(states, actions, torch.tensor([0, 0, 1, 1, 2]))
    pairs = {tuple(c): int(n) for c, n in zip(data.cells.tolist(), data.counts, strict=True)}
    assert pairs == {(1, 1): 2, (3, 0): 2, (3, 1): 1}
    assert data.n_units == 3 and data.n_observations == 5
    recovered = data.cells[data.observation_cells]
    assert torch.equal(recovered, torch.stack([states, actions], 1))


def test_log_policy_jacobian_in_a_shortest_path_with_terminals():
    """Against central differences of the planner itself (γ = 1, terminal states)."""
    gen = torch.Generator().manual_seed(4)
    S, A, K = 6, 2, 2
    next_state = torch.randint(S, (S, A, K), generator=gen)
    prob = torch.full((S, A, K), 0.5, dtype=torch.float64)
    terminal = torch.zeros(S, dtype=torch.bool)
    terminal[-1] = True
    next_state[:, :, 1] = S - 1  # every step may end the episode
    mdp = TabularMDP(
        next_state,
        prob,
        torch.full((S,), 1 / S, dtype=torch.float64),
        discount=1.0,
        terminal=terminal,
    )
    phi = torch.randn(S, A, 2, generator=gen, dtype=torch.float64)
    theta = torch.tensor([0.3, -0.5], dtype=torch.float64)

    def lp(t):
        return soft_value_iteration(mdp, phi @ t, tol=1e-13).log_policy

    jac = log_policy_jacobian(mdp, lp(theta), phi)
    for k in range(2):
        e = torch.zeros(2, dtype=torch.float64)
        e[k] = 1e-5
        fd = (lp(theta + e) - lp(theta - e)) / 2e-5
        live = ~terminal
        torch.testing.assert_close(jac[live, :, k], fd[live], rtol=1e-6, atol=1e-8)
        assert torch.all(jac[terminal] == 0)


def test_the_three_optimisers_reach_the_same_maximum():
    mdp, phi, _, demos = _problem(6)
    estimates = {}
    for optimizer in ("newton", "bhhh", "lbfgs"):
        config = MLEConfig(optimizer=optimizer, tol=1e-10, max_steps=200)
        result = MaximumLikelihoodIRL(mdp, phi, LinearReward(3), demos, config=config).fit()
        assert result.converged, optimizer
        estimates[optimizer] = result.theta
    torch.testing.assert_close(estimates["bhhh"], estimates["newton"], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(estimates["lbfgs"], estimates["newton"], rtol=1e-5, atol=1e-6)


def test_an_mlp_reward_fits_by_lbfgs_at_least_as_well_as_the_linear_one():
    from torch_irl.rewards import MLPReward

    mdp, phi, _, demos = _problem(7)
    linear = MaximumLikelihoodIRL(mdp, phi, LinearReward(3), demos).fit()
    model = MLPReward(3, (16,), generator=torch.Generator().manual_seed(0))
    trainer = MaximumLikelihoodIRL(
        mdp, phi, model, demos, config=MLEConfig(optimizer="lbfgs", max_steps=30, tol=1e-6)
    )
    start = trainer.log_likelihood(trainer.theta)
    result = trainer.fit()
    assert result.log_likelihood > start
    # An MLP on the same features can express the linear reward's policy and more.
    assert result.log_likelihood >= linear.log_likelihood - 0.5
    assert len(result.parameter_names) == sum(p.numel() for p in model.parameters())
