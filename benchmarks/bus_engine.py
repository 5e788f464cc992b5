"""Rust (1987)'s bus engine by NFXP maximum likelihood: torch_irl against econirl and a
NumPy/SciPy NFXP written here, all three on the same simulated panel.

The model (group 4 of Rust 1987, as in ruspy and econirl): mileage bins x = 0..89, keep (0)
or replace (1); flow utility u(x, keep) = −0.001·θ₁·x, u(x, replace) = −RC; keep moves
x → min(x + j, 89), replace x → min(j, 89), j ∈ {0, 1, 2} with probabilities p; discount
β = 0.9999; i.i.d. type-1 extreme-value shocks of scale 1, so that
V(x) = log Σ_a exp(u(x, a) + β Σ_x' P(x'|x, a) V(x')) and P(a|x) = softmax_a. The panel
is simulated at θ = (θ₁, RC) = (2.293, 10.075), p = (0.3919, 0.5953, 0.0128), every bus
from x₀ = 0. Each implementation fits Rust's two steps: p̂ from the pooled mileage
increments (j = x' − x after keep, j = x' after replace), then θ̂ = argmax of the
log-likelihood of the observed choices given p̂.

- ``numpy``: the reference in this file (NumPy and SciPy only): the fixed point by a few
  contraction sweeps then Newton-Kantorovich steps (dense 90 × 90 solves), the gradient of
  the log-likelihood by the implicit function theorem, Newton's method with a trust region
  (``scipy.optimize``, the Hessian by central differences of the analytic gradient),
  standard errors from the inverse Hessian and BHHH
  (the outer product of the per-observation scores). Before it reports, it checks its
  fixed point against plain value iteration and its gradient against finite differences.
- ``econirl``: econirl 0.1.1's ``NFXPEstimator`` (JAX; its defaults: BHHH outer loop
  stopped at gᵀH⁻¹g < 1e-6, SA-then-NK inner loop, standard errors from a numerical
  Hessian) given the same panel and the transition matrices of the same pooled p̂; in the
  first round also with outer_tol = 1e-12, and its DataFrame front door ``NFXP`` with its
  own first stage (keep increments only) as a user would call it.
- ``torch_irl``: ``MaximumLikelihoodIRL`` (its defaults: Newton's method on L) on
  ``torch_irl.envs.bus_engine`` with ``estimate_increments``; in the first round also the
  90-state soft solve + gradient at β = 0.9999 on its own.

Each side runs in a process of its own with one thread (OMP, OpenBLAS, MKL, Numba, XLA),
the sides alternating over ``--rounds`` rounds; a process fits twice: "cold" is its first
fit (with JAX's compilation, or Numba's cache load), "warm" its second. econirl needs its
own environment (benchmarks/requirements-econirl.txt); then::

    python benchmarks/bus_engine.py --econirl-python .venv-econirl/bin/python \\
        --panels 37x117 100x120 --json docs/bus_engine_benchmark.json

(``--panels``: N×T panels, by default 37 × 117, about Rust's group 4.)
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg
import scipy.optimize

N_STATES = 90
N_INCREMENTS = 3
DISCOUNT = 0.9999
THETA_TRUE = (2.293, 10.075)  # (θ₁, RC)
P_TRUE = (0.3919, 0.5953, 0.0128)
THETA_START = (1.0, 5.0)  # every implementation starts here
PARAMETER_NAMES = ("theta_1", "RC")
ONE_THREAD = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMBA_NUM_THREADS": "1",
    "XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
    "JAX_PLATFORMS": "cpu",
}


# ----------------------------------------------------------------------------------------
# The model, in NumPy


def transition_matrices(p: np.ndarray, n: int = N_STATES) -> np.ndarray:
    """(2, n, n) P(x'|x, a): keep x → min(x + j, n − 1), replace x → min(j, n − 1)."""
    trans = np.zeros((2, n, n))
    x = np.arange(n)
    for j, pj in enumerate(p):
        np.add.at(trans[0], (x, np.minimum(x + j, n - 1)), pj)
    trans[1] = trans[0][0]
    return trans


def flow_utility(theta: np.ndarray, n: int = N_STATES) -> np.ndarray:
    """(n, 2) u(x, a) = (−0.001·θ₁·x, −RC)."""
    return np.stack([-0.001 * theta[0] * np.arange(n), np.full(n, -theta[1])], axis=1)


def utility_jacobian(n: int = N_STATES) -> np.ndarray:
    """(n, 2, 2) ∂u(x, a)/∂θ_k (u is linear in θ)."""
    jac = np.zeros((n, 2, 2))
    jac[:, 0, 0] = -0.001 * np.arange(n)
    jac[:, 1, 1] = -1.0
    return jac


def choice_values(u: np.ndarray, trans: np.ndarray, values: np.ndarray, beta: float):
    """(n, 2) v(x, a) = u(x, a) + β E[V(x')|x, a]."""
    return u + beta * (trans @ values).T


def logsumexp(v: np.ndarray) -> np.ndarray:
    top = v.max(axis=1)
    return top + np.log(np.exp(v - top[:, None]).sum(axis=1))


def bellman(u: np.ndarray, trans: np.ndarray, values: np.ndarray, beta: float) -> np.ndarray:
    return logsumexp(choice_values(u, trans, values, beta))


def solve_fixed_point(
    u: np.ndarray,
    trans: np.ndarray,
    beta: float,
    *,
    start: np.ndarray | None = None,
    sweeps: int = 5,
    tol: float = 1e-14,
    max_steps: int = 50,
) -> tuple[np.ndarray, int]:
    """V = T(V) by ``sweeps`` contraction sweeps, then Newton-Kantorovich steps
    V ← V + (I − β P_π)⁻¹ (T(V) − V) until |T(V) − V|∞ ≤ tol·max(1, |V|∞), or until a step
    no longer halves a residual already below 1e-9·max(1, |V|∞) (the rounding floor: a few
    ulps of V).

    Returns:
        (V, the number of Newton-Kantorovich steps).
    """
    values = np.zeros(u.shape[0]) if start is None else start.copy()
    for _ in range(sweeps):
        values = bellman(u, trans, values, beta)
    eye = np.eye(u.shape[0])
    previous = np.inf
    for step in range(max_steps):
        v = choice_values(u, trans, values, beta)
        new = logsumexp(v)
        residual = new - values
        size, scale = np.abs(residual).max(), max(1.0, np.abs(values).max())
        if size <= tol * scale or (size <= 1e-9 * scale and size > 0.5 * previous):
            return new, step
        previous = size
        policy = np.exp(v - new[:, None])
        p_pi = policy[:, 0, None] * trans[0] + policy[:, 1, None] * trans[1]
        values = values + np.linalg.solve(eye - beta * p_pi, residual)
    raise RuntimeError(f"Newton-Kantorovich did not converge in {max_steps} steps")


def log_likelihood(
    theta: np.ndarray,
    trans: np.ndarray,
    state: np.ndarray,
    action: np.ndarray,
    beta: float,
    *,
    start: np.ndarray | None = None,
    scores: bool = True,
) -> dict[str, Any]:
    """The log-likelihood of the observed choices, and (``scores``) the per-observation
    scores ∂ log P(a_i|x_i; θ)/∂θ by the implicit function theorem:
    ∂V/∂θ = (I − β P_π)⁻¹ Σ_a π(a|x) ∂u(x, a)/∂θ."""
    u = flow_utility(theta)
    values, steps = solve_fixed_point(u, trans, beta, start=start)
    v = choice_values(u, trans, values, beta)
    log_pi = v - logsumexp(v)[:, None]
    out: dict[str, Any] = {"ll": float(log_pi[state, action].sum()), "V": values}
    out["nk_steps"] = steps
    if scores:
        policy = np.exp(log_pi)
        p_pi = policy[:, 0, None] * trans[0] + policy[:, 1, None] * trans[1]
        du = utility_jacobian()
        dvalues = scipy.linalg.solve(
            np.eye(len(values)) - beta * p_pi, np.einsum("xa,xak->xk", policy, du)
        )
        dv = du + beta * np.einsum("axy,yk->xak", trans, dvalues)
        dlog_pi = dv - np.einsum("xa,xak->xk", policy, dv)[:, None, :]
        out["scores"] = dlog_pi[state, action]
        out["grad"] = out["scores"].sum(axis=0)
    return out


def first_stage(unit: np.ndarray, state: np.ndarray, action: np.ndarray) -> np.ndarray:
    """p̂ from the pooled increments of consecutive rows of a unit: j = x' − x after keep,
    j = x' after replace (rows sorted by unit and time)."""
    same = unit[1:] == unit[:-1]
    base = np.where(action[:-1] == 0, state[:-1], 0)[same]
    nxt = state[1:][same]
    if (nxt >= N_STATES - 1).any():  # an increment would be censored at the last bin
        raise ValueError("the panel reaches the last mileage bin; increments are censored")
    counts = np.bincount(nxt - base, minlength=N_INCREMENTS)
    if len(counts) > N_INCREMENTS or (nxt < base).any():
        raise ValueError("increments outside {0, 1, 2}")
    return counts / counts.sum()


def simulate(n_buses: int, n_months: int, seed: int) -> dict[str, np.ndarray]:
    """A panel of ``n_buses`` buses × ``n_months`` months from x₀ = 0 at the true θ, p:
    choices drawn from the model's P(a|x), increments from p."""
    trans = transition_matrices(np.asarray(P_TRUE))
    u = flow_utility(np.asarray(THETA_TRUE))
    values, _ = solve_fixed_point(u, trans, DISCOUNT)
    v = choice_values(u, trans, values, DISCOUNT)
    p_replace = np.exp(v[:, 1] - logsumexp(v))
    rng = np.random.default_rng(seed)
    x = np.zeros(n_buses, dtype=np.int64)
    states, actions = [], []
    for _ in range(n_months):
        a = (rng.random(n_buses) < p_replace[x]).astype(np.int64)
        states.append(x)
        actions.append(a)
        j = rng.choice(N_INCREMENTS, size=n_buses, p=np.asarray(P_TRUE))
        x = np.minimum(np.where(a == 0, x, 0) + j, N_STATES - 1)
    return {
        "unit": np.repeat(np.arange(n_buses), n_months),
        "time": np.tile(np.arange(n_months), n_buses),
        "state": np.stack(states, axis=1).ravel(),
        "action": np.stack(actions, axis=1).ravel(),
    }


# ----------------------------------------------------------------------------------------
# The NumPy/SciPy NFXP


def check_reference() -> dict[str, float]:
    """The reference's own checks (assertions): its fixed point against plain value
    iteration, its gradient against central finite differences of the log-likelihood."""
    trans = transition_matrices(np.asarray(P_TRUE))
    u = flow_utility(np.asarray(THETA_TRUE))
    checks: dict[str, float] = {}
    # β = 0.99: plain value iteration converges (2,300 sweeps to 1e-10 from zero).
    values, _ = solve_fixed_point(u, trans, 0.99)
    plain = np.zeros(N_STATES)
    for _ in range(5000):
        plain = bellman(u, trans, plain, 0.99)
    checks["V_vs_value_iteration_0.99"] = float(np.abs(values - plain).max())
    assert checks["V_vs_value_iteration_0.99"] < 1e-8, checks
    # β = 0.9999: 10,000 sweeps leave a constant offset of ~β^10000·|V| ≈ 0.37·|V| (the
    # constant decays at rate β), but V − V(0) and the choice probabilities converge at
    # the chain's mixing rate (to ~1e-12 by then) and must agree.
    values, _ = solve_fixed_point(u, trans, DISCOUNT)
    plain = np.zeros(N_STATES)
    for _ in range(10000):
        plain = bellman(u, trans, plain, DISCOUNT)
    shape = np.abs((values - values[0]) - (plain - plain[0])).max()
    ccp = np.exp(choice_values(u, trans, values, DISCOUNT) - values[:, None])
    plain_v = choice_values(u, trans, plain, DISCOUNT)
    plain_ccp = np.exp(plain_v - logsumexp(plain_v)[:, None])
    checks["V_shape_vs_value_iteration_0.9999"] = float(shape)
    checks["ccp_vs_value_iteration_0.9999"] = float(np.abs(ccp - plain_ccp).max())
    residual = np.abs(bellman(u, trans, values, DISCOUNT) - values).max()
    checks["bellman_residual_0.9999"] = float(residual)
    assert shape < 1e-8 and checks["ccp_vs_value_iteration_0.9999"] < 1e-10, checks
    # The gradient at a point away from the optimum, on a small simulated panel.
    data = simulate(10, 50, seed=1)
    theta = np.array([3.0, 9.0])
    out = log_likelihood(theta, trans, data["state"], data["action"], DISCOUNT)
    fd = np.zeros(2)
    for k in range(2):
        h = np.zeros(2)
        h[k] = 1e-5 * max(1.0, abs(theta[k]))
        up = log_likelihood(theta + h, trans, data["state"], data["action"], DISCOUNT)
        down = log_likelihood(theta - h, trans, data["state"], data["action"], DISCOUNT)
        fd[k] = (up["ll"] - down["ll"]) / (2 * h[k])
    checks["grad_vs_finite_differences_rel"] = float(
        np.abs(out["grad"] - fd).max() / np.abs(fd).max()
    )
    assert checks["grad_vs_finite_differences_rel"] < 1e-6, (out["grad"], fd)
    return checks


def fit_numpy(data: dict[str, np.ndarray]) -> dict[str, Any]:
    """The reference's two-step fit: p̂, then Newton's method on −log L with a trust region
    (``scipy.optimize.minimize(method="trust-exact")``), the analytic gradient and the
    Hessian by central differences of it; each fixed point starts from the previous one.

    (BFGS stops short here: its line search compares log-likelihoods that differ by less
    than their rounding, ~1e-13, near the optimum, and reports a loss of precision with
    |∂L/∂θ| ~ 5e-6 left; Newton's steps reach 1e-6 before that matters.)"""
    start = time.perf_counter()
    p_hat = first_stage(data["unit"], data["state"], data["action"])
    trans = transition_matrices(p_hat)
    state, action = data["state"], data["action"]
    cache: dict[str, Any] = {"V": None, "evals": 0, "nk_steps": 0}

    def evaluate(theta: np.ndarray) -> dict[str, Any]:
        out = log_likelihood(theta, trans, state, action, DISCOUNT, start=cache["V"])
        cache["V"] = out["V"]
        cache["evals"] += 1
        cache["nk_steps"] += out["nk_steps"]
        return out

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        out = evaluate(theta)
        return -out["ll"], -out["grad"]

    def hessian(theta: np.ndarray) -> np.ndarray:
        """∂²L/∂θ² by central differences of the analytic gradient (steps 1e-4·|θ_k|)."""
        hess = np.zeros((2, 2))
        for k in range(2):
            h = np.zeros(2)
            h[k] = 1e-4 * max(1.0, abs(theta[k]))
            hess[:, k] = (evaluate(theta + h)["grad"] - evaluate(theta - h)["grad"]) / (2 * h[k])
        return (hess + hess.T) / 2

    result = scipy.optimize.minimize(
        objective,
        np.asarray(THETA_START),
        jac=True,
        hess=lambda theta: -hessian(theta),
        method="trust-exact",
        options={"gtol": 1e-6},
    )
    if not result.success:
        raise RuntimeError(f"trust-exact: {result.message}")
    theta = result.x
    fit_s = time.perf_counter() - start
    at = evaluate(theta)
    hess = hessian(theta)
    if np.linalg.eigvalsh(hess).max() >= 0:
        raise RuntimeError(f"the Hessian at θ̂ is not negative definite: {hess}")
    se_hessian = np.sqrt(np.diag(np.linalg.inv(-hess)))
    se_bhhh = np.sqrt(np.diag(np.linalg.inv(at["scores"].T @ at["scores"])))
    return {
        "theta": theta.tolist(),
        "p": p_hat.tolist(),
        "log_likelihood": at["ll"],
        "se_hessian": se_hessian.tolist(),
        "se_bhhh": se_bhhh.tolist(),
        "grad_at_optimum": at["grad"].tolist(),
        "iterations": int(result.nit),
        "function_evals": cache["evals"],
        "nk_steps": cache["nk_steps"],
        "fit_s": fit_s,
        "fit_and_se_s": time.perf_counter() - start,
    }


# ----------------------------------------------------------------------------------------
# econirl


def fit_econirl(
    data: dict[str, np.ndarray], *, outer_tol: float = 1e-6, standard_errors: bool = False
) -> dict[str, Any]:
    """econirl's ``NFXPEstimator`` with its defaults (BHHH outer loop stopped at
    gᵀH⁻¹g < ``outer_tol``, SA-then-NK inner loop, asymptotic standard errors from a
    numerical Hessian) on the same panel, given the transition matrices of the pooled p̂ in
    float64. econirl's operating cost is 0.001·θ₁; its estimates are reported in θ₁.
    ``standard_errors``: also its standard errors (without them, the fit alone is timed),
    and BHHH ones from its analytical per-observation scores."""
    import jax.numpy as jnp
    from econirl.core.bellman import SoftBellmanOperator
    from econirl.core.types import DDCProblem, Panel, Trajectory
    from econirl.datasets import rust_bus_reward_spec
    from econirl.estimation.nfxp import NFXPEstimator

    start = time.perf_counter()
    p_hat = first_stage(data["unit"], data["state"], data["action"])
    trans = jnp.asarray(transition_matrices(p_hat))
    trajectories = []
    for bus in np.unique(data["unit"]):
        rows = data["unit"] == bus
        s, a = data["state"][rows], data["action"][rows]
        # next_states feed econirl's own first stage only, unused here; the last month's
        # successor is not observed (the month itself is repeated).
        trajectories.append(
            Trajectory(
                states=jnp.asarray(s, dtype=jnp.int32),
                actions=jnp.asarray(a, dtype=jnp.int32),
                next_states=jnp.asarray(np.append(s[1:], s[-1]), dtype=jnp.int32),
                individual_id=int(bus),
            )
        )
    panel = Panel(trajectories=trajectories)
    utility = rust_bus_reward_spec(N_STATES).to_linear_utility()
    problem = DDCProblem(num_states=N_STATES, num_actions=2, discount_factor=DISCOUNT)
    estimator = NFXPEstimator(outer_tol=outer_tol, compute_hessian=standard_errors)
    initial = jnp.asarray([0.001 * THETA_START[0], THETA_START[1]])
    summary = estimator.estimate(panel, utility, problem, trans, initial_params=initial)
    seconds = time.perf_counter() - start
    scale = np.array([1000.0, 1.0])  # econirl's (operating cost, RC) → (θ₁, RC)
    out: dict[str, Any] = {
        "theta": (np.asarray(summary.parameters, dtype=np.float64) * scale).tolist(),
        "p": p_hat.tolist(),
        "log_likelihood": float(summary.log_likelihood),
        "iterations": int(summary.num_iterations),
        "converged": bool(summary.converged),
        "outer_tol": outer_tol,
        "metadata": {k: v for k, v in summary.metadata.items() if isinstance(v, (int, float, str))},
    }
    if not standard_errors:
        out["fit_s"] = seconds
        return out
    out["fit_and_se_s"] = seconds
    out["se_hessian"] = (np.asarray(summary.standard_errors, dtype=np.float64) * scale).tolist()
    operator = SoftBellmanOperator(problem, trans)
    scores, _ = estimator._compute_analytical_score(
        summary.parameters, panel, utility, operator, summary.value_function, summary.policy
    )
    scores = np.asarray(scores, dtype=np.float64)
    se_bhhh = np.sqrt(np.diag(np.linalg.inv(scores.T @ scores))) * scale
    out["se_bhhh"] = se_bhhh.tolist()
    return out


def fit_econirl_front_door(data: dict[str, np.ndarray]) -> dict[str, Any]:
    """econirl's documented entry point as a user calls it on this panel: ``NFXP`` on a
    DataFrame with its own first stage (``TransitionEstimator``: keep increments only; the
    DataFrame path gives each bus's last month a successor of x + 1), its own start and
    robust standard errors."""
    import pandas as pd
    from econirl.datasets import rust_bus_reward_spec
    from econirl.estimators import NFXP

    start = time.perf_counter()
    frame = pd.DataFrame(
        {"bus_id": data["unit"], "mileage_bin": data["state"], "replaced": data["action"]}
    )
    model = NFXP(n_states=N_STATES, discount=DISCOUNT, utility=rust_bus_reward_spec(N_STATES))
    model.fit(frame, state="mileage_bin", action="replaced", id="bus_id")
    seconds = time.perf_counter() - start
    assert model.params_ is not None and model.se_ is not None
    names = list(model.params_)
    scale = np.array([1000.0, 1.0])
    return {
        "theta": (np.array([model.params_[n] for n in names]) * scale).tolist(),
        "p": [float(v) for v in model._transition_probabilities],
        "log_likelihood": float(model.log_likelihood_),
        "se_robust": (np.array([model.se_[n] for n in names]) * scale).tolist(),
        "iterations": model.n_iter_,
        "converged": bool(model.converged_),
        "fit_and_se_s": seconds,
    }


# ----------------------------------------------------------------------------------------
# torch_irl


def fit_torch_irl(data: dict[str, np.ndarray]) -> dict[str, Any]:
    """``MaximumLikelihoodIRL`` with its defaults (Newton's method on L with a line search,
    the inner fixed point by ``solver="auto"``, Newton's here) on the panel, with
    ``estimate_increments`` as the first stage; its result holds the exact Hessian and the
    per-observation scores, which ``torch_irl.inference.covariance`` turns into the Hessian
    and BHHH standard errors."""
    import torch

    from torch_irl.data import Panel
    from torch_irl.envs import bus_engine
    from torch_irl.envs.bus_engine import estimate_increments
    from torch_irl.inference import covariance
    from torch_irl.rewards import LinearReward
    from torch_irl.trainers.mle import MaximumLikelihoodIRL

    start = time.perf_counter()
    panel = Panel.from_arrays(
        data["unit"], data["time"], data["state"], data["action"], n_states=N_STATES, n_actions=2
    )
    first = estimate_increments(panel, discount=DISCOUNT)
    world = bus_engine(N_STATES, discount=DISCOUNT)
    model = LinearReward(2)
    with torch.no_grad():
        model.weight.copy_(torch.tensor(THETA_START, dtype=torch.float64))
    trainer = MaximumLikelihoodIRL(
        first.mdp, world.features, model, panel, parameter_names=world.info["parameter_names"]
    )
    result = trainer.fit()
    fit_s = time.perf_counter() - start
    if not result.converged:
        raise RuntimeError(f"torch_irl: {result.status}")
    se = {m: covariance(result, m).diagonal().sqrt().tolist() for m in ("hessian", "bhhh")}
    return {
        "theta": result.theta.tolist(),
        "p": first.increments.tolist(),
        "log_likelihood": result.log_likelihood,
        "se_hessian": se["hessian"],
        "se_bhhh": se["bhhh"],
        "iterations": result.n_steps,
        "status": result.status,
        "fit_s": fit_s,
        "fit_and_se_s": time.perf_counter() - start,
    }


def solve_and_gradient(data: dict[str, np.ndarray], budget_s: float = 2.0) -> dict[str, Any]:
    """torch_irl's 90-state soft solve at β = 0.9999 and its gradient: soft_value_iteration
    (``solver="auto"``) at θ = THETA_TRUE, then backward through Σ log π(a_i|x_i) of the
    observed pairs; the best and median of the calls that fit in ``budget_s`` after a first,
    untimed one."""
    import torch

    from torch_irl import soft_value_iteration
    from torch_irl.envs import bus_engine

    world = bus_engine(N_STATES, discount=DISCOUNT)
    state = torch.as_tensor(data["state"])
    action = torch.as_tensor(data["action"])
    theta = torch.tensor(THETA_TRUE, dtype=torch.float64)

    def once() -> torch.Tensor:
        t = theta.clone().requires_grad_(True)
        plan = soft_value_iteration(world.mdp, world.features @ t)
        plan.log_policy[state, action].sum().backward()
        assert t.grad is not None
        return t.grad

    grad = once()
    times: list[float] = []
    total = time.perf_counter()
    while time.perf_counter() - total < budget_s or len(times) < 5:
        start = time.perf_counter()
        once()
        times.append(time.perf_counter() - start)
    return {
        "best_s": min(times),
        "median_s": statistics.median(times),
        "calls": len(times),
        "grad": grad.tolist(),
    }


# ----------------------------------------------------------------------------------------
# The driver

FITS = {"numpy": fit_numpy, "econirl": fit_econirl, "torch_irl": fit_torch_irl}
# Imported (and timed) before the first fit, so that "cold" is the first fit's compilation
# (JAX's, Numba's cache load), not the import of the library.
IMPORTS = {
    "numpy": [],
    "econirl": [
        "jax.numpy",
        "econirl.core.bellman",
        "econirl.core.types",
        "econirl.datasets",
        "econirl.estimation.nfxp",
        "econirl.estimators",
    ],
    "torch_irl": [
        "torch",
        "torch_irl",
        "torch_irl.data",
        "torch_irl.envs.bus_engine",
        "torch_irl.inference",
        "torch_irl.rewards",
        "torch_irl.trainers.mle",
    ],
}


def child(side: str, data_path: str, extras: bool) -> dict[str, Any]:
    """One side in its own process: a cold fit and a warm one (the second in the process)."""
    with np.load(data_path) as f:
        data = {k: f[k] for k in f.files}
    start = time.perf_counter()
    for module in IMPORTS[side]:
        importlib.import_module(module)
    import_s = time.perf_counter() - start
    if side == "torch_irl":
        sys.modules["torch"].set_num_threads(1)
    cold = FITS[side](data)
    warm = FITS[side](data)
    out: dict[str, Any] = {"import_s": import_s, "cold": cold, "warm": warm}
    if extras and side == "torch_irl":
        out["solve_and_gradient"] = solve_and_gradient(data)
    if extras and side == "econirl":
        out["with_se"] = fit_econirl(data, standard_errors=True)
        out["tight"] = fit_econirl(data, outer_tol=1e-12)
        out["front_door"] = fit_econirl_front_door(data)
    return out


def versions(python: str, packages: list[str]) -> dict[str, str]:
    code = (
        "import json, importlib.metadata as m; "
        f"print(json.dumps({{p: m.version(p) for p in {packages!r}}}))"
    )
    return json.loads(
        subprocess.run([python, "-c", code], capture_output=True, text=True, check=True).stdout
    )


def run_side(python: str, side: str, data_path: str, extras: bool) -> dict[str, Any]:
    command = [python, __file__, "--child", side, "--data", data_path]
    if extras:
        command.append("--extras")
    proc = subprocess.run(
        command, env={**os.environ, **ONE_THREAD}, capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the {side} side failed:\n{proc.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def summarise(runs: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One row per implementation (and econirl's variants): the estimates of the first round
    (every fit's must be the same), the standard errors, the cold and warm fit times (median
    and all rounds)."""
    rows = []
    for side, rounds in runs.items():
        first = rounds[0]
        for r in rounds:
            for k in ("cold", "warm"):
                if r[k]["theta"] != first["cold"]["theta"]:
                    raise RuntimeError(f"{side}: the estimates differ between fits")
        cold = [r["cold"]["fit_s"] for r in rounds]
        warm = [r["warm"]["fit_s"] for r in rounds]
        est = first["with_se"] if side == "econirl" else first["cold"]
        rows.append(
            {
                "implementation": side,
                "theta": est["theta"],
                "p": est["p"],
                "log_likelihood": est["log_likelihood"],
                "se_hessian": est.get("se_hessian"),
                "se_bhhh": est.get("se_bhhh"),
                "iterations": est["iterations"],
                "fit_cold_s": statistics.median(cold),
                "fit_warm_s": statistics.median(warm),
                "fit_cold_rounds_s": cold,
                "fit_warm_rounds_s": warm,
                # warm, with the standard errors (econirl: one fit, after the warm ones)
                "fit_and_se_s": est["fit_and_se_s"]
                if side == "econirl"
                else statistics.median(r["warm"]["fit_and_se_s"] for r in rounds),
                "import_s": statistics.median(r["import_s"] for r in rounds),
            }
        )
        if side == "econirl":
            for key, name in (
                ("tight", "econirl, outer_tol 1e-12"),
                ("front_door", "econirl, NFXP on a DataFrame"),
            ):
                extra = first[key]
                rows.append(
                    {
                        "implementation": name,
                        "theta": extra["theta"],
                        "p": extra["p"],
                        "log_likelihood": extra["log_likelihood"],
                        "se_robust": extra.get("se_robust"),
                        "iterations": extra["iterations"],
                        "fit_s": extra.get("fit_s", extra.get("fit_and_se_s")),
                        "converged": extra["converged"],
                    }
                )
    return rows


def pair(values: list[float] | None, digits: int = 4) -> str:
    return "–" if values is None else ", ".join(f"{v:.{digits}f}" for v in values)


def seconds(value: float | None) -> str:
    if value is None:
        return "–"
    return f"{value * 1e3:.1f} ms" if value < 1 else f"{value:.2f} s"


def table(rows: list[dict[str, Any]], reference: str) -> str:
    lines = [
        "| implementation | θ̂₁ | R̂C | log L | SE θ₁, RC: Hessian | BHHH | iterations "
        f"| fit, cold | fit, warm | fit + SEs | max Δθ vs {reference} |",
        "|---|---:|---:|---:|---|---|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        se = row.get("se_hessian") or row.get("se_robust")
        lines.append(
            f"| {row['implementation']} | {row['theta'][0]:.6f} | {row['theta'][1]:.6f} | "
            f"{row['log_likelihood']:.6f} | {pair(se)} | {pair(row.get('se_bhhh'))} | "
            f"{row['iterations']} | {seconds(row.get('fit_cold_s', row.get('fit_s')))} | "
            f"{seconds(row.get('fit_warm_s'))} | {seconds(row.get('fit_and_se_s'))} | "
            f"{row['max_theta_difference']:.1e} |"
        )
    return "\n".join(lines)


def panel_size(text: str) -> tuple[int, int]:
    buses, _, months = text.partition("x")
    if not (buses.isdigit() and months.isdigit()):
        raise argparse.ArgumentTypeError(f"a panel is BUSESxMONTHS (e.g. 37x117), got {text!r}")
    return int(buses), int(months)


def run_panel(
    buses: int, months: int, args: argparse.Namespace, pythons: dict[str, str]
) -> dict[str, Any]:
    """Every side on one simulated panel, ``args.rounds`` alternating rounds."""
    data = simulate(buses, months, args.seed)
    n_obs = len(data["state"])
    print(
        f"\n{buses} buses × {months} months = {n_obs} observations, "
        f"{int(data['action'].sum())} replacements, highest bin {int(data['state'].max())}"
    )
    load = [os.getloadavg()[0]]
    runs: dict[str, list[dict[str, Any]]] = {side: [] for side in args.sides}
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "panel.npz")
        np.savez(path, **data)
        for r in range(args.rounds):
            for side in args.sides:
                runs[side].append(run_side(pythons[side], side, path, extras=r == 0))
                last = runs[side][-1]
                print(
                    f"round {r + 1}: {side} cold {seconds(last['cold']['fit_s'])}, "
                    f"warm {seconds(last['warm']['fit_s'])}",
                    flush=True,
                )
            load.append(os.getloadavg()[0])
    rows = summarise(runs)
    ref = rows[0]
    for row in rows:
        row["max_theta_difference"] = float(np.abs(np.subtract(row["theta"], ref["theta"])).max())
        row["max_p_difference"] = float(np.abs(np.subtract(row["p"], ref["p"])).max())
        row["log_likelihood_difference"] = row["log_likelihood"] - ref["log_likelihood"]
    print()
    print(table(rows, ref["implementation"]))
    for row in rows:
        print(f"p̂ {row['implementation']}: {np.round(row['p'], 6).tolist()}")
    solve = runs["torch_irl"][0].get("solve_and_gradient") if "torch_irl" in runs else None
    if solve:
        print(
            f"torch_irl soft solve + gradient, {N_STATES} states, β = {DISCOUNT}: "
            f"best {solve['best_s'] * 1e3:.2f} ms, median {solve['median_s'] * 1e3:.2f} ms "
            f"({solve['calls']} calls)"
        )
    print(f"load average (1 min) over the rounds: {', '.join(f'{v:.1f}' for v in load)}")
    return {
        "buses": buses,
        "months": months,
        "seed": args.seed,
        "observations": n_obs,
        "replacements": int(data["action"].sum()),
        "rounds": args.rounds,
        "load_average_1min": load,
        "rows": rows,
        "solve_and_gradient": solve,
        "runs": runs,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--panels", nargs="+", type=panel_size, default=[(37, 117)], help="BUSESxMONTHS"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--sides", nargs="+", default=list(FITS), choices=list(FITS))
    parser.add_argument("--econirl-python", default=".venv-econirl/bin/python")
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--child", choices=list(FITS), help=argparse.SUPPRESS)
    parser.add_argument("--data", help=argparse.SUPPRESS)
    parser.add_argument("--extras", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.data, args.extras)))
        return
    pythons = {"numpy": sys.executable, "torch_irl": sys.executable}
    pythons["econirl"] = args.econirl_python
    packages = {
        "numpy": ["numpy", "scipy"],
        "torch_irl": ["torch", "torch_irl"],
        "econirl": ["econirl", "jax", "jaxlib", "optimistix", "numpy", "scipy"],
    }
    found = {side: versions(pythons[side], packages[side]) for side in args.sides}
    for side, vs in found.items():
        print(f"{side}: " + ", ".join(f"{p} {v}" for p, v in vs.items()))
    checks = check_reference()
    print("reference checks:", ", ".join(f"{k} {v:.1e}" for k, v in checks.items()))
    panels = [run_panel(buses, months, args, pythons) for buses, months in args.panels]
    if args.json:
        out = {
            "model": {
                "n_states": N_STATES,
                "discount": DISCOUNT,
                "theta_true": THETA_TRUE,
                "p_true": P_TRUE,
                "theta_start": THETA_START,
            },
            "machine": {
                "platform": platform.platform(),
                "cpus": os.cpu_count(),
                "threads_per_side": 1,
            },
            "versions": found,
            "reference_checks": checks,
            "panels": panels,
        }
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
