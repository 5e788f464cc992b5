"""EPIC against a dense NumPy implementation of Gleave et al. (2021)'s definitions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import to_tabular
from oracles import random_dense_mdp

from torch_irl import TabularMDP
from torch_irl.metrics import epic_distance


def _oracle(P, R, w, gamma, terminal, allowed):
    """The canonically shaped reward (Def. 4.1) and the weighted moments of EPIC written
    out densely with loops: R (S, A, S), w (S, A) coverage of decisions; D_S its state
    marginal, D_A(a | x) its conditional (uniform over allowed actions where x has no
    weight); a decision at a terminal state pays 0."""
    S, A, _ = P.shape
    R = np.where(terminal[:, None, None], 0.0, R)
    w = np.where(allowed & ~terminal[:, None], w, 0.0)
    w = w / w.sum()
    q = w.sum(1)
    pi = np.zeros((S, A))
    for x in range(S):
        if q[x] > 0:
            pi[x] = w[x] / q[x]
        else:
            pi[x] = allowed[x] / allowed[x].sum()

    def mean_from(x):  # E[R(x, A, S')], A ~ D_A(.|x), S' ~ D_S
        return sum(pi[x, a] * q[y] * R[x, a, y] for a in range(A) for y in range(S))

    m = np.array([mean_from(x) for x in range(S)])
    overall = sum(q[x] * m[x] for x in range(S))
    C = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            for t in range(S):
                C[s, a, t] = R[s, a, t] + gamma * m[t] - m[s] - gamma * overall
    D = w[:, :, None] * P
    mu = (D * C).sum()
    cov = lambda x, y: (D * (x - (D * x).sum()) * (y - (D * y).sum())).sum()  # noqa: E731
    return C, mu, cov, D


def _epic_oracle(P, Ra, Rb, w, gamma, terminal, allowed) -> float:
    Ca, _, cov, _ = _oracle(P, Ra, w, gamma, terminal, allowed)
    Cb, *_ = _oracle(P, Rb, w, gamma, terminal, allowed)
    rho = cov(Ca, Cb) / np.sqrt(cov(Ca, Ca) * cov(Cb, Cb))
    return float(np.sqrt((1 - rho) / 2))


def _world(seed, S=6, A=3, **kw):
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, S, A, branching=3, **kw)
    return rng, m, to_tabular(m)


def _dense3(R, S, A):
    R = np.asarray(R)
    if R.shape == (S,):
        return np.broadcast_to(R[:, None, None], (S, A, S))
    if R.shape == (S, A):
        return np.broadcast_to(R[:, :, None], (S, A, S))
    return R


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("form", ["state", "state_action", "callable"])
@pytest.mark.parametrize("coverage", ["uniform", "states", "pairs"])
def test_epic_matches_the_dense_definition(seed, form, coverage):
    rng, m, mdp = _world(seed, n_terminal=1, disallow=0.2)
    S, A = m.S, m.A
    shape = {"state": (S,), "state_action": (S, A), "callable": (S, A, S)}[form]
    Ra, Rb = rng.normal(size=shape), rng.normal(size=shape)
    if coverage == "uniform":
        w, cov = np.ones((S, A)) / np.maximum(m.allowed.sum(1, keepdims=True), 1), "uniform"
    elif coverage == "states":
        d = rng.random(S)
        d[0] = 0.0  # a state the coverage misses: its actions are uniform
        w, cov = d[:, None] * m.allowed / m.allowed.sum(1, keepdims=True), torch.tensor(d)
    else:
        w = rng.random((S, A))
        cov = torch.tensor(w)

    def arg(R):
        if form != "callable":
            return torch.tensor(R)
        table = torch.tensor(R)
        return lambda s, a, t: table[s, a, t]

    got = float(epic_distance(mdp, arg(Ra), arg(Rb), coverage=cov))
    want = _epic_oracle(
        m.P, _dense3(Ra, S, A), _dense3(Rb, S, A), w, m.gamma, m.terminal, m.allowed
    )
    assert got == pytest.approx(want, abs=1e-9)


def test_a_sparse_reward_is_zero_off_the_successor_table():
    rng, m, mdp = _world(7)
    S, A, K = mdp.next_state.shape
    sparse_a = torch.tensor(rng.normal(size=(S, A, K)))
    sparse_b = torch.tensor(rng.normal(size=(S, A, K)))
    dense = []
    for sparse in (sparse_a, sparse_b):
        R = np.zeros((S, A, S))
        for s in range(S):
            for a in range(A):
                for k in range(K):
                    if float(mdp.prob[s, a, k]) > 0:
                        R[s, a, int(mdp.next_state[s, a, k])] = float(sparse[s, a, k])
        dense.append(R)
    w = np.ones((S, A)) / A
    want = _epic_oracle(m.P, dense[0], dense[1], w, m.gamma, m.terminal, m.allowed)
    assert float(epic_distance(mdp, sparse_a, sparse_b)) == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_shaping_scale_and_constants_leave_the_distance_at_zero(seed):
    rng, m, mdp = _world(seed, S=7)
    S, A = m.S, m.A
    R = rng.normal(size=(S, A, S))
    lam, c = rng.uniform(0.1, 5.0), rng.normal()
    phi = rng.normal(size=S) * 3
    shaped = lam * R + m.gamma * phi[None, None, :] - phi[:, None, None] + c
    tr, ts = torch.tensor(R), torch.tensor(shaped)

    def fa(s, a, t):
        return tr[s, a, t]

    def fb(s, a, t):
        return ts[s, a, t]

    for cov in ("uniform", torch.tensor(rng.random(S)), torch.tensor(rng.random((S, A)))):
        assert float(epic_distance(mdp, fa, fb, coverage=cov)) <= 1e-9
    # A state reward against its shaped, rescaled self (a callable: shaping is defined off
    # the successor table too, where a sparse table would read 0).
    r, tphi = torch.tensor(rng.normal(size=S)), torch.tensor(phi)
    shaped_r = lambda s, a, t: 2.0 * r[s] + m.gamma * tphi[t] - tphi[s] - 1.0  # noqa: E731
    assert float(epic_distance(mdp, r, shaped_r)) <= 1e-9


@pytest.mark.parametrize("seed", range(3))
def test_opposite_rewards_are_at_distance_one_and_equal_ones_at_zero(seed):
    rng, m, mdp = _world(seed, n_terminal=1, disallow=0.2)
    for shape in ((m.S,), (m.S, m.A)):
        r = torch.tensor(rng.normal(size=shape))
        assert float(epic_distance(mdp, r, -r)) == pytest.approx(1.0, abs=1e-12)
        assert float(epic_distance(mdp, r, r)) <= 1e-12
        assert float(epic_distance(mdp, r, 3 * r)) <= 1e-12


def test_with_terminal_states_a_constant_is_a_different_reward():
    # A terminal state pays nothing, so R + c changes which episodes are worth ending
    # (and the canonicalisation reads the terminal state as 0): not EPIC-equivalent.
    rng, m, mdp = _world(0, n_terminal=1)
    r = torch.tensor(rng.normal(size=m.S))
    assert float(epic_distance(mdp, r, r + 2)) > 0.01
    _, m, mdp = _world(0)  # without terminal states it is
    r = torch.tensor(rng.normal(size=m.S))
    assert float(epic_distance(mdp, r, r + 2)) <= 1e-9


def test_symmetry_and_the_triangle_inequality_on_random_triples():
    rng, m, mdp = _world(11, S=8, A=3, n_terminal=1, disallow=0.1)
    n = 40
    x, y, z = (torch.tensor(rng.normal(size=(n, m.S, m.A))) for _ in range(3))
    dxy, dyx = epic_distance(mdp, x, y), epic_distance(mdp, y, x)
    assert dxy.shape == (n,)
    assert torch.allclose(dxy, dyx, atol=1e-14)
    dyz, dxz = epic_distance(mdp, y, z), epic_distance(mdp, x, z)
    assert bool((dxz <= dxy + dyz + 1e-12).all())
    assert bool(((dxy >= 0) & (dxy <= 1)).all())
    # Batched entries are the single computations.
    for i in (0, 17):
        assert float(dxy[i]) == pytest.approx(float(epic_distance(mdp, x[i], y[i])), abs=1e-14)
    # Broadcasting a single reward against a batch.
    assert torch.allclose(epic_distance(mdp, x[0], y), epic_distance(mdp, x[:1], y), atol=0)


def test_a_constant_reward_sits_at_one_half():
    _, m, mdp = _world(3)
    r = torch.randn(m.S, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    const = torch.full((m.S,), 4.0, dtype=torch.float64)
    assert float(epic_distance(mdp, r, const)) == pytest.approx(0.5, abs=1e-12)
    assert float(epic_distance(mdp, const, torch.zeros(m.S, dtype=torch.float64))) == 0.0


def test_values_at_terminal_states_and_disallowed_actions_do_not_count():
    rng, m, mdp = _world(5, n_terminal=2, disallow=0.3)
    r = torch.tensor(rng.normal(size=(m.S, m.A)))
    other = r.clone()
    other[mdp.terminal] = 100.0
    other[~mdp.allowed & ~mdp.terminal[:, None]] = float("-inf")
    assert float(epic_distance(mdp, r, other)) <= 1e-12


def test_an_offset_or_a_value_no_transition_reads_does_not_make_a_reward_constant():
    # The test for a constant compared the canonical reward's spread with the largest value
    # of the reward, offset and unread states included: r + 1e10 (which float64 holds to
    # 1e-6) and a value of 1e10 at a state the coverage neither weighs nor enters were
    # taken as constants, at distance 1/2 from r.
    swap = torch.tensor([[[0], [1]], [[1], [0]], [[2], [2]]])
    mdp = TabularMDP(
        swap,
        torch.ones(3, 2, 1, dtype=torch.float64),
        torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64),
        discount=0.9,
    )
    r = torch.tensor([0.0, 1.0, 0.5], dtype=torch.float64)
    for offset in (1e10, 2e10):
        assert float(epic_distance(mdp, r + offset, r)) <= 1e-12
    unread = torch.tensor([0.0, 1.0, 1e10], dtype=torch.float64)
    coverage = torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64)
    assert float(epic_distance(mdp, unread, r, coverage=coverage)) <= 1e-12
    # (a constant is still one: 1/2 from r, as test_a_constant_reward_sits_at_one_half says)
    flat = torch.full((3,), 1e10, dtype=torch.float64)
    assert float(epic_distance(mdp, flat, r)) == pytest.approx(0.5)


def test_errors_name_the_argument():
    _, m, mdp = _world(0)
    r = torch.zeros(m.S, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"reward_b must have shape"):
        epic_distance(mdp, r, torch.zeros(m.S + 1))
    with pytest.raises(TypeError, match="reward_a must be"):
        epic_distance(mdp, [0.0] * m.S, r)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="coverage must have shape"):
        epic_distance(mdp, r, r, coverage=torch.ones(m.S + 1))
    with pytest.raises(ValueError, match="coverage must be 'uniform'"):
        epic_distance(mdp, r, r, coverage="expert")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="no weight"):
        epic_distance(mdp, r, r, coverage=torch.zeros(m.S))
    with pytest.raises(ValueError, match="non-negative"):
        epic_distance(mdp, r, r, coverage=-torch.ones(m.S))
    with pytest.raises(ValueError, match="must return a tensor of that shape"):
        epic_distance(mdp, r, lambda s, a, t: torch.zeros(3))
    with pytest.raises(ValueError, match="not finite"):
        epic_distance(mdp, r, torch.full((m.S,), float("nan")))
