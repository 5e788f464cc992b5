"""Extrapolated warm starts: the predictions against polynomials they must reproduce, the
order chosen by the last solution, and a SoftValueIteration that plans a sequence of
rewards with them to the same values in fewer sweeps, resumes exactly and reads the
warm-start state of earlier releases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torch_irl import SoftValueIteration, soft_value_iteration
from torch_irl.envs import gridworld
from torch_irl.planning.extrapolation import Extrapolation, coefficients


def polynomial(degree: int, k: int, n: int = 7) -> torch.Tensor:
    """Point k of a seeded vector-valued polynomial sequence of this degree."""
    coef = np.random.default_rng(degree).normal(size=(degree + 1, n))
    return torch.tensor(sum(c * float(k) ** i for i, c in enumerate(coef)), dtype=torch.float64)


@pytest.mark.parametrize("order", [0, 1, 2, 3, 4])
def test_an_order_p_prediction_is_exact_on_polynomials_of_degree_p(order):
    # Against numpy.polyfit through the last order + 1 points, evaluated one step ahead.
    points = [polynomial(order, k) for k in range(order + 1)]
    ks = np.arange(order + 1)
    ys = np.stack([p.numpy() for p in points])
    fitted = np.array(
        [np.polyval(np.polyfit(ks, ys[:, i], order), order + 1) for i in range(ys.shape[1])]
    )
    weights = coefficients(order)
    predicted = sum(w * p for w, p in zip(weights, reversed(points), strict=True))
    np.testing.assert_allclose(predicted.numpy(), fitted, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(predicted.numpy(), polynomial(order, order + 1).numpy(), rtol=1e-9)


def test_the_order_is_the_one_that_predicted_the_last_solution_best():
    cubic = Extrapolation(3)
    assert cubic.predict() is None
    for k in range(6):
        cubic.update(polynomial(3, k))
    assert cubic.order == 3 and len(cubic.history) == 4
    torch.testing.assert_close(cubic.predict(), polynomial(3, 6), rtol=1e-9, atol=1e-9)
    # On a sequence without trend (independent draws), extrapolating amplifies the noise:
    # the previous point predicts best.
    noise = Extrapolation(3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(8):
        noise.update(torch.randn(1000, generator=gen, dtype=torch.float64))
    assert noise.order == 0
    torch.testing.assert_close(noise.predict(), noise.history[0])
    # A prediction is a new tensor: the caller may change it.
    noise.predict().zero_()
    assert bool(noise.history[0].abs().max() > 0)
    with pytest.raises(ValueError, match="extrapolation must be an int >= 0"):
        Extrapolation(-1)


def _rewards(mdp, n):
    gen = torch.Generator().manual_seed(3)
    base = torch.randn(mdp.n_states, generator=gen, dtype=torch.float64)
    drift = torch.randn(mdp.n_states, generator=gen, dtype=torch.float64)
    return [base + 0.02 * k * drift + 0.001 * k**2 * base for k in range(n)]


def _plan(module, rewards):
    sweeps, grads, values = [], [], []
    for r in rewards:
        leaf = r.clone().requires_grad_()
        res = module(leaf)
        (module.mdp.initial @ res.values).backward()
        sweeps.append(res.n_iters + module.last_adjoint_iters)
        grads.append(leaf.grad)
        values.append(res.values.detach())
    return sweeps, grads, values


def test_a_smooth_sequence_of_rewards_takes_fewer_sweeps_to_the_same_values():
    mdp = gridworld(40, slip=0.2, discount=0.95).mdp  # 1600 states: the sweeps
    rewards = _rewards(mdp, 12)
    module = SoftValueIteration(mdp, tol=1e-10)
    cubic, cubic_grads, cubic_values = _plan(module, rewards)
    plain, plain_grads, _ = _plan(SoftValueIteration(mdp, tol=1e-10, extrapolation=0), rewards)
    assert sum(cubic[4:]) < 0.8 * sum(plain[4:])
    assert module._values.order > 0 and module._adjoints.order > 0
    for r, v in zip(rewards, cubic_values, strict=True):
        cold = soft_value_iteration(mdp, r, tol=1e-10).values
        assert float((v - cold).abs().max()) <= 1e-8 * float(cold.abs().max())
    for g, h in zip(cubic_grads, plain_grads, strict=True):
        torch.testing.assert_close(g, h, rtol=1e-7, atol=1e-9)


def test_small_mdps_keep_the_previous_solution():
    mdp = gridworld(16, slip=0.2, discount=0.95).mdp  # 256 states
    module = SoftValueIteration(mdp)
    _plan(module, _rewards(mdp, 5))
    state = module.get_extra_state()
    assert len(state["values"]) == 1 and len(state["adjoint"]) == 1
    assert state["orders"] == [0, 0]
    with pytest.raises(ValueError, match="extrapolation must be an int >= 0"):
        SoftValueIteration(mdp, extrapolation=-1)


def test_the_warm_starts_resume_exactly_and_read_the_earlier_form():
    mdp = gridworld(17, slip=0.2, discount=0.95).mdp  # 289 states: extrapolated
    rewards = _rewards(mdp, 8)
    module = SoftValueIteration(mdp, solver="sweeps")
    _plan(module, rewards[:5])
    state = module.state_dict()
    assert len(state["_extra_state"]["values"]) == 4
    fresh = SoftValueIteration(mdp, solver="sweeps")
    fresh.load_state_dict(state)
    a = _plan(module, rewards[5:])
    b = _plan(fresh, rewards[5:])
    assert a[0] == b[0]
    for x, y in zip(a[2], b[2], strict=True):
        assert torch.equal(x, y)
    # The form of earlier releases: the last values and adjoint alone.
    old = SoftValueIteration(mdp, solver="sweeps")
    old.set_extra_state({"values": module.warm_values, "adjoint": None})
    assert torch.equal(old.warm_values, module.warm_values) and old.warm_adjoint is None
    with pytest.raises(ValueError, match="'orders' must be two ints"):
        old.set_extra_state({"values": [], "adjoint": [], "orders": [1]})
    with pytest.raises(ValueError, match="must be a list of tensors"):
        old.set_extra_state({"values": 3, "adjoint": []})


def _one_more_forward(planned: int):
    """A 289-state module after ``planned`` solves with their gradients, one more forward
    pass (no backward yet), its start value and the rewards."""
    mdp = gridworld(17, slip=0.2, discount=0.95).mdp
    rewards = _rewards(mdp, planned + 2)
    module = SoftValueIteration(mdp, solver="sweeps")
    _plan(module, rewards[:planned])
    leaf = rewards[planned].clone().requires_grad_()
    return mdp, module, mdp.initial @ module(leaf).values, rewards


def test_a_graph_differentiated_twice_records_its_adjoint_once():
    _, module, start_value, rewards = _one_more_forward(2)
    start_value.backward(retain_graph=True)
    state = module.get_extra_state()  # (a checkpoint between the two backward passes)
    start_value.backward()
    again = module.get_extra_state()
    assert len(state["adjoint"]) == len(again["adjoint"]) == 3
    module(rewards[3])
    record = module.get_extra_state()["adjoint"]
    assert len(record) == 3
    assert not torch.equal(record[0], record[1])  # one entry per call, not two


def test_a_module_moved_between_forward_and_backward_keeps_one_dtype():
    mdp, module, start_value, rewards = _one_more_forward(3)
    module.to(torch.float32)
    start_value.backward()
    state = module.get_extra_state()
    assert len(state["adjoint"]) == 4
    assert all(u.dtype == torch.float32 for u in state["values"] + state["adjoint"])
    fresh = SoftValueIteration(mdp.to(dtype=torch.float32), solver="sweeps")
    fresh.set_extra_state(state)
    module(rewards[0].float())
    assert module.get_extra_state()["adjoint"][0].dtype == torch.float32
