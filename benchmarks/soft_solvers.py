"""Soft value iteration by plain sweeps, Anderson-accelerated sweeps and Newton's method:
one solve and its gradient (the backward pass of p₀·V), timed.

Sections (``--sections``, all by default but ``large``):

- ``bus``: Rust (1987)'s bus engine, 90 mileage bins, at γ = 0.99, 0.999, 0.9999 (float64);
- ``grid``: a slippery 100 × 100 gridworld (10⁴ states, slip 0.2) at γ = 0.999, 0.9999;
- ``crossover``: dense Newton against Anderson on random MDPs (4 actions, 5 successors
  drawn over all states) and open gridworlds of 256 to 2048 states at γ = 0.9 to 0.999,
  the measurements behind ``solver="auto"``'s dense rule;
- ``sparse``: Newton's sparse LU against Anderson on gridworlds of 10⁴ and 10⁵ states and
  a random MDP of 10⁴, behind its sparse rule (``large``: a 10⁶-state gridworld at
  γ = 0.99 and 0.999, which takes an hour; ``large_newton``: the same grid at γ = 0.99, 0.999
  and 0.9999 by Newton's method alone, some ten minutes: at 0.9999 Anderson would take
  hours and plain sweeps, some 230,000 of them, a day);
- ``krylov`` (not by default): one Newton system solved by the sparse LU and by GMRES with
  an incomplete-LU preconditioner, on the 10⁴-state grid and a random table.

Each entry is the best and the median of repeated solve + gradient calls within a time
budget (one call where one takes longer), with the backups (``n_iters``) and whether the
stopping rule was met, and the largest relative difference of V from Newton's. Run with
one thread for the single-thread numbers::

    NUMBA_NUM_THREADS=1 python benchmarks/soft_solvers.py --threads 1 --json docs/soft_solvers.json
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path
from typing import Any

import torch

from torch_irl import TabularMDP, soft_value_iteration
from torch_irl.envs import gridworld, random_mdp
from torch_irl.planning.newton import local_table

SOLVERS = {  # name → keyword arguments of soft_value_iteration
    "sweeps": {"solver": "sweeps", "accelerate": False},
    "anderson": {"solver": "sweeps", "accelerate": True},
    "newton": {"solver": "newton"},
}


def bus_engine(discount: float, n: int = 90) -> tuple[TabularMDP, torch.Tensor]:
    """Rust's bus engine: keep x → min(x + j, n − 1), replace x → min(j, n − 1),
    j ∈ {0, 1, 2} with p = (0.3919, 0.5953, 0.0128); reward keep −0.001·θ₁·x·90/n
    (θ₁ = 2.293; finer bins of the same mileage for n > 90), replace −RC (RC = 10.075)."""
    x = torch.arange(n)
    j = torch.arange(3)
    keep = torch.clamp(x[:, None] + j, max=n - 1)
    replace = torch.clamp(j, max=n - 1).expand(n, 3)
    prob = torch.tensor([0.3919, 0.5953, 0.0128], dtype=torch.float64).expand(n, 2, 3)
    mdp = TabularMDP(
        torch.stack([keep, replace], 1),
        prob.contiguous(),
        torch.full((n,), 1 / n, dtype=torch.float64),
        discount=discount,
    )
    reward = torch.stack(
        [-0.001 * 2.293 * x.double() * 90 / n, torch.full((n,), -10.075, dtype=torch.float64)],
        1,
    )
    return mdp, reward


def solve_and_gradient(
    mdp: TabularMDP, reward: torch.Tensor, options: dict[str, Any], max_iters: int
) -> tuple[torch.Tensor, dict[str, Any]]:
    r = reward.detach().clone().requires_grad_(True)
    info: dict[str, Any] = {}
    res = soft_value_iteration(mdp, r, max_iters=max_iters, info=info, **options)
    (mdp.initial @ res.values).backward()
    return res.values.detach(), {
        "n_iters": res.n_iters,
        "converged": res.converged,
        "newton_steps": info.get("newton_steps"),
        "adjoint_iters": info.get("adjoint_iters"),
    }


def measure(
    mdp: TabularMDP,
    reward: torch.Tensor,
    name: str,
    *,
    budget: float,
    max_iters: int,
    reference: torch.Tensor | None,
) -> tuple[torch.Tensor, dict[str, Any]]:
    """Repeat solve + gradient within ``budget`` seconds, after a first call that compiles
    the kernels and builds the tables (not timed, unless it alone takes the budget: then it
    is the one measurement, building included)."""
    options = SOLVERS[name]
    start = time.perf_counter()
    values, stats = solve_and_gradient(mdp, reward, options, max_iters)
    first = time.perf_counter() - start
    times = [first] if first > budget else []  # (one call of its own: the time is in it)
    spent = time.perf_counter()
    while not times or (
        time.perf_counter() - spent < budget and len(times) < 200 and first < budget
    ):
        t = time.perf_counter()
        solve_and_gradient(mdp, reward, options, max_iters)
        times.append(time.perf_counter() - t)
    stats.update(
        solver=name,
        best_seconds=min(times),
        median_seconds=statistics.median(times),
        repeats=len(times),
    )
    if reference is not None:
        scale = max(1.0, float(reference.abs().max()))
        stats["max_relative_difference"] = float((values - reference).abs().max()) / scale
    return values, stats


def compare(
    label: dict[str, Any],
    mdp: TabularMDP,
    reward: torch.Tensor,
    solvers: list[str],
    *,
    budget: float,
    max_iters: int,
) -> list[dict[str, Any]]:
    rows = []
    reference = None
    for name in ["newton", *[s for s in solvers if s != "newton"]]:
        if name not in solvers:
            continue
        values, stats = measure(
            mdp, reward, name, budget=budget, max_iters=max_iters, reference=reference
        )
        reference = values if reference is None else reference
        rows.append({**label, **stats})
        print(
            f"| {' | '.join(str(v) for v in label.values())} | {name} | "
            f"{stats['best_seconds'] * 1e3:.3g} | {stats['median_seconds'] * 1e3:.3g} | "
            f"{stats['n_iters']} | {stats['converged']} | "
            f"{stats.get('max_relative_difference', 0):.1e} |",
            flush=True,
        )
    return rows


def header(columns: list[str]) -> None:
    cols = [*columns, "solver", "best ms", "median ms", "backups", "converged", "ΔV rel."]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))


def grid_mdp(side: int, discount: float) -> tuple[TabularMDP, torch.Tensor]:
    world = gridworld(side, slip=0.2, step_cost=0.01, discount=discount, macro_cells=1)
    return world.mdp, world.true_reward


def random_table(n: int, discount: float) -> tuple[TabularMDP, torch.Tensor]:
    world = random_mdp(
        n, 4, 5, discount=discount, features="gaussian", generator=torch.Generator().manual_seed(0)
    )
    return world.mdp, world.true_reward


def krylov_against_lu(mdp: TabularMDP) -> list[dict[str, Any]]:
    """One system of Newton's method, A = I − γP_π for the uniform policy, solved by the
    sparse LU Newton uses and by restarted GMRES (SciPy) with an incomplete-LU preconditioner
    (drop tolerance 1e-4, fill factor 10) to a relative residual of 1e-12. A random table
    skips the LU (it fills in to dense)."""
    import numpy as np
    import scipy.sparse as sparse
    import scipy.sparse.linalg as sparse_linalg

    n, n_actions, n_succ = mdp.next_state.shape
    pi = np.full(n * n_actions, 1 / n_actions)
    weight = (pi[:, None] * mdp.prob.numpy().reshape(-1, n_succ)).reshape(-1)
    rows = np.repeat(np.arange(n), n_actions * n_succ)
    matrix = sparse.identity(n, format="csc") - mdp.discount * sparse.csc_matrix(
        (weight, (rows, mdp.next_state.numpy().reshape(-1))), shape=(n, n)
    )
    b = np.ones(n)
    out = []
    methods = ["gmres+ilu"] if not local_table(mdp) else ["splu", "gmres+ilu"]
    for method in methods:
        start = time.perf_counter()
        iterations = 1
        if method == "splu":
            x = sparse_linalg.splu(matrix, permc_spec="MMD_AT_PLUS_A").solve(b)
        else:
            ilu = sparse_linalg.spilu(matrix, drop_tol=1e-4, fill_factor=10)
            counter = {"n": 0}

            def count(_: Any, counter: dict[str, int] = counter) -> None:
                counter["n"] += 1

            x, _ = sparse_linalg.gmres(
                matrix,
                b,
                M=sparse_linalg.LinearOperator((n, n), ilu.solve),
                rtol=1e-12,
                atol=0.0,
                restart=50,
                maxiter=2000,
                callback=count,
                callback_type="pr_norm",
            )
            iterations = counter["n"]
        seconds = time.perf_counter() - start
        residual = float(np.abs(matrix @ x - b).max())
        out.append(
            {"method": method, "seconds": seconds, "iterations": iterations, "residual": residual}
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--budget", type=float, default=2.0, help="seconds per entry")
    parser.add_argument(
        "--sections",
        default="bus,grid,crossover,sparse",
        help="bus,grid,crossover,sparse,large,large_newton,krylov",
    )
    parser.add_argument("--json", help="write the results here (updating its sections)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sections = args.sections.split(",")
    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} threads"
    )
    results: dict[str, Any] = {"threads": args.threads, "torch": torch.__version__}
    all_solvers = ["newton", "anderson", "sweeps"]
    if "bus" in sections:
        print("\nbus engine, 90 states, float64: solve + gradient")
        header(["γ"])
        results["bus"] = [
            row
            for discount in (0.99, 0.999, 0.9999)
            for row in compare(
                {"discount": discount},
                *bus_engine(discount),
                all_solvers,
                budget=args.budget,
                max_iters=1_000_000,
            )
        ]
    if "grid" in sections:
        print("\nslippery 100 × 100 gridworld, float64: solve + gradient")
        header(["γ"])
        results["grid"] = [
            row
            for discount in (0.999, 0.9999)
            for row in compare(
                {"discount": discount},
                *grid_mdp(100, discount),
                ["newton", "anderson"] + (["sweeps"] if discount < 0.9999 else []),
                budget=args.budget,
                max_iters=1_000_000,
            )
        ]
    if "crossover" in sections:
        print("\ndense Newton against Anderson: solve + gradient")
        header(["MDP", "S", "γ"])
        rows = []
        for kind, build in (("random", random_table), ("grid", None)):
            for n in (256, 1024, 2048):
                for discount in (0.9, 0.95, 0.99, 0.999):
                    if build is None:
                        side = round(n**0.5)
                        mdp, reward = grid_mdp(side, discount)
                    else:
                        mdp, reward = build(n, discount)
                    rows += compare(
                        {"mdp": kind, "n_states": mdp.n_states, "discount": discount},
                        mdp,
                        reward,
                        ["newton", "anderson"],
                        budget=args.budget,
                        max_iters=1_000_000,
                    )
        results["crossover"] = rows
    if {"sparse", "large", "large_newton"} & set(sections):
        print("\nsparse Newton against Anderson: solve + gradient")
        header(["MDP", "S", "γ"])
        both, newton_only = ["newton", "anderson"], ["newton"]
        # (Anderson where it takes minutes rather than hours; never a sparse LU of a random
        # table, which fills in to dense: see the crossover section.)
        cases: list[tuple[str, int, float, list[str], str]] = []
        if "sparse" in sections:
            cases += [("grid", 100, g, both, "sparse") for g in (0.99, 0.999, 0.9999)]
            cases += [("grid", 316, g, both, "sparse") for g in (0.99, 0.999)]
            cases += [("grid", 316, 0.9999, newton_only, "sparse")]
            cases += [("chain", 10_000, g, both, "sparse") for g in (0.99, 0.999, 0.9999)]
            cases += [("random", 10_000, g, ["anderson"], "sparse") for g in (0.99, 0.999, 0.9999)]
        if "large" in sections:
            cases += [("grid", 1000, g, both, "large") for g in (0.99, 0.999)]
        if "large_newton" in sections:
            cases += [("grid", 1000, g, newton_only, "large_newton") for g in (0.99, 0.999, 0.9999)]
        # (each section under its own key, so that a run of one keeps the others' rows)
        for section in ("sparse", "large", "large_newton"):
            if section in sections:
                results[section] = []
        for kind, size, discount, solvers, section in cases:
            build = {"grid": grid_mdp, "chain": bus_engine, "random": random_table}[kind]
            mdp, reward = build(size, discount) if kind != "chain" else build(discount, size)
            results[section] += compare(
                {"mdp": kind, "n_states": mdp.n_states, "discount": discount},
                mdp,
                reward,
                solvers,
                budget=args.budget,
                max_iters=1_000_000,
            )
    if "krylov" in sections:
        print("\none Newton system (I − γP_π)x = 1, uniform π: sparse LU against GMRES + ILU")
        print("| MDP | S | γ | method | seconds | iterations | residual |")
        print("|---|---|---|---|---|---|---|")
        rows = []
        for kind, size, discount in (
            ("grid", 100, 0.999),
            ("grid", 100, 0.9999),
            ("random", 10_000, 0.999),
        ):
            mdp, _ = grid_mdp(size, discount) if kind == "grid" else random_table(size, discount)
            for row in krylov_against_lu(mdp):
                rows.append({"mdp": kind, "n_states": mdp.n_states, "discount": discount, **row})
                print(
                    f"| {kind} | {mdp.n_states} | {discount} | {row['method']} | "
                    f"{row['seconds']:.3g} | {row['iterations']} | {row['residual']:.1e} |",
                    flush=True,
                )
        results["krylov"] = rows
    if args.json:  # (sections run now replace theirs in an existing file; others stay)
        path = Path(args.json)
        previous = json.loads(path.read_text()) if path.exists() else {}
        path.write_text(json.dumps({**previous, **results}, indent=1))


if __name__ == "__main__":
    main()
