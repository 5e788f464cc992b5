"""Objectworld (Levine, Popović & Koltun 2011, "Nonlinear inverse reinforcement learning with
Gaussian processes", as in Levine's reference code).

An N×N grid with coloured objects; the reward depends non-linearly on the distances to the
nearest objects of two outer colours, which makes it the standard test of deep MaxEnt.
"""

from __future__ import annotations

from functools import partial

import torch

from torch_irl.envs.grid import ACTION_NAMES, step_cells
from torch_irl.envs.world import World
from torch_irl.features import object_distance_features
from torch_irl.mdp import TabularMDP
from torch_irl.memory import check_memory

__all__ = ["objectworld"]


def objectworld(
    grid_size: int = 32,
    *,
    n_outer: int = 2,
    n_inner: int = 2,
    object_density: float = 0.05,
    move_prob: float = 0.7,
    discount: float = 0.9,
    horizon: int | None = None,
    discrete: bool = True,
    objects: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    dtype: torch.dtype = torch.float64,
) -> World:
    """An objectworld.

    Actions north, south, east, west, stay; the intended outcome happens with probability
    ``move_prob`` (0.7) and each of the other four outcomes with (1 − move_prob)/4 (0.075);
    a move off the grid stays. Each cell holds an object with probability
    ``object_density``, with an outer colour uniform over ``n_outer`` and an inner colour
    uniform over ``n_inner``. True reward, with d_c the Euclidean distance to the nearest
    object of outer colour c (colours 0 and 1 here, "colour 1 and 2" in the paper):
    +5 where d_0 < 3 and d_1 < 2; −10 where d_0 < 3 only; 0 elsewhere.

    Args:
        grid_size: N.
        n_outer, n_inner: C1 (≥ 2) and C2 colours.
        object_density: probability of an object in a cell.
        move_prob: probability of the intended outcome.
        discount, horizon: as :class:`TabularMDP`; the start distribution is uniform.
        discrete: default features are the indicators [d < k], k = 1..N−1 (else the
            continuous distances).
        objects: optional (M, 4) int64 rows (row, col, outer, inner) placing objects by hand;
            otherwise they are drawn with ``generator``.
        generator: the random source (a transfer world is the same call with another seed).
        dtype: float dtype.

    Returns:
        A :class:`World`; ``info`` has ``objects`` (M, 4), ``continuous_features`` and
        ``discrete_features``.
    """
    if grid_size < 2:
        raise ValueError(f"grid_size must be >= 2, got {grid_size}")
    if n_outer < 2:
        raise ValueError(f"n_outer must be >= 2 (the reward uses two outer colours), got {n_outer}")
    if n_inner < 1:
        raise ValueError(f"n_inner must be >= 1, got {n_inner}")
    if not 0.0 <= move_prob <= 1.0:
        raise ValueError(f"move_prob must lie in [0, 1], got {move_prob}")
    n = grid_size
    # Transitions (25 entries a cell), the discrete features and the cell-object distances.
    colours = n_outer + n_inner
    objects_expected = n * n * object_density if objects is None else objects.numel() / 4
    check_memory(
        n * n * (25 * (8 + dtype.itemsize) + (colours * n + objects_expected) * dtype.itemsize),
        f"an objectworld of {n}x{n} cells",
    )
    if objects is None:
        gen = generator if generator is not None else torch.Generator().manual_seed(0)
        has = torch.rand(n, n, generator=gen) < object_density
        rows, cols = has.nonzero(as_tuple=True)
        outer = torch.randint(n_outer, (rows.numel(),), generator=gen)
        inner = torch.randint(n_inner, (rows.numel(),), generator=gen)
        objects = torch.stack([rows, cols, outer, inner], dim=1)
    else:
        objects = objects.to(torch.int64).reshape(-1, 4)
        bad = (
            (objects[:, :2] < 0).any(1)
            | (objects[:, :2] >= n).any(1)
            | (objects[:, 2] < 0)
            | (objects[:, 2] >= n_outer)
            | (objects[:, 3] < 0)
            | (objects[:, 3] >= n_inner)
        )
        if bool(bad.any()):
            i = int(bad.nonzero()[0])
            raise ValueError(f"objects row {i} = {objects[i].tolist()} is out of range")

    cell_rows, cell_cols = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    cell_rows, cell_cols = cell_rows.reshape(-1), cell_cols.reshape(-1)
    coords = torch.stack([cell_rows, cell_cols], dim=1)
    r2, c2, ok = step_cells(cell_rows, cell_cols, n, n, torch.zeros(n, n, dtype=torch.bool))
    here = torch.arange(n * n)[:, None].expand(-1, 5)
    outcome = torch.where(ok, r2.clamp(0, n - 1) * n + c2.clamp(0, n - 1), here)
    n_actions = len(ACTION_NAMES)
    eye = torch.eye(n_actions, dtype=dtype)
    probs = move_prob * eye + (1 - move_prob) / (n_actions - 1) * (1 - eye)
    next_state = outcome[:, None, :].expand(-1, n_actions, -1).contiguous()
    prob = probs[None].expand(n * n, -1, -1).contiguous()
    initial = torch.full((n * n,), 1.0 / (n * n), dtype=dtype)
    mdp = TabularMDP(next_state, prob, initial, discount=discount, horizon=horizon)

    distances = partial(
        object_distance_features,
        coords,
        objects[:, :2],
        objects[:, 2],
        objects[:, 3],
        n_outer=n_outer,
        n_inner=n_inner,
        grid_size=n,
        dtype=dtype,
    )
    continuous, disc = distances(discrete=False), distances(discrete=True)
    near0, near1 = continuous[:, 0] < 3, continuous[:, 1] < 2
    reward = torch.where(near0 & near1, 5.0, torch.where(near0, -10.0, 0.0)).to(dtype)
    layout = [["."] * n for _ in range(n)]
    for row, col, out, _ in objects.tolist():
        layout[row][col] = str(out % 10)
    return World(
        name="objectworld",
        mdp=mdp,
        true_reward=reward,
        features=disc if discrete else continuous,
        coords=coords,
        layout=["".join(row) for row in layout],
        action_names=ACTION_NAMES,
        info={"objects": objects, "continuous_features": continuous, "discrete_features": disc},
    )
