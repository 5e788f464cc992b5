"""TabularMDP: construction, canonical sparse form, conversions and input validation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from oracles import random_dense_mdp

from torch_irl import TabularMDP, soft_value_iteration, state_visitation, value_iteration

#: Every test runs under both backends of torch_irl.ops (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("backend")

F64 = torch.float64


def _tiny(**overrides):
    args = dict(
        next_state=torch.tensor([[[0, 1]], [[1, 1]]]),
        prob=torch.tensor([[[0.5, 0.5]], [[0.25, 0.75]]], dtype=F64),
        initial=torch.tensor([1.0, 0.0], dtype=F64),
    )
    kwargs = dict(discount=0.9)
    for key, value in overrides.items():
        (args if key in args else kwargs)[key] = value
    return TabularMDP(args["next_state"], args["prob"], args["initial"], **kwargs)


@pytest.mark.parametrize("seed", range(4))
def test_from_dense_to_dense_round_trip(seed):
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, 9, 3, branching=4, n_terminal=1, disallow=0.2)
    P = torch.tensor(m.P)
    mdp = TabularMDP.from_dense(
        P, torch.tensor(m.p0), discount=0.9, terminal=torch.tensor(m.terminal)
    )
    assert mdp.n_states == 9 and mdp.n_actions == 3 and mdp.n_successors == 4
    assert torch.equal(mdp.to_dense(), P)
    again = TabularMDP.from_dense(mdp.to_dense(), mdp.initial, discount=0.9)
    assert torch.equal(again.next_state, mdp.next_state) and torch.equal(again.prob, mdp.prob)


def test_duplicate_successors_are_merged_and_padding_moved_last():
    mdp = TabularMDP(
        torch.tensor([[[1, 0, 1, 0]], [[1, 1, 1, 0]]]),
        torch.tensor([[[0.25, 0.5, 0.25, 0.0]], [[0.5, 0.25, 0.25, 0.0]]], dtype=F64),
        torch.tensor([1.0, 0.0], dtype=F64),
        discount=0.5,
    )
    assert mdp.n_successors == 2
    assert mdp.next_state.tolist() == [[[0, 1]], [[1, 0]]]
    assert mdp.prob.tolist() == [[[0.5, 0.5]], [[1.0, 0.0]]]
    assert torch.equal(mdp.to_dense(), torch.tensor([[[0.5, 0.5]], [[0.0, 1.0]]], dtype=F64))


def test_sparse_and_dense_constructions_plan_identically():
    rng = np.random.default_rng(3)
    m = random_dense_mdp(rng, 12, 4, branching=3)
    dense = TabularMDP.from_dense(torch.tensor(m.P), torch.tensor(m.p0), discount=0.9)
    # The same MDP with every successor listed twice, split in halves, plus padding.
    ns = dense.next_state.repeat(1, 1, 2)
    pr = torch.cat([dense.prob / 2, dense.prob / 2], -1)
    ns = torch.cat([ns, torch.zeros_like(ns[..., :1])], -1)
    pr = torch.cat([pr, torch.zeros_like(pr[..., :1])], -1)
    sparse = TabularMDP(ns, pr, torch.tensor(m.p0), discount=0.9)
    r = torch.tensor(m.r)
    torch.testing.assert_close(value_iteration(sparse, r).values, value_iteration(dense, r).values)


def test_to_changes_dtype_and_keeps_masks():
    mdp = _tiny(terminal=torch.tensor([False, True]))
    m32 = mdp.to(dtype=torch.float32)
    assert m32.dtype == torch.float32 and m32.initial.dtype == torch.float32
    assert m32.next_state.dtype == torch.int64 and m32.terminal.tolist() == [False, True]
    assert m32.to(device="cpu").device.type == "cpu"
    with pytest.raises(TypeError, match="float32 or float64"):
        mdp.to(dtype=torch.int32)


def test_replace_keeps_what_is_not_given():
    mdp = _tiny()
    finite = mdp.replace(horizon=4)
    assert finite.horizon == 4 and finite.discount == 0.9
    assert finite.replace(discount=0.5).horizon == 4
    assert finite.replace(horizon=None).horizon is None
    moved = mdp.replace(initial=torch.tensor([0.0, 1.0], dtype=F64))
    assert moved.initial.tolist() == [0.0, 1.0]
    # The copy shares the table (the same tensors), and checks what it changes.
    for name in ("next_state", "prob", "terminal", "allowed"):
        assert getattr(moved, name) is getattr(mdp, name)
    assert mdp.initial.tolist() == [1.0, 0.0]
    with pytest.raises(ValueError, match=r"initial sums to 2, not 1"):
        mdp.replace(initial=torch.tensor([1.0, 1.0], dtype=F64))
    with pytest.raises(ValueError, match=r"initial must have shape \(2,\)"):
        mdp.replace(initial=torch.ones(3, dtype=F64) / 3)
    with pytest.raises(TypeError, match="initial must be a float tensor"):
        mdp.replace(initial=torch.tensor([0, 1]))
    with pytest.raises(ValueError, match=r"discount must lie in \[0, 1\], got 1.5"):
        mdp.replace(discount=1.5)
    with pytest.raises(ValueError, match="discount = 1 without a horizon needs terminal"):
        mdp.replace(discount=1.0)
    with pytest.raises(ValueError, match="horizon must be >= 1"):
        mdp.replace(horizon=0)


def test_rows_are_renormalised_within_tolerance():
    mdp = _tiny(prob=torch.tensor([[[0.5, 0.5 + 1e-7]], [[0.25, 0.75]]], dtype=F64))
    assert float(mdp.prob.sum(-1).max()) == pytest.approx(1.0, abs=1e-15)


def test_disallowed_rows_may_be_empty():
    mdp = TabularMDP(
        torch.tensor([[[0], [1]], [[1], [0]]]),
        torch.tensor([[[1.0], [0.0]], [[1.0], [1.0]]], dtype=F64),
        torch.tensor([0.5, 0.5], dtype=F64),
        discount=0.9,
        allowed=torch.tensor([[True, False], [True, True]]),
    )
    res = soft_value_iteration(mdp, torch.zeros(2, 2, dtype=F64))
    assert float(res.policy[0, 1]) == 0.0
    assert float(res.q_values[0, 1]) == float("-inf")


@pytest.mark.parametrize(
    "overrides, error, match",
    [
        (dict(next_state=[[[0]]]), TypeError, "next_state must be a torch.Tensor"),
        (dict(next_state=torch.zeros(2, 1, dtype=torch.int64)), ValueError, r"\(S, A, K\)"),
        (dict(next_state=torch.zeros(2, 1, 2)), TypeError, "integer tensor"),
        (dict(prob=torch.ones(2, 1, 3, dtype=F64)), ValueError, r"prob must have shape"),
        (dict(prob=torch.ones(2, 1, 2, dtype=torch.int64)), TypeError, "float32 or float64"),
        (
            dict(next_state=torch.tensor([[[0, 2]], [[1, 1]]])),
            ValueError,
            r"next_state\[0, 0, 1\] = 2 is out of range \[0, 2\)",
        ),
        (
            dict(next_state=torch.tensor([[[0, -1]], [[1, 1]]])),
            ValueError,
            r"next_state\[0, 0, 1\] = -1",
        ),
        (
            dict(prob=torch.tensor([[[1.5, -0.5]], [[0.25, 0.75]]], dtype=F64)),
            ValueError,
            r"prob\[0, 0, 1\] is negative",
        ),
        (
            dict(prob=torch.tensor([[[0.5, 0.4]], [[0.25, 0.75]]], dtype=F64)),
            ValueError,
            r"state 0, action 0 sum to 0\.9, not 1 \(tolerance 1e-05\)",
        ),
        (
            dict(prob=torch.tensor([[[0.5, float("nan")]], [[0.25, 0.75]]], dtype=F64)),
            ValueError,
            r"prob\[0, 0, 1\] is not finite",
        ),
        (
            dict(prob=torch.tensor([[[0.5, float("inf")]], [[0.25, 0.75]]], dtype=F64)),
            ValueError,
            "not finite",
        ),
        (dict(initial=torch.tensor([0.5, 0.4], dtype=F64)), ValueError, "initial sums to 0.9"),
        (dict(initial=torch.tensor([1.5, -0.5], dtype=F64)), ValueError, r"initial\[1\]"),
        (dict(initial=torch.ones(3, dtype=F64) / 3), ValueError, r"initial must have shape"),
        (dict(discount=1.5), ValueError, r"discount must lie in \[0, 1\], got 1.5"),
        (dict(discount=-0.1), ValueError, "discount must lie"),
        (dict(discount=float("nan")), ValueError, "discount must lie"),
        (dict(discount="0.9"), TypeError, "discount must be a float"),
        (dict(discount=1.0), ValueError, "discount = 1 without a horizon needs terminal"),
        (dict(horizon=0), ValueError, "horizon must be >= 1"),
        (dict(horizon=2.5), TypeError, "horizon must be an int"),
        (dict(terminal=torch.tensor([0, 1])), TypeError, "terminal must be a bool tensor"),
        (dict(terminal=torch.tensor([True])), ValueError, r"terminal must have shape \(2,\)"),
        (dict(allowed=torch.ones(2, 2, dtype=torch.bool)), ValueError, "allowed must have"),
        (
            dict(allowed=torch.tensor([[True], [False]])),
            ValueError,
            "state 1 is not terminal and has no allowed action",
        ),
    ],
)
def test_bad_input_is_a_clear_error(overrides, error, match):
    with pytest.raises(error, match=match):
        _tiny(**overrides)


def test_discount_one_is_fine_with_a_horizon_or_terminals():
    assert _tiny(discount=1.0, horizon=3).horizon == 3
    assert _tiny(discount=1.0, terminal=torch.tensor([False, True])).discount == 1.0


def test_from_dense_shape_error():
    with pytest.raises(ValueError, match=r"\(S, A, S\)"):
        TabularMDP.from_dense(
            torch.ones(2, 1, 3, dtype=F64), torch.ones(2, dtype=F64) / 2, discount=0.9
        )


@pytest.mark.parametrize(
    "reward, error, match",
    [
        (torch.zeros(3, dtype=F64), ValueError, r"reward must have shape \(S,\) = \(2,\)"),
        (torch.zeros(2, 2, dtype=F64), ValueError, r"\(S, A\) = \(2, 1\), got \(2, 2\)"),
        (torch.zeros(2, dtype=torch.float32), TypeError, "dtype torch.float32 but the MDP"),
        (torch.tensor([0.0, float("nan")], dtype=F64), ValueError, r"reward\[1, 0\] is not"),
        (torch.tensor([float("inf"), 0.0], dtype=F64), ValueError, "not finite"),
        (np.zeros(2), TypeError, "reward must be a torch.Tensor"),
    ],
)
def test_bad_reward_is_a_clear_error(reward, error, match):
    with pytest.raises(error, match=match):
        value_iteration(_tiny(), reward)
    with pytest.raises(error, match=match):
        soft_value_iteration(_tiny(), reward)


@pytest.mark.parametrize(
    "policy, match",
    [
        (torch.ones(2, 2, dtype=F64), r"policy must have shape \(S, A\)"),
        (torch.tensor([[0.5], [1.0]], dtype=F64), r"policy row \(0,\) sums to 0.5"),
        (torch.tensor([[-1.0], [1.0]], dtype=F64), "negative or non-finite"),
        (torch.ones(3, 2, 1, dtype=F64), "time-indexed policy needs a finite horizon"),
    ],
)
def test_bad_policy_is_a_clear_error(policy, match):
    with pytest.raises(ValueError, match=match):
        state_visitation(_tiny(), policy)


def test_policy_on_disallowed_action_is_an_error():
    mdp = TabularMDP(
        torch.zeros(1, 2, 1, dtype=torch.int64),
        torch.ones(1, 2, 1, dtype=F64),
        torch.ones(1, dtype=F64),
        discount=0.5,
        allowed=torch.tensor([[True, False]]),
    )
    with pytest.raises(ValueError, match="disallowed action"):
        state_visitation(mdp, torch.tensor([[0.5, 0.5]], dtype=F64))


def test_an_empty_mdp_is_named():
    with pytest.raises(ValueError, match="non-empty"):
        TabularMDP.from_dense(torch.zeros(0, 2, 0), torch.zeros(0), discount=0.9)
