"""Time per sweep of soft value iteration (forward) and of its adjoint (visitation) solve,
against the time to read the transition table once.

Two MDPs of 10⁶ states (by default): a random sparse MDP (`random_mdp(S, 4, 5)`: 4 actions,
5 successors drawn uniformly over all states, the worst case for the caches) and a slippery
1000 × 1000 gridworld (5 actions, 5 successors among the neighbours). For each, one sweep
of the compiled kernels (`torch_irl.ops.compiled`) and of the plain torch reference
(`torch_irl.ops.reference`, under `ops.backend("reference")`) is timed (the median of
--repeats), next to the minimal traffic: an int32 successor index and a probability per
entry, read once at the bandwidth measured in the same run (the median time of `torch.sum`
over an array of that many bytes). A third time is the sparse product E[V(s')] alone, as
a plain parallel Numba loop over the table's rows (int32 successors, each entry read once,
nothing else computed): what the reads of a forward sweep cost by rows on the machine at
hand (the kernels' blocked layout of the random table may read faster or slower). Prints a
Markdown table and writes JSON.

    python benchmarks/soft_vi_sweep.py --json sweep.json
"""

from __future__ import annotations

import argparse
import json
import platform
from typing import Any

import numba
import numpy as np
import torch
from timing import median_seconds

from torch_irl import ops
from torch_irl.envs import gridworld, random_mdp
from torch_irl.mdp import TabularMDP


def read_seconds(n_bytes: int, repeats: int) -> float:
    """Time to read n_bytes once (torch.sum over a float32 array of that size)."""
    x = torch.ones(n_bytes // 4, dtype=torch.float32)
    return median_seconds(lambda: x.sum(), repeats)


@numba.njit(parallel=True, cache=True)
def _rows_product(next_state: Any, prob: Any, v: Any, out: Any) -> None:
    for i in numba.prange(next_state.shape[0]):
        acc = prob.dtype.type(0.0)
        for k in range(next_state.shape[1]):
            acc += prob[i, k] * v[next_state[i, k]]
        out[i] = acc


def gather_floor_seconds(mdp: TabularMDP, repeats: int) -> float:
    """Time of E[V(s')] alone by rows: a plain Numba loop over the (S·A, K) table."""
    pairs = mdp.n_states * mdp.n_actions
    next_state = np.ascontiguousarray(mdp.next_state.reshape(pairs, -1).numpy(), dtype=np.int32)
    prob = np.ascontiguousarray(mdp.prob.reshape(pairs, -1).numpy())
    v = np.random.default_rng(1).standard_normal(mdp.n_states).astype(prob.dtype)
    out = np.empty(pairs, dtype=prob.dtype)
    _rows_product(next_state, prob, v, out)  # compile, and a first touch of out
    return median_seconds(lambda: _rows_product(next_state, prob, v, out), repeats)


def sweeps(mdp: TabularMDP, repeats: int) -> tuple[float, float]:
    gen = torch.Generator().manual_seed(1)
    reward = torch.randn(mdp.n_states, mdp.n_actions, generator=gen, dtype=mdp.dtype)
    values = torch.zeros(mdp.n_states, dtype=mdp.dtype)
    policy = torch.softmax(reward, -1)
    operator = ops.occupancy_operator(mdp, policy)
    # Output buffers reused across sweeps, as the planners use them.
    out, out_adjoint = torch.empty_like(values), torch.empty_like(values)
    forward = median_seconds(lambda: ops.soft_sweep(mdp, reward, values, 1.0, out=out), repeats)
    adjoint = median_seconds(lambda: operator(mdp.initial, mdp.initial, out=out_adjoint), repeats)
    return forward, adjoint


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--states", type=int, default=1_000_000, help="S (a square grid)")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))  # (the product)
    side = round(args.states**0.5)
    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} threads"
    )
    print(
        "| MDP | dtype | entries | minimal bytes | read ms | product alone ms (× read) | "
        "kernel fwd ms (× read) | kernel adjoint ms (× read) | torch fwd ms | "
        "torch adjoint ms |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for dtype in (torch.float32, torch.float64):
        worlds = {
            "random, A=4, K=5": lambda dt=dtype: (
                random_mdp(args.states, 4, 5, features="gaussian", dtype=dt).mdp
            ),
            f"gridworld {side}², A=5, K=5": lambda dt=dtype: (
                gridworld(side, slip=0.2, discount=0.95, macro_cells=1, dtype=dt).mdp
            ),
        }
        for name, build in worlds.items():
            mdp = build()
            entries = mdp.next_state.numel()
            n_bytes = entries * (4 + dtype.itemsize)
            read = read_seconds(n_bytes, args.repeats)
            floor = gather_floor_seconds(mdp, args.repeats)
            fwd, adj = sweeps(mdp, args.repeats)
            with ops.backend("reference"):
                ref_fwd, ref_adj = sweeps(mdp, max(3, args.repeats // 3))
            row = {
                "mdp": name,
                "dtype": str(dtype).removeprefix("torch."),
                "entries": entries,
                "minimal_bytes": n_bytes,
                "read_ms": 1e3 * read,
                "read_gb_per_s": n_bytes / read / 1e9,
                "product_alone_ms": 1e3 * floor,
                "kernel_forward_ms": 1e3 * fwd,
                "kernel_adjoint_ms": 1e3 * adj,
                "torch_forward_ms": 1e3 * ref_fwd,
                "torch_adjoint_ms": 1e3 * ref_adj,
            }
            rows.append(row)
            print(
                f"| {name} | {row['dtype']} | {entries / 1e6:.0f} M | {n_bytes / 1e6:.0f} MB | "
                f"{row['read_ms']:.1f} ({row['read_gb_per_s']:.0f} GB/s) | "
                f"{row['product_alone_ms']:.1f} ({floor / read:.1f}×) | "
                f"{row['kernel_forward_ms']:.1f} ({fwd / read:.1f}×) | "
                f"{row['kernel_adjoint_ms']:.1f} ({adj / read:.1f}×) | "
                f"{row['torch_forward_ms']:.0f} | {row['torch_adjoint_ms']:.0f} |",
                flush=True,
            )
            del mdp
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"threads": args.threads, "torch": torch.__version__, "rows": rows}, f)


if __name__ == "__main__":
    main()
