"""A slippery gridworld with walls, goal cells and start cells, from a size or an ASCII map."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torch_irl.envs.grid import ACTION_NAMES, check_layout, step_cells
from torch_irl.envs.world import World, check_finite
from torch_irl.features import macro_cell_features, one_hot_features
from torch_irl.mdp import TabularMDP
from torch_irl.memory import check_memory

__all__ = ["GRID_CHARS", "gridworld"]

#: Map characters: free cell, wall, goal (terminal) cell, start cell.
GRID_CHARS = ".#GS"


def gridworld(
    size: int | tuple[int, int] | None = None,
    *,
    layout: Sequence[str] | None = None,
    slip: float = 0.0,
    goal_reward: float = 1.0,
    step_cost: float = 0.0,
    cell_rewards: torch.Tensor | None = None,
    goal_terminal: bool = True,
    goal_absorbing: bool = False,
    discount: float = 0.9,
    horizon: int | None = None,
    macro_cells: int | None = None,
    macro_rewards: Sequence[float] | None = None,
    stay: bool = True,
    goal_distance: bool = False,
    goal_entry: bool = False,
    dtype: torch.dtype = torch.float64,
) -> World:
    """A gridworld with actions north, south, east, west and (unless ``stay`` is false) stay.

    The intended move succeeds with probability 1 − ``slip``; otherwise one of the other
    moves happens, uniformly (``slip``/(A − 1) each). A move into a wall or off the grid keeps the
    agent in place. States are the non-wall cells in row-major order.

    Args:
        size: n or (rows, cols) for an open grid whose bottom-right cell is the goal; give
            either ``size`` or ``layout``.
        layout: ASCII map, row 0 (north) first: ``.`` free, ``#`` wall, ``G`` goal, ``S``
            start. The start distribution is uniform over ``S`` cells, or over all non-goal
            cells when there are none.
        slip: probability that the intended move is replaced by another.
        goal_reward: reward for a move that enters a goal cell (expected over the slip).
        step_cost: cost of every decision: r(s, a) = goal_reward·P(enter goal | s, a) −
            step_cost.
        cell_rewards: optional (rows, cols) reward per cell, given to every decision taken
            in that cell (a state reward); replaces ``goal_reward`` and ``step_cost``.
        goal_terminal: goal cells are terminal (absorbing) states.
        goal_absorbing: goal cells trap the agent (every action stays) without being
            terminal, so that they keep earning their reward: Ng & Russell's "absorbing"
            goal square. Needs ``goal_terminal`` false.
        discount, horizon: as :class:`TabularMDP`.
        macro_cells: None for one-hot state features (S of them); m for m² macro-cell
            indicators instead (Abbeel & Ng 2004): the grid cut into m × m blocks of nearly
            equal size, feature i = 1 in the cells of block i. Large grids need them: one-hot
            features take S² entries.
        macro_rewards: with ``macro_cells``, the m² weights of a reward linear in the
            macro-cell features (Abbeel & Ng's true reward), r(s) = w[block of s]; replaces
            ``goal_reward``, ``step_cost`` and ``cell_rewards``.
        stay: offer the action "stay"; without it the four compass moves are the actions
            (Ng & Russell 2000, Abbeel & Ng 2004). Their "wind" w, a move in a uniformly
            random one of the four directions with probability w, is ``slip`` = 3w/4.
        goal_distance: one feature instead of one-hot ones: the fewest moves from the cell
            to a goal cell (walls respected) over the largest such number, in [0, 1] (1 where
            no goal can be reached), so that a reward of the features follows a moved goal.
        goal_entry: two state-action features instead of one-hot ones, φ(s, a) =
            [P(enter a goal cell | s, a), 1], (S, A, 2), from the world's own slip and goal
            cells: the default reward is their linear map with weights (goal_reward,
            −step_cost), so that a linear reward of them can be the true one, and follows a
            changed slip or a moved goal. The constant column matters only through terminal
            states or a horizon; ``features.normalize`` would zero it.
        dtype: float dtype of the MDP.

    Returns:
        A :class:`World` with its state features, ``coords`` (S, 2) and ``layout``.

    Raises:
        ValueError: both or neither of ``size`` and ``layout``, a bad map (the character, row
            and column are named), a slip outside [0, 1], a reward that is not finite
            (``goal_reward``, ``step_cost``, an entry of ``cell_rewards`` or
            ``macro_rewards``), ``cell_rewards`` of the wrong shape, ``macro_cells`` outside
            [1, min(rows, cols)], or more than one of ``macro_cells``, ``goal_distance`` and
            ``goal_entry``.
    """
    if (size is None) == (layout is None):
        raise ValueError("give exactly one of size and layout")
    chosen = [
        name
        for name, given in (
            ("macro_cells", macro_cells is not None),
            ("goal_distance", goal_distance),
            ("goal_entry", goal_entry),
        )
        if given
    ]
    if len(chosen) > 1:
        raise ValueError(
            f"give at most one feature map of the gridworld, got {' and '.join(chosen)}"
        )
    # Feature entries a cell, for the memory check (None: one-hot, one a state).
    sizes = {"macro_cells": (macro_cells or 0) ** 2, "goal_distance": 1, "goal_entry": 10}
    per_cell = sizes[chosen[0]] if chosen else None
    if layout is None:
        assert size is not None
        n_rows, n_cols = (size, size) if isinstance(size, int) else size
        if n_rows < 1 or n_cols < 1:
            raise ValueError(f"size must be positive, got {size}")
        _check_size(n_rows * n_cols, dtype, per_cell)
        rows_text = ["." * n_cols for _ in range(n_rows)]
        rows_text[-1] = rows_text[-1][:-1] + "G"
        layout = rows_text
    layout = list(layout)
    n_rows, n_cols = check_layout(layout, GRID_CHARS, what="gridworld")
    _check_size(n_rows * n_cols, dtype, per_cell)
    if macro_cells is not None and not 1 <= macro_cells <= min(n_rows, n_cols):
        raise ValueError(
            f"macro_cells must lie in [1, {min(n_rows, n_cols)}] (the grid is {n_rows} × "
            f"{n_cols}), got {macro_cells}"
        )
    if not 0.0 <= slip <= 1.0:
        raise ValueError(f"slip must lie in [0, 1], got {slip}")
    check_finite(goal_reward=goal_reward, step_cost=step_cost)
    if macro_rewards is not None:
        check_finite(**{f"macro_rewards[{i}]": float(w) for i, w in enumerate(macro_rewards)})
    if goal_absorbing and goal_terminal:
        raise ValueError("goal_absorbing needs goal_terminal false (a terminal goal ends there)")
    # The map as an (rows, cols) array of character codes (check_layout made it rectangular).
    chars = torch.frombuffer(bytearray("".join(layout), "ascii"), dtype=torch.uint8)
    chars = chars.reshape(n_rows, n_cols)
    wall = chars == ord("#")
    cell_rows, cell_cols = (~wall).nonzero(as_tuple=True)
    if cell_rows.numel() == 0:
        raise ValueError("gridworld layout has no free cell")
    index = torch.full((n_rows, n_cols), -1, dtype=torch.int64)
    index[cell_rows, cell_cols] = torch.arange(cell_rows.numel())
    kind = chars[cell_rows, cell_cols]
    goal = kind == ord("G")
    start = kind == ord("S")

    n_states, n_actions = cell_rows.numel(), len(ACTION_NAMES) - (0 if stay else 1)
    r2, c2, ok = (x[:, :n_actions] for x in step_cells(cell_rows, cell_cols, n_rows, n_cols, wall))
    here = torch.arange(n_states)[:, None].expand(-1, n_actions)
    outcome = torch.where(ok, index[r2.clamp(0, n_rows - 1), c2.clamp(0, n_cols - 1)], here)
    if goal_absorbing:
        outcome = torch.where(goal[:, None], here, outcome)
    # prob[s, a, m]: the outcome of move m when action a is intended.
    eye = torch.eye(n_actions, dtype=dtype)
    move_prob = (1 - slip) * eye + slip / (n_actions - 1) * (1 - eye)
    next_state = outcome[:, None, :].expand(n_states, n_actions, n_actions).contiguous()
    prob = move_prob[None].expand(n_states, -1, -1).contiguous()

    # P(enter a goal cell | s, a): the default reward's, and goal_entry's first feature.
    enters_goal = (prob * goal[next_state].to(dtype)).sum(-1)
    if goal_distance:
        features = _goal_distance(outcome, goal, dtype)[:, None]
    elif goal_entry:
        features = torch.stack([enters_goal, torch.ones_like(enters_goal)], dim=-1)
    elif macro_cells is None:
        features = one_hot_features(n_states, dtype=dtype)
    else:
        features = macro_cell_features(cell_rows, cell_cols, n_rows, n_cols, macro_cells, dtype)
    if macro_rewards is not None:
        if macro_cells is None or len(macro_rewards) != macro_cells**2:
            raise ValueError(
                f"macro_rewards needs macro_cells and one weight per macro cell "
                f"({'macro_cells is not set' if macro_cells is None else macro_cells**2}), got "
                f"{len(macro_rewards)}"
            )
        if cell_rewards is not None:
            raise ValueError("give cell_rewards or macro_rewards, not both")
        reward = features @ torch.tensor(list(macro_rewards), dtype=dtype)
    elif cell_rewards is not None:
        if tuple(cell_rewards.shape) != (n_rows, n_cols):
            raise ValueError(
                f"cell_rewards must have shape (rows, cols) = ({n_rows}, {n_cols}), "
                f"got {tuple(cell_rewards.shape)}"
            )
        bad = ~torch.isfinite(cell_rewards)
        if bool(bad.any()):
            r, c = (int(i) for i in bad.nonzero()[0])
            raise ValueError(f"cell_rewards[{r}, {c}] is not finite: {float(cell_rewards[r, c])}")
        reward = cell_rewards.to(dtype)[cell_rows, cell_cols]
    else:
        reward = goal_reward * enters_goal - step_cost
    terminal = goal if goal_terminal else torch.zeros_like(goal)
    starts = start if bool(start.any()) else ~terminal
    if not bool(starts.any()):
        raise ValueError("gridworld layout has no cell to start from (every free cell is a goal)")
    initial = starts.to(dtype) / starts.sum()
    mdp = TabularMDP(
        next_state, prob, initial, discount=discount, horizon=horizon, terminal=terminal
    )
    return World(
        name="gridworld",
        mdp=mdp,
        true_reward=reward,
        features=features,
        coords=torch.stack([cell_rows, cell_cols], dim=1),
        layout=layout,
        action_names=ACTION_NAMES[:n_actions],
        info={"goal": goal, "start": start},
    )


def _check_size(n_cells: int, dtype: torch.dtype, per_cell: int | None) -> None:
    """The transition table (25 entries a cell) and the features (``per_cell`` entries a
    cell; None: one-hot, S² in all) must fit."""
    table = n_cells * 25 * (8 + dtype.itemsize)
    n_features = n_cells if per_cell is None else per_cell
    check_memory(table + n_cells * n_features * dtype.itemsize, f"a gridworld of {n_cells} cells")


def _goal_distance(outcome: torch.Tensor, goal: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """(S,) fewest moves to a goal cell over the largest finite such number (1 where none
    is reachable; 0 on goals), by relaxing d(s) ← min(d(s), 1 + min_a d(outcome[s, a]))."""
    inf = outcome.shape[0] + 1
    d = torch.where(goal, 0, inf)
    while True:
        nearer = torch.minimum(d, 1 + d[outcome].amin(-1))
        if torch.equal(nearer, d):
            break
        d = nearer
    reached = d < inf
    largest = int(d[reached].max()) if bool(reached.any()) else 0
    return torch.where(reached, d.to(dtype) / max(largest, 1), torch.ones((), dtype=dtype))
