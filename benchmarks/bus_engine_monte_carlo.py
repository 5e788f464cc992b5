"""Monte Carlo of the two-step NFXP estimator on Rust's bus engine: bias and coverage.

Panels of N buses × T months are simulated from Rust's group-4 estimates (θ₁ = 2.293,
RC = 10.075, p = (0.3919, 0.5953, 0.0128), β = 0.9999, 90 bins); on each, the mileage
increments are estimated (the first stage, ``estimate_increments``) and θ by maximum
likelihood (``MaximumLikelihoodIRL``, Newton's method through the soft fixed point). The
script reports the mean estimate against the truth, the spread of the estimates against
the mean standard error, and how often the 95% intervals cover the truth, for the Hessian,
BHHH, sandwich and clustered standard errors (the intervals ignore the first stage's
uncertainty, as Rust's partial likelihood does).

    python benchmarks/bus_engine_monte_carlo.py                 # 200 panels of 100 × 120
    python benchmarks/bus_engine_monte_carlo.py --panels 20     # a taste

Results go to docs/bus_engine_monte_carlo.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from torch_irl import soft_value_iteration
from torch_irl.data.simulate import simulate_panel
from torch_irl.envs import bus_engine
from torch_irl.envs.bus_engine import estimate_increments
from torch_irl.inference import METHODS, estimate_table
from torch_irl.rewards import LinearReward
from torch_irl.trainers.mle import MaximumLikelihoodIRL

ROOT = Path(__file__).resolve().parents[1]


def monte_carlo(n_panels: int, n_units: int, n_periods: int, seed: int = 0) -> dict:
    """Fit ``n_panels`` simulated panels; the per-panel estimates and standard errors."""
    world = bus_engine()
    truth = world.info["parameters"]
    policy = soft_value_iteration(world.mdp, world.true_reward).policy
    gen = torch.Generator().manual_seed(seed)
    rows = []
    for i in range(n_panels):
        panel = simulate_panel(
            world.mdp, policy, n_units=n_units, n_periods=n_periods, generator=gen
        )
        start = time.perf_counter()
        first = estimate_increments(panel, discount=world.mdp.discount)
        result = MaximumLikelihoodIRL(
            first.mdp,
            world.features,
            LinearReward(2),
            panel,
            parameter_names=world.info["parameter_names"],
        ).fit()
        seconds = time.perf_counter() - start
        row = {
            "panel": i,
            "converged": result.converged,
            "seconds": seconds,
            "estimate": result.theta.tolist(),
            "increments": first.increments.tolist(),
        }
        for method in METHODS:
            table = estimate_table(result, method=method)
            row[method] = None if table.std_errors is None else table.std_errors.tolist()
        rows.append(row)
        print(json.dumps(row), flush=True)
    return {"truth": truth.tolist(), "n_units": n_units, "n_periods": n_periods, "panels": rows}


def summary(study: dict) -> dict:
    """Mean, bias, spread, mean standard error and 95% coverage per parameter and method."""
    truth = np.array(study["truth"])
    est = np.array([r["estimate"] for r in study["panels"]])
    out = {
        "n_panels": len(est),
        "converged": sum(r["converged"] for r in study["panels"]),
        "mean": est.mean(0).tolist(),
        "relative_bias": ((est.mean(0) - truth) / truth).tolist(),
        "spread": est.std(0, ddof=1).tolist(),
        "median_seconds": float(np.median([r["seconds"] for r in study["panels"]])),
    }
    for method in METHODS:
        ses = [r[method] for r in study["panels"] if r[method] is not None]
        se = np.array(ses)
        ok = [r for r in study["panels"] if r[method] is not None]
        e = np.array([r["estimate"] for r in ok])
        cover = np.abs(e - truth) <= 1.959963984540054 * se
        out[method] = {"mean_std_error": se.mean(0).tolist(), "coverage": cover.mean(0).tolist()}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--panels", type=int, default=200)
    parser.add_argument("--units", type=int, default=100)
    parser.add_argument("--periods", type=int, default=120)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "bus_engine_monte_carlo.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    study = monte_carlo(args.panels, args.units, args.periods, args.seed)
    result = summary(study)
    args.out.write_text(json.dumps({"summary": result, **study}, indent=1) + "\n")
    names = ("theta_1", "RC")
    print(
        f"{result['n_panels']} panels, {result['converged']} converged, "
        f"{result['median_seconds']:.3f} s a fit (median)"
    )
    for k, name in enumerate(names):
        line = (
            f"{name}: truth {study['truth'][k]:.4g}, mean {result['mean'][k]:.4g} "
            f"({100 * result['relative_bias'][k]:+.2f}%), spread {result['spread'][k]:.4g}"
        )
        for method in METHODS:
            m = result[method]
            line += (
                f"; {method} se {m['mean_std_error'][k]:.4g} coverage {100 * m['coverage'][k]:.1f}%"
            )
        print(line)


if __name__ == "__main__":
    main()
