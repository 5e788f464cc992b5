"""The ops of both backends against dense NumPy oracles, and the compiled kernels against
the torch reference."""

from __future__ import annotations

import gc
import weakref

import numpy as np
import pytest
import torch
from conftest import as_numpy, to_tabular
from oracles import random_dense_mdp

from torch_irl import SoftValueIteration, ops, soft_value_iteration
from torch_irl.envs import gridworld, random_mdp
from torch_irl.ops import compiled
from torch_irl.ops.compiled import layout as tables
from torch_irl.ops.compiled import runtime
from torch_irl.planning import state_visitation

NEEDS_NUMBA = pytest.mark.skipif(not compiled.available(), reason="Numba is not installed")
LAYOUTS = ["any K, A", "unrolled K, A", "blocked"]
#: The reference once, and the compiled backend in each of its layouts of the table.
EVERY_BACKEND = pytest.mark.parametrize(
    ("backend", "layout"),
    [("reference", None)] + [("compiled", name) for name in LAYOUTS],
    indirect=True,
)
#: The compiled backend in each layout (tests that compare it with the reference).
EVERY_LAYOUT = pytest.mark.parametrize(
    ("backend", "layout"), [("compiled", name) for name in LAYOUTS], indirect=True
)


@pytest.fixture
def layout(request, monkeypatch, backend):
    """Each of the compiled kernels' layouts of the table (``ops.compiled.layout``), on any
    table: by rows with the loops over successors and actions compiled for any K and A or
    unrolled for the table's, and by blocks (small blocks, so that a small table has many);
    None under the reference."""
    if request.param is None:
        return None
    monkeypatch.setattr(
        tables, "UNROLL_MIN_ENTRIES", 0 if request.param == "unrolled K, A" else 2**62
    )
    if request.param == "blocked":
        monkeypatch.setattr(tables, "BLOCKED_MIN_STATES", 0)
        monkeypatch.setattr(tables, "NEAR", -1)
        monkeypatch.setattr(tables, "BLOCK_ROWS", 8)
    return request.param


def _check_layout(mdp, layout):
    if layout is None:  # the reference: no table of its own
        assert not ops.use_compiled(mdp.prob)
        return
    assert ops.use_compiled(mdp.prob)
    table = tables.layout_of(mdp)
    assert table.blocked is (layout == "blocked")
    assert isinstance(table.actions, tuple) is (layout == "unrolled K, A")
    assert len(table.actions) == mdp.n_actions
    if not table.blocked:
        assert isinstance(table.forward[0], tuple) is (layout == "unrolled K, A")
    else:  # several blocks, every entry in one
        assert len(table.forward[0]) > 3 and table.forward[0][-1] == len(table.forward[2])


def _mdp(seed: int, dtype=torch.float64):
    rng = np.random.default_rng(seed)
    m = random_dense_mdp(rng, 9, 3, gamma=0.9, branching=4, n_terminal=2, disallow=0.3)
    return m, to_tabular(m, dtype=dtype)


@EVERY_BACKEND
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_expected_next_and_push_equal_dense_products(dtype, layout):
    m, mdp = _mdp(0, dtype)
    _check_layout(mdp, layout)
    rng = np.random.default_rng(1)
    v = rng.normal(size=m.S)
    mass = rng.random((m.S, m.A))
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    got = as_numpy(ops.expected_next(mdp, torch.tensor(v, dtype=dtype)))
    np.testing.assert_allclose(got, m.P @ v, rtol=tol, atol=tol)
    got = as_numpy(ops.push(mdp, torch.tensor(mass, dtype=dtype)))
    np.testing.assert_allclose(got, np.einsum("sa,sat->t", mass, m.P), rtol=tol, atol=tol)


@EVERY_BACKEND
@pytest.mark.parametrize("temperature", [1.0, 0.05])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_soft_sweep_equals_the_bellman_formula(temperature, dtype, layout):
    m, mdp = _mdp(2, dtype)
    _check_layout(mdp, layout)
    rng = np.random.default_rng(3)
    v = rng.normal(size=m.S) * ~m.terminal
    new, delta, size = ops.soft_sweep(
        mdp,
        torch.tensor(m.r, dtype=dtype),
        torch.tensor(v, dtype=dtype),
        temperature,
    )
    q = np.where(m.allowed, m.r + m.gamma * m.P @ v, -np.inf)
    best = q.max(1)
    expected = best + temperature * np.log(np.exp((q - best[:, None]) / temperature).sum(1))
    expected[m.terminal] = 0
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    np.testing.assert_allclose(as_numpy(new), expected, rtol=tol, atol=tol)
    assert delta == pytest.approx(np.abs(expected - v).max(), rel=tol, abs=tol)
    assert size == pytest.approx(np.abs(expected).max(), rel=tol, abs=tol)


@EVERY_BACKEND
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_soft_backup_equals_the_bellman_formula(dtype, layout):
    # V, Q and log π of one backup; terminal states: V = 0, Q = 0 and π uniform on their
    # allowed actions; disallowed actions: Q = log π = −inf.
    m, mdp = _mdp(6, dtype)
    _check_layout(mdp, layout)
    v = np.random.default_rng(7).normal(size=m.S) * ~m.terminal
    temperature = 0.5
    out = ops.soft_backup(
        mdp, torch.tensor(m.r, dtype=dtype), torch.tensor(v, dtype=dtype), temperature
    )
    q = np.where(m.terminal[:, None], 0.0, m.r + m.gamma * m.P @ v)
    q = np.where(m.allowed, q, -np.inf)
    best = q.max(1, keepdims=True)
    log_total = np.log(np.exp((q - best) / temperature).sum(1, keepdims=True))
    values = np.where(m.terminal, 0.0, (best + temperature * log_total)[:, 0])
    log_pi = (q - best) / temperature - log_total
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    for got, expected in zip(out, (values, q, log_pi), strict=True):
        np.testing.assert_allclose(as_numpy(got), expected, rtol=tol, atol=tol)


def _anderson_oracle(image, x, previous, d_images, d_residuals, state):
    """One Anderson step from its definition in float64 NumPy: the least squares solved by
    lstsq on the differences themselves (not the Gram matrix)."""
    memory = len(d_images)
    count, head, best = int(state[0]), int(state[1]), state[2]
    f = image - x
    norm = np.linalg.norm(f)
    if previous is None:
        return norm, image, (0, 0, min(best, norm)), d_images, d_residuals
    d_images, d_residuals = d_images.copy(), d_residuals.copy()
    d_images[head] = image - previous[0]
    d_residuals[head] = f - previous[1]
    if norm > 2 * best:
        return norm, image, (0, 0, best), d_images, d_residuals
    rows = min(count + 1, memory)
    coef = np.linalg.lstsq(d_residuals[:rows].T, f, rcond=None)[0]
    if np.abs(coef).max() > 1e4:  # nearly dependent differences: a plain step
        return norm, image, (0, 0, min(best, norm)), d_images, d_residuals
    mixed = image - d_images[:rows].T @ coef
    return norm, mixed, (rows, (head + 1) % memory, min(best, norm)), d_images, d_residuals


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("n", [57, 10_001])  # one call on one thread; a parallel pass
@pytest.mark.parametrize(
    "case", ["first", "history", "full", "wrap", "restart", "zero", "tiny differences"]
)
def test_anderson_step_equals_its_definition(dtype, n, case, backend):
    memory = 5
    count = {"full": 5, "wrap": 5}.get(case, 3)
    head = {"full": 1, "wrap": memory - 1}.get(case, 3)  # (wrap: the next row is 0)
    gen = torch.Generator().manual_seed(8)
    image, x, image_before, f_before = torch.randn(4, n, generator=gen, dtype=dtype)
    d_images, d_residuals = torch.randn(2, memory, n, generator=gen, dtype=dtype)
    if case == "zero":  # no difference at all: the least squares have no scale
        d_residuals.zero_()
        f_before = image - x
    if case == "tiny differences":  # coefficients near 1e6: the step must be plain
        d_residuals *= 1e-6
        f_before = image - x - 1e-6 * torch.randn(n, generator=gen, dtype=dtype)
    previous = None if case == "first" else (image_before, f_before)
    rows = d_residuals[:count].double()
    gram = np.zeros((memory, memory))
    gram[:count, :count] = (rows @ rows.T).numpy()
    state = np.array([count, head, 1e-3 if case == "restart" else 1e300])
    args = [a.double().numpy() for a in (image, x, d_images, d_residuals)]
    before = None if previous is None else [a.double().numpy() for a in previous]
    norm_0, mixed_0, state_0, d_images_0, d_residuals_0 = _anderson_oracle(
        args[0], args[1], before, args[2], args[3], state
    )
    if case == "zero":
        mixed_0, state_0 = args[0], (0, 0, norm_0)
    residual, mixed = torch.empty(n, dtype=dtype), torch.empty(n, dtype=dtype)
    norm, out = ops.anderson_step(
        image, x, previous, residual, d_images, d_residuals, gram, mixed, state
    )
    tol = 1e-9 if dtype == torch.float64 else 1e-4
    assert norm == pytest.approx(norm_0, rel=tol)
    np.testing.assert_allclose(as_numpy(residual), args[0] - args[1], rtol=tol, atol=tol)
    np.testing.assert_allclose(as_numpy(d_images), d_images_0, rtol=tol, atol=tol)
    np.testing.assert_allclose(as_numpy(d_residuals), d_residuals_0, rtol=tol, atol=tol)
    np.testing.assert_allclose(as_numpy(out), mixed_0, rtol=tol, atol=tol)
    assert (out is image) == (case in ("first", "restart", "zero", "tiny differences"))
    np.testing.assert_allclose(state, state_0, rtol=tol)
    if case in ("history", "full", "wrap"):  # the Gram matrix of the rows in use
        used = d_residuals[: int(state[0])].double()
        np.testing.assert_allclose(gram[: len(used), : len(used)], used @ used.T, rtol=tol)


@EVERY_BACKEND
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_occupancy_operator_equals_the_transposed_policy_matrix(dtype, layout):
    m, mdp = _mdp(4, dtype)
    _check_layout(mdp, layout)
    rng = np.random.default_rng(5)
    pi = rng.random((m.S, m.A)) * m.allowed * ~m.terminal[:, None]
    pi[~m.terminal] /= pi[~m.terminal].sum(1, keepdims=True)
    b, u = rng.random(m.S), rng.random(m.S)
    op = ops.occupancy_operator(mdp, torch.tensor(pi, dtype=dtype))
    assert isinstance(op, compiled.OccupancyOperator) is (layout is not None)
    new, delta, size = op(torch.tensor(b, dtype=dtype), torch.tensor(u, dtype=dtype))
    p_pi = np.einsum("sa,sat->st", pi, m.P)
    expected = np.where(m.terminal, 0.0, b + m.gamma * p_pi.T @ u)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    np.testing.assert_allclose(as_numpy(new), expected, rtol=tol, atol=tol)
    assert delta == pytest.approx(np.abs(expected - u).sum(), rel=tol)
    assert size == pytest.approx(np.abs(expected).sum(), rel=tol)


@EVERY_LAYOUT
@pytest.mark.parametrize(
    "world",
    [
        lambda: random_mdp(3000, 4, 5, features="gaussian").mdp,
        lambda: gridworld(40, slip=0.2, discount=0.95, macro_cells=4).mdp,
    ],
    ids=["random", "gridworld"],
)
def test_planning_and_gradient_equal_the_torch_reference(world, layout):
    mdp = world()
    _check_layout(mdp, layout)
    gen = torch.Generator().manual_seed(0)
    reward = torch.randn(mdp.n_states, mdp.n_actions, generator=gen, dtype=mdp.dtype)

    def plan():
        r = reward.clone().requires_grad_()
        res = soft_value_iteration(mdp, r, tol=1e-11)
        (mdp.initial @ res.values).backward()
        return res, r.grad

    fast, fast_grad = plan()
    with ops.backend("reference"):
        assert not ops.use_compiled(mdp.prob)
        slow, slow_grad = plan()
    assert fast.n_iters == slow.n_iters
    torch.testing.assert_close(fast.values, slow.values, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(fast_grad, slow_grad, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", ["compiled"], indirect=True)
def test_kernels_step_aside_for_autograd(backend):
    mdp = random_mdp(50, 3, 3, features="gaussian").mdp
    v = torch.zeros(mdp.n_states, dtype=torch.float64, requires_grad=True)
    assert not ops.use_compiled(v)
    (ops.expected_next(mdp, v).sum()).backward()  # the reference path, differentiable
    torch.testing.assert_close(v.grad, ops.push(mdp, torch.ones(50, 3, dtype=torch.float64)))
    with torch.no_grad():
        assert ops.use_compiled(v)
    # An op that is its own autograd Function runs compiled under autograd too.
    assert ops.use_compiled(v, autograd=False)


def test_the_dispatch_rule():
    mdp = random_mdp(50, 3, 3, features="gaussian").mdp
    v = torch.zeros(mdp.n_states, dtype=torch.float64)
    with ops.backend("reference"):
        assert ops.active_backend() == "reference"
        assert not ops.use_compiled(v, mdp=mdp)
    if not compiled.available():
        return
    with ops.backend("compiled"):
        assert ops.use_compiled(v, mdp=mdp)
        assert not ops.use_compiled(v.float(), mdp=mdp)  # not the MDP's dtype
        assert not ops.use_compiled(v.long())  # not a float
        assert not ops.use_compiled(v, min_length=51)
        assert not ops.use_compiled(torch.zeros(2, 65), max_width=64)
    with pytest.raises(ValueError, match="backend must be"), ops.backend("numba"):
        pass


def test_the_environment_variable_selects_the_reference(monkeypatch):
    monkeypatch.setenv("TORCH_IRL_KERNELS", "torch")
    assert ops.active_backend() == "reference"
    if compiled.available():
        with ops.backend("compiled"):  # the context manager overrides it
            assert ops.active_backend() == "compiled"
    monkeypatch.delenv("TORCH_IRL_KERNELS")
    assert ops.active_backend() == ("compiled" if compiled.available() else "reference")


def test_warm_adjoint_gives_the_same_gradient_in_fewer_sweeps():
    mdp = gridworld(30, slip=0.2, discount=0.95, macro_cells=3).mdp
    gen = torch.Generator().manual_seed(1)
    base = torch.randn(mdp.n_states, generator=gen, dtype=torch.float64)
    planner = SoftValueIteration(mdp, tol=1e-12)

    def gradient(module, reward):
        r = reward.clone().requires_grad_()
        (mdp.initial @ module(r).values).backward()
        return r.grad

    gradient(planner, base)
    cold_sweeps = planner.last_adjoint_iters
    nearby = base + 1e-3 * torch.randn(mdp.n_states, generator=gen, dtype=torch.float64)
    warm = gradient(planner, nearby)
    assert planner.last_adjoint_iters < 0.8 * cold_sweeps  # log(1e-3)/log(1e-12) of them left
    cold = gradient(SoftValueIteration(mdp, tol=1e-12), nearby)
    torch.testing.assert_close(warm, cold, rtol=1e-9, atol=1e-12)
    planner.reset()
    assert planner.warm_adjoint is None and planner.warm_values is None


def test_macro_cell_features_partition_the_grid():
    world = gridworld((6, 9), macro_cells=3)
    f = world.features
    assert f.shape == (54, 9)
    assert torch.equal(f.sum(1), torch.ones(54, dtype=f.dtype))  # one block per cell
    assert torch.equal(f.sum(0), torch.full((9,), 6.0, dtype=f.dtype))  # 2 × 3 cells each
    rows, cols = world.coords[:, 0], world.coords[:, 1]
    block = f.argmax(1)
    assert torch.equal(block, (rows // 2) * 3 + cols // 3)
    with pytest.raises(ValueError, match="macro_cells must lie in"):
        gridworld(4, macro_cells=5)


def _counted(calls: dict[str, int], name: str):
    """The kernel ``name`` of ``compiled.kernels``, counting its calls in ``calls``."""
    kernel = getattr(compiled.kernels, name)

    def call(*args):
        calls[name] += 1
        return kernel(*args)

    return call


@EVERY_LAYOUT
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("threaded", [False, True], ids=["one thread", "threaded"])
def test_finite_horizon_kernels_equal_the_torch_reference(dtype, threaded, layout, monkeypatch):
    """The backups and both forward recursions: by rows on one thread (a small table), and
    the parallel gather through the transposed table (``threaded``: every call threaded)."""
    rng = np.random.default_rng(6)
    m = random_dense_mdp(rng, 12, 3, gamma=0.95, branching=4, n_terminal=2, disallow=0.3)
    mdp = to_tabular(m, horizon=7, dtype=dtype)
    _check_layout(mdp, layout)
    if threaded:
        monkeypatch.setattr(runtime, "SERIAL_MAX_ENTRIES", 0)
    ran = {"_finite_occupancy_rows": 0, "_finite_occupancy": 0}
    for name in ran:
        monkeypatch.setattr(compiled.kernels, name, _counted(ran, name))
    reward = torch.tensor(rng.normal(size=(12, 3)), dtype=dtype)
    w = torch.tensor(rng.normal(size=(7, 12, 3)), dtype=dtype)

    def run():
        r = reward.clone().requires_grad_()
        res = soft_value_iteration(mdp, r, temperature=0.7)
        lp = torch.where(mdp.decides, res.log_policy, torch.zeros_like(res.log_policy))
        # Cotangents on V, on Q (through exp(log π)) and on π.
        loss = (mdp.initial @ res.values[0]) + (w * lp.exp()).sum() + (w.cos() * res.policy).sum()
        loss.backward()
        visits = state_visitation(mdp, res.policy.detach(), state_action=True)
        stationary = state_visitation(mdp, res.policy[0].detach(), state_action=True)
        return res, r.grad, torch.stack([visits, stationary])

    fast, fast_grad, fast_visits = run()
    by_rows = not threaded and layout != "blocked"  # (the gradient's recursion, two visits)
    assert ran == {"_finite_occupancy_rows": 3 * by_rows, "_finite_occupancy": 3 * (not by_rows)}
    with ops.backend("reference"):
        slow, slow_grad, slow_visits = run()
    tol = dict(rtol=1e-12, atol=1e-12) if dtype == torch.float64 else dict(rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fast.values, slow.values, **tol)
    torch.testing.assert_close(fast.q_values, slow.q_values, **tol)
    torch.testing.assert_close(fast.log_policy, slow.log_policy, **tol)  # terminal rows too
    torch.testing.assert_close(fast.policy, slow.policy, **tol)
    torch.testing.assert_close(fast_grad, slow_grad, **tol)
    torch.testing.assert_close(fast_visits, slow_visits, **tol)


def _ulps(got: np.ndarray, exact: np.ndarray, dtype) -> np.ndarray:
    """|got − exact| in units in the last place of ``dtype`` at the exact value."""
    spacing = np.spacing(np.maximum(np.abs(exact), np.finfo(dtype).tiny).astype(dtype))
    return np.abs(got.astype(np.float64) - exact) / spacing.astype(np.float64)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@NEEDS_NUMBA
def test_vectorised_exp_and_log_agree_with_the_c_library(dtype):
    numba = runtime.numba
    from torch_irl.ops.compiled.vecmath import exp_array, log_array

    @numba.njit
    def vexp(x, out):
        exp_array(x, out)

    @numba.njit
    def vlog(x, out, scratch):
        log_array(x, out, scratch)

    rng = np.random.default_rng(7)
    cut = -708.0 if dtype == np.float64 else -87.0
    special = [0.0, -0.0, -1e-30, -np.inf, cut, np.nextafter(cut, 0), cut - 0.5, -1e4, 1.0, 20.0]
    x = np.concatenate([-rng.exponential(5.0, 200_000), rng.uniform(-750, 10, 200_000), special])
    x = x.astype(dtype)
    out = np.empty_like(x)
    vexp(x, out)
    exact = np.exp(x.astype(np.float64))  # a float64 oracle for both dtypes
    kept = x >= cut
    assert _ulps(out[kept], exact[kept], dtype).max() <= 1.5
    assert np.all(out[~kept] == 0)  # flushed below the cut, exp(−∞) = 0 included
    assert out[special.index(0.0) - len(special)] == 1.0
    nan = np.full(9, np.nan, dtype)  # (a NaN reward stays visible: exp(NaN) is NaN, not 0)
    out = np.empty_like(nan)
    vexp(nan, out)
    assert np.isnan(out).all()

    info = np.finfo(dtype)
    y = np.concatenate(
        [
            rng.uniform(1, 8, 200_000),  # the sums of a log-sum-exp
            np.exp(rng.uniform(-80, 80, 200_000)),
            [1.0, np.nextafter(dtype(1), dtype(2)), np.nextafter(dtype(1), dtype(0))],
            [np.sqrt(2), 2.0, 0.5, info.tiny, info.max],
        ]
    ).astype(dtype)
    out, scratch = np.empty_like(y), np.empty_like(y)
    vlog(y, out, scratch)
    exact = np.log(y.astype(np.float64))
    assert _ulps(out, exact, dtype).max() <= 2.5
    assert out[-len(y) + 200_000 * 2] == 0.0  # log 1 exactly


@NEEDS_NUMBA
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_policy_check_kernel_agrees_with_the_tensor_checks(dtype):
    rng = np.random.default_rng(8)
    m = random_dense_mdp(rng, 10, 3, gamma=0.9, branching=3, n_terminal=2, disallow=0.3)
    mdp = to_tabular(m, horizon=4, dtype=dtype)
    good = rng.random((4, m.S, m.A)) * m.allowed
    good /= good.sum(-1, keepdims=True)
    live = np.flatnonzero(~m.terminal)
    cases = {"valid": good, "stationary": good[0]}
    for name, value in [("nan", np.nan), ("inf", np.inf), ("negative", -0.1), ("sum", 0.3)]:
        p = good.copy()
        p[2, live[3], np.flatnonzero(m.allowed[live[3]])[0]] += value
        cases[name] = p
    p = good.copy()
    s = next(s for s in live if not m.allowed[s].all())
    p[1, s, np.flatnonzero(~m.allowed[s])[0]] = 1e-3  # mass on a disallowed action
    p[1, s] /= p[1, s].sum()
    cases["disallowed"] = p
    p = good.copy()
    p[:, m.terminal] = np.nan  # rows of terminal states are not used
    cases["terminal rows"] = p

    def passes(policy):
        try:
            ops.check_policy(mdp, policy)
        except ValueError:
            return False
        return True

    for name, value in cases.items():
        policy = torch.tensor(value, dtype=dtype)
        fast = compiled.valid_policy(mdp, policy, 1e-5)
        with ops.backend("reference"):
            expected = passes(policy)  # the tensor checks alone
        assert fast is expected, name
        assert passes(policy) is expected, name  # and check_policy with the kernel
    valid = [n for n, v in cases.items() if passes(torch.tensor(v, dtype=dtype))]
    assert valid == [
        "valid",
        "stationary",
        "terminal rows",
    ]


def test_tables_without_locality_go_by_blocks():
    # Successors drawn from all states: by blocks; a grid world's neighbours: by rows.
    assert tables.use_blocks(random_mdp(2**17, 4, 5, features="gaussian").mdp)
    assert not tables.use_blocks(gridworld(400, macro_cells=4).mdp)  # 160,000 states
    assert not tables.use_blocks(random_mdp(2**17 - 1, 4, 5, features="gaussian").mdp)


def test_kernels_are_compiled_for_k_and_a_where_the_work_of_a_call_is_large():
    # 32 × 32 grid: 1,024 states × 5 actions × 5 successors = 25,600 entries, under 2¹⁶;
    # with a horizon of 50 the finite-horizon kernels cover 50 × 25,600 entries a call.
    discounted = gridworld(32, slip=0.2).mdp
    finite = gridworld(32, slip=0.2, discount=1.0, horizon=50, goal_terminal=False).mdp
    assert discounted.next_state.numel() < tables.UNROLL_MIN_ENTRIES
    assert isinstance(tables.axis(discounted, discounted.n_actions), np.ndarray)
    assert tables.axis(finite, finite.n_actions) == (0,) * 5
    assert tables.axis(gridworld(128).mdp, 5) == (0,) * 5  # 409,600 entries


@pytest.mark.skipif(not compiled.available(), reason="the compiled backend needs Numba")
def test_mdps_that_share_a_table_share_its_layout_which_goes_with_the_table():
    mdp = gridworld(12, slip=0.2).mdp
    table = tables.layout_of(mdp)
    start = torch.zeros(mdp.n_states, dtype=torch.float64)
    start[0] = 1.0
    assert tables.layout_of(mdp.replace(initial=start)) is table
    assert tables.layout_of(mdp.replace(discount=0.5)) is table
    assert tables.layout_of(mdp.to(dtype=torch.float32)) is not table  # its own tensors
    # Copies with their own probabilities (but the same successors) take their layouts
    # with them when they go.
    for _ in range(5):
        tables.layout_of(mdp.to(dtype=torch.float32))
    gc.collect()
    assert len(tables._CACHE[id(mdp.next_state)]) == 1
    ref = weakref.ref(mdp.next_state)
    key = id(mdp.next_state)
    del mdp, table
    gc.collect()
    assert ref() is None and key not in tables._CACHE


@NEEDS_NUMBA
def test_a_table_whose_memory_moves_gets_a_new_layout():
    """A tensor moved by ``share_memory_()`` (as ``torch.multiprocessing`` moves what it
    sends) keeps its identity, not its address: the layout's views of the old memory must
    not be read. New probabilities written after the move are what the solve sees."""
    mdp = gridworld(12, slip=0.2, discount=0.9).mdp
    reward = torch.randn(mdp.n_states, generator=torch.Generator().manual_seed(3)).double()
    table = tables.layout_of(mdp)
    soft_value_iteration(mdp, reward, solver="sweeps")  # (the layout in use)
    mdp.prob.share_memory_()
    mdp.terminal.share_memory_()
    flipped = mdp.prob.flip(-1)  # (another valid distribution over the same successors)
    mdp.prob.copy_(flipped)
    assert tables.layout_of(mdp) is not table
    fast = soft_value_iteration(mdp, reward, solver="sweeps")
    with ops.backend("reference"):
        slow = soft_value_iteration(mdp, reward, solver="sweeps")
    torch.testing.assert_close(fast.values, slow.values, rtol=1e-9, atol=1e-9)


def test_log_sum_exp_equals_a_float64_oracle_with_infinities_and_its_gradient():
    # The shifted sum against log Σ exp in NumPy's extended precision (np.longdouble), on
    # rows with a −inf entry, all −inf, a +inf entry and a large spread; gradcheck for the
    # softmax derivative.
    x = torch.tensor(
        [
            [0.5, -1.0, 2.0, 3.0],
            [-np.inf, 1.0, 1.0, -2.0],
            [-np.inf, -np.inf, -np.inf, -np.inf],
            [np.inf, 0.0, 1.0, 2.0],
            [700.0, -700.0, 699.0, 0.0],
        ],
        dtype=torch.float64,
    )
    wide = x.numpy().astype(np.longdouble)
    with np.errstate(divide="ignore"):  # (log 0 = −inf for the row of −inf)
        expected = np.log(np.exp(wide).sum(-1)).astype(np.float64)
    np.testing.assert_allclose(ops.log_sum_exp(x).numpy(), expected, rtol=1e-15)
    finite = torch.randn(6, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    assert torch.autograd.gradcheck(ops.log_sum_exp, (finite.requires_grad_(),))
    batched = torch.randn(2, 3, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(ops.log_sum_exp(batched), torch.logsumexp(batched, dim=-1))
