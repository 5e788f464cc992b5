"""Shared test helpers: convert the oracles' dense MDPs into torch_irl MDPs."""

from __future__ import annotations

import numpy as np
import torch
from oracles import DenseMDP

from torch_irl import TabularMDP


def to_tabular(m: DenseMDP, *, horizon: int | None = None, dtype=torch.float64) -> TabularMDP:
    return TabularMDP.from_dense(
        torch.tensor(m.P, dtype=dtype),
        torch.tensor(m.p0, dtype=dtype),
        discount=m.gamma,
        horizon=horizon,
        terminal=torch.tensor(m.terminal),
        allowed=torch.tensor(m.allowed),
    )


def as_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().numpy()


def dense_of(mdp: TabularMDP, reward: torch.Tensor) -> DenseMDP:
    """The oracles' dense view of a torch_irl MDP and an (S,) or (S, A) reward."""
    r = reward if reward.ndim == 2 else reward[:, None].expand(-1, mdp.n_actions)
    return DenseMDP(
        as_numpy(mdp.to_dense()),
        as_numpy(r),
        as_numpy(mdp.initial),
        mdp.discount,
        as_numpy(mdp.terminal),
        as_numpy(mdp.allowed),
    )
