"""Grid geometry shared by the grid worlds: the five actions and map parsing."""

from __future__ import annotations

import torch

__all__ = ["ACTION_NAMES", "MOVES", "check_layout", "step_cells"]

#: The actions of every grid world, in this order.
ACTION_NAMES = ("north", "south", "east", "west", "stay")
#: (Δrow, Δcol) of each action; row 0 is the top (north) row.
MOVES = torch.tensor([[-1, 0], [1, 0], [0, 1], [0, -1], [0, 0]])


def check_layout(layout: list[str], allowed_chars: str, *, what: str) -> tuple[int, int]:
    """Validate an ASCII map; return (rows, cols).

    Raises:
        ValueError: an empty map, ragged rows, or an unknown character (named with its row
            and column).
    """
    if isinstance(layout, str) or not all(isinstance(row, str) for row in layout):
        raise TypeError(f"{what} layout must be a list of strings (row 0 first)")
    if not layout or not layout[0]:
        raise ValueError(f"{what} layout is empty")
    width = len(layout[0])
    for r, row in enumerate(layout):
        if len(row) != width:
            raise ValueError(f"{what} layout row {r} has {len(row)} characters, row 0 has {width}")
        for c, ch in enumerate(row):
            if ch not in allowed_chars:
                raise ValueError(
                    f"{what} layout: unknown character {ch!r} at row {r}, column {c} "
                    f"(allowed: {' '.join(repr(x) for x in allowed_chars)})"
                )
    return len(layout), width


def step_cells(
    rows: torch.Tensor, cols: torch.Tensor, n_rows: int, n_cols: int, blocked: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Apply every move to every cell.

    Args:
        rows, cols: (C,) cell coordinates.
        n_rows, n_cols: grid size.
        blocked: (n_rows, n_cols) bool, cells that cannot be entered.

    Returns:
        (new_rows (C, 5), new_cols (C, 5), ok (C, 5)): the target cell of each move and whether
        it lies on the grid and is not blocked.
    """
    r2 = rows[:, None] + MOVES[:, 0]
    c2 = cols[:, None] + MOVES[:, 1]
    inside = (r2 >= 0) & (r2 < n_rows) & (c2 >= 0) & (c2 < n_cols)
    ok = inside.clone()
    ok[inside] = ~blocked[r2[inside], c2[inside]]
    return r2, c2, ok
