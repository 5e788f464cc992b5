"""Random sparse MDPs for tests and benchmarks."""

from __future__ import annotations

from typing import Literal

import torch

from torch_irl.envs.world import World
from torch_irl.features import one_hot_features
from torch_irl.mdp import TabularMDP
from torch_irl.memory import check_memory

__all__ = ["random_mdp"]


def random_mdp(
    n_states: int,
    n_actions: int,
    branching: int,
    *,
    discount: float = 0.9,
    horizon: int | None = None,
    features: Literal["one_hot", "gaussian"] = "one_hot",
    n_features: int = 8,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> World:
    """A random MDP: each (s, a) has ``branching`` successors drawn uniformly (with
    replacement, merged) and Dirichlet(1) probabilities; the start distribution is uniform.

    Args:
        n_states, n_actions, branching: S, A, K (each ≥ 1).
        discount, horizon: as :class:`TabularMDP`.
        features: ``one_hot`` (S, S) features with a standard normal (S,) true reward (a
            tabular problem; S² memory), or ``gaussian`` (S, n_features) standard normal
            features with a true reward linear in them, r = φθ with θ ~ N(0, 1/F) (for large
            S).
        n_features: F of the ``gaussian`` features.
        generator: the random source (default seed 0).
        dtype: float dtype.
    """
    for name, value in (
        ("n_states", n_states),
        ("n_actions", n_actions),
        ("branching", branching),
        ("n_features", n_features),
    ):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if features not in ("one_hot", "gaussian"):
        raise ValueError(f"features must be 'one_hot' or 'gaussian', got {features!r}")
    check_memory(
        n_states * n_actions * branching * (8 + 8 + dtype.itemsize)
        + n_states * (n_states if features == "one_hot" else n_features) * dtype.itemsize,
        f"a random MDP of {n_states} states with {features} features",
    )
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    next_state = torch.randint(n_states, (n_states, n_actions, branching), generator=gen)
    # Exponential(1) weights, drawn in float64 (a float32 uniform can be exactly 0).
    u = torch.rand(n_states, n_actions, branching, generator=gen, dtype=torch.float64)
    weights = -torch.log1p(-u)
    prob = (weights / weights.sum(-1, keepdim=True)).to(dtype)
    initial = torch.full((n_states,), 1.0 / n_states, dtype=dtype)
    mdp = TabularMDP(next_state, prob, initial, discount=discount, horizon=horizon)
    if features == "one_hot":
        phi = one_hot_features(n_states, dtype=dtype)
        reward = torch.randn(n_states, generator=gen, dtype=dtype)
    else:
        phi = torch.randn(n_states, n_features, generator=gen, dtype=dtype)
        theta = torch.randn(n_features, generator=gen, dtype=dtype) / n_features**0.5
        reward = phi @ theta
    return World(name="random", mdp=mdp, true_reward=reward, features=phi)
