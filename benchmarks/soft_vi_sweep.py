"""Time per sweep of soft value iteration (forward) and of its adjoint (backward) solve.

Random sparse MDPs with S states, A actions and K successors per pair (the layout of
``TabularMDP``). Prints a Markdown table; the numbers in docs/performance.md come from it.

    python benchmarks/soft_vi_sweep.py --sizes 10000 100000 1000000 --dtype float32
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import torch

from torch_irl import soft_value_iteration
from torch_irl.envs import random_mdp


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--actions", type=int, default=5)
    parser.add_argument("--successors", type=int, default=5)
    parser.add_argument("--sweeps", type=int, default=50)
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    print(
        f"torch {torch.__version__}, {platform.processor() or platform.machine()}, "
        f"{args.threads} threads, {args.dtype}, A={args.actions}, K={args.successors}"
    )
    print("| S | forward ms/sweep | backward ms/sweep | bytes read/sweep | GB/s (fwd) |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        mdp = random_mdp(n, args.actions, args.successors, features="gaussian", dtype=dtype).mdp
        reward = torch.randn(
            n, args.actions, dtype=dtype, generator=torch.Generator().manual_seed(1)
        )
        r = reward.clone().requires_grad_()
        # Warm up, then time a fixed number of sweeps (tol=0 never stops early).
        soft_value_iteration(mdp, reward, tol=0.0, max_iters=2)
        start = time.perf_counter()
        res = soft_value_iteration(mdp, r, tol=0.0, max_iters=args.sweeps)
        forward = (time.perf_counter() - start) / args.sweeps
        loss = mdp.initial @ res.values
        start = time.perf_counter()
        # The adjoint solve also runs max_iters sweeps at tol=0.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # tol=0 never converges
            loss.backward()
        backward = (time.perf_counter() - start) / args.sweeps
        itemsize = torch.finfo(dtype).bits // 8
        pairs = n * args.actions * args.successors
        traffic = pairs * (8 + itemsize)  # next_state (int64) + prob, once per sweep
        print(
            f"| {n:,} | {1e3 * forward:.2f} | {1e3 * backward:.2f} | "
            f"{traffic / 1e6:.0f} MB | {traffic / forward / 1e9:.2f} |"
        )


if __name__ == "__main__":
    main()
