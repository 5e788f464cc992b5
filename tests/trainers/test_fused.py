"""MaxEnt's compiled step (``torch_irl.trainers.fused``) against its definition, the
reference step through the planner, autograd and ``torch.optim.Adam``: the same rewards,
metrics, optimiser state and planner state over hundreds of steps, with a bias, penalties,
clipping and Adam's options; exact resumption; and the settings where the reference runs."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest
import torch
from conftest import to_tabular
from oracles import discounted_occupancy, finite_visitation_loops, random_dense_mdp

from torch_irl import LinearReward, MaxEntConfig, MaxEntIRL, MLPReward, ops
from torch_irl.envs import gridworld
from torch_irl.ops.compiled import LinearMaxEntCall, dense
from torch_irl.ops.compiled.layout import axis
from torch_irl.planning import soft_value_iteration, state_visitation
from torch_irl.trainers import fused, maxent
from torch_irl.trainers.maxent import ExpertVisitation, TrainingDiverged

pytestmark = pytest.mark.skipif(
    not ops.compiled.available(), reason="the compiled step needs Numba"
)


def random_problem(seed: int, *, S: int = 30, F: int = 6, n_terminal: int = 2):
    """A random MDP with terminal states and disallowed actions, (S, F) features and the
    exact visitation of a soft-optimal policy under a reward outside the features' span."""
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, S, 3, gamma=0.95, branching=4, n_terminal=n_terminal, disallow=0.2)
    mdp = to_tabular(m)
    features = torch.tensor(rng.normal(size=(S, F)))
    truth = torch.tensor(rng.normal(size=S))
    policy = soft_value_iteration(mdp, truth).policy
    return mdp, features, ExpertVisitation(state_visitation(mdp, policy), mdp.initial)


def gridworld_problem(discount: float = 0.9, horizon: int | None = None):
    world = gridworld(
        5,
        slip=0.1,
        cell_rewards=torch.randn(
            5, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0)
        ),
        discount=discount,
        horizon=horizon,
    )
    mdp = world.mdp
    policy = soft_value_iteration(mdp, world.true_reward).policy
    return mdp, world.features, ExpertVisitation(state_visitation(mdp, policy), mdp.initial)


def finite_problem(seed: int, *, S: int = 30, F: int = 6, horizon: int = 15):
    """``random_problem`` on a finite horizon (γ = 0.95, terminal states, disallowed
    actions): the visitation of a time-indexed soft-optimal policy."""
    mdp, features, _ = random_problem(seed, S=S, F=F)
    mdp = mdp.replace(horizon=horizon)
    truth = torch.tensor(np.random.default_rng(seed + 100).normal(size=S))
    policy = soft_value_iteration(mdp, truth).policy
    return mdp, features, ExpertVisitation(state_visitation(mdp, policy), mdp.initial)


PROBLEMS = {
    "gridworld": gridworld_problem,
    "random": lambda: random_problem(1),
    "finite gridworld": lambda: gridworld_problem(discount=1.0, horizon=20),
    "finite random": lambda: finite_problem(1),
}


class Counter:
    """Wraps the compiled call (``ops.linear_maxent_call``'s, as ``fused`` calls it) and
    counts the steps it took."""

    def __init__(self, monkeypatch):
        self.taken = 0
        real = LinearMaxEntCall.__call__

        def counted(*args, **kwargs):
            out = real(*args, **kwargs)
            self.taken += out is not None
            return out

        monkeypatch.setattr(LinearMaxEntCall, "__call__", counted)


def trainer(problem, *, bias=False, optimizer=None, **config):
    mdp, features, expert = problem
    model = LinearReward(features.shape[-1], bias=bias)
    cfg = MaxEntConfig(**{"max_steps": 300, "tol": 0.0, "lr": 0.05, **config})
    t = MaxEntIRL(mdp, features, model, expert, config=cfg)
    if optimizer is not None:
        t.optimizer = optimizer(model.parameters())
    return t


def reference_only(monkeypatch):
    monkeypatch.setattr(maxent, "linear_step", lambda *args: None)


def assert_same_runs(a: MaxEntIRL, b: MaxEntIRL, rtol: float = 1e-10) -> None:
    """Two trainers that ran the same steps: the same parameters, metrics, optimiser state
    and warm starts, to rounding."""
    for p, q in zip(a.model.parameters(), b.model.parameters(), strict=True):
        assert torch.allclose(p, q, rtol=rtol, atol=1e-12)
        assert (p.grad is None) == (q.grad is None)
        if p.grad is not None:
            assert torch.allclose(p.grad, q.grad, rtol=1e-8, atol=1e-12)
    assert len(a.history) == len(b.history)
    for x, y in zip(a.history, b.history, strict=True):
        assert list(x) == list(y)  # the same metrics, in the same order
        for key in x:
            if key != "time/step_seconds":
                assert x[key] == pytest.approx(y[key], rel=1e-8, abs=1e-12), key
    sa, sb = a.optimizer.state_dict(), b.optimizer.state_dict()
    assert sa["param_groups"] == sb["param_groups"]
    for i, state in sa["state"].items():
        assert float(state["step"]) == float(sb["state"][i]["step"])
        assert state["step"].dtype == sb["state"][i]["step"].dtype
        for key in ("exp_avg", "exp_avg_sq"):
            assert torch.allclose(state[key], sb["state"][i][key], rtol=1e-8, atol=1e-14)
    wa, wb = a.planner.get_extra_state(), b.planner.get_extra_state()
    for key in ("values", "adjoint"):
        assert len(wa[key]) == len(wb[key])
        for x, y in zip(wa[key], wb[key], strict=True):
            assert torch.allclose(x, y, rtol=1e-10, atol=1e-12)
    assert wa["orders"] == wb["orders"]


CASES = [
    pytest.param({}, id="gridworld"),
    pytest.param({"bias": True}, id="bias"),
    pytest.param({"bias": True, "l1": 0.01, "l2": 0.02, "grad_clip": 0.05}, id="penalties"),
]


@pytest.mark.parametrize("options", CASES)
@pytest.mark.parametrize("world", list(PROBLEMS))
def test_the_compiled_step_is_the_reference_step(world, options, monkeypatch):
    problem = PROBLEMS[world]()
    options = dict(options)
    bias = options.pop("bias", False)
    counter = Counter(monkeypatch)
    fast = trainer(problem, bias=bias, **options)
    fast.fit()
    assert counter.taken == 299  # every step but the first (which creates Adam's state)
    with monkeypatch.context() as m:
        reference_only(m)
        slow = trainer(problem, bias=bias, **options)
        slow.fit()
    assert counter.taken == 299
    assert_same_runs(fast, slow)
    first, last = (fast.history[k]["train/loss"] for k in (0, -1))
    assert last < first - 0.01  # (it learns: the dual's loss falls)


def numpy_soft_values(m, r: np.ndarray, sweeps: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """(V, π) of soft value iteration for the (S,) state reward r, vectorised NumPy sweeps."""
    live = ~m.terminal
    P = np.where(live[None, None, :], m.P, 0.0)
    v = np.zeros(m.S)
    for _ in range(sweeps):
        q = np.where(m.allowed, r[:, None] + m.gamma * P @ v, -np.inf)
        top = q.max(1)
        v = np.where(live, top + np.log(np.exp(q - top[:, None]).sum(1)), 0.0)
    q = np.where(m.allowed, r[:, None] + m.gamma * P @ v, -np.inf)
    return v, np.exp(q - v[:, None])


def test_adams_options_and_the_step_against_numpy(monkeypatch):
    rng = np.random.default_rng(2)
    m = random_dense_mdp(rng, 30, 3, gamma=0.95, branching=4, n_terminal=3, disallow=0.2)
    mdp = to_tabular(m)
    features = torch.tensor(rng.normal(size=(30, 6)))
    expert = ExpertVisitation(
        state_visitation(mdp, soft_value_iteration(mdp, torch.tensor(rng.normal(size=30))).policy),
        mdp.initial,
    )
    problem = mdp, features, expert

    def adam(params):
        return torch.optim.Adam(params, lr=0.03, betas=(0.8, 0.99), eps=1e-6, weight_decay=0.01)

    fast, (w, b) = same_runs_with_a_bias(problem, monkeypatch, 150, optimizer=adam)
    # The last step against NumPy: the soft values of the reward before it, the
    # visitation D = (I − γP_πᵀ)⁻¹p₀ (a dense solve), and the gradient Φᵀ(D − μ̃)/scale
    # + 2λ₂θ (Adam's weight decay is not part of the gradient).
    reward = (features @ w + b).numpy()
    v, pi = numpy_soft_values(m, reward)
    d = discounted_occupancy(m, pi, mdp.initial.numpy())
    assert np.allclose(fast.planner.warm_values.numpy(), v, rtol=0, atol=1e-9)
    assert np.allclose(fast.planner.warm_adjoint.numpy(), d, rtol=0, atol=1e-9)
    assert_last_step(fast, expert, (w, b), reward, (v, d), atol=1e-9, objective_atol=1e-8)


def same_runs_with_a_bias(problem, monkeypatch, steps: int, optimizer=None):
    """A run of ``steps`` steps with a bias and l2 = 0.01, compiled but for the first step,
    checked against the reference's run; the compiled trainer and its parameters before
    the last step."""
    counter = Counter(monkeypatch)
    fast = trainer(problem, bias=True, optimizer=optimizer, max_steps=steps, l2=0.01)
    fast.fit(steps=steps - 1)
    w, b = fast.model.weight.detach().clone(), fast.model.bias.detach().clone()
    fast.fit()
    assert counter.taken == steps - 1
    with monkeypatch.context() as patched:
        reference_only(patched)
        slow = trainer(problem, bias=True, optimizer=optimizer, max_steps=steps, l2=0.01)
        slow.fit()
    assert_same_runs(fast, slow)
    return fast, (w, b)


def assert_last_step(t, expert, params, reward, solution, *, atol, objective_atol):
    """The last step of a run with ``l2 = 0.01`` against NumPy: from the parameters (w, b)
    before it, the reward they give and its (V, D), the gaps, the gradient
    Φᵀ(D − μ̃)/scale + 2λ₂θ (Adam's weight decay is not part of it), the dual and the
    loss."""
    (w, b), (v, d) = params, solution
    mu = expert.visitation.numpy()
    last = t.history[-1]
    assert last["irl/visitation_gap_l1"] == pytest.approx(np.abs(mu - d).sum(), abs=atol)
    assert last["irl/visitation_gap_linf"] == pytest.approx(np.abs(mu - d).max(), abs=atol)
    scale = mu.sum()  # (the expected decisions per trajectory)
    grad_w = t.features.numpy().T @ (d - mu) / scale + 0.02 * w.numpy()
    grad_b = (d - mu).sum() / scale + 0.02 * float(b)
    assert np.allclose(t.model.weight.grad.numpy(), grad_w, rtol=0, atol=atol)
    assert float(t.model.bias.grad) == pytest.approx(grad_b, abs=atol)
    objective = reward @ mu - t.mdp.initial.numpy() @ v
    assert last["irl/objective"] == pytest.approx(objective, abs=objective_atol)
    loss = -objective / scale + 0.01 * (float((w**2).sum()) + float(b) ** 2)
    assert last["train/loss"] == pytest.approx(loss, abs=atol)


def one_nonzero_a_row(kind: str, rng: np.random.Generator, live: np.ndarray) -> torch.Tensor:
    """Features whose rows have at most one nonzero entry, which the compiled step finds
    while it forms Φw and then uses alone for Φᵀg; the last kind has a dense row, at the
    last non-terminal state (where μ̃ − D is not 0), which sends Φᵀg back to the dense
    loop."""
    S = len(live)
    values = rng.uniform(0.5, 2.0, size=S) * rng.choice([-1.0, 1.0], size=S)
    if kind == "one-hot, permuted and scaled":
        phi = np.zeros((S, S))
        phi[np.arange(S), rng.permutation(S)] = values
    else:  # indicators of 8 groups, every fifth row zero
        phi = np.zeros((S, 8))
        phi[np.arange(S), rng.integers(0, 8, size=S)] = values
        phi[::5] = 0.0
        if kind == "indicators and a dense row":
            phi[np.flatnonzero(live)[-1]] = rng.normal(size=8)
    return torch.tensor(phi)


@pytest.mark.parametrize("horizon", [None, 12])
@pytest.mark.parametrize(
    "kind",
    [
        "one-hot, permuted and scaled",
        "indicators with zero rows",
        "indicators and a dense row",
    ],
)
def test_features_with_one_nonzero_a_row_against_numpy(kind, horizon, monkeypatch):
    """The compiled step's Φᵀg from each row's one nonzero (found while it forms Φw) against
    the reference run (autograd through the planner) and the last step's gradient
    Φᵀ(D − μ̃)/scale + 2λ₂θ in NumPy."""
    rng = np.random.default_rng(11)
    m = random_dense_mdp(rng, 30, 3, gamma=0.95, branching=4, n_terminal=2, disallow=0.2)
    mdp = to_tabular(m, horizon=horizon)
    features = one_nonzero_a_row(kind, rng, ~m.terminal)
    truth = torch.tensor(rng.normal(size=30))
    expert = ExpertVisitation(
        state_visitation(mdp, soft_value_iteration(mdp, truth).policy), mdp.initial
    )
    problem = mdp, features, expert
    fast, (w, b) = same_runs_with_a_bias(problem, monkeypatch, 60)
    reward = (features @ w + b).numpy()
    if horizon is None:
        v, pi = numpy_soft_values(m, reward)
        d = discounted_occupancy(m, pi, mdp.initial.numpy())
    else:
        v, pi_t = numpy_backward_induction(m, reward, horizon)
        d = finite_visitation_loops(m, pi_t, horizon)
    assert_last_step(fast, expert, (w, b), reward, (v, d), atol=1e-9, objective_atol=1e-8)


def numpy_backward_induction(m, r: np.ndarray, H: int) -> tuple[np.ndarray, np.ndarray]:
    """(V_0, π_t) of H soft backups from V_H = 0 for the (S,) state reward r, vectorised
    NumPy: V = 0 and π uniform over the allowed actions on terminal states."""
    live = ~m.terminal
    v = np.zeros(m.S)
    pi = np.zeros((H, m.S, m.A))
    uniform = m.allowed / m.allowed.sum(1, keepdims=True)
    for t in range(H - 1, -1, -1):
        q = np.where(m.allowed, r[:, None] + m.gamma * m.P @ v, -np.inf)
        top = q.max(1)
        lse = top + np.log(np.exp(q - top[:, None]).sum(1))
        pi[t] = np.where(live[:, None], np.exp(q - lse[:, None]), uniform)
        v = np.where(live, lse, 0.0)
    return v, pi


def shared_successors(m):
    """``m`` with each state's successors drawn once for all its actions (each action its
    own probabilities over them), as a grid world's are: the compiled step's other loops."""
    rng = np.random.default_rng(9)
    P = np.zeros_like(m.P)
    for s in range(m.S):
        succ = rng.choice(m.S, size=4, replace=False)
        w = rng.random((m.A, 4)) + 0.05
        P[s][:, succ] = w / w.sum(1, keepdims=True)
    return dataclasses.replace(m, P=P)


@pytest.mark.parametrize(
    "successors, H",
    [
        ("per action", 12),
        ("per action", 300),
        ("shared by the actions", 12),
        ("shared by the actions", 300),
    ],
)
def test_the_finite_horizon_step_against_numpy(successors, H, monkeypatch):
    """The last compiled step of a finite-horizon run against its definition in NumPy: H
    soft backups of the reward before it, the forward pass's visitation (loops), the
    gradient Φᵀ(D − μ̃)/scale + 2λ₂θ and the dual; on a table whose actions have their own
    successors and on one whose actions share each state's, each with loops over K and A
    read at run time and (H = 300: 72,000 entries in all) compiled for them."""
    rng = np.random.default_rng(8)
    m = random_dense_mdp(rng, 20, 3, gamma=0.9, branching=4, n_terminal=2, disallow=0.2)
    if successors == "shared by the actions":
        m = shared_successors(m)
    mdp = to_tabular(m, horizon=H)
    assert dense._shared(mdp.next_state.numpy()) is (successors == "shared by the actions")
    assert isinstance(axis(mdp, mdp.n_actions), tuple) is (H == 300)
    features = torch.tensor(rng.normal(size=(20, 5)))
    truth = torch.tensor(rng.normal(size=20))
    expert = ExpertVisitation(
        state_visitation(mdp, soft_value_iteration(mdp, truth).policy), mdp.initial
    )
    counter = Counter(monkeypatch)
    fast = trainer((mdp, features, expert), bias=True, max_steps=40, l2=0.01)
    fast.fit(steps=39)
    w, b = fast.model.weight.detach().clone(), fast.model.bias.detach().clone()
    fast.fit()
    assert counter.taken == 39
    reward = (features @ w + b).numpy()
    v, pi = numpy_backward_induction(m, reward, H)
    d = finite_visitation_loops(m, pi, H)
    last = fast.history[-1]
    assert last["planner/n_iters"] == H and "planner/adjoint_iters" not in last
    assert_last_step(fast, expert, (w, b), reward, (v, d), atol=1e-10, objective_atol=1e-10)
    assert fast.planner.last_adjoint_iters is None  # (as a call of the planner leaves it)


@pytest.mark.parametrize("world", ["random", "finite random"])
def test_a_resumed_run_continues_bit_for_bit(world, monkeypatch):
    problem = random_problem(3) if world == "random" else finite_problem(3)
    whole = trainer(problem, max_steps=120)
    whole.fit()
    first = trainer(problem, max_steps=120)
    first.fit(steps=50)
    state = first.state_dict()
    counter = Counter(monkeypatch)
    resumed = trainer(problem, max_steps=120)
    resumed.load_state_dict(state)
    resumed.fit()
    assert counter.taken == 70  # the resumed run's steps are compiled from the first on
    assert torch.equal(resumed.model.weight, whole.model.weight)
    for x, y in zip(resumed.history, whole.history, strict=True):
        assert {k: v for k, v in x.items() if k != "time/step_seconds"} == {
            k: v for k, v in y.items() if k != "time/step_seconds"
        }


def test_a_switch_between_the_steps_is_seamless(monkeypatch):
    """Reference steps after compiled ones (and back) continue the same run."""
    problem = random_problem(4)
    mixed = trainer(problem, max_steps=90)
    mixed.fit(steps=30)
    with monkeypatch.context() as m:
        reference_only(m)
        mixed.fit(steps=30)
    mixed.fit()
    with monkeypatch.context() as m:
        reference_only(m)
        slow = trainer(problem, max_steps=90)
        slow.fit()
    assert_same_runs(mixed, slow)


def _new_storage(t: MaxEntIRL, what: str) -> None:
    """Give one of the tensors the compiled call reads a new place, with the same values."""
    if what == "parameter":
        t.model.weight.data = t.model.weight.data.clone()
    elif what == "optimizer state":
        t.optimizer.load_state_dict(copy.deepcopy(t.optimizer.state_dict()))  # (new moments)
    elif what == "planner state":
        t.planner.load_state_dict(t.planner.state_dict())  # (a new record of solutions)
    elif what == "strided features":
        wide = torch.zeros(t.features.shape[0], 2 * t.features.shape[1], dtype=torch.float64)
        wide[:, ::2] = t.features
        t.features = wide[:, ::2]  # (the same values, every second column of a wider table)
    elif what == "features in place":
        t.features[:, 0] += 1.0  # (a new table in the same tensor)
    elif what == "MDP's table":  # (as torch.multiprocessing moves what it sends)
        for x in (t.mdp.next_state, t.mdp.prob, t.mdp.terminal, t.mdp.allowed, t.mdp.initial):
            x.share_memory_()


@pytest.mark.parametrize(
    "what",
    [
        "parameter",
        "optimizer state",
        "planner state",
        "strided features",
        "features in place",
        "MDP's table",
    ],
)
def test_tensors_moved_or_changed_between_steps_are_read_where_they_now_are(what, monkeypatch):
    """The compiled call keeps its views of the trainer's tensors from step to step; one
    given a new place is found there (or its new values read), as the reference finds it."""
    problem = random_problem(5)
    counter = Counter(monkeypatch)
    fast = trainer(problem, bias=True, max_steps=80)
    fast.features = fast.features.clone()  # (its own, to change in place)
    fast.fit(steps=40)
    before = fused._CALLS[fast]
    _new_storage(fast, what)
    fast.fit()
    assert counter.taken == 79  # every step but the first
    assert (fused._CALLS[fast] is before) == (what == "features in place")
    with monkeypatch.context() as m:
        reference_only(m)
        slow = trainer(problem, bias=True, max_steps=80)
        slow.features = slow.features.clone()
        slow.fit(steps=40)
        _new_storage(slow, what)
        slow.fit()
    assert_same_runs(fast, slow)


def test_a_trainer_that_cannot_be_weakly_referenced_still_takes_compiled_steps(monkeypatch):
    """``Trainer`` is a protocol: an object without weak references (here one with
    ``__slots__``) gets a call built at every step instead of one kept."""
    problem = random_problem(7)
    counter = Counter(monkeypatch)
    t = trainer(problem, max_steps=30)
    t.fit(steps=1)  # (Adam's state)

    class Slotted:
        __slots__ = ("config", "expert", "features", "mdp", "model", "optimizer", "planner")

    view = Slotted()
    for name in Slotted.__slots__:
        setattr(view, name, getattr(t, name))
    for _ in range(3):
        assert fused.linear_step(view, t._scale) is not None
    assert counter.taken == 3


def test_a_backend_switched_between_steps_is_followed(monkeypatch):
    problem = random_problem(6)
    counter = Counter(monkeypatch)
    t = trainer(problem, max_steps=60)
    t.fit(steps=20)
    assert counter.taken == 19
    with ops.backend("reference"):
        t.fit(steps=20)
    assert counter.taken == 19  # (the reference took these)
    t.fit()
    assert counter.taken == 39
    with monkeypatch.context() as m:
        reference_only(m)
        slow = trainer(problem, max_steps=60)
        slow.fit()
    assert_same_runs(t, slow)


@pytest.mark.parametrize(
    "change",
    [
        pytest.param({"optimizer": "sgd"}, id="sgd"),
        pytest.param({"optimizer": "lbfgs", "max_steps": 3}, id="lbfgs"),
        pytest.param({"warm_start": False}, id="no warm start"),
        pytest.param({"solver": "sweeps"}, id="sweeps"),
        pytest.param({"planner": "value_iteration"}, id="classic"),
        pytest.param({"model": "mlp"}, id="mlp"),
        pytest.param({"features": "state-action"}, id="state-action features"),
        pytest.param({"backend": "reference"}, id="reference backend"),
        pytest.param({"dtype": torch.float32}, id="float32"),
        pytest.param({"states": 97}, id="97 states"),
        pytest.param({"amsgrad": True}, id="amsgrad"),
        pytest.param({"horizon": 10, "gradient": "unrolled"}, id="finite, unrolled"),
        pytest.param({"horizon": 10, "dtype": torch.float32}, id="finite, float32"),
        pytest.param({"horizon": 10, "planner": "value_iteration"}, id="finite, classic"),
    ],
)
def test_the_reference_runs_outside_the_compiled_steps_setting(change, monkeypatch):
    change = dict(change)
    S = change.pop("states", 30)
    horizon = change.pop("horizon", None)
    mdp, features, expert = random_problem(5, S=S) if horizon is None else finite_problem(5)
    dtype = change.pop("dtype", torch.float64)
    model = LinearReward(features.shape[-1], dtype=dtype)
    if change.pop("model", None) == "mlp":
        model = MLPReward(features.shape[-1], (8,), generator=torch.Generator().manual_seed(0))
    if change.pop("features", None) == "state-action":
        features = features[:, None, :].expand(S, mdp.n_actions, -1).contiguous()
        policy = torch.full((S, mdp.n_actions), 1.0 / mdp.n_actions, dtype=torch.float64)
        policy = torch.where(mdp.allowed, policy, torch.zeros_like(policy))
        policy = policy / policy.sum(-1, keepdim=True)
        expert = ExpertVisitation(state_visitation(mdp, policy, state_action=True), mdp.initial)
    if dtype != torch.float64:
        mdp = mdp.to(dtype=dtype)
        features = features.to(dtype)
        expert = ExpertVisitation(expert.visitation.to(dtype), expert.start.to(dtype))
    backend = change.pop("backend", "compiled")
    amsgrad = change.pop("amsgrad", False)
    cfg = MaxEntConfig(**{"max_steps": 20, "tol": 0.0, **change})
    t = MaxEntIRL(mdp, features, model, expert, config=cfg)
    if amsgrad:
        t.optimizer = torch.optim.Adam(model.parameters(), lr=0.05, amsgrad=True)
    counter = Counter(monkeypatch)
    with ops.backend(backend):
        t.fit()
    assert counter.taken == 0
    assert t.step == cfg.max_steps


def freeze_bias(t):
    t.model.bias.requires_grad_(False)


def hook_gradient(t):
    t.model.weight.register_hook(lambda g: 0.5 * g)


def hook_accumulation(t):
    def halve(p):
        p.grad.mul_(0.5)

    t.model.weight.register_post_accumulate_grad_hook(halve)


def hook_forward(t):
    t.model.register_forward_hook(lambda module, args, out: 2 * out)


def hook_optimizer(t):
    t.optimizer.register_step_post_hook(lambda opt, args, kwargs: None)


def schedule(t):
    torch.optim.lr_scheduler.StepLR(t.optimizer, step_size=2, gamma=0.5)


def both_ways(monkeypatch, problem, change, **options) -> tuple[list[MaxEntIRL], list[int]]:
    """The same run with the compiled step and with the reference only: 3 steps,
    ``change(trainer)``, the rest; the trainers and the compiled steps after the change."""
    runs, compiled_after = [], []
    for compiled in (True, False):
        with monkeypatch.context() as m:
            if not compiled:
                reference_only(m)
            counter = Counter(m)
            t = trainer(problem, **options)
            t.fit(steps=3)
            change(t)
            taken = counter.taken
            t.fit()
            runs.append(t)
            compiled_after.append(counter.taken - taken)
    return runs, compiled_after


@pytest.mark.parametrize(
    "change",
    [freeze_bias, hook_gradient, hook_accumulation, hook_forward, hook_optimizer, schedule],
)
def test_what_the_compiled_step_would_leave_out_runs_the_reference(change, monkeypatch):
    """A frozen parameter, a hook, an LR scheduler: the reference step runs, as if the
    compiled one did not exist."""
    runs, compiled_after = both_ways(
        monkeypatch, random_problem(7), change, bias=True, max_steps=12
    )
    assert compiled_after == [0, 0]
    assert_same_runs(*runs)


def test_a_warm_start_set_by_hand_is_read_as_the_reference_reads_it(monkeypatch):
    """Values set on terminal states are read as 0, as ``initial_values`` makes them."""
    problem = random_problem(8, n_terminal=3)
    mdp = problem[0]

    def set_warm_start(t):
        warm = t.planner.warm_values
        t.planner.warm_values = torch.where(mdp.terminal, torch.full_like(warm, 5.0), warm)

    runs, compiled_after = both_ways(monkeypatch, problem, set_warm_start, max_steps=8)
    assert compiled_after == [5, 0]
    assert_same_runs(*runs)


def test_a_non_finite_reward_raises_as_the_reference_does(monkeypatch):
    problem = random_problem(6)
    counter = Counter(monkeypatch)
    t = trainer(problem, max_steps=10)
    t.fit(steps=5)
    assert counter.taken == 4
    with torch.no_grad():
        t.model.weight[0] = float("nan")
    before = t.optimizer.state_dict()["state"][0]["exp_avg"].clone()
    with pytest.raises(TrainingDiverged, match="the reward is not finite"):
        t.fit()
    assert counter.taken == 4
    assert torch.equal(t.optimizer.state_dict()["state"][0]["exp_avg"], before)


def test_the_converged_step_is_undone_as_the_reference_undoes_it(monkeypatch):
    problem = gridworld_problem()
    counter = Counter(monkeypatch)
    fast = trainer(problem, max_steps=2000, tol=1e-3, lr=0.1)
    result = fast.fit()
    assert result.converged and counter.taken > 0
    with monkeypatch.context() as m:
        reference_only(m)
        slow = trainer(problem, max_steps=2000, tol=1e-3, lr=0.1)
        slow.fit()
    assert fast.step == slow.step and slow.converged
    assert_same_runs(fast, slow, rtol=1e-9)
