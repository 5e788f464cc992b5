"""The drone-delivery world of the EC503 case study ("Learning policies for Markov decision
processes from data"), following that project's code.

A drone flies from a random cell to a pick-up station, collects a package, and delivers it
at a drop-off station, in wind, among trees and shooters: a stochastic shortest path.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from torch_irl.envs.grid import check_layout, step_cells
from torch_irl.envs.world import World, check_finite
from torch_irl.mdp import TabularMDP
from torch_irl.planning import proper_policy

__all__ = ["DRONE_ACTIONS", "DRONE_CHARS", "drone_world"]

#: Map characters: free, tree, shooter, pick-up, drop-off, base.
DRONE_CHARS = ".TSPDB"
#: The drone's actions (the grid actions, "stay" being hover).
DRONE_ACTIONS = ("north", "south", "east", "west", "hover")


def _generate(
    n_rows: int, n_cols: int, n_trees: int, n_shooters: int, gen: torch.Generator
) -> list[str]:
    needed = n_trees + n_shooters + 3
    if needed > n_rows * n_cols:
        raise ValueError(f"{needed} objects do not fit a {n_rows}x{n_cols} map")
    cells = torch.randperm(n_rows * n_cols, generator=gen)[:needed].tolist()
    grid = [["."] * n_cols for _ in range(n_rows)]
    marks = ["T"] * n_trees + ["S"] * n_shooters + ["P", "D", "B"]
    for cell, mark in zip(cells, marks, strict=True):
        grid[cell // n_cols][cell % n_cols] = mark
    return ["".join(row) for row in grid]


def drone_world(
    shape: tuple[int, int] = (15, 20),
    *,
    layout: Sequence[str] | None = None,
    n_trees: int = 20,
    n_shooters: int = 3,
    wind: float = 0.1,
    shooter_range: int = 2,
    shooter_strength: float = 0.2,
    step_cost: float = 1.0,
    crash_cost: float = 10.0,
    generator: torch.Generator | None = None,
    max_redraws: int = 1000,
    dtype: torch.dtype = torch.float64,
) -> World:
    """The drone-delivery stochastic shortest path (γ = 1).

    States are (row, col, carrying) for every non-tree cell, index 2·cell + carrying, so
    S = 2 × free cells. Actions north, south, east, west, hover; a move into a tree or off the
    map is not allowed, hover always is. After the intended move, wind (probability ``wind``)
    pushes the drone one more cell in one of the 4 directions uniformly; blown into a tree or
    off the map it crashes. Then every shooter within Manhattan distance d ≤ ``shooter_range``
    of the drone's cell hits independently with probability ``shooter_strength``/(d + 1). A
    crash or a hit sends the drone to the base without the package. Reaching the pick-up cell
    without the package loads it in the same step. (drop-off, carrying) is terminal. A step
    costs ``step_cost``, or ``crash_cost`` if it ends in a crash or a hit, so
    r(s, a) = −E[cost].

    Args:
        shape: (rows, cols) of a generated map.
        layout: ASCII map instead (row 0 first): ``.`` free, ``T`` tree, ``S`` shooter, ``P``
            pick-up, ``D`` drop-off, ``B`` base (one each of P, D, B).
        n_trees, n_shooters: objects of a generated map, placed at distinct cells with P, D, B.
        wind, shooter_range, shooter_strength, step_cost, crash_cost: the dynamics and costs.
        generator: random source of a generated map (default seed 0). A map from which the
            drop-off cannot be reached from every state is redrawn (the original project did
            no such check).
        max_redraws: most redraws of a generated map.
        dtype: float dtype.

    Returns:
        A :class:`World` with (S, A) ``true_reward``, features documented in
        ``docs/worlds/drone.md``, ``coords`` (S, 3) and ``layout``; ``info`` has the station
        cells, the per-(s, a) ``failure`` probability (crash or hit), the ``failure_state``
        a failure lands in, and ``landmarks`` (the pick-up state).

    Raises:
        ValueError: a bad map (unknown character with row and column, not exactly one P, D
            and B), a given map where some state cannot reach the drop-off, or a cost that is
            not finite.
    """
    if layout is not None:
        return _build(
            list(layout), wind, shooter_range, shooter_strength, step_cost, crash_cost, dtype
        )
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    for _ in range(max_redraws):
        drawn = _generate(shape[0], shape[1], n_trees, n_shooters, gen)
        try:
            return _build(
                drawn, wind, shooter_range, shooter_strength, step_cost, crash_cost, dtype
            )
        except _Unreachable:
            continue
    raise ValueError(f"no map with a reachable drop-off in {max_redraws} draws")


class _Unreachable(ValueError):
    pass


def _build(
    layout: list[str],
    wind: float,
    shooter_range: int,
    shooter_strength: float,
    step_cost: float,
    crash_cost: float,
    dtype: torch.dtype,
) -> World:
    n_rows, n_cols = check_layout(layout, DRONE_CHARS, what="drone")
    for mark, name in (("P", "pick-up"), ("D", "drop-off"), ("B", "base")):
        count = sum(row.count(mark) for row in layout)
        if count != 1:
            raise ValueError(f"drone layout needs exactly one {name} {mark!r}, found {count}")
    if not 0.0 <= wind <= 1.0:
        raise ValueError(f"wind must lie in [0, 1], got {wind}")
    if not 0.0 <= shooter_strength <= 1.0:
        raise ValueError(f"shooter_strength must lie in [0, 1], got {shooter_strength}")
    check_finite(step_cost=step_cost, crash_cost=crash_cost)

    def find(mark: str) -> list[tuple[int, int]]:
        return [(r, c) for r, row in enumerate(layout) for c, ch in enumerate(row) if ch == mark]

    tree = torch.tensor([[ch == "T" for ch in row] for row in layout])
    rows, cols = (~tree).nonzero(as_tuple=True)
    n_cells = rows.numel()
    cell = torch.full((n_rows, n_cols), -1, dtype=torch.int64)
    cell[rows, cols] = torch.arange(n_cells)
    pickup, dropoff, base = (int(cell[find(m)[0]]) for m in "PDB")

    # Probability of being hit in each cell: 1 − Π over shooters in range of (1 − p(d)).
    survive = torch.ones(n_cells, dtype=dtype)
    for sr, sc in find("S"):
        d = (rows - sr).abs() + (cols - sc).abs()
        p = torch.where(d <= shooter_range, shooter_strength / (d + 1).to(dtype), 0.0)
        survive = survive * (1 - p.to(dtype))
    hit = 1 - survive

    r1, c1, allowed_cells = step_cells(rows, cols, n_rows, n_cols, tree)
    allowed_cells[:, 4] = True  # hover
    target = cell[r1.clamp(0, n_rows - 1), c1.clamp(0, n_cols - 1)]
    target = torch.where(allowed_cells, target, torch.arange(n_cells)[:, None])  # (C, A)
    # Wind outcomes from each target cell: none, or one of the four moves (crash if blocked).
    tr, tc = rows[target], cols[target]  # (C, A)
    flat_r, flat_c = tr.reshape(-1), tc.reshape(-1)
    r2, c2, ok2 = step_cells(flat_r, flat_c, n_rows, n_cols, tree)  # (C·A, 5)
    blown = cell[r2.clamp(0, n_rows - 1), c2.clamp(0, n_cols - 1)]
    blown = torch.where(ok2, blown, -1)[:, :4].reshape(n_cells, 5, 4)
    end_cell = torch.cat([target[..., None], blown], dim=-1)  # (C, A, 5); −1 = crash
    end_prob = torch.cat(
        [
            torch.full((n_cells, 5, 1), 1 - wind, dtype=dtype),
            torch.full((n_cells, 5, 4), wind / 4, dtype=dtype),
        ],
        dim=-1,
    )
    crashed = end_cell < 0
    safe_cell = end_cell.clamp(min=0)
    arrive = torch.where(crashed, 0.0, end_prob * (1 - hit[safe_cell]))  # (C, A, 5)
    failure = (1 - arrive.sum(-1)).clamp(min=0.0)  # crash or hit, (C, A); no rounding below 0

    n_states, n_actions = 2 * n_cells, len(DRONE_ACTIONS)
    next_state = torch.zeros(n_cells, 2, n_actions, 6, dtype=torch.int64)
    prob = torch.zeros(n_cells, 2, n_actions, 6, dtype=dtype)
    for carrying in (0, 1):
        loaded = torch.full_like(safe_cell, carrying) | (safe_cell == pickup).to(torch.int64)
        next_state[:, carrying, :, :5] = 2 * safe_cell + loaded
        prob[:, carrying, :, :5] = arrive
        next_state[:, carrying, :, 5] = 2 * base
        prob[:, carrying, :, 5] = failure
    allowed = allowed_cells[:, None, :].expand(n_cells, 2, n_actions).reshape(n_states, n_actions)
    prob = torch.where(allowed.reshape(n_cells, 2, n_actions)[..., None], prob, 0.0)
    next_state = next_state.reshape(n_states, n_actions, 6)
    prob = prob.reshape(n_states, n_actions, 6)
    terminal = torch.zeros(n_states, dtype=torch.bool)
    terminal[2 * dropoff + 1] = True
    initial = torch.zeros(n_states, dtype=dtype)
    initial[0::2] = 1.0 / n_cells  # a random cell, without the package
    mdp = TabularMDP(next_state, prob, initial, discount=1.0, terminal=terminal, allowed=allowed)
    try:
        proper_policy(mdp)
    except ValueError as err:
        raise _Unreachable(f"drone map: {err}; the drop-off is not reachable from it") from err

    fail_sa = failure[:, None, :].expand(n_cells, 2, n_actions).reshape(n_states, n_actions)
    reward = -(step_cost + (crash_cost - step_cost) * fail_sa)
    carry = torch.arange(n_states) % 2
    cell_of = torch.arange(n_states) // 2
    coords = torch.stack([rows[cell_of], cols[cell_of], carry], dim=1)
    scale = float(n_rows + n_cols)
    to_pickup = ((rows - rows[pickup]).abs() + (cols - cols[pickup]).abs()).to(dtype) / scale
    to_drop = ((rows - rows[dropoff]).abs() + (cols - cols[dropoff]).abs()).to(dtype) / scale
    exposed = 1 - ok2.reshape(n_cells, 5, 5)[:, 4, :4].to(dtype).mean(-1)  # blocked neighbours
    carry_f = carry.to(dtype)
    features = torch.stack(
        [
            carry_f,
            hit[cell_of],
            exposed[cell_of],
            (1 - carry_f) * to_pickup[cell_of],
            carry_f * to_drop[cell_of],
        ],
        dim=1,
    )
    return World(
        name="drone",
        mdp=mdp,
        true_reward=reward,
        features=features,
        coords=coords,
        layout=layout,
        action_names=DRONE_ACTIONS,
        info={
            "pickup": (int(rows[pickup]), int(cols[pickup])),
            "landmarks": [2 * pickup],  # (pick-up, not carrying): a kernel waypoint
            "failure_state": 2 * base,  # where a crash or a hit lands
            "dropoff": (int(rows[dropoff]), int(cols[dropoff])),
            "base": (int(rows[base]), int(cols[base])),
            "shooters": find("S"),
            "failure": fail_sa,
            "hit": hit[cell_of],
            "feature_names": (
                "carrying",
                "hit_probability",
                "blocked_neighbours",
                "to_pickup",
                "to_dropoff",
            ),
        },
    )
