"""Random sparse MDPs for tests and benchmarks."""

from __future__ import annotations

import torch

from torch_irl.envs.world import World
from torch_irl.features import one_hot_features
from torch_irl.mdp import TabularMDP

__all__ = ["random_mdp"]


def random_mdp(
    n_states: int,
    n_actions: int,
    branching: int,
    *,
    discount: float = 0.9,
    horizon: int | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> World:
    """A random MDP: each (s, a) has ``branching`` successors drawn uniformly (with
    replacement, merged) and Dirichlet(1) probabilities; the start distribution is uniform,
    the true reward a standard normal (S,) tensor, the features one-hot.

    Args:
        n_states, n_actions, branching: S, A, K (each ≥ 1).
        discount, horizon: as :class:`TabularMDP`.
        generator: the random source (default seed 0).
        dtype: float dtype.
    """
    for name, value in (("n_states", n_states), ("n_actions", n_actions), ("branching", branching)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    next_state = torch.randint(n_states, (n_states, n_actions, branching), generator=gen)
    # Exponential(1) weights, drawn in float64 (a float32 uniform can be exactly 0).
    u = torch.rand(n_states, n_actions, branching, generator=gen, dtype=torch.float64)
    weights = -torch.log1p(-u)
    prob = (weights / weights.sum(-1, keepdim=True)).to(dtype)
    initial = torch.full((n_states,), 1.0 / n_states, dtype=dtype)
    mdp = TabularMDP(next_state, prob, initial, discount=discount, horizon=horizon)
    reward = torch.randn(n_states, generator=gen, dtype=dtype)
    return World(
        name="random",
        mdp=mdp,
        true_reward=reward,
        features=one_hot_features(n_states, dtype=dtype),
    )
